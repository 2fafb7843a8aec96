"""One process of a live run: a node, its plant, its receiver, its clock and its DDS transport.

Started by the launcher (:mod:`predsync.live.launcher`) as ``agent_command()`` on its host
(directly, through ``ip netns exec`` or ``ssh``), it talks to the launcher over its stdin and
stdout only, one line per message (docs/live.md#start-and-stop)::

    launcher -> node              node -> launcher
    SPEC <json>                                               its local data and the run's
                                  IMPORTED                    node built, imports done
    JOIN                                                      every node has imported
                                  UNMATCHED <edges>           every 5 s while discovering
                                  READY                       every edge matched on DDS
    MEASURE                       STEP <p90 ns> <p50 ns>      its step time, one node at a time
    ALIGN                         ALIGNED <offset> <rtt>      (agents) clock offset estimated
    START <lead ns>  (exosystem)  T0 <t0>                     t0 on the exosystem's clock
    START <t0>       (agents)
                                  META / COLS / ROW / RX / SYNC   the log, every step
    STOP, or end of input         DONE | STOPPED <why> <k> | ERROR <line>

The process

1. asks the kernel to send it ``SIGTERM`` when the launcher dies (``PR_SET_PDEATHSIG``; over
   ``ssh`` the end of its input says the same);
2. builds the unchanged node class from its spec (:mod:`predsync.live.spec`), its plant and
   its receiver (:mod:`predsync.live.inbox`: held until the channel's delay, or dropped as
   the emulated channel drew), and on ``JOIN`` joins the run's DDS domain with the spec's
   Cyclone configuration;
3. waits until every edge of its own is matched and says ``READY``; measures its step time
   on a copy of itself when asked; an agent estimates its clock's offset to the exosystem's
   with a two-way time transfer (:mod:`predsync.live.timesync`), which it repeats through the
   run, while the exosystem answers;
4. steps at ``t0 + k * period`` of the exosystem's clock for ``k = 0..K``
   (:mod:`predsync.live.clock`), receiving while it waits for each deadline, and streams each
   step's log row to the launcher (:mod:`predsync.live.log`);
5. says ``DONE`` after step ``K`` and leaves the domain.

``SIGTERM``, ``SIGINT``, ``STOP`` or the end of its input stop it after the current step
(``STOPPED SIGTERM 41``: why, and the last step done). Errors go to stdout as one
``ERROR <line>`` (exit code 2) and tracebacks to stderr.

One step ``k`` of an agent (strictly causal, as in the reference engine)::

    arrivals = receiver.take(k)                    # the stamped messages due at k
    u, outbox = node.step(k, arrivals, plant.measure())   # the node's receive policy
    transport.send(k, outbox); plant.actuate(u)
"""

from __future__ import annotations

import copy
import ctypes
import json
import os
import select
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.simulation.nodes import AgentNode

if TYPE_CHECKING:
    from predsync.live.clock import NodeClock
    from predsync.live.inbox import Receiver
    from predsync.live.plant import Plant
    from predsync.live.timesync import OffsetEstimator
    from predsync.live.transport import Transport

__all__ = ["NodeProcess", "Commands", "main"]

#: prctl(2) option: signal to receive when the parent dies
PR_SET_PDEATHSIG = 1
#: seconds between time transfers during the alignment and during the run (at least)
ALIGN_INTERVAL_S = 0.02
SYNC_INTERVAL_S = 0.25
#: seconds of DDS work between looks at the launcher's commands while waiting to start
BUSY_WAIT_S = 0.05


class Stopped(Exception):
    """SIGTERM or SIGINT before the run started."""


class _State:
    stop: str | None = None
    running = False


def _on_signal(signum, frame) -> None:
    _State.stop = signal.Signals(signum).name
    if not _State.running:
        raise Stopped


