"""Assumption checks and gain design (Assumptions 1-3, Lemma 2, Theorems 1-2).

Signs follow the paper's equations (docs/theory.md#conventions):

* state feedback ``u_i = K_i x_i + K_xi_i xi_i`` with ``A_i + B_i K_i`` Schur;
* output feedback observer ``xhat(k+1) = A xhat + B u + L (y - C xhat)``, which
  converges when ``A_i - L_i C_i`` is Schur;
* feedforward ``K_xi_i = U_i - K_i X_i`` with ``(X_i, U_i)`` solving the regulator
  equations (4): ``X S = A X + B U``, ``0 = C X + F``;
* coupling gain ``beta`` with ``rho(S) rho(I - beta (H + D_0)) < 1`` (eq. (30)).
  ``I - beta (H + D_0)`` is triangular in topological order with diagonal
  ``1 - beta d_i`` (``d_i`` the weighted in-degree, docs/theory.md#lemma-2), so the
  condition is ``rho(S) max_i |1 - beta d_i| < 1``, best at ``2 / (d_min + d_max)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from predsync.errors import DesignError
from predsync.model import Agent, Scenario

__all__ = [
    "is_stabilizable",
    "is_detectable",
    "RegulatorSolution",
    "solve_regulator",
    "feedback_gain",
    "observer_gain",
    "weighted_in_degrees",
    "coupling_rho",
    "beta_range",
    "choose_beta",
    "AgentDesign",
    "Design",
    "design",
]

#: eigenvalues with modulus >= 1 - SCHUR_TOL count as not strictly inside the unit disk
SCHUR_TOL = 1e-9


def spectral_radius(M: np.ndarray) -> float:
    """``rho(M)``, 0 for an empty matrix."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def _pbh_rank_ok(A: np.ndarray, M: np.ndarray, side: str) -> bool:
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - SCHUR_TOL:
            continue
        blk = A - lam * np.eye(n)
        test = np.hstack([blk, M]) if side == "right" else np.vstack([blk, M])
        if np.linalg.matrix_rank(test, tol=1e-9 * max(1.0, np.linalg.norm(test))) < n:
            return False
    return True


def is_stabilizable(A, B) -> bool:
    """PBH test: ``rank [A - lambda I, B] = n`` for every ``|lambda| >= 1`` (Assumption 2).

    Examples
    --------
    >>> is_stabilizable([[2.0, 0.0], [0.0, 0.5]], [[1.0], [0.0]])
    True
    >>> is_stabilizable([[2.0, 0.0], [0.0, 0.5]], [[0.0], [1.0]])
    False
    """
    return _pbh_rank_ok(np.asarray(A, float), np.asarray(B, float), "right")


def is_detectable(C, A) -> bool:
    """PBH test: ``rank [A - lambda I; C] = n`` for every ``|lambda| >= 1`` (Assumption 2).

    Examples
    --------
    >>> is_detectable([[1.0, 0.0]], [[2.0, 0.0], [0.0, 0.5]])
    True
    >>> is_detectable([[0.0, 1.0]], [[2.0, 0.0], [0.0, 0.5]])
    False
    """
    return _pbh_rank_ok(np.asarray(A, float), np.asarray(C, float), "below")


@dataclass(frozen=True, eq=False)
class RegulatorSolution:
    """Solution ``(X, U)`` of the regulator equations (4) and its residual."""

    X: np.ndarray
    U: np.ndarray
    residual: float
    unique: bool


