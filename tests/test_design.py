"""Assumption checks, regulator equations, gains and beta (Assumptions 2-3, Lemma 2)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.errors import DesignError
from predsync.scenario.builtin import (
    OMEGA,
    PAPER_ALPHAS,
    PAPER_K,
    PAPER_K_XI,
    paper_agent_matrices,
    paper_example,
)
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario
from predsync.theory.design import (
    beta_range,
    choose_beta,
    coupling_rho,
    design,
    feedback_gain,
    is_detectable,
    is_stabilizable,
    observer_gain,
    solve_regulator,
    spectral_radius,
)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def paper_closed_forms(alpha, omega=OMEGA):
    """X_i and U_i as printed in Section 6.1 in terms of alpha and omega."""
    a1, a2, a3, a4 = alpha
    s1, c1 = np.sin(omega * np.pi), np.cos(omega * np.pi)
    s2, c2 = np.sin(2 * omega * np.pi), np.cos(2 * omega * np.pi)
    s3, c3 = np.sin(3 * omega * np.pi), np.cos(3 * omega * np.pi)
    X = np.array([[0.0, 1.0], [-s1, c1], [-s2 / a1, c2 / a1]])
    U_T = np.array([-s3 / a1 + a3 * s1 + a4 / a1 * s2, c3 / a1 - a2 - a3 * c1 - a4 / a1 * c2])
    return X, U_T.reshape(1, 2)


# --------------------------------------------------------------------------- the paper's numbers


def test_paper_K_xi_matches_printed_values():
    d = design(paper_example())
    for i, printed in enumerate(PAPER_K_XI, 1):
        np.testing.assert_allclose(d.agent(i).K_xi[0], printed, atol=1e-3)
        np.testing.assert_array_equal(d.agent(i).K, np.array([PAPER_K[i - 1]]))
    assert d.beta == 0.25 and d.beta_given


@pytest.mark.parametrize("i", [1, 2, 3, 4])
def test_regulator_solution_matches_paper_closed_forms(i):
    alpha = PAPER_ALPHAS[i - 1]
    X, U = paper_closed_forms(alpha)
    d = design(paper_example())
    np.testing.assert_allclose(d.agent(i).X, X, atol=1e-12)
    np.testing.assert_allclose(d.agent(i).U, U, atol=1e-12)
    # K_xi = U - K X from the closed forms, independently of the solver
    K = np.array([PAPER_K[i - 1]])
    np.testing.assert_allclose(d.agent(i).K_xi, U - K @ X, atol=1e-12)
    # and the closed forms do solve eq. (4)
    A, B, C = paper_agent_matrices(alpha)
    S = paper_example().exosystem.S
    F = np.array([[0.0, -1.0]])
    np.testing.assert_allclose(X @ S, A @ X + B @ U, atol=1e-12)
    np.testing.assert_allclose(C @ X + F, 0.0, atol=1e-12)


def test_paper_printed_K_x_are_rounded_pole_placements():
    """K_{x_1}, K_{x_4} are 4-digit roundings of gains that place the poles at
    {0.5, 0.25, -0.25}; the printed K_xi_4 = [0.6949, 0.1182] comes from the unrounded
    gain (the rounded one gives [0.69495, 0.11810], i.e. 0.1181). See docs/paper-notes.md."""
    exact = {1: [-1 / 32, -15 / 16, -1 / 2], 4: [-65 / 64, -31 / 32, -1 / 2]}
    S = paper_example().exosystem.S
    F = np.array([[0.0, -1.0]])
    for i, K in exact.items():
        A, B, C = paper_agent_matrices(PAPER_ALPHAS[i - 1])
        K = np.array([K])
        np.testing.assert_allclose(K[0], PAPER_K[i - 1], atol=5e-5)  # rounds to the print
        poles = np.sort(np.linalg.eigvals(A + B @ K).real)
        np.testing.assert_allclose(poles, [-0.25, 0.25, 0.5], atol=1e-12)
        reg = solve_regulator(A, B, C, S, F)
        np.testing.assert_allclose((reg.U - K @ reg.X)[0], PAPER_K_XI[i - 1], atol=5e-5)
    A, B, C = paper_agent_matrices(PAPER_ALPHAS[3])
    reg = solve_regulator(A, B, C, S, F)
    rounded = (reg.U - np.array([PAPER_K[3]]) @ reg.X)[0]
    assert round(rounded[1], 4) == 0.1181 != PAPER_K_XI[3][1]


# --------------------------------------------------------------------------- designed gains


def _paper_without_gains(**protocol):
    sc = paper_example()
    agents = tuple(replace(a, K=None, L=None) for a in sc.agents)
    return replace(sc, agents=agents, protocol=replace(sc.protocol, **protocol))


@pytest.mark.parametrize("method", ["lqr", "place"])
def test_designed_gains_are_schur(method):
    d = design(_paper_without_gains(gain_method=method))
    for i, ag in enumerate(paper_example().agents, 1):
        ad = d.agent(i)
        assert not ad.K_given and not ad.L_given
        assert spectral_radius(ag.A + ag.B @ ad.K) < 1
        # the paper's observer (34) xhat+ = A xhat + B u + L (y - C xhat) needs A - L C Schur
        assert spectral_radius(ag.A - ad.L @ ag.C) < 1


def test_observer_eq34_error_dynamics_are_A_minus_LC():
    """Eq. (34) xhat+ = A xhat + B u + L (y - C xhat) gives x - xhat -> (A - L C)(x - xhat),
    not (A + L C) as the text and the proof of Theorem 2 write. With the designed L
    (A - L C Schur) the error contracts; a gain chosen by the text's condition
    (A + L' C Schur, L' = -L) makes the eq. (34) observer diverge for the paper's agents."""
    rng = np.random.default_rng(0)
    d = design(paper_example())
    diverged = 0
    for i, ag in enumerate(paper_example().agents, 1):
        L = d.agent(i).L
        x, xhat = rng.normal(size=3), np.zeros(3)
        for _ in range(5):
            u = rng.normal(size=1)
            err = x - xhat
            x, xhat = ag.A @ x + ag.B @ u, ag.A @ xhat + ag.B @ u + L @ (ag.C @ x - ag.C @ xhat)
            np.testing.assert_allclose(x - xhat, (ag.A - L @ ag.C) @ err, atol=1e-10)
        assert spectral_radius(ag.A - L @ ag.C) < 1
        L_text = -L  # satisfies the text's "A + L C Schur"
        assert spectral_radius(ag.A + L_text @ ag.C) < 1
        diverged += spectral_radius(ag.A - L_text @ ag.C) > 1
    assert diverged == 4


