"""Linear algebra over stacks of small models: the design equations of a whole fleet at once.

Every function takes arrays of shape ``(G, ...)``: ``G`` models of the same dimensions. Each
model's result is computed from that model's data alone (the stack only shares the numpy
calls, never a quantity: iterations stop per model, a singular matrix marks its own model),
so a model gets the same bits in any stack. What the functions cannot settle for a model they
mark, and :func:`predsync.theory.design.design` hands those models to the per-model path
(python-control, scipy), which also words the errors.

* :func:`spectral_radii`: ``rho(M_g)`` by batched eigenvalues.
* :func:`pbh_full_rank`: the PBH rank tests of Assumption 2, the same test as
  :func:`predsync.theory.design.is_stabilizable` (singular values of ``[A - lambda I, B]`` for every
  ``|lambda| >= 1 - SCHUR_TOL``), over all models and eigenvalues in one call.
* :func:`regulator_stack`: the regulator equations (4) in Kronecker form, one square system per
  model, solved together; rank and residual checked as
  :func:`predsync.theory.design.solve_regulator` checks them.
* :func:`dare_stack`: the discrete algebraic Riccati equation
  ``X = A^T X A - A^T X B (R + B^T X B)^{-1} B^T X A + Q`` by the structure-preserving
  doubling algorithm (SDA; Chu, Fan, Lin & Wang, *Linear Algebra Appl.* 396 (2005)), which
  converges quadratically to the stabilising solution when ``(A, B)`` is stabilisable and
  ``(Q^{1/2}, A)`` detectable; the residual of the equation is checked per model.
* :func:`lqr_gains`: ``K = (R + B^T X B)^{-1} B^T X A`` (python-control's ``dlqr`` sign,
  ``u = -K x``).

Examples
--------
>>> A = np.array([[[1.0, 1.0], [0.0, 1.0]], [[0.5, 0.0], [0.0, 2.0]]])
>>> B = np.array([[[0.0], [1.0]], [[1.0], [1.0]]])
>>> X, ok = dare_stack(A, B, 1.0, 1.0)
>>> K = lqr_gains(A, B, X, 1.0)
>>> bool(ok.all()), bool((spectral_radii(A - B @ K) < 1).all())
(True, True)
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "spectral_radii",
    "pbh_full_rank",
    "regulator_stack",
    "dare_stack",
    "lqr_gains",
]

Array = np.ndarray


def _T(M: Array) -> Array:
    return np.swapaxes(M, -1, -2)


def _finite_models(*arrays: Array) -> Array:
    """``(G,)`` mask of the models whose every entry in ``arrays`` is finite."""
    G = arrays[0].shape[0]
    ok = np.ones(G, dtype=bool)
    if G == 0:
        return ok
    for a in arrays:
        ok &= np.isfinite(a.reshape(G, -1)).all(axis=1)
    return ok


def _solve_each(M: Array, R: Array) -> tuple[Array, Array]:
    """``solve(M_g, R_g)`` for every ``g``; a singular (or non-finite) ``M_g`` gives NaN.

    Returns the solutions and the ``(G,)`` mask of the models that were solved.
    """
    ok = _finite_models(M, R)
    out = np.full(R.shape, np.nan)
    if ok.all():
        try:
            return np.linalg.solve(M, R), ok
        except np.linalg.LinAlgError:
            pass
    elif ok.any():
        try:
            out[ok] = np.linalg.solve(M[ok], R[ok])
            return out, ok
        except np.linalg.LinAlgError:
            pass
    for g in np.flatnonzero(ok):  # a singular matrix in the stack: find it, solve the rest
        try:
            out[g] = np.linalg.solve(M[g], R[g])
        except np.linalg.LinAlgError:
            ok[g] = False
    return out, ok


def spectral_radii(M: Array) -> Array:
    """``rho(M_g) = max |eig(M_g)|`` for a stack ``(G, n, n)``; NaN where ``M_g`` is not finite.

    Examples
    --------
    >>> spectral_radii(np.array([[[0.5, 1.0], [0.0, -0.9]], [[np.inf, 0.0], [0.0, 1.0]]]))
    array([0.9, nan])
    """
    M = np.asarray(M, dtype=float)
    G = M.shape[0]
    out = np.full(G, np.nan)
    if M.shape[-1] == 0:
        out[:] = 0.0
        return out
    ok = _finite_models(M)
    if ok.any():
        out[ok] = np.abs(np.linalg.eigvals(M[ok])).max(axis=-1)
    return out


def pbh_full_rank(A: Array, M: Array, side: str, schur_tol: float) -> Array:
    """PBH test per model: ``rank [A - lambda I, M] = n`` (``side="right"``) or
    ``rank [A - lambda I; M] = n`` (``side="below"``) for every eigenvalue
    ``|lambda| >= 1 - schur_tol`` of ``A`` (Assumption 2).

    The rank is ``matrix_rank`` with tolerance ``1e-9 max(1, ||test||_F)``, as in
    :func:`predsync.theory.design.is_stabilizable`. Models with non-finite data fail.

    Examples
    --------
    >>> A = np.array([[[2.0, 0.0], [0.0, 0.5]]] * 2)
    >>> pbh_full_rank(A, np.array([[[1.0], [0.0]], [[0.0], [1.0]]]), "right", 1e-9)
    array([ True, False])
    """
    A = np.asarray(A, dtype=float)
    M = np.asarray(M, dtype=float)
    G, n = A.shape[0], A.shape[1]
    ok = _finite_models(A, M)
    if not ok.any() or n == 0:
        return ok
    lam = np.full((G, n), np.nan, dtype=complex)
    lam[ok] = np.linalg.eigvals(A[ok])
    g, k = np.nonzero(np.abs(lam) >= 1.0 - schur_tol)  # NaN compares False
    if g.size == 0:
        return ok
    blk = A[g].astype(complex) - lam[g, k][:, None, None] * np.eye(n)
    test = np.concatenate([blk, M[g]], axis=2 if side == "right" else 1)
    sv = np.linalg.svd(test, compute_uv=False)  # (P, n), descending
    tol = 1e-9 * np.maximum(1.0, np.linalg.norm(test, axis=(1, 2)))
    full = sv[:, n - 1] > tol
    bad = np.zeros(G, dtype=bool)
    np.logical_or.at(bad, g, ~full)
    return ok & ~bad


def regulator_stack(
    A: Array, B: Array, C: Array, S: Array, F: Array, *, condition: bool = False
) -> tuple[Array, ...]:
    """The regulator equations (4) ``X S = A X + B U``, ``0 = C X + F`` for a stack of models.

    One linear system per model in ``(vec X, vec U)`` (column-major ``vec``, Kronecker
    products as in :func:`predsync.theory.design.solve_regulator`), square when ``m = p``. A model
    is
    *settled* when its system is square and of full rank (``matrix_rank``'s tolerance: the
    solution is unique) and the residual of both equations is within
    :func:`~predsync.theory.design.solve_regulator`'s tolerance; every other model is left to that
    function.

    Returns
    -------
    X : (G, n, q) array
    U : (G, m, q) array
    residual : (G,) array
        ``max(|X S - A X - B U|, |C X + F|)``.
    settled : (G,) bool array
    cond : (G,) array
        With ``condition=True``: the 2-norm condition number of each model's system
        (:func:`predsync.theory.wellposed.regulator_condition`; ``nan`` where not computed).

    Examples
    --------
    >>> X, U, res, ok = regulator_stack([[[0.5]]], [[[1.0]]], [[[1.0]]], [[1.0]], [[-1.0]])
    >>> X[0], U[0], bool(ok[0])
    (array([[1.]]), array([[0.5]]), True)
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    S = np.atleast_2d(np.asarray(S, dtype=float))
    F = np.atleast_2d(np.asarray(F, dtype=float))
    G, n, m, p, q = A.shape[0], A.shape[1], B.shape[2], C.shape[1], S.shape[0]
    X = np.full((G, n, q), np.nan)
    U = np.full((G, m, q), np.nan)
    res = np.full(G, np.nan)
    settled = np.zeros(G, dtype=bool)
    cond = np.full(G, np.nan)
    out = (X, U, res, settled, cond) if condition else (X, U, res, settled)
    nx, nu, nr = n * q, m * q, p * q
    if nr != nu or G == 0:  # not square (m != p): least squares, model by model
        return out
    dim = nx + nu
    M = np.zeros((G, dim, dim))
    M[:, :nx, :nx] = np.kron(S.T, np.eye(n))
    for b in range(q):
        r = slice(b * n, (b + 1) * n)
        M[:, r, r] -= A
        M[:, r, nx + b * m : nx + (b + 1) * m] = -B
        M[:, nx + b * p : nx + (b + 1) * p, r] = C
    rhs = np.concatenate([np.zeros(nx), -F.reshape(-1, order="F")])
    finite = _finite_models(M)
    sv = np.full((G, dim), np.nan)
    if finite.any():
        sv[finite] = np.linalg.svd(M[finite], compute_uv=False)
    # numpy's matrix_rank: singular values above S_max * max(M, N) * eps
    full = sv[:, -1] > sv[:, 0] * dim * np.finfo(float).eps  # NaN compares False
    with np.errstate(divide="ignore", invalid="ignore"):
        cond[finite] = np.where(sv[finite, -1] > 0, sv[finite, 0] / sv[finite, -1], np.inf)
    if not full.any():
        return out
    sol, solved = _solve_each(M[full], np.broadcast_to(rhs, (int(full.sum()), dim))[..., None])
    idx = np.flatnonzero(full)[solved]
    sol = sol[solved, :, 0]
    # column-major unvec: vec(X)[b n + r] = X[r, b]
    Xs = _T(sol[:, :nx].reshape(-1, q, n))
    Us = _T(sol[:, nx:].reshape(-1, q, m))
    with np.errstate(over="ignore", invalid="ignore"):
        r1 = np.abs(Xs @ S - A[idx] @ Xs - B[idx] @ Us).reshape(idx.size, -1).max(axis=1)
        r2 = np.abs(C[idx] @ Xs + F).reshape(idx.size, -1).max(axis=1)
        rs = np.maximum(r1, r2)
        scale = 1.0 + max(np.abs(F).max(initial=0.0), np.abs(S).max(initial=0.0))
        bound = 1e-8 * scale * (1.0 + np.abs(sol).max(axis=1))
        good = np.isfinite(rs) & (rs <= bound)
    X[idx], U[idx], res[idx] = Xs, Us, rs
    settled[idx[good]] = True
    return out


