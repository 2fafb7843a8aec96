"""A vehicle platoon: eight heterogeneous cars in continuous time over V2V links with delays.

The example of docs/platoon.md, built the way a control engineer would build it, with
python-control systems and a networkx graph (:func:`platoon_scenario` calls
:func:`predsync.scenario.interop.from_control`); ``scenarios/platoon.toml`` holds the same scenario
(a test checks it).

**Vehicles** (the common third-order longitudinal model: Ploeg et al. 2011, 2014; Rajamani,
*Vehicle Dynamics and Control*, 2012): car ``i`` has position ``p_i``, speed ``v_i`` and
acceleration ``a_i`` with a first-order engine/driveline lag ``tau_i``,

    p_i' = v_i,    v_i' = a_i,    a_i' = (u_i / m_i - a_i) / tau_i,

``u_i`` the commanded longitudinal force (kN) and ``m_i`` the mass (t), so ``u_i / m_i`` is
the commanded acceleration. Lags ``0.1..0.6 s`` and masses ``1.2..2.5 t`` differ per car.

**Coordinates.** Speeds are deviations from the cruise speed ``V`` and positions are
measured from each car's own position at engagement (odometry in the frame moving at
``V``): at ``t = 0`` every state is zero and the platoon is in formation. That makes the
paper's zero prehistory (no message before ``t = 0``) say "cruise where you are", which is
what a car without news should do (docs/platoon.md#coordinates says why road coordinates
would not).

**Leader** (node 0, a linear autonomous exosystem in continuous time, ``q = 8``):
``v = [s_L, c_1, s_1, c_2, s_2, g_c, g_s, 1]`` with the leader's speed
``V + c_1 - c_2`` (``c_j = A cos(omega_j t)``: a beat of two modes that starts from
cruise, ``omega_1 = 2 pi / 8 s``, ``omega_2 = 2 pi / 10 s``) and the gap mode
``g_c = cos(omega_g t)``.

**Spacing** (constant spacing, per-agent references ``F_i``): the desired gap (rear bumper
of the predecessor to front bumper) is ``d(t) = d_0 + d_1 (1 - cos(omega_g t))``: the
platoon opens its gaps from 8 m to 10 m and closes them again (room for a merging car)
within the run. Car ``i``'s slot is ``i (d(t) - d_0)`` behind where it would be at constant
gaps, so ``e_i = s_i - s_L + i d_1 (1 - g_c)``: ``F_i = [-1, 0, 0, 0, 0, -i d_1, 0, i d_1]``.

**Network**: leader-plus-predecessor (a DAG): every car hears the leader (62..175 ms,
growing along the string) and its predecessor (38..100 ms); the delays are given in
seconds and rounded up to whole sampling periods of ``dt = 10 ms``.

**Real V2V networks** (docs/platoon.md#networks): :data:`V2V_NETWORKS` are the platoon's
jitter and loss variants (:class:`V2VNetwork`, times in seconds, whole periods of ``dt``);
``platoon_scenario(network=...)`` puts one on every link, and ``scenarios/platoon_v2v.toml``
is the first of them as a file.

Examples
--------
>>> sc = platoon_scenario()
>>> sc.N, sc.q, sc.dt, sc.steps, sc.delays()[(0, 8)], sc.agent(3).name
(8, 8, 0.01, 4000, 18, 'car3')
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "PlatoonSpec",
    "V2VNetwork",
    "V2V_NETWORKS",
    "MEASURED_NETWORKS",
    "vehicle",
    "leader_exosystem",
    "reference_maps",
    "placed_gains",
    "platoon_scenario",
    "platoon_toml",
    "motion",
    "metrics",
    "spacing_table",
]


@dataclass(frozen=True)
class PlatoonSpec:
    """The numbers of the platoon example (docs/platoon.md); lengths in m, times in s."""

    #: sampling period (s) and duration of the run (s)
    dt: float = 0.01
    duration: float = 40.0
    #: cruise speed V (m/s): speeds are deviations from it
    cruise_speed: float = 25.0
    #: engine/driveline lags tau_i (s) and masses m_i (t) of cars 1..8
    lags: tuple[float, ...] = (0.1, 0.3, 0.5, 0.2, 0.6, 0.4, 0.25, 0.45)
    masses: tuple[float, ...] = (1.5, 1.2, 2.0, 1.8, 2.5, 1.4, 1.6, 2.2)
    #: vehicle lengths (m) of the leader and cars 1..8
    lengths: tuple[float, ...] = (4.6, 4.2, 4.9, 4.5, 5.1, 4.3, 4.7, 4.4, 4.8)
    #: desired gap d(t) = gap + gap_change (1 - cos(2 pi t / gap_period))
    gap: float = 8.0
    gap_change: float = 1.0
    gap_period: float = 40.0
    #: the leader's speed deviation A (cos(2 pi t / P_1) - cos(2 pi t / P_2))
    speed_amplitude: float = 1.5
    speed_periods: tuple[float, float] = (8.0, 10.0)
    #: V2V delays (s): leader -> car i, and car i-1 -> car i (i = 2..8)
    leader_delays: tuple[float, ...] = (0.062, 0.078, 0.095, 0.111, 0.127, 0.144, 0.16, 0.175)
    predecessor_delays: tuple[float, ...] = (0.045, 0.08, 0.038, 0.1, 0.057, 0.092, 0.066)
    rounding: str = "ceil"
    #: every car's closed-loop poles (rad/s) under u = K x: the gains are placed so that the
    #: cars, different as they are, respond alike (K from control.place, u = -K x there)
    closed_loop_poles: tuple[float, ...] = (-1.0, -1.5, -2.0)

    @property
    def N(self) -> int:
        """Number of cars."""
        return len(self.lags)

    @property
    def steps(self) -> int:
        """``K = duration / dt``."""
        return int(round(self.duration / self.dt))

    def omegas(self) -> tuple[float, float, float]:
        """``(omega_1, omega_2, omega_g)`` in rad/s."""
        p1, p2 = self.speed_periods
        return 2 * np.pi / p1, 2 * np.pi / p2, 2 * np.pi / self.gap_period

    def start_positions(self) -> np.ndarray:
        """Positions ``p_i(0)`` of the front bumpers (leader = 0) in formation at gap ``d_0``."""
        L = np.asarray(self.lengths, float)
        out = np.zeros(self.N + 1)
        for i in range(1, self.N + 1):
            out[i] = out[i - 1] - L[i - 1] - self.gap
        return out


def _periods(seconds: float, dt: float, where: str) -> int:
    """``seconds`` (``>= 0``) as a whole number of periods ``dt``: the rule of every key in
    seconds, :func:`predsync.scenario.timebase.delay_steps` with ``minimum=0``, no rounding."""
    from predsync.scenario.timebase import delay_steps

    what = where.replace("_", " ")
    return delay_steps(seconds, dt, key=where, minimum=0, what=what, steps_key=where)


@dataclass(frozen=True)
class V2VNetwork:
    """One real V2V network on every link of the platoon (docs/platoon.md#networks).

    Times in seconds, whole sampling periods: ``jitter_s`` is the largest extra delay (uniform
    over ``0, dt, ..., jitter_s``, per message), ``loss`` the Bernoulli loss probability per
    message, ``burst`` the Gilbert--Elliott chain ``(p_good_to_bad, p_bad_to_good)`` per
    message, ``margin_s`` the design's slack for lost messages. The design bound is
    ``tau_bar = tau + jitter + margin``; with ``design_jitter_s`` the design assumes that much
    jitter instead (``tau_bar = tau + design_jitter + margin``, a bound the channel exceeds).

    Examples
    --------
    >>> net = V2V_NETWORKS[0]
    >>> net.channel(0.01).given()
    {'jitter': 3, 'loss': 0.1, 'margin': 6}
    >>> sc = platoon_scenario(network=net)
    >>> [e.delay for e in sc.edges[:2]], sc.network.seed
    ([7, 8], 0)
    """

    key: str
    title: str
    jitter_s: float
    loss: float = 0.0
    margin_s: float = 0.0
    burst: tuple[float, float] | None = None
    design_jitter_s: float | None = None
    seed: int = 0
    #: the emulated loss level (%) of the shipped Cyclone DDS measurement whose fitted
    #: channel every link has on top of its delay (docs/traces.md); ``None``: illustrative
    measured: int | None = None
    #: the design bound at this quantile of each link's latency (measured channels)
    bound_quantile: float | None = None

    def channel(self, dt: float) -> Any:
        """The ``[network]`` default channel (steps of ``dt``); a measured network's loss
        model (its latencies are per link, :func:`with_network`)."""
        from predsync.scenario.channels import Burst, Channel

        if self.measured is not None:
            from predsync.scenario.measurement import fitted_channel

            ch = fitted_channel(self.measured)
            return Channel(loss=ch.loss, burst=ch.burst,
                           margin=_periods(self.margin_s, dt, "margin") or None)  # fmt: skip
        return Channel(
            jitter=_periods(self.jitter_s, dt, "jitter") or None,
            loss=self.loss or None,
            burst=None if self.burst is None else Burst(*self.burst),
            margin=_periods(self.margin_s, dt, "margin") or None,
        )

    def bound_spread(self, dt: float) -> int | None:
        """``tau_bar - tau`` of every link when the design assumes ``design_jitter_s``
        (``None``: the bound covers the channel's jitter)."""
        if self.design_jitter_s is None:
            return None
        return _periods(self.design_jitter_s, dt, "design_jitter") + _periods(
            self.margin_s, dt, "margin"
        )


#: the platoon's real-network variants (docs/platoon.md#networks): illustrative V2V figures
#: at dt = 10 ms; the first two within the design bound, the last two beyond it
V2V_NETWORKS: tuple[V2VNetwork, ...] = (
    V2VNetwork(
        "v2v10",
        "jitter 0–30 ms, 10 % loss; bound covers 6 losses in a row",
        jitter_s=0.03,
        loss=0.1,
        margin_s=0.06,
    ),
    V2VNetwork(
        "v2v20",
        "jitter 0–30 ms, 20 % loss; bound covers 8 losses in a row",
        jitter_s=0.03,
        loss=0.2,
        margin_s=0.08,
    ),
    V2VNetwork(
        "burst",
        "Gilbert–Elliott bursts (mean 100 ms) + 5 % loss, jitter 0–30 ms; bound covers 3 losses",
        jitter_s=0.03,
        loss=0.05,
        margin_s=0.03,
        burst=(0.02, 0.1),
    ),
    V2VNetwork(
        "jitter50",
        "jitter 0–50 ms against a design for 0–20 ms",
        jitter_s=0.05,
        design_jitter_s=0.02,
    ),
)

#: the platoon over a measured channel (docs/platoon.md#over-a-measured-channel): every link
#: has, on top of its delay, the latency and loss fitted from the shipped Cyclone DDS
#: measurement (docs/traces.md) at an emulated loss level, and its bound at a latency quantile
MEASURED_NETWORKS: tuple[V2VNetwork, ...] = (
    V2VNetwork(
        "dds10",
        "Cyclone DDS measured, 10 % emulated loss; bound at the 99 % latency quantile",
        jitter_s=0.0,
        measured=10,
        bound_quantile=0.99,
    ),
    V2VNetwork(
        "dds20",
        "Cyclone DDS measured, 20 % emulated loss; bound at the 99 % latency quantile",
        jitter_s=0.0,
        measured=20,
        bound_quantile=0.99,
    ),
)


def vehicle(lag: float, mass: float, name: str | None = None) -> Any:
    """The third-order longitudinal model as a continuous-time ``control.StateSpace``.

    States ``[p, v, a]``, input the force command ``u`` (kN), output the position ``p``.

    Examples
    --------
    >>> car = vehicle(0.5, 2.0)
    >>> car.isctime(), car.A[2].tolist(), car.B[:, 0].tolist()
    (True, [0.0, 0.0, -2.0], [0.0, 0.0, 1.0])
    """
    import control

    A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / lag]]
    B = [[0.0], [0.0], [1.0 / (mass * lag)]]
    kw = {} if name is None else {"name": name}
    return control.ss(A, B, [[1.0, 0.0, 0.0]], [[0.0]], **kw)


