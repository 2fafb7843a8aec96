"""How noisy ``steady_ratio`` is on this machine: back-to-back pairs of whole runs.

Runs, in one process on the bench scenario (N = 10,000, depth 20, in-degree 3, delays 1-10,
q = 4, 1,000 steps), the delay-free and the exact batched engine alternately and prints, for
every pair, the ratio of the mean seconds per step after ``T_N`` (what ``predsync bench``
reports) and of the median step, with the exact and delay-free step times (mean / median /
90th percentile).

Usage: ``.venv/bin/python benchmarks/archive/steady_ratio_noise.py [pairs]``
"""

from __future__ import annotations

import sys

import numpy as np
from _loop import bench_scenario

from predsync.simulation.engines.batched import BatchedEngine
from predsync.simulation.prepared import prepare
from predsync.theory.analysis import analyze_network


def main(pairs: int = 4, N: int = 10_000, K: int = 1000) -> None:
    sc, d = bench_scenario(N, K)
    an = analyze_network(sc.delays(), sc.q, sc.N)
    TN = int(max(an.T.values()))
    for _ in range(pairs):
        per = {}
        for m in ("delay-free", "exact"):
            e = BatchedEngine(prepare(sc, K, design=d, analysis=an), m, "state")
            e.run(record_predictions=False)
            dt = np.diff(e.step_times[TN:])
            per[m] = np.array([dt.mean(), np.median(dt), np.percentile(dt, 90)]) * 1e3
        ex, df = per["exact"], per["delay-free"]
        print(
            f"mean ratio {ex[0] / df[0]:.2f}  median-step ratio {ex[1] / df[1]:.2f}   "
            f"exact mean/median/p90 {ex[0]:.3f}/{ex[1]:.3f}/{ex[2]:.3f} ms  "
            f"delay-free {df[0]:.3f}/{df[1]:.3f}/{df[2]:.3f} ms"
        )


if __name__ == "__main__":
    main(*[int(a) for a in sys.argv[1:]])
