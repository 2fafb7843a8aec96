"""Simulation results: trajectories, metrics, the exactness report, files.

:class:`SimulationResult` is the contract between the engines and everything downstream
(docs/architecture.md). For a run of ``K`` steps, states are stored at ``k = 0..K``.
A run records ``v``, ``y`` and ``e`` always and, as asked (``record``), the states
``x``, ``u``, ``xhat``, the observers ``xi`` and the predictions ``Xi_{i,r}``; what was not
recorded is ``None`` (``predictions``: empty), and the result files hold what was recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from predsync.analysis import NetworkAnalysis
from predsync.design import Design
from predsync.errors import NonFiniteError
from predsync.model import Scenario

__all__ = [
    "EXACT_RTOL",
    "SETTLING_TOL",
    "SMALL_NETWORK_EDGES",
    "SimulationResult",
    "nonfinite_error",
    "first_nonfinite",
]

#: tolerance of the exactness test, ``|Xi - xi| <= EXACT_RTOL (1 + |xi|)``
#: (docs/theory.md#exactness-test)
EXACT_RTOL = 1e-9
#: ``settling_step``: first k after which ``max_i |e_i| < SETTLING_TOL`` stays
SETTLING_TOL = 1e-3
#: ``predsync run`` prints the per-edge certificate for networks of at most this many edges
SMALL_NETWORK_EDGES = 20
#: every variable a run can record
ALL_RECORDED = frozenset({"outputs", "states", "observers", "predictions"})

Array = np.ndarray


def first_nonfinite(arr: Array) -> tuple[int, int] | None:
    """``(k, agent index)`` of the first non-finite entry of a ``(K+1, N, ...)`` record.

    Scans in blocks of rows, so the temporary stays small.

    Examples
    --------
    >>> a = np.zeros((5, 3, 2)); a[3, 2, 1] = np.inf; a[4, 0, 0] = np.nan
    >>> first_nonfinite(a)
    (3, 2)
    >>> first_nonfinite(np.zeros((2, 2))) is None
    True
    """
    rows = arr.shape[0]
    block = max(1, 2**22 // max(1, int(np.prod(arr.shape[1:], dtype=np.int64))))
    for k0 in range(0, rows, block):
        part = arr[k0 : k0 + block]
        bad = ~np.isfinite(part.reshape(part.shape[0], -1))
        if bad.any():
            k = int(np.argmax(bad.any(axis=1)))
            sub = part[k]
            agent = 0
            if sub.ndim >= 1:
                flat = sub.reshape(sub.shape[0], -1) if sub.ndim >= 2 else sub[:, None]
                agent = int(np.argmax((~np.isfinite(flat)).any(axis=1)))
            return k0 + k, agent
    return None


def nonfinite_error(k: int, agent: int | None, variable: str, method: str) -> NonFiniteError:
    """The one-line error of a run whose ``variable`` left float64's range at step ``k``.

    ``agent`` is 1-based (``None`` for the exosystem's ``v``).

    Examples
    --------
    >>> print(nonfinite_error(57, 3, "x", "exact"))  # doctest: +NORMALIZE_WHITESPACE
    simulation: x_3(57) of agent 3 is not finite (float64 overflow): the closed loop
    diverges (method exact); check the gains K, L, beta, S and the initial states, or run
    fewer steps
    >>> print(nonfinite_error(1751, None, "v", "exact"))  # doctest: +NORMALIZE_WHITESPACE
    simulation: v(1751) of the exosystem is not finite (float64 overflow): v(k) = S^k v(0)
    grows without bound (S has an eigenvalue outside the unit circle); run fewer steps
    """
    if agent is None:
        return NonFiniteError(
            f"simulation: v({k}) of the exosystem is not finite (float64 overflow): "
            "v(k) = S^k v(0) grows without bound (S has an eigenvalue outside the unit "
            "circle); run fewer steps"
        )
    return NonFiniteError(
        f"simulation: {variable}_{agent}({k}) of agent {agent} is not finite (float64 "
        f"overflow): the closed loop diverges (method {method}); check the gains K, L, beta, "
        "S and the initial states, or run fewer steps"
    )


@dataclass(eq=False)
class SimulationResult:
    """Trajectories of one closed-loop run (docs/architecture.md).

    Attributes
    ----------
    scenario, design, analysis
        The inputs (:class:`~predsync.model.Scenario`, :class:`~predsync.design.Design`,
        :class:`~predsync.analysis.NetworkAnalysis`).
    method, controller : str
    steps : int
        ``K``; every trajectory has ``K + 1`` rows, ``k = 0..K``.
    v : (K+1, q) array
        Exosystem state.
    xi : (K+1, N, q) array or None
        Distributed observers ``xi_i(k)`` (eq. (19)); ``None`` unless ``observers`` recorded.
    x : list of N arrays (K+1, n_i) or None
        Agent states (``None`` unless ``states`` recorded).
    xhat : list of N arrays (K+1, n_i) or None
        Luenberger observers (output feedback, Theorem 2, ``states`` recorded).
    u : list of N arrays (K+1, m_i) or None
        Inputs ``u_i(k)`` (``states`` recorded).
    y, e : (K+1, N, p) arrays
        Outputs ``C_i x_i`` and regulated outputs ``C_i x_i + F v`` (always recorded).
    predictions : dict ``{(i, r): (K+1, q) array}``
        ``Xi_{i,r}(k)`` as sent at ``k`` on agent-to-agent edges (``exact``, ``predictions``
        recorded).
    engine : str
        The engine that ran (``"batched"`` or ``"reference"``).
    recorded : frozenset of str
        What was recorded: ``outputs`` and any of ``states``, ``observers``, ``predictions``.
    xi_final : (N, q) array or None
        ``xi_i(K)`` (kept when ``xi`` is not recorded, for ``observer_error_final``).
    """

    scenario: Scenario
    design: Design
    analysis: NetworkAnalysis
    method: str
    controller: str
    steps: int
    v: Array
    xi: Array | None
    x: list[Array] | None
    xhat: list[Array] | None
    u: list[Array] | None
    y: Array
    e: Array
    predictions: dict[tuple[int, int], Array] = field(default_factory=dict)
    engine: str = ""
    recorded: frozenset[str] = ALL_RECORDED
    xi_final: Array | None = None

    # -- checks --------------------------------------------------------------------------
    def check_finite(self) -> None:
        """Raise :class:`~predsync.errors.NonFiniteError` if an output or a metric is not finite.

        The engines stop a run whose state leaves float64's range; this catches the outputs
        ``y``, ``e`` and the ISE, which can overflow while the states are still finite.
        """
        for name, arr in (("v", self.v), ("y", self.y), ("e", self.e)):
            bad = first_nonfinite(arr if arr.ndim > 2 else arr[:, None, :])
            if bad is not None:
                k, a = bad
                raise nonfinite_error(k, None if name == "v" else a + 1, name, self.method)
        m = self.metrics()
        for key in ("ise", "peak_abs_e", "observer_error_final"):
            if not np.isfinite(m[key]):
                big = float(np.abs(self.e).max()) if self.e.size else 0.0
                raise NonFiniteError(
                    f"simulation: {key} = {m[key]} overflowed float64 (entries of e reach "
                    f"{big:.3g}): the closed loop diverges (method {self.method}); check the "
                    "gains K, L, beta, S and the initial states, or run fewer steps"
                )

    # -- metrics -------------------------------------------------------------------------
    @property
    def abs_e(self) -> Array:
        """``|e_i(k)|``, shape ``(K+1, N)``."""
        return np.linalg.norm(self.e, axis=2)

    @property
    def observer_error(self) -> Array:
        """``|xi_i(k) - v(k)|``, shape ``(K+1, N)`` (``observers`` recorded)."""
        if self.xi is None:
            raise ValueError("observer_error: xi was not recorded (record 'observers')")
        return np.linalg.norm(self.xi - self.v[:, None, :], axis=2)

    def metrics(self) -> dict[str, Any]:
        """Scalar performance numbers (docs/theory.md#conventions).

        Returns
        -------
        dict
            ``ise`` = ``sum_{k=0..K} sum_i |e_i(k)|^2``; ``final_abs_e`` = ``max_i |e_i(K)|``;
            ``peak_abs_e`` = ``max_{k,i} |e_i(k)|``; ``settling_step`` = first ``k`` from
            which ``max_i |e_i| < 1e-3`` for good (``None`` if never);
            ``observer_error_final`` = ``max_i |xi_i(K) - v(K)|``.
        """
        rows = self.steps + 1
        worst = np.zeros(rows)
        ise = 0.0
        block = max(1, 2**20 // max(1, self.e[0].size))  # rows per block: temporaries stay small
        with np.errstate(over="ignore", invalid="ignore"):
            for k0 in range(0, rows, block):
                ae = np.linalg.norm(self.e[k0 : k0 + block], axis=2)
                ise += float(np.sum(ae**2))
                if ae.shape[1]:
                    worst[k0 : k0 + block] = ae.max(axis=1)
            # a NaN never settles: compare "not below" rather than ">="
            bad = np.nonzero(~(worst < SETTLING_TOL))[0]
            if bad.size == 0:
                settling: int | None = 0
            elif bad[-1] >= self.steps:
                settling = None
            else:
                settling = int(bad[-1] + 1)
            xi_K = self.xi[-1] if self.xi is not None else self.xi_final
            if xi_K is None or xi_K.size == 0:
                oe_final = 0.0
            else:
                oe_final = float(np.linalg.norm(xi_K - self.v[-1][None, :], axis=1).max())
            return {
                "ise": ise,
                "final_abs_e": float(worst[-1]),
                "peak_abs_e": float(worst.max()),
                "settling_step": settling,
                "observer_error_final": oe_final,
            }

    # -- exactness (Lemma 1) -------------------------------------------------------------
    def prediction_errors(self) -> dict[tuple[int, int], Array]:
        """``|Xi_{i,r}(k) - xi_i(k + tau_{i,r})|`` per edge, shape ``(K+1,)``.

        Entries with ``k + tau_{i,r} > K`` (target not simulated) are ``nan``.
        """
        if self.xi is None:
            return {}
        tau = self.scenario.delays()
        out: dict[tuple[int, int], Array] = {}
        for (i, r), P in self.predictions.items():
            t = tau[(i, r)]
            err = np.full(self.steps + 1, np.nan)
            n = self.steps + 1 - t
            if n > 0:
                err[:n] = np.linalg.norm(P[:n] - self.xi[t:, i - 1], axis=1)
            out[(i, r)] = err
        return out

    def exactness(self) -> dict[tuple[int, int], int | None]:
        """``prediction_exact_from`` on every agent edge ``(i, r)`` (docs/theory.md#exactness-test).

        The smallest ``k0`` such that
        ``|Xi_{i,r}(k) - xi_i(k + tau_{i,r})| <= 1e-9 (1 + |xi_i(k + tau_{i,r})|)`` for every
        ``k0 <= k <= K - tau_{i,r}``; ``None`` if the test fails at ``k = K - tau_{i,r}`` (or
        the run is shorter than ``tau_{i,r}``). Lemma 1: ``<= T_i``. Empty unless ``exact``
        (with ``predictions`` recorded).
        """
        if self.xi is None:
            return {}
        tau = self.scenario.delays()
        out: dict[tuple[int, int], int | None] = {}
        for (i, r), P in sorted(self.predictions.items()):
            t = tau[(i, r)]
            n = self.steps + 1 - t
            if n <= 0:
                out[(i, r)] = None
                continue
            target = self.xi[t:, i - 1]
            err = np.linalg.norm(P[:n] - target, axis=1)
            ok = err <= EXACT_RTOL * (1.0 + np.linalg.norm(target, axis=1))
            if not ok[-1]:
                out[(i, r)] = None
                continue
            bad = np.nonzero(~ok)[0]
            out[(i, r)] = int(bad[-1] + 1) if bad.size else 0
        return out

    # -- summary and files ---------------------------------------------------------------
    def certificate(self) -> dict[str, Any] | None:
        """Lemma 1's certificate in numbers: how many edges are exact by ``T_i``, the worst.

        For every agent edge ``(i, r)``, ``prediction_exact_from`` ``k0`` is compared with
        ``T_i`` (Lemma 1: ``k0 <= T_i``); the margin is ``T_i - k0``. ``None`` unless the
        ``exact`` method ran with ``predictions`` recorded.

        Returns
        -------
        dict or None
            ``edges`` (agent edges), ``exact_by_T`` (``k0 <= T_i``), ``late`` (exact, but
            after ``T_i``: a violation of Lemma 1), ``never`` (not exact at ``K - tau``; also
            when the run is shorter than ``T_i + tau``), ``short`` (of those, runs too short
            to tell: ``K < T_i + tau_{i,r}``), ``worst_edge``, ``worst_margin``
            (smallest ``T_i - k0``; ``None`` if no edge is exact) and ``max_exact_from``.

        Examples
        --------
        >>> from predsync.scenarios import paper_example
        >>> from predsync.simulate import simulate
        >>> c = simulate(paper_example(steps=60), method="exact").certificate()
        >>> c["edges"], c["exact_by_T"], c["late"], c["never"], c["worst_margin"]
        (5, 5, 0, 0, 0)
        """
        if self.method != "exact" or "predictions" not in self.recorded or self.xi is None:
            return None
        T = self.analysis.T
        tau = self.scenario.delays()
        ex = self.exactness()
        by_T = late = never = short = 0
        worst: tuple[int, str] | None = None
        kmax = None
        for (i, r), k0 in ex.items():
            Ti = T.get(i)
            if k0 is None:
                never += 1
                if Ti is None or self.steps < Ti + tau[(i, r)]:
                    short += 1
                continue
            kmax = k0 if kmax is None else max(kmax, k0)
            margin = (Ti if Ti is not None else -1) - k0
            if margin >= 0:
                by_T += 1
            else:
                late += 1
            if worst is None or margin < worst[0]:
                worst = (margin, f"{i}->{r}")
        return {
            "edges": len(ex),
            "exact_by_T": by_T,
            "late": late,
            "never": never,
            "short": short,
            "worst_edge": None if worst is None else worst[1],
            "worst_margin": None if worst is None else worst[0],
            "max_exact_from": kmax,
        }

    def summary(self) -> dict[str, Any]:
        """The JSON summary of ``predsync run --json`` .

        Keys: ``scenario``, ``method``, ``controller``, ``engine``, ``steps``, ``N``,
        ``edges``, ``beta``, ``rho``, ``recorded``, the :meth:`metrics`, and for ``exact``
        with predictions recorded the :meth:`certificate` and ``prediction_exact_from``
        ``{"i->r": int or None}``; ``T`` and ``w`` ``{"i": int}`` over agents.

        Examples
        --------
        >>> from predsync.scenarios import paper_example
        >>> from predsync.simulate import simulate
        >>> s = simulate(paper_example(steps=60), method="exact").summary()
        >>> s["prediction_exact_from"]["1->3"], s["T"]["1"], s["w"]["1"], s["engine"]
        (4, 4, 21, 'batched')
        """
        an = self.analysis
        agents = range(1, self.scenario.N + 1)
        out: dict[str, Any] = {
            "scenario": self.scenario.name,
            "method": self.method,
            "controller": self.controller,
            "engine": self.engine,
            "steps": int(self.steps),
            "N": int(self.scenario.N),
            "edges": len(self.scenario.edges),
            "beta": float(self.design.beta),
            "rho": float(self.design.rho),
            "recorded": sorted(self.recorded),
        }
        out.update(self.metrics())
        cert = self.certificate()
        if cert is not None:
            out["certificate"] = cert
            out["prediction_exact_from"] = {
                f"{i}->{r}": k0 for (i, r), k0 in self.exactness().items()
            }
        out["T"] = {str(i): an.T.get(i) for i in agents}
        out["w"] = {str(i): an.w.get(i) for i in agents}
        return out

    def to_dataset(self):
        """The run as an ``xarray.Dataset`` (self-describing; see :meth:`to_netcdf`).

        Holds what was recorded (attribute ``recorded``): always ``v``, ``y``, ``e``,
        ``abs_e``; ``xi`` and ``observer_error`` with ``observers``; ``x_i``, ``u_i``
        (``xhat_i``) with ``states``; ``prediction_i_r`` with ``predictions``.
        """
        import xarray as xr

        from predsync import __version__

        sc = self.scenario
        K, N = self.steps, sc.N
        k = np.arange(K + 1, dtype=np.int32)
        agents = np.arange(1, N + 1, dtype=np.int32)
        data: dict[str, Any] = {
            "v": (("k", "q"), self.v, {"long_name": "exosystem state v(k)", "units": "1"}),
            "y": (("k", "agent", "p"), self.y, {"long_name": "output y_i = C_i x_i", "units": "1"}),
            "e": (
                ("k", "agent", "p"),
                self.e,
                {"long_name": "regulated output e_i = C_i x_i + F v", "units": "1"},
            ),
            "abs_e": (("k", "agent"), self.abs_e, {"long_name": "|e_i(k)| (Euclidean)"}),
        }
        if self.xi is not None:
            data["xi"] = (
                ("k", "agent", "q"),
                self.xi,
                {"long_name": "distributed observer xi_i(k), eq. (19)", "units": "1"},
            )
            data["observer_error"] = (
                ("k", "agent"),
                self.observer_error,
                {"long_name": "|xi_i(k) - v(k)|"},
            )
        for i in range(1, N + 1):
            if self.x is not None:
                data[f"x_{i}"] = (
                    ("k", f"n_{i}"),
                    self.x[i - 1],
                    {"long_name": f"state x_{i}(k) of agent {i}"},
                )
            if self.u is not None:
                data[f"u_{i}"] = (
                    ("k", f"m_{i}"),
                    self.u[i - 1],
                    {"long_name": f"input u_{i}(k) of agent {i}"},
                )
            if self.xhat is not None:
                data[f"xhat_{i}"] = (
                    ("k", f"n_{i}"),
                    self.xhat[i - 1],
                    {"long_name": f"Luenberger observer xhat_{i}(k) of agent {i}"},
                )
        errs = self.prediction_errors()
        exact = self.exactness()
        for (i, r), P in sorted(self.predictions.items()):
            tau = sc.delays()[(i, r)]
            k0 = exact.get((i, r))
            data[f"prediction_{i}_{r}"] = (
                ("k", "q"),
                P,
                {
                    "long_name": f"Xi_{{{i},{r}}}(k) sent by agent {i} to agent {r}, eq. (20)",
                    "delay": int(tau),
                    "prediction_exact_from": -1 if k0 is None else int(k0),
                },
            )
            data[f"prediction_error_{i}_{r}"] = (
                ("k",),
                errs[(i, r)],
                {"long_name": f"|Xi_{{{i},{r}}}(k) - xi_{i}(k + {tau})| (nan past K - tau)"},
            )
        m = self.metrics()
        attrs = {
            "title": f"predsync run: {sc.name}, method {self.method}, {self.controller} feedback",
            "scenario": sc.name,
            "method": self.method,
            "controller": self.controller,
            "engine": self.engine,
            "recorded": " ".join(sorted(self.recorded)),
            "steps": int(K),
            "N": int(N),
            "beta": float(self.design.beta),
            "rho": float(self.design.rho),
            "ise": m["ise"],
            "final_abs_e": m["final_abs_e"],
            "peak_abs_e": m["peak_abs_e"],
            "observer_error_final": m["observer_error_final"],
            "settling_step": -1 if m["settling_step"] is None else int(m["settling_step"]),
            "T": np.array([self.analysis.T.get(i, -1) for i in agents], dtype=np.int32),
            "w": np.array([self.analysis.w.get(i, -1) for i in agents], dtype=np.int32),
            "S": np.asarray(sc.exosystem.S, float).ravel(),
            "F": np.asarray(sc.exosystem.F, float).ravel(),
            "edges": " ".join(
                f"{e.source}->{e.target}:tau={e.delay}:a={e.weight:g}" for e in sc.edges
            ),
            "conventions": (
                "node 0 is the exosystem, agents 1..N; edge j->i: i receives from j with delay "
                "tau and weight a_ij; time k is a step index (dimensionless); states at k=0..K; "
                "S and F are stored row-major; -1 stands for 'none'"
            ),
            "source": f"predsync {__version__}",
        }
        coords = {"k": ("k", k, {"long_name": "time step"}), "agent": ("agent", agents)}
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def to_netcdf(self, path: str | Path) -> Path:
        """Write the run as netCDF (opens with plain ``xarray.open_dataset``), atomically.

        Heterogeneous ``x_i``, ``u_i`` (``xhat_i``) are separate variables with their own
        dimensions ``n_i``, ``m_i``. Uses netCDF4 if installed, else netCDF3 via scipy. The
        file is written to a temporary file beside ``path`` and renamed
        (:func:`predsync.fileio.atomic_path`), never held in memory as a whole.
        """
        from predsync.fileio import atomic_path

        ds = self.to_dataset()
        path = Path(path)
        try:
            import netCDF4  # noqa: F401

            engine = "netcdf4"
        except ImportError:
            engine = "scipy"
        with atomic_path(path) as tmp:
            ds.to_netcdf(tmp, engine=engine)
        return path

    def outputs_frame(self):
        """Outputs as a long ``pandas.DataFrame``: ``k, agent, y, e, v_1..v_q``.

        With ``p > 1`` outputs the columns are ``y_1..y_p`` and ``e_1..e_p``.
        """
        import pandas as pd

        K, N, p, q = self.steps, self.scenario.N, self.scenario.p, self.scenario.q
        kk = np.repeat(np.arange(K + 1), N)
        cols: dict[str, Any] = {"k": kk, "agent": np.tile(np.arange(1, N + 1), K + 1)}
        for name, arr in (("y", self.y), ("e", self.e)):
            flat = arr.reshape((K + 1) * N, p)
            if p == 1:
                cols[name] = flat[:, 0]
            else:
                for c in range(p):
                    cols[f"{name}_{c + 1}"] = flat[:, c]
        vv = np.repeat(self.v, N, axis=0)
        for c in range(q):
            cols[f"v_{c + 1}"] = vv[:, c]
        return pd.DataFrame(cols)

    def to_csv(self, path: str | Path) -> Path:
        """Write :meth:`outputs_frame` as CSV, atomically (in chunks, not as one string)."""
        from predsync.fileio import atomic_path

        with atomic_path(path) as tmp:
            self.outputs_frame().to_csv(tmp, index=False, float_format="%.17g", chunksize=100_000)
        return Path(path)
