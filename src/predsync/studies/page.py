"""The study's page: the summary figure (``DIR/summary.png``) and ``DIR/index.html``.

Kept apart from the numbers (:mod:`.summary`) so that the page can move onto the shared
report templates without touching how a study runs. matplotlib is imported only here,
and only when a figure is drawn.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from predsync.fileio import atomic_path, write_atomic

from .spec import Study
from .summary import gain_table, headline_lines, plot_spec

__all__ = ["write_summary_figure", "write_index"]


def write_summary_figure(study: Study, df, path: Path) -> None:
    """The study's summary figure (ISE vs the swept parameter, or the gain histogram)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kind, x = plot_spec(study)
    ok = df[df["error"].isna() & df["ise"].notna() & (df["ise"] > 0)]
    if kind == "histogram":
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        gains = gain_table(study, df)
        ax = axes[0]
        if len(gains):
            lg = np.log10(gains["gain"].to_numpy())
            ax.hist(lg, bins=40, color="C0")
            ax.axvline(0, color="k", lw=1)
            ax.set_xlabel("log10 ISE(propagated) / ISE(exact)")
            ax.set_ylabel("cases")
            ax.set_title(f"gain of exact over propagated ({len(gains)} cases)")
        else:
            for m, g in ok.groupby("method", sort=False):
                ax.hist(np.log10(g["ise"]), bins=40, alpha=0.5, label=m)
            ax.set_xlabel("log10 ISE")
            ax.legend()
        ax = axes[1]
        if x is not None and x in ok and len(gains):
            xs = ok.drop_duplicates("case").set_index("case")[x]
            gx = gains.assign(x=gains["case"].map(xs))
            ax.scatter(gx["x"], gx["gain"], s=8, alpha=0.5, color="C0")
            med = gx.groupby("x")["gain"].median()
            ax.plot(med.index, med.to_numpy(), color="C3", lw=1.5, label="median")
            ax.axhline(1.0, color="k", lw=1)
            ax.set_xlabel(x)
            ax.set_ylabel("ISE(propagated) / ISE(exact)")
            ax.legend(fontsize=8)
            ax.set_title(f"gain vs {x}")
        elif x is not None and x in ok:
            for k, (m, g) in enumerate(ok.groupby("method", sort=False)):
                ax.scatter(g[x], g["ise"], s=6, alpha=0.5, label=m, color=f"C{k}")
            ax.set_xlabel(x)
            ax.set_yscale("log")
            ax.set_ylabel("ISE")
            ax.legend(fontsize=8)
            ax.set_title(f"ISE vs {x}")
        else:
            ax.axis("off")
    elif kind == "line":
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        for k, ((m, c), g) in enumerate(ok.groupby(["method", "controller"], sort=False)):
            s = g.groupby(x)["ise"].median()
            ls = "-" if c == "state" else "--"
            ax.plot(
                s.index, s.to_numpy(), ls, marker="o", ms=3, label=f"{m} ({c})", color=f"C{k % 10}"
            )
        ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel("ISE (median over cases)")
        ax.set_title(f"{study.name}: ISE vs {x}")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        groups = [
            (f"{m}\n{c}", g["ise"].to_numpy())
            for (m, c), g in ok.groupby(["method", "controller"], sort=False)
        ]
        if groups:
            ax.boxplot([g for _, g in groups], tick_labels=[n for n, _ in groups])
        ax.set_yscale("log")
        ax.set_ylabel("ISE")
        ax.set_title(f"{study.name}: ISE per method")
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def write_index(study: Study, df, summary: dict, out_dir: Path) -> None:
    """``out_dir/index.html``: the figure, the headline numbers and the table head."""
    import pandas as pd

    def cell(v: object) -> object:  # empty for a missing value (not <NA>), 4 digits for a float
        if v is None or v is pd.NA or (isinstance(v, float) and v != v):
            return ""
        return f"{v:.4g}" if isinstance(v, float) else v

    lines = html.escape("\n".join(headline_lines(summary)))
    head = df.head(20).astype(object).map(cell).to_html(index=False)
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>predsync study {html.escape(study.name)}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}
table{{border-collapse:collapse;font-size:80%}}td,th{{border:1px solid #ccc;padding:2px 5px}}
pre{{margin:0}}</style></head><body>
<h1>Study: {html.escape(study.name)}</h1>
<p>{html.escape(study.description)}</p>
<p><img src="summary.png" alt="summary figure" style="max-width:100%"></p>
<h2>Headline</h2><pre>{lines}</pre>
<h2>Results (first 20 of {len(df)} rows; all in <a href="results.csv">results.csv</a>,
<a href="results.parquet">results.parquet</a>)</h2>
<div style="overflow-x:auto">
{head}
</div>
</body></html>
"""
    write_atomic(out_dir / "index.html", page)
