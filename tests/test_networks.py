"""Real networks (docs/networks.md): channels, the realization, receive policies, the claim.

Independent checks: the per-agent node's receiver against the vectorized selection of
:func:`predsync.simulation.selection.select` (two implementations of the receive policies); the
reference engine against the batched one on the same realization; the claim of
docs/networks.md#exactness-under-bounded-jitter against the simulated predictions and the
nodes' own trajectories; ``playout`` against an ideal network with delays ``tau_bar``; the
shift register against full windows; the realization's statistics against the binomial and
Markov-chain laws it is drawn from.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError, ScenarioError
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Burst, Channel, Network, edge_channels
from predsync.scenario.files import dump_scenario, loads_scenario, scenario_diff
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.scenario.model import Edge
from predsync.simulation.engines.batched import BatchedEngine, run_batched
from predsync.simulation.engines.reference import ReferenceNetwork, run_reference
from predsync.simulation.prepared import prepare
from predsync.simulation.realization import realization_from_delays, realize
from predsync.simulation.selection import select
from predsync.theory.analysis import analyze_network, scenario_analysis
from predsync.theory.design import design

SETTINGS = settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


def with_network(sc, seed=0, offsets=None, **defaults):
    """``sc`` with a ``[network]`` default channel and clock offsets ``c_1..c_N``."""
    out = replace(sc, network=Network(seed=seed, defaults=Channel(**defaults)))
    if offsets is not None:
        out = replace(
            out,
            agents=tuple(
                replace(a, clock_offset=int(c)) for a, c in zip(out.agents, offsets, strict=True)
            ),
        )
    return out


def rel_diff(a, b) -> float:
    """Largest difference of v, xi, x, u and the predictions, relative to the scale."""
    scale = 1.0 + max(np.abs(a.xi).max(), max(np.abs(x).max() for x in a.x))
    d = max(np.abs(a.xi - b.xi).max(), np.abs(a.v - b.v).max())
    d = max(d, max(np.abs(x - y).max() for x, y in zip(a.x, b.x, strict=True)))
    d = max(d, max(np.abs(x - y).max() for x, y in zip(a.u, b.u, strict=True)))
    for e, P in a.predictions.items():
        d = max(d, np.abs(P - b.predictions[e]).max())
    return d / scale


@st.composite
def noisy_scenarios(draw, max_N=7):
    """A random DAG with random channels, seed and (sometimes) clock offsets."""
    seed = draw(st.integers(0, 10_000))
    N = draw(st.integers(2, max_N))
    sc = random_scenario(
        N=N, depth=draw(st.integers(1, min(3, N))), delay_range=(1, 5), seed=seed, steps=60
    )
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    jitter = draw(st.integers(0, 3))
    loss = draw(st.sampled_from([0.0, 0.1, 0.3]))
    margin = draw(st.integers(0, 2))
    burst = draw(st.sampled_from([None, Burst(0.1, 0.5)]))
    td = draw(st.sampled_from([None, None, 1, 4]))
    offsets = draw(
        st.sampled_from(
            [None, None, [int(c) for c in np.random.default_rng(seed).integers(-2, 3, N)]]
        )
    )
    return with_network(
        sc,
        draw(st.integers(0, 99)),
        offsets,
        jitter=jitter,
        loss=loss,
        margin=margin,
        burst=burst,
        true_delay=td,
    )


# --------------------------------------------------------------------------- scenarios


NOISY_TOML = """
[network]
seed = 5
jitter = 2
margin = 1
burst = {p_good_to_bad = 0.05, p_bad_to_good = 0.5}
"""


def test_channel_keys_round_trip_and_an_edge_key_wins_over_the_default():
    base = dump_scenario(paper_example())
    text = base.replace("weight = 1.0\n", "weight = 1.0\njitter = 4\nloss = 0.25\nbound = 9\n", 1)
    text = text.replace("[[agents]]  # agent 2\n", "[[agents]]  # agent 2\nclock_offset = -3\n")
    sc = loads_scenario(text + NOISY_TOML)
    chans = edge_channels(sc)
    assert (chans[0].jitter, chans[0].loss, chans[0].margin, chans[0].bound) == (4, 0.25, 1, 9)
    assert (chans[1].jitter, chans[1].loss, chans[1].bound) == (2, 0.0, 5 + 2 + 1)
    assert chans[1].burst == Burst(0.05, 0.5) and sc.agent(2).clock_offset == -3
    back = loads_scenario(dump_scenario(sc))
    assert scenario_diff(back, sc) == [] and edge_channels(back) == chans
    assert scenario_diff(back, paper_example())  # the channels are part of the scenario


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [
        ("jitter", "-1", "edges[0].jitter: expected an integer in 0..1,000,000 (steps), got -1"),
        ("margin", "-2", "edges[0].margin: expected an integer in 0..1,000,000 (steps), got -2"),
        ("loss", "1.0", "edges[0].loss: expected a probability in [0, 1), got 1.0"),
        ("loss", "-0.1", "edges[0].loss: expected a probability in [0, 1), got -0.1"),
        (
            "burst",
            "{p_good_to_bad = 0.0, p_bad_to_good = 0.5}",
            "edges[0].burst.p_good_to_bad: expected a probability in (0, 1], got 0.0",
        ),
        (
            "burst",
            "{p_good_to_bad = 0.1, p_bad_to_good = 1.5}",
            "edges[0].burst.p_bad_to_good: expected a probability in (0, 1], got 1.5",
        ),
        ("burst", "{p_good_to_bad = 0.1}", "edges[0].burst.p_bad_to_good: required key is missing"),
        (
            "true_delay",
            "0",
            "edges[0].true_delay: expected an integer in 1..1,000,000 (steps), got 0",
        ),
        ("bound", "3", "edges[0].bound: expected an integer >= delay = 4"),
        ("jiter", "2", "edges[0]: unknown key 'jiter'"),
    ],
)
def test_bad_channel_keys_are_one_line_naming_the_field(tmp_path, capsys, key, value, needle):
    from predsync.cli import main

    text = dump_scenario(paper_example()).replace(
        "weight = 1.0\n", f"weight = 1.0\n{key} = {value}\n", 1
    )
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code = main(["run", str(path), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err and str(path) in err, err


@pytest.mark.parametrize(
    ("section", "needle"),
    [
        ("[network]\nseed = -1\n", "network.seed: expected an integer in 0.."),
        ("[network]\nloss = 2\n", "network.loss: expected a probability in [0, 1), got 2"),
        ("[network]\nbound = 2\n", "network.bound (edges[0]): expected an integer >= delay = 4"),
        ('[network]\nseed = "x"\n', "network.seed: expected an integer"),
        ("[network]\nspeed = 1\n", "network: unknown key 'speed'"),
        (
            '[protocol]\nreceive = "newest"\n',
            'protocol.receive: expected "freshest" or "playout" or "nominal"',
        ),
        (
            '[protocol]\nreceive = "nominal"\nsend = "shift"\n',
            'protocol.send: "shift" rebuilds windows by stamp',
        ),
    ],
)
def test_bad_network_sections_are_one_line(section, needle):
    text = dump_scenario(paper_example()).split("[protocol]")[0] + section
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, source="s.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("s.toml: ") and needle in msg, msg


def test_a_clock_offset_must_be_an_integer():
    text = dump_scenario(paper_example()).replace(
        "[[agents]]  # agent 1\n", "[[agents]]  # agent 1\nclock_offset = 0.5\n"
    )
    with pytest.raises(ScenarioError, match=r"agents\[1\]\.clock_offset: expected an integer"):
        loads_scenario(text)


# --------------------------------------------------------------------------- ideal network


@pytest.mark.parametrize("engine", ["reference", "batched"])
def test_the_ideal_network_is_the_same_under_every_policy_and_an_explicit_zero_channel(engine):
    sc = random_initial_states(paper_example(steps=80), 3, x_std=1.0, xi_std=1.0)
    des = design(sc)
    run = run_reference if engine == "reference" else run_batched
    base = run(prepare(sc, 80, design=des), "exact", "output")
    zero = with_network(sc, 4, jitter=0, loss=0.0, margin=0)
    for policy in ("freshest", "playout", "nominal"):
        for s in (sc, zero):
            res = run(prepare(s, 80, design=des, receive=policy), "exact", "output")
            assert np.array_equal(res.xi, base.xi) and np.array_equal(res.y, base.y)
            assert all(
                np.array_equal(res.predictions[e], base.predictions[e]) for e in base.predictions
            )
    assert base.network.within_bound() and base.summary()["fill_steps"]["3->4"] == 0


def test_the_batched_network_path_on_the_ideal_network_is_the_ideal_path_bit_for_bit():
    sc = random_scenario(N=30, depth=4, delay_range=(1, 6), seed=4, steps=120)
    des = design(sc)
    ideal = BatchedEngine(prepare(sc, 120, design=des), "exact", "state").run()
    forced = BatchedEngine(prepare(sc, 120, design=des), "exact", "state")
    forced.general = True
    res = forced.run()
    assert np.array_equal(ideal.xi, res.xi) and np.array_equal(ideal.y, res.y)
    assert all(np.array_equal(ideal.predictions[e], res.predictions[e]) for e in ideal.predictions)
    assert forced.freed_at == prepare(sc).analysis.T_max + 1


# --------------------------------------------------------------------------- realization


def test_the_realization_is_deterministic_prefix_stable_and_per_edge():
    sc = with_network(paper_example(steps=400), 11, jitter=3, loss=0.2, burst=Burst(0.05, 0.4))
    a, b = realize(sc), realize(sc)
    assert np.array_equal(a.message_delay, b.message_delay)
    assert not np.array_equal(
        a.message_delay, realize(replace(sc, network=replace(sc.network, seed=12))).message_delay
    )
    short = realize(sc, 100)
    assert np.array_equal(short.message_delay, a.message_delay[:, :101])  # a longer run extends it
    # an extra edge does not change the draws of the others (each edge has its own stream)
    more = sc.with_edges([*sc.edges, Edge(2, 3, 2, 1.0)])
    m = realize(more).message_delay
    assert np.array_equal(m[: len(sc.edges)], a.message_delay)


def test_the_realization_follows_its_laws():
    """Jitter uniform in 0..J, Bernoulli loss p, Gilbert-Elliott bursts: the stationary loss
    p_gb / (p_gb + p_bg) and the mean bad run 1 / p_bg (six-sigma binomial bounds)."""
    K = 20_000
    sc = paper_example(steps=K)
    plain = with_network(sc, 1, jitter=3, loss=0.1)
    md = realize(plain).message_delay
    tau = np.array([e.delay for e in sc.edges])[:, None]
    got = md[md >= 0] - np.broadcast_to(tau, md.shape)[md >= 0]
    assert set(np.unique(got)) == {0, 1, 2, 3}
    counts = np.bincount(got, minlength=4) / got.size
    assert np.all(np.abs(counts - 0.25) < 6 * np.sqrt(0.25 * 0.75 / got.size))
    p = (md < 0).mean()
    assert abs(p - 0.1) < 6 * np.sqrt(0.1 * 0.9 / md.size)
    bursty = realize(with_network(sc, 2, burst=Burst(0.02, 0.25))).message_delay
    lost = bursty < 0
    assert abs(lost.mean() - 0.02 / 0.27) < 0.01
    starts = lost[:, 1:] & ~lost[:, :-1]
    assert abs(lost[:, 1:].sum() / starts.sum() - 1 / 0.25) < 0.4
    mismatch = realize(with_network(sc, 3, true_delay=7)).message_delay
    assert np.all(mismatch == 7)


def test_a_realization_table_is_checked():
    sc = paper_example(steps=10)
    md = np.full((7, 11), 4)
    md[2, 5] = 0
    with pytest.raises(
        ScenarioError, match=r"expected -1 \(lost\) or an integer >= 1 .* edge 1 -> 2 at k = 5"
    ):
        realization_from_delays(sc, md, 10, "x.nc")
    with pytest.raises(ScenarioError, match=r"expected 11 steps \(k = 0\.\.10\), got 12"):
        realization_from_delays(sc, np.full((7, 12), 4), 10, "x.nc")
    assert realization_from_delays(sc, np.array([[e.delay] * 11 for e in sc.edges]), 10).ideal


# --------------------------------------------------------------------------- the receivers


@SETTINGS
@given(st.data())
def test_the_nodes_receivers_are_the_vectorized_selection(data):
    """Two implementations of the receive policies: the node's, message by message, and
    select's, vectorized over the realization; random delays, losses, reordering, offsets."""
    sc = paper_example(steps=50)
    E, K = len(sc.edges), 50
    seed = data.draw(st.integers(0, 10_000))
    rng = np.random.default_rng(seed)
    tau = np.array([e.delay for e in sc.edges])[:, None]
    md = tau + rng.integers(-3, 5, size=(E, K + 1))
    md = np.maximum(md, 1)
    md[rng.random((E, K + 1)) < data.draw(st.sampled_from([0.0, 0.2, 0.6]))] = -1
    offsets = rng.integers(-2, 3, sc.N) if data.draw(st.booleans()) else None
    sc = with_network(sc, 0, offsets, margin=data.draw(st.integers(0, 3)))
    real = realization_from_delays(sc, md, K)
    des = design(sc)
    for policy in ("freshest", "playout", "nominal"):
        res = run_reference(
            prepare(sc, K, design=des, realization=real, receive=policy),
            data.draw(st.sampled_from(["exact", "propagated"])),
            "state",
        )
        sel = select(sc, real, policy)
        assert np.array_equal(res.network.age, sel.age), policy


