"""Checked conversions of user input, shared by scenario files, study files and the API.

Every value that enters predsync from a file or a call passes one of these functions. Each
returns the normalised value (a finite ``float64`` array, an ``int``, a ``float``, one of
a set of names) or raises one line that names the field and says what was expected::

    agents[2].B: row 1, column 3: expected a number, got 'x'

The functions raise ``error`` (default :class:`~predsync.core.errors.PredsyncError`); scenario
code passes :class:`~predsync.core.errors.ScenarioError`, study code
:class:`~predsync.core.errors.StudyError`.

Conversions are *checked*: an integer of a few hundred digits, which ``float()`` cannot
represent, is refused with the field's name like any other non-finite number, and so is
a magnitude above ``max_abs`` where a caller sets one (scenario files use
:data:`MAX_MAGNITUDE`). Integer fields have documented ranges (:data:`MAX_DELAY`,
:data:`MAX_STEPS`, :data:`MAX_SEED`, :data:`MAX_COUNT`), so that a delay of ``2**63`` is
refused where it enters, not as an ``OverflowError`` deep inside a run.
:func:`parse_toml` reads TOML text for every file format: it accepts a UTF-8 byte-order
mark and refuses nesting deeper than :data:`MAX_TOML_DEPTH` in one line.

Examples
--------
>>> as_matrix([[1, 2], [3, 4]], "exosystem.S")
array([[1., 2.],
       [3., 4.]])
>>> as_float(10**400, "protocol.beta")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.PredsyncError: protocol.beta: expected a finite number, got an integer of ...
>>> as_int(0, "steps", minimum=1)
Traceback (most recent call last):
...
predsync.core.errors.PredsyncError: steps: expected an integer >= 1, got 0
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError

__all__ = [
    "MAX_MAGNITUDE",
    "MAX_DELAY",
    "MAX_STEPS",
    "MAX_SEED",
    "MAX_COUNT",
    "MAX_TOML_DEPTH",
    "parse_toml",
    "describe",
    "is_number",
    "is_integer",
    "shape_text",
    "plural",
    "check_keys",
    "to_float",
    "as_float",
    "as_int",
    "as_probability",
    "as_choice",
    "as_matrix",
    "as_vector",
    "given_fields",
]

Error = type[PredsyncError]

#: the largest magnitude of a real number in a scenario (matrix entries, initial states,
#: weights, beta, LQR weights): ``|x| <= 1e12``. Products of two such numbers and sums over
#: long runs stay far inside float64's range (1.8e308), and no physical model in consistent
#: units needs more (docs/scenario-format.md#ranges)
MAX_MAGNITUDE: float = 1e12
#: the largest delay ``tau_{j,i}``, in time steps (a million steps: 1000 s at 1 ms)
MAX_DELAY: int = 1_000_000
#: the largest horizon ``K`` (``steps``); what fits in memory is decided per run
#: (:mod:`predsync.simulation.resources`)
MAX_STEPS: int = 1_000_000_000
#: the largest random seed (it must fit a signed 64-bit integer in result files)
MAX_SEED: int = 2**63 - 1
#: the largest count (agents, edges, draws, cases) any input may ask for
MAX_COUNT: int = 10_000_000
#: the deepest nesting of arrays and tables in a TOML input file
MAX_TOML_DEPTH: int = 32


def _nested_deeper(data: Any, limit: int) -> bool:
    """Whether some table or array of parsed TOML (dicts and lists) is nested deeper than
    ``limit`` (level by level, no recursion; no key paths: :func:`_depth_path` names the
    place)."""
    level = [data]
    for _ in range(limit):
        deeper = []
        for value in level:
            for v in value.values() if isinstance(value, dict) else value:
                if isinstance(v, (dict, list)):
                    deeper.append(v)
        if not deeper:
            return False
        level = deeper
    return True


def _depth_path(data: Any, limit: int) -> tuple[int, str] | None:
    """The first value nested deeper than ``limit`` (its depth and key path), else ``None``.

    Iterative, so that it cannot itself run out of stack.
    """
    stack: list[tuple[Any, int, str]] = [(data, 0, "")]
    while stack:
        value, depth, path = stack.pop()
        if isinstance(value, Mapping):
            items = [(f"{path}.{k}" if path else str(k), v) for k, v in value.items()]
        elif isinstance(value, list):
            items = [(f"{path}[{n}]", v) for n, v in enumerate(value)]
        else:
            continue
        if depth >= limit:
            return depth + 1, path or "top level"
        stack.extend((v, depth + 1, p) for p, v in items)
    return None


def parse_toml(
    text: str, source: str, *, max_depth: int = MAX_TOML_DEPTH, error: Error = PredsyncError
) -> dict[str, Any]:
    """Parse TOML text: a leading byte-order mark is accepted, every failure is one line.

    Parameters
    ----------
    text : str
        The file's text.
    source : str
        Starts every message (a file name).
    max_depth : int
        The deepest nesting of arrays and tables accepted.
    error : type
        The exception raised (:class:`ScenarioError` for scenarios, ...).

    Raises
    ------
    PredsyncError
        ``"<source>: malformed TOML: <tomllib's message> (at line L, column C)"`` or
        ``"<source>: <key>: nested N levels deep; expected at most 32"``.

    Examples
    --------
    >>> parse_toml("\\ufeffsteps = 3\\n", "s.toml")
    {'steps': 3}
    >>> parse_toml("a = " + "[" * 5000 + "]" * 5000, "s.toml")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: s.toml: malformed TOML: arrays or tables nested too ...
    >>> parse_toml("a = [[[[1]]]]", "s.toml", max_depth=3)
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: s.toml: a[0][0]: nested 4 levels deep; expected at most 3
    """
    import tomli as toml  # the standard library's tomllib, compiled (about twice as fast)

    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        data = toml.loads(text)
    except toml.TOMLDecodeError as exc:
        raise error(f"{source}: malformed TOML: {exc}") from None
    except RecursionError:
        raise error(
            f"{source}: malformed TOML: arrays or tables nested too deeply "
            f"(expected at most {max_depth} levels)"
        ) from None
    deep = _depth_path(data, max_depth) if _nested_deeper(data, max_depth) else None
    if deep is not None:
        where, depth = deep[1], deep[0]
        raise error(f"{source}: {where}: nested {depth} levels deep; expected at most {max_depth}")
    return data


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
    if type(x) is float or type(x) is int:
        return True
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
    if type(x) is int:
        return True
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
    predsync.core.errors.PredsyncError: edges[0]: unknown key 'dealy' (did you mean 'delay'?); ...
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


def _bound_text(x: float) -> str:
    """``1e12`` for a power of ten, else ``%g`` (``0.5``)."""
    if x > 0 and math.log10(x) == int(math.log10(x)) and abs(x) >= 1e5:
        return f"1e{int(math.log10(x))}"
    return f"{x:g}"


def as_float(
    value: Any,
    where: str,
    *,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    max_abs: float | None = None,
    context: str = "",
    error: Error = PredsyncError,
) -> float:
    """A finite float (``> 0`` with ``positive``, within ``[minimum, maximum]`` if given,
    of magnitude at most ``max_abs`` if given).

    Examples
    --------
    >>> as_float(3, "protocol.q_weight", positive=True)
    3.0
    >>> as_float(-1.0, "protocol.q_weight", positive=True)
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: protocol.q_weight: expected a finite number > 0, got -1.0
    >>> as_float(1e300, "edges[0].weight", positive=True, max_abs=MAX_MAGNITUDE)
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: edges[0].weight: expected a number in (0, 1e12], got 1e+300
    """
    if (  # fast path for the common case (a file's floats); every other value is checked below
        type(value) is float
        and math.isfinite(value)
        and minimum is None
        and maximum is None
        and (max_abs is None or abs(value) <= max_abs)
        and (value > 0 or not positive)
    ):
        return value
    what = "a finite number > 0" if positive else "a finite number"
    if minimum is not None and maximum is not None:
        what = f"a number in [{minimum:g}, {maximum:g}]"
    elif minimum is not None:
        what = f"a number >= {minimum:g}"
    elif maximum is not None:
        what = f"a finite number <= {maximum:g}"
    elif max_abs is not None:
        bound = _bound_text(max_abs)
        what = f"a number in (0, {bound}]" if positive else f"a number in [-{bound}, {bound}]"
    ctx = f" ({context})" if context else ""
    if not is_number(value):
        raise error(f"{where}: expected {what}, got {describe(value)}{ctx}")
    x = to_float(value)
    bad = (
        not math.isfinite(x)
        or (positive and not x > 0)
        or (minimum is not None and x < minimum)
        or (maximum is not None and x > maximum)
        or (max_abs is not None and abs(x) > max_abs)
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
    predsync.core.errors.PredsyncError: delay: expected an integer >= 1, got the non-integer ...
    >>> as_int(2**63, "edges[0].delay", minimum=1, maximum=MAX_DELAY)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: edges[0].delay: expected an integer in 1..1,000,000, ...
    """
    if type(value) is int and value >= minimum and (maximum is None or value <= maximum):
        return value  # fast path for the common case; every other value is checked below
    expected = f"an integer >= {minimum}{what}"
    if maximum is not None:
        expected = f"an integer in {minimum:,}..{maximum:,}{what}"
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


