"""One process of a live run: a node, its plant, its receiver and its DDS transport.

Started by the launcher (:mod:`predsync.live.launcher`) as ``agent_command(spec)``, it

1. asks the kernel to send it ``SIGTERM`` when the launcher dies (``PR_SET_PDEATHSIG``);
2. builds the unchanged node class from its spec (:mod:`predsync.live.spec`), its plant,
   its receiver (:mod:`predsync.live.inbox`), and joins the run's DDS domain;
3. waits until every edge of its own is matched, measures its step time on a copy of
   itself, and says ``READY <ns>`` on stdout;
4. waits for ``START <t0>`` on stdin and steps at ``t0 + k * period`` for ``k = 0..K``
   (:mod:`predsync.live.clock`), receiving while it waits for each deadline;
5. writes its log (:mod:`predsync.live.log`) every ``flush_every`` steps and at the end,
   says ``DONE`` and leaves the domain.

``SIGTERM`` or ``SIGINT`` stops it after the current step, with its log written.
Errors go to stdout as one ``ERROR <line>`` (exit code 2) and tracebacks to stderr.

One step ``k`` of an agent (strictly causal, as in the reference engine)::

    arrivals = receiver.take()                     # the stamped messages that arrived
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
    from predsync.live.inbox import Receiver
    from predsync.live.plant import Plant
    from predsync.live.transport import Transport

__all__ = ["NodeProcess", "main"]

#: prctl(2) option: signal to receive when the parent dies
PR_SET_PDEATHSIG = 1


class Stopped(Exception):
    """SIGTERM or SIGINT before the run started."""


class _State:
    stop = False
    running = False


def _on_signal(signum, frame) -> None:
    _State.stop = True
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


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


class NodeProcess:
    """The node, plant, receiver, transport and log of one process (no DDS until :meth:`join`).

    Parameters
    ----------
    spec : dict
        ``{"run": {...}, "node": {...}}`` as the launcher writes it.
    """

    def __init__(self, spec: dict) -> None:
        from predsync.live.inbox import Receiver
        from predsync.live.log import NodeLog
        from predsync.live.plant import plant_factory
        from predsync.live.spec import build_node, build_plant, in_bounds

        run, node = spec["run"], spec["node"]
        self.run_spec, self.spec = run, node
        self.id = int(node["id"])
        self.K = int(run["steps"])
        self.period_ns = int(run["period_ns"])
        self.flush_every = int(run.get("flush_every", 50))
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
            self.receiver = Receiver(edges)
            self.in_bounds = {j: b for j, (b, _) in edges.items()}
            self.in_rows = {j: r for j, (_, r) in edges.items()}
            self.plant = build_plant(node, plant_factory(run.get("plant")))
        self.log = NodeLog(Path(run["log_dir"]) / f"node_{self.id}.npz", self.id, self.K)
        self.log.meta["period_ns"] = self.period_ns
        self.transport: Transport | None = None
        self._k = 0

    # -- DDS -------------------------------------------------------------------------
    def join(self) -> None:
        """Join the run's domain and wait until every edge is matched."""
        from predsync.live.transport import Transport

        run = self.run_spec
        self.transport = transport = Transport(
            int(run["domain"]), self.id, self.out_bounds, self.in_bounds
        )
        transport.wait_matched(float(run.get("discovery_timeout", 60.0)))

    def close(self) -> None:
        """Leave the domain."""
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # -- one step ----------------------------------------------------------------------
    def _deliver(self, received, k: int) -> None:
        assert self.receiver is not None  # agents only
        for r in received:
            self.receiver.deliver(r.source, r.stamp, r.payload, arrival=k)
            self.log.received(r.source, r.stamp, k, r.recv_ns, r.src_ns)

    def _poll(self, timeout_ns: int) -> None:
        assert self.transport is not None  # joined
        self._deliver(self.transport.poll(timeout_ns), self._k)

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
        arrivals = self.receiver.take()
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

    def measure_step_ns(self, repeats: int = 30) -> int:
        """The 90th percentile of the step time on a copy of this process (no publishing).

        The copy's receiver gets a message of the right shape on every in-edge each step,
        and the outbox is serialized as it would be sent. The copy steps a simulated plant,
        never the process's own (which may be a real actuator).
        """
        from predsync.live.messages import to_window
        from predsync.live.spec import build_plant

        twin = copy.copy(self)
        twin.node = copy.deepcopy(self.node)
        twin.plant = build_plant(self.spec) if self.is_agent else None
        twin.receiver = copy.deepcopy(self.receiver)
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
                    twin.receiver.deliver(j, k - tb, np.zeros(shape))
            t = time.perf_counter_ns()
            twin.step(k, serialize)
            times.append(time.perf_counter_ns() - t)
        return int(np.percentile(times, 90)) if times else 0

    # -- the run -----------------------------------------------------------------------
    def run(self, t0_ns: int) -> str:
        """Step ``k = 0..K`` at ``t0 + k * period``; return ``done`` or ``stopped``."""
        from predsync.live.clock import StepClock

        clock = StepClock(t0_ns, self.period_ns)
        self.log.meta["t0_ns"] = int(t0_ns)
        poll = self._poll if self.is_agent else None
        log = self.log
        lateness, compute = log.arrays["lateness_ns"], log.arrays["compute_ns"]
        sent = log.array("sent_ns", (), np.int64, fill=-1)
        transport = self.transport
        assert transport is not None  # joined

        def send(k: int, outbox) -> None:
            sent[k] = time.time_ns()
            transport.send(k, outbox)

        log.flush()  # the file exists from the start, even if the process dies at step 0
        if self.is_agent:
            log.open_journal()
        for k in range(self.K + 1):
            if _State.stop:
                break
            self._k = k
            due = clock.deadline(k)
            start = clock.wait_until(due, poll)
            if self.is_agent:
                self._deliver(transport.take(), k)
                log.commit()
            self.step(k, send)
            compute[k] = time.monotonic_ns() - start
            lateness[k] = start - due
            log.steps_done = k + 1
            if self.crash_at is not None and k == int(self.crash_at):
                os.kill(os.getpid(), signal.SIGKILL)  # fault injection: a crashed agent
            if (k + 1) % self.flush_every == 0 and k < self.K:
                log.flush()
        status = "stopped" if log.steps_done < self.K + 1 else "done"
        log.close()
        log.flush(status)
        return status


