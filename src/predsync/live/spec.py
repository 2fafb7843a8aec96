"""A node's side of its deployment spec: the node and its plant built from it.

A node's spec (written by the launcher, :func:`predsync.live.node_specs.node_specs`) holds
only its local data, the paper's information structure. A node process reads it here and
builds the very node class the simulators run; it imports nothing of the design, analysis or
engines. Specs travel as JSON (floats round-trip exactly).

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.simulation.prepared import prepare
>>> from predsync.live.node_specs import node_specs
>>> spec = node_specs(prepare(paper_example()), "exact", "state")[1]
>>> node = build_node(json.loads(json.dumps(spec)))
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

__all__ = ["build_node", "in_bounds", "build_plant", "dumps", "loads"]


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
    """The agent's plant: ``factory(agent, A, B, C, x0, controller)`` (a user's plant, given
    the design model), or by default the simulated linear plant: the design model, or the
    spec's ``"plant"`` (true ``A``, ``B``, saturation, disturbance, noise) where the scenario
    says the plant is not the model."""
    from predsync.live.plant import LinearPlant

    A, B, C, x0 = (np.array(spec[k]) for k in ("A", "B", "C", "x0"))
    if factory is None or factory is LinearPlant:
        true = spec.get("plant") or {}
        return LinearPlant(
            np.array(true.get("A", A)), np.array(true.get("B", B)), C, x0, spec["controller"],
            u_max=true.get("u_max"), disturbance=true.get("disturbance"), noise=true.get("noise"),
        )  # fmt: skip
    return factory(spec["id"], A, B, C, x0, spec["controller"])


def dumps(obj: Any) -> str:
    """JSON text of a spec (``repr`` floats: exact round trip)."""
    return json.dumps(obj)


def loads(text: str) -> Any:
    """A spec from JSON text."""
    return json.loads(text)