def as_probability(
    value: Any,
    where: str,
    *,
    low_open: bool = False,
    high_open: bool = True,
    context: str = "",
    error: Error = PredsyncError,
) -> float:
    """A probability in ``[0, 1)`` (default) or another of the four intervals of 0 and 1.

    ``low_open`` excludes 0 and ``high_open`` excludes 1; the message names the interval.

    Examples
    --------
    >>> as_probability(0.1, "edges[0].loss")
    0.1
    >>> as_probability(1, "edges[0].loss")
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: edges[0].loss: expected a probability in [0, 1), got 1
    >>> as_probability(0.0, "burst.p_bad_to_good", low_open=True, high_open=False)
    ... # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: burst.p_bad_to_good: expected a probability in (0, 1], ...
    """
    interval = f"{'(' if low_open else '['}0, 1{')' if high_open else ']'}"
    ctx = f" ({context})" if context else ""
    if not is_number(value):
        raise error(f"{where}: expected a probability in {interval}, got {describe(value)}{ctx}")
    x = to_float(value)
    ok = math.isfinite(x) and (x > 0 if low_open else x >= 0) and (x < 1 if high_open else x <= 1)
    if not ok:
        got = describe(value) if is_integer(value) else _number_text(value, x)
        raise error(f"{where}: expected a probability in {interval}, got {got}{ctx}")
    return x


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


