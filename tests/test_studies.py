"""Studies: parsing, case expansion, resume (with corrupted parts), a worker killed mid-sweep.

The tests that need Dask share one two-worker cluster (the ``client`` fixture).
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from predsync.cli import main
from predsync.core.errors import PredsyncError
from predsync.scenario.builtin import PAPER_DELAYS, paper_example
from predsync.simulation.simulate import simulate
from predsync.studies import (
    build_case_scenario,
    case_tasks,
    consolidate,
    draw_params,
    expand_cases,
    headline_lines,
    load_study,
    loads_study,
    run_case,
    run_study,
    scale_delay,
    summarize,
    write_part,
)

PAPER_GRID = """
[study]
name = "t"
methods = ["exact", "propagated"]
steps = {steps}
[base]
scenario = "paper"
[grid]
beta = [0.1, 0.2, 0.25, 0.3, 0.4]
delay_scale = [0.5, 1.0, 1.5{more}]
"""


def paper_grid(steps: int = 60, more: str = "") -> str:
    return PAPER_GRID.format(steps=steps, more=more)


# --------------------------------------------------------------------------- parsing


def test_grid_size_is_product_and_order() -> None:
    st = loads_study(paper_grid())
    cases = expand_cases(st)
    assert st.n_cases == len(cases) == 5 * 3
    assert [c.index for c in cases] == list(range(15))
    assert cases[0].params == {"beta": 0.1, "delay_scale": 0.5}
    assert cases[1].params == {"beta": 0.1, "delay_scale": 1.0}  # last key fastest
    assert len({c.case_id for c in cases}) == 15
    assert st.methods == ("exact", "propagated") and st.controllers == ("state",)


def test_grid_times_random_draws_and_limit() -> None:
    text = """
[study]
seed = 7
[base.generator]
N = 6
[grid]
topology = ["layered", "chain"]
[random]
draws = 4
[random.params]
seed = { int = [0, 1000000] }
mean_in_degree = { uniform = [1.0, 3.0] }
"""
    st = loads_study(text)
    assert st.n_cases == 8
    cases = expand_cases(st)
    assert len(cases) == 8
    # common random numbers: the same draws for each grid point
    assert [c.params["seed"] for c in cases[:4]] == [c.params["seed"] for c in cases[4:]]
    assert [c.case_id for c in expand_cases(st, limit=3)] == [c.case_id for c in cases[:3]]


def test_random_draws_reproducible_by_seed() -> None:
    text = """