def _read_command(timeout_s: float) -> str:
    """One line from the launcher (stdin), waiting at most ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while True:
        left = end - time.monotonic()
        if left <= 0:
            raise PredsyncError(f"no start signal from the launcher within {timeout_s:g} s")
        ready, _, _ = select.select([sys.stdin], [], [], min(left, 0.2))
        if ready:
            return sys.stdin.readline().strip()


def main(argv: list[str] | None = None) -> int:
    """``agent SPEC.json``: run one node of a live run (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else argv
    die_with_parent()
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    proc = None
    finished = True
    try:
        spec = json.loads(Path(argv[0]).read_text())
        set_priority(spec["run"].get("priority"))
        proc = NodeProcess(spec)
        proc.join()
        step_ns = proc.measure_step_ns()
        _say(f"READY {step_ns}")
        cmd = _read_command(float(spec["run"].get("start_timeout", 600.0)))
        if not cmd.startswith("START "):
            return 0  # ABORT, or the launcher went away
        _State.running = True  # from now on a signal only asks to stop after the step
        finished = False
        status = proc.run(int(cmd.split()[1]))
        finished = True
        _say(status.upper())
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
        _say(f"ERROR {type(exc).__name__}: {' '.join(str(exc).split())}")
        return 1
    finally:
        if proc is not None:
            if not finished:  # an exception during the run: keep what was logged
                try:
                    proc.log.flush("error")
                except Exception:
                    pass
            proc.close()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
