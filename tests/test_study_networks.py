"""Robustness studies: the network parameters of a study file (docs/studies.md).

Checked at load (one line naming the field; the values refused are ``NETWORK_BAD`` of
``test_study_files.py``), a case's channels against a scenario file
written by hand with the same keys, and a tiny robustness study end-to-end on the embedded
cluster, whose bands are checked against the table and whose exact runs are checked against
the claim of docs/networks.md: ``playout`` within the bound is the ideal network with delays
``tau_bar``, and ``freshest`` is exact from ``T_i(tau_bar)``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pandas as pd
import pytest

from predsync.cli import main
from predsync.core.errors import StudyError
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import edge_channels
from predsync.scenario.files import load_scenario
from predsync.scenario.model import Edge
from predsync.simulation.realization import realize
from predsync.simulation.simulate import simulate
from predsync.studies import build_case_scenario, load_study

ROOT = Path(__file__).resolve().parents[1]
PAPER = '[base]\nscenario = "paper"\n'
#: the paper's edges (j, i, tau_{j,i}), Section 6.1, in file order
PAPER_EDGES = [(0, 1, 4), (0, 2, 5), (1, 2, 6), (1, 3, 11), (1, 4, 3), (2, 4, 10), (3, 4, 12)]


def test_cli_bad_network_value_exit_2_nothing_written(tmp_path: Path, capsys) -> None:
    study = tmp_path / "s.toml"
    study.write_text(PAPER + "[grid]\nloss = [0.5, 1.5]\n")
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{study}: grid.loss[1]" in err and "[0, 1)" in err
    assert not out.exists()


# --------------------------------------------------------------------------- channels


def _hand_written(tmp_path: Path, edge_keys: list[str], extra: str) -> Path:
    """The paper example's file with the given keys added to its seven [[edges]] tables."""
    text = (ROOT / "scenarios" / "paper_example.toml").read_text()
    head, *tables = text.split("[[edges]]")
    assert len(tables) == 7
    edited = [
        t.replace("weight = 1.0\n", f"weight = 1.0\n{k}\n", 1)
        for t, k in zip(tables, edge_keys, strict=True)
    ]
    path = tmp_path / "hand.toml"
    path.write_text(head + "[[edges]]".join(["", *edited]) + extra)
    return path


def test_case_channels_are_those_of_a_hand_written_file(tmp_path: Path) -> None:
    """jitter 2, loss 0.1, a burst, true_delay = delay + 1, tau_bar = delay + 2 + 1, seed 7,
    playout, agent 2's clock one step ahead: the same channels, realization and run."""
    params = {
        "jitter": 2,
        "loss": 0.1,
        "burst_p_good_to_bad": 0.05,
        "burst_p_bad_to_good": 0.5,
        "delay_mismatch": 1,
        "bound_offset": 1,
        "network_seed": 7,
        "receive": "playout",
        "clock_offset_2": 1,
    }
    case = build_case_scenario(params, paper_example(), steps=80)
    true_delay = [5, 6, 7, 12, 4, 11, 13]  # delay + 1, written out
    bound = [7, 8, 9, 14, 6, 13, 15]  # delay + jitter + 1
    keys = [
        f"jitter = 2\nloss = 0.1\nburst = {{p_good_to_bad = 0.05, p_bad_to_good = 0.5}}\n"
        f"true_delay = {t}\nbound = {b}"
        for t, b in zip(true_delay, bound, strict=True)
    ]
    path = _hand_written(tmp_path, keys, "\n[network]\nseed = 7\n")
    text = path.read_text().replace(
        'controller = "state"', 'controller = "state"\nreceive = "playout"'
    )
    agents = text.split("[[agents]]")  # agent 2 is the third piece
    agents[2] = "\nclock_offset = 1" + agents[2]
    path.write_text("[[agents]]".join(agents))
    hand = load_scenario(path).with_steps(80)
    assert edge_channels(case) == edge_channels(hand)
    assert [ch.true_delay for ch in edge_channels(case)] == true_delay
    assert [ch.bound for ch in edge_channels(case)] == bound
    assert case.protocol.receive == hand.protocol.receive == "playout"
    assert [ag.clock_offset for ag in case.agents] == [ag.clock_offset for ag in hand.agents]
    assert [ag.clock_offset for ag in hand.agents] == [0, 1, 0, 0]
    np.testing.assert_array_equal(realize(case).message_delay, realize(hand).message_delay)
    assert (realize(case).message_delay == -1).any()  # the losses are there
    a = simulate(case, method="exact", engine="reference").metrics()["ise"]
    b = simulate(hand, method="exact", engine="reference").metrics()["ise"]
    assert a == b


