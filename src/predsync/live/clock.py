"""Each process's own step clock: absolute deadlines ``t0 + k * period``, no drift.

The launcher hands every process one start instant ``t0`` on the wall clock
(``CLOCK_REALTIME``, common to hosts whose clocks are synchronized, e.g. by PTP or
chrony). Each process converts it once to its monotonic clock and from then on steps at
``t0 + k * period`` on ``CLOCK_MONOTONIC``: a late step does not shift the later ones,
and a wall-clock adjustment during the run moves nothing.

While it waits for a deadline a process keeps receiving: :meth:`StepClock.wait_until`
calls ``poll(timeout_ns)`` (a DDS wait-set wait that returns early when data arrive)
until the deadline, and sleeps the last stretch.

Examples
--------
>>> import time
>>> clock = StepClock(time.time_ns() + 2_000_000, period_ns=1_000_000)
>>> late = clock.wait_until(clock.deadline(3)) - clock.deadline(3)
>>> 0 <= late < 50_000_000
True
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["StepClock", "realtime_offset_ns", "parse_duration_ns"]

#: the last stretch before a deadline is slept, not polled (ns)
SLEEP_TAIL_NS = 200_000


def realtime_offset_ns(samples: int = 5) -> int:
    """``CLOCK_REALTIME - CLOCK_MONOTONIC`` now (ns), from the tightest of ``samples`` reads."""
    best = None
    for _ in range(samples):
        m0 = time.monotonic_ns()
        r = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[0]:
            best = (m1 - m0, r - (m0 + m1) // 2)
    assert best is not None  # samples >= 1
    return best[1]


class StepClock:
    """Deadlines ``t0 + k * period`` on the monotonic clock.

    Parameters
    ----------
    t0_realtime_ns : int
        The start instant on the wall clock (``time.time_ns()`` scale).
    period_ns : int
    """

    def __init__(self, t0_realtime_ns: int, period_ns: int) -> None:
        self.period_ns = int(period_ns)
        self.t0 = int(t0_realtime_ns) - realtime_offset_ns()

    def deadline(self, k: int) -> int:
        """The monotonic instant (ns) at which step ``k`` is due."""
        return self.t0 + k * self.period_ns

    def wait_until(self, t_ns: int, poll: Callable[[int], None] | None = None) -> int:
        """Wait until the monotonic instant ``t_ns``, polling meanwhile; return the time then."""
        while True:
            now = time.monotonic_ns()
            left = t_ns - now
            if left <= 0:
                return now
            if poll is not None and left > SLEEP_TAIL_NS:
                poll(left - SLEEP_TAIL_NS)
            else:
                time.sleep(left / 1e9)


_UNITS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}


def parse_duration_ns(text: str) -> int:
    """``"20ms"``, ``"0.02s"``, ``"500us"`` or ``"20000000ns"`` in ns (a unit is required).

    Examples
    --------
    >>> parse_duration_ns("20ms"), parse_duration_ns("0.5s"), parse_duration_ns("250us")
    (20000000, 500000000, 250000)
    >>> parse_duration_ns("20")
    Traceback (most recent call last):
    ...
    ValueError: expected a duration with a unit (ns, us, ms, s) such as 20ms, got '20'
    """
    t = text.strip().lower()
    for unit in ("ns", "us", "ms", "s"):
        if t.endswith(unit):
            try:
                value = float(t[: -len(unit)])
            except ValueError:
                break
            ns = value * _UNITS[unit]
            if not ns > 0 or ns != ns or ns == float("inf"):
                raise ValueError(f"expected a duration > 0, got {text!r}")
            return int(round(ns))
    raise ValueError(f"expected a duration with a unit (ns, us, ms, s) such as 20ms, got {text!r}")
