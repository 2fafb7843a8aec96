"""The study's page: the summary figure (``DIR/summary.png``) and ``DIR/index.html``.

Kept apart from the numbers (:mod:`.summary`): the page is the report's template
``study.html.j2`` (:mod:`predsync.report.html`), so that a study's page has the look and
navigation of the other pages of an output directory. matplotlib and jinja2 are imported
only here, and only when a page is drawn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from predsync.core.fileio import atomic_path

from .parameters import parameter
from .spec import Study
from .summary import band_table, band_x, gain_table, headline_lines, plot_spec

__all__ = ["write_summary_figure", "write_index"]

#: axis labels of the swept parameters and metrics of a band figure (else the name)
_LABELS = {
    "jitter": "jitter bound J (steps)",
    "loss": "loss probability p per message",
    "burst_p_good_to_bad": "Gilbert-Elliott p_good_to_bad",
    "burst_p_bad_to_good": "Gilbert-Elliott p_bad_to_good",
    "delay_mismatch": "delay mismatch true_delay - delay (steps)",
    "bound_offset": "design bound tau_bar - (delay + jitter) (steps)",
    "margin": "design margin (steps)",
    "clock_offset": "clock offset of every agent (steps)",
    "clock_drift": "clock drift of every agent (ppm)",
    "route_change": "route change: delay step on every edge (steps)",
    "fill_steps": "fill steps (summed over edges)",
    "exact_again_from": "exact again from (step)",
    "ise": "ISE",
    "ise_ratio": "ISE ratio to the first x",
    "max_exact_from": "exact from (max over agent edges)",
    "settling_step": "settling step (|e| < 1e-3 from)",
    "peak_abs_e": "peak |e|",
    "final_abs_e": "final |e|",
}


def _band_figure(study: Study, df):
    """Median line and 5-95 % band per method against x; a row per metric, a column per
    value of ``study.plot.panels``."""
    import matplotlib.pyplot as plt

    x = band_x(study)
    panels = study.plot.get("panels")
    ys = study.plot.get("y", ["ise"])
    pvals = study.grid[panels] if panels else [None]
    fig, axes = plt.subplots(
        len(ys),
        len(pvals),
        figsize=(1.0 + 5.0 * len(pvals), 0.8 + 3.3 * len(ys)),
        squeeze=False,
        sharex=True,
    )
    colors = {m: f"C{k}" for k, m in enumerate(study.methods)}
    styles = {c: ls for c, ls in zip(study.controllers, ("-", "--"), strict=False)}
    lines = study.plot.get("lines")
    lstyles = (
        {v: ls for v, ls in zip(study.grid[lines], ("-", "--", ":", "-."), strict=False)}
        if lines
        else {}
    )
    draws = study.random.draws if study.random is not None else 1
    for r, metric in enumerate(ys):
        bt = band_table(study, df, metric)
        for c, pv in enumerate(pvals):
            ax = axes[r][c]
            sub = bt if pv is None else bt[bt["panel"] == pv]
            for (m, ctrl, lv), g in sub.groupby(
                ["method", "controller", "line"], sort=False, dropna=False
            ):
                label = m if len(study.controllers) == 1 else f"{m} ({ctrl})"
                if lines:
                    label += f", {lines} {lv}"
                col = colors.get(m, "k")
                ls = lstyles.get(lv, styles.get(ctrl, "-"))
                ax.plot(g[x], g["median"], ls, marker="o", ms=3, color=col, label=label)
                pooled = draws > 1 or (g["n"] > 1).any()  # cases pooled at one x: a band
                if pooled and not (metric == "ise" and "ise_ratio" in ys):
                    ax.fill_between(g[x], g["p05"], g["p95"], color=col, alpha=0.18, lw=0)
            if metric == "max_exact_from" and "T_max" in df:
                ok = df[df["error"].isna()]
                if pv is not None:
                    ok = ok[ok[panels] == pv]
                t = ok.groupby(x)["T_max"].median()
                ax.plot(t.index, t.to_numpy(), ":", color="k", lw=1.2,
                        label="max_i T_i(tau_bar), Lemma 1")  # fmt: skip
            if metric in ("ise", "peak_abs_e", "final_abs_e") and (sub["p05"] > 0).all():
                ax.set_yscale("log")
            if metric == "ise_ratio":
                ax.axhline(1.0, color="k", lw=0.8)
            ax.grid(True, which="both", alpha=0.3)
            ax.set_ylabel(
                f"ISE / ISE at {x} = {study.grid[x][0]:g} (same draw)"
                if metric == "ise_ratio"
                else _LABELS.get(metric, metric)
            )
            if r == len(ys) - 1:
                ax.set_xlabel(_LABELS.get(x, x))
            if pv is not None and r == 0:
                burst = (
                    f" (mean burst {1 / pv:g} messages)" if panels == "burst_p_bad_to_good" else ""
                )
                ax.set_title(f"{panels} = {pv}{burst}")
            if r == 0 and c == 0 or metric == "max_exact_from" and c == 0:
                ax.legend(fontsize=8)
    pooled = _pooled(study)
    band = (
        f"median and 5-95 % over {draws} draws"
        if draws > 1
        else f"median and range over {', '.join(pooled)}"
        if pooled
        else "one deterministic case (no random channel)"
    )
    fig.suptitle(f"{study.name}: {band} per value", fontsize=10)
    return fig


def _v(x) -> str:
    return x if isinstance(x, str) else f"{x:g}"


def _pooled(study: Study) -> list[str]:
    """The grid parameters a band figure pools at each value of x (neither x, nor the
    panels, nor the lines)."""
    shown = {band_x(study), study.plot.get("panels"), study.plot.get("lines")}
    return [n for n in study.grid if n not in shown and len(study.grid[n]) > 1]


def write_summary_figure(study: Study, df, path: Path) -> None:
    """The study's summary figure (ISE vs the swept parameter, or the gain histogram)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kind, x = plot_spec(study)
    ok = df[df["error"].isna() & df["ise"].notna() & (df["ise"] > 0)]
    if kind == "band":
        fig = _band_figure(study, df)
    elif kind == "histogram":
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
    elif kind == "line" and x is not None:  # load_study refuses "line" without an x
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


