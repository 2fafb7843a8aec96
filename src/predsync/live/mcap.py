"""A live run as MCAP, in its measured time (docs/traces.md#mcap, docs/live.md).

:func:`write_live_mcap` writes the file of :mod:`predsync.simulation.mcap` from a merged
live run (:class:`predsync.live.merge.LiveResult`) and its processes' logs
(:mod:`predsync.live.log`), with the times the processes measured (wall clock, ns):

* a window's ``publish_time`` is its source timestamp (the sender's clock when it was
  written to DDS) and its ``log_time`` the instant the receiver took it from DDS;
* node ``i``'s samples at step ``k`` carry the instant its step ``k`` published its
  messages (``sent_ns``). A receiver takes a message from DDS before it steps and publishes,
  so the message it used first at step ``k`` was logged after its step ``k - 1`` published
  and before its step ``k`` did: the first sample instant at or after a window's
  ``log_time`` is the step at which the receiver held it -- what its ``live.nc`` calls the
  arrival. ``predsync run --replay-delays run.mcap`` therefore rebuilds the live run's
  ``message_delay`` exactly (:func:`predsync.simulation.realization.realization_from_mcap`)
  and replays the run as its ``live.nc`` does.

Only messages that arrived during the run are in the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from predsync.live.merge import load_logs
from predsync.simulation.mcap import Recorder, window_payloads

if TYPE_CHECKING:
    from predsync.live.merge import LiveResult

__all__ = ["write_live_mcap"]


def write_live_mcap(live: LiveResult, log_dir: str | Path, path: str | Path) -> Path:
    """Write a merged live run and its logs (``DIR/logs``) as MCAP, atomically.

    Parameters
    ----------
    live : LiveResult
        :func:`predsync.live.merge.merge_logs` of the run.
    log_dir : str or Path
        The run's log folder (``node_<i>.npz``).
    path : str or Path
        The MCAP file.

    Returns
    -------
    Path
    """
    from predsync.core.fileio import atomic_path

    res = live.result
    sc = res.scenario
    K, N = res.steps, sc.N
    logs = load_logs(log_dir, N)
    sent = {n: np.asarray(lg["sent_ns"], dtype=np.int64) for n, lg in logs.items()}
    t0 = int(logs[0].get("t0_ns", live.attrs.get("live_t0_ns", 0)))
    period = float(live.attrs.get("live_period_s", 0.0))
    meta = {
        "kind": "live",
        "scenario": sc.name,
        "method": res.method,
        "controller": res.controller,
        "receive": str(live.attrs.get("live_receive", sc.protocol.receive)),
        "send": sc.protocol.send,
        "dt": repr(period if sc.dt is None else float(sc.dt)),
        "period_s": repr(period),
        "time": "measured wall clock (ns); step k of node i at its samples' log_time",
        "t0_ns": str(t0),
        "steps": str(K),
        "realization": "measured live",
        "payload": "exact: Z_j(s, tau_bar) (one row); other methods: xi_j(s)",
    }
    payloads = window_payloads(res)
    events: list[tuple[int, int, tuple]] = []
    for n in range(N + 1):
        done = int(logs[n]["steps_done"])
        for k in range(min(done, K + 1)):
            t = int(sent[n][k])
            if t < 0:
                continue
            if n == 0:
                events.append((t, 0, (0, "v", res.v[k])))
                continue
            events.append((t, 0, (n, "y", res.y[k, n - 1])))
            events.append((t, 0, (n, "e", res.e[k, n - 1])))
            if res.xi is not None:
                events.append((t, 0, (n, "xi", res.xi[k, n - 1])))
    for i in range(1, N + 1):
        for src, stamp, _arrival, recv_ns, src_ns in np.asarray(logs[i]["rx"]).tolist():
            if 0 <= stamp <= K:
                events.append((int(recv_ns), 1, (int(src), i, int(stamp), int(src_ns))))
    events.sort(key=lambda ev: (ev[0], ev[1]))
    with atomic_path(path) as tmp, Recorder(tmp, meta) as rec:
        for t, what, body in events:
            if what == 0:
                node, kind, value = body
                rec.sample(node, kind, value, t)
            else:
                j, i, s, pub = body
                rec.window(j, i, s, payloads[(j, i)][s], pub, t)
    return Path(path)
