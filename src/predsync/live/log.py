"""The log of one live process: what it measured, computed, sent and received.

A node process keeps preallocated arrays for steps ``0..K`` (:class:`NodeLog`) and, after
every step, writes that step's row to its stdout (:meth:`NodeLog.stream`): the launcher
reads it through whatever carries the node's stdout (a pipe, ``ip netns exec``, ``ssh``),
so a node needs no file system shared with the launcher, and the launcher is the only
writer of the run's folder. There, :class:`LogSink` rebuilds the arrays and writes
``DIR/logs/node_<i>.npz`` atomically (temporary file, rename) every ``flush_every`` steps
and when the node ends, so a crash of the node loses nothing it said and a crash of the
launcher at most the steps since the last flush. Arrays (``-1`` means none, ``nan`` not
recorded):

=================== ============== ====================================================
name                shape          meaning
=================== ============== ====================================================
``lateness_ns``     (K+1,)         step start minus its deadline ``t0 + k * period``
``compute_ns``      (K+1,)         inbox, node step, publish, actuate
``sent_ns``         (K+1,)         wall-clock time the step's messages were published
``due_ns``          (K+1,)         the step's deadline on this host's wall clock
``clock_offset_ns`` (K+1,)         the estimated exosystem clock minus this node's
``clock_drift_ppb`` (K+1,)         its estimated drift (ppb: the offset gains this per s)
``v``               (K+1, q)       exosystem state (node 0)
``x, u, xi, xhat``  (K+1, ...)     state (plant ``state()``), input, observers (agents)
``meas``            (K+1, ...)     what the plant measured
``pred_<r>``        (K+1, q)       ``Xi_{i,r}(k)`` sent to ``r`` (exact method)
``used_<j>``        (K+1,)         stamp of the message used from ``j`` at ``k``
``miss_<j>``        (K+1,)         1 if the message stamped ``k - tau_bar`` had not arrived
``fill_<j>``        (K+1,)         1 if entries were filled by ``S``
``rx``              (M, 5) int64   received: source, stamp, arrival, recv ns, src ns
``rx_delivered``    (M,) int64     the step each was handed to the node
``sync``            (M, 4) int64   the time transfers' four timestamps ``t1..t4``
=================== ============== ====================================================

In ``rx``, *arrival* is the step during which the message came off the network, and
``rx_delivered`` the step it was handed to the node (held until its stamp plus the
channel's delay; ``-1``: dropped by the emulated channel, docs/live.md#emulated-channels---emulate).
Received messages are also appended, as they are streamed, to ``node_<i>.rx`` (raw
``int64`` records of the six columns :data:`RX_COLUMNS`): the realization of a node's
in-edges survives the launcher's own death.

Scalars: ``node``, ``steps_done`` (steps completed), ``status`` (``running``, ``done``,
``stopped``, ``error``), ``t0_ns`` (the start instant on the exosystem's clock),
``period_ns``, and what the node reported (``clock_error_ns``, ``clock_error_ppb``).

Examples
--------
A node's log streamed and rebuilt by the launcher's sink:

>>> import tempfile, pathlib
>>> log = NodeLog(node=1, steps=3)
>>> log.array("xi", (2,))[0] = [1.0, 2.0]
>>> log.received(0, stamp=0, seen=1, delivered=2, recv_ns=10, src_ns=5)
>>> log.steps_done = 1
>>> sink = LogSink(pathlib.Path(tempfile.mkdtemp()) / "node_1.npz", node=1, steps=3)
>>> for line in log.stream(0).splitlines():
...     _ = sink.apply(line)
>>> sink.flush("done")
>>> d = load_log(sink.path)
>>> d["xi"][0], d["rx"].tolist(), d["rx_delivered"].tolist(), str(d["status"])
(array([1., 2.]), [[0, 0, 1, 10, 5]], [2], 'done')
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core.fileio import atomic_path

__all__ = ["NodeLog", "LogSink", "load_log", "load_journal", "log_path", "RX_COLUMNS"]

#: the columns of a received-message record (stream and journal)
RX_COLUMNS = ("source", "stamp", "seen", "delivered", "recv_ns", "src_ns")
#: the columns of ``rx`` in a log file, and the one kept apart as ``rx_delivered``
RX_FILE = [0, 1, 2, 4, 5]
RX_DELIVERED = 3


def log_path(log_dir: str | Path, node: int) -> Path:
    """``log_dir/node_<node>.npz``."""
    return Path(log_dir) / f"node_{node}.npz"


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _unb64(text: str, dtype=np.int64) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype=dtype)


class NodeLog:
    """Preallocated per-step arrays of one process (in memory; :meth:`stream` sends them)."""

    def __init__(self, node: int, steps: int) -> None:
        self.node = int(node)
        self.K = int(steps)
        self.arrays: dict[str, np.ndarray] = {}
        self.fills: dict[str, Any] = {}
        self._rx: list[tuple[int, ...]] = []
        self._sync: list[tuple[int, int, int, int]] = []
        self._sent_rx = 0
        self._sent_sync = 0
        self._cols: list[str] = []
        self.steps_done = 0
        self.meta: dict[str, int] = {}
        self.array("lateness_ns", (), np.int64, fill=-1)
        self.array("compute_ns", (), np.int64, fill=-1)

    def array(self, name: str, shape: tuple, dtype=float, fill=np.nan) -> np.ndarray:
        """The array ``name`` of shape ``(K+1, *shape)``, created on first use."""
        a = self.arrays.get(name)
        if a is None:
            a = self.arrays[name] = np.full((self.K + 1, *shape), fill, dtype=dtype)
            self.fills[name] = fill
        return a

    def received(
        self, source: int, stamp: int, seen: int, delivered: int, recv_ns: int, src_ns: int
    ) -> None:
        """Record one received message (the columns of :data:`RX_COLUMNS`)."""
        self._rx.append((source, stamp, seen, delivered, recv_ns, src_ns))

    def synced(self, t1: int, t2: int, t3: int, t4: int) -> None:
        """Record one time transfer (:mod:`predsync.live.timesync`)."""
        self._sync.append((t1, t2, t3, t4))

    # -- the stream (node side) --------------------------------------------------------
    def stream(self, k: int) -> str:
        """The lines that carry step ``k`` and what was received since the last call.

        ``COLS <json>`` when the set of arrays changed, ``ROW <k> <base64>`` with row ``k``
        of every array, ``RX <base64>`` and ``SYNC <base64>`` with the new records.
        """
        out = []
        if len(self._cols) != len(self.arrays):
            self._cols = list(self.arrays)
            cols = [
                [n, self.arrays[n].dtype.str, list(self.arrays[n].shape[1:]), _fill(self.fills[n])]
                for n in self._cols
            ]
            out.append("COLS " + json.dumps(cols))
        row = b"".join(self.arrays[n][k].tobytes() for n in self._cols)
        out.append(f"ROW {k} {base64.b64encode(row).decode('ascii')}")
        if len(self._rx) > self._sent_rx:
            out.append("RX " + _b64(np.array(self._rx[self._sent_rx :], dtype=np.int64)))
            self._sent_rx = len(self._rx)
        if len(self._sync) > self._sent_sync:
            out.append("SYNC " + _b64(np.array(self._sync[self._sent_sync :], dtype=np.int64)))
            self._sent_sync = len(self._sync)
        return "\n".join(out) + "\n"

    def meta_line(self) -> str:
        """``META <json>``: the scalars (:attr:`meta`)."""
        return "META " + json.dumps(self.meta) + "\n"

    def as_dict(self, status: str = "running") -> dict[str, Any]:
        """Everything so far, as :func:`load_log` returns it."""
        rx = np.array(self._rx, dtype=np.int64).reshape(-1, len(RX_COLUMNS))
        return {
            "node": np.int64(self.node),
            "steps_done": np.int64(self.steps_done),
            "status": np.str_(status),
            "rx": rx[:, RX_FILE],
            "rx_delivered": rx[:, RX_DELIVERED],
            "sync": np.array(self._sync, dtype=np.int64).reshape(-1, 4),
            **{k: np.int64(v) for k, v in self.meta.items()},
            **self.arrays,
        }


def _fill(v: Any) -> Any:
    return None if isinstance(v, float) and v != v else v


class LogSink:
    """The launcher's copy of one node's log, rebuilt from its stream and written to ``path``.

    Rows are kept as the node sent them and decoded together when the log is written
    (:meth:`flush`): the launcher reads every node's stream while the run goes, and one
    ``frombuffer`` per column over 50 rows costs what one per column and row would for one.

    Parameters
    ----------
    path : Path
        ``DIR/logs/node_<i>.npz``; the journal ``node_<i>.rx`` goes beside it.
    node, steps : int
    """

    def __init__(self, path: str | Path, node: int, steps: int) -> None:
        self.path = Path(path)
        self.log = NodeLog(node, steps)
        self._cols: list[tuple[str, np.dtype, tuple, int]] = []
        self._width = 0  # bytes of a row
        self._rows: list[tuple[int, bytes]] = []
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
        self._journal: int | None = os.open(self.path.with_suffix(".rx"), flags, 0o666)

    @property
    def steps_done(self) -> int:
        """The node's steps completed so far (rows streamed)."""
        return self.log.steps_done

    def _decode(self) -> None:
        """Write the rows received since the last call into the arrays."""
        if not self._rows:
            return
        ks = np.array([k for k, _ in self._rows])
        raw = b"".join(row for _, row in self._rows)
        self._rows = []
        table = np.frombuffer(raw, dtype=np.uint8).reshape(ks.size, self._width)
        at = 0
        for name, dtype, shape, size in self._cols:
            nbytes = size * dtype.itemsize
            block = np.ascontiguousarray(table[:, at : at + nbytes]).view(dtype)
            self.log.arrays[name][ks] = block.reshape(ks.size, *shape)
            at += nbytes

    def apply(self, line: str) -> bool:
        """Take one line of the node's stream; ``False`` if it is not a log line."""
        word, _, rest = line.partition(" ")
        log = self.log
        if word == "ROW":
            k_text, _, data = rest.partition(" ")
            k = int(k_text)
            row = base64.b64decode(data)
            if len(row) != self._width:
                raise ValueError(f"a row of {len(row)} bytes does not fit the columns")
            self._rows.append((k, row))
            log.steps_done = max(log.steps_done, k + 1)
        elif word == "COLS":
            self._decode()  # the rows so far have the layout so far
            self._cols = []
            for name, dt, shape, fill in json.loads(rest):
                dtype = np.dtype(dt)
                log.array(name, tuple(shape), dtype, np.nan if fill is None else fill)
                self._cols.append((name, dtype, tuple(shape), int(np.prod(shape, dtype=int))))
            self._width = sum(size * dt.itemsize for _, dt, _, size in self._cols)
        elif word == "RX":
            recs = _unb64(rest).reshape(-1, len(RX_COLUMNS))
            log._rx.extend(map(tuple, recs.tolist()))
            if self._journal is not None:
                os.write(self._journal, recs.tobytes())
        elif word == "SYNC":
            for a, b, c, d in _unb64(rest).reshape(-1, 4).tolist():
                log._sync.append((a, b, c, d))
        elif word == "META":
            log.meta.update({k: int(v) for k, v in json.loads(rest).items()})
        else:
            return False
        return True

    def flush(self, status: str = "running") -> None:
        """Write everything so far to :attr:`path`, atomically."""
        self._decode()
        with atomic_path(self.path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **self.log.as_dict(status))

    def close(self) -> None:
        """Close the journal."""
        if self._journal is not None:
            os.close(self._journal)
            self._journal = None


def load_log(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a log written by :meth:`LogSink.flush`.

    If the journal ``node_<i>.rx`` beside it holds more received messages than the last
    flush (the launcher died in between), ``rx`` is taken from the journal.
    """
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    journal = load_journal(Path(path).with_suffix(".rx"))
    if journal is not None and journal.shape[0] > out["rx"].shape[0]:
        out["rx"], out["rx_delivered"] = journal[:, RX_FILE], journal[:, RX_DELIVERED]
    return out


def load_journal(path: str | Path) -> np.ndarray | None:
    """The ``(M, 6)`` records of a journal (``None`` if there is none)."""
    path = Path(path)
    if not path.exists():
        return None
    raw = np.fromfile(path, dtype=np.int64)
    n = len(RX_COLUMNS)
    return raw[: raw.size - raw.size % n].reshape(-1, n)
