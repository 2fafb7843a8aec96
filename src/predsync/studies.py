"""Studies: sweeps and Monte Carlo runs of many scenarios on Dask (dask.distributed).

A *study* is a base scenario plus what varies. Its TOML file (format in
``docs/studies.md``) names

* the base: ``"paper"`` (Section 6.1), a scenario file (path relative to the study
  file) or a generator spec (keyword arguments of
  :func:`predsync.generate.random_scenario`);
* a grid (``[grid]``: every combination of the listed values) and/or random draws
  (``[random]``: ``draws`` samples of the listed distributions, reproducible by seed);
* the methods and controllers to compare on every case.

Each case (one parameter set) runs as one Dask task that simulates every
``method x controller`` on the same scenario and returns one row for each. The
client writes each finished case atomically to ``DIR/parts/<case_id>.json`` (so a
crash loses nothing), and consolidates the parts of the study's cases into
``DIR/results.parquet`` and ``DIR/results.csv`` with ``DIR/summary.png`` and
``DIR/index.html``. A case id is a hash of the case's inputs (base, horizon, varied
parameters), so ``--resume`` skips finished cases and no case is counted twice;
tasks are pure with ``retries=2``, and a worker killed mid-sweep only makes the
scheduler run its case elsewhere.

Delay scaling (parameter ``delay_scale = s``) maps every delay ``tau`` to
``max(1, floor(s * tau + 1/2))``: round half up, never below one step (delays
are integers ``>= 1``, docs/theory.md#conventions). Per-edge delays (``delay_J_I``) are
applied after the scaling and replace the delay of the edge ``(J, I)``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from predsync.errors import PredsyncError
from predsync.fileio import atomic_path, write_atomic
from predsync.generate import random_initial_states
from predsync.model import Edge, Scenario
from predsync.vocabulary import CONTROLLERS, ENGINES, METHODS

__all__ = [
    "PARAMETERS",
    "Study",
    "Case",
    "CaseTask",
    "StudyResult",
    "load_study",
    "loads_study",
    "expand_cases",
    "draw_params",
    "case_id",
    "resolve_engine",
    "write_part",
    "write_summary_figure",
    "write_index",
    "scale_delay",
    "build_case_scenario",
    "run_case",
    "case_tasks",
    "run_study",
    "consolidate",
    "summarize",
    "headline_lines",
]

#: engines a study may ask for; ``"auto"``: batched when it exists and agrees with reference
STUDY_ENGINES = ("auto", *ENGINES)

#: parameters that apply to every base: name -> (kind, description)
SCENARIO_PARAMETERS: dict[str, tuple[str, str]] = {
    "delay_scale": ("pos_float", "all delays multiplied by this factor, rounded half up, >= 1"),
    "beta": ("pos_float", "coupling gain beta (protocol.beta)"),
    "q_weight": ("pos_float", "LQR state weight Q = q_weight I (protocol.q_weight)"),
    "r_weight": ("pos_float", "LQR input weight R = r_weight I (protocol.r_weight)"),
    "x0_std": ("nonneg_float", "agent initial states x0 ~ N(0, x0_std^2 I), seeded by ic_seed"),
    "ic_seed": ("int", "seed of the random initial states (with x0_std, default 1)"),
    "v0_scale": ("float", "exosystem initial state v0 multiplied by this factor"),
    "steps": ("pos_int", "horizon K (states at k = 0..K)"),
}
#: parameters of a generator base (keyword arguments of random_scenario)
GENERATOR_PARAMETERS: dict[str, tuple[str, str]] = {
    "N": ("pos_int", "number of agents"),
    "depth": ("pos_int", "number of layers (layered topology)"),
    "mean_in_degree": ("ge1_float", "mean number of in-edges of an agent"),
    "delay_min": ("pos_int", "smallest random delay"),
    "delay_max": ("pos_int", "largest random delay"),
    "n_min": ("pos_int", "smallest agent state dimension"),
    "n_max": ("pos_int", "largest agent state dimension"),
    "q": ("pos_int", "exosystem dimension"),
    "p": ("pos_int", "regulated output dimension"),
    "topology": ("topology", "'layered', 'chain' or 'dense'"),
    "seed": ("int", "generator seed"),
    "n_types": ("pos_int", "number of distinct agent models"),
}
#: every parameter name a study may vary (plus ``delay_J_I`` for the edge (J, I))
PARAMETERS = {**SCENARIO_PARAMETERS, **GENERATOR_PARAMETERS}
#: parameters a user tunes (a study over one of them reports its best value)
_DESIGN_PARAMETERS = ("beta", "q_weight", "r_weight")
_EDGE_PARAM = re.compile(r"^delay_(\d+)_(\d+)$")
_TOPOLOGIES = ("layered", "chain", "dense")
_DISTRIBUTIONS = ("uniform", "loguniform", "int", "choice")
#: keys of a [base.generator] table (random_scenario keyword arguments)
_GENERATOR_KEYS = {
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
}
#: version of the case-id hash; bump when the meaning of a parameter changes
_CASE_ID_VERSION = 1
_METRICS = ("ise", "final_abs_e", "peak_abs_e", "settling_step", "observer_error_final")


# --------------------------------------------------------------------------- parsing


@dataclass(frozen=True)
class RandomSpec:
    """Random draws: ``draws`` samples of ``params`` (name -> ``(distribution, args)``)."""

    draws: int
    params: dict[str, tuple[str, tuple]]


@dataclass(frozen=True, eq=False)
class Study:
    """A parsed study file.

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
        Keyword arguments of :func:`predsync.generate.random_scenario` (generator base).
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
        """Number of cases: product of the grid sizes times the number of draws."""
        n = math.prod(len(v) for v in self.grid.values())
        return n * (self.random.draws if self.random is not None else 1)


@dataclass(frozen=True)
class Case:
    """One parameter set of a study: its position, id and varied parameters."""

    index: int
    case_id: str
    params: dict[str, Any]


def _err(where: str, msg: str) -> PredsyncError:
    return PredsyncError(f"{where}: {msg}")


def _check_table(obj, where: str) -> dict:
    if not isinstance(obj, dict):
        raise _err(where, f"expected a table, got {type(obj).__name__}")
    return obj


