"""Studies: sweeps and Monte Carlo runs of many scenarios on Dask (dask.distributed).

A *study* is a base scenario plus what varies. Its TOML file (format in
``docs/studies.md``) names the base (``"paper"``, a scenario file or a generator spec),
a grid (every combination of the listed values) and/or random draws (reproducible by
seed), and the methods and controllers to compare on every case.

The data flow, one module per step:

============  ==========================================================================
module        job
============  ==========================================================================
parameters    what may vary, and the admissible range of every value
spec          the study file -> a checked :class:`Study` (every value, at load)
cases         the study -> its cases (lazily), their ids, the scenario of each
memory        the memory of the largest case, checked before dispatch
task          one case on a worker -> one row per ``method x controller``
runner        the cases on Dask: resume, bounded dispatch, a clean Ctrl-C
store         part files (checked on resume) -> the results table (Parquet, CSV)
summary       the table -> headline numbers
page          the summary figure and ``index.html``
============  ==========================================================================

Examples
--------
>>> st = loads_study('[base]\\nscenario = "paper"\\n[grid]\\nbeta = [0.1, 0.2, 0.3]\\n')
>>> [c.params["beta"] for c in expand_cases(st)]
[0.1, 0.2, 0.3]
"""

from __future__ import annotations

from .cases import (
    Case,
    build_case_scenario,
    case_id,
    draw_params,
    expand_cases,
    iter_cases,
)
from .memory import case_estimates, check_resources, largest_cases
from .page import write_index, write_summary_figure
from .parameters import (
    GENERATOR_PARAMETERS,
    PARAMETERS,
    SCENARIO_PARAMETERS,
    STUDY_ENGINES,
    scale_delay,
)
from .runner import StudyInterrupted, StudyResult, case_tasks, resolve_engine, run_study
from .spec import RandomSpec, Study, load_study, loads_study
from .store import consolidate, load_part, table_columns, write_part
from .summary import headline_lines, summarize
from .task import METRICS, CaseTask, run_case

__all__ = [
    "PARAMETERS",
    "SCENARIO_PARAMETERS",
    "GENERATOR_PARAMETERS",
    "STUDY_ENGINES",
    "METRICS",
    "Study",
    "RandomSpec",
    "Case",
    "CaseTask",
    "StudyResult",
    "StudyInterrupted",
    "load_study",
    "loads_study",
    "iter_cases",
    "expand_cases",
    "draw_params",
    "case_id",
    "resolve_engine",
    "largest_cases",
    "case_estimates",
    "check_resources",
    "write_part",
    "load_part",
    "table_columns",
    "write_summary_figure",
    "write_index",
    "scale_delay",
    "build_case_scenario",
    "run_case",
    "case_tasks",
    "run_study",
    "consolidate",
    "summarize",
    "headline_lines",
]
