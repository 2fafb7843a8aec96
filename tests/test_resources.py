"""Resource limits (predsync.simulation.resources), partial records and non-finite runs.

The memory estimates are checked against the allocations ``tracemalloc`` measures while the
run happens (numpy reports its buffers to tracemalloc): an independent measurement, not a
second copy of the formula.
"""

from __future__ import annotations

import math
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

from predsync.core.errors import NonFiniteError, PredsyncError, ResourceError
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Channel, Network
from predsync.scenario.interop import scenario_from_arrays
from predsync.scenario.model import Edge
from predsync.simulation.prepared import prepare
from predsync.simulation.resources import (
    available_memory,
    estimate_run,
    format_bytes,
    parse_memory,
    plan_run,
    record_set,
)
from predsync.simulation.simulate import simulate
from predsync.theory.design import design


def _with_delay(sc, edge, delay):
    return sc.with_edges(
        [e if (e.source, e.target) != edge else Edge(*edge, delay, e.weight) for e in sc.edges]
    )


def _measured_peak(fn) -> int:
    fn()  # warm up: imports and caches are not the run's
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


PAPER = paper_example()
#: the paper's example over a real network: jitter, loss and a margin on every edge
NOISY = replace(PAPER, network=Network(seed=1, defaults=Channel(jitter=3, loss=0.1, margin=1)))
CASES = [
    # (label, scenario, steps, engine, method, controller, record)
    ("paper", PAPER, 300, "batched", "exact", "state", "all"),
    ("paper-long", PAPER, 3000, "batched", "exact", "output", "all"),
    ("paper-long-outputs", PAPER, 3000, "batched", "exact", "state", "outputs"),
    ("paper-uncompensated", PAPER, 3000, "batched", "uncompensated", "state", "all"),
    # tau_{1,3} = 300 lies on a path: the batched trajectories grow with its square
    ("delay-300", _with_delay(PAPER, (1, 3), 300), 200, "batched", "exact", "state", "all"),
    ("reference", PAPER, 600, "reference", "exact", "state", "all"),
    ("reference-delay", _with_delay(PAPER, (1, 3), 300), 200, "reference", "exact", "state", "all"),
    ("reference-plain", PAPER, 600, "reference", "propagated", "output", "states"),
    ("network-batched", NOISY, 3000, "batched", "exact", "state", "all"),
    ("network-batched-outputs", NOISY, 3000, "batched", "exact", "state", "outputs"),
    ("network-batched-plain", NOISY, 3000, "batched", "propagated", "state", "all"),
    ("network-reference", NOISY, 600, "reference", "exact", "state", "all"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_estimate_bounds_the_measured_peak(case):
    _label, sc, K, engine, method, controller, record = case
    des = design(sc)
    est = estimate_run(prepare(sc, K), method, controller, engine, record=record)
    peak = _measured_peak(
        lambda: simulate(
            sc, method=method, controller=controller, steps=K, engine=engine, design=des,
            record=record,
        ).metrics()
    )  # fmt: skip
    # an upper bound, and a tight one: at most 60% (plus 1 MiB of fixed cost) above
    assert peak <= est.bytes <= 1.6 * peak + 2**20, (format_bytes(peak), est.parts)


def test_batched_trajectories_grow_with_the_square_of_a_delay_on_a_path():
    est = {
        d: estimate_run(prepare(_with_delay(PAPER, (1, 3), d), 300), "exact", "state", "batched")
        for d in (1000, 2000)
    }
    ratio = est[2000].parts["trajectories"] / est[1000].parts["trajectories"]
    assert 3.9 < ratio < 4.1
    ref = {
        d: estimate_run(prepare(_with_delay(PAPER, (1, 3), d), 300), "exact", "state", "reference")
        for d in (1000, 2000)
    }
    assert ref[2000].bytes < 2.2 * ref[1000].bytes  # the reference engine: linear


def test_auto_takes_the_reference_engine_only_when_batched_does_not_fit(capsys):
    big = _with_delay(PAPER, (1, 3), 3000)
    b = estimate_run(prepare(big, 40), "exact", "state", "batched")
    r = estimate_run(prepare(big, 40), "exact", "state", "reference")
    assert r.bytes < b.bytes
    assert plan_run(prepare(big, 40), "exact", "state").engine == "batched"  # fits this machine
    limit = (r.bytes + b.bytes) // 2
    plan = plan_run(prepare(big, 40), "exact", "state", "auto", max_memory=limit)
    assert plan.engine == "reference" and "batched engine would need" in plan.note
    res = simulate(big, steps=40, max_memory=limit)
    assert res.engine == "reference" and res.summary()["engine"] == "reference"
    with pytest.raises(ResourceError) as info:
        simulate(big, steps=40, engine="batched", max_memory=limit)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("memory: the batched engine needs an estimated")
    assert f"more than the limit of {format_bytes(limit)}" in msg
    assert "engine='reference' (needs" in msg


def test_refusal_names_steps_that_fit_and_they_do():
    limit = 64 * 2**20
    with pytest.raises(ResourceError) as info:
        plan_run(prepare(PAPER, 10**7), "exact", "state", "auto", max_memory=limit, cli=True)
    msg = str(info.value)
    assert msg.startswith("memory: a run of K = 10,000,000 steps needs an estimated")
    assert "(--max-memory)" in msg and "--record outputs" in msg
    kmax = int(msg.split("fewer --steps (at most ")[1].split(" fit")[0].replace(",", ""))
    assert estimate_run(prepare(PAPER, kmax), "exact", "state", "batched").bytes <= limit
    assert estimate_run(prepare(PAPER, kmax + 1), "exact", "state", "batched").bytes > limit


def test_huge_steps_through_the_api_are_refused_before_allocating():
    def call():
        with pytest.raises(ResourceError):
            simulate(PAPER, steps=10**8, max_memory="4G")

    assert _measured_peak(call) < 8 * 2**20
    with pytest.raises(PredsyncError, match=r"steps: expected an integer in 0\.\.1,000,000,000"):
        simulate(PAPER, steps=10**12)


def test_record_outputs_gives_the_same_metrics_and_a_smaller_valid_file(tmp_path):
    import xarray as xr

    full = simulate(PAPER, steps=120)
    lean = simulate(PAPER, steps=120, record="outputs")
    assert lean.xi is None and lean.x is None and lean.u is None and lean.predictions == {}
    assert lean.metrics() == full.metrics()
    assert lean.certificate() is None and "certificate" not in lean.summary()
    obs = simulate(PAPER, steps=120, record="observers", engine="reference")
    np.testing.assert_allclose(obs.xi, full.xi, rtol=1e-10, atol=1e-12)
    assert obs.x is None and obs.metrics()["observer_error_final"] == pytest.approx(
        full.metrics()["observer_error_final"], abs=1e-12
    )
    path = lean.to_netcdf(tmp_path / "lean.nc")
    with xr.open_dataset(path) as ds:
        assert set(ds.data_vars) == {"v", "y", "e", "abs_e", "reference", "F"}
        assert ds.attrs["recorded"] == "outputs" and ds.attrs["engine"] == "batched"
        np.testing.assert_array_equal(ds["e"].values, full.e)


def test_record_set_and_sizes():
    assert record_set("all") == record_set(None) == record_set("states,observers,predictions")
    assert sorted(record_set("predictions")) == ["observers", "outputs", "predictions"]
    with pytest.raises(PredsyncError, match="record: expected some of"):
        record_set("xi")
    assert parse_memory("4G") == 4 * 2**30 and parse_memory("512MiB") == 512 * 2**20
    assert parse_memory("2GB") == 2 * 10**9 and parse_memory(" 1.5 k ") == 1536
    for bad in ("", "-1G", "4X", "nan", "0", "inf", True):
        with pytest.raises(PredsyncError, match="--max-memory: expected a size"):
            parse_memory(bad)


def test_available_memory_matches_psutil():
    psutil = pytest.importorskip("psutil")
    ours, theirs = available_memory(), psutil.virtual_memory().available
    assert ours is not None and abs(ours - theirs) < 0.2 * theirs


# --------------------------------------------------------------------------- non-finite runs


def _unstable_exosystem(c2=1e-3):
    """v(k) = 1.5^k (rho(S) = 1.5 > 1, allowed: Lemma 2 holds with beta = 1); agent 2 tracks
    it with x_2 = v / c2, so x_2 overflows before v does."""
    agent = dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    agent2 = dict(A=[[0.5]], B=[[1.0]], C=[[c2]])
    return scenario_from_arrays(
        [[1.5]], [[-1.0]], [1.0], [agent, agent2], [(0, 1, 2), (1, 2, 3)], steps=2000, beta=1.0
    )


@pytest.mark.parametrize("method", ["exact", "delay-free", "uncompensated"])
@pytest.mark.parametrize("controller", ["state", "output"])
def test_a_diverging_run_stops_naming_the_step_and_agent(method, controller):
    sc = _unstable_exosystem()
    msgs = []
    for engine in ("batched", "reference"):
        with pytest.raises(NonFiniteError) as info:
            simulate(sc, method=method, controller=controller, engine=engine)
        msgs.append(str(info.value))
    assert msgs[0] == msgs[1]  # both engines find the same first step and agent
    msg = msgs[0]
    assert "\n" not in msg and msg.startswith("simulation: x_2(")
    k = int(msg.split("x_2(")[1].split(")")[0])
    # closed form once tracking: x_2(k) = 1000 * 1.5^(k - lag) overflows float64
    k_star = math.ceil(math.log(np.finfo(float).max / 1000) / math.log(1.5))
    lag = {"exact": 0, "delay-free": 0, "uncompensated": 5}[method]
    assert k == k_star + lag


def test_the_exosystem_overflowing_is_named_as_such():
    sc = _unstable_exosystem(c2=1.0)
    with pytest.raises(NonFiniteError) as info:
        simulate(sc, steps=1800)
    k_star = math.ceil(math.log(np.finfo(float).max) / math.log(1.5))
    assert str(info.value).startswith(f"simulation: v({k_star}) of the exosystem is not finite")
    # a run short enough for the ISE (|e|^2 summed) to stay finite succeeds
    ok = simulate(sc, steps=800)
    assert all(math.isfinite(v) for v in ok.metrics().values() if v is not None)


def test_an_overflowing_ise_is_not_reported_as_success():
    """States finite, but the sum of squares overflows: refused, not ``ISE inf``."""
    sc = _unstable_exosystem(c2=1.0)
    k = math.ceil(math.log(1e160) / math.log(1.5))  # |e| ~ 1e160: e^2 overflows
    with pytest.raises(NonFiniteError, match=r"simulation: ise = inf overflowed float64"):
        simulate(sc, steps=k + 20, method="uncompensated")


def test_a_scenario_built_by_hand_is_checked_before_its_arrays():
    """``Scenario`` dataclasses filled without ``validate``: the delay is still checked."""
    from predsync.core.errors import ScenarioError

    bad = PAPER.with_edges([Edge(0, 1, 2**63, 1.0), *PAPER.edges[1:]])
    with pytest.raises(ScenarioError, match=r"^edges\[0\]\.delay: expected an integer in 1\.\."):
        simulate(bad)
