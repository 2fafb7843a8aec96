"""Set-up of the embedded cluster's workers (a Dask ``preload`` module).

A Ctrl-C at the terminal reaches every process of the foreground process group, the
cluster's worker processes included; without this, each worker would end in a
``KeyboardInterrupt`` traceback while the sweep shuts the cluster down in order. The
sweep's own process handles the interrupt and closes the workers.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

__all__ = ["dask_setup"]


def dask_setup(worker: Any) -> None:  # noqa: ARG001 - Dask's preload interface
    """Ignore ``SIGINT`` in this worker process (its nanny stops it with ``SIGTERM``)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
