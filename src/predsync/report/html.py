"""The HTML pages of the reports: one jinja2 environment, one base template, shared macros.

Every page of an output directory (``index.html`` of the paper reproduction,
``sir.html``, ``studies/NAME/index.html``) extends ``templates/base.html.j2``: the same
header, navigation, CSS and footer, self-contained (inline CSS, no script, images by
relative path). ``templates/macros.html.j2`` draws tables, key-value tables and figures;
its cells go through :func:`format_cell`, so a missing value (``None``, NaN, pandas'
``NA``) prints as a dash and never as ``<NA>`` or ``nan``.

A page is one call::

    from predsync.report.html import write_page
    write_page(out_dir / "sir.html", "sir.html.j2", "SIR study", site_root=out_dir, s=summary)

How a study page uses it (``templates/study.html.j2``)::

    from predsync.report.html import find_site_root, frame_table, write_page

    shown = ["case", *study.varied, "method", "controller", "ise", "settling_step",
             "max_exact_from", "T_max", "error"]          # the columns that fit the page
    columns, rows = frame_table(df, max_rows=20, columns=shown)  # a DataFrame -> table
    write_page(
        out_dir / "index.html", "study.html.j2", f"Study: {study.name}",
        site_root=find_site_root(out_dir),             # DIR when out_dir is DIR/studies/NAME
        study={"name": study.name, "description": study.description},
        parameters=[("cases", 40), ("methods", "exact, propagated")],  # (name, value) pairs
        headline=headline_lines(summary),               # aligned lines (monospace)
        summary_tables=[{"title": "...", "columns": [...], "rows": [...]}],  # optional
        figure={"src": "summary.png", "caption": "..."},  # optional
        results={"columns": columns, "rows": rows, "total": len(df),
                 "missing": {"settling_step": "never"}},      # optional: text per column
        files=["results.csv", "results.parquet", "study.json"],
    )

``columns`` are ``(key, header)`` pairs and ``rows`` dicts by key; text columns are
left-aligned, numbers right-aligned. Links in the navigation are to pages that exist
when the page is rendered, each under the label the page itself carries (``nav_label``,
kept in its ``<meta name="predsync-nav">``): ``DIR/index.html`` is "Paper example" when
the paper reproduction wrote it and "Live run" when ``predsync live --report`` did.
"""

from __future__ import annotations

import html
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from predsync.core import templates
from predsync.core.fileio import write_atomic

__all__ = [
    "environment",
    "frame_table",
    "find_site_root",
    "site_nav",
    "page_label",
    "render_page",
    "write_page",
]


def frame_table(
    df: Any, max_rows: int | None = None, columns: Iterable[str] | None = None
) -> tuple[list[tuple[str, str]], list[dict[str, Any]]]:
    """``(columns, rows)`` of a pandas DataFrame for the ``table`` macro.

    Parameters
    ----------
    df : pandas.DataFrame
    max_rows : int, optional
        Only the first rows.
    columns : iterable of str, optional
        The columns to show, in this order (all by default).

    Examples
    --------
    >>> import pandas as pd
    >>> from predsync.core.text import format_cell
    >>> cols, rows = frame_table(pd.DataFrame({"a": [1.5, None], "b": ["x", pd.NA]}))
    >>> cols, [format_cell(r["b"]) for r in rows]
    ([('a', 'a'), ('b', 'b')], ['x', '–'])
    """
    names = list(df.columns if columns is None else columns)
    part = df if max_rows is None else df.head(max_rows)
    rows = [dict(zip(names, rec, strict=True)) for rec in part[names].itertuples(index=False)]
    return [(str(n), str(n)) for n in names], rows


def find_site_root(page_dir: str | os.PathLike) -> Path | None:
    """The output directory a page belongs to: ``DIR`` for ``DIR/studies/NAME``, else ``None``.

    Examples
    --------
    >>> find_site_root("out/studies/delay_scale").as_posix(), find_site_root("elsewhere")
    ('out', None)
    """
    d = Path(page_dir)
    return d.parent.parent if d.parent.name == "studies" else None


_NAV_META = re.compile(r'<meta name="predsync-nav" content="([^"]*)">')
_TITLE = re.compile(r"<title>(.*?) · predsync</title>", re.S)


