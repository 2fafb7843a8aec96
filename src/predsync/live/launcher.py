"""The launcher of a live run: one OS process per node on its host, one start, a clean stop.

:class:`LiveRun` starts one process per node (the exosystem and every agent,
:mod:`predsync.live.agent`) through its host's command (:mod:`predsync.live.hosts`: directly,
``ip netns exec``, ``ssh``), each in its own process group, and talks to each over its stdin
and stdout only (the protocol is in :mod:`predsync.live.agent`):

1. it sends each node its spec (its local data, the run's settings and its host's Cyclone
   DDS configuration); every node imports and builds itself and says ``IMPORTED``;
2. once all have, it says ``JOIN``: the nodes join the DDS domain together (importing while
   others discover costs 8 to 38 s of discovery for 49 processes on two cores, importing
   first 3 to 5 s) and each says ``READY`` when its edges are matched;
3. it has each node measure its step time, one at a time (``MEASURE``: so that 49 nodes
   measuring together do not measure each other), and refuses a period shorter than the
   slowest step, or than the CPU time the nodes on this machine need per period on its
   cores (the others wait idle meanwhile); on ``ALIGN`` the agents estimate their clocks'
   offsets to the exosystem's (``ALIGNED``); the exosystem picks ``t0`` on its own clock
   (``T0``) and every agent gets ``START t0``;
4. each node streams its log, a row per step, which the launcher writes to
   ``DIR/logs/node_<i>.npz`` (:class:`predsync.live.log.LogSink`), and says ``DONE``.

A node that ends before ``DONE`` without being asked (killed, ``SIGTERM``, an error) has
*failed*: :class:`Crash` says which, at which step and how. With ``on_crash="stop"``
(default) every other node is stopped at once; with ``"continue"`` they run on. ``SIGINT``,
``SIGTERM`` or ``SIGHUP`` to the launcher stop every node (``status = "interrupted"``).
Stopping a node is ``STOP`` on its input (which works through any host command), then
``SIGTERM``, then ``SIGKILL``, a grace period apart, while its last words are still read.
Whatever happens, :meth:`LiveRun.close` leaves no process behind, and the nodes die with
the launcher (``PR_SET_PDEATHSIG``; over ``ssh``, the end of their input) even if it is
killed.

Lines are read with ``os.read`` and split here: a buffered ``readline`` after ``select``
can keep a line in its buffer that ``select`` then never reports.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

from predsync.core.errors import PredsyncError
from predsync.core.fileio import atomic_path
from predsync.live.hosts import HostPlan, this_host
from predsync.live.log import LogSink, log_path

__all__ = ["LiveConfig", "Crash", "LiveOutcome", "LiveRun", "agent_command"]

#: seconds between the start signal and step 0 (every process must have read it), plus a
#: little per process (the start goes to each in turn)
START_LEAD_S = 0.3
START_LEAD_PER_PROCESS_S = 0.005
#: seconds a node has after STOP before SIGTERM, and after SIGTERM before SIGKILL
STOP_GRACE_S = 1.0
#: a node stalled this long (s) loses no message (history depth, messages.edge_qos)
STALL_COVER_S = 1.0
#: the share of this machine's cores the nodes on it may need per period (the rest: DDS's
#: own threads, serialization of what arrives, the launcher, the operating system)
MAX_CPU_SHARE = 0.7
#: seconds between the launcher's looks at the running nodes
PUMP_S = 0.02
#: signals that interrupt the launcher
INTERRUPTS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def agent_command(python: str | None = None, label: str = "") -> list[str]:
    """The command line of one node process: ``python -m predsync.live.agent - [LABEL]``.

    The process reads its spec on stdin and imports only what a deployed node needs (the
    node classes, the live runtime, numpy and Cyclone DDS), not the design, analysis or
    result code and their scientific libraries, so that it starts fast (a test guards this).
    ``label`` (``node=3 run=DIR``, ignored by the node) names the process in ``ps``.
    """
    return [python or sys.executable, "-m", "predsync.live.agent", "-", *label.split()]


def discovery_timeout_s(processes: int) -> float:
    """Seconds the discovery of ``processes`` may take: 60 s, and more for large runs (it
    grows about with the square of the processes: 49 took 3 to 5 s, 100 took 18 to 39 s on
    two busy cores)."""
    return 60.0 + 0.02 * processes**2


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
    discovery_timeout: float | None = None
    crash: dict[int, int] = field(default_factory=dict)
    priority: int | None = None
    hosts: HostPlan | None = None
    lease_s: float = 10.0
    clock_errors: dict[int, tuple[int, float]] = field(default_factory=dict)
    align: bool = True

    @property
    def discovery_s(self) -> float:
        """The discovery time-out (s): the one given, else :func:`discovery_timeout_s` of
        the run's processes."""
        n = len(self.hosts.placement) if self.hosts is not None else 2
        return self.discovery_timeout or discovery_timeout_s(n)


