"""Delay compensation between the SIR regions (Section 6.2): the computation behind Figs. 7-8.

The figures are drawn by :mod:`predsync.sir.figures` and the page by
:mod:`predsync.sir.page`; this module computes the runs, the Delta table and the Koopman
errors, and :func:`reproduce_sir` writes the files.

What the urban region uses as ``ubar(k)`` in eq. (38):

* **without compensation**: the delayed true value ``i_r(k - tau)`` (what the rural
  region sent ``tau`` steps ago);
* **with compensation**: the rural region sends, at time ``j``, its Koopman prediction of
  its own infection ``tau`` steps ahead, ``i_hat_r(j + tau | j)``, computed from its true
  state ``x_r(j)``; it arrives at ``k = j + tau``, so the urban region uses
  ``i_hat_r(k | k - tau) ~ i_r(k)`` -- an approximation of the *undelayed* coupling.

Both regions are simulated with the nonlinear model (36)-(39); only the message content
differs. The paper leaves three things unstated; each is an option:

``pre_arrival`` -- what the urban region uses for ``k < tau`` (before the first message):

========== ============================== =============================================
value      without compensation           with compensation
========== ============================== =============================================
zero       0 (the paper's ``ubar = 0``)   0
hold       ``i_r(0)``                     ``i_r(0)``
history    ``i_r(0)`` (constant history   ``i_hat_r(k | 0)``: the Koopman prediction of
           ``x_r(j) = x_r(0)``, ``j < 0``) ``i_r(k)`` from ``x_r(0)`` -- the rural region
                                          at rest before 0 knows the run starts at 0
mixed      0                              ``i_hat_r(k | 0)``
========== ============================== =============================================

``peak_span`` -- over which steps the urban infection peak is taken: ``all``
(``k = 0..K``, includes ``i_u(0)``), ``after_arrival`` (``k = tau..K``, once messages
arrive), ``wave`` (the largest interior local maximum ``0 < k < K``; the maximum over
all ``k`` when there is none).

``fit_data`` -- the data the Koopman models are fitted on:
:data:`predsync.sir.edmd.FIT_DATA` (``single``, ``multi``, ``heldout``).

``predictor`` -- how the rural prediction is propagated: ``relift`` (default, the Remark)
or ``linear`` (``C_r A_r^tau psi_r(x_r)``).

``Delta = peak(without) - peak(with)``, people ``= Delta * population``.
"""

from __future__ import annotations

import csv
import io
import json
import pathlib
import time
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.core.fileio import write_atomic
from predsync.sir.edmd import (
    FIT_DATA,
    PREDICTORS,
    SIRKoopman,
    _check_choice,
    fit_sir_koopman,
    training_trajectories,
)
from predsync.sir.model import SIRParams, delayed_input, simulate_rural, simulate_urban

__all__ = [
    "PRE_ARRIVAL",
    "PEAK_SPAN",
    "PAPER_DELTA",
    "PAPER_TOL",
    "DEFAULT_CONVENTIONS",
    "urban_inputs",
    "CompensationRun",
    "compensation_runs",
    "peak",
    "delta_table",
    "koopman_errors",
    "reproduce_sir",
]

Array = np.ndarray

PRE_ARRIVAL: tuple[str, ...] = ("zero", "hold", "history", "mixed")
PEAK_SPAN: tuple[str, ...] = ("all", "after_arrival", "wave")
PAPER_DELTA = 0.0531
PAPER_TOL = 0.005

#: Conventions of the headline numbers (see docs/sir.md for why).
DEFAULT_CONVENTIONS: dict[str, str] = {
    "pre_arrival": "history",
    "peak_span": "after_arrival",
    "fit_data": "single",
    "predictor": "relift",
}

_STUDY_OPTIONS = ("n_traj", "seed", "rank_rural", "rank_urban", "rtol")


