"""The rural/urban SIR model of Section 6.2: parameters and nonlinear simulation.

The closed loop of the paper, eqs. (36)-(39) (labels ``equ:SIR_ir`` .. ``equ:SIR_ru``),
is the Euler discretization (step ``h``) of the modified SIR model with the mitigation
``Gamma(k) = (1 - i_u(k) - r_u(k)) beta_u (1 + m_ru)`` substituted::

    i_r(k+1) = [1 - h gamma_r + h (1 - i_r - r_r) beta_r (1 - m_ru)] i_r(k)          (36)
    r_r(k+1) = r_r(k) + h gamma_r i_r(k)                                               (37)
    i_u(k+1) = (1 - h gamma_u) i_u(k)
               + h (1 - i_u - r_u) beta_u m_ru (ubar(k) - i_u(k))                       (38)
    r_u(k+1) = r_u(k) + h (gamma_u + (1 - i_u - r_u) beta_u (1 + m_ru)) i_u(k)         (39)

with the travel delay ``D`` entering as ``tau = D / h`` steps: in the paper's
uncompensated loop ``ubar(k) = i_r(k - tau)`` for ``k >= tau`` and ``ubar(k) = 0``
otherwise (the compact form (40)-(41)). All functions here work on numpy arrays,
so a batch of trajectories (one per column) is simulated in one vectorized loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from predsync.core.errors import PredsyncError

__all__ = [
    "SIRParams",
    "SIRTrajectory",
    "mitigation",
    "rural_step",
    "urban_step",
    "simulate_rural",
    "simulate_urban",
    "delayed_input",
    "simulate",
]

Array = np.ndarray


def _integer_ratio(name: str, num: float, h: float) -> int:
    """``num / h`` as an int, or a one-line :class:`PredsyncError` naming ``sir.<name>``."""
    ratio = num / h
    nearest = round(ratio)
    if not math.isfinite(ratio) or abs(ratio - nearest) > 1e-9 * max(1.0, abs(ratio)):
        raise PredsyncError(
            f"sir.{name}: expected {name} / h to be an integer, "
            f"got {num:.10g} / {h:.10g} = {ratio:.10g}"
        )
    return int(nearest)


@dataclass(frozen=True)
class SIRParams:
    """Parameters of the rural/urban SIR model; the defaults are the paper's (Section 6.2).

    Attributes
    ----------
    h : float
        Euler step (sampling interval), ``h > 0``. Paper: 0.01.
    D : float
        Travel / communication delay in time units, ``D >= 0``; ``D / h`` must be an
        integer, ``tau = D / h``. Paper: 10 (so ``tau = 1000``).
    m_ru : float
        Migration rate rural -> urban, in ``[0, 1]``. Paper: 0.95.
    beta_r, beta_u, gamma_r, gamma_u : float
        Contact and recovery rates, ``>= 0``. Paper: 0.35 each.
    i_r0, r_r0, i_u0, r_u0 : float
        Initial fractions, each in ``[0, 1]`` with ``i + r <= 1`` per region.
        Paper: 0.5, 0, 0.2, 0.
    T : float
        Horizon in time units; ``T / h`` must be an integer (``n_steps``). The paper does
        not state it; default 50.
    population : float
        Urban population used to express the peak difference as people. Paper: 4 million.

    Examples
    --------
    >>> p = SIRParams()
    >>> p.tau, p.n_steps
    (1000, 5000)
    >>> SIRParams(D=10.005)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
        ...
    predsync.core.errors.PredsyncError: sir.D: expected D / h to be an integer, got ... = 1000.5
    """

    h: float = 0.01
    D: float = 10.0
    m_ru: float = 0.95
    beta_r: float = 0.35
    beta_u: float = 0.35
    gamma_r: float = 0.35
    gamma_u: float = 0.35
    i_r0: float = 0.5
    r_r0: float = 0.0
    i_u0: float = 0.2
    r_u0: float = 0.0
    T: float = 50.0
    population: float = 4.0e6

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise PredsyncError(f"sir.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise PredsyncError(f"sir.{f.name}: expected a finite number, got {value!r}")
        if self.h <= 0:
            raise PredsyncError(f"sir.h: expected h > 0, got {self.h:g}")
        if self.D < 0:
            raise PredsyncError(f"sir.D: expected D >= 0, got {self.D:g}")
        if not 0.0 <= self.m_ru <= 1.0:
            raise PredsyncError(f"sir.m_ru: expected a rate in [0, 1], got {self.m_ru:g}")
        for name in ("beta_r", "beta_u", "gamma_r", "gamma_u", "population"):
            if getattr(self, name) < 0:
                raise PredsyncError(f"sir.{name}: expected >= 0, got {getattr(self, name):g}")
        for name in ("i_r0", "r_r0", "i_u0", "r_u0"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise PredsyncError(
                    f"sir.{name}: expected a fraction in [0, 1], got {getattr(self, name):g}"
                )
        for region in ("r", "u"):
            total = getattr(self, f"i_{region}0") + getattr(self, f"r_{region}0")
            if total > 1.0:
                raise PredsyncError(
                    f"sir.i_{region}0: expected i_{region}0 + r_{region}0 <= 1, got {total:g}"
                )
        _integer_ratio("D", self.D, self.h)
        if _integer_ratio("T", self.T, self.h) < 1:
            raise PredsyncError(f"sir.T: expected T >= h, got {self.T:g}")

    @property
    def tau(self) -> int:
        """Delay in steps, ``tau = D / h``."""
        return _integer_ratio("D", self.D, self.h)

    @property
    def n_steps(self) -> int:
        """Number of Euler steps ``K = T / h`` (states at ``k = 0..K``)."""
        return _integer_ratio("T", self.T, self.h)


@dataclass(frozen=True, eq=False)
class SIRTrajectory:
    """States of one closed-loop run, ``k = 0..K`` (arrays of length ``K + 1``).

    ``u[k]`` is the urban input ``ubar(k)`` used at step ``k`` (``u[K]`` is defined for
    convenience with the same rule but never used by a step).
    """

    t: Array
    i_r: Array
    r_r: Array
    i_u: Array
    r_u: Array
    u: Array


def mitigation(i_u: Array | float, r_u: Array | float, p: SIRParams) -> Array | float:
    """Mitigation ``Gamma(k) = (1 - i_u(k) - r_u(k)) beta_u (1 + m_ru)`` of Section 6.2.

    Examples
    --------
    >>> round(mitigation(0.2, 0.0, SIRParams()), 6)  # 0.8 * 0.35 * 1.95
    0.546
    """
    return (1.0 - i_u - r_u) * p.beta_u * (1.0 + p.m_ru)


def rural_step(i: Array | float, r: Array | float, p: SIRParams) -> tuple:
    """One Euler step of the rural region, eqs. (36)-(37).

    Examples
    --------
    >>> p = SIRParams()
    >>> i, r = rural_step(0.5, 0.0, p)
    >>> round(i, 8), round(r, 8)  # 0.5 * (1 - 0.0035 + 0.01 * 0.5 * 0.0175), 0.0035 * 0.5
    (0.49829375, 0.00175)
    """
    s = 1.0 - i - r
    i_next = (1.0 - p.h * p.gamma_r + p.h * s * p.beta_r * (1.0 - p.m_ru)) * i
    r_next = r + p.h * p.gamma_r * i
    return i_next, r_next


def urban_step(i: Array | float, r: Array | float, u: Array | float, p: SIRParams) -> tuple:
    """One Euler step of the urban region under the mitigation, eqs. (38)-(39).

    ``u`` is the input ``ubar(k)`` (the rural infection the urban region uses).

    Examples
    --------
    >>> p = SIRParams()
    >>> i, r = urban_step(0.2, 0.0, 0.5, p)
    >>> round(i, 8), round(r, 8)
    (0.200098, 0.001792)
    """
    s = 1.0 - i - r
    i_next = (1.0 - p.h * p.gamma_u) * i + p.h * s * p.beta_u * p.m_ru * (u - i)
    r_next = r + p.h * (p.gamma_u + s * p.beta_u * (1.0 + p.m_ru)) * i
    return i_next, r_next


def simulate_rural(
    p: SIRParams,
    i0: Array | float | None = None,
    r0: Array | float | None = None,
    n_steps: int | None = None,
) -> tuple[Array, Array]:
    """Simulate the autonomous rural region, eqs. (36)-(37).

    Parameters
    ----------
    p : SIRParams
    i0, r0 : float or (n,) array, optional
        Initial fractions (default ``p.i_r0``, ``p.r_r0``); arrays give a batch.
    n_steps : int, optional
        Number of steps (default ``p.n_steps``).

    Returns
    -------
    i, r : (n_steps + 1,) or (n_steps + 1, n) arrays

    Examples
    --------
    >>> i, r = simulate_rural(SIRParams(), n_steps=2)
    >>> i.shape, bool(i[1] < i[0])
    ((3,), True)
    """
    n_steps = p.n_steps if n_steps is None else int(n_steps)
    i0 = p.i_r0 if i0 is None else i0
    r0 = p.r_r0 if r0 is None else r0
    i0, r0 = np.broadcast_arrays(np.asarray(i0, float), np.asarray(r0, float))
    i = np.empty((n_steps + 1, *i0.shape))
    r = np.empty_like(i)
    i[0], r[0] = i0, r0
    for k in range(n_steps):
        i[k + 1], r[k + 1] = rural_step(i[k], r[k], p)
    return i, r


def simulate_urban(
    p: SIRParams,
    u: Array,
    i0: Array | float | None = None,
    r0: Array | float | None = None,
) -> tuple[Array, Array]:
    """Simulate the urban region driven by the input sequence ``u``, eqs. (38)-(39).

    Parameters
    ----------
    p : SIRParams
    u : (K,) or (K, n) array
        ``u[k]`` is ``ubar(k)``, used for the step ``k -> k + 1``; ``K = len(u)`` steps.
    i0, r0 : float or (n,) array, optional
        Initial fractions (default ``p.i_u0``, ``p.r_u0``).

    Returns
    -------
    i, r : (K + 1, ...) arrays

    Examples
    --------
    >>> i, r = simulate_urban(SIRParams(), np.zeros(3))
    >>> i.shape, bool(i[-1] < 0.2)
    ((4,), True)
    """
    u = np.asarray(u, float)
    n_steps = u.shape[0]
    i0 = p.i_u0 if i0 is None else i0
    r0 = p.r_u0 if r0 is None else r0
    shape = np.broadcast_shapes(np.shape(i0), np.shape(r0), u.shape[1:])
    i = np.empty((n_steps + 1, *shape))
    r = np.empty_like(i)
    i[0], r[0] = np.broadcast_to(i0, shape), np.broadcast_to(r0, shape)
    for k in range(n_steps):
        i[k + 1], r[k + 1] = urban_step(i[k], r[k], u[k], p)
    return i, r


def delayed_input(i_r: Array, tau: int, before: Array | float = 0.0) -> Array:
    """The uncompensated urban input ``ubar(k) = i_r(k - tau)``, ``before`` for ``k < tau``.

    Parameters
    ----------
    i_r : (K + 1, ...) array
        Rural infection ``i_r(0..K)``.
    tau : int
        Delay in steps.
    before : float or array
        What the urban region uses before the first value arrives; the paper's compact
        model (40)-(41) uses 0.

    Examples
    --------
    >>> delayed_input(np.array([5.0, 4.0, 3.0, 2.0]), 2).tolist()
    [0.0, 0.0, 5.0, 4.0]
    """
    i_r = np.asarray(i_r, float)
    n = i_r.shape[0]
    tau = min(int(tau), n)
    u = np.empty_like(i_r)
    u[:tau] = before
    u[tau:] = i_r[: n - tau]
    return u


def simulate(p: SIRParams | None = None) -> SIRTrajectory:
    """The paper's uncompensated closed loop (36)-(39), ``ubar(k) = i_r(k - tau)`` or 0.

    Examples
    --------
    >>> tr = simulate(SIRParams(T=20.0))
    >>> len(tr.t), float(tr.u[999]), bool(tr.u[1000] == tr.i_r[0])
    (2001, 0.0, True)
    """
    p = SIRParams() if p is None else p
    i_r, r_r = simulate_rural(p)
    u = delayed_input(i_r, p.tau, 0.0)
    i_u, r_u = simulate_urban(p, u[:-1])
    t = p.h * np.arange(p.n_steps + 1)
    return SIRTrajectory(t=t, i_r=i_r, r_r=r_r, i_u=i_u, r_u=r_u, u=u)
