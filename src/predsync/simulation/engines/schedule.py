"""When the batched engine may shift a trajectory instead of recomputing it (real networks).

Over the ideal network an agent's trajectory is exact from ``T_i`` on (Lemma 1) and the
batched engine shifts it from then (docs/theory.md#steady-phase). Over a real network which
message each receiver uses at each step -- and so which readings are exact -- depends only
on the realization (:func:`predsync.simulation.selection.select`), not on any value. This module
derives
from it, before the run, a sufficient condition per agent and step, in the notation of
docs/networks.md#exactness-under-bounded-jitter:

* A reading ``P_e(t, m)`` of edge ``e = (j, i)`` at step ``t`` is *true* if it equals
  ``X_j(t + b_e + m)`` (``X_j`` the observer trajectory, ``b_e = c_i - c_j`` the clock
  bias). With the message of stamp ``s`` read at age ``a``, that holds if ``s + a = t +
  b_e`` (the age is the biased true age; not so for ``nominal`` once ages vary) and the
  entry ``a + m`` is in the window (``<= hi_e = tau_bar + w_i``) and exact at the sender
  (``<= E_j(s)``); exosystem readings are exact at any entry.
  ``G_e(t)`` = the number of leading true entries (0 without a message).
* The proof's replacement relations ``P_e(k, m) = P_e(k + m, 0)`` hold for
  ``m < min(G_e(k), D_e(k))``, ``D_e(k)`` the distance to the next step whose first entry
  is not true. Hence ``Z_i(k, h) = X_i(k + h)`` for ``h <= E_i(k)``,

      E_i(k) = max(1, min(H'_i, min over in-edges e of min(G_e(k), D_e(k)))),

  computed layer by layer in topological order (``Z_i(k, 1) = xi_i(k+1)`` always, hence the
  1; *exact* at ``k`` means the minimum itself reaches ``H'_i``, so that the readings of the
  last entry are true as well). After the
  run (``t > K``) the readings are taken as true: any continuation of the run would do, since
  only values up to ``K`` are kept.
* The engine writes only entries ``h <= E_i(k)`` into its history of last entries, so
  every value there is true; a read of ``X_j(u)`` at step ``t`` is valid once some step
  before ``t`` wrote it: ``reach_j(t - 1) = max over t' < t of (t' + E_j(t')) >= u``.
* Agent ``i`` is *steady* at ``k`` (only the new last entry is computed) if it is exact
  at ``k - 1`` and ``k`` and its steady reads ``X_j(k + b_e + H'_i - 1)`` are valid.
  A full step that would read a steady sender's stamp from the history where it is not
  valid makes that sender do a full step at that stamp instead (its trajectory is then
  stored); this is settled in reverse topological order.
* A full step computes only the entries someone uses: ``L_i(k) = max(E_i(k), need)``, with
  ``need`` the largest entry read from its stored trajectory by a full step of a receiver
  (``min(a + L_r(t) - 1, hi_e)``), the recorded prediction ``tau_bar_{i,r}`` and 1 (its own
  observer); the true entries ``h <= E_i(k)`` are always computed, so the history is as
  without the trimming. Settled in reverse topological order too; the values are those of
  the full recursion, entry by entry.

Examples
--------
>>> from dataclasses import replace
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.simulation.prepared import prepare
>>> run = prepare(paper_example(steps=40), receive="freshest")
>>> sch = exactness_schedule(run, run.selection("exact"))
>>> [int(np.argmax(sch.steady[:, i - 1])) for i in range(1, 5)]   # T_i + 1 (Lemma 1)
[5, 11, 16, 28]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predsync.simulation.prepared import PreparedRun
from predsync.simulation.selection import Selection
from predsync.theory.analysis import NetworkAnalysis

__all__ = ["Schedule", "exactness_schedule"]

Array = np.ndarray

#: "as many as needed" (entries, steps): larger than any horizon or run
_BIG = np.int32(2**30)

#: elements of the ``(edges, K + 1)`` temporaries of one part of a layer (cache-sized)
_PART = 2**17


@dataclass(frozen=True, eq=False)
class Schedule:
    """What :func:`exactness_schedule` derived from a selection.

    Attributes
    ----------
    E : (K+1, N) int32 array
        ``E_i(k)``: ``Z_i(k, h) = X_i(k + h)`` is guaranteed for ``h <= E_i(k)``.
    steady : (K+1, N) bool array
        Agent ``i`` may shift at ``k`` (else it recomputes in full).
    Hp : (N,) array
        ``H'_i = max(1, H_i)``.
    L : (K+1, N) int32 array
        Entries ``Z_i(k, 1..L_i(k))`` a full step computes (0 where steady).
    """

    E: Array
    steady: Array
    Hp: Array
    L: Array


def _layers(analysis: NetworkAnalysis, N: int) -> list[Array]:
    by: dict[int, list[int]] = {}
    for n in range(1, N + 1):
        by.setdefault(analysis.layer[n], []).append(n)
    return [np.array(by[k], dtype=np.int64) for k in sorted(by)]


def exactness_schedule(
    run: PreparedRun,
    selection: Selection,
    always: bool = False,
    predictions: bool = True,
) -> Schedule:
    """The exact prefixes ``E_i(k)`` and the steady steps of every agent (module docstring).

    Parameters
    ----------
    run : PreparedRun
        The run (:func:`predsync.simulation.prepared.prepare`): its analysis under the design
        bounds and its edges.
    selection : Selection
        :meth:`PreparedRun.selection` of the run's realization and receive policy.
    always : bool
        No steady step at all (``recompute="always"``).
    predictions : bool
        Full steps compute the recorded predictions ``Z_i(k, tau_bar_{i,r})`` too.

    Returns
    -------
    Schedule
    """
    an = run.analysis
    N = run.scenario.N
    K1 = selection.stamp.shape[0]
    src, dst, w, tb = run.src, run.dst, run.w, run.tau_bar
    hi = tb + w[dst]
    H = np.zeros(N + 1, dtype=np.int64)
    np.maximum.at(H, src, hi)
    Hp = np.maximum(H[1:], 1)
    b = selection.offset.astype(np.int32)
    # the bias of a reading, edge by edge and step by step (clock tracks), else constant
    bT = None if selection.bias is None else np.ascontiguousarray(selection.bias.T)
    stamp, age = selection.stamp, selection.age
    kk = np.arange(K1, dtype=np.int32)[:, None]
    # edge by edge, agent by agent (one edge's or agent's steps in a row): E^T, exact^T
    st_e, ag_e = selection.by_edge()
    kr = kk.reshape(1, -1)
    ET = np.ones((N, K1), dtype=np.int32)
    exactT = np.zeros((N, K1), dtype=bool)
    by_dst = _grouped(dst, N)
    layers = _parts(_layers(an, N), by_dst, K1)
    hi32 = hi.astype(np.int32)
    nominal = selection.receive == "nominal" or selection.clocked  # biases not constant
    for layer in layers:
        ed = np.concatenate([by_dst[int(i)] for i in layer])
        bias = b[ed][:, None] if bT is None else bT[ed]
        G = _true_prefix(st_e[ed], ag_e[ed], ET, src[ed], hi32[ed], bias, kr, nominal)
        # D_e(k): steps to the next t >= k whose first entry is not true (none: _BIG); a
        # step at which the bias changes counts as one: the relations (R) compare readings
        # of one bias
        brk = G < 1
        if bT is not None:
            brk[:, 1:] |= bT[ed][:, 1:] != bT[ed][:, :-1]
        nb = np.where(brk, kr, _BIG)
        nxt = np.minimum.accumulate(nb[:, ::-1], axis=1)[:, ::-1]
        nxt -= kr
        cap = np.minimum(G, nxt, out=G)
        # min over the in-edges of each receiver: edges are grouped by receiver
        bounds = np.concatenate([[0], np.cumsum([by_dst[int(i)].size for i in layer])])
        mins = np.minimum.reduceat(cap, bounds[:-1], axis=0)
        cols = dst[ed][bounds[:-1]] - 1
        raw = np.minimum(Hp[cols].astype(np.int32)[:, None], mins)
        exactT[cols] = raw >= Hp[cols][:, None]  # every entry, and the readings of the last one
        ET[cols] = np.maximum(1, raw)
    E = np.ascontiguousarray(ET.T)
    if always or K1 < 2:
        steady = np.zeros((K1, N), dtype=bool)
        return Schedule(
            E, steady, Hp, _lengths(run, selection, E, steady, Hp, hi, layers, predictions)
        )
    steadyT = np.zeros((N, K1), dtype=bool)
    steadyT[:, 1:] = exactT[:, 1:] & exactT[:, :-1]
    # steady reads X_j(k + b_e + H'_i - 1) must have been written by a step before k:
    # reach_j(t) = max over t' <= t of (t' + E_j(t'))
    reachT = np.maximum.accumulate(ET + kr, axis=1)
    slackT = reachT[:, :-1] - kr[:, 1:]  # reach_j(k - 1) - k, k = 1..K
    ae = np.nonzero(src > 0)[0]
    ae = ae[np.argsort(dst[ae], kind="stable")]  # grouped by receiver
    need = (b + Hp[dst - 1] - 1).astype(np.int32)
    part = max(1, _PART // K1)
    for c0 in range(0, ae.size, part):
        ch = ae[c0 : c0 + part]
        if bT is None:
            want = need[ch][:, None]
        else:  # the bias of step k (k = 1..K)
            want = bT[ch][:, 1:] + (Hp[dst[ch] - 1] - 1).astype(np.int32)[:, None]
        bad = np.take(slackT, src[ch] - 1, axis=0) < want
        starts = np.flatnonzero(np.r_[True, dst[ch][1:] != dst[ch][:-1]])
        recv = dst[ch][starts] - 1
        steadyT[recv, 1:] &= ~np.logical_or.reduceat(bad, starts, axis=0)
    steady = np.ascontiguousarray(steadyT.T)
    reach = np.ascontiguousarray(reachT.T)
    # full steps that would read a steady stamp where the history is not valid: the sender
    # recomputes at that stamp instead (reverse topological order: receivers first)
    st0 = steady.reshape(-1).copy()
    reach_prev = np.concatenate([reach[:1], reach[:-1]])
    for layer in reversed(layers):
        ed = np.concatenate([by_dst[int(i)] for i in layer])
        ed = ed[src[ed] > 0]
        if ed.size == 0:
            continue
        recv = dst[ed] - 1
        j = src[ed] - 1
        # steps with full steps (from the agent-by-agent copy: rows, not columns)
        ks = np.nonzero(~steadyT[np.unique(recv)].all(axis=0))[0]
        if ks.size == 0:
            continue
        st = stamp[np.ix_(ks, ed)]
        sj = np.maximum(st, 0).astype(np.int64)
        from_hist = ~steady[np.ix_(ks, recv)] & (st >= 0) & np.take(st0, sj * N + j)
        if not from_hist.any():
            continue
        top = np.minimum(
            age[np.ix_(ks, ed)] + (Hp[recv] - 1).astype(np.int32), hi[ed].astype(np.int32)
        )
        bad = from_hist & (reach_prev[np.ix_(ks, j)] < st + top)
        rows, cols = np.nonzero(bad)
        steady[st[rows, cols], j[cols]] = False
        steadyT[j[cols], st[rows, cols]] = False
    return Schedule(
        E, steady, Hp, _lengths(run, selection, E, steady, Hp, hi, layers, predictions, steadyT)
    )


def _true_prefix(
    st: Array, ag: Array, ET: Array, j: Array, hi: Array, b: Array, kr: Array, nominal: bool
) -> Array:
    """``G_e(k)``, ``(len(j), K+1)`` int32: the leading true entries of the readings of
    edges with stamps ``st`` and ages ``ag`` (edge by edge), senders ``j``, windows ``hi``
    and biases ``b`` (``(len(j), 1)``, or per step ``(len(j), K+1)``), given the exact
    prefixes ``ET[j - 1, s]`` (module docstring)."""
    if nominal:  # ages read as tau (or on clocks that move): true only when they fit
        consistent = (st >= 0) & (st + ag == kr + b)
    else:  # the age is the receiver's clock minus the stamp: consistent by definition
        consistent = st >= 0
    agent = j > 0
    if not agent.any():
        return np.where(consistent, _BIG, np.int32(0))
    K1 = ET.shape[1]
    # E_j(s) at the stamp read (s = 0 where there is none: masked below)
    idx = np.maximum(st, 0, dtype=np.intp)
    idx += (np.maximum(j - 1, 0) * K1)[:, None]
    G = np.take(ET.reshape(-1), idx)
    np.minimum(G, hi[:, None], out=G)
    G -= ag
    G += 1
    np.maximum(G, 0, out=G)
    if not agent.all():  # exosystem readings are exact at any entry
        G[~agent] = _BIG
    G[~consistent] = 0
    return G


def _parts(layers: list[Array], edges_of: dict[int, Array], K1: int) -> list[Array]:
    """The layers cut into parts of at most about ``_PART / (K + 1)`` edges (temporaries
    of ``(edges, K + 1)`` stay near 0.5 MB each); a part keeps an agent's edges together."""
    limit = max(1, _PART // K1)
    out = []
    for layer in layers:
        sizes = np.array([edges_of[int(n)].size for n in layer])
        start, acc = 0, 0
        for pos, size in enumerate(sizes):
            if acc and acc + size > limit:
                out.append(layer[start:pos])
                start, acc = pos, 0
            acc += size
        out.append(layer[start:])
    return out


def _grouped(key: Array, N: int) -> dict[int, Array]:
    """``{n: indices of key == n}`` for ``n = 1..N`` (in index order)."""
    order = np.argsort(key, kind="stable")
    starts = np.searchsorted(key[order], np.arange(N + 2))
    return {n: order[starts[n] : starts[n + 1]] for n in range(1, N + 1)}


def _lengths(run, selection, E, steady, Hp, hi, layers, predictions, steadyT=None) -> Array:
    """``L_i(k)`` of the module docstring, in reverse topological order (``steadyT``:
    ``steady`` agent by agent, if at hand)."""
    N = run.scenario.N
    K1 = E.shape[0]
    src, dst = run.src, run.dst
    full = ~steady
    fflat = full.reshape(-1)
    fullT = ~(steadyT if steadyT is not None else np.ascontiguousarray(steady.T))
    own = np.ones(N, dtype=np.int64)
    if predictions:
        tb = run.tau_bar
        ae = src > 0
        np.maximum.at(own, src[ae] - 1, tb[ae])
    L = np.where(full, np.maximum(E, np.minimum(own, Hp).astype(np.int32)[None, :]), 0)
    L = L.astype(np.int32)
    by_src = _grouped(src, N)
    for layer in reversed(_parts(layers, by_src, K1)):
        ed = np.concatenate([by_src[int(j)] for j in layer])
        if ed.size == 0:
            continue
        r = dst[ed] - 1
        j = src[ed] - 1
        ks = np.nonzero(fullT[np.unique(r)].any(axis=0))[0]  # steps with full receivers
        if ks.size == 0:
            continue
        st = selection.stamp[np.ix_(ks, ed)]
        sj = np.maximum(st, 0).astype(np.int64)
        # reads of the stored trajectory: a full receiver, a sender that was full at s
        read = full[np.ix_(ks, r)] & (st >= 0) & np.take(fflat, sj * N + j)
        t_loc, c_idx = np.nonzero(read)
        if t_loc.size == 0:
            continue
        t_idx = ks[t_loc]
        s_read = st[t_loc, c_idx].astype(np.int64)
        a = selection.age[t_idx, ed[c_idx]].astype(np.int64)
        top = np.minimum(a + L[t_idx, r[c_idx]].astype(np.int64) - 1, hi[ed[c_idx]])
        # every (s, j) read was a full step (so L_j(s) >= 1 is there to raise); the receivers
        # are in later layers, their L final
        np.maximum.at(L.reshape(-1), s_read * N + j[c_idx], top.astype(np.int32))
    return L
