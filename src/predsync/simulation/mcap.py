"""Recordings out: a run as MCAP with ROS 2 schemas (docs/traces.md#mcap).

The file (profile ``ros2``, schemas ``ros2msg``, messages ``cdr``; written with
``mcap-ros2-support``) opens in Foxglove, PlotJuggler, ``ros2 bag`` and ``rosbags``:

* ``/predsync/edge_{j}_{i}`` -- ``predsync_msgs/msg/Window`` (the shipped ``Window.msg``,
  verbatim): every message the edge delivered, ``publish_time`` its **send** instant and
  ``log_time`` its **arrival**, so ``log_time - publish_time`` is its latency; lost messages
  are not in the file. ``data`` is the entry of the window the result keeps: for the exact
  method ``Xi_{j,i}(s) = Z_j(s, tau_bar_{j,i})`` (shape ``[1, q]``; from the exosystem
  ``S^tau_bar v(s)``), for the other methods ``xi_j(s)`` (``v(s)``), shape ``[q]``.
* ``/predsync/agent_{i}/y``, ``/e``, ``/xi`` -- output, regulated error and observer of
  agent ``i`` at every step, and ``/predsync/exosystem/v``, ``std_msgs/msg/Float64MultiArray``
  with both timestamps the step's instant.
* a metadata record ``predsync``: ``kind`` (``run`` or ``live``), scenario, method,
  controller, receive, send, ``dt``, ``t0_ns``, ``steps``, realization.

Times are nanoseconds: in a simulated run the step ``k`` is at ``t0 + k dt`` (``dt = 1 s``
per step when the scenario has none), a message's arrival is its send instant plus its
latency in seconds when it was drawn in seconds (docs/time.md#physical-channels), else
``t0 + (s + d) dt``; an arrival is placed (moved by at most 1 ns) in the sampling period
whose end used it, so that reading the file back gives the realization exactly
(:func:`predsync.simulation.realization.realization_from_mcap`, what ``load_realization`` and
``--replay-delays`` use). A live
run's file has the measured times (:func:`predsync.live.mcap.write_live_mcap`).
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.scenario.mcap_in import METADATA_NAME, agent_topic, edge_topic

if TYPE_CHECKING:
    from predsync.simulation.results import SimulationResult

__all__ = [
    "WINDOW_TYPE",
    "ARRAY_TYPE",
    "window_msg",
    "FLOAT64_MULTI_ARRAY_MSG",
    "Recorder",
    "window_payloads",
    "arrival_ns",
    "write_mcap",
]

Array = np.ndarray
_NS = 1_000_000_000
WINDOW_TYPE = "predsync_msgs/msg/Window"
ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"

_FLOAT64_MULTI_ARRAY = """\
# This was originally provided as an example message.
# It is deprecated as of Foxy, it is recommended to create your own
# semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

# Please look at the MultiArrayLayout message definition for
# documentation on all multiarrays.

MultiArrayLayout  layout        # specification of data layout
float64[]         data          # array of data
"""
_MULTI_ARRAY_LAYOUT = """\
# The multiarray declares a generic multi-dimensional array of a
# particular data type.  Dimensions are ordered from outer most
# to inner most.

