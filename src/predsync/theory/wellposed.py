"""Well-posedness of the output regulation problem, per agent: conditioning and blocking zeros.

Assumption 3 asks that the regulator equations (4), ``X_i S = A_i X_i + B_i U_i``,
``0 = C_i X_i + F_i``, have a solution. :func:`predsync.theory.design.solve_regulator` refuses
a problem without one. A problem can have a solution that is useless all the same:

* **ill-conditioned** -- an exosystem eigenvalue close to a transmission zero of
  ``(A_i, B_i, C_i)``: ``(X_i, U_i)`` exists but is huge, and so are the feedforward gain
  ``K_xi = U - K X`` and the input. :func:`regulator_condition` is the 2-norm condition number
  of (4) in Kronecker form (the matrix that :func:`~predsync.theory.design.solve_regulator`
  solves); above :data:`COND_WARN` predsync warns (:class:`IllPosedWarning`), above
  :data:`COND_REFUSE` it refuses (the solution has lost 12 of its 16 digits).
* **solvable at the samples only** -- a continuous-time agent (``A_c``, ``B_c``) sampled with
  a zero-order hold has other zeros than its continuous model. When a transmission zero ``s``
  of ``(A_c, B_c, C)`` sits at an eigenvalue ``lambda`` of the continuous exosystem ``S_c``
  (the mode of ``v`` the zero blocks), the continuous-time regulator problem
  ``X S_c = A_c X + B_c U``, ``0 = C X + F`` has no solution: no input makes ``e(t)`` vanish,
  yet the sampled problem (4) is solvable and the run settles *at the samples* while ``e(t)``
  keeps oscillating between them. :func:`continuous_check` finds such a zero (within
  :data:`ZERO_RTOL`), names it, and tests the rank of the Rosenbrock matrix
  ``[[A_c - lambda I, B_c], [C, 0]]`` at ``lambda`` directly (it must have full row rank
  ``n + p``; Hautus, Francis 1977).

``S_c`` is the exosystem's continuous model when it was given in continuous time, else
``log(S) / dt`` eigenvalue by eigenvalue (the principal logarithm: frequencies below the
Nyquist frequency ``pi / dt``). The thresholds are documented in docs/time.md#well-posedness.

Examples
--------
>>> A_c = [[-6.0, -11.0, -6.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]   # (s^2 + 4) / ((s+1)(s+2)(s+3))
>>> B_c, C = [[1.0], [0.0], [0.0]], [[1.0, 0.0, 4.0]]
>>> np.sort_complex(transmission_zeros(A_c, B_c, C)).round(12)
array([0.-2.j, 0.+2.j])
>>> chk = continuous_check(A_c, B_c, C, S_c=[[0.0, 2.0], [-2.0, 0.0]], dt=0.05)
>>> [f"{z.imag:+.3g}j" for z, lam, dist in chk.blocking]
['+2j', '-2j']
>>> chk.rank_deficient, chk.condition > 1e12
(True, True)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COND_WARN",
    "COND_REFUSE",
    "ZERO_RTOL",
    "RANK_RTOL",
    "DesignWarning",
    "IllPosedWarning",
    "regulator_matrix",
    "regulator_condition",
    "transmission_zeros",
    "rosenbrock_min_sv",
    "exosystem_modes",
    "nearest_zero",
    "ContinuousCheck",
    "continuous_check",
    "format_complex",
]

#: condition number of the regulator equations (4) above which predsync warns
COND_WARN = 1e6
#: condition number above which the design is refused (the solution is not trusted)
COND_REFUSE = 1e12
#: a transmission zero ``s`` blocks an exosystem eigenvalue ``lambda`` when
#: ``|s - lambda| <= ZERO_RTOL max(|lambda|, 1 / dt)``
ZERO_RTOL = 1e-6
#: the Rosenbrock matrix at ``lambda`` loses rank when its ``(n + p)``-th singular value is
#: below ``RANK_RTOL`` times its largest
RANK_RTOL = 1e-9


class DesignWarning(UserWarning):
    """A design step succeeded with a remark: an ill-posed regulation problem
    (:class:`IllPosedWarning`), or python-control's placement warnings in one line."""


class IllPosedWarning(DesignWarning):
    """The regulation problem of an agent is solvable, but ill-posed (docs/time.md#well-posedness):
    ill-conditioned regulator equations, or a continuous-time transmission zero at an eigenvalue
    of the exosystem (the output then tracks at the samples only)."""


