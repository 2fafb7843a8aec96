"""The simulation layer: a scenario run in closed loop (docs/engine.md, docs/networks.md).

``nodes`` (the per-agent algorithm, local data only), ``realization`` (every message's delay,
drawn up front), ``selection`` (which message each receiver uses), ``record`` (what the
network did), ``prepared`` (a scenario resolved once into what a run needs), ``engines``
(reference and batched), ``resources`` (memory decided before allocating), ``results``,
``intersample`` (between the samples), ``simulate`` (the one entry point) and
``comparison`` (the observer protocols side by side).
"""
