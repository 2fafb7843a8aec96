"""Per-message traces: what a network did to every message, read into per-edge arrays.

A trace (docs/traces.md) is one row per message sent on an edge: a CSV with the columns
``edge_from, edge_to, send_time, recv_time`` (any order, others ignored), times in
**seconds** (float, any origin: epoch or relative), an empty ``recv_time`` (or ``nan``,
``NA``, ``null``) for a lost message, endpoints node names or integer indices. An MCAP
recording (:mod:`predsync.scenario.mcap_in`) and a predsync result file with
``message_delay`` (:func:`trace_from_result`) are traces too: :func:`load_trace` reads all
three.

:func:`read_trace` returns a :class:`Trace`: ``edges[(j, i)]`` is an :class:`EdgeTrace` with
that edge's ``send_time`` and ``recv_time`` arrays in send order (file order within the
edge). A bad file is refused with one :class:`~predsync.core.errors.TraceError` line naming
the file, the line (``line 1`` is the header) and the column.

Checks, first failure reported (the earliest line of the first failing check):

1. the four columns exist; ``send_time``/``recv_time`` are numbers (``non-numeric``);
2. ``send_time`` is present and finite; ``recv_time`` is empty/nan (lost) or finite;
3. endpoints are non-empty; with ``nodes`` (name -> index) every endpoint is a known name or
   an integer index; with ``edges`` every pair is an allowed edge (``unknown edge``);
4. units (below);
5. ``recv_time >= send_time`` (``recv before send``);
6. ``send_time`` nondecreasing within each edge (``unsorted``; ties are allowed and keep
   file order).

Units heuristic (everything must be seconds)
--------------------------------------------
* **U1, magnitude.** A time ``>= 1e11`` is not seconds: seconds since 1970 are about
  ``1.7e9`` today and reach ``1e11`` only in the year 5138, and a relative clock would have to
  run for 3,000 years. Such a value is reported as milliseconds (``[1e11, 1e14)``),
  microseconds (``[1e14, 1e17)``) or nanoseconds (``>= 1e17``) since the epoch.
* **U2, latency.** A latency above ``max_latency_s`` (default 60 s), or a negative one, whose
  ratio ``recv_time / send_time`` (or its inverse) lies within a factor 2 of ``1e3``, ``1e6`` or
  ``1e9``, means one column is in ms/us/ns and the other in seconds (relative clocks, where
  U1 cannot see it); any other latency above ``max_latency_s`` is refused as implausible
  (``max_latency_s=None`` switches this off).
* **U3, a switch within a column.** Within an edge, consecutive send times whose ratio lies
  within a factor 2 of ``1e3``, ``1e6`` or ``1e9`` (either direction), with a gap of more than
  1,000 times the edge's median gap, mean the column changed units part-way (e.g. two logs
  concatenated).

These are heuristics: a consistently-milliseconds trace on a relative clock looks like
seconds with 1,000 times the latencies (only ``max_latency_s`` can catch it), and a genuine
pause that happens to multiply the send time by about 1e3 trips U3; ``check_units=False``
switches U1-U3 off.

Examples
--------
>>> import tempfile, os
>>> p = os.path.join(tempfile.mkdtemp(), "t.csv")
>>> _ = open(p, "w").write("edge_from,edge_to,send_time,recv_time\\n"
...                        "0,1,0.00,0.004\\n0,1,0.01,\\n0,1,0.02,0.031\\n1,2,0.00,0.002\\n")
>>> tr = read_trace(p)
>>> sorted(tr.edges)
[(0, 1), (1, 2)]
>>> tr.edges[(0, 1)].latency
array([0.004,   nan, 0.011])
>>> _ = open(p, "w").write("edge_from,edge_to,send_time,recv_time\\n"
...                        "0,1,0.02,0.03\\n0,1,0.01,0.02\\n")
>>> read_trace(p)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.TraceError: ...t.csv: line 3: send_time: unsorted: 0.01 after 0.02 on ...
"""

from __future__ import annotations

import csv
import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core.errors import TraceError

if TYPE_CHECKING:
    from predsync.scenario.model import Scenario

