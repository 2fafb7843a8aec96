"""``predsync reproduce paper``: the paper's numerical example (Section 6.1, Figs. 2-3).

:func:`reproduce_paper` runs the paper example (:func:`predsync.scenario.builtin.paper_example`,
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

from predsync.core.fileio import write_atomic
from predsync.core.text import format_table
from predsync.core.vocabulary import FIGURE_ORDER
from predsync.paper.site import (
    COLUMN_TITLES,
    LOAD_TOTALS,
    answer_sentence,
    output_note,
    write_index,
)

__all__ = [
    "RUNS",
    "FIGURE_CAPTIONS",
    "X0_EXTRA",
    "paper_runs",
    "metrics_rows",
    "exactness_rows",
    "load_rows",
    "reproduce_paper",
]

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
    from predsync.simulation.simulate import simulate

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
    from predsync.scenario.builtin import paper_example
    from predsync.theory.design import design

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
        print(f"\n  {output_note(summary)}")
        print(f"  wrote {out / 'index.html'}")
    return summary
