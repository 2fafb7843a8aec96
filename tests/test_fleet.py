"""Design of fleets: sharing by content, stacked solvers against python-control, hardening.

The stacked solvers (:mod:`predsync.theory.batched_linalg`) are checked against independent
per-model computations: python-control's ``dlqr`` for the gains, scipy's ``solve_discrete_are`` for
the Riccati solutions, numpy's ``lstsq`` (:func:`predsync.theory.design.solve_regulator`) for the
regulator equations, the per-model PBH tests for Assumption 2.
"""

from __future__ import annotations

import io
import re
from dataclasses import replace

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_discrete_are

from predsync.core.errors import DesignError
from predsync.scenario.builtin import paper_example
from predsync.scenario.files import dump_scenario, loads_scenario
from predsync.scenario.generate import random_agent, random_exosystem, random_scenario
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario
from predsync.simulation.simulate import simulate
from predsync.theory import batched_linalg as bl
from predsync.theory.design import (
    LEMMA2_EPS,
    SCHUR_TOL,
    _design_stack,
    _model_arrays,
    design,
    format_interval,
    is_detectable,
    is_stabilizable,
    observer_gain,
    solve_regulator,
)

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _chain(agents, exo=None, **protocol) -> Scenario:
    exo = exo or Exosystem(S=np.eye(1), F=-np.eye(1), v0=np.ones(1))
    edges = tuple(Edge(i - 1, i, 1) for i in range(1, len(agents) + 1))
    return Scenario(
        name="t", steps=5, exosystem=exo, agents=tuple(agents), edges=edges,
        protocol=Protocol(**protocol),
    )  # fmt: skip


def _well_conditioned(A, B, C) -> bool:
    n = A.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
    obsv = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
    return bool(
        np.linalg.svd(ctrb, compute_uv=False).min() > 1e-2
        and np.linalg.svd(obsv, compute_uv=False).min() > 1e-2
    )


@st.composite
def fleets(draw):
    """A stack of 1..6 random models of one size ``(n, m = p)``, exosystem of dimension q."""
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 2))
    q = draw(st.integers(1, 4))
    G = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    qw = draw(st.sampled_from([1.0, 0.1, 10.0]))
    rw = draw(st.sampled_from([1.0, 0.01, 100.0]))
    rng = np.random.default_rng(seed)
    models = [random_agent(max(n, m), m, rng) for _ in range(G)]
    exo = random_exosystem(q, m, rng)
    return models, exo, qw, rw


@SETTINGS
@given(fleets())
def test_stacked_gains_equal_python_control(fleet):
    """K and L of the stacked design equal python-control's dlqr (u = -K x) model by model."""
    models, exo, qw, rw = fleet
    models = [ag for ag in models if _well_conditioned(ag.A, ag.B, ag.C)]
    assume(models)
    sc = _chain(models, exo, q_weight=qw, r_weight=rw)
    arrays = [_model_arrays(i, ag, sc.p, sc.exosystem.F) for i, ag in enumerate(models, 1)]
    out = _design_stack(arrays, models, sc)
    for ag, ad in zip(models, out, strict=True):
        n, m, p = ag.n, ag.m, ag.p
        try:
            reg = solve_regulator(ag.A, ag.B, ag.C, exo.S, exo.F)
        except DesignError:
            assert ad is None  # no regulator solution: the per-model path words it
            continue
        assert ad is not None, "a well-conditioned model must be settled by the stacks"
        K_pc, _, _ = control.dlqr(ag.A, ag.B, qw * np.eye(n), rw * np.eye(m))
        L_pc, _, _ = control.dlqr(ag.A.T, ag.C.T, qw * np.eye(n), rw * np.eye(p))
        sK = max(1.0, np.abs(K_pc).max())
        sL = max(1.0, np.abs(L_pc).max())
        np.testing.assert_allclose(ad.K, -np.asarray(K_pc), rtol=0, atol=1e-9 * sK)
        np.testing.assert_allclose(ad.L, np.asarray(L_pc).T, rtol=0, atol=1e-9 * sL)
        np.testing.assert_allclose(ad.X, reg.X, rtol=0, atol=1e-9 * max(1, np.abs(reg.X).max()))
        np.testing.assert_allclose(ad.U, reg.U, rtol=0, atol=1e-9 * max(1, np.abs(reg.U).max()))
        assert ad.rho_closed_loop == pytest.approx(
            np.abs(np.linalg.eigvals(ag.A + ag.B @ ad.K)).max(), abs=1e-12
        )


