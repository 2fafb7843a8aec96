"""The one entry point: :func:`simulate`.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> res = simulate(paper_example(steps=80), method="exact")
>>> res.method, res.controller, res.steps, res.xi.shape, res.engine
('exact', 'state', 80, (81, 4, 2), 'batched')
"""

from __future__ import annotations

import operator
from collections.abc import Iterable, Mapping

from predsync.core.errors import PredsyncError
from predsync.core.validation import MAX_STEPS
from predsync.core.vocabulary import (
    ENGINE_CHOICES,
    RECEIVE,
    RECOMPUTE,
    SEND,
    check_choice,
    check_controller,
    check_method,
)
from predsync.scenario.model import Scenario
from predsync.simulation.realization import Realization
from predsync.simulation.results import SimulationResult
from predsync.theory.analysis import NetworkAnalysis, scenario_analysis
from predsync.theory.design import Design
from predsync.theory.design import design as make_design

__all__ = ["simulate"]


def simulate(
    scenario: Scenario,
    method: str = "exact",
    controller: str | None = None,
    steps: int | None = None,
    engine: str = "auto",
    design: Design | None = None,
    recompute: str = "auto",
    record_predictions: bool = True,
    progress: bool = False,
    windows: Mapping[tuple[int, int], int] | None = None,
    *,
    record: str | Iterable[str] | None = "all",
    max_memory: int | str | None = None,
    intersample: int | None = None,
    realization: Realization | None = None,
    receive: str | None = None,
    send: str | None = None,
    certify: bool = False,
    analysis: NetworkAnalysis | None = None,
) -> SimulationResult:
    """Simulate the closed loop of ``scenario`` (Theorems 1-2) with an observer protocol.

    Before anything is allocated (or designed), the run's memory is estimated
    (:func:`predsync.simulation.resources.plan_run`) and a run that does not fit ``max_memory`` is
    refused; a run whose state leaves float64's range stops with one line naming the step
    and the agent.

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
        ``"auto"`` (default: the batched engine unless its memory estimate does not fit and
        the reference engine's does), ``"batched"``
        (:func:`predsync.simulation.engines.batched.run_batched`, arrays over agents, proven equal
        to the reference engine to 1e-10 by the tests) or ``"reference"``
        (:func:`predsync.simulation.engines.reference.run_reference`, one node object per agent
        wired by delay channels). The result's ``engine`` says which ran.
    design : Design, optional
        Default :func:`predsync.theory.design.design` of the scenario.
    recompute : str
        ``"auto"`` (shift the prediction trajectory once exact, docs/theory.md#steady-phase) or
        ``"always"`` (recompute in full every step). Only the batched engine uses it.
    record_predictions : bool
        Record ``Xi_{i,r}(k)`` (``exact``); ``False`` removes ``predictions`` from ``record``.
    progress : bool
        Progress on stderr for long runs (a bar on a terminal, plain lines elsewhere).
    windows : mapping, optional
        Window-size overrides ``{(j, i): w}`` (e.g. ``{(0, 1): 14}``).
    record : str or iterable of str
        What to record: ``"all"`` (default) or any of ``"outputs"`` (``v``, ``y``, ``e``;
        always), ``"states"`` (``x``, ``u``, ``xhat``), ``"observers"`` (``xi``),
        ``"predictions"`` (``Xi_{i,r}``, with ``observers``).
    max_memory : int or str, optional
        Memory limit in bytes (or ``"4G"``); default: the memory available now.
    intersample : int, optional
        ``M``: also rebuild every continuous-time plant on ``M`` sub-steps per sampling
        period under its held input, exactly (:func:`predsync.simulation.intersample.intersample`),
        into ``result.intersample``; needs ``dt``, a continuous agent and the states recorded.
    realization : Realization, optional
        The network's behaviour (:mod:`predsync.scenario.channels`): default
        :func:`predsync.simulation.realization.realize` of the scenario's channels and seed (the
        ideal network without channels); :func:`predsync.simulation.realization.load_realization`
        replays one.
    receive, send : str, optional
        Receive policy (``freshest``, ``playout``, ``nominal``) and send mode (``full``,
        ``shift``; ``shift`` runs in the reference engine, which ``engine="auto"`` then
        takes); default the scenario's ``protocol`` (docs/networks.md).
    certify : bool
        ``exact`` without ``predictions`` recorded: test Lemma 1's certificate during the
        run all the same (:class:`predsync.theory.certificate.Certifier`): ``result.certificate()``
        and ``result.exactness()`` without the prediction history in memory.
    analysis : NetworkAnalysis, optional
        The scenario's :func:`~predsync.theory.analysis.scenario_analysis`, reused if given (the
        graph analysed once per run).

    Returns
    -------
    SimulationResult

    Raises
    ------
    PredsyncError
        One line naming the bad parameter;
        :class:`~predsync.core.errors.ResourceError` (the estimate, the limit, the ways out);
        :class:`~predsync.core.errors.NonFiniteError` (the step and the agent).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> simulate(paper_example(), method="fast")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: method: expected one of exact, delay-free, ..., got 'fast'
    >>> simulate(paper_example(), steps=10**8, max_memory="1G")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ResourceError: memory: a run of K = 100,000,000 steps needs an ...
    """
    from predsync.simulation.resources import plan_run, record_set

    if not isinstance(scenario, Scenario):
        raise PredsyncError(
            f"scenario: expected a predsync Scenario, got {type(scenario).__name__}"
        )
    check_method(method)
    controller = scenario.protocol.controller if controller is None else controller
    check_controller(controller)
    check_choice(engine, ENGINE_CHOICES, "engine")
    check_choice(recompute, RECOMPUTE, "recompute")
    receive = check_choice(receive or scenario.protocol.receive, RECEIVE, "receive")
    send = check_choice(send or scenario.protocol.send, SEND, "send")
    try:  # ints and numpy integers, not floats or bools
        K: int | None = operator.index(scenario.steps if steps is None else steps)
    except TypeError:
        K = None
    if K is None or isinstance(steps, bool) or not 0 <= K <= MAX_STEPS:
        raise PredsyncError(f"steps: expected an integer in 0..{MAX_STEPS:,}, got {steps!r}")
    kept = record_set(record)
    if not record_predictions:
        kept = kept - {"predictions"}
    if intersample is not None:
        _check_intersample(scenario, intersample, kept, K)
    # raises ScenarioError naming a cycle if the graph is not a DAG
    if analysis is None:
        analysis = scenario_analysis(scenario)
    if realization is None:
        pass  # drawn by plan_run, after the scenario's delays are checked
    elif not isinstance(realization, Realization):
        raise PredsyncError(
            "realization: expected a predsync.simulation.realization.Realization, got "
            f"{type(realization).__name__}"
        )
    elif realization.edges != tuple((e.source, e.target) for e in scenario.edges):
        raise PredsyncError("realization: its edges are not the scenario's (in file order)")
    elif realization.steps != K:
        raise PredsyncError(
            f"realization: expected {K + 1} steps (k = 0..{K}), got {realization.steps + 1}"
        )
    if windows is not None:
        from predsync.simulation.engines.reference import resolve_windows

        resolve_windows(scenario, analysis, windows)  # one-line errors before the estimate
    plan = plan_run(
        scenario, method, controller, K, engine, record=kept, windows=windows,
        recompute=recompute, max_memory=max_memory, analysis=analysis,
        realization=realization, receive=receive, send=send,
    )  # fmt: skip
    if design is None:
        design = make_design(scenario, progress=progress)
    net = dict(realization=plan.realization, receive=receive, send=send)
    if plan.engine == "reference":
        from predsync.simulation.engines.reference import run_reference

        certify = certify and method == "exact" and "predictions" not in kept
        res = run_reference(
            scenario, design, method, controller, K, windows=windows,
            record=kept | {"predictions", "observers"} if certify else kept,
            progress=progress, analysis=analysis, **net,
        )  # fmt: skip
        if certify:  # (the reference engine keeps its messages anyway: small runs)
            res.exact_from = res.exactness()
            res.predictions = {}
            if "observers" not in kept and res.xi is not None:
                res.xi_final, res.xi = res.xi[-1].copy(), None
            res.recorded = kept
    else:
        from predsync.simulation.engines.batched import BatchedEngine

        eng = BatchedEngine(
            scenario, design, method, controller, windows, recompute, analysis, **net
        )
        res = eng.run(K, record=kept, progress=progress, certify=certify)
    res.check_finite()
    if intersample is not None:
        from predsync.simulation.intersample import intersample as between_samples

        res.intersample = between_samples(res, intersample)
    return res


def _check_intersample(scenario: Scenario, M: object, kept: frozenset[str], K: int) -> None:
    """One-line errors for ``intersample=M`` before anything runs (also its memory)."""
    from predsync.core.limits import check_bytes
    from predsync.simulation.intersample import MAX_INTERSAMPLE

    if isinstance(M, bool) or not isinstance(M, int) or not 1 <= M <= MAX_INTERSAMPLE:
        raise PredsyncError(
            f"intersample: expected an integer number of sub-steps in 1..{MAX_INTERSAMPLE:,}, "
            f"got {M!r}"
        )
    if scenario.dt is None or not any(ag.continuous for ag in scenario.agents):
        raise PredsyncError(
            "intersample: expected a scenario with a sampling period dt and an agent given in "
            "continuous time (continuous = true); there is nothing between its samples"
        )
    if "states" not in kept:
        raise PredsyncError("intersample: needs the states recorded (record 'states')")
    width = sum(ag.n for ag in scenario.agents) + 2 * scenario.N * scenario.p + scenario.q
    check_bytes(
        8.0 * (K * M + 1) * width,
        f"intersample: M = {M} sub-steps over K = {K:,} steps",
        hint="fewer sub-steps (--intersample) or fewer steps",
    )
