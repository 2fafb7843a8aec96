"""Resource limits decided before allocating: what a run needs, and whether it fits.

:func:`estimate_run` computes, from a prepared run alone
(:class:`~predsync.simulation.prepared.PreparedRun`: ``N``, ``K``, the state sizes, the
delays, the horizons ``w_i`` and ``H_i`` of docs/theory.md#horizon, the recorded variables,
the engine and the method), the peak memory of a run and its work, mirroring what the
engines allocate:

* **records** -- ``(K + 1)`` rows of every recorded variable (``v``, ``y``, ``e`` always;
  ``xi`` with ``observers``; ``x``, ``u``, ``xhat`` with ``states``; ``Xi_{i,r}`` with
  ``predictions``; the batched engine pads ``x``, ``u`` to ``n_max``, ``m_max``);
* **trajectories** (batched, exact) -- the prediction trajectories ``Z_i(k, 1..H'_i)``
  kept for ``tau_max + 1`` steps, ``2 (tau_max + 1) sum_i H'_i q`` numbers: *quadratic*
  in the largest delay when that delay lies on a path (``H_i >= tau``), and the history
  ring ``2 R (N + 1) q`` (``R >= H_max + 2``);
* **pairs** (batched, exact) -- the gather structure of the full phase, one entry per
  (receiver, window index, in-edge);
* **messages** (reference) -- the messages in flight on every edge, ``min(tau, K + 1)``
  windows of ``(w_i + 1) q`` numbers (exact) or single vectors, and each agent's trajectory;
* **history** (batched, other methods) -- the ring of the last ``tau_max + 1`` observer
  states;
* **network** (a real network, docs/networks.md) -- the realization ``message_delay``
  (``E (K + 1)`` integers), what every receiver used (ages and fills, ``E (K + 1)``) and,
  for the batched engine, the selection and the per-agent schedule of
  :mod:`predsync.simulation.engines.schedule` (``N (K + 1)``) with their temporaries; the rings then
  cover the oldest message a receiver may use (estimated from the realization: its
  largest delay plus its longest run of losses);
* **results** -- the metrics' temporaries and, when files are written, the output table.

:func:`plan_run` picks the engine (``"auto"``: batched, unless its estimate does not fit
and the reference engine's does) and refuses what does not fit with one line that names
the quantity, the estimate, the limit and the ways out::

    memory: the batched engine needs an estimated 8.6 GiB for this run (trajectories
    8.6 GiB, records 1.2 MiB), more than the limit of 4 GiB (--max-memory); ways out:
    the reference engine (needs 31 MiB), fewer steps (...), record fewer variables (...)

The default limit is the memory available now (``MemAvailable`` of ``/proc/meminfo``; the
physical memory where that is missing: :mod:`predsync.core.limits`): a run that fits is not
killed by the kernel for its own allocations. The estimates are checked against measured allocations
(``tracemalloc``) in ``tests/test_resources.py``.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> from predsync.simulation.prepared import prepare
>>> est = estimate_run(prepare(paper_example(), 300), "exact", "state", "batched")
>>> est.engine, est.bytes < 2**20, sorted(est.parts)[:3]
('batched', True, ['history', 'other', 'pairs'])
>>> plan_run(prepare(paper_example(), 10**8), "exact", "state", "auto", max_memory=2**30)
... # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.core.errors.ResourceError: memory: a run of K = 100,000,000 steps needs an estimated ...
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core.errors import PredsyncError, ResourceError
from predsync.core.limits import available_bytes, format_bytes
from predsync.core.vocabulary import ENGINE_CHOICES, RECORD

if TYPE_CHECKING:
    from predsync.simulation.prepared import PreparedRun

__all__ = [
    "Estimate",
    "Plan",
    "available_memory",
    "parse_memory",
    "format_bytes",
    "record_set",
    "estimate_run",
    "plan_run",
    "memory_limit",
]

#: bytes of one float64
_F = 8
#: Python object overhead of one message in flight (a small ndarray in a dict)
_MSG_OVERHEAD = 112
#: bytes per gather pair of the batched exact method while its structures are built
_PAIR_BYTES = 128
#: fixed bytes of a run beyond its arrays (node objects, small arrays)
_OTHER = 256 * 1024


#: the limit of every run in this process when a call gives none (``None``: the memory
#: available at the time of the run); set by ``predsync reproduce --max-memory``
_DEFAULT_LIMIT: list[int | None] = [None]


@contextlib.contextmanager
def memory_limit(limit: int | str | None) -> Iterator[None]:
    """Make ``limit`` the memory limit of every run inside the block that gives none.

    For commands that run many simulations through other modules
    (``predsync reproduce --max-memory``).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> with memory_limit("1M"):  # doctest: +ELLIPSIS
    ...     plan_run(prepare(paper_example(), 10**6), "exact", "state")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ResourceError: memory: a run of K = 1,000,000 steps needs ... ...
    """
    old = _DEFAULT_LIMIT[0]
    _DEFAULT_LIMIT[0] = None if limit is None else parse_memory(limit)
    try:
        yield
    finally:
        _DEFAULT_LIMIT[0] = old


def available_memory() -> int:
    """Bytes of memory available to a new allocation now
    (:func:`predsync.core.limits.available_bytes`: ``MemAvailable`` of ``/proc/meminfo``; the
    physical memory where that is missing).

    Examples
    --------
    >>> available_memory() > 0
    True
    """
    return available_bytes()


_UNITS = {
    "": 1,
    "b": 1,
    "k": 2**10,
    "kb": 10**3,
    "kib": 2**10,
    "m": 2**20,
    "mb": 10**6,
    "mib": 2**20,
    "g": 2**30,
    "gb": 10**9,
    "gib": 2**30,
    "t": 2**40,
    "tb": 10**12,
    "tib": 2**40,
}


def parse_memory(text: str | int | float, where: str = "--max-memory") -> int:
    """Bytes from ``"4G"``, ``"512MiB"``, ``"1.5g"``, ``"2GB"`` or a number of bytes.

    ``K``, ``M``, ``G``, ``T`` (and ``KiB``...) are powers of 1024, ``KB``, ``MB``, ``GB``,
    ``TB`` powers of 1000.

    Examples
    --------
    >>> parse_memory("4G"), parse_memory("1.5MiB"), parse_memory("2GB"), parse_memory(1000)
    (4294967296, 1572864, 2000000000, 1000)
    >>> parse_memory("lots")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: --max-memory: expected a size such as 4G, 512M or ...
    """
    bad = PredsyncError(
        f"{where}: expected a size such as 4G, 512M or 2000000000 (bytes), got {text!r}"
    )
    if isinstance(text, bool):
        raise bad
    if isinstance(text, int | float):
        value = float(text)
        unit = 1
    else:
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", str(text))
        if m is None or m[2].lower() not in _UNITS:
            raise bad
        value, unit = float(m[1]), _UNITS[m[2].lower()]
    if not math.isfinite(value) or value <= 0 or value * unit > 2**62:
        raise bad
    return int(value * unit)


def record_set(record: str | Iterable[str] | None = "all") -> frozenset[str]:
    """The recorded variables: a subset of ``outputs, states, observers, predictions``.

    ``outputs`` (``v``, ``y``, ``e``: every metric needs them) is always recorded;
    ``predictions`` (the certificate compares them with ``xi``) implies ``observers``.
    ``"all"`` or ``None``: everything. A string may list several, comma separated.

    Examples
    --------
    >>> sorted(record_set("states"))
    ['outputs', 'states']
    >>> sorted(record_set("outputs,predictions"))
    ['observers', 'outputs', 'predictions']
    >>> record_set("everything")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: record: expected some of outputs, states, ..., got ...
    """
    every = frozenset(r for r in RECORD if r != "all")
    if record is None:
        return every
    items = record.split(",") if isinstance(record, str) else list(record)
    out = {"outputs"}
    for item in items:
        name = item.strip() if isinstance(item, str) else item
        if name == "all":
            return every
        if name not in RECORD:
            raise PredsyncError(
                f"record: expected some of {', '.join(RECORD)} (comma separated), got {item!r}"
            )
        out.add(name)
    if "predictions" in out:
        out.add("observers")
    return frozenset(out)


@dataclass(frozen=True)
class Estimate:
    """What one run needs (see the module docstring for the parts).

    Attributes
    ----------
    engine : str
    bytes : int
        Peak memory of the run (all parts together).
    parts : dict ``{name: bytes}``
    work : int
        Trajectory entries and plant states updated over the run (a measure of time).
    """

    engine: str
    bytes: int
    parts: dict[str, int] = field(default_factory=dict)
    work: int = 0

    def breakdown(self, top: int = 2) -> str:
        """``"trajectories 8.6 GiB, records 1.2 MiB"``: the largest parts."""
        named = {k: v for k, v in self.parts.items() if k != "other"}
        big = sorted(named.items(), key=lambda kv: -kv[1])[:top]
        return ", ".join(f"{k} {format_bytes(v)}" for k, v in big if v > 0)


@dataclass(frozen=True)
class Plan:
    """The engine to run and why (:func:`plan_run`).

    Attributes
    ----------
    engine : str
        ``"batched"`` or ``"reference"``.
    estimate : Estimate
        Of the chosen engine.
    limit : int
        The memory limit in bytes.
    note : str
        Why ``auto`` chose the reference engine (empty otherwise).
    """

    engine: str
    estimate: Estimate
    limit: int
    note: str = ""


def _oldest_age(realization: Any, tb: np.ndarray) -> int:
    """An estimate of the oldest message a receiver uses: the largest bound or delay of the
    realization plus its longest run of consecutive losses (``tau_bar`` when ideal)."""
    top = int(tb.max(initial=1))
    if realization is None or realization.ideal:
        return top
    md = realization.table
    run = 0
    lost = md < 0
    if lost.any():
        cur = np.zeros(md.shape[0], dtype=np.int64)
        for k in range(md.shape[1]):  # consecutive losses per edge, the longest anywhere
            cur = np.where(lost[:, k], cur + 1, 0)
            run = max(run, int(cur.max()))
    return max(top, int(md.max(initial=1))) + run + 1


def estimate_run(
    run: PreparedRun,
    method: str,
    controller: str,
    engine: str,
    *,
    steps: int | None = None,
    record: str | Iterable[str] | None = "all",
    recompute: str = "auto",
    write_files: bool = False,
    oldest: int | None = None,
) -> Estimate:
    """Peak memory and work of one run, from its inputs alone (nothing is allocated).

    Parameters
    ----------
    run : PreparedRun
        The scenario resolved (:func:`predsync.simulation.prepared.prepare`); its realization
        is used if it was drawn, else the channels say whether the network is ideal.
    method, controller : str
    engine : {"batched", "reference"}
    steps : int, optional
        ``K`` (default ``run.steps``).
    record : str or iterable, optional
        :func:`record_set`.
    recompute : {"auto", "always"}
    write_files : bool
        Count the output table of ``to_csv`` / ``to_netcdf``.
    oldest : int, optional
        The oldest message a receiver may use (default: estimated from the realization).

    Returns
    -------
    Estimate

    Examples
    --------
    The batched engine's trajectories grow with the square of a delay on a path:

    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> sc = paper_example()
    >>> big = prepare(sc.with_edges([e if (e.source, e.target) != (1, 3) else
    ...                              type(e)(1, 3, 12000, 1.0) for e in sc.edges]), 300)
    >>> format_bytes(estimate_run(big, "exact", "state", "batched").parts["trajectories"])
    '4.3 GiB'
    >>> estimate_run(big, "exact", "state", "reference").bytes < 2**26
    True
    """
    sc = run.scenario
    rec = record_set(record)
    N, q, p = int(sc.N), int(sc.q), int(sc.p)
    K1 = int(run.steps if steps is None else steps) + 1
    n = np.array([ag.A.shape[0] for ag in sc.agents], dtype=np.int64)
    m = np.array([ag.B.shape[1] for ag in sc.agents], dtype=np.int64)
    src, dst, tau, win, T, tb = run.src, run.dst, run.tau, run.win, run.T, run.tau_bar
    H = np.zeros(N + 1, dtype=np.int64)
    np.maximum.at(H, src, tb + win)
    exact = method == "exact"
    E = len(src)
    realization = run.realization if run.realization_drawn else None
    ideal_real = run.channels_ideal if realization is None else realization.ideal
    general = method != "delay-free" and not run.ideal()
    age_max = _oldest_age(realization, tb) if oldest is None else int(oldest)
    output = controller == "output"
    agent_e = src > 0
    n_agent_edges = int(agent_e.sum())
    batched = engine == "batched"
    nx_ = int(n.max()) * N if batched else int(n.sum())
    mx_ = int(m.max()) * N if batched else int(m.sum())
    # --- records (rows k = 0..K; unrecorded variables keep one row) ---
    per_row = q + 2 * N * p  # v, y, e
    per_row_opt = 0
    per_row_opt += N * q if "observers" in rec else 0
    fixed_rows = 0 if "observers" in rec else N * q
    if "states" in rec:
        per_row_opt += nx_ + mx_ + (nx_ if output else 0)
    else:
        fixed_rows += nx_ + mx_ + (nx_ if output else 0)
    if exact and "predictions" in rec:
        per_row_opt += n_agent_edges * q
    records = _F * (K1 * (per_row + per_row_opt) + fixed_rows)
    # metrics (computed in blocks of rows): max_i |e_i(k)| per step
    results = _F * K1 + 3 * _F * min(K1 * N * p, 2**20)
    if write_files:
        # netCDF: |e| and |xi - v| with their temporary; CSV: the table of k, agent, y, e, v
        results += _F * K1 * N * (1 + (q + 1 if "observers" in rec else 0))
        results += _F * K1 * N * (2 + 2 * p + q) * 2
    parts: dict[str, int] = {"records": records, "results": results}
    Hp = np.maximum(H[1:], 1)
    tau_max = int(tau.max(initial=1))
    if method != "delay-free":
        parts.update(_network_parts(E, N, K1, batched, general, ideal_real, exact, q))
    if batched and exact and general:
        Hmax = int(Hp.max(initial=1))
        lag = max(Hmax + 2, age_max + Hmax + 2)
        R = 1 << max(1, lag - 1).bit_length()
        W = N + 1
        Ltot = int(Hp.sum())
        parts["history"] = _F * q * 2 * R * W
        Rz = age_max + 1
        parts["trajectories"] = _F * q * (Rz * Ltot + K1 + age_max + Hmax + 2)
        cnt = np.minimum(win, Hp[dst - 1] - 1) + 1
        pairs = int(cnt.sum())
        parts["pairs"] = 40 * pairs + _PAIR_BYTES * min(pairs, 2**22) + _F * q * 2 * Ltot
        always = recompute == "always" or run.overridden
        Tf = np.where(T[1:] < 0, K1, T[1:]) if not always else np.full(N, K1)
        work = int((Hp * np.minimum(Tf + 1, K1)).sum()) + K1 * (N + len(src))
    elif batched and exact:
        Hmax = int(Hp.max(initial=1))
        R = 1 << max(1, (Hmax + 1)).bit_length()  # the power of two >= Hmax + 2
        W = N + 1
        Ltot = int(Hp.sum())
        parts["history"] = _F * q * 2 * R * W
        parts["trajectories"] = _F * q * (2 * (tau_max + 1) * Ltot + 1)
        cnt = np.minimum(win[agent_e], Hp[dst[agent_e] - 1] - 1) + 1
        pairs = Ltot + int(cnt.sum())
        parts["pairs"] = _PAIR_BYTES * pairs + _F * q * 2 * Ltot
        always = recompute == "always" or run.overridden
        Tf = np.where(T[1:] < 0, K1, T[1:]) if not always else np.full(N, K1)
        work = int((Hp * np.minimum(Tf + 1, K1)).sum()) + K1 * (N + len(src))
    elif batched:
        Rh = (0 if method == "delay-free" else (age_max if general else tau_max)) + 1
        parts["history"] = _F * q * (Rh * (N + 1) + 1)
        parts["messages"] = _F * q * (len(src) * 3 + q * len(np.unique(tau)))
        work = K1 * (N + len(src))
    else:
        inflight = np.minimum(tau if ideal_real else np.maximum(tb, age_max), K1)
        if exact:
            msg = inflight * ((win + 1) * q * _F + _MSG_OVERHEAD)
            parts["trajectories"] = int((3 * (H[1:] + 1) * q * _F).sum())
            parts["messages"] = int(msg.sum()) + int(((win + 1) * q * q * _F)[~agent_e].sum())
            work = K1 * int((H[1:] + 1).sum() + len(src))
        else:
            parts["messages"] = int((inflight * (q * _F + _MSG_OVERHEAD)).sum())
            work = K1 * (N + len(src))
        parts["nodes"] = 4096 * N
    # small arrays and Python objects not counted above: measured at most ~5% + 100 KiB
    parts["other"] = sum(parts.values()) // 20 + _OTHER
    total = sum(parts.values())
    return Estimate(engine=engine, bytes=int(total), parts=parts, work=int(work))


def _network_parts(
    E: int, N: int, K1: int, batched: bool, general: bool, ideal: bool, exact: bool, q: int
) -> dict[str, int]:
    """The network's arrays (see the module docstring): bytes by part.

    What stays for the run (the realization, the selection, the fills, the schedule) plus
    the largest temporaries of the set-up phases, which run one after the other (measured
    with ``tracemalloc``: about 50 bytes per message and step drawing the realization, in
    chunks of about 2**21 / 3 of them; selecting, 28 per message and step in chunks of 2**19
    and the selection's edge-by-edge copy, 8; scheduling, that copy, 40 per message and step
    in parts of 2**17 and 32 per agent and step).
    """
    if ideal and not general:
        return {}
    EK = E * K1
    stay = 0 if ideal else 4 * EK  # the realization's message_delay (int32)
    temp = 0 if ideal else 50 * min(EK, 2**21 // 3)
    if not batched:
        return {"network": stay + temp + 5 * EK}  # ages (int32) and fills (bool) per edge, step
    stay += 8 * EK  # the selection: stamp, age (int32)
    temp = max(temp, 28 * min(EK, 2**19) + 8 * EK)
    if exact:
        stay += EK + 9 * N * K1  # the fills; E, L (int32) and the steady steps
        temp = max(temp, 8 * EK + 40 * min(EK, 2**17) + 32 * N * K1)
    return {"network": stay + temp}


def _fits(est: Estimate, limit: int | None) -> bool:
    return limit is None or est.bytes <= limit


def _max_steps(fn, limit: int, hi: int) -> int:
    """The largest ``K`` (``0..hi``) whose estimate fits ``limit`` (memory grows with K)."""
    if fn(0).bytes > limit:
        return -1
    lo = 0
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if fn(mid).bytes <= limit:
            lo = mid
        else:
            hi = mid - 1
    return lo


def plan_run(
    run: PreparedRun,
    method: str,
    controller: str,
    engine: str = "auto",
    *,
    record: str | Iterable[str] | None = "all",
    recompute: str = "auto",
    max_memory: int | str | None = None,
    write_files: bool = False,
    cli: bool = False,
) -> Plan:
    """Choose the engine of a run and refuse it, before allocating, if it does not fit.

    Parameters
    ----------
    run : PreparedRun
        The scenario resolved (:func:`predsync.simulation.prepared.prepare`); its realization
        is drawn here if it was not (the memory of a real network depends on it), its design
        is not.
    method, controller, record, recompute, write_files
        As for :func:`estimate_run`.
    engine : {"auto", "batched", "reference"}
        ``"auto"``: batched, unless its estimate does not fit and the reference engine's
        does. ``run.send == "shift"`` (exact method) runs in the reference engine only,
        which ``"auto"`` then takes.
    max_memory : int or str, optional
        The limit in bytes (or ``"4G"``); default :func:`available_memory`.
    cli : bool
        Name the ways out as command-line options (``--record``, ``--steps``, ``--engine``)
        instead of :func:`predsync.simulation.simulate.simulate`'s arguments.

    Returns
    -------
    Plan

    Raises
    ------
    ResourceError
        One line: the quantity, the estimate, the limit and the ways out.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.simulation.prepared import prepare
    >>> plan_run(prepare(paper_example(), 300), "exact", "state").engine
    'batched'
    """
    default = _DEFAULT_LIMIT[0]
    if max_memory is None and default is not None:
        limit = default
        limit_text = "--max-memory"
    elif max_memory is None:
        limit = available_memory()
        limit_text = "the memory available now; " + ("--max-memory" if cli else "max_memory=")
    else:
        limit = parse_memory(max_memory, "--max-memory" if cli else "max_memory")
        limit_text = "--max-memory" if cli else "max_memory="
    steps = run.steps
    oldest = _oldest_age(run.realization, run.tau_bar)

    def est(eng: str, K: int = steps, rec: Any = record) -> Estimate:
        return estimate_run(
            run, method, controller, eng, steps=K, record=rec, recompute=recompute,
            write_files=write_files, oldest=oldest,
        )  # fmt: skip

    if engine not in ENGINE_CHOICES:
        raise PredsyncError(f"engine: expected one of {', '.join(ENGINE_CHOICES)}, got {engine!r}")
    shift = run.send == "shift" and method == "exact"
    if shift and engine == "batched":
        raise PredsyncError(
            'send: "shift" (the loss-tolerant shift register) runs in the reference engine '
            "only; use " + ("--engine reference" if cli else "engine='reference'")
        )
    from predsync.simulation.prepared import reference_only

    why = reference_only(run, method)
    if why and engine == "batched":
        raise PredsyncError(
            f"{why}; use " + ("--engine reference" if cli else "engine='reference'")
        )
    ests = {e: est(e) for e in ("batched", "reference")}
    if shift or why:
        engine = "reference"
    if engine == "auto":
        if _fits(ests["batched"], limit) or not _fits(ests["reference"], limit):
            chosen = "batched"
        else:
            chosen = "reference"
    else:
        chosen = engine
    e = ests[chosen]
    if _fits(e, limit):
        note = ""
        if engine == "auto" and chosen == "reference":
            note = (
                f"engine reference: the batched engine would need an estimated "
                f"{format_bytes(ests['batched'].bytes)} ({ests['batched'].breakdown(1)}), more "
                f"than the limit of {format_bytes(limit or 0)}; the reference engine needs "
                f"{format_bytes(e.bytes)}"
            )
        return Plan(engine=chosen, estimate=e, limit=limit, note=note)
    # --- refuse, with the ways out ---
    ways: list[str] = []
    other = "reference" if chosen == "batched" else "batched"
    if _fits(ests[other], limit):
        opt = f"--engine {other}" if cli else f"engine={other!r}"
        ways.append(f"{opt} (needs {format_bytes(ests[other].bytes)})")
    kmax = _max_steps(lambda K: est(chosen, K), limit, int(steps))
    if kmax >= 1:
        ways.append(f"fewer {'--steps' if cli else 'steps'} (at most {kmax:,} fit)")
    lean = record_set("outputs")
    if record_set(record) != lean:
        e_lean = est(chosen, rec=lean)
        opt = "--record outputs" if cli else "record='outputs'"
        if _fits(e_lean, limit):
            ways.append(f"{opt} (needs {format_bytes(e_lean.bytes)})")
        else:
            k_lean = _max_steps(lambda K: est(chosen, K, lean), limit, int(steps))
            if k_lean >= 1 and k_lean > kmax:
                ways.append(f"{opt} with at most {k_lean:,} steps")
    if not ways:
        ways.append("a machine with more memory (no smaller request of this scenario fits)")
    label = f"a run of K = {int(steps):,} steps" if steps >= 10**6 else f"the {chosen} engine"
    raise ResourceError(
        f"memory: {label} needs an estimated {format_bytes(e.bytes)} ({e.breakdown()}; "
        f"{chosen} engine, method {method}, N = {run.scenario.N:,}), more than the limit of "
        f"{format_bytes(limit)} ({limit_text}); ways out: " + "; ".join(ways)
    )
