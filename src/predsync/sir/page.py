"""``sir.html``: the SIR study's page, rendered from its summary through the shared templates.

:func:`sir_context` turns the summary of :func:`predsync.sir.study.reproduce_sir` (the
contents of ``sir_summary.json``) into the variables of ``templates/sir.html.j2``;
:func:`write_sir_page` writes the page with the navigation of its output directory
(:mod:`predsync.report.html`). :func:`predsync.paper.site.write_index` calls it again
so that the page links the same pages as the index.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["PARAM_MEANINGS", "CONVENTION_MEANINGS", "sir_context", "write_sir_page"]

#: what each :class:`~predsync.sir.model.SIRParams` field means (the page's parameter table)
PARAM_MEANINGS = {
    "h": "Euler step (sampling interval)",
    "D": "travel delay, tau = D / h steps",
    "m_ru": "migration rate rural -> urban",
    "beta_r": "contact rate, rural",
    "beta_u": "contact rate, urban",
    "gamma_r": "recovery rate, rural",
    "gamma_u": "recovery rate, urban",
    "i_r0": "initial infected fraction, rural",
    "r_r0": "initial recovered fraction, rural",
    "i_u0": "initial infected fraction, urban",
    "r_u0": "initial recovered fraction, urban",
    "T": "horizon (not stated in the paper)",
    "population": "urban population (people per unit of Delta)",
}
#: the headline conventions the paper leaves unstated (docs/sir.md)
CONVENTION_MEANINGS = {
    "pre_arrival": "what the urban region uses before the first message arrives",
    "peak_span": "the steps over which the urban infection peak is taken",
    "fit_data": "the data the Koopman models are fitted on",
    "predictor": "how the rural prediction is propagated",
}
_AXES = ("pre_arrival", "peak_span", "fit_data", "predictor")


def _pivot(summary: dict[str, Any]) -> dict[str, Any]:
    """The Delta table as rows ``pre_arrival x peak_span``, columns ``fit_data x predictor``."""
    rows = summary["delta_table"]
    order: dict[str, list[str]] = {a: [] for a in _AXES}
    for r in rows:
        for a in _AXES:
            if r["conventions"][a] not in order[a]:
                order[a].append(r["conventions"][a])
    index = {tuple(r["conventions"][a] for a in _AXES): r["delta"] for r in rows}
    cols = [(f, pr) for f in order["fit_data"] for pr in order["predictor"]]
    head = summary["conventions"]
    paper, tol = summary["paper_delta"], summary["paper_tolerance"]
    body = []
    for pre in order["pre_arrival"]:
        for span in order["peak_span"]:
            cells = []
            for f, pr in cols:
                d = index.get((pre, span, f, pr))
                here = (pre, span, f, pr) == tuple(head[a] for a in _AXES)
                cells.append(
                    {
                        "value": d,
                        "hit": d is not None and abs(d - paper) <= tol,
                        "here": here,
                    }
                )
            body.append({"pre_arrival": pre, "peak_span": span, "cells": cells})
    return {"columns": cols, "rows": body}


def sir_context(summary: dict[str, Any]) -> dict[str, Any]:
    """The variables of ``templates/sir.html.j2`` from the SIR summary.

    Examples
    --------
    >>> s = {"delta": 0.0539, "people": 215735.0, "peak_uncompensated": 0.0677,
    ...      "peak_compensated": 0.0137, "paper_delta": 0.0531, "paper_tolerance": 0.005,
    ...      "conventions": {"pre_arrival": "zero", "peak_span": "all", "fit_data": "single",
    ...                      "predictor": "relift"}, "params": {"D": 10.0, "population": 4e6},
    ...      "tau": 1000, "delta_table": [], "paper_match": [], "notes": [],
    ...      "koopman": {"rank": {"rural": 4, "urban": 8}}}
    >>> c = sir_context(s)
    >>> c["answer"][0]["delta"], c["within_tolerance"]
    (0.0539, True)
    """
    s = summary
    paper, tol = s["paper_delta"], s["paper_tolerance"]
    within = abs(s["delta"] - paper) <= tol
    params = [(k, v, PARAM_MEANINGS.get(k, "")) for k, v in s["params"].items()]
    params.insert(2, ("tau", s["tau"], "delay in steps, D / h"))
    k = s.get("koopman", {})
    ranks = k.get("rank", {})
    sv = k.get("singular_values", {})
    resid = k.get("training_residual", {})
    diag = [
        {
            "region": reg,
            "rank": ranks.get(reg),
            "of": len(sv.get(reg, [])) or None,
            "singular_values": list(sv.get(reg, [])),
            "residual": resid.get(reg),
        }
        for reg in ("rural", "urban")
    ]
    by_state = k.get("max_error_by_state", {})
    errors = [
        {"predictor": m, "max_error": s.get("koopman_max_error", {}).get(m), **by_state.get(m, {})}
        for m in ("relift", "linear")
        if m in by_state or m in s.get("koopman_max_error", {})
    ]
    state_names = sorted(
        {n for m in by_state.values() for n in m}, key=["i_r", "r_r", "i_u", "r_u"].index
    )
    return {
        "s": s,
        "within_tolerance": within,
        "answer": [
            {
                "peak_uncompensated": s["peak_uncompensated"],
                "peak_compensated": s["peak_compensated"],
                "delta": s["delta"],
                "people": round(s["people"]),
                "paper_delta": paper,
            }
        ],
        "answer_specs": {
            "peak_uncompensated": ".4f",
            "peak_compensated": ".4f",
            "delta": ".4f",
            "paper_delta": ".4f",
        },
        "answer_columns": [
            ("peak_uncompensated", "urban peak without compensation"),
            ("peak_compensated", "urban peak with compensation"),
            ("delta", "Delta"),
            ("people", "people"),
            ("paper_delta", "paper's Delta"),
        ],
        "conventions": [(a, s["conventions"][a], CONVENTION_MEANINGS[a]) for a in _AXES],
        "params": params,
        "pivot": _pivot(s) if s.get("delta_table") else None,
        "matches": {
            "columns": [(a, a) for a in _AXES],
            "rows": list(s.get("paper_match", [])),
        },
        "diagnostics": {
            "columns": [
                ("region", "region"),
                ("rank", "rank used"),
                ("of", "dictionary size"),
                ("singular_values", "singular values of the snapshot matrix"),
                ("residual", "training residual"),
            ],
            "rows": diag,
        },
        "errors": {
            "columns": [("predictor", "predictor"), ("max_error", "max error")]
            + [(n, n) for n in state_names],
            "rows": errors,
        },
        "figures": [
            {
                "src": "fig8_sir_compensation.png",
                "caption": (
                    "Fig. 8: urban infection without / with delay compensation and with the "
                    "delay-free coupling (top), the urban input each loop uses (middle), and "
                    "the error of the received tau-step rural prediction (bottom)."
                ),
            },
            {
                "src": "fig7_sir_koopman.png",
                "caption": (
                    "Fig. 7: nonlinear SIR (36)-(39) against the Koopman model (42)-(45), "
                    "re-lifted and pure linear (top), and the largest absolute errors, log "
                    "scale (bottom)."
                ),
            },
        ],
        "files": ["sir_delta_table.csv", "sir_summary.json"],
    }


def write_sir_page(out_dir: str | os.PathLike, summary: dict[str, Any]) -> Path:
    """Write ``out_dir/sir.html`` from the SIR summary; returns its path."""
    from predsync.report.html import write_page

    out = Path(out_dir)
    ctx = sir_context(summary)
    ctx["figures"] = [f for f in ctx["figures"] if (out / f["src"]).exists()]
    ctx["files"] = [f for f in ctx["files"] if (out / f).exists()]
    return write_page(
        out / "sir.html",
        "sir.html.j2",
        "SIR epidemic application (Section 6.2)",
        site_root=out,
        nav_label="SIR study",
        **ctx,
    )
