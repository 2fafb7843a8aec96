"""Recordings in: per-message send and arrival times from an MCAP file (docs/traces.md#mcap).

An MCAP message has two timestamps, ``publish_time`` and ``log_time``; predsync reads the
first as the message's **send** instant and the second as its **arrival** (what predsync's
own recordings write, :mod:`predsync.simulation.mcap`). Only the MCAP records are read
(``mcap.reader.make_reader``), no message is decoded, except the ``stamp`` of predsync's own
``predsync_msgs/msg/Window`` messages, which sits at a fixed place of their CDR bytes.

* :func:`read_recording` -- the windows of the chosen topics (default: predsync's
  ``/predsync/edge_{j}_{i}``), per edge, with their stamps when the file is predsync's; the
  step instants of every node (the ``log_time`` of its samples on ``/predsync/agent_{i}/y``
  and ``/predsync/exosystem/v``); and predsync's metadata record (``predsync``: kind of
  run, ``dt``, ``t0_ns``, ``steps``, receive policy ...), empty for another tool's file.
* :func:`predsync.scenario.trace.read_trace_mcap` builds a trace of them (this module
  imports no trace).
* :func:`parse_topic_map` -- ``"/a=0:1,/b=1:2"`` to ``{"/a": (0, 1), "/b": (1, 2)}``.

Examples
--------
>>> parse_topic_map("/car1/cmd=0:1, /car2/cmd = car1:car2")
{'/car1/cmd': (0, 1), '/car2/cmd': ('car1', 'car2')}
"""

from __future__ import annotations

import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core.errors import TraceError

__all__ = [
    "EDGE_TOPIC",
    "METADATA_NAME",
    "Recording",
    "edge_topic",
    "agent_topic",
    "parse_topic_map",
    "read_recording",
]

#: predsync's window topics: ``/predsync/edge_{j}_{i}``
EDGE_TOPIC = re.compile(r"/predsync/edge_(\d+)_(\d+)")
#: the name of predsync's metadata record
METADATA_NAME = "predsync"
_NS = 1_000_000_000

Array = np.ndarray
Edge = tuple[Any, Any]


def edge_topic(j: int, i: int) -> str:
    """The ROS 2 topic of the edge ``(j, i)``: ``/predsync/edge_{j}_{i}``."""
    return f"/predsync/edge_{int(j)}_{int(i)}"


def agent_topic(i: int, kind: str) -> str:
    """``/predsync/agent_{i}/{kind}`` (``y``, ``e``, ``xi``), ``/predsync/exosystem/v`` for
    node 0."""
    return "/predsync/exosystem/v" if int(i) == 0 else f"/predsync/agent_{int(i)}/{kind}"


def parse_topic_map(text: str) -> dict[str, Edge]:
    """``TOPIC=FROM:TO`` pairs, comma separated, to ``{topic: (from, to)}`` (integers where
    they are integers, else node names).

    Raises
    ------
    TraceError
        One line naming the pair that is not ``TOPIC=FROM:TO``.
    """
    out: dict[str, Edge] = {}
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        topic, eq, ends = part.partition("=")
        a, colon, b = ends.partition(":")
        if not (eq and colon and topic.strip() and a.strip() and b.strip()):
            raise TraceError(
                f"--topic-map: expected TOPIC=FROM:TO pairs separated by commas, got {part!r}"
            )
        out[topic.strip()] = (_node(a), _node(b))
    if not out:
        raise TraceError("--topic-map: expected at least one TOPIC=FROM:TO pair")
    return out


def _node(text: str) -> int | str:
    t = text.strip()
    return int(t) if re.fullmatch(r"\d+", t) else t


@dataclass(eq=False)
class Recording:
    """What :func:`read_recording` found.

    Attributes
    ----------
    path : str
    metadata : dict of str
        predsync's metadata record (empty: another tool's file).
    windows : dict edge -> (publish_ns, log_ns, stamp) int64 arrays
        Per edge, in publish order; ``stamp`` ``-1`` for a foreign message.
    instants : dict node -> (K+1,) int64 array
        Each node's step instants (ns): the ``log_time`` of its samples, in step order.
    """

    path: str
    metadata: dict[str, str] = field(default_factory=dict)
    windows: dict[Edge, tuple[Array, Array, Array]] = field(default_factory=dict)
    instants: dict[int, Array] = field(default_factory=dict)

    @property
    def predsync(self) -> bool:
        """Whether predsync wrote the file (its metadata record is there)."""
        return bool(self.metadata)


