"""``predsync reproduce paper``: files, figures, the HTML page and the numbers behind them."""

from __future__ import annotations

import csv
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from predsync.report.paper import X0_EXTRA, reproduce_paper, write_index
from predsync.scenarios import paper_example
from predsync.simulate import simulate
from predsync.vocabulary import FIGURE_ORDER as METHODS

PNGS = {
    # name: minimal (width, height) in pixels
    "fig2_exosystem.png": (700, 450),
    "fig3_state.png": (1400, 900),
    "fig3_output.png": (1400, 900),
    "fig3_output_x0.png": (1400, 1100),
    "fig_exactness.png": (1000, 500),
    "fig_observer.png": (1200, 350),
}
TABLES = ("metrics.csv", "exactness.csv", "load.csv")


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("paper")
    summary = reproduce_paper(out, quiet=True)
    return out, summary


@pytest.fixture(scope="module")
def independent_runs() -> dict[str, dict]:
    """The same runs, simulated here and not through the report module."""
    sc = paper_example()
    agents = []
    for ag in sc.agents:
        x0 = np.zeros(ag.n)
        x0[: len(X0_EXTRA)] = X0_EXTRA
        agents.append(replace(ag, x0=x0, xhat0=np.zeros(ag.n)))
    sc_x0 = replace(sc, agents=tuple(agents))
    cases = {"state": (sc, "state"), "output": (sc, "output"), "output-x0": (sc_x0, "output")}
    return {
        key: {m: simulate(s, method=m, controller=c) for m in METHODS}
        for key, (s, c) in cases.items()
    }


def _ise(res) -> float:
    e = np.asarray(res.e, float)
    return float(
        sum(np.dot(e[k, i], e[k, i]) for k in range(e.shape[0]) for i in range(e.shape[1]))
    )


def _settling(res, tol: float = 1e-3) -> int | None:
    worst = [
        max(np.linalg.norm(res.e[k, i]) for i in range(res.e.shape[1])) for k in range(len(res.e))
    ]
    for k0 in range(len(worst)):
        if all(w < tol for w in worst[k0:]):
            return k0
    return None


def test_files_exist(paper):
    out, summary = paper
    for name in [*PNGS, *TABLES, "tables.txt", "paper_summary.json", "index.html"]:
        assert (out / name).is_file(), name
        assert (out / name).stat().st_size > 0, name
    assert set(summary["figures"]) == set(PNGS)


@pytest.mark.parametrize("name", sorted(PNGS))
def test_pngs_are_valid_images(paper, name):
    out, _ = paper
    with Image.open(out / name) as im:
        im.verify()
    with Image.open(out / name) as im:
        assert im.format == "PNG"
        w, h = im.size
        min_w, min_h = PNGS[name]
        assert min_w <= w <= 2500 and min_h <= h <= 2500, (name, im.size)
        # not a blank canvas
        arr = np.asarray(im.convert("L"))
        assert arr.std() > 5


def test_index_references_every_png_and_table(paper):
    out, summary = paper
    page = (out / "index.html").read_text()
    assert page.startswith("<!DOCTYPE html>")
    for name in PNGS:
        assert f'src="{name}"' in page, name
    for name in (*TABLES, "paper_summary.json"):
        assert f'href="{name}"' in page, name
    assert page.count("<table>") >= 4  # metrics, exactness, load per node, load totals
    for edge in summary["exactness"]:
        assert f'<td class="l">{edge.replace(">", "&gt;")}</td>' in page
    for run in summary["metrics"]:
        assert f'<td class="l">{run}</td>' in page
    for key in ("full_window_arrays", "C_max", "C_bound", "shift_register"):
        assert f"<th>{key}</th>" in page
    assert "<script" not in page
    # every image has a caption
    assert page.count("<figcaption>") == len(PNGS)


def test_metrics_equal_independent_recomputation(paper, independent_runs):
    _, summary = paper
    for key, by_method in independent_runs.items():
        for method, res in by_method.items():
            m = summary["metrics"][key][method]
            assert m["ise"] == pytest.approx(_ise(res), rel=1e-12, abs=1e-14)
            peak = float(np.max(np.linalg.norm(res.e, axis=2)))
            assert m["peak_abs_e"] == pytest.approx(peak, rel=1e-12)
            assert m["settling_step"] == _settling(res)
            final = float(np.max(np.linalg.norm(res.e[-1], axis=1)))
            assert m["final_abs_e"] == pytest.approx(final, rel=1e-9, abs=1e-18)


