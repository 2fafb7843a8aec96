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

from .parameters import DESIGN_PARAMETERS
from .spec import Study

__all__ = ["plot_spec", "gain_table", "summarize", "headline_lines"]


def plot_spec(study: Study) -> tuple[str, str | None]:
    """The kind of the summary figure and its x parameter (``study.plot``, resolved)."""
    kind, x = study.plot.get("kind", "auto"), study.plot.get("x")
    numeric = [
        n
        for n in study.varied
        if n != "topology"
        and not (study.random and study.random.params.get(n, ("",))[0] == "choice")
    ]
    if x is None and numeric:
        x = numeric[0]
    if kind == "auto":
        if study.random is not None:
            kind = "histogram"
        elif len(study.grid) == 1 and x is not None:
            kind = "line"
        else:
            kind = "box"
    return kind, x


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
    if kind == "line" and x is not None and len(ok):
        by = ok.groupby([x, "method", "controller"], sort=True)["ise"].median()
        table: dict[str, dict[str, float]] = {
            f"{m}/{c}": {} for c in study.controllers for m in study.methods
        }
        for (xv, m, c), v in by.items():
            table.setdefault(f"{m}/{c}", {})[repr(xv) if isinstance(xv, str) else f"{xv:g}"] = (
                float(v)
            )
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
        xs = list(next(iter(series.values())).keys()) if series else []
        width = max(len(k) for k in series) if series else 10
        lines.append(f"median ISE by {x}:")
        lines.append(f"  {'':<{width}} " + " ".join(f"{v:>9}" for v in xs))
        for name, vals in series.items():
            lines.append(
                f"  {name:<{width}} " + " ".join(f"{vals.get(v, float('nan')):9.3g}" for v in xs)
            )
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
