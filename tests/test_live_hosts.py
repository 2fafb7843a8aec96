"""A live run on a fleet: hosts files, namespace test hosts, and the paper example on 3 hosts.

The hosts are Linux network namespaces on a bridge (:mod:`predsync.live.testhosts`), made by
the test itself and always removed; the test that needs them is skipped, saying why, where
they cannot be made (not root). Traffic goes only between those namespaces' own addresses.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from predsync.cli import main
from predsync.core.errors import PredsyncError
from predsync.live.hosts import Host, hosts_toml, load_hosts, parse_hosts
from predsync.live.testhosts import TestHosts, namespaces_unavailable, sweep

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper_example.toml"
PREDSYNC = [sys.executable, "-m", "predsync"]

NO_NAMESPACES = namespaces_unavailable()
needs_namespaces = pytest.mark.skipif(
    NO_NAMESPACES is not None, reason=f"no test hosts: {NO_NAMESPACES}"
)


def ours(tag: str) -> tuple[list[str], list[str]]:
    """Namespaces and links on the machine whose names contain ``tag``."""
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    return (
        [ln.split()[0] for ln in ns.splitlines() if tag in ln],
        [ln for ln in links.splitlines() if tag in ln],
    )


# -- hosts files -----------------------------------------------------------------------
GOOD = {
    "hosts": [
        {"name": "rsu", "address": "10.231.0.1", "command": "ip netns exec rsu {cmd}"},
        {"name": "car1", "address": "10.231.0.2", "command": "ssh car1 {cmd}"},
        {"name": "car2", "address": "10.231.0.3", "command": "sh -c '{cmd}'"},
    ],
    "placement": {"0": "rsu", "1": "car1"},
}


def test_placement_unnamed_nodes_go_on_the_first_host_or_round_robin():
    plan = parse_hosts(GOOD, "H.toml", nodes=4)
    assert [plan.host_of(n).name for n in range(5)] == ["rsu", "car1", "rsu", "rsu", "rsu"]
    spread = dict(GOOD, placement={"0": "rsu", "rest": ["car1", "car2"]})
    plan = parse_hosts(spread, "H.toml", nodes=4)
    assert [plan.host_of(n).name for n in range(5)] == ["rsu", "car1", "car2", "car1", "car2"]
    assert plan.max_per_host == 2 and plan.addresses == ["10.231.0.1", "10.231.0.2", "10.231.0.3"]
    assert plan.describe() == (
        "rsu 10.231.0.1 (node 0), car1 10.231.0.2 (nodes 1, 3), car2 10.231.0.3 (nodes 2, 4)"
    )


def test_the_command_carries_the_node_command_as_words_or_quoted():
    plan = parse_hosts(GOOD, "H.toml", nodes=2)
    cmd = ["/opt/py thon", "-m", "predsync.live.agent", "-"]
    assert plan.hosts[0].argv(cmd) == ["ip", "netns", "exec", "rsu", *cmd]
    assert plan.hosts[1].argv(cmd) == ["ssh", "car1", *cmd]
    sh = plan.hosts[2].argv(cmd)
    assert sh[:2] == ["sh", "-c"] and sh[2] == "'/opt/py thon' -m predsync.live.agent -"
    assert Host("here", "127.0.0.1").argv(cmd) == cmd and Host("here", "127.0.0.1").local
    # {cmd} as a word of its own inside a quoted shell line: the line, shell-quoted, in place
    remote = Host("far", "10.231.0.9", "ssh far 'cd /opt && {cmd} 2>/tmp/e'").argv(cmd)
    assert remote == ["ssh", "far", "cd /opt && '/opt/py thon' -m predsync.live.agent - 2>/tmp/e"]
    # only a command that execs the node makes the launcher its parent
    execs = {h.name: h.execs_node for h in plan.hosts}
    assert execs == {"rsu": True, "car1": False, "car2": False}
    assert Host("h", "10.231.0.1").execs_node
    assert not Host("h", "10.231.0.1", "ip netns exec h sh -c '{cmd}; true'").execs_node
    assert not Host("h", "10.231.0.1", "ip netns exec h sudo -u u {cmd}").execs_node


def test_a_host_command_that_is_not_there_is_one_line(tmp_path, capsys):
    hosts = tmp_path / "H.toml"
    hosts.write_text(
        hosts_toml([Host("gone", "127.0.0.1", f"{tmp_path}/no-such-ssh gone {{cmd}}")], {})
    )
    out = tmp_path / "D"
    code = main(["live", str(ROOT / "scenarios" / "paper_example.toml"), "--hosts", str(hosts),
                 "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "host gone: node 0 could not be started with" in err and "no-such-ssh" in err
    assert "Traceback" not in err


def test_merge_of_a_folder_whose_run_file_is_not_the_launchers_is_one_line(tmp_path, capsys):
    for text in ('{"scenario": "x"}', "[1, 2]"):
        (tmp_path / "D" / "logs").mkdir(parents=True, exist_ok=True)
        (tmp_path / "D" / "logs" / "run.json").write_text(text)
        assert main(["live", "--merge", str(tmp_path / "D")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "expected the launcher's table with steps" in err, err


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"hosts": []}, "H.toml: expected [[hosts]] tables"),
        ({"extra": 1}, "H.toml: unknown key 'extra'"),
        ({"hosts": [{"name": "a", "address": "10.0.0.1", "cmd": "x"}]}, "hosts[0]: unknown key"),
        ({"hosts": [{"name": "a", "address": "nowhere"}]}, "hosts[0].address: expected an IP"),
        ({"hosts": [{"name": "a", "address": "10.0.0.1", "command": "ssh a"}]}, "{cmd}"),
        ({"hosts": [{"address": "10.0.0.1"}]}, "hosts[0].name: expected a non-empty string"),
        ({"hosts": [{"name": "a", "address": "10.0.0.1"}] * 2}, "'a' names two hosts"),
        ({"placement": {"7": "rsu"}}, "placement.7: no node 7 in the scenario (nodes 0..4)"),
        ({"placement": {"1": "car9"}}, "placement.1: no host named 'car9'"),
        ({"placement": {"one": "rsu"}}, "placement.one: expected a node number"),
        ({"placement": {"rest": []}}, "placement.rest: expected a list of host names"),
    ],
)
def test_a_bad_hosts_file_is_one_line_naming_the_field(change, needle):
    data = dict(GOOD, **change)
    with pytest.raises(PredsyncError) as err:
        parse_hosts(data, "H.toml", nodes=4)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_hosts_file_round_trips(tmp_path):
    hosts = [Host(h["name"], h["address"], h["command"]) for h in GOOD["hosts"]]
    path = tmp_path / "H.toml"
    path.write_text(hosts_toml(hosts, {"0": "car2", "rest": ["rsu"]}))
    plan = load_hosts(path, 3)
    assert plan.hosts == tuple(hosts)
    assert [plan.host_of(n).name for n in range(4)] == ["car2", "rsu", "rsu", "rsu"]


def test_bad_hosts_on_the_command_line(tmp_path, capsys):
    bad = tmp_path / "H.toml"
    bad.write_text('[[hosts]]\nname = "a"\naddress = "10.0.0.1"\n[placement]\n9 = "a"\n')
    for argv, needle in (
        (["--hosts", str(bad)], f"{bad}: placement.9: no node 9 in the scenario (nodes 0..4)"),
        (["--hosts", str(tmp_path / "none.toml")], "is not a file"),
        (["--hosts", str(bad), "--make-test-hosts", "2"], "not with --hosts"),
        (["--hosts", str(bad), "--dds-config", str(bad)], "--dds-config: not with --hosts"),
    ):
        code = main(["live", str(PAPER), "--out", str(tmp_path / "o"), *argv])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o").exists()


def test_each_host_gets_its_own_cyclone_configuration():
    """Its address on the interface, every host a unicast peer, multicast off, one index
    range on every host; Cyclone itself accepts the configuration (on loopback)."""
    from predsync.live.transport import check_config, host_config, pick_domain

    xml = host_config("10.231.0.2", ["10.231.0.1", "10.231.0.2", "10.231.0.3"], 24)
    assert '<NetworkInterface address="10.231.0.2"/>' in xml
    assert xml.count("<Peer address=") == 3 and "<AllowMulticast>false<" in xml
    assert "<MaxAutoParticipantIndex>26</MaxAutoParticipantIndex>" in xml
    dom = pick_domain()
    try:
        check_config(host_config("127.0.0.1", ["127.0.0.1"], 24, lease_s=30), dom.id)
    finally:
        dom.release()
    with pytest.raises(PredsyncError, match="at most 117 processes of a run fit on one host"):
        host_config("127.0.0.1", ["127.0.0.1"], 118)


# -- namespace test hosts --------------------------------------------------------------
@needs_namespaces
def test_test_hosts_reach_each_other_and_are_always_removed():
    with TestHosts(3) as th:
        tag = th.bridge[:-2]
        ns, links = ours(tag)
        assert len(ns) == 3 and any(th.bridge in ln for ln in links)
        assert th.timings["probe_s"] < 10 and th.addresses[0].startswith("10.231.")
        plan = th.plan(4)
        assert [plan.host_of(n).name for n in range(5)] == ["h1", "h2", "h3", "h2", "h3"]
    assert ours(tag) == ([], [])
    with pytest.raises(RuntimeError, match="boom"), TestHosts(2) as th:
        tag = th.bridge[:-2]
        raise RuntimeError("boom")
    assert ours(tag) == ([], [])


@needs_namespaces
def test_hosts_left_by_a_killed_process_are_swept():
    code = (
        "import os, sys, time; from predsync.live.testhosts import TestHosts; "
        "h = TestHosts(2).up(); print(h.bridge, flush=True); time.sleep(60)"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        bridge = p.stdout.readline().strip()
        assert bridge.startswith("pst") and len(ours(bridge[:-2])[0]) == 2
    finally:
        p.kill()
        p.wait()
    swept = sweep()  # (another test run's sweep may have been first)
    assert ours(bridge[:-2]) == ([], []) and set(swept) <= {n for n in swept if n.startswith("pst")}


@needs_namespaces
def test_kept_test_hosts_are_made_and_removed_by_the_cli(tmp_path, capsys):
    hosts = tmp_path / "H.toml"
    assert main(["live", "--make-test-hosts", "2", "--hosts", str(hosts)]) == 0
    data = tomllib.loads(hosts.read_text())
    names = data["test_hosts"]["namespaces"]
    try:
        assert len(ours(names[0])[0]) == 1 and "--remove-test-hosts" in capsys.readouterr().out
        assert names[0] not in sweep()  # kept hosts are not leftovers
        assert len(ours(names[0])[0]) == 1
        assert main(["live", "--make-test-hosts", "2", "--hosts", str(hosts)]) == 2
        assert "exists" in capsys.readouterr().err
    finally:
        assert main(["live", "--remove-test-hosts", str(hosts)]) == 0
    assert all(ours(n) == ([], []) for n in [*names, data["test_hosts"]["bridge"]])


# -- the paper example on three hosts ----------------------------------------------------
@needs_namespaces
def test_the_paper_example_on_three_namespace_hosts(tmp_path, live_runs):
    """The exosystem on h1, agents 1, 3 on h2 and 2, 4 on h3: the result is written, the
    run replays to 1e-12 in the simulator's own engines, the result records each node's host,
    and no process or namespace is left."""
    import json

    import xarray as xr

    out = tmp_path / "D"
    cmd = [*PREDSYNC, "live", str(PAPER), "--make-test-hosts", "3", "--steps", "150"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    text, err = proc.communicate(timeout=180)
    assert proc.returncode in (0, 3), err  # 3: this machine missed > 1 % (a note)
    first = text.splitlines()[0]
    assert "h1 10.231." in first and "(node 0)" in first and f"writing {out}" in first
    assert "5 processes on 3 hosts over Cyclone DDS" in text
    assert "the same message used on every edge at every step" in text
    ds = xr.open_dataset(out / "live.nc")
    assert ds.attrs["live_status"] == "completed" and ds.attrs["live_last_step"] == 150
    hosts = json.loads(ds.attrs["live_hosts"])
    assert [hosts[str(n)]["host"] for n in range(5)] == ["h1", "h2", "h3", "h2", "h3"]
    assert all(h["address"].startswith("10.231.") for h in hosts.values())
    assert ds.attrs["replay_max_abs_difference"] <= 1e-12
    assert ds.attrs["replay_usage_mismatches"] == 0
    # the alignment of the step schedules across hosts (namespaces share the host's clock)
    skew = np.abs(ds.step_deadline.values[1:] - ds.step_deadline.values[0])
    assert np.nanmax(skew) < 5e-3, np.nanmax(skew)
    # the proof by the path a user takes: the simulator replays the file's realization
    run_nc = tmp_path / "replayed.nc"
    rep = subprocess.run(
        [*PREDSYNC, "run", str(PAPER), "--steps", "150", "--replay-delays", str(out / "live.nc"),
         "--out", str(run_nc), "--quiet"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert rep.returncode == 0, rep.stderr
    rs = xr.open_dataset(run_nc)
    assert np.max(np.abs(ds.xi.values - rs.xi.values)) <= 1e-12
    assert not live_runs.nodes(out)
    tag = f"pst{proc.pid}"  # the launcher's pid names its hosts
    assert ours(tag) == ([], [])


@needs_namespaces
@pytest.mark.slow
def test_a_sigkilled_launcher_leaves_no_process_and_its_hosts_are_swept(tmp_path, live_runs):
    out = tmp_path / "D"
    cmd = [*PREDSYNC, "live", str(PAPER), "--make-test-hosts", "3", "--steps", "3000"]
    proc = subprocess.Popen([*cmd, "--out", str(out)], stdout=subprocess.PIPE, text=True)
    end = time.monotonic() + 120
    while not (out / "logs" / "node_0.npz").exists() and time.monotonic() < end:
        time.sleep(0.1)
    assert len(live_runs.nodes(out)) == 5
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    end = time.monotonic() + 5
    while live_runs.nodes(out) and time.monotonic() < end:
        time.sleep(0.05)
    assert not live_runs.nodes(out)  # PR_SET_PDEATHSIG through ip netns exec
    tag = f"pst{proc.pid}"
    assert ours(tag)[0]  # a SIGKILL cannot be caught: the hosts stay until swept
    sweep()
    assert ours(tag) == ([], [])
    assert main(["live", "--merge", str(out), "--quiet"]) == 0


@needs_namespaces
@pytest.mark.slow
def test_a_discovery_time_out_names_the_nodes_and_what_they_said(tmp_path, live_runs):
    """Host h3 cut off the bridge: the nodes there (2 and 4) never match, nor do the edges to
    them; the time-out names every node not ready with the edges it still lacked."""
    from predsync.live.session import run_live
    from predsync.scenario.builtin import paper_example

    with TestHosts(3) as th:
        subprocess.run(["ip", "link", "set", th.ports[2], "down"], check=True)
        with pytest.raises(PredsyncError) as err:
            run_live(paper_example(steps=50), tmp_path / "D", hosts=th.plan(4),
                     discovery_timeout=8.0)  # fmt: skip
    msg = str(err.value)
    assert msg.startswith("DDS discovery: node(s) 0 (unmatched 0->2")
    assert "; 2 (unmatched 0->2,1->2,clock 0->2,clock 2->0); 3 (unmatched 3->4)" in msg
    assert "clock requests of 2 agent(s)" in msg and "not ready within 8 s" in msg
    assert not live_runs.nodes(tmp_path / "D")


def test_a_host_command_that_wraps_the_node_carries_the_protocol(tmp_path, live_runs, tiny):
    """The agent's host starts it through a shell that does not exec it (as `ssh` does not):
    the node is the shell's child, not the launcher's, and the run goes through its stdin and
    stdout alike; the result names both hosts."""
    import json

    import xarray as xr

    sc = tiny
    hosts = tmp_path / "H.toml"
    hosts.write_text(
        hosts_toml(
            [Host("here", "127.0.0.1"), Host("wrapped", "127.0.0.1", "sh -c '{cmd}; true'")],
            {"0": "here", "1": "wrapped"},
        )
    )
    out = tmp_path / "D"
    code = main(["live", str(sc), "--hosts", str(hosts), "--period", "10ms", "--steps", "60",
                 "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    ds = xr.open_dataset(out / "live.nc")
    assert json.loads(ds.attrs["live_hosts"])["1"] == {"host": "wrapped", "address": "127.0.0.1"}
    assert ds.attrs["replay_max_abs_difference"] <= 1e-12
    assert not live_runs.nodes(out)


def test_removing_test_hosts_without_the_right_to_is_refused_not_claimed(monkeypatch):
    import predsync.live.testhosts as testhosts

    monkeypatch.setattr(testhosts, "namespaces_unavailable", lambda: "network namespaces need root")
    record = {"test_hosts": {"namespaces": ["psk1h1", "psk1h2"], "bridge": "psk1br"}}
    with pytest.raises(PredsyncError, match="H.toml: cannot remove its test hosts: .* need root"):
        testhosts.remove_test_hosts(record, "H.toml")