def die_with_parent() -> None:
    """``SIGTERM`` when the launcher dies; exit at once if it is already gone."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the launcher's process group remains
        pass
    parent = int(os.environ.get("PREDSYNC_LIVE_PARENT", "0") or 0)
    if parent and os.getppid() != parent:
        os._exit(3)


def set_priority(priority: int | None) -> None:
    """Run this process under ``SCHED_FIFO`` at ``priority`` (1..99); ``None``: leave it."""
    if priority is None:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError) as exc:
        raise PredsyncError(
            f"--priority {priority}: the system refused SCHED_FIFO ({exc}); it needs root "
            "or CAP_SYS_NICE"
        ) from None


def emit(text: str) -> None:
    """Write ``text`` (whole lines) to stdout, unbuffered: the launcher's pipe."""
    data = text.encode()
    while data:
        n = os.write(1, data)
        data = data[n:]


def _say(line: str) -> None:
    emit(line + "\n")


class Commands:
    """The launcher's lines on a file descriptor (stdin), read without blocking.

    Reads with ``os.read`` and splits lines itself: a buffered ``readline`` after
    ``select`` can keep a second line in its buffer where ``select`` never sees it.
    """

    def __init__(self, fd: int = 0) -> None:
        self.fd = fd
        self.buf = b""
        self.eof = False
        self.lines: list[str] = []

    def poll(self, timeout_s: float = 0.0) -> list[str]:
        """The complete lines that arrived within ``timeout_s`` (:attr:`eof` at the end)."""
        if not self.lines and not self.eof:
            ready, _, _ = select.select([self.fd], [], [], max(timeout_s, 0.0))
            if ready:
                chunk = os.read(self.fd, 1 << 20)
                if not chunk:
                    self.eof = True
                self.buf += chunk
                *done, self.buf = self.buf.split(b"\n")
                self.lines += [ln.decode(errors="replace").strip() for ln in done]
        out, self.lines = self.lines, []
        return [ln for ln in out if ln]

    def next(self, timeout_s: float, busy=None) -> str | None:
        """The next line within ``timeout_s`` (``None``: end of input); ``busy(s)`` runs
        between looks (the DDS work of the wait) instead of sleeping."""
        end = time.monotonic() + timeout_s
        while True:
            got = self.poll(0.0 if busy is not None else 0.05)
            if got:
                self.lines = got[1:] + self.lines
                return got[0]
            if self.eof:
                return None
            if time.monotonic() > end:
                raise PredsyncError(f"no word from the launcher within {timeout_s:g} s")
            if busy is not None:
                busy(BUSY_WAIT_S)