def regulator_matrix(A, B, C, S) -> np.ndarray:
    """The regulator equations (4) as one linear system in ``(vec X, vec U)``.

    Column-major ``vec``: ``vec(X S) = (S^T kron I) vec X``; the rows are
    ``X S - A X - B U`` (``n q``) then ``C X`` (``p q``). The same matrix as
    :func:`predsync.theory.design.solve_regulator`; with ``A_c``, ``B_c``, ``S_c`` it is the
    continuous-time problem.

    Examples
    --------
    >>> regulator_matrix([[0.5]], [[1.0]], [[1.0]], [[1.0]])
    array([[ 0.5, -1. ],
           [ 1. ,  0. ]])
    """
    A, B, C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
    S = np.atleast_2d(np.asarray(S))
    S = S.astype(complex if np.iscomplexobj(S) else float)
    n, m, q, p = A.shape[0], B.shape[1], S.shape[0], C.shape[0]
    In, Iq = np.eye(n), np.eye(q)
    top = np.hstack([np.kron(S.T, In) - np.kron(Iq, A), -np.kron(Iq, B)])
    bot = np.hstack([np.kron(Iq, C), np.zeros((p * q, m * q))])
    return np.vstack([top, bot])


def regulator_condition(A, B, C, S) -> float:
    """The 2-norm condition number of the regulator equations (4): ``sigma_max / sigma_min``
    of :func:`regulator_matrix` (``inf`` when it is singular or not finite).

    Examples
    --------
    >>> round(regulator_condition([[0.5]], [[1.0]], [[1.0]], [[1.0]]), 6)
    1.640388
    >>> A, B, C = [[-1.0, 0.0], [0.0, -2.0]], [[1.0], [1.0]], [[1.0, 1.0]]   # a zero at -1.5
    >>> regulator_condition(A, B, C, [[-1.5]]) > 1e15
    True
    """
    M = regulator_matrix(A, B, C, S)
    if not M.size:
        return 1.0
    if not np.isfinite(M).all():
        return float("inf")
    sv = np.linalg.svd(M, compute_uv=False)
    k = min(M.shape)
    smin = sv[k - 1] if k else 0.0
    return float("inf") if smin <= 0.0 else float(sv[0] / smin)


def transmission_zeros(A, B, C) -> np.ndarray:
    """The finite transmission zeros of ``(A, B, C, 0)`` with as many inputs as outputs.

    The finite generalized eigenvalues of the Rosenbrock pencil
    ``[[A, B], [C, 0]] - s [[I, 0], [0, 0]]`` (python-control's ``zeros()`` without slycot
    uses the same pencil; the tests compare both and test the rank at every zero). Empty
    for a system with ``m != p`` (use :func:`rosenbrock_min_sv` at the point of interest).

    Examples
    --------
    >>> transmission_zeros([[-1.0, 0.0], [0.0, -2.0]], [[1.0], [1.0]], [[1.0, 1.0]])
    array([-1.5+0.j])
    """
    from scipy.linalg import eig

    A, B, C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if m != p or n == 0 or not all(np.isfinite(M).all() for M in (A, B, C)):
        return np.zeros(0, dtype=complex)
    L = np.block([[A, B], [C, np.zeros((p, m))]])
    E = np.zeros_like(L)
    E[:n, :n] = np.eye(n)
    w, _ = eig(L, E, homogeneous_eigvals=True)
    alpha, beta = w
    scale = max(1.0, float(np.abs(L).max()))
    finite = np.abs(beta) > 1e-12 * np.maximum(np.abs(alpha), 1.0) / scale
    return (alpha[finite] / beta[finite]).astype(complex)


def rosenbrock_min_sv(A, B, C, lam: complex) -> float:
    """``sigma_{n+p} / sigma_1`` of the Rosenbrock matrix ``[[A - lam I, B], [C, 0]]``: the
    regulator problem at the mode ``lam`` is solvable only when this is not 0 (full row rank
    ``n + p``; the direct rank test of a blocking zero). 0 also when ``m < p``.

    Examples
    --------
    >>> rosenbrock_min_sv([[-1.0, 0.0], [0.0, -2.0]], [[1.0], [1.0]], [[1.0, 1.0]], -1.5) < 1e-15
    True
    """
    A, B, C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    R = np.block([[A - lam * np.eye(n), B], [C, np.zeros((p, m))]]).astype(complex)
    sv = np.linalg.svd(R, compute_uv=False)
    if n + p > min(R.shape) or sv[0] == 0:
        return 0.0
    return float(sv[n + p - 1] / sv[0])


def exosystem_modes(S: np.ndarray, S_c: np.ndarray | None, dt: float | None) -> np.ndarray:
    """The continuous-time eigenvalues of the exosystem: ``eig(S_c)``, or ``log(eig(S)) / dt``
    (principal logarithm) when it was given in discrete time, leaving out the eigenvalues 0
    of ``S`` (a deadbeat mode has no continuous counterpart); empty without ``dt``.

    Examples
    --------
    >>> exosystem_modes(np.array([[0.0, 2.0], [-2.0, 0.0]]), None, None).size
    0
    >>> np.sort_complex(exosystem_modes(None, np.array([[0.0, 2.0], [-2.0, 0.0]]), 0.1))
    array([0.-2.j, 0.+2.j])
    """
    if S_c is not None:
        return np.linalg.eigvals(np.asarray(S_c, dtype=float)).astype(complex)
    if dt is None:
        return np.zeros(0, dtype=complex)
    lam = np.linalg.eigvals(np.asarray(S, dtype=float)).astype(complex)
    lam = lam[np.abs(lam) > 0]  # a mode at 0 vanishes after one step: no continuous counterpart
    return np.log(lam) / dt


