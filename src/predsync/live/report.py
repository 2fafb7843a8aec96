"""``predsync live --report``: ``DIR/index.html`` with the realized network of a live run.

Three figures (PNG, beside the page) and the certificate table:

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

from predsync.fileio import write_atomic

__all__ = ["write_report", "delay_figure", "replay_figure", "misses_figure"]

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>predsync live: {{ name }}</title>
<style>
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; margin: 1em 0; }
td, th { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f3f3; } td:first-child { text-align: left; }
img { max-width: 100%; } .note { color: #555; }
</style></head><body>
<h1>Live run: {{ name }}</h1>
<p>{{ processes }} processes (the exosystem and {{ processes - 1 }} agents) over Cyclone DDS
({{ network }}, domain {{ domain }}), period {{ period_ms }} ms, K = {{ steps }},
method {{ method }}, {{ controller }} feedback, receive policy {{ receive }}.</p>
<h2>Certificate</h2>
<p class="note">Delays in steps. A message is held until its stamp plus &tau;; what the network
adds beyond &tau; is jitter, and a message not there when its step begins is a deadline miss
(the receiver then reads the freshest older message by age and fills by S). Lemma 1:
<i>exact from</i> &le; T<sub>j</sub> on every agent edge without fills.</p>
<table><tr><th>edge</th><th>&tau;</th><th>realized delay</th><th>deadline misses</th>
<th>fills</th><th>max age</th><th>exact from</th><th>T<sub>j</sub></th></tr>
{% for r in rows %}<tr><td>{{ r.edge }}</td><td>{{ r.tau }}</td><td>{{ r.realized }}</td>
<td>{{ r.deadline_misses }}</td><td>{{ r.fill_steps }}</td><td>{{ r.max_age }}</td>
<td>{{ r.exact }}</td><td>{{ r.T }}</td></tr>
{% endfor %}</table>
<h2>Realized delays</h2>
<p>Message latency p50 {{ p50 }}, p99 {{ p99 }}, max {{ pmax }} over {{ nmsg }} messages.</p>
<img src="live_delays.png" alt="latency histogram per edge">
<h2>Live against replay</h2>
<p>The run replayed in one process from its recorded <code>message_delay</code>:
max |live &minus; replay| = {{ diff }} over v, &xi;, x, u; {{ same }}.</p>
<img src="live_replay.png" alt="live and replayed regulated outputs">
<h2>Deadline misses and timing</h2>
<p>{{ misses }} deadline misses; {{ late }} steps began a whole period late;
step time p50 {{ ct50 }}, max {{ ctmax }}.{% if crashes %} Faults: {{ crashes }}.{% endif %}</p>
<img src="live_misses.png" alt="deadline misses and step lateness">
<p class="note">Result file: <code>live.nc</code> (open with xarray); logs: <code>logs/</code>.</p>
</body></html>
"""


def _ms(s: float) -> str:
    return f"{s * 1e3:.3g} ms"


