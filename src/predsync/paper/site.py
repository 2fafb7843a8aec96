"""The site: ``index.html``, the paper's page, leading with the answer, and the links to the
other pages (the SIR study, the platoon, the studies, a live run).

:func:`write_index` renders ``index.html`` from ``paper_summary.json`` (written by
:func:`predsync.paper.reproduce.reproduce_paper`) through the shared templates of
:mod:`predsync.report.html`, and renders the SIR and platoon pages again so that every page
lists the same navigation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from predsync.core.text import format_cell

__all__ = [
    "COLUMN_TITLES",
    "LOAD_TOTALS",
    "ANSWER_COLUMNS",
    "answer_rows",
    "answer_sentence",
    "output_note",
    "index_context",
    "write_index",
]

#: column titles of Fig. 3
COLUMN_TITLES = {
    "delay-free": "(a) without communication delays",
    "uncompensated": "(b) without delay compensation",
    "exact": "(c) with delay compensation (exact)",
    "propagated": "(d) method of Xu et al. 2017 (propagated)",
}
#: the totals of the load table (Table 1)
LOAD_TOTALS = ("full_window_arrays", "C_max", "C_bound", "shift_register")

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


def output_note(summary: dict[str, Any]) -> str:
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
        "output_note": output_note(s),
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
        from predsync.platoon.report import write_platoon_page

        write_platoon_page(out, platoon)  # the same navigation as the index
    return path
