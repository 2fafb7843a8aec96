"""Per-message traces (docs/traces.md): the reader's round trip and every refusal, the fits
recovering known parameters from synthetic traces, draws of a fitted channel against the
trace (two-sample KS), and ``[network] trace`` replay."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.stats import ks_2samp

from predsync.core.errors import PredsyncError, TraceError
from predsync.scenario.fit import (
    QUANTILE_LEVELS,
    fit_bernoulli,
    fit_edge,
    fit_gilbert,
    fit_latency,
    fit_loss,
    fit_trace,
    format_table,
    gilbert_chain,
    lognormal,
    synthetic_edge,
    synthetic_trace,
)
from predsync.scenario.trace import EdgeTrace, Trace, read_trace, write_trace_csv

HEADER = "edge_from,edge_to,send_time,recv_time\n"


def write(tmp_path: Path, body: str, header: str = HEADER) -> Path:
    p = tmp_path / "t.csv"
    p.write_text(header + body)
    return p


def test_reads_edges_in_order_of_first_appearance(tmp_path):
    p = write(tmp_path, "2,3,0.0,0.01\n0,1,0.0,0.002\n2,3,0.1,\n0,1,0.1,nan\n0,1,0.2,0.25\n")
    tr = read_trace(p)
    assert list(tr.edges) == [(2, 3), (0, 1)]
    e = tr.edges[(0, 1)]
    np.testing.assert_array_equal(e.send_time, [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(e.lost, [False, True, False])
    np.testing.assert_allclose(e.latency, [0.002, np.nan, 0.05])
    assert tr.messages == 5 and tr.source == str(p)


def test_names_and_node_map(tmp_path):
    p = write(tmp_path, "leader,car1,0.0,0.01\ncar1,car2,0.0,0.01\n")
    assert list(read_trace(p).edges) == [("leader", "car1"), ("car1", "car2")]
    tr = read_trace(p, nodes={"leader": 0, "car1": 1, "car2": 2}, edges=[(0, 1), (1, 2)])
    assert list(tr.edges) == [(0, 1), (1, 2)]


def test_integer_indices_alongside_a_node_map(tmp_path):
    p = write(tmp_path, "leader,1,0.0,0.01\n1,2,0.0,0.01\n")
    assert list(read_trace(p, nodes={"leader": 0}).edges) == [(0, 1), (1, 2)]


def test_columns_in_any_order_and_extra_columns(tmp_path):
    p = write(tmp_path, "x,0.01,0,0.0,1\n", header="note,recv_time,edge_from,send_time,edge_to\n")
    tr = read_trace(p)
    np.testing.assert_allclose(tr.edges[(0, 1)].latency, [0.01])


def test_ties_in_send_time_keep_file_order(tmp_path):
    p = write(tmp_path, "0,1,0.0,0.02\n0,1,0.0,0.01\n")
    np.testing.assert_allclose(read_trace(p).edges[(0, 1)].recv_time, [0.02, 0.01])


@pytest.mark.parametrize(
    "body, kw, line, fragment",
    [
        ("0,1,0.0,0.1\n0,1,abc,0.2\n", {}, 3, "send_time: non-numeric value 'abc'"),
        ("0,1,0.0,0.1\n0,1,0.1,1e-3x\n", {}, 3, "recv_time: non-numeric value '1e-3x'"),
        ("0,1,0.0,0.1\n0,1,,0.2\n", {}, 3, "send_time: missing"),
        ("0,1,inf,0.1\n", {}, 2, "send_time: not finite"),
        ("0,1,0.0,inf\n", {}, 2, "recv_time: not finite"),
        ("0,1,0.0,0.1\n0,1,0.1,0.05\n", {}, 3, "recv_time: recv before send: 0.05 < send_time 0.1"),
        (
            "0,1,0.0,0.1\n0,1,0.2,0.3\n0,1,0.1,0.2\n",
            {},
            4,
            "send_time: unsorted: 0.1 after 0.2 on edge 0 -> 1",
        ),
        ("0,1,0.0,0.1\n1,2,0.0,0.1\n", {"edges": [(0, 1)]}, 3, "unknown edge 1 -> 2"),
        (
            "a,b,0.0,0.1\nb,zz,0.0,0.1\n",
            {"nodes": {"a": 0, "b": 1}},
            3,
            "edge_to: unknown node 'zz'",
        ),
        (",1,0.0,0.1\n", {}, 2, "edge_from: empty endpoint"),
        # U1: epoch milliseconds / nanoseconds among epoch seconds
        (
            "0,1,1700000000.0,1700000000.01\n0,1,1700000000010,1700000000020\n",
            {},
            3,
            "send_time: mixed units: 1700000000010 looks like milliseconds since the epoch",
        ),
        ("0,1,1.7e18,1.7e18\n", {}, 2, "looks like nanoseconds since the epoch"),
        ("0,1,1.7e15,1.7e15\n", {}, 2, "looks like microseconds since the epoch"),
        # U2: a relative-clock column in ms against one in seconds
        (
            "0,1,10.0,10.002\n0,1,20.0,20003.0\n",
            {},
            3,
            "recv_time: mixed units: 20003 against send_time = 20 looks like milliseconds",
        ),
        (
            "0,1,20000.0,20.003\n",
            {},
            2,
            "send_time: mixed units: 20000 against recv_time = 20.003 looks like milliseconds",
        ),
        ("0,1,0.0,90.0\n", {}, 2, "latency 90 s exceeds max_latency_s = 60"),
        # U3: a switch from seconds to milliseconds part-way along an edge
        (
            "0,1,1.0,1.001\n0,1,2.0,2.001\n0,1,3.0,3.001\n0,1,4000.0,4000.001\n",
            {},
            5,
            "send_time: mixed units: 4000 after 3 on edge 0 -> 1 looks like a switch to or from "
            "milliseconds",
        ),
    ],
)
def test_refusals_name_file_line_and_column(tmp_path, body, kw, line, fragment):
    p = write(tmp_path, body)
    with pytest.raises(TraceError) as info:
        read_trace(p, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: line {line}: "), msg
    assert fragment in msg, msg
    assert isinstance(info.value, PredsyncError)


def test_units_heuristic_can_be_switched_off(tmp_path):
    # a genuine pause of 1,000 s after 3 s of messages trips U3; check_units=False reads it
    p = write(tmp_path, "0,1,1.0,1.001\n0,1,2.0,2.001\n0,1,3.0,3.001\n0,1,3000.0,3000.001\n")
    with pytest.raises(TraceError, match="mixed units"):
        read_trace(p)
    assert len(read_trace(p, check_units=False).edges[(0, 1)]) == 4


def test_max_latency_none_allows_long_latencies(tmp_path):
    p = write(tmp_path, "0,1,0.0,90.0\n")
    assert read_trace(p, max_latency_s=None).edges[(0, 1)].latency[0] == 90.0


def test_missing_column_and_missing_file(tmp_path):
    p = write(tmp_path, "0,1,0.0\n", header="edge_from,edge_to,send_time\n")
    with pytest.raises(TraceError, match=r"t.csv: recv_time: required column is missing"):
        read_trace(p)
    with pytest.raises(TraceError, match="no such file"):
        read_trace(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(TraceError, match="empty file"):
        read_trace(tmp_path / "empty.csv")


def test_header_only_is_an_empty_trace(tmp_path):
    assert read_trace(write(tmp_path, "")).edges == {}


times = st.floats(0, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(times, st.floats(0, 5, allow_nan=False), st.booleans()), min_size=1, max_size=30
    ),
    st.sampled_from([(0, 1), ("a", "b")]),
)
def test_round_trip_is_exact(tmp_path_factory, rows, edge):
    send = np.sort(np.array([r[0] for r in rows]))
    recv = send + np.array([r[1] for r in rows])
    recv[np.array([r[2] for r in rows])] = np.nan
    tr = Trace({edge: EdgeTrace(send, recv)})
    p = tmp_path_factory.mktemp("rt") / "t.csv"
    write_trace_csv(tr, p)
    got = read_trace(p, max_latency_s=None, check_units=False).edges[edge]
    np.testing.assert_array_equal(got.send_time, send)
    np.testing.assert_array_equal(got.recv_time, recv)


N = 100_000


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


@pytest.mark.parametrize("p", [0.01, 0.05, 0.2])
def test_bernoulli_recovered(p):
    lost = np.random.default_rng(int(p * 1000)).random(N) < p
    f = fit_loss(lost)
    assert f.model == "bernoulli"
    assert rel(f.bernoulli.p, p) < 0.10
    d = f.to_dict()
    assert d["p"] == f.bernoulli.p and d["p_good_to_bad"] is None


@pytest.mark.parametrize("pgb, pbg", [(0.01, 0.3), (0.05, 0.5), (0.02, 0.1), (0.2, 0.6)])
def test_gilbert_elliott_recovered(pgb, pbg):
    rng = np.random.default_rng(int(pgb * 1e4 + pbg * 1e2))
    lost = gilbert_chain(rng.random(N), pgb, pbg)
    f = fit_loss(lost)
    assert f.model == "gilbert_elliott"
    assert rel(f.gilbert.p_good_to_bad, pgb) < 0.10
    assert rel(f.gilbert.p_bad_to_good, pbg) < 0.10
    assert rel(f.gilbert.mean_burst, 1 / pbg) < 0.10
    assert rel(f.gilbert.loss_rate, pgb / (pgb + pbg)) < 0.10
    d = f.to_dict()
    assert d["p"] == 0.0 and d["p_good_to_bad"] == f.gilbert.p_good_to_bad
    assert d["bic"]["gilbert_elliott"] < d["bic"]["bernoulli"]


def test_gilbert_with_independent_transitions_is_bernoulli():
    # p_gb + p_bg = 1 makes the chain memoryless: Bernoulli(p_gb); BIC must not pay for GE
    lost = gilbert_chain(np.random.default_rng(5).random(N), 0.1, 0.9)
    assert fit_loss(lost).model == "bernoulli"


def test_bic_is_the_stated_criterion():
    lost = gilbert_chain(np.random.default_rng(9).random(5000), 0.05, 0.3)
    b, g = fit_bernoulli(lost), fit_gilbert(lost)
    m = lost.size - 1
    k = int(lost[1:].sum())
    p = k / m
    assert b.loglik == pytest.approx(k * math.log(p) + (m - k) * math.log(1 - p))
    assert b.bic == pytest.approx(math.log(m) - 2 * b.loglik)
    n_gg, n_gb, n_bg, n_bb = g.counts
    assert n_gg + n_gb + n_bg + n_bb == m
    a, c = n_gb / (n_gg + n_gb), n_bg / (n_bg + n_bb)
    ll = n_gb * math.log(a) + n_gg * math.log(1 - a) + n_bg * math.log(c) + n_bb * math.log(1 - c)
    assert g.loglik == pytest.approx(ll)
    assert g.bic == pytest.approx(2 * math.log(m) - 2 * ll)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.booleans(), min_size=3, max_size=200), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)
)
def test_gilbert_mle_is_a_maximum(seq, da, db):
    lost = np.array(seq)
    g = fit_gilbert(lost)
    if not g.eligible:
        return
    a = min(max(g.p_good_to_bad + da, 1e-6), 1 - 1e-6)
    b = min(max(g.p_bad_to_good + db, 1e-6), 1 - 1e-6)
    n_gg, n_gb, n_bg, n_bb = g.counts
    ll = n_gb * math.log(a) + n_gg * math.log(1 - a) + n_bg * math.log(b) + n_bb * math.log(1 - b)
    assert ll <= g.loglik + 1e-9


def test_degenerate_loss_sequences():
    none = fit_loss(np.zeros(100, bool))
    assert none.model == "bernoulli" and none.bernoulli.p == 0 and not none.gilbert.eligible
    every = fit_loss(np.ones(100, bool))
    assert every.model == "bernoulli" and every.bernoulli.p == 1
    assert every.to_dict()["mean_burst"] is None
    last = np.zeros(100, bool)
    last[-1] = True
    f = fit_loss(last)
    assert f.gilbert.p_bad_to_good is None and f.model == "bernoulli"
    one = fit_loss(np.array([True]))
    assert one.model == "bernoulli" and one.messages == 1


LATENCIES = {
    "lognormal": (lognormal(0.005, 0.5, 0.001), stats.lognorm(0.5, loc=0.001, scale=0.005)),
    "gamma": (
        lambda r, n: 0.0005 + r.gamma(2.0, 0.002, n),
        stats.gamma(2.0, loc=0.0005, scale=0.002),
    ),
    "uniform": (lambda r, n: r.uniform(0.01, 0.03, n), stats.uniform(0.01, 0.02)),
}


@pytest.mark.parametrize("name", sorted(LATENCIES))
def test_latency_quantiles_recovered(name):
    sampler, dist = LATENCIES[name]
    e = synthetic_edge(N, np.random.default_rng(1), latency=sampler, loss=0.1)
    lat = fit_latency(e.latency)
    assert lat.received == int((~e.lost).sum())
    for q, got in ((0.5, lat.p50), (0.9, lat.p90), (0.99, lat.p99)):
        assert rel(got, dist.ppf(q)) < 0.10, (q, got, dist.ppf(q))
    inner = QUANTILE_LEVELS[1:-1]
    assert np.all(np.abs(lat.quantiles[1:-1] / dist.ppf(inner) - 1) < 0.10)
    x = e.latency[~e.lost]
    assert lat.min == x.min() and lat.max == x.max()
    assert lat.quantiles[0] == lat.min and lat.quantiles[-1] == lat.max
    assert np.all(np.diff(lat.quantiles) >= 0)


def test_custom_levels_and_no_received_message():
    lat = fit_latency(np.array([0.1, 0.2, 0.3, np.nan]), levels=[0.0, 0.5, 1.0])
    np.testing.assert_allclose(lat.quantiles, [0.1, 0.2, 0.3])
    assert fit_latency(np.array([np.nan, np.nan])) is None
    with pytest.raises(PredsyncError, match="levels"):
        fit_latency(np.array([0.1]), levels=[0.1, 1.0])


def test_edge_dict_has_the_documented_keys():
    tr = synthetic_trace({(0, 1): {"burst": (0.05, 0.4)}, (1, 2): {"loss": 0.02}}, N, seed=2)
    fits = fit_trace(tr)
    d = fits[(0, 1)].to_dict()
    assert set(d) == {"from", "to", "messages", "lost", "loss", "latency_s"}
    assert (d["from"], d["to"], d["messages"]) == (0, 1, N)
    assert {"model", "p", "p_good_to_bad", "p_bad_to_good", "mean_burst"} <= set(d["loss"])
    assert {"min", "p50", "p90", "p99", "max"} <= set(d["latency_s"])
    assert len(d["latency_s"]["quantiles"]) == 101
    json.dumps(d, allow_nan=False)  # JSON-ready, no nan
    assert fits[(0, 1)].loss.model == "gilbert_elliott"
    assert fits[(1, 2)].loss.model == "bernoulli"
    table = format_table(list(fits.values()), dt=0.01)
    assert "gilbert_elliott" in table and "0->1" in table


def test_fit_edge_of_an_all_lost_edge():
    e = EdgeTrace(np.arange(5.0), np.full(5, np.nan))
    f = fit_edge((3, 4), e)
    assert f.latency is None and f.lost == 5 and f.to_dict()["latency_s"] is None


def test_cli(tmp_path, capsys):
    from predsync.cli import main
    from predsync.scenario.files import loads_scenario

    tr = synthetic_trace({(0, 1): {"burst": (0.05, 0.4)}}, 2000, seed=4)
    p = write_trace_csv(tr, tmp_path / "t.csv")
    out = tmp_path / "channels.toml"
    assert main(["trace", "fit", str(p), "--dt", "0.01", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "0->1" in text and "gilbert_elliott" in text and "steps p50/p99/max" in text
    assert main(["trace", "fit", str(p), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)[0]
    assert got["messages"] == 2000
    assert set(got) == {"from", "to", "messages", "lost", "loss", "latency_s"}
    assert set(got["latency_s"]) == {"min", "p50", "p90", "p99", "max"}
    assert {"model", "p", "p_good_to_bad", "p_bad_to_good", "mean_burst"} <= set(got["loss"])
    # the fitted channels read back as edges of a scenario
    body = (
        "dt = 0.01\n[exosystem]\nS = [[1.0]]\nF = [[-1.0]]\nv0 = [1.0]\n"
        "[[agents]]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\n" + out.read_text()
    )
    ch = loads_scenario(body).edges[0].channel
    assert len(ch.latency_quantiles_s) == 101 and ch.burst is not None
    (tmp_path / "bad.csv").write_text("edge_from,edge_to,send_time,recv_time\n0,1,x,1\n")
    assert main(["trace", "fit", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert "line 2: send_time: non-numeric" in err and len(err.strip().splitlines()) == 1


def test_the_benchmark_command_prints_its_numbers(capsys):
    from predsync.cli import main

    assert main(["trace", "fit", "--bench", "--messages", "8000"]) == 0
    text = capsys.readouterr().out
    assert "8,000 messages on 8 edges" in text and "read + fit  best" in text
    assert "target < 10 s" in text


def test_trace_with_names_fits_keyed_by_names():
    tr = Trace({("a", "b"): EdgeTrace(np.arange(3.0), np.arange(3.0) + 0.1)})
    assert fit_trace(tr)[("a", "b")].to_dict()["from"] == "a"


# --------------------------------------------------------------------------- draws and replay


def realize_loop(lost_u: np.ndarray, burst_u: np.ndarray, loss: float, burst) -> np.ndarray:
    """realize's loss, transcribed as a loop."""
    lost = lost_u < loss if loss else np.zeros(lost_u.size, bool)
    if burst is not None:
        bad = False
        for s in range(lost_u.size):
            if bad:
                lost[s] = True
            bad = (burst_u[s] >= burst[1]) if bad else (burst_u[s] < burst[0])
    return lost


