"""Built-in scenarios: the paper's numerical example (Section 6.1).

The same numbers ship as ``scenarios/paper_example.toml``; a test checks that
the file and :func:`paper_example` agree.
"""

from __future__ import annotations

import numpy as np

from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario

__all__ = ["PAPER_ALPHAS", "PAPER_DELAYS", "PAPER_K", "PAPER_K_XI", "OMEGA", "paper_example"]

#: omega in S = [[cos(omega pi), sin(omega pi)], [-sin(omega pi), cos(omega pi)]]
OMEGA = 1.2
#: {alpha_{i,1}, alpha_{i,2}, alpha_{i,3}, alpha_{i,4}} of agents 1..4
PAPER_ALPHAS = ((1, 0, 1, 1), (2, 0, 1, 2), (1, 3, 1, 2), (2, 1, 1, 1))
#: tau_{j,i} of the seven edges; every weight is 1 (the adjacency matrix of Section 6.1)
PAPER_DELAYS = {(0, 1): 4, (0, 2): 5, (1, 2): 6, (1, 3): 11, (1, 4): 3, (2, 4): 10, (3, 4): 12}
#: the printed feedback gains K_{x_i}
PAPER_K = (
    (-0.0313, -0.9375, -0.5000),
    (0.0030, -1.0550, -1.4000),
    (-2.9950, -1.0950, -1.4500),
    (-1.0156, -0.9688, -0.5000),
)
#: the printed feedforward gains K_{xi_i} (rounded to four digits by the paper)
PAPER_K_XI = ((1.3898, 0.2363), (0.7932, 0.0143), (1.5300, 0.0572), (0.6949, 0.1182))


def paper_agent_matrices(alpha) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A_i, B_i, C_i)`` of Section 6.1 for ``alpha = (a1, a2, a3, a4)``."""
    a1, a2, a3, a4 = alpha
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, a1], [a2, a3, a4]], dtype=float)
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    return A, B, C


def paper_exosystem_matrix(omega: float = OMEGA) -> np.ndarray:
    """The exosystem matrix ``S`` of Section 6.1."""
    c, s = np.cos(omega * np.pi), np.sin(omega * np.pi)
    return np.array([[c, s], [-s, c]])


def paper_example(steps: int = 300) -> Scenario:
    """The paper's numerical example with its printed gains, ``v0 = [1, 0]``, zero states.

    Examples
    --------
    >>> sc = paper_example()
    >>> sc.N, sc.q, len(sc.edges), sc.protocol.beta
    (4, 2, 7, 0.25)
    """
    agents = []
    for alpha, K in zip(PAPER_ALPHAS, PAPER_K, strict=True):
        A, B, C = paper_agent_matrices(alpha)
        agents.append(Agent(A=A, B=B, C=C, K=np.array([K], dtype=float)))
    exo = Exosystem(S=paper_exosystem_matrix(), F=np.array([[0.0, -1.0]]), v0=np.array([1.0, 0.0]))
    edges = tuple(Edge(j, i, tau, 1.0) for (j, i), tau in PAPER_DELAYS.items())
    return Scenario(
        name="paper-example",
        steps=steps,
        exosystem=exo,
        agents=tuple(agents),
        edges=edges,
        protocol=Protocol(beta=0.25, controller="state"),
    )