@SETTINGS
@given(
    st.integers(1, 5),
    st.integers(1, 3),
    st.integers(0, 2**31 - 1),
    st.sampled_from([1.0, 0.1, 10.0]),
)
@example(2, 1, 126, 0.1)  # a draw where scipy's residual is the smaller one
def test_dare_stack_equals_scipy(n, m, seed, qw):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((5, n, n)) * rng.uniform(0.3, 1.5)
    B = rng.standard_normal((5, n, m))
    X, ok = bl.dare_stack(A, B, qw, 1.0)
    for g in range(5):
        if not _well_conditioned(A[g], B[g], np.eye(n)):
            continue
        ref = solve_discrete_are(A[g], B[g], qw * np.eye(n), np.eye(m))
        assert ok[g]
        scale = max(1.0, np.abs(ref).max())
        ours, theirs = _dare_residual(A[g], B[g], qw, X[g]), _dare_residual(A[g], B[g], qw, ref)
        # as accurate as scipy up to rounding: a residual is O(eps |A|^2 |X|) for any solver, so
        # a small multiple of scipy's or a relative 1e-10 (seed 126, n = 2, m = 1, qw = 0.1: ours
        # 1.5e-8 against scipy's 6.7e-9 at |X| ~ 1e4; on ill-conditioned draws scipy's is the
        # larger one: seed 182, n = 4, m = 1 has 6e-8 against scipy's 4e-3 at |X| ~ 2e6)
        tol = 1e-10 * scale * max(1.0, float(np.abs(A[g]).max()) ** 2)
        assert ours <= max(10 * theirs, tol)
        if theirs <= 1e-12 * scale:  # scipy accurate: the two solutions agree
            np.testing.assert_allclose(X[g], ref, rtol=0, atol=1e-9 * scale)


def _dare_residual(A, B, qw, P) -> float:
    """Max-norm residual of ``A^T P A - P - A^T P B (I + B^T P B)^{-1} B^T P A + qw I``."""
    m = B.shape[1]
    gain = np.linalg.solve(np.eye(m) + B.T @ P @ B, B.T @ P @ A)
    return float(np.abs(A.T @ P @ A - P - A.T @ P @ B @ gain + qw * np.eye(A.shape[0])).max())


@st.composite
def pbh_cases(draw):
    """Random (A, B) with, half of the time, an unstable mode made uncontrollable."""
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 2))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    A = rng.standard_normal((n, n)) * 1.2
    B = rng.standard_normal((n, m))
    if draw(st.booleans()) and n >= 2:
        # block triangular: the last state is driven by nothing and has |lambda| = 1.5 or 1
        A[-1, :] = 0.0
        A[-1, -1] = draw(st.sampled_from([1.5, -1.0, 1.0, 0.5]))
        B[-1, :] = 0.0
    return A, B


@settings(max_examples=80, deadline=None)
@given(st.lists(pbh_cases(), min_size=1, max_size=5))
def test_pbh_stack_equals_per_model_tests(cases):
    by_shape: dict = {}
    for A, B in cases:
        by_shape.setdefault((A.shape, B.shape), []).append((A, B))
    for group in by_shape.values():
        A = np.stack([a for a, _ in group])
        B = np.stack([b for _, b in group])
        got = bl.pbh_full_rank(A, B, "right", SCHUR_TOL)
        want = [is_stabilizable(a, b) for a, b in group]
        assert got.tolist() == want
        got = bl.pbh_full_rank(A, np.swapaxes(B, 1, 2), "below", SCHUR_TOL)
        assert got.tolist() == [is_detectable(b.T, a) for a, b in group]


def test_regulator_stack_equals_lstsq_and_marks_what_it_cannot_settle():
    rng = np.random.default_rng(4)
    exo = random_exosystem(4, 1, rng)
    models = [random_agent(3, 1, rng) for _ in range(6)]
    models[2] = replace(models[2], C=np.zeros((1, 3)))  # 0 = C X + F has no solution
    A, B, C = (np.stack([getattr(ag, k) for ag in models]) for k in "ABC")
    X, U, res, ok = bl.regulator_stack(A, B, C, exo.S, exo.F)
    assert ok.tolist() == [True, True, False, True, True, True]
    for g, ag in enumerate(models):
        if g == 2:
            with pytest.raises(DesignError, match="no solution"):
                solve_regulator(ag.A, ag.B, ag.C, exo.S, exo.F)
            continue
        ref = solve_regulator(ag.A, ag.B, ag.C, exo.S, exo.F)
        np.testing.assert_allclose(X[g], ref.X, rtol=0, atol=1e-10 * max(1, np.abs(ref.X).max()))
        np.testing.assert_allclose(U[g], ref.U, rtol=0, atol=1e-10 * max(1, np.abs(ref.U).max()))
        assert res[g] <= 1e-12 * max(1, np.abs(ref.U).max())
    # m != p: not square, left to the per-model least squares
    A2 = np.stack([np.eye(2) * 0.5] * 2)
    B2 = np.ones((2, 2, 2))
    C2 = np.ones((2, 1, 2))
    assert not bl.regulator_stack(A2, B2, C2, exo.S, exo.F)[3].any()


