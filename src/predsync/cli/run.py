"""``predsync run SCENARIO --method M [--controller C] [--steps K] [--out FILE] [--json]``.

Simulates one scenario (a TOML file, or ``paper-example`` for the built-in Section 6.1
example when no such file exists) and prints a summary: ISE, final ``|e|``, observer
error and, for ``exact``, Lemma 1's certificate (how many edges are exact by ``T_i``, the
tightest edge); the per-edge ``prediction_exact_from`` table beside ``T_i`` for networks of
at most 20 edges or with ``--verbose``.

Before anything is computed the output paths are checked (:mod:`predsync.core.fileio`) and
the run's memory is estimated (:mod:`predsync.simulation.resources`): a run that does not fit is
refused with its estimate, the limit and the ways out; ``--engine auto`` (the default)
takes the reference engine, and says so on stderr, when only that one fits.

Over a real network (docs/networks.md) the summary says which guarantee holds, and
``--receive``, ``--send``, ``--replay-delays FILE`` (a realization from a result file or a
CSV) and ``--delays-csv FILE`` (the realization written as CSV) choose and keep it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from predsync.cli._common import output_paths, print_json, with_source, write_atomic
from predsync.core.errors import PredsyncError
from predsync.core.vocabulary import (
    CLOCKS,
    CONTROLLERS,
    ENGINE_CHOICES,
    HORIZONS,
    METHOD_CHOICES,
    RECEIVE,
    RECOMPUTE,
    RECORD,
    SEND,
)

#: built-in scenario names accepted in place of a file
BUILTIN = ("paper-example",)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from predsync.cli._common import add_max_memory, add_strict, positive_int, steps_or_time

    p = sub.add_parser(
        "run",
        help="simulate one scenario with an observer protocol",
        description=(
            "Simulate the closed loop of SCENARIO with the exact predictor (the paper) or a "
            "comparison protocol, and print a summary."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file (or 'paper-example')")
    p.add_argument(
        "--method",
        choices=METHOD_CHOICES,
        default="exact",
        help="observer protocol, or all: the four side by side in one table (--out: one "
        "netCDF file with an observer dimension)",
    )
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default=None,
        help="state or output feedback (default: the scenario's protocol.controller)",
    )
    p.add_argument(
        "--steps",
        type=steps_or_time("--steps"),
        default=None,
        help="K (default: the scenario's); or a time with its unit, 30s, 500ms (needs dt)",
    )
    p.add_argument(
        "--duration",
        default=None,
        metavar="TIME",
        help="the run's length in seconds instead of --steps: 30s, 500ms, 2min (needs dt; "
        "K = duration / dt, rounded up)",
    )
    p.add_argument(
        "--settle-tol",
        default=None,
        metavar="TOL",
        help="the settling tolerance: |e| < TOL from k on (default 1e-3), or a percentage of "
        "the peak |e| (2%%)",
    )
    add_strict(p)
    p.add_argument(
        "--engine",
        choices=ENGINE_CHOICES,
        default="auto",
        help="auto (default): batched unless only the reference engine fits in memory; "
        "batched: arrays over agents; reference: one node object per agent",
    )
    p.add_argument(
        "--recompute",
        choices=RECOMPUTE,
        default="auto",
        help="batched engine: shift predictions once exact (auto) or recompute every step",
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="WHAT",
        help=f"what to record, comma separated: {', '.join(RECORD)}; default: what the "
        "output needs (all with --out; else outputs, and states with --intersample); outputs "
        "(v, y, e) are always recorded, predictions come with observers; the exact method's "
        "certificate is tested during the run whatever is recorded",
    )
    add_max_memory(p)
    p.add_argument(
        "--receive",
        choices=RECEIVE,
        default=None,
        help="receive policy (docs/networks.md): freshest (newest message, read by its age), "
        "playout (the one tau_bar old), nominal (latest arrival read as tau old); default: "
        "the scenario's protocol.receive (a replayed file's policy with --replay-delays)",
    )
    p.add_argument(
        "--send",
        choices=SEND,
        default=None,
        help="exact method: full windows, or the loss-tolerant shift register once exact "
        "(reference engine); default: the scenario's protocol.send",
    )
    p.add_argument(
        "--replay-delays",
        metavar="FILE",
        help="replay a realization: message_delay(edge, k) of a result file (run --out, "
        "live) or a CSV with columns edge_from, edge_to, k, message_delay",
    )
    p.add_argument(
        "--delays-csv", metavar="FILE", help="write the run's realization as CSV to FILE"
    )
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default=None,
        help="step counters: trusted as they are, or estimated from the stamps each agent "
        "receives (docs/networks.md#aligned-step-counters); default: the scenario's "
        "protocol.clock",
    )
    p.add_argument(
        "--horizons",
        choices=HORIZONS,
        default=None,
        help="design bounds: fixed, or adaptive (a receiver that sees ages beyond a bound "
        "raises it and asks its sender for wider windows; reference engine); default: the "
        "scenario's protocol.horizons",
    )
    p.add_argument(
        "--learn-bounds",
        action="store_true",
        help="write the scenario with every edge's bound raised to what covered this run "
        "(docs/networks.md#bounds-learned-from-a-run) to --out-scenario",
    )
    p.add_argument(
        "--out-scenario",
        metavar="FILE",
        help="with --learn-bounds: the scenario file to write (never the input)",
    )
    p.add_argument(
        "--mcap",
        metavar="FILE",
        help="write the run as MCAP with ROS 2 schemas: windows on /predsync/edge_j_i "
        "(publish_time = send, log_time = arrival), y, e, xi on /predsync/agent_i/... "
        "(docs/traces.md); --replay-delays reads it back",
    )
    p.add_argument(
        "--topic-map",
        metavar="MAP",
        help="--replay-delays FILE.mcap of another tool: TOPIC=FROM:TO,... the topics whose "
        "publish_time/log_time are the edges' send and arrival",
    )
    p.add_argument(
        "--out",
        metavar="FILE",
        help="write the run as netCDF to FILE (.nc added to a new FILE without a suffix) and the "
        "outputs as CSV beside it (FILE with .csv)",
    )
    p.add_argument("--csv", metavar="FILE", help="write the outputs as CSV to FILE")
    p.add_argument(
        "--intersample",
        type=positive_int("--intersample"),
        default=None,
        metavar="M",
        help="also rebuild each continuous-time plant on M sub-steps per sampling period "
        "under its held input (exact): e(t) between the samples (docs/time.md)",
    )
    p.add_argument("--json", action="store_true", help="print the JSON summary")
    p.add_argument("--quiet", action="store_true", help="no progress, no text summary")
    p.add_argument(
        "--verbose",
        action="store_true",
        help="the per-edge certificate table also for networks of more than 20 edges",
    )
    p.set_defaults(handler=run)


def load(path: str):
    """Load a scenario file, or a built-in scenario by name."""
    if path in BUILTIN and not Path(path).exists():
        from predsync.scenario.builtin import paper_example

        return paper_example()
    from predsync.scenario.files import load_scenario

    return load_scenario(path)


def _certificate_lines(s: dict, verbose: bool) -> list[str]:
    from predsync.simulation.results import SMALL_NETWORK_EDGES

    c = s.get("certificate")
    if c is None:
        if s["method"] == "exact":
            return ["  certificate          not computed (predictions not recorded)"]
        return []
    T = s.get("T_claim") or s["T"]
    lines = []
    n = c["edges"]
    claim = "T'_i, counters aligned" if "T_claim" in s else "Lemma 1"
    head = f"  exact by T_i         {c['exact_by_T']} of {n} agent edges ({claim})"
    if c["worst_edge"] is not None:
        i = c["worst_edge"].split("->")[0]
        k0 = s["prediction_exact_from"][c["worst_edge"]]
        head += (
            f"; tightest {c['worst_edge']}: exact from k = {k0}, T_{i} = {T[i]} "
            f"(slack {c['worst_margin']})"
        )
    lines.append(head)
    if not s.get("within_bound", True):
        lines.append(
            "  (beyond the bound)   'exact by T_i' counts what this run did: Lemma 1 promises "
            "it only within the bound"
        )
    few = c.get("not_enough_samples_edges") or []
    if few:
        ex = s["prediction_exact_from"]
        shown = ", ".join(f"{e} (from k = {ex[e]})" for e in few[:3])
        lines.append(
            f"  not enough samples   {len(few)} edge{'s' if len(few) > 1 else ''}: {shown}"
            f"{', ...' if len(few) > 3 else ''}: exact on fewer than {c['min_samples']} "
            "comparable steps before the run ends, counted neither exact nor late"
        )
    if c["late"] and s.get("within_bound", True):
        late = c["late"]
        lines.append(f"  LATE                 {late} edges exact only after T_i: Lemma 1 fails")
    elif c["late"]:
        lines.append(
            f"  after T_i            {c['late']} edges exact only after T_i (beyond the bound: "
            "no claim)"
        )
    if c["never"]:
        why = (
            f" ({c['short']} because the run ends before T_i + tau, K = {s['steps']})"
            if c["short"]
            else ""
        )
        lines.append(f"  not exact            {c['never']} edges{why}")
    table = s["prediction_exact_from"]
    real = "fill_steps" in s and (s["realization"] != "ideal" or s["bounds"])
    if not (verbose or len(table) <= SMALL_NETWORK_EDGES):
        lines.append(f"  (the table of {len(table):,} edges: --verbose or --json)")
    elif real:  # every edge, with its bound, the oldest message read and the fills
        lines.append("  edge   exact from   T_i  tau_bar  max age  fills")
        tau = s["delays"]
        for edge in s["fill_steps"]:
            i = edge.split("->")[0]
            k0 = table.get(edge, "-") if i != "0" else "-"
            k0 = "never" if k0 is None else k0
            if edge in few:
                k0 = f"{k0}*"
            age = s["max_age"][edge]
            tb = s["bounds"].get(edge, tau[edge])
            raised = (s.get("horizons") or {}).get("bounds", {}).get(edge)
            if raised is not None and raised != tb:
                tb = f"{tb}->{raised}"
            lines.append(
                f"  {edge:<6} {k0!s:>10}   {T.get(i, 0)!s:>3}  {tb:>7}  "
                f"{'-' if age is None else age!s:>7}  {s['fill_steps'][edge]:>5}"
                + _labels_of(s, edge)
            )
    else:
        lines.append("  edge   exact from   T_i")
        for edge, k0 in table.items():
            i = edge.split("->")[0]
            k0 = "never" if k0 is None else k0
            if edge in few:
                k0 = f"{k0}*"
            lines.append(f"  {edge:<6} {k0!s:>10}   {T[i]!s:>3}" + _labels_of(s, edge))
    if few and (verbose or len(table) <= SMALL_NETWORK_EDGES):
        lines.append(f"  * not enough samples (fewer than {c['min_samples']} comparable steps)")
    return lines


def _labels_of(s: dict, edge: str) -> str:
    """``  (a -> c)``: the labels of an edge ``"1->3"`` when the scenario has any."""
    names = s.get("labels")
    if not names:
        return ""
    j, i = edge.split("->")
    return f"  ({names.get(j, j)} -> {names.get(i, i)})"


def _network_lines(s: dict) -> list[str]:
    """The network's two lines: policy and realization; the guarantee (docs/networks.md)."""
    if "receive" not in s:
        return []
    real = s["realization"]
    lost = s["lost_messages"]
    what = "ideal network" if real == "ideal" else f"realization {real}"
    lines = [
        f"  network              receive {s['receive']}, send {s['send']}; {what}"
        + (f", {lost:,} messages lost" if lost else "")
    ]
    if real != "ideal" or s["bounds"] or not s["within_bound"] or "clock" in s:
        lines.append(f"  guarantee            {s['guarantee']}")
    lines.extend(_clock_lines(s))
    lines.extend(_horizon_lines(s))
    for n, text in enumerate(s.get("bound_suggestions", [])):
        lines.append(f"  {'bounds learned' if n == 0 else '':<20} {text}")
    return lines


