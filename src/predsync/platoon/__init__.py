"""The vehicle platoon (docs/platoon.md): ``model`` (cars, leader, V2V networks, the
scenario, motion and metrics) and ``report`` (``predsync reproduce platoon``).

The names of :mod:`predsync.platoon.model` are importable from here too, as they were when
the platoon was one module.
"""

from predsync.platoon.model import (
    V2V_NETWORKS,
    PlatoonSpec,
    V2VNetwork,
    leader_exosystem,
    metrics,
    motion,
    placed_gains,
    platoon_scenario,
    platoon_toml,
    reference_maps,
    spacing_table,
    vehicle,
)

__all__ = [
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
]