def test_lqr_weights_are_used():
    """Q = q I, R = r I: a heavier input weight gives a smaller gain (scipy's DARE as
    an independent check of the designed K)."""
    from scipy.linalg import solve_discrete_are

    A, B, _ = paper_agent_matrices(PAPER_ALPHAS[0])
    for q_w, r_w in [(1.0, 1.0), (1.0, 100.0)]:
        d = design(_paper_without_gains(q_weight=q_w, r_weight=r_w))
        P = solve_discrete_are(A, B, q_w * np.eye(3), r_w * np.eye(1))
        K_ref = -np.linalg.solve(r_w * np.eye(1) + B.T @ P @ B, B.T @ P @ A)
        np.testing.assert_allclose(d.agent(1).K, K_ref, atol=1e-8)


@st.composite
def stabilizable_systems(draw):
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 2))
    p = draw(st.integers(1, 2))
    el = st.floats(-2.0, 2.0)
    A = np.array(draw(st.lists(el, min_size=n * n, max_size=n * n))).reshape(n, n)
    B = np.array(draw(st.lists(el, min_size=n * m, max_size=n * m))).reshape(n, m)
    C = np.array(draw(st.lists(el, min_size=p * n, max_size=p * n))).reshape(p, n)
    return A, B, C


@SETTINGS
@given(stabilizable_systems())
def test_feedback_and_observer_gains_random(sys):
    A, B, C = sys
    # keep only well-conditioned draws: PBH with a margin
    if not (is_stabilizable(A, B) and is_detectable(C, A)):
        return
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(A.shape[0])])
    obsv = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(A.shape[0])])
    if min(np.linalg.svd(ctrb, compute_uv=False)) < 1e-3:
        return
    if min(np.linalg.svd(obsv, compute_uv=False)) < 1e-3:
        return
    K = feedback_gain(A, B)
    L = observer_gain(C, A)
    assert spectral_radius(A + B @ K) < 1
    assert spectral_radius(A - L @ C) < 1


# --------------------------------------------------------------------------- refusals


def _one_agent_scenario(agent, S=None, F=None, beta=None):
    S = np.eye(1) if S is None else np.asarray(S, float)
    F = -np.eye(1, S.shape[0]) if F is None else np.asarray(F, float)
    good = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[1.0]]))
    if agent.A.shape[0] != 1 or S.shape[0] != 1:
        good = None
    agents = (good, agent) if good is not None else (agent,)
    edges = (Edge(0, 1, 1), Edge(1, 2, 2)) if good is not None else (Edge(0, 1, 1),)
    return Scenario(
        name="t",
        steps=5,
        exosystem=Exosystem(S=S, F=F, v0=np.ones(S.shape[0])),
        agents=agents,
        edges=edges,
        protocol=Protocol(beta=beta),
    )