def test_mismatch_never_below_one_step_and_study_values_win(tmp_path: Path) -> None:
    """delay_mismatch = -4: true_delay = max(1, delay - 4); the study's jitter replaces a
    jitter the base file gives an edge."""
    path = _hand_written(tmp_path, ["jitter = 5"] * 7, "")
    base = load_scenario(path)
    case = build_case_scenario({"delay_mismatch": -4, "jitter": 1}, base)
    assert [ch.true_delay for ch in edge_channels(case)] == [1, 1, 2, 7, 1, 6, 8]
    assert [ch.jitter for ch in edge_channels(case)] == [1] * 7
    arrival = realize(case).message_delay
    assert arrival.min() >= 1 and arrival[4].max() <= 2  # edge 1 -> 4: true delay 1, jitter 1
    scaled = build_case_scenario({"delay_scale": 2.0, "delay_1_3": 9}, base)
    assert [ch.jitter for ch in edge_channels(scaled)] == [5] * 7  # kept under delay changes
    assert [ch.bound for ch in edge_channels(scaled)] == [13, 15, 17, 14, 11, 25, 29]
    with pytest.raises(StudyError, match="bound_offset.*below its delay"):
        build_case_scenario({"bound_offset": -2}, paper_example())


# --------------------------------------------------------------------------- end to end

TINY = """
[study]
name = "tiny_net"
methods = ["exact"]
steps = 60
seed = 3
plot = {kind = "band", x = "jitter", panels = "receive", y = ["ise", "ise_ratio", "max_exact_from"]}
[base]
scenario = "paper"
[grid]
receive = ["freshest", "playout"]
jitter = [0, 2]
[random]
draws = 3
[random.params]
network_seed = { int = [0, 1000000] }
"""


def _T(jitter: int) -> dict[int, int]:
    """T_i(tau_bar) by networkx: the longest path from 0 with weights tau + jitter."""
    g = nx.DiGraph()
    g.add_weighted_edges_from((j, i, tau + jitter) for j, i, tau in PAPER_EDGES)
    return {
        i: int(nx.dag_longest_path_length(g.subgraph(nx.ancestors(g, i) | {i})))
        for i in range(1, 5)
    }


def test_tiny_robustness_study_end_to_end(tmp_path: Path, capsys) -> None:
    study = tmp_path / "tiny_net.toml"
    study.write_text(TINY)
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--workers", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 2 * 2 * 3 and df["error"].isna().all()
    # the bands of the summary: 5 % <= median <= 95 %, and the numbers of the table
    assert summary["draws"] == 3 and set(summary["by_x"]) == {
        f"exact/state receive='{r}'" for r in ("freshest", "playout")
    }
    for name, med in summary["by_x"].items():
        m, r = name.split("/")[0], name.split("'")[1]
        for x, v in med.items():
            lo, hi = summary["band_x"][name][x]
            assert lo <= v <= hi
            ise = df[(df["method"] == m) & (df["receive"] == r) & (df["jitter"] == int(x))]["ise"]
            assert len(ise) == 3 and math.isclose(v, float(np.median(ise)), rel_tol=1e-12)
            assert math.isclose(lo, float(np.percentile(ise, 5)), rel_tol=1e-12)
            assert math.isclose(hi, float(np.percentile(ise, 95)), rel_tol=1e-12)
    # the ratio to the same draw without jitter, by hand from the table
    ratio = summary["metrics_by_x"]["ise_ratio"]
    for r in ("freshest", "playout"):
        ex = df[(df["method"] == "exact") & (df["receive"] == r)]
        by_seed = ex.pivot_table(index="network_seed", columns="jitter", values="ise")
        assert ratio[f"exact/state receive='{r}'"]["0"] == 1.0
        want = float(np.median(by_seed[2] / by_seed[0]))
        assert math.isclose(ratio[f"exact/state receive='{r}'"]["2"], want, rel_tol=1e-12)
    # within the bound (tau_bar = delay + jitter): playout is the ideal network with delays
    # tau_bar, for every realization; freshest is exact from T_i(tau_bar) on every edge
    exact = df[df["method"] == "exact"]
    for jitter in (0, 2):
        ideal = paper_example(steps=60)
        ideal = ideal.with_edges([Edge(j, i, tau + jitter) for j, i, tau in PAPER_EDGES])
        want = simulate(ideal, method="exact", engine="reference").metrics()["ise"]
        got = exact[(exact["jitter"] == jitter) & (exact["receive"] == "playout")]["ise"]
        assert np.allclose(got, want, rtol=1e-9, atol=0), (jitter, list(got), want)
        fresh = exact[(exact["jitter"] == jitter) & (exact["receive"] == "freshest")]
        T = _T(jitter)
        assert (fresh["max_exact_from"] <= max(T[1], T[2], T[3])).all()
        assert (fresh["T_max"] == T[4]).all()
    # the page: the figure, the band lines of the headline
    page = (out / "index.html").read_text()
    assert 'src="summary.png"' in page and "5% and 95% over the 3 draws" in page
    assert (out / "summary.png").stat().st_size > 10_000


