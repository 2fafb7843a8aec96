"""The peer a control engineer would write instead: the closed loop as ONE discrete-time LTI
system with explicit delay lines, simulated with python-control.

Every delayed signal gets a shift register ``r_1(k+1) = s(k)``, ``r_l(k+1) = r_{l-1}(k)``, so
that ``r_tau(k) = s(k - tau)`` with zero prehistory (eq. (22)); the whole network is then
``z(k+1) = A_aug z(k)`` with outputs ``y(k) = C_aug z(k)`` (``u_1..u_N``, then
``e_1..e_N``). :func:`augmented_system` builds ``A_aug`` and ``C_aug`` from the scenario and
the design only (no node or engine code), for every observer protocol:

* ``delay-free``: ``xi_i(k+1) = S xi_i - beta S sum_j a_{i,j} (xi_i - xi_j(k))`` (node 0:
  ``v``), no registers;
* ``uncompensated`` and ``propagated``: one register line of ``q`` per edge carrying the
  sender's ``xi_j`` (``v``), read ``tau_{j,i}`` steps later as it is (uncompensated) or
  multiplied by ``S^{tau_{j,i}}`` (propagated, Xu et al.);
* ``exact`` (eqs. (17)-(22), docs/theory.md#trajectory): one register line per edge carrying
  the sent *window* ``Xi_{j,i,s}(k) = Z_j(k, tau_{j,i} + s)``, ``s = 0..w_i``, where
  ``Z_j(k, 0) = xi_j(k)``, ``Z_j(k, h) = S (c_j Z_j(k, h-1) + beta U_j(k, h-1))``,
  ``c_j = 1 - beta d_j``, ``U_j(k, s)`` the sum of the windows ``j`` receives at ``k``
  (entries beyond a window count as zeros), and ``xi_j(k+1) = Z_j(k, 1)``; the exosystem's
  line carries ``v`` and the receiver applies ``S^{tau_{0,i} + s}`` (eqs. (17)-(18)).

Plants ``x_i(k+1) = A_i x_i + B_i u_i`` with ``u_i = K_i x_i + K_xi_i xi_i`` (state feedback) or
``K_i xhat_i + K_xi_i xi_i`` and ``xhat_i(k+1) = A_i xhat_i + B_i u_i + L_i (y_i - C_i xhat_i)``
(output feedback). :func:`simulate_peer` hands the dense matrices to ``control.ss`` and
``control.initial_response``; that is what ``predsync bench --peer control`` times
against the exact method.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.theory.design import design
>>> sc = paper_example()
>>> aug = augmented_system(sc, design(sc), "exact", "state")
>>> aug.n_states, aug.dense_bytes() < 50 * 2**20
(474, True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from predsync.core.errors import PredsyncError
from predsync.core.vocabulary import check_controller, check_method
from predsync.scenario.model import Scenario
from predsync.theory.analysis import analyze_network
from predsync.theory.design import Design

__all__ = ["AugmentedSystem", "augmented_system", "simulate_peer"]

Array = np.ndarray


class _Layout:
    """Index bookkeeping of the augmented state: ``slots[key]`` is a slice."""

    def __init__(self) -> None:
        self.n = 0
        self.slots: dict[Any, slice] = {}

    def add(self, key: Any, size: int) -> slice:
        s = slice(self.n, self.n + size)
        self.slots[key] = s
        self.n += size
        return s


class _Triplets:
    """A sparse matrix assembled block by block; blocks at the same place add up."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.r: list[Array] = []
        self.c: list[Array] = []
        self.v: list[Array] = []

    def dense(self, rows: slice, cols: slice, block: Array) -> None:
        block = np.atleast_2d(np.asarray(block, dtype=float))
        rr, cc = np.nonzero(block)
        self.r.append(rr + rows.start)
        self.c.append(cc + cols.start)
        self.v.append(block[rr, cc])

    def sparse(self, rows: slice, block: sp.csr_matrix | sp.coo_matrix) -> None:
        """``block`` (``rows x n``) as the rows ``rows`` (every column)."""
        co = sp.coo_matrix(block)
        self.r.append(co.row + rows.start)
        self.c.append(co.col)
        self.v.append(co.data)

    def csr(self) -> sp.csr_matrix:
        cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0)  # noqa: E731
        return sp.csr_matrix(
            (cat(self.v), (cat(self.r).astype(np.int64), cat(self.c).astype(np.int64))),
            shape=self.shape,
        )


