"""One case on a worker: build its scenario, design once, simulate every method x controller.

:class:`CaseTask` is the payload of one Dask task and :func:`run_case` what the task
runs; it returns one row per ``method x controller`` with the columns
:data:`ROW_FIELDS` (plus ``case_id``, ``case`` and the case's parameters). A case whose
inputs are rejected gives rows with the reason in ``error`` and empty metrics: that is the
answer for that case, not a failure to retry. So is a run whose metrics are not finite (a
diverging or overflowing closed loop): its rows say so in ``error``, never an empty ``ise``
with an empty ``error``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from predsync.core.errors import PredsyncError
from predsync.scenario.model import Scenario

from .cases import build_case_scenario

__all__ = ["METRICS", "ROW_FIELDS", "CaseTask", "run_case"]

#: the metrics of a row (``SimulationResult.metrics()``)
METRICS: tuple[str, ...] = (
    "ise",
    "final_abs_e",
    "peak_abs_e",
    "settling_step",
    "observer_error_final",
)
#: the columns of a row after ``case_id``, ``case`` and the case's parameters
ROW_FIELDS: tuple[str, ...] = (
    "method",
    "controller",
    "engine",
    "n_agents",
    "steps",
    *METRICS,
    "max_exact_from",
    "T_max",
    "runtime_s",
    "error",
    "fill_steps",
    "exact_again_from",
)
#: metrics that every successful row has as a finite number
_REQUIRED_FINITE = ("ise", "final_abs_e", "peak_abs_e")


@dataclass(frozen=True, eq=False)
class CaseTask:
    """Everything a worker needs to run one case (pickled into the Dask task)."""

    case_id: str
    index: int
    params: dict[str, Any]
    methods: tuple[str, ...]
    controllers: tuple[str, ...]
    engine: str
    base: Scenario | None = None
    generator: dict | None = None
    steps: int | None = None
    redesign_gains: bool = False


def _finite_or_none(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _not_finite(met: dict[str, Any]) -> str | None:
    """The reason a run's metrics cannot be reported, or ``None``."""
    bad = [
        f"{k} = {met[k]}"
        for k in (*_REQUIRED_FINITE, "observer_error_final")
        if met.get(k) is not None and not math.isfinite(float(met[k]))
    ]
    if not bad:
        return None
    return f"non-finite result ({', '.join(bad)}): the closed loop diverged or overflowed"


def run_case(task: CaseTask) -> list[dict[str, Any]]:
    """Run one case: every method x controller on the case's scenario; one row each.

    ``runtime_s`` is the wall time of the simulation (the only non-deterministic
    column). ``steps`` is the case's horizon (also on error rows when it is known).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> t = CaseTask("c0", 0, {"beta": 0.9}, ("exact",), ("state",), "reference",
    ...              base=paper_example(), steps=40)
    >>> row = run_case(t)[0]
    >>> row["ise"] is None, row["error"].startswith("protocol.beta")
    (True, True)
    """
    common = {"case_id": task.case_id, "case": task.index, **task.params}
    rows: list[dict[str, Any]] = []

    def error_row(m: str, c: str, msg: str, **known: Any) -> dict[str, Any]:
        row = {
            **common,
            "method": m,
            "controller": c,
            "engine": task.engine,
            "n_agents": None,
            "steps": task.params.get("steps", task.steps),
            **dict.fromkeys(METRICS),
            "max_exact_from": None,
            "T_max": None,
            "runtime_s": None,
            "fill_steps": None,
            "exact_again_from": None,
        }
        row.update(known)
        row["error"] = msg
        return row

    def error_rows(msg: str, **known: Any) -> list[dict[str, Any]]:
        return [error_row(m, c, msg, **known) for c in task.controllers for m in task.methods]

    try:
        sc = build_case_scenario(
            task.params, task.base, task.generator, task.steps, task.redesign_gains
        )
    except PredsyncError as exc:
        return error_rows(str(exc))
    from predsync.simulation.prepared import prepare, reference_only
    from predsync.simulation.simulate import simulate

    known: dict[str, Any] = {"n_agents": sc.N, "steps": int(sc.steps)}
    try:  # the case resolved once; T_i with the design bounds tau_bar (docs/networks.md)
        run = prepare(sc)
        known["T_max"] = int(run.analysis.T_max)
    except PredsyncError as exc:
        return error_rows(str(exc), **known)
    try:
        run.design  # noqa: B018 - designed once for every method and controller
    except PredsyncError as exc:
        return error_rows(str(exc), **known)
    for c in task.controllers:
        for m in task.methods:
            t0 = time.perf_counter()
            # what only the reference engine runs (adaptive horizons, repeated stamps) goes
            # there, as simulate's engine="auto" would send it (docs/networks.md)
            engine = task.engine
            if engine == "batched" and reference_only(run, m):
                engine = "reference"
            try:
                res = simulate(
                    run,
                    method=m,
                    controller=c,
                    engine=engine,
                    record_predictions=(m == "exact"),
                )
                met = res.metrics()
                exact_from = res.exactness() if m == "exact" else {}
                fills, again = _network_numbers(res)
            except PredsyncError as exc:
                rows.append(error_row(m, c, str(exc), **known))
                continue
            rt = time.perf_counter() - t0
            del res
            reason = _not_finite(met)
            if reason is not None:
                rows.append(error_row(m, c, reason, **known, runtime_s=rt))
                continue
            mx = None
            if m == "exact" and exact_from:
                vals = [v for v in exact_from.values() if v is not None]
                mx = int(max(vals)) if len(vals) == len(exact_from) else None
            settle = met.get("settling_step")
            rows.append(
                {
                    **common,
                    "method": m,
                    "controller": c,
                    "engine": engine,
                    **known,
                    "ise": float(met["ise"]),
                    "final_abs_e": float(met["final_abs_e"]),
                    "peak_abs_e": float(met["peak_abs_e"]),
                    "settling_step": None if settle is None else int(settle),
                    "observer_error_final": _finite_or_none(met["observer_error_final"]),
                    "max_exact_from": mx,
                    "runtime_s": rt,
                    "error": None,
                    "fill_steps": fills,
                    "exact_again_from": again,
                }
            )
    return rows


def _network_numbers(res) -> tuple[int | None, int | None]:
    """``fill_steps`` (summed over edges) and, with horizons re-planned online,
    ``exact_again_from`` (the latest over the edges whose bound changed; ``None``: not by the
    end of the run, or nothing changed) of one run (docs/networks.md)."""
    net = res.network
    if net is None:
        return None, None
    fills = int(net.fill_steps().sum())
    ad = net.adaptive
    if ad is None or not ad.raises:
        return fills, None
    again = [net.exact_again_from(e) for e in ad.raises]
    return fills, None if any(a is None for a in again) else int(
        max(a for a in again if a is not None)
    )
