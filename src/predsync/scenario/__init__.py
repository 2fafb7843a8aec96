"""The scenario layer: the problem as the user states it (docs/scenario-format.md).

``model`` (the dataclasses), ``channels`` (each edge's channel and the ``[network]``
section), ``timebase`` (sampling period, seconds, exact discretization), ``convert`` and
``checks`` (validation), ``graph`` (cycles, acyclic subgraph), ``toml_text`` and ``files``
(TOML out and in), ``interop`` (python-control systems, networkx graphs, arrays),
``generate`` (random scenarios) and ``builtin`` (the paper's example). Imports only
:mod:`predsync.core`.
"""