def _check_keys(table: dict, allowed: Sequence[str], where: str) -> None:
    for key in table:
        if key not in allowed:
            raise _err(
                f"{where}.{key}" if where else key,
                f"unknown field (expected one of {', '.join(sorted(allowed))})",
            )


def _check_value(name: str, value, where: str):
    """Validate one parameter value; returns it normalised (int or float or str)."""
    kind = "pos_int" if _EDGE_PARAM.match(name) else PARAMETERS[name][0]
    if kind == "topology":
        if value not in _TOPOLOGIES:
            raise _err(where, f"expected one of {', '.join(map(repr, _TOPOLOGIES))}, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _err(where, f"expected a number, got {value!r}")
    if kind in ("int", "pos_int"):
        if isinstance(value, float):
            if not value.is_integer():
                raise _err(where, f"expected an integer, got {value!r}")
            value = int(value)
        if kind == "pos_int" and value < 1:
            raise _err(where, f"expected an integer >= 1, got {value}")
        return int(value)
    value = float(value)
    if not math.isfinite(value):
        raise _err(where, f"expected a finite number, got {value}")
    if kind == "pos_float" and value <= 0:
        raise _err(where, f"expected a number > 0, got {value}")
    if kind == "nonneg_float" and value < 0:
        raise _err(where, f"expected a number >= 0, got {value}")
    if kind == "ge1_float" and value < 1:
        raise _err(where, f"expected a number >= 1, got {value}")
    return value


def _check_param_name(name: str, where: str, base_kind: str, base: Scenario | None) -> None:
    m = _EDGE_PARAM.match(name)
    if m:
        if base_kind == "generator":
            raise _err(where, "per-edge delays need a fixed base scenario, not a generator")
        edge = (int(m.group(1)), int(m.group(2)))
        if base is not None and edge not in base.delays():
            raise _err(
                where, f"the base scenario has no edge {edge} (edges: {sorted(base.delays())})"
            )
        return
    if name in GENERATOR_PARAMETERS:
        if base_kind != "generator":
            raise _err(where, "a generator parameter needs a [base.generator] base")
        return
    if name not in SCENARIO_PARAMETERS:
        known = ", ".join([*PARAMETERS, "delay_J_I"])
        raise _err(where, f"unknown parameter (expected one of {known})")


def _parse_distribution(name: str, spec, where: str) -> tuple[str, tuple]:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise _err(
            where,
            "expected a one-key table {uniform = [lo, hi]}, {loguniform = [lo, hi]}, "
            "{int = [lo, hi]} or {choice = [...]}",
        )
    ((dist, args),) = spec.items()
    if dist not in _DISTRIBUTIONS:
        raise _err(
            f"{where}.{dist}", f"unknown distribution (expected {', '.join(_DISTRIBUTIONS)})"
        )
    w = f"{where}.{dist}"
    if not isinstance(args, list) or not args:
        raise _err(w, f"expected a non-empty list, got {args!r}")
    if dist == "choice":
        return dist, tuple(_check_value(name, v, f"{w}[{k}]") for k, v in enumerate(args))
    if len(args) != 2:
        raise _err(w, f"expected [low, high], got {args!r}")
    lo, hi = (_check_value(name, v, f"{w}[{k}]") for k, v in enumerate(args))
    if isinstance(lo, str) or hi < lo:
        raise _err(w, f"expected low <= high, got {args!r}")
    if dist == "int":
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in args):
            raise _err(w, f"expected integer bounds, got {args!r}")
    if dist == "loguniform" and lo <= 0:
        raise _err(w, f"expected low > 0, got {lo}")
    kind = "pos_int" if _EDGE_PARAM.match(name) else PARAMETERS[name][0]
    if dist in ("uniform", "loguniform") and kind in ("int", "pos_int"):
        raise _err(
            w, f"{name} is an integer parameter: use {{int = [lo, hi]}} or {{choice = [...]}}"
        )
    return dist, (lo, hi)


def _load_base(base: dict, base_dir: Path) -> tuple[str, Scenario | None, dict, dict | None]:
    _check_keys(base, ("scenario", "generator", "redesign_gains"), "base")
    has_sc, has_gen = "scenario" in base, "generator" in base
    if has_sc == has_gen:
        raise _err("base", "expected exactly one of base.scenario or base.generator")
    if has_gen:
        gen = dict(_check_table(base["generator"], "base.generator"))
        _check_keys(gen, sorted(_GENERATOR_KEYS), "base.generator")
        for key in ("N", "depth", "q", "p", "n_types", "steps"):
            if key in gen:
                gen[key] = _check_value("N", gen[key], f"base.generator.{key}")
        if "topology" in gen:
            _check_value("topology", gen["topology"], "base.generator.topology")
        if "mean_in_degree" in gen:
            _check_value("mean_in_degree", gen["mean_in_degree"], "base.generator.mean_in_degree")
        for key in ("delay_range", "n_range", "weight_range"):
            if key in gen:
                rng = gen[key]
                if not (isinstance(rng, list) and len(rng) == 2):
                    raise _err(f"base.generator.{key}", f"expected [low, high], got {rng!r}")
                kind = "weight" if key == "weight_range" else "N"
                if kind == "N":
                    rng = [
                        _check_value("N", v, f"base.generator.{key}[{k}]")
                        for k, v in enumerate(rng)
                    ]
                if rng[1] < rng[0]:
                    raise _err(f"base.generator.{key}", f"expected low <= high, got {rng!r}")
                gen[key] = list(rng)
        if "controller" in gen and gen["controller"] not in CONTROLLERS:
            raise _err(
                "base.generator.controller",
                f"expected 'state' or 'output', got {gen['controller']!r}",
            )
        if "beta" in gen:
            gen["beta"] = _check_value("beta", gen["beta"], "base.generator.beta")
        if "seed" in gen:
            gen["seed"] = _check_value("seed", gen["seed"], "base.generator.seed")
        return "generator", None, {"generator": gen}, gen
    ref = base["scenario"]
    if not isinstance(ref, str) or not ref:
        raise _err("base.scenario", f'expected "paper" or a path to a scenario file, got {ref!r}')
    if ref == "paper":
        from predsync.scenarios import paper_example

        return "paper", paper_example(), {"scenario": "paper"}, None
    path = (base_dir / ref).resolve()
    if not path.is_file():
        raise _err("base.scenario", f"no scenario file {path}")
    try:
        from predsync.scenario_io import load_scenario
    except ModuleNotFoundError:  # pragma: no cover - scenario_io not installed yet
        raise _err("base.scenario", "loading scenario files needs predsync.scenario_io") from None
    try:
        sc = load_scenario(path)
    except PredsyncError as exc:
        raise _err("base.scenario", f"{path.name}: {exc}") from None
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return "file", sc, {"scenario_sha256": digest}, None


