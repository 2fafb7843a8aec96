"""Figs. 7-8 of the SIR application (Section 6.2), drawn from the study's numbers.

:func:`koopman_figure` (Fig. 7) takes the output of :func:`predsync.sir.study.koopman_errors`;
:func:`compensation_figure` (Fig. 8) a :class:`predsync.sir.study.CompensationRun` and its
Delta-table row. Both return a :class:`matplotlib.figure.Figure` on the Agg canvas (no
pyplot state), with the report's font sizes; :func:`predsync.report.figures.save_figure`
writes the PNG.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.report.figures import LOG_FLOOR, RC, new_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from predsync.sir.model import SIRParams
    from predsync.sir.study import CompensationRun

__all__ = ["koopman_figure", "compensation_figure"]

_TRUTH = {"color": "tab:red", "lw": 2.4}
#: a wide light band under the curves it should coincide with (delay-free, true i_r)
_BAND = {"color": "0.55", "lw": 5, "alpha": 0.45, "solid_capstyle": "butt"}
_STYLE = {"relift": ("--", "tab:blue", "re-lifted"), "linear": (":", "tab:green", "pure linear")}


def _state_label(name: str) -> str:
    """``"i_r"`` -> ``$i_r$``."""
    return f"${name[0]}_{name[2]}$"


def koopman_figure(p: SIRParams, err: dict[str, Any], fit_data: str) -> Figure:
    """Fig. 7: the nonlinear SIR (36)-(39) against the Koopman model (42)-(45).

    Top row: the states of the rural and urban region, nonlinear and Koopman (re-lifted
    and pure linear); bottom row: the largest absolute error per region on a log scale.

    Parameters
    ----------
    p : SIRParams
    err : dict
        :func:`predsync.sir.study.koopman_errors` (``truth``, ``koopman``; ``ranks``
        ``"rural/urban"`` optional).
    fit_data : str
        The data the model was fitted on (for the title).

    Returns
    -------
    Figure
    """
    import matplotlib as mpl

    t = p.h * np.arange(p.n_steps + 1)
    regions = [("Rural", ("i_r", "r_r"), "upper right"), ("Urban", ("i_u", "r_u"), "upper left")]
    with mpl.rc_context(RC):
        fig = new_figure((11.0, 7.5))
        axes = fig.subplots(2, 2, sharex=True)
        for col, (region, names, where) in enumerate(regions):
            ax = axes[0, col]
            for n, name in enumerate(names):
                first = n == 0
                ax.plot(
                    t, err["truth"][name], **_TRUTH, label="nonlinear (36)-(39)" if first else None
                )
                for method, (ls, color, label) in _STYLE.items():
                    ax.plot(
                        t,
                        err["koopman"][method][name],
                        ls,
                        color=color,
                        lw=1.6 if method == "relift" else 2.0,
                        label=f"Koopman, {label}" if first else None,
                    )
                ax.annotate(
                    _state_label(name),
                    (t[-1], float(err["truth"][name][-1])),
                    xytext=(4, 0),
                    textcoords="offset points",
                    va="center",
                    fontsize=11,
                )
            ax.set_title(f"{region} region: states")
            ax.set_ylabel("fraction of the population")
            ax.set_ylim(-0.03, 1.03)
            ax.set_xlim(t[0], t[-1] * 1.06)
            ax.legend(loc=where)
            ax.grid(alpha=0.3)
            ax = axes[1, col]
            for method, (ls, color, label) in _STYLE.items():
                e = np.max(
                    [np.abs(err["koopman"][method][n] - err["truth"][n]) for n in names], axis=0
                )
                ax.semilogy(
                    t,
                    np.maximum(e, LOG_FLOOR),
                    ls,
                    color=color,
                    lw=1.8,
                    label=f"{label}: max {e.max():.2e}",
                )
            ax.set_ylim(LOG_FLOOR, 10)
            ax.set_title(f"{region} region: largest error against the nonlinear model")
            ax.set_xlabel("time t = k h")
            a, b = (_state_label(n) for n in names)
            ax.set_ylabel(f"max(|{a} error|, |{b} error|)")
            ax.legend(loc="lower right")
            ax.grid(alpha=0.3, which="major")
            if p.tau <= p.n_steps:
                for a_ in axes[:, col]:
                    a_.axvline(p.D, color="0.5", lw=0.8, ls="-.")
                axes[0, col].text(p.D, 0.99, " t = D", color="0.4", fontsize=9, va="top")
        ranks = err.get("ranks", "")
        rank_text = ""
        if ranks:
            rr, ru = str(ranks).split("/")
            rank_text = f"; SVD ranks rural {rr}, urban {ru}"
        fig.suptitle(
            f"Fig. 7: nonlinear SIR against the Koopman model (EDMD on '{fit_data}' data"
            f"{rank_text}; D = {p.D:g}, h = {p.h:g})",
            fontsize=12,
        )
    return fig


def compensation_figure(
    p: SIRParams,
    run: CompensationRun,
    other: CompensationRun | None,
    span: str,
    row: dict[str, Any],
) -> Figure:
    """Fig. 8: urban infection without / with delay compensation, the inputs, the prediction.

    Top: the urban infection ``i_u`` without and with compensation and with the delay-free
    coupling, the two peaks of the Delta table (dots) and the excluded span; middle: the
    urban input each loop uses; bottom: the error of the received ``tau``-step rural
    prediction for ``run``'s predictor and ``other``'s.

    Parameters
    ----------
    p : SIRParams
    run, other : CompensationRun
        The headline run and the same conventions with the other predictor (or ``None``).
    span : str
        The headline ``peak_span``.
    row : dict
        The headline row of :func:`predsync.sir.study.delta_table`.

    Returns
    -------
    Figure
    """
    import matplotlib as mpl

    t = run.t
    free_gap = float(np.max(np.abs(run.i_u_compensated - run.i_u_delay_free)))
    with mpl.rc_context(RC):
        fig = new_figure((10.0, 10.0))
        axes = fig.subplots(3, 1, sharex=True)
        ax = axes[0]
        ax.plot(
            t,
            run.i_u_delay_free,
            **_BAND,
            label=f"delay-free coupling (differs from 'with' by at most {free_gap:.1e})",
        )
        ax.plot(t, run.i_u_uncompensated, color="tab:red", lw=2.2, label="without compensation")
        ax.plot(t, run.i_u_compensated, "--", color="tab:blue", lw=2, label="with compensation")
        for key, color in (("uncompensated", "tab:red"), ("compensated", "tab:blue")):
            k = row[f"k_{key}"]
            ax.plot(t[k], row[f"peak_{key}"], "o", color=color, ms=7)
        if span == "after_arrival":
            ax.axvspan(0, p.D, color="0.92", zorder=0, label=f"not in the peak (t < D = {p.D:g})")
        ax.set_ylabel("urban infection $i_u$")
        ax.set_title(
            f"Fig. 8: urban infection, Delta = {row['delta']:.4f} "
            f"(= {row['people']:,.0f} of {p.population:,.0f} people)\n"
            f"pre_arrival={run.pre_arrival}, peak_span={span}, fit_data={run.fit_data}, "
            f"predictor={run.predictor}; dots: the peaks compared",
            fontsize=10.5,
        )
        ax.legend()
        ax.grid(alpha=0.3)
        ax = axes[1]
        ax.plot(t, run.i_r, **_BAND, label=r"true $i_r(k)$")
        ax.plot(
            t,
            run.u_uncompensated,
            color="tab:red",
            lw=2.2,
            label=r"without: $i_r(k-\tau)$ (delayed)",
        )
        ax.plot(
            t,
            run.u_compensated,
            "--",
            color="tab:blue",
            lw=2,
            label=r"with: $\hat i_r(k\,|\,k-\tau)$ (Koopman prediction)",
        )
        ax.set_ylabel(r"urban input $\bar u(k)$")
        ax.legend()
        ax.grid(alpha=0.3)
        ax = axes[2]
        for r in (run, other):
            if r is None:
                continue
            ls, color, label = _STYLE[r.predictor]
            e = np.abs(r.predicted - r.i_r)
            ax.semilogy(
                t[p.tau :],
                np.maximum(e[p.tau :], LOG_FLOOR),
                ls,
                color=color,
                lw=1.6,
                label=f"{label}: max {np.nanmax(e):.2e}",
            )
        ax.set_ylabel(r"$|\hat i_r(k\,|\,k-\tau) - i_r(k)|$")
        ax.set_xlabel("time t = k h")
        ax.set_title(
            f"error of the {p.tau}-step rural prediction received at k (fit: {run.fit_data})",
            fontsize=10,
        )
        ax.legend()
        ax.grid(alpha=0.3)
        ax.set_xlim(t[0], t[-1])
    return fig
