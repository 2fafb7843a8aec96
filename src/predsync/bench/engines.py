"""Benchmarks of the batched engine: the floor, the exact method, the literal paper.

:func:`run_bench` runs, in one process on one generated scenario
(:func:`predsync.scenario.generate.random_scenario`,
layered DAG):

* the delay-free observer in the batched engine (the floor: nothing simulates the delayed
  network for less),
* the exact method in the batched engine with the steady-phase shortcut
  (docs/theory.md#steady-phase),
* the same with full recomputation at every step (``recompute="always"``),

and, on a smaller generated scenario, the reference node engine, the exact batched engine and
:func:`literal_exact`, a literal per-edge, per-window evaluation of eqs. (19)-(21) with
matrix powers. Times are medians over repeats; the delay-free and exact runs alternate so
that their ratio is measured side by side on a noisy machine.

:func:`run_from_file` measures the path a user takes (``predsync generate`` -> TOML ->
``load_scenario`` -> design -> run, each command in a fresh process) against the same run in
memory; :func:`run_peer` times the exact method against the closed loop written as one
augmented LTI system and simulated with python-control (:mod:`predsync.bench.peer`).
:func:`check_bench_size` refuses, before allocating, a bench that cannot fit.
"""

from __future__ import annotations

import resource
import statistics
import time
from collections.abc import Iterable
from typing import Any

import numpy as np
import scipy.sparse as sp

from predsync.core.errors import PredsyncError
from predsync.scenario.generate import random_scenario
from predsync.scenario.model import Scenario
from predsync.simulation.engines.batched import BatchedEngine
from predsync.simulation.prepared import prepare
from predsync.theory.analysis import analyze_network
from predsync.theory.design import design as design_scenario

__all__ = [
    "bench_memory_bytes",
    "check_bench_size",
    "literal_exact",
    "peak_rss_mib",
    "profile_engines",
    "profile_steady",
    "run_bench",
    "run_from_file",
    "run_network",
    "run_peer",
]


