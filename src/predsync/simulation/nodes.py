"""Per-node algorithms with local data only (the paper's Remark on the information structure).

Two classes, the ones a user would deploy on a real vehicle:

* :class:`ExosystemNode` -- the leader ``v(k+1) = S v(k)`` (eq. (2)); each step it sends
  every out-neighbour ``i`` a message (for ``exact``: the window
  ``Upsilon(k, h) = S^h v(k)``, ``h = tau_{0,i}..tau_bar_{0,i} + w_i``, eqs. (17)-(18)).
* :class:`AgentNode` -- agent ``i``: distributed observer, predictors, controller, and its
  receiver: it learns ages only from the stamps of the messages that arrive
  (docs/networks.md, "For implementers: the node's interface").

An agent knows only its own ``A_i, B_i, C_i``, gains ``K_i, K_xi_i, L_i``, the exosystem
matrix ``S``, the coupling gain ``beta``, its in-edge weights ``a_{i,j}``, delays
``tau_{j,i}`` and bounds ``tau_bar_{j,i}``, its out-edge delays, bounds and the receivers'
window sizes ``w_r``, its receive policy, and the messages it has received. It never reads
another node's state, nor the channel.

Timing of one step ``k`` (``k``: the node's own step counter; strictly causal)::

    outbox_0          = exo.step(k)                          # uses v(k), then v <- v(k+1)
    u_i(k), outbox_i  = agent_i.step(k, arrivals, meas_i)    # uses xi_i(k), x_i(k) or y_i(k)
                                                             # then xi_i <- xi_i(k+1), ...

``arrivals`` maps an in-neighbour ``j`` to the list of :class:`Message` objects that arrived
since the previous step (any order, possibly none); an ``outbox`` maps ``r`` to
``Message(stamp=k, payload)``. For compatibility ``arrivals[j]`` may also be an array (the
message stamped ``k - tau_{j,i}``, the ideal network) or ``None`` (nothing arrived).

Messages (``q`` = exosystem dimension; ``spread = tau_bar - tau``, 0 in the ideal network):

============== ========================================== ===============================
method         payload on edge ``(j, i)`` sent at ``k``    shape
============== ========================================== ===============================
exact          ``Z_j(k, h)``, ``h = tau..tau_bar + w_i``   ``(spread + w_i + 1, q)``
               (``j = 0``: ``S^h v(k)``); send ``shift``:  ``(spread + 1, q)``
               the last ``spread + 1`` entries once exact
delay-free     ``xi_j(k)`` (``j = 0``: ``v(k)``)           ``(q,)``, delivered at ``k``
uncompensated  ``xi_j(k)`` (``j = 0``: ``v(k)``)           ``(q,)``
propagated     ``xi_j(k)`` (``j = 0``: ``v(k)``)           ``(q,)``; the receiver applies
                                                           ``S^a`` (``a``: the age)
============== ========================================== ===============================

With ``spread = 0`` the exact window is the paper's ``{Xi_{j,i,s}(k)}_{s=0..w_i}``.

Two options of the protocol change what a node does with the same messages
(docs/networks.md, "For implementers: the node's interface"):

* ``clock = "estimate"``: the node runs a :class:`predsync.simulation.alignment.ClockEstimator`
  on the stamps it receives; it reads ages and stamps its messages on the corrected index,
  and every message carries the sender's clock bracket ``Message.clock``. A message whose
  sender has no estimate yet (``clock`` ``None``) is not used.
* ``horizons = "adaptive"``: a receiver that reads ages beyond an in-edge's bound for more
  than ``adapt_after`` steps in a row raises the bound to the largest age it read and sends
  the sender a :class:`WindowRequest`; a sender whose window grows requests wider windows
  from its own in-neighbours (Definition 1). Requests go upstream in
  :attr:`AgentNode.requests_out` and come in through ``step(..., requests=...)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.core.vocabulary import (
    CLOCKS,
    HORIZONS,
    RECEIVE,
    check_choice,
    check_controller,
    check_method,
)
from predsync.simulation.alignment import CLOCK_WINDOW, ClockEstimator

__all__ = [
    "InEdge",
    "OutEdge",
    "Message",
    "Use",
    "WindowRequest",
    "BoundChange",
    "ExosystemNode",
    "AgentNode",
]

Array = np.ndarray


@dataclass(frozen=True)
class Message:
    """A stamped message: the sender's step counter ``stamp`` when it was sent (its
    corrected index with ``clock = "estimate"``), and its ``payload`` (see the module
    docstring for the shapes).

    ``clock``: with ``clock = "estimate"``, the sender's bracket ``(early, late)``: it was
    sent at an exosystem step in ``stamp - early .. stamp + late`` (``late`` ``None``: no
    bound; the exosystem sends ``(0, 0)``); ``None``: the sender trusts its counter, or has
    no estimate yet. ``sent``: bookkeeping of a simulator (the true send step, for its
    record); no node reads it.
    """

    stamp: int
    payload: Array
    clock: tuple[int, int | None] | None = None
    sent: int | None = field(default=None, compare=False)


@dataclass(frozen=True)
class WindowRequest:
    """From a receiver to its sender (``horizons = "adaptive"``): on the edge between them,
    send the entries ``h = tau..bound + window`` from now on (docs/networks.md,
    "Horizons re-planned online"). ``stamp``: the receiver's counter when it asked."""

    stamp: int
    bound: int
    window: int


