"""One live run from scenario to result file: :func:`run_live`.

scenario -> design -> node specs -> processes over DDS (launcher) -> logs -> merged
result + measured realization -> in-process replay (the proof) -> ``DIR/live.nc``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from predsync.core.errors import PredsyncError

if TYPE_CHECKING:
    from predsync.live.launcher import LiveOutcome
    from predsync.live.merge import LiveResult
    from predsync.live.transport import Domain

__all__ = ["LiveSession", "run_live"]


@dataclass(eq=False)
class LiveSession:
    """What a live run produced.

    Attributes
    ----------
    outcome : LiveOutcome
        How the processes ended (:mod:`predsync.live.launcher`).
    live : LiveResult or None
        The merged logs (``None`` when a crash stopped the run).
    replayed : LiveResult or None
        The in-process replay of ``live``'s realization.
    replay_difference : float or None
        ``max |live - replay|`` over every logged trajectory.
    usage_mismatches : int or None
        Steps and edges where the replay used another message than the live run (0).
    files : list of Path
    domain : int
    """

    outcome: LiveOutcome
    live: LiveResult | None
    replayed: LiveResult | None
    replay_difference: float | None
    files: list[Path]
    domain: int
    processes: int
    usage_mismatches: int | None = None


def _dds_uri(dds_config: str | None, processes: int) -> str:
    from predsync.live.transport import loopback_config

    if dds_config is None:
        return loopback_config(processes)
    p = Path(dds_config)
    if not p.is_file():
        raise PredsyncError(f"--dds-config: {dds_config} is not a file")
    return p.resolve().as_uri()


def run_live(
    scenario,
    out: str | Path,
    *,
    method: str = "exact",
    controller: str | None = None,
    receive: str = "playout",
    period_ns: int = 20_000_000,
    steps: int | None = None,
    domain: int | None = None,
    dds_config: str | None = None,
    plant: str | None = None,
    on_crash: str = "stop",
    crash: dict[int, int] | None = None,
    flush_every: int = 50,
    priority: int | None = None,
) -> LiveSession:
    """Run ``scenario`` live, one process per node over Cyclone DDS, and write ``out/live.nc``.

    Raises
    ------
    PredsyncError
        One line: bad option, unusable DDS configuration or domain, a period shorter than
        the measured step time, a node that could not start. Nothing is left running.
    """
    from predsync.core.vocabulary import RECEIVE, check_choice, check_controller, check_method
    from predsync.live.launcher import LiveConfig, LiveRun
    from predsync.live.merge import merge_logs
    from predsync.live.node_specs import node_specs
    from predsync.live.replay import max_difference, replay, usage_mismatches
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
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise PredsyncError(f"--out: expected a directory, but {out} is a file")
    run = prepare(scenario, K, receive=receive)  # resolved once: specs, merge, replay
    run.design  # noqa: B018 - designed before any process starts
    processes = scenario.N + 1
    dom: Domain | None
    if domain is None:
        dom = pick_domain()
    else:
        if not 0 <= domain <= MAX_DOMAIN:
            raise PredsyncError(f"--domain: expected an integer in 0..{MAX_DOMAIN}, got {domain}")
        dom = claim_domain(domain)
        if dom is None:
            raise PredsyncError(
                f"--domain {domain}: in use on this host (another run or DDS participant); "
                "leave --domain out to pick a free one"
            )
    try:
        uri = _dds_uri(dds_config, processes)
        try:
            check_config(uri, dom.id)
        except PredsyncError as exc:
            where = f"--dds-config {dds_config}" if dds_config else f"--domain {dom.id}"
            raise PredsyncError(f"{where}: {exc}") from None
        specs = node_specs(run, method, controller)
        cfg = LiveConfig(
            method=method,
            controller=controller,
            receive=receive,
            period_ns=int(period_ns),
            steps=K,
            log_dir=out / "logs",
            domain=dom.id,
            dds_uri=uri,
            plant=plant,
            on_crash=on_crash,
            flush_every=flush_every,
            crash=dict(crash or {}),
            priority=priority,
        )
        with LiveRun(specs, cfg) as launched:
            outcome = launched.run()
    finally:
        dom.release()
    if outcome.status == "interrupted":
        raise KeyboardInterrupt
    if outcome.status == "crashed" and on_crash == "stop":
        return LiveSession(outcome, None, None, None, [], dom.id, processes, None)
    from importlib.metadata import version

    attrs = {
        "live_period_s": period_ns / 1e9,
        "live_receive": receive,
        "live_domain": int(dom.id),
        "live_transport": f"Cyclone DDS (cyclonedds {version('cyclonedds')})",
        "live_network": "loopback 127.0.0.1" if dds_config is None else f"config {dds_config}",
        "live_processes": int(processes),
        "live_t0_ns": str(outcome.t0_ns),
        "live_discovery_s": float(outcome.discovery_s),
        "live_crashes": "; ".join(c.describe() for c in outcome.crashes) or "none",
        "live_scheduling": "normal" if priority is None else f"SCHED_FIFO {priority}",
    }
    live = merge_logs(cfg.log_dir, run, method, controller, attrs)
    # a user's plant (maybe real hardware) is never driven by the replay: its recorded
    # measurements are played back; the default plant is simulated anew
    played = None
    if plant is not None:
        played = {i: (live.measurements[i], live.result.x[i - 1]) for i in live.measurements}
    replayed = replay(run, method, controller, live.message_delay, played)
    diff = max_difference(live.result, replayed.result)
    mismatches = usage_mismatches(live, replayed)
    live.attrs["replay_max_abs_difference"] = diff
    live.attrs["replay_usage_mismatches"] = mismatches
    out.mkdir(parents=True, exist_ok=True)
    files = [live.to_netcdf(out / "live.nc"), live.result.to_csv(out / "live.csv")]
    return LiveSession(outcome, live, replayed, diff, files, dom.id, processes, mismatches)
