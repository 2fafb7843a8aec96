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

from predsync.core.errors import NonFiniteError
from predsync.scenario.model import Scenario
from predsync.simulation.record import NetworkRecord
from predsync.theory.analysis import NetworkAnalysis
from predsync.theory.certificate import EXACT_RTOL, NEVER, errors_of_history, exactness_of_history
from predsync.theory.design import Design

__all__ = [
    "EXACT_RTOL",
    "SETTLING_TOL",
    "check_settle_tol",
    "settle_threshold",
    "SMALL_NETWORK_EDGES",
    "SimulationResult",
    "nonfinite_error",
    "first_nonfinite",
    "regulated_output",
]

#: ``settling_step``: first k after which ``max_i |e_i| < SETTLING_TOL`` stays (the default of
#: ``settle_tol``)
SETTLING_TOL = 1e-3
#: ``predsync run`` prints the per-edge certificate for networks of at most this many edges
SMALL_NETWORK_EDGES = 20
#: every variable a run can record
ALL_RECORDED = frozenset({"outputs", "states", "observers", "predictions"})

Array = np.ndarray


def regulated_output(scenario: Scenario, y: Array, v: Array) -> Array:
    """``e_i = y_i + F_i v`` for every agent: ``(rows, N, p)`` from ``y``, ``(rows, N, p)``, and
    ``v``, ``(rows, q)``.

    ``F_i`` is the agent's reference map (:meth:`~predsync.scenario.model.Scenario.reference_map`;
    the exosystem's ``F`` when the agent gives none). When no agent has its own ``F`` this
    is ``y + (v F^T)`` broadcast over the agents, as before per-agent references existed.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> sc = paper_example()
    >>> e = regulated_output(sc, np.zeros((1, 4, 1)), np.array([[1.0, 2.0]]))
    >>> e[0, :, 0].tolist()
    [-2.0, -2.0, -2.0, -2.0]
    """
    F = np.asarray(scenario.exosystem.F, dtype=float)
    own = [i for i, ag in enumerate(scenario.agents) if ag.F is not None]
    e = y + (v @ F.T)[:, None, :]
    for i in own:
        Fi = np.asarray(scenario.agents[i].F, dtype=float)
        e[:, i, :] = y[:, i, :] + v @ Fi.T
    return e


def check_settle_tol(value: Any, where: str = "settle_tol") -> float | str:
    """A settling tolerance: an absolute bound on ``max_i |e_i|`` (a number > 0), or a
    fraction of the run's peak ``|e|`` written as a percentage (``"2%"``).

    Examples
    --------
    >>> check_settle_tol(0.01), check_settle_tol("2%"), check_settle_tol("0.05")
    (0.01, '2%', 0.05)
    >>> check_settle_tol(0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: settle_tol: expected a number > 0 (absolute) or a ...
    """
    from predsync.core.errors import PredsyncError
    from predsync.core.validation import is_number

    expected = (
        f"{where}: expected a number > 0 (absolute) or a percentage of the peak |e| such as 2%, "
        f"got {value!r}"
    )
    if isinstance(value, str):
        text = value.strip()
        try:
            num = float(text[:-1] if text.endswith("%") else text)
        except ValueError:
            raise PredsyncError(expected) from None
        if not (np.isfinite(num) and num > 0 and (num < 100 or not text.endswith("%"))):
            raise PredsyncError(expected)
        return f"{num:g}%" if text.endswith("%") else num
    if not is_number(value) or not (np.isfinite(float(value)) and float(value) > 0):
        raise PredsyncError(expected)
    return float(value)


def settle_threshold(settle_tol: float | str, peak: float) -> float:
    """The absolute threshold of ``settle_tol`` (:func:`check_settle_tol`) for a run whose
    peak ``|e|`` is ``peak``.

    Examples
    --------
    >>> settle_threshold(1e-3, 5.0), settle_threshold("2%", 5.0)
    (0.001, 0.1)
    """
    if isinstance(settle_tol, str):
        return float(settle_tol.rstrip("%")) / 100.0 * float(peak)
    return float(settle_tol)


def settle_text(settle_tol: float | str) -> str:
    """``settle_tol`` as the summaries print it: ``1e-3``, ``2% of the peak``.

    Examples
    --------
    >>> settle_text(1e-3), settle_text(0.05), settle_text("2%")
    ('1e-3', '0.05', '2% of peak')
    """
    if isinstance(settle_tol, str):
        return f"{settle_tol} of peak"
    if 0 < settle_tol < 1e-2:
        return np.format_float_scientific(settle_tol, trim="-", exp_digits=1)
    return f"{settle_tol:g}"


