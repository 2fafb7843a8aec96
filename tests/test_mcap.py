"""Recordings (docs/traces.md#mcap): a run as MCAP with ROS 2 schemas, read back by the
``mcap`` / ``mcap-ros2-support`` readers and by ``rosbags`` independently of predsync's
writer, and replayed from ``publish_time``/``log_time`` to the realization that made it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError
from predsync.scenario.files import loads_scenario
from predsync.simulation.mcap import FLOAT64_MULTI_ARRAY_MSG, window_msg, write_mcap
from predsync.simulation.realization import load_realization, realize
from predsync.simulation.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper_example.toml"
PREDSYNC = [sys.executable, "-m", "predsync"]


def two_agents(edge0: str, network: str = "", dt: str | None = "0.02", steps: int = 120) -> str:
    head = f"dt = {dt}\n" if dt else ""
    return (
        f'name = "rec"\nsteps = {steps}\n{head}'
        "[exosystem]\nS = [[0.9, 0.2], [-0.2, 0.9]]\nF = [[-1.0, 0.0]]\nv0 = [1.0, 0.0]\n"
        "[[agents]]\nA = [[1.0, 0.1], [0.0, 0.9]]\nB = [[0.0], [0.1]]\nC = [[1.0, 0.0]]\n"
        "[[agents]]\nA = [[1.0, 0.1], [0.0, 0.8]]\nB = [[0.0], [0.1]]\nC = [[1.0, 0.0]]\n"
        f"[[edges]]\nfrom = 0\nto = 1\n{edge0}\n"
        "[[edges]]\nfrom = 1\nto = 2\ndelay = 2\njitter = 1\n"
        "[[edges]]\nfrom = 0\nto = 2\ndelay = 3\n"
        f"[network]\nseed = 4\n{network}\n"
    )


def test_the_window_schema_is_the_shipped_msg():
    shipped = (ROOT / "src" / "predsync" / "live" / "msg" / "Window.msg").read_text()
    assert window_msg() == shipped


def test_read_back_by_mcap_and_mcap_ros2(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    sc = loads_scenario(two_agents("delay = 2\njitter_s = 0.05\nloss = 0.2"))
    res = simulate(sc, method="exact")
    p = write_mcap(res, tmp_path / "run.mcap")
    md = res.network.realization.message_delay
    lat = res.network.realization.latency_s
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"predsync_msgs/msg/Window", "std_msgs/msg/Float64MultiArray"}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        assert schemas["std_msgs/msg/Float64MultiArray"].data.decode() == FLOAT64_MULTI_ARRAY_MSG
        topics = {c.topic for c in summary.channels.values()}
        assert {"/predsync/edge_0_1", "/predsync/edge_1_2", "/predsync/edge_0_2"} <= topics
        assert {"/predsync/agent_2/e", "/predsync/agent_1/xi", "/predsync/exosystem/v"} <= topics
        seen = {0: set(), 1: set()}
        for schema, _channel, message, msg in reader.iter_decoded_messages():
            if schema.name != "predsync_msgs/msg/Window":
                assert message.log_time == message.publish_time
                continue
            e = {(0, 1): 0, (1, 2): 1, (0, 2): 2}[(msg.sender, msg.receiver)]
            s = msg.stamp
            assert message.publish_time == round(s * 0.02 * 1e9)  # the send instant
            took = (message.log_time - message.publish_time) / 1e9
            if e == 0:  # drawn in seconds: the latency itself, to the nanosecond
                assert abs(took - lat[0, s]) <= 1.5e-9
                seen[0].add(s)
            else:  # in steps: the arrival step's instant
                assert abs(took - md[e, s] * 0.02) <= 1e-9
                seen[1].add((e, s))
            if e == 2:
                S3 = np.linalg.matrix_power(sc.exosystem.S, 3)
                np.testing.assert_allclose(np.reshape(msg.data, msg.shape), [S3 @ res.v[s]])
            if e == 1:
                np.testing.assert_allclose(msg.data, res.predictions[(1, 2)][s])
    assert seen[0] == set(np.flatnonzero(md[0] >= 0).tolist())  # lost ones are not in it


def test_read_back_by_rosbags(tmp_path):
    from rosbags.highlevel import AnyReader

    res = simulate(loads_scenario(two_agents("delay = 2\njitter = 2")), method="uncompensated")
    p = write_mcap(res, tmp_path / "run.mcap")
    with AnyReader([p]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/predsync/edge_0_1"] == "predsync_msgs/msg/Window"
        assert types["/predsync/agent_1/y"] == "std_msgs/msg/Float64MultiArray"
        assert "predsync_msgs/msg/Window" in reader.typestore.fielddefs
        conns = [c for c in reader.connections if c.topic == "/predsync/edge_1_2"]
        for conn, timestamp, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            np.testing.assert_array_equal(msg.data, res.xi[msg.stamp, 0])  # xi_1(s)
            # rosbags keeps only log_time, the arrival
            d = res.network.realization.message_delay[1, msg.stamp]
            assert timestamp == round((msg.stamp + d) * 0.02 * 1e9)
        conns = [c for c in reader.connections if c.topic == "/predsync/agent_2/e"]
        got = [reader.deserialize(raw, c.msgtype).data[0] for c, _t, raw in
               reader.messages(connections=conns)]  # fmt: skip
        np.testing.assert_array_equal(got, res.e[:, 1, 0])


@settings(max_examples=12, deadline=None)
@given(
    st.sampled_from(
        ["delay = 2\njitter_s = 0.05\nloss = 0.2", "delay_s = 0.031\njitter_s = 0.0137",
         "delay = 1\nlatency_quantiles_s = [0.0, 0.02, 0.02, 0.11]\nburst = "
         "{p_good_to_bad = 0.1, p_bad_to_good = 0.5}", "delay = 3\njitter = 4\nloss = 0.1"]
    ),
    st.integers(0, 2**31),
    st.sampled_from(["0.02", "0.0333", None]),
)  # fmt: skip
def test_a_recording_replays_to_its_realization(tmp_path_factory, edge0, seed, dt):
    if dt is None and "_s" in edge0:
        dt = "0.01"
    text = two_agents(edge0, dt=dt).replace("seed = 4", f"seed = {seed}")
    sc = loads_scenario(text.replace("delay_s = 0.031", 'delay_s = 0.031\nrounding = "ceil"'))
    res = simulate(sc, method="exact", engine="reference")
    p = write_mcap(res, tmp_path_factory.mktemp("m") / "run.mcap")
    back = load_realization(p, sc)
    np.testing.assert_array_equal(back.message_delay, res.network.realization.message_delay)
    again = simulate(sc, method="exact", engine="batched", realization=back)
    assert np.max(np.abs(again.xi - res.xi)) <= 1e-12


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from(["0.1", "0.0"]))
@example(seed=106, loss="0.1")  # a loss 3 steps before the end, read after K: not in flight
def test_a_recordings_trace_counts_lost_what_was_lost_not_what_was_in_flight(
    tmp_path_factory, seed, loss
):
    """Read back as a trace, a run's recording has a lost message for every stamp the
    realization lost, except those sent so late that they could not have arrived before the
    recording ended (its last instant: the last arrival or step ``K``) had they taken the
    edge's largest delivered delay: those might be in flight, not lost, and are left out; a
    network that loses nothing shows no loss."""
    from predsync.scenario.trace import read_trace_mcap

    text = two_agents(f"delay = 2\njitter = 3\nloss = {loss}", dt="0.02")
    sc = loads_scenario(text.replace("seed = 4", f"seed = {seed}"))
    res = simulate(sc, method="exact", engine="reference")
    tr = read_trace_mcap(write_mcap(res, tmp_path_factory.mktemp("m") / "run.mcap"))
    md, K = res.network.realization.message_delay, sc.steps
    s = np.arange(K + 1)
    end = max(K, int(max((s + d)[d >= 0].max() for d in md)))  # in steps
    for e, edge in enumerate(sc.edges):
        d_max = md[e][md[e] >= 0].max()
        lost = int(np.isnan(tr.edges[(edge.source, edge.target)].recv_time).sum())
        # an arrival exactly at the end may be placed a nanosecond either side of it
        surely, maybe = s + d_max < end, s + d_max <= end
        assert ((md[e] == -1) & surely).sum() <= lost <= ((md[e] == -1) & maybe).sum()
        if loss == "0.0":
            assert lost == 0


def test_another_tools_recording_with_a_topic_map(tmp_path):
    from mcap_ros2.writer import Writer

    from predsync.scenario.mcap_in import parse_topic_map
    from predsync.simulation.realization import realization_from_mcap

    p = tmp_path / "car.mcap"
    lat_ms = [3, 25, 41, 7]
    with open(p, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef("std_msgs/msg/Float64", "float64 data")
        for k, ms in enumerate(lat_ms):
            t = 10**9 + k * 20_000_000
            w.write_message("/car1/cmd", s, {"data": 0.0}, log_time=t + ms * 10**6, publish_time=t)
        w.finish()
    sc = loads_scenario(two_agents("delay = 1"))
    real = realization_from_mcap(p, sc, topic_map=parse_topic_map("/car1/cmd=0:1"))
    # latency 3, 25, 41, 7 ms at dt = 20 ms: the first instants at or after, cycled
    assert real.message_delay[0, :8].tolist() == [1, 2, 3, 1] * 2
    np.testing.assert_array_equal(real.message_delay[1:], realize(sc).message_delay[1:])
    with pytest.raises(PredsyncError, match="topic /nope is not in the file"):
        realization_from_mcap(p, sc, topic_map=parse_topic_map("/nope=0:1"))
    with pytest.raises(PredsyncError, match="edge 2 -> 1 of the recording is not an edge"):
        realization_from_mcap(p, sc, topic_map=parse_topic_map("/car1/cmd=2:1"))
    with pytest.raises(PredsyncError, match="expected TOPIC=FROM:TO"):
        parse_topic_map("/car1/cmd")


def test_cli_run_mcap_and_replay(tmp_path, capsys):
    from predsync.cli import main

    s = tmp_path / "s.toml"
    s.write_text(two_agents("delay = 2\njitter_s = 0.05\nloss = 0.2"))
    m = tmp_path / "run.mcap"
    assert main(["run", str(s), "--mcap", str(m), "--json", "--out", str(tmp_path / "a.nc")]) == 0
    first = json.loads(capsys.readouterr().out)
    assert str(m) in first["files"]
    assert main(["run", str(s), "--replay-delays", str(m), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["realization"] == str(m) and again["ise"] == first["ise"]
    assert main(["run", str(s), "--replay-delays", str(m), "--steps", "50"]) == 2
    err = capsys.readouterr().err.strip()
    assert "steps: the recording has k = 0..120, the run k = 0..50; pass --steps 120" in err
    assert len(err.splitlines()) == 1
    assert main(["trace", "fit", str(m), "--dt", "0.02", "--json"]) == 0
    fits = {(r["from"], r["to"]): r for r in json.loads(capsys.readouterr().out)}
    assert fits[(0, 1)]["messages"] == 121 and 0.04 <= fits[(0, 1)]["latency_s"]["max"] <= 0.09
    assert main(["run", str(s), "--method", "all", "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "--mcap: records one method's run" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.live
def test_a_live_runs_mcap_lists_ros2_schemas_and_replays_to_1e12(tmp_path):
    """The done criterion: `predsync live ... --mcap run.mcap`, listed by the mcap reader
    with ROS 2 schema names and both timestamps; `predsync run --replay-delays run.mcap`
    reproduces the live run to 1e-12 (as its live.nc does)."""
    import xarray as xr
    from mcap.reader import make_reader

    out, m = tmp_path / "live", tmp_path / "run.mcap"
    cmd = [*PREDSYNC, "live", str(PAPER), "--steps", "150", "--out", str(out), "--mcap", str(m)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    with open(m, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        names = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert names == {"predsync_msgs/msg/Window", "std_msgs/msg/Float64MultiArray"}
        n = 0
        for _s, _ch, msg in reader.iter_messages(topics=["/predsync/edge_1_4"]):
            assert 0 < msg.log_time - msg.publish_time < 10**9  # measured, both there
            n += 1
        assert n >= 140
    rep = tmp_path / "rep.nc"
    cmd = [*PREDSYNC, "run", str(PAPER), "--steps", "150", "--replay-delays", str(m)]
    proc = subprocess.run([*cmd, "--out", str(rep), "--quiet"], capture_output=True, text=True,
                          timeout=180)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    live, got = xr.open_dataset(out / "live.nc"), xr.open_dataset(rep)
    assert got.attrs["receive"] == "playout"
    assert np.max(np.abs(live.xi.values - got.xi.values)) <= 1e-12
    assert np.nanmax(np.abs(live.x.values - got.x.values)) <= 1e-12
    if "message_delay" in got:
        assert np.array_equal(live.message_delay.values, got.message_delay.values)
    proc = subprocess.run([*PREDSYNC, "trace", "fit", str(m), "--dt", "0.02"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0 and "1->4" in proc.stdout
