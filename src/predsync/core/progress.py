"""Progress of long work: a tqdm bar on a terminal, occasional plain lines elsewhere.

Both engines (and anything else that works for a while) use :class:`Progress` or the
iterator form :func:`progress`. Nothing is shown during the first ``delay`` seconds; then,
on a terminal, a tqdm bar; when stderr is a file or a pipe (a batch job, a CI log) a bar
would write thousands of carriage-return updates, so one plain line at most every
``interval`` seconds instead, and a last line when work that printed finishes::

    predsync: big10k exact batched: step 2,000/10,001 (20%), 12 s, about 48 s left
    predsync: big10k exact batched: 10,001 steps in 61 s
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any, TypeVar

__all__ = ["Progress", "progress"]

T = TypeVar("T")


class Progress:
    """Report ``n`` of ``total`` items done on ``stream`` (default stderr).

    Parameters
    ----------
    total : int
    desc : str
        What is running (``"paper-example exact"``).
    enabled : bool
        ``False``: nothing is shown.
    unit : str
        ``"step"``, ``"model"``, ...
    stream : file, optional
        Default ``sys.stderr``; a tqdm bar if it is a terminal, else plain lines.
    delay, interval : float
        Seconds before the first report; seconds between plain lines.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> p = Progress(4, "design", unit="model", stream=out, delay=0.0, interval=0.0)
    >>> p.update(2); p.update(2); p.close()
    >>> print(out.getvalue().strip())
    predsync: design: model 2/4 (50%), 0 s, about 0 s left
    predsync: design: model 4/4 (100%), 0 s, about 0 s left
    predsync: design: 4 models in 0 s
    """

    def __init__(
        self,
        total: int,
        desc: str,
        enabled: bool = True,
        *,
        unit: str = "step",
        stream: IO[str] | None = None,
        delay: float = 2.0,
        interval: float = 10.0,
    ) -> None:
        self.total, self.desc, self.enabled, self.unit = int(total), desc, enabled, unit
        self.stream = sys.stderr if stream is None else stream
        self.delay, self.interval = delay, interval
        self.n = 0
        self.t0 = time.perf_counter()
        self.next_at = self.t0 + delay
        self.printed = False
        self.bar: Any = None
        isatty = getattr(self.stream, "isatty", None)
        if enabled and isatty is not None and isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, unit=unit, delay=delay, file=self.stream)

    def update(self, k: int = 1) -> None:
        """``k`` more items done."""
        if not self.enabled:
            return
        self.n += k
        if self.bar is not None:
            self.bar.update(k)
            return
        now = time.perf_counter()
        if now >= self.next_at:
            el = now - self.t0
            left = el * (self.total - self.n) / self.n if self.n else 0.0
            pct = 100 * self.n // self.total if self.total else 100
            print(
                f"predsync: {self.desc}: {self.unit} {self.n:,}/{self.total:,} ({pct}%), "
                f"{el:.0f} s, about {left:.0f} s left",
                file=self.stream,
                flush=True,
            )
            self.printed = True
            self.next_at = now + self.interval

    def close(self) -> None:
        """The last line (only if a line was printed) or the bar's end."""
        if self.bar is not None:
            self.bar.close()
        elif self.printed:
            secs = time.perf_counter() - self.t0
            print(
                f"predsync: {self.desc}: {self.n:,} {self.unit}s in {secs:.0f} s",
                file=self.stream,
                flush=True,
            )
            self.printed = False


def _iterate(items: Iterable[T], bar: Progress) -> Iterator[T]:
    try:
        for item in items:
            yield item
            bar.update()
    except GeneratorExit:  # the loop stopped early (an error, Ctrl-C): no "done" line
        bar.printed = False
        raise
    finally:
        bar.close()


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
    """``items``, reporting progress (:class:`Progress`, unit ``step``) if ``enabled``.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> list(progress(range(3), 3, "demo", stream=out, delay=0.0, interval=0.0))
    [0, 1, 2]
    >>> print(out.getvalue().splitlines()[0])
    predsync: demo: step 1/3 (33%), 0 s, about 0 s left
    >>> out.getvalue().splitlines()[-1]
    'predsync: demo: 3 steps in 0 s'
    """
    if not enabled:
        return items
    bar = Progress(total, desc, True, stream=stream, delay=delay, interval=interval)
    return _iterate(items, bar)
