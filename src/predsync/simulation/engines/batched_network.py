"""The batched engine over a real network: jitter, loss, mismatch, clock offsets, vectorized.

:class:`NetworkPath` is mixed into :class:`predsync.simulation.engines.batched.BatchedEngine`; the
engine takes this path whenever the network is not the paper's (a realization that is not
ideal, design bounds above the delays, clock offsets). Everything that depends on the
network is decided before the run, from the realization alone:

* :func:`predsync.simulation.selection.select` -- per edge and step, the stamp ``s`` of the message
the
  receiver uses and the age ``a`` it reads it at (the receiver of
  :class:`predsync.simulation.nodes.AgentNode`, vectorized);
* :func:`predsync.simulation.engines.schedule.exactness_schedule` -- per agent and step, whether the
  trajectory may be shifted (steady) or must be recomputed (full), and the exact prefix
  ``E_i(k)`` (docs/networks.md#exactness-under-bounded-jitter, made a per-step condition).

Exact method, one step ``k``:

* **steady agents**: the new last entry ``X_i(k + H'_i)`` from one fixed sparse matrix over
  the history of last entries, each in-edge at its fixed lag ``2 + w_j - H'_i - b_e``
  (the ideal lag ``1 + w_j - w_i`` shifted by the clock bias ``b_e``);
* **full agents**: the readings ``P_e(k, m)`` of every in-edge, gathered by one sparse
  product: the message of stamp ``s`` read at entry ``a + m`` is ``Z_j(s, a + m)`` -- a row of
  the trajectory store (slot ``s mod Rz``) if ``j`` recomputed at ``s``, else the row of
  ``X_j(s + a + m)`` in the history; exosystem readings are ``v(s + a + m)`` from a table of
  ``v``; entries beyond the window ``hi_e = tau_bar + w_i`` are the last one propagated by
  ``S^p`` (a fill). Then the recursion in ``h`` as over the ideal network; only the entries
  ``h <= E_i(k)`` (true values) are written to the history, every entry to the store.

The other methods read ``xi_j(s)`` (``propagated``: ``S^a xi_j(s)``) from a ring of past
observer states as long as the oldest message read. The send mode ``shift`` is not
vectorized (the reference engine runs it).
"""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from predsync.simulation.engines.schedule import exactness_schedule
from predsync.simulation.record import NetworkRecord

if TYPE_CHECKING:
    from predsync.scenario.model import Scenario
    from predsync.simulation.prepared import PreparedRun
    from predsync.simulation.realization import Realization
    from predsync.simulation.selection import Selection
    from predsync.theory.analysis import NetworkAnalysis

__all__ = ["NetworkPath"]

Array = np.ndarray


