"""The wire format of the live runtime: one DDS topic per edge, ROS 2 names and types.

Each edge ``(j, i)`` of the scenario (exosystem edges included) is one topic,
``rt/predsync/edge_<j>_<i>``: ROS 2 sees it as the topic ``/predsync/edge_<j>_<i>`` of
type ``predsync_msgs/msg/Window`` (the ``rt/`` prefix and the ``dds_`` mangling are how
ROS 2 names its topics and types on DDS). A topic per edge, rather than a topic per
sender with a key, keeps ROS 2's keyless topics, lets each receiver subscribe to exactly
its in-edges, and gives each edge its own history depth.

The sample type is :class:`Window`, wire-identical to ``msg/Window.msg`` of this package
(XCDR1, as ROS 2's Cyclone DDS layer sends). QoS: reliable, volatile, keep-last with a
depth that covers the messages in flight on the edge (:func:`edge_qos`).

Examples
--------
>>> topic_name(1, 3)
'rt/predsync/edge_1_3'
>>> msg = to_window(1, 3, 7, np.arange(6.0).reshape(3, 2))
>>> msg.shape, payload(msg)[2]
([3, 2], array([4., 5.]))
>>> Window.__idl_typename__
'predsync_msgs::msg::dds_::Window_'
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int64, sequence, uint32
from cyclonedds.qos import Policy, Qos

__all__ = [
    "ROS_PACKAGE",
    "Window",
    "ClockSync",
    "topic_name",
    "CLOCK_REQUEST",
    "clock_reply_topic",
    "edge_qos",
    "clock_qos",
    "to_window",
    "payload",
]

#: the ROS 2 package of the message definitions (``msg/Window.msg``)
ROS_PACKAGE = "predsync_msgs"
#: history depth at least this large on every edge
MIN_DEPTH = 8


@dataclass
class Window(IdlStruct, typename=f"{ROS_PACKAGE}::msg::dds_::Window_"):
    """One stamped message on the edge ``sender -> receiver`` (``msg/Window.msg``)."""

    sender: uint32
    receiver: uint32
    stamp: int64
    if TYPE_CHECKING:  # what the fields hold (cyclonedds' IDL annotations are not generics)
        shape: list[int]
        data: list[float]
    else:
        shape: sequence[uint32]
        data: sequence[float64]


@dataclass
class ClockSync(IdlStruct, typename=f"{ROS_PACKAGE}::msg::dds_::ClockSync_"):
    """One two-way time transfer (``msg/ClockSync.msg``, :mod:`predsync.live.timesync`)."""

    node: uint32
    seq: uint32
    t1: int64
    t2: int64
    t3: int64


#: the topic on which agents ask the exosystem for its time (ROS 2: ``/predsync/clock/request``)
CLOCK_REQUEST = "rt/predsync/clock/request"


def clock_reply_topic(i: int) -> str:
    """The topic of the exosystem's answers to agent ``i`` (``/predsync/clock/reply_<i>``)."""
    return f"rt/predsync/clock/reply_{i}"


def clock_qos() -> Qos:
    """Best effort, volatile, keep-last 8, XCDR1: a late exchange is worthless (its round
    trip is long, :class:`~predsync.live.timesync.OffsetEstimator` discards it), a lost one
    is replaced by the next."""
    return Qos(
        Policy.Reliability.BestEffort,
        Policy.Durability.Volatile,
        Policy.History.KeepLast(8),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def topic_name(j: int, i: int) -> str:
    """The DDS topic of the edge ``(j, i)`` (ROS 2: ``/predsync/edge_<j>_<i>``)."""
    return f"rt/predsync/edge_{j}_{i}"


def edge_qos(bound: int, stall: int = 0) -> Qos:
    """Reliable, volatile, keep-last ``max(bound + 2, stall + 1, MIN_DEPTH)``, XCDR1.

    A message stamped ``s`` is used at ``s + tau_bar`` at the latest (``playout``), so at
    most ``tau_bar + 1`` messages of an edge are in flight; the depth covers them with room.
    A node stalled for ``D`` periods (a stopped process, a starved CPU, a network outage)
    loses none of its messages if writer and reader keep ``D + 1``: a stall of ``D`` periods
    spans ``D + 1`` writes, and keep-last overwrites the oldest without telling anyone. The
    depth covers a stall of ``max(tau_bar + 1, stall)`` periods
    (docs/live.md#faults-every-ending-writes-the-result); the
    writer never blocks on it (keep-last), so one stalled node delays no other.
    """
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=100_000_000),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(max(int(bound) + 2, int(stall) + 1, MIN_DEPTH)),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def to_window(sender: int, receiver: int, stamp: int, value: np.ndarray) -> Window:
    """The sample that carries ``value`` (a window or a vector) stamped ``stamp``."""
    arr = np.ascontiguousarray(value, dtype=float)
    return Window(
        sender=int(sender),
        receiver=int(receiver),
        stamp=int(stamp),
        shape=[int(d) for d in arr.shape],
        data=arr.ravel().tolist(),
    )


def payload(msg: Window) -> np.ndarray:
    """The array a :class:`Window` carries."""
    return np.asarray(msg.data, dtype=float).reshape(tuple(msg.shape))