@settings(max_examples=60, deadline=None)
@given(st.floats(0.001, 1.0), st.floats(0.001, 1.0), st.integers(0, 2**32 - 1))
def test_gilbert_chain_matches_the_loop(pgb, pbg, seed):
    u = np.random.default_rng(seed).random(500)
    ref = realize_loop(np.ones(500), u, 0.0, (pgb, pbg))
    np.testing.assert_array_equal(gilbert_chain(u, pgb, pbg), ref)


def _scenario(dt: float, edge: str, network: str = "", steps: int = N - 1) -> str:
    return (
        f"dt = {dt!r}\nsteps = {steps}\n[exosystem]\nS = [[1.0]]\nF = [[-1.0]]\nv0 = [1.0]\n"
        "[[agents]]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\n"
        f"[[edges]]\nfrom = 0\nto = 1\ndelay = 1\n{edge}\n[network]\nseed = 3\n{network}\n"
    )


def bimodal(r, n):
    """Like reliable DDS over a lossy link: most fast, some retransmitted ~100-300 ms late."""
    fast = 0.0003 + r.gamma(3.0, 0.00005, n)
    slow = r.uniform(0.08, 0.3, n)
    return np.where(r.random(n) < 0.12, slow, fast)


CASES = [
    ("lognormal", lognormal(0.004, 0.6, 0.001), 0.001, {"loss": 0.05}),
    ("lognormal", lognormal(0.004, 0.6, 0.001), 0.005, {"burst": (0.02, 0.25)}),
    ("gamma", lambda r, n: r.gamma(2.0, 0.01, n), 0.01, {"burst": (0.05, 0.5)}),
    ("bimodal", bimodal, 0.01, {"loss": 0.1}),
    ("bimodal", bimodal, 0.0333, {"burst": (0.01, 0.1)}),
]


