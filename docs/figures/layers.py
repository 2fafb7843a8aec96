"""Draw docs/figures/layers.svg: predsync's layers, from its import graph.

    .venv/bin/python docs/figures/layers.py            # (re)write docs/figures/layers.svg
    .venv/bin/python docs/figures/layers.py --check    # exit 1 if the figure is not current

The layers are those of the import contract in pyproject.toml (``[tool.importlinter]``, the
contract ``layers``), top to bottom; the packages of a layer stand side by side. Each box
names its modules; an arrow from one package to another means some module of the first
imports some module of the second (at module level or inside a function; ``TYPE_CHECKING``
blocks aside), the wider the more module pairs. The graph is grimp's (the library
import-linter checks the contract with). The SVG carries what it shows -- the layers, the
modules of every package and which package imports which -- in its ``<metadata>``, so that
``--check`` (and tests/test_layers.py) can tell whether it is current without comparing
pictures; a new module or a new dependency between packages makes it stale, an edit inside
a module does not.
"""

from __future__ import annotations

import json
import re
import sys
import tomllib
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SVG = Path(__file__).with_suffix(".svg")
PKG = ROOT / "src" / "predsync"


def layers() -> list[list[str]]:
    """The layers of the contract, top first: ``[["cli"], ["paper", "bench"], ...]``."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in cfg["contracts"] if c["id"] == "layers"]
    return [[p.strip() for p in re.split(r"[|:]", layer)] for layer in contract["layers"]]


def summary() -> dict:
    """What the figure shows: the layers, per package its modules (and their lines), and the
    imports between packages (the number of module pairs)."""
    import grimp

    graph = grimp.build_graph("predsync", exclude_type_checking_imports=True)
    packages = [p for layer in layers() for p in layer]
    modules: dict[str, dict[str, int]] = {}
    for p in packages:
        files = sorted((PKG / p).rglob("*.py"))
        modules[p] = {
            str(f.relative_to(PKG / p).with_suffix("")).replace("/", "."): len(
                f.read_text().splitlines()
            )
            for f in files
        }
    edges: Counter[tuple[str, str]] = Counter()
    for importer in graph.modules:
        a = importer.split(".")
        if len(a) < 2 or a[1] not in modules:
            continue
        for imported in graph.find_modules_directly_imported_by(importer):
            b = imported.split(".")
            if len(b) >= 2 and b[1] in modules and b[1] != a[1]:
                edges[(a[1], b[1])] += 1
    return {
        "layers": layers(),
        "modules": modules,
        "imports": {f"{a} -> {b}": n for (a, b), n in sorted(edges.items())},
    }


def draw(data: dict) -> str:
    """The SVG text of the figure of ``data`` (:func:`summary`)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    plt.rcParams["svg.fonttype"] = "none"  # text stays text: searchable, small
    plt.rcParams["svg.hashsalt"] = "predsync-layers"
    import textwrap

    rows = data["layers"]
    width, gap, chars_per_unit = 16.0, 0.7, 8.6
    wrapped: dict[str, list[str]] = {}
    row_heights = []
    for row in rows:
        w = (width - 0.6 - 0.4 * (len(row) - 1)) / len(row)
        for pkg in row:
            names = [m for m in data["modules"][pkg] if not m.endswith("__init__")]
            wrapped[pkg] = textwrap.wrap(", ".join(names), int((w - 0.25) * chars_per_unit))
        row_heights.append(0.95 + 0.2 * max(len(wrapped[p]) for p in row))
    height = sum(row_heights) + gap * (len(rows) - 1) + 0.9
    fig, ax = plt.subplots(figsize=(width * 0.62, height * 0.62))
    ax.set_xlim(0, width)
    ax.set_ylim(0, height)
    ax.axis("off")
    boxes: dict[str, tuple[float, float, float, float]] = {}
    palette = ["#e8eef7", "#eaf4ea", "#f7efe3", "#f3e8f3", "#e9f3f5", "#f5f5e6"]
    top = height - 0.3
    for r, row in enumerate(rows):
        row_h = row_heights[r]
        y = top - row_h
        top = y - gap
        n = len(row)
        w = (width - 0.6 - 0.4 * (n - 1)) / n
        for c, pkg in enumerate(row):
            x = 0.3 + c * (w + 0.4)
            boxes[pkg] = (x, y, w, row_h)
            mods = data["modules"][pkg]
            ax.add_patch(
                FancyBboxPatch(
                    (x, y), w, row_h, boxstyle="round,pad=0.02,rounding_size=0.12",
                    fc=palette[r % len(palette)], ec="#555555", lw=0.9, zorder=2,
                )
            )  # fmt: skip
            ax.text(x + 0.12, y + row_h - 0.27, f"predsync.{pkg}", fontsize=9.5,
                    fontweight="bold", va="center", zorder=3)  # fmt: skip
            ax.text(x + 0.12, y + row_h - 0.55, f"{len(mods)} modules", fontsize=7,
                    va="center", color="#555555", zorder=3)  # fmt: skip
            ax.text(x + 0.12, y + row_h - 0.78, "\n".join(wrapped[pkg]), fontsize=6.6,
                    va="top", family="monospace", color="#222222", linespacing=1.3, zorder=3)  # fmt: skip
    # arrows: endpoints spread along the bottom of the importer and the top of the imported
    pairs = [tuple(k.split(" -> ")) for k in data["imports"]]
    order = {p: i for i, p in enumerate(p for row in rows for p in row)}
    outs: dict[str, list[str]] = {}
    ins: dict[str, list[str]] = {}
    for a, b in pairs:
        outs.setdefault(a, []).append(b)
        ins.setdefault(b, []).append(a)

    def spot(pkg: str, others: list[str], other: str, bottom: bool) -> tuple[float, float]:
        x, y, w, h = boxes[pkg]
        ranked = sorted(others, key=lambda o: (boxes[o][0], order[o]))
        frac = (ranked.index(other) + 1) / (len(ranked) + 1)
        return (x + 0.08 * w + 0.84 * w * frac, y if bottom else y + h)

    for key, count in data["imports"].items():
        a, b = key.split(" -> ")
        ax.add_patch(
            FancyArrowPatch(
                spot(a, outs[a], b, True), spot(b, ins[b], a, False), arrowstyle="-|>",
                mutation_scale=7, lw=0.4 + 0.07 * min(count, 12), color="#7a7a7a", alpha=0.6,
                zorder=0,
            )
        )  # fmt: skip
    ax.text(0.3, 0.25, "arrows: imports between packages (module pairs); every arrow points "
            "down a layer or more (checked by import-linter in make lint)", fontsize=7.5,
            color="#444444")  # fmt: skip
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    svg = buf.getvalue()
    meta = json.dumps(shown(data), sort_keys=True)
    return svg.replace("<metadata>", f"<metadata>\n<predsync-layers>{meta}</predsync-layers>", 1)


def shown(data: dict) -> dict:
    """The part of :func:`summary` that the figure states (and ``--check`` compares): the
    layers, the module names, the package pairs that import."""
    return {
        "layers": data["layers"],
        "modules": {p: sorted(m) for p, m in data["modules"].items()},
        "imports": sorted(data["imports"]),
    }


def embedded(svg_text: str) -> dict | None:
    """The numbers an SVG of :func:`draw` was drawn from (``None`` if it has none)."""
    m = re.search(r"<predsync-layers>(.*?)</predsync-layers>", svg_text, re.S)
    return None if m is None else json.loads(m.group(1))


def main(argv: list[str]) -> int:
    data = summary()
    if "--check" in argv:
        current = SVG.exists() and embedded(SVG.read_text()) == json.loads(
            json.dumps(shown(data), sort_keys=True)
        )
        if not current:
            print(f"{SVG.relative_to(ROOT)} is not current: run {Path(__file__).relative_to(ROOT)}")
            return 1
        return 0
    SVG.write_text(draw(data))
    print(f"wrote {SVG.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
