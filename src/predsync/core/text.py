"""Text for people: table cells, missing values and fixed-width tables.

One definition of how a number, a missing value and a table read, for the command line,
the HTML pages and the domain code that prints tables (the comparison, the platoon).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ["MISSING", "is_missing", "format_cell", "is_text_column", "format_table"]

#: what a missing value prints as
MISSING = "\u2013"


def is_missing(value: Any) -> bool:
    """Whether ``value`` is ``None``, a float NaN or pandas' ``NA`` / ``NaT``.

    Examples
    --------
    >>> is_missing(None), is_missing(float("nan")), is_missing(0.0), is_missing("")
    (True, True, False, False)
    """
    if value is None:
        return True
    if isinstance(value, str | bytes | bool):
        return False
    try:
        return bool(value != value)  # NaN; pandas' NA raises TypeError in bool()
    except (TypeError, ValueError):
        return type(value).__name__ in ("NAType", "NaTType")


def format_cell(value: Any, spec: str = ".4g", missing: str = MISSING) -> str:
    """One table cell as text: numbers with ``spec``, booleans yes/no, missing as a dash.

    Whole numbers of 10,000 and more print in full with thousands separators (also as
    floats, where ``spec`` ends in ``g``), the way a person reads a population.

    Examples
    --------
    >>> format_cell(28.076330402733113), format_cell(43), format_cell(None)
    ('28.08', '43', '–')
    >>> format_cell(float("nan"), missing="never"), format_cell(True), format_cell(1e-16)
    ('never', 'yes', '1e-16')
    >>> format_cell(4e6), format_cell(215735), format_cell(0.0539, ".4f")
    ('4,000,000', '215,735', '0.0539')
    """
    if is_missing(value):
        return missing
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return "yes" if value else "no"
    if isinstance(value, int) or type(value).__name__.startswith(("int", "uint")):
        v = int(value)
        return f"{v:,}" if abs(v) >= 10_000 else str(v)
    if isinstance(value, float) or type(value).__name__.startswith("float"):
        x = float(value)
        if not math.isfinite(x):
            return "inf" if x > 0 else "-inf"
        if spec.endswith("g") and x.is_integer() and 1e4 <= abs(x) < 1e15:
            return f"{x:,.0f}"
        return format(x, spec)
    return str(value)


def is_text_column(rows: Sequence[dict[str, Any]], key: str) -> bool:
    vals = [r.get(key) for r in rows if not is_missing(r.get(key))]
    return bool(vals) and all(isinstance(v, str) for v in vals)


def format_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    """A fixed-width text table of ``rows`` with ``columns = [(key, header), ...]``.

    Text columns are left-aligned, numbers right-aligned; ``None`` prints as ``never``.

    Examples
    --------
    >>> print(format_table([{"m": "exact", "ise": 28.08, "k": None}],
    ...                    [("m", "method"), ("ise", "ISE"), ("k", "settled")]))
    method    ISE  settled
    ------  -----  -------
    exact   28.08    never
    """
    cells = [[format_cell(r[k], missing="never") for k, _ in columns] for r in rows]
    heads = [h for _, h in columns]
    left = [all(isinstance(r[k], str) for r in rows) for k, _ in columns]
    widths = [max(len(h), *(len(c[j]) for c in cells)) for j, h in enumerate(heads)]

    def line(items: list[str]) -> str:
        return "  ".join(
            s.ljust(w) if lf else s.rjust(w) for s, w, lf in zip(items, widths, left, strict=True)
        ).rstrip()

    lines = [line(heads), "  ".join("-" * w for w in widths)]
    lines += [line(c) for c in cells]
    return "\n".join(lines)
