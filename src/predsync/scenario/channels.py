"""Channels: what the scenario says about its network (docs/networks.md).

Every edge ``(j, i)`` -- edges out of the exosystem included -- has a *channel*. A scenario
without channel keys is the paper's ideal network: every message arrives exactly
``tau_{j,i}`` steps after it was sent, and the numbers are those of an ideal run, bit for bit.

* :class:`Channel` -- the per-edge keys ``jitter``, ``loss``, ``burst``, ``true_delay``,
  ``margin``, ``bound`` and ``changes`` (delays that change during a run, :class:`Change`);
  :class:`Network` -- the ``[network]`` section (``seed`` and a
  default :class:`Channel` for every edge, an edge's own key winning);
* :func:`edge_channels` resolves them into one :class:`EdgeChannel` per edge, whose
  ``bound`` is the design bound ``tau_bar = delay + jitter + margin`` unless given.

What a run does with them -- the realization of every message's delay and which message a
receiver uses -- is the simulation's (:mod:`predsync.simulation.realization`,
:mod:`predsync.simulation.selection`).

Clock offsets: agent ``i``'s step counter reads ``k + c_i`` at true step ``k`` (``c_0 = 0``;
:func:`clock_offsets`); a clock drift of ``rho_i`` ppm makes it slip one step more every
``1e6 / |rho_i|`` steps (:func:`clock_drifts`, docs/networks.md#aligned-step-counters).

Examples
--------
>>> from dataclasses import replace
>>> from predsync.scenario.builtin import paper_example
>>> sc = paper_example(steps=20)
>>> noisy = replace(sc, network=Network(seed=7, defaults=Channel(jitter=2, loss=0.1)))
>>> [ch.bound for ch in edge_channels(noisy)][:3]   # tau_bar = tau + jitter + margin
[6, 7, 8]
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from os import PathLike
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core import validation
from predsync.core.errors import ScenarioError
from predsync.scenario.latency import (
    MAX_QUANTILES,
    PHYSICAL_KEYS,
    Latency,
    check_quantiles,
    check_seconds,
    physical_latency,
    trace_latencies,
    what_of,
)
from predsync.scenario.timebase import steps_of_key

if TYPE_CHECKING:  # the scenario classes import this module
    from predsync.scenario.model import Scenario

__all__ = [
    "PHYSICAL_KEYS",
    "MAX_QUANTILES",
    "Latency",
    "CHANNEL_KEYS",
    "CHANNEL_STEP_MINIMUM",
    "CHANNEL_SECONDS_KEYS",
    "BURST_KEYS",
    "NETWORK_KEYS",
    "CHANGE_KEYS",
    "MAX_DRIFT_PPM",
    "Burst",
    "Change",
    "Channel",
    "Network",
    "EdgeChannel",
    "channel_from_table",
    "network_from_table",
    "check_channel",
    "check_network",
    "check_clock_offset",
    "check_clock_drift",
    "channel_to_toml",
    "edge_channels",
    "bounds",
    "clock_offsets",
    "clock_drifts",
    "is_ideal",
]

#: the per-edge channel keys (also the defaults of the ``[network]`` section)
CHANNEL_KEYS: tuple[str, ...] = (
    "jitter",
    "loss",
    "burst",
    "true_delay",
    "margin",
    "bound",
    *PHYSICAL_KEYS,
    "bound_quantile",
    "changes",
)
#: the keys of one entry of ``changes``: the first send step it applies to, and the new
#: delay, absolute (``true_delay``) or relative to the delay before it (``delay_step``)
CHANGE_KEYS: tuple[str, ...] = ("step", "true_delay", "delay_step")
#: the largest clock drift, ppm: a counter that slips at every step
MAX_DRIFT_PPM: float = 1e6
#: the keys of a ``burst`` table (Gilbert--Elliott loss)
BURST_KEYS: tuple[str, ...] = ("p_good_to_bad", "p_bad_to_good")
#: the channel keys in steps that may be given in seconds instead, converted to steps by the
#: rule of ``delay_s`` (``margin_s`` for ``margin``, ...; docs/time.md#keys-in-seconds), with
#: the fewest steps each accepts; ``jitter_s`` and ``true_delay_s`` are drawn in seconds
CHANNEL_STEP_MINIMUM: dict[str, int] = {"margin": 0, "bound": 1}
#: their keys in seconds
CHANNEL_SECONDS_KEYS: tuple[str, ...] = tuple(f"{k}_s" for k in CHANNEL_STEP_MINIMUM)
#: the keys of the ``[network]`` section (``trace``: a per-message trace replayed,
#: docs/traces.md)
NETWORK_KEYS: tuple[str, ...] = ("seed", *CHANNEL_KEYS, *CHANNEL_SECONDS_KEYS, "trace")

Array = np.ndarray


@dataclass(frozen=True)
class Burst:
    """Gilbert--Elliott loss: a two-state Markov chain per edge, stepped once per message.

    In the bad state every message is lost; in the good state a message is lost with the
    edge's ``loss`` probability. The chain starts in the good state.
    """

    p_good_to_bad: float
    p_bad_to_good: float


def _repr_without_empty_changes(self) -> str:
    """The dataclass repr, leaving ``changes`` out while it is empty (the reprs of channels
    without route changes read as they always did)."""
    parts = [
        f"{f.name}={getattr(self, f.name)!r}"
        for f in fields(self)
        if f.repr and not (f.name == "changes" and not getattr(self, f.name))
    ]
    return f"{type(self).__name__}({', '.join(parts)})"


@dataclass(frozen=True)
class Change:
    """A delay that changes during a run (a route change): from the message sent at ``step``
    on, the channel delivers after ``true_delay`` steps (plus its jitter), or after the
    delay it had before plus ``delay_step`` (at least 1); exactly one of the two is given.

    Examples
    --------
    >>> Change(150, delay_step=4)
    Change(step=150, true_delay=None, delay_step=4)
    """

    step: int
    true_delay: int | None = None
    delay_step: int | None = None


@dataclass(frozen=True)
class Channel:
    """The channel keys of one edge (``None``: not given, the ``[network]`` default applies).

    Attributes
    ----------
    jitter : int
        Extra integer delay, uniform in ``0..jitter``, drawn per message (steps).
    loss : float
        Bernoulli loss probability per message, ``0 <= loss < 1``.
    burst : Burst
        Gilbert--Elliott loss on top of ``loss``.
    true_delay : int
        The delay the channel really has (``>= 1``), unknown to the agents: delay mismatch.
    margin : int
        The design's extra slack, in steps, for lost messages.
    bound : int
        The design bound ``tau_bar`` itself (``>= delay``), overriding
        ``delay + jitter + margin``.
    jitter_s : float
        Extra latency in seconds, uniform in ``[0, jitter_s]``, drawn per message (needs
        ``dt``; the message is used from the first sampling instant at or after its arrival).
    true_delay_s : float
        The latency in seconds the channel really has before its jitter (default: the edge's
        ``delay_s``, else ``delay dt``).
    latency_quantiles_s : tuple of float
        The latency distribution (seconds) as quantiles at equally spaced levels ``0..1``
        (101 entries from ``predsync trace fit``), drawn by linear interpolation.
    bound_quantile : float
        The design bound ``tau_bar`` as the steps of this latency quantile (plus ``margin``),
        for a channel in seconds.
    changes : tuple of Change
        Delays that change during the run (route changes), in increasing ``step``.
    """

    jitter: int | None = None
    loss: float | None = None
    burst: Burst | None = None
    true_delay: int | None = None
    margin: int | None = None
    bound: int | None = None
    jitter_s: float | None = None
    true_delay_s: float | None = None
    latency_quantiles_s: tuple[float, ...] | None = None
    bound_quantile: float | None = None
    changes: tuple[Change, ...] | None = None

    __repr__ = _repr_without_empty_changes

    def given(self) -> dict[str, Any]:
        """The keys that are set."""
        return validation.given_fields(self)


@dataclass(frozen=True)
class Network:
    """The ``[network]`` section: the realization's ``seed``, the default channel and an
    optional per-message ``trace`` (a file, replayed on the edges it holds, docs/traces.md)."""

    seed: int = 0
    defaults: Channel = field(default_factory=Channel)
    trace: str | None = None


@dataclass(frozen=True)
class EdgeChannel:
    """The resolved channel of one edge (edge keys over ``[network]`` defaults over none).

    ``bound`` is ``tau_bar_{j,i}``: the given ``bound`` or ``delay + jitter + margin``.
    """

    delay: int
    jitter: int = 0
    loss: float = 0.0
    burst: Burst | None = None
    true_delay: int | None = None
    margin: int = 0
    bound: int = 0
    #: the latency in seconds of a physical channel (``None``: drawn in steps); then
    #: ``jitter`` and ``true_delay`` are its spread and first step under the physical rule
    latency: Latency | None = field(default=None, repr=False, compare=False)
    #: the ``bound_quantile`` the bound was taken at (``None``: none)
    bound_quantile: float | None = field(default=None, repr=False)
    #: ``((step, base), ...)``: from the message sent at ``step`` on, the delay before the
    #: jitter is ``base`` (route changes, resolved to absolute delays)
    changes: tuple[tuple[int, int], ...] = ()

    __repr__ = _repr_without_empty_changes

    @property
    def base(self) -> int:
        """The delay every message has before its jitter (before any change): ``true_delay``
        or ``delay``."""
        return self.delay if self.true_delay is None else self.true_delay

    def base_at(self, s: int) -> int:
        """The delay before the jitter of the message sent at step ``s`` (after the changes).

        Examples
        --------
        >>> ch = EdgeChannel(delay=3, bound=3, changes=((150, 7),))
        >>> ch.base_at(149), ch.base_at(150)
        (3, 7)
        """
        base = self.base
        for step, b in self.changes:
            if s >= step:
                base = b
        return base

    @property
    def spread(self) -> int:
        """``tau_bar - tau``: the extra entries a window carries beyond the paper's."""
        return self.bound - self.delay

    @property
    def ideal(self) -> bool:
        """Every message arrives after exactly ``delay`` steps (and none has a latency drawn
        in seconds to keep)."""
        return (
            self.jitter == 0
            and self.loss == 0
            and self.burst is None
            and self.base == self.delay
            and not self.changes
            and (
                self.latency is None
                or (self.latency.kind == "uniform" and self.latency.jitter_s == 0)
            )
        )

    @property
    def beyond_bound(self) -> float | None:
        """A channel drawn in seconds: the fraction of delivered messages used later than
        ``tau_bar`` steps after sending, older than the bound when they arrive (``None``:
        drawn in steps)."""
        if self.latency is None:
            return None
        return self.latency.beyond(self.bound)

    @property
    def losses_tolerated(self) -> int | None:
        """Consecutive losses after which the freshest message is still within the bound
        (``None``: not even without losses, ``base + jitter > bound``)."""
        slack = self.bound - self.base - self.jitter
        return None if slack < 0 else slack


