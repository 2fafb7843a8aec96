"""The vehicle platoon under real V2V networks (docs/platoon.md#networks).

Independent checks: the exactness claim under bounds against the recorded predictions and
observer states, and ``T_i(tau_bar)`` against the analysis of an ideal-network platoon whose
delays are the bounds; ``playout`` against that ideal-network run; the realized ages and
fills against the result Dataset; the report's metrics against a second formulation from the
written netCDF file (spacing errors from the regulated outputs, ``e_{i-1} - e_i``).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import predsync
from predsync.platoon.model import (
    V2V_NETWORKS,
    PlatoonSpec,
    V2VNetwork,
    platoon_scenario,
    platoon_toml,
)
from predsync.platoon.report import NOMINAL, network_rows, network_runs, reproduce_platoon
from predsync.scenario.channels import edge_channels
from predsync.scenario.files import scenario_diff
from predsync.simulation.comparison import dataset_of
from predsync.theory.analysis import scenario_analysis

SHORT = PlatoonSpec(duration=2.0)


def _ideal_with_bounds(sc):
    """The same platoon over the ideal network, every delay replaced by its bound tau_bar."""
    slow = sc.with_edges(
        [
            replace(e, delay=ch.bound, channel=None)
            for e, ch in zip(sc.edges, edge_channels(sc), strict=True)
        ]
    )
    return replace(slow, network=None)


def test_the_v2v_file_is_the_first_network_variant():
    path = Path(__file__).resolve().parents[1] / "scenarios" / "platoon_v2v.toml"
    net = V2V_NETWORKS[0]
    assert (
        scenario_diff(predsync.load_scenario(path), platoon_scenario(network=net), atol=1e-12) == []
    )
    strip = lambda t: [ln for ln in t.splitlines() if not ln.startswith("K = ")]  # noqa: E731
    assert strip(path.read_text()) == strip(platoon_toml(network=net))
    # the jitter and margin are whole periods of dt = 10 ms: 30 ms -> 3, 60 ms -> 6
    ch = predsync.load_scenario(path).network.defaults
    assert (ch.jitter, ch.loss, ch.margin) == (3, 0.1, 6)


def test_within_the_bound_the_platoon_is_exact_from_T_of_tau_bar():
    """Freshest, jitter 0-30 ms and 10 % loss within the margin: no fill, every agent edge's
    prediction equals the true future xi_i(k + tau_bar) from T_i(tau_bar) on, and T_i(tau_bar)
    is the T of the ideal-network platoon with delays tau_bar."""
    sc = platoon_scenario(SHORT, V2V_NETWORKS[0])
    res = predsync.simulate(sc, method="exact", receive="freshest")
    s = res.summary()
    slow = _ideal_with_bounds(sc)
    T = scenario_analysis(slow).T
    assert {str(i): t for i, t in T.items() if i} == s["T"]
    ds = res.to_dataset()
    bound = ds.edge_bound.values[:, None]
    age = ds.message_age.values
    k = np.arange(age.shape[1])[None, :]
    used = (age >= 0) & (k >= bound)
    assert used.any() and (age[used] <= bound[np.nonzero(used)[0], 0]).all()  # the hypothesis held
    assert int(ds.fill.values.sum()) == 0 == sum(s["fill_steps"].values())
    assert s["within_bound"] and s["lost_messages"] > 0
    tb = {(e.source, e.target): ch.bound for e, ch in zip(sc.edges, edge_channels(sc), strict=True)}
    K = res.steps
    for (i, r), P in res.predictions.items():
        t_i, h = T[i], tb[(i, r)]
        truth = res.xi[h : K + 1, i - 1]  # xi_i(k + tau_bar), k = 0..K - tau_bar
        err = np.abs(P[: K + 1 - h] - truth).max(axis=1) / (1 + np.abs(truth).max(axis=1))
        assert err[t_i:].max() <= 1e-9, (i, r)
        assert s["prediction_exact_from"][f"{i}->{r}"] <= t_i


def test_playout_over_jitter_is_the_ideal_platoon_with_delays_tau_bar():
    net = V2VNetwork("j30", "jitter 0-30 ms", jitter_s=0.03)
    sc = platoon_scenario(SHORT, net)
    slow = _ideal_with_bounds(sc)
    a = predsync.simulate(sc, method="exact", receive="playout")
    b = predsync.simulate(slow, method="exact")
    for xa, xb in zip(a.x, b.x, strict=True):
        np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-12 * (1 + np.abs(xb).max()))
    np.testing.assert_allclose(a.xi, b.xi, rtol=0, atol=1e-12 * (1 + np.abs(b.xi).max()))


def test_beyond_the_bound_the_platoon_fills_and_keeps_its_gaps():
    sc = platoon_scenario(SHORT, V2V_NETWORKS[3])  # jitter 50 ms, design for 20 ms
    runs = network_runs(V2V_NETWORKS[3], SHORT)
    s = runs["exact"].summary()
    ds = runs["exact"].to_dataset()
    assert not s["within_bound"]
    assert sum(s["fill_steps"].values()) == int(ds.fill.values.sum()) > 0
    age, bound = ds.message_age.values, ds.edge_bound.values[:, None]
    assert (age > bound).any()
    assert sc.edges[0].channel.bound == sc.edges[0].delay + 2
    for res in runs.values():
        assert all(np.isfinite(x).all() for x in res.x)
    assert all(r["smallest_gap"] > 7.9 for r in network_rows(runs, SHORT))
    assert runs[NOMINAL].summary()["receive"] == "nominal"


def _independent(ds: xr.Dataset, observer: str, spec: PlatoonSpec) -> dict[str, float]:
    """Peak spacing error, string ratio and smallest gap from the regulated outputs e."""
    e = ds.e.sel(observer=observer).values[:, :, 0]  # (k, car)
    lead = np.zeros((e.shape[0], 1))
    err = np.concatenate([lead, e], axis=1)[:, :-1] - e  # gap_i - d = e_{i-1} - e_i
    d = spec.gap + spec.gap_change * (1 - ds.v.sel(observer=observer).values[:, 5])
    peak = np.abs(err).max(axis=0)
    return {
        "max_peak_spacing_error": peak.max(),
        "string_ratio": (peak[1:] / peak[:-1]).max(),
        "smallest_gap": (d[:, None] + err).min(),
        "fill_steps": float(ds.fill.sel(observer=observer).values.sum()),
    }


def test_report_metrics_equal_an_independent_computation_from_the_dataset(tmp_path):
    spec = PlatoonSpec(duration=3.0)
    net = V2V_NETWORKS[2]  # Gilbert-Elliott bursts: beyond the bound, with fills
    summary = reproduce_platoon(tmp_path, quiet=True, spec=spec, networks=(net,))
    assert (
        json.loads((tmp_path / "platoon_summary.json").read_text())["networks"][0]["key"] == net.key
    )
    rows = summary["networks"][0]["rows"]
    ds = xr.open_dataset(tmp_path / f"platoon_{net.key}.nc", engine="scipy")
    labels = list(ds.observer.values)
    assert labels == ["delay-free", "uncompensated", "exact", "propagated", NOMINAL]
    for label, row in zip(labels, rows, strict=True):
        ind = _independent(ds, label, spec)
        for key in ("max_peak_spacing_error", "string_ratio", "smallest_gap"):
            assert row[key] == pytest.approx(ind[key], rel=1e-9, abs=1e-12), (label, key)
        if "fill_steps" in row:
            assert row["fill_steps"] == ind["fill_steps"]
    exact = rows[2]
    assert exact["fill_steps"] > 0 and exact["within_bound"] is False
    assert exact["T_max"] == max(scenario_analysis(platoon_scenario(spec, net)).T.values())
    page = (tmp_path / "platoon.html").read_text()
    assert net.title in page and "platoon_network.png" in page
    assert (tmp_path / "platoon_network.png").stat().st_size > 10_000
    csv = (tmp_path / "platoon_network.csv").read_text().splitlines()
    assert len(csv) == 1 + len(rows) and csv[0].startswith("network,method,receive")


def test_the_dataset_of_a_network_run_keeps_the_realization():
    runs = {
        "exact": predsync.simulate(platoon_scenario(PlatoonSpec(duration=0.5), V2V_NETWORKS[0]))
    }
    ds = dataset_of(runs)
    md = ds.message_delay.sel(observer="exact").values
    assert (
        (md == -1) | ((md >= ds.delay.values[:, None]) & (md <= ds.delay.values[:, None] + 3))
    ).all()
    assert (md == -1).any()
