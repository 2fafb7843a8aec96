"""``predsync sweep STUDY.toml --out DIR``: run a study (sweep / Monte Carlo) on Dask.

Options: ``--scheduler ADDRESS`` (an existing Dask cluster; default: an embedded
``LocalCluster`` with one worker process per core), ``--workers N`` (size of the
local cluster), ``--resume`` (skip the cases already in ``DIR/parts``), ``--limit N``
(only the first ``N`` cases), ``--quiet`` (no progress), ``--json`` (a JSON summary).

Exit codes: 0 every case done; 1 some case failed (rerun with ``--resume``); 2 bad input
(the study file, an option, the output folder, a case too large for a worker), one line;
130 on Ctrl-C and 143 on ``SIGTERM`` or ``SIGHUP``, after one line saying how many cases are
done.
"""

from __future__ import annotations

import argparse
import signal
import sys

from predsync.cli._common import positive_int, print_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``sweep`` sub-command."""
    p = sub.add_parser(
        "sweep",
        help="run a study (grid sweep / Monte Carlo) on Dask",
        description=(
            "Run every case of a study file as a Dask task and write DIR/results.parquet, "
            "DIR/results.csv, DIR/summary.png and DIR/index.html (format: docs/studies.md)."
        ),
    )
    p.add_argument("study", metavar="STUDY.toml", help="study file")
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output directory (created if missing)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="address of an existing Dask scheduler, e.g. tcp://host:8786 "
        "(default: an embedded LocalCluster)",
    )
    p.add_argument(
        "--workers",
        type=positive_int("--workers"),
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip the cases already done in DIR (invalid part files are run again)",
    )
    p.add_argument(
        "--limit", type=positive_int("--limit"), metavar="N", help="run only the first N cases"
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of text")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Run the sweep; exit 0 when every case is done, 1 when some case failed or is missing."""
    from predsync.core.errors import StudyError
    from predsync.studies import StudyInterrupted, headline_lines, load_study, run_study

    if args.scheduler is not None and args.workers is not None:
        raise StudyError("--workers: only for the local cluster, not with --scheduler")
    study = load_study(args.study)  # every study-file error is raised here, before any output
    quiet = args.quiet or args.json
    try:
        res = run_study(
            study,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            resume=args.resume,
            limit=args.limit,
            progress=not quiet,
        )
    except StudyInterrupted as exc:
        print(f"predsync sweep: {exc}", file=sys.stderr)
        return 130 if exc.signum == signal.SIGINT else 143  # as every command (SIGHUP: 143)
    out = args.out
    if args.json:
        print_json({**res.summary, "out": str(out), "failed_cases": res.failed})
    else:
        for line in headline_lines(res.summary):
            print(line)
        print(
            f"{res.executed} cases run, {res.skipped} skipped (done), {len(res.failed)} failed "
            f"in {res.wall_s:.1f} s; engine {res.engine}; wrote {out}/results.parquet, "
            f"results.csv, summary.png, index.html"
        )
    missing = res.summary.get("missing", 0)
    if res.failed or missing:
        for cid, msg in res.failed[:5]:
            print(f"predsync: case {cid} failed: {msg}", file=sys.stderr)
        print(
            f"predsync: {len(res.failed)} cases failed, {missing} of {res.summary['planned']} "
            "without results; rerun with --resume to retry them",
            file=sys.stderr,
        )
        return 1
    return 0
