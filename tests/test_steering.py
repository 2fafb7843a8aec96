"""A design the practitioner steers: per-agent LQR weights, poles in continuous or discrete
time, ``place`` honouring ``dt``, python-control's warnings in one line, gains in either sign.

Checked against python-control: ``dlqr`` on ``c2d`` for the weights, the eigenvalues of the
closed loop for the poles (``exp(s dt)`` for continuous ones).
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import control
import numpy as np
import pytest

import predsync
from predsync.core.errors import DesignError, ScenarioError
from predsync.scenario.builtin import paper_example
from predsync.scenario.files import loads_scenario
from predsync.theory.design import DesignWarning, default_poles, design, feedback_gain

DT = 0.05


def _quad(tau: float) -> control.StateSpace:
    """One axis of a quadrotor: p' = v, v' = a, a' = (u - a) / tau (continuous time)."""
    return control.ss(
        [[0, 1, 0], [0, 0, 1], [0, 0, -1 / tau]], [[0], [0], [1 / tau]], [[1, 0, 0]], 0
    )


def _quads(options=None, **kw):
    agents = {f"q{i}": _quad(0.05 + 0.02 * i) for i in range(1, 4)}
    edges = [("lead", "q1", {"delay": 2}), ("q1", "q2", {"delay": 3}), ("q1", "q3", {"delay": 4})]
    import networkx as nx

    return predsync.from_control(
        agents,
        nx.DiGraph(edges),
        leader="lead",
        dt=DT,
        exosystem={"S": [[0, 1], [0, 0]], "F": [[-1, 0]], "continuous": True},
        v0=[0.0, 1.0],
        options=options,
        steps=200,
        **kw,
    )


def _sorted(z):
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((z.imag, z.real))]


def test_per_agent_weights_are_dlqr_on_c2d():
    Q = np.diag([10.0, 1.0, 0.1])
    R = np.array([[0.5]])
    sc = _quads({"q2": {"Q": Q, "R": R, "Q_obs": np.eye(3) * 2, "R_obs": [[0.1]]}})
    d = design(sc)
    sysd = control.c2d(_quad(0.09), DT, "zoh")
    K, _, _ = control.dlqr(sysd.A, sysd.B, Q, R)
    np.testing.assert_allclose(d.agent(2).K, -K, rtol=1e-10, atol=1e-12)
    Ld, _, _ = control.dlqr(sysd.A.T, sysd.C.T, np.eye(3) * 2, [[0.1]])
    np.testing.assert_allclose(d.agent(2).L, Ld.T, rtol=1e-10, atol=1e-12)
    # the others keep the protocol's weights (Q = I, R = I)
    sys1 = control.c2d(_quad(0.07), DT, "zoh")
    K1, _, _ = control.dlqr(sys1.A, sys1.B, np.eye(3), np.eye(1))
    np.testing.assert_allclose(d.agent(1).K, -K1, rtol=1e-10, atol=1e-12)
    assert d.agent(2).method == "lqr"


def test_poles_continuous_and_discrete_are_the_closed_loops_eigenvalues():
    s_K = [-2.0, complex(-3, 1), complex(-3, -1)]
    s_L = [-8.0, -9.0, -10.0]
    z = [0.5, 0.6, 0.7]
    sc = _quads({"q1": {"poles_c": s_K, "observer_poles_c": s_L}, "q3": {"poles": z}})
    d = design(sc)
    A, B, C = (np.asarray(getattr(sc.agent(1), k)) for k in "ABC")
    np.testing.assert_allclose(
        _sorted(np.linalg.eigvals(A + B @ d.agent(1).K)),
        _sorted(np.exp(np.array(s_K) * DT)),
        atol=1e-10,
    )
    np.testing.assert_allclose(
        _sorted(np.linalg.eigvals(A - d.agent(1).L @ C)),
        _sorted(np.exp(np.array(s_L) * DT)),
        atol=1e-9,
    )
    A3, B3 = np.asarray(sc.agent(3).A), np.asarray(sc.agent(3).B)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A3 + B3 @ d.agent(3).K).real), z, atol=1e-10
    )
    assert d.agent(1).method == "place" and d.agent(2).method == "lqr"
    # the run converges
    m = predsync.simulate(sc).metrics()
    assert m["final_abs_e"] < 1e-2 * m["peak_abs_e"]


def test_place_honours_dt_with_moderate_gains():
    sc = _quads(gain_method="place")
    d = design(sc)
    for i in (1, 2, 3):
        A, B = np.asarray(sc.agent(i).A), np.asarray(sc.agent(i).B)
        np.testing.assert_allclose(
            np.sort(np.linalg.eigvals(A + B @ d.agent(i).K).real),
            np.sort(default_poles(3, DT)),
            atol=1e-10,
        )
    # the poles are exp(s dt) of s = -omega_b (1 + k / n), omega_b = 2 pi / (20 dt)
    s = np.log(default_poles(3, DT)) / DT
    np.testing.assert_allclose(s, -2 * np.pi / (20 * DT) * (1 + np.arange(3) / 3))
    # the poles of the old default, 0.1..0.5 in the z-plane whatever dt, need far larger gains
    A, B = np.asarray(sc.agent(1).A), np.asarray(sc.agent(1).B)
    old = feedback_gain(A, B, method="place", poles=[0.1, 0.3, 0.5])
    assert np.abs(old).max() > 5 * np.abs(d.agent(1).K).max()  # 247 against 29 here


