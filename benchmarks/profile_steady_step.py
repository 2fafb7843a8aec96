"""Where the time of one steady-phase step goes (batched engine, exact vs delay-free).

Runs the exact method to ``K`` (every agent steady, trajectories freed), then times the
pieces of further steady steps in the loop context, i.e. with the same cache traffic as in
:meth:`predsync.engines.batched.BatchedEngine.run` (records, plant): the gather of
``xi_i(k)`` from the ring, the plant and controller, the steady observer step, and, side by
side, the delay-free observer step. Also the hot-cache time of the two sparse products.

Usage: ``.venv/bin/python benchmarks/profile_steady_step.py [N] [steps]``
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict

import numpy as np

from predsync.design import design
from predsync.engines.batched import BatchedEngine, _bmv
from predsync.generate import random_scenario


def main(N: int = 10_000, K: int = 300, extra: int = 300) -> None:
    sc = random_scenario(
        N=N, depth=20, mean_in_degree=3, delay_range=(1, 10), q=4, p=1, steps=K, seed=0
    )
    d = design(sc)
    e = BatchedEngine(sc, d, "exact", "state")
    e.run(K, record_predictions=False)
    f = BatchedEngine(sc, d, "delay-free", "state")
    f.run(2, record_predictions=False)
    buf, W, mask, RW = e.buf, e.W, e.mask, e.RW
    x = np.random.default_rng(0).random((N, e.nmax))
    recs = [np.zeros((extra, N, 4)) for _ in range(2)]
    hist = np.zeros((W + 1, 4))
    hist[:W] = buf[((K + 1 - e.skew) & mask) * W + e.col]
    T: dict[str, list[float]] = defaultdict(list)
    for r, k in enumerate(range(K + 1, K + 1 + extra)):
        t = time.perf_counter()
        xi = np.take(buf, ((k - e.wS) & mask) * W + e.colA, axis=0)
        t1 = time.perf_counter()
        T["exact: gather xi_i(k) from the ring"].append(t1 - t)
        t = t1
        recs[0][r] = xi
        recs[1][r] = x
        u = _bmv(e.Kb, x) + _bmv(e.Kxb, xi)
        x = _bmv(e.Ab, x) + _bmv(e.Bb, u)
        t1 = time.perf_counter()
        T["both: plant, controller, records"].append(t1 - t)
        t = t1
        e._steady_step(k, N)
        t1 = time.perf_counter()
        T["exact: steady observer step (CSR over ring view)"].append(t1 - t)
        t = t1
        xn = f._plain_step(k, hist, xi, xi[0])
        hist[1 : N + 1] = xn
        t1 = time.perf_counter()
        T["delay-free: observer step"].append(t1 - t)
    for key, v in T.items():
        print(f"{key:52s} median {np.median(v) * 1e3:.3f} ms  mean {np.mean(v) * 1e3:.3f} ms")
    base = ((K + 1) & mask) * W
    view = buf[base : base + RW]

    def hot(fn, n: int = 200) -> float:
        fn()
        ts = []
        for _ in range(n):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return float(np.median(ts))

    print(
        f"hot cache: exact CSR ({e.MS.nnz} nnz) {hot(lambda: e.MS @ view) * 1e3:.3f} ms, "
        f"delay-free CSR ({f.MD.nnz} nnz) {hot(lambda: f.MD @ hist[:W]) * 1e3:.3f} ms"
    )
    lag = e.ring_lags()["steady"]
    print(
        f"steady lags: {np.mean(lag == 1):.0%} at lag 1, median {np.median(lag):.0f}, "
        f"max {lag.max()} (ring R = {e.R}); live part of the ring "
        f"{lag.max() * W * 32 / 2**20:.0f} MiB"
    )


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    main(*args)
