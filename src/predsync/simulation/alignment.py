"""Step counters aligned from the traffic (docs/networks.md#aligned-step-counters).

An agent's step counter need not count like the exosystem's: it may start ``c_i`` steps off
(``clock_offset``) and slip one step every ``1e6 / |rho_i|`` steps (``clock_drift`` of
``rho_i`` ppm). With ``[protocol] clock = "estimate"`` every agent estimates its offset
from the stamps it receives, with local data only, and steps on the corrected index:

* :func:`counter` -- the simulator's clock model: agent ``i``'s counter at true step ``k``,
  ``k + c_i + sign(rho_i) floor(k |rho_i| / 1e6)``;
* :class:`ClockEstimator` -- the estimator a node runs (the simulator's
  :class:`predsync.simulation.nodes.AgentNode` and a live node process alike): fed the
  arrivals of a step (its own counter, each message's stamp and clock bracket, the edge's
  nominal delay and bound), it returns the corrected index and the bracket its own
  messages carry;
* :func:`clock_tracks` -- the same estimators run over a realization before a run, in
  topological order: what every agent's corrected index is at every step (the batched
  engine's selection and the certificate read it; the tests hold it to the nodes).

The estimate. A message stamped ``sigma`` with the bracket ``(early, late)`` was sent at an
exosystem step ``s`` in ``sigma - early .. sigma + late`` (the exosystem: ``(0, 0)``); on
an edge of nominal delay ``tau`` and bound ``tau_bar`` it arrives at ``s + d`` with
``tau <= d <= tau_bar``. The receiver, whose counter reads ``L = (s + d) + c`` at arrival,
learns

    c  in  [L - sigma - late - tau_bar,  L - sigma + early - tau].

It intersects these intervals over the arrivals of its last ``clock_window`` steps, the
oldest dropped first while they contradict each other (a step of the clock, drift), and
takes the upper end ``c_hat = hi`` -- the offset under the assumption, which the design's
``tau`` states, that the fastest message is ``tau`` late. Its corrected index is
``L - c_hat``, never run backward (a correction that would set it back stalls it). Its
messages carry its corrected index as stamp and the bracket ``(hi - c_hat, c_hat - lo)``.

Examples
--------
An agent whose counter runs 3 steps ahead, behind an edge of delay 2 from the exosystem:

>>> est = ClockEstimator(window=8)
>>> est.update(0 + 3) is None           # nothing arrived yet: no index
True
>>> est.observe(2 + 3, stamp=0, clock=(0, 0), delay=2, bound=2)   # sent at 0, arrived at 2
>>> est.update(2 + 3), est.offset, est.bracket
(2, 3, (0, 0))
>>> [counter(k, 1, 250_000.0) for k in range(9)]   # offset 1, one slip every 4 steps
[1, 2, 3, 4, 6, 7, 8, 9, 11]
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from predsync.scenario.channels import EdgeChannel
    from predsync.scenario.model import Scenario
    from predsync.simulation.realization import Realization

__all__ = [
    "CLOCK_WINDOW",
    "NO_INDEX",
    "Alignment",
    "ClockEstimator",
    "ClockTracks",
    "counter",
    "counters",
    "clock_tracks",
]

Array = np.ndarray

#: ``[protocol] clock_window`` by default: the steps of arrivals an estimate keeps
CLOCK_WINDOW = 64
#: a corrected index that does not exist yet (no informative arrival so far)
NO_INDEX = np.iinfo(np.int64).min // 4
#: an unbounded ``late`` end of a bracket (the sender knows no lower bound on its offset)
_UNBOUNDED = -(2**62)


def counter(k: int, offset: int = 0, ppm: float = 0.0) -> int:
    """Agent ``i``'s step counter at true step ``k``: ``k + c_i + sign(rho) floor(k |rho| / 1e6)``.

    A positive drift ``rho`` (ppm) makes the counter skip a value every ``1e6 / rho`` steps
    (a fast clock), a negative one repeat a value (a slow clock).

    Examples
    --------
    >>> [counter(k, -1, -500_000.0) for k in range(6)]
    [-1, 0, 0, 1, 1, 2]
    """
    slip = math.floor(k * abs(ppm) / 1e6)
    return int(k + offset + (slip if ppm >= 0 else -slip))


def counters(steps: int, offsets: Array, drifts: Array) -> Array:
    """:func:`counter` of nodes ``0..N`` at ``k = 0..K``: an ``(N+1, K+1)`` int64 array.

    Examples
    --------
    >>> counters(4, np.array([0, 2]), np.array([0.0, 5e5]))
    array([[0, 1, 2, 3, 4],
           [2, 3, 5, 6, 8]])
    """
    k = np.arange(steps + 1, dtype=np.int64)
    slip = np.floor(k[None, :] * np.abs(drifts)[:, None] / 1e6).astype(np.int64)
    return (
        k[None, :]
        + np.asarray(offsets, np.int64)[:, None]
        + np.sign(drifts)[:, None].astype(np.int64) * slip
    )


@dataclass(frozen=True)
class Alignment:
    """A change of an agent's offset estimate: at its counter ``counter`` the estimate went
    from ``old`` (``None``: none yet) to ``new``; ``kind`` is ``"align"`` (the first
    estimate), ``"refine"`` (a faster message narrowed it) or ``"realign"`` (what it saw
    before no longer fits: arrivals dropped, or forgotten after the window)."""

    counter: int
    old: int | None
    new: int
    kind: str


class ClockEstimator:
    """The offset of a node's step counter to the exosystem's step index, from the stamps of
    the messages it receives (module docstring; docs/networks.md#aligned-step-counters).

    A node calls :meth:`observe` for every message that arrived since its previous step,
    then :meth:`update` with its counter; from then on it reads ages and stamps its
    messages with :attr:`index` and sends :attr:`bracket` with them. Local data only: its
    own counter, the stamps and brackets of the arrivals, and its in-edges' nominal delays
    and bounds.

    Parameters
    ----------
    window : int
        Arrivals older than this many steps of the node's counter are forgotten (drift);
        ``[protocol] clock_window``.

    Attributes
    ----------
    index : int or None
        The corrected index of the last :meth:`update` (``None``: nothing informative has
        arrived yet).
    offset : int or None
        ``counter - index``: the offset in use.
    interval : tuple of int or None
        ``(lo, hi)``: what the kept arrivals say about the offset (``lo`` may be ``None``:
        no lower bound).
    events : list of Alignment
        Every change of :attr:`offset`.
    """

    def __init__(self, window: int = CLOCK_WINDOW) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window: expected an integer >= 1, got {window!r}")
        self.window = window
        self._seen: deque[tuple[int, int]] = deque()  # (number, counter) in arrival order
        self._hi: deque[tuple[int, int]] = deque()  # increasing hi ends (number, value)
        self._lo: deque[tuple[int, int]] = deque()  # decreasing lo ends
        self._n = 0  # observations so far
        self._start = 0  # the oldest observation kept
        self._dropped = False
        self.lo: int | None = None
        self.hi: int | None = None
        self.index: int | None = None
        self.offset: int | None = None
        self.events: list[Alignment] = []

    def observe(
        self, counter: int, stamp: int, clock: tuple[int, int | None] | None, delay: int, bound: int
    ) -> None:
        """One arrival at the node's counter ``counter``: a message stamped ``stamp`` with the
        sender's bracket ``clock = (early, late)`` (``None``: the sender has no estimate yet;
        the arrival says nothing), on an edge of nominal delay ``delay`` and bound ``bound``."""
        if clock is None:
            return
        early, late = clock
        hi = counter - stamp + early - delay
        lo = _UNBOUNDED if late is None else counter - stamp - late - bound
        n = self._n
        self._n += 1
        self._seen.append((n, counter))
        while self._hi and self._hi[-1][1] >= hi:
            self._hi.pop()
        self._hi.append((n, hi))
        while self._lo and self._lo[-1][1] <= lo:
            self._lo.pop()
        self._lo.append((n, lo))

    def _forget(self, start: int) -> None:
        self._start = max(self._start, start)
        for dq in (self._hi, self._lo):
            while dq and dq[0][0] < self._start:
                dq.popleft()
        while self._seen and self._seen[0][0] < self._start:
            self._seen.popleft()

    def update(self, counter: int) -> int | None:
        """The corrected index at the node's counter ``counter``, after the arrivals observed
        since the previous update (``None``: no informative arrival so far)."""
        start = self._start
        while self._seen and self._seen[0][1] <= counter - self.window:
            start = self._seen.popleft()[0] + 1
        self._forget(start)
        dropped = False
        while self._hi and self._lo[0][1] > self._hi[0][1]:  # contradiction: drop the oldest
            self._forget(self._start + 1)
            dropped = True
        if self._hi:
            self.hi = self._hi[0][1]
            lo = self._lo[0][1]
            self.lo = None if lo == _UNBOUNDED else lo
        if self.hi is None:
            return None
        index = counter - self.hi
        if self.index is not None and index < self.index:
            index = self.index  # the corrected index never runs backward: it stalls
        old = self.offset
        self.index = index
        self.offset = counter - index
        if old != self.offset:
            if old is None:
                kind = "align"
            elif dropped or self.offset > old:
                kind = "realign"
            else:
                kind = "refine"
            self.events.append(Alignment(counter, old, self.offset, kind))
        return index

    @property
    def bracket(self) -> tuple[int, int | None] | None:
        """``(early, late)`` for the node's messages: it sent at an exosystem step in
        ``index - early .. index + late`` (``late`` ``None``: no bound); ``None`` before the
        first estimate."""
        if self.offset is None or self.hi is None:
            return None
        return (self.hi - self.offset, None if self.lo is None else self.offset - self.lo)


@dataclass(frozen=True, eq=False)
class ClockTracks:
    """Every node's counter and corrected index over a run (:func:`clock_tracks`).

    Attributes
    ----------
    clock : str
        ``"trusted"`` or ``"estimate"``.
    counter : (N+1, K+1) int64 array
        The raw counters (node 0: ``k``).
    index : (N+1, K+1) int64 array
        The corrected index each node steps on (:data:`NO_INDEX`: none yet); ``trusted``:
        the counter.
    early, late : (N+1, K+1) int64 arrays
        The brackets sent (``late`` :data:`NO_INDEX`: unbounded; meaningless where
        ``index`` is :data:`NO_INDEX`).
    events : dict ``{i: [(k, Alignment), ...]}``
        Every change of an agent's estimate, at the true step ``k``.
    """

    clock: str
    counter: Array
    index: Array
    early: Array
    late: Array
    events: dict[int, list[tuple[int, Alignment]]]

    @property
    def informed(self) -> Array:
        """``(N+1, K+1)``: the node has a corrected index."""
        return self.index != NO_INDEX

    def error(self) -> Array:
        """``(N+1, K+1)``: corrected index minus the true step (0 where aligned; meaningless
        where not :attr:`informed`)."""
        return self.index - np.arange(self.index.shape[1])[None, :]

    def exact_from(self) -> Array:
        """Per node, the first step from which its corrected index is the true step to the
        end of the run (``-1``: not at the end)."""
        ok = self.informed & (self.error() == 0)
        K1 = ok.shape[1]
        last_bad = np.where((~ok).any(axis=1), K1 - 1 - np.argmax((~ok)[:, ::-1], axis=1), -1)
        return np.where(ok[:, -1], last_bad + 1, -1)

    def strictly_increasing(self) -> bool:
        """Whether every node's stamps (its corrected index where it has one) strictly
        increase: then a stamp names one message (the batched engine's selection needs it)."""
        idx = self.index
        d = np.diff(idx, axis=1)
        both = self.informed[:, 1:] & self.informed[:, :-1]
        return bool((d[both] > 0).all())

    def reference_offsets(self) -> Array:
        """``(N+1,)``: every node's corrected index minus the true step at the last step
        (``0`` where it has none): the offsets the batched engine's steady phase is laid
        out for."""
        last = self.index[:, -1]
        K = self.index.shape[1] - 1
        return np.where(last != NO_INDEX, last - K, 0).astype(np.int64)


def clock_tracks(
    scenario: Scenario,
    realization: Realization,
    channels: Sequence[EdgeChannel],
    order: Sequence[int],
    clock: str,
    window: int = CLOCK_WINDOW,
) -> ClockTracks:
    """Run every agent's :class:`ClockEstimator` over the realization, before the run.

    What a node observes depends only on when messages arrive and what their senders
    stamped, not on any value: so the corrected index of every agent at every step is known
    before the run. Agents are taken in topological ``order`` (a sender's stamps are known
    before its receivers need them); within a step an agent observes its in-edges by sender
    and each edge's arrivals in the order they were sent, as the reference engine delivers
    them (:class:`predsync.simulation.nodes.AgentNode`).

    Parameters
    ----------
    scenario : Scenario
    realization : Realization
    channels : sequence of EdgeChannel
        The scenario's resolved channels (nominal delays and bounds).
    order : sequence of int
        The nodes in topological order (node 0 first).
    clock : str
        ``"trusted"`` (the index is the counter) or ``"estimate"``.
    window : int
        ``[protocol] clock_window``.

    Returns
    -------
    ClockTracks

    Examples
    --------
    >>> from dataclasses import replace
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.scenario.channels import edge_channels
    >>> from predsync.simulation.realization import realize
    >>> sc = paper_example(steps=30)
    >>> sc = replace(sc, agents=tuple(replace(a, clock_offset=c)
    ...                               for a, c in zip(sc.agents, (2, -1, 0, 3))))
    >>> tr = clock_tracks(sc, realize(sc), edge_channels(sc), [0, 1, 2, 3, 4], "estimate")
    >>> tr.exact_from().tolist()    # the shortest path from the exosystem in nominal delays
    [0, 4, 5, 15, 7]
    """
    from predsync.scenario.channels import clock_drifts, clock_offsets

    K = realization.steps
    raw = counters(K, clock_offsets(scenario), clock_drifts(scenario))
    events: dict[int, list[tuple[int, Alignment]]] = {}
    if clock != "estimate":
        zeros = np.zeros_like(raw)
        return ClockTracks(clock, raw, raw.copy(), zeros, zeros.copy(), events)
    index = np.full_like(raw, NO_INDEX)
    early = np.zeros_like(raw)
    late = np.full_like(raw, NO_INDEX)
    index[0] = raw[0]
    late[0] = 0
    md = realization.message_delay
    by_dst: dict[int, list[int]] = {}
    for n, (_, i) in enumerate(realization.edges):
        by_dst.setdefault(i, []).append(n)
    for i in order:
        if i == 0:
            continue
        # the arrivals at every step, by sender then send step (the node's order)
        arrivals: list[list[tuple[int, int, int, int]]] = [[] for _ in range(K + 1)]
        for n in sorted(by_dst.get(i, []), key=lambda n: realization.edges[n][0]):
            j = realization.edges[n][0]
            ch = channels[n]
            d = md[n]
            ok = np.nonzero((d >= 0) & (np.arange(K + 1) + d <= K) & (index[j] != NO_INDEX))[0]
            for s in ok.tolist():
                arrivals[s + int(d[s])].append((j, s, ch.delay, ch.bound))
        est = ClockEstimator(window)
        row, e_row, l_row = index[i], early[i], late[i]
        raw_i = raw[i]
        nev = 0
        for k in range(K + 1):
            L = int(raw_i[k])
            got = arrivals[k]
            if len(got) > 1:
                got.sort(key=lambda t: (t[0], t[1]))
            for j, s, tau, tb in got:
                lt = int(late[j, s])
                br_js = (int(early[j, s]), None if lt == NO_INDEX else lt)
                est.observe(L, int(index[j, s]), br_js, tau, tb)
            idx = est.update(L)
            if idx is None:
                continue
            row[k] = idx
            br = est.bracket
            assert br is not None  # an index comes with a bracket
            e_row[k] = br[0]
            l_row[k] = NO_INDEX if br[1] is None else br[1]
            if len(est.events) > nev:
                events.setdefault(i, []).extend((k, ev) for ev in est.events[nev:])
                nev = len(est.events)
    return ClockTracks(clock, raw, index, early, late, events)
