"""``predsync.analyze(scenario)``: everything before k = 0, as a report object.

Checks Assumptions 1-3 and Lemma 2, designs the gains that are not given, tests the
well-posedness of every agent's regulation problem (docs/time.md#well-posedness), and
reports the graph numbers of Definition 1, Lemma 1 and Table 1 -- under a real network
(docs/networks.md) computed with the design bounds ``tau_bar``, with the channels, the
steady-phase load of the loss-tolerant shift register and which guarantee the design gives.
:func:`analyze` returns an :class:`AnalysisReport`: its text (``str(report)``) is what
``predsync analyze`` prints, its ``_repr_html_`` the notebook view, and ``report.data`` (or
``report[key]``) the plain JSON-able numbers of ``predsync analyze --json``.

Examples
--------
>>> from predsync.scenario.builtin import paper_example
>>> rep = analyze(paper_example())
>>> rep["T"]["4"], rep["beta"], str(rep).splitlines()[0]
(27, 0.25, "scenario 'paper-example'")
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["AnalysisReport", "analyze", "analyze_scenario", "format_report", "network_report"]


def _check_agents(sc) -> list[dict]:
    """Per-agent Assumption 2 results (PBH), recorded before the design may refuse."""
    from predsync.theory.design import is_detectable, is_stabilizable

    return [
        {
            "agent": i,
            "stabilizable": bool(is_stabilizable(ag.A, ag.B)),
            "detectable": bool(is_detectable(ag.C, ag.A)),
        }
        for i, ag in enumerate(sc.agents, 1)
    ]


def _paths_reach_last_agent(delays: dict, N: int) -> bool:
    """Whether every node's every path extends to agent N (Definition 1 applies as written)."""
    out: dict[int, set[int]] = {}
    for j, i in delays:
        out.setdefault(j, set()).add(i)
    # every sink must be agent N: then every maximal path ends at N
    return all(n == N or out.get(n) for n in range(N + 1))


def _clean(x: float) -> float:
    return 0.0 if abs(x) < 1e-12 else float(x)


