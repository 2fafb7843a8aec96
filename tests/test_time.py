"""Time, continuous-time models, per-agent references and the python-control way in.

Every result is checked against an independent computation: python-control's ``c2d`` and
``forced_response``, scipy's ``expm``, closed forms (a rotation, a scalar regulator), a
second formulation (shifted coordinates, the augmented LTI system of ``predsync.bench.peer``),
the other engine.
"""

from __future__ import annotations

import math
import subprocess
import sys

import control
import networkx as nx
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import predsync
from predsync.core.errors import PredsyncError, ScenarioError
from predsync.scenario.files import loads_scenario, scenario_diff
from predsync.scenario.timebase import delay_steps, discretize_exosystem, zoh
from predsync.simulation.intersample import intersample
from predsync.theory.wellposed import IllPosedWarning

# --------------------------------------------------------------------------- delays in seconds


def test_the_delay_rule_accepts_float_multiples():
    assert 0.3 / 0.1 == 2.9999999999999996  # the case users meet
    assert delay_steps(0.3, 0.1) == 3
    assert delay_steps(0.7, 0.1) == 7 and delay_steps(0.06, 0.01) == 6


@given(st.integers(1, 100_000), st.sampled_from([1e-3, 0.005, 0.01, 0.02, 0.1, 1 / 30, 0.25]))
def test_every_multiple_of_dt_is_its_number_of_steps(n, dt):
    assert delay_steps(n * dt, dt) == n  # whatever the rounding of n * dt
    assert delay_steps(n * dt, dt, rounding="ceil") == n


@given(st.floats(0.0011, 5.0), st.sampled_from([0.001, 0.01, 0.02, 0.05]))
def test_rounding_up_never_shortens_a_delay(d, dt):
    x = d / dt
    if abs(x - round(x)) <= 1e-9 * max(1.0, x):
        return
    up = delay_steps(d, dt, rounding="ceil")
    assert up * dt >= d and (up - 1) * dt < d  # the smallest whole number of periods >= d
    if x < 0.5:  # nearest would be no delay at all: refused, naming the edge
        with pytest.raises(ScenarioError, match="0 steps after rounding"):
            delay_steps(d, dt, rounding="nearest")
    else:
        near = delay_steps(d, dt, rounding="nearest")
        assert abs(near * dt - d) <= dt / 2 + 1e-12
    with pytest.raises(ScenarioError, match="not a whole number"):
        delay_steps(d, dt)


# --------------------------------------------------------------------------- discretization


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 2), st.integers(0, 2**31), st.floats(1e-3, 0.5))
def test_zoh_equals_python_control_c2d(n, m, seed, dt):
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    Ad, Bd = zoh(A, B, dt)
    ref = control.c2d(control.ss(A, B, np.eye(n), np.zeros((n, m))), dt, method="zoh")
    np.testing.assert_allclose(Ad, ref.A, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Bd, ref.B, rtol=1e-12, atol=1e-13)


def test_the_exosystem_rotation_in_closed_form():
    """dv/dt = [[0, w], [-w, 0]] v turns by w dt per step: v(k) = R(k w dt) v(0)."""
    w, dt, K = 0.7, 0.05, 200
    text = _lag_scenario(f"S = [[0.0, {w}], [-{w}, 0.0]]", dt=dt, steps=K)
    res = predsync.simulate(loads_scenario(text))
    t = np.arange(K + 1) * dt
    expected = np.stack([np.cos(w * t), -np.sin(w * t)], axis=1)  # v(0) = [1, 0]
    np.testing.assert_allclose(res.v, expected, atol=1e-12)
    assert res.scenario.exosystem.S_c is not None
    np.testing.assert_allclose(
        res.scenario.exosystem.S, scipy.linalg.expm(res.scenario.exosystem.S_c * dt)
    )


def test_a_continuous_exosystem_must_stay_marginally_stable():
    with pytest.raises(ScenarioError, match=r"rho\(expm\(S dt\)\) = 1.001"):
        discretize_exosystem([[0.1]], 0.01)
    # a double integrator (a ramp) is marginal: rho(expm(S dt)) = 1 exactly
    assert np.max(np.abs(np.linalg.eigvals(discretize_exosystem([[0, 1], [0, 0]], 0.1)))) == 1.0


