"""Checked conversions of scenario input: :mod:`predsync.core.validation`, raising
:class:`~predsync.core.errors.ScenarioError` (one line naming the field)."""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from predsync.core import validation
from predsync.core.errors import ScenarioError
from predsync.core.vocabulary import DELAY_ROUNDING
from predsync.scenario import timebase

__all__ = [
    "fail",
    "describe",
    "is_number",
    "is_integer",
    "shape_text",
    "plural",
    "check_keys",
    "MAX_ABS",
    "as_matrix",
    "as_vector",
    "choice",
    "finite",
    "integer",
    "flag",
    "time_dt",
    "as_rounding",
]


fail = ScenarioError
describe = validation.describe
is_number = validation.is_number
is_integer = validation.is_integer
shape_text = validation.shape_text
plural = validation.plural
check_keys = partial(validation.check_keys, error=ScenarioError)
#: every real number of a scenario is finite and of magnitude <= MAX_MAGNITUDE
MAX_ABS = validation.MAX_MAGNITUDE
as_matrix = partial(validation.as_matrix, max_abs=MAX_ABS, error=ScenarioError)
as_vector = partial(validation.as_vector, max_abs=MAX_ABS, error=ScenarioError)
choice = partial(validation.as_choice, error=ScenarioError)


def finite(value: Any, where: str, *, positive: bool = False, context: str = "") -> float:
    return validation.as_float(
        value, where, positive=positive, max_abs=MAX_ABS, context=context, error=ScenarioError
    )


def integer(
    value: Any, where: str, *, minimum: int, maximum: int, what: str = "", context: str = ""
) -> int:
    return validation.as_int(
        value,
        where,
        minimum=minimum,
        maximum=maximum,
        what=what,
        context=context,
        error=ScenarioError,
    )


def flag(value: Any, where: str) -> bool:
    """A boolean key (``true`` / ``false``), checked."""
    if not isinstance(value, bool | np.bool_):
        raise fail(f"{where}: expected true or false, got {describe(value)}")
    return bool(value)


def time_dt(dt: Any) -> float | None:
    """The scenario's sampling period, checked (``None``: steps only)."""
    return None if dt is None else timebase.check_dt(dt)


def as_rounding(value: Any, where: str) -> str | None:
    """A ``rounding`` key (:data:`~predsync.core.vocabulary.DELAY_ROUNDING`), checked."""
    return None if value is None else choice(value, DELAY_ROUNDING, where)
