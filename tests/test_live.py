"""``predsync live``: real processes over Cyclone DDS on loopback, each test its own domain.

The paper's example runs as five processes (the path a user takes: the command line, a
scenario file, fresh processes), two of them with clocks off by -0.8 s and +0.5 s (+50 ppm):
aligned by the two-way time transfer, its result must replay to 1e-12 with the same message
used on every edge at every step, agree with the reference engine when no deadline was
missed, satisfy Lemma 1's certificate, and leave no process behind. Over an emulated lossy,
jittery channel the realized delays must be the ones ``predsync run`` draws.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from predsync.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper_example.toml"
PREDSYNC = [sys.executable, "-m", "predsync"]


def processes_under(path: Path) -> list[int]:
    """PIDs of live node processes of the run whose folder is under ``path``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"run={path}" in cmd and "predsync.live.agent" in cmd:
            found.append(int(d.name))
    return found


def no_orphans(path: Path, within: float = 3.0) -> bool:
    end = time.monotonic() + within
    while processes_under(path):
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def test_a_node_process_imports_no_scientific_stack():
    code = (
        "import sys, predsync.live.agent as a; "
        "a.NodeProcess; import predsync.live.transport, predsync.live.spec, predsync.live.plant; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'scipy', 'control', 'xarray', 'networkx', 'pandas', 'matplotlib', 'dask'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_paper_example_live_five_processes(tmp_path):
    import xarray as xr

    from predsync.simulation.simulate import simulate

    out = tmp_path / "live"
    cmd = [*PREDSYNC, "live", str(PAPER), "--period", "20ms", "--steps", "150", "--out", str(out)]
    cmd += ["--clock-error", "1:+0.5s:+50ppm", "--clock-error", "3:-0.8s"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode in (0, 3), proc.stderr  # 3: this machine missed > 1 % (busy)
    assert no_orphans(tmp_path)
    text = proc.stdout
    assert text.splitlines()[0].startswith("paper-example live: domain ")  # said at the start
    assert "5 processes over Cyclone DDS (loopback 127.0.0.1" in text
    assert "the same message used on every edge at every step" in text
    assert "(emulated error +0.5 s, +50 ppm)" in text and "clock alignment" in text
    ds = xr.open_dataset(out / "live.nc")
    assert ds.attrs["live_processes"] == 5 and ds.attrs["replay_usage_mismatches"] == 0
    assert ds.attrs["live_status"] == "completed"
    assert ds.attrs["live_clock_errors"] == "node 1: +0.5 s, +50 ppm; node 3: -0.8 s, +0 ppm"
    # each node's estimated offset to the exosystem's clock, step by step, and its aligned
    # schedule: on this host the nodes' deadlines are the exosystem's (the wall clocks
    # agree), however wrong their own clocks are
    off = ds.clock_offset.values
    assert np.abs(off[1] + 0.5).max() < 2e-3 and np.abs(off[3] - 0.8).max() < 2e-3
    assert np.abs(off[2]).max() < 2e-3 and (off[0] == 0).all()
    skew = np.abs(ds.step_deadline.values[1:] - ds.step_deadline.values[0])
    assert np.nanmax(skew) < 2e-3, np.nanmax(skew)
    assert ds.attrs["replay_max_abs_difference"] <= 1e-12
    assert ds.attrs["engine"] == "live"  # what ran, as summaries and files say it
    # the realization in the format of docs/networks.md: scenario edge order, k = 0..K
    pairs = list(zip(ds.edge_from.values.tolist(), ds.edge_to.values.tolist(), strict=True))
    assert pairs == [(0, 1), (0, 2), (1, 2), (1, 3), (1, 4), (2, 4), (3, 4)]
    md = ds.message_delay.values
    tau = np.array([4, 5, 6, 11, 3, 10, 12])[:, None]
    assert md.shape == (7, 151) and np.all((md == -1) | (md >= tau))
    assert np.all(md[:, :100] >= 0)  # reliable: every message sent well before K arrived
    # every process logged every step
    assert np.isfinite(ds.compute_time.values).all() and np.isfinite(ds.x.sel(agent=4)).all()
    # the proof, redone from the file by the path a user takes: `predsync run` replays its
    # realization in a fresh process (the simulation engines, not the live step code)
    run_nc = tmp_path / "replayed.nc"
    cmd = [*PREDSYNC, "run", str(PAPER), "--steps", "150", "--replay-delays"]
    cmd += [str(out / "live.nc"), "--out", str(run_nc), "--quiet"]
    rep = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr
    rs = xr.open_dataset(run_nc)
    assert rs.attrs["receive"] == "playout" and rs.attrs["realization"].endswith("live.nc")
    assert np.max(np.abs(ds.xi.values - rs.xi.values)) <= 1e-12
    assert rs.attrs["engine"] in ("reference", "batched")  # the simulation engines replayed it
    for i in range(1, 5):
        assert np.max(np.abs(ds.x.sel(agent=i).values - rs.x.sel(agent=i).values)) <= 1e-12
        assert np.max(np.abs(ds.u.sel(agent=i).values - rs.u.sel(agent=i).values)) <= 1e-12
    if "message_age" in rs:  # a realization that was not the ideal network's
        assert np.array_equal(ds.message_age.values, rs.message_age.values)
    # an independent computation: with no deadline miss the network was the ideal one
    sim = simulate(_paper(150), method="exact", engine="reference")
    if int(ds.deadline_miss.sum()) == 0:
        assert np.max(np.abs(ds.xi.values - sim.xi)) <= 1e-12
        assert np.max(np.abs(ds.x.sel(agent=3).values - sim.x[2])) <= 1e-12
        # the certificate: prediction_exact_from <= T_j (Lemma 1) on every agent edge
        T = {1: 4, 2: 10, 3: 15}
        for (j, r), k0 in {(1, 2): 4, (1, 3): 4, (1, 4): 4, (2, 4): 10, (3, 4): 15}.items():
            sel = (ds.edge_from == j) & (ds.edge_to == r)
            got = int(ds.prediction_exact_from.where(sel, drop=True).item())
            assert got == k0 <= T[j]
    assert "exact from" in text and "T_j" in text


def _paper(steps):
    from predsync.scenario.builtin import paper_example

    return paper_example(steps=steps)


def test_emulated_channels_are_the_realization_predsync_run_draws(tmp_path):
    """--emulate over the paper example with jitter 2 and loss 0.1: every message the real
    network delivered in time arrives at its drawn step or is dropped as drawn, the replay
    holds, and where no deadline was missed beyond the channel's the run is `predsync run`."""
    import xarray as xr

    from predsync.scenario.files import load_scenario
    from predsync.simulation.prepared import prepare
    from predsync.simulation.simulate import simulate

    lossy = ROOT / "scenarios" / "paper_example_lossy.toml"
    out = tmp_path / "o"
    cmd = [*PREDSYNC, "live", str(lossy), "--steps", "100", "--emulate", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode in (0, 3), proc.stderr
    ds = xr.open_dataset(out / "live.nc")
    sc = load_scenario(lossy)
    drawn = prepare(sc, 100).realization.message_delay
    live = ds.message_delay.values
    net = ds.network_delay.values
    on_time = np.isfinite(net) & (net <= np.where(drawn < 0, 10**6, drawn))
    assert on_time.mean() > 0.9  # most of the real network was faster than the draw
    sent = (drawn >= 0) & (np.arange(101)[None, :] + drawn <= 100)  # due by K
    assert np.array_equal(live[on_time & sent], drawn[on_time & sent])
    assert (live[drawn < 0] == -1).all()  # a drawn loss is dropped, whatever the network did
    assert (live[sent & np.isfinite(net)] >= drawn[sent & np.isfinite(net)]).all()
    assert ds.attrs["replay_max_abs_difference"] <= 1e-12
    assert ds.attrs["replay_usage_mismatches"] == 0
    assert "emulated channel" in proc.stdout and "lost" in proc.stdout
    if ds.attrs["live_deadline_misses_beyond_channel"] == 0:
        ref = simulate(prepare(sc, 100, receive="playout"), method="exact", engine="reference")
        assert np.max(np.abs(ds.xi.values - ref.xi)) <= 1e-12


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["PLATOON", "--period", "20ms"], "--period 20ms: the scenario's dt is 10 ms"),
        (["PLATOON", "--time-scale", "2", "--period", "30ms"], "the scenario's dt = 10 ms"),
        (["PAPER", "--time-scale", "2"], "--time-scale: the scenario gives no dt"),
        (["PAPER", "--kill-agent", "9:5"], "--kill-agent 9:5: no node 9 in the scenario"),
        (["PAPER", "--kill-agent", "2:300"], "--kill-agent 2:300: step 300 is not within"),
        (["PAPER", "--clock-error", "7:+1s"], "--clock-error 7:...: no node 7"),
        (["PAPER", "--clock-error", "1:+1s", "--clock-error", "1:-1s"], "node 1 is given twice"),
        (["PAPER", "--clock-error", "1:1"], "expected an offset with a unit"),
        (["PAPER", "--time-scale", "0"], "expected a number > 0"),
    ],
)
def test_refusals_that_protect_the_user_are_one_line_before_any_process(
    tmp_path, capsys, argv, needle
):
    names = {"PLATOON": ROOT / "scenarios" / "platoon.toml", "PAPER": PAPER}
    argv = [str(names.get(a, a)) for a in argv]
    try:
        code = main(["live", *argv, "--out", str(tmp_path / "o")])
    except SystemExit as exc:  # argparse's own refusal of a value
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o").exists()


