"""Real networks: channels, the realization, and the message each receiver uses (docs/networks.md).

Every edge ``(j, i)`` -- edges out of the exosystem included -- has a *channel*. A scenario
without channel keys is the paper's ideal network: every message arrives exactly
``tau_{j,i}`` steps after it was sent, and the numbers are those of an ideal run, bit for bit.

* :class:`Channel` -- the per-edge keys ``jitter``, ``loss``, ``burst``, ``true_delay``,
  ``margin``, ``bound``; :class:`Network` -- the ``[network]`` section (``seed`` and a
  default :class:`Channel` for every edge, an edge's own key winning);
  :func:`edge_channels` resolves them into one :class:`EdgeChannel` per edge, whose
  ``bound`` is the design bound ``tau_bar = delay + jitter + margin`` unless given.
* :func:`realize` -- the realization, drawn up front from the scenario and the seed: for
  every edge and send step ``s = 0..K`` the message delay (arrival step minus ``s``, ``-1``
  for a lost message). Identical for every engine and method; saved in result files as
  ``message_delay(edge, k)`` and replayed by :func:`load_realization`.
* :func:`select` -- from the realization alone (not from any value), which message each
  receiver uses at each step under a receive policy, and the age it reads it at: the
  vectorized twin of the per-agent node's receiver (:class:`predsync.nodes.AgentNode`).

Clock offsets: agent ``i``'s step counter reads ``k + c_i`` at true step ``k`` (``c_0 = 0``),
so a receiver computes the age of a message sent at true step ``s`` as
``(k + c_i) - (s + c_j) = (k - s) + b_e`` with ``b_e = c_i - c_j``.

Examples
--------
>>> from predsync.scenarios import paper_example
>>> from dataclasses import replace
>>> sc = paper_example(steps=20)
>>> realize(sc).message_delay[0, :5]            # no channel: tau_{0,1} = 4, always
array([4, 4, 4, 4, 4], dtype=int32)
>>> noisy = replace(sc, network=Network(seed=7, defaults=Channel(jitter=2, loss=0.1)))
>>> [ch.bound for ch in edge_channels(noisy)][:3]   # tau_bar = tau + jitter + margin
[6, 7, 8]
>>> r = realize(noisy)
>>> r.message_delay[0, :10]                     # edge 0 -> 1: 4 + jitter, or lost (-1)
array([ 5,  6,  6,  4,  6,  5, -1,  4,  6,  5], dtype=int32)
>>> sel = select(noisy, r, "freshest", "exact")
>>> sel.stamp[4:12, 0]                          # the newest message at least tau = 4 old
array([-1,  0,  0,  3,  3,  3,  5,  7], dtype=int32)
>>> sel.age[4:12, 0]                            # read at its age
array([-1,  5,  6,  4,  5,  6,  5,  4], dtype=int32)
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync import validation
from predsync.errors import ScenarioError
from predsync.vocabulary import RECEIVE, check_choice

if TYPE_CHECKING:  # the scenario classes import this module
    from predsync.model import Scenario

__all__ = [
    "CHANNEL_KEYS",
    "CHANNEL_STEP_MINIMUM",
    "CHANNEL_SECONDS_KEYS",
    "BURST_KEYS",
    "NETWORK_KEYS",
    "Burst",
    "Channel",
    "Network",
    "EdgeChannel",
    "Realization",
    "Selection",
    "NetworkRecord",
    "channel_from_table",
    "network_from_table",
    "check_channel",
    "check_network",
    "check_clock_offset",
    "channel_to_toml",
    "edge_channels",
    "bounds",
    "clock_offsets",
    "is_ideal",
    "realize",
    "realization_from_delays",
    "load_realization",
    "recorded_receive",
    "write_realization_csv",
    "select",
]

#: the per-edge channel keys (also the defaults of the ``[network]`` section)
CHANNEL_KEYS: tuple[str, ...] = ("jitter", "loss", "burst", "true_delay", "margin", "bound")
#: the keys of a ``burst`` table (Gilbert--Elliott loss)
BURST_KEYS: tuple[str, ...] = ("p_good_to_bad", "p_bad_to_good")
#: the channel keys in steps that may be given in seconds instead (``jitter_s`` for
#: ``jitter``, ...; docs/time.md#keys-in-seconds), with the fewest steps each accepts
CHANNEL_STEP_MINIMUM: dict[str, int] = {"jitter": 0, "true_delay": 1, "margin": 0, "bound": 1}
#: their keys in seconds
CHANNEL_SECONDS_KEYS: tuple[str, ...] = tuple(f"{k}_s" for k in CHANNEL_STEP_MINIMUM)
#: the keys of the ``[network]`` section
NETWORK_KEYS: tuple[str, ...] = ("seed", *CHANNEL_KEYS, *CHANNEL_SECONDS_KEYS)
#: elements of the temporaries of :func:`realize` and :func:`select` (about 8 bytes each)
_ELEMENTS = 2**21

Array = np.ndarray


@dataclass(frozen=True)
class Burst:
    """Gilbert--Elliott loss: a two-state Markov chain per edge, stepped once per message.

    In the bad state every message is lost; in the good state a message is lost with the
    edge's ``loss`` probability. The chain starts in the good state.
    """

    p_good_to_bad: float
    p_bad_to_good: float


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
    """

    jitter: int | None = None
    loss: float | None = None
    burst: Burst | None = None
    true_delay: int | None = None
    margin: int | None = None
    bound: int | None = None

    def given(self) -> dict[str, Any]:
        """The keys that are set."""
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None
        }