class NodeProcess:
    """The node, plant, receiver, clock, transport and log of one process.

    Parameters
    ----------
    spec : dict
        ``{"run": {...}, "node": {...}}`` as the launcher sends it.
    """

    def __init__(self, spec: dict) -> None:
        from predsync.live.clock import NodeClock
        from predsync.live.inbox import Receiver
        from predsync.live.log import NodeLog
        from predsync.live.plant import plant_factory
        from predsync.live.spec import build_node, build_plant, in_bounds
        from predsync.live.timesync import OffsetEstimator
        from predsync.live.transport import Transport  # noqa: F401 - imported before JOIN

        # (importing Cyclone DDS while the others discover multiplies discovery time:
        # 5 processes matched in 0.6 s after importing first, in 6.4 s importing at JOIN)
        run, node = spec["run"], spec["node"]
        self.run_spec, self.spec = run, node
        self.id = int(node["id"])
        self.K = int(run["steps"])
        self.period_ns = int(run["period_ns"])
        self.crash_at = run.get("crash", {}).get(str(self.id))
        self.node = build_node(node, run.get("receive"))
        self.is_agent = node["kind"] == "agent"
        self.out_bounds = {int(r): int(b) for r, _, _, b, _ in node["out_edges"]}
        self.receiver: Receiver | None = None
        self.plant: Plant | None = None
        self.in_bounds: dict[int, int] = {}
        self.in_rows: dict[int, int] = {}
        if self.is_agent:
            edges = in_bounds(node)
            hold = run.get("hold", False)
            delays = {int(j): int(d) for j, _, d, _, _, _ in node["in_edges"]}
            drawn = {int(j): d for j, d in (node.get("drawn") or {}).items()}
            self.receiver = Receiver(edges, delays if hold else None, drawn if hold else None)
            self.in_bounds = {j: b for j, (b, _) in edges.items()}
            self.in_rows = {j: r for j, (_, r) in edges.items()}
            self.plant = build_plant(node, plant_factory(run.get("plant")))
        err = (run.get("clock_error") or {}).get(str(self.id), (0, 0.0))
        self.clock: NodeClock = NodeClock(int(err[0]), float(err[1]))
        self.estimator: OffsetEstimator | None = OffsetEstimator() if self.is_agent else None
        self.log = NodeLog(self.id, self.K)
        self.log.meta.update(
            period_ns=self.period_ns, clock_error_ns=int(err[0]), clock_error_ppb=int(err[1] * 1e3)
        )
        self.transport: Transport | None = None
        self.agents = [int(a) for a in run.get("agents", [])]
        self._k = 0
        self._seq = 0
        self._next_sync = 0
        self.sync_interval_ns = int(run.get("align_interval_s", ALIGN_INTERVAL_S) * 1e9)

    # -- DDS -------------------------------------------------------------------------
    def join(self) -> None:
        """Join the run's domain and wait until every edge (and the clock) is matched."""
        from predsync.live.transport import Transport

        run = self.run_spec
        if run.get("dds_config"):
            os.environ["CYCLONEDDS_URI"] = run["dds_config"]
        clock = None if not run.get("align", False) else ("client" if self.is_agent else "server")
        self.transport = transport = Transport(
            int(run["domain"]),
            self.id,
            self.out_bounds,
            self.in_bounds,
            clock,
            self.agents,
            int(run.get("stall_periods", 0)),
        )
        transport.wait_matched(
            float(run.get("discovery_timeout", 60.0)),
            lambda missing: _say("UNMATCHED " + ",".join(missing)),
        )

    def close(self) -> None:
        """Leave the domain."""
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # -- the time transfer ---------------------------------------------------------------
    def clock_work(self) -> None:
        """Answer requests (exosystem), or ask and take answers (agent)."""
        from predsync.live.messages import ClockSync

        tr = self.transport
        if tr is None or tr.clock is None:
            return
        samples = tr.take_clock()
        now = self.clock.now()
        if not self.is_agent:
            for s in samples:
                if int(s.node) in tr.clock_writers:
                    reply = ClockSync(node=s.node, seq=s.seq, t1=s.t1, t2=now, t3=self.clock.now())
                    tr.send_clock(int(s.node), reply)
            return
        est = self.estimator
        assert est is not None  # every agent has one
        for s in samples:
            if int(s.node) == self.id:
                est.add(int(s.t1), int(s.t2), int(s.t3), now)
                self.log.synced(int(s.t1), int(s.t2), int(s.t3), now)
        if now >= self._next_sync:
            self._seq += 1
            t1 = self.clock.now()
            tr.send_clock(0, ClockSync(node=self.id, seq=self._seq, t1=t1, t2=0, t3=0))
            self._next_sync = t1 + self.sync_interval_ns

    def wait_dds(self, timeout_s: float) -> None:
        """Up to ``timeout_s`` of DDS work while waiting for the launcher (no steps yet)."""
        tr = self.transport
        assert tr is not None  # joined
        tr.poll(int(timeout_s * 1e9))  # edge samples before t0: none (nobody steps yet)
        self.clock_work()

    # -- one step ----------------------------------------------------------------------
    def _deliver(self, received, k: int) -> None:
        receiver = self.receiver
        assert receiver is not None  # agents only
        for r in received:
            release = receiver.deliver(r.source, r.stamp, r.payload, arrival=k)
            self.log.received(r.source, r.stamp, k, release, r.recv_ns, r.src_ns)

    def _poll(self, timeout_ns: int) -> None:
        assert self.transport is not None  # joined
        got = self.transport.poll(timeout_ns)
        if got:
            self._deliver(got, self._k)
        self.clock_work()

    def step(self, k: int, send=None) -> None:
        """Step ``k``: inbox, node, publish (``send``), actuate, record."""
        log = self.log
        node = self.node
        if not isinstance(node, AgentNode):
            log.array("v", node.v.shape)[k] = node.v
            outbox = node.step(k)
            if send is not None:
                send(k, outbox)
            return
        plant = self.plant
        assert self.receiver is not None and plant is not None  # every agent has both
        arrivals = self.receiver.take(k)
        meas = plant.measure()
        xi = node.xi.copy()
        xhat = None if node.xhat is None else node.xhat.copy()
        u, outbox = node.step(k, arrivals, meas)
        use = node.last_use
        if send is not None:
            send(k, outbox)
        state = getattr(plant, "state", None)
        if state is not None:
            x = state()
            log.array("x", x.shape)[k] = x
        plant.actuate(u)
        log.array("meas", meas.shape)[k] = meas
        log.array("u", u.shape)[k] = u
        log.array("xi", xi.shape)[k] = xi
        if xhat is not None:
            log.array("xhat", xhat.shape)[k] = xhat
        if node.method == "exact":  # Xi_{i,r}(k) = Z_i(k, tau_bar_{i,r}) (docs/networks.md)
            Z = node.Z
            assert Z is not None  # computed by every exact step
            for r, oe in node.out_edges.items():
                log.array(f"pred_{r}", Z.shape[1:])[k] = Z[oe.tau_bar]
        for j, us in use.items():
            log.array(f"used_{j}", (), np.int64, fill=-1)[k] = -1 if us.stamp is None else us.stamp
            log.array(f"miss_{j}", (), np.int8, fill=0)[k] = us.missed
            log.array(f"fill_{j}", (), np.int8, fill=0)[k] = us.filled

    def measure_step_ns(self, repeats: int = 30) -> tuple[int, int]:
        """The 90th and 50th percentiles of the step time on a copy of this process (no
        publishing).

        The copy's receiver gets a message of the right shape on every in-edge each step,
        and the outbox is serialized as it would be sent. The copy steps a simulated plant,
        never the process's own (which may be a real actuator).
        """
        from predsync.live.inbox import Receiver
        from predsync.live.messages import to_window
        from predsync.live.spec import build_plant

        twin = copy.copy(self)
        twin.node = copy.deepcopy(self.node)
        twin.plant = build_plant(self.spec) if self.is_agent else None
        twin.receiver = Receiver(self.in_bounds) if self.is_agent else None
        twin.log = copy.deepcopy(self.log)
        q = np.asarray(self.spec["S"]).shape[0]

        def serialize(k, outbox):
            for r, msg in outbox.items():
                to_window(self.id, r, msg.stamp, msg.payload).serialize()

        times = []
        for k in range(min(repeats, self.K + 1)):
            if twin.receiver is not None:
                for j, tb in self.in_bounds.items():
                    rows = self.in_rows[j]
                    shape = (rows, q) if self.spec["method"] == "exact" else (q,)
                    twin.receiver.deliver(j, k - tb, np.zeros(shape), arrival=k)
            t = time.perf_counter_ns()
            twin.step(k, serialize)
            times.append(time.perf_counter_ns() - t)
        if not times:
            return 0, 0
        return int(np.percentile(times, 90)), int(np.percentile(times, 50))

    # -- the run -----------------------------------------------------------------------
    def run(self, t0_ns: int, commands: Commands | None = None) -> tuple[str, str]:
        """Step ``k = 0..K`` at ``t0 + k * period`` (exosystem's clock), streaming the log;
        ``("done", "")`` or ``("stopped", why)``."""
        from predsync.live.clock import StepClock

        clock = StepClock(t0_ns, self.period_ns, self.clock, self.estimator)
        log = self.log
        log.meta["t0_ns"] = int(t0_ns)
        emit(log.meta_line())
        lateness, compute = log.arrays["lateness_ns"], log.arrays["compute_ns"]
        sent = log.array("sent_ns", (), np.int64, fill=-1)
        due_wall = log.array("due_ns", (), np.int64, fill=-1)
        offset = log.array("clock_offset_ns", (), np.int64, fill=0)
        drift = log.array("clock_drift_ppb", (), np.int64, fill=0)
        transport = self.transport
        assert transport is not None  # joined
        self.sync_interval_ns = max(
            int(self.run_spec.get("sync_interval_s", SYNC_INTERVAL_S) * 1e9), self.sync_interval_ns
        )

        def send(k: int, outbox) -> None:
            sent[k] = time.time_ns()
            transport.send(k, outbox)

        why = ""
        for k in range(self.K + 1):
            if _State.stop:
                why = _State.stop
                break
            if commands is not None:
                got = commands.poll(0.0)
                if "STOP" in got or commands.eof:
                    why = "STOP" if "STOP" in got else "EOF"
                    break
            self._k = k
            due = clock.deadline(k)
            due_wall[k] = due + self.clock.base  # this host's wall clock
            if self.estimator is not None:
                offset[k] = self.estimator.offset_at(clock.local_deadline(k))
                drift[k] = int(round(self.estimator.b * 1e9))
            start = clock.wait_until(due, self._poll)
            if self.is_agent:
                self._deliver(transport.take(), k)
            self.step(k, send)
            compute[k] = time.monotonic_ns() - start
            lateness[k] = start - due
            log.steps_done = k + 1
            emit(log.stream(k))
            if self.crash_at is not None and k == int(self.crash_at):
                os.kill(os.getpid(), signal.SIGKILL)  # fault injection: a crashed node
        if log.steps_done < self.K + 1:
            return "stopped", why or "STOP"
        return "done", ""


