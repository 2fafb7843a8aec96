"""``predsync generate {layered,chain,dense} --agents N ... --out FILE.toml``: random scenarios.

The generated scenario is designed right away (:func:`predsync.design.design`: Assumptions 2-3,
Lemma 2); if the design fails the scenario is redrawn with the next seed (up to
``--attempts`` times) and each failure is reported on stderr.
"""

from __future__ import annotations

import argparse
import sys

from predsync.cli._common import (
    float_at_least,
    int_range,
    positive_int,
    print_json,
    write_atomic,
)
from predsync.errors import PredsyncError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "generate",
        help="write a random scenario (layered DAG, chain, dense DAG) as TOML",
        description="Generate a random heterogeneous scenario whose gains and beta design "
        "succeeds (Assumptions 1-3, Lemma 2) and write it as a scenario TOML file.",
    )
    p.add_argument("topology", choices=["layered", "chain", "dense"])
    p.add_argument("--agents", type=positive_int("--agents"), required=True, help="N")
    p.add_argument(
        "--depth",
        type=positive_int("--depth"),
        default=None,
        help="layers of the layered DAG (default: round(sqrt(N)))",
    )
    p.add_argument(
        "--in-degree",
        type=float_at_least("--in-degree", 1.0),
        default=2.0,
        help="mean in-degree (default 2)",
    )
    p.add_argument(
        "--delays", type=int_range("--delays"), default=(1, 10), help="LO:HI (default 1:10)"
    )
    p.add_argument(
        "--q", type=positive_int("--q"), default=2, help="exosystem dimension (default 2)"
    )
    p.add_argument("--p", type=positive_int("--p"), default=1, help="regulated outputs (default 1)")
    p.add_argument(
        "--n", type=int_range("--n"), default=(1, 4), help="agent state dimensions LO:HI"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=positive_int("--steps"), default=200, help="K (default 200)")
    p.add_argument("--controller", choices=["state", "output"], default="state")
    p.add_argument(
        "--attempts",
        type=positive_int("--attempts"),
        default=5,
        help="redraws when the design fails (default 5)",
    )
    p.add_argument("--out", required=True, help="output TOML file")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from predsync.analysis import analyze_network
    from predsync.design import design
    from predsync.generate import random_scenario
    from predsync.scenario_io import dump_scenario

    if args.depth is not None and args.depth > args.agents:
        raise PredsyncError(f"--depth: expected at most --agents = {args.agents}, got {args.depth}")
    failures = []
    for attempt in range(args.attempts):
        seed = args.seed + attempt
        sc = random_scenario(
            N=args.agents,
            depth=args.depth,
            mean_in_degree=args.in_degree,
            delay_range=args.delays,
            q=args.q,
            p=args.p,
            n_range=args.n,
            topology=args.topology,
            steps=args.steps,
            controller=args.controller,
            seed=seed,
            name=f"{args.topology}-N{args.agents}-seed{seed}",
        )
        try:
            des = design(sc)
        except PredsyncError as exc:
            failures.append(f"seed {seed}: {exc}")
            print(
                f"predsync generate: design failed for seed {seed} ({exc}); redrawing",
                file=sys.stderr,
            )
            continue
        break
    else:
        raise PredsyncError(
            f"generate: no design succeeded in {args.attempts} attempts; last: {failures[-1]}"
        )
    net = analyze_network(sc.delays(), sc.q, sc.N)
    comment = (
        f"predsync generate {args.topology} --agents {args.agents} --seed {seed}; "
        f"beta = {des.beta:.6g}, rho = {des.rho:.6g} (Lemma 2), T_max = {net.T_max}"
    )
    write_atomic(args.out, dump_scenario(sc, comment=comment))
    summary = {
        "out": args.out,
        "topology": args.topology,
        "agents": sc.N,
        "edges": len(sc.edges),
        "seed": seed,
        "redraws": len(failures),
        "beta": des.beta,
        "rho": des.rho,
        "T_max": net.T_max,
        "w_max": max(net.w.values()),
    }
    if args.json:
        print_json(summary)
    else:
        print(
            f"wrote {args.out}: {sc.N} agents, {len(sc.edges)} edges, beta = {des.beta:.4g}, "
            f"rho = {des.rho:.4g}, T_max = {net.T_max}"
            + (f" ({len(failures)} redraws)" if failures else "")
        )
    return 0
