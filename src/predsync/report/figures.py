"""Figures of the paper's numerical example (Section 6.1, Figs. 2-3) and of the exactness.

Every function takes :class:`predsync.simulation.results.SimulationResult` objects and returns a
:class:`matplotlib.figure.Figure`. The figures are built on the object-oriented API
(``matplotlib.figure.Figure`` with the Agg canvas), so nothing here touches pyplot's
global state or the user's interactive backend; :func:`save_figure` writes a PNG.

Signals are discrete-time (``k = 0..K``); they are drawn as lines through the samples. The
time axis is in seconds (``t = k dt``) when the scenario has a sampling period ``dt``, in
steps otherwise.
Agents keep one colour across all figures (``C0..C9`` of the default cycle).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from predsync.core.fileio import atomic_path

if TYPE_CHECKING:
    from matplotlib.lines import Line2D
    from matplotlib.typing import RcKeyType

__all__ = [
    "AGENT_COLORS",
    "RC",
    "new_figure",
    "exosystem_figure",
    "comparison_figure",
    "default_output_agents",
    "prediction_error_figure",
    "observer_error_figure",
    "save_figure",
]

#: one colour per agent, agent ``i`` uses ``AGENT_COLORS[(i - 1) % 10]``
AGENT_COLORS = tuple(f"C{c}" for c in range(10))
#: the reference output ``-F v`` is drawn in this style in every figure
REFERENCE_STYLE: dict[str, Any] = {"color": "black", "ls": "--", "lw": 1.6, "zorder": 1}
#: errors that are exactly zero are drawn at this floor on log axes
LOG_FLOOR = 1e-17

#: font sizes of every report figure (applied with ``matplotlib.rc_context``)
RC: dict[RcKeyType, Any] = {
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "legend.fontsize": 9,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
}


def new_figure(figsize: tuple[float, float], dpi: int = 110) -> Figure:
    """A Figure on the Agg canvas with the report's font sizes.

    The rc parameters are applied by :func:`matplotlib.rc_context` around the plotting
    code in each function; the figure itself is not registered with pyplot.
    """
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _color(i: int) -> str:
    return AGENT_COLORS[(i - 1) % len(AGENT_COLORS)]


def _scale(result: Any) -> tuple[float, str]:
    """``(dt, label)``: the time axis of a run in seconds when its scenario has ``dt``, else
    in steps (``dt = 1``) (:func:`predsync.scenario.timebase.time_label`)."""
    from predsync.scenario.timebase import time_label

    dt = result.scenario.dt
    return (1.0 if dt is None else float(dt)), time_label(dt)


def _krange(steps: int, k_max: int | None) -> int:
    """Last sample index shown."""
    return steps if k_max is None else min(int(k_max), steps)


def _stack(arrs: Sequence[np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(a, float) for a in arrs]


def save_figure(fig: Figure, path: str | Path, dpi: int | None = None) -> Path:
    """Write ``fig`` as a PNG to ``path`` (parent directories are created).

    Parameters
    ----------
    fig : Figure
    path : str or Path
    dpi : int, optional
        Resolution; the figure's own dpi by default.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi or fig.dpi, format="png")
    return path


def exosystem_figure(result: Any, k_max: int | None = 50) -> Figure:
    """Fig. 2: the exosystem states ``v(k)`` (top) and the reference output ``-F v(k)`` (bottom).

    Parameters
    ----------
    result : SimulationResult
        Any run of the scenario (``v`` does not depend on the method).
    k_max : int, optional
        Last step shown (the paper shows 50 steps); ``None`` for the whole run.

    Returns
    -------
    Figure
    """
    import matplotlib as mpl

    v = np.asarray(result.v, float)
    F = np.asarray(result.scenario.exosystem.F, float)
    kk = _krange(result.steps, k_max)
    dt, tlabel = _scale(result)
    k = np.arange(kk + 1) * dt
    ref = -(v @ F.T)
    with mpl.rc_context(RC):
        fig = new_figure((8.0, 5.6))
        ax_v, ax_r = fig.subplots(2, 1, sharex=True)
        for c in range(v.shape[1]):
            ax_v.plot(k, v[: kk + 1, c], marker="o", ms=3, lw=1.2, label=f"$v_{{{c + 1}}}(k)$")
        ax_v.set_ylabel("exosystem state $v(k)$")
        ax_v.set_title("Exosystem $v(k+1) = S\\,v(k)$")
        ax_v.legend(loc="upper right", ncols=v.shape[1], framealpha=0.9)
        for c in range(ref.shape[1]):
            lab = "$-F\\,v(k)$" if ref.shape[1] == 1 else f"$(-F\\,v(k))_{{{c + 1}}}$"
            ax_r.plot(k, ref[: kk + 1, c], marker="o", ms=3, lw=1.2, color="black", label=lab)
        ax_r.set_ylabel("reference output $-F\\,v(k)$")
        ax_r.set_title("Reference output the agents' outputs $y_i$ must track")
        ax_r.set_xlabel(tlabel)
        ax_r.legend(loc="upper right", framealpha=0.9)
        for ax in (ax_v, ax_r):
            ax.grid(alpha=0.3)
            ax.set_xlim(0, kk * dt)
            lo, hi = ax.get_ylim()
            ax.set_ylim(lo, hi + 0.25 * (hi - lo))  # room for the legend
        fig.suptitle("Fig. 2: evolution of the exosystem", fontsize=12)
    return fig