# --------------------------------------------------------------------------- checks


def _int(value: Any, where: str, minimum: int, what: str = "", context: str = "") -> int:
    return validation.as_int(
        value,
        where,
        minimum=minimum,
        maximum=validation.MAX_DELAY,
        what=what,
        context=context,
        error=ScenarioError,
    )


def check_channel(ch: Any, where: str, context: str = "") -> Channel:
    """A :class:`Channel` with every given key checked (one line naming the key).

    Ranges: ``jitter`` and ``margin`` integers ``>= 0``, ``loss`` in ``[0, 1)``, burst
    probabilities in ``(0, 1]``, ``true_delay`` an integer ``>= 1``, ``bound`` an integer
    ``>= 1`` (``>= delay`` is checked per edge, :func:`edge_channels`).

    Examples
    --------
    >>> check_channel(Channel(jitter=2, loss=0.1), "edges[0]").given()
    {'jitter': 2, 'loss': 0.1}
    >>> check_channel(Channel(jitter=-1), "edges[3]")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: edges[3].jitter: expected an integer in 0..1,000,000 ...
    >>> check_channel(Channel(burst=Burst(0.1, 0.0)), "network")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: network.burst.p_bad_to_good: expected a probability in ...
    """
    if ch is None:
        return Channel()
    if not isinstance(ch, Channel):
        raise ScenarioError(
            f"{where}: expected a predsync.scenario.channels.Channel, got {type(ch).__name__}"
        )
    out: dict[str, Any] = {}
    steps = " (steps)"
    if ch.jitter is not None:
        out["jitter"] = _int(ch.jitter, f"{where}.jitter", 0, steps, context)
    if ch.margin is not None:
        out["margin"] = _int(ch.margin, f"{where}.margin", 0, steps, context)
    if ch.true_delay is not None:
        out["true_delay"] = _int(ch.true_delay, f"{where}.true_delay", 1, steps, context)
    if ch.bound is not None:
        out["bound"] = _int(ch.bound, f"{where}.bound", 1, steps, context)
    if ch.changes is not None:
        out["changes"] = _check_changes(ch.changes, f"{where}.changes", context)
    if ch.loss is not None:
        out["loss"] = validation.as_probability(
            ch.loss, f"{where}.loss", context=context, error=ScenarioError
        )
    ctx = f" ({context})" if context else ""
    for key in ("jitter", "true_delay"):
        if getattr(ch, key) is not None and getattr(ch, f"{key}_s") is not None:
            raise ScenarioError(
                f"{where}: expected one of {key} (steps) and {key}_s (seconds), got both{ctx}"
            )
    for key in ("jitter_s", "true_delay_s"):
        if getattr(ch, key) is not None:
            out[key] = check_seconds(getattr(ch, key), where, key, context)
    if ch.latency_quantiles_s is not None:
        other = [k for k in ("jitter", "jitter_s", "true_delay", "true_delay_s")
                 if getattr(ch, k) is not None]  # fmt: skip
        if other:
            raise ScenarioError(
                f"{where}.latency_quantiles_s: the table is the whole latency; expected no "
                f"{' or '.join(other)} beside it{ctx}"
            )
        out["latency_quantiles_s"] = check_quantiles(ch.latency_quantiles_s, where, context)
    if ch.bound_quantile is not None:
        if ch.bound is not None:
            raise ScenarioError(f"{where}: expected one of bound and bound_quantile, got both{ctx}")
        out["bound_quantile"] = validation.as_probability(
            ch.bound_quantile,
            f"{where}.bound_quantile",
            low_open=True,
            high_open=False,
            context=context,
            error=ScenarioError,
        )
    if ch.burst is not None:
        b = ch.burst
        if isinstance(b, Mapping):
            b = _burst_from_table(b, f"{where}.burst")
        if not isinstance(b, Burst):
            raise ScenarioError(
                f"{where}.burst: expected a table {{p_good_to_bad, p_bad_to_good}} or a "
                f"predsync.scenario.channels.Burst, got {validation.describe(b)}"
            )
        out["burst"] = Burst(
            *(
                validation.as_probability(
                    getattr(b, key),
                    f"{where}.burst.{key}",
                    low_open=True,
                    high_open=False,
                    context=context,
                    error=ScenarioError,
                )
                for key in BURST_KEYS
            )
        )
    return Channel(**out)


