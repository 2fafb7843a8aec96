"""``predsync reproduce paper``: the paper's numerical example (Section 6.1, Figs. 2-3).

:func:`reproduce_paper` runs the paper example (:func:`predsync.scenarios.paper_example`,
the same numbers as ``scenarios/paper_example.toml``) with the four observer protocols
and both controllers and writes into ``out_dir``:

==========================  ================================================================
``fig2_exosystem.png``      Fig. 2: exosystem states ``v(k)`` and reference output ``-F v(k)``
``fig3_state.png``          Fig. 3 a-d, state feedback (Theorem 1)
``fig3_output.png``         Fig. 3 a-d, output feedback (Theorem 2), shipped initial states
``fig3_output_x0.png``      Fig. 3 a-d, output feedback, ``x_i(0) = [0.1, 0, 0]``, ``xhat_i(0) = 0``
``fig_exactness.png``       prediction errors ``|Xi_{i,r}(k) - xi_i(k+tau_{i,r})|`` per edge
``fig_observer.png``        distributed observer errors ``|xi_i(k) - v(k)|`` per method
``metrics.csv``             ISE, peak ``|e|``, settling step, ... per method and controller
``exactness.csv``           ``prediction_exact_from`` per agent edge beside ``T_i``
``load.csv``                communication load (Table 1) per node
``tables.txt``              the three tables as printed
``paper_summary.json``      everything above as numbers
``index.html``              the page that shows all of it (:func:`write_index`)
==========================  ================================================================

Columns of Fig. 3 (the paper's order): (a) ``delay-free``, (b) ``uncompensated``,
(c) ``exact``, (d) ``propagated`` (in the spirit of Xu et al. 2017).
"""

from __future__ import annotations

import csv
import html
import io
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from predsync.fileio import write_atomic
from predsync.vocabulary import FIGURE_ORDER

__all__ = [
    "COLUMN_TITLES",
    "RUNS",
    "FIGURE_CAPTIONS",
    "X0_EXTRA",
    "paper_runs",
    "metrics_rows",
    "exactness_rows",
    "load_rows",
    "format_table",
    "reproduce_paper",
    "write_index",
]

#: column titles of Fig. 3
COLUMN_TITLES = {
    "delay-free": "(a) without communication delays",
    "uncompensated": "(b) without delay compensation",
    "exact": "(c) with delay compensation (exact)",
    "propagated": "(d) method of Xu et al. 2017 (propagated)",
}
#: the plant initial state of the extra output-feedback run (observer starts at zero);
#: small enough that the observer transient does not hide the effect of the delays
X0_EXTRA = (0.1, 0.0, 0.0)
_X0 = "[" + ", ".join(f"{c:g}" for c in X0_EXTRA) + "]"

#: run keys -> (controller, description); ``output-x0`` has a nonzero plant initial state
RUNS = {
    "state": ("state", "state feedback (Theorem 1), shipped initial states"),
    "output": ("output", "output feedback (Theorem 2), shipped initial states"),
    "output-x0": (
        "output",
        f"output feedback (Theorem 2), x_i(0) = {_X0}, xhat_i(0) = 0 (extra run)",
    ),
}

#: one-line captions of the figures (also used by :func:`write_index`)
FIGURE_CAPTIONS = {
    "fig2_exosystem.png": (
        "Fig. 2 - evolution of the exosystem: top, the exosystem states v_1(k), v_2(k) "
        "(v(k+1) = S v(k), omega = 1.2); bottom, the reference output -F v(k) = v_2(k) that "
        "every agent output y_i must track (first 50 steps)."
    ),
    "fig3_state.png": (
        "Fig. 3, distributed state feedback u_i = K_i x_i + K_xi_i xi_i: rows outputs y_i "
        "(reference -F v dashed), regulated outputs e_i = y_i + F v, inputs u_i; columns "
        "(a) without delays, (b) delays uncompensated, (c) exact delay compensation, "
        "(d) Xu et al. 2017 (propagated); y-limits shared per row."
    ),
    "fig3_output.png": (
        "Fig. 3 for dynamic output feedback (Luenberger observer) with the shipped zero "
        "initial states: since x_i(0) = xhat_i(0) = 0 the observer error is zero for all k, "
        "so this run equals the state-feedback run exactly (checked to 0 difference)."
    ),
    "fig3_output_x0.png": (
        "Extra run, not in the paper: output feedback with plant initial state "
        f"x_i(0) = {_X0} and xhat_i(0) = 0, so the Luenberger observer is visible; "
        "the fourth row is the observer error |x_i(k) - xhat_i(k)| (log scale)."
    ),
    "fig_exactness.png": (
        "Exactness (Lemma 1): prediction error |Xi_{i,r}(k) - xi_i(k + tau_{i,r})| of "
        "the exact method on every agent edge, log scale, with T_i of the sender (red dashed) "
        "and the measured prediction_exact_from (black triangle); zeros drawn at 1e-17."
    ),
    "fig_observer.png": (
        "Distributed observer errors |xi_i(k) - v(k)| of the four methods (log scale): "
        "with exact compensation they decay at the delay-free rate once the predictions are "
        "exact (Lemma 1); uncompensated, some never converge; propagated, they converge later."
    ),
}


