"""Lemma 1's certificate over all edges at once (predsync.theory.certificate) against the test
written edge by edge, as in docs/theory.md#exactness-test: from a recorded history and during
the run without one, on the paper example, random DAGs, random arrays and real networks."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.cli import main
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Burst, Channel, Network
from predsync.scenario.generate import random_initial_states, random_scenario
from predsync.simulation.simulate import simulate
from predsync.theory.certificate import (
    EXACT_RTOL,
    NEVER,
    Certifier,
    errors_of_history,
    exactness_of_history,
)


def per_edge(P: np.ndarray, t: int, xi_i: np.ndarray) -> int | None:
    """The exactness test of one edge, literally: ``P`` ``(K+1, q)`` sent, ``xi_i``
    ``(K+1, q)`` the sender's observer, horizon ``t``."""
    K = P.shape[0] - 1
    if K - t < 0:
        return None
    ok = [
        bool(np.linalg.norm(P[k] - xi_i[k + t]) <= EXACT_RTOL * (1 + np.linalg.norm(xi_i[k + t])))
        for k in range(K - t + 1)
    ]
    if not ok[-1]:
        return None
    k0 = K - t
    while k0 > 0 and ok[k0 - 1]:
        k0 -= 1
    return k0


def reference_exactness(res) -> dict:
    """``prediction_exact_from`` edge by edge from a result with everything recorded."""
    tau = res.analysis.bounds or res.scenario.delays()
    return {
        (i, r): per_edge(P, tau[(i, r)], res.xi[:, i - 1])
        for (i, r), P in sorted(res.predictions.items())
    }


def _both_ways(sc, **kw):
    """The full record and the run that keeps no prediction history (certified on the way)."""
    full = simulate(sc, method="exact", **kw)
    lean = simulate(sc, method="exact", record="outputs", certify=True, **kw)
    return full, lean


@pytest.mark.parametrize("engine", ["batched", "reference"])
@pytest.mark.parametrize("steps", [60, 12])
def test_paper_example_certificate_without_history(engine, steps):
    full, lean = _both_ways(paper_example(steps=steps), engine=engine)
    ref = reference_exactness(full)
    assert full.exactness() == ref == lean.exactness()
    assert lean.predictions == {} and lean.xi is None and "predictions" not in lean.recorded
    assert lean.certificate() == full.certificate()
    assert lean.metrics() == full.metrics()
    if steps == 60:  # Lemma 1 holds with equality on the paper example (docs/paper-notes.md)
        assert ref == {(1, 2): 4, (1, 3): 4, (1, 4): 4, (2, 4): 10, (3, 4): 15}
    else:  # K = 12 < T_3 + tau: some edges cannot be shown exact
        assert None in ref.values()


def test_without_certify_nothing_is_claimed():
    res = simulate(paper_example(steps=40), record="outputs")
    assert res.certificate() is None and res.exactness() == {}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), N=st.integers(2, 9), steps=st.integers(5, 70))
