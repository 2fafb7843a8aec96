"""The jinja2 environment every HTML template of predsync is rendered with.

Autoescaped, strict about undefined names, with the filters of :mod:`predsync.core.text`
(``cell``, ``missing``, ``is_text_column``); one environment per package holding templates.
"""

from __future__ import annotations

import functools
from typing import Any

from predsync.core.text import format_cell, is_missing, is_text_column

__all__ = ["environment"]


@functools.cache
def environment(package: str) -> Any:
    """The jinja2 environment of the templates in ``package``'s ``templates`` folder.

    Examples
    --------
    >>> env = environment("predsync.report")
    >>> env.from_string("{{ x | cell }}").render(x=28.0763)
    '28.08'
    """
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader(package, "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["cell"] = format_cell
    env.tests["missing"] = is_missing
    env.globals["is_text_column"] = is_text_column
    return env
