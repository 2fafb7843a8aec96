"""``predsync live --bench``: how many agents hold a period on this machine, or on test hosts.

For each agent count ``N`` a random layered scenario
(:func:`predsync.scenario.generate.random_scenario`, mean in-degree 3, delays 1..10, ``q = 2``,
seed ``N``) runs live -- ``N + 1`` processes over loopback Cyclone DDS, or with ``hosts = H``
on ``H`` namespace test hosts (:mod:`predsync.live.testhosts`: the exosystem on the first,
the agents round robin on the others) -- for ``--steps`` steps at ``--period``. Printed per
``N``: the deadline-miss rate (the misses the channel does not explain over the messages
due, :func:`predsync.live.session.miss_masks`), steps begun a whole period late, message
latency p50/p99 (with hosts: also over the edges between hosts), step time p50/p99,
discovery time and how busy the machine's cores were (every process on the host, from
``/proc/stat``). The answer is the largest ``N`` whose miss rate is below 0.1 %.

A shared or virtual machine also stalls *every* process at once now and then (on the
development VM a lone ``SCHED_FIFO`` process sleeping 1 ms in a loop overslept once by
101 ms in 10 s); the steps every process began half a period late are counted as *stall
steps*, and the miss rate is also given without the misses whose message was in flight
across one. The run stops after two counts in a row whose miss rate outside stalls is
0.1 % or more. ``--priority P`` runs every process under ``SCHED_FIFO``. ``emulate=True``
gives every edge the channel ``jitter = 2, loss = 0.1, margin = 1`` and runs with
``--emulate``, after the same scenario (the same design bounds) over the real network
alone: the two rows' step times are the cost of the receivers' holding and dropping.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["HEADER", "bench_live", "bench_one", "bench_scenario"]

#: the miss rate a period is "held" with
MISS_TARGET = 0.001


def _cpu_times() -> tuple[float, float]:
    with open("/proc/stat") as fh:
        vals = [float(v) for v in fh.readline().split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    return sum(vals), idle


def bench_scenario(N: int, steps: int, seed: int | None = None, emulate: bool = False):
    """The random scenario of :func:`bench_one` (with ``emulate``: over a lossy channel)."""
    from dataclasses import replace

    from predsync.scenario.channels import Channel, Network
    from predsync.scenario.generate import random_scenario

    sc = random_scenario(
        N=N,
        mean_in_degree=3.0,
        delay_range=(1, 10),
        q=2,
        steps=steps,
        seed=N if seed is None else seed,
    )
    if emulate:
        chan = Channel(jitter=2, loss=0.1, margin=1)
        sc = replace(sc, network=Network(seed=N, defaults=chan))
    return sc


def _quantiles(values: np.ndarray, scale: float = 1e3) -> tuple[float | None, float | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None, None
    p50, p99 = np.quantile(v, [0.5, 0.99])
    return float(p50 * scale), float(p99 * scale)


def bench_one(
    N: int,
    period_ns: int,
    steps: int,
    out: Path,
    seed: int | None = None,
    priority=None,
    hosts=None,
    emulate: bool = False,
    channel: bool | None = None,
) -> dict[str, Any]:
    """One live run of a random ``N``-agent scenario (on ``hosts``, a
    :class:`~predsync.live.testhosts.TestHosts`, if given; over the lossy channel's design
    if ``channel``, default ``emulate``); its numbers."""
    from predsync.live.session import miss_masks, run_live

    channel = emulate if channel is None else channel
    sc = bench_scenario(N, steps, seed, channel)
    plan = hosts.plan(N) if hosts is not None else None
    total0, idle0 = _cpu_times()
    t = time.monotonic()
    session = run_live(
        sc, out, period_ns=period_ns, steps=steps, priority=priority, hosts=plan, emulate=emulate
    )
    wall = time.monotonic() - t
    total1, idle1 = _cpu_times()
    live = session.live
    row: dict[str, Any] = {"agents": N, "processes": N + 1, "edges": len(sc.edges)}
    if session.status == "interrupted":  # Ctrl-C or SIGTERM stops the whole benchmark
        raise KeyboardInterrupt
    if live is None or session.status != "completed" or session.run is None:
        what = "; ".join(c["text"] for c in session.crashes) or session.status
        return row | {
            "crashed": what,
            "miss_rate": float("nan"),
            "miss_rate_outside_stalls": float("nan"),
        }
    due, missed = miss_masks(live, session.run, emulate)
    # machine-wide stalls: steps every process began half a period late or more (the VM
    # or host held all of them; a lone idle probe sees the same). A miss is stall-related
    # if a stall step lies between the send step of the message due and its use.
    stall = np.nanmin(live.step_lateness, axis=0) >= period_ns / 2e9
    cum = np.concatenate([[0], np.cumsum(stall)])
    tau_bar = session.run.tau_bar[:, None]
    k = np.arange(steps + 1)[None, :]
    lo = np.clip(k - tau_bar, 0, steps)
    near_stall = (cum[k + 1] - cum[lo]) > 0
    clear = due & ~near_stall
    lat50, lat99 = _quantiles(live.arrival_latency)
    cross50 = cross99 = None
    if plan is not None:
        across = np.array([plan.placement[j] != plan.placement[i] for j, i in live.edges])
        cross50, cross99 = _quantiles(live.arrival_latency[across])
    step50, step99 = _quantiles(live.compute_time)
    busy = 1.0 - (idle1 - idle0) / max(total1 - total0, 1e-9)
    return row | {
        "steps": steps,
        "period_ms": period_ns / 1e6,
        "hosts": 1 if plan is None else len(plan.hosts),
        "emulate": emulate,
        "channel": bool(channel),
        "messages_due": int(due.sum()),
        "deadline_misses": int(missed.sum()),
        "miss_rate": float(missed.sum()) / max(int(due.sum()), 1),
        "late_steps": int(np.sum(live.step_lateness >= period_ns / 1e9)),
        "stall_steps": int(stall.sum()),
        "messages_due_outside_stalls": int(clear.sum()),
        "deadline_misses_outside_stalls": int((missed & clear).sum()),
        "miss_rate_outside_stalls": float((missed & clear).sum()) / max(int(clear.sum()), 1),
        "latency_p50_ms": lat50,
        "latency_p99_ms": lat99,
        "latency_cross_p50_ms": cross50,
        "latency_cross_p99_ms": cross99,
        "step_time_p50_ms": step50,
        "step_time_p99_ms": step99,
        "discovery_s": float(session.options["outcome"]["discovery_s"]),
        "wall_s": wall,
        "cpu_busy": busy,
        "replay_usage_mismatches": session.usage_mismatches,
    }


def bench_live(
    counts, period_ns: int, steps: int, report=print, priority=None, hosts=None, emulate=False
) -> dict[str, Any]:
    """Run :func:`bench_one` for increasing ``counts`` (on ``hosts`` namespace test hosts, if
    given); stop after two in a row that miss >= 0.1 %."""
    rows = []
    failed = 0
    with contextlib.ExitStack() as stack:
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="predsync-live-bench-"))
        th = None
        if hosts:
            from predsync.live.testhosts import TestHosts

            th = stack.enter_context(TestHosts(int(hosts)))
        for N in sorted(counts):
            for emu in (False, True) if emulate else (False,):
                row = bench_one(
                    N, period_ns, steps, Path(tmp) / f"N{N}{'e' if emu else ''}",
                    priority=priority, hosts=th, emulate=emu, channel=emulate,
                )  # fmt: skip
                rows.append(row)
                report(_format_row(row))
                if not emu:  # the count holds or not on the real network's row
                    real = row
            failed = failed + 1 if not real["miss_rate_outside_stalls"] < MISS_TARGET else 0
            if failed == 2:
                break
    held = [r for r in rows if r["miss_rate"] < MISS_TARGET and not r.get("emulate")]
    best = max(held, key=lambda r: r["agents"]) if held else None
    held = [r for r in rows if r["miss_rate_outside_stalls"] < MISS_TARGET and not r.get("emulate")]
    best_clear = max(held, key=lambda r: r["agents"]) if held else None
    sched = "normal" if priority is None else f"SCHED_FIFO {priority}"
    return {
        "period_ms": period_ns / 1e6,
        "steps": steps,
        "scheduling": sched,
        "hosts": int(hosts) if hosts else 1,
        "emulate": bool(emulate),
        "rows": rows,
        "best": best,
        "best_outside_stalls": best_clear,
    }


HEADER = (
    "  agents  procs  edges  channel   misses / due   miss rate  outside stalls  stall steps  "
    "latency p50 / p99  across hosts p50 / p99  step p50 / p99  discovery  cpu busy"
)


def _pair(a, b) -> str:
    return "-" if a is None else f"{a:.2f} / {b:.2f} ms"


def _format_row(r: dict) -> str:
    if "crashed" in r:
        return f"  {r['agents']:>6}  {r['processes']:>5}  {r['edges']:>5}  failed: {r['crashed']}"
    return (
        f"  {r['agents']:>6}  {r['processes']:>5}  {r['edges']:>5}  "
        f"{'emulated' if r.get('emulate') else 'real':>7}  "
        f"{r['deadline_misses']:>6} / {r['messages_due']:<6}  {100 * r['miss_rate']:>8.3f}%  "
        f"{100 * r['miss_rate_outside_stalls']:>13.3f}%  {r['stall_steps']:>11}  "
        f"{_pair(r['latency_p50_ms'], r['latency_p99_ms']):>17}  "
        f"{_pair(r['latency_cross_p50_ms'], r['latency_cross_p99_ms']):>22}  "
        f"{_pair(r['step_time_p50_ms'], r['step_time_p99_ms']):>14}  "
        f"{r['discovery_s']:>7.1f} s  {100 * r['cpu_busy']:>7.0f}%"
    )
