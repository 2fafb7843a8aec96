"""Study files are checked completely at load: every bad value is one line naming the field.

Also: case ids do not change (old output folders resume), case expansion is lazy, every
parameter works as a grid axis, and ``predsync sweep`` run as a process exits with code 2
and one line for bad input of every kind.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError, StudyError
from predsync.scenario.builtin import paper_example
from predsync.simulation.simulate import simulate
from predsync.studies import (
    PARAMETERS,
    build_case_scenario,
    case_estimates,
    case_tasks,
    consolidate,
    expand_cases,
    iter_cases,
    largest_cases,
    load_study,
    loads_study,
    run_case,
    write_part,
)
from predsync.studies import cases as cases_module
from predsync.studies.parameters import GENERATOR_PARAMETERS, MAX_CASES, parameter

ROOT = Path(__file__).resolve().parents[1]
PAPER = '[base]\nscenario = "paper"\n'
GEN = "[base.generator]\nN = 5\n"

BAD = [
    (  # a line over no numeric parameter: refused at load, not a traceback at the end
        GEN + '[study]\nplot = { kind = "line" }\n[grid]\ntopology = ["chain", "layered"]\n',
        "study.plot.kind",
        "numeric varied parameter",
    ),
    (PAPER + "[grid]\ndelay_scale = [1e300]\n", "grid.delay_scale[0]", "(0, 1e6]"),
    (PAPER + "[grid]\ndelay_scale = [1, 90000]\n", "grid.delay_scale[1]", "delays <= 1,000,000"),
    (PAPER + "[study]\nsteps = 1000000000\n", "study.steps", "1..1,000,000"),
    (PAPER + "[grid]\nsteps = [0, 10]\n", "grid.steps[0]", "1..1,000,000"),
    (PAPER + "[grid]\nsteps = [50.0]\n", "grid.steps[0]", "write 50"),
    (PAPER + "[grid]\nic_seed = [-1]\n", "grid.ic_seed[0]", "0..9,223,372,036,854,775,807"),
    (PAPER + "[grid]\nic_seed = [9223372036854775808]\n", "grid.ic_seed[0]", "0..9,223"),
    (PAPER + "[grid]\nx0_std = [1e300]\n", "grid.x0_std[0]", "[0, 1e6]"),
    (PAPER + "[grid]\nv0_scale = [-1e7]\n", "grid.v0_scale[0]", "[-1e6, 1e6]"),
    (PAPER + "redesign_gains = true\n[grid]\nq_weight = [0]\n", "grid.q_weight[0]", "1e-08"),
    (PAPER + "[grid]\nbeta = [" + "1" + "0" * 300 + "]\n", "grid.beta[0]", "301 digits"),
    (PAPER + "[grid]\nbeta = [nan]\n", "grid.beta[0]", "finite"),
    (PAPER + "[grid]\nbeta = [0.1, 'x']\n", "grid.beta[1]", "'x'"),
    (PAPER + "[grid]\ndelay_1_3 = [0]\n", "grid.delay_1_3[0]", "1..1,000,000"),
    (PAPER + "[grid]\ndelay_1_3 = [2000000]\n", "grid.delay_1_3[0]", "1..1,000,000"),
    ("[base.generator]\nN = 1000000000\n", "base.generator.N", "1..100,000"),
    ("[base.generator]\nN = 5\nseed = -5\n", "base.generator.seed", "0..9,223,372,036,854,775,807"),
    ("[base.generator]\nN = 5\ndelay_range = [1, 10000000]\n", "base.generator.delay_range[1]", ""),
    ("[base.generator]\nN = 5\nweight_range = [0, 1]\n", "base.generator.weight_range[0]", "> 0"),
    ("[base.generator]\nN = 5\nq = 500\n", "base.generator.q", "1..100"),
    (GEN + "[grid]\ndelay_min = [2, 8]\n", "grid.delay_min[1]", "exceeds delay_max = 6"),
    (GEN + "[grid]\nn_max = [3]\nn_min = [4]\n", "grid.n_min[0]", "exceeds n_max = 3"),
    (GEN + "[grid]\ndelay_scale = [200000]\n", "grid.delay_scale[0]", "delays <= 1,000,000"),
    (GEN + "[grid]\ntopology = ['ring']\n", "grid.topology[0]", '"layered"'),
    ("[base.generator]\nN = 5000\ntopology = 'dense'\n", "base.generator.N", "N <= 2000"),
    (GEN + "[grid]\ntopology = ['dense']\nN = [3000]\n", "grid.N[0]", "N <= 2000"),
    (
        GEN + "[random]\ndraws = 3\n[random.params]\nN = {int = [5, 1000000000]}\n",
        "random.params.N.int[1]",
        "1..100,000",
    ),  # fmt: skip
    (
        GEN + "[random]\ndraws = 3\n[random.params]\nseed = {int = [-1, 5]}\n",
        "random.params.seed.int[0]",
        "0..",
    ),  # fmt: skip
    (
        PAPER + "[random]\ndraws = 3\n[random.params]\nbeta = {uniform = [0.1, inf]}\n",
        "random.params.beta.uniform[1]",
        "finite",
    ),  # fmt: skip
    (
        GEN + "[random]\ndraws = 3\n[random.params]\ntopology = {uniform = [0, 1]}\n",
        "random.params.topology.uniform",
        "is a name",
    ),  # fmt: skip
    (
        GEN + "[random]\ndraws = 3\n[random.params]\nmean_in_degree = {int = [1, 3]}\n",
        "random.params.mean_in_degree.int",
        "real number",
    ),  # fmt: skip
    (
        PAPER + "[random]\ndraws = 3\n[random.params]\nbeta = {choice = [0.1, 0.1]}\n",
        "random.params.beta.choice",
        "distinct",
    ),  # fmt: skip
    (PAPER + "[random]\ndraws = 1000000\n", "random.draws", "1..100,000"),
    (PAPER + "[random]\n", "random.draws", "missing"),
    (
        PAPER
        + "[grid]\nbeta = ["
        + ", ".join(f"{0.001 * (k + 1):.3f}" for k in range(400))
        + "]\ndelay_scale = ["
        + ", ".join(f"{0.01 * (k + 1):.2f}" for k in range(300))
        + "]\n",
        "grid",
        "120,000",
    ),
    (PAPER + "[study]\nseed = -1\n", "study.seed", "0.."),
    (PAPER + "[study]\nname = 5\n", "study.name", "non-empty string"),
    (PAPER + "[study]\nplot = {kind = 'pie'}\n", "study.plot.kind", '"auto"'),
    (PAPER + "[study]\nmethods = []\n", "study.methods", "non-empty"),
    (PAPER + "[study]\nmethods = ['exact', 'exact']\n", "study.methods", "distinct"),
    (PAPER + "[grid]\nbeta = " + "[" * 3000 + "]" * 3000 + "\n", "study: malformed", "nested"),
    (
        PAPER + "[grid]\nbeta = " + "[" * 40 + "]" * 40 + "\n",
        "study: grid.beta[0]",
        "nested 33 levels deep; expected at most 32",
    ),
    ("x = {a = {b = {c = 1}}}\n" + PAPER, "study: unknown key 'x'", ""),
]


#: network parameters refused at load (docs/studies.md#parameters-a-study-may-vary)
NETWORK_BAD = [
    (PAPER + "[grid]\njitter = [-1]\n", "grid.jitter[0]", "0..1,000,000"),
    (PAPER + "[grid]\njitter = [1.5]\n", "grid.jitter[0]", "integer"),
    (PAPER + "[grid]\nloss = [0.1, 1.0]\n", "grid.loss[1]", "[0, 1)"),
    (PAPER + "[grid]\nloss = [-0.1]\n", "grid.loss[0]", "[0, 1)"),
    (
        PAPER + "[grid]\nburst_p_good_to_bad = [0.0]\nburst_p_bad_to_good = [0.5]\n",
        "grid.burst_p_good_to_bad[0]",
        "(0, 1]",
    ),
    (PAPER + "[grid]\nburst_p_good_to_bad = [0.1]\n", "grid.burst_p_good_to_bad", "needs"),
    (
        PAPER
        + "[random]\ndraws = 2\n[random.params]\nburst_p_bad_to_good = {uniform = [0.1, 1]}\n",
        "random.params.burst_p_bad_to_good",
        "burst_p_good_to_bad",
    ),
    (PAPER + "[grid]\ndelay_mismatch = [0.5]\n", "grid.delay_mismatch[0]", "integer"),
    (PAPER + "[grid]\nmargin = [-1]\n", "grid.margin[0]", "0..1,000,000"),
    (PAPER + "[grid]\nbound_offset = [-1, 2]\n", "grid.bound_offset[0]", ">= -jitter"),
    (
        PAPER + "[grid]\njitter = [2, 4]\nbound_offset = [-3]\n",
        "grid.bound_offset[0]",
        "jitter = 2 (grid.jitter[0])",
    ),
    (PAPER + "[grid]\nbound_offset = [1]\nmargin = [1]\n", "grid.bound_offset", "vary one"),
    (PAPER + "[grid]\nclock_offset_5 = [1]\n", "grid.clock_offset_5", "agents 1..4"),
    (GEN + "[grid]\nclock_offset_1 = [1]\n", "grid.clock_offset_1", "fixed base"),
    (PAPER + "[grid]\nclock_offset = [2000000]\n", "grid.clock_offset[0]", "-1,000,000"),
    (PAPER + '[grid]\nreceive = ["stamps"]\n', "grid.receive[0]", '"freshest"'),
    (PAPER + "[grid]\nnetwork_seed = [-1]\n", "grid.network_seed[0]", "0..9,223"),
    (
        PAPER + '[study]\nplot = {kind = "band", x = "receive"}\n[grid]\nreceive = ["nominal"]\n',
        "study.plot.x",
        "numeric [grid] parameter",
    ),
    (
        PAPER
        + '[study]\nplot = {kind = "band", x = "jitter", y = ["lag"]}\n[grid]\njitter = [1]\n',
        "study.plot.y[0]",
        '"ise"',
    ),
    (
        PAPER + '[study]\nplot = {kind = "line", x = "jitter", panels = "loss"}\n'
        "[grid]\njitter = [1]\nloss = [0.1]\n",
        "study.plot",
        'kind = "band"',
    ),
]


@pytest.mark.parametrize(("text", "field", "needle"), BAD + NETWORK_BAD)
def test_bad_value_is_one_line_naming_the_field(text: str, field: str, needle: str) -> None:
    with pytest.raises(StudyError) as info:
        loads_study(text)
    msg = str(info.value)
    assert "\n" not in msg and len(msg) < 400
    assert msg.startswith(field), msg
    assert needle in msg, msg


def test_file_errors_name_the_file_and_a_bom_is_accepted(tmp_path: Path) -> None:
    good = tmp_path / "bom.toml"
    good.write_bytes(b"\xef\xbb\xbf" + (PAPER + "[grid]\nbeta = [0.1, 0.2]\n").encode())
    assert load_study(good).n_cases == 2
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER + "[grid]\nbeta = [-1]\n")
    with pytest.raises(StudyError, match=rf"^{bad}: grid\.beta\[0\]: expected a number in"):
        load_study(bad)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe[base]")
    with pytest.raises(StudyError, match=rf"^{binary}: expected UTF-8 text"):
        load_study(binary)
    with pytest.raises(StudyError, match=r": expected a study file, got a directory"):
        load_study(tmp_path)


# --------------------------------------------------------------------------- case ids

TINY = """version = 1
name = "tiny"
steps = 50
[exosystem]
S = [[0.0, 1.0], [-1.0, 0.0]]
F = [[1.0, 0.0]]
v0 = [1.0, 0.0]
[[agents]]
A = [[0.5, 1.0], [0.0, 0.9]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0]]
[[agents]]
A = [[0.2]]
B = [[1.0]]
C = [[1.0]]
[[edges]]
from = 0
to = 1
delay = 2
[[edges]]
from = 1
to = 2
delay = 3
"""

GENERATED = """[study]
seed = 5
steps = 120
[base.generator]
N = 6
mean_in_degree = 2
weight_range = [1, 2]
delay_range = [1, 4]
beta = 0.3
[grid]
topology = ["layered", "chain"]
delay_scale = [1, 2]
[random]
draws = 3
[random.params]
seed = { int = [0, 1000] }
x0_std = { uniform = [0.5, 2.0] }
"""


def test_case_ids_are_those_of_earlier_versions(tmp_path: Path) -> None:
    """Ids computed by the single-module implementation this package replaced."""
    ids = {n: [c.case_id for c in expand_cases(load_study(ROOT / "studies" / f"{n}.toml"))]
           for n in ("delay_scale", "beta_range", "monte_carlo")}  # fmt: skip
    assert ids["delay_scale"][:2] == ["6d66484e07744a33", "9d7c77a9417af655"]
    assert ids["delay_scale"][-1] == "706859558ea787d5" and len(ids["delay_scale"]) == 11
    assert ids["beta_range"][:2] == ["15a2765047a4d71b", "66f1c142b28d484d"]
    assert ids["beta_range"][-1] == "7a9ae9d49c087722"
    assert ids["monte_carlo"][:2] == ["fa4bf22b9e8be368", "281348bf468c4b7a"]
    assert ids["monte_carlo"][-1] == "4d70b6eca87b1150" and len(ids["monte_carlo"]) == 1000
    gen = [c.case_id for c in expand_cases(loads_study(GENERATED))]
    assert gen[:3] == ["c9bb0135e616f945", "9be316090e38cbcc", "9e777396f68f98cf"]
    assert gen[-1] == "e0ec47f77f80daee" and len(gen) == 12
    (tmp_path / "tiny.toml").write_text(TINY)
    text = PAPER.replace('"paper"', '"tiny.toml"')
    st1 = loads_study(
        text + "redesign_gains = true\n[grid]\nq_weight = [1, 10]\ndelay_1_2 = [2, 7]\n",
        base_dir=tmp_path,
    )
    assert [c.case_id for c in expand_cases(st1)] == [
        "db6128072614da9a",
        "649364c599e30ad2",
        "6881db2bd7fa9630",
        "30db959ec56d3951",
    ]
    st2 = loads_study(text + "[study]\nsteps = 80\n[grid]\nsteps = [50, 100]\n", base_dir=tmp_path)
    assert [c.case_id for c in expand_cases(st2)] == ["d09d4a18fe9154ac", "e9d0810cdfcfb4a7"]


def test_expansion_is_lazy_and_the_case_cap_is_enforced(monkeypatch) -> None:
    big = (
        PAPER + f"[random]\ndraws = {MAX_CASES}\n[random.params]\nbeta = {{uniform = [0.1, 0.5]}}\n"
    )
    st = loads_study(big)
    assert st.n_cases == MAX_CASES
    calls = []
    real = cases_module.draw_params
    monkeypatch.setattr(cases_module, "draw_params", lambda s, k: calls.append(k) or real(s, k))
    first = list(iter_cases(st, limit=3))
    assert [c.index for c in first] == [0, 1, 2] and calls == [0, 1, 2]
    # a grid over the draws reuses the draws made for the first grid point
    calls.clear()
    st2 = loads_study(
        big.replace(f"draws = {MAX_CASES}", "draws = 50") + "[grid]\nic_seed = [1, 2, 3]\n"
    )
    assert len(expand_cases(st2)) == 150 and calls == list(range(50))
    with pytest.raises(StudyError, match=r"^random\.draws: expected an integer in 1\.\.100,000"):
        loads_study(big.replace(f"draws = {MAX_CASES}", f"draws = {MAX_CASES + 1}"))


def test_repeated_draws_are_dropped_once() -> None:
    st = loads_study(PAPER + "[random]\ndraws = 40\n[random.params]\nic_seed = {int = [1, 3]}\n"
                     "[grid]\nbeta = [0.1, 0.2]\n")  # fmt: skip
    cases = expand_cases(st)
    assert len(cases) == 6 and len({c.case_id for c in cases}) == 6
    assert [c.params["ic_seed"] for c in cases[:3]] == [c.params["ic_seed"] for c in cases[3:]]
    assert sorted(c.params["ic_seed"] for c in cases[:3]) == [1, 2, 3]


# --------------------------------------------------------------------------- every axis

AXES = {
    "delay_scale": [0.5, 2.0],
    "beta": [0.2, 0.3],
    "q_weight": [1.0, 10.0],
    "r_weight": [1.0, 0.1],
    "x0_std": [0.0, 1.0],
    "ic_seed": [1, 2],
    "v0_scale": [1.0, -2.0],
    "steps": [20, 30],
    "N": [3, 4],
    "depth": [1, 2],
    "mean_in_degree": [1.0, 2.0],
    "delay_min": [1, 2],
    "delay_max": [3, 4],
    "n_min": [1, 2],
    "n_max": [2, 3],
    "q": [2, 3],
    "p": [1, 2],
    "topology": ["layered", "chain"],
    "seed": [0, 1],
    "n_types": [1, 2],
    "delay_1_3": [1, 9],
    "jitter": [0, 3],
    "loss": [0.0, 0.3],
    "burst_p_good_to_bad": [0.1, 0.5],
    "burst_p_bad_to_good": [0.2, 1.0],
    "delay_mismatch": [-5, 2],
    "margin": [0, 2],
    "bound_offset": [0, 3],
    "clock_offset": [-2, 1],
    "clock_offset_2": [0, 3],
    "receive": ["playout", "nominal"],
    "network_seed": [0, 7],
    "clock": ["trusted", "estimate"],
    "clock_drift": [0.0, 20000.0],
    "horizons": ["fixed", "adaptive"],
    "route_change": [0, 3],
    "route_change_step": [5, 10],
}
#: the partner a parameter needs in every case (a grid of one value)
PARTNER = {
    "burst_p_good_to_bad": "burst_p_bad_to_good = [0.5]\n",
    "burst_p_bad_to_good": "burst_p_good_to_bad = [0.1]\n",
}


def test_every_parameter_has_an_axis_here() -> None:
    assert set(AXES) == {*PARAMETERS, "delay_1_3", "clock_offset_2"}


@pytest.mark.parametrize("name", sorted(AXES))
def test_every_parameter_works_as_a_grid_axis(name: str, tmp_path: Path) -> None:
    """Each parameter as a grid axis: a table with one column per name and the values."""
    generator = name in GENERATOR_PARAMETERS
    base = (
        "[base.generator]\nN = 4\nsteps = 20\n" if generator else PAPER + "redesign_gains = true\n"
    )
    vals = ", ".join(repr(v) if not isinstance(v, str) else f'"{v}"' for v in AXES[name])
    steps = "" if name == "steps" or generator else "steps = 20\n"
    text = f'[study]\nmethods = ["exact", "propagated"]\n{steps}{base}[grid]\n{name} = [{vals}]\n'
    study = loads_study(text + PARTNER.get(name, ""))
    cases = expand_cases(study)
    for case, task in zip(cases, case_tasks(study, cases, "reference"), strict=True):
        rows = run_case(task)
        assert all(r["error"] is None for r in rows), rows[0]["error"]
        write_part(tmp_path, case, rows)
    df = consolidate(study, cases, tmp_path)
    assert len(df.columns) == len(set(df.columns)) and len(df) == 4
    assert list(df[name]) == [v for v in AXES[name] for _ in range(2)]
    if name == "steps":
        assert list(df["steps"]) == [20, 20, 30, 30]


def test_steps_axis_matches_an_independent_run() -> None:
    """ISE(K = 30) - ISE(K = 20) is the sum of |e(k)|^2 over k = 21..30 of one long run."""
    study = loads_study(PAPER + '[study]\nmethods = ["exact"]\n[grid]\nsteps = [20, 30]\n')
    ise = [run_case(t)[0]["ise"] for t in case_tasks(study, expand_cases(study), "reference")]
    e = simulate(paper_example(steps=30), method="exact", engine="reference").e
    tail = float(np.sum(e[21:31] ** 2))
    assert math.isclose(ise[1] - ise[0], tail, rel_tol=1e-9)
    assert math.isclose(ise[0], float(np.sum(e[:21] ** 2)), rel_tol=1e-12)


# --------------------------------------------------------------------------- property

SCENARIO_KEYS = ["delay_scale", "beta", "q_weight", "x0_std", "ic_seed", "v0_scale", "steps",
                 "jitter", "loss", "margin", "receive", "network_seed"]  # fmt: skip
GENERATOR_KEYS = ["N", "depth", "mean_in_degree", "delay_min", "delay_max", "n_max", "q", "p",
                  "topology", "seed", "n_types", "delay_scale", "steps"]  # fmt: skip


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return (
            "nan"
            if math.isnan(v)
            else ("inf" if v == math.inf else "-inf" if v < 0 and math.isinf(v) else repr(v))
        )
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return str(v)


WILD = st.one_of(
    st.integers(),
    st.integers(min_value=10**18, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["layered", "chain", "dense", "x", ""]),
    st.booleans(),
)


def _near_valid(name: str):
    """Values in and just outside a parameter's range (most of them admissible)."""
    spec = parameter(name)
    if spec.kind == "choice":
        return st.sampled_from([*spec.choices, "ring"])
    lo = spec.lo
    if spec.kind == "int":
        return st.integers(int(lo), int(lo) + 40) | st.integers(int(lo) - 2, int(lo) - 1)
    return st.floats(lo, lo + 5) | st.floats(lo - 1, lo)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    generator=st.booleans(),
    name_index=st.integers(min_value=0, max_value=100),
    steps=st.integers(min_value=1, max_value=40),
    data=st.data(),
)
def test_a_study_that_loads_runs_without_a_traceback(generator, name_index, steps, data) -> None:
    """Load is all-or-nothing: a refused study is one line; an accepted one builds and runs."""
    keys = GENERATOR_KEYS if generator else SCENARIO_KEYS
    name = keys[name_index % len(keys)]
    vals = data.draw(st.lists(st.one_of(*[_near_valid(name)] * 5, WILD), min_size=1, max_size=3))
    base = "[base.generator]\nN = 4\n" if generator else PAPER + "redesign_gains = true\n"
    text = (
        f'[study]\nmethods = ["exact"]\nengine = "reference"\nsteps = {steps}\n{base}'
        f"[grid]\n{name} = [{', '.join(_toml(v) for v in vals)}]\n"
    )
    try:
        study = loads_study(text)
    except StudyError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(("grid.", "study.", "base."))
        event("refused at load")
        return
    bigs = largest_cases(study)  # one per topology of the grid
    assert bigs, "a study that loads has at least one largest case"
    for case in expand_cases(study):
        assert all(parameter(n).kind == "choice" or np.isfinite(v) for n, v in case.params.items())
    if (
        any(big.N > 60 or big.steps > 60 for big in bigs)
        or max(case_estimates(study).values()) > 50 * 2**20
    ):
        event("accepted, too large to run here")
        return  # admissible, but too large to run in a unit test
    ran = 0
    for task in case_tasks(study, expand_cases(study), "reference"):
        if task.params.get("delay_scale", 1) * 12 > 60:
            continue
        ran += 1
        for row in run_case(task):
            assert row["error"] is not None or math.isfinite(row["ise"])
    event("accepted and run" if ran else "accepted, delays too long to run here")