def _clock_lines(s: dict) -> list[str]:
    """The counters: the offsets estimated, from when, and the re-alignments."""
    c = s.get("clock")
    if c is None:
        return []
    agents = sorted(c["offset"], key=int)
    if c["mode"] == "estimate":
        offs = ", ".join("-" if c["offset"][a] is None else f"{c['offset'][a]:+d}" for a in agents)
        since = ", ".join("never" if c["aligned_from"][a] is None else str(c["aligned_from"][a])
                          for a in agents)  # fmt: skip
        head = f"  clock                estimated offsets {offs}; aligned from k = {since}"
    else:
        head = "  clock                trusted counters"
    drift = c.get("drift_ppm")
    if drift:
        head += "; drift " + ", ".join(f"{a}: {p:+g} ppm" for a, p in drift.items())
    out = [head]
    re = c["realignments"]
    if re:
        by: dict[int, list[str]] = {}
        for ev in re:
            by.setdefault(ev["agent"], []).append(
                f"k = {ev['k']} ({ev['old']:+d} -> {ev['new']:+d})"
            )
        text = "; ".join(f"agent {a} at {', '.join(v[:4])}{', ...' if len(v) > 4 else ''}"
                         for a, v in by.items())  # fmt: skip
        out.append(f"  re-alignments        {len(re)}: {text}")
    elif c["mode"] == "estimate":
        out.append("  re-alignments        none")
    return out