def _check_changes(changes: Any, where: str, context: str = "") -> tuple[Change, ...]:
    """``changes``: a list of :class:`Change` (or tables), steps strictly increasing."""
    if isinstance(changes, Mapping | Change) or not isinstance(changes, list | tuple):
        raise ScenarioError(
            f"{where}: expected a list of tables [{{step = ..., true_delay = ...}}, ...], got "
            f"{validation.describe(changes)}"
        )
    out: list[Change] = []
    for n, c in enumerate(changes):
        at = f"{where}[{n}]"
        if isinstance(c, Mapping):
            validation.check_keys(c, CHANGE_KEYS, at, error=ScenarioError)
            c = Change(c.get("step"), c.get("true_delay"), c.get("delay_step"))  # type: ignore[arg-type]
        if not isinstance(c, Change):
            raise ScenarioError(
                f"{at}: expected a table {{step = ..., true_delay = ...}} or a "
                f"predsync.scenario.channels.Change, got {validation.describe(c)}"
            )
        if c.step is None:
            raise ScenarioError(f"{at}.step: required key is missing (the first send step)")
        step = validation.as_int(
            c.step, f"{at}.step", minimum=0, maximum=validation.MAX_STEPS, what=" (steps)",
            context=context, error=ScenarioError,
        )  # fmt: skip
        if out and step <= out[-1].step:
            raise ScenarioError(
                f"{at}.step: expected steps in increasing order, got {step} after {out[-1].step}"
            )
        if (c.true_delay is None) == (c.delay_step is None):
            raise ScenarioError(
                f"{at}: expected exactly one of true_delay (the new delay) and delay_step (the "
                "change of the delay), got " + ("both" if c.true_delay is not None else "neither")
            )
        if c.true_delay is not None:
            td = _int(c.true_delay, f"{at}.true_delay", 1, " (steps)", context)
            out.append(Change(step, true_delay=td))
        else:
            m = validation.MAX_DELAY
            ds = validation.as_int(
                c.delay_step, f"{at}.delay_step", minimum=-m, maximum=m, what=" (steps)",
                context=context, error=ScenarioError,
            )  # fmt: skip
            out.append(Change(step, delay_step=ds))
    return tuple(out)


