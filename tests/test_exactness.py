"""The exact method against a literal, per-edge evaluation of eqs. (17)-(22); Lemmas 1-2.

``literal_exact`` below is written from the paper, independently of predsync.simulation.nodes
(which keeps one prediction trajectory per agent, docs/theory.md#trajectory): every edge ``(i, r)``
gets its own closed form (20) with matrix powers of ``S_hat_i`` and its own recursion
(21) over ``s = 1..w_r``; the exosystem windows are (17)-(18); the observer is (19);
messages with a negative send time are zeros (22).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from predsync.core.errors import DesignError
from predsync.core.vocabulary import ENGINES
from predsync.scenario.builtin import paper_example
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.simulation.engines.reference import ReferenceNetwork
from predsync.simulation.prepared import prepare
from predsync.simulation.simulate import simulate
from predsync.theory.analysis import analyze_network
from predsync.theory.design import design

mpow = np.linalg.matrix_power


def literal_exact(sc, des, K, controller="state", windows=None):
    """Simulate the paper's exact method edge by edge. Returns a dict of trajectories."""
    S = np.asarray(sc.exosystem.S, float)
    q, N, beta = sc.q, sc.N, des.beta
    an = analyze_network(sc.delays(), q, N)
    w = dict(an.windows)
    w.update(windows or {})
    tau = sc.delays()
    a = sc.weights()  # {(j, i): a_{i,j}}
    ins = {i: [j for (j, t) in tau if t == i] for i in range(N + 1)}
    outs = {i: [r for (s, r) in tau if s == i] for i in range(N + 1)}
    Shat = {i: S - beta * sum(a[(j, i)] for j in ins[i]) * S for i in range(1, N + 1)}
    # sent[(j, i)][k] = window array (w+1, q) sent on edge (j, i) at time k
    sent = {e: {} for e in tau}

    def recv(j, i, k, s):
        """Entry s of the window sent on (j, i) at time k: zero for k < 0 (eq. (22))."""
        if k < 0 or s > w[(j, i)]:
            return np.zeros(q)
        return sent[(j, i)][k][s]

    def incoming(i, k, s):
        """a_{i,0} Upsilon_{i,s}(k - tau_{0,i}) + sum_j a_{i,j} Xi_{j,i,s}(k - tau_{j,i})."""
        acc = np.zeros(q)
        for j in ins[i]:
            acc += a[(j, i)] * recv(j, i, k - tau[(j, i)], s)
        return acc

    v = np.array(sc.exosystem.v0, float)
    xi = {
        i: np.zeros(q) if sc.agent(i).xi0 is None else np.array(sc.agent(i).xi0, float)
        for i in range(1, N + 1)
    }
    x = {
        i: np.zeros(sc.agent(i).n) if sc.agent(i).x0 is None else np.array(sc.agent(i).x0, float)
        for i in range(1, N + 1)
    }
    xhat = {
        i: np.zeros(sc.agent(i).n)
        if sc.agent(i).xhat0 is None
        else np.array(sc.agent(i).xhat0, float)
        for i in range(1, N + 1)
    }
    rec = {"v": [], "xi": [], "x": {i: [] for i in xi}, "u": {i: [] for i in xi}}
    for k in range(K + 1):
        rec["v"].append(v.copy())
        rec["xi"].append(np.array([xi[i] for i in range(1, N + 1)]))
        # exosystem (17)-(18): Upsilon_{i,s}(k) = S^s S^{tau_{0,i}} v(k)
        for i in outs[0]:
            ups = mpow(S, tau[(0, i)]) @ v
            sent[(0, i)][k] = np.array([mpow(S, s) @ ups for s in range(w[(0, i)] + 1)])
        for i in range(1, N + 1):
            for r in outs[i]:
                t = tau[(i, r)]
                # eq. (20): closed form of the tau_{i,r}-step prediction
                Xi = mpow(Shat[i], t) @ xi[i]
                for ell in range(1, t + 1):
                    Xi = Xi + beta * mpow(Shat[i], t - ell) @ S @ incoming(i, k, ell - 1)
                win = [Xi]
                # eq. (21): the window entries s = 1..w_r
                for s in range(1, w[(i, r)] + 1):
                    win.append(Shat[i] @ win[-1] + beta * S @ incoming(i, k, t + s - 1))
                sent[(i, r)][k] = np.array(win)
        new_xi = {}
        for i in range(1, N + 1):
            ag, ad = sc.agent(i), des.agent(i)
            # observer (19)
            new_xi[i] = Shat[i] @ xi[i] + beta * S @ incoming(i, k, 0)
            if controller == "state":
                u = ad.K @ x[i] + ad.K_xi @ xi[i]
            else:
                u = ad.K @ xhat[i] + ad.K_xi @ xi[i]
                xhat[i] = ag.A @ xhat[i] + ag.B @ u + ad.L @ (ag.C @ x[i] - ag.C @ xhat[i])
            rec["x"][i].append(x[i].copy())
            rec["u"][i].append(u)
            x[i] = ag.A @ x[i] + ag.B @ u
        xi = new_xi
        v = S @ v
    rec["v"] = np.array(rec["v"])
    rec["xi"] = np.array(rec["xi"])
    rec["sent"] = sent
    return rec


