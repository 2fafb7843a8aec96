"""Horizons re-planned online (docs/networks.md#horizons-re-planned-online) and bounds learned
from a run (docs/networks.md#bounds-learned-from-a-run).

Independent checks: before the first raise the adaptive run (reference engine, nodes
exchanging window requests) equals the fixed one (batched engine) to 1e-10; after the last
request reached its sender ``t_R``, no edge fills from ``t_R + tau_bar'`` on and every changed
edge is exact again by ``t_R + T'_i`` (``T'`` the longest paths in the raised bounds, computed
by networkx); the bound learned from a realization against a brute-force search over bounds
with the selection of each; the scenario written by ``--learn-bounds`` against a rerun.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Change, Channel, Network, edge_channels
from predsync.scenario.files import dump_scenario, load_scenario, loads_scenario, scenario_diff
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.simulation.engines.batched import run_batched
from predsync.simulation.engines.reference import run_reference
from predsync.simulation.prepared import prepare
from predsync.simulation.realization import realize
from predsync.simulation.selection import _select_chunk, learned_bounds
from predsync.simulation.simulate import simulate
from predsync.theory.design import design

SETTINGS = settings(
    max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


def changed(sc, edge, step, delta):
    """``sc`` with a route change of ``delta`` steps at ``step`` on ``edge``."""
    edges = tuple(
        replace(e, channel=Channel(changes=(Change(step, delay_step=delta),)))
        if (e.source, e.target) == edge
        else e
        for e in sc.edges
    )
    return replace(sc, edges=edges)


def longest(sc, bounds) -> dict[int, int]:
    """``T_i``: the longest path from node 0 in the bounds ``{(j, i): tau_bar}``."""
    g = nx.DiGraph()
    for (j, i), b in bounds.items():
        g.add_edge(j, i, w=b)
    T = {0: 0}
    for n in nx.topological_sort(g):
        if n:
            T[n] = max(T[j] + g[j][n]["w"] for j in g.predecessors(n))
    return T


def test_the_changes_key_reads_writes_and_realizes():
    sc = changed(paper_example(steps=200), (1, 4), 150, 4)
    back = loads_scenario(dump_scenario(sc))
    assert scenario_diff(back, sc) == []
    md = realize(back).message_delay[4]
    assert (md[:150] == 3).all() and (md[150:] == 7).all()
    text = dump_scenario(paper_example()).replace(
        "[protocol]", "[network]\nchanges = [{step = 10, true_delay = 9}]\n\n[protocol]"
    )
    net = loads_scenario(text)
    assert all(ch.changes == ((10, 9),) for ch in edge_channels(net))
    bad = text.replace("true_delay = 9", "true_delay = 9, delay_step = 1")
    with pytest.raises(Exception, match=r"network.changes\[0\]: expected exactly one of"):
        loads_scenario(bad)


def test_the_done_criterion_route_change():
    """+4 steps at k = 150 on 1->4 of the paper's example: adaptive re-plans the bound to 7
    and is exact again, final |e| < 1e-9; fixed fills to the end."""
    sc = changed(paper_example(), (1, 4), 150, 4)
    ad = simulate(sc.with_protocol(horizons="adaptive"))
    fx = simulate(sc)
    assert ad.engine == "reference" and fx.engine == "batched"
    assert ad.metrics()["final_abs_e"] < 1e-9
    h = ad.summary()["horizons"]["changes"]["1->4"]
    assert h["raised"][0]["bound"] == [3, 7] and h["exact_again_from"] == 166
    assert "exact again from k = 166" in ad.guarantee()
    fills = fx.network.fills()[:, 4]
    assert fills[153:].all() and not fills[:153].any()  # to the end of the run
    assert fx.summary()["suggested_bound"] == {"1->4": 7}


@st.composite
def route_changes(draw):
    seed = draw(st.integers(0, 10_000))
    N = draw(st.integers(2, 6))
    sc = random_scenario(
        N=N, depth=draw(st.integers(1, min(3, N))), delay_range=(1, 4), seed=seed, steps=150
    )
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    edge = draw(st.sampled_from([(e.source, e.target) for e in sc.edges]))
    return changed(sc, edge, draw(st.integers(10, 40)), draw(st.integers(1, 8))), edge


@SETTINGS
@given(route_changes(), st.integers(0, 4))
def test_re_planned_horizons_are_exact_again_by_the_bound_of_the_docs(case, adapt_after):
    sc, edge = case
    sc = sc.with_protocol(horizons="adaptive", adapt_after=adapt_after)
    des = design(sc)
    ad = run_reference(prepare(sc, design=des), "exact", "state")
    fx = run_batched(prepare(sc.with_protocol(horizons="fixed"), design=des), "exact", "state")
    net = ad.network
    rec = net.adaptive
    raises = rec.raises.get(edge)
    assert raises, "the changed edge was raised"
    t_d = raises[0][0]
    # before the first raise: the fixed run
    for a, b in ((ad.xi, fx.xi), (ad.e, fx.e), (ad.v, fx.v)):
        assert np.abs(a[: t_d + 1] - b[: t_d + 1]).max() <= 1e-10 * (1 + np.abs(b).max())
    bounds = {e: ch.bound for e, ch in zip(net.realization.edges, net.channels, strict=True)}
    for e, changes in rec.raises.items():
        bounds[e] = changes[-1][1].new_bound
    ch = dict(zip(net.realization.edges, net.channels, strict=True))[edge]
    assert bounds[edge] >= ch.base_at(10**9)  # the new delay is covered
    delays = {e: c.delay for e, c in zip(net.realization.edges, net.channels, strict=True)}
    t_R = rec.requests_done(delays)
    fills = net.fills()
    for n, e in enumerate(net.realization.edges):
        assert not fills[t_R + bounds[e] :, n].any(), e
    T_new = longest(sc, bounds)
    for e in rec.changed():
        again = net.exact_again_from(e)
        assert again is not None and again <= t_R + T_new[e[1]], (e, again, t_R, T_new)
    for (i, r), k0 in ad.exactness().items():
        assert k0 is not None and k0 <= max(t_R + T_new[i], ad.analysis.T[i]), (i, r)


def test_adaptive_horizons_run_in_the_reference_engine():
    sc = changed(paper_example(steps=60), (1, 4), 20, 2).with_protocol(horizons="adaptive")
    with pytest.raises(PredsyncError, match="horizons: .adaptive. re-plans.*engine='reference'"):
        simulate(sc, engine="batched")
    # the other methods have no horizon: both engines run them
    assert simulate(sc, method="propagated").engine == "batched"


# --------------------------------------------------------------------------- bounds learned


@settings(max_examples=15, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.integers(0, 4), st.sampled_from([0.0, 0.2, 0.5]))
def test_the_bound_learned_is_the_smallest_that_covers_the_run(seed, jitter, loss):
    """Brute force: for every bound B, the freshest selection with tau_bar = B has ages in
    tau..B from k = B on; the learned bound is the smallest such B, and a rerun with it is
    within the bound (freshest and playout)."""
    sc = paper_example(steps=80)
    sc = replace(sc, network=Network(seed=seed, defaults=Channel(jitter=jitter, loss=loss)))
    sc = replace(sc, edges=tuple(replace(e, channel=Channel(bound=e.delay)) for e in sc.edges))
    real = realize(sc)
    chans = edge_channels(sc)
    _, learned = learned_bounds(real, chans)
    K = real.steps
    md = real.message_delay
    for n, ch in enumerate(chans):
        best = K + 1
        for B in range(ch.delay, K + 1):
            _, age = _select_chunk(
                md[n : n + 1], np.array([ch.delay]), np.array([B]), np.zeros(1), np.zeros(1),
                "freshest",
            )  # fmt: skip
            a = age[0][B:]
            if ((a >= ch.delay) & (a <= B)).all():
                best = B
                break
        assert learned[n] == best, (n, learned[n], best)
    covered = tuple(
        replace(e, channel=Channel(bound=int(b))) if b <= K else e
        for e, b in zip(sc.edges, learned, strict=True)
    )
    sc2 = replace(sc, edges=covered)
    for policy in ("freshest", "playout"):
        res = simulate(sc2, receive=policy, realization=real)
        if (learned <= K).all():
            assert res.network.within_bound(), policy


def test_learn_bounds_writes_a_scenario_that_covers_the_run(tmp_path):
    sc = changed(paper_example(), (1, 4), 150, 4)
    src = tmp_path / "route.toml"
    src.write_text(dump_scenario(sc))
    out = tmp_path / "learned.toml"
    cmd = [sys.executable, "-m", "predsync", "run", str(src)]
    got = subprocess.run([*cmd, "--learn-bounds", "--out-scenario", str(out), "--json"],
                         capture_output=True, text=True)  # fmt: skip
    assert got.returncode == 0, got.stderr
    s = json.loads(got.stdout)
    assert s["suggested_bound"] == {"1->4": 7}
    assert s["bound_suggestions"] == [
        "1->4: ages up to 7 > tau_bar 3; bound = 7 (margin = 4) would have covered this run"
    ]
    learned = load_scenario(out)
    assert [ch.bound for ch in edge_channels(learned)] == [4, 5, 6, 11, 7, 10, 12]
    assert simulate(learned).network.within_bound()
    before = src.read_text()
    same = subprocess.run([*cmd, "--learn-bounds", "--out-scenario", str(src)],
                          capture_output=True, text=True)  # fmt: skip
    assert same.returncode == 2 and src.read_text() == before
    assert same.stderr.count("\n") == 1 and "refusing to overwrite" in same.stderr
    alone = subprocess.run([*cmd, "--learn-bounds"], capture_output=True, text=True)
    assert alone.returncode == 2 and "--out-scenario" in alone.stderr
    # analyze --realization: the same sentence from a saved realization
    nc = tmp_path / "run.nc"
    assert subprocess.run([*cmd, "--out", str(nc), "--quiet"]).returncode == 0
    an = subprocess.run(
        [sys.executable, "-m", "predsync", "analyze", str(src), "--realization", str(nc)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert an.returncode == 0, an.stderr
    assert s["bound_suggestions"][0] in an.stdout