def loads_study(text: str, base_dir: str | os.PathLike = ".", path: Path | None = None) -> Study:
    """Parse a study from TOML text; relative paths resolve against ``base_dir``.

    Raises
    ------
    PredsyncError
        One line naming the field, e.g. ``grid.beta[2]: expected a number > 0, got -1.0``.

    Examples
    --------
    >>> st = loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, 0.2, 0.3]\\n')
    >>> st.n_cases, st.methods, st.controllers
    (3, ('exact', 'delay-free', 'uncompensated', 'propagated'), ('state',))
    """
    where0 = path.name if path is not None else "study"
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err(where0, f"invalid TOML ({exc})") from None
    _check_keys(doc, ("study", "base", "grid", "random"), "")
    meta = dict(_check_table(doc.get("study", {}), "study"))
    _check_keys(
        meta,
        ("name", "description", "seed", "methods", "controllers", "engine", "steps", "plot"),
        "study",
    )
    if "base" not in doc:
        raise _err("base", "missing table (expected base.scenario or base.generator)")
    base = _check_table(doc["base"], "base")
    base_kind, base_sc, base_key, gen = _load_base(base, Path(base_dir))
    redesign = base.get("redesign_gains", False)
    if not isinstance(redesign, bool):
        raise _err("base.redesign_gains", f"expected true or false, got {redesign!r}")

    name = meta.get("name", path.stem if path is not None else "study")
    if not isinstance(name, str) or not name:
        raise _err("study.name", f"expected a non-empty string, got {name!r}")
    description = meta.get("description", "")
    if not isinstance(description, str):
        raise _err("study.description", f"expected a string, got {description!r}")
    seed = meta.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err("study.seed", f"expected an integer >= 0, got {seed!r}")
    methods = meta.get("methods", list(METHODS))
    if not isinstance(methods, list) or not methods:
        raise _err("study.methods", f"expected a non-empty list of {', '.join(METHODS)}")
    for k, m in enumerate(methods):
        if m not in METHODS:
            raise _err(f"study.methods[{k}]", f"expected one of {', '.join(METHODS)}, got {m!r}")
    if len(set(methods)) != len(methods):
        raise _err("study.methods", "duplicate method")
    default_ctrl = (
        base_sc.protocol.controller
        if base_sc is not None
        else (gen or {}).get("controller", "state")
    )
    controllers = meta.get("controllers", [default_ctrl])
    if not isinstance(controllers, list) or not controllers:
        raise _err("study.controllers", "expected a non-empty list of 'state', 'output'")
    for k, c in enumerate(controllers):
        if c not in CONTROLLERS:
            raise _err(f"study.controllers[{k}]", f"expected 'state' or 'output', got {c!r}")
    if len(set(controllers)) != len(controllers):
        raise _err("study.controllers", "duplicate controller")
    engine = meta.get("engine", "auto")
    if engine not in STUDY_ENGINES:
        raise _err("study.engine", f"expected one of {', '.join(STUDY_ENGINES)}, got {engine!r}")
    steps = meta.get("steps")
    if steps is not None:
        steps = _check_value("steps", steps, "study.steps")
    plot = dict(_check_table(meta.get("plot", {}), "study.plot"))
    _check_keys(plot, ("kind", "x"), "study.plot")
    plot.setdefault("kind", "auto")
    if plot["kind"] not in ("auto", "line", "histogram", "box"):
        raise _err(
            "study.plot.kind", f"expected auto, line, histogram or box, got {plot['kind']!r}"
        )

    grid: dict[str, list] = {}
    for pname, values in _check_table(doc.get("grid", {}), "grid").items():
        where = f"grid.{pname}"
        _check_param_name(pname, where, base_kind, base_sc)
        if not isinstance(values, list):
            values = [values]
        if not values:
            raise _err(where, "expected a non-empty list of values")
        vals = [_check_value(pname, v, f"{where}[{k}]") for k, v in enumerate(values)]
        if len(set(vals)) != len(vals):
            raise _err(where, f"duplicate values in {vals}")
        grid[pname] = vals

    random = None
    if "random" in doc:
        rnd = _check_table(doc["random"], "random")
        _check_keys(rnd, ("draws", "params"), "random")
        draws = rnd.get("draws")
        if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
            raise _err("random.draws", f"expected an integer >= 1, got {draws!r}")
        params = {}
        for pname, spec in _check_table(rnd.get("params", {}), "random.params").items():
            where = f"random.params.{pname}"
            _check_param_name(pname, where, base_kind, base_sc)
            if pname in grid:
                raise _err(where, "already varied in [grid]")
            params[pname] = _parse_distribution(pname, spec, where)
        random = RandomSpec(draws=draws, params=params)

    if (
        (
            "q_weight" in grid
            or "r_weight" in grid
            or (random and {"q_weight", "r_weight"} & set(random.params))
        )
        and base_sc is not None
        and not redesign
    ):
        if any(ag.K is not None or ag.L is not None for ag in base_sc.agents):
            raise _err(
                "grid.q_weight" if "q_weight" in grid else "grid.r_weight",
                "the base scenario has given gains K or L, which LQR weights do not change; "
                "set base.redesign_gains = true",
            )
    plot_x = plot.get("x")
    if plot_x is not None and plot_x not in grid and not (random and plot_x in random.params):
        raise _err("study.plot.x", f"expected a varied parameter, got {plot_x!r}")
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
        methods=tuple(methods),
        controllers=tuple(controllers),
        engine=engine,
        grid=grid,
        random=random,
        seed=seed,
        plot=plot,
    )
    if study.n_cases > 10_000_000:
        raise _err("grid", f"expected at most 10,000,000 cases, got {study.n_cases}")
    return study


