"""The observer protocols side by side: :func:`compare` (one Dataset) and its table.

The paper's Fig. 3 compares four observer protocols on one scenario (the methods of
:data:`predsync.core.vocabulary.METHODS`). :func:`compare_results` runs them with one design;
:func:`compare` returns their :meth:`~predsync.simulation.results.SimulationResult.to_dataset`
stacked along a dimension ``observer`` (not ``method``: ``.sel(method=...)`` is xarray's own
keyword), with the metrics as variables over ``observer``; :func:`comparison_rows` and
:func:`format_comparison` make the table ``predsync run --method all`` prints.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> ds = compare(paper_example(steps=60), observers=["exact", "uncompensated"])
>>> ds.sizes["observer"], float(ds.ise.sel(observer="exact")) < float(ds.ise[1])
(2, True)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.core.vocabulary import FIGURE_ORDER, check_method
from predsync.scenario.model import Scenario
from predsync.simulation.prepared import PREPARE_KEYS, PreparedRun, prepare

__all__ = [
    "METRIC_VARIABLES",
    "compare_results",
    "compare",
    "comparison_rows",
    "format_comparison",
    "format_network",
]

#: per-observer metric variables of :func:`compare` (name -> long_name)
METRIC_VARIABLES = {
    "ise": "ISE = sum_k sum_i |e_i(k)|^2",
    "peak_abs_e": "max over k, i of |e_i(k)|",
    "final_abs_e": "max_i |e_i(K)|",
    "settling_step": "first k from which max_i |e_i| < settle_tol (default 1e-3) holds (-1: never)",
    "observer_error_final": "max_i |xi_i(K) - v(K)|",
}


def _observers(observers: Iterable[str] | None) -> list[str]:
    if observers is None or observers == "all":
        return list(FIGURE_ORDER)
    if isinstance(observers, str):
        observers = [observers]
    out = [check_method(m) for m in observers]
    if not out:
        raise PredsyncError("observers: expected at least one observer protocol")
    if len(set(out)) != len(out):
        raise PredsyncError(f"observers: each protocol at most once, got {out}")
    return out


def compare_results(
    scenario: Scenario | PreparedRun, observers: Iterable[str] | None = None, **kwargs: Any
) -> dict[str, Any]:
    """``{observer: SimulationResult}``: :func:`~predsync.simulation.simulate.simulate` once per
    protocol, over one prepared run: one design, one realization of the network (``kwargs``
    go to :func:`~predsync.simulation.prepared.prepare` and ``simulate``; ``method`` is not
    one of them).

    ``observers`` default: the four, in the order of the paper's Fig. 3 (delay-free,
    uncompensated, exact, propagated).
    """
    from predsync.simulation.simulate import simulate

    if "method" in kwargs:
        raise PredsyncError("method: compare runs the observers= it is given; drop method=")
    names = _observers(observers)
    if isinstance(scenario, PreparedRun):
        run = scenario
    else:
        inputs = {k: kwargs.pop(k) for k in PREPARE_KEYS if k in kwargs}
        run = prepare(scenario, inputs.pop("steps", None), **inputs)
    return {m: simulate(run, method=m, **kwargs) for m in names}


def compare(scenario: Scenario, observers: Iterable[str] | None = None, **kwargs: Any) -> Any:
    """The observer protocols on one scenario as one ``xarray.Dataset`` with ``observer``.

    Every variable of :meth:`~predsync.simulation.results.SimulationResult.to_dataset` gains the
    dimension ``observer`` (variables only one protocol has, such as ``prediction`` of
    ``exact``, are ``nan`` for the others); the metrics of :data:`METRIC_VARIABLES` (and
    ``settling_time`` in seconds with ``dt``) are variables over ``observer``.

    Parameters
    ----------
    scenario : Scenario
    observers : iterable of str, optional
        Protocols (:data:`predsync.core.vocabulary.METHODS`); default the four.
    **kwargs
        For :func:`~predsync.simulation.simulate.simulate` (``controller``, ``steps``, ``record``,
        ``intersample``, ...).

    Returns
    -------
    xarray.Dataset
    """
    return dataset_of(compare_results(scenario, observers, **kwargs))


def dataset_of(results: dict[str, Any]) -> Any:
    """The Dataset of :func:`compare` from ``{observer: SimulationResult}``."""
    import pandas as pd
    import xarray as xr

    names = list(results)
    parts = [results[m].to_dataset() for m in names]
    ds = xr.concat(
        parts,
        dim=pd.Index(np.array(names, dtype=object), name="observer"),
        data_vars="all",
        coords="minimal",
        compat="override",
        join="outer",
        combine_attrs="drop_conflicts",
    )
    first = results[names[0]]
    rows = comparison_rows(results)
    for key, long_name in METRIC_VARIABLES.items():
        vals = [(-1 if r[key] is None else r[key]) for r in rows]
        ds[key] = ("observer", np.asarray(vals), {"long_name": long_name, "units": "1"})
    if first.scenario.dt is not None:
        ds["settling_time"] = (
            "observer",
            np.array([np.nan if r["settling_time"] is None else r["settling_time"] for r in rows]),
            {"long_name": "settling_step dt (nan: never)", "units": "s"},
        )
    ds["observer"].attrs["long_name"] = "observer protocol (docs/theory.md; the paper's Fig. 3)"
    ds.attrs["title"] = f"predsync compare: {first.scenario.name}, {first.controller} feedback"
    for key in ("method", "ise", "final_abs_e", "peak_abs_e", "observer_error_final"):
        ds.attrs.pop(key, None)
    return ds


def comparison_rows(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per observer: its metrics, ``settling_time`` (with ``dt``), for ``exact`` the
    largest ``prediction_exact_from`` (``exact_from``) beside ``T_max``, and the network's
    columns (docs/networks.md; ``None`` for ``delay-free``, which has no channel):
    ``within_bound``, ``guarantee``, ``fill_steps`` (steps at which some receiver filled by
    ``S``, over all edges), ``max_age`` (the oldest message used) and ``lost_messages``."""
    rows = []
    for name, res in results.items():
        m = res.metrics()
        dt = res.scenario.dt
        ex = res.exactness() if name == "exact" else {}
        k0 = list(ex.values())
        exact_from = None if (not k0 or any(k is None for k in k0)) else max(k0)
        settle = m["settling_step"]
        rows.append(
            {
                "observer": name,
                **{k: m[k] for k in METRIC_VARIABLES},
                "settling_time": None if settle is None or dt is None else settle * dt,
                "exact_from": exact_from,
                "T_max": max(res.analysis.T.values(), default=0),
                **_network_columns(res),
            }
        )
    return rows


