"""Latencies drawn in seconds: the laws of a physical channel (docs/time.md#physical-channels).

A channel with a latency key in seconds -- ``jitter_s``, ``true_delay_s``,
``latency_quantiles_s`` -- or an edge of the ``[network] trace`` draws every message's latency
``L`` in seconds; the message is used ``latency_steps(L, dt)`` steps after it was sent
(:func:`predsync.scenario.timebase.latency_steps`). :class:`Latency` is one edge's law;
:func:`physical_latency` resolves it from the edge's keys (:mod:`predsync.scenario.channels`
calls it); :func:`check_seconds` and :func:`check_quantiles` check the keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core import validation
from predsync.core.errors import ScenarioError

if TYPE_CHECKING:
    from predsync.scenario.model import Scenario

__all__ = [
    "PHYSICAL_KEYS",
    "MAX_QUANTILES",
    "Latency",
    "what_of",
    "check_seconds",
    "check_quantiles",
    "physical_latency",
    "trace_latencies",
]

Array = np.ndarray

#: the channel keys that draw each message's latency in seconds: with ``dt``, a channel with
#: one of them is *physical*
PHYSICAL_KEYS: tuple[str, ...] = ("jitter_s", "true_delay_s", "latency_quantiles_s")
#: the most entries of a ``latency_quantiles_s`` table
MAX_QUANTILES = 100_001


@dataclass(frozen=True, eq=False)
class Latency:
    """An edge's latency in seconds, drawn per message (docs/time.md#physical-channels).

    One of three laws: ``base_s + U jitter_s`` with ``U`` uniform in ``[0, 1)`` (the keys
    ``true_delay_s``/``delay_s`` and ``jitter_s``); the quantile table ``quantiles_s`` at
    equally spaced levels ``0..1``, drawn as ``F^-1(U)`` by linear interpolation
    (``latency_quantiles_s``); or a trace's per-message latencies ``trace_s`` (``nan``:
    lost), replayed in order and cycled (``[network] trace``). A message with latency ``L``
    is used ``latency_steps(L, dt)`` steps after it was sent
    (:func:`predsync.scenario.timebase.latency_steps`).

    Examples
    --------
    >>> lat = Latency(0.05, base_s=0.06, jitter_s=0.05)
    >>> lat.draw(np.array([0.0, 0.5, 0.8, 0.9])).round(3).tolist()
    [0.06, 0.085, 0.1, 0.105]
    >>> lat.steps(lat.draw(np.array([0.0, 0.5, 0.8, 0.9]))).tolist()
    [2, 2, 2, 3]
    >>> round(lat.beyond(2), 6)           # P(used later than 2 steps) = P(L > 0.1 s)
    0.2
    """

    dt: float
    base_s: float = 0.0
    jitter_s: float = 0.0
    quantiles_s: Array | None = None
    trace_s: Array | None = None

    @property
    def kind(self) -> str:
        """``uniform``, ``table`` or ``trace``."""
        if self.trace_s is not None:
            return "trace"
        return "table" if self.quantiles_s is not None else "uniform"

    def _received(self) -> Array:
        assert self.trace_s is not None
        x = self.trace_s[~np.isnan(self.trace_s)]
        return np.sort(x)

    def draw(self, u: Array) -> Array:
        """Latencies (s) for the uniforms ``u`` in ``[0, 1)`` (uniform law or table)."""
        u = np.asarray(u, dtype=np.float64)
        q = self.quantiles_s
        if q is not None:
            if q.size == 1:
                return np.full(u.shape, float(q[0]))
            return np.interp(u, np.linspace(0.0, 1.0, q.size), q)
        return self.base_s + u * self.jitter_s

    def replay(self, n: int) -> Array:
        """The trace's latencies of messages ``0..n-1`` (cycled; ``nan``: lost)."""
        assert self.trace_s is not None
        return np.resize(self.trace_s, int(n))

    def quantile(self, p: float) -> float:
        """The ``p``-quantile of the latency (s)."""
        if self.trace_s is not None:
            x = self._received()
            return float(np.quantile(x, p)) if x.size else float("nan")
        return float(self.draw(np.array([p]))[0])

    @property
    def min_s(self) -> float:
        """The smallest latency the law gives (s)."""
        return self.quantile(0.0)

    @property
    def max_s(self) -> float:
        """The largest latency the law gives (s)."""
        return self.quantile(1.0)

    def cdf(self, x: float) -> float:
        """``P(L <= x)`` among the delivered messages."""
        if self.trace_s is not None:
            r = self._received()
            return float(np.searchsorted(r, x, side="right") / r.size) if r.size else 1.0
        q = self.quantiles_s
        if q is not None:
            if x >= q[-1]:
                return 1.0
            if x < q[0]:
                return 0.0
            lv = np.linspace(0.0, 1.0, q.size)
            hi = int(np.searchsorted(q, x, side="right"))  # q[hi-1] <= x < q[hi]
            lo = hi - 1
            return float(lv[lo] + (lv[hi] - lv[lo]) * (x - q[lo]) / (q[hi] - q[lo]))
        if self.jitter_s == 0:
            return 1.0 if x >= self.base_s else 0.0
        return float(np.clip((x - self.base_s) / self.jitter_s, 0.0, 1.0))

    def steps(self, latency_s: Array) -> Array:
        """The physical rule: steps after sending at which each message is used."""
        from predsync.scenario.timebase import latency_steps

        return latency_steps(latency_s, self.dt)

    def beyond(self, steps: int) -> float:
        """The fraction of delivered messages used later than ``steps`` steps after sending."""
        from predsync.scenario.timebase import MULTIPLE_RTOL

        x = steps * self.dt
        return 1.0 - self.cdf(x + MULTIPLE_RTOL * max(1.0, float(steps)) * self.dt)


