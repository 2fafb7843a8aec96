"""``predsync run SCENARIO --method M [--controller C] [--steps K] [--out FILE] [--json]``.

Simulates one scenario (a TOML file, or ``paper-example`` for the built-in Section 6.1
example when no such file exists) and prints a summary: ISE, final ``|e|``, observer
error and, for ``exact``, the ``prediction_exact_from`` table beside ``T_i``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from predsync.cli._common import positive_int, print_json
from predsync.errors import PredsyncError
from predsync.vocabulary import CONTROLLERS, ENGINES, METHODS, RECOMPUTE

#: built-in scenario names accepted in place of a file
BUILTIN = ("paper-example",)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="simulate one scenario with an observer protocol",
        description=(
            "Simulate the closed loop of SCENARIO with the exact predictor (the paper) or a "
            "comparison protocol, and print a summary."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file (or 'paper-example')")
    p.add_argument("--method", choices=METHODS, default="exact", help="observer protocol")
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default=None,
        help="state or output feedback (default: the scenario's protocol.controller)",
    )
    p.add_argument(
        "--steps", type=positive_int("--steps"), default=None, help="K (default: the scenario's)"
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="batched",
        help="batched: arrays over agents (default); reference: one node object per agent",
    )
    p.add_argument(
        "--recompute",
        choices=RECOMPUTE,
        default="auto",
        help="batched engine: shift predictions once exact (auto) or recompute every step",
    )
    p.add_argument(
        "--out", metavar="FILE", help="write the run as netCDF (FILE.nc) and a CSV beside it"
    )
    p.add_argument("--csv", metavar="FILE", help="write the outputs as CSV to FILE")
    p.add_argument("--json", action="store_true", help="print the JSON summary")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no text summary")
    p.set_defaults(handler=run)


def load(path: str):
    """Load a scenario file, or a built-in scenario by name."""
    if path in BUILTIN and not Path(path).exists():
        from predsync.scenarios import paper_example

        return paper_example()
    try:
        from predsync.scenario_io import load_scenario
    except ModuleNotFoundError as exc:  # pragma: no cover - during development only
        raise PredsyncError(f"SCENARIO: cannot load files yet ({exc})") from None
    return load_scenario(path)


def format_text(s: dict, files: list[Path]) -> str:
    """A readable text summary of :meth:`SimulationResult.summary`."""
    settle = s["settling_step"]
    lines = [
        f"{s['scenario']}: method {s['method']}, {s['controller']} feedback, K = {s['steps']}, "
        f"N = {s['N']}, beta = {s['beta']:g} (rho = {s['rho']:.4g})",
        f"  ISE                  {s['ise']:.6g}",
        f"  peak |e|             {s['peak_abs_e']:.4g}",
        f"  final |e|            {s['final_abs_e']:.3g}",
        f"  |e| < 1e-3 from k =  {'never' if settle is None else settle}",
        f"  final |xi - v|       {s['observer_error_final']:.3g}",
    ]
    if "prediction_exact_from" in s:
        lines.append("  edge   exact from   T_i")
        for edge, k0 in s["prediction_exact_from"].items():
            i = edge.split("->")[0]
            lines.append(f"  {edge:<6} {('never' if k0 is None else k0)!s:>10}   {s['T'][i]!s:>3}")
    for f in files:
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from predsync.simulate import simulate

    sc = load(args.scenario)
    res = simulate(
        sc,
        method=args.method,
        controller=args.controller,
        steps=args.steps,
        engine=args.engine,
        recompute=args.recompute,
        progress=not (args.json or args.quiet),
    )
    files: list[Path] = []
    if args.out:
        out = Path(args.out)
        if out.exists() and out.is_dir():
            raise PredsyncError(f"--out: expected a file path, but {out} is a directory")
        files.append(res.to_netcdf(out))
        if not args.csv:
            files.append(res.to_csv(out.with_suffix(".csv")))
    if args.csv:
        files.append(res.to_csv(args.csv))
    summary = res.summary()
    if args.json:
        if files:
            summary["files"] = [str(f) for f in files]
        print_json(summary)
    elif not args.quiet:
        print(format_text(summary, files))
    return 0