# --------------------------------------------------------------------------- the CLI


def _sweep_processes(cases: list[tuple[str, list[str]]], tmp_path: Path) -> list[tuple]:
    """Run ``predsync sweep`` once per case, all at once; (returncode, stderr) each."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    procs = []
    for k, (text, extra) in enumerate(cases):
        study = tmp_path / f"s{k}.toml"
        study.write_text(text)
        out = extra[extra.index("--out") + 1] if "--out" in extra else str(tmp_path / f"out{k}")
        args = [a for a in extra if a != "--out" and a != out]
        cmd = [sys.executable, "-m", "predsync", "sweep", str(study), "--out", out, *args]
        procs.append(
            subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
            )
        )
    return [(p.wait(timeout=120), p.communicate()[1]) for p in procs]


def _bad_cli_cases(tmp_path: Path) -> list[tuple[str, list[str], str]]:
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    good = PAPER + "[study]\nsteps = 20\n[grid]\nbeta = [0.1]\n"
    return [
        (PAPER + "[grid]\ndelay_scale = [1e300]\n", [], "grid.delay_scale[0]"),
        (PAPER + "[grid]\nbeta = " + "[" * 5000 + "]" * 5000 + "\n", [], "nested too deeply"),
        (good, ["--scheduler", "notaurl"], "--scheduler: expected an address"),
        (good, ["--out", "/proc/predsync-test/x"], "--out: cannot write"),
        # in-process only (the same code path; fewer interpreter start-ups)
        ("[base.generator]\nN = 2000\nsteps = 1000000\n", [], "the largest case"),
        (good, ["--out", str(afile)], "--out: expected a directory"),
        (PAPER + "[study]\nsteps = 1000000000\n", [], "study.steps"),
        (PAPER + "[grid]\nic_seed = [-1]\n", [], "grid.ic_seed[0]"),
        ("[base.generator]\nN = 100000000\n", [], "base.generator.N"),
        (PAPER + "[grid]\nbeta = [" + "9" * 400 + "]\n", [], "400 digits"),
        (PAPER + f"[random]\ndraws = {10**7}\n", [], "random.draws"),
        (good, ["--out", str(afile / "sub")], "is not a folder"),
        (good, ["--workers", "0"], "argument --workers"),
        (good, ["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "--workers: only for"),
    ]


def test_cli_bad_input_exit_2_one_line_subprocess(tmp_path: Path) -> None:
    """``predsync sweep`` as a user runs it: exit 2, one line on stderr, nothing written."""
    cases = _bad_cli_cases(tmp_path)[:4]
    results = _sweep_processes([(t, e) for t, e, _ in cases], tmp_path)
    for (_, _, needle), (code, err) in zip(cases, results, strict=True):
        assert code == 2, err
        assert err.count("\n") == 1 and err.startswith("predsync: error: "), err
        assert needle in err and "Traceback" not in err
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith("out")]
    assert (tmp_path / "afile").read_text() == "not a folder"


def test_cli_bad_input_exit_2_one_line(tmp_path: Path, capsys) -> None:
    from predsync.cli import main

    for k, (text, extra, needle) in enumerate(_bad_cli_cases(tmp_path)):
        study = tmp_path / f"s{k}.toml"
        study.write_text(text)
        out = [] if "--out" in extra else ["--out", str(tmp_path / f"out{k}")]
        try:
            code = main(["sweep", str(study), *out, *extra])
        except SystemExit as exc:  # argparse's usage errors
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2, err
        assert err.count("\n") == 1 and needle in err and "Traceback" not in err, err
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith("out")]


def test_api_raises_predsync_errors() -> None:
    """The same checks through the API (StudyError is a PredsyncError)."""
    with pytest.raises(PredsyncError):
        loads_study(PAPER + "[grid]\nsteps = [0]\n")
    sc = build_case_scenario({"delay_scale": 800.0}, paper_example())
    assert max(sc.delays().values()) == 9600
