"""The launcher of a live run: one OS process per node, one start instant, a clean stop.

:class:`LiveRun` writes each node's spec (local data only) to ``DIR/logs/spec_<i>.json``,
starts one process per node (the exosystem and every agent, :mod:`predsync.live.agent`)
in its own process group with ``CYCLONEDDS_URI`` set, and talks to each over its stdin
and stdout:

* every process says ``READY <step ns>`` once all its edges are matched on DDS;
* the launcher checks the period against the slowest measured step, picks one start
  instant ``t0`` (wall clock, a little ahead) and sends ``START <t0>`` to all;
* each process says ``DONE`` after step ``K`` (or ``STOPPED``, ``ERROR <line>``).

A process that exits before ``DONE`` has *crashed*. With ``on_crash="stop"`` (default)
every other process gets ``SIGTERM`` at once and all are gone within about a second;
with ``on_crash="continue"`` the others run on, and the dead node's receivers fall back
as their receive policy says. ``SIGINT``/``SIGTERM`` to the launcher stop every process.
Whatever happens, :meth:`LiveRun.close` leaves no process behind (``SIGTERM``, then
``SIGKILL`` after a grace period), and the processes die with the launcher
(``PR_SET_PDEATHSIG``) even if it is killed.
"""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any, cast

from predsync.core.errors import PredsyncError
from predsync.core.fileio import write_atomic

__all__ = ["LiveConfig", "Crash", "LiveOutcome", "LiveRun", "agent_command"]

#: seconds between the start signal and step 0 (every process must have read it)
START_LEAD_S = 0.3
#: seconds a process has to stop after SIGTERM before it is killed
STOP_GRACE_S = 1.0


def agent_command(spec_path: str | Path) -> list[str]:
    """The command line of one node process: ``python -m predsync.live.agent SPEC``.

    The process imports only what a deployed node needs (the node classes, the live
    runtime, numpy and Cyclone DDS), not the design, analysis or result code and their
    scientific libraries, so that it starts fast (a test guards this).
    """
    return [sys.executable, "-m", "predsync.live.agent", str(spec_path)]


@dataclass
class LiveConfig:
    """Everything a live run needs besides the scenario (see ``predsync live --help``)."""

    method: str = "exact"
    controller: str = "state"
    receive: str = "playout"
    period_ns: int = 20_000_000
    steps: int = 150
    log_dir: Path = Path("live/logs")
    domain: int = 1
    dds_uri: str = ""
    plant: str | None = None
    on_crash: str = "stop"
    flush_every: int = 50
    discovery_timeout: float = 60.0
    crash: dict[int, int] = field(default_factory=dict)
    priority: int | None = None


@dataclass(frozen=True)
class Crash:
    """A node process that exited before it finished."""

    node: int
    returncode: int
    step: int  # the step due when the launcher saw it exit

    def describe(self) -> str:
        """``agent 3 died at about step 57 (killed by SIGKILL)``."""
        who = "the exosystem" if self.node == 0 else f"agent {self.node}"
        if self.returncode < 0:
            how = f"killed by {signal.Signals(-self.returncode).name}"
        else:
            how = f"exit code {self.returncode}"
        return f"{who} died at about step {self.step} ({how})"


@dataclass
class LiveOutcome:
    """How a live run ended."""

    status: str  # done | crashed | interrupted
    t0_ns: int
    step_ns: dict[int, int]
    crashes: list[Crash]
    discovery_s: float
    run_s: float
    messages: dict[int, str] = field(default_factory=dict)


