"""Network numbers (Definition 1, Lemma 1, Table 1) against brute-force path enumeration.

Every expected number here comes from enumerating all directed paths with a plain
depth-first search written in this file, never from predsync.theory.analysis itself.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from predsync.core.errors import ScenarioError
from predsync.scenario import graph
from predsync.scenario.builtin import PAPER_DELAYS
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario
from predsync.theory import analysis
from predsync.theory.design import coupling_rho, spectral_radius, weighted_in_degrees

# --------------------------------------------------------------------------- brute force


def succ_map(delays):
    out = {}
    for (j, i), tau in delays.items():
        out.setdefault(j, []).append((i, tau))
    return out


def paths_from(delays, start):
    """Every directed path starting at ``start`` (the trivial one included) as
    (nodes, total delay); the graph must be a DAG."""
    out = succ_map(delays)
    found = []

    def dfs(node, nodes, weight):
        found.append((nodes, weight))
        for r, tau in out.get(node, []):
            assert r not in nodes, "not a DAG"
            dfs(r, [*nodes, r], weight + tau)

    dfs(start, [start], 0)
    return found


def bf_all_nodes(delays, N):
    return range(N + 1)


def bf_w(delays, N):
    """w_i = max over paths pi from i of w(pi) - L(pi) (docs/theory.md#horizon)."""
    return {
        i: max(wt - (len(nodes) - 1) for nodes, wt in paths_from(delays, i))
        for i in bf_all_nodes(delays, N)
    }


def bf_w_to(delays, N, target):
    """Definition 1: w_{i,target} = max over paths i -> target of w - L (None if no path)."""
    res = {}
    for i in bf_all_nodes(delays, N):
        vals = [wt - (len(nodes) - 1) for nodes, wt in paths_from(delays, i) if nodes[-1] == target]
        res[i] = max(vals) if vals else None
    return res


def bf_T(delays, N):
    """T_i = max over paths 0 -> i of w(pi) (Lemma 1); only nodes reachable from 0."""
    T = {}
    for nodes, wt in paths_from(delays, 0):
        T[nodes[-1]] = max(T.get(nodes[-1], -1), wt)
    return T


def bf_L_max(delays, N):
    return max(
        len(nodes) - 1 for s in bf_all_nodes(delays, N) for nodes, _ in paths_from(delays, s)
    )


def bf_load(delays, N, q):
    w = bf_w(delays, N)
    received = dict.fromkeys(range(N + 1), 0)
    sent = dict.fromkeys(range(N + 1), 0)
    for j, i in delays:
        received[i] += w[i] + 1  # every edge (j, i) carries P_{j,i} = {0..w_i}
        sent[j] += w[i] + 1
    total = sum(received.values())
    E = len(delays)
    return {
        "received": received,
        "sent": sent,
        "full_window_arrays": total,
        "C_max": q * total,
        "C_bound": q * E * (1 + (max(delays.values()) - 1) * bf_L_max(delays, N)),
        "shift_register": q * E,
    }


# --------------------------------------------------------------------------- strategies


@st.composite
def random_dags(draw, max_agents=7, max_delay=8):
    """A DAG on 0..N in which every agent is reachable from 0; the agents' labels are
    shuffled so the index order is not a topological order; several sinks and agents
    without a path to agent N are common."""
    N = draw(st.integers(1, max_agents))
    perm = draw(st.permutations(range(1, N + 1)))
    order = [0, *perm]  # a topological order of the labels
    delays = {}
    for pos in range(1, N + 1):
        # one edge from an earlier node keeps every agent reachable from 0
        src = draw(st.integers(0, pos - 1))
        delays[(order[src], order[pos])] = draw(st.integers(1, max_delay))
        for other in range(pos):
            if other != src and draw(st.integers(0, 3)) == 0:
                delays[(order[other], order[pos])] = draw(st.integers(1, max_delay))
    return N, delays


@st.composite
def random_digraphs(draw, max_agents=6, max_delay=6):
    """A digraph on 0..N (no edges into 0, no self-loops, every agent reachable from 0),
    cyclic most of the time."""
    N = draw(st.integers(2, max_agents))
    perm = draw(st.permutations(range(1, N + 1)))
    order = [0, *perm]
    delays = {}
    for pos in range(1, N + 1):
        src = draw(st.integers(0, pos - 1))
        delays[(order[src], order[pos])] = draw(st.integers(1, max_delay))
    extra = draw(
        st.lists(st.tuples(st.integers(1, N), st.integers(1, N), st.integers(1, max_delay)),
                 max_size=3 * N)
    )  # fmt: skip
    for j, i, tau in extra:
        if j != i:
            delays.setdefault((j, i), tau)
    return N, delays


# --------------------------------------------------------------------------- the paper's example


def test_paper_example_numbers_from_brute_force():
    N, q = 4, 2
    w_bf = bf_w(PAPER_DELAYS, N)
    T_bf = bf_T(PAPER_DELAYS, N)
    load_bf = bf_load(PAPER_DELAYS, N, q)
    net = analysis.analyze_network(PAPER_DELAYS, q, N)
    # predsync agrees with the path enumeration ...
    assert net.w == w_bf
    assert net.T == T_bf
    assert net.windows == {e: w_bf[e[1]] for e in PAPER_DELAYS}
    for key in ("full_window_arrays", "C_max", "C_bound", "shift_register", "received", "sent"):
        assert net.load[key] == load_bf[key], key
    # ... and the enumeration gives the numbers the docs quote
    assert {i: w_bf[i] for i in range(1, 5)} == {1: 21, 2: 9, 3: 11, 4: 0}
    assert {i: T_bf[i] for i in range(1, 5)} == {1: 4, 2: 10, 3: 15, 4: 27}
    assert (load_bf["full_window_arrays"], load_bf["C_max"]) == (57, 114)
    assert (load_bf["C_bound"], load_bf["shift_register"]) == (476, 14)


def test_paper_agent1_horizon_is_path_1_3_4_not_1_2_4():
    """Section 6.1 says P_{0,1} = {0..tau12 + tau24 - 2} = {0..14} (path (1,2,4));
    Definition 1 gives the maximum over all paths 1 -> 4, which is (1,3,4): 21."""
    tau = PAPER_DELAYS
    by_path = {
        tuple(nodes): wt - (len(nodes) - 1) for nodes, wt in paths_from(tau, 1) if nodes[-1] == 4
    }
    assert by_path == {(1, 2, 4): 14, (1, 3, 4): 21, (1, 4): 2}
    assert tau[(1, 2)] + tau[(2, 4)] - 2 == 14
    assert analysis.horizons(tau)[1] == max(by_path.values()) == 21
    # eq. (21) for Xi_{1,3,s}, s in P_{1,3} = {0..w_3}, reads Upsilon_{1, tau13 + s - 1}:
    w3 = analysis.horizons(tau)[3]
    assert tau[(1, 3)] + w3 - 1 == 21 > 14


def test_paper_layers_and_order():
    assert analysis.topological_order(PAPER_DELAYS) == [0, 1, 2, 3, 4]
    assert analysis.layers(PAPER_DELAYS) == {0: 0, 1: 1, 2: 2, 3: 2, 4: 3}
    assert analysis.longest_path_edges(PAPER_DELAYS) == bf_L_max(PAPER_DELAYS, 4) == 3


def test_paper_example_has_no_edge_2_to_3():
    """Section 2 assumes one agent per layer, a_{i,i-1} > 0; the example has a_{3,2} = 0
    (agents 2 and 3 share a layer). Definition 1 still applies there because every path
    extends to agent 4 (its only sink)."""
    assert (2, 3) not in PAPER_DELAYS
    sinks = {n for n in range(5) if not any(j == n for j, _ in PAPER_DELAYS)}
    assert sinks == {4}
    assert bf_w_to(PAPER_DELAYS, 4, 4) == bf_w(PAPER_DELAYS, 4)


def test_table1_counts_in_neighbours_not_weights():
    """Table 1's d_i^- is the number of in-neighbours (arrays on the wire); Lemma 2's
    H + D_0 has the weighted in-degree on its diagonal. They agree only for unit weights."""
    N, delays = 4, PAPER_DELAYS
    weights = {e: 0.5 + k for k, e in enumerate(sorted(delays))}
    sc = _scenario(N, delays, weights)
    load = analysis.comm_load(delays, 2, range(N + 1))
    w = bf_w(delays, N)
    count = {i: sum(1 for (_j, r) in delays if r == i) for i in range(1, N + 1)}
    assert {i: load["received"][i] for i in count} == {i: count[i] * (w[i] + 1) for i in count}
    weighted = weighted_in_degrees(sc)
    diag = np.diag(sc.laplacian())[1:]
    np.testing.assert_allclose(weighted, diag)
    assert not np.allclose(weighted, [count[i] for i in range(1, N + 1)])


def test_lemma2_exact_from_max_T_not_T_N():
    """Lemma 2's proof uses T_N >= T_i + tau_{i,r} (from a_{l,l-1} > 0). On a DAG whose
    sinks are not all agent N, the last compensation term becomes exact at
    max over edges of T_j + tau_{j,i} = max_i T_i, which can exceed T_N."""
    delays = {(0, 1): 2, (1, 2): 9, (1, 3): 2, (3, 4): 2}
    T = bf_T(delays, 4)
    last_exact = max(T[j] + tau for (j, _i), tau in delays.items())
    assert T[4] == 6 < last_exact == max(T.values()) == 11
    assert analysis.analyze_network(delays, 1, 4).T_max == 11


# --------------------------------------------------------------------------- random DAGs


SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(random_dags())
@example((4, {(0, 1): 3, (1, 2): 2, (1, 3): 5, (0, 4): 1}))  # sinks 2, 3, 4; 2, 3 miss agent 4
@example((3, {(0, 3): 2, (3, 1): 4, (3, 2): 7}))  # index order is not topological
def test_horizons_T_windows_match_brute_force(dag):
    N, delays = dag
    nodes = range(N + 1)
    w_bf = bf_w(delays, N)
    assert analysis.horizons(delays, nodes) == w_bf
    assert analysis.exact_from(delays, nodes) == bf_T(delays, N)
    assert analysis.windows(delays, nodes) == {e: w_bf[e[1]] for e in sorted(delays)}
    H_bf = {
        n: max((tau + w_bf[r] for (j, r), tau in delays.items() if j == n), default=0)
        for n in nodes
    }
    assert analysis.prediction_lengths(delays, nodes) == H_bf
    load = analysis.comm_load(delays, 3, nodes)
    for key, value in bf_load(delays, N, 3).items():
        assert load[key] == value, key


@SETTINGS
@given(random_dags())
def test_lemma1_condition_on_every_edge(dag):
    """Lemma 1's proof needs tau_{i,r} + w_r - 1 <= w_i on every edge (i, r), with
    equality on at least one out-edge of every non-sink."""
    N, delays = dag
    w = analysis.horizons(delays, range(N + 1))
    for (i, r), tau in delays.items():
        assert tau + w[r] - 1 <= w[i]
    for i in range(N + 1):
        outs = [tau + w[r] - 1 for (j, r), tau in delays.items() if j == i]
        assert w[i] == max(outs, default=0)


@SETTINGS
@given(random_dags())
def test_definition1_equals_general_horizon_when_every_path_reaches_N(dag):
    """Add a_{i,i-1} > 0 along a topological order ending at agent N (the paper's
    single-agent layers): every path then extends to N and Definition 1's w_{i,N}
    (a maximum over paths to N only) equals the general-DAG w_i."""
    N, delays = dag
    order = analysis.topological_order(delays, range(N + 1))
    last = order[-1]
    chained = dict(delays)
    for a, b in zip(order[:-1], order[1:], strict=True):
        chained.setdefault((a, b), 1)
    w = analysis.horizons(chained, range(N + 1))
    w_to_last = bf_w_to(chained, N, last)
    for i in range(N + 1):
        assert w_to_last[i] == w[i]


def test_definition1_is_short_or_undefined_when_paths_miss_N():
    """Sinks other than agent N: Definition 1's w_{i,N} is undefined (no path) or smaller
    than what Lemma 1 needs."""
    delays = {(0, 1): 2, (1, 2): 9, (1, 3): 2, (3, 4): 2}  # agent 2 is a sink, not N = 4
    w_to_N = bf_w_to(delays, 4, 4)
    w = analysis.horizons(delays, range(5))
    assert w_to_N[2] is None  # no path 2 -> 4: Definition 1 undefined
    assert w_to_N[1] == 2 < w[1] == 8  # Definition 1 would give {0..2}; edge (1,2) needs 8
    assert delays[(1, 2)] + w[2] - 1 == 8


# --------------------------------------------------------------------------- cycles


def test_find_cycle_and_refusal():
    cyc = {(0, 1): 1, (1, 2): 1, (2, 3): 1, (3, 1): 1}
    found = graph.find_cycle(cyc)
    assert found is not None and sorted(found) == [1, 2, 3]
    with pytest.raises(ScenarioError, match="--make-acyclic"):
        analysis.horizons(cyc)


@SETTINGS
@given(random_digraphs())
def test_acyclic_subgraph_is_dag_and_keeps_reachability(digraph):
    N, delays = digraph
    kept, dropped = graph.acyclic_subgraph(delays, range(N + 1))
    g = nx.DiGraph(list(delays))
    g.add_nodes_from(range(N + 1))
    h = nx.DiGraph(list(kept))
    h.add_nodes_from(range(N + 1))
    assert nx.is_directed_acyclic_graph(h)
    assert set(kept) | {e for e, _ in dropped} == set(delays)
    assert not set(kept) & {e for e, _ in dropped}
    assert all(kept[e] == delays[e] for e in kept)
    assert nx.descendants(h, 0) == nx.descendants(g, 0) == set(range(1, N + 1))
    # an edge on no cycle is never dropped: both ends in one strongly connected component
    comp = {n: c for c, scc in enumerate(nx.strongly_connected_components(g)) for n in scc}
    for (j, i), reason in dropped:
        assert comp[j] == comp[i]
        # the reason names a real cycle of the input closed by (j, i)
        cyc = [int(x) for x in reason.split("closes the cycle ")[1].split(" (")[0].split(" -> ")]
        assert cyc[0] == cyc[-1] == i and cyc[-2] == j
        assert all(g.has_edge(a, b) for a, b in zip(cyc[:-1], cyc[1:], strict=True))
    if nx.is_directed_acyclic_graph(g):
        assert dropped == [] and kept == delays


# --------------------------------------------------------------------------- Lemma 2


def _scenario(N, delays, weights):
    ag = Agent(A=np.array([[0.5]]), B=np.array([[1.0]]), C=np.array([[1.0]]))
    return Scenario(
        name="t",
        steps=10,
        exosystem=Exosystem(S=np.eye(1), F=-np.eye(1), v0=np.ones(1)),
        agents=(ag,) * N,
        edges=tuple(Edge(j, i, tau, weights[(j, i)]) for (j, i), tau in delays.items()),
        protocol=Protocol(),
    )


@SETTINGS
@given(
    random_dags(),
    st.lists(st.floats(0.1, 5.0), min_size=40, max_size=40),
    st.floats(-1.0, 2.0),
)
def test_rho_diagonal_formula_equals_explicit_matrix(dag, ws, beta):
    """rho(I - beta (H + D_0)) from the diagonal 1 - beta d_i (docs/theory.md#lemma-2) equals the
    spectral radius of the explicit matrix built from the weighted Laplacian."""
    N, delays = dag
    weights = {e: ws[k % len(ws)] for k, e in enumerate(sorted(delays))}
    sc = _scenario(N, delays, weights)
    # H + D_0 is the lower-right block of the Laplacian L = D - A (Section 2)
    A = np.zeros((N + 1, N + 1))
    for (j, i), a in weights.items():
        A[i, j] = a
    lap = np.diag(A.sum(axis=1)) - A
    np.testing.assert_allclose(lap, sc.laplacian())
    M = np.eye(N) - beta * lap[1:, 1:]
    explicit = float(np.max(np.abs(np.linalg.eigvals(M))))
    formula = coupling_rho(weighted_in_degrees(sc), beta)
    assert formula == pytest.approx(explicit, rel=1e-9, abs=1e-9)
    assert spectral_radius(M) == pytest.approx(explicit, rel=1e-12)