# --------------------------------------------------------------------------- the engines


@SETTINGS
@given(
    noisy_scenarios(),
    st.sampled_from(["freshest", "playout", "nominal"]),
    st.sampled_from(["state", "output"]),
)
def test_both_engines_agree_on_the_same_realization(sc, policy, controller):
    des = design(sc)
    real = realize(sc)
    kw = dict(realization=real, receive=policy)
    for method in ("exact", "uncompensated", "propagated", "delay-free"):
        a = run_reference(prepare(sc, sc.steps, design=des, **kw), method, controller)
        b = run_batched(prepare(sc, sc.steps, design=des, **kw), method, controller)
        assert rel_diff(a, b) <= 1e-10, method
        if method == "exact":
            ref = a
        if method != "delay-free":
            assert np.array_equal(a.network.fill_steps(), b.network.fill_steps())
            assert np.array_equal(a.network.max_age(), b.network.max_age())
    c = run_batched(
        prepare(sc, sc.steps, design=des, **kw), "exact", controller, recompute="always"
    )
    d = run_batched(
        prepare(sc, sc.steps, design=des, **kw), "exact", controller, record_predictions=False
    )
    assert rel_diff(ref, c) <= 1e-10 and np.abs(ref.xi - d.xi).max() <= 1e-10 * (
        1 + np.abs(ref.xi).max()
    )


