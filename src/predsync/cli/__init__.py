"""Command-line interface: ``predsync analyze | run | reproduce | generate | bench | sweep |
live | trace``.

The CLI only composes: each sub-command lives in its own module of this package
with ``add_parser(subparsers)`` and ``run(args) -> int``. Errors of input
(:class:`predsync.core.errors.PredsyncError`) become one line on stderr and exit code 2; so do
an ``OSError`` (a file the OS refuses) and a ``MemoryError`` that escape a command
(set ``PREDSYNC_TRACEBACK=1`` to see their traceback instead). Ctrl-C exits 130 and
SIGTERM/SIGHUP 143, after every temporary file was removed (docs/guarantees.md).

:func:`main` imports only the module of the sub-command it runs; ``predsync --help``
imports none (it lists :data:`SUMMARIES`), so the command answers without numpy.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Iterable, Sequence
from typing import NoReturn

from predsync import __version__
from predsync.core.errors import PredsyncError, Terminated
from predsync.core.signals import signals_raise

#: sub-command name -> module in this package that implements it
COMMANDS: dict[str, str] = {
    "analyze": "analyze",
    "run": "run",
    "reproduce": "reproduce",
    "generate": "generate",
    "bench": "bench",
    "sweep": "sweep",
    "live": "live",
    "trace": "trace",
}
#: sub-command name -> the one-line help its module gives (``predsync --help`` lists these
#: without importing the modules; tests/test_imports.py checks that they agree)
SUMMARIES: dict[str, str] = {
    "analyze": "check a scenario and report horizons, T_i, windows, loads, beta, rho and gains",
    "run": "simulate one scenario with an observer protocol",
    "reproduce": "reproduce the paper's figures and tables",
    "generate": "write a random scenario (layered DAG, chain, dense DAG) as TOML",
    "bench": "time the exact method against the delay-free floor",
    "sweep": "run a study (grid sweep / Monte Carlo) on Dask",
    "live": "run every node as its own process over Cyclone DDS",
    "trace": "fit channels from a per-message trace or an MCAP recording",
}


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        msg = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {msg} (see {self.prog} --help)\n")


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """Build the top-level parser with every sub-command that is installed.

    Parameters
    ----------
    commands : iterable of str, optional
        The sub-commands whose modules are imported to build their full parsers (all by
        default); the others are listed by name and summary only.
    """
    full = set(COMMANDS if commands is None else commands)
    parser = OneLineParser(
        prog="predsync",
        description=(
            "Exact compensation of communication delays in heterogeneous multi-agent systems."
        ),
    )
    parser.add_argument("--version", action="version", version=f"predsync {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser
    )
    for name, module in COMMANDS.items():
        if name not in full:
            sub.add_parser(name, help=SUMMARIES[name], add_help=False)
            continue
        try:
            mod = importlib.import_module(f"predsync.cli.{module}")
        except ModuleNotFoundError as exc:  # a sub-command not written yet
            if exc.name == f"predsync.cli.{module}":
                continue
            raise
        mod.add_parser(sub)
    return parser


def _error(msg: str) -> int:
    msg = " ".join(str(msg).split("\n"))
    print(f"predsync: error: {msg}", file=sys.stderr)
    return 2


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line on stderr, ``predsync: warning: ...`` (no source location)."""
    text = " ".join(str(message).split())
    print(f"predsync: warning: {text}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``predsync`` command."""
    argv = sys.argv[1:] if argv is None else list(argv)
    # the first word that is not an option names the sub-command (the top level has no
    # option that takes a value); only its module is imported
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser([command] if command in COMMANDS else [])
    args = parser.parse_args(argv)
    debug = bool(os.environ.get("PREDSYNC_TRACEBACK"))
    try:
        with signals_raise(), warnings.catch_warnings():
            # numpy's and scipy's overflow/invalid-value warnings would add lines to stderr;
            # predsync checks every number it reports (non-finite runs stop with one line)
            if not debug:
                warnings.simplefilter("ignore", RuntimeWarning)
                warnings.showwarning = _warning_line
            return int(args.handler(args) or 0)
    except PredsyncError as exc:
        return _error(str(exc))
    except Terminated as exc:
        print(f"predsync: terminated ({exc})", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("predsync: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `predsync analyze ... | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:
        if debug:
            raise
        from predsync.core.fileio import describe_os_error

        return _error(describe_os_error(exc))
    except MemoryError:
        if debug:
            raise
        return _error(
            "out of memory; ask for less (fewer agents or --steps, `run --record outputs`) "
            "or set a lower --max-memory to be told before a run starts"
        )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