class LiveRun:
    """Start, run and stop the processes of one live run (use as a context manager).

    Parameters
    ----------
    specs : dict ``{node: spec}``
        From :func:`predsync.live.node_specs.node_specs`.
    config : LiveConfig
    """

    def __init__(self, specs: dict[int, dict], config: LiveConfig) -> None:
        self.specs = specs
        self.cfg = config
        self.procs: dict[int, subprocess.Popen] = {}
        self._err: dict[int, IO[bytes]] = {}
        self._interrupted: int | None = None
        #: nodes the launcher itself asked to stop (their exit is no crash)
        self.signaled: set[int] = set()
        self._old_handlers: dict[int, Callable[[int, FrameType | None], Any] | int | None] = {}

    # -- processes ---------------------------------------------------------------------
    def _run_spec(self) -> dict:
        c = self.cfg
        return {
            "steps": c.steps,
            "period_ns": c.period_ns,
            "receive": c.receive,
            "domain": c.domain,
            "log_dir": str(c.log_dir),
            "plant": c.plant,
            "flush_every": c.flush_every,
            "discovery_timeout": c.discovery_timeout,
            "crash": {str(n): s for n, s in c.crash.items()},
            "priority": c.priority,
        }

    def start(self) -> None:
        """Write the specs and start one process per node."""
        c = self.cfg
        c.log_dir.mkdir(parents=True, exist_ok=True)
        for old in [
            *c.log_dir.glob("node_*.npz"),
            *c.log_dir.glob("node_*.rx"),
            *c.log_dir.glob("node_*.err"),
        ]:
            old.unlink()
        env = dict(os.environ)
        env["CYCLONEDDS_URI"] = c.dds_uri
        env["PREDSYNC_LIVE_PARENT"] = str(os.getpid())
        run = self._run_spec()
        for n, spec in sorted(self.specs.items()):
            path = c.log_dir / f"spec_{n}.json"
            write_atomic(path, json.dumps({"run": run, "node": spec}))
            err = open(c.log_dir / f"node_{n}.err", "wb")  # noqa: SIM115 - closed in close()
            self._err[n] = err
            self.procs[n] = subprocess.Popen(
                agent_command(path),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                env=env,
                process_group=0,
                close_fds=True,
            )

    def _handle_signal(self, signum, frame) -> None:
        self._interrupted = signum

    def __enter__(self) -> LiveRun:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):  # not the main thread
                self._old_handlers[sig] = signal.signal(sig, self._handle_signal)
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _send(self, n: int, line: str) -> None:
        stdin = self.procs[n].stdin
        assert stdin is not None  # opened with PIPE
        with contextlib.suppress(BrokenPipeError, OSError, ValueError):
            stdin.write((line + "\n").encode())
            stdin.flush()

    def stop(self, nodes=None, grace_s: float = STOP_GRACE_S) -> None:
        """``SIGTERM`` to ``nodes`` (default all), ``SIGKILL`` to those left after ``grace_s``."""
        nodes = sorted(self.procs) if nodes is None else nodes
        live = [n for n in nodes if self.procs[n].poll() is None]
        self.signaled.update(live)
        for n in live:
            with contextlib.suppress(ProcessLookupError):
                self.procs[n].send_signal(signal.SIGTERM)
        end = time.monotonic() + grace_s
        for n in live:
            try:
                self.procs[n].wait(max(end - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.procs[n].pid, signal.SIGKILL)
                self.procs[n].wait()

    def close(self) -> None:
        """Stop and reap every process; restore the signal handlers."""
        self.stop()
        for p in self.procs.values():
            for f in filter(None, (p.stdin, p.stdout)):
                with contextlib.suppress(Exception):
                    f.close()
        for f in self._err.values():
            f.close()
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self._old_handlers.clear()

    # -- protocol ----------------------------------------------------------------------
    def _lines(self, sel: selectors.BaseSelector, timeout: float):
        """``(node, line)`` pairs read within ``timeout`` s; ``(node, None)`` at EOF."""
        out: list[tuple[int, str | None]] = []
        for key, _ in sel.select(timeout):
            n = key.data
            line = cast(IO[bytes], key.fileobj).readline()  # a stdout registered below
            if not line:
                sel.unregister(key.fileobj)
                out.append((n, None))
            else:
                out.append((n, line.decode(errors="replace").strip()))
        return out

    def _selector(self) -> selectors.BaseSelector:
        sel = selectors.DefaultSelector()
        for n, p in self.procs.items():
            assert p.stdout is not None  # opened with PIPE
            sel.register(p.stdout, selectors.EVENT_READ, n)
        return sel

    def _error_of(self, n: int, message: str | None) -> str:
        if message:
            return message
        rc = self.procs[n].poll()
        who = "the exosystem" if n == 0 else f"agent {n}"
        err = self.cfg.log_dir / f"node_{n}.err"
        tail = ""
        with contextlib.suppress(OSError):
            lines = [ln for ln in err.read_text(errors="replace").splitlines() if ln.strip()]
            tail = f": {lines[-1].strip()}" if lines else ""
        return f"{who}'s process exited with code {rc} before it was ready{tail} (log: {err})"

    def wait_ready(self) -> dict[int, int]:
        """Wait for ``READY`` from every process; their measured step times (ns)."""
        sel = self._selector()
        ready: dict[int, int] = {}
        end = time.monotonic() + self.cfg.discovery_timeout + 30.0
        while len(ready) < len(self.procs):
            if self._interrupted:
                raise KeyboardInterrupt
            if time.monotonic() > end:
                missing = sorted(set(self.procs) - set(ready))
                raise PredsyncError(
                    f"DDS discovery: node(s) {', '.join(map(str, missing))} not ready within "
                    f"{self.cfg.discovery_timeout + 30:g} s"
                )
            for n, line in self._lines(sel, 0.2):
                if line is None or line.startswith("ERROR"):
                    msg = None if line is None else line[len("ERROR ") :]
                    self.procs[n].wait()
                    raise PredsyncError(self._error_of(n, msg))
                if line.startswith("READY "):
                    ready[n] = int(line.split()[1])
        sel.close()
        return ready

    def run(self) -> LiveOutcome:
        """Start the processes' clocks together and supervise them until they finish."""
        c = self.cfg
        t_start = time.monotonic()
        step_ns = self.wait_ready()
        discovery_s = time.monotonic() - t_start
        slowest = max(step_ns, key=lambda n: step_ns[n])
        if step_ns[slowest] >= c.period_ns:
            who = "the exosystem" if slowest == 0 else f"agent {slowest}"
            raise PredsyncError(
                f"--period {c.period_ns / 1e6:g}ms: shorter than the measured step time of "
                f"{who}, {step_ns[slowest] / 1e6:.3g} ms (90th percentile of 30 steps); "
                f"use --period {_suggest(step_ns[slowest])} or more"
            )
        t0 = time.time_ns() + int(START_LEAD_S * 1e9)
        for n in self.procs:
            self._send(n, f"START {t0}")
        t_run = time.monotonic()
        status, crashes, messages = self._supervise(t0)
        return LiveOutcome(
            status=status,
            t0_ns=t0,
            step_ns=step_ns,
            crashes=crashes,
            discovery_s=discovery_s,
            run_s=time.monotonic() - t_run,
            messages=messages,
        )

    def _supervise(self, t0: int) -> tuple[str, list[Crash], dict[int, str]]:
        c = self.cfg
        sel = self._selector()
        finished: dict[int, str] = {}
        crashes: list[Crash] = []
        messages: dict[int, str] = {}
        run_end = time.monotonic() + START_LEAD_S + (c.steps + 1) * c.period_ns / 1e9 + 10.0
        status = "done"
        while True:
            lines = self._lines(sel, 0.05)
            step_now = max(int((time.time_ns() - t0) // c.period_ns), 0)
            # one look at each process per round: a process that exits after this look is
            # judged in the next round, after its last words have been read
            rcs = {n: p.poll() for n, p in self.procs.items()}
            for n, p in self.procs.items():
                if rcs[n] is not None and n not in finished:  # read what it said last
                    with contextlib.suppress(OSError, ValueError):
                        lines += [(n, ln.decode(errors="replace").strip()) for ln in p.stdout or ()]
            for n, line in lines:
                if line in ("DONE", "STOPPED"):
                    finished[n] = line
                elif line and line.startswith("ERROR"):
                    messages[n] = line[len("ERROR ") :]
            for n in self.procs:
                rc = rcs[n]
                done = n in finished or n in self.signaled or any(cr.node == n for cr in crashes)
                if rc is None or done:
                    continue
                crashes.append(Crash(n, rc, min(step_now, c.steps)))
                if c.on_crash == "stop":
                    status = "crashed"
                    self.stop()
            if self._interrupted:
                self.stop()
                status = "interrupted"
            if all(rc is not None for rc in rcs.values()):
                break
            if time.monotonic() > run_end:
                hung = [n for n, rc in rcs.items() if rc is None]
                self.stop()
                raise PredsyncError(
                    f"live run: node(s) {', '.join(map(str, hung))} had not finished 10 s after "
                    "step K was due (hung?); every process was stopped"
                )
        sel.close()
        if crashes and status == "done":
            status = "crashed"
        return status, crashes, messages


def _suggest(ns: int) -> str:
    """A round period above ``ns``: ``2ms``, ``5ms``, ``10ms``, ``20ms``, ..."""
    for ms in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000):
        if ms * 1e6 > 1.5 * ns:
            return f"{ms}ms"
    return f"{int(3 * ns / 1e9) + 1}s"