def leader_exosystem(spec: PlatoonSpec | None = None) -> tuple[Any, np.ndarray]:
    """The leader as a continuous-time ``StateSpace`` (output ``s_L``) and ``v(0)``."""
    import control

    spec = spec or PlatoonSpec()
    w1, w2, wg = spec.omegas()
    S = np.zeros((8, 8))
    S[0, 1], S[0, 3] = 1.0, -1.0  # s_L' = c_1 - c_2
    S[1, 2], S[2, 1] = -w1, w1  # c_1 = A cos(w1 t), s_1 = A sin(w1 t)
    S[3, 4], S[4, 3] = -w2, w2
    S[5, 6], S[6, 5] = -wg, wg  # g_c = cos(wg t)
    C = np.zeros((1, 8))
    C[0, 0] = 1.0
    A = spec.speed_amplitude
    v0 = np.array([0.0, A, 0.0, A, 0.0, 1.0, 0.0, 1.0])
    return control.ss(S, np.zeros((8, 1)), C, [[0.0]]), v0


def reference_maps(spec: PlatoonSpec | None = None) -> list[list[list[float]]]:
    """``F_i = [-1, 0, 0, 0, 0, -i d_1, 0, i d_1]``: car ``i``'s slot (module docstring)."""
    spec = spec or PlatoonSpec()
    d1 = spec.gap_change
    return [[[-1.0, 0.0, 0.0, 0.0, 0.0, -i * d1, 0.0, i * d1]] for i in range(1, spec.N + 1)]