def urban_inputs(
    p: SIRParams,
    i_r: Array,
    r_r: Array,
    model: SIRKoopman,
    pre_arrival: str = "zero",
    predictor: str = "relift",
) -> tuple[Array, Array, Array]:
    """The urban inputs ``ubar(k)``, ``k = 0..K``, without and with compensation.

    The ``tau``-step predictions for all start times ``j = 0..K - tau`` are computed in
    one bulk call (:meth:`SIRKoopman.predict_rural`).

    Parameters
    ----------
    p : SIRParams
    i_r, r_r : (K + 1,) arrays
        The true rural trajectory.
    model : SIRKoopman
    pre_arrival : {"zero", "hold", "history", "mixed"}
        See the module docstring.
    predictor : {"relift", "linear"}

    Returns
    -------
    u_uncompensated, u_compensated : (K + 1,) arrays
    predicted : (K + 1,) array
        ``i_hat_r(k | k - tau)`` for ``k >= tau`` (what arrives), NaN before.

    Examples
    --------
    >>> from predsync.sir.edmd import fit_sir_koopman
    >>> from predsync.sir.model import simulate
    >>> p = SIRParams(D=1.0, T=5.0)
    >>> tr = simulate(p)
    >>> uu, uc, pred = urban_inputs(p, tr.i_r, tr.r_r, fit_sir_koopman([tr]))
    >>> bool(np.max(np.abs(uc[100:] - tr.i_r[100:])) < 1e-9), float(uu[0]), float(uc[0])
    (True, 0.0, 0.0)
    """
    _check_choice("pre_arrival", pre_arrival, PRE_ARRIVAL)
    _check_choice("predictor", predictor, PREDICTORS)
    tau, n = p.tau, i_r.shape[0]
    t = min(tau, n)
    predicted = np.full(n, np.nan)
    if n > tau:
        predicted[tau:] = model.predict_rural(i_r[: n - tau], r_r[: n - tau], tau, predictor)[0]
    before_unc: Array | float
    before_comp: Array | float
    if pre_arrival in ("history", "mixed") and t > 0:
        from_start = model.rollout_rural(float(i_r[0]), float(r_r[0]), t - 1, predictor)[0]
    else:
        from_start = np.zeros(t)
    before_unc = 0.0 if pre_arrival in ("zero", "mixed") else float(i_r[0])
    before_comp = {"zero": 0.0, "hold": float(i_r[0])}.get(pre_arrival, from_start)
    u_unc = delayed_input(i_r, tau, before_unc)
    u_comp = predicted.copy()
    u_comp[:t] = before_comp
    return u_unc, u_comp, predicted


def peak(i_u: Array, tau: int, span: str = "all") -> tuple[float, int]:
    """Peak ``(value, k)`` of the urban infection over the chosen span.

    Parameters
    ----------
    i_u : (K + 1,) array
    tau : int
    span : {"all", "after_arrival", "wave"}
        ``all``: ``k = 0..K``; ``after_arrival``: ``k = tau..K``; ``wave``: the largest
        interior strict local maximum, or the ``all`` peak if there is none.

    Examples
    --------
    >>> x = np.array([0.2, 0.1, 0.05, 0.08, 0.06])
    >>> peak(x, 2, "all"), peak(x, 2, "after_arrival"), peak(x, 2, "wave")
    ((0.2, 0), (0.08, 3), (0.08, 3))
    """
    _check_choice("peak_span", span, PEAK_SPAN)
    i_u = np.asarray(i_u, float)
    if span == "after_arrival" and tau < i_u.size:
        k = tau + int(np.argmax(i_u[tau:]))
    elif span == "wave":
        mid = i_u[1:-1]
        local = np.flatnonzero((mid > i_u[:-2]) & (mid >= i_u[2:])) + 1
        k = int(local[np.argmax(i_u[local])]) if local.size else int(np.argmax(i_u))
    else:
        k = int(np.argmax(i_u))
    return float(i_u[k]), k


@dataclass(frozen=True, eq=False)
class CompensationRun:
    """One comparison without / with compensation (one ``pre_arrival``, ``fit_data``,
    ``predictor``); the arrays are over ``k = 0..K``."""

    pre_arrival: str
    fit_data: str
    predictor: str
    t: Array
    i_r: Array
    predicted: Array
    u_uncompensated: Array
    u_compensated: Array
    i_u_uncompensated: Array
    i_u_compensated: Array
    i_u_delay_free: Array

    def peaks(self, tau: int, span: str) -> tuple[float, float]:
        """``(peak without, peak with)`` compensation over ``span``."""
        return (
            peak(self.i_u_uncompensated, tau, span)[0],
            peak(self.i_u_compensated, tau, span)[0],
        )