def test_the_engines_agree_beyond_the_bound_and_nothing_crashes():
    """A dead link, long losses, ages far beyond the bound, clock offsets."""
    sc = paper_example(steps=120)
    des = design(sc)
    md = np.array([[e.delay] * 121 for e in sc.edges])
    md[3, 20:] = -1  # 1 -> 3 dies at k = 20
    md[0, 40:70] = -1  # 0 -> 1 loses 30 in a row
    md[5, ::3] += 9  # 2 -> 4 is often late
    s2 = with_network(sc, 0, [1, -2, 0, 3])
    real = realization_from_delays(s2, md, 120)
    for policy in ("freshest", "playout", "nominal"):
        a = run_reference(
            prepare(s2, 120, design=des, realization=real, receive=policy), "exact", "state"
        )
        b = run_batched(
            prepare(s2, 120, design=des, realization=real, receive=policy), "exact", "state"
        )
        assert rel_diff(a, b) <= 1e-10
        s = b.summary()
        assert not s["within_bound"] and s["guarantee"].startswith("beyond the bound")
        # the last message on 1 -> 3 is stamped 19 (sender's clock 20, receiver's offset
        # -1 relative to it): read 120 - 20 = 100 old at K; entries beyond the window from
        # age 12 on (age + w_3 > tau_bar + w_3), i.e. k = 32..120
        # (nominal: every message read as tau = 11 old, and never filled)
        assert s["max_age"]["1->3"] == (11 if policy == "nominal" else 100)
        assert s["fill_steps"]["1->3"] == (0 if policy == "nominal" else 89)


