"""A live run from scenario to result file (:func:`run_live`); a stopped one's (:func:`merge_dir`).

scenario -> design -> node specs -> processes on their hosts over DDS (launcher) -> logs ->
merged result + measured realization -> in-process replay (the proof) -> ``DIR/live.nc``.

Every way a run can end writes ``DIR/live.nc``
(docs/live.md#faults-every-ending-writes-the-result): completed
(``live_status = "completed"``); stopped by ``SIGINT``/``SIGTERM`` of the launcher
(``"interrupted"``, up to the last step every node completed); a node that failed
(``"node-failed"``: which, after which step, by which signal). The launcher writes
``DIR/logs/run.json`` (the options and, at the end, the outcome) and a copy of the scenario
before the processes start, so :func:`merge_dir` (``predsync live --merge DIR``) turns the
logs of any stopped run -- also one whose launcher was killed -- into the same file. The
folder is locked for the run (``DIR/.predsync-live.lock``, released on every exit path, by
the kernel if the launcher dies): a second run on it is refused.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core.errors import PredsyncError

if TYPE_CHECKING:
    from predsync.live.hosts import HostPlan
    from predsync.live.launcher import LiveOutcome
    from predsync.live.merge import LiveResult
    from predsync.live.transport import Domain
    from predsync.simulation.prepared import PreparedRun

__all__ = ["LiveSession", "run_live", "merge_dir", "OutLock", "STATUS_EXIT", "MISS_LIMIT"]

#: the exit status of each way a run ends (an interrupt: 128 + the signal)
STATUS_EXIT = {"completed": 0, "node-failed": 2}
#: a completed run whose deadline misses (beyond the emulated channel's) exceed this share
#: of the messages due says so and exits 3
MISS_LIMIT = 0.01
#: a node whose steps began this many periods late (and at least 50 ms) stalled
STALL_PERIODS = 5
#: stall lines in a summary (the worst first)
MAX_STALL_LINES = 5
LOCK_NAME = ".predsync-live.lock"


class OutLock:
    """``DIR`` held by one live run (``flock`` on ``DIR/.predsync-live.lock``).

    Raises :class:`PredsyncError` naming the other run's pid if it is held. The kernel
    releases the lock when the holder exits, however it exits.
    """

    def __init__(self, out: Path, what: str = "--out") -> None:
        out.mkdir(parents=True, exist_ok=True)
        path = out / LOCK_NAME
        self.fd: int | None = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = os.read(self.fd, 64).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            self.fd = None
            raise PredsyncError(
                f"{what} {out}: another live run (pid {other}) is using this folder; give "
                "another --out or wait until it ends"
            ) from None
        os.ftruncate(self.fd, 0)
        os.write(self.fd, f"{os.getpid()}\n".encode())

    def release(self) -> None:
        """Give the folder back (idempotent; every exit path calls it)."""
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


@dataclass(eq=False)
class LiveSession:
    """What a live run produced.

    Attributes
    ----------
    outcome : LiveOutcome or None
        How the processes ended (:mod:`predsync.live.launcher`; ``None`` for a merge of logs).
    live : LiveResult or None
        The merged logs, up to the last complete step (``None``: no step was completed).
    replayed : LiveResult or None
        The in-process replay of ``live``'s realization.
    replay_difference : float or None
        ``max |live - replay|`` over every logged trajectory.
    usage_mismatches : int or None
        Steps and edges where the replay used another message than the live run (0).
    files : list of Path
    domain : int
    processes : int
    status : str
        ``completed``, ``node-failed`` or ``interrupted``.
    out : Path
        The run's folder ``DIR``.
    options : dict
        ``DIR/logs/run.json``.
    real_misses : int
        Deadline misses the emulated channel does not explain (all of them without
        ``--emulate``).
    messages_due : int
        Messages due at a receiver within the run (the denominator of the 1 % rule).
    stalls : list of str
        One line per node that stalled (steps begun late by more than a period).
    run : PreparedRun or None
        The prepared run the specs, the merge and the replay were made from.
    """

    outcome: LiveOutcome | None
    live: LiveResult | None
    replayed: LiveResult | None
    replay_difference: float | None
    files: list[Path]
    domain: int
    processes: int
    usage_mismatches: int | None = None
    status: str = "completed"
    out: Path = Path(".")
    options: dict[str, Any] = field(default_factory=dict)
    real_misses: int = 0
    messages_due: int = 0
    stalls: list[str] = field(default_factory=list)
    run: PreparedRun | None = None

    @property
    def crashes(self) -> list[dict[str, Any]]:
        """The failed nodes (``run.json``'s outcome)."""
        return list(self.options.get("outcome", {}).get("crashes", []))

    @property
    def miss_rate(self) -> float:
        """Deadline misses beyond the emulated channel's, over the messages due."""
        return self.real_misses / max(self.messages_due, 1)

    @property
    def exit_status(self) -> int:
        """0 completed (misses within :data:`MISS_LIMIT`), 2 a node failed, 3 too many
        misses, 128 + signal for an interrupt (130 ``SIGINT``, 143 ``SIGTERM``)."""
        if self.status == "interrupted":
            import signal

            sig = self.options.get("outcome", {}).get("interrupt") or "SIGINT"
            return 128 + int(getattr(signal, sig, signal.SIGINT))
        code = STATUS_EXIT.get(self.status, 2)
        if code == 0 and self.miss_rate > MISS_LIMIT:
            return 3
        return code


def _dds_uri(dds_config: str | None) -> str | None:
    if dds_config is None:
        return None
    p = Path(dds_config)
    if not p.is_file():
        raise PredsyncError(f"--dds-config: {dds_config} is not a file")
    return p.resolve().as_uri()


def resolve_period(scenario, period_ns: int | None, time_scale: float | None) -> int:
    """The step period of a live run of ``scenario`` (ns).

    A scenario with ``dt`` runs at ``dt`` (real time); ``time_scale`` runs it that many times
    slower (``< 1``: faster), and a ``period_ns`` that is not ``dt`` is refused without it.
    """
    dt = scenario.dt
    if time_scale is not None:
        if not time_scale > 0 or time_scale != time_scale or time_scale == float("inf"):
            raise PredsyncError(f"--time-scale: expected a number > 0, got {time_scale}")
        if dt is None:
            raise PredsyncError(
                "--time-scale: the scenario gives no dt, so there is no real time to scale; "
                "--period alone sets the step"
            )
        scaled = int(round(time_scale * dt * 1e9))
        if period_ns is not None and abs(period_ns - scaled) > 1000:
            raise PredsyncError(
                f"--period {period_ns / 1e6:g}ms and --time-scale {time_scale:g}: the "
                f"scenario's dt = {dt * 1e3:g} ms scaled by {time_scale:g} is "
                f"{scaled / 1e6:g} ms; give one of the two"
            )
        return scaled
    if dt is None:
        return 20_000_000 if period_ns is None else int(period_ns)
    dt_ns = int(round(dt * 1e9))
    if period_ns is None:
        return dt_ns
    if abs(period_ns - dt_ns) > 1000:
        ratio = period_ns / dt_ns
        raise PredsyncError(
            f"--period {period_ns / 1e6:g}ms: the scenario's dt is {dt * 1e3:g} ms, and a live "
            f"run steps in real time (every delay in seconds and the time axis would be "
            f"{ratio:g}x off); give --period {dt * 1e3:g}ms, or --time-scale {ratio:g} to run "
            f"{'slower' if ratio > 1 else 'faster'} than real time on purpose"
        )
    return dt_ns


def _check_faults(crash: dict[int, int], clock_errors, N: int, K: int) -> None:
    for n, k in crash.items():
        if not 0 <= n <= N:
            raise PredsyncError(
                f"--kill-agent {n}:{k}: no node {n} in the scenario (nodes 0..{N}, 0 is the "
                "exosystem)"
            )
        if not 0 <= k < K:
            raise PredsyncError(
                f"--kill-agent {n}:{k}: step {k} is not within the run (steps 0..{K}; the "
                f"last one that can be interrupted is {K - 1})"
            )
    seen = set()
    for ce in clock_errors:
        if not 0 <= ce.node <= N:
            raise PredsyncError(
                f"--clock-error {ce.node}:...: no node {ce.node} in the scenario (nodes 0..{N})"
            )
        if ce.node in seen:
            raise PredsyncError(f"--clock-error: node {ce.node} is given twice")
        seen.add(ce.node)


def run_live(
    scenario,
    out: str | Path,
    *,
    method: str = "exact",
    controller: str | None = None,
    receive: str = "playout",
    period_ns: int | None = None,
    steps: int | None = None,
    domain: int | None = None,
    dds_config: str | None = None,
    plant: str | None = None,
    on_crash: str = "stop",
    crash: dict[int, int] | None = None,
    flush_every: int = 50,
    priority: int | None = None,
    hosts: HostPlan | str | Path | None = None,
    emulate: bool = False,
    time_scale: float | None = None,
    clock_errors=(),
    align: bool = True,
    discovery_timeout: float | None = None,
    announce=None,
) -> LiveSession:
    """Run ``scenario`` live, one process per node over Cyclone DDS, and write ``out/live.nc``.

    ``announce(text)`` is called with the domain, hosts and folder when the processes start.

    Raises
    ------
    PredsyncError
        One line: bad option, unusable DDS configuration or domain, a period shorter than
        the measured step time, a node that could not start. Nothing is left running.
    KeyboardInterrupt
        An interrupt before the first step (after it, the result is written and the
        session says ``interrupted``).
    """
    from predsync.core.vocabulary import RECEIVE, check_choice, check_controller, check_method
    from predsync.live.hosts import HostPlan, load_hosts, this_host
    from predsync.live.launcher import LiveConfig, LiveRun
    from predsync.live.node_specs import node_specs
    from predsync.live.transport import MAX_DOMAIN, check_config, claim_domain, pick_domain
    from predsync.simulation.prepared import prepare

    check_method(method)
    if method == "delay-free":
        raise PredsyncError("--method delay-free: has no channel (delay 0); a live run needs one")
    controller = check_controller(controller or scenario.protocol.controller)
    check_choice(receive, RECEIVE, "--receive")
    check_choice(on_crash, ("stop", "continue"), "--on-crash")
    from predsync.live.plant import plant_factory

    plant_factory(plant)  # a bad --plant is refused before any process starts
    if priority is not None and not 1 <= priority <= 99:
        raise PredsyncError(f"--priority: expected an integer in 1..99, got {priority}")
    K = scenario.steps if steps is None else int(steps)
    N = scenario.N
    period = resolve_period(scenario, period_ns, time_scale)
    crash = dict(crash or {})
    clock_errors = list(clock_errors)
    _check_faults(crash, clock_errors, N, K)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise PredsyncError(f"--out: expected a directory, but {out} is a file")
    if hosts is not None and dds_config is not None:
        raise PredsyncError(
            "--dds-config: not with --hosts (the launcher writes each host's configuration)"
        )
    plan: HostPlan
    if hosts is None:
        plan = this_host(N)
    elif isinstance(hosts, HostPlan):
        plan = hosts
    else:
        plan = load_hosts(hosts, N)
    from predsync.live.transport import MAX_PER_HOST, loopback_config

    if plan.max_per_host > MAX_PER_HOST:
        raise PredsyncError(
            f"agents: at most {MAX_PER_HOST} processes of a run fit on one host in one DDS "
            f"domain (Cyclone's participant indices), this run puts {plan.max_per_host} on "
            "one; give --hosts to spread them"
        )
    run = prepare(scenario, K, receive=receive)  # resolved once: specs, merge, replay
    run.design  # noqa: B018 - designed before any process starts
    processes = N + 1
    tau_bar_max = int(run.tau_bar.max()) if run.tau_bar.size else 0
    lease_s = max(10.0, 4 * (tau_bar_max + 2) * period / 1e9)
    lock = OutLock(out)
    dom: Domain | None = None
    try:
        if domain is None:
            dom = pick_domain()
        else:
            if not 0 <= domain <= MAX_DOMAIN:
                raise PredsyncError(
                    f"--domain: expected an integer in 0..{MAX_DOMAIN}, got {domain}"
                )
            dom = claim_domain(domain)
            if dom is None:
                raise PredsyncError(
                    f"--domain {domain}: in use on this host (another run or DDS participant); "
                    "leave --domain out to pick a free one"
                )
        uri = _dds_uri(dds_config)
        if hosts is None:
            check = uri or loopback_config(processes, lease_s)
            try:
                check_config(check, dom.id)
            except PredsyncError as exc:
                where = f"--dds-config {dds_config}" if dds_config else f"--domain {dom.id}"
                raise PredsyncError(f"{where}: {exc}") from None
        specs = node_specs(run, method, controller)
        if emulate:
            table = run.realization.message_delay
            for e, (j, i) in enumerate(run.realization.edges):
                specs[i].setdefault("drawn", {})[str(j)] = table[e].tolist()
        cfg = LiveConfig(
            method=method,
            controller=controller,
            receive=receive,
            period_ns=period,
            steps=K,
            log_dir=out / "logs",
            domain=dom.id,
            dds_uri=uri or "",
            plant=plant,
            on_crash=on_crash,
            flush_every=flush_every,
            crash=crash,
            priority=priority,
            hosts=plan,
            lease_s=lease_s,
            clock_errors={ce.node: (ce.offset_ns, ce.ppm) for ce in clock_errors},
            align=align,
            discovery_timeout=discovery_timeout,
        )
        options = _options(scenario, cfg, plan, emulate, time_scale, clock_errors, dds_config)
        _write_run_json(out, scenario, options)
        if announce is not None:
            announce(
                f"{scenario.name} live: domain {dom.id}, {plan.describe()}; writing {out} "
                f"(logs in {out / 'logs'})"
            )
        _warm_up()
        for old in (out / "live.nc", out / "live.csv"):  # a former run's: not this one's
            old.unlink(missing_ok=True)
        with LiveRun(specs, cfg) as launched:
            outcome = launched.run()
        with _deferred_signals() as late:  # the run is over: its result is written first
            options["outcome"] = _outcome_dict(outcome)
            _write_run_json(out, None, options)
            session = _finish(out, run, options, outcome, dom.id)
        if late:
            from predsync.core.errors import Terminated

            raise KeyboardInterrupt if late[0] == "SIGINT" else Terminated(late[0])
        return session
    finally:
        if dom is not None:
            dom.release()
        lock.release()


@contextlib.contextmanager
def _deferred_signals():
    """``SIGINT``, ``SIGTERM`` and ``SIGHUP`` noted (the list yielded) instead of acted on."""
    import signal
    import threading

    got: list[str] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        old[sig] = signal.signal(sig, lambda n, f: got.append(signal.Signals(n).name))
    try:
        yield got
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _warm_up() -> None:
    """Import the result file's libraries (xarray, and what it probes) on a thread while the
    nodes start: seconds on a busy machine that the launcher would otherwise spend after the
    run, when everyone waits for the result."""
    import threading

    def work() -> None:
        with contextlib.suppress(Exception):
            import xarray as xr

            xr.Dataset({"a": ("k", np.zeros(1))}).to_netcdf(engine="scipy")

    threading.Thread(target=work, name="predsync-warm-up", daemon=True).start()


def _options(scenario, cfg, plan, emulate, time_scale, clock_errors, dds_config) -> dict:
    from importlib.metadata import version

    dt = scenario.dt
    return {
        "scenario": scenario.name,
        "scenario_file": "scenario.toml",
        "method": cfg.method,
        "controller": cfg.controller,
        "receive": cfg.receive,
        "period_ns": cfg.period_ns,
        "steps": cfg.steps,
        "time_scale": time_scale
        if time_scale is not None
        else (None if dt is None else cfg.period_ns / 1e9 / dt),
        "emulate": bool(emulate),
        "clock_errors": {str(c.node): [c.offset_ns, c.ppm] for c in clock_errors},
        "plant": cfg.plant,
        "on_crash": cfg.on_crash,
        "priority": cfg.priority,
        "domain": cfg.domain,
        "hosts": plan.as_dict(),
        "network": plan.describe()
        if plan.source is not None
        else ("loopback 127.0.0.1" if dds_config is None else f"config {dds_config}"),
        "transport": f"Cyclone DDS (cyclonedds {version('cyclonedds')})",
        "processes": len(plan.placement),
        "kill": {str(n): k for n, k in cfg.crash.items()},
    }


def _outcome_dict(outcome: LiveOutcome) -> dict:
    return {
        "status": outcome.status,
        "t0_ns": str(outcome.t0_ns),
        "crashes": [c.as_dict() for c in outcome.crashes],
        "interrupt": outcome.interrupt,
        "discovery_s": outcome.discovery_s,
        "import_s": outcome.import_s,
        "align_s": outcome.align_s,
        "run_s": outcome.run_s,
        "step_ns": {str(n): v for n, v in outcome.step_ns.items()},
        "aligned": {str(n): list(v) for n, v in outcome.aligned.items()},
        "messages": {str(n): m for n, m in outcome.messages.items()},
    }


def _write_run_json(out: Path, scenario, options: dict) -> None:
    from predsync.core.fileio import write_atomic

    logs = out / "logs"
    if scenario is not None:
        from predsync.scenario.files import dump_scenario

        write_atomic(logs / "scenario.toml", dump_scenario(scenario))
    write_atomic(logs / "run.json", json.dumps(options, indent=1) + "\n")


def _last_step(logs, status: str, crashed: set[int], K: int) -> int:
    """The last step the result covers: every node that did not fail completed it."""
    from predsync.live.merge import last_complete_step

    alive = [n for n in logs if n not in crashed] or list(logs)
    k = last_complete_step(logs, alive)
    if 0 in crashed:  # without the exosystem's v no agent's e exists
        k = min(k, int(logs[0]["steps_done"]) - 1)
    return min(k, K)


def _finish(out: Path, run: PreparedRun, options: dict, outcome, domain: int) -> LiveSession:
    """Merge the logs in ``out/logs`` up to the last complete step, replay, write the files."""
    from predsync.live.merge import load_logs, merge
    from predsync.live.replay import max_difference, replay, usage_mismatches
    from predsync.simulation.prepared import prepare

    res = options.get("outcome", {})
    status = res.get("status", "interrupted")
    crashed = {int(c["node"]) for c in res.get("crashes", [])}
    scenario = run.scenario
    logs = load_logs(out / "logs", scenario.N)
    K = int(options["steps"])
    k_last = _last_step(logs, status, crashed, K)
    processes = int(options.get("processes", scenario.N + 1))
    if k_last < 0:
        return LiveSession(outcome, None, None, None, [], domain, processes, None, status, out,
                           options)  # fmt: skip
    part = run if k_last == run.steps else prepare(scenario, k_last, receive=run.receive,
                                                   design=run.design)  # fmt: skip
    attrs = _attrs(options, status, k_last)
    method, controller = options["method"], options["controller"]
    live = merge(logs, part, method, controller, attrs)
    played = None
    if options.get("plant") is not None:
        played = {i: (live.measurements[i], live.result.x[i - 1]) for i in live.measurements}
    replayed = replay(part, method, controller, live.message_delay, played)
    diff = max_difference(live.result, replayed.result)
    mismatches = usage_mismatches(live, replayed)
    live.attrs["replay_max_abs_difference"] = diff
    live.attrs["replay_usage_mismatches"] = mismatches
    due_mask, real_mask = miss_masks(live, part, bool(options.get("emulate")))
    real, due = int(real_mask.sum()), int(due_mask.sum())
    stalls = _stalls(live, int(options["period_ns"]))
    if options.get("emulate"):
        live.attrs["live_emulated"] = _emulated(live, part)
    live.attrs["live_deadline_misses_beyond_channel"] = int(real)
    live.attrs["live_messages_due"] = int(due)
    live.attrs["live_stalls"] = "; ".join(stalls) or "none"
    live.attrs["live_metrics_agents"] = " ".join(map(str, live.ran))
    files = [live.to_netcdf(out / "live.nc"), live.result.to_csv(out / "live.csv")]
    session = LiveSession(outcome, live, replayed, diff, files, domain, processes, mismatches,
                          status, out, options, real, due, stalls)  # fmt: skip
    session.run = part
    return session


def _attrs(options: dict, status: str, k_last: int) -> dict[str, Any]:
    res = options.get("outcome", {})
    ts = options.get("time_scale")
    return {
        "live_status": status,
        "live_last_step": int(k_last),
        "live_period_s": int(options["period_ns"]) / 1e9,
        "live_time_scale": float(ts) if ts is not None else 1.0,
        "live_receive": options["receive"],
        "live_domain": int(options["domain"]),
        "live_transport": options.get("transport", "Cyclone DDS"),
        "live_network": options.get("network", ""),
        "live_hosts": json.dumps(options.get("hosts", {}).get("nodes", {})),
        "live_processes": int(options.get("processes", 0)),
        "live_t0_ns": str(res.get("t0_ns", "")),
        "live_discovery_s": float(res.get("discovery_s", float("nan"))),
        "live_crashes": "; ".join(c["text"] for c in res.get("crashes", [])) or "none",
        "live_interrupt": res.get("interrupt") or "none",
        "live_emulate": "the scenario's channels (seed drawn as predsync run)"
        if options.get("emulate")
        else "off",
        "live_clock_errors": "; ".join(
            f"node {n}: {v[0] / 1e9:+g} s, {v[1]:+g} ppm"
            for n, v in options.get("clock_errors", {}).items()
        )
        or "none",
        "live_scheduling": "normal"
        if options.get("priority") is None
        else f"SCHED_FIFO {options['priority']}",
    }


def miss_masks(live, run: PreparedRun, emulate: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(due, missed)``, ``(E, K+1)`` bool: where a message was due at its receiver's step
    and the channel (emulated or ideal) would have delivered it in time, and where, of
    those, it had not arrived -- the deadline misses the channel does not explain.

    At step ``k`` of receiver ``i`` the message stamped ``k - tau_bar`` is due (steps the
    receiver ran); the channel explains its absence when it drew a delay beyond ``tau_bar``
    or a loss.
    """
    drawn = run.realization.message_delay if emulate else None
    K = run.steps
    due = np.zeros(live.deadline_miss.shape, dtype=bool)
    for e, (_, i) in enumerate(live.edges):
        tb = int(run.tau_bar[e])
        d = min(live.steps_done.get(i, 0), K + 1)
        if d <= tb:
            continue
        k = np.arange(tb, d)
        ok = np.ones(k.size, dtype=bool)
        if drawn is not None:
            s = drawn[e, k - tb]
            ok = (s >= 0) & (s <= tb)
        due[e, k] = ok
    return due, due & (live.deadline_miss > 0)


def _emulated(live, run: PreparedRun) -> str:
    """How the emulated channel was realized: the messages at their drawn delay (the real
    network on time), later (the real network late) and dropped as drawn."""
    drawn = run.realization.message_delay
    K = run.steps
    s = np.arange(K + 1)[None, :]
    due = (drawn >= 0) & (s + drawn <= K)
    net = live.network_delay
    on_time = due & np.isfinite(net) & (np.nan_to_num(net, nan=np.inf) <= drawn)
    exact = int((on_time & (live.message_delay == drawn)).sum())
    late = int((due & (live.message_delay > drawn)).sum())
    dropped = int(((drawn < 0) & (live.message_delay < 0)).sum())
    return (
        f"{exact} of {int(on_time.sum())} messages the real network delivered in time arrived "
        f"at their drawn step, {late} later (the real network was late), {dropped} dropped as "
        "drawn"
    )


def _stalls(live, period_ns: int) -> list[str]:
    """Per node that stalled, one line: ``agent 2 stalled: steps 75..125 began up to 1.02 s
    late`` (the worst stall; how many there were); at most :data:`MAX_STALL_LINES`."""
    late = live.step_lateness
    limit = max(STALL_PERIODS * period_ns / 1e9, 0.05)
    found = []
    for n in range(late.shape[0]):
        bad = np.nonzero(late[n] >= limit)[0]
        if bad.size == 0:
            continue
        runs = np.split(bad, np.nonzero(np.diff(bad) > 1)[0] + 1)
        worst = max(runs, key=lambda r: float(np.nanmax(late[n, r])))
        who = "the exosystem" if n == 0 else f"agent {n}"
        span = f"step {worst[0]}" if worst.size == 1 else f"steps {worst[0]}..{worst[-1]}"
        top = float(np.nanmax(late[n, worst]))
        more = f" (the worst of {len(runs)} stalls)" if len(runs) > 1 else ""
        found.append((top, f"{who} stalled: {span} began up to {top:.3g} s late{more}"))
    found.sort(key=lambda t: -t[0])
    out = [text for _, text in found[:MAX_STALL_LINES]]
    if len(found) > MAX_STALL_LINES:
        out.append(f"... and {len(found) - MAX_STALL_LINES} more nodes stalled")
    return out


def merge_dir(out: str | Path) -> LiveSession:
    """``predsync live --merge DIR``: the result file of the run whose logs are in ``DIR/logs``.

    For a run that ended in any way, also one whose launcher was killed (its status is then
    ``interrupted``, from the logs alone). Writes ``DIR/live.nc`` and ``DIR/live.csv``.
    """
    from predsync.scenario.files import load_scenario
    from predsync.simulation.prepared import prepare

    out = Path(out)
    spec = out / "logs" / "run.json"
    if not spec.is_file():
        raise PredsyncError(
            f"--merge {out}: no {spec} (not the folder of a live run, or it never started)"
        )
    try:
        options = json.loads(spec.read_text())
    except (OSError, ValueError) as exc:
        raise PredsyncError(f"--merge: {spec} is not readable ({exc})") from None
    need = ("steps", "receive", "domain", "method", "controller", "period_ns")
    if not isinstance(options, dict) or any(k not in options for k in need):
        raise PredsyncError(
            f"--merge: {spec}: expected the launcher's table with {', '.join(need)} (the "
            "file of a live run's logs), got something else"
        )
    lock = OutLock(out, "--merge")
    try:
        sc = load_scenario(out / "logs" / options.get("scenario_file", "scenario.toml"))
        run = prepare(sc, int(options["steps"]), receive=options["receive"])
        if "outcome" not in options:  # the launcher died before it could say
            options["outcome"] = {"status": "interrupted", "interrupt": "the launcher was lost"}
        return _finish(out, run, options, None, int(options["domain"]))
    finally:
        lock.release()
