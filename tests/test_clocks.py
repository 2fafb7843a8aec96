"""Step counters aligned from the traffic (docs/networks.md#aligned-step-counters).

Independent checks: the estimator's interval against a brute-force intersection of the
intervals every arrival allows; the steps at which every agent's counter is aligned against
shortest paths computed by networkx (the bound of the docs, on random DAGs and offsets);
the estimate's lag against the bound ``min over paths of sum (tau_bar - tau)`` under jitter;
re-alignments under drift against the slips of the clock model counted directly; the
estimators run before the run (:func:`clock_tracks`) against the nodes' own, message by
message; the batched engine against the reference engine (1e-10); the batched selection on
clock tracks against the nodes' receivers.
"""

from __future__ import annotations

import math
from dataclasses import replace

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError, ScenarioError
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Channel, Network
from predsync.scenario.files import dump_scenario, loads_scenario, scenario_diff
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.simulation.alignment import NO_INDEX, ClockEstimator, counter, counters
from predsync.simulation.engines.batched import run_batched
from predsync.simulation.engines.reference import run_reference
from predsync.simulation.prepared import prepare, reference_only
from predsync.simulation.realization import realization_from_delays
from predsync.simulation.simulate import simulate
from predsync.theory.design import design

SETTINGS = settings(
    max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


def with_clocks(sc, offsets=None, drifts=None, clock="estimate", **protocol):
    agents = list(sc.agents)
    for n, a in enumerate(agents):
        kw = {}
        if offsets is not None:
            kw["clock_offset"] = int(offsets[n])
        if drifts is not None:
            kw["clock_drift"] = float(drifts[n])
        agents[n] = replace(a, **kw)
    return replace(sc, agents=tuple(agents)).with_protocol(clock=clock, **protocol)


def shortest(sc, weight) -> dict[int, int]:
    """Shortest path from node 0 to every node, edge lengths ``weight(edge, channel)``."""
    from predsync.scenario.channels import edge_channels

    g = nx.DiGraph()
    for e, ch in zip(sc.edges, edge_channels(sc), strict=True):
        g.add_edge(e.source, e.target, w=weight(e, ch))
    return nx.single_source_dijkstra_path_length(g, 0, weight="w")


def rel_diff(a, b) -> float:
    scale = 1.0 + max(np.abs(a.xi).max(), max(np.abs(x).max() for x in a.x))
    d = max(np.abs(a.xi - b.xi).max(), np.abs(a.v - b.v).max(), np.abs(a.e - b.e).max())
    for e, P in a.predictions.items():
        d = max(d, np.abs(P - b.predictions[e]).max())
    return d / scale


# --------------------------------------------------------------------------- the clock model


def test_the_counter_slips_one_step_every_million_over_ppm_steps():
    """``clock_drift = rho`` ppm: one slip every 1e6 / |rho| steps, ahead or behind."""
    for ppm in (100.0, -100.0, 250.0, -37.5):
        c = np.array([counter(k, 3, ppm) for k in range(40_001)])
        slips = np.diff(c) - 1
        period = 1e6 / abs(ppm)
        assert set(np.unique(slips)) <= {0, int(np.sign(ppm))}
        assert abs(np.count_nonzero(slips)) == math.floor(40_000 / period)
        assert np.array_equal(counters(40_000, np.array([3]), np.array([ppm]))[0], c)


# --------------------------------------------------------------------------- the estimator


@SETTINGS
@given(st.data())
def test_the_estimator_is_the_intersection_of_what_the_arrivals_allow(data):
    """Its interval is the brute-force intersection of ``[L - s - late - tau_bar, L - s +
    early - tau]`` over the window, contains the true offset, and its index never runs
    ahead of the true step (deliveries within their bounds, no drift)."""
    rng = np.random.default_rng(data.draw(st.integers(0, 10_000)))
    c = int(rng.integers(-6, 7))
    window = int(data.draw(st.integers(3, 30)))
    est = ClockEstimator(window)
    kept: list[tuple[int, int, int]] = []  # (counter, lo, hi)
    prev = None
    for k in range(120):
        L = k + c
        for _ in range(int(rng.integers(0, 3))):
            tau = int(rng.integers(1, 5))
            tb = tau + int(rng.integers(0, 3))
            d = int(rng.integers(tau, tb + 1))
            s = k - d
            if s < 0:
                continue
            early, late = int(rng.integers(0, 3)), int(rng.integers(0, 3))
            sigma = s + int(rng.integers(-late, early + 1))  # the true s lies in the bracket
            est.observe(L, sigma, (early, late), tau, tb)
            kept.append((L, L - sigma - late - tb, L - sigma + early - tau))
        idx = est.update(L)
        kept = [o for o in kept if o[0] > L - window]
        if kept:
            assert est.hi == min(o[2] for o in kept)
            assert est.lo == max(o[1] for o in kept)
        if idx is not None:
            assert est.lo <= c <= est.hi  # sound: nothing contradicts here
            assert idx <= k  # the corrected index never runs ahead
            assert prev is None or idx >= prev  # nor backward
            prev = idx


def test_the_estimator_drops_what_contradicts_a_step_of_the_clock():
    """A counter that skips a step contradicts the arrivals before it: they are dropped at
    once when the edge has no jitter, and the re-alignment is an event."""
    est = ClockEstimator(50)
    for k in range(30):
        L = counter(k, 1, 0.0) + (1 if k >= 20 else 0)
        if k >= 2:
            est.observe(L, k - 2, (0, 0), 2, 2)
        est.update(L)
        if k >= 2:
            assert est.index == k
    assert [(e.old, e.new, e.kind) for e in est.events] == [(None, 1, "align"), (1, 2, "realign")]


# --------------------------------------------------------------------------- the bound of the docs


@st.composite
def dags_with_offsets(draw, max_N=7, steps=120):
    seed = draw(st.integers(0, 10_000))
    N = draw(st.integers(2, max_N))
    sc = random_scenario(
        N=N, depth=draw(st.integers(1, min(3, N))), delay_range=(1, 5), seed=seed, steps=steps
    )
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    offsets = np.random.default_rng(seed).integers(-5, 6, N)
    return sc, offsets


@SETTINGS
@given(dags_with_offsets())
def test_aligned_by_the_shortest_path_in_nominal_delays(case):
    """On the paper's network (no jitter), whatever the offsets, agent i's counter is aligned
    exactly from the shortest path from node 0 in nominal delays (<= T_i), and the
    predictions are exact from T_i as with a common clock; both engines agree."""
    sc, offsets = case
    sc = with_clocks(sc, offsets)
    run = prepare(sc)
    dist = shortest(sc, lambda e, ch: e.delay)
    tr = run.clock_tracks
    ex = tr.exact_from()
    for i in range(1, sc.N + 1):
        assert ex[i] == dist[i], i
        assert dist[i] <= run.analysis.T[i]
        informed = tr.informed[i]
        assert not informed[: dist[i]].any()  # no index before the first arrival
    des = design(sc)
    a = run_reference(prepare(sc, design=des), "exact", "state")
    b = run_batched(prepare(sc, design=des), "exact", "state")
    assert rel_diff(a, b) <= 1e-10
    assert np.array_equal(a.network.clock.index, tr.index)  # the nodes' own estimates
    for (i, r), k0 in b.exactness().items():
        assert k0 is not None and k0 <= run.analysis.T[i], (i, r)
    assert b.network.within_bound()


@SETTINGS
@given(dags_with_offsets(steps=150), st.integers(1, 3))
def test_under_jitter_the_lag_is_at_most_the_spread_along_a_path(case, jitter):
    """With jitter within the bounds: an index from at most the shortest path in tau_bar,
    never ahead of the true step, and behind it by at most min over paths of the sum of
    tau_bar - tau (docs/networks.md#aligned-step-counters)."""
    sc, offsets = case
    sc = replace(with_clocks(sc, offsets), network=Network(seed=3, defaults=Channel(jitter=jitter)))
    tr = prepare(sc).clock_tracks
    first = shortest(sc, lambda e, ch: ch.bound)
    spread = shortest(sc, lambda e, ch: ch.bound - ch.delay)
    k = np.arange(sc.steps + 1)
    for i in range(1, sc.N + 1):
        informed = tr.informed[i]
        assert informed[first[i] :].all(), i
        lag = k - tr.index[i]
        assert (lag[informed] >= 0).all()
        assert (lag[informed] <= spread[i]).all(), (i, lag[informed].max(), spread[i])


@SETTINGS
@given(dags_with_offsets(max_N=5, steps=400), st.integers(0, 10_000))
def test_drift_is_realigned_at_the_step_it_slips(case, seed):
    """On the paper's network, counters that drift (up to 20,000 ppm) are re-aligned at the
    very step they slip: the index is the true step from the shortest path on, one
    re-alignment per slip (counted on the clock model directly); both engines agree."""
    sc, offsets = case
    rng = np.random.default_rng(seed)
    drifts = rng.choice([0.0, 5000.0, -5000.0, 20000.0, -12500.0], sc.N)
    sc = with_clocks(sc, offsets, drifts)
    run = prepare(sc)
    tr = run.clock_tracks
    dist = shortest(sc, lambda e, ch: e.delay)
    K = sc.steps
    for i in range(1, sc.N + 1):
        assert (tr.index[i, dist[i] :] == np.arange(dist[i], K + 1)).all()
        raw = np.array([counter(k, int(offsets[i - 1]), drifts[i - 1]) for k in range(K + 1)])
        slips = int(np.count_nonzero(np.diff(raw[dist[i] :]) != 1))
        events = [ev for _, ev in tr.events.get(i, []) if ev.kind != "align"]
        assert len(events) == slips, i
    des = design(sc)
    ref = run_reference(prepare(sc, design=des), "exact", "state")
    assert np.array_equal(ref.network.clock.index, tr.index)
    if run.batched_clocks():
        bat = run_batched(prepare(sc, design=des), "exact", "state")
        assert rel_diff(ref, bat) <= 1e-10


def test_the_done_criteria_runs_hold():
    """The paper's example with offsets (2, -1, 0, 3), clock = "estimate", freshest: final |e|
    below 1e-9 and every agent edge exact by T_i; with +-100 ppm on two agents over 20,000
    steps (batched engine, about 5 s): tracking held and the four re-alignments reported."""
    sc = with_clocks(paper_example(), (2, -1, 0, 3))
    res = simulate(sc)
    assert res.metrics()["final_abs_e"] < 1e-9
    T = res.analysis.T
    assert all(k0 is not None and k0 <= T[i] for (i, _), k0 in res.exactness().items())
    assert res.guarantee().startswith("within the bound, counters aligned from the traffic")
    drift = with_clocks(paper_example(steps=20_000), (2, -1, 0, 3), (100.0, 0, -100.0, 0))
    res = simulate(drift, record="outputs", certify=True)
    assert res.engine == "batched"
    m = res.metrics()
    assert m["final_abs_e"] < 1e-9
    assert np.abs(res.e[200:]).max() < 1e-9  # no bump at a slip
    clock = res.summary()["clock"]
    assert [(r["agent"], r["k"], r["new"] - r["old"]) for r in clock["realignments"]] == [
        (1, 10_000, 1),
        (1, 20_000, 1),
        (3, 10_000, -1),
        (3, 20_000, -1),
    ]


# --------------------------------------------------------------------------- the twins


@SETTINGS
@given(st.data())
def test_the_tracks_and_the_selection_are_the_nodes(data):
    """Random delays, losses and reordering, offsets and drift: the estimators run before the
    run are the nodes' own, and where stamps strictly increase the batched selection on
    clock tracks is the nodes' receivers (ages and true stamps), for freshest and playout."""
    sc = paper_example(steps=80)
    E, K = len(sc.edges), 80
    seed = data.draw(st.integers(0, 10_000))
    rng = np.random.default_rng(seed)
    tau = np.array([e.delay for e in sc.edges])[:, None]
    md = np.maximum(tau + rng.integers(-1, 4, size=(E, K + 1)), 1)
    md[rng.random((E, K + 1)) < data.draw(st.sampled_from([0.0, 0.2]))] = -1
    margin = data.draw(st.integers(0, 3))
    sc = replace(sc, network=Network(defaults=Channel(margin=margin, jitter=2)))
    drifts = rng.choice([0.0, 20000.0, -20000.0], sc.N) if data.draw(st.booleans()) else None
    sc = with_clocks(sc, rng.integers(-3, 4, sc.N), drifts, clock_window=8)
    real = realization_from_delays(sc, md, K)
    des = design(sc)
    for policy in ("freshest", "playout"):
        run = prepare(sc, K, design=des, realization=real, receive=policy)
        ref = run_reference(run, "exact", "state")
        tr = run.clock_tracks
        for name in ("index", "early", "late"):
            assert np.array_equal(getattr(ref.network.clock, name), getattr(tr, name)), name
        if run.batched_clocks():
            sel = run.selection("exact")
            assert np.array_equal(ref.network.age, sel.age), policy
            assert np.array_equal(ref.network.sent, sel.stamp), policy
            bat = run_batched(run, "exact", "state")
            assert rel_diff(ref, bat) <= 1e-10, policy
        else:
            assert "reference engine" in reference_only(run, "exact")


# --------------------------------------------------------------------------- files and refusals


def test_the_clock_keys_read_and_write_back():
    sc = with_clocks(paper_example(), (2, -1, 0, 3), (100.0, 0, -50.5, 0), clock_window=32)
    back = loads_scenario(dump_scenario(sc))
    assert scenario_diff(back, sc) == []
    assert back.protocol.clock == "estimate" and back.agents[2].clock_drift == -50.5
    text = dump_scenario(paper_example())
    assert "clock" not in text.split("[protocol]")[1]  # defaults are not written


@pytest.mark.parametrize(
    "edit, message",
    [
        ('clock = "sundial"', 'protocol.clock: expected "trusted" or "estimate"'),
        ("clock_window = 0", "protocol.clock_window: expected an integer in 1.."),
        (
            'clock = "estimate"\nsend = "shift"',
            'protocol.clock: "estimate" may repeat a stamp when it re-aligns',
        ),
        (
            'clock = "estimate"\nhorizons = "adaptive"',
            'protocol.horizons: "adaptive" needs clock = "trusted"',
        ),
    ],
)
def test_bad_clock_settings_are_one_line(edit, message):
    text = dump_scenario(paper_example()).replace('receive = "freshest"\n', "")
    text = text.replace('send = "full"\n', "")
    text = text.replace("[protocol]\n", f"[protocol]\n{edit}\n")
    with pytest.raises(ScenarioError) as err:
        loads_scenario(text, source="x.toml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_with_nominal_the_clock_setting_changes_nothing():
    """nominal reads no stamps: estimating the counters changes no number, in either engine."""
    sc = with_clocks(paper_example(steps=80), (2, -1, 0, 3), (0.0, 5000.0, 0, 0), "trusted")
    sc = sc.with_protocol(receive="nominal")
    est = sc.with_protocol(clock="estimate")
    for engine in ("reference", "batched"):
        a, b = simulate(sc, engine=engine), simulate(est, engine=engine)
        assert np.array_equal(a.xi, b.xi) and np.array_equal(a.e, b.e), engine
    assert "reads no stamps" in simulate(est).guarantee()


def test_a_drift_out_of_range_names_the_field():
    text = dump_scenario(paper_example()).replace(
        "[[agents]]  # agent 2\n", "[[agents]]  # agent 2\nclock_drift = 2e6\n"
    )
    with pytest.raises(ScenarioError, match=r"agents\[2\]\.clock_drift: expected a number in"):
        loads_scenario(text)


def test_repeated_stamps_run_in_the_reference_engine_only():
    """A slow clock repeats a counter value; trusted, its stamps repeat: the batched engine
    refuses with one line, auto takes the reference engine."""
    sc = with_clocks(paper_example(steps=60), (0, 0, 0, 0), (0.0, -100_000.0, 0, 0), "trusted")
    with pytest.raises(PredsyncError, match="stamps two messages alike.*engine='reference'"):
        simulate(sc, engine="batched")
    res = simulate(sc)
    assert res.engine == "reference"
    assert "drift" in res.guarantee()
    assert res.network.clock.index[2, -1] == counter(60, 0, -100_000.0)
    assert NO_INDEX < 0
