"""Running a study on Dask: one task per case, each finished case written the moment it ends.

:func:`run_study` composes the other modules::

    cases (iter_cases) -> resume scan (store.load_part) -> memory check (memory)
      -> engine choice -> Dask tasks (task.run_case) -> parts (store.write_part)
      -> table (store.consolidate) -> headline (summary) -> figure and page (page)

What it promises:

* **Nothing lost, nothing doubled.** A case's part is written atomically when its task
  ends, so an interrupt or a crash costs only the cases in flight; ``resume`` skips every
  case whose part is valid and re-runs (and names) every part that is not.
* **Bounded.** At most a few tasks per worker thread are in flight, so a study of
  100,000 cases never holds 100,000 futures (or payloads) at once.
* **A clean stop.** Ctrl-C (``SIGINT``) or ``SIGTERM`` cancels the tasks, closes the
  embedded cluster and raises :class:`StudyInterrupted` (the CLI prints one line and
  exits with ``128 + signal``). The embedded cluster's workers ignore ``SIGINT``, so that
  a Ctrl-C at the terminal, which the kernel sends to the whole process group, is handled
  by this process alone and no worker prints a traceback.
* **Private scratch space.** The embedded cluster keeps its files in a fresh temporary
  folder removed at the end; a ``dask-scratch-space`` folder left by another user does
  not matter.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from predsync.core.errors import StudyError, Terminated
from predsync.core.fileio import check_output_dir, write_atomic
from predsync.core.limits import format_bytes
from predsync.core.progress import Progress
from predsync.core.signals import TERMINATING, signals_raise

from .cases import Case, build_case_scenario, expand_cases
from .memory import check_resources
from .page import write_index, write_summary_figure
from .spec import Study
from .store import OutDir, check_rows, consolidate, has_parts, load_part, study_record, write_part
from .summary import summarize
from .task import CaseTask, run_case

__all__ = [
    "StudyResult",
    "StudyInterrupted",
    "case_tasks",
    "resolve_engine",
    "run_study",
    "CONNECT_TIMEOUT_S",
]

#: how long to try to reach a scheduler given by address
CONNECT_TIMEOUT_S = 20.0
_FORCED = "the batched engine's estimate for the largest case does not fit a worker"
#: tasks in flight: at least this many, or this many per worker thread
_MIN_IN_FLIGHT = 16
_IN_FLIGHT_PER_THREAD = 4
#: at most this many part files with problems are named one by one on resume
_MAX_NAMED_PARTS = 20
_ADDRESS = re.compile(
    r"^(?:(?:tcp|tls|ws|wss|ucx)://)?(?:[A-Za-z0-9._-]+|\[[0-9A-Fa-f:.]+\]):(\d+)$"
)


class StudyInterrupted(KeyboardInterrupt):
    """A study run stopped by Ctrl-C or ``SIGTERM``; the finished cases are on disk.

    Attributes
    ----------
    done, total : int
        Cases finished (including those found done by ``resume``) and cases of the run.
    signum : int
        ``signal.SIGINT``, ``signal.SIGTERM`` or ``signal.SIGHUP``.
    """

    def __init__(self, done: int, total: int, signum: int = signal.SIGINT) -> None:
        super().__init__(done, total, signum)
        self.done, self.total, self.signum = done, total, signum

    def __str__(self) -> str:
        return f"interrupted; {self.done} of {self.total} cases done, rerun with --resume"


@dataclass
class StudyResult:
    """What :func:`run_study` did.

    Attributes
    ----------
    table : pandas.DataFrame
        The consolidated results table.
    summary : dict
        :func:`summarize` output (plus ``engine``, ``executed``, ``skipped``, ``failed``,
        ``wall_s``, ``timings``).
    executed, skipped : int
        Cases run now / found done in ``out_dir/parts`` (``resume``).
    failed : list of (case_id, str)
        Cases whose task raised (after Dask's retries) or returned rows that are not a
        finished case; rerun with ``resume``.
    engine : str
    wall_s : float
    """

    table: Any
    summary: dict
    executed: int
    skipped: int
    failed: list[tuple[str, str]]
    engine: str
    wall_s: float


def _task(study: Study, case: Case, engine: str) -> CaseTask:
    return CaseTask(
        case_id=case.case_id,
        index=case.index,
        params=case.params,
        methods=study.methods,
        controllers=study.controllers,
        engine=engine,
        base=study.base_scenario,
        generator=study.generator,
        steps=study.steps,
        redesign_gains=study.redesign_gains,
    )


def case_tasks(study: Study, cases: Sequence[Case], engine: str) -> list[CaseTask]:
    """The Dask payloads of ``cases``."""
    return [_task(study, c, engine) for c in cases]


def resolve_engine(study: Study, first: CaseTask | None) -> tuple[str, str]:
    """The engine to use and why: ``"auto"`` takes batched when it exists and agrees.

    The check runs the first case's scenario with both engines (exact method)
    and compares the regulated outputs to ``1e-9`` (relative).
    """
    if study.engine != "auto":
        return study.engine, "as the study asks"
    try:
        import predsync.simulation.engines.batched  # noqa: F401
    except ImportError:
        return "reference", "batched engine not available"
    if first is None:
        return "reference", "no case"
    from predsync.simulation.prepared import prepare
    from predsync.simulation.simulate import simulate

    try:
        sc = build_case_scenario(
            first.params, first.base, first.generator, first.steps, first.redesign_gains
        )
        run = prepare(sc)
        c = study.controllers[0]
        a, b = (
            simulate(run, method="exact", controller=c, engine=eng, record_predictions=False)
            for eng in ("reference", "batched")
        )
        dev = float(np.max(np.abs(np.asarray(a.e) - np.asarray(b.e))))
        scale = 1.0 + float(np.max(np.abs(np.asarray(a.e))))
    except Exception as exc:  # noqa: BLE001 - any failure means: do not trust it
        msg = " ".join(str(exc).split())
        return "reference", f"batched engine check failed ({type(exc).__name__}: {msg})"
    if not math.isfinite(dev) or not dev <= 1e-9 * scale:
        return "reference", f"batched engine deviates from reference by {dev:.1e} on case 0"
    return "batched", f"agrees with reference on case 0 (max |e| deviation {dev:.1e})"


def _has_dashboard() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


@contextlib.contextmanager
def _signals_ignored() -> Iterator[None]:
    """Ignore Ctrl-C and ``SIGTERM`` while shutting down (a second Ctrl-C cannot cut it short)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, *TERMINATING)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Silence distributed's loggers (the shutdown after an interrupt logs closed comms)."""
    logger = logging.getLogger("distributed")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(level)