__all__ = [
    "COLUMNS",
    "NOT_SECONDS",
    "EdgeTrace",
    "Trace",
    "TraceError",
    "read_trace",
    "load_trace",
    "read_trace_mcap",
    "trace_from_result",
    "scenario_nodes",
    "scenario_trace",
    "write_trace_csv",
]

Node = int | str
Edge = tuple[Node, Node]
Array = np.ndarray

#: the columns a trace file must have
COLUMNS: tuple[str, ...] = ("edge_from", "edge_to", "send_time", "recv_time")
#: U1: a time at or above this is not in seconds
NOT_SECONDS = 1e11
#: U2/U3: the unit ratios looked for (ms, us, ns per second), with a tolerance factor
_RATIOS = ((1e3, "milliseconds"), (1e6, "microseconds"), (1e9, "nanoseconds"))
_RATIO_TOL = 2.0
#: U3: a unit switch also needs a gap this many times the edge's median gap
_GAP_FACTOR = 1e3


@dataclass(frozen=True, eq=False)
class EdgeTrace:
    """The messages of one edge in send order.

    Attributes
    ----------
    send_time : (n,) float64 array
        Send instants (s), nondecreasing.
    recv_time : (n,) float64 array
        Arrival instants (s); ``nan`` for a lost message.
    """

    send_time: Array
    recv_time: Array

    def __len__(self) -> int:
        return int(self.send_time.shape[0])

    @property
    def lost(self) -> Array:
        """``(n,)`` bool: the message was lost."""
        return np.isnan(self.recv_time)

    @property
    def latency(self) -> Array:
        """``(n,)`` float64: ``recv_time - send_time`` (s), ``nan`` for a lost message."""
        return self.recv_time - self.send_time


@dataclass(frozen=True, eq=False)
class Trace:
    """A per-message trace: one :class:`EdgeTrace` per edge, in order of first appearance.

    Attributes
    ----------
    edges : dict of (from, to) -> EdgeTrace
    source : str
        The file read (or a description).
    """

    edges: dict[Edge, EdgeTrace] = field(default_factory=dict)
    source: str = ""

    @property
    def messages(self) -> int:
        """Messages in the trace, all edges."""
        return sum(len(e) for e in self.edges.values())


# --------------------------------------------------------------------------- reading


def _fail(path: str, row: int | None, column: str, msg: str) -> TraceError:
    where = f"{path}: line {row + 2}: " if row is not None else f"{path}: "
    return TraceError(f"{where}{column}: {msg}")


def _fmt(x: float) -> str:
    return f"{x:.15g}"