def close(a, b, tol=1e-9):
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=tol, atol=tol * scale)


def check_against_literal(sc, K, controller):
    des = design(sc)
    lit = literal_exact(sc, des, K, controller)
    for engine in ENGINES:
        res = simulate(
            sc, method="exact", controller=controller, steps=K, design=des, engine=engine
        )
        close(res.v, lit["v"])
        close(res.xi, lit["xi"])
        for i in range(1, sc.N + 1):
            close(res.x[i - 1], np.array(lit["x"][i]))
            close(res.u[i - 1], np.array(lit["u"][i]))
        for (i, r), P in res.predictions.items():
            close(P, np.array([lit["sent"][(i, r)][k][0] for k in range(K + 1)]))
    # every window entry of every message, exosystem included, through the node network
    net = ReferenceNetwork(prepare(sc, design=des), "exact", controller)
    for k in range(min(K, 45) + 1):
        net.step(k)
        for i, node in net.agents.items():
            for r, msg in node.last_outbox.items():
                assert msg.stamp == k
                close(msg.payload, lit["sent"][(i, r)][k])
    return res


def random_ic(sc, seed):
    """Nonzero x0, xi0, xhat0 so that every block of the loop is exercised."""
    return random_initial_states(sc, seed, x_std=1.0, xi_std=1.0, xhat_std=1.0)


@pytest.mark.parametrize("controller", ["state", "output"])
def test_exact_equals_literal_paper_example(controller):
    check_against_literal(paper_example(), 70, controller)
    check_against_literal(random_ic(paper_example(), 1), 50, controller)


@pytest.mark.parametrize("controller", ["state", "output"])
@pytest.mark.parametrize("seed", [3, 8])
def test_exact_equals_literal_random_dags(seed, controller):
    sc = random_ic(
        random_scenario(N=7, depth=3, delay_range=(1, 5), n_range=(1, 4), seed=seed), seed
    )
    assert sum(1 for i in range(1, 8) if not sc.out_edges(i)) >= 2  # several sinks
    check_against_literal(sc, 40, controller)


def test_prediction_exact_from_paper_example():
    res = simulate(paper_example(), method="exact")
    T = res.analysis.T
    ex = res.exactness()
    assert set(ex) == {(1, 2), (1, 3), (1, 4), (2, 4), (3, 4)}
    for (i, _r), k0 in ex.items():
        assert k0 is not None and k0 <= T[i]
    # and the bound is attained here (before T_i the prediction is genuinely wrong)
    assert ex == {(1, 2): 4, (1, 3): 4, (1, 4): 4, (2, 4): 10, (3, 4): 15}


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    N=st.integers(2, 8),
    depth=st.integers(1, 4),
    hi=st.integers(1, 7),
    topology=st.sampled_from(["layered", "dense", "chain"]),
)
def test_prediction_exact_from_le_T_random(seed, N, depth, hi, topology):
    depth = min(depth, N)
    sc = random_scenario(
        N=N,
        depth=depth,
        delay_range=(1, hi),
        n_range=(1, 3),
        topology=topology,
        seed=seed,
        weight_range=(0.5, 1.5),
    )
    try:
        des = design(sc)
    except DesignError:
        assume(False)
    an = analyze_network(sc.delays(), sc.q, sc.N)
    K = an.T_max + max(e.delay for e in sc.edges) + 5
    res = simulate(sc, method="exact", steps=K, design=des)
    for (i, _r), k0 in res.exactness().items():
        assert k0 is not None and k0 <= an.T[i], (i, _r, k0, an.T[i])


