"""Scenario files: round trip, every class of bad input, constructors, and `predsync analyze`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import control
import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.cli import main
from predsync.core.errors import ScenarioError
from predsync.scenario.builtin import (
    PAPER_ALPHAS,
    PAPER_DELAYS,
    PAPER_K,
    paper_agent_matrices,
    paper_example,
)
from predsync.scenario.checks import make_acyclic, validate
from predsync.scenario.files import dump_scenario, load_scenario, loads_scenario, scenario_diff
from predsync.scenario.interop import (
    scenario_from_arrays,
    scenario_from_digraph,
    scenario_from_statespace,
)
from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "scenarios" / "paper_example.toml"

# --------------------------------------------------------------------------- the shipped file


def test_paper_example_file_equals_builtin():
    sc = load_scenario(PAPER_TOML)
    ref = paper_example()
    assert scenario_diff(sc, ref, atol=1e-12) == []
    # every number, checked against the paper's own parameters (not only the builtin)
    omega = 1.2
    S = np.array(
        [[np.cos(omega * np.pi), np.sin(omega * np.pi)],
         [-np.sin(omega * np.pi), np.cos(omega * np.pi)]]
    )  # fmt: skip
    np.testing.assert_allclose(sc.exosystem.S, S, atol=1e-12)
    np.testing.assert_array_equal(sc.exosystem.F, [[0.0, -1.0]])
    np.testing.assert_array_equal(sc.exosystem.v0, [1.0, 0.0])
    for i, (alpha, K) in enumerate(zip(PAPER_ALPHAS, PAPER_K, strict=True), 1):
        a1, a2, a3, a4 = alpha
        ag = sc.agent(i)
        np.testing.assert_array_equal(ag.A, [[0, 1, 0], [0, 0, a1], [a2, a3, a4]])
        np.testing.assert_array_equal(ag.B, [[0], [0], [1]])
        np.testing.assert_array_equal(ag.C, [[1, 0, 0]])
        np.testing.assert_array_equal(ag.K, [K])
        assert ag.x0 is None and ag.xi0 is None and ag.xhat0 is None  # zeros by default
    assert sc.delays() == PAPER_DELAYS
    assert set(sc.weights().values()) == {1.0}
    assert (sc.protocol.beta, sc.protocol.controller, sc.steps) == (0.25, "state", 300)


def test_to_toml_round_trip_of_paper_example_is_exact():
    sc = paper_example()
    text = sc.to_toml()
    back = loads_scenario(text)
    assert scenario_diff(back, sc) == []
    assert back.to_toml() == text


# --------------------------------------------------------------------------- round trip


# every finite float64 within the documented magnitude bound (MAX_MAGNITUDE = 1e12)
finite = st.floats(-1e12, 1e12, width=64)
names = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)


def mat(draw, r, c):
    return np.array(draw(st.lists(finite, min_size=r * c, max_size=r * c))).reshape(r, c)


def vec(draw, n):
    return np.array(draw(st.lists(finite, min_size=n, max_size=n)))


@st.composite
def random_scenarios(draw):
    q = draw(st.integers(1, 3))
    p = draw(st.integers(1, 2))
    N = draw(st.integers(1, 4))
    agents = []
    for _ in range(N):
        n = draw(st.integers(1, 3))
        m = draw(st.integers(1, 2))
        opt = draw(st.lists(st.booleans(), min_size=6, max_size=6))
        agents.append(
            Agent(
                A=mat(draw, n, n),
                B=mat(draw, n, m),
                C=mat(draw, p, n),
                K=mat(draw, m, n) if opt[0] else None,
                L=mat(draw, n, p) if opt[1] else None,
                x0=vec(draw, n) if opt[2] else None,
                xi0=vec(draw, q) if opt[3] else None,
                xhat0=vec(draw, n) if opt[4] else None,
                name=draw(names) if opt[5] else None,
            )
        )
    edges = []
    for i in range(1, N + 1):
        sources = draw(st.sets(st.integers(0, i - 1), min_size=1))
        for j in sorted(sources):
            edges.append(Edge(j, i, draw(st.integers(1, 10**6)), draw(st.floats(1e-300, 1e12))))
    edges = draw(st.permutations(edges))
    protocol = Protocol(
        beta=draw(st.none() | finite),
        controller=draw(st.sampled_from(["state", "output"])),
        q_weight=draw(st.floats(1e-6, 1e6)),
        r_weight=draw(st.floats(1e-6, 1e6)),
        gain_method=draw(st.sampled_from(["lqr", "place"])),
    )
    return Scenario(
        name=draw(names),
        steps=draw(st.integers(1, 10**9)),
        exosystem=Exosystem(S=mat(draw, q, q), F=mat(draw, p, q), v0=vec(draw, q)),
        agents=tuple(agents),
        edges=tuple(edges),
        protocol=protocol,
    )


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_scenarios())
def test_round_trip_is_exact(sc):
    text = dump_scenario(sc)
    back = loads_scenario(text)
    assert scenario_diff(back, sc) == []  # atol = 0: bit-exact floats
    for a, b in zip(back.agents, sc.agents, strict=True):
        assert np.array_equal(np.signbit(a.A), np.signbit(b.A))  # -0.0 survives
    assert dump_scenario(back) == text
    # and it is plain TOML that another reader parses the same way
    data = tomllib.loads(text)
    assert data["steps"] == sc.steps and len(data["edges"]) == len(sc.edges)


# --------------------------------------------------------------------------- bad input

AG = "A = [[0.5, 1.0], [0.0, 0.5]]\nB = [[0.0], [1.0]]\nC = [[1.0, 0.0]]\n"
AG3 = "A = [[0.5, 1.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.1]]\nB = [[0.0], [1.0], [1.0]]\n" \
      "C = [[1.0, 0.0, 0.0]]\n"  # fmt: skip
EXO = "[exosystem]\nS = [[1.0, 0.0], [0.0, 1.0]]\nF = [[-1.0, 0.0]]\nv0 = [1.0, 0.0]\n"
EDGES = [(0, 1, 2), (1, 2, 3), (0, 3, 1), (2, 3, 1)]


def build(top='name = "t"\nsteps = 10\n', exo=EXO, agents=(AG, AG, AG), edges=EDGES,
          protocol='[protocol]\nbeta = 0.5\ncontroller = "state"\n', extra=""):  # fmt: skip
    parts = [top, exo]
    for body in agents:
        parts.append("[[agents]]\n" + body)
    for e in edges:
        if isinstance(e, str):
            parts.append("[[edges]]\n" + e)
        else:
            j, i, tau = e
            parts.append(f"[[edges]]\nfrom = {j}\nto = {i}\ndelay = {tau}\n")
    parts.append(protocol)
    parts.append(extra)
    return "\n".join(parts)


def test_base_text_is_valid():
    sc = loads_scenario(build())
    assert sc.N == 3 and sc.delays() == {(j, i): t for j, i, t in EDGES}


def edge(body):
    return [body, *EDGES[1:]]


BAD = {
    # malformed TOML, with line and column
    "toml-syntax": ("steps = \n", "<string>: malformed TOML: Invalid value (at line 1, column 9)"),
    "toml-unclosed": (build() + "\n[[agents]\n", "malformed TOML"),
    "toml-duplicate-key": (build(top="steps = 1\nsteps = 2\n"), "malformed TOML"),
    "version": (build(top="version = 2\n"), "version: expected 1, got 2"),
    # missing keys
    "missing-exosystem": (build(exo=""), "exosystem: required table is missing"),
    "missing-S": (
        build(exo="[exosystem]\nF = [[1.0]]\nv0 = [1.0]\n"),
        "exosystem.S: required key is missing",
    ),
    "missing-v0": (
        build(exo="[exosystem]\nS = [[1.0]]\nF = [[1.0]]\n"),
        "exosystem.v0: required key is missing",
    ),
    "missing-agents": (build(agents=()), "agents: expected at least one agent"),
    "missing-C": (
        build(agents=(AG, "A = [[1.0]]\nB = [[1.0]]\n", AG)),
        "agents[2].C: required key is missing",
    ),
    "missing-edges": (build(edges=()), "edges: expected at least one edge"),
    "missing-delay": (
        build(edges=edge("from = 0\nto = 1\n")),
        "edges[0].delay: required key is missing",
    ),
    "missing-to": (
        build(edges=edge("from = 0\ndelay = 1\n")),
        "edges[0].to: required key is missing",
    ),
    # unknown keys (typos)
    "unknown-top": (
        build(top="stepz = 3\n"),
        "top level: unknown key 'stepz' (did you mean 'steps'?)",
    ),
    "unknown-agent": (
        build(agents=(AG + "k = [[1.0, 1.0]]\n", AG, AG)),
        "agents[1]: unknown key 'k' (did you mean 'K'?)",
    ),
    "unknown-protocol": (
        build(protocol="[protocol]\nbetta = 0.3\n"),
        "protocol: unknown key 'betta' (did you mean 'beta'?)",
    ),
    "unknown-edge": (
        build(edges=edge("from = 0\nto = 1\ndelai = 2\ndelay = 2\n")),
        "edges[0]: unknown key 'delai' (did you mean 'delay'?)",
    ),
    "unknown-exo": (build(exo=EXO + "x0 = [1.0]\n"), "exosystem: unknown key 'x0'"),
    # wrong table types
    "exo-not-table": (
        build(exo="exosystem = 3\n"),
        "exosystem: expected a table ([exosystem]), got 3",
    ),
    "agents-not-aot": (
        build(agents=(), extra="[agents]\nA = [[1.0]]\n"),
        "agents: expected an array of tables",
    ),
    "name-not-string": (build(top="name = 3\n"), "name: expected a string, got 3"),
    # wrong shapes
    "S-not-square": (
        build(exo="[exosystem]\nS = [[1.0, 0.0]]\nF = [[1.0, 0.0]]\nv0 = [1.0]\n"),
        "exosystem.S: expected a square matrix, got 1x2",
    ),
    "F-columns": (
        build(
            exo="[exosystem]\nS = [[1.0, 0.0], [0.0, 1.0]]\n"
            "F = [[1.0, 0.0, 0.0]]\nv0 = [1.0, 0.0]\n"
        ),
        "exosystem.F: expected 2 columns to match S (2x2), got 3",
    ),
    "v0-length": (
        build(
            exo="[exosystem]\nS = [[1.0, 0.0], [0.0, 1.0]]\n"
            "F = [[1.0, 0.0]]\nv0 = [1.0, 0.0, 0.0]\n"
        ),
        "exosystem.v0: expected 2 entries to match S (2x2), got 3",
    ),
    "A-not-square": (
        build(
            agents=(
                "A = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]\nB = [[1.0], [1.0]]\nC = [[1.0, 0.0]]\n",
                AG,
                AG,
            )
        ),
        "agents[1].A: expected a square matrix, got 2x3",
    ),
    "B-rows": (
        build(agents=(AG3, AG3.replace("B = [[0.0], [1.0], [1.0]]", "B = [[0.0], [1.0]]"), AG3)),
        "agents[2].B: expected 3 rows to match A (3x3), got 2",
    ),
    "C-columns": (
        build(agents=(AG.replace("C = [[1.0, 0.0]]", "C = [[1.0, 0.0, 0.0]]"), AG, AG)),
        "agents[1].C: expected 2 columns to match A (2x2), got 3",
    ),
    "C-rows-vs-F": (
        build(agents=(AG, AG, AG.replace("C = [[1.0, 0.0]]", "C = [[1.0, 0.0], [0.0, 1.0]]"))),
        "agents[3].C: expected 1 row to match F (1x2: p = 1 regulated outputs), got 2",
    ),
    "K-shape": (
        build(agents=(AG + "K = [[1.0], [2.0]]\n", AG, AG)),
        "agents[1].K: expected shape 1x2 (m x n: B is 2x1, A is 2x2), got 2x1",
    ),
    "L-shape": (
        build(agents=(AG + "L = [[1.0, 2.0]]\n", AG, AG)),
        "agents[1].L: expected shape 2x1 (n x p: A is 2x2, C is 1x2), got 1x2",
    ),
    "x0-length": (
        build(agents=(AG + "x0 = [1.0]\n", AG, AG)),
        "agents[1].x0: expected 2 entries (n = 2: A is 2x2), got 1",
    ),
    "xi0-length": (
        build(agents=(AG, AG + "xi0 = [1.0, 2.0, 3.0]\n", AG)),
        "agents[2].xi0: expected 2 entries (q = 2: S is 2x2), got 3",
    ),
    "xhat0-length": (
        build(agents=(AG + "xhat0 = [1.0, 2.0, 3.0]\n", AG, AG)),
        "agents[1].xhat0: expected 2 entries (n = 2: A is 2x2), got 3",
    ),
    "ragged": (
        build(agents=(AG.replace("[0.0, 0.5]]", "[0.5]]"), AG, AG)),
        "agents[1].A: expected rows of equal length, row 1 has 2 entries, row 2 has 1",
    ),
    "vector-as-matrix": (
        build(exo=EXO.replace("F = [[-1.0, 0.0]]", "F = [-1.0, 0.0]")),
        "exosystem.F: expected a matrix (a list of rows, e.g. [[1.0, 2.0]] for one row), "
        "got a list of numbers",
    ),
    "empty-matrix": (
        build(agents=(AG.replace("B = [[0.0], [1.0]]", "B = []"), AG, AG)),
        "agents[1].B: expected a non-empty matrix",
    ),
    "string-entry": (
        build(agents=(AG.replace("[[0.5, 1.0]", '[[0.5, "x"]'), AG, AG)),
        "agents[1].A: row 1, column 2: expected a number, got 'x'",
    ),
    "bool-entry": (
        build(agents=(AG.replace("[[0.5, 1.0]", "[[0.5, true]"), AG, AG)),
        "agents[1].A: row 1, column 2: expected a number, got true",
    ),
    # non-finite numbers
    "inf-entry": (
        build(agents=(AG.replace("[[0.5, 1.0]", "[[inf, 1.0]"), AG, AG)),
        "agents[1].A: row 1, column 1: expected a finite number, got inf",
    ),
    "nan-v0": (
        build(exo=EXO.replace("v0 = [1.0, 0.0]", "v0 = [1.0, nan]")),
        "exosystem.v0: entry 2: expected a finite number, got nan",
    ),
    "nan-S": (
        build(exo=EXO.replace("[0.0, 1.0]]", "[0.0, -nan]]")),
        "exosystem.S: row 2, column 2: expected a finite number, got nan",
    ),
    # delays
    "delay-float": (
        build(edges=edge("from = 0\nto = 1\ndelay = 4.0\n")),
        "edges[0].delay: expected an integer in 1..1,000,000 (time steps), got the non-integer "
        "4.0; write 4, not 4.0 (edge 0 -> 1)",
    ),
    "delay-fraction": (
        build(edges=edge("from = 0\nto = 1\ndelay = 2.5\n")),
        "edges[0].delay: expected an integer in 1..1,000,000 (time steps), "
        "got the non-integer 2.5 (edge 0 -> 1)",
    ),
    "delay-zero": (
        build(edges=edge("from = 0\nto = 1\ndelay = 0\n")),
        "edges[0].delay: expected an integer in 1..1,000,000 (time steps), got 0 (edge 0 -> 1)",
    ),
    "delay-negative": (build(edges=edge("from = 0\nto = 1\ndelay = -3\n")), "got -3 (edge 0 -> 1)"),
    "delay-string": (
        build(edges=edge('from = 0\nto = 1\ndelay = "3"\n')),
        "edges[0].delay: expected an integer in 1..1,000,000 (time steps), got '3'",
    ),
    "delay-bool": (
        build(edges=edge("from = 0\nto = 1\ndelay = true\n")),
        "edges[0].delay: expected an integer in 1..1,000,000 (time steps), got true",
    ),
    # weights
    "weight-zero": (
        build(edges=edge("from = 0\nto = 1\ndelay = 2\nweight = 0.0\n")),
        "edges[0].weight: expected a number in (0, 1e12], got 0.0 (edge 0 -> 1)",
    ),
    "weight-negative": (
        build(edges=edge("from = 0\nto = 1\ndelay = 2\nweight = -1\n")),
        "edges[0].weight: expected a number in (0, 1e12], got -1.0 (edge 0 -> 1)",
    ),
    "weight-inf": (
        build(edges=edge("from = 0\nto = 1\ndelay = 2\nweight = inf\n")),
        "edges[0].weight: expected a number in (0, 1e12], got inf",
    ),
    "weight-string": (
        build(edges=edge('from = 0\nto = 1\ndelay = 2\nweight = "1"\n')),
        "edges[0].weight: expected a number in (0, 1e12], got '1'",
    ),
    # graph structure
    "node-type": (
        build(edges=edge('from = "0"\nto = 1\ndelay = 2\n')),
        "edges[0].from: expected an integer node index, got '0'",
    ),
    "unknown-to": (
        build(edges=[*EDGES, (1, 7, 2)]),
        "edges[4] (1 -> 7): to = 7 is not a node; expected 0 (the exosystem) or an agent 1..3",
    ),
    "unknown-from": (
        build(edges=[*EDGES, (-1, 2, 2)]),
        "edges[4] (-1 -> 2): from = -1 is not a node",
    ),
    "into-node-0": (
        build(edges=[*EDGES, (2, 0, 1)]),
        "edges[4] (2 -> 0): edges into node 0 are not allowed",
    ),
    "self-loop": (
        build(edges=[*EDGES, (2, 2, 1)]),
        "edges[4] (2 -> 2): self-loop; expected from != to",
    ),
    "duplicate": (
        build(edges=[*EDGES, (1, 2, 5)]),
        "edges[4] (1 -> 2): duplicate of edges[1] (1 -> 2)",
    ),
    "receives-from-no-one": (
        build(edges=[(0, 1, 2), (1, 2, 3)]),
        "agents[3]: receives from no one; expected at least one edge with to = 3",
    ),
    "not-reachable": (
        build(edges=[(0, 1, 2), (2, 3, 1), (3, 2, 1)]),
        "agents[2]: not reachable from node 0 (the exosystem)",
    ),
    "cycle": (
        build(edges=[*EDGES, (3, 1, 1)]),
        "edges: expected a directed acyclic graph (Assumption 1), found the cycle "
        "1 -> 2 -> 3 -> 1; use `predsync analyze --make-acyclic`",
    ),
    # steps and protocol
    "steps-zero": (
        build(top="steps = 0\n"),
        "steps: expected an integer in 1..1,000,000,000, got 0",
    ),
    "steps-float": (
        build(top="steps = 10.0\n"),
        "steps: expected an integer in 1..1,000,000,000, got the non-integer 10.0; "
        "write 10, not 10.0",
    ),
    "controller": (
        build(protocol='[protocol]\ncontroller = "sate"\n'),
        'protocol.controller: expected "state" or "output", got \'sate\'',
    ),
    "gain-method": (
        build(protocol='[protocol]\ngain_method = "lq"\n'),
        'protocol.gain_method: expected "lqr" or "place", got \'lq\'',
    ),
    "beta-nan": (
        build(protocol="[protocol]\nbeta = nan\n"),
        "protocol.beta: expected a number in [-1e12, 1e12], got nan",
    ),
    "beta-inf": (
        build(protocol="[protocol]\nbeta = -inf\n"),
        "protocol.beta: expected a number in [-1e12, 1e12], got -inf",
    ),
    "beta-string": (
        build(protocol='[protocol]\nbeta = "0.3"\n'),
        "protocol.beta: expected a number in [-1e12, 1e12], got '0.3'",
    ),
    "q-weight": (
        build(protocol="[protocol]\nq_weight = 0\n"),
        "protocol.q_weight: expected a number in (0, 1e12], got 0.0",
    ),
    "r-weight": (
        build(protocol="[protocol]\nr_weight = -2.0\n"),
        "protocol.r_weight: expected a number in (0, 1e12], got -2.0",
    ),
    # numbers a float64 cannot hold, or beyond the documented bound |x| <= 1e12
    "huge-int-matrix": (
        build(agents=(AG.replace("[[0.5, 1.0]", "[[0.5, 1" + "0" * 400 + "]"), AG, AG)),
        "agents[1].A: row 1, column 2: expected a finite number, got an integer of 401 digits",
    ),
    "huge-int-x0": (
        build(agents=(AG + "x0 = [1, -" + "9" * 400 + "]\n", AG, AG)),
        "agents[1].x0: entry 2: expected a finite number, got an integer of 400 digits",
    ),
    "huge-int-weight": (
        build(edges=edge("from = 0\nto = 1\ndelay = 2\nweight = 1" + "0" * 400 + "\n")),
        "edges[0].weight: expected a number in (0, 1e12], got an integer of 401 digits",
    ),
    "huge-int-beta": (
        build(protocol="[protocol]\nbeta = 1" + "0" * 400 + "\n"),
        "protocol.beta: expected a number in [-1e12, 1e12], got an integer of 401 digits",
    ),
    "magnitude-v0": (
        build(exo=EXO.replace("v0 = [1.0, 0.0]", "v0 = [1.0, 1e300]")),
        "exosystem.v0: entry 2: expected a number of magnitude <= 1e12, got 1e+300",
    ),
    "magnitude-F": (
        build(exo=EXO.replace("F = [[-1.0, 0.0]]", "F = [[1e308, -1e308]]")),
        "exosystem.F: row 1, column 1: expected a number of magnitude <= 1e12, got 1e+308",
    ),
    "magnitude-int-matrix": (
        build(agents=(AG.replace("[[0.5, 1.0]", "[[0.5, 1" + "0" * 20 + "]"), AG, AG)),
        "agents[1].A: row 1, column 2: expected a number of magnitude <= 1e12, got 1e+20",
    ),
    "delay-1e18": (
        build(edges=edge("from = 0\nto = 1\ndelay = 1000000000000000000\n")),
        "edges[0].delay: expected an integer in 1..1,000,000 (time steps), got "
        "1000000000000000000 (edge 0 -> 1)",
    ),
    "delay-2-63": (
        build(edges=edge(f"from = 0\nto = 1\ndelay = {2**63 - 1}\n")),
        f"edges[0].delay: expected an integer in 1..1,000,000 (time steps), got {2**63 - 1}",
    ),
    "steps-huge": (
        build(top="steps = 10000000000\n"),
        "steps: expected an integer in 1..1,000,000,000, got 10000000000",
    ),
    "steps-1e9-float": (
        build(top="steps = 1e9\n"),
        "steps: expected an integer in 1..1,000,000,000, got the non-integer 1000000000.0; "
        "write 1000000000, not 1000000000.0",
    ),
    # TOML that cannot be parsed safely
    "deep-nesting": (
        build(top="deep = " + "[" * 10_000 + "]" * 10_000 + "\n"),
        "malformed TOML: arrays or tables nested too deeply (expected at most 32 levels)",
    ),
    "deep-nesting-parsable": (
        build(top="deep = " + "[" * 40 + "]" * 40 + "\n"),
        "deep[0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0][0]"
        "[0][0][0]: nested 33 levels deep; expected at most 32",
    ),
}


@pytest.mark.parametrize("text, expected", list(BAD.values()), ids=list(BAD))
def test_bad_input_gets_one_line_message(text, expected):
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text)
    msg = str(info.value)
    assert expected in msg
    assert "\n" not in msg
    assert msg.startswith("<string>: ")


def test_cycle_message_names_a_real_cycle():
    text = build(edges=[*EDGES, (3, 1, 1)])
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text)
    cyc = str(info.value).split("found the cycle ")[1].split(";")[0].split(" -> ")
    delays = {(j, i) for j, i, _ in [*EDGES, (3, 1, 1)]}
    assert cyc[0] == cyc[-1]
    assert all((int(a), int(b)) in delays for a, b in zip(cyc[:-1], cyc[1:], strict=True))


def test_load_scenario_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="expected a scenario file, got a directory"):
        load_scenario(tmp_path)
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match="expected UTF-8 text"):
        load_scenario(bad)
    f = tmp_path / "s.toml"
    f.write_text(build(top="steps = 3\n"))
    assert load_scenario(f).name == "s"  # name defaults to the file stem
    f.write_text(build(edges=edge("from = 0\nto = 1\ndelay = 4.0\n")))
    with pytest.raises(ScenarioError, match=rf"^{f}: edges\[0\]\.delay"):
        load_scenario(f)


def test_validate_api_objects():
    sc = paper_example()
    from dataclasses import replace

    bad_agent = replace(sc.agents[1], B=np.zeros((2, 1)))
    with pytest.raises(
        ScenarioError, match=r"^agents\[2\]\.B: expected 3 rows to match A \(3x3\), got 2$"
    ):
        validate(replace(sc, agents=(sc.agents[0], bad_agent, *sc.agents[2:])))
    with pytest.raises(ScenarioError, match=r"edges\[0\]\.delay: .*non-integer 4\.0"):
        validate(sc.with_edges([Edge(0, 1, 4.0), *sc.edges[1:]]))
    with pytest.raises(ScenarioError, match=r"^agents\[1\]\.A: expected a 2-D matrix"):
        validate(replace(sc, agents=(replace(sc.agents[0], A=np.zeros(3)), *sc.agents[1:])))
    # numpy integer delays are integers
    assert validate(sc.with_edges([Edge(0, 1, np.int64(4)), *sc.edges[1:]])).edges[0].delay == 4


# --------------------------------------------------------------------------- constructors


def _paper_arrays():
    ref = paper_example()
    ex = ref.exosystem
    return ref, ex.S, ex.F, ex.v0


def test_constructors_agree_with_arrays():
    ref, S, F, v0 = _paper_arrays()
    common = dict(steps=300, beta=0.25, controller="state", name="paper-example")
    agents = []
    systems = []
    for alpha, K in zip(PAPER_ALPHAS, PAPER_K, strict=True):
        A, B, C = paper_agent_matrices(alpha)
        agents.append(dict(A=A.tolist(), B=B.tolist(), C=C.tolist(), K=[list(K)]))
        systems.append(control.ss(A, B, C, np.zeros((1, 1)), True))
    edges = [(j, i, tau, 1.0) for (j, i), tau in PAPER_DELAYS.items()]
    from_arrays = scenario_from_arrays(S, F, v0, agents=agents, edges=edges, **common)
    assert scenario_diff(from_arrays, ref) == []

    from_ss = scenario_from_statespace(
        S, F, v0, systems, edges, agent_options=[{"K": [list(K)]} for K in PAPER_K], **common
    )
    assert scenario_diff(from_ss, ref) == []

    g = nx.DiGraph()
    for (j, i), tau in reversed(list(PAPER_DELAYS.items())):  # insertion order does not matter
        g.add_edge(j, i, delay=tau, weight=1.0)
    from_graph = scenario_from_digraph(S, F, v0, agents, g, **common)
    assert scenario_diff(from_graph, ref) == []


def test_constructor_errors():
    ref, S, F, v0 = _paper_arrays()
    ag = dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    one = dict(S=[[1.0]], F=[[-1.0]], v0=[1.0])
    cont = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ScenarioError, match=r"agents\[1\]: a continuous-time system .* needs a"):
        scenario_from_statespace(**one, systems=[cont], edges=[(0, 1, 1)])
    feed = control.ss([[0.5]], [[1.0]], [[1.0]], [[1.0]], True)
    with pytest.raises(ScenarioError, match=r"agents\[1\]\.D: expected zero feedthrough"):
        scenario_from_statespace(**one, systems=[feed], edges=[(0, 1, 1)])
    with pytest.raises(ScenarioError, match=r"agents\[1\]: unknown key 'K_x'"):
        scenario_from_arrays(**one, agents=[dict(ag, K_x=[[1.0]])], edges=[(0, 1, 1)])
    with pytest.raises(ScenarioError, match=r"edges\[0\]: expected a tuple"):
        scenario_from_arrays(**one, agents=[ag], edges=[(0, 1)])
    g = nx.DiGraph()
    g.add_edge(0, 1)
    with pytest.raises(ScenarioError, match="graph: edge 0 -> 1: attribute 'delay' is missing"):
        scenario_from_digraph(**one, agents=[ag], graph=g)
    g = nx.DiGraph()
    g.add_edge(0, 5, delay=1)
    with pytest.raises(ScenarioError, match="graph: node 5 is not an agent"):
        scenario_from_digraph(**one, agents=[ag], graph=g)
    g = nx.DiGraph()
    g.add_edge(0, 1, delay=1.0)
    with pytest.raises(ScenarioError, match=r"edges\[0\]\.delay: .*non-integer 1\.0"):
        scenario_from_digraph(**one, agents=[ag], graph=g)


def test_make_acyclic_api():
    ag = dict(A=[[0.5]], B=[[1.0]], C=[[1.0]])
    one = dict(S=[[1.0]], F=[[-1.0]], v0=[1.0])
    edges = [(0, 1, 2), (1, 2, 2), (2, 3, 2), (3, 1, 1), (0, 3, 5)]
    with pytest.raises(ScenarioError, match="--make-acyclic"):
        scenario_from_arrays(**one, agents=[ag] * 3, edges=edges)
    cyc = scenario_from_arrays(**one, agents=[ag] * 3, edges=edges, allow_cycles=True)
    dag, dropped = make_acyclic(cyc)
    assert [e for e, _ in dropped] == [(3, 1)]
    assert "1 -> 2 -> 3 -> 1" in dropped[0][1]
    assert dag.delays() == {(0, 1): 2, (1, 2): 2, (2, 3): 2, (0, 3): 5}
    assert validate(dag).name == "scenario-acyclic"
    same, none = make_acyclic(dag)
    assert none == [] and same.delays() == dag.delays()


# --------------------------------------------------------------------------- CLI


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, "-m", "predsync", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


def test_cli_bad_input_exit_2_one_line_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD["B-rows"][0])
    res = _cli("analyze", bad)
    assert res.returncode == 2
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert (
        lines[0] == f"predsync: error: {bad}: agents[2].B: expected 3 rows to match A (3x3), got 2"
    )
    # a design failure (Assumption 2) is bad input too, and starts with the file name
    und = tmp_path / "undetectable.toml"
    und.write_text(
        build(
            agents=("A = [[2.0, 0.0], [0.0, 0.5]]\nB = [[1.0], [1.0]]\nC = [[0.0, 1.0]]\n", AG, AG)
        )
    )
    res = _cli("analyze", und, "--json")
    assert res.returncode == 2 and res.stdout == "" and "Traceback" not in res.stderr
    assert (
        res.stderr.strip()
        == f"predsync: error: {und}: agents[1]: (C, A) is not detectable (PBH test; Assumption 2)"
    )


def test_cli_analyze_text_and_json(capsys):
    assert main(["analyze", str(PAPER_TOML)]) == 0
    text = capsys.readouterr().out
    for needle in ["topological order: 0 1 2 3 4", "C_max", "114", "476", "rho", "K_xi"]:
        assert needle in text
    assert main(["analyze", str(PAPER_TOML), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    for key in ["w", "T", "windows", "comm_load", "beta", "rho", "gains"]:
        assert key in rep
    assert rep["w"] == {"1": 21, "2": 9, "3": 11, "4": 0}
    assert rep["T"] == {"1": 4, "2": 10, "3": 15, "4": 27}
    assert rep["windows"] == {
        "0->1": 21, "0->2": 9, "1->2": 9, "1->3": 11, "1->4": 0, "2->4": 0, "3->4": 0,
    }  # fmt: skip
    totals = ["full_window_arrays", "C_max", "C_bound", "shift_register"]
    assert {k: rep["comm_load"][k] for k in totals} == {
        "full_window_arrays": 57, "C_max": 114, "C_bound": 476, "shift_register": 14,
    }  # fmt: skip
    assert rep["beta"] == 0.25 and rep["rho"] == pytest.approx(0.75)
    assert set(rep["gains"]) == {"1", "2", "3", "4"}
    assert set(rep["gains"]["1"]) >= {"K", "K_xi", "L"}
    np.testing.assert_allclose(rep["gains"]["1"]["K_xi"], [[1.3898, 0.2363]], atol=1e-3)


def _cyclic_paper_file(tmp_path):
    text = PAPER_TOML.read_text().replace(
        "[protocol]",
        "[[edges]]\nfrom = 4\nto = 1\ndelay = 2\n\n"
        "[[edges]]\nfrom = 3\nto = 2\ndelay = 1\n\n[protocol]",
    )
    src = tmp_path / "cyc.toml"
    src.write_text(text)
    return src


def test_cli_make_acyclic_writes_dag(tmp_path, capsys):
    src = _cyclic_paper_file(tmp_path)
    assert main(["analyze", str(src)]) == 2  # refused without the option
    assert "--make-acyclic" in capsys.readouterr().err
    assert main(["analyze", str(src), "--make-acyclic"]) == 0
    out = capsys.readouterr().out
    written = tmp_path / "cyc.acyclic.toml"
    assert written.exists()
    assert "dropped 1 edge" in out and "4 -> 1: closes the cycle" in out
    dag = load_scenario(written)  # loads without allow_cycles: it is a DAG
    g = nx.DiGraph(list(dag.delays()))
    assert nx.is_directed_acyclic_graph(g)
    assert nx.descendants(g, 0) == {1, 2, 3, 4}
    orig = load_scenario(src, allow_cycles=True)
    assert set(dag.delays()) == set(orig.delays()) - {(4, 1)}
    # --out and --json: dropped edges in the JSON, file where asked
    target = tmp_path / "sub" / "dag.toml"
    assert main(["analyze", str(src), "--make-acyclic", "--out", str(target), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["make_acyclic"]["written"] == str(target)
    assert [d["edge"] for d in rep["make_acyclic"]["dropped"]] == ["4->1"]
    assert scenario_diff(load_scenario(target), dag) == []


def test_cli_make_acyclic_writes_nothing_on_error(tmp_path, capsys):
    src = _cyclic_paper_file(tmp_path)
    src.write_text(src.read_text().replace("beta = 0.25", "beta = 5.0"))  # Lemma 2 fails
    target = tmp_path / "out.toml"
    assert main(["analyze", str(src), "--make-acyclic", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "protocol.beta" in err and not target.exists()
    assert not list(tmp_path.glob(".*.tmp*"))  # no temporary file left (fileio.TEMP_PATTERN)
    assert main(["analyze", str(src), "--out", str(target)]) == 2
    assert "--out: only used with --make-acyclic" in capsys.readouterr().err
    assert main(["analyze", str(src), "--make-acyclic", "--out", str(src)]) == 2
    assert "an input of this command; refusing to overwrite it" in capsys.readouterr().err
