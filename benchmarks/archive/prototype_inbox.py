"""Prototype: steady phase with an inbox ring (values pushed to the step that reads them).

Compares, in the loop context of ``predsync bench --profile`` (plant, records), the current
steady step (CSR over the skewed history ring) with an inbox ring whose slice ``k`` holds
every ``(node, lag)`` pair read at step ``k``: the read is one contiguous slice, the write
a scatter of the new entries into the slices ``k + d``.

Result (N = 10,000, 2026-12-14): the inbox step costs 1.43 ms with the pairs grouped by lag
(2.88 ms in first-reader order) against ~0.65 ms for the engine's steady step: the scatter of
~40,000 rows into the future slices costs more than the contiguous read saves. The values
agree with the engine to 1e-15.

Usage: ``.venv/bin/python benchmarks/archive/prototype_inbox.py [N] [steps]``
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict

import numpy as np
import scipy.sparse as sp
from _loop import Plant, steady_setup


def main(N: int = 10_000, K: int = 300, extra: int = 300) -> None:
    _, _, e, _ = steady_setup(N, K)
    buf, W, mask, RW, R, q = e.buf, e.W, e.mask, e.RW, e.R, e.q
    MS = e.MS.tocoo()
    lag = R - MS.col // W
    cj = MS.col % W
    # controller reads: xi_i(k) = Y_i(k - w_i): lag 1 + w_i (produced at step k - w_i - 1)
    c_cj = e.colA
    c_lag = 1 + e.wS
    for layout in ("by_lag", "by_reader"):
        keys_all = np.concatenate([lag * W + cj, c_lag * W + c_cj])
        if layout == "by_lag":
            pairs, inv = np.unique(keys_all, return_inverse=True)  # sorted by (lag, col)
        else:
            # order of first reading (CSR row order, then the controller)
            first = {}
            for kk in keys_all:
                if kk not in first:
                    first[int(kk)] = len(first)
            pairs = np.array(list(first.keys()))
            pos = {kk: n for n, kk in enumerate(pairs)}
            inv = np.array([pos[int(kk)] for kk in keys_all])
        P = pairs.size
        p_lag, p_cj = pairs // W, pairs % W
        Rin = 1
        while Rin < p_lag.max() + 1:
            Rin *= 2
        mk = Rin - 1
        inbox = np.zeros((Rin * P, q))
        # fill from the ring: slice k (the next step read) .. for pair (j,d) read at k': Y_j(k'+1-d)
        k0 = K + 1
        for kp in range(k0, k0 + Rin):
            s = kp + 1 - p_lag
            ok = s <= k0  # already produced (slices up to k0 exist)
            rows = ((s & mask) * W + p_cj)[ok]
            inbox[(kp & mk) * P + np.nonzero(ok)[0]] = buf[rows]
        M2 = sp.csr_matrix((MS.data, (MS.row, inv[: MS.nnz])), shape=(N, P))
        M2.sort_indices()
        c_pos = inv[MS.nnz :]
        plant = Plant(e, extra)
        T: dict[str, list[float]] = defaultdict(list)
        newslice = np.zeros((W, q))
        V = e._V_next.copy()
        ref = []
        for r, k in enumerate(range(k0, k0 + extra)):
            base = (k & mk) * P
            t = time.perf_counter()
            xi = np.take(inbox, base + c_pos, axis=0)
            t1 = time.perf_counter()
            T["gather xi"].append(t1 - t)
            t = t1
            plant.step(r, V, xi)
            t1 = time.perf_counter()
            T["plant"].append(t1 - t)
            t = t1
            new = (M2 @ inbox[base : base + P]) @ e.S.T
            newslice[1:] = new
            newslice[0] = V
            dest = ((k + p_lag) & mk) * P + np.arange(P)
            inbox[dest] = np.take(newslice, p_cj, axis=0)
            t1 = time.perf_counter()
            T["steady (inbox)"].append(t1 - t)
            # the real engine for comparison of values
            e._steady_step(k, N)
            b2 = ((k + 1) & mask) * W
            buf[b2 + e.col[0]] = V
            buf[b2 + RW + e.col[0]] = V
            V = e.S @ V
            ref.append(np.abs(buf[b2 + 1 : b2 + W] - new).max())
        print(layout, f"P={P} Rin={Rin} inbox {inbox.nbytes / 2**20:.0f} MiB")
        for key, v in T.items():
            print(f"  {key:20s} median {np.median(v) * 1e3:.3f} ms")
        print("  max diff vs engine (first 20 steps):", max(ref[:20]))


if __name__ == "__main__":
    main(*[int(a) for a in sys.argv[1:]])
