"""Cases: the parameter sets of a study, their ids, and the scenario of each.

A study's cases are the grid's product (file order, last key fastest) times the random
draws; :func:`iter_cases` yields them one at a time, so that loading a study costs nothing
and ``--limit`` builds only the cases it runs. Each case has a deterministic id (a hash of
the base, the horizon and the parameters) that names its part file, so that ``--resume``
recognises finished cases across runs. :func:`build_case_scenario` turns a case's
parameters into the scenario that its task simulates.

Delay scaling (parameter ``delay_scale = s``) maps every delay ``tau`` to
``max(1, floor(s * tau + 1/2))``: round half up, never below one step (delays are
integers ``>= 1``, docs/theory.md#conventions). Per-edge delays (``delay_J_I``) are
applied after the scaling and replace the delay of the edge ``(J, I)``.

The network parameters (docs/networks.md, docs/studies.md) set the channel keys of every
edge, exosystem edges included, over what the base says (``jitter``, ``loss``, ``burst``
from ``burst_p_good_to_bad`` and ``burst_p_bad_to_good``, ``margin``;
``delay_mismatch = d`` sets ``true_delay = max(1, tau + d)``: a channel never delivers in
less than one step; ``bound_offset = b`` sets ``tau_bar = tau + jitter + b``), the
``[network]`` seed (``network_seed``), the receive policy and the agents' clock offsets
(``clock_offset`` for every agent, ``clock_offset_I`` for agent ``I``, which wins).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from predsync.core.errors import StudyError
from predsync.scenario.channels import Burst, Change, Channel, Network, edge_channels
from predsync.scenario.model import Scenario

from .parameters import (
    EDGE_NETWORK_PARAMETERS,
    GENERATOR_PARAMETERS,
    agent_of,
    edge_of,
    scale_delay,
)
from .spec import Study

__all__ = [
    "Case",
    "draw_params",
    "case_id",
    "iter_cases",
    "expand_cases",
    "build_case_scenario",
]

#: version of the case-id hash; bump when the meaning of a parameter changes
CASE_ID_VERSION = 1


@dataclass(frozen=True)
class Case:
    """One parameter set of a study: its position, id and varied parameters."""

    index: int
    case_id: str
    params: dict[str, Any]


def _draw(rng: np.random.Generator, dist: str, args: tuple) -> Any:
    if dist == "uniform":
        return float(rng.uniform(args[0], args[1]))
    if dist == "loguniform":
        return float(np.exp(rng.uniform(np.log(args[0]), np.log(args[1]))))
    if dist == "int":
        return int(rng.integers(args[0], args[1], endpoint=True))
    return args[int(rng.integers(len(args)))]


def draw_params(study: Study, k: int) -> dict[str, Any]:
    """The random parameters of draw ``k``: from ``default_rng([seed, k])``, names sorted.

    Draw ``k`` does not depend on the number of draws, so ``--limit`` and longer
    studies reuse the same first draws.

    Examples
    --------
    >>> from predsync.studies import loads_study
    >>> st = loads_study('[base]\\nscenario = "paper"\\n[random]\\ndraws = 5\\n'
    ...                  '[random.params]\\nic_seed = {int = [1, 9]}\\n')
    >>> [draw_params(st, k)["ic_seed"] for k in range(5)]
    [8, 5, 9, 5, 5]
    """
    if study.random is None:
        return {}
    rng = np.random.default_rng([study.seed, k])
    return {n: _draw(rng, *study.random.params[n]) for n in sorted(study.random.params)}


def _dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def case_id(study: Study, params: dict[str, Any]) -> str:
    """Deterministic id of a case: SHA-256 of its base, horizon and parameters (16 hex digits).

    The hashed text is the JSON of ``{"v": 1, "base": ..., "steps": ..., "params": ...}``
    (keys sorted, no spaces): the ids of the cases of a study that ran before stay the
    same, so that its output folder resumes.
    """
    return _IdMaker(study)(params)


class _IdMaker:
    """:func:`case_id` with the constant part of the hashed text serialised once."""

    def __init__(self, study: Study) -> None:
        # _dumps of {"v", "base", "steps", "params"} with sorted keys, split around params
        self.head = f'{{"base":{_dumps(study.base_key)},"params":'
        self.tail = f',"steps":{_dumps(study.steps)},"v":{CASE_ID_VERSION}}}'

    def __call__(self, params: dict[str, Any], dumped: str | None = None) -> str:
        """The id of ``params`` (``dumped``: their :func:`_dumps`, if already made)."""
        text = self.head + (_dumps(params) if dumped is None else dumped) + self.tail
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _unique_draws(study: Study) -> Iterator[tuple[dict[str, Any], str]]:
    """The random draws in order (and their JSON), lazily, each repeated draw left out."""
    if study.random is None:
        yield {}, "{}"
        return
    seen: set[str] = set()
    for k in range(study.random.draws):
        rp = draw_params(study, k)
        key = _dumps(rp)
        if key not in seen:
            seen.add(key)
            yield rp, key


def iter_cases(study: Study, limit: int | None = None) -> Iterator[Case]:
    """The cases of a study, one at a time: grid product (last key fastest) times draws.

    Random draws are the same for every grid point (common random numbers). A draw
    that repeats an earlier one (e.g. a repeated random integer) is dropped, so no case
    appears twice. Nothing is built ahead: the draws are made while the first grid
    point's cases are yielded (and kept for the other grid points), so that the first
    ``limit`` cases of a study of 100,000 cost ``limit`` draws.

    Examples
    --------
    >>> from predsync.studies import loads_study
    >>> st = loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, 0.2]\\n')
    >>> [c.params for c in iter_cases(st)]
    [{'beta': 0.1}, {'beta': 0.2}]
    """
    if limit is not None and limit <= 0:
        return
    names = list(study.grid)
    make_id = _IdMaker(study)
    kept: list[tuple[dict[str, Any], str]] = []
    stream = _unique_draws(study)
    index = 0
    for g, combo in enumerate(itertools.product(*(study.grid[n] for n in names))):
        fixed = dict(zip(names, combo, strict=True))
        for rp, dumped in stream if g == 0 else kept:
            if g == 0:
                kept.append((rp, dumped))
            params = {**fixed, **rp}
            cid = make_id(params, None if fixed else dumped)
            yield Case(index=index, case_id=cid, params=params)
            index += 1
            if limit is not None and index >= limit:
                return


def expand_cases(study: Study, limit: int | None = None) -> list[Case]:
    """All cases of a study as a list (:func:`iter_cases`).

    Examples
    --------
    >>> from predsync.studies import loads_study
    >>> st = loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, 0.2]\\n'
    ...                  'delay_scale = [1, 2, 3]\\n')
    >>> cases = expand_cases(st)
    >>> len(cases), cases[1].params
    (6, {'beta': 0.1, 'delay_scale': 2.0})
    """
    return list(iter_cases(study, limit))


def _generated(params: dict[str, Any], generator: dict) -> Scenario:
    from predsync.scenario.generate import random_scenario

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
    return random_scenario(**kw)


def build_case_scenario(
    params: dict[str, Any],
    base: Scenario | None = None,
    generator: dict | None = None,
    steps: int | None = None,
    redesign_gains: bool = False,
) -> Scenario:
    """The scenario of one case: the base (or a generated one) with the parameters applied.

    Order: generate (generator parameters override ``generator``), then the
    horizon, delay scaling, per-edge delays, the channels and the network seed,
    protocol fields (``beta``, LQR weights, ``receive``), gains dropped
    (``redesign_gains``), clock offsets, initial conditions.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> sc = build_case_scenario({"delay_scale": 0.5, "delay_1_3": 7, "beta": 0.3}, paper_example())
    >>> sc.delays()[(1, 3)], sc.delays()[(3, 4)], sc.protocol.beta
    (7, 6, 0.3)
    >>> from predsync.scenario.channels import edge_channels
    >>> net = build_case_scenario({"jitter": 2, "delay_mismatch": -4, "bound_offset": 1,
    ...                            "network_seed": 5, "clock_offset_2": 1}, paper_example())
    >>> ch = edge_channels(net)[4]                   # the edge 1 -> 4, delay 3
    >>> ch.jitter, ch.true_delay, ch.bound, net.network.seed, net.agents[1].clock_offset
    (2, 1, 6, 5, 1)
    """
    from predsync.scenario.generate import random_initial_states

    if generator is not None:
        sc = _generated(params, generator)
    elif base is not None:
        sc = base
    else:
        raise StudyError("base: expected a base scenario or a generator")
    if "steps" in params:
        sc = sc.with_steps(params["steps"])
    elif steps is not None:
        sc = sc.with_steps(steps)
    edge_delays = {ij: int(v) for k, v in params.items() if (ij := edge_of(k)) is not None}
    if "delay_scale" in params or edge_delays:
        s = float(params.get("delay_scale", 1.0))
        edges = []
        for e in sc.edges:
            tau = scale_delay(e.delay, s) if "delay_scale" in params else e.delay
            tau = edge_delays.get((e.source, e.target), tau)
            # a delay set in steps replaces the seconds it was rounded from
            edges.append(replace(e, delay=tau, delay_s=None if tau != e.delay else e.delay_s))
        sc = sc.with_edges(edges)
    sc = _with_channels(sc, params)
    proto: dict[str, Any] = {
        k: float(params[k]) for k in ("beta", "q_weight", "r_weight") if k in params
    }
    for key in ("receive", "clock", "horizons"):
        if key in params:
            proto[key] = str(params[key])
    if proto:
        sc = sc.with_protocol(**proto)
    agents = sc.agents
    if redesign_gains:
        agents = tuple(replace(ag, K=None, L=None) for ag in agents)
    offsets = _clock_offsets(params, sc.N)
    if offsets:
        agents = tuple(
            replace(ag, clock_offset=offsets[i]) if i in offsets else ag
            for i, ag in enumerate(agents, start=1)
        )
    if "clock_drift" in params:
        agents = tuple(replace(ag, clock_drift=float(params["clock_drift"])) for ag in agents)
    if agents is not sc.agents:
        sc = replace(sc, agents=agents)
    if "x0_std" in params or "ic_seed" in params:
        seed = np.random.default_rng(int(params.get("ic_seed", 1)))
        sc = random_initial_states(sc, seed, x_std=float(params.get("x0_std", 1.0)))
    if "v0_scale" in params:
        exo = sc.exosystem
        sc = replace(sc, exosystem=replace(exo, v0=float(params["v0_scale"]) * np.asarray(exo.v0)))
    return sc


def _with_channels(sc: Scenario, params: dict[str, Any]) -> Scenario:
    """The network parameters applied to every edge's channel and to the ``[network]`` seed.

    A study's value wins over the base's key of the edge (and over its ``[network]``
    default). ``delay_mismatch = d`` gives ``true_delay = max(1, tau + d)``;
    ``bound_offset = b`` gives ``bound = tau + jitter + b`` with the edge's resolved jitter,
    and a bound below the delay is refused (one line naming the edge).
    """
    given = [k for k in EDGE_NETWORK_PARAMETERS if k in params]
    if given:
        burst = [k in params for k in ("burst_p_good_to_bad", "burst_p_bad_to_good")]
        if any(burst) and not all(burst):
            raise StudyError(
                "burst_p_good_to_bad, burst_p_bad_to_good: a Gilbert-Elliott burst needs both"
            )
        if "bound_offset" in params and "margin" in params:
            raise StudyError("bound_offset, margin: both set the design bound; give one")
        edges = []
        for e, ch in zip(sc.edges, edge_channels(sc), strict=True):
            own = e.channel or Channel()
            upd: dict[str, Any] = {}
            if "jitter" in params:
                upd["jitter"] = int(params["jitter"])
            if "loss" in params:
                upd["loss"] = float(params["loss"])
            if all(burst):
                upd["burst"] = Burst(
                    float(params["burst_p_good_to_bad"]), float(params["burst_p_bad_to_good"])
                )
            if "delay_mismatch" in params:
                upd["true_delay"] = max(1, e.delay + int(params["delay_mismatch"]))
            if "margin" in params:
                upd["margin"] = int(params["margin"])
            if "bound_offset" in params:
                jitter = upd.get("jitter", ch.jitter)
                bound = e.delay + jitter + int(params["bound_offset"])
                if bound < e.delay:
                    raise StudyError(
                        f"bound_offset: {params['bound_offset']} gives the edge "
                        f"{e.source} -> {e.target} the bound {bound} below its delay "
                        f"{e.delay} (jitter {jitter}); expected bound_offset >= -jitter"
                    )
                upd["bound"] = bound
            edges.append(replace(e, channel=replace(own, **upd)))
        sc = sc.with_edges(edges)
    if params.get("route_change"):  # every edge's delay grows (or shrinks) at one step
        step = int(params.get("route_change_step", sc.steps // 2))
        change = Change(step, delay_step=int(params["route_change"]))
        sc = sc.with_edges(
            [
                replace(e, channel=replace(e.channel or Channel(), changes=(change,)))
                for e in sc.edges
            ]
        )
    if "network_seed" in params:
        net = sc.network if sc.network is not None else Network()
        sc = replace(sc, network=replace(net, seed=int(params["network_seed"])))
    return sc


def _clock_offsets(params: dict[str, Any], n_agents: int) -> dict[int, int]:
    """``{agent: clock offset}`` from ``clock_offset`` (every agent) and ``clock_offset_I``."""
    out = (
        dict.fromkeys(range(1, n_agents + 1), int(params["clock_offset"]))
        if ("clock_offset" in params)
        else {}
    )
    for k, v in params.items():
        i = agent_of(k)
        if i is not None:
            if not 1 <= i <= n_agents:
                raise StudyError(f"{k}: the scenario has agents 1..{n_agents}, not {i}")
            out[i] = int(v)
    return out
