"""A scenario resolved once into what one run needs: :func:`prepare` -> :class:`PreparedRun`.

A run needs, besides the scenario, the graph numbers under the design bounds
(:func:`predsync.theory.analysis.analyze_network` with ``tau_bar``), every edge's resolved
channel (:func:`predsync.scenario.channels.edge_channels`), the realization of the network
(:func:`predsync.simulation.realization.realize`), the window sizes, the receive policy and
send mode, and the design (:func:`predsync.theory.design.design`). :func:`prepare` resolves
each of them once; the engines (:mod:`predsync.simulation.engines`), the memory plan
(:func:`predsync.simulation.resources.plan_run`), the exactness schedule and the certificate
all take the :class:`PreparedRun` and recompute none of it.

The realization and the design are computed on first use (the memory plan refuses a run
that does not fit before either is paid for), and then never again; so is the selection of
the messages every receiver uses under one method (:meth:`PreparedRun.selection`).

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> run = prepare(paper_example(), 60)
>>> run.steps, run.analysis.T[4], run.windows[(0, 1)], run.tau_bar.tolist()
(60, 27, 21, [4, 5, 6, 11, 3, 10, 12])
>>> run.realization.ideal, round(run.design.rho, 3)
(True, 0.75)
"""

from __future__ import annotations

import operator
from collections.abc import Mapping
from functools import cached_property

import numpy as np

from predsync.core.errors import PredsyncError, ScenarioError
from predsync.core.validation import MAX_DELAY, MAX_STEPS, as_int, is_integer
from predsync.core.vocabulary import RECEIVE, SEND, check_choice
from predsync.scenario.channels import EdgeChannel, clock_drifts, clock_offsets, edge_channels
from predsync.scenario.model import Scenario
from predsync.simulation.alignment import ClockTracks, clock_tracks
from predsync.simulation.plants import Plants
from predsync.simulation.realization import Realization, realize
from predsync.simulation.selection import Selection, select
from predsync.theory.analysis import NetworkAnalysis, scenario_analysis
from predsync.theory.design import Design
from predsync.theory.design import design as make_design

__all__ = ["PREPARE_KEYS", "PreparedRun", "prepare", "reference_only", "resolve_windows"]

#: the arguments of :func:`prepare` (besides the scenario): what a prepared run fixes
PREPARE_KEYS: tuple[str, ...] = (
    "steps",
    "design",
    "realization",
    "receive",
    "send",
    "windows",
    "analysis",
)

Array = np.ndarray


def resolve_windows(
    scenario: Scenario,
    analysis: NetworkAnalysis,
    windows: Mapping[tuple[int, int], int] | None = None,
) -> dict[tuple[int, int], int]:
    """Window sizes ``{(j, i): w}`` per edge: ``analysis.windows`` with ``windows`` overriding.

    Raises :class:`PredsyncError` for an override on a non-edge or a negative size.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.theory.analysis import scenario_analysis
    >>> sc = paper_example()
    >>> an = scenario_analysis(sc)
    >>> resolve_windows(sc, an, {(0, 1): 14})[(0, 1)], resolve_windows(sc, an)[(0, 1)]
    (14, 21)
    """
    out = dict(analysis.windows)
    if windows is None:
        return out
    if not isinstance(windows, Mapping):
        raise PredsyncError(
            f"windows: expected a mapping {{(j, i): w}}, got {type(windows).__name__}"
        )
    for key, w in windows.items():
        if not (isinstance(key, tuple) and len(key) == 2 and all(map(is_integer, key))):
            raise PredsyncError(f"windows: expected keys (j, i) of integers, got {key!r}")
        key = (int(key[0]), int(key[1]))
        if key not in out:
            raise PredsyncError(f"windows: {key[0]}->{key[1]} is not an edge of the scenario")
        out[key] = as_int(w, f"windows[{key[0]}->{key[1]}]", minimum=0, maximum=MAX_STEPS)
    return out


