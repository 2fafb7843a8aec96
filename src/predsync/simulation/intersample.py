"""Between the samples: each continuous-time plant rebuilt on ``M`` sub-steps per period.

:func:`intersample` rebuilds each continuous plant on ``M`` sub-steps per period from the
recorded ``x(k)`` and the held ``u(k)``, exactly, by the discretization on ``dt / M``
(:func:`predsync.scenario.timebase.zoh`), so that ``e(t)`` is known between the samples
(docs/time.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.scenario.timebase import zoh
from predsync.simulation.results import regulated_output

__all__ = ["MAX_INTERSAMPLE", "Intersample", "intersample", "steady_window"]

#: the most sub-steps per sampling period
MAX_INTERSAMPLE = 10_000

# --------------------------------------------------------------------------- between samples


@dataclass(frozen=True, eq=False)
class Intersample:
    """A run on ``M`` sub-steps per sampling period (:func:`intersample`).

    Attributes
    ----------
    M : int
        Sub-steps per period; the fine grid is ``t_j = j dt / M``, ``j = 0..K M``.
    time : (K M + 1,) array
        Seconds.
    v : (K M + 1, q) array
        The exosystem: ``expm(S_c t) v`` between samples when it is continuous, else held.
    x : list of N arrays (K M + 1, n_i)
        Continuous agents: the exact state under the held input; discrete agents: ``nan``
        between the samples (they have no state there).
    y, e : (K M + 1, N, p) arrays
        ``C_i x_i(t)`` and ``C_i x_i(t) + F_i v(t)`` (``nan`` where ``x`` is).
    continuous : (N,) bool array
        Which agents are continuous.
    sample_mismatch : float
        ``max |x_fine(k M) - x(k)|`` over samples and continuous agents: the rebuilt
        trajectory meets the engine's samples (rounding only, ~1e-12 relative).
    steady_from : float
        Start (seconds) of the run's last period, over which the steady state between the
        samples is measured (:func:`steady_window`).
    """

    M: int
    time: np.ndarray
    v: np.ndarray
    x: list[np.ndarray]
    y: np.ndarray
    e: np.ndarray
    continuous: np.ndarray
    sample_mismatch: float
    steady_from: float = float("nan")

    def between_samples(self) -> np.ndarray:
        """Boolean mask of the fine-grid points that are not samples (``j mod M != 0``)."""
        return (np.arange(self.time.size) % self.M) != 0

    def summary(self) -> dict[str, Any]:
        """What happens between the samples, in numbers (continuous agents only).

        ``peak_abs_e_samples`` and ``peak_abs_e_between`` are ``max |e_i(t)|`` over the
        samples and over the points between them; ``max_deviation`` is the largest
        ``|e_i(t) - e_lin(t)|``, with ``e_lin`` the straight line between the two samples
        around ``t`` (what a plot of the samples shows), and ``at_time`` where it is;
        ``sample_mismatch`` as the attribute. The steady state: ``steady_abs_e_between`` is
        ``max |e_i(t)|`` between the samples over the last period of the run (from
        ``steady_from`` seconds, :func:`steady_window`), ``steady_abs_e_samples`` the same at
        the samples: a run can settle at the samples and not between them.
        """
        cont = self.continuous
        if not cont.any():
            return {"M": self.M, "agents": 0}
        e = self.e[:, cont]
        ae = np.linalg.norm(e, axis=2)
        on = ~self.between_samples()
        K = (self.time.size - 1) // self.M
        samples = e[:: self.M]
        j = np.arange(self.time.size)
        k0 = np.minimum(j // self.M, max(K - 1, 0))
        frac = (j - k0 * self.M)[:, None, None] / self.M
        lin = samples[k0] + frac * (samples[np.minimum(k0 + 1, K)] - samples[k0])
        dev = np.linalg.norm(e - lin, axis=2).max(axis=1)
        at = int(np.argmax(dev))
        last = self.time >= self.steady_from - 1e-9 * max(1.0, abs(self.steady_from))
        if not last.any() or not np.isfinite(self.steady_from):
            last = self.time >= self.time[-1]
        worst = ae.max(axis=1)
        between = last & ~on
        return {
            "M": self.M,
            "agents": int(cont.sum()),
            "peak_abs_e_samples": float(ae[on].max()),
            "peak_abs_e_between": float(ae[~on].max()) if (~on).any() else float("nan"),
            "max_deviation": float(dev.max()),
            "at_time": float(self.time[at]),
            "sample_mismatch": self.sample_mismatch,
            "steady_from": float(self.steady_from),
            "steady_abs_e_between": float(worst[between].max()) if between.any() else 0.0,
            "steady_abs_e_samples": float(worst[last & on].max()) if (last & on).any() else 0.0,
        }


def steady_window(scenario: Any, steps: int) -> float:
    """Start, in seconds, of the last period of a run of ``steps`` steps: the steady state
    between the samples is measured from there (:meth:`Intersample.summary`).

    The period is the exosystem's slowest oscillation, ``2 pi / min |omega|`` over its modes on
    the unit circle that oscillate (``omega = angle(lambda) / dt``; a ripple between the
    samples repeats with the reference), at most half the run and at least one sampling
    period ``dt`` (an exosystem without oscillation: the last sampling period).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> import numpy as np
    >>> sc = SimpleNamespace(dt=0.05, exosystem=SimpleNamespace(S=np.array([[np.cos(0.1),
    ...     np.sin(0.1)], [-np.sin(0.1), np.cos(0.1)]])))   # omega = 2 rad/s: period pi s
    >>> round(steady_window(sc, 800), 6), steady_window(sc, 40)   # 40 s - pi; 2 s - 1 s
    (36.858407, 1.0)
    """
    dt = float(scenario.dt)
    lam = np.linalg.eigvals(np.asarray(scenario.exosystem.S, dtype=float))
    on_circle = np.abs(np.abs(lam) - 1.0) <= 1e-9
    omega = np.abs(np.angle(lam[on_circle])) / dt
    omega = omega[omega > 1e-12 / dt]
    span = steps * dt
    period = dt if not omega.size else 2.0 * np.pi / float(omega.min())
    period = max(dt, min(period, span / 2.0))
    return float(span - period)


def _substep_maps(A_c: np.ndarray, B_c: np.ndarray, h: float, M: int) -> tuple[np.ndarray, ...]:
    """``Phi_j = expm(A_c j h)``, ``Gamma_j`` (the ZOH input map over ``j h``), ``j = 0..M``.

    Built by the recursion ``Phi_{j+1} = A_h Phi_j``, ``Gamma_{j+1} = A_h Gamma_j + B_h``
    with ``(A_h, B_h) = zoh(A_c, B_c, h)`` (exact: the held input is the same on every
    sub-step of a period).
    """
    n, m = B_c.shape
    Ah, Bh = zoh(A_c, B_c, h)
    Phi = np.empty((M + 1, n, n))
    Gam = np.empty((M + 1, n, m))
    Phi[0], Gam[0] = np.eye(n), np.zeros((n, m))
    for j in range(M):
        Phi[j + 1] = Ah @ Phi[j]
        Gam[j + 1] = Ah @ Gam[j] + Bh
    return Phi, Gam


def intersample(result: Any, M: int) -> Intersample:
    """Each continuous plant of ``result`` on ``M`` sub-steps per period, exactly.

    Over the period ``[k dt, (k+1) dt)`` the input is held at ``u(k)`` (the input the plant
    received, ``u_applied``, when it saturates or is disturbed; and the plant's true continuous
    model when it is not the design model, :mod:`predsync.simulation.plants`), so
    ``x(k dt + j h) = Phi_j x(k) + Gamma_j u(k)`` with ``h = dt / M`` and ``(Phi_j, Gamma_j)``
    the zero-order-hold discretization over ``j h`` (docs/time.md#between-the-samples). Needs
    the states recorded (``x`` and ``u``) and a scenario with ``dt``.

    Parameters
    ----------
    result : SimulationResult
    M : int
        Sub-steps per period, ``1..MAX_INTERSAMPLE``.

    Returns
    -------
    Intersample

    Examples
    --------
    >>> import control, predsync
    >>> lag = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])       # continuous time
    >>> sc = predsync.from_control([lag], [(0, 1, 0.2)], exosystem=([[0.0]], [[-1.0]]),
    ...                            v0=[1.0], delay_unit="s", dt=0.1, steps=40)
    >>> fine = intersample(predsync.simulate(sc), 10)
    >>> fine.time.size, fine.sample_mismatch < 1e-12
    (401, True)
    """

    sc = result.scenario
    dt = sc.dt
    if dt is None:
        raise PredsyncError("intersample: the scenario has no sampling period dt")
    if isinstance(M, bool) or not isinstance(M, int | np.integer) or not 1 <= M <= MAX_INTERSAMPLE:
        raise PredsyncError(
            f"intersample: expected an integer number of sub-steps in 1..{MAX_INTERSAMPLE:,}, "
            f"got {M!r}"
        )
    if result.x is None or result.u is None:
        raise PredsyncError(
            "intersample: the states were not recorded (record 'states': x and u are needed)"
        )
    M = int(M)
    K, N = result.steps, sc.N
    h = dt / M
    rows = K * M + 1
    t = np.arange(rows) * h
    # the exosystem between samples
    v = np.asarray(result.v, float)
    exo = sc.exosystem
    if exo.S_c is not None:
        from scipy.linalg import expm

        Sh = expm(np.asarray(exo.S_c, float) * h)
        Pw = np.empty((M, sc.q, sc.q))
        Pw[0] = np.eye(sc.q)
        for j in range(1, M):
            Pw[j] = Sh @ Pw[j - 1]
        vf = np.einsum("jab,kb->kja", Pw, v[:K]).reshape(K * M, sc.q)
    else:
        vf = np.repeat(v[:K], M, axis=0)
    vf = np.concatenate([vf, v[K:]], axis=0)
    xs: list[np.ndarray] = []
    cont = np.zeros(N, dtype=bool)
    mismatch = 0.0
    cache: dict[tuple, tuple[np.ndarray, ...]] = {}
    plants = getattr(result, "plants", None)
    inputs = result.u if getattr(result, "u_applied", None) is None else result.u_applied
    for i, ag in enumerate(sc.agents, 1):
        x = np.asarray(result.x[i - 1], float)
        A_c, B_c = (ag.A_c, ag.B_c) if plants is None else plants.models[i - 1][2:]
        if A_c is None:
            xf = np.full((rows, ag.n), np.nan)
            xf[::M] = x
            xs.append(xf)
            continue
        cont[i - 1] = True
        key = (A_c.tobytes(), B_c.tobytes(), A_c.shape, B_c.shape)
        if key not in cache:
            cache[key] = _substep_maps(A_c, B_c, h, M)
        Phi, Gam = cache[key]
        u = np.asarray(inputs[i - 1], float)
        part = np.einsum("jab,kb->kja", Phi, x[:K]) + np.einsum("jab,kb->kja", Gam, u[:K])
        # part[k, M] is x(k+1) rebuilt; compare with the engine's sample
        if K:
            scale = 1.0 + np.abs(x[1:]).max()
            mismatch = max(mismatch, float(np.abs(part[:, M] - x[1:]).max() / scale))
        xf = np.concatenate([part[:, :M].reshape(K * M, ag.n), x[K:]], axis=0)
        xs.append(xf)
    y = np.stack([xs[i] @ sc.agents[i].C.T for i in range(N)], axis=1)
    e = regulated_output(sc, y, vf)
    return Intersample(
        M=M, time=t, v=vf, x=xs, y=y, e=e, continuous=cont, sample_mismatch=mismatch,
        steady_from=steady_window(sc, K),
    )  # fmt: skip
