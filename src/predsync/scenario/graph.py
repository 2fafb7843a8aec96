"""The scenario's graph: directed cycles and an acyclic subgraph (Assumption 1).

The edge delays as a mapping ``{(j, i): tau_{j,i}}`` (an edge ``(j, i)`` means *i receives
from j*), node 0 being the exosystem. Validation needs these (a scenario must be a DAG);
the graph numbers of a DAG -- horizons, exactness times, windows, load -- are the theory's
(:mod:`predsync.theory.analysis`).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING

from predsync.core.errors import ScenarioError

if TYPE_CHECKING:  # networkx is imported where a graph object is built (import time)
    import networkx as nx

__all__ = [
    "Delays",
    "delay_graph",
    "kahn_order",
    "dag_order",
    "cycle_message",
    "path_text",
    "find_cycle",
    "acyclic_subgraph",
]

Delays = Mapping[tuple[int, int], int]


def delay_graph(delays: Delays, nodes: Iterable[int] | None = None) -> nx.DiGraph:
    """A networkx ``DiGraph`` with edge attribute ``delay``.

    Examples
    --------
    >>> g = delay_graph({(0, 1): 2, (1, 2): 3})
    >>> sorted(g.edges(data="delay"))
    [(0, 1, 2), (1, 2, 3)]
    """
    import networkx as nx

    g: nx.DiGraph[int] = nx.DiGraph()
    if nodes is not None:
        g.add_nodes_from(nodes)
    for (j, i), tau in delays.items():
        g.add_edge(int(j), int(i), delay=int(tau))
    return g


def kahn_order(delays: Delays, nodes: Iterable[int] | None = None) -> tuple[list[int], int]:
    """Kahn's algorithm, the smallest ready node first: ``(order, number of nodes)``.

    The order is that of ``networkx.lexicographical_topological_sort`` (checked on random
    graphs in tests/test_imports.py); it is shorter than the number of nodes exactly when
    the graph has a directed cycle. Plain Python, so that loading and analysing a scenario
    does not import networkx.
    """
    indeg: dict[int, int] = dict.fromkeys((int(n) for n in nodes), 0) if nodes is not None else {}
    succ: dict[int, list[int]] = {}
    for j, i in delays:
        j, i = int(j), int(i)
        indeg.setdefault(j, 0)
        indeg[i] = indeg.get(i, 0) + 1
        succ.setdefault(j, []).append(i)
    ready = [n for n, d in indeg.items() if d == 0]
    heapq.heapify(ready)
    order: list[int] = []
    while ready:
        n = heapq.heappop(ready)
        order.append(n)
        for i in succ.get(n, ()):
            indeg[i] -= 1
            if indeg[i] == 0:
                heapq.heappush(ready, i)
    return order, len(indeg)


def dag_order(delays: Delays, nodes: Iterable[int] | None = None) -> list[int]:
    order, n_nodes = kahn_order(delays, nodes)
    if len(order) < n_nodes:
        raise ScenarioError(cycle_message(find_cycle(delays) or []))
    return order


def path_text(nodes: Sequence[int], labels: Mapping[int, str] | None = None) -> str:
    """``1 -> 2 -> 1``, with the nodes' labels after it when there are any:
    ``1 -> 2 -> 1 (a -> b -> a)``.

    Examples
    --------
    >>> path_text([0, 2, 1]), path_text([0, 2, 1], {0: "lead", 1: "a", 2: "b"})
    ('0 -> 2 -> 1', '0 -> 2 -> 1 (lead -> b -> a)')
    """
    text = " -> ".join(str(n) for n in nodes)
    if labels and any(n in labels for n in nodes):
        text += " (" + " -> ".join(labels.get(n, str(n)) for n in nodes) + ")"
    return text


def cycle_message(cycle: list[int], labels: Mapping[int, str] | None = None) -> str:
    """The one-line refusal of a cyclic graph (Assumption 1), naming the cycle (and its nodes'
    labels)."""
    path = path_text(cycle + cycle[:1], labels)
    return (
        f"edges: expected a directed acyclic graph (Assumption 1), found the cycle {path}; "
        "use `predsync analyze --make-acyclic` (API: load or build with allow_cycles=True, then "
        "predsync.make_acyclic) to keep an acyclic subgraph"
    )


def find_cycle(delays: Delays) -> list[int] | None:
    """One directed cycle as a node list, or ``None`` for a DAG.

    Examples
    --------
    >>> find_cycle({(0, 1): 1, (1, 2): 1, (2, 1): 1})
    [1, 2]
    >>> find_cycle({(0, 1): 1}) is None
    True
    """
    order, n_nodes = kahn_order(delays)
    if len(order) == n_nodes:
        return None
    import networkx as nx  # only for a cyclic graph: which cycle is named stays networkx's

    g = delay_graph(delays)
    try:
        edges = nx.find_cycle(g, orientation="original")
    except nx.NetworkXNoCycle:
        return None
    return [int(u) for u, _v, *_ in edges]


def acyclic_subgraph(
    delays: Delays, nodes: Iterable[int] | None = None, labels: Mapping[int, str] | None = None
) -> tuple[dict[tuple[int, int], int], list[tuple[tuple[int, int], str]]]:
    """Keep an acyclic subgraph in which every node reachable from 0 stays reachable.

    Implements the Remark after the one on directed cycles ("select an acyclic
    subgraph that preserves the required information flow"). A depth-first search
    from node 0 (then from any node it did not reach), visiting successors in
    increasing index, classifies the edges; only its *back edges* (to a node on the
    current search path) are dropped. A digraph is acyclic iff a depth-first search
    finds no back edge, and the search tree is kept whole, so the result is a DAG in
    which every node reachable from node 0 stays reachable. Tree, forward and cross
    edges are all kept, so an edge that lies on no cycle is never dropped. A DAG is
    returned unchanged.

    Returns
    -------
    kept : dict
        ``{(j, i): tau}`` of the kept edges.
    dropped : list of ((j, i), reason)
        Sorted by edge; the reason names a cycle of the input that the edge closes.

    Examples
    --------
    >>> kept, dropped = acyclic_subgraph({(0, 1): 1, (1, 2): 1, (2, 1): 1})
    >>> sorted(kept)
    [(0, 1), (1, 2)]
    >>> dropped
    [((2, 1), 'closes the cycle 1 -> 2 -> 1 (a back edge of the depth-first search from node 0)')]
    """
    if find_cycle(delays) is None:
        return dict(delays), []
    g = delay_graph(delays, nodes)
    if 0 not in g:
        raise ScenarioError("edges: node 0 (the exosystem) sends to no one")
    succ = {n: sorted(g.successors(n)) for n in g.nodes}
    state = dict.fromkeys(g.nodes, 0)  # 0 new, 1 on the search path, 2 finished
    back: dict[tuple[int, int], str] = {}
    for root in [0, *sorted(n for n in g.nodes if n != 0)]:
        if state[root]:
            continue
        path = [root]
        pos = {root: 0}
        state[root] = 1
        stack = [(root, iter(succ[root]))]
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                path.pop()
                del pos[node]
            elif state[nxt] == 1:
                cycle = path_text([*path[pos[nxt] :], nxt], labels)
                back[(node, nxt)] = (
                    f"closes the cycle {cycle} (a back edge of the depth-first search from "
                    f"node {root})"
                )
            elif state[nxt] == 0:
                state[nxt] = 1
                pos[nxt] = len(path)
                path.append(nxt)
                stack.append((nxt, iter(succ[nxt])))
    kept = {e: tau for e, tau in delays.items() if e not in back}
    dropped = sorted(back.items())
    return kept, dropped
