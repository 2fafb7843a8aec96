"""The paper's reproduction and the site: ``predsync reproduce paper`` (docs/reproduce.md).

``reproduce`` runs the paper's numerical example (Section 6.1, Figs. 2-3) and writes its
figures and tables; ``site`` writes ``index.html``, which leads with the answer and links
every other page (the SIR study, the platoon, the studies, a live run).
"""