def _simulate(*args: Any, **kwargs: Any) -> Any:
    from predsync.simulate import simulate

    return simulate(*args, **kwargs)


def _extra_x0_scenario(scenario: Any) -> Any:
    """The scenario with ``x_i(0) = X0_EXTRA`` (padded/truncated to ``n_i``), ``xhat_i(0) = 0``."""
    agents = []
    for ag in scenario.agents:
        x0 = np.zeros(ag.n)
        m = min(ag.n, len(X0_EXTRA))
        x0[:m] = X0_EXTRA[:m]
        agents.append(replace(ag, x0=x0, xhat0=np.zeros(ag.n)))
    return replace(scenario, agents=tuple(agents), name=f"{scenario.name}-x0")


def paper_runs(steps: int | None = None, quiet: bool = True) -> dict[str, dict[str, Any]]:
    """Simulate the paper example for every run key of :data:`RUNS` and every method.

    Parameters
    ----------
    steps : int, optional
        Horizon ``K``; the scenario's (300) by default.
    quiet : bool
        No progress lines.

    Returns
    -------
    dict
        ``{run_key: {method: SimulationResult}}``.
    """
    from predsync.design import design
    from predsync.scenarios import paper_example

    base = paper_example() if steps is None else paper_example(steps=int(steps))
    scenarios = {"state": base, "output": base, "output-x0": _extra_x0_scenario(base)}
    dz = design(base)  # initial states do not enter the design
    runs: dict[str, dict[str, Any]] = {}
    for key, (controller, _desc) in RUNS.items():
        runs[key] = {}
        for method in FIGURE_ORDER:
            if not quiet:
                print(f"  simulating {method:13s} {key}", flush=True)
            runs[key][method] = _simulate(
                scenarios[key], method=method, controller=controller, design=dz
            )
    return runs


def _num(x: Any) -> Any:
    """Plain JSON number (``None`` kept)."""
    if x is None:
        return None
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    return float(x)


