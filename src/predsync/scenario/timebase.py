"""Time: the sampling period, delays in seconds, exact discretization.

The paper's models are discrete time, ``k`` counts steps. A scenario may carry a sampling
period ``dt`` in seconds (docs/time.md); then

* a delay may be given in seconds, ``delay_s``, and becomes ``tau = delay_s / dt`` steps by
  :func:`delay_steps` (an exact multiple within :data:`MULTIPLE_RTOL` is accepted as it is,
  anything else only with an explicit rounding, ``"ceil"`` or ``"nearest"``);
* an agent may be given in continuous time, ``dx/dt = A_c x + B_c u``, and is discretized
  exactly under a zero-order hold, ``A = expm(A_c dt)``, ``B = int_0^dt expm(A_c s) ds B_c``
  (:func:`zoh`, the block matrix exponential of Van Loan);
* the exosystem may be given in continuous time, ``dv/dt = S_c v``, and is discretized as
  ``S = expm(S_c dt)`` (:func:`discretize_exosystem`), which must stay marginally stable
  (``rho(S) <= 1 + MARGINAL_TOL``);
* between the samples, a run's continuous plants are rebuilt by the simulation
  (:mod:`predsync.simulation.intersample`).

Examples
--------
>>> delay_steps(0.3, 0.1, where="edges[0]")          # 0.3 / 0.1 = 2.9999999999999996
3
>>> delay_steps(0.045, 0.01, rounding="ceil", where="edges[0]")
5
>>> delay_steps(0.045, 0.01, where="edges[0]")       # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.ScenarioError: edges[0].delay_s: 0.045 s is 4.5 sampling periods (dt = ...
>>> A, B = zoh([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], 0.1)   # double integrator
>>> A.round(12).tolist(), B.round(12).tolist()
([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError, ScenarioError
from predsync.core.validation import MAX_DELAY, describe, is_number, to_float

__all__ = [
    "MULTIPLE_RTOL",
    "MARGINAL_TOL",
    "MAX_DT",
    "check_dt",
    "parse_seconds",
    "duration_steps",
    "TIME_UNITS",
    "delay_steps",
    "steps_of_key",
    "latency_steps",
    "zoh",
    "discretize_exosystem",
    "time_of",
    "time_label",
    "check_models_dt",
]

#: ``delay_s / dt`` within this (relative to ``max(1, delay_s / dt)``) of an integer is that
#: integer: ``0.3 / 0.1 = 2.9999999999999996`` is 3 steps
MULTIPLE_RTOL = 1e-9
#: a continuous exosystem is refused when ``rho(expm(S_c dt)) > 1 + MARGINAL_TOL``
MARGINAL_TOL = 1e-9
#: the largest sampling period accepted (seconds; a day)
MAX_DT = 86_400.0


def check_dt(value: Any, where: str = "dt", *, error: type[PredsyncError] = ScenarioError) -> float:
    """A sampling period in seconds: a finite number in ``(0, MAX_DT]``.

    Examples
    --------
    >>> check_dt(0.01)
    0.01
    >>> check_dt(0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: dt: expected a sampling period in seconds, ... got 0
    """
    expected = f"expected a sampling period in seconds, a number in (0, {MAX_DT:g}]"
    if not is_number(value):
        raise error(f"{where}: {expected}, got {describe(value)}")
    x = to_float(value)
    if not (math.isfinite(x) and 0.0 < x <= MAX_DT):
        raise error(f"{where}: {expected}, got {describe(value) if x != x else value}")
    return x


def delay_steps(
    delay_s: Any,
    dt: float | None,
    *,
    rounding: str | None = None,
    where: str = "edges[0]",
    context: str = "",
    key: str | None = None,
    minimum: int = 1,
    what: str = "delay",
    steps_key: str = "delay",
    error: type[PredsyncError] = ScenarioError,
) -> int:
    """The time ``delay_s`` (seconds) in sampling periods: ``tau = delay_s / dt`` steps.

    The rule (docs/time.md#delays-in-seconds): with ``x = delay_s / dt`` and ``n`` the integer
    nearest to ``x``, a time with ``|x - n| <= MULTIPLE_RTOL max(1, |x|)`` is an exact multiple
    and gives ``n`` whatever ``rounding`` says. Any other time needs ``rounding``:
    ``"ceil"`` gives ``ceil(x)`` (never shorter than the real delay: what a receiver that
    waits for the message sees), ``"nearest"`` gives ``floor(x + 1/2)``. The result must be
    in ``minimum..MAX_DELAY``. The same rule converts every key in seconds of a scenario
    (``delay_s``, and the channel keys ``jitter_s``, ``true_delay_s``, ``margin_s``,
    ``bound_s`` and the agents' ``clock_offset_s``, :func:`steps_of_key`).

    Parameters
    ----------
    delay_s : float
        The time in seconds: ``> 0`` when ``minimum >= 1``, ``>= 0`` when ``minimum == 0``,
        any finite number when ``minimum < 0``.
    dt : float or None
        The sampling period; ``None`` refuses the time (seconds need a ``dt``).
    rounding : {None, "ceil", "nearest"}
    where : str
        The edge, as in messages (``edges[3]``); the key ``delay_s`` is appended.
    context : str
        Shown in parentheses (``edge 2 -> 3``).
    key : str, optional
        The whole field name instead of ``<where>.delay_s``.
    minimum : int, default 1
        The smallest number of steps accepted (``1`` for a delay, ``0`` for a jitter or a
        margin, ``-MAX_DELAY`` for a clock offset).
    what, steps_key : str
        The quantity and its key in steps, as named in messages (``"delay"``, ``"delay"``).

    Examples
    --------
    >>> delay_steps(0.2, 0.02), delay_steps(0.049, 0.01, rounding="nearest")
    (10, 5)
    >>> delay_steps(0.0, 0.01, minimum=0), delay_steps(-0.03, 0.01, minimum=-MAX_DELAY)
    (0, -3)
    >>> delay_steps(0.1, None)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: edges[0].delay_s: a delay in seconds needs the sampling ...
    """
    from predsync.core.vocabulary import DELAY_ROUNDING

    key = f"{where}.delay_s" if key is None else key
    ctx = f" ({context})" if context else ""
    if dt is None:
        raise error(
            f"{key}: a {what} in seconds needs the sampling period dt (top-level dt = ... in "
            f"seconds), or give the {what} in steps ({steps_key} = ...){ctx}"
        )
    if rounding is not None and rounding not in DELAY_ROUNDING:
        opts = " or ".join(f'"{r}"' for r in DELAY_ROUNDING)
        raise error(f"{where}.rounding: expected {opts}, got {describe(rounding)}{ctx}")
    sign = " > 0" if minimum >= 1 else " >= 0" if minimum == 0 else ""
    expected = f"expected a {what} in seconds, a{' finite' if not sign else ''} number{sign}"
    if not is_number(delay_s):
        raise error(f"{key}: {expected}, got {describe(delay_s)}{ctx}")
    d = to_float(delay_s)
    if not (math.isfinite(d) and (d > 0 if minimum >= 1 else d >= 0 if minimum == 0 else True)):
        raise error(f"{key}: {expected}, got {delay_s}{ctx}")
    x = d / dt
    if not minimum - 1 <= x <= MAX_DELAY + 1:
        bound = f"at least {minimum:,}" if x < 0 else f"at most {MAX_DELAY:,}"
        raise error(
            f"{key}: {d:g} s is {x:.4g} sampling periods (dt = {dt:g} s); expected {bound}{ctx}"
        )
    n = math.floor(x + 0.5)
    if abs(x - n) <= MULTIPLE_RTOL * max(1.0, abs(x)):
        steps = n
    elif rounding == "ceil":
        steps = math.ceil(x)
    elif rounding == "nearest":
        steps = n
    else:
        raise error(
            f"{key}: {d:g} s is {x:.6g} sampling periods (dt = {dt:g} s), not a whole number; "
            f'expected a multiple of dt, or set rounding = "ceil" or "nearest"{ctx}'
        )
    if not minimum <= steps <= MAX_DELAY:
        span = (
            f"at least one sampling period, 1..{MAX_DELAY:,}"
            if minimum == 1
            else f"{minimum:,}..{MAX_DELAY:,}"
        )
        raise error(
            f"{key}: {d:g} s is {steps} steps after rounding (dt = {dt:g} s); expected "
            f"{span} steps{ctx}"
        )
    return int(steps)


#: units of a time written as text (``"30s"``, ``"500ms"``, ``"2min"``), in seconds
TIME_UNITS: dict[str, float] = {"ms": 1e-3, "s": 1.0, "min": 60.0, "h": 3600.0}


def parse_seconds(value: Any, where: str, *, error: type[PredsyncError] = ScenarioError) -> float:
    """A time in seconds > 0: a number (seconds) or text with a unit (``"30s"``, ``"500ms"``,
    ``"2min"``, ``"1h"``).

    Examples
    --------
    >>> parse_seconds("30s", "--duration"), parse_seconds("500ms", "x"), parse_seconds(2.5, "x")
    (30.0, 0.5, 2.5)
    >>> parse_seconds("30 parsecs", "--duration")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: --duration: expected a time in seconds > 0 (a number, ...
    """
    expected = (
        f"{where}: expected a time in seconds > 0 (a number, or with a unit: 30s, 500ms, 2min, "
        f"1h), got {value!r}"
    )
    if isinstance(value, str):
        text = value.strip().lower()
        for unit in sorted(TIME_UNITS, key=len, reverse=True):
            if text.endswith(unit):
                try:
                    seconds = float(text[: -len(unit)].strip()) * TIME_UNITS[unit]
                except ValueError:
                    raise error(expected) from None
                break
        else:
            try:
                seconds = float(text)
            except ValueError:
                raise error(expected) from None
    elif is_number(value):
        seconds = to_float(value)
    else:
        raise error(expected)
    if not (math.isfinite(seconds) and seconds > 0):
        raise error(expected)
    return seconds


def duration_steps(
    duration: Any, dt: float | None, where: str = "duration", *,
    error: type[PredsyncError] = ScenarioError,
) -> int:  # fmt: skip
    """The steps ``K`` of a run that lasts ``duration`` (seconds, or text such as ``"30s"``):
    ``K = duration / dt``, an exact multiple within :data:`MULTIPLE_RTOL` as it is, anything
    else rounded up (the run covers at least the duration); ``1..MAX_STEPS``.

    Examples
    --------
    >>> duration_steps("30s", 0.05), duration_steps(1.0, 0.3), duration_steps(0.3, 0.1)
    (600, 4, 3)
    >>> duration_steps("30s", None)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: duration: a duration in seconds needs the sampling ...
    """
    from predsync.core.validation import MAX_STEPS

    seconds = parse_seconds(duration, where, error=error)
    if dt is None:
        raise error(
            f"{where}: a duration in seconds needs the sampling period dt (top-level dt = ... in "
            "seconds), or give the steps K (steps = ...)"
        )
    x = seconds / dt
    n = math.floor(x + 0.5)
    steps = n if abs(x - n) <= MULTIPLE_RTOL * max(1.0, x) else math.ceil(x)
    if not 1 <= steps <= MAX_STEPS:
        raise error(
            f"{where}: {seconds:g} s is {steps:,} steps of dt = {dt:g} s; expected "
            f"1..{MAX_STEPS:,} steps"
        )
    return int(steps)


def steps_of_key(
    t: Mapping,
    key: str,
    dt: float | None,
    *,
    rounding: str | None,
    where: str,
    context: str = "",
    minimum: int = 1,
    what: str | None = None,
    error: type[PredsyncError] = ScenarioError,
) -> Any:
    """The value of the step key ``key`` of a table, or of its twin in seconds ``key_s``
    converted by :func:`delay_steps`; ``None`` when neither is given.

    Both keys at once are refused in one line naming both. The value of ``key`` itself is
    returned unchecked (the scenario's validation checks it).

    Examples
    --------
    >>> steps_of_key({"jitter_s": 0.03}, "jitter", 0.01, rounding=None, where="network",
    ...              minimum=0)
    3
    >>> steps_of_key({"margin": 2}, "margin", None, rounding=None, where="network")
    2
    >>> steps_of_key({"bound": 4, "bound_s": 0.04}, "bound", 0.01, rounding=None,
    ...              where="edges[1]")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: edges[1]: expected one of bound (steps) and bound_s ...
    """
    skey = f"{key}_s"
    ctx = f" ({context})" if context else ""
    if key in t and skey in t:
        raise error(f"{where}: expected one of {key} (steps) and {skey} (seconds), got both{ctx}")
    if skey not in t:
        return t.get(key)
    return delay_steps(
        t[skey],
        dt,
        rounding=rounding,
        where=where,
        context=context,
        key=f"{where}.{skey}",
        minimum=minimum,
        what=key.replace("_", " ") if what is None else what,
        steps_key=key,
        error=error,
    )


def latency_steps(latency_s: Any, dt: float) -> np.ndarray:
    """The physical rule: a message with latency ``L`` (seconds) sent at a sampling instant is
    used from the first sampling instant at or after its arrival, ``max(1, ceil(L / dt))``
    steps later (docs/time.md#physical-channels).

    ``L / dt`` within :data:`MULTIPLE_RTOL` (relative to ``max(1, L / dt)``) of an integer is
    that integer, as for :func:`delay_steps` (``0.07 / 0.01 = 7.000000000000001`` is 7 steps,
    a message arriving exactly at a sampling instant is used there); at least 1, since a
    message is never used in the step it is sent. ``nan`` (a lost message) gives ``-1``.

    Examples
    --------
    >>> latency_steps([0.0, 0.004, 0.01, 0.0100001, 0.07, float("nan")], 0.01).tolist()
    [1, 1, 1, 2, 7, -1]
    >>> latency_steps([0.06, 0.1, 0.1000001, 0.11], 0.05).tolist()   # delay_s 0.06 + jitter
    [2, 2, 3, 3]
    """
    x = np.asarray(latency_s, dtype=np.float64) / float(dt)
    n = np.rint(x)
    with np.errstate(invalid="ignore"):
        exact = np.abs(x - n) <= MULTIPLE_RTOL * np.maximum(1.0, np.abs(x))
        steps = np.where(exact, n, np.ceil(x))
        lost = np.isnan(steps)
        out = np.maximum(np.where(lost, 1.0, steps), 1.0).astype(np.int64)
    out[lost] = -1
    return out


def zoh(A_c: Any, B_c: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization of ``dx/dt = A_c x + B_c u`` on the period ``dt``.

    ``expm([[A_c, B_c], [0, 0]] dt) = [[A, B], [0, I]]`` (Van Loan's block exponential):
    ``A = expm(A_c dt)``, ``B = int_0^dt expm(A_c s) ds B_c``. Exact: under an input held
    constant over each period, ``x((k+1) dt) = A x(k dt) + B u(k)``; python-control's
    ``c2d(sys, dt, "zoh")`` computes the same (the tests compare them).

    Examples
    --------
    >>> A, B = zoh([[-2.0]], [[2.0]], 0.5)   # first-order lag, time constant 0.5 s
    >>> float(A[0, 0]), float(B[0, 0])       # exp(-1), 1 - exp(-1)
    (0.36787944117144233, 0.6321205588285577)
    """
    from scipy.linalg import expm

    A_c = np.atleast_2d(np.asarray(A_c, dtype=float))
    B_c = np.asarray(B_c, dtype=float).reshape(A_c.shape[0], -1)
    n, m = B_c.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A_c * dt
    M[:n, n:] = B_c * dt
    E = expm(M)
    return E[:n, :n].copy(), E[:n, n:].copy()


def discretize_exosystem(
    S_c: Any, dt: float, *, where: str = "exosystem.S", error: type[PredsyncError] = ScenarioError
) -> np.ndarray:
    """``S = expm(S_c dt)`` for a continuous-time exosystem ``dv/dt = S_c v``.

    Refused (one line naming ``where``) when ``rho(S) > 1 + MARGINAL_TOL``: an exosystem
    with an eigenvalue of positive real part makes every reference grow without bound.

    Examples
    --------
    >>> S = discretize_exosystem([[0.0, 1.0], [-1.0, 0.0]], np.pi / 2)   # quarter turn
    >>> S.round(12).tolist()
    [[0.0, 1.0], [-1.0, 0.0]]
    >>> discretize_exosystem([[0.1]], 0.01)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: exosystem.S: expected a marginally stable exosystem ...
    """
    from scipy.linalg import expm

    S_c = np.atleast_2d(np.asarray(S_c, dtype=float))
    S = expm(S_c * dt)
    rho = float(np.max(np.abs(np.linalg.eigvals(S)))) if S.size else 0.0
    if not rho <= 1.0 + MARGINAL_TOL:
        re = float(np.max(np.linalg.eigvals(S_c).real))
        raise error(
            f"{where}: expected a marginally stable exosystem (continuous time: every "
            f"eigenvalue of S with real part <= 0), got rho(expm(S dt)) = {rho:.10g} > 1 "
            f"(largest real part {re:.4g}; dt = {dt:g} s): the references would grow without "
            "bound"
        )
    return S


# --------------------------------------------------------------------------- time axes


def time_of(steps: int | np.ndarray, dt: float | None) -> np.ndarray:
    """The sample times ``k dt`` (seconds) of ``k = 0..steps``, or ``k`` itself without ``dt``.

    Examples
    --------
    >>> time_of(3, 0.5).tolist(), time_of(2, None).tolist()
    ([0.0, 0.5, 1.0, 1.5], [0, 1, 2])
    """
    k = np.arange(int(steps) + 1) if np.ndim(steps) == 0 else np.asarray(steps)
    return k if dt is None else k * float(dt)


def time_label(dt: float | None, *, math_text: bool = True) -> str:
    """The axis label of time: seconds when ``dt`` is set, the step ``k`` otherwise.

    Examples
    --------
    >>> time_label(0.01), time_label(None, math_text=False)
    ('time $t = k\\\\,\\\\Delta t$ (s)', 'time step k')
    """
    if dt is None:
        return "time step $k$" if math_text else "time step k"
    return "time $t = k\\,\\Delta t$ (s)" if math_text else "time t = k dt (s)"


def check_models_dt(systems: Sequence[tuple[str, Any]], dt: float | None) -> float | None:
    """The common sampling period of python-control systems and a given ``dt``.

    ``systems`` are ``(where, sys)`` pairs; a system's ``dt`` is ``0`` (continuous time),
    ``True`` (discrete, period unspecified: it takes the scenario's) or a period in seconds.
    Every period given must agree with ``dt`` and with each other (to ``1e-12`` relative);
    a continuous system needs a period from somewhere. Raises one line naming the first
    system that disagrees.

    Examples
    --------
    >>> import control
    >>> a = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.1)
    >>> b = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.2)
    >>> check_models_dt([("agents[1]", a)], None)
    0.1
    >>> check_models_dt([("agents[1]", a), ("agents[2]", b)], None)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: agents[2]: dt = 0.2 s differs from dt = 0.1 s of ...
    """
    source = "the dt argument"
    for where, sys in systems:
        sdt = getattr(sys, "dt", None)
        if sdt is None or sdt is True or isinstance(sdt, bool) or sdt == 0:
            continue
        sdt = float(sdt)
        if dt is None:
            dt, source = check_dt(sdt, f"{where}.dt"), where
        elif abs(sdt - dt) > 1e-12 * max(sdt, dt):
            raise ScenarioError(
                f"{where}: dt = {sdt:g} s differs from dt = {dt:g} s of {source}; expected every "
                "discrete-time model on the same sampling period (discretize with control.c2d, "
                "or give the model in continuous time)"
            )
    for where, sys in systems:
        if getattr(sys, "dt", None) == 0 and not isinstance(sys.dt, bool) and dt is None:
            raise ScenarioError(
                f"{where}: a continuous-time system (dt = 0) needs a sampling period: pass "
                "dt=... (seconds) to discretize it"
            )
    return dt
