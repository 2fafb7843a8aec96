"""A scenario as TOML text (format version 1): the writer, and nothing that validates.

:func:`scenario_toml` formats the fields of a scenario as they are; floats are written with
``repr`` precision, so the round trip through :func:`predsync.scenario.files.loads_scenario`
is exact. :func:`predsync.scenario.files.dump_scenario` validates first.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w

from predsync.scenario import channels, specs

if TYPE_CHECKING:  # the scenario's classes import this module (Scenario.to_toml)
    from predsync.scenario.model import Scenario

__all__ = [
    "FORMAT_VERSION",
    "scenario_toml",
    "fmt_float",
    "fmt_vector",
    "fmt_matrix",
    "fmt_value",
    "gain_spec_toml",
    "plant_spec_toml",
]

#: the only scenario file format version
FORMAT_VERSION = 1


def fmt_float(x: float) -> str:
    return repr(float(x))  # shortest repr: round-trips exactly; always has '.' or 'e'


def fmt_vector(v: np.ndarray) -> str:
    return "[" + ", ".join(fmt_float(x) for x in v) + "]"


def fmt_matrix(key: str, M: np.ndarray) -> str:
    rows = [fmt_vector(r) for r in M]
    one_line = f"{key} = [" + ", ".join(rows) + "]"
    if len(one_line) <= 100:
        return one_line
    return f"{key} = [\n" + "".join(f"    {r},\n" for r in rows) + "]"


def fmt_value(key: str, value: Any) -> str:
    return tomli_w.dumps({key: value}).rstrip("\n")


def _fmt(key: str, value: Any) -> str:
    if isinstance(value, np.ndarray) and value.ndim == 2:
        return fmt_matrix(key, value)
    if isinstance(value, np.ndarray):
        return f"{key} = {fmt_vector(value)}"
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return f"{key} = {int(value)}"
    return f"{key} = {fmt_float(value)}"


def _fmt_poles(key: str, z: np.ndarray) -> str:
    parts = [
        fmt_float(x.real) if x.imag == 0 else f"[{fmt_float(x.real)}, {fmt_float(x.imag)}]"
        for x in np.asarray(z, dtype=complex)
    ]
    return f"{key} = [{', '.join(parts)}]"


def gain_spec_toml(spec: specs.GainSpec | None) -> list[str]:
    """The design keys of an agent as TOML lines (poles as numbers or ``[re, im]``)."""
    if spec is None:
        return []
    out = []
    for key, val in spec.given().items():
        out.append(_fmt_poles(key, val) if "poles" in key else _fmt(key, val))
    return out


def plant_spec_toml(spec: specs.PlantSpec | None) -> list[str]:
    """An agent's ``plant`` table as one TOML line (``plant = {...}``; matrices inline)."""
    if spec is None:
        return []
    parts = []
    for key, val in spec.given().items():
        if isinstance(val, np.ndarray) and val.ndim == 2:
            parts.append(f"{key} = [{', '.join(fmt_vector(r) for r in val)}]")
        elif isinstance(val, np.ndarray):
            parts.append(f"{key} = {fmt_vector(val)}")
        elif key == "seed":
            parts.append(f"{key} = {int(val)}")
        else:
            parts.append(f"{key} = {fmt_float(val)}")
    return [f"plant = {{{', '.join(parts)}}}"]


def _network_lines(sc: Scenario) -> list[str]:
    """The ``[network]`` section of :func:`dump_scenario` (empty without one)."""
    net = sc.network
    if net is None:
        return []
    out = ["", "[network]", f"seed = {net.seed}"]
    out += channels.channel_to_toml(net.defaults)
    if net.trace is not None:
        out.append(fmt_value("trace", str(net.trace)))
    return out