def _horizon_lines(s: dict) -> list[str]:
    """The horizons re-planned online: per edge, when its bound or window changed."""
    h = s.get("horizons")
    if h is None:
        return []
    if not h["changes"]:
        return ["  horizons             adaptive: no bound changed"]
    out = []
    for n, (edge, c) in enumerate(h["changes"].items()):
        what = []
        for r in c["raised"]:
            what.append(f"tau_bar {r['bound'][0]} -> {r['bound'][1]} at k = {r['k']} "
                        f"(ages up to {max(r['ages'])})")  # fmt: skip
        for w in c["widened"]:
            what.append(f"window h <= {w['bound'][0] + w['window'][0]} -> "
                        f"{w['bound'][1] + w['window'][1]} sent from k = {w['k']}")  # fmt: skip
        again = c["exact_again_from"]
        what.append("not exact again" if again is None else f"exact_again_from k = {again}")
        if c.get("exact_again_by") is not None:
            i = edge.split("->")[1]
            what[-1] += (
                f" (claim: no fill from t_R + tau_bar' = {c['fills_stop_by']}, exact by "
                f"t_R + T'_{i} = {c['exact_again_by']})"
            )
        out.append(f"  {'horizons' if n == 0 else '':<20} {edge}: {'; '.join(what)}")
    return out