def _time_attrs(dt: float | None, fine: bool = False) -> dict[str, str]:
    """CF attributes of a time coordinate (seconds from the start of the run, or steps)."""
    if dt is None:
        return {"long_name": "time in sampling periods (the scenario gives no dt)", "units": "1"}
    what = "time between the samples" if fine else "sample time t = k dt"
    return {"long_name": f"{what}, from the start of the run", "units": "s", "axis": "T"}


def _agent_coordinate(sc: Scenario) -> Array:
    """The ``agent`` coordinate: the names when every agent has a distinct one, else 1..N."""
    names = [a.name for a in sc.agents]
    if all(isinstance(n, str) for n in names) and len(set(names)) == len(names):
        return np.array(names, dtype=object)
    return np.arange(1, sc.N + 1, dtype=np.int32)


def _edge_coords(sc: Scenario) -> dict[str, Any]:
    E = len(sc.edges)
    out: dict[str, Any] = {
        "edge": ("edge", np.arange(E, dtype=np.int32), {"long_name": "edge (scenario order)"}),
        "edge_from": (
            "edge",
            np.array([e.source for e in sc.edges], dtype=np.int32),
            {"long_name": "sender j (0: the exosystem)"},
        ),
        "edge_to": (
            "edge",
            np.array([e.target for e in sc.edges], dtype=np.int32),
            {"long_name": "receiver i"},
        ),
        "delay": (
            "edge",
            np.array([e.delay for e in sc.edges], dtype=np.int32),
            {"long_name": "delay tau_{j,i}", "units": "steps"},
        ),
    }
    if sc.dt is not None:
        out["delay_s"] = (
            "edge",
            np.array([e.delay * sc.dt for e in sc.edges]),
            {"long_name": "delay tau_{j,i} dt", "units": "s"},
        )
    labels = sc.labels()
    if labels:  # the graph's labels of sender and receiver, beside their numbers
        for key, attr, what in (("edge_from_label", "source", "sender"), ("edge_to_label",
                                "target", "receiver")):  # fmt: skip
            out[key] = (
                "edge",
                np.array(
                    [labels.get(getattr(e, attr), str(getattr(e, attr))) for e in sc.edges],
                    dtype=object,
                ),  # fmt: skip
                {"long_name": f"{what}'s label (its number where it has none)"},
            )
    return out


