"""Command-line interface: ``predsync analyze | run | reproduce | generate | bench | sweep``.

The CLI only composes: each sub-command lives in its own module of this package
with ``add_parser(subparsers)`` and ``run(args) -> int``. Errors of input
(:class:`predsync.errors.PredsyncError`) become one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from predsync.errors import PredsyncError

#: sub-command name -> module in this package that implements it
COMMANDS: dict[str, str] = {
    "analyze": "analyze",
    "run": "run",
    "reproduce": "reproduce",
    "generate": "generate",
    "bench": "bench",
    "sweep": "sweep",
    "live": "live",
}


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        msg = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {msg} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every sub-command that is installed."""
    parser = OneLineParser(
        prog="predsync",
        description=(
            "Exact compensation of communication delays in heterogeneous multi-agent systems."
        ),
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser
    )
    for module in COMMANDS.values():
        try:
            mod = importlib.import_module(f"predsync.cli.{module}")
        except ModuleNotFoundError as exc:  # a sub-command not written yet
            if exc.name == f"predsync.cli.{module}":
                continue
            raise
        mod.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``predsync`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except PredsyncError as exc:
        msg = " ".join(str(exc).split("\n"))
        print(f"predsync: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("predsync: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `predsync analyze ... | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
