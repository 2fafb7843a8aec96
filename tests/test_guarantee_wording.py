"""The guarantee and the certificate say what happened, in one wording (docs/networks.md).

Checked against counts made here from the realization: steps without any message yet are
called missing, never old; ``nominal`` says it ignores clock offsets and why that is not
robustness; an edge exact on fewer than ``MIN_SAMPLES`` comparable steps is "not enough
samples", counted against ``K - tau_bar - k0 + 1`` computed here; ``analyze`` and ``run``
share the guarantee's sentence.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from predsync.cli.run import format_text
from predsync.report.analysis import analyze_scenario
from predsync.scenario.builtin import paper_example
from predsync.scenario.channels import Channel, Network
from predsync.simulation.prepared import prepare
from predsync.simulation.realization import realization_from_delays
from predsync.simulation.simulate import simulate
from predsync.theory.certificate import GUARANTEE, MIN_SAMPLES


def test_a_missing_message_is_called_missing_never_older():
    """The first messages of 1->3 are lost: the receiver has nothing at k >= tau_bar for a
    while. Counted here: those steps; the line calls them 'no message yet', not 'older'."""
    sc = paper_example(steps=60)
    K = 60
    md = np.array([[e.delay] * (K + 1) for e in sc.edges])
    md[3, :4] = -1  # 1->3 (tau = 11): messages 0..3 lost, message 4 arrives at k = 15
    real = realization_from_delays(sc, md, K)
    for policy in ("freshest", "nominal"):
        res = simulate(sc, realization=real, receive=policy)
        missing = res.network.missing_steps()
        assert missing[3] == 15 - 11  # k = 11..14: nothing had arrived yet
        assert (np.delete(missing, 3) == 0).all()
        line = res.guarantee()
        assert "no message yet when due on 1 edge (1->3: 4 steps before the first arrival)" in line
        assert "older" not in line, line


def test_nominal_says_it_ignores_clock_offsets_and_why_that_is_not_robustness():
    sc = paper_example(steps=60)
    sc = replace(
        sc,
        agents=tuple(
            replace(a, clock_offset=c) for a, c in zip(sc.agents, (1, 0, 0, 0), strict=True)
        ),
    )
    res = simulate(sc, receive="nominal")
    line = res.guarantee()
    assert "receive nominal reads no stamps" in line
    assert "ignores the clock offsets only because it ignores every message's age" in line
    assert "bias" not in line  # offsets do not bias what nominal reads
    rep = analyze_scenario(sc.with_protocol(receive="nominal"))
    assert "ignores the clock offsets only because" in rep["network"]["guarantee"]
    # with stamps, offsets bias the ages, and the line says how to align them
    line = simulate(sc).guarantee()
    assert "clock offsets bias the ages" in line and 'clock = "estimate"' in line


def test_an_edge_exact_on_too_few_samples_is_not_enough_samples():
    """K = 30: 3->4 (tau_bar 12) is exact from T_3 = 15, tested at k = 15..18 only."""
    res = simulate(paper_example(steps=30))
    s = res.summary()
    c = s["certificate"]
    tb = {(e.source, e.target): e.delay for e in res.scenario.edges}
    few = sorted(
        f"{i}->{r}"
        for (i, r), k0 in res.exactness().items()
        if k0 is not None and 30 - tb[(i, r)] - k0 + 1 < MIN_SAMPLES
    )
    assert few == ["3->4"]
    assert sorted(c["not_enough_samples_edges"]) == few
    assert c["exact_by_T"] + c["late"] + c["never"] + c["not_enough_samples"] == c["edges"]
    text = format_text(
        {**s, "delays": {k: v for k, v in zip(s["fill_steps"], tb.values(), strict=True)}}, []
    )
    assert "not enough samples   1 edge: 3->4 (from k = 15)" in text and "15*" in text


def test_analyze_and_run_share_one_guarantee_sentence():
    sc = replace(paper_example(steps=120), network=Network(defaults=Channel(jitter=2, margin=1)))
    design_time = analyze_scenario(sc)["network"]["guarantee"]
    run_time = simulate(sc).guarantee()
    assert design_time.startswith(GUARANTEE)
    assert run_time == f"within the bound: {GUARANTEE}"


def test_beyond_the_bound_explains_what_exact_by_t_i_then_means():
    sc = replace(paper_example(steps=120), network=Network(defaults=Channel(jitter=4, bound=None)))
    sc = replace(sc, edges=tuple(replace(e, channel=Channel(bound=e.delay + 1)) for e in sc.edges))
    res = simulate(prepare(sc))
    s = res.summary()
    s["delays"] = {f"{e.source}->{e.target}": e.delay for e in sc.edges}
    text = format_text(s, [])
    assert not s["within_bound"]
    assert "'exact by T_i' counts what this run did: Lemma 1 promises it only within the bound" in (
        text
    )
