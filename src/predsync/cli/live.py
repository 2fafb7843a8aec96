"""``predsync live SCENARIO --period 20ms --steps K --out DIR``: every node its own process.

Runs the exosystem and every agent as separate OS processes that step on their own
clocks and exchange their messages over Cyclone DDS (loopback by default), merges their
logs into the result file of ``predsync run`` plus the measured realization, replays it
in one process, and prints the certificate next to ``T``. ``--bench`` measures how many
agents hold a period on this machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from predsync.cli._common import positive_int, print_json, write_atomic
from predsync.core.errors import PredsyncError
from predsync.core.vocabulary import CONTROLLERS, METHODS, RECEIVE


def _duration(text: str) -> int:
    from predsync.live.clock import parse_duration_ns

    try:
        return parse_duration_ns(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_duration.__name__ = "--period"


def _kill(text: str) -> tuple[int, int]:
    parts = text.split(":")
    try:
        i, k = (int(parts[0]), int(parts[1])) if len(parts) == 2 else (None, None)
    except ValueError:
        i = k = None
    if i is None or k is None or i < 0 or k < 0:
        raise argparse.ArgumentTypeError(f"expected AGENT:STEP with integers >= 0, got {text!r}")
    return i, k


_kill.__name__ = "--kill-agent"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="run every node as its own process over Cyclone DDS",
        description=(
            "Run SCENARIO live: the exosystem and every agent in their own OS processes, each "
            "stepping at t0 + k * period on its own clock and exchanging stamped messages over "
            "Cyclone DDS (loopback 127.0.0.1 unless --dds-config says otherwise). Writes "
            "DIR/live.nc (the variables of `predsync run --out` plus message_delay, latencies, "
            "deadline misses and step times), replays the measured realization in one process "
            "and prints the exactness certificate next to T. See docs/live.md."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", nargs="?", help="scenario TOML file")
    p.add_argument(
        "--period",
        type=_duration,
        default=20_000_000,
        help="step period with a unit: 20ms (default), 0.05s, 500us",
    )
    p.add_argument(
        "--steps", type=positive_int("--steps"), default=None, help="K (default: the scenario's)"
    )
    p.add_argument(
        "--method",
        choices=[m for m in METHODS if m != "delay-free"],
        default="exact",
        help="observer protocol (delay-free has no channel)",
    )
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="state or output")
    p.add_argument(
        "--receive",
        choices=RECEIVE,
        default="playout",
        help=(
            "receive policy (docs/networks.md), over messages held until their stamp plus the "
            "nominal delay: playout (default: the message stamped k - tau_bar, else the "
            "oldest newer one at least tau old, else the freshest older), freshest (the "
            "newest, read by its age), nominal (the latest arrival read as tau old)"
        ),
    )
    p.add_argument("--out", metavar="DIR", help="output directory (live.nc, logs/, index.html)")
    p.add_argument(
        "--domain", type=int, default=None, help="DDS domain id (default: a free one, 1..232)"
    )
    p.add_argument(
        "--dds-config",
        metavar="FILE",
        default=None,
        help="a Cyclone DDS XML configuration instead of the shipped loopback one",
    )
    p.add_argument(
        "--plant",
        metavar="MODULE:FACTORY",
        default=None,
        help="plant factory(agent, A, B, C, x0, controller) (default: simulate x+ = A x + B u)",
    )
    p.add_argument(
        "--on-crash",
        choices=("stop", "continue"),
        default="stop",
        help="when a process dies: stop the others (default) or run on without it",
    )
    p.add_argument(
        "--kill-agent",
        metavar="AGENT:STEP",
        type=_kill,
        action="append",
        default=[],
        help="fault injection: SIGKILL that node's process after STEP (repeatable)",
    )
    p.add_argument(
        "--priority",
        type=int,
        default=None,
        metavar="P",
        help="run every node under SCHED_FIFO at priority P (1..99; needs root or CAP_SYS_NICE)",
    )
    p.add_argument("--report", action="store_true", help="write DIR/index.html with figures")
    p.add_argument(
        "--mcap",
        metavar="FILE",
        help="also write the run as MCAP with ROS 2 schemas in its measured time "
        "(docs/traces.md); `predsync run --replay-delays FILE` replays it",
    )
    p.add_argument(
        "--bench",
        action="store_true",
        help="benchmark: the most agents that hold --period with < 0.1%% deadline misses",
    )
    p.add_argument(
        "--agents",
        metavar="LIST",
        default="4,8,16,24,32,48",
        help="--bench: agent counts to try, comma-separated (default 4,8,16,24,32,48)",
    )
    p.add_argument("--json", action="store_true", help="print the JSON summary")
    p.add_argument("--quiet", action="store_true", help="no text summary")
    p.set_defaults(handler=run)


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3g} ms"


def format_text(session, scenario) -> str:
    """The text summary of a live run."""
    import numpy as np

    live, out = session.live, session.outcome
    res = live.result
    m = res.metrics()
    network = live.attrs.get("live_network", "")
    lines = [
        f"{scenario.name} live: {session.processes} processes over Cyclone DDS ({network}, "
        f"domain {session.domain}), period {live.attrs['live_period_s'] * 1e3:g} ms, "
        f"K = {res.steps}",
        f"  method {res.method}, {res.controller} feedback, receive "
        f"{live.attrs['live_receive']}; discovery {out.discovery_s:.2g} s, run {out.run_s:.3g} s",
        f"  ISE                  {m['ise']:.6g}",
        f"  final |e|            {m['final_abs_e']:.3g}",
        "  certificate (delays in steps; exact from: prediction_exact_from, Lemma 1: <= T_j)",
        "  edge   tau  realized  misses  fills  max age  exact from  T_j",
    ]
    for row in live.certificate():
        lo, hi = row["delay_min"], row["delay_max"]
        realized = "-" if lo is None else (f"{lo}" if lo == hi else f"{lo}..{hi}")
        k0 = row["prediction_exact_from"]
        k0s = "-" if row["edge"].startswith("0->") else ("never" if k0 is None else str(k0))
        lines.append(
            f"  {row['edge']:<6} {row['tau']:>3}  {realized:>8}  {row['deadline_misses']:>6}  "
            f"{row['fill_steps']:>5}  {row['max_age'] if row['max_age'] is not None else '-':>7}"
            f"  {k0s:>10}  {row['T']:>3}"
        )
    for e, (j, i) in enumerate(live.edges):
        d = live.message_delay[e]
        values, counts = np.unique(d[d >= 0], return_counts=True)
        if values.size > 1:  # the network added jitter on this edge: its distribution
            dist = ", ".join(f"{v} x{c}" for v, c in zip(values, counts, strict=True))
            lines.append(f"  {j}->{i} realized delays (steps x messages): {dist}")
    for n, text in enumerate(_learned_bounds(scenario, live.message_delay).values()):
        lines.append(f"  {'bounds learned' if n == 0 else '':<20} {text}")
    lat = live.arrival_latency[np.isfinite(live.arrival_latency)]
    if lat.size:
        p50, p99 = np.quantile(lat, [0.5, 0.99])
        lines.append(
            f"  message latency      p50 {_ms(p50)}, p99 {_ms(p99)}, max {_ms(lat.max())} "
            f"({lat.size} messages)"
        )
    ct = live.compute_time[np.isfinite(live.compute_time)]
    late = live.step_lateness
    over = int(np.sum(late >= live.attrs["live_period_s"]))
    n_miss = int(live.deadline_miss.sum())
    lines.append(
        f"  step time            p50 {_ms(np.median(ct))}, max {_ms(ct.max())}; "
        f"steps begun a period late: {over}; deadline misses: {n_miss}"
    )
    same = (
        "the same message used on every edge at every step"
        if session.usage_mismatches == 0
        else f"{session.usage_mismatches} (edge, step) entries used another message"
    )
    lines.append(
        f"  replay               max |live - replay| = {session.replay_difference:.3g} "
        f"(v, xi, x, u); {same}"
    )
    for c in out.crashes:
        lines.append(f"  fault                {c.describe()}")
    for f in session.files:
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def _learned_bounds(scenario, message_delay) -> dict:
    """Per edge outside its bound on the live realization: the sentence of the bound that
    would have covered it (docs/networks.md#bounds-learned-from-a-run)."""
    from predsync.scenario.channels import edge_channels
    from predsync.simulation.realization import realization_from_delays
    from predsync.simulation.selection import bound_suggestions

    real = realization_from_delays(scenario, message_delay, source="live")
    return {e: text for e, (_, _, text) in bound_suggestions(real, edge_channels(scenario)).items()}


def summary(session) -> dict:
    """The JSON summary: ``SimulationResult.summary()`` plus a ``live`` section."""
    import numpy as np

    live = session.live
    s = live.result.summary()
    learned = _learned_bounds(live.result.scenario, live.message_delay)
    if learned:  # docs/networks.md#bounds-learned-from-a-run
        s["bound_suggestions"] = list(learned.values())
    lat = live.arrival_latency[np.isfinite(live.arrival_latency)]
    s["live"] = {
        "processes": session.processes,
        "domain": session.domain,
        "period_s": live.attrs["live_period_s"],
        "receive": live.attrs["live_receive"],
        "discovery_s": session.outcome.discovery_s,
        "certificate": live.certificate(),
        "latency_p50_s": float(np.quantile(lat, 0.5)) if lat.size else None,
        "latency_p99_s": float(np.quantile(lat, 0.99)) if lat.size else None,
        "deadline_misses": int(live.deadline_miss.sum()),
        "replay_max_abs_difference": session.replay_difference,
        "replay_usage_mismatches": session.usage_mismatches,
        "crashes": [c.describe() for c in session.outcome.crashes],
        "files": [str(f) for f in session.files],
    }
    return s


def run(args: argparse.Namespace) -> int:
    if args.bench:
        return _run_bench(args)
    if args.scenario is None:
        raise PredsyncError("SCENARIO: expected a scenario file (or --bench)")
    if args.out is None and not args.mcap:
        raise PredsyncError("--out: expected a directory for live.nc and the logs (or --mcap)")
    if args.out is None and args.report:
        raise PredsyncError("--report: expected --out DIR for the page")
    mcap = None
    if args.mcap:
        from predsync.cli._common import output_paths

        mcap = output_paths({"--mcap": args.mcap}, {"the scenario file": args.scenario})["--mcap"]
    if args.out is not None:
        return _run_live(args, mcap)
    import shutil
    import tempfile

    # --mcap alone: the logs and live.nc of the run go to a folder removed afterwards
    args.out = tempfile.mkdtemp(prefix="predsync-live-")
    kept = False
    try:
        return _run_live(args, mcap, scratch=True)
    except PredsyncError as exc:
        kept = "logs in" in str(exc)  # a stopped run keeps its logs for the user
        raise
    finally:
        if not kept:
            shutil.rmtree(args.out, ignore_errors=True)


def _run_live(args: argparse.Namespace, mcap: Path | None, scratch: bool = False) -> int:
    """The live run of :func:`run`; ``scratch``: ``args.out`` is a temporary folder."""
    from predsync.cli.run import load
    from predsync.live.session import run_live

    sc = load(args.scenario)
    real = [i for i, ag in enumerate(sc.agents, 1) if ag.plant is not None]
    if real and args.plant is None:  # live.plant takes them; its launcher does not yet
        raise PredsyncError(
            f"{args.scenario}: agents[{real[0]}].plant: the live runtime drives the design "
            "models; expected a scenario without plant tables (predsync run simulates them, "
            "docs/engine.md#plants), or a plant of your own (--plant MODULE:FACTORY)"
        )
    session = run_live(
        sc,
        args.out,
        method=args.method,
        controller=args.controller,
        receive=args.receive,
        period_ns=args.period,
        steps=args.steps,
        domain=args.domain,
        dds_config=args.dds_config,
        plant=args.plant,
        on_crash=args.on_crash,
        crash=dict(args.kill_agent),
        priority=args.priority,
    )
    crashes = session.outcome.crashes
    if session.live is None:  # a crash stopped the run
        what = "; ".join(c.describe() for c in crashes)
        raise PredsyncError(
            f"live run stopped: {what}; the other processes were stopped "
            f"(logs in {Path(args.out) / 'logs'})"
        )
    if mcap is not None:
        from predsync.live.mcap import write_live_mcap

        session.files.append(write_live_mcap(session.live, Path(args.out) / "logs", mcap))
    if scratch:  # nothing of the temporary folder is left to show
        session.files[:] = [f for f in session.files if not str(f).startswith(str(args.out))]
    if args.report:
        from predsync.live.report import write_report

        session.files.append(write_report(session, args.out))
    if args.json:
        print_json(summary(session))
    elif not args.quiet:
        print(format_text(session, sc))
    if crashes:
        what = "; ".join(c.describe() for c in crashes)
        raise PredsyncError(
            f"live run: {what}; its receivers fell back ({args.receive}: the message its rule "
            f"picks among those that arrived, read by age and filled by S) and the result marks "
            f"its rows nan"
        )
    return 0


def _run_bench(args: argparse.Namespace) -> int:
    """``predsync live --bench [--agents 4,8,..] [--period 20ms] [--steps K] [--out FILE]``."""
    from predsync.live.bench import HEADER, bench_live

    try:
        counts = sorted({int(x) for x in args.agents.split(",") if x.strip()})
    except ValueError:
        raise PredsyncError(
            f"--agents: expected agent counts like 4,8,16, got {args.agents!r}"
        ) from None
    if not counts or counts[0] < 1:
        raise PredsyncError(f"--agents: expected agent counts >= 1, got {args.agents!r}")
    steps = args.steps or 500
    quiet = args.json or args.quiet
    if not quiet:
        print(
            f"predsync live --bench: random layered scenarios (mean in-degree 3, delays 1..10, "
            f"q = 2), {steps} steps at {args.period / 1e6:g} ms, loopback Cyclone DDS, "
            f"{'normal scheduling' if args.priority is None else f'SCHED_FIFO {args.priority}'}"
        )
        print(HEADER)
    result = bench_live(
        counts,
        args.period,
        steps,
        report=(lambda s: None) if quiet else print,
        priority=args.priority,
    )
    best = result["best"]
    if args.out:
        import json

        write_atomic(args.out, json.dumps(result, indent=2) + "\n")
    if args.json:
        print_json(result)
    elif not args.quiet:
        for label, b in (
            ("", best),
            (" outside machine-wide stalls", result["best_outside_stalls"]),
        ):
            if b is None:
                print(
                    f"  no agent count held {args.period / 1e6:g} ms with < 0.1% deadline "
                    f"misses{label}"
                )
            else:
                print(
                    f"  largest N holding {args.period / 1e6:g} ms with < 0.1% deadline misses"
                    f"{label}: {b['agents']} agents ({b['processes']} processes), latency p50 "
                    f"{b['latency_p50_ms']:.2f} ms, p99 {b['latency_p99_ms']:.2f} ms"
                )
        if args.out:
            print(f"  wrote {args.out}")
    return 0
