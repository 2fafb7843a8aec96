"""``predsync reproduce paper``: files, figures, the HTML page and the numbers behind them."""

from __future__ import annotations

import csv
import json
import re
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from predsync.core.vocabulary import FIGURE_ORDER as METHODS
from predsync.paper.reproduce import X0_EXTRA, reproduce_paper
from predsync.paper.site import write_index
from predsync.scenario.builtin import paper_example
from predsync.simulation.simulate import simulate

PNGS = {
    # name: minimal (width, height) in pixels; fig3_output.png is drawn only where output
    # feedback differs from state feedback (not with the shipped zero initial states)
    "fig2_exosystem.png": (700, 450),
    "fig3_state.png": (1400, 900),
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
    assert "fig3_output.png" not in page and not (out / "fig3_output.png").exists()
    for name in (*TABLES, "paper_summary.json"):
        assert f'href="{name}"' in page, name
    # answer, parameters, edges, exactness, metrics, load per node, load totals
    assert page.count("<table") >= 7
    for edge in summary["exactness"]:
        assert f'<td class="l">{edge.replace("->", " → ")}</td>' in page
    for run in summary["metrics"]:
        assert f'<td class="l">{run}</td>' in page
    for key in ("full_window_arrays", "C_max", "C_bound", "shift_register"):
        assert f"<code>{key}</code>" in page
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


def test_write_index_links_other_studies(tmp_path):  # noqa: D103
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


# ---- the page: answer first, links, no missing-value markers ---------------------------


class _Page(HTMLParser):
    """The tables (by id), links and text of an HTML page, read with the standard library."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[dict]]] = {}
        self.links: list[str] = []
        self.text: list[str] = []
        self.order: list[str] = []  # "table:<id>" and "img:<src>" in document order
        self._table: list[list[dict]] | None = None
        self._cell: dict | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table = self.tables.setdefault(a.get("id") or f"#{len(self.tables)}", [])
            self.order.append(f"table:{a.get('id', '')}")
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = {"text": "", "value": a.get("data-value"), "tag": tag}
            self._table[-1].append(self._cell)
        for key in ("href", "src"):
            if key in a:
                self.links.append(a[key])
        if tag == "img":
            self.order.append(f"img:{a['src']}")

    def handle_endtag(self, tag):
        if tag == "table":
            self._table = None
        elif tag in ("td", "th"):
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell["text"] += data


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text())
    return page


def _table_rows(table: list[list[dict]]) -> dict[str, dict[str, dict]]:
    """``{first cell text: {header: cell}}`` of a table with one header row."""
    head = [c["text"].strip() for c in table[0]]
    return {r[0]["text"].strip(): dict(zip(head, r, strict=True)) for r in table[1:]}


def test_index_leads_with_the_four_method_table_of_independent_runs(paper, independent_runs):
    out, summary = paper
    page = _parse(out / "index.html")
    assert page.order[0] == "table:answer"  # the answer comes before any figure or table
    rows = _table_rows(page.tables["answer"])
    T_max = 27  # T_4 of the paper example: the longest delay path 0 -> 1 -> 3 -> 4 (4 + 11 + 12)
    exact_res = independent_runs["state"]["exact"]
    k_exact = max(exact_res.exactness().values())
    assert k_exact == 15  # edge 3->4 at T_3 = 15 (Lemma 1)
    assert len(rows) == 4
    for method in METHODS:
        res = independent_runs["state"][method]
        label = {
            "delay-free": "(a) without communication delays",
            "uncompensated": "(b) without delay compensation",
            "exact": "(c) with delay compensation (exact)",
            "propagated": "(d) method of Xu et al. 2017 (propagated)",
        }[method]
        row = rows[label]
        assert float(row["ISE"]["value"]) == pytest.approx(_ise(res), rel=1e-12)
        peak = float(np.max(np.linalg.norm(res.e, axis=2)))
        assert float(row["peak |e|"]["value"]) == pytest.approx(peak, rel=1e-12)
        settled = _settling(res)
        cell = row["synchronized from k"]
        assert (cell["text"] == "never") if settled is None else int(cell["value"]) == settled
        exact_cell = row[f"predictions exact from k (T_max = {T_max})"]
        if method == "exact":
            assert int(exact_cell["value"]) == k_exact <= T_max
        else:
            assert exact_cell["value"] is None and exact_cell["text"] == "–"
    sentence = "".join(page.text)
    assert "synchronize from k = 43" in sentence and "exact from k = 15 on" in sentence
    assert summary["headline"] in " ".join(sentence.split())


def test_output_feedback_is_one_line_with_the_measured_difference(paper):
    out, summary = paper
    text = " ".join("".join(_parse(out / "index.html").text).split())
    assert summary["output_minus_state_max_abs"] == 0.0
    assert "is identical to state feedback" in text
    assert "the largest difference over all trajectories and methods is 0 " in text
    assert "fig3_output.png" not in summary["files"]


def test_the_output_feedback_figure_is_drawn_where_it_differs(tmp_path, monkeypatch):
    import predsync.paper.reproduce as rp

    monkeypatch.setattr(rp, "_max_diff", lambda a, b: 0.125)
    s = reproduce_paper(tmp_path, quiet=True, steps=40)
    assert (tmp_path / "fig3_output.png").exists() and "fig3_output.png" in s["files"]
    text = " ".join("".join(_parse(tmp_path / "index.html").text).split())
    assert "differs from state feedback by at most 0.125" in text
    assert 'src="fig3_output.png"' in (tmp_path / "index.html").read_text()


def _copy_site(out: Path, tmp_path: Path) -> Path:
    """A copy of the paper's output directory, to add other studies to."""
    site = tmp_path / "site"
    site.mkdir()
    for f in out.iterdir():
        (site / f.name).write_bytes(f.read_bytes())
    return site


def _pages(out: Path) -> list[Path]:
    return sorted(out.rglob("*.html"))


def _check_site(out: Path) -> None:
    """Every page: shared frame, no missing-value markers, every link resolves."""
    pages = _pages(out)
    assert pages
    for page_path in pages:
        raw = page_path.read_text()
        page = _parse(page_path)
        text = "".join(page.text)
        assert '<header class="site">' in raw, page_path
        for bad in ("<NA>", "&lt;NA&gt;", "NaN", "NaT"):
            assert bad not in raw, (page_path, bad)
        assert not re.search(r">\s*(None|null|undefined)\s*<", raw), page_path
        assert not re.search(r"\bnan\b", text, re.IGNORECASE), page_path
        for link in page.links:
            target = link.split("#")[0]
            if not target:
                continue
            assert "://" not in target, (page_path, link)
            assert (page_path.parent / target).resolve().is_file(), (page_path, link)


def test_every_page_has_the_frame_no_na_and_no_dead_link(paper):
    out, _ = paper
    _check_site(out)


def test_study_pages_share_the_frame_and_are_linked(paper, tmp_path):
    import pandas as pd

    from predsync.report.html import find_site_root, frame_table, write_page

    site = _copy_site(paper[0], tmp_path)
    study_dir = site / "studies" / "demo"
    study_dir.mkdir(parents=True)
    df = pd.DataFrame(
        {
            "case": ["a", "b"],
            "topology": pd.array(["chain", pd.NA], dtype="string"),
            "ise": [1.5, float("nan")],
            "error": [None, "gain design failed"],
        }
    )
    columns, rows = frame_table(df)
    write_page(
        study_dir / "index.html",
        "study.html.j2",
        "Study: demo",
        site_root=find_site_root(study_dir),
        study={"name": "demo", "description": "two cases"},
        headline=["demo: 2 cases"],
        parameters=[("steps", 300), ("beta", 0.25, "coupling gain")],
        results={"columns": columns, "rows": rows, "total": len(df)},
    )
    write_index(site)
    index = (site / "index.html").read_text()
    assert 'href="studies/demo/index.html"' in index
    study = (study_dir / "index.html").read_text()
    assert 'href="../../index.html"' in study and "gain design failed" in study
    # the three missing values (pandas NA, NaN, None) print as dashes
    assert study.count("<td>–</td>") + study.count('<td class="l">–</td>') == 3
    _check_site(site)


def test_sir_page_leads_with_delta_and_shares_the_site(paper, tmp_path):
    from predsync.sir.study import reproduce_sir

    site = _copy_site(paper[0], tmp_path)
    s = reproduce_sir(site, quiet=True, D=2.0, T=12.0, n_traj=3)
    assert 'href="index.html"' in (site / "sir.html").read_text()  # the index exists: linked
    write_index(site)
    assert 'href="sir.html"' in (site / "index.html").read_text()
    page = _parse(site / "sir.html")
    assert page.order[0] == "table:answer"
    (head, row) = page.tables["answer"]
    cells = {h["text"]: c for h, c in zip(head, row, strict=True)}
    assert float(cells["Delta"]["value"]) == s["delta"]
    assert float(cells["urban peak without compensation"]["value"]) == s["peak_uncompensated"]
    assert float(cells["urban peak with compensation"]["value"]) == s["peak_compensated"]
    assert s["delta"] == pytest.approx(s["peak_uncompensated"] - s["peak_compensated"])
    assert cells["people"]["text"] == f"{round(s['delta'] * 4e6):,}"
    # the Delta table: one cell per combination, the numbers of the summary
    pivot = page.tables["delta-table"]
    values = sorted(float(c["value"]) for r in pivot[1:] for c in r[2:])
    assert values == sorted(r["delta"] for r in s["delta_table"])
    # parameters as a table, not a JSON dump
    assert '"population"' not in (site / "sir.html").read_text()
    assert "<code>population</code>" in (site / "sir.html").read_text()
    _check_site(site)


def _nav(path: Path) -> list[tuple[str, str, bool]]:
    """``(href, label, current)`` of the links in a page's ``<nav>``."""
    nav = re.search(r"<nav>(.*?)</nav>", path.read_text(), re.S).group(1)
    links = re.findall(r'<a href="([^"]*)"( class="current")?>([^<]*)</a>', nav)
    return [(href, label, bool(cur)) for href, cur, label in links]


def test_navigation_labels_are_the_pages_own(paper, tmp_path):
    from predsync.report.html import find_site_root, write_page

    study = {"study": {"name": "demo", "description": ""}, "headline": ["demo"]}
    study["results"] = {"columns": [], "rows": [], "total": 0}
    # a study page outside DIR/studies/NAME: its own index.html, under its own label
    alone = tmp_path / "alone"
    write_page(alone / "index.html", "study.html.j2", "Study: demo", **study)
    assert _nav(alone / "index.html") == [("index.html", "Study: demo", True)]
    assert "Paper example" not in (alone / "index.html").read_text()
    # a site whose index.html is a live run's page (any page not of the paper reproduction)
    site = tmp_path / "live"
    write_page(site / "index.html", "study.html.j2", "Live run: x", nav_label="Live run", **study)
    sdir = site / "studies" / "demo"
    write_page(sdir / "index.html", "study.html.j2", "Study: demo", site_root=site, **study)
    assert _nav(sdir / "index.html") == [
        ("../../index.html", "Live run", False),
        ("index.html", "Study: demo", True),
    ]
    (site / "sir.html").write_text("<html><title>not ours</title></html>")  # a foreign file
    write_page(site / "index.html", "study.html.j2", "Live run: x", nav_label="Live run", **study)
    assert _nav(site / "index.html") == [
        ("index.html", "Live run", True),
        ("studies/demo/index.html", "Study: demo", False),
    ]
    # the paper reproduction's pages keep their names, and see the study by its label
    full = _copy_site(paper[0], tmp_path)
    write_page(
        full / "studies" / "demo" / "index.html", "study.html.j2", "Study: demo",
        site_root=find_site_root(full / "studies" / "demo"), **study,
    )  # fmt: skip
    write_index(full)
    assert _nav(full / "index.html")[0] == ("index.html", "Paper example", True)
    assert ("studies/demo/index.html", "Study: demo", False) in _nav(full / "index.html")
