"""``predsync reproduce platoon``: the vehicle platoon of docs/platoon.md, four methods.

:func:`reproduce_platoon` runs :func:`predsync.platoon.platoon_scenario` with the four
observer protocols (one design, ``M`` sub-steps between the samples) and writes into
``out_dir``:

==============================  ==========================================================
``platoon_motion.png``          gaps, spacing errors (log), speeds and accelerations over
                                time (s), one column per method
``platoon_string.png``          peak spacing error along the string, per method
``platoon_intersample.png``     one car between the samples: e(t), its acceleration and
                                the held force command
``platoon_metrics.csv``         per method: spacing errors, string ratio, smallest gap, ...
``platoon_summary.json``        everything on the page as numbers
``platoon.nc``                  the four runs in one netCDF file (dimension ``observer``)
``platoon.html``                the page (templates ``platoon.html.j2``)
==============================  ==========================================================

The same platoon under jitter and loss (the real-network channels of docs/networks.md)
gets its place in :data:`NETWORK_VARIANTS`: each entry adds a set of runs, a row group in
the metrics and a figure to the page.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from predsync.fileio import write_atomic
from predsync.vocabulary import FIGURE_ORDER

__all__ = [
    "NETWORK_VARIANTS",
    "INTERSAMPLE",
    "platoon_runs",
    "control_crosscheck",
    "reproduce_platoon",
    "write_platoon_page",
]

#: sub-steps per sampling period of the inter-sample reconstruction
INTERSAMPLE = 10
#: the platoon under non-ideal networks: ``(key, title, channel settings)``; empty until the
#: channels of docs/networks.md are part of scenarios (then: jitter and Bernoulli loss, and
#: Gilbert-Elliott bursts, on the V2V links)
NETWORK_VARIANTS: tuple[tuple[str, str, dict[str, Any]], ...] = ()

_TITLES = {
    "delay-free": "(a) no delays",
    "uncompensated": "(b) delays uncompensated",
    "exact": "(c) exact compensation",
    "propagated": "(d) propagated (Xu et al.)",
}


def platoon_runs(spec: Any = None, *, M: int = INTERSAMPLE) -> dict[str, Any]:
    """``{method: SimulationResult}`` of the platoon, one design, ``intersample=M``."""
    from predsync.comparison import compare_results
    from predsync.platoon import platoon_scenario

    return compare_results(platoon_scenario(spec), FIGURE_ORDER, intersample=M)


def control_crosscheck(result: Any, car: int, periods: int = 200) -> dict[str, Any]:
    """Our discretization and inter-sample states against python-control's, on one car.

    ``c2d``: ``max |A - A_c2d|``, ``max |B - B_c2d|`` of ``control.c2d(sys, dt, "zoh")``;
    ``forced_response``: the continuous car driven by the run's held inputs, period by period
    (a constant input over each period, so python-control's linear interpolation is exact),
    from the run's ``x(0)`` on its own, against the reconstruction on the fine grid, over the
    first ``periods`` periods: ``max |x_pc(t) - x_fine(t)|`` and its relative size.
    """
    import control

    ag = result.scenario.agent(car)
    dt = result.scenario.dt
    sys = control.ss(ag.A_c, ag.B_c, ag.C, np.zeros((ag.p, ag.m)))
    d = control.c2d(sys, dt, method="zoh")
    fine = result.intersample
    M = fine.M
    periods = min(periods, result.steps)
    T = np.linspace(0.0, dt, M + 1)
    x = np.asarray(result.x[car - 1][0], float)
    u = np.asarray(result.u[car - 1], float)
    got = [x]
    for k in range(periods):
        U = np.repeat(u[k][:, None], M + 1, axis=1)
        resp = control.forced_response(sys, T, U, X0=x, return_x=True)
        states = np.asarray(resp.states)
        got.extend(states[:, 1:].T)
        x = states[:, -1]
    pc = np.asarray(got)
    ours = np.asarray(fine.x[car - 1][: periods * M + 1])
    err = float(np.abs(pc - ours).max())
    return {
        "car": car,
        "c2d_A": float(np.abs(ag.A - d.A).max()),
        "c2d_B": float(np.abs(ag.B - d.B).max()),
        "forced_response": err,
        "forced_response_relative": err / float(np.abs(pc).max()),
        "periods": periods,
        "M": M,
    }


def _metrics_rows(runs: dict[str, Any], spec: Any) -> list[dict[str, Any]]:
    from predsync.platoon import metrics

    rows = []
    for method, res in runs.items():
        m = metrics(res, spec)
        fine = res.intersample.summary()
        rows.append(
            {
                "method": method,
                **{k: v for k, v in m.items() if not isinstance(v, list)},
                "peak_spacing_error": m["peak_spacing_error"],
                "string_ratios": m["string_ratios"],
                "ise": res.metrics()["ise"],
                "intersample_max_deviation": fine["max_deviation"],
                "intersample_peak_between": fine["peak_abs_e_between"],
                "intersample_peak_samples": fine["peak_abs_e_samples"],
                "_class": "hl" if method == "exact" else "",
            }
        )
    return rows


# --------------------------------------------------------------------------- figures


def motion_figure(runs: dict[str, Any], spec: Any) -> Any:
    """Gaps, |spacing errors| (log), speeds and accelerations, one column per method."""
    import matplotlib as mpl

    from predsync.platoon import motion
    from predsync.report.figures import RC, _color, new_figure

    N = spec.N
    with mpl.rc_context(RC):
        fig = new_figure((15.0, 11.0))
        axes = fig.subplots(4, len(runs), sharex=True, sharey="row", squeeze=False)
        handles: dict[str, Any] = {}
        for col, (method, res) in enumerate(runs.items()):
            mo = motion(res, spec)
            t = mo["time"]
            ax_g, ax_e, ax_v, ax_a = axes[:, col]
            ax_g.plot(t, mo["desired_gap"], color="black", ls="--", lw=1.4, zorder=3)
            handles.setdefault("desired gap d(t) / leader", ax_g.lines[-1])
            for i in range(1, N + 1):
                c = _color(i)
                h = ax_g.plot(t, mo["gap"][:, i - 1], color=c, lw=1.0)[0]
                handles.setdefault(f"car {i}", h)
                ax_e.semilogy(
                    t, np.maximum(np.abs(mo["spacing_error"][:, i - 1]), 1e-9), color=c, lw=0.9
                )
                ax_v.plot(t, mo["speed"][:, i], color=c, lw=1.0)
                ax_a.plot(t, mo["acceleration"][:, i], color=c, lw=1.0)
            ax_v.plot(t, mo["speed"][:, 0], color="black", ls="--", lw=1.4)
            ax_a.plot(t, mo["acceleration"][:, 0], color="black", ls="--", lw=1.4)
            if method == "exact":
                t_ex = max(res.analysis.T.values()) * res.scenario.dt
                ax_e.axvline(t_ex, color="crimson", ls=":", lw=1.2)
                ax_e.text(t_ex, 1.0, f" every prediction\n exact from {t_ex:.2f} s",
                          color="crimson", fontsize=8, va="top")  # fmt: skip
            ax_g.set_title(_TITLES.get(method, method))
            ax_e.set_ylim(1e-6, 3.0)
            for ax in axes[:, col]:
                ax.grid(alpha=0.3)
            ax_a.set_xlabel("time t (s)")
            ax_a.set_xlim(0, t[-1])
        axes[0, 0].set_ylabel("gap to the car ahead (m)")
        axes[1, 0].set_ylabel("|gap − d(t)| (m), log")
        axes[2, 0].set_ylabel("speed (m/s)")
        axes[3, 0].set_ylabel("acceleration (m/s²)")
        order = [f"car {i}" for i in range(1, N + 1)] + ["desired gap d(t) / leader"]
        fig.legend([handles[k] for k in order], order, loc="outside lower center",
                   ncols=len(order), frameon=False)  # fmt: skip
        fig.suptitle(
            f"Platoon of {N} cars, V2V delays {min(spec.predecessor_delays) * 1e3:.0f}–"
            f"{max(spec.leader_delays) * 1e3:.0f} ms, dt = {spec.dt * 1e3:g} ms: the four "
            "observer protocols",
            fontsize=12,
        )
    return fig


def string_figure(rows: list[dict[str, Any]], spec: Any) -> Any:
    """Peak |spacing error| of each car along the string, one line per method (log)."""
    import matplotlib as mpl

    from predsync.report.figures import RC, new_figure

    styles = {"delay-free": "s-", "uncompensated": "v-", "exact": "o-", "propagated": "x--"}
    with mpl.rc_context(RC):
        fig = new_figure((7.5, 4.3))
        ax = fig.subplots()
        idx = np.arange(1, spec.N + 1)
        for r in rows:
            ax.semilogy(idx, r["peak_spacing_error"], styles.get(r["method"], "o-"),
                        label=f"{r['method']} (string ratio {r['string_ratio']:.2f})")  # fmt: skip
        ax.set_xticks(idx)
        ax.set_xlabel("car i (position in the string)")
        ax.set_ylabel("peak |gap_i − d(t)| over the run (m)")
        ax.set_title("String stability: peak spacing error along the string")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="best")
    return fig


def intersample_figure(res: Any, spec: Any, car: int, window: float = 0.2) -> Any:
    """One car between the samples: ``e(t)`` and its samples, ``e(t)`` minus the line through
    the samples, and the acceleration ``a(t)`` against the held command ``u(k) / m``."""
    import matplotlib as mpl

    from predsync.platoon import motion
    from predsync.report.figures import RC, _color, new_figure

    fine_res = res.intersample
    fine = motion(res, spec, fine=True)
    t_f, t_c = fine["time"], res.time
    M, K = fine_res.M, res.steps
    at = fine_res.summary()["at_time"]
    lo = max(0.0, at - window / 2)
    hi = min(lo + window, t_c[-1])
    sf = (t_f >= lo - 1e-12) & (t_f <= hi + 1e-12)
    sc_ = (t_c >= lo - 1e-12) & (t_c <= hi + 1e-12)
    e_f = fine_res.e[:, car - 1, 0]
    e_c = res.e[:, car - 1, 0]
    j = np.arange(e_f.size)
    k0 = np.minimum(j // M, K - 1)
    lin = e_c[k0] + ((j - k0 * M) / M) * (e_c[np.minimum(k0 + 1, K)] - e_c[k0])
    u_acc = np.asarray(res.u[car - 1])[:, 0] / spec.masses[car - 1]
    with mpl.rc_context(RC):
        fig = new_figure((9.0, 7.6))
        ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
        c = _color(car)
        ax1.plot(
            t_f[sf], e_f[sf], color=c, lw=1.4, label=f"$e_{{{car}}}(t)$, {M} sub-steps per period"
        )
        ax1.plot(t_c[sc_], e_c[sc_], "o", color="black", ms=4, label="samples $e(k)$")
        ax1.set_ylabel(f"position error $e_{{{car}}}$ (m)")
        ax1.legend(fontsize=8, loc="best")
        ax2.plot(t_f[sf], (e_f - lin)[sf] * 1e6, color=c, lw=1.2)
        ax2.plot(t_c[sc_], np.zeros(int(sc_.sum())), "o", color="black", ms=3)
        ax2.set_ylabel("$e(t)$ − line through\nthe samples (µm)")
        ks = np.flatnonzero(sc_)
        ax3.plot(
            t_f[sf],
            fine["acceleration"][sf, car],
            color=c,
            lw=1.4,
            label=f"acceleration $a_{{{car}}}(t)$",
        )
        held = f"commanded $u_{{{car}}}(k)/m_{{{car}}}$, held over each period"
        ax3.step(t_c[ks], u_acc[ks], where="post", color="black", lw=1.1, label=held)
        ax3.set_ylabel("m/s²")
        ax3.set_xlabel("time t (s)")
        ax3.legend(fontsize=8, loc="best")
        for ax in (ax1, ax2, ax3):
            ax.grid(alpha=0.3)
        ax3.set_xlim(lo, hi)
        fig.suptitle(
            f"Between the samples (exact method, car {car}): the continuous plant under the "
            "zero-order-hold input",
            fontsize=11,
        )
    return fig


# --------------------------------------------------------------------------- the study


def reproduce_platoon(out_dir: Path, quiet: bool = False) -> dict[str, Any]:
    """Run the platoon with the four methods and write figures, tables and the page.

    Returns
    -------
    dict
        The contents of ``platoon_summary.json``.
    """
    from predsync.comparison import dataset_of
    from predsync.fileio import atomic_path
    from predsync.platoon import PlatoonSpec, spacing_table
    from predsync.report.figures import save_figure

    spec = PlatoonSpec()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not quiet:
        print(f"predsync reproduce platoon -> {out}/")
    runs = platoon_runs(spec)
    rows = _metrics_rows(runs, spec)
    exact = runs["exact"]
    sc = exact.scenario
    slow = int(np.argmax(spec.lags)) + 1
    check = control_crosscheck(exact, slow)
    fine = exact.intersample.summary()
    figures = {
        "platoon_motion.png": (
            motion_figure(runs, spec),
            "Gaps to the car ahead (desired gap d(t) dashed: it opens from 8 m to 10 m and "
            "closes again), |spacing errors| on a log scale, speeds and accelerations (leader "
            "dashed), time in seconds. One column per observer protocol, one colour per car.",
        ),
        "platoon_string.png": (
            string_figure(rows, spec),
            "Peak spacing error max_t |gap_i - d(t)| of each car along the string, per method "
            "(log scale); the legend gives the string ratio max_i peak_i / peak_(i-1).",
        ),
        "platoon_intersample.png": (
            intersample_figure(exact, spec, car=fine_car(exact)),
            f"Between the samples: the continuous plant under the zero-order-hold input, "
            f"rebuilt exactly on {INTERSAMPLE} sub-steps per period; the regulated output "
            f"departs from the line through its samples by at most {fine['max_deviation']:.2g} m.",
        ),
    }
    for name, (fig, _cap) in figures.items():
        save_figure(fig, out / name)
        if not quiet:
            print(f"  wrote {name}")
    with atomic_path(out / "platoon.nc") as tmp:
        dataset_of(runs).to_netcdf(tmp, engine="scipy")
    csv_cols = [k for k in rows[0] if not k.startswith("_") and not isinstance(rows[0][k], list)]
    lines = [",".join(csv_cols)] + [
        ",".join(repr(r[k]) if isinstance(r[k], float) else str(r[k]) for k in csv_cols)
        for r in rows
    ]
    write_atomic(out / "platoon_metrics.csv", "\n".join(lines) + "\n")
    summary = {
        "scenario": sc.name,
        "N": sc.N,
        "dt": sc.dt,
        "steps": sc.steps,
        "duration": spec.duration,
        "beta": float(exact.design.beta),
        "T_max_s": max(exact.analysis.T.values()) * sc.dt,
        "methods": list(runs),
        "metrics": [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows],
        "vehicles": [
            {
                "car": i,
                "lag": spec.lags[i - 1],
                "mass": spec.masses[i - 1],
                "length": spec.lengths[i],
                "K": sc.agent(i).K.ravel().tolist(),
            }
            for i in range(1, sc.N + 1)
        ],
        "edges": [
            {
                "edge": f"{_name(sc, e.source)} -> {_name(sc, e.target)}",
                "given_s": _given(spec, e.source, e.target),
                "steps": e.delay,
                "used_s": round(e.delay * sc.dt, 12),
            }
            for e in sc.edges
        ],
        "intersample": fine,
        "crosscheck": check,
        "figures": {name: cap for name, (_f, cap) in figures.items()},
        "files": sorted([*figures, "platoon_metrics.csv", "platoon.nc", "platoon_summary.json"]),
    }
    write_atomic(out / "platoon_summary.json", json.dumps(summary, indent=2) + "\n")
    write_platoon_page(out, summary)
    if not quiet:
        print()
        print(spacing_table(rows))
        print(
            f"\n  between the samples (exact, M = {fine['M']}): largest |e(t) - line through the "
            f"samples| = {fine['max_deviation']:.3g} m at t = {fine['at_time']:.3f} s; peak |e| "
            f"{fine['peak_abs_e_between']:.4g} between vs {fine['peak_abs_e_samples']:.4g} at "
            f"the samples; rebuilt states meet the samples to {fine['sample_mismatch']:.1g}"
        )
        print(
            f"  python-control, car {check['car']}: max |A - c2d(A)| = {check['c2d_A']:.1e}, "
            f"max |B - c2d(B)| = {check['c2d_B']:.1e}; forced_response (held inputs, "
            f"{check['periods']} periods) vs the inter-sample states: max difference "
            f"{check['forced_response']:.1e} ({check['forced_response_relative']:.1e} relative)"
        )
        print(f"  wrote {out / 'platoon.html'}")
    return summary


def fine_car(result: Any) -> int:
    """The car whose regulated output departs most from the line through its samples."""
    fine = result.intersample
    K = result.steps
    M = fine.M
    e = fine.e[:, :, 0]
    s = e[::M]
    j = np.arange(e.shape[0])
    k0 = np.minimum(j // M, K - 1)
    lin = s[k0] + ((j - k0 * M) / M)[:, None] * (s[np.minimum(k0 + 1, K)] - s[k0])
    return int(np.argmax(np.abs(e - lin).max(axis=0))) + 1


def _name(sc: Any, n: int) -> str:
    return "leader" if n == 0 else (sc.agent(n).name or str(n))


def _given(spec: Any, j: int, i: int) -> float:
    return spec.leader_delays[i - 1] if j == 0 else spec.predecessor_delays[i - 2]


# --------------------------------------------------------------------------- the page

METRIC_COLUMNS = [
    ("method", "method"),
    ("max_peak_spacing_error", "peak |gap − d| (m)"),
    ("rms_spacing_error", "RMS gap error (m)"),
    ("string_ratio", "string ratio max peakᵢ/peakᵢ₋₁"),
    ("last_to_first", "peak₈ / peak₁"),
    ("smallest_gap", "smallest gap (m)"),
    ("smallest_gap_car", "car"),
    ("peak_acceleration", "peak |a| (m/s²)"),
    ("ise", "ISE"),
]


def write_platoon_page(out_dir: Path, summary: dict[str, Any]) -> Path:
    """Write ``platoon.html`` from the summary (templates ``platoon.html.j2``)."""
    from predsync.report.html import write_page

    out = Path(out_dir)
    s = summary
    rows = [dict(r, _class="hl" if r["method"] == "exact" else "") for r in s["metrics"]]
    by = {r["method"]: r for r in rows}
    ex, un = by["exact"], by["uncompensated"]
    lead = (
        f"With V2V delays of {min(e['given_s'] for e in s['edges']) * 1e3:.0f}–"
        f"{max(e['given_s'] for e in s['edges']) * 1e3:.0f} ms the exact outflow predictor keeps "
        f"every gap within {ex['max_peak_spacing_error'] * 100:.2g} cm of its reference "
        f"({by['delay-free']['max_peak_spacing_error'] * 100:.2g} cm without delays); "
        f"uncompensated, the cars drift up to {un['max_peak_spacing_error'] * 100:.3g} cm off. "
        f"No gap falls below {min(r['smallest_gap'] for r in rows):.4g} m (no collision)."
    )
    per_car = [
        {"car": i + 1, **{r["method"]: r["peak_spacing_error"][i] for r in rows}}
        for i in range(s["N"])
    ]
    figs = [
        {"src": name, "caption": cap} for name, cap in s["figures"].items() if (out / name).exists()
    ]
    return write_page(
        out / "platoon.html",
        "platoon.html.j2",
        "A vehicle platoon over delayed V2V links",
        site_root=out,
        nav_label="Platoon",
        s=s,
        lead=lead,
        metrics={"columns": METRIC_COLUMNS, "rows": rows},
        per_car={
            "columns": [("car", "car")] + [(m, m) for m in s["methods"]],
            "rows": per_car,
        },
        vehicles={
            "columns": [
                ("car", "car"),
                ("lag", "lag τᵢ (s)"),
                ("mass", "mass mᵢ (t)"),
                ("length", "length (m)"),
            ],  # fmt: skip
            "rows": s["vehicles"],
        },
        edges={
            "columns": [
                ("edge", "edge"),
                ("given_s", "delay given (s)"),
                ("steps", "steps"),
                ("used_s", "delay used (s)"),
            ],  # fmt: skip
            "rows": s["edges"],
        },
        figures=figs,
        variants=[],
        files=[f for f in s["files"] if (out / f).exists() and not f.endswith(".png")],
    )
