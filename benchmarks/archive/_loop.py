"""Shared set-up of the steady-phase benchmarks: the bench scenario and the engine's plant.

``steady_setup`` builds the scenario of ``predsync bench`` (layered DAG, depth 20, mean
in-degree 3, delays 1-10, q = 4), runs the exact batched engine to ``K`` (every agent
steady, trajectories freed) and sets up the delay-free engine. :class:`Plant` runs the plant
part of :meth:`predsync.simulation.engines.batched.BatchedEngine.run` (``_plant_step``, state
feedback: the records of ``v``, ``xi``, ``x``, ``y``, ``u`` and the batched products), so that a
prototype's loop has the engine's cache traffic between two observer steps.
"""

from __future__ import annotations

import numpy as np

from predsync.scenario.generate import random_scenario
from predsync.simulation.engines.batched import BatchedEngine
from predsync.simulation.prepared import prepare
from predsync.theory.design import design


def bench_scenario(N: int = 10_000, K: int = 1000):
    """The scenario of ``predsync bench --agents N`` and its design."""
    sc = random_scenario(
        N=N, depth=20, mean_in_degree=3, delay_range=(1, 10), q=4, p=1, steps=K, seed=0
    )
    return sc, design(sc)


def steady_setup(N: int = 10_000, K: int = 300):
    """``(sc, d, e, f)``: scenario, design, exact engine run to ``K``, delay-free engine."""
    sc, d = bench_scenario(N, K)
    e = BatchedEngine(prepare(sc, K, design=d), "exact", "state")
    e.run(record_predictions=False)
    f = BatchedEngine(prepare(sc, 2, design=d), "delay-free", "state")
    f.run(record_predictions=False)
    return sc, d, e, f


class Plant:
    """Records and state feedback of ``BatchedEngine.run`` (``_plant_step``), ``steps`` rows."""

    def __init__(self, e: BatchedEngine, steps: int, seed: int = 0) -> None:
        N = e.N
        self.e, self.steps = e, steps
        self.x = np.random.default_rng(seed).random((N, e.nmax))
        self.rec = e._record_arrays(steps)

    def step(self, r: int, v: np.ndarray, xi: np.ndarray) -> None:
        """Record step ``r`` (modulo ``steps``) and advance ``x`` with ``u = K x + K_xi xi``."""
        self.x, _ = self.e._plant_step(r % self.steps, v, xi, self.x, None, self.rec)