def test_random_dags(seed, N, steps):
    sc = random_scenario(N=N, depth=min(3, N), delay_range=(1, 6), seed=seed, steps=steps)
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    full, lean = _both_ways(sc)
    assert full.exactness() == reference_exactness(full) == lean.exactness()
    assert lean.certificate() == full.certificate()
    # what lets the batched engine skip the steady phase's tests (Certifier stored_after):
    # a prediction sent at k > T_i is the entry xi_i(k + tau) is read from, bit for bit
    tau, K = sc.delays(), full.steps
    for (i, r), P in full.predictions.items():
        T_i, t = full.analysis.T.get(i, -1), tau[(i, r)]
        if 0 <= T_i < K - t:
            assert np.array_equal(P[T_i + 1 : K - t + 1], full.xi[T_i + 1 + t :, i - 1])


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_random_histories(data):
    """Random predictions, exact or not at random steps; horizons longer than the run too."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    K, N, q = (
        data.draw(st.integers(0, 25)),
        data.draw(st.integers(1, 4)),
        data.draw(st.integers(1, 3)),
    )
    E = data.draw(st.integers(0, 8))
    xi = rng.normal(size=(K + 1, N, q)) * 10.0 ** rng.integers(-3, 4)
    t = rng.integers(1, 8, E)
    src = rng.integers(1, N + 1, E)
    P = np.zeros((K + 1, E, q))
    for e in range(E):
        n = max(0, K + 1 - t[e])
        P[:n, e] = xi[t[e] : t[e] + n, src[e] - 1]
        P[n:, e] = rng.normal(size=(K + 1 - n, q))  # never tested
        wrong = rng.random(K + 1) < data.draw(st.sampled_from([0.0, 0.1, 0.5]))
        scale = rng.choice([1e-12, 1e-6, 1.0])  # within the tolerance or not
        P[wrong, e] += scale * (1 + np.linalg.norm(xi[0, src[e] - 1]))
        if rng.random() < 0.1:
            P[rng.integers(0, K + 1), e] = np.nan
    F = rng.integers(-1, K + 2, E)  # sent after F_e: the target itself (stored_after)
    for e in range(E):
        for k in range(max(0, F[e] + 1), K + 1 - t[e]):
            P[k, e] = xi[k + t[e], src[e] - 1]
    ref = [per_edge(P[:, e], int(t[e]), xi[:, src[e] - 1]) for e in range(E)]
    expect = np.array([NEVER if k is None else k for k in ref], dtype=np.int64)
    assert exactness_of_history(P, t, src, xi).tolist() == expect.tolist()
    assert exactness_of_history(list(P.transpose(1, 0, 2)), t, src, xi).tolist() == expect.tolist()
    for after in (None, F):
        c = Certifier(t, src, q, stored_after=after)
        for k in range(K + 1):
            c.step(k, xi[k], P[k])
        assert c.result().tolist() == expect.tolist()
    err = errors_of_history(P, t, src, xi)  # the errors, as written to result files
    for e in range(E):
        n = max(0, K + 1 - t[e])
        lit = [np.linalg.norm(P[k, e] - xi[k + t[e], src[e] - 1]) for k in range(n)]
        assert np.allclose(err[:n, e], lit, rtol=1e-14, atol=0, equal_nan=True)
        assert np.isnan(err[n:, e]).all()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    N=st.integers(2, 7),
    jitter=st.integers(0, 3),
    loss=st.sampled_from([0.0, 0.1, 0.3]),
    margin=st.integers(0, 2),
    burst=st.sampled_from([None, Burst(0.1, 0.5)]),
)
def test_real_networks(seed, N, jitter, loss, margin, burst):
    """Jitter, loss, bursts, design bounds (horizons tau_bar), fills; both engines."""
    sc = random_scenario(N=N, depth=min(3, N), delay_range=(1, 5), seed=seed, steps=60)
    sc = random_initial_states(sc, seed, x_std=1.0, xi_std=0.5)
    chan = Channel(jitter=jitter, loss=loss, margin=margin, burst=burst)
    sc = replace(sc, network=Network(seed=seed % 100, defaults=chan))
    full, lean = _both_ways(sc)
    assert full.exactness() == reference_exactness(full) == lean.exactness()
    assert lean.certificate() == full.certificate()
    assert lean.network_summary() == full.network_summary()
    ref = simulate(sc, method="exact", engine="reference", record="outputs", certify=True)
    assert ref.exactness() == lean.exactness()


def test_cli_summary_is_the_full_records(tmp_path, capsys):
    """``predsync run`` keeps no prediction history unless --out: the same certificate."""
    sc = random_initial_states(random_scenario(N=12, depth=4, seed=3, steps=80), 3)
    from predsync.scenario.files import dump_scenario

    path = tmp_path / "s.toml"
    path.write_text(dump_scenario(sc))
    out = {}
    for record in ("default", "all"):
        argv = ["run", str(path), "--json"] + ([] if record == "default" else ["--record", "all"])
        assert main(argv) == 0
        out[record] = json.loads(capsys.readouterr().out)
    assert out["default"]["recorded"] == ["outputs"]
    for key in ("certificate", "prediction_exact_from", "ise", "fill_steps", "max_age"):
        assert out["default"][key] == out["all"][key], key
