"""``predsync reproduce paper``: the paper's numerical example (Section 6.1, Figs. 2-3).

:func:`reproduce_paper` runs the paper example (:func:`predsync.scenarios.paper_example`,
the same numbers as ``scenarios/paper_example.toml``) with the four observer protocols
and both controllers and writes into ``out_dir``:

==========================  ================================================================
``fig2_exosystem.png``      Fig. 2: exosystem states ``v(k)`` and reference output ``-F v(k)``
``fig3_state.png``          Fig. 3 a-d, state feedback (Theorem 1)
``fig3_output.png``         Fig. 3 a-d, output feedback (Theorem 2), shipped initial states --
                            only where it differs from state feedback (with the shipped zero
                            states it does not: the page says so with the measured difference)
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

The page leads with the answer: the four methods' ISE, synchronization step and exactness
step beside ``T_max`` (:func:`answer_rows`) and one sentence of what they mean
(:func:`answer_sentence`); it is rendered from ``paper_summary.json`` through the shared
templates of :mod:`predsync.report.html`.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from predsync.fileio import write_atomic
from predsync.report.html import format_cell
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
    "answer_rows",
    "answer_sentence",
    "index_context",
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

#: one-line captions of the figures (``{agents}``, ``{k_out}``, ``{k_max}``, ``{diff}``:
#: filled in by :func:`reproduce_paper`)
FIGURE_CAPTIONS = {
    "fig2_exosystem.png": (
        "Fig. 2 - evolution of the exosystem: top, the exosystem states v_1(k), v_2(k) "
        "(v(k+1) = S v(k), omega = 1.2); bottom, the reference output -F v(k) = v_2(k) that "
        "every agent output y_i must track (first 50 steps)."
    ),
    "fig3_state.png": (
        "Fig. 3, distributed state feedback u_i = K_i x_i + K_xi_i xi_i. Columns: (a) without "
        "delays, (b) delays uncompensated, (c) exact delay compensation, (d) Xu et al. 2017 "
        "(propagated). Top row: outputs y_i of agents {agents} (the first and the last to "
        "receive exact predictions) against the reference -F v (dashed), first {k_out} steps, "
        "one marker per step; below, for all agents and the first {k_max} steps: regulated "
        "outputs e_i = y_i + F v and inputs u_i. Y-limits are shared per row."
    ),
    "fig3_output.png": (
        "Fig. 3 for dynamic output feedback (Luenberger observer) with the shipped initial "
        "states; it differs from state feedback by at most {diff} over all trajectories."
    ),
    "fig3_output_x0.png": (
        "Extra run, not in the paper: output feedback with plant initial state "
        f"x_i(0) = {_X0} and xhat_i(0) = 0, so the Luenberger observer is visible; "
        "the fourth row is the observer error |x_i(k) - xhat_i(k)| (log scale)."
    ),
    "fig_exactness.png": (
        "Exactness (Lemma 1): prediction error |Xi_{{i,r}}(k) - xi_i(k + tau_{{i,r}})| of "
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
    cells = [[format_cell(r[k], missing="never") for k, _ in columns] for r in rows]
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
        Print nothing (otherwise progress, the answer and the three tables).
    steps : int, optional
        Horizon ``K`` (the paper example's 300 by default).

    Returns
    -------
    dict
        The contents of ``paper_summary.json``: ``headline`` (the answer in one sentence),
        ``metrics`` ``{run: {method: {...}}}``, ``exactness`` ``{"i->r": {...}}``,
        ``prediction_exact_from`` ``{"i->r": k0}``, ``T``, ``w``, ``load``,
        ``output_equals_state``, ``output_minus_state_max_abs``, ``figures``, ``files``.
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
    diff = max(_max_diff(runs["output"][m], state[m]) for m in FIGURE_ORDER)

    # ---- figures -------------------------------------------------------------------
    titles = [COLUMN_TITLES[m] for m in FIGURE_ORDER]
    k_max = min(80, exact.steps)
    k_out = min(40, exact.steps)
    agents = figs.default_output_agents(exact)
    fill = {
        "agents": " and ".join(str(i) for i in agents),
        "k_out": k_out,
        "k_max": k_max,
        "diff": f"{diff:.3g}",
    }

    def fig3(run: str, suptitle: str, **kw: Any) -> Any:
        return figs.comparison_figure(
            [runs[run][m] for m in FIGURE_ORDER],
            titles,
            suptitle=suptitle,
            k_max=k_max,
            output_agents=agents,
            output_k_max=k_out,
            **kw,
        )

    fig_specs = {
        "fig3_state.png": lambda: fig3(
            "state",
            f"Fig. 3: distributed state feedback (paper example, K = {exact.steps} steps)",
        ),
        "fig3_output.png": lambda: fig3(
            "output", "Fig. 3 for dynamic output feedback, shipped initial states"
        ),
        "fig3_output_x0.png": lambda: fig3(
            "output-x0",
            f"Extra run: dynamic output feedback with $x_i(0) = {_X0}$, "
            "$\\hat{x}_i(0) = 0$ (Luenberger observer visible)",
            observer_row=True,
        ),
        "fig2_exosystem.png": lambda: figs.exosystem_figure(exact, k_max=50),
        "fig_exactness.png": lambda: figs.prediction_error_figure(exact, k_max=80),
        "fig_observer.png": lambda: figs.observer_error_figure(
            [state[m] for m in FIGURE_ORDER], titles, k_max=k_max
        ),
    }
    if diff == 0.0:  # identical to state feedback: the page says so instead
        del fig_specs["fig3_output.png"]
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

    metrics: dict[str, dict[str, Any]] = {}
    for r in mrows:
        metrics.setdefault(r["run"], {})[r["method"]] = {
            k: r[k]
            for k in ("ise", "peak_abs_e", "settling_step", "final_abs_e", "observer_error_final")
        }
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "steps": int(exact.steps),
        "N": int(sc.N),
        "q": int(sc.q),
        "beta": float(exact.design.beta),
        "methods": list(FIGURE_ORDER),
        "runs": {k: d for k, (_c, d) in RUNS.items()},
        "delays": {f"{j}->{i}": int(t) for (j, i), t in sorted(sc.delays().items())},
        "weights": {f"{j}->{i}": float(a) for (j, i), a in sorted(sc.weights().items())},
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
        "figures": {name: FIGURE_CAPTIONS[name].format(**fill) for name in fig_specs},
        "files": sorted([*fig_specs, "metrics.csv", "exactness.csv", "load.csv", "tables.txt"]),
    }
    summary["headline"] = answer_sentence(summary)
    write_atomic(out / "paper_summary.json", json.dumps(summary, indent=2) + "\n")
    write_index(out)
    if not quiet:
        print()
        print(summary["headline"])
        print()
        print(text)
        print(f"\n  {_output_note(summary)}")
        print(f"  wrote {out / 'index.html'}")
    return summary


# ---- the page -------------------------------------------------------------------------

#: the answer table: key, header (``{T_max}`` filled in from the summary)
ANSWER_COLUMNS = [
    ("label", "method"),
    ("ise", "ISE"),
    ("peak_abs_e", "peak |e|"),
    ("settling_step", "synchronized from k"),
    ("exact_from", "predictions exact from k (T_max = {T_max})"),
]


def answer_rows(summary: dict[str, Any], run: str = "state") -> list[dict[str, Any]]:
    """The four methods of one run: ISE, peak ``|e|``, settling step, exact-from, ``T_max``.

    ``exact_from`` is the largest ``prediction_exact_from`` over the agent edges (the step
    from which every outflow prediction is exact; ``None`` if one never is) for the
    ``exact`` method; the other methods send no exact predictions (``None``).

    Examples
    --------
    >>> s = {"metrics": {"state": {"exact": {"ise": 28.1, "peak_abs_e": 0.95,
    ...      "settling_step": 43}}}, "prediction_exact_from": {"1->2": 4, "3->4": 15},
    ...      "T": {"0": 0, "1": 4, "4": 27}, "methods": ["exact"]}
    >>> [(r["method"], r["exact_from"], r["T_max"]) for r in answer_rows(s)]
    [('exact', 15, 27)]
    """
    k0 = list(summary["prediction_exact_from"].values())
    exact_from = None if (not k0 or any(k is None for k in k0)) else max(k0)
    T_max = max(int(t) for t in summary["T"].values())
    rows = []
    for method in summary["methods"]:
        m = summary["metrics"][run][method]
        rows.append(
            {
                "method": method,
                "label": COLUMN_TITLES.get(method, method),
                "ise": m["ise"],
                "peak_abs_e": m["peak_abs_e"],
                "settling_step": m["settling_step"],
                "exact_from": exact_from if method == "exact" else None,
                "T_max": T_max,
                "_class": "hl" if method == "exact" else "",
            }
        )
    return rows


def _settled(k: int | None) -> str:
    return "never" if k is None else f"from k = {k}"


def answer_sentence(summary: dict[str, Any], run: str = "state") -> str:
    """What the four-method table means, in one sentence, from its numbers.

    Examples
    --------
    >>> s = {"N": 4, "methods": ["delay-free", "uncompensated", "exact", "propagated"],
    ...      "metrics": {"state": {
    ...         "delay-free": {"ise": 11.93, "peak_abs_e": 0.95, "settling_step": 34},
    ...         "uncompensated": {"ise": 639.3, "peak_abs_e": 1.9, "settling_step": None},
    ...         "exact": {"ise": 28.08, "peak_abs_e": 0.95, "settling_step": 43},
    ...         "propagated": {"ise": 31.05, "peak_abs_e": 0.95, "settling_step": 59}}},
    ...      "prediction_exact_from": {"1->2": 4, "3->4": 15}, "T": {"0": 0, "4": 27}}
    >>> print(answer_sentence(s))  # doctest: +NORMALIZE_WHITESPACE
    With the exact outflow predictor the 4 agents synchronize from k = 43 (delay-free: 34,
    propagated: 59, uncompensated: never), with an ISE of 28.08: 23 times below
    uncompensated (639.3) and 9.6 % below propagated (31.05); every prediction is exact
    from k = 15 on, within T_max = 27.
    """
    rows = {r["method"]: r for r in answer_rows(summary, run)}
    ex = rows["exact"]
    others = [m for m in ("delay-free", "propagated", "uncompensated") if m in rows]
    sync = ", ".join(
        f"{m}: {'never' if rows[m]['settling_step'] is None else rows[m]['settling_step']}"
        for m in others
    )
    head = (
        f"With the exact outflow predictor the {summary.get('N', 'N')} agents "
        + (
            f"synchronize {_settled(ex['settling_step'])}"
            if ex["settling_step"] is not None
            else "do not synchronize within K"
        )
        + (f" ({sync})" if sync else "")
        + f", with an ISE of {ex['ise']:.4g}"
    )
    cmp = []
    for m in ("uncompensated", "propagated"):
        if m not in rows or not ex["ise"] > 0:
            continue
        other = rows[m]["ise"]
        if other >= 2 * ex["ise"]:
            cmp.append(f"{other / ex['ise']:.0f} times below {m} ({other:.4g})")
        elif other >= ex["ise"]:
            cmp.append(f"{100 * (other - ex['ise']) / other:.2g} % below {m} ({other:.4g})")
        else:
            cmp.append(f"{100 * (ex['ise'] - other) / other:.2g} % above {m} ({other:.4g})")
    k, T_max = ex["exact_from"], ex["T_max"]
    edges = list(summary.get("exactness", {}).values())
    if k is None:
        tail = "some prediction is not exact by the end of the run"
    elif k <= T_max:
        tail = f"every prediction is exact from k = {k} on"
        if edges and all(e["prediction_exact_from"] == e["T_sender"] for e in edges):
            tail += ", each edge from its sender's T_i (Lemma 1's bound)"
        elif edges and all(e["within_T"] for e in edges):
            tail += ", each edge by its sender's T_i (Lemma 1)"
        tail += f", within T_max = {T_max}"
    else:
        tail = f"the predictions are exact only from k = {k} on, after T_max = {T_max}"
    return head + (": " + " and ".join(cmp) if cmp else "") + "; " + tail + "."


def _output_note(summary: dict[str, Any]) -> str:
    diff = summary.get("output_minus_state_max_abs")
    if summary.get("output_equals_state"):
        return (
            "Output feedback (Theorem 2) with the shipped initial states x_i(0) = xhat_i(0) = 0 "
            "is identical to state feedback: the observer error is zero at every step, and "
            f"the largest difference over all trajectories and methods is {format_cell(diff)} "
            "(its Fig. 3 would repeat the one above)."
        )
    return (
        "Output feedback (Theorem 2) with the shipped initial states differs from state "
        f"feedback by at most {format_cell(diff, '.3g')} over all trajectories and methods."
    )


def index_context(out_dir: Path, summary: dict[str, Any] | None) -> dict[str, Any]:
    """The variables of ``templates/index.html.j2`` for ``out_dir`` (``paper``, ``others``)."""
    out = Path(out_dir)
    others = []
    if (out / "sir.html").exists():
        note = "Section 6.2, Figs. 7-8"
        sir = _read_json(out / "sir_summary.json")
        if sir and isinstance(sir.get("delta"), int | float):
            people = sir.get("people")
            note += f": Delta = {sir['delta']:.4f}"
            note += f" ({people:,.0f} people)" if isinstance(people, int | float) else ""
        others.append({"href": "sir.html", "label": "SIR epidemic application", "note": note})
    if (out / "platoon.html").exists():
        pl = _read_json(out / "platoon_summary.json") or {}
        note = "8 cars in continuous time over delayed V2V links, four methods"
        ex = next((r for r in pl.get("metrics", []) if r.get("method") == "exact"), None)
        if ex and isinstance(ex.get("max_peak_spacing_error"), int | float):
            note += f": exact keeps every gap within {ex['max_peak_spacing_error'] * 100:.2g} cm"
        others.append({"href": "platoon.html", "label": "Vehicle platoon", "note": note})
    for idx in sorted(out.glob("studies/*/index.html")):
        rec = _read_json(idx.parent / "study.json") or {}
        note = f"{rec['cases']} cases" if isinstance(rec.get("cases"), int) else ""
        others.append(
            {
                "href": idx.relative_to(out).as_posix(),
                "label": f"Study: {idx.parent.name}",
                "note": note,
            }
        )
    if summary is None:
        return {"paper": None, "others": others}
    s = summary
    figures = {
        Path(name).stem: {"src": name, "caption": caption}
        for name, caption in s.get("figures", {}).items()
        if (out / name).exists()
    }
    delays = s["delays"]
    weights = s.get("weights", {})
    edges = [
        {
            "edge": e.replace("->", " → "),
            "tau": t,
            "weight": weights.get(e),
        }
        for e, t in delays.items()
    ]
    T_agents = {k: v for k, v in s["T"].items() if k != "0"}
    mrows = [
        {"run": run, "method": method, **m}
        for run, by_method in s["metrics"].items()
        for method, m in by_method.items()
    ]
    erows = [{"edge": edge.replace("->", " → "), **v} for edge, v in s["exactness"].items()]
    paper = {
        "steps": s["steps"],
        "scenario_line": (
            f"{s.get('N', len(T_agents))} heterogeneous agents track an oscillating exosystem "
            f"over a delayed communication graph (scenario {s['scenario']}, K = {s['steps']} "
            "steps, every agent starting from zero)."
        ),
        "answer": {
            "columns": [
                (key, head.format(T_max=max(int(t) for t in s["T"].values())))
                for key, head in ANSWER_COLUMNS
            ],
            "rows": answer_rows(s),
            "missing": {"settling_step": "never"},
            "sentence": s.get("headline") or answer_sentence(s),
            "note": (
                "Synchronized from k: the first step after which max_i |e_i(k)| < 1e-3 holds "
                "up to K. Predictions exact from k: the largest prediction_exact_from over the "
                "agent edges (exact method); the other methods send no exact predictions: "
                "delay-free has no delays, uncompensated uses the delayed values as they "
                "are, propagated extrapolates them with S^tau, exact only once xi_j = v."
            ),
        },
        "scenario_pairs": [
            ("N", s.get("N", len(T_agents)), "agents (node 0 is the exosystem)"),
            ("q", s.get("q", "2"), "exosystem states"),
            ("beta", s["beta"], "coupling gain"),
            ("K", s["steps"], "steps simulated"),
            ("T_i", ", ".join(f"T_{k} = {v}" for k, v in T_agents.items()), "Lemma 1"),
        ],
        "edges": {
            "columns": [("edge", "edge j → i"), ("tau", "delay τ"), ("weight", "weight a_ij")],
            "rows": edges,
        },
        "figures": figures,
        "output_note": _output_note(s),
        "runs": list(s["runs"].items()),
        "metrics": {"columns": METRICS_COLUMNS_HTML, "rows": mrows},
        "exactness": {"columns": EXACTNESS_COLUMNS_HTML, "rows": erows},
        "load": {"columns": LOAD_COLUMNS_HTML, "rows": s["load"]["per_node"]},
        "load_totals": [(k, s["load"][k], LOAD_UNITS[k]) for k in LOAD_TOTALS],
        "files": [
            name
            for name in [*s.get("files", []), "paper_summary.json"]
            if (out / name).exists() and not name.endswith(".png")
        ],
    }
    return {"paper": paper, "others": others}


METRICS_COLUMNS_HTML = [
    ("run", "run"),
    ("method", "method"),
    ("ise", "ISE"),
    ("peak_abs_e", "peak |e|"),
    ("settling_step", "synchronized from k"),
    ("final_abs_e", "|e(K)|"),
    ("observer_error_final", "|ξ(K) − v(K)|"),
]
LOAD_COLUMNS_HTML = [
    ("node", "node"),
    ("in_degree", "in-degree d_i⁻"),
    ("w", "w_i"),
    ("T", "T_i"),
    ("received_arrays", "received arrays/step"),
    ("sent_arrays", "sent arrays/step"),
]
LOAD_UNITS = {
    "full_window_arrays": "arrays per step",
    "C_max": "scalars per step",
    "C_bound": "scalars per step (bound)",
    "shift_register": "scalars per step after exact compensation",
}
EXACTNESS_COLUMNS_HTML = [
    ("edge", "edge i → r"),
    ("tau", "τ_i,r"),
    ("T_sender", "T_i"),
    ("prediction_exact_from", "prediction_exact_from"),
    ("within_T", "≤ T_i"),
]


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def write_index(out_dir: Path) -> Path:
    """Write ``out_dir/index.html``: the paper reproduction and links to the other studies.

    Leads with the answer (the four-method table and one sentence), then Fig. 3, the
    output-feedback note, the scenario, exactness, metrics and load tables, all from
    ``paper_summary.json`` (if :func:`reproduce_paper` has run into ``out_dir``); links
    ``sir.html`` (the SIR study) and every ``studies/*/index.html`` that exist. The SIR
    page is rendered again (from ``sir_summary.json``) so that its navigation lists the
    same pages. Self-contained HTML (inline CSS, no script), images by relative path.

    Parameters
    ----------
    out_dir : Path

    Returns
    -------
    Path
        The written ``index.html``.
    """
    from predsync.report.html import write_page

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = _read_json(out / "paper_summary.json")
    path = write_page(
        out / "index.html",
        "index.html.j2",
        "Exact delay compensation: the paper's example, reproduced",
        site_root=out,
        nav_label="Paper example",
        **index_context(out, summary),
    )
    sir = _read_json(out / "sir_summary.json")
    if sir is not None and (out / "sir.html").exists():
        from predsync.sir.page import write_sir_page

        write_sir_page(out, sir)
    platoon = _read_json(out / "platoon_summary.json")
    if platoon is not None and (out / "platoon.html").exists():
        from predsync.report.platoon import write_platoon_page

        write_platoon_page(out, platoon)  # the same navigation as the index
    return path