def analyze_scenario(
    sc,
    *,
    source: str | None = None,
    strict: bool = False,
    gain_convention: str = "predsync",
    design: Any = None,
) -> dict[str, Any]:
    """Everything ``predsync analyze`` reports, as plain JSON-able data.

    ``gain_convention="control"`` reports ``K`` in python-control's sign (``u = -K x``, what
    ``control.dlqr`` returns) instead of the paper's (``u = K x``); ``strict`` refuses an
    ill-posed problem (:func:`predsync.theory.design.design`); ``design`` reuses a design.

    Raises :class:`~predsync.core.errors.ScenarioError` for a cyclic graph and
    :class:`~predsync.core.errors.DesignError` when an assumption fails.

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> rep = analyze_scenario(paper_example())
    >>> rep["w"], rep["T"]
    ({'1': 21, '2': 9, '3': 11, '4': 0}, {'1': 4, '2': 10, '3': 15, '4': 27})
    >>> rep["comm_load"]["C_max"], rep["beta"], round(rep["rho"], 12)
    (114, 0.25, 0.75)
    """
    from predsync.core.errors import PredsyncError
    from predsync.core.vocabulary import GAIN_CONVENTIONS, check_choice
    from predsync.scenario.checks import validate
    from predsync.theory import wellposed as wp
    from predsync.theory.analysis import longest_path_edges, scenario_analysis
    from predsync.theory.design import choose_beta
    from predsync.theory.design import design as make_design

    check_choice(gain_convention, GAIN_CONVENTIONS, "gain_convention")
    sign = -1.0 if gain_convention == "control" else 1.0
    sc = validate(sc)
    delays = sc.delays()
    net = scenario_analysis(sc)
    checks = _check_agents(sc)
    des = make_design(sc, strict=strict) if design is None else design
    if strict and des.warnings:
        raise PredsyncError(f"{des.warnings[0]} (refused: strict)")
    agents = [str(i) for i in range(1, sc.N + 1)]
    load = net.load
    bounds = net.bounds or delays
    tau_max = max(bounds.values())
    rng = des.beta_range
    return {
        "scenario": sc.name,
        "source": source,
        "N": sc.N,
        "q": sc.q,
        "p": sc.p,
        "steps": sc.steps,
        "edges": [f"{e.source}->{e.target}" for e in sc.edges],
        "delays": {f"{j}->{i}": tau for (j, i), tau in sorted(delays.items())},
        "weights": {f"{j}->{i}": a for (j, i), a in sorted(sc.weights().items())},
        "order": net.order,
        "layers": {str(n): lay for n, lay in net.layer.items()},
        "w": {a: net.w[int(a)] for a in agents},
        "T": {a: net.T[int(a)] for a in agents},
        "H": {str(n): h for n, h in net.H.items()},
        "windows": {f"{j}->{i}": s for (j, i), s in net.windows.items()},
        "bounds": {f"{j}->{i}": tb for (j, i), tb in sorted(bounds.items())},
        "network": network_report(sc),
        "in_degree": {a: net.in_degree[int(a)] for a in agents},
        "weighted_in_degree": {a: float(d) for a, d in zip(agents, des.in_degree, strict=True)},
        "comm_load": {
            "full_window_arrays": load["full_window_arrays"],
            "C_max": load["C_max"],
            "C_bound": load["C_bound"],
            "shift_register": load["shift_register"],
            "tau_max": tau_max,
            "L_max": longest_path_edges(bounds),
            "received": {str(n): v for n, v in load["received"].items()},
            "sent": {str(n): v for n, v in load["sent"].items()},
        },
        "beta": des.beta,
        "beta_given": des.beta_given,
        "beta_best": choose_beta(des.in_degree),
        # rho(S) = 1 up to rounding puts the lower end at about -1e-17: show it as 0
        "beta_range": None if rng is None else [_clean(rng[0]), _clean(rng[1])],
        "rho_S": des.rho_S,
        "rho_coupling": des.rho_coupling,
        "rho": des.rho,
        "controller": sc.protocol.controller,
        "gain_method": sc.protocol.gain_method,
        "gain_convention": gain_convention,
        "gains": {
            a: {
                "K": (sign * ad.K).tolist(),
                "K_xi": ad.K_xi.tolist(),
                "L": ad.L.tolist(),
                "K_given": ad.K_given,
                "L_given": ad.L_given,
                "method": ad.method,
                "observer_method": ad.observer_method,
            }
            for a, ad in zip(agents, des.agents, strict=True)
        },
        "time": _time_report(sc),
        "checks": {
            "dag": True,
            "every_path_reaches_agent_N": _paths_reach_last_agent(delays, sc.N),
            "agents": {
                str(c["agent"]): {
                    "stabilizable": c["stabilizable"],
                    "detectable": c["detectable"],
                    "regulator_residual": ad.regulator_residual,
                    "rho_A_plus_BK": ad.rho_closed_loop,
                    "rho_A_minus_LC": ad.rho_observer,
                    "regulator_condition": ad.regulator_condition,
                    **_continuous_report(des.continuous.get(c["agent"])),
                }
                for c, ad in zip(checks, des.agents, strict=True)
            },
            "lemma2": des.rho < 1.0,
            "wellposed": {
                "cond_warn": wp.COND_WARN,
                "cond_refuse": wp.COND_REFUSE,
                "zero_rtol": wp.ZERO_RTOL,
                "rank_rtol": wp.RANK_RTOL,
            },
        },
        "warnings": list(des.warnings),
        "plants": _plants_report(sc),
    }


def _plants_report(sc) -> dict[str, dict[str, Any]]:
    """The agents whose plant is not the model (docs/engine.md#plants): their ``plant`` keys."""
    out = {}
    for i, ag in enumerate(sc.agents, 1):
        if ag.plant is not None:
            out[str(i)] = {
                k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in ag.plant.given().items()
            }
    return out


def _continuous_report(chk: Any) -> dict[str, Any]:
    """A continuous agent's :class:`~predsync.theory.wellposed.ContinuousCheck` as data."""
    if chk is None:
        return {}
    from predsync.theory.wellposed import format_complex

    return {
        "continuous": {
            "modes": [format_complex(z, 6) for z in chk.modes],
            "zeros": [format_complex(z, 6) for z in chk.zeros],
            "blocking": [
                {"zero": format_complex(z, 6), "eigenvalue": format_complex(lam, 6), "distance": d}
                for z, lam, d in chk.blocking
            ],
            "rosenbrock_min_sv": chk.min_sv,
            "condition": chk.condition,
            "ill_posed": chk.ill_posed,
        }
    }


