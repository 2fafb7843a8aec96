"""Simple memory limits for the generators and the benchmarks, checked before allocating.

``available_bytes()`` is what the machine can give now (``MemAvailable`` of
``/proc/meminfo``; the physical memory where that is missing); :func:`check_bytes` refuses a
request above it with one line naming the quantity, the estimate and the limit.

Examples
--------
>>> format_bytes(3 * 2**30), format_bytes(1536)
('3 GiB', '1.5 KiB')
>>> check_bytes(2**40, "bench: the records", limit=2**30, hint="fewer --steps")
Traceback (most recent call last):
...
predsync.core.errors.PredsyncError: bench: the records need about 1 TiB, more than the 1 GiB ...
"""

from __future__ import annotations

import os

from predsync.core.errors import PredsyncError

__all__ = ["available_bytes", "check_bytes", "format_bytes"]


def available_bytes() -> int:
    """Memory available to a new allocation now, in bytes."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - exotic platforms
        return 2**63


def format_bytes(n: float) -> str:
    """``n`` bytes with a binary unit, three significant digits."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def check_bytes(
    need: float,
    what: str,
    *,
    limit: float | None = None,
    hint: str = "",
    error: type[PredsyncError] = PredsyncError,
) -> None:
    """Raise one line if ``need`` bytes exceed ``limit`` (default: :func:`available_bytes`)."""
    limit = available_bytes() if limit is None else limit
    if need > limit:
        raise error(
            f"{what} need about {format_bytes(need)}, more than the {format_bytes(limit)} "
            f"available" + (f"; {hint}" if hint else "")
        )
