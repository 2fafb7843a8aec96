"""Draw docs/figures/result-plot.png: ``SimulationResult.plot()`` of the transmission-zero
fixture (docs/results.md#plots, docs/time.md#well-posedness).

    .venv/bin/python docs/figures/result_plot.py

The run settles at the samples (the dots of the middle panel fall below the dotted
tolerance) while ``|e(t)|`` between them (the line) stays near 1.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import predsync

ROOT = Path(__file__).resolve().parents[2]
PNG = Path(__file__).with_name("result-plot.png")


def main() -> None:
    sc = predsync.load_scenario(ROOT / "scenarios" / "transmission_zero.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", predsync.IllPosedWarning)  # the figure shows why
        res = predsync.simulate(sc, intersample=20)
    fig = res.plot()
    fig.savefig(PNG, dpi=90)
    print(f"wrote {PNG.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