@dataclass(frozen=True)
class BoundChange:
    """A change of an edge's bound or window (``horizons = "adaptive"``), at the node's step
    ``stamp``: ``bound`` and ``window`` before and after; ``ages``: the ages beyond the bound
    that caused it (a receiver's raise; empty for a request applied by the sender)."""

    stamp: int
    old_bound: int
    new_bound: int
    old_window: int
    new_window: int
    ages: tuple[int, ...] = ()


@dataclass(frozen=True)
class Use:
    """What a receiver used on one in-edge at one step.

    ``stamp`` of the message used (``None``: nothing yet, eq. (22)), ``age`` the age it was
    read at (its clock minus the stamp; ``nominal``: ``tau``), ``missed`` whether the
    message stamped ``k - tau_bar`` had not arrived, ``filled`` whether entries beyond
    the window were filled by ``S``; ``sent``: the message's :attr:`Message.sent` (a
    simulator's bookkeeping).
    """

    stamp: int | None
    age: int | None
    missed: bool
    filled: bool
    sent: int | None = None


@dataclass(frozen=True)
class InEdge:
    """What agent ``i`` knows of an in-edge ``(j, i)``: weight ``a_{i,j}``, delay
    ``tau_{j,i}``, the design bound ``tau_bar_{j,i}`` (``None``: the delay) and the window
    index ``w`` it receives (``None``: every message is a full window; needed only to tell
    the short messages of the shift register, docs/networks.md)."""

    weight: float
    delay: int
    bound: int | None = None
    window: int | None = None

    @property
    def tau_bar(self) -> int:
        """``tau_bar_{j,i}``."""
        return self.delay if self.bound is None else self.bound


@dataclass(frozen=True)
class OutEdge:
    """What a node knows of an out-edge ``(i, r)``: delay ``tau_{i,r}``, window ``w_r``,
    bound ``tau_bar_{i,r}`` (``None``: the delay) and, for the loss-tolerant shift register,
    the first stamp ``shift_from`` from which only the last ``spread + 1`` entries are sent.

    The message on the edge (``exact``) holds ``Z_i(k, h)``, ``h = tau..tau_bar + window``.
    """

    delay: int
    window: int = 0
    bound: int | None = None
    shift_from: int | None = None

    @property
    def tau_bar(self) -> int:
        """``tau_bar_{i,r}``."""
        return self.delay if self.bound is None else self.bound

    @property
    def rows(self) -> slice:
        """The entries ``h`` of a full window."""
        return slice(self.delay, self.tau_bar + self.window + 1)

    def entries(self, k: int) -> slice:
        """The entries ``h`` sent at ``k``: the full window, or the last ``spread + 1``."""
        hi = self.tau_bar + self.window
        if self.shift_from is not None and k >= self.shift_from:
            return slice(hi - (self.tau_bar - self.delay), hi + 1)
        return self.rows


def _widen(
    out_edges: dict[int, OutEdge],
    changes: dict[int, list[BoundChange]],
    k: int,
    requests: Mapping[int, Sequence[WindowRequest]],
) -> list[int]:
    """Widen the out-edges the receivers' ``requests`` ask for (bound and window, never
    narrower), record each change at step ``k`` in ``changes``; the receivers widened, once
    per request that widened (``horizons = "adaptive"``)."""
    widened = []
    for r, reqs in requests.items():
        for rq in reqs:
            oe = out_edges[r]
            if rq.bound <= oe.tau_bar and rq.window <= oe.window:
                continue
            new = OutEdge(oe.delay, max(oe.window, rq.window), max(oe.tau_bar, rq.bound))
            changes.setdefault(r, []).append(
                BoundChange(k, oe.tau_bar, new.tau_bar, oe.window, new.window)
            )
            out_edges[r] = new
            widened.append(r)
    return widened