def platoon_scenario(spec: PlatoonSpec | None = None, network: V2VNetwork | None = None) -> Any:
    """The platoon as a :class:`~predsync.scenario.model.Scenario`, from python-control and
    networkx.

    Parameters
    ----------
    spec : PlatoonSpec, optional
        Default: the example of docs/platoon.md.
    network : V2VNetwork, optional
        A real V2V network on every link (default: the ideal network of the paper).
    """
    import networkx as nx

    from predsync.scenario.interop import from_control

    spec = spec or PlatoonSpec()
    cars = {f"car{i}": vehicle(spec.lags[i - 1], spec.masses[i - 1]) for i in range(1, spec.N + 1)}
    G: nx.DiGraph[str] = nx.DiGraph()
    for i in range(1, spec.N + 1):
        G.add_edge("leader", f"car{i}", latency=spec.leader_delays[i - 1], link="V2V")
        if i > 1:
            G.add_edge(f"car{i - 1}", f"car{i}", latency=spec.predecessor_delays[i - 2])
    leader, v0 = leader_exosystem(spec)
    F = reference_maps(spec)
    K = placed_gains(spec)
    sc = from_control(
        cars,
        G,
        exosystem=leader,
        v0=v0,
        leader="leader",
        delay="latency",
        delay_unit="s",
        rounding=spec.rounding,
        dt=spec.dt,
        options={f"car{i}": {"F": F[i - 1], "K": K[i - 1]} for i in range(1, spec.N + 1)},
        gain_convention="control",
        steps=spec.steps,
        name="platoon" if network is None else f"platoon-{network.key}",
    )
    return sc if network is None else with_network(sc, network, spec)


