"""``predsync.bench.engines``: the steady-phase profile continues the simulation it times,
exactly."""

from __future__ import annotations

import numpy as np
import pytest

from predsync.bench.engines import profile_engines, profile_steady
from predsync.core.errors import PredsyncError
from predsync.scenario.generate import random_scenario
from predsync.simulation.engines.batched import BatchedEngine
from predsync.simulation.prepared import prepare
from predsync.theory.design import design


def _steady_engines(N: int = 30, seed: int = 3):
    sc = random_scenario(N=N, depth=5, mean_in_degree=3, delay_range=(1, 6), q=3, seed=seed)
    d = design(sc)
    K = int(prepare(sc, 0).T.max()) + 2
    e = BatchedEngine(prepare(sc, K, design=d), "exact", "state")
    e.run(record_predictions=False)
    f = BatchedEngine(prepare(sc, 0, design=d), "delay-free", "state")
    f.run(record_predictions=False)
    return sc, d, e, f, K


@pytest.mark.parametrize("seed", [3, 11])
def test_profile_steps_are_the_simulation(seed):
    """The timed steps are real steps: the ring afterwards holds what a fresh run computes."""
    sc, d, e, f, K = _steady_engines(seed=seed)
    samples = 12
    prof = profile_engines(e, f, samples)
    k_end = prof["k_end"]
    assert k_end == K + 1 + samples
    fresh = BatchedEngine(prepare(sc, k_end, design=d), "exact", "state").run(
        record_predictions=False
    )
    v, xi = e._ring_v_xi(k_end)
    scale = max(1.0, float(np.abs(fresh.xi).max()))
    assert np.abs(xi - fresh.xi[k_end]).max() / scale < 1e-10
    assert np.abs(v - fresh.v[k_end]).max() / scale < 1e-10


def test_profile_lags_follow_the_skews():
    """Lag statistics against 1 + w_j - w_i over the steady product's entries (F3)."""
    sc, d, e, f, K = _steady_engines()
    prof = profile_engines(e, f, 4)
    M = e.MS.tocoo()
    col_of = np.argsort(e.col)  # node at each position of a slice
    node, recv = col_of[M.col % e.W], col_of[M.row + 1]
    lag = np.where(node == recv, 1, 1 + e.skew[node] - e.skew[recv])
    assert prof["lags"]["max"] == lag.max()
    assert prof["lags"]["at_1"] == pytest.approx(np.mean(lag == 1))
    assert prof["lags"]["median"] == pytest.approx(np.median(lag))
    # distinct (node, slice) rows at lag >= 2 = distinct (node, lag) pairs there
    pairs = {(int(j), int(g)) for j, g in zip(node, lag, strict=True) if g >= 2}
    assert prof["distinct_rows_lag_ge_2"] == len(pairs)
    assert set(prof["ms"]) == {
        "plant",
        "gather_xi",
        "exact_observer",
        "exact_observer_all_lags_1",
        "delay_free_observer",
    }
    assert all(v > 0 for v in prof["ms"].values())


def test_profile_needs_a_steady_exact_engine():
    sc = random_scenario(N=12, depth=3, mean_in_degree=2, delay_range=(1, 4), q=2, seed=1)
    d = design(sc)
    e = BatchedEngine(prepare(sc, 2, design=d), "exact", "state")
    e.run(record_predictions=False)  # still in the full phase
    f = BatchedEngine(prepare(sc, 0, design=d), "delay-free", "state")
    f.run()
    with pytest.raises(PredsyncError, match="past T_max"):
        profile_engines(e, f, 3)


def test_profile_steady_on_a_generated_scenario():
    prof = profile_steady(agents=25, depth=4, q=2, samples=6)
    assert prof["agents"] == 25 and prof["q"] == 2 and prof["samples"] == 6
    assert prof["k_end"] == prof["T_N"] + 3 + 6
    assert prof["ratio_estimate"] > 0


# --------------------------------------------------------------------------- resource checks


def test_bench_estimate_covers_what_a_run_holds():
    """The estimate against the engine's own buffers and records on a generated scenario."""
    from predsync.bench.engines import _bench_scenario, bench_memory_bytes

    N, K, depth, q, delays = 400, 120, 8, 3, (1, 6)
    sc = _bench_scenario(N, depth, q, 3.0, delays, 0, K)
    e = BatchedEngine(prepare(sc, K), "exact", "state")
    e.run(record_predictions=False)
    mem = e.memory_report()
    est = bench_memory_bytes(N, K, q, depth, delays)
    assert est["ring"] >= mem["history_bytes"]
    rec = sum(a.nbytes for a in e._record_arrays(K + 1) if a is not None)
    assert est["records"] >= rec
    assert est["total"] >= rec + mem["history_bytes"] + mem["window_bytes_peak"]
    assert est["total"] < 20 * (rec + mem["history_bytes"] + mem["window_bytes_peak"])


