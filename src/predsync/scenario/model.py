"""Scenario data: agents, exosystem, delayed communication graph, protocol.

Conventions (docs/theory.md#conventions, binding):

* Node 0 is the exosystem (leader); agents are ``1..N`` in file order.
* An edge ``(j, i)`` means *agent i receives from j*; it carries a weight
  ``a_{i,j} > 0`` and an integer delay ``tau_{j,i} >= 1`` (time steps).
* The regulated output is ``e_i(k) = C_i x_i(k) + F_i v(k)``, with the agent's own
  reference map ``F_i`` (default: the exosystem's ``F``).
* With a sampling period ``dt`` (seconds), agents and the exosystem may be given in
  continuous time; ``A``, ``B`` and ``S`` are then always the exact discretizations
  (:mod:`predsync.scenario.timebase`) and the continuous models are kept beside them.
* Controllers ``u_i = K_i x_i + K_xi_i xi_i`` (or ``xhat_i`` for output feedback).

The dataclasses here only hold data. Construction from files, arrays,
python-control ``StateSpace`` objects and networkx graphs, and all validation,
live in :mod:`predsync.scenario.files`; every public constructor there validates at
the boundary and raises :class:`predsync.core.errors.ScenarioError` naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from predsync.scenario.channels import Channel, Network
from predsync.scenario.specs import GainSpec, PlantSpec
from predsync.scenario.toml_text import scenario_toml

__all__ = ["Agent", "Exosystem", "Edge", "Protocol", "Scenario"]

Array = np.ndarray


@dataclass(frozen=True, eq=False)
class Exosystem:
    """Leader ``v(k+1) = S v(k)`` with reference output ``-F v`` (eq. (2), Assumption 3).

    Attributes
    ----------
    S : (q, q) array
    F : (p, q) array
    v0 : (q,) array
    """

    S: Array
    F: Array
    v0: Array
    #: the continuous-time ``dv/dt = S_c v`` when the exosystem was given in continuous time;
    #: then ``S = expm(S_c dt)`` (:func:`predsync.scenario.timebase.discretize_exosystem`)
    S_c: Array | None = None
    #: the label of node 0 (the leader's node of a networkx graph; ``None``: none)
    name: str | None = None

    @property
    def continuous(self) -> bool:
        """Whether the exosystem was given in continuous time (``S_c``)."""
        return self.S_c is not None

    @property
    def q(self) -> int:
        """Exosystem dimension."""
        return int(self.S.shape[0])

    @property
    def p(self) -> int:
        """Number of regulated outputs."""
        return int(self.F.shape[0])


@dataclass(frozen=True, eq=False)
class Agent:
    """Agent ``x(k+1) = A x + B u``, ``y = C x`` (eq. (1)), with optional gains.

    ``K`` and ``L`` are ``None`` when they are to be designed
    (:func:`predsync.theory.design.design`). ``x0``, ``xi0`` and ``xhat0`` default to zeros.
    ``clock_offset`` ``c_i``: the agent's step counter reads ``k + c_i`` at true step ``k``
    (docs/networks.md); ``clock_drift`` (ppm): the counter also slips one step every
    ``1e6 / |clock_drift|`` steps, ahead for a positive drift, behind for a negative one
    (docs/networks.md#aligned-step-counters).

    ``F`` is the agent's reference map ``F_i`` (``e_i = C_i x_i + F_i v``; ``None``: the
    exosystem's ``F``). ``A_c``, ``B_c`` hold the continuous-time model
    ``dx/dt = A_c x + B_c u`` when the agent was given in continuous time; ``A``, ``B`` are
    then its zero-order-hold discretization on the scenario's ``dt``
    (:func:`predsync.scenario.timebase.zoh`), recomputed by
    :func:`predsync.scenario.checks.validate`.

    """

    A: Array
    B: Array
    C: Array
    K: Array | None = None
    L: Array | None = None
    x0: Array | None = None
    xi0: Array | None = None
    xhat0: Array | None = None
    name: str | None = None
    F: Array | None = None
    A_c: Array | None = None
    B_c: Array | None = None
    clock_offset: int = 0
    clock_drift: float = 0.0
    #: how this agent's missing gains are designed (weights, poles; docs/scenario-format.md)
    gains: GainSpec | None = None
    #: the plant it really drives when that is not the model (docs/engine.md#plants)
    plant: PlantSpec | None = None

    @property
    def continuous(self) -> bool:
        """Whether the agent was given in continuous time (``A_c``, ``B_c``)."""
        return self.A_c is not None

    def __repr__(self) -> str:
        def dim(M: Array | None, axis: int) -> str:
            return "?" if M is None else str(np.shape(M)[axis])

        A = self.A if self.A is not None else self.A_c
        B = self.B if self.B is not None else self.B_c
        bits = [f"n = {dim(A, 0)}, m = {dim(B, 1)}, p = {dim(self.C, 0)}"]
        if self.continuous:
            bits.append("continuous")
        given = [k for k in ("K", "L", "F") if getattr(self, k) is not None]
        if given:
            bits.append(f"{', '.join(given)} given")
        if self.gains is not None:
            bits.append("design " + ", ".join(self.gains.given()))
        if self.plant is not None:
            bits.append("plant " + ", ".join(self.plant.given()))
        if self.clock_offset:
            bits.append(f"clock offset {self.clock_offset:+d}")
        name = "" if self.name is None else f" {self.name!r}"
        return f"<Agent{name}: {'; '.join(bits)}>"

    @property
    def n(self) -> int:
        """State dimension ``n_i``."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Input dimension ``m_i``."""
        return int(self.B.shape[1])

    @property
    def p(self) -> int:
        """Output dimension ``p``."""
        return int(self.C.shape[0])


@dataclass(frozen=True)
class Edge:
    """Directed edge ``j -> i`` (agent ``i`` receives from ``j``), ``a_{i,j}``, ``tau_{j,i}``.

    ``channel`` (:class:`predsync.scenario.channels.Channel`): jitter, loss, mismatch and the design
    bound of the edge (``None``: the ``[network]`` defaults, else the ideal network).
    ``delay_s``: the delay in seconds as given when it is not a whole number of periods
    (``delay`` is then its rounding); a channel drawn in seconds starts from it
    (docs/time.md#physical-channels).
    """

    source: int
    target: int
    delay: int
    weight: float = 1.0
    channel: Channel | None = None
    delay_s: float | None = None


@dataclass(frozen=True)
class Protocol:
    """Protocol settings: coupling gain ``beta`` (``None``: chosen), controller type,
    and the LQR weights used when gains are designed (``Q = q_weight I``, ``R = r_weight I``).
    ``gain_method`` is ``"lqr"`` or ``"place"`` (poles at ``poles`` radius, see design).
    ``receive`` (``freshest``, ``playout``, ``nominal``) and ``send`` (``full``, ``shift``):
    how agents use and send messages over a real network (docs/networks.md).
    ``clock`` (``trusted``, ``estimate``): whether an agent trusts its step counter or aligns
    it to the exosystem's from the stamps it receives, forgetting what it saw
    ``clock_window`` steps ago (docs/networks.md#aligned-step-counters). ``horizons``
    (``fixed``, ``adaptive``): whether a receiver that sees ages beyond an edge's bound for
    more than ``adapt_after`` steps in a row raises it
    (docs/networks.md#horizons-re-planned-online).
    """

    beta: float | None = None
    controller: str = "state"
    q_weight: float = 1.0
    r_weight: float = 1.0
    gain_method: str = "lqr"
    receive: str = "freshest"
    send: str = "full"
    clock: str = "trusted"
    horizons: str = "fixed"
    clock_window: int = 64
    adapt_after: int = 3


@dataclass(frozen=True, eq=False)
class Scenario:
    """A complete scenario: exosystem, agents ``1..N``, edges, protocol, horizon ``K``.

    Attributes
    ----------
    name : str
    steps : int
        ``K``: states are simulated at ``k = 0..K``.
    exosystem : Exosystem
    agents : tuple of Agent
        ``agents[i-1]`` is agent ``i``.
    edges : tuple of Edge
    protocol : Protocol
    dt : float or None
        The sampling period in seconds (``None``: time is counted in steps only).
    network : Network or None
        The ``[network]`` section: seed and default channel (docs/networks.md).
    """

    name: str
    steps: int
    exosystem: Exosystem
    agents: tuple[Agent, ...]
    edges: tuple[Edge, ...]
    protocol: Protocol = field(default_factory=Protocol)
    dt: float | None = None
    network: Network | None = None

    @property
    def N(self) -> int:
        """Number of agents."""
        return len(self.agents)

    def __repr__(self) -> str:
        """One line: name, size, delays, span, network (``print(scenario)`` too).

        Examples
        --------
        >>> from predsync.scenario.builtin import paper_example
        >>> paper_example()  # doctest: +NORMALIZE_WHITESPACE
        <Scenario 'paper-example': N = 4 agents (n = 3), q = 2, p = 1; 7 edges, delays 3..12
        steps; K = 300 steps; the ideal network>
        """
        try:
            ns = sorted({a.n for a in self.agents})
            n = f"n = {ns[0]}" if len(ns) == 1 else f"n = {ns[0]}..{ns[-1]}"
            cont = sum(a.continuous for a in self.agents)
            size = f"N = {self.N} agents ({n}{f', {cont} continuous' if cont else ''})"
            dims = f"q = {self.q}, p = {self.p}"
        except (AttributeError, IndexError, TypeError):  # a scenario built by hand, unchecked
            size, dims = f"N = {len(self.agents)} agents", "unchecked"
        delays = [e.delay for e in self.edges]
        span = f"{min(delays)}..{max(delays)}" if delays else "-"
        span = span if len(set(delays)) > 1 else str(delays[0]) if delays else span
        K = f"K = {self.steps} steps"
        if self.dt is not None:
            K += f" of dt = {self.dt:g} s ({self.steps * self.dt:.4g} s)"
        chans = sum(e.channel is not None for e in self.edges)
        offs = sum(bool(a.clock_offset) for a in self.agents)
        if self.network is None and not chans and not offs:
            net = "the ideal network"
        else:
            net = "a real network" + (f" (seed {self.network.seed})" if self.network else "")
            if chans:
                net += f", channels on {chans} edge{'s' if chans != 1 else ''}"
            if offs:
                net += f", {offs} clock offset{'s' if offs != 1 else ''}"
        plants = sum(a.plant is not None for a in self.agents)
        extra = f"; {plants} plant{'s' if plants != 1 else ''} not the model" if plants else ""
        return (
            f"<Scenario {self.name!r}: {size}, {dims}; {len(self.edges)} edges, delays {span} "
            f"steps; {K}; {net}{extra}>"
        )

    @property
    def q(self) -> int:
        """Exosystem dimension."""
        return self.exosystem.q

    @property
    def p(self) -> int:
        """Regulated output dimension."""
        return self.exosystem.p

    def labels(self) -> dict[int, str]:
        """The nodes' labels ``{node: label}``: node 0 by the exosystem's ``name``, agents by
        theirs; nodes without a label are left out.

        Examples
        --------
        >>> from predsync.scenario.builtin import paper_example
        >>> paper_example().labels()
        {}
        """
        out = {} if self.exosystem.name is None else {0: str(self.exosystem.name)}
        out.update({i: str(a.name) for i, a in enumerate(self.agents, 1) if a.name is not None})
        return out

    def edge_text(self, j: int, i: int) -> str:
        """``j -> i``, with the labels after it when the nodes have any: ``1 -> 3 (a -> c)``."""
        from predsync.scenario.graph import path_text

        return path_text([j, i], self.labels())

    def reference_map(self, i: int) -> Array:
        """``F_i`` of agent ``i``: its own ``F``, else the exosystem's."""
        F = self.agent(i).F
        return self.exosystem.F if F is None else F

    def agent(self, i: int) -> Agent:
        """Agent ``i`` (1-based, as in the paper)."""
        if not 1 <= i <= self.N:
            raise IndexError(f"agent index {i} not in 1..{self.N}")
        return self.agents[i - 1]

    def edge_dict(self) -> dict[tuple[int, int], Edge]:
        """Edges keyed by ``(j, i)``."""
        return {(e.source, e.target): e for e in self.edges}

    def delays(self) -> dict[tuple[int, int], int]:
        """``{(j, i): tau_{j,i}}``."""
        return {(e.source, e.target): e.delay for e in self.edges}

    def weights(self) -> dict[tuple[int, int], float]:
        """``{(j, i): a_{i,j}}``."""
        return {(e.source, e.target): e.weight for e in self.edges}

    def in_edges(self, i: int) -> list[Edge]:
        """Edges into node ``i``, ordered by source."""
        return sorted((e for e in self.edges if e.target == i), key=lambda e: e.source)

    def out_edges(self, i: int) -> list[Edge]:
        """Edges out of node ``i``, ordered by target."""
        return sorted((e for e in self.edges if e.source == i), key=lambda e: e.target)

    def adjacency(self) -> Array:
        """Weighted adjacency ``A`` in R^{(N+1)x(N+1)}, ``A[i, j] = a_{i,j}`` (Section 2)."""
        a = np.zeros((self.N + 1, self.N + 1))
        for e in self.edges:
            a[e.target, e.source] = e.weight
        return a

    def laplacian(self) -> Array:
        """Laplacian ``L = D - A`` with node 0 first; its lower-right block is ``H + D_0``."""
        a = self.adjacency()
        return np.diag(a.sum(axis=1)) - a

    def with_protocol(self, **changes) -> Scenario:
        """A copy with protocol fields changed (e.g. ``beta=0.3``)."""
        return replace(self, protocol=replace(self.protocol, **changes))

    def with_edges(self, edges) -> Scenario:
        """A copy with another edge list."""
        return replace(self, edges=tuple(edges))

    def with_steps(self, steps: int) -> Scenario:
        """A copy with another horizon ``K``."""
        return replace(self, steps=int(steps))

    def to_toml(self) -> str:
        """The scenario as TOML text, format version 1
        (:func:`predsync.scenario.toml_text.scenario_toml`).

        ``loads_scenario(sc.to_toml())`` gives the same scenario back exactly. The fields are
        written as they are: a scenario built by hand, field by field, is validated when it is
        read back, or before it is written by :func:`predsync.scenario.files.dump_scenario`.
        """
        return scenario_toml(self)
