"""Validation of a scenario: every field checked and normalised, one line per error.

Every public constructor validates at the boundary: bad input raises
:class:`~predsync.core.errors.ScenarioError` with one line that names the field and says what
was expected, e.g. ``agents[2].B: expected 3 rows to match A (3x3), got 2``. Agents are named
1-based as in the paper (``agents[1]`` is agent 1); edges by their 0-based position in the
file (``edges[0]`` is the first ``[[edges]]`` table), with ``(j -> i)`` shown.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from predsync.core import validation
from predsync.core.vocabulary import CLOCKS, CONTROLLERS, GAIN_METHODS, HORIZONS, RECEIVE, SEND
from predsync.scenario import channels, specs, timebase
from predsync.scenario.convert import (
    MAX_ABS,
    as_matrix,
    as_vector,
    choice,
    describe,
    fail,
    finite,
    integer,
    is_integer,
    plural,
    shape_text,
    time_dt,
)
from predsync.scenario.graph import acyclic_subgraph, cycle_message, find_cycle
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario

__all__ = ["validate", "build_scenario", "make_acyclic", "edge_text"]


def _validate_agent(i: int, ag: Agent, q: int, p: int, dt: float | None = None) -> Agent:
    where = f"agents[{i}]"
    if not isinstance(ag, Agent):
        raise fail(f"{where}: expected a predsync.scenario.model.Agent, got {type(ag).__name__}")
    if ag.name is not None and not isinstance(ag.name, str):
        raise fail(f"{where}.name: expected a string, got {describe(ag.name)}")
    ag = _discretize_agent(ag, where, dt)  # a continuous-time agent: A, B by ZOH
    A = as_matrix(ag.A, f"{where}.A")
    if A.shape[0] != A.shape[1]:
        raise fail(f"{where}.A: expected a square matrix, got {shape_text(A)}")
    n = A.shape[0]
    B = as_matrix(ag.B, f"{where}.B")
    if B.shape[0] != n:
        raise fail(
            f"{where}.B: expected {plural(n, 'row')} to match A ({shape_text(A)}), got {B.shape[0]}"
        )
    m = B.shape[1]
    C = as_matrix(ag.C, f"{where}.C")
    if C.shape[1] != n:
        raise fail(
            f"{where}.C: expected {plural(n, 'column')} to match A ({shape_text(A)}), "
            f"got {C.shape[1]}"
        )
    if C.shape[0] != p:
        raise fail(
            f"{where}.C: expected {plural(p, 'row')} to match F ({p}x{q}: p = {p} regulated "
            f"outputs), got {C.shape[0]}"
        )
    K = None
    if ag.K is not None:
        K = as_matrix(ag.K, f"{where}.K")
        if K.shape != (m, n):
            raise fail(
                f"{where}.K: expected shape {m}x{n} (m x n: B is {shape_text(B)}, "
                f"A is {shape_text(A)}), got {shape_text(K)}"
            )
    L = None
    if ag.L is not None:
        L = as_matrix(ag.L, f"{where}.L")
        if L.shape != (n, p):
            raise fail(
                f"{where}.L: expected shape {n}x{p} (n x p: A is {shape_text(A)}, "
                f"C is {shape_text(C)}), got {shape_text(L)}"
            )
    vecs: dict[str, Any] = {}  # x0, xi0, xhat0: arrays or None
    for key, size, why in (
        ("x0", n, f"n = {n}: A is {shape_text(A)}"),
        ("xi0", q, f"q = {q}: S is {q}x{q}"),
        ("xhat0", n, f"n = {n}: A is {shape_text(A)}"),
    ):
        val = getattr(ag, key)
        if val is None:
            vecs[key] = None
            continue
        v = as_vector(val, f"{where}.{key}")
        if v.shape[0] != size:
            raise fail(f"{where}.{key}: expected {plural(size, 'entry')} ({why}), got {v.shape[0]}")
        vecs[key] = v
    F_i = _reference_map(ag.F, where, p, q)
    gains = specs.check_gain_spec(getattr(ag, "gains", None), where, n=n, m=m, p=p, dt=dt)
    if gains is not None:  # a given gain is not designed: its design keys would do nothing
        designs = (
            ("K", K, ("Q", "R", "poles", "poles_c")),
            ("L", L, ("Q_obs", "R_obs", "observer_poles", "observer_poles_c")),
        )
        for gain, given, keys in designs:
            used = [k for k in keys if getattr(gains, k) is not None]
            if given is not None and used:
                raise fail(
                    f"{where}.{used[0]}: {gain} is given, so it is not designed; expected "
                    f"{gain} or {used[0]}, not both"
                )
    plant = specs.check_plant_spec(
        getattr(ag, "plant", None), f"{where}.plant", n=n, m=m, continuous=ag.A_c is not None
    )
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
        gains=gains,
        plant=plant,
        **vecs,
        **_agent_network(ag, where),
    )


def _edge_label(e: Edge) -> str:
    return f"{e.source} -> {e.target}"


def _validate_edges(
    edges: Sequence[Edge], N: int, dt: float | None = None, labels: dict[int, str] | None = None
) -> tuple[Edge, ...]:
    out: list[Edge] = []
    seen: dict[tuple[int, int], int] = {}
    for k, e in enumerate(edges):
        where = f"edges[{k}]"
        if not isinstance(e, Edge):
            raise fail(f"{where}: expected a predsync.scenario.model.Edge, got {type(e).__name__}")
        for attr, key in (("source", "from"), ("target", "to")):
            val = getattr(e, attr)
            if not is_integer(val):
                raise fail(f"{where}.{key}: expected an integer node index, got {describe(val)}")
        j, i = int(e.source), int(e.target)
        for node, key in ((j, "from"), (i, "to")):
            if abs(node) >= 10**20:  # not worth spelling out in the edge's label
                raise fail(
                    f"{where}.{key}: expected 0 (the exosystem) or an agent 1..{N}, got "
                    f"{describe(node)}"
                )
        label = f"{where} ({j} -> {i})"
        ctx = f"edge {j} -> {i}"
        if labels and (j in labels or i in labels):
            ctx += f", {labels.get(j, j)} -> {labels.get(i, i)}"
        for node, key in ((j, "from"), (i, "to")):
            if not 0 <= node <= N:
                raise fail(
                    f"{label}: {key} = {node} is not a node; expected 0 (the exosystem) or an "
                    f"agent 1..{N}"
                )
        if i == 0:
            raise fail(
                f"{label}: edges into node 0 are not allowed (the exosystem receives from no "
                f"one); expected to = 1..{N}"
            )
        if i == j:
            raise fail(f"{label}: self-loop; expected from != to")
        if (j, i) in seen:
            raise fail(f"{label}: duplicate of edges[{seen[(j, i)]}] ({j} -> {i})")
        seen[(j, i)] = k
        delay = integer(
            e.delay,
            f"{where}.delay",
            minimum=1,
            maximum=validation.MAX_DELAY,
            what=" (time steps)",
            context=ctx,
        )
        weight = finite(e.weight, f"{where}.weight", positive=True, context=ctx)
        ch = _edge_channel(e, where, ctx)
        out.append(Edge(j, i, delay, weight, ch, _delay_s(e, where, dt, delay)))
    return tuple(out)


def _validate_protocol(pr: Protocol) -> Protocol:
    if not isinstance(pr, Protocol):
        raise fail(
            f"protocol: expected a predsync.scenario.model.Protocol, got {type(pr).__name__}"
        )
    beta = None if pr.beta is None else finite(pr.beta, "protocol.beta")
    return Protocol(
        beta=beta,
        controller=choice(pr.controller, CONTROLLERS, "protocol.controller"),
        q_weight=finite(pr.q_weight, "protocol.q_weight", positive=True),
        r_weight=finite(pr.r_weight, "protocol.r_weight", positive=True),
        gain_method=choice(pr.gain_method, GAIN_METHODS, "protocol.gain_method"),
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
    >>> from predsync.scenario.builtin import paper_example
    >>> validate(paper_example()).N
    4
    >>> from dataclasses import replace
    >>> bad = replace(paper_example(), steps=0)
    >>> validate(bad)
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: steps: expected an integer in 1..1,000,000,000, got 0
    """
    if not isinstance(sc, Scenario):
        raise fail(
            f"scenario: expected a predsync.scenario.model.Scenario, got {type(sc).__name__}"
        )
    if not isinstance(sc.name, str):
        raise fail(f"name: expected a string, got {describe(sc.name)}")
    exo = sc.exosystem
    if not isinstance(exo, Exosystem):
        raise fail(
            f"exosystem: expected a predsync.scenario.model.Exosystem, got {type(exo).__name__}"
        )
    dt = time_dt(sc.dt)
    S, S_c = _exosystem_matrices(exo, dt)
    S = as_matrix(S, "exosystem.S")
    if S.shape[0] != S.shape[1]:
        raise fail(f"exosystem.S: expected a square matrix, got {shape_text(S)}")
    q = S.shape[0]
    F = as_matrix(exo.F, "exosystem.F")
    if F.shape[1] != q:
        raise fail(
            f"exosystem.F: expected {plural(q, 'column')} to match S ({shape_text(S)}), "
            f"got {F.shape[1]}"
        )
    p = F.shape[0]
    v0 = as_vector(exo.v0, "exosystem.v0")
    if v0.shape[0] != q:
        raise fail(
            f"exosystem.v0: expected {plural(q, 'entry')} to match "
            f"S ({shape_text(S)}), got {v0.shape[0]}"
        )
    if not isinstance(sc.agents, tuple | list) or len(sc.agents) == 0:
        raise fail("agents: expected at least one agent ([[agents]] table)")
    for what, items in (("agents", sc.agents), ("edges", sc.edges)):
        if isinstance(items, tuple | list) and len(items) > validation.MAX_COUNT:
            raise fail(f"{what}: expected at most {validation.MAX_COUNT:,}, got {len(items):,}")
    agents = tuple(_validate_agent(i, ag, q, p, dt) for i, ag in enumerate(sc.agents, 1))
    steps = integer(sc.steps, "steps", minimum=1, maximum=validation.MAX_STEPS)
    protocol = _validate_protocol(sc.protocol)
    if not isinstance(sc.edges, tuple | list) or len(sc.edges) == 0:
        raise fail("edges: expected at least one edge ([[edges]] table)")
    N = len(agents)
    edges = _validate_edges(sc.edges, N, dt, _labels(exo, agents))
    receivers = {e.target for e in edges}
    for i in range(1, N + 1):
        if i not in receivers:
            raise fail(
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
            raise fail(
                f"agents[{i}]: not reachable from node 0 (the exosystem); expected a directed "
                f"path 0 -> ... -> {i}"
            )
    if not allow_cycles:
        cyc = find_cycle({(e.source, e.target): e.delay for e in edges})
        if cyc is not None:
            raise fail(cycle_message(cyc, _labels(exo, agents)))
    out_sc = Scenario(
        name=sc.name,
        steps=steps,
        exosystem=Exosystem(S=S, F=F, v0=v0, S_c=S_c, name=_exosystem_name(exo)),
        agents=agents,
        edges=edges,
        protocol=protocol,
        dt=dt,
        network=channels.check_network(getattr(sc, "network", None)),
    )
    _validate_network_use(out_sc)
    return out_sc


def _exosystem_name(exo: Exosystem) -> str | None:
    name = getattr(exo, "name", None)
    if name is not None and not isinstance(name, str):
        raise fail(f"exosystem.name: expected a string, got {describe(name)}")
    return name


def _labels(exo: Exosystem, agents: Sequence[Agent]) -> dict[int, str]:
    """``{node: label}`` of the labelled nodes (:meth:`Scenario.labels` before it exists)."""
    out = {} if getattr(exo, "name", None) is None else {0: str(exo.name)}
    out.update({i: str(a.name) for i, a in enumerate(agents, 1) if a.name is not None})
    return out


def edge_text(sc: Scenario, j: int, i: int) -> str:
    """``j -> i`` with the nodes' labels when they have any (:meth:`Scenario.edge_text`)."""
    return sc.edge_text(j, i)


# --------------------------------------------------------------------------- network keys


def _agent_network(ag: Agent, where: str) -> dict[str, Any]:
    """``clock_offset`` and ``clock_drift`` of an agent, checked (``None``: 0)."""
    c = getattr(ag, "clock_offset", 0)
    d = getattr(ag, "clock_drift", 0.0)
    return {
        "clock_offset": 0 if c is None else channels.check_clock_offset(c, f"{where}.clock_offset"),
        "clock_drift": 0.0 if d is None else channels.check_clock_drift(d, f"{where}.clock_drift"),
    }


def _edge_channel(e: Edge, where: str, context: str) -> channels.Channel | None:
    """An edge's channel keys, checked (``None``: none given)."""
    ch = getattr(e, "channel", None)
    if ch is None:
        return None
    ch = channels.check_channel(ch, where, context)
    return ch if ch.given() else None


def _delay_s(e: Edge, where: str, dt: float | None, delay: int) -> float | None:
    """An edge's ``delay_s`` (kept beside ``delay`` when not a whole number of periods):
    needs ``dt``, and ``delay`` must be its ``ceil`` or ``nearest`` rounding."""
    d = getattr(e, "delay_s", None)
    if d is None:
        return None
    x = finite(d, f"{where}.delay_s", positive=True)
    if dt is None:
        raise fail(f"{where}.delay_s: a delay in seconds needs the sampling period dt")
    if delay not in (math.ceil(x / dt), math.floor(x / dt + 0.5)):
        raise fail(
            f"{where}.delay_s: {x:g} s is {x / dt:.6g} periods (dt = {dt:g} s), which no rounding "
            f"makes delay = {delay} steps"
        )
    return x


def _protocol_network(pr: Protocol) -> dict[str, Any]:
    """``protocol.receive``, ``send``, ``clock``, ``clock_window``, ``horizons`` and
    ``adapt_after``, checked."""
    return {
        "receive": choice(pr.receive, RECEIVE, "protocol.receive"),
        "send": choice(pr.send, SEND, "protocol.send"),
        "clock": choice(getattr(pr, "clock", "trusted"), CLOCKS, "protocol.clock"),
        "clock_window": integer(
            getattr(pr, "clock_window", 64),
            "protocol.clock_window",
            minimum=1,
            maximum=validation.MAX_STEPS,
        ),  # fmt: skip
        "horizons": choice(getattr(pr, "horizons", "fixed"), HORIZONS, "protocol.horizons"),
        "adapt_after": integer(
            getattr(pr, "adapt_after", 3),
            "protocol.adapt_after",
            minimum=0,
            maximum=validation.MAX_STEPS,
        ),  # fmt: skip
    }


def _validate_network_use(sc: Scenario) -> None:
    """Every edge's bound covers its delay; ``send = "shift"`` needs stamps (not ``nominal``)."""
    channels.edge_channels(sc)  # raises for a bound below the delay, naming the edge
    if sc.protocol.send == "shift" and sc.protocol.receive == "nominal":
        raise fail(
            'protocol.send: "shift" rebuilds windows by stamp, which receive = "nominal" '
            'does not read; expected send = "full" with nominal, or receive = "freshest" '
            'or "playout"'
        )
    _validate_clock_and_horizons(sc.protocol)


def _validate_clock_and_horizons(pr: Protocol) -> None:
    """``clock = "estimate"`` with ``horizons = "adaptive"`` is refused: with one-way stamps a
    lasting change of delay and a step of the clock look the same
    (docs/networks.md#what-breaks-it); adaptive horizons rebuild no shift-register window, and
    an estimated counter may repeat the stamps the shift register rebuilds windows from.
    (With ``receive = "nominal"`` neither has an effect: it reads no stamps.)"""
    if pr.clock == "estimate" and pr.horizons == "adaptive":
        raise fail(
            'protocol.horizons: "adaptive" needs clock = "trusted": with one-way stamps a '
            "lasting change of delay and a step of the clock look the same "
            "(docs/networks.md#what-breaks-it)"
        )
    if pr.horizons == "adaptive" and pr.send == "shift":
        raise fail(
            'protocol.horizons: "adaptive" widens windows during the run, which send = "shift" '
            'does not; expected send = "full"'
        )
    if pr.clock == "estimate" and pr.send == "shift":
        raise fail(
            'protocol.clock: "estimate" may repeat a stamp when it re-aligns, and send = "shift" '
            'rebuilds windows from consecutive stamps; expected send = "full"'
        )


# --------------------------------------------------------------------------- time, continuous
# models, references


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
        raise fail(
            f"{where}.continuous: a continuous-time agent needs the sampling period dt "
            "(top-level dt = ..., seconds) to be discretized"
        )
    A_c = as_matrix(ag.A_c, f"{where}.A")
    if A_c.shape[0] != A_c.shape[1]:
        raise fail(f"{where}.A: expected a square matrix, got {shape_text(A_c)}")
    if ag.B_c is None:
        raise fail(f"{where}.B: required key is missing")
    B_c = as_matrix(ag.B_c, f"{where}.B")
    if B_c.shape[0] != A_c.shape[0]:
        raise fail(
            f"{where}.B: expected {plural(A_c.shape[0], 'row')} to match A ({shape_text(A_c)}), "
            f"got {B_c.shape[0]}"
        )
    A_c, B_c = np.ascontiguousarray(A_c), np.ascontiguousarray(B_c)
    with np.errstate(all="ignore"):
        A, B = _zoh_cached(((A_c.tobytes(), A_c.shape), (B_c.tobytes(), B_c.shape), float(dt)))
    big = max(float(np.abs(A).max(initial=0.0)), float(np.abs(B).max(initial=0.0)))
    if not big <= MAX_ABS:  # also NaN
        raise fail(
            f"{where}.A: the zero-order-hold discretization expm(A dt) over dt = {dt:g} s has "
            f"entries of magnitude {big:.3g}; expected at most 1e12 (a smaller dt, or other units)"
        )
    return replace(ag, A=A.copy(), B=B.copy(), A_c=A_c, B_c=B_c)


def _exosystem_matrices(exo: Exosystem, dt: float | None) -> tuple[Any, np.ndarray | None]:
    """``(S, S_c)``: for a continuous-time exosystem ``S = expm(S_c dt)``, checked marginally
    stable (:func:`predsync.scenario.timebase.discretize_exosystem`)."""
    if exo.S_c is None:
        return exo.S, None
    if dt is None:
        raise fail(
            "exosystem.continuous: a continuous-time exosystem needs the sampling period dt "
            "(top-level dt = ..., seconds) to be discretized"
        )
    S_c = as_matrix(exo.S_c, "exosystem.S")
    if S_c.shape[0] != S_c.shape[1]:
        raise fail(f"exosystem.S: expected a square matrix, got {shape_text(S_c)}")
    with np.errstate(all="ignore"):
        S = timebase.discretize_exosystem(S_c, dt, where="exosystem.S")
    return S, S_c


def _reference_map(F_i: Any, where: str, p: int, q: int) -> np.ndarray | None:
    """The agent's own ``F_i`` (``p x q``, like the exosystem's ``F``), or ``None``."""
    if F_i is None:
        return None
    M = as_matrix(F_i, f"{where}.F")
    if M.shape != (p, q):
        raise fail(
            f"{where}.F: expected shape {p}x{q} (p x q, like exosystem.F), got {shape_text(M)}"
        )
    return M


# --------------------------------------------------------------------------- construction, cycles


def build_scenario(
    S, F, v0, agents: Sequence[Agent], edges: Sequence[Edge], *, steps, beta, controller,
    q_weight, r_weight, gain_method, name, allow_cycles, dt=None, S_c=None, network=None,
    exo_name=None,
) -> Scenario:  # fmt: skip
    sc = Scenario(
        name=name,
        steps=steps,
        dt=dt,
        exosystem=Exosystem(S=S, F=F, v0=v0, S_c=S_c, name=exo_name),
        agents=tuple(agents),
        edges=tuple(edges),
        network=network,
        protocol=Protocol(
            beta=beta,
            controller=controller,
            q_weight=q_weight,
            r_weight=r_weight,
            gain_method=gain_method,
        ),
    )
    return validate(sc, allow_cycles=allow_cycles)


def make_acyclic(sc: Scenario) -> tuple[Scenario, list[tuple[tuple[int, int], str]]]:
    """Keep an acyclic subgraph in which every agent stays reachable from node 0.

    Implements the Remark after the one on directed cycles with
    :func:`predsync.scenario.graph.acyclic_subgraph`: the back edges of a depth-first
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
    >>> from predsync.scenario.interop import scenario_from_arrays
    >>> ag = dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    >>> cyc = scenario_from_arrays([[1.0]], [[-1.0]], [1.0], [ag, ag],
    ...                            [(0, 1, 2), (1, 2, 2), (2, 1, 2)], allow_cycles=True)
    >>> dag, dropped = make_acyclic(cyc)
    >>> dag.delays()
    {(0, 1): 2, (1, 2): 2}
    >>> dropped[0][0]
    (2, 1)
    """
    sc = validate(sc, allow_cycles=True)
    kept, dropped = acyclic_subgraph(sc.delays(), range(sc.N + 1), sc.labels())
    if not dropped:
        return sc, []
    edges = [e for e in sc.edges if (e.source, e.target) in kept]
    new = replace(sc, edges=tuple(edges), name=f"{sc.name}-acyclic")
    return validate(new), dropped
