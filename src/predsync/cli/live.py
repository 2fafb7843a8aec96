"""``predsync live SCENARIO --steps K --out DIR``: every node its own process, on its host.

Runs the exosystem and every agent as separate OS processes (on the hosts of ``--hosts``, or
on namespace test hosts of ``--make-test-hosts N``) that step on their own clocks, aligned to
the exosystem's, and exchange their messages over Cyclone DDS (loopback by default), merges
their logs into the result file of ``predsync run`` plus the measured realization, replays it
in one process, and prints the certificate next to ``T``. Every way a run ends writes the
result file (``--merge DIR`` makes it from the logs of any stopped run). ``--bench`` measures
how many agents hold a period on this machine or on test hosts.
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
        raise argparse.ArgumentTypeError(f"expected NODE:STEP with integers >= 0, got {text!r}")
    return i, k


_kill.__name__ = "--kill-agent"


def _clock_error(text: str):
    from predsync.live.timesync import parse_clock_error

    try:
        return parse_clock_error(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_clock_error.__name__ = "--clock-error"


def _scale(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not x > 0 or x == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number > 0 such as 2 or 0.5, got {text!r}")
    return x


_scale.__name__ = "--time-scale"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="run every node as its own process over Cyclone DDS",
        description=(
            "Run SCENARIO live: the exosystem and every agent in their own OS processes (on "
            "this host, on the hosts of --hosts, or on --make-test-hosts N namespace hosts), "
            "each stepping at t0 + k * period on its own clock, aligned to the exosystem's by "
            "a two-way time transfer, and exchanging stamped messages over Cyclone DDS "
            "(loopback 127.0.0.1 on one host). Writes DIR/live.nc (the variables of `predsync "
            "run --out` plus message_delay, latencies, deadline misses, step times and clock "
            "offsets) however the run ends, replays the measured realization in one process "
            "and prints the exactness certificate next to T. Exit status: 0 completed, 2 a "
            "node failed, 3 more than 1% of the messages due were missed, 130/143/129 "
            "interrupted (SIGINT/SIGTERM/SIGHUP). See docs/live.md."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", nargs="?", help="scenario TOML file")
    p.add_argument(
        "--period",
        type=_duration,
        default=None,
        help="step period with a unit: 20ms, 0.05s, 500us (default: the scenario's dt, else "
        "20ms); a period other than dt needs --time-scale",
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
    p.add_argument(
        "--out",
        metavar="DIR",
        help="output directory (live.nc, logs/, index.html); without it, a temporary folder "
        "removed after a run that exits 0 (kept, and named, otherwise)",
    )
    p.add_argument(
        "--domain", type=int, default=None, help="DDS domain id (default: a free one, 1..232)"
    )
    p.add_argument(
        "--dds-config",
        metavar="FILE",
        default=None,
        help="a Cyclone DDS XML configuration instead of the one written per host (its "
        "address, every host a unicast peer, multicast off; docs/live.md#hosts)",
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
        metavar="NODE:STEP",
        type=_kill,
        action="append",
        default=[],
        help="fault injection: SIGKILL that node's process after STEP (repeatable; node 0 is "
        "the exosystem)",
    )
    p.add_argument(
        "--hosts",
        metavar="HOSTS.toml",
        default=None,
        help="the hosts of the run: [[hosts]] name, address, command ('ip netns exec NS "
        "{cmd}', 'ssh HOST {cmd}'), [placement] node = host (docs/live.md#hosts); with "
        "--make-test-hosts and no SCENARIO: the hosts file to write",
    )
    p.add_argument(
        "--make-test-hosts",
        metavar="N",
        type=positive_int("--make-test-hosts"),
        default=None,
        help="N network-namespace hosts on this machine (root): with SCENARIO, run on them "
        "(exosystem on h1, agents round robin on the others) and remove them afterwards; "
        "without, make them, write --hosts FILE and keep them until --remove-test-hosts FILE",
    )
    p.add_argument(
        "--remove-test-hosts",
        metavar="HOSTS.toml",
        default=None,
        help="remove the namespace hosts a --make-test-hosts hosts file names",
    )
    p.add_argument(
        "--emulate",
        action="store_true",
        help="every receiver applies the scenario's channel (jitter, loss, burst, true_delay: "
        "the realization predsync run draws from its seed) on top of the real network",
    )
    p.add_argument(
        "--time-scale",
        metavar="X",
        type=_scale,
        default=None,
        help="run X times slower than the scenario's dt (0.5: twice as fast): period X dt; "
        "every delay in seconds and the time axis are scaled, and the result says so",
    )
    p.add_argument(
        "--clock-error",
        metavar="NODE:OFFSET[:PPM]",
        type=_clock_error,
        action="append",
        default=[],
        help="emulate a wrong clock on a node, e.g. 2:+0.7s:+80ppm (repeatable); the run "
        "aligns every clock to the exosystem's anyway",
    )
    p.add_argument(
        "--merge",
        metavar="DIR",
        default=None,
        help="write DIR/live.nc from the logs of a stopped run (interrupted, a node failed, "
        "the launcher killed)",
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
        help="--bench: agent counts to try, comma-separated (default 4,8,16,24,32,48); "
        "with --make-test-hosts N on N namespace hosts, with --emulate over a channel",
    )
    p.add_argument("--json", action="store_true", help="print the JSON summary")
    p.add_argument("--quiet", action="store_true", help="no text summary")
    p.set_defaults(handler=run)


def clock_lines(live, options: dict) -> list[str]:
    """The clock alignment of a run: each agent's estimated offset and drift, and how far
    its step deadlines were from the exosystem's (on this host's wall clock)."""
    import numpy as np

    from predsync.live.report import ms

    off, drift = live.clock_offset, live.clock_drift
    if off is None or drift is None or off.shape[0] < 2 or not np.isfinite(off[1:]).any():
        return []
    errors = options.get("clock_errors", {})
    parts = []
    for n in range(1, off.shape[0]):
        ok = np.nonzero(np.isfinite(off[n]))[0]
        if ok.size == 0:
            continue
        text = f"{n} {off[n, ok[0]]:+.4f} s"
        if drift[n, ok[-1]] != 0:  # estimated once the exchanges span 20 s
            text += f", {drift[n, ok[-1]]:+.0f} ppm"
        if str(n) in errors:
            o, ppm = errors[str(n)]
            text += f" (emulated error {o / 1e9:+g} s, {ppm:+g} ppm)"
        parts.append(text)
    align_s = options.get("outcome", {}).get("align_s")
    when = (
        ""
        if align_s is None
        else f" (before step 0; step times measured and clocks aligned in {align_s:.2g} s)"
    )
    if "0" in errors:
        o, ppm = errors["0"]
        parts.append(f"the exosystem's own clock: emulated error {o / 1e9:+g} s, {ppm:+g} ppm")
    lines = [
        f"  clock alignment      exosystem minus agent clock, estimated{when}: " + "; ".join(parts)
    ]
    dl = live.step_deadline
    if dl is not None and np.isfinite(dl).any():
        skew = np.abs(dl[1:] - dl[0][None, :])
        skew = skew[np.isfinite(skew)]
        if skew.size:
            p50, p99 = np.quantile(skew, [0.5, 0.99])
            lines.append(
                f"  step deadlines       |agent - exosystem| p50 {ms(p50)}, p99 {ms(p99)}, "
                f"max {ms(skew.max())} (this host's wall clock)"
            )
    return lines


def format_text(session, scenario) -> str:
    """The text summary of a live run."""
    import numpy as np

    from predsync.live.report import ms, realized_text

    live = session.live
    res = live.result
    m = live.metrics()
    a = live.attrs
    opts = session.options
    outcome = opts.get("outcome", {})
    hosts = opts.get("hosts", {})
    many = hosts.get("source") is not None
    on = f" on {len(hosts.get('hosts', []))} hosts" if many else ""
    K = opts.get("steps", res.steps)
    partial = "" if res.steps == K else f" (result up to step {res.steps})"
    where = (
        f"domain {session.domain}" if many else f"{a.get('live_network')}, domain {session.domain}"
    )
    lines = [
        f"{scenario.name} live: {session.processes} processes{on} over Cyclone DDS ({where}), "
        f"period {a['live_period_s'] * 1e3:g} ms, K = {K}",
        f"  {session.status}{partial}; method {res.method}, {res.controller} feedback, receive "
        f"{a['live_receive']}"
        + (
            f"; discovery {outcome['discovery_s']:.2g} s, run {outcome['run_s']:.3g} s"
            if "discovery_s" in outcome
            else f"; merged from the logs ({outcome.get('interrupt', '')})"
        ),
    ]
    if many:
        lines.append(f"  hosts                {a.get('live_network')}")
    ts = a.get("live_time_scale", 1.0)
    if scenario.dt is not None and abs(ts - 1.0) > 1e-9:
        lines.append(
            f"  time scale           {ts:g}: the run took {ts:g} s per second of the scenario "
            f"(dt = {scenario.dt * 1e3:g} ms); delays in seconds and the time axis are {ts:g}x"
        )
    if opts.get("emulate"):
        lines.append(
            "  emulated channel     every receiver held or dropped each message as the "
            "scenario's channel drew it (predsync run's realization): " + a.get("live_emulated", "")
        )
    lines += clock_lines(live, opts)
    ran = live.ran
    over = ""
    if len(ran) < scenario.N:
        missing = [i for i in range(1, scenario.N + 1) if i not in ran]
        over = (
            f"  (over agents {', '.join(map(str, ran)) or 'none'}; agent(s) "
            f"{', '.join(map(str, missing))} did not run to the end)"
        )
    lines += [
        f"  ISE                  {m['ise']:.6g}{over}",
        f"  final |e|            {m['final_abs_e']:.3g}",
        "  certificate (delays in steps; exact from: prediction_exact_from, Lemma 1: <= T_j)",
        "  edge   tau      realized  misses  fills  max age  exact from  T_j",
    ]
    for row in live.certificate():
        k0 = row["prediction_exact_from"]
        k0s = "-" if row["edge"].startswith("0->") else ("never" if k0 is None else str(k0))
        lines.append(
            f"  {row['edge']:<6} {row['tau']:>3}  {realized_text(row) or '-':>12}  "
            f"{row['deadline_misses']:>6}  {row['fill_steps']:>5}  "
            f"{row['max_age'] if row['max_age'] is not None else '-':>7}"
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
            f"  message latency      p50 {ms(p50)}, p99 {ms(p99)}, max {ms(lat.max())} "
            f"({lat.size} messages)"
        )
    ct = live.compute_time[np.isfinite(live.compute_time)]
    late = live.step_lateness
    n_late = int(np.sum(late >= a["live_period_s"]))
    n_miss = int(live.deadline_miss.sum())
    beyond = (
        ""
        if session.real_misses == n_miss
        else f" ({session.real_misses} not explained by the channel)"
    )
    if ct.size:
        lines.append(
            f"  step time            p50 {ms(np.median(ct))}, p99 {ms(np.quantile(ct, 0.99))}, "
            f"max {ms(ct.max())}; steps begun a period late: {n_late}; deadline misses: "
            f"{n_miss}{beyond}"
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
    for c in session.crashes:
        lines.append(f"  fault                {c['text']}")
    for st in session.stalls:
        lines.append(f"  fault                {st}")
    for f in session.files:
        lines.append(f"  wrote {f}")
    last = verdict(session)
    if last:
        lines.append(f"  {last}")
    return "\n".join(lines)


def verdict(session) -> str:
    """The one line of a run that did not simply complete ('' if it did)."""
    out = session.out
    k = session.live.result.steps if session.live is not None else -1
    result = f"result {out / 'live.nc'} up to step {k}" if k >= 0 else "no step was completed"
    if session.status == "interrupted":
        sig = session.options.get("outcome", {}).get("interrupt") or "an interrupt"
        return f"interrupted by {sig}: partial {result}, logs in {out / 'logs'}"
    if session.status == "node-failed":
        what = "; ".join(c["text"] for c in session.crashes) or "a node failed"
        return f"node failed: {what}; {result}, logs in {out / 'logs'}"
    if session.exit_status == 3:
        return (
            f"deadline misses: {session.real_misses} of {session.messages_due} messages due "
            f"({100 * session.miss_rate:.2f}%, more than 1%) came too late on this machine"
        )
    return ""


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
    s.update(live.metrics())
    learned = _learned_bounds(live.result.scenario, live.message_delay)
    if learned:  # docs/networks.md#bounds-learned-from-a-run
        s["bound_suggestions"] = list(learned.values())
    lat = live.arrival_latency[np.isfinite(live.arrival_latency)]
    opts = session.options
    s["live"] = {
        "status": session.status,
        "exit_status": session.exit_status,
        "last_step": int(live.result.steps),
        "processes": session.processes,
        "domain": session.domain,
        "hosts": opts.get("hosts", {}).get("nodes", {}),
        "period_s": live.attrs["live_period_s"],
        "time_scale": live.attrs.get("live_time_scale", 1.0),
        "receive": live.attrs["live_receive"],
        "emulate": bool(opts.get("emulate")),
        "discovery_s": opts.get("outcome", {}).get("discovery_s"),
        "certificate": live.certificate(),
        "latency_p50_s": float(np.quantile(lat, 0.5)) if lat.size else None,
        "latency_p99_s": float(np.quantile(lat, 0.99)) if lat.size else None,
        "deadline_misses": int(live.deadline_miss.sum()),
        "deadline_misses_beyond_channel": session.real_misses,
        "messages_due": session.messages_due,
        "metrics_over_agents": live.ran,
        "clock_offset_start_s": {}
        if live.clock_offset is None
        else {
            str(n): float(live.clock_offset[n, 0])
            for n in range(live.clock_offset.shape[0])
            if np.isfinite(live.clock_offset[n, 0])
        },
        "stalls": session.stalls,
        "replay_max_abs_difference": session.replay_difference,
        "replay_usage_mismatches": session.usage_mismatches,
        "crashes": [c["text"] for c in session.crashes],
        "files": [str(f) for f in session.files],
    }
    return s


def _print_session(args, session, scenario) -> None:
    if session.live is None:
        return
    if args.report:
        from predsync.live.report import write_report

        session.files.append(write_report(session, session.out))
    if args.json:
        print_json(summary(session))
    elif not args.quiet:
        print(format_text(session, scenario))


def _exit(session) -> int:
    code = session.exit_status
    if code == 0:
        return 0
    line = verdict(session)
    if code == 2:
        raise PredsyncError(f"live run: {line}")
    import sys

    word = "interrupted" if session.status == "interrupted" else "live run"
    print(f"predsync: {word}: {line}" if word != "interrupted" else f"predsync: {line}",
          file=sys.stderr)  # fmt: skip
    return code


def _test_hosts_command(args) -> int:
    """``--make-test-hosts N --hosts FILE`` (kept hosts) and ``--remove-test-hosts FILE``."""
    from predsync.live.hosts import read_hosts_file
    from predsync.live.testhosts import TestHosts, remove_test_hosts

    if args.remove_test_hosts:
        data = read_hosts_file(args.remove_test_hosts, "--remove-test-hosts")
        gone = remove_test_hosts(data, args.remove_test_hosts)
        print(f"removed {len(gone)} test hosts ({', '.join(gone) or 'none left'})")
        return 0
    if not args.hosts:
        raise PredsyncError(
            "--make-test-hosts: without SCENARIO, expected --hosts FILE (the hosts file to "
            "write; the hosts stay until --remove-test-hosts FILE)"
        )
    target = Path(args.hosts)
    if target.exists():
        raise PredsyncError(f"--hosts {target}: exists; remove it or name another file")
    th = TestHosts(args.make_test_hosts, keep=True)
    with th:
        write_atomic(target, th.hosts_file())
    print(
        f"made {th.n} test hosts ({', '.join(th.addresses)}) in {th.timings['create_s']:.2g} s; "
        f"wrote {target}; remove them with `predsync live --remove-test-hosts {target}`"
    )
    return 0


def _simulator_only(sc) -> list[str]:
    """What of the scenario models the simulator's world and not a live run's, said once."""
    notes = []
    off = [i for i, ag in enumerate(sc.agents, 1) if ag.clock_offset or ag.clock_drift]
    if off or sc.protocol.clock != "trusted":
        what = f"agents[{off[0]}].clock_offset/clock_drift" if off else "protocol.clock"
        notes.append(
            f"{what} model step counters in the simulator; live, every node steps on its own "
            "clock aligned to the exosystem's by the time transfer (docs/live.md#aligned-"
            "clocks-without-ptp); --clock-error NODE:OFFSET[:PPM] makes a node's clock wrong"
        )
    if sc.protocol.horizons != "fixed":
        notes.append(
            'protocol.horizons = "adaptive" is re-planned by the simulator\'s reference engine '
            "(docs/networks.md#horizons-re-planned-online); live runs the design's fixed horizons"
        )
    return notes


def run(args: argparse.Namespace) -> int:
    hosts_only = args.make_test_hosts and args.scenario is None and not args.bench
    if args.remove_test_hosts or hosts_only:
        return _test_hosts_command(args)
    if args.merge:
        from predsync.cli.run import load
        from predsync.live.session import merge_dir

        session = merge_dir(args.merge)
        _print_session(args, session, load(str(Path(args.merge) / "logs" / "scenario.toml")))
        if session.live is None:
            raise PredsyncError(f"--merge {args.merge}: no step was completed; nothing to merge")
        return 0
    if args.bench:
        return _run_bench(args)
    if args.scenario is None:
        raise PredsyncError("SCENARIO: expected a scenario file (or --bench)")
    if args.out is None and args.report:
        raise PredsyncError("--report: expected --out DIR for the page")
    if args.make_test_hosts and args.hosts:
        raise PredsyncError("--make-test-hosts: not with --hosts (it makes the hosts itself)")
    mcap = None
    if args.mcap:
        from predsync.cli._common import output_paths

        mcap = output_paths({"--mcap": args.mcap}, {"the scenario file": args.scenario})["--mcap"]
    from predsync.cli.run import load

    sc = load(args.scenario)
    real = [i for i, ag in enumerate(sc.agents, 1) if ag.plant is not None]
    if real and args.plant is not None:  # the tables simulate a plant; --plant is a real one
        raise PredsyncError(
            f"--plant: {args.scenario} describes agents[{real[0]}]'s plant (its plant table, "
            "simulated by each agent's process, docs/engine.md#plants); expected either the "
            "tables or a plant of your own"
        )
    quiet = args.json or args.quiet
    for note in _simulator_only(sc):
        import sys

        print(f"{args.scenario}: note: {note}", file=sys.stderr if quiet else sys.stdout)

    def announce(text: str) -> None:
        import sys

        if args.out is None:
            text += "; a temporary folder, removed if the run completes (give --out to keep it)"
        print(text, file=sys.stderr if quiet else sys.stdout, flush=True)

    options = {
        "method": args.method,
        "controller": args.controller,
        "receive": args.receive,
        "period_ns": args.period,
        "steps": args.steps,
        "domain": args.domain,
        "dds_config": args.dds_config,
        "plant": args.plant,
        "on_crash": args.on_crash,
        "crash": dict(args.kill_agent),
        "priority": args.priority,
        "emulate": args.emulate,
        "time_scale": args.time_scale,
        "clock_errors": args.clock_error,
        "announce": announce,
    }
    from predsync.live.session import run_live

    scratch = args.out is None  # the files go to a temporary folder, removed if all went well
    out = args.out
    if scratch:
        import tempfile

        out = tempfile.mkdtemp(prefix="predsync-live-")
    keep = True
    try:
        try:
            if args.make_test_hosts:
                from predsync.live.testhosts import TestHosts

                with TestHosts(args.make_test_hosts) as th:
                    session = run_live(sc, out, hosts=th.plan(sc.N), **options)
            else:
                session = run_live(sc, out, hosts=args.hosts, **options)
        except KeyboardInterrupt as exc:  # before the first step, or while writing the result
            import sys

            from predsync.core.errors import Terminated

            sig = str(exc) if isinstance(exc, Terminated) else "SIGINT"
            done = Path(out) / "live.nc"
            what = f"the result is {done}" if done.exists() else "no step was completed"
            print(f"predsync: interrupted by {sig}: {what}; logs in {Path(out) / 'logs'}",
                  file=sys.stderr)  # fmt: skip
            return 130 if sig == "SIGINT" else 128 + int(getattr(__import__("signal"), sig))
        if session.live is None and session.status == "completed":
            raise PredsyncError("live run: no step was completed")
        if mcap is not None and session.live is not None:
            from predsync.live.mcap import write_live_mcap

            session.files.append(write_live_mcap(session.live, Path(out) / "logs", mcap))
        keep = not scratch or session.exit_status != 0
        if not keep:  # nothing of the temporary folder is left to show
            session.files[:] = [f for f in session.files if not str(f).startswith(str(out))]
        _print_session(args, session, sc)
        return _exit(session)
    except PredsyncError as exc:
        keep = "logs in" in str(exc)  # a run that stopped keeps its logs for the user
        raise
    finally:
        if scratch and not keep:
            import shutil

            shutil.rmtree(out, ignore_errors=True)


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
    period = args.period or 20_000_000
    quiet = args.json or args.quiet
    hosts_n = args.make_test_hosts
    if not quiet:
        where = (
            f"{hosts_n} namespace test hosts (exosystem on h1, agents round robin on the others)"
            if hosts_n
            else "loopback Cyclone DDS"
        )
        chan = (
            "; each count designed for jitter 2, loss 0.1, margin 1 and run without and "
            "with --emulate"
            if args.emulate
            else ""
        )
        print(
            f"predsync live --bench: random layered scenarios (mean in-degree 3, delays 1..10, "
            f"q = 2), {steps} steps at {period / 1e6:g} ms, {where}, "
            f"{'normal scheduling' if args.priority is None else f'SCHED_FIFO {args.priority}'}"
            f"{chan}; load average {_loadavg()}"
        )
        print(HEADER)
    result = bench_live(
        counts,
        period,
        steps,
        report=(lambda s: None) if quiet else print,
        priority=args.priority,
        hosts=hosts_n,
        emulate=args.emulate,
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
                    f"  no agent count held {period / 1e6:g} ms with < 0.1% deadline misses{label}"
                )
            else:
                cross = ""
                if b.get("latency_cross_p50_ms") is not None:
                    cross = (
                        f"; across hosts p50 {b['latency_cross_p50_ms']:.2f} ms, p99 "
                        f"{b['latency_cross_p99_ms']:.2f} ms"
                    )
                print(
                    f"  largest N holding {period / 1e6:g} ms with < 0.1% deadline misses"
                    f"{label}: {b['agents']} agents ({b['processes']} processes), latency p50 "
                    f"{b['latency_p50_ms']:.2f} ms, p99 {b['latency_p99_ms']:.2f} ms{cross}"
                )
        print(f"  load average after: {_loadavg()}")
        if args.out:
            print(f"  wrote {args.out}")
    return 0


def _loadavg() -> str:
    try:
        with open("/proc/loadavg") as fh:
            return " ".join(fh.read().split()[:3])
    except OSError:
        return "unknown"