def delay_figure(live):
    """Per edge: histogram of the wall-clock latency, titled with the delay in steps."""
    from predsync.report.figures import _new_figure

    E = len(live.edges)
    cols = min(E, 4)
    rows = (E + cols - 1) // cols
    fig = _new_figure((3.0 * cols, 2.3 * rows))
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
        counts = Counter(int(x) for x in d[d >= 0])
        steps = ", ".join(f"{v} x{c}" for v, c in sorted(counts.items()))
        ax.set_title(f"edge {j}->{i}: delay in steps {steps}", fontsize=8)
        ax.set_xlabel("latency (ms)")
    for e in range(E, rows * cols):
        axes[e // cols][e % cols].set_visible(False)
    return fig


def replay_figure(live, replayed):
    """``|e_i(k)|`` live (solid) and replayed (dashed), and ``|live - replay|``."""
    from predsync.report.figures import _color, _new_figure

    fig = _new_figure((10, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    k = np.arange(live.result.steps + 1)
    a, b = live.result.abs_e, replayed.result.abs_e
    for n in range(a.shape[1]):
        ax1.plot(k, a[:, n], color=_color(n + 1), label=f"agent {n + 1}")
        ax1.plot(k, b[:, n], color="k", ls=":", lw=1)
    ax1.set_yscale("log")
    ax1.set_xlabel("k")
    ax1.set_title("|e_i(k)|: live (colour), replay (dotted)")
    ax1.legend(loc="upper right", ncol=2, fontsize=7)
    d = np.abs(live.result.xi - replayed.result.xi).max(axis=(1, 2))
    ax2.plot(k, d, color="#aa3333")
    ax2.set_xlabel("k")
    ax2.set_title(f"max_i |xi_i live - replay|  (max {np.nanmax(d):.3g})")
    ax2.set_ylim(bottom=min(-1e-16, -0.1 * np.nanmax(d)), top=max(1e-15, 1.2 * np.nanmax(d)))
    return fig


def misses_figure(live):
    """Deadline misses per edge over ``k`` and step lateness per process."""
    from predsync.report.figures import _color, _new_figure

    fig = _new_figure((10, 3.6))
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
        color = "k" if n == 0 else _color(n)
        ax2.plot(k, live.step_lateness[n] * 1e3, color=color, lw=0.8, label=label)
    ax2.axhline(live.attrs["live_period_s"] * 1e3, color="#999", ls="--", lw=0.8)
    ax2.set_xlabel("k")
    ax2.set_ylabel("ms")
    ax2.set_title("step start minus deadline (dashed: one period)")
    ax2.legend(loc="upper right", ncol=2, fontsize=7)
    return fig


def write_report(session, out: str | Path) -> Path:
    """Write ``out/index.html`` and its three figures; return the page's path."""
    import jinja2

    from predsync.report.figures import save_figure

    out = Path(out)
    live, replayed = session.live, session.replayed
    save_figure(delay_figure(live), out / "live_delays.png")
    save_figure(replay_figure(live, replayed), out / "live_replay.png")
    save_figure(misses_figure(live), out / "live_misses.png")
    rows = []
    for r in live.certificate():
        lo, hi = r["delay_min"], r["delay_max"]
        r["realized"] = "-" if lo is None else (f"{lo}" if lo == hi else f"{lo}..{hi}")
        k0 = r["prediction_exact_from"]
        r["exact"] = "-" if r["edge"].startswith("0->") else ("never" if k0 is None else k0)
        r["max_age"] = "-" if r["max_age"] is None else r["max_age"]
        rows.append(r)
    lat = live.arrival_latency[np.isfinite(live.arrival_latency)]
    ct = live.compute_time[np.isfinite(live.compute_time)]
    a = live.attrs
    page = jinja2.Environment(autoescape=True).from_string(PAGE)
    text = page.render(
        name=live.result.scenario.name,
        processes=session.processes,
        network=a["live_network"],
        domain=session.domain,
        period_ms=f"{a['live_period_s'] * 1e3:g}",
        steps=live.result.steps,
        method=live.result.method,
        controller=live.result.controller,
        receive=a["live_receive"],
        rows=rows,
        p50=_ms(np.quantile(lat, 0.5)) if lat.size else "-",
        p99=_ms(np.quantile(lat, 0.99)) if lat.size else "-",
        pmax=_ms(lat.max()) if lat.size else "-",
        nmsg=lat.size,
        diff=f"{session.replay_difference:.3g}",
        same=(
            "the same message was used on every edge at every step"
            if session.usage_mismatches == 0
            else f"{session.usage_mismatches} (edge, step) entries used another message"
        ),
        misses=int(live.deadline_miss.sum()),
        late=int(np.sum(live.step_lateness >= a["live_period_s"])),
        ct50=_ms(np.median(ct)) if ct.size else "-",
        ctmax=_ms(ct.max()) if ct.size else "-",
        crashes="; ".join(c.describe() for c in session.outcome.crashes),
    )
    path = out / "index.html"
    write_atomic(path, text)
    return path
