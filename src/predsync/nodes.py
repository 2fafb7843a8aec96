"""Per-node algorithms with local data only (the paper's Remark on the information structure).

Two classes, the ones a user would deploy on a real vehicle:

* :class:`ExosystemNode` -- the leader ``v(k+1) = S v(k)`` (eq. (2)); each step it sends
  every out-neighbour ``i`` a message (for ``exact``: the window
  ``Upsilon_{i,s}(k) = S^{tau_{0,i}+s} v(k)``, ``s = 0..w_i``, eqs. (17)-(18)).
* :class:`AgentNode` -- agent ``i``: distributed observer, predictors, controller.

An agent knows only its own ``A_i, B_i, C_i``, gains ``K_i, K_xi_i, L_i``, the exosystem
matrix ``S``, the coupling gain ``beta``, its in-edge weights ``a_{i,j}`` and delays
``tau_{j,i}``, its out-edge delays ``tau_{i,r}`` and the receivers' window sizes ``w_r``,
and the messages it has received. It never reads another node's state.

Timing of one step ``k`` (strictly causal)::

    outbox_0          = exo.step(k)                       # uses v(k), then v <- v(k+1)
    u_i(k), outbox_i  = agent_i.step(k, inbox_i, meas_i)  # uses xi_i(k), inbox, x_i(k) or y_i(k)
                                                          # then xi_i <- xi_i(k+1), xhat_i <- ...

``inbox_i`` maps a source node ``j`` to the message that arrives at ``k`` (sent at
``k - tau_{j,i}``), or to ``None`` before the first arrival: zero prehistory, eq. (22).

Messages (``q`` = exosystem dimension):

============== ===================================== ==========================
method         message on edge ``(j, i)`` sent at k  shape
============== ===================================== ==========================
exact          ``{Xi_{j,i,s}(k)}_{s=0..w_i}``        ``(w_i + 1, q)``
               (``j = 0``: ``{Upsilon_{i,s}(k)}``)
delay-free     ``xi_j(k)`` (``j = 0``: ``v(k)``)     ``(q,)``, delivered at ``k``
uncompensated  ``xi_j(k)`` (``j = 0``: ``v(k)``)     ``(q,)``
propagated     ``xi_j(k)`` (``j = 0``: ``v(k)``)     ``(q,)``; the receiver applies
                                                     ``S^{tau_{j,i}}``
============== ===================================== ==========================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from predsync.errors import PredsyncError
from predsync.vocabulary import check_controller, check_method

__all__ = ["InEdge", "OutEdge", "ExosystemNode", "AgentNode"]

Array = np.ndarray


@dataclass(frozen=True)
class InEdge:
    """What agent ``i`` knows of an in-edge ``(j, i)``: weight ``a_{i,j}``, delay ``tau_{j,i}``."""

    weight: float
    delay: int


@dataclass(frozen=True)
class OutEdge:
    """What a node knows of an out-edge ``(i, r)``: delay ``tau_{i,r}`` and window ``w_r``.

    The message on the edge is the window ``{Xi_{i,r,s}}_{s=0..window}`` (``exact``).
    """

    delay: int
    window: int = 0


class ExosystemNode:
    """The leader node 0: ``v(k+1) = S v(k)`` (eq. (2)) and its predictors (17)-(18).

    Parameters
    ----------
    S : (q, q) array
    v0 : (q,) array
        ``v(0)``.
    out_edges : mapping ``{i: OutEdge(delay=tau_{0,i}, window=w_i)}``
    method : str
        One of :data:`predsync.vocabulary.METHODS`.

    Notes
    -----
    ``step(k) -> outbox`` sends, for ``exact``, the window
    ``Upsilon_{i,s}(k) = S^{tau_{0,i}+s} v(k)``, ``s = 0..w_i`` (eqs. (17)-(18)), as a
    ``(w_i + 1, q)`` array to each agent ``i``; for the other methods it sends ``v(k)``.
    The state then advances to ``v(k+1)``. :attr:`v` is the current state.

    Examples
    --------
    >>> exo = ExosystemNode(np.array([[0.0, 1.0], [-1.0, 0.0]]), np.array([1.0, 0.0]),
    ...                     {1: OutEdge(delay=1, window=2)})
    >>> exo.step(0)[1]   # Upsilon_{1,s}(0) = S^{1+s} v(0), s = 0, 1, 2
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
        q = self.S.shape[0]
        # stacked powers S^{tau+s}, s = 0..w, per receiver: Upsilon window = P @ v
        self._powers: dict[int, Array] = {}
        if self.method == "exact":
            for i, oe in self.out_edges.items():
                P = np.empty((oe.window + 1, q, q))
                P[0] = np.linalg.matrix_power(self.S, oe.delay)
                for s in range(1, oe.window + 1):
                    P[s] = self.S @ P[s - 1]
                self._powers[i] = P

    def step(self, k: int) -> dict[int, Array]:
        """Send the messages of time ``k`` and advance ``v(k) -> v(k+1)``."""
        if self.method == "exact":
            outbox = {i: P @ self.v for i, P in self._powers.items()}
        else:
            outbox = {i: self.v.copy() for i in self.out_edges}
        self.v = self.S @ self.v
        return outbox