# --------------------------------------------------------------------------- the claim


@st.composite
def within_bound(draw):
    """A random DAG and a realization within the bound: jitter <= J, at most ``margin``
    consecutive losses per edge (docs/networks.md, "When the hypothesis holds")."""
    seed = draw(st.integers(0, 10_000))
    N = draw(st.integers(2, 7))
    sc = random_scenario(
        N=N,
        depth=draw(st.integers(1, min(3, N))),
        delay_range=(1, 5),
        seed=seed,
        steps=90,
    )
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=1.0)
    J, m = draw(st.integers(0, 3)), draw(st.integers(0, 2))
    sc = with_network(sc, 0, jitter=J, margin=m)
    rng = np.random.default_rng(seed)
    E, K = len(sc.edges), sc.steps
    tau = np.array([e.delay for e in sc.edges])[:, None]
    md = tau + rng.integers(0, J + 1, size=(E, K + 1))
    if m:
        lost = rng.random((E, K + 1)) < 0.3
        run = np.zeros(E, dtype=int)
        for k in range(K + 1):  # keep runs of losses at most m long
            lost[:, k] &= run < m
            run = np.where(lost[:, k], run + 1, 0)
        md[lost] = -1
    return sc, realization_from_delays(sc, md, K)


@SETTINGS
@given(
    within_bound(),
    st.sampled_from(["freshest", "playout"]),
    st.sampled_from(["reference", "batched"]),
)
def test_within_the_bound_predictions_are_exact_from_T_i_of_tau_bar_with_no_fill(
    case, policy, engine
):
    sc, real = case
    run = run_reference if engine == "reference" else run_batched
    res = run(prepare(sc, realization=real, receive=policy), "exact", "state")
    T = scenario_analysis(sc).T
    assert res.network.within_bound()
    assert not res.network.fill_steps().any()
    for (i, r), k0 in res.exactness().items():
        assert k0 is not None and k0 <= T[i], ((i, r), k0, T[i])


