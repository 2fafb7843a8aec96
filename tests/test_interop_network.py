"""The python-control / networkx way in, complete: channels read from the graph, ``network=``,
matrices ``adjacency=W, delays=D``, transfer functions, and labels wherever users meet them.

Each construction is compared with the scenario file that says the same (``scenario_diff`` is
empty and the realizations are equal), a matrix pair with the DiGraph it describes.
"""

from __future__ import annotations

import subprocess
import sys

import control
import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import predsync
from predsync.core.errors import ScenarioError
from predsync.scenario.channels import Channel, Network
from predsync.scenario.files import loads_scenario, scenario_diff
from predsync.simulation.realization import realize

EXO = ([[1.0]], [[-1.0]])


def _sys(a=0.5):
    return control.ss([[a]], [[1.0]], [[1.0]], [[0.0]], 0.05)


TOML = """
name = "scenario"
dt = 0.05
steps = 300
rounding = "ceil"
[exosystem]
name = "lead"
S = [[1.0]]
F = [[-1.0]]
v0 = [1.0]
[[agents]]
name = "a"
A = [[0.5]]
B = [[1.0]]
C = [[1.0]]
[[agents]]
name = "b"
A = [[0.5]]
B = [[1.0]]
C = [[1.0]]
[[edges]]
from = 0
to = 1
delay_s = 0.1
jitter_s = 0.05
loss = 0.05
[[edges]]
from = 1
to = 2
delay = 3
burst = {p_good_to_bad = 0.1, p_bad_to_good = 0.5}
margin = 2
[network]
seed = 9
jitter = 1
"""


def _graph():
    G = nx.DiGraph()
    G.add_edge("lead", "a", delay_s=0.1, jitter_s=0.05, loss=0.05, colour="red")
    G.add_edge("a", "b", delay=3, burst={"p_good_to_bad": 0.1, "p_bad_to_good": 0.5}, margin=2)
    return G


def test_edge_attributes_and_network_build_the_network_they_describe():
    want = loads_scenario(TOML)
    for network in ({"seed": 9, "jitter": 1}, Network(seed=9, defaults=Channel(jitter=1))):
        sc = predsync.from_control(
            {"a": _sys(), "b": _sys()},
            _graph(),
            exosystem=EXO,
            v0=[1.0],
            leader="lead",
            rounding="ceil",
            network=network,
        )
        assert scenario_diff(sc, want) == []
        assert sc.edges[0].channel == want.edges[0].channel and sc.edges[0].channel.loss == 0.05
        np.testing.assert_array_equal(realize(sc, 300).table, realize(want, 300).table)
    # the run sees the network: messages are lost
    res = predsync.simulate(sc)
    assert res.network_summary()["lost_messages"] > 0


def test_bad_channel_attributes_are_named_by_the_edge_labels():
    G = _graph()
    G["a"]["b"]["loss"] = 1.5
    with pytest.raises(ScenarioError) as exc:
        predsync.from_control(
            {"a": _sys(), "b": _sys()}, G, exosystem=EXO, v0=[1.0], leader="lead", rounding="ceil"
        )
    assert "loss: expected a probability in [0, 1), got 1.5 (edge 1 -> 2, a -> b)" in str(exc.value)


def _random_dag(seed: int):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, 7))
    W = np.zeros((N + 1, N + 1))
    D = np.zeros((N + 1, N + 1), dtype=int)
    for i in range(1, N + 1):
        senders = [j for j in range(i) if rng.random() < 0.6] or [int(rng.integers(0, i))]
        for j in senders:
            W[i, j] = float(rng.choice([0.5, 1.0, 2.0]))
            D[i, j] = int(rng.integers(1, 6))
    return N, W, D


@given(st.integers(0, 2**31 - 1))
@settings(max_examples=40, deadline=None)
def test_a_matrix_pair_is_the_scenario_of_its_digraph(seed):
    N, W, D = _random_dag(seed)
    labels = [f"r{i}" for i in range(1, N + 1)]
    agents = {lab: _sys(0.3 + 0.1 * k) for k, lab in enumerate(labels)}
    G = nx.DiGraph()
    nodes = ["L", *labels]
    for i, j in zip(*np.nonzero(W), strict=True):
        G.add_edge(nodes[j], nodes[i], delay=int(D[i, j]), weight=float(W[i, j]))
    a = predsync.from_control(agents, G, exosystem=EXO, v0=[1.0], leader="L")
    b = predsync.from_control(agents, adjacency=W, delays=D, exosystem=EXO, v0=[1.0], leader="L")
    c = predsync.from_control(
        agents, adjacency=W, delays=D.astype(float), exosystem=EXO, v0=[1.0], leader="L"
    )
    assert scenario_diff(a, b) == [] and scenario_diff(a, c) == []
    np.testing.assert_array_equal(b.adjacency(), W)  # the paper's adjacency, given back
    if not (W[W > 0] != 1.0).any():
        d = predsync.from_control(agents, delays=D, exosystem=EXO, v0=[1.0], leader="L")
        assert scenario_diff(a, d) == []


