"""``predsync trace fit TRACE [--dt DT] [--out channels.toml] [--json]``: channels from traffic.

Fits per edge of a per-message trace (a CSV with ``edge_from, edge_to, send_time,
recv_time``, an MCAP recording with ``--topic-map`` for another tool's topics, or a predsync
result file) the latency quantile table and the loss model (docs/traces.md#fitting), prints
the per-edge table (``--json``: the fit dicts) and writes the channels as ``[[edges]]``
tables (``--out``). ``TRACE = cyclonedds-mininet`` is the shipped measurement (per-second
aggregates; its derived channels). ``--bench`` times reading and fitting a synthetic
1,000,000-message trace.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from predsync.cli._common import print_json
from predsync.core.errors import PredsyncError

#: the benchmark's target for 1,000,000 messages (seconds, read + fit)
BENCH_TARGET_S = 10.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    from predsync.cli._common import positive_int

    p = sub.add_parser(
        "trace",
        help="fit channels from a per-message trace or an MCAP recording",
        description=(
            "Per-message traces (docs/traces.md): `predsync trace fit TRACE` fits per edge "
            "the latency distribution (a quantile table in seconds) and the loss model "
            "(Bernoulli or Gilbert-Elliott by BIC) and prints the table."
        ),
    )
    tsub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    f = tsub.add_parser(
        "fit",
        help="fit the channel of every edge of a trace",
        description=(
            "Fit every edge of TRACE: a CSV (edge_from, edge_to, send_time, recv_time; "
            "seconds; empty recv_time = lost), an MCAP recording (publish_time = send, "
            "log_time = arrival), a predsync result file with message_delay, or "
            "'cyclonedds-mininet' (the shipped measurement, docs/traces.md)."
        ),
    )
    f.add_argument("trace", metavar="TRACE", nargs="?", help="trace file or 'cyclonedds-mininet'")
    f.add_argument(
        "--dt",
        type=float,
        default=None,
        help="sampling period (s): show the delays in steps (first sampling instant at or "
        "after arrival) and write delay = the fastest delivery's steps with --out",
    )
    f.add_argument(
        "--out", metavar="FILE", help="write the fitted channels as [[edges]] tables (TOML)"
    )
    f.add_argument("--json", action="store_true", help="print the fits as JSON")
    f.add_argument(
        "--topic-map",
        metavar="MAP",
        help="MCAP of another tool: TOPIC=FROM:TO,... (default: predsync's /predsync/edge_j_i)",
    )
    f.add_argument(
        "--scenario",
        metavar="SCENARIO",
        help="read node names and edges from SCENARIO (names in the trace map to its agents)",
    )
    f.add_argument(
        "--bench",
        action="store_true",
        help="benchmark: write, read and fit a synthetic trace of --messages messages",
    )
    f.add_argument(
        "--messages",
        type=positive_int("--messages"),
        default=1_000_000,
        help="--bench: messages in the synthetic trace (default 1,000,000)",
    )
    f.set_defaults(handler=run)


def _measurement(args: argparse.Namespace) -> int:
    """``trace fit cyclonedds-mininet``: the shipped aggregates and their derived channels."""
    from predsync.scenario import measurement as m
    from predsync.scenario.fit import format_rows

    chans = m.shipped_channels()
    rows = []
    for pct, d in chans.items():
        lat = {k: d["latency_s"][k] for k in ("min", "p50", "p90", "p99", "max")}
        rows.append(
            {
                "from": "publisher",
                "to": f"subscriber ({pct} % emulated loss)",
                "emulated_loss_pct": pct,
                "messages": d["messages"],
                "lost": d["lost"],
                "startup_lost": d["startup_lost"],
                "runs": d["runs"],
                "runs_without_data": d["runs_without_data"],
                "loss": {k: d["loss"][k] for k in
                         ("model", "p", "p_good_to_bad", "p_bad_to_good", "mean_burst", "rate")},
                "latency_s": lat,
            }
        )  # fmt: skip
    if args.out:
        _write_out(args.out, _measurement_toml(chans))
    if args.json:
        print_json(rows)
        return 0
    print(
        f"{m.NAME}: Cyclone DDS (rmw_cyclonedds_cpp) over an emulated link, 1 kB at 30 Hz, "
        "reliable, per-second aggregates of 10 runs x 15 s per loss level (docs/traces.md)"
    )
    short = [dict(r, **{"from": "pub", "to": f"sub@{r['emulated_loss_pct']}%"}) for r in rows]
    print(format_rows(short, args.dt))
    print(
        "  loss: start-up losses before the subscriber matched left out (" + ", ".join(
            f"{r['startup_lost']} at {r['emulated_loss_pct']} %" for r in rows) + "); "
        "latency: derived from per-second min/mean/max/variance (trust mean, spread, max)"
    )  # fmt: skip
    if args.out:
        print(f"  wrote {args.out}")
    return 0


def _measurement_toml(chans: dict[int, dict[str, Any]]) -> str:
    from predsync.scenario.channels import channel_to_toml
    from predsync.scenario.measurement import fitted_channel

    out = [
        "# channels derived from the shipped Cyclone DDS measurement (docs/traces.md): one",
        "# table per emulated loss level; copy the keys of one into a scenario's [network]",
        "# (or an [[edges]] table), which needs dt",
    ]
    for pct, d in chans.items():
        lat = d["latency_s"]
        out += [
            "",
            f"[loss_{pct}pct]  # {d['messages']} messages, {d['lost']} lost; latency p50 "
            f"{lat['p50'] * 1e3:.3g} ms, p99 {lat['p99'] * 1e3:.3g} ms, "
            f"max {lat['max'] * 1e3:.4g} ms",
        ]
        out += channel_to_toml(fitted_channel(pct))
    return "\n".join(out) + "\n"


def _write_out(path: str, text: str) -> None:
    from predsync.cli._common import write_atomic

    write_atomic(path, text)


def run(args: argparse.Namespace) -> int:
    if args.bench:
        return _bench(args)
    if args.trace is None:
        raise PredsyncError("TRACE: expected a trace file (or --bench)")
    from predsync.scenario.measurement import NAME

    if args.trace == NAME and not Path(args.trace).exists():
        return _measurement(args)
    if args.dt is not None and not args.dt > 0:
        raise PredsyncError(f"--dt: expected a sampling period > 0 (seconds), got {args.dt}")
    from predsync.cli._common import output_paths
    from predsync.scenario.fit import fit_trace, fits_toml, format_table
    from predsync.scenario.trace import load_trace, scenario_nodes

    output_paths({"--out": args.out}, {"TRACE": args.trace, "--scenario": args.scenario})
    nodes = edges = None
    delays = None
    dt = args.dt
    if args.scenario:
        from predsync.cli.run import load

        sc = load(args.scenario)
        nodes = scenario_nodes(sc)
        edges = [(e.source, e.target) for e in sc.edges]
        delays = sc.delays()
        dt = dt if dt is not None else sc.dt
    topic_map = None
    if args.topic_map:
        from predsync.scenario.mcap_in import parse_topic_map

        topic_map = parse_topic_map(args.topic_map)
        if nodes is not None:
            topic_map = {t: tuple(nodes.get(x, x) if isinstance(x, str) else x for x in e)
                         for t, e in topic_map.items()}  # fmt: skip
    tr = load_trace(args.trace, nodes=nodes, edges=edges, topic_map=topic_map, dt=dt)
    fits = list(fit_trace(tr).values())
    if args.out:
        _write_out(args.out, fits_toml(fits, dt, str(args.trace), delays))
    if args.json:
        print_json([f.to_dict(table=False) for f in fits])
        return 0
    print(f"{args.trace}: {tr.messages:,} messages on {len(tr.edges)} edges")
    print(format_table(fits, dt))
    if args.out:
        print(f"  wrote {args.out}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    """``trace fit --bench``: a synthetic trace (8 edges, lognormal latencies, Bernoulli and
    Gilbert--Elliott losses) written as CSV, then read and fitted, best of 3."""
    import os
    import tempfile
    import time

    from predsync.scenario.fit import fit_trace, lognormal, synthetic_trace
    from predsync.scenario.trace import read_trace, write_trace_csv

    edges = 8
    per = max(1, args.messages // edges)
    spec: dict[tuple[int, int], dict[str, Any]] = {}
    for k in range(edges):
        kw: dict[str, Any] = {"period": 0.01, "latency": lognormal(0.002 + 0.001 * k, 0.6)}
        kw.update({"burst": (0.02, 0.4)} if k % 2 else {"loss": 0.05})
        spec[(k, k + 1)] = kw
    tr = synthetic_trace(spec, per, seed=1)
    totals, reads = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "trace.csv")
        write_trace_csv(tr, path)
        size = os.path.getsize(path)
        for _ in range(3):
            t0 = time.perf_counter()
            got = read_trace(path)
            t1 = time.perf_counter()
            fits = fit_trace(got)
            t2 = time.perf_counter()
            reads.append(t1 - t0)
            totals.append(t2 - t0)
    load = os.getloadavg()[0]
    out = {
        "messages": got.messages,
        "edges": len(got.edges),
        "csv_mb": size / 1e6,
        "read_s": min(reads),
        "read_fit_s": min(totals),
        "runs_s": totals,
        "target_s": BENCH_TARGET_S,
        "load_average_1min": load,
    }
    if args.json:
        print_json(out)
        return 0
    first = fits[(0, 1)]
    print(
        f"predsync trace fit --bench: {got.messages:,} messages on {len(got.edges)} edges, CSV "
        f"{size / 1e6:.1f} MB (load average {load:.2f} on {os.cpu_count()} cores)"
    )
    print(f"  read        best {min(reads):.3f} s")
    print(
        f"  read + fit  best {min(totals):.3f} s, worst {max(totals):.3f} s "
        f"({got.messages / min(totals) / 1e6:.2f} M messages/s); target < {BENCH_TARGET_S:g} s"
    )
    print(f"  edge 0->1: loss model {first.loss.model}, {first.lost:,} lost", file=sys.stdout)
    return 0