def _ranges(starts: Array, lengths: Array) -> Array:
    """``concatenate([arange(s, s + n) for s, n in zip(starts, lengths)])``, vectorized."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(lengths)
    out = np.ones(total, dtype=np.int64)
    out[0] = starts[0]
    nz = lengths > 0
    s, e = starts[nz], ends[nz]
    out[e[:-1]] = s[1:] - (s[:-1] + lengths[nz][:-1] - 1)
    return np.cumsum(out)


class NetworkPath:
    """Set-up and steps of the batched engine over a real network (module docstring)."""

    # set by the host engine (:class:`predsync.simulation.engines.batched.BatchedEngine`)
    prepared: PreparedRun
    scenario: Scenario
    method: str
    recompute: str
    receive: str
    send: str
    realization: Realization | None
    selection: Selection
    N: int
    q: int
    S: Array
    beta: float
    src: Array
    dst: Array
    a: Array
    c: Array
    tb: Array
    win: Array
    offsets: Array
    general: bool
    overridden: bool
    Hp: Array
    Hmax: int
    freed_at: int | None
    window_bytes_steady: int | None

    analysis: NetworkAnalysis

    if TYPE_CHECKING:

        def _exo_step(self, k: int) -> None: ...

    # -- exact method: static structures ------------------------------------------------
    def _setup_network_exact(self, K: int, predictions: bool = True) -> None:
        N, q = self.N, self.q
        sel = self.selection
        always = self.recompute == "always" or self.overridden
        self.always = always
        sch = exactness_schedule(self.prepared, sel, always, predictions)
        self.selection = sel = sel.step_major()  # the edge-major copies were the schedule's
        steady = sch.steady
        full = ~steady
        self.steady_at, self.full_at, self.E_at, self.L_at = steady, full, sch.E, sch.L
        Hp, Hmax = self.Hp, self.Hmax
        wS = Hp - 1
        self.wS = wS
        c = self.offsets
        S0 = int(max(Hmax, int((c[1:] + Hp - 1).max(initial=0))))
        bias = sel.bias  # clock tracks: the bias of a reading, step by step (else constant)
        if bias is not None:
            ex0 = np.nonzero(self.src == 0)[0]
            if ex0.size:  # steady exosystem reads v(k + b_e + H'_i - 1): the largest b_e
                top = bias[:, ex0].max(axis=0) + Hp[self.dst[ex0] - 1] - 1
                S0 = int(max(S0, int(top.max())))
        self.skew0 = S0
        skew = np.concatenate([[S0], wS])
        self.skew = skew
        W = N + 1
        self.W = W
        col = np.empty(W, dtype=np.int64)
        col[np.argsort(-skew, kind="stable")] = np.arange(W)
        self.col, self.colA = col, col[1:]
        src, dst, tb = self.src, self.dst, self.tb
        win = self.win
        hi = tb + win
        self.hi = hi
        b = sel.offset
        stamp, age = sel.stamp, sel.age
        ae = np.nonzero(src > 0)[0]
        ex = np.nonzero(src == 0)[0]
        # --- sizes from the reads of the run: trajectory slots, history lags, v table ---
        Rz, maxlag = 1, max(Hmax + 1, S0 + 1)
        ks = np.nonzero(full.any(axis=1))[0]  # the steps with full steps (the readers)
        kks = ks[:, None]
        sflat = steady.reshape(-1)
        for c0 in range(0, ae.size, 4096):
            ch = ae[c0 : c0 + 4096]
            st = stamp[np.ix_(ks, ch)]
            read = full[np.ix_(ks, dst[ch] - 1)] & (st >= 0)
            if not read.any():
                continue
            hist = np.take(sflat, np.maximum(st, 0).astype(np.int64) * N + (src[ch] - 1))
            store = read & ~hist
            if store.any():
                Rz = max(Rz, int((kks - st)[store].max()) + 1)
            frm = read & hist
            if frm.any():
                a0 = np.minimum(age[np.ix_(ks, ch)], hi[ch].astype(np.int32))
                lag = kks + 1 - (st + a0 - skew[src[ch]])
                maxlag = max(maxlag, int(lag[frm].max()))
        # steady reads X_j(k + b_e + H'_i - 1) (v(k + c_i + H'_i - 1) for j = 0); with clock
        # tracks b_e changes at a slip or a re-alignment: one segment of steps per bias
        K1 = steady.shape[0]
        if bias is None:
            segments = [(0, K1, b)]
        else:
            starts = np.concatenate([[0], 1 + np.nonzero((bias[1:] != bias[:-1]).any(axis=1))[0]])
            ends = np.append(starts[1:], K1)
            segments = [
                (int(a), int(z), bias[a].astype(np.int64))
                for a, z in zip(starts, ends, strict=True)
            ]
        lags = []
        for a, z, bb in segments:
            lag_e = 2 + skew[src] - Hp[dst - 1] - bb
            on = np.asarray(steady[a:z].any(axis=0))[dst - 1]  # edges into agents steady then
            if on.any():
                lg = lag_e[on]
                assert lg.min() >= 1, "a steady read of a value not yet computed"
                maxlag = max(maxlag, int(lg.max()))
            lags.append((a, np.where(on, lag_e, 1), on))
        R = 1
        while R < max(Hmax + 2, maxlag + 1):
            R *= 2
        self.R, self.mask, self.RW = R, R - 1, R * W
        self.Rz = Rz
        Tv = 1
        if ex.size:
            se = stamp[:, ex].astype(np.int64) + age[:, ex]
            Tv = int(se.max(initial=0)) + Hmax + 2
        offZ = np.concatenate([[0], np.cumsum(Hp)[:-1]])
        Ltot = int(Hp.sum())
        self.offZ, self.Ltot = offZ, Ltot
        nX = 2 * R * W
        self.baseZ = nX
        self.zero_row = nX + Rz * Ltot
        self.Vrow = self.zero_row + 1
        self.buf = np.zeros((self.Vrow + Tv, q))
        V = np.asarray(self.scenario.exosystem.v0, dtype=float).copy()
        for t in range(Tv):
            self.buf[self.Vrow + t] = V
            V = self.S @ V
        self.window_bytes_peak = Rz * Ltot * q * 8
        # the store's layout per slot: entry h of the agents that were full at that step,
        # h-major in the step's order (by decreasing L); row of Z_j(s, h) =
        # slot + T[slot, h - 1] + pos[slot, j]. T's tail turns the same per-pair formula
        # into history rows (stride W), v-table rows (stride 1) and the zero row.
        Hm1 = Hmax + 1
        self.T_ring, self.T_unit, self.T_zero = Rz * Hm1, Rz * Hm1 + Hm1, Rz * Hm1 + 2 * Hm1
        self.T_tab = np.concatenate(
            [
                np.zeros(Rz * Hm1, np.int64),
                W * np.arange(Hm1),
                np.arange(Hm1),
                np.zeros(Hm1, np.int64),
            ]
        )
        self.z_pos = np.zeros((Rz, N), dtype=np.int64)
        last = np.nonzero(full.any(axis=1))[0]
        self.last_full = int(last[-1]) if last.size else -1
        # --- the pairs of the full step: (receiver i, entry m, in-edge), by receiver ---
        # within a receiver by entry m, then exosystem edge first, then edges in file order
        eorder = np.lexsort((np.arange(src.size), src > 0, dst))
        self.m_top = np.minimum(win, Hp[dst - 1] - 1)  # the largest entry m read per edge
        cnt = self.m_top[eorder] + 1
        rep_e = np.repeat(eorder, cnt)
        rep_m = np.arange(rep_e.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        goff = np.concatenate([[0], np.cumsum(Hp)])
        grp = goff[dst[rep_e] - 1] + rep_m
        srt = np.argsort(grp, kind="stable")
        self.P_e, self.P_m = rep_e[srt].astype(np.int32), rep_m[srt].astype(np.int32)
        P_g = grp[srt]
        self.P_w = self.beta * self.a[self.P_e]
        self.gsize = np.bincount(P_g, minlength=int(goff[-1]))
        # first pair of each group (and the number of pairs, after the last group)
        self.gp = np.searchsorted(P_g, np.arange(int(goff[-1]) + 1))
        self.goffA = goff
        self.pred_edges = ae[np.lexsort((dst[ae], src[ae]))]  # (sender, receiver) order
        self.MS_starts = np.array([a for a, _, _ in lags], dtype=np.int64)
        self.MS_list = [] if always else [self._network_steady_matrix(lg, on) for _, lg, on in lags]
        self.MS = self.MS_list[0] if self.MS_list else None
        maxpow = 1
        if age.size:
            maxpow = int(age.max(initial=0)) + Hmax + 2
        self._Spow_T = self._powers_T(maxpow)

    def _powers_T(self, n: int) -> Array:
        """``(S^p)^T``, ``p = 0..n``."""
        q = self.q
        P = np.empty((n + 1, q, q))
        P[0] = np.eye(q)
        for p in range(1, n + 1):
            P[p] = P[p - 1] @ self.S.T
        return P

    def _network_steady_matrix(self, lag_e: Array, on_e: Array) -> sp.csr_matrix:
        """The fixed matrix of the steady step over the ``R`` slices before ``k + 1`` (one
        segment of steps of one clock bias): own term at lag 1, exosystem
        ``v(k + c_i + H'_i - 1)``, in-edges at ``lag_e`` (those of ``on_e``: into agents
        that are steady some time in the segment)."""
        N, R, W, col = self.N, self.R, self.W, self.col
        src, dst = self.src, self.dst
        ri = self.colA - 1
        rows, lags, srcs, vals = [ri], [np.ones(N, np.int64)], [np.arange(1, N + 1)], [self.c]
        on = np.nonzero(on_e)[0]
        rows.append(ri[dst[on] - 1])
        lags.append(lag_e[on])
        srcs.append(src[on])
        vals.append(self.beta * self.a[on])
        lag = np.concatenate(lags)
        assert lag.min(initial=1) >= 1 and lag.max(initial=1) <= R - 1
        colS = (R - lag) * W + col[np.concatenate(srcs)]
        MS = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), colS)), shape=(N, self.RW))
        MS.sort_indices()
        return MS

    # -- exact method: one step ---------------------------------------------------------
    def _network_exact_step(self, k: int, predictions: bool) -> Array | None:
        """Steady and full agents of step ``k``, ``v(k + S0 + 1)``; returns the rows of
        ``self.buf`` holding the predictions sent at ``k`` if asked (else ``None``)."""
        if self.MS is not None and self.steady_at[k].any():
            self._network_steady(k)
        if k <= self.last_full and self.full_at[k].any():
            self._network_full(k)
        rows = self._network_prediction_rows(k) if predictions else None
        self._exo_step(k)
        if k == self.last_full + 1 and not self.always and self.buf.shape[0] > self.baseZ:
            # no full step any more: keep only the history of last entries
            self.buf.resize((self.baseZ, self.q), refcheck=False)
            self.window_bytes_steady = 0
            self.freed_at = k
        return rows

    def _network_steady(self, k: int) -> None:
        buf, W = self.buf, self.W
        base = ((k + 1) & self.mask) * W
        MS = self.MS
        if len(self.MS_list) > 1:  # the segment of k's clock bias
            MS = self.MS_list[int(np.searchsorted(self.MS_starts, k, side="right")) - 1]
        assert MS is not None  # set up unless every step recomputes
        new = (MS @ buf[base : base + self.RW]) @ self.S.T
        on = self.steady_at[k]
        if on.all():  # row r of the product is the agent at position r + 1 of a slice
            buf[base + 1 : base + W] = new
            buf[base + self.RW + 1 : base + self.RW + W] = new
            return
        dest = self.colA[on]
        new = np.take(new, dest - 1, axis=0)
        buf[base + dest] = new
        buf[base + self.RW + dest] = new

    def _edge_rows(self, k: int) -> tuple[Array, Array, Array, Array]:
        """Per edge at ``k``: the row of entry ``m`` is ``cst + T_tab[toff + m]``; entries
        inside the window after the first (``lim``) and the extra power ``S^pow0`` of every
        entry."""
        sel = self.selection
        st = sel.stamp[k].astype(np.int64)
        ag = sel.age[k].astype(np.int64)
        src = self.src
        valid = st >= 0
        big = np.int64(2**40)
        exo = src == 0
        a0 = np.minimum(ag, self.hi)
        pow0 = np.where(exo, 0, ag - a0)
        lim = np.where(exo, big, self.hi - a0)
        j = np.maximum(src - 1, 0)
        sj = np.maximum(st, 0)
        hist = self.steady_at[sj, j]
        hist_row = ((st + a0 - self.skew[src]) & self.mask) * self.W + self.col[src]
        slot = sj % self.Rz
        store_row = self.baseZ + slot * self.Ltot + self.z_pos[slot, j]
        base = np.where(exo, self.Vrow + st + ag, np.where(hist, hist_row, store_row))
        toff = np.where(
            exo, self.T_unit, np.where(hist, self.T_ring, slot * (self.Hmax + 1) + a0 - 1)
        )
        base = np.where(valid, base, self.zero_row)
        toff = np.where(valid, toff, self.T_zero)
        lim = np.where(valid, lim, big)
        pow0 = np.where(valid, pow0, 0)
        return base, toff, lim, pow0

    def _network_full(self, k: int) -> None:
        """Full steps of step ``k``: entries ``h = 1..L_i(k)`` of every full agent's
        trajectory; agents by decreasing ``L_i(k)``, so that those computing entry ``h`` are a
        prefix; their groups ``(i, m)`` agent by agent (one run of the static pairs each)."""
        buf, S_T, mask, W, RW = self.buf, self.S.T, self.mask, self.W, self.RW
        F = np.nonzero(self.full_at[k])[0]
        Lf = self.L_at[k, F].astype(np.int64)
        perm = np.argsort(-Lf, kind="stable")
        ag = F[perm]
        Ls = Lf[perm]
        Lmax = int(Ls[0])
        n_m = np.searchsorted(-Ls, -np.arange(1, Lmax + 1), side="right")  # L > m
        uoff = np.concatenate([[0], np.cumsum(n_m)])
        # the groups (i, m), m < L_i(k), agent by agent: agent p's are rows uo[p] + m of U,
        # and its pairs one run of the static (agent, m)-ordered pairs
        g0 = self.goffA[ag]
        g = _ranges(g0, Ls)
        gs = self.gsize[g]
        p0 = self.gp[g0]
        pidx = _ranges(p0, self.gp[g0 + Ls] - p0)
        uo = np.cumsum(Ls) - Ls
        pe, pm, pw = np.take(self.P_e, pidx), np.take(self.P_m, pidx), np.take(self.P_w, pidx)
        base, toff, lim, pow0 = self._edge_rows(k)
        if (lim >= self.m_top).all() and not pow0.any():  # every entry inside its window
            row = np.take(base, pe) + np.take(self.T_tab, np.take(toff, pe) + pm)
            fill = np.zeros(0, dtype=np.intp)  # no entry to fill
        else:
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
            Z = (cp[:n] * Z[:n] + np.take(U, uo[:n] + (h - 1), axis=0)) @ S_T
            buf[zo + uoff[h - 1] : zo + uoff[h - 1] + n] = Z
        # only true values enter the history of last entries: Z_i(k, h), h <= E_i(k), copied
        # from the store in one go (nothing in the loop above reads the history)
        e = np.minimum(Ek, Ls)
        hh = _ranges(np.ones(ag.size, np.int64), e)
        pp = np.repeat(np.arange(ag.size), e)
        vals = np.take(buf, zo + uoff[hh - 1] + pp, axis=0)
        xr = ((t0[pp] + hh) & mask) * W + cl[pp]
        buf[xr] = vals
        buf[xr + RW] = vals

    def _network_prediction_rows(self, k: int) -> Array:
        """Rows of ``self.buf`` holding ``Xi_{i,r}(k) = Z_i(k, tau_bar_{i,r})``: the store
        for a full agent, else the history (after step ``k``'s writes; read them before
        the buffer shrinks)."""
        pe = self.pred_edges
        i = self.src[pe] - 1
        tb = self.tb[pe]
        slot = k % self.Rz
        store = (
            self.baseZ
            + slot * self.Ltot
            + self.T_tab[slot * (self.Hmax + 1) + tb - 1]
            + self.z_pos[slot, i]
        )
        hist = ((k + tb - self.skew[i + 1]) & self.mask) * self.W + self.col[i + 1]
        full = self.full_at[k, i] if k <= self.last_full else np.zeros(pe.size, dtype=bool)
        return np.where(full, store, hist)

    # -- the other methods --------------------------------------------------------------
    def _setup_plain_network(self) -> None:
        """A ring of past ``[v, xi]`` as long as the oldest message read, and ``S^a``."""
        N, W = self.N, self.N + 1
        self.selection = sel = self.selection.step_major()
        K1 = sel.stamp.shape[0]
        kk = np.arange(K1, dtype=np.int64)[:, None]
        st = sel.stamp
        used = st >= 0
        oldest = int((kk - st)[used].max(initial=0)) if used.any() else 0
        self.Rh = Rh = oldest + 1
        self.zero_h = Rh * W
        self.ME = sp.csr_matrix(
            (self.beta * self.a, (self.dst - 1, np.arange(self.src.size))), shape=(N, self.src.size)
        )
        if self.method == "propagated":
            self._Spow_T = self._powers_T(int(sel.age.max(initial=0)))

    def _plain_step_network(self, k: int, hist: Array, xi: Array) -> Array:
        W, Rh = self.N + 1, self.Rh
        st = self.selection.stamp[k].astype(np.int64)
        rows = np.where(st >= 0, (st % Rh) * W + self.src, self.zero_h)
        msg = hist[rows]
        if self.method == "propagated":
            ag = np.maximum(self.selection.age[k], 0)
            msg = np.einsum("eij,ei->ej", self._Spow_T[ag], msg)
        return (self.c[:, None] * xi + self.ME @ msg) @ self.S.T

    # -- the record ---------------------------------------------------------------------
    def _network_record(self) -> NetworkRecord | None:
        """What every receiver used (ages, fills) for the certificate."""
        if self.method == "delay-free":
            return None
        real = self.realization
        assert real is not None  # drawn by run()
        run = self.prepared
        chans = run.channels
        if not self.general:
            return NetworkRecord(self.receive, self.send, real, None, None, chans, run.offsets)
        sel = self.selection
        fill = None
        if self.method == "exact":  # entries beyond the window: age + need - 1 > tau_bar + w_i
            need = np.minimum(self.Hp[self.dst - 1], self.win + 1)
            top = self.tb + self.win - need + 1
            fill = partial(_fills, sel, top)  # computed when first asked for
        tracks = run.clock_tracks
        return NetworkRecord(
            self.receive, self.send, real, sel.age, fill, chans, run.offsets,
            drifts=run.drifts, clock=tracks,
            sent=None if tracks is None else sel.stamp.astype(np.int64),
        )  # fmt: skip


def _fills(sel, top: Array) -> Array:
    """Where the message used is older than ``top``: the receiver filled entries by ``S``."""
    return (sel.stamp >= 0) & (sel.age > top)
