"""Resolve once: a scenario becomes one PreparedRun, and nothing downstream recomputes it.

Every function that resolves a part of a run -- the channels, the graph numbers under the
design bounds, the realization, the design, the selection of the messages -- is wrapped,
wherever a module holds it, by a counter; then a run is made through each way in (the
engines, ``simulate``, the comparison of the four protocols, the CLI), and each part must
have been computed once.
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

import predsync
from predsync.core.errors import PredsyncError
from predsync.scenario import channels as channels_module
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Channel, Network
from predsync.simulation import realization as realization_module
from predsync.simulation import selection as selection_module
from predsync.simulation.comparison import compare_results
from predsync.simulation.engines.batched import run_batched
from predsync.simulation.engines.reference import run_reference
from predsync.simulation.prepared import PREPARE_KEYS, prepare
from predsync.simulation.simulate import simulate
from predsync.theory import analysis as analysis_module
from predsync.theory import design as design_module

RESOLVERS = {
    "channels": (channels_module, "_resolve"),
    "analysis": (analysis_module, "analyze_network"),
    "realization": (realization_module, "realize"),
    "design": (design_module, "design"),
    "selection": (selection_module, "select"),
}


@pytest.fixture
def counted(monkeypatch):
    """Count the calls of every resolver, through whichever module calls it."""
    calls: Counter[str] = Counter()
    for what, (module, name) in RESOLVERS.items():
        original = getattr(module, name)

        def wrapper(*args, _f=original, _w=what, **kwargs):
            calls[_w] += 1
            return _f(*args, **kwargs)

        for mod in list(sys.modules.values()):
            if (
                getattr(mod, "__name__", "").startswith("predsync")
                and not isinstance(mod, type(predsync)).__class__
            ):
                pass
            try:
                held = vars(mod)
            except TypeError:
                continue
            for attr, value in list(held.items()):
                if value is original and getattr(mod, "__name__", "").startswith("predsync"):
                    monkeypatch.setattr(mod, attr, wrapper)
    return calls


def noisy(steps: int = 80):
    sc = paper_example(steps=steps)
    return replace(sc, network=Network(seed=3, defaults=Channel(jitter=2, loss=0.1, margin=1)))


@pytest.mark.parametrize("engine", ["batched", "reference"])
def test_simulate_resolves_each_part_once(counted, engine):
    sc = noisy()
    res = simulate(sc, method="exact", engine=engine, receive="freshest")
    res.certificate()
    res.exactness()
    res.summary()
    # the batched engine selects every receiver's messages at once; the reference engine's
    # nodes select their own, step by step
    selections = 1 if engine == "batched" else 0
    assert counted == +Counter(
        channels=1, analysis=1, realization=1, design=1, selection=selections
    )


def test_the_four_protocols_share_one_prepared_run(counted):
    sc = noisy()
    results = compare_results(sc, controller="state", receive="playout")
    assert sorted(results) == sorted(predsync.simulation.comparison.FIGURE_ORDER)
    # one selection per protocol that has a channel (delay-free has none to select)
    assert counted["channels"] == counted["analysis"] == counted["realization"] == 1
    assert counted["design"] == 1
    assert counted["selection"] == 3


def test_an_engine_given_a_prepared_run_recomputes_nothing(counted):
    run = prepare(noisy(), receive="playout")
    run.realization, run.design  # noqa: B018
    before = Counter(counted)
    a = run_reference(run, "exact", "state")
    b = run_batched(run, "exact", "state")
    spent = Counter(counted)
    spent.subtract(before)
    assert +spent == Counter(selection=1)  # the batched engine's one selection
    assert np.abs(a.xi - b.xi).max() <= 1e-10 * (1 + np.abs(a.xi).max())


def test_predsync_run_resolves_the_scenario_file_once(counted, tmp_path, capsys):
    from predsync.cli import main

    path = tmp_path / "noisy.toml"
    path.write_text(noisy().to_toml())
    counted.clear()
    assert main(["run", str(path), "--receive", "freshest", "--quiet"]) == 0
    # the file's validation resolves the channels once too (a bound below its delay: one
    # line at load); the run resolves them once more for its prepared run, nothing after
    assert counted["channels"] <= 2
    assert counted["analysis"] == counted["realization"] == counted["design"] == 1
    assert counted["selection"] == 1


def test_a_prepared_run_is_the_same_run_as_its_arguments():
    sc = noisy(60)
    run = prepare(sc, 60, receive="playout")
    a = simulate(run, method="exact")
    b = simulate(sc, method="exact", steps=60, receive="playout")
    assert np.array_equal(a.xi, b.xi) and np.array_equal(a.e, b.e)
    assert a.network.receive == b.network.receive == "playout"


@pytest.mark.parametrize("key", PREPARE_KEYS)
def test_simulate_refuses_an_argument_the_prepared_run_fixes(key):
    run = prepare(paper_example(steps=20))
    values = dict(steps=20, design=run.design, realization=run.realization, receive="playout")
    values.update(send="full", windows={}, analysis=run.analysis)
    value = values[key]
    with pytest.raises(PredsyncError, match=f"^{key}: the prepared run fixes it"):
        simulate(run, **{key: value})


def test_prepare_refuses_a_realization_of_another_length():
    sc = paper_example(steps=20)
    other = predsync.realize(sc, 30)
    with pytest.raises(
        PredsyncError, match=r"realization: expected 21 steps \(k = 0..20\), got 31"
    ):
        prepare(sc, realization=other)