def _lag_scenario(S: str = "S = [[0.0, 1.0], [-1.0, 0.0]]", dt: float = 0.1, steps: int = 60,
                  extra: str = "") -> str:  # fmt: skip
    return (
        f"dt = {dt}\nsteps = {steps}\n[exosystem]\ncontinuous = true\n{S}\nF = [[-1.0, 0.0]]\n"
        "v0 = [1.0, 0.0]\n[[agents]]\ncontinuous = true\nA = [[0.0, 1.0], [0.0, -2.0]]\n"
        f"B = [[0.0], [2.0]]\nC = [[1.0, 0.0]]\n{extra}[[agents]]\nA = [[0.5]]\nB = [[1.0]]\n"
        "C = [[1.0]]\n[[edges]]\nfrom = 0\nto = 1\ndelay_s = 0.3\n[[edges]]\nfrom = 1\nto = 2\n"
        'delay_s = 0.25\nrounding = "ceil"\n'
    )


def test_a_continuous_scenario_round_trips_through_toml():
    sc = loads_scenario(_lag_scenario(extra="F = [[-1.0, 0.5]]\n"))
    assert sc.dt == 0.1 and sc.delays() == {(0, 1): 3, (1, 2): 3}
    assert sc.agent(1).continuous and not sc.agent(2).continuous
    back = loads_scenario(sc.to_toml())
    assert scenario_diff(back, sc) == []
    np.testing.assert_array_equal(back.agent(1).A, sc.agent(1).A)


# --------------------------------------------------------------------------- between the samples


def _vehicle_scenario(steps: int = 150):
    from predsync.platoon.model import PlatoonSpec, platoon_scenario

    spec = PlatoonSpec(duration=steps * 0.01)
    return platoon_scenario(spec), spec


def test_intersample_equals_python_control_forced_response():
    """One vehicle: python-control's continuous simulation under the run's held inputs."""
    sc, _ = _vehicle_scenario()
    M = 8
    res = predsync.simulate(sc, method="exact", intersample=M)
    car = 5  # the slowest: lag 0.6 s, 2.5 t
    ag = sc.agent(car)
    sys_c = control.ss(ag.A_c, ag.B_c, ag.C, [[0.0]])
    dt = sc.dt
    x = res.x[car - 1][0].copy()
    mine = res.intersample.x[car - 1]
    worst = 0.0
    for k in range(res.steps):
        T = np.linspace(0.0, dt, M + 1)
        U = np.full((1, M + 1), res.u[car - 1][k, 0])  # held: linear interpolation is exact
        r = control.forced_response(sys_c, T, U, X0=x, return_x=True)
        X = np.asarray(r.states).T
        worst = max(worst, float(np.abs(X - mine[k * M : (k + 1) * M + 1]).max()))
        x = X[-1]
    scale = float(np.abs(mine).max())
    assert worst <= 1e-12 * scale, (worst, scale)
    # and the samples of python-control's own trajectory are the engine's x(k)
    assert res.intersample.sample_mismatch < 1e-13


def test_intersample_grids_nest_and_meet_the_samples():
    sc = loads_scenario(_lag_scenario())
    one = predsync.simulate(sc, intersample=1).intersample
    two = predsync.simulate(sc, intersample=2).intersample
    six = predsync.simulate(sc, intersample=6).intersample
    res = predsync.simulate(sc)
    np.testing.assert_allclose(one.e[:, 0], res.e[:, 0], atol=1e-14)
    np.testing.assert_allclose(six.x[0][::3], two.x[0], atol=1e-13)  # t = j dt / 2
    assert np.isnan(six.e[1, 1]).all() and not np.isnan(six.e[::6, 1]).any()  # discrete agent
    # the exosystem between the samples is expm(S_c t) v(0): a rotation
    t = six.time
    np.testing.assert_allclose(six.v, np.stack([np.cos(t), -np.sin(t)], axis=1), atol=1e-12)


def test_intersample_needs_dt_a_continuous_agent_and_states():
    from predsync.scenario.builtin import paper_example

    with pytest.raises(PredsyncError, match="intersample: expected a scenario with a sampling"):
        predsync.simulate(paper_example(steps=5), intersample=4)
    sc = loads_scenario(_lag_scenario())
    with pytest.raises(PredsyncError, match="needs the states recorded"):
        predsync.simulate(sc, intersample=4, record="outputs")
    with pytest.raises(PredsyncError, match="1..10,000"):
        predsync.simulate(sc, intersample=0)
    with pytest.raises(PredsyncError, match="no sampling period"):
        intersample(predsync.simulate(paper_example(steps=5)), 2)


