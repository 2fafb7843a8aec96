"""Progress of a long loop: a tqdm bar on a terminal, occasional plain lines elsewhere.

Both engines (and anything else that loops for a while) use :func:`progress`. On a
terminal it shows a tqdm bar after ``delay`` seconds; when stderr is a file or a pipe
(a batch job, a CI log) a bar would write thousands of carriage-return updates, so it
prints one plain line at most every ``interval`` seconds instead, and a last line when a
loop that printed finishes::

    predsync: big10k exact: step 2,000/10,001 (20%), 12 s, about 48 s left
    predsync: big10k exact: 10,001 steps in 61 s
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, TypeVar

__all__ = ["progress"]

T = TypeVar("T")


def _plain(
    items: Iterable[T], total: int, desc: str, stream: IO[str], delay: float, interval: float
) -> Iterator[T]:
    t0 = time.perf_counter()
    next_at = t0 + delay
    printed = False
    n = 0
    for n, item in enumerate(items, 1):
        yield item
        now = time.perf_counter()
        if now >= next_at:
            el = now - t0
            left = el * (total - n) / n if n else 0.0
            pct = 100 * n // total if total else 100
            print(
                f"predsync: {desc}: step {n:,}/{total:,} ({pct}%), {el:.0f} s, "
                f"about {left:.0f} s left",
                file=stream,
                flush=True,
            )
            printed = True
            next_at = now + interval
    if printed:
        print(
            f"predsync: {desc}: {n:,} steps in {time.perf_counter() - t0:.0f} s",
            file=stream,
            flush=True,
        )


def progress(
    items: Iterable[T],
    total: int,
    desc: str,
    enabled: bool = True,
    *,
    stream: IO[str] | None = None,
    delay: float = 2.0,
    interval: float = 10.0,
) -> Iterable[T]:
    """``items``, reporting progress on ``stream`` (default stderr) if ``enabled``.

    Parameters
    ----------
    items : iterable
    total : int
        Number of items (for the percentage and the time left).
    desc : str
        What is running (``"paper-example exact"``).
    enabled : bool
        ``False``: ``items`` unchanged.
    stream : file, optional
        Default ``sys.stderr``; a tqdm bar if it is a terminal, else plain lines.
    delay, interval : float
        Seconds before the first report; seconds between plain lines.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> list(progress(range(3), 3, "demo", stream=out, delay=0.0, interval=0.0))
    [0, 1, 2]
    >>> print(out.getvalue().splitlines()[0])  # doctest: +ELLIPSIS
    predsync: demo: step 1/3 (33%), 0 s, about 0 s left
    >>> out.getvalue().splitlines()[-1]  # doctest: +ELLIPSIS
    'predsync: demo: 3 steps in 0 s'
    """
    if not enabled:
        return items
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        from tqdm.auto import tqdm

        return tqdm(items, total=total, desc=desc, unit="step", delay=delay, file=stream)
    return _plain(items, total, desc, stream, delay, interval)