def solve_regulator(A, B, C, S, F, *, where: str = "agent", require_unique: bool = True):
    """Solve ``X S = A X + B U``, ``0 = C X + F`` (Assumption 3, eq. (4)).

    Vectorised as one linear system in ``(vec X, vec U)`` with Kronecker products,
    solved in the least-squares sense; the residual of both equations is checked.

    Raises
    ------
    DesignError
        If there is no solution (residual above tolerance) or, with
        ``require_unique``, if the solution is not unique.

    Examples
    --------
    >>> sol = solve_regulator([[0.5]], [[1.0]], [[1.0]], [[1.0]], [[-1.0]])
    >>> sol.X, sol.U
    (array([[1.]]), array([[0.5]]))
    """
    A, B, C, S, F = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, S, F))
    n, m, q, p = A.shape[0], B.shape[1], S.shape[0], C.shape[0]
    In, Iq = np.eye(n), np.eye(q)
    # column-major vec: vec(X S) = (S^T kron I) vec X, vec(A X) = (I kron A) vec X
    top = np.hstack([np.kron(S.T, In) - np.kron(Iq, A), -np.kron(Iq, B)])
    bot = np.hstack([np.kron(Iq, C), np.zeros((p * q, m * q))])
    M = np.vstack([top, bot])
    rhs = np.concatenate([np.zeros(n * q), -F.reshape(-1, order="F")])
    sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    X = sol[: n * q].reshape((n, q), order="F")
    U = sol[n * q :].reshape((m, q), order="F")
    res = max(
        float(np.max(np.abs(X @ S - A @ X - B @ U), initial=0.0)),
        float(np.max(np.abs(C @ X + F), initial=0.0)),
    )
    scale = 1.0 + max(np.abs(F).max(initial=0.0), np.abs(S).max(initial=0.0))
    if res > 1e-8 * scale * (1.0 + np.abs(sol).max(initial=0.0)):
        raise DesignError(
            f"{where}: the regulator equations X S = A X + B U, 0 = C X + F have no "
            f"solution (least-squares residual {res:.3g}; Assumption 3 fails)"
        )
    rank = np.linalg.matrix_rank(M)
    unique = rank == M.shape[1]
    if require_unique and not unique:
        raise DesignError(
            f"{where}: the regulator equations have infinitely many solutions "
            f"(rank {rank} < {M.shape[1]} unknowns); give K_xi-relevant data that "
            "make (X, U) unique"
        )
    return RegulatorSolution(X=X, U=U, residual=res, unique=unique)


