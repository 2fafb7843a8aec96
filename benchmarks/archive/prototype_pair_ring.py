"""Prototype: steady step over a PAIR RING (one row per distinct (node, lag)) vs the node ring.

Runs the exact method to ``K`` (every agent steady), builds the pair ring from the node ring,
and times, in a loop that also does the plant/records work (as ``predsync bench --profile``),
the current steady step, the pair-ring steady step and the delay-free step, side by side.
Also checks that the pair-ring step produces the same slices as the node-ring step.

Usage: ``.venv/bin/python benchmarks/archive/prototype_pair_ring.py [N] [K] [extra]``
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict

import numpy as np
import scipy.sparse as sp
from _loop import Plant, steady_setup

from predsync.simulation.engines.batched import BatchedEngine


def build_pairs(e: BatchedEngine):
    N, wS, Hmax = e.N, e.wS, e.Hmax
    ae = np.nonzero(e.src > 0)[0]
    de = e.dst[ae] - 1
    # (node, lag) of every read: edges, exosystem, controller xi_i(k), v(k)
    e_node, e_lag = e.src[ae], 1 + wS[e.src[ae] - 1] - wS[de]
    x_node, x_lag = np.zeros(N, np.int64), 1 + Hmax - wS
    c_node, c_lag = np.arange(1, N + 1), wS + 1
    nodes = np.concatenate([e_node, x_node, c_node, [0]])
    lags = np.concatenate([e_lag, x_lag, c_lag, [1 + Hmax]])
    key = lags * (N + 1) + nodes
    uk, inv = np.unique(key, return_inverse=True)  # sorted by lag, then node
    P = uk.size
    p_node, p_lag = uk % (N + 1), uk // (N + 1)
    L = int(p_lag.max()) + 1
    ne = ae.size
    pe, px, pc = inv[:ne], inv[ne : ne + N], inv[ne + N : ne + 2 * N]
    pv = inv[-1]
    # view: L slots starting at slot (k + 2) % L: slices k + 2 - L .. k + 1; lag d -> t = L-1-d
    col = lambda p, d: (L - 1 - d) * P + p  # noqa: E731
    a0 = np.zeros(N)
    ex = np.nonzero(e.src == 0)[0]
    a0[e.dst[ex] - 1] = e.a[ex]
    rows = np.concatenate([de, np.arange(N)])
    cols = np.concatenate([col(pe, e_lag), col(px, x_lag)])
    vals = np.concatenate([e.beta * e.a[ae], e.beta * a0])
    M = sp.csr_matrix((vals, (rows, cols)), shape=(N, L * P))
    M.eliminate_zeros()
    M.sort_indices()
    M.indices = M.indices.astype(np.int32)
    M.indptr = M.indptr.astype(np.int32)
    return {
        "P": P,
        "L": L,
        "p_node": p_node,
        "M": M,
        "xi_idx": col(pc, c_lag),
        "v_idx": int(col(pv, 1 + Hmax)),
    }


def main(N: int = 10_000, K: int = 300, extra: int = 300) -> None:
    _, _, e, f = steady_setup(N, K)
    buf, W, mask, RW = e.buf, e.W, e.mask, e.RW
    pr = build_pairs(e)
    P, L, p_node, M = pr["P"], pr["L"], pr["p_node"], pr["M"]
    ring = np.empty((2 * L * P, 4))
    ring.fill(0.0)
    k0 = K + 1  # first step to run
    # fill: slices k0 + 2 - L .. k0 (slot s % L and mirror), from the node ring
    for s in range(k0 + 2 - L, k0 + 1):
        blk = buf[(s & mask) * W + e.col[p_node]]
        sl = s % L
        ring[sl * P : (sl + 1) * P] = blk
        ring[(sl + L) * P : (sl + L + 1) * P] = blk
    own = buf[(k0 & mask) * W + e.colA].copy()  # Y_i(k0)
    c = e.c[:, None]
    ST = e.S.T
    nwe = np.empty((N + 1, 4))
    V = buf[(k0 & mask) * W + e.col[0]]  # v(k0 + Hmax), slice k0 of node 0
    V = e.S @ V  # v(k0 + 1 + Hmax)
    print(
        f"pairs P = {P} (edges {np.count_nonzero(e.src > 0)}), L = {L}, "
        f"pair ring {2 * L * P * 32 / 2**20:.0f} MiB (node ring {2 * RW * 32 / 2**20:.0f} MiB), "
        f"M nnz {M.nnz}; write per step {2 * P * 32 / 2**20:.2f} MiB"
    )
    plant = Plant(e, extra)
    hist = np.zeros((W + 1, 4))
    hist[:W] = buf[((K + 1 - e.skew) & mask) * W + e.col]
    T: dict[str, list[float]] = defaultdict(list)
    maxdiff = 0.0
    xi_idx, v_idx = pr["xi_idx"], pr["v_idx"]
    for r, k in enumerate(range(k0, k0 + extra)):
        st = (k + 2) % L
        view = ring[st * P : (st + L) * P]
        t = time.perf_counter()
        xi_old = np.take(buf, ((k - e.wS) & mask) * W + e.colA, axis=0)
        t1 = time.perf_counter()
        T["node ring: gather xi_i(k)"].append(t1 - t)
        t = t1
        xi = np.take(view, xi_idx, axis=0)
        v = view[v_idx].copy()
        t1 = time.perf_counter()
        T["pair ring: gather xi_i(k), v(k)"].append(t1 - t)
        t = t1
        plant.step(r, v, xi)
        t1 = time.perf_counter()
        T["both: plant, controller, records"].append(t1 - t)
        t = t1
        e._steady_step(k, N)
        t1 = time.perf_counter()
        T["node ring: steady observer step"].append(t1 - t)
        t = t1
        t_start = t
        mv = M @ view
        t1 = time.perf_counter()
        T["pair ring:   CSR over view"].append(t1 - t)
        t = t1
        new = (c * own + mv) @ ST
        nwe[0] = V
        nwe[1:] = new
        sl = (k + 1) % L
        blk = ring[sl * P : (sl + 1) * P]
        t1 = time.perf_counter()
        T["pair ring:   own term, S"].append(t1 - t)
        t = t1
        np.take(nwe, p_node, axis=0, out=blk)
        t1 = time.perf_counter()
        T["pair ring:   take -> slot k+1"].append(t1 - t)
        t = t1
        ring[(sl + L) * P : (sl + L + 1) * P] = blk
        t1 = time.perf_counter()
        T["pair ring:   mirror copy"].append(t1 - t)
        t = t1
        own = new
        V = e.S @ V
        t1 = time.perf_counter()
        T["pair ring: steady observer step"].append(t1 - t_start)
        t = t1
        xn = f._plain_step(k, hist, xi, xi[0])
        hist[1 : N + 1] = xn
        t1 = time.perf_counter()
        T["delay-free: observer step"].append(t1 - t)
        # node ring: v(k + 1 + Hmax) into slice k + 1 (as run() does)
        r0 = ((k + 1) & mask) * W + e.col[0]
        buf[r0] = nwe[0]
        buf[r0 + RW] = nwe[0]
        ref = buf[((k + 1) & mask) * W + e.colA]
        maxdiff = max(maxdiff, float(np.max(np.abs(ref - new)) / max(1.0, np.max(np.abs(ref)))))
        maxdiff = max(maxdiff, float(np.max(np.abs(xi - xi_old))))
        v_old = buf[((k - e.Hmax) & mask) * W + e.col[0]]
        maxdiff = max(maxdiff, float(np.max(np.abs(v - v_old))))
    for key, vv in T.items():
        print(f"{key:40s} median {np.median(vv) * 1e3:.3f} ms  mean {np.mean(vv) * 1e3:.3f} ms")
    print(f"max rel diff pair ring vs node ring: {maxdiff:.2e}")


def delay_line(N: int = 10_000, K: int = 300, extra: int = 300) -> None:
    """Variant: one ring of length d per lag group (read slot, then overwrite it in place).

    Stores only what is read (sum_d d * P_d rows, no mirror); the slot of group d at step
    ``k`` is ``(k + 1) % d``, so the gather index changes every step (computed per step).
    """
    _, _, e, _ = steady_setup(N, K)
    buf, W, mask = e.buf, e.W, e.mask
    pr = build_pairs(e)
    P, L, p_node, M = pr["P"], pr["L"], pr["p_node"], pr["M"]
    wS, Hmax = e.wS, e.Hmax
    ae = np.nonzero(e.src > 0)[0]
    de = e.dst[ae] - 1
    nodes = np.concatenate([e.src[ae], np.zeros(N, np.int64), np.arange(1, N + 1), [0]])
    lags = np.concatenate([1 + wS[e.src[ae] - 1] - wS[de], 1 + Hmax - wS, wS + 1, [1 + Hmax]])
    uk, inv = np.unique(lags * (N + 1) + nodes, return_inverse=True)
    lag_of = uk // (N + 1)
    assert np.array_equal(uk % (N + 1), p_node)
    cnt = np.bincount(lag_of, minlength=L)  # P_d
    gstart = np.concatenate([[0], np.cumsum(cnt)])[:-1]  # first pair of group d
    size_d = cnt * np.arange(L)
    base_d = np.concatenate([[0], np.cumsum(size_d)])[:-1]
    rank = np.arange(P) - gstart[lag_of]
    pb, pd, pcnt = base_d[lag_of] + rank, lag_of, cnt[lag_of]
    store = np.empty((int(size_d.sum()), 4))
    k0 = K + 1
    for s in range(k0 + 1 - L, k0 + 1):
        ok = s >= k0 + 1 - pd  # pair needs slices k0+1-d .. k0
        idx = pb + (s % np.maximum(pd, 1)) * pcnt
        store[idx[ok]] = buf[(s & mask) * W + e.col[p_node[ok]]]
    # the matrix over the compact gathered array (P rows): column = pair
    Mc = sp.csr_matrix((M.data, M.indices % P, M.indptr), shape=(N, P))
    print(f"delay-line store {store.nbytes / 2**20:.1f} MiB ({store.shape[0]} rows)")
    own = buf[(k0 & mask) * W + e.colA].copy()
    c, ST = e.c[:, None], e.S.T
    nwe = np.empty((N + 1, 4))
    V = e.S @ buf[(k0 & mask) * W + e.col[0]]
    T: dict[str, list[float]] = defaultdict(list)
    xi_pairs = pr["xi_idx"] % P
    plant = Plant(e, extra)
    maxdiff = 0.0
    for r, k in enumerate(range(k0, k0 + extra)):
        t = time.perf_counter()
        idx = pb + ((k + 1) % pd) * pcnt
        g = np.take(store, idx, axis=0)  # Y_j(k + 1 - d) for every pair
        t1 = time.perf_counter()
        T["delay line: index + gather"].append(t1 - t)
        t = t1
        xi = np.take(g, xi_pairs, axis=0)
        plant.step(r, V, xi)
        t1 = time.perf_counter()
        T["xi, plant, controller, records"].append(t1 - t)
        t = t1
        e._steady_step(k, N)
        t1 = time.perf_counter()
        T["node ring: steady observer step"].append(t1 - t)
        t = t1
        t_start = t
        mv = Mc @ g
        t1 = time.perf_counter()
        T["delay line:   CSR over gathered pairs"].append(t1 - t)
        t = t1
        new = (c * own + mv) @ ST
        nwe[0] = V
        nwe[1:] = new
        t1 = time.perf_counter()
        T["delay line:   own term, S"].append(t1 - t)
        t = t1
        np.take(nwe, p_node, axis=0, out=g)
        t1 = time.perf_counter()
        T["delay line:   take new values per pair"].append(t1 - t)
        t = t1
        store.reshape(-1, 4)[idx] = g  # scatter back (same rows as the gather)
        t1 = time.perf_counter()
        T["delay line:   scatter back"].append(t1 - t)
        own = new
        V = e.S @ V
        T["delay line: CSR, S, scatter back"].append(time.perf_counter() - t_start)
        r0 = ((k + 1) & mask) * W + e.col[0]
        buf[r0] = nwe[0]
        buf[r0 + e.RW] = nwe[0]
        ref = buf[((k + 1) & mask) * W + e.colA]
        maxdiff = max(maxdiff, float(np.max(np.abs(ref - new)) / max(1.0, np.max(np.abs(ref)))))
    for key, vv in T.items():
        print(f"{key:40s} median {np.median(vv) * 1e3:.3f} ms  mean {np.mean(vv) * 1e3:.3f} ms")
    print(f"max rel diff delay line vs node ring: {maxdiff:.2e}")


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    main(*args)
    delay_line(*args)