# --------------------------------------------------------------------------- sharing by content


def test_loaded_scenario_designs_bit_for_bit_like_the_generated_one():
    sc = random_scenario(N=120, depth=6, q=3, n_range=(1, 4), n_types=9, seed=5)
    loaded = loads_scenario(dump_scenario(sc))
    assert not any(a is b for a, b in zip(sc.agents, loaded.agents, strict=True))
    d1, d2 = design(sc), design(loaded)
    for a1, a2 in zip(d1.agents, d2.agents, strict=True):
        for f in ("X", "U", "K", "K_xi", "L"):
            x, y = getattr(a1, f), getattr(a2, f)
            assert x.shape == y.shape and x.tobytes() == y.tobytes(), f
        assert a1.rho_closed_loop == a2.rho_closed_loop
        assert a1.rho_observer == a2.rho_observer
        assert a1.regulator_residual == a2.regulator_residual
    assert (d1.beta, d1.rho) == (d2.beta, d2.rho)
    # one design object per distinct model content
    assert len({id(a) for a in d2.agents}) == 9
    types = {}
    for ag, ad in zip(loaded.agents, d2.agents, strict=True):
        types.setdefault(ag.A.tobytes() + ag.B.tobytes() + ag.C.tobytes(), set()).add(id(ad))
    assert all(len(v) == 1 for v in types.values())


def test_a_model_designs_the_same_bits_alone_and_in_a_fleet():
    rng = np.random.default_rng(8)
    exo = random_exosystem(2, 1, rng)
    fleet = [random_agent(3, 1, rng) for _ in range(40)]
    d_fleet = design(_chain(fleet, exo))
    for k in (0, 17, 39):
        d_alone = design(_chain([fleet[k]], exo))
        for f in ("K", "K_xi", "L", "X"):
            assert (
                getattr(d_alone.agent(1), f).tobytes() == getattr(d_fleet.agent(k + 1), f).tobytes()
            )


def test_distinct_models_match_the_per_model_design():
    """The whole path (stacks + fallback) against the per-model design on 300 distinct models."""
    from predsync.theory.design import _design_agent

    sc = random_scenario(N=300, depth=10, q=4, n_range=(1, 4), n_types=300, seed=2)
    d = design(sc)
    assert len({id(a) for a in d.agents}) == 300
    for i in range(1, 301, 7):
        ref = _design_agent(i, sc.agent(i), sc)
        for f in ("K", "L", "K_xi", "X", "U"):
            r, g = getattr(ref, f), getattr(d.agent(i), f)
            np.testing.assert_allclose(g, r, rtol=0, atol=1e-9 * max(1.0, np.abs(r).max()))


def test_the_first_failing_agent_is_named():
    good = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[1.0]]))
    bad2 = Agent(A=np.diag([2.0, 0.5]), B=np.array([[0.0], [1.0]]), C=np.array([[1.0, 0.0]]))
    bad1 = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[0.0]]))  # no (4)
    sc = _chain([good, good, bad2, good, bad1])
    with pytest.raises(DesignError, match=r"^agents\[3\]: \(A, B\) is not stabilizable"):
        design(sc)
    sc = _chain([good, bad1, bad2])
    with pytest.raises(DesignError, match=r"^agents\[2\]: the regulator equations"):
        design(sc)


# --------------------------------------------------------------------------- hardening


