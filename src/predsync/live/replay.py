"""Replay a live run in one process from its measured realization ``message_delay``.

The only nondeterminism of a live run is message timing: which messages had arrived at
each agent when each step began. Its result file records exactly that, per edge and
send step, as ``message_delay(edge, k)`` (docs/networks.md). :func:`replay` runs the
same node processes (:class:`predsync.live.agent.NodeProcess`: the same node class, the
same plant, the same receiver and step code) in one loop, delivering each message at its
recorded arrival step, and returns the merged result; live and replay agree to the bit
wherever the live run ran.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.simulation.prepared import prepare
>>> from predsync.simulation.simulate import simulate
>>> sc = paper_example(steps=60)
>>> nominal = np.array([[e.delay] * 61 for e in sc.edges])   # the ideal network
>>> live = replay(prepare(sc, receive="playout"), "exact", "state", nominal)
>>> ref = simulate(sc, method="exact", engine="reference")
>>> float(np.max(np.abs(live.result.xi - ref.xi)))
0.0
"""

from __future__ import annotations

from collections import defaultdict
from typing import TYPE_CHECKING

import numpy as np

from predsync.live.merge import LiveResult, merge

if TYPE_CHECKING:
    from predsync.simulation.prepared import PreparedRun

__all__ = ["replay", "max_difference", "usage_mismatches"]


def replay(
    run: PreparedRun,
    method: str,
    controller: str,
    message_delay: np.ndarray,
    measurements: dict[int, tuple[np.ndarray, np.ndarray | None]] | None = None,
) -> LiveResult:
    """Run the nodes of ``run`` in one process with arrivals from ``message_delay``.

    Parameters
    ----------
    run : PreparedRun
        The scenario as the live run had it (:func:`predsync.simulation.prepared.prepare`:
        ``K = run.steps``, its design and receive policy).
    method, controller : str
    message_delay : (E, K+1) int array
        Per edge (scenario order) and send step: arrival step minus send step, ``-1``
        for a message that never arrived.
    measurements : dict ``{agent: (measurements, states or None)}``, optional
        Recorded rows ``k = 0..K`` to play back (:class:`~predsync.live.plant.PlaybackPlant`)
        instead of simulating ``x(k+1) = A x + B u`` -- for a run whose plants were the
        user's. A replay never constructs or drives a user's plant.

    Returns
    -------
    LiveResult
    """
    from predsync.core.errors import PredsyncError
    from predsync.live.agent import NodeProcess
    from predsync.live.node_specs import node_specs

    scenario = run.scenario
    delay = np.asarray(message_delay)
    K = delay.shape[1] - 1
    if K != run.steps or delay.shape[0] != len(scenario.edges):
        raise PredsyncError(
            f"message_delay: expected {len(scenario.edges)} edges x {run.steps + 1} steps, "
            f"got {delay.shape[0]} x {delay.shape[1]}"
        )
    specs = node_specs(run, method, controller)
    spec_run = {"steps": K, "period_ns": 1, "receive": run.receive, "log_dir": ".", "plant": None}
    procs = {n: NodeProcess({"run": spec_run, "node": spec}) for n, spec in specs.items()}
    if measurements is not None:
        from predsync.live.plant import PlaybackPlant

        for i, (meas, states) in measurements.items():
            procs[i].plant = PlaybackPlant(meas, states)
    index = {(e.source, e.target): n for n, e in enumerate(scenario.edges)}
    pending: dict[int, list] = defaultdict(list)

    def sender(n: int):
        def send(k: int, outbox) -> None:
            for r, msg in outbox.items():
                d = int(delay[index[(n, r)], k])
                if d >= 0 and k + d <= K:
                    # an arrival in the sending step itself is unusable there (age 0 < tau)
                    pending[max(k + d, k + 1)].append((n, r, msg.stamp, k + d, msg.payload))

        return send

    senders = {n: sender(n) for n in procs}
    for k in range(K + 1):
        for n, r, s, arrival, value in pending.pop(k, []):
            receiver = procs[r].receiver
            assert receiver is not None  # messages go to agents, which all have one
            receiver.deliver(n, s, value, arrival=arrival)
            procs[r].log.received(n, s, arrival, arrival, 0, 0)
        for n, proc in procs.items():
            proc.step(k, senders[n])
            proc.log.steps_done = k + 1
    logs = {n: p.log.as_dict("done") for n, p in procs.items()}
    return merge(logs, run, method, controller, engine="replay")


def max_difference(a, b) -> float:
    """``max |a - b|`` over ``v``, ``xi``, ``x``, ``u`` (and ``xhat``) where both are finite.

    ``a`` and ``b`` are :class:`~predsync.simulation.results.SimulationResult` objects of one
    scenario.
    """
    pairs = [(a.v, b.v), (a.xi, b.xi)]
    pairs += list(zip(a.x, b.x, strict=True)) + list(zip(a.u, b.u, strict=True))
    if a.xhat is not None and b.xhat is not None:
        pairs += list(zip(a.xhat, b.xhat, strict=True))
    worst = 0.0
    for p, q in pairs:
        ok = np.isfinite(p) & np.isfinite(q)
        if ok.any():
            worst = max(worst, float(np.max(np.abs(p[ok] - q[ok]))))
    return worst


def usage_mismatches(a: LiveResult, b: LiveResult) -> int:
    """Entries of ``message_age``, ``deadline_miss`` and ``fill`` where ``a`` and ``b`` differ.

    Counted over the steps every receiving process of ``a`` ran. Zero means the two runs
    used the same message on every edge at every step -- a stronger check than equal
    trajectories, since once the predictions are exact, different messages read by age
    give equal inputs up to rounding.
    """
    bad = 0
    for e, (_, i) in enumerate(a.edges):
        done = min(a.steps_done.get(i, 0), b.steps_done.get(i, 0))
        for name in ("message_age", "deadline_miss", "fill"):
            bad += int(np.sum(getattr(a, name)[e, :done] != getattr(b, name)[e, :done]))
    return bad
