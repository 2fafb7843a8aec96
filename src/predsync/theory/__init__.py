"""The theory layer: what the paper proves about a scenario, computed.

``analysis`` (Definition 1's horizons, Lemma 1's exactness times, windows, Table 1's load),
``design`` (Assumptions 2-3, the regulator equations (4), gains, Lemma 2's beta),
``batched_linalg`` (the design's solvers over stacks of small models) and ``certificate``
(Lemma 1's exactness test over all edges at once). Imports :mod:`predsync.scenario` and
:mod:`predsync.core` only.
"""
