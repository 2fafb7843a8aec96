"""Output files: checked before a run, written atomically, never left half written.

Unit tests of :mod:`predsync.core.fileio` (in process); the same guarantees through the CLI in
fresh processes are in ``tests/test_hardening.py``.
"""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from predsync.core.errors import OutputError
from predsync.core.fileio import (
    TEMP_PATTERN,
    atomic_path,
    check_output_dir,
    check_output_paths,
    sweep_stale_temps,
    write_atomic,
)


def _temps(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if TEMP_PATTERN.match(p.name))


def test_an_output_that_is_an_input_is_refused_also_through_links(tmp_path):
    src = tmp_path / "s.toml"
    src.write_text("x")
    (tmp_path / "link.toml").symlink_to(src)
    os.link(src, tmp_path / "hard.toml")
    for out in (src, tmp_path / "link.toml", tmp_path / "hard.toml", tmp_path / "." / "s.toml"):
        with pytest.raises(OutputError, match="is the scenario file, an input of this command"):
            check_output_paths({"--out": out}, {"the scenario file": src})
    assert src.read_text() == "x"


def test_two_outputs_on_one_path_are_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputError, match="--csv: a.nc is also the path of --out"):
        check_output_paths({"--out": "a.nc", "--csv": "./a.nc"})
    assert not (tmp_path / "a.nc").exists()
    assert check_output_paths({"--out": "a.nc", "--csv": "a.csv"}) == {
        "--out": Path("a.nc"),
        "--csv": Path("a.csv"),
    }


