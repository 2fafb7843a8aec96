"""Old module paths, kept importable for one release (version 0.2 moved them into layers).

Until version 0.1 most modules sat at the top of the package (``predsync.network``,
``predsync.scenario_io``, ``predsync.simulate``, ...). They now live in the layer they belong
to (docs/architecture.md). Importing an old path still works and warns once with a
:class:`DeprecationWarning` naming the new one; a module that was split answers every name
it had from the module that holds it now. Names exported by ``predsync`` itself
(``predsync.simulate``, ``predsync.load_scenario``, ...) are unchanged and do not warn.

Examples
--------
>>> import sys, warnings
>>> _ = sys.modules.pop("predsync.network", None)  # as in a fresh process
>>> with warnings.catch_warnings(record=True) as caught:
...     warnings.simplefilter("always")
...     from predsync.network import Channel, realize
>>> Channel.__module__, realize.__module__
('predsync.scenario.channels', 'predsync.simulation.realization')
>>> str(caught[0].message)  # doctest: +ELLIPSIS
'predsync.network moved: import from predsync.scenario.channels, ...
>>> del sys.modules["predsync.network"]  # the next import warns again, as in a fresh process
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from collections.abc import Sequence
from typing import Any

__all__ = ["MOVED", "install"]

#: old module path -> the module(s) that hold its names now, in lookup order
MOVED: dict[str, tuple[str, ...]] = {
    "predsync.errors": ("predsync.core.errors",),
    "predsync.vocabulary": ("predsync.core.vocabulary",),
    "predsync.validation": ("predsync.core.validation",),
    "predsync.fileio": ("predsync.core.fileio",),
    "predsync.signals": ("predsync.core.signals",),
    "predsync._limits": ("predsync.core.limits",),
    "predsync.model": ("predsync.scenario.model",),
    "predsync.timebase": ("predsync.scenario.timebase", "predsync.simulation.intersample"),
    "predsync.interop": ("predsync.scenario.interop",),
    "predsync.generate": ("predsync.scenario.generate",),
    "predsync.scenarios": ("predsync.scenario.builtin",),
    "predsync.network": (
        "predsync.scenario.channels",
        "predsync.simulation.realization",
        "predsync.simulation.selection",
        "predsync.simulation.record",
    ),
    "predsync.scenario_io": (
        "predsync.scenario.files",
        "predsync.scenario.checks",
        "predsync.scenario.interop",
    ),
    "predsync.analysis": ("predsync.theory.analysis", "predsync.scenario.graph"),
    "predsync.design": ("predsync.theory.design",),
    "predsync.batched_linalg": ("predsync.theory.batched_linalg",),
    "predsync.certificate": ("predsync.theory.certificate",),
    "predsync.nodes": ("predsync.simulation.nodes",),
    "predsync.engines": ("predsync.simulation.engines",),
    "predsync.engines.reference": (
        "predsync.simulation.engines.reference",
        "predsync.simulation.prepared",
    ),
    "predsync.engines.batched": ("predsync.simulation.engines.batched",),
    "predsync.engines.batched_network": ("predsync.simulation.engines.batched_network",),
    "predsync.engines.schedule": ("predsync.simulation.engines.schedule",),
    "predsync.engines.progress": ("predsync.core.progress",),
    "predsync.resources": ("predsync.simulation.resources",),
    "predsync.results": ("predsync.simulation.results",),
    "predsync.simulate": ("predsync.simulation.simulate",),
    "predsync.comparison": ("predsync.simulation.comparison",),
    "predsync.peer": ("predsync.bench.peer",),
    "predsync.report.paper": (
        "predsync.paper.reproduce",
        "predsync.paper.site",
        "predsync.core.text",
    ),
    "predsync.report.platoon": ("predsync.platoon.report",),
}


def _warn(old: str, new: Sequence[str]) -> None:
    warnings.warn(
        f"{old} moved: import from {', '.join(new)} (or the names predsync exports); "
        "the old path goes in a later release",
        DeprecationWarning,
        stacklevel=3,
    )


class _Facade(types.ModuleType):
    """A split module's old path: each name from the module that holds it now."""

    _homes: tuple[str, ...]

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        for home in self._homes:
            mod = importlib.import_module(home)
            if hasattr(mod, name):
                return getattr(mod, name)
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")

    def __dir__(self) -> list[str]:
        names: set[str] = set()
        for home in self._homes:
            names.update(dir(importlib.import_module(home)))
        return sorted(names)


class _Loader(importlib.abc.Loader):
    def __init__(self, old: str, homes: tuple[str, ...]) -> None:
        self.old, self.homes = old, homes

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        _warn(self.old, self.homes)
        if len(self.homes) == 1:  # the very module, so that its state is shared
            return importlib.import_module(self.homes[0])
        facade = _Facade(self.old, f"Moved: see {', '.join(self.homes)}.")
        facade._homes = self.homes
        return facade

    def exec_module(self, module: types.ModuleType) -> None:
        return None


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: Any = None, target: Any = None
    ) -> importlib.machinery.ModuleSpec | None:
        homes = MOVED.get(fullname)
        if homes is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Loader(fullname, homes))


def install() -> None:
    """Put the finder of the old paths first on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