def network_report(sc) -> dict[str, Any]:
    """The channels and the guarantee the design gives (docs/networks.md), as data.

    Per edge: the resolved channel keys, ``tau_bar`` and ``losses_tolerated`` (consecutive
    lost messages after which the freshest one is still within the bound; ``None``: not
    even without losses). ``guarantee``: one line.

    Examples
    --------
    >>> from dataclasses import replace
    >>> from predsync.scenario.channels import Channel, Network
    >>> from predsync.scenario.builtin import paper_example
    >>> net = Network(defaults=Channel(jitter=2, loss=0.1, margin=1))
    >>> sc = replace(paper_example(), network=net)
    >>> rep = network_report(sc)
    >>> rep["edges"]["0->1"]["bound"], rep["edges"]["0->1"]["losses_tolerated"]
    (7, 1)
    >>> print(rep["guarantee"])  # doctest: +NORMALIZE_WHITESPACE
    exact from T_i(tau_bar) with no fill (Lemma 1, docs/networks.md) whenever no edge loses
    more than 1 message in a row (loss 0.1 per message on 7 edges)
    """
    from predsync.scenario.channels import clock_drifts, clock_offsets, edge_channels, is_ideal

    chans = edge_channels(sc)
    offsets = clock_offsets(sc)
    edges = {}
    for e, ch in zip(sc.edges, chans, strict=True):
        row: dict[str, Any] = {
            "delay": ch.delay,
            "jitter": ch.jitter,
            "loss": ch.loss,
            "burst": None if ch.burst is None else [ch.burst.p_good_to_bad, ch.burst.p_bad_to_good],
            "true_delay": ch.true_delay,
            "margin": ch.margin,
            "bound": ch.bound,
            "losses_tolerated": ch.losses_tolerated,
        }
        edges[f"{e.source}->{e.target}"] = row
        lat = ch.latency
        if lat is not None:  # drawn in seconds (docs/time.md#physical-channels)
            row["latency_s"] = {
                "law": lat.kind,
                **{
                    k: lat.quantile(q)
                    for k, q in (("min", 0.0), ("p50", 0.5), ("p99", 0.99), ("max", 1.0))
                },  # fmt: skip
                "bound_quantile": ch.bound_quantile,
                "beyond_bound": ch.beyond_bound,
            }
    pr = sc.protocol
    drifts = clock_drifts(sc)
    clock = getattr(pr, "clock", "trusted")
    horizons = getattr(pr, "horizons", "fixed")
    out: dict[str, Any] = {
        "seed": 0 if sc.network is None else sc.network.seed,
        "receive": pr.receive,
        "send": pr.send,
        "clock": clock,
        "horizons": horizons,
        "ideal": is_ideal(sc) and clock == "trusted" and horizons == "fixed",
        "clock_offsets": {str(i): int(c) for i, c in enumerate(offsets) if c},
        "clock_drifts": {str(i): float(d) for i, d in enumerate(drifts) if d},
        "route_changes": {
            f"{e.source}->{e.target}": [{"step": st, "delay": b} for st, b in ch.changes]
            for e, ch in zip(sc.edges, chans, strict=True)
            if ch.changes
        },
        "edges": edges,
    }
    out["guarantee"] = design_guarantee(sc, chans, offsets, drifts, out["ideal"])
    return out


def design_guarantee(sc, chans, offsets, drifts, ideal: bool) -> str:
    """The guarantee a design gives, in the sentence ``predsync run`` prints when a run had
    it (:data:`predsync.theory.certificate.GUARANTEE`), and its condition; or
    ``"none: ..."`` and why."""
    from predsync.theory.certificate import GUARANTEE

    pr = sc.protocol
    labels = [f"{e.source}->{e.target}" for e in sc.edges]
    clock = getattr(pr, "clock", "trusted")
    adaptive = getattr(pr, "horizons", "fixed") == "adaptive"
    lossy = [n for n, ch in enumerate(chans) if ch.loss > 0 or ch.burst]
    late = [n for n, ch in enumerate(chans) if ch.losses_tolerated is None]
    moved = [
        (n, st, b) for n, ch in enumerate(chans) for st, b in ch.changes if b + ch.jitter > ch.bound
    ]
    if ideal:
        return f"{GUARANTEE} on every realization: the paper's network"
    if pr.receive == "nominal":
        text = (
            "none: receive nominal reads no stamps: every message is read as tau old, "
            "whatever its real age"
        )
        if offsets.any() or drifts.any():
            text += (
                " (it ignores the clock offsets only because it ignores every message's age: "
                "that is not robustness)"
            )
        return text
    if clock == "trusted" and offsets.any():
        return (
            "none: clock offsets bias the ages the agents compute (clock = "
            '"estimate" aligns the counters from the traffic)'
        )
    if clock == "trusted" and drifts.any():
        who = ", ".join(str(i) for i in range(1, len(drifts)) if drifts[i])
        return f'none: the counters of agents {who} drift (clock = "estimate" tracks them)'
    if late:
        n = late[0]
        ch = chans[n]
        return (
            f"none on {len(late)} edge{'s' if len(late) > 1 else ''}: {labels[n]} has "
            f"{'true_delay' if ch.true_delay is not None else 'delay'} + jitter = "
            f"{ch.base + ch.jitter} > tau_bar = {ch.bound}"
        )
    if lossy:
        tols = [chans[n].losses_tolerated for n in lossy]
        tol = min(t for t in tols if t is not None)  # all of them: no edge is late here
        losses = sorted({chans[n].loss for n in lossy})
        what = ", ".join(f"{p:g}" for p in losses)
        burst = any(chans[n].burst for n in lossy)
        how = f"loss {what} per message on {len(lossy)} edges{', bursts' if burst else ''}"
        if tol == 0:
            text = (
                f"{GUARANTEE} while no message is lost ({how}): a bound of delay + jitter "
                "tolerates no loss; margin = L tolerates L in a row"
            )
        else:
            text = (
                f"{GUARANTEE} whenever no edge loses more than {tol} message"
                f"{'s' if tol != 1 else ''} in a row ({how})"
            )
    else:
        text = f"{GUARANTEE} on every realization (no loss, jitter within the bound)"
    if moved:
        n, st, b = moved[0]
        change = (
            f"{labels[n]} delivers after {b} + jitter {chans[n].jitter} > tau_bar = "
            f"{chans[n].bound} from k = {st}"
        )
        if adaptive:
            text = (
                f"{text} until the route change ({change}); then exact again once the receivers "
                "have raised their bounds (horizons adaptive: by t_R + T'_i, "
                "docs/networks.md#horizons-re-planned-online)"
            )
        else:
            text = (
                f'{text} only until the route change: {change} (horizons = "adaptive" '
                "re-plans the bound online)"
            )
    if clock == "estimate":
        text += (
            ', with the counters aligned from the traffic (clock = "estimate"; without jitter '
            "agent i's by the shortest path from node 0 in nominal delays: from T_i, "
            "docs/networks.md#aligned-step-counters)"
        )
    return text