def main(argv: list[str] | None = None) -> int:
    """``agent - [LABEL...]`` (spec on stdin) or ``agent SPEC.json``: one node of a live run."""
    argv = sys.argv[1:] if argv is None else argv
    die_with_parent()
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    proc = None
    commands = Commands(0)
    try:
        if argv and argv[0] != "-":
            spec = json.loads(Path(argv[0]).read_text())
        else:
            first = commands.next(60.0)
            if first is None or not first.startswith("SPEC "):
                return 0  # the launcher went away before it said anything
            spec = json.loads(first[len("SPEC ") :])
        run = spec["run"]
        set_priority(run.get("priority"))
        proc = NodeProcess(spec)
        _say("IMPORTED")
        if commands.next(float(run.get("start_timeout", 600.0))) != "JOIN":
            return 0  # the launcher went away (or aborted)
        proc.join()
        _say("READY")
        told = [not (proc.is_agent and run.get("align", False))]

        def busy(seconds: float) -> None:  # DDS work while waiting: the time transfer
            proc.wait_dds(seconds)
            est = proc.estimator
            if not told[0] and est is not None and est.aligned:
                _say(f"ALIGNED {est.offset_at(proc.clock.now())} {est.best_delay_ns()}")
                told[0] = True
                # from now on at the pace of the run: the exosystem answers every agent
                proc.sync_interval_ns = max(
                    proc.sync_interval_ns, int(run.get("sync_interval_s", SYNC_INTERVAL_S) * 1e9)
                )

        wait = float(run.get("start_timeout", 600.0))
        cmd = commands.next(wait)  # idle: the others measure their steps meanwhile
        while cmd == "MEASURE":
            p90, p50 = proc.measure_step_ns()
            _say(f"STEP {p90} {p50}")
            cmd = commands.next(wait)
        if cmd == "ALIGN":  # the time transfer, until the start
            cmd = commands.next(wait, busy)
        if cmd is None or not cmd.startswith("START "):
            return 0  # STOP, or the launcher went away
        value = int(cmd.split()[1])
        if proc.is_agent:
            t0 = value
        else:  # the exosystem picks t0 on its own clock, the agents' reference
            t0 = proc.clock.now() + value
            _say(f"T0 {t0}")
        _State.running = True  # from now on a signal only asks to stop after the step
        status, why = proc.run(t0, commands)
        _say("DONE" if status == "done" else f"STOPPED {why} {proc.log.steps_done - 1}")
        return 0
    except Stopped:
        return 0
    except PredsyncError as exc:
        _say("ERROR " + " ".join(str(exc).split()))
        return 2
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug: traceback on stderr (the node's .err log)
        traceback.print_exc()
        with_line = f"ERROR {type(exc).__name__}: {' '.join(str(exc).split())}"
        try:
            _say(with_line)
        except OSError:
            pass
        return 1
    finally:
        if proc is not None:
            proc.close()


if __name__ == "__main__":  # pragma: no cover
    code = main()
    # everything is said and the domain left: skip the interpreter's teardown, which takes
    # a second or two with Cyclone DDS loaded (the launcher waits for the exit)
    sys.stderr.flush()
    os._exit(code)
