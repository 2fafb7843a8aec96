"""Small helpers shared by the sub-commands (argument types, safe file output)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from predsync.errors import PredsyncError
from predsync.fileio import write_atomic

__all__ = [
    "int_range",
    "float_at_least",
    "positive_int",
    "print_json",
    "require_out_dir",
    "to_jsonable",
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


def require_out_dir(path: str | None, option: str = "--out") -> Path:
    """Validate an output directory argument (must not be an existing file)."""
    if path is None:
        raise PredsyncError(f"{option}: expected a directory path")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise PredsyncError(f"{option}: expected a directory, but {p} is a file")
    return p
