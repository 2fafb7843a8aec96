"""No fault loses a live run: every way it ends gives a result file and the exit status it names.

Each fault is done to real processes from outside, as a user or the operating system would:
a node SIGKILLed or SIGTERMed mid-run, a node stopped (SIGSTOP) and continued, the launcher
interrupted or killed, a second launcher on the same folder. Each time the result file
``DIR/live.nc`` must say how the run ended (``live_status``), cover the steps every node
that did not fail completed, replay to 1e-12, and no process may be left.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from predsync.cli import main


def _open(path):
    import xarray as xr

    return xr.open_dataset(path)


def _proves(ds) -> None:
    assert ds.attrs["replay_max_abs_difference"] <= 1e-12
    assert ds.attrs["replay_usage_mismatches"] == 0


def test_a_sigkill_and_a_sigterm_of_nodes_give_node_failed(tmp_path, live_runs):
    """--on-crash continue: agent 2 is SIGKILLed, later the exosystem SIGTERMed (which used
    to exit 0 with nothing said). Exit 2, ``node-failed``, both named with their signals,
    the result up to the exosystem's last step, agent 2's rows missing from its death on and
    the metrics over the agents that ran."""
    out = tmp_path / "D"
    proc = live_runs.start(
        str(live_runs.paper), "--steps", "130", "--on-crash", "continue", "--out", str(out)
    )
    live_runs.wait_steps(out, proc)
    live_runs.signal_node(out, 2, signal.SIGKILL)
    time.sleep(0.4)
    live_runs.signal_node(out, 0, signal.SIGTERM)
    text, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and err.count("\n") == 1, err
    assert "agent 2 died after step" in err and "(killed by SIGKILL)" in err
    assert "the exosystem stopped after step" in err and "(by SIGTERM)" in err
    assert live_runs.none_left(out)
    ds = _open(out / "live.nc")
    assert ds.attrs["live_status"] == "node-failed"
    crashes = ds.attrs["live_crashes"]
    assert "agent 2 died" in crashes and "the exosystem stopped" in crashes
    k_exo = int(crashes.split("the exosystem stopped after step ")[1].split()[0])
    k_2 = int(crashes.split("agent 2 died after step ")[1].split()[0])
    assert 45 <= k_2 < k_exo < 130 and ds.attrs["live_last_step"] == k_exo
    assert ds.sizes["k"] == k_exo + 1
    x2 = ds.x.sel(agent=2).values
    assert np.isfinite(x2[: k_2 + 1]).all() and np.isnan(x2[k_2 + 2 :]).all()
    assert np.isfinite(ds.x.sel(agent=4).values).all()
    assert ds.attrs["live_metrics_agents"] == "1 3 4"
    assert "(over agents 1, 3, 4; agent(s) 2 did not run to the end)" in text
    _proves(ds)


@pytest.mark.slow
def test_a_stall_of_the_bound_loses_no_message(tmp_path, live_runs):
    """Agent 2 stopped (SIGSTOP) for 0.3 s, 15 periods, more than the bound tau_bar = 6 of its
    in-edges: on a reliable transport whose history covers the stall, every message arrives;
    the summary shows the realized delays as ranges and names the stall."""
    out = tmp_path / "D"
    proc = live_runs.start(str(live_runs.paper), "--steps", "150", "--out", str(out))
    live_runs.wait_steps(out, proc)
    live_runs.signal_node(out, 2, signal.SIGSTOP)
    time.sleep(0.3)
    live_runs.signal_node(out, 2, signal.SIGCONT)
    text, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 3), err  # 3: more than 1 % of the messages due were late
    ds = _open(out / "live.nc")
    assert ds.attrs["live_status"] == "completed"
    md = ds.message_delay.values
    tau = ds.delay.values[:, None]
    due = np.arange(151)[None, :] + tau <= 150
    assert ((md >= 0) | ~due).all()  # nothing lost
    assert "agent 2 stalled: steps " in text and "agent 2 stalled" in ds.attrs["live_stalls"]
    e24 = [(int(a), int(b)) for a, b in zip(ds.edge_from, ds.edge_to, strict=True)].index((2, 4))
    assert md[e24].max() > 10  # agent 2's own messages were late ...
    assert f"10..{md[e24].max()}" in text  # ... and the realized column says by how much
    _proves(ds)


def test_an_interrupted_launcher_and_a_second_run_on_its_folder(tmp_path, live_runs):
    """A second launcher on the same --out is refused while the first runs (one line, exit
    2, nothing touched); SIGINT to the first gives exit 130, a partial result up to the last
    step every node completed, and a message that says where it and the logs are; its
    folder is free again, and --merge makes the same file from the logs."""
    out = tmp_path / "D"
    proc = live_runs.start(str(live_runs.paper), "--steps", "3000", "--out", str(out))
    live_runs.wait_steps(out, proc)
    code = main(["live", str(live_runs.paper), "--steps", "20", "--out", str(out), "--quiet"])
    assert code == 2
    assert live_runs.nodes(out)  # the first run goes on
    proc.send_signal(signal.SIGINT)
    text, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.startswith("predsync: interrupted by SIGINT: partial result ")
    assert f"{out / 'live.nc'} up to step " in err and f"logs in {out / 'logs'}" in err
    assert live_runs.none_left(out)
    ds = _open(out / "live.nc")
    k = ds.attrs["live_last_step"]
    assert ds.attrs["live_status"] == "interrupted" and ds.attrs["live_interrupt"] == "SIGINT"
    assert 50 <= k < 3000 and ds.sizes["k"] == k + 1
    _proves(ds)
    first = ds.xi.values.copy(), ds.message_delay.values.copy()
    ds.close()
    assert main(["live", "--merge", str(out), "--quiet"]) == 0  # the lock was released
    again = _open(out / "live.nc")
    assert np.array_equal(again.xi.values, first[0], equal_nan=True)
    assert np.array_equal(again.message_delay.values, first[1])


def test_the_second_launcher_says_which_run_holds_the_folder(tmp_path, capsys, live_runs):
    from predsync.live.session import OutLock

    held = OutLock(tmp_path / "D")
    try:
        code = main(["live", "no-such.toml", "--out", str(tmp_path / "D")])
        assert code == 2  # the scenario is read first
        paper = str(live_runs.paper)
        code = main(["live", paper, "--out", str(tmp_path / "D"), "--steps", "5"])
    finally:
        held.release()
    err = capsys.readouterr().err.splitlines()[-1]
    assert code == 2 and "another live run (pid " in err and "is using this folder" in err


@pytest.mark.slow
def test_a_one_second_stall_is_a_fault_and_too_many_misses_exit_3(tmp_path, live_runs):
    """SIGSTOP of agent 2 for 1 s (50 periods; it used to lose 42 messages unseen, with exit
    0): none lost, its late messages in the realized column, a stall line, exit 3."""
    out = tmp_path / "D"
    proc = live_runs.start(str(live_runs.paper), "--steps", "300", "--out", str(out))
    live_runs.wait_steps(out, proc)
    live_runs.signal_node(out, 2, signal.SIGSTOP)
    time.sleep(1.0)
    live_runs.signal_node(out, 2, signal.SIGCONT)
    text, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, err
    assert "came too late on this machine" in text.splitlines()[-1]
    ds = _open(out / "live.nc")
    assert ds.attrs["live_status"] == "completed"
    assert "agent 2 stalled" in ds.attrs["live_stalls"]
    md = ds.message_delay.values
    due = np.arange(301)[None, :] + ds.delay.values[:, None] <= 300
    assert ((md >= 0) | ~due).all()
    _proves(ds)


@pytest.mark.slow
def test_a_killed_launcher_leaves_no_process_and_merge_makes_its_result(tmp_path, live_runs):
    import os

    out = tmp_path / "D"
    proc = live_runs.start(str(live_runs.paper), "--steps", "3000", "--out", str(out))
    live_runs.wait_steps(out, proc)
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert live_runs.none_left(out)
    assert main(["live", "--merge", str(out), "--quiet"]) == 0
    ds = _open(out / "live.nc")
    assert ds.attrs["live_status"] == "interrupted"
    assert ds.attrs["live_last_step"] >= 49  # the launcher's last flush
    _proves(ds)
