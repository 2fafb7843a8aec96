"""The batched engine equals the reference engine (1e-10 relative) and the literal paper.

Random DAGs with several sinks and heterogeneous agents, all four
methods, both controllers, predictions too; ``recompute="always"`` equals ``"auto"``; the
steady phase holds the history of last entries, not whole windows.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.vocabulary import METHODS
from predsync.scenario.builtin import paper_example
from predsync.scenario.generate import random_scenario
from predsync.simulation.engines.batched import BatchedEngine, run_batched
from predsync.simulation.engines.reference import run_reference
from predsync.simulation.prepared import prepare
from predsync.theory.design import design

RTOL = 1e-10


def rel(a, b) -> float:
    """max |a - b| relative to max(1, max |b|)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    if b.size == 0:
        return 0.0
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def assert_same(res, ref) -> None:
    assert rel(res.v, ref.v) <= RTOL
    assert rel(res.xi, ref.xi) <= RTOL
    assert rel(res.y, ref.y) <= RTOL
    assert rel(res.e, ref.e) <= RTOL
    for a, b in zip(res.x, ref.x, strict=True):
        assert rel(a, b) <= RTOL
    for a, b in zip(res.u, ref.u, strict=True):
        assert rel(a, b) <= RTOL
    assert (res.xhat is None) == (ref.xhat is None)
    if ref.xhat is not None:
        for a, b in zip(res.xhat, ref.xhat, strict=True):
            assert rel(a, b) <= RTOL
    assert set(res.predictions) == set(ref.predictions)
    for key, P in ref.predictions.items():
        assert rel(res.predictions[key], P) <= RTOL, key


def scenario(topology: str, seed: int, N: int = 10):
    return random_scenario(
        N=N,
        depth=3 if topology == "layered" else None,
        topology=topology,
        mean_in_degree=2.5,
        delay_range=(1, 5),
        n_range=(1, 4),
        q=2,
        p=1,
        n_types=N,
        seed=seed,
    )


def sinks(sc) -> int:
    return len({i for i in range(1, sc.N + 1)} - {e.source for e in sc.edges})


@pytest.mark.parametrize("topology", ["layered", "chain", "dense"])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("controller", ["state", "output"])
def test_batched_equals_reference(topology, method, controller):
    sc = scenario(topology, seed=11)
    d = design(sc)
    K = 60
    ref = run_reference(prepare(sc, K, design=d), method, controller)
    res = run_batched(prepare(sc, K, design=d), method, controller)
    assert_same(res, ref)
    if method == "exact":
        assert res.predictions


def test_random_dags_have_several_sinks_and_heterogeneous_agents():
    sc = scenario("layered", seed=11)
    assert sinks(sc) >= 2
    assert len({ag.n for ag in sc.agents}) >= 2


def test_paper_example_all_methods():
    sc = paper_example(120)
    d = design(sc)
    for method in METHODS:
        assert_same(
            run_batched(prepare(sc, 120, design=d), method, "state"),
            run_reference(prepare(sc, 120, design=d), method, "state"),
        )


def test_window_overrides_follow_reference():
    sc = paper_example(80)
    d = design(sc)
    win = {(0, 1): 14, (1, 3): 3}
    ref = run_reference(prepare(sc, 80, design=d, windows=win), "exact", "state")
    res = run_batched(prepare(sc, 80, design=d, windows=win), "exact", "state")
    assert_same(res, ref)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    topology=st.sampled_from(["layered", "chain", "dense"]),
    controller=st.sampled_from(["state", "output"]),
)
def test_hypothesis_exact_equals_reference(seed, topology, controller):
    sc = scenario(topology, seed, N=8)
    d = design(sc)
    assert_same(
        run_batched(prepare(sc, 50, design=d), "exact", controller),
        run_reference(prepare(sc, 50, design=d), "exact", controller),
    )


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), topology=st.sampled_from(["layered", "chain", "dense"]))
def test_recompute_always_equals_auto(seed, topology):
    sc = scenario(topology, seed, N=12)
    d = design(sc)
    K = 80
    auto = run_batched(prepare(sc, K, design=d), "exact", "state", recompute="auto")
    full = run_batched(prepare(sc, K, design=d), "exact", "state", recompute="always")
    assert_same(auto, full)


def test_steady_phase_holds_last_entry_histories():
    sc = random_scenario(N=40, depth=6, mean_in_degree=3, delay_range=(1, 6), q=2, seed=5)
    d = design(sc)
    K = 150
    auto = BatchedEngine(prepare(sc, K, design=d), "exact", "state")
    auto.run(record_predictions=False)
    rep = auto.memory_report()
    T_max = int(auto.T.max())
    assert rep["window_bytes_peak"] > 0
    assert rep["window_bytes_steady"] == 0
    assert rep["freed_at"] == T_max + 1
    # what is left: one ring of last entries per node, shorter than a whole window set
    assert rep["buffer_rows_now"] == 2 * rep["history_slots"] * (sc.N + 1)
    assert rep["history_bytes"] < rep["window_bytes_peak"]
    full = BatchedEngine(prepare(sc, K, design=d), "exact", "state", recompute="always")
    full.run(record_predictions=False)
    assert full.memory_report()["window_bytes_steady"] == full.memory_report()["window_bytes_peak"]


