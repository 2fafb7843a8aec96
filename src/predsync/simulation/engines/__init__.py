"""Simulation engines: ``reference`` (nodes wired by delay channels) and ``batched``.

Every engine has the signature
``run_*(scenario, design, method, controller, steps, *, windows=None,
record_predictions=True, progress=False, record=None) -> SimulationResult``; call them
through :func:`predsync.simulation.simulate.simulate`, which also picks the engine (``"auto"``) from
the memory estimates of :mod:`predsync.simulation.resources`. Both stop a run whose state leaves
float64's range (:class:`~predsync.core.errors.NonFiniteError`) and report progress through
:func:`predsync.core.progress.progress`.
"""

from predsync.simulation.engines.reference import ReferenceNetwork, run_reference

__all__ = ["ReferenceNetwork", "run_reference"]