def with_network(scenario: Any, network: V2VNetwork, spec: PlatoonSpec | None = None) -> Any:
    """``scenario`` with ``network`` on every link: the ``[network]`` defaults and seed, and a
    per-edge ``bound`` when the design assumes less jitter than the channel has. A measured
    network gives each link the fitted latency table shifted by the link's given delay
    (``latency_quantiles_s``, drawn in seconds) and its ``bound_quantile``."""
    from dataclasses import replace

    from predsync.scenario.channels import Channel, Network

    dt = scenario.dt
    spread = network.bound_spread(dt)
    edges = scenario.edges
    if spread is not None:
        edges = tuple(replace(e, channel=Channel(bound=e.delay + spread)) for e in edges)
    if network.measured is not None:
        from predsync.scenario.measurement import fitted_channel

        spec = spec or PlatoonSpec()
        table = np.asarray(fitted_channel(network.measured).latency_quantiles_s)
        given = {(0, i): spec.leader_delays[i - 1] for i in range(1, spec.N + 1)} | {
            (i - 1, i): spec.predecessor_delays[i - 2] for i in range(2, spec.N + 1)
        }
        edges = tuple(
            replace(e, channel=Channel(
                latency_quantiles_s=tuple(float(x) for x in given[(e.source, e.target)] + table),
                bound_quantile=network.bound_quantile))
            for e in edges
        )  # fmt: skip
    return replace(
        scenario,
        edges=edges,
        network=Network(seed=network.seed, defaults=network.channel(dt)),
    )