def _local_cluster(stack: contextlib.ExitStack, n: int):
    """An embedded ``LocalCluster`` of ``n`` one-thread worker processes, private scratch space.

    Its workers ignore ``SIGINT``: they start while this process ignores it (a worker
    process inherits that, and Python then installs no ``KeyboardInterrupt`` handler), and
    the preload :mod:`predsync.studies.worker_setup` keeps it so in a worker that the
    nanny restarts later. A Ctrl-C during the few seconds of start-up is therefore not
    seen; after that it reaches only this process.
    """
    import dask
    from distributed import Client, LocalCluster

    scratch = tempfile.mkdtemp(prefix="predsync-dask-")
    stack.callback(shutil.rmtree, scratch, ignore_errors=True)
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        with dask.config.set({"temporary-directory": scratch}):
            try:
                cluster = stack.enter_context(
                    LocalCluster(
                        n_workers=n,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=":0",
                        local_directory=scratch,
                        silence_logs=logging.CRITICAL,
                        preload=["predsync.studies.worker_setup"],
                    )
                )
            except Exception as exc:  # noqa: BLE001 - the cluster's failure, said in one line
                raise StudyError(
                    f"cannot start the local Dask cluster ({_one_line(exc)})"
                ) from None
            client = stack.enter_context(Client(cluster))
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    return client


