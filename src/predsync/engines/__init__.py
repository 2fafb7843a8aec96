"""Simulation engines: ``reference`` (nodes wired by delay channels) and ``batched``.

Every engine has the signature
``run_*(scenario, design, method, controller, steps, *, windows=None,
record_predictions=True, progress=False) -> SimulationResult``; call them through
:func:`predsync.simulate.simulate`.
"""

from predsync.engines.reference import ReferenceNetwork, run_reference

__all__ = ["ReferenceNetwork", "run_reference"]
