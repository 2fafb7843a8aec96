"""The network path's vectorized pieces against their first formulations, bit for bit.

:func:`predsync.simulation.selection.select`,
:func:`predsync.simulation.engines.schedule.exactness_schedule` and the batched engine's full step
over a real network were restructured for speed (int32, edge by edge, one run of pairs per agent,
history writes in one go). The formulations they replaced are kept below, verbatim but for their
names, as the references: on random networks, random channels, clock offsets and every receive
policy the new code must give the same integers and the same floating-point numbers, not merely
close ones.
"""

from __future__ import annotations

from dataclasses import replace
from unittest.mock import patch

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.vocabulary import RECEIVE, check_choice
from predsync.scenario.channels import Burst, Channel, Network, clock_offsets, edge_channels
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.scenario.model import Scenario
from predsync.simulation import selection as selection_module
from predsync.simulation.engines import schedule as schedule_module
from predsync.simulation.engines.batched import BatchedEngine
from predsync.simulation.engines.batched_network import _ranges
from predsync.simulation.engines.schedule import (
    _BIG,
    Schedule,
    _grouped,
    _layers,
    _parts,
    exactness_schedule,
)
from predsync.simulation.prepared import prepare
from predsync.simulation.realization import _ELEMENTS, Realization, realize
from predsync.simulation.selection import Selection, select
from predsync.theory.analysis import NetworkAnalysis, scenario_analysis
from predsync.theory.design import design

Array = np.ndarray

SETTINGS = settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@st.composite
def networks(draw):
    """A random DAG with random channels (per-edge keys on some edges) and clock offsets."""
    seed = draw(st.integers(0, 10_000))
    N = draw(st.integers(2, 12))
    sc = random_scenario(
        N=N, depth=draw(st.integers(1, min(4, N))), delay_range=(1, 5), seed=seed, steps=80
    )
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    default = Channel(
        jitter=draw(st.integers(0, 3)),
        loss=draw(st.sampled_from([0.0, 0.1, 0.3])),
        margin=draw(st.integers(0, 2)),
        burst=draw(st.sampled_from([None, Burst(0.1, 0.5)])),
        true_delay=draw(st.sampled_from([None, None, 1, 4])),
    )
    own = draw(st.lists(st.integers(0, 4), min_size=len(sc.edges), max_size=len(sc.edges)))
    edges = tuple(
        replace(e, channel=Channel(jitter=o, loss=0.05 * o)) if o else e
        for e, o in zip(sc.edges, own, strict=True)
    )
    sc = replace(sc, edges=edges, network=Network(seed=draw(st.integers(0, 99)), defaults=default))
    if draw(st.booleans()):
        offs = np.random.default_rng(seed).integers(-2, 3, N)
        sc = replace(
            sc,
            agents=tuple(
                replace(a, clock_offset=int(c)) for a, c in zip(sc.agents, offs, strict=True)
            ),
        )
    return sc


@SETTINGS
@given(networks(), st.sampled_from(RECEIVE))
def test_select_is_its_first_formulation(sc, receive):
    real = realize(sc)
    new, old = select(sc, real, receive), old_select(sc, real, receive)
    with patch.object(selection_module, "_ELEMENTS", 4 * 81 * 3):  # chunks of 3 edges
        small = select(sc, real, receive)
    assert np.array_equal(small.stamp, new.stamp) and np.array_equal(small.age, new.age)
    assert np.array_equal(new.stamp, old.stamp) and np.array_equal(new.age, old.age)
    assert np.array_equal(new.offset, old.offset)
    assert np.array_equal(new.stamp_by_edge, old.stamp.T)
    assert np.array_equal(new.age_by_edge, old.age.T)


@SETTINGS
@given(networks(), st.sampled_from(RECEIVE), st.booleans(), st.booleans())
def test_the_schedule_is_its_first_formulation(sc, receive, always, predictions):
    sel = select(sc, realize(sc), receive)
    an = scenario_analysis(sc)
    new = exactness_schedule(prepare(sc, analysis=an), sel, always, predictions)
    old = old_exactness_schedule(sc, old_select(sc, realize(sc), receive), an, always, predictions)
    with patch.object(schedule_module, "_PART", 2 * 81):  # layers cut into parts of 2 edges
        parts = exactness_schedule(prepare(sc, analysis=an), sel, always, predictions)
    for f in ("E", "steady", "Hp", "L"):
        assert np.array_equal(getattr(new, f), getattr(old, f)), f
        assert np.array_equal(getattr(parts, f), getattr(old, f)), f
    # the step-major arrays alone (no edge-major copies) give the same schedule
    bare = Selection(sel.receive, sel.stamp, sel.age, sel.offset)
    again = exactness_schedule(prepare(sc, analysis=an), bare, always, predictions)
    assert np.array_equal(again.L, new.L) and np.array_equal(again.steady, new.steady)