def test_within_the_bound_every_trajectory_entry_is_exact_from_T_i():
    """The claim itself, on the nodes' trajectories: Z_i(k, h) = xi_i(k + h), h <= H_i, k >= T_i."""
    for seed in range(3):
        sc = random_initial_states(
            random_scenario(N=5, depth=3, delay_range=(1, 4), seed=seed, steps=70),
            seed,
            x_std=1.0,
            xi_std=1.0,
        )
        sc = with_network(sc, seed, jitter=2, loss=0.3, margin=2)
        real = realize(sc)
        K = sc.steps
        net = ReferenceNetwork(
            prepare(sc, design=design(sc), realization=real, receive="freshest"), "exact", "state"
        )
        Z, xi = {}, []
        for k in range(K + 1):
            xi.append({i: ag.xi.copy() for i, ag in net.agents.items()})
            net.step(k)
            Z[k] = {i: ag.Z.copy() for i, ag in net.agents.items()}
        T = net.analysis.T
        sel = select(sc, real, "freshest")
        tb = np.array([ch.bound for ch in edge_channels(sc)])
        if ((sel.age > tb) & (np.arange(K + 1)[:, None] >= tb)).any():
            continue  # more than margin losses in a row: outside the claim
        checked = 0
        for i, node in net.agents.items():
            for k in range(T[i], K + 1):
                for h in range(node.H + 1):
                    if k + h <= K:
                        assert np.allclose(Z[k][i][h], xi[k + h][i], atol=1e-9), (i, k, h)
                        checked += 1
        assert checked > 100


@pytest.mark.parametrize("engine", ["reference", "batched"])
def test_playout_without_loss_is_the_ideal_network_with_delays_tau_bar(engine):
    sc = random_initial_states(paper_example(steps=150), 7, x_std=1.0, xi_std=1.0)
    bounded = with_network(sc, 9, jitter=3, margin=1)
    slow = sc.with_edges(
        [replace(e, delay=ch.bound) for e, ch in zip(sc.edges, edge_channels(bounded), strict=True)]
    )
    run = run_reference if engine == "reference" else run_batched
    a = run(prepare(bounded, 150, receive="playout"), "exact", "state")
    b = run(prepare(slow, 150), "exact", "state")
    tb = np.array([ch.bound for ch in a.network.channels])
    assert np.array_equal(a.network.ages()[150], tb)  # every message read tau_bar old
    # equal to rounding: the exosystem's S^h v(s) are products in another order
    assert rel_diff(a, b) <= 1e-12
    assert a.exactness() == b.exactness()
    assert analyze_network(slow.delays(), 2, 4).T == scenario_analysis(bounded).T