def what_of(key: str) -> str:
    """``jitter_s`` -> ``jitter``, ``true_delay_s`` -> ``true delay`` (as messages name them)."""
    return key.removesuffix("_s").replace("_", " ")


def check_seconds(value: Any, where: str, key: str, context: str = "", dt: float | None = None):
    """A latency key in seconds (``jitter_s`` ``>= 0``, ``true_delay_s`` ``> 0``), checked:
    a finite number, at most ``MAX_DELAY`` periods of ``dt`` when ``dt`` is given.

    Examples
    --------
    >>> check_seconds(0.05, "edges[0]", "jitter_s")
    0.05
    >>> check_seconds(-0.01, "edges[0]", "jitter_s", "edge 0 -> 1")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: edges[0].jitter_s: expected a jitter in ..., got -0.01 ...
    """
    ctx = f" ({context})" if context else ""
    positive = key != "jitter_s"
    what = what_of(key)
    expected = f"expected a {what} in seconds, a number {'> 0' if positive else '>= 0'}"
    if not validation.is_number(value):
        raise ScenarioError(f"{where}.{key}: {expected}, got {validation.describe(value)}{ctx}")
    x = validation.to_float(value)
    if not (np.isfinite(x) and (x > 0 if positive else x >= 0)):
        raise ScenarioError(f"{where}.{key}: {expected}, got {value}{ctx}")
    if dt is not None and x / dt > validation.MAX_DELAY:
        raise ScenarioError(
            f"{where}.{key}: {x:g} s is {x / dt:.4g} sampling periods (dt = {dt:g} s); expected "
            f"at most {validation.MAX_DELAY:,}{ctx}"
        )
    return x


