"""The receiver side of a live agent: the stamped messages that arrived since the last step.

A live agent hands its node (:class:`predsync.simulation.nodes.AgentNode`) exactly what the node
interface of docs/networks.md ("For implementers: the node's interface") takes: per
in-neighbour ``j`` the list of :class:`~predsync.simulation.nodes.Message` objects that arrived
since the previous step. The node itself keeps the messages it may still use, applies its receive
policy, reads them by age, fills by ``S`` and counts (its
:attr:`~predsync.simulation.nodes.AgentNode. last_use`, ``fill_steps`` and ``max_age``); this
module only collects the arrivals.

Examples
--------
>>> rx = Receiver([0, 2])
>>> rx.deliver(0, 3, np.zeros((2, 1)), arrival=5)
>>> got = rx.take()
>>> [(j, [m.stamp for m in msgs]) for j, msgs in got.items()]
[(0, [3]), (2, [])]
>>> rx.take()[0]
[]
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from predsync.simulation.nodes import Message

__all__ = ["Receiver"]

Array = np.ndarray


class Receiver:
    """The arrivals of one agent per in-edge, handed to the node once per step.

    Parameters
    ----------
    in_edges : iterable of int
        The in-neighbours ``j``.
    """

    def __init__(self, in_edges: Iterable[int]) -> None:
        self.in_edges = [int(j) for j in in_edges]
        self.pending: dict[int, list[Message]] = {j: [] for j in self.in_edges}

    def deliver(self, j: int, stamp: int, payload: Array, arrival: int | None = None) -> None:
        """A message of stamp ``stamp`` from ``j`` has arrived (``arrival``: for the record)."""
        self.pending[j].append(Message(int(stamp), payload))

    def take(self) -> dict[int, list[Message]]:
        """The arrivals since the last call, per in-edge (the node's ``arrivals``)."""
        out = self.pending
        self.pending = {j: [] for j in self.in_edges}
        return out
