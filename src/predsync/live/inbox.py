"""The receiver side of an agent: stamped messages per in-edge, and the inbox of a step.

This module is the only place where the live runtime (and its in-process replay) turns
the stamped messages that have *arrived* at agent ``i`` into what the node's ``step``
takes. A node learns ages only from stamps (docs/networks.md, "Stamped messages, read by
age"): at step ``k`` a message of stamp ``s`` on the edge ``(j, i)`` has age ``a = k - s``.

Receive policies (docs/networks.md, "Receive policies"), with ``tau = tau_{j,i}`` and the
design bound ``tau_bar = bound >= tau``:

* ``playout`` -- a de-jitter buffer: hold each message until its stamp plus ``tau_bar``
  and use the message stamped ``k - tau_bar``; if it has not arrived, the freshest older one.
* ``freshest`` -- the newest message by stamp that is at least ``tau`` old.

Either way the chosen message of age ``a`` is *read by age*: for the exact method its
window ``Z_j(s, h)``, ``h = tau .. tau + rows - 1``, is read at entry ``a + m`` for
``xi_j(k + m)``, ``m = 0..w_i``; entries beyond the window are filled by propagating
its last entry with ``S`` (counted as a *fill*). ``uncompensated`` uses ``xi_j(s)`` as it
is; ``propagated`` gets ``S^(a - tau) xi_j(s)``, so that the node's own ``S^tau`` makes
``S^a xi_j(s)``. Before the first usable message the input is ``None`` (zeros, eq. (22)).

A *deadline miss* on ``(j, i)`` at step ``k >= tau_bar`` is the message stamped
``k - tau_bar`` not having arrived by the time step ``k`` builds its inbox: the network
was slower than the design bound. With ``tau_bar = tau`` (a scenario without jitter or
margin) both policies use the same message at every step.

Today's :class:`predsync.nodes.AgentNode` takes ``inbox[j]`` = the message to use at
``k`` read as if it were ``tau`` old; :meth:`Receiver.inbox` builds exactly that. When
the node takes stamped arrivals itself (docs/networks.md, "For implementers"), this
module shrinks to handing it ``{j: [Message(stamp, payload), ...]}``.

Examples
--------
>>> S = np.array([[1.0, 1.0], [0.0, 1.0]])   # v(k) = (1 + k, 1) from v(0) = (1, 1)
>>> rx = Receiver(S, {0: InEdgeSpec(delay=2, rows=2)}, "exact", "playout")
>>> v = lambda t: np.array([1.0 + t, 1.0])
>>> window = lambda s: np.array([v(s + 2), v(s + 3)])   # Upsilon(s) = S^{2+h} v(s)
>>> rx.deliver(0, 0, window(0), arrival=1)
>>> inbox, use = rx.inbox(2)            # the message stamped 0 is due at 2: age 2
>>> inbox[0][0], use[0]
(array([3., 1.]), Use(stamp=0, age=2, missed=False, filled=False))
>>> inbox, use = rx.inbox(3)            # stamp 1 missing: stamp 0 read at age 3, one fill
>>> inbox[0], use[0]
(array([[4., 1.],
       [5., 1.]]), Use(stamp=0, age=3, missed=True, filled=True))
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from predsync.errors import PredsyncError
from predsync.vocabulary import LIVE_RECEIVE, check_choice

__all__ = ["InEdgeSpec", "Use", "Receiver"]

Array = np.ndarray


@dataclass(frozen=True)
class InEdgeSpec:
    """What the receiver knows of an in-edge ``(j, i)``.

    Attributes
    ----------
    delay : int
        The nominal delay ``tau_{j,i}``.
    rows : int
        Rows of the window the sender sends (exact method): ``w_i + 1`` today.
    bound : int or None
        The design bound ``tau_bar_{j,i}`` (default ``delay``).
    """

    delay: int
    rows: int = 1
    bound: int | None = None

    @property
    def tau_bar(self) -> int:
        """``tau_bar_{j,i}``."""
        return self.delay if self.bound is None else self.bound


@dataclass(frozen=True)
class Use:
    """What the receiver used on one in-edge at one step.

    ``stamp`` is the stamp of the message used (``None``: nothing yet, eq. (22)), ``age``
    its age ``k - stamp`` (``None`` with it), ``missed`` whether the message stamped
    ``k - tau_bar`` had not arrived, ``filled`` whether entries were filled by ``S``.
    """

    stamp: int | None
    age: int | None
    missed: bool
    filled: bool


class Receiver:
    """The stamped messages that have arrived at one agent, and the inbox of each step.

    Parameters
    ----------
    S : (q, q) array
        The exosystem matrix (the fill model).
    in_edges : mapping ``{j: InEdgeSpec}``
    method : str
        ``exact``, ``uncompensated`` or ``propagated`` (``delay-free`` has no channel).
    policy : str
        One of :data:`predsync.vocabulary.LIVE_RECEIVE`.
    """

    def __init__(
        self, S: Array, in_edges: Mapping[int, InEdgeSpec], method: str, policy: str
    ) -> None:
        if method == "delay-free":
            raise PredsyncError("method: delay-free has no channel; it cannot run over a network")
        self.S = np.atleast_2d(np.asarray(S, dtype=float))
        self.in_edges = dict(sorted(in_edges.items()))
        self.method = method
        self.policy = check_choice(policy, LIVE_RECEIVE, "receive")
        #: per in-edge: {stamp: payload} of the arrived messages that may still be used
        self.buffer: dict[int, dict[int, Array]] = {j: {} for j in self.in_edges}
        #: per in-edge: the stamp used last (older messages are never used again)
        self.last_used: dict[int, int] = {}
        self._Spow: dict[int, Array] = {0: np.eye(self.S.shape[0])}

    def _power(self, p: int) -> Array:
        P = self._Spow.get(p)
        if P is None:
            P = self._Spow[p] = np.linalg.matrix_power(self.S, p)
        return P

    def deliver(self, j: int, stamp: int, payload: Array, arrival: int | None = None) -> None:
        """A message of stamp ``stamp`` from ``j`` has arrived (``arrival``: for the record).

        A message older than the one used last can never be chosen again and is dropped.
        """
        if stamp < self.last_used.get(j, -1):
            return
        self.buffer[j][int(stamp)] = payload

    def _choose(self, j: int, k: int, e: InEdgeSpec) -> tuple[int | None, bool]:
        buf = self.buffer[j]
        due = k - e.tau_bar
        missed = due >= 0 and due not in buf
        newest = k - (e.tau_bar if self.policy == "playout" else e.delay)
        if newest in buf:
            return newest, missed
        older = [s for s in buf if s <= newest]
        return (max(older) if older else None), missed

    def _read(self, payload: Array, age: int, e: InEdgeSpec) -> tuple[Array, bool]:
        """The message read by age, in the layout today's node reads at age ``tau``."""
        shift = age - e.delay
        if self.method == "propagated":
            return self._power(shift) @ payload, False
        if self.method != "exact":  # uncompensated: xi_j(s) as it is
            return payload, False
        rows = payload.shape[0]
        if shift == 0:
            return payload, False
        out = np.empty_like(payload)
        keep = max(rows - shift, 0)
        out[:keep] = payload[shift:]
        last = payload[-1]
        for m in range(keep, rows):  # entry shift + m lies beyond the window: fill by S
            out[m] = self._power(shift + m - rows + 1) @ last
        return out, True

    def inbox(self, k: int) -> tuple[dict[int, Array | None], dict[int, Use]]:
        """The inbox of today's ``AgentNode.step(k, inbox, ...)`` and what was used.

        Returns
        -------
        inbox : dict ``{j: payload or None}``
        use : dict ``{j: Use}``
        """
        inbox: dict[int, Array | None] = {}
        use: dict[int, Use] = {}
        for j, e in self.in_edges.items():
            stamp, missed = self._choose(j, k, e)
            if stamp is None:
                inbox[j] = None
                use[j] = Use(None, None, missed, False)
                continue
            age = k - stamp
            inbox[j], filled = self._read(self.buffer[j][stamp], age, e)
            use[j] = Use(stamp, age, missed, filled)
            self.last_used[j] = stamp
            for s in [s for s in self.buffer[j] if s < stamp]:
                del self.buffer[j][s]
        return inbox, use