@dataclass(frozen=True, eq=False)
class AugmentedSystem:
    """``z(k+1) = A z(k)``, ``y(k) = C z(k)``: the closed loop with explicit delay lines.

    Attributes
    ----------
    A : (n, n) sparse matrix
    C : (n_y, n) sparse matrix
        Rows ``u_1..u_N`` (``m_i`` each), then ``e_1..e_N`` (``p`` each).
    z0 : (n,) array
        ``v(0)``, ``x_i(0)``, ``xi_i(0)``, ``xhat_i(0)``; registers zero (eq. (22)).
    slots : dict
        ``"v"``, ``("xi", i)``, ``("x", i)``, ``("xhat", i)``, ``("reg", j, i, l)``: slices
        of ``z``.
    m : tuple of int
        Input dimensions ``m_i``.
    p : int
    method, controller : str
    """

    A: sp.csr_matrix
    C: sp.csr_matrix
    z0: Array
    slots: dict
    m: tuple[int, ...]
    p: int
    method: str
    controller: str

    @property
    def n_states(self) -> int:
        """Dimension of the augmented state ``z``."""
        return int(self.A.shape[0])

    @property
    def N(self) -> int:
        """Number of agents."""
        return len(self.m)

    def dense_bytes(self) -> int:
        """Memory of ``A`` and ``C`` as the dense arrays python-control needs."""
        return 8 * self.A.shape[0] * (self.A.shape[1] + self.C.shape[0])

    def statespace(self):
        """``control.ss(A, 0, C, 0, dt=1)`` (dense: python-control has no sparse systems)."""
        import control

        n, ny = self.A.shape[0], self.C.shape[0]
        zb, zd = np.zeros((n, 1)), np.zeros((ny, 1))
        return control.ss(self.A.toarray(), zb, self.C.toarray(), zd, dt=1)