# --------------------------------------------------------------------------- per-agent references


def test_per_agent_references_closed_form():
    """x+ = x + u tracking e = x + F_i v with v constant: the regulator gives X_i = -F_i."""
    ag = {"A": [[1.0]], "B": [[1.0]], "C": [[1.0]]}
    sc = predsync.scenario_from_arrays(
        [[1.0]], [[-1.0]], [1.0], [ag, dict(ag, F=[[-3.0]]), dict(ag, F=[[2.0]])],
        [(0, 1, 2), (1, 2, 3), (0, 3, 1)], steps=400,
    )  # fmt: skip
    d = predsync.design(sc)
    for i, Fi in ((1, -1.0), (2, -3.0), (3, 2.0)):
        assert d.agent(i).X[0, 0] == pytest.approx(-Fi, abs=1e-12)  # 0 = C X + F_i
        assert d.agent(i).U[0, 0] == pytest.approx(0.0, abs=1e-12)  # X S = A X + B U
    for engine in ("batched", "reference"):
        res = predsync.simulate(sc, engine=engine)
        np.testing.assert_allclose([x[-1, 0] for x in res.x], [1.0, 3.0, -2.0], atol=1e-9)
        # e recomputed here from the recorded states: e_i = C_i x_i + F_i v
        for i, Fi in ((1, -1.0), (2, -3.0), (3, 2.0)):
            np.testing.assert_allclose(res.e[:, i - 1, 0], res.x[i - 1][:, 0] + Fi * res.v[:, 0])


@settings(max_examples=12, deadline=None)
@given(st.integers(2, 9), st.integers(0, 2**31), st.sampled_from(["exact", "propagated"]))
def test_per_agent_references_on_random_networks(N, seed, method):
    """Random DAGs, models and F_i: both engines agree, and e_i = C_i x_i + F_i v, recomputed
    here from the recorded states, holds for every agent at every step."""
    from dataclasses import replace

    from predsync.scenario.generate import random_scenario

    sc = random_scenario(N, seed=seed, steps=40, q=2, p=1)
    rng = np.random.default_rng(seed)
    own = [replace(a, F=rng.normal(size=(1, 2))) if rng.random() < 0.6 else a for a in sc.agents]
    sc = predsync.validate(replace(sc, agents=tuple(own)))
    d = predsync.design(sc)
    a = predsync.simulate(sc, method=method, engine="batched", design=d)
    b = predsync.simulate(sc, method=method, engine="reference", design=d)
    np.testing.assert_allclose(a.e, b.e, rtol=1e-10, atol=1e-10)
    for i in range(1, N + 1):
        ag, Fi = sc.agent(i), sc.reference_map(i)
        np.testing.assert_allclose(a.e[:, i - 1], a.x[i - 1] @ ag.C.T + a.v @ Fi.T, atol=1e-12)
        np.testing.assert_allclose(ag.C @ d.agent(i).X + Fi, 0.0, atol=1e-8)  # 0 = C X + F_i


def test_a_reference_map_enters_by_superposition():
    """The closed loop is linear in F_i: with and without the platoon's F_i the observers are
    the same, and dx = x_F - x_plain obeys dx+ = (A + B K) dx + B (dU - K dX) xi, with
    (dX, dU) the difference of the regulator solutions (checked here: X S = A X + B U,
    0 = C X + F_i) -- a second formulation of the run, from the recorded xi alone."""
    from dataclasses import replace

    sc, _ = _vehicle_scenario(120)
    plain = predsync.validate(replace(sc, agents=tuple(replace(a, F=None) for a in sc.agents)))
    da, db = predsync.design(sc), predsync.design(plain)
    a = predsync.simulate(sc, method="exact", design=da)
    b = predsync.simulate(plain, method="exact", design=db)
    np.testing.assert_array_equal(a.xi, b.xi)  # the observers do not see F_i
    S = sc.exosystem.S
    for i in range(1, sc.N + 1):
        ag = sc.agent(i)
        for d, F in ((da.agent(i), sc.reference_map(i)), (db.agent(i), sc.exosystem.F)):
            np.testing.assert_allclose(d.X @ S, ag.A @ d.X + ag.B @ d.U, atol=1e-9)
            np.testing.assert_allclose(ag.C @ d.X + F, 0.0, atol=1e-9)
        K = da.agent(i).K
        dX, dU = da.agent(i).X - db.agent(i).X, da.agent(i).U - db.agent(i).U
        dx = np.zeros(ag.n)
        for k in range(sc.steps + 1):
            np.testing.assert_allclose(a.x[i - 1][k] - b.x[i - 1][k], dx, atol=1e-9)
            dx = (ag.A + ag.B @ K) @ dx + ag.B @ (dU - K @ dX) @ a.xi[k, i - 1]