def test_not_stabilizable_names_agent():
    A = np.diag([2.0, 0.5])
    bad = Agent(A=A, B=np.array([[0.0], [1.0]]), C=np.array([[1.0, 0.0]]))
    sc = _one_agent_scenario(bad)
    sc = replace(sc, agents=(Agent(A=np.eye(2) * 0.5, B=np.array([[1.0], [0.0]]),
                                   C=np.array([[1.0, 0.0]])), bad),
                 edges=(Edge(0, 1, 1), Edge(1, 2, 1)))  # fmt: skip
    with pytest.raises(DesignError, match=r"^agents\[2\]: \(A, B\) is not stabilizable"):
        design(sc)


def test_not_detectable_names_agent():
    A = np.diag([2.0, 0.5])
    bad = Agent(A=A, B=np.array([[1.0], [1.0]]), C=np.array([[0.0, 1.0]]))
    sc = _one_agent_scenario(bad)
    with pytest.raises(DesignError, match=r"^agents\[1\]: \(C, A\) is not detectable"):
        design(sc)


def test_regulator_without_solution_names_agent():
    # C = 0: detectable (A stable) but 0 = C X + F has no solution for F != 0
    bad = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[0.0]]))
    with pytest.raises(DesignError, match=r"^agents\[2\]: the regulator equations .* no solution"):
        design(_one_agent_scenario(bad))


def test_regulator_transmission_zero_at_exosystem_mode():
    # G(z) = 1/(z - 0.5) - 1.6/(z - 0.2) has a zero at z = 1, the mode of S = 1: the
    # output cannot track a constant, so (4) has no solution although A is stable
    A = np.diag([0.5, 0.2])
    bad = Agent(A=A, B=np.array([[1.0], [1.0]]), C=np.array([[1.0, -1.6]]))
    assert abs((bad.C @ np.linalg.solve(np.eye(2) - A, bad.B))[0, 0]) < 1e-12
    sc = _one_agent_scenario(bad)
    with pytest.raises(DesignError, match=r"agents\[1\]: .*no solution"):
        design(sc)


def test_regulator_not_unique_names_agent():
    bad = Agent(A=np.array([[0.5]]), B=np.array([[1.0, 1.0]]), C=np.array([[1.0]]))
    with pytest.raises(DesignError, match=r"^agents\[2\]: .*infinitely many solutions"):
        design(_one_agent_scenario(bad))


def test_beta_refused_when_impossible():
    """rho(S) = 2.5 with in-degrees 1 and 3: |1 - beta| < 0.4 needs beta in (0.6, 1.4),
    |1 - 3 beta| < 0.4 needs beta in (0.2, 0.467): no beta."""
    ag = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[1.0]]))
    sc = Scenario(
        name="t",
        steps=5,
        exosystem=Exosystem(S=np.array([[2.5]]), F=-np.eye(1), v0=np.ones(1)),
        agents=(ag, ag),
        edges=(Edge(0, 1, 1), Edge(0, 2, 1), Edge(1, 2, 1, 2.0)),
        protocol=Protocol(beta=None),
    )
    assert beta_range(np.array([1.0, 3.0]), 2.5) is None
    with pytest.raises(DesignError, match=r"^protocol\.beta: no beta satisfies"):
        design(sc)
    # a given beta outside the admissible range is refused with the range
    ok = replace(sc, exosystem=replace(sc.exosystem, S=np.array([[1.0]])))
    assert design(ok).beta == pytest.approx(0.5)
    with pytest.raises(DesignError, match=r"admissible range \(0, 0\.6667\)"):
        design(ok.with_protocol(beta=0.9))


@given(
    st.lists(st.floats(0.1, 10.0), min_size=1, max_size=8),
    st.floats(0.2, 3.0),
)
@settings(max_examples=80, deadline=None)
def test_choose_beta_is_optimal_on_a_grid(d, rho_S):
    d = np.array(d)
    beta = choose_beta(d)
    best = coupling_rho(d, beta)
    grid = np.linspace(-0.5, 2.5 / d.min(), 20001)
    on_grid = np.max(np.abs(1.0 - np.outer(grid, d)), axis=1)
    assert best <= on_grid.min() + 1e-12
    assert best == pytest.approx((d.max() - d.min()) / (d.max() + d.min()), abs=1e-12)
    # beta_range is exactly where rho_S * max_i |1 - beta d_i| < 1 on the grid
    rng = beta_range(d, rho_S)
    inside = rho_S * on_grid < 1.0
    if rng is None:
        assert not inside.any()
    else:
        lo, hi = rng
        strict = (grid > lo + 1e-9) & (grid < hi - 1e-9)
        outside = (grid < lo - 1e-9) | (grid > hi + 1e-9)
        assert inside[strict].all() and not inside[outside].any()
