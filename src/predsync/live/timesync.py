"""Aligned clocks without PTP: a two-way time transfer to the exosystem over the run's DDS domain.

The exact predictor needs every node to step at ``t0 + k * period`` on *one* time scale. On
hosts whose clocks disagree (no PTP, no chrony, a board without a real-time clock) a live
node therefore estimates the offset of its own clock to the exosystem's, NTP-style: it sends
a request stamped ``t1`` on its clock, the exosystem stamps its arrival ``t2`` and its reply
``t3`` on its own clock, and the node stamps the reply's arrival ``t4``. With the forward and
return legs equally long, the exosystem's clock minus the node's is

.. math::

    \\theta = \\frac{(t_2 - t_1) + (t_3 - t_4)}{2}, \\qquad
    \\delta = (t_4 - t_1) - (t_3 - t_2)

(``delta``: the round trip without the exosystem's own time). An asymmetry of the legs
biases ``theta`` by half of it, and a leg's asymmetry is at most the round trip, so the
exchanges with the smallest ``delta`` are the trustworthy ones (NTP's clock filter).
:class:`OffsetEstimator` keeps the recent exchanges and takes the faster half by ``delta``.
Once they span :data:`DRIFT_SPAN_NS` it fits ``theta(t) = a + b (t - t_ref)`` by weighted
least squares (weights ``1 / delta``): ``b`` is the drift of the node's clock against the
exosystem's. Before that ``b = 0`` and ``a`` is the median of the exchanges of the last
:data:`RECENT_NS`: a drift of 100 ppm cannot be told from a noise of 0.3 ms in less than
a few seconds, but the offset it accumulates is followed by re-estimating through the run
(docs/live.md#aligned-clocks-without-ptp).

A node's step ``k`` is then due when its own clock reads ``L`` with
``L + theta(L) = t0 + k * period`` (:meth:`OffsetEstimator.local_of`), ``t0`` being on the
exosystem's clock.

``--clock-error NODE:OFFSET[:PPM]`` makes a node's clock wrong on purpose
(:class:`predsync.live.clock.NodeClock`), to test all this on hosts whose clocks agree.

Examples
--------
A clock 0.5 s behind the exosystem's and 50 ppm slow, exchanges with 1 ms legs,
and every third one 0.2 ms longer one way:

>>> est = OffsetEstimator()
>>> true = lambda t: 500_000_000 + 50e-6 * t        # exosystem - node at node time t
>>> for n in range(100):
...     t1 = n * 250_000_000
...     fwd, back = 1_000_000 + (0 if n % 3 else 200_000), 1_000_000
...     t2 = t1 + true(t1) + fwd
...     t3 = t2 + 50_000
...     t4 = t3 - true(t1) + back
...     _ = est.add(t1, int(t2), int(t3), int(t4))
>>> t = 25_000_000_000
>>> abs(est.offset_at(t) - true(t)) < 20_000          # within 20 us
True
>>> round(est.drift_ppm)
50
>>> parse_clock_error("2:+0.7s:+80ppm")
ClockError(node=2, offset_ns=700000000, ppm=80.0)
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ClockError",
    "OffsetEstimator",
    "parse_clock_error",
    "four_timestamps",
    "DRIFT_SPAN_NS",
    "MAX_DRIFT_PPM",
]

#: exchanges kept for the estimate (the newest)
WINDOW = 128
#: the fit estimates a drift once the kept exchanges span this long (ns)
DRIFT_SPAN_NS = 20_000_000_000
#: without a drift, the offset is the median of the exchanges of this last stretch (ns)
RECENT_NS = 4_000_000_000
#: a drift estimate is clipped to +-this (ppm): quartz is within +-100 ppm
MAX_DRIFT_PPM = 1000.0
#: exchanges needed before a node is aligned
ALIGNED_AFTER = 12
#: the largest clock error --clock-error accepts
MAX_ERROR_NS = 3600 * 1_000_000_000


def four_timestamps(t1: int, t2: int, t3: int, t4: int) -> tuple[float, int]:
    """``(theta, delta)`` of one exchange: the offset of the server's clock to the client's
    (ns, as a float: a half) and the round trip without the server's time (ns).

    >>> four_timestamps(0, 1_000_300, 1_000_400, 600)
    (1000050.0, 500)
    """
    return ((t2 - t1) + (t3 - t4)) / 2.0, int((t4 - t1) - (t3 - t2))


class OffsetEstimator:
    """The exosystem's clock minus this node's, ``theta(t) = a + b (t - t_ref)``, from exchanges.

    Parameters
    ----------
    window : int
        How many of the newest exchanges are kept.
    """

    def __init__(self, window: int = WINDOW) -> None:
        self._samples: deque[tuple[int, float, int]] = deque(maxlen=window)
        self.a = 0.0
        self.b = 0.0
        self.t_ref = 0
        self.count = 0

    @property
    def aligned(self) -> bool:
        """Enough exchanges for the offset (:data:`ALIGNED_AFTER`)."""
        return self.count >= ALIGNED_AFTER

    @property
    def drift_ppm(self) -> float:
        """The fitted drift ``b`` in ppm (the exosystem's clock gains this much on ours)."""
        return self.b * 1e6

    def best_delay_ns(self) -> int | None:
        """The smallest round trip of the kept exchanges."""
        return min((d for _, _, d in self._samples), default=None)

    def add(self, t1: int, t2: int, t3: int, t4: int) -> tuple[float, int]:
        """Take one exchange into the estimate; its ``(theta, delta)``."""
        theta, delta = four_timestamps(t1, t2, t3, t4)
        if delta < 0 or t4 < t1:  # impossible: a clock stepped meanwhile, or a stale reply
            return theta, delta
        self._samples.append(((t1 + t4) // 2, theta, delta))
        self.count += 1
        self._fit()
        return theta, delta

    def _fit(self) -> None:
        s = np.array(self._samples, dtype=float)
        t, theta, delta = s[:, 0], s[:, 1], s[:, 2]
        good = delta <= np.median(delta)  # the faster half: the smaller the asymmetry
        t, theta, delta = t[good], theta[good], delta[good]
        self.t_ref = int(t[-1])
        tc = t - self.t_ref
        if tc[-1] - tc[0] >= DRIFT_SPAN_NS and t.size >= 8:
            w = 1.0 / np.maximum(delta, 1.0)
            b, a = np.polyfit(tc, theta, 1, w=w)
            lim = MAX_DRIFT_PPM * 1e-6
            self.b = float(min(max(b, -lim), lim))
            self.a = float(np.average(theta - self.b * tc, weights=w))
        else:
            self.b = 0.0
            recent = tc >= tc[-1] - RECENT_NS
            if recent.sum() < 4:
                recent[-4:] = True
            self.a = float(np.median(theta[recent]))

    def offset_at(self, t_local: int) -> int:
        """``theta`` at this node's clock reading ``t_local`` (ns)."""
        return int(round(self.a + self.b * (t_local - self.t_ref)))

    def local_of(self, t_exo: int) -> int:
        """The reading ``L`` of this node's clock at the exosystem's ``t_exo``:
        ``L + theta(L) = t_exo``."""
        return int(round((t_exo - self.a + self.b * self.t_ref) / (1.0 + self.b)))


@dataclass(frozen=True)
class ClockError:
    """An emulated wrong clock: ``offset_ns`` ahead and ``ppm`` fast (negative: behind, slow)."""

    node: int
    offset_ns: int
    ppm: float = 0.0

    def describe(self) -> str:
        """``node 1: +0.5 s, +50 ppm``."""
        return f"node {self.node}: {self.offset_ns / 1e9:+g} s, {self.ppm:+g} ppm"


def _signed_duration_ns(text: str) -> int:
    """``+0.7s``, ``-800ms``, ``0s`` in ns (a unit is required, the sign is optional)."""
    from predsync.live.clock import parse_duration_ns

    t = text.strip().lower()
    sign = -1 if t.startswith("-") else 1
    body = t[1:] if t[:1] in ("+", "-") else t
    m = re.fullmatch(r"([0-9]*\.?[0-9]*)(ns|us|ms|s)", body)
    if m and m.group(1) and float(m.group(1)) == 0.0:
        return 0
    return sign * parse_duration_ns(body)


def parse_clock_error(text: str) -> ClockError:
    """``NODE:OFFSET[:PPM]`` (``2:+0.7s:+80ppm``, ``3:-800ms``) as a :class:`ClockError`.

    Raises ``ValueError`` with what was expected.
    """
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"expected NODE:OFFSET[:PPM] such as 2:+0.7s:+80ppm, got {text!r}")
    try:
        node = int(parts[0])
    except ValueError:
        node = -1
    if node < 0:
        raise ValueError(f"expected a node number >= 0 before the first ':', got {text!r}")
    try:
        offset = _signed_duration_ns(parts[1])
    except ValueError:
        raise ValueError(
            f"expected an offset with a unit such as +0.7s, 0.7s or -800ms, got {parts[1]!r}"
        ) from None
    if abs(offset) > MAX_ERROR_NS:
        raise ValueError(f"expected an offset within +-1 h, got {parts[1]!r}")
    ppm = 0.0
    if len(parts) == 3:
        p = parts[2].strip().lower()
        p = p[:-3] if p.endswith("ppm") else p
        try:
            ppm = float(p)
        except ValueError:
            raise ValueError(f"expected a drift in ppm such as +80ppm, got {parts[2]!r}") from None
        if not abs(ppm) <= MAX_DRIFT_PPM / 2:
            raise ValueError(
                f"expected a drift within +-{MAX_DRIFT_PPM / 2:g} ppm, got {parts[2]!r}"
            )
    return ClockError(node, offset, ppm)