def format_text(
    s: dict, files: list[Path], verbose: bool = False, chosen_record: bool = True
) -> str:
    """A readable text summary of :meth:`SimulationResult.summary`.

    Short whatever the network's size: the per-edge table only for at most 20 edges (or
    with ``verbose``). ``chosen_record``: the user chose what to record (``--record``), so a
    partial record is named.
    """
    from predsync.simulation.results import settle_text

    settle = s["settling_step"]
    dt = s.get("dt")
    when = "never" if settle is None else str(settle)
    if settle is not None and dt is not None:
        when += f" (t = {settle * dt:.4g} s)"
    fine = s.get("intersample")
    if fine and settle is not None and s.get("settled_between_samples") is False:
        when += (
            f", at the samples only: between them max |e(t)| = "
            f"{fine['steady_abs_e_between']:.3g} over the last period"
        )
    elif settle is not None and s.get("warnings") and not fine:
        when += " at the samples (--intersample M: between them)"
    spec = s.get("settle_tol_spec", 1e-3)
    tol = settle_text(spec) if not isinstance(spec, str) else f"{s['settle_tol']:.3g}"
    label = f"|e| < {tol}" + (f" ({spec} of peak)" if isinstance(spec, str) else "") + " from k ="
    ise_s = "" if s.get("ise_s") is None else f"  ({s['ise_s']:.6g} s: dt * ISE)"
    span = f"K = {s['steps']}" + (
        "" if dt is None else f" (dt = {dt:g} s, {s['steps'] * dt:.4g} s)"
    )
    lines = [
        f"{s['scenario']}: method {s['method']}, {s['controller']} feedback, {span}, "
        f"N = {s['N']}, {s['edges']} edges, beta = {s['beta']:g} (rho = {s['rho']:.4g}), "
        f"engine {s['engine']}",
        f"  ISE                  {s['ise']:.6g}{ise_s}",
        f"  peak |e|             {s['peak_abs_e']:.4g}",
        f"  final |e|            {s['final_abs_e']:.3g}",
        f"  {label:<20} {when}",
        f"  final |xi - v|       {s['observer_error_final']:.3g}",
    ]
    if fine and fine.get("agents"):
        lines.append(
            f"  between samples      M = {fine['M']} sub-steps, {fine['agents']} continuous "
            f"agent{'s' if fine['agents'] != 1 else ''}: peak |e(t)| "
            f"{fine['peak_abs_e_between']:.4g} between, "
            f"{fine['peak_abs_e_samples']:.4g} at the samples; largest |e(t) - line through the "
            f"samples| {fine['max_deviation']:.3g} (t = {fine['at_time']:.4g} s); rebuilt "
            f"states meet the samples to {fine['sample_mismatch']:.1g}"
        )
        lines.append(
            f"  steady, between      max |e(t)| over the last period (t >= "
            f"{fine['steady_from']:.4g} s): {fine['steady_abs_e_between']:.3g} between the "
            f"samples, {fine['steady_abs_e_samples']:.3g} at them"
        )
    for w in s.get("warnings", []):
        lines.append(f"  WARNING              {w}")
    if chosen_record and sorted(s["recorded"]) != ["observers", "outputs", "predictions", "states"]:
        lines.append(f"  recorded             {', '.join(s['recorded'])}")
    lines.extend(_network_lines(s))
    lines.extend(_certificate_lines(s, verbose))
    for f in files:
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def _record_default(args: argparse.Namespace) -> str:
    """What ``run`` records unless ``--record`` says: what its output needs. The result file
    (``--out``) holds everything; the summary and ``--csv`` need the outputs only (the
    certificate is tested during the run), ``--intersample`` the states."""
    if args.out or getattr(args, "mcap", None):
        return "all"
    return "outputs,states" if args.intersample is not None else "outputs"