def literal_observers(sc, d, K):
    """xi_i(k) from eqs. (17)-(22) written out per edge and per window entry."""
    N, q, S, beta = sc.N, sc.q, sc.exosystem.S, d.beta
    from predsync.theory.analysis import analyze_network

    w = analyze_network(sc.delays(), q, N).w
    ins = {i: sc.in_edges(i) for i in range(1, N + 1)}
    Shat = {i: (1 - beta * sum(e.weight for e in ins[i])) * S for i in ins}
    P = np.linalg.matrix_power
    xi = {i: np.zeros(q) for i in ins}
    v = np.asarray(sc.exosystem.v0, float)
    sent = {}
    out = np.zeros((K + 1, N, q))

    def got(j, i, s, k, tau):
        m = sent.get((j, i, k - tau))
        return np.zeros(q) if m is None else m[s]

    for k in range(K + 1):
        for e in sc.out_edges(0):
            sent[(0, e.target, k)] = [P(S, e.delay + s) @ v for s in range(w[e.target] + 1)]
        new = {}
        for i in ins:
            out[k, i - 1] = xi[i]

            def g(s, i=i, k=k):
                return beta * S @ sum(e.weight * got(e.source, i, s, k, e.delay) for e in ins[i])

            new[i] = Shat[i] @ xi[i] + g(0)
            for e in sc.out_edges(i):
                sent[(i, e.target, k)] = [
                    P(Shat[i], e.delay + s) @ xi[i]
                    + sum(
                        P(Shat[i], e.delay + s - ll) @ g(ll - 1) for ll in range(1, e.delay + s + 1)
                    )
                    for s in range(w[e.target] + 1)
                ]
        xi, v = new, S @ v
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_exact_equals_literal_evaluation(seed):
    sc = random_scenario(N=6, depth=3, mean_in_degree=2, delay_range=(1, 3), q=2, seed=seed)
    d = design(sc)
    K = 30
    lit = literal_observers(sc, d, K)
    res = run_batched(prepare(sc, K, design=d), "exact", "state")
    assert rel(res.xi, lit) <= RTOL


@pytest.mark.slow
def test_batched_equals_reference_larger():
    sc = random_scenario(N=60, depth=8, mean_in_degree=3, delay_range=(1, 8), q=4, seed=3)
    d = design(sc)
    for controller in ("state", "output"):
        ref = run_reference(prepare(sc, 200, design=d), "exact", controller)
        assert_same(run_batched(prepare(sc, 200, design=d), "exact", controller), ref)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), topology=st.sampled_from(["layered", "chain", "dense"]))
def test_history_ring_reads_stay_inside_the_ring(seed, topology):
    """Time-major skewed ring: every read is 1..R-1 slices behind the slice being written."""
    sc = scenario(topology, seed, N=15)
    assert sinks(sc) >= 1
    eng = BatchedEngine(prepare(sc, 5), "exact", "state")
    eng.run(record_predictions=False)
    R, W = eng.R, eng.W
    lags = eng.ring_lags()
    for key in ("steady", "full", "controller"):
        assert lags[key].min() >= 1 and lags[key].max() <= R - 1, key
    for key in ("predictions", "full_writes"):
        assert lags[key].min() >= 0 and lags[key].max() <= R - 1, key
    # steady lags are the per-edge lags d_e = 1 + w_j - w_i >= tau_{j,i} (own term: 1)
    M = eng.MS.tocoo()
    col_of = np.argsort(eng.col)  # node at each position of a slice
    node = col_of[M.col % W]
    recv = col_of[M.row + 1]  # row r of MS is the agent at position r + 1
    lag = R - M.col // W
    skew = eng.skew
    assert np.array_equal(lag, 1 + skew[node] - skew[recv])
    # agent edges: d_e >= tau_{j,i} (F1); the exosystem (node 0, v known up to k + Hmax): >= 1
    tau = {(int(j), int(i)): int(t) for j, i, t in zip(eng.src, eng.dst, eng.tau, strict=True)}
    for j, i, d in zip(node.tolist(), recv.tolist(), lag.tolist(), strict=True):
        assert d >= (1 if j in (0, i) else tau[(j, i)])
    # hist_row is a bijection of (node, t) onto the ring for R consecutive t
    rows = eng.hist_row(np.repeat(np.arange(W), R), np.tile(np.arange(R), W) + 7)
    assert np.unique(rows).size == R * W and rows.max() < R * W