[study]
seed = {seed}
[base]
scenario = "paper"
[random]
draws = {draws}
[random.params]
beta = {{ uniform = [0.05, 0.6] }}
delay_scale = {{ choice = [0.5, 1.0, 2.0] }}
ic_seed = {{ int = [1, 1000000] }}
"""
    a = expand_cases(loads_study(text.format(seed=3, draws=20)))
    b = expand_cases(loads_study(text.format(seed=3, draws=20)))
    c = expand_cases(loads_study(text.format(seed=4, draws=20)))
    longer = expand_cases(loads_study(text.format(seed=3, draws=50)))
    assert [x.params for x in a] == [x.params for x in b]
    assert [x.case_id for x in a] == [x.case_id for x in b]
    assert [x.params for x in a] != [x.params for x in c]
    assert [x.params for x in longer[:20]] == [x.params for x in a]  # draw k independent of count
    for case in a:
        assert 0.05 <= case.params["beta"] <= 0.6
        assert case.params["delay_scale"] in (0.5, 1.0, 2.0)
        assert isinstance(case.params["ic_seed"], int)
    assert draw_params(loads_study(text.format(seed=3, draws=20)), 5) == a[5].params


def test_delay_scaling_rounds_half_up_and_at_least_one() -> None:
    assert scale_delay(5, 0.5) == 3  # 2.5 -> 3 (half up, not banker's 2)
    assert scale_delay(3, 0.5) == 2  # 1.5 -> 2
    assert scale_delay(1, 0.5) == 1  # 0.5 -> 1
    assert scale_delay(1, 0.25) == 1  # 0.25 -> 0 -> at least 1
    assert scale_delay(11, 0.75) == 8  # 8.25 -> 8
    assert scale_delay(12, 1.25) == 15
    for s in (0.5, 0.75, 1.25, 3.0):
        sc = build_case_scenario({"delay_scale": s}, paper_example())
        assert sc.delays() == {
            e: max(1, int(np.floor(s * t + 0.5))) for e, t in PAPER_DELAYS.items()
        }
    sc = build_case_scenario({"delay_scale": 2.0, "delay_3_4": 1}, paper_example())
    assert sc.delays()[(3, 4)] == 1 and sc.delays()[(1, 3)] == 22  # per-edge after scaling


def test_case_scenario_parameters() -> None:
    base = paper_example()
    sc = build_case_scenario(
        {"beta": 0.3, "x0_std": 2.0, "ic_seed": 5, "v0_scale": 3.0, "steps": 40}, base, None
    )
    assert sc.protocol.beta == 0.3 and sc.steps == 40
    assert np.allclose(sc.exosystem.v0, [3.0, 0.0])
    x0 = [ag.x0 for ag in sc.agents]
    again = build_case_scenario({"x0_std": 2.0, "ic_seed": 5}, base)
    assert all(np.array_equal(a, b.x0) for a, b in zip(x0, again.agents, strict=True))
    redesigned = build_case_scenario({"q_weight": 3.0}, base, redesign_gains=True)
    assert all(ag.K is None for ag in redesigned.agents)
    gen = build_case_scenario({"N": 7, "seed": 3}, None, {"topology": "chain", "steps": 50})
    assert gen.N == 7 and gen.steps == 50 and len(gen.edges) == 7


def test_run_case_rows_and_error_rows() -> None:
    st = loads_study(paper_grid(steps=80))
    task = case_tasks(st, expand_cases(st, limit=1), "reference")[0]
    rows = run_case(task)
    assert [(r["method"], r["controller"]) for r in rows] == [
        ("exact", "state"),
        ("propagated", "state"),
    ]
    ex = rows[0]
    assert ex["error"] is None and ex["ise"] > 0 and ex["T_max"] >= ex["max_exact_from"] >= 0
    assert rows[1]["max_exact_from"] is None
    bad = loads_study(paper_grid().replace("beta = [0.1, 0.2, 0.25, 0.3, 0.4]", "beta = [0.9]"))
    rows = run_case(case_tasks(bad, expand_cases(bad, limit=1), "reference")[0])
    assert all(r["ise"] is None and "protocol.beta" in r["error"] for r in rows)


BAD_STUDIES = [
    ('[base]\nscenario = "paper"\n[grid]\nbeta = [0.1, -1]\n', "grid.beta[1]"),
    ('[base]\nscenario = "paper"\n[grid]\nbogus = [1]\n', "grid.bogus"),
    ('[base]\nscenario = "paper"\n[grid]\ndelay_scale = [1, 1]\n', "grid.delay_scale"),
    ('[base]\nscenario = "paper"\n[grid]\ndelay_2_3 = [4]\n', "grid.delay_2_3"),
    ('[base]\nscenario = "paper"\n[grid]\nN = [4]\n', "grid.N"),
    ('[base]\nscenario = "paper"\n[grid]\nq_weight = [1, 2]\n', "grid.q_weight"),
    ('[base]\nscenario = "nope.toml"\n', "base.scenario"),
    ("[study]\nname = 'x'\n", "base"),
    ('[base]\nscenario = "paper"\n[study]\nmethods = ["exact", "magic"]\n', "study.methods[1]"),
    ('[base]\nscenario = "paper"\n[study]\ncontrollers = ["pid"]\n', "study.controllers[0]"),
    ('[base]\nscenario = "paper"\n[study]\nengine = "gpu"\n', "study.engine"),
    ('[base]\nscenario = "paper"\n[study]\ncolour = 1\n', "'colour'"),
    ('[base]\nscenario = "paper"\n[random]\ndraws = 0\n', "random.draws"),
    (
        '[base]\nscenario = "paper"\n[random]\ndraws = 3\n'
        "[random.params]\nbeta = {normal = [0, 1]}\n",
        "random.params.beta.normal",
    ),
    (
        '[base]\nscenario = "paper"\n[random]\ndraws = 3\n'
        "[random.params]\nsteps = {uniform = [1, 9]}\n",
        "random.params.steps.uniform",
    ),
    ("[base.generator]\nN = 5\nwings = 2\n", "'wings'"),
    ("[base.generator]\nN = 0\n", "base.generator.N"),
    ("[base\nscenario = 1\n", "malformed TOML"),
]


@pytest.mark.parametrize(("text", "field"), BAD_STUDIES)
def test_bad_study_names_the_field(text: str, field: str) -> None:
    with pytest.raises(PredsyncError) as info:
        loads_study(text)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(field) or field in msg


def test_cli_bad_study_exit_2_nothing_written(tmp_path: Path, capsys) -> None:
    study = tmp_path / "bad.toml"
    study.write_text('[base]\nscenario = "paper"\n[grid]\nbeta = [0.1, "x"]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "grid.beta[1]" in err
    assert not out.exists()
    assert main(["sweep", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert not out.exists()


def test_shipped_studies_parse() -> None:
    root = Path(__file__).resolve().parents[1] / "studies"
    ds = load_study(root / "delay_scale.toml")
    assert ds.grid["delay_scale"][0] == 0.5 and ds.grid["delay_scale"][-1] == 3.0
    assert len(ds.methods) == 4
    br = load_study(root / "beta_range.toml")
    assert len(br.grid["beta"]) == 20 and all(0 < b < 2 / 3 for b in br.grid["beta"])
    mc = load_study(root / "monte_carlo.toml")
    assert mc.n_cases == 1000
    sizes = [c.params["N"] for c in expand_cases(mc)]
    assert min(sizes) >= 5 and max(sizes) <= 50


# --------------------------------------------------------------------------- Dask runs


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.CRITICAL,
        ) as cluster,
        Client(cluster) as c,
    ):
        yield c


def _comparable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=["runtime_s"]).reset_index(drop=True)


def test_resume_skips_done_cases(tmp_path: Path, client) -> None:
    marks = tmp_path / "marks"
    marks.mkdir()

    def counting(task):  # pickled by value (local function)
        (marks / f"{task.case_id}.{os.getpid()}.{time.monotonic_ns()}").touch()
        return run_case(task)

    st = loads_study(paper_grid())
    out = tmp_path / "out"
    first = run_study(st, out, scheduler=client, limit=6, progress=False, case_fn=counting)
    assert first.executed == 6 and first.skipped == 0 and len(list(marks.iterdir())) == 6
    assert len(first.table) == 12
    with pytest.raises(PredsyncError, match="--resume"):
        run_study(st, out, scheduler=client, progress=False, case_fn=counting)
    second = run_study(st, out, scheduler=client, resume=True, progress=False, case_fn=counting)
    assert second.skipped == 6 and second.executed == 9
    done = [p.name.split(".")[0] for p in marks.iterdir()]
    assert len(done) == 15 and len(set(done)) == 15  # every case ran exactly once
    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == 30 and not table.duplicated(["case_id", "method", "controller"]).any()
    assert list(table["case"].unique()) == list(range(15))
    third = run_study(st, out, scheduler=client, resume=True, progress=False, case_fn=counting)
    assert third.executed == 0 and len(list(marks.iterdir())) == 15
    csv = pd.read_csv(out / "results.csv")
    assert len(csv) == 30
    assert (out / "summary.png").stat().st_size > 0 and (out / "index.html").exists()
    # a part of the wrong shape is not a done case: it is run again and the reason logged
    ids = list(dict.fromkeys(table["case_id"]))
    parts = {cid: out / "parts" / f"{cid}.json" for cid in ids}
    doc = {cid: json.loads(p.read_text()) for cid, p in parts.items()}
    bad = {
        "not valid JSON": parts[ids[0]].read_text()[: len(parts[ids[0]].read_text()) // 2],
        "expected an object with keys": "{}",
        "expected an object with keys case_id": json.dumps([1, 2]),
        "got ['case_id', 'rows']": json.dumps({k: doc[ids[3]][k] for k in ("case_id", "rows")}),
        "1 rows, expected 2": json.dumps({**doc[ids[4]], "rows": doc[ids[4]]["rows"][:1]}),
        "it holds case": json.dumps(doc[ids[0]]),  # another case's part under this name
        "no metrics and no error": json.dumps(
            {**doc[ids[6]], "rows": [{**r, "ise": None} for r in doc[ids[6]]["rows"]]}
        ),
        "missing ise": json.dumps(
            {
                **doc[ids[7]],
                "rows": [{k: v for k, v in r.items() if k != "ise"} for r in doc[ids[7]]["rows"]],
            }  # fmt: skip
        ),
        "ise = nan is not a finite number": json.dumps(
            {**doc[ids[8]], "rows": [{**r, "ise": float("nan")} for r in doc[ids[8]]["rows"]]}
        ),
        "a second row for exact/state": json.dumps(
            {**doc[ids[9]], "rows": [doc[ids[9]]["rows"][0]] * 2}
        ),
        "a row of case": json.dumps(
            {**doc[ids[10]], "rows": [{**r, "case_id": ids[0]} for r in doc[ids[10]]["rows"]]}
        ),
    }
    victims = {}
    for k, (reason, text) in enumerate(bad.items()):
        cid = ids[k]
        victims[cid] = reason
        parts[cid].write_text(text)
    assert len(victims) == len(bad)
    logged: list[str] = []
    before = len(list(marks.iterdir()))
    fourth = run_study(
        st, out, scheduler=client, resume=True, progress=False, case_fn=counting, log=logged.append
    )
    assert fourth.executed == len(bad) and fourth.skipped == 15 - len(bad) and not fourth.failed
    assert len(list(marks.iterdir())) == before + len(bad)
    named = [line for line in logged if "/parts/" in line or "parts/" in line]
    assert len(named) == len(bad)
    for cid, reason in victims.items():
        (line,) = [x for x in named if f"parts/{cid}.json" in x]
        assert reason in line and "runs again" in line and "\n" not in line, (reason, line)
    assert _comparable(fourth.table).equals(_comparable(third.table))
    assert not (fourth.table["ise"].isna() & fourth.table["error"].isna()).any()


def test_a_stub_part_is_never_a_finished_case(tmp_path: Path) -> None:
    """consolidate() skips a stub and the headline says the table covers 14 of 15 cases."""
    st = loads_study(paper_grid(steps=30))
    cases = expand_cases(st)
    for case, task in zip(cases, case_tasks(st, cases, "reference"), strict=True):
        write_part(tmp_path, case, run_case(task))
    stub = tmp_path / "parts" / f"{cases[4].case_id}.json"
    stub.write_text(
        json.dumps({"case_id": cases[4].case_id, "params": cases[4].params, "rows": []})
    )
    df = consolidate(st, cases, tmp_path)
    summary = summarize(st, df, n_cases=len(cases))
    assert summary["cases"] == 14 and summary["missing"] == 1 and 4 not in set(df["case"])
    assert headline_lines(summary)[0].startswith("t: 14 of 15 cases (1 missing")


def test_non_finite_metrics_are_an_error_row(monkeypatch) -> None:
    import importlib

    module = importlib.import_module("predsync.simulation.simulate")  # run_case imports it per call
    real = module.simulate

    def overflowing(*args, **kwargs):
        res = real(*args, **kwargs)
        res.e[-1] = np.inf
        return res

    monkeypatch.setattr(module, "simulate", overflowing)
    st = loads_study(paper_grid(steps=30))
    rows = run_case(case_tasks(st, expand_cases(st, limit=1), "reference")[0])
    assert all(r["ise"] is None and "non-finite result (ise = inf" in r["error"] for r in rows)
    assert all(r["n_agents"] == 4 and r["steps"] == 30 and r["runtime_s"] > 0 for r in rows)


def test_rows_that_are_not_a_finished_case_are_a_failure(tmp_path: Path, client) -> None:
    st = loads_study(paper_grid(steps=30))

    def sloppy(task):
        rows = run_case(task)
        if task.index == 1:
            rows[0]["ise"] = float("nan")
        if task.index == 2:
            rows = rows[:1]
        return rows

    res = run_study(st, tmp_path, scheduler=client, limit=4, progress=False, case_fn=sloppy)
    assert res.executed == 2 and len(res.failed) == 2
    why = dict(res.failed)
    ids = [c.case_id for c in expand_cases(st, 4)]
    assert "ise = nan is not a finite number" in why[ids[1]]
    assert "1 rows, expected 2" in why[ids[2]]
    assert sorted(res.table["case"].unique()) == [0, 3]
    assert res.summary["missing"] == 2
    assert sorted(p.name for p in (tmp_path / "parts").iterdir()) == sorted(
        f"{c.case_id}.json" for c in expand_cases(st, 4) if c.index in (0, 3)
    )


def test_grid_over_steps_sweeps(tmp_path: Path, client) -> None:
    """``[grid] steps = [...]``: one ``steps`` column, each case run to its own horizon."""
    text = PAPER_GRID.replace("steps = {steps}\n", "").replace(
        "delay_scale = [0.5, 1.0, 1.5{more}]", "steps = [50, 100]"
    )
    st = loads_study(text)
    res = run_study(st, tmp_path, scheduler=client, progress=False)
    assert res.executed == 10 and not res.failed
    df = pd.read_parquet(tmp_path / "results.parquet")
    assert list(df.columns).count("steps") == 1 and len(df) == 20
    assert (df["steps"] == df.groupby("case_id")["steps"].transform("first")).all()
    ex = df[df["method"] == "exact"].set_index(["beta", "steps"])["ise"]
    direct = simulate(paper_example(steps=100).with_protocol(beta=0.3), method="exact").e
    assert math.isclose(ex[(0.3, 100)], float(np.sum(direct**2)), rel_tol=1e-9)
    assert math.isclose(ex[(0.3, 50)], float(np.sum(direct[:51] ** 2)), rel_tol=1e-9)


def test_killed_worker_costs_no_case(tmp_path: Path, client) -> None:
    text = paper_grid(steps=300, more=", 2.0, 2.5, 3.0")  # 30 cases
    st = loads_study(text.replace("[study]\n", '[study]\nengine = "reference"\n'))
    cases = expand_cases(st)  # the reference: the same cases in a plain loop, no Dask
    for case, task in zip(cases, case_tasks(st, cases, "reference"), strict=True):
        write_part(tmp_path / "loop", case, run_case(task))
    reference = consolidate(st, cases, tmp_path / "loop")

    killed: list[int] = []
    in_flight: list[int] = []

    def kill_one(n_done: int, cl) -> None:
        if n_done == 3 and not killed:
            busy = cl.processing()
            addr, pid = max(cl.run(os.getpid).items(), key=lambda kv: len(busy.get(kv[0], ())))
            in_flight.append(len(busy.get(addr, ())))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    res = run_study(
        st, tmp_path / "killed", scheduler=client, progress=False, on_case_done=kill_one
    )
    assert killed and killed[0] not in client.run(os.getpid).values()
    assert in_flight[0] >= 1  # the killed worker was running a case
    assert res.failed == [] and res.executed == 30
    table = pd.read_parquet(tmp_path / "killed" / "results.parquet")
    assert not table.duplicated(["case_id", "method", "controller"]).any()
    pd.testing.assert_frame_equal(_comparable(table), _comparable(reference))


def test_cli_sweep_limit_local_cluster(tmp_path: Path, capsys) -> None:
    study = tmp_path / "s.toml"
    study.write_text(paper_grid())
    out = tmp_path / "out"
    code = main(
        ["sweep", str(study), "--out", str(out), "--limit", "4", "--workers", "1", "--json"]
    )
    assert code == 0
    import json

    summary = json.loads(capsys.readouterr().out)
    assert summary["cases"] == 4 and summary["executed"] == 4
    assert "gain_over_propagated" in summary
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 8 and set(df.columns) >= {
        "beta",
        "delay_scale",
        "ise",
        "peak_abs_e",
        "settling_step",
        "max_exact_from",
        "T_max",
        "runtime_s",
    }
    assert consolidate(load_study(study), expand_cases(load_study(study), 4), out).equals(df)
    page = (out / "index.html").read_text()
    assert "<NA>" not in page and ">nan<" not in page and 'src="summary.png"' in page
    assert page.count("<tr>") >= 9  # the parameter table and 8 result rows


def test_resume_of_a_finished_study_needs_no_cluster(tmp_path: Path, monkeypatch) -> None:
    """All parts valid: nothing is dispatched; an output error after that is one line."""
    st = loads_study(paper_grid(steps=30))
    cases = expand_cases(st, limit=3)
    for case, task in zip(cases, case_tasks(st, cases, "reference"), strict=True):
        write_part(tmp_path, case, run_case(task))
    res = run_study(st, tmp_path, scheduler="tcp://127.0.0.1:1", resume=True, limit=3,
                    progress=False)  # fmt: skip
    assert res.executed == 0 and res.skipped == 3 and res.engine == "none"
    assert len(res.table) == 6 and res.summary["missing"] == 0

    import predsync.studies.runner as runner

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(runner, "consolidate", full)
    with pytest.raises(PredsyncError, match=r"^--out: cannot write the results to .*No space left"):
        run_study(st, tmp_path, resume=True, limit=3, progress=False)
