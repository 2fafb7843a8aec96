"""Deployment specs: what each process of a live run gets, and nothing more.

A node's spec holds only its local data (the paper's information structure): its own
model and gains, ``S``, ``beta``, its in-edges (weight, delay, window rows, bound, window)
and out-edges (delay, window, bound, first shift-register stamp), the method, controller
and receive policy. The specs are taken from the nodes the
reference engine builds (:class:`predsync.simulation.engines.reference.ReferenceNetwork`), so a
live node is constructed exactly as the simulated one. They travel as JSON (floats
round-trip exactly).

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.theory.design import design
>>> sc = paper_example()
>>> specs = node_specs(sc, design(sc), "exact", "state")
>>> sorted(specs), specs[4]["in_edges"][0]
([0, 1, 2, 3, 4], [1, 1.0, 3, 1, 3, None])
>>> node = build_node(json.loads(json.dumps(specs[1])))
>>> type(node).__name__, node.H
('AgentNode', 22)
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.simulation.nodes import AgentNode, ExosystemNode, InEdge, OutEdge

if TYPE_CHECKING:
    from predsync.live.plant import Plant

__all__ = ["node_specs", "build_node", "in_bounds", "build_plant", "dumps", "loads"]


def _list(a: Any) -> Any:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _out(oe: OutEdge, r: int) -> list:
    return [r, oe.delay, oe.window, oe.tau_bar, oe.shift_from]


def node_specs(
    scenario, design, method: str, controller: str, receive: str | None = None
) -> dict[int, dict]:
    """``{node: spec}`` for the exosystem (0) and every agent ``1..N``."""
    from predsync.simulation.engines.reference import ReferenceNetwork

    net = ReferenceNetwork(scenario, design, method, controller, receive=receive)
    exo = net.exosystem
    specs: dict[int, dict] = {
        0: {
            "id": 0,
            "kind": "exosystem",
            "S": _list(exo.S),
            "v0": _list(exo.v),
            "method": exo.method,
            "out_edges": [_out(oe, r) for r, oe in exo.out_edges.items()],
        }
    }
    nodes: list[tuple[int, ExosystemNode | AgentNode]] = [(0, exo), *net.agents.items()]
    rows = {
        (j, r): (oe.rows.stop - oe.delay if method == "exact" else 1)
        for j, node in nodes
        for r, oe in node.out_edges.items()
    }
    for i, ag in net.agents.items():
        specs[i] = {
            "id": i,
            "kind": "agent",
            **{name: _list(getattr(ag, name)) for name in ("A", "B", "C", "K", "K_xi", "S")},
            "L": _list(ag.L),
            "beta": ag.beta,
            "method": ag.method,
            "controller": ag.controller,
            "xi0": _list(ag.xi),
            "xhat0": _list(ag.xhat),
            "x0": _list(net.x[i]),
            "receive": ag.receive,
            "in_edges": [
                [j, e.weight, e.delay, rows[(j, i)], e.tau_bar, e.window]
                for j, e in ag.in_edges.items()
            ],
            "out_edges": [_out(oe, r) for r, oe in ag.out_edges.items()],
        }
    return specs


def build_node(spec: dict, receive: str | None = None) -> ExosystemNode | AgentNode:
    """The node of ``spec`` (:class:`ExosystemNode` or :class:`AgentNode`); ``receive``
    overrides the spec's receive policy."""
    out = {
        int(r): OutEdge(int(d), int(w), int(b), None if f is None else int(f))
        for r, d, w, b, f in spec["out_edges"]
    }
    if spec["kind"] == "exosystem":
        return ExosystemNode(np.array(spec["S"]), np.array(spec["v0"]), out, spec["method"])
    return AgentNode(
        A=spec["A"],
        B=spec["B"],
        C=spec["C"],
        K=spec["K"],
        K_xi=spec["K_xi"],
        S=spec["S"],
        beta=spec["beta"],
        in_edges={
            int(j): InEdge(float(a), int(d), int(b), None if w is None else int(w))
            for j, a, d, _, b, w in spec["in_edges"]
        },
        out_edges=out,
        method=spec["method"],
        controller=spec["controller"],
        L=spec["L"],
        xi0=spec["xi0"],
        xhat0=spec["xhat0"],
        receive=receive or spec.get("receive", "freshest"),
    )


def in_bounds(spec: dict) -> dict[int, tuple[int, int]]:
    """``{j: (tau_bar_{j,i}, rows)}`` of an agent's in-edges: the transport's history depth
    and the shape of the messages (:meth:`predsync.live.agent.NodeProcess.measure_step_ns`)."""
    return {int(j): (int(b), int(r)) for j, _, _, r, b, _ in spec["in_edges"]}


def build_plant(spec: dict, factory: Callable[..., Plant] | None = None) -> Plant:
    """The agent's plant: ``factory(agent, A, B, C, x0, controller)`` (default linear)."""
    from predsync.live.plant import LinearPlant

    A, B, C, x0 = (np.array(spec[k]) for k in ("A", "B", "C", "x0"))
    if factory is None or factory is LinearPlant:
        return LinearPlant(A, B, C, x0, spec["controller"])
    return factory(spec["id"], A, B, C, x0, spec["controller"])


def dumps(obj: Any) -> str:
    """JSON text of a spec (``repr`` floats: exact round trip)."""
    return json.dumps(obj)


def loads(text: str) -> Any:
    """A spec from JSON text."""
    return json.loads(text)