def default_output_agents(result: Any) -> tuple[int, ...]:
    """The agents whose outputs Fig. 3's first row shows: the first and the last to be exact.

    The agent with the smallest exactness time ``T_i`` (Lemma 1) and the one with the
    largest (``T_max``), ties to the smaller index; one agent if ``N = 1``.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.simulate import simulate
    >>> default_output_agents(simulate(paper_example(steps=5), method="exact"))
    (1, 4)
    """
    T = {i: result.analysis.T.get(i, 0) for i in range(1, result.scenario.N + 1)}
    first = min(T, key=lambda i: (T[i], i))
    last = max(T, key=lambda i: (T[i], -i))
    return (first,) if first == last else (first, last)


def comparison_figure(
    results: Sequence[Any],
    titles: Sequence[str],
    suptitle: str = "",
    k_max: int | None = None,
    observer_row: bool = False,
    figsize: tuple[float, float] = (14.0, 9.0),
    output_agents: Sequence[int] | None = None,
    output_k_max: int | None = 40,
) -> Figure:
    """Fig. 3: one column per run; rows outputs ``y_i``, regulated outputs ``e_i``, inputs ``u_i``.

    Parameters
    ----------
    results : sequence of SimulationResult
        One per column, same scenario (the paper: delay-free, uncompensated, exact,
        propagated).
    titles : sequence of str
        Column titles.
    suptitle : str
        Figure title.
    k_max : int, optional
        Last step shown in the rows of ``e_i``, ``u_i`` (and the observer errors);
        ``None`` for the whole run.
    observer_row : bool
        Add a fourth row with the Luenberger observer errors ``|x_i(k) - xhat_i(k)|``
        on a log scale (output feedback only).
    figsize : tuple of float
        Inches.
    output_agents : sequence of int, optional
        The agents whose outputs the first row shows against the reference (all agents
        overlap into one band when the reference oscillates fast);
        :func:`default_output_agents` by default.
    output_k_max : int, optional
        Last step of the output row (sample markers make each step visible); ``None``:
        the same as ``k_max``.

    Returns
    -------
    Figure
        Y-limits are shared within each row so the columns compare directly. The
        reference ``-F v`` is dashed black in the output row; the legend (agents and
        reference) sits below the figure so it covers no data.
    """
    import matplotlib as mpl

    if len(results) != len(titles):
        raise ValueError(f"titles: expected {len(results)} titles, got {len(titles)}")
    n_rows = 4 if observer_row else 3
    N = results[0].scenario.N
    shown = tuple(output_agents) if output_agents is not None else default_output_agents(results[0])
    with mpl.rc_context(RC):
        fig = new_figure((figsize[0], figsize[1] + (2.3 if observer_row else 0.0)))
        axes = fig.subplots(n_rows, len(results), sharey="row", squeeze=False)
        for ax in axes[0, 1:]:
            ax.sharex(axes[0, 0])
        for ax in axes[1:].ravel()[1:]:
            ax.sharex(axes[1, 0])
        handles: dict[str, Any] = {}
        for col, (res, title) in enumerate(zip(results, titles, strict=True)):
            kk = _krange(res.steps, k_max)
            ky = _krange(res.steps, k_max if output_k_max is None else output_k_max)
            dt, tlabel = _scale(res)
            k = np.arange(kk + 1) * dt
            v = np.asarray(res.v, float)
            F = np.asarray(res.scenario.exosystem.F, float)
            ref = -(v @ F.T)
            y = np.asarray(res.y, float)
            e = np.asarray(res.e, float)
            u = _stack(res.u)
            ax_y, ax_e, ax_u = axes[0, col], axes[1, col], axes[2, col]
            ky_r = np.arange(ky + 1) * dt
            own = any(ag.F is not None for ag in res.scenario.agents)
            for p in range(ref.shape[1]):
                if not own:
                    h = ax_y.plot(ky_r, ref[: ky + 1, p], **REFERENCE_STYLE)[0]
                    handles.setdefault("reference $-F\\,v$", h)
                    continue
                for i in shown:  # per-agent references -F_i v, dashed in the agent's colour
                    Fi = np.asarray(res.scenario.reference_map(i), float)
                    style = dict(REFERENCE_STYLE, color=_color(i))
                    h = ax_y.plot(ky_r, -(v[: ky + 1] @ Fi.T)[:, p], **style)[0]
                    handles.setdefault("references $-F_i\\,v$", h)
            for i in range(1, N + 1):
                c = _color(i)
                for p in range(y.shape[2]):
                    if i in shown:
                        ax_y.plot(ky_r, y[: ky + 1, i - 1, p], color=c, lw=1.1, marker="o", ms=2.8)
                    h = ax_e.plot(k, e[: kk + 1, i - 1, p], color=c, lw=1.0)[0]
                    handles.setdefault(f"agent {i}", h)
                for m in range(u[i - 1].shape[1]):
                    ax_u.plot(k, u[i - 1][: kk + 1, m], color=c, lw=1.0)
            ax_e.axhline(0.0, color="0.5", lw=0.6)
            ax_y.set_title(title)
            ax_y.set_xlim(0, ky * dt)
            ax_y.grid(alpha=0.3)
            if observer_row:
                ax_o = axes[3, col]
                if res.xhat is not None:
                    for i in range(1, N + 1):
                        err = np.linalg.norm(
                            np.asarray(res.x[i - 1])[: kk + 1]
                            - np.asarray(res.xhat[i - 1])[: kk + 1],
                            axis=1,
                        )
                        ax_o.semilogy(k, np.maximum(err, LOG_FLOOR), color=_color(i), lw=1.0)
                ax_o.set_ylim(1e-17, 10.0)
            for ax in axes[1:, col]:
                ax.grid(alpha=0.3)
                ax.set_xlim(0, kk * dt)
            for ax in axes[1:-1, col]:
                ax.tick_params(labelbottom=False)
            first = f"first {ky} steps" if res.scenario.dt is None else f"first {ky * dt:g} s"
            axes[0, col].set_xlabel(f"{tlabel} ({first})", labelpad=1)
            axes[-1, col].set_xlabel(tlabel)
        names = " and ".join(str(i) for i in shown)
        axes[0, 0].set_ylabel(f"outputs $y_i(k)$, agent{'s' if len(shown) > 1 else ''} {names}")
        axes[1, 0].set_ylabel("regulated outputs $e_i(k)$")
        axes[2, 0].set_ylabel("inputs $u_i(k)$")
        if observer_row:
            axes[3, 0].set_ylabel("observer error $|x_i - \\hat{x}_i|$")
        order = [f"agent {i}" for i in range(1, N + 1) if f"agent {i}" in handles]
        order += [key for key in handles if key not in order]
        fig.legend(
            [handles[key] for key in order],
            order,
            loc="outside lower center",
            ncols=len(order),
            frameon=False,
        )
        if suptitle:
            fig.suptitle(suptitle, fontsize=12)
    return fig


