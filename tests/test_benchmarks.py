"""The benchmarks cannot rot: each kept one runs at tiny sizes, each archived one compiles.

Every script of ``benchmarks/`` (indexed in ``benchmarks/README.md``) runs once with
``--smoke`` in a fresh process, from an empty folder, with one BLAS thread; so do the plain
``predsync bench``, ``bench --network`` and ``predsync live --bench`` at their smallest sizes
(``bench --from-file``, ``--peer`` and ``--profile`` run in tests/test_bench.py and
tests/test_cli.py). What they print is checked for the lines the docs quote and for the
agreements they report; their times mean nothing here. The archived experiments
(``benchmarks/archive/``) are frozen: they are compiled, not run.
"""

from __future__ import annotations

import json
import os
import py_compile
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
ARCHIVE = BENCH / "archive"
PREDSYNC = [sys.executable, "-m", "predsync"]

#: each kept script -> lines its ``--smoke`` output must contain
SCRIPTS: dict[str, tuple[str, ...]] = {
    "bench_startup.py": (
        "cold starts, median of 1 fresh processes",
        "import predsync ",
        "predsync --help ",
        "predsync --version ",
        "predsync analyze paper_example.toml ",
    ),
    "bench_design_fleet.py": ("40 distinct models", "design / bare loop: ", "target <= 0.5"),
    "bench_sweep_overhead.py": (
        "random draws: 400 cases",
        "grid: 400 cases",
        "plain loop ",
        "Dask, 1 worker ",
        "per-case overhead (Dask 1 worker - loop) / cases:",
    ),
    "bench_sir.py": ("-step predictions x ", "reproduce_sir (tiny, all outputs)"),
}


def _run(argv: list[str], cwd: Path, timeout: float = 120) -> str:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        argv, capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout, check=False
    )
    assert proc.returncode == 0, f"{' '.join(argv)}: exit {proc.returncode}\n{proc.stderr}"
    return proc.stdout


def test_every_script_is_indexed_as_kept_or_archived():
    kept = {p.name for p in BENCH.glob("*.py")}
    assert kept == set(SCRIPTS)
    readme = (BENCH / "README.md").read_text()
    assert all(f"benchmarks/{name}" in readme for name in kept)
    index = (ARCHIVE / "README.md").read_text()
    archived = {p.name for p in ARCHIVE.glob("*.py")}
    assert archived and all(f"| `{name}` |" in index for name in archived)
    # every doc that names a benchmark script names one that exists
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for path in re.findall(r"benchmarks/[\w/]+\.(?:py|json)", doc.read_text()):
            assert (ROOT / path).exists(), f"{doc.name}: {path}"


@pytest.mark.parametrize("name", sorted(p.name for p in ARCHIVE.glob("*.py")))
def test_archived_experiment_compiles(name, tmp_path):
    py_compile.compile(str(ARCHIVE / name), cfile=str(tmp_path / "x.pyc"), doraise=True)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_kept_benchmark_runs_at_smoke_sizes(name, tmp_path):
    out = _run([sys.executable, str(BENCH / name), "--smoke"], tmp_path)
    for line in SCRIPTS[name]:
        assert line in out, f"{name}: {line!r} not in\n{out}"
    if name == "bench_design_fleet.py":  # the gains it timed are python-control's
        assert float(out.rsplit("dlqr: ", 1)[1]) < 1e-8
    assert list(tmp_path.iterdir()) == [], "a benchmark left files behind"


def test_predsync_bench_runs_at_smoke_sizes(tmp_path):
    argv = ["bench", "--agents", "40", "--depth", "4", "--steps", "40", "--q", "2"]
    argv += ["--repeats", "1", "--literal-agents", "6", "--literal-steps", "20", "--json"]
    r = json.loads(_run([*PREDSYNC, *argv, "--quiet"], tmp_path))
    assert r["agents"] == 40 and r["steps"] == 40 and r["steady_ratio"] > 0
    assert set(r["seconds"]) >= {"delay_free", "exact", "exact_recompute", "literal"}
    # the three implementations of the exact method agree (reference, batched, literal)
    assert r["small"]["max_rel_diff_batched_vs_reference"] < 1e-10
    assert r["small"]["max_rel_diff_literal_vs_reference"] < 1e-10


def test_predsync_bench_network_runs_at_smoke_sizes(tmp_path):
    argv = ["bench", "--network", "--agents", "40", "--depth", "4", "--steps", "80", "--q", "2"]
    r = json.loads(_run([*PREDSYNC, *argv, "--repeats", "1", "--json"], tmp_path))
    assert r["agents"] == 40 and r["steps"] == 80 and r["messages"] > r["lost_messages"] > 0
    assert r["ratio"] > 0 and set(r["phases"]) == {"realize", "select", "schedule"}
    assert r["T_max"] <= r["all_shift_from"] <= r["steps"]


@pytest.mark.live
def test_live_bench_runs_at_smoke_sizes(tmp_path):
    argv = ["live", "--bench", "--agents", "2", "--steps", "10", "--json", "--quiet"]
    r = json.loads(_run([*PREDSYNC, *argv], tmp_path))
    (row,) = r["rows"]
    assert row["agents"] == 2 and row["processes"] == 3 and row["messages_due"] > 0
    # the replay of the realized delays used the same message on every edge at every step
    assert row["replay_usage_mismatches"] == 0
