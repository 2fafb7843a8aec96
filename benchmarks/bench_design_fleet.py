"""Designing a fleet of distinct models: predsync.theory.design against a bare scipy loop.

    .venv/bin/python benchmarks/bench_design_fleet.py [--models 10000] [--n 3] [--q 4] [--smoke]

``--models`` distinct random agents (``predsync.scenario.generate.random_agent``: ``n`` states, one
input, one output; ``A`` scaled to spectral radius in [0.5, 1.3]) on a chain, exosystem of
dimension ``q``. Timed, in this process, alternating, medians of ``--repeats``:

* ``predsync.design(scenario)``: everything (PBH tests of Assumption 2, regulator equations
  (4), the controller and the observer Riccati equations, Schur checks, Lemma 2), the models
  designed in stacks (predsync.theory.batched_linalg);
* the bare loop ``scipy.linalg.solve_discrete_are(A_i, B_i, I, I)`` over the same models:
  one Riccati equation per model, nothing else (the yardstick of the target: design in at
  most half its time);
* the same loop with both Riccati equations (controller and observer), which is what the
  design solves.

It also prints the largest difference of the designed gains from python-control's ``dlqr``
on a sample of the models. The numbers depend on the BLAS threads: OpenBLAS's threads slow
small calls down badly on a busy 2-core machine; run with ``OPENBLAS_NUM_THREADS=1`` for the
single-thread numbers (both sides run in the same process, with the same setting).
``--smoke``: 40 models, one repeat, 10 checked (tests/test_benchmarks.py; the times mean
nothing).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", type=int, default=10_000)
    ap.add_argument("--n", type=int, default=3)
    ap.add_argument("--q", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sample", type=int, default=200, help="models checked against dlqr")
    ap.add_argument("--smoke", action="store_true", help="40 models, 1 repeat: does it run")
    args = ap.parse_args(argv)
    if args.smoke:
        args.models, args.repeats, args.sample = 40, 1, 10

    import control
    from scipy.linalg import solve_discrete_are

    from predsync.scenario.generate import random_agent, random_exosystem
    from predsync.scenario.model import Edge, Scenario
    from predsync.theory.design import design

    rng = np.random.default_rng(args.seed)
    agents = tuple(random_agent(args.n, 1, rng) for _ in range(args.models))
    exo = random_exosystem(args.q, 1, rng)
    edges = tuple(Edge(i - 1, i, 1) for i in range(1, args.models + 1))
    sc = Scenario(name="fleet", steps=10, exosystem=exo, agents=agents, edges=edges)
    eye_n, eye_1 = np.eye(args.n), np.eye(1)

    def bare(observer: bool) -> None:
        for ag in agents:
            solve_discrete_are(ag.A, ag.B, eye_n, eye_1)
            if observer:
                solve_discrete_are(ag.A.T, ag.C.T, eye_n, eye_1)

    T: dict[str, list[float]] = {"design": [], "bare_scipy_1": [], "bare_scipy_2": []}
    des = None
    for _ in range(args.repeats):
        t = time.perf_counter()
        des = design(sc)
        T["design"].append(time.perf_counter() - t)
        t = time.perf_counter()
        bare(False)
        T["bare_scipy_1"].append(time.perf_counter() - t)
        t = time.perf_counter()
        bare(True)
        T["bare_scipy_2"].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in T.items()}
    diff = 0.0
    for i in np.random.default_rng(1).choice(args.models, min(args.sample, args.models), False):
        ag, ad = agents[i], des.agents[i]
        K, _, _ = control.dlqr(ag.A, ag.B, eye_n, eye_1)
        L, _, _ = control.dlqr(ag.A.T, ag.C.T, eye_n, eye_1)
        diff = max(
            diff,
            float(np.abs(ad.K + K).max() / max(1.0, np.abs(K).max())),
            float(np.abs(ad.L - L.T).max() / max(1.0, np.abs(L).max())),
        )
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    print(
        f"{args.models} distinct models, n = {args.n}, m = p = 1, q = {args.q} "
        f"(medians of {args.repeats}; OPENBLAS_NUM_THREADS={threads})"
    )
    print(f"  predsync.theory.design (everything)              {med['design']:8.2f} s")
    print(f"  bare scipy solve_discrete_are, 1 / model  {med['bare_scipy_1']:8.2f} s")
    print(f"  bare scipy solve_discrete_are, 2 / model  {med['bare_scipy_2']:8.2f} s")
    print(
        f"  design / bare loop: {med['design'] / med['bare_scipy_1']:.3f} (1 / model), "
        f"{med['design'] / med['bare_scipy_2']:.3f} (2 / model); target <= 0.5"
    )
    print(f"  max relative difference of K, L from python-control's dlqr: {diff:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
