"""Results that describe themselves, time in seconds, the report object, and the small things.

``reference`` and ``F_i`` in the Dataset, ``duration`` and ``--duration`` / ``--steps 30s``,
``ise_s``, ``--settle-tol``, ``predsync.analyze`` (the text ``predsync analyze`` prints, and its
HTML), ``SimulationResult.plot()``, a short ``repr(scenario)``; ``run --method all`` with the
network's columns; ``analyze paper-example``, ``--out x``, a top-level key after ``[network]``.
Each number against its definition computed here (a brute-force settling step, the integral of
the samples).
"""

from __future__ import annotations

import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import predsync
from predsync.core.errors import PredsyncError, ScenarioError
from predsync.scenario.builtin import paper_example
from predsync.scenario.files import loads_scenario
from predsync.theory.wellposed import IllPosedWarning

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "predsync", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )


def test_the_dataset_holds_the_reference_and_every_agents_F():
    sc = predsync.load_scenario(ROOT / "scenarios" / "platoon.toml").with_steps(60)
    res = predsync.simulate(sc)
    ds = res.to_dataset()
    for i in range(sc.N):
        F = np.asarray(sc.reference_map(i + 1))
        np.testing.assert_array_equal(ds.F.values[i], F)
        np.testing.assert_array_equal(ds.reference.values[:, i], -(res.v @ F.T))
    np.testing.assert_allclose(ds.e, ds.y - ds.reference, atol=1e-12)


def _settling_brute(abs_e: np.ndarray, tol: float):
    worst = abs_e.max(axis=1)
    for k in range(len(worst)):
        if (worst[k:] < tol).all():
            return k
    return None


@pytest.mark.parametrize("tol", [1e-3, 0.05, "2%", "0.5%"])
def test_the_settling_tolerance_and_the_ise_in_seconds(tol):
    sc = predsync.load_scenario(ROOT / "scenarios" / "platoon.toml").with_steps(1500)
    res = predsync.simulate(sc, settle_tol=tol, record="outputs")
    m = res.metrics()
    peak = res.abs_e.max()
    thr = float(tol.rstrip("%")) / 100 * peak if isinstance(tol, str) else tol
    assert m["settle_tol"] == pytest.approx(thr)
    assert m["settling_step"] == _settling_brute(res.abs_e, thr)
    assert m["ise_s"] == pytest.approx(sc.dt * float((res.abs_e**2).sum()), rel=1e-12)
    s = res.summary()
    assert s["ise_s"] == m["ise_s"] and s["settle_tol_spec"] == tol
    assert res.to_dataset().attrs["ise_s"] == m["ise_s"]
    with pytest.raises(PredsyncError, match="settle_tol: expected a number > 0"):
        predsync.simulate(sc, settle_tol=0)
    assert "ise_s" not in predsync.simulate(paper_example(steps=30)).metrics()  # no dt


def test_duration_in_files_the_api_and_the_cli(tmp_path):
    text = (ROOT / "scenarios" / "transmission_zero.toml").read_text()
    assert loads_scenario(text).steps == 800  # duration = 40.0 at dt = 0.05
    sc = loads_scenario(text.replace("duration = 40.0", 'duration = "2s"'))
    assert sc.steps == 40
    with pytest.raises(ScenarioError, match="duration: expected steps .* or duration"):
        loads_scenario(text.replace("duration = 40.0", "duration = 40.0\nsteps = 10"))
    no_dt = paper_example().to_toml().replace("steps = 300", "duration = 3.0")
    with pytest.raises(ScenarioError, match="duration: a duration in seconds needs the sampling"):
        loads_scenario(no_dt)
    with pytest.warns(IllPosedWarning, match="transmission zero at s = 2j"):
        assert predsync.simulate(sc, duration="1s").steps == 20
    path = tmp_path / "tz.toml"
    path.write_text(text)
    for args in (["--steps", "1.5s"], ["--duration", "1500ms"]):
        out = _cli("run", str(path), *args, "--json")
        assert out.returncode == 0, out.stderr
        import json

        assert json.loads(out.stdout)["steps"] == 30
    bad = _cli("run", "paper-example", "--duration", "3s")
    assert bad.returncode == 2 and "--duration: a duration in seconds needs" in bad.stderr
    bad = _cli("run", str(path), "--steps", "3 parsecs")
    assert bad.returncode == 2 and "--steps: expected an integer >= 1 or a time" in bad.stderr


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)


