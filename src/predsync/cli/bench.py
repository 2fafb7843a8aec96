"""``predsync bench``: the batched engine against the floor, the reference and the literal paper."""

from __future__ import annotations

import argparse
import sys

from predsync.cli._common import float_at_least, int_range, positive_int, print_json
from predsync.cli.generate import seed_int
from predsync.core.errors import PredsyncError

#: the generated scenario's defaults: the bench (10,000 agents) and the peer (augmented LTI)
DEFAULTS = {"steps": 1000, "q": 4, "in_degree": 3.0, "delays": (1, 10)}
PEER_DEFAULTS = {"steps": 200, "q": 2, "in_degree": 2.0, "delays": (1, 3)}


def int_list(name: str):
    """An argparse ``type=`` for comma-separated integers >= 1 (``10,50,200``)."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(t) for t in text.split(","))
        except ValueError:
            values = ()
        if not values or min(values) < 1:
            raise argparse.ArgumentTypeError(
                f"expected integers >= 1 separated by commas, got {text!r}"
            )
        return values

    parse.__name__ = name
    return parse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="time the exact method against the delay-free floor",
        description="In one process on one generated layered DAG: delay-free observer (the "
        "floor), exact batched (steady-phase shortcut), exact batched with full recomputation; "
        "on a smaller scenario the reference node engine and a literal per-edge, per-window "
        "evaluation of eqs. (20)-(21).",
    )
    p.add_argument("--agents", type=positive_int("--agents"), default=10_000)
    p.add_argument("--depth", type=positive_int("--depth"), default=20)
    p.add_argument(
        "--steps", type=positive_int("--steps"), default=None, help="K (default 1000; --peer: 200)"
    )
    p.add_argument(
        "--q", type=positive_int("--q"), default=None, help="exosystem dimension (4; --peer: 2)"
    )
    p.add_argument(
        "--in-degree",
        type=float_at_least("--in-degree", 1.0),
        default=None,
        help="mean in-degree (3; --peer: 2)",
    )
    p.add_argument(
        "--delays", type=int_range("--delays"), default=None, help="LO:HI (1:10; --peer: 1:3)"
    )
    p.add_argument(
        "--repeats",
        type=positive_int("--repeats"),
        default=None,
        help="paired runs of the delay-free and the exact method (medians; default 5; "
        "--from-file: fresh processes of each kind, default 3; --peer: predsync runs, 3)",
    )
    p.add_argument(
        "--literal-agents",
        type=positive_int("--literal-agents"),
        default=30,
        help="size of the scenario for the reference engine and the literal evaluation",
    )
    p.add_argument(
        "--literal-steps",
        type=positive_int("--literal-steps"),
        default=None,
        help="steps on the small scenario (default min(steps, 200))",
    )
    p.add_argument(
        "--no-recompute",
        action="store_true",
        help="skip the full-recomputation run (slow on large N)",
    )
    p.add_argument(
        "--no-reference",
        action="store_true",
        help="skip the small scenario (reference node engine, literal evaluation)",
    )
    p.add_argument("--seed", type=seed_int("--seed"), default=0)
    p.add_argument(
        "--from-file",
        action="store_true",
        help="the path a user takes, each command in a fresh process: predsync generate -> "
        "TOML -> load -> design -> run (each timed, peak memory), against the same run "
        "generated in memory (--repeats fresh processes each, default 3 here), and "
        "predsync run FILE --json as typed",
    )
    p.add_argument(
        "--keep-file", metavar="FILE", help="--from-file: write the scenario to FILE and keep it"
    )
    p.add_argument(
        "--no-cli-run", action="store_true", help="--from-file: skip predsync run FILE --json"
    )
    p.add_argument(
        "--peer",
        choices=["control"],
        help="the exact method against the closed loop as one augmented LTI system with "
        "explicit delay lines, simulated with python-control (control.ss, "
        "initial_response), on random layered scenarios of --peer-sizes agents",
    )
    p.add_argument(
        "--peer-sizes",
        type=int_list("--peer-sizes"),
        default=(10, 50, 200),
        help="--peer: numbers of agents (default 10,50,200)",
    )
    p.add_argument(
        "--network",
        action="store_true",
        help="instead: the whole exact run over a real network (--jitter, --loss, --margin on "
        "every edge) against the ideal network, side by side (docs/networks.md)",
    )
    p.add_argument(
        "--jitter", type=int, default=3, help="--network: jitter of every edge (default 3)"
    )
    p.add_argument(
        "--loss",
        type=float_at_least("--loss", 0.0),
        default=0.05,
        help="--network: loss probability of every edge (default 0.05)",
    )
    p.add_argument(
        "--margin",
        type=int,
        default=4,
        help="--network: the design's margin on every edge (default 4: more than 4 losses "
        "in a row are rare at 5%% loss)",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="instead of the runs: time the pieces of a steady-phase step (plant, gather, "
        "exact and delay-free observer, the exact product with every lag 1)",
    )
    p.add_argument(
        "--samples",
        type=positive_int("--samples"),
        default=400,
        help="steady steps timed by --profile (medians)",
    )
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(handler=run)


def _resolve(args: argparse.Namespace) -> None:
    """Fill in the defaults that depend on the mode (--peer has its own)."""
    base = PEER_DEFAULTS if args.peer else DEFAULTS
    for key, val in base.items():
        if getattr(args, key) is None:
            setattr(args, key, val)
    if args.repeats is None:
        args.repeats = 3 if (args.from_file or args.peer) else 5


def _scenario_args(args: argparse.Namespace) -> dict:
    """The generated scenario's options, shared by the runs and ``--profile``."""
    return {
        "agents": args.agents,
        "depth": min(args.depth, args.agents),
        "q": args.q,
        "in_degree": args.in_degree,
        "delays": args.delays,
        "seed": args.seed,
    }


