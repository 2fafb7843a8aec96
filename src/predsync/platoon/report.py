"""``predsync reproduce platoon``: the vehicle platoon of docs/platoon.md, four methods.

:func:`reproduce_platoon` runs :func:`predsync.platoon.model.platoon_scenario` with the four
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
``platoon_network.png``         under each real V2V network: the gaps against the ideal
                                network's, and the worst spacing error over time
``platoon_network.csv``         per network and run: spacing errors, string ratio, smallest
                                gap, exact from / T(tau_bar), fills, lost messages
``platoon_<key>.nc``            the runs under network ``key`` (with ``message_delay``)
``platoon.html``                the page (templates ``platoon.html.j2``)
==============================  ==========================================================

The same platoon under jitter and loss (the channels of docs/networks.md):
:data:`NETWORK_VARIANTS` (:data:`predsync.platoon.model.V2V_NETWORKS`, illustrative, and
:data:`predsync.platoon.model.MEASURED_NETWORKS`, fitted from the shipped Cyclone DDS
measurement), each run with the four
methods under one realization (receive ``freshest``) and the exact method once more with
``nominal`` (no stamps), :func:`network_runs`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core.fileio import write_atomic
from predsync.core.vocabulary import FIGURE_ORDER
from predsync.platoon.model import MEASURED_NETWORKS, V2V_NETWORKS, V2VNetwork

__all__ = [
    "NETWORK_VARIANTS",
    "NOMINAL",
    "network_runs",
    "network_rows",
    "INTERSAMPLE",
    "platoon_runs",
    "control_crosscheck",
    "reproduce_platoon",
    "write_platoon_page",
]

#: sub-steps per sampling period of the inter-sample reconstruction
INTERSAMPLE = 10
#: the platoon under real V2V networks (docs/platoon.md#networks): the illustrative ones and
#: those fitted from the shipped measurement (docs/platoon.md#over-a-measured-channel)
NETWORK_VARIANTS: tuple[V2VNetwork, ...] = V2V_NETWORKS + MEASURED_NETWORKS
#: the label of the exact method read without stamps (receive ``nominal``)
NOMINAL = "exact-nominal"

_TITLES = {
    "delay-free": "(a) no delays",
    "uncompensated": "(b) delays uncompensated",
    "exact": "(c) exact compensation",
    "propagated": "(d) propagated (Xu et al.)",
}


def platoon_runs(spec: Any = None, *, M: int = INTERSAMPLE) -> dict[str, Any]:
    """``{method: SimulationResult}`` of the platoon, one design, ``intersample=M``."""
    from predsync.platoon.model import platoon_scenario
    from predsync.simulation.comparison import compare_results

    return compare_results(platoon_scenario(spec), FIGURE_ORDER, intersample=M)


def network_runs(network: V2VNetwork, spec: Any = None) -> dict[str, Any]:
    """The platoon under ``network``: ``{method: SimulationResult}`` of the four methods
    (receive ``freshest``) and :data:`NOMINAL` (the exact method, receive ``nominal``), one
    design and one realization (the scenario's seed)."""
    from predsync.platoon.model import platoon_scenario
    from predsync.simulation.comparison import compare_results
    from predsync.simulation.simulate import simulate

    sc = platoon_scenario(spec, network)
    runs = compare_results(sc, FIGURE_ORDER, receive="freshest")
    runs[NOMINAL] = simulate(sc, method="exact", receive="nominal", design=runs["exact"].design)
    return runs


def network_rows(runs: dict[str, Any], spec: Any = None) -> list[dict[str, Any]]:
    """One row per run of :func:`network_runs`: the platoon's metrics
    (:func:`predsync.platoon.model.metrics`) and, for the exact method, the certificate: the latest
    ``prediction_exact_from`` over the agent edges against ``T_max(tau_bar)`` (steps and
    seconds), the agent edges exact by their ``T_i``, fill steps over all edges, whether the
    realization stayed within the bound."""
    from predsync.platoon.model import metrics

    rows = []
    for label, res in runs.items():
        m = metrics(res, spec)
        s = res.summary()
        dt = res.scenario.dt
        row: dict[str, Any] = {
            "method": "exact" if label == NOMINAL else label,
            "receive": s.get("receive") if label != "delay-free" else None,
            **{k: v for k, v in m.items() if not isinstance(v, list)},
            "peak_spacing_error": m["peak_spacing_error"],
            "ise": res.metrics()["ise"],
            "lost_messages": s.get("lost_messages") if label != "delay-free" else None,
            "_class": "hl" if label == "exact" else "",
        }
        if res.method == "exact":
            cert = s["certificate"]
            row |= {
                "exact_from": cert["max_exact_from"],
                "T_max": max(res.analysis.T.values()),
                "exact_by_T": f"{cert['exact_by_T']} of {cert['edges']}",
                "fill_steps": sum(s["fill_steps"].values()),
                "within_bound": bool(s["within_bound"]),
            }
            if row["exact_from"] is not None:
                row["exact_from_s"] = row["exact_from"] * dt
            row["T_max_s"] = row["T_max"] * dt
        rows.append(row)
    return rows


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
    from predsync.platoon.model import metrics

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

    from predsync.platoon.model import motion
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

    from predsync.platoon.model import motion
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


_NET_STYLES = {
    "exact": ("exact, freshest", "tab:blue", "-", 1.3),
    NOMINAL: ("exact, nominal (no stamps)", "tab:red", "-", 1.0),
    "propagated": ("propagated, freshest", "tab:green", "--", 1.0),
    "uncompensated": ("uncompensated, freshest", "tab:orange", "-", 0.9),
}


def network_figure(ideal: Any, nets: list[tuple[V2VNetwork, dict[str, Any]]], spec: Any) -> Any:
    """One row per network: the gaps of every car (exact method) under the network against
    the ideal network's, and the worst spacing error over the cars against time (log)."""
    import matplotlib as mpl

    from predsync.platoon.model import motion
    from predsync.report.figures import RC, _color, new_figure

    ref = motion(ideal, spec)
    t = ref["time"]
    worst_ideal = np.abs(ref["spacing_error"]).max(axis=1)
    with mpl.rc_context(RC):
        fig = new_figure((13.0, 2.9 * len(nets) + 1.2))
        axes = fig.subplots(len(nets), 2, sharex=True, squeeze=False)
        handles: dict[str, Any] = {}
        for row, (net, runs) in enumerate(nets):
            ax_g, ax_e = axes[row]
            mo = motion(runs["exact"], spec)
            for i in range(1, spec.N + 1):
                diff = (mo["gap"][:, i - 1] - ref["gap"][:, i - 1]) * 1e3
                h = ax_g.plot(t, diff, color=_color(i), lw=1.0)[0]
                handles.setdefault(f"car {i}", h)
            ax_g.axhline(0.0, color="black", lw=0.8)
            ax_g.set_ylabel("gap − ideal network's\ngap (mm)")
            ax_g.set_title(net.title, fontsize=9.5, loc="left", fontweight="bold")
            ax_e.semilogy(t, np.maximum(worst_ideal, 1e-9), color="black", lw=1.2, ls=":",
                          label="exact, ideal network")  # fmt: skip
            for label, (name, c, ls, lw) in _NET_STYLES.items():
                worst = np.abs(motion(runs[label], spec)["spacing_error"]).max(axis=1)
                ax_e.semilogy(t, np.maximum(worst, 1e-9), color=c, ls=ls, lw=lw, label=name)
            T = max(runs["exact"].analysis.T.values()) * runs["exact"].scenario.dt
            ax_e.axvline(T, color="crimson", ls=":", lw=1.0)
            ax_e.text(T, 2e-6, f" T_max(τ̄) = {T:.2f} s", color="crimson", fontsize=8)
            ax_e.set_ylim(1e-6, 1.0)
            ax_e.set_ylabel("max over cars\n|gap − d(t)| (m)")
            ax_e.set_title("worst spacing error over the cars", fontsize=9, loc="right")
            for ax in (ax_g, ax_e):
                ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("time t (s)")
            ax.set_xlim(0, t[-1])
        axes[0, 1].legend(fontsize=7.5, loc="upper right", ncols=2)
        order = [f"car {i}" for i in range(1, spec.N + 1)]
        fig.legend([handles[k] for k in order], order, loc="outside lower left",
                   ncols=len(order), frameon=False, fontsize=8)  # fmt: skip
        fig.suptitle(
            f"The platoon under real V2V networks (one realization, seed "
            f"{nets[0][0].seed}; dt = {spec.dt * 1e3:g} ms)",
            fontsize=12,
        )
    return fig


# --------------------------------------------------------------------------- the study


def reproduce_platoon(
    out_dir: Path,
    quiet: bool = False,
    *,
    spec: Any = None,
    networks: tuple[V2VNetwork, ...] = NETWORK_VARIANTS,
) -> dict[str, Any]:
    """Run the platoon with the four methods, ideal and under ``networks``, and write
    figures, tables and the page.

    Parameters
    ----------
    out_dir : Path
    quiet : bool
    spec : PlatoonSpec, optional
        Default: the example of docs/platoon.md (a shorter ``duration`` for quick checks).
    networks : tuple of V2VNetwork
        Default :data:`NETWORK_VARIANTS`.

    Returns
    -------
    dict
        The contents of ``platoon_summary.json``.
    """
    from predsync.core.fileio import atomic_path
    from predsync.platoon.model import PlatoonSpec, spacing_table
    from predsync.report.figures import save_figure
    from predsync.simulation.comparison import dataset_of

    spec = spec or PlatoonSpec()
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
    nets = [(net, network_runs(net, spec)) for net in networks]
    net_rows = [(net, network_rows(nruns, spec)) for net, nruns in nets]
    if nets:
        figures["platoon_network.png"] = (
            network_figure(exact, nets, spec),
            "Under each real V2V network (one row each, the same realization for every "
            "method): left, how far each car's gap under the network departs from its gap "
            "over the ideal network, exact method (mm); right, the worst spacing error over the "
            "cars "
            "(log) for the ideal network and, under the network, the exact method read by "
            "stamps (freshest) and without them (nominal), propagated and uncompensated; "
            "T_max(τ̄) is the exactness time of the design bound.",
        )
    for name, (fig, _cap) in figures.items():
        save_figure(fig, out / name)
        if not quiet:
            print(f"  wrote {name}")
    with atomic_path(out / "platoon.nc") as tmp:
        dataset_of(runs).to_netcdf(tmp, engine="scipy")
    nc_files = []
    for net, nruns in nets:
        nc_files.append(f"platoon_{net.key}.nc")
        with atomic_path(out / nc_files[-1]) as tmp:
            dataset_of(nruns).to_netcdf(tmp, engine="scipy")
    write_atomic(out / "platoon_metrics.csv", _csv(rows))
    if nets:
        flat = [{"network": net.key, **r} for net, nrows in net_rows for r in nrows]
        write_atomic(out / "platoon_network.csv", _csv(flat))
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
        "networks": [
            {
                "key": net.key,
                "title": net.title,
                "jitter_ms": net.jitter_s * 1e3,
                "loss": net.loss,
                "burst": None if net.burst is None else list(net.burst),
                "margin_ms": net.margin_s * 1e3,
                "design_jitter_ms": None
                if net.design_jitter_s is None
                else net.design_jitter_s * 1e3,
                "seed": net.seed,
                "measured": net.measured,
                "bound_quantile": net.bound_quantile,
                "file": f"platoon_{net.key}.nc",
                "rows": [{k: v for k, v in r.items() if not k.startswith("_")} for r in nrows],
            }
            for net, nrows in net_rows
        ],
        "figures": {name: cap for name, (_f, cap) in figures.items()},
        "files": sorted(
            [*figures, "platoon_metrics.csv", "platoon.nc", "platoon_summary.json", *nc_files]
            + (["platoon_network.csv"] if nets else [])
        ),
    }
    write_atomic(out / "platoon_summary.json", json.dumps(summary, indent=2) + "\n")
    write_platoon_page(out, summary)
    if not quiet:
        print()
        print(spacing_table(rows))
        for net, nrows in net_rows:
            print(f"\n  under {net.key}: {net.title} (seed {net.seed})")
            print(network_table(nrows))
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