def compensation_runs(
    p: SIRParams,
    models: dict[str, SIRKoopman],
    pre_arrivals: tuple[str, ...] = PRE_ARRIVAL,
    predictors: tuple[str, ...] = PREDICTORS,
) -> list[CompensationRun]:
    """Closed loops without / with compensation for every combination, batched.

    The bulk predictions are computed once per (fit, predictor); all urban runs are
    simulated together as one vectorized batch (one column per run).

    Parameters
    ----------
    p : SIRParams
    models : dict
        ``fit_data -> SIRKoopman``.
    pre_arrivals, predictors : tuples of option values

    Returns
    -------
    list of CompensationRun

    Examples
    --------
    >>> from predsync.sir.edmd import fit_sir_koopman
    >>> from predsync.sir.model import simulate
    >>> p = SIRParams(D=0.0, T=2.0)
    >>> km = fit_sir_koopman([simulate(SIRParams(T=2.0))])
    >>> run = compensation_runs(p, {"single": km}, ("zero",), ("linear",))[0]
    >>> bool(np.array_equal(run.i_u_uncompensated, run.i_u_compensated))  # no delay
    True
    """
    i_r, r_r = simulate_rural(p)
    t = p.h * np.arange(p.n_steps + 1)
    combos, columns = [], [i_r]  # column 0: the delay-free coupling ubar(k) = i_r(k)
    for fit_name, model in models.items():
        for predictor in predictors:
            for pre in pre_arrivals:
                u_unc, u_comp, pred = urban_inputs(p, i_r, r_r, model, pre, predictor)
                combos.append((pre, fit_name, predictor, pred, u_unc, u_comp))
                columns += [u_unc, u_comp]
    U = np.stack(columns, axis=1)
    i_u, _ = simulate_urban(p, U[:-1])
    runs = []
    for n, (pre, fit_name, predictor, pred, u_unc, u_comp) in enumerate(combos):
        runs.append(
            CompensationRun(
                pre_arrival=pre,
                fit_data=fit_name,
                predictor=predictor,
                t=t,
                i_r=i_r,
                predicted=pred,
                u_uncompensated=u_unc,
                u_compensated=u_comp,
                i_u_uncompensated=i_u[:, 1 + 2 * n],
                i_u_compensated=i_u[:, 2 + 2 * n],
                i_u_delay_free=i_u[:, 0],
            )
        )
    return runs


def delta_table(
    p: SIRParams, runs: list[CompensationRun], spans: tuple[str, ...] = PEAK_SPAN
) -> list[dict[str, Any]]:
    """One row per combination of ``pre_arrival x peak_span x fit_data x predictor``.

    Returns
    -------
    list of dict
        ``{"conventions": {...}, "delta": float, "people": float,
        "peak_uncompensated": float, "peak_compensated": float,
        "k_uncompensated": int, "k_compensated": int}``.

    Examples
    --------
    >>> from predsync.sir.edmd import fit_sir_koopman
    >>> from predsync.sir.model import simulate
    >>> p = SIRParams(D=0.5, T=2.0)
    >>> km = fit_sir_koopman([simulate(p)])
    >>> rows = delta_table(p, compensation_runs(p, {"single": km}))
    >>> len(rows) == len(PRE_ARRIVAL) * len(PEAK_SPAN) * 1 * len(PREDICTORS)
    True
    """
    rows: list[dict[str, Any]] = []
    for run in runs:
        for span in spans:
            v_unc, k_unc = peak(run.i_u_uncompensated, p.tau, span)
            v_comp, k_comp = peak(run.i_u_compensated, p.tau, span)
            delta = v_unc - v_comp
            rows.append(
                {
                    "conventions": {
                        "pre_arrival": run.pre_arrival,
                        "peak_span": span,
                        "fit_data": run.fit_data,
                        "predictor": run.predictor,
                    },
                    "delta": delta,
                    "people": delta * p.population,
                    "peak_uncompensated": v_unc,
                    "peak_compensated": v_comp,
                    "k_uncompensated": k_unc,
                    "k_compensated": k_comp,
                }
            )
    order = {name: {v: n for n, v in enumerate(vals)} for name, vals in _AXES.items()}
    rows.sort(key=lambda r: tuple(order[a].get(r["conventions"][a], 99) for a in _AXES))
    return rows


_AXES: dict[str, tuple[str, ...]] = {
    "pre_arrival": PRE_ARRIVAL,
    "peak_span": PEAK_SPAN,
    "fit_data": FIT_DATA,
    "predictor": PREDICTORS,
}