def run(args: argparse.Namespace) -> int:
    _resolve(args)
    if sum(map(bool, (args.profile, args.from_file, args.peer, args.network))) > 1:
        raise PredsyncError(
            "bench: expected at most one of --profile, --from-file, --peer, --network"
        )
    if args.peer:
        return _peer(args)
    if args.network:
        return _network(args)
    from predsync.bench.engines import check_bench_size

    steps = args.steps if not args.profile else 1
    check_bench_size(args.agents, steps, args.q, min(args.depth, args.agents), args.delays)
    if args.profile:
        return _profile(args)
    if args.from_file:
        return _from_file(args)
    from predsync.bench.engines import run_bench

    quiet = args.quiet or args.json
    log = None if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    res = run_bench(
        **_scenario_args(args),
        steps=args.steps,
        repeats=args.repeats,
        literal_agents=args.literal_agents,
        literal_steps=args.literal_steps,
        skip_recompute=args.no_recompute,
        reference=not args.no_reference,
        progress=not quiet,
        log=log,
    )
    if args.json:
        print_json(res)
        return 0
    s = res["seconds"]
    print(
        f"scenario: N = {res['agents']} agents, {res['edges']} edges, depth {res['depth']}, "
        f"q = {res['q']}, {res['steps']} steps, T_N = {res['T_N']}, H_max = {res['H_max']}"
    )
    print(f"  delay-free (floor)      {s['delay_free']:8.2f} s")
    print(
        f"  exact, batched          {s['exact']:8.2f} s   "
        f"({res['ratio_exact_to_delay_free']:.2f}x floor)"
    )
    if s["exact_recompute"] is not None:
        print(
            f"  exact, full recompute   {s['exact_recompute']:8.2f} s   "
            f"({s['exact_recompute'] / s['delay_free']:.2f}x floor)"
        )
    per = res["seconds_per_step_after_T_N"]
    print(
        f"  per step after T_N: exact {per['exact'] * 1e3:.3f} ms, delay-free "
        f"{per['delay_free'] * 1e3:.3f} ms, steady_ratio {res['steady_ratio']:.2f}"
    )
    sm = res["small"]
    if sm is not None:
        print(f"small scenario: N = {sm['agents']}, {sm['edges']} edges, {sm['steps']} steps")
        print(f"  exact, batched          {sm['seconds']['exact']:8.3f} s")
        print(f"  reference node engine   {s['reference']:8.3f} s")
        print(
            f"  literal eqs. (20)-(21)  {s['literal']:8.3f} s   "
            f"({res['ratio_literal_to_exact']:.0f}x exact)"
        )
    print(f"peak memory: {res['peak_rss_mib']:.0f} MiB")
    return 0