@pytest.mark.parametrize("beta", [0.0, 2 / 3])
def test_paper_example_refuses_beta_on_the_boundary(beta):
    """rho(S) rho(I - beta (H + D_0)) computes as 0.9999999999999999 there."""
    sc = paper_example().with_protocol(beta=beta)
    rho_S = np.abs(np.linalg.eigvals(sc.exosystem.S)).max()
    d = np.array([1.0, 2.0, 1.0, 3.0])
    assert rho_S * np.abs(1 - beta * d).max() < 1.0  # the plain test would pass
    with pytest.raises(DesignError) as err:
        design(sc)
    msg = str(err.value)
    assert msg.startswith("protocol.beta: expected rho(S) * rho(I - beta (H + D_0)) < 1 - 1e-09")
    assert msg.endswith("admissible range (0, 0.6667)") and "\n" not in msg
    assert LEMMA2_EPS == 1e-9
    # just inside the margin is accepted
    assert design(paper_example().with_protocol(beta=1e-6)).rho < 1 - LEMMA2_EPS


def test_format_interval_reads_like_a_person_writes():
    assert format_interval(-7.401e-17, 0.6666666666666666) == "(0, 0.6667)"
    assert format_interval(1e-9, 0.6666666663333) == "(0, 0.6667)"
    assert format_interval(0.2, 0.46666666) == "(0.2, 0.4667)"
    assert format_interval(-0.5, 1e-12) == "(-0.5, 0)"
    assert format_interval(1e-5, 2e-5) == "(1e-05, 2e-05)"  # small, but not against the width


def _paper_text(**subs) -> str:
    from pathlib import Path

    text = (Path(__file__).parents[1] / "scenarios" / "paper_example.toml").read_text()
    for key, value in subs.items():
        lines = [
            f"{key} = {value}" if ln.startswith(f"{key} = ") else ln for ln in text.splitlines()
        ]
        text = "\n".join(lines)
    return text


def test_nan_residual_does_not_pass_assumption_3():
    # a file refuses |F| > 1e12 at load (scenario-format.md#ranges); the design's own check
    # is for scenarios built in Python without the loader
    from predsync.core.errors import ScenarioError

    with pytest.raises(ScenarioError, match="exosystem.F: row 1, column 1: expected a number"):
        loads_scenario(_paper_text(F="[[1e308, -1e308]]"), source="f.toml")
    sc = paper_example()
    sc = replace(sc, exosystem=replace(sc.exosystem, F=np.array([[1e308, -1e308]])))
    with pytest.raises(DesignError) as err:
        design(sc)
    msg = str(err.value)
    assert msg.startswith("agents[1]: the regulator equations") and "nan" in msg
    assert "\n" not in msg


def test_non_finite_radius_is_a_failure():
    ag = Agent(
        A=np.array([[0.5]]), B=np.array([[10.0]]), C=np.array([[1.0]]), K=np.array([[1e308]])
    )
    with pytest.raises(DesignError, match=r"^agents\[1\]\.K: expected A \+ B K Schur, got .*nan"):
        design(_chain([ag]))


def test_gain_in_python_controls_sign_gets_a_hint():
    sc = paper_example()
    ag = sc.agent(3)
    K_pc, _, _ = control.dlqr(ag.A, ag.B, np.eye(3), np.eye(1))  # u = -K x
    bad = replace(sc, agents=(*sc.agents[:2], replace(ag, K=np.asarray(K_pc)), sc.agents[3]))
    with pytest.raises(DesignError) as err:
        design(bad)
    assert str(err.value).startswith("agents[3].K: expected A + B K Schur")
    assert "A - B K is Schur: python-control's dlqr/place return K for u = -K x, give -K" in str(
        err.value
    )
    # the observer: an L with A + L C Schur (the paper's text) gets the dual hint
    L = observer_gain(ag.C, ag.A)
    bad = replace(sc, agents=(*sc.agents[:2], replace(ag, L=-L), sc.agents[3]))
    with pytest.raises(DesignError, match=r"^agents\[3\]\.L: .*A \+ L C is Schur: give -L"):
        design(bad)
    # a gain that is wrong in both signs gets no hint
    wrong = replace(ag, K=np.array([[5.0, 5.0, 5.0]]))
    with pytest.raises(DesignError) as err:
        design(replace(sc, agents=(*sc.agents[:2], wrong, sc.agents[3])))
    if np.abs(np.linalg.eigvals(ag.A - ag.B @ wrong.K)).max() >= 1:
        assert "python-control" not in str(err.value)


def test_gain_design_failure_is_one_line_naming_the_agent():
    good = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[1.0]]))
    # stabilizable but not controllable: pole placement cannot place the stable mode
    ag = Agent(A=np.diag([0.5, 2.0]), B=np.array([[0.0], [1.0]]), C=np.array([[1.0, 1.0]]))
    with pytest.raises(DesignError) as err:
        design(_chain([good, ag], gain_method="place"))
    msg = str(err.value)
    assert msg.startswith("agents[2]: gain design failed (ValueError: ") and "\n" not in msg


