"""Reference engine: the nodes of :mod:`predsync.simulation.nodes` wired by channels.

Clear and strictly causal, meant as the definition the faster engines are tested
against. Every edge ``(j, i)`` is a channel that delivers the message sent at ``k`` at its
realized arrival step ``k + message_delay[e, k]`` (:mod:`predsync.scenario.channels`; in the ideal
network exactly ``k + tau_{j,i}``), or never if it is lost (``delay-free``: at ``k``, within
the step, nodes being stepped in topological order). Agent ``i`` is stepped with its own
counter ``k + c_i`` (with a clock drift, :func:`predsync.simulation.alignment.counter`); it
learns ages only from the stamps of what arrives. No node reads another node's state or the
channel; the engine owns the plants ``x_i(k+1) = A_i x_i(k) + B_i u_i(k)`` (eq. (1); or the
plants that are not the model, :mod:`predsync.simulation.plants`) and only *records* node
states. With ``horizons = "adaptive"`` the engine also carries the window requests upstream:
a request of receiver ``i`` reaches its sender ``j`` after the edge's nominal delay
``tau_{j,i}``, reliably (docs/networks.md#horizons-re-planned-online).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping

import numpy as np

from predsync.core.progress import progress as progress_iter
from predsync.core.vocabulary import check_controller, check_method
from predsync.simulation.alignment import NO_INDEX, ClockTracks, counters
from predsync.simulation.nodes import (
    AgentNode,
    ExosystemNode,
    InEdge,
    Message,
    OutEdge,
    WindowRequest,
)
from predsync.simulation.prepared import PreparedRun
from predsync.simulation.record import AdaptiveRecord, NetworkRecord
from predsync.simulation.results import SimulationResult, nonfinite_error, regulated_output

__all__ = ["ReferenceNetwork", "run_reference"]

Array = np.ndarray


class ReferenceNetwork:
    """The exosystem node, the agent nodes and the channels of one prepared run.

    Parameters
    ----------
    run : PreparedRun
        The scenario resolved once (:func:`predsync.simulation.prepared.prepare`): its design,
        analysis under the design bounds, channels, windows, realization, receive policy and
        send mode.
    method : str
        ``exact``, ``delay-free``, ``uncompensated`` or ``propagated``.
    controller : str
        ``state`` or ``output``.

    Attributes
    ----------
    exosystem : ExosystemNode
    agents : dict ``{i: AgentNode}``
    x : dict ``{i: (n_i,) array}``
        Plant states (owned by the engine).
    order : list of int
        Agents in topological order (the stepping order).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> net = ReferenceNetwork(prepare(paper_example()), "exact", "state")
    >>> rec = net.step(0)
    >>> {r: m.payload.shape for r, m in net.agents[1].last_outbox.items()}
    {2: (10, 2), 3: (12, 2), 4: (1, 2)}
    """

    def __init__(self, run: PreparedRun, method: str, controller: str) -> None:
        self.run = run
        self.scenario = scenario = run.scenario
        self.method = check_method(method)
        self.controller = check_controller(controller)
        self.receive, self.send = run.receive, run.send
        self.analysis = run.analysis
        self.windows = run.windows
        design = run.design
        S = scenario.exosystem.S
        self.bound = {
            (e.source, e.target): ch.bound
            for e, ch in zip(scenario.edges, run.channels, strict=True)
        }
        self.edge_index = {(e.source, e.target): n for n, e in enumerate(scenario.edges)}
        self.realization = run.realization
        self.offsets = run.offsets
        pr = scenario.protocol
        #: the agents' counters at every step (clock offset and drift)
        self.counters = counters(run.steps, run.offsets, run.drifts)
        #: tag messages with their true send step (for the record of true ages)
        self.tag = run.clock == "estimate" or bool(run.drifts.any())
        self.delay = {
            (e.source, e.target): (0 if self.method == "delay-free" else e.delay)
            for e in scenario.edges
        }
        self.scenario_delay = {(e.source, e.target): e.delay for e in scenario.edges}
        shift = self.send == "shift" and self.method == "exact"
        T = self.analysis.T

        def out_edge(e) -> OutEdge:
            key = (e.source, e.target)
            tb = self.bound[key]
            start = T.get(e.source, 0) + tb - e.delay + 1 if shift else None
            return OutEdge(e.delay, self.windows[key], tb, start)

        self.exosystem = ExosystemNode(
            S, scenario.exosystem.v0, {e.target: out_edge(e) for e in scenario.out_edges(0)}, method
        )
        self.agents: dict[int, AgentNode] = {}
        self.x: dict[int, Array] = {}
        for i in range(1, scenario.N + 1):
            ag, ad = scenario.agent(i), design.agent(i)
            self.agents[i] = AgentNode(
                A=ag.A,
                B=ag.B,
                C=ag.C,
                K=ad.K,
                K_xi=ad.K_xi,
                S=S,
                beta=design.beta,
                in_edges={
                    e.source: InEdge(
                        e.weight,
                        e.delay,
                        self.bound[(e.source, i)],
                        self.windows[(e.source, i)] if shift else None,
                    )
                    for e in scenario.in_edges(i)
                },
                out_edges={e.target: out_edge(e) for e in scenario.out_edges(i)},
                method=method,
                controller=controller,
                L=ad.L,
                xi0=ag.xi0,
                xhat0=ag.xhat0,
                receive=self.receive,
                clock=run.clock,
                clock_window=getattr(pr, "clock_window", 64),
                horizons=run.horizons,
                adapt_after=getattr(pr, "adapt_after", 3),
            )
            self.x[i] = np.zeros(ag.n) if ag.x0 is None else np.array(ag.x0, dtype=float)
        self.order = [n for n in self.analysis.order if n != 0]
        # the plants the agents drive (predsync.simulation.plants): the model unless told
        self.plants = run.plants
        self._plant_AB = (
            [(m[0], m[1]) for m in self.plants.models] if not self.plants.ideal else None
        )
        # per receiver: {arrival step: {sender: [messages]}}
        self._mail: dict[int, dict[int, dict[int, list[Message]]]] = {i: {} for i in self.agents}
        # window requests, per sender: {arrival step: {receiver: [requests]}}
        self._requests: dict[int, dict[int, dict[int, list[WindowRequest]]]] = {
            n: {} for n in (0, *self.agents)
        }
        #: every request sent: (true step sent, receiver, sender, request)
        self.request_log: list[tuple[int, int, int, WindowRequest]] = []

    def _send(self, j: int, k: int, outbox: Mapping[int, Message]) -> None:
        """Hand the messages sent by ``j`` at ``k`` to the channels (lost ones vanish)."""
        md = None if self.realization is None else self.realization.table  # None: ideal
        for i, msg in outbox.items():
            key = (j, i)
            if self.method == "delay-free":
                d = 0
            elif md is not None and k < md.shape[1]:
                d = int(md[self.edge_index[key], k])
            else:
                d = self.delay[key]
            if d >= 0:
                if self.tag:
                    msg = dataclasses.replace(msg, sent=k)
                self._mail[i].setdefault(k + d, {}).setdefault(j, []).append(msg)

    def _ask(self, i: int, k: int, requests: Mapping[int, WindowRequest]) -> None:
        """Carry receiver ``i``'s window requests of step ``k`` upstream: each reaches its
        sender after the edge's nominal delay."""
        for j, rq in requests.items():
            d = max(1, int(self.scenario_delay[(j, i)]))
            self._requests[j].setdefault(k + d, {}).setdefault(i, []).append(rq)
            self.request_log.append((k, i, j, rq))

    def step(self, k: int) -> dict:
        """Advance every node and plant by one step; return what was at time ``k``.

        Returns
        -------
        dict
            ``v``, and per agent ``x``, ``xi``, ``xhat`` (or ``None``), ``u``,
            ``outbox``, ``use`` (:attr:`predsync.simulation.nodes.AgentNode.last_use`): the values
            at time ``k`` before the update.
        """
        rec: dict = {"v": self.exosystem.v.copy(), "agents": {}}
        self._send(0, k, self.exosystem.step(k, self._requests[0].pop(k, None)))
        for i in self.order:
            node = self.agents[i]
            ag = self.scenario.agent(i)
            arrivals = self._mail[i].pop(k, {})
            x = self.x[i]
            meas = x if self.controller == "state" else ag.C @ x
            if self._plant_AB is not None:
                noise = self.plants.noise(i, self.controller)
                if noise is not None:
                    meas = meas + noise[k]
            xi = node.xi.copy()
            xhat = None if node.xhat is None else node.xhat.copy()
            c = int(self.counters[i, k]) if k < self.counters.shape[1] else k + int(self.offsets[i])
            u, outbox = node.step(c, arrivals, meas, self._requests[i].pop(k, None))
            self._send(i, k, outbox)
            if node.requests_out:
                self._ask(i, k, node.requests_out)
            applied = u
            if self._plant_AB is None:
                self.x[i] = ag.A @ x + ag.B @ u
            else:  # x(k+1) = A_p x + B_p (sat(u) + w(k))
                applied = self.plants.applied(i, k, u)
                A_p, B_p = self._plant_AB[i - 1]
                self.x[i] = A_p @ x + B_p @ applied
            rec["agents"][i] = {
                "x": x, "xi": xi, "xhat": xhat, "u": u, "outbox": outbox, "use": node.last_use,
                "applied": applied,
            }  # fmt: skip
        return rec