def run(args: argparse.Namespace) -> int:
    import warnings

    from predsync.theory.wellposed import IllPosedWarning

    with warnings.catch_warnings():  # the summary prints them (WARNING lines, "warnings")
        warnings.simplefilter("ignore", IllPosedWarning)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from predsync.cli._common import resolve_steps
    from predsync.core.validation import MAX_STEPS, as_int
    from predsync.simulation.prepared import prepare
    from predsync.simulation.resources import plan_run, record_set
    from predsync.simulation.results import SETTLING_TOL, check_settle_tol
    from predsync.simulation.simulate import simulate

    source = args.scenario
    record = record_set(_record_default(args) if args.record is None else args.record)
    if isinstance(args.steps, int):
        as_int(args.steps, "--steps", minimum=1, maximum=MAX_STEPS)
    if args.learn_bounds and not args.out_scenario:
        raise PredsyncError(
            "--learn-bounds: expected --out-scenario FILE (the scenario with the learned bounds "
            "is written there, never over the input)"
        )
    if args.out_scenario and not args.learn_bounds:
        raise PredsyncError("--out-scenario: only used with --learn-bounds")
    settle_tol = (
        SETTLING_TOL
        if args.settle_tol is None
        else check_settle_tol(args.settle_tol, "--settle-tol")
    )
    if args.out is not None and not Path(args.out).suffix and not os.path.lexists(args.out):
        args.out = f"{args.out}.nc"  # the help's FILE.nc: a new netCDF file is named .nc
    if args.out is not None and Path(args.out).suffix.lower() == ".csv":
        raise PredsyncError(
            f"--out {args.out}: expected a netCDF file (FILE.nc; the CSV is written beside "
            f"it); for the outputs as CSV alone give --csv {args.out}"
        )
    outs: dict[str, str | Path | None] = {
        "--out": args.out,
        "--csv": args.csv,
        "--delays-csv": args.delays_csv,
        "--out-scenario": args.out_scenario,
        "--mcap": args.mcap,
    }
    if args.out and not args.csv:
        outs["--out (the CSV beside it)"] = Path(args.out).with_suffix(".csv")
    is_file = not (source in BUILTIN and not Path(source).exists())
    inputs = {
        "the scenario file": source if is_file else None,
        "--replay-delays": args.replay_delays,
    }
    paths = output_paths(outs, inputs)
    sc = _with_protocol_options(load(source), args, source)
    delays_csv = paths.pop("--delays-csv", None)
    out_scenario = paths.pop("--out-scenario", None)
    mcap = paths.pop("--mcap", None)
    topic_map = None
    if args.topic_map:
        from predsync.scenario.mcap_in import parse_topic_map

        topic_map = parse_topic_map(args.topic_map)
    steps = resolve_steps(args.steps, args.duration, sc.dt)
    K = sc.steps if steps is None else steps
    args.steps = K
    realization, receive = None, args.receive
    if args.replay_delays:
        from predsync.simulation.realization import load_realization, recorded_receive

        if args.method == "delay-free":  # (--method all: the others replay it)
            raise PredsyncError("--replay-delays: method delay-free has no channel to replay")
        realization = load_realization(args.replay_delays, sc, K, topic_map)
        receive = receive or recorded_receive(args.replay_delays)
    args.settle_tol_value = settle_tol
    if args.method == "all":
        if mcap is not None:
            raise PredsyncError(
                "--mcap: records one method's run; expected --method other than all"
            )
        return _run_all(
            args, sc, source, record, paths, realization, receive, delays_csv, out_scenario
        )
    with with_source(source):
        controller = args.controller or sc.protocol.controller
        # the scenario resolved once (a cycle, a bad bound: one line), planned with the
        # command's options named, then run
        run = prepare(sc, K, realization=realization, receive=receive, send=args.send)
        plan = plan_run(
            run, args.method, controller, args.engine, record=record,
            recompute=args.recompute, max_memory=args.max_memory, write_files=bool(paths),
            cli=True,
        )  # fmt: skip
        if plan.note and not args.quiet:
            print(f"predsync run: {plan.note}", file=sys.stderr)
        res = simulate(
            run,
            method=args.method,
            controller=args.controller,
            engine=plan.engine,
            recompute=args.recompute,
            progress=not (args.json or args.quiet),
            record=record,
            max_memory=plan.limit,
            intersample=args.intersample,
            certify=True,
            settle_tol=settle_tol,
            strict=args.strict,
        )
    files: list[Path] = []
    for opt, path in paths.items():  # a write that fails (a full disk) names its option
        with with_source(opt.split(" ")[0]):
            files.append(res.to_netcdf(path) if opt == "--out" else res.to_csv(path))
    if delays_csv is not None:
        from predsync.simulation.realization import write_realization_csv

        with with_source("--delays-csv"):
            files.append(write_realization_csv(run.realization, delays_csv))
    if out_scenario is not None:
        files.append(_write_learned(sc, res, source, out_scenario))
    if mcap is not None:
        from predsync.simulation.mcap import write_mcap

        with with_source("--mcap"):
            files.append(write_mcap(res, mcap))
    summary = res.summary()
    summary["delays"] = {f"{e.source}->{e.target}": e.delay for e in sc.edges}
    if args.json:
        if files:
            summary["files"] = [str(f) for f in files]
        print_json(summary)
    elif not args.quiet:
        print(format_text(summary, files, verbose=args.verbose, chosen_record=bool(args.record)))
    return 0


