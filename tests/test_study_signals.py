"""A sweep stopped by Ctrl-C or SIGTERM: one line, workers gone, nothing lost on --resume.

Each test runs ``predsync sweep`` in its own session (so that a signal to its process
group, as a terminal's Ctrl-C sends it, reaches the sweep and its Dask workers and not
pytest) with ``TMPDIR`` pointing at a folder whose ``dask-scratch-space`` is a plain file,
as when another user owns that folder: the embedded cluster must use its own scratch space.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

STUDY = """
[study]
name = "interrupt"
methods = ["exact", "propagated"]
engine = "reference"
steps = 400
[base]
scenario = "paper"
[grid]
beta = [0.1, 0.2, 0.3, 0.4]
delay_scale = [0.5, 1.0, 1.5, 2.0]
"""
N_CASES = 16
_PART = re.compile(r"^[0-9a-f]{16}\.json$")


def _env(tmp_path: Path) -> dict[str, str]:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    (tmp / "dask-scratch-space").write_text("someone else's")
    return {**os.environ, "TMPDIR": str(tmp), "PYTHONWARNINGS": "ignore"}


def _sweep(study: Path, out: Path, env, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "predsync", "sweep", str(study), "--out", str(out), "--quiet"]
    return subprocess.Popen(
        [*cmd, "--workers", "2", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )


def _parts(out: Path) -> list[str]:
    d = out / "parts"
    return [p.name for p in d.iterdir() if _PART.match(p.name)] if d.is_dir() else []


def _live_in_session(sid: int) -> list[str]:
    ps = subprocess.run(["ps", "-eo", "pid=,sid=,stat=,args="], capture_output=True, text=True)
    rows = [line.split(None, 3) for line in ps.stdout.splitlines()]
    return [" ".join(r) for r in rows if len(r) >= 3 and r[1] == str(sid) and "Z" not in r[2]]


def _interrupt(tmp_path: Path, signum: int, group: bool) -> tuple[Path, Path, dict]:
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    out = tmp_path / "out"
    env = _env(tmp_path)
    p = _sweep(study, out, env)
    try:
        deadline = time.monotonic() + 120
        while len(_parts(out)) < 2 and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.poll() is None, p.communicate()
        (os.killpg if group else os.kill)(p.pid, signum)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:  # pragma: no cover - only if the sweep hangs
            os.killpg(p.pid, signal.SIGKILL)
            p.communicate()
    assert p.returncode == (130 if signum == signal.SIGINT else 143), stderr
    assert stdout == ""
    # one line, no worker tracebacks; the count is what is on disk
    m = re.fullmatch(
        r"predsync sweep: interrupted; (\d+) of (\d+) cases done, rerun with --resume\n", stderr
    )
    assert m, stderr
    assert int(m.group(2)) == N_CASES and int(m.group(1)) == len(_parts(out)) >= 2
    assert int(m.group(1)) < N_CASES
    # the workers and the embedded cluster are stopped, the private scratch folder is gone
    deadline = time.monotonic() + 15
    while _live_in_session(p.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _live_in_session(p.pid)
    tmp = Path(env["TMPDIR"])
    assert sorted(x.name for x in tmp.iterdir()) == ["dask-scratch-space"]
    assert not [x for x in (out / "parts").iterdir() if x.name.startswith(".")]
    return study, out, env


def test_ctrl_c_is_one_line_and_resume_completes(tmp_path: Path) -> None:
    study, out, env = _interrupt(tmp_path, signal.SIGINT, group=True)
    done = len(_parts(out))
    p = _sweep(study, out, env, "--resume")
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    assert f"{N_CASES - done} cases run, {done} skipped (done), 0 failed" in stdout
    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == 2 * N_CASES and table["case"].nunique() == N_CASES
    assert not table.duplicated(["case_id", "method", "controller"]).any()
    assert table["error"].isna().all() and table["ise"].notna().all()


@pytest.mark.slow
def test_sigterm_is_one_line_exit_143(tmp_path: Path) -> None:
    _interrupt(tmp_path, signal.SIGTERM, group=False)