class ExosystemNode:
    """The leader node 0: ``v(k+1) = S v(k)`` (eq. (2)) and its predictors (17)-(18).

    Parameters
    ----------
    S : (q, q) array
    v0 : (q,) array
        ``v(0)``.
    out_edges : mapping ``{i: OutEdge(delay=tau_{0,i}, window=w_i, bound=tau_bar_{0,i})}``
    method : str
        One of :data:`predsync.core.vocabulary.METHODS`.

    Notes
    -----
    ``step(k) -> outbox`` sends, for ``exact``, ``Message(k, window)`` with the window
    ``S^h v(k)``, ``h = tau_{0,i}..tau_bar_{0,i} + w_i`` (eqs. (17)-(18): with
    ``tau_bar = tau`` this is ``Upsilon_{i,s}(k) = S^{tau_{0,i}+s} v(k)``, ``s = 0..w_i``)
    to each agent ``i``; for the other methods ``Message(k, v(k))``. The state then
    advances to ``v(k+1)``. :attr:`v` is the current state.

    Examples
    --------
    >>> exo = ExosystemNode(np.array([[0.0, 1.0], [-1.0, 0.0]]), np.array([1.0, 0.0]),
    ...                     {1: OutEdge(delay=1, window=2)})
    >>> exo.step(0)[1].payload   # Upsilon_{1,s}(0) = S^{1+s} v(0), s = 0, 1, 2
    array([[ 0., -1.],
           [-1.,  0.],
           [ 0.,  1.]])
    >>> exo.v
    array([ 0., -1.])
    """

    def __init__(
        self,
        S: Array,
        v0: Array,
        out_edges: Mapping[int, OutEdge],
        method: str = "exact",
    ) -> None:
        self.S = np.asarray(S, dtype=float)
        self.method = check_method(method)
        self.out_edges = dict(out_edges)
        self.v = np.array(v0, dtype=float)
        # stacked powers S^h, h = tau..tau_bar + w, per receiver: the window is P @ v
        self._powers: dict[int, Array] = {}
        if self.method == "exact":
            for i in self.out_edges:
                self._set_powers(i)
        #: requests applied, per receiver (``horizons = "adaptive"``)
        self.window_changes: dict[int, list[BoundChange]] = {}
        #: the exosystem asks no one (it has no in-edge)
        self.requests_out: dict[int, WindowRequest] = {}

    def _set_powers(self, i: int) -> None:
        oe = self.out_edges[i]
        q = self.S.shape[0]
        P = np.empty((oe.rows.stop - oe.delay, q, q))
        P[0] = np.linalg.matrix_power(self.S, oe.delay)
        for s in range(1, P.shape[0]):
            P[s] = self.S @ P[s - 1]
        self._powers[i] = P

    def apply_requests(self, k: int, requests: Mapping[int, Sequence[WindowRequest]]) -> None:
        """Widen the windows the receivers asked for (``horizons = "adaptive"``)."""
        for i in _widen(self.out_edges, self.window_changes, k, requests):
            if self.method == "exact":
                self._set_powers(i)

    def step(
        self, k: int, requests: Mapping[int, Sequence[WindowRequest]] | None = None
    ) -> dict[int, Message]:
        """Send the messages of time ``k`` and advance ``v(k) -> v(k+1)`` (after applying
        the window ``requests`` that arrived, ``horizons = "adaptive"``)."""
        if requests:
            self.apply_requests(k, requests)
        if self.method == "exact":
            outbox = {}
            for i, P in self._powers.items():
                oe = self.out_edges[i]
                sl = oe.entries(k)
                rows = P if sl == oe.rows else P[sl.start - oe.delay :]
                outbox[i] = Message(k, rows @ self.v, (0, 0))
        else:
            outbox = {i: Message(k, self.v.copy(), (0, 0)) for i in self.out_edges}
        self.v = self.S @ self.v
        return outbox


