"""``predsync.bench``: the steady-phase profile continues the simulation it times, exactly."""

from __future__ import annotations

import numpy as np
import pytest

from predsync.bench import profile_engines, profile_steady
from predsync.design import design
from predsync.engines.batched import BatchedEngine
from predsync.errors import PredsyncError
from predsync.generate import random_scenario


def _steady_engines(N: int = 30, seed: int = 3):
    sc = random_scenario(N=N, depth=5, mean_in_degree=3, delay_range=(1, 6), q=3, seed=seed)
    d = design(sc)
    e = BatchedEngine(sc, d, "exact", "state")
    K = int(e.T.max()) + 2
    e.run(K, record_predictions=False)
    f = BatchedEngine(sc, d, "delay-free", "state")
    f.run(0, record_predictions=False)
    return sc, d, e, f, K


@pytest.mark.parametrize("seed", [3, 11])
def test_profile_steps_are_the_simulation(seed):
    """The timed steps are real steps: the ring afterwards holds what a fresh run computes."""
    sc, d, e, f, K = _steady_engines(seed=seed)
    samples = 12
    prof = profile_engines(e, f, samples)
    k_end = prof["k_end"]
    assert k_end == K + 1 + samples
    fresh = BatchedEngine(sc, d, "exact", "state").run(k_end, record_predictions=False)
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
    e = BatchedEngine(sc, d, "exact", "state")
    e.run(2, record_predictions=False)  # still in the full phase
    f = BatchedEngine(sc, d, "delay-free", "state")
    f.run(0)
    with pytest.raises(PredsyncError, match="past T_max"):
        profile_engines(e, f, 3)


def test_profile_steady_on_a_generated_scenario():
    prof = profile_steady(agents=25, depth=4, q=2, samples=6)
    assert prof["agents"] == 25 and prof["q"] == 2 and prof["samples"] == 6
    assert prof["k_end"] == prof["T_N"] + 3 + 6
    assert prof["ratio_estimate"] > 0
