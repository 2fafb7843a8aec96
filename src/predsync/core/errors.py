"""Errors that predsync reports to a user as one line.

Every error raised because of bad *input* (a scenario file, a study file, a
command-line value, an output path, a request that does not fit in memory) is a
:class:`PredsyncError`. Its message names the field and says what was expected, e.g.
``agents[2].B: expected 3 rows to match A (3x3), got 2``. The CLI prints the
message on one line and exits with code 2, without a traceback.
"""

from __future__ import annotations


class PredsyncError(ValueError):
    """Bad input: the message names the field and what was expected."""


class ScenarioError(PredsyncError):
    """A scenario (file or API input) is malformed or violates an assumption."""


class TraceError(PredsyncError):
    """A per-message trace or a recording (CSV, MCAP, result file) that cannot be read; the
    message names the file, the row (or topic) and the column."""


class DesignError(PredsyncError):
    """The design step cannot satisfy an assumption (regulator equations, beta, ...)."""


class StudyError(PredsyncError):
    """A study file (sweep or Monte Carlo) is malformed."""


class ResourceError(PredsyncError):
    """A request needs more memory than the limit (:mod:`predsync.simulation.resources`).

    The message names the quantity, the estimate, the limit and the way out.
    """


class OutputError(PredsyncError):
    """An output path cannot be written (or must not be: an input, a device, a directory)."""


class NonFiniteError(PredsyncError):
    """A simulation's state left float64's range; the message names the step and the agent."""


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like Ctrl-C so that every cleanup runs (the CLI exits 143)."""