def error_system_residuals(res):
    """``|tilde_xi(k+1) - ((I - beta (H + D_0)) kron S) tilde_xi(k)|`` for k = 0..K-1."""
    sc = res.scenario
    HD = sc.laplacian()[1:, 1:]  # H + D_0
    Sbar = np.kron(np.eye(sc.N) - res.design.beta * HD, sc.exosystem.S)
    tilde = (res.xi - res.v[:, None, :]).reshape(res.steps + 1, -1)
    resid = np.linalg.norm(tilde[1:] - tilde[:-1] @ Sbar.T, axis=1)
    return resid, float(np.abs(tilde).max())


@pytest.mark.parametrize(
    "sc",
    [
        paper_example(steps=120),
        random_ic(paper_example(steps=120), 4),
        random_ic(random_scenario(N=8, depth=3, delay_range=(1, 6), seed=21, steps=80), 2),
        random_ic(
            random_scenario(
                N=6, topology="dense", delay_range=(2, 5), seed=9, steps=80, weight_range=(0.5, 2.0)
            ),
            3,
        ),
    ],
    ids=["paper", "paper-random-ic", "layered", "dense"],
)
def test_error_system_eq29_from_T_N(sc):
    res = simulate(sc, method="exact")
    resid, scale = error_system_residuals(res)
    TN = res.analysis.T_max
    assert resid[TN:].max() <= 1e-10 * (1.0 + scale)
    # before T_N the compensation terms psi do not vanish (the check has teeth)
    assert resid[TN - 1] > 1e-6 * (1.0 + scale)


def test_paper_window_14_is_too_short():
    """The paper's prose P_{0,1} = {0..14} (path 1,2,4) misses path 1,3,4: w_1 = 21."""
    sc = paper_example(steps=80)
    des = design(sc)
    T = analyze_network(sc.delays(), sc.q, sc.N).T

    def window_errors(windows):
        net = ReferenceNetwork(prepare(sc, design=des, windows=windows), "exact", "state")
        sent, xi1 = [], []
        for k in range(sc.steps + 1):
            xi1.append(net.agents[1].xi.copy())
            net.step(k)
            sent.append(net.agents[1].last_outbox[3].payload)  # {Xi_{1,3,s}(k)}, s = 0..11
        xi1 = np.array(xi1)
        tau = 11
        errs = []  # max_s |Xi_{1,3,s}(k) - xi_1(k + tau + s)| for T_1 <= k
        for k in range(T[1], sc.steps - tau - 11 + 1):
            errs.append(max(np.linalg.norm(sent[k][s] - xi1[k + tau + s]) for s in range(12)))
        return np.array(errs)

    short = window_errors({(0, 1): 14})
    full = window_errors(None)
    assert full.max() < 1e-12  # exact from T_1 with w_1 = 21
    assert short.min() > 1e-3  # never exact after T_1 with the prose window
    # and the error reaches agent 4 through agent 3's prediction
    ex_short = simulate(sc, method="exact", windows={(0, 1): 14}).exactness()
    ex_full = simulate(sc, method="exact").exactness()
    assert ex_full[(3, 4)] == T[3] and ex_short[(3, 4)] is None
    assert ex_short[(1, 3)] == T[1]  # s = 0 alone is still fine: only the window is short


def test_state_feedback_exact_converges():
    for sc in (paper_example(), random_ic(random_scenario(N=8, depth=3, seed=21, steps=250), 5)):
        res = simulate(sc, method="exact", controller="state")
        m = res.metrics()
        assert m["observer_error_final"] < 1e-8
        ae = res.abs_e.max(axis=1)
        assert m["final_abs_e"] < 1e-6 * max(1.0, ae.max())
        assert m["settling_step"] is not None and m["settling_step"] < sc.steps
        assert m["ise"] == pytest.approx(float((res.abs_e**2).sum()))
