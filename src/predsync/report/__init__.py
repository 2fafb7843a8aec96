"""Figures, tables and the HTML page of the paper reproduction.

:mod:`predsync.report.figures` draws the figures from
:class:`predsync.results.SimulationResult` objects; :mod:`predsync.report.paper`
runs the paper's numerical example and writes ``DIR/index.html``
(``predsync reproduce paper --out DIR``).
"""

__all__ = ["figures", "paper"]