def check_network(net: Any) -> Network | None:
    """The ``[network]`` section checked: ``seed`` an integer in ``0..2**63 - 1``, defaults
    as :func:`check_channel` (``bound`` may not be a default: it is per edge).

    Examples
    --------
    >>> check_network(Network(seed=-1))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: network.seed: expected an integer in 0..9,223,...,807, ...
    """
    if net is None:
        return None
    if not isinstance(net, Network):
        raise ScenarioError(
            f"network: expected a predsync.scenario.channels.Network, got {type(net).__name__}"
        )
    seed = validation.as_int(
        net.seed, "network.seed", minimum=0, maximum=validation.MAX_SEED, error=ScenarioError
    )
    trace = getattr(net, "trace", None)
    if trace is not None and not isinstance(trace, (str, PathLike)):
        raise ScenarioError(
            f"network.trace: expected the path of a trace file, got {validation.describe(trace)}"
        )
    defaults = check_channel(net.defaults, "network")
    if trace is not None:
        drawing = [key for key in ("jitter", "loss", "burst", "true_delay", *PHYSICAL_KEYS)
                   if getattr(defaults, key) is not None]  # fmt: skip
        if drawing:
            raise ScenarioError(
                f"network.trace: the trace replaces the drawn channels on its edges; expected "
                f"no {', '.join(drawing)} in [network] beside it (give them per edge)"
            )
    return Network(seed=seed, defaults=defaults, trace=None if trace is None else str(trace))


