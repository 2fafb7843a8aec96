"""The one entry point: :func:`simulate`.

Examples
--------
>>> from predsync.scenarios import paper_example
>>> res = simulate(paper_example(steps=80), method="exact")
>>> res.method, res.controller, res.steps, res.xi.shape
('exact', 'state', 80, (81, 4, 2))
"""

from __future__ import annotations

import operator
from collections.abc import Mapping

from predsync.analysis import analyze_network
from predsync.design import Design
from predsync.design import design as make_design
from predsync.errors import PredsyncError
from predsync.model import Scenario
from predsync.results import SimulationResult
from predsync.vocabulary import ENGINES, RECOMPUTE, check_choice, check_controller, check_method

__all__ = ["simulate"]


def simulate(
    scenario: Scenario,
    method: str = "exact",
    controller: str | None = None,
    steps: int | None = None,
    engine: str = "batched",
    design: Design | None = None,
    recompute: str = "auto",
    record_predictions: bool = True,
    progress: bool = False,
    windows: Mapping[tuple[int, int], int] | None = None,
) -> SimulationResult:
    """Simulate the closed loop of ``scenario`` (Theorems 1-2) with an observer protocol.

    Parameters
    ----------
    scenario : Scenario
    method : str
        ``"exact"`` (the paper, eqs. (17)-(22)), ``"delay-free"`` (Fig. 3a),
        ``"uncompensated"`` (Fig. 3b) or ``"propagated"`` (Xu et al. 2017, Fig. 3d).
    controller : str, optional
        ``"state"`` (Theorem 1) or ``"output"`` (Theorem 2); default
        ``scenario.protocol.controller``.
    steps : int, optional
        ``K`` (states at ``k = 0..K``); default ``scenario.steps``.
    engine : str
        ``"batched"`` (default; :func:`predsync.engines.batched.run_batched`, arrays over
        agents, proven equal to the reference engine to 1e-10 by the tests) or
        ``"reference"`` (:func:`predsync.engines.reference.run_reference`, one node object
        per agent wired by delay channels).
    design : Design, optional
        Default :func:`predsync.design.design` of the scenario.
    recompute : str
        ``"auto"`` (shift the prediction trajectory once exact, docs/theory.md#steady-phase) or
        ``"always"`` (recompute in full every step). Only the batched engine uses it.
    record_predictions : bool
        Record ``Xi_{i,r}(k)`` (``exact``).
    progress : bool
        tqdm progress bar on long runs.
    windows : mapping, optional
        Window-size overrides ``{(j, i): w}`` (e.g. ``{(0, 1): 14}``).

    Returns
    -------
    SimulationResult

    Raises
    ------
    PredsyncError
        One line naming the bad parameter.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> simulate(paper_example(), method="fast")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.PredsyncError: method: expected one of exact, delay-free, ..., got 'fast'
    """
    if not isinstance(scenario, Scenario):
        raise PredsyncError(
            f"scenario: expected a predsync Scenario, got {type(scenario).__name__}"
        )
    check_method(method)
    controller = scenario.protocol.controller if controller is None else controller
    check_controller(controller)
    check_choice(engine, ENGINES, "engine")
    check_choice(recompute, RECOMPUTE, "recompute")
    K = scenario.steps if steps is None else steps
    try:
        K = operator.index(K)  # ints and numpy integers, not floats or bools
    except TypeError:
        K = None
    if K is None or isinstance(steps, bool) or K < 0:
        raise PredsyncError(f"steps: expected an integer >= 0, got {steps!r}")
    # raises ScenarioError naming a cycle if the graph is not a DAG
    analyze_network(scenario.delays(), scenario.q, scenario.N)
    if design is None:
        design = make_design(scenario)
    kwargs = dict(windows=windows, record_predictions=record_predictions, progress=progress)
    if engine == "reference":
        from predsync.engines.reference import run_reference

        return run_reference(scenario, design, method, controller, K, **kwargs)
    from predsync.engines.batched import run_batched

    return run_batched(scenario, design, method, controller, K, recompute=recompute, **kwargs)
