"""Plants that are not the model: saturation, input disturbance, measurement noise, mismatch.

Every run is checked against a hand-written closed loop that draws the sequences by the
documented rule on its own (PCG64 of ``(seed, i, stream)``), against the other engine (to
1e-10), and the observers ``xi`` against the run without plant effects (bit for bit: the
predictor's exactness concerns the observers, not the plants).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import predsync
from predsync.core.errors import PredsyncError, ScenarioError
from predsync.live.plant import LinearPlant
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Channel, Network
from predsync.scenario.files import loads_scenario, scenario_diff
from predsync.scenario.specs import PlantSpec
from predsync.scenario.timebase import zoh
from predsync.simulation.prepared import prepare

ROOT = Path(__file__).resolve().parents[1]


def _with_plants(sc, plants: dict[int, PlantSpec]):
    ags = list(sc.agents)
    for i, spec in plants.items():
        ags[i - 1] = replace(ags[i - 1], plant=spec)
    return predsync.validate(replace(sc, agents=tuple(ags)))


def _draw(seed: int, i: int, stream: int, shape) -> np.ndarray:
    """The documented draw, written out: PCG64 of SeedSequence([seed, i, stream])."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, i, stream])))
    return rng.standard_normal(shape)


def _true_model(ag, spec: PlantSpec, dt):
    """The plant's discrete model by the documented rule, discretized by python-control."""
    import control

    cont = ag.A_c is not None
    A0, B0 = (ag.A_c, ag.B_c) if cont else (ag.A, ag.B)
    if spec.perturbation:
        rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence([spec.seed or 0, ag_index(ag), 0]))
        )
        A1 = A0 * (1 + rng.uniform(-spec.perturbation, spec.perturbation, A0.shape))
        B1 = B0 * (1 + rng.uniform(-spec.perturbation, spec.perturbation, B0.shape))
    else:
        A1 = A0 if spec.A is None else np.asarray(spec.A)
        B1 = B0 if spec.B is None else np.asarray(spec.B)
    if not cont:
        return A1, B1
    d = control.c2d(control.ss(A1, B1, ag.C, 0), dt, "zoh")
    return np.asarray(d.A), np.asarray(d.B)


_INDEX: dict[int, int] = {}


def ag_index(ag) -> int:
    return _INDEX[id(ag)]


def _hand_loop(sc, res, controller: str):
    """The plants driven by the recorded observers xi (which no plant enters) and each agent's
    gains, with the sequences drawn here: x(k+1) = A_p x + B_p (clip(u) + w(k))."""
    K = res.steps
    out = []
    for i, ag in enumerate(sc.agents, 1):
        _INDEX[id(ag)] = i
        ad = res.design.agent(i)
        spec = ag.plant or PlantSpec()
        seed = spec.seed or 0
        A_p, B_p = _true_model(ag, spec, sc.dt)
        w = np.zeros((K + 1, ag.m))
        if spec.disturbance is not None:
            w += _draw(seed, i, 1, (K + 1, ag.m)) * spec.disturbance
        if spec.disturbance_bias is not None:
            w += spec.disturbance_bias
        dim = ag.n if controller == "state" else ag.p
        noise = np.zeros((K + 1, dim))
        if spec.noise is not None:
            noise = _draw(seed, i, 2, (K + 1, dim)) * np.asarray(spec.noise)
        x = np.zeros(ag.n) if ag.x0 is None else np.asarray(ag.x0, float)
        xh = np.zeros(ag.n)
        xs = np.empty((K + 1, ag.n))
        for k in range(K + 1):
            xs[k] = x
            xi = res.xi[k, i - 1]
            if controller == "state":
                u = ad.K @ (x + noise[k]) + ad.K_xi @ xi
            else:
                u = ad.K @ xh + ad.K_xi @ xi
                xh = ag.A @ xh + ag.B @ u + ad.L @ (ag.C @ x + noise[k] - ag.C @ xh)
            ua = u if spec.u_max is None else np.clip(u, -spec.u_max, spec.u_max)
            x = A_p @ x + B_p @ (ua + w[k])
        out.append(xs)
    return out


#: the quadrotors of scenarios/quadrotors.toml: a saturation (q3), a 10 % model error (q4),
#: an input disturbance with a noisy sensor (q5), over a network with jitter and loss; here
#: also a given plant model (q6) and a constant disturbance (q1)
QUADS = ROOT / "scenarios" / "quadrotors.toml"