def check_clock_drift(value: Any, where: str) -> float:
    """An agent's ``clock_drift``: a number of ppm of magnitude at most :data:`MAX_DRIFT_PPM`.

    Examples
    --------
    >>> check_clock_drift(-100, "agents[2].clock_drift")
    -100.0
    >>> check_clock_drift(2e6, "agents[2].clock_drift")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: agents[2].clock_drift: expected a number in [-1e6, 1e6], ...
    """
    return validation.as_float(
        value,
        where,
        max_abs=MAX_DRIFT_PPM,
        context="ppm: the counter slips one step every 1e6 / |clock_drift| steps",
        error=ScenarioError,
    )


def check_clock_offset(value: Any, where: str) -> int:
    """An agent's ``clock_offset``: an integer of magnitude at most ``MAX_DELAY`` (steps).

    Examples
    --------
    >>> check_clock_offset(-3, "agents[2].clock_offset")
    -3
    >>> check_clock_offset(0.5, "agents[2].clock_offset")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: agents[2].clock_offset: expected an integer (steps) of ...
    """
    m = validation.MAX_DELAY
    if validation.is_integer(value) and abs(int(value)) <= m:
        return int(value)
    raise ScenarioError(
        f"{where}: expected an integer (steps) of magnitude at most {m:,}, got "
        f"{validation.describe(value)}"
    )


