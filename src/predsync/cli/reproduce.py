"""``predsync reproduce {paper,sir,all} --out DIR [--json]``: the paper's studies."""

from __future__ import annotations

import argparse

from predsync.cli._common import print_json, require_out_dir


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's figures and tables",
        description="Reproduce the paper's numerical example (Figs. 2-3) and/or the SIR study (Figs. 7-8).",
    )
    p.add_argument("target", choices=["paper", "sir", "all"], help="which study to reproduce")
    p.add_argument("--out", default="out", help="output directory (default: out)")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of text")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    out = require_out_dir(args.out)
    summary: dict = {}
    if args.target in ("paper", "all"):
        from predsync.report.paper import reproduce_paper

        summary["paper"] = reproduce_paper(out, quiet=args.quiet or args.json)
    if args.target in ("sir", "all"):
        from predsync.sir.study import reproduce_sir

        summary["sir"] = reproduce_sir(out, quiet=args.quiet or args.json)
    if args.target == "all":
        from predsync.report.paper import write_index

        write_index(out)
    if args.json:
        print_json(summary[args.target] if args.target != "all" else summary)
    else:
        for name in summary:
            print(f"{name}: wrote {out}/ (open {out}/index.html)")
    return 0
