"""Independent check: every protocol as ONE augmented LTI system (python-control).

The closed loop of every observer protocol is linear and time-invariant once every delayed
signal gets an explicit delay line (a shift register ``r_1(k+1) = s(k)``,
``r_l(k+1) = r_{l-1}(k)``, so ``r_tau(k) = s(k - tau)`` with zero prehistory). The library
builds that one big matrix in :mod:`predsync.bench.peer` from the scenario and the design only (no
node or engine code); the tests simulate it with ``control.initial_response`` and compare
``x, xi, xhat, u, e`` with both engines to 1e-9. The library's builder is itself checked
against the builder this file keeps (written apart, for the comparison protocols) and, for
the exact method, against :func:`predsync.bench.engines.literal_exact`, the per-edge, per-window
evaluation of eqs. (20)-(21).
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from predsync.bench.engines import literal_exact
from predsync.bench.peer import augmented_system as library_system
from predsync.bench.peer import simulate_peer
from predsync.core.vocabulary import ENGINES
from predsync.scenario.builtin import paper_example
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.simulation.simulate import simulate
from predsync.theory.design import design

RTOL = 1e-9


class Layout:
    """Index bookkeeping of the augmented state."""

    def __init__(self) -> None:
        self.n = 0
        self.slots: dict = {}

    def add(self, key, size: int) -> slice:
        s = slice(self.n, self.n + size)
        self.slots[key] = s
        self.n += size
        return s


def augmented_system(sc, des, method: str, controller: str):
    """``(sys, x0, layout)``: the closed loop as ``control.ss(A, B, C, D, dt=1)``, written
    apart from :func:`predsync.bench.peer.augmented_system` (comparison protocols only)."""
    S = np.asarray(sc.exosystem.S, float)
    F = np.asarray(sc.exosystem.F, float)
    q, N = sc.q, sc.N
    lay = Layout()
    lay.add("v", q)
    for i in range(1, N + 1):
        lay.add(("xi", i), q)
    for i in range(1, N + 1):
        lay.add(("x", i), sc.agent(i).n)
    if controller == "output":
        for i in range(1, N + 1):
            lay.add(("xhat", i), sc.agent(i).n)
    if method != "delay-free":
        for e in sc.edges:
            for ell in range(1, e.delay + 1):
                lay.add(("reg", e.source, e.target, ell), q)
    n = lay.n
    A = np.zeros((n, n))
    sl = lay.slots

    def src(j):
        return sl["v"] if j == 0 else sl[("xi", j)]

    A[sl["v"], sl["v"]] = S
    beta = des.beta
    for i in range(1, N + 1):
        xi = sl[("xi", i)]
        d = sum(e.weight for e in sc.in_edges(i))
        A[xi, xi] += S - beta * d * S  # S xi - beta S sum_j a_ij xi
        for e in sc.in_edges(i):
            j = e.source
            if method == "delay-free":
                A[xi, src(j)] += beta * e.weight * S
            else:
                M = np.eye(q) if method == "uncompensated" else np.linalg.matrix_power(S, e.delay)
                A[xi, sl[("reg", j, i, e.delay)]] += beta * e.weight * S @ M
    # u_i as a row block over the state
    Urow = {}
    for i in range(1, N + 1):
        ag, ad = sc.agent(i), des.agent(i)
        row = np.zeros((ag.m, n))
        fb = sl[("x", i)] if controller == "state" else sl[("xhat", i)]
        row[:, fb] += ad.K
        row[:, sl[("xi", i)]] += ad.K_xi
        Urow[i] = row
        x = sl[("x", i)]
        A[x, x] += ag.A
        A[x, :] += ag.B @ row
        if controller == "output":
            xh = sl[("xhat", i)]
            A[xh, xh] += ag.A - ad.L @ ag.C
            A[xh, :] += ag.B @ row
            A[xh, x] += ad.L @ ag.C
    if method != "delay-free":
        for e in sc.edges:
            j, i = e.source, e.target
            A[sl[("reg", j, i, 1)], src(j)] = np.eye(q)
            for ell in range(2, e.delay + 1):
                A[sl[("reg", j, i, ell)], sl[("reg", j, i, ell - 1)]] = np.eye(q)
    # outputs: u_1..u_N, then e_1..e_N
    rows = [Urow[i] for i in range(1, N + 1)]
    for i in range(1, N + 1):
        r = np.zeros((sc.p, n))
        r[:, sl[("x", i)]] = sc.agent(i).C
        r[:, sl["v"]] += F
        rows.append(r)
    C = np.vstack(rows)
    sys = control.ss(A, np.zeros((n, 1)), C, np.zeros((C.shape[0], 1)), dt=1)
    x0 = np.zeros(n)
    x0[sl["v"]] = sc.exosystem.v0
    for i in range(1, N + 1):
        ag = sc.agent(i)
        if ag.x0 is not None:
            x0[sl[("x", i)]] = ag.x0
        if ag.xi0 is not None:
            x0[sl[("xi", i)]] = ag.xi0
        if controller == "output" and ag.xhat0 is not None:
            x0[sl[("xhat", i)]] = ag.xhat0
    return sys, x0, lay


def close(a, b):
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale)


def crosscheck(sc, method: str, controller: str, K: int) -> None:
    """Both engines against the library's augmented LTI system simulated by python-control."""
    des = design(sc)
    aug = library_system(sc, des, method, controller)
    peer = simulate_peer(aug, K)
    for engine in ENGINES:
        res = simulate(sc, method=method, controller=controller, steps=K, design=des, engine=engine)
        compare(res, peer["z"], peer["y"], aug.slots, sc, controller)