@dataclass(frozen=True)
class Network:
    """The ``[network]`` section: the realization's ``seed`` and the default channel."""

    seed: int = 0
    defaults: Channel = field(default_factory=Channel)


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

    @property
    def base(self) -> int:
        """The delay every message has before its jitter: ``true_delay`` or ``delay``."""
        return self.delay if self.true_delay is None else self.true_delay

    @property
    def spread(self) -> int:
        """``tau_bar - tau``: the extra entries a window carries beyond the paper's."""
        return self.bound - self.delay

    @property
    def ideal(self) -> bool:
        """Every message arrives after exactly ``delay`` steps."""
        return (
            self.jitter == 0 and self.loss == 0 and self.burst is None and self.base == self.delay
        )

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
    >>> check_channel(Channel(jitter=2, loss=0.1), "edges[0]")
    Channel(jitter=2, loss=0.1, burst=None, true_delay=None, margin=None, bound=None)
    >>> check_channel(Channel(jitter=-1), "edges[3]")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: edges[3].jitter: expected an integer in 0..1,000,000 ..., got -1
    >>> check_channel(Channel(burst=Burst(0.1, 0.0)), "network")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: network.burst.p_bad_to_good: expected a probability in (0, 1]...
    """
    if ch is None:
        return Channel()
    if not isinstance(ch, Channel):
        raise ScenarioError(
            f"{where}: expected a predsync.network.Channel, got {type(ch).__name__}"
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
    if ch.loss is not None:
        out["loss"] = validation.as_probability(
            ch.loss, f"{where}.loss", context=context, error=ScenarioError
        )
    if ch.burst is not None:
        b = ch.burst
        if isinstance(b, Mapping):
            b = _burst_from_table(b, f"{where}.burst")
        if not isinstance(b, Burst):
            raise ScenarioError(
                f"{where}.burst: expected a table {{p_good_to_bad, p_bad_to_good}} or a "
                f"predsync.network.Burst, got {validation.describe(b)}"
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


def check_network(net: Any) -> Network | None:
    """The ``[network]`` section checked: ``seed`` an integer in ``0..2**63 - 1``, defaults
    as :func:`check_channel` (``bound`` may not be a default: it is per edge).

    Examples
    --------
    >>> check_network(Network(seed=-1))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: network.seed: expected an integer in 0..9,223,...,807, got -1
    """
    if net is None:
        return None
    if not isinstance(net, Network):
        raise ScenarioError(
            f"network: expected a predsync.network.Network, got {type(net).__name__}"
        )
    seed = validation.as_int(
        net.seed, "network.seed", minimum=0, maximum=validation.MAX_SEED, error=ScenarioError
    )
    return Network(seed=seed, defaults=check_channel(net.defaults, "network"))


def check_clock_offset(value: Any, where: str) -> int:
    """An agent's ``clock_offset``: an integer of magnitude at most ``MAX_DELAY`` (steps).

    Examples
    --------
    >>> check_clock_offset(-3, "agents[2].clock_offset")
    -3
    >>> check_clock_offset(0.5, "agents[2].clock_offset")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.errors.ScenarioError: agents[2].clock_offset: expected an integer (steps) of ...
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
    :func:`predsync.timebase.steps_of_key` with ``rounding`` (the rule of ``delay_s``).
    """
    from predsync.timebase import steps_of_key

    vals = {key: t[key] for key in CHANNEL_KEYS if key in t}
    for key, low in CHANNEL_STEP_MINIMUM.items():
        if f"{key}_s" in t:
            vals[key] = steps_of_key(
                t, key, dt, rounding=rounding, where=where, context=context, minimum=low
            )
    if "burst" in vals:
        vals["burst"] = _burst_from_table(vals["burst"], f"{where}.burst")
    return Channel(**vals)


def network_from_table(t: Any, dt: float | None = None, rounding: str | None = None) -> Network:
    """The ``[network]`` section of a scenario file (unchecked: :func:`check_network`); its
    keys in seconds become steps of ``dt`` with the scenario's ``rounding``."""
    if not isinstance(t, Mapping):
        raise ScenarioError(f"network: expected a table ([network]), got {validation.describe(t)}")
    validation.check_keys(t, NETWORK_KEYS, "network", error=ScenarioError)
    return Network(seed=t.get("seed", 0), defaults=channel_from_table(t, "network", dt, rounding))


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
        elif key == "loss":
            out.append(f"loss = {float(val)!r}")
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
    >>> from predsync.scenarios import paper_example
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
    out = []
    for k, e in enumerate(scenario.edges):
        own = e.channel or Channel()
        val = {key: getattr(own, key) if getattr(own, key) is not None else getattr(dflt, key)
               for key in CHANNEL_KEYS}  # fmt: skip
        jitter = val["jitter"] or 0
        margin = val["margin"] or 0
        bound = val["bound"]
        if bound is None:
            bound = e.delay + jitter + margin
        elif bound < e.delay:
            src = f"edges[{k}].bound" if own.bound is not None else f"network.bound (edges[{k}])"
            raise ScenarioError(
                f"{src}: expected an integer >= delay = {e.delay} (the design bound tau_bar "
                f"covers at least the nominal delay), got {bound} (edge {e.source} -> {e.target})"
            )
        out.append(
            EdgeChannel(
                delay=int(e.delay),
                jitter=int(jitter),
                loss=float(val["loss"] or 0.0),
                burst=val["burst"],
                true_delay=None if val["true_delay"] is None else int(val["true_delay"]),
                margin=int(margin),
                bound=int(bound),
            )
        )
    return tuple(out)


