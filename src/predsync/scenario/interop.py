"""The python-control / networkx way in: :func:`from_control`.

A control engineer has the agents as ``control.StateSpace`` objects (continuous or discrete
time), the exosystem as ``(S, F)`` or a ``StateSpace``, and the communication graph as a
``networkx.DiGraph`` whose nodes have names and whose edges carry a delay (in steps or in
seconds) and maybe other attributes. :func:`from_control` turns that into a validated
:class:`~predsync.scenario.model.Scenario`; the other constructors that take such objects
(:func:`predsync.scenario.interop.scenario_from_statespace`,
:func:`predsync.scenario.interop.scenario_from_digraph`) call it, so there is one code path.

The rules (docs/time.md#python-control-and-networkx):

* ``leader`` names the exosystem's node (node 0); every other node is an agent. Agents are
  numbered ``1..N`` in the order of ``agents`` (a mapping ``{label: system}``, or a sequence
  matched to the graph by the systems' names, or by position when the agent nodes are the
  integers ``1..N``); results keep the labels (``Scenario.agents[i].name``).
* The edge attribute named by ``delay`` holds the delay, in steps (``delay_unit="steps"``) or
  seconds (``delay_unit="s"``, converted by :func:`predsync.scenario.timebase.delay_steps`); the one
  named by ``weight`` the weight (default 1). Other attributes are ignored.
* ``dt`` (seconds) is the sampling period; every discrete system's ``dt`` must agree with it
  and with each other, a continuous system (``dt = 0``) is discretized exactly on it.
* Gains in ``options`` follow predsync's ``u = K x`` unless ``gain_convention="control"``
  (python-control's ``u = -K x``, what ``control.dlqr`` returns): then ``K`` is negated.

Examples
--------
>>> import control, networkx as nx
>>> car = control.ss([[0.0, 1.0], [0.0, -2.0]], [[0.0], [2.0]], [[1.0, 0.0]], [[0.0]])
>>> G = nx.DiGraph()
>>> G.add_edge("lead", "a", latency=0.05, colour="red")
>>> G.add_edge("a", "b", latency=0.1)
>>> sc = from_control({"a": car, "b": car}, G, exosystem=([[0.0]], [[-1.0]]), v0=[1.0],
...                   leader="lead", delay="latency", delay_unit="s", dt=0.01)
>>> sc.delays(), [ag.name for ag in sc.agents], sc.dt
({(0, 1): 5, (1, 2): 10}, ['a', 'b'], 0.01)
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from predsync.core import validation
from predsync.core.errors import ScenarioError
from predsync.core.vocabulary import DELAY_ROUNDING, GAIN_CONVENTIONS
from predsync.scenario import channels, specs, timebase
from predsync.scenario.checks import build_scenario
from predsync.scenario.convert import describe, fail, time_dt
from predsync.scenario.files import DEFAULT_STEPS, agent_from_table, edge_from_table
from predsync.scenario.model import Agent, Edge, Scenario

__all__ = ["DELAY_UNITS", "from_control", "agent_from_statespace", "is_statespace"]

#: units of the delay attribute: sampling periods, or seconds (needs ``dt``)
DELAY_UNITS: tuple[str, ...] = ("steps", "s")
#: per-agent options: what ``options[label]`` may hold
OPTION_KEYS: tuple[str, ...] = (
    "K", "L", "x0", "xi0", "xhat0", "F", "name", *specs.GAIN_KEYS, "plant",
)  # fmt: skip

_fail = ScenarioError


def is_statespace(obj: Any) -> bool:
    """Whether ``obj`` is a ``control.StateSpace`` (without importing python-control first)."""
    mod = type(obj).__module__ or ""
    if not mod.startswith("control"):
        return False
    import control

    return isinstance(obj, control.StateSpace)


def is_transfer_function(obj: Any) -> bool:
    """Whether ``obj`` is a ``control.TransferFunction`` (without importing python-control)."""
    mod = type(obj).__module__ or ""
    if not mod.startswith("control"):
        return False
    import control

    return isinstance(obj, control.TransferFunction)


def _as_statespace(sys: Any, where: str) -> Any:
    """A ``StateSpace`` as it is, a ``TransferFunction`` realized by ``control.ss`` (its
    state coordinates are python-control's realization: ``x0`` refers to them)."""
    if not is_transfer_function(sys):
        return sys
    import control

    try:
        return control.ss(sys)
    except Exception as exc:  # python-control: an improper transfer function, ...
        raise _fail(
            f"{where}: cannot realize the transfer function as a StateSpace ({exc})"
        ) from None


def _label(x: Hashable) -> str:
    return str(x)


def agent_from_statespace(sys: Any, where: str) -> Agent:
    """An :class:`Agent` from a ``StateSpace`` (or a strictly proper ``TransferFunction``,
    realized by ``control.ss``) with ``D = 0``: discrete time as it is, continuous time
    (``dt = 0``) as ``A_c``, ``B_c`` (discretized by :func:`predsync.scenario.checks.validate`).

    Examples
    --------
    >>> import control
    >>> agent_from_statespace(control.ss(-1.0, 1.0, 1.0, 0.0), "agents[1]").A_c
    array([[-1.]])
    """
    sys = _as_statespace(sys, where)
    if not is_statespace(sys):
        raise _fail(
            f"{where}: expected a control.StateSpace or TransferFunction, got {type(sys).__name__}"
        )
    D = np.asarray(sys.D, dtype=float)
    if D.size and np.max(np.abs(D)) != 0.0:
        raise _fail(
            f"{where}.D: expected zero feedthrough (y = C x, eq. (1)), got max |D| = "
            f"{np.max(np.abs(D)):.3g}"
        )
    A, B, C = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C))
    if sys.dt is None:
        raise _fail(
            f"{where}: expected a discrete-time (dt > 0 or dt = True) or continuous-time "
            "(dt = 0) StateSpace, got an unspecified timebase (dt = None)"
        )
    if sys.isctime(strict=True):
        return Agent(A=None, B=None, C=C, A_c=A, B_c=B)  # type: ignore[arg-type]
    return Agent(A=A, B=B, C=C)