@dataclass(frozen=True)
class Crash:
    """A node that ended before it finished, without being asked to."""

    node: int
    returncode: int | None
    step: int  # the last step it completed (-1: none)
    signal: str | None = None  # the signal it reported (SIGTERM) or died of (SIGKILL)
    reason: str = ""  # its ERROR line, or "hung"

    def describe(self) -> str:
        """``agent 3 died after step 57 (killed by SIGKILL)``."""
        who = "the exosystem" if self.node == 0 else f"agent {self.node}"
        when = f"after step {self.step}" if self.step >= 0 else "before its first step"
        if self.reason == "hung":
            return f"{who} hung {when} (stopped by the launcher)"
        if self.signal is not None and (self.returncode or 0) >= 0:
            return f"{who} stopped {when} (by {self.signal})"
        if self.signal is not None:
            return f"{who} died {when} (killed by {self.signal})"
        how = f"exit code {self.returncode}" + (f": {self.reason}" if self.reason else "")
        return f"{who} died {when} ({how})"

    def as_dict(self) -> dict[str, Any]:
        """JSON-able, as ``run.json``'s outcome keeps it."""
        return {
            "node": self.node,
            "step": self.step,
            "signal": self.signal,
            "returncode": self.returncode,
            "reason": self.reason,
            "text": self.describe(),
        }


@dataclass
class LiveOutcome:
    """How a live run ended."""

    status: str  # completed | node-failed | interrupted
    t0_ns: int
    step_ns: dict[int, int]
    crashes: list[Crash]
    discovery_s: float
    run_s: float
    messages: dict[int, str] = field(default_factory=dict)
    interrupt: str | None = None  # the signal that interrupted the launcher
    aligned: dict[int, tuple[int, int]] = field(default_factory=dict)
    import_s: float = 0.0
    align_s: float = 0.0  # from the last READY to the last ALIGNED (with the step times)


