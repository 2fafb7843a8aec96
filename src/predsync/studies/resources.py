"""What the largest case of a study needs, decided before any case is dispatched.

A case's memory is dominated by the trajectories it records: ``K + 1`` rows of the
exosystem state ``v`` (``q``), the observers ``xi`` (``N q``), the agent states ``x``
(``sum n_i``, twice with the Luenberger observers of output feedback), the inputs ``u``
(``sum m_i``), the outputs ``y`` and ``e`` (``2 N p``) and, for the exact method, the
predictions sent on agent-to-agent edges (``E q``). :func:`case_memory` counts them, in
``float64``, for the largest combination of the varied parameters, and doubles the
count for the engine's working arrays and the metrics' temporaries. Measured (peak growth
of a fresh process running one case, exact method, batched engine): the paper example at
``K = 100,000`` grows by 64 MiB, estimated 73 MiB; a generated layered network of 3,000
agents (``q = 4``, mean in-degree 3) at ``K = 1000`` grows by 808 MiB, estimated 1.1 GiB.

:func:`check_resources` refuses, with one line, a study whose largest case does not fit
in the memory of one worker.

Examples
--------
>>> from predsync.studies import loads_study
>>> st = loads_study('[base.generator]\\nN = 100000\\n[study]\\nsteps = 1000000\\n')
>>> check_resources(st, 8 * 2**30)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
predsync.errors.StudyError: the largest case (N = 100000 agents, ...) needs about 19.0 TiB; ...
"""

from __future__ import annotations

from dataclasses import dataclass

from predsync.errors import StudyError

from .spec import Study

__all__ = ["CaseSize", "largest_case", "case_memory", "check_resources", "format_bytes"]


@dataclass(frozen=True)
class CaseSize:
    """The sizes that a case's memory grows with (the largest over a study's cases)."""

    N: int
    n: int
    m: int
    p: int
    q: int
    edges: int
    steps: int
    output_feedback: bool


def _max(study: Study, name: str, default: float) -> float:
    vals = study.values_of(name)
    return max(v for v, _ in vals) if vals else default


def largest_case(study: Study) -> CaseSize:
    """The sizes of the largest combination of a study's varied parameters."""
    output = "output" in study.controllers
    if study.base_scenario is not None:
        sc = study.base_scenario
        steps = int(_max(study, "steps", study.steps if study.steps is not None else sc.steps))
        return CaseSize(
            N=sc.N,
            n=max(ag.n for ag in sc.agents),
            m=max(ag.m for ag in sc.agents),
            p=sc.p,
            q=sc.q,
            edges=len(sc.edges),
            steps=steps,
            output_feedback=output,
        )
    gen = study.generator or {}
    N = int(_max(study, "N", gen.get("N", 8)))
    p = int(_max(study, "p", gen.get("p", 1)))
    n = max(int(_max(study, "n_max", gen.get("n_range", [1, 4])[1])), p)
    topologies = [v for v, _ in study.values_of("topology")] or [gen.get("topology", "layered")]
    degree = _max(study, "mean_in_degree", gen.get("mean_in_degree", 2.0))
    # layered: one edge from the layer above plus Poisson(mean - 1) more per agent, in all
    # Poisson(N (mean - 1)), which exceeds its mean by 5 sd with probability < 1e-6; dense
    # has the same mean; chain has N edges
    mean_edges = N * degree
    edges = int(mean_edges + 5 * mean_edges**0.5) if set(topologies) - {"chain"} else N
    default_steps = study.steps if study.steps is not None else gen.get("steps", 200)
    return CaseSize(
        N=N,
        n=n,
        m=p,
        p=p,
        q=int(_max(study, "q", gen.get("q", 2))),
        edges=edges,
        steps=int(_max(study, "steps", default_steps)),
        output_feedback=output,
    )


def case_memory(size: CaseSize) -> int:
    """Estimated peak bytes of one case (twice its recorded ``float64`` trajectories)."""
    per_step = (
        size.q
        + size.N * size.q
        + size.N * size.n * (2 if size.output_feedback else 1)
        + size.N * size.m
        + 2 * size.N * size.p
        + size.edges * size.q
    )
    return 2 * 8 * (size.steps + 1) * per_step


def format_bytes(b: float) -> str:
    """``"1.6 GiB"``.

    Examples
    --------
    >>> format_bytes(1.6 * 2**30), format_bytes(512)
    ('1.6 GiB', '512 B')
    """
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= scale:
            return f"{b / scale:.1f} {unit}"
    return f"{int(b)} B"


def check_resources(study: Study, memory_limit: float | None, where: str = "") -> int:
    """Refuse a study whose largest case needs more than ``memory_limit`` bytes.

    Parameters
    ----------
    study : Study
    memory_limit : float or None
        The memory of one worker (``None``: no limit known, nothing refused).
    where : str
        What the limit is, for the message (``"a worker of the local cluster has ..."``).

    Returns
    -------
    int
        The estimate in bytes.

    Raises
    ------
    StudyError
        One line: the sizes, the estimate, the limit and the way out.
    """
    size = largest_case(study)
    need = case_memory(size)
    if memory_limit is not None and need > memory_limit:
        has = where or f"a worker has {format_bytes(memory_limit)}"
        raise StudyError(
            (f"{study.path}: " if study.path is not None else "")
            + f"the largest case (N = {size.N} agents, K = {size.steps} steps, "
            f"{size.edges} edges, n <= {size.n}) needs about {format_bytes(need)}; {has}: "
            "use fewer steps or agents, or workers with more memory (--scheduler)"
        )
    return need