def _connect(stack: contextlib.ExitStack, address: str):
    from distributed import Client

    try:
        return stack.enter_context(Client(address, timeout=f"{CONNECT_TIMEOUT_S}s"))
    except (OSError, TimeoutError, ValueError) as exc:
        raise StudyError(f"--scheduler: cannot connect to {address} ({_one_line(exc)})") from None


def _worker_memory(client) -> float | None:
    """The smallest ``memory_limit`` of the cluster's workers (``None``: none known)."""
    try:
        workers = client.scheduler_info(n_workers=-1)["workers"].values()
    except Exception:  # noqa: BLE001 - no information, no limit
        return None
    limits = [w.get("memory_limit") or 0 for w in workers]
    limits = [m for m in limits if m > 0]
    return float(min(limits)) if limits else None


def _local_worker_memory(n: int) -> float:
    from distributed.system import MEMORY_LIMIT

    return float(MEMORY_LIMIT) / n


def run_study(
    study: Study,
    out_dir: str | os.PathLike,
    scheduler=None,
    workers: int | None = None,
    resume: bool = False,
    limit: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    on_case_done: Callable[[int, Any], None] | None = None,
    case_fn: Callable[[CaseTask], list[dict]] | None = None,
) -> StudyResult:
    """Run a study on Dask and write its results to ``out_dir``.

    Parameters
    ----------
    study : Study
    out_dir : path
        Receives ``parts/`` (one JSON file per finished case), ``results.parquet``,
        ``results.csv``, ``summary.png``, ``index.html`` and ``study.json``; created with
        its missing parents.
    scheduler : str or distributed.Client, optional
        Address of an existing scheduler (``tcp://host:8786``) or a connected client.
        Default: an embedded ``LocalCluster`` with ``workers`` worker processes
        (one thread each) and a private scratch folder, closed on return.
    workers : int, optional
        Size of the local cluster (default: number of cores).
    resume : bool
        Skip the cases whose part files are valid; re-run the others (each invalid part
        is named with the reason through ``log``). Without it, ``out_dir`` must not hold
        parts of an earlier sweep.
    limit : int, optional
        Only the first ``limit`` cases.
    progress : bool
        Progress on stderr (a tqdm bar on a terminal, a line every 30 s otherwise) and
        messages through ``log``.
    log : callable, optional
        Receives progress messages (the dashboard address, the engine, invalid parts);
        default ``print`` to stderr when ``progress``.
    on_case_done : callable, optional
        ``on_case_done(n_done, client)`` after each case is written (tests use it).
    case_fn : callable, optional
        Replaces :func:`run_case` (tests and benchmarks).

    Raises
    ------
    StudyError
        One line, before any case runs: ``out_dir`` holds an earlier sweep and ``resume``
        is false; ``out_dir`` cannot be created or written; ``scheduler`` is not an
        address or cannot be reached; the largest case does not fit in a worker's memory.
    StudyInterrupted
        On Ctrl-C or ``SIGTERM``, after the cluster is closed (a ``KeyboardInterrupt``).
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    if isinstance(scheduler, str) and not _ADDRESS.match(scheduler.strip()):
        raise StudyError(
            f"--scheduler: expected an address such as tcp://host:8786, got {scheduler!r}"
        )
    if scheduler is not None and workers is not None:
        raise StudyError("--workers: only for the local cluster, not with --scheduler")
    check_output_dir("--out", out)  # a file, a device, not writable: one line, before anything
    if not resume and out.is_dir() and has_parts(out):
        raise StudyError(
            f"--out: {out} already holds results of a sweep; pass --resume to continue it "
            "or choose another directory"
        )
    if log is None:

        def log(msg: str) -> None:
            if progress:
                print(msg, file=sys.stderr)

    cases = expand_cases(study, limit)
    run = _Run(study, out, cases, log)
    with signals_raise(keep_installed=True):  # the CLI's handler, if any, is kept
        try:
            return run.execute(scheduler, workers, resume, progress, on_case_done, case_fn, t_start)
        except KeyboardInterrupt as exc:
            signum = signal.SIGINT
            if isinstance(exc, Terminated):
                signum = getattr(signal, str(exc.args[0]) if exc.args else "", signal.SIGTERM)
            raise StudyInterrupted(run.skipped + run.executed, len(cases), signum) from None


class _Run:
    """The state of one :func:`run_study` call (counts survive an interrupt)."""

    def __init__(self, study: Study, out: Path, cases: list[Case], log) -> None:
        self.study, self.out, self.cases, self.log = study, out, cases, log
        self.outdir = OutDir(out)
        self.skipped = 0
        self.executed = 0
        self.failed: list[tuple[str, str]] = []
        self.wrote = False

    def scan(self, resume: bool) -> list[Case]:
        """The cases to run: all, or (``resume``) those without a valid part."""
        if not resume:
            return list(self.cases)
        todo, bad = [], 0
        for c in self.cases:
            rows, reason = load_part(self.out, c, self.study)
            if rows is not None:
                self.skipped += 1
                continue
            todo.append(c)
            if reason is not None:
                bad += 1
                if bad <= _MAX_NAMED_PARTS:
                    self.log(
                        f"predsync sweep: {self.out / 'parts' / f'{c.case_id}.json'}: {reason}; "
                        f"case {c.index} runs again"
                    )
        if bad > _MAX_NAMED_PARTS:
            self.log(
                f"predsync sweep: {bad - _MAX_NAMED_PARTS} more invalid parts; their "
                "cases run again"
            )
        return todo

    def execute(self, scheduler, workers, resume, progress, on_case_done, case_fn, t_start):
        study, out = self.study, self.out
        todo = self.scan(resume)
        n_local = workers or os.cpu_count() or 1
        forced = None
        if todo and scheduler is None:
            mem = _local_worker_memory(n_local)
            forced = check_resources(
                study, 0.9 * mem, f"a worker of the local cluster has {format_bytes(mem)}"
            )
        self.outdir.create()
        fn = case_fn or run_case
        if case_fn is not None:
            engine = study.engine if study.engine != "auto" else "reference"
            why = "custom case function"
        elif not todo:
            engine, why = "none", "no case to run"
        elif forced is not None:
            engine, why = forced, _FORCED
        else:
            engine, why = resolve_engine(study, _task(study, todo[0], "reference"))
        self.log(
            f"predsync sweep {study.name}: {len(self.cases)} cases, {self.skipped} done, "
            f"{len(todo)} to run; engine {engine} ({why})"
        )
        timings = {"prepare_s": time.perf_counter() - t_start}
        try:
            if todo:
                engine = self.dispatch(
                    todo, engine, fn, scheduler, n_local, progress, on_case_done, timings
                )
            else:
                self.write_record()
        except BaseException:
            if not self.wrote:
                self.outdir.discard()
            raise
        try:
            return self.finish(engine, timings, t_start)
        except OSError as exc:  # a full disk, a folder made read-only meanwhile, ...
            raise StudyError(
                f"--out: cannot write the results to {out} ({_one_line(exc)})"
            ) from None

    def finish(self, engine: str, timings: dict, t_start: float) -> StudyResult:
        """The table, the headline, the figure and the page from the parts on disk."""
        study, out = self.study, self.out
        t0 = time.perf_counter()
        df = consolidate(study, self.cases, out)
        summary = summarize(study, df, n_cases=len(self.cases))
        timings["consolidate_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if len(df):
            write_summary_figure(study, df, out / "summary.png")
        timings["figure_s"] = time.perf_counter() - t0
        wall = time.perf_counter() - t_start
        summary.update(
            engine=engine,
            executed=self.executed,
            skipped=self.skipped,
            failed=len(self.failed),
            wall_s=wall,
            timings=timings,
        )
        write_index(study, df, summary, out)
        return StudyResult(df, summary, self.executed, self.skipped, self.failed, engine, wall)

    def write_record(self) -> None:
        write_atomic(
            self.out / "study.json", json.dumps(study_record(self.study, len(self.cases)), indent=2)
        )
        self.wrote = True

    def dispatch(self, todo, engine, fn, scheduler, n_local, progress, on_case_done, timings):
        """Run ``todo`` on the cluster, a bounded number of tasks in flight; returns the engine."""
        from distributed import as_completed

        t0 = time.perf_counter()
        interrupted = False
        bar: Progress | None = None
        ac = None
        client = None
        with contextlib.ExitStack() as stack:
            try:
                if scheduler is None:
                    client = _local_cluster(stack, n_local)
                elif isinstance(scheduler, str):
                    client = _connect(stack, scheduler.strip())
                else:
                    client = scheduler
                if scheduler is not None:
                    mem = _worker_memory(client)
                    forced = check_resources(self.study, None if mem is None else 0.9 * mem)
                    if forced is not None and engine != forced and fn is run_case:
                        engine = forced
                        self.log(f"predsync sweep: engine {engine} ({_FORCED})")
                    if not client.nthreads():
                        self.log("predsync sweep: the scheduler has no workers yet; waiting")
                timings["cluster_s"] = time.perf_counter() - t0
                self.write_record()
                if _has_dashboard() or scheduler is not None:
                    link = getattr(client, "dashboard_link", None)
                    if link:
                        self.log(f"Dask dashboard: {link}")
                # the task key: the case id plus what the task computes for it (a shared
                # cluster may run two studies with the same case but other methods at once)
                what = json.dumps(
                    [
                        self.study.methods,
                        self.study.controllers,
                        engine,
                        getattr(fn, "__name__", ""),
                    ]
                )
                run_hash = hashlib.sha256(what.encode()).hexdigest()[:8]
                nthreads = sum(client.nthreads().values()) if scheduler is not None else n_local
                window = max(_MIN_IN_FLIGHT, _IN_FLIGHT_PER_THREAD * nthreads)
                pending = iter(todo)
                by_key: dict[str, Case] = {}
                ac = as_completed(with_results=True, raise_errors=False)

                def submit_next() -> None:
                    c = next(pending, None)
                    if c is not None:
                        key = f"predsync-case-{c.case_id}-{run_hash}"
                        fut = client.submit(
                            fn, _task(self.study, c, engine), key=key, pure=True, retries=2
                        )
                        by_key[fut.key] = c
                        ac.add(fut)

                for _ in range(min(window, len(todo))):
                    submit_next()
                timings["submit_s"] = time.perf_counter() - t0 - timings["cluster_s"]
                bar = Progress(
                    len(todo), f"sweep {self.study.name}", progress, unit="case", interval=30.0
                )
                for fut, rows in ac:
                    case = by_key.pop(fut.key)
                    submit_next()
                    if fut.status != "finished":
                        try:
                            exc = fut.exception(timeout=5)
                        except BaseException as e:  # noqa: BLE001 - cancelled, lost, ...
                            exc = e
                        self.failed.append((case.case_id, _one_line(exc)))
                    else:
                        checked, problem = check_rows(rows, case, self.study)
                        if checked is None:
                            self.failed.append((case.case_id, f"its rows are not valid: {problem}"))
                        else:
                            try:
                                write_part(self.out, case, checked)
                            except (OSError, ValueError) as exc:
                                raise StudyError(
                                    f"--out: cannot write the part of case "
                                    f"{case.index} ({_one_line(exc)})"
                                ) from None
                            self.executed += 1
                            if on_case_done is not None:
                                on_case_done(self.executed, client)
                    fut.release()
                    bar.update()
            except KeyboardInterrupt:
                interrupted = True
                raise
            finally:
                cleanup = _signals_ignored() if interrupted else contextlib.nullcontext()
                with cleanup, _quiet_dask() if interrupted else contextlib.nullcontext():
                    if bar is not None:
                        if interrupted:
                            bar.printed = False  # no "N cases in T s" line: it did not finish
                        bar.close()
                    if interrupted and ac is not None and client is not None:
                        with contextlib.suppress(Exception):
                            client.cancel(list(ac.futures))
                    stack.close()
                timings["tasks_s"] = (
                    time.perf_counter()
                    - t0
                    - timings.get("cluster_s", 0.0)
                    - timings.get("submit_s", 0.0)
                )
        return engine
