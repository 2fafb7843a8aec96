"""The study file: TOML text in, a checked :class:`Study` out (format in ``docs/studies.md``).

Everything a study file says is checked here, completely, before any case is built: the
type and range of every value (:mod:`.parameters`), and what follows from several values
together (the largest delay after ``delay_scale``, ``delay_min <= delay_max`` in every case,
the size of a dense topology, the number of cases). A bad value is one line naming the
file and the field::

    monte.toml: random.params.N.int[1]: expected an integer in 1..100,000, got 1000000000

Examples
--------
>>> st = loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, 0.2, 0.3]\\n')
>>> st.n_cases, st.methods, st.controllers
(3, ('exact', 'delay-free', 'uncompensated', 'propagated'), ('state',))
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from predsync.core.errors import PredsyncError, StudyError
from predsync.core.validation import as_choice, as_float, as_int, check_keys, describe, parse_toml
from predsync.core.vocabulary import CONTROLLERS, METHODS
from predsync.scenario.model import Scenario

from .parameters import (
    BAND_METRICS,
    DISTRIBUTIONS,
    GENERATOR_PARAMETERS,
    MAX_AGENTS,
    MAX_CASES,
    MAX_DELAY,
    MAX_DENSE_AGENTS,
    MAX_DIM,
    MAX_SEED,
    MAX_STEPS,
    PARAMETERS,
    PLOT_KINDS,
    SCENARIO_PARAMETERS,
    STUDY_ENGINES,
    agent_of,
    check_value,
    edge_of,
    parameter,
    scale_delay,
)

__all__ = ["RandomSpec", "Study", "loads_study", "load_study", "plot_spec"]

_TOP_KEYS = ("study", "base", "grid", "random")
_STUDY_KEYS = ("name", "description", "seed", "methods", "controllers", "engine", "steps", "plot")
_BASE_KEYS = ("scenario", "generator", "redesign_gains")
#: keys of a [base.generator] table (random_scenario keyword arguments)
_GENERATOR_KEYS = (
    "N",
    "depth",
    "mean_in_degree",
    "delay_range",
    "q",
    "p",
    "n_range",
    "topology",
    "n_types",
    "steps",
    "controller",
    "beta",
    "weight_range",
    "seed",
)
#: largest study file read (a study file is a few lines; a grid of 100,000 values is ~1 MB)
_MAX_FILE_BYTES = 16 * 2**20
#: random_scenario's defaults, where a derived check needs them
_GENERATOR_DEFAULTS: dict[str, Any] = {
    "N": 8,
    "delay_range": [1, 6],
    "n_range": [1, 4],
    "topology": "layered",
    "steps": 200,
}


@dataclass(frozen=True)
class RandomSpec:
    """Random draws: ``draws`` samples of ``params`` (name -> ``(distribution, args)``)."""

    draws: int
    params: dict[str, tuple[str, tuple]]


@dataclass(frozen=True, eq=False)
class Study:
    """A parsed and checked study file.

    Attributes
    ----------
    name, description : str
    path : Path or None
        The study file (``None`` for :func:`loads_study` without a path).
    base_kind : str
        ``"paper"``, ``"file"`` or ``"generator"``.
    base_scenario : Scenario or None
        The base scenario (``None`` for a generator base).
    base_key : dict
        What identifies the base in case ids (``"paper"``, the file's SHA-256, or the
        generator spec).
    generator : dict or None
        Keyword arguments of :func:`predsync.scenario.generate.random_scenario` (generator base).
    redesign_gains : bool
        Drop the base's given gains ``K``, ``L`` so that they are designed (LQR with
        ``q_weight``, ``r_weight``).
    steps : int or None
        Horizon override (``None``: the scenario's).
    methods : tuple of str
    controllers : tuple of str
        Resolved controllers (the base's ``protocol.controller`` when not given).
    engine : str
        ``"auto"``, ``"reference"`` or ``"batched"``.
    grid : dict
        Parameter name -> list of values, in file order.
    random : RandomSpec or None
    seed : int
        Master seed of the random draws.
    plot : dict
        ``{"kind": "auto" | "line" | "histogram" | "box", "x": name or None}``.
    """

    name: str
    description: str
    path: Path | None
    base_kind: str
    base_scenario: Scenario | None
    base_key: dict
    generator: dict | None
    redesign_gains: bool
    steps: int | None
    methods: tuple[str, ...]
    controllers: tuple[str, ...]
    engine: str
    grid: dict[str, list]
    random: RandomSpec | None
    seed: int
    plot: dict = field(default_factory=dict)

    @property
    def varied(self) -> list[str]:
        """Names of the varied parameters: grid first (file order), then random (sorted)."""
        names = list(self.grid)
        if self.random is not None:
            names += [n for n in sorted(self.random.params) if n not in self.grid]
        return names

    @property
    def n_cases(self) -> int:
        """Number of cases: product of the grid sizes times the number of draws.

        An upper bound: a random draw that repeats an earlier one is dropped when the
        cases are built (:func:`predsync.studies.iter_cases`).
        """
        n = math.prod(len(v) for v in self.grid.values())
        return n * (self.random.draws if self.random is not None else 1)

    def values_of(self, name: str) -> list[tuple[Any, str]]:
        """Every value (or range end) that parameter ``name`` takes, with the field it is in.

        The grid's values, a distribution's bounds or choices; ``[]`` if not varied.
        The derived checks and the resource estimate take their extremes from here.
        """
        if name in self.grid:
            return [(v, f"grid.{name}[{k}]") for k, v in enumerate(self.grid[name])]
        if self.random is not None and name in self.random.params:
            dist, args = self.random.params[name]
            return [(v, f"random.params.{name}.{dist}[{k}]") for k, v in enumerate(args)]
        return []


# --------------------------------------------------------------------------- small checks


def _table(obj: Any, where: str) -> Mapping:
    if not isinstance(obj, dict):
        raise StudyError(f"{where}: expected a table, got {describe(obj)}")
    return obj


def _str(obj: Any, where: str, *, empty: bool = True) -> str:
    if not isinstance(obj, str) or (not empty and not obj):
        what = "a string" if empty else "a non-empty string"
        raise StudyError(f"{where}: expected {what}, got {describe(obj)}")
    return obj


def _names(obj: Any, choices: tuple[str, ...], where: str) -> tuple[str, ...]:
    """A non-empty list of distinct names out of ``choices``."""
    if not isinstance(obj, list) or not obj:
        raise StudyError(f"{where}: expected a non-empty list of {', '.join(choices)}")
    names = tuple(
        as_choice(v, choices, f"{where}[{k}]", error=StudyError) for k, v in enumerate(obj)
    )
    if len(set(names)) != len(names):
        raise StudyError(f"{where}: expected distinct names, got {list(names)}")
    return names


def _check_param_name(name: str, where: str, base_kind: str, base: Scenario | None) -> None:
    edge = edge_of(name)
    if edge is not None:
        if base_kind == "generator":
            raise StudyError(
                f"{where}: per-edge delays need a fixed base scenario, not a generator"
            )
        if base is not None and edge not in base.delays():
            raise StudyError(
                f"{where}: the base scenario has no edge {edge} (edges: {sorted(base.delays())})"
            )
        return
    agent = agent_of(name)
    if agent is not None:
        if base_kind == "generator":
            raise StudyError(
                f"{where}: per-agent clock offsets need a fixed base scenario, not a generator "
                "(clock_offset sets every agent's)"
            )
        if base is not None and not 1 <= agent <= base.N:
            raise StudyError(f"{where}: the base scenario has agents 1..{base.N}, not {agent}")
        return
    if name in GENERATOR_PARAMETERS:
        if base_kind != "generator":
            raise StudyError(f"{where}: a generator parameter needs a [base.generator] base")
        return
    if name not in SCENARIO_PARAMETERS:
        known = ", ".join([*PARAMETERS, "delay_J_I", "clock_offset_I"])
        raise StudyError(f"{where}: unknown parameter (expected one of {known})")


def _parse_distribution(name: str, spec: Any, where: str) -> tuple[str, tuple]:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise StudyError(
            f"{where}: expected a one-key table {{uniform = [lo, hi]}}, {{loguniform = [lo, hi]}}, "
            "{int = [lo, hi]} or {choice = [...]}"
        )
    ((dist, args),) = spec.items()
    w = f"{where}.{dist}"
    if dist not in DISTRIBUTIONS:
        raise StudyError(f"{w}: unknown distribution (expected {', '.join(DISTRIBUTIONS)})")
    if not isinstance(args, list) or not args:
        raise StudyError(f"{w}: expected a non-empty list, got {describe(args)}")
    if len(args) > MAX_CASES:
        raise StudyError(f"{w}: expected at most {MAX_CASES} choices, got {len(args)}")
    kind = parameter(name).kind
    if dist == "choice":
        vals = tuple(check_value(name, v, f"{w}[{k}]") for k, v in enumerate(args))
        if len(set(vals)) != len(vals):
            raise StudyError(f"{w}: expected distinct choices, got {list(vals)}")
        return dist, vals
    if kind == "choice":
        raise StudyError(f"{w}: {name} is a name: use {{choice = [...]}}")
    if dist in ("uniform", "loguniform") and kind == "int":
        raise StudyError(
            f"{w}: {name} is an integer parameter: use {{int = [lo, hi]}} or {{choice = [...]}}"
        )
    if dist == "int" and kind != "int":
        raise StudyError(f"{w}: {name} is a real number: use {{uniform = [lo, hi]}}")
    if len(args) != 2:
        raise StudyError(f"{w}: expected [low, high], got {describe(args)}")
    lo, hi = (check_value(name, v, f"{w}[{k}]") for k, v in enumerate(args))
    assert not isinstance(lo, str) and not isinstance(hi, str)  # names are refused above
    if hi < lo:
        raise StudyError(f"{w}: expected low <= high, got [{lo}, {hi}]")
    if dist == "loguniform" and lo <= 0:
        raise StudyError(f"{w}[0]: expected low > 0 for a log-uniform draw, got {lo}")
    return dist, (lo, hi)


# --------------------------------------------------------------------------- the base


def _range(obj: Any, where: str, conv) -> list:
    if not (isinstance(obj, list) and len(obj) == 2):
        raise StudyError(f"{where}: expected [low, high], got {describe(obj)}")
    lo, hi = (conv(v, f"{where}[{k}]") for k, v in enumerate(obj))
    if hi < lo:
        raise StudyError(f"{where}: expected low <= high, got [{lo}, {hi}]")
    return [lo, hi]


def _generator(table: Mapping) -> dict:
    """The checked ``[base.generator]`` table.

    The values are kept as written (an integer ``mean_in_degree = 2`` stays ``2``): they
    enter the case ids, which must not change for a study that ran before.
    """
    where = "base.generator"
    check_keys(table, _GENERATOR_KEYS, where, error=StudyError)
    gen = dict(table)
    for key, (lo, hi) in {
        "N": (1, MAX_AGENTS),
        "depth": (1, MAX_AGENTS),
        "q": (1, MAX_DIM),
        "p": (1, MAX_DIM),
        "n_types": (1, MAX_AGENTS),
        "steps": (1, MAX_STEPS),
        "seed": (0, MAX_SEED),
    }.items():
        if key in gen:
            gen[key] = as_int(gen[key], f"{where}.{key}", minimum=lo, maximum=hi, error=StudyError)
    if "topology" in gen:
        check_value("topology", gen["topology"], f"{where}.topology")
    if "mean_in_degree" in gen:
        check_value("mean_in_degree", gen["mean_in_degree"], f"{where}.mean_in_degree")
    if "controller" in gen:
        as_choice(gen["controller"], CONTROLLERS, f"{where}.controller", error=StudyError)
    if "beta" in gen:
        gen["beta"] = check_value("beta", gen["beta"], f"{where}.beta")

    def delay(v, w):
        return as_int(v, w, minimum=1, maximum=MAX_DELAY, error=StudyError)

    def dim(v, w):
        return as_int(v, w, minimum=1, maximum=MAX_DIM, error=StudyError)

    def weight(v, w):
        x = as_float(v, w, positive=True, error=StudyError)
        if x > 1e6:
            raise StudyError(f"{w}: expected a number in (0, 1e6], got {describe(v)}")
        return v

    for key, conv in (("delay_range", delay), ("n_range", dim), ("weight_range", weight)):
        if key in gen:
            gen[key] = _range(gen[key], f"{where}.{key}", conv)
    return gen


def _load_base(base: Mapping, base_dir: Path) -> tuple[str, Scenario | None, dict, dict | None]:
    check_keys(base, _BASE_KEYS, "base", error=StudyError)
    has_sc, has_gen = "scenario" in base, "generator" in base
    if has_sc == has_gen:
        raise StudyError("base: expected exactly one of base.scenario or base.generator")
    if has_gen:
        gen = _generator(_table(base["generator"], "base.generator"))
        return "generator", None, {"generator": gen}, gen
    ref = base["scenario"]
    if not isinstance(ref, str) or not ref:
        raise StudyError(
            f'base.scenario: expected "paper" or a path to a scenario file, got {describe(ref)}'
        )
    if ref == "paper":
        from predsync.scenario.builtin import paper_example

        return "paper", paper_example(), {"scenario": "paper"}, None
    path = (base_dir / ref).resolve()
    if not path.is_file():
        raise StudyError(f"base.scenario: no scenario file {path}")
    from predsync.scenario.files import load_scenario

    try:
        sc = load_scenario(path)
    except PredsyncError as exc:
        raise StudyError(f"base.scenario: {exc}") from None
    except RecursionError:
        raise StudyError(f"base.scenario: {path}: nested too deeply") from None
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return "file", sc, {"scenario_sha256": digest}, None


# --------------------------------------------------------------------------- derived checks


def _extreme(study: Study, name: str, default: Any, where: str, pick) -> tuple[Any, str]:
    """``pick`` (``max`` or ``min``) of a parameter's values, or ``(default, where)``."""
    vals = study.values_of(name)
    return pick(vals, key=lambda vw: vw[0]) if vals else (default, where)


def _readable(x: float) -> str:
    """``83,333`` (not ``8.333e+04``), ``833.3``, ``0.5``."""
    return f"{math.floor(x):,}" if x >= 1000 else f"{x:.4g}"


def _check_scaled_delays(study: Study, largest: int) -> None:
    """The largest delay of any case, ``largest`` scaled by the largest ``delay_scale``."""
    scales = study.values_of("delay_scale")
    if not scales:
        return
    s, where = max(scales, key=lambda vw: vw[0])
    if scale_delay(largest, s) > MAX_DELAY:
        raise StudyError(
            f"{where}: delay_scale {s:g} turns the largest delay ({largest}) into "
            f"{scale_delay(largest, s):,} steps; expected delays <= {MAX_DELAY:,} "
            f"(delay_scale <= {_readable(MAX_DELAY / largest)})"
        )


def _field(study: Study, name: str) -> str | None:
    """``grid.NAME`` or ``random.params.NAME`` where ``name`` is varied, else ``None``."""
    if name in study.grid:
        return f"grid.{name}"
    return f"random.params.{name}" if study.values_of(name) else None


def _check_network(study: Study) -> None:
    """The network parameters that go together: both burst probabilities, one way to set
    the design bound, and ``bound_offset >= -jitter`` in every case."""
    gb, bg = (_field(study, n) for n in ("burst_p_good_to_bad", "burst_p_bad_to_good"))
    if (gb is None) != (bg is None):
        need = "burst_p_bad_to_good" if gb else "burst_p_good_to_bad"
        raise StudyError(
            f"{gb or bg}: a Gilbert-Elliott burst needs {need} too (vary it, or fix it with a "
            "grid of one value)"
        )
    off = study.values_of("bound_offset")
    if not off:
        return
    if study.values_of("margin"):
        raise StudyError(
            f"{_field(study, 'bound_offset')}: bound_offset and margin both set the design "
            "bound tau_bar; vary one"
        )
    lo, where = min(off, key=lambda vw: vw[0])
    jit = study.values_of("jitter")
    if jit:
        j, jwhere = min(jit, key=lambda vw: vw[0])
        src = f"jitter = {j} ({jwhere})"
    else:
        from predsync.scenario.channels import edge_channels

        chans = edge_channels(study.base_scenario) if study.base_scenario is not None else ()
        j = min((ch.jitter for ch in chans), default=0)
        src = f"the base's smallest jitter {j}"
    if lo + j < 0:
        raise StudyError(
            f"{where}: bound_offset {lo} makes tau_bar = delay + jitter + bound_offset smaller "
            f"than the delay with {src}; expected bound_offset >= -jitter"
        )


def _check_derived(study: Study) -> None:
    """Checks that involve several values: delays after scaling, ranges, sizes, the network."""
    _check_network(study)
    if study.base_scenario is not None:
        _check_scaled_delays(study, max(study.base_scenario.delays().values(), default=1))
        return
    gen = study.generator or {}
    d = dict(_GENERATOR_DEFAULTS, **gen)
    for lo_name, hi_name, key in (
        ("delay_min", "delay_max", "delay_range"),
        ("n_min", "n_max", "n_range"),
    ):
        lo, lo_where = _extreme(study, lo_name, d[key][0], f"base.generator.{key}[0]", max)
        hi, hi_where = _extreme(study, hi_name, d[key][1], f"base.generator.{key}[1]", min)
        if lo > hi:
            raise StudyError(
                f"{lo_where}: {lo_name} = {lo} exceeds {hi_name} = {hi} ({hi_where}) in some case"
            )
    _check_scaled_delays(study, _extreme(study, "delay_max", d["delay_range"][1], "", max)[0])
    topologies = [v for v, _ in study.values_of("topology")] or [d["topology"]]
    if "dense" in topologies:
        n, where = _extreme(study, "N", d["N"], "base.generator.N", max)
        if n > MAX_DENSE_AGENTS:
            raise StudyError(
                f"{where}: expected N <= {MAX_DENSE_AGENTS} for the 'dense' topology "
                f"(its generation costs N^2/2 draws), got {n}"
            )


# --------------------------------------------------------------------------- the file


def loads_study(text: str, base_dir: str | os.PathLike = ".", path: Path | None = None) -> Study:
    """Parse and check a study from TOML text; relative paths resolve against ``base_dir``.

    Parameters
    ----------
    text : str
        The study file's text (a leading UTF-8 byte-order mark is ignored).
    base_dir : path
        Where a relative ``base.scenario`` path is looked up.
    path : Path, optional
        The study file (its name is the default study name).

    Returns
    -------
    Study

    Raises
    ------
    StudyError
        One line naming the field, e.g. ``grid.beta[2]: expected a number in (0, 1e6],
        got -1.0``.

    Examples
    --------
    >>> loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, -1]\\n')
    Traceback (most recent call last):
    ...
    predsync.core.errors.StudyError: grid.beta[1]: expected a number in (0, 1e6], got -1
    """
    try:
        return _parse(text, Path(base_dir), path)
    except StudyError as exc:
        msg = str(exc)
        if path is None or msg.startswith(f"{path}: "):
            raise
        raise StudyError(f"{path}: {msg}") from None


def _parse(text: str, base_dir: Path, path: Path | None) -> Study:
    where0 = str(path) if path is not None else "study"
    doc = parse_toml(text, where0, error=StudyError)  # a BOM, nesting, one-line errors
    check_keys(doc, _TOP_KEYS, where0, error=StudyError)
    meta = _table(doc.get("study", {}), "study")
    check_keys(meta, _STUDY_KEYS, "study", error=StudyError)
    if "base" not in doc:
        raise StudyError("base: missing table (expected base.scenario or base.generator)")
    base = _table(doc["base"], "base")
    base_kind, base_sc, base_key, gen = _load_base(base, base_dir)
    redesign = base.get("redesign_gains", False)
    if not isinstance(redesign, bool):
        raise StudyError(f"base.redesign_gains: expected true or false, got {describe(redesign)}")

    name = _str(
        meta.get("name", path.stem if path is not None else "study"), "study.name", empty=False
    )
    description = _str(meta.get("description", ""), "study.description")
    seed = as_int(meta.get("seed", 0), "study.seed", minimum=0, maximum=MAX_SEED, error=StudyError)
    methods = _names(meta.get("methods", list(METHODS)), METHODS, "study.methods")
    default_ctrl = (
        base_sc.protocol.controller
        if base_sc is not None
        else (gen or {}).get("controller", "state")
    )
    controllers = _names(meta.get("controllers", [default_ctrl]), CONTROLLERS, "study.controllers")
    engine = as_choice(meta.get("engine", "auto"), STUDY_ENGINES, "study.engine", error=StudyError)
    steps = meta.get("steps")
    if steps is not None:
        steps = int(check_value("steps", steps, "study.steps"))  # an "int" parameter
    plot = dict(_table(meta.get("plot", {}), "study.plot"))
    check_keys(plot, ("kind", "x", "y", "panels", "lines"), "study.plot", error=StudyError)
    plot["kind"] = as_choice(
        plot.get("kind", "auto"), PLOT_KINDS, "study.plot.kind", error=StudyError
    )
    if "y" in plot:
        plot["y"] = list(_names(plot["y"], BAND_METRICS, "study.plot.y"))

    grid: dict[str, list] = {}
    for pname, values in _table(doc.get("grid", {}), "grid").items():
        where = f"grid.{pname}"
        _check_param_name(pname, where, base_kind, base_sc)
        if not isinstance(values, list):
            values = [values]
        if not values:
            raise StudyError(f"{where}: expected a non-empty list of values")
        if len(values) > MAX_CASES:
            raise StudyError(f"{where}: expected at most {MAX_CASES} values, got {len(values)}")
        vals = [check_value(pname, v, f"{where}[{k}]") for k, v in enumerate(values)]
        if len(set(vals)) != len(vals):
            raise StudyError(f"{where}: expected distinct values, got duplicates in {vals}")
        grid[pname] = vals

    random = None
    if "random" in doc:
        rnd = _table(doc["random"], "random")
        check_keys(rnd, ("draws", "params"), "random", error=StudyError)
        if "draws" not in rnd:
            raise StudyError("random.draws: required key is missing")
        draws = as_int(rnd["draws"], "random.draws", minimum=1, maximum=MAX_CASES, error=StudyError)
        params = {}
        for pname, spec in _table(rnd.get("params", {}), "random.params").items():
            where = f"random.params.{pname}"
            _check_param_name(pname, where, base_kind, base_sc)
            if pname in grid:
                raise StudyError(f"{where}: already varied in [grid]")
            params[pname] = _parse_distribution(pname, spec, where)
        random = RandomSpec(draws=draws, params=params)

    lqr = [n for n in ("q_weight", "r_weight") if n in grid or (random and n in random.params)]
    if lqr and base_sc is not None and not redesign:
        if any(ag.K is not None or ag.L is not None for ag in base_sc.agents):
            raise StudyError(
                f"{'grid' if lqr[0] in grid else 'random.params'}.{lqr[0]}: the base scenario "
                "has given gains K or L, which LQR weights do not change; "
                "set base.redesign_gains = true"
            )
    plot_x = plot.get("x")
    if plot_x is not None and plot_x not in grid and not (random and plot_x in random.params):
        raise StudyError(f"study.plot.x: expected a varied parameter, got {describe(plot_x)}")
    if plot["kind"] == "band":
        if plot_x not in grid or parameter(plot_x).kind == "choice":
            raise StudyError(
                "study.plot.x: a band figure needs a numeric [grid] parameter as x, got "
                f"{describe(plot_x)}"
            )
    panels = plot.get("panels")
    if panels is not None and (panels not in grid or panels == plot_x):
        raise StudyError(
            f"study.plot.panels: expected a [grid] parameter other than x, got {describe(panels)}"
        )
    lines = plot.get("lines")
    if lines is not None and (lines not in grid or lines in (plot_x, panels)):
        raise StudyError(
            "study.plot.lines: expected a [grid] parameter other than x and panels, got "
            f"{describe(lines)}"
        )
    if ("y" in plot or panels is not None or lines is not None) and plot["kind"] != "band":
        raise StudyError('study.plot: y, panels and lines are keys of kind = "band"')
    study = Study(
        name=name,
        description=description,
        path=path,
        base_kind=base_kind,
        base_scenario=base_sc,
        base_key={**base_key, "redesign_gains": redesign},
        generator=gen,
        redesign_gains=redesign,
        steps=steps,
        methods=methods,
        controllers=controllers,
        engine=engine,
        grid=grid,
        random=random,
        seed=seed,
        plot=plot,
    )
    if study.n_cases > MAX_CASES:
        sizes = " x ".join(
            [*(f"{len(v)} ({n})" for n, v in grid.items())]
            + ([f"{random.draws} draws"] if random else [])
        )
        raise StudyError(
            f"{'random.draws' if random else 'grid'}: expected at most {MAX_CASES:,} cases, "
            f"got {sizes} = {study.n_cases:,}; split the study (e.g. by seed)"
        )
    if plot["kind"] == "line":
        if plot_spec(study)[1] is None:
            raise StudyError(
                'study.plot.kind: "line" needs a numeric varied parameter as its x '
                "(study.plot.x), got none"
            )
    _check_derived(study)
    return study


def load_study(path: str | os.PathLike) -> Study:
    """Load a study file (TOML); its relative paths resolve against its directory.

    Raises
    ------
    StudyError
        If the file is missing or malformed: one line, ``"<file>: <field>: expected ..."``.

    Examples
    --------
    >>> load_study("no/such/study.toml")
    Traceback (most recent call last):
    ...
    predsync.core.errors.StudyError: no/such/study.toml: no such study file
    """
    p = Path(path)
    if not p.exists():
        raise StudyError(f"{p}: no such study file")
    if not p.is_file():
        raise StudyError(f"{p}: expected a study file, got a directory or device")
    if p.stat().st_size > _MAX_FILE_BYTES:
        raise StudyError(
            f"{p}: expected a study file of at most 16 MB, got {p.stat().st_size:,} bytes"
        )
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(f"{p}: expected UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise StudyError(f"{p}: cannot read ({exc.strerror})") from None
    return loads_study(text, base_dir=p.parent, path=p)


def plot_spec(study: Study) -> tuple[str, str | None]:
    """The kind of the summary figure and its x parameter (``study.plot``, resolved)."""
    kind, x = study.plot.get("kind", "auto"), study.plot.get("x")
    numeric = [
        n
        for n in study.varied
        if n != "topology"
        and not (study.random and study.random.params.get(n, ("",))[0] == "choice")
    ]
    if x is None and numeric:
        x = numeric[0]
    if kind == "auto":
        if study.random is not None:
            kind = "histogram"
        elif len(study.grid) == 1 and x is not None:
            kind = "line"
        else:
            kind = "box"
    return kind, x