def test_metrics_csv_matches_json(paper):
    out, summary = paper
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * len(METHODS)
    for r in rows:
        m = summary["metrics"][r["run"]][r["method"]]
        assert float(r["ise"]) == pytest.approx(m["ise"], rel=1e-12)
        assert (r["settling_step"] or None) == (
            None if m["settling_step"] is None else str(m["settling_step"])
        )


def test_exact_beats_uncompensated_and_propagated(paper):
    _, summary = paper
    for key in ("state", "output", "output-x0"):
        m = summary["metrics"][key]
        assert m["exact"]["ise"] < m["uncompensated"]["ise"]
        assert m["exact"]["ise"] < m["propagated"]["ise"]
        assert m["delay-free"]["ise"] <= m["exact"]["ise"]
        assert m["uncompensated"]["settling_step"] is None  # Fig. 3b: no synchronization
        assert m["exact"]["settling_step"] is not None


def test_output_feedback_with_shipped_ics_equals_state_feedback(paper, independent_runs):
    _, summary = paper
    assert summary["output_equals_state"] is True
    assert summary["output_minus_state_max_abs"] == 0.0
    for method in METHODS:
        a, b = independent_runs["output"][method], independent_runs["state"][method]
        np.testing.assert_array_equal(a.e, b.e)
        for ua, ub in zip(a.u, b.u, strict=True):
            np.testing.assert_array_equal(ua, ub)
        assert summary["metrics"]["output"][method] == summary["metrics"]["state"][method]
    # the extra run is different: the Luenberger observer is visible
    assert (
        summary["metrics"]["output-x0"]["exact"]["ise"]
        > summary["metrics"]["state"]["exact"]["ise"]
    )


def test_exactness_table_beside_T(paper, independent_runs):
    out, summary = paper
    res = independent_runs["state"]["exact"]
    expected = {f"{i}->{r}": k0 for (i, r), k0 in res.exactness().items()}
    assert summary["prediction_exact_from"] == expected
    assert set(expected) == {"1->2", "1->3", "1->4", "2->4", "3->4"}
    for edge, row in summary["exactness"].items():
        sender = int(edge.split("->")[0])
        assert row["T_sender"] == summary["T"][str(sender)]
        assert row["prediction_exact_from"] <= row["T_sender"]  # Lemma 1
        assert row["within_T"] is True
    assert summary["T"] == {"0": 0, "1": 4, "2": 10, "3": 15, "4": 27}
    assert summary["w"] == {"0": 24, "1": 21, "2": 9, "3": 11, "4": 0}


def test_communication_load(paper):
    _, summary = paper
    load = summary["load"]
    assert (load["full_window_arrays"], load["C_max"], load["C_bound"], load["shift_register"]) == (
        57,
        114,
        476,
        14,
    )
    per_node = load["per_node"]
    assert sum(r["received_arrays"] for r in per_node) == 57
    assert sum(r["sent_arrays"] for r in per_node) == 57


def test_tables_text_is_what_was_printed(paper):
    out, _ = paper
    text = (out / "tables.txt").read_text()
    assert re.search(r"state\s+exact\s+\d", text)
    assert "prediction_exact_from" in text and "shift_register = 14" in text


def test_write_index_links_other_studies(tmp_path):
    # no paper reproduction in this directory: still a valid page
    (tmp_path / "sir.html").write_text("<html></html>")
    for name in ("beta-sweep", "delays"):
        (tmp_path / "studies" / name).mkdir(parents=True)
        (tmp_path / "studies" / name / "index.html").write_text("<html></html>")
    (tmp_path / "studies" / "no-index").mkdir()
    page = write_index(tmp_path).read_text()
    assert 'href="sir.html"' in page
    assert 'href="studies/beta-sweep/index.html"' in page
    assert 'href="studies/delays/index.html"' in page
    assert "no-index" not in page
    assert "predsync reproduce paper --out DIR" in page


def test_index_of_paper_links_sir_when_present(paper):
    out, _ = paper
    assert "sir.html" not in (out / "index.html").read_text()
    (out / "sir.html").write_text("<html></html>")
    try:
        page = write_index(out).read_text()
        assert 'href="sir.html"' in page and 'src="fig3_state.png"' in page
    finally:
        (out / "sir.html").unlink()
        write_index(out)


def test_summary_is_json_roundtrip(paper):
    out, summary = paper
    assert json.loads((out / "paper_summary.json").read_text()) == json.loads(json.dumps(summary))