def _time_report(sc) -> dict[str, Any]:
    """``dt``, the delays in seconds, the continuous models and their discretizations, and
    the agents' own reference maps ``F_i`` (docs/time.md)."""
    dt = sc.dt
    exo = sc.exosystem
    return {
        "dt": dt,
        "delays_s": None
        if dt is None
        else {f"{e.source}->{e.target}": e.delay * dt for e in sc.edges},
        "exosystem": None
        if exo.S_c is None
        else {"S_c": exo.S_c.tolist(), "S": exo.S.tolist(), "method": "expm(S_c dt)"},
        "agents": {
            str(i): {
                "A_c": ag.A_c.tolist(),
                "B_c": ag.B_c.tolist(),
                "A": ag.A.tolist(),
                "B": ag.B.tolist(),
                "method": "zero-order hold",
            }
            for i, ag in enumerate(sc.agents, 1)
            if ag.A_c is not None
        },
        "reference_maps": {
            str(i): ag.F.tolist() for i, ag in enumerate(sc.agents, 1) if ag.F is not None
        },
        "names": {str(i): ag.name for i, ag in enumerate(sc.agents, 1) if ag.name is not None},
    }


def _time_lines(rep: dict[str, Any]) -> list[str]:
    t = rep.get("time") or {}
    if t.get("dt") is None and not t.get("reference_maps"):
        return []
    out = []
    if t.get("dt") is not None:
        dt = t["dt"]
        out.append("Time (docs/time.md)")
        t_max = max(rep["T"].values())
        nw = rep.get("network") or {"ideal": True}
        span = f"  dt = {dt:g} s: K = {rep['steps']} steps = {rep['steps'] * dt:.6g} s; "
        if nw["ideal"]:
            out.append(f"{span}every prediction exact from t = max T_i dt = {t_max * dt:.6g} s")
        elif nw.get("guarantee", "").startswith("none"):
            out.append(
                f"{span}max T_i dt = {t_max * dt:.6g} s, but no guarantee that the predictions "
                "are exact from then (Network, below)"
            )
        else:
            out.append(
                f"{span}every prediction exact from t = max T_i dt = {t_max * dt:.6g} s where "
                "the guarantee holds (Network, below)"
            )
        if t["exosystem"] is not None:
            out.append("  exosystem: given in continuous time, discretized S = expm(S_c dt):")
            out.extend(_mat_lines("S_c", t["exosystem"]["S_c"]))
            out.extend(_mat_lines("S", t["exosystem"]["S"]))
        names = t.get("names", {})
        for a, m in t["agents"].items():
            label = f" ({names[a]})" if a in names else ""
            out.append(
                f"  agent {a}{label}: given in continuous time, discretized by zero-order hold "
                "(A = expm(A_c dt), B = int_0^dt expm(A_c s) ds B_c):"
            )
            for key in ("A_c", "B_c", "A", "B"):
                out.extend(_mat_lines(key, m[key]))
        if t["exosystem"] is not None or t["agents"]:
            out.append("  every check and design below runs on the discretized models (A, B, S)")
    if t.get("reference_maps"):
        out.append("  own reference maps (e_i = C_i x_i + F_i v; the others use exosystem.F):")
        for a, F in t["reference_maps"].items():
            out.append(f"    F_{a} = {_mat(F)}")
    out.append("")
    return out


