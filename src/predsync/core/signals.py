"""``SIGTERM`` and ``SIGHUP`` as exceptions, so that every cleanup runs when a job is stopped.

A batch system, ``kill`` or a closed terminal stops a process with ``SIGTERM`` or ``SIGHUP``,
whose default is to die at once: ``finally`` blocks would not run, and temporary files
(:func:`predsync.core.fileio.atomic_path`), worker processes or a Dask cluster would be left
behind. Inside :func:`signals_raise` both raise :class:`~predsync.core.errors.Terminated` (a
``KeyboardInterrupt``, handled like Ctrl-C) instead. The CLI wraps every command in it (exit
code 143); :func:`predsync.studies.run_study` wraps a sweep in it, keeping a handler that is
installed already (the CLI's, or one of the calling program's).

Examples
--------
>>> import os, signal
>>> from predsync.core.errors import Terminated
>>> try:
...     with signals_raise():
...         os.kill(os.getpid(), signal.SIGTERM)
... except Terminated as exc:
...     print("cleaned up after", exc)
cleaned up after SIGTERM
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import NoReturn

from predsync.core.errors import Terminated

__all__ = ["TERMINATING", "raise_terminated", "signals_raise"]

#: the signals that stop a job and that :func:`signals_raise` turns into ``Terminated``
TERMINATING: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGHUP)


def raise_terminated(signum: int, frame: object) -> NoReturn:
    """The signal handler: raise :class:`~predsync.core.errors.Terminated` naming the signal."""
    raise Terminated(signal.Signals(signum).name)


@contextlib.contextmanager
def signals_raise(*, keep_installed: bool = False) -> Iterator[None]:
    """While the block runs, :data:`TERMINATING` signals raise ``Terminated``.

    Parameters
    ----------
    keep_installed : bool, default False
        Install the handler only where the default action is in place, keeping a handler
        someone else installed (and an ignored signal ignored).

    Outside the main thread (where Python cannot install handlers) nothing changes; on
    exit the previous handlers are restored.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    for sig in TERMINATING:
        if keep_installed and signal.getsignal(sig) not in (signal.SIG_DFL, None):
            continue
        with contextlib.suppress(OSError, ValueError):
            old[sig] = signal.signal(sig, raise_terminated)
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
