"""``predsync reproduce {paper,sir,platoon,all} --out DIR [--json]``: the studies."""

from __future__ import annotations

import argparse

from predsync.cli._common import add_max_memory, print_json, require_out_dir


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's figures and tables",
        description=(
            "Reproduce the paper's numerical example (Figs. 2-3), the SIR study (Figs. 7-8) "
            "and/or the vehicle platoon (docs/platoon.md)."
        ),
    )
    p.add_argument(
        "target", choices=["paper", "sir", "platoon", "all"], help="which study to reproduce"
    )
    p.add_argument("--out", default="out", help="output directory (default: out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of text")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_max_memory(p)
    sir = p.add_argument_group("SIR study options (target sir or all; defaults: see docs/sir.md)")
    sir.add_argument(
        "--pre-arrival",
        choices=["zero", "hold", "history", "mixed"],
        help="what the urban region uses before the first message arrives",
    )
    sir.add_argument(
        "--peak-span",
        choices=["all", "after_arrival", "wave"],
        help="time span over which the infection peak is taken",
    )
    sir.add_argument(
        "--fit-data",
        choices=["single", "multi", "heldout"],
        help="data the Koopman model is fitted on",
    )
    sir.add_argument(
        "--predictor",
        choices=["relift", "linear"],
        help="Koopman prediction: re-lifted at each step or pure linear",
    )
    sir.add_argument("--D", type=float, help="travel delay D (default 10)")
    sir.add_argument("--h", type=float, help="Euler step h (default 0.01)")
    sir.add_argument("--T", type=float, help="time horizon (default 50)")
    sir.add_argument("--population", type=float, help="urban population (default 4e6)")
    p.set_defaults(handler=run)


_SIR_OPTIONS = ("pre_arrival", "peak_span", "fit_data", "predictor", "D", "h", "T", "population")


def run(args: argparse.Namespace) -> int:
    from predsync.simulation.resources import memory_limit

    out = require_out_dir(args.out)  # checked before any work: a folder that can be written
    with memory_limit(args.max_memory):
        summary = _reproduce(args, out)
    if args.json:
        print_json(summary[args.target] if args.target != "all" else summary)
    else:
        page = {"paper": "index.html", "sir": "sir.html", "platoon": "platoon.html"}
        for name in summary:
            print(f"{name}: wrote {out}/ (open {out / page[name]})")
        if args.target == "all":
            print(f"all: open {out / 'index.html'}")
    return 0


def _reproduce(args: argparse.Namespace, out) -> dict:
    summary: dict = {}
    if args.target in ("paper", "all"):
        from predsync.paper.reproduce import reproduce_paper

        summary["paper"] = reproduce_paper(out, quiet=args.quiet or args.json)
    if args.target in ("sir", "all"):
        from predsync.sir.study import reproduce_sir

        options = {k: getattr(args, k) for k in _SIR_OPTIONS if getattr(args, k) is not None}
        summary["sir"] = reproduce_sir(out, quiet=args.quiet or args.json, **options)
    if args.target in ("platoon", "all"):
        from predsync.platoon.report import reproduce_platoon

        summary["platoon"] = reproduce_platoon(out, quiet=args.quiet or args.json)
    if args.target == "all" or (out / "index.html").exists():
        from predsync.paper.site import write_index

        write_index(out)  # links every study present in DIR
    return summary