def _warning_case():
    """A 6-state, 2-input system on which scipy's YT iteration warns (deterministic search)."""
    rng = np.random.default_rng(0)
    for k in range(300):
        n, m = [(3, 1), (4, 2), (6, 2), (5, 3)][k % 4]
        A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
        p = rng.uniform(0.1, 0.9, n)
        if n != 6:
            continue
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            try:
                control.place(A, B, p)
            except ValueError:
                continue
        if w:
            return A, B, p
    raise AssertionError("no warning case")


def test_python_controls_warnings_become_one_line_or_a_refusal():
    A, B, p = _warning_case()
    notes: list[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing leaks through
        K = feedback_gain(A, B, method="place", poles=p, notes=notes)
    assert len(notes) == 1 and "\n" not in notes[0]
    assert notes[0].startswith("python-control's place warned (Convergence was not reached")
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A + B @ K).real), np.sort(p), atol=1e-6)
    # in a scenario: a DesignWarning and a line of Design.warnings
    agent = {"A": A, "B": B, "C": np.eye(2, 6), "poles": p.tolist()}
    sc = predsync.scenario_from_arrays(np.eye(2), -np.eye(2), [1.0, 0.0], [agent], [(0, 1, 2)])
    with pytest.warns(DesignWarning, match="python-control's place warned"):
        d = design(sc)
    assert any("agents[1]: python-control's place warned" in w for w in d.warnings)
    # poles it cannot reach: refused in one line naming the agent
    twice = {
        "A": np.eye(3),
        "B": [[1.0], [0.0], [0.0]],
        "C": [[1.0, 0.0, 0.0]],
        "poles": [0.5, 0.5, 0.5],
    }
    sc2 = predsync.scenario_from_arrays([[1.0]], [[-1.0]], [1.0], [twice], [(0, 1, 2)])
    with pytest.raises(DesignError) as exc:
        design(sc2)
    assert str(exc.value).startswith("agents[1]:") and "\n" not in str(exc.value)


def test_gains_in_python_controls_sign_on_request():
    sc = _quads()
    d = design(sc)
    sysd = control.c2d(_quad(0.09), DT, "zoh")
    K, _, _ = control.dlqr(sysd.A, sysd.B, np.eye(3), np.eye(1))
    np.testing.assert_allclose(d.agent(2).gain("control"), K, rtol=1e-10)
    np.testing.assert_array_equal(d.agent(2).gain(), d.agent(2).K)
    rep = predsync.analyze(sc, gain_convention="control")
    np.testing.assert_allclose(rep["gains"]["2"]["K"], K, rtol=1e-10)
    # the paper's given gains (u = K x) print negated
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "predsync",
            "analyze",
            "paper-example",
            "--gain-convention",
            "control",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "Gains (u_i = -K_i x_i + K_xi_i xi_i; controller = 'state'; K in python-control's" in (
        out.stdout
    )
    assert "agent 1: K    = [0.0313, 0.9375, 0.5000]  (given; rho(A - B K)" in out.stdout


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("Q = [[1.0]]", "agents[1].Q: expected shape 3x3, got 1x1"),
        ("R = [[-1.0]]", "agents[1].R: expected a positive definite matrix"),
        ("poles = [0.5, 0.6, 1.2]", "agents[1].poles: expected discrete-time poles inside"),
        ("poles = [0.5, [0.6, 0.1], 0.2]", "agents[1].poles: expected complex poles in conjugate"),
        ("poles = [0.5, 0.6]", "agents[1].poles: expected 3 poles (n = 3 states), got 2"),
        (
            "poles_c = [-1.0, -2.0, -3.0]",
            "agents[1].poles_c: continuous-time poles need the sampling period dt",
        ),
        ('poles = [0.5, "x", 0.2]', "agents[1].poles: entry 2: expected a number, [re, im]"),
        (
            "poles = [0.5, 0.6, 0.7]\nQ = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
            "agents[1]: poles (pole placement) and Q (LQR) both design K",
        ),
    ],
)
def test_bad_design_keys_are_one_line(line, needle):
    text = (
        paper_example().to_toml().replace("[[agents]]  # agent 1", f"[[agents]]  # agent 1\n{line}")
    )
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(text)
    assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


def test_design_keys_round_trip():
    text = (
        paper_example()
        .to_toml()
        .replace("K = [[0.003", "# K = [[0.003")
        .replace(
            "[[agents]]  # agent 2",
            "[[agents]]  # agent 2\npoles = [0.5, [0.6, 0.1], [0.6, -0.1]]\nobserver_poles = [0.1, "
            "0.2, 0.3]",
        )
    )
    with pytest.raises(ScenarioError, match=r"agents\[2\]\.poles: K is given, so it is not"):
        loads_scenario(text.replace("# K = [[0.003", "K = [[0.003"))
    sc = loads_scenario(text)
    back = loads_scenario(sc.to_toml())
    np.testing.assert_array_equal(back.agent(2).gains.poles, sc.agent(2).gains.poles)
    d = design(sc)
    A, B = sc.agent(2).A, sc.agent(2).B
    np.testing.assert_allclose(
        _sorted(np.linalg.eigvals(A + B @ d.agent(2).K)),
        _sorted([0.5, 0.6 + 0.1j, 0.6 - 0.1j]),
        atol=1e-10,
    )
    C = sc.agent(2).C
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A - d.agent(2).L @ C).real), [0.1, 0.2, 0.3], atol=1e-10
    )