def _csv(rows: list[dict[str, Any]]) -> str:
    """The scalar columns of ``rows`` (the keys of the first row) as CSV text."""
    cols = [k for k in rows[0] if not k.startswith("_") and not isinstance(rows[0][k], list)]
    lines = [",".join(cols)] + [
        ",".join(repr(r.get(k)) if isinstance(r.get(k), float) else str(r.get(k)) for k in cols)
        for r in rows
    ]
    return "\n".join(lines) + "\n"


#: the columns of the per-network tables (text and page)
NETWORK_COLUMNS = [
    ("method", "method"),
    ("receive", "receive"),
    ("max_peak_spacing_error", "peak |gap - d| (m)"),
    ("string_ratio", "string ratio"),
    ("smallest_gap", "smallest gap (m)"),
    ("exact_from", "exact from (k)"),
    ("T_max", "T_max(tau_bar)"),
    ("exact_by_T", "exact by T_i"),
    ("fill_steps", "fills"),
    ("within_bound", "within bound"),
]


def network_table(rows: list[dict[str, Any]]) -> str:
    """The per-network table that ``predsync reproduce platoon`` prints."""
    from predsync.core.text import format_table

    shown = [
        {
            k: ("-" if r.get(k) is None and k != "exact_from" else r.get(k))
            for k, _ in NETWORK_COLUMNS
        }
        | {"within_bound": {True: "yes", False: "no", None: "-"}.get(r.get("within_bound"), "-")}
        for r in rows
    ]
    for r, src in zip(shown, rows, strict=True):
        if src.get("T_max") is None:
            r["exact_from"] = "-"
    return format_table(shown, NETWORK_COLUMNS)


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