def _parameters(study: Study, summary: dict) -> list[tuple]:
    """The study's set-up as ``(name, value, meaning)`` rows of the page's parameter table."""
    base = {"paper": "the paper's example (Section 6.1)", "file": "scenario file",
            "generator": "random scenarios (generator)"}[study.base_kind]  # fmt: skip
    if study.base_kind == "file" and study.base_scenario is not None:
        base = f"scenario file ({study.base_scenario.name})"
    rows: list[tuple] = [
        ("cases", summary.get("planned", summary["cases"]), "grid points x random draws"),
        ("base", base, "redesigned gains" if study.redesign_gains else ""),
        ("methods", ", ".join(study.methods), ""),
        ("controllers", ", ".join(study.controllers), ""),
        ("engine", summary.get("engine", study.engine), f"asked: {study.engine}"),
    ]
    if study.steps is not None:
        rows.append(("steps", study.steps, "horizon K"))
    if study.generator:
        gen = ", ".join(f"{k} = {v}" for k, v in study.generator.items())
        rows.append(("generator", gen, "random_scenario arguments"))
    for name, values in study.grid.items():
        shown = ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values[:12])
        more = f", ... ({len(values)} values)" if len(values) > 12 else ""
        rows.append((name, shown + more, "grid"))
    if study.random is not None:
        for name, (dist, args) in sorted(study.random.params.items()):
            rows.append(
                (name, f"{dist} {list(args)}", f"{study.random.draws} draws, seed {study.seed}")
            )
    return rows


def _caption(study: Study) -> str:
    kind, x = plot_spec(study)
    if kind == "band":
        x = band_x(study)
        what = ", ".join(_LABELS.get(m, m) for m in study.plot.get("y", ["ise"]))
        pooled = _pooled(study)
        spread = (
            f"the median (line) and the 5-95 % band (shaded) over the {study.random.draws} "
            "random draws at each value"
            if study.random is not None
            else "the median (line) and the 5-95 % range (shaded) over "
            + ", ".join(f"{n} = {_v(study.grid[n][0])}..{_v(study.grid[n][-1])}" for n in pooled)
            + " at each value"
            if pooled
            else "one deterministic case per value"
        )
        panels = study.plot.get("panels")
        cols = f"; one column per {panels}" if panels else ""
        lines = study.plot.get("lines")
        if lines:
            cols += f"; one line style per {lines} ({', '.join(map(str, study.grid[lines]))})"
        if "ise_ratio" in study.plot.get("y", []):
            cols += (
                f"; the ratio divides each case's ISE by that of the same draw (network and "
                f"seed) at {x} = {study.grid[x][0]:g}, and the ISE axes show medians only "
                "(their bands would mix different networks)"
            )
        return (
            f"{what} of each method against {_LABELS.get(x, x)}: {spread}{cols}. "
            f"{x}: {parameter(x).description}."
        )
    if kind == "line":
        return f"Median ISE of each method over the cases at each value of {x} (log scale)."
    if kind == "histogram":
        return (
            "Left: ISE(propagated) / ISE(exact) per case (log10; right of 0: exact better). "
            f"Right: the same ratio against {x}, with its median."
            if x
            else "ISE(propagated) / ISE(exact) per case (log10; right of 0: exact better)."
        )
    return "ISE of each method and controller over the cases (log scale)."


def write_index(study: Study, df, summary: dict, out_dir: Path) -> None:
    """``out_dir/index.html``: headline, figure, set-up and the head of the table.

    The page uses the report's templates (``templates/study.html.j2``): the same look and
    navigation as the paper reproduction's pages when ``out_dir`` is ``DIR/studies/NAME``.
    """
    from predsync.report.html import find_site_root, frame_table, write_page

    shown = [
        c
        for c in [
            "case",
            *study.varied,
            "method",
            "controller",
            "ise",
            "settling_step",
            "max_exact_from",
            "T_max",
            "error",
        ]  # fmt: skip
        if c in df.columns
    ]
    columns, rows = frame_table(df, max_rows=20, columns=list(dict.fromkeys(shown)))
    write_page(
        out_dir / "index.html",
        "study.html.j2",
        f"Study: {study.name}",
        site_root=find_site_root(out_dir),
        study={"name": study.name, "description": study.description},
        parameters=_parameters(study, summary),
        headline=headline_lines(summary),
        figure={"src": "summary.png", "caption": _caption(study)}
        if (out_dir / "summary.png").exists()
        else None,
        results={
            "columns": columns,
            "rows": rows,
            "total": len(df),
            "missing": {"settling_step": "never", "max_exact_from": "never", "error": ""},
        },
        files=["results.csv", "results.parquet", "study.json"],
    )
