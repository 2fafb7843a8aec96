"""``predsync bench``: the batched engine against the floor, the reference and the literal paper."""

from __future__ import annotations

import argparse
import sys

from predsync.cli._common import float_at_least, int_range, positive_int, print_json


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
    p.add_argument("--steps", type=positive_int("--steps"), default=1000)
    p.add_argument("--q", type=positive_int("--q"), default=4)
    p.add_argument("--in-degree", type=float_at_least("--in-degree", 1.0), default=3.0)
    p.add_argument("--delays", type=int_range("--delays"), default=(1, 10))
    p.add_argument(
        "--repeats",
        type=positive_int("--repeats"),
        default=5,
        help="paired runs of the delay-free and the exact method (medians; default 5)",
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
    p.add_argument("--seed", type=int, default=0)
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
    if args.profile:
        return _profile(args)
    from predsync.bench import run_bench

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
    from predsync.bench import profile_steady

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
