"""Batched engine: numpy arrays over agents and edges (scale), equal to the reference engine.

Same signature and :class:`~predsync.simulation.results.SimulationResult` as
:func:`predsync.simulation.engines.reference.run_reference`; on every scenario it agrees with it to
round-off (tested to ``1e-10`` relative).

How the exact method is organised (docs/theory.md#trajectory, #steady-phase)
----------------------------------------------------
Every agent keeps one prediction trajectory (F2)::

    Z_i(k, 0) = xi_i(k)
    Z_i(k, h) = S (c_i Z_i(k, h-1) + beta U_i(k, h-1)),      h = 1..H'_i,  c_i = 1 - beta d_i
    U_i(k, s) = a_{i,0} Upsilon_{i,s}(k - tau_{0,i}) + sum_j a_{i,j} Xi_{j,i,s}(k - tau_{j,i})

(``S_hat_i = c_i S``, docs/theory.md#lemma-2; ``H'_i = max(1, H_i)``), it sends
``Xi_{i,r,s}(k) = Z_i(k, tau_{i,r} + s)`` (eqs. (20)-(21)), and ``xi_i(k+1) = Z_i(k, 1)``
(eq. (19)). Messages sent before ``k = 0`` are zeros (eq. (22)).

* **Full phase** (``k <= T_i``, or every step with ``recompute="always"``): the whole
  trajectory is recomputed. The inputs ``U`` of all full-phase agents are gathered at once
  from a flat buffer over *(receiver, window index s, in-edge)* pairs and summed with
  ``np.add.reduceat``; the recursion in ``h`` runs over all those agents together (agents
  sorted by trajectory length, so step ``h`` is a prefix). Trajectories are kept for the
  last ``tau_max + 1`` steps (the receivers read ``Z_j(k - tau_{j,i}, .)``).
* **Steady phase** (``k > T_i``, Lemma 1: ``Z_i(k, h) = xi_i(k + h) = Z_i(k-1, h+1)``): the
  trajectory only shifts; the engine keeps, per node, the *history of last entries*
  ``X_i(t) = xi_i(t)`` (``X_0(t) = v(t)``) and computes only the new last entry::

      X_i(k + w_i + 1) = S (c_i X_i(k + w_i)
                            + beta [a_{i,0} v(k + w_i) + sum_j a_{i,j} X_j(k + w_i)])

  (``w_i = H'_i - 1``). The history is a **time-major ring, skewed per node**: slice ``s``
  holds ``Y_v(s) = X_v(s + w_v)`` (node 0: skew ``H_max``) at row
  ``(s & mask) * W + col_v`` and its mirror ``+ R W`` (``W = N + 1``, ``R >= H_max + 2`` a
  power of two, ``col_v`` the node's position in a slice, by decreasing skew). At step
  ``k`` every node has slices up to ``k``; the steady step writes slice ``k + 1`` (one
  contiguous block) and reads each in-edge at the fixed lag ``d_e = 1 + w_j - w_i >=
  tau_{j,i}`` (own term ``1``, exosystem ``1 + H_max - w_i``): one fixed CSR matrix times
  the contiguous view of the ``R`` slices before ``k + 1`` (column ``(R - d_e) W + col_j``),
  the shape of a delay-free step. :meth:`BatchedEngine.ring_lags` lists every lag; all
  reads lie in ``[1, R - 1]`` (checked at set-up). Once every agent is steady (after
  ``T_max``), the trajectory buffer is freed: :meth:`BatchedEngine.memory_report` shows it.

Plants and controllers are padded to ``n_max`` (zero rows and columns add exact zeros) and
stepped with batched matrix products over all agents.

Over a real network (jitter, loss, mismatch, clock offsets, design bounds: docs/networks.md)
the engine takes the path of :mod:`predsync.simulation.engines.batched_network` instead: which
message every receiver uses at every step, and when each agent may shift, are decided from the
realization before the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from typing import Any

import numpy as np
import scipy.sparse as sp

from predsync.core.errors import PredsyncError
from predsync.core.progress import progress as progress_iter
from predsync.core.vocabulary import (
    RECOMPUTE,
    check_choice,
    check_controller,
    check_method,
)
from predsync.simulation.engines.batched_network import NetworkPath
from predsync.simulation.prepared import PreparedRun, reference_only
from predsync.simulation.results import SimulationResult, nonfinite_error, regulated_output
from predsync.theory.certificate import NEVER, Certifier

__all__ = ["BatchedEngine", "run_batched"]

Array = np.ndarray


def _pad_stack(mats: list[Array], rows: int, cols: int) -> Array:
    """``mats`` zero-padded to ``(rows, cols)`` and stacked; equal matrices (by content, not
    by object: a scenario read from a file shares none) are padded once."""
    out = np.zeros((len(mats), rows, cols))
    by_id: dict[int, Array] = {}
    by_content: dict[tuple, Array] = {}
    for i, M in enumerate(mats):
        P = by_id.get(id(M))
        if P is None:
            A = np.atleast_2d(np.asarray(M, dtype=float))
            key = (A.shape, A.tobytes())
            P = by_content.get(key)
            if P is None:
                P = by_content[key] = np.zeros((rows, cols))
                P[: A.shape[0], : A.shape[1]] = A
            by_id[id(M)] = P
        out[i] = P
    return out


def _touched(shape: tuple[int, ...]) -> Array:
    """An array of zeros whose pages are already mapped.

    ``np.zeros``/``np.empty`` map memory lazily, so filling the record arrays step by step
    would take page faults (and, with transparent huge pages, compaction stalls of several
    ms) inside the simulation loop; this moves them before it.
    """
    out = np.empty(shape)
    out.fill(0.0)
    return out


def _bmv(M: Array, x: Array) -> Array:
    """Batched matrix-vector product ``M[a] @ x[a]`` for every agent ``a``."""
    return np.einsum("aij,aj->ai", M, x)


_add = np.add.reduce


def _finite(*arrays: Array) -> bool:
    """Whether every entry of ``arrays`` is finite.

    One sum per array (no temporary): a non-finite entry makes the sum non-finite; only a
    sum that overflowed although every entry is finite needs the exact test.
    """
    total = 0.0
    for a in arrays:
        total += _add(a, None)
    return math.isfinite(total) or all(bool(np.isfinite(a).all()) for a in arrays)


def _bad_agent(*arrays: Array) -> int:
    """Index (0-based) of the first agent (row) with a non-finite entry in any array."""
    bad = np.zeros(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        bad |= ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    return int(np.argmax(bad))


class BatchedEngine(NetworkPath):
    """The whole network as arrays; :meth:`run` produces a :class:`SimulationResult`.

    Parameters
    ----------
    run : PreparedRun
        The scenario resolved once (:func:`predsync.simulation.prepared.prepare`): its design,
        analysis under the design bounds, channels, windows (with overrides the steady-phase
        shortcut is off: predictions need not be exact then), realization, receive policy and
        send mode (``send = "shift"`` is refused: the reference engine runs it).
    method, controller
        As for :func:`run_batched`.
    recompute : {"auto", "always"}
        ``"always"`` recomputes every trajectory in full at every step (the paper).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> eng = BatchedEngine(prepare(paper_example(), 60), "exact", "state")
    >>> res = eng.run()
    >>> res.xi.shape, eng.memory_report()["window_bytes_steady"]
    ((61, 4, 2), 0)
    """

    _V_next: Array  # the exosystem's next slice (exact method)

    def __init__(
        self, run: PreparedRun, method: str, controller: str, recompute: str = "auto"
    ) -> None:
        self.prepared = run
        self.scenario = sc = run.scenario
        self.design = design = run.design
        self.method = check_method(method)
        self.controller = check_controller(controller)
        self.recompute = check_choice(recompute, RECOMPUTE, "recompute")
        self.receive, self.send = run.receive, run.send
        if self.send == "shift" and self.method == "exact":
            raise PredsyncError(
                'send: "shift" (the loss-tolerant shift register) runs in the reference engine '
                "only; use engine='reference' (--engine reference)"
            )
        why = reference_only(run, self.method)
        if why:
            raise PredsyncError(f"{why}; use engine='reference' (--engine reference)")
        self.analysis = run.analysis
        N, q = sc.N, sc.q
        self.N, self.q = N, q
        self.S = np.asarray(sc.exosystem.S, dtype=float)
        self.beta = float(design.beta)
        self.src, self.dst, self.tau, self.a = run.src, run.dst, run.tau, run.weight
        self.tb = run.tau_bar
        self.offsets = run.engine_offsets  # clock tracks: the offsets at the end of the run
        self.general = self.method != "delay-free" and not run.ideal()
        # w_i (Definition 1, F1) and T_i (Lemma 1) of nodes 0..N; -1: not reachable from 0
        self.w_graph, self.T = run.w, run.T
        # per-edge windows: w_i of the receiver (F1), or the overrides
        self.overridden = run.overridden
        self.win = win = run.win
        # H_i = max_r (tau_{i,r} + w_r) over out-edges; H'_i = max(1, H_i) (nodes 0..N)
        H = np.zeros(N + 1, dtype=np.int64)
        np.maximum.at(H, self.src, self.tb + win)  # tau_bar = tau in the ideal network
        self.H = H
        self.Hp = np.maximum(H[1:], 1)  # agents 1..N, index i-1
        self.Hmax = int(self.Hp.max(initial=1))
        self.tau_max = int(self.tau.max(initial=1))
        d = np.zeros(N)
        np.add.at(d, self.dst - 1, self.a)
        self.c = 1.0 - self.beta * d
        self._setup_plants()

    # -- plants ------------------------------------------------------------------------
    def _setup_plants(self) -> None:
        sc, des = self.scenario, self.design
        ags = sc.agents
        self.n_i = np.array([ag.n for ag in ags], dtype=np.int64)
        self.m_i = np.array([ag.m for ag in ags], dtype=np.int64)
        nmax, mmax, p, q = int(self.n_i.max()), int(self.m_i.max()), sc.p, sc.q
        self.nmax, self.mmax, self.p = nmax, mmax, p
        self.Ab = _pad_stack([ag.A for ag in ags], nmax, nmax)
        self.Bb = _pad_stack([ag.B for ag in ags], nmax, mmax)
        self.Cb = _pad_stack([ag.C for ag in ags], p, nmax)
        self.Kb = _pad_stack([ad.K for ad in des.agents], mmax, nmax)
        self.Kxb = _pad_stack([ad.K_xi for ad in des.agents], mmax, q)
        self.Lb = _pad_stack([ad.L for ad in des.agents], nmax, p)
        self.x0 = np.zeros((self.N, nmax))
        self.xi0 = np.zeros((self.N, q))
        self.xh0 = np.zeros((self.N, nmax))
        for i, ag in enumerate(ags):
            if ag.x0 is not None:
                self.x0[i, : ag.n] = np.asarray(ag.x0, dtype=float).reshape(-1)
            if ag.xi0 is not None:
                self.xi0[i] = np.asarray(ag.xi0, dtype=float).reshape(q)
            if ag.xhat0 is not None:
                self.xh0[i, : ag.n] = np.asarray(ag.xhat0, dtype=float).reshape(-1)
        # the plants the agents drive (predsync.simulation.plants): the model unless told
        plants = self.prepared.plants
        self.plants_ideal = plants.ideal
        self.record_applied = plants.changes_input
        self.ua_rec: Array | None = None
        self.umax_b: Array | None = None
        self.w_b: Array | None = None
        self.noise_b: Array | None = None
        if not plants.ideal:
            st = plants.stacked(self.controller, nmax, mmax, p)
            self.Ab_p = self.Ab if st["A"] is None else st["A"]
            self.Bb_p = self.Bb if st["B"] is None else st["B"]
            self.umax_b, self.w_b, self.noise_b = st["u_max"], st["w"], st["noise"]

    # -- exact: static structures ------------------------------------------------------
    def _setup_exact(self, K: int) -> None:
        N, q = self.N, self.q
        always = self.recompute == "always" or self.overridden
        self.always = always
        # full phase of agent i: k <= Tfull_i
        T = self.T[1:].copy()
        T[T < 0] = K + 1  # unreachable: never exact
        self.Tfull = np.full(N, K + 1) if always else T
        R = 1
        while R < self.Hmax + 2:
            R *= 2
        self.R, self.mask = R, R - 1
        W = N + 1
        self.W = W
        Rz = self.tau_max + 1
        self.Rz = Rz
        Hp = self.Hp
        offZ = np.concatenate([[0], np.cumsum(Hp)[:-1]])
        Ltot = int(Hp.sum())
        self.Ltot = Ltot
        # flat buffer (rows of q):
        #   history ring, node-major and mirrored: X_v(t) at v*2R + (t & mask) and + R
        #   trajectories, mirrored ring of 2 Rz slots: Z_j(k', h) at
        #       baseZ + slot*Ltot + offZ_j + h - 1, slot = k' % Rz and k' % Rz + Rz
        #   one zero row (messages sent before k = 0, eq. (22))
        # flat buffer (rows of q):
        #   history ring, TIME-MAJOR, skewed per node and mirrored: slice s holds
        #       Y_v(s) = X_v(s + skew_v) at row (s & mask) * W + col_v, and + R * W
        #   trajectories, mirrored ring of 2 Rz slots: Z_j(k', h) at
        #       baseZ + slot*Ltot + offZ_j + h - 1, slot = k' % Rz and k' % Rz + Rz
        #   one zero row (messages sent before k = 0, eq. (22))
        wS = Hp - 1  # skew of agent i: s of its new last entry (w_i in auto mode)
        self.wS = wS
        self.wmax = int(wS.max(initial=0))
        self.skew0 = self.Hmax
        skew = np.concatenate([[self.Hmax], wS])  # node 0: v(t) is known up to k + Hmax
        self.skew = skew
        # position of node v inside a slice: by decreasing skew (node 0 first), so that
        # the rows read at one time t (controller, predictions) come in contiguous runs
        col = np.empty(W, dtype=np.int64)
        col[np.argsort(-skew, kind="stable")] = np.arange(W)
        self.col = col
        self.colA = col[1:]
        self.RW = R * W
        nX = 2 * R * W
        self.baseZ = nX
        self.zero_row = nX + 2 * Rz * Ltot
        self.buf = np.zeros((self.zero_row + 1, q))
        self.window_bytes_peak = 2 * Rz * Ltot * q * 8
        idt = np.int64 if self.zero_row >= 2**31 - 1 else np.int32
        self.idt = idt
        # --- pairs (receiver in full-phase order, source edge, s): one CSR row per (i, s) ---
        ordF = np.argsort(-self.Tfull, kind="stable")  # full-phase agents are a prefix
        self.ordF = ordF
        self.TfullF = self.Tfull[ordF]
        posF = np.empty(N, dtype=np.int64)
        posF[ordF] = np.arange(N)
        agent_e = self.src > 0
        a0 = np.zeros(N)
        w0 = np.full(N, -1)
        t0 = np.zeros(N, dtype=np.int64)
        ex = np.nonzero(~agent_e)[0]
        a0[self.dst[ex] - 1] = self.a[ex]
        w0[self.dst[ex] - 1] = self.win[ex]
        t0[self.dst[ex] - 1] = self.tau[ex]
        HpF = Hp[ordF]
        goff = np.concatenate([[0], np.cumsum(HpF)])
        self.goffF = goff  # first group (i, s = 0) of the receiver at position p
        G = int(goff[-1])
        g_recv = np.repeat(np.arange(N), HpF)
        g_s = np.arange(G) - goff[g_recv]
        gi = ordF[g_recv]  # agent index (0-based) of every group
        ae = agent_e.nonzero()[0]
        e_pos = posF[self.dst[ae] - 1]
        e_cnt = np.minimum(self.win[ae], Hp[self.dst[ae] - 1] - 1) + 1  # s = 0..min(win, Hp-1)
        rep_e = np.repeat(ae, e_cnt)
        rep_s = np.arange(rep_e.size) - np.repeat(np.cumsum(e_cnt) - e_cnt, e_cnt)
        rep_g = goff[np.repeat(e_pos, e_cnt)] + rep_s
        ex_w = np.where(g_s <= w0[gi], a0[gi], 0.0)  # exo pair of every group (maybe weight 0)
        P_g = np.concatenate([np.arange(G), rep_g])
        P_s = np.concatenate([g_s, rep_s])
        P_j = np.concatenate([np.zeros(G, dtype=np.int64), self.src[rep_e]])
        P_tau = np.concatenate([t0[gi], self.tau[rep_e]])
        P_a = np.concatenate([ex_w, self.a[rep_e]])
        is_exo = np.concatenate([np.ones(G, bool), np.zeros(rep_e.size, bool)])
        srt = np.argsort(P_g, kind="stable")
        P_g, P_s, P_j, P_tau, P_a, is_exo = (
            arr[srt] for arr in (P_g, P_s, P_j, P_tau, P_a, is_exo)
        )
        self.indptr: Array = np.searchsorted(P_g, np.arange(G + 1)).astype(idt)
        jz = np.maximum(P_j - 1, 0)
        # read Z_j(k - tau, tau + s) while the sender was in its full phase, else X_j(k + s)
        z_until = np.where(is_exo, -(10**9), self.Tfull[jz] + P_tau)
        self.P = {
            "a": P_a * self.beta,
            "zst": (self.baseZ + (Rz - P_tau) * Ltot + offZ[jz] + P_tau + P_s - 1).astype(idt),
            # X_j(k + s) is slice k + s - skew_j: lag 1 + skew_j - s from slice k + 1
            "xst": ((R - 1 - skew[P_j] + P_s) * W + col[P_j]).astype(idt),
            "z_until": np.minimum(z_until, 2**30).astype(idt),
            "t_exo": np.where(is_exo, P_tau, 0).astype(idt),
        }
        self.offZ = offZ
        self.ordS = np.argsort(self.Tfull, kind="stable")  # steady agents (Tfull < k): prefix
        self.TfullS = self.Tfull[self.ordS]
        # predictions: Xi_{i,r}(k) = X_i(k + tau_{i,r}) after step k
        self.pred_edges = self._pred_edge_order()
        self.MS = None if always else self._steady_matrix(a0, w0)
        self._check_ring()

    def _steady_matrix(self, a0: Array, w0: Array) -> sp.csr_matrix:
        """The fixed matrix of the steady phase over the ``R`` slices before ``k + 1``.

        Parameters
        ----------
        a0, w0 : ndarray
            Weight and window of the exosystem edge into every agent (0 and -1 if none).
        """
        N, R, W, wS, col = self.N, self.R, self.W, self.wS, self.col
        ae = np.nonzero(self.src > 0)[0]
        # Y_i(k+1) = S (c_i Y_i(k) + beta [a_i0 Y_0(k + w_i - Hmax)
        #                                  + sum_j a_ij Y_j(k + w_i - w_j)]):
        # lag d = 1 (own), 1 + Hmax - w_i (exosystem), 1 + w_j - w_i >= tau_ji (edges);
        # column (R - d) * W + col_j of the view starting at slice k + 1. Row r of MS is
        # the agent at position r + 1 of a slice, so the new entries are one block.
        ri = self.colA - 1
        de = self.dst[ae] - 1
        rows = [ri, ri, ri[de]]
        lags = [np.ones(N, np.int64), 1 + self.Hmax - wS, 1 + wS[self.src[ae] - 1] - wS[de]]
        srcs = [np.arange(1, N + 1), np.zeros(N, np.int64), self.src[ae]]
        vals = [
            self.c.copy(),
            self.beta * a0 * (wS <= w0),
            self.beta * self.a[ae] * (wS[de] <= self.win[ae]),
        ]
        lag = np.concatenate(lags)
        colS = (R - lag) * W + col[np.concatenate(srcs)]
        MS = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), colS)), shape=(N, self.RW))
        MS.eliminate_zeros()  # agents without an exosystem edge
        MS.sort_indices()
        return MS

    def hist_row(self, v: Array | int, t: Array | int) -> Array:
        """Row of the history ring holding ``X_v(t)`` (``v(t)`` for ``v = 0``); mirror: ``+ R W``.

        ``X_v(t)`` is ``Y_v(s)``, ``s = t - skew_v``, in slice ``s & mask``.
        """
        v = np.asarray(v)
        return ((np.asarray(t) - self.skew[v]) & self.mask) * self.W + self.col[v]

    def ring_lags(self) -> dict[str, Array]:
        """Lags (slices back from slice ``k + 1``) of every read of the history ring.

        Returns
        -------
        dict
            ``steady`` (one per nonzero of the steady-phase matrix), ``full`` (one per
            (receiver, s, in-edge) pair of the full phase, its history-ring reading),
            ``controller`` (``xi_i(k)``, ``v(k)``), ``predictions`` (``X_i(k + tau)``,
            read after step ``k``'s writes, so ``0`` is allowed) and ``full_writes``
            (``Z_i(k, h) = X_i(k + h)``, ``h = 1..H'_i``). Reads must lie in
            ``[1, R - 1]``: the slot of slice ``k + 1`` is being written, slices older than
            ``k + 1 - R`` are overwritten.
        """
        R, W = self.R, self.W
        pe = self.pred_edges
        return {
            "steady": np.zeros(0, np.int64) if self.MS is None else R - self.MS.indices // W,
            "full": R - self.P["xst"].astype(np.int64) // W,
            "controller": 1 + self.skew,
            "predictions": 1 + self.skew[self.src[pe]] - self.tau[pe],
            "full_writes": np.concatenate([1 + self.wS - self.Hp, self.wS]),
        }

    def _check_ring(self) -> None:
        """Assert that every read of the history ring stays inside it (see :meth:`ring_lags`)."""
        lags = self.ring_lags()
        R = self.R
        for key in ("steady", "full", "controller"):
            lg = lags[key]
            assert lg.size == 0 or (lg.min() >= 1 and lg.max() <= R - 1), key
        for key in ("predictions", "full_writes"):
            lg = lags[key]
            assert lg.size == 0 or (lg.min() >= 0 and lg.max() <= R - 1), key

    def _full_step(self, k: int, nF: int) -> None:
        """Full recomputation of the trajectories of the first ``nF`` agents of ``ordF``."""
        buf, S_T, mask, W, RW = self.buf, self.S.T, self.mask, self.W, self.RW
        G = int(self.goffF[nF])
        nnz = int(self.indptr[G])
        P = self.P
        zk, xk = (k % self.Rz) * self.Ltot, ((k + 1) & mask) * W
        row = np.where(P["z_until"][:nnz] >= k, P["zst"][:nnz] + zk, P["xst"][:nnz] + xk)
        np.putmask(row, P["t_exo"][:nnz] > k, self.zero_row)
        M = sp.csr_matrix((P["a"][:nnz], row, self.indptr[: G + 1]), shape=(G, buf.shape[0]))
        U = M @ buf  # beta * U_i(k, s) for the (i, s) of the first nF receivers
        agF = self.ordF[:nF]
        HpF = self.Hp[agF]
        perm = np.argsort(-HpF, kind="stable")
        Hs = HpF[perm]
        ag = agF[perm]
        uo = self.goffF[:nF][perm]
        cp = self.c[ag][:, None]
        slot = k % self.Rz
        zo = self.baseZ + slot * self.Ltot + self.offZ[ag]
        zmir = self.Rz * self.Ltot
        # Z_i(k, h) = X_i(k + h): slice k + h - w_i
        t0 = k - self.wS[ag]
        cl = self.colA[ag]
        Z = np.take(buf, (t0 & mask) * W + cl, axis=0)  # xi_i(k)
        negH = -Hs
        for h in range(1, int(Hs[0]) + 1):
            n = int(np.searchsorted(negH, -h, side="right"))
            Z = (cp[:n] * Z[:n] + np.take(U, uo[:n] + (h - 1), axis=0)) @ S_T
            zr = zo[:n] + (h - 1)
            buf[zr] = Z
            buf[zr + zmir] = Z
            xrh = ((t0[:n] + h) & mask) * W + cl[:n]
            buf[xrh] = Z
            buf[xrh + RW] = Z

    def _steady_step(self, k: int, nS: int) -> None:
        """New last entries ``X_i(k + w_i + 1)`` (slice ``k + 1``), first ``nS`` of ``ordS``."""
        buf, W = self.buf, self.W
        base = ((k + 1) & self.mask) * W
        assert self.MS is not None  # set up unless every step recomputes
        new = (self.MS @ buf[base : base + self.RW]) @ self.S.T
        if nS < self.N:
            dest = self.colA[self.ordS[:nS]]
            new = np.take(new, dest - 1, axis=0)
            buf[base + dest] = new
            buf[base + self.RW + dest] = new
        else:
            buf[base + 1 : base + W] = new
            buf[base + self.RW + 1 : base + self.RW + W] = new

    def _ring_v_xi(self, k: int) -> tuple[Array, Array]:
        """``v(k)`` and ``xi_i(k)`` (all agents) from the history ring (exact method)."""
        buf, mask, W = self.buf, self.mask, self.W
        v = buf[((k - self.skew0) & mask) * W + int(self.col[0])].copy()
        # xi_i(k): slice k - w_i; np.take: a gather of rows, much faster than fancy indexing
        xi = np.take(buf, ((k - self.wS) & mask) * W + self.colA, axis=0)
        return v, xi

    def _exo_step(self, k: int) -> None:
        """Write ``v(k + skew_0 + 1)`` (slice ``k + 1`` of node 0) and its mirror."""
        r0 = ((k + 1) & self.mask) * self.W + int(self.col[0])
        self.buf[r0] = self._V_next
        self.buf[r0 + self.RW] = self._V_next
        self._V_next = self.S @ self._V_next

    def _record_arrays(self, rows: int, record: Iterable[str] | None = None) -> tuple:
        """Record arrays ``(v, xi, x, y, u, xhat)`` of :meth:`_plant_step` for ``rows`` steps.

        Pages touched up front (:func:`_touched`); ``xhat`` is ``None`` under state feedback.
        A variable not in ``record`` (default: everything) gets one row, which
        :meth:`_plant_step` overwrites every step (it writes row ``k % rows``).
        """
        N = self.N
        rec = None if record is None else set(record)
        obs = rows if rec is None or "observers" in rec else 1
        st = rows if rec is None or "states" in rec else 1
        xh = _touched((st, N, self.nmax)) if self.controller == "output" else None
        return (
            _touched((rows, self.q)),
            _touched((obs, N, self.q)),
            _touched((st, N, self.nmax)),
            _touched((rows, N, self.p)),
            _touched((st, N, self.mmax)),
            xh,
        )

    def _plant_step(
        self, k: int, v: Array, xi: Array, x: Array, xh: Array, rec: tuple
    ) -> tuple[Array, Array]:
        """Record time ``k`` in ``rec`` and step plants and controllers; returns ``x, xh``.

        ``u_i = K_i x_i + K_xi,i xi_i`` (Theorem 1, ``controller="state"``) or, with the
        Luenberger observer ``xhat_i`` (eq. (34)), ``u_i = K_i xhat_i + K_xi,i xi_i``
        (Theorem 2); ``x_i(k+1) = A_i x_i + B_i u_i``. ``rec`` holds the record arrays
        ``(v, xi, x, y, u, xhat)`` (``xhat`` ``None`` under state feedback).
        """
        v_rec, xi_rec, x_rec, y_rec, u_rec, xh_rec = rec
        v_rec[k] = v
        xi_rec[k % xi_rec.shape[0]] = xi
        ks = k % x_rec.shape[0]
        x_rec[ks] = x
        y = _bmv(self.Cb, x)
        y_rec[k] = y
        if not self.plants_ideal:
            return self._real_plant_step(k, ks, x, y, xi, xh, u_rec, xh_rec)
        if self.controller == "state":
            u = _bmv(self.Kb, x) + _bmv(self.Kxb, xi)
        else:
            xh_rec[ks] = xh
            u = _bmv(self.Kb, xh) + _bmv(self.Kxb, xi)
            xh = _bmv(self.Ab, xh) + _bmv(self.Bb, u) + _bmv(self.Lb, y - _bmv(self.Cb, xh))
        u_rec[ks] = u
        return _bmv(self.Ab, x) + _bmv(self.Bb, u), xh

    def _real_plant_step(
        self, k: int, ks: int, x: Array, y: Array, xi: Array, xh: Array, u_rec: Array,
        xh_rec: Array | None,
    ) -> tuple[Array, Array]:  # fmt: skip
        """:meth:`_plant_step` with the plants of :mod:`predsync.simulation.plants`: measured
        with noise, driven by ``sat(u) + w(k)``, their own ``A_p``, ``B_p``."""
        noise = None if self.noise_b is None else self.noise_b[k]
        if self.controller == "state":
            meas = x if noise is None else x + noise
            u = _bmv(self.Kb, meas) + _bmv(self.Kxb, xi)
        else:
            assert xh_rec is not None
            xh_rec[ks] = xh
            meas = y if noise is None else y + noise
            u = _bmv(self.Kb, xh) + _bmv(self.Kxb, xi)
            xh = _bmv(self.Ab, xh) + _bmv(self.Bb, u) + _bmv(self.Lb, meas - _bmv(self.Cb, xh))
        u_rec[ks] = u
        ua = u if self.umax_b is None else np.clip(u, -self.umax_b, self.umax_b)
        if self.w_b is not None:
            ua = ua + self.w_b[k]
        if self.ua_rec is not None:
            self.ua_rec[ks] = ua
        return _bmv(self.Ab_p, x) + _bmv(self.Bb_p, ua), xh

    # -- the run -----------------------------------------------------------------------
    def run(
        self,
        *,
        record_predictions: bool = True,
        progress: bool = False,
        record: Iterable[str] | None = None,
        certify: bool = False,
    ) -> SimulationResult:
        """Simulate the prepared run's ``K`` steps (states at ``k = 0..K``).

        ``record`` (default everything): any of ``outputs`` (always), ``states``,
        ``observers``, ``predictions`` (:func:`predsync.simulation.resources.record_set`).
        ``certify`` (``exact``, predictions not recorded): test the predictions during the run
        (:class:`predsync.theory.certificate.Certifier`, a ring of ``max tau_bar + 1`` steps) into
        ``result.exact_from``, so that the certificate needs no prediction history. A state that
        leaves float64's range stops the run with :class:`~predsync.core.errors.NonFiniteError`
        naming the step and the agent. ``self.step_times[k]`` is the wall time
        (``perf_counter``) at the end of step ``k``.
        """
        from predsync.simulation.resources import record_set

        K = self.prepared.steps
        kept = record_set(record)
        if not record_predictions:
            kept = kept - {"predictions"}
        sc = self.scenario
        N, q = self.N, self.q
        rec = self._record_arrays(K + 1, kept)
        v_rec, xi_rec, x_rec, y_rec, u_rec, xh_rec = rec
        self.ua_rec = np.empty_like(u_rec) if self.record_applied else None
        exact = self.method == "exact"
        record_pred = "predictions" in kept and exact
        want_pred = exact and (record_pred or certify)
        cert: Certifier | None = None
        output = self.controller == "output"
        self.step_times = np.empty(K + 1)
        x = self.x0.copy()
        xh = self.xh0.copy()
        v = np.asarray(sc.exosystem.v0, dtype=float).copy()
        self.realization = self.prepared.realization
        net = self.general
        #: seconds of the set-up over a real network: ``select``, ``schedule``
        self.network_seconds: dict[str, float] = {}
        if net:  # which message every receiver uses: from the realization alone
            t_sel = time.perf_counter()
            self.selection = self.prepared.selection(self.method)
            self.network_seconds["select"] = time.perf_counter() - t_sel
        self.freed_at = None
        self.window_bytes_steady = None
        freed_at = None

        if exact:
            if net:
                t_sch = time.perf_counter()
                self._setup_network_exact(K, want_pred)
                self.network_seconds["schedule"] = time.perf_counter() - t_sch
            else:
                self._setup_exact(K)
            if want_pred and not record_pred:
                cert = self._certifier(net)
            buf, mask, W, RW = self.buf, self.mask, self.W, self.RW
            # v(t), t = 0..skew_0: slices t - skew_0 (node 0's skew), and the mirror
            V = v.copy()
            for t in range(self.skew0 + 1):
                r0 = int(self.hist_row(0, t))
                buf[r0] = V
                buf[r0 + RW] = V
                V = self.S @ V
            self._V_next = V  # v(skew_0 + 1)
            nodesA = np.arange(1, N + 1)
            rA = self.hist_row(nodesA, 0)  # xi_i(0): slice -w_i
            buf[rA] = self.xi0
            buf[rA + RW] = self.xi0
            pe = self.pred_edges
            n_pred = pe.size
            preds = _touched((K + 1, n_pred, q)) if record_pred else None
            # Xi_{i,r}(k) = X_i(k + tau_{i,r}): slice k + tau - w_i (col, offset from k)
            p_off = self.tau[pe] - self.skew[self.src[pe]]
            p_col = self.col[self.src[pe]]
            if not net:
                negTF, TS = -self.TfullF, self.TfullS
        else:
            delays = np.zeros_like(self.tau) if self.method == "delay-free" else self.tau
            if net:
                self._setup_plain_network()
            else:
                self._setup_plain(delays)
            Rh = self.Rh
            hist = np.zeros((Rh * (N + 1) + 1, q))  # ring of [v, xi_1..xi_N]; last row: zeros
            hist[0] = v
            hist[1 : N + 1] = self.xi0
            xi = self.xi0.copy()
            preds = None

        it = progress_iter(range(K + 1), K + 1, f"{sc.name} {self.method} batched", progress)
        # overflow is detected by _check_state and named in one line: no RuntimeWarnings
        with np.errstate(over="ignore", invalid="ignore"):
            for k in it:
                # --- record time k, controller, plant ---
                if exact:
                    v, xi = self._ring_v_xi(k)
                self._check_state(k, v, xi, x, xh if output else None)
                x, xh = self._plant_step(k, v, xi, x, xh, rec)
                # --- observers ---
                if exact and net:
                    rows = self._network_exact_step(k, want_pred)
                    if rows is not None:
                        P_rows = rows
                    buf = self.buf
                elif exact:
                    nF = int(np.searchsorted(negTF, -k, side="right"))  # Tfull >= k
                    nS = int(np.searchsorted(TS, k, side="left"))  # Tfull < k
                    if nS:
                        self._steady_step(k, nS)
                    if nF:
                        self._full_step(k, nF)
                    elif freed_at is None and not self.always:
                        # every agent is steady: no full step reads a trajectory any more,
                        # keep only the history of last entries (docs/theory.md#steady-phase)
                        # (in place: the history ring is the buffer's prefix and no view of
                        # the buffer outlives a step, so shrinking with realloc is safe and
                        # costs ~1 ms, where a copy of the ring costs ~0.4 s at N = 10,000)
                        del buf
                        self.buf.resize((self.baseZ, q), refcheck=False)
                        buf = self.buf
                        self.window_bytes_steady = 0
                        freed_at = k
                    if want_pred:  # rows of agents' entries: _exo_step writes node 0's
                        P_rows = ((k + p_off) & mask) * W + p_col
                    self._exo_step(k)
                else:
                    if net:
                        xi = self._plain_step_network(k, hist, xi)
                    else:
                        xi = self._plain_step(k, hist, xi, v)
                    v = self.S @ v
                    slot = ((k + 1) % Rh) * (N + 1)
                    hist[slot] = v
                    hist[slot + 1 : slot + N + 1] = xi
                if preds is not None:
                    np.take(buf, P_rows, axis=0, out=preds[k])
                elif cert is not None:
                    cert.step_rows(k, xi, buf, P_rows)
                self.step_times[k] = time.perf_counter()
        if exact and not net:
            self.freed_at = freed_at
        if exact and self.window_bytes_steady is None:
            self.window_bytes_steady = 0 if self.freed_at is not None else self.window_bytes_peak
        e_rec = regulated_output(sc, y_rec, v_rec)  # e_i = C_i x_i + F_i v
        obs, states = "observers" in kept, "states" in kept
        xs = [x_rec[:, i, : self.n_i[i]] for i in range(N)] if states else None
        us = [u_rec[:, i, : self.m_i[i]] for i in range(N)] if states else None
        xhs = None
        if xh_rec is not None and states:
            xhs = [xh_rec[:, i, : self.n_i[i]] for i in range(N)]
        uas = None
        if self.ua_rec is not None and states:
            uas = [self.ua_rec[:, i, : self.m_i[i]] for i in range(N)]
        predictions: dict[tuple[int, int], Array] = {}
        if preds is not None:
            for n, e in enumerate(self.pred_edges):
                predictions[(int(self.src[e]), int(self.dst[e]))] = preds[:, n]
        return SimulationResult(
            scenario=sc,
            design=self.design,
            analysis=self.analysis,
            method=self.method,
            controller=self.controller,
            steps=K,
            v=v_rec,
            xi=xi_rec if obs else None,
            x=xs,
            xhat=xhs,
            u=us,
            u_applied=uas,
            plants=None if self.plants_ideal else self.prepared.plants,
            y=y_rec,
            e=e_rec,
            predictions=predictions,
            engine="batched",
            recorded=kept if record_pred else kept - {"predictions"},
            xi_final=None if obs else xi_rec[0].copy(),
            network=self._network_record(),
            exact_from=None if cert is None else self._exact_from(cert),
        )

    def _certifier(self, network: bool) -> Certifier:
        """A :class:`~predsync.theory.certificate.Certifier` of the agent edges (``pred_edges``
        order), horizons ``tau_bar`` as :meth:`SimulationResult.exactness` reads them.

        Over the ideal network a sender ``i`` steady at ``k > Tfull_i`` sends the history
        entry ``X_i(k + tau)`` itself (module docstring), which stays unchanged until
        ``xi_i(k + tau)`` is read from it: those predictions are not stored
        (``stored_after``). Over a real network every prediction is compared.
        """
        pe = self.pred_edges
        horizon = self.tb[pe]
        after = None if network else self.Tfull[self.src[pe] - 1]
        return Certifier(horizon, self.src[pe], self.q, stored_after=after)

    def _pred_edge_order(self) -> Array:
        """Agent edges by (sender, receiver): the order of the recorded predictions."""
        ae = np.nonzero(self.src > 0)[0]
        return ae[np.lexsort((self.dst[ae], self.src[ae]))]

    def _exact_from(self, cert: Certifier) -> dict[tuple[int, int], int | None]:
        """``{(i, r): k0 or None}`` of a :class:`~predsync.theory.certificate.Certifier`'s
        result."""
        pe = self.pred_edges
        return {
            (int(self.src[e]), int(self.dst[e])): (None if k0 == NEVER else int(k0))
            for e, k0 in zip(pe, cert.result(), strict=True)
        }

    def _check_state(self, k: int, v: Array, xi: Array, x: Array, xh: Array | None) -> None:
        """Raise :func:`~predsync.simulation.results.nonfinite_error` if ``v(k)``, ``x(k)``,
        ``xi(k)`` or ``xhat(k)`` is not finite (sums: one cheap pass; the search runs on
        failure only)."""
        if _finite(v, x, xi) if xh is None else _finite(v, x, xi, xh):
            return
        if not np.isfinite(v).all():
            raise nonfinite_error(k, None, "v", self.method)
        bad = [(a, name) for a, name in ((x, "x"), (xi, "xi"), (xh, "xhat")) if a is not None]
        agent = _bad_agent(*(a for a, _ in bad))
        name = next(n for a, n in bad if not np.isfinite(a[agent]).all())
        raise nonfinite_error(k, agent + 1, name, self.method)

    # -- delay-free, uncompensated, propagated -----------------------------------------
    def _setup_plain(self, delays: Array) -> None:
        N, W = self.N, self.N + 1
        self.Rh = Rh = int(delays.max(initial=0)) + 1
        self.zero_h = Rh * W
        rows = np.concatenate([np.arange(N), self.dst - 1])
        self.edge_tau = delays
        self.edge_col = self.src
        ne = self.src.size
        if self.method == "delay-free":
            # one sparse product over [v, xi_1..xi_N] (the floor)
            cols = np.concatenate([np.arange(1, N + 1), self.src])
            vals = np.concatenate([self.c, self.beta * self.a])
            self.MD = sp.csr_matrix((vals, (rows, cols)), shape=(N, W))
        else:
            self.ME = sp.csr_matrix(
                (self.beta * self.a, (self.dst - 1, np.arange(ne))), shape=(N, ne)
            )
            self.tau_groups = {
                int(t): (np.nonzero(delays == t)[0], np.linalg.matrix_power(self.S, int(t)).T)
                for t in np.unique(delays)
            }

    def _plain_step(self, k: int, hist: Array, xi: Array, v: Array) -> Array:
        W, Rh = self.N + 1, self.Rh
        if self.method == "delay-free":
            base = (k % Rh) * W
            return (self.MD @ hist[base : base + W]) @ self.S.T
        ts = k - self.edge_tau
        rows = np.where(ts >= 0, (ts % Rh) * W + self.edge_col, self.zero_h)
        msg = hist[rows]
        if self.method == "propagated":
            for idx, PT in self.tau_groups.values():
                msg[idx] = msg[idx] @ PT
        return (self.c[:, None] * xi + self.ME @ msg) @ self.S.T

    # -- memory ------------------------------------------------------------------------
    def memory_report(self) -> dict[str, Any]:
        """What the exact method holds (docs/theory.md#steady-phase), after :meth:`run`.

        Returns
        -------
        dict
            ``history_slots`` (ring length of last entries ``X_i(t)`` per agent),
            ``history_bytes``, ``window_bytes_peak`` (trajectories ``Z_i(k, .)`` kept for
            ``tau_max + 1`` steps during the full phase), ``window_bytes_steady`` (what is
            still held in the steady phase: 0 with ``recompute="auto"`` once every agent
            is steady), ``freed_at`` (step at which the trajectories were dropped),
            ``trajectory_entries`` (``sum_i H'_i``).
        """
        if not hasattr(self, "R"):
            return {"method": self.method, "history_slots": None}
        return {
            "method": self.method,
            "recompute": "always" if self.always else "auto",
            "history_slots": self.R,
            "history_bytes": 2 * self.R * self.W * self.q * 8,
            "window_bytes_peak": self.window_bytes_peak,
            "window_bytes_steady": self.window_bytes_steady,
            "freed_at": self.freed_at,
            "trajectory_entries": self.Ltot,
            "buffer_rows_now": int(self.buf.shape[0]),
        }


def run_batched(
    run: PreparedRun,
    method: str,
    controller: str | None = None,
    *,
    record_predictions: bool = True,
    progress: bool = False,
    recompute: str = "auto",
    record: Iterable[str] | None = None,
) -> SimulationResult:
    """Simulate the prepared run with arrays over agents; same result as the reference engine.

    Parameters
    ----------
    run : PreparedRun
        The scenario resolved once (:func:`predsync.simulation.prepared.prepare`).
    method : str
        ``exact`` (eqs. (17)-(22)), ``delay-free``, ``uncompensated`` or ``propagated``.
    controller : str or None
        ``state`` (Theorem 1) or ``output`` (Theorem 2); ``None``: the scenario's.
    record_predictions : bool
        Record ``Xi_{i,r}(k)`` on agent edges (``exact`` only).
    progress : bool
        Progress on stderr after two seconds (:func:`predsync.core.progress.progress`).
    recompute : {"auto", "always"}
        ``auto``: shift in the steady phase ``k > T_i`` (docs/theory.md#steady-phase); ``always``:
        recompute every trajectory in full at every step.
    record : iterable of str, optional
        What to record (:func:`predsync.simulation.resources.record_set`; default everything).

    Returns
    -------
    SimulationResult

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> run = prepare(paper_example(), 50)
    >>> a = run_batched(run, "exact", "state")
    >>> b = run_batched(run, "exact", "state", recompute="always")
    >>> bool(np.allclose(a.xi, b.xi, rtol=0, atol=1e-12))
    True
    """
    if controller is None:
        controller = run.scenario.protocol.controller
    eng = BatchedEngine(run, method, controller, recompute)
    return eng.run(record_predictions=record_predictions, progress=progress, record=record)
