"""Channels drawn in seconds (docs/time.md#physical-channels).

With ``dt`` and a latency key in seconds (``jitter_s``, ``true_delay_s``,
``latency_quantiles_s``), every message's latency is drawn in seconds and the message is
used from the first sampling instant at or after its arrival. The expected step counts are
computed here independently: the uniforms from numpy's PCG64 stream seeded ``(seed, j, i)``
(drawn again here), the latency from them, and the first instant ``k dt >= L`` found by a
loop in exact rational arithmetic.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predsync.core.errors import ScenarioError
from predsync.scenario.channels import Channel, Network, edge_channels
from predsync.scenario.files import dump_scenario, loads_scenario, scenario_diff
from predsync.simulation.realization import realize


def scenario_text(edge: str = "", network: str = "", dt: str = "0.05", steps: int = 9999) -> str:
    return (
        f'name = "phys"\nsteps = {steps}\ndt = {dt}\nrounding = "ceil"\n'
        "[exosystem]\nS = [[1.0]]\nF = [[-1.0]]\nv0 = [1.0]\n"
        "[[agents]]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\n"
        "[[agents]]\nA = [[0.4]]\nB = [[1.0]]\nC = [[1.0]]\n"
        f"[[edges]]\nfrom = 0\nto = 1\n{edge}\n"
        "[[edges]]\nfrom = 1\nto = 2\ndelay = 2\n"
        f"[network]\nseed = 3\n{network}\n"
    )


def first_instant(latency: float, dt: float) -> int:
    """The first k >= 1 with k dt >= L, by a loop; exact arithmetic on the floats' values
    (a latency within 1e-9 of a multiple counts as that multiple, as docs/time.md says)."""
    L, d = Fraction(latency), Fraction(dt)
    k = 1
    while k * d < L * (1 - Fraction(1, 10**9)) and k * d < L - Fraction(1, 10**9) * d * k:
        k += 1
    return k


def test_the_engineers_case_two_steps_for_80_percent():
    """delay_s = 0.06, jitter_s = 0.05 at dt = 0.05: latency uniform on [0.06, 0.11] s, used
    at 2 steps when it arrives by 0.10 s (80 %) and at 3 after (20 %)."""
    sc = loads_scenario(scenario_text("delay_s = 0.06\njitter_s = 0.05"))
    real = realize(sc)
    md = real.message_delay[0]
    assert md.size == 10_000
    share = float(np.mean(md == 2))
    assert abs(share - 0.8) <= 0.02, share
    assert set(np.unique(md).tolist()) == {2, 3}
    ch = edge_channels(sc)[0]
    assert (ch.delay, ch.jitter, ch.bound) == (2, 1, 3)
    # the latency in seconds is kept beside the steps
    lat = real.latency_s[0]
    assert lat.min() >= 0.06 and lat.max() <= 0.11
    assert np.isnan(real.latency_s[1]).all()  # the edge in steps has none


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(["0.01", "0.02", "0.05", "0.1", "0.0333"]),
    st.floats(0.001, 0.5),
    st.floats(0.0, 0.3),
    st.integers(0, 2**32),
)
def test_the_delay_is_the_first_instant_after_the_drawn_latency(dt, base, jitter, seed):
    body = scenario_text(
        f"delay = 1\ntrue_delay_s = {base!r}\njitter_s = {jitter!r}", f"seed = {seed}", dt, 60
    ).replace("seed = 3\n", "")
    sc = loads_scenario(body)
    real = realize(sc)
    u = np.random.default_rng([seed, 0, 1]).random((61, 3))[:, 1]
    want_lat = base + u * jitter
    want = [first_instant(x, float(dt)) for x in want_lat]
    if real.latency_s is None:  # every message at the nominal delay: the ideal network
        assert set(want) == {1} and real.ideal
        return
    np.testing.assert_allclose(real.latency_s[0], want_lat, rtol=0, atol=1e-15)
    assert real.message_delay[0].tolist() == want


def test_keys_in_steps_keep_their_realization_bit_for_bit():
    """A channel in steps draws today's integers: (true_delay or delay) + floor(u (J + 1))."""
    sc = loads_scenario(scenario_text("delay = 2\njitter = 3\nloss = 0.1"))
    real = realize(sc)
    u = np.random.default_rng([3, 0, 1]).random((10_000, 3))
    want = 2 + np.minimum((u[:, 1] * 4).astype(int), 3)
    want[u[:, 0] < 0.1] = -1
    np.testing.assert_array_equal(real.message_delay[0], want)
    assert real.latency_s is None