def _exosystem(exo: Any) -> tuple[Any, Any, Any, Any]:
    """``(S, F, S_c, system)`` of ``(S, F)``, a dict with S, F (and ``continuous``), or a
    ``StateSpace`` whose output is the reference ``r = C v`` (so ``F = -C``)."""
    if is_statespace(exo):
        B = np.asarray(exo.B, dtype=float)
        if B.size and np.max(np.abs(B)) != 0.0:
            raise _fail(
                "exosystem.B: expected an autonomous exosystem (no input, B = 0), got max |B| = "
                f"{np.max(np.abs(B)):.3g}"
            )
        S, F = np.asarray(exo.A, dtype=float), 0.0 - np.asarray(exo.C, dtype=float)
        if exo.dt is not None and exo.isctime(strict=True):
            return None, F, S, exo
        return S, F, None, exo
    if isinstance(exo, Mapping):
        validation.check_keys(exo, ("S", "F", "continuous"), "exosystem", error=ScenarioError)
        for key in ("S", "F"):
            if key not in exo:
                raise _fail(f"exosystem.{key}: required key is missing")
        if exo.get("continuous", False) is True:
            return None, exo["F"], exo["S"], None
        return exo["S"], exo["F"], None, None
    if isinstance(exo, tuple | list) and len(exo) == 2:
        return exo[0], exo[1], None, None
    raise _fail(
        "exosystem: expected (S, F), a dict with S, F (and continuous), or a control.StateSpace "
        f"(v' = S v, reference C v = -F v), got {validation.describe(exo)}"
    )


#: edge attributes read from a graph besides the delay and the weight: the channel keys
#: (docs/networks.md), in steps or in seconds, and the edge's own rounding
EDGE_ATTRIBUTES: tuple[str, ...] = (
    *channels.CHANNEL_KEYS,
    *channels.CHANNEL_SECONDS_KEYS,
    "rounding",
)


def _graph_edges(
    graph: Any,
) -> tuple[list[tuple[Hashable, Hashable, Mapping]], list | None, bool]:
    """The edges ``(u, w, attributes)`` and the nodes of a DiGraph, or of an edge list, and
    whether the attributes carry the canonical names (``delay``, ``weight``: an edge list)."""
    import networkx as nx

    if isinstance(graph, np.ndarray):
        raise _fail(
            f"graph: a numpy array ({'x'.join(map(str, graph.shape))}); expected a "
            "networkx.DiGraph or a list of edges; for matrices pass adjacency=W and delays=D "
            "(W[i, j] = a_ij and D[i, j] = tau_ji: agent i receives from j; node 0 is the "
            "exosystem)"
        )
    if isinstance(graph, nx.Graph):
        if not isinstance(graph, nx.DiGraph) or graph.is_multigraph():
            raise _fail(f"graph: expected a networkx.DiGraph, got {type(graph).__name__}")
        return list(graph.edges(data=True)), list(graph.nodes), False
    if isinstance(graph, Iterable) and not isinstance(graph, str | bytes | Mapping):
        out: list[tuple[Hashable, Hashable, Mapping]] = []
        keys = ("from", "to", "delay", "delay_s", "weight", *EDGE_ATTRIBUTES)
        for k, e in enumerate(graph):
            if isinstance(e, Edge):
                data: dict[str, Any] = {"delay": e.delay, "weight": e.weight}
                if e.channel is not None:
                    data.update(e.channel.given())
                out.append((e.source, e.target, data))
            elif isinstance(e, Mapping):
                validation.check_keys(e, keys, f"edges[{k}]", error=ScenarioError)
                for key in ("from", "to"):
                    if key not in e:
                        raise _fail(f"edges[{k}].{key}: required key is missing")
                if "delay" not in e and "delay_s" not in e:
                    raise _fail(f"edges[{k}].delay: required key is missing")
                out.append((e["from"], e["to"], {k2: v for k2, v in e.items() if k2 in keys[2:]}))
            elif isinstance(e, tuple | list) and len(e) in (3, 4):
                data = {"delay": e[2]}
                if len(e) == 4:
                    data["weight"] = e[3]
                out.append((e[0], e[1], data))
            else:
                raise _fail(
                    f"edges[{k}]: expected a tuple (from, to, delay) or (from, to, delay, "
                    f"weight), an Edge or a dict, got {validation.describe(e)}"
                )
        return out, None, True
    raise _fail(
        "graph: expected a networkx.DiGraph or a list of edges (from, to, delay[, weight]), got "
        f"{type(graph).__name__}"
    )


