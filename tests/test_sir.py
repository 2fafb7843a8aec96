"""SIR application (Section 6.2): model, EDMD fit, delay compensation, Delta table."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from predsync.core.errors import PredsyncError
from predsync.sir.edmd import (
    FIT_DATA,
    PREDICTORS,
    fit_sir_koopman,
    lift_rural,
    lift_urban,
    snapshot_matrices,
    training_trajectories,
)
from predsync.sir.model import (
    SIRParams,
    mitigation,
    rural_step,
    simulate,
    simulate_rural,
    urban_step,
)
from predsync.sir.study import (
    PEAK_SPAN,
    PRE_ARRIVAL,
    compensation_runs,
    delta_table,
    koopman_errors,
    peak,
    reproduce_sir,
    urban_inputs,
)

# a shorter configuration than the paper's (tau = 200 instead of 1000) keeps tests fast
P = SIRParams(D=2.0, T=12.0)


@pytest.fixture(scope="module")
def models() -> dict:
    return {fd: fit_sir_koopman(training_trajectories(P, fd, n_traj=6, seed=1)) for fd in FIT_DATA}


@pytest.fixture(scope="module")
def runs(models) -> list:
    return compensation_runs(P, models)


# ----------------------------------------------------------------------------- model


def test_euler_step_is_the_uncontrolled_model_with_mitigation_substituted():
    # eqs. (36)-(39) must equal the Euler step of the modified SIR model with
    # gamma_tilde_u = gamma_u + Gamma(k), written here independently
    p = SIRParams(h=0.02, m_ru=0.7, beta_r=0.4, beta_u=0.3, gamma_r=0.2, gamma_u=0.25)
    rng = np.random.default_rng(3)
    x = rng.dirichlet(np.ones(3), size=(50, 2))  # (s, i, r) per region
    i_r, r_r, i_u, r_u = x[:, 0, 1], x[:, 0, 2], x[:, 1, 1], x[:, 1, 2]
    u = rng.uniform(0, 1, 50)
    s_r, s_u = 1 - i_r - r_r, 1 - i_u - r_u
    gamma_tilde = p.gamma_u + s_u * p.beta_u * (1 + p.m_ru)
    exp_ir = i_r + p.h * s_r * p.beta_r * (1 - p.m_ru) * i_r - p.h * p.gamma_r * i_r
    exp_rr = r_r + p.h * p.gamma_r * i_r
    exp_iu = i_u + p.h * s_u * p.beta_u * (i_u + p.m_ru * u) - p.h * gamma_tilde * i_u
    exp_ru = r_u + p.h * gamma_tilde * i_u
    np.testing.assert_allclose(rural_step(i_r, r_r, p), (exp_ir, exp_rr), rtol=0, atol=1e-15)
    np.testing.assert_allclose(urban_step(i_u, r_u, u, p), (exp_iu, exp_ru), rtol=0, atol=1e-15)
    np.testing.assert_allclose(mitigation(i_u, r_u, p), gamma_tilde - p.gamma_u, atol=1e-15)


def test_simulation_closed_form_first_steps_and_delayed_input():
    p = SIRParams(D=0.02, T=0.05)  # tau = 2, K = 5
    tr = simulate(p)
    # hand-computed first step of (36)-(37) from i_r(0) = 0.5, r_r(0) = 0
    assert tr.i_r[1] == pytest.approx(0.5 * (1 - 0.0035 + 0.01 * 0.5 * 0.35 * 0.05), abs=1e-15)
    assert tr.r_r[1] == pytest.approx(0.00175, abs=1e-15)
    # ubar(k) = i_r(k - tau), 0 before the first message (the paper's compact model)
    assert tr.u[:2].tolist() == [0.0, 0.0]
    np.testing.assert_array_equal(tr.u[2:], tr.i_r[:-2])
    # conservation: s + i + r = 1 stays in [0, 1] for each region
    for i, r in ((tr.i_r, tr.r_r), (tr.i_u, tr.r_u)):
        assert np.all((i >= 0) & (r >= 0) & (i + r <= 1))


def test_non_integer_tau_raises_one_line_error_naming_the_field():
    with pytest.raises(PredsyncError) as exc:
        SIRParams(D=10.005, h=0.01)
    msg = str(exc.value)
    assert msg == "sir.D: expected D / h to be an integer, got 10.005 / 0.01 = 1000.5"
    assert "\n" not in msg
    with pytest.raises(PredsyncError, match=r"^sir\.T: expected T / h to be an integer"):
        SIRParams(T=1.005)
    with pytest.raises(PredsyncError, match=r"^sir\.i_u0:"):
        SIRParams(i_u0=0.7, r_u0=0.5)


# ----------------------------------------------------------------------------- EDMD


def test_dictionaries_are_the_papers_and_linearly_dependent():
    psi = lift_rural(0.3, 0.2)
    s = 0.5
    np.testing.assert_allclose(
        psi, [0.3, 0.2, s, s * 0.3, s * 0.2, 0.06, s * s, 0.09, 0.04], atol=1e-15
    )
    psi_u = lift_urban(0.3, 0.2, 0.7)
    np.testing.assert_allclose(psi_u[:9], psi, atol=1e-15)
    np.testing.assert_allclose(psi_u[9:], [s * 0.7, 0.7], atol=1e-15)
    # s*i = i - i^2 - i*r: the dependency that forces the rank truncation
    assert psi[3] == pytest.approx(psi[0] - psi[7] - psi[5], abs=1e-15)


def test_svd_rank_truncation_reports_singular_values_and_rank(models):
    km = models["multi"]
    for fit, n_obs, rank in ((km.rural, 9, 6), (km.urban, 11, 8)):
        assert fit.singular_values.shape == (n_obs,)
        assert fit.rank == rank  # 9 rural observables span 6 functions, 11 urban span 8
        sv = fit.singular_values / fit.singular_values[0]
        assert np.all(sv[rank:] < 1e-12) and sv[rank - 1] > 1e-6
    assert km.A_r.shape == (9, 9) and km.C_r.shape == (2, 9)
    assert km.A_u.shape == (10, 10) and km.B_u.shape == (10, 1) and km.C_u.shape == (2, 10)
    # K_u = [[A_u, B_u], [0, 0]]: the input is supplied, not predicted (zeta+ = (x_u+, 0))
    np.testing.assert_allclose(km.urban.K[-1], 0, atol=1e-12)
    # explicit rank is honoured and validated with the field name
    tr = training_trajectories(P, "multi", n_traj=6, seed=1)
    assert fit_sir_koopman(tr, rank_rural=5).rural.rank == 5
    with pytest.raises(PredsyncError, match=r"^sir\.rank_urban: expected 1 <= rank <= 11"):
        fit_sir_koopman(tr, rank_urban=12)


def test_one_step_residuals_small_on_held_out_data(models):
    km = models["heldout"]  # fitted on random runs only; the paper's run is held out
    tr = simulate(P)
    Yr, Yr_next = snapshot_matrices([tr], "rural")
    Yu, Yu_next = snapshot_matrices([tr], "urban")
    # the Euler maps are in the dictionary's span: state rows are exact up to round-off
    assert np.max(np.abs(km.rural.K[:2] @ Yr - Yr_next[:2])) < 1e-12
    assert np.max(np.abs(km.urban.K[:2] @ Yu - Yu_next[:2])) < 1e-12
    # the whole lifted vector only approximately (quadratic -> quartic): small, not zero
    rel_r = np.linalg.norm(km.rural.K @ Yr - Yr_next) / np.linalg.norm(Yr_next)
    rel_u = np.linalg.norm(km.urban.K @ Yu - Yu_next) / np.linalg.norm(Yu_next)
    assert 1e-12 < rel_r < 1e-3 and 1e-12 < rel_u < 1e-3


def test_relifted_and_linear_predictions_against_nonlinear_model(models):
    err = koopman_errors(P, models["heldout"])
    # re-lifting (the Remark) stays on the manifold: round-off level over the horizon
    assert err["max_error"]["relift"] < 1e-9
    # pure linear propagation drifts: measurably worse but bounded on this horizon
    assert 1e-8 < err["max_error"]["linear"] < 0.05
    for method in PREDICTORS:
        assert err["koopman"][method]["i_r"].shape == (P.n_steps + 1,)


def test_bulk_tau_step_predictions_equal_step_by_step(models):
    km = models["multi"]
    i_r, r_r = simulate_rural(P)
    starts = np.array([0, 17, 400, P.n_steps - P.tau])
    for method in PREDICTORS:
        bulk_i, bulk_r = km.predict_rural(
            i_r[: P.n_steps - P.tau + 1], r_r[: P.n_steps - P.tau + 1], P.tau, method
        )
        for j in starts:
            if method == "linear":
                X = lift_rural(i_r[j], r_r[j])
                for _ in range(P.tau):
                    X = km.A_r @ X
                one = X[:2]
            else:
                x = np.array([i_r[j], r_r[j]])
                for _ in range(P.tau):
                    x = (km.C_r @ km.A_r) @ lift_rural(x[0], x[1])
                one = x
            np.testing.assert_allclose([bulk_i[j], bulk_r[j]], one, rtol=1e-10, atol=1e-14)


# ------------------------------------------------------------------------ compensation


def test_compensated_input_is_the_prediction_of_the_rural_state(runs, models):
    tau = P.tau
    for run in runs:
        truth = run.i_r[tau:]
        got = run.u_compensated[tau:]
        # what arrives at k is the prediction of i_r(k), made at k - tau
        np.testing.assert_array_equal(got, run.predicted[tau:])
        bound = 1e-9 if run.predictor == "relift" else 1e-4
        assert np.max(np.abs(got - truth)) < bound, (run.fit_data, run.predictor)
        # ... while the uncompensated input is the delayed value, far from i_r(k)
        np.testing.assert_array_equal(run.u_uncompensated[tau:], run.i_r[:-tau])
        assert np.max(np.abs(run.u_uncompensated[tau:] - truth)) > 0.1
    # the prediction error is the Koopman model's own tau-step error, computed independently
    km = models["multi"]
    ki, _ = km.rollout_rural(P.i_r0, P.r_r0, tau, "linear")
    run = next(r for r in runs if (r.fit_data, r.predictor) == ("multi", "linear"))
    assert run.predicted[tau] == pytest.approx(ki[tau], abs=1e-13)


def test_pre_arrival_conventions(runs):
    tau, i0 = P.tau, P.i_r0
    for run in runs:
        unc, comp = run.u_uncompensated[:tau], run.u_compensated[:tau]
        expect_unc = 0.0 if run.pre_arrival in ("zero", "mixed") else i0
        np.testing.assert_array_equal(unc, expect_unc)
        if run.pre_arrival == "zero":
            np.testing.assert_array_equal(comp, 0.0)
        elif run.pre_arrival == "hold":
            np.testing.assert_array_equal(comp, i0)
        else:  # history, mixed: the Koopman prediction of i_r(k) from x_r(0)
            bound = 1e-9 if run.predictor == "relift" else 1e-4
            assert np.max(np.abs(comp - run.i_r[:tau])) < bound
    # history + re-lifting: the compensated loop is the delay-free loop (up to round-off)
    for run in runs:
        if (run.pre_arrival, run.predictor) == ("history", "relift"):
            assert np.max(np.abs(run.i_u_compensated - run.i_u_delay_free)) < 1e-9


def test_zero_delay_compensated_equals_uncompensated(models):
    p = SIRParams(D=0.0, T=5.0)
    small = {"single": fit_sir_koopman([simulate(p)])}
    rows = delta_table(p, compensation_runs(p, small))
    for run in compensation_runs(p, small):
        np.testing.assert_array_equal(run.u_compensated, run.u_uncompensated)
        np.testing.assert_array_equal(run.i_u_compensated, run.i_u_uncompensated)
    assert all(r["delta"] == 0.0 for r in rows)


def test_delta_table_has_one_row_per_combination(runs):
    rows = delta_table(P, runs)
    axes = (PRE_ARRIVAL, PEAK_SPAN, FIT_DATA, PREDICTORS)
    assert len(rows) == np.prod([len(a) for a in axes])
    keys = [
        tuple(r["conventions"][k] for k in ("pre_arrival", "peak_span", "fit_data", "predictor"))
        for r in rows
    ]
    assert sorted(keys) == sorted(itertools.product(*axes))
    for r in rows:
        assert r["delta"] == pytest.approx(r["peak_uncompensated"] - r["peak_compensated"])
        assert r["people"] == pytest.approx(r["delta"] * P.population)


def test_peak_spans():
    x = np.array([0.2, 0.15, 0.1, 0.12, 0.09, 0.11, 0.1])
    assert peak(x, 3, "all") == (0.2, 0)
    assert peak(x, 4, "after_arrival") == (0.11, 5)
    assert peak(x, 0, "wave") == (0.12, 3)
    assert peak(np.array([0.3, 0.2, 0.1]), 1, "wave") == (0.3, 0)  # no interior maximum
    with pytest.raises(PredsyncError, match=r"^sir\.peak_span: expected one of"):
        peak(x, 1, "middle")


def test_urban_inputs_validate_option_names(models):
    tr = simulate(P)
    with pytest.raises(PredsyncError, match=r"^sir\.pre_arrival: expected one of zero"):
        urban_inputs(P, tr.i_r, tr.r_r, models["single"], pre_arrival="nothing")
    with pytest.raises(PredsyncError, match=r"^sir\.predictor:"):
        urban_inputs(P, tr.i_r, tr.r_r, models["single"], predictor="exact")


# ------------------------------------------------------------------------- reproduce


def test_reproduce_sir_writes_outputs_and_summary(tmp_path):
    s = reproduce_sir(tmp_path, quiet=True, D=2.0, T=12.0, n_traj=3)
    for name in (
        "fig7_sir_koopman.png",
        "fig8_sir_compensation.png",
        "sir_delta_table.csv",
        "sir_summary.json",
        "sir.html",
    ):
        assert (tmp_path / name).stat().st_size > 0
    on_disk = json.loads((tmp_path / "sir_summary.json").read_text())
    for key in (
        "delta",
        "people",
        "peak_uncompensated",
        "peak_compensated",
        "conventions",
        "delta_table",
        "koopman_max_error",
        "rank",
    ):
        assert key in s and key in on_disk
    assert set(s["koopman_max_error"]) == {"relift", "linear"}
    assert set(s["rank"]) == {"rural", "urban"}
    assert len(s["delta_table"]) == len(PRE_ARRIVAL) * len(PEAK_SPAN) * len(FIT_DATA) * 2
    head = next(r for r in s["delta_table"] if r["conventions"] == s["conventions"])
    assert (
        head["delta"]
        == s["delta"]
        == pytest.approx(s["peak_uncompensated"] - s["peak_compensated"])
    )
    csv_lines = (tmp_path / "sir_delta_table.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(s["delta_table"])
    with pytest.raises(PredsyncError, match=r"^sir\.bogus: unknown option"):
        reproduce_sir(tmp_path, quiet=True, bogus=1)


def test_paper_defaults_reproduce_the_papers_delta(tmp_path):
    s = reproduce_sir(tmp_path, quiet=True)
    assert s["tau"] == 1000
    assert s["conventions"] == {
        "pre_arrival": "history",
        "peak_span": "after_arrival",
        "fit_data": "single",
        "predictor": "relift",
    }
    assert abs(s["delta"] - 0.0531) <= 0.005 and s["people"] > 200_000
    assert s["conventions"] in s["paper_match"]
    assert all(
        m["pre_arrival"] == "history" and m["peak_span"] == "after_arrival"
        for m in s["paper_match"]
    )
    assert s["koopman_max_error"]["relift"] < 1e-8


def test_literal_urban_koopman_recursion_drops_the_coupling(models):
    """Paper eq. (44) taken literally, X_u(k+1) = A_u X_u(k) + B_u ubar(k), zeroes the
    observable s_u ubar after one step (its row of K_u is zero: the KIC successor has
    ubar = 0), so the bilinear coupling h beta_u m s_u ubar is lost. predsync supplies
    s_u ubar with each new input instead (docs/paper-notes.md, note 8)."""
    tr = simulate(P)
    km = models["multi"]
    assert np.allclose(km.A_u[-1], 0.0) and abs(km.B_u[-1, 0]) < 1e-12
    u = tr.u[:-1]
    X = lift_urban(tr.i_u[0], tr.r_u[0], u[0])[:-1]
    lit = [X[0]]
    for k in range(u.size):
        X = km.A_u @ X + km.B_u[:, 0] * u[k]
        assert X[-1] == pytest.approx(0.0, abs=1e-12)  # s_u ubar is gone
        lit.append(X[0])
    err_literal = np.max(np.abs(np.array(lit) - tr.i_u))
    i_filled, _ = km.rollout_urban(u, tr.i_u[0], tr.r_u[0], method="linear")
    err_filled = np.max(np.abs(i_filled - tr.i_u))
    assert err_filled < 0.05 < err_literal
