"""Figures, tables and the HTML pages of the reproductions.

:mod:`predsync.report.figures` draws the figures from
:class:`predsync.results.SimulationResult` objects; :mod:`predsync.report.paper`
runs the paper's numerical example and writes ``DIR/index.html``
(``predsync reproduce paper --out DIR``); :mod:`predsync.report.html` renders every page
(index, SIR, studies) from the jinja2 templates in ``templates/``.
"""

__all__ = ["figures", "html", "paper"]
