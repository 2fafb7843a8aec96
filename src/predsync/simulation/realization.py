"""The realization of a run's network: every message's delay, drawn up front (docs/networks.md).

:func:`realize` draws, from the scenario's channels (:mod:`predsync.scenario.channels`) and its
seed, for every edge and send step ``s = 0..K`` the message delay (arrival step minus ``s``,
``-1`` for a lost message). It is identical for every engine and method, saved in result files
as ``message_delay(edge, k)`` and replayed by :func:`load_realization`.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.scenario.channels import Channel, Network
>>> from dataclasses import replace
>>> sc = paper_example(steps=20)
>>> realize(sc).message_delay[0, :5]            # no channel: tau_{0,1} = 4, always
array([4, 4, 4, 4, 4], dtype=int32)
>>> noisy = replace(sc, network=Network(seed=7, defaults=Channel(jitter=2, loss=0.1)))
>>> realize(noisy).message_delay[0, :10]        # edge 0 -> 1: 4 + jitter, or lost (-1)
array([ 5,  6,  6,  4,  6,  5, -1,  4,  6,  5], dtype=int32)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core import validation
from predsync.core.errors import ScenarioError
from predsync.core.vocabulary import RECEIVE
from predsync.scenario.channels import EdgeChannel, edge_channels

if TYPE_CHECKING:
    from predsync.scenario.model import Scenario

Array = np.ndarray

#: elements of the temporaries of :func:`realize` (about 8 bytes each)
_ELEMENTS = 2**21

__all__ = [
    "Realization",
    "realize",
    "realization_from_delays",
    "load_realization",
    "realization_from_mcap",
    "recorded_receive",
    "write_realization_csv",
]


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
    latency_s : (E, K+1) float64 array or None
        The latency in seconds of every message of an edge drawn in seconds (a physical
        channel or a replayed trace, docs/time.md#physical-channels), ``nan`` for a lost
        message and on the edges drawn in steps; ``None`` when no edge is drawn in seconds.
        ``message_delay`` is its step count under the physical rule.
    """

    edges: tuple[tuple[int, int], ...]
    table: Array | None
    source: str = "ideal"
    delays: Array | None = None
    K: int = 0
    latency_s: Array | None = None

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