def test_per_agent_references_in_the_augmented_lti_system():
    """predsync.bench.peer's closed loop as one LTI system uses F_i: same e as the engine."""
    from predsync.bench.peer import augmented_system

    sc, _ = _vehicle_scenario(80)
    d = predsync.design(sc)
    aug = augmented_system(sc, d, "exact", "state")
    res = predsync.simulate(sc, method="exact", design=d)
    z = aug.z0.copy()
    for k in range(sc.steps + 1):
        e = aug.C @ z
        np.testing.assert_allclose(e[-sc.N * sc.p :], res.e[k].ravel(), atol=1e-9)
        z = aug.A @ z


# ----------------------------------------------------------------- python-control / networkx


def _car(lag=0.3, mass=1.5, name=None):
    from predsync.platoon.model import vehicle

    return vehicle(lag, mass, name)


EXO = ([[0.0]], [[-1.0]])


def test_from_control_labels_attributes_seconds_and_weights():
    G = nx.DiGraph()
    G.add_edge("lead", "a", latency=0.05, colour="red", w=2.0)
    G.add_edge("lead", "b", latency=0.07)
    G.add_edge("a", "b", latency=0.1, w=0.5)
    sc = predsync.from_control(
        {"a": _car(), "b": _car(0.5, 2.0)}, G, exosystem=EXO, v0=[1.0], leader="lead",
        delay="latency", delay_unit="s", weight="w", dt=0.01,
    )  # fmt: skip
    assert sc.delays() == {(0, 1): 5, (0, 2): 7, (1, 2): 10}
    assert sc.weights() == {(0, 1): 2.0, (0, 2): 1.0, (1, 2): 0.5}
    assert [ag.name for ag in sc.agents] == ["a", "b"] and sc.agent(2).continuous
    with pytest.warns(IllPosedWarning, match=r"the regulator equations \(4\) are ill-conditioned"):
        ds = predsync.simulate(sc.with_steps(20)).to_dataset()
    assert list(ds.agent.values) == ["a", "b"] and ds.time.attrs["units"] == "s"
    assert float(ds.time[-1]) == pytest.approx(0.2)
    assert ds.e.sel(agent="b").shape == (21, 1)


def test_from_control_matches_systems_by_name_and_by_position():
    G = nx.DiGraph([("L", "x", {"delay": 2}), ("x", "y", {"delay": 3})])
    sc = predsync.from_control([_car(name="y"), _car(0.2, name="x")], G, exosystem=EXO,
                               v0=[1.0], leader="L", dt=0.01)  # fmt: skip
    assert [a.name for a in sc.agents] == ["y", "x"] and sc.delays() == {(0, 2): 2, (2, 1): 3}
    H = nx.DiGraph([(0, 2, {"delay": 2}), (0, 1, {"delay": 4})])  # insertion order differs
    sc = predsync.from_control([_car(), _car()], H, exosystem=EXO, v0=[1.0], dt=0.01)
    assert sc.delays() == {(0, 1): 4, (0, 2): 2} and sc.agent(1).name is None


def test_from_control_gain_convention():
    sys_d = control.ss([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]], [[0.0]], 0.1)
    K, _, _ = control.dlqr(sys_d, np.eye(2), np.eye(1))  # u = -K x
    G = [(0, 1, 2)]
    with pytest.raises(PredsyncError, match="A - B K is Schur.*gain_convention='control'"):
        predsync.design(predsync.from_control([sys_d], G, exosystem=EXO, v0=[1.0],
                                              options=[{"K": K}]))  # fmt: skip
    sc = predsync.from_control([sys_d], G, exosystem=EXO, v0=[1.0], options=[{"K": K}],
                               gain_convention="control")  # fmt: skip
    np.testing.assert_array_equal(sc.agent(1).K, -K)
    assert predsync.design(sc).agent(1).rho_closed_loop < 1