def dare_stack(
    A: Array,
    B: Array,
    q_weight: float,
    r_weight: float,
    *,
    tol: float = 1e-12,
    maxiter: int = 64,
) -> tuple[Array, Array]:
    """Stabilising solutions of ``X = A^T X A - A^T X B (R + B^T X B)^{-1} B^T X A + Q`` with
    ``Q = q_weight I``, ``R = r_weight I``, for a stack of models, by doubling (SDA).

    With ``G_0 = B R^{-1} B^T``, ``H_0 = Q``, ``A_0 = A`` and ``W_k = I + G_k H_k``::

        A_{k+1} = A_k W_k^{-1} A_k
        G_{k+1} = G_k + A_k W_k^{-1} G_k A_k^T
        H_{k+1} = H_k + A_k^T H_k W_k^{-1} A_k

    ``H_k -> X``. A model stops when ``||H_{k+1} - H_k||_F <= tol ||H_{k+1}||_F`` (quadratic
    convergence: the remaining error is then far below round-off) and is *converged* when,
    in addition, the residual of the equation is at most ``1e-9 max(1, ||X||_F)``.
    Models that do not converge within ``maxiter`` doublings (a closed loop with modes on the
    unit circle), meet a singular ``W_k`` or overflow are marked not converged.

    Returns
    -------
    X : (G, n, n) array
        NaN where not converged.
    converged : (G,) bool array

    Examples
    --------
    >>> from scipy.linalg import solve_discrete_are
    >>> A = np.array([[[1.1, 0.3], [0.0, 0.8]]]); B = np.array([[[0.0], [1.0]]])
    >>> X, ok = dare_stack(A, B, 2.0, 0.5)
    >>> bool(np.allclose(X[0], solve_discrete_are(A[0], B[0], 2 * np.eye(2), 0.5 * np.eye(1))))
    True
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    G, n = A.shape[0], A.shape[1]
    X = np.full((G, n, n), np.nan)
    conv = np.zeros(G, dtype=bool)
    if G == 0:
        return X, conv
    eye = np.eye(n)
    idx = np.flatnonzero(_finite_models(A, B))
    with np.errstate(over="ignore", invalid="ignore"):
        Ak = A[idx]
        Gk = B[idx] @ _T(B[idx]) / r_weight
        Hk = np.broadcast_to(q_weight * eye, (idx.size, n, n)).copy()
        for _ in range(maxiter):
            if idx.size == 0:
                break
            W = eye + Gk @ Hk
            Y, ok = _solve_each(W, np.concatenate([Ak, Gk], axis=2))
            WiA, WiG = Y[..., :n], Y[..., n:]
            A_new = Ak @ WiA
            G_new = Gk + Ak @ WiG @ _T(Ak)
            H_new = Hk + _T(Ak) @ Hk @ WiA
            G_new = 0.5 * (G_new + _T(G_new))
            H_new = 0.5 * (H_new + _T(H_new))
            ok &= _finite_models(A_new, G_new, H_new)
            dH = np.linalg.norm(H_new - Hk, axis=(1, 2))
            done = ok & (dH <= tol * np.linalg.norm(H_new, axis=(1, 2)))
            X[idx[done]] = H_new[done]
            conv[idx[done]] = True
            keep = ok & ~done
            idx, Ak, Gk, Hk = idx[keep], A_new[keep], G_new[keep], H_new[keep]
        # one Newton step on the converged models (the doubling's rounding errors grow with
        # ||G|| ||H||), then the residual of the equation, per model
        c = np.flatnonzero(conv)
        if c.size:
            Xc, Ac, Bc = X[c], A[c], B[c]
            if n <= _NEWTON_MAX_N:
                Xc = _newton_step(Ac, Bc, Xc, q_weight, r_weight)
            R_res, K = _dare_residual(Ac, Bc, Xc, q_weight, r_weight)
            rn = np.linalg.norm(R_res, axis=(1, 2))
            good = np.isfinite(rn) & (rn <= 1e-9 * np.maximum(1.0, np.linalg.norm(Xc, axis=(1, 2))))
            good &= _finite_models(K)
            X[c] = Xc
            X[c[~good]] = np.nan
            conv[c[~good]] = False
    return X, conv


#: states up to which :func:`dare_stack` refines by a Newton step (an n^2 x n^2 solve per model)
_NEWTON_MAX_N = 12


def _dare_residual(
    A: Array, B: Array, X: Array, q_weight: float, r_weight: float
) -> tuple[Array, Array]:
    """``A^T X A - X - A^T X B K + Q`` with ``K = lqr_gains(A, B, X)``, and ``K``."""
    K = lqr_gains(A, B, X, r_weight)
    AtX = _T(A) @ X
    return AtX @ A - X - AtX @ B @ K + q_weight * np.eye(A.shape[1]), K


def _newton_step(A: Array, B: Array, X: Array, q_weight: float, r_weight: float) -> Array:
    """``X + D`` with ``A_c^T D A_c - D = -F(X)``, ``A_c = A - B K``: Newton's step on the
    Riccati equation ``F(X) = 0`` (its derivative at ``X`` is ``D -> A_c^T D A_c - D``)."""
    G, n = A.shape[0], A.shape[1]
    R_res, K = _dare_residual(A, B, X, q_weight, r_weight)
    AcT = _T(A - B @ K)
    # row-major vec: vec(A_c^T D A_c) = (A_c^T kron A_c^T) vec(D)
    M = np.einsum("gij,gkl->gikjl", AcT, AcT).reshape(G, n * n, n * n) - np.eye(n * n)
    D, ok = _solve_each(M, -R_res.reshape(G, n * n, 1))
    D = D.reshape(G, n, n)
    out = X.copy()
    out[ok] += 0.5 * (D[ok] + _T(D[ok]))
    return out


def lqr_gains(A: Array, B: Array, X: Array, r_weight: float) -> Array:
    """``K_g = (R + B_g^T X_g B_g)^{-1} B_g^T X_g A_g`` with ``R = r_weight I`` (``u = -K x``).

    NaN for a model whose ``R + B^T X B`` is singular or not finite.

    Examples
    --------
    >>> lqr_gains(np.array([[[2.0]]]), np.array([[[1.0]]]), np.array([[[4.0]]]), 1.0)
    array([[[1.6]]])
    """
    m = B.shape[2]
    BtX = _T(B) @ X
    K, _ = _solve_each(r_weight * np.eye(m) + BtX @ B, BtX @ A)
    return K