def test_shipped_robustness_studies_load() -> None:
    """The shipped network studies parse, vary what their names say and plot bands."""
    sizes = {}
    for path in sorted((ROOT / "studies").glob("net_*.toml")):
        st = load_study(path)
        assert st.plot["kind"] == "band", path
        sizes[st.name] = st.n_cases
    assert set(sizes) >= {
        "net_jitter", "net_loss", "net_burst", "net_mismatch", "net_clock",
        "net_tradeoff", "net_dag_jitter", "net_dag_loss",
    }  # fmt: skip
    assert load_study(ROOT / "studies" / "net_jitter.toml").grid["jitter"] == list(range(11))
    assert load_study(ROOT / "studies" / "net_mismatch.toml").grid["delay_mismatch"] == list(
        range(-5, 6)
    )
    assert sum(sizes.values()) <= 2000  # make studies stays minutes on two cores


def test_the_clock_and_route_change_studies_vary_what_they_say() -> None:
    """net_clock_estimate: offsets -5..5, drift 0..200 ppm, trusted vs estimate, every
    policy; net_route_change: +0..+8 at mid-run, fixed vs adaptive."""
    st = load_study(ROOT / "studies" / "net_clock_estimate.toml")
    assert st.grid["clock_offset"] == list(range(-5, 6))
    assert st.grid["clock_drift"] == [0.0, 100.0, 200.0] and st.steps > 10_000
    assert st.grid["clock"] == ["trusted", "estimate"]
    assert st.grid["receive"] == ["freshest", "playout", "nominal"]
    rc = load_study(ROOT / "studies" / "net_route_change.toml")
    assert rc.grid["route_change"] == list(range(9)) and rc.grid["horizons"] == [
        "fixed",
        "adaptive",
    ]
    assert rc.plot["lines"] == "horizons"


def test_a_route_change_case_is_re_planned_in_the_reference_engine() -> None:
    """A batched study runs an adaptive case in the reference engine; the row carries the
    fills (counted here from the run itself) and exact_again_from."""
    from predsync.studies.task import CaseTask, run_case

    params = {"route_change": 4, "horizons": "adaptive"}
    sc = build_case_scenario(params, paper_example(), steps=200)
    assert all(
        ch.changes == ((100, e.delay + 4),)
        for e, ch in zip(sc.edges, edge_channels(sc), strict=True)
    )
    res = simulate(sc)
    rows = run_case(
        CaseTask("c", 0, params, ("exact",), ("state",), "batched", base=paper_example(), steps=200)
    )
    row = rows[0]
    assert row["error"] is None and row["engine"] == "reference"
    assert row["fill_steps"] == int(res.network.fill_steps().sum()) > 0
    again = [res.network.exact_again_from(e) for e in res.network.adaptive.raises]
    assert row["exact_again_from"] == max(again) < 200
    fixed = run_case(
        CaseTask("c", 0, {"route_change": 4}, ("exact",), ("state",), "batched",
                 base=paper_example(), steps=200)
    )[0]  # fmt: skip
    assert fixed["engine"] == "batched" and fixed["exact_again_from"] is None
    assert fixed["fill_steps"] > row["fill_steps"]