def _mat_lines(name: str, M) -> list[str]:
    """``    name = [...]`` on one line, or one row per line when that is too long to read."""
    one = f"    {name:<3} = {_mat(M)}"
    if len(one) <= 100:
        return [one]
    rows = [_mat([r]) for r in np.atleast_2d(np.asarray(M, dtype=float))]
    pad = " " * (8 + max(3, len(name)))
    return (
        [f"    {name:<3} = [{rows[0]},"]
        + [f"{pad}{r}," for r in rows[1:-1]]
        + [f"{pad}{rows[-1]}]"]
    )


def _num(x: float) -> str:
    if x == 0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-4:
        return f"{x:.4e}"
    return f"{x:.4f}"


def _mat(M) -> str:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    rows = ["[" + ", ".join(_num(x) for x in r) + "]" for r in M]
    return rows[0] if len(rows) == 1 else "[" + ", ".join(rows) + "]"


def format_report(rep: dict[str, Any]) -> str:
    """The text report of :func:`analyze_scenario` output."""
    out: list[str] = []
    add = out.append
    N = rep["N"]
    src = f" ({rep['source']})" if rep.get("source") else ""
    add(f"scenario {rep['scenario']!r}{src}")
    add(
        f"  N = {N} agents, q = {rep['q']}, p = {rep['p']}, |E| = {len(rep['edges'])} edges, "
        f"K = {rep['steps']} steps; node 0 is the exosystem, agents are 1..{N}"
    )
    add("")
    out.extend(_time_lines(rep))
    add("Graph (Assumption 1: a DAG)")
    add("  topological order: " + " ".join(str(n) for n in rep["order"]))
    by_layer: dict[int, list[str]] = {}
    for n, lay in rep["layers"].items():
        by_layer.setdefault(lay, []).append(n)
    add("  layers: " + "; ".join(f"{k}: {' '.join(v)}" for k, v in sorted(by_layer.items())))
    add("")
    nw = rep.get("network") or {"ideal": True}
    if not nw["ideal"]:
        add("Network (docs/networks.md): channels, design bounds tau_bar, guarantee")
        add(f"  receive {nw['receive']}, send {nw['send']}, seed {nw['seed']}")
        add(
            "  edge       delay  jitter  loss   burst        true_delay  margin  tau_bar  tolerates"
        )
        for lb, ch in nw["edges"].items():
            j, i = lb.split("->")
            burst = "-" if ch["burst"] is None else f"{ch['burst'][0]:g}/{ch['burst'][1]:g}"
            td = "-" if ch["true_delay"] is None else ch["true_delay"]
            tol = ch["losses_tolerated"]
            tol = "beyond" if tol is None else f"{tol} lost"
            add(
                f"  {j + ' -> ' + i:<9}  {ch['delay']:>5}  {ch['jitter']:>6}  {ch['loss']:<5g}  "
                f"{burst:<11}  {td!s:>10}  {ch['margin']:>6}  {ch['bound']:>7}  {tol:>9}"
            )
        drawn = {lb: ch["latency_s"] for lb, ch in nw["edges"].items() if "latency_s" in ch}
        if drawn:
            add(
                "  drawn in seconds (docs/time.md#physical-channels): used at the first sampling "
                "instant at or after arrival"
            )
            add("  edge       law          min ms   p50 ms   p99 ms   max ms  later than tau_bar")
            for lb, d in drawn.items():
                j, i = lb.split("->")
                how = f"{100 * d['beyond_bound']:.3g} %"
                if d["bound_quantile"] is not None:
                    how += f" (tau_bar at quantile {d['bound_quantile']:g})"
                add(
                    f"  {j + ' -> ' + i:<9}  {d['law']:<9}  "
                    + "  ".join(f"{1e3 * d[k]:>7.4g}" for k in ("min", "p50", "p99", "max"))
                    + f"  {how}"
                )
        if nw["clock_offsets"]:
            add(
                "  clock offsets: "
                + ", ".join(f"{a}: {c:+d}" for a, c in nw["clock_offsets"].items())
            )
        if nw.get("clock_drifts"):
            add(
                "  clock drifts: "
                + ", ".join(f"{a}: {d:+g} ppm" for a, d in nw["clock_drifts"].items())
            )
        if nw.get("clock", "trusted") != "trusted" or nw.get("horizons", "fixed") != "fixed":
            add(f"  clock {nw['clock']}, horizons {nw['horizons']} (docs/networks.md)")
        for lb, chg in (nw.get("route_changes") or {}).items():
            add(
                f"  route change {lb}: "
                + ", ".join(f"delay {c['delay']} from k = {c['step']}" for c in chg)
            )
        add(f"  guarantee: {nw['guarantee']}")
        add("")
    add("Horizons and exactness (Definition 1 on a general DAG, Lemma 1)")
    tau = "tau_bar" if not nw["ideal"] else "delays"
    add(f"  w_i = max over paths from i of (sum of {tau} - number of edges); T_i = max over")
    one = "tau_bar" if not nw["ideal"] else "delay"
    add(f"  paths 0 -> i of the sum of {tau}; H_i = max over out-edges (i, r) of ({one}")
    add("  + w_r): the prediction length i computes, w_i + 1 for a sender, 0 for a sink")
    add("  node  layer  d_i^-  d_i(weighted)   w_i   T_i   H_i")
    for n in [str(n) for n in range(N + 1)]:
        if n == "0":
            lay, h = rep["layers"][n], rep["H"][n]
            add(f"  {n:>4}  {lay:>5}  {0:>5}  {'-':>13}  {'-':>4}  {0:>4}  {h:>4}")
            continue
        add(
            f"  {n:>4}  {rep['layers'][n]:>5}  {rep['in_degree'][n]:>5}  "
            f"{rep['weighted_in_degree'][n]:>13g}  {rep['w'][n]:>4}  {rep['T'][n]:>4}  "
            f"{rep['H'][n]:>4}"
        )
    t_max = max(rep["T"].values())
    if nw["ideal"]:
        add(f"  every prediction is exact from k = max T_i = {t_max}")
    elif nw.get("guarantee", "").startswith("none"):
        add(f"  max T_i = {t_max}; no guarantee that the predictions are exact from then (Network)")
    else:
        add(f"  every prediction is exact from k = max T_i = {t_max} where the guarantee holds")
    add("")
    add("Windows per edge: P_{j,i} = {0..w_i} (eq. (15))")
    bnd = rep.get("bounds") or rep["delays"]
    secs = (rep.get("time") or {}).get("delays_s")
    head = "  edge       tau" + ("  (s)     " if secs is not None else "")
    if nw["ideal"]:
        add(head + "  weight  window")
    else:
        add(head + "  tau_bar  weight  window   message: Z_j(s, h), h = tau..tau_bar + w_i")
    for e, s in rep["windows"].items():
        j, i = e.split("->")
        lbl = f"{j} -> {i}"
        tau, a = rep["delays"][e], rep["weights"][e]
        n = bnd[e] - tau + s + 1
        arrays = f"{n} array{'s' if n > 1 else ''}"
        sec = "" if secs is None else f"  {secs[e]:<8.4g}"
        if nw["ideal"]:
            add(f"  {lbl:<9}  {tau:>3}{sec}  {a:>6g}  {{0..{s}}}  ({arrays})")
        else:
            win = f"{{0..{s}}}"
            add(
                f"  {lbl:<9}  {tau:>3}{sec}  {bnd[e]:>7}  {a:>6g}  {win:<8} "
                f"({arrays}, h = {tau}..{bnd[e] + s})"
            )
    add("")
    cl = rep["comm_load"]
    add(f"Communication load (Table 1): q-dimensional arrays per step (q = {rep['q']})")
    add("  node  received  sent")
    for n in [str(n) for n in range(N + 1)]:
        add(f"  {n:>4}  {cl['received'][n]:>8}  {cl['sent'][n]:>4}")
    add(f"  full-window arrays per step:          {cl['full_window_arrays']}")
    if nw["ideal"]:
        add(f"  C_max = q sum_i d_i^- (w_i + 1):      {cl['C_max']} scalars per step")
    else:
        add(f"  C_max = q sum_(j,i) (tau_bar - tau + w_i + 1): {cl['C_max']} scalars per step")
    add(
        f"  C_bound = q |E| (1 + (tau_max - 1) L_max): {cl['C_bound']} "
        f"(tau_max = {cl['tau_max']}, L_max = {cl['L_max']})"
    )
    if nw["ideal"]:
        add(f"  shift register after T_i (q |E|):     {cl['shift_register']} scalars per step")
    else:
        add(
            f"  shift register after T_i, tau_bar - tau + 1 entries per edge (send = shift): "
            f"{cl['shift_register']} scalars per step"
        )
    add("")
    add("Distributed observer (Lemma 2)")
    wid = ", ".join(f"{a}: {d:g}" for a, d in rep["weighted_in_degree"].items())
    add(f"  weighted in-degrees d_i = sum_j a_ij: {wid}")
    given = "given" if rep["beta_given"] else "chosen: 2 / (d_min + d_max)"
    add(f"  beta = {rep['beta']:g} ({given})")
    rng = rep["beta_range"]
    from predsync.theory.design import format_interval

    rng_txt = "empty" if rng is None else format_interval(rng[0], rng[1], digits=6)
    add(f"  admissible beta: {rng_txt}; best beta = 2 / (d_min + d_max) = {rep['beta_best']:.6g}")
    add(
        f"  rho = rho(S) * rho(I - beta (H + D_0)) = {rep['rho_S']:.6g} * "
        f"{rep['rho_coupling']:.6g} = {rep['rho']:.6g} < 1"
    )
    add("")
    control = rep.get("gain_convention") == "control"
    law = "-K_i x_i" if control else "K_i x_i"
    conv = "; K in python-control's sign, u = -K x" if control else ""
    add(f"Gains (u_i = {law} + K_xi_i xi_i; controller = {rep['controller']!r}{conv})")
    for a, g in rep["gains"].items():
        ck = rep["checks"]["agents"][a]
        kg = "given" if g["K_given"] else f"designed ({g.get('method', rep['gain_method'])})"
        lg = (
            "given"
            if g["L_given"]
            else f"designed ({g.get('observer_method', rep['gain_method'])}, dual)"
        )
        cl = "rho(A - B K)" if control else "rho(A + B K)"
        add(f"  agent {a}: K    = {_mat(g['K'])}  ({kg}; {cl} = {ck['rho_A_plus_BK']:.4f})")
        add(f"           K_xi = {_mat(g['K_xi'])}  (U - K X)")
        add(f"           L    = {_mat(g['L'])}  ({lg}; rho(A - L C) = {ck['rho_A_minus_LC']:.4f})")
    add("")
    plants = rep.get("plants") or {}
    if plants:
        add("Plants that are not the model (docs/engine.md#plants; the observers never see them)")
        names = (rep.get("time") or {}).get("names", {})
        for a, keys in plants.items():
            label = f" ({names[a]})" if a in names else ""
            what = ", ".join(
                f"{k} = {_mat(v) if isinstance(v, list) and v and isinstance(v[0], list) else v}"
                for k, v in keys.items()
            )
            add(f"  agent {a}{label}: {what}")
        add("")
    add("Assumption checks")
    add("  Assumption 1 (DAG): ok")
    ags = rep["checks"]["agents"]
    ok2 = all(c["stabilizable"] and c["detectable"] for c in ags.values())
    add(f"  Assumption 2 ((A_i, B_i) stabilizable, (C_i, A_i) detectable; PBH): "
        f"{'ok' if ok2 else 'FAILED'} for agents 1..{N}")  # fmt: skip
    res = max(c["regulator_residual"] for c in ags.values())
    conds = [c["regulator_condition"] for c in ags.values()]
    lim = rep["checks"]["wellposed"]
    warned = rep.get("warnings") or []
    state = "solvable, but ill-posed (below)" if warned else "ok"
    add(f"  Assumption 3 (regulator equations X S = A X + B U, 0 = C X + F): {state}, unique "
        f"solutions, max residual {res:.2e}")  # fmt: skip
    add(f"    condition numbers of (4): {min(conds):.3g}..{max(conds):.3g} (warned above "
        f"{lim['cond_warn']:.0e}, refused above {lim['cond_refuse']:.0e})")  # fmt: skip
    cont = {a: c["continuous"] for a, c in ags.items() if "continuous" in c}
    if cont:
        add(f"    continuous agents ({len(cont)}): the continuous-time regulator problem at the "
            "exosystem's modes "
            f"{', '.join(next(iter(cont.values()))['modes'])}:")  # fmt: skip
        for a, c in cont.items():
            if c["blocking"]:
                b = c["blocking"][0]
                what = (
                    f"transmission zero s = {b['zero']} at the mode {b['eigenvalue']}: no solution"
                )
            elif c["ill_posed"]:
                what = f"ill-conditioned (condition number {c['condition']:.3g})"
            else:
                what = f"ok (condition number {c['condition']:.3g})"
            add(f"      agent {a}: {what}")
    add(f"  Lemma 2 (rho < 1): ok, rho = {rep['rho']:.6g}")
    reach = rep["checks"]["every_path_reaches_agent_N"]
    add(
        "  Definition 1 as written (every path extends to agent N): "
        + (
            "yes, w_i = w_{i,N}"
            if reach
            else "no; w_i uses the general-DAG form (docs/theory.md#horizon)"
        )
    )
    for w in warned:
        add(f"  WARNING {w}")
    return "\n".join(out)