def test_what_is_not_a_regular_file_is_never_replaced(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    (tmp_path / "dir").mkdir()
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    cases = [
        (fifo, "is a FIFO (named pipe), not a regular file"),
        (tmp_path / "dir", "is a directory, not a regular file"),
        (tmp_path / "dangling", "is a broken symbolic link"),
        (Path("/dev/null"), "/dev/null is a character device, not a regular file"),
    ]
    if os.geteuid() == 0:  # a device node of our own: the same kind as /dev/full
        dev = tmp_path / "full"
        os.mknod(dev, 0o666 | 0o020000, os.makedev(1, 7))
        cases.append((dev, "is a character device, not a regular file"))
    for path, needle in cases:
        with pytest.raises(OutputError, match=re.escape(needle)):
            check_output_paths({"--out": path})
        with pytest.raises(OutputError):
            write_atomic(path, "x")  # the writer refuses too, should a command skip the check
    assert fifo.is_fifo() and (tmp_path / "dir").is_dir()
    if os.geteuid() == 0:
        import stat

        assert stat.S_ISCHR(os.stat(tmp_path / "full").st_mode)


def test_read_only_files_and_folders(tmp_path):
    ro = tmp_path / "ro.nc"
    ro.write_text("keep")
    ro.chmod(0o444)
    with pytest.raises(OutputError, match="ro.nc is read-only; refusing to replace it"):
        check_output_paths({"--out": ro})
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(OutputError, match="afile is not a folder"):
        check_output_paths({"--out": afile / "x.nc"})
    with pytest.raises(OutputError, match="--out: expected a directory, but .*afile is a file"):
        check_output_dir("--out", afile)
    with pytest.raises(OutputError, match=r"--out: cannot write /proc/forbidden/x.nc"):
        check_output_paths({"--out": "/proc/forbidden/x.nc"})
    assert ro.read_text() == "keep"


def test_a_missing_parent_is_created_when_the_file_is_written(tmp_path):
    target = tmp_path / "a" / "b" / "run.csv"
    check_output_paths({"--csv": target})
    assert not (tmp_path / "a").exists()  # the check creates nothing
    write_atomic(target, "k,e\n")
    assert target.read_text() == "k,e\n" and _temps(target.parent) == []


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_an_interrupted_write_leaves_the_target_and_no_temporary_file(tmp_path, exc):
    target = tmp_path / "out.csv"
    target.write_text("old")
    with pytest.raises(type(exc)):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            assert TEMP_PATTERN.match(tmp.name) and tmp.name.endswith(".csv")
            raise exc
    assert target.read_text() == "old" and _temps(tmp_path) == []


def test_oserror_of_a_write_is_one_line_naming_the_path(tmp_path, monkeypatch):
    import predsync.core.fileio as fileio

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(fileio.os, "replace", full)
    with pytest.raises(OutputError) as info:
        write_atomic(tmp_path / "x.csv", "data")
    assert str(info.value) == f"{tmp_path / 'x.csv'}: cannot write (No space left on device)"
    assert list(tmp_path.iterdir()) == []


def test_sweep_removes_only_our_stale_temporary_files(tmp_path):
    dead = 2**22 + 12345  # above the default pid_max of 4,194,304: no such process
    names = {
        f".run.nc.tmp{dead}-abcd_123.nc": True,  # ours, process gone, old: removed
        f".run.nc.tmp{os.getpid()}-abcd_123.nc": False,  # ours, process alive
        f".run.nc.tmp{dead}-abcd_123.csv": False,  # suffix does not match the target
        f".run.nc.tmp{dead}-abc.nc": False,  # not mkstemp's 8 characters
        ".run.nc.swp": False,  # someone else's hidden file
        "run.nc": False,
    }
    for name in names:
        p = tmp_path / name
        p.write_text("x")
        os.utime(p, (time.time() - 3600, time.time() - 3600))
    fresh = tmp_path / f".new.csv.tmp{dead}-abcd_123.csv"  # newer than this process
    fresh.write_text("x")
    removed = {p.name for p in sweep_stale_temps(tmp_path)}
    assert removed == {n for n, gone in names.items() if gone}
    assert fresh.exists() and all((tmp_path / n).exists() for n, g in names.items() if not g)


_WRITER = textwrap.dedent(
    """
    import sys, time
    from predsync.core.signals import signals_raise
    from predsync.core.errors import Terminated
    from predsync.core.fileio import atomic_path
    try:
        with signals_raise(), atomic_path(sys.argv[1]) as tmp:
            tmp.write_bytes(b"x" * 2**20)
            print(tmp.name, flush=True)
            time.sleep(60)
    except Terminated as exc:
        print("terminated", exc, flush=True)
        sys.exit(143)
    """
)


def _start_writer(target: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(target)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    tmp_name = proc.stdout.readline().strip()
    assert TEMP_PATTERN.match(tmp_name), proc.stderr.read()
    assert (target.parent / tmp_name).stat().st_size == 2**20
    return proc, tmp_name


def test_sigterm_during_a_write_removes_the_temporary_file(tmp_path):
    target = tmp_path / "out.nc"
    proc, _ = _start_writer(target)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143 and "terminated SIGTERM" in out, err
    assert list(tmp_path.iterdir()) == []


def test_after_sigkill_the_next_run_sweeps_the_leftover(tmp_path):
    target = tmp_path / "out.csv"
    proc, tmp_name = _start_writer(target)
    proc.kill()
    proc.communicate(timeout=30)
    assert (tmp_path / tmp_name).exists()  # SIGKILL cannot be caught
    time.sleep(0.05)  # the next run starts after the leftover's last write
    res = subprocess.run(
        [sys.executable, "-c", "from predsync.core.fileio import write_atomic; import sys; "
         "write_atomic(sys.argv[1], 'k\\n')", str(tmp_path / "other.csv")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.csv"]


def test_signals_raise_keeps_a_handler_only_when_asked():
    from predsync.core.errors import Terminated
    from predsync.core.signals import signals_raise

    seen = []

    def mine(signum, frame):
        seen.append(signum)

    old = signal.signal(signal.SIGHUP, mine)
    try:
        with signals_raise(keep_installed=True):  # as run_study does: the caller's is kept
            os.kill(os.getpid(), signal.SIGHUP)
        assert seen == [signal.SIGHUP]
        with pytest.raises(Terminated, match="SIGHUP"), signals_raise():  # as the CLI does
            os.kill(os.getpid(), signal.SIGHUP)
        assert seen == [signal.SIGHUP] and signal.getsignal(signal.SIGHUP) is mine
    finally:
        signal.signal(signal.SIGHUP, old)