def _network_columns(res: Any) -> dict[str, Any]:
    """The network's columns of one observer's row (:func:`comparison_rows`)."""
    net = res.network_summary()
    if not net:
        return dict.fromkeys(
            ("within_bound", "guarantee", "fill_steps", "max_age", "lost_messages")
        )
    ages = [a for a in net["max_age"].values() if a is not None]
    return {
        "within_bound": net["within_bound"],
        "guarantee": net["guarantee"],
        "fill_steps": int(sum(net["fill_steps"].values())),
        "max_age": max(ages) if ages else None,
        "lost_messages": net["lost_messages"],
    }


def format_network(results: dict[str, Any]) -> list[str]:
    """The network's lines under the table of ``predsync run --method all``: the policy and
    the realization, the exact method's guarantee, and per edge ``tau``, ``tau_bar`` and every
    observer's oldest message used and fill steps (nothing over the ideal network)."""
    over = {m: r for m, r in results.items() if r.network is not None}
    if not over:
        return []
    nets = {m: r.network_summary() for m, r in over.items()}
    first = next(iter(nets.values()))
    real = first["realization"]
    ideal = (
        real == "ideal" and not first["bounds"] and all(n["within_bound"] for n in nets.values())
    )
    lost = first["lost_messages"]
    what = "ideal network" if real == "ideal" else f"realization {real}"
    lines = [
        f"network: receive {first['receive']}, send {first['send']}; {what}"
        + (f", {lost:,} messages lost" if lost else "")
    ]
    if ideal:
        return lines
    if "exact" in nets:  # the guarantee is the exact method's (its predictions are exact)
        lines.append(f"guarantee (exact): {nets['exact']['guarantee']}")
    res0 = next(iter(over.values()))
    tau = {f"{e.source}->{e.target}": e.delay for e in res0.scenario.edges}
    head = f"{'edge':<7} {'tau':>4} {'tau_bar':>7}" + "".join(f"  {m:>15}" for m in nets)
    lines.append(head + "   (max age / fill steps)")
    for edge in first["fill_steps"]:
        cells = []
        for n in nets.values():
            age = n["max_age"][edge]
            cells.append(f"{'-' if age is None else age}/{n['fill_steps'][edge]}")
        tb = first["bounds"].get(edge, tau[edge])
        lines.append(f"{edge:<7} {tau[edge]:>4} {tb:>7}" + "".join(f"  {c:>15}" for c in cells))
    return lines


def format_comparison(
    rows: Sequence[dict[str, Any]], dt: float | None = None, settle_tol: str = "1e-3"
) -> str:
    """The comparison as a fixed-width text table (``predsync run --method all``).

    Examples
    --------
    >>> print(format_comparison([{"observer": "exact", "ise": 28.08, "peak_abs_e": 0.95,
    ...     "final_abs_e": 1e-9, "settling_step": 43, "settling_time": None,
    ...     "observer_error_final": 0.0, "exact_from": 15, "T_max": 27}]))
    observer    ISE  peak |e|  final |e|  |e|<1e-3 from k  |xi-v| at K  exact from k (T_max)
    --------  -----  --------  ---------  ---------------  -----------  --------------------
    exact     28.08      0.95      1e-09               43            0  15 (27)
    """
    from predsync.core.text import format_table

    table = []
    for r in rows:
        row = dict(r)
        row["exact"] = (
            "-" if r["observer"] != "exact" else
            "never" if r["exact_from"] is None else f"{r['exact_from']} ({r['T_max']})"
        )  # fmt: skip
        table.append(row)
    cols = [
        ("observer", "observer"),
        ("ise", "ISE"),
        ("peak_abs_e", "peak |e|"),
        ("final_abs_e", "final |e|"),
        ("settling_step", f"|e|<{settle_tol} from k"),
    ]
    if dt is not None:
        cols.append(("settling_time", "from t (s)"))
    cols += [("observer_error_final", "|xi-v| at K"), ("exact", "exact from k (T_max)")]
    if any(r.get("within_bound") is False or r.get("fill_steps") for r in rows):
        for row in table:  # over a real network: the columns of the guarantee
            wb = row.get("within_bound")
            row["bound"] = "-" if wb is None else "within" if wb else "beyond"
            row["fills"] = "-" if row.get("fill_steps") is None else row["fill_steps"]
        cols += [("bound", "bound"), ("fills", "fill steps")]
    return format_table(table, cols)