def _matrix_edges(
    adjacency: Any, delays: Any, nodes: Sequence[Hashable]
) -> list[tuple[Hashable, Hashable, Mapping]]:
    """The edges of ``adjacency=W``, ``delays=D`` (node ``k`` of the matrices is ``nodes[k]``;
    ``W[i, j] = a_ij``, ``D[i, j] = tau_ji``: ``i`` receives from ``j``, the paper's
    adjacency ``A = [a_ij]``; :meth:`Scenario.adjacency` gives it back)."""
    size = len(nodes)
    mats = {}
    for arg, val in (("adjacency", adjacency), ("delays", delays)):
        if val is None:
            continue
        M = np.asarray(val)
        if M.dtype == object or not np.issubdtype(M.dtype, np.number) or M.dtype.kind == "c":
            raise _fail(f"{arg}: expected a real matrix of numbers, got {validation.describe(val)}")
        if M.shape != (size, size):
            raise _fail(
                f"{arg}: expected a {size}x{size} matrix (node 0 the exosystem, then the "
                f"{size - 1} agents), got shape {'x'.join(map(str, M.shape))}"
            )
        if not np.isfinite(M).all():
            raise _fail(f"{arg}: expected finite entries")
        mats[arg] = M
    if "delays" not in mats:
        raise _fail("delays: required with adjacency= (D[i, j] = tau_ji, the delay of j -> i)")
    D = mats["delays"]
    W = mats.get("adjacency")
    has = (W != 0) if W is not None else (D != 0)
    for arg, M in mats.items():
        if (M < 0).any():
            i, j = np.argwhere(M < 0)[0]
            raise _fail(f"{arg}[{i}, {j}]: expected an entry >= 0, got {M[i, j]:g}")
    if has[0].any():
        j = int(np.flatnonzero(has[0])[0])
        raise _fail(
            f"{'adjacency' if W is not None else 'delays'}[0, {j}]: row 0 holds the edges into "
            "node 0, the exosystem, which receives from no one; expected W[i, j] = a_ij and "
            "D[i, j] = tau_ji with i the receiver (networkx's from_numpy_array reads M[u, v] "
            "as u -> v: pass the transposes)"
        )
    if W is not None:
        extra = (D != 0) & ~has
        if extra.any():
            i, j = np.argwhere(extra)[0]
            raise _fail(
                f"delays[{i}, {j}]: {D[i, j]:g} for no edge (adjacency[{i}, {j}] = 0); expected "
                "0 where adjacency is 0"
            )
    out: list[tuple[Hashable, Hashable, Mapping]] = []
    for i, j in np.argwhere(has):
        d: Any = D[i, j]
        if d == 0:
            raise _fail(
                f"delays[{i}, {j}]: expected the delay of the edge {j} -> {i} (adjacency[{i}, "
                f"{j}] = {W[i, j]:g}), got 0"  # type: ignore[index]
            )
        if np.issubdtype(D.dtype, np.integer) or float(d).is_integer():
            d = int(d)  # a matrix holds one type: whole numbers of a float matrix are steps
        else:
            d = float(d)
        data: dict[str, Any] = {"delay": d, "weight": 1.0 if W is None else float(W[i, j])}
        out.append((nodes[j], nodes[i], data))
    return out


def _edge_table(
    data: Mapping, text: str, delay: Hashable, weight: Hashable | None, delay_unit: str, dt: Any
) -> dict[str, Any]:
    """One edge's attributes as an ``[[edges]]`` table (without ``from``, ``to``): the delay in
    steps (``delay``) or seconds (``delay_s``), the weight and the channel keys."""
    where = f"graph: edge {text}"
    if not isinstance(data, Mapping):
        raise _fail(f"{where}: attribute {delay!r} is missing")
    table: dict[str, Any] = {k: data[k] for k in EDGE_ATTRIBUTES if k in data}
    if delay in data:
        d = data[delay]
        if delay_unit == "s":
            table["delay_s"] = d
        else:
            if validation.is_number(d) and not validation.is_integer(d) and dt is not None:
                raise _fail(
                    f"{where}: {delay} = {d!r} is not a whole number of steps; delays in "
                    "seconds need delay_unit='s' (or the attribute delay_s)"
                )
            table["delay"] = d
    elif delay == "delay" and "delay_s" in data:
        table["delay_s"] = data["delay_s"]
    else:
        raise _fail(f"{where}: attribute {delay!r} is missing")
    table["weight"] = 1.0 if weight is None else data.get(weight, 1.0)
    return table