def scenario_toml(sc: Scenario, *, comment: str | None = None) -> str:
    """The TOML text of ``sc`` as it is (validate a hand-built scenario first:
    :func:`predsync.scenario.files.dump_scenario`).

    ``None`` fields (``K``, ``L``, initial states, ``beta``, names) are left out.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> scenario_toml(paper_example()).splitlines()[1]
    'version = 1'
    """
    out: list[str] = []
    out.append("# predsync scenario (TOML, format version 1; docs/scenario-format.md)")
    if comment:
        out.extend(f"# {line}".rstrip() for line in comment.splitlines())
    out.append(f"version = {FORMAT_VERSION}")
    out.append(fmt_value("name", sc.name))
    out.append(f"steps = {sc.steps}")
    if sc.dt is not None:
        out.append(f"dt = {fmt_float(sc.dt)}  # sampling period, seconds")
    out.append("")
    out.append("[exosystem]")
    if sc.exosystem.name is not None:
        out.append(fmt_value("name", sc.exosystem.name))
    if sc.exosystem.S_c is not None:
        out.append("continuous = true  # dv/dt = S v; discretized as expm(S dt)")
        out.append(fmt_matrix("S", sc.exosystem.S_c))
    else:
        out.append(fmt_matrix("S", sc.exosystem.S))
    out.append(fmt_matrix("F", sc.exosystem.F))
    out.append("v0 = " + fmt_vector(sc.exosystem.v0))
    for i, ag in enumerate(sc.agents, 1):
        out.append("")
        out.append(f"[[agents]]  # agent {i}")
        if ag.name is not None:
            out.append(fmt_value("name", ag.name))
        if ag.A_c is not None:
            out.append("continuous = true  # dx/dt = A x + B u; discretized by zero-order hold")
        for key in ("A", "B", "C", "K", "L", "F"):
            M = getattr(ag, key)
            if ag.A_c is not None and key in ("A", "B"):
                M = ag.A_c if key == "A" else ag.B_c
            if M is not None:
                out.append(fmt_matrix(key, M))
        for key in ("x0", "xi0", "xhat0"):
            v = getattr(ag, key)
            if v is not None:
                out.append(f"{key} = " + fmt_vector(v))
        if ag.clock_offset:
            out.append(f"clock_offset = {ag.clock_offset}")
        if getattr(ag, "clock_drift", 0.0):
            out.append(f"clock_drift = {fmt_float(ag.clock_drift)}  # ppm")
        out += gain_spec_toml(ag.gains)
        out += plant_spec_toml(ag.plant)
    for k, e in enumerate(sc.edges):
        out.append("")
        out.append(f"[[edges]]  # edges[{k}]: {e.source} -> {e.target}")
        out.append(f"from = {e.source}")
        out.append(f"to = {e.target}")
        d_s = getattr(e, "delay_s", None)
        if d_s is not None and sc.dt is not None:  # not a whole number of periods: as given
            up = e.delay == int(np.ceil(d_s / sc.dt))
            out.append(f"delay_s = {fmt_float(d_s)}  # {e.delay} steps")
            out.append(f'rounding = "{"ceil" if up else "nearest"}"')
        else:
            out.append(
                f"delay = {e.delay}" + ("" if sc.dt is None else f"  # {e.delay * sc.dt:.6g} s")
            )
        out.append(f"weight = {fmt_float(e.weight)}")
        out += channels.channel_to_toml(e.channel)
    pr = sc.protocol
    out.append("")
    out.append("[protocol]")
    if pr.beta is not None:
        out.append(f"beta = {fmt_float(pr.beta)}")
    out.append(fmt_value("controller", pr.controller))
    out.append(f"q_weight = {fmt_float(pr.q_weight)}")
    out.append(f"r_weight = {fmt_float(pr.r_weight)}")
    out.append(fmt_value("gain_method", pr.gain_method))
    out.append(fmt_value("receive", pr.receive))
    out.append(fmt_value("send", pr.send))
    for key, default in (("clock", "trusted"), ("clock_window", 64), ("horizons", "fixed"),
                         ("adapt_after", 3)):  # fmt: skip
        if getattr(pr, key, default) != default:
            out.append(fmt_value(key, getattr(pr, key)))
    out += _network_lines(sc)
    return "\n".join(out) + "\n"
