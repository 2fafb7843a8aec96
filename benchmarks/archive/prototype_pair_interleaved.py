"""Prototype: two consecutive slices of a node in one cache line (pair-interleaved ring).

Layout A is the engine's time-major ring (slice ``s`` at rows ``(s & mask) * W + col``,
mirrored). Layout B interleaves slices ``2a`` and ``2a + 1`` of every node in one 64-byte
line (row ``((s >> 1) & mask) * 2W + 2 col + (s & 1)``, mirrored), so that the read of edge
``(j, i)`` at step ``k + 1`` hits the line read at step ``k`` every other step, if it is
still in cache. Both start from the same random ring contents and are checked to produce the
same new slices; then they are timed in blocks of ``B`` observer steps (``B = 1``: with a
plant step after every observer step; ``B > 1``: the plant steps after the block).

Usage: ``.venv/bin/python benchmarks/archive/prototype_pair_interleaved.py [B ...]`` (``IT`` env:
rounds, default 12)
"""

from __future__ import annotations

import os
import sys
import time
from collections import defaultdict

import numpy as np
import scipy.sparse as sp
from _loop import Plant, steady_setup

N = 10000
K = 300
_, _, e, _ = steady_setup(N, K)
W, R, q = e.W, e.R, 4
MS = e.MS.tocoo()
lag = R - MS.col // W
cj = MS.col % W
ST = np.ascontiguousarray(e.S.T)
rng = np.random.default_rng(1)
# Layout A: time-major, mirrored: slice s at ((s & m) * W), + R*W
mA = R - 1
bufA = np.zeros((2 * R * W, q))
MA = sp.csr_matrix((MS.data, (MS.row, (R - lag) * W + cj)), shape=(N, R * W))
MA.sort_indices()
# Layout B: pairs of slices interleaved per node: slice s at row ((s>>1) & mB)*2W + 2*col + (s&1)
R2 = R // 2
mB = R2 - 1
bufB = np.zeros((2 * R2 * 2 * W, q))


def colsB(parity_k1):
    # step k reads slice k+1-d; view base at pairslice a = (k+1)>>1
    # k+1 = 2a + parity_k1 -> slice 2a + p - d
    t = parity_k1 - lag  # slice offset relative to 2a
    ps = t >> 1  # pairslice offset (floor), <= 0
    par = t & 1
    return (R2 - 1 + ps) * 2 * W + 2 * cj + par


MB = [sp.csr_matrix((MS.data, (MS.row, colsB(p))), shape=(N, R2 * 2 * W)) for p in (0, 1)]
for M in MB:
    M.sort_indices()
assert all(M.indices.min() >= 0 for M in MB)


def rowA(s, c):
    return (s & mA) * W + c


def rowB(s, c):
    return ((s >> 1) & mB) * 2 * W + 2 * c + (s & 1)


# identical random contents: slices k0-R+1 .. k0
k0 = 1000
cols = np.arange(W)
for s in range(k0 - R + 2, k0 + 1):
    val = rng.standard_normal((W, q))
    bufA[rowA(s, cols)] = val
    bufA[rowA(s, cols) + R * W] = val
    bufB[rowB(s, cols)] = val
    bufB[rowB(s, cols) + R2 * 2 * W] = val


def stepA(k):
    base = ((k + 1) & mA) * W
    new = (MA @ bufA[base : base + R * W]) @ ST
    bufA[base + 1 : base + W] = new
    bufA[base + R * W + 1 : base + R * W + W] = new
    return new


def stepB(k):
    a = (k + 1) >> 1
    p = (k + 1) & 1
    vb = ((a + 1 - R2) & mB) * 2 * W
    new = (MB[p] @ bufB[vb : vb + R2 * 2 * W]) @ ST
    base = (a & mB) * 2 * W
    b2 = base + 2 + p  # node positions 1..N: rows 2*col + p, col = 1..N
    bufB[b2 : base + 2 * W : 2] = new
    bufB[b2 + R2 * 2 * W : base + R2 * 2 * W + 2 * W : 2] = new
    return new


# correctness: 20 steps
for k in range(k0, k0 + 20):
    a = stepA(k)
    b = stepB(k)
    assert np.allclose(a, b, rtol=1e-12, atol=1e-12), k
print("layouts agree on 20 steps")
plant = Plant(e, 64)
XI = np.zeros((N, q))

T = defaultdict(list)
k = k0 + 20
Bs = [int(b) for b in sys.argv[1:]] or [1, 32]
for _round in range(int(os.environ.get("IT", "12"))):
    for B in Bs:
        for name, fn in (("A", stepA), ("B", stepB)):
            # the other layout also steps (untimed), so both stay in sync
            t = time.perf_counter()
            for b in range(B):
                fn(k + b)
                if B == 1:
                    plant.step(b, XI[0], XI)
            dt = time.perf_counter() - t
            other = stepB if name == "A" else stepA
            for b in range(B):
                other(k + b)
                if B != 1:
                    plant.step(b, XI[0], XI)
            T[(name, B)].append(dt / B)
        k += B
for B in Bs:
    print(
        f"B={B:3d} A(time-major) {np.median(T[('A', B)]) * 1e3:.3f} ms/step incl plant if B=1; "
        f"B(pair-interleaved) {np.median(T[('B', B)]) * 1e3:.3f}"
    )
