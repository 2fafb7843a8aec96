"""The layers: no import circle, a short top of the package, the contract enforced by
``make lint`` (import-linter), and every old module path still answering its names.

The import graph here is built independently of import-linter: every ``import`` statement of
every module, at module level and inside functions (``if TYPE_CHECKING:`` blocks aside), read
with :mod:`ast`.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "predsync"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")

# The public names of every module that moved, as the modules of version 0.1 listed them in
# __all__ (the classes of predsync.errors, which had no __all__).
OLD_PUBLIC: dict[str, tuple[str, ...]] = {
    "predsync.errors": (
        "PredsyncError",
        "ScenarioError",
        "DesignError",
        "StudyError",
        "ResourceError",
        "OutputError",
        "NonFiniteError",
        "Terminated",
    ),
    "predsync.vocabulary": (
        "METHODS",
        "FIGURE_ORDER",
        "CONTROLLERS",
        "ENGINES",
        "ENGINE_CHOICES",
        "RESULT_ENGINES",
        "RECORD",
        "RECOMPUTE",
        "GAIN_METHODS",
        "RECEIVE",
        "SEND",
        "DELAY_ROUNDING",
        "GAIN_CONVENTIONS",
        "METHOD_CHOICES",
        "check_choice",
        "check_method",
        "check_controller",
    ),
    "predsync.validation": (
        "MAX_MAGNITUDE",
        "MAX_DELAY",
        "MAX_STEPS",
        "MAX_SEED",
        "MAX_COUNT",
        "MAX_TOML_DEPTH",
        "parse_toml",
        "describe",
        "is_number",
        "is_integer",
        "shape_text",
        "plural",
        "check_keys",
        "to_float",
        "as_float",
        "as_int",
        "as_probability",
        "as_choice",
        "as_matrix",
        "as_vector",
    ),
    "predsync.fileio": (
        "write_atomic",
        "atomic_path",
        "check_output_paths",
        "check_output_dir",
        "sweep_stale_temps",
        "TEMP_PATTERN",
        "describe_os_error",
    ),
    "predsync.signals": (
        "TERMINATING",
        "raise_terminated",
        "signals_raise",
    ),
    "predsync._limits": (
        "available_bytes",
        "check_bytes",
        "format_bytes",
    ),
    "predsync.model": (
        "Agent",
        "Exosystem",
        "Edge",
        "Protocol",
        "Scenario",
    ),
    "predsync.timebase": (
        "MULTIPLE_RTOL",
        "MARGINAL_TOL",
        "MAX_DT",
        "MAX_INTERSAMPLE",
        "check_dt",
        "delay_steps",
        "steps_of_key",
        "zoh",
        "discretize_exosystem",
        "time_of",
        "time_label",
        "Intersample",
        "intersample",
        "check_models_dt",
    ),
    "predsync.interop": (
        "DELAY_UNITS",
        "from_control",
        "agent_from_statespace",
        "is_statespace",
    ),
    "predsync.generate": (
        "layered_dag",
        "chain",
        "dense_dag",
        "random_exosystem",
        "random_agent",
        "random_scenario",
    ),
    "predsync.scenarios": (
        "PAPER_ALPHAS",
        "PAPER_DELAYS",
        "PAPER_K",
        "PAPER_K_XI",
        "OMEGA",
        "paper_example",
    ),
    "predsync.network": (
        "CHANNEL_KEYS",
        "CHANNEL_STEP_MINIMUM",
        "CHANNEL_SECONDS_KEYS",
        "BURST_KEYS",
        "NETWORK_KEYS",
        "Burst",
        "Channel",
        "Network",
        "EdgeChannel",
        "Realization",
        "Selection",
        "NetworkRecord",
        "channel_from_table",
        "network_from_table",
        "check_channel",
        "check_network",
        "check_clock_offset",
        "channel_to_toml",
        "edge_channels",
        "bounds",
        "clock_offsets",
        "is_ideal",
        "realize",
        "realization_from_delays",
        "load_realization",
        "recorded_receive",
        "write_realization_csv",
        "select",
    ),
    "predsync.scenario_io": (
        "FORMAT_VERSION",
        "DEFAULT_STEPS",
        "load_scenario",
        "loads_scenario",
        "dump_scenario",
        "scenario_from_arrays",
        "scenario_from_statespace",
        "scenario_from_digraph",
        "validate",
        "make_acyclic",
        "scenario_diff",
    ),
    "predsync.analysis": (
        "Delays",
        "delay_graph",
        "topological_order",
        "layers",
        "horizons",
        "exact_from",
        "windows",
        "prediction_lengths",
        "longest_path_edges",
        "comm_load",
        "find_cycle",
        "acyclic_subgraph",
        "NetworkAnalysis",
        "analyze_network",
        "scenario_analysis",
    ),
    "predsync.design": (
        "is_stabilizable",
        "is_detectable",
        "RegulatorSolution",
        "solve_regulator",
        "feedback_gain",
        "observer_gain",
        "weighted_in_degrees",
        "coupling_rho",
        "beta_range",
        "choose_beta",
        "AgentDesign",
        "Design",
        "design",
        "design_models",
        "format_interval",
        "SCHUR_TOL",
        "LEMMA2_EPS",
    ),
    "predsync.batched_linalg": (
        "spectral_radii",
        "pbh_full_rank",
        "regulator_stack",
        "dare_stack",
        "lqr_gains",
    ),
    "predsync.certificate": (
        "EXACT_RTOL",
        "NEVER",
        "Certifier",
        "errors_of_history",
        "exact_from",
        "exactness_of_history",
        "norms",
        "passes",
    ),
    "predsync.nodes": (
        "InEdge",
        "OutEdge",
        "Message",
        "Use",
        "ExosystemNode",
        "AgentNode",
    ),
    "predsync.engines": (
        "ReferenceNetwork",
        "run_reference",
    ),
    "predsync.engines.reference": (
        "ReferenceNetwork",
        "resolve_windows",
        "run_reference",
    ),
    "predsync.engines.batched": (
        "BatchedEngine",
        "run_batched",
    ),
    "predsync.engines.batched_network": ("NetworkPath",),
    "predsync.engines.schedule": (
        "Schedule",
        "exactness_schedule",
    ),
    "predsync.engines.progress": (
        "Progress",
        "progress",
    ),
    "predsync.resources": (
        "Estimate",
        "Plan",
        "available_memory",
        "parse_memory",
        "format_bytes",
        "record_set",
        "estimate_run",
        "plan_run",
        "memory_limit",
    ),
    "predsync.results": (
        "EXACT_RTOL",
        "SETTLING_TOL",
        "SMALL_NETWORK_EDGES",
        "SimulationResult",
        "nonfinite_error",
        "first_nonfinite",
        "regulated_output",
    ),
    "predsync.simulate": ("simulate",),
    "predsync.comparison": (
        "METRIC_VARIABLES",
        "compare_results",
        "compare",
        "comparison_rows",
        "format_comparison",
    ),
    "predsync.peer": (
        "AugmentedSystem",
        "augmented_system",
        "simulate_peer",
    ),
    "predsync.report.paper": (
        "COLUMN_TITLES",
        "RUNS",
        "FIGURE_CAPTIONS",
        "X0_EXTRA",
        "paper_runs",
        "metrics_rows",
        "exactness_rows",
        "load_rows",
        "format_table",
        "answer_rows",
        "answer_sentence",
        "index_context",
        "reproduce_paper",
        "write_index",
    ),
    "predsync.report.platoon": (
        "NETWORK_VARIANTS",
        "NOMINAL",
        "network_runs",
        "network_rows",
        "INTERSAMPLE",
        "platoon_runs",
        "control_crosscheck",
        "reproduce_platoon",
        "write_platoon_page",
    ),
    "predsync.platoon": (
        "PlatoonSpec",
        "V2VNetwork",
        "V2V_NETWORKS",
        "vehicle",
        "leader_exosystem",
        "reference_maps",
        "placed_gains",
        "platoon_scenario",
        "platoon_toml",
        "motion",
        "metrics",
        "spacing_table",
    ),
    "predsync.bench": (
        "bench_memory_bytes",
        "check_bench_size",
        "literal_exact",
        "peak_rss_mib",
        "profile_engines",
        "profile_steady",
        "run_bench",
        "run_from_file",
        "run_network",
        "run_peer",
    ),
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def import_graph() -> nx.DiGraph:
    """Module -> module, for every import between predsync modules (TYPE_CHECKING aside)."""
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    g = nx.DiGraph()
    g.add_nodes_from(files)
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text())
        stack: list[ast.AST] = [tree]
        while stack:
            node = stack.pop()
            if isinstance(node, ast.If) and _is_type_checking(node):
                stack.extend(node.orelse)
                continue
            stack.extend(ast.iter_child_nodes(node))
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    pkg = pkg[: len(pkg) - node.level + 1]
                    base = ".".join(pkg + ([base] if base else []))
                targets = [f"{base}.{a.name}" for a in node.names] + [base]
            for t in targets:
                while t and t not in files:
                    t = t.rpartition(".")[0]
                if t and t != mod and t.startswith("predsync"):
                    g.add_edge(mod, t)
    return g


def test_no_import_circle_among_the_modules():
    g = import_graph()
    # the package roots import their own modules to re-export them: leave the root out
    g.remove_node("predsync")
    circles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert circles == [], circles
    assert g.number_of_edges() > 200  # the graph is real: hundreds of imports were read


def test_at_most_eight_modules_at_the_top_of_the_package():
    top = sorted(p.name for p in PKG.glob("*.py") if p.name not in ("__init__.py", "__main__.py"))
    assert len(top) <= 8, top
    packages = sorted(p.name for p in PKG.iterdir() if (p / "__init__.py").exists())
    for layer in ("core", "scenario", "theory", "simulation", "report", "cli"):
        assert layer in packages


def test_a_node_process_imports_no_design_analysis_or_engine():
    """A deployed node imports what it needs (docs/live.md), not the theory or the engines."""
    g = import_graph()
    reach = nx.descendants(g, "predsync.live.agent")
    assert not {
        m for m in reach if m.startswith(("predsync.theory", "predsync.simulation.engines"))
    }


def _lint(tree: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", str(tree / "pyproject.toml")],
        cwd=tree,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(tree / "src"), "PATH": "/usr/bin:/bin"},
        timeout=300,
    )


@pytest.mark.parametrize(
    "module, line, where",
    [
        ("core/errors.py", "import predsync.cli\n", "module level"),
        (
            "scenario/model.py",
            "\n\ndef _sneak():\n    from predsync.simulation import results\n    return results\n",
            "inside a function",
        ),
    ],
)
def test_the_contract_catches_an_import_against_the_layers(tmp_path, module, line, where):
    tree = tmp_path / "repo"
    shutil.copytree(PKG, tree / "src" / "predsync", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    ok = _lint(tree)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "Contracts: 3 kept, 0 broken" in ok.stdout
    target = tree / "src" / "predsync" / module
    target.write_text(target.read_text() + line)
    bad = _lint(tree)
    assert bad.returncode != 0, where
    assert "predsync's layers point one way BROKEN" in bad.stdout, bad.stdout


def test_an_old_module_path_still_answers_every_name_with_a_warning():
    """In a fresh process: each old path imports, warns (or is a package now) and has every
    name its module of version 0.1 exported."""
    from predsync import _moved

    code = (
        "import importlib, json, sys, warnings\n"
        "old_public = json.loads(sys.stdin.read())\n"
        "out = {}\n"
        "for old, names in old_public.items():\n"
        "    with warnings.catch_warnings(record=True) as w:\n"
        "        warnings.simplefilter('always')\n"
        "        m = importlib.import_module(old)\n"
        "    warned = sum(issubclass(x.category, DeprecationWarning) for x in w)\n"
        "    out[old] = [warned, [n for n in names if not hasattr(m, n)]]\n"
        "print(json.dumps(out))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        input=json.dumps(OLD_PUBLIC),
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert sorted(result) == sorted(OLD_PUBLIC)
    for old, (warned, missing) in result.items():
        assert missing == [], (old, missing)
        if old in _moved.MOVED:
            assert warned >= 1, old
        else:  # a package now (predsync.platoon, predsync.bench): the names, no warning
            assert warned == 0, old
            assert (PKG / old.split(".", 1)[1] / "__init__.py").exists()


def test_an_old_path_is_the_very_module_where_one_module_moved_whole():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        old = importlib.import_module("predsync.results")
    new = importlib.import_module("predsync.simulation.results")
    assert old is new


def test_the_layers_figure_of_the_docs_is_current():
    """docs/figures/layers.svg was drawn from today's import graph (its embedded numbers)."""
    spec = importlib.util.spec_from_file_location("layers_figure", ROOT / "docs/figures/layers.py")
    assert spec is not None and spec.loader is not None
    fig = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fig)
    data = fig.summary()
    svg = (ROOT / "docs/figures/layers.svg").read_text()
    assert fig.embedded(svg) == json.loads(json.dumps(fig.shown(data), sort_keys=True)), (
        "docs/figures/layers.svg is not current: run .venv/bin/python docs/figures/layers.py"
    )
    for pkg, modules in data["modules"].items():  # the picture names every package
        assert f"predsync.{pkg}" in svg
        assert modules
    assert data["layers"][0] == ["cli"] and data["layers"][-1] == ["core"]


def test_the_architecture_page_quotes_the_contract_as_it_is():
    """docs/architecture.md quotes the layers contract of pyproject.toml word for word."""
    import re
    import tomllib

    page = (ROOT / "docs/architecture.md").read_text()
    quoted = re.search(r"```toml\n(.*?)```", page, re.S)
    assert quoted is not None
    (contract,) = tomllib.loads(quoted.group(1))["tool"]["importlinter"]["contracts"]
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (actual,) = [c for c in config["contracts"] if c["id"] == "layers"]
    assert contract == actual