def _split_agents(agents: Any) -> tuple[list[Hashable] | None, list[Any]]:
    """``(labels, systems)`` of a dict ``{label: system}``; ``(None, systems)`` of a
    sequence (labelled by position by the caller)."""
    if isinstance(agents, Mapping):
        return list(agents.keys()), list(agents.values())
    if not isinstance(agents, Sequence) or isinstance(agents, str | bytes):
        raise _fail(
            "agents: expected a dict {label: system} or a sequence of systems, got "
            f"{type(agents).__name__}"
        )
    return None, list(agents)


def _agent_labels(
    agents: Any, nodes: list | None, edges: list, leader: Hashable
) -> tuple[list[Hashable], list[Any], bool]:
    """``(labels, objects, by_position)``: agent ``i`` is ``labels[i-1]``, ``objects[i-1]``."""
    labels, objs = _split_agents(agents)
    if labels is not None:
        return labels, objs, False
    if nodes is None:
        nodes = list(dict.fromkeys(n for u, w, _ in edges for n in (u, w)))
    others = [n for n in nodes if n != leader]
    N = len(objs)
    ints = all(validation.is_integer(n) for n in others)
    if ints and {int(n) for n in others} <= set(range(1, N + 1)):
        return list(range(1, N + 1)), objs, True
    names = [getattr(o, "name", None) for o in objs]
    if ints and not all(isinstance(s, str) for s in names):
        bad = next(n for n in others if not 1 <= int(n) <= N)
        raise _fail(
            f"graph: node {bad!r} is not an agent; expected the leader ({leader!r}) or an agent "
            f"1..{N} (a list of agents is numbered by position; pass a dict for other labels)"
        )
    by_name = {_label(n): n for n in others}
    if all(isinstance(s, str) and s in by_name for s in names) and len(set(names)) == N:
        return [by_name[str(s)] for s in names], objs, False
    shown = ", ".join(repr(n) for n in others[:3]) + (", ..." if len(others) > 3 else "")
    raise _fail(
        f"agents: the graph's agent nodes are labelled {shown}; pass agents as a dict "
        "{label: system}, or give each system the name of its node (control.ss(..., "
        "name=label)), or label the agents 1..N"
    )


