"""The log of one live process: what it measured, computed, sent and received.

Each process keeps preallocated arrays for steps ``0..K`` and writes them to
``DIR/logs/node_<i>.npz`` atomically (temporary file, rename) every ``flush_every`` steps
and at the end, so a crash loses at most the steps since the last flush and never leaves
a half-written file. Arrays (``-1`` means none, ``nan`` not recorded):

=================== ============== ====================================================
name                shape          meaning
=================== ============== ====================================================
``lateness_ns``     (K+1,)         step start minus its deadline ``t0 + k * period``
``compute_ns``      (K+1,)         inbox, node step, publish, actuate
``sent_ns``         (K+1,)         wall-clock time the step's messages were published
``v``               (K+1, q)       exosystem state (node 0)
``x, u, xi, xhat``  (K+1, ...)     state (plant ``state()``), input, observers (agents)
``meas``            (K+1, ...)     what the plant measured
``pred_<r>``        (K+1, q)       ``Xi_{i,r}(k)`` sent to ``r`` (exact method)
``used_<j>``        (K+1,)         stamp of the message used from ``j`` at ``k``
``miss_<j>``        (K+1,)         1 if the message stamped ``k - tau_bar`` had not arrived
``fill_<j>``        (K+1,)         1 if entries were filled by ``S``
``rx``              (M, 5) int64   received: source, stamp, arrival step, recv ns, src ns
=================== ============== ====================================================

Received messages are also appended, as they are delivered, to ``node_<i>.rx`` (raw
``int64`` records of the five ``rx`` columns, one ``write`` per step): the kernel keeps
what was written even if the process is killed the next instant, so the realization of
a crashed process's in-edges survives it and its run can still be replayed.

Scalars: ``node``, ``steps_done`` (steps completed), ``status`` (``running``, ``done``,
``stopped``, ``error``), ``t0_ns`` (the start instant, wall clock), ``period_ns``.

Examples
--------
>>> import tempfile, pathlib
>>> log = NodeLog(pathlib.Path(tempfile.mkdtemp()) / "node_1.npz", node=1, steps=3)
>>> log.array("xi", (2,))[0] = [1.0, 2.0]
>>> log.received(0, stamp=0, arrival=1, recv_ns=10, src_ns=5)
>>> log.steps_done = 1
>>> log.flush("done")
>>> d = load_log(log.path)
>>> d["xi"][0], d["rx"].tolist(), str(d["status"])
(array([1., 2.]), [[0, 0, 1, 10, 5]], 'done')
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core.fileio import atomic_path

__all__ = ["NodeLog", "load_log", "load_journal", "log_path"]


def log_path(log_dir: str | Path, node: int) -> Path:
    """``log_dir/node_<node>.npz``."""
    return Path(log_dir) / f"node_{node}.npz"


class NodeLog:
    """Preallocated per-step arrays of one process, flushed atomically."""

    def __init__(self, path: str | Path, node: int, steps: int) -> None:
        self.path = Path(path)
        self.node = int(node)
        self.K = int(steps)
        self.arrays: dict[str, np.ndarray] = {}
        self._rx: list[tuple[int, int, int, int, int]] = []
        self._pending: list[tuple[int, int, int, int, int]] = []
        self._journal: int | None = None
        self.steps_done = 0
        self.meta: dict[str, int] = {}
        self.array("lateness_ns", (), np.int64, fill=-1)
        self.array("compute_ns", (), np.int64, fill=-1)

    def array(self, name: str, shape: tuple, dtype=float, fill=np.nan) -> np.ndarray:
        """The array ``name`` of shape ``(K+1, *shape)``, created on first use."""
        a = self.arrays.get(name)
        if a is None:
            a = self.arrays[name] = np.full((self.K + 1, *shape), fill, dtype=dtype)
        return a

    def received(self, source: int, stamp: int, arrival: int, recv_ns: int, src_ns: int) -> None:
        """Record one received message."""
        self._rx.append((source, stamp, arrival, recv_ns, src_ns))
        if self._journal is not None:
            self._pending.append((source, stamp, arrival, recv_ns, src_ns))

    def open_journal(self) -> None:
        """Start appending received messages to ``node_<i>.rx`` (see :meth:`commit`)."""
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
        self._journal = os.open(self.path.with_suffix(".rx"), flags, 0o666)

    def commit(self) -> None:
        """Append the messages received since the last call to the journal (one write)."""
        if self._journal is not None and self._pending:
            os.write(self._journal, np.array(self._pending, dtype=np.int64).tobytes())
            self._pending.clear()

    def close(self) -> None:
        """Close the journal."""
        if self._journal is not None:
            self.commit()
            os.close(self._journal)
            self._journal = None

    def as_dict(self, status: str = "running") -> dict[str, Any]:
        """Everything so far, as :func:`load_log` returns it."""
        return {
            "node": np.int64(self.node),
            "steps_done": np.int64(self.steps_done),
            "status": np.str_(status),
            "rx": np.array(self._rx, dtype=np.int64).reshape(-1, 5),
            **{k: np.int64(v) for k, v in self.meta.items()},
            **self.arrays,
        }

    def flush(self, status: str = "running") -> None:
        """Write everything so far to :attr:`path`, atomically."""
        with atomic_path(self.path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **self.as_dict(status))


def load_log(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a log written by :meth:`NodeLog.flush`.

    If the journal ``node_<i>.rx`` beside it holds more received messages than the last
    flush (the process died in between), ``rx`` is taken from the journal.
    """
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    journal = load_journal(Path(path).with_suffix(".rx"))
    if journal is not None and journal.shape[0] > out["rx"].shape[0]:
        out["rx"] = journal
    return out


def load_journal(path: str | Path) -> np.ndarray | None:
    """The ``(M, 5)`` records of a journal (``None`` if there is none)."""
    path = Path(path)
    if not path.exists():
        return None
    raw = np.fromfile(path, dtype=np.int64)
    return raw[: raw.size - raw.size % 5].reshape(-1, 5)
