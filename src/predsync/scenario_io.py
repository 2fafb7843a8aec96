"""Scenario files (TOML, format version 1), constructors and validation.

A scenario file has these keys (node 0 is the exosystem, agents are numbered
``1..N`` by their order in the file; see ``docs/scenario-format.md``)::

    version = 1                      # optional, the only version is 1
    name = "paper-example"           # optional (default: the file's stem)
    steps = 300                      # optional (default 300): states at k = 0..K
    [exosystem]                      # required: S (q x q), F (p x q), v0 (q)
    [[agents]]                       # required, one table per agent
                                     #   A, B, C required; K, L, x0, xi0, xhat0, name optional
    [[edges]]                        # required: from, to, delay (integer >= 1), weight (default 1)
    [protocol]                       # optional: beta, controller, q_weight, r_weight, gain_method,
                                     #   receive, send
    [network]                        # optional: seed and default channel keys (docs/networks.md)

Edges may carry channel keys (``jitter``, ``loss``, ``burst``, ``true_delay``, ``margin``,
``bound``) and agents a ``clock_offset``; without them the network is the paper's.

Every public constructor here validates at the boundary: bad input raises
:class:`~predsync.errors.ScenarioError` with one line that names the field and
says what was expected, e.g. ``agents[2].B: expected 3 rows to match A (3x3),
got 2``. Agents are named 1-based as in the paper (``agents[1]`` is agent 1);
edges by their 0-based position in the file (``edges[0]`` is the first
``[[edges]]`` table), with ``(j -> i)`` shown.

Delays must be integers: a TOML float such as ``4.0`` is refused (write ``4``),
and so is a Python ``float`` in the API, so a delay is never rounded silently.
Unknown keys are refused, naming the key and the closest valid one, so that a
typo cannot pass silently.

Examples
--------
>>> sc = loads_scenario('''
... name = "two"
... [exosystem]
... S = [[1.0]]
... F = [[-1.0]]
... v0 = [1.0]
... [[agents]]
... A = [[0.5]]
... B = [[1.0]]
... C = [[1.0]]
... [[edges]]
... from = 0
... to = 1
... delay = 2
... ''')
>>> sc.N, sc.delays(), sc.steps
(1, {(0, 1): 2}, 300)
>>> loads_scenario(sc.to_toml()).delays() == sc.delays()
True
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from predsync import network as _net
from predsync import timebase, validation
from predsync.errors import ScenarioError
from predsync.model import Agent, Edge, Exosystem, Protocol, Scenario
from predsync.vocabulary import CONTROLLERS, DELAY_ROUNDING, GAIN_METHODS, RECEIVE, SEND

__all__ = [
    "FORMAT_VERSION",
    "DEFAULT_STEPS",
    "load_scenario",
    "loads_scenario",
    "dump_scenario",
    "scenario_from_arrays",
    "scenario_from_statespace",
    "scenario_from_digraph",
    "validate",
    "make_acyclic",
    "scenario_diff",
]

#: the only scenario file format version
FORMAT_VERSION = 1
#: ``steps`` when a file or constructor does not give it
DEFAULT_STEPS = 300

_TOP_KEYS: tuple[str, ...] = (
    "version",
    "name",
    "steps",
    "exosystem",
    "agents",
    "edges",
    "protocol",
    "network",
)
_EXO_KEYS: tuple[str, ...] = ("S", "F", "v0")
_AGENT_KEYS: tuple[str, ...] = (
    "name",
    "A",
    "B",
    "C",
    "K",
    "L",
    "x0",
    "xi0",
    "xhat0",
    "clock_offset",
)
_EDGE_KEYS: tuple[str, ...] = ("from", "to", "delay", "weight", *_net.CHANNEL_KEYS)
_PROTOCOL_KEYS = ("beta", "controller", "q_weight", "r_weight", "gain_method", "receive", "send")
# time and per-agent references (docs/time.md): parsed by the functions of the section
# "time, continuous models and references" below
_TOP_KEYS += ("dt", "rounding")
_EXO_KEYS += ("continuous",)
_AGENT_KEYS += ("F", "continuous", "clock_offset_s")
_EDGE_SECONDS_KEYS: tuple[str, ...] = ("delay_s", *_net.CHANNEL_SECONDS_KEYS)
_EDGE_KEYS += (*_EDGE_SECONDS_KEYS, "rounding")


# --------------------------------------------------------------------------- helpers
# The checked conversions of :mod:`predsync.validation`, raising ScenarioError.

_fail = ScenarioError
_describe = validation.describe
_is_number = validation.is_number
_is_integer = validation.is_integer
_shape = validation.shape_text
_plural = validation.plural
_check_keys = partial(validation.check_keys, error=ScenarioError)
#: every real number of a scenario is finite and of magnitude <= MAX_MAGNITUDE
_MAX_ABS = validation.MAX_MAGNITUDE
_as_matrix = partial(validation.as_matrix, max_abs=_MAX_ABS, error=ScenarioError)
_as_vector = partial(validation.as_vector, max_abs=_MAX_ABS, error=ScenarioError)
_choice = partial(validation.as_choice, error=ScenarioError)


def _finite(value: Any, where: str, *, positive: bool = False, context: str = "") -> float:
    return validation.as_float(
        value, where, positive=positive, max_abs=_MAX_ABS, context=context, error=ScenarioError
    )


def _integer(
    value: Any, where: str, *, minimum: int, maximum: int, what: str = "", context: str = ""
) -> int:
    return validation.as_int(
        value,
        where,
        minimum=minimum,
        maximum=maximum,
        what=what,
        context=context,
        error=ScenarioError,
    )


# --------------------------------------------------------------------------- validation


def _validate_agent(i: int, ag: Agent, q: int, p: int, dt: float | None = None) -> Agent:
    where = f"agents[{i}]"
    if not isinstance(ag, Agent):
        raise _fail(f"{where}: expected a predsync.model.Agent, got {type(ag).__name__}")
    if ag.name is not None and not isinstance(ag.name, str):
        raise _fail(f"{where}.name: expected a string, got {_describe(ag.name)}")
    ag = _discretize_agent(ag, where, dt)  # a continuous-time agent: A, B by ZOH
    A = _as_matrix(ag.A, f"{where}.A")
    if A.shape[0] != A.shape[1]:
        raise _fail(f"{where}.A: expected a square matrix, got {_shape(A)}")
    n = A.shape[0]
    B = _as_matrix(ag.B, f"{where}.B")
    if B.shape[0] != n:
        raise _fail(
            f"{where}.B: expected {_plural(n, 'row')} to match A ({_shape(A)}), got {B.shape[0]}"
        )
    m = B.shape[1]
    C = _as_matrix(ag.C, f"{where}.C")
    if C.shape[1] != n:
        raise _fail(
            f"{where}.C: expected {_plural(n, 'column')} to match A ({_shape(A)}), got {C.shape[1]}"
        )
    if C.shape[0] != p:
        raise _fail(
            f"{where}.C: expected {_plural(p, 'row')} to match F ({p}x{q}: p = {p} regulated "
            f"outputs), got {C.shape[0]}"
        )
    K = None
    if ag.K is not None:
        K = _as_matrix(ag.K, f"{where}.K")
        if K.shape != (m, n):
            raise _fail(
                f"{where}.K: expected shape {m}x{n} (m x n: B is {_shape(B)}, A is {_shape(A)}), "
                f"got {_shape(K)}"
            )
    L = None
    if ag.L is not None:
        L = _as_matrix(ag.L, f"{where}.L")
        if L.shape != (n, p):
            raise _fail(
                f"{where}.L: expected shape {n}x{p} (n x p: A is {_shape(A)}, C is {_shape(C)}), "
                f"got {_shape(L)}"
            )
    vecs: dict[str, Any] = {}  # x0, xi0, xhat0: arrays or None
    for key, size, why in (
        ("x0", n, f"n = {n}: A is {_shape(A)}"),
        ("xi0", q, f"q = {q}: S is {q}x{q}"),
        ("xhat0", n, f"n = {n}: A is {_shape(A)}"),
    ):
        val = getattr(ag, key)
        if val is None:
            vecs[key] = None
            continue
        v = _as_vector(val, f"{where}.{key}")
        if v.shape[0] != size:
            raise _fail(
                f"{where}.{key}: expected {_plural(size, 'entry')} ({why}), got {v.shape[0]}"
            )
        vecs[key] = v
    F_i = _reference_map(ag.F, where, p, q)
    return Agent(
        A=A,
        B=B,
        C=C,
        K=K,
        L=L,
        name=ag.name,
        F=F_i,
        A_c=ag.A_c,
        B_c=ag.B_c,
        **vecs,
        **_agent_network(ag, where),
    )


def _edge_label(e: Edge) -> str:
    return f"{e.source} -> {e.target}"


def _validate_edges(edges: Sequence[Edge], N: int) -> tuple[Edge, ...]:
    out: list[Edge] = []
    seen: dict[tuple[int, int], int] = {}
    for k, e in enumerate(edges):
        where = f"edges[{k}]"
        if not isinstance(e, Edge):
            raise _fail(f"{where}: expected a predsync.model.Edge, got {type(e).__name__}")
        for attr, key in (("source", "from"), ("target", "to")):
            val = getattr(e, attr)
            if not _is_integer(val):
                raise _fail(f"{where}.{key}: expected an integer node index, got {_describe(val)}")
        j, i = int(e.source), int(e.target)
        for node, key in ((j, "from"), (i, "to")):
            if abs(node) >= 10**20:  # not worth spelling out in the edge's label
                raise _fail(
                    f"{where}.{key}: expected 0 (the exosystem) or an agent 1..{N}, got "
                    f"{_describe(node)}"
                )
        label = f"{where} ({j} -> {i})"
        for node, key in ((j, "from"), (i, "to")):
            if not 0 <= node <= N:
                raise _fail(
                    f"{label}: {key} = {node} is not a node; expected 0 (the exosystem) or an "
                    f"agent 1..{N}"
                )
        if i == 0:
            raise _fail(
                f"{label}: edges into node 0 are not allowed (the exosystem receives from no "
                f"one); expected to = 1..{N}"
            )
        if i == j:
            raise _fail(f"{label}: self-loop; expected from != to")
        if (j, i) in seen:
            raise _fail(f"{label}: duplicate of edges[{seen[(j, i)]}] ({j} -> {i})")
        seen[(j, i)] = k
        delay = _integer(
            e.delay,
            f"{where}.delay",
            minimum=1,
            maximum=validation.MAX_DELAY,
            what=" (time steps)",
            context=f"edge {j} -> {i}",
        )
        weight = _finite(e.weight, f"{where}.weight", positive=True, context=f"edge {j} -> {i}")
        out.append(Edge(j, i, delay, weight, _edge_channel(e, where, f"edge {j} -> {i}")))
    return tuple(out)


def _validate_protocol(pr: Protocol) -> Protocol:
    if not isinstance(pr, Protocol):
        raise _fail(f"protocol: expected a predsync.model.Protocol, got {type(pr).__name__}")
    beta = None if pr.beta is None else _finite(pr.beta, "protocol.beta")
    return Protocol(
        beta=beta,
        controller=_choice(pr.controller, CONTROLLERS, "protocol.controller"),
        q_weight=_finite(pr.q_weight, "protocol.q_weight", positive=True),
        r_weight=_finite(pr.r_weight, "protocol.r_weight", positive=True),
        gain_method=_choice(pr.gain_method, GAIN_METHODS, "protocol.gain_method"),
        **_protocol_network(pr),
    )


def validate(sc: Scenario, *, allow_cycles: bool = False) -> Scenario:
    """Check a scenario and return it with every value normalised.

    Arrays become finite ``float64`` ndarrays, delays ``int`` and weights
    ``float``. Checks, in this order: the exosystem's shapes; every agent's
    shapes (``A`` square, ``B`` with ``n`` rows, ``C`` ``p x n``, ``K`` ``m x n``,
    ``L`` ``n x p``, ``x0``/``xhat0`` of length ``n``, ``xi0`` of length ``q``);
    ``steps``; the protocol; every edge (integer nodes that exist, not into node
    0, no self-loop, no duplicate, integer delay ``>= 1``, weight ``> 0``); every
    agent receives from someone and is reachable from node 0; and, unless
    ``allow_cycles``, the graph is acyclic (Assumption 1).

    Parameters
    ----------
    sc : Scenario
    allow_cycles : bool, default False
        Skip the acyclicity check (for :func:`make_acyclic`).

    Returns
    -------
    Scenario
        A normalised copy.

    Raises
    ------
    ScenarioError
        One line naming the first field that is wrong and what was expected.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> validate(paper_example()).N
    4
    >>> from dataclasses import replace
    >>> bad = replace(paper_example(), steps=0)
    >>> validate(bad)
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: steps: expected an integer in 1..1,000,000,000, got 0
    """
    if not isinstance(sc, Scenario):
        raise _fail(f"scenario: expected a predsync.model.Scenario, got {type(sc).__name__}")
    if not isinstance(sc.name, str):
        raise _fail(f"name: expected a string, got {_describe(sc.name)}")
    exo = sc.exosystem
    if not isinstance(exo, Exosystem):
        raise _fail(f"exosystem: expected a predsync.model.Exosystem, got {type(exo).__name__}")
    dt = _time_dt(sc.dt)
    S, S_c = _exosystem_matrices(exo, dt)
    S = _as_matrix(S, "exosystem.S")
    if S.shape[0] != S.shape[1]:
        raise _fail(f"exosystem.S: expected a square matrix, got {_shape(S)}")
    q = S.shape[0]
    F = _as_matrix(exo.F, "exosystem.F")
    if F.shape[1] != q:
        raise _fail(
            f"exosystem.F: expected {_plural(q, 'column')} to match S ({_shape(S)}), "
            f"got {F.shape[1]}"
        )
    p = F.shape[0]
    v0 = _as_vector(exo.v0, "exosystem.v0")
    if v0.shape[0] != q:
        raise _fail(
            f"exosystem.v0: expected {_plural(q, 'entry')} to match "
            f"S ({_shape(S)}), got {v0.shape[0]}"
        )
    if not isinstance(sc.agents, tuple | list) or len(sc.agents) == 0:
        raise _fail("agents: expected at least one agent ([[agents]] table)")
    for what, items in (("agents", sc.agents), ("edges", sc.edges)):
        if isinstance(items, tuple | list) and len(items) > validation.MAX_COUNT:
            raise _fail(f"{what}: expected at most {validation.MAX_COUNT:,}, got {len(items):,}")
    agents = tuple(_validate_agent(i, ag, q, p, dt) for i, ag in enumerate(sc.agents, 1))
    steps = _integer(sc.steps, "steps", minimum=1, maximum=validation.MAX_STEPS)
    protocol = _validate_protocol(sc.protocol)
    if not isinstance(sc.edges, tuple | list) or len(sc.edges) == 0:
        raise _fail("edges: expected at least one edge ([[edges]] table)")
    N = len(agents)
    edges = _validate_edges(sc.edges, N)
    receivers = {e.target for e in edges}
    for i in range(1, N + 1):
        if i not in receivers:
            raise _fail(
                f"agents[{i}]: receives from no one; expected at least one edge with to = {i} "
                "(every agent needs a directed path from node 0, the exosystem)"
            )
    reached = {0}
    frontier = [0]
    out: dict[int, list[int]] = {}
    for e in edges:
        out.setdefault(e.source, []).append(e.target)
    while frontier:
        n = frontier.pop()
        for r in out.get(n, []):
            if r not in reached:
                reached.add(r)
                frontier.append(r)
    for i in range(1, N + 1):
        if i not in reached:
            raise _fail(
                f"agents[{i}]: not reachable from node 0 (the exosystem); expected a directed "
                f"path 0 -> ... -> {i}"
            )
    if not allow_cycles:
        from predsync.analysis import _cycle_message, find_cycle

        cyc = find_cycle({(e.source, e.target): e.delay for e in edges})
        if cyc is not None:
            raise _fail(_cycle_message(cyc))
    out_sc = Scenario(
        name=sc.name,
        steps=steps,
        exosystem=Exosystem(S=S, F=F, v0=v0, S_c=S_c),
        agents=agents,
        edges=edges,
        protocol=protocol,
        dt=dt,
        network=_net.check_network(getattr(sc, "network", None)),
    )
    _validate_network_use(out_sc)
    return out_sc


# --------------------------------------------------------------------------- network keys
# Channels, clock offsets, receive and send (docs/networks.md): parsed and checked here,
# modelled in :mod:`predsync.network`.


def _agent_network(ag: Agent, where: str) -> dict[str, Any]:
    """``clock_offset`` of an agent, checked (``None``: 0)."""
    c = getattr(ag, "clock_offset", 0)
    return {"clock_offset": 0 if c is None else _net.check_clock_offset(c, f"{where}.clock_offset")}


def _edge_channel(e: Edge, where: str, context: str) -> _net.Channel | None:
    """An edge's channel keys, checked (``None``: none given)."""
    ch = getattr(e, "channel", None)
    if ch is None:
        return None
    ch = _net.check_channel(ch, where, context)
    return ch if ch.given() else None


