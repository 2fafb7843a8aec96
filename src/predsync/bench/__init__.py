"""Benchmarks of the engines (``predsync bench``, docs/scale.md): ``engines`` (timings,
profiles, the user's run from a file, the real-network path) and ``peer`` (the closed loop
as one augmented LTI system in python-control, the independent cross-check).

The names of :mod:`predsync.bench.engines` are importable from here too, as they were when
the benchmark was one module (imported on first use: the benchmark imports the engines).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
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
]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("predsync.bench.engines"), name)
    raise AttributeError(f"module 'predsync.bench' has no attribute {name!r}")
