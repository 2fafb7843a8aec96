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
"""

from predsync.analysis import NetworkAnalysis, analyze_network
from predsync.design import Design, design
from predsync.errors import DesignError, PredsyncError, ScenarioError
from predsync.generate import random_scenario
from predsync.model import Agent, Edge, Exosystem, Protocol, Scenario
from predsync.nodes import AgentNode, ExosystemNode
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

__version__ = "0.1.0"

__all__ = [
    "Agent",
    "AgentNode",
    "Design",
    "DesignError",
    "Edge",
    "Exosystem",
    "ExosystemNode",
    "NetworkAnalysis",
    "PredsyncError",
    "Protocol",
    "Scenario",
    "ScenarioError",
    "SimulationResult",
    "analyze_network",
    "design",
    "dump_scenario",
    "load_scenario",
    "loads_scenario",
    "make_acyclic",
    "paper_example",
    "random_scenario",
    "scenario_from_arrays",
    "scenario_from_digraph",
    "scenario_from_statespace",
    "simulate",
    "validate",
    "__version__",
]