def _edge_error(res: Any, i: int, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``k``, ``|Xi_{i,r}(k) - xi_i(k + tau_{i,r})|`` and the tolerance, ``k <= K - tau``."""
    tau = int(res.scenario.delays()[(i, r)])
    K = int(res.steps)
    P = np.asarray(res.predictions[(i, r)], float)[: K + 1 - tau]
    target = np.asarray(res.xi, float)[tau:, i - 1]
    err = np.linalg.norm(P - target, axis=1)
    tol = 1e-9 * (1.0 + np.linalg.norm(target, axis=1))
    return np.arange(K + 1 - tau), err, tol


def prediction_error_figure(result: Any, k_max: int | None = 80) -> Figure:
    """Prediction errors ``|Xi_{i,r}(k) - xi_i(k + tau_{i,r})|`` per agent edge, log scale.

    Each panel marks ``T_i`` of the sender (Lemma 1: exact from then on) and the measured
    ``prediction_exact_from``; the grey dotted line is the tolerance
    ``1e-9 (1 + |xi_i(k + tau)|)`` of the exactness report. Exact zeros are drawn at
    ``LOG_FLOOR``.

    Parameters
    ----------
    result : SimulationResult
        A run of the ``exact`` method (with recorded predictions).
    k_max : int, optional
        Last step shown.

    Returns
    -------
    Figure
    """
    import matplotlib as mpl

    edges = sorted(result.predictions)
    if not edges:
        raise ValueError("result: no recorded predictions (run the 'exact' method)")
    exact_from = result.exactness()
    T = result.analysis.T
    delays = result.scenario.delays()
    n = len(edges)
    ncols = min(3, n)
    nrows = -(-n // ncols)
    with mpl.rc_context(RC):
        fig = new_figure((4.2 * ncols, 3.0 * nrows + 0.6))
        axes = np.atleast_1d(fig.subplots(nrows, ncols, sharey=True, squeeze=False)).ravel()
        for ax, (i, r) in zip(axes, edges, strict=False):
            k, err, tol = _edge_error(result, i, r)
            dt, _ = _scale(result)
            kk = len(k) - 1 if k_max is None else min(int(k_max), len(k) - 1)
            k = k * dt
            sl = slice(0, kk + 1)
            ax.semilogy(
                k[sl],
                np.maximum(err[sl], LOG_FLOOR),
                color=_color(i),
                lw=1.2,
                marker=".",
                ms=3,
                label="prediction error",
            )
            ax.semilogy(k[sl], tol[sl], color="0.45", ls=":", lw=1.0, label="tolerance")
            ax.axvline(T[i] * dt, color="crimson", ls="--", lw=1.2, label=f"$T_{{{i}}}$ (Lemma 1)")
            k0 = exact_from.get((i, r))
            if k0 is not None:
                # a marker at the bottom edge, so it stays visible when k0 == T_i
                ax.plot(
                    [k0 * dt],
                    [0.0],
                    marker="^",
                    ms=9,
                    color="black",
                    ls="none",
                    transform=ax.get_xaxis_transform(),
                    clip_on=False,
                    label="measured exact from",
                )
            ax.set_title(
                f"edge {i}$\\to${r} ($\\tau_{{{i},{r}}}={delays[(i, r)]}$): "
                f"$T_{{{i}}}={T[i]}$, exact from {k0}"
            )
            ax.set_xlim(0, kk * dt)
            ax.set_ylim(LOG_FLOOR / 3, 1e2)
            ax.grid(alpha=0.3, which="major")
            ax.set_xlabel(
                "send time $k$" if result.scenario.dt is None else "send time $k\\,\\Delta t$ (s)"
            )
        for ax in axes[n:]:
            ax.set_visible(False)
        for row in range(nrows):
            axes[row * ncols].set_ylabel("$|\\Xi_{i,r}(k) - \\xi_i(k+\\tau_{i,r})|$")
        h, lab = axes[0].get_legend_handles_labels()
        lab = [
            "prediction error",
            "tolerance $10^{-9}(1+|\\xi_i|)$",
            "$T_i$ of the sender (Lemma 1)",
            "measured prediction_exact_from (marker)",
        ][: len(lab)]
        fig.legend(h, lab, loc="outside lower center", ncols=len(h), frameon=False)
        fig.suptitle(
            "Exactness of the outflow predictions (exact method): error per agent edge, log scale",
            fontsize=12,
        )
    return fig


def observer_error_figure(
    results: Sequence[Any], titles: Sequence[str], k_max: int | None = 150
) -> Figure:
    """Distributed observer errors ``|xi_i(k) - v(k)|`` per method, log scale, shared y.

    Parameters
    ----------
    results : sequence of SimulationResult
        One per panel.
    titles : sequence of str
        Panel titles.
    k_max : int, optional
        Last step shown.

    Returns
    -------
    Figure
    """
    import matplotlib as mpl

    N = results[0].scenario.N
    with mpl.rc_context(RC):
        fig = new_figure((14.0, 3.9))
        axes = fig.subplots(1, len(results), sharey=True, squeeze=False)[0]
        handles: list[Line2D] = []
        for ax, res, title in zip(axes, results, titles, strict=True):
            kk = _krange(res.steps, k_max)
            dt, tlabel = _scale(res)
            k = np.arange(kk + 1) * dt
            err = np.linalg.norm(
                np.asarray(res.xi, float)[: kk + 1] - np.asarray(res.v, float)[: kk + 1, None, :],
                axis=2,
            )
            handles = []
            for i in range(1, N + 1):
                handles.append(
                    ax.semilogy(k, np.maximum(err[:, i - 1], LOG_FLOOR), color=_color(i), lw=1.0)[0]
                )
            ax.set_title(title)
            ax.set_xlim(0, kk * dt)
            ax.set_ylim(LOG_FLOOR / 3, 1e2)
            ax.grid(alpha=0.3)
            ax.set_xlabel(tlabel)
        axes[0].set_ylabel("observer error $|\\xi_i(k) - v(k)|$")
        fig.legend(
            handles,
            [f"agent {i}" for i in range(1, N + 1)],
            loc="outside lower center",
            ncols=N,
            frameon=False,
        )
        fig.suptitle("Distributed observer errors per method (log scale)", fontsize=12)
    return fig