def realize(
    scenario: Scenario,
    steps: int | None = None,
    *,
    channels: Sequence[EdgeChannel] | None = None,
) -> Realization:
    """Draw the realization of ``scenario`` for ``steps`` steps (default ``scenario.steps``).

    A deterministic function of the scenario and ``[network] seed``: every edge ``j -> i``
    with a channel has its own random stream, numpy's PCG64 seeded with ``(seed, j, i)``,
    from which message ``s`` takes three uniforms ``(u_loss, u_jitter, u_burst)`` in turn.
    The message is lost if the Gilbert--Elliott chain is in its bad state or
    ``u_loss < loss``; otherwise its delay is ``(true_delay or delay) + floor(u_jitter (J+1))``
    (after a route change of ``changes``, the new delay in place of ``true_delay or delay``);
    the chain (bad with probability ``p_good_to_bad`` after a good message, good again
    with ``p_bad_to_good``) steps on ``u_burst``. A channel drawn in seconds
    (docs/time.md#physical-channels) draws its latency ``L`` from ``u_jitter`` instead --
    ``base_s + u_jitter jitter_s``, or ``F^-1(u_jitter)`` of its quantile table -- and the
    message's delay is ``latency_steps(L, dt)``, the first sampling instant at or after its
    arrival (``L`` is kept: :attr:`Realization.latency_s`); an edge that replays the
    ``[network] trace`` takes the trace's message ``s mod n`` and draws nothing.
    So a longer run extends the shorter one's
    realization, an edge's draws do not depend on the other edges, and an edge without
    channel keys draws nothing (the ideal network needs no seed). ``channels``: the
    scenario's resolved channels, if at hand (:func:`predsync.scenario.channels.edge_channels`).

    Returns
    -------
    Realization

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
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
    chans = edge_channels(scenario) if channels is None else channels
    edges = tuple((e.source, e.target) for e in scenario.edges)
    noisy = [n for n, ch in enumerate(chans) if not ch.ideal]
    if not noisy:
        return Realization.ideal_network(scenario, K)
    seed = scenario.network.seed if scenario.network is not None else 0
    out = np.empty((len(chans), K + 1), dtype=np.int32)
    for n, ch in enumerate(chans):
        out[n] = ch.base
        for step, base in ch.changes:  # route changes: from the message sent at step on
            out[n, step:] = base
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

    physical = [n for n in noisy if chans[n].latency is not None]
    latency = np.full((len(chans), K + 1), np.nan) if physical else None
    for n in noisy:
        ch = chans[n]
        row = out[n]
        lat = ch.latency
        if lat is not None and lat.trace_s is not None:  # a replayed trace: no draws
            assert latency is not None
            latency[n] = lat.replay(K + 1)
            row[:] = lat.steps(latency[n])
            continue
        u = np.random.default_rng([seed, *edges[n]]).random((K + 1, 3))
        if lat is not None:  # drawn in seconds, used at the first instant after arrival
            assert latency is not None
            latency[n] = lat.draw(u[:, 1])
            row[:] = lat.steps(latency[n])
            for step, base in ch.changes:  # a route change in steps on a channel in seconds
                row[step:] = np.maximum(1, row[step:] + (base - ch.base))
                latency[n, step:] += (base - ch.base) * lat.dt
        elif ch.jitter:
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
    if latency is not None:
        latency[out < 0] = np.nan
    net = scenario.network
    source = (
        f"seed {seed}" if net is None or net.trace is None else f"seed {seed}, trace {net.trace}"
    )
    return Realization(edges, out, source, latency_s=latency)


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


def realization_from_mcap(
    path: str | Path,
    scenario: Scenario,
    steps: int | None = None,
    topic_map: Mapping[str, tuple[Any, Any]] | None = None,
) -> Realization:
    """The realization an MCAP recording holds (docs/traces.md#mcap).

    * predsync's own recording (``predsync run --mcap``, ``predsync live --mcap``): the
      message stamped ``s`` on ``(j, i)`` arrived at ``log_time``; it is used at the first
      step of the receiver whose instant is at or after it -- ``t0 + k dt`` of a simulated
      run, the measured instant of the receiver's step ``k`` in a live run (its samples'
      ``log_time``; a live receiver holds a message until it is ``tau`` old, as in its
      ``live.nc``). Its edges and steps must be the scenario's.
    * another tool's recording, with ``topic_map`` naming the topics of some edges: message
      ``s`` of a mapped edge takes the latency ``log_time - publish_time`` of the topic's
      ``s``-th message (cycled when the run is longer), by the physical rule
      (:func:`predsync.scenario.timebase.latency_steps`, needs ``dt``); the other edges are
      drawn from the scenario's channels.
    """
    from predsync.core.errors import TraceError
    from predsync.scenario.mcap_in import read_recording
    from predsync.scenario.timebase import latency_steps
    from predsync.scenario.trace import scenario_nodes

    where = str(path)
    try:
        rec = read_recording(path, topic_map)
    except TraceError as exc:
        raise ScenarioError(str(exc)) from None
    K = int(scenario.steps if steps is None else steps)
    index = {(e.source, e.target): n for n, e in enumerate(scenario.edges)}
    names = scenario_nodes(scenario)

    def edge_of(edge: tuple[Any, Any]) -> int:
        key = tuple(names.get(x, x) if isinstance(x, str) else int(x) for x in edge)
        if key not in index:
            raise ScenarioError(
                f"{where}: edge {edge[0]} -> {edge[1]} of the recording is not an edge of the "
                "scenario"
            )
        return index[key]

    if not rec.predsync:
        if topic_map is None:
            raise ScenarioError(f"{where}: not a predsync recording; expected --topic-map")
        if scenario.dt is None:
            raise ScenarioError(f"{where}: replaying latencies in seconds needs the scenario's dt")
        base = realize(scenario, K)
        table = base.message_delay.astype(np.int64).copy()
        lat = np.full(table.shape, np.nan) if base.latency_s is None else base.latency_s.copy()
        for edge, (pub, log, _stamp) in rec.windows.items():
            n = edge_of(edge)
            if pub.size == 0:
                raise ScenarioError(f"{where}: the topic of edge {edge[0]} -> {edge[1]} is empty")
            x = np.resize((log - pub) / 1e9, K + 1)
            table[n] = latency_steps(x, scenario.dt)
            lat[n] = x
        out = realization_from_delays(scenario, table, K, where)
        return Realization(out.edges, out.table, where, out.delays, out.K, latency_s=lat)
    meta = rec.metadata
    K_file = int(meta.get("steps", "-1"))
    if K_file != K:
        raise ScenarioError(
            f"{where}: steps: the recording has k = 0..{K_file}, the run k = 0..{K}; pass "
            f"--steps {K_file} or the run's scenario"
        )
    for edge in rec.windows:
        edge_of(edge)
    if len(rec.windows) != len(scenario.edges):
        raise ScenarioError(
            f"{where}: edges: the recording has {len(rec.windows)} edge topics, the scenario "
            f"{len(scenario.edges)} edges"
        )
    live = meta.get("kind") == "live"
    dt = float(meta.get("dt", "1"))
    t0 = int(meta.get("t0_ns", "0"))
    table = np.full((len(scenario.edges), K + 1), -1, dtype=np.int64)
    for edge, (_pub, log, stamp) in rec.windows.items():
        n = edge_of(edge)
        i = scenario.edges[n].target
        if live:
            instants = rec.instants.get(i)
            if instants is None:
                raise ScenarioError(
                    f"{where}: /predsync/agent_{i}/y: the receiver's steps are missing"
                )
            arrival = np.searchsorted(instants, log, side="left")
            ok = arrival < instants.size
            d = np.maximum(arrival - stamp, scenario.edges[n].delay)
        else:
            grid_n = K + 2 + int(((log.max(initial=t0) - t0) / 1e9) / dt) + 2
            grid = t0 + np.round(np.arange(grid_n) * dt * 1e9).astype(np.int64)
            arrival = np.searchsorted(grid, log, side="left")
            ok = np.ones(log.size, dtype=bool)
            d = arrival - stamp
        ok &= (stamp >= 0) & (stamp <= K)
        table[n, stamp[ok]] = d[ok]
    return realization_from_delays(scenario, table, K, where)


def load_realization(
    path: str | Path,
    scenario: Scenario,
    steps: int | None = None,
    topic_map: Mapping[str, tuple[Any, Any]] | None = None,
    *,
    option: str = "--replay-delays",
) -> Realization:
    """The realization stored in a result file (netCDF), a CSV of the same table or an MCAP
    recording (:func:`realization_from_mcap`, ``topic_map`` for another tool's file).

    A netCDF file (``predsync run --out``, ``predsync live``) holds ``message_delay`` with
    dims ``(edge, k)`` and coordinates ``edge_from``, ``edge_to``; a CSV has the columns
    ``edge_from, edge_to, k, message_delay`` (any order, one row per message; others are
    ignored). Its edges must be the scenario's in file order, and its steps ``k = 0..K``
    with ``K = steps`` if given. Bad files are one line naming the file and the field
    (``option``: the command-line option that named the file).
    """
    p = Path(path)
    where = str(path)
    if not p.is_file():
        raise ScenarioError(f"{where}: no such file ({option})")
    if p.suffix.lower() == ".mcap":
        return realization_from_mcap(p, scenario, steps, topic_map)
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
    if p.suffix.lower() == ".mcap":
        from predsync.core.errors import TraceError
        from predsync.scenario.mcap_in import read_recording

        try:
            got: Any = read_recording(p).metadata.get("receive")
        except TraceError:
            return None
        return got if got in RECEIVE else None
    import xarray as xr

    with xr.open_dataset(p) as ds:
        got = ds.attrs.get("receive", ds.attrs.get("live_receive"))
    return got if got in RECEIVE else None


def write_realization_csv(realization: Realization, path: str | Path) -> Path:
    """Write ``message_delay(edge, k)`` as CSV, one row per message: ``edge_from, edge_to,
    k, message_delay`` (what :func:`load_realization` reads), atomically."""
    import pandas as pd

    from predsync.core.fileio import atomic_path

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