def test_the_older_constructors_go_through_from_control():
    sys1 = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    G = nx.DiGraph()
    G.add_edge(0, 1, delay=3, note="x")
    new = predsync.scenario_from_statespace([sys1], G, S=[[1.0]], F=[[-1.0]], v0=[1.0])
    old = predsync.scenario_from_statespace([[1.0]], [[-1.0]], [1.0], [sys1], [(0, 1, 3)])
    assert scenario_diff(new, old) == []
    H = nx.DiGraph([("exo", "p", {"delay": 2, "kind": "radio"})])
    sc = predsync.scenario_from_digraph([[1.0]], [[-1.0]], [1.0], {"p": {"A": [[0.5]],
                                        "B": [[1.0]], "C": [[1.0]]}}, H, leader="exo")  # fmt: skip
    assert sc.agent(1).name == "p" and sc.delays() == {(0, 1): 2}
    net = predsync.analyze_network(sc)
    assert net.T == predsync.analyze_network(sc.delays(), sc.q, sc.N).T


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        (dict(agents={"L": "sys"}), "agents: the label 'L' is the leader (leader='L'"),
        (dict(agents={1: "sys", "1": "sys"}), "agents: the labels 1 and '1' both read '1'"),
        (dict(leader="boss"), "leader: 'boss' is not a node of the graph"),
        (dict(agents=[None, None]), "agents: the graph's agent nodes are labelled"),
        (dict(dt=0.02), "agents[1] (a): dt = 0.1 s differs from dt = 0.02 s of the dt argument"),
        (dict(mixed=True), "agents[2] (b): dt = 0.05 s differs from dt = 0.1 s of agents[1] (a)"),
        (dict(cont=True), "needs a sampling period: pass dt="),
        (dict(delay_unit="s", unspecified=True), "graph[L -> a].delay_s: a delay in seconds needs"),
        (dict(delay_unit="ms"), 'delay_unit: expected "steps" or "s"'),
        (dict(gain_convention="matlab"), 'gain_convention: expected "predsync" or "control"'),
        (dict(into_leader=True), "graph: edge a -> L goes into the leader 'L'"),
        (dict(stranger=True), "graph: node 'z' (edge z -> a) is neither the leader"),
    ],
)
def test_from_control_bad_input_is_one_line(kwargs, needle):
    a = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.1)
    b = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.05 if kwargs.pop("mixed", False) else 0.1)
    if kwargs.pop("cont", False):
        a = b = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    if kwargs.pop("unspecified", False):  # discrete, period unspecified (dt = True)
        a = b = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    G = nx.DiGraph([("L", "a", {"delay": 2}), ("a", "b", {"delay": 1})])
    if kwargs.pop("into_leader", False):
        G.add_edge("a", "L", delay=1)
    if kwargs.pop("stranger", False):
        G.add_edge("z", "a", delay=1)
    agents = kwargs.pop("agents", {"a": a, "b": b})
    if isinstance(agents, dict) and "sys" in agents.values():
        agents = {k: a for k in agents}
    args = dict(exosystem=EXO, v0=[1.0], leader="L") | kwargs
    with pytest.raises(ScenarioError) as exc:
        predsync.from_control(agents, G, **args)
    msg = str(exc.value)
    assert "\n" not in msg and needle in msg, msg


# --------------------------------------------------------------------------- results


def test_the_dataset_is_compact_whatever_n():
    from predsync.scenario.generate import random_scenario

    sc = random_scenario(300, depth=4, seed=3, steps=20)
    res = predsync.simulate(sc, method="exact")
    ds = res.to_dataset()
    assert len(ds.data_vars) <= 15  # one variable per quantity, not per agent or edge
    assert ds.x.dims == ("k", "agent", "state") and ds.u.dims == ("k", "agent", "input")
    n = np.array([a.n for a in sc.agents])
    assert (ds.state_mask.sum("state").values == n).all()
    for i in (1, 150, 300):  # padding is nan exactly where the mask is false
        np.testing.assert_array_equal(ds.x.sel(agent=i).values[:, : n[i - 1]], res.x[i - 1])
        assert np.isnan(ds.x.sel(agent=i).values[:, n[i - 1] :]).all()
    assert len(repr(res)) < 400 and "ISE" in repr(res)
    html = res._repr_html_()
    assert html.startswith("<div") and len(html) < 3000


