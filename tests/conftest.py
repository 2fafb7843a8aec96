"""Shared helpers of the live tests: the node processes of a run, and a run in the background."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


class LiveRuns:
    """Start ``predsync live`` in the background, find its node processes, wait for steps."""

    predsync = [sys.executable, "-m", "predsync"]
    paper = ROOT / "scenarios" / "paper_example.toml"

    @staticmethod
    def nodes(out: Path) -> dict[int, int]:
        """``{node: pid}`` of the node processes of the run writing to ``out``."""
        found = {}
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"predsync.live.agent" in cmd and f"run={out}/logs".encode() in cmd:
                label = next(c for c in cmd if c.startswith(b"node="))
                found[int(label[5:])] = int(d.name)
        return found

    def none_left(self, out: Path, within: float = 5.0) -> bool:
        end = time.monotonic() + within
        while self.nodes(out):
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def start(self, *args: str) -> subprocess.Popen:
        return subprocess.Popen(
            [*self.predsync, "live", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    @staticmethod
    def wait_steps(out: Path, proc: subprocess.Popen | None = None, timeout: float = 120.0):
        """Until the run in ``out`` has done 50 steps (its first log flush)."""
        end = time.monotonic() + timeout
        while not (out / "logs" / "node_0.npz").exists():
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f"the run ended early: {proc.communicate()}")
            if time.monotonic() > end:
                raise AssertionError("the run did not reach step 50")
            time.sleep(0.02)

    def signal_node(self, out: Path, node: int, sig: signal.Signals) -> None:
        os.kill(self.nodes(out)[node], sig)


@pytest.fixture
def live_runs() -> LiveRuns:
    return LiveRuns()


#: one agent behind the exosystem: two processes, the quickest live run
TINY = """
name = "tiny"
steps = 40
[exosystem]
S = [[1.0]]
F = [[-1.0]]
v0 = [1.0]
[[agents]]
A = [[0.5]]
B = [[1.0]]
C = [[1.0]]
K = [[0.0]]
[[edges]]
from = 0
to = 1
delay = 2
"""


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """The tiny scenario's file (:data:`TINY`)."""
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


# ------------------------------------------------------------------ two workers (pytest-xdist)
#
# `make test` runs the suite on two workers (`-n 2 --dist loadgroup`). Two kinds of tests keep
# to one worker each: the examples of one document run in order in one namespace (a block may
# use what an earlier block defined), so each document is a group; and the runs of the live
# runtime (node processes over DDS, network namespaces) form one group, so that two of them
# never share the cores and their step deadlines at once.

LIVE_GROUP = "live-runtime"


def _group(item: pytest.Item) -> str | None:
    module = Path(str(item.fspath)).name
    if module.startswith("test_live") or item.get_closest_marker("live") is not None:
        return LIVE_GROUP
    callspec = getattr(item, "callspec", None)
    if module == "test_docs.py" and callspec is not None and "key" in callspec.params:
        document = callspec.params["key"][0]
        return LIVE_GROUP if document == "docs/live.md" else f"docs:{document}"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        group = _group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