PAGE_NETWORK_COLUMNS = [
    ("method", "method"),
    ("receive", "receive"),
    ("max_peak_spacing_error", "peak |gap − d| (m)"),
    ("string_ratio", "string ratio"),
    ("smallest_gap", "smallest gap (m)"),
    ("exact_from_s", "exact from (s)"),
    ("T_max_s", "T_max(τ̄) (s)"),
    ("exact_by_T", "agent edges exact by Tᵢ"),
    ("fill_steps", "fill steps"),
    ("within_bound", "within the bound"),
    ("lost_messages", "lost messages"),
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
        figures=[f for f in figs if f["src"] != "platoon_network.png"],
        network_figure=next((f for f in figs if f["src"] == "platoon_network.png"), None),
        variants=[
            {
                "title": n["title"],
                "key": n["key"],
                "file": n["file"],
                "columns": PAGE_NETWORK_COLUMNS,
                "rows": [
                    dict(
                        r,
                        exact_from_s=r.get("exact_from_s", "never" if "T_max" in r else None),
                        _class="hl"
                        if r["method"] == "exact" and r["receive"] == "freshest"
                        else "",
                    )
                    for r in n["rows"]
                ],
            }
            for n in s.get("networks", [])
        ],
        files=[f for f in s["files"] if (out / f).exists() and not f.endswith(".png")],
    )