class _Reader:
    """The lines of one child's stdout (``os.read`` and own splitting)."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.fd = stream.fileno()
        os.set_blocking(self.fd, False)
        self.buf = b""
        self.eof = False

    def read(self) -> list[str]:
        out: list[str] = []
        while True:
            try:
                chunk = os.read(self.fd, 1 << 20)
            except BlockingIOError:
                break
            except OSError:
                chunk = b""
            if not chunk:
                self.eof = True
                break
            self.buf += chunk
        *done, self.buf = self.buf.split(b"\n")
        out += [ln.decode(errors="replace").strip() for ln in done]
        if self.eof and self.buf:
            out.append(self.buf.decode(errors="replace").strip())
            self.buf = b""
        return [ln for ln in out if ln]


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
        self.hosts = config.hosts or this_host(max(specs))
        self.procs: dict[int, subprocess.Popen] = {}
        self.sinks: dict[int, LogSink] = {}
        self._readers: dict[int, _Reader] = {}
        self._sel: selectors.BaseSelector | None = None
        self._err: dict[int, IO[bytes]] = {}
        #: the threads writing each node's SPEC line (a spec can exceed a pipe's buffer, and
        #: a host's command may never read it: the main thread must not block on the write)
        self._spec_writers: dict[int, threading.Thread] = {}
        self._interrupted: str | None = None
        #: nodes the launcher itself asked to stop (their end is no failure), and when
        self.signaled: dict[int, float] = {}
        self._escalated: dict[int, int] = {}
        self.said: dict[int, list[str]] = {n: [] for n in specs}
        self._old_handlers: dict[int, Callable[[int, FrameType | None], Any] | int | None] = {}

    # -- processes ---------------------------------------------------------------------
    def _run_spec(self, n: int) -> dict:
        c = self.cfg
        host = self.hosts.host_of(n)
        if c.dds_uri:
            dds = c.dds_uri
        else:
            from predsync.live.transport import host_config

            dds = host_config(
                host.address, self.hosts.addresses, self.hosts.max_per_host, c.lease_s
            )
        return {
            "steps": c.steps,
            "period_ns": c.period_ns,
            "receive": c.receive,
            "domain": c.domain,
            "dds_config": dds,
            "plant": c.plant,
            "discovery_timeout": c.discovery_s + 10.0,
            "crash": {str(k): s for k, s in c.crash.items()},
            "priority": c.priority,
            "hold": True,
            "stall_periods": int(math.ceil(STALL_COVER_S * 1e9 / c.period_ns)),
            "align": c.align,
            "agents": sorted(m for m in self.specs if m != 0),
            "clock_error": {str(k): list(v) for k, v in c.clock_errors.items()},
            "align_interval_s": max(0.01, 0.001 * len(self.specs)),
            "sync_interval_s": max(0.25, 0.01 * len(self.specs)),
        }

    def start(self) -> None:
        """Write the specs and start one process per node (from this, the main, thread:
        ``PR_SET_PDEATHSIG`` follows the thread that started a child)."""
        c = self.cfg
        c.log_dir.mkdir(parents=True, exist_ok=True)
        for old in [*c.log_dir.glob("node_*.*"), *c.log_dir.glob("spec_*.json")]:
            old.unlink()
        env = dict(os.environ)
        env["PREDSYNC_LIVE_PARENT"] = str(os.getpid())
        env.pop("CYCLONEDDS_URI", None)  # the spec carries each host's configuration
        self._sel = selectors.DefaultSelector()
        for n, spec in sorted(self.specs.items()):
            full = {"run": self._run_spec(n), "node": spec}
            text = json.dumps(full)
            with atomic_path(c.log_dir / f"spec_{n}.json") as tmp:  # a record: no fsync
                tmp.write_text(text)
            self.sinks[n] = LogSink(log_path(c.log_dir, n), n, c.steps)
            err = open(c.log_dir / f"node_{n}.err", "wb")  # noqa: SIM115 - closed in close()
            self._err[n] = err
            host = self.hosts.host_of(n)
            # the launcher is the node's parent only when the host's command execs the node
            # (here, ip netns exec): then a node whose parent is another has lost it
            direct = host.execs_node
            argv = self.hosts.argv(n, agent_command(host.python, f"node={n} run={c.log_dir}"))
            try:
                p = subprocess.Popen(
                    argv,
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=err,
                    env=env
                    if direct
                    else {k: v for k, v in env.items() if k != "PREDSYNC_LIVE_PARENT"},
                    process_group=0,
                    close_fds=True,
                )
            except OSError as exc:  # the host's command is not there (no ssh, a wrong path)
                raise PredsyncError(
                    f"host {host.name}: node {n} could not be started with {argv[0]!r} "
                    f'({exc.strerror or exc}); expected a command = "... {{cmd}}" that '
                    "runs on this machine"
                ) from None
            self.procs[n] = p
            assert p.stdout is not None  # opened with PIPE
            self._readers[n] = _Reader(p.stdout)
            self._sel.register(p.stdout, selectors.EVENT_READ, n)
            writer = threading.Thread(
                target=self._send, args=(n, "SPEC " + text), name=f"spec-{n}", daemon=True
            )
            writer.start()
            self._spec_writers[n] = writer

    def _handle_signal(self, signum, frame) -> None:
        self._interrupted = signal.Signals(signum).name

    def __enter__(self) -> LiveRun:
        for sig in INTERRUPTS:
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

    def ask_stop(self, nodes=None) -> None:
        """Ask ``nodes`` (default all) to stop after their current step: ``STOP``, then
        ``SIGTERM`` and ``SIGKILL`` a grace period apart (:meth:`pump` escalates)."""
        nodes = sorted(self.procs) if nodes is None else nodes
        now = time.monotonic()
        for n in nodes:
            if self.procs[n].poll() is None and n not in self.signaled:
                self.signaled[n] = now
                self._send(n, "STOP")

    def _escalate(self) -> None:
        now = time.monotonic()
        for n, t in self.signaled.items():
            p = self.procs[n]
            if p.poll() is not None:
                continue
            stage = self._escalated.get(n, 0)
            if stage == 0 and now - t > STOP_GRACE_S:
                self._escalated[n] = 1
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGTERM)
            elif stage == 1 and now - t > 2 * STOP_GRACE_S:
                self._escalated[n] = 2
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)

    def close(self) -> None:
        """Stop and reap every process (``STOP``, ``SIGTERM``, ``SIGKILL``); restore the
        signal handlers; close the logs."""
        self.ask_stop()
        end = time.monotonic() + 3 * STOP_GRACE_S + 1.0
        while any(p.poll() is None for p in self.procs.values()):
            if time.monotonic() > end:
                for p in self.procs.values():
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(p.pid, signal.SIGKILL)
                break
            self.pump(0.05)
        for p in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5.0)
            for f in filter(None, (p.stdin, p.stdout)):
                with contextlib.suppress(Exception):
                    f.close()
        if self._sel is not None:
            self._sel.close()
            self._sel = None
        for f in self._err.values():
            f.close()
        for sink in self.sinks.values():
            sink.close()
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self._old_handlers.clear()

    # -- protocol ----------------------------------------------------------------------
    def pump(self, timeout: float) -> list[tuple[int, str | None]]:
        """Read what the nodes said within ``timeout`` s: their log lines go to their sinks,
        the others come back as ``(node, line)``; ``(node, None)`` at the end of a stream."""
        self._escalate()
        out: list[tuple[int, str | None]] = []
        if self._sel is None:
            return out
        for key, _ in self._sel.select(timeout) if self._sel.get_map() else []:
            n = key.data
            rd = self._readers[n]
            for line in rd.read():
                if not self._log_line(n, line):
                    self.said[n].append(line)
                    out.append((n, line))
            if rd.eof:
                self._sel.unregister(key.fileobj)
                out.append((n, None))
        if not self._sel.get_map():
            time.sleep(min(timeout, 0.01))
        return out

    def _log_line(self, n: int, line: str) -> bool:
        sink = self.sinks[n]
        before = sink.steps_done
        try:
            if not sink.apply(line):
                return False
        except (ValueError, KeyError, IndexError):  # a garbled line: not a log line
            return False
        fe = self.cfg.flush_every
        if sink.steps_done // fe > before // fe:
            sink.flush()
        return True

    def _who(self, n: int) -> str:
        return "the exosystem" if n == 0 else f"agent {n}"

    def _stderr_tail(self, n: int) -> str:
        err = self.cfg.log_dir / f"node_{n}.err"
        with contextlib.suppress(OSError):
            self._err[n].flush()
            lines = [ln for ln in err.read_text(errors="replace").splitlines() if ln.strip()]
            if lines:
                return lines[-1].strip()
        return ""

    def _failed_to_start(self, n: int, message: str | None) -> PredsyncError:
        if message:
            return PredsyncError(message)
        rc = self.procs[n].poll()
        tail = self._stderr_tail(n)
        err = self.cfg.log_dir / f"node_{n}.err"
        host = self.hosts.host_of(n)
        on = "" if self.cfg.hosts is None else f" on {host.name}"
        return PredsyncError(
            f"{self._who(n)}'s process{on} exited with code {rc} before it was ready"
            f"{': ' + tail if tail else ''} (log: {err})"
        )

    def _wait_all(self, word: str, nodes, timeout: float, what: str) -> dict[int, str]:
        """``{node: rest of its line}`` once each of ``nodes`` said ``word`` (now or before:
        a node may say it while the launcher waits for another word)."""
        got: dict[int, str] = {}
        end = time.monotonic() + timeout
        while True:
            for n in nodes:
                if n not in got:
                    line = next((ln for ln in self.said[n] if ln.split()[0] == word), None)
                    if line is not None:
                        got[n] = line[len(word) :].strip()
            if len(got) == len(nodes):
                return got
            if self._interrupted:
                self._raise_interrupt()
            if time.monotonic() > end:
                raise PredsyncError(self._late(sorted(set(nodes) - set(got)), what, timeout))
            for n, line in self.pump(0.1):
                if line is None or line.startswith("ERROR"):
                    msg = None if line is None else line[len("ERROR ") :]
                    if line is None:
                        with contextlib.suppress(subprocess.TimeoutExpired):
                            self.procs[n].wait(2.0)
                    raise self._failed_to_start(n, msg)

    def _raise_interrupt(self) -> None:
        """An interrupt before the first step: ``KeyboardInterrupt`` (``SIGINT``) or
        :class:`~predsync.core.errors.Terminated` (``SIGTERM``, ``SIGHUP``)."""
        from predsync.core.errors import Terminated

        if self._interrupted == "SIGINT":
            raise KeyboardInterrupt
        raise Terminated(self._interrupted)

    def _late(self, missing: list[int], what: str, timeout: float) -> str:
        parts = []
        for n in missing[:8]:
            said = [s for s in self.said[n] if s.startswith("UNMATCHED")]
            detail = f"unmatched {said[-1].split(' ', 1)[1]}" if said else "no word"
            tail = self._stderr_tail(n)
            if tail:
                detail += f"; its log: {tail}"
            parts.append(f"{n} ({detail})")
        more = f" and {len(missing) - 8} more" if len(missing) > 8 else ""
        return (
            f"{what}: node(s) {'; '.join(parts)}{more} not ready within {timeout:g} s "
            f"(logs in {self.cfg.log_dir})"
        )

    def run(self) -> LiveOutcome:
        """Start the processes, align their clocks, start their steps together and
        supervise them until they finish."""
        c = self.cfg
        nodes = sorted(self.procs)
        agents = [n for n in nodes if n != 0]
        t_start = time.monotonic()
        self._wait_all("IMPORTED", nodes, 120.0 + 2.0 * len(nodes), "start")
        import_s = time.monotonic() - t_start
        for writer in self._spec_writers.values():  # each node has read its spec: done
            writer.join(timeout=5.0)
        for n in nodes:
            self._send(n, "JOIN")
        t_join = time.monotonic()
        self._wait_all("READY", nodes, c.discovery_s, "DDS discovery")
        discovery_s = time.monotonic() - t_join
        step_ns: dict[int, int] = {}
        median_ns: dict[int, int] = {}
        for n in nodes:  # one at a time: each measures its own step, not the others'
            self._send(n, "MEASURE")
            p90, p50 = self._wait_all("STEP", [n], 60.0, "step time")[n].split()
            step_ns[n], median_ns[n] = int(p90), int(p50)
        self._check_period(step_ns, median_ns)
        aligned: dict[int, tuple[int, int]] = {}
        if c.align and agents:
            for n in nodes:
                self._send(n, "ALIGN")
            got = self._wait_all("ALIGNED", agents, 30.0 + 0.2 * len(nodes), "clock alignment")
            aligned = {n: (int(v.split()[0]), int(v.split()[1])) for n, v in got.items()}
        align_s = time.monotonic() - t_join - discovery_s
        lead = START_LEAD_S + START_LEAD_PER_PROCESS_S * len(nodes)
        self._send(0, f"START {int(lead * 1e9)}")
        t0 = int(self._wait_all("T0", [0], 10.0, "start")[0])
        for n in agents:
            self._send(n, f"START {t0}")
        t_run = time.monotonic()
        status, crashes, messages = self._supervise(t_run + lead)
        return LiveOutcome(
            status=status,
            t0_ns=t0,
            step_ns=step_ns,
            crashes=crashes,
            discovery_s=discovery_s,
            run_s=time.monotonic() - t_run,
            messages=messages,
            interrupt=self._interrupted,
            aligned=aligned,
            import_s=import_s,
            align_s=align_s,
        )

    def _check_period(self, step_ns: dict[int, int], median_ns: dict[int, int]) -> None:
        """Refuse a period shorter than the slowest node's step (90th percentile), or than the
        CPU time per period the nodes on this machine need together (their median steps) on
        its cores."""
        c = self.cfg
        slowest = max(step_ns, key=lambda n: step_ns[n])
        if step_ns[slowest] >= c.period_ns:
            raise PredsyncError(
                f"--period {c.period_ns / 1e6:g}ms: shorter than the measured step time of "
                f"{self._who(slowest)}, {step_ns[slowest] / 1e6:.3g} ms (90th percentile of "
                f"30 steps); use --period {_suggest(step_ns[slowest])} or more"
            )
        here = [n for n in step_ns if self.hosts.host_of(n).on_this_machine]
        cores = os.cpu_count() or 1
        need = sum(median_ns[n] for n in here)
        if len(here) > 1 and need > MAX_CPU_SHARE * cores * c.period_ns:
            raise PredsyncError(
                f"--period {c.period_ns / 1e6:g}ms: the {len(here)} node processes on this "
                f"machine need {need / 1e6:.3g} ms of CPU per step together (the sum of their "
                f"measured median steps), more than {MAX_CPU_SHARE:.0%} of its {cores} cores "
                f"can give in a period; use --period {_suggest(int(need / cores / MAX_CPU_SHARE))}"
                " or more, or fewer agents, or more hosts"
            )

    def _supervise(self, t_first: float) -> tuple[str, list[Crash], dict[int, str]]:
        c = self.cfg
        finished: dict[int, str] = {}
        stopped: dict[int, str] = {}
        crashes: list[Crash] = []
        messages: dict[int, str] = {}
        judged: set[int] = set()
        status = "completed"
        period = c.period_ns / 1e9
        last_row = {n: t_first for n in self.procs}
        seen_steps = {n: 0 for n in self.procs}
        hang_s = max(10.0, 20 * period)
        exited: dict[int, float] = {}
        while True:
            # a look every 20 ms: the pipes hold hundreds of steps, and reading them in batches
            # costs the launcher a fraction of reading every line as it comes
            time.sleep(PUMP_S)
            lines = self.pump(0.0)
            now = time.monotonic()
            for n, line in lines:
                if line is None:
                    continue
                word = line.split()[0]
                if word == "DONE":
                    finished[n] = "done"
                elif word == "STOPPED":
                    stopped[n] = line.split()[1] if len(line.split()) > 1 else "STOP"
                elif word == "ERROR":
                    messages[n] = line[len("ERROR ") :]
            for n, sink in self.sinks.items():
                if sink.steps_done != seen_steps[n]:
                    seen_steps[n], last_row[n] = sink.steps_done, now
            rcs = {n: p.poll() for n, p in self.procs.items()}
            for n in self.procs:
                rc = rcs[n]
                if n in judged:
                    continue
                hung = (
                    rc is None
                    and n not in finished
                    and n not in self.signaled
                    and now > last_row[n] + hang_s
                    and now > t_first
                )
                if rc is None and not hung:
                    continue
                if rc is not None and not self._readers[n].eof:
                    exited.setdefault(n, now)
                    if now - exited[n] < 2.0:
                        continue  # its last words are still in the pipe: read them first
                judged.add(n)
                if n in finished or (n in self.signaled and not hung):
                    continue
                step = self.sinks[n].steps_done - 1
                if hung:
                    self.ask_stop([n])
                    crashes.append(Crash(n, None, step, None, "hung"))
                else:
                    sig = stopped.get(n)
                    if rc is not None and rc < 0:
                        sig = signal.Signals(-rc).name
                    elif sig in ("STOP", "EOF"):
                        sig = None
                    crashes.append(Crash(n, rc, step, sig, messages.get(n, "")))
                if c.on_crash == "stop":
                    self.ask_stop()
                status = "node-failed"
            if self._interrupted and status != "interrupted":
                self.ask_stop()
                status = "interrupted"
            if all(n in judged for n in self.procs):
                break
        for n, sink in self.sinks.items():
            st = "done" if n in finished else ("stopped" if n in stopped else "killed")
            sink.flush(st)
        return status, crashes, messages


def _suggest(ns: int) -> str:
    """A round period above ``ns``: ``2ms``, ``5ms``, ``10ms``, ``20ms``, ..."""
    for ms in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000):
        if ms * 1e6 > 1.5 * ns:
            return f"{ms}ms"
    return f"{int(3 * ns / 1e9) + 1}s"