def augmented_system(
    scenario: Scenario, design: Design, method: str, controller: str
) -> AugmentedSystem:
    """The closed loop of ``method`` and ``controller`` as one LTI system (module docstring).

    Raises
    ------
    PredsyncError
        For an unknown method or controller.
    """
    sc, des = scenario, design
    check_method(method)
    check_controller(controller)
    S = np.asarray(sc.exosystem.S, float)
    q, N, beta = sc.q, sc.N, des.beta
    net = analyze_network(sc.delays(), q, N)
    lay = _Layout()
    lay.add("v", q)
    for i in range(1, N + 1):
        lay.add(("xi", i), q)
    for i in range(1, N + 1):
        lay.add(("x", i), sc.agent(i).n)
    if controller == "output":
        for i in range(1, N + 1):
            lay.add(("xhat", i), sc.agent(i).n)
    ins = {i: sc.in_edges(i) for i in range(1, N + 1)}
    width: dict[tuple[int, int], int] = {}
    if method != "delay-free":
        for e in sc.edges:
            key = (e.source, e.target)
            exact_window = method == "exact" and e.source != 0
            width[key] = q * (net.windows[key] + 1) if exact_window else q
            for ell in range(1, e.delay + 1):
                lay.add(("reg", *key, ell), width[key])
    n = lay.n
    sl = lay.slots
    A = _Triplets((n, n))

    def src(j: int) -> slice:
        return sl["v"] if j == 0 else sl[("xi", j)]

    A.dense(sl["v"], sl["v"], S)
    d = des.in_degree
    if method == "exact":
        rows = _exact_rows(sc, des, net, ins, sl, n, S)
        for i in range(1, N + 1):
            A.sparse(sl[("xi", i)], rows[i][1])  # xi_i(k+1) = Z_i(k, 1)
        for e in sc.edges:
            head = sl[("reg", e.source, e.target, 1)]
            if e.source == 0:
                A.dense(head, sl["v"], np.eye(q))
            else:  # the window sent at k: Z_j(k, tau + s), s = 0..w_i
                w = net.windows[(e.source, e.target)]
                A.sparse(head, sp.vstack([rows[e.source][e.delay + s] for s in range(w + 1)]))
    else:
        for i in range(1, N + 1):
            xi = sl[("xi", i)]
            A.dense(xi, xi, (1.0 - beta * d[i - 1]) * S)  # S xi - beta S sum_j a_ij xi
            for e in ins[i]:
                j = e.source
                if method == "delay-free":
                    A.dense(xi, src(j), beta * e.weight * S)
                else:
                    M = (
                        np.eye(q)
                        if method == "uncompensated"
                        else np.linalg.matrix_power(S, e.delay)
                    )
                    A.dense(xi, sl[("reg", j, i, e.delay)], beta * e.weight * S @ M)
        if method != "delay-free":
            for e in sc.edges:
                A.dense(sl[("reg", e.source, e.target, 1)], src(e.source), np.eye(q))
    for e in sc.edges if method != "delay-free" else ():
        w = width[(e.source, e.target)]
        for ell in range(2, e.delay + 1):
            A.dense(
                sl[("reg", e.source, e.target, ell)],
                sl[("reg", e.source, e.target, ell - 1)],
                np.eye(w),
            )
    # plants, controllers and observers (34); u_i = Urow_i z
    C = _Triplets((sum(ag.m for ag in sc.agents) + N * sc.p, n))
    off = 0
    for i in range(1, N + 1):
        ag, ad = sc.agent(i), des.agent(i)
        fb = sl[("x", i)] if controller == "state" else sl[("xhat", i)]
        x, xi = sl[("x", i)], sl[("xi", i)]
        u = slice(off, off + ag.m)
        off += ag.m
        C.dense(u, fb, ad.K)
        C.dense(u, xi, ad.K_xi)
        A.dense(x, x, ag.A)
        A.dense(x, fb, ag.B @ ad.K)
        A.dense(x, xi, ag.B @ ad.K_xi)
        if controller == "output":
            xh = sl[("xhat", i)]
            A.dense(xh, xh, ag.A - ad.L @ ag.C + ag.B @ ad.K)
            A.dense(xh, xi, ag.B @ ad.K_xi)
            A.dense(xh, x, ad.L @ ag.C)
    for i in range(1, N + 1):
        e_i = slice(off, off + sc.p)
        off += sc.p
        C.dense(e_i, sl[("x", i)], sc.agent(i).C)
        C.dense(e_i, sl["v"], sc.reference_map(i))  # e_i = C_i x_i + F_i v
    z0 = np.zeros(n)
    z0[sl["v"]] = sc.exosystem.v0
    for i in range(1, N + 1):
        ag = sc.agent(i)
        if ag.x0 is not None:
            z0[sl[("x", i)]] = ag.x0
        if ag.xi0 is not None:
            z0[sl[("xi", i)]] = ag.xi0
        if controller == "output" and ag.xhat0 is not None:
            z0[sl[("xhat", i)]] = ag.xhat0
    return AugmentedSystem(
        A=A.csr(),
        C=C.csr(),
        z0=z0,
        slots=dict(sl),
        m=tuple(ag.m for ag in sc.agents),
        p=sc.p,
        method=method,
        controller=controller,
    )


