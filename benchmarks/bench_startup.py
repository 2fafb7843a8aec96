"""Cold-start times of the paths a user takes first: ``import predsync``, ``predsync --help``,
``predsync --version`` and ``predsync analyze scenarios/paper_example.toml``.

Usage::

    .venv/bin/python benchmarks/bench_startup.py [--repeats 11] [--json] [--smoke]

Each case runs ``--repeats`` times as a fresh process (the Python interpreter of this
virtual environment, the installed ``predsync`` script); the median, min and max wall
times are printed beside the target (0.5 s) and the heavy modules that the process
imported (``predsync._DEFERRED_MODULES``: python-control, scipy.signal, matplotlib,
networkx, xarray, pandas, Dask, tqdm, jinja2).
The first run of each case is a warm-up of the file cache and is not counted.
``--smoke``: one run per case and no warm-up (tests/test_benchmarks.py; the times mean
nothing).

Timings live here, never in tests (tests/test_imports.py guards the imports instead).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import predsync

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 0.5
HEAVY = predsync._DEFERRED_MODULES
#: run after the command in the same process: print the heavy modules it imported
_PROBE = (
    "import sys; print('\\nHEAVY ' + ' '.join(m for m in {heavy!r} if m in sys.modules), "
    "file=sys.stderr)"
)


def _script() -> list[str]:
    exe = Path(sys.executable).with_name("predsync")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "predsync"]


def cases() -> dict[str, tuple[str, list[str]]]:
    """Case name -> ``("code", [python source])`` or ``("cli", [predsync arguments])``."""
    scenario = str(ROOT / "scenarios" / "paper_example.toml")
    return {
        "import predsync": ("code", ["import predsync"]),
        "predsync --help": ("cli", ["--help"]),
        "predsync --version": ("cli", ["--version"]),
        "predsync analyze paper_example.toml": ("cli", ["analyze", scenario]),
    }


def command(kind: str, args: list[str]) -> list[str]:
    """The command line of a case."""
    return [sys.executable, "-c", *args] if kind == "code" else [*_script(), *args]


def heavy_imports(kind: str, args: list[str]) -> list[str]:
    """The heavy modules the case imports (run once more, then look at ``sys.modules``)."""
    if kind == "code":
        code = args[0]
    else:
        code = (
            f"from predsync.cli import main\ntry:\n    main({args!r})\nexcept SystemExit:\n    pass"
        )
    code += "\n" + _PROBE.format(heavy=HEAVY)
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False
    )
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("HEAVY")]
    return line[-1].split()[1:] if line else ["?"]


def measure(argv: list[str], repeats: int, warm_up: bool = True) -> list[float]:
    """Wall times of ``repeats`` fresh processes (after one warm-up run if ``warm_up``)."""
    times = []
    for n in range(int(not warm_up), repeats + 1):
        t0 = time.perf_counter()
        proc = subprocess.run(argv, capture_output=True, cwd=ROOT, check=False)
        dt = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(argv)}: exit {proc.returncode}: {proc.stderr.decode()}")
        if n:
            times.append(dt)
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=11, help="fresh processes per case")
    ap.add_argument("--json", action="store_true", help="print JSON instead of text")
    ap.add_argument("--smoke", action="store_true", help="1 run per case, no warm-up")
    args = ap.parse_args(argv)
    if args.smoke:
        args.repeats = 1
    if args.repeats < 1:
        ap.error("--repeats: expected an integer >= 1")
    out = {}
    for name, (kind, case_args) in cases().items():
        t = measure(command(kind, case_args), args.repeats, warm_up=not args.smoke)
        out[name] = {
            "median_s": statistics.median(t),
            "min_s": min(t),
            "max_s": max(t),
            "repeats": len(t),
            "target_s": TARGET_S,
            "heavy_modules": heavy_imports(kind, case_args),
        }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"cold starts, median of {args.repeats} fresh processes (target {TARGET_S} s)")
    for name, r in out.items():
        ok = "ok  " if r["median_s"] < TARGET_S else "SLOW"
        heavy = ", ".join(r["heavy_modules"]) or "none"
        print(
            f"  {name:<36} median {r['median_s']:6.3f} s  (min {r['min_s']:.3f}, "
            f"max {r['max_s']:.3f})  {ok}  heavy imports: {heavy}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