def page_label(path: str | os.PathLike) -> str | None:
    """The navigation label of the predsync page at ``path``; ``None`` for any other file.

    The label a page was written with (its ``<meta name="predsync-nav">``), else the title
    of a predsync page written before pages carried one.
    """
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            head = fh.read(4096)
    except OSError:
        return None
    found = _NAV_META.search(head) or _TITLE.search(head)
    return html.unescape(found.group(1)).strip() if found else None


def site_nav(site_root: Path | None, page: Path, label: str | None = None) -> list[dict[str, Any]]:
    """The navigation entries of ``page``: the pages of ``site_root`` that exist.

    Each entry is ``{"href", "label", "current"}``; hrefs are relative to ``page``'s
    directory. The candidates are ``index.html``, ``sir.html``, ``platoon.html`` and each
    ``studies/NAME/index.html``, in that order; each is listed under the label it carries
    (:func:`page_label`), ``page`` itself (which need not exist yet) under ``label``.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> _ = write_page(d / "index.html", "study.html.j2", "Study: demo", study={"name": "demo",
    ...     "description": ""}, headline=[], results={"columns": [], "rows": [], "total": 0})
    >>> site_nav(d, d / "sir.html", "SIR study")  # doctest: +NORMALIZE_WHITESPACE
    [{'href': 'index.html', 'label': 'Study: demo', 'current': False},
     {'href': 'sir.html', 'label': 'SIR study', 'current': True}]
    """
    page = Path(page)
    root = Path(site_root) if site_root is not None else page.parent
    candidates = [
        root / "index.html",
        root / "sir.html",
        root / "platoon.html",
        *sorted(root.glob("studies/*/index.html")),
    ]
    here = page.resolve()
    if here not in {c.resolve() for c in candidates}:
        candidates.append(page)
    nav = []
    for target in candidates:
        current = target.resolve() == here
        text = (label or page.stem) if current else page_label(target)
        if text is None:
            continue
        href = Path(os.path.relpath(target, page.parent)).as_posix()
        nav.append({"href": href, "label": text, "current": current})
    return nav


def environment() -> Any:
    """The jinja2 environment of the report's templates (``predsync/report/templates``)."""
    return templates.environment("predsync.report")


def render_page(
    template_name: str,
    title: str,
    *,
    nav: Sequence[dict[str, Any]] = (),
    nav_label: str | None = None,
    **context: Any,
) -> str:
    """Render ``templates/<template_name>`` (which extends ``base.html.j2``) to a string.

    Parameters
    ----------
    template_name : str
        ``index.html.j2``, ``sir.html.j2``, ``study.html.j2`` (see the module docstring
        for the context each expects).
    title : str
        The page title (``<title>`` and the header).
    nav : sequence of dict
        Navigation entries (:func:`site_nav`); none by default.
    nav_label : str, optional
        The page's label in the navigation of the other pages (default ``title``).
    **context
        The template's variables.

    Examples
    --------
    >>> page = render_page("study.html.j2", "Study: demo", study={"name": "demo",
    ...     "description": "a <b>demo</b>"}, headline=["2 cases"],
    ...     results={"columns": [("x", "x")], "rows": [{"x": None}], "total": 1})
    >>> page.startswith("<!DOCTYPE html>"), "a &lt;b&gt;demo&lt;/b&gt;" in page, "<NA>" in page
    (True, True, False)
    """
    from predsync import __version__

    template = environment().get_template(template_name)
    return template.render(
        title=title, nav=list(nav), nav_label=nav_label or title, version=__version__, **context
    )


def write_page(
    path: str | os.PathLike,
    template_name: str,
    title: str,
    *,
    site_root: str | os.PathLike | None = None,
    nav_label: str | None = None,
    **context: Any,
) -> Path:
    """Render a page with the navigation of ``site_root`` and write it atomically to ``path``.

    ``site_root`` is the output directory whose pages the navigation links (the page's
    own directory by default; :func:`find_site_root` for a study page); ``nav_label`` the
    page's label there (default ``title``).
    """
    path = Path(path)
    root = Path(site_root) if site_root is not None else None
    label = nav_label or title
    nav = site_nav(root, path, label)
    write_atomic(path, render_page(template_name, title, nav=nav, nav_label=label, **context))
    return path
