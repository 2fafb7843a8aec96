"""Well-posedness: condition numbers of (4), transmission zeros, and the error between samples.

Each number is checked against an independent computation: the transmission zeros against
python-control's ``zeros()`` and a direct rank test of the Rosenbrock matrix, the condition
number against the linear map of (4) built column by column, the error between the samples
against python-control's ``forced_response`` of the continuous plant under the held inputs.
The fixture is ``scenarios/transmission_zero.toml``: a leader frequency at a continuous-time
transmission zero of the agent.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import control
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import predsync
from predsync.core.errors import DesignError
from predsync.scenario.builtin import paper_example
from predsync.theory import batched_linalg as bl
from predsync.theory import wellposed as wp
from predsync.theory.design import design

ROOT = Path(__file__).resolve().parents[1]
TZ = ROOT / "scenarios" / "transmission_zero.toml"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "predsync", *args], capture_output=True, text=True, timeout=300
    )


@given(st.integers(0, 2**31 - 1), st.integers(1, 4), st.integers(1, 2))
@settings(max_examples=30, deadline=None)
def test_transmission_zeros_equal_python_controls_and_drop_the_rank(seed, n, m):
    assume(n >= m)  # else p = m outputs through n < p states: the normal rank is short
    rng = np.random.default_rng(seed)
    A, B, C = rng.standard_normal((n, n)), rng.standard_normal((n, m)), rng.standard_normal((m, n))
    ours = wp.transmission_zeros(A, B, C)
    theirs = control.ss(A, B, C, np.zeros((m, m))).zeros()
    theirs = theirs[np.isfinite(theirs) & (np.abs(theirs) < 1e8)]
    assert ours.size == theirs.size
    for z in ours:
        assert np.min(np.abs(theirs - z)) <= 1e-7 * max(1.0, abs(z))
        # the direct rank test: the Rosenbrock matrix loses rank at a zero
        if abs(z) < 1e4:
            assert wp.rosenbrock_min_sv(A, B, C, z) < 1e-7
    # and keeps it elsewhere
    assert wp.rosenbrock_min_sv(A, B, C, 1e3 + 0.5j) > 1e-9


@given(st.integers(0, 2**31 - 1), st.integers(1, 3), st.integers(1, 3))
@settings(max_examples=25, deadline=None)
def test_the_condition_number_is_that_of_the_linear_map_of_4(seed, n, q):
    """The Kronecker matrix against the map (X, U) -> (X S - A X - B U, C X) applied to every
    unit vector: the same matrix, hence the same condition number; and the stacked solver's."""
    rng = np.random.default_rng(seed)
    m = p = 1
    A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
    C, S = rng.standard_normal((p, n)), rng.standard_normal((q, q))
    cols = []
    for k in range((n + m) * q):
        z = np.zeros((n + m) * q)
        z[k] = 1.0
        X = z[: n * q].reshape((n, q), order="F")
        U = z[n * q :].reshape((m, q), order="F")
        r1 = (X @ S - A @ X - B @ U).reshape(-1, order="F")
        r2 = (C @ X).reshape(-1, order="F")
        cols.append(np.concatenate([r1, r2]))
    M = np.array(cols).T
    np.testing.assert_allclose(wp.regulator_matrix(A, B, C, S), M, atol=1e-15)
    c = wp.regulator_condition(A, B, C, S)
    assert c == pytest.approx(np.linalg.cond(M), rel=1e-9)
    F = rng.standard_normal((p, q))
    *_, cond = bl.regulator_stack(A[None], B[None], C[None], S, F, condition=True)
    assert cond[0] == pytest.approx(c, rel=1e-9)


def test_well_posed_scenarios_give_no_warning():
    for sc in (paper_example(), predsync.load_scenario(ROOT / "scenarios" / "platoon.toml")):
        with warnings.catch_warnings():
            warnings.simplefilter("error", wp.IllPosedWarning)
            d = design(sc)
        assert d.warnings == ()
        assert all(ad.regulator_condition < 1e3 for ad in d.agents)


