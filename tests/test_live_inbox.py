"""The receiver and the in-process replay of the live runtime, without processes.

The replay runs the live step code (:class:`predsync.live.agent.NodeProcess`) in one loop;
it is checked against the reference engine (an independent implementation of the delay
channels) and against the exactness of the exosystem's windows read by age.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError
from predsync.live.clock import parse_duration_ns
from predsync.live.replay import max_difference, replay, usage_mismatches
from predsync.scenario.builtin import paper_example
from predsync.simulation.nodes import AgentNode, InEdge, Message
from predsync.simulation.prepared import prepare
from predsync.simulation.simulate import simulate
from predsync.theory.design import design

K = 60
SC = paper_example(steps=K)
DES = design(SC)


def nominal() -> np.ndarray:
    return np.array([[e.delay] * (K + 1) for e in SC.edges])


@pytest.mark.parametrize(
    ("method", "controller"),
    [("exact", "state"), ("exact", "output"), ("propagated", "state"), ("uncompensated", "state")],
)
def test_replay_of_the_ideal_network_is_the_reference_engine(method, controller):
    live = replay(
        prepare(SC, np.shape(nominal())[1] - 1, design=DES, receive="playout"),
        method,
        controller,
        nominal(),
    )
    ref = simulate(SC, method=method, controller=controller, engine="reference")
    assert max_difference(live.result, ref) == 0.0
    assert live.result.exactness() == ref.exactness()
    assert live.deadline_miss.sum() == 0 and live.fill.sum() == 0


@settings(max_examples=10, deadline=None, phases=[Phase.explicit, Phase.generate])
@given(st.data())
def test_exosystem_messages_read_by_age_are_exact_whatever_they_wait(data):
    """Late, reordered or lost exosystem messages: read by age and filled by S, the inputs
    are S^(a+m) v(s) = v(k+m), so the run equals the ideal one to rounding."""
    delay = nominal()
    for e, edge in enumerate(SC.edges):
        if edge.source != 0:
            continue
        extra = data.draw(st.lists(st.integers(0, 3), min_size=K + 1, max_size=K + 1))
        lost = data.draw(st.lists(st.booleans(), min_size=K + 1, max_size=K + 1))
        extra[0] = 0  # the first message is on time (before it the input is zero, eq. (22))
        delay[e] += extra
        delay[e, 1:][np.array(lost[1:])] = -1
    policy = data.draw(st.sampled_from(["playout", "freshest"]))
    live = replay(
        prepare(SC, np.shape(delay)[1] - 1, design=DES, receive=policy), "exact", "state", delay
    )
    ref = simulate(SC, method="exact", engine="reference")
    assert max_difference(live.result, ref) < 1e-12
    first = [e for e, edge in enumerate(SC.edges) if edge.source == 0]
    assert live.fill[first].sum() == live.deadline_miss[first].sum()


def test_a_late_agent_message_changes_what_is_used_and_the_replay_sees_it():
    """The replay check can fail: one agent message delivered late is a miss and a fill."""
    delay = nominal()
    e13 = [(e.source, e.target) for e in SC.edges].index((1, 3))
    delay[e13, 30] += 2
    late = replay(
        prepare(SC, np.shape(delay)[1] - 1, design=DES, receive="playout"), "exact", "state", delay
    )
    ideal = replay(
        prepare(SC, np.shape(nominal())[1] - 1, design=DES, receive="playout"),
        "exact",
        "state",
        nominal(),
    )
    assert late.deadline_miss[e13, 41] == 1 and late.fill[e13, 41] == 1
    assert late.message_age[e13, 41] == 12 and ideal.message_age[e13, 41] == 11
    assert usage_mismatches(late, ideal) == 3  # message_age, deadline_miss, fill at 41
    assert late.deadline_miss.sum() == 1


def _node(in_edges, method, policy):
    return AgentNode(
        A=[[0.5]], B=[[1.0]], C=[[1.0]], K=[[0.0]], K_xi=[[0.0]], S=np.eye(1), beta=0.5,
        in_edges=in_edges, out_edges={}, method=method, receive=policy,
    )  # fmt: skip


def test_playout_and_freshest_differ_only_with_a_bound():
    """A live agent hands its node the arrivals; the node's policy picks (docs/networks.md)."""
    for policy, used in (("playout", 2), ("freshest", 4), ("nominal", 4)):
        node = _node({0: InEdge(1.0, 2, bound=4)}, "uncompensated", policy)
        msgs = [Message(s, np.array([float(s)])) for s in range(5)]
        node.step(6, {0: msgs}, np.zeros(1))
        use = node.last_use[0]
        assert use.stamp == used and use.age == (2 if policy == "nominal" else 6 - used)
        # the observer read exactly that message: xi(7) = S_hat xi(6) + beta S m
        assert node.xi[0] == 0.5 * used


def test_before_the_first_message_the_input_is_none_and_a_miss_is_counted():
    node = _node({0: InEdge(1.0, 3)}, "exact", "playout")
    node.step(2, {}, np.zeros(1))
    use = node.last_use[0]
    assert use.stamp is None and not use.missed  # nothing due yet (eq. (22))
    node.step(3, {0: []}, np.zeros(1))
    assert node.last_use[0].stamp is None and node.last_use[0].missed


def test_an_unknown_policy_is_refused():
    with pytest.raises(PredsyncError, match="receive: expected one of freshest, playout"):
        _node({0: InEdge(1.0, 3)}, "exact", "newest")


