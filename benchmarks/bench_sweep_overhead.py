"""Per-case cost of running a study on Dask.

A 1,000-case sweep of the paper example (cases differ only in their random
initial states, so each costs the same) is run

1. in one plain Python loop over :func:`predsync.studies.run_case` (no Dask, no files);
2. as ``run_study`` on a ``LocalCluster`` with one worker process (Dask scheduling,
   serialisation, part files, consolidation, figure): the difference to the loop,
   divided by the number of cases, is the per-case overhead;
3. the same on a cluster with one worker per core (what ``predsync sweep`` does).

Each is repeated ``--repeats`` times (interleaved); medians are printed. BLAS and
OpenMP run single-threaded in the loop, as in Dask's workers. Cluster start-up is
timed separately (it is paid once per sweep, not per case).

``--expansion`` instead times what a sweep does before its first task, for the largest
study a file may describe (100,000 cases): loading it from a file, building all its
cases (random draws and a grid), and the first 10 cases alone (``--limit 10``).

``--smoke`` runs both with tiny sizes (4 cases of 20 steps, one repeat, one worker; an
expansion of 400 cases) to check that the script runs (tests/test_benchmarks.py; the times
mean nothing).

Run::

    .venv/bin/python benchmarks/bench_sweep_overhead.py            # 1,000 cases, 3 repeats
    .venv/bin/python benchmarks/bench_sweep_overhead.py --cases 200 --repeats 1
    .venv/bin/python benchmarks/bench_sweep_overhead.py --expansion
    .venv/bin/python benchmarks/bench_sweep_overhead.py --smoke
"""

from __future__ import annotations

import os

# Dask's nannies start workers with one BLAS/OpenMP thread; do the same for the loop, or
# small-matrix BLAS threads oversubscribe the cores and the comparison is unfair.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from distributed import Client, LocalCluster  # noqa: E402

from predsync.studies import (  # noqa: E402
    case_tasks,
    expand_cases,
    load_study,
    loads_study,
    run_case,
    run_study,
)
from predsync.studies.parameters import MAX_CASES  # noqa: E402

STUDY = """
[study]
name = "overhead"
methods = {methods}
steps = {steps}
engine = "reference"
[base]
scenario = "paper"
[random]
draws = {cases}
[random.params]
ic_seed = {{ int = [1, 1000000000] }}
"""


def _loop(tasks) -> tuple[float, list[float], float]:
    per_case = []
    sim = 0.0
    t0 = time.perf_counter()
    for task in tasks:
        t = time.perf_counter()
        rows = run_case(task)
        per_case.append(time.perf_counter() - t)
        sim += sum(r["runtime_s"] for r in rows)
    return time.perf_counter() - t0, per_case, sim


def _warm_imports() -> None:
    """Import the simulation on a worker (returns nothing: a module cannot be pickled)."""
    import predsync.simulation.simulate  # noqa: F401


def _sweep(study, workers: int) -> tuple[float, float, dict]:
    t0 = time.perf_counter()
    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        client.run(_warm_imports)
        startup = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as out:
            t1 = time.perf_counter()
            res = run_study(study, out, scheduler=client, progress=False)
            wall = time.perf_counter() - t1
        assert res.executed == study.n_cases and not res.failed
    parts = {**res.summary["timings"], "sim_s": float(res.table["runtime_s"].sum())}
    return startup, wall, parts