@pytest.mark.parametrize("name, sampler, dt, lossy", CASES, ids=[f"{c[0]}-dt{c[2]}" for c in CASES])
def test_a_fitted_channel_draws_the_trace_s_delays_ks(name, sampler, dt, lossy):
    """The fitted channel in a scenario, realized by predsync, against the trace's own delays
    quantized by the physical rule (computed here by ceil of exact fractions)."""
    from fractions import Fraction

    from predsync.scenario.channels import channel_to_toml
    from predsync.scenario.files import loads_scenario
    from predsync.simulation.realization import realize

    trace = synthetic_edge(N, np.random.default_rng(11), period=dt, latency=sampler, **lossy)
    ch = fit_edge((0, 1), trace).channel()
    sc = loads_scenario(_scenario(dt, "\n".join(channel_to_toml(ch))))
    drawn = realize(sc).message_delay[0]
    d = Fraction(dt)
    observed = np.array(
        [-1 if np.isnan(x) else max(1, math.ceil(Fraction(float(x)) / d - Fraction(1, 10**9)))
         for x in trace.latency]
    )  # fmt: skip
    a, b = observed[observed > 0], drawn[drawn > 0]
    assert ks_2samp(a, b).statistic < 0.05
    lost_trace, lost_drawn = (observed < 0).mean(), (drawn < 0).mean()
    assert abs(lost_drawn - lost_trace) / lost_trace < 0.10
    if "burst" in lossy:
        assert ch.burst is not None and ch.loss is None
        refit = fit_edge((0, 1), EdgeTrace(np.arange(N) * dt, np.where(drawn < 0, np.nan, 0.0)))
        assert refit.loss.model == "gilbert_elliott"


