"""Import guards of the fast start: what ``import predsync`` and the CLI may import.

Every check runs in a fresh interpreter (``sys.modules`` of the test process is full of
everything). Times are measured by ``benchmarks/bench_startup.py``, not here. The
plain-Python topological order of :mod:`predsync.theory.analysis` (which keeps networkx off the
load-and-analyse path) is checked against networkx on random graphs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import predsync
from predsync.core.errors import ScenarioError
from predsync.scenario.graph import find_cycle
from predsync.theory.analysis import topological_order

ROOT = Path(__file__).resolve().parents[1]
#: never imported by ``import predsync`` or ``predsync --help``
HEAVY = predsync._DEFERRED_MODULES


def _modules_after(code: str) -> set[str]:
    """The names in ``sys.modules`` after running ``code`` in a fresh interpreter."""
    probe = (
        f"{code}\nimport json, sys\n"
        "print('MODULES=' + json.dumps(sorted(sys.modules)), file=sys.stderr)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("MODULES=")]
    assert line, proc.stderr
    return set(json.loads(line[-1].removeprefix("MODULES=")))


def _cli(args: list[str]) -> str:
    return f"from predsync.cli import main\ntry:\n    main({args!r})\nexcept SystemExit:\n    pass"


def _heavy(mods: set[str], names=HEAVY) -> set[str]:
    return {n for n in names if n in mods}


def test_the_probe_sees_a_heavy_import():
    # the guard itself can fail: a module imported by the code is reported
    assert _heavy(_modules_after("import tqdm")) == {"tqdm"}


def test_import_predsync_imports_no_heavy_module():
    mods = _modules_after("import predsync")
    assert _heavy(mods) == set()
    assert "numpy" not in mods


def test_help_and_version_import_no_heavy_module_and_no_numpy():
    for args in (["--help"], ["--version"], []):
        mods = _modules_after(_cli(args))
        assert _heavy(mods) == set(), args
        assert "numpy" not in mods, args
        assert not {m for m in mods if m.startswith("predsync.cli.")}, args


def test_analyze_designs_without_python_control_or_any_heavy_module():
    mods = _modules_after(_cli(["analyze", str(ROOT / "scenarios" / "paper_example.toml")]))
    assert "predsync.cli.analyze" in mods and "predsync.theory.design" in mods
    # the gains are designed by the stacked solvers (predsync.theory.batched_linalg): no
    # python-control, and so no scipy.signal or matplotlib; no networkx, no study stack
    assert _heavy(mods, ("control", "scipy.signal", "matplotlib")) == set()
    assert _heavy(mods) == set()


def test_public_names_resolve_and_the_functions_shadow_their_modules():
    import predsync

    for name in predsync.__all__:
        assert getattr(predsync, name) is not None, name
    code = (
        "import warnings; warnings.simplefilter('ignore', DeprecationWarning)\n"
        "from predsync.theory.design import solve_regulator\nimport predsync.simulation.simulate\n"
        "from predsync.design import solve_regulator as old\nimport predsync.simulate\n"
        "import predsync, inspect\n"
        "assert old is solve_regulator\n"
        "assert inspect.isfunction(predsync.design), predsync.design\n"
        "assert inspect.isfunction(predsync.simulate), predsync.simulate\n"
        "assert predsync.design.__module__ == 'predsync.theory.design'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        predsync.nope  # noqa: B018


def test_version_option_prints_the_package_version():
    import predsync

    proc = subprocess.run(
        [sys.executable, "-m", "predsync", "--version"], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"predsync {predsync.__version__}"


def test_help_summaries_are_the_sub_commands_own_help():
    import argparse

    from predsync.cli import COMMANDS, SUMMARIES, build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    own = {a.dest: a.help for a in sub._choices_actions}
    assert set(own) == set(COMMANDS) == set(SUMMARIES)
    assert own == SUMMARIES


def test_a_command_gets_its_full_parser_and_a_typo_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "predsync", "analyze", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 0 and "--make-acyclic" in proc.stdout
    proc = subprocess.run(
        [sys.executable, "-m", "predsync", "anlyze", "x.toml"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "invalid choice: 'anlyze'" in proc.stderr and "'analyze'" in proc.stderr


# ---- the plain-Python topological order against networkx ------------------------------


@st.composite
def digraphs(draw) -> tuple[dict[tuple[int, int], int], int]:
    n = draw(st.integers(1, 9))
    pairs = [(j, i) for j in range(n + 1) for i in range(n + 1) if j != i]
    edges = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=3 * n))
    acyclic = draw(st.booleans())
    if acyclic:  # orient along a random permutation: a DAG
        perm = draw(st.permutations(range(n + 1)))
        rank = {v: k for k, v in enumerate(perm)}
        edges = list({(j, i) if rank[j] < rank[i] else (i, j) for j, i in edges})
    return {e: draw(st.integers(1, 5)) for e in edges}, n


@settings(max_examples=200, deadline=None)
@given(digraphs())
def test_topological_order_and_cycle_check_equal_networkx(graph):
    delays, n = graph
    g = nx.DiGraph()
    g.add_nodes_from(range(n + 1))
    g.add_edges_from(delays)
    if nx.is_directed_acyclic_graph(g):
        assert topological_order(delays, range(n + 1)) == list(
            nx.lexicographical_topological_sort(g)
        )
        sub = nx.DiGraph(list(delays))
        assert topological_order(delays) == list(nx.lexicographical_topological_sort(sub))
        assert find_cycle(delays) is None
    else:
        cycle = find_cycle(delays)
        assert cycle is not None
        ring = [*cycle, cycle[0]]
        assert all((a, b) in delays for a, b in zip(ring, ring[1:], strict=False))
        with pytest.raises(ScenarioError, match="found the cycle"):
            topological_order(delays, range(n + 1))


def test_all_lists_exactly_the_lazy_names():
    import predsync

    assert set(predsync.__all__) == {*predsync._EXPORTS, "__version__"}
    assert len(predsync.__all__) == len(set(predsync.__all__))
