"""What the largest case of a study needs, decided before any case is dispatched.

The largest case is the study's base with every varied size at its largest value: the
largest ``steps``, ``delay_scale`` and per-edge delays of a fixed base; for a generator
base, the scenario generated with the largest ``N``, state, exosystem and output
dimensions, mean in-degree and delays (once per topology the study uses). Its memory is
the run estimate of :func:`predsync.simulation.resources.estimate_run` (records, the batched
engine's prediction trajectories, messages in flight, ...), the largest over the study's
methods and controllers, for each engine.

:func:`check_resources` compares it with the memory of one worker: a study whose largest
case fits with neither engine is refused with one line; with ``engine = "auto"`` a study
whose largest case fits only with the reference engine runs on the reference engine.

Examples
--------
>>> from predsync.studies import loads_study
>>> st = loads_study('[base.generator]\\nN = 2000\\n[study]\\nsteps = 1000000\\n')
>>> check_resources(st, 8 * 2**30)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.StudyError: the largest case (N = 2000 agents, K = 1,000,000 steps) needs ...
"""

from __future__ import annotations

from typing import Any

from predsync.core.errors import StudyError
from predsync.core.limits import format_bytes
from predsync.scenario.model import Scenario

from .cases import build_case_scenario
from .parameters import edge_of
from .spec import Study

__all__ = ["largest_cases", "case_estimates", "check_resources"]


def _max(study: Study, name: str, default: Any) -> Any:
    vals = study.values_of(name)
    return max(v for v, _ in vals) if vals else default


def largest_cases(study: Study) -> list[Scenario]:
    """The scenarios of the largest combinations of a study's varied sizes (one per topology).

    Each has its horizon ``steps`` set to the largest of the study.
    """
    if study.base_scenario is not None:
        sc = study.base_scenario
        params: dict[str, Any] = {
            n: _max(study, n, None) for n in study.varied if n == "delay_scale" or edge_of(n)
        }
        steps = _max(study, "steps", study.steps if study.steps is not None else sc.steps)
        return [build_case_scenario({**params, "steps": steps}, sc)]
    gen = dict(study.generator or {})
    d = {"N": 8, "delay_range": [1, 6], "n_range": [1, 4], "q": 2, "p": 1}
    kw = dict(gen)
    for name in ("N", "q", "p", "mean_in_degree", "n_types"):
        if study.values_of(name) or name in gen or name in d:
            kw[name] = _max(study, name, gen.get(name, d.get(name)))
    lo, hi = gen.get("delay_range", d["delay_range"])
    kw["delay_range"] = [_max(study, "delay_min", lo), _max(study, "delay_max", hi)]
    lo, hi = gen.get("n_range", d["n_range"])
    kw["n_range"] = [_max(study, "n_min", lo), _max(study, "n_max", hi)]
    kw["steps"] = _max(
        study, "steps", study.steps if study.steps is not None else gen.get("steps", 200)
    )
    if "seed" not in kw:
        kw["seed"] = 0
    if study.values_of("depth") or "depth" in gen:  # deeper: longer paths, longer horizons
        kw["depth"] = _max(study, "depth", gen.get("depth"))
    topologies = sorted(
        {v for v, _ in study.values_of("topology")} or {gen.get("topology", "layered")}
    )
    return [build_case_scenario({}, None, {**kw, "topology": t}) for t in topologies]


def case_estimates(study: Study) -> dict[str, int]:
    """Estimated peak bytes of the largest case, per engine: ``{"batched": b, "reference": r}``."""
    from predsync.simulation.prepared import prepare
    from predsync.simulation.resources import estimate_run

    need = {"batched": 0, "reference": 0}
    for sc in largest_cases(study):
        run = prepare(sc)  # nothing drawn or designed: the estimate needs neither
        for c in study.controllers:
            for m in study.methods:
                for eng in need:
                    est = estimate_run(run, m, c, eng)
                    need[eng] = max(need[eng], est.bytes)
    return need


def check_resources(study: Study, memory_limit: float | None, where: str = "") -> str | None:
    """Refuse a study whose largest case needs more than ``memory_limit`` bytes.

    Parameters
    ----------
    study : Study
    memory_limit : float or None
        The memory of one worker (``None``: no limit known, nothing refused).
    where : str
        What the limit is, for the message (``"a worker of the local cluster has ..."``).

    Returns
    -------
    str or None
        ``"reference"`` when the study's engine is ``"auto"`` and only the reference
        engine fits; else ``None`` (the study's engine choice stands).

    Raises
    ------
    StudyError
        One line: the sizes, the estimate, the limit and the ways out.
    """
    if memory_limit is None:
        return None
    need = case_estimates(study)
    engines = ("batched", "reference") if study.engine == "auto" else (study.engine,)
    fits = [e for e in engines if need[e] <= memory_limit]
    if fits:
        return "reference" if study.engine == "auto" and fits == ["reference"] else None
    sc = max(largest_cases(study), key=lambda s: (s.N, len(s.edges)))
    best = min(engines, key=lambda e: need[e])
    has = where or f"a worker has {format_bytes(memory_limit)}"
    prefix = f"{study.path}: " if study.path is not None else ""
    raise StudyError(
        f"{prefix}the largest case (N = {sc.N} agents, K = {sc.steps:,} steps) needs an "
        f"estimated {format_bytes(need[best])} ({best} engine); {has}: use fewer steps or "
        "agents, smaller delays, or workers with more memory (--scheduler)"
    )
