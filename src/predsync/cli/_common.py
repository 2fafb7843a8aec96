"""Small helpers shared by the sub-commands (argument types, checked file output).

Every command checks its output paths *before* it starts working, in one place:
:func:`output_paths` for files and :func:`require_out_dir` for folders (both call
:mod:`predsync.core.fileio`, which also writes the files atomically). Refused with one line
naming the option: an output that is an input, two outputs on one path, an existing path
that is not a regular file (a directory, a device such as ``/dev/full``), a read-only
file, a folder that cannot be written.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from predsync.core.errors import PredsyncError
from predsync.core.fileio import check_output_dir, check_output_paths, write_atomic

__all__ = [
    "int_range",
    "float_at_least",
    "memory_size",
    "add_max_memory",
    "positive_int",
    "steps_or_time",
    "resolve_steps",
    "print_json",
    "output_paths",
    "require_out_dir",
    "to_jsonable",
    "with_source",
    "write_atomic",
]


def positive_int(name: str):
    """An argparse ``type=`` for integers >= 1 (argparse names the option ``name`` in errors)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
        return value

    parse.__name__ = name
    return parse


def steps_or_time(name: str):
    """An argparse ``type=`` for a number of steps (an integer >= 1) or a time with its unit
    (``30s``, ``500ms``; converted once the scenario's ``dt`` is known, :func:`resolve_steps`).
    """
    steps = positive_int(name)

    def parse(text: str) -> int | str:
        if text.strip().lstrip("+").isdigit() or text.strip().startswith("-"):
            return steps(text)
        from predsync.core.errors import ScenarioError
        from predsync.scenario.timebase import parse_seconds

        try:
            parse_seconds(text, name)
        except ScenarioError:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= 1 or a time with its unit (30s, 500ms), got {text!r}"
            ) from None
        return text

    parse.__name__ = name
    return parse


def resolve_steps(steps: int | str | None, duration: str | None, dt: float | None) -> int | None:
    """The run's ``K`` of ``--steps`` (steps, or a time) and ``--duration`` (a time), given the
    scenario's ``dt``; ``None``: neither given. Refused in one line naming the option.

    Examples
    --------
    >>> resolve_steps(40, None, None), resolve_steps("2s", None, 0.05)
    (40, 40)
    >>> resolve_steps(None, "30s", None)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: --duration: a duration in seconds needs the sampling ...
    """
    from predsync.scenario.timebase import duration_steps

    if steps is not None and duration is not None:
        raise PredsyncError("--duration: expected --steps or --duration, got both")
    if duration is not None:
        return duration_steps(duration, dt, "--duration", error=PredsyncError)
    if isinstance(steps, str):
        return duration_steps(steps, dt, "--steps", error=PredsyncError)
    return steps


def float_at_least(name: str, lo: float):
    """An argparse ``type=`` for numbers >= ``lo`` (argparse names the option ``name``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number >= {lo:g}, got {text!r}") from None
        if not value >= lo:  # also refuses nan
            raise argparse.ArgumentTypeError(f"expected a number >= {lo:g}, got {text}")
        return value

    parse.__name__ = name
    return parse


def int_range(name: str):
    """An argparse ``type=`` for ``LO:HI`` integer ranges (``5`` means ``5:5``)."""

    def parse(text: str) -> tuple[int, int]:
        parts = text.split(":")
        try:
            lo, hi = (int(parts[0]), int(parts[-1])) if len(parts) <= 2 else (None, None)
        except ValueError:
            lo = hi = None
        if lo is None or hi is None or lo > hi:
            raise argparse.ArgumentTypeError(f"expected LO:HI with integers LO <= HI, got {text!r}")
        return lo, hi

    parse.__name__ = name
    return parse


def print_json(obj: Any) -> None:
    """Print ``obj`` as indented JSON (numpy scalars and arrays converted)."""
    print(json.dumps(to_jsonable(obj), indent=2, sort_keys=False))


def to_jsonable(obj: Any) -> Any:
    """Convert numpy values, tuples and paths to plain JSON types, recursively."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def require_out_dir(
    path: str | None,
    option: str = "--out",
    inputs: Mapping[str, str | os.PathLike | None] | None = None,
) -> Path:
    """Check an output directory argument before a command starts (created if missing).

    Refused with one line naming ``option``: a path that exists and is not a directory (a
    file, a device), a folder that cannot be written, an input of the command.
    """
    return check_output_dir(option, path, inputs)


def output_paths(
    outputs: Mapping[str, str | os.PathLike | None],
    inputs: Mapping[str, str | os.PathLike | None] | None = None,
) -> dict[str, Path]:
    """Check a command's output files before it starts
    (:func:`predsync.core.fileio.check_output_paths`).

    ``outputs`` maps an option (``"--out"``) to its path or ``None``; ``inputs`` maps a name
    (``"SCENARIO"``) to a file the command reads. Returns the given outputs as ``Path``.

    Examples
    --------
    >>> output_paths({"--out": "a.nc", "--csv": "a.nc"})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.OutputError: --csv: a.nc is also the path of --out; expected a ...
    """
    return check_output_paths(outputs, inputs)


@contextlib.contextmanager
def with_source(source: str | os.PathLike) -> Iterator[None]:
    """Start every :class:`PredsyncError` raised inside with ``"<source>: "`` (the file name).

    The scenario-format docs promise that messages about a file start with its name; the
    design and the run raise without it (they see a ``Scenario``, not a file).

    Examples
    --------
    >>> with with_source("s.toml"):
    ...     raise PredsyncError("agents[1]: (A, B) is not stabilizable")
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: s.toml: agents[1]: (A, B) is not stabilizable
    """
    prefix = f"{source}: "
    try:
        yield
    except PredsyncError as exc:
        msg = str(exc)
        if msg.startswith(prefix):
            raise
        raise type(exc)(prefix + msg) from None


def memory_size(name: str):
    """An argparse ``type=`` for memory sizes (``4G``, ``512M``, bytes): :func:`parse_memory`."""

    def parse(text: str) -> int:
        from predsync.simulation.resources import parse_memory

        try:
            return parse_memory(text, name)
        except PredsyncError:
            raise argparse.ArgumentTypeError(
                f"expected a size such as 4G, 512M or 2000000000 (bytes), got {text!r}"
            ) from None

    parse.__name__ = name
    return parse


def add_max_memory(parser: argparse.ArgumentParser) -> None:
    """The ``--max-memory SIZE`` option (``run``, ``reproduce``):
    :mod:`predsync.simulation.resources`."""
    parser.add_argument(
        "--max-memory",
        type=memory_size("--max-memory"),
        default=None,
        metavar="SIZE",
        help="refuse a run estimated to need more (e.g. 4G; default: the memory available)",
    )


def add_strict(parser: argparse.ArgumentParser) -> None:
    """The ``--strict`` option (``run``, ``analyze``): an ill-posed problem refused
    (:mod:`predsync.theory.wellposed`) instead of warned."""
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse an ill-posed problem (ill-conditioned regulator equations, a transmission "
        "zero at an exosystem eigenvalue) instead of warning",
    )