def from_control(
    agents: Mapping[Any, Any] | Sequence[Any],
    graph: Any = None,
    *,
    exosystem: Any,
    v0: Any,
    adjacency: Any = None,
    delays: Any = None,
    network: Any = None,
    leader: Hashable = 0,
    delay: str = "delay",
    delay_unit: str = "steps",
    weight: str | None = "weight",
    dt: float | None = None,
    rounding: str | None = None,
    gain_convention: str = "predsync",
    options: Mapping[Any, Mapping] | Sequence[Mapping | None] | None = None,
    steps: int | None = None,
    duration: float | str | None = None,
    beta: float | None = None,
    controller: str = "state",
    q_weight: float = 1.0,
    r_weight: float = 1.0,
    gain_method: str = "lqr",
    name: str = "scenario",
    allow_cycles: bool = False,
) -> Any:
    """A validated scenario from python-control systems and a networkx graph (or matrices).

    Parameters
    ----------
    agents : dict {label: system} or sequence of systems
        The agents, numbered ``1..N`` in this order; each a ``control.StateSpace`` with
        ``D = 0`` or a strictly proper ``control.TransferFunction`` (realized by
        ``control.ss``; ``dt = 0``: continuous time, discretized by zero-order hold on
        ``dt``), a dict ``{"A", "B", "C", ...}`` as in
        :func:`predsync.scenario.interop.scenario_from_arrays` or an
        :class:`~predsync.scenario.model.Agent`. A sequence is matched to the graph by the
        systems' ``name`` (``control.ss(..., name="car3")``), or by position when the agent
        nodes are ``1..N``.
    graph : networkx.DiGraph or list of edges, optional
        An edge ``u -> w`` means ``w`` receives from ``u``. Nodes are any hashable labels;
        ``leader`` is the exosystem. A list holds ``(u, w, delay)`` or ``(u, w, delay,
        weight)`` tuples (or dicts with ``from``, ``to``, ``delay``, ``weight`` and channel
        keys). Besides the delay and the weight, an edge's attributes ``jitter``, ``loss``,
        ``burst``, ``true_delay``, ``margin``, ``bound``, their forms in seconds
        ``jitter_s``, ... and ``rounding`` give its channel (docs/networks.md); other
        attributes are ignored. Instead of a graph: ``adjacency`` and ``delays``.
    exosystem : (S, F), dict or control.StateSpace
        ``v(k+1) = S v(k)`` and ``e_i = C_i x_i + F v``; a ``StateSpace`` is ``v' = A v`` with
        the reference as its output, ``r = C v`` (``F = -C``; ``B = 0``), continuous when its
        ``dt = 0``; a dict ``{"S", "F", "continuous": True}`` is a continuous ``S``.
    v0 : array_like
        ``v(0)``.
    adjacency, delays : (N+1, N+1) array_like, optional
        The graph as matrices, node 0 the exosystem and node ``i`` agent ``i``:
        ``W[i, j] = a_ij > 0`` (agent ``i`` receives from ``j``; the paper's adjacency, as
        :meth:`~predsync.scenario.model.Scenario.adjacency` returns it) and ``D[i, j] =
        tau_ji`` (steps, or seconds with ``delay_unit="s"``; 0 where there is no edge).
        ``delays`` alone: unit weights where ``D > 0``.
    network : Network or dict, optional
        The ``[network]`` section: ``seed`` and the default channel of every edge
        (:class:`~predsync.scenario.channels.Network`, or a dict with the keys of the file's
        ``[network]`` table, keys in seconds included).
    leader : hashable, default 0
        The label of the exosystem's node (kept as ``exosystem.name``).
    delay, weight : str
        The names of the edge attributes that hold the delay and the weight (default 1);
        ``weight=None``: unit weights. One attribute for both is refused (networkx's
        ``from_numpy_array`` stores a matrix's entries as ``"weight"``).
    delay_unit : {"steps", "s"}
        ``"s"``: the delays are seconds, converted with ``rounding``
        (:func:`predsync.scenario.timebase.delay_steps`; needs ``dt``).
    dt : float, optional
        Sampling period in seconds; default: the discrete systems' common ``dt``.
    rounding : {None, "ceil", "nearest"}
        For times in seconds that are not a multiple of ``dt``.
    gain_convention : {"predsync", "control"}
        The sign of the gains ``K`` given in ``options``: predsync's ``u = K x`` or
        python-control's ``u = -K x`` (``control.dlqr``), which is negated.
    options : dict {label: dict} or sequence of dict, optional
        Per agent: ``K``, ``L``, ``x0``, ``xi0``, ``xhat0``, ``F`` (its reference map
        ``F_i``), ``name`` and the design and plant keys of an ``[[agents]]`` table (``Q``,
        ``R``, ``poles``, ``plant``, ...; docs/scenario-format.md). ``K`` and ``L`` act on the
        discrete-time (discretized) model.
    steps, duration
        ``K``, or the run's length in seconds (``30.0``, ``"30s"``; needs ``dt``).
    beta, controller, q_weight, r_weight, gain_method, name, allow_cycles
        As in :func:`predsync.scenario.interop.scenario_from_arrays` (``steps`` default 300).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line naming the argument, the agent or the edge (by label) and what was expected.

    Examples
    --------
    >>> import control, networkx as nx
    >>> sys = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.1)
    >>> G = nx.DiGraph([("L", "x", {"delay": 2}), ("x", "y", {"delay": 3})])
    >>> K = control.dlqr(sys, [[1.0]], [[1.0]])[0]                 # u = -K x
    >>> sc = from_control({"x": sys, "y": sys}, G, exosystem=([[1.0]], [[-1.0]]),
    ...                   v0=[1.0], leader="L", options={"x": {"K": K}},
    ...                   gain_convention="control")
    >>> sc.dt, float(sc.agent(1).K[0, 0]) == -float(K[0, 0])
    (0.1, True)
    >>> from_control({"L": sys}, G, exosystem=([[1.0]], [[-1.0]]), v0=[1.0], leader="L")
    ... # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: agents: the label 'L' is the leader (leader='L', ...

    The same graph as matrices, and a channel on an edge:

    >>> W = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]; D = [[0, 0, 0], [2, 0, 0], [0, 3, 0]]
    >>> sc2 = from_control({"x": sys, "y": sys}, adjacency=W, delays=D, leader="L",
    ...                    exosystem=([[1.0]], [[-1.0]]), v0=[1.0])
    >>> sc2.delays() == sc.delays(), sc2.exosystem.name
    (True, 'L')
    >>> G["x"]["y"].update(jitter=1, loss=0.1)
    >>> from_control({"x": sys, "y": sys}, G, exosystem=([[1.0]], [[-1.0]]), v0=[1.0],
    ...              leader="L").edges[1].channel.given()
    {'jitter': 1, 'loss': 0.1}
    """
    from predsync.scenario.checks import build_scenario
    from predsync.scenario.files import DEFAULT_STEPS, agent_from_table, edge_from_table

    validation.as_choice(delay_unit, DELAY_UNITS, "delay_unit", error=ScenarioError)
    validation.as_choice(gain_convention, GAIN_CONVENTIONS, "gain_convention", error=ScenarioError)
    if rounding is not None:
        validation.as_choice(rounding, DELAY_ROUNDING, "rounding", error=ScenarioError)
    for arg, val in (("delay", delay), ("weight", weight)):
        if (arg == "delay" or val is not None) and (not isinstance(val, Hashable) or val is None):
            raise _fail(f"{arg}: expected the name of an edge attribute, got {val!r}")
    if weight is not None and weight == delay:
        raise _fail(
            f"weight: delay={delay!r} and weight={weight!r} name the same edge attribute: its "
            "values would be the delays and the coupling weights a_ij both (networkx's "
            "from_numpy_array stores a matrix's entries as 'weight'); pass weight=None for unit "
            "weights, another attribute, or adjacency=W, delays=D"
        )
    S, F, S_c, exo_sys = _exosystem(exosystem)
    matrices = adjacency is not None or delays is not None
    if matrices and graph is not None:
        raise _fail("graph: expected a graph or adjacency=/delays= matrices, got both")
    if not matrices and graph is None:
        raise _fail("graph: required (a networkx.DiGraph or a list of edges), or adjacency=W, "
                    "delays=D")  # fmt: skip
    if matrices:
        labels, objs, by_position = _matrix_labels(agents, leader)
        edges = _matrix_edges(adjacency, delays, [leader, *labels])
        nodes: list | None = [leader, *labels]
        canonical = True
    else:
        edges, nodes, canonical = _graph_edges(graph)
        if nodes is not None and leader not in nodes:
            raise _fail(
                f"leader: {leader!r} is not a node of the graph (leader= names the exosystem's "
                "node)"
            )
        labels, objs, by_position = _agent_labels(agents, nodes, edges, leader)
    if len(objs) == 0:
        raise _fail("agents: expected at least one agent")
    index: dict[Hashable, int] = {}
    seen_text: dict[str, Hashable] = {}
    for i, lab in enumerate(labels, 1):
        if lab == leader:
            raise _fail(
                f"agents: the label {lab!r} is the leader (leader={leader!r}, the exosystem's "
                "node); expected agents with other labels"
            )
        if lab in index:
            raise _fail(f"agents: the label {lab!r} is given twice")
        text = _label(lab)
        if text in seen_text or text == _label(leader):
            other = seen_text.get(text, leader)
            raise _fail(
                f"agents: the labels {other!r} and {lab!r} both read {text!r}; expected labels "
                "that differ as text (results name the agents by them)"
            )
        seen_text[text] = lab
        index[lab] = i
    # the systems, with their options
    opts = _options(options, labels, by_position)
    systems = [("exosystem", exo_sys)] if exo_sys is not None else []
    given_dt = None if dt is None else timebase.check_dt(dt)
    ags: list[Agent] = []
    for i, (lab, obj) in enumerate(zip(labels, objs, strict=True), 1):
        where = f"agents[{i}]"
        obj = _as_statespace(obj, where if by_position else f"{where} ({_label(lab)})")
        if is_statespace(obj):
            systems.append((where if by_position else f"{where} ({_label(lab)})", obj))
            ag = agent_from_statespace(obj, where)
        elif isinstance(obj, Agent):
            ag = obj
        elif isinstance(obj, Mapping):
            ag = agent_from_table(obj, where, given_dt, rounding)
        else:
            raise _fail(
                f"{where} ({_label(lab)}): expected a control.StateSpace or TransferFunction, a "
                f"dict with A, B, C or an Agent, got {type(obj).__name__}"
            )
        extra = dict(opts[i - 1])
        validation.check_keys(extra, OPTION_KEYS, f"options[{lab!r}]", error=ScenarioError)
        K = extra.pop("K", ag.K)
        if K is not None and gain_convention == "control" and "K" in opts[i - 1]:
            K = -np.asarray(K, dtype=float)
        if ag.name is None and not by_position:
            extra.setdefault("name", _label(lab))
        ags.append(_with(ag, K=K, **_option_fields(extra, f"options[{lab!r}]", given_dt)))
    dt = timebase.check_models_dt(systems, given_dt)
    # the edges, by the agents' numbers, each read like an [[edges]] table
    eds: list[Edge] = []
    for u, w, data in edges:
        text = f"{_label(u)} -> {_label(w)}"
        for node in (u, w):
            if node != leader and node not in index:
                raise _fail(
                    f"graph: node {node!r} (edge {text}) is neither the leader ({leader!r}) nor "
                    "one of the agents"
                )
        if w == leader:
            raise _fail(
                f"graph: edge {text} goes into the leader {leader!r} (the exosystem receives from "
                "no one); expected edges out of it"
            )
        j, i = (0 if u == leader else index[u]), index[w]
        table = _edge_table(
            data,
            text,
            "delay" if canonical else delay,
            "weight" if canonical else weight,
            delay_unit,
            dt,
        )
        eds.append(edge_from_table({"from": j, "to": i, **table}, f"graph[{text}]", dt, rounding))
    eds.sort(key=lambda e: (e.source, e.target))
    if duration is not None:
        if steps is not None:
            raise _fail("duration: expected steps or duration, got both")
        steps = timebase.duration_steps(duration, dt, "duration")
    net = None
    if network is not None:
        net = (
            channels.network_from_table(network, dt, rounding)
            if isinstance(network, Mapping)
            else network
        )
    exo_name = None if isinstance(leader, int) and leader == 0 else _label(leader)
    return build_scenario(
        S, F, v0, ags, eds, steps=DEFAULT_STEPS if steps is None else steps, beta=beta,
        controller=controller, q_weight=q_weight, r_weight=r_weight, gain_method=gain_method,
        name=name, allow_cycles=allow_cycles, dt=dt, S_c=S_c, network=net, exo_name=exo_name,
    )  # fmt: skip


