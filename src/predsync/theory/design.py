"""Assumption checks and gain design (Assumptions 1-3, Lemma 2, Theorems 1-2).

Signs follow the paper's equations (docs/theory.md#conventions):

* state feedback ``u_i = K_i x_i + K_xi_i xi_i`` with ``A_i + B_i K_i`` Schur;
* output feedback observer ``xhat(k+1) = A xhat + B u + L (y - C xhat)``, which
  converges when ``A_i - L_i C_i`` is Schur;
* feedforward ``K_xi_i = U_i - K_i X_i`` with ``(X_i, U_i)`` solving the regulator
  equations (4): ``X S = A X + B U``, ``0 = C X + F`` (with the agent's own ``F_i`` when it
  gives one: ``0 = C_i X_i + F_i``, docs/time.md#per-agent-references);
* coupling gain ``beta`` with ``rho(S) rho(I - beta (H + D_0)) < 1`` (eq. (30)).
  ``I - beta (H + D_0)`` is triangular in topological order with diagonal
  ``1 - beta d_i`` (``d_i`` the weighted in-degree, docs/theory.md#lemma-2), so the
  condition is ``rho(S) max_i |1 - beta d_i| < 1``, best at ``2 / (d_min + d_max)``;
  predsync requires ``< 1 - LEMMA2_EPS`` so that a radius of 1 up to rounding is refused.

Work is shared by model *content*: agents whose ``(A, B, C, K, L)`` hold the same numbers get
one :class:`AgentDesign`, whatever objects hold them (a scenario read from a file shares no
objects). Distinct models are designed together, grouped by their dimensions, with the stacked
solvers of :mod:`predsync.theory.batched_linalg` (PBH tests, regulator equations, doubling for the
Riccati equations, eigenvalues); a model those solvers cannot settle goes the per-model way
(python-control's ``dlqr``/``place``, scipy), which also words every error.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from predsync.core.errors import DesignError
from predsync.core.limits import check_bytes
from predsync.scenario.model import Agent, Scenario
from predsync.scenario.specs import GainSpec
from predsync.theory import batched_linalg as bl
from predsync.theory import wellposed as wp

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
    "design_models",
    "well_posedness",
    "default_poles",
    "DesignWarning",
    "PLACE_SAMPLES",
    "format_interval",
    "SCHUR_TOL",
    "LEMMA2_EPS",
]

#: eigenvalues with modulus >= 1 - SCHUR_TOL count as not strictly inside the unit disk
SCHUR_TOL = 1e-9
#: Lemma 2 is checked as ``rho(S) rho(I - beta (H + D_0)) < 1 - LEMMA2_EPS``
#: (docs/theory.md#lemma-2): a radius that is 1 up to rounding (0.9999999999999999) fails
LEMMA2_EPS = 1e-9


def spectral_radius(M: np.ndarray) -> float:
    """``rho(M)``, 0 for an empty matrix, NaN for a matrix with a non-finite entry.

    Examples
    --------
    >>> spectral_radius([[0.5, 1.0], [0.0, -0.9]]), spectral_radius([[np.nan]])
    (0.9, nan)
    """
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if not M.size:
        return 0.0
    if not np.isfinite(M).all():
        return float("nan")
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _pbh_rank_ok(A: np.ndarray, M: np.ndarray, side: str) -> bool:
    A, M = np.atleast_2d(A), np.atleast_2d(M)
    if not (np.isfinite(A).all() and np.isfinite(M).all()):
        return False
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - SCHUR_TOL:
            continue
        blk = A - lam * np.eye(n)
        test = np.hstack([blk, M]) if side == "right" else np.vstack([blk, M])
        if np.linalg.matrix_rank(test, tol=1e-9 * max(1.0, float(np.linalg.norm(test)))) < n:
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
    if not all(np.isfinite(M).all() for M in (A, B, C, S, F)):
        raise DesignError(f"{where}: expected finite A, B, C, S, F (Assumption 3)")
    n, m, q, p = A.shape[0], B.shape[1], S.shape[0], C.shape[0]
    In, Iq = np.eye(n), np.eye(q)
    # column-major vec: vec(X S) = (S^T kron I) vec X, vec(A X) = (I kron A) vec X
    top = np.hstack([np.kron(S.T, In) - np.kron(Iq, A), -np.kron(Iq, B)])
    bot = np.hstack([np.kron(Iq, C), np.zeros((p * q, m * q))])
    M = np.vstack([top, bot])
    rhs = np.concatenate([np.zeros(n * q), -F.reshape(-1, order="F")])
    with np.errstate(over="ignore", invalid="ignore"):
        sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    X = sol[: n * q].reshape((n, q), order="F")
    U = sol[n * q :].reshape((m, q), order="F")
    with np.errstate(over="ignore", invalid="ignore"):
        r1 = float(np.max(np.abs(X @ S - A @ X - B @ U), initial=0.0))
        r2 = float(np.max(np.abs(C @ X + F), initial=0.0))
    res = r1 if not np.isfinite(r1) else max(r1, r2) if np.isfinite(r2) else r2
    scale = 1.0 + max(np.abs(F).max(initial=0.0), np.abs(S).max(initial=0.0))
    if not np.isfinite(res):
        raise DesignError(
            f"{where}: the regulator equations X S = A X + B U, 0 = C X + F have no solution "
            f"in floating point (residual {res:.3g}: the numbers overflow; Assumption 3 "
            "cannot be checked)"
        )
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


#: the default closed-loop bandwidth of ``place`` with a sampling period: a twentieth of the
#: sampling frequency, ``omega_b = 2 pi / (PLACE_SAMPLES dt)``
PLACE_SAMPLES = 20
#: the poles ``place`` achieves must be those asked for to this (relative to ``max(1, |p|)``)
PLACE_RTOL = 1e-6


#: a design step that succeeded with a remark (:class:`predsync.theory.wellposed.DesignWarning`)
DesignWarning = wp.DesignWarning


def default_poles(n: int, dt: float | None, observer: bool = False) -> np.ndarray:
    """The poles ``place`` puts ``A + B K`` (``observer``: ``A - L C``) at when none are given.

    With a sampling period ``dt``: ``z_k = exp(s_k dt)``, ``s_k = -omega_b (1 + k / n)``,
    ``k = 0..n-1``, ``omega_b = 2 pi / (20 dt)`` (a closed-loop bandwidth of a twentieth of
    the sampling frequency), twice as fast for the observer. Without ``dt``: spread on
    ``[0.1, 0.5]`` (``[0.05, 0.25]`` for the observer).

    Examples
    --------
    >>> default_poles(3, None).round(12).tolist()
    [0.1, 0.3, 0.5]
    >>> np.round(default_poles(2, 0.05), 4).tolist()          # s = -6.28, -9.42 rad/s
    [0.7304, 0.6242]
    """
    k = np.arange(n)
    if dt is None:
        z = np.linspace(0.1, 0.5, n) if n > 1 else np.array([0.1])
        return z / 2 if observer else z
    omega = 2.0 * np.pi / (PLACE_SAMPLES * dt) * (2.0 if observer else 1.0)
    return np.exp(-omega * (1.0 + k / n) * dt)


def _place(A: np.ndarray, B: np.ndarray, poles: Any, notes: list[str] | None) -> np.ndarray:
    """python-control's ``place(A, B, poles)`` (``u = -K x``), its warnings caught: the poles
    achieved must be the ones asked for (:data:`PLACE_RTOL`), else :class:`DesignError`; a
    warning with the poles placed becomes one line in ``notes``."""
    import warnings

    import control

    want = np.asarray(poles, dtype=complex)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        K = np.asarray(control.place(A, B, want), dtype=float)
    got = np.linalg.eigvals(A - B @ K)
    off = max((float(np.min(np.abs(got - p))) / max(1.0, abs(p)) for p in want), default=0.0)
    said = "; ".join(" ".join(str(w.message).split()) for w in caught)
    if not off <= PLACE_RTOL:
        raise DesignError(
            "pole placement did not reach the poles asked for (off by "
            f"{off:.2g} relative){f' (python-control: {said})' if said else ''}; expected "
            "distinct poles, at most rank(B) of them equal"
        )
    if said and notes is not None:
        notes.append(
            f"python-control's place warned ({said}); the poles are placed to {off:.1g} "
            "(the warning is about its robustness iteration)"
        )
    return K


def feedback_gain(
    A, B, *, Q=None, R=None, method: str = "lqr", poles=None, dt: float | None = None,
    notes: list[str] | None = None,
) -> np.ndarray:  # fmt: skip
    """A gain ``K`` with ``A + B K`` Schur (paper's sign: ``u = K x``).

    ``method="lqr"``: discrete LQR, ``K = -dlqr(A, B, Q, R)`` (``Q = I``, ``R = I`` by
    default; a number is that times ``I``). ``method="place"``: pole placement at ``poles``
    (z-plane; default :func:`default_poles` of ``dt``), ``K = -place(A, B, poles)``, with
    python-control's warnings turned into one line in ``notes`` or a :class:`DesignError`.

    Examples
    --------
    >>> A = [[1.0, 1.0], [0.0, 1.0]]; B = [[0.0], [1.0]]
    >>> K = feedback_gain(A, B)
    >>> bool(spectral_radius(np.add(A, np.dot(B, K))) < 1)
    True
    >>> K = feedback_gain(A, B, method="place", poles=[0.5, 0.6])
    >>> np.sort(np.linalg.eigvals(np.add(A, np.dot(B, K)))).round(12).tolist()
    [0.5, 0.6]
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    n, m = A.shape[0], B.shape[1]
    import control  # python-control only when a gain is designed model by model

    if method == "lqr":
        Q = np.eye(n) if Q is None else np.asarray(Q, float) * (np.eye(n) if np.ndim(Q) == 0 else 1)
        R = np.eye(m) if R is None else np.asarray(R, float) * (np.eye(m) if np.ndim(R) == 0 else 1)
        K, _, _ = control.dlqr(A, B, Q, R)
        return -np.asarray(K)
    if method == "place":
        if poles is None:
            poles = default_poles(n, dt)
        return -_place(A, B, poles, notes)
    raise DesignError(f"protocol.gain_method: expected 'lqr' or 'place', got {method!r}")


def observer_gain(
    C, A, *, Q=None, R=None, method: str = "lqr", poles=None, dt: float | None = None,
    notes: list[str] | None = None,
) -> np.ndarray:  # fmt: skip
    """A gain ``L`` with ``A - L C`` Schur, by the dual design of :func:`feedback_gain`
    (``poles``: those of ``A - L C``; default :func:`default_poles` of the observer).

    Examples
    --------
    >>> A = [[1.0, 1.0], [0.0, 1.0]]; C = [[1.0, 0.0]]
    >>> L = observer_gain(C, A)
    >>> bool(spectral_radius(np.subtract(A, np.dot(L, C))) < 1)
    True
    """
    A = np.atleast_2d(np.asarray(A, float))
    C = np.atleast_2d(np.asarray(C, float))
    if method == "place" and poles is None:
        poles = default_poles(A.shape[0], dt, observer=True)
    Kd = feedback_gain(A.T, C.T, Q=Q, R=R, method=method, poles=poles, notes=notes)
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


def beta_range(d: np.ndarray, rho_S: float, eps: float = LEMMA2_EPS) -> tuple[float, float] | None:
    """Open interval of ``beta`` with ``rho_S max_i |1 - beta d_i| < 1 - eps``, or ``None``.

    ``|1 - beta d_i| < r`` with ``r = (1 - eps) / rho_S`` is ``(1 - r) / d_i < beta <
    (1 + r) / d_i`` (docs/theory.md#lemma-2). :func:`format_interval` prints it.

    Examples
    --------
    >>> lo, hi = beta_range(np.array([1.0, 2.0, 1.0, 3.0]), 1.0)
    >>> round(lo, 12), round(hi, 6), format_interval(lo, hi)
    (1e-09, 0.666667, '(0, 0.6667)')
    """
    d = np.asarray(d, dtype=float)
    if rho_S == 0:
        return (-np.inf, np.inf)
    if not np.isfinite(rho_S):
        return None
    r = (1.0 - eps) / rho_S
    lo = float(np.max((1.0 - r) / d))
    hi = float(np.min((1.0 + r) / d))
    return (lo, hi) if lo < hi else None


def format_interval(lo: float, hi: float, digits: int = 4) -> str:
    """``(lo, hi)`` for a person: ``digits`` significant digits, and an end that is tiny
    against the width (below ``1e-6 (hi - lo)``, rounding noise or the margin ``eps``) as 0.

    Examples
    --------
    >>> format_interval(-7.401e-17, 0.6666666666666666)
    '(0, 0.6667)'
    >>> format_interval(0.2, 0.4666666666666667), format_interval(-np.inf, np.inf)
    ('(0.2, 0.4667)', '(-inf, inf)')
    """
    width = hi - lo

    def end(x: float) -> str:
        if not np.isfinite(x):
            return "inf" if x > 0 else "-inf"
        if np.isfinite(width) and abs(x) < 1e-6 * width:
            return "0"
        return f"{x:.{digits}g}"

    return f"({end(lo)}, {end(hi)})"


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
    #: the 2-norm condition number of the regulator equations (4)
    #: (:func:`predsync.theory.wellposed.regulator_condition`)
    regulator_condition: float = float("nan")
    #: remarks of the design (python-control's warnings, one line each)
    notes: tuple[str, ...] = ()
    #: how ``K`` and ``L`` were obtained: ``"lqr"``, ``"place"`` or ``"given"``
    method: str = "lqr"
    observer_method: str = "lqr"

    def gain(self, convention: str = "predsync") -> np.ndarray:
        """``K`` in the sign of ``convention``: predsync's ``u = K x`` (the paper's) or
        python-control's ``u = -K x`` (``"control"``: what ``control.dlqr`` returns).

        Examples
        --------
        >>> from predsync.scenario.builtin import paper_example
        >>> ad = design(paper_example()).agent(1)
        >>> bool((ad.gain("control") == -ad.K).all())
        True
        """
        from predsync.core.vocabulary import GAIN_CONVENTIONS, check_choice

        check_choice(convention, GAIN_CONVENTIONS, "gain_convention")
        return -self.K if convention == "control" else self.K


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
    continuous : dict ``{i: ContinuousCheck}``
        The continuous-time regulator problem of every continuous agent ``i``
        (:func:`predsync.theory.wellposed.continuous_check`).
    warnings : tuple of str
        The well-posedness warnings (docs/time.md#well-posedness), one line each, also
        issued as :class:`~predsync.theory.wellposed.IllPosedWarning`.
    """

    agents: tuple[AgentDesign, ...]
    beta: float
    beta_given: bool
    rho_S: float
    rho_coupling: float
    rho: float
    beta_range: tuple[float, float] | None
    in_degree: np.ndarray
    continuous: dict[int, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def agent(self, i: int) -> AgentDesign:
        """Design of agent ``i`` (1-based)."""
        return self.agents[i - 1]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _matrix(M: Any, where: str) -> np.ndarray:
    if type(M) is np.ndarray and M.dtype == np.float64 and M.ndim == 2:
        return M
    try:
        return np.atleast_2d(np.asarray(M, dtype=float))
    except (TypeError, ValueError):
        raise DesignError(f"{where}: expected a numeric matrix") from None


def _exo_F(scenario: Scenario) -> np.ndarray:
    """The exosystem's ``F`` as a float matrix (the default reference map)."""
    return _matrix(scenario.exosystem.F, "exosystem.F")


def _model_arrays(i: int, ag: Agent, p: int, F: np.ndarray) -> tuple[Any, ...]:
    """``A, B, C, K, L, F_i`` of agent ``i`` as float arrays (``K``, ``L`` may be ``None``;
    ``F_i`` is the agent's reference map, else the exosystem's ``F``), shapes checked (a
    scenario built without :func:`predsync.scenario.checks.validate` may be wrong)."""
    where = f"agents[{i}]"
    A, B, C = (_matrix(M, f"{where}.{k}") for k, M in (("A", ag.A), ("B", ag.B), ("C", ag.C)))
    n, m = A.shape[0], B.shape[1]
    K = None if ag.K is None else _matrix(ag.K, f"{where}.K")
    L = None if ag.L is None else _matrix(ag.L, f"{where}.L")
    Fi = F if ag.F is None else _matrix(ag.F, f"{where}.F")
    for key, M, shape in (
        ("F", Fi, F.shape),
        ("A", A, (n, n)),
        ("B", B, (n, m)),
        ("C", C, (p, n)),
        ("K", K, (m, n)),
        ("L", L, (n, p)),
    ):
        if M is not None and M.shape != shape:
            raise DesignError(
                f"{where}.{key}: expected shape {shape[0]}x{shape[1]}, got "
                f"{'x'.join(map(str, M.shape))}"
            )
    return A, B, C, K, L, Fi


def _schur_error(
    where: str, A, B, C, K, L, rho_cl: float, rho_ob: float, K_given: bool, L_given: bool
) -> DesignError | None:
    """The error for a closed loop or an observer that is not Schur, with a sign hint."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _schur_error_text(where, A, B, C, K, L, rho_cl, rho_ob, K_given, L_given)


def _schur_error_text(
    where: str, A, B, C, K, L, rho_cl: float, rho_ob: float, K_given: bool, L_given: bool
) -> DesignError | None:
    if not rho_cl < 1.0 - SCHUR_TOL:  # also NaN
        msg = f"{where}.K: expected A + B K Schur, got spectral radius {rho_cl:.4g}"
        if K_given and spectral_radius(A - B @ K) < 1.0 - SCHUR_TOL:
            msg += (
                "; A - B K is Schur: python-control's dlqr/place return K for u = -K x, "
                "give -K (predsync's u = K x + K_xi xi), or from_control(..., "
                "gain_convention='control')"
            )
        return DesignError(msg)
    if not rho_ob < 1.0 - SCHUR_TOL:
        msg = (
            f"{where}.L: expected A - L C Schur (observer xhat+ = A xhat + B u + L (y - C xhat)), "
            f"got spectral radius {rho_ob:.4g}"
        )
        if L_given and spectral_radius(A + L @ C) < 1.0 - SCHUR_TOL:
            msg += "; A + L C is Schur: give -L (the observer's sign, docs/theory.md#conventions)"
        return DesignError(msg)
    return None


def _design_agent(i: int, ag: Agent, scenario: Scenario) -> AgentDesign:
    """Design one agent model by model (python-control, scipy); raises the one-line errors."""
    where = f"agents[{i}]"
    S = scenario.exosystem.S
    proto = scenario.protocol
    # the regulator equations of agent i use its own reference map: 0 = C_i X_i + F_i
    A, B, C, K, L, F = _model_arrays(i, ag, scenario.p, _exo_F(scenario))
    for key, M in (("A", A), ("B", B), ("C", C), ("K", K), ("L", L)):
        if M is not None and not np.isfinite(M).all():
            raise DesignError(f"{where}.{key}: expected finite numbers")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if not is_stabilizable(A, B):
        raise DesignError(f"{where}: (A, B) is not stabilizable (PBH test; Assumption 2)")
    if not is_detectable(C, A):
        raise DesignError(f"{where}: (C, A) is not detectable (PBH test; Assumption 2)")
    reg = solve_regulator(A, B, C, S, F, where=where)
    cond = wp.regulator_condition(A, B, C, S)
    if not cond <= wp.COND_REFUSE:
        raise DesignError(
            f"{where}: the regulator equations (4) X S = A X + B U, 0 = C X + F are singular to "
            f"working precision (condition number {cond:.3g} > {wp.COND_REFUSE:g}): an "
            "eigenvalue of S is at a transmission zero of (A, B, C); Assumption 3 fails"
        )
    spec = ag.gains or GainSpec()
    dt = scenario.dt
    notes: list[str] = []
    eye = np.eye
    try:
        if K is None:
            K = feedback_gain(
                A, B,
                Q=spec.Q if spec.Q is not None else proto.q_weight * eye(n),
                R=spec.R if spec.R is not None else proto.r_weight * eye(m),
                method=spec.method(proto.gain_method), poles=spec.discrete_poles(dt), dt=dt,
                notes=notes,
            )  # fmt: skip
        if L is None:
            L = observer_gain(
                C, A,
                Q=spec.Q_obs if spec.Q_obs is not None else proto.q_weight * eye(n),
                R=spec.R_obs if spec.R_obs is not None else proto.r_weight * eye(p),
                method=spec.observer_method(proto.gain_method),
                poles=spec.discrete_poles(dt, observer=True), dt=dt, notes=notes,
            )  # fmt: skip
    except DesignError as exc:
        raise DesignError(f"{where}: {exc}") from None
    except Exception as exc:  # scipy, python-control: any failure is the agent's
        raise DesignError(f"{where}: gain design failed ({_one_line(exc)})") from None
    K, L = np.asarray(K, float), np.asarray(L, float)
    with np.errstate(over="ignore", invalid="ignore"):
        rho_cl = spectral_radius(A + B @ K)
        rho_ob = spectral_radius(A - L @ C)
    err = _schur_error(where, A, B, C, K, L, rho_cl, rho_ob, ag.K is not None, ag.L is not None)
    if err is not None:
        raise err
    return AgentDesign(
        X=reg.X,
        U=reg.U,
        K=K,
        K_xi=reg.U - K @ reg.X,
        L=L,
        regulator_residual=reg.residual,
        rho_closed_loop=rho_cl,
        rho_observer=rho_ob,
        K_given=ag.K is not None,
        L_given=ag.L is not None,
        regulator_condition=cond,
        notes=tuple(notes),
        method=spec.method(proto.gain_method) if ag.K is None else "given",
        observer_method=spec.observer_method(proto.gain_method) if ag.L is None else "given",
    )


def _design_continuous_aware(i: int, ag: Agent, scenario: Scenario) -> AgentDesign:
    """:func:`_design_agent`; a failure of a continuous-time agent says that its checks ran on
    the zero-order-hold discretization (docs/time.md#continuous)."""
    try:
        return _design_agent(i, ag, scenario)
    except DesignError as exc:
        if ag.A_c is None or scenario.dt is None:
            raise
        raise DesignError(
            f"{exc} (on its zero-order-hold discretization, dt = {scenario.dt:g} s)"
        ) from None


def _design_stack(
    models: Sequence[tuple[np.ndarray, ...]], given: Sequence[Agent], scenario: Scenario
) -> list[AgentDesign | None]:
    """Design models of equal dimensions together (:mod:`predsync.theory.batched_linalg`); ``None``
    for a model that the stacked solvers cannot settle (the per-model path decides it)."""
    S = np.asarray(scenario.exosystem.S, float)
    F = models[0][5]  # one reference map per stack (design_models groups by F_i)
    proto = scenario.protocol
    qw, rw = proto.q_weight, proto.r_weight
    A, B, C = (np.stack([mdl[k] for mdl in models]) for k in range(3))
    G, n, m, p = A.shape[0], A.shape[1], B.shape[2], C.shape[1]
    K_given, L_given = models[0][3] is not None, models[0][4] is not None
    K = np.stack([mdl[3] for mdl in models]) if K_given else np.full((G, m, n), np.nan)
    L = np.stack([mdl[4] for mdl in models]) if L_given else np.full((G, n, p), np.nan)
    # a non-finite model fails here and is worded by the per-model path
    ok = bl._finite_models(A, B, C, *([K] if K_given else []), *([L] if L_given else []))
    ok &= bl.pbh_full_rank(A, B, "right", SCHUR_TOL)  # Assumption 2
    ok &= bl.pbh_full_rank(A, C, "below", SCHUR_TOL)
    X, U, res, settled, cond = bl.regulator_stack(A, B, C, S, F, condition=True)  # eq. (4)
    ok &= settled & (cond <= wp.COND_REFUSE)  # a refusal is worded by the per-model path
    idx = np.flatnonzero(ok)
    At = bl._T(A[idx])
    Ct = bl._T(C[idx])
    if not K_given and not L_given and m == p:  # both Riccati equations in one stack
        AA, BB = np.concatenate([A[idx], At]), np.concatenate([B[idx], Ct])
        P, conv = bl.dare_stack(AA, BB, qw, rw)
        Kk = bl.lqr_gains(AA, BB, P, rw)
        K[idx], L[idx] = -Kk[: idx.size], bl._T(Kk[idx.size :])
        ok[idx] &= conv[: idx.size] & conv[idx.size :]
    else:
        if not K_given:
            P, conv = bl.dare_stack(A[idx], B[idx], qw, rw)
            K[idx] = -bl.lqr_gains(A[idx], B[idx], P, rw)
            ok[idx] &= conv
        if not L_given:
            P, conv = bl.dare_stack(At, Ct, qw, rw)
            L[idx] = bl._T(bl.lqr_gains(At, Ct, P, rw))
            ok[idx] &= conv
    with np.errstate(over="ignore", invalid="ignore"):
        rho_cl = bl.spectral_radii(A + B @ K)
        rho_ob = bl.spectral_radii(A - L @ C)
        ok &= (rho_cl < 1.0 - SCHUR_TOL) & (rho_ob < 1.0 - SCHUR_TOL)
        K_xi = U - K @ X
    out: list[AgentDesign | None] = [None] * G
    for g in np.flatnonzero(ok).tolist():
        out[g] = AgentDesign(
            X=X[g].copy(),
            U=U[g].copy(),
            K=np.asarray(given[g].K, float) if K_given else K[g].copy(),
            K_xi=K_xi[g].copy(),
            L=np.asarray(given[g].L, float) if L_given else L[g].copy(),
            regulator_residual=float(res[g]),
            rho_closed_loop=float(rho_cl[g]),
            rho_observer=float(rho_ob[g]),
            K_given=K_given,
            L_given=L_given,
            regulator_condition=float(cond[g]),
            method="given" if K_given else "lqr",
            observer_method="given" if L_given else "lqr",
        )
    return out


#: models designed together in one stack, at most, and the memory of one stack's systems
_CHUNK = 4096
_STACK_BYTES = 64 * 2**20


def _content_key(model: tuple[np.ndarray | None, ...], gains: GainSpec | None = None) -> tuple:
    key = tuple(None if M is None else (M.shape, np.ascontiguousarray(M).tobytes()) for M in model)
    if gains is None:
        return key
    spec = tuple(
        (k, np.asarray(v).shape, np.asarray(v).tobytes()) for k, v in gains.given().items()
    )
    return (*key, spec)


def design_models(
    agents: Sequence[Agent],
    scenario: Scenario,
    *,
    progress: bool = False,
    on_model: Callable[[int], None] | None = None,
) -> list[AgentDesign]:
    """The :class:`AgentDesign` of every agent, one per distinct model *content*.

    Agents whose ``A, B, C, K, L`` and reference map ``F_i`` hold the same numbers (same
    shapes and bytes) share one design; with the same exosystem and protocol the result does
    not depend on which objects hold the arrays, nor on the other models of the scenario.
    Distinct models are grouped by dimensions and designed together (:func:`_design_stack`);
    the rest, and every failure, goes model by model in agent order, so the first failing
    agent is the one named.
    """
    p = scenario.p
    F = _exo_F(scenario)
    by_id: dict[int, int] = {}
    by_key: dict[tuple, int] = {}
    first: list[int] = []  # the first agent (1-based) of every distinct model
    arrays: list[tuple[np.ndarray, ...]] = []
    index: list[int] = []
    for i, ag in enumerate(agents, 1):
        u = by_id.get(id(ag))
        if u is None:
            mdl = _model_arrays(i, ag, p, F)
            key = _content_key(mdl, ag.gains)
            u = by_key.get(key)
            if u is None:
                u = by_key[key] = len(first)
                first.append(i)
                arrays.append(mdl)
            by_id[id(ag)] = u
        index.append(u)
    U = len(first)
    q = scenario.q
    # the regulator equations of a model are a (n + p) q x (n + m) q system: refuse one that
    # does not fit before building it
    sizes = [((a[0].shape[0] + p) * q, (a[0].shape[0] + a[1].shape[1]) * q) for a in arrays]
    if U:
        big = max(range(U), key=lambda u: sizes[u][0] * sizes[u][1])
        rows, cols = sizes[big]
        check_bytes(
            4 * 8 * rows * cols,
            f"agents[{first[big]}]: the regulator equations (4), a {rows} x {cols} linear system,",
            hint="a smaller exosystem (q) or fewer states",
            error=DesignError,
        )
    out: list[AgentDesign | None] = [None] * U
    from predsync.core.progress import Progress

    prog = Progress(U, "design", progress, unit="model")
    if scenario.protocol.gain_method == "lqr":
        groups: dict[tuple, list[int]] = {}
        for u, mdl in enumerate(arrays):
            if agents[first[u] - 1].gains is not None:  # its own weights or poles: per model
                continue
            shape = (
                mdl[0].shape[0],
                mdl[1].shape[1],
                mdl[3] is not None,
                mdl[4] is not None,
                mdl[5].tobytes(),
            )
            groups.setdefault(shape, []).append(u)
        q = scenario.q
        for (n, m, *_), members in groups.items():
            dim = (n + m) * q  # the regulator equations' Kronecker system, per model
            size = max(1, min(_CHUNK, _STACK_BYTES // (8 * dim * dim)))
            for c in range(0, len(members), size):
                chunk = members[c : c + size]
                res = _design_stack(
                    [arrays[u] for u in chunk], [agents[first[u] - 1] for u in chunk], scenario
                )
                for u, ad in zip(chunk, res, strict=True):
                    out[u] = ad
                prog.update(len(chunk))
                if on_model is not None:
                    on_model(len(chunk))
    for u in range(U):  # in agent order: the first failing agent is named
        if out[u] is None:
            out[u] = _design_continuous_aware(first[u], agents[first[u] - 1], scenario)
            prog.update(1)
    prog.close()
    designs: list[AgentDesign] = out  # type: ignore[assignment]
    return [designs[u] for u in index]


def _agent_where(scenario: Scenario, i: int) -> str:
    name = scenario.agents[i - 1].name
    return f"agents[{i}]" + ("" if name is None else f" ({name})")


def _max_abs(M: np.ndarray) -> float:
    return float(np.abs(M).max(initial=0.0))


def well_posedness(
    scenario: Scenario, agents: Sequence[AgentDesign]
) -> tuple[dict[int, Any], list[str]]:
    """The well-posedness checks of every agent (docs/time.md#well-posedness, module
    :mod:`predsync.theory.wellposed`): ``({i: ContinuousCheck}, warnings)``.

    A warning (one line) for an agent whose regulator equations (4) have a condition number
    above :data:`~predsync.theory.wellposed.COND_WARN`, and for a continuous agent whose
    continuous-time regulator problem is ill-posed: a transmission zero of ``(A_c, B_c, C)`` at
    an eigenvalue of the exosystem (named with its value), a rank drop of the Rosenbrock
    matrix, or a condition number above ``COND_WARN``. Agents with the same model are checked
    once and named together.
    """
    exo = scenario.exosystem
    S = np.asarray(exo.S, dtype=float)
    checks: dict[int, Any] = {}
    seen: dict[tuple, list[int]] = {}
    text: dict[tuple, str] = {}
    for i, (ag, ad) in enumerate(zip(scenario.agents, agents, strict=True), 1):
        key: tuple = ("d", id(ad))
        msg = None
        if ag.A_c is not None and scenario.dt is not None:
            key = ("c", ag.A_c.tobytes(), np.asarray(ag.B_c).tobytes(), ag.C.tobytes(), id(ad))
            if key in seen:
                checks[i] = checks[seen[key][0]]
            else:
                chk = wp.continuous_check(
                    ag.A_c, ag.B_c, ag.C, dt=float(scenario.dt), S=S, S_c=exo.S_c
                )
                checks[i] = chk
                msg = _continuous_warning(chk, ad)
        if key not in seen and msg is None and not ad.regulator_condition <= wp.COND_WARN:
            msg = _discrete_warning(ad, np.asarray(ag.A), np.asarray(ag.B), np.asarray(ag.C), S)
        seen.setdefault(key, []).append(i)
        if msg is not None:
            text[key] = msg
    out = []
    for key, msg in text.items():
        members = seen[key]
        who = _agent_where(scenario, members[0])
        if len(members) > 1:
            who += f" and {len(members) - 1} more agent{'s' if len(members) > 2 else ''} "
            who += "with the same model"
        out.append(f"{who}: {msg}")
    return checks, out


def _continuous_warning(chk: Any, ad: AgentDesign) -> str | None:
    """The one-line warning of a continuous agent's check (``None``: well posed)."""
    if not chk.ill_posed:
        return None
    tail = (
        f"the sampled problem (4) is solvable, so the output settles at the samples only "
        f"(condition number {ad.regulator_condition:.3g}, |K_xi| = {_max_abs(ad.K_xi):.3g}): "
        "e(t) cannot vanish between the samples"
    )
    if chk.blocking:
        shown = [b for b in chk.blocking if b[0].imag >= 0] or chk.blocking
        z, lam, dist = shown[0]
        conj = " (and its conjugate)" if abs(z.imag) > 0 and len(chk.blocking) > 1 else ""
        return (
            f"the continuous model (A_c, B_c, C) has a transmission zero at s = "
            f"{wp.format_complex(z)}{conj}, at the exosystem's eigenvalue "
            f"{wp.format_complex(lam)} (|s - lambda| = {dist:.2g}): the continuous-time "
            f"regulator problem X S_c = A_c X + B_c U, 0 = C X + F has no solution; {tail}"
        )
    if chk.rank_deficient:
        return (
            "the Rosenbrock matrix [[A_c - lambda I, B_c], [C, 0]] loses rank at an eigenvalue "
            f"of the exosystem (relative smallest singular value {chk.min_sv:.2g}): the "
            f"continuous-time regulator problem has no solution; {tail}"
        )
    near = ""
    pair = wp.nearest_zero(chk.zeros, chk.modes)
    if pair is not None:
        near = (
            f": its transmission zero s = {wp.format_complex(pair[0])} is near the "
            f"exosystem's eigenvalue {wp.format_complex(pair[1])}"
        )
    return (
        f"the continuous-time regulator problem is ill-conditioned (condition number "
        f"{chk.condition:.3g} > {wp.COND_WARN:g}){near}; expect e(t) to ripple between the "
        f"samples (|K_xi| = {_max_abs(ad.K_xi):.3g})"
    )


def _discrete_warning(ad: AgentDesign, A, B, C, S) -> str:
    """The one-line warning of ill-conditioned regulator equations (4)."""
    near = ""
    pair = wp.nearest_zero(wp.transmission_zeros(A, B, C), np.linalg.eigvals(S))
    if pair is not None:
        zero, lam, dist = pair
        near = (
            f"; the transmission zero z = {wp.format_complex(zero, 6)} of (A, B, C) is "
            f"{dist:.2g} from the eigenvalue {wp.format_complex(lam, 6)} of S"
        )
    return (
        f"the regulator equations (4) are ill-conditioned (condition number "
        f"{ad.regulator_condition:.3g} > {wp.COND_WARN:g}){near}; |K_xi| = "
        f"{_max_abs(ad.K_xi):.3g}"
    )


def design(scenario: Scenario, *, progress: bool = False, strict: bool = False) -> Design:
    """Check Assumptions 2-3 and Lemma 2 and design every gain that is not given.

    Parameters
    ----------
    scenario : Scenario
    progress : bool, default False
        Show progress on stderr when the design takes over two seconds (a tqdm bar on a
        terminal, a plain line every ten seconds otherwise).
    strict : bool, default False
        Refuse an ill-posed problem (:func:`well_posedness`) instead of warning.

    Warns
    -----
    IllPosedWarning
        One per ill-posed agent model (:func:`well_posedness`; also in ``Design.warnings``).

    Raises
    ------
    DesignError
        Naming the agent and the reason, or refusing ``beta`` when no ``beta`` can
        make ``rho(S) rho(I - beta (H + D_0)) < 1 - LEMMA2_EPS``; with ``strict``, the first
        well-posedness warning.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> d = design(paper_example())
    >>> d.beta, round(d.rho, 4)
    (0.25, 0.75)
    >>> np.round(d.agent(1).K_xi, 3)  # the paper prints [1.3898, 0.2363]
    array([[1.39 , 0.236]])
    >>> design(paper_example().with_protocol(beta=0.0))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.DesignError: protocol.beta: ... for beta = 0; admissible range (0, 0.6667)
    """
    agents = tuple(design_models(scenario.agents, scenario, progress=progress))
    d = weighted_in_degrees(scenario)
    rho_S = spectral_radius(scenario.exosystem.S)
    if not np.isfinite(rho_S):
        raise DesignError(
            "exosystem.S: expected a spectral radius that double precision can hold, got "
            f"{rho_S:.4g} (the entries overflow)"
        )
    rng = beta_range(d, rho_S)
    beta = scenario.protocol.beta
    given = beta is not None
    bound = 1.0 - LEMMA2_EPS
    if beta is None:
        if rng is None:
            best = rho_S * coupling_rho(d, choose_beta(d))
            raise DesignError(
                f"protocol.beta: no beta satisfies rho(S) * rho(I - beta (H + D_0)) < 1 - "
                f"{LEMMA2_EPS:g} (best, at beta = 2/(d_min+d_max) = {choose_beta(d):.4g}, gives "
                f"{best:.4g}; rho(S) = {rho_S:.4g}, weighted in-degrees "
                f"{d.min():.4g}..{d.max():.4g})"
            )
        beta = choose_beta(d)
    rc = coupling_rho(d, beta)
    rho = rho_S * rc
    if not rho < bound:  # also NaN
        hint = f"admissible range {format_interval(*rng)}" if rng else "no beta is admissible"
        raise DesignError(
            f"protocol.beta: expected rho(S) * rho(I - beta (H + D_0)) < 1 - {LEMMA2_EPS:g} "
            f"(Lemma 2), got {rho_S:.4g} * {rc:.4g} = {rho:.4g} for beta = {beta:.4g}; {hint}"
        )
    checks, messages = well_posedness(scenario, agents)
    noted: set[int] = set()
    notes = []
    for i, ad in enumerate(agents, 1):
        if ad.notes and id(ad) not in noted:
            noted.add(id(ad))
            notes += [f"{_agent_where(scenario, i)}: {n}" for n in ad.notes]
    if strict and messages:
        raise DesignError(f"{messages[0]} (refused: strict)")
    import warnings

    for msg in messages:
        warnings.warn(msg, wp.IllPosedWarning, stacklevel=2)
    for msg in notes:
        warnings.warn(msg, DesignWarning, stacklevel=2)
    return Design(
        agents=agents,
        beta=float(beta),
        beta_given=given,
        rho_S=rho_S,
        rho_coupling=rc,
        rho=rho,
        beta_range=rng,
        in_degree=d,
        continuous=checks,
        warnings=tuple(messages + notes),
    )
