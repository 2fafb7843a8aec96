"""The shipped measurement (docs/traces.md#the-shipped-measurement): the TSC-RMW slice, its
units, the aggregate-to-channel derivation validated on synthetic per-message traces
aggregated the way performance_test does, and the shipped channels being what the
derivation gives."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import ks_2samp

from predsync.scenario import measurement as M
from predsync.scenario.fit import gilbert_chain, lognormal, synthetic_edge
from predsync.scenario.latency import Latency
from predsync.scenario.trace import EdgeTrace

HERE = M.DATA.parent


def inverse_cdf(u, levels, quantiles):
    return np.interp(u, levels, quantiles)


@pytest.fixture(scope="module")
def runs():
    return M.load_runs()


def test_the_slice_is_small_licensed_and_sourced(runs):
    files = [p for p in M.DATA.rglob("*") if p.is_file()]
    assert len(files) == 120 and sum(p.stat().st_size for p in files) < 1_000_000
    lic = (HERE / "LICENSE").read_text()
    assert lic.startswith("MIT License") and "Open Robotics" in lic
    src = (HERE / "SOURCE.md").read_text()
    assert "9afa701b299f707181580605123ecea8cf1ad53b" in src and "osrf/TSC-RMW-Reports" in src
    assert len(runs) == 40
    for r in runs:
        assert r.config["rmw_implementation"] == "rmw_cyclonedds_cpp"
        assert (r.config["message_type"], r.config["message_rate"]) == ("Array1k", 30)
        assert r.sub["received"].size == 15 and r.pub["sent"].sum() == 437


def test_variance_column_is_s2_times_1000(runs):
    got = M.check_variance_units(runs)
    assert got["x1000: within upper bound"] == 1.0 and got["x1000: above lower bound"] > 0.98
    assert got["x1: above lower bound"] == 0.0  # as ms^2 it is far too small
    assert got["x1e+06: within upper bound"] == 0.0  # a factor 1000 more is impossible


def test_read_perf_log_refuses_other_files(tmp_path):
    (tmp_path / "x").write_text("hello\n")
    with pytest.raises(M.TraceError, match="EXPERIMENT-START"):
        M.read_perf_log(tmp_path / "x")


@pytest.mark.slow
@pytest.mark.parametrize("pct", [0, 10, 20, 30])
def test_derived_channels_are_consistent_with_the_rows(runs, pct):
    used = [r for r in runs if r.loss_pct == pct and r.sub["received"].sum() > 0]
    ch = M.derive_channel([r for r in runs if r.loss_pct == pct])
    x = M._rows(used)
    has = x["received"] > 0
    q = ch.quantiles_s * 1e3
    assert q[0] == pytest.approx(x["min"][has].min()) and q[-1] == pytest.approx(
        x["max"][has].max()
    )
    assert np.all(np.diff(q) >= 0)
    # the mixture's mean is the rows' pooled mean (the interiors keep their means)
    grid, F, n = M.latency_mixture_cdf(used)
    mean = float(np.sum(np.diff(F) * (grid[1:] + grid[:-1]) / 2)) + grid[0] * F[0]
    pooled = float(np.sum(x["received"] * np.nan_to_num(x["mean"])) / x["received"].sum())
    assert mean == pytest.approx(pooled, rel=0.02)
    assert n == int(x["received"].sum())
    c = ch.channel()
    rate = c.loss or 0.0
    if c.burst is not None:
        rate = c.burst.p_good_to_bad / (c.burst.p_good_to_bad + c.burst.p_bad_to_good)
    assert rate == pytest.approx(ch.loss.rate, rel=0.2) or ch.loss.rate < 1e-3


def test_start_up_gaps_are_not_channel_loss(runs):
    ch = M.shipped_channels()  # the derivation's, as the test above holds
    assert [ch[p]["startup_lost"] for p in (10, 20, 30)] == [87, 1108, 1715]
    assert [ch[p]["runs_without_data"] for p in (10, 20, 30)] == [0, 0, 4]
    assert ch[10]["loss"]["model"] == "bernoulli" and ch[10]["lost"] == 1
    assert ch[20]["loss"]["model"] == "gilbert_elliott"
    # and the losses counted are what the rows say, less the first second with a delivery
    for p in (10, 20, 30):
        used = [r for r in runs if r.loss_pct == p and r.sub["received"].sum() > 0]
        total = sum(int(r.sub["lost"].sum()) for r in used)
        first = sum(int(r.sub["lost"][int(np.argmax(r.sub["received"] > 0))]) for r in used)
        assert ch[p]["lost"] == total - first and ch[p]["startup_lost"] == first


def test_shipped_json_is_what_the_derivation_gives(runs):
    got = M.shipped_channels()
    for p in (0, 10, 20, 30):
        want = M.derive_channel([r for r in runs if r.loss_pct == p]).to_dict()
        assert got[p]["latency_s"]["quantiles"] == pytest.approx(want["latency_s"]["quantiles"])
        assert got[p]["loss"] == pytest.approx(want["loss"], nan_ok=True)


def test_the_fitted_channel_in_a_scenario_draws_its_loss_and_latency():
    from dataclasses import replace

    from predsync.scenario.builtin import paper_example
    from predsync.scenario.channels import Network
    from predsync.simulation.realization import realize

    ch = M.fitted_channel(20)
    sc = replace(paper_example(steps=99_999), dt=0.01, network=Network(seed=1, defaults=ch))
    d = realize(sc).message_delay[0]
    b = ch.burst
    assert abs((d < 0).mean() - b.p_good_to_bad / (b.p_good_to_bad + b.p_bad_to_good)) < 0.01
    assert d[d > 0].max() <= 59  # the largest latency seen, 586.6 ms, is 59 periods
    lat = Latency(0.01, quantiles_s=np.asarray(ch.latency_quantiles_s))
    assert np.mean(d[d > 0] > 6) == pytest.approx(lat.beyond(6), abs=0.01)


# --------------------------------------------------------------------------- validation


def aggregate(e: EdgeTrace, seconds: int) -> M.RunLog:
    """performance_test's per-second rows of a per-message trace: latency stats of the
    messages arriving in each second; a lost message counts in the second in which the next
    received one arrives."""
    rec = ~e.lost
    sec = np.where(rec, np.floor(np.nan_to_num(e.recv_time, nan=0.0)), -1).astype(int)
    idx = np.arange(len(e))
    nxt = np.minimum.accumulate(np.where(rec, idx, len(e))[::-1])[::-1]
    owner = np.where(e.lost & (nxt < len(e)), sec[np.minimum(nxt, len(e) - 1)], -1)
    x = e.latency * 1e3
    cols = {
        k: np.zeros(seconds) for k in ("received", "sent", "lost", "min", "max", "mean", "var", "t")
    }
    ok = rec & (sec < seconds)
    s = sec[ok]
    cols["received"] = np.bincount(s, minlength=seconds)[:seconds].astype(float)
    cols["lost"] = np.bincount(owner[(owner >= 0) & (owner < seconds)], minlength=seconds)[
        :seconds
    ].astype(float)
    for t in range(seconds):
        v = x[ok][s == t]
        if v.size:
            cols["min"][t], cols["max"][t], cols["mean"][t] = v.min(), v.max(), v.mean()
            cols["var"][t] = (v.var(ddof=1) if v.size > 1 else 0.0) * 1e-3  # ms^2 -> s^2 * 1000
        else:
            cols["min"][t], cols["max"][t] = np.inf, -np.inf
    return M.RunLog(0, "synthetic", {}, cols, cols)


def synthetic_runs(sampler, burst, runs=8, seconds=200, seed=0):
    """``runs`` runs of ``seconds`` s at 30 Hz, aggregated per second."""
    rng = np.random.default_rng(seed)
    logs, truth = [], []
    for _ in range(runs):
        e = synthetic_edge(30 * seconds, rng, period=1 / 30, latency=sampler, burst=burst)
        logs.append(aggregate(e, seconds))
        truth.append(e.latency[~e.lost])
    return logs, np.concatenate(truth)


def bimodal(r, n):
    fast = 0.0003 + r.gamma(3.0, 0.00005, n)
    return np.where(r.random(n) < 0.12, r.uniform(0.08, 0.3, n), fast)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, sampler, bound",
    [
        ("lognormal", lognormal(0.004, 0.7, 0.0003), 0.05),
        ("gamma", lambda r, n: r.gamma(1.5, 0.01, n), 0.05),
    ],
)
def test_latency_derivation_recovers_unimodal_laws(name, sampler, bound):
    logs, truth = synthetic_runs(sampler, (0.02, 0.3), runs=5, seconds=120)
    ch = M.derive_channel(logs)
    y = inverse_cdf(np.random.default_rng(1).random(truth.size), ch.levels, ch.quantiles_s)
    assert ks_2samp(truth, y).statistic < bound


@pytest.mark.slow
def test_latency_derivation_cannot_recover_a_bimodal_law():
    """The documented limitation: four numbers per second do not identify the shape."""
    logs, truth = synthetic_runs(bimodal, (0.02, 0.3), runs=5, seconds=120)
    ch = M.derive_channel(logs)
    y = inverse_cdf(np.random.default_rng(1).random(truth.size), ch.levels, ch.quantiles_s)
    assert ks_2samp(truth, y).statistic > 0.3
    assert np.mean(y) == pytest.approx(np.mean(truth), rel=0.05)  # but its mean holds
    assert ch.quantiles_s[-1] == pytest.approx(truth.max())


@pytest.mark.parametrize("pgb, pbg", [(0.02, 0.3), (0.005, 0.5)])
def test_loss_moments_recover_gilbert_elliott_and_placements_bracket_it(pgb, pbg):
    logs, _ = synthetic_runs(lognormal(0.004, 0.5), (pgb, pbg), seed=7)
    moments, sequence, scattered, _ = M.derive_loss(logs)
    assert moments.model == "gilbert_elliott"
    assert abs(moments.p_good_to_bad / pgb - 1) < 0.15
    assert abs(moments.p_bad_to_good / pbg - 1) < 0.15
    seq, sc = sequence.gilbert, scattered.gilbert
    assert seq.p_bad_to_good < pbg < sc.p_bad_to_good


def test_loss_moments_choose_bernoulli_for_independent_losses():
    n = np.full(500, 30)
    lost = np.random.default_rng(3).binomial(30, 0.1, 500)
    assert M.gilbert_from_counts(n, lost).model == "bernoulli"
    bursty = gilbert_chain(np.random.default_rng(4).random(15000), 0.02, 0.2).reshape(500, 30)
    got = M.gilbert_from_counts(n, bursty.sum(axis=1))
    assert got.model == "gilbert_elliott" and abs(got.p_bad_to_good / 0.2 - 1) < 0.2


def test_maxent_density_matches_its_moments():
    for mu1, var in [(0.5, 0.02), (0.1, 0.05), (0.9, 0.01), (0.3, 0.2)]:
        p = M.maxent_density(mu1, var + mu1**2)
        z = M._Z
        assert float(p @ z) == pytest.approx(mu1, abs=1e-8)
        assert float(p @ z**2) - mu1**2 == pytest.approx(var, abs=1e-8)
