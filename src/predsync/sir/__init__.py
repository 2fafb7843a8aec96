"""The SIR epidemic application of Section 6.2: model, EDMD/Koopman, compensation study.

* :mod:`predsync.sir.model` -- parameters and the nonlinear closed loop, eqs. (36)-(39).
* :mod:`predsync.sir.edmd` -- dictionaries, snapshot matrices, SVD-truncated EDMD fit and
  the Koopman matrices ``A_r, C_r, A_u, B_u, C_u``.
* :mod:`predsync.sir.study` -- delay compensation, the Delta table, the Koopman errors and
  :func:`~predsync.sir.study.reproduce_sir` (the computation and the files).
* :mod:`predsync.sir.figures` -- Figs. 7-8 from those numbers.
* :mod:`predsync.sir.page` -- ``sir.html`` through the shared report templates.
"""

from predsync.sir.model import SIRParams, SIRTrajectory, simulate

__all__ = ["SIRParams", "SIRTrajectory", "simulate"]