def _exact_rows(sc: Scenario, des: Design, net, ins, sl, n: int, S: Array) -> dict[int, list]:
    """``Z_i(k, h)``, ``h = 0..H'_i``, as sparse ``q x n`` row blocks over the augmented state.

    ``Z_i(k, .)`` reads ``xi_i(k)`` and the heads of ``i``'s register lines (the windows
    received at ``k``) only; ``H'_i = max(1, max_r (tau_{i,r} + w_r))``.
    """
    q, beta = sc.q, des.beta
    Ssp = sp.csr_matrix(S)

    def sel(start: int) -> sp.csr_matrix:
        return sp.csr_matrix(
            (np.ones(q), (np.arange(q), np.arange(start, start + q))), shape=(q, n)
        )

    outs: dict[int, list] = {i: [] for i in range(1, sc.N + 1)}
    for e in sc.edges:
        if e.source:
            outs[e.source].append(e)
    H = {
        i: max(1, max((e.delay + net.windows[(i, e.target)] for e in outs[i]), default=0))
        for i in outs
    }
    Spow = [np.eye(q)]
    while len(Spow) <= max(H.values()) + max(e.delay for e in sc.edges) + 1:
        Spow.append(Spow[-1] @ S)
    rows: dict[int, list] = {}
    for i in range(1, sc.N + 1):
        c = 1.0 - beta * des.in_degree[i - 1]
        Z = [sel(sl[("xi", i)].start)]
        for h in range(1, H[i] + 1):
            s = h - 1  # U_i(k, s) from the windows received at k (entries beyond: zero)
            U = None
            for e in ins[i]:
                if s > net.windows[(e.source, i)]:
                    continue
                head = sl[("reg", e.source, i, e.delay)].start
                if e.source == 0:  # Upsilon_{i,s}(k - tau) = S^{tau+s} v(k - tau)
                    term = sp.csr_matrix(Spow[e.delay + s]) @ sel(head)
                else:  # Xi_{j,i,s}(k - tau): entry s of the received window
                    term = sel(head + q * s)
                U = e.weight * term if U is None else U + e.weight * term
            nxt = c * (Ssp @ Z[-1])
            if U is not None:
                nxt = nxt + beta * (Ssp @ U)
            Z.append(sp.csr_matrix(nxt))
        rows[i] = Z
    return rows


def simulate_peer(aug: AugmentedSystem, steps: int) -> dict[str, Any]:
    """Simulate ``aug`` for ``k = 0..steps`` with ``control.initial_response``.

    Returns
    -------
    dict
        ``z`` (steps+1, n) states, ``y`` (steps+1, n_y) outputs, ``v``, ``xi`` (steps+1, N, q),
        ``x`` (list of (steps+1, n_i)), ``u``, ``e`` (steps+1, N, p) in predsync's result
        layout.
    """
    import control

    if steps < 0:
        raise PredsyncError(f"steps: expected an integer >= 0, got {steps}")
    sys_ = aug.statespace()
    T = np.arange(steps + 1)
    resp = control.initial_response(sys_, T=T, X0=aug.z0)
    Z = np.asarray(resp.states).reshape(aug.n_states, -1).T
    Y = np.asarray(resp.outputs).reshape(-1, steps + 1).T
    sl = aug.slots
    N = aug.N
    out: dict[str, Any] = {"z": Z, "y": Y, "v": Z[:, sl["v"]]}
    out["xi"] = np.stack([Z[:, sl[("xi", i)]] for i in range(1, N + 1)], axis=1)
    out["x"] = [Z[:, sl[("x", i)]] for i in range(1, N + 1)]
    if ("xhat", 1) in sl:
        out["xhat"] = [Z[:, sl[("xhat", i)]] for i in range(1, N + 1)]
    u, off = [], 0
    for m in aug.m:
        u.append(Y[:, off : off + m])
        off += m
    out["u"] = u
    out["e"] = Y[:, off:].reshape(steps + 1, aug.N, aug.p)
    return out