def run_reference(
    run: PreparedRun,
    method: str,
    controller: str,
    *,
    record_predictions: bool = True,
    progress: bool = False,
    record: Iterable[str] | None = None,
) -> SimulationResult:
    """Simulate the prepared run (``K = run.steps`` steps, states at ``k = 0..K``) with
    nodes and channels.

    Parameters
    ----------
    run : PreparedRun
        The scenario resolved once (:func:`predsync.simulation.prepared.prepare`).
    method : str
        ``exact`` (eqs. (17)-(22)), ``delay-free``, ``uncompensated`` or ``propagated``.
    controller : str
        ``state`` (Theorem 1) or ``output`` (Theorem 2).
    record_predictions : bool
        Record ``Xi_{i,r}(k)`` on agent edges (``exact`` only).
    progress : bool
        Show progress (:func:`predsync.core.progress.progress`, after two seconds).
    record : iterable of str, optional
        What to record (:func:`predsync.simulation.resources.record_set`; default everything).

    Returns
    -------
    SimulationResult

    Raises
    ------
    NonFiniteError
        A state left float64's range; names the step and the agent.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> res = run_reference(prepare(paper_example(), 40), "exact", "state")
    >>> res.xi.shape, res.x[0].shape, sorted(res.predictions)[:2], res.engine
    ((41, 4, 2), (41, 3), [(1, 2), (1, 3)], 'reference')
    """
    from predsync.simulation.resources import record_set

    K = run.steps
    kept = record_set(record)
    if not record_predictions:
        kept = kept - {"predictions"}
    net = ReferenceNetwork(run, method, controller)
    sc, design, realization = run.scenario, run.design, run.realization
    N, q, p = sc.N, sc.q, sc.p
    obs, states = "observers" in kept, "states" in kept
    rows_obs = K + 1 if obs else 1
    rows_st = K + 1 if states else 1
    v = np.empty((K + 1, q))
    xi = np.empty((rows_obs, N, q))
    xs = [np.empty((rows_st, sc.agent(i).n)) for i in range(1, N + 1)]
    us = [np.empty((rows_st, sc.agent(i).m)) for i in range(1, N + 1)]
    record_applied = states and net.plants.changes_input
    uas = [np.empty((rows_st, sc.agent(i).m)) for i in range(1, N + 1)] if record_applied else None
    xhats = (
        [np.empty((rows_st, sc.agent(i).n)) for i in range(1, N + 1)]
        if net.controller == "output"
        else None
    )
    y = np.empty((K + 1, N, p))
    agent_edges = [(e.source, e.target) for e in sc.edges if e.source != 0]
    record_pred = "predictions" in kept and net.method == "exact"
    preds = {key: np.empty((K + 1, q)) for key in sorted(agent_edges)} if record_pred else {}
    E = len(sc.edges)
    use_age = np.full((K + 1, E), -1, dtype=np.int32)
    use_fill = np.zeros((K + 1, E), dtype=bool)
    use_sent = np.full((K + 1, E), -1, dtype=np.int64) if net.tag else None
    watch = _Watch(net, K) if net.method != "delay-free" else None
    in_index = {
        i: [(j, net.edge_index[(j, i)]) for j in net.agents[i].in_edges] for i in net.agents
    }
    tb = net.bound

    steps_iter = progress_iter(range(K + 1), K + 1, f"{sc.name} {method}", progress)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in steps_iter:
            rec = net.step(k)
            v[k] = rec["v"]
            ko, ks = k % rows_obs, k % rows_st
            total = _add(rec["v"], None)
            for i, ra in rec["agents"].items():
                xs[i - 1][ks] = ra["x"]
                us[i - 1][ks] = ra["u"]
                if uas is not None:
                    uas[i - 1][ks] = ra["applied"]
                xi[ko, i - 1] = ra["xi"]
                y[k, i - 1] = sc.agent(i).C @ ra["x"]
                total += _add(ra["x"], None) + _add(ra["xi"], None)
                if xhats is not None:
                    xhats[i - 1][ks] = ra["xhat"]
                    total += _add(ra["xhat"], None)
                if record_pred:  # Xi_{i,r}(k) = Z_i(k, tau_bar_{i,r}) (docs/networks.md)
                    Z = net.agents[i].Z
                    assert Z is not None  # the exact method computes Z at every step
                    for r in ra["outbox"]:
                        preds[(i, r)][k] = Z[tb[(i, r)]]
                for j, e in in_index[i]:
                    used = ra["use"][j]
                    if used.age is not None:
                        use_age[k, e] = used.age
                        use_fill[k, e] = used.filled
                        if use_sent is not None and used.sent is not None:
                            use_sent[k, e] = used.sent
            if watch is not None:
                watch.step(k, rec)
            if not math.isfinite(total):
                _raise_nonfinite(k, rec, net.method)
    e_rec = regulated_output(sc, y, v)  # e_i = C_i x_i + F_i v
    return SimulationResult(
        scenario=sc,
        design=design,
        analysis=net.analysis,
        method=net.method,
        controller=net.controller,
        steps=K,
        v=v,
        xi=xi if obs else None,
        x=xs if states else None,
        xhat=xhats if states else None,
        u=us if states else None,
        u_applied=uas,
        plants=None if net.plants.ideal else net.plants,
        y=y,
        e=e_rec,
        predictions=preds,
        engine="reference",
        recorded=kept if record_pred else kept - {"predictions"},
        xi_final=None if obs else xi[0].copy(),
        network=None
        if net.method == "delay-free" or watch is None
        else NetworkRecord(
            net.receive,
            net.send,
            realization,
            use_age,
            use_fill,
            run.channels,
            net.offsets,
            drifts=run.drifts,
            clock=watch.tracks(),
            sent=use_sent,
            adaptive=watch.adaptive(v),
        ),
    )


