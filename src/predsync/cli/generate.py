"""``predsync generate {layered,chain,dense} --agents N ... --out FILE.toml``: random scenarios.

The generated scenario is designed right away (:func:`predsync.theory.design.design`: Assumptions
2-3, Lemma 2); if the design fails the scenario is redrawn with the next seed (up to
``--attempts`` times) and each failure is reported on stderr.
"""

from __future__ import annotations

import argparse
import sys

from predsync.cli._common import (
    float_at_least,
    int_range,
    output_paths,
    positive_int,
    print_json,
    write_atomic,
)
from predsync.core.errors import PredsyncError

#: numpy's generators take seeds in 0..2^64 - 1 here (SeedSequence: non-negative integers)
SEED_MAX = 2**64 - 1
#: largest exosystem dimension q, state dimension n and output dimension p generated: each
#: agent's regulator equations (4) are a (n + p) q square linear system
Q_MAX, N_MAX, P_MAX = 256, 256, 64


def seed_int(name: str):
    """An argparse ``type=`` for seeds: integers in ``0..2^64 - 1`` (numpy refuses negatives)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer in 0..2^64-1, got {text!r}"
            ) from None
        if not 0 <= value <= SEED_MAX:
            raise argparse.ArgumentTypeError(f"expected an integer in 0..2^64-1, got {value}")
        return value

    parse.__name__ = name
    return parse


def bounded_int(name: str, hi: int, what: str):
    """An argparse ``type=`` for integers in ``1..hi``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not 1 <= value <= hi:
            raise argparse.ArgumentTypeError(
                f"expected an integer in 1..{hi} ({what}), got {text!r}"
            )
        return value

    parse.__name__ = name
    return parse


def generate_memory_bytes(N: int, mean_in_degree: float, n_hi: int, q: int, p: int) -> float:
    """A rough estimate of what ``predsync generate`` holds at its peak: the scenario's Python
    objects (about 400 bytes per agent and per edge), its TOML text twice (about
    ``24 (n^2 + 3 n + q)`` bytes per agent) and one agent's regulator system (4) with the
    least-squares workspace (``4 ((n + p) q)^2`` floats).

    Examples
    --------
    >>> generate_memory_bytes(10_000, 3.0, 4, 4, 1) < 2**30
    True
    """
    per_agent = 400.0 * (1 + mean_in_degree) + 2 * 24.0 * (n_hi**2 + 3 * n_hi + q)
    return N * per_agent + 4 * 8.0 * ((n_hi + p) * q) ** 2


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
        "--q",
        type=bounded_int("--q", Q_MAX, "the exosystem dimension"),
        default=2,
        help=f"exosystem dimension, 1..{Q_MAX} (default 2)",
    )
    p.add_argument(
        "--p",
        type=bounded_int("--p", P_MAX, "regulated outputs"),
        default=1,
        help=f"regulated outputs, 1..{P_MAX} (default 1)",
    )
    p.add_argument(
        "--n", type=int_range("--n"), default=(1, 4), help="agent state dimensions LO:HI"
    )
    p.add_argument("--seed", type=seed_int("--seed"), default=0, help="0..2^64-1 (default 0)")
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
    from predsync.core.limits import check_bytes
    from predsync.scenario.files import dump_scenario
    from predsync.scenario.generate import random_scenario
    from predsync.theory.analysis import analyze_network
    from predsync.theory.design import design

    output_paths({"--out": args.out})  # refused before anything is generated
    if args.depth is not None and args.depth > args.agents:
        raise PredsyncError(f"--depth: expected at most --agents = {args.agents}, got {args.depth}")
    if not 1 <= args.n[0] <= args.n[1] <= N_MAX:
        raise PredsyncError(f"--n: expected 1 <= LO <= HI <= {N_MAX}, got {args.n[0]}:{args.n[1]}")
    lo, hi = args.delays
    if lo < 1:
        raise PredsyncError(f"--delays: expected 1 <= LO <= HI, got {lo}:{hi}")
    check_bytes(
        generate_memory_bytes(args.agents, args.in_degree, max(args.n[1], args.p), args.q, args.p),
        f"generate: {args.agents} agents (scenario, TOML text, regulator equations)",
        hint="use fewer --agents, a smaller --q or --n",
    )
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