def _quads(steps: int = 150):
    sc = predsync.load_scenario(QUADS).with_steps(steps)
    q6 = sc.agent(6)
    A6 = np.asarray(q6.A_c).copy()
    A6[2, 2] *= 1.2  # a slower actuator than the model's
    return _with_plants(
        sc,
        {
            1: PlantSpec(disturbance_bias=0.3),
            3: PlantSpec(u_max=1.0, noise=0.01, seed=2),
            6: PlantSpec(A=A6),
        },
    )


@pytest.mark.parametrize("controller", ["state", "output"])
@pytest.mark.parametrize("method", ["exact", "propagated"])
def test_both_engines_equal_a_hand_written_loop(controller, method):
    sc = _quads()
    res = {
        e: predsync.simulate(sc, method=method, controller=controller, engine=e)
        for e in ("batched", "reference")
    }
    hand = _hand_loop(sc, res["batched"], controller)
    for i in range(sc.N):
        for e in res.values():
            np.testing.assert_allclose(e.x[i], hand[i], rtol=0, atol=1e-9)
    b, r = res["batched"], res["reference"]
    for i in range(sc.N):
        np.testing.assert_allclose(b.x[i], r.x[i], rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.e, r.e, rtol=0, atol=1e-10)
    for ua, ub in zip(b.u_applied, r.u_applied, strict=True):
        np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-10)
    assert np.abs(b.u[2]).max() > 1.0 == pytest.approx(np.abs(b.u_applied[2]).max())  # active
    # the observers never see a plant: bit for bit those of the run without them
    plain_sc = replace(sc, agents=tuple(replace(a, plant=None) for a in sc.agents))
    plain = predsync.simulate(plain_sc, method=method, controller=controller)
    np.testing.assert_array_equal(b.xi, plain.xi)
    if method == "exact":
        assert b.exactness() == plain.exactness() and b.certificate() == plain.certificate()


def test_each_effect_changes_the_result_as_documented():
    q = predsync.load_scenario(QUADS)  # 600 steps: the plain run settles to 1e-10
    base = replace(q, network=None, agents=tuple(replace(a, plant=None) for a in q.agents))
    plain = predsync.simulate(base)
    peak = float(np.abs(plain.u[2]).max())
    # saturation: the plant receives at most u_max; below the peak the run differs
    sat = predsync.simulate(_with_plants(base, {3: PlantSpec(u_max=1.0)}))
    assert peak > 1.0 and np.abs(sat.u_applied[2]).max() == pytest.approx(1.0)
    assert not np.allclose(sat.e[:, 2], plain.e[:, 2])
    np.testing.assert_array_equal(sat.u_applied[2], np.clip(sat.u[2], -1.0, 1.0))
    assert all(
        np.array_equal(ua, u)
        for i, (ua, u) in enumerate(zip(sat.u_applied, sat.u, strict=True))
        if i != 2
    )
    # a constant input disturbance: the paper's controller has no integral action, so the
    # error stays (the regulator equations hold for the model, not for the disturbed plant)
    bias = predsync.simulate(_with_plants(base, {1: PlantSpec(disturbance_bias=0.3)}))
    assert plain.metrics()["final_abs_e"] < 1e-9 < 1e-3 < bias.metrics()["final_abs_e"]
    # white noise: the error does not settle below the noise; the same seed, the same run
    noisy = _with_plants(base, {2: PlantSpec(noise=0.01, seed=7)})
    r1, r2 = predsync.simulate(noisy), predsync.simulate(noisy)
    np.testing.assert_array_equal(r1.e, r2.e)
    assert r1.metrics()["final_abs_e"] > 1e-4
    other = predsync.simulate(_with_plants(base, {2: PlantSpec(noise=0.01, seed=8)}))
    assert not np.array_equal(other.e, r1.e)
    # a model error: e does not vanish either (the ramp of the leader is tracked with an offset)
    mis = predsync.simulate(_with_plants(base, {4: PlantSpec(perturbation=0.1, seed=4)}))
    assert mis.metrics()["final_abs_e"] > 1e-3 and mis.u_applied is None
    # and the observers are the same in every run
    for r in (sat, bias, r1, mis):
        np.testing.assert_array_equal(r.xi, plain.xi)