def _with_protocol_options(sc, args: argparse.Namespace, source: str):
    """The scenario with ``--clock`` and ``--horizons`` applied (checked as a file would be)."""
    changes = {k: getattr(args, k) for k in ("clock", "horizons") if getattr(args, k)}
    if not changes:
        return sc
    from predsync.scenario.checks import validate

    with with_source(source):
        return validate(sc.with_protocol(**changes))


def _write_learned(sc, res, source: str, path: Path) -> Path:
    """``--learn-bounds``: the scenario with every edge's bound raised to what covered the
    run (docs/networks.md#bounds-learned-from-a-run), written atomically to ``path``."""
    from dataclasses import replace

    from predsync.scenario.channels import Channel
    from predsync.scenario.files import dump_scenario

    net = res.network
    learned = {} if net is None else net.suggested_bounds()
    K = res.steps
    raised = {e: b for e, (_, b) in learned.items() if b <= K}
    edges = []
    for e in sc.edges:
        b = raised.get((e.source, e.target))
        if b is not None:
            e = replace(e, channel=replace(e.channel or Channel(), bound=b))
        edges.append(e)
    lines = [f"{j}->{i}: bound {b}" for (j, i), b in raised.items()] or [
        "none: every edge within its bound"
    ]
    real = "ideal network" if net is None else net.realization.source
    note = (
        f"{source} with the bounds learned from a run (predsync run --learn-bounds; "
        f"realization {real}, receive {res.network.receive if net else '-'}, K = {K}):\n  "
        + "\n  ".join(lines)
    )
    with with_source("--out-scenario"):
        write_atomic(path, dump_scenario(replace(sc, edges=tuple(edges)), comment=note))
    return Path(path)