# --------------------------------------------------------------------------- TOML tables


def _burst_from_table(t: Any, where: str) -> Burst:
    if not isinstance(t, Mapping):
        raise ScenarioError(
            f"{where}: expected a table {{p_good_to_bad = ..., p_bad_to_good = ...}}, got "
            f"{validation.describe(t)}"
        )
    validation.check_keys(t, BURST_KEYS, where, error=ScenarioError)
    for key in BURST_KEYS:
        if key not in t:
            raise ScenarioError(f"{where}.{key}: required key is missing")
    return Burst(t["p_good_to_bad"], t["p_bad_to_good"])


def channel_from_table(
    t: Mapping,
    where: str,
    dt: float | None = None,
    rounding: str | None = None,
    context: str = "",
) -> Channel:
    """The channel keys of a TOML table (an ``[[edges]]`` table or ``[network]``), unchecked.

    Only :data:`CHANNEL_KEYS` and :data:`CHANNEL_SECONDS_KEYS` are read; the caller checks the
    table's other keys. A key in seconds (``jitter_s``, ...) becomes steps of ``dt`` by
    :func:`predsync.scenario.timebase.steps_of_key` with ``rounding`` (the rule of ``delay_s``).
    """

    vals = {key: t[key] for key in CHANNEL_KEYS if key in t}
    ctx = f" ({context})" if context else ""
    for key in ("jitter", "true_delay"):
        if key in t and f"{key}_s" in t:
            raise ScenarioError(
                f"{where}: expected one of {key} (steps) and {key}_s (seconds), got both{ctx}"
            )
    for key in (*PHYSICAL_KEYS[:2], "latency_quantiles_s"):
        if key not in t:
            continue
        if dt is None:
            what = "latency table" if key == "latency_quantiles_s" else f"{what_of(key)}"
            steps = "" if key == "latency_quantiles_s" else f", or give the {what_of(key)} in steps"
            steps += "" if key == "latency_quantiles_s" else f" ({key.removesuffix('_s')} = ...)"
            raise ScenarioError(
                f"{where}.{key}: a {what} in seconds needs the sampling period dt (top-level "
                f"dt = ... in seconds){steps}{ctx}"
            )
        if key == "latency_quantiles_s":
            vals[key] = check_quantiles(t[key], where, context)
        else:
            vals[key] = check_seconds(t[key], where, key, context, dt)
    for key, low in CHANNEL_STEP_MINIMUM.items():
        if f"{key}_s" in t:
            vals[key] = steps_of_key(
                t, key, dt, rounding=rounding, where=where, context=context, minimum=low
            )
    if "burst" in vals:
        vals["burst"] = _burst_from_table(vals["burst"], f"{where}.burst")
    if "changes" in vals:
        vals["changes"] = _check_changes(vals["changes"], f"{where}.changes", context)
    return Channel(**vals)


def network_from_table(t: Any, dt: float | None = None, rounding: str | None = None) -> Network:
    """The ``[network]`` section of a scenario file (unchecked: :func:`check_network`); its
    keys in seconds become steps of ``dt`` with the scenario's ``rounding``."""
    if not isinstance(t, Mapping):
        raise ScenarioError(f"network: expected a table ([network]), got {validation.describe(t)}")
    validation.check_keys(t, NETWORK_KEYS, "network", error=ScenarioError)
    return Network(
        seed=t.get("seed", 0),
        defaults=channel_from_table(t, "network", dt, rounding),
        trace=t.get("trace"),
    )