class _Receiver:
    """One in-edge of an agent: the messages it may still use, the receive policy, the
    reading by age and the counts (docs/networks.md, "Receive policies").

    Ages come only from stamps: at step ``k`` (the node's clock) a message of stamp ``s``
    is ``k - s`` old. ``nominal`` (and ``delay-free``) use the latest arrival instead.
    """

    def __init__(
        self,
        edge: InEdge,
        policy: str,
        method: str,
        S: Array,
        adaptive: bool = False,
        adapt_after: int = 3,
    ) -> None:
        self.plain_latest = policy == "nominal" or method == "delay-free"
        self.tau = 0 if method == "delay-free" else int(edge.delay)
        self.tau_bar = 0 if method == "delay-free" else int(edge.tau_bar)
        self.spread = self.tau_bar - self.tau
        self.full_rows = None if edge.window is None else self.spread + edge.window + 1
        self.policy = policy
        self.method = method
        self.S = S
        #: full windows (or plain payloads) by stamp; stamps in ``filled`` were rebuilt
        #: with entries filled by S
        self.windows: dict[int, Array] = {}
        self.filled: set[int] = set()
        #: shift-register messages not rebuilt yet, by stamp
        self.pending: dict[int, Array] = {}
        self.latest: Message | None = None  # the latest arrival (nominal, delay-free)
        self.last_used: int | None = None
        self.arrived: set[int] = set()  # stamps arrived, for the deadline-miss count
        self.first_arrival: int | None = None
        self.fill_steps = 0
        self.max_age: int | None = None
        self.use = Use(None, None, False, False)
        self.sent_of: dict[int, int | None] = {}  # a simulator's bookkeeping, by stamp
        # horizons = "adaptive": the run of steps with ages beyond the bound, and the raises
        self.adaptive = adaptive and method == "exact"
        self.adapt_after = int(adapt_after)
        self.streak: list[int] = []
        self.raises: list[BoundChange] = []

    def raise_bound(self, k: int, bound: int, window: int, ages: Sequence[int] = ()) -> None:
        """Raise ``tau_bar`` to ``bound`` (``horizons = "adaptive"``), recorded in
        :attr:`raises`."""
        old = self.tau_bar
        self.tau_bar = int(bound)
        self.spread = self.tau_bar - self.tau
        self.raises.append(BoundChange(k, old, self.tau_bar, window, window, tuple(ages)))

    def _power(self, p: int) -> Array:
        return np.linalg.matrix_power(self.S, p)

    def deliver(self, k: int, msgs: Sequence[Message]) -> None:
        """The messages that arrived since the previous step (at step ``k``)."""
        if not msgs:
            return
        if self.first_arrival is None:
            self.first_arrival = k
        for m in msgs:
            self.arrived.add(int(m.stamp))
        if self.plain_latest:  # of several arriving in one step, the one with the larger stamp
            self.latest = max(msgs, key=lambda m: m.stamp)
            return
        for m in msgs:
            s = int(m.stamp)
            if self.last_used is not None and s < self.last_used:
                continue  # older than the one used last: never chosen again
            self.sent_of[s] = m.sent
            payload = np.asarray(m.payload, dtype=float)
            if (
                self.method == "exact"
                and self.full_rows is not None
                and payload.shape[0] < self.full_rows
            ):
                self.pending[s] = payload
            else:
                self.windows[s] = payload

    # -- choosing ----------------------------------------------------------------------
    def _choose(self, k: int) -> int | None:
        usable = [s for s in (*self.windows, *self.pending) if k - s >= self.tau]
        if not usable:
            return None
        if self.policy == "freshest":
            return max(usable)
        target = k - self.tau_bar  # playout: the message tau_bar old, else the nearest newer
        if target < 0:
            return None  # zeros while k < tau_bar (eq. (22))
        if target in usable:
            return target
        newer = [s for s in usable if s > target]
        return min(newer) if newer else max(usable)

    def _rebuild(self, s: int) -> bool:
        """Rebuild the full window of the shift message ``s`` from the newest older window
        (docs/networks.md, the loss-tolerant shift register); ``False`` if there is none.

        ``Z_j(s, h) = Z_j(s', h + d)`` (``d = s - s'``) once ``j`` is exact; the message
        carries the last ``spread + 1`` entries, enough for ``d <= spread + 1``; entries
        between are filled by ``S`` (and counted).
        """
        older = [t for t in self.windows if t < s]
        if not older:
            return False
        base = max(older)
        W0 = self.windows[base]
        P = self.pending.pop(s)
        R = W0.shape[0]
        d = s - base
        first_new = R - 1 - self.spread  # the rows the message carries: first_new..R-1
        W = np.empty_like(W0)
        filled = base in self.filled
        for r in range(R):
            if r + d <= R - 1:
                W[r] = W0[r + d]
            elif r >= first_new:
                W[r] = P[r - first_new]
            else:  # more than spread + 1 steps after the base: propagate by S
                W[r] = self.S @ W[r - 1] if r > 0 else self._power(d - R + 1) @ W0[R - 1]
                filled = True
        self.windows[s] = W
        if filled:
            self.filled.add(s)
        return True

    def _pick(self, k: int) -> tuple[int, Array, int] | None:
        """The message used at ``k``: ``(stamp, payload, age)``, or ``None``."""
        if self.plain_latest:
            m = self.latest
            return None if m is None else (int(m.stamp), np.asarray(m.payload, float), self.tau)
        while True:
            s = self._choose(k)
            if s is None or s not in self.pending:
                break
            for t in sorted(t for t in self.pending if t <= s):
                if not self._rebuild(t):
                    del self.pending[t]  # no older window to rebuild it from: unusable
        if s is None:
            return None
        for t in [t for t in self.windows if t < s]:
            del self.windows[t]
            self.filled.discard(t)
        for t in [t for t in self.pending if t < s]:
            del self.pending[t]
        for t in [t for t in self.sent_of if t < s]:
            del self.sent_of[t]
        self.last_used = s
        return s, self.windows[s], k - s

    def step(self, k: int, length: int) -> Array | None:
        """The reading of this edge at ``k``: ``(length, q)`` entries ``P_j(k, m)`` for the
        exact method, the (propagated) message for the others; ``None``: nothing yet."""
        got = self._pick(k)
        due = k - self.tau_bar
        missed = due >= 0 and due not in self.arrived
        self.arrived = {s for s in self.arrived if s > due}
        if got is None:
            self.use = Use(None, None, missed, False)
            return None
        stamp, payload, age = got
        sent = (
            (self.latest.sent if self.latest is not None else None)
            if self.plain_latest
            else self.sent_of.get(stamp)
        )
        self.max_age = age if self.max_age is None else max(self.max_age, age)
        if self.method != "exact":
            if self.method == "propagated":
                payload = self._power(age) @ payload
            self.use = Use(stamp, age, missed, False, sent)
            return payload
        if self.adaptive:  # ages beyond the bound for more than adapt_after steps in a row
            if age > self.tau_bar:
                self.streak.append(age)
            else:
                self.streak = []
        rows = payload.shape[0]
        # entries m > win lie beyond the designed window: zeros (adaptive: every entry the
        # node needs is designed; beyond the message it is filled)
        win = length - 1 if self.adaptive else rows - 1 - self.spread
        r0 = age - self.tau  # entry a + m is row a - tau + m
        filled = stamp in self.filled
        if r0 == 0 and length <= rows and length <= win + 1:
            out = payload[:length]
        else:
            out = np.zeros((length, payload.shape[1]))
            keep = max(0, min(length, rows - r0, win + 1))
            out[:keep] = payload[r0 : r0 + keep]
            stop = min(length, win + 1)
            if keep < stop:  # beyond the message: propagate its last entry by S
                x = self._power(r0 + keep - rows + 1) @ payload[rows - 1]
                out[keep] = x
                for m in range(keep + 1, stop):
                    x = self.S @ x
                    out[m] = x
                filled = True
        if filled:
            self.fill_steps += 1
        self.use = Use(stamp, age, missed, filled, sent)
        return out

    def due_raise(self) -> tuple[int, ...] | None:
        """The ages of a run beyond the bound longer than ``adapt_after`` steps (then the
        bound is to be raised to the largest of them), else ``None``."""
        if self.adaptive and len(self.streak) > self.adapt_after:
            ages = tuple(self.streak)
            self.streak = []
            return ages
        return None