def _matrix_labels(agents: Any, leader: Hashable) -> tuple[list[Hashable], list[Any], bool]:
    """``(labels, objects, by_position)`` of the agents of ``adjacency=``/``delays=``: node
    ``i`` of the matrices is the ``i``-th agent."""
    labels, objs = _split_agents(agents)
    if labels is not None:
        return labels, objs, False
    return list(range(1, len(objs) + 1)), objs, True


def _options(options: Any, labels: list, by_position: bool) -> list[Mapping]:
    if options is None:
        return [{} for _ in labels]
    if isinstance(options, Mapping):
        unknown = [k for k in options if k not in labels]
        if unknown:
            raise _fail(f"options: {unknown[0]!r} is not one of the agents")
        return [options.get(lab) or {} for lab in labels]
    opts = list(options)
    if len(opts) != len(labels):
        raise _fail(f"options: expected {len(labels)} entries (one per agent), got {len(opts)}")
    for k, o in enumerate(opts):
        if o is not None and not isinstance(o, Mapping):
            raise _fail(f"options[{k}]: expected a dict, got {validation.describe(o)}")
    return [o or {} for o in opts]


def _option_fields(extra: Mapping, where: str, dt: float | None) -> dict[str, Any]:
    """The options of one agent as :class:`Agent` fields: the design keys (``Q``, ``poles``,
    ...) become its :class:`~predsync.scenario.specs.GainSpec`, ``plant`` its
    :class:`~predsync.scenario.specs.PlantSpec`."""
    out = {k: v for k, v in extra.items() if k not in specs.GAIN_KEYS and k != "plant"}
    gains = specs.gain_spec_from_table(extra, where)
    if gains is not None:
        out["gains"] = gains
    if "plant" in extra:
        out["plant"] = specs.plant_spec_from_table(extra["plant"], f"{where}.plant")
    return out