def _floats_only(value: list) -> bool:
    """A non-empty list of Python floats, or of equally long non-empty lists of them (the
    common case of a file, converted without the per-entry checks when all are finite)."""
    if not value:
        return False
    if type(value[0]) is not list:
        return all(type(x) is float for x in value)
    n = len(value[0])
    return (
        n > 0
        and all(type(r) is list and len(r) == n for r in value)
        and all(type(x) is float for r in value for x in r)
    )


def _finite_array(arr: np.ndarray, where: str, error: Error, max_abs: float | None) -> None:
    if np.isfinite(arr).all() and (max_abs is None or (np.abs(arr) <= max_abs).all()):
        return
    bad = ~np.isfinite(arr)
    if max_abs is not None:
        bad |= np.abs(arr) > max_abs
    idx = np.argwhere(bad)
    if len(idx):
        pos = tuple(int(v) for v in idx[0])
        loc = f"row {pos[0] + 1}, column {pos[1] + 1}" if arr.ndim == 2 else f"entry {pos[0] + 1}"
        what = (
            "a finite number"
            if max_abs is None or not np.isfinite(arr[pos])
            else f"a number of magnitude <= {_bound_text(max_abs)}"
        )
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
    predsync.core.errors.PredsyncError: agents[1].A: expected a matrix (...), got a list of numbers
    """
    if value is None:
        raise error(f"{where}: required key is missing")
    if type(value) is list and value and type(value[0]) is list and _floats_only(value):
        arr = np.array(value, dtype=float)
        if np.isfinite(arr).all():
            _finite_array(arr, where, error, max_abs)
            return arr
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
    if type(value) is list and value and type(value[0]) is not list and _floats_only(value):
        arr = np.array(value, dtype=float)
        if np.isfinite(arr).all():
            _finite_array(arr, where, error, max_abs)
            return arr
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


def given_fields(spec: Any) -> dict[str, Any]:
    """The fields of a dataclass ``spec`` that are set (not ``None``), in field order: what a
    table of optional keys says.

    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class T:
    ...     a: int | None = None
    ...     b: int | None = None
    >>> given_fields(T(b=2))
    {'b': 2}
    """
    from dataclasses import fields

    return {
        f.name: getattr(spec, f.name) for f in fields(spec) if getattr(spec, f.name) is not None
    }
