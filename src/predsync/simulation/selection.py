"""Which message every receiver uses, from the realization alone (docs/networks.md).

:func:`select` -- from the realization (not from any value), which message each receiver
uses at each step under a receive policy, and the age it reads it at: the vectorized twin of
the per-agent node's receiver (:class:`predsync.simulation.nodes.AgentNode`).

Clock offsets: agent ``i``'s step counter reads ``k + c_i`` at true step ``k`` (``c_0 = 0``),
so a receiver computes the age of a message sent at true step ``s`` as
``(k + c_i) - (s + c_j) = (k - s) + b_e`` with ``b_e = c_i - c_j``.

Examples
--------
>>> from dataclasses import replace
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.scenario.channels import Channel, Network
>>> from predsync.simulation.realization import realize
>>> net = Network(seed=7, defaults=Channel(jitter=2, loss=0.1))
>>> noisy = replace(paper_example(steps=20), network=net)
>>> sel = select(noisy, realize(noisy), "freshest", "exact")
>>> sel.stamp[4:12, 0]                          # the newest message at least tau = 4 old
array([-1,  0,  0,  3,  3,  3,  5,  7], dtype=int32)
>>> sel.age[4:12, 0]                            # read at its age
array([-1,  5,  6,  4,  5,  6,  5,  4], dtype=int32)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from predsync.core.vocabulary import RECEIVE, check_choice
from predsync.scenario.channels import EdgeChannel, clock_offsets, edge_channels
from predsync.simulation.realization import Realization

if TYPE_CHECKING:
    from predsync.scenario.model import Scenario
    from predsync.simulation.alignment import ClockTracks

Array = np.ndarray

#: elements of the temporaries of :func:`select` (about 8 bytes each)
_ELEMENTS = 2**21

__all__ = ["Selection", "select", "learned_bounds", "bound_suggestions"]


@dataclass(frozen=True, eq=False)
class Selection:
    """The message each receiver uses at each step, from the realization alone.

    Attributes
    ----------
    receive : str
        The receive policy.
    stamp : (K+1, E) int32 array
        True send step of the message used on edge ``e`` at step ``k`` (``-1``: none yet).
    age : (K+1, E) int32 array
        The age the receiver reads it at: its clock minus the stamp, ``(k - s) + b_e``
        (``nominal``: ``tau``); ``-1`` where ``stamp`` is ``-1``.
    offset : (E,) int64 array
        ``b_e = c_i - c_j`` (``0`` for ``nominal``, which reads no stamp).
    stamp_by_edge, age_by_edge : (E, K+1) int32 arrays
        ``stamp`` and ``age`` edge by edge (what :func:`select` computes; the schedule reads
        them so, one edge's steps in a row).
    clocked : bool
        The ages follow clock tracks (``clock = "estimate"`` or drift): the bias of a
        reading is not one constant; ``bias`` gives it step by step.
    bias : (K+1, E) int32 array or None
        With clock tracks, the bias of a fresh reading at ``k``: ``eps_i(k) - eps_j(k)``,
        ``eps`` a node's corrected index minus the true step (``0`` while it has none); it
        changes only at a slip or a re-alignment. ``offset`` is then its last row.
    """

    receive: str
    stamp: Array
    age: Array
    offset: Array
    stamp_by_edge: Array | None = None
    age_by_edge: Array | None = None
    clocked: bool = False
    bias: Array | None = None

    def by_edge(self) -> tuple[Array, Array]:
        """``(stamp, age)`` as ``(E, K+1)`` arrays (the stored ones, else transposed).

        Examples
        --------
        >>> from predsync.scenario.builtin import paper_example
        >>> from predsync.simulation.realization import realize
        >>> sc = paper_example(steps=8)
        >>> sel = select(sc, realize(sc), "freshest")
        >>> st, ag = sel.by_edge()
        >>> bool((st == sel.stamp.T).all()), bool((sel.step_major().by_edge()[1] == ag).all())
        (True, True)
        """
        if self.stamp_by_edge is not None and self.age_by_edge is not None:
            return self.stamp_by_edge, self.age_by_edge
        return np.ascontiguousarray(self.stamp.T), np.ascontiguousarray(self.age.T)

    def step_major(self) -> Selection:
        """The same selection without the edge-by-edge copies (their memory freed)."""
        return Selection(
            self.receive, self.stamp, self.age, self.offset, clocked=self.clocked, bias=self.bias
        )

    def max_age(self) -> Array:
        """The largest age read per edge (``-1``: nothing used)."""
        return self.age.max(axis=0, initial=-1)


def _count_le(m: Array, K: int) -> Array:
    """Per row of the nondecreasing ``m`` ``(n, K+1)``: ``#{s : m[s] <= k}``, ``k = 0..K``."""
    n = m.shape[0]
    idx = np.minimum(m, K + 1).astype(np.intp)
    idx += (K + 2) * np.arange(n, dtype=np.intp)[:, None]
    hist = np.bincount(idx.ravel(), minlength=n * (K + 2)).reshape(n, K + 2)
    return np.cumsum(hist[:, : K + 1], axis=1, dtype=np.int32)


def _newest_eligible(eligible_from: Array, K: int) -> Array:
    """``max {s : eligible_from[s] <= k}`` per row and ``k`` (``-1``: none)."""
    m = np.minimum.accumulate(eligible_from[:, ::-1], axis=1)[:, ::-1]
    out = _count_le(m, K)
    out -= 1
    return out


def _select_chunk(
    d: Array, tau: Array, tau_bar: Array, b: Array, c_recv: Array, receive: str
) -> tuple[Array, Array]:
    """Stamp and age ``(n, K+1)`` int32 of one chunk of edges (see :func:`select`)."""
    n, K1 = d.shape
    K = K1 - 1
    i32 = np.int32
    big = i32(4 * (K + 1) + 4)
    tau, tau_bar, b = tau.astype(i32), tau_bar.astype(i32), b.astype(i32)
    s = np.arange(K1, dtype=i32)[None, :]
    # arrival step (true time); any arrival after K is "never" (clipped: no overflow)
    arr = np.where(d >= 0, s + np.minimum(d, big), big)
    k = s
    if receive == "nominal":
        # the latest arrival (of several in one step, the larger stamp), read as tau old
        s = s.astype(np.int64)
        best = np.full((n, K1), -1, dtype=np.int64)
        rows = np.broadcast_to(np.arange(n)[:, None], (n, K1))
        ok = arr <= K
        np.maximum.at(best, (rows[ok], arr[ok]), np.broadcast_to(s, (n, K1))[ok])
        last = np.maximum.accumulate(np.where(best >= 0, k, -1), axis=1)
        stamp = np.where(last >= 0, np.take_along_axis(best, np.maximum(last, 0), axis=1), -1)
        age = np.where(stamp >= 0, tau[:, None], -1)
        return stamp.astype(i32), age.astype(i32)
    bb = b[:, None]
    if receive == "freshest":
        # arrived, and at least tau old by the receiver's clock: (k - s) + b >= tau
        stamp = _newest_eligible(np.maximum(arr, s + (tau[:, None] - bb)), K)
    else:  # playout: the message stamped tau_bar old; else the nearest newer usable; else older
        t = k + bb - tau_bar[:, None]  # the target's true send step
        tc = np.clip(t, 0, K)
        tgt = (t >= 0) & (t <= K) & (np.take_along_axis(arr, tc, axis=1) <= k)
        spread = (tau_bar - tau)[:, None]
        newer = np.full((n, K1), -1, dtype=i32)
        for dd in range(1, int(spread.max(initial=0)) + 1):
            cand = t + dd
            cc = np.clip(cand, 0, K)
            hit = (
                (newer < 0)
                & (dd <= spread)
                & (cand >= 0)
                & (cand <= K)
                & (np.take_along_axis(arr, cc, axis=1) <= k)
            )
            newer[hit] = cand[hit]
        older = _newest_eligible(np.maximum(arr, s + (tau_bar[:, None] + 1 - bb)), K)
        g = np.where(tgt, t, np.where(newer >= 0, newer, older))
        g[k + c_recv[:, None] < tau_bar[:, None]] = -1  # zeros while k < tau_bar (eq. (22))
        stamp = np.maximum.accumulate(g, axis=1)  # a receiver never goes back to an older one
    age = np.where(stamp >= 0, k - stamp + bb, i32(-1))
    return stamp, age


def _select_clocked(
    d: Array, tau: int, tau_bar: int, sig: Array, kh: Array, receive: str
) -> tuple[Array, Array]:
    """Stamp (true send step) and age ``(K+1,)`` of one edge whose sender stamps ``sig[s]``
    and whose receiver steps on the index ``kh[k]`` (clock tracks; ``NO_INDEX``: none yet).

    The receiver of :class:`predsync.simulation.nodes.AgentNode` with stamps that strictly
    increase where they exist (so a stamp names one message) and a nondecreasing index: a
    message is usable once it arrived, its sender had an index, and ``kh - sig >= tau``.
    """
    from predsync.simulation.alignment import NO_INDEX

    K1 = d.shape[0]
    K = K1 - 1
    big = 4 * (K + 1) + 4
    s = np.arange(K1, dtype=np.int64)
    arr = np.where(d >= 0, s + np.minimum(d, big), big).astype(np.int64)
    known = sig != NO_INDEX
    sig64 = sig.astype(np.int64)
    kh64 = kh.astype(np.int64)

    def first_k(threshold: Array) -> Array:  # the first k with kh[k] >= threshold
        return np.searchsorted(kh64, threshold, side="left").astype(np.int64)

    if receive == "freshest":
        elig = np.where(known, np.maximum(arr, first_k(sig64 + tau)), big)
        stamp = _newest_eligible(elig[None, :], K)[0].astype(np.int64)
    else:  # playout, in the stamp space: the target stamp kh - tau_bar
        target = kh64 - tau_bar
        order = np.searchsorted(sig64, target, side="left")  # first s with sig[s] >= target
        oc = np.minimum(order, K)
        k = s
        tgt = (order <= K) & (sig64[oc] == target) & known[oc] & (arr[oc] <= k)
        spread = tau_bar - tau
        newer = np.full(K1, -1, dtype=np.int64)
        first = np.where(tgt, order + 1, order)  # the first stamp above the target
        for dd in range(spread):
            cand = first + dd
            cc = np.minimum(cand, K)
            hit = (
                (newer < 0)
                & (cand <= K)
                & known[cc]
                & (sig64[cc] > target)
                & (sig64[cc] <= target + spread)
                & (arr[cc] <= k)
            )
            newer[hit] = cand[hit]
        older_elig = np.where(known, np.maximum(arr, first_k(sig64 + tau_bar + 1)), big)
        older = _newest_eligible(older_elig[None, :], K)[0].astype(np.int64)
        g = np.where(tgt, order, np.where(newer >= 0, newer, older))
        g[kh64 < tau_bar] = -1  # zeros while the index is below tau_bar (eq. (22)), or none
        stamp = np.maximum.accumulate(g)
    age = np.where(stamp >= 0, kh64 - sig64[np.maximum(stamp, 0)], -1)
    return stamp.astype(np.int32), age.astype(np.int32)


def select(
    scenario: Scenario,
    realization: Realization,
    receive: str,
    method: str = "exact",
    *,
    channels: Sequence[EdgeChannel] | None = None,
    offsets: Array | None = None,
    tracks: ClockTracks | None = None,
) -> Selection:
    """Which message every receiver uses at every step, and the age it reads it at.

    The vectorized twin of the receiver in :class:`predsync.simulation.nodes.AgentNode` (the tests
    hold the two to each other on random realizations), for the policies of
    docs/networks.md:

    * ``freshest`` -- the newest message that has arrived and whose age (by the
      receiver's clock) is at least ``tau``;
    * ``playout`` -- zeros while the receiver's clock is below ``tau_bar`` (eq. (22)); then
      the message of age ``tau_bar`` if it has arrived, else the oldest newer one that has
      arrived and is at least ``tau`` old, else the newest older one; never an older
      message than the one used the step before;
    * ``nominal`` -- the latest arrival (of several in one step, the larger stamp), read as
      if it were exactly ``tau`` old.

    ``delay-free`` has no channel: the message of the same step, age 0. ``channels`` and
    ``offsets``: the scenario's resolved channels and clock offsets, if at hand
    (:class:`predsync.simulation.prepared.PreparedRun` passes its own). ``tracks``: the
    nodes' counters and corrected indices (:func:`predsync.simulation.alignment.clock_tracks`;
    ``clock = "estimate"`` or drift): a sender stamps its index, a receiver reads ages on its
    own, and a message from a sender without an index yet is not used; the stamps must
    strictly increase (:meth:`~predsync.simulation.alignment.ClockTracks.strictly_increasing`).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.realization import realize
    >>> sc = paper_example(steps=8)
    >>> sel = select(sc, realize(sc), "freshest")
    >>> sel.stamp[:, 0]      # edge 0 -> 1, tau = 4
    array([-1, -1, -1, -1,  0,  1,  2,  3,  4], dtype=int32)
    >>> sel.age[:, 0]
    array([-1, -1, -1, -1,  4,  4,  4,  4,  4], dtype=int32)
    """
    check_choice(receive, RECEIVE, "receive")
    E = len(scenario.edges)
    K = realization.steps
    c = clock_offsets(scenario) if offsets is None else offsets
    src = np.array([e.source for e in scenario.edges], dtype=np.int64)
    dst = np.array([e.target for e in scenario.edges], dtype=np.int64)
    b = c[dst] - c[src]
    if receive == "nominal":  # reads no stamp: its readings do not depend on any clock
        b = np.zeros_like(b)
    if method == "delay-free":
        k = np.arange(K + 1, dtype=np.int32)
        stamp = np.repeat(k[:, None], E, axis=1)
        return Selection(receive, stamp, np.zeros_like(stamp), np.zeros(E, np.int64))
    chans = edge_channels(scenario) if channels is None else channels
    tau = np.array([ch.delay for ch in chans], dtype=np.int64)
    tau_bar = np.array([ch.bound for ch in chans], dtype=np.int64)
    stamp_e = np.empty((E, K + 1), dtype=np.int32)  # computed edge by edge
    age_e = np.empty((E, K + 1), dtype=np.int32)
    d = realization.message_delay
    clocked = tracks is not None and receive != "nominal"
    if clocked:
        assert tracks is not None
        if not tracks.strictly_increasing():
            raise ValueError("select: a node's stamps repeat (the reference engine runs this)")
        eps = np.where(tracks.informed, tracks.error(), 0)
        bias = (eps[dst] - eps[src]).astype(np.int32)  # (E, K+1)
        b = bias[:, -1].astype(np.int64)
        for n in range(E):
            j, i = int(src[n]), int(dst[n])
            stamp_e[n], age_e[n] = _select_clocked(
                d[n], int(tau[n]), int(tau_bar[n]), tracks.index[j], tracks.index[i], receive
            )
    else:
        chunk = max(1, _ELEMENTS // (4 * (K + 1)))
        for c0 in range(0, E, chunk):
            sl = slice(c0, min(E, c0 + chunk))
            stamp_e[sl], age_e[sl] = _select_chunk(
                d[sl], tau[sl], tau_bar[sl], b[sl], c[dst[sl]], receive
            )
    stamp = np.empty((K + 1, E), dtype=np.int32)  # and step by step, for the engines
    age = np.empty((K + 1, E), dtype=np.int32)
    for c0 in range(0, E, 256):  # transposed in blocks of edges (cache-sized)
        sl = slice(c0, min(E, c0 + 256))
        stamp[:, sl] = stamp_e[sl].T
        age[:, sl] = age_e[sl].T
    return Selection(
        receive, stamp, age, b, stamp_e, age_e, clocked,
        np.ascontiguousarray(bias.T) if clocked else None,
    )  # fmt: skip


def learned_bounds(
    realization: Realization, channels: Sequence[EdgeChannel]
) -> tuple[Array, Array]:
    """The bound every edge would have needed for the claim on this realization
    (docs/networks.md#bounds-learned-from-a-run).

    With stamps read on true clocks, the freshest usable message on an edge does not
    depend on the bound, and a bound ``B`` covers the run when every step ``k >= B`` has a
    message at most ``B`` old (``playout`` with ``B`` then reads one too). So the bound
    learned is the smallest ``B >= tau`` with ``f(k) <= B`` for every ``k >= B``,
    ``f(k)`` the freshest message's age (``k + 1`` before the first arrival); ``K + 1`` if
    none covers the run.

    Returns
    -------
    ages : (E,) int64 array
        The largest age of the freshest message from ``k = tau_bar`` on (``-1``: none).
    bound : (E,) int64 array
        The bound learned (``<= tau_bar`` where the design's covered the run).

    Examples
    --------
    >>> from dataclasses import replace
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.scenario.channels import Channel, Network, edge_channels
    >>> from predsync.simulation.realization import realize
    >>> sc = replace(paper_example(steps=200), network=Network(defaults=Channel(jitter=4,
    ...              bound=None)))
    >>> sc = replace(sc, edges=tuple(replace(e, channel=Channel(bound=e.delay + 2))
    ...                              for e in sc.edges))
    >>> ages, bound = learned_bounds(realize(sc), edge_channels(sc))
    >>> [int(b) - e.delay for b, e in zip(bound, sc.edges)]   # delay + jitter: 4 more
    [4, 4, 4, 4, 4, 4, 4]
    """
    K = realization.steps
    E = len(channels)
    tau = np.array([ch.delay for ch in channels], dtype=np.int64)
    tb = np.array([ch.bound for ch in channels], dtype=np.int64)
    zero = np.zeros(E, dtype=np.int64)
    md = realization.message_delay
    ages_max = np.full(E, -1, dtype=np.int64)
    bound = np.empty(E, dtype=np.int64)
    k = np.arange(K + 1, dtype=np.int64)
    for n in range(E):
        _, age = _select_chunk(md[n : n + 1], tau[n : n + 1], tb[n : n + 1], zero[:1], zero[:1],
                               "freshest")  # fmt: skip
        f = np.where(age[0] >= 0, age[0].astype(np.int64), k + 1)
        late = k >= tb[n]
        if (late & (age[0] >= 0)).any():
            ages_max[n] = int(age[0][late & (age[0] >= 0)].max())
        # the suffix maximum of f: B covers the run iff max_{k >= B} f(k) <= B
        suffix = np.maximum.accumulate(f[::-1])[::-1]
        ok = suffix <= k  # B = k works
        cand = np.nonzero(ok & (k >= tau[n]))[0]
        bound[n] = int(cand[0]) if cand.size else K + 1
    return ages_max, bound


def bound_suggestions(
    realization: Realization, channels: Sequence[EdgeChannel]
) -> dict[tuple[int, int], tuple[int, int, str]]:
    """Per edge outside its bound on this realization: ``(largest age, bound learned,
    sentence)``, the sentence as ``predsync run`` and ``predsync analyze --realization``
    print it (:func:`learned_bounds`).

    Examples
    --------
    >>> from dataclasses import replace
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.scenario.channels import Channel, edge_channels
    >>> from predsync.simulation.realization import realize
    >>> sc = paper_example(steps=100)
    >>> sc = replace(sc, edges=tuple(replace(e, channel=Channel(jitter=3, bound=e.delay + 1))
    ...                              if (e.source, e.target) == (1, 4) else e for e in sc.edges))
    >>> print(bound_suggestions(realize(sc), edge_channels(sc))[(1, 4)][2])
    1->4: ages up to 6 > tau_bar 4; bound = 6 (margin = 0) would have covered this run
    """
    ages, bound = learned_bounds(realization, channels)
    K = realization.steps
    out = {}
    for n, (edge, ch) in enumerate(zip(realization.edges, channels, strict=True)):
        if bound[n] <= ch.bound:
            continue
        age, b = int(ages[n]), int(bound[n])
        label = f"{edge[0]}->{edge[1]}"
        what = (
            f"ages up to {age} > tau_bar {ch.bound}"
            if age > ch.bound
            else f"no message yet at some k >= tau_bar {ch.bound}"
        )
        if b > K:
            text = f"{label}: {what}; no bound covers this run (K = {K})"
        else:
            margin = b - ch.delay - ch.jitter
            extra = f" (margin = {margin})" if margin >= 0 else ""
            text = f"{label}: {what}; bound = {b}{extra} would have covered this run"
        out[edge] = (age, b, text)
    return out