def _unit_of_ratio(ratio: Array) -> Array:
    """Index into ``_RATIOS`` of the unit ratio ``ratio`` is within a factor 2 of, else -1."""
    out = np.full(ratio.shape, -1, dtype=np.int64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for n, (r, _) in enumerate(_RATIOS):
            hit = (ratio >= r / _RATIO_TOL) & (ratio <= r * _RATIO_TOL)
            out[hit & (out < 0)] = n
    return out


def _magnitude_unit(x: float) -> str:
    if x >= 1e17:
        return "nanoseconds"
    if x >= 1e14:
        return "microseconds"
    return "milliseconds"


def _read_table(path: str) -> Any:  # a pyarrow.Table
    import pyarrow as pa
    import pyarrow.csv as pacsv

    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        header = fh.readline()
    if not header.strip():
        raise TraceError(f"{path}: empty file (expected the header {','.join(COLUMNS)})")
    names = [c.strip() for c in next(csv.reader([header]))]
    for c in COLUMNS:
        if c not in names:
            raise TraceError(
                f"{path}: {c}: required column is missing (columns {', '.join(COLUMNS)})"
            )
    d = pa.dictionary(pa.int32(), pa.string())
    types = {"edge_from": d, "edge_to": d, "send_time": pa.float64(), "recv_time": pa.float64()}
    opts = pacsv.ConvertOptions(column_types=types, include_columns=list(COLUMNS))
    try:
        return pacsv.read_csv(path, convert_options=opts)
    except pa.ArrowInvalid as exc:
        text = str(exc)
        m = re.search(r"column #(\d+)", text)
        col = names[int(m.group(1))] if m and int(m.group(1)) < len(names) else None
        for c in ("send_time", "recv_time"):
            if col in (c, None):
                _raise_non_numeric(path, c)
        raise TraceError(f"{path}: not a readable CSV table ({text.splitlines()[0]})") from None


def _raise_non_numeric(path: str, column: str) -> None:
    """Find the first row of ``column`` that is not a number (slow path, errors only)."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.csv as pacsv

    opts = pacsv.ConvertOptions(column_types={column: pa.string()}, include_columns=[column])
    col = pacsv.read_csv(path, convert_options=opts).column(column).to_pandas()
    nulls = pacsv.ConvertOptions().null_values
    num = pd.to_numeric(col, errors="coerce")
    bad = num.isna().to_numpy() & col.notna().to_numpy() & ~col.isin(nulls).to_numpy()
    if bad.any():
        r = int(np.argmax(bad))
        raise _fail(path, r, column, f"non-numeric value {col.iloc[r]!r} (expected seconds)")


def _dict_column(table: Any, name: str) -> tuple[Array, list[str]]:
    """``(codes, values)`` of a dictionary-encoded column (``-1``: null)."""
    col = table.column(name)
    chunk = col.chunk(0) if col.num_chunks else None
    if chunk is None:
        return np.zeros(0, dtype=np.int64), []
    codes = chunk.indices.to_numpy(zero_copy_only=False)
    if chunk.null_count:
        codes = np.where(chunk.is_null().to_numpy(zero_copy_only=False), -1, codes)
    return codes.astype(np.int64), [str(v) for v in chunk.dictionary.to_pylist()]


def _node_key(text: str, nodes: Mapping[str, int] | None) -> Node | None:
    """An endpoint: a name of ``nodes``, else an integer index, else the name (no ``nodes``)."""
    t = text.strip()
    if nodes is not None and t in nodes:
        return int(nodes[t])
    try:
        return int(t)
    except ValueError:
        return None if nodes is not None else t


def read_trace(
    path: str | Path,
    *,
    nodes: Mapping[str, int] | None = None,
    edges: Collection[Edge] | None = None,
    max_latency_s: float | None = 60.0,
    check_units: bool = True,
) -> Trace:
    """Read a per-message trace CSV into per-edge arrays, checked.

    Parameters
    ----------
    path : str or Path
        The CSV file (columns ``edge_from, edge_to, send_time, recv_time``).
    nodes : mapping of str to int, optional
        Node names to indices. Given, every endpoint must be one of its names or an integer
        index, and the edges are keyed by indices.
    edges : collection of (from, to), optional
        The allowed edges (after ``nodes`` mapping); any other is an ``unknown edge``.
    max_latency_s : float or None
        Latencies above this are refused (as a unit mix-up when the ratio says so, see the
        module docstring); ``None``: no bound.
    check_units : bool
        Apply the units heuristic (U1-U3). It can refuse a genuine trace whose times jump
        by about a factor 1e3/1e6/1e9 after a long pause; ``False`` skips it (U1's
        ``>= 1e11`` rule included).

    Returns
    -------
    Trace

    Raises
    ------
    TraceError
        One line naming the file, the line (``line 1`` is the header) and the column.
    """
    p = str(path)
    if not Path(p).is_file():
        raise TraceError(f"{p}: no such file")
    table = _read_table(p)
    n = table.num_rows
    table = table.unify_dictionaries().combine_chunks()
    send = table.column("send_time").to_numpy(zero_copy_only=False)
    recv_col = table.column("recv_time")
    recv = recv_col.to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    if recv_col.null_count:
        recv = np.where(recv_col.is_null().to_numpy(zero_copy_only=False), np.nan, recv)
    send_null = table.column("send_time").is_null().to_numpy(zero_copy_only=False)
    send = np.where(send_null, np.nan, send.astype(np.float64, copy=False))

    # 2. presence and finiteness
    bad = ~np.isfinite(send)
    if bad.any():
        r = int(np.argmax(bad))
        what = "missing" if np.isnan(send[r]) else f"not finite ({send[r]})"
        raise _fail(p, r, "send_time", f"{what} (every row is one sent message)")
    bad = np.isinf(recv)
    if bad.any():
        r = int(np.argmax(bad))
        raise _fail(p, r, "recv_time", f"not finite ({recv[r]}); leave it empty for a lost message")

    # 3. endpoints -> node keys -> edge ids
    keys: dict[str, list[Node]] = {}
    codes: dict[str, Array] = {}
    for c in ("edge_from", "edge_to"):
        codes[c], values = _dict_column(table, c)
        if (codes[c] < 0).any() or any(not v.strip() for v in values):
            empty = (codes[c] < 0) | np.isin(
                codes[c], [k for k, v in enumerate(values) if not v.strip()]
            )
            r = int(np.argmax(empty))
            raise _fail(p, r, c, "empty endpoint")
        mapped = [_node_key(v, nodes) for v in values]
        unknown = [k for k, m in enumerate(mapped) if m is None]
        if unknown:
            r = int(np.argmax(np.isin(codes[c], unknown)))
            raise _fail(
                p,
                r,
                c,
                f"unknown node {values[codes[c][r]]!r} (not a name of the node map, "
                "nor an integer index)",
            )
        keys[c] = mapped  # type: ignore[assignment]
    node_ids: dict[Node, int] = {}
    for c in ("edge_from", "edge_to"):
        for k in keys[c]:
            node_ids.setdefault(k, len(node_ids))
    nn = max(1, len(node_ids))
    fid = np.array([node_ids[k] for k in keys["edge_from"]], dtype=np.int64)
    tid = np.array([node_ids[k] for k in keys["edge_to"]], dtype=np.int64)
    ecode = fid[codes["edge_from"]] * nn + tid[codes["edge_to"]]
    uniq, first, inv = np.unique(ecode, return_index=True, return_inverse=True)
    id_node = list(node_ids)
    pairs: list[Edge] = [(id_node[int(u) // nn], id_node[int(u) % nn]) for u in uniq]
    if edges is not None:
        allowed = {(a, b) for a, b in edges}
        bad_e = [k for k, e in enumerate(pairs) if e not in allowed]
        if bad_e:
            k = min(bad_e, key=lambda k: first[k])
            j, i = pairs[k]
            raise _fail(p, int(first[k]), "edge_from/edge_to", f"unknown edge {j} -> {i}")

    # 4. units, U1: magnitude
    for c, x in (("send_time", send), ("recv_time", recv)) if check_units else ():
        big = np.abs(np.nan_to_num(x)) >= NOT_SECONDS
        if big.any():
            r = int(np.argmax(big))
            raise _fail(
                p,
                r,
                c,
                f"mixed units: {_fmt(x[r])} looks like {_magnitude_unit(abs(x[r]))} "
                "since the epoch (expected seconds: < 1e11)",
            )
    # U2: latency, with the ratio telling a unit mix-up
    lat = recv - send
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        ratio = np.where(recv >= send, recv / send, send / recv)
    lim = np.inf if max_latency_s is None else float(max_latency_s)
    odd = (lat > lim) | (lat < 0)
    if check_units and odd.any():
        u = _unit_of_ratio(np.where(odd & (send > 0) & (recv > 0), ratio, np.nan))
        unit_rows = np.flatnonzero(u >= 0)
        if unit_rows.size:
            r = int(unit_rows[0])
            which, other = (
                ("recv_time", "send_time") if recv[r] > send[r] else ("send_time", "recv_time")
            )
            raise _fail(
                p,
                r,
                which,
                f"mixed units: {_fmt(max(recv[r], send[r]))} against "
                f"{other} = {_fmt(min(recv[r], send[r]))} looks like {_RATIOS[u[r]][1]} "
                "among seconds",
            )
    # 5. recv before send
    neg = lat < 0
    if neg.any():
        r = int(np.argmax(neg))
        raise _fail(
            p, r, "recv_time", f"recv before send: {_fmt(recv[r])} < send_time {_fmt(send[r])}"
        )
    if max_latency_s is not None:
        far = lat > lim
        if far.any():
            r = int(np.argmax(far))
            raise _fail(
                p,
                r,
                "recv_time",
                f"latency {_fmt(lat[r])} s exceeds max_latency_s = "
                f"{_fmt(lim)} (not seconds? pass max_latency_s=None to allow it)",
            )

    # group rows by edge (stable: file order within an edge)
    order = np.argsort(inv, kind="stable")
    counts = np.bincount(inv, minlength=len(pairs))
    starts = np.concatenate([[0], np.cumsum(counts)])
    s_sorted = send[order]
    r_sorted = recv[order]
    same = np.zeros(n, dtype=bool)
    if n > 1:
        same[1:] = inv[order][1:] == inv[order][:-1]
    ds = np.zeros(n)
    ds[1:] = np.diff(s_sorted)
    # U3: a unit switch part-way along an edge
    if check_units and n > 1:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            prev = np.concatenate([[np.nan], s_sorted[:-1]])
            rat = np.where(s_sorted >= prev, s_sorted / prev, prev / s_sorted)
        med = np.zeros(len(pairs))
        for k in range(len(pairs)):
            g = ds[starts[k] + 1 : starts[k + 1]]
            med[k] = np.median(g[g > 0]) if (g > 0).any() else 0.0
        gap_big = np.abs(ds) > _GAP_FACTOR * med[inv[order]]
        cand = same & gap_big & (prev > 0) & (s_sorted > 0)
        u = _unit_of_ratio(np.where(cand, rat, np.nan))
        hit = np.flatnonzero(u >= 0)
        if hit.size:
            rows = order[hit]
            k = int(np.argmin(rows))
            r, h = int(rows[k]), int(hit[k])
            j, i = pairs[int(inv[r])]
            raise _fail(
                p,
                r,
                "send_time",
                f"mixed units: {_fmt(s_sorted[h])} after "
                f"{_fmt(s_sorted[h - 1])} on edge {j} -> {i} looks like a switch to or from "
                f"{_RATIOS[u[h]][1]} (a jump by about {_RATIOS[u[h]][0]:.0e})",
            )
    # 6. unsorted within an edge
    down = same & (ds < 0)
    if down.any():
        rows = order[down]
        k = int(np.argmin(rows))
        r = int(rows[k])
        h = int(np.flatnonzero(down)[k])
        j, i = pairs[int(inv[r])]
        raise _fail(
            p,
            r,
            "send_time",
            f"unsorted: {_fmt(s_sorted[h])} after {_fmt(s_sorted[h - 1])} "
            f"on edge {j} -> {i} (send times must be nondecreasing within an edge)",
        )

    out: dict[Edge, EdgeTrace] = {}
    for k in np.argsort(first, kind="stable"):  # edges in order of first appearance
        sl = slice(int(starts[k]), int(starts[k + 1]))
        out[pairs[int(k)]] = EdgeTrace(s_sorted[sl].copy(), r_sorted[sl].copy())
    return Trace(out, p)


def write_trace_csv(trace: Trace, path: str | Path) -> Path:
    """Write a :class:`Trace` as a trace CSV (lost: empty ``recv_time``); ``repr`` precision.

    Returns
    -------
    Path
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv

    f, t, s, r = [], [], [], []
    for (j, i), e in trace.edges.items():
        m = len(e)
        f.append(np.full(m, str(j), dtype=object))
        t.append(np.full(m, str(i), dtype=object))
        s.append(e.send_time)
        r.append(e.recv_time)
    if not f:
        table = pa.table({c: pa.array([], pa.string()) for c in COLUMNS})
    else:
        rc = np.concatenate(r)
        table = pa.table(
            {
                "edge_from": pa.array(np.concatenate(f), pa.string()),
                "edge_to": pa.array(np.concatenate(t), pa.string()),
                "send_time": pa.array(np.concatenate(s)),
                "recv_time": pa.array(rc, mask=np.isnan(rc)),
            }
        )
    pacsv.write_csv(table, str(path), pacsv.WriteOptions(quoting_style="none"))
    return Path(path)


# --------------------------------------------------------------------------- other sources

_NS = 1_000_000_000


def trace_from_result(path: str | Path, dt: float | None = None) -> Trace:
    """The realization of a predsync result file (``run --out``, ``live``) as a trace.

    Message ``k`` of edge ``e`` is sent at ``k dt`` and arrives at ``k dt +
    message_latency_s`` when the file holds the latency in seconds (a physical channel,
    docs/time.md#physical-channels), else at ``(k + message_delay) dt``; ``-1`` is a lost
    message. ``dt``: the file's ``dt`` attribute unless given.

    Raises
    ------
    TraceError
        A file without ``message_delay`` (the ideal network stores none) or without ``dt``.
    """
    import xarray as xr

    p = str(path)
    try:
        ds = xr.open_dataset(p)
    except Exception as exc:  # netCDF readers raise many kinds for a malformed file
        raise TraceError(f"{p}: expected a netCDF result file ({type(exc).__name__})") from None
    with ds:
        if "message_delay" not in ds:
            raise TraceError(
                f"{p}: message_delay: not in the file (a result over a real network holds it; "
                "the ideal network's file does not)"
            )
        step = dt if dt is not None else ds.attrs.get("dt")
        if step is None:
            raise TraceError(f"{p}: dt: the file has no sampling period; pass --dt (seconds)")
        md = ds["message_delay"].values.astype(np.int64)
        lat = ds["message_latency_s"].values if "message_latency_s" in ds else None
        pairs = list(zip(ds["edge_from"].values.tolist(), ds["edge_to"].values.tolist(),
                         strict=True))  # fmt: skip
    k = np.arange(md.shape[1]) * float(step)
    out: dict[Edge, EdgeTrace] = {}
    for n, (j, i) in enumerate(pairs):
        d = md[n]
        if lat is not None and np.isfinite(lat[n][d >= 0]).all():
            recv = np.where(d >= 0, k + lat[n], np.nan)
        else:
            recv = np.where(d >= 0, k + d * float(step), np.nan)
        out[(int(j), int(i))] = EdgeTrace(k.copy(), recv)
    return Trace(out, p)


def load_trace(
    path: str | Path,
    *,
    nodes: Mapping[str, int] | None = None,
    edges: Collection[Edge] | None = None,
    topic_map: Mapping[str, Edge] | None = None,
    dt: float | None = None,
    max_latency_s: float | None = 60.0,
    check_units: bool = True,
) -> Trace:
    """A per-message trace from a CSV, an MCAP recording or a predsync result file.

    Parameters
    ----------
    path : str or Path
        ``*.csv`` (:func:`read_trace`), ``*.mcap`` (:func:`read_trace_mcap`:
        ``publish_time`` the send instant, ``log_time`` the arrival) or a
        netCDF result file (:func:`trace_from_result`).
    nodes, edges, max_latency_s, check_units
        As :func:`read_trace` (CSV; ``edges`` also checks the other sources).
    topic_map : mapping topic -> (from, to), optional
        MCAP: the topics to read and their edges (default: predsync's own
        ``/predsync/edge_j_i`` topics).
    dt : float, optional
        A result file's sampling period if it has none.

    Returns
    -------
    Trace
    """
    p = Path(path)
    if not p.is_file():
        raise TraceError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".mcap":
        tr = read_trace_mcap(p, topic_map)
    elif suffix in (".nc", ".nc4", ".cdf"):
        tr = trace_from_result(p, dt)
    else:
        return read_trace(p, nodes=nodes, edges=edges, max_latency_s=max_latency_s,
                          check_units=check_units)  # fmt: skip
    if edges is not None:
        allowed = {(a, b) for a, b in edges}
        for e in tr.edges:
            if e not in allowed:
                raise TraceError(
                    f"{p}: unknown edge {e[0]} -> {e[1]} (not an edge of the scenario)"
                )
    return tr


def scenario_nodes(scenario: Scenario) -> dict[str, int]:
    """The names a trace may give the scenario's nodes: every agent's ``name``, and
    ``exosystem`` and ``leader`` for node 0 (unless an agent is named so)."""
    out = {"exosystem": 0, "leader": 0}
    for i, ag in enumerate(scenario.agents, 1):
        if ag.name is not None:
            out[str(ag.name)] = i
    return out


_CACHE: dict[tuple, Trace] = {}


def scenario_trace(scenario: Scenario, path: str | Path) -> Trace:
    """The ``[network] trace`` of ``scenario``, read with its node names and edges
    (:func:`load_trace`; cached by path, size and modification time).

    Raises
    ------
    ScenarioError
        ``network.trace: ...`` naming the file's row: a scenario without ``dt``, a bad or
        missing file, an edge that is not the scenario's.
    """
    from predsync.core.errors import ScenarioError

    if scenario.dt is None:
        raise ScenarioError(
            "network.trace: a trace in seconds needs the sampling period dt (top-level dt = ...)"
        )
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        raise ScenarioError(f"network.trace: {p}: no such file") from None
    edges = [(e.source, e.target) for e in scenario.edges]
    nodes = scenario_nodes(scenario)
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns, tuple(edges), tuple(sorted(nodes.items())))
    got = _CACHE.get(key)
    if got is None:
        try:
            got = load_trace(p, nodes=nodes, edges=edges)
        except TraceError as exc:
            raise ScenarioError(f"network.trace: {exc}") from None
        if len(_CACHE) > 8:
            _CACHE.clear()
        _CACHE[key] = got
    return got