def test_non_finite_model_through_the_api_is_refused():
    ag = Agent(A=np.array([[np.nan]]), B=np.array([[1.0]]), C=np.array([[1.0]]))
    with pytest.raises(DesignError, match=r"^agents\[1\]\.A: expected finite numbers"):
        design(_chain([ag]))


def test_design_does_not_import_python_control_until_a_model_needs_it():
    import subprocess
    import sys

    code = (
        "import sys, predsync; from predsync.scenario.generate import random_scenario; "
        "predsync.design(random_scenario(N=50, seed=1)); "
        "print(int('control' in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0"


def test_design_progress_is_the_engines_progress(monkeypatch):
    """``design(progress=True)`` reports through :class:`predsync.core.progress.Progress`:
    plain lines when stderr is not a terminal, nothing during the first two seconds."""
    from predsync.core.progress import Progress

    class Eager(Progress):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **{**kwargs, "delay": 0.0, "interval": 0.0})

    sc = random_scenario(N=50, seed=1)
    buf = io.StringIO()
    monkeypatch.setattr("sys.stderr", buf)
    design(sc, progress=True)  # the real Progress: a fast design prints nothing
    assert buf.getvalue() == ""
    monkeypatch.setattr("predsync.core.progress.Progress", Eager)
    design(sc, progress=False)
    assert buf.getvalue() == ""
    design(sc, progress=True)
    text = buf.getvalue()
    lines = text.splitlines()
    assert "\r" not in text and len(lines) >= 2
    assert all(ln.startswith("predsync: design: model ") for ln in lines[:-1])
    assert re.fullmatch(r"predsync: design: \d+ models in \d+ s", lines[-1])
    buf.truncate(0)
    buf.seek(0)
    simulate(sc, steps=5, engine="reference", progress=True)  # designs, and says so
    assert "predsync: design: model " in buf.getvalue()


# --------------------------------------------------------------------------- loading fleets fast

_entries = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**400), 10**400),
    st.booleans(),
    st.just("x"),
)


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(
        st.lists(st.lists(st.floats(), min_size=1, max_size=3), min_size=1, max_size=3),
        st.lists(st.lists(_entries, min_size=0, max_size=3), min_size=0, max_size=3),
        st.lists(_entries, max_size=3),
    ),
    st.sampled_from([None, 1e6]),
)
def test_fast_paths_of_the_checked_conversions_change_nothing(value, max_abs):
    """A list goes the fast path, the same entries as a tuple the entry-by-entry checks: same
    array or same message."""
    from predsync.core import validation as v

    def outcome(fn, x):
        try:
            return ("ok", fn(x, "f", max_abs=max_abs).tobytes())
        except Exception as exc:  # noqa: BLE001 - the message is what is compared
            return (type(exc).__name__, str(exc))

    for fn in (v.as_matrix, v.as_vector):
        assert outcome(fn, value) == outcome(fn, tuple(value))


class _Float(float):
    """A float subclass: skips the fast path of ``as_float``."""


class _Int(int):
    """An int subclass: skips the fast path of ``as_int``."""


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 10**30), st.booleans())
def test_fast_paths_of_float_and_int_conversions_change_nothing(x, k, positive):
    from predsync.core import validation as v

    def outcome(fn):
        try:
            return ("ok", fn())
        except Exception as exc:  # noqa: BLE001 - the message is what is compared
            return (type(exc).__name__, str(exc))

    a = outcome(lambda: v.as_float(x, "f", positive=positive))
    b = outcome(lambda: v.as_float(_Float(x), "f", positive=positive))
    assert a == b or (a[0] == b[0] == "ok" and np.isnan(a[1]) and np.isnan(b[1]))
    assert outcome(lambda: v.as_int(k, "f", minimum=1)) == outcome(
        lambda: v.as_int(_Int(k), "f", minimum=1)
    )


def test_design_refuses_regulator_systems_that_do_not_fit(monkeypatch):
    monkeypatch.setattr("predsync.core.limits.available_bytes", lambda: 1000)
    with pytest.raises(DesignError) as err:
        design(paper_example())
    msg = str(err.value)
    assert msg.startswith("agents[1]: the regulator equations (4), a 8 x 8 linear system, need")
    assert "more than the 1e+03 B available" in msg