def test_a_perturbation_is_seeded_relative_entry_by_entry():
    sc = _with_plants(paper_example(steps=5), {2: PlantSpec(perturbation=0.1, seed=5)})
    run = prepare(sc)
    A_p, B_p, _, _ = run.plants.models[1]
    ag = sc.agent(2)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([5, 2, 0])))
    dA = rng.uniform(-0.1, 0.1, ag.A.shape)
    np.testing.assert_array_equal(A_p, ag.A * (1 + dA))
    ratio = np.divide(A_p, ag.A, out=np.ones_like(A_p), where=ag.A != 0)
    assert np.all(np.abs(ratio - 1) <= 0.1) and np.array_equal(A_p == 0, ag.A == 0)
    assert run.plants.models[0][0] is sc.agent(1).A  # the others are their models


def test_a_continuous_agent_perturbs_its_continuous_model_and_intersample_follows_the_plant():
    import control

    car = control.ss([[0.0, 1.0], [0.0, -2.0]], [[0.0], [2.0]], [[1.0, 0.0]], [[0.0]])
    plant = {"A": [[0.0, 1.0], [0.0, -2.4]], "u_max": 0.8, "disturbance": 0.1, "seed": 1}
    sc = predsync.from_control(
        [car],
        [(0, 1, 0.2)],
        exosystem=([[1.0]], [[-1.0]]),
        v0=[1.0],
        delay_unit="s",
        dt=0.1,
        steps=80,
        options=[{"plant": plant}],
    )
    run = prepare(sc)
    A_p, B_p, A_cp, B_cp = run.plants.models[0]
    Ad, Bd = zoh(np.array(plant["A"]), np.asarray(car.B), 0.1)
    np.testing.assert_allclose(A_p, Ad, atol=1e-15)
    np.testing.assert_array_equal(A_cp, plant["A"])
    res = predsync.simulate(sc, intersample=10)
    # the rebuilt trajectory (the true continuous plant under the applied input) meets the
    # engine's samples
    assert res.intersample.sample_mismatch < 1e-13
    assert np.abs(res.u_applied[0] - np.clip(res.u[0], -0.8, 0.8)).max() > 0  # disturbed


def test_the_live_plant_equals_the_engine():
    """LinearPlant driven by the engine's commands, with the same drawn sequences, follows
    the engine's states (the live runtime's plant, docs/live.md)."""
    sc = _quads(60)
    res = predsync.simulate(sc, engine="reference")
    plants = prepare(sc).plants
    for i, ag in enumerate(sc.agents, 1):
        A_p, B_p, _, _ = plants.models[i - 1]
        lp = LinearPlant(
            A_p,
            B_p,
            ag.C,
            np.zeros(ag.n),
            "state",
            u_max=plants.u_max[i - 1],
            disturbance=plants.disturbance[i - 1],
            noise=plants.noise(i, "state"),
        )
        for k in range(res.steps + 1):
            np.testing.assert_allclose(lp.state(), res.x[i - 1][k], atol=1e-12)
            meas = lp.measure()
            noise = plants.noise(i, "state")
            np.testing.assert_allclose(meas - res.x[i - 1][k], 0 if noise is None else noise[k])
            lp.actuate(res.u[i - 1][k])


@given(st.integers(0, 2**20), st.sampled_from(["state", "output"]))
@settings(max_examples=12, deadline=None)
def test_random_plants_over_a_real_network_agree_in_both_engines(seed, controller):
    rng = np.random.default_rng(seed)
    sc = predsync.random_scenario(N=5, steps=40, seed=seed)
    specs = {}
    for i in range(1, sc.N + 1):
        if rng.random() < 0.7:
            specs[i] = PlantSpec(
                u_max=float(rng.uniform(0.5, 5)) if rng.random() < 0.5 else None,
                disturbance=float(rng.uniform(0, 0.1)) if rng.random() < 0.5 else None,
                noise=float(rng.uniform(0, 0.05)) if rng.random() < 0.5 else None,
                perturbation=float(rng.uniform(0, 0.01)) if rng.random() < 0.5 else None,
                seed=int(rng.integers(0, 100)),
            )
    sc = _with_plants(sc, specs)
    sc = replace(sc, network=Network(seed=seed, defaults=Channel(jitter=1, loss=0.1, margin=1)))
    b = predsync.simulate(sc, controller=controller, engine="batched")
    r = predsync.simulate(sc, controller=controller, engine="reference")
    scale = 1.0 + max(float(np.abs(x).max()) for x in r.x)
    for xb, xr in zip(b.x, r.x, strict=True):
        np.testing.assert_allclose(xb, xr, rtol=0, atol=1e-10 * scale)