def _with(ag: Agent, **changes: Any) -> Agent:
    from dataclasses import replace

    return replace(ag, **changes)


# --------------------------------------------------------------------------- constructors


def _agent_from_any(obj: Any, i: int, dt: float | None = None) -> Agent:
    where = f"agents[{i}]"
    if isinstance(obj, Agent):
        return obj
    from predsync.scenario.interop import agent_from_statespace, is_statespace

    if is_statespace(obj):
        return agent_from_statespace(obj, where)
    if isinstance(obj, Mapping):
        return agent_from_table(obj, where, time_dt(dt))
    raise fail(
        f"{where}: expected a dict with A, B, C (and optional K, L, x0, xi0, xhat0, name, F, "
        "continuous), an "
        f"Agent or a control.StateSpace, got {type(obj).__name__}"
    )


def _edge_from_any(obj: Any, k: int, dt: float | None = None) -> Edge:
    where = f"edges[{k}]"
    if isinstance(obj, Edge):
        return obj
    if isinstance(obj, Mapping):
        return edge_from_table(obj, where, time_dt(dt), None)
    if isinstance(obj, list | tuple) and len(obj) in (3, 4):
        return Edge(*obj) if len(obj) == 4 else Edge(obj[0], obj[1], obj[2], 1.0)
    raise fail(
        f"{where}: expected a tuple (from, to, delay) or (from, to, delay, weight), an Edge or a "
        f"dict, got {describe(obj)}"
    )


def scenario_from_arrays(
    S,
    F,
    v0,
    agents: Sequence[Mapping | Agent],
    edges: Iterable[tuple | Edge | Mapping],
    *,
    steps: int = DEFAULT_STEPS,
    beta: float | None = None,
    controller: str = "state",
    q_weight: float = 1.0,
    r_weight: float = 1.0,
    gain_method: str = "lqr",
    name: str = "scenario",
    allow_cycles: bool = False,
    dt: float | None = None,
) -> Scenario:
    """Build and validate a scenario from arrays.

    Parameters
    ----------
    S, F, v0 : array_like
        Exosystem ``v(k+1) = S v(k)``, ``e_i = C_i x_i + F v``, ``v(0) = v0``.
    agents : sequence of dict
        Agent ``i`` is ``agents[i-1]``: ``dict(A=..., B=..., C=...)`` with optional
        ``K``, ``L``, ``x0``, ``xi0``, ``xhat0``, ``name`` (an :class:`Agent` or a
        discrete-time ``control.StateSpace`` is accepted too).
    edges : iterable of tuple
        ``(j, i, delay)`` or ``(j, i, delay, weight)``: agent ``i`` receives from
        ``j`` with delay ``tau_{j,i}`` (integer >= 1) and weight ``a_{i,j}`` (default 1).
    steps, beta, controller, q_weight, r_weight, gain_method, name
        As in the file format (``beta=None``: chosen by the design).
    allow_cycles : bool, default False
    dt : float, optional
        The sampling period in seconds (docs/time.md): then an edge may be a dict with
        ``delay_s`` (and ``rounding``), and an agent dict may say ``continuous=True``.

    Examples
    --------
    >>> sc = scenario_from_arrays(
    ...     S=[[1.0]], F=[[-1.0]], v0=[1.0],
    ...     agents=[dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])] * 2,
    ...     edges=[(0, 1, 2), (1, 2, 3, 0.5)],
    ... )
    >>> sc.delays(), sc.weights()
    ({(0, 1): 2, (1, 2): 3}, {(0, 1): 1.0, (1, 2): 0.5})
    """
    ags = [_agent_from_any(a, i, dt) for i, a in enumerate(agents, 1)]
    eds = [_edge_from_any(e, k, dt) for k, e in enumerate(edges)]
    return build_scenario(
        S, F, v0, ags, eds, steps=steps, beta=beta, controller=controller, q_weight=q_weight,
        r_weight=r_weight, gain_method=gain_method, name=name, allow_cycles=allow_cycles, dt=dt,
    )  # fmt: skip


