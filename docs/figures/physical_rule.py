"""Draw docs/figures/physical_rule.png: the physical rule of docs/time.md#physical-channels.

The engineer's case, ``delay_s = 0.06``, ``jitter_s = 0.05`` at ``dt = 0.05``, drawn by
predsync itself (``realize``): top, a few messages on a time axis -- sent at a sampling
instant, arriving after their latency, used at the first sampling instant at or after the
arrival; bottom, the latencies of 10,000 messages and the steps they are used after.

Run ``.venv/bin/python docs/figures/physical_rule.py`` (``make docs``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from predsync.scenario.files import loads_scenario
from predsync.simulation.realization import realize

OUT = Path(__file__).resolve().parent / "physical_rule.png"
DT = 0.05
TEXT = f"""
dt = {DT}
steps = 9999
rounding = "ceil"
[exosystem]
S = [[1.0]]
F = [[-1.0]]
v0 = [1.0]
[[agents]]
A = [[0.5]]
B = [[1.0]]
C = [[1.0]]
[[edges]]
from = 0
to = 1
delay_s = 0.06
jitter_s = 0.05
"""


def main() -> Path:
    real = realize(loads_scenario(TEXT))
    lat = real.latency_s[0]
    steps = real.message_delay[0]
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8.0, 5.6), height_ratios=[1.1, 1.0])
    shown = [0, 1, 2, 3, 5]
    for k in range(0, 9):
        ax.axvline(k * DT, color="0.85", lw=1, zorder=0)
    for row, s in enumerate(shown):
        y = len(shown) - row
        t0, arr, used = s * DT, s * DT + lat[s], (s + steps[s]) * DT
        ax.plot([t0, arr], [y, y], color="C0", lw=2)
        ax.plot([arr, used], [y, y], color="C1", lw=2, ls=":")
        ax.plot(t0, y, "o", color="C0")
        ax.plot(arr, y, "|", color="C0", ms=14, mew=2)
        ax.plot(used, y, "s", color="C1")
        ax.annotate(f"L = {lat[s] * 1e3:.0f} ms, used after {steps[s]} steps", (used, y),
                    xytext=(6, -3), textcoords="offset points", fontsize=8)  # fmt: skip
    ax.set_yticks([])
    ax.set_xlim(-0.01, 0.62)
    ax.set_xticks(np.arange(0, 9) * DT)
    ax.set_xticklabels([f"{k}" for k in range(9)])
    ax.set_xlabel("sampling instants k (dt = 50 ms): sent (o), arrived (|), used (square)")
    ax.set_title("delay_s = 0.06, jitter_s = 0.05, dt = 0.05: a message is used at the first "
                 "sampling instant at or after its arrival", fontsize=9)  # fmt: skip
    edges = np.linspace(0.06, 0.11, 26)
    for d, colour in ((2, "C0"), (3, "C1")):
        sel = steps == d
        bx.hist(lat[sel] * 1e3, bins=edges * 1e3, color=colour, alpha=0.8,
                label=f"{d} steps: {sel.mean():.1%} of {steps.size:,} messages")  # fmt: skip
    bx.axvline(2 * DT * 1e3, color="k", lw=1, ls="--")
    bx.text(2 * DT * 1e3 + 0.4, bx.get_ylim()[1] * 0.85, "2 dt = 100 ms", fontsize=8)
    bx.set_xlabel("latency drawn in seconds, uniform on [delay_s, delay_s + jitter_s] (ms)")
    bx.set_ylabel("messages")
    bx.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    return OUT


if __name__ == "__main__":
    print(main())