def test_plant_tables_round_trip_and_bad_ones_are_one_line():
    text = (
        paper_example()
        .to_toml()
        .replace(
            "[[agents]]  # agent 2",
            "[[agents]]  # agent 2\nplant = {u_max = [2.0], disturbance = 0.1, noise = [0.01, 0.0, "
            "0.0], seed = 4, perturbation = 0.05}",
        )
    )
    sc = loads_scenario(text)
    assert sc.agent(2).plant.u_max.tolist() == [2.0]
    assert scenario_diff(loads_scenario(sc.to_toml()), sc) == []
    for bad, needle in [
        ("plant = {u_max = 0.0}", "agents[2].plant.u_max: expected a number > 0, got 0.0"),
        ("plant = {perturbation = 1.5}", "agents[2].plant.perturbation: expected a relative"),
        ("plant = {A = [[1.0]]}", "agents[2].plant.A: expected the plant's A, shape 3x3"),
        ("plant = {gusts = 1.0}", "agents[2].plant: unknown key 'gusts'"),
        ("plant = 3", "agents[2].plant: expected a table"),
        (
            "plant = {perturbation = 0.1, A = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}",
            "agents[2].plant: expected A, B or a perturbation of the model, got both",
        ),
    ]:
        with pytest.raises(ScenarioError) as exc:
            loads_scenario(
                paper_example()
                .to_toml()
                .replace("[[agents]]  # agent 2", f"[[agents]]  # agent 2\n{bad}")
            )
        assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)
    noisy = _with_plants(paper_example(steps=5), {1: PlantSpec(noise=np.array([0.1, 0.2]))})
    with pytest.raises(PredsyncError, match=r"plant.noise: expected a number or 3 entries"):
        predsync.simulate(noisy)


@pytest.mark.live
def test_the_live_runtime_drives_the_plant_tables_as_the_simulator_does(tmp_path):
    """The quadrotors' plant tables (saturation, a 10 % model error, disturbance and noise) on
    the live runtime: each agent process simulates its true plant; `predsync run` over the
    live realization (the simulator's Plants, drawn in another process) gives the same states
    and commands to 1e-12, and they are not the design model's."""
    import subprocess
    import sys

    import xarray as xr

    out, rep = tmp_path / "live", tmp_path / "replayed.nc"
    predsync_cli = [sys.executable, "-m", "predsync"]
    live = subprocess.run(
        [*predsync_cli, "live", str(QUADS), "--steps", "60", "--out", str(out)],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert live.returncode in (0, 3), live.stderr  # 3: this machine missed > 1 % (busy)
    ran = subprocess.run(
        [*predsync_cli, "run", str(QUADS), "--steps", "60", "--replay-delays",
         str(out / "live.nc"), "--out", str(rep), "--quiet"],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    ds, rs = xr.open_dataset(out / "live.nc"), xr.open_dataset(rep)
    assert np.max(np.abs(ds.x.values - rs.x.values)) <= 1e-12
    assert np.max(np.abs(ds.u.values - rs.u.values)) <= 1e-12
    # the plants were not the models: q3 saturates, and the states are not the ideal run's
    assert np.abs(rs.u_applied.sel(agent="q3").values).max() <= 1.0 + 1e-12
    assert np.abs(rs.u.sel(agent="q3").values).max() > 1.0
    ideal = predsync.simulate(
        replace(
            sc := loads_scenario(QUADS.read_text()),
            agents=tuple(replace(ag, plant=None) for ag in sc.agents),
        ).with_steps(60)
    )
    assert np.max(np.abs(ds.x.values - ideal.to_dataset().x.values)) > 1e-3
    with pytest.raises(subprocess.CalledProcessError) as refused:
        subprocess.run(
            [*predsync_cli, "live", str(QUADS), "--plant", "predsync.live.plant:LinearPlant",
             "--steps", "5", "--out", str(tmp_path / "both")],
            capture_output=True, text=True, timeout=120, check=True,
        )  # fmt: skip
    assert refused.value.returncode == 2 and refused.value.stderr.count("\n") == 1
    assert "expected either the tables or a plant of your own" in refused.value.stderr
    assert not (tmp_path / "both").exists()
