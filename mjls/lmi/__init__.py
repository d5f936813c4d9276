r"""LMI analysis and synthesis: Propositions 1, 2 and 3 of the source paper, verified.

All three results rest on the stochastic Lyapunov function :math:`V(x, i) = x^T P_i x`
of a Markov jump linear system in closed loop, :math:`A_{cl,i} = A_i + B_i K_i C_i`,
:math:`W_i = B_i K_i D_i` (plus any process noise :math:`G_i`).  Continuous time (a
generator) as in the paper, and discrete time (a transition matrix) with the same result
objects, dispatched by ``sys.dt``.

* ``mjls.lmi.analysis``: Proposition 1 (paper eqs. 8 and 16), :func:`ubs_analysis` and
  :class:`UBSCertificate`;
* ``mjls.lmi.synthesis``: Propositions 2 and 3 (eqs. 24 and problem 39),
  :func:`ssc_synthesis`, :func:`pgc_synthesis` and :class:`SynthesisResult`;
* ``mjls.lmi.sweeps``: Remark 6, :func:`pgc_sweep` and :class:`PGCSweep`.

Shared pieces: the coupled Lyapunov expression in both time domains and the validation of
loops and vertex generators (``_common``), the semidefinite programs of Propositions 2 and
3 and the check of their solutions (``_synthesis_lmi``), the text summaries of the results
(``_report``).  Solver choice, the status policy and the floating-point tolerances live in
``mjls._sdp``, shared with :mod:`mjls.intermittent`.  cvxpy is imported when one of these
functions is called, not by ``import mjls``.
"""

from __future__ import annotations

from .._sdp import EIG_RTOL, FEAS_RTOL
from .._sdp import EQ_RTOL as STRUCT_RTOL
from ._common import ANALYSIS_MARGIN, PGC_MARGIN, SSC_MARGIN
from .analysis import UBSCertificate, ubs_analysis
from .sweeps import PGCSweep, pgc_sweep
from .synthesis import SynthesisResult, pgc_synthesis, ssc_synthesis

__all__ = [
    "ANALYSIS_MARGIN",
    "EIG_RTOL",
    "FEAS_RTOL",
    "PGC_MARGIN",
    "SSC_MARGIN",
    "STRUCT_RTOL",
    "PGCSweep",
    "SynthesisResult",
    "UBSCertificate",
    "pgc_sweep",
    "pgc_synthesis",
    "ssc_synthesis",
    "ubs_analysis",
]