def nearest_zero(zeros: np.ndarray, modes: np.ndarray) -> tuple[complex, complex, float] | None:
    """The transmission zero closest to an eigenvalue of the exosystem: ``(zero, mode,
    distance)``; ``None`` when either list is empty.

    >>> nearest_zero(np.array([-1.0, 2.0j]), np.array([0.0, 2.1j]))
    (2j, 2.1j, 0.10000000000000009)
    """
    if not (zeros.size and modes.size):
        return None
    d = np.abs(zeros[:, None] - modes[None, :])
    a, b = np.unravel_index(int(np.argmin(d)), d.shape)
    return complex(zeros[a]), complex(modes[b]), float(d[a, b])


def format_complex(z: complex, digits: int = 4) -> str:
    """A complex number for a person: ``2j``, ``-1.5``, ``-0.5+2j``.

    Examples
    --------
    >>> format_complex(2j), format_complex(-1.5 + 0j), format_complex(-0.5 + 2j)
    ('2j', '-1.5', '-0.5+2j')
    """
    re, im = float(np.real(z)), float(np.imag(z))
    tiny = 1e-12 * max(1.0, abs(re), abs(im))
    re = 0.0 if abs(re) < tiny else re
    im = 0.0 if abs(im) < tiny else im
    if im == 0.0:
        return f"{re:.{digits}g}"
    if re == 0.0:
        return f"{im:.{digits}g}j"
    return f"{re:.{digits}g}{im:+.{digits}g}j"


@dataclass(frozen=True, eq=False)
class ContinuousCheck:
    """The continuous-time regulator problem of one continuous agent at the exosystem's modes.

    Attributes
    ----------
    modes : complex array
        The exosystem's continuous-time eigenvalues (:func:`exosystem_modes`).
    zeros : complex array
        The transmission zeros of ``(A_c, B_c, C)`` (:func:`transmission_zeros`).
    blocking : list of (zero, eigenvalue, distance)
        Zeros within ``ZERO_RTOL max(|lambda|, 1 / dt)`` of an eigenvalue.
    min_sv : float
        The smallest :func:`rosenbrock_min_sv` over the modes.
    rank_deficient : bool
        ``min_sv < RANK_RTOL``: the Rosenbrock matrix loses rank at a mode.
    condition : float
        :func:`regulator_condition` of ``X S_c = A_c X + B_c U``, ``0 = C X + F``.
    """

    modes: np.ndarray
    zeros: np.ndarray
    blocking: list[tuple[complex, complex, float]] = field(default_factory=list)
    min_sv: float = 1.0
    rank_deficient: bool = False
    condition: float = 1.0

    @property
    def ill_posed(self) -> bool:
        """A blocking zero, a rank drop, or a condition number above :data:`COND_WARN`."""
        return bool(self.blocking) or self.rank_deficient or not self.condition <= COND_WARN


def continuous_check(A_c, B_c, C, *, dt: float, S=None, S_c=None) -> ContinuousCheck:
    """The continuous-time regulator problem of a continuous agent (module docstring).

    ``S_c`` is the exosystem's continuous model if it has one, else ``S`` (discrete) gives the
    modes ``log(eig(S)) / dt``. The reference map ``F_i`` does not enter: the problem is
    solvable for every ``F_i`` exactly when the Rosenbrock matrix has full row rank at every
    mode (Hautus), and the condition number is of the matrix of (4), which holds no ``F``.
    """
    modes = exosystem_modes(S, S_c, dt)
    zeros = transmission_zeros(A_c, B_c, C)
    blocking = []
    for lam in modes:
        tol = ZERO_RTOL * max(abs(lam), 1.0 / dt)
        for z in zeros:
            dist = abs(z - lam)
            if dist <= tol:
                blocking.append((complex(z), complex(lam), float(dist)))
    svs = [rosenbrock_min_sv(A_c, B_c, C, lam) for lam in modes if np.isfinite(lam)]
    min_sv = min(svs, default=1.0)
    if S_c is None:  # the continuous exosystem of the modes: a diagonal (complex) model has
        # their spectrum; its condition number is that of a similar S_c up to cond(T)
        S_cont = None if not modes.size else modes
    else:
        S_cont = np.asarray(S_c, dtype=float)
    if S_cont is None:
        cond = 1.0
    else:
        cond = regulator_condition(A_c, B_c, C, np.diag(S_cont) if S_cont.ndim == 1 else S_cont)
    return ContinuousCheck(
        modes=modes,
        zeros=zeros,
        blocking=blocking,
        min_sv=float(min_sv),
        rank_deficient=bool(min_sv < RANK_RTOL),
        condition=cond,
    )