def test_a_delay_in_steps_under_a_physical_channel_starts_at_its_periods():
    """delay = 2 with jitter_s: the latency is 2 dt + U jitter_s, so a message is used at 3
    steps unless U = 0 -- a delay in steps is the latest arrival of its period."""
    sc = loads_scenario(scenario_text("delay = 2", "jitter_s = 0.04"))
    md = realize(sc).message_delay[0]
    assert set(np.unique(md).tolist()) == {3}
    assert edge_channels(sc)[0].true_delay == 3 or edge_channels(sc)[0].jitter == 1


def test_a_quantile_table_draws_its_distribution():
    q = [0.01, 0.012, 0.015, 0.02, 0.05]  # quartiles of a skewed latency
    sc = loads_scenario(scenario_text(f"delay = 1\nlatency_quantiles_s = {q}", dt="0.01"))
    real = realize(sc)
    lat = real.latency_s[0]
    for p, x in zip(np.linspace(0, 1, 5)[1:-1], q[1:-1], strict=True):
        assert abs(np.mean(lat <= x) - p) < 0.015
    assert lat.min() >= 0.01 and lat.max() <= 0.05
    ch = edge_channels(sc)[0]
    assert (ch.delay, ch.true_delay, ch.jitter, ch.bound) == (1, None, 4, 5)


def test_bound_quantile_and_the_share_beyond_it():
    q = [0.0, 0.02, 0.1]
    sc = loads_scenario(
        scenario_text(f"delay = 1\nlatency_quantiles_s = {q}\nbound_quantile = 0.75", dt="0.01")
    )
    ch = edge_channels(sc)[0]
    # F^-1(0.75) = 0.06 s: 6 steps; beyond 6 steps: P(L > 0.06) = 0.25
    assert ch.bound == 6
    assert ch.beyond_bound == pytest.approx(0.25)
    md = realize(sc).message_delay[0]
    assert abs(np.mean(md > 6) - 0.25) < 0.015


def test_toml_round_trip_keeps_the_seconds():
    sc = loads_scenario(
        scenario_text("delay_s = 0.06\njitter_s = 0.05\nlatency_quantiles_s = [0.1]".replace(
            "\nlatency_quantiles_s = [0.1]", ""), "loss = 0.1\ntrue_delay_s = 0.07")
    )  # fmt: skip
    back = loads_scenario(dump_scenario(sc))
    assert scenario_diff(sc, back) == []
    assert back.edges[0].delay_s == 0.06
    np.testing.assert_array_equal(realize(sc).message_delay, realize(back).message_delay)


@pytest.mark.parametrize(
    ("edge", "network", "fragment"),
    [
        ("delay = 1\nlatency_quantiles_s = [0.02, 0.01]", "", "latency_quantiles_s: expected "
         "nondecreasing"),
        ("delay = 1\nlatency_quantiles_s = [0.01]\njitter_s = 0.01", "",
         "the table is the whole latency"),
        ("delay = 1\nbound_quantile = 0.9", "", "bound_quantile: applies to a latency drawn "
         "in seconds"),
        ("delay = 1\nbound_quantile = 0.9\nbound = 3\njitter_s = 0.01", "",
         "expected one of bound and bound_quantile"),
        ("delay = 1\njitter = 1\njitter_s = 0.01", "", "expected one of jitter (steps) and "
         "jitter_s (seconds), got both"),
    ],
)  # fmt: skip
def test_refusals(edge, network, fragment):
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(scenario_text(edge, network), "x.toml")
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_api_channels_in_seconds_need_dt():
    from dataclasses import replace

    from predsync.scenario.builtin import paper_example

    sc = replace(paper_example(steps=10), network=Network(defaults=Channel(jitter_s=0.01)))
    with pytest.raises(ScenarioError, match="needs the sampling period dt"):
        edge_channels(sc)
    ok = replace(sc, dt=0.01)
    assert math.isclose(edge_channels(ok)[0].latency.jitter_s, 0.01)


def test_both_engines_agree_over_a_physical_channel():
    from predsync.simulation.simulate import simulate

    sc = loads_scenario(scenario_text("delay_s = 0.06\njitter_s = 0.07", "loss = 0.1", steps=200))
    a = simulate(sc, method="exact", engine="reference")
    b = simulate(sc, method="exact", engine="batched")
    assert np.max(np.abs(a.xi - b.xi)) < 1e-10 and np.max(np.abs(a.e - b.e)) < 1e-10
    ds = a.to_dataset()
    assert "message_latency_s" in ds and ds["message_latency_s"].attrs["units"] == "s"
