"""``predsync live --report``: ``DIR/index.html`` with the realized network of a live run.

The page is the report template ``live.html.j2`` (:mod:`predsync.report.html`: the same
base, CSS and macros as every report page), with three figures (PNG, beside the page) and
the certificate table:

* ``live_delays.png`` -- per edge, the distribution of the wall-clock message latency
  (log-spaced bins), titled with the realized delay in steps;
* ``live_replay.png`` -- ``|e_i(k)|`` live and replayed, and ``|live - replay|``;
* ``live_misses.png`` -- deadline misses per edge over ``k``, and how late each process
  began its steps.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

__all__ = ["write_report", "delay_figure", "replay_figure", "misses_figure", "realized_text", "ms"]


def ms(seconds: float) -> str:
    """A duration in seconds as milliseconds, 3 significant digits: ``0.464 ms``."""
    return f"{seconds * 1e3:.3g} ms"


def _delay_counts(d) -> str:
    """The realized delays of an edge in steps, short enough for a panel's title:
    ``delay 4 x93, 5 x98 steps`` (up to three), else ``delay 4..21 steps, 5 for 98 of 271``.

    >>> _delay_counts(np.array([4, 5, 5, -1, 9, 6]))
    'delay 4..9 steps, 5 for 2 of 5'
    """
    counts = Counter(int(x) for x in d[d >= 0])
    if not counts:
        return "no message arrived"
    if len(counts) <= 3:
        return "delay " + ", ".join(f"{v} x{c}" for v, c in sorted(counts.items())) + " steps"
    mode = max(sorted(counts), key=lambda v: counts[v])
    total = sum(counts.values())
    return f"delay {min(counts)}..{max(counts)} steps, {mode} for {counts[mode]} of {total}"


def delay_figure(live):
    """Per edge: histogram of the wall-clock latency, titled with the delay in steps."""
    from predsync.report.figures import new_figure

    E = len(live.edges)
    cols = min(E, 4)
    rows = (E + cols - 1) // cols
    fig = new_figure((3.0 * cols, 2.3 * rows))
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    lat_all = live.arrival_latency[np.isfinite(live.arrival_latency)] * 1e3
    lo = max(lat_all.min() if lat_all.size else 0.01, 1e-3)
    hi = max(lat_all.max() if lat_all.size else 1.0, lo * 10)
    bins = np.geomspace(lo, hi, 40)
    for e, (j, i) in enumerate(live.edges):
        ax = axes[e // cols][e % cols]
        lat = live.arrival_latency[e][np.isfinite(live.arrival_latency[e])] * 1e3
        ax.hist(lat, bins=bins, color="#3366aa")
        ax.set_xscale("log")
        d = live.message_delay[e]
        ax.set_title(f"edge {j}->{i}\n{_delay_counts(d)}", fontsize=8)
        ax.set_xlabel("latency (ms)")
        if e % cols == 0:
            ax.set_ylabel("messages")
    for e in range(E, rows * cols):
        axes[e // cols][e % cols].set_visible(False)
    return fig


def replay_figure(live, replayed):
    """``|e_i(k)|`` live (solid) and replayed (dashed), and ``|live - replay|``."""
    from predsync.report.figures import AGENT_COLORS, new_figure

    fig = new_figure((10, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    from predsync.scenario.timebase import time_label

    k = live.result.time  # t = k dt in seconds when the scenario has dt, else k
    a, b = live.result.abs_e, replayed.result.abs_e
    for n in range(a.shape[1]):
        ax1.plot(k, a[:, n], color=AGENT_COLORS[n % len(AGENT_COLORS)], label=f"agent {n + 1}")
        ax1.plot(k, b[:, n], color="k", ls=":", lw=1)
    ax1.set_yscale("log")
    ax1.set_xlabel(time_label(live.result.scenario.dt, math_text=False))
    ax1.set_title("|e_i(k)|: live (colour), replay (dotted)")
    ax1.legend(loc="upper right", ncol=2, fontsize=7)
    diff = np.abs(live.result.xi - replayed.result.xi).reshape(k.size, -1)
    d = np.fmax.reduce(diff, axis=1)  # over the agents that ran (nan rows: a dead process)
    top = float(np.nanmax(d)) if np.isfinite(d).any() else 0.0
    ax2.plot(k, d, color="#aa3333")
    ax2.set_xlabel(time_label(live.result.scenario.dt, math_text=False))
    ax2.set_title(f"max_i |xi_i live - replay| where both ran (max {top:.3g})")
    ax2.set_ylim(bottom=min(-1e-16, -0.1 * top), top=max(1e-15, 1.2 * top))
    return fig


def misses_figure(live):
    """Deadline misses per edge over ``k`` and step lateness per process."""
    from predsync.report.figures import AGENT_COLORS, new_figure

    fig = new_figure((10, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    for e, _ in enumerate(live.edges):
        kk = np.nonzero(live.deadline_miss[e])[0]
        ax1.plot(kk, np.full(kk.size, e), "|", color="#aa3333", ms=10)
    ax1.set_yticks(range(len(live.edges)), [f"{j}->{i}" for j, i in live.edges])
    ax1.set_xlim(0, live.result.steps)
    ax1.set_xlabel("k")
    ax1.set_title(f"deadline misses ({int(live.deadline_miss.sum())})")
    k = np.arange(live.result.steps + 1)
    for n in range(live.step_lateness.shape[0]):
        label = "exosystem" if n == 0 else f"agent {n}"
        color = "k" if n == 0 else AGENT_COLORS[(n - 1) % len(AGENT_COLORS)]
        ax2.plot(k, live.step_lateness[n] * 1e3, color=color, lw=0.8, label=label)
    ax2.axhline(live.attrs["live_period_s"] * 1e3, color="#999", ls="--", lw=0.8)
    ax2.set_xlabel("k")
    ax2.set_ylabel("ms")
    ax2.set_title("step start minus deadline (dashed: one period)")
    ax2.legend(loc="upper right", ncol=2, fontsize=7)
    return fig


def realized_text(row: dict) -> str | None:
    """``5``, ``4..7``, ``4..7, 12 lost`` (``None``: nothing arrived, nothing lost): the
    realized delays of a row of :meth:`predsync.live.merge.LiveResult.certificate`.

    >>> realized_text({"delay_min": 4, "delay_max": 7, "not_arrived": 12})
    '4..7, 12 lost'
    """
    lo, hi, lost = row["delay_min"], row["delay_max"], row["not_arrived"]
    text = None if lo is None else (f"{lo}" if lo == hi else f"{lo}..{hi}")
    return f"{text or '-'}, {lost} lost" if lost else text


def write_report(session, out: str | Path) -> Path:
    """Write ``out/index.html`` (template ``live.html.j2``) and its figures; return the page."""
    from predsync.report.figures import save_figure
    from predsync.report.html import write_page

    out = Path(out)
    live, replayed = session.live, session.replayed
    save_figure(delay_figure(live), out / "live_delays.png")
    save_figure(replay_figure(live, replayed), out / "live_replay.png")
    save_figure(misses_figure(live), out / "live_misses.png")
    rows = []
    for r in live.certificate():
        r["realized"] = realized_text(r)
        k0 = r["prediction_exact_from"]
        r["exact"] = None if r["edge"].startswith("0->") else ("never" if k0 is None else k0)
        rows.append(r)
    columns = [
        ("edge", "edge"),
        ("tau", "\u03c4"),
        ("realized", "realized delay"),
        ("deadline_misses", "deadline misses"),
        ("fill_steps", "fills"),
        ("max_age", "max age"),
        ("exact", "exact from"),
        ("T", "T_j"),
    ]
    lat = live.arrival_latency[np.isfinite(live.arrival_latency)]
    ct = live.compute_time[np.isfinite(live.compute_time)]
    a = live.attrs
    res = live.result
    same = (
        "the same message was used on every edge at every step"
        if session.usage_mismatches == 0
        else f"{session.usage_mismatches} (edge, step) entries used another message"
    )
    late = int(np.sum(live.step_lateness >= a["live_period_s"]))
    crashes = "; ".join(
        [c["text"] for c in session.crashes]
        or ([c.describe() for c in session.outcome.crashes] if session.outcome else [])
    )
    headline = [
        f"{session.processes} processes over Cyclone DDS ({a['live_network']}, domain "
        f"{session.domain}), period {a['live_period_s'] * 1e3:g} ms, K = {res.steps}",
        f"deadline misses {int(live.deadline_miss.sum())}, replay max |live - replay| = "
        f"{session.replay_difference:.3g}, {same}",
    ]
    if session.options.get("emulate"):
        headline.append(
            "emulated channel: every receiver held or dropped each message as the scenario's "
            f"channel drew it; {a.get('live_emulated', '')}; deadline misses the channel does "
            f"not explain: {session.real_misses}"
        )
    if crashes:
        headline.append(f"fault: {crashes}")
    return write_page(
        out / "index.html",
        "live.html.j2",
        f"Live run: {res.scenario.name}",
        site_root=out,
        nav_label="Live run",
        headline=headline,
        certificate={"columns": columns, "rows": rows},
        latency=(
            f"Message latency p50 {ms(np.quantile(lat, 0.5))}, p99 {ms(np.quantile(lat, 0.99))}"
            f", max {ms(lat.max())} over {lat.size} messages."
            if lat.size
            else "No message arrived."
        ),
        replay=(
            "The run replayed in one process from its recorded message_delay: max |live - "
            f"replay| = {session.replay_difference:.3g} over v, xi, x, u; {same}."
        ),
        misses=(
            f"{int(live.deadline_miss.sum())} deadline misses; {late} steps began a whole "
            f"period late; step time p50 {ms(np.median(ct))}, max {ms(ct.max())}."
            + (f" Fault: {crashes}." if crashes else "")
        ),
        run=[
            ("scenario", res.scenario.name),
            ("method", res.method),
            ("controller", res.controller),
            ("receive", a["live_receive"]),
            ("period", f"{a['live_period_s'] * 1e3:g} ms"),
            ("steps K", str(res.steps)),
            ("processes", str(session.processes)),
            ("transport", a["live_transport"]),
            ("network", a["live_network"]),
            ("domain", str(session.domain)),
            ("scheduling", a.get("live_scheduling", "normal")),
            ("status", getattr(session, "status", "completed")),
            ("discovery", f"{a.get('live_discovery_s', float('nan')):.2g} s"),
        ],
        files=["live.nc", "live.csv", "logs/"],
    )