def test_a_period_shorter_than_the_step_is_refused(tiny, tmp_path, capsys):
    code = main(["live", str(tiny), "--period", "1us", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "--period 0.001ms: shorter than the measured step time of" in err
    assert no_orphans(tmp_path)
    assert not (tmp_path / "o" / "live.nc").exists()
    from predsync.live.session import OutLock

    OutLock(tmp_path / "o").release()  # the refused run released the folder


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--dds-config", "BAD"], "Cyclone DDS refused its configuration (config: "),
        (["--dds-config", "nosuch.xml"], "--dds-config: nosuch.xml is not a file"),
        (["--domain", "233"], "--domain: expected an integer in 0..232, got 233"),
        (["--method", "uncompensated", "--receive", "freshest", "--plant", "x"], "--plant"),
        (["--priority", "0"], "--priority: expected an integer in 1..99, got 0"),
        (["--method", "propagated", "--on-crash", "continue", "--plant", "no.such:f"], "no.such"),
    ],
)
def test_unusable_dds_settings_are_one_line(tiny, tmp_path, capsys, extra, needle):
    bad = tmp_path / "bad.xml"
    bad.write_text("<CycloneDDS><Domain><General><Foo/></General></Domain></CycloneDDS>")
    extra = [str(bad) if a == "BAD" else a for a in extra]
    code = main(["live", str(tiny), "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert no_orphans(tmp_path)


PLANT = """
from pathlib import Path
from predsync.live.plant import LinearPlant


class Recorded(LinearPlant):
    def actuate(self, u):
        with open(Path(__file__).parent / f"actuated_{self.agent}.txt", "a") as fh:
            fh.write(f"{float(u[0])!r}\\n")
        super().actuate(u)


def make(agent, A, B, C, x0, controller):
    plant = Recorded(A, B, C, x0, controller)
    plant.agent = agent
    return plant
"""


def test_a_users_plant_config_and_domain(tiny, tmp_path):
    """--plant, --dds-config and --domain as a user gives them: the user's plant is the one
    actuated, with the inputs the result file records."""
    import xarray as xr

    from predsync.live.transport import loopback_config, pick_domain

    (tmp_path / "myplant.py").write_text(PLANT)
    cfg = tmp_path / "cyclone.xml"
    cfg.write_text(loopback_config(2))
    dom = pick_domain()
    dom.release()
    out = tmp_path / "o"
    cmd = [*PREDSYNC, "live", str(tiny), "--out", str(out), "--steps", "30", "--period", "10ms"]
    cmd += ["--plant", "myplant:make", "--dds-config", str(cfg), "--domain", str(dom.id)]
    cmd += ["--method", "uncompensated", "--receive", "freshest", "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    ds = xr.open_dataset(out / "live.nc")
    actuated = [float(x) for x in (tmp_path / "actuated_1.txt").read_text().split()]
    assert actuated == ds.u.sel(agent=1).values[:, 0].tolist()
    assert ds.attrs["live_domain"] == dom.id and ds.attrs["live_network"].startswith("config ")
    assert ds.attrs["replay_usage_mismatches"] == 0
    assert no_orphans(tmp_path)


def test_a_domain_in_use_is_refused(tiny, tmp_path, capsys):
    from predsync.live.transport import pick_domain

    held = pick_domain()
    try:
        code = main(["live", str(tiny), "--out", str(tmp_path), "--domain", str(held.id)])
    finally:
        held.release()
    err = capsys.readouterr().err
    assert code == 2 and f"--domain {held.id}: in use on this host" in err


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["stop", "continue"])
def test_a_killed_agent(tmp_path, policy):
    """stop: the others are stopped within a second and the result covers the steps they
    completed; continue: they run on and fall back. Exit code 2, one line and the result
    file ``node-failed`` either way, replayed exactly."""
    import xarray as xr

    out = tmp_path / "o"
    cmd = [*PREDSYNC, "live", str(PAPER), "--steps", "120", "--out", str(out)]
    cmd += ["--kill-agent", "1:40", "--on-crash", policy]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "agent 1 died after step 40 (killed by SIGKILL)" in proc.stderr
    assert f"result {out / 'live.nc'} up to step" in proc.stderr
    assert no_orphans(tmp_path)
    ds = xr.open_dataset(out / "live.nc")
    assert ds.attrs["live_status"] == "node-failed"
    assert ds.attrs["live_crashes"] == "agent 1 died after step 40 (killed by SIGKILL)"
    assert ds.attrs["replay_usage_mismatches"] == 0
    assert ds.attrs["replay_max_abs_difference"] <= 1e-12
    assert ds.attrs["live_metrics_agents"] == "2 3 4"
    assert np.isnan(ds.x.sel(agent=1).values[42:]).all()
    if policy == "stop":
        assert 40 <= ds.attrs["live_last_step"] <= 41 + 1.0 / 0.020 + 5  # within a second
        return
    assert ds.attrs["live_last_step"] == 120
    e12 = 2  # edge 1->2: from step 47 on the message due has not come
    assert ds.deadline_miss.values[e12, 60:].all() and ds.fill.values[e12, 60:].all()
    assert (ds.message_delay.values[e12, 45:] == -1).all()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_the_launcher_stopped_or_killed_leaves_nothing(tmp_path, sig):
    out = tmp_path / "o"
    cmd = [*PREDSYNC, "live", str(PAPER), "--steps", "2000", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    while not (out / "logs" / "node_0.npz").exists() and time.monotonic() < end:
        time.sleep(0.1)  # the run has done 50 steps
    assert len(processes_under(tmp_path)) == 5
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert no_orphans(tmp_path, within=5.0)
    if sig == signal.SIGKILL:
        return
    assert proc.returncode == 128 + sig
    assert err.startswith(f"predsync: interrupted by {signal.Signals(sig).name}: partial result")