def koopman_errors(p: SIRParams, model: SIRKoopman) -> dict[str, Any]:
    """Koopman model (42)-(45) vs the nonlinear simulation from the paper's initial state.

    The coupled Koopman model is run as in the paper: the urban model is driven by the
    *Koopman* rural output delayed by ``tau`` (0 before, eq. (44)). Returns the
    trajectories and the max absolute errors per state and overall, for both predictors
    (Fig. 7).

    Examples
    --------
    >>> from predsync.sir.model import simulate
    >>> p = SIRParams(T=12.0)
    >>> e = koopman_errors(p, fit_sir_koopman([simulate(p)]))
    >>> bool(e["max_error"]["relift"] < 1e-8)
    True
    """
    i_r, r_r = simulate_rural(p)
    i_u, r_u = simulate_urban(p, delayed_input(i_r, p.tau)[:-1])
    truth = {"i_r": i_r, "r_r": r_r, "i_u": i_u, "r_u": r_u}
    out: dict[str, Any] = {"truth": truth, "koopman": {}, "max_error": {}, "max_error_by_state": {}}
    for method in PREDICTORS:
        ki, kr = model.rollout_rural(p.i_r0, p.r_r0, p.n_steps, method)
        ku, kru = model.rollout_urban(delayed_input(ki, p.tau)[:-1], p.i_u0, p.r_u0, method)
        traj = {"i_r": ki, "r_r": kr, "i_u": ku, "r_u": kru}
        by_state = {name: float(np.max(np.abs(traj[name] - truth[name]))) for name in truth}
        out["koopman"][method] = traj
        out["max_error_by_state"][method] = by_state
        out["max_error"][method] = max(by_state.values())
    return out


# --------------------------------------------------------------------------- reproduce


def _parse_options(options: dict[str, Any]) -> tuple[SIRParams, dict[str, str], dict[str, Any]]:
    param_names = {f.name for f in fields(SIRParams)}
    known = param_names | set(DEFAULT_CONVENTIONS) | set(_STUDY_OPTIONS)
    for key in options:
        if key not in known:
            raise PredsyncError(
                f"sir.{key}: unknown option; expected one of {', '.join(sorted(known))}"
            )
    p = SIRParams(**{k: v for k, v in options.items() if k in param_names})
    conv = {k: options.get(k, v) for k, v in DEFAULT_CONVENTIONS.items()}
    for name, values in _AXES.items():
        _check_choice(name, conv[name], values)
    study = {"n_traj": 20, "seed": 0, "rank_rural": None, "rank_urban": None, "rtol": 1e-8}
    study.update({k: options[k] for k in _STUDY_OPTIONS if k in options})
    return p, conv, study


def _table_text(rows: list[dict[str, Any]]) -> str:
    """The Delta table as a pivot: rows pre_arrival x peak_span, columns fit x predictor."""
    cols = [(f, pr) for f in FIT_DATA for pr in PREDICTORS]
    index = {tuple(r["conventions"][a] for a in _AXES): r for r in rows}
    lines = [
        "Delta = peak(without) - peak(with compensation); * = within "
        f"{PAPER_TOL} of the paper's {PAPER_DELTA}",
        f"{'pre_arrival':<12}{'peak_span':<15}" + "".join(f"{f + '/' + pr:>16}" for f, pr in cols),
    ]
    for pre in PRE_ARRIVAL:
        for span in PEAK_SPAN:
            cells = []
            for f, pr in cols:
                r = index.get((pre, span, f, pr))
                if r is None:
                    cells.append(f"{'-':>16}")
                    continue
                mark = "*" if abs(r["delta"] - PAPER_DELTA) <= PAPER_TOL else " "
                cells.append(f"{r['delta']:>15.4f}{mark}")
            lines.append(f"{pre:<12}{span:<15}" + "".join(cells))
    return "\n".join(lines)