class PreparedRun:
    """One run's inputs, each resolved once (:func:`prepare` builds it).

    Attributes
    ----------
    scenario : Scenario
    steps : int
        ``K`` (states at ``k = 0..K``).
    analysis : NetworkAnalysis
        The graph numbers under the design bounds ``tau_bar`` (docs/networks.md).
    channels : tuple of EdgeChannel
        Every edge's resolved channel, in the scenario's edge order.
    windows : dict
        ``{(j, i): w}``: the window size on every edge (overrides applied).
    overridden : bool
        Whether a window override differs from ``analysis.windows`` (then no prediction
        need be exact, and the engines recompute in full).
    receive, send : str
        The receive policy and the send mode.
    offsets : (N+1,) int64 array
        Clock offsets ``c_0..c_N``.
    drifts : (N+1,) float array
        Clock drifts ``rho_0..rho_N`` (ppm).
    clock, horizons : str
        ``[protocol] clock`` and ``horizons`` (docs/networks.md).
    src, dst, tau, weight, tau_bar, win : (E,) arrays
        Per edge, in file order: sender, receiver, delay, weight, design bound, window.
    w, T : (N+1,) int64 arrays
        ``w_i`` (Definition 1) and ``T_i`` (Lemma 1, ``-1``: not reachable) of nodes ``0..N``.
    """

    def __init__(
        self,
        scenario: Scenario,
        steps: int,
        analysis: NetworkAnalysis,
        channels: tuple[EdgeChannel, ...],
        windows: dict[tuple[int, int], int],
        receive: str,
        send: str,
        realization: Realization | None = None,
        design: Design | None = None,
    ) -> None:
        self.scenario = scenario
        self.steps = int(steps)
        self.analysis = analysis
        self.channels = channels
        self.windows = windows
        self.receive = receive
        self.send = send
        self._realization = realization
        self._design = design
        self._selections: dict[str, Selection] = {}
        sc = scenario
        E, N = len(sc.edges), sc.N
        self.src = np.fromiter((e.source for e in sc.edges), dtype=np.int64, count=E)
        self.dst = np.fromiter((e.target for e in sc.edges), dtype=np.int64, count=E)
        self.tau = np.fromiter((e.delay for e in sc.edges), dtype=np.int64, count=E)
        self.weight = np.fromiter((e.weight for e in sc.edges), dtype=float, count=E)
        self.tau_bar = np.fromiter((ch.bound for ch in channels), dtype=np.int64, count=E)
        self.w = np.array([analysis.w.get(v, 0) for v in range(N + 1)], dtype=np.int64)
        self.T = np.array([analysis.T.get(v, -1) for v in range(N + 1)], dtype=np.int64)
        self.win = np.fromiter(
            (windows[(e.source, e.target)] for e in sc.edges), dtype=np.int64, count=E
        )
        self.overridden = bool((self.win != self.w[self.dst]).any())
        self.offsets = clock_offsets(sc)
        self.drifts = clock_drifts(sc)
        pr = sc.protocol
        self.clock = getattr(pr, "clock", "trusted")
        self.horizons = getattr(pr, "horizons", "fixed")

    def __repr__(self) -> str:
        return (
            f"<PreparedRun {self.scenario.name!r}: K = {self.steps}, N = {self.scenario.N}, "
            f"{len(self.channels)} edges, receive {self.receive}, send {self.send}>"
        )

    @property
    def realization(self) -> Realization:
        """The network's behaviour over the run: given, or drawn on first use."""
        if self._realization is None:
            self._realization = realize(self.scenario, self.steps, channels=self.channels)
        return self._realization

    @property
    def realization_drawn(self) -> bool:
        """Whether the realization exists yet (given, or drawn by a first use)."""
        return self._realization is not None

    @property
    def design(self) -> Design:
        """The gains and ``beta``: given, or designed on first use."""
        if self._design is None:
            self._design = make_design(self.scenario)
        return self._design

    @property
    def designed(self) -> bool:
        """Whether the design exists yet (given, or made by a first use)."""
        return self._design is not None

    def with_design(self, design: Design) -> PreparedRun:
        """This run with ``design`` (designed elsewhere, e.g. with progress shown)."""
        self._design = design
        return self

    @cached_property
    def plants(self) -> Plants:
        """The plants the agents really drive (:class:`predsync.simulation.plants.Plants`:
        saturation, disturbance, noise, model mismatch), drawn once."""
        return Plants(self.scenario, self.steps)

    @cached_property
    def channels_ideal(self) -> bool:
        """Every channel delivers every message at its nominal delay."""
        return all(ch.ideal for ch in self.channels)

    def ideal(self) -> bool:
        """The paper's network for this run: the realization ideal, no clock offset or
        drift, counters trusted, every bound the delay (then the engines take their fast
        path)."""
        real = self.realization.ideal if self.realization_drawn else self.channels_ideal
        return (
            real
            and not self.offsets.any()
            and not self.drifts.any()
            and self.clock == "trusted"
            and bool(np.array_equal(self.tau_bar, self.tau))
        )

    @cached_property
    def clock_tracks(self) -> ClockTracks | None:
        """Every node's counter and corrected index over the run
        (:func:`predsync.simulation.alignment.clock_tracks`), when they are not the true step
        plus a constant: ``clock = "estimate"`` or a clock drift; else ``None`` (also for
        ``receive = "nominal"``, which reads no stamp: no clock enters its readings)."""
        if (self.clock != "estimate" and not self.drifts.any()) or self.receive == "nominal":
            return None
        pr = self.scenario.protocol
        return clock_tracks(
            self.scenario,
            self.realization,
            self.channels,
            self.analysis.order,
            self.clock,
            getattr(pr, "clock_window", 64),
        )

    @property
    def engine_offsets(self) -> Array:
        """The offsets the batched engine lays its steady phase out for: the scenario's
        ``c_i``, or, with :attr:`clock_tracks`, every node's corrected index minus the true
        step at the end of the run."""
        if self.receive == "nominal":  # reads no stamp: no clock enters its readings
            return np.zeros_like(self.offsets)
        tr = self.clock_tracks
        return self.offsets if tr is None else tr.reference_offsets()

    def batched_clocks(self) -> bool:
        """Whether the batched engine's selection can follow the clocks: every stamp names
        one message (stamps strictly increase; a slow clock or a stalled corrected index
        repeats one, and then only the reference engine runs)."""
        tr = self.clock_tracks
        return tr is None or tr.strictly_increasing()

    def selection(self, method: str) -> Selection:
        """Which message every receiver uses under ``method`` (computed once per method)."""
        got = self._selections.get(method)
        if got is None:
            got = select(
                self.scenario,
                self.realization,
                self.receive,
                method,
                channels=self.channels,
                offsets=self.offsets,
                tracks=self.clock_tracks,
            )
            self._selections[method] = got
        return got