def peak_rss_mib() -> float:
    """Peak resident memory of this process in MiB (``getrusage().ru_maxrss``)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def literal_exact(scenario: Scenario, design, steps: int, progress: bool = False) -> dict:
    """The exact method evaluated literally, per edge and per window entry (eqs. (17)-(22)).

    Every message ``Xi_{i,r,s}(k)``, ``s = 0..w_r``, is the closed-form sum (eq. (20)
    extended to ``tau_{i,r} + s`` steps, which is what recursion (21) unrolls to)::

        Xi_{i,r,s}(k) = S_hat^{tau+s} xi_i(k) + beta sum_{l=1}^{tau+s} S_hat^{tau+s-l} S
                        [a_{i,0} Upsilon_{i,l-1}(k - tau_{0,i})
                         + sum_j a_{i,j} Xi_{j,i,l-1}(k - tau_{j,i})]

    with ``Upsilon_{i,s}(k) = S^{tau_{0,i}+s} v(k)`` (17)-(18), the observer (19), zero
    prehistory (22) and the plant with state feedback ``u = K x + K_xi xi``. Slow on
    purpose: it is the paper's algorithm as written, the yardstick of the batched engine.

    Returns
    -------
    dict
        ``xi`` (K+1, N, q), ``x`` (list of (K+1, n_i)).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> from predsync.theory.design import design
    >>> sc = paper_example()
    >>> out = literal_exact(sc, design(sc), 30)
    >>> out["xi"].shape
    (31, 4, 2)
    """

    sc = scenario
    N, q = sc.N, sc.q
    S = np.asarray(sc.exosystem.S, float)
    beta = design.beta
    an = analyze_network(sc.delays(), q, N)
    w = an.w
    ins = {i: sc.in_edges(i) for i in range(1, N + 1)}
    outs = {i: sc.out_edges(i) for i in range(1, N + 1)}
    d = {i: sum(e.weight for e in ins[i]) for i in ins}
    Shat = {i: (1.0 - beta * d[i]) * S for i in ins}
    Lmax = max(an.H.values()) + 2
    Sp = [np.linalg.matrix_power(S, p) for p in range(Lmax + max(e.delay for e in sc.edges) + 1)]
    Shp = {i: [np.linalg.matrix_power(Shat[i], p) for p in range(an.H[i] + 2)] for i in ins}
    exo_out = sc.out_edges(0)
    tau_of = sc.delays()
    K = int(steps)
    v = np.asarray(sc.exosystem.v0, float).copy()
    xi = {
        i: (np.zeros(q) if sc.agent(i).xi0 is None else np.array(sc.agent(i).xi0, float))
        for i in ins
    }
    x = {
        i: (np.zeros(sc.agent(i).n) if sc.agent(i).x0 is None else np.array(sc.agent(i).x0, float))
        for i in ins
    }
    sent: dict[tuple[int, int], dict[int, np.ndarray]] = {
        (e.source, e.target): {} for e in sc.edges
    }
    xi_rec = np.empty((K + 1, N, q))
    x_rec = [np.empty((K + 1, sc.agent(i).n)) for i in ins]
    it: Iterable[int] = range(K + 1)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="literal", unit="step", delay=2.0)
    for k in it:
        # the exosystem's windows (17)-(18)
        for e in exo_out:
            sent[(0, e.target)][k] = np.array([Sp[e.delay + s] @ v for s in range(w[e.target] + 1)])

        def recv(j: int, i: int, s: int, kk: int, tau: int) -> np.ndarray:
            msg = sent[(j, i)].get(kk - tau)
            return np.zeros(q) if msg is None or s >= msg.shape[0] else msg[s]

        new_xi = {}
        for i in ins:
            ag, ad = sc.agent(i), design.agent(i)
            xi_rec[k, i - 1] = xi[i]
            x_rec[i - 1][k] = x[i]

            def forcing(s: int, i: int = i, k: int = k) -> np.ndarray:
                acc = np.zeros(q)
                for e in ins[i]:
                    acc = acc + e.weight * recv(e.source, i, s, k, e.delay)
                return beta * (S @ acc)

            # eq. (19)
            new_xi[i] = Shat[i] @ xi[i] + forcing(0)
            # eqs. (20)-(21): every edge, every window entry, as a closed-form sum
            for e in outs[i]:
                r, tau = e.target, e.delay
                win = np.empty((w[r] + 1, q))
                for s in range(w[r] + 1):
                    L = tau + s
                    val = Shp[i][L] @ xi[i]
                    for ll in range(1, L + 1):
                        val = val + Shp[i][L - ll] @ forcing(ll - 1)
                    win[s] = val
                sent[(i, r)][k] = win
            u = ad.K @ x[i] + ad.K_xi @ xi[i]
            x[i] = ag.A @ x[i] + ag.B @ u
        for key, hist in sent.items():  # drop the messages read at k
            hist.pop(k - tau_of[key], None)
        xi = new_xi
        v = S @ v
    return {"xi": xi_rec, "x": x_rec}


def _bench_scenario(
    agents: int,
    depth: int,
    q: int,
    in_degree: float,
    delays: tuple[int, int],
    seed: int,
    steps: int,
    name: str = "bench",
) -> Scenario:
    """The generated layered DAG of the bench (state feedback, p = 1), named ``name-N<N>``."""
    return random_scenario(
        N=agents,
        depth=depth,
        mean_in_degree=in_degree,
        delay_range=delays,
        q=q,
        p=1,
        steps=steps,
        seed=seed,
        name=f"{name}-N{agents}",
    )


def profile_engines(exact: BatchedEngine, floor: BatchedEngine, samples: int) -> dict[str, Any]:
    """Time the pieces of ``samples`` further steady-phase steps (what bounds ``steady_ratio``).

    ``exact`` must have run the exact method past ``T_max`` (every agent steady,
    docs/theory.md#steady-phase), ``floor`` is a delay-free engine of the same scenario (run
    for any number of steps).
    The loop continues ``exact``'s simulation step by step, with the engine's own pieces and
    their cache traffic: the gather of ``xi_i(k)`` and ``v(k)`` from the history ring, the
    plant, controller and records (:meth:`BatchedEngine._plant_step`), the exact steady step
    (:meth:`BatchedEngine._steady_step`, the new last entries), and the delay-free observer
    step on ``[v(k), xi(k)]``. On every other step the steady step's matrix with every lag
    set to 1 (same nonzeros, reading only the slice of the step before) is timed instead of
    the real step, which then runs untimed: the difference is what the lags
    ``1 + w_j - w_i`` cost.

    Returns
    -------
    dict
        ``ms`` (medians, milliseconds per step: ``plant``, ``gather_xi``,
        ``exact_observer``, ``exact_observer_all_lags_1``, ``delay_free_observer``),
        ``ratio_estimate`` (``(plant + gather_xi + exact_observer) / (plant +
        delay_free_observer)``), ``lags`` (of the steady product's nonzeros: ``at_1``
        fraction, ``median``, ``max``), ``distinct_rows_lag_ge_2`` (ring rows read per step
        besides the slice of the step before), ``ring_live_mib`` (the slices those reads
        span), ``nnz`` of both products, ``k_end`` (the next step of ``exact``).
    """
    e, f = exact, floor
    if e.method != "exact" or e.MS is None or e.freed_at is None:
        raise PredsyncError("profile: the exact engine must have run past T_max (recompute=auto)")
    N, W, R, q = e.N, e.W, e.R, e.q
    k0 = e.step_times.size  # next step: the engine ran k = 0..K
    MS = e.MS
    coo = MS.tocoo()
    lag = R - coo.col // W
    MS1 = sp.csr_matrix((coo.data, (coo.row, (R - 1) * W + coo.col % W)), shape=MS.shape)
    MS1.sort_indices()
    rec = e._record_arrays(samples)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((N, e.nmax)) * (np.arange(e.nmax) < e.n_i[:, None])
    hist = np.zeros((f.Rh * W + 1, q))
    v, xi = e._ring_v_xi(k0)
    hist[0], hist[1:W] = v, xi
    ST = e.S.T
    T: dict[str, list[float]] = {
        k: []
        for k in (
            "plant",
            "gather_xi",
            "exact_observer",
            "exact_observer_all_lags_1",
            "delay_free_observer",
        )
    }
    clock = time.perf_counter
    for r in range(samples):
        k = k0 + r
        t = clock()
        v, xi = e._ring_v_xi(k)
        t1 = clock()
        x, _ = e._plant_step(r, v, xi, x, e.xh0, rec)  # state feedback: xhat unused
        t2 = clock()
        if r % 2:  # timed: the lag-1 product; the real step below runs untimed
            base = ((k + 1) & e.mask) * W
            (MS1 @ e.buf[base : base + e.RW]) @ ST
            T["exact_observer_all_lags_1"].append(clock() - t2)
        e._steady_step(k, N)
        e._exo_step(k)
        t3 = clock()
        if not r % 2:
            T["exact_observer"].append(t3 - t2)
        hist[1:W] = f._plain_step(k, hist, hist[1:W], hist[0])
        hist[0] = e.S @ hist[0]
        t4 = clock()
        T["gather_xi"].append(t1 - t)
        T["plant"].append(t2 - t1)
        T["delay_free_observer"].append(t4 - t3)
    ms = {key: 1e3 * statistics.median(val) if val else float("nan") for key, val in T.items()}
    rows = np.unique(coo.col[lag >= 2])
    return {
        "agents": N,
        "samples": samples,
        "ms": ms,
        "ratio_estimate": (ms["plant"] + ms["gather_xi"] + ms["exact_observer"])
        / (ms["plant"] + ms["delay_free_observer"]),
        "lags": {
            "at_1": float(np.mean(lag == 1)),
            "median": float(np.median(lag)),
            "max": int(lag.max()),
        },
        "distinct_rows_lag_ge_2": int(rows.size),
        "ring_live_mib": float(lag.max() * W * q * 8 / 2**20),
        "nnz": {"exact": int(MS.nnz), "delay_free": int(f.MD.nnz)},
        "k_end": k0 + samples,
    }


def profile_steady(
    agents: int = 10_000,
    depth: int = 20,
    q: int = 4,
    in_degree: float = 3.0,
    delays: tuple[int, int] = (1, 10),
    seed: int = 0,
    samples: int = 400,
) -> dict[str, Any]:
    """Where a steady-phase step of the bench scenario goes (``predsync bench --profile``).

    Generates the scenario of :func:`run_bench`, runs the exact method to ``T_max + 2``
    (every agent steady) and hands it to :func:`profile_engines` for ``samples`` steps.

    Examples
    --------
    >>> prof = profile_steady(agents=40, depth=4, samples=10)
    >>> sorted(prof["ms"])[:2], prof["lags"]["max"] >= 1
    (['delay_free_observer', 'exact_observer'], True)
    """
    sc = _bench_scenario(agents, depth, q, in_degree, delays, seed, 1)
    des = design_scenario(sc)
    net = analyze_network(sc.delays(), sc.q, sc.N)
    T_max = int(net.T_max)
    e = BatchedEngine(prepare(sc, T_max + 2, design=des, analysis=net), "exact", "state")
    e.run(record_predictions=False)
    f = BatchedEngine(prepare(sc, 0, design=des, analysis=net), "delay-free", "state")
    f.run(record_predictions=False)
    out = profile_engines(e, f, samples)
    out.update(depth=depth, q=q, edges=len(sc.edges), T_N=T_max)
    return out


def _time(fn) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _steady_per_step(step_times: np.ndarray, t_start: float, k0: int) -> float:
    """Seconds per step over steps ``k0+1..K`` from the engine's end-of-step time stamps."""
    K = step_times.size - 1
    if k0 >= K:
        return float("nan")
    return float((step_times[K] - step_times[k0]) / (K - k0))


