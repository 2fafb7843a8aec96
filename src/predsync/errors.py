"""Errors that predsync reports to a user as one line.

Every error raised because of bad *input* (a scenario file, a study file, a
command-line value) is a :class:`PredsyncError`. Its message names the field
and says what was expected, e.g.
``agents[2].B: expected 3 rows to match A (3x3), got 2``. The CLI prints the
message on one line and exits with code 2, without a traceback.
"""

from __future__ import annotations


class PredsyncError(ValueError):
    """Bad input: the message names the field and what was expected."""


class ScenarioError(PredsyncError):
    """A scenario (file or API input) is malformed or violates an assumption."""


class DesignError(PredsyncError):
    """The design step cannot satisfy an assumption (regulator equations, beta, ...)."""


class StudyError(PredsyncError):
    """A study file (sweep or Monte Carlo) is malformed."""