def test_matrices_refused_in_one_line():
    W = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    D = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0]])
    agents = [_sys(), _sys()]
    cases = [
        (dict(adjacency=W.T, delays=D.T), "adjacency[0, 1]: row 0 holds the edges into node 0"),
        (
            dict(adjacency=W, delays=D + np.eye(3, dtype=int)[::-1] * 0 + np.diag([0, 0, 4])),
            "delays[2, 2]: 4 for no edge",
        ),
        (dict(adjacency=W, delays=np.where(W > 0, 0, 0)), "delays[1, 0]: expected the delay"),
        (dict(adjacency=W[:2, :2], delays=D[:2, :2]), "adjacency: expected a 3x3 matrix"),
        (dict(adjacency=W), "delays: required with adjacency="),
        (dict(adjacency=W, delays=D * 1.5), "not a whole number of steps"),
        (dict(adjacency=W, delays=D, graph=[(0, 1, 2)]), "graph: expected a graph or adjacency="),
    ]
    for kw, needle in cases:
        graph = kw.pop("graph", None)
        with pytest.raises(ScenarioError) as exc:
            predsync.from_control(agents, graph, exosystem=EXO, v0=[1.0], **kw)
        assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)
    with pytest.raises(
        ScenarioError, match=r"graph: a numpy array \(3x3\).*adjacency=W and delays=D"
    ):
        predsync.from_control(agents, D, exosystem=EXO, v0=[1.0])


def test_from_numpy_array_users_are_told_when_one_attribute_is_weight_and_delay():
    D = np.array([[0, 0, 0], [2, 0, 0], [0, 4, 0]])
    G = nx.from_numpy_array(D.T, create_using=nx.DiGraph)  # M[u, v] = edge u -> v
    agents = [_sys(), _sys()]
    with pytest.raises(ScenarioError) as exc:
        predsync.from_control(agents, G, exosystem=EXO, v0=[1.0], delay="weight")
    assert "delay='weight' and weight='weight' name the same edge attribute" in str(exc.value)
    sc = predsync.from_control(agents, G, exosystem=EXO, v0=[1.0], delay="weight", weight=None)
    assert sc.delays() == {(0, 1): 2, (1, 2): 4} and set(sc.weights().values()) == {1.0}
    assert predsync.design(sc).beta == 1.0  # unit weights: 2 / (1 + 1)


def test_transfer_functions_are_agents_like_their_realizations():
    G = control.tf([1.0], [1.0, 3.0, 2.0])  # continuous: 1 / ((s + 1)(s + 2))
    H = control.tf([0.5], [1.0, -0.4], 0.05)  # discrete
    a = predsync.from_control([G, H], [(0, 1, 2), (1, 2, 1)], exosystem=EXO, v0=[1.0], dt=0.05)
    b = predsync.from_control(
        [control.ss(G), control.ss(H)], [(0, 1, 2), (1, 2, 1)], exosystem=EXO, v0=[1.0], dt=0.05
    )
    assert scenario_diff(a, b) == [] and a.agent(1).continuous and not a.agent(2).continuous
    with pytest.raises(ScenarioError, match=r"agents\[1\]\.D: expected zero feedthrough"):
        predsync.from_control(
            [control.tf([1.0, 1.0], [1.0, 2.0])], [(0, 1, 2)], exosystem=EXO, v0=[1.0], dt=0.05
        )


def test_labels_where_users_meet_them(tmp_path):
    G = nx.DiGraph(
        [("lead", "a", {"delay": 2}), ("a", "b", {"delay": 3}), ("b", "c", {"delay": 1})]
    )
    agents = {k: _sys() for k in "abc"}
    sc = predsync.from_control(agents, G, exosystem=EXO, v0=[1.0], leader="lead", steps=40)
    assert sc.labels() == {0: "lead", 1: "a", 2: "b", 3: "c"}
    res = predsync.simulate(sc)
    ex = res.exactness()
    assert set(ex) == {(1, 2), (2, 3)}
    assert res.exactness(labels=True) == {("a", "b"): ex[(1, 2)], ("b", "c"): ex[(2, 3)]}
    ds = res.to_dataset()
    assert list(ds.edge_from_label.values) == ["lead", "a", "b"]
    assert list(ds.edge_to_label.values) == ["a", "b", "c"]
    res.to_csv(tmp_path / "r.csv")
    import pandas as pd

    df = pd.read_csv(tmp_path / "r.csv")
    assert list(df.agent[:3]) == ["a", "b", "c"] and list(df.agent_number[:3]) == [1, 2, 3]
    assert {"reference", "e", "y"} <= set(df.columns)
    # a cycle is named by its labels; make_acyclic says which labelled edge it drops
    G.add_edge("c", "a", delay=1)
    with pytest.raises(
        ScenarioError, match=r"found the cycle 1 -> 2 -> 3 -> 1 \(a -> b -> c -> a\)"
    ):
        predsync.from_control(agents, G, exosystem=EXO, v0=[1.0], leader="lead")
    cyc = predsync.from_control(
        agents, G, exosystem=EXO, v0=[1.0], leader="lead", allow_cycles=True
    )
    _, dropped = predsync.make_acyclic(cyc)
    assert dropped == [
        (
            (3, 1),
            "closes the cycle 1 -> 2 -> 3 -> 1 (a -> b -> c -> a) (a back "
            "edge of the depth-first search from node 0)",
        )
    ]
    path = tmp_path / "cyc.toml"
    path.write_text(cyc.to_toml())
    out = subprocess.run(
        [sys.executable, "-m", "predsync", "analyze", str(path), "--make-acyclic"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "  3 -> 1 (c -> a): closes the cycle" in out.stdout
    text = subprocess.run(
        [
            sys.executable,
            "-m",
            "predsync",
            "run",
            str(tmp_path / "cyc.acyclic.toml"),
            "--steps",
            "40",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    assert "1->2            2     2  (a -> b)" in text