def run_bench(
    agents: int = 10_000,
    depth: int = 20,
    steps: int = 1000,
    q: int = 4,
    in_degree: float = 3.0,
    delays: tuple[int, int] = (1, 10),
    repeats: int = 5,
    literal_agents: int = 30,
    literal_steps: int | None = None,
    seed: int = 0,
    recompute_repeats: int = 1,
    skip_recompute: bool = False,
    reference: bool = True,
    progress: bool = True,
    log=None,
) -> dict[str, Any]:
    """Run the benchmark and return the numbers (see module docstring).

    Parameters
    ----------
    skip_recompute : bool
        Skip the run with full recomputation (slow on large ``agents``).
    reference : bool
        Run the small scenario (reference engine, literal evaluation); ``False`` leaves
        ``seconds["reference"]``, ``seconds["literal"]``, ``small`` and
        ``ratio_literal_to_exact`` as ``None``.

    Returns
    -------
    dict
        ``agents``, ``steps``, ``seconds`` {delay_free, exact, exact_recompute, reference,
        literal}, ``steady_ratio``, ``ratio_exact_to_delay_free``, ``ratio_literal_to_exact``,
        ``peak_rss_mib`` and details (sizes of both scenarios, per-step times, ``T_N``).
    """
    say = log or (lambda *_: None)
    t0 = time.perf_counter()
    sc = _bench_scenario(agents, depth, q, in_degree, delays, seed, steps)
    des = design_scenario(sc)
    gen_s = time.perf_counter() - t0
    say(f"generated N={agents} depth={depth} edges={len(sc.edges)} in {gen_s:.2f}s")
    res: dict[str, Any] = {
        "agents": agents,
        "steps": steps,
        "q": q,
        "depth": depth,
        "mean_in_degree": in_degree,
        "delays": list(delays),
        "edges": len(sc.edges),
        "generate_and_design_seconds": gen_s,
    }
    # the scenario's graph numbers, once; every engine below reuses them
    t_an = time.perf_counter()
    net = analyze_network(sc.delays(), sc.q, sc.N)
    res["analysis_seconds"] = time.perf_counter() - t_an
    run = prepare(sc, steps, design=des, analysis=net)
    eng_probe = BatchedEngine(run, "exact", "state")
    T_N = int(eng_probe.T.max())
    res["T_N"] = T_N
    res["H_max"] = int(eng_probe.Hmax)
    del eng_probe
    df_runs: list[float] = []
    ex_runs: list[float] = []
    df_steady: list[float] = []
    ex_steady: list[float] = []
    for rep in range(repeats):
        for method in ("delay-free", "exact"):
            t_start = time.perf_counter()  # whole run: engine set-up and all steps
            eng = BatchedEngine(prepare(sc, steps, design=des, analysis=net), method, "state")
            eng.run(record_predictions=False, progress=progress)
            secs = time.perf_counter() - t_start
            per = _steady_per_step(eng.step_times, t_start, T_N)
            (df_runs if method == "delay-free" else ex_runs).append(secs)
            (df_steady if method == "delay-free" else ex_steady).append(per)
            if method == "exact" and rep == 0:
                res["memory_exact"] = eng.memory_report()
            say(
                f"repeat {rep + 1}/{repeats} {method}: {secs:.2f}s, "
                f"{per * 1e3:.3f} ms/step after T_N"
            )
            del eng
    ratios = [e / d for e, d in zip(ex_steady, df_steady, strict=True)]
    t_df, t_ex = statistics.median(df_runs), statistics.median(ex_runs)
    seconds: dict[str, float | None] = {"delay_free": t_df, "exact": t_ex}
    if skip_recompute:
        seconds["exact_recompute"] = None
    else:
        rc = []
        for _ in range(recompute_repeats):
            eng = BatchedEngine(run, "exact", "state", recompute="always")
            secs, _ = _time(lambda eng=eng: eng.run(record_predictions=False, progress=progress))
            rc.append(secs)
            del eng
        seconds["exact_recompute"] = statistics.median(rc)
        say(f"exact, full recomputation: {seconds['exact_recompute']:.2f}s")
    res["seconds_per_step_after_T_N"] = {
        "delay_free": statistics.median(df_steady),
        "exact": statistics.median(ex_steady),
    }
    res["steady_ratio"] = statistics.median(ratios)
    res["steady_ratios"] = ratios
    res["ratio_exact_to_delay_free"] = t_ex / t_df
    res["peak_rss_mib_main"] = peak_rss_mib()
    if not reference:
        seconds["reference"] = seconds["literal"] = None
        res["seconds"] = seconds
        res["small"] = None
        res["ratio_literal_to_exact"] = res["ratio_reference_to_exact_small"] = None
        res["peak_rss_mib"] = peak_rss_mib()
        return res

    # --- the small scenario: reference engine and the literal evaluation -----------------
    ldepth = max(1, min(depth, literal_agents // 3))
    lsteps = literal_steps if literal_steps is not None else min(steps, 200)
    small = _bench_scenario(
        literal_agents, ldepth, q, in_degree, delays, seed + 1, lsteps, name="bench-small"
    )
    sdes = design_scenario(small)
    from predsync.simulation.engines.reference import run_reference

    ex_small = []
    small_run = prepare(small, lsteps, design=sdes)
    for _ in range(max(3, repeats)):
        eng = BatchedEngine(small_run, "exact", "state")
        secs, out_b = _time(lambda eng=eng: eng.run(record_predictions=False))
        ex_small.append(secs)
    ref_s, out_r = _time(lambda: run_reference(small_run, "exact", "state", progress=progress))
    say(f"reference engine on N={literal_agents}: {ref_s:.2f}s")
    lit_s, out_l = _time(lambda: literal_exact(small, sdes, lsteps, progress=progress))
    say(f"literal eqs. (20)-(21) on N={literal_agents}: {lit_s:.2f}s")
    scale = max(1.0, float(np.abs(out_r.xi).max()))
    seconds["reference"] = ref_s
    seconds["literal"] = lit_s
    res["seconds"] = seconds
    res["small"] = {
        "agents": literal_agents,
        "depth": ldepth,
        "steps": lsteps,
        "edges": len(small.edges),
        "seconds": {"exact": statistics.median(ex_small), "reference": ref_s, "literal": lit_s},
        "max_rel_diff_batched_vs_reference": float(np.abs(out_b.xi - out_r.xi).max() / scale),
        "max_rel_diff_literal_vs_reference": float(np.abs(out_l["xi"] - out_r.xi).max() / scale),
    }
    res["ratio_literal_to_exact"] = lit_s / statistics.median(ex_small)
    res["ratio_reference_to_exact_small"] = ref_s / statistics.median(ex_small)
    res["peak_rss_mib"] = peak_rss_mib()
    return res


# --------------------------------------------------------------------------- resource checks


def bench_memory_bytes(
    agents: int,
    steps: int,
    q: int,
    depth: int,
    delays: tuple[int, int],
    n_max: int = 4,
    p: int = 1,
) -> dict[str, float]:
    """A rough upper estimate of what one exact batched run of the bench scenario holds.

    ``records``: ``v, xi, x, y, u`` at ``k = 0..K`` (``(K + 1)(q + N (q + n + 2 p))`` floats,
    half as much again for the result); ``ring``: the history ring of last entries
    (``2 R (N + 1) q``, ``R`` the power of two above ``H_max + 2`` and ``H_max <= (depth + 1)
    tau_max``); ``trajectories``: ``2 (tau_max + 1) sum_i H'_i q`` with ``sum_i H'_i`` taken
    as ``N H_max / 2``. A scenario file of the same size is counted by the caller.

    Examples
    --------
    >>> est = bench_memory_bytes(10_000, 1000, 4, 20, (1, 10))
    >>> 1 < est["total"] / 2**30 < 4
    True
    """
    N, K, hi = int(agents), int(steps), int(delays[1])
    records = 1.5 * 8.0 * (K + 1) * (q + N * (q + n_max + 2 * p))
    H = (min(depth, N) + 1) * hi
    R = 1 << max(1, int(H + 2 - 1).bit_length())
    ring = 8.0 * 2 * R * (N + 1) * q
    traj = 8.0 * 2 * (hi + 1) * (N * H / 2) * q
    scen = 400.0 * N * (1 + 3)  # agents, edges and their Python objects
    return {
        "records": records,
        "ring": ring,
        "trajectories": traj,
        "scenario": scen,
        "total": records + ring + traj + scen,
    }


def check_bench_size(
    agents: int,
    steps: int,
    q: int,
    depth: int,
    delays: tuple[int, int],
    *,
    limit: float | None = None,
) -> None:
    """Refuse, with one line, a bench whose estimate (:func:`bench_memory_bytes`) exceeds the
    available memory, before anything is generated."""
    from predsync.core.limits import check_bytes

    est = bench_memory_bytes(agents, steps, q, depth, delays)
    check_bytes(
        est["total"],
        f"bench: N = {agents} agents x {steps} steps (records, history ring, trajectories)",
        limit=limit,
        hint="use fewer --agents or --steps",
    )


# --------------------------------------------------------------------------- real networks


def run_network(
    agents: int = 10_000,
    depth: int = 20,
    steps: int = 1000,
    q: int = 4,
    in_degree: float = 3.0,
    delays: tuple[int, int] = (1, 10),
    seed: int = 0,
    jitter: int = 3,
    loss: float = 0.05,
    margin: int = 4,
    receive: str = "freshest",
    repeats: int = 3,
    log=None,
) -> dict[str, Any]:
    """The exact method over a real network against the ideal network, side by side.

    On the bench scenario, ``repeats`` paired runs of the whole exact run in the batched
    engine (engine set-up and every step, predictions not recorded as in :func:`run_bench`):
    over the ideal network, and over a network with ``jitter``, Bernoulli ``loss`` and the
    design ``margin`` on every edge (``[network]`` defaults, seed ``seed``) -- drawing the
    realization, selecting the messages and scheduling the shifts included. Medians.

    Returns
    -------
    dict
        ``seconds`` {ideal, network}, ``ratio`` (network / ideal), ``phases`` (the network
        run's realization, selection and schedule seconds), the scenario's sizes, the
        design bound (``T_max`` under ``tau_bar``), the realization's lost messages, the
        step from which every agent shifts and the later full steps.

    Examples
    --------
    >>> r = run_network(agents=40, depth=4, steps=60, q=2, repeats=1)
    >>> r["margin"], r["ratio"] > 0, r["lost_messages"] > 0
    (4, True, True)
    """
    from dataclasses import replace

    from predsync.scenario.channels import Channel, Network
    from predsync.theory.analysis import scenario_analysis

    say = log or (lambda *_: None)
    sc = _bench_scenario(agents, depth, q, in_degree, delays, seed, steps)
    des = design_scenario(sc)
    noisy = replace(
        sc, network=Network(seed=seed, defaults=Channel(jitter=jitter, loss=loss, margin=margin))
    )
    an0 = analyze_network(sc.delays(), sc.q, sc.N)
    an1 = scenario_analysis(noisy)
    ideal_s, net_s, phases = [], [], []
    eng = None
    for rep in range(repeats):
        t0 = time.perf_counter()
        ideal = prepare(sc, steps, design=des, analysis=an0)
        BatchedEngine(ideal, "exact", "state").run(record_predictions=False)
        ideal_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run = prepare(noisy, steps, design=des, analysis=an1, receive=receive)
        run.realization  # noqa: B018 - drawn here, to time it
        t_real = time.perf_counter() - t0
        eng = BatchedEngine(run, "exact", "state")
        eng.run(record_predictions=False)
        net_s.append(time.perf_counter() - t0)
        phases.append({"realize": t_real, **eng.network_seconds})
        say(
            f"repeat {rep + 1}/{repeats}: ideal {ideal_s[-1]:.2f} s, network {net_s[-1]:.2f} s "
            f"(realize {t_real:.2f} s, select {eng.network_seconds['select']:.2f} s, schedule "
            f"{eng.network_seconds['schedule']:.2f} s)"
        )
    assert eng is not None  # repeats >= 1
    full = eng.full_at
    busy = np.nonzero(full.any(axis=1))[0]
    calm = int(np.argmax(~full.any(axis=1))) if (~full.any(axis=1)).any() else steps + 1
    return {
        "agents": agents,
        "edges": len(sc.edges),
        "depth": depth,
        "q": q,
        "steps": steps,
        "jitter": jitter,
        "loss": loss,
        "margin": margin,
        "receive": receive,
        "repeats": repeats,
        "seconds": {"ideal": statistics.median(ideal_s), "network": statistics.median(net_s)},
        "ratio": statistics.median(net_s) / statistics.median(ideal_s),
        "phases": {k: statistics.median(p[k] for p in phases) for k in phases[0]},
        "T_max": int(an0.T_max),
        "T_max_bound": int(an1.T_max),
        "lost_messages": int(run.realization.lost().sum()),
        "messages": int(len(sc.edges) * (steps + 1)),
        "all_shift_from": calm,
        "later_full_steps": int((busy >= calm).sum()),
        "peak_rss_mib": peak_rss_mib(),
    }


def format_network(res: dict) -> str:
    """The text of ``predsync bench --network``."""
    s, ph = res["seconds"], res["phases"]
    return "\n".join(
        [
            f"real network: N = {res['agents']} agents, {res['edges']} edges, depth "
            f"{res['depth']}, q = {res['q']}, {res['steps']} steps; jitter {res['jitter']}, "
            f"loss {res['loss']:g}, margin {res['margin']} (tau_bar = tau + "
            f"{res['jitter'] + res['margin']}), receive {res['receive']}",
            f"  exact, ideal network     {s['ideal']:8.2f} s",
            f"  exact, real network      {s['network']:8.2f} s   ratio {res['ratio']:.2f} "
            "(target <= 2)",
            f"    of which realization {ph['realize']:.2f} s, selection {ph['select']:.2f} s, "
            f"schedule {ph['schedule']:.2f} s",
            f"  {res['lost_messages']:,} of {res['messages']:,} messages lost; every agent "
            f"shifts from k = {res['all_shift_from']} (T_max = {res['T_max']}, under tau_bar "
            f"{res['T_max_bound']}), then {res['later_full_steps']} steps with a full step "
            "(messages beyond the bound)",
            f"  medians of {res['repeats']} paired runs; peak memory {res['peak_rss_mib']:.0f} "
            "MiB; measured on a shared machine: timings are noisy, re-measure on a quiet one",
        ]
    )


# --------------------------------------------------------------------------- from a file


def _scenario_signature(sc: Scenario) -> str:
    """A hash of every number of a scenario (not its name or steps): same scenario, same hash."""
    import hashlib

    h = hashlib.sha256()
    for M in (sc.exosystem.S, sc.exosystem.F, sc.exosystem.v0):
        h.update(np.ascontiguousarray(M, dtype=float).tobytes())
    for ag in sc.agents:
        for M_i in (ag.A, ag.B, ag.C, ag.K, ag.L, ag.x0, ag.xi0, ag.xhat0, ag.F):
            h.update(b"-" if M_i is None else np.ascontiguousarray(M_i, dtype=float).tobytes())
    edges = np.array([(e.source, e.target, e.delay, e.weight) for e in sc.edges], dtype=float)
    h.update(edges.tobytes())
    return h.hexdigest()[:16]


def _phase_worker(spec: dict[str, Any], import_seconds: float) -> dict[str, Any]:
    """One fresh process of :func:`run_from_file`: scenario (generated or loaded), design, run.

    ``spec["mode"]`` is ``"memory"`` (generate the scenario in the process, as the in-memory
    bench does) or ``"file"`` (``load_scenario(spec["path"])``); the run is the exact method
    in the batched engine without recorded predictions, as in :func:`run_bench`.
    """
    from predsync.scenario.files import load_scenario

    clock = time.perf_counter
    t0 = clock()
    if spec["mode"] == "memory":
        sc = _bench_scenario(
            spec["agents"],
            spec["depth"],
            spec["q"],
            spec["in_degree"],
            tuple(spec["delays"]),
            spec["seed"],
            spec["steps"],
        )
    else:
        sc = load_scenario(spec["path"])
    t1 = clock()
    rss_scenario = peak_rss_mib()
    des = design_scenario(sc)
    t2 = clock()
    rss_design = peak_rss_mib()
    net = analyze_network(sc.delays(), sc.q, sc.N)
    eng = BatchedEngine(prepare(sc, spec["steps"], design=des, analysis=net), "exact", "state")
    eng.run(record_predictions=False)
    t3 = clock()
    return {
        "mode": spec["mode"],
        "agents": sc.N,
        "edges": len(sc.edges),
        "distinct_models": len({id(a) for a in des.agents}),
        "signature": _scenario_signature(sc),
        "seconds": {
            "import": import_seconds,
            "scenario": t1 - t0,
            "design": t2 - t1,
            "run": t3 - t2,
            "whole": t3 - t0,
        },
        "peak_rss_mib": peak_rss_mib(),
        "rss_after_scenario_mib": rss_scenario,
        "rss_after_design_mib": rss_design,
    }


_WORKER = (
    "import time; t0 = time.perf_counter(); import predsync; t1 = time.perf_counter(); "
    "import json, sys; from predsync.bench.engines import _phase_worker; "
    "print(json.dumps(_phase_worker(json.loads(sys.argv[1]), t1 - t0)))"
)


def _fresh_process(argv: list[str]) -> tuple[float, float, str, float]:
    """Run ``argv`` in a new process: wall seconds, its peak RSS in MiB, its stdout, and its
    CPU seconds (user + system: on a shared machine, steadier than the wall time)."""
    import os
    import subprocess
    import tempfile

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        _, status, usage = os.wait4(proc.pid, 0)
        secs = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        text, errs = out.read().decode(), err.read().decode()
    if proc.returncode != 0:
        last = (errs.strip().splitlines() or ["(no message)"])[-1]
        raise PredsyncError(f"bench --from-file: {' '.join(argv[:4])} ... failed: {last}")
    return secs, usage.ru_maxrss / 1024.0, text, usage.ru_utime + usage.ru_stime


def run_from_file(
    agents: int = 10_000,
    depth: int = 20,
    steps: int = 1000,
    q: int = 4,
    in_degree: float = 3.0,
    delays: tuple[int, int] = (1, 10),
    seed: int = 0,
    repeats: int = 3,
    keep_file: str | None = None,
    cli_run: bool = True,
    log=None,
) -> dict[str, Any]:
    """The path a user takes, each command in a fresh process, against the in-memory bench.

    1. ``predsync generate layered ... --out FILE.toml`` (generate, design, write);
    2. ``repeats`` times, alternating: a fresh process that generates the scenario in memory,
       designs it and runs the exact method (what :func:`run_bench` times), and a fresh
       process that does the same from ``load_scenario(FILE)``; each phase is timed, and the
       peak resident memory of each process is read;
    3. with ``cli_run``, ``repeats`` times: ``predsync run FILE --method exact --steps K
       --json`` as a user types it (a fresh process: import, load, design, run, the
       certificate, the JSON summary; it records the outputs and tests the certificate during
       the run), against the in-memory process: ``ratio_cli_time``, ``ratio_cli_cpu`` (CPU
       seconds, user + system), ``ratio_cli_memory``.

    Returns
    -------
    dict
        ``generate`` (seconds, peak_rss_mib, file_mib), ``in_memory`` and ``from_file``
        (median ``seconds`` per phase, ``peak_rss_mib``, ``runs``), ``cli_run`` (or ``None``:
        median ``seconds``, ``cpu_seconds``, ``peak_rss_mib`` of the fresh processes, each in
        ``runs``),
        ``same_scenario``, ``ratio_time`` and ``ratio_memory`` (from file / in memory, whole:
        import + scenario + design + run), ``ratio_run`` (the run alone).
    """
    import json
    import os
    import sys
    import tempfile

    say = log or (lambda *_: None)
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="predsync-bench-") as tmp:
        path = keep_file or os.path.join(tmp, f"bench-N{agents}.toml")
        gen_argv = [py, "-m", "predsync", "generate", "layered", "--agents", str(agents),
                    "--depth", str(depth), "--in-degree", repr(in_degree),
                    "--delays", f"{delays[0]}:{delays[1]}", "--q", str(q), "--seed", str(seed),
                    "--steps", str(steps), "--out", path, "--json"]  # fmt: skip
        g_secs, g_rss, g_out, _ = _fresh_process(gen_argv)
        gen = json.loads(g_out)
        file_mib = os.path.getsize(path) / 2**20
        say(f"predsync generate: {g_secs:.2f} s, {g_rss:.0f} MiB, wrote {file_mib:.1f} MiB")
        base = {"agents": agents, "depth": depth, "q": q, "in_degree": in_degree,
                "delays": list(delays), "seed": int(gen["seed"]), "steps": steps}  # fmt: skip
        runs: dict[str, list[dict]] = {"memory": [], "file": []}
        for rep in range(repeats):
            for mode in ("memory", "file"):
                spec = dict(base, mode=mode, path=path)
                secs, rss, w_out, cpu = _fresh_process([py, "-c", _WORKER, json.dumps(spec)])
                res = json.loads(w_out)
                res["process_seconds"] = secs
                res["process_cpu_seconds"] = cpu
                runs[mode].append(res)
                s = res["seconds"]
                say(
                    f"repeat {rep + 1}/{repeats} {'in memory' if mode == 'memory' else 'from file'}"
                    f": scenario {s['scenario']:.2f} s, design {s['design']:.2f} s, "
                    f"run {s['run']:.2f} s, peak {res['peak_rss_mib']:.0f} MiB"
                )
        cli = None
        if cli_run:
            argv = [py, "-m", "predsync", "run", path, "--method", "exact",
                    "--steps", str(steps), "--json"]  # fmt: skip
            cli_runs = []
            for rep in range(repeats):
                c_secs, c_rss, _, c_cpu = _fresh_process(argv)
                cli_runs.append({"seconds": c_secs, "peak_rss_mib": c_rss, "cpu_seconds": c_cpu})
                say(f"repeat {rep + 1}/{repeats} predsync run FILE --json: {c_secs:.2f} s "
                    f"(CPU {c_cpu:.2f} s), {c_rss:.0f} MiB")  # fmt: skip
            cli = {
                "seconds": statistics.median(r["seconds"] for r in cli_runs),
                "cpu_seconds": statistics.median(r["cpu_seconds"] for r in cli_runs),
                "peak_rss_mib": statistics.median(r["peak_rss_mib"] for r in cli_runs),
                "argv": ["predsync", *argv[3:]],
                "runs": cli_runs,
            }

    def med(mode: str) -> dict[str, Any]:
        rs = runs[mode]
        keys = rs[0]["seconds"].keys()
        return {
            "seconds": {k: statistics.median(r["seconds"][k] for r in rs) for k in keys},
            "process_seconds": statistics.median(r["process_seconds"] for r in rs),
            "process_cpu_seconds": statistics.median(r["process_cpu_seconds"] for r in rs),
            "peak_rss_mib": statistics.median(r["peak_rss_mib"] for r in rs),
            "distinct_models": rs[0]["distinct_models"],
            "runs": rs,
        }

    mem, fil = med("memory"), med("file")

    def whole(m: dict) -> float:
        s = m["seconds"]
        return s["import"] + s["whole"]

    out: dict[str, Any] = {
        "agents": agents,
        "edges": runs["file"][0]["edges"],
        "depth": depth,
        "q": q,
        "steps": steps,
        "mean_in_degree": in_degree,
        "delays": list(delays),
        "repeats": repeats,
        "generate": {
            "seconds": g_secs,
            "peak_rss_mib": g_rss,
            "file_mib": file_mib,
            "seed": int(gen["seed"]),
        },  # fmt: skip
        "in_memory": mem,
        "from_file": fil,
        "cli_run": cli,
        "same_scenario": runs["memory"][0]["signature"] == runs["file"][0]["signature"],
        "ratio_time": whole(fil) / whole(mem),
        "ratio_run": fil["seconds"]["run"] / mem["seconds"]["run"],
        "ratio_memory": fil["peak_rss_mib"] / mem["peak_rss_mib"],
    }
    if cli is not None:
        out["ratio_cli_time"] = cli["seconds"] / mem["process_seconds"]
        out["ratio_cli_cpu"] = cli["cpu_seconds"] / mem["process_cpu_seconds"]
        out["ratio_cli_memory"] = cli["peak_rss_mib"] / mem["peak_rss_mib"]
    return out


# --------------------------------------------------------------------------- the peer


def run_peer(
    sizes: tuple[int, ...] = (10, 50, 200),
    steps: int = 200,
    q: int = 2,
    in_degree: float = 2.0,
    delays: tuple[int, int] = (1, 3),
    seed: int = 0,
    repeats: int = 3,
    limit: float | None = None,
    log=None,
) -> dict[str, Any]:
    """The exact method against the peer a control engineer would write
    (:mod:`predsync.bench.peer`).

    For every ``N`` in ``sizes``: a random layered scenario (depth ``round(sqrt(N))``), its
    design, and the closed loop of the exact method simulated twice: by predsync's batched
    engine (median of ``repeats``) and by python-control (``control.ss`` of the augmented
    system with explicit delay lines, ``control.initial_response``; building the system is
    timed apart). The trajectories ``v, xi, x, u, e`` are compared.

    Returns
    -------
    dict
        ``rows``: per ``N`` the edges, ``augmented_states``, ``dense_mib``, seconds
        (``peer_build``, ``peer_simulate``, ``predsync``), ``ratio`` (peer build + simulate over
        predsync) and ``max_rel_diff``; ``control_import_seconds``.
    """
    from predsync.bench.peer import augmented_system, simulate_peer
    from predsync.core.limits import check_bytes, format_bytes
    from predsync.simulation.simulate import simulate

    say = log or (lambda *_: None)
    t0 = time.perf_counter()
    import control  # noqa: F401 - its import (scipy.signal, matplotlib) is timed apart

    imp = time.perf_counter() - t0
    rows = []
    for N in sizes:
        depth = max(1, min(N, round(np.sqrt(N))))
        sc = random_scenario(
            N=N, depth=depth, mean_in_degree=in_degree, delay_range=delays, q=q, p=1,
            steps=steps, seed=seed, name=f"peer-N{N}",
        )  # fmt: skip
        des = design_scenario(sc)
        tb, aug = _time(lambda sc=sc, des=des: augmented_system(sc, des, "exact", "state"))
        need = 3 * aug.dense_bytes() + 8 * (steps + 1) * (aug.n_states + aug.C.shape[0])
        check_bytes(
            need,
            f"bench --peer control: N = {N}: the augmented system ({aug.n_states} states, "
            "dense for python-control)",
            limit=limit,
            hint="use smaller --peer-sizes, --q or --delays",
        )
        ts, peer = _time(lambda aug=aug: simulate_peer(aug, steps))
        del aug
        ours = []
        for _ in range(max(1, repeats)):
            secs, res = _time(
                lambda sc=sc, des=des: simulate(
                    sc, method="exact", steps=steps, design=des, record_predictions=False
                )
            )
            ours.append(secs)
        scale = max(1.0, float(np.abs(res.xi).max()), float(np.abs(res.v).max()))
        diff = max(
            float(np.abs(peer["v"] - res.v).max()),
            float(np.abs(peer["xi"] - res.xi).max()),
            max(float(np.abs(a - b).max()) for a, b in zip(peer["x"], res.x, strict=True)),
            max(float(np.abs(a - b).max()) for a, b in zip(peer["u"], res.u, strict=True)),
            float(np.abs(peer["e"] - res.e).max()),
        )
        n_states = peer["z"].shape[1]
        row = {
            "agents": N,
            "depth": depth,
            "edges": len(sc.edges),
            "augmented_states": n_states,
            "dense_mib": 8 * n_states * n_states / 2**20,
            "seconds": {
                "peer_build": tb,
                "peer_simulate": ts,
                "predsync": statistics.median(ours),
            },
            "max_rel_diff": diff / scale,
        }
        row["ratio"] = (tb + ts) / row["seconds"]["predsync"]
        rows.append(row)
        say(
            f"N = {N}: {n_states} augmented states ({format_bytes(8 * n_states**2)} dense), "
            f"python-control {tb + ts:.2f} s, predsync {row['seconds']['predsync']:.3f} s"
        )
        del peer
    return {
        "steps": steps,
        "q": q,
        "mean_in_degree": in_degree,
        "delays": list(delays),
        "seed": seed,
        "control_import_seconds": imp,
        "rows": rows,
    }
