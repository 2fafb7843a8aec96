"""The output folder of a study: part files in, one checked results table out.

::

    DIR/parts/<case_id>.json    one file per finished case: {"case_id", "params", "rows"}
    DIR/results.parquet         the table, consolidated from the parts of the study's cases
    DIR/results.csv             the same table
    DIR/study.json              what was run (base, grid, draws, methods, number of cases)

Every part is checked before it counts as a finished case (:func:`load_part`): its shape
(an object with exactly those keys, one row per ``method x controller`` with exactly the
row's columns), its identity (the case id and the parameters of the case it is named
after) and its values (a row either has finite metrics or says in ``error`` why not). A
part that fails is not a finished case: ``--resume`` runs the case again and says why,
and the table never counts it. Writing is atomic (:func:`predsync.core.fileio.write_atomic`).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core.errors import StudyError
from predsync.core.fileio import atomic_path, check_output_dir, write_atomic
from predsync.core.validation import is_integer, is_number
from predsync.core.vocabulary import CONTROLLERS, METHODS

from .cases import Case
from .spec import Study
from .task import ROW_FIELDS

__all__ = [
    "part_path",
    "write_part",
    "load_part",
    "check_rows",
    "table_columns",
    "consolidate",
    "study_record",
    "has_parts",
    "OutDir",
]

#: a part file is a few kilobytes; anything much larger is not one
MAX_PART_BYTES = 2**20
_PART_KEYS = ("case_id", "params", "rows")
_PART_NAME = re.compile(r"^[0-9a-f]{16}\.json$")
_INT_FIELDS = ("case", "n_agents", "steps", "settling_step", "max_exact_from", "T_max")
_FLOAT_FIELDS = ("ise", "final_abs_e", "peak_abs_e", "observer_error_final", "runtime_s")


def part_path(out_dir: Path, cid: str) -> Path:
    """``out_dir/parts/<cid>.json``."""
    return Path(out_dir) / "parts" / f"{cid}.json"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_part(out_dir: Path, case: Case, rows: list[dict]) -> Path:
    """Write one finished case atomically to ``out_dir/parts/<case_id>.json``."""
    path = part_path(out_dir, case.case_id)
    doc = {"case_id": case.case_id, "params": case.params, "rows": rows}
    write_atomic(path, json.dumps(doc, default=_json_default, allow_nan=False))
    return path


def _row_problem(r: Any, case: Case, keys: set[str]) -> str | None:
    """Why ``r`` is not a row of ``case``, or ``None``."""
    if not isinstance(r, dict):
        return "not an object"
    if set(r) != keys:
        missing, extra = sorted(keys - set(r)), sorted(set(r) - keys)
        return "; ".join(
            [
                *([f"missing {', '.join(missing)}"] if missing else []),
                *([f"unknown {', '.join(map(str, extra))}"] if extra else []),
            ]
        )
    if r["case_id"] != case.case_id:
        return f"a row of case {r['case_id']!r}"
    for name, value in case.params.items():
        if r[name] != value or type(r[name]) is not type(value):
            return f"{name} = {r[name]!r}, expected {value!r}"
    if r["method"] not in METHODS or r["controller"] not in CONTROLLERS:
        return f"unknown method/controller {r['method']!r}/{r['controller']!r}"
    if r["error"] is not None and not isinstance(r["error"], str):
        return "error is not a string"
    for f in _INT_FIELDS:
        if r[f] is not None and not is_integer(r[f]):
            return f"{f} = {r[f]!r} is not an integer"
    for f in _FLOAT_FIELDS:
        if r[f] is not None and not (is_number(r[f]) and math.isfinite(r[f])):
            return f"{f} = {r[f]!r} is not a finite number"
    if r["error"] is None and any(r[f] is None for f in ("ise", "final_abs_e", "peak_abs_e")):
        return "no metrics and no error"
    return None


def load_part(out_dir: Path, case: Case, study: Study) -> tuple[list[dict] | None, str | None]:
    """The rows of a finished case from its part file, or why it is not finished.

    Returns
    -------
    rows : list of dict or None
        One row per ``method x controller`` of the study, in the study's order (rows of
        other methods a part may hold are left out); ``None`` if the case is not finished.
    reason : str or None
        Why the part does not count (``None`` when it is fine or simply absent).
    """
    path = part_path(out_dir, case.case_id)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"cannot read it ({exc.strerror})"
    if not path.is_file():
        return None, "not a regular file"
    if size > MAX_PART_BYTES:
        return None, f"{size:,} bytes, larger than any part"
    try:
        part = json.loads(path.read_bytes())
    except OSError as exc:
        return None, f"cannot read it ({exc.strerror})"
    except (ValueError, RecursionError):
        return None, "not valid JSON (truncated or overwritten)"
    if not isinstance(part, dict) or set(part) != set(_PART_KEYS):
        got = sorted(part) if isinstance(part, dict) else type(part).__name__
        return None, f"expected an object with keys {', '.join(_PART_KEYS)}, got {got}"
    if part["case_id"] != case.case_id:
        return None, f"it holds case {part['case_id']!r}"
    if part["params"] != case.params:
        return None, f"its parameters {part['params']!r} are not the case's {case.params!r}"
    return check_rows(part["rows"], case, study)


def check_rows(rows: Any, case: Case, study: Study) -> tuple[list[dict] | None, str | None]:
    """The study's rows of ``case`` out of ``rows`` (a part's, or what a task returned).

    Returns
    -------
    rows : list of dict or None
        One row per ``method x controller`` of the study, in the study's order, with
        ``case`` set to the case's index; ``None`` if ``rows`` are not a finished case.
    reason : str or None
        Why not (``None`` when they are).
    """
    if not isinstance(rows, list):
        return None, "rows is not a list"
    keys = {"case_id", "case", *case.params, *ROW_FIELDS}
    by_pair: dict[tuple[str, str], dict] = {}
    for k, r in enumerate(rows):
        problem = _row_problem(r, case, keys)
        if problem is not None:
            return None, f"row {k}: {problem}"
        pair = (r["method"], r["controller"])
        if pair in by_pair:
            return None, f"row {k}: a second row for {pair[0]}/{pair[1]}"
        by_pair[pair] = r
    want = [(m, c) for c in study.controllers for m in study.methods]
    missing = [f"{m}/{c}" for m, c in want if (m, c) not in by_pair]
    if missing:
        return None, f"{len(rows)} rows, expected {len(want)} ({', '.join(missing[:3])} missing)"
    return [{**by_pair[p], "case": case.index} for p in want], None


def table_columns(study: Study) -> list[str]:
    """The columns of the results table: ids, the varied parameters, then :data:`ROW_FIELDS`.

    A varied parameter that is also a row field (``steps``) is one column.
    """
    varied = study.varied
    return ["case_id", "case", *varied, *(f for f in ROW_FIELDS if f not in varied)]


def consolidate(study: Study, cases: Iterable[Case], out_dir: str | os.PathLike):
    """Build the results table from the valid part files of ``cases``; write Parquet and CSV.

    Rows are ordered by case, controller, method (the study's order), one per
    ``case x method x controller``; a case without a valid part has no rows.

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    out_dir = Path(out_dir)
    rows = []
    for case in cases:
        part_rows, _ = load_part(out_dir, case, study)
        if part_rows is not None:
            rows.extend(part_rows)
    df = pd.DataFrame(rows, columns=table_columns(study))
    for col in _INT_FIELDS:
        df[col] = df[col].astype("Int64")
    for col in _FLOAT_FIELDS:
        df[col] = df[col].astype("float64")
    df["error"] = df["error"].astype("string")
    if "topology" in study.varied:
        df["topology"] = df["topology"].astype("string")
    write_atomic(out_dir / "results.csv", df.to_csv(index=False))
    with atomic_path(out_dir / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    return df


def study_record(study: Study, n_cases: int) -> dict[str, Any]:
    """What ``DIR/study.json`` records of a run."""
    return {
        "name": study.name,
        "path": str(study.path) if study.path else None,
        "base": study.base_key,
        "methods": list(study.methods),
        "controllers": list(study.controllers),
        "steps": study.steps,
        "grid": study.grid,
        "random": None
        if study.random is None
        else {
            "draws": study.random.draws,
            "params": {k: [d, list(a)] for k, (d, a) in study.random.params.items()},
        },
        "seed": study.seed,
        "cases": n_cases,
    }


def has_parts(out_dir: Path) -> bool:
    """Whether ``out_dir/parts`` holds a part file of an earlier sweep."""
    parts = Path(out_dir) / "parts"
    return parts.is_dir() and any(_PART_NAME.match(p.name) for p in parts.iterdir())


class OutDir:
    """The output folder of one run: checked and created before the cluster starts.

    :meth:`create` makes the folder and ``parts/`` (with missing parents, like
    ``mkdir -p``) or raises one line naming ``--out``; :meth:`discard` removes what it
    made while nothing was written into it (a sweep that ends before its first result
    leaves no empty folders behind). Temporary files that a killed run left are removed
    by the first write into each folder (:func:`predsync.core.fileio.sweep_stale_temps`).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.made: list[Path] = []

    def create(self) -> None:
        """Create the folder and ``parts/``; refuse a path that is not a writable folder.

        The path is checked first as every command checks an output folder
        (:func:`predsync.core.fileio.check_output_dir`).
        """
        out = self.path
        check_output_dir("--out", out)
        parts = out / "parts"
        if parts.exists() and not parts.is_dir():
            raise StudyError(f"--out: expected {parts} to be a directory, but it is a file")
        chain = []
        p = parts
        while not p.exists() and p != p.parent:
            chain.append(p)
            p = p.parent
        for d in reversed(chain):
            try:
                d.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                self.discard()
                raise StudyError(f"--out: cannot create {d} ({exc.strerror})") from None
            self.made.append(d)

    def discard(self) -> None:
        """Remove the folders :meth:`create` made, if they are still empty."""
        for d in reversed(self.made):
            try:
                d.rmdir()
            except OSError:
                break
        self.made = []