@pytest.mark.parametrize("text", ["20", "ms", "-5ms", "0s", "nanms", "infs"])
def test_durations_need_a_unit_and_a_positive_value(text):
    with pytest.raises(ValueError):
        parse_duration_ns(text)


def test_the_report_page_of_a_run(tmp_path):
    """--report's page from a replayed run with one late message (no processes needed)."""
    from predsync.live.launcher import LiveOutcome
    from predsync.live.report import write_report
    from predsync.live.session import LiveSession

    delay = nominal()
    delay[3, 30] += 2  # edge 1->3
    run = replay(
        prepare(SC, np.shape(delay)[1] - 1, design=DES, receive="playout"), "exact", "state", delay
    )
    run.arrival_latency[:] = 1e-3
    run.attrs.update(
        live_period_s=0.02,
        live_receive="playout",
        live_network="loopback 127.0.0.1",
        live_transport="Cyclone DDS",
        live_scheduling="normal",
    )
    outcome = LiveOutcome("done", 0, {}, [], 1.0, 2.0)
    session = LiveSession(outcome, run, run, 0.0, [], 7, 5, 0)
    page = write_report(session, tmp_path).read_text()
    assert "Certificate" in page and "1-&gt;3" in page and "11..13" in page
    assert "1 deadline misses" in page and "Paper example" not in page
    # the site's navigation, with this page under its own label
    assert '<a href="index.html" class="current">Live run</a>' in page
    for png in ("live_delays.png", "live_replay.png", "live_misses.png"):
        assert (tmp_path / png).stat().st_size > 10_000 and png in page
    from predsync.cli.live import format_text

    text = format_text(session, SC)
    assert "1->3 realized delays (steps x messages): 11 x49, 13 x1" in text
    assert "1->3    11        11..13       1      1       12           4    4" in text
    # an emulated channel is said on the page as in the summary, with the misses it leaves
    run.attrs["live_emulated"] = "49 of 49 messages ... arrived at their drawn step"
    session.options["emulate"] = True
    session.real_misses = 0
    page = write_report(session, tmp_path / "emulated").read_text()
    assert "emulated channel: every receiver held or dropped each message" in page
    assert "49 of 49 messages ... arrived at their drawn step" in page
    assert "deadline misses the channel does not explain: 0" in page


# -- the channel in front of the node (holding, emulation) and the log stream --------------
@settings(max_examples=60, deadline=None)
@given(st.data())
def test_a_message_is_handed_over_at_the_later_of_its_arrival_and_its_drawn_step(data):
    """Against the definition: release = max(arrival, stamp + d), d the edge's delay or the
    drawn one (-1: dropped); take(k) hands over exactly the messages released by k."""
    from predsync.live.inbox import Receiver

    K = 30
    tau = data.draw(st.integers(1, 5))
    drawn = data.draw(st.lists(st.integers(-1, 8), min_size=K + 1, max_size=K + 1))
    emulate = data.draw(st.booleans())
    rx = Receiver([0], {0: tau}, {0: drawn} if emulate else None)
    arrivals = {s: s + data.draw(st.integers(0, 6)) for s in range(K + 1)}
    want = {}
    for s, a in arrivals.items():
        d = drawn[s] if emulate else tau
        want[s] = -1 if d < 0 else max(a, s + d)
    got: dict[int, int] = {}
    by_step: dict[int, list[int]] = {}
    for s, a in arrivals.items():
        by_step.setdefault(a, []).append(s)
    for k in range(K + 10):
        for s in by_step.get(k, []):
            assert rx.deliver(0, s, np.zeros(1), arrival=k) == want[s]
        for m in rx.take(k)[0]:
            got[m.stamp] = k
    assert got == {s: r for s, r in want.items() if r >= 0}


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_a_streamed_log_is_rebuilt_exactly(tmp_path_factory, data):
    """Rows of every dtype and shape, records arriving in any steps: what the launcher's sink
    writes is what the node logged."""
    from predsync.live.log import LogSink, NodeLog, load_log

    K = data.draw(st.integers(0, 12))
    log = NodeLog(node=3, steps=K)
    sink = LogSink(tmp_path_factory.mktemp("log") / "node_3.npz", 3, K)
    rng = np.random.default_rng(data.draw(st.integers(0, 99)))
    for k in range(K + 1):
        log.array("xi", (2,))[k] = rng.normal(size=2)
        log.array("used_0", (), np.int64, fill=-1)[k] = k - 2
        log.array("miss_0", (), np.int8, fill=0)[k] = k % 2
        if k >= K // 2:  # an array that appears later
            log.array(f"pred_{K}", (3, 2))[k] = rng.normal(size=(3, 2))
        for _ in range(data.draw(st.integers(0, 2))):
            log.received(0, k, k + 1, k + 2, int(rng.integers(2**40)), -5)
        if k % 3 == 0:
            log.synced(k, k + 1, k + 2, k + 3)
        log.steps_done = k + 1
        log.meta["t0_ns"] = 123
        for line in (log.meta_line() + log.stream(k)).splitlines():
            assert sink.apply(line)
    sink.flush("done")
    sink.close()
    back = load_log(sink.path)
    want = log.as_dict("done")
    assert set(back) == set(want)
    for name, value in want.items():
        nan = np.issubdtype(np.asarray(value).dtype, np.floating)
        assert np.array_equal(back[name], value, equal_nan=nan), name
