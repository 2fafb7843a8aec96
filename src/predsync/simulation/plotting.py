"""Quick figures of a run and of its Dataset: :func:`plot_result` (``SimulationResult.plot()``)
and :func:`plot_dataset`.

Both return a :class:`matplotlib.figure.Figure` on the Agg canvas (nothing touches pyplot's
global state; a notebook shows the figure it is given back, ``fig.savefig(path)`` writes it).
The time axis is in seconds when the scenario has ``dt`` (``t = k dt``), in steps otherwise;
agent ``i`` keeps the colour ``C{(i - 1) mod 10}``. The paper's figures are in
:mod:`predsync.report.figures`; these are for looking at one's own runs (docs/results.md).

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.simulation.simulate import simulate
>>> fig = simulate(paper_example(steps=80)).plot()
>>> [ax.get_ylabel() for ax in fig.axes]
['output y_i', '|e_i|', '|xi_i - v|']
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["plot_result", "plot_dataset"]

#: errors that are exactly zero are drawn at this floor on log axes
LOG_FLOOR = 1e-17


def _figure(rows: int, width: float = 7.5, height: float = 2.4) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * rows), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def _label(result: Any, i: int) -> str:
    name = result.scenario.agents[i - 1].name
    return f"agent {i}" if name is None else f"{name}"


def _agents(result: Any, agents: Sequence[int] | None) -> list[int]:
    N = result.scenario.N
    if agents is None:
        return list(range(1, min(N, 10) + 1))
    return [int(i) for i in agents]


def plot_result(result: Any, agents: Sequence[int] | None = None, k_max: int | None = None) -> Any:
    """A run at a glance: the outputs ``y_i`` with their references ``-F_i v`` (dashed),
    ``|e_i|`` on a log axis (with ``e_i(t)`` between the samples when the run has them,
    ``simulate(..., intersample=M)``) and, when the observers were recorded,
    ``|xi_i - v|``.

    Parameters
    ----------
    result : SimulationResult
    agents : sequence of int, optional
        Agent numbers ``1..N`` to draw (default: the first ten).
    k_max : int, optional
        The last step drawn (default ``K``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from predsync.scenario.timebase import time_label

    sc = result.scenario
    dt = 1.0 if sc.dt is None else float(sc.dt)
    K = result.steps if k_max is None else min(int(k_max), result.steps)
    t = np.arange(K + 1) * dt
    show = _agents(result, agents)
    rows = 3 if result.xi is not None else 2
    fig, axes = _figure(rows)
    ref = result.reference
    fine = result.intersample
    for i in show:
        c = f"C{(i - 1) % 10}"
        axes[0].plot(t, result.y[: K + 1, i - 1, 0], color=c, lw=1.2, label=_label(result, i))
        axes[0].plot(t, ref[: K + 1, i - 1, 0], color=c, lw=0.9, ls="--")
        ae = np.maximum(result.abs_e[: K + 1, i - 1], LOG_FLOOR)
        if fine is not None and fine.continuous[i - 1]:
            tf = fine.time
            keep = tf <= K * dt + 1e-12
            aef = np.maximum(np.linalg.norm(fine.e[keep, i - 1], axis=1), LOG_FLOOR)
            axes[1].semilogy(tf[keep], aef, color=c, lw=0.8, alpha=0.8)
            axes[1].semilogy(t, ae, color=c, lw=0, marker=".", ms=2.5)
        else:
            axes[1].semilogy(t, ae, color=c, lw=1.2)
        if result.xi is not None:
            oe = np.maximum(result.observer_error[: K + 1, i - 1], LOG_FLOOR)
            axes[2].semilogy(t, oe, color=c, lw=1.2)
    axes[0].set_ylabel("output y_i")
    axes[1].set_ylabel("|e_i|")
    if result.xi is not None:
        axes[2].set_ylabel("|xi_i - v|")
    tol = result.metrics()["settle_tol"]
    axes[1].axhline(tol, color="0.5", lw=0.8, ls=":")
    axes[0].legend(loc="best", ncol=min(5, len(show)), fontsize=8)
    axes[-1].set_xlabel(time_label(sc.dt))
    between = "; |e|: line between the samples, dots at them" if fine is not None else ""
    fig.suptitle(
        f"{sc.name}: method {result.method}, {result.controller} feedback\n"
        f"dashed: the reference -F_i v; dotted: the settling tolerance{between}",
        fontsize=9,
    )
    return fig


def plot_dataset(
    ds: Any, var: str = "abs_e", agents: Sequence[Any] | None = None, log: bool | None = None
) -> Any:
    """One variable of a run's Dataset (``to_dataset()``) or of a comparison
    (``predsync.compare``) over time, one line per agent (and one panel per observer).

    Parameters
    ----------
    ds : xarray.Dataset
    var : str
        A variable with the dimension ``k`` (``abs_e``, ``e``, ``y``, ``reference``,
        ``observer_error``, ``x``, ``u``, ...); the first entry of its other dimensions
        (``output``, ``state``, ...) is drawn.
    agents : sequence, optional
        Values of the ``agent`` coordinate (labels or numbers; default: the first ten).
    log : bool, optional
        A log axis (default: for ``abs_e``, ``observer_error``, ``prediction_error``).

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.comparison import compare
    >>> fig = plot_dataset(compare(paper_example(steps=60), observers=["exact", "propagated"]))
    >>> [ax.get_title() for ax in fig.axes]
    ['exact', 'propagated']
    """
    from predsync.core.errors import PredsyncError

    if var not in ds.variables or "k" not in ds[var].dims:
        have = sorted(v for v in ds.data_vars if "k" in ds[v].dims)
        raise PredsyncError(f"var: expected a variable over k ({', '.join(have)}), got {var!r}")
    da = ds[var]
    log = var in ("abs_e", "observer_error", "prediction_error") if log is None else log
    panels = list(da["observer"].values) if "observer" in da.dims else [None]
    fig, axes = _figure(len(panels))
    t = ds["time"].values
    units = ds["time"].attrs.get("units", "1")
    for ax, obs in zip(axes, panels, strict=True):
        part = da if obs is None else da.sel(observer=obs)
        for dim in [d for d in part.dims if d not in ("k", "agent")]:
            part = part.isel({dim: 0})
        if "agent" in part.dims:
            names = list(part["agent"].values)
            pick = names[:10] if agents is None else list(agents)
            for a in pick:
                n = names.index(a)
                y = np.asarray(part.isel(agent=n).values, dtype=float)
                y = np.maximum(np.abs(y), LOG_FLOOR) if log else y
                ax.plot(t, y, color=f"C{n % 10}", lw=1.2, label=str(a))
        else:
            y = np.asarray(part.values, dtype=float)
            ax.plot(t, np.maximum(np.abs(y), LOG_FLOOR) if log else y, lw=1.2)
        if log:
            ax.set_yscale("log")
        ax.set_ylabel(var)
        if obs is not None:
            ax.set_title(str(obs), fontsize=9)
    if "agent" in da.dims:
        axes[0].legend(loc="best", ncol=5, fontsize=8)
    axes[-1].set_xlabel("t = k dt (s)" if units == "s" else "k")
    return fig
