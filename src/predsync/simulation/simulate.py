"""The one entry point: :func:`simulate`.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> res = simulate(paper_example(steps=80), method="exact")
>>> res.method, res.controller, res.steps, res.xi.shape, res.engine
('exact', 'state', 80, (81, 4, 2), 'batched')
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from predsync.core.errors import PredsyncError
from predsync.core.vocabulary import (
    ENGINE_CHOICES,
    RECOMPUTE,
    check_choice,
    check_controller,
    check_method,
)
from predsync.scenario.model import Scenario
from predsync.scenario.timebase import duration_steps
from predsync.simulation.prepared import PREPARE_KEYS, PreparedRun, prepare
from predsync.simulation.realization import Realization
from predsync.simulation.results import SETTLING_TOL, SimulationResult, check_settle_tol
from predsync.theory.analysis import NetworkAnalysis
from predsync.theory.design import Design
from predsync.theory.design import design as make_design

__all__ = ["simulate"]


def simulate(
    scenario: Scenario | PreparedRun,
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
    settle_tol: float | str = SETTLING_TOL,
    duration: float | str | None = None,
    strict: bool = False,
) -> SimulationResult:
    """Simulate the closed loop of ``scenario`` (Theorems 1-2) with an observer protocol.

    ``scenario`` may be a :class:`~predsync.simulation.prepared.PreparedRun`
    (:func:`~predsync.simulation.prepared.prepare`): then its steps, design, realization,
    receive policy, send mode and windows are the run's, and those arguments stay unset.

    Before anything is allocated (or designed), the run's memory is estimated
    (:func:`predsync.simulation.resources.plan_run`) and a run that does not fit ``max_memory`` is
    refused; a run whose state leaves float64's range stops with one line naming the step
    and the agent.

    Parameters
    ----------
    scenario : Scenario or PreparedRun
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
    settle_tol : float or str
        The settling tolerance of the metrics: ``max_i |e_i| < settle_tol`` (absolute, default
        ``1e-3``) or a percentage of the peak ``|e|`` (``"2%"``).
    duration : float or str, optional
        The run's length in seconds instead of ``steps`` (``30.0``, ``"30s"``, ``"500ms"``;
        needs ``dt``): ``K = duration / dt`` by the rule of delays in seconds
        (docs/time.md#delays-in-seconds).
    strict : bool
        Refuse an ill-posed design instead of warning (:func:`predsync.theory.design.design`).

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

    if isinstance(scenario, PreparedRun):
        run = scenario
        given = (steps, design, realization, receive, send, windows, analysis)
        for name, value in zip(PREPARE_KEYS, given, strict=True):
            if value is not None:
                raise PredsyncError(
                    f"{name}: the prepared run fixes it (prepare(..., {name}=...)); "
                    "expected it unset here"
                )
        scenario = run.scenario
    elif isinstance(scenario, Scenario):
        run = None
    else:
        raise PredsyncError(
            f"scenario: expected a predsync Scenario, got {type(scenario).__name__}"
        )
    check_method(method)
    settle_tol = check_settle_tol(settle_tol)
    if duration is not None:
        if steps is not None:
            raise PredsyncError("duration: expected steps or duration, got both")
        if run is not None:
            raise PredsyncError(
                "duration: the prepared run fixes the steps (prepare(..., steps=...)); expected "
                "it unset here"
            )
        steps = duration_steps(duration, scenario.dt, "duration")
    controller = scenario.protocol.controller if controller is None else controller
    check_controller(controller)
    check_choice(engine, ENGINE_CHOICES, "engine")
    check_choice(recompute, RECOMPUTE, "recompute")
    kept = record_set(record)
    if not record_predictions:
        kept = kept - {"predictions"}
    if run is None:
        run = prepare(
            scenario, steps, design=design, realization=realization, receive=receive,
            send=send, windows=windows, analysis=analysis,
        )  # fmt: skip
    K = run.steps
    if intersample is not None:
        _check_intersample(scenario, intersample, kept, K)
    plan = plan_run(
        run, method, controller, engine, record=kept, recompute=recompute,
        max_memory=max_memory,
    )  # fmt: skip
    if not run.designed:  # designed once, here (with progress if asked)
        run.with_design(make_design(scenario, progress=progress, strict=strict))
    elif strict and run.design.warnings:
        raise PredsyncError(f"{run.design.warnings[0]} (refused: strict)")
    if plan.engine == "reference":
        from predsync.simulation.engines.reference import run_reference

        certify = certify and method == "exact" and "predictions" not in kept
        res = run_reference(
            run, method, controller,
            record=kept | {"predictions", "observers"} if certify else kept, progress=progress,
        )  # fmt: skip
        if certify:  # (the reference engine keeps its messages anyway: small runs)
            res.exact_from = res.exactness()
            res.predictions = {}
            if "observers" not in kept and res.xi is not None:
                res.xi_final, res.xi = res.xi[-1].copy(), None
            res.recorded = kept
    else:
        from predsync.simulation.engines.batched import BatchedEngine

        eng = BatchedEngine(run, method, controller, recompute)
        res = eng.run(record=kept, progress=progress, certify=certify)
    res.settle_tol = settle_tol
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