class _FirstFullStep(BatchedEngine):
    """The batched engine with the full step as first written."""

    def _network_full(self, k: int) -> None:
        old_network_full(self, k)


@pytest.mark.parametrize("receive", RECEIVE)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_full_step_is_its_first_formulation(receive, seed):
    """Jitter 3, 10 % loss, margin 1: full steps within and beyond the bound, with fills."""
    sc = random_scenario(N=25, depth=4, delay_range=(1, 6), seed=seed, steps=150)
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    sc = replace(sc, network=Network(seed=seed, defaults=Channel(jitter=3, loss=0.1, margin=1)))
    des = design(sc)
    an = scenario_analysis(sc)
    runs = []
    for cls in (BatchedEngine, _FirstFullStep):
        eng = cls(prepare(sc, design=des, analysis=an, receive=receive), "exact", "state")
        runs.append(eng.run())
    a, b = runs
    assert eng.full_at[40:].any()  # full steps after the first exactness (beyond the bound)
    assert np.array_equal(a.e, b.e) and np.array_equal(a.xi, b.xi)
    for e, P in a.predictions.items():
        assert np.array_equal(P, b.predictions[e]), e


# --------------------------------------------------------------------------- the references
# (as first written in predsync.scenario.channels, predsync.simulation.engines.schedule and
# predsync.simulation.engines.batched_network)


def old_count_le(m: Array, K: int) -> Array:
    """Per row of the nondecreasing ``m`` ``(n, K+1)``: ``#{s : m[s] <= k}``, ``k = 0..K``."""
    n = m.shape[0]
    idx = np.minimum(m, K + 1) + (K + 2) * np.arange(n)[:, None]
    hist = np.bincount(idx.ravel(), minlength=n * (K + 2)).reshape(n, K + 2)
    return np.cumsum(hist[:, : K + 1], axis=1)


def old_newest_eligible(eligible_from: Array, K: int) -> Array:
    """``max {s : eligible_from[s] <= k}`` per row and ``k`` (``-1``: none)."""
    m = np.minimum.accumulate(eligible_from[:, ::-1], axis=1)[:, ::-1]
    return (old_count_le(m, K) - 1).astype(np.int32)


def old_select_chunk(
    d: Array, tau: Array, tau_bar: Array, b: Array, c_recv: Array, receive: str
) -> tuple[Array, Array]:
    """Stamp and age ``(n, K+1)`` of one chunk of edges (see :func:`select`)."""
    n, K1 = d.shape
    K = K1 - 1
    big = np.int64(4 * (K + 1) + 4)
    s = np.arange(K1, dtype=np.int64)[None, :]
    arr = np.where(d >= 0, s + d, big)  # arrival step (true time)
    k = s
    if receive == "nominal":
        # the latest arrival (of several in one step, the larger stamp), read as tau old
        best = np.full((n, K1), -1, dtype=np.int64)
        rows = np.broadcast_to(np.arange(n)[:, None], (n, K1))
        ok = arr <= K
        np.maximum.at(best, (rows[ok], arr[ok]), np.broadcast_to(s, (n, K1))[ok])
        last = np.maximum.accumulate(np.where(best >= 0, k, -1), axis=1)
        stamp = np.where(last >= 0, np.take_along_axis(best, np.maximum(last, 0), axis=1), -1)
        age = np.where(stamp >= 0, tau[:, None], -1)
        return stamp.astype(np.int32), age.astype(np.int32)
    bb = b[:, None]
    if receive == "freshest":
        # arrived, and at least tau old by the receiver's clock: (k - s) + b >= tau
        stamp = old_newest_eligible(np.maximum(arr, s + tau[:, None] - bb), K).astype(np.int64)
    else:  # playout: the message stamped tau_bar old; else the nearest newer usable; else older
        t = k + bb - tau_bar[:, None]  # the target's true send step
        tc = np.clip(t, 0, K)
        tgt = (t >= 0) & (t <= K) & (np.take_along_axis(arr, tc, axis=1) <= k)
        spread = (tau_bar - tau)[:, None]
        newer = np.full((n, K1), -1, dtype=np.int64)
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
        older = old_newest_eligible(np.maximum(arr, s + tau_bar[:, None] + 1 - bb), K)
        g = np.where(tgt, t, np.where(newer >= 0, newer, older))
        g[k + c_recv[:, None] < tau_bar[:, None]] = -1  # zeros while k < tau_bar (eq. (22))
        stamp = np.maximum.accumulate(g, axis=1)  # a receiver never goes back to an older one
    age = np.where(stamp >= 0, k - stamp + bb, -1)
    return stamp.astype(np.int32), age.astype(np.int32)