def _protocol_network(pr: Protocol) -> dict[str, Any]:
    """``protocol.receive`` and ``protocol.send``, checked."""
    return {
        "receive": _choice(pr.receive, RECEIVE, "protocol.receive"),
        "send": _choice(pr.send, SEND, "protocol.send"),
    }


def _validate_network_use(sc: Scenario) -> None:
    """Every edge's bound covers its delay; ``send = "shift"`` needs stamps (not ``nominal``)."""
    _net.edge_channels(sc)  # raises for a bound below the delay, naming the edge
    if sc.protocol.send == "shift" and sc.protocol.receive == "nominal":
        raise _fail(
            'protocol.send: "shift" rebuilds windows by stamp, which receive = "nominal" '
            'does not read; expected send = "full" with nominal, or receive = "freshest" '
            'or "playout"'
        )


def _network_from_dict(
    data: Mapping, dt: float | None = None, rounding: str | None = None
) -> _net.Network | None:
    return None if "network" not in data else _net.network_from_table(data["network"], dt, rounding)


def _network_lines(sc: Scenario) -> list[str]:
    """The ``[network]`` section of :func:`dump_scenario` (empty without one)."""
    net = sc.network
    if net is None:
        return []
    out = ["", "[network]", f"seed = {net.seed}"]
    out += _net.channel_to_toml(net.defaults)
    return out


