"""predsync: exact compensation of communication delays in heterogeneous multi-agent systems.

The data flow is scenario -> design -> nodes -> engine -> results -> report::

    >>> import predsync
    >>> sc = predsync.paper_example()
    >>> net = predsync.analyze_network(sc.delays(), sc.q, sc.N)
    >>> net.w[1], net.T[4]
    (21, 27)
    >>> round(predsync.design(sc).rho, 3)
    0.75
    >>> res = predsync.simulate(sc, method="exact", steps=60)
    >>> res.exactness()[(1, 3)] <= net.T[1]
    True

The names below are imported on first use (PEP 562), so ``import predsync`` and the
``predsync`` command start without python-control, scipy.signal, matplotlib or Dask.
The attributes ``predsync.design`` and ``predsync.simulate`` are the *functions*
:func:`predsync.theory.design.design` and :func:`predsync.simulation.simulate.simulate`.

The package is layered (docs/architecture.md): ``core`` (errors, vocabulary, checked input,
files, text), ``scenario`` (the model and its channels, time, files, the python-control and
networkx way in), ``theory`` (graph numbers, design, certificate), ``simulation`` (nodes,
realization, engines, results), ``report`` (figures, pages), the applications ``platoon``,
``sir``, ``studies``, ``live``, ``paper`` and ``bench``, and the ``cli`` on top. Modules moved
from the top of the package in version 0.2 still import from their old paths, with a
``DeprecationWarning`` (:mod:`predsync._moved`).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from predsync import _moved

__version__ = "0.1.0"

#: public name -> module of this package that defines it
_EXPORTS: dict[str, str] = {
    "NetworkAnalysis": "theory.analysis",
    "analyze_network": "theory.analysis",
    "analyze": "report.analysis",
    "AnalysisReport": "report.analysis",
    "IllPosedWarning": "theory.wellposed",
    "DesignWarning": "theory.wellposed",
    "Design": "theory.design",
    "design": "theory.design",
    "DesignError": "core.errors",
    "PredsyncError": "core.errors",
    "ScenarioError": "core.errors",
    "random_scenario": "scenario.generate",
    "from_control": "scenario.interop",
    "compare": "simulation.comparison",
    "intersample": "simulation.intersample",
    "Agent": "scenario.model",
    "Edge": "scenario.model",
    "Exosystem": "scenario.model",
    "Protocol": "scenario.model",
    "Scenario": "scenario.model",
    "AgentNode": "simulation.nodes",
    "ExosystemNode": "simulation.nodes",
    "Message": "simulation.nodes",
    "Burst": "scenario.channels",
    "Channel": "scenario.channels",
    "Network": "scenario.channels",
    "load_realization": "simulation.realization",
    "realize": "simulation.realization",
    "SimulationResult": "simulation.results",
    "dump_scenario": "scenario.files",
    "load_scenario": "scenario.files",
    "loads_scenario": "scenario.files",
    "make_acyclic": "scenario.checks",
    "scenario_from_arrays": "scenario.interop",
    "scenario_from_digraph": "scenario.interop",
    "scenario_from_statespace": "scenario.interop",
    "validate": "scenario.checks",
    "paper_example": "scenario.builtin",
    "simulate": "simulation.simulate",
    "load_trace": "scenario.trace",
    "fit_trace": "scenario.fit",
    "write_mcap": "simulation.mcap",
}

#: the names of :data:`_EXPORTS` and ``__version__`` (tests/test_imports.py checks it)
#: modules that ``import predsync`` and ``predsync --help`` never import (they are imported
#: where used); tests/test_imports.py guards it, benchmarks/bench_startup.py reports them
_DEFERRED_MODULES: tuple[str, ...] = (
    "control",
    "scipy.signal",
    "matplotlib",
    "networkx",
    "xarray",
    "pandas",
    "dask",
    "distributed",
    "tqdm",
    "jinja2",
)

__all__ = [
    "Agent",
    "AnalysisReport",
    "DesignWarning",
    "IllPosedWarning",
    "analyze",
    "AgentNode",
    "Burst",
    "Channel",
    "Design",
    "DesignError",
    "Edge",
    "Exosystem",
    "ExosystemNode",
    "Message",
    "Network",
    "NetworkAnalysis",
    "PredsyncError",
    "Protocol",
    "Scenario",
    "ScenarioError",
    "SimulationResult",
    "analyze_network",
    "compare",
    "design",
    "dump_scenario",
    "fit_trace",
    "from_control",
    "intersample",
    "load_realization",
    "load_scenario",
    "load_trace",
    "loads_scenario",
    "make_acyclic",
    "paper_example",
    "random_scenario",
    "realize",
    "scenario_from_arrays",
    "scenario_from_digraph",
    "scenario_from_statespace",
    "simulate",
    "validate",
    "write_mcap",
    "__version__",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from predsync.core.errors import DesignError, PredsyncError, ScenarioError
    from predsync.report.analysis import AnalysisReport, analyze
    from predsync.scenario.builtin import paper_example
    from predsync.scenario.channels import Burst, Channel, Network
    from predsync.scenario.checks import make_acyclic, validate
    from predsync.scenario.files import dump_scenario, load_scenario, loads_scenario
    from predsync.scenario.fit import fit_trace
    from predsync.scenario.generate import random_scenario
    from predsync.scenario.interop import (
        from_control,
        scenario_from_arrays,
        scenario_from_digraph,
        scenario_from_statespace,
    )
    from predsync.scenario.model import Agent, Edge, Exosystem, Protocol, Scenario
    from predsync.scenario.trace import load_trace
    from predsync.simulation.comparison import compare
    from predsync.simulation.intersample import intersample
    from predsync.simulation.mcap import write_mcap
    from predsync.simulation.nodes import AgentNode, ExosystemNode, Message
    from predsync.simulation.realization import load_realization, realize
    from predsync.simulation.results import SimulationResult
    from predsync.simulation.simulate import simulate
    from predsync.theory.analysis import NetworkAnalysis, analyze_network
    from predsync.theory.design import Design, design
    from predsync.theory.wellposed import DesignWarning, IllPosedWarning


def __getattr__(name: str) -> Any:
    """Import the module that defines ``name`` on first use and cache the name here."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'predsync' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"predsync.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


#: public functions named like the module that defines them
_SHADOWED = frozenset(n for n, mod in _EXPORTS.items() if mod.rsplit(".", 1)[-1] == n)


class _Package(types.ModuleType):
    """The package module: importing an old path ``predsync.design`` (or ``predsync.simulate``)
    binds the submodule as an attribute of the package; keep the function of that name."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

_moved.install()
