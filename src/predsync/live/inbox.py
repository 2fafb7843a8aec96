"""The receiver side of a live agent: the stamped messages due at this step.

A live agent hands its node (:class:`predsync.simulation.nodes.AgentNode`) exactly what the node
interface of docs/networks.md ("For implementers: the node's interface") takes: per
in-neighbour ``j`` the list of :class:`~predsync.simulation.nodes.Message` objects that arrived
since the previous step. The node itself keeps the messages it may still use, applies its receive
policy, reads them by age, fills by ``S`` and counts (its
:attr:`~predsync.simulation.nodes.AgentNode. last_use`, ``fill_steps`` and ``max_age``).

This module is the channel in front of the node. A message of stamp ``s`` that came off the
network during step ``a`` is handed to the node at step ``max(a, s + d)``: ``d`` is the
edge's delay ``tau_{j,i}`` (a message *arrives* in the channel's sense once it is ``tau``
old, as in the simulator's ideal network), or, with ``--emulate``, the delay the scenario's
channel drew for that message (:func:`predsync.simulation.realization.realize`, ``-1``: the
message is dropped). The delay realized is then the drawn one wherever the real network was
on time (docs/live.md#emulated-channels---emulate).

Examples
--------
>>> rx = Receiver([0, 2])                       # no channel: handed over as they come
>>> rx.deliver(0, 3, np.zeros((2, 1)), arrival=5)
5
>>> got = rx.take()
>>> [(j, [m.stamp for m in msgs]) for j, msgs in got.items()]
[(0, [3]), (2, [])]
>>> rx.take()[0]
[]
>>> held = Receiver([0], delays={0: 4}, drawn={0: [4, 6, -1]})   # the emulated channel
>>> held.deliver(0, 1, np.zeros(1), arrival=2), held.deliver(0, 2, np.zeros(1), arrival=3)
(7, -1)
>>> [m.stamp for m in held.take(6)[0]], [m.stamp for m in held.take(7)[0]]
([], [1])
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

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
    delays : mapping ``{j: tau_{j,i}}``, optional
        Hold each message until its stamp plus the edge's delay (default: hand it over as
        it comes, the replay's case: it delivers at the recorded step).
    drawn : mapping ``{j: sequence}``, optional
        The emulated channel: per stamp ``s`` the drawn delay (``-1``: lost), used instead
        of ``delays`` on those edges.
    """

    def __init__(
        self,
        in_edges: Iterable[int],
        delays: Mapping[int, int] | None = None,
        drawn: Mapping[int, Sequence[int]] | None = None,
    ) -> None:
        self.in_edges = [int(j) for j in in_edges]
        self.delays = {int(j): int(d) for j, d in (delays or {}).items()}
        self.drawn = {int(j): np.asarray(d, dtype=np.int64) for j, d in (drawn or {}).items()}
        self.pending: dict[int, list[tuple[int, Message]]] = {j: [] for j in self.in_edges}

    def release_step(self, j: int, stamp: int, arrival: int) -> int:
        """The step the message of stamp ``stamp`` from ``j``, off the network at step
        ``arrival``, is handed to the node (``-1``: dropped by the emulated channel)."""
        d = self.drawn.get(j)
        if d is not None:
            if not 0 <= stamp < d.size or d[stamp] < 0:
                return -1
            return max(arrival, stamp + int(d[stamp]))
        tau = self.delays.get(j)
        return arrival if tau is None else max(arrival, stamp + tau)

    def deliver(self, j: int, stamp: int, payload: Array, arrival: int = 0) -> int:
        """A message of stamp ``stamp`` from ``j`` came off the network at step ``arrival``;
        the step it will be handed over (``-1``: dropped)."""
        release = self.release_step(j, int(stamp), int(arrival))
        if release >= 0:
            self.pending[j].append((release, Message(int(stamp), payload)))
        return release

    def take(self, k: int | None = None) -> dict[int, list[Message]]:
        """The arrivals due by step ``k`` (default: all held), per in-edge (the node's
        ``arrivals``)."""
        out: dict[int, list[Message]] = {}
        for j, held in self.pending.items():
            if k is None:
                out[j], self.pending[j] = [m for _, m in held], []
            else:
                out[j] = [m for r, m in held if r <= k]
                self.pending[j] = [(r, m) for r, m in held if r > k]
        return out