def test_the_transmission_zero_is_named_with_its_value():
    sc = predsync.load_scenario(TZ)
    with pytest.warns(wp.IllPosedWarning, match=r"transmission zero at s = 2j.*eigenvalue 2j"):
        d = design(sc)
    chk = d.continuous[1]
    z = np.array([b[0] for b in chk.blocking])
    np.testing.assert_allclose(np.sort_complex(z), [-2j, 2j], atol=1e-12)
    ag = sc.agent(1)
    # independently: python-control's zeros of the continuous model, and the rank drop
    zc = control.ss(ag.A_c, ag.B_c, ag.C, 0).zeros()
    assert np.min(np.abs(zc - 2j)) < 1e-12
    assert wp.rosenbrock_min_sv(ag.A_c, ag.B_c, ag.C, 2j) < 1e-15 and chk.rank_deficient
    # the discrete problem (4) is solvable: the zero of the sampled model moved off exp(2j dt)
    assert ad_ok(d) and np.abs(d.agent(1).K_xi).max() > 1e3
    with pytest.raises(DesignError, match=r"s = 2j.*\(refused: strict\)"):
        design(sc, strict=True)


def ad_ok(d) -> bool:
    return d.agent(1).regulator_residual < 1e-10 and d.agent(1).regulator_condition < 1e6


def test_the_error_between_the_samples_against_a_fine_simulation():
    """The steady error between the samples of the fixture (max over the last period of the
    leader) against scipy's lsim of the continuous plant under the held inputs (its own
    zero-order hold, ``interp=False``), on a grid of 20 sub-steps."""
    sc = predsync.load_scenario(TZ)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", wp.IllPosedWarning)
        res = predsync.simulate(sc, intersample=20)
    fine = res.intersample.summary()
    ag, dt, K = sc.agent(1), sc.dt, res.steps
    M = 20
    t = np.arange(K * M + 1) * dt / M
    u = np.repeat(res.u[0][:, 0], M)[: t.size]  # held over each period
    from scipy.signal import lsim

    _, y, _ = lsim((ag.A_c, ag.B_c, ag.C, np.zeros((1, 1))), u, t, X0=res.x[0][0], interp=False)
    # v' = [[0, 2], [-2, 0]] v, v(0) = [0, 1]: v_1 = sin 2t, and F = [-1, 0]
    e = y - np.sin(2.0 * t)
    last = t >= fine["steady_from"] - 1e-9
    between = last & (np.arange(t.size) % M != 0)
    assert np.abs(e[between]).max() == pytest.approx(fine["steady_abs_e_between"], rel=1e-6)
    assert fine["steady_abs_e_between"] > 1.0 and fine["steady_abs_e_samples"] < 1e-9
    # the period measured is the leader's, 2 pi / 2 = pi s
    assert fine["steady_from"] == pytest.approx(K * dt - np.pi)
    s = res.summary()
    assert s["settling_step"] is not None and s["settled_between_samples"] is False


def test_the_cli_refuses_with_strict():
    """The CLI's text of analyze and run --intersample 20 on the fixture is checked by
    tests/test_docs.py (docs/time.md#well-posedness quotes it); here --strict."""
    strict = _cli("run", str(TZ), "--strict")
    assert strict.returncode == 2 and strict.stderr.count("\n") == 1
    assert "transmission zero at s = 2j" in strict.stderr and "(refused: strict)" in strict.stderr


def _discrete_with_zero(z0: float) -> predsync.Scenario:
    """A discrete agent (z - z0) / ((z - 0.5)(z - 0.2)) tracking a constant (eigenvalue 1)."""
    G = control.ss(control.tf([1.0, -z0], [1.0, -0.7, 0.1], True))
    return predsync.from_control([G], [(0, 1, 2)], exosystem=([[1.0]], [[-1.0]]), v0=[1.0])


def test_ill_conditioned_regulator_equations_warn_and_near_singular_ones_are_refused():
    with pytest.warns(wp.IllPosedWarning, match=r"ill-conditioned \(condition number .* > 1e\+06"):
        d = design(_discrete_with_zero(1.0 - 1e-8))
    assert "z = 1 of (A, B, C) is 1e-08 from the eigenvalue 1 of S" in d.warnings[0]
    assert d.agent(1).regulator_condition > 1e6
    with pytest.raises(DesignError) as exc:
        design(_discrete_with_zero(1.0 - 1e-14))
    assert "Assumption 3 fails" in str(exc.value)
    with warnings.catch_warnings():
        warnings.simplefilter("error", wp.IllPosedWarning)
        assert design(_discrete_with_zero(0.3)).warnings == ()


def test_the_stacked_and_the_per_model_design_agree_on_the_condition_numbers():
    from dataclasses import replace

    sc = paper_example()
    stacked = design(sc)
    per_model = design(sc.with_protocol(gain_method="place"))  # not stacked
    for a, b in zip(stacked.agents, per_model.agents, strict=True):
        assert a.regulator_condition == pytest.approx(b.regulator_condition, rel=1e-12)
    assert replace(sc) is not sc