def prepare(
    scenario: Scenario,
    steps: int | None = None,
    *,
    design: Design | None = None,
    realization: Realization | None = None,
    receive: str | None = None,
    send: str | None = None,
    windows: Mapping[tuple[int, int], int] | None = None,
    analysis: NetworkAnalysis | None = None,
) -> PreparedRun:
    """Resolve ``scenario`` once into what a run of ``steps`` steps needs.

    Parameters
    ----------
    scenario : Scenario
    steps : int, optional
        ``K``; default ``scenario.steps``.
    design : Design, optional
        Default: designed on first use (:func:`predsync.theory.design.design`).
    realization : Realization, optional
        Default: drawn on first use from the scenario's channels and seed
        (:func:`predsync.simulation.realization.realize`); a given one must have the
        scenario's edges and ``K + 1`` steps.
    receive, send : str, optional
        Default: the scenario's ``protocol``.
    windows : mapping, optional
        Window-size overrides ``{(j, i): w}``.
    analysis : NetworkAnalysis, optional
        The graph numbers under the design bounds, if already at hand.

    Raises
    ------
    PredsyncError
        One line naming the bad argument; ``ScenarioError`` for a cyclic graph.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> prepare(paper_example(), 10, windows={(0, 9): 3})
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: windows: 0->9 is not an edge of the scenario
    """
    if not isinstance(scenario, Scenario):
        raise PredsyncError(
            f"scenario: expected a predsync Scenario, got {type(scenario).__name__}"
        )
    try:  # ints and numpy integers, not floats or bools
        K: int | None = operator.index(scenario.steps if steps is None else steps)
    except TypeError:
        K = None
    if K is None or isinstance(steps, bool) or not 0 <= K <= MAX_STEPS:
        raise PredsyncError(f"steps: expected an integer in 0..{MAX_STEPS:,}, got {steps!r}")
    receive = check_choice(receive or scenario.protocol.receive, RECEIVE, "receive")
    send = check_choice(send or scenario.protocol.send, SEND, "send")
    for k, e in enumerate(scenario.edges):  # a Scenario built by hand skips validation
        if not (type(e.delay) is int and 1 <= e.delay <= MAX_DELAY):
            as_int(e.delay, f"edges[{k}].delay", minimum=1, maximum=MAX_DELAY, error=ScenarioError)
    channels = edge_channels(scenario)  # one line naming a bound below its delay
    if analysis is None:  # raises ScenarioError naming a cycle if the graph is not a DAG
        analysis = scenario_analysis(scenario, channels)
    if realization is not None:
        if not isinstance(realization, Realization):
            raise PredsyncError(
                "realization: expected a predsync Realization "
                f"(predsync.simulation.realization), got {type(realization).__name__}"
            )
        if realization.edges != tuple((e.source, e.target) for e in scenario.edges):
            raise PredsyncError("realization: its edges are not the scenario's (in file order)")
        if realization.steps != K:
            raise PredsyncError(
                f"realization: expected {K + 1} steps (k = 0..{K}), got {realization.steps + 1}"
            )
    return PreparedRun(
        scenario,
        K,
        analysis,
        channels,
        resolve_windows(scenario, analysis, windows),
        receive,
        send,
        realization=realization,
        design=design,
    )


def reference_only(run: PreparedRun, method: str) -> str:
    """Why only the reference engine runs ``run`` under ``method`` (``""``: both do).

    ``horizons = "adaptive"`` (exact method) re-plans the windows during the run from what
    the receivers see, node by node; and clock tracks whose stamps repeat
    (:meth:`PreparedRun.batched_clocks`) name two messages by one stamp. The batched engine
    hands both to the reference engine, as it does ``send = "shift"`` (docs/networks.md).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> run = prepare(paper_example(steps=20).with_protocol(horizons="adaptive"))
    >>> reference_only(run, "exact")[:40], reference_only(run, "propagated")
    ('horizons: "adaptive" re-plans the window', '')
    """
    if run.horizons == "adaptive" and method == "exact":
        return (
            'horizons: "adaptive" re-plans the windows during the run, node by node, which the '
            "reference engine does"
        )
    if method != "delay-free" and not run.batched_clocks():
        return (
            "clock: a step counter that repeats a value (a slow clock, or a corrected index that "
            "stalls) stamps two messages alike, which the reference engine follows"
        )
    return ""