def bounds(scenario: Scenario) -> dict[tuple[int, int], int]:
    """``{(j, i): tau_bar_{j,i}}``: the design bounds (the delays without channel keys)."""
    return {
        (e.source, e.target): ch.bound
        for e, ch in zip(scenario.edges, edge_channels(scenario), strict=True)
    }


def clock_offsets(scenario: Scenario) -> Array:
    """``c_0..c_N`` (``c_0 = 0``: the exosystem's clock is the reference)."""
    return np.array([0, *(int(ag.clock_offset) for ag in scenario.agents)], dtype=np.int64)


def is_ideal(scenario: Scenario) -> bool:
    """Whether the scenario is the paper's network: no channel alters a delay, no clock
    offsets, and every bound is the delay (so the design is the paper's too)."""
    chans = edge_channels(scenario)
    return (
        all(ch.ideal and ch.bound == ch.delay for ch in chans) and not clock_offsets(scenario).any()
    )


# --------------------------------------------------------------------------- realization


@dataclass(frozen=True, eq=False)
class Realization:
    """The network's behaviour over one run, fixed before it starts.

    Attributes
    ----------
    edges : tuple of (j, i)
        The scenario's edges in file order (exosystem edges included).
    message_delay : (E, K+1) int32 array
        For the message sent on edge ``e`` at step ``k``: arrival step minus ``k`` (``>= 1``),
        ``-1`` for a lost message (built on demand for the ideal network).
    source : str
        ``"ideal"``, ``"seed N"`` or the replayed file.
    ideal : bool
        Every message arrives after exactly its edge's delay (``message_delay`` is then
        the delays, repeated; nothing is stored).
    """

    edges: tuple[tuple[int, int], ...]
    table: Array | None
    source: str = "ideal"
    delays: Array | None = None
    K: int = 0

    @classmethod
    def ideal_network(cls, scenario: Scenario, steps: int) -> Realization:
        """The ideal network's realization: every message arrives after ``tau_{j,i}``."""
        edges = tuple((e.source, e.target) for e in scenario.edges)
        tau = np.array([e.delay for e in scenario.edges], dtype=np.int32)
        return cls(edges, None, "ideal", tau, int(steps))

    @property
    def ideal(self) -> bool:
        """Every message arrives after exactly its edge's delay."""
        return self.table is None

    @property
    def message_delay(self) -> Array:
        """``(E, K+1)``: arrival step minus send step, ``-1`` for a lost message."""
        if self.table is not None:
            return self.table
        assert self.delays is not None  # the ideal network keeps its delays
        return np.repeat(self.delays[:, None], self.K + 1, axis=1)

    @property
    def steps(self) -> int:
        """``K``: messages are sent at ``k = 0..K``."""
        return int(self.table.shape[1]) - 1 if self.table is not None else int(self.K)

    def lost(self) -> Array:
        """Messages lost per edge (``(E,)``)."""
        if self.table is None:
            return np.zeros(len(self.edges), dtype=np.int64)
        return (self.table < 0).sum(axis=1)