def channel_to_toml(ch: Channel | None) -> list[str]:
    """The given keys of a channel as TOML lines (``burst`` as an inline table; floats with
    ``repr`` precision, so that they read back exactly).

    Examples
    --------
    >>> channel_to_toml(Channel(jitter=2, burst=Burst(0.05, 0.5)))
    ['jitter = 2', 'burst = {p_good_to_bad = 0.05, p_bad_to_good = 0.5}']
    """
    if ch is None:
        return []
    out = []
    for key, val in ch.given().items():
        if key == "burst":
            inner = ", ".join(f"{k} = {float(getattr(val, k))!r}" for k in BURST_KEYS)
            out.append(f"burst = {{{inner}}}")
        elif key in ("loss", "jitter_s", "true_delay_s", "bound_quantile"):
            out.append(f"{key} = {float(val)!r}")
        elif key == "latency_quantiles_s":
            rows = [
                ", ".join(repr(float(x)) for x in val[n : n + 6]) for n in range(0, len(val), 6)
            ]
            out.append("latency_quantiles_s = [\n" + "".join(f"    {r},\n" for r in rows) + "]")
        elif key == "changes":
            items = []
            for c in val:
                kind = "true_delay" if c.true_delay is not None else "delay_step"
                items.append(f"{{step = {int(c.step)}, {kind} = {int(getattr(c, kind))}}}")
            out.append(f"changes = [{', '.join(items)}]")
        else:
            out.append(f"{key} = {int(val)}")
    return out


# --------------------------------------------------------------------------- resolution


#: resolved channels per scenario object (scenarios are immutable)
_RESOLVED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def edge_channels(scenario: Scenario) -> tuple[EdgeChannel, ...]:
    """One :class:`EdgeChannel` per edge, in the scenario's edge order.

    An edge's own key wins over the ``[network]`` default. Raises a one-line
    :class:`ScenarioError` for a ``bound`` smaller than the edge's delay.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> edge_channels(paper_example())[0]
    EdgeChannel(delay=4, jitter=0, loss=0.0, burst=None, true_delay=None, margin=0, bound=4)
    """
    got = _RESOLVED.get(scenario)
    if got is not None and got[0] is scenario.edges and got[1] is scenario.network:
        return got[2]
    out = _resolve(scenario)
    try:
        _RESOLVED[scenario] = (scenario.edges, scenario.network, out)
    except TypeError:  # not weak-referenceable: no cache
        pass
    return out