def test_the_shift_register_equals_full_windows_within_margin_losses_in_a_row():
    sc = random_initial_states(paper_example(steps=200), 5, x_std=1.0, xi_std=1.0)
    for J, m in ((0, 2), (2, 1)):
        s = with_network(sc, 3, jitter=J, margin=m)
        rng = np.random.default_rng(J)
        tau = np.array([e.delay for e in s.edges])[:, None]
        md = tau + rng.integers(0, J + 1, size=(7, 201))
        lost = rng.random((7, 201)) < 0.4
        run = np.zeros(7, dtype=int)
        for k in range(201):
            lost[:, k] &= run < m
            run = np.where(lost[:, k], run + 1, 0)
        md[lost] = -1
        real = realization_from_delays(s, md, 200)
        des = design(s)
        full = run_reference(
            prepare(s, 200, design=des, realization=real, send="full"), "exact", "state"
        )
        shift = run_reference(
            prepare(s, 200, design=des, realization=real, send="shift"), "exact", "state"
        )
        assert rel_diff(full, shift) <= 1e-10 and not shift.network.fill_steps().any()
    # more losses in a row than the margin: the shift register fills, and says so
    md[3, 100:106] = -1
    worse = run_reference(
        prepare(s, 200, design=des, realization=realization_from_delays(s, md, 200), send="shift"),
        "exact",
        "state",
    )
    assert worse.network.fill_steps()[3] > 0


def test_shift_needs_the_reference_engine_and_auto_takes_it():
    sc = with_network(paper_example(steps=40), 0, jitter=1, margin=1)
    from predsync.simulation.simulate import simulate

    with pytest.raises(PredsyncError, match=r'^send: "shift" .* reference engine only'):
        simulate(sc, engine="batched", send="shift")
    assert simulate(sc, send="shift").engine == "reference"


# --------------------------------------------------------------------------- analysis


def test_horizons_and_loads_under_bounds():
    sc = with_network(paper_example(), 0, jitter=2, margin=1)
    an = scenario_analysis(sc)
    tb = {(e.source, e.target): e.delay + 3 for e in sc.edges}
    ref = analyze_network(tb, 2, 4)
    assert an.T == ref.T and an.w == ref.w and an.H == ref.H
    # a window carries tau_bar - tau + w_i + 1 = 3 + w_i + 1 entries, the shift register 3 + 1
    assert an.load["full_window_arrays"] == sum(3 + ref.w[i] + 1 for (_, i) in tb)
    assert an.load["shift_register"] == 2 * 4 * 7
    assert analyze_network(sc.delays(), 2, 4).T[4] == 27  # the old signature, the paper's numbers


# --------------------------------------------------------------------------- the command line