def feedback_gain(A, B, *, Q=None, R=None, method: str = "lqr", poles=None) -> np.ndarray:
    """A gain ``K`` with ``A + B K`` Schur (paper's sign: ``u = K x``).

    ``method="lqr"``: discrete LQR, ``K = -dlqr(A, B, Q, R)`` (``Q = I``, ``R = I`` by
    default). ``method="place"``: pole placement at ``poles`` (default: spread on
    ``[0.1, 0.5]``), ``K = -place(A, B, poles)``.

    Examples
    --------
    >>> A = [[1.0, 1.0], [0.0, 1.0]]; B = [[0.0], [1.0]]
    >>> K = feedback_gain(A, B)
    >>> bool(spectral_radius(np.add(A, np.dot(B, K))) < 1)
    True
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    n, m = A.shape[0], B.shape[1]
    if method == "lqr":
        Q = np.eye(n) if Q is None else np.asarray(Q, float) * (np.eye(n) if np.ndim(Q) == 0 else 1)
        R = np.eye(m) if R is None else np.asarray(R, float) * (np.eye(m) if np.ndim(R) == 0 else 1)
        K, _, _ = control.dlqr(A, B, Q, R)
        return -np.asarray(K)
    if method == "place":
        if poles is None:
            poles = np.linspace(0.1, 0.5, n)
        return -np.asarray(control.place(A, B, poles))
    raise DesignError(f"protocol.gain_method: expected 'lqr' or 'place', got {method!r}")


def observer_gain(C, A, *, Q=None, R=None, method: str = "lqr", poles=None) -> np.ndarray:
    """A gain ``L`` with ``A - L C`` Schur, by the dual design of :func:`feedback_gain`.

    Examples
    --------
    >>> A = [[1.0, 1.0], [0.0, 1.0]]; C = [[1.0, 0.0]]
    >>> L = observer_gain(C, A)
    >>> bool(spectral_radius(np.subtract(A, np.dot(L, C))) < 1)
    True
    """
    A = np.atleast_2d(np.asarray(A, float))
    C = np.atleast_2d(np.asarray(C, float))
    Kd = feedback_gain(A.T, C.T, Q=Q, R=R, method=method, poles=poles)  # A^T + C^T Kd Schur
    return -Kd.T  # A - L C = (A^T + C^T Kd)^T


def weighted_in_degrees(scenario: Scenario) -> np.ndarray:
    """``d_i = sum_j a_{i,j}`` for ``i = 1..N`` (node 0 included among the ``j``)."""
    d = np.zeros(scenario.N)
    for e in scenario.edges:
        d[e.target - 1] += e.weight
    return d


def coupling_rho(d: np.ndarray, beta: float) -> float:
    """``rho(I - beta (H + D_0)) = max_i |1 - beta d_i|`` (docs/theory.md#lemma-2)."""
    return float(np.max(np.abs(1.0 - beta * np.asarray(d)))) if len(d) else 0.0


def beta_range(d: np.ndarray, rho_S: float) -> tuple[float, float] | None:
    """Open interval of ``beta`` with ``rho_S max_i |1 - beta d_i| < 1``, or ``None``.

    Examples
    --------
    >>> beta_range(np.array([1.0, 2.0, 1.0, 3.0]), 1.0)
    (0.0, 0.6666666666666666)
    """
    d = np.asarray(d, dtype=float)
    if rho_S == 0:
        return (-np.inf, np.inf)
    lo = float(np.max((1.0 - 1.0 / rho_S) / d))
    hi = float(np.min((1.0 + 1.0 / rho_S) / d))
    return (lo, hi) if lo < hi else None


def choose_beta(d: np.ndarray) -> float:
    """``beta = 2 / (d_min + d_max)``, minimising ``max_i |1 - beta d_i|`` (docs/theory.md#lemma-2).

    Examples
    --------
    >>> choose_beta(np.array([1.0, 2.0, 1.0, 3.0]))
    0.5
    """
    return 2.0 / (float(np.min(d)) + float(np.max(d)))


@dataclass(frozen=True, eq=False)
class AgentDesign:
    """Design of one agent: regulator solution, gains and their checks."""

    X: np.ndarray
    U: np.ndarray
    K: np.ndarray
    K_xi: np.ndarray
    L: np.ndarray
    regulator_residual: float
    rho_closed_loop: float  # rho(A + B K)
    rho_observer: float  # rho(A - L C)
    K_given: bool
    L_given: bool


@dataclass(frozen=True, eq=False)
class Design:
    """Everything the nodes need beyond the scenario: per-agent gains and ``beta``.

    Attributes
    ----------
    agents : tuple of AgentDesign
        ``agents[i-1]`` for agent ``i``.
    beta : float
    beta_given : bool
    rho_S : float
        ``rho(S)``.
    rho_coupling : float
        ``rho(I - beta (H + D_0))``.
    rho : float
        ``rho_S * rho_coupling`` (must be < 1, Lemma 2).
    beta_range : tuple or None
        Admissible open interval of ``beta``.
    in_degree : ndarray
        Weighted in-degrees ``d_i``.
    """

    agents: tuple[AgentDesign, ...]
    beta: float
    beta_given: bool
    rho_S: float
    rho_coupling: float
    rho: float
    beta_range: tuple[float, float] | None
    in_degree: np.ndarray

    def agent(self, i: int) -> AgentDesign:
        """Design of agent ``i`` (1-based)."""
        return self.agents[i - 1]


def _design_agent(i: int, ag: Agent, scenario: Scenario) -> AgentDesign:
    where = f"agents[{i}]"
    S, F = scenario.exosystem.S, scenario.exosystem.F
    proto = scenario.protocol
    if not is_stabilizable(ag.A, ag.B):
        raise DesignError(f"{where}: (A, B) is not stabilizable (PBH test; Assumption 2)")
    if not is_detectable(ag.C, ag.A):
        raise DesignError(f"{where}: (C, A) is not detectable (PBH test; Assumption 2)")
    reg = solve_regulator(ag.A, ag.B, ag.C, S, F, where=where)
    Q, R = proto.q_weight * np.eye(ag.n), proto.r_weight * np.eye(ag.m)
    try:
        K = (
            ag.K
            if ag.K is not None
            else feedback_gain(ag.A, ag.B, Q=Q, R=R, method=proto.gain_method)
        )
        Qo, Ro = proto.q_weight * np.eye(ag.n), proto.r_weight * np.eye(ag.p)
        L = (
            ag.L
            if ag.L is not None
            else observer_gain(ag.C, ag.A, Q=Qo, R=Ro, method=proto.gain_method)
        )
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise DesignError(f"{where}: gain design failed ({exc})") from None
    rho_cl = spectral_radius(ag.A + ag.B @ K)
    if rho_cl >= 1.0 - SCHUR_TOL:
        raise DesignError(f"{where}.K: expected A + B K Schur, got spectral radius {rho_cl:.4g}")
    rho_ob = spectral_radius(ag.A - L @ ag.C)
    if rho_ob >= 1.0 - SCHUR_TOL:
        raise DesignError(
            f"{where}.L: expected A - L C Schur (observer xhat+ = A xhat + B u + L (y - C xhat)), "
            f"got spectral radius {rho_ob:.4g}"
        )
    return AgentDesign(
        X=reg.X,
        U=reg.U,
        K=np.asarray(K, float),
        K_xi=reg.U - K @ reg.X,
        L=np.asarray(L, float),
        regulator_residual=reg.residual,
        rho_closed_loop=rho_cl,
        rho_observer=rho_ob,
        K_given=ag.K is not None,
        L_given=ag.L is not None,
    )


def design(scenario: Scenario) -> Design:
    """Check Assumptions 2-3 and Lemma 2 and design every gain that is not given.

    Raises
    ------
    DesignError
        Naming the agent and the reason, or refusing ``beta`` when no ``beta`` can
        make ``rho(S) rho(I - beta (H + D_0)) < 1``.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> d = design(paper_example())
    >>> d.beta, round(d.rho, 4)
    (0.25, 0.75)
    >>> np.round(d.agent(1).K_xi, 3)  # the paper prints [1.3898, 0.2363]
    array([[1.39 , 0.236]])
    """
    # Agents that share one model object (generated fleets) are designed once.
    cache: dict[int, AgentDesign] = {}
    agents = []
    for i, ag in enumerate(scenario.agents, 1):
        if id(ag) not in cache:
            cache[id(ag)] = _design_agent(i, ag, scenario)
        agents.append(cache[id(ag)])
    agents = tuple(agents)
    d = weighted_in_degrees(scenario)
    rho_S = spectral_radius(scenario.exosystem.S)
    rng = beta_range(d, rho_S)
    beta = scenario.protocol.beta
    given = beta is not None
    if beta is None:
        if rng is None:
            best = rho_S * coupling_rho(d, choose_beta(d))
            raise DesignError(
                "protocol.beta: no beta satisfies rho(S) * rho(I - beta (H + D_0)) < 1 "
                f"(best, at beta = 2/(d_min+d_max) = {choose_beta(d):.4g}, gives {best:.4g}; "
                f"rho(S) = {rho_S:.4g}, weighted in-degrees {d.min():.4g}..{d.max():.4g})"
            )
        beta = choose_beta(d)
    rc = coupling_rho(d, beta)
    rho = rho_S * rc
    if rho >= 1.0:
        hint = f"admissible range ({rng[0]:.4g}, {rng[1]:.4g})" if rng else "no beta is admissible"
        raise DesignError(
            f"protocol.beta: expected rho(S) * rho(I - beta (H + D_0)) < 1 (Lemma 2), "
            f"got {rho_S:.4g} * {rc:.4g} = {rho:.4g} for beta = {beta:.4g}; {hint}"
        )
    return Design(
        agents=agents,
        beta=float(beta),
        beta_given=given,
        rho_S=rho_S,
        rho_coupling=rc,
        rho=rho,
        beta_range=rng,
        in_degree=d,
    )
