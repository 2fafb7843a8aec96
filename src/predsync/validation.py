"""Checked conversions of user input, shared by scenario files, study files and the API.

Every value that enters predsync from a file or a call passes one of these functions. Each
returns the normalised value (a finite ``float64`` array, an ``int``, a ``float``, one of
a set of names) or raises one line that names the field and says what was expected::

    agents[2].B: row 1, column 3: expected a number, got 'x'

The functions raise ``error`` (default :class:`~predsync.errors.PredsyncError`); scenario
code passes :class:`~predsync.errors.ScenarioError`, study code
:class:`~predsync.errors.StudyError`.

Conversions are *checked*: an integer of a few hundred digits, which ``float()`` cannot
represent, is refused with the field's name like any other non-finite number, and so is
a magnitude above ``max_abs`` where a caller sets one.

Examples
--------
>>> as_matrix([[1, 2], [3, 4]], "exosystem.S")
array([[1., 2.],
       [3., 4.]])
>>> as_float(10**400, "protocol.beta")
Traceback (most recent call last):
...
predsync.errors.PredsyncError: protocol.beta: expected a finite number, got an integer of 401 digits
>>> as_int(0, "steps", minimum=1)
Traceback (most recent call last):
...
predsync.errors.PredsyncError: steps: expected an integer >= 1, got 0
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from predsync.errors import PredsyncError

__all__ = [
    "describe",
    "is_number",
    "is_integer",
    "shape_text",
    "plural",
    "check_keys",
    "to_float",
    "as_float",
    "as_int",
    "as_choice",
    "as_matrix",
    "as_vector",
    "check_toml_depth",
]

Error = type[PredsyncError]


def describe(x: Any) -> str:
    """A short description of a value for an error message (``'x'``, ``a table``, ``3``).

    Examples
    --------
    >>> describe("x"), describe({}), describe([1]), describe(True), describe(2.5)
    ("'x'", 'a table', 'an array', 'true', '2.5')
    """
    if isinstance(x, str):
        return repr(x)
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, Mapping):
        return "a table"
    if isinstance(x, list | tuple):
        return "an array"
    if isinstance(x, int) and abs(x) >= 10**20:
        return f"an integer of {len(str(abs(x)))} digits"
    return repr(x) if isinstance(x, int | float) else type(x).__name__


def is_number(x: Any) -> bool:
    """A real number (Python or numpy), not a bool.

    Examples
    --------
    >>> is_number(1), is_number(np.float32(1)), is_number(True), is_number("1")
    (True, True, False, False)
    """
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(
        x, bool | np.bool_
    )


def is_integer(x: Any) -> bool:
    """An integer (Python or numpy), not a bool.

    Examples
    --------
    >>> is_integer(3), is_integer(np.int64(3)), is_integer(3.0), is_integer(False)
    (True, True, False, False)
    """
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


def shape_text(a: np.ndarray) -> str:
    """``"3x2"`` for an array of shape ``(3, 2)``.

    Examples
    --------
    >>> shape_text(np.zeros((3, 2)))
    '3x2'
    """
    return "x".join(str(s) for s in a.shape)


def plural(n: int, word: str) -> str:
    """``"1 row"``, ``"2 rows"``, ``"2 entries"``.

    Examples
    --------
    >>> plural(1, "row"), plural(2, "row"), plural(2, "entry")
    ('1 row', '2 rows', '2 entries')
    """
    if n == 1:
        return f"{n} {word}"
    return f"{n} {word[:-1]}ies" if word.endswith("y") else f"{n} {word}s"


def check_keys(
    table: Mapping, allowed: Sequence[str], where: str, *, error: Error = PredsyncError
) -> None:
    """Refuse a key of ``table`` not in ``allowed``, naming the closest valid key.

    Examples
    --------
    >>> check_keys({"dealy": 1}, ("from", "to", "delay"), "edges[0]")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.PredsyncError: edges[0]: unknown key 'dealy' (did you mean 'delay'?); ...
    """
    for key in table:
        if key not in allowed:
            same_case = [a for a in allowed if a.lower() == str(key).lower()]
            close = same_case or difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise error(f"{where}: unknown key {key!r}{hint}; expected keys: {', '.join(allowed)}")


def to_float(x: Any) -> float:
    """``float(x)`` for a number, ``nan`` for an integer too large for a float.

    The callers then refuse the ``nan`` as a non-finite number, naming their field.

    Examples
    --------
    >>> to_float(2), to_float(10**400)
    (2.0, nan)
    """
    try:
        return float(x)
    except OverflowError:
        return math.nan


def _number_text(x: Any, value: float) -> str:
    if is_integer(x) and not math.isfinite(value):
        return describe(int(x))
    return str(value)


def as_float(
    value: Any,
    where: str,
    *,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    context: str = "",
    error: Error = PredsyncError,
) -> float:
    """A finite float (``> 0`` with ``positive``, within ``[minimum, maximum]`` if given).

    Examples
    --------
    >>> as_float(3, "protocol.q_weight", positive=True)
    3.0
    >>> as_float(-1.0, "protocol.q_weight", positive=True)
    Traceback (most recent call last):
    ...
    predsync.errors.PredsyncError: protocol.q_weight: expected a finite number > 0, got -1.0
    """
    what = "a finite number > 0" if positive else "a finite number"
    if minimum is not None and maximum is not None:
        what = f"a number in [{minimum:g}, {maximum:g}]"
    elif minimum is not None:
        what = f"a number >= {minimum:g}"
    elif maximum is not None:
        what = f"a finite number <= {maximum:g}"
    ctx = f" ({context})" if context else ""
    if not is_number(value):
        raise error(f"{where}: expected {what}, got {describe(value)}{ctx}")
    x = to_float(value)
    bad = (
        not math.isfinite(x)
        or (positive and not x > 0)
        or (minimum is not None and x < minimum)
        or (maximum is not None and x > maximum)
    )
    if bad:
        raise error(f"{where}: expected {what}, got {_number_text(value, x)}{ctx}")
    return x


def as_int(
    value: Any,
    where: str,
    *,
    minimum: int,
    maximum: int | None = None,
    what: str = "",
    context: str = "",
    error: Error = PredsyncError,
) -> int:
    """An integer ``>= minimum`` (and ``<= maximum`` if given); a float such as ``4.0`` is refused.

    Examples
    --------
    >>> as_int(4, "edges[0].delay", minimum=1)
    4
    >>> as_int(4.0, "delay", minimum=1)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.PredsyncError: delay: expected an integer >= 1, got the non-integer 4.0; ...
    """
    expected = f"an integer >= {minimum}{what}"
    if maximum is not None:
        expected = f"an integer in {minimum}..{maximum}{what}"
    ctx = f" ({context})" if context else ""
    if is_integer(value):
        v = int(value)
        if v < minimum or (maximum is not None and v > maximum):
            raise error(f"{where}: expected {expected}, got {describe(v)}{ctx}")
        return v
    if is_number(value):
        x = to_float(value)
        hint = f"; write {int(x)}, not {x}" if math.isfinite(x) and x == int(x) else ""
        raise error(f"{where}: expected {expected}, got the non-integer {x}{hint}{ctx}")
    raise error(f"{where}: expected {expected}, got {describe(value)}{ctx}")


def as_choice(
    value: Any, choices: Sequence[str], where: str, *, error: Error = PredsyncError
) -> str:
    """One of ``choices`` (quoted in the message, as in a TOML file).

    Examples
    --------
    >>> as_choice("lqr", ("lqr", "place"), "protocol.gain_method")
    'lqr'
    """
    if not isinstance(value, str) or value not in choices:
        opts = " or ".join(f'"{c}"' for c in choices)
        raise error(f"{where}: expected {opts}, got {describe(value)}")
    return value


def _finite_array(arr: np.ndarray, where: str, error: Error, max_abs: float | None) -> None:
    bad = ~np.isfinite(arr)
    if max_abs is not None:
        bad |= np.abs(arr) > max_abs
    idx = np.argwhere(bad)
    if len(idx):
        pos = tuple(int(v) for v in idx[0])
        loc = f"row {pos[0] + 1}, column {pos[1] + 1}" if arr.ndim == 2 else f"entry {pos[0] + 1}"
        what = "a finite number" if max_abs is None else f"a number of magnitude <= {max_abs:g}"
        raise error(f"{where}: {loc}: expected {what}, got {arr[pos]}")


def as_matrix(
    value: Any, where: str, *, max_abs: float | None = None, error: Error = PredsyncError
) -> np.ndarray:
    """A finite, non-empty 2-D ``float64`` array from nested lists or an array.

    Examples
    --------
    >>> as_matrix([1.0, 2.0], "agents[1].A")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.PredsyncError: agents[1].A: expected a matrix (...), got a list of numbers
    """
    if value is None:
        raise error(f"{where}: required key is missing")
    if isinstance(value, list | tuple):
        if len(value) == 0:
            raise error(f"{where}: expected a non-empty matrix (a list of rows), got []")
        if not all(isinstance(r, list | tuple | np.ndarray) for r in value):
            raise error(
                f"{where}: expected a matrix (a list of rows, e.g. [[1.0, 2.0]] for one row), "
                "got a list of numbers"
                if all(is_number(r) for r in value)
                else f"{where}: expected a matrix (a list of rows of numbers)"
            )
        lens = [len(r) for r in value]
        for r, n in enumerate(lens):
            if n != lens[0]:
                raise error(
                    f"{where}: expected rows of equal length, row 1 has "
                    f"{plural(lens[0], 'entry')}, row {r + 1} has {n}"
                )
        if lens[0] == 0:
            raise error(f"{where}: expected a non-empty matrix, got rows with no entries")
        for r, row in enumerate(value):
            for c, x in enumerate(row):
                if not is_number(x) or not math.isfinite(to_float(x)):
                    what = "a number" if not is_number(x) else "a finite number"
                    raise error(
                        f"{where}: row {r + 1}, column {c + 1}: expected {what}, got {describe(x)}"
                    )
        arr = np.array([[float(x) for x in row] for row in value], dtype=float)
    else:
        arr = np.asarray(value)
        if arr.dtype.kind not in "iuf":
            raise error(f"{where}: expected a numeric matrix, got dtype {arr.dtype}")
        if arr.ndim != 2:
            raise error(f"{where}: expected a 2-D matrix, got an array of shape {arr.shape}")
        if arr.size == 0:
            raise error(f"{where}: expected a non-empty matrix, got shape {arr.shape}")
        arr = np.array(arr, dtype=float)
    _finite_array(arr, where, error, max_abs)
    return arr


def as_vector(
    value: Any, where: str, *, max_abs: float | None = None, error: Error = PredsyncError
) -> np.ndarray:
    """A finite 1-D ``float64`` array from a flat list or an array.

    Examples
    --------
    >>> as_vector([1, 2.5], "exosystem.v0")
    array([1. , 2.5])
    """
    if value is None:
        raise error(f"{where}: required key is missing")
    if isinstance(value, list | tuple):
        for k, x in enumerate(value):
            if not is_number(x):
                raise error(
                    f"{where}: entry {k + 1}: expected a number, got {describe(x)}"
                    + (" (a vector is a flat list of numbers)" if isinstance(x, list) else "")
                )
            if not math.isfinite(to_float(x)):
                raise error(f"{where}: entry {k + 1}: expected a finite number, got {describe(x)}")
        arr = np.array([float(x) for x in value], dtype=float)
    else:
        arr = np.asarray(value)
        if arr.dtype.kind not in "iuf":
            raise error(f"{where}: expected a numeric vector, got dtype {arr.dtype}")
        if arr.ndim != 1:
            raise error(f"{where}: expected a 1-D vector, got an array of shape {arr.shape}")
        arr = np.array(arr, dtype=float)
    _finite_array(arr, where, error, max_abs)
    return arr


#: one lexical token of TOML that matters for nesting: a string or comment (skipped whole,
#: so that brackets inside them do not count), a bracket, or a newline (to name the line)
_TOML_TOKEN = re.compile(
    r'"""(?:\\.|[^\\])*?"""'  # multi-line basic string
    r"|'''.*?'''"  # multi-line literal string
    r'|"(?:\\.|[^"\\\n])*"'  # basic string
    r"|'[^'\n]*'"  # literal string
    r"|#[^\n]*|[\[\]{}]|\n",  # comment, bracket, newline
    re.DOTALL,
)


def check_toml_depth(
    text: str, where: str, *, max_depth: int = 32, error: Error = PredsyncError
) -> None:
    """Refuse TOML whose arrays and inline tables nest deeper than ``max_depth``.

    Python's TOML parser recurses once per level and ends in ``RecursionError`` at about
    a thousand levels; no predsync file needs more than a few. Call this before
    ``tomllib.loads``: it scans the text once (strings and comments skipped) and raises
    one line naming the file and the line where the nesting becomes too deep.

    Examples
    --------
    >>> check_toml_depth("a = [[1, 2], [3]]  # [[[ in a comment", "x.toml")
    >>> check_toml_depth("a = " + "[" * 100 + "]" * 100, "x.toml")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.PredsyncError: x.toml: line 1: arrays or inline tables nested deeper than 32 ...
    """
    depth, line = 0, 1
    for m in _TOML_TOKEN.finditer(text):
        tok = m.group()
        if tok in "[{":
            depth += 1
            if depth > max_depth:
                raise error(
                    f"{where}: line {line}: arrays or inline tables nested deeper than "
                    f"{max_depth} levels"
                )
        elif tok in "]}":
            depth = max(0, depth - 1)
        elif tok == "\n":
            line += 1
        else:
            line += tok.count("\n")
