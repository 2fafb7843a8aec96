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
As before, the attributes ``predsync.design`` and ``predsync.simulate`` are the
*functions* :func:`predsync.design.design` and :func:`predsync.simulate.simulate`, also
after their modules were imported (``from predsync.design import solve_regulator``
reaches the module as usual).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> module of this package that defines it
_EXPORTS: dict[str, str] = {
    "NetworkAnalysis": "analysis",
    "analyze_network": "analysis",
    "Design": "design",
    "design": "design",
    "DesignError": "errors",
    "PredsyncError": "errors",
    "ScenarioError": "errors",
    "random_scenario": "generate",
    "from_control": "interop",
    "compare": "comparison",
    "intersample": "timebase",
    "Agent": "model",
    "Edge": "model",
    "Exosystem": "model",
    "Protocol": "model",
    "Scenario": "model",
    "AgentNode": "nodes",
    "ExosystemNode": "nodes",
    "Message": "nodes",
    "Burst": "network",
    "Channel": "network",
    "Network": "network",
    "load_realization": "network",
    "realize": "network",
    "SimulationResult": "results",
    "dump_scenario": "scenario_io",
    "load_scenario": "scenario_io",
    "loads_scenario": "scenario_io",
    "make_acyclic": "scenario_io",
    "scenario_from_arrays": "scenario_io",
    "scenario_from_digraph": "scenario_io",
    "scenario_from_statespace": "scenario_io",
    "validate": "scenario_io",
    "paper_example": "scenarios",
    "simulate": "simulate",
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
    "from_control",
    "intersample",
    "load_realization",
    "load_scenario",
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
    "__version__",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from predsync.analysis import NetworkAnalysis, analyze_network
    from predsync.comparison import compare
    from predsync.design import Design, design
    from predsync.errors import DesignError, PredsyncError, ScenarioError
    from predsync.generate import random_scenario
    from predsync.interop import from_control
    from predsync.model import Agent, Edge, Exosystem, Protocol, Scenario
    from predsync.network import Burst, Channel, Network, load_realization, realize
    from predsync.nodes import AgentNode, ExosystemNode, Message
    from predsync.results import SimulationResult
    from predsync.scenario_io import (
        dump_scenario,
        load_scenario,
        loads_scenario,
        make_acyclic,
        scenario_from_arrays,
        scenario_from_digraph,
        scenario_from_statespace,
        validate,
    )
    from predsync.scenarios import paper_example
    from predsync.simulate import simulate
    from predsync.timebase import intersample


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
_SHADOWED = frozenset(n for n, mod in _EXPORTS.items() if n == mod)


class _Package(types.ModuleType):
    """The package module: importing ``predsync.design`` (or ``predsync.simulate``) binds
    the submodule as an attribute of the package; keep the function of that name instead."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