def _network_diff(a: Scenario, b: Scenario) -> list[str]:
    """:func:`scenario_diff` of channels, clock offsets, ``[network]``, receive and send."""
    diffs = []
    for key in ("receive", "send"):
        x, y = getattr(a.protocol, key), getattr(b.protocol, key)
        if x != y:
            diffs.append(f"protocol.{key}: {x!r} != {y!r}")
    if a.network != b.network:
        diffs.append(f"network: {a.network} != {b.network}")
    if a.N == b.N:
        for i, (x, y) in enumerate(zip(a.agents, b.agents, strict=True), 1):
            if x.clock_offset != y.clock_offset:
                diffs.append(f"agents[{i}].clock_offset: {x.clock_offset} != {y.clock_offset}")
    if len(a.edges) == len(b.edges):
        for k, (x, y) in enumerate(zip(a.edges, b.edges, strict=True)):
            if (x.channel or _net.Channel()) != (y.channel or _net.Channel()):
                diffs.append(f"edges[{k}].channel: {x.channel} != {y.channel}")
    return diffs


# --------------------------------------------------------------------------- time, continuous
# models and references (docs/time.md): the keys dt, rounding, delay_s, continuous, F


def _flag(value: Any, where: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise _fail(f"{where}: expected true or false, got {_describe(value)}")
    return bool(value)


def _time_dt(dt: Any) -> float | None:
    """The scenario's sampling period, checked (``None``: steps only)."""
    return None if dt is None else timebase.check_dt(dt)


def _rounding(value: Any, where: str) -> str | None:
    return None if value is None else _choice(value, DELAY_ROUNDING, where)


def _time_from_table(data: Mapping) -> tuple[float | None, str | None]:
    """The top-level ``dt`` (seconds) and ``rounding`` of a file."""
    dt = _time_dt(data.get("dt"))
    rounding = _rounding(data.get("rounding"), "rounding")
    if rounding is not None and dt is None:
        raise _fail(
            "rounding: applies to times in seconds (delay_s, jitter_s, ...), which need the "
            "sampling period dt; expected a top-level dt = ... (seconds)"
        )
    return dt, rounding


def _exosystem_from_table(t: Mapping) -> Exosystem:
    """``[exosystem]``; with ``continuous = true`` its ``S`` is ``S_c`` (``dv/dt = S_c v``)."""
    if _flag(t.get("continuous", False), "exosystem.continuous"):
        return Exosystem(S=None, F=t["F"], v0=t["v0"], S_c=t["S"])  # type: ignore[arg-type]
    return Exosystem(S=t["S"], F=t["F"], v0=t["v0"])


def _agent_from_table(
    t: Mapping, where: str, dt: float | None = None, rounding: str | None = None
) -> Agent:
    """One ``[[agents]]`` table (or dict); with ``continuous = true`` its ``A``, ``B`` are
    ``A_c``, ``B_c``; ``clock_offset_s`` (seconds) becomes ``clock_offset`` (steps of ``dt``)."""
    _check_keys(t, _AGENT_KEYS, where)
    for key in ("A", "B", "C"):
        if t.get(key) is None:
            raise _fail(f"{where}.{key}: required key is missing")
    kw: dict[str, Any] = {
        k: t.get(k) for k in _AGENT_KEYS if k not in ("continuous", "clock_offset_s")
    }
    kw["clock_offset"] = _clock_offset_from_table(t, where, dt, rounding)
    if _flag(t.get("continuous", False), f"{where}.continuous"):
        kw["A_c"], kw["B_c"] = kw["A"], kw["B"]
        kw["A"] = kw["B"] = None
    return Agent(**kw)


def _edge_from_table(t: Mapping, where: str, dt: float | None, rounding: str | None) -> Edge:
    """One ``[[edges]]`` table (or dict): ``delay`` in steps or ``delay_s`` in seconds, and
    the channel keys, each in steps or in seconds (``jitter_s``, ...; docs/time.md)."""
    _check_keys(t, _EDGE_KEYS, where)
    for key in ("from", "to"):
        if key not in t:
            raise _fail(f"{where}.{key}: required key is missing")
    context = f"edge {t['from']!s} -> {t['to']!s}"
    if "rounding" in t and not any(k in t for k in _EDGE_SECONDS_KEYS):
        raise _fail(
            f"{where}.rounding: applies to the keys in seconds ({', '.join(_EDGE_SECONDS_KEYS)}), "
            "not to keys in steps"
        )
    rounding = _rounding(t.get("rounding"), f"{where}.rounding") or rounding
    delay = timebase.steps_of_key(t, "delay", dt, rounding=rounding, where=where, context=context)
    if delay is None:
        raise _fail(f"{where}.delay: required key is missing")
    ch = _net.channel_from_table(t, where, dt, rounding, context)
    return Edge(t["from"], t["to"], delay, t.get("weight", 1.0), ch if ch.given() else None)


def _clock_offset_from_table(t: Mapping, where: str, dt: float | None, rounding: str | None) -> Any:
    """``clock_offset`` (steps) or ``clock_offset_s`` (seconds) of an ``[[agents]]`` table."""
    return timebase.steps_of_key(
        t, "clock_offset", dt, rounding=rounding, where=where, minimum=-validation.MAX_DELAY
    )


@functools.lru_cache(maxsize=4096)
def _zoh_cached(key: tuple) -> tuple[np.ndarray, np.ndarray]:
    (a, sa), (b, sb), dt = key
    A_c = np.frombuffer(a).reshape(sa)
    B_c = np.frombuffer(b).reshape(sb)
    return timebase.zoh(A_c, B_c, dt)


def _discretize_agent(ag: Agent, where: str, dt: float | None) -> Agent:
    """A continuous-time agent (``A_c``, ``B_c``) with ``A``, ``B`` its ZOH discretization."""
    if ag.A_c is None and ag.B_c is None:
        return ag
    if dt is None:
        raise _fail(
            f"{where}.continuous: a continuous-time agent needs the sampling period dt "
            "(top-level dt = ..., seconds) to be discretized"
        )
    A_c = _as_matrix(ag.A_c, f"{where}.A")
    if A_c.shape[0] != A_c.shape[1]:
        raise _fail(f"{where}.A: expected a square matrix, got {_shape(A_c)}")
    if ag.B_c is None:
        raise _fail(f"{where}.B: required key is missing")
    B_c = _as_matrix(ag.B_c, f"{where}.B")
    if B_c.shape[0] != A_c.shape[0]:
        raise _fail(
            f"{where}.B: expected {_plural(A_c.shape[0], 'row')} to match A ({_shape(A_c)}), "
            f"got {B_c.shape[0]}"
        )
    A_c, B_c = np.ascontiguousarray(A_c), np.ascontiguousarray(B_c)
    with np.errstate(all="ignore"):
        A, B = _zoh_cached(((A_c.tobytes(), A_c.shape), (B_c.tobytes(), B_c.shape), float(dt)))
    big = max(float(np.abs(A).max(initial=0.0)), float(np.abs(B).max(initial=0.0)))
    if not big <= _MAX_ABS:  # also NaN
        raise _fail(
            f"{where}.A: the zero-order-hold discretization expm(A dt) over dt = {dt:g} s has "
            f"entries of magnitude {big:.3g}; expected at most 1e12 (a smaller dt, or other units)"
        )
    return replace(ag, A=A.copy(), B=B.copy(), A_c=A_c, B_c=B_c)


def _exosystem_matrices(exo: Exosystem, dt: float | None) -> tuple[Any, np.ndarray | None]:
    """``(S, S_c)``: for a continuous-time exosystem ``S = expm(S_c dt)``, checked marginally
    stable (:func:`predsync.timebase.discretize_exosystem`)."""
    if exo.S_c is None:
        return exo.S, None
    if dt is None:
        raise _fail(
            "exosystem.continuous: a continuous-time exosystem needs the sampling period dt "
            "(top-level dt = ..., seconds) to be discretized"
        )
    S_c = _as_matrix(exo.S_c, "exosystem.S")
    if S_c.shape[0] != S_c.shape[1]:
        raise _fail(f"exosystem.S: expected a square matrix, got {_shape(S_c)}")
    with np.errstate(all="ignore"):
        S = timebase.discretize_exosystem(S_c, dt, where="exosystem.S")
    return S, S_c


def _reference_map(F_i: Any, where: str, p: int, q: int) -> np.ndarray | None:
    """The agent's own ``F_i`` (``p x q``, like the exosystem's ``F``), or ``None``."""
    if F_i is None:
        return None
    M = _as_matrix(F_i, f"{where}.F")
    if M.shape != (p, q):
        raise _fail(f"{where}.F: expected shape {p}x{q} (p x q, like exosystem.F), got {_shape(M)}")
    return M


# --------------------------------------------------------------------------- TOML reading


def _table(value: Any, where: str, header: str) -> Mapping:
    if not isinstance(value, Mapping):
        raise _fail(f"{where}: expected a table ({header}), got {_describe(value)}")
    return value


def _array_of_tables(value: Any, where: str) -> list:
    if not isinstance(value, list) or not all(isinstance(t, Mapping) for t in value):
        raise _fail(
            f"{where}: expected an array of tables ([[{where}]] sections), got {_describe(value)}"
        )
    return value


def _scenario_from_dict(data: Mapping, *, default_name: str, allow_cycles: bool) -> Scenario:
    _check_keys(data, _TOP_KEYS, "top level")
    if "version" in data:
        v = data["version"]
        if not _is_integer(v) or v != FORMAT_VERSION:
            raise _fail(f"version: expected {FORMAT_VERSION}, got {_describe(v)}")
    name = data.get("name", default_name)
    steps = data.get("steps", DEFAULT_STEPS)
    if "exosystem" not in data:
        raise _fail("exosystem: required table is missing ([exosystem] with S, F, v0)")
    exo_t = _table(data["exosystem"], "exosystem", "[exosystem]")
    _check_keys(exo_t, _EXO_KEYS, "exosystem")
    for key in ("S", "F", "v0"):
        if key not in exo_t:
            raise _fail(f"exosystem.{key}: required key is missing")
    exo = _exosystem_from_table(exo_t)
    dt, rounding = _time_from_table(data)
    if "agents" not in data:
        raise _fail("agents: expected at least one agent ([[agents]] table with A, B, C)")
    agents = []
    for i, t in enumerate(_array_of_tables(data["agents"], "agents"), 1):
        agents.append(_agent_from_table(t, f"agents[{i}]", dt, rounding))
    if "edges" not in data:
        raise _fail("edges: expected at least one edge ([[edges]] table with from, to, delay)")
    edges = []
    for k, t in enumerate(_array_of_tables(data["edges"], "edges")):
        edges.append(_edge_from_table(t, f"edges[{k}]", dt, rounding))
    proto_t = _table(data.get("protocol", {}), "protocol", "[protocol]")
    _check_keys(proto_t, _PROTOCOL_KEYS, "protocol")
    protocol = Protocol(**proto_t)
    sc = Scenario(
        name=name,
        steps=steps,
        exosystem=exo,
        agents=tuple(agents),
        edges=tuple(edges),
        protocol=protocol,
        dt=dt,
        network=_network_from_dict(data, dt, rounding),
    )
    return validate(sc, allow_cycles=allow_cycles)


def loads_scenario(
    text: str, source: str = "<string>", *, allow_cycles: bool = False, name: str | None = None
) -> Scenario:
    """Parse and validate a scenario from TOML text.

    Parameters
    ----------
    text : str
        TOML, format version 1.
    source : str
        Shown at the start of every error message.
    allow_cycles : bool, default False
        Accept a cyclic graph (to be passed to :func:`make_acyclic`).
    name : str, optional
        Scenario name when the text has no ``name`` key (default ``"scenario"``).

    Raises
    ------
    ScenarioError
        ``"<source>: <field>: expected ..., got ..."``; malformed TOML gives
        ``"<source>: malformed TOML: ... (at line L, column C)"``.

    Examples
    --------
    >>> loads_scenario("steps = \\n", source="x.toml")
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: x.toml: malformed TOML: Invalid value (at line 1, column 9)
    """
    data = validation.parse_toml(text, source, error=ScenarioError)
    try:
        return _scenario_from_dict(data, default_name=name or "scenario", allow_cycles=allow_cycles)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def load_scenario(path: str | Path, *, allow_cycles: bool = False) -> Scenario:
    """Read and validate a scenario file (TOML, format version 1).

    The scenario's name defaults to the file's stem.

    Examples
    --------
    >>> load_scenario("no/such/file.toml")
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: no/such/file.toml: no such file
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: expected a scenario file, got a directory") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: expected UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    return loads_scenario(text, source=str(path), allow_cycles=allow_cycles, name=p.stem)


# --------------------------------------------------------------------------- TOML writing


def _fmt_float(x: float) -> str:
    return repr(float(x))  # shortest repr: round-trips exactly; always has '.' or 'e'


def _fmt_vector(v: np.ndarray) -> str:
    return "[" + ", ".join(_fmt_float(x) for x in v) + "]"


def _fmt_matrix(key: str, M: np.ndarray) -> str:
    rows = [_fmt_vector(r) for r in M]
    one_line = f"{key} = [" + ", ".join(rows) + "]"
    if len(one_line) <= 100:
        return one_line
    return f"{key} = [\n" + "".join(f"    {r},\n" for r in rows) + "]"


def _fmt_value(key: str, value: Any) -> str:
    return tomli_w.dumps({key: value}).rstrip("\n")


def dump_scenario(sc: Scenario, *, comment: str | None = None) -> str:
    """The scenario as TOML text (format version 1) that :func:`loads_scenario` reads back.

    Floats are written with ``repr`` precision, so the round trip is exact.
    ``None`` fields (``K``, ``L``, initial states, ``beta``, names) are left out.

    Parameters
    ----------
    sc : Scenario
    comment : str, optional
        Written as ``#`` comment lines at the top.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> text = dump_scenario(paper_example())
    >>> print(text.splitlines()[1])
    version = 1
    >>> back = loads_scenario(text)
    >>> scenario_diff(back, paper_example())
    []
    """
    sc = validate(sc, allow_cycles=True)
    out: list[str] = []
    out.append("# predsync scenario (TOML, format version 1; docs/scenario-format.md)")
    if comment:
        out.extend(f"# {line}".rstrip() for line in comment.splitlines())
    out.append(f"version = {FORMAT_VERSION}")
    out.append(_fmt_value("name", sc.name))
    out.append(f"steps = {sc.steps}")
    if sc.dt is not None:
        out.append(f"dt = {_fmt_float(sc.dt)}  # sampling period, seconds")
    out.append("")
    out.append("[exosystem]")
    if sc.exosystem.S_c is not None:
        out.append("continuous = true  # dv/dt = S v; discretized as expm(S dt)")
        out.append(_fmt_matrix("S", sc.exosystem.S_c))
    else:
        out.append(_fmt_matrix("S", sc.exosystem.S))
    out.append(_fmt_matrix("F", sc.exosystem.F))
    out.append("v0 = " + _fmt_vector(sc.exosystem.v0))
    for i, ag in enumerate(sc.agents, 1):
        out.append("")
        out.append(f"[[agents]]  # agent {i}")
        if ag.name is not None:
            out.append(_fmt_value("name", ag.name))
        if ag.A_c is not None:
            out.append("continuous = true  # dx/dt = A x + B u; discretized by zero-order hold")
        for key in ("A", "B", "C", "K", "L", "F"):
            M = getattr(ag, key)
            if ag.A_c is not None and key in ("A", "B"):
                M = ag.A_c if key == "A" else ag.B_c
            if M is not None:
                out.append(_fmt_matrix(key, M))
        for key in ("x0", "xi0", "xhat0"):
            v = getattr(ag, key)
            if v is not None:
                out.append(f"{key} = " + _fmt_vector(v))
        if ag.clock_offset:
            out.append(f"clock_offset = {ag.clock_offset}")
    for k, e in enumerate(sc.edges):
        out.append("")
        out.append(f"[[edges]]  # edges[{k}]: {e.source} -> {e.target}")
        out.append(f"from = {e.source}")
        out.append(f"to = {e.target}")
        out.append(f"delay = {e.delay}" + ("" if sc.dt is None else f"  # {e.delay * sc.dt:.6g} s"))
        out.append(f"weight = {_fmt_float(e.weight)}")
        out += _net.channel_to_toml(e.channel)
    pr = sc.protocol
    out.append("")
    out.append("[protocol]")
    if pr.beta is not None:
        out.append(f"beta = {_fmt_float(pr.beta)}")
    out.append(_fmt_value("controller", pr.controller))
    out.append(f"q_weight = {_fmt_float(pr.q_weight)}")
    out.append(f"r_weight = {_fmt_float(pr.r_weight)}")
    out.append(_fmt_value("gain_method", pr.gain_method))
    out.append(_fmt_value("receive", pr.receive))
    out.append(_fmt_value("send", pr.send))
    out += _network_lines(sc)
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- constructors


def _agent_from_any(obj: Any, i: int, dt: float | None = None) -> Agent:
    where = f"agents[{i}]"
    if isinstance(obj, Agent):
        return obj
    from predsync.interop import agent_from_statespace, is_statespace

    if is_statespace(obj):
        return agent_from_statespace(obj, where)
    if isinstance(obj, Mapping):
        return _agent_from_table(obj, where, _time_dt(dt))
    raise _fail(
        f"{where}: expected a dict with A, B, C (and optional K, L, x0, xi0, xhat0, name, F, "
        "continuous), an "
        f"Agent or a control.StateSpace, got {type(obj).__name__}"
    )


def _edge_from_any(obj: Any, k: int, dt: float | None = None) -> Edge:
    where = f"edges[{k}]"
    if isinstance(obj, Edge):
        return obj
    if isinstance(obj, Mapping):
        return _edge_from_table(obj, where, _time_dt(dt), None)
    if isinstance(obj, list | tuple) and len(obj) in (3, 4):
        return Edge(*obj) if len(obj) == 4 else Edge(obj[0], obj[1], obj[2], 1.0)
    raise _fail(
        f"{where}: expected a tuple (from, to, delay) or (from, to, delay, weight), an Edge or a "
        f"dict, got {_describe(obj)}"
    )


def _build(
    S, F, v0, agents: Sequence[Agent], edges: Sequence[Edge], *, steps, beta, controller,
    q_weight, r_weight, gain_method, name, allow_cycles, dt=None, S_c=None,
) -> Scenario:  # fmt: skip
    sc = Scenario(
        name=name,
        steps=steps,
        dt=dt,
        exosystem=Exosystem(S=S, F=F, v0=v0, S_c=S_c),
        agents=tuple(agents),
        edges=tuple(edges),
        protocol=Protocol(
            beta=beta,
            controller=controller,
            q_weight=q_weight,
            r_weight=r_weight,
            gain_method=gain_method,
        ),
    )
    return validate(sc, allow_cycles=allow_cycles)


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
    return _build(
        S, F, v0, ags, eds, steps=steps, beta=beta, controller=controller, q_weight=q_weight,
        r_weight=r_weight, gain_method=gain_method, name=name, allow_cycles=allow_cycles, dt=dt,
    )  # fmt: skip


def scenario_from_statespace(*args: Any, **kwargs: Any) -> Scenario:
    """Build and validate a scenario from python-control ``StateSpace`` agents.

    Two call forms, both through :func:`predsync.interop.from_control` (one code path):

    * ``scenario_from_statespace(systems, graph, S=S, F=F, v0=v0, ...)`` -- the systems and
      a graph (a ``networkx.DiGraph`` or a list of ``(j, i, delay[, weight])``), the
      exosystem by keyword;
    * ``scenario_from_statespace(S, F, v0, systems, edges, ...)`` -- the historical order.

    Every system must have ``D = 0`` (eq. (1) has no feedthrough); a continuous-time system
    (``dt = 0``) is discretized by zero-order hold on ``dt`` (a keyword, or the discrete
    systems' common ``dt``). ``agent_options`` (per agent: ``K``, ``L``, ``x0``, ``xi0``,
    ``xhat0``, ``F``, ``name``) and the other keywords are those of
    :func:`~predsync.interop.from_control` and :func:`scenario_from_arrays`.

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
    from predsync.interop import from_control

    S, F, v0 = kwargs.pop("S", None), kwargs.pop("F", None), kwargs.pop("v0", None)
    systems, graph = kwargs.pop("systems", None), kwargs.pop("edges", kwargs.pop("graph", None))
    if len(args) == 5 and S is None:
        S, F, v0, systems, graph = args
    elif len(args) <= 2:
        given = list(args) + [None] * (2 - len(args))
        systems = given[0] if given[0] is not None else systems
        graph = given[1] if given[1] is not None else graph
    else:
        raise _fail(
            "scenario_from_statespace: expected (systems, graph, S=..., F=..., v0=...) or "
            f"(S, F, v0, systems, edges), got {len(args)} positional arguments"
        )
    for key, val in (("S", S), ("F", F), ("v0", v0), ("systems", systems), ("graph", graph)):
        if val is None:
            raise _fail(f"{key}: required argument is missing")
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
    :func:`predsync.interop.from_control` (its keywords apply: ``leader``, ``delay``,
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
    from predsync.interop import from_control

    return from_control(agents, graph, exosystem=(S, F), v0=v0, **kwargs)


# --------------------------------------------------------------------------- cycles, equality


def make_acyclic(sc: Scenario) -> tuple[Scenario, list[tuple[tuple[int, int], str]]]:
    """Keep an acyclic subgraph in which every agent stays reachable from node 0.

    Implements the Remark after the one on directed cycles with
    :func:`predsync.analysis.acyclic_subgraph`: the back edges of a depth-first
    search from node 0 (successors in increasing index) are dropped, every other
    edge is kept, so every agent stays reachable from node 0 and an edge on no
    cycle is never dropped. The scenario's name gets the suffix ``-acyclic``. A
    DAG is returned unchanged (same edges, empty ``dropped``).

    Returns
    -------
    scenario : Scenario
        Validated (acyclic) scenario with the kept edges, in their original order.
    dropped : list of ((j, i), reason)

    Examples
    --------
    >>> ag = dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    >>> cyc = scenario_from_arrays([[1.0]], [[-1.0]], [1.0], [ag, ag],
    ...                            [(0, 1, 2), (1, 2, 2), (2, 1, 2)], allow_cycles=True)
    >>> dag, dropped = make_acyclic(cyc)
    >>> dag.delays()
    {(0, 1): 2, (1, 2): 2}
    >>> dropped[0][0]
    (2, 1)
    """
    from predsync.analysis import acyclic_subgraph

    sc = validate(sc, allow_cycles=True)
    kept, dropped = acyclic_subgraph(sc.delays(), range(sc.N + 1))
    if not dropped:
        return sc, []
    edges = [e for e in sc.edges if (e.source, e.target) in kept]
    new = replace(sc, edges=tuple(edges), name=f"{sc.name}-acyclic")
    return validate(new), dropped


def scenario_diff(a: Scenario, b: Scenario, *, atol: float = 0.0) -> list[str]:
    """Fields in which two scenarios differ (arrays compared to ``atol``); ``[]`` if equal.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> scenario_diff(paper_example(), paper_example().with_steps(10))
    ['steps: 300 != 10']
    """

    def arr(x, y, where):
        if x is None or y is None:
            if (x is None) != (y is None):
                diffs.append(f"{where}: {'None' if x is None else 'set'} != "
                             f"{'None' if y is None else 'set'}")  # fmt: skip
            return
        x, y = np.asarray(x, float), np.asarray(y, float)
        if x.shape != y.shape:
            diffs.append(f"{where}: shape {x.shape} != {y.shape}")
        elif not np.allclose(x, y, rtol=0.0, atol=atol):
            diffs.append(f"{where}: max difference {np.max(np.abs(x - y)):.3g}")

    diffs: list[str] = []
    if a.name != b.name:
        diffs.append(f"name: {a.name!r} != {b.name!r}")
    if a.steps != b.steps:
        diffs.append(f"steps: {a.steps} != {b.steps}")
    if a.dt != b.dt:
        diffs.append(f"dt: {a.dt} != {b.dt}")
    for key in ("S", "F", "v0", "S_c"):
        arr(getattr(a.exosystem, key), getattr(b.exosystem, key), f"exosystem.{key}")
    if a.N != b.N:
        diffs.append(f"agents: {a.N} != {b.N}")
    else:
        for i, (x, y) in enumerate(zip(a.agents, b.agents, strict=True), 1):
            if x.name != y.name:
                diffs.append(f"agents[{i}].name: {x.name!r} != {y.name!r}")
            for key in ("A", "B", "C", "K", "L", "x0", "xi0", "xhat0", "F", "A_c", "B_c"):
                arr(getattr(x, key), getattr(y, key), f"agents[{i}].{key}")
    ea = [(e.source, e.target, e.delay, float(e.weight)) for e in a.edges]
    eb = [(e.source, e.target, e.delay, float(e.weight)) for e in b.edges]
    if len(ea) != len(eb):
        diffs.append(f"edges: {len(ea)} != {len(eb)}")
    else:
        for k, (ex, ey) in enumerate(zip(ea, eb, strict=True)):
            if ex[:3] != ey[:3] or abs(ex[3] - ey[3]) > atol:
                diffs.append(f"edges[{k}]: {ex} != {ey}")
    pa, pb = a.protocol, b.protocol
    for key in ("controller", "gain_method"):
        if getattr(pa, key) != getattr(pb, key):
            diffs.append(f"protocol.{key}: {getattr(pa, key)!r} != {getattr(pb, key)!r}")
    for key in ("beta", "q_weight", "r_weight"):
        x, y = getattr(pa, key), getattr(pb, key)
        if (x is None) != (y is None) or (x is not None and abs(x - y) > atol):
            diffs.append(f"protocol.{key}: {x} != {y}")
    return diffs + _network_diff(a, b)
