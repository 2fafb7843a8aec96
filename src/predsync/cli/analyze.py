"""``predsync analyze SCENARIO [--json] [--strict] [--make-acyclic [--out FILE]]``.

Composes :func:`predsync.report.analysis.analyze` (everything before k = 0: Assumptions 1-3,
Lemma 2, the well-posedness of every agent, the graph numbers of Definition 1, Lemma 1 and
Table 1, the network's guarantee) and prints its report. ``SCENARIO`` is a TOML file, or
``paper-example`` for the built-in Section 6.1 example when no such file exists.
``--make-acyclic`` keeps an acyclic subgraph of a cyclic scenario (every agent still
reachable from node 0), says which edges it dropped and why, writes the new scenario file and
analyzes it; without it a cyclic graph is refused. Nothing is written unless the whole
analysis succeeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from predsync.cli._common import add_strict, output_paths, print_json, with_source, write_atomic
from predsync.core.errors import PredsyncError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from predsync.core.vocabulary import GAIN_CONVENTIONS

    p = sub.add_parser(
        "analyze",
        help="check a scenario and report horizons, T_i, windows, loads, beta, rho and gains",
        description=(
            "Check a scenario (Assumptions 1-3, Lemma 2, well-posedness), design the gains "
            "that are not given, and report the network numbers of Definition 1, Lemma 1 and "
            "Table 1."
        ),
    )
    p.add_argument(
        "scenario", metavar="SCENARIO", help="scenario file (TOML, version 1), or 'paper-example'"
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_strict(p)
    p.add_argument(
        "--gain-convention",
        choices=GAIN_CONVENTIONS,
        default="predsync",
        help="the sign K is printed in: predsync (the paper's u = K x, default) or control "
        "(python-control's u = -K x, as control.dlqr returns it)",
    )
    p.add_argument(
        "--make-acyclic",
        action="store_true",
        help="keep an acyclic subgraph (every agent still reachable from node 0), "
        "write it as a new scenario file and analyze that",
    )
    p.add_argument(
        "--out",
        metavar="FILE",
        help="with --make-acyclic: where to write the new scenario "
        "(default: <stem>.acyclic.toml next to SCENARIO)",
    )
    p.add_argument(
        "--realization",
        metavar="FILE",
        help="a saved or live realization (a result file of run --out or live, or a CSV of "
        "message delays): print, per edge outside its bound, the bound that would have "
        "covered it (docs/networks.md#bounds-learned-from-a-run)",
    )
    p.set_defaults(handler=run)


def _default_out(path: Path) -> Path:
    return path.with_name(f"{path.stem}.acyclic.toml")


def run(args: argparse.Namespace) -> int:
    import warnings

    from predsync.theory.wellposed import IllPosedWarning

    with warnings.catch_warnings():  # the report prints them (WARNING lines, "warnings")
        warnings.simplefilter("ignore", IllPosedWarning)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from predsync.cli.run import BUILTIN, load
    from predsync.report.analysis import analyze, learned_lines, learned_report
    from predsync.scenario.checks import edge_text, make_acyclic
    from predsync.scenario.files import dump_scenario, load_scenario

    if args.out is not None and not args.make_acyclic:
        raise PredsyncError("--out: only used with --make-acyclic")
    src = Path(args.scenario)
    builtin = args.scenario in BUILTIN and not src.exists()
    if builtin and args.make_acyclic:
        raise PredsyncError(f"--make-acyclic: {args.scenario} is acyclic (a built-in scenario)")
    if args.make_acyclic:
        out = Path(args.out) if args.out is not None else _default_out(src)
        output_paths({"--out": out}, {"the scenario file": src})
    sc = load(args.scenario) if builtin else load_scenario(src, allow_cycles=args.make_acyclic)
    acyclic: dict[str, Any] | None = None
    if args.make_acyclic:
        sc, dropped = make_acyclic(sc)
        acyclic = {
            "written": str(out),
            "dropped": [
                {"edge": f"{j}->{i}", "labels": edge_text(sc, j, i), "reason": why}
                for (j, i), why in dropped
            ],
        }
        note = f"acyclic subgraph of {src} (predsync analyze --make-acyclic); dropped edges:\n" + (
            "\n".join(f"  {d['labels']}: {d['reason']}" for d in acyclic["dropped"]) or "  none"
        )
        text = dump_scenario(sc, comment=note)
        source = str(out)
    else:
        source = args.scenario if builtin else str(src)
    with with_source(source):  # design errors start with the file name, like load errors
        rep = analyze(  # raises before anything is written
            sc, source=None if builtin else source, strict=args.strict,
            gain_convention=args.gain_convention,
        )  # fmt: skip
    data = rep.data
    if acyclic is not None:
        write_atomic(out, text)
        data["make_acyclic"] = acyclic
    if getattr(args, "realization", None):
        data["learned_bounds"] = learned_report(sc, args.realization)
    if args.json:
        print_json(data)
        return 0
    if acyclic is not None:
        n = len(acyclic["dropped"])
        print(f"--make-acyclic: dropped {n} edge{'s' if n != 1 else ''} of {src}")
        for d in acyclic["dropped"]:
            print(f"  {d['labels']}: {d['reason']}")
        print(f"wrote {out}")
        print("")
    print(rep.text())
    if "learned_bounds" in data:
        print("")
        print("\n".join(learned_lines(data["learned_bounds"])))
    return 0