def _paper_with(tmp_path, lines, name="net.toml"):
    """The shipped paper example with ``lines`` (or ``lines(delay)``) added to every edge,
    as a user would write them."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "scenarios" / "paper_example.toml").read_text()
    add = lines if callable(lines) else (lambda delay: lines)

    def edge(m):
        return m.group(0) + "\n" + add(int(m.group(1))).rstrip("\n")

    text = re.sub(r"(?m)^delay = (\d+)[^\n]*\nweight = 1\.0$", edge, text)
    path = tmp_path / name
    path.write_text(text)
    return path


def test_run_json_and_text_say_which_guarantee_holds(tmp_path, capsys):
    import json

    from predsync.cli import main

    within = _paper_with(tmp_path, "jitter = 2\nmargin = 1\n")
    assert main(["run", str(within), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["receive"] == "freshest" and s["within_bound"] and s["T"]["4"] == 36
    assert (
        set(s["fill_steps"])
        == set(s["max_age"])
        == {f"{e.source}->{e.target}" for e in paper_example().edges}
    )
    assert not any(s["fill_steps"].values()) and s["w"]["1"] == 27
    assert all(k0 <= s["T"][e.split("->")[0]] for e, k0 in s["prediction_exact_from"].items())
    beyond = _paper_with(tmp_path, lambda d: f"jitter = 4\nbound = {d + 2}", "beyond.toml")
    assert main(["run", str(beyond)]) == 0
    out = capsys.readouterr().out
    assert "guarantee            beyond the bound, no guarantee: messages older than tau_bar" in out
    assert "edge   exact from   T_i  tau_bar  max age  fills" in out


def test_a_realization_replays_bit_for_bit_from_netcdf_and_csv(tmp_path, capsys):
    import xarray as xr

    from predsync.cli import main

    sc = _paper_with(tmp_path, "jitter = 3\nloss = 0.1\n")
    nc, csv = tmp_path / "a.nc", tmp_path / "delays.csv"
    run = ["run", str(sc), "--steps", "120", "--quiet"]
    assert main([*run, "--out", str(nc), "--delays-csv", str(csv)]) == 0
    with xr.open_dataset(nc) as a:
        md = a.message_delay.values
        assert (md == -1).any() and md.shape == (7, 121)
        for src, path in (("nc", nc), ("csv", csv)):
            out = tmp_path / f"b_{src}.nc"
            replay = ["--replay-delays", str(path), "--out", str(out), "--engine", "reference"]
            assert main([*run, *replay]) == 0
            with xr.open_dataset(out) as b:
                assert np.array_equal(b.message_delay.values, md)
                assert np.abs(a.xi.values - b.xi.values).max() <= 1e-12  # the other engine
                assert b.attrs["realization"] == str(path)
    # a scenario with other edges, or another number of steps: one line, exit 2
    other = tmp_path / "other.toml"
    other.write_text(dump_scenario(random_scenario(N=4, depth=2, seed=1)))
    capsys.readouterr()
    assert main(["run", str(other), "--replay-delays", str(nc), "--steps", "120"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "edge_from/edge_to" in err and str(nc) in err
    assert main(["run", str(sc), "--replay-delays", str(csv)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "k: expected steps 0..300 (the run's), got 0..120" in err


def test_send_shift_in_the_batched_engine_is_one_line(tmp_path, capsys):
    from predsync.cli import main

    sc = _paper_with(tmp_path, "jitter = 1\nmargin = 1\n")
    assert main(["run", str(sc), "--send", "shift", "--engine", "batched"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--engine reference" in err
    assert main(["run", str(sc), "--send", "shift", "--steps", "60", "--quiet"]) == 0


def test_the_live_step_code_replays_a_realization_as_the_engines_run_it():
    """predsync.live's NodeProcess (the node, the arrivals, the log) against both engines on
    one realization with late, lost and reordered messages."""
    from predsync.live.replay import replay
    from predsync.simulation.simulate import simulate

    sc = with_network(paper_example(steps=100), 3, jitter=2, loss=0.2, margin=1)
    real = realize(sc)
    des = design(sc)
    for policy in ("playout", "freshest", "nominal"):
        live = replay(
            prepare(sc, np.shape(real.message_delay)[1] - 1, design=des, receive=policy),
            "exact",
            "state",
            real.message_delay,
        )
        for engine in ("reference", "batched"):
            res = simulate(sc, engine=engine, realization=real, receive=policy, design=des)
            assert np.abs(live.result.xi - res.xi).max() <= 1e-12
            if policy != "nominal":  # (nominal reads every message as tau old)
                assert np.array_equal(live.message_age, res.network.ages().T)
            assert np.array_equal(live.fill, res.network.fills().T.astype(np.int8))


def test_analyze_reports_the_channels_the_guarantee_and_the_loads_under_bounds(tmp_path, capsys):
    import json

    from predsync.cli import main

    sc = _paper_with(tmp_path, "jitter = 3\nloss = 0.1\n")
    assert main(["analyze", str(sc), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    net = rep["network"]
    assert not net["ideal"] and net["edges"]["1->3"]["bound"] == 14
    assert net["edges"]["1->3"]["losses_tolerated"] == 0
    assert net["guarantee"].startswith(
        "exact from T_i(tau_bar) with no fill (Lemma 1, docs/networks.md) while no message is lost"
    )
    # Table 1 under the bound: windows of 3 + w_i + 1 arrays; the shift register 3 + 1 per edge
    tb = {(e.source, e.target): e.delay + 3 for e in paper_example().edges}
    ref = analyze_network(tb, 2, 4)
    assert rep["T"] == {str(i): ref.T[i] for i in range(1, 5)}
    assert rep["comm_load"]["full_window_arrays"] == sum(3 + ref.w[i] + 1 for _, i in tb)
    assert rep["comm_load"]["shift_register"] == 2 * 4 * 7
    assert main(["analyze", str(sc)]) == 0
    text = capsys.readouterr().out
    assert "Network (docs/networks.md)" in text and "tolerates" in text
    assert "shift register after T_i, tau_bar - tau + 1 entries per edge" in text
