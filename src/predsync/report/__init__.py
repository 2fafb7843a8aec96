"""The report layer: the figures' style and the HTML pages every application writes.

:mod:`predsync.report.figures` (the figures' style and the paper's figures, from
:class:`predsync.simulation.results.SimulationResult` objects) and
:mod:`predsync.report.html` (every page rendered from the jinja2 templates in
``templates/``, with the site's navigation). The applications above it (the paper, the
platoon, SIR, the studies, a live run) write their pages through it.
"""

__all__ = ["figures", "html"]
