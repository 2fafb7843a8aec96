"""What a study may vary, and the range of every value a study file may hold.

One definition per parameter: its kind (integer, number, one of a set of names), its
admissible range and what it means. The study file's parser (:mod:`.spec`) checks every
value against this table before anything runs, so that a value no case could run with is
one line at load, naming the field, instead of a failure inside a Dask worker.

The limits are chosen so that a case that passes them can be built and run in the memory
of one machine (the memory a case needs is checked before dispatch by :mod:`.memory`):

======================  =============  ==================================================
quantity                limit          why
======================  =============  ==================================================
cases of a study        100,000        one part file per case; the table stays in memory
``steps``               1,000,000      records are ``(K + 1)`` rows per agent; a longer
                                       horizon is one run (``predsync run``), not a study
delays                  1,000,000      any delay a case ends with, after ``delay_scale``
                                       (the scenario files' ``MAX_DELAY``)
agents ``N``            100,000        the batched engine's tested scale
``n``, ``q``, ``p``     100            state, exosystem, output dimensions of generated agents
``mean_in_degree``      100            edges grow as ``N x mean_in_degree``
dense topology ``N``    2,000          generating it costs ``N^2 / 2`` random draws
seeds                   0 .. 2^63 - 1  numpy's integer range (``MAX_SEED``)
======================  =============  ==================================================

Examples
--------
>>> check_value("delay_scale", 2, "grid.delay_scale[0]")
2.0
>>> check_value("steps", 10**9, "study.steps")
Traceback (most recent call last):
...
predsync.core.errors.StudyError: study.steps: expected an integer in 1..1,000,000, got 1000000000
>>> check_value("ic_seed", -1, "grid.ic_seed[0]")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.StudyError: grid.ic_seed[0]: expected an integer in 0..9,223,372,...,807, ...
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from predsync.core.errors import StudyError
from predsync.core.validation import MAX_DELAY, MAX_SEED, as_choice, as_float, as_int, describe
from predsync.core.vocabulary import CLOCKS, ENGINES, HORIZONS, RECEIVE

__all__ = [
    "scale_delay",
    "MAX_CASES",
    "MAX_STEPS",
    "MAX_DELAY",
    "MAX_AGENTS",
    "MAX_DIM",
    "MAX_SEED",
    "MAX_DENSE_AGENTS",
    "Param",
    "SCENARIO_PARAMETERS",
    "NETWORK_PARAMETERS",
    "EDGE_NETWORK_PARAMETERS",
    "BAND_METRICS",
    "GENERATOR_PARAMETERS",
    "PARAMETERS",
    "DESIGN_PARAMETERS",
    "STUDY_ENGINES",
    "TOPOLOGIES",
    "DISTRIBUTIONS",
    "PLOT_KINDS",
    "EDGE_PARAM",
    "AGENT_PARAM",
    "edge_of",
    "agent_of",
    "parameter",
    "check_value",
]

#: most cases a study may have (grid sizes times draws)
MAX_CASES = 100_000
#: longest horizon ``K`` of a case
MAX_STEPS = 1_000_000
#: most agents of a generated scenario
MAX_AGENTS = 100_000
#: largest state, exosystem and output dimension of a generated scenario
MAX_DIM = 100
#: most agents of a generated ``"dense"`` topology (its generation is quadratic in ``N``)
MAX_DENSE_AGENTS = 2_000

#: engines a study may ask for; ``"auto"``: batched when it exists and agrees with reference
STUDY_ENGINES: tuple[str, ...] = ("auto", *ENGINES)
#: topologies of a generated scenario (:func:`predsync.scenario.generate.random_scenario`)
TOPOLOGIES: tuple[str, ...] = ("layered", "chain", "dense")
#: distributions of ``[random.params]``
DISTRIBUTIONS: tuple[str, ...] = ("uniform", "loguniform", "int", "choice")
#: kinds of the study's summary figure
PLOT_KINDS: tuple[str, ...] = ("auto", "line", "histogram", "box", "band")
#: metrics a ``"band"`` figure may show (``study.plot.y``): columns of the results table
#: (``ise_ratio``: a case's ISE over the ISE of its twin at the first value of x, the case
#: with the same draws and other grid values, e.g. the same network without jitter)
BAND_METRICS: tuple[str, ...] = (
    "ise",
    "ise_ratio",
    "max_exact_from",
    "settling_step",
    "peak_abs_e",
    "final_abs_e",
    "fill_steps",
    "exact_again_from",
)
#: a per-edge delay parameter ``delay_J_I`` (the edge ``(J, I)``: agent ``I`` receives from ``J``)
EDGE_PARAM = re.compile(r"^delay_(\d+)_(\d+)$")
#: a per-agent clock offset ``clock_offset_I`` (agent ``I``'s step counter runs ``c_I`` off)
AGENT_PARAM = re.compile(r"^clock_offset_(\d+)$")


@dataclass(frozen=True)
class Param:
    """One parameter a study may vary.

    Attributes
    ----------
    kind : str
        ``"int"``, ``"float"`` or ``"choice"``.
    description : str
    lo, hi : float
        The admissible range (inclusive, except ``lo`` when ``lo_open``, ``hi`` when
        ``hi_open``).
    lo_open : bool
        ``lo`` itself is not admissible (``(0, hi]``).
    hi_open : bool
        ``hi`` itself is not admissible (``[0, 1)``).
    choices : tuple of str
        The admissible names of a ``"choice"`` parameter.
    """

    kind: str
    description: str
    lo: float = 0
    hi: float = math.inf
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    hi_open: bool = False

    @property
    def range_text(self) -> str:
        """The admissible range as a reader writes it: ``(0, 1e6]``, ``1..1,000,000``."""
        if self.kind == "int":
            return f"{int(self.lo):,}..{int(self.hi):,}"
        return (
            f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}"
            f"{')' if self.hi_open else ']'}"
        )


def _num(x: float) -> str:
    """``1e6`` for a power of ten from 1e5 on (as :mod:`predsync.core.validation` prints bounds),
    ``10000`` rather than ``1e+04``, ``1e-08`` for small numbers."""
    if abs(x) >= 1e5 and math.log10(abs(x)) == int(math.log10(abs(x))):
        return f"{'-' if x < 0 else ''}1e{int(math.log10(abs(x)))}"
    return str(int(x)) if x == int(x) and abs(x) < 1e16 else f"{x:g}"


#: the network's parameters (docs/networks.md), applied to every edge (every agent for
#: ``clock_offset``; ``clock_offset_I`` for agent ``I``) by ``build_case_scenario``
NETWORK_PARAMETERS: dict[str, Param] = {
    "jitter": Param(
        "int", "jitter J: extra delay uniform in 0..J per message, every edge", 0, MAX_DELAY
    ),
    "loss": Param(
        "float", "Bernoulli loss probability per message, every edge", 0, 1, hi_open=True
    ),
    "burst_p_good_to_bad": Param(
        "float",
        "Gilbert-Elliott burst: P(good -> bad) per message, every edge",
        0,
        1,
        lo_open=True,
    ),
    "burst_p_bad_to_good": Param(
        "float",
        "Gilbert-Elliott burst: P(bad -> good) per message (mean burst 1/p)",
        0,
        1,
        lo_open=True,
    ),
    "delay_mismatch": Param(
        "int",
        "true_delay - delay on every edge (true_delay = max(1, delay + d))",
        -MAX_DELAY,
        MAX_DELAY,
    ),
    "margin": Param("int", "design margin for lost messages (steps), every edge", 0, MAX_DELAY),
    "bound_offset": Param(
        "int",
        "design bound tau_bar = delay + jitter + bound_offset (>= delay), every edge",
        -MAX_DELAY,
        MAX_DELAY,
    ),
    "clock_offset": Param("int", "clock offset c_i of every agent (steps)", -MAX_DELAY, MAX_DELAY),
    "receive": Param("choice", "receive policy (protocol.receive)", choices=RECEIVE),
    "clock": Param("choice", "step counters trusted or estimated (protocol.clock)", choices=CLOCKS),
    "clock_drift": Param(
        "float", "clock drift of every agent (ppm: one slip every 1e6 / ppm steps)", -1e6, 1e6
    ),
    "horizons": Param(
        "choice", "design bounds fixed or re-planned online (protocol.horizons)", choices=HORIZONS
    ),
    "route_change": Param(
        "int",
        "a route change: every edge's delay grows by this many steps (at route_change_step)",
        -MAX_DELAY,
        MAX_DELAY,
    ),
    "route_change_step": Param(
        "int", "the send step of the route change (default: mid-run, K // 2)", 0, MAX_STEPS
    ),
    "network_seed": Param("int", "seed of the network realization ([network] seed)", 0, MAX_SEED),
}
#: the network parameters that set a key of every edge's channel
EDGE_NETWORK_PARAMETERS: tuple[str, ...] = (
    "jitter",
    "loss",
    "burst_p_good_to_bad",
    "burst_p_bad_to_good",
    "delay_mismatch",
    "margin",
    "bound_offset",
)
#: parameters that apply to every base: name -> Param
SCENARIO_PARAMETERS: dict[str, Param] = {
    "delay_scale": Param(
        "float",
        "all delays multiplied by this factor, rounded half up, >= 1",
        0,
        MAX_DELAY,
        lo_open=True,
    ),
    "beta": Param("float", "coupling gain beta (protocol.beta)", 0, 1e6, lo_open=True),
    "q_weight": Param("float", "LQR state weight Q = q_weight I (protocol.q_weight)", 1e-8, 1e8),
    "r_weight": Param("float", "LQR input weight R = r_weight I (protocol.r_weight)", 1e-8, 1e8),
    "x0_std": Param(
        "float", "agent initial states x0 ~ N(0, x0_std^2 I), seeded by ic_seed", 0, 1e6
    ),
    "ic_seed": Param(
        "int", "seed of the random initial states (with x0_std, default 1)", 0, MAX_SEED
    ),
    "v0_scale": Param("float", "exosystem initial state v0 multiplied by this factor", -1e6, 1e6),
    "steps": Param("int", "horizon K (states at k = 0..K)", 1, MAX_STEPS),
    **NETWORK_PARAMETERS,
}
#: parameters of a generator base (keyword arguments of random_scenario): name -> Param
GENERATOR_PARAMETERS: dict[str, Param] = {
    "N": Param("int", "number of agents", 1, MAX_AGENTS),
    "depth": Param("int", "number of layers (layered topology; at most N)", 1, MAX_AGENTS),
    "mean_in_degree": Param("float", "mean number of in-edges of an agent", 1, 100),
    "delay_min": Param("int", "smallest random delay", 1, MAX_DELAY),
    "delay_max": Param("int", "largest random delay", 1, MAX_DELAY),
    "n_min": Param("int", "smallest agent state dimension", 1, MAX_DIM),
    "n_max": Param("int", "largest agent state dimension", 1, MAX_DIM),
    "q": Param("int", "exosystem dimension", 1, MAX_DIM),
    "p": Param("int", "regulated output dimension", 1, MAX_DIM),
    "topology": Param("choice", "'layered', 'chain' or 'dense'", choices=TOPOLOGIES),
    "seed": Param("int", "generator seed", 0, MAX_SEED),
    "n_types": Param("int", "number of distinct agent models", 1, MAX_AGENTS),
}
#: every parameter name a study may vary (plus ``delay_J_I`` for the edge ``(J, I)``)
PARAMETERS: dict[str, Param] = {**SCENARIO_PARAMETERS, **GENERATOR_PARAMETERS}
#: parameters a user tunes (a study over one of them reports its best value)
DESIGN_PARAMETERS: tuple[str, ...] = ("beta", "q_weight", "r_weight")
_EDGE = Param("int", "the delay of one edge", 1, MAX_DELAY)
_AGENT = Param("int", "the clock offset of one agent (steps)", -MAX_DELAY, MAX_DELAY)


def edge_of(name: str) -> tuple[int, int] | None:
    """The edge ``(J, I)`` of a parameter ``delay_J_I``, else ``None``.

    Examples
    --------
    >>> edge_of("delay_1_3"), edge_of("beta")
    ((1, 3), None)
    """
    m = EDGE_PARAM.match(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


def agent_of(name: str) -> int | None:
    """The agent ``I`` of a parameter ``clock_offset_I``, else ``None``.

    Examples
    --------
    >>> agent_of("clock_offset_2"), agent_of("clock_offset")
    (2, None)
    """
    m = AGENT_PARAM.match(name)
    return int(m.group(1)) if m else None


def parameter(name: str) -> Param:
    """The :class:`Param` of a parameter name (``delay_J_I``, ``clock_offset_I`` included);
    ``KeyError`` if unknown."""
    if edge_of(name) is not None:
        return _EDGE
    if agent_of(name) is not None:
        return _AGENT
    return PARAMETERS[name]


def check_value(name: str, value: Any, where: str) -> int | float | str:
    """Check one value of parameter ``name``; return it normalised (``int``, ``float``, ``str``).

    Integers stay integers and numbers become floats, so that the case ids (a hash of the
    values) do not depend on how a number was written (``2`` and ``2.0`` for ``beta``).

    Raises
    ------
    StudyError
        ``"<where>: expected ..., got ..."``.
    """
    spec = parameter(name)
    if spec.kind == "choice":
        return as_choice(value, spec.choices, where, error=StudyError)
    if spec.kind == "int":
        return as_int(value, where, minimum=int(spec.lo), maximum=int(spec.hi), error=StudyError)
    x = as_float(value, where, error=StudyError)
    if (
        x > spec.hi
        or x < spec.lo
        or (spec.lo_open and x == spec.lo)
        or (spec.hi_open and x == spec.hi)
    ):
        raise StudyError(f"{where}: expected a number in {spec.range_text}, got {describe(value)}")
    return x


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