def _resolve(scenario: Scenario) -> tuple[EdgeChannel, ...]:
    net = scenario.network
    dflt = net.defaults if net is not None else Channel()
    traced = trace_latencies(scenario)
    out = []
    for k, e in enumerate(scenario.edges):
        own = e.channel or Channel()
        val = _merged(own, dflt)
        lat = physical_latency(scenario, k, e, own, val, traced.get((e.source, e.target)))
        jitter = val["jitter"] or 0
        margin = val["margin"] or 0
        bound = val["bound"]
        if lat is not None:  # the physical rule: the first and the last step a message takes
            first, last = (int(x) for x in lat.steps(np.array([lat.min_s, lat.max_s])))
            if np.isnan(lat.min_s):  # a traced edge that delivered nothing
                first = last = e.delay
            if last > validation.MAX_DELAY:
                raise ScenarioError(
                    f"edges[{k}]: a latency of {lat.max_s:g} s is {last:,} sampling periods "
                    f"(dt = {lat.dt:g} s); expected at most {validation.MAX_DELAY:,} (edge "
                    f"{e.source} -> {e.target})"
                )
            jitter = last - first
            val["true_delay"] = first if first != e.delay else None
            if (e.source, e.target) in traced:
                tr = lat.trace_s
                assert tr is not None
                val["loss"] = float(np.isnan(tr).mean()) if tr.size else 0.0
                val["burst"] = None
        bq = val["bound_quantile"]
        if bq is not None and (own.bound is None or own.bound_quantile is not None):
            if lat is None:
                src = f"edges[{k}]" if own.bound_quantile is not None else f"network (edges[{k}])"
                raise ScenarioError(
                    f"{src}.bound_quantile: applies to a latency drawn in seconds; expected "
                    f"jitter_s, true_delay_s, latency_quantiles_s or a trace (and dt) on edge "
                    f"{e.source} -> {e.target}"
                )
            bound = max(e.delay, int(lat.steps(np.array([lat.quantile(bq)]))[0])) + margin
        else:
            bq = None
        if bound is None:
            bound = e.delay + jitter + margin
        elif bound < e.delay:
            src = f"edges[{k}].bound" if own.bound is not None else f"network.bound (edges[{k}])"
            raise ScenarioError(
                f"{src}: expected an integer >= delay = {e.delay} (the design bound tau_bar "
                f"covers at least the nominal delay), got {bound} (edge {e.source} -> {e.target})"
            )
        true_delay = None if val["true_delay"] is None else int(val["true_delay"])
        resolved: list[tuple[int, int]] = []
        base = e.delay if true_delay is None else true_delay
        for c in val["changes"] or ():
            base = int(c.true_delay) if c.true_delay is not None else max(1, base + c.delay_step)
            resolved.append((int(c.step), base))
        out.append(
            EdgeChannel(
                delay=int(e.delay),
                jitter=int(jitter),
                loss=float(val["loss"] or 0.0),
                burst=val["burst"],
                true_delay=true_delay,
                margin=int(margin),
                bound=int(bound),
                latency=lat,
                bound_quantile=None if bq is None else float(bq),
                changes=tuple(resolved),
            )
        )
    return tuple(out)


def _merged(own: Channel, dflt: Channel) -> dict[str, Any]:
    """An edge's channel keys over the ``[network]`` defaults. A key and its twin in
    seconds are one key (an edge's ``jitter`` overrides a default ``jitter_s``); an edge's
    own latency keys override a default ``latency_quantiles_s`` and the other way round."""
    val = {key: getattr(own, key) if getattr(own, key) is not None else getattr(dflt, key)
           for key in CHANNEL_KEYS}  # fmt: skip
    for key in ("jitter", "true_delay"):
        if getattr(own, key) is not None or getattr(own, f"{key}_s") is not None:
            val[key], val[f"{key}_s"] = getattr(own, key), getattr(own, f"{key}_s")
    law = ("jitter", "jitter_s", "true_delay", "true_delay_s")
    if own.latency_quantiles_s is not None:
        val.update(dict.fromkeys(law))
    elif any(getattr(own, key) is not None for key in law):
        val["latency_quantiles_s"] = None
    if own.bound is not None and own.bound_quantile is None:
        val["bound_quantile"] = None
    return val


def bounds(scenario: Scenario) -> dict[tuple[int, int], int]:
    """``{(j, i): tau_bar_{j,i}}``: the design bounds (the delays without channel keys)."""
    return {
        (e.source, e.target): ch.bound
        for e, ch in zip(scenario.edges, edge_channels(scenario), strict=True)
    }


def clock_offsets(scenario: Scenario) -> Array:
    """``c_0..c_N`` (``c_0 = 0``: the exosystem's clock is the reference)."""
    return np.array([0, *(int(ag.clock_offset) for ag in scenario.agents)], dtype=np.int64)


def clock_drifts(scenario: Scenario) -> Array:
    """``rho_0..rho_N`` in ppm (``rho_0 = 0``: the exosystem's clock is the reference)."""
    return np.array(
        [0.0, *(float(getattr(ag, "clock_drift", 0.0)) for ag in scenario.agents)], dtype=float
    )


def is_ideal(scenario: Scenario) -> bool:
    """Whether the scenario is the paper's network: no channel alters a delay, no clock
    offsets or drifts, and every bound is the delay (so the design is the paper's too)."""
    chans = edge_channels(scenario)
    return (
        all(ch.ideal and ch.bound == ch.delay for ch in chans)
        and not clock_offsets(scenario).any()
        and not clock_drifts(scenario).any()
    )