def placed_gains(spec: PlatoonSpec | None = None) -> list[np.ndarray]:
    """python-control's ``K`` (``u = -K x``) placing car ``i``'s discretized closed loop at
    ``exp(p dt)`` for the poles ``p`` of ``spec.closed_loop_poles``."""
    import control

    from predsync.scenario.timebase import zoh

    spec = spec or PlatoonSpec()
    poles = np.exp(np.asarray(spec.closed_loop_poles, float) * spec.dt)
    out = []
    for lag, mass in zip(spec.lags, spec.masses, strict=True):
        car = vehicle(lag, mass)
        A, B = zoh(car.A, car.B, spec.dt)
        out.append(np.asarray(control.place(A, B, poles)))
    return out


# --------------------------------------------------------------------------- physics


def motion(result: Any, spec: PlatoonSpec | None = None, *, fine: bool = False) -> dict[str, Any]:
    """Positions, speeds, accelerations, gaps and spacing errors of a platoon run.

    Parameters
    ----------
    result : SimulationResult
        A run of :func:`platoon_scenario` (states recorded).
    spec : PlatoonSpec, optional
    fine : bool
        On the inter-sample grid (``simulate(..., intersample=M)``) instead of the samples.

    Returns
    -------
    dict
        ``time`` (s); ``position``, ``speed`` (m/s), ``acceleration`` (m/s^2), each
        ``(T, N + 1)`` with the leader in column 0; ``gap`` and ``spacing_error`` (m),
        ``(T, N)`` (car ``i`` in column ``i - 1``: the gap in front of it); ``desired_gap``.
    """
    spec = spec or PlatoonSpec()
    w1, w2, wg = spec.omegas()
    if fine:
        src = result.intersample
        if src is None:
            raise ValueError("motion(fine=True): the run has no intersample data")
        t, v, xs = src.time, src.v, src.x
    else:
        t, v, xs = result.time, result.v, result.x
    if xs is None:
        raise ValueError("motion: the states were not recorded")
    X = np.stack([np.asarray(x, float) for x in xs], axis=1)  # (T, N, 3)
    V = spec.cruise_speed
    pos = np.concatenate([v[:, :1], X[:, :, 0]], axis=1) + spec.start_positions()
    speed = V + np.concatenate([(v[:, 1] - v[:, 3])[:, None], X[:, :, 1]], axis=1)
    acc = np.concatenate([(-w1 * v[:, 2] + w2 * v[:, 4])[:, None], X[:, :, 2]], axis=1)
    L = np.asarray(spec.lengths, float)
    gap = pos[:, :-1] - L[None, :-1] - pos[:, 1:]
    desired = spec.gap + spec.gap_change * (1.0 - v[:, 5])
    return {
        "time": np.asarray(t, float),
        "position": pos,
        "speed": speed,
        "acceleration": acc,
        "gap": gap,
        "desired_gap": desired,
        "spacing_error": gap - desired[:, None],
    }