def _padded(rows: list[Array], length: int) -> Array:
    """``N`` arrays ``(length, n_i)`` as one ``(length, N, max n_i)`` array, ``nan``-padded."""
    width = max((r.shape[1] for r in rows), default=0)
    out = np.full((length, len(rows), width), np.nan)
    for i, r in enumerate(rows):
        out[:, i, : r.shape[1]] = r
    return out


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
        The inputs (:class:`~predsync.scenario.model.Scenario`,
        :class:`~predsync.theory.design.Design`,
        :class:`~predsync.theory.analysis.NetworkAnalysis`).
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
    network : NetworkRecord or None
        The realization and what every receiver used (docs/networks.md); ``None`` for
        ``delay-free`` (no channel).
    exact_from : dict ``{(i, r): int or None}`` or None
        ``prediction_exact_from`` tested during the run (:class:`predsync.theory.certificate.
        Certifier`) when the predictions were not recorded (``simulate(..., certify=True)``);
        ``None``: not tested during the run (:meth:`exactness` tests the recorded ones).
    intersample : predsync.simulation.intersample.Intersample or None
        The continuous plants on ``M`` sub-steps per period (``simulate(..., intersample=M)``).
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
    network: NetworkRecord | None = None
    intersample: Any = None
    exact_from: dict[tuple[int, int], int | None] | None = None
    #: the settling tolerance of :meth:`metrics` (:func:`check_settle_tol`)
    settle_tol: float | str = SETTLING_TOL
    #: the inputs the plants received, ``sat(u) + w`` (``states`` recorded and a plant that
    #: saturates or is disturbed, :mod:`predsync.simulation.plants`; else ``None``: ``u``)
    u_applied: list[Array] | None = None
    #: the run's plants (:class:`predsync.simulation.plants.Plants`; ``None``: the models)
    plants: Any = None

    # -- checks --------------------------------------------------------------------------
    def check_finite(self) -> None:
        """Raise :class:`~predsync.core.errors.NonFiniteError` if an output or a metric is not
        finite.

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
    def reference(self) -> Array:
        """The reference output ``r_i(k) = -F_i v(k)`` each agent tracks, ``(K+1, N, p)``:
        ``e_i = y_i - r_i`` (``F_i`` the agent's reference map)."""
        return 0.0 - regulated_output(self.scenario, np.zeros_like(self.y), self.v)  # no -0.0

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
            which ``max_i |e_i| < settle_tol`` for good (``None`` if never; ``settle_tol``
            the result's, default ``1e-3``, or a percentage of the peak) and ``settle_tol``
            (the absolute threshold used); ``observer_error_final`` =
            ``max_i |xi_i(K) - v(K)|``; with ``dt``, ``ise_s`` = ``dt * ise``, the integral
            ``int |e(t)|^2 dt`` of the sampled error by the rectangle rule over
            ``[0, (K + 1) dt)`` (seconds times the square of the output's unit).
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
            tol = settle_threshold(self.settle_tol, float(worst.max()) if rows else 0.0)
            bad = np.nonzero(~(worst < tol))[0]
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
            out = {
                "ise": ise,
                "final_abs_e": float(worst[-1]),
                "peak_abs_e": float(worst.max()),
                "settling_step": settling,
                "observer_error_final": oe_final,
                "settle_tol": tol,
            }
            if self.scenario.dt is not None:
                out["ise_s"] = ise * float(self.scenario.dt)
            return out

    # -- exactness (Lemma 1) -------------------------------------------------------------
    def _horizon_of(self) -> dict[tuple[int, int], int]:
        """``tau_bar_{i,r}`` per edge: the step the recorded prediction ``Xi_{i,r}(k) =
        Z_i(k, tau_bar_{i,r})`` looks ahead (``tau_{i,r}`` in the ideal network)."""
        return self.analysis.bounds or self.scenario.delays()

    def prediction_errors(self) -> dict[tuple[int, int], Array]:
        """``|Xi_{i,r}(k) - xi_i(k + tau_bar_{i,r})|`` per edge, shape ``(K+1,)``.

        ``tau_bar = tau`` in the ideal network (docs/networks.md). Entries with
        ``k + tau_bar_{i,r} > K`` (target not simulated) are ``nan``.
        """
        if self.xi is None or not self.predictions:
            return {}
        keys, horizon, source = self._history_edges()
        err = errors_of_history([self.predictions[key] for key in keys], horizon, source, self.xi)
        return {key: err[:, n] for n, key in enumerate(keys)}

    def _history_edges(self) -> tuple[list[tuple[int, int]], Array, Array]:
        """The edges of the recorded predictions (sorted), their horizons and senders."""
        tau = self._horizon_of()
        keys = sorted(self.predictions)
        horizon = np.array([tau[key] for key in keys], dtype=np.int64)
        return keys, horizon, np.array([i for i, _ in keys], dtype=np.int64)

    def exactness(self, labels: bool = False) -> dict[tuple[Any, Any], int | None]:
        """``prediction_exact_from`` on every agent edge ``(i, r)`` (docs/theory.md#exactness-test).

        ``labels=True`` keys the edges by the agents' labels (``("a", "c")``; a node without a
        label keeps its number) instead of their numbers.

        The smallest ``k0`` such that
        ``|Xi_{i,r}(k) - xi_i(k + tau_{i,r})| <= 1e-9 (1 + |xi_i(k + tau_{i,r})|)`` for every
        ``k0 <= k <= K - tau_{i,r}``; ``None`` if the test fails at ``k = K - tau_{i,r}`` (or
        the run is shorter than ``tau_{i,r}``). Lemma 1: ``<= T_i``. Empty unless ``exact``
        with ``predictions`` recorded (:func:`predsync.theory.certificate.exactness_of_history`) or
        tested during the run (``exact_from``). Under design bounds ``tau_bar`` takes the place of
        ``tau`` (docs/networks.md, "The certificate, extended").
        """
        out = self._exactness()
        if not labels:
            return out
        names = self.scenario.labels()
        return {(names.get(i, i), names.get(r, r)): k0 for (i, r), k0 in out.items()}

    def _exactness(self) -> dict[tuple[Any, Any], int | None]:
        if self.exact_from is not None:
            return dict(self.exact_from)
        if self.xi is None or not self.predictions:
            return {}
        keys, horizon, source = self._history_edges()
        k0 = exactness_of_history([self.predictions[key] for key in keys], horizon, source, self.xi)
        return {key: (None if k == NEVER else int(k)) for key, k in zip(keys, k0, strict=True)}

    # -- summary and files ---------------------------------------------------------------
    def certificate(self) -> dict[str, Any] | None:
        """Lemma 1's certificate in numbers: how many edges are exact by ``T_i``, the worst.

        For every agent edge ``(i, r)``, ``prediction_exact_from`` ``k0`` is compared with
        ``T_i`` (Lemma 1: ``k0 <= T_i``); the margin is ``T_i - k0``. ``None`` unless the
        ``exact`` method ran with ``predictions`` recorded or tested during the run.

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
        >>> from predsync.scenario.builtin import paper_example
        >>> from predsync.simulation.simulate import simulate
        >>> c = simulate(paper_example(steps=60), method="exact").certificate()
        >>> c["edges"], c["exact_by_T"], c["late"], c["never"], c["worst_margin"]
        (5, 5, 0, 0, 0)
        """
        if not self._certified():
            return None
        return self._certificate_of(self.exactness())

    def _certified(self) -> bool:
        """Whether the run has Lemma 1's certificate: ``exact``, and its predictions recorded
        or tested during the run."""
        if self.method != "exact":
            return False
        return self.exact_from is not None or (
            "predictions" in self.recorded and self.xi is not None
        )

    def _claim_T(self) -> dict[int, int]:
        """The exactness time the claim gives each agent: ``T_i`` (Lemma 1, under the
        bounds), or with counters aligned from the traffic ``T'_i`` (docs/networks.md)."""
        T = self.analysis.T
        net = self.network
        if net is None or not net.estimating:
            return T
        claim = net.claim_T()
        return {i: claim.get(i, t) for i, t in T.items()}

    def _certificate_of(self, ex: dict[tuple[int, int], int | None]) -> dict[str, Any]:
        """:meth:`certificate` from :meth:`exactness`'s ``ex``."""
        from predsync.theory.certificate import MIN_SAMPLES, comparable_samples

        T = self._claim_T()
        tau = self._horizon_of()
        by_T = late = never = short = 0
        worst: tuple[int, str] | None = None
        kmax = None
        few: list[str] = []
        for (i, r), k0 in ex.items():
            Ti = T.get(i)
            if k0 is None:
                never += 1
                if Ti is None or self.steps < Ti + tau[(i, r)]:
                    short += 1
                continue
            if comparable_samples(k0, tau[(i, r)], self.steps) < MIN_SAMPLES:
                few.append(f"{i}->{r}")  # exact on too few steps to tell: not counted as exact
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
            "not_enough_samples": len(few),
            "not_enough_samples_edges": few,
            "min_samples": MIN_SAMPLES,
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
        >>> from predsync.scenario.builtin import paper_example
        >>> from predsync.simulation.simulate import simulate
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
        out["settle_tol_spec"] = self.settle_tol
        if self._certified():
            ex = self.exactness()
            out["certificate"] = self._certificate_of(ex)
            out["prediction_exact_from"] = {f"{i}->{r}": k0 for (i, r), k0 in ex.items()}
        out["T"] = {str(i): an.T.get(i) for i in agents}
        if self.network is not None and self.network.estimating:
            claim = self._claim_T()
            out["T_claim"] = {str(i): claim.get(i) for i in agents}
        out["w"] = {str(i): an.w.get(i) for i in agents}
        names = self.scenario.labels()
        if names:  # the graph's labels of the nodes the keys "j->i" number
            out["labels"] = {str(n): lab for n, lab in sorted(names.items())}
        if self.scenario.dt is not None:
            out["dt"] = float(self.scenario.dt)
            settle = out["settling_step"]
            out["settling_time"] = None if settle is None else settle * self.scenario.dt
        if self.intersample is not None:
            fine = self.intersample.summary()
            out["intersample"] = fine
            if fine.get("agents"):
                out["settled_between_samples"] = bool(
                    fine["steady_abs_e_between"] < out["settle_tol"]
                )
        if self.design.warnings:
            out["warnings"] = list(self.design.warnings)
        out.update(self.network_summary())
        return out

    def guarantee(self) -> str | None:
        """Which guarantee holds, in one line (docs/networks.md#exactness-under-bounded-jitter).

        Within the bound: predictions are exact from ``T_i`` computed with ``tau_bar`` and no
        fill is used (the claim; ``prediction_exact_from`` shows from which step). Beyond it:
        no guarantee, and the reasons. ``None`` for ``delay-free`` (no channel).

        Examples
        --------
        >>> from predsync.scenario.builtin import paper_example
        >>> from predsync.simulation.simulate import simulate
        >>> simulate(paper_example(steps=60)).guarantee()
        'within the bound: exact from T_i(tau_bar) with no fill (Lemma 1, docs/networks.md)'
        """
        net = self.network
        if net is None:
            return None
        from predsync.theory.certificate import GUARANTEE as holds

        ad = net.adaptive
        if ad is not None and ad.changed() and not net.within_bound():
            return _replanned(net, net.why_not())
        if net.within_bound():
            if not net.estimating:
                return f"within the bound: {holds}"
            if self._claim_T() == self.analysis.T:
                return f"within the bound, counters aligned from the traffic: {holds}"
            return (
                "within the bound, counters aligned from the traffic: exact from "
                "T'_i = max(T_i(tau_bar), alignment) with no fill (docs/networks.md)"
            )
        return "beyond the bound, no guarantee: " + "; ".join(net.why_not())

    def network_summary(self) -> dict[str, Any]:
        """The network part of :meth:`summary` (docs/networks.md; empty for ``delay-free``).

        Keys: ``receive``, ``send``, ``realization`` (``ideal``, ``seed N`` or the replayed
        file), ``lost_messages``, ``within_bound``, ``guarantee`` (:meth:`guarantee`),
        ``fill_steps`` and ``max_age`` ``{"j->i": int}`` over every edge (``max_age``
        ``None``: nothing used), ``outside_bound`` ``{"j->i": steps}`` (only edges with some),
        ``within_bound`` (the claim's hypothesis held: every message used from
        ``k = tau_bar`` on was ``tau..tau_bar`` old, stamps read without clock offsets, policy
        ``freshest`` or ``playout``) and ``bounds`` ``{"j->i": tau_bar}`` where it differs
        from the delay.
        """
        net = self.network
        if net is None:
            return {}
        labels = [f"{e.source}->{e.target}" for e in self.scenario.edges]
        fills = net.fill_steps()
        ages = net.max_age()
        outside = net.outside_bound()
        return {
            "receive": net.receive,
            "send": net.send,
            "realization": net.realization.source,
            "lost_messages": int(net.realization.lost().sum()),
            "within_bound": bool(net.within_bound()),
            "guarantee": self.guarantee(),
            "fill_steps": {lb: int(n) for lb, n in zip(labels, fills, strict=True)},
            "max_age": {
                lb: (int(a) if a >= 0 else None) for lb, a in zip(labels, ages, strict=True)
            },
            "outside_bound": {lb: int(n) for lb, n in zip(labels, outside, strict=True) if n},
            "bounds": {
                lb: ch.bound
                for lb, ch in zip(labels, net.channels, strict=True)
                if ch.bound != ch.delay
            },
            **_learned_and_replanned(net),
        }

    # -- time ----------------------------------------------------------------------------
    @property
    def dt(self) -> float | None:
        """The sampling period in seconds (``None``: the scenario counts steps only)."""
        return self.scenario.dt

    @property
    def time(self) -> Array:
        """The sample times: ``k dt`` in seconds with ``dt``, else ``k``; shape ``(K+1,)``."""
        from predsync.scenario.timebase import time_of

        return time_of(self.steps, self.dt)

    # -- the dataset ---------------------------------------------------------------------
    def to_dataset(self):
        """The run as one compact ``xarray.Dataset`` (docs/results.md).

        Dimensions ``k`` (with the coordinate ``time``: seconds when the scenario has
        ``dt``, else steps), ``agent`` (labels when every agent has a distinct name, else
        ``1..N``; ``agent_number`` is always ``1..N``), ``state`` and ``input`` (padded to the
        largest ``n_i``, ``m_i``, with ``state_mask``, ``input_mask``), ``output`` (``p``),
        ``exo_state`` (``q``) and ``edge`` (the scenario's edges in order, coordinates
        ``edge_from``, ``edge_to``, ``delay``). Variables: always ``v``, ``y``, ``e``,
        ``abs_e``; with ``observers`` ``xi`` and ``observer_error``; with ``states`` ``x``,
        ``u`` (``xhat``); with ``predictions`` ``prediction`` (``nan`` on edges from the
        exosystem, which send ``S^h v``), ``prediction_error`` and ``prediction_exact_from``;
        with an inter-sample run (``simulate(..., intersample=M)``) ``e_fine``, ``y_fine``,
        ``x_fine``, ``v_fine`` on the dimension ``fine`` (coordinate ``time_fine``, seconds).
        Attributes follow CF: ``units``, ``long_name``.
        """
        import xarray as xr

        from predsync import __version__

        sc = self.scenario
        K, N, q = self.steps, sc.N, sc.q
        dt = sc.dt
        one = {"units": "1"}
        coords: dict[str, Any] = {
            "k": ("k", np.arange(K + 1, dtype=np.int32), {"long_name": "time step k"}),
            "time": ("k", self.time.astype(float), _time_attrs(dt)),
            "agent": ("agent", _agent_coordinate(sc), {"long_name": "agent (label or number)"}),
            "agent_number": (
                "agent",
                np.arange(1, N + 1, dtype=np.int32),
                {"long_name": "agent number i (1..N; node 0 is the exosystem)"},
            ),
            "n_state": (
                "agent",
                np.array([a.n for a in sc.agents], np.int32),
                {"long_name": "n_i"},
            ),
            "n_input": (
                "agent",
                np.array([a.m for a in sc.agents], np.int32),
                {"long_name": "m_i"},
            ),
            "continuous": (
                "agent",
                np.array([a.continuous for a in sc.agents], dtype=bool),
                {"long_name": "agent given in continuous time (discretized by zero-order hold)"},
            ),
        }
        coords.update(_edge_coords(sc))
        data: dict[str, Any] = {
            "v": (("k", "exo_state"), self.v, {"long_name": "exosystem state v(k)", **one}),
            "y": (
                ("k", "agent", "output"),
                self.y,
                {"long_name": "output y_i = C_i x_i", **one},
            ),
            "e": (
                ("k", "agent", "output"),
                self.e,
                {"long_name": "regulated output e_i = C_i x_i + F_i v", **one},
            ),
            "abs_e": (("k", "agent"), self.abs_e, {"long_name": "|e_i(k)| (Euclidean)", **one}),
            "reference": (
                ("k", "agent", "output"),
                self.reference,
                {"long_name": "reference output r_i = -F_i v (e_i = y_i - r_i)", **one},
            ),
            "F": (
                ("agent", "output", "exo_state"),
                np.stack([np.asarray(sc.reference_map(i), float) for i in range(1, N + 1)]),
                {"long_name": "reference map F_i of agent i (e_i = C_i x_i + F_i v)", **one},
            ),
        }
        if self.xi is not None:
            data["xi"] = (
                ("k", "agent", "exo_state"),
                self.xi,
                {"long_name": "distributed observer xi_i(k), eq. (19)", **one},
            )
            data["observer_error"] = (
                ("k", "agent"),
                self.observer_error,
                {"long_name": "|xi_i(k) - v(k)|", **one},
            )
        pads = {"x": "state", "xhat": "state", "u": "input", "u_applied": "input"}
        names = {
            "x": "agent state x_i(k) (padded with nan beyond n_i)",
            "xhat": "Luenberger observer xhat_i(k) (padded with nan beyond n_i)",
            "u": "input u_i(k), held over [k dt, (k+1) dt) (padded with nan beyond m_i)",
            "u_applied": "input the plant received, sat(u_i) + w_i (padded with nan beyond m_i)",
        }
        for key, dim in pads.items():
            rows = getattr(self, key)
            if rows is None:
                continue
            data[key] = (
                ("k", "agent", dim),
                _padded(rows, K + 1),
                {"long_name": names[key], **one},
            )
        if self.x is not None or self.u is not None:
            n = np.array([a.n for a in sc.agents])
            m_i = np.array([a.m for a in sc.agents])
            data["state_mask"] = (
                ("agent", "state"),
                np.arange(max(n)) < n[:, None],
                {"long_name": "true where state entry j exists (j < n_i)"},
            )
            data["input_mask"] = (
                ("agent", "input"),
                np.arange(max(m_i)) < m_i[:, None],
                {"long_name": "true where input entry j exists (j < m_i)"},
            )
        if self.predictions:
            E = len(sc.edges)
            P = np.full((K + 1, E, q), np.nan)
            err = np.full((K + 1, E), np.nan)
            k0s = np.full(E, -1, dtype=np.int32)
            errs = self.prediction_errors()
            exact = self.exactness()
            for n_e, e in enumerate(sc.edges):
                edge = (e.source, e.target)
                if edge in self.predictions:
                    P[:, n_e] = self.predictions[edge]
                    if edge in errs:
                        err[:, n_e] = errs[edge]
                    k0 = exact.get(edge)
                    k0s[n_e] = -1 if k0 is None else int(k0)
            data["prediction"] = (
                ("k", "edge", "exo_state"),
                P,
                {
                    "long_name": "Xi_{i,r}(k) sent by agent i to agent r at k, eq. (20) "
                    "(nan on edges from the exosystem)",
                    **one,
                },
            )
            data["prediction_error"] = (
                ("k", "edge"),
                err,
                {"long_name": "|Xi_{i,r}(k) - xi_i(k + tau_{i,r})| (nan past K - tau)", **one},
            )
            data["prediction_exact_from"] = (
                ("edge",),
                k0s,
                {
                    "long_name": "smallest k0 with the prediction exact for k0 <= k <= K - tau "
                    "(docs/theory.md#exactness-test; -1: never or not an agent edge)",
                    "units": "steps",
                },
            )
        fine = self.intersample
        if fine is not None:
            coords["time_fine"] = ("fine", fine.time, _time_attrs(dt, fine=True))
            data["v_fine"] = (("fine", "exo_state"), fine.v, {"long_name": "v(t)", **one})
            data["y_fine"] = (
                ("fine", "agent", "output"),
                fine.y,
                {"long_name": "y_i(t) between the samples (nan for discrete agents)", **one},
            )
            data["e_fine"] = (
                ("fine", "agent", "output"),
                fine.e,
                {"long_name": "e_i(t) = C_i x_i(t) + F_i v(t) between the samples", **one},
            )
            data["x_fine"] = (
                ("fine", "agent", "state"),
                _padded(fine.x, fine.time.size),
                {"long_name": "x_i(t) under the held input u_i(k), exact", **one},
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
            "settle_tol": float(m["settle_tol"]),
            "T": np.array([self.analysis.T.get(i, -1) for i in range(1, N + 1)], dtype=np.int32),
            "w": np.array([self.analysis.w.get(i, -1) for i in range(1, N + 1)], dtype=np.int32),
            "S": np.asarray(sc.exosystem.S, float).ravel(),
            "F": np.asarray(sc.exosystem.F, float).ravel(),
            "conventions": (
                "node 0 is the exosystem, agents 1..N (agent_number); edge j->i: i receives from "
                "j with delay tau (steps) and weight a_ij; states at k=0..K, time = k dt; x, u "
                "are padded with nan (state_mask, input_mask); S and F are stored row-major; -1 "
                "stands for 'none'"
            ),
            "source": f"predsync {__version__}",
        }
        if dt is not None:
            attrs["dt"] = float(dt)
            attrs["ise_s"] = float(m["ise_s"])
            attrs["settling_time"] = (
                -1.0 if m["settling_step"] is None else float(m["settling_step"] * dt)
            )
        if fine is not None:
            attrs["intersample"] = int(fine.M)
        ds = xr.Dataset(data, coords=coords, attrs=attrs).set_xindex("time")
        return self._network_dataset(ds)

    def _network_dataset(self, ds):
        """The network variables of docs/networks.md added to the run's dataset.

        ``message_delay(edge, k)`` (the realization: arrival step minus send step, ``-1``
        lost), ``message_age(edge, k)`` (the age the receiver read the message it used at,
        ``-1``: none) and ``fill(edge, k)``, with coordinates ``edge_from``, ``edge_to`` and
        ``edge_bound`` (``tau_bar``) in the scenario's edge order; attributes ``receive``,
        ``send``, ``realization``, ``within_bound``. Over the ideal network (every message
        ``tau`` late, ``tau_bar = tau``, no clock offsets) only the attributes: the
        variables would repeat the delays. Nothing for ``delay-free``.
        """
        net = self.network
        if net is None:
            return ds
        ds.attrs.update(
            receive=net.receive,
            send=net.send,
            realization=net.realization.source,
            within_bound=int(net.within_bound()),
        )
        if net.ideal():
            return ds
        ds["message_delay"] = (
            ("edge", "k"),
            net.realization.message_delay,
            {"long_name": "delay of the message sent at k: arrival step - k (-1: lost)",
             "units": "steps"},
        )  # fmt: skip
        lat = net.realization.latency_s
        if lat is not None:  # channels drawn in seconds (docs/time.md#physical-channels)
            ds["message_latency_s"] = (
                ("edge", "k"),
                lat,
                {"long_name": "latency of the message sent at k, drawn in seconds (nan: lost, "
                 "or an edge drawn in steps); message_delay is its first sampling instant at "
                 "or after arrival", "units": "s"},
            )  # fmt: skip
        ds["message_age"] = (
            ("edge", "k"),
            net.ages().T,
            {"long_name": "age (receiver's clock - stamp) of the message used at k (-1: none)",
             "units": "steps"},
        )  # fmt: skip
        ds["fill"] = (
            ("edge", "k"),
            net.fills().T.astype(np.int8),
            {"long_name": "1 if the receiver filled entries by S at k", "units": "1"},
        )
        ds = ds.assign_coords(
            edge_bound=(
                "edge",
                np.array([ch.bound for ch in net.channels], dtype=np.int32),
                {"long_name": "design bound tau_bar_{j,i}", "units": "steps"},
            ),
        )
        return ds

    # -- display -------------------------------------------------------------------------
    def _headline(self) -> dict[str, Any]:
        sc = self.scenario
        m = self.metrics()
        settle = m["settling_step"]
        when = "never"
        if settle is not None:
            when = f"k = {settle}" + ("" if sc.dt is None else f" (t = {settle * sc.dt:.4g} s)")
        span = f"K = {self.steps} steps"
        if sc.dt is not None:
            span += f" of dt = {sc.dt:g} s ({self.steps * sc.dt:.4g} s)"
        return {
            "title": f"SimulationResult: {sc.name}, method {self.method}, {self.controller} "
            f"feedback, engine {self.engine}",
            "span": f"{span}, N = {sc.N} agents, {len(sc.edges)} edges",
            "ise": m["ise"],
            "peak": m["peak_abs_e"],
            "final": m["final_abs_e"],
            "settled": when,
            "settle_tol": settle_text(self.settle_tol),
            "ise_s": m.get("ise_s"),
            "recorded": ", ".join(sorted(self.recorded)),
            "intersample": None if self.intersample is None else int(self.intersample.M),
        }

    def __repr__(self) -> str:
        h = self._headline()
        extra = "" if h["intersample"] is None else f"; intersample M = {h['intersample']}"
        return (
            f"<{h['title']}; {h['span']}; ISE {h['ise']:.6g}, peak |e| {h['peak']:.4g}, "
            f"|e| < {settle_text(self.settle_tol)} from {h['settled']}; recorded "
            f"{h['recorded']}{extra}>"
        )

    def _repr_html_(self) -> str:
        from predsync.core.templates import environment

        template = environment("predsync.simulation").get_template("result.html.j2")
        return template.render(h=self._headline())

    def plot(self, agents=None, k_max: int | None = None):
        """The run at a glance (outputs and references, ``|e|``, ``|xi - v|``) as a matplotlib
        Figure (:func:`predsync.simulation.plotting.plot_result`; docs/results.md)."""
        from predsync.simulation.plotting import plot_result

        return plot_result(self, agents=agents, k_max=k_max)

    def to_netcdf(self, path: str | Path) -> Path:
        """Write the run as netCDF (opens with plain ``xarray.open_dataset``), atomically.

        The layout of :meth:`to_dataset` (heterogeneous ``x``, ``u`` padded with ``nan`` and
        masked; agent labels as text). Uses netCDF4 if installed, else netCDF3 via scipy. The
        file is written to a temporary file beside ``path`` and renamed
        (:func:`predsync.core.fileio.atomic_path`), never held in memory as a whole.
        """
        from predsync.core.fileio import atomic_path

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
        """Outputs as a long ``pandas.DataFrame``: ``k, agent, y, e, reference, v_1..v_q`` (and
        ``time`` in seconds after ``k`` when the scenario has ``dt``).

        ``agent`` holds the agents' labels when every agent has a distinct one (as the
        Dataset's ``agent`` coordinate; ``agent_number`` then holds ``1..N``), else ``1..N``.
        ``reference`` is ``-F_i v`` (``e = y - reference``). With ``p > 1`` outputs the
        columns are ``y_1..y_p``, ``e_1..e_p`` and ``reference_1..reference_p``.
        """
        import pandas as pd

        K, N, p, q = self.steps, self.scenario.N, self.scenario.p, self.scenario.q
        kk = np.repeat(np.arange(K + 1), N)
        cols: dict[str, Any] = {"k": kk}
        if self.scenario.dt is not None:
            cols["time"] = kk * self.scenario.dt
        agent = _agent_coordinate(self.scenario)
        cols["agent"] = np.tile(agent, K + 1)
        if agent.dtype == object:
            cols["agent_number"] = np.tile(np.arange(1, N + 1), K + 1)
        for name, arr in (("y", self.y), ("e", self.e), ("reference", self.reference)):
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
        from predsync.core.fileio import atomic_path

        with atomic_path(path) as tmp:
            self.outputs_frame().to_csv(tmp, index=False, float_format="%.17g", chunksize=100_000)
        return Path(path)


def _learned_and_replanned(net: NetworkRecord) -> dict[str, Any]:
    """The summary keys of the counters (``clock``), the re-planned horizons
    (``horizons``) and the bounds learned (``suggested_bound``, ``bound_suggestions``),
    where there are any (docs/networks.md)."""
    out: dict[str, Any] = {}
    clock = net.clock_summary()
    if clock is not None:
        out["clock"] = clock
    horizons = net.adaptive_summary()
    if horizons is not None:
        out["horizons"] = horizons
    learned = net.suggested_bounds()
    if learned:
        out["suggested_bound"] = {f"{j}->{i}": b for (j, i), (_, b) in learned.items()}
        out["bound_suggestions"] = net.suggestion_lines()
    return out


def _replanned(net: NetworkRecord, why: list[str]) -> str:
    """The guarantee line of a run whose horizons were re-planned online."""
    ad = net.adaptive
    assert ad is not None
    parts = []
    for edge in ad.raises:
        k, c = ad.raises[edge][0]
        again = net.exact_again_from(edge)
        when = "not exact again by the end" if again is None else f"exact again from k = {again}"
        parts.append(f"{edge[0]}->{edge[1]} tau_bar {c.old_bound} -> "
                     f"{ad.raises[edge][-1][1].new_bound} at k = {k}, {when}")  # fmt: skip
    return (
        "beyond the bound ("
        + "; ".join(why)
        + "); horizons re-planned: "
        + "; ".join(parts)
        + " (docs/networks.md#horizons-re-planned-online)"
    )