def scenario_from_statespace(*args: Any, **kwargs: Any) -> Scenario:
    """Build and validate a scenario from python-control ``StateSpace`` agents.

    Two call forms, both through :func:`predsync.scenario.interop.from_control` (one code path):

    * ``scenario_from_statespace(systems, graph, S=S, F=F, v0=v0, ...)`` -- the systems and
      a graph (a ``networkx.DiGraph`` or a list of ``(j, i, delay[, weight])``), the
      exosystem by keyword;
    * ``scenario_from_statespace(S, F, v0, systems, edges, ...)`` -- the historical order.

    Every system must have ``D = 0`` (eq. (1) has no feedthrough); a continuous-time system
    (``dt = 0``) is discretized by zero-order hold on ``dt`` (a keyword, or the discrete
    systems' common ``dt``). ``agent_options`` (per agent: ``K``, ``L``, ``x0``, ``xi0``,
    ``xhat0``, ``F``, ``name``) and the other keywords are those of
    :func:`~predsync.scenario.interop.from_control` and :func:`scenario_from_arrays`.

    Examples
    --------
    >>> import control
    >>> sys = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    >>> sc = scenario_from_statespace([sys], [(0, 1, 3)], S=[[1.0]], F=[[-1.0]], v0=[1.0])
    >>> sc.agent(1).A, sc.delays()
    (array([[0.5]]), {(0, 1): 3})
    >>> scenario_from_statespace([[1.0]], [[-1.0]], [1.0], [sys], [(0, 1, 3)]).delays()
    {(0, 1): 3}
    >>> cont = control.ss(-1.0, 1.0, 1.0, 0.0)  # continuous time: needs dt
    >>> sc = scenario_from_statespace([cont], [(0, 1, 3)], S=[[1.0]], F=[[-1.0]], v0=[1.0], dt=0.1)
    >>> sc.agent(1).continuous, sc.dt
    (True, 0.1)
    """
    from predsync.scenario.interop import from_control

    S, F, v0 = kwargs.pop("S", None), kwargs.pop("F", None), kwargs.pop("v0", None)
    systems, graph = kwargs.pop("systems", None), kwargs.pop("edges", kwargs.pop("graph", None))
    if len(args) == 5 and S is None:
        S, F, v0, systems, graph = args
    elif len(args) <= 2:
        given = list(args) + [None] * (2 - len(args))
        systems = given[0] if given[0] is not None else systems
        graph = given[1] if given[1] is not None else graph
    else:
        raise fail(
            "scenario_from_statespace: expected (systems, graph, S=..., F=..., v0=...) or "
            f"(S, F, v0, systems, edges), got {len(args)} positional arguments"
        )
    for key, val in (("S", S), ("F", F), ("v0", v0), ("systems", systems), ("graph", graph)):
        if val is None:
            raise fail(f"{key}: required argument is missing")
    options = kwargs.pop("agent_options", None)
    return from_control(systems, graph, exosystem=(S, F), v0=v0, options=options, **kwargs)


def scenario_from_digraph(
    S, F, v0, agents: Sequence[Mapping | Agent | Any], graph: Any, **kwargs: Any
) -> Scenario:
    """Build and validate a scenario whose graph is a networkx ``DiGraph``.

    The graph's nodes are the exosystem (``leader``, default ``0``) and the agents, with any
    hashable labels; an edge ``(j, i)`` means ``i`` receives from ``j`` and carries the
    attribute ``delay`` (integer >= 1 steps; or seconds with ``delay_unit="s"`` and ``dt``)
    and maybe ``weight`` (> 0, default 1); other attributes are ignored. Through
    :func:`predsync.scenario.interop.from_control` (its keywords apply: ``leader``, ``delay``,
    ``weight``, ``dt``, ``options``, ...).

    Examples
    --------
    >>> import networkx as nx
    >>> g = nx.DiGraph()
    >>> g.add_edge(0, 1, delay=2, label="radio")
    >>> g.add_edge(1, 2, delay=3, weight=0.5)
    >>> ag = dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    >>> scenario_from_digraph([[1.0]], [[-1.0]], [1.0], [ag, ag], g).delays()
    {(0, 1): 2, (1, 2): 3}
    >>> h = nx.DiGraph([("exo", "a", {"delay": 2}), ("a", "b", {"delay": 1})])
    >>> sc = scenario_from_digraph([[1.0]], [[-1.0]], [1.0], {"a": ag, "b": ag}, h, leader="exo")
    >>> [a.name for a in sc.agents]
    ['a', 'b']
    """
    from predsync.scenario.interop import from_control

    return from_control(agents, graph, exosystem=(S, F), v0=v0, **kwargs)
