"""Time the SIR reproduction (Section 6.2) and its bulk tau-step predictions.

Usage::

    .venv/bin/python benchmarks/bench_sir.py [--repeats 5] [--out DIR] [--smoke]

Prints the median (and min / max) wall time of

* ``reproduce_sir`` end to end with the paper's defaults (tau = 1000, K = 5000): 3 EDMD
  fits, 72 Delta-table combinations, Figs. 7-8, CSV / JSON / HTML;
* the bulk ``tau``-step rural predictions for all K - tau + 1 start times, per predictor.

``--smoke``: one repeat of a tiny study (D = 0.5, T = 2, 2 training runs;
tests/test_benchmarks.py; the times mean nothing). Timings live here, never in tests.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import tempfile
import time

from predsync.sir.edmd import PREDICTORS, fit_sir_koopman, training_trajectories
from predsync.sir.model import SIRParams, simulate_rural
from predsync.sir.study import reproduce_sir


def _time(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _report(name: str, times: list[float]) -> None:
    print(
        f"{name:<44} median {statistics.median(times):8.3f} s   "
        f"min {min(times):7.3f}   max {max(times):7.3f}   (n={len(times)})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None, help="output directory (default: a temp dir)")
    ap.add_argument("--smoke", action="store_true", help="1 repeat of a tiny study")
    args = ap.parse_args()
    params = {"D": 0.5, "T": 2.0} if args.smoke else {}
    options = {**params, "n_traj": 2} if args.smoke else {}
    if args.smoke:
        args.repeats = 1

    p = SIRParams(**params)
    i_r, r_r = simulate_rural(p)
    m = p.n_steps - p.tau + 1
    km = fit_sir_koopman(training_trajectories(p, "single"))
    for method in PREDICTORS:
        times = _time(lambda mt=method: km.predict_rural(i_r[:m], r_r[:m], p.tau, mt), args.repeats)
        _report(f"bulk {p.tau}-step predictions x {m} starts, {method}", times)

    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(args.out or tmp)
        times = _time(lambda: reproduce_sir(out, quiet=True, **options), args.repeats)
    _report(f"reproduce_sir ({'tiny' if args.smoke else 'paper defaults'}, all outputs)", times)


if __name__ == "__main__":
    main()