def read_trace_mcap(path: str | Path, topic_map: Mapping[str, Edge] | None = None) -> Trace:
    """A :class:`~predsync.scenario.trace.Trace` of an MCAP file (seconds from its start).

    ``send_time`` is ``publish_time``, ``recv_time`` is ``log_time``. In predsync's own
    recordings every stamp ``0..K`` an edge did not deliver is a lost message, sent at its
    sender's step instant, unless the recording ended before it could have arrived (sent
    later than the recording's last instant minus the edge's largest latency: a message in
    flight at the end is not observed, so it is left out rather than counted as lost);
    another tool's file holds only the messages that arrived.

    Examples
    --------
    >>> import io, tempfile, os
    >>> from mcap_ros2.writer import Writer
    >>> p = os.path.join(tempfile.mkdtemp(), "other.mcap")
    >>> with open(p, "wb") as f:
    ...     w = Writer(f)
    ...     s = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
    ...     for k in range(3):
    ...         w.write_message("/car1/cmd", s, {"data": 1.0}, log_time=k * 10**7 + 3_000_000,
    ...                         publish_time=k * 10**7)
    ...     w.finish()
    >>> from predsync.scenario.mcap_in import parse_topic_map
    >>> tr = read_trace_mcap(p, parse_topic_map("/car1/cmd=0:1"))
    >>> tr.edges[(0, 1)].latency.round(6).tolist()
    [0.003, 0.003, 0.003]
    """
    from predsync.scenario.mcap_in import read_recording

    rec = read_recording(path, topic_map)
    starts = [w[0][0] for w in rec.windows.values() if w[0].size]
    origin = int(rec.metadata.get("t0_ns", min(starts) if starts else 0))
    edges: dict[Edge, EdgeTrace] = {}
    steps = int(rec.metadata["steps"]) if "steps" in rec.metadata else None
    ends = [w[1].max() for w in rec.windows.values() if w[1].size]
    ends += [a.max() for a in rec.instants.values() if a.size]
    end = max(ends) if ends else 0
    for edge, (pub, log, stamp) in rec.windows.items():
        if not rec.predsync or steps is None:
            edges[edge] = EdgeTrace((pub - origin) / _NS, (log - origin) / _NS)
            continue
        send = _send_instants(rec, edge[0], steps)
        recv = np.full(steps + 1, np.nan)
        ok = (stamp >= 0) & (stamp <= steps)
        recv[stamp[ok]] = (log[ok] - origin) / _NS
        send[stamp[ok]] = pub[ok]
        longest = float((log[ok] - pub[ok]).max()) if ok.any() else 0.0
        seen = ~(np.isnan(recv) & (send + longest > end))  # in flight when the file ends
        edges[edge] = EdgeTrace((send[seen] - origin) / _NS, recv[seen])
    return Trace(edges, str(path))


def _send_instants(rec: Any, node: int, steps: int) -> Array:
    """A sender's step instants ``0..K`` (ns, float): its samples, else the grid
    ``t0 + k dt`` of the metadata."""
    got = rec.instants.get(int(node))
    if got is not None and got.size == steps + 1:
        return got.astype(np.float64)
    dt = float(rec.metadata.get("dt", "1"))
    t0 = int(rec.metadata.get("t0_ns", "0"))
    return t0 + np.round(np.arange(steps + 1) * dt * _NS)