class AgentNode:
    """Agent ``i``: distributed observer (19), predictors (20)-(21), controller; local data only.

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
    in_edges : mapping ``{j: InEdge(weight=a_{i,j}, delay=tau_{j,i})}``
        ``j = 0`` is the exosystem.
    out_edges : mapping ``{r: OutEdge(delay=tau_{i,r}, window=w_r)}``
    method : str
        One of :data:`predsync.vocabulary.METHODS`.
    controller : str
        ``"state"`` or ``"output"``.
    L : array, optional
        Observer gain (``controller="output"``), ``A - L C`` Schur.
    xi0, xhat0 : arrays, optional
        Initial observer states (default zeros).

    Notes
    -----
    ``exact`` keeps one prediction trajectory (docs/theory.md#trajectory)::

        Z(k, 0) = xi_i(k)
        Z(k, h) = S_hat Z(k, h-1) + g(k, h-1),                h = 1..H_i
        g(k, s) = beta S [a_{i,0} Upsilon_{i,s}(k - tau_{0,i})
                          + sum_j a_{i,j} Xi_{j,i,s}(k - tau_{j,i})]

    with ``S_hat = S - beta sum_j a_{i,j} S`` and ``H_i = max_r (tau_{i,r} + w_r)``, and
    sends ``Xi_{i,r,s}(k) = Z(k, tau_{i,r} + s)``, ``s = 0..w_r``: the closed form (20) is
    ``Z(k, tau_{i,r})`` and the recursion (21) is the step ``h -> h+1``. The observer (19)
    is ``xi_i(k+1) = Z(k, 1)``. Missing messages (``None``, eq. (22)) and window entries
    beyond the received window count as zeros.

    ``delay-free``, ``uncompensated`` and ``propagated`` run
    ``xi_i(k+1) = S xi_i + beta S sum_j a_{i,j} (m_j - xi_i)`` with ``m_j`` the message
    (``propagated``: ``S^{tau_{j,i}}`` times the message), ``m_j = 0`` before the first arrival.

    ``step(k, inbox, measurement) -> (u, outbox)``: ``measurement`` is ``x_i(k)`` for state
    feedback and ``y_i(k)`` for output feedback.

    Examples
    --------
    A scalar agent that tracks ``v(k) = 1`` through a one-step delayed leader:

    >>> ag = AgentNode(A=[[0.5]], B=[[1.0]], C=[[1.0]], K=[[0.0]], K_xi=[[0.5]], S=[[1.0]],
    ...                beta=0.5, in_edges={0: InEdge(1.0, 1)}, out_edges={})
    >>> u, out = ag.step(0, {0: None}, np.array([0.0]))   # nothing arrived yet
    >>> u, ag.xi
    (array([0.]), array([0.]))
    >>> u, out = ag.step(1, {0: np.array([[1.0]])}, np.array([0.0]))
    >>> ag.xi   # xi(2) = S_hat xi(1) + beta S Upsilon_{1,0}(0) = 0.5
    array([0.5])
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
        q, n = self.S.shape[0], self.A.shape[0]
        if self.controller == "output":
            if L is None:
                raise PredsyncError("L: output feedback needs an observer gain L")
            self.L = np.atleast_2d(np.asarray(L, dtype=float))
        else:
            self.L = None if L is None else np.atleast_2d(np.asarray(L, dtype=float))
        self.xi = np.zeros(q) if xi0 is None else np.array(xi0, dtype=float).reshape(q)
        self.xhat = None
        if self.controller == "output":
            self.xhat = np.zeros(n) if xhat0 is None else np.array(xhat0, dtype=float).reshape(n)
        d = sum(e.weight for e in self.in_edges.values())
        #: S_hat_i = S - beta sum_j a_{i,j} S
        self.S_hat = self.S - self.beta * d * self.S
        #: H_i = max_r (tau_{i,r} + w_r): length of the prediction trajectory
        #: (docs/theory.md#trajectory)
        self.H = max((oe.delay + oe.window for oe in self.out_edges.values()), default=0)
        self._bS = self.beta * self.S
        self._Spow = {j: np.linalg.matrix_power(self.S, e.delay) for j, e in self.in_edges.items()}
        #: the prediction trajectory Z(k, 0..H) of the last step (exact only)
        self.Z: Array | None = None
        #: the messages sent at the last step
        self.last_outbox: dict[int, Array] = {}

    # -- observers ---------------------------------------------------------------------
    def _forcing(self, inbox: Mapping[int, Array | None], length: int) -> Array:
        """``g(k, s)``, ``s = 0..length-1``, from the received windows (zeros if missing)."""
        q = self.S.shape[0]
        acc = np.zeros((max(length, 1), q))
        for j, e in self.in_edges.items():
            msg = inbox.get(j)
            if msg is None:
                continue
            msg = np.asarray(msg, dtype=float).reshape(-1, q)
            m = min(msg.shape[0], acc.shape[0])
            acc[:m] += e.weight * msg[:m]
        return acc @ self._bS.T

    def _observer_exact(self, inbox: Mapping[int, Array | None]) -> tuple[Array, dict]:
        g = self._forcing(inbox, self.H)
        Z = np.empty((self.H + 1, self.xi.shape[0]))
        Z[0] = self.xi
        for h in range(1, self.H + 1):
            Z[h] = self.S_hat @ Z[h - 1] + g[h - 1]
        self.Z = Z
        outbox = {
            r: Z[oe.delay : oe.delay + oe.window + 1].copy() for r, oe in self.out_edges.items()
        }
        xi_next = Z[1] if self.H >= 1 else self.S_hat @ self.xi + g[0]
        return xi_next, outbox

    def _observer_plain(self, inbox: Mapping[int, Array | None]) -> tuple[Array, dict]:
        acc = np.zeros_like(self.xi)
        for j, e in self.in_edges.items():
            msg = inbox.get(j)
            if msg is None:
                continue
            m = np.asarray(msg, dtype=float).reshape(-1)
            if self.method == "propagated":
                m = self._Spow[j] @ m
            acc += e.weight * m
        xi_next = self.S_hat @ self.xi + self._bS @ acc
        outbox = {r: self.xi.copy() for r in self.out_edges}
        return xi_next, outbox

    # -- one step ----------------------------------------------------------------------
    def step(
        self, k: int, inbox: Mapping[int, Array | None], measurement: Array
    ) -> tuple[Array, dict[int, Array]]:
        """One step at time ``k``: returns ``u_i(k)`` and the messages sent at ``k``.

        Parameters
        ----------
        k : int
            Time step (for the record; the algorithm is time-invariant).
        inbox : mapping ``{j: message or None}``
            Messages arriving at ``k`` from in-neighbours (``None``: nothing yet, eq. (22)).
        measurement : array
            ``x_i(k)`` (state feedback) or ``y_i(k) = C_i x_i(k)`` (output feedback).

        Returns
        -------
        u : (m,) array
            ``u_i(k)``.
        outbox : dict ``{r: message}``
            Messages sent at ``k`` on the out-edges.
        """
        meas = np.asarray(measurement, dtype=float).reshape(-1)
        if self.method == "exact":
            xi_next, outbox = self._observer_exact(inbox)
        else:
            xi_next, outbox = self._observer_plain(inbox)
        if self.controller == "state":
            u = self.K @ meas + self.K_xi @ self.xi
        else:
            u = self.K @ self.xhat + self.K_xi @ self.xi
            # xhat(k+1) = A xhat + B u + L (y - C xhat)  (Theorem 2's observer)
            self.xhat = self.A @ self.xhat + self.B @ u + self.L @ (meas - self.C @ self.xhat)
        self.xi = xi_next
        self.last_outbox = outbox
        return u, outbox
