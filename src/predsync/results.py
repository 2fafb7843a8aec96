"""Simulation results: trajectories, metrics, the exactness report, files.

:class:`SimulationResult` is the contract between the engines and everything downstream
(docs/architecture.md). For a run of ``K`` steps, states are stored at ``k = 0..K``.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from predsync.analysis import NetworkAnalysis
from predsync.design import Design
from predsync.model import Scenario

__all__ = ["EXACT_RTOL", "SETTLING_TOL", "SimulationResult"]

#: tolerance of the exactness test, ``|Xi - xi| <= EXACT_RTOL (1 + |xi|)``
#: (docs/theory.md#exactness-test)
EXACT_RTOL = 1e-9
#: ``settling_step``: first k after which ``max_i |e_i| < SETTLING_TOL`` stays
SETTLING_TOL = 1e-3

Array = np.ndarray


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
    xi : (K+1, N, q) array
        Distributed observers ``xi_i(k)`` (eq. (19)).
    x : list of N arrays (K+1, n_i)
        Agent states.
    xhat : list of N arrays (K+1, n_i) or None
        Luenberger observers (output feedback, Theorem 2).
    u : list of N arrays (K+1, m_i)
        Inputs ``u_i(k)``.
    y, e : (K+1, N, p) arrays
        Outputs ``C_i x_i`` and regulated outputs ``C_i x_i + F v``.
    predictions : dict ``{(i, r): (K+1, q) array}``
        ``Xi_{i,r}(k)`` as sent at ``k`` on agent-to-agent edges (``exact`` only).
    """

    scenario: Scenario
    design: Design
    analysis: NetworkAnalysis
    method: str
    controller: str
    steps: int
    v: Array
    xi: Array
    x: list[Array]
    xhat: list[Array] | None
    u: list[Array]
    y: Array
    e: Array
    predictions: dict[tuple[int, int], Array] = field(default_factory=dict)

    # -- metrics -------------------------------------------------------------------------
    @property
    def abs_e(self) -> Array:
        """``|e_i(k)|``, shape ``(K+1, N)``."""
        return np.linalg.norm(self.e, axis=2)

    @property
    def observer_error(self) -> Array:
        """``|xi_i(k) - v(k)|``, shape ``(K+1, N)``."""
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
        ae = self.abs_e
        worst = ae.max(axis=1) if ae.size else np.zeros(self.steps + 1)
        bad = np.nonzero(worst >= SETTLING_TOL)[0]
        if bad.size == 0:
            settling: int | None = 0
        elif bad[-1] >= self.steps:
            settling = None
        else:
            settling = int(bad[-1] + 1)
        oe = self.observer_error
        return {
            "ise": float(np.sum(ae**2)),
            "final_abs_e": float(worst[-1]),
            "peak_abs_e": float(worst.max()),
            "settling_step": settling,
            "observer_error_final": float(oe[-1].max()) if oe.size else 0.0,
        }

    # -- exactness (Lemma 1) -------------------------------------------------------------
    def prediction_errors(self) -> dict[tuple[int, int], Array]:
        """``|Xi_{i,r}(k) - xi_i(k + tau_{i,r})|`` per edge, shape ``(K+1,)``.

        Entries with ``k + tau_{i,r} > K`` (target not simulated) are ``nan``.
        """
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
        the run is shorter than ``tau_{i,r}``). Lemma 1: ``<= T_i``. Empty unless ``exact``.
        """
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
    def summary(self) -> dict[str, Any]:
        """The JSON summary of ``predsync run --json`` .

        Keys: ``scenario``, ``method``, ``controller``, ``steps``, ``beta``, ``rho``, the
        :meth:`metrics`, ``prediction_exact_from`` ``{"i->r": int or None}`` (``exact``
        only), ``T`` and ``w`` ``{"i": int}`` over agents.

        Examples
        --------
        >>> from predsync.scenarios import paper_example
        >>> from predsync.simulate import simulate
        >>> s = simulate(paper_example(steps=60), method="exact").summary()
        >>> s["prediction_exact_from"]["1->3"], s["T"]["1"], s["w"]["1"]
        (4, 4, 21)
        """
        an = self.analysis
        agents = range(1, self.scenario.N + 1)
        out: dict[str, Any] = {
            "scenario": self.scenario.name,
            "method": self.method,
            "controller": self.controller,
            "steps": int(self.steps),
            "N": int(self.scenario.N),
            "beta": float(self.design.beta),
            "rho": float(self.design.rho),
        }
        out.update(self.metrics())
        if self.method == "exact":
            out["prediction_exact_from"] = {
                f"{i}->{r}": k0 for (i, r), k0 in self.exactness().items()
            }
        out["T"] = {str(i): an.T.get(i) for i in agents}
        out["w"] = {str(i): an.w.get(i) for i in agents}
        return out

    def to_dataset(self):
        """The run as an ``xarray.Dataset`` (self-describing; see :meth:`to_netcdf`)."""
        import xarray as xr

        from predsync import __version__

        sc = self.scenario
        K, N = self.steps, sc.N
        k = np.arange(K + 1, dtype=np.int32)
        agents = np.arange(1, N + 1, dtype=np.int32)
        data: dict[str, Any] = {
            "v": (("k", "q"), self.v, {"long_name": "exosystem state v(k)", "units": "1"}),
            "xi": (
                ("k", "agent", "q"),
                self.xi,
                {"long_name": "distributed observer xi_i(k), eq. (19)", "units": "1"},
            ),
            "y": (("k", "agent", "p"), self.y, {"long_name": "output y_i = C_i x_i", "units": "1"}),
            "e": (
                ("k", "agent", "p"),
                self.e,
                {"long_name": "regulated output e_i = C_i x_i + F v", "units": "1"},
            ),
            "abs_e": (("k", "agent"), self.abs_e, {"long_name": "|e_i(k)| (Euclidean)"}),
            "observer_error": (
                ("k", "agent"),
                self.observer_error,
                {"long_name": "|xi_i(k) - v(k)|"},
            ),
        }
        for i in range(1, N + 1):
            xs = self.x[i - 1]
            data[f"x_{i}"] = ((("k", f"n_{i}")), xs, {"long_name": f"state x_{i}(k) of agent {i}"})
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
        dimensions ``n_i``, ``m_i``. Uses netCDF4 if installed, else netCDF3 via scipy.
        """
        from predsync.fileio import write_atomic

        ds = self.to_dataset()
        path = Path(path)
        try:
            import tempfile

            import netCDF4  # noqa: F401

            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
                t = Path(tmp) / path.name
                ds.to_netcdf(t, engine="netcdf4")
                t.replace(path)
        except ImportError:
            write_atomic(path, bytes(ds.to_netcdf(engine="scipy")))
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
        """Write :meth:`outputs_frame` as CSV, atomically."""
        from predsync.fileio import write_atomic

        buf = io.StringIO()
        self.outputs_frame().to_csv(buf, index=False, float_format="%.17g")
        write_atomic(path, buf.getvalue())
        return Path(path)