def _profile(args: argparse.Namespace) -> int:
    from predsync.bench.engines import profile_steady

    prof = profile_steady(**_scenario_args(args), samples=args.samples)
    if args.json:
        print_json(prof)
        return 0
    ms, lg = prof["ms"], prof["lags"]
    print(
        f"steady-phase step, N = {prof['agents']} agents, {prof['edges']} edges, q = {prof['q']} "
        f"(medians of {prof['samples']} steps after T_N = {prof['T_N']}, ms per step)"
    )
    rows = [
        ("plant, controller, records (both methods)", ms["plant"]),
        ("delay-free observer", ms["delay_free_observer"]),
        ("exact: gather xi_i(k) from the history ring", ms["gather_xi"]),
        ("exact: steady observer step (new last entries)", ms["exact_observer"]),
        ("exact: the same product with every lag set to 1", ms["exact_observer_all_lags_1"]),
    ]
    for name, val in rows:
        print(f"  {name:50s} {val:7.3f}")
    print(
        f"  whole-step ratio estimate {prof['ratio_estimate']:.2f}; steady reads: "
        f"{lg['at_1']:.0%} at lag 1, median lag {lg['median']:.0f}, max {lg['max']}; "
        f"{prof['distinct_rows_lag_ge_2']} distinct ring rows at lag >= 2 per step over "
        f"{prof['ring_live_mib']:.3g} MiB"
    )
    return 0


def _network(args: argparse.Namespace) -> int:
    from predsync.bench.engines import check_bench_size, format_network, run_network

    if args.jitter < 0 or args.margin < 0 or not args.loss < 1:
        raise PredsyncError(
            "bench --network: expected --jitter >= 0, --margin >= 0 and 0 <= --loss < 1"
        )
    check_bench_size(args.agents, args.steps, args.q, min(args.depth, args.agents), args.delays)
    res = run_network(
        **_scenario_args(args),
        steps=args.steps,
        jitter=args.jitter,
        loss=args.loss,
        margin=args.margin,
        repeats=3 if args.repeats == 5 else args.repeats,
        log=_log(args),
    )
    return _emit(args, res, format_network)


def _emit(args: argparse.Namespace, res: dict, text) -> int:
    """Print ``res`` as JSON (``--json``) or as ``text(res)``."""
    if args.json:
        print_json(res)
    else:
        print(text(res))
    return 0


def _log(args: argparse.Namespace):
    quiet = args.quiet or args.json
    return None if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))


def _from_file(args: argparse.Namespace) -> int:
    from predsync.bench.engines import run_from_file

    res = run_from_file(
        **_scenario_args(args),
        steps=args.steps,
        repeats=args.repeats,
        keep_file=args.keep_file,
        cli_run=not args.no_cli_run,
        log=_log(args),
    )
    return _emit(args, res, format_from_file)