class AgentNode:
    """Agent ``i``: distributed observer (19), predictors (20)-(21), controller, receiver;
    local data only.

    Parameters
    ----------
    A, B, C : arrays
        The agent's own model (eq. (1)).
    K, K_xi : arrays
        Feedback and feedforward gains, ``u = K x + K_xi xi`` (Theorem 1) or
        ``u = K xhat + K_xi xi`` (Theorem 2).
    S : (q, q) array
        Exosystem matrix.
    beta : float
        Coupling gain.
    in_edges : mapping ``{j: InEdge(weight=a_{i,j}, delay=tau_{j,i}, bound=tau_bar_{j,i})}``
        ``j = 0`` is the exosystem.
    out_edges : mapping ``{r: OutEdge(delay=tau_{i,r}, window=w_r, bound=tau_bar_{i,r})}``
    method : str
        One of :data:`predsync.core.vocabulary.METHODS`.
    controller : str
        ``"state"`` or ``"output"``.
    L : array, optional
        Observer gain (``controller="output"``), ``A - L C`` Schur.
    xi0, xhat0 : arrays, optional
        Initial observer states (default zeros).
    receive : str
        The receive policy, one of :data:`predsync.core.vocabulary.RECEIVE` (docs/networks.md).
    clock : str
        ``"trusted"`` (``k`` is the exosystem's step, as far as the node knows) or
        ``"estimate"`` (the node aligns ``k`` from the stamps it receives,
        :class:`predsync.simulation.alignment.ClockEstimator`; docs/networks.md).
    clock_window : int
        ``clock = "estimate"``: arrivals older than this many steps are forgotten.
    horizons : str
        ``"fixed"`` or ``"adaptive"`` (bounds raised online, wider windows requested).
    adapt_after : int
        ``horizons = "adaptive"``: a bound is raised after more than this many steps in a
        row with ages beyond it.

    Notes
    -----
    ``exact`` keeps one prediction trajectory (docs/theory.md#trajectory)::

        Z(k, 0) = xi_i(k)
        Z(k, h) = S_hat Z(k, h-1) + g(k, h-1),                h = 1..H_i
        g(k, m) = beta S [a_{i,0} P_0(k, m) + sum_j a_{i,j} P_j(k, m)]

    with ``S_hat = S - beta sum_j a_{i,j} S``, ``H_i = max_r (tau_bar_{i,r} + w_r)`` and
    ``P_j(k, m)`` the reading of the message from ``j`` used at ``k`` as the prediction of
    ``xi_j(k + m)``: a message of stamp ``s`` and age ``a = k - s`` holds ``Z_j(s, h)``,
    ``h = tau..tau_bar + w_i``, and is read at **entry** ``a + m``; entries beyond it are
    filled by propagating its last one with ``S`` and counted (``fill_steps``). It sends
    ``Z(k, h)``, ``h = tau_{i,r}..tau_bar_{i,r} + w_r``: the closed form (20) is
    ``Z(k, tau_{i,r})`` and the recursion (21) is the step ``h -> h+1``. The observer (19)
    is ``xi_i(k+1) = Z(k, 1)``. Before the first usable message the readings are zeros
    (eq. (22)); entries beyond a deliberately shortened window count as zeros.

    ``delay-free``, ``uncompensated`` and ``propagated`` run
    ``xi_i(k+1) = S xi_i + beta S sum_j a_{i,j} (m_j - xi_i)`` with ``m_j`` the message
    (``propagated``: ``S^a`` times it, ``a`` its age), ``m_j = 0`` before the first one.

    ``step(k, arrivals, measurement) -> (u, outbox)``: ``measurement`` is ``x_i(k)`` for
    state feedback and ``y_i(k)`` for output feedback. Per in-edge the node exposes
    :attr:`fill_steps`, :attr:`max_age`, :attr:`first_arrival` and :attr:`last_use`.

    Examples
    --------
    A scalar agent that tracks ``v(k) = 1`` through a one-step delayed leader:

    >>> ag = AgentNode(A=[[0.5]], B=[[1.0]], C=[[1.0]], K=[[0.0]], K_xi=[[0.5]], S=[[1.0]],
    ...                beta=0.5, in_edges={0: InEdge(1.0, 1)}, out_edges={})
    >>> u, out = ag.step(0, {0: []}, np.array([0.0]))   # nothing arrived yet
    >>> u, ag.xi
    (array([0.]), array([0.]))
    >>> u, out = ag.step(1, {0: [Message(0, np.array([[1.0]]))]}, np.array([0.0]))
    >>> ag.xi   # xi(2) = S_hat xi(1) + beta S Upsilon_{1,0}(0) = 0.5
    array([0.5])
    >>> ag.max_age, ag.fill_steps, ag.first_arrival
    ({0: 1}, {0: 0}, {0: 1})
    """

    def __init__(
        self,
        A,
        B,
        C,
        K,
        K_xi,
        S,
        beta: float,
        in_edges: Mapping[int, InEdge],
        out_edges: Mapping[int, OutEdge],
        method: str = "exact",
        controller: str = "state",
        L=None,
        xi0=None,
        xhat0=None,
        receive: str = "freshest",
        clock: str = "trusted",
        clock_window: int = CLOCK_WINDOW,
        horizons: str = "fixed",
        adapt_after: int = 3,
    ) -> None:
        self.A = np.atleast_2d(np.asarray(A, dtype=float))
        self.B = np.atleast_2d(np.asarray(B, dtype=float))
        self.C = np.atleast_2d(np.asarray(C, dtype=float))
        self.K = np.atleast_2d(np.asarray(K, dtype=float))
        self.K_xi = np.atleast_2d(np.asarray(K_xi, dtype=float))
        self.S = np.atleast_2d(np.asarray(S, dtype=float))
        self.beta = float(beta)
        self.in_edges = dict(sorted(in_edges.items()))
        self.out_edges = dict(sorted(out_edges.items()))
        self.method = check_method(method)
        self.controller = check_controller(controller)
        self.receive = check_choice(receive, RECEIVE, "receive")
        q, n = self.S.shape[0], self.A.shape[0]
        if self.controller == "output":
            if L is None:
                raise PredsyncError("L: output feedback needs an observer gain L")
            self.L: Array | None = np.atleast_2d(np.asarray(L, dtype=float))
        else:
            self.L = None if L is None else np.atleast_2d(np.asarray(L, dtype=float))
        self.xi = np.zeros(q) if xi0 is None else np.array(xi0, dtype=float).reshape(q)
        self.xhat = None
        if self.controller == "output":
            self.xhat = np.zeros(n) if xhat0 is None else np.array(xhat0, dtype=float).reshape(n)
        d = sum(e.weight for e in self.in_edges.values())
        #: S_hat_i = S - beta sum_j a_{i,j} S
        self.S_hat = self.S - self.beta * d * self.S
        #: H_i = max_r (tau_bar_{i,r} + w_r): length of the prediction trajectory
        #: (docs/theory.md#trajectory, docs/networks.md)
        self.H = max((oe.tau_bar + oe.window for oe in self.out_edges.values()), default=0)
        self._bS = self.beta * self.S
        self.clock = check_choice(clock, CLOCKS, "clock")
        self.horizons = check_choice(horizons, HORIZONS, "horizons")
        adaptive = self.horizons == "adaptive"
        self._rx = {
            j: _Receiver(e, self.receive, self.method, self.S, adaptive, adapt_after)
            for j, e in self.in_edges.items()
        }
        #: the offset estimator (``clock = "estimate"``), else ``None``
        estimate = self.clock == "estimate" and self.receive != "nominal"  # nominal: no stamps
        self.clock_estimator = ClockEstimator(clock_window) if estimate else None
        #: the index the last step ran on: its counter (``trusted``), the corrected index,
        #: or ``None`` (``estimate`` before the first informative arrival)
        self.index: int | None = None
        #: the prediction trajectory Z(k, 0..H) of the last step (exact only)
        self.Z: Array | None = None
        #: the messages sent at the last step
        self.last_outbox: dict[int, Message] = {}
        #: per in-edge, what the last step read (``P_j(k, m)``, ``None``: nothing)
        self.last_readings: dict[int, Array | None] = {}
        #: window requests sent at the last step, per in-neighbour (``horizons = "adaptive"``)
        self.requests_out: dict[int, WindowRequest] = {}
        #: requests applied, per out-neighbour (``horizons = "adaptive"``)
        self.window_changes: dict[int, list[BoundChange]] = {}

    @property
    def w(self) -> int:
        """``w_i = max_r (tau_bar_{i,r} - 1 + w_r)`` over the out-edges (0 for a sink): the
        window the node needs on its in-edges (F1; under bounds, docs/networks.md)."""
        return max((oe.tau_bar - 1 + oe.window for oe in self.out_edges.values()), default=0)

    @property
    def bound_changes(self) -> dict[int, list[BoundChange]]:
        """Per in-edge: the bounds this receiver raised (``horizons = "adaptive"``)."""
        return {j: list(rx.raises) for j, rx in self._rx.items() if rx.raises}

    def apply_requests(self, k: int, requests: Mapping[int, Sequence[WindowRequest]]) -> None:
        """Widen the windows the receivers asked for; a larger ``w_i`` asks the in-neighbours
        for wider windows in turn (Definition 1; ``horizons = "adaptive"``)."""
        w_old = self.w
        _widen(self.out_edges, self.window_changes, k, requests)
        self.H = max((oe.tau_bar + oe.window for oe in self.out_edges.values()), default=0)
        if self.w > w_old:
            for j, rx in self._rx.items():
                self.requests_out[j] = WindowRequest(k, rx.tau_bar, self.w)

    # -- what the receiver saw ---------------------------------------------------------
    @property
    def fill_steps(self) -> dict[int, int]:
        """Per in-edge: steps at which entries were filled by ``S`` (docs/networks.md)."""
        return {j: rx.fill_steps for j, rx in self._rx.items()}

    @property
    def max_age(self) -> dict[int, int | None]:
        """Per in-edge: the largest age of a message used (``None``: none yet)."""
        return {j: rx.max_age for j, rx in self._rx.items()}

    @property
    def first_arrival(self) -> dict[int, int | None]:
        """Per in-edge: the step (the node's clock) of the first arrival."""
        return {j: rx.first_arrival for j, rx in self._rx.items()}

    @property
    def last_use(self) -> dict[int, Use]:
        """Per in-edge: what the last step used (:class:`Use`)."""
        return {j: rx.use for j, rx in self._rx.items()}

    # -- observers ---------------------------------------------------------------------
    def _inbox(self, k: int, arrivals: Mapping) -> dict[int, Sequence[Message]]:
        """``arrivals`` as messages per in-edge (an array: the ideal network's, stamped
        ``k - tau``)."""
        out: dict[int, Sequence[Message]] = {}
        for j, rx in self._rx.items():
            got = arrivals.get(j)
            if got is None:
                out[j] = ()
            elif isinstance(got, Message):
                out[j] = (got,)
            elif isinstance(got, np.ndarray):  # the ideal network's inbox: stamped k - tau
                out[j] = (Message(k - rx.tau, got),)
            else:
                out[j] = tuple(got)
        return out

    def _readings(self, k: int, arrivals: Mapping, length: int) -> dict[int, Array | None]:
        inbox = self._inbox(k, arrivals)
        est = self.clock_estimator
        if est is not None:  # align the counter first, from every arrival (not only the used)
            for j, msgs in inbox.items():
                rx = self._rx[j]
                for m in msgs:
                    est.observe(k, int(m.stamp), m.clock, rx.tau, rx.tau_bar)
            self.index = est.update(k)
            inbox = {j: tuple(m for m in msgs if m.clock is not None) for j, msgs in inbox.items()}
        else:
            self.index = k
        kk = self.index
        out: dict[int, Array | None] = {}
        for j, rx in self._rx.items():
            if kk is None:  # no index yet: no message can be read (eq. (22): zeros)
                rx.use = Use(None, None, False, False)
                out[j] = None
                continue
            rx.deliver(kk, inbox[j])
            out[j] = rx.step(kk, length)
            ages = rx.due_raise()
            if ages is not None:  # horizons = "adaptive": raise the bound, ask the sender
                rx.raise_bound(kk, max(ages), self.w, ages)
                self.requests_out[j] = WindowRequest(kk, rx.tau_bar, self.w)
        self.last_readings = out
        return out

    def _stamp(self, k: int) -> tuple[int, tuple[int, int | None] | None]:
        """The stamp and clock bracket of the messages sent at ``k``."""
        est = self.clock_estimator
        if est is None:
            return k, None
        if self.index is None:
            return k, None
        return self.index, est.bracket

    def _observer_exact(self, k: int, arrivals: Mapping) -> tuple[Array, dict]:
        q = self.S.shape[0]
        L = max(self.H, 1)
        acc = np.zeros((L, q))
        for j, P in self._readings(k, arrivals, L).items():
            if P is not None:
                acc += self.in_edges[j].weight * P
        g = acc @ self._bS.T
        Z = np.empty((self.H + 1, q))
        Z[0] = self.xi
        for h in range(1, self.H + 1):
            Z[h] = self.S_hat @ Z[h - 1] + g[h - 1]
        self.Z = Z
        st, br = self._stamp(k)
        outbox = {r: Message(st, Z[oe.entries(st)].copy(), br) for r, oe in self.out_edges.items()}
        xi_next = Z[1] if self.H >= 1 else self.S_hat @ self.xi + g[0]
        return xi_next, outbox

    def _observer_plain(self, k: int, arrivals: Mapping) -> tuple[Array, dict]:
        acc = np.zeros_like(self.xi)
        for j, m in self._readings(k, arrivals, 1).items():
            if m is not None:
                acc += self.in_edges[j].weight * np.asarray(m, dtype=float).reshape(-1)
        xi_next = self.S_hat @ self.xi + self._bS @ acc
        st, br = self._stamp(k)
        outbox = {r: Message(st, self.xi.copy(), br) for r in self.out_edges}
        return xi_next, outbox

    # -- one step ----------------------------------------------------------------------
    def step(
        self,
        k: int,
        arrivals: Mapping,
        measurement: Array,
        requests: Mapping[int, Sequence[WindowRequest]] | None = None,
    ) -> tuple[Array, dict[int, Message]]:
        """One step at time ``k``: returns ``u_i(k)`` and the messages sent at ``k``.

        Parameters
        ----------
        k : int
            The node's own step counter (true step plus its clock offset); message ages
            are ``k`` minus their stamps (``clock = "estimate"``: the corrected index minus
            the stamps).
        arrivals : mapping ``{j: [Message, ...]}``
            The messages from in-neighbour ``j`` that arrived since the previous step
            (any order, possibly none). An array stands for the message stamped
            ``k - tau_{j,i}`` and ``None`` for no arrival (today's ideal network).
        measurement : array
            ``x_i(k)`` (state feedback) or ``y_i(k) = C_i x_i(k)`` (output feedback).
        requests : mapping ``{r: [WindowRequest, ...]}``, optional
            Window requests from out-neighbours that arrived since the previous step
            (``horizons = "adaptive"``), applied before the messages of ``k`` are sent; the
            node's own go to :attr:`requests_out`.

        Returns
        -------
        u : (m,) array
            ``u_i(k)``.
        outbox : dict ``{r: Message(k, payload)}``
            Messages sent at ``k`` on the out-edges.
        """
        meas = np.asarray(measurement, dtype=float).reshape(-1)
        self.requests_out = {}
        if requests:
            self.apply_requests(k, requests)
        if self.method == "exact":
            xi_next, outbox = self._observer_exact(k, arrivals)
        else:
            xi_next, outbox = self._observer_plain(k, arrivals)
        if self.controller == "state":
            u = self.K @ meas + self.K_xi @ self.xi
        else:
            xhat, L = self.xhat, self.L
            assert xhat is not None and L is not None  # output feedback has both (__init__)
            u = self.K @ xhat + self.K_xi @ self.xi
            # xhat(k+1) = A xhat + B u + L (y - C xhat)  (Theorem 2's observer)
            self.xhat = self.A @ xhat + self.B @ u + L @ (meas - self.C @ xhat)
        self.xi = xi_next
        self.last_outbox = outbox
        return u, outbox