def old_select(
    scenario: Scenario, realization: Realization, receive: str, method: str = "exact"
) -> Selection:
    """:func:`predsync.simulation.selection.select` as first written."""
    check_choice(receive, RECEIVE, "receive")
    E = len(scenario.edges)
    K = realization.steps
    c = clock_offsets(scenario)
    src = np.array([e.source for e in scenario.edges], dtype=np.int64)
    dst = np.array([e.target for e in scenario.edges], dtype=np.int64)
    b = c[dst] - c[src]
    if receive == "nominal":  # since: nominal reads no stamp, no clock biases its readings
        b = np.zeros_like(b)  # (the bias c_i - c_j only kept the batched engine from shifting)
    if method == "delay-free":
        k = np.arange(K + 1, dtype=np.int32)
        stamp = np.repeat(k[:, None], E, axis=1)
        return Selection(receive, stamp, np.zeros_like(stamp), np.zeros(E, np.int64))
    chans = edge_channels(scenario)
    tau = np.array([ch.delay for ch in chans], dtype=np.int64)
    tau_bar = np.array([ch.bound for ch in chans], dtype=np.int64)
    stamp = np.empty((K + 1, E), dtype=np.int32)
    age = np.empty((K + 1, E), dtype=np.int32)
    d = realization.message_delay
    chunk = max(1, _ELEMENTS // (4 * (K + 1)))
    for c0 in range(0, E, chunk):
        sl = slice(c0, min(E, c0 + chunk))
        st, ag = old_select_chunk(
            d[sl].astype(np.int64), tau[sl], tau_bar[sl], b[sl], c[dst[sl]], receive
        )
        stamp[:, sl] = st.T
        age[:, sl] = ag.T
    return Selection(receive, stamp, age, b)


def old_exactness_schedule(
    scenario,
    selection: Selection,
    analysis: NetworkAnalysis | None = None,
    always: bool = False,
    predictions: bool = True,
) -> Schedule:
    """:func:`predsync.simulation.engines.schedule.exactness_schedule` as first written."""
    sc = scenario
    an = analysis or scenario_analysis(sc)
    N = sc.N
    K1 = selection.stamp.shape[0]
    src = np.array([e.source for e in sc.edges], dtype=np.int64)
    dst = np.array([e.target for e in sc.edges], dtype=np.int64)
    chans = edge_channels(sc)
    w = np.array([an.w[v] for v in range(N + 1)], dtype=np.int64)
    tb = np.array([ch.bound for ch in chans], dtype=np.int64)
    hi = tb + w[dst]
    H = np.zeros(N + 1, dtype=np.int64)
    np.maximum.at(H, src, hi)
    Hp = np.maximum(H[1:], 1)
    b = selection.offset.astype(np.int32)
    stamp, age = selection.stamp, selection.age
    kk = np.arange(K1, dtype=np.int32)[:, None]
    E = np.ones((K1, N), dtype=np.int32)
    exact = np.zeros((K1, N), dtype=bool)
    Eflat = E.reshape(-1)
    by_dst = _grouped(dst, N)
    layers = _parts(_layers(an, N), by_dst, K1)
    for layer in layers:
        ed = np.concatenate([by_dst[int(i)] for i in layer])
        st = stamp[:, ed]
        ag = age[:, ed]
        if selection.receive == "nominal":  # ages read as tau: true only when they are
            consistent = (st >= 0) & (st + ag == kk + b[ed])
        else:  # the age is the receiver's clock minus the stamp: consistent by definition
            consistent = st >= 0
        j = src[ed]
        G = np.where(consistent, _BIG, np.int32(0))
        agent = np.nonzero(j > 0)[0]
        if agent.size:
            sa = np.maximum(st[:, agent], 0).astype(np.int64)
            Ej = np.take(Eflat, sa * N + (j[agent] - 1))
            Ga = np.minimum(hi[ed][agent].astype(np.int32), Ej) - ag[:, agent] + 1
            G[:, agent] = np.where(consistent[:, agent], np.maximum(Ga, 0), 0)
        # D_e(k): steps to the next t >= k whose first entry is not true (none: _BIG)
        nb = np.where(G < 1, kk, _BIG)
        nxt = np.minimum.accumulate(nb[::-1], axis=0)[::-1]
        cap = np.minimum(G, nxt - kk)
        # min over the in-edges of each receiver: edges are grouped by receiver
        bounds = np.concatenate([[0], np.cumsum([by_dst[int(i)].size for i in layer])])
        mins = np.minimum.reduceat(cap, bounds[:-1], axis=1)
        cols = dst[ed][bounds[:-1]] - 1
        raw = np.minimum(Hp[cols].astype(np.int32), mins)
        exact[:, cols] = raw >= Hp[cols]  # every entry, and the readings of the last one
        E[:, cols] = np.maximum(1, raw)
    steady = np.zeros((K1, N), dtype=bool)
    if always or K1 < 2:
        return Schedule(
            E, steady, Hp, old_lengths(sc, selection, E, steady, Hp, hi, layers, predictions)
        )
    steady[1:] = exact[1:] & exact[:-1]
    # steady reads X_j(k + b_e + H'_i - 1) must have been written by a step before k:
    # reach_j(t) = max over t' <= t of (t' + E_j(t'))
    reach = np.maximum.accumulate(kk + E, axis=0)
    ae = np.nonzero(src > 0)[0]
    if ae.size:
        slack = reach[:-1] - kk[1:]  # reach_j(k - 1) - k, k = 1..K
        need = (b[ae] + Hp[dst[ae] - 1] - 1).astype(np.int32)
        bad_rows, bad_cols = np.nonzero(np.take(slack, src[ae] - 1, axis=1) < need)
        steady[1 + bad_rows, dst[ae][bad_cols] - 1] = False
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
        ks = np.nonzero(~steady[:, np.unique(recv)].all(axis=1))[0]  # steps with full steps
        if ks.size == 0:
            continue
        st = stamp[ks][:, ed]
        sj = np.maximum(st, 0).astype(np.int64)
        from_hist = ~steady[ks][:, recv] & (st >= 0) & np.take(st0, sj * N + j)
        if not from_hist.any():
            continue
        top = np.minimum(age[ks][:, ed] + (Hp[recv] - 1).astype(np.int32), hi[ed].astype(np.int32))
        bad = from_hist & (np.take(reach_prev[ks], j, axis=1) < st + top)
        rows, cols = np.nonzero(bad)
        steady[st[rows, cols], j[cols]] = False
    return Schedule(
        E, steady, Hp, old_lengths(sc, selection, E, steady, Hp, hi, layers, predictions)
    )


def old_lengths(sc, selection, E, steady, Hp, hi, layers, predictions) -> Array:
    """``L_i(k)`` of the module docstring, in reverse topological order."""
    N = sc.N
    K1 = E.shape[0]
    src = np.array([e.source for e in sc.edges], dtype=np.int64)
    dst = np.array([e.target for e in sc.edges], dtype=np.int64)
    full = ~steady
    fflat = full.reshape(-1)
    own = np.ones(N, dtype=np.int64)
    if predictions:
        tb = np.array([ch.bound for ch in edge_channels(sc)], dtype=np.int64)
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
        ks = np.nonzero(full[:, np.unique(r)].any(axis=1))[0]  # steps with full receivers
        if ks.size == 0:
            continue
        st = selection.stamp[ks][:, ed]
        sj = np.maximum(st, 0).astype(np.int64)
        # reads of the stored trajectory: a full receiver, a sender that was full at s
        read = full[ks][:, r] & (st >= 0) & np.take(fflat, sj * N + j)
        t_loc, c_idx = np.nonzero(read)
        if t_loc.size == 0:
            continue
        t_idx = ks[t_loc]
        s_read = st[t_loc, c_idx].astype(np.int64)
        a = selection.age[t_idx, ed[c_idx]].astype(np.int64)
        top = np.minimum(a + L[t_idx, r[c_idx]].astype(np.int64) - 1, hi[ed[c_idx]])
        cols, local = np.unique(j, return_inverse=True)  # the senders of this layer
        best = np.zeros(K1 * cols.size, dtype=np.int64)
        np.maximum.at(best, s_read * cols.size + local[c_idx], top)
        best = best.reshape(K1, cols.size)
        L[:, cols] = np.where(full[:, cols], np.maximum(L[:, cols], best), 0)
    return L


def old_network_full(self, k: int) -> None:
    """Full steps of step ``k``: entries ``h = 1..L_i(k)`` of every full agent's
    trajectory; groups ``(i, m)`` ordered by ``m``, then by decreasing ``L_i(k)``, so that
    the inputs of entry ``h`` are one block of the product and its agents a prefix."""
    buf, S_T, mask, W, RW = self.buf, self.S.T, self.mask, self.W, self.RW
    F = np.nonzero(self.full_at[k])[0]
    Lf = self.L_at[k, F].astype(np.int64)
    perm = np.argsort(-Lf, kind="stable")
    ag = F[perm]
    Ls = Lf[perm]
    Lmax = int(Ls[0])
    n_m = np.searchsorted(-Ls, -np.arange(1, Lmax + 1), side="right")  # L > m
    uoff = np.concatenate([[0], np.cumsum(n_m)])
    g = self.goffA[ag[_ranges(np.zeros(Lmax, np.int64), n_m)]] + np.repeat(np.arange(Lmax), n_m)
    gs = self.gsize[g]
    pidx = _ranges(self.gp[g], gs)
    pe, pm, pw = np.take(self.P_e, pidx), np.take(self.P_m, pidx), np.take(self.P_w, pidx)
    base, toff, lim, pow0 = self._edge_rows(k)
    mm = np.minimum(pm, np.take(lim, pe))
    row = np.take(base, pe) + np.take(self.T_tab, np.take(toff, pe) + mm)
    powp = np.take(pow0, pe) + (pm - mm)
    fill = np.nonzero(powp > 0)[0]
    if fill.size:
        frows = row[fill]
        row[fill] = self.zero_row
    indptr = np.concatenate([[0], np.cumsum(gs)])
    M = sp.csr_matrix((pw, row, indptr), shape=(g.size, buf.shape[0]))
    U = M @ buf  # beta U_i(k, m) for the active groups
    if fill.size:  # entries beyond the window: the last one propagated by S^p
        vals = np.einsum("pij,pi->pj", self._Spow_T[powp[fill]], buf[frows])
        grp = np.searchsorted(indptr, fill, side="right") - 1
        np.add.at(U, grp, pw[fill][:, None] * vals)
    cp = self.c[ag][:, None]
    Ek = self.E_at[k, ag]
    slot = k % self.Rz
    zo = self.baseZ + slot * self.Ltot  # this step's store: the layout of U
    h0 = slot * (self.Hmax + 1)
    self.T_tab[h0 : h0 + Lmax] = uoff[:Lmax]
    self.z_pos[slot, ag] = np.arange(ag.size)
    t0 = k - self.wS[ag]
    cl = self.colA[ag]
    Z = np.take(buf, (t0 & mask) * W + cl, axis=0)  # xi_i(k)
    for h in range(1, Lmax + 1):
        n = int(n_m[h - 1])
        Z = (cp[:n] * Z[:n] + U[uoff[h - 1] : uoff[h - 1] + n]) @ S_T
        buf[zo + uoff[h - 1] : zo + uoff[h - 1] + n] = Z
        xr = ((t0[:n] + h) & mask) * W + cl[:n]
        true = Ek[:n] >= h  # only true values enter the history of last entries
        if true.all():
            buf[xr] = Z
            buf[xr + RW] = Z
        elif true.any():
            buf[xr[true]] = Z[true]
            buf[xr[true] + RW] = Z[true]
