"""The live runtime's wire format against ROS 2's: bytes, type name and topic name.

ROS 2 is not installed here; ``rosbags`` (a pure-Python implementation of ROS 2's CDR
serialization and of the ``.msg`` format) is the independent reference for the bytes, and
DDS discovery data seen from another process are the reference for the names.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from predsync.live.messages import ROS_PACKAGE, Window, to_window, topic_name

MSG = Path(__file__).resolve().parents[1] / "src" / "predsync" / "live" / "msg" / "Window.msg"
CLOCK_MSG = MSG.with_name("ClockSync.msg")


def _rosbags_store():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(MSG.read_text(), f"{ROS_PACKAGE}/msg/Window"))
    store.register(get_types_from_msg(CLOCK_MSG.read_text(), f"{ROS_PACKAGE}/msg/ClockSync"))
    return store


STORE = _rosbags_store()


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
    st.integers(-(2**63), 2**63 - 1),
    arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 3))),
)
def test_samples_are_ros2_cdr_of_the_shipped_msg(sender, receiver, stamp, value):
    name = f"{ROS_PACKAGE}/msg/Window"
    W = STORE.types[name]
    ros = W(
        sender=sender,
        receiver=receiver,
        stamp=stamp,
        shape=np.array(value.shape, dtype=np.uint32),
        data=value.ravel(),
    )
    ours = to_window(sender, receiver, 0, value)
    ours.stamp = stamp
    assert ours.serialize() == bytes(STORE.serialize_cdr(ros, name))
    back = STORE.deserialize_cdr(ours.serialize(), name)
    assert back.stamp == stamp and np.array_equal(back.data, value.ravel(), equal_nan=True)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
    st.lists(st.integers(-(2**63), 2**63 - 1), min_size=3, max_size=3),
)
def test_time_transfer_samples_are_ros2_cdr_of_the_shipped_msg(node, seq, ts):
    from predsync.live.messages import ClockSync

    name = f"{ROS_PACKAGE}/msg/ClockSync"
    ros = STORE.types[name](node=node, seq=seq, t1=ts[0], t2=ts[1], t3=ts[2])
    ours = ClockSync(node=node, seq=seq, t1=ts[0], t2=ts[1], t3=ts[2])
    assert ours.serialize() == bytes(STORE.serialize_cdr(ros, name))
    assert ClockSync.__idl_typename__ == "predsync_msgs::msg::dds_::ClockSync_"


def test_another_process_sees_ros2_type_and_topic_names():
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    from cyclonedds.domain import DomainParticipant

    from predsync.live.transport import loopback_config, pick_domain

    dom = pick_domain()
    env = dict(os.environ, CYCLONEDDS_URI=loopback_config(2))
    writer = (
        "import sys, time; from predsync.live.transport import Transport; "
        f"t = Transport({dom.id}, 1, {{3: 11}}, {{}}); print('up', flush=True); "
        "sys.stdin.read(); t.close()"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", writer],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    saved = os.environ.get("CYCLONEDDS_URI")
    os.environ["CYCLONEDDS_URI"] = env["CYCLONEDDS_URI"]
    try:
        assert proc.stdout.readline().strip() == "up"
        dp = DomainParticipant(dom.id)
        reader = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
        seen = {}
        end = time.monotonic() + 20
        while not seen and time.monotonic() < end:
            for s in reader.take(N=64):
                if getattr(s, "topic_name", "").startswith("rt/predsync/"):
                    seen[s.topic_name] = s.type_name
            time.sleep(0.05)
        assert seen == {topic_name(1, 3): Window.__idl_typename__}
        assert seen["rt/predsync/edge_1_3"] == "predsync_msgs::msg::dds_::Window_"
        del reader, dp
    finally:
        if saved is None:
            os.environ.pop("CYCLONEDDS_URI", None)
        else:
            os.environ["CYCLONEDDS_URI"] = saved
        proc.stdin.close()
        proc.wait(10)
        dom.release()
