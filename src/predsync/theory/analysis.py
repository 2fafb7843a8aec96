"""Graph numbers of a delayed communication DAG (Definition 1, Lemma 1, Table 1).

All functions take the edge delays as a mapping ``{(j, i): tau_{j,i}}`` (an edge
``(j, i)`` means *i receives from j*), node 0 being the exosystem. They work on
any DAG (docs/theory.md#horizon): the extended horizon of node ``i`` is

    w_i = max over directed paths pi starting at i of (w(pi) - L(pi)),

with ``w(pi)`` the sum of delays and ``L(pi)`` the number of edges, and
``w_i = 0`` for a sink. Every edge into ``i`` carries the window ``{0..w_i}``.
When every path can be extended to agent N (the paper's ``a_{i,i-1} > 0``),
``w_i`` equals Definition 1's ``w_{i,N}``.

Under a real network (docs/networks.md) the same numbers are computed with the design
bounds ``tau_bar_{j,i}`` in place of the delays (:func:`analyze_network` with ``bounds``,
:func:`scenario_analysis`); a window then carries ``tau_bar - tau + w_i + 1`` entries.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from predsync.scenario.channels import EdgeChannel, edge_channels
from predsync.scenario.graph import Delays, dag_order

__all__ = [
    "Delays",
    "topological_order",
    "layers",
    "horizons",
    "exact_from",
    "windows",
    "prediction_lengths",
    "longest_path_edges",
    "comm_load",
    "NetworkAnalysis",
    "analyze_network",
    "scenario_analysis",
]


@dataclass(frozen=True)
class _Graph:
    """Topological order and successor lists ``{j: [(i, tau_{j,i}), ...]}``, built once."""

    order: list[int]
    succ: dict[int, list[tuple[int, int]]]


def _graph(delays: Delays, nodes: Iterable[int] | None = None) -> _Graph:
    order = dag_order(delays, nodes)
    succ: dict[int, list[tuple[int, int]]] = {n: [] for n in order}
    for (j, i), tau in delays.items():
        succ[j].append((i, int(tau)))
    return _Graph(order, succ)


def _layers(g: _Graph) -> dict[int, int]:
    layer = dict.fromkeys(g.order, 0)
    for n in g.order:
        for i, _tau in g.succ[n]:
            layer[i] = max(layer[i], layer[n] + 1)
    return layer


def _horizons(g: _Graph) -> dict[int, int]:
    w: dict[int, int] = {}
    for n in reversed(g.order):
        w[n] = max((tau - 1 + w[r] for r, tau in g.succ[n]), default=0)
    return dict(sorted(w.items()))


def _exact_from(g: _Graph) -> dict[int, int]:
    T: dict[int, int] = {0: 0}
    for n in g.order:
        if n not in T:
            continue
        for i, tau in g.succ[n]:
            T[i] = max(T.get(i, -1), T[n] + tau)
    return dict(sorted(T.items()))


def _prediction_lengths(delays: Delays, w: dict[int, int]) -> dict[int, int]:
    H = dict.fromkeys(w, 0)
    for (j, i), tau in delays.items():
        H[j] = max(H[j], int(tau) + w[i])
    return H


def _comm_load(
    delays: Delays, q: int, w: dict[int, int], l_max: int, bounds: Delays | None = None
) -> dict:
    """Table 1's loads; with ``bounds`` every window is widened by ``tau_bar - tau`` and the
    shift register carries ``tau_bar - tau + 1`` entries per edge (docs/networks.md)."""
    received = dict.fromkeys(w, 0)
    sent = dict.fromkeys(w, 0)
    shift = 0
    for (j, i), tau in delays.items():
        spread = 0 if bounds is None else int(bounds[(j, i)]) - int(tau)
        received[i] += spread + w[i] + 1
        sent[j] += spread + w[i] + 1
        shift += spread + 1
    total = sum(received.values())
    n_edges = len(delays)
    top = bounds if bounds is not None else delays
    tau_max = max((int(t) for t in top.values()), default=0)
    return {
        "received": received,
        "sent": sent,
        "full_window_arrays": total,
        "C_max": q * total,
        "C_bound": q * n_edges * (1 + (tau_max - 1) * l_max) if n_edges else 0,
        "shift_register": q * shift,
    }


def topological_order(delays: Delays, nodes: Iterable[int] | None = None) -> list[int]:
    """Topological order (smallest index first among ties), node 0 first.

    Raises :class:`ScenarioError` naming a cycle if the graph is not a DAG.

    Examples
    --------
    >>> topological_order({(0, 2): 1, (2, 1): 1})
    [0, 2, 1]
    """
    return dag_order(delays, nodes)


def layers(delays: Delays, nodes: Iterable[int] | None = None) -> dict[int, int]:
    """Layer of every node: length in edges of the longest path from a source (Fig. 1).

    Node 0 is in layer 0; information flows from upper to lower layers.

    Examples
    --------
    >>> layers({(0, 1): 4, (0, 2): 5, (1, 2): 6})
    {0: 0, 1: 1, 2: 2}
    """
    return _layers(_graph(delays, nodes))


def horizons(delays: Delays, nodes: Iterable[int] | None = None) -> dict[int, int]:
    """Extended prediction horizons ``w_i`` (Definition 1 on a general DAG, docs/theory.md#horizon).

    ``w_i = max_{(i,r)} (tau_{i,r} - 1 + w_r)``, and ``0`` for a sink. This is the
    maximum over paths starting at ``i`` of ``w(pi) - L(pi)``.

    Examples
    --------
    The paper's numerical example (Section 6.1):

    >>> tau = {(0, 1): 4, (0, 2): 5, (1, 2): 6, (1, 3): 11, (1, 4): 3, (2, 4): 10, (3, 4): 12}
    >>> horizons(tau)
    {0: 24, 1: 21, 2: 9, 3: 11, 4: 0}
    """
    return _horizons(_graph(delays, nodes))


def exact_from(delays: Delays, nodes: Iterable[int] | None = None) -> dict[int, int]:
    """Exactness times ``T_i = max_{pi in Pi_{0,i}} w(pi)`` (Lemma 1), ``T_0 = 0``.

    Nodes not reachable from 0 are left out.

    Examples
    --------
    >>> tau = {(0, 1): 4, (0, 2): 5, (1, 2): 6, (1, 3): 11, (1, 4): 3, (2, 4): 10, (3, 4): 12}
    >>> exact_from(tau)
    {0: 0, 1: 4, 2: 10, 3: 15, 4: 27}
    """
    return _exact_from(_graph(delays, nodes))


def windows(delays: Delays, nodes: Iterable[int] | None = None) -> dict[tuple[int, int], int]:
    """Largest window index on every edge: ``P_{j,i} = {0..w_i}`` (eq. (15)).

    Examples
    --------
    >>> windows({(0, 1): 4, (1, 2): 3})
    {(0, 1): 2, (1, 2): 0}
    """
    w = horizons(delays, nodes)
    return {(j, i): w[i] for (j, i) in sorted(delays)}


def prediction_lengths(delays: Delays, nodes: Iterable[int] | None = None) -> dict[int, int]:
    """``H_i = max_{(i,r)} (tau_{i,r} + w_r)`` (docs/theory.md#trajectory), 0 for a sink.

    The one prediction trajectory ``Z_i(k, 0..H_i)`` of node ``i`` serves every
    out-edge; ``H_i = w_i + 1`` for a node with out-edges.

    Examples
    --------
    >>> prediction_lengths({(0, 1): 4, (1, 2): 3})
    {0: 6, 1: 3, 2: 0}
    """
    return _prediction_lengths(delays, horizons(delays, nodes))


def longest_path_edges(delays: Delays, nodes: Iterable[int] | None = None) -> int:
    """``L_max``: the largest number of edges on a directed path.

    Examples
    --------
    >>> longest_path_edges({(0, 1): 1, (1, 2): 1, (0, 2): 1})
    2
    """
    lay = layers(delays, nodes)
    return max(lay.values(), default=0)


def comm_load(delays: Delays, q: int, nodes: Iterable[int] | None = None) -> dict:
    """Communication load under full-window transmission (Table 1 and Section 3).

    Returns a dict with per-node ``received``/``sent`` numbers of ``q``-dimensional
    arrays and the totals:

    * ``full_window_arrays`` = ``sum_i d_i^- (w_i + 1)`` arrays per step,
    * ``C_max`` = ``q * full_window_arrays`` (scalars per step),
    * ``C_bound`` = ``q |E| (1 + (tau_max - 1) L_max)``,
    * ``shift_register`` = ``q |E|`` (load after exact compensation, the Remark).

    Examples
    --------
    >>> tau = {(0, 1): 4, (0, 2): 5, (1, 2): 6, (1, 3): 11, (1, 4): 3, (2, 4): 10, (3, 4): 12}
    >>> load = comm_load(tau, q=2)
    >>> load["full_window_arrays"], load["C_max"], load["C_bound"], load["shift_register"]
    (57, 114, 476, 14)
    """
    g = _graph(delays, nodes)
    return _comm_load(delays, q, _horizons(g), max(_layers(g).values(), default=0))


@dataclass(frozen=True)
class NetworkAnalysis:
    """All graph numbers of a scenario (Definition 1, Lemma 1, Table 1).

    Attributes
    ----------
    order : list of int
        Topological order, node 0 first.
    layer : dict
        Layer of every node.
    w : dict
        Extended horizon ``w_i`` of every node (node 0 included).
    T : dict
        Exactness time ``T_i`` of every node (``T_0 = 0``).
    windows : dict
        ``{(j, i): w_i}``: largest index ``s`` sent on edge ``(j, i)``.
    H : dict
        Prediction length ``H_i`` of every node (docs/theory.md#trajectory).
    in_degree : dict
        ``d_i^-``: number of in-neighbours.
    load : dict
        :func:`comm_load` output.
    bounds : dict or None
        ``{(j, i): tau_bar_{j,i}}`` when the numbers were computed under design bounds
        (docs/networks.md); ``None``: with the delays (the paper).
    """

    order: list[int]
    layer: dict[int, int]
    w: dict[int, int]
    T: dict[int, int]
    windows: dict[tuple[int, int], int]
    H: dict[int, int]
    in_degree: dict[int, int]
    load: dict = field(default_factory=dict)
    bounds: dict[tuple[int, int], int] | None = None

    @property
    def T_max(self) -> int:
        """``max_i T_i``: from then on every prediction is exact."""
        return max(self.T.values())


def analyze_network(
    delays: Any, q: int | None = None, N: int | None = None, bounds: Delays | None = None
) -> NetworkAnalysis:
    """Compute every graph number for the delays ``{(j, i): tau}`` (nodes ``0..N``).

    ``delays`` may also be a :class:`~predsync.scenario.model.Scenario`: its delays, ``q``, ``N``
    and design bounds are used (``analyze_network(sc)`` is :func:`scenario_analysis`).

    With ``bounds`` ``{(j, i): tau_bar}`` (``>= tau``; docs/networks.md) the horizons
    ``w_i``, ``H_i`` and exactness times ``T_i`` are those of the bounds, and the loads
    count the widened windows; ``bounds`` equal to the delays give the paper's numbers.

    Examples
    --------
    >>> tau = {(0, 1): 4, (0, 2): 5, (1, 2): 6, (1, 3): 11, (1, 4): 3, (2, 4): 10, (3, 4): 12}
    >>> net = analyze_network(tau, q=2)
    >>> net.T[4], net.w[1], net.windows[(1, 3)], net.H[1]
    (27, 21, 11, 22)
    >>> tb = {e: t + 2 for e, t in tau.items()}       # jitter 2 on every edge
    >>> under = analyze_network(tau, q=2, bounds=tb)
    >>> under.T[4], under.w[1], under.load["full_window_arrays"], under.load["shift_register"]
    (33, 25, 81, 42)
    >>> from predsync.scenario.builtin import paper_example
    >>> analyze_network(paper_example()).T == net.T
    True
    """
    if hasattr(delays, "delays") and hasattr(delays, "agents"):  # a Scenario
        sc = delays
        if bounds is None:
            bounds = _scenario_bounds(sc, None)
        delays, q, N = sc.delays(), sc.q if q is None else q, sc.N if N is None else N
    if q is None:
        raise TypeError("analyze_network: q (the exosystem dimension) is required for delays")
    if bounds is not None and all(int(bounds[e]) == int(t) for e, t in delays.items()):
        bounds = None
    top = delays if bounds is None else {e: int(bounds[e]) for e in delays}
    g = _graph(top, range(N + 1) if N is not None else None)
    indeg = dict.fromkeys(g.order, 0)
    for _j, i in delays:
        indeg[i] += 1
    layer = _layers(g)
    w = _horizons(g)
    return NetworkAnalysis(
        order=g.order,
        layer=layer,
        w=w,
        T=_exact_from(g),
        windows={(j, i): w[i] for (j, i) in sorted(delays)},
        H=_prediction_lengths(top, w),
        in_degree=dict(sorted(indeg.items())),
        load=_comm_load(delays, q, w, max(layer.values(), default=0), bounds),
        bounds=None if bounds is None else dict(sorted(top.items())),
    )


def scenario_analysis(scenario, channels: Sequence[EdgeChannel] | None = None) -> NetworkAnalysis:
    """:func:`analyze_network` of a scenario, under its design bounds (docs/networks.md).

    ``channels``: the scenario's resolved channels, if at hand
    (:func:`predsync.scenario.channels.edge_channels`).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> scenario_analysis(paper_example()).T[4]
    27
    """
    return analyze_network(
        scenario.delays(), scenario.q, scenario.N, bounds=_scenario_bounds(scenario, channels)
    )


def _scenario_bounds(
    scenario, channels: Sequence[EdgeChannel] | None
) -> dict[tuple[int, int], int] | None:
    """The scenario's design bounds, ``None`` without channel keys (docs/networks.md)."""
    if not (any(e.channel for e in scenario.edges) or scenario.network):
        return None
    chans = edge_channels(scenario) if channels is None else channels
    return {(e.source, e.target): ch.bound for e, ch in zip(scenario.edges, chans, strict=True)}