class AnalysisReport:
    """What :func:`analyze` found, with the text ``predsync analyze`` prints.

    Attributes
    ----------
    data : dict
        The plain, JSON-able numbers (:func:`analyze_scenario`; ``predsync analyze --json``).
    scenario : Scenario
        The validated scenario analysed.
    design : Design
        Its design (gains, ``beta``, the well-posedness checks).

    ``str(report)`` and ``repr(report)`` are the text report, ``report._repr_html_()`` its
    notebook view, ``report[key]`` an entry of ``data`` (``report["T"]``), ``report.warnings``
    the well-posedness warnings.
    """

    def __init__(self, data: dict[str, Any], scenario: Any, design: Any) -> None:
        self.data = data
        self.scenario = scenario
        self.design = design

    def __getitem__(self, key: str) -> Any:
        return self.data[key]

    def __contains__(self, key: object) -> bool:
        return key in self.data

    def keys(self):
        """The keys of :attr:`data`."""
        return self.data.keys()

    @property
    def warnings(self) -> list[str]:
        """The well-posedness warnings (docs/time.md#well-posedness), one line each."""
        return list(self.data.get("warnings", []))

    def text(self) -> str:
        """The text report (:func:`format_report`)."""
        return format_report(self.data)

    def __str__(self) -> str:
        return self.text()

    def __repr__(self) -> str:
        return self.text()

    def _repr_html_(self) -> str:
        from predsync.core.templates import environment

        rep = self.data
        labels = self.scenario.labels()
        nodes = []
        for n in range(rep["N"] + 1):
            a = str(n)
            nodes.append(
                {
                    "node": a,
                    "name": labels.get(n, "exosystem" if n == 0 else ""),
                    "layer": rep["layers"][a],
                    "in_degree": 0 if n == 0 else rep["in_degree"][a],
                    "w": "-" if n == 0 else rep["w"][a],
                    "T": 0 if n == 0 else rep["T"][a],
                    "H": rep["H"][a],
                    "cond": "-" if n == 0 else rep["checks"]["agents"][a]["regulator_condition"],
                }
            )
        template = environment("predsync.report").get_template("analysis.html.j2")
        return template.render(rep=rep, nodes=nodes, text=self.text())