def load_study(path: str | os.PathLike) -> Study:
    """Load a study file (TOML); its relative paths resolve against its directory.

    Raises
    ------
    PredsyncError
        If the file is missing or malformed; the message names the field.
    """
    p = Path(path)
    if not p.is_file():
        raise PredsyncError(f"STUDY: no such study file {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PredsyncError(f"STUDY: cannot read {p} ({exc})") from None
    return loads_study(text, base_dir=p.parent, path=p)


# --------------------------------------------------------------------------- cases


def _draw(rng: np.random.Generator, dist: str, args: tuple):
    if dist == "uniform":
        return float(rng.uniform(args[0], args[1]))
    if dist == "loguniform":
        return float(np.exp(rng.uniform(np.log(args[0]), np.log(args[1]))))
    if dist == "int":
        return int(rng.integers(args[0], args[1] + 1))
    return args[int(rng.integers(len(args)))]


def draw_params(study: Study, k: int) -> dict[str, Any]:
    """The random parameters of draw ``k``: from ``default_rng([seed, k])``, names sorted.

    Draw ``k`` does not depend on the number of draws, so ``--limit`` and longer
    studies reuse the same first draws.
    """
    if study.random is None:
        return {}
    rng = np.random.default_rng([study.seed, k])
    return {n: _draw(rng, *study.random.params[n]) for n in sorted(study.random.params)}


def case_id(study: Study, params: dict[str, Any]) -> str:
    """Deterministic id of a case: SHA-256 of its base, horizon and parameters (16 hex digits)."""
    payload = {
        "v": _CASE_ID_VERSION,
        "base": study.base_key,
        "steps": study.steps,
        "params": {k: params[k] for k in sorted(params)},
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand_cases(study: Study, limit: int | None = None) -> list[Case]:
    """All cases of a study: the grid's product (file order, last key fastest) times the draws.

    Random draws are the same for every grid point (common random numbers). A
    case that repeats an earlier one (same id, e.g. a repeated random integer) is
    dropped, so no case appears twice.

    Examples
    --------
    >>> st = loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, 0.2]\\n'
    ...                  'delay_scale = [1, 2, 3]\\n')
    >>> cases = expand_cases(st)
    >>> len(cases), cases[1].params
    (6, {'beta': 0.1, 'delay_scale': 2.0})
    """
    names = list(study.grid)
    draws = study.random.draws if study.random is not None else 1
    random_params = [draw_params(study, k) for k in range(draws)] if study.random else [{}]
    cases: list[Case] = []
    seen: set[str] = set()
    for combo in itertools.product(*(study.grid[n] for n in names)):
        for rp in random_params:
            params = {**dict(zip(names, combo, strict=True)), **rp}
            cid = case_id(study, params)
            if cid in seen:
                continue
            seen.add(cid)
            cases.append(Case(index=len(cases), case_id=cid, params=params))
            if limit is not None and len(cases) >= limit:
                return cases
    return cases


def scale_delay(tau: int, scale: float) -> int:
    """``max(1, floor(scale * tau + 1/2))``: delay scaling, round half up, at least one step.

    Examples
    --------
    >>> [scale_delay(t, 0.5) for t in (1, 3, 4, 5, 11)]
    [1, 2, 2, 3, 6]
    >>> scale_delay(12, 2.75), scale_delay(3, 0.1)
    (33, 1)
    """
    return max(1, int(math.floor(scale * tau + 0.5)))


def build_case_scenario(
    params: dict[str, Any],
    base: Scenario | None = None,
    generator: dict | None = None,
    steps: int | None = None,
    redesign_gains: bool = False,
) -> Scenario:
    """The scenario of one case: the base (or a generated one) with the parameters applied.

    Order: generate (generator parameters override ``generator``), then the
    horizon, delay scaling, per-edge delays, protocol fields (``beta``, LQR
    weights), gains dropped (``redesign_gains``), initial conditions.

    Examples
    --------
    >>> from predsync.scenarios import paper_example
    >>> sc = build_case_scenario({"delay_scale": 0.5, "delay_1_3": 7, "beta": 0.3}, paper_example())
    >>> sc.delays()[(1, 3)], sc.delays()[(3, 4)], sc.protocol.beta
    (7, 6, 0.3)
    """
    if generator is not None:
        from predsync.generate import random_scenario

        kw = dict(generator)
        for key in ("delay_range", "n_range", "weight_range"):
            if key in kw:
                kw[key] = tuple(kw[key])
        for name in GENERATOR_PARAMETERS:
            if name in params and name not in ("delay_min", "delay_max", "n_min", "n_max"):
                kw[name] = params[name]
        if "delay_min" in params or "delay_max" in params:
            lo, hi = kw.get("delay_range", (1, 6))
            kw["delay_range"] = (params.get("delay_min", lo), params.get("delay_max", hi))
        if "n_min" in params or "n_max" in params:
            lo, hi = kw.get("n_range", (1, 4))
            kw["n_range"] = (params.get("n_min", lo), params.get("n_max", hi))
        if "depth" in kw and "N" in kw:
            kw["depth"] = min(int(kw["depth"]), int(kw["N"]))
        sc = random_scenario(**kw)
    elif base is not None:
        sc = base
    else:
        raise PredsyncError("base: expected a base scenario or a generator")
    if "steps" in params:
        sc = sc.with_steps(params["steps"])
    elif steps is not None:
        sc = sc.with_steps(steps)
    edge_delays = {
        (int(m.group(1)), int(m.group(2))): int(v)
        for k, v in params.items()
        if (m := _EDGE_PARAM.match(k))
    }
    if "delay_scale" in params or edge_delays:
        s = float(params.get("delay_scale", 1.0))
        edges = []
        for e in sc.edges:
            tau = scale_delay(e.delay, s) if "delay_scale" in params else e.delay
            tau = edge_delays.get((e.source, e.target), tau)
            edges.append(Edge(e.source, e.target, tau, e.weight))
        sc = sc.with_edges(edges)
    proto = {k: float(params[k]) for k in ("beta", "q_weight", "r_weight") if k in params}
    if proto:
        sc = sc.with_protocol(**proto)
    agents = sc.agents
    if redesign_gains:
        agents = tuple(replace(ag, K=None, L=None) for ag in agents)
    if agents is not sc.agents:
        sc = replace(sc, agents=agents)
    if "x0_std" in params or "ic_seed" in params:
        seed = np.random.default_rng(int(params.get("ic_seed", 1)))
        sc = random_initial_states(sc, seed, x_std=float(params.get("x0_std", 1.0)))
    if "v0_scale" in params:
        exo = sc.exosystem
        sc = replace(sc, exosystem=replace(exo, v0=float(params["v0_scale"]) * np.asarray(exo.v0)))
    return sc


# --------------------------------------------------------------------------- one case


@dataclass(frozen=True, eq=False)
class CaseTask:
    """Everything a worker needs to run one case (pickled into the Dask task)."""

    case_id: str
    index: int
    params: dict[str, Any]
    methods: tuple[str, ...]
    controllers: tuple[str, ...]
    engine: str
    base: Scenario | None = None
    generator: dict | None = None
    steps: int | None = None
    redesign_gains: bool = False


def _finite_or_none(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def run_case(task: CaseTask) -> list[dict[str, Any]]:
    """Run one case: every method x controller on the case's scenario; one row each.

    A case whose inputs are rejected (:class:`PredsyncError`, e.g. a ``beta``
    outside the admissible range) gives rows with the message in ``error`` and
    empty metrics: the answer for that case, not a failure to retry.
    ``runtime_s`` is the wall time of the simulation (the only non-deterministic
    column).
    """
    common = {"case_id": task.case_id, "case": task.index, **task.params}
    rows: list[dict[str, Any]] = []

    def error_rows(msg: str, n_agents=None, T_max=None) -> list[dict[str, Any]]:
        return [
            {
                **common,
                "method": m,
                "controller": c,
                "engine": task.engine,
                "n_agents": n_agents,
                "steps": None,
                **dict.fromkeys(_METRICS),
                "max_exact_from": None,
                "T_max": T_max,
                "runtime_s": None,
                "error": msg,
            }
            for c in task.controllers
            for m in task.methods
        ]

    try:
        sc = build_case_scenario(
            task.params, task.base, task.generator, task.steps, task.redesign_gains
        )
    except PredsyncError as exc:
        return error_rows(str(exc))
    from predsync.analysis import analyze_network

    try:
        T_max = int(analyze_network(sc.delays(), sc.q, sc.N).T_max)
    except PredsyncError as exc:
        return error_rows(str(exc), sc.N)
    from predsync.design import design
    from predsync.simulate import simulate

    try:
        des = design(sc)
    except PredsyncError as exc:
        return error_rows(str(exc), sc.N, T_max)
    for c in task.controllers:
        for m in task.methods:
            t0 = time.perf_counter()
            try:
                res = simulate(
                    sc,
                    method=m,
                    controller=c,
                    engine=task.engine,
                    design=des,
                    record_predictions=(m == "exact"),
                )
                met = res.metrics()
                exact_from = res.exactness() if m == "exact" else {}
            except PredsyncError as exc:
                rows.extend(
                    r
                    for r in error_rows(str(exc), sc.N, T_max)
                    if r["method"] == m and r["controller"] == c
                )
                continue
            rt = time.perf_counter() - t0
            if m == "exact" and exact_from:
                vals = list(exact_from.values())
                mx = None if any(v is None for v in vals) else int(max(vals))
            else:
                mx = None
            settle = met.get("settling_step")
            rows.append(
                {
                    **common,
                    "method": m,
                    "controller": c,
                    "engine": task.engine,
                    "n_agents": sc.N,
                    "steps": int(sc.steps),
                    "ise": _finite_or_none(met["ise"]),
                    "final_abs_e": _finite_or_none(met["final_abs_e"]),
                    "peak_abs_e": _finite_or_none(met["peak_abs_e"]),
                    "settling_step": None if settle is None else int(settle),
                    "observer_error_final": _finite_or_none(met["observer_error_final"]),
                    "max_exact_from": mx,
                    "T_max": T_max,
                    "runtime_s": rt,
                    "error": None,
                }
            )
    return rows


# --------------------------------------------------------------------------- files


def _part_path(out_dir: Path, cid: str) -> Path:
    return out_dir / "parts" / f"{cid}.json"


def _read_part(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # unreadable: treat as not done (it is rewritten)


def _part_complete(part: dict | None, study: Study) -> bool:
    if not part or "rows" not in part:
        return False
    have = {(r.get("method"), r.get("controller")) for r in part["rows"]}
    return all((m, c) in have for m in study.methods for c in study.controllers)


def write_part(out_dir: Path, case: Case, rows: list[dict]) -> Path:
    """Write one finished case atomically to ``out_dir/parts/<case_id>.json``."""
    path = _part_path(out_dir, case.case_id)
    doc = {"case_id": case.case_id, "params": case.params, "rows": rows}
    write_atomic(path, json.dumps(doc, default=_json_default))
    return path


def _json_default(obj):
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def consolidate(study: Study, cases: Sequence[Case], out_dir: str | os.PathLike):
    """Build the results table from the part files of ``cases``; write Parquet and CSV.

    Rows are ordered by case, controller, method (the study's order); only the
    rows of the study's methods and controllers are kept, one per
    ``case x method x controller``.

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    out_dir = Path(out_dir)
    m_rank = {m: k for k, m in enumerate(study.methods)}
    c_rank = {c: k for k, c in enumerate(study.controllers)}
    rows = []
    for case in cases:
        part = _read_part(_part_path(out_dir, case.case_id))
        if not _part_complete(part, study):
            continue
        seen = set()
        for r in part["rows"]:
            key = (r["method"], r["controller"])
            if key in seen or r["method"] not in m_rank or r["controller"] not in c_rank:
                continue
            seen.add(key)
            rows.append({**r, "case": case.index})
    columns = [
        "case_id",
        "case",
        *study.varied,
        "method",
        "controller",
        "engine",
        "n_agents",
        "steps",
        *_METRICS,
        "max_exact_from",
        "T_max",
        "runtime_s",
        "error",
    ]
    df = pd.DataFrame(rows, columns=columns)
    if len(df):
        df["_m"] = df["method"].map(m_rank)
        df["_c"] = df["controller"].map(c_rank)
        df = df.sort_values(["case", "_c", "_m"]).drop(columns=["_m", "_c"]).reset_index(drop=True)
    for col in ("case", "n_agents", "steps", "settling_step", "max_exact_from", "T_max"):
        df[col] = df[col].astype("Int64")
    for col in (*[m for m in _METRICS if m != "settling_step"], "runtime_s"):
        df[col] = df[col].astype("float64")
    df["error"] = df["error"].astype("string")
    for name in study.varied:
        if name == "topology":
            df[name] = df[name].astype("string")
    write_atomic(out_dir / "results.csv", df.to_csv(index=False))
    with atomic_path(out_dir / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    return df


# --------------------------------------------------------------------------- summary


def _plot_spec(study: Study) -> tuple[str, str | None]:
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


def _gain_table(study: Study, df):
    """Per case and controller: ``ise(propagated) / ise(exact)`` (``> 1``: exact better)."""
    import pandas as pd

    ok = df[df["error"].isna() & df["ise"].notna()]
    piv = ok.pivot_table(
        index=["case", "controller"], columns="method", values="ise", aggfunc="first"
    )
    if "exact" not in piv or "propagated" not in piv:
        return pd.DataFrame(columns=["case", "controller", "gain"])
    g = (piv["propagated"] / piv["exact"]).rename("gain").dropna().reset_index()
    return g


def summarize(study: Study, df) -> dict[str, Any]:
    """Headline numbers of a results table.

    Returns
    -------
    dict
        ``cases``, ``rows``, ``errors``; ``median_ise`` per ``method/controller``;
        ``gain_over_propagated`` (``ise(propagated) / ise(exact)`` per case: median,
        5 % and 95 % quantiles, share of cases where exact is better) when both
        methods are compared; ``by_x`` (median ISE per method at each value of the
        plotted parameter) for a line study, and ``best_x`` (the value with the
        smallest ISE of the exact method).
    """
    kind, x = _plot_spec(study)
    ok = df[df["error"].isna() & df["ise"].notna()]
    out: dict[str, Any] = {
        "study": study.name,
        "cases": int(df["case"].nunique()) if len(df) else 0,
        "rows": len(df),
        "errors": int(df["error"].notna().sum()),
        "median_ise": {
            f"{m}/{c}": float(g["ise"].median())
            for (m, c), g in ok.groupby(["method", "controller"], sort=False)
        },
    }
    gains = _gain_table(study, df)
    if len(gains):
        gv = gains["gain"].to_numpy()
        out["gain_over_propagated"] = {
            "median": float(np.median(gv)),
            "p05": float(np.quantile(gv, 0.05)),
            "p95": float(np.quantile(gv, 0.95)),
            "exact_better": int((gv > 1).sum()),
            "n": len(gv),
        }
    if kind == "line" and x is not None and len(ok):
        by = ok.groupby([x, "method", "controller"], sort=True)["ise"].median()
        table: dict[str, dict[str, float]] = {
            f"{m}/{c}": {} for c in study.controllers for m in study.methods
        }
        for (xv, m, c), v in by.items():
            table.setdefault(f"{m}/{c}", {})[repr(xv) if isinstance(xv, str) else f"{xv:g}"] = (
                float(v)
            )
        out["x"] = x
        out["by_x"] = table
        ex = ok[ok["method"] == "exact"]
        if len(ex) and x in _DESIGN_PARAMETERS:
            best = ex.groupby(x)["ise"].median().idxmin()
            out["best_x"] = {"exact": best if isinstance(best, str) else float(best)}
    if len(ok) and "T_max" in ok:
        out["T_max_range"] = [int(ok["T_max"].min()), int(ok["T_max"].max())]
    out["runtime_s_total"] = float(df["runtime_s"].sum()) if len(df) else 0.0
    return out


def headline_lines(summary: dict[str, Any]) -> list[str]:
    """The headline numbers as short lines of text (what ``predsync sweep`` prints)."""
    lines = [
        f"{summary['study']}: {summary['cases']} cases, {summary['rows']} rows, "
        f"{summary['errors']} errors"
    ]
    if "by_x" in summary:
        x = summary["x"]
        series = summary["by_x"]
        xs = list(next(iter(series.values())).keys()) if series else []
        width = max(len(k) for k in series) if series else 10
        lines.append(f"median ISE by {x}:")
        lines.append(f"  {'':<{width}} " + " ".join(f"{v:>9}" for v in xs))
        for name, vals in series.items():
            lines.append(
                f"  {name:<{width}} " + " ".join(f"{vals.get(v, float('nan')):9.3g}" for v in xs)
            )
        if "best_x" in summary:
            lines.append(
                f"exact method: smallest median ISE at {x} = {summary['best_x']['exact']:g}"
            )
    else:
        for name, v in summary["median_ise"].items():
            lines.append(f"  median ISE {name}: {v:.4g}")
    g = summary.get("gain_over_propagated")
    if g:
        lines.append(
            "ISE gain of exact over propagated (ISE_propagated / ISE_exact): "
            f"median {g['median']:.3f}x, "
            f"5-95% {g['p05']:.3f}x..{g['p95']:.3f}x; exact better in {g['exact_better']}/{g['n']}"
        )
    return lines


def write_summary_figure(study: Study, df, path: Path) -> None:
    """The study's summary figure (ISE vs the swept parameter, or the gain histogram)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kind, x = _plot_spec(study)
    ok = df[df["error"].isna() & df["ise"].notna() & (df["ise"] > 0)]
    if kind == "histogram":
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        gains = _gain_table(study, df)
        ax = axes[0]
        if len(gains):
            lg = np.log10(gains["gain"].to_numpy())
            ax.hist(lg, bins=40, color="C0")
            ax.axvline(0, color="k", lw=1)
            ax.set_xlabel("log10 ISE(propagated) / ISE(exact)")
            ax.set_ylabel("cases")
            ax.set_title(f"gain of exact over propagated ({len(gains)} cases)")
        else:
            for m, g in ok.groupby("method", sort=False):
                ax.hist(np.log10(g["ise"]), bins=40, alpha=0.5, label=m)
            ax.set_xlabel("log10 ISE")
            ax.legend()
        ax = axes[1]
        if x is not None and x in ok and len(gains):
            xs = ok.drop_duplicates("case").set_index("case")[x]
            gx = gains.assign(x=gains["case"].map(xs))
            ax.scatter(gx["x"], gx["gain"], s=8, alpha=0.5, color="C0")
            med = gx.groupby("x")["gain"].median()
            ax.plot(med.index, med.to_numpy(), color="C3", lw=1.5, label="median")
            ax.axhline(1.0, color="k", lw=1)
            ax.set_xlabel(x)
            ax.set_ylabel("ISE(propagated) / ISE(exact)")
            ax.legend(fontsize=8)
            ax.set_title(f"gain vs {x}")
        elif x is not None and x in ok:
            for k, (m, g) in enumerate(ok.groupby("method", sort=False)):
                ax.scatter(g[x], g["ise"], s=6, alpha=0.5, label=m, color=f"C{k}")
            ax.set_xlabel(x)
            ax.set_yscale("log")
            ax.set_ylabel("ISE")
            ax.legend(fontsize=8)
            ax.set_title(f"ISE vs {x}")
        else:
            ax.axis("off")
    elif kind == "line":
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        for k, ((m, c), g) in enumerate(ok.groupby(["method", "controller"], sort=False)):
            s = g.groupby(x)["ise"].median()
            ls = "-" if c == "state" else "--"
            ax.plot(
                s.index, s.to_numpy(), ls, marker="o", ms=3, label=f"{m} ({c})", color=f"C{k % 10}"
            )
        ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel("ISE (median over cases)")
        ax.set_title(f"{study.name}: ISE vs {x}")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        groups = [
            (f"{m}\n{c}", g["ise"].to_numpy())
            for (m, c), g in ok.groupby(["method", "controller"], sort=False)
        ]
        if groups:
            ax.boxplot([g for _, g in groups], tick_labels=[n for n, _ in groups])
        ax.set_yscale("log")
        ax.set_ylabel("ISE")
        ax.set_title(f"{study.name}: ISE per method")
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def write_index(study: Study, df, summary: dict, out_dir: Path) -> None:
    """``out_dir/index.html``: the figure, the headline numbers and the table head."""
    import html

    lines = html.escape("\n".join(headline_lines(summary)))
    head = df.head(20).to_html(index=False, na_rep="", float_format=lambda v: f"{v:.4g}")
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>predsync study {html.escape(study.name)}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}
table{{border-collapse:collapse;font-size:80%}}td,th{{border:1px solid #ccc;padding:2px 5px}}
pre{{margin:0}}</style></head><body>
<h1>Study: {html.escape(study.name)}</h1>
<p>{html.escape(study.description)}</p>
<p><img src="summary.png" alt="summary figure" style="max-width:100%"></p>
<h2>Headline</h2><pre>{lines}</pre>
<h2>Results (first 20 of {len(df)} rows; all in <a href="results.csv">results.csv</a>,
<a href="results.parquet">results.parquet</a>)</h2>
{head}
</body></html>
"""
    write_atomic(out_dir / "index.html", page)


# --------------------------------------------------------------------------- running


@dataclass
class StudyResult:
    """What :func:`run_study` did.

    Attributes
    ----------
    table : pandas.DataFrame
        The consolidated results table.
    summary : dict
        :func:`summarize` output (plus ``engine``, ``executed``, ``skipped``, ``failed``,
        ``wall_s``).
    executed, skipped : int
        Cases run now / found done in ``out_dir/parts`` (``resume``).
    failed : list of (case_id, str)
        Cases whose task raised (after Dask's retries); rerun with ``resume``.
    """

    table: Any
    summary: dict
    executed: int
    skipped: int
    failed: list[tuple[str, str]]
    engine: str
    wall_s: float


def case_tasks(study: Study, cases: Sequence[Case], engine: str) -> list[CaseTask]:
    """The Dask payloads of ``cases``."""
    return [
        CaseTask(
            case_id=c.case_id,
            index=c.index,
            params=c.params,
            methods=study.methods,
            controllers=study.controllers,
            engine=engine,
            base=study.base_scenario,
            generator=study.generator,
            steps=study.steps,
            redesign_gains=study.redesign_gains,
        )
        for c in cases
    ]


def resolve_engine(study: Study, first: CaseTask | None) -> tuple[str, str]:
    """The engine to use and why: ``"auto"`` takes batched when it exists and agrees.

    The check runs the first case's scenario with both engines (exact method)
    and compares the regulated outputs to ``1e-9`` (relative).
    """
    if study.engine != "auto":
        return study.engine, "as the study asks"
    try:
        import predsync.engines.batched  # noqa: F401
    except ImportError:
        return "reference", "batched engine not available"
    if first is None:
        return "reference", "no case"
    from predsync.design import design
    from predsync.simulate import simulate

    try:
        sc = build_case_scenario(
            first.params, first.base, first.generator, first.steps, first.redesign_gains
        )
        des = design(sc)
        c = study.controllers[0]
        a = simulate(
            sc,
            method="exact",
            controller=c,
            engine="reference",
            design=des,
            record_predictions=False,
        )
        b = simulate(
            sc, method="exact", controller=c, engine="batched", design=des, record_predictions=False
        )
        dev = float(np.max(np.abs(np.asarray(a.e) - np.asarray(b.e))))
        scale = 1.0 + float(np.max(np.abs(np.asarray(a.e))))
    except Exception as exc:  # noqa: BLE001 - any failure means: do not trust it
        return "reference", f"batched engine check failed ({type(exc).__name__}: {exc})"
    if dev <= 1e-9 * scale:
        return "batched", f"agrees with reference on case 0 (max |e| deviation {dev:.1e})"
    return "reference", f"batched engine deviates from reference by {dev:.1e} on case 0"


def _has_dashboard() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def run_study(
    study: Study,
    out_dir: str | os.PathLike,
    scheduler=None,
    workers: int | None = None,
    resume: bool = False,
    limit: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    on_case_done: Callable[[int, Any], None] | None = None,
    case_fn: Callable[[CaseTask], list[dict]] | None = None,
) -> StudyResult:
    """Run a study on Dask and write its results to ``out_dir``.

    Parameters
    ----------
    study : Study
    out_dir : path
        Receives ``parts/`` (one JSON file per finished case), ``results.parquet``,
        ``results.csv``, ``summary.png``, ``index.html`` and ``study.json``.
    scheduler : str or distributed.Client, optional
        Address of an existing scheduler (``tcp://host:8786``) or a connected client.
        Default: an embedded ``LocalCluster`` with ``workers`` worker processes
        (one thread each), closed on return.
    workers : int, optional
        Size of the local cluster (default: number of cores).
    resume : bool
        Skip the cases whose part files are complete. Without it, ``out_dir`` must
        not hold parts of an earlier sweep.
    limit : int, optional
        Only the first ``limit`` cases.
    progress : bool
        A tqdm bar over cases on stderr and messages through ``log``.
    log : callable, optional
        Receives progress messages (the dashboard address, the engine); default ``print``
        to stderr when ``progress``.
    on_case_done : callable, optional
        ``on_case_done(n_done, client)`` after each case is written (tests use it).
    case_fn : callable, optional
        Replaces :func:`run_case` (tests and benchmarks).

    Raises
    ------
    PredsyncError
        If ``out_dir`` holds an earlier sweep and ``resume`` is false.
    """
    import sys

    t_start = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PredsyncError(f"--out: expected a directory, but {out} is a file")
    parts_dir = out / "parts"
    if not resume and parts_dir.is_dir() and any(parts_dir.glob("*.json")):
        raise PredsyncError(
            f"--out: {out} already holds results of a sweep; pass --resume to continue it "
            "or choose another directory"
        )
    if log is None:

        def log(msg: str) -> None:
            if progress:
                print(msg, file=sys.stderr)

    cases = expand_cases(study, limit)
    todo, skipped = [], 0
    for c in cases:
        if resume and _part_complete(_read_part(_part_path(out, c.case_id)), study):
            skipped += 1
        else:
            todo.append(c)

    def prepare_out() -> None:  # only once the cluster is reachable: no debris otherwise
        parts_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "study.json", json.dumps(_study_record(study, len(cases)), indent=2))

    fn = case_fn or run_case
    if case_fn is not None:
        engine, why = (
            (study.engine if study.engine != "auto" else "reference"),
            "custom case function",
        )
    elif not todo:
        engine, why = "none", "no case to run"
    else:
        engine, why = resolve_engine(study, case_tasks(study, todo[:1], "reference")[0])
    log(
        f"predsync sweep {study.name}: {len(cases)} cases, {skipped} done, {len(todo)} to run; "
        f"engine {engine} ({why})"
    )
    failed: list[tuple[str, str]] = []
    executed = 0
    timings = {"prepare_s": time.perf_counter() - t_start}
    if todo:
        tasks = case_tasks(study, todo, engine)
        executed, failed = _run_tasks(
            tasks,
            todo,
            out,
            fn,
            scheduler,
            workers,
            progress,
            log,
            on_case_done,
            timings,
            prepare_out,
        )
    else:
        prepare_out()
    t0 = time.perf_counter()
    df = consolidate(study, cases, out)
    summary = summarize(study, df)
    timings["consolidate_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if len(df):
        write_summary_figure(study, df, out / "summary.png")
    timings["figure_s"] = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    summary.update(
        engine=engine,
        executed=executed,
        skipped=skipped,
        failed=len(failed),
        wall_s=wall,
        timings=timings,
    )
    write_index(study, df, summary, out)
    return StudyResult(df, summary, executed, skipped, failed, engine, wall)


def _study_record(study: Study, n_cases: int) -> dict:
    return {
        "name": study.name,
        "path": str(study.path) if study.path else None,
        "base": study.base_key,
        "methods": list(study.methods),
        "controllers": list(study.controllers),
        "steps": study.steps,
        "grid": study.grid,
        "random": None
        if study.random is None
        else {
            "draws": study.random.draws,
            "params": {k: [d, list(a)] for k, (d, a) in study.random.params.items()},
        },
        "seed": study.seed,
        "cases": n_cases,
    }


def _run_tasks(
    tasks, cases, out, fn, scheduler, workers, progress, log, on_case_done, timings, prepare
):
    """Submit the tasks, write each finished case; returns ``(executed, failed)``."""
    import contextlib
    import logging

    from distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(Client(cluster))
        elif isinstance(scheduler, str):
            try:
                client = stack.enter_context(Client(scheduler, timeout="20s"))
            except (OSError, TimeoutError) as exc:
                raise PredsyncError(f"--scheduler: cannot connect to {scheduler} ({exc})") from None
        else:
            client = scheduler
        timings["cluster_s"] = time.perf_counter() - t0
        prepare()
        if _has_dashboard() or scheduler is not None:
            link = getattr(client, "dashboard_link", None)
            if link:
                log(f"Dask dashboard: {link}")
        by_key = {}
        futures = []
        for t, c in zip(tasks, cases, strict=True):
            # the key: the case id plus what the task computes for it (a shared cluster may
            # run two studies with the same case but other methods at the same time)
            what = json.dumps([t.methods, t.controllers, t.engine, getattr(fn, "__name__", "")])
            run_hash = hashlib.sha256(what.encode()).hexdigest()[:8]
            key = f"predsync-case-{t.case_id}-{run_hash}"
            fut = client.submit(fn, t, key=key, pure=True, retries=2)
            by_key[fut.key] = c
            futures.append(fut)
        timings["submit_s"] = time.perf_counter() - t0 - timings["cluster_s"]
        executed = 0
        failed: list[tuple[str, str]] = []
        bar = tqdm(
            total=len(futures), unit="case", disable=not progress, file=None, dynamic_ncols=True
        )
        try:
            # with_results: results arrive in batches, not one round trip per future
            ac = as_completed(futures, with_results=True, raise_errors=False)
            del futures
            for fut, rows in ac:
                case = by_key[fut.key]
                if fut.status != "finished" or isinstance(rows, BaseException):
                    exc = rows if isinstance(rows, BaseException) else fut.exception()
                    failed.append((case.case_id, f"{type(exc).__name__}: {exc}"))
                else:
                    write_part(out, case, rows)
                    executed += 1
                    if on_case_done is not None:
                        on_case_done(executed, client)
                fut.release()
                bar.update(1)
        except BaseException:
            with contextlib.suppress(Exception):
                client.cancel(list(ac.futures))
            raise
        finally:
            bar.close()
            timings["tasks_s"] = (
                time.perf_counter() - t0 - timings["cluster_s"] - timings.get("submit_s", 0.0)
            )
    return executed, failed