#: run argv[1:], print its exit code and peak resident size (KiB)
_PEAK_OF_CHILD = """
import os, subprocess, sys
child = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
_, status, usage = os.wait4(child.pid, 0)
print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "--steps", str(10**12)],
        ["bench", "--agents", str(10**9)],
        ["bench", "--from-file", "--agents", str(10**9)],
        ["bench", "--seed", "-1"],
        ["generate", "layered", "--agents", "10", "--seed", "-1", "--out", "x.toml"],
        ["generate", "layered", "--agents", "10", "--q", "5000", "--out", "x.toml"],
        ["generate", "layered", "--agents", str(10**9), "--out", "x.toml"],
    ],
)
def test_absurd_sizes_are_refused_in_one_line_before_allocating(argv, tmp_path):
    import subprocess
    import sys

    # Linux keeps a process's peak resident size across exec, so a child forked from this
    # (large) test process would start at this process's size: a small launcher starts it
    with open(tmp_path / "err", "w+") as err:
        launched = subprocess.run(
            [sys.executable, "-c", _PEAK_OF_CHILD, sys.executable, "-m", "predsync", *argv],
            cwd=tmp_path, stderr=err, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
            text=True, check=True,
        )  # fmt: skip
        err.seek(0)
        text = err.read()
    code, peak_kib = map(int, launched.stdout.split())
    assert code == 2, text
    assert len(text.strip().splitlines()) == 1 and "Traceback" not in text
    assert not (tmp_path / "x.toml").exists()
    assert peak_kib < 400 * 1024  # KiB: refused before the scenario is built


# --------------------------------------------------------------------------- from a file, peer


def test_from_file_runs_the_same_scenario_in_fresh_processes(tmp_path):
    from predsync.bench.engines import run_from_file
    from predsync.scenario.files import load_scenario

    keep = tmp_path / "fleet.toml"
    res = run_from_file(
        agents=60, depth=5, steps=40, q=2, in_degree=2.0, delays=(1, 4), repeats=1,
        keep_file=str(keep), cli_run=True,
    )  # fmt: skip
    assert res["same_scenario"] and res["edges"] == len(load_scenario(keep).edges)
    for mode in ("in_memory", "from_file"):
        s = res[mode]["seconds"]
        assert set(s) == {"import", "scenario", "design", "run", "whole"}
        assert all(v > 0 for v in s.values()) and res[mode]["peak_rss_mib"] > 10
        assert s["whole"] >= s["scenario"] + s["design"] + s["run"] - 1e-6
    # generated in memory: agents share 32 model objects; loaded: shared again by content
    assert res["in_memory"]["distinct_models"] == res["from_file"]["distinct_models"] <= 32
    assert res["cli_run"]["seconds"] > 0 and res["ratio_time"] > 0
    cli = res["cli_run"]  # the user's command, in as many fresh processes as the others
    assert len(cli["runs"]) == 1 and 0 < cli["cpu_seconds"] and res["ratio_cli_cpu"] > 0
    assert cli["argv"][:3] == ["predsync", "run", str(keep)]
    from predsync.cli.bench import format_from_file

    text = format_from_file(res)
    assert "same scenario in memory and in the file: yes" in text and "ratio" in text
    assert "the user's run, as typed: predsync run FILE --method exact --steps 40" in text


def test_peer_bench_agrees_with_the_exact_method():
    from predsync.bench.engines import run_peer
    from predsync.cli.bench import format_peer

    res = run_peer(sizes=(6, 12), steps=40, repeats=1)
    assert [r["agents"] for r in res["rows"]] == [6, 12]
    for r in res["rows"]:
        assert r["max_rel_diff"] < 1e-9
        assert r["augmented_states"] > r["agents"] * 2
        assert r["ratio"] > 0
    assert "max diff" in format_peer(res)


def test_peer_bench_refuses_a_system_that_does_not_fit():
    from predsync.bench.engines import run_peer

    with pytest.raises(PredsyncError, match=r"^bench --peer control: N = 12: .* need about"):
        run_peer(sizes=(12,), steps=10, repeats=1, limit=1000)
