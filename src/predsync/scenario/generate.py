"""Random scenarios: layered DAGs, chains, dense DAGs, heterogeneous agents.

Every generated scenario satisfies Assumption 1 (DAG, every agent reachable
from node 0) by construction; Assumptions 2-3 hold generically for the random
agents (``m_i = p`` inputs, Gaussian matrices) and are checked by
:func:`predsync.theory.design.design` when the scenario is used. Gains and ``beta`` are
left to the design step.

Large fleets reuse a pool of ``n_types`` agent models (the same :class:`Agent`
object for several agents), so that designing 100,000 agents costs ``n_types``
LQR solves, not 100,000.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario

__all__ = [
    "layered_dag",
    "chain",
    "dense_dag",
    "random_exosystem",
    "random_agent",
    "random_scenario",
]

Delays = dict[tuple[int, int], int]


def _rng(seed) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _check_delay_range(delay_range: tuple[int, int]) -> tuple[int, int]:
    lo, hi = (int(delay_range[0]), int(delay_range[1]))
    if lo < 1 or hi < lo:
        raise PredsyncError(f"delay_range: expected 1 <= low <= high, got {delay_range}")
    return lo, hi


def layered_dag(
    N: int,
    depth: int,
    mean_in_degree: float = 2.0,
    delay_range: tuple[int, int] = (1, 10),
    seed=None,
) -> Delays:
    """A layered random DAG ``{(j, i): tau}`` with agents ``1..N`` in ``depth`` layers.

    Layer 0 is node 0. Agents are numbered layer by layer (a topological order).
    Each agent gets one in-edge from the layer just above (so layers are exact and
    every agent is reachable from 0) plus, on average, ``mean_in_degree - 1`` more
    from any upper layer. Delays are uniform integers in ``delay_range``.

    Examples
    --------
    >>> g = layered_dag(6, depth=3, mean_in_degree=2, seed=1)
    >>> all(j < i for (j, i) in g) and {i for (_, i) in g} == set(range(1, 7))
    True
    """
    if N < 1:
        raise PredsyncError(f"agents: expected N >= 1, got {N}")
    if not 1 <= depth <= N:
        raise PredsyncError(f"depth: expected 1 <= depth <= N = {N}, got {depth}")
    if mean_in_degree < 1:
        raise PredsyncError(f"mean_in_degree: expected >= 1, got {mean_in_degree}")
    rng = _rng(seed)
    lo, hi = _check_delay_range(delay_range)
    sizes = np.full(depth, N // depth)
    sizes[: N % depth] += 1
    bounds = np.concatenate([[1], 1 + np.cumsum(sizes)])  # layer l: agents bounds[l-1]..bounds[l]-1
    delays: Delays = {}
    for layer in range(1, depth + 1):
        first, stop = int(bounds[layer - 1]), int(bounds[layer])
        above_lo = int(bounds[layer - 2]) if layer >= 2 else 0
        above_hi = first  # nodes of the layer just above: above_lo..first-1 (node 0 for layer 1)
        for i in range(first, stop):
            parent = int(rng.integers(above_lo, above_hi)) if layer >= 2 else 0
            delays[(parent, i)] = int(rng.integers(lo, hi + 1))
            extra = int(rng.poisson(mean_in_degree - 1.0))
            if extra and first > 1:
                cands = rng.integers(0, first, size=extra)
                for j in np.unique(cands):
                    if (int(j), i) not in delays:
                        delays[(int(j), i)] = int(rng.integers(lo, hi + 1))
    return delays


def chain(N: int, delay_range: tuple[int, int] = (1, 10), seed=None) -> Delays:
    """The chain ``0 -> 1 -> ... -> N`` with random delays.

    Examples
    --------
    >>> sorted(chain(3, (2, 2)).items())
    [((0, 1), 2), ((1, 2), 2), ((2, 3), 2)]
    """
    rng = _rng(seed)
    lo, hi = _check_delay_range(delay_range)
    return {(i - 1, i): int(rng.integers(lo, hi + 1)) for i in range(1, N + 1)}


def dense_dag(
    N: int, delay_range: tuple[int, int] = (1, 10), density: float = 1.0, seed=None
) -> Delays:
    """Every edge ``j -> i`` with ``j < i`` kept with probability ``density``; ``i-1 -> i`` always.

    Examples
    --------
    >>> len(dense_dag(4, (1, 1)))  # all j < i, j = 0..3
    10
    """
    rng = _rng(seed)
    lo, hi = _check_delay_range(delay_range)
    delays: Delays = {}
    for i in range(1, N + 1):
        for j in range(i):
            if j == i - 1 or rng.random() < density:
                delays[(j, i)] = int(rng.integers(lo, hi + 1))
    return delays


def random_exosystem(q: int = 2, p: int = 1, seed=None) -> Exosystem:
    """A marginally stable exosystem: rotations by random angles (plus a constant mode if q odd).

    ``rho(S) = 1``; ``F`` is Gaussian ``p x q``; ``v0`` Gaussian.

    Examples
    --------
    >>> exo = random_exosystem(4, 2, seed=0)
    >>> exo.S.shape, exo.F.shape, bool(np.isclose(np.abs(np.linalg.eigvals(exo.S)).max(), 1))
    ((4, 4), (2, 4), True)
    """
    rng = _rng(seed)
    S = np.zeros((q, q))
    for b in range(q // 2):
        th = rng.uniform(0.05, 0.5) * np.pi
        c, s = np.cos(th), np.sin(th)
        S[2 * b : 2 * b + 2, 2 * b : 2 * b + 2] = [[c, s], [-s, c]]
    if q % 2:
        S[-1, -1] = 1.0
    F = rng.standard_normal((p, q))
    v0 = rng.standard_normal(q)
    return Exosystem(S=S, F=F, v0=v0)


def random_agent(n: int, p: int, seed=None, m: int | None = None) -> Agent:
    """A random agent with ``n`` states, ``m = p`` inputs (default) and ``p`` outputs.

    ``A`` is Gaussian scaled to spectral radius in ``[0.5, 1.3]`` (some agents are
    open-loop unstable); ``x0`` is Gaussian.

    Examples
    --------
    >>> ag = random_agent(3, 1, seed=0)
    >>> ag.A.shape, ag.B.shape, ag.C.shape
    ((3, 3), (3, 1), (1, 3))
    """
    rng = _rng(seed)
    m = p if m is None else m
    A = rng.standard_normal((n, n))
    rho = np.max(np.abs(np.linalg.eigvals(A)))
    A *= rng.uniform(0.5, 1.3) / max(rho, 1e-9)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    return Agent(A=A, B=B, C=C, x0=rng.standard_normal(n))


def random_scenario(
    N: int = 8,
    depth: int | None = None,
    mean_in_degree: float = 2.0,
    delay_range: tuple[int, int] = (1, 6),
    q: int = 2,
    p: int = 1,
    n_range: tuple[int, int] = (1, 4),
    topology: str = "layered",
    n_types: int | None = None,
    steps: int = 200,
    controller: str = "state",
    beta: float | None = None,
    weight_range: tuple[float, float] = (1.0, 1.0),
    seed=None,
    name: str | None = None,
) -> Scenario:
    """A random heterogeneous scenario on a generated DAG.

    Parameters
    ----------
    N, depth, mean_in_degree, delay_range
        Graph size and shape (see :func:`layered_dag`); ``depth`` defaults to
        ``max(1, round(sqrt(N)))``. ``topology`` is ``"layered"``, ``"chain"`` or ``"dense"``.
    q, p
        Exosystem and output dimensions.
    n_range
        Agent state dimensions are drawn uniformly from ``n_range`` (inclusive),
        raised to at least ``p`` (the regulator equations need ``rank C_i = p``).
    n_types
        Number of distinct agent models (default: ``min(N, 32)``), reused round-robin.
    weight_range
        Edge weights uniform in this range.

    Examples
    --------
    >>> sc = random_scenario(N=5, seed=3)
    >>> sc.N, sc.q, all(e.delay >= 1 for e in sc.edges)
    (5, 2, True)
    """
    rng = _rng(seed)
    if depth is None:
        depth = max(1, min(N, round(np.sqrt(N))))
    if topology == "layered":
        delays = layered_dag(N, depth, mean_in_degree, delay_range, rng)
    elif topology == "chain":
        delays = chain(N, delay_range, rng)
    elif topology == "dense":
        delays = dense_dag(N, delay_range, min(1.0, mean_in_degree / max(1, N)), rng)
    else:
        raise PredsyncError(f"topology: expected 'layered', 'chain' or 'dense', got {topology!r}")
    exo = random_exosystem(q, p, rng)
    n_types = min(N, 32) if n_types is None else max(1, min(N, int(n_types)))
    # C_i X_i = -F needs rank C_i = p, so n_i >= p (Assumption 3)
    lo_n, hi_n = max(int(n_range[0]), p), max(int(n_range[1]), p)
    pool = [random_agent(int(rng.integers(lo_n, hi_n + 1)), p, rng) for _ in range(n_types)]
    agents = tuple(pool[k % n_types] for k in range(N))
    wlo, whi = weight_range
    edges = tuple(
        Edge(j, i, tau, float(rng.uniform(wlo, whi)) if whi > wlo else float(wlo))
        for (j, i), tau in sorted(delays.items(), key=lambda kv: (kv[0][1], kv[0][0]))
    )
    return Scenario(
        name=name or f"random-{topology}-N{N}",
        steps=int(steps),
        exosystem=exo,
        agents=agents,
        edges=edges,
        protocol=Protocol(beta=beta, controller=controller),
    )


def random_initial_states(
    scenario: Scenario,
    seed=None,
    x_std: float = 1.0,
    xi_std: float = 0.0,
    xhat_std: float = 0.0,
) -> Scenario:
    """A copy with Gaussian initial states ``x0 ~ N(0, x_std^2 I)`` (likewise ``xi0``, ``xhat0``).

    A component whose standard deviation is 0 is left as it is. Draws are made agent by
    agent, ``x0`` then ``xi0`` then ``xhat0``, from one generator seeded by ``seed``.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> sc = random_initial_states(paper_example(), seed=0, x_std=0.1, xi_std=1.0)
    >>> sc.agent(1).x0.shape, sc.agent(1).xi0.shape, sc.agent(1).xhat0 is None
    ((3,), (2,), True)
    """
    from dataclasses import replace

    rng = _rng(seed)
    agents = []
    for ag in scenario.agents:
        changes: dict[str, Any] = {}
        if x_std:
            changes["x0"] = x_std * rng.standard_normal(ag.n)
        if xi_std:
            changes["xi0"] = xi_std * rng.standard_normal(scenario.q)
        if xhat_std:
            changes["xhat0"] = xhat_std * rng.standard_normal(ag.n)
        agents.append(replace(ag, **changes) if changes else ag)
    return replace(scenario, agents=tuple(agents))