def _expansion(n_cases: int = MAX_CASES) -> None:
    """Load and expand studies of ``n_cases`` (default: the largest admissible), from files."""
    draws = (
        '[base]\nscenario = "paper"\n[random]\n'
        f"draws = {n_cases}\n[random.params]\n"
        "beta = { uniform = [0.05, 0.6] }\nic_seed = { int = [1, 1000000000] }\n"
    )
    nb = min(400, n_cases)
    ns = n_cases // nb
    grid = (
        '[base]\nscenario = "paper"\n[grid]\n'
        f"beta = [{', '.join(f'{0.6 * (k + 1) / nb:.6f}' for k in range(nb))}]\n"
        f"delay_scale = [{', '.join(f'{0.5 + 2.5 * k / ns:.6f}' for k in range(ns))}]\n"
    )
    with tempfile.TemporaryDirectory() as d:
        for label, text in (("random draws", draws), ("grid", grid)):
            path = os.path.join(d, "study.toml")
            with open(path, "w") as fh:
                fh.write(text)
            t0 = time.perf_counter()
            study = load_study(path)
            t1 = time.perf_counter()
            first = expand_cases(study, 10)
            t2 = time.perf_counter()
            cases = expand_cases(study)
            t3 = time.perf_counter()
            assert len(first) == 10 and len(cases) == study.n_cases == nb * ns
            print(
                f"{label:>13}: {len(cases):,} cases; load {1e3 * (t1 - t0):.1f} ms, first 10 "
                f"cases {1e3 * (t2 - t1):.1f} ms, all cases {t3 - t2:.2f} s "
                f"({1e6 * (t3 - t2) / len(cases):.0f} us/case)"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=100, help="horizon K of every case")
    ap.add_argument("--methods", default="exact", help="comma-separated methods per case")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--expansion", action="store_true", help="time loading and case expansion")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes of both: does it run")
    args = ap.parse_args()
    if args.smoke:
        args.cases, args.repeats, args.steps, args.workers = 4, 1, 20, 1
        _expansion(400)
    elif args.expansion:
        _expansion()
        return
    methods = [m.strip() for m in args.methods.split(",")]
    study = loads_study(
        STUDY.format(methods=methods, steps=args.steps, cases=args.cases).replace("'", '"')
    )
    tasks = case_tasks(study, expand_cases(study), "reference")
    n = len(tasks)
    run_case(tasks[0])  # warm imports in this process

    loops, medians, one, many = [], [], [], []
    for _ in range(args.repeats):  # interleaved, so that load from elsewhere hits all alike
        wall, per, sim = _loop(tasks)
        loops.append((wall, sim))
        medians.append(statistics.median(per))
        one.append(_sweep(study, 1))
        if args.workers > 1:
            many.append(_sweep(study, args.workers))

    loop_wall = statistics.median(w for w, _ in loops)
    loop_sim = statistics.median(s for _, s in loops)
    one_wall = statistics.median(w for _, w, _ in one)
    print(
        f"paper example, {n} cases, methods {','.join(methods)}, K = {args.steps} steps, "
        f"{args.repeats} repeats (medians), {os.cpu_count()} cores"
    )
    print(
        f"  plain loop              : {loop_wall:8.2f} s   ({1e3 * loop_wall / n:.2f} ms/case; "
        f"median case {1e3 * statistics.median(medians):.2f} ms)"
    )
    print(
        f"  Dask, 1 worker          : {one_wall:8.2f} s   ({1e3 * one_wall / n:.2f} ms/case), "
        f"cluster start-up {statistics.median(s for s, _, _ in one):.2f} s"
    )
    if many:
        many_wall = statistics.median(w for _, w, _ in many)
        print(
            f"  Dask, {args.workers} workers         : {many_wall:8.2f} s   "
            f"({1e3 * many_wall / n:.2f} ms/case), speed-up over the loop "
            f"{loop_wall / many_wall:.2f}x, cluster start-up "
            f"{statistics.median(s for s, _, _ in many):.2f} s"
        )
    med = {k: statistics.median(p[k] for _, _, p in one) for k in one[0][2]}
    print(
        "  Dask, 1 worker, where the time goes (medians, s): "
        f"submit {med['submit_s']:.2f}, tasks {med['tasks_s']:.2f}, "
        f"consolidate {med['consolidate_s']:.2f}, figure {med['figure_s']:.2f}; "
        f"simulate() inside the tasks {med['sim_s']:.2f} vs {loop_sim:.2f} in the loop"
    )
    overhead = (one_wall - loop_wall) / n
    print(
        f"  per-case overhead (Dask 1 worker - loop) / cases: {1e3 * overhead:.2f} ms "
        f"({100 * overhead / (loop_wall / n):.0f}% of a case of this size)"
    )


if __name__ == "__main__":
    main()
