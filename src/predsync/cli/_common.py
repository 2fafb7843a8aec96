"""Small helpers shared by the sub-commands (argument types, safe file output)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from predsync.errors import PredsyncError
from predsync.fileio import write_atomic

__all__ = ["positive_int", "print_json", "require_out_dir", "to_jsonable", "write_atomic"]


def positive_int(name: str):
    """An argparse ``type=`` that accepts integers >= 1 and names the option otherwise."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name}: expected an integer >= 1, got {text!r}"
            ) from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer >= 1, got {value}")
        return value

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