MultiArrayDimension[] dim # Array of dimension properties
uint32 data_offset        # padding bytes at front of data
"""
_MULTI_ARRAY_DIMENSION = """\
string label   # label of given dimension
uint32 size    # size of given dimension (in type units)
uint32 stride  # stride of given dimension
"""
_SEP = "=" * 80
#: the complete ``ros2msg`` definition of ``std_msgs/msg/Float64MultiArray`` (std_msgs,
#: Apache-2.0), dependencies after a line of 80 ``=`` as rosbag2 writes it
FLOAT64_MULTI_ARRAY_MSG = (
    _FLOAT64_MULTI_ARRAY
    + f"\n{_SEP}\nMSG: std_msgs/MultiArrayLayout\n"
    + _MULTI_ARRAY_LAYOUT
    + f"\n{_SEP}\nMSG: std_msgs/MultiArrayDimension\n"
    + _MULTI_ARRAY_DIMENSION
)


def window_msg() -> str:
    """The shipped ``predsync/live/msg/Window.msg``, verbatim."""
    return (resources.files("predsync") / "live" / "msg" / "Window.msg").read_text()


def _multi_array(value: Array, label: str) -> dict[str, Any]:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    return {
        "layout": {
            "dim": [{"label": label, "size": int(arr.size), "stride": int(arr.size)}],
            "data_offset": 0,
        },  # fmt: skip
        "data": arr.ravel().tolist(),
    }


class Recorder:
    """An MCAP file with predsync's ROS 2 schemas (a context manager).

    Parameters
    ----------
    output : str, Path or binary stream
    metadata : mapping of str, optional
        The ``predsync`` metadata record.

    Examples
    --------
    >>> import io
    >>> from predsync.scenario.trace import read_trace_mcap
    >>> buf = io.BytesIO()
    >>> with Recorder(buf) as rec:
    ...     rec.window(1, 3, stamp=7, value=np.zeros((1, 2)), send_ns=70_000_000,
    ...                arrival_ns=93_000_000)
    ...     rec.sample(3, "y", np.array([0.5]), 100_000_000)
    >>> rec.messages
    2
    """

    def __init__(
        self, output: str | Path | IO[bytes], metadata: Mapping[str, str] | None = None
    ) -> None:
        from mcap_ros2.writer import Writer

        self._own = isinstance(output, (str, Path))
        if isinstance(output, (str, Path)):
            self._stream: IO[bytes] = open(output, "wb")  # noqa: SIM115
        else:
            self._stream = output
        self._writer = Writer(self._stream)
        self._window = self._writer.register_msgdef(WINDOW_TYPE, window_msg())
        self._array = self._writer.register_msgdef(ARRAY_TYPE, FLOAT64_MULTI_ARRAY_MSG)
        if metadata:
            self._writer.add_metadata(METADATA_NAME, {k: str(v) for k, v in metadata.items()})
        self._seq: dict[str, int] = {}
        self.messages = 0

    def _next(self, topic: str) -> int:
        n = self._seq.get(topic, 0)
        self._seq[topic] = n + 1
        return n

    def window(
        self, j: int, i: int, stamp: int, value: Array, send_ns: int, arrival_ns: int
    ) -> None:
        """One message on ``/predsync/edge_{j}_{i}``: ``publish_time = send_ns``,
        ``log_time = arrival_ns``."""
        arr = np.ascontiguousarray(value, dtype=np.float64)
        msg = {"sender": int(j), "receiver": int(i), "stamp": int(stamp),
               "shape": [int(d) for d in arr.shape], "data": arr.ravel().tolist()}  # fmt: skip
        topic = edge_topic(j, i)
        self._writer.write_message(
            topic,
            self._window,
            msg,
            log_time=int(arrival_ns),
            publish_time=int(send_ns),
            sequence=self._next(topic),
        )
        self.messages += 1

    def sample(self, i: int, kind: str, value: Array, time_ns: int) -> None:
        """Node ``i``'s ``y``, ``e``, ``xi`` (``v`` for node 0) at one step; the step's number
        is the topic's sequence (both timestamps ``time_ns``)."""
        topic = agent_topic(i, kind)
        self._writer.write_message(topic, self._array, _multi_array(np.atleast_1d(value), kind),
                                   log_time=int(time_ns), publish_time=int(time_ns),
                                   sequence=self._next(topic))  # fmt: skip
        self.messages += 1

    def close(self) -> None:
        """Finish the file (summary, index); close it if opened here."""
        self._writer.finish()
        if self._own:
            self._stream.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def window_payloads(result: SimulationResult) -> dict[tuple[int, int], Array]:
    """Per edge, the entry of each window the result keeps, ``(K+1, ...)`` (module
    docstring); an empty payload where it was not recorded."""
    sc = result.scenario
    K = result.steps
    out: dict[tuple[int, int], Array] = {}
    exact = result.method == "exact"
    S = np.asarray(sc.exosystem.S, dtype=float)
    bounds = {}
    if result.network is not None:
        bounds = {(e.source, e.target): ch.bound
                  for e, ch in zip(sc.edges, result.network.channels, strict=True)}  # fmt: skip
    for e in sc.edges:
        key = (e.source, e.target)
        if e.source == 0:
            v = result.v
            if exact:
                Sp = np.linalg.matrix_power(S, int(bounds.get(key, e.delay)))
                out[key] = (v @ Sp.T)[:, None, :]
            else:
                out[key] = v
        elif exact and key in result.predictions:
            out[key] = result.predictions[key][:, None, :]
        elif not exact and result.xi is not None:
            out[key] = result.xi[:, e.source - 1, :]
        else:
            out[key] = np.zeros((K + 1, 0))
    return out