def test_the_network_trace_is_replayed_message_by_message(tmp_path):
    """message s on an edge takes the trace's s-th message of that edge, cycling."""
    from predsync.scenario.files import load_scenario
    from predsync.simulation.realization import realize

    lat = np.array([0.004, np.nan, 0.031, 0.012, 0.0])
    tr = Trace({("exosystem", "car"): EdgeTrace(np.arange(5) * 0.01, np.arange(5) * 0.01 + lat)})
    write_trace_csv(tr, tmp_path / "t.csv")
    body = _scenario(0.01, "", 'trace = "t.csv"', steps=11).replace(
        "C = [[1.0]]\n", 'C = [[1.0]]\nname = "car"\n', 1
    )
    (tmp_path / "s.toml").write_text(body)
    sc = load_scenario(tmp_path / "s.toml")
    real = realize(sc)
    want = [1, -1, 4, 2, 1] * 3
    assert real.message_delay[0].tolist() == want[:12]
    np.testing.assert_allclose(real.latency_s[0][[0, 2, 3]], lat[[0, 2, 3]], atol=1e-12)
    # an edge of the trace the scenario does not have is one line naming the row
    tr2 = Trace({(0, 1): EdgeTrace(np.zeros(1), np.ones(1) * 0.01),
                 (1, 0): EdgeTrace(np.zeros(1), np.ones(1) * 0.01)})  # fmt: skip
    write_trace_csv(tr2, tmp_path / "t.csv")
    import os

    os.utime(tmp_path / "t.csv", ns=(1, 1))
    with pytest.raises(PredsyncError, match=r"network\.trace: .*line 3: .*unknown edge 1 -> 0"):
        load_scenario(tmp_path / "s.toml")


def test_a_result_file_is_a_trace(tmp_path):
    from predsync.scenario.files import loads_scenario
    from predsync.scenario.trace import load_trace
    from predsync.simulation.simulate import simulate

    sc = loads_scenario(_scenario(0.02, "jitter_s = 0.05\nloss = 0.2", steps=400))
    res = simulate(sc, method="exact")
    res.to_netcdf(tmp_path / "r.nc")
    tr = load_trace(tmp_path / "r.nc")
    real = res.network.realization
    np.testing.assert_allclose(tr.edges[(0, 1)].latency, real.latency_s[0], atol=1e-12)
    f = fit_edge((0, 1), tr.edges[(0, 1)])
    assert abs(f.loss.bernoulli.p - 0.2) < 0.06 and 0.02 <= f.latency.min <= f.latency.max <= 0.07