def _stamp(raw: bytes, topic: str, path: str) -> int:
    """The ``stamp`` of a CDR-encoded ``Window`` (``sender``, ``receiver`` are two uint32,
    then the int64 ``stamp``, aligned to 8 after the 4-byte encapsulation header)."""
    if len(raw) < 20 or raw[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise TraceError(f"{path}: {topic}: not a CDR-encoded predsync_msgs/msg/Window message")
    endian = "<" if raw[1] == 1 else ">"
    return int(struct.unpack_from(endian + "q", raw, 12)[0])


def read_recording(path: str | Path, topic_map: Mapping[str, Edge] | None = None) -> Recording:
    """The windows, node instants and metadata of an MCAP file.

    Parameters
    ----------
    path : str or Path
    topic_map : mapping topic -> (from, to), optional
        The topics to read as edges. Default: predsync's ``/predsync/edge_{j}_{i}`` topics.

    Raises
    ------
    TraceError
        One line: not an MCAP file, a topic of ``topic_map`` not in it, no edge topic.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = str(path)
    if not Path(p).is_file():
        raise TraceError(f"{p}: no such file")
    rec = Recording(p)
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            topics = sorted({ch.topic for ch in summary.channels.values()}) if summary else []
            for md in reader.iter_metadata():
                if md.name == METADATA_NAME:
                    rec.metadata = dict(md.metadata)
            if topic_map is None:
                tmap: dict[str, Edge] = {}
                for t in topics:
                    m = EDGE_TOPIC.fullmatch(t)
                    if m:
                        tmap[t] = (int(m.group(1)), int(m.group(2)))
                if not tmap:
                    raise TraceError(
                        f"{p}: no /predsync/edge_j_i topic (a recording of another tool needs "
                        "--topic-map TOPIC=FROM:TO,...)"
                    )
            else:
                tmap = dict(topic_map)
                missing = [t for t in tmap if t not in topics]
                if missing:
                    raise TraceError(
                        f"{p}: --topic-map: topic {missing[0]} is not in the file (topics: "
                        f"{', '.join(topics[:8])}{' ...' if len(topics) > 8 else ''})"
                    )
            own = rec.predsync
            samples = {t: int(m.group(1)) for t in topics
                       if (m := re.fullmatch(r"/predsync/agent_(\d+)/y", t))}  # fmt: skip
            if "/predsync/exosystem/v" in topics:
                samples["/predsync/exosystem/v"] = 0
            data: dict[str, list[tuple[int, int, int]]] = {t: [] for t in tmap}
            inst: dict[int, list[tuple[int, int]]] = {n: [] for n in samples.values()}
            wanted = list(tmap) + (list(samples) if own else [])
            for _schema, channel, message in reader.iter_messages(
                topics=wanted, log_time_order=False
            ):
                t = channel.topic
                if t in tmap:
                    stamp = _stamp(message.data, t, p) if own else -1
                    data[t].append((message.publish_time, message.log_time, stamp))
                else:
                    inst[samples[t]].append((message.sequence, message.log_time))
    except McapError as exc:
        raise TraceError(f"{p}: not a readable MCAP file ({exc})") from None
    except (OSError, struct.error, ValueError) as exc:
        if isinstance(exc, TraceError):
            raise
        raise TraceError(f"{p}: not a readable MCAP file ({type(exc).__name__})") from None
    for t, edge in tmap.items():
        arr = np.asarray(data[t], dtype=np.int64).reshape(-1, 3)
        arr = arr[np.argsort(arr[:, 0], kind="stable")]
        rec.windows[edge] = (arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy())
    for n, rows in inst.items():
        a = np.asarray(rows, dtype=np.int64).reshape(-1, 2)
        rec.instants[n] = a[np.argsort(a[:, 0], kind="stable"), 1].copy()
    return rec