def format_from_file(res: dict) -> str:
    """The table of ``bench --from-file``."""
    g, m, f = res["generate"], res["in_memory"], res["from_file"]
    sm, sf = m["seconds"], f["seconds"]
    lines = [
        f"from file: N = {res['agents']} agents, {res['edges']} edges, depth {res['depth']}, "
        f"q = {res['q']}, {res['steps']} steps, {f['distinct_models']} distinct models "
        f"(medians of {res['repeats']} fresh processes each)",
        f"  predsync generate (generate, design, write {g['file_mib']:.1f} MiB TOML): "
        f"{g['seconds']:.2f} s, peak {g['peak_rss_mib']:.0f} MiB",
        f"  {'':34s}{'in memory':>12s}{'from file':>12s}",
        f"  {'import predsync':34s}{sm['import']:10.2f} s{sf['import']:10.2f} s",
        f"  {'scenario (generate / load_scenario)':34s}{sm['scenario']:10.2f} s"
        f"{sf['scenario']:10.2f} s",
        f"  {'design':34s}{sm['design']:10.2f} s{sf['design']:10.2f} s",
        f"  {'run (exact, batched engine)':34s}{sm['run']:10.2f} s{sf['run']:10.2f} s",
        f"  {'whole':34s}{sm['import'] + sm['whole']:10.2f} s{sf['import'] + sf['whole']:10.2f} s"
        f"   ratio {res['ratio_time']:.2f} (run alone {res['ratio_run']:.2f})",
        f"  {'peak memory':34s}{m['peak_rss_mib']:8.0f} MiB{f['peak_rss_mib']:8.0f} MiB"
        f"   ratio {res['ratio_memory']:.2f}",
        f"  same scenario in memory and in the file: {'yes' if res['same_scenario'] else 'NO'}",
    ]
    cli = res.get("cli_run")
    if cli:
        lines += [
            f"  the user's run, as typed: predsync run FILE --method exact --steps {res['steps']} "
            "--json",
            f"    (a fresh process: import, load, design, run, certificate, JSON; median of "
            f"{len(cli['runs'])})",
            f"    {cli['seconds']:.2f} s, peak {cli['peak_rss_mib']:.0f} MiB: "
            f"{res['ratio_cli_time']:.2f}x the time and {res['ratio_cli_memory']:.2f}x the "
            f"memory of the in-memory process ({m['process_seconds']:.2f} s)",
            f"    CPU time {cli['cpu_seconds']:.2f} s against {m['process_cpu_seconds']:.2f} s: "
            f"{res['ratio_cli_cpu']:.2f}x (steadier than the wall time on a shared machine)",
        ]
    return "\n".join(lines)


def _peer(args: argparse.Namespace) -> int:
    from predsync.bench.engines import run_peer

    res = run_peer(
        sizes=args.peer_sizes,
        steps=args.steps,
        q=args.q,
        in_degree=args.in_degree,
        delays=args.delays,
        seed=args.seed,
        repeats=args.repeats,
        log=_log(args),
    )
    return _emit(args, res, format_peer)


def format_peer(res: dict) -> str:
    """The table of ``bench --peer control``."""
    from predsync.core.limits import format_bytes

    lo, hi = res["delays"]
    lines = [
        f"exact method: predsync's batched engine against python-control on the augmented LTI "
        f"system (explicit delay lines); {res['steps']} steps, q = {res['q']}, delays {lo}:{hi}, "
        f"mean in-degree {res['mean_in_degree']:g}",
        f"  {'N':>5s} {'edges':>6s} {'states':>8s} {'dense A':>9s} {'build':>8s} "
        f"{'control':>9s} {'predsync':>9s} {'ratio':>7s} {'max diff':>9s}",
    ]
    for r in res["rows"]:
        s = r["seconds"]
        lines.append(
            f"  {r['agents']:5d} {r['edges']:6d} {r['augmented_states']:8d} "
            f"{format_bytes(r['dense_mib'] * 2**20):>9s} {s['peer_build']:6.2f} s "
            f"{s['peer_simulate']:7.3f} s "
            f"{s['predsync']:7.3f} s {r['ratio']:6.0f}x {r['max_rel_diff']:9.1e}"
        )
    lines.append(
        f"  ratio: (build + control.initial_response) / predsync; max diff: of v, xi, x, u, e, "
        f"relative; importing python-control took {res['control_import_seconds']:.2f} s apart"
    )
    return "\n".join(lines)