def metrics(result: Any, spec: PlatoonSpec | None = None) -> dict[str, Any]:
    """The platoon's numbers for one run (docs/platoon.md#metrics).

    ``peak_spacing_error`` per car (``max_t |gap_i - d(t)|``) and its maximum;
    ``rms_spacing_error`` over cars and time; ``string_ratio`` = ``max_{i >= 2} peak_i /
    peak_{i-1}`` (``<= 1``: no car's peak error exceeds its predecessor's) and
    ``last_to_first`` = ``peak_N / peak_1``; ``smallest_gap`` (m) with the car and the time;
    ``peak_acceleration`` of the cars (m/s^2).
    """
    spec = spec or PlatoonSpec()
    mo = motion(result, spec)
    err = mo["spacing_error"]
    peak = np.abs(err).max(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = peak[1:] / peak[:-1]
    k, car = np.unravel_index(int(np.argmin(mo["gap"])), mo["gap"].shape)
    return {
        "peak_spacing_error": [float(x) for x in peak],
        "max_peak_spacing_error": float(peak.max()),
        "rms_spacing_error": float(np.sqrt(np.mean(err**2))),
        "string_ratios": [float(x) for x in ratios],
        "string_ratio": float(np.max(ratios)) if ratios.size else float("nan"),
        "last_to_first": float(peak[-1] / peak[0]) if peak[0] > 0 else float("inf"),
        "smallest_gap": float(mo["gap"][k, car]),
        "smallest_gap_car": int(car) + 1,
        "smallest_gap_time": float(mo["time"][k]),
        "peak_acceleration": float(np.abs(mo["acceleration"][:, 1:]).max()),
    }


def spacing_table(rows: Sequence[dict[str, Any]]) -> str:
    """The per-method table that ``predsync reproduce platoon`` prints."""
    from predsync.core.text import format_table

    cols = [
        ("method", "method"),
        ("max_peak_spacing_error", "peak |gap - d| (m)"),
        ("rms_spacing_error", "RMS (m)"),
        ("string_ratio", "string ratio"),
        ("last_to_first", "peak_N/peak_1"),
        ("gap", "smallest gap (m)"),
        ("peak_acceleration", "peak |a| (m/s^2)"),
    ]
    shown = [dict(r, gap=f"{r['smallest_gap']:.3f} (car {r['smallest_gap_car']})") for r in rows]
    return format_table(shown, cols)


def platoon_toml(spec: PlatoonSpec | None = None, network: V2VNetwork | None = None) -> str:
    """``scenarios/platoon.toml``: the scenario of :func:`platoon_scenario` as a commented file,
    with the delays in seconds (``delay_s``, ``rounding``) as they were given; with
    ``network`` (``scenarios/platoon_v2v.toml``: ``V2V_NETWORKS[0]``) also its ``[network]``
    section and per-edge bounds.

    ``loads_scenario(platoon_toml())`` equals :func:`platoon_scenario` exactly (a test checks
    it, and that the shipped files are this text).
    """
    from predsync.scenario.channels import channel_to_toml
    from predsync.scenario.toml_text import fmt_float, fmt_matrix, fmt_vector

    spec = spec or PlatoonSpec()
    sc = platoon_scenario(spec, network)
    exo = sc.exosystem
    w1, w2, wg = spec.omegas()
    what = "delayed V2V links" if network is None else "jittery, lossy V2V links"
    out = [
        f"# A platoon of 8 heterogeneous cars in continuous time over {what}",
        "# (docs/platoon.md). Generated by predsync.platoon.platoon_toml(); the same scenario as",
        "# predsync.platoon.platoon_scenario(), which builds it from python-control systems and a",
        "# networkx graph. Vehicle model (Ploeg et al.; Rajamani): p' = v, v' = a,",
        "# a' = (u / m - a) / tau: u the force command (kN), m the mass (t), tau the lag (s).",
        "# Positions from each car's place at engagement, speeds from the cruise speed 25 m/s.",
        "version = 1",
        f'name = "{sc.name}"',
        f"steps = {sc.steps}                    # {spec.duration:g} s",
        f"dt = {fmt_float(sc.dt)}                     # sampling period, seconds",
        f'rounding = "{spec.rounding}"               # delays in seconds round up to whole periods',
        "",
        "[exosystem]",
        "# v = [s_L, c1, s1, c2, s2, g_c, g_s, 1]: the leader's position s_L (speed V + c1 - c2),",
        f"# c1 = {spec.speed_amplitude:g} cos({w1:.6g} t), c2 = {spec.speed_amplitude:g} "
        f"cos({w2:.6g} t), g_c = cos({wg:.6g} t) (the gap mode),",
        "# and a constant; F is the leader's position (every car has its own F below)",
        f'name = "{exo.name}"                  # the leader\'s node of the graph',
        "continuous = true",
        fmt_matrix("S", exo.S_c),
        fmt_matrix("F", exo.F),
        "v0 = " + fmt_vector(exo.v0),
    ]
    for i, ag in enumerate(sc.agents, 1):
        out += [
            "",
            f"[[agents]]  # car {i}: lag {spec.lags[i - 1]:g} s, mass {spec.masses[i - 1]:g} t",
            f'name = "{ag.name}"',
            "continuous = true",
            fmt_matrix("A", ag.A_c),
            fmt_matrix("B", ag.B_c),
            fmt_matrix("C", ag.C),
            "# K places the discretized closed loop at exp(p dt), p = "
            + ", ".join(f"{p:g}" for p in spec.closed_loop_poles)
            + " rad/s (u = K x + K_xi xi)",
            fmt_matrix("K", ag.K),
            f"# slot: s_L - {i} d_1 (1 - g_c), gaps d(t) = {spec.gap:g} m + {spec.gap_change:g} m "
            "(1 - g_c)",
            fmt_matrix("F", ag.F),
        ]
    delays = {(0, i): spec.leader_delays[i - 1] for i in range(1, spec.N + 1)} | {
        (i - 1, i): spec.predecessor_delays[i - 2] for i in range(2, spec.N + 1)
    }
    names = {0: "leader", **{i: f"car{i}" for i in range(1, spec.N + 1)}}
    for k, e in enumerate(sc.edges):
        d = delays[(e.source, e.target)]
        out += [
            "",
            f"[[edges]]  # edges[{k}]: {names[e.source]} -> {names[e.target]}, {d * 1e3:g} ms "
            f"-> {e.delay} steps",
            f"from = {e.source}",
            f"to = {e.target}",
            f"delay_s = {fmt_float(d)}",
            *channel_to_toml(e.channel),
        ]
    if network is not None:
        ch = sc.network.defaults
        ms = round(spec.dt * 1e3, 9)
        rule = (
            "tau_bar = delay + jitter + margin"
            if network.design_jitter_s is None
            else "each edge's bound (the design's jitter, less than the channel's)"
        )
        out += [
            "",
            "[network]",
            f"# {network.title}",
            "# (illustrative V2V figures: docs/platoon.md#networks). The jitter in whole",
            f"# periods of dt = {ms:g} ms; the design bound is {rule}.",
            f"seed = {sc.network.seed}",
        ]
        seconds = {  # the margin written as the seconds it was given in; the jitter in
            # whole periods (jitter_s would be drawn in seconds, docs/time.md)
            "margin": f"margin_s = {fmt_float(network.margin_s)}",
        }
        notes = {
            "jitter": f"  # extra delay uniform in 0..{ch.jitter} periods: 0-{ch.jitter * ms:g} ms",
            "loss": "  # Bernoulli loss per message",
            "margin": f"  # the bound tolerates {ch.margin} lost messages in a row",
            "burst": "  # Gilbert-Elliott, stepped per message",
        }
        for ln in channel_to_toml(ch):
            key = ln.split(" ")[0]
            out.append(seconds.get(key, ln) + notes.get(key, ""))
    return "\n".join(out) + "\n"
