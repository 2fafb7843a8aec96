"""Merge the logs of a live run into the standard result file of ``predsync run``.

:func:`merge_logs` reads every process's log (:mod:`predsync.live.log`) and builds

* a :class:`predsync.simulation.results.SimulationResult` from the logged trajectories, so the
  result file has the variables and metrics of a simulated run (``y = C x`` and
  ``e = C x + F v`` are formed from the logged ``x`` and ``v`` as the engines do);
* per edge, in the scenario's edge order (exosystem edges included) and per send step
  ``k = 0..K``, the measured realization in the format of docs/networks.md:
  ``message_delay(edge, k)`` = the step the receiver hands the message to its node minus
  the send step (``-1``: never arrived, or dropped by the emulated channel), where the
  receiver holds a message until its stamp plus the channel's delay
  (:mod:`predsync.live.inbox`): ``max(network delay, tau)`` over the real network, the
  drawn delay wherever the real network was on time with ``--emulate``;
  ``network_delay(edge, k)`` is the network's own part (steps) and
  ``arrival_latency(edge, k)`` its wall-clock latency (receive minus source time, s);
  per receiving step ``deadline_miss``, ``fill`` and ``message_age``;
* per node and step, ``compute_time``, ``step_lateness``, ``clock_offset`` (the estimated
  exosystem clock minus the node's), ``clock_drift`` (its drift, ppm) and ``step_deadline``
  (the deadline on this host's wall clock, seconds from the exosystem's deadline of step 0).

A run that stopped early is merged up to its last complete step (the ``run`` given is
prepared for it, :func:`last_complete_step`); rows of a process that died before are
``nan`` from its last logged step on, and the metrics are over the agents that ran
(:meth:`LiveResult.metrics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.live.log import load_log, log_path

if TYPE_CHECKING:
    from predsync.simulation.prepared import PreparedRun

__all__ = ["LiveResult", "merge", "merge_logs", "load_logs", "last_complete_step"]


@dataclass(eq=False)
class LiveResult:
    """A merged live run: the simulation-shaped result and the network measurements.

    Attributes
    ----------
    result : SimulationResult
    edges : list of ``(j, i)``
        The scenario's edges in file order.
    message_delay : (E, K+1) int array
        Per edge and send step: the realized channel delay ``max(network, tau)`` in steps
        (the receiver holds a message until its stamp plus ``tau``), ``-1`` if the
        message never arrived during the run.
    network_delay : (E, K+1) array
        The step at which the receiver first saw the message minus its stamp (``nan``:
        never); below ``tau`` the network was faster than the design, and it can be
        ``<= 0`` when a receiver's step began late.
    arrival_latency : (E, K+1) array
        Wall-clock latency, receive minus source time, seconds (``nan``: never).
    deadline_miss, fill, message_age : (E, K+1) arrays
        Per edge and receiving step (``message_age`` ``-1`` before the first message).
    compute_time, step_lateness : (N+1, K+1) arrays
        Per node ``0..N`` and step, seconds (``nan`` for a step not run).
    clock_offset, clock_drift, step_deadline : (N+1, K+1) arrays
        Per node and step: the estimated exosystem clock minus the node's when step ``k``
        was due (s), its estimated drift (ppm), and the deadline of step ``k`` on the host's
        wall clock minus the exosystem's deadline of step 0 (s; ``nan``: not run). On hosts
        whose wall clocks agree (one machine, namespaces), ``step_deadline[i] -
        step_deadline[0]`` is the error of node ``i``'s clock alignment.
    status : dict ``{node: str}``
        Each log's final status.
    steps_done : dict ``{node: int}``
        Steps each process completed.
    measurements : dict ``{agent: (K+1, ...) array}``
        What each agent's plant measured (``nan`` for a step not run).
    attrs : dict
        Run attributes stored in the file (period, domain, receive policy, ...).
    """

    result: Any
    edges: list[tuple[int, int]]
    message_delay: np.ndarray
    network_delay: np.ndarray
    arrival_latency: np.ndarray
    deadline_miss: np.ndarray
    fill: np.ndarray
    message_age: np.ndarray
    compute_time: np.ndarray
    step_lateness: np.ndarray
    status: dict[int, str]
    steps_done: dict[int, int]
    measurements: dict[int, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    clock_offset: np.ndarray | None = None
    clock_drift: np.ndarray | None = None
    step_deadline: np.ndarray | None = None

    @property
    def ran(self) -> list[int]:
        """The agents that ran every step of the result (a dead one's rows are missing)."""
        K = self.result.steps
        return [i for i in range(1, self.result.scenario.N + 1) if self.steps_done[i] > K]

    def metrics(self) -> dict[str, Any]:
        """:meth:`SimulationResult.metrics` over the agents that ran (:attr:`ran`)."""
        import copy

        res = self.result
        ran = self.ran
        if len(ran) == res.scenario.N:
            return res.metrics()
        part = copy.copy(res)
        idx = [i - 1 for i in ran]
        part.e = res.e[:, idx]
        if res.xi is not None:
            part.xi = res.xi[:, idx]
        return part.metrics()

    def certificate(self) -> list[dict[str, Any]]:
        """Per edge: delay, realized delays, misses, fills, max age, exact-from, ``T``.

        ``prediction_exact_from`` (agent edges, exact method) is
        :meth:`SimulationResult.exactness`; ``T`` is ``T_j`` of the sender (Lemma 1: the
        claim is ``prediction_exact_from <= T_j`` when no fill was used).
        """
        res = self.result
        exact = res.exactness() if res.method == "exact" else {}
        tau = res.scenario.delays()
        rows = []
        for e, (j, i) in enumerate(self.edges):
            d = self.message_delay[e]
            got = d[d >= 0]
            due = np.arange(d.size) + tau[(j, i)] <= d.size - 1  # used within the run
            age = self.message_age[e]
            rows.append(
                {
                    "edge": f"{j}->{i}",
                    "tau": int(tau[(j, i)]),
                    "delay_min": int(got.min()) if got.size else None,
                    "delay_max": int(got.max()) if got.size else None,
                    "not_arrived": int(np.sum((d < 0) & due)),
                    "deadline_misses": int(self.deadline_miss[e].sum()),
                    "fill_steps": int(self.fill[e].sum()),
                    "max_age": int(age.max()) if (age >= 0).any() else None,
                    "prediction_exact_from": exact.get((j, i)),
                    "T": res.analysis.T.get(j),
                }
            )
        return rows

    def latency_quantiles(self, qs=(0.5, 0.99)) -> dict[float, float]:
        """Quantiles of the wall-clock message latency over every edge (seconds)."""
        lat = self.arrival_latency[np.isfinite(self.arrival_latency)]
        return {q: float(np.quantile(lat, q)) if lat.size else float("nan") for q in qs}

    def to_dataset(self):
        """``result.to_dataset()`` plus the network measurements as variables."""
        ds = self.result.to_dataset()
        E = len(self.edges)
        edge_from = np.array([j for j, _ in self.edges], dtype=np.int32)
        edge_to = np.array([i for _, i in self.edges], dtype=np.int32)
        per_edge = {
            "message_delay": (
                self.message_delay.astype(np.int32),
                "realized delay of the message sent at k: arrival step - k (-1: not arrived "
                "by K), measured live",
                "steps",
            ),
            "network_delay": (
                self.network_delay,
                "step at which the receiver first held the message sent at k, minus k (nan: never)",
                "steps",
            ),
            "arrival_latency": (
                self.arrival_latency,
                "wall-clock latency of the message sent at k (receive - source time)",
                "s",
            ),
            "deadline_miss": (
                self.deadline_miss.astype(np.int8),
                "1 if the message stamped k - tau_bar had not arrived when step k began",
                "1",
            ),
            "fill": (self.fill.astype(np.int8), "1 if step k filled entries by S", "1"),
            "message_age": (
                self.message_age.astype(np.int32),
                "age k - stamp of the message used at k (-1: none yet)",
                "steps",
            ),
        }
        for name, (arr, long_name, units) in per_edge.items():
            ds[name] = (("edge", "k"), arr, {"long_name": long_name, "units": units})
        nodes = np.arange(self.compute_time.shape[0], dtype=np.int32)
        ds["compute_time"] = (
            ("node", "k"),
            self.compute_time,
            {"long_name": "time of step k in node's process (inbox, step, publish)", "units": "s"},
        )
        ds["step_lateness"] = (
            ("node", "k"),
            self.step_lateness,
            {"long_name": "start of step k minus its deadline t0 + k period", "units": "s"},
        )
        extra: tuple[tuple[str, np.ndarray | None, str, str], ...] = (
            (
                "clock_offset",
                self.clock_offset,
                "estimated exosystem clock minus the node's when step k was due (time transfer)",
                "s",
            ),
            ("clock_drift", self.clock_drift, "estimated drift of that offset", "1e-6"),
            (
                "step_deadline",
                self.step_deadline,
                "deadline of step k on the host's wall clock minus the exosystem's of step 0",
                "s",
            ),
        )
        for name, values, long_name, units in extra:
            if values is not None:
                ds[name] = (("node", "k"), values, {"long_name": long_name, "units": units})
        ds = ds.assign_coords(
            edge=("edge", np.arange(E, dtype=np.int32)),
            edge_from=("edge", edge_from),
            edge_to=("edge", edge_to),
            node=("node", nodes),
        )
        ds.attrs.update(self.attrs)
        ds.attrs["title"] = ds.attrs["title"].replace("predsync run", "predsync live", 1)
        return ds

    def to_netcdf(self, path: str | Path) -> Path:
        """Write :meth:`to_dataset` as netCDF, atomically (:mod:`predsync.core.fileio`)."""
        from predsync.core.fileio import write_atomic

        path = Path(path)
        write_atomic(path, bytes(self.to_dataset().to_netcdf(engine="scipy")))
        return path


def _meas_shape(scenario, i: int, controller: str) -> tuple[int]:
    ag = scenario.agent(i)
    return (ag.n,) if controller == "state" else (ag.C.shape[0],)


def load_logs(log_dir: str | Path, N: int) -> dict[int, dict[str, np.ndarray]]:
    """The logs ``node_0 .. node_N`` in ``log_dir``."""
    logs = {}
    for n in range(N + 1):
        p = log_path(log_dir, n)
        if not p.exists():
            raise PredsyncError(f"live logs: {p} is missing (the process never started its run)")
        logs[n] = load_log(p)
    return logs


def last_complete_step(logs: dict[int, dict[str, np.ndarray]], nodes=None) -> int:
    """The last step every node of ``nodes`` (default all) completed (``-1``: none)."""
    nodes = sorted(logs) if nodes is None else nodes
    return min(int(logs[n]["steps_done"]) for n in nodes) - 1


def merge_logs(log_dir: str | Path, run: PreparedRun, *args: Any, **kwargs: Any) -> LiveResult:
    """:func:`merge` of the logs in ``log_dir``."""
    return merge(load_logs(log_dir, run.scenario.N), run, *args, **kwargs)


def merge(
    logs: dict[int, dict[str, np.ndarray]],
    run: PreparedRun,
    method: str,
    controller: str,
    attrs: dict[str, Any] | None = None,
    engine: str = "live",
) -> LiveResult:
    """Merge the logs ``{node: arrays}`` of a live run of ``run`` (:func:`load_logs`).

    ``run`` is the scenario as the launcher prepared it
    (:func:`predsync.simulation.prepared.prepare`: its design and analysis), for the steps
    to merge: ``run.steps`` may be fewer than the logs hold (a run that stopped early is
    merged up to its last complete step). ``engine`` is what the result says ran
    (:data:`predsync.core.vocabulary.RESULT_ENGINES`): ``"live"``, or ``"replay"`` for the
    logs of :func:`predsync.live.replay.replay`.
    """
    from predsync.simulation.results import SimulationResult, regulated_output

    scenario, design, analysis = run.scenario, run.design, run.analysis
    K, N, q = run.steps, scenario.N, scenario.q
    done = {n: min(int(lg["steps_done"]), K + 1) for n, lg in logs.items()}

    def rows(arr: np.ndarray | None, n: int, shape: tuple) -> np.ndarray:
        out = np.full((K + 1, *shape), np.nan)
        if arr is not None:
            out[: done[n]] = arr[: done[n]]
        return out

    v = rows(logs[0].get("v"), 0, (q,))
    xi = np.stack([rows(logs[i].get("xi"), i, (q,)) for i in range(1, N + 1)], axis=1)
    xs = [rows(logs[i].get("x"), i, (scenario.agent(i).n,)) for i in range(1, N + 1)]
    us = [rows(logs[i].get("u"), i, (scenario.agent(i).m,)) for i in range(1, N + 1)]
    xhat = None
    if controller == "output":
        xhat = [rows(logs[i].get("xhat"), i, (scenario.agent(i).n,)) for i in range(1, N + 1)]
    y = np.stack([xs[i - 1] @ scenario.agent(i).C.T for i in range(1, N + 1)], axis=1)
    e = regulated_output(scenario, y, v)  # e_i = C_i x_i + F_i v
    preds = {}
    if method == "exact":
        for src in scenario.edges:
            j, i = src.source, src.target
            if j != 0:
                preds[(j, i)] = rows(logs[j].get(f"pred_{i}"), j, (q,))
    result = SimulationResult(
        scenario=scenario,
        design=design,
        analysis=analysis,
        method=method,
        controller=controller,
        steps=K,
        v=v,
        xi=xi,
        x=xs,
        xhat=xhat,
        u=us,
        y=y,
        e=e,
        predictions=preds,
        engine=engine,
    )
    edges = [(ed.source, ed.target) for ed in scenario.edges]
    E = len(edges)
    delay = np.full((E, K + 1), -1, dtype=np.int64)
    latency = np.full((E, K + 1), np.nan)
    miss = np.zeros((E, K + 1), dtype=np.int8)
    fill = np.zeros((E, K + 1), dtype=np.int8)
    age = np.full((E, K + 1), -1, dtype=np.int64)
    index = {edge: n for n, edge in enumerate(edges)}
    network = np.full((E, K + 1), np.nan)
    for i in range(1, N + 1):
        lg = logs[i]
        rx = lg["rx"].reshape(-1, 5)
        handed = lg.get("rx_delivered", rx[:, 2])
        for (src, stamp, seen, recv_ns, src_ns), delivered in zip(rx, handed, strict=True):
            e_ = index[(int(src), i)]
            if 0 <= stamp <= K and seen <= K:
                # to be handed to the node at `delivered` (held until the channel's delay,
                # decided when it came off the network; -1: dropped by the emulated channel),
                # recorded also past K, as a simulated realization records every delay
                if delivered >= 0:
                    delay[e_, stamp] = delivered - stamp
                network[e_, stamp] = seen - stamp
                latency[e_, stamp] = (recv_ns - src_ns) / 1e9
        d = done[i]
        if d == 0:
            continue
        for j in [ed.source for ed in scenario.in_edges(i)]:
            e_ = index[(j, i)]
            miss[e_, :d] = lg[f"miss_{j}"][:d]
            fill[e_, :d] = lg[f"fill_{j}"][:d]
            used = lg[f"used_{j}"][:d]
            kk = np.arange(d)
            age[e_, :d] = np.where(used >= 0, kk - used, -1)
    compute = np.full((N + 1, K + 1), np.nan)
    late = np.full((N + 1, K + 1), np.nan)
    offset = np.full((N + 1, K + 1), np.nan)
    drift = np.full((N + 1, K + 1), np.nan)
    deadline = np.full((N + 1, K + 1), np.nan)
    t_ref = logs[0].get("due_ns")
    ref = int(t_ref[0]) if t_ref is not None and done[0] > 0 else None
    for n, lg in logs.items():
        d = done[n]
        compute[n, :d] = lg["compute_ns"][:d] / 1e9
        late[n, :d] = lg["lateness_ns"][:d] / 1e9
        if "clock_offset_ns" in lg:
            offset[n, :d] = lg["clock_offset_ns"][:d] / 1e9
            drift[n, :d] = lg["clock_drift_ppb"][:d] / 1e3
        if "due_ns" in lg and ref is not None:
            deadline[n, :d] = (lg["due_ns"][:d] - ref) / 1e9
    return LiveResult(
        result=result,
        edges=edges,
        message_delay=delay,
        network_delay=network,
        arrival_latency=latency,
        deadline_miss=miss,
        fill=fill,
        message_age=age,
        compute_time=compute,
        step_lateness=late,
        status={n: str(lg["status"]) for n, lg in logs.items()},
        measurements={
            i: rows(logs[i].get("meas"), i, _meas_shape(scenario, i, controller))
            for i in range(1, N + 1)
        },
        steps_done={n: int(lg["steps_done"]) for n, lg in logs.items()},
        attrs=dict(attrs or {}),
        clock_offset=offset,
        clock_drift=drift,
        step_deadline=deadline,
    )