def _run_all(
    args: argparse.Namespace, sc, source: str, record, paths: dict, realization, receive,
    delays_csv, out_scenario=None,
) -> int:  # fmt: skip
    """``--method all``: the four observer protocols, one design, one table (and one file),
    over the same prepared run: one realization of the network (given or drawn)."""
    from predsync.core.fileio import atomic_path
    from predsync.core.vocabulary import FIGURE_ORDER
    from predsync.simulation.comparison import (
        compare_results,
        comparison_rows,
        dataset_of,
        format_comparison,
        format_network,
    )
    from predsync.simulation.prepared import prepare
    from predsync.simulation.resources import plan_run

    with with_source(source):
        K = sc.steps if args.steps is None else args.steps
        controller = args.controller or sc.protocol.controller
        run = prepare(sc, K, realization=realization, receive=receive, send=args.send)
        # every protocol planned (exact needs the most); the four results are held together
        plans = [
            plan_run(
                run,
                m,
                controller,
                args.engine,
                record=record,
                recompute=args.recompute,
                max_memory=args.max_memory,
                write_files=bool(paths),
                cli=True,
            )  # fmt: skip
            for m in FIGURE_ORDER
        ]
        engine = "reference" if any(pl.engine == "reference" for pl in plans) else plans[0].engine
        results = compare_results(
            run,
            FIGURE_ORDER,
            controller=args.controller,
            engine=engine,
            recompute=args.recompute,
            progress=not (args.json or args.quiet),
            record=record,
            max_memory=max(pl.limit for pl in plans),
            intersample=args.intersample,
            certify=True,
            settle_tol=args.settle_tol_value,
            strict=args.strict,
        )
    rows = comparison_rows(results)
    files: list[Path] = []
    for opt, path in paths.items():
        with with_source(opt.split(" ")[0]):
            if opt == "--out":
                with atomic_path(path) as tmp:
                    dataset_of(results).to_netcdf(tmp, engine="scipy")
            else:
                import pandas as pd

                with atomic_path(path) as tmp:
                    pd.DataFrame(rows).to_csv(tmp, index=False, float_format="%.17g")
            files.append(Path(path))
    if delays_csv is not None:
        from predsync.simulation.realization import write_realization_csv

        with with_source("--delays-csv"):
            files.append(write_realization_csv(run.realization, delays_csv))
    if out_scenario is not None:
        files.append(_write_learned(sc, results["exact"], source, out_scenario))
    if args.json:
        out = {"scenario": sc.name, "dt": sc.dt, "observers": rows}
        out["summaries"] = {m: r.summary() for m, r in results.items()}
        if files:
            out["files"] = [str(f) for f in files]
        print_json(out)
    elif not args.quiet:
        first = next(iter(results.values()))
        span = f"K = {first.steps}" + (
            "" if sc.dt is None else f" (dt = {sc.dt:g} s, {first.steps * sc.dt:.4g} s)"
        )
        print(
            f"{sc.name}: the four observer protocols, {first.controller} feedback, {span}, "
            f"N = {sc.N}, {len(sc.edges)} edges, beta = {first.design.beta:g} "
            f"(rho = {first.design.rho:.4g})"
        )
        from predsync.simulation.results import settle_text

        print(format_comparison(rows, sc.dt, settle_text(first.settle_tol)))
        for line in format_network(results):
            print(f"  {line}")
        for f in files:
            print(f"  wrote {f}")
    return 0