def realize(scenario: Scenario, steps: int | None = None) -> Realization:
    """Draw the realization of ``scenario`` for ``steps`` steps (default ``scenario.steps``).

    A deterministic function of the scenario and ``[network] seed``: every edge ``j -> i``
    with a channel has its own random stream, numpy's PCG64 seeded with ``(seed, j, i)``,
    from which message ``s`` takes three uniforms ``(u_loss, u_jitter, u_burst)`` in turn.
    The message is lost if the Gilbert--Elliott chain is in its bad state or
    ``u_loss < loss``; otherwise its delay is ``(true_delay or delay) + floor(u_jitter (J+1))``;
    the chain (bad with probability ``p_good_to_bad`` after a good message, good again
    with ``p_bad_to_good``) steps on ``u_burst``. So a longer run extends the shorter one's
    realization, an edge's draws do not depend on the other edges, and an edge without
    channel keys draws nothing (the ideal network needs no seed).

    Returns
    -------
    Realization

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> realize(paper_example(steps=3)).message_delay   # the ideal network
    array([[ 4,  4,  4,  4],
           [ 5,  5,  5,  5],
           [ 6,  6,  6,  6],
           [11, 11, 11, 11],
           [ 3,  3,  3,  3],
           [10, 10, 10, 10],
           [12, 12, 12, 12]], dtype=int32)
    """
    K = int(scenario.steps if steps is None else steps)
    chans = edge_channels(scenario)
    edges = tuple((e.source, e.target) for e in scenario.edges)
    noisy = [n for n, ch in enumerate(chans) if not ch.ideal]
    if not noisy:
        return Realization.ideal_network(scenario, K)
    seed = scenario.network.seed if scenario.network is not None else 0
    out = np.empty((len(chans), K + 1), dtype=np.int32)
    for n, ch in enumerate(chans):
        out[n] = ch.base
    bursty = {n: b for n in noisy if (b := chans[n].burst) is not None}
    rows = max(1, _ELEMENTS // (K + 1))  # bursty edges whose chains are stepped together
    ub = np.empty((min(rows, len(bursty)), K + 1))
    pending: list[int] = []

    def chains() -> None:  # the Gilbert-Elliott chains of the pending edges, vectorized
        n_b = len(pending)
        pgb = np.array([bursty[n].p_good_to_bad for n in pending])
        pbg = np.array([bursty[n].p_bad_to_good for n in pending])
        u = ub[:n_b]
        lost = np.zeros((n_b, K + 1), dtype=bool)
        bad = np.zeros(n_b, dtype=bool)  # the chain starts in the good state
        for s in range(K + 1):
            lost[:, s] = bad
            bad = np.where(bad, u[:, s] >= pbg, u[:, s] < pgb)
        for r, n in enumerate(pending):
            out[n][lost[r]] = -1
        pending.clear()

    for n in noisy:
        ch = chans[n]
        u = np.random.default_rng([seed, *edges[n]]).random((K + 1, 3))
        row = out[n]
        if ch.jitter:
            row += np.minimum((u[:, 1] * (ch.jitter + 1)).astype(np.int32), ch.jitter)
        if ch.loss:
            row[u[:, 0] < ch.loss] = -1
        if ch.burst is not None:
            ub[len(pending)] = u[:, 2]
            pending.append(n)
            if len(pending) == ub.shape[0]:
                chains()
    if pending:
        chains()
    return Realization(edges, out, f"seed {seed}")


def realization_from_delays(
    scenario: Scenario, message_delay: Any, steps: int | None = None, source: str = "array"
) -> Realization:
    """A :class:`Realization` from an ``(E, K+1)`` table of message delays, checked.

    Every entry must be an integer ``>= 1`` or ``-1`` (lost); ``E`` the scenario's edges and
    ``K + 1`` the run's steps (``steps`` if given).
    """
    arr = np.asarray(message_delay)
    E = len(scenario.edges)
    where = f"{source}: message_delay"
    if arr.ndim != 2 or arr.shape[0] != E:
        raise ScenarioError(
            f"{where}: expected {E} edges (the scenario's) x K + 1 steps, got shape "
            f"{'x'.join(map(str, arr.shape))}"
        )
    if steps is not None and arr.shape[1] != int(steps) + 1:
        raise ScenarioError(
            f"{where}: expected {int(steps) + 1} steps (k = 0..{int(steps)}), got "
            f"{arr.shape[1]} (k = 0..{arr.shape[1] - 1}); pass --steps {arr.shape[1] - 1} "
            "or the run's scenario"
        )
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ScenarioError(f"{where}: expected integers (steps; -1 for a lost message)")
    arr = arr.astype(np.int64)
    bad = (arr < -1) | (arr == 0) | (arr > validation.MAX_STEPS)
    if bad.any():
        e, k = (int(x[0]) for x in np.nonzero(bad))
        j, i = scenario.edges[e].source, scenario.edges[e].target
        raise ScenarioError(
            f"{where}: expected -1 (lost) or an integer >= 1 (an arrival is never earlier "
            f"than one step after sending), got {arr[e, k]} for edge {j} -> {i} at k = {k}"
        )
    edges = tuple((e.source, e.target) for e in scenario.edges)
    tau = np.array([e.delay for e in scenario.edges], dtype=np.int64)
    if np.array_equal(arr, np.broadcast_to(tau[:, None], arr.shape)):
        return Realization(edges, None, source, tau.astype(np.int32), arr.shape[1] - 1)
    return Realization(edges, arr.astype(np.int32), source)


def _edges_match(scenario: Scenario, pairs: Sequence[tuple[int, int]], where: str) -> None:
    want = [(e.source, e.target) for e in scenario.edges]
    got = [(int(j), int(i)) for j, i in pairs]
    if got == want:
        return
    if len(got) != len(want):
        raise ScenarioError(
            f"{where}: edge_from/edge_to: expected the scenario's {len(want)} edges in file "
            f"order, got {len(got)}"
        )
    n = next(n for n, (a, b) in enumerate(zip(got, want, strict=True)) if a != b)
    raise ScenarioError(
        f"{where}: edge_from/edge_to: edge {n} is {got[n][0]} -> {got[n][1]}, expected "
        f"{want[n][0]} -> {want[n][1]} (the scenario's edges in file order)"
    )


def load_realization(path: str | Path, scenario: Scenario, steps: int | None = None) -> Realization:
    """The realization stored in a result file (netCDF) or a CSV of the same table.

    A netCDF file (``predsync run --out``, ``predsync live``) holds ``message_delay`` with
    dims ``(edge, k)`` and coordinates ``edge_from``, ``edge_to``; a CSV has the columns
    ``edge_from, edge_to, k, message_delay`` (any order, one row per message; others are
    ignored). Its edges must be the scenario's in file order, and its steps ``k = 0..K``
    with ``K = steps`` if given. Bad files are one line naming the file and the field.
    """
    p = Path(path)
    where = str(path)
    if not p.is_file():
        raise ScenarioError(f"{where}: no such file (--replay-delays)")
    if p.suffix.lower() == ".csv":
        import pandas as pd

        try:
            df = pd.read_csv(p)
        except Exception as exc:  # pandas raises many kinds for a malformed file
            raise ScenarioError(f"{where}: expected a CSV table ({type(exc).__name__})") from None
        for col in ("edge_from", "edge_to", "k", "message_delay"):
            if col not in df.columns:
                raise ScenarioError(
                    f"{where}: {col}: required column is missing (columns edge_from, edge_to, "
                    "k, message_delay)"
                )
        try:
            df = df.astype({"edge_from": np.int64, "edge_to": np.int64, "k": np.int64})
        except (ValueError, TypeError):
            raise ScenarioError(f"{where}: edge_from/edge_to/k: expected integers") from None
        order = {(e.source, e.target): n for n, e in enumerate(scenario.edges)}
        pairs = list(dict.fromkeys(zip(df.edge_from, df.edge_to, strict=True)))
        _edges_match(scenario, sorted(pairs, key=lambda t: order.get(t, len(order))), where)
        if not len(df):
            raise ScenarioError(f"{where}: message_delay: expected one row per message, got none")
        kmin, kmax = int(df.k.min()), int(df.k.max())
        K = kmax if steps is None else int(steps)
        if kmin != 0 or kmax != K:
            raise ScenarioError(
                f"{where}: k: expected steps 0..{K} (the run's), got {kmin}..{kmax}"
            )
        table = np.full((len(order), K + 1), np.iinfo(np.int64).min, dtype=np.int64)
        rows = np.array([order[(a, b)] for a, b in zip(df.edge_from, df.edge_to, strict=True)])
        vals = df.message_delay.to_numpy()
        if not np.issubdtype(vals.dtype, np.integer):
            if not (np.isfinite(vals).all() and (vals == np.round(vals)).all()):
                raise ScenarioError(f"{where}: message_delay: expected integers")
        table[rows, df.k.to_numpy()] = vals.astype(np.int64)
        if (table == np.iinfo(np.int64).min).any():
            e, k = (int(x[0]) for x in np.nonzero(table == np.iinfo(np.int64).min))
            raise ScenarioError(f"{where}: message_delay: no row for edge {e} at k = {k}")
        return realization_from_delays(scenario, table, K, where)
    import xarray as xr

    try:
        ds = xr.open_dataset(p)
    except Exception as exc:  # netCDF readers raise many kinds for a malformed file
        raise ScenarioError(
            f"{where}: expected a netCDF result file ({type(exc).__name__})"
        ) from None
    with ds:
        if "message_delay" not in ds:
            raise ScenarioError(
                f"{where}: message_delay: not in the file (a result of `predsync run --out` or "
                "`predsync live` holds it)"
            )
        md = ds["message_delay"]
        if md.dims != ("edge", "k"):
            raise ScenarioError(f"{where}: message_delay: expected dims (edge, k), got {md.dims}")
        for c in ("edge_from", "edge_to"):
            if c not in ds.coords and c not in ds:
                raise ScenarioError(f"{where}: {c}: coordinate missing")
        pairs = list(
            zip(ds["edge_from"].values.tolist(), ds["edge_to"].values.tolist(), strict=True)
        )
        _edges_match(scenario, pairs, where)
        return realization_from_delays(scenario, md.values, steps, where)


def recorded_receive(path: str | Path) -> str | None:
    """The receive policy a result file was made with (``receive`` or ``live_receive``
    attribute; ``None`` for a CSV or a file without it)."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return None
    import xarray as xr

    with xr.open_dataset(p) as ds:
        got = ds.attrs.get("receive", ds.attrs.get("live_receive"))
    return got if got in RECEIVE else None


def write_realization_csv(realization: Realization, path: str | Path) -> Path:
    """Write ``message_delay(edge, k)`` as CSV, one row per message: ``edge_from, edge_to,
    k, message_delay`` (what :func:`load_realization` reads), atomically."""
    import pandas as pd

    from predsync.fileio import atomic_path

    md = realization.message_delay
    E, K1 = md.shape
    src = np.array([j for j, _ in realization.edges])
    dst = np.array([i for _, i in realization.edges])
    frame = pd.DataFrame(
        {
            "edge_from": np.repeat(src, K1),
            "edge_to": np.repeat(dst, K1),
            "k": np.tile(np.arange(K1), E),
            "message_delay": md.reshape(-1),
        }
    )
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False, chunksize=200_000)
    return Path(path)


# --------------------------------------------------------------------------- selection


@dataclass(frozen=True, eq=False)
class Selection:
    """The message each receiver uses at each step, from the realization alone.

    Attributes
    ----------
    receive : str
        The receive policy.
    stamp : (K+1, E) int32 array
        True send step of the message used on edge ``e`` at step ``k`` (``-1``: none yet).
    age : (K+1, E) int32 array
        The age the receiver reads it at: its clock minus the stamp, ``(k - s) + b_e``
        (``nominal``: ``tau``); ``-1`` where ``stamp`` is ``-1``.
    offset : (E,) int64 array
        ``b_e = c_i - c_j``.
    stamp_by_edge, age_by_edge : (E, K+1) int32 arrays
        ``stamp`` and ``age`` edge by edge (what :func:`select` computes; the schedule reads
        them so, one edge's steps in a row).
    """

    receive: str
    stamp: Array
    age: Array
    offset: Array
    stamp_by_edge: Array | None = None
    age_by_edge: Array | None = None

    def by_edge(self) -> tuple[Array, Array]:
        """``(stamp, age)`` as ``(E, K+1)`` arrays (the stored ones, else transposed).

        Examples
        --------
        >>> from predsync.scenarios import paper_example
        >>> sc = paper_example(steps=8)
        >>> sel = select(sc, realize(sc), "freshest")
        >>> st, ag = sel.by_edge()
        >>> bool((st == sel.stamp.T).all()), bool((sel.step_major().by_edge()[1] == ag).all())
        (True, True)
        """
        if self.stamp_by_edge is not None and self.age_by_edge is not None:
            return self.stamp_by_edge, self.age_by_edge
        return np.ascontiguousarray(self.stamp.T), np.ascontiguousarray(self.age.T)

    def step_major(self) -> Selection:
        """The same selection without the edge-by-edge copies (their memory freed)."""
        return Selection(self.receive, self.stamp, self.age, self.offset)

    def max_age(self) -> Array:
        """The largest age read per edge (``-1``: nothing used)."""
        return self.age.max(axis=0, initial=-1)


def _count_le(m: Array, K: int) -> Array:
    """Per row of the nondecreasing ``m`` ``(n, K+1)``: ``#{s : m[s] <= k}``, ``k = 0..K``."""
    n = m.shape[0]
    idx = np.minimum(m, K + 1).astype(np.intp)
    idx += (K + 2) * np.arange(n, dtype=np.intp)[:, None]
    hist = np.bincount(idx.ravel(), minlength=n * (K + 2)).reshape(n, K + 2)
    return np.cumsum(hist[:, : K + 1], axis=1, dtype=np.int32)


def _newest_eligible(eligible_from: Array, K: int) -> Array:
    """``max {s : eligible_from[s] <= k}`` per row and ``k`` (``-1``: none)."""
    m = np.minimum.accumulate(eligible_from[:, ::-1], axis=1)[:, ::-1]
    out = _count_le(m, K)
    out -= 1
    return out


def _select_chunk(
    d: Array, tau: Array, tau_bar: Array, b: Array, c_recv: Array, receive: str
) -> tuple[Array, Array]:
    """Stamp and age ``(n, K+1)`` int32 of one chunk of edges (see :func:`select`)."""
    n, K1 = d.shape
    K = K1 - 1
    i32 = np.int32
    big = i32(4 * (K + 1) + 4)
    tau, tau_bar, b = tau.astype(i32), tau_bar.astype(i32), b.astype(i32)
    s = np.arange(K1, dtype=i32)[None, :]
    # arrival step (true time); any arrival after K is "never" (clipped: no overflow)
    arr = np.where(d >= 0, s + np.minimum(d, big), big)
    k = s
    if receive == "nominal":
        # the latest arrival (of several in one step, the larger stamp), read as tau old
        s = s.astype(np.int64)
        best = np.full((n, K1), -1, dtype=np.int64)
        rows = np.broadcast_to(np.arange(n)[:, None], (n, K1))
        ok = arr <= K
        np.maximum.at(best, (rows[ok], arr[ok]), np.broadcast_to(s, (n, K1))[ok])
        last = np.maximum.accumulate(np.where(best >= 0, k, -1), axis=1)
        stamp = np.where(last >= 0, np.take_along_axis(best, np.maximum(last, 0), axis=1), -1)
        age = np.where(stamp >= 0, tau[:, None], -1)
        return stamp.astype(i32), age.astype(i32)
    bb = b[:, None]
    if receive == "freshest":
        # arrived, and at least tau old by the receiver's clock: (k - s) + b >= tau
        stamp = _newest_eligible(np.maximum(arr, s + (tau[:, None] - bb)), K)
    else:  # playout: the message stamped tau_bar old; else the nearest newer usable; else older
        t = k + bb - tau_bar[:, None]  # the target's true send step
        tc = np.clip(t, 0, K)
        tgt = (t >= 0) & (t <= K) & (np.take_along_axis(arr, tc, axis=1) <= k)
        spread = (tau_bar - tau)[:, None]
        newer = np.full((n, K1), -1, dtype=i32)
        for dd in range(1, int(spread.max(initial=0)) + 1):
            cand = t + dd
            cc = np.clip(cand, 0, K)
            hit = (
                (newer < 0)
                & (dd <= spread)
                & (cand >= 0)
                & (cand <= K)
                & (np.take_along_axis(arr, cc, axis=1) <= k)
            )
            newer[hit] = cand[hit]
        older = _newest_eligible(np.maximum(arr, s + (tau_bar[:, None] + 1 - bb)), K)
        g = np.where(tgt, t, np.where(newer >= 0, newer, older))
        g[k + c_recv[:, None] < tau_bar[:, None]] = -1  # zeros while k < tau_bar (eq. (22))
        stamp = np.maximum.accumulate(g, axis=1)  # a receiver never goes back to an older one
    age = np.where(stamp >= 0, k - stamp + bb, i32(-1))
    return stamp, age


def select(
    scenario: Scenario, realization: Realization, receive: str, method: str = "exact"
) -> Selection:
    """Which message every receiver uses at every step, and the age it reads it at.

    The vectorized twin of the receiver in :class:`predsync.nodes.AgentNode` (the tests
    hold the two to each other on random realizations), for the policies of
    docs/networks.md:

    * ``freshest`` -- the newest message that has arrived and whose age (by the
      receiver's clock) is at least ``tau``;
    * ``playout`` -- zeros while the receiver's clock is below ``tau_bar`` (eq. (22)); then
      the message of age ``tau_bar`` if it has arrived, else the oldest newer one that has
      arrived and is at least ``tau`` old, else the newest older one; never an older
      message than the one used the step before;
    * ``nominal`` -- the latest arrival (of several in one step, the larger stamp), read as
      if it were exactly ``tau`` old.

    ``delay-free`` has no channel: the message of the same step, age 0.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> sc = paper_example(steps=8)
    >>> sel = select(sc, realize(sc), "freshest")
    >>> sel.stamp[:, 0]      # edge 0 -> 1, tau = 4
    array([-1, -1, -1, -1,  0,  1,  2,  3,  4], dtype=int32)
    >>> sel.age[:, 0]
    array([-1, -1, -1, -1,  4,  4,  4,  4,  4], dtype=int32)
    """
    check_choice(receive, RECEIVE, "receive")
    E = len(scenario.edges)
    K = realization.steps
    c = clock_offsets(scenario)
    src = np.array([e.source for e in scenario.edges], dtype=np.int64)
    dst = np.array([e.target for e in scenario.edges], dtype=np.int64)
    b = c[dst] - c[src]
    if method == "delay-free":
        k = np.arange(K + 1, dtype=np.int32)
        stamp = np.repeat(k[:, None], E, axis=1)
        return Selection(receive, stamp, np.zeros_like(stamp), np.zeros(E, np.int64))
    chans = edge_channels(scenario)
    tau = np.array([ch.delay for ch in chans], dtype=np.int64)
    tau_bar = np.array([ch.bound for ch in chans], dtype=np.int64)
    stamp_e = np.empty((E, K + 1), dtype=np.int32)  # computed edge by edge
    age_e = np.empty((E, K + 1), dtype=np.int32)
    d = realization.message_delay
    chunk = max(1, _ELEMENTS // (4 * (K + 1)))
    for c0 in range(0, E, chunk):
        sl = slice(c0, min(E, c0 + chunk))
        stamp_e[sl], age_e[sl] = _select_chunk(
            d[sl], tau[sl], tau_bar[sl], b[sl], c[dst[sl]], receive
        )
    stamp = np.empty((K + 1, E), dtype=np.int32)  # and step by step, for the engines
    age = np.empty((K + 1, E), dtype=np.int32)
    for c0 in range(0, E, 256):  # transposed in blocks of edges (cache-sized)
        sl = slice(c0, min(E, c0 + 256))
        stamp[:, sl] = stamp_e[sl].T
        age[:, sl] = age_e[sl].T
    return Selection(receive, stamp, age, b, stamp_e, age_e)


# --------------------------------------------------------------------------- the record


@dataclass(eq=False)
class NetworkRecord:
    """What the network did in one run and what every receiver used (for the certificate).

    Attributes
    ----------
    receive, send : str
        Receive policy and send mode.
    realization : Realization
    age : (K+1, E) int32 array or None
        The age each receiver read the message it used at (``-1``: none yet); ``None``:
        the ideal network's (``tau`` from ``k = tau`` on), built on demand by :meth:`ages`.
    fill : (K+1, E) bool array, a function returning it, or None
        Whether the receiver filled entries by ``S`` at that step (``None``: never; a
        function: computed when first asked for).
    channels : tuple of EdgeChannel
    offsets : (N+1,) array
        Clock offsets ``c_0..c_N``.
    """

    receive: str
    send: str
    realization: Realization
    age: Array | None
    fill: Array | Callable[[], Array] | None
    channels: tuple[EdgeChannel, ...]
    offsets: Array

    def _tau(self) -> Array:
        return np.array([ch.delay for ch in self.channels], dtype=np.int64)

    def ages(self) -> Array:
        """``age`` as an array (the ideal network's built on demand)."""
        if self.age is not None:
            return self.age
        tau = self._tau()
        k = np.arange(self.realization.steps + 1)[:, None]
        return np.where(k >= tau, tau, -1).astype(np.int32)

    def fills(self) -> Array:
        """``fill`` as an array."""
        if callable(self.fill):
            self.fill = self.fill()
        if self.fill is not None:
            return self.fill
        return np.zeros((self.realization.steps + 1, len(self.channels)), dtype=bool)

    def fill_steps(self) -> Array:
        """Per edge: steps at which entries were filled by ``S`` (after the first arrival)."""
        if self.fill is None:
            return np.zeros(len(self.channels), dtype=np.int64)
        return self.fills().sum(axis=0)

    def max_age(self) -> Array:
        """Per edge: the largest age of a message used (``-1``: none)."""
        if self.age is None:
            tau = self._tau()
            return np.where(tau <= self.realization.steps, tau, -1)
        return self.age.max(axis=0, initial=-1)

    def outside_bound(self) -> Array:
        """Per edge: steps ``k >= tau_bar`` at which the message used was not between
        ``tau`` and ``tau_bar`` old (or there was none): where the claim of
        docs/networks.md#exactness-under-bounded-jitter does not apply."""
        if self.age is None:
            return np.zeros(len(self.channels), dtype=np.int64)
        tau = self._tau()
        tb = np.array([ch.bound for ch in self.channels])
        k = np.arange(self.age.shape[0])[:, None]
        late = (k >= tb) & ((self.age < tau) | (self.age > tb))
        return late.sum(axis=0)

    def ideal(self) -> bool:
        """The paper's network: every message ``tau`` late, ``tau_bar = tau``, no offsets."""
        return (
            self.realization.ideal
            and not self.offsets.any()
            and all(ch.bound == ch.delay for ch in self.channels)
        )

    def within_bound(self) -> bool:
        """Whether the claim's hypothesis held on every edge: stamps read correctly (no
        clock offsets), ``freshest`` or ``playout`` (or the ideal network, where ``nominal``
        is the same), and every age in ``tau..tau_bar`` from ``k = tau_bar`` on."""
        if self.ideal():
            return True
        return (
            self.receive in ("freshest", "playout")
            and not self.offsets.any()
            and not self.outside_bound().any()
        )

    def why_not(self) -> list[str]:
        """Why the claim does not apply (empty when :meth:`within_bound`)."""
        if self.within_bound():
            return []
        out = []
        if self.receive == "nominal":
            out.append("receive nominal reads every message as tau old")
        if self.offsets.any():
            out.append("clock offsets bias the ages")
        outside = self.outside_bound()
        if outside.any():
            ages = self.max_age()
            tb = np.array([ch.bound for ch in self.channels])
            e = int(np.argmax(outside))
            j, i = self.realization.edges[e]
            out.append(
                f"messages older than tau_bar on {int((outside > 0).sum())} edges "
                f"({j}->{i}: {int(outside[e])} steps, ages up to {int(ages[e])} > "
                f"tau_bar = {int(tb[e])})"
            )
        return out
