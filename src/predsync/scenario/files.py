"""Scenario files: TOML (format version 1) in and out.

A scenario file has these keys (node 0 is the exosystem, agents are numbered
``1..N`` by their order in the file; see ``docs/scenario-format.md``)::

    version = 1                      # optional, the only version is 1
    name = "paper-example"           # optional (default: the file's stem)
    steps = 300                      # optional (default 300): states at k = 0..K
    [exosystem]                      # required: S (q x q), F (p x q), v0 (q)
    [[agents]]                       # required, one table per agent
                                     #   A, B, C required; K, L, x0, xi0, xhat0, name optional
    [[edges]]                        # required: from, to, delay (integer >= 1), weight (default 1)
    [protocol]                       # optional: beta, controller, q_weight, r_weight, gain_method,
                                     #   receive, send
    [network]                        # optional: seed and default channel keys (docs/networks.md)

Edges may carry channel keys (``jitter``, ``loss``, ``burst``, ``true_delay``, ``margin``,
``bound``, ``changes``) and agents a ``clock_offset`` and a ``clock_drift``; without them the
network is the paper's.

Every public constructor here validates at the boundary: bad input raises
:class:`~predsync.core.errors.ScenarioError` with one line that names the field and
says what was expected, e.g. ``agents[2].B: expected 3 rows to match A (3x3),
got 2``. Agents are named 1-based as in the paper (``agents[1]`` is agent 1);
edges by their 0-based position in the file (``edges[0]`` is the first
``[[edges]]`` table), with ``(j -> i)`` shown.

Delays must be integers: a TOML float such as ``4.0`` is refused (write ``4``),
and so is a Python ``float`` in the API, so a delay is never rounded silently.
Unknown keys are refused, naming the key and the closest valid one, so that a
typo cannot pass silently.

Examples
--------
>>> sc = loads_scenario('''
... name = "two"
... [exosystem]
... S = [[1.0]]
... F = [[-1.0]]
... v0 = [1.0]
... [[agents]]
... A = [[0.5]]
... B = [[1.0]]
... C = [[1.0]]
... [[edges]]
... from = 0
... to = 1
... delay = 2
... ''')
>>> sc.N, sc.delays(), sc.steps
(1, {(0, 1): 2}, 300)
>>> loads_scenario(sc.to_toml()).delays() == sc.delays()
True
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core import validation
from predsync.core.errors import ScenarioError
from predsync.scenario import channels, specs, timebase
from predsync.scenario.checks import validate
from predsync.scenario.convert import (
    as_rounding,
    check_keys,
    describe,
    fail,
    flag,
    is_integer,
    time_dt,
)
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario
from predsync.scenario.toml_text import FORMAT_VERSION, scenario_toml

__all__ = [
    "FORMAT_VERSION",
    "DEFAULT_STEPS",
    "load_scenario",
    "loads_scenario",
    "dump_scenario",
    "agent_from_table",
    "edge_from_table",
    "scenario_diff",
]

#: ``steps`` when a file or constructor does not give it
DEFAULT_STEPS = 300

_TOP_KEYS: tuple[str, ...] = (
    "version",
    "name",
    "steps",
    "exosystem",
    "agents",
    "edges",
    "protocol",
    "network",
)
_EXO_KEYS: tuple[str, ...] = ("S", "F", "v0", "name")
_AGENT_KEYS: tuple[str, ...] = (
    "name",
    "A",
    "B",
    "C",
    "K",
    "L",
    "x0",
    "xi0",
    "xhat0",
    "clock_offset",
    "clock_drift",
)
_EDGE_KEYS: tuple[str, ...] = ("from", "to", "delay", "weight", *channels.CHANNEL_KEYS)
_PROTOCOL_KEYS: tuple[str, ...] = (
    "beta",
    "controller",
    "q_weight",
    "r_weight",
    "gain_method",
    "receive",
    "send",
)
# step counters aligned from the traffic and horizons re-planned online (docs/networks.md)
_PROTOCOL_KEYS += ("clock", "clock_window", "horizons", "adapt_after")
# time and per-agent references (docs/time.md): parsed by the functions of the section
# "time, continuous models and references" below
_TOP_KEYS += ("dt", "rounding")
_EXO_KEYS += ("continuous",)
_AGENT_KEYS += ("F", "continuous", "clock_offset_s")
# the agent's own design and its real plant (predsync.scenario.specs)
_AGENT_KEYS += (*specs.GAIN_KEYS, "plant")
_TOP_KEYS += ("duration",)
_EDGE_SECONDS_KEYS: tuple[str, ...] = ("delay_s", *channels.CHANNEL_SECONDS_KEYS)
_EDGE_KEYS += (*_EDGE_SECONDS_KEYS, "rounding")


# --------------------------------------------------------------------------- tables


def _time_from_table(data: Mapping) -> tuple[float | None, str | None]:
    """The top-level ``dt`` (seconds) and ``rounding`` of a file."""
    dt = time_dt(data.get("dt"))
    rounding = as_rounding(data.get("rounding"), "rounding")
    if rounding is not None and dt is None:
        raise fail(
            "rounding: applies to times in seconds (delay_s, jitter_s, ...), which need the "
            "sampling period dt; expected a top-level dt = ... (seconds)"
        )
    return dt, rounding


def _exosystem_from_table(t: Mapping) -> Exosystem:
    """``[exosystem]``; with ``continuous = true`` its ``S`` is ``S_c`` (``dv/dt = S_c v``)."""
    if flag(t.get("continuous", False), "exosystem.continuous"):
        return Exosystem(
            S=None,  # type: ignore[arg-type]
            F=t["F"],
            v0=t["v0"],
            S_c=t["S"],
            name=t.get("name"),
        )
    return Exosystem(S=t["S"], F=t["F"], v0=t["v0"], name=t.get("name"))


def agent_from_table(
    t: Mapping, where: str, dt: float | None = None, rounding: str | None = None
) -> Agent:
    """One ``[[agents]]`` table (or dict); with ``continuous = true`` its ``A``, ``B`` are
    ``A_c``, ``B_c``; ``clock_offset_s`` (seconds) becomes ``clock_offset`` (steps of ``dt``)."""
    check_keys(t, _AGENT_KEYS, where)
    for key in ("A", "B", "C"):
        if t.get(key) is None:
            raise fail(f"{where}.{key}: required key is missing")
    own = ("continuous", "clock_offset_s", "clock_drift", "plant", *specs.GAIN_KEYS)
    kw: dict[str, Any] = {k: t.get(k) for k in _AGENT_KEYS if k not in own}
    if "clock_drift" in t:
        kw["clock_drift"] = t["clock_drift"]
    kw["clock_offset"] = _clock_offset_from_table(t, where, dt, rounding)
    kw["gains"] = specs.gain_spec_from_table(t, where)
    kw["plant"] = specs.plant_spec_from_table(t.get("plant"), f"{where}.plant")
    if flag(t.get("continuous", False), f"{where}.continuous"):
        kw["A_c"], kw["B_c"] = kw["A"], kw["B"]
        kw["A"] = kw["B"] = None
    return Agent(**kw)


def edge_from_table(t: Mapping, where: str, dt: float | None, rounding: str | None) -> Edge:
    """One ``[[edges]]`` table (or dict): ``delay`` in steps or ``delay_s`` in seconds, and
    the channel keys, each in steps or in seconds (``jitter_s``, ...; docs/time.md)."""
    check_keys(t, _EDGE_KEYS, where)
    for key in ("from", "to"):
        if key not in t:
            raise fail(f"{where}.{key}: required key is missing")
    context = f"edge {t['from']!s} -> {t['to']!s}"
    if "rounding" in t and not any(k in t for k in _EDGE_SECONDS_KEYS):
        raise fail(
            f"{where}.rounding: applies to the keys in seconds ({', '.join(_EDGE_SECONDS_KEYS)}), "
            "not to keys in steps"
        )
    rounding = as_rounding(t.get("rounding"), f"{where}.rounding") or rounding
    delay = timebase.steps_of_key(t, "delay", dt, rounding=rounding, where=where, context=context)
    if delay is None:
        raise fail(f"{where}.delay: required key is missing")
    ch = channels.channel_from_table(t, where, dt, rounding, context)
    delay_s = None  # kept when not a whole number of periods (a channel in seconds uses it)
    if (
        "delay_s" in t
        and dt is not None
        and abs(float(t["delay_s"]) / dt - delay)
        > (timebase.MULTIPLE_RTOL * max(1.0, float(delay)))
    ):
        delay_s = float(t["delay_s"])
    return Edge(t["from"], t["to"], delay, t.get("weight", 1.0), ch if ch.given() else None,
                delay_s)  # fmt: skip


def _clock_offset_from_table(t: Mapping, where: str, dt: float | None, rounding: str | None) -> Any:
    """``clock_offset`` (steps) or ``clock_offset_s`` (seconds) of an ``[[agents]]`` table."""
    return timebase.steps_of_key(
        t, "clock_offset", dt, rounding=rounding, where=where, minimum=-validation.MAX_DELAY
    )


def _network_from_dict(
    data: Mapping, dt: float | None = None, rounding: str | None = None
) -> channels.Network | None:
    return (
        None
        if "network" not in data
        else channels.network_from_table(data["network"], dt, rounding)
    )


def _network_diff(a: Scenario, b: Scenario) -> list[str]:
    """:func:`scenario_diff` of channels, clock offsets, ``[network]``, receive and send."""
    diffs = []
    for key in ("receive", "send", "clock", "clock_window", "horizons", "adapt_after"):
        x, y = getattr(a.protocol, key), getattr(b.protocol, key)
        if x != y:
            diffs.append(f"protocol.{key}: {x!r} != {y!r}")
    if a.network != b.network:
        diffs.append(f"network: {a.network} != {b.network}")
    if a.N == b.N:
        for i, (x, y) in enumerate(zip(a.agents, b.agents, strict=True), 1):
            if x.clock_offset != y.clock_offset:
                diffs.append(f"agents[{i}].clock_offset: {x.clock_offset} != {y.clock_offset}")
            if x.clock_drift != y.clock_drift:
                diffs.append(f"agents[{i}].clock_drift: {x.clock_drift} != {y.clock_drift}")
    if len(a.edges) == len(b.edges):
        for k, (x, y) in enumerate(zip(a.edges, b.edges, strict=True)):
            if (x.channel or channels.Channel()) != (y.channel or channels.Channel()):
                diffs.append(f"edges[{k}].channel: {x.channel} != {y.channel}")
    return diffs


def _top_level_in(t: Any, where: str) -> None:
    """Refuse a top-level key found inside a table: in TOML every key after a ``[table]``
    header belongs to that table, so ``steps = 60`` written after ``[network]`` is
    ``network.steps``."""
    if not isinstance(t, Mapping):
        return
    allowed = {
        "exosystem": _EXO_KEYS,
        "protocol": _PROTOCOL_KEYS,
        "network": channels.NETWORK_KEYS,
    }.get(where, _AGENT_KEYS if where.startswith("agents") else _EDGE_KEYS)
    for key in t:
        if key in _TOP_KEYS and key not in allowed:
            header = f"[{where}]" if "[" not in where else f"[[{where.split('[')[0]}]]"
            raise fail(
                f"{where}: {key!r} is a top-level key, not a key of {header}: TOML reads every "
                f"key after a {header} header into that table; move {key} = ... above the first "
                "[table] header"
            )


def _table(value: Any, where: str, header: str) -> Mapping:
    if not isinstance(value, Mapping):
        raise fail(f"{where}: expected a table ({header}), got {describe(value)}")
    return value


def _array_of_tables(value: Any, where: str) -> list:
    if not isinstance(value, list) or not all(isinstance(t, Mapping) for t in value):
        raise fail(
            f"{where}: expected an array of tables ([[{where}]] sections), got {describe(value)}"
        )
    return value


def _scenario_from_dict(
    data: Mapping, *, default_name: str, allow_cycles: bool, base: Path | None = None
) -> Scenario:
    check_keys(data, _TOP_KEYS, "top level")
    if "version" in data:
        v = data["version"]
        if not is_integer(v) or v != FORMAT_VERSION:
            raise fail(f"version: expected {FORMAT_VERSION}, got {describe(v)}")
    name = data.get("name", default_name)
    steps = data.get("steps", DEFAULT_STEPS)
    for key in ("exosystem", "protocol", "network"):
        _top_level_in(data.get(key), key)
    for key in ("agents", "edges"):
        tables = data.get(key)
        if not isinstance(tables, list):  # refused with its field below
            continue
        for k, t in enumerate(tables):
            if isinstance(t, Mapping):
                _top_level_in(t, f"{key}[{k + 1 if key == 'agents' else k}]")
    if "exosystem" not in data:
        raise fail("exosystem: required table is missing ([exosystem] with S, F, v0)")
    exo_t = _table(data["exosystem"], "exosystem", "[exosystem]")
    check_keys(exo_t, _EXO_KEYS, "exosystem")
    for key in ("S", "F", "v0"):
        if key not in exo_t:
            raise fail(f"exosystem.{key}: required key is missing")
    exo = _exosystem_from_table(exo_t)
    dt, rounding = _time_from_table(data)
    if "duration" in data:
        if "steps" in data:
            raise fail("duration: expected steps (K) or duration (seconds), got both")
        steps = timebase.duration_steps(data["duration"], dt, "duration")
    if "agents" not in data:
        raise fail("agents: expected at least one agent ([[agents]] table with A, B, C)")
    agents = []
    for i, t in enumerate(_array_of_tables(data["agents"], "agents"), 1):
        agents.append(agent_from_table(t, f"agents[{i}]", dt, rounding))
    if "edges" not in data:
        raise fail("edges: expected at least one edge ([[edges]] table with from, to, delay)")
    edges = []
    for k, t in enumerate(_array_of_tables(data["edges"], "edges")):
        edges.append(edge_from_table(t, f"edges[{k}]", dt, rounding))
    proto_t = _table(data.get("protocol", {}), "protocol", "[protocol]")
    check_keys(proto_t, _PROTOCOL_KEYS, "protocol")
    protocol = Protocol(**proto_t)
    sc = Scenario(
        name=name,
        steps=steps,
        exosystem=exo,
        agents=tuple(agents),
        edges=tuple(edges),
        protocol=protocol,
        dt=dt,
        network=_network_from_dict(data, dt, rounding),
    )
    if sc.network is not None and isinstance(sc.network.trace, str) and base is not None:
        from dataclasses import replace  # a trace is read relative to the scenario file

        sc = replace(sc, network=replace(sc.network, trace=str(base / sc.network.trace)))
    return validate(sc, allow_cycles=allow_cycles)


def loads_scenario(
    text: str,
    source: str = "<string>",
    *,
    allow_cycles: bool = False,
    name: str | None = None,
    base: str | Path | None = None,
) -> Scenario:
    """Parse and validate a scenario from TOML text.

    Parameters
    ----------
    text : str
        TOML, format version 1.
    source : str
        Shown at the start of every error message.
    allow_cycles : bool, default False
        Accept a cyclic graph (to be passed to :func:`make_acyclic`).
    name : str, optional
        Scenario name when the text has no ``name`` key (default ``"scenario"``).
    base : str or Path, optional
        The folder a relative ``[network] trace`` path is read from (default: the working
        directory; :func:`load_scenario`: the file's folder).

    Raises
    ------
    ScenarioError
        ``"<source>: <field>: expected ..., got ..."``; malformed TOML gives
        ``"<source>: malformed TOML: ... (at line L, column C)"``.

    Examples
    --------
    >>> loads_scenario("steps = \\n", source="x.toml")
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: x.toml: malformed TOML: Invalid value (at line 1, column 9)
    """
    data = validation.parse_toml(text, source, error=ScenarioError)
    try:
        return _scenario_from_dict(
            data,
            default_name=name or "scenario",
            allow_cycles=allow_cycles,
            base=None if base is None else Path(base),
        )
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def load_scenario(path: str | Path, *, allow_cycles: bool = False) -> Scenario:
    """Read and validate a scenario file (TOML, format version 1).

    The scenario's name defaults to the file's stem.

    Examples
    --------
    >>> load_scenario("no/such/file.toml")
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: no/such/file.toml: no such file
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: expected a scenario file, got a directory") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: expected UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    return loads_scenario(
        text, source=str(path), allow_cycles=allow_cycles, name=p.stem, base=p.parent
    )