def check_quantiles(value: Any, where: str, context: str = "") -> tuple[float, ...]:
    """A ``latency_quantiles_s`` table: 1 to :data:`MAX_QUANTILES` finite, nondecreasing
    latencies ``>= 0`` (seconds), the quantiles at equally spaced levels ``0..1``.

    Examples
    --------
    >>> check_quantiles([0.01, 0.02, 0.05], "network")
    (0.01, 0.02, 0.05)
    >>> check_quantiles([0.02, 0.01], "network")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: network.latency_quantiles_s: expected nondecreasing ...
    """
    ctx = f" ({context})" if context else ""
    expected = (
        "expected nondecreasing latencies >= 0 in seconds, the quantiles at equally spaced "
        f"levels 0..1 (1..{MAX_QUANTILES:,} numbers)"
    )
    seq = value.tolist() if isinstance(value, np.ndarray) else value
    if (
        isinstance(seq, (str, bytes, Mapping))
        or not hasattr(seq, "__len__")
        or not 1 <= len(seq) <= MAX_QUANTILES
        or not all(validation.is_number(x) for x in seq)
    ):
        raise ScenarioError(
            f"{where}.latency_quantiles_s: {expected}, got {validation.describe(value)}{ctx}"
        )
    q = np.array([validation.to_float(x) for x in seq], dtype=np.float64)
    bad = ~np.isfinite(q) | (q < 0)
    if q.size > 1:
        bad[1:] |= np.diff(q) < 0
    if bad.any():
        n = int(np.argmax(bad))
        raise ScenarioError(
            f"{where}.latency_quantiles_s: {expected}, got {q[n]!r} at entry {n}{ctx}"
        )
    return tuple(float(x) for x in q)


def physical_latency(
    scenario: Scenario, k: int, e: Any, own: Any, val: dict, traced: Array | None
) -> Latency | None:
    """The latency in seconds of edge ``k`` of ``scenario`` (``None``: drawn in steps).

    ``own`` is the edge's channel, ``val`` its keys over the ``[network]`` defaults
    (:func:`predsync.scenario.channels.edge_channels`), ``traced`` its latencies in the
    ``[network] trace`` (``None``: not traced). Raises a one-line :class:`ScenarioError` for a
    drawing key on a traced edge and for a latency in seconds without ``dt``.
    """
    dt = scenario.dt
    if traced is not None:
        assert dt is not None  # checked with the trace
        drawing = [key for key in ("jitter", "loss", "burst", "true_delay", *PHYSICAL_KEYS)
                   if getattr(own, key) is not None]  # fmt: skip
        if drawing:
            raise ScenarioError(
                f"edges[{k}].{drawing[0]}: the edge {e.source} -> {e.target} replays the "
                "network's trace, which is its whole channel (latency and loss); expected no "
                f"{', '.join(drawing)} on it"
            )
        return Latency(dt, trace_s=traced)
    physical = [key for key in PHYSICAL_KEYS if val[key] is not None]
    if not physical:
        return None
    if dt is None:
        src = f"edges[{k}]" if getattr(own, physical[0]) is not None else "network"
        raise ScenarioError(
            f"{src}.{physical[0]}: a latency in seconds needs the sampling period dt (the "
            f"scenario's dt; edge {e.source} -> {e.target})"
        )
    if val["latency_quantiles_s"] is not None:
        return Latency(dt, quantiles_s=np.asarray(val["latency_quantiles_s"], dtype=np.float64))
    base = val["true_delay_s"]
    if base is None:
        if val["true_delay"] is not None:
            base = val["true_delay"] * dt
        else:
            d_s = getattr(e, "delay_s", None)
            base = e.delay * dt if d_s is None else float(d_s)
    jit = val["jitter_s"]
    if jit is None:
        jit = (val["jitter"] or 0) * dt
    return Latency(dt, base_s=float(base), jitter_s=float(jit))


def trace_latencies(scenario: Scenario) -> dict[tuple[int, int], Array]:
    """Per edge of the ``[network] trace``: the latencies (s, ``nan`` lost) in send order."""
    net = scenario.network
    if net is None or net.trace is None:
        return {}
    from predsync.scenario.trace import scenario_trace

    return {
        (int(j), int(i)): et.latency
        for (j, i), et in scenario_trace(scenario, net.trace).edges.items()
    }