def metrics_rows(runs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run key and method: the result's :meth:`metrics`, as plain numbers."""
    rows = []
    for key, by_method in runs.items():
        for method, res in by_method.items():
            m = res.metrics()
            rows.append(
                {
                    "run": key,
                    "controller": res.controller,
                    "method": method,
                    "ise": _num(m["ise"]),
                    "peak_abs_e": _num(m["peak_abs_e"]),
                    "settling_step": _num(m["settling_step"]),
                    "final_abs_e": _num(m["final_abs_e"]),
                    "observer_error_final": _num(m["observer_error_final"]),
                }
            )
    return rows


def exactness_rows(result: Any) -> list[dict[str, Any]]:
    """``prediction_exact_from`` of every agent edge beside ``T_i`` of the sender."""
    ex = result.exactness()
    delays = result.scenario.delays()
    T = result.analysis.T
    rows = []
    for (i, r), k0 in sorted(ex.items()):
        rows.append(
            {
                "edge": f"{i}->{r}",
                "sender": int(i),
                "receiver": int(r),
                "tau": int(delays[(i, r)]),
                "T_sender": int(T[i]),
                "prediction_exact_from": _num(k0),
                "within_T": bool(k0 is not None and k0 <= T[i]),
            }
        )
    return rows


def load_rows(analysis: Any) -> list[dict[str, Any]]:
    """Table 1 per node: in-degree, ``w_i``, ``T_i``, arrays received and sent per step."""
    load = analysis.load
    rows = []
    for n in sorted(analysis.w):
        rows.append(
            {
                "node": "0 (exosystem)" if n == 0 else str(n),
                "in_degree": int(analysis.in_degree.get(n, 0)),
                "w": int(analysis.w[n]),
                "T": _num(analysis.T.get(n)),
                "received_arrays": int(load["received"][n]),
                "sent_arrays": int(load["sent"][n]),
            }
        )
    return rows


def _fmt(x: Any, spec: str = ".4g") -> str:
    if x is None:
        return "never"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def format_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    """A fixed-width text table of ``rows`` with ``columns = [(key, header), ...]``.

    Text columns are left-aligned, numbers right-aligned; ``None`` prints as ``never``.

    Examples
    --------
    >>> print(format_table([{"m": "exact", "ise": 28.08, "k": None}],
    ...                    [("m", "method"), ("ise", "ISE"), ("k", "settled")]))
    method    ISE  settled
    ------  -----  -------
    exact   28.08    never
    """
    cells = [[_fmt(r[k]) for k, _ in columns] for r in rows]
    heads = [h for _, h in columns]
    left = [all(isinstance(r[k], str) for r in rows) for k, _ in columns]
    widths = [max(len(h), *(len(c[j]) for c in cells)) for j, h in enumerate(heads)]

    def line(items: list[str]) -> str:
        return "  ".join(
            s.ljust(w) if lf else s.rjust(w) for s, w, lf in zip(items, widths, left, strict=True)
        ).rstrip()

    lines = [line(heads), "  ".join("-" * w for w in widths)]
    lines += [line(c) for c in cells]
    return "\n".join(lines)


METRICS_COLUMNS = [
    ("run", "run"),
    ("method", "method"),
    ("ise", "ISE"),
    ("peak_abs_e", "peak |e|"),
    ("settling_step", "|e|<1e-3 from k"),
    ("final_abs_e", "|e(K)|"),
    ("observer_error_final", "|xi(K)-v(K)|"),
]
EXACTNESS_COLUMNS = [
    ("edge", "edge i->r"),
    ("tau", "tau_i,r"),
    ("T_sender", "T_i"),
    ("prediction_exact_from", "prediction_exact_from"),
    ("within_T", "<= T_i"),
]
LOAD_COLUMNS = [
    ("node", "node"),
    ("in_degree", "d_i^-"),
    ("w", "w_i"),
    ("T", "T_i"),
    ("received_arrays", "received arrays/step"),
    ("sent_arrays", "sent arrays/step"),
]
LOAD_TOTALS = ("full_window_arrays", "C_max", "C_bound", "shift_register")


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    write_atomic(path, buf.getvalue())


def _max_diff(a: Any, b: Any) -> float:
    """Largest absolute difference of the trajectories of two runs."""
    d = 0.0
    for name in ("v", "xi", "y", "e"):
        d = max(d, float(np.max(np.abs(np.asarray(getattr(a, name)) - getattr(b, name)))))
    for name in ("x", "u"):
        for p, q in zip(getattr(a, name), getattr(b, name), strict=True):
            d = max(d, float(np.max(np.abs(np.asarray(p) - q))))
    return d


def reproduce_paper(out_dir: Path, quiet: bool = False, *, steps: int | None = None) -> dict:
    """Reproduce Section 6.1 (Figs. 2-3 and the tables) into ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        Created if missing; existing files of the same names are overwritten.
    quiet : bool
        Print nothing (otherwise progress and the three tables).
    steps : int, optional
        Horizon ``K`` (the paper example's 300 by default).

    Returns
    -------
    dict
        The contents of ``paper_summary.json``: ``metrics`` ``{run: {method: {...}}}``,
        ``exactness`` ``{"i->r": {...}}``, ``prediction_exact_from`` ``{"i->r": k0}``,
        ``T``, ``w``, ``load``, ``output_equals_state``, ``figures``, ``files``.
    """
    from predsync.report import figures as figs

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not quiet:
        print(f"predsync reproduce paper -> {out}/")
    runs = paper_runs(steps=steps, quiet=quiet)
    state = runs["state"]
    exact = state["exact"]
    analysis = exact.analysis
    sc = exact.scenario

    # ---- figures -------------------------------------------------------------------
    titles = [COLUMN_TITLES[m] for m in FIGURE_ORDER]
    k_max = min(80, exact.steps)
    fig_specs = {
        "fig2_exosystem.png": lambda: figs.exosystem_figure(exact, k_max=50),
        "fig3_state.png": lambda: figs.comparison_figure(
            [state[m] for m in FIGURE_ORDER],
            titles,
            suptitle="Fig. 3: distributed state feedback (paper example, "
            f"first {k_max} of {exact.steps} steps)",
            k_max=k_max,
        ),
        "fig3_output.png": lambda: figs.comparison_figure(
            [runs["output"][m] for m in FIGURE_ORDER],
            titles,
            suptitle="Fig. 3 for dynamic output feedback, shipped initial states "
            "$x_i(0) = \\hat{x}_i(0) = 0$ (identical to state feedback)",
            k_max=k_max,
        ),
        "fig3_output_x0.png": lambda: figs.comparison_figure(
            [runs["output-x0"][m] for m in FIGURE_ORDER],
            titles,
            suptitle=f"Extra run: dynamic output feedback with $x_i(0) = {_X0}$, "
            "$\\hat{x}_i(0) = 0$ (Luenberger observer visible)",
            k_max=k_max,
            observer_row=True,
        ),
        "fig_exactness.png": lambda: figs.prediction_error_figure(exact, k_max=80),
        "fig_observer.png": lambda: figs.observer_error_figure(
            [state[m] for m in FIGURE_ORDER], titles, k_max=k_max
        ),
    }
    for name, make in fig_specs.items():
        figs.save_figure(make(), out / name)
        if not quiet:
            print(f"  wrote {name}")

    # ---- tables --------------------------------------------------------------------
    mrows = metrics_rows(runs)
    erows = exactness_rows(exact)
    lrows = load_rows(analysis)
    _write_csv(out / "metrics.csv", mrows)
    _write_csv(out / "exactness.csv", erows)
    _write_csv(out / "load.csv", lrows)
    load = analysis.load
    totals = {k: int(load[k]) for k in LOAD_TOTALS}
    text = "\n\n".join(
        [
            f"Metrics per method and controller (paper example, K = {exact.steps}; "
            "ISE = sum_k sum_i |e_i(k)|^2)\n" + format_table(mrows, METRICS_COLUMNS),
            "Exactness (Lemma 1): prediction_exact_from per agent edge beside T_i of the "
            "sender\n" + format_table(erows, EXACTNESS_COLUMNS),
            f"Communication load (Table 1, q = {sc.q} scalars per array)\n"
            + format_table(lrows, LOAD_COLUMNS)
            + "\n"
            + "  ".join(f"{k} = {v}" for k, v in totals.items()),
        ]
    )
    write_atomic(out / "tables.txt", text + "\n")
    if not quiet:
        print()
        print(text)

    diff = _max_diff(runs["output"]["exact"], state["exact"])
    diff = max(diff, *(_max_diff(runs["output"][m], state[m]) for m in FIGURE_ORDER))
    metrics: dict[str, dict[str, Any]] = {}
    for r in mrows:
        metrics.setdefault(r["run"], {})[r["method"]] = {
            k: r[k]
            for k in ("ise", "peak_abs_e", "settling_step", "final_abs_e", "observer_error_final")
        }
    summary = {
        "scenario": sc.name,
        "steps": int(exact.steps),
        "beta": float(exact.design.beta),
        "methods": list(FIGURE_ORDER),
        "runs": {k: d for k, (_c, d) in RUNS.items()},
        "delays": {f"{j}->{i}": int(t) for (j, i), t in sorted(sc.delays().items())},
        "T": {str(k): int(v) for k, v in analysis.T.items()},
        "w": {str(k): int(v) for k, v in analysis.w.items()},
        "metrics": metrics,
        "exactness": {
            r["edge"]: {k: r[k] for k in ("tau", "T_sender", "prediction_exact_from", "within_T")}
            for r in erows
        },
        "prediction_exact_from": {r["edge"]: r["prediction_exact_from"] for r in erows},
        "load": {"per_node": lrows, **totals},
        "output_equals_state": bool(diff == 0.0),
        "output_minus_state_max_abs": diff,
        "figures": {name: FIGURE_CAPTIONS[name] for name in fig_specs},
        "files": sorted([*fig_specs, "metrics.csv", "exactness.csv", "load.csv", "tables.txt"]),
    }
    write_atomic(out / "paper_summary.json", json.dumps(summary, indent=2) + "\n")
    write_index(out)
    if not quiet:
        print(f"\n  output feedback (shipped ICs) - state feedback: max |difference| = {diff:.3g}")
        print(f"  wrote {out / 'index.html'}")
    return summary


# ---- HTML -----------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto;
       max-width: 1180px; padding: 1.2em 1.5em 3em; color: #1d1d1f; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; border-bottom: 1px solid #ddd; padding-bottom: 0.2em; margin-top: 2em; }
figure { margin: 1.2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #e4e4e4; }
figcaption { font-size: 0.92em; color: #444; margin-top: 0.3em; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.6em 0 1em; }
th, td { border: 1px solid #d8d8d8; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f4f6; }
td.l, th.l { text-align: left; }
tr.best td { background: #eef7ee; }
.bad { color: #b00020; font-weight: 600; }
.note { font-size: 0.92em; color: #444; }
code { background: #f3f4f6; padding: 0 0.2em; border-radius: 3px; }
nav a { margin-right: 1em; }
"""


def _e(x: Any) -> str:
    return html.escape(str(x))


def _html_table(
    rows: list[dict[str, Any]], columns: list[tuple[str, str]], left: tuple[str, ...] = ()
) -> str:
    head = "".join(
        f'<th class="l">{_e(h)}</th>' if k in left else f"<th>{_e(h)}</th>" for k, h in columns
    )
    body = []
    for r in rows:
        tds = []
        for k, _h in columns:
            v = r.get(k)
            cls = ' class="l"' if k in left else ""
            if isinstance(v, bool) and not v:
                tds.append(f'<td{cls}><span class="bad">NO</span></td>')
            else:
                tds.append(f"<td{cls}>{_e(_fmt(v))}</td>")
        body.append("<tr>" + "".join(tds) + "</tr>")
    return (
        f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n"
        + "\n".join(body)
        + "\n</tbody>\n</table>"
    )


def _figure_html(out: Path, name: str, caption: str) -> str:
    if not (out / name).exists():
        return ""
    return (
        f'<figure id="{_e(Path(name).stem)}"><a href="{_e(name)}"><img src="{_e(name)}" '
        f'alt="{_e(caption)}" loading="lazy"></a>\n<figcaption>{_e(caption)}</figcaption></figure>'
    )


def _paper_section(out: Path, s: dict[str, Any]) -> str:
    figs = s.get("figures", FIGURE_CAPTIONS)
    mrows = []
    for run, by_method in s["metrics"].items():
        for method, m in by_method.items():
            mrows.append({"run": run, "method": method, **m})
    erows = [{"edge": edge, **v} for edge, v in s["exactness"].items()]
    lrows = s["load"]["per_node"]
    delays = ", ".join(f"tau({k}) = {v}" for k, v in s["delays"].items())
    T = ", ".join(f"T_{k} = {v}" for k, v in s["T"].items() if k != "0")
    totals = "".join(f"<th>{_e(k)}</th>" for k in LOAD_TOTALS)
    tot_vals = "".join(f"<td>{_e(s['load'][k])}</td>" for k in LOAD_TOTALS)
    same = s.get("output_equals_state")
    diff = s.get("output_minus_state_max_abs")
    parts = [
        '<h2 id="paper">Paper example (Section 6.1)</h2>',
        f'<p class="note">Scenario <code>{_e(s["scenario"])}</code>: 4 heterogeneous agents, '
        f"exosystem with omega = 1.2, beta = {_e(s['beta'])}, K = {_e(s['steps'])} steps; "
        f"delays {_e(delays)}. Exactness times (Lemma 1): {_e(T)}.</p>",
        _figure_html(out, "fig2_exosystem.png", figs.get("fig2_exosystem.png", "")),
        _figure_html(out, "fig3_state.png", figs.get("fig3_state.png", "")),
        _figure_html(out, "fig3_output.png", figs.get("fig3_output.png", "")),
        f'<p class="note">Output feedback with the shipped initial states minus state '
        f"feedback: max |difference| over all trajectories = {_e(_fmt(diff, '.3g'))} "
        f"({'identical' if same else 'not identical'}).</p>",
        _figure_html(out, "fig3_output_x0.png", figs.get("fig3_output_x0.png", "")),
        '<h2 id="metrics">Metrics per method and controller</h2>',
        '<p class="note">ISE = sum over k = 0..K and agents of |e_i(k)|^2; peak |e| = '
        "max over k and i of |e_i(k)|; settled from k = first step after which "
        "max_i |e_i| &lt; 1e-3 stays (never: not within K). Runs: "
        + "; ".join(f"<b>{_e(k)}</b>: {_e(v)}" for k, v in s["runs"].items())
        + '. Files: <a href="metrics.csv">metrics.csv</a>, '
        '<a href="paper_summary.json">paper_summary.json</a>.</p>',
        _html_table(mrows, METRICS_COLUMNS, left=("run", "method")),
        '<h2 id="exactness">Exactness of the predictions (Lemma 1)</h2>',
        '<p class="note">prediction_exact_from = smallest k0 with '
        "|Xi_{i,r}(k) - xi_i(k + tau_{i,r})| &lt;= 1e-9 (1 + |xi_i(k + tau_{i,r})|) for all "
        "k0 &lt;= k &lt;= K - tau_{i,r}; Lemma 1 says it is at most T_i of the sender "
        "(exact method; the observers do not depend on the controller). File: "
        '<a href="exactness.csv">exactness.csv</a>.</p>',
        _html_table(erows, EXACTNESS_COLUMNS, left=("edge",)),
        _figure_html(out, "fig_exactness.png", figs.get("fig_exactness.png", "")),
        _figure_html(out, "fig_observer.png", figs.get("fig_observer.png", "")),
        '<h2 id="load">Communication load (Table 1)</h2>',
        '<p class="note">q-dimensional arrays per step under full-prediction-window '
        "transmission: a node receives its window {0..w_i} on every in-edge. "
        "full_window_arrays = sum_i d_i^- (w_i + 1); C_max = q full_window_arrays scalars; "
        "C_bound = q |E| (1 + (tau_max - 1) L_max); shift_register = q |E| (load after exact "
        'compensation). File: <a href="load.csv">load.csv</a>.</p>',
        _html_table(lrows, LOAD_COLUMNS, left=("node",)),
        f"<table><thead><tr>{totals}</tr></thead><tbody><tr>{tot_vals}</tr></tbody></table>",
    ]
    return "\n".join(p for p in parts if p)


def write_index(out_dir: Path) -> Path:
    """Write ``out_dir/index.html``: the paper reproduction and links to the other studies.

    Shows every figure with its one-line caption and the metrics, exactness and load
    tables from ``paper_summary.json`` (if :func:`reproduce_paper` has run into
    ``out_dir``); links ``sir.html`` (the SIR study) and every ``studies/*/index.html``
    that exist. Plain HTML with inline CSS, images by relative path.

    Parameters
    ----------
    out_dir : Path

    Returns
    -------
    Path
        The written ``index.html``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary_path = out / "paper_summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    nav = []
    body = []
    if summary is not None:
        nav += [
            '<a href="#paper">Paper example</a>',
            '<a href="#metrics">Metrics</a>',
            '<a href="#exactness">Exactness</a>',
            '<a href="#load">Communication load</a>',
        ]
        body.append(_paper_section(out, summary))
    else:
        body.append(
            '<p class="note">The paper reproduction has not been run into this directory '
            "(<code>predsync reproduce paper --out DIR</code>).</p>"
        )
    others = []
    if (out / "sir.html").exists():
        others.append(
            '<li><a href="sir.html">SIR epidemic application (Section 6.2, Figs. 7-8)</a></li>'
        )
    for idx in sorted(out.glob("studies/*/index.html")):
        rel = idx.relative_to(out).as_posix()
        others.append(f'<li><a href="{_e(rel)}">Study: {_e(idx.parent.name)}</a></li>')
    if others:
        nav.append('<a href="#other">Other studies</a>')
        body.append('<h2 id="other">Other studies</h2>\n<ul>\n' + "\n".join(others) + "\n</ul>")
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>predsync - reproduction of the exact outflow predictor paper</title>
<style>{_CSS}</style>
</head>
<body>
<h1>predsync: reproduction</h1>
<p class="note">Exact compensation of communication delays in networked control of
heterogeneous multi-agent systems. Generated by <code>predsync reproduce</code>.</p>
<nav>{" ".join(nav)}</nav>
{chr(10).join(body)}
</body>
</html>
"""
    path = out / "index.html"
    write_atomic(path, page)
    return path