def test_netcdf_with_names_masks_and_seconds(tmp_path):
    xr = pytest.importorskip("xarray")
    text = _lag_scenario().replace("[[agents]]\ncontinuous", '[[agents]]\nname = "lag"\ncontinuous')
    text = text.replace("[[agents]]\nA = [[0.5]]", '[[agents]]\nname = "fast"\nA = [[0.5]]')
    sc = loads_scenario(text)
    res = predsync.simulate(sc, intersample=5)
    path = res.to_netcdf(tmp_path / "r.nc")
    with xr.open_dataset(path) as ds:
        assert list(ds.agent.values) == ["lag", "fast"]
        assert ds.state_mask.dtype == bool and ds.state_mask.values.tolist() == [
            [True, True],
            [True, False],
        ]
        assert ds.time.attrs["units"] == "s" and ds.attrs["dt"] == 0.1
        np.testing.assert_allclose(ds.time.values, np.arange(61) * 0.1)
        np.testing.assert_array_equal(ds.e_fine.values, res.intersample.e)
        assert ds.delay_s.values.tolist() == [0.30000000000000004, 0.30000000000000004]


def test_compare_is_one_dataset_with_an_observer_dimension():
    from predsync.scenario.builtin import paper_example

    sc = paper_example(steps=60)
    ds = predsync.compare(sc)
    assert list(ds.observer.values) == ["delay-free", "uncompensated", "exact", "propagated"]
    for m in ("exact", "propagated"):
        one = predsync.simulate(sc, method=m)
        np.testing.assert_array_equal(ds.e.sel(observer=m).values, one.e)
        assert float(ds.ise.sel(observer=m)) == one.metrics()["ise"]
    assert np.isnan(ds.prediction.sel(observer="uncompensated")).all()


