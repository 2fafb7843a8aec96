"""EDMD / Koopman models of the SIR regions (Section 6.2 and its Remark).

Dictionaries (the paper's ``D_sigma``, stacked in the paper's order)::

    psi_r = [i, r, s, s i, s r, i r, s^2, i^2, r^2]                   N_r = 9
    psi_u = [i, r, s, s i, s r, i r, s^2, i^2, r^2, s ubar, ubar]     N_u = 11

with ``s = 1 - i - r``. Snapshot matrices ``Y = [psi(zeta(1)) .. psi(zeta(m-1))]`` and
``Y+ = [psi(zeta+(1)) ..]``, ``zeta_r+(k) = x_r(k+1)``, ``zeta_u+(k) = (x_u(k+1), 0)``
(the KIC operator sends the input to ``ubar_0 = 0``); several trajectories are
concatenated column-wise (the Remark). ``K = Y+ Y^dagger`` through the SVD
``Y = U S V^H``, ``K = Y+ V_q S_q^{-1} U_q^H`` truncated to rank ``q``.

Why truncation is needed: ``s = 1 - i - r`` makes the dictionary linearly dependent
(``s i = i - i^2 - i r``, ``s r = r - i r - r^2``, ``s^2 = s - i - r + i^2 + 2 i r + r^2``),
so ``psi_r`` spans only 6 functions and ``psi_u`` 8; the trailing singular values of
``Y`` are round-off and the untruncated pseudoinverse amplifies it.

A consequence worth knowing: the Euler maps (36)-(39) are *in the span* of the
dictionary (``i_r(k+1) = (1 - h gamma_r) i + h beta_r (1 - m_ru) (s i)``, etc.), so
the first two rows of ``K_r`` and ``K_u`` are exact and the re-lifted prediction
reproduces the nonlinear model up to round-off. Pure linear propagation is not
exact: the quadratic observables evolve into quartic ones, outside the span.

Matrices (paper notation): ``A_r = K_r`` (9x9), ``C_r = [I_2 | 0]`` (2x9);
``K_u = [[A_u, B_u], [0, 0]]`` with ``A_u`` 10x10, ``B_u`` 10x1, ``C_u = [I_2 | 0]`` (2x10),
eqs. (42)-(45) (labels ``equ:Koopman_r`` .. ``equ:Koopman_u_o``; numbering assumes
(36)-(39) for ``equ:SIR_ir`` .. ``equ:SIR_ru`` and (40)-(41) for the compact form).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.sir.model import (
    SIRParams,
    SIRTrajectory,
    delayed_input,
    simulate_rural,
    simulate_urban,
)

__all__ = [
    "RURAL_OBSERVABLES",
    "URBAN_OBSERVABLES",
    "PREDICTORS",
    "FIT_DATA",
    "lift_rural",
    "lift_urban",
    "snapshot_matrices",
    "EDMDFit",
    "edmd",
    "SIRKoopman",
    "fit_sir_koopman",
    "training_trajectories",
]

Array = np.ndarray

RURAL_OBSERVABLES: tuple[str, ...] = ("i", "r", "s", "s*i", "s*r", "i*r", "s^2", "i^2", "r^2")
URBAN_OBSERVABLES: tuple[str, ...] = (*RURAL_OBSERVABLES, "s*ubar", "ubar")

#: Ways to propagate a Koopman model: re-lift every step (the Remark) or pure linear.
PREDICTORS: tuple[str, ...] = ("relift", "linear")

#: Data the Koopman models are fitted on (see :func:`training_trajectories`).
FIT_DATA: tuple[str, ...] = ("single", "multi", "heldout")


def _check_choice(field: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise PredsyncError(f"sir.{field}: expected one of {', '.join(choices)}; got {value!r}")
    return value


def lift_rural(i: Array | float, r: Array | float) -> Array:
    """Rural dictionary ``psi_r(i, r)`` (9 observables, paper order).

    Parameters
    ----------
    i, r : float or array of any shape

    Returns
    -------
    (9, ...) array

    Examples
    --------
    >>> lift_rural(0.5, 0.25).tolist()
    [0.5, 0.25, 0.25, 0.125, 0.0625, 0.125, 0.0625, 0.25, 0.0625]
    """
    i, r = np.broadcast_arrays(np.asarray(i, float), np.asarray(r, float))
    s = 1.0 - i - r
    return np.stack([i, r, s, s * i, s * r, i * r, s * s, i * i, r * r])


def lift_urban(i: Array | float, r: Array | float, u: Array | float) -> Array:
    """Urban dictionary ``psi_u(i, r, ubar)`` (11 observables: ``psi_r`` then ``s ubar, ubar``).

    Examples
    --------
    >>> lift_urban(0.5, 0.25, 0.1)[-2:].round(6).tolist()
    [0.025, 0.1]
    """
    i, r, u = np.broadcast_arrays(np.asarray(i, float), np.asarray(r, float), np.asarray(u, float))
    base = lift_rural(i, r)
    return np.concatenate([base, np.stack([base[2] * u, u])])


def snapshot_matrices(trajectories: Sequence[SIRTrajectory], region: str) -> tuple[Array, Array]:
    """Lifted snapshot matrices ``(Y, Y+)`` of one region, trajectories concatenated.

    Parameters
    ----------
    trajectories : sequence of SIRTrajectory
        One or several runs (the Remark); each contributes its ``K`` pairs
        ``(zeta(k), zeta+(k))``, ``k = 0..K-1``.
    region : {"rural", "urban"}
        Rural: ``zeta = x_r``, ``zeta+ = x_r(k+1)``. Urban: ``zeta = (x_u, ubar)``,
        ``zeta+ = (x_u(k+1), 0)`` (KIC: the input is supplied, not predicted).

    Returns
    -------
    Y, Yp : (N, m) arrays, ``N = 9`` (rural) or 11 (urban)

    Examples
    --------
    >>> from predsync.sir.model import simulate
    >>> Y, Yp = snapshot_matrices([simulate(SIRParams(T=1.0))], "urban")
    >>> Y.shape, bool(np.all(Yp[-2:] == 0))
    ((11, 100), True)
    """
    _check_choice("region", region, ("rural", "urban"))
    if len(trajectories) == 0:
        raise PredsyncError("sir.trajectories: expected at least one trajectory, got none")
    Ys, Yps = [], []
    for tr in trajectories:
        if region == "rural":
            Ys.append(lift_rural(tr.i_r[:-1], tr.r_r[:-1]))
            Yps.append(lift_rural(tr.i_r[1:], tr.r_r[1:]))
        else:
            Ys.append(lift_urban(tr.i_u[:-1], tr.r_u[:-1], tr.u[:-1]))
            Yps.append(lift_urban(tr.i_u[1:], tr.r_u[1:], 0.0))
    return np.concatenate(Ys, axis=1), np.concatenate(Yps, axis=1)


@dataclass(frozen=True, eq=False)
class EDMDFit:
    """An EDMD fit ``K = Y+ V_q S_q^{-1} U_q^H``.

    Attributes
    ----------
    K : (N, N) array
    singular_values : (N,) array
        All singular values of ``Y`` (descending), before truncation.
    rank : int
        Truncation rank ``q`` used.
    observables : tuple of str
    residual : float
        Relative training residual ``||Y+ - K Y||_F / ||Y+||_F``.
    n_snapshots : int
    """

    K: Array
    singular_values: Array
    rank: int
    observables: tuple[str, ...]
    residual: float
    n_snapshots: int


def edmd(
    Y: Array,
    Yp: Array,
    rank: int | None = None,
    rtol: float = 1e-8,
    observables: tuple[str, ...] = (),
    field: str = "rank",
) -> EDMDFit:
    """Least-squares Koopman matrix ``K = Y+ Y^dagger`` through a rank-truncated SVD.

    Parameters
    ----------
    Y, Yp : (N, m) arrays
        Snapshot matrices (:func:`snapshot_matrices`).
    rank : int, optional
        Truncation rank ``1 <= rank <= min(N, m)``. Default: the number of singular values
        ``> rtol * sigma_max``.
    rtol : float
        Relative threshold for the automatic rank.
    observables : tuple of str
        Names recorded on the fit.
    field : str
        Name of the option in error messages (e.g. ``rank_rural``).

    Returns
    -------
    EDMDFit

    Examples
    --------
    >>> from predsync.sir.model import simulate
    >>> runs = training_trajectories(SIRParams(T=5.0), "multi", n_traj=3)
    >>> fit = edmd(*snapshot_matrices(runs, "rural"))
    >>> fit.rank, fit.singular_values.shape  # 9 observables span 6 functions
    (6, (9,))
    """
    Y = np.asarray(Y, float)
    Yp = np.asarray(Yp, float)
    if Y.ndim != 2 or Y.shape != Yp.shape:
        raise PredsyncError(
            f"sir.snapshots: expected Y and Y+ of the same 2-D shape, got {Y.shape} and {Yp.shape}"
        )
    U, S, Vh = np.linalg.svd(Y, full_matrices=False)
    if rank is None:
        if not rtol > 0:
            raise PredsyncError(f"sir.rtol: expected rtol > 0, got {rtol!r}")
        rank = int(np.sum(S > rtol * S[0])) if S[0] > 0 else 0
        if rank == 0:
            raise PredsyncError("sir.snapshots: expected nonzero data, got all-zero Y")
    elif isinstance(rank, bool) or not isinstance(rank, int | np.integer):
        raise PredsyncError(f"sir.{field}: expected an integer, got {rank!r}")
    elif not 1 <= rank <= S.size:
        raise PredsyncError(f"sir.{field}: expected 1 <= rank <= {S.size}, got {rank}")
    elif S[rank - 1] <= 0:
        raise PredsyncError(f"sir.{field}: singular value {rank} is zero; use a smaller rank")
    q = int(rank)
    K = (Yp @ Vh[:q].T) @ (U[:, :q] / S[:q]).T
    resid = float(np.linalg.norm(Yp - K @ Y) / max(np.linalg.norm(Yp), np.finfo(float).tiny))
    return EDMDFit(
        K=K,
        singular_values=S,
        rank=q,
        observables=tuple(observables),
        residual=resid,
        n_snapshots=int(Y.shape[1]),
    )


@dataclass(frozen=True, eq=False)
class SIRKoopman:
    """Koopman models of both regions with the paper's matrices and the two predictors.

    Propagation (``method``):

    * ``"relift"`` (the Remark): ``x(k+1) = C K psi(x(k))``, then re-evaluate ``psi``.
    * ``"linear"``: ``X(k+1) = A X(k)`` (rural, eq. (42)) and
      ``X(k+1) = A_u X(k) + B_u ubar(k)`` (urban, eq. (44)) without re-lifting. For the
      urban region the *input* observables are supplied, not predicted (the KIC operator
      maps the input to ``ubar_0 = 0``, so the ``s ubar`` row of ``K_u`` is zero): after
      each step the entry ``s ubar`` of ``X`` is set to (propagated ``s``) x ``ubar(k+1)``.
      Taking the paper's ``X_u(k+1) = A_u X_u(k) + B_u ubar(k)`` literally would zero that
      entry and drop the bilinear coupling ``s_u ubar`` altogether.
    """

    rural: EDMDFit
    urban: EDMDFit

    @property
    def A_r(self) -> Array:
        """``A_r = K_r`` (9x9), eq. (42)."""
        return self.rural.K

    @property
    def C_r(self) -> Array:
        """``C_r = [I_2 | 0_{2x7}]``, eq. (43)."""
        return np.eye(2, len(RURAL_OBSERVABLES))

    @property
    def A_u(self) -> Array:
        """``A_u`` (10x10): upper-left block of ``K_u``."""
        return self.urban.K[:-1, :-1]

    @property
    def B_u(self) -> Array:
        """``B_u`` (10x1): last column of ``K_u`` without its last row."""
        return self.urban.K[:-1, -1:]

    @property
    def C_u(self) -> Array:
        """``C_u = [I_2 | 0_{2x8}]``, eq. (45)."""
        return np.eye(2, len(URBAN_OBSERVABLES) - 1)

    def predict_rural(
        self, i: Array, r: Array, steps: int, method: str = "relift"
    ) -> tuple[Array, Array]:
        """Predict the rural state ``steps`` ahead from *every* given start state at once.

        Bulk computation: ``"linear"`` applies ``C_r A_r^steps`` to all lifted states in
        one product; ``"relift"`` steps all start states together as one vectorized batch
        (``steps`` numpy steps, whatever the number of start states).

        Parameters
        ----------
        i, r : (M,) arrays
            Rural states ``x_r(j)`` at the start times.
        steps : int
            Prediction horizon (``tau`` for the delay compensation).
        method : {"relift", "linear"}

        Returns
        -------
        i_hat, r_hat : (M,) arrays

        Examples
        --------
        >>> from predsync.sir.model import simulate
        >>> p = SIRParams(T=5.0)
        >>> tr = simulate(p)
        >>> km = fit_sir_koopman([tr])
        >>> i_hat, _ = km.predict_rural(tr.i_r[:10], tr.r_r[:10], 100)
        >>> bool(np.max(np.abs(i_hat - tr.i_r[100:110])) < 1e-9)
        True
        """
        _check_choice("predictor", method, PREDICTORS)
        steps = int(steps)
        if steps < 0:
            raise PredsyncError(f"sir.steps: expected steps >= 0, got {steps}")
        i = np.asarray(i, float)
        r = np.asarray(r, float)
        if method == "linear":
            X = np.linalg.matrix_power(self.A_r, steps) @ lift_rural(i, r).reshape(9, -1)
            return X[0].reshape(i.shape), X[1].reshape(i.shape)
        K2 = self.rural.K[:2]
        for _ in range(steps):
            nxt = K2 @ lift_rural(i, r).reshape(9, -1)
            i, r = nxt[0].reshape(i.shape), nxt[1].reshape(i.shape)
        return i, r

    def rollout_rural(
        self, i0: float, r0: float, n_steps: int, method: str = "relift"
    ) -> tuple[Array, Array]:
        """Rural trajectory of the Koopman model from ``x_r(0)``, eqs. (42)-(43).

        Returns
        -------
        i, r : (n_steps + 1,) arrays

        Examples
        --------
        >>> from predsync.sir.model import simulate
        >>> tr = simulate(SIRParams(T=5.0))
        >>> i, r = fit_sir_koopman([tr]).rollout_rural(0.5, 0.0, 500, "linear")
        >>> bool(np.max(np.abs(i - tr.i_r[:501])) < 1e-2)
        True
        """
        _check_choice("predictor", method, PREDICTORS)
        out = np.empty((n_steps + 1, 2))
        if method == "linear":
            X = lift_rural(i0, r0)
            for k in range(n_steps + 1):
                out[k] = X[:2]
                X = self.A_r @ X
        else:
            x = np.array([i0, r0], float)
            out[0] = x
            K2 = self.rural.K[:2]
            for k in range(n_steps):
                x = K2 @ lift_rural(x[0], x[1])
                out[k + 1] = x
        return out[:, 0].copy(), out[:, 1].copy()

    def rollout_urban(
        self, u: Array, i0: float, r0: float, method: str = "relift"
    ) -> tuple[Array, Array]:
        """Urban trajectory of the Koopman model driven by ``u``, eqs. (44)-(45).

        Parameters
        ----------
        u : (K,) array
            ``u[k] = ubar(k)``, the input used at step ``k``.

        Returns
        -------
        i, r : (K + 1,) arrays

        Examples
        --------
        >>> from predsync.sir.model import simulate
        >>> tr = simulate(SIRParams(T=20.0))
        >>> i, r = fit_sir_koopman([tr]).rollout_urban(tr.u[:-1], 0.2, 0.0)
        >>> bool(np.max(np.abs(i - tr.i_u)) < 1e-9)
        True
        """
        _check_choice("predictor", method, PREDICTORS)
        u = np.asarray(u, float)
        out = np.empty((u.shape[0] + 1, 2))
        out[0] = i0, r0
        if method == "linear":
            A, B = self.A_u, self.B_u[:, 0]
            X = lift_urban(i0, r0, u[0] if u.size else 0.0)[:-1]
            for k in range(u.shape[0]):
                X = A @ X + B * u[k]
                # input observable supplied with the next input (see class docstring)
                X[-1] = X[2] * (u[k + 1] if k + 1 < u.shape[0] else 0.0)
                out[k + 1] = X[:2]
        else:
            K2 = self.urban.K[:2]
            x = np.array([i0, r0], float)
            for k in range(u.shape[0]):
                x = K2 @ lift_urban(x[0], x[1], u[k])
                out[k + 1] = x
        return out[:, 0].copy(), out[:, 1].copy()


def fit_sir_koopman(
    trajectories: Sequence[SIRTrajectory],
    rank_rural: int | None = None,
    rank_urban: int | None = None,
    rtol: float = 1e-8,
) -> SIRKoopman:
    """Fit both regions' Koopman models by EDMD on one or several trajectories.

    Parameters
    ----------
    trajectories : sequence of SIRTrajectory
        Training runs; their snapshot pairs are concatenated (the Remark).
    rank_rural, rank_urban : int, optional
        Explicit SVD truncation ranks; default automatic (``rtol``). The dictionaries span
        at most 6 (rural) and 8 (urban) functions (module docstring); a single
        trajectory can be closer to degenerate still and give a lower automatic rank.
    rtol : float

    Returns
    -------
    SIRKoopman

    Examples
    --------
    >>> from predsync.sir.model import simulate
    >>> km = fit_sir_koopman([simulate(SIRParams(T=20.0))])
    >>> km.A_r.shape, km.A_u.shape, km.B_u.shape, km.C_u.shape, km.rural.rank, km.urban.rank
    ((9, 9), (10, 10), (10, 1), (2, 10), 4, 8)
    """
    rural = edmd(
        *snapshot_matrices(trajectories, "rural"),
        rank=rank_rural,
        rtol=rtol,
        observables=RURAL_OBSERVABLES,
        field="rank_rural",
    )
    urban = edmd(
        *snapshot_matrices(trajectories, "urban"),
        rank=rank_urban,
        rtol=rtol,
        observables=URBAN_OBSERVABLES,
        field="rank_urban",
    )
    return SIRKoopman(rural=rural, urban=urban)


def training_trajectories(
    p: SIRParams, fit_data: str = "single", n_traj: int = 20, seed: int = 0
) -> list[SIRTrajectory]:
    """Training runs for EDMD.

    Every run is the paper's uncompensated loop (``ubar(k) = i_r(k - tau)``, 0 before
    ``tau``) over ``p.T``; they differ only in initial states.

    Parameters
    ----------
    p : SIRParams
    fit_data : {"single", "multi", "heldout"}
        ``"single"``: one run from the paper's initial state (the Remark: "we use data from
        a single trajectory"). ``"multi"``: that run plus ``n_traj`` runs from random
        initial states (uniform on ``{i + r <= 1}`` per region, seeded). ``"heldout"``: the
        ``n_traj`` random runs only, so the paper's run is out of sample.
    n_traj : int
        Number of random runs (``"multi"``, ``"heldout"``).
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    list of SIRTrajectory

    Examples
    --------
    >>> len(training_trajectories(SIRParams(T=1.0), "multi", n_traj=3))
    4
    """
    _check_choice("fit_data", fit_data, FIT_DATA)
    if isinstance(n_traj, bool) or not isinstance(n_traj, int | np.integer) or n_traj < 1:
        raise PredsyncError(f"sir.n_traj: expected an integer >= 1, got {n_traj!r}")
    from predsync.sir.model import simulate

    runs: list[SIRTrajectory] = []
    if fit_data in ("single", "multi"):
        runs.append(simulate(p))
    if fit_data in ("multi", "heldout"):
        rng = np.random.default_rng(seed)
        xr = rng.dirichlet(np.ones(3), size=n_traj)  # (s, i, r) uniform on the simplex
        xu = rng.dirichlet(np.ones(3), size=n_traj)
        i_r, r_r = simulate_rural(p, xr[:, 1], xr[:, 2])
        u = delayed_input(i_r, p.tau, 0.0)
        i_u, r_u = simulate_urban(p, u[:-1], xu[:, 1], xu[:, 2])
        t = p.h * np.arange(p.n_steps + 1)
        for n in range(n_traj):
            runs.append(
                SIRTrajectory(
                    t=t, i_r=i_r[:, n], r_r=r_r[:, n], i_u=i_u[:, n], r_u=r_u[:, n], u=u[:, n]
                )
            )
    return runs
