"""Benchmarks of the batched engine (issue 5): the floor, the exact method, the literal paper.

:func:`run_bench` runs, in one process on one generated scenario
(:func:`predsync.generate.random_scenario`,
layered DAG):

* the delay-free observer in the batched engine (the floor: nothing simulates the delayed
  network for less),
* the exact method in the batched engine with the steady-phase shortcut (design.md F3),
* the same with full recomputation at every step (``recompute="always"``),

and, on a smaller generated scenario, the reference node engine, the exact batched engine and
:func:`literal_exact`, a literal per-edge, per-window evaluation of eqs. (19)-(21) with
matrix powers. Times are medians over repeats; the delay-free and exact runs alternate so
that their ratio is measured side by side on a noisy machine.
"""

from __future__ import annotations

import resource
import statistics
import time
from typing import Any

import numpy as np

from predsync.analysis import analyze_network
from predsync.design import design as design_scenario
from predsync.engines.batched import BatchedEngine
from predsync.generate import random_scenario
from predsync.model import Scenario

__all__ = ["literal_exact", "peak_rss_mib", "run_bench"]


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
    >>> from predsync.scenarios import paper_example
    >>> from predsync.design import design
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
    it = range(K + 1)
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
    repeats: int = 3,
    literal_agents: int = 30,
    literal_steps: int | None = None,
    seed: int = 0,
    recompute_repeats: int = 1,
    skip_recompute: bool = False,
    reference: bool = True,
    progress: bool = True,
    log=None,
) -> dict[str, Any]:
    """Run the benchmark of issue 5 and return the numbers (see module docstring).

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
    sc = random_scenario(
        N=agents,
        depth=depth,
        mean_in_degree=in_degree,
        delay_range=delays,
        q=q,
        p=1,
        steps=steps,
        seed=seed,
        name=f"bench-N{agents}",
    )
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
    eng_probe = BatchedEngine(sc, des, "exact", "state", analysis=net)
    T_N = int(eng_probe.T.max())
    res["T_N"] = T_N
    res["H_max"] = int(eng_probe.Hmax)
    del eng_probe
    df_runs, ex_runs, df_steady, ex_steady = [], [], [], []
    for rep in range(repeats):
        for method in ("delay-free", "exact"):
            t_start = time.perf_counter()  # whole run: engine set-up and all steps
            eng = BatchedEngine(sc, des, method, "state", analysis=net)
            eng.run(steps, record_predictions=False, progress=progress)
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
    seconds: dict[str, float | None] = {
        "delay_free": statistics.median(df_runs),
        "exact": statistics.median(ex_runs),
    }
    if skip_recompute:
        seconds["exact_recompute"] = None
    else:
        rc = []
        for _ in range(recompute_repeats):
            eng = BatchedEngine(sc, des, "exact", "state", recompute="always")
            secs, _ = _time(
                lambda eng=eng: eng.run(steps, record_predictions=False, progress=progress)
            )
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
    res["ratio_exact_to_delay_free"] = seconds["exact"] / seconds["delay_free"]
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
    small = random_scenario(
        N=literal_agents,
        depth=ldepth,
        mean_in_degree=in_degree,
        delay_range=delays,
        q=q,
        p=1,
        steps=lsteps,
        seed=seed + 1,
        name=f"bench-small-N{literal_agents}",
    )
    sdes = design_scenario(small)
    from predsync.engines.reference import run_reference

    ex_small = []
    for _ in range(max(3, repeats)):
        eng = BatchedEngine(small, sdes, "exact", "state")
        secs, out_b = _time(lambda eng=eng: eng.run(lsteps, record_predictions=False))
        ex_small.append(secs)
    ref_s, out_r = _time(
        lambda: run_reference(small, sdes, "exact", "state", lsteps, progress=progress)
    )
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