def test_run_method_all_prints_the_four_rows(tmp_path):
    out = tmp_path / "all.nc"
    proc = subprocess.run(
        [sys.executable, "-m", "predsync", "run", "paper-example", "--method", "all", "--steps",
         "100", "--out", str(out)], capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = [ln.split() for ln in proc.stdout.splitlines()[3:7]]
    assert [r[0] for r in rows] == ["delay-free", "uncompensated", "exact", "propagated"]
    from predsync.scenario.builtin import paper_example

    ise = predsync.simulate(paper_example(steps=100), method="exact").metrics()["ise"]
    assert float(rows[2][1]) == pytest.approx(ise, rel=1e-3)
    import xarray as xr

    with xr.open_dataset(out) as ds:
        assert ds.sizes["observer"] == 4 and out.with_suffix(".csv").exists()


def test_cli_intersample_and_analyze_say_discretized(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(_lag_scenario())
    run = subprocess.run([sys.executable, "-m", "predsync", "run", str(f), "--intersample", "4"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert (
        "(dt = 0.1 s, 6 s)" in run.stdout and "between samples      M = 4 sub-steps" in run.stdout
    )
    an = subprocess.run([sys.executable, "-m", "predsync", "analyze", str(f)],
                        capture_output=True, text=True, timeout=120)  # fmt: skip
    assert an.returncode == 0, an.stderr
    assert "agent 1: given in continuous time, discretized by zero-order hold" in an.stdout
    assert "every check and design below runs on the discretized models" in an.stdout
    A = zoh([[0.0, 1.0], [0.0, -2.0]], [[0.0], [2.0]], 0.1)[0]
    assert f"A   = [[1.0000, {A[0, 1]:.4f}], [0, {A[1, 1]:.4f}]]" in an.stdout


# --------------------------------------------------------------------------- the platoon


def test_the_platoon_file_is_the_python_control_scenario():
    from pathlib import Path

    from predsync.platoon.model import platoon_scenario, platoon_toml

    path = Path(__file__).resolve().parents[1] / "scenarios" / "platoon.toml"
    # the gains come from control.place: equal up to the last bits of another machine's LAPACK
    assert scenario_diff(predsync.load_scenario(path), platoon_scenario(), atol=1e-12) == []
    strip = lambda t: [ln for ln in t.splitlines() if not ln.startswith("K = ")]  # noqa: E731
    assert strip(path.read_text()) == strip(platoon_toml())


def test_the_platoon_physics():
    """Gaps, speeds and references from the states; spacing error = e_{i-1} - e_i."""
    from predsync.platoon.model import metrics, motion

    sc, spec = _vehicle_scenario(600)
    res = predsync.simulate(sc, method="exact")
    mo = motion(res, spec)
    e = res.e[:, :, 0]
    # the gap error of car i is the difference of the regulated outputs (leader: e_0 = 0)
    np.testing.assert_allclose(mo["spacing_error"][:, 0], -e[:, 0], atol=1e-9)
    np.testing.assert_allclose(mo["spacing_error"][:, 1:], e[:, :-1] - e[:, 1:], atol=1e-9)
    # at t = 0 in formation at 8 m, cruising at 25 m/s
    np.testing.assert_allclose(mo["gap"][0], spec.gap)
    np.testing.assert_allclose(mo["speed"][0], spec.cruise_speed)
    # the leader's speed is the exosystem's: V + A (cos w1 t - cos w2 t)
    w1, w2, _ = spec.omegas()
    t = res.time
    lead = spec.cruise_speed + spec.speed_amplitude * (np.cos(w1 * t) - np.cos(w2 * t))
    np.testing.assert_allclose(mo["speed"][:, 0], lead, atol=1e-9)
    m = metrics(res, spec)
    assert m["smallest_gap"] > 7.9 and m["max_peak_spacing_error"] < 0.05
    assert m["string_ratio"] == pytest.approx(max(np.array(m["peak_spacing_error"][1:])
                                                  / m["peak_spacing_error"][:-1]))  # fmt: skip


@pytest.mark.slow
def test_reproduce_platoon(tmp_path):
    """The whole study as users run it, ideal and under every shipped V2V network (about a
    minute; tests/test_platoon_network.py checks a short one in the fast suite)."""
    from predsync.cli import main

    assert main(["reproduce", "platoon", "--out", str(tmp_path), "--quiet"]) == 0
    import json

    s = json.loads((tmp_path / "platoon_summary.json").read_text())
    by = {r["method"]: r for r in s["metrics"]}
    assert by["exact"]["max_peak_spacing_error"] < by["uncompensated"]["max_peak_spacing_error"] / 5
    assert all(r["smallest_gap"] > 7.9 for r in s["metrics"])
    assert s["crosscheck"]["forced_response_relative"] < 1e-12
    page = (tmp_path / "platoon.html").read_text()
    for name in ("platoon_motion.png", "platoon_string.png", "platoon_intersample.png"):
        assert name in page and (tmp_path / name).stat().st_size > 10_000
    assert "Under jitter and loss" in page and math.isfinite(s["T_max_s"])
    # under every shipped network: no collision; within the bound where the design covers it
    for net in s["networks"]:
        assert all(r["smallest_gap"] > 7.9 for r in net["rows"]), net["key"]
        exact = next(r for r in net["rows"] if r["method"] == "exact")
        assert exact["exact_from"] <= exact["T_max"]
        # within on the shipped realizations: the illustrative V2V ones and the measured DDS
        # ones (a freshest receiver holds a newer message within the bound, docs/platoon.md)
        assert exact["within_bound"] == (net["key"] in ("v2v10", "v2v20", "dds10", "dds20"))
        assert (exact["fill_steps"] == 0) == exact["within_bound"]


def test_the_readme_platoon_runs_and_is_the_shipped_scenario():
    """The few lines of python-control + networkx in the README build scenarios/platoon.toml."""
    from pathlib import Path

    from predsync.platoon.model import platoon_scenario

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    marker = "test_the_readme_platoon_runs_and_is_the_shipped_scenario runs this block"
    block = text.split(marker)[1]
    code = block.split("```python\n", 1)[1].split("```", 1)[0]
    env: dict = {}
    exec(compile(code, "README.md", "exec"), env)
    assert scenario_diff(env["sc"], platoon_scenario()) == []
    ds = env["ds"]
    assert ds.sizes["observer"] == 4 and ds.time.attrs["units"] == "s"
    assert list(ds.agent.values) == [f"car{i}" for i in range(1, 9)]
    err = float(abs(ds.e.sel(observer="exact", agent="car8").sel(time=1.0)).item())
    assert err < float(abs(ds.e.sel(observer="uncompensated", agent="car8").sel(time=1.0)).item())