def arrival_ns(send_ns: Array, delay: Array, latency_s: Array | None, grid: Array) -> Array:
    """Arrival instants (ns) that read back as ``delay``: ``send + latency`` (or the grid
    instant ``s + d``), placed in ``(grid[s + d - 1], grid[s + d]]``.

    ``grid`` holds the step instants ``0..K + max(delay)``; ``delay >= 1``.

    Examples
    --------
    >>> grid = np.arange(6) * 10
    >>> arrival_ns(np.array([0, 10]), np.array([1, 2]), np.array([0.0, 12e-9]), grid).tolist()
    [1, 22]
    """
    s = np.searchsorted(grid, send_ns)
    hi = grid[s + delay]
    lo = grid[s + delay - 1] + 1
    if latency_s is None:
        return hi
    got = send_ns + np.round(np.nan_to_num(latency_s) * _NS).astype(np.int64)
    got = np.where(np.isfinite(latency_s), got, hi)
    return np.clip(got, lo, hi)


def _grid(t0_ns: int, dt: float, n: int) -> Array:
    return int(t0_ns) + np.round(np.arange(n) * dt * _NS).astype(np.int64)


def write_mcap(result: SimulationResult, path: str | Path, *, t0_ns: int = 0) -> Path:
    """Write a simulated run as MCAP (module docstring), atomically.

    Parameters
    ----------
    result : SimulationResult
        A run over a channel (not ``delay-free``), with its observers recorded for ``xi``.
    path : str or Path
    t0_ns : int
        The instant of step 0 (ns since any origin).

    Returns
    -------
    Path

    Examples
    --------
    >>> import tempfile, os
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.simulate import simulate
    >>> res = simulate(paper_example(steps=20), method="exact")
    >>> p = write_mcap(res, os.path.join(tempfile.mkdtemp(), "run.mcap"))
    >>> from predsync.scenario.mcap_in import read_recording
    >>> rec = read_recording(p)
    >>> rec.metadata["kind"], len(rec.windows), int(rec.windows[(0, 1)][2][0])
    ('run', 7, 0)
    """
    from predsync.core.fileio import atomic_path

    net = result.network
    if net is None:
        raise PredsyncError("--mcap: method delay-free sends no message (no channel to record)")
    sc = result.scenario
    K = result.steps
    dt = 1.0 if sc.dt is None else float(sc.dt)
    real = net.realization
    md = real.message_delay
    lat = real.latency_s
    grid = _grid(t0_ns, dt, K + 2 + int(max(int(md.max(initial=1)), 1)))
    payloads = window_payloads(result)
    meta = {
        "kind": "run",
        "scenario": sc.name,
        "method": result.method,
        "controller": result.controller,
        "receive": net.receive,
        "send": net.send,
        "dt": repr(dt),
        "time": "seconds" if sc.dt is not None else "steps (1 s per step: no dt)",
        "t0_ns": str(int(t0_ns)),
        "steps": str(K),
        "realization": real.source,
        "payload": "exact: Z_j(s, tau_bar) (one row); other methods: xi_j(s)",
    }
    rows: list[tuple[int, int, int, int, int]] = []  # (log, order, edge, stamp, send)
    for n in range(len(real.edges)):
        s = np.flatnonzero(md[n] >= 0)
        send = grid[s]
        arr = arrival_ns(send, md[n, s].astype(np.int64), None if lat is None else lat[n, s], grid)
        rows.extend(zip(arr.tolist(), [1] * s.size, [n] * s.size, s.tolist(), send.tolist(),
                        strict=True))  # fmt: skip
    order = sorted(rows)
    with atomic_path(path) as tmp:
        with Recorder(tmp, meta) as rec:
            samples = _samples(result, grid)
            events = sorted(
                [(t, 0, idx) for idx, (t, *_r) in enumerate(samples)]
                + [(r[0], 1, idx) for idx, r in enumerate(order)]
            )
            for _t, what, idx in events:
                if what == 0:
                    t, node, kind, value = samples[idx]
                    rec.sample(node, kind, value, t)
                else:
                    a, _o, n, k, snd = order[idx]
                    j, i = real.edges[n]
                    rec.window(j, i, k, payloads[(j, i)][k], snd, a)
    return Path(path)


def _samples(result: SimulationResult, times: Array) -> list[tuple[int, int, str, Array]]:
    """``(time, node, kind, value)`` of every step's ``v``, ``y``, ``e``, ``xi``."""
    out: list[tuple[int, int, str, Array]] = []
    N = result.scenario.N
    for k in range(result.steps + 1):
        t = int(times[k])
        out.append((t, 0, "v", result.v[k]))
        for i in range(1, N + 1):
            out.append((t, i, "y", result.y[k, i - 1]))
            out.append((t, i, "e", result.e[k, i - 1]))
            if result.xi is not None:
                out.append((t, i, "xi", result.xi[k, i - 1]))
    return out