def test_analyze_returns_the_report_the_cli_prints():
    rep = predsync.analyze(paper_example())
    out = _cli("analyze", "paper-example")
    assert out.returncode == 0, out.stderr
    assert out.stdout.rstrip("\n") == str(rep) == repr(rep)
    assert rep["T"]["4"] == 27 and rep.warnings == []
    html = rep._repr_html_()
    tags = _Tags()
    tags.feed(html)
    assert tags.tags.count("tr") == 1 + 5 and "details" in tags.tags  # header + nodes 0..4
    assert "predsync.analyze: paper-example" in html
    # the H_i of the header: w_i + 1 for a sender, 0 for a sink (agent 4)
    assert "w_i + 1 for a sender, 0 for a sink" in out.stdout
    assert rep["H"]["4"] == 0 and all(rep["H"][a] == rep["w"][a] + 1 for a in "123")
    js = _cli("analyze", "paper-example", "--json")
    import json

    assert json.loads(js.stdout)["T"] == rep["T"]


def test_result_plot_and_dataset_plots(tmp_path):
    sc = predsync.load_scenario(ROOT / "scenarios" / "platoon.toml").with_steps(300)
    res = predsync.simulate(sc, intersample=5)
    fig = res.plot(agents=[1, 8])
    assert [ax.get_ylabel() for ax in fig.axes] == ["output y_i", "|e_i|", "|xi_i - v|"]
    assert fig.axes[-1].get_xlabel().startswith("time")
    fig.savefig(tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 10_000
    from predsync.simulation.plotting import plot_dataset

    ds = predsync.compare(sc.with_steps(100), observers=["exact", "propagated"])
    fig2 = plot_dataset(ds, "abs_e")
    assert [ax.get_title() for ax in fig2.axes] == ["exact", "propagated"]
    assert fig2.axes[0].get_yscale() == "log"
    with pytest.raises(PredsyncError, match="var: expected a variable over k"):
        plot_dataset(ds, "nonsense")


def test_repr_of_a_scenario_is_one_short_line():
    sc = predsync.random_scenario(N=1000, steps=50, seed=1)
    text = repr(sc)
    assert "\n" not in text and len(text) < 200
    assert text.startswith("<Scenario") and "N = 1000 agents" in text
    assert str(sc) == text
    q = predsync.load_scenario(ROOT / "scenarios" / "quadrotors.toml")
    assert "dt = 0.05 s (30 s)" in repr(q) and "a real network (seed 1)" in repr(q)
    assert repr(q.agent(3)) == "<Agent 'q3': n = 3, m = 1, p = 1; continuous; F given; plant u_max>"


def test_method_all_carries_the_network_columns():
    """The rows of run --method all (its text is checked by tests/test_docs.py: docs/results.md
    quotes predsync run scenarios/quadrotors.toml --method all)."""
    from predsync.simulation.comparison import (
        compare_results,
        comparison_rows,
        format_comparison,
        format_network,
    )

    q = predsync.load_scenario(ROOT / "scenarios" / "quadrotors.toml")
    results = compare_results(q, steps=200)
    rows = {r["observer"]: r for r in comparison_rows(results)}
    assert rows["delay-free"]["within_bound"] is None
    assert rows["exact"]["fill_steps"] > 0 and rows["exact"]["lost_messages"] > 0
    exact = results["exact"].network_summary()
    assert rows["exact"]["fill_steps"] == sum(exact["fill_steps"].values())
    head = format_comparison(list(rows.values()), q.dt).splitlines()[0]
    assert "bound" in head and "fill steps" in head
    lines = format_network(results)
    assert lines[0].startswith("network: receive freshest, send full; realization seed 1")
    assert lines[1] == f"guarantee (exact): {exact['guarantee']}"
    assert lines[2].endswith("(max age / fill steps)") and len(lines) == 3 + len(q.edges)


def test_the_small_things(tmp_path):
    # --out x writes x.nc (the help's FILE.nc) and x.csv beside it
    out = _cli("run", "paper-example", "--steps", "20", "--out", "x", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv", "x.nc"]
    assert xr.open_dataset(tmp_path / "x.nc").attrs["steps"] == 20
    # --out FILE.csv would put netCDF in a .csv: refused in one line, pointing at --csv
    out = _cli("run", "paper-example", "--steps", "20", "--out", "y.csv", cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "expected a netCDF file (FILE.nc" in out.stderr and "--csv y.csv" in out.stderr
    assert not (tmp_path / "y.csv").exists()
    # a top-level key after [network] is named as one
    text = paper_example().to_toml() + "\n[network]\nseed = 1\nsteps = 60\n"
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(text)
    assert str(exc.value).startswith(
        "<string>: network: 'steps' is a top-level key, not a key of [network]"
    )
    text = paper_example().to_toml().replace("[protocol]", "[protocol]\ndt = 0.1")
    with pytest.raises(ScenarioError, match="protocol: 'dt' is a top-level key"):
        loads_scenario(text)
    # live --help no longer says playout falls back to the freshest older message first
    helptext = _cli("live", "--help").stdout
    assert "else the oldest newer one at least tau old, else the freshest older" in " ".join(
        helptext.split()
    )
