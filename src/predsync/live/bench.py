"""``predsync live --bench``: how many agents hold a period on this machine.

For each agent count ``N`` a random layered scenario
(:func:`predsync.scenario.generate.random_scenario`, mean in-degree 3, delays 1..10, ``q = 2``,
seed ``N``) runs live -- ``N + 1`` processes over loopback Cyclone DDS -- for ``--steps`` steps at
``--period``. Printed per ``N``: the deadline-miss rate (misses over the messages due, i.e. over
edges and steps ``k >= tau``), steps begun a whole period late, message latency p50/p99, discovery
time and how busy the machine's cores were (every process on the host, from ``/proc/stat``).
The answer is the largest ``N`` whose miss rate is below 0.1 %. A shared or virtual machine
also stalls *every* process at once now and then (on the development VM a lone
``SCHED_FIFO`` process sleeping 1 ms in a loop overslept once by 101 ms in 10 s); the steps
every process began half a period late are counted as *stall steps*, and the miss rate
is also given without the misses whose message was in flight across one. The run stops
after two counts in a row whose miss rate outside stalls is 0.1 % or more. ``--priority P``
runs every process under ``SCHED_FIFO``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["HEADER", "bench_live"]

#: the miss rate a period is "held" with
MISS_TARGET = 0.001


def _cpu_times() -> tuple[float, float]:
    with open("/proc/stat") as fh:
        vals = [float(v) for v in fh.readline().split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    return sum(vals), idle


def bench_one(
    N: int, period_ns: int, steps: int, out: Path, seed: int | None = None, priority=None
) -> dict:
    """One live run of a random ``N``-agent scenario; its numbers."""
    from predsync.live.session import run_live
    from predsync.scenario.generate import random_scenario

    sc = random_scenario(
        N=N,
        mean_in_degree=3.0,
        delay_range=(1, 10),
        q=2,
        steps=steps,
        seed=N if seed is None else seed,
    )
    total0, idle0 = _cpu_times()
    t = time.monotonic()
    session = run_live(sc, out, period_ns=period_ns, steps=steps, priority=priority)
    wall = time.monotonic() - t
    total1, idle1 = _cpu_times()
    live = session.live
    if live is None:  # a process died: the row says which, and the count does not hold
        return {
            "agents": N,
            "processes": N + 1,
            "edges": len(sc.edges),
            "crashed": "; ".join(c.describe() for c in session.outcome.crashes),
            "messages": session.outcome.messages,
            "miss_rate": float("nan"),
            "miss_rate_outside_stalls": float("nan"),
        }
    tau = np.array([e.delay for e in sc.edges])[:, None]
    due = np.arange(steps + 1)[None, :] >= tau
    misses = int(live.deadline_miss[due].sum())
    # machine-wide stalls: steps every process began half a period late or more (the VM
    # or host held all of them; a lone idle probe sees the same). A miss is stall-related
    # if a stall step lies between the send step of the message due and its use.
    stall = np.nanmin(live.step_lateness, axis=0) >= period_ns / 2e9
    cum = np.concatenate([[0], np.cumsum(stall)])
    k = np.arange(steps + 1)[None, :]
    lo = np.clip(k - tau, 0, steps)
    near_stall = (cum[k + 1] - cum[lo]) > 0
    clear = due & ~near_stall
    misses_clear = int(live.deadline_miss[clear].sum())
    lat = live.arrival_latency[np.isfinite(live.arrival_latency)]
    late = int(np.sum(live.step_lateness >= period_ns / 1e9))
    busy = 1.0 - (idle1 - idle0) / max(total1 - total0, 1e-9)
    return {
        "agents": N,
        "processes": N + 1,
        "edges": len(sc.edges),
        "steps": steps,
        "period_ms": period_ns / 1e6,
        "messages_due": int(due.sum()),
        "deadline_misses": misses,
        "miss_rate": misses / max(int(due.sum()), 1),
        "late_steps": late,
        "stall_steps": int(stall.sum()),
        "messages_due_outside_stalls": int(clear.sum()),
        "deadline_misses_outside_stalls": misses_clear,
        "miss_rate_outside_stalls": misses_clear / max(int(clear.sum()), 1),
        "latency_p50_ms": float(np.quantile(lat, 0.5) * 1e3) if lat.size else None,
        "latency_p99_ms": float(np.quantile(lat, 0.99) * 1e3) if lat.size else None,
        "step_time_p99_ms": float(np.nanquantile(live.compute_time, 0.99) * 1e3),
        "discovery_s": float(session.outcome.discovery_s),
        "wall_s": wall,
        "cpu_busy": busy,
        "replay_usage_mismatches": session.usage_mismatches,
    }


def bench_live(counts, period_ns: int, steps: int, report=print, priority=None) -> dict:
    """Run :func:`bench_one` for increasing ``counts``; stop after two that miss >= 0.1 %."""
    rows = []
    failed = 0
    with tempfile.TemporaryDirectory(prefix="predsync-live-bench-") as tmp:
        for N in sorted(counts):
            row = bench_one(N, period_ns, steps, Path(tmp) / f"N{N}", priority=priority)
            rows.append(row)
            report(_format_row(row))
            failed = failed + 1 if not row["miss_rate_outside_stalls"] < MISS_TARGET else 0
            if failed == 2:
                break
    held = [r for r in rows if r["miss_rate"] < MISS_TARGET]
    best = max(held, key=lambda r: r["agents"]) if held else None
    held = [r for r in rows if r["miss_rate_outside_stalls"] < MISS_TARGET]
    best_clear = max(held, key=lambda r: r["agents"]) if held else None
    sched = "normal" if priority is None else f"SCHED_FIFO {priority}"
    return {
        "period_ms": period_ns / 1e6,
        "steps": steps,
        "scheduling": sched,
        "rows": rows,
        "best": best,
        "best_outside_stalls": best_clear,
    }


HEADER = (
    "  agents  procs  edges   misses / due   miss rate  outside stalls  stall steps  "
    "latency p50 / p99   step p99  discovery  cpu busy"
)


def _format_row(r: dict) -> str:
    if "crashed" in r:
        return f"  {r['agents']:>6}  {r['processes']:>5}  {r['edges']:>5}  crashed: {r['crashed']}"
    lat = (
        f"{r['latency_p50_ms']:.2f} / {r['latency_p99_ms']:.2f} ms"
        if r["latency_p50_ms"] is not None
        else "-"
    )
    return (
        f"  {r['agents']:>6}  {r['processes']:>5}  {r['edges']:>5}  "
        f"{r['deadline_misses']:>6} / {r['messages_due']:<6}  {100 * r['miss_rate']:>8.3f}%  "
        f"{100 * r['miss_rate_outside_stalls']:>13.3f}%  {r['stall_steps']:>11}  "
        f"{lat:>17}  {r['step_time_p99_ms']:>6.2f} ms  "
        f"{r['discovery_s']:>7.1f} s  {100 * r['cpu_busy']:>7.0f}%"
    )