def compare(res, X, Y, sl, sc, controller: str) -> None:
    close(res.v, X[:, sl["v"]])
    off = 0
    for i in range(1, sc.N + 1):
        close(res.xi[:, i - 1], X[:, sl[("xi", i)]])
        close(res.x[i - 1], X[:, sl[("x", i)]])
        if controller == "output":
            close(res.xhat[i - 1], X[:, sl[("xhat", i)]])
        m = sc.agent(i).m
        close(res.u[i - 1], Y[:, off : off + m])
        off += m
    for i in range(1, sc.N + 1):
        close(res.e[:, i - 1], Y[:, off : off + sc.p])
        off += sc.p


def with_random_initial_states(sc, seed: int):
    """Nonzero ``x0``, ``xi0``, ``xhat0`` so that every block of the loop is exercised."""
    return random_initial_states(sc, seed, x_std=1.0, xi_std=1.0, xhat_std=1.0)


def n_sinks(sc) -> int:
    sources = {e.source for e in sc.edges}
    return sum(1 for i in range(1, sc.N + 1) if i not in sources)


METHODS = ["delay-free", "uncompensated", "propagated", "exact"]
COMPARISON = ["delay-free", "uncompensated", "propagated"]
CONTROLLERS = ["state", "output"]


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("method", METHODS)
def test_paper_example_matches_augmented_lti(method, controller):
    crosscheck(paper_example(), method, controller, 120)


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("method", METHODS)
def test_paper_example_nonzero_initial_states(method, controller):
    crosscheck(with_random_initial_states(paper_example(), 7), method, controller, 80)


RANDOM = [
    dict(N=8, depth=3, delay_range=(1, 6), n_range=(1, 4), seed=3),
    dict(N=7, depth=3, delay_range=(1, 5), n_range=(2, 4), q=4, p=2, seed=11),
    dict(N=6, depth=2, delay_range=(2, 7), n_range=(1, 3), seed=5, weight_range=(0.5, 1.5)),
]


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("params", RANDOM, ids=lambda p: f"seed{p['seed']}")
def test_random_dags_match_augmented_lti(params, method, controller):
    sc = with_random_initial_states(random_scenario(**params), params["seed"])
    assert n_sinks(sc) >= 2 and len({ag.n for ag in sc.agents}) >= 2
    crosscheck(sc, method, controller, 60)


def test_augmented_system_is_not_trivially_equal():
    """The check has teeth: uncompensated and delay-free differ on the paper example."""
    a = simulate(paper_example(), method="delay-free", steps=60)
    b = simulate(paper_example(), method="uncompensated", steps=60)
    assert np.max(np.abs(a.xi - b.xi)) > 1e-2


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("method", COMPARISON)
@pytest.mark.parametrize("params", RANDOM[:2], ids=lambda p: f"seed{p['seed']}")
def test_library_builder_equals_the_one_written_here(params, method, controller):
    """The library's matrices equal this file's, block by block (same state layout)."""
    sc = with_random_initial_states(random_scenario(**params), params["seed"])
    des = design(sc)
    sys, x0, lay = augmented_system(sc, des, method, controller)
    aug = library_system(sc, des, method, controller)
    assert aug.slots == lay.slots
    np.testing.assert_allclose(aug.A.toarray(), np.asarray(sys.A), rtol=0, atol=1e-14)
    np.testing.assert_allclose(aug.C.toarray(), np.asarray(sys.C), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(aug.z0, x0)


@pytest.mark.parametrize("params", RANDOM, ids=lambda p: f"seed{p['seed']}")
def test_exact_peer_equals_the_literal_evaluation(params):
    """The exact method's augmented system against eqs. (20)-(21) evaluated literally."""
    sc = with_random_initial_states(random_scenario(**params), params["seed"])
    sc = random_initial_states(sc, params["seed"], x_std=1.0, xi_std=1.0)
    des = design(sc)
    K = 50
    peer = simulate_peer(library_system(sc, des, "exact", "state"), K)
    lit = literal_exact(sc, des, K)
    close(peer["xi"], lit["xi"])
    for a, b in zip(peer["x"], lit["x"], strict=True):
        close(a, b)


def test_exact_peer_is_not_the_delay_free_loop():
    """The check has teeth for the exact method too: it differs from delay-free before T_N."""
    sc = paper_example()
    des = design(sc)
    a = simulate_peer(library_system(sc, des, "exact", "state"), 40)
    b = simulate_peer(library_system(sc, des, "delay-free", "state"), 40)
    assert np.max(np.abs(a["xi"] - b["xi"])) > 1e-2
