"""Channel keys and clock offsets in seconds (docs/time.md#keys-in-seconds).

Every design key in seconds (``margin_s``, ``bound_s`` on edges and in ``[network]``,
``clock_offset_s`` on agents) must load as the hand-written key in steps it stands for: the
same scenario, the same realization, the same ``predsync run --json``. The expected step
counts are computed independently, in exact rational arithmetic (:class:`fractions.Fraction`
of the decimal texts), not by the code under test. ``jitter_s`` and ``true_delay_s`` are
drawn in seconds (tests/test_physical_channels.py); here only their refusals.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predsync.core.errors import ScenarioError
from predsync.core.validation import MAX_DELAY
from predsync.scenario.files import dump_scenario, load_scenario, loads_scenario, scenario_diff
from predsync.scenario.interop import scenario_from_arrays
from predsync.simulation.realization import realize

DT = "0.01"


def text(*, agent1: str = "", edge0: str = "", edge1: str = "", network: str = "",
         top: str = "", dt: str | None = DT) -> str:  # fmt: skip
    """A two-agent scenario with dt = 10 ms; the arguments are extra lines of its tables."""
    head = f"dt = {dt}\n" if dt is not None else ""
    return (
        f'name = "secs"\nsteps = 80\n{head}{top}\n'
        "[exosystem]\nS = [[1.0]]\nF = [[-1.0]]\nv0 = [1.0]\n"
        f"[[agents]]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\n{agent1}\n"
        "[[agents]]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\n"
        f"[[edges]]\nfrom = 0\nto = 1\ndelay = 3\n{edge0}\n"
        f"[[edges]]\nfrom = 1\nto = 2\ndelay = 2\n{edge1}\n"
        f"[network]\nseed = 5\nloss = 0.2\n{network}\n"
    )


#: (table, key in steps, value in steps, value in seconds as written): each pair must agree
PAIRS = [
    ("edge0", "margin", 3, "0.03"),  # 0.03 / 0.01 = 2.9999999999999996
    ("edge0", "bound", 7, "0.07"),  # 7.000000000000001
    ("edge0", "margin", 2, "0.02"),
    ("edge0", "bound", 6, "0.06"),
    ("edge1", "margin", 0, "0"),  # 0 is allowed for a margin
    ("edge1", "margin", 0, "0.0"),
    ("network", "margin", 1, "0.01"),
    ("network", "bound", 9, "0.09"),
    ("agent1", "clock_offset", -2, "-0.02"),
    ("agent1", "clock_offset", 3, "0.03"),
]


def _run_json(path: Path, capsys) -> dict:
    from predsync.cli import main

    capsys.readouterr()
    assert main(["run", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize(("table", "key", "n", "secs"), PAIRS)
def test_a_key_in_seconds_is_the_key_in_steps(table, key, n, secs, tmp_path, capsys):
    steps_file = tmp_path / "steps.toml"
    secs_file = tmp_path / "secs.toml"
    steps_file.write_text(text(**{table: f"{key} = {n}"}))
    secs_file.write_text(text(**{table: f"{key}_s = {secs}"}))
    a, b = load_scenario(steps_file), load_scenario(secs_file)
    assert scenario_diff(a, b) == []
    # the value is the one computed independently, and the key is not silently dropped
    assert Fraction(secs) / Fraction(DT) == n
    assert scenario_diff(a, load_scenario_text(text())) != [] or n == 0
    ra, rb = realize(a), realize(b)
    np.testing.assert_array_equal(ra.message_delay, rb.message_delay)
    assert _run_json(steps_file, capsys) == _run_json(secs_file, capsys)


def load_scenario_text(t: str):
    return loads_scenario(t, "x.toml")


def test_every_key_in_seconds_at_once_in_a_fresh_process(tmp_path):
    """The path a user takes: two files, ``predsync run --json`` in fresh processes."""
    steps = text(
        agent1="clock_offset = 1",
        edge0="jitter = 2\nmargin = 1",
        edge1="true_delay = 3\nbound = 5",
        network="jitter = 1\nmargin = 2",
    )
    secs = text(
        agent1="clock_offset_s = 0.01",
        edge0="jitter = 2\nmargin_s = 0.01",
        edge1="true_delay = 3\nbound_s = 0.05",
        network="jitter = 1\nmargin_s = 0.02",
    )
    outs = []
    for name, body in (("steps.toml", steps), ("secs.toml", secs)):
        (tmp_path / name).write_text(body)
        res = subprocess.run(
            [sys.executable, "-m", "predsync", "run", name, "--json"],
            cwd=tmp_path, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        outs.append(json.loads(res.stdout))
    assert outs[0] == outs[1]
    # the network is the real one the keys describe: losses, and edge 0 -> 1 delays of
    # 3 + 0..2 steps of jitter
    md = realize(load_scenario(tmp_path / "secs.toml")).message_delay
    assert (md == -1).any() and set(md[0][md[0] >= 0].tolist()) == {3, 4, 5}


def test_saving_writes_steps_and_reads_back_the_same(tmp_path):
    sc = loads_scenario(
        text(
            agent1="clock_offset_s = -0.03",
            edge0='margin_s = 0.024\nrounding = "ceil"',
            edge1="bound_s = 0.05",
            network="margin_s = 0.02\ntrue_delay_s = 0.04",
        ),
        "x.toml",
    )
    out = dump_scenario(sc)
    # the canonical form is steps; a latency drawn in seconds stays in seconds
    assert [ln for ln in out.splitlines() if "_s =" in ln] == ["true_delay_s = 0.04"]
    for line in ("clock_offset = -3", "margin = 3", "bound = 5", "margin = 2"):
        assert line in out.splitlines()
    assert scenario_diff(sc, loads_scenario(out, "y.toml")) == []


# --------------------------------------------------------------------------- rounding


def _ceil(secs: str) -> int:
    return math.ceil(Fraction(secs) / Fraction(DT))


def _nearest(secs: str) -> int:
    return math.floor(Fraction(secs) / Fraction(DT) + Fraction(1, 2))


SEC_KEYS = [
    ("edge0", "margin"),
    ("edge0", "bound"),
    ("network", "margin"),
    ("network", "bound"),
    ("agent1", "clock_offset"),
]
#: and the latency keys drawn in seconds, for the refusals they share
ALL_SEC_KEYS = [
    *SEC_KEYS,
    ("edge0", "jitter"),
    ("edge0", "true_delay"),
    ("network", "jitter"),
    ("network", "true_delay"),
]


def _value(sc, table: str, key: str) -> int:
    if table == "agent1":
        return sc.agents[0].clock_offset
    ch = sc.edges[0].channel if table == "edge0" else sc.network.defaults
    return getattr(ch, key)


@pytest.mark.parametrize(("table", "key"), SEC_KEYS)
@pytest.mark.parametrize("secs", ["0.064", "0.066"])
def test_a_non_multiple_needs_a_rounding(table, key, secs):
    where = {"edge0": "edges[0]", "network": "network", "agent1": "agents[1]"}[table]
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(text(**{table: f"{key}_s = {secs}"}), "x.toml")
    msg = str(exc.value)
    assert f"{where}.{key}_s: {secs} s is " in msg and "not a whole number" in msg
    assert 'rounding = "ceil" or "nearest"' in msg and "\n" not in msg
    for rounding, expected in (("ceil", _ceil(secs)), ("nearest", _nearest(secs))):
        sc = loads_scenario(
            text(**{table: f"{key}_s = {secs}"}, top=f'rounding = "{rounding}"'), "x.toml"
        )
        assert _value(sc, table, key) == expected
    assert (_ceil(secs), _nearest(secs)) == ((7, 6) if secs == "0.064" else (7, 7))


def test_the_edge_rounding_wins_and_applies_to_every_key_of_the_edge():
    sc = loads_scenario(
        text(
            edge0='bound_s = 0.054\nmargin_s = 0.016\nrounding = "ceil"',
            network="margin_s = 0.024",
            agent1="clock_offset_s = -0.026",
            top='rounding = "nearest"',
        ),
        "x.toml",
    )
    ch = sc.edges[0].channel
    assert (ch.bound, ch.margin) == (_ceil("0.054"), _ceil("0.016")) == (6, 2)
    assert sc.network.defaults.margin == _nearest("0.024") == 2
    assert sc.agents[0].clock_offset == _nearest("-0.026") == -3
    # a rounding on an edge in steps only is refused
    with pytest.raises(ScenarioError, match=r"edges\[1\]\.rounding: applies to the keys in"):
        loads_scenario(text(edge1='jitter = 1\nrounding = "ceil"'), "x.toml")


# --------------------------------------------------------------------------- refusals


def _cli_error(body: str, tmp_path, capsys) -> str:
    from predsync.cli import main

    path = tmp_path / "s.toml"
    path.write_text(body)
    capsys.readouterr()
    code = main(["analyze", str(path)])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(("table", "key"), ALL_SEC_KEYS)
def test_both_keys_are_refused_in_one_line(table, key, tmp_path, capsys):
    where = {"edge0": "edges[0]", "network": "network", "agent1": "agents[1]"}[table]
    line = _cli_error(text(**{table: f"{key} = 2\n{key}_s = 0.02"}), tmp_path, capsys)
    assert f"s.toml: {where}: expected one of {key} (steps) and {key}_s (seconds), got both" in line


@pytest.mark.parametrize(("table", "key"), ALL_SEC_KEYS)
def test_seconds_without_dt_are_refused_in_one_line(table, key, tmp_path, capsys):
    where = {"edge0": "edges[0]", "network": "network", "agent1": "agents[1]"}[table]
    line = _cli_error(text(**{table: f"{key}_s = 0.02"}, dt=None), tmp_path, capsys)
    assert f"s.toml: {where}.{key}_s: a " in line
    assert "in seconds needs the sampling period dt" in line and f"({key} = ...)" in line


@pytest.mark.parametrize(("table", "key"), [k for k in ALL_SEC_KEYS if k[1] != "clock_offset"])
@pytest.mark.parametrize("secs", ["-0.01", "-1e-12", "nan", "inf", '"10ms"'])
def test_negative_or_not_a_number_is_refused(table, key, secs, tmp_path, capsys):
    line = _cli_error(text(**{table: f"{key}_s = {secs}"}), tmp_path, capsys)
    low = ">= 0" if key in ("jitter", "margin") else "> 0"
    assert f"{key}_s: expected a {key.replace('_', ' ')} in seconds, a number {low}" in line


@pytest.mark.parametrize(("key", "zero_ok"), [("jitter", True), ("margin", True),
                                              ("true_delay", False), ("bound", False)])  # fmt: skip
def test_zero_is_a_jitter_or_a_margin_but_not_a_delay_or_a_bound(key, zero_ok):
    drawn = key in ("jitter", "true_delay")  # in seconds: kept as given, never rounded
    name = f"{key}_s" if drawn else key
    body = text(edge0=f"{key}_s = 0")
    if zero_ok:
        assert getattr(loads_scenario(body, "x.toml").edges[0].channel, name) == 0
    else:
        with pytest.raises(ScenarioError, match=rf"edges\[0\]\.{key}_s: expected .* > 0, got 0"):
            loads_scenario(body, "x.toml")
    # below one period after rounding: the minimum of the key in steps
    body = text(edge0=f"{key}_s = 0.004", top='rounding = "nearest"')
    if drawn:
        assert getattr(loads_scenario(body, "x.toml").edges[0].channel, name) == 0.004
    elif zero_ok:
        assert getattr(loads_scenario(body, "x.toml").edges[0].channel, key) == 0
    else:
        with pytest.raises(ScenarioError, match="0 steps after rounding"):
            loads_scenario(body, "x.toml")


def test_a_clock_offset_in_seconds_has_the_range_of_the_key_in_steps():
    big = (MAX_DELAY + 2) * 0.01
    for s in (big, -big):
        with pytest.raises(ScenarioError, match=r"agents\[1\]\.clock_offset_s: .* sampling"):
            loads_scenario(text(agent1=f"clock_offset_s = {s!r}"), "x.toml")
    with pytest.raises(ScenarioError, match=r"edges\[0\]\.jitter_s: .* at most 1,000,000"):
        loads_scenario(text(edge0=f"jitter_s = {big!r}"), "x.toml")


def test_the_api_dicts_take_keys_in_seconds_too():
    sc = scenario_from_arrays(
        S=[[1.0]], F=[[-1.0]], v0=[1.0],
        agents=[dict(A=[[0.5]], B=[[1.0]], C=[[1.0]], clock_offset_s=0.02)],
        edges=[{"from": 0, "to": 1, "delay_s": 0.03, "jitter_s": 0.02, "margin_s": 0.01}],
        dt=0.01,
    )  # fmt: skip
    ch = sc.edges[0].channel
    assert (sc.edges[0].delay, ch.jitter_s, ch.margin, sc.agents[0].clock_offset) == (
        3, 0.02, 1, 2
    )  # fmt: skip
    assert ch.bound is None and sc.network is None  # the design keys stay in steps


# --------------------------------------------------------------------------- property

#: the range of each key in steps (docs/networks.md): n * dt must load as n
RANGES = {
    "margin": (0, MAX_DELAY),
    "bound": (1, MAX_DELAY),
    "clock_offset": (-MAX_DELAY, MAX_DELAY),
}


@st.composite
def key_and_steps(draw):
    table, key = draw(st.sampled_from(SEC_KEYS))
    lo, hi = RANGES[key]
    n = draw(st.one_of(st.integers(lo, min(hi, lo + 50)), st.integers(lo, hi)))
    return table, key, n


@settings(max_examples=60, deadline=None)
@given(key_and_steps(), st.sampled_from(["0.001", "0.01", "0.02", "0.05", "0.1", "0.0333"]))
def test_n_periods_in_seconds_load_as_n(kn, dt):
    table, key, n = kn
    secs = n * float(dt)  # what a user writes: the product in floating point
    body = text(**{table: f"{key}_s = {secs!r}"}, dt=dt)
    if table == "edge0" and key == "bound":
        body = body.replace("delay = 3", "delay = 1", 1)  # a bound covers its delay
    if table == "network" and key == "bound":
        body = body.replace("delay = 3", "delay = 1", 1).replace("delay = 2", "delay = 1", 1)
    assert _value(loads_scenario(body, "x.toml"), table, key) == n


#: the rows of docs/scenario-format.md (error messages of the keys in seconds), exactly
DOCUMENTED = [
    (dict(edge0="jitter = 1\njitter_s = 0.01"),
     "edges[0]: expected one of jitter (steps) and jitter_s (seconds), got both (edge 0 -> 1)"),
    (dict(network="margin = 1\nmargin_s = 0.01"),
     "network: expected one of margin (steps) and margin_s (seconds), got both"),
    (dict(agent1="clock_offset = 1\nclock_offset_s = 0.01"),
     "agents[1]: expected one of clock_offset (steps) and clock_offset_s (seconds), got both"),
    (dict(edge0="jitter_s = 0.02", dt=None),
     "edges[0].jitter_s: a jitter in seconds needs the sampling period dt (top-level dt = ... "
     "in seconds), or give the jitter in steps (jitter = ...) (edge 0 -> 1)"),
    (dict(network="margin_s = 0.064"),
     "network.margin_s: 0.064 s is 6.4 sampling periods (dt = 0.01 s), not a whole number; "
     'expected a multiple of dt, or set rounding = "ceil" or "nearest"'),
    (dict(edge0="jitter_s = -0.01"),
     "edges[0].jitter_s: expected a jitter in seconds, a number >= 0, got -0.01 (edge 0 -> 1)"),
    (dict(edge0="true_delay_s = 0"),
     "edges[0].true_delay_s: expected a true delay in seconds, a number > 0, got 0 (edge 0 -> 1)"),
    (dict(edge1='jitter = 1\nrounding = "ceil"'),
     "edges[1].rounding: applies to the keys in seconds (delay_s, margin_s, bound_s), not to "
     "keys in steps"),
]  # fmt: skip


@pytest.mark.parametrize(("kw", "expected"), DOCUMENTED)
def test_the_documented_messages(kw, expected, tmp_path, capsys):
    body = text(**kw)
    if kw.get("dt", DT) is None:
        body = body.replace("dt = ", "# dt = ")
    assert (
        _cli_error(body, tmp_path, capsys) == f"predsync: error: {tmp_path / 's.toml'}: {expected}"
    )


def _doc_section() -> str:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "time.md").read_text()
    return doc.split("{#keys-in-seconds}")[1].split("\n## ")[0]


def test_the_example_of_the_docs_is_what_analyze_prints(tmp_path):
    sec = _doc_section()
    toml = sec.split("```toml\n")[1].split("```")[0]
    quoted = sec.split("```text\n")[1].split("```")[0].splitlines()
    (tmp_path / "v2v.toml").write_text(toml)
    res = subprocess.run(
        [sys.executable, "-m", "predsync", "analyze", "v2v.toml"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    printed = res.stdout.splitlines()
    assert printed[:5] == quoted[:5]
    start = printed.index(quoted[6])
    assert printed[start : start + len(quoted) - 6] == quoted[6:]
    # and the design keys in steps the text says they stand for give the same scenario (the
    # latencies stay drawn in seconds)
    steps = (
        toml.replace("clock_offset_s = 0.02", "clock_offset = 2")
        .replace("bound_s = 0.09", "bound = 9")
        .replace("margin_s = 0.02", "margin = 2")
        .replace("delay_s = 0.03", "delay = 3")
        .replace("delay_s = 0.05", "delay = 5")
    )
    left = sorted(ln.split(" =")[0] for ln in steps.splitlines() if "_s =" in ln)
    assert left == ["delay_s", "jitter_s", "jitter_s", "true_delay_s"]
    assert scenario_diff(loads_scenario(toml, "v2v.toml"), loads_scenario(steps, "v2v.toml")) == []