def analyze(
    scenario: Any,
    *,
    source: str | None = None,
    strict: bool = False,
    gain_convention: str = "predsync",
) -> AnalysisReport:
    """Check and analyze a scenario before it runs: the report ``predsync analyze`` prints.

    Parameters
    ----------
    scenario : Scenario
    source : str, optional
        The file it came from (shown in the first line).
    strict : bool
        Refuse an ill-posed problem instead of warning (docs/time.md#well-posedness).
    gain_convention : {"predsync", "control"}
        The sign ``K`` is shown in: the paper's ``u = K x`` or python-control's ``u = -K x``.

    Returns
    -------
    AnalysisReport

    Raises
    ------
    ScenarioError, DesignError
        One line: a cyclic graph, a failed assumption (with ``strict``, an ill-posed agent).

    Examples
    --------
    >>> from predsync.scenario.builtin import paper_example
    >>> rep = analyze(paper_example(), gain_convention="control")
    >>> rep["gains"]["1"]["K"][0][0] > 0, rep.warnings     # the paper's K is negative
    (True, [])
    >>> "<table" in rep._repr_html_()
    True
    """
    from predsync.scenario.checks import validate
    from predsync.theory.design import design

    sc = validate(scenario)
    des = design(sc, strict=strict)
    data = analyze_scenario(
        sc, source=source, strict=strict, gain_convention=gain_convention, design=des
    )
    return AnalysisReport(data, sc, des)


def learned_report(sc, path: str) -> dict[str, Any]:
    """The bounds a saved or live realization needed (``analyze --realization``), as data:
    ``suggested_bound`` ``{"j->i": bound}`` and the sentences, per edge outside its bound
    (:func:`predsync.simulation.selection.bound_suggestions`)."""
    from predsync.scenario.channels import edge_channels
    from predsync.simulation.realization import load_realization
    from predsync.simulation.selection import bound_suggestions

    real = load_realization(path, sc, option="--realization")
    got = bound_suggestions(real, edge_channels(sc))
    return {
        "realization": str(path),
        "steps": real.steps,
        "suggested_bound": {f"{j}->{i}": b for (j, i), (_, b, _) in got.items()},
        "lines": [text for _, _, text in got.values()],
    }


def learned_lines(rep: dict[str, Any]) -> list[str]:
    """The text of :func:`learned_report`."""
    out = [
        f"Bounds learned from {rep['realization']} (K = {rep['steps']}; "
        "docs/networks.md#bounds-learned-from-a-run)"
    ]
    if not rep["lines"]:
        out.append("  every edge within its bound tau_bar on this realization")
    out.extend(f"  {line}" for line in rep["lines"])
    return out
