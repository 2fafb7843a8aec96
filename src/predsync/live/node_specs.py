"""Deployment specs: what each process of a live run gets, and nothing more.

A node's spec holds only its local data (the paper's information structure): its own
model and gains, ``S``, ``beta``, its in-edges (weight, delay, window rows, bound, window)
and out-edges (delay, window, bound, first shift-register stamp), the method, controller
and receive policy. The specs are taken from the nodes the reference engine builds
(:class:`predsync.simulation.engines.reference.ReferenceNetwork`), so a live node is
constructed exactly as the simulated one (:func:`predsync.live.spec.build_node`). The
launcher writes them; a node process never imports this module.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.simulation.prepared import prepare
>>> specs = node_specs(prepare(paper_example()), "exact", "state")
>>> sorted(specs), specs[4]["in_edges"][0]
([0, 1, 2, 3, 4], [1, 1.0, 3, 1, 3, None])
"""

from __future__ import annotations

from typing import Any

import numpy as np

from predsync.simulation.engines.reference import ReferenceNetwork
from predsync.simulation.nodes import AgentNode, ExosystemNode, OutEdge
from predsync.simulation.prepared import PreparedRun

__all__ = ["node_specs"]


def _list(a: Any) -> Any:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _out(oe: OutEdge, r: int) -> list:
    return [r, oe.delay, oe.window, oe.tau_bar, oe.shift_from]


def _plant(run: PreparedRun, i: int, controller: str) -> dict | None:
    """Agent ``i``'s plant when it is not the design model (``[agents.plant]``,
    docs/engine.md#plants): the true ``(A, B)``, the saturation, ``w(k)`` and ``n(k)``, drawn
    by :class:`predsync.simulation.plants.Plants` as the simulator draws them."""
    plants = run.plants
    if plants.specs[i - 1] is None:
        return None
    A, B, _, _ = plants.models[i - 1]
    return {
        "A": _list(A),
        "B": _list(B),
        "u_max": _list(plants.u_max[i - 1]),
        "disturbance": _list(plants.disturbance[i - 1]),
        "noise": _list(plants.noise(i, controller)),
    }


def node_specs(run: PreparedRun, method: str, controller: str) -> dict[int, dict]:
    """``{node: spec}`` for the exosystem (0) and every agent ``1..N`` of the prepared run
    (:func:`predsync.simulation.prepared.prepare`: its design and receive policy). An agent
    whose plant is not its design model carries that plant too (``"plant"``), which the
    agent process simulates in place of ``x(k+1) = A x(k) + B u(k)``."""
    net = ReferenceNetwork(run, method, controller)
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
            "plant": _plant(run, i, controller),
        }
    return specs
