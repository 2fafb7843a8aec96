"""Headline numbers of a results table: what ``predsync sweep`` prints and the page shows.

:func:`summarize` reduces the table to a few numbers (median ISE per method, the gain of
exact compensation over model propagation, the best value of a tuned parameter);
:func:`headline_lines` prints them. When the table covers fewer cases than the study has
(failed or not yet run), the first line says so: a headline never silently covers part of
a study.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from predsync.core.errors import StudyError

from .parameters import DESIGN_PARAMETERS
from .spec import Study, plot_spec

__all__ = [
    "gain_table",
    "with_ise_ratio",
    "band_table",
    "summarize",
    "headline_lines",
]

#: the quantiles of a band: 5 %, median, 95 % over the cases at one value of x
BAND_QUANTILES: tuple[float, float, float] = (0.05, 0.5, 0.95)


def band_x(study: Study) -> str:
    """The x parameter of a band figure: a numeric ``[grid]`` parameter (checked at load)."""
    _, x = plot_spec(study)
    if x is None:
        raise StudyError("study.plot.x: a band figure needs a numeric [grid] parameter as x")
    return x


def _key(x: Any) -> str:
    """A value of the swept parameter as a table key: ``'nominal'``, ``2``, ``0.05``."""
    return repr(x) if isinstance(x, str) else f"{x:g}"


def with_ise_ratio(study: Study, df):
    """``df`` with the column ``ise_ratio``: each row's ISE over that of its twin at the
    first value of x (the same method, controller, random draws and other grid values: for
    a jitter study, the same network and seed without jitter); empty without a twin."""
    x = band_x(study)
    keys = [*(n for n in study.varied if n != x), "method", "controller"]
    ok = df[df["error"].isna() & df["ise"].notna()]
    base = ok[ok[x] == study.grid[x][0]].set_index(keys)["ise"].rename("_twin")
    out = df.join(base, on=keys)
    return out.assign(ise_ratio=out["ise"] / out["_twin"]).drop(columns="_twin")


def band_table(study: Study, df, metric: str = "ise"):
    """The band of ``metric`` per series and value of x: 5 %, median and 95 % over cases.

    A series is a method and controller (and the value of ``study.plot.panels``, and of
    ``study.plot.lines``, when given); its name is ``"exact/state"`` or ``"exact/state
    receive='nominal'"``. Rows without the metric (an error, ``settling_step`` of a run that
    never settles) are left out; ``n`` counts the cases that have it.

    Returns
    -------
    pandas.DataFrame
        Columns ``series``, ``panel``, ``line``, ``method``, ``controller``, x, ``p05``,
        ``median``, ``p95``, ``n``; ordered by panel, the study's methods and controllers, x.
    """
    import pandas as pd

    x = band_x(study)
    panels = study.plot.get("panels")
    lines = study.plot.get("lines")
    if metric == "ise_ratio":
        df = with_ise_ratio(study, df)
    ok = df[df["error"].isna() & df[metric].notna()]
    keys = [*([panels] if panels else []), *([lines] if lines else []), "method", "controller", x]
    rows = []
    for key, g in ok.groupby(keys, sort=True):
        key = tuple(key)
        pv = key[0] if panels else None
        lv = key[1 if panels else 0] if lines else None
        m, c, xv = key[-3:]
        v = g[metric].to_numpy(dtype=float)
        lo, med, hi = np.quantile(v, BAND_QUANTILES)
        name = (
            f"{m}/{c}"
            + (f" {panels}={_key(pv)}" if panels else "")
            + (f" {lines}={_key(lv)}" if lines else "")
        )
        rows.append((name, pv, lv, m, c, xv, float(lo), float(med), float(hi), len(v)))
    out = pd.DataFrame(
        rows,
        columns=["series", "panel", "line", "method", "controller", x, "p05", "median", "p95", "n"],
    )
    order = {m: k for k, m in enumerate(study.methods)}
    corder = {c: k for k, c in enumerate(study.controllers)}
    if panels:
        porder = {v: k for k, v in enumerate(study.grid[panels])}
        out["_p"] = out["panel"].map(porder)
    else:
        out["_p"] = 0
    out["_l"] = out["line"].map({v: k for k, v in enumerate(study.grid[lines])}) if lines else 0
    out["_m"], out["_c"] = out["method"].map(order), out["controller"].map(corder)
    out = out.sort_values(["_p", "_m", "_c", "_l", x], kind="stable")
    return out.drop(columns=["_p", "_m", "_c", "_l"]).reset_index(drop=True)


def gain_table(study: Study, df):
    """Per case and controller: ``ise(propagated) / ise(exact)`` (``> 1``: exact better)."""
    import pandas as pd

    ok = df[df["error"].isna() & df["ise"].notna()]
    piv = ok.pivot_table(
        index=["case", "controller"], columns="method", values="ise", aggfunc="first"
    )
    if "exact" not in piv or "propagated" not in piv:
        return pd.DataFrame(columns=["case", "controller", "gain"])
    g = (piv["propagated"] / piv["exact"]).rename("gain").dropna().reset_index()
    return g


def summarize(study: Study, df, n_cases: int | None = None) -> dict[str, Any]:
    """Headline numbers of a results table.

    Parameters
    ----------
    study : Study
    df : pandas.DataFrame
        The results table (:func:`predsync.studies.consolidate`).
    n_cases : int, optional
        The number of cases the run covers; with it, ``planned`` and ``missing`` (cases
        of the run without rows: failed, or not run yet) are reported.

    Returns
    -------
    dict
        ``cases``, ``rows``, ``errors`` (rows whose ``error`` says why they have no
        metrics); ``planned`` and ``missing`` with ``n_cases``; ``median_ise`` per
        ``method/controller``;
        ``gain_over_propagated`` (``ise(propagated) / ise(exact)`` per case: median,
        5 % and 95 % quantiles, share of cases where exact is better) when both
        methods are compared; ``by_x`` (median ISE per method at each value of the
        plotted parameter) for a line study, and ``best_x`` (the value with the
        smallest ISE of the exact method).
    """
    kind, x = plot_spec(study)
    ok = df[df["error"].isna() & df["ise"].notna()]
    out: dict[str, Any] = {
        "study": study.name,
        "cases": int(df["case"].nunique()) if len(df) else 0,
        "rows": len(df),
        "errors": int(df["error"].notna().sum()),
        **(
            {}
            if n_cases is None
            else {"planned": n_cases, "missing": max(0, n_cases - int(df["case"].nunique()))}
        ),
        "median_ise": {
            f"{m}/{c}": float(g["ise"].median())
            for (m, c), g in ok.groupby(["method", "controller"], sort=False)
        },
    }
    gains = gain_table(study, df)
    if len(gains):
        gv = gains["gain"].to_numpy()
        out["gain_over_propagated"] = {
            "median": float(np.median(gv)),
            "p05": float(np.quantile(gv, 0.05)),
            "p95": float(np.quantile(gv, 0.95)),
            "exact_better": int((gv > 1).sum()),
            "n": len(gv),
        }
    if kind == "band" and len(ok):
        x = band_x(study)
        out["x"] = x
        out["draws"] = study.random.draws if study.random is not None else 1
        for metric in ["ise", *(m for m in study.plot.get("y", []) if m != "ise")]:
            bt = band_table(study, df, metric)
            med: dict[str, dict[str, float]] = {}
            band: dict[str, dict[str, list[float]]] = {}
            for r in bt.itertuples(index=False):
                xv = _key(getattr(r, x))
                med.setdefault(r.series, {})[xv] = r.median
                band.setdefault(r.series, {})[xv] = [r.p05, r.p95]
            if metric == "ise":
                out["by_x"], out["band_x"] = med, band
            else:
                out.setdefault("metrics_by_x", {})[metric] = med
    elif kind == "line" and x is not None and len(ok):
        by = ok.groupby([x, "method", "controller"], sort=True)["ise"].median()
        table: dict[str, dict[str, float]] = {
            f"{m}/{c}": {} for c in study.controllers for m in study.methods
        }
        for (xv, m, c), v in by.items():
            table.setdefault(f"{m}/{c}", {})[_key(xv)] = float(v)
        out["x"] = x
        out["by_x"] = table
        ex = ok[ok["method"] == "exact"]
        if len(ex) and x in DESIGN_PARAMETERS:
            best = ex.groupby(x)["ise"].median().idxmin()
            out["best_x"] = {"exact": best if isinstance(best, str) else float(best)}
    if len(ok) and "T_max" in ok:
        out["T_max_range"] = [int(ok["T_max"].min()), int(ok["T_max"].max())]
    out["runtime_s_total"] = float(df["runtime_s"].sum()) if len(df) else 0.0
    return out


def headline_lines(summary: dict[str, Any]) -> list[str]:
    """The headline numbers as short lines of text (what ``predsync sweep`` prints)."""
    missing = summary.get("missing", 0)
    covered = (
        f"{summary['cases']} of {summary['planned']} cases ({missing} missing: failed or not "
        "run; rerun with --resume)"
        if missing
        else f"{summary['cases']} cases"
    )
    lines = [f"{summary['study']}: {covered}, {summary['rows']} rows, {summary['errors']} errors"]
    if "by_x" in summary:
        x = summary["x"]
        series = summary["by_x"]
        xs = list(dict.fromkeys(v for vals in series.values() for v in vals))
        bands = summary.get("band_x") if summary.get("draws", 1) > 1 else None
        extra = summary.get("metrics_by_x", {})
        names = [*series, *(f"{n} {m}" for m, t in extra.items() for n in t)]
        width = max(len(k) for k in names) if names else 10

        def row(name: str, vals: dict) -> str:
            return f"  {name:<{width}} " + " ".join(f"{vals.get(v, float('nan')):9.3g}" for v in xs)

        if bands:
            lines.append(
                f"median ISE by {x}; below it the 5% and 95% over the {summary['draws']} draws "
                "at each value (where the draws differ):"
            )
        else:
            lines.append(f"median ISE by {x}:")
        lines.append(f"  {'':<{width}} " + " ".join(f"{v:>9}" for v in xs))
        for name, vals in series.items():
            lines.append(row(name, vals))
            b = bands.get(name, {}) if bands else {}
            if any(lo != hi for lo, hi in b.values()):  # a band of one value is left out
                for q, label in ((0, "5%"), (1, "95%")):
                    lines.append(row(f"{label:>{width}}", {v: b[v][q] for v in b}))
        for metric, table in extra.items():
            lines.append(f"median {metric} by {x}:")
            for name, vals in table.items():
                lines.append(row(f"{name} {metric}", vals))
        if "best_x" in summary:
            lines.append(
                f"exact method: smallest median ISE at {x} = {summary['best_x']['exact']:g}"
            )
    else:
        for name, v in summary["median_ise"].items():
            lines.append(f"  median ISE {name}: {v:.4g}")
    g = summary.get("gain_over_propagated")
    if g:
        lines.append(
            "ISE gain of exact over propagated (ISE_propagated / ISE_exact): "
            f"median {g['median']:.3f}x, "
            f"5-95% {g['p05']:.3f}x..{g['p95']:.3f}x; exact better in {g['exact_better']}/{g['n']}"
        )
    return lines
