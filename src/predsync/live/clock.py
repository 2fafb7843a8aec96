"""Each process's own step clock: absolute deadlines ``t0 + k * period``, no drift.

Every process keeps its own clock, :class:`NodeClock`: ``CLOCK_MONOTONIC`` on the wall-clock
scale (``CLOCK_REALTIME`` read once at start), so a wall-clock adjustment during the run
moves nothing. The start instant ``t0`` is a reading of the *exosystem's* clock
(the exosystem picks it); an agent steps at the reading ``L`` of its own clock with
``L + theta(L) = t0 + k * period``, ``theta`` its estimated offset to the exosystem
(:mod:`predsync.live.timesync`, re-estimated through the run), so a late step does not shift
the later ones and a clock that drifts is followed. ``NodeClock(offset_ns, ppm)`` makes the
clock wrong on purpose, ``offset_ns`` ahead and ``ppm`` fast (``--clock-error``).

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
>>> wrong = NodeClock(offset_ns=700_000_000, ppm=80.0)
>>> abs(wrong.now() - time.time_ns() - 700_000_000) < 5_000_000
True
>>> m = time.monotonic_ns() + 10**9
>>> abs(wrong.mono_of(wrong.local(m)) - m) <= 1
True
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from predsync.live.timesync import OffsetEstimator

__all__ = ["NodeClock", "StepClock", "realtime_offset_ns", "parse_duration_ns"]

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


class NodeClock:
    """This process's clock in ns on the wall-clock scale, optionally wrong on purpose.

    ``local(m) = m + base + offset_ns + ppm 1e-6 (m - m_0)`` for the monotonic reading ``m``,
    ``base`` = ``CLOCK_REALTIME - CLOCK_MONOTONIC`` at construction and ``m_0`` the monotonic
    time then.
    """

    def __init__(self, offset_ns: int = 0, ppm: float = 0.0) -> None:
        self.base = realtime_offset_ns()
        self.m0 = time.monotonic_ns()
        self.offset_ns = int(offset_ns)
        self.rate = float(ppm) * 1e-6

    def local(self, mono_ns: int) -> int:
        """The reading of this clock at the monotonic instant ``mono_ns``."""
        return mono_ns + self.base + self.offset_ns + int(round(self.rate * (mono_ns - self.m0)))

    def now(self) -> int:
        """The reading of this clock now."""
        return self.local(time.monotonic_ns())

    def mono_of(self, local_ns: int) -> int:
        """The monotonic instant at which this clock reads ``local_ns``."""
        d = local_ns - self.base - self.offset_ns - self.m0
        return self.m0 + int(round(d / (1.0 + self.rate)))


class StepClock:
    """Deadlines ``t0 + k * period`` (the exosystem's clock) as monotonic instants.

    Parameters
    ----------
    t0_ns : int
        The start instant on the exosystem's clock (``time.time_ns()`` scale when the
        clocks agree).
    period_ns : int
    clock : NodeClock, optional
        This process's clock (default: the host's, without error).
    estimator : OffsetEstimator, optional
        The exosystem's clock minus this one (default: none, the exosystem itself or
        clocks that agree).
    """

    def __init__(
        self,
        t0_ns: int,
        period_ns: int,
        clock: NodeClock | None = None,
        estimator: OffsetEstimator | None = None,
    ) -> None:
        self.period_ns = int(period_ns)
        self.t0_ns = int(t0_ns)
        self.clock = clock if clock is not None else NodeClock()
        self.estimator = estimator

    def local_deadline(self, k: int) -> int:
        """The reading of this process's clock at which step ``k`` is due."""
        due = self.t0_ns + k * self.period_ns
        return due if self.estimator is None else self.estimator.local_of(due)

    def deadline(self, k: int) -> int:
        """The monotonic instant (ns) at which step ``k`` is due."""
        return self.clock.mono_of(self.local_deadline(k))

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