# --------------------------------------------------------------------------- TOML writing


def dump_scenario(sc: Scenario, *, comment: str | None = None) -> str:
    """The scenario as TOML text (format version 1) that :func:`loads_scenario` reads back.

    Floats are written with ``repr`` precision, so the round trip is exact.
    ``None`` fields (``K``, ``L``, initial states, ``beta``, names) are left out.

    Parameters
    ----------
    sc : Scenario
    comment : str, optional
        Written as ``#`` comment lines at the top.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> text = dump_scenario(paper_example())
    >>> print(text.splitlines()[1])
    version = 1
    >>> back = loads_scenario(text)
    >>> scenario_diff(back, paper_example())
    []
    """
    return scenario_toml(validate(sc, allow_cycles=True), comment=comment)


# --------------------------------------------------------------------------- equality


def scenario_diff(a: Scenario, b: Scenario, *, atol: float = 0.0) -> list[str]:
    """Fields in which two scenarios differ (arrays compared to ``atol``); ``[]`` if equal.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> scenario_diff(paper_example(), paper_example().with_steps(10))
    ['steps: 300 != 10']
    """

    def arr(x, y, where):
        if x is None or y is None:
            if (x is None) != (y is None):
                diffs.append(f"{where}: {'None' if x is None else 'set'} != "
                             f"{'None' if y is None else 'set'}")  # fmt: skip
            return
        x, y = np.asarray(x, float), np.asarray(y, float)
        if x.shape != y.shape:
            diffs.append(f"{where}: shape {x.shape} != {y.shape}")
        elif not np.allclose(x, y, rtol=0.0, atol=atol):
            diffs.append(f"{where}: max difference {np.max(np.abs(x - y)):.3g}")

    diffs: list[str] = []
    if a.name != b.name:
        diffs.append(f"name: {a.name!r} != {b.name!r}")
    if a.steps != b.steps:
        diffs.append(f"steps: {a.steps} != {b.steps}")
    if a.dt != b.dt:
        diffs.append(f"dt: {a.dt} != {b.dt}")
    if a.exosystem.name != b.exosystem.name:
        diffs.append(f"exosystem.name: {a.exosystem.name!r} != {b.exosystem.name!r}")
    for key in ("S", "F", "v0", "S_c"):
        arr(getattr(a.exosystem, key), getattr(b.exosystem, key), f"exosystem.{key}")
    if a.N != b.N:
        diffs.append(f"agents: {a.N} != {b.N}")
    else:
        for i, (x, y) in enumerate(zip(a.agents, b.agents, strict=True), 1):
            if x.name != y.name:
                diffs.append(f"agents[{i}].name: {x.name!r} != {y.name!r}")
            for key in ("A", "B", "C", "K", "L", "x0", "xi0", "xhat0", "F", "A_c", "B_c"):
                arr(getattr(x, key), getattr(y, key), f"agents[{i}].{key}")
            for part in ("gains", "plant"):
                gx, gy = getattr(x, part), getattr(y, part)
                kx = {} if gx is None else gx.given()
                ky = {} if gy is None else gy.given()
                if set(kx) != set(ky):
                    diffs.append(f"agents[{i}].{part}: keys {sorted(kx)} != {sorted(ky)}")
                for key in kx.keys() & ky.keys():
                    arr(np.real(kx[key]), np.real(ky[key]), f"agents[{i}].{part}.{key}")
                    arr(np.imag(kx[key]), np.imag(ky[key]), f"agents[{i}].{part}.{key} (imag)")
    ea = [(e.source, e.target, e.delay, float(e.weight)) for e in a.edges]
    eb = [(e.source, e.target, e.delay, float(e.weight)) for e in b.edges]
    if len(ea) != len(eb):
        diffs.append(f"edges: {len(ea)} != {len(eb)}")
    else:
        for k, (ex, ey) in enumerate(zip(ea, eb, strict=True)):
            if ex[:3] != ey[:3] or abs(ex[3] - ey[3]) > atol:
                diffs.append(f"edges[{k}]: {ex} != {ey}")
    pa, pb = a.protocol, b.protocol
    for key in ("controller", "gain_method"):
        if getattr(pa, key) != getattr(pb, key):
            diffs.append(f"protocol.{key}: {getattr(pa, key)!r} != {getattr(pb, key)!r}")
    for key in ("beta", "q_weight", "r_weight"):
        x, y = getattr(pa, key), getattr(pb, key)
        if (x is None) != (y is None) or (x is not None and abs(x - y) > atol):
            diffs.append(f"protocol.{key}: {x} != {y}")
    return diffs + _network_diff(a, b)
