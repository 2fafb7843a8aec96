"""The plants the agents really drive: saturation, disturbance, noise and model mismatch.

The paper's closed loop drives each agent's design model ``x(k+1) = A x + B u``, measured
exactly. An agent's ``plant`` table (:class:`predsync.scenario.specs.PlantSpec`,
docs/engine.md#plants) makes its plant differ from that model, in any combination:

* **model mismatch** -- the true ``A_p``, ``B_p`` (given, in the agent's own time, or a
  seeded relative ``perturbation`` of every entry of the model: ``A_p = A o (1 + d)``,
  ``d`` uniform in ``[-p, p]`` entry by entry; of ``A_c``, ``B_c`` for a continuous agent,
  then discretized by the same zero-order hold);
* **actuator saturation** -- the plant receives ``sat(u) = clip(u, -u_max, u_max)``;
* **input disturbance** -- ``w(k) = disturbance_bias + disturbance * n(k)``, ``n(k)`` white
  standard normal, held over the period, added after the saturation;
* **measurement noise** -- the controller measures ``x(k) + noise * n(k)`` (state feedback)
  or ``C x(k) + noise * n(k)`` (output feedback).

So ``x(k+1) = A_p x(k) + B_p (sat(u(k)) + w(k))``; the regulated output ``e = C x + F v`` is
the true one. The controller's input ``u`` (what the node computes, also what its Luenberger
observer uses) and the applied input ``u_applied = sat(u) + w`` are both recorded. Every
draw is seeded (the agent's ``seed``, default 0, and its number: PCG64 of
``(seed, i, stream)``) and made once per run, before it starts (:class:`Plants`), so both
engines and the live runtime see the same numbers.

The distributed observers ``xi_i`` and the predictions never see a plant: Lemma 1's
exactness (``prediction_exact_from <= T_i``) and the observers' convergence hold as before;
only the tracking ``e_i`` changes (docs/engine.md#plants).
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.scenario.model import Scenario
from predsync.scenario.timebase import zoh

__all__ = ["Plants", "STREAMS"]

#: the random streams of an agent's plant, in the order they are drawn
STREAMS: dict[str, int] = {"perturbation": 0, "disturbance": 1, "noise": 2}

Array = np.ndarray


def _rng(seed: int, i: int, stream: str) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, i, STREAMS[stream]])))


class Plants:
    """The plants of one run of ``steps`` steps (module docstring), drawn once.

    Parameters
    ----------
    scenario : Scenario
    steps : int
        ``K``: the sequences have ``K + 1`` rows (``k = 0..K``).

    Attributes
    ----------
    ideal : bool
        No agent's plant differs from its model (the engines then take their plain path).

    Examples
    --------
    >>> from dataclasses import replace
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.scenario.specs import PlantSpec
    >>> sc = paper_example(steps=5)
    >>> ags = list(sc.agents); ags[0] = replace(ags[0], plant=PlantSpec(u_max=0.5, seed=1))
    >>> pl = Plants(replace(sc, agents=tuple(ags)), 5)
    >>> pl.ideal, pl.applied(1, 0, np.array([2.0])), pl.applied(2, 0, np.array([2.0]))
    (False, array([0.5]), array([2.]))
    """

    def __init__(self, scenario: Scenario, steps: int) -> None:
        self.scenario = scenario
        self.steps = int(steps)
        self.specs = [ag.plant for ag in scenario.agents]
        self.ideal = all(p is None for p in self.specs)
        self._noise: dict[tuple[int, str], Array | None] = {}

    # -- the models ----------------------------------------------------------------------
    @cached_property
    def models(self) -> list[tuple[Array, Array, Array | None, Array | None]]:
        """Per agent ``(A_p, B_p, A_c_p, B_c_p)``: the true discrete model and, for a continuous
        agent, the true continuous one (``None`` for a discrete agent)."""
        out = []
        dt = self.scenario.dt
        for i, (ag, spec) in enumerate(zip(self.scenario.agents, self.specs, strict=True), 1):
            A, B, A_c, B_c = ag.A, ag.B, ag.A_c, ag.B_c
            if spec is not None and spec.mismatch:
                cont = A_c is not None
                A0 = np.asarray(A_c if cont else A, dtype=float)
                B0 = np.asarray(B_c if cont else B, dtype=float)
                if spec.perturbation:
                    rng = _rng(spec.seed or 0, i, "perturbation")
                    p = float(spec.perturbation)
                    A1 = A0 * (1.0 + rng.uniform(-p, p, size=A0.shape))
                    B1 = B0 * (1.0 + rng.uniform(-p, p, size=B0.shape))
                else:
                    A1 = A0 if spec.A is None else spec.A
                    B1 = B0 if spec.B is None else spec.B
                if cont:
                    A_c, B_c = A1, B1
                    A, B = zoh(A1, B1, float(dt))  # type: ignore[arg-type]
                else:
                    A, B = A1, B1
            out.append((A, B, A_c, B_c))
        return out

    @property
    def mismatch(self) -> bool:
        """Whether some agent's plant model differs from its design model."""
        return any(s is not None and s.mismatch for s in self.specs)

    # -- inputs --------------------------------------------------------------------------
    @cached_property
    def u_max(self) -> list[Array | None]:
        """Per agent the saturation bound ``(m,)`` (``None``: none)."""
        out: list[Array | None] = []
        for ag, spec in zip(self.scenario.agents, self.specs, strict=True):
            if spec is None or spec.u_max is None:
                out.append(None)
            else:
                out.append(np.broadcast_to(np.asarray(spec.u_max, float), (ag.m,)).copy())
        return out

    @cached_property
    def disturbance(self) -> list[Array | None]:
        """Per agent ``w(k)``, ``(K+1, m)``: ``disturbance_bias + disturbance * n(k)`` (``None``:
        none)."""
        out: list[Array | None] = []
        rows = self.steps + 1
        for i, (ag, spec) in enumerate(zip(self.scenario.agents, self.specs, strict=True), 1):
            if spec is None or (spec.disturbance is None and spec.disturbance_bias is None):
                out.append(None)
                continue
            w = np.zeros((rows, ag.m))
            if spec.disturbance is not None:
                std = np.broadcast_to(np.asarray(spec.disturbance, float), (ag.m,))
                w += _rng(spec.seed or 0, i, "disturbance").standard_normal((rows, ag.m)) * std
            if spec.disturbance_bias is not None:
                w += np.broadcast_to(np.asarray(spec.disturbance_bias, float), (ag.m,))
            out.append(w)
        return out

    def noise(self, i: int, controller: str) -> Array | None:
        """Agent ``i``'s measurement noise, ``(K+1, n_i)`` (state feedback) or ``(K+1, p)``
        (output feedback); ``None``: none."""
        key = (i, controller)
        if key not in self._noise:
            self._noise[key] = self._draw_noise(i, controller)
        return self._noise[key]

    def _draw_noise(self, i: int, controller: str) -> Array | None:
        ag, spec = self.scenario.agents[i - 1], self.specs[i - 1]
        if spec is None or spec.noise is None:
            return None
        dim = ag.n if controller == "state" else ag.p
        std = np.asarray(spec.noise, float).reshape(-1)
        if std.size not in (1, dim):
            what = f"x: n = {ag.n}" if controller == "state" else f"y: p = {ag.p}"
            raise PredsyncError(
                f"agents[{i}].plant.noise: expected a number or {dim} entries ({controller} "
                f"feedback measures {what}), got {std.size}"
            )
        rows = self.steps + 1
        return _rng(spec.seed or 0, i, "noise").standard_normal((rows, dim)) * std

    def applied(self, i: int, k: int, u: Array) -> Array:
        """What agent ``i``'s plant receives at ``k`` for the command ``u``: ``sat(u) + w(k)``."""
        umax = self.u_max[i - 1]
        out = u if umax is None else np.clip(u, -umax, umax)
        w = self.disturbance[i - 1]
        return out if w is None else out + w[k]

    @property
    def changes_input(self) -> bool:
        """Whether some plant receives another input than the command (saturation or a
        disturbance): then ``u_applied`` is recorded."""
        return any(s is not None and (s.u_max is not None or s.disturbance is not None
                   or s.disturbance_bias is not None) for s in self.specs)  # fmt: skip

    # -- stacked, for the batched engine -------------------------------------------------
    def stacked(self, controller: str, nmax: int, mmax: int, p: int) -> dict[str, Any]:
        """The plants as padded stacks: ``A`` ``(N, nmax, nmax)``, ``B`` ``(N, nmax, mmax)``
        (``None`` when no model differs), ``u_max`` ``(N, mmax)`` (``inf`` where none;
        ``None``), ``w`` ``(K+1, N, mmax)`` (``None``), ``noise`` ``(K+1, N, nmax or p)``
        (``None``)."""
        N, rows = self.scenario.N, self.steps + 1
        out: dict[str, Any] = {"A": None, "B": None, "u_max": None, "w": None, "noise": None}
        if self.mismatch:
            A = np.zeros((N, nmax, nmax))
            B = np.zeros((N, nmax, mmax))
            for a, (Ap, Bp, _, _) in enumerate(self.models):
                A[a, : Ap.shape[0], : Ap.shape[1]] = Ap
                B[a, : Bp.shape[0], : Bp.shape[1]] = Bp
            out["A"], out["B"] = A, B
        if any(u is not None for u in self.u_max):
            U = np.full((N, mmax), np.inf)
            for a, u in enumerate(self.u_max):
                if u is not None:
                    U[a, : u.size] = u
            out["u_max"] = U
        if any(w is not None for w in self.disturbance):
            W = np.zeros((rows, N, mmax))
            for a, w in enumerate(self.disturbance):
                if w is not None:
                    W[:, a, : w.shape[1]] = w
            out["w"] = W
        noises = [self.noise(i, controller) for i in range(1, N + 1)]
        if any(z is not None for z in noises):
            width = nmax if controller == "state" else p
            Z = np.zeros((rows, N, width))
            for a, z in enumerate(noises):
                if z is not None:
                    Z[:, a, : z.shape[1]] = z
            out["noise"] = Z
        return out