class _Watch:
    """What the reference engine keeps of the nodes beyond ages and fills: every agent's
    corrected index and estimate changes (clock tracks, from the nodes themselves), and with
    ``horizons = "adaptive"`` the bounds raised, the windows widened and whether each
    reading was true (docs/networks.md)."""

    def __init__(self, net: ReferenceNetwork, K: int) -> None:
        self.net = net
        run = net.run
        # the counters enter the readings unless nominal reads none (the run's clock tracks)
        self.clocked = run.receive != "nominal" and (
            run.clock == "estimate" or bool(run.drifts.any())
        )
        N = net.scenario.N
        self.index = np.full((N + 1, K + 1), NO_INDEX, dtype=np.int64)
        self.early = np.zeros((N + 1, K + 1), dtype=np.int64)
        self.late = np.full((N + 1, K + 1), NO_INDEX, dtype=np.int64)
        self.index[0] = np.arange(K + 1)
        self.late[0] = 0
        self.events: dict[int, list] = {}
        self.adapt = run.horizons == "adaptive" and net.method == "exact"
        self.raises: dict[tuple[int, int], list] = {}
        self.widened: dict[tuple[int, int], list] = {}
        self.readings: dict[tuple[int, int], list] = {}
        self.xi: list[Array] = []
        self._seen: dict[tuple, int] = {}

    def _new(self, key: tuple, items: list) -> list:
        n = self._seen.get(key, 0)
        self._seen[key] = len(items)
        return items[n:]

    def step(self, k: int, rec: dict) -> None:
        net = self.net
        for i, node in net.agents.items():
            if self.clocked:
                if node.index is not None:
                    self.index[i, k] = node.index
                est = node.clock_estimator
                if est is not None:
                    br = est.bracket
                    if br is not None:
                        self.early[i, k] = br[0]
                        self.late[i, k] = NO_INDEX if br[1] is None else br[1]
                    for ev in self._new(("clock", i), est.events):
                        self.events.setdefault(i, []).append((k, ev))
            if self.adapt:
                for j, changes in node.bound_changes.items():
                    for ch in self._new(("raise", j, i), changes):
                        self.raises.setdefault((j, i), []).append((k, ch))
                for r, changes in node.window_changes.items():
                    for ch in self._new(("widen", i, r), changes):
                        self.widened.setdefault((i, r), []).append((k, ch))
                for j, P in node.last_readings.items():
                    self.readings.setdefault((j, i), []).append(None if P is None else P.copy())
        if self.adapt:
            for r, changes in net.exosystem.window_changes.items():
                for ch in self._new(("widen", 0, r), changes):
                    self.widened.setdefault((0, r), []).append((k, ch))
            self.xi.append(np.array([rec["agents"][i]["xi"] for i in sorted(rec["agents"])]))

    def tracks(self) -> ClockTracks | None:
        if not self.clocked:
            return None
        run = self.net.run
        raw = self.net.counters[:, : self.index.shape[1]]
        if run.clock != "estimate":  # trusted: the index is the counter
            self.index = raw.copy()
        return ClockTracks(run.clock, raw, self.index, self.early, self.late, self.events)

    def adaptive(self, v: Array) -> AdaptiveRecord | None:
        if not self.adapt:
            return None
        from predsync.theory.certificate import passes

        xi = np.stack(self.xi)  # (K+1, N, q)
        K1 = xi.shape[0]
        true_from: dict[tuple[int, int], Array] = {}
        for (j, i), rows in self.readings.items():
            ok = np.ones(K1, dtype=bool)
            for k, P in enumerate(rows):
                if P is None:
                    ok[k] = False
                    continue
                m = np.arange(P.shape[0])
                keep = k + m < K1
                target = v[k + m[keep]] if j == 0 else xi[k + m[keep], j - 1]
                ok[k] = bool(passes(P[keep], target).all())
            true_from[(j, i)] = ok
        requests = [(k, i, j, rq.bound, rq.window) for k, i, j, rq in self.net.request_log]
        return AdaptiveRecord(self.raises, self.widened, true_from, requests)


_add = np.add.reduce


def _raise_nonfinite(k: int, rec: dict, method: str) -> None:
    """Name the first non-finite state of step ``k`` (a sum overflowed: check each value)."""
    if not np.isfinite(rec["v"]).all():
        raise nonfinite_error(k, None, "v", method)
    for i, ra in sorted(rec["agents"].items()):
        for name in ("x", "xi", "xhat"):
            val = ra[name]
            if val is not None and not np.isfinite(val).all():
                raise nonfinite_error(k, i, name, method)