def reproduce_sir(out_dir: pathlib.Path, quiet: bool = False, **options: Any) -> dict[str, Any]:
    """Reproduce the SIR study: Figs. 7-8, the Delta table and the Koopman diagnostics.

    Writes ``fig7_sir_koopman.png``, ``fig8_sir_compensation.png``, ``sir_delta_table.csv``,
    ``sir_summary.json`` and ``sir.html`` into ``out_dir``.

    Parameters
    ----------
    out_dir : pathlib.Path
    quiet : bool
        No printed output when true (otherwise the Delta table and the errors).
    **options
        Any :class:`~predsync.sir.model.SIRParams` field (``h``, ``D``, ``T``, ...); the
        headline conventions ``pre_arrival``, ``peak_span``, ``fit_data``, ``predictor``
        (defaults :data:`DEFAULT_CONVENTIONS`); ``n_traj``, ``seed`` (random training
        runs), ``rank_rural``, ``rank_urban``, ``rtol`` (SVD truncation).

    Returns
    -------
    dict
        The JSON summary: ``delta``, ``people``, ``peak_uncompensated``,
        ``peak_compensated``, ``conventions``, ``delta_table`` (one ``{conventions, delta,
        ...}`` per combination), ``koopman_max_error`` ``{"relift", "linear"}``, ``rank``
        ``{"rural", "urban"}``, ``paper_match``, ``paper_match_statement`` and more.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     s = reproduce_sir(pathlib.Path(d), quiet=True, D=0.5, T=2.0, n_traj=2)
    ...     names = sorted(x.name for x in pathlib.Path(d).iterdir())
    >>> names[:3]
    ['fig7_sir_koopman.png', 'fig8_sir_compensation.png', 'sir.html']
    >>> names[3:]
    ['sir_delta_table.csv', 'sir_summary.json']
    >>> len(s["delta_table"]) == 4 * 3 * 3 * 2
    True
    """
    from predsync.report.figures import save_figure
    from predsync.sir.figures import compensation_figure, koopman_figure
    from predsync.sir.page import write_sir_page

    t0 = time.perf_counter()
    p, conv, study = _parse_options(options)
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    models = {
        fd: fit_sir_koopman(
            training_trajectories(p, fd, n_traj=study["n_traj"], seed=study["seed"]),
            rank_rural=study["rank_rural"],
            rank_urban=study["rank_urban"],
            rtol=study["rtol"],
        )
        for fd in FIT_DATA
    }
    runs = compensation_runs(p, models)
    rows = delta_table(p, runs)
    head = next(r for r in rows if r["conventions"] == conv)
    model = models[conv["fit_data"]]
    err = koopman_errors(p, model)
    err["ranks"] = f"{model.rural.rank}/{model.urban.rank}"

    matches = [r["conventions"] for r in rows if abs(r["delta"] - PAPER_DELTA) <= PAPER_TOL]
    if matches:
        statement = (
            f"{len(matches)} of {len(rows)} combinations give Delta within {PAPER_TOL} of the "
            f"paper's {PAPER_DELTA}: "
            + "; ".join(", ".join(f"{k}={v}" for k, v in m.items()) for m in matches)
            + "."
        )
    else:
        statement = (
            f"None of the {len(rows)} combinations reproduces the paper's Delta = {PAPER_DELTA} "
            f"within {PAPER_TOL}."
        )

    notes = []
    if conv["peak_span"] == "after_arrival" and p.tau <= p.n_steps:
        edge = [
            name
            for name, key in (("without", "k_uncompensated"), ("with", "k_compensated"))
            if head[key] == p.tau
        ]
        if edge:
            notes.append(
                f"The peak over k >= tau lies at the window's left edge k = tau (t = D) "
                f"for the run(s) {' and '.join(edge)} compensation: i_u decreases after the "
                "first message arrives, so Delta there is the gap between the curves at t = D, "
                "not between two interior maxima."
            )
    same = {a: conv[a] for a in ("fit_data", "predictor")}
    paper_zero = {
        r["conventions"]["peak_span"]: r["delta"]
        for r in rows
        if r["conventions"]["pre_arrival"] == "zero"
        and all(r["conventions"][a] == v for a, v in same.items())
    }
    notes.append(
        "With the paper's own ubar(k) = 0 for k < tau (pre_arrival=zero), Delta = "
        + ", ".join(f"{v:.4f} ({k})" for k, v in paper_zero.items())
        + "."
    )

    summary: dict[str, Any] = {
        "delta": head["delta"],
        "people": head["people"],
        "peak_uncompensated": head["peak_uncompensated"],
        "peak_compensated": head["peak_compensated"],
        "t_peak_uncompensated": head["k_uncompensated"] * p.h,
        "t_peak_compensated": head["k_compensated"] * p.h,
        "conventions": dict(conv),
        "paper_delta": PAPER_DELTA,
        "paper_tolerance": PAPER_TOL,
        "paper_match": matches,
        "paper_match_statement": statement,
        "notes": notes,
        "delta_table": [{"conventions": r["conventions"], "delta": r["delta"]} for r in rows],
        "koopman_max_error": {m: err["max_error"][m] for m in PREDICTORS},
        "rank": {"rural": model.rural.rank, "urban": model.urban.rank},
        "koopman": {
            "fit_data": conv["fit_data"],
            "rank": {"rural": model.rural.rank, "urban": model.urban.rank},
            "singular_values": {
                "rural": model.rural.singular_values.tolist(),
                "urban": model.urban.singular_values.tolist(),
            },
            "training_residual": {"rural": model.rural.residual, "urban": model.urban.residual},
            "n_snapshots": {"rural": model.rural.n_snapshots, "urban": model.urban.n_snapshots},
            "max_error_by_state": err["max_error_by_state"],
            "max_error_by_fit": {
                fd: koopman_errors(p, m)["max_error"]
                if fd != conv["fit_data"]
                else err["max_error"]
                for fd, m in models.items()
            },
            "rank_by_fit": {
                fd: {"rural": m.rural.rank, "urban": m.urban.rank} for fd, m in models.items()
            },
        },
        "params": {f.name: getattr(p, f.name) for f in fields(SIRParams)},
        "tau": p.tau,
        "study_options": study,
    }

    run = next(
        r
        for r in runs
        if (r.pre_arrival, r.fit_data, r.predictor)
        == (conv["pre_arrival"], conv["fit_data"], conv["predictor"])
    )
    other_pred = next(pr for pr in PREDICTORS if pr != conv["predictor"])
    other = next(
        r
        for r in runs
        if (r.pre_arrival, r.fit_data, r.predictor)
        == (conv["pre_arrival"], conv["fit_data"], other_pred)
    )
    save_figure(koopman_figure(p, err, conv["fit_data"]), out_dir / "fig7_sir_koopman.png")
    save_figure(
        compensation_figure(p, run, other, conv["peak_span"], head),
        out_dir / "fig8_sir_compensation.png",
    )

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        [
            *_AXES,
            "peak_uncompensated",
            "peak_compensated",
            "delta",
            "people",
            "t_peak_uncompensated",
            "t_peak_compensated",
            "matches_paper",
        ]
    )
    for r in rows:
        c = r["conventions"]
        writer.writerow(
            [
                *(c[a] for a in _AXES),
                f"{r['peak_uncompensated']:.10g}",
                f"{r['peak_compensated']:.10g}",
                f"{r['delta']:.10g}",
                f"{r['people']:.1f}",
                f"{r['k_uncompensated'] * p.h:.10g}",
                f"{r['k_compensated'] * p.h:.10g}",
                int(abs(r["delta"] - PAPER_DELTA) <= PAPER_TOL),
            ]
        )
    write_atomic(out_dir / "sir_delta_table.csv", buf.getvalue())
    summary["runtime_s"] = time.perf_counter() - t0
    write_atomic(out_dir / "sir_summary.json", json.dumps(summary, indent=2) + "\n")
    write_sir_page(out_dir, summary)

    if not quiet:
        print(_table_text(rows))
        print()
        print(
            "Koopman max error (fit: {fd}): relift {r:.3e}, linear {li:.3e}; rank rural {rr} "
            "of 9, urban {ru} of 11".format(
                fd=conv["fit_data"],
                r=err["max_error"]["relift"],
                li=err["max_error"]["linear"],
                rr=model.rural.rank,
                ru=model.urban.rank,
            )
        )
        for reg in ("rural", "urban"):
            sv = getattr(model, reg).singular_values
            print(f"singular values {reg}: " + " ".join(f"{s:.3e}" for s in sv))
        print(
            f"headline ({', '.join(f'{k}={v}' for k, v in conv.items())}): "
            f"peak without {head['peak_uncompensated']:.4f}, with {head['peak_compensated']:.4f}, "
            f"Delta {head['delta']:.4f} = {head['people']:,.0f} people"
        )
        print(statement)
        for note in notes:
            print("note:", note)
    return summary
