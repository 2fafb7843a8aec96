"""What bounds the exact method's steady step: its access pattern, not the code that runs it.

The bench target is ``steady_ratio <= 1.5`` at N = 10,000; the batched engine measures ~1.7.
This script runs the steady phase of the exact method (N = 10,000, the bench scenario) in
the loop context of :meth:`predsync.simulation.engines.batched.BatchedEngine.run` (plant,
controller, records between two observer steps, so the caches hold what they hold in a real run) and
times, interleaved step by step:

1. the engine's steady step (scipy CSR over the skewed history ring) and the same product
   with every lag set to 1 (same matrix, same nonzeros, same code, reads only the slice
   written the step before): the difference is what the lags ``1 + w_j - w_i`` cost;
2. compiled kernels (C, ``q = 4`` unrolled, software prefetch, built here with gcc and
   loaded with ctypes) for *both* the exact steady step and the delay-free observer step,
   so that the floor gets the same code as the exact method, and for the exact method's
   gather of ``xi_i(k)`` from the ring.

It prints the medians and the whole-step ratio ``(plant + gather xi + exact observer) /
(plant + delay-free observer)`` that each implementation would give. Nothing here is used
by the library; the kernel is an experiment, checked against scipy to 1e-12.

Usage: ``.venv/bin/python benchmarks/archive/experiment_steady_bound.py [N] [steps]``
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from _loop import Plant, steady_setup

KERNEL = r"""
#include <stdint.h>
/* tmp[r] = (sum_p data[p] x[indices[p]]) @ ST, rows of 4 doubles, prefetch pf nonzeros ahead */
void csr_step4(int64_t n, const int32_t *indptr, const int32_t *indices, const double *data,
               const double *x, const double *ST, double *tmp, int64_t pf)
{
    const int64_t nnz = indptr[n];
    for (int64_t r = 0; r < n; r++) {
        double a0 = 0, a1 = 0, a2 = 0, a3 = 0;
        for (int64_t p = indptr[r]; p < indptr[r + 1]; p++) {
            if (pf && p + pf < nnz) __builtin_prefetch(x + (int64_t)indices[p + pf] * 4, 0, 0);
            const double w = data[p];
            const double *xr = x + (int64_t)indices[p] * 4;
            a0 += w * xr[0]; a1 += w * xr[1]; a2 += w * xr[2]; a3 += w * xr[3];
        }
        double *o = tmp + r * 4;
        for (int c = 0; c < 4; c++)
            o[c] = a0 * ST[c] + a1 * ST[4 + c] + a2 * ST[8 + c] + a3 * ST[12 + c];
    }
}
/* out[r] = x[idx[r]], rows of 4 doubles, prefetch pf rows ahead */
void gather4(int64_t n, const int64_t *idx, const double *x, double *out, int64_t pf)
{
    for (int64_t r = 0; r < n; r++) {
        if (pf && r + pf < n) __builtin_prefetch(x + idx[r + pf] * 4, 0, 0);
        const double *xr = x + idx[r] * 4;
        double *o = out + r * 4;
        o[0] = xr[0]; o[1] = xr[1]; o[2] = xr[2]; o[3] = xr[3];
    }
}
"""


def _kernel() -> ctypes.CDLL:
    d = Path(tempfile.mkdtemp(prefix="predsync-kernel-"))
    (d / "k.c").write_text(KERNEL)
    subprocess.run(
        ["gcc", "-O3", "-march=native", "-shared", "-fPIC", "-o", str(d / "k.so"), str(d / "k.c")],
        check=True,
    )
    lib = ctypes.CDLL(str(d / "k.so"))
    P, I64 = ctypes.c_void_p, ctypes.c_int64
    lib.csr_step4.argtypes = [I64, P, P, P, P, P, P, I64]
    lib.gather4.argtypes = [I64, P, P, P, I64]
    return lib


def _huge_pages(arr: np.ndarray) -> str:
    """Resident and transparent-huge-page kB of the mappings under ``arr`` (/proc/self/smaps)."""
    lo, hi = arr.ctypes.data, arr.ctypes.data + arr.nbytes
    rss = huge = 0
    inside = False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        f = line.split()
        if "-" in f[0] and ":" not in f[0]:
            a, b = (int(x, 16) for x in f[0].split("-"))
            inside = a < hi and b > lo
        elif inside and f[0] == "Rss:":
            rss += int(f[1])
        elif inside and f[0] == "AnonHugePages:":
            huge += int(f[1])
    return f"{huge} of {rss} kB resident on huge pages"


def main(N: int = 10_000, K: int = 300, extra: int = 600) -> None:
    _, _, e, f = steady_setup(N, K)  # every agent steady, trajectories freed
    buf, W, mask, RW, R = e.buf, e.W, e.mask, e.RW, e.R
    ST = np.ascontiguousarray(e.S.T)
    MS, MD = e.MS, f.MD
    coo = MS.tocoo()
    lags = R - coo.col // W
    rows = np.unique(coo.col[lags >= 2])
    print(
        f"steady product: {coo.nnz} nonzeros, {np.mean(lags == 1):.0%} at lag 1; "
        f"{rows.size} distinct ring rows at lags 2..{lags.max()} per step "
        f"({np.unique(rows // 2).size} cache lines of 64 B if the ring is 64-byte aligned)"
    )
    off = buf.ctypes.data % 64
    start = rows * 32 + off  # rows of 4 doubles; a row at 16 or 48 mod 64 straddles two lines
    touched = np.unique(np.concatenate([start // 64, (start + 31) // 64])).size
    print(f"the ring starts at {off} mod 64: {touched} cache lines touched by those rows")
    print(f"ring pages: {_huge_pages(buf)}")
    lag1 = sp.csr_matrix((coo.data, (coo.row, (R - 1) * W + coo.col % W)), shape=MS.shape)
    lag1.sort_indices()
    # int32 copies for the kernel
    ms_i = (MS.indptr.astype(np.int32), MS.indices.astype(np.int32), MS.data)
    md_i = (MD.indptr.astype(np.int32), MD.indices.astype(np.int32), MD.data)
    lib = _kernel()
    tmp = np.zeros((N, 4))

    def ck(mats, x: np.ndarray, off: int) -> np.ndarray:
        ip, ix, dt = mats
        lib.csr_step4(
            N, ip.ctypes.data, ix.ctypes.data, dt.ctypes.data,
            x.ctypes.data + off * 32, ST.ctypes.data, tmp.ctypes.data, 32,
        )  # fmt: skip
        return tmp

    plant = Plant(e, extra)  # the records and plant part of BatchedEngine.run
    hist = np.zeros((2 * W, 4))
    hist[:W] = buf[((K + 1 - e.skew) & mask) * W + e.col]
    T: dict[str, list[float]] = defaultdict(list)
    err = 0.0
    V = e._V_next.copy()
    for r, k in enumerate(range(K + 1, K + 1 + extra)):
        t = time.perf_counter()
        idx = ((k - e.wS) & mask) * W + e.colA
        if r % 2:
            xi = np.take(buf, idx, axis=0)
            T["exact: gather xi_i(k), np.take"].append(time.perf_counter() - t)
        else:
            xi = np.empty((N, 4))
            lib.gather4(N, idx.ctypes.data, buf.ctypes.data, xi.ctypes.data, 16)
            T["exact: gather xi_i(k), C"].append(time.perf_counter() - t)
            assert np.array_equal(xi, np.take(buf, idx, axis=0))
        t = time.perf_counter()
        plant.step(r, V, xi)
        T["plant, controller, records"].append(time.perf_counter() - t)
        base = ((k + 1) & mask) * W
        view = buf[base : base + RW]
        mode = r % 3
        t = time.perf_counter()
        if mode == 0:
            new = (MS @ view) @ ST
            T["scipy exact observer"].append(time.perf_counter() - t)
        elif mode == 1:
            new = (lag1 @ view) @ ST  # timing only: the values are not used
            T["scipy exact observer, all lags 1"].append(time.perf_counter() - t)
            new = (MS @ view) @ ST
        else:
            new = ck(ms_i, buf, base).copy()
            T["C exact observer"].append(time.perf_counter() - t)
            err = max(err, float(np.abs(new - (MS @ view) @ ST).max()))
        buf[base + 1 : base + W] = new
        buf[base + RW + 1 : base + RW + W] = new
        buf[base + e.col[0]] = V
        buf[base + RW + e.col[0]] = V
        V = e.S @ V
        s0, s1 = (k % 2) * W, ((k + 1) % 2) * W
        t = time.perf_counter()
        if mode == 2:
            hist[s1 + 1 : s1 + W] = ck(md_i, hist, s0)
            T["C delay-free observer"].append(time.perf_counter() - t)
        else:
            hist[s1 + 1 : s1 + W] = (MD @ hist[s0 : s0 + W]) @ ST
            T["scipy delay-free observer"].append(time.perf_counter() - t)
    med = {key: float(np.median(v)) * 1e3 for key, v in T.items()}
    for key, v in med.items():
        print(f"{key:36s} median {v:.3f} ms")
    plant = med["plant, controller, records"]
    for impl in ("scipy", "C"):
        ex, df = med[f"{impl} exact observer"], med[f"{impl} delay-free observer"]
        g = med["exact: gather xi_i(k), " + ("np.take" if impl == "scipy" else "C")]
        print(
            f"{impl:5s}: exact - delay-free observer {ex - df:.3f} ms; whole-step ratio "
            f"({plant:.3f} + {g:.3f} + {ex:.3f}) / ({plant:.3f} + {df:.3f}) = "
            f"{(plant + g + ex) / (plant + df):.2f}"
        )
    print(f"C kernel vs scipy: max abs difference {err:.1e}")


if __name__ == "__main__":
    main(*[int(a) for a in sys.argv[1:]])
