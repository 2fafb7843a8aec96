"""The vocabulary of predsync: every named choice a user or a module can make, defined once.

Every other module, command-line option, file format and message takes its names from
here, so that ``method``, ``controller``, ``engine`` and the other options mean the same
thing everywhere and a new value is added in one place.

Examples
--------
>>> METHODS
('exact', 'delay-free', 'uncompensated', 'propagated')
>>> check_choice("batched", ENGINES, "engine")
'batched'
>>> check_method("fast")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.PredsyncError: method: expected one of exact, ..., propagated, got 'fast'
"""

from __future__ import annotations

from collections.abc import Sequence

from predsync.core.errors import PredsyncError

__all__ = [
    "METHODS",
    "FIGURE_ORDER",
    "CONTROLLERS",
    "ENGINES",
    "ENGINE_CHOICES",
    "RESULT_ENGINES",
    "RECORD",
    "RECOMPUTE",
    "GAIN_METHODS",
    "RECEIVE",
    "SEND",
    "CLOCKS",
    "HORIZONS",
    "DELAY_ROUNDING",
    "GAIN_CONVENTIONS",
    "METHOD_CHOICES",
    "check_choice",
    "check_method",
    "check_controller",
]

#: observer protocols: the paper's exact predictor (eqs. (17)-(22)), the delay-free ideal
#: (Fig. 3a), no compensation (Fig. 3b) and model propagation ``S^tau`` (Xu et al., Fig. 3d)
METHODS: tuple[str, ...] = ("exact", "delay-free", "uncompensated", "propagated")
#: the methods in the order of the paper's Fig. 3 columns (a)-(d)
FIGURE_ORDER: tuple[str, ...] = ("delay-free", "uncompensated", "exact", "propagated")
#: controllers: state feedback (Theorem 1) and dynamic output feedback (Theorem 2)
CONTROLLERS: tuple[str, ...] = ("state", "output")
#: simulation engines: one node object per agent wired by channels, or arrays over agents
ENGINES: tuple[str, ...] = ("reference", "batched")
#: what ``simulate(engine=...)`` and ``predsync run --engine`` accept: an engine, or
#: ``"auto"`` (the default: batched, unless its memory estimate does not fit and the
#: reference engine's does; :func:`predsync.simulation.resources.plan_run`)
ENGINE_CHOICES: tuple[str, ...] = ("auto", *ENGINES)
#: what produced a ``SimulationResult`` (its ``engine``, in summaries and result files): a
#: simulation engine, a live run of separate processes (:mod:`predsync.live`) or its replay
#: in one process from the realized message delays (:func:`predsync.live.replay.replay`)
RESULT_ENGINES: tuple[str, ...] = (*ENGINES, "live", "replay")
#: what a run records (``predsync run --record``, ``simulate(record=...)``): outputs
#: ``v, y, e`` (always), states ``x, u, xhat``, observers ``xi``, predictions ``Xi_{i,r}``
RECORD: tuple[str, ...] = ("outputs", "states", "observers", "predictions", "all")
#: recomputation policies of the batched engine: shift once exact, or recompute in full
RECOMPUTE: tuple[str, ...] = ("auto", "always")
#: how gains that a scenario does not give are designed
GAIN_METHODS: tuple[str, ...] = ("lqr", "place")
#: receive policies (docs/networks.md#receive-policies): the newest usable message read by
#: its age (the default), a de-jitter buffer realizing the paper's constant-delay world, and
#: what an implementation without stamps does (the latest arrival, read as ``tau`` old)
RECEIVE: tuple[str, ...] = ("freshest", "playout", "nominal")
#: send modes of the exact method: the full window every step, or after exactness only the
#: last entries (the loss-tolerant shift register, docs/networks.md#load-under-bounds)
SEND: tuple[str, ...] = ("full", "shift")
#: how an agent knows the exosystem's step index (docs/networks.md#aligned-step-counters):
#: its own step counter, trusted as it is, or the counter corrected by the offset it
#: estimates from the stamps it receives
CLOCKS: tuple[str, ...] = ("trusted", "estimate")
#: the design bounds of the exact method (docs/networks.md#horizons-re-planned-online): fixed
#: for the run, or raised online by a receiver that sees ages beyond them, the wider
#: windows requested upstream
HORIZONS: tuple[str, ...] = ("fixed", "adaptive")
#: how a delay in seconds that is not a multiple of ``dt`` becomes steps
#: (:func:`predsync.scenario.timebase.delay_steps`): up (never shorter than the real delay) or
# nearest
DELAY_ROUNDING: tuple[str, ...] = ("ceil", "nearest")
#: the sign of a given feedback gain: predsync's ``u = K x`` (the paper) or python-control's
#: ``u = -K x`` (what ``control.dlqr`` and ``control.place`` return)
GAIN_CONVENTIONS: tuple[str, ...] = ("predsync", "control")
#: what ``predsync run --method`` accepts: a method, or ``all`` (the four, one table)
METHOD_CHOICES: tuple[str, ...] = (*METHODS, "all")


def check_choice(value: object, choices: Sequence[str], where: str) -> str:
    """Return ``value`` if it is one of ``choices``, else raise a one-line error naming ``where``.

    Parameters
    ----------
    value : object
        The value given by the user.
    choices : sequence of str
        The admissible values (one of the tuples of this module).
    where : str
        The field or option, shown at the start of the message.

    Returns
    -------
    str

    Raises
    ------
    PredsyncError
        ``"<where>: expected one of a, b, got 'x'"``.

    Examples
    --------
    >>> check_choice("output", CONTROLLERS, "protocol.controller")
    'output'
    """
    if not isinstance(value, str) or value not in choices:
        raise PredsyncError(f"{where}: expected one of {', '.join(choices)}, got {value!r}")
    return value


def check_method(method: object) -> str:
    """Return ``method`` if it is one of :data:`METHODS`, else raise a one-line error.

    Examples
    --------
    >>> check_method("exact")
    'exact'
    """
    return check_choice(method, METHODS, "method")


def check_controller(controller: object) -> str:
    """Return ``controller`` if it is one of :data:`CONTROLLERS`, else raise a one-line error.

    Examples
    --------
    >>> check_controller("state")
    'state'
    """
    return check_choice(controller, CONTROLLERS, "controller")
