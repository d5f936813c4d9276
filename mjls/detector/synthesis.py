"""Gains indexed by the detector output: Propositions 2 and 3 on the joint chain.

The LMIs and their floating-point verification; the conditions are sufficient only (the
package docstring has the equations).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

from .. import _report
from .._sdp import require_cvxpy, resolve_solver
from .._validation import check_positive
from ..design.criteria import GuaranteedCost, Stabilising
from ..design.forward import DETECTOR_DILATION, FORM_DOC, run_form
from ..design.pipeline import SAMPLE_PERIOD_DOC, check_period, design, verify_sampled
from ..design.problem import DesignProblem, GainSharing
from ..design.result import DesignResult, frozen_gains
from ..lmi import PGC_MARGIN, SSC_MARGIN
from ..lmi.synthesis import lyapunov_figures
from ..model import MarkovJumpSystem, check_system
from .detectors import Detector, JointChain
from .loop import check_pair, detector_feedback

# The strictness margins (SSC relative to S >= I, PGC relative to 1/gamma3_bar) and the
# verification tolerances are those of mjls.lmi.


@dataclass(frozen=True, kw_only=True, repr=False, eq=False)
class DetectorSynthesisResult(DesignResult):
    r"""Verified gains, one per detector output, from the joint-chain LMIs.

    A :class:`mjls.DesignResult` (``criterion`` ``'stabilising'`` or ``'PGC'``, ``method``
    ``'lmi-congruence'``, ``outputs`` the detector's output names) with the numbers of the
    propositions on the joint chain.

    Attributes
    ----------
    gains : tuple of ndarray
        :math:`K_\ell = F_\ell Y_\ell^{-1}`, one (m, p) gain per output, ``u = K_l y``.
    S, P : tuple of ndarray
        :math:`S_a` and :math:`P_a = S_a^{-1}` per joint state.
    Y, F : tuple of ndarray
        The shared gain variables, one per output.
    gamma4 : float or None
        PGC: :math:`\max_a \|B_i F_\ell D_i\|_F` at the optimum.
    bound : float or None
        PGC: the paper's figure (eq. 41) :math:`\alpha_1 \bar\gamma_3^3\gamma_4/\bar\gamma_1`.
    proven_bound : float
        :math:`c_1 / (\rho \min_a \lambda_{\min}(P_a))` on the joint chain.
    decay_rate : float
        :math:`\rho`, the verified rate: :math:`\mathcal{Q}_a \le -\rho P_a` for every
        joint state.
    exact : float
        Exact stationary :math:`E|x|^2` of the joint loop.
    abscissa : float
        Exact mean-square abscissa of the joint loop (< 0).
    closed_loop : MarkovJumpSystem
        :func:`detector_feedback` of the gains.
    certificate : UBSCertificate
        The Proposition 1 check of the joint loop with :math:`P = S^{-1}`.
    chain : JointChain
    detector : Detector
    solver : SolverFacts

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.detector_ssc_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), res.abscissa < 0
    (1, True)
    """

    S: tuple
    P: tuple
    Y: tuple
    F: tuple
    gamma4: float | None
    bound: float | None
    proven_bound: float
    decay_rate: float
    exact: float
    chain: JointChain
    detector: Detector

    def _title(self) -> str:
        name = "PGC" if self.criterion == "PGC" else "SSC"
        return f"Detector-based {name} synthesis: verified; {self.solver.describe()}"

    def _rows(self) -> list[_report.Row]:
        rows = self._gain_rows()
        if self.gamma4 is not None:
            rows += [("gamma4", _report.num(self.gamma4), "max ||B_i F_l D_i||_F, minimised"),
                     ("bound", _report.num(self.bound), "paper eq. 41")]
        return [*rows,
                ("proven_bound", _report.num(self.proven_bound), "c1 / (rho min lambda_min P_a)"),
                ("exact", _report.num(self.exact), "stationary E|x|^2"),
                ("decay_rate", _report.num(self.decay_rate), "rho of E[V]"),
                ("abscissa", _report.num(self.abscissa), "exact mean-square test, joint chain")]


def _synthesise(sys: Any, detector: Any, gammas: tuple | None, margin: float,
                dilation: float | None, solver: str | None,
                solver_options: dict | None, caller: str,
                sample_period: float | None, form: Any = "congruence"
                ) -> DetectorSynthesisResult:
    cp = require_cvxpy(caller)
    sys, detector = check_pair(check_system(sys, "sys", time="continuous"), detector)
    period = check_period(sys, sample_period)
    margin = check_positive(margin, "margin")
    criterion = Stabilising(margin) if gammas is None else \
        GuaranteedCost.checked(*gammas, margin, discrete=False)
    if dilation is not None:
        dilation = check_positive(dilation, "dilation")
    solver = resolve_solver(cp, solver)
    sharing = GainSharing.by_output(sys, detector, partial(detector_feedback, sys, detector))
    problem = DesignProblem.of(sys, criterion, sharing)
    what = f"detector-based {'SSC' if gammas is None else 'PGC'} synthesis"
    forward_dilation = DETECTOR_DILATION if dilation is None else dilation

    def attempt(formulation):
        return _result(sys, detector, problem, formulation,
                       design(problem, formulation, cp, solver, solver_options, what), what)
    result = run_form(form, problem, attempt, dilation, forward_dilation)
    return verify_sampled(result, sys, period, detector)


def _result(sys, detector, problem, formulation, done, what: str) -> DetectorSynthesisResult:
    gammas = problem.criterion.design if isinstance(problem.criterion, GuaranteedCost) \
        else None
    S, Y, F, _ = (formulation.values() if formulation.name == "lmi-congruence"
                  else ((), (), (), None))
    certificate, rho, gamma4, bound, proven = lyapunov_figures(problem, done, F, what)
    return DetectorSynthesisResult(
        gains=frozen_gains(done.gains), closed_loop=done.closed_loop,
        criterion=problem.criterion.name, feedback="output", method=formulation.name,
        abscissa=done.check.verdicts[0].abscissa, certificate=certificate,
        solver=done.solver, outputs=tuple(detector.output_names),
        S=frozen_gains(S), P=certificate.P, Y=frozen_gains(Y), F=frozen_gains(F),
        gamma4=gamma4, bound=bound if gammas is not None else None, proven_bound=proven,
        decay_rate=rho, exact=certificate.exact, chain=detector.joint(sys.generator),
        detector=detector)


def detector_ssc_synthesis(sys: MarkovJumpSystem, detector: Detector, *,
                           solver: str | None = None, margin: float = SSC_MARGIN,
                           dilation: float | None = None,
                           solver_options: dict | None = None,
                           sample_period: float | None = None,
                           form: str | None = None) -> DetectorSynthesisResult:
    r"""Stabilising gains indexed by the detector output (Proposition 2 on the joint chain).

    The LMIs of eq. 24 for every joint state :math:`a = (i, \ell)` with the generator of
    the joint chain, :math:`S_a \ge I`, the shared :math:`F_\ell, Y_\ell` and
    :math:`C_i S_a = Y_\ell C_i` (module docstring), minimising
    :math:`\max(\lambda_{\max}(S_a), \|F_\ell\|_F)` as :func:`mjls.ssc_synthesis` does.  A
    sufficient condition; the gains are verified on the joint loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system.
    detector : Detector
        Continuous-time detector with ``sys.nmodes`` modes.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Strictness margin of the LMI blocks relative to :math:`S_a \ge I` (default 1e-3).
    dilation : float, optional
        :math:`\epsilon > 0` selects the dilated form of the LMIs (module docstring of
        :mod:`mjls.design.congruence`): the product :math:`A_i S_a` is replaced by
        :math:`A_i V_\ell` with a slack :math:`V_\ell` shared by the output, which frees
        :math:`S_a` from the structural constraint; None (default) for the plain form.
        With ``form='forward'`` the slack parameter of the dilated forward form
        (:mod:`mjls.design._forward`), default (None) ``DETECTOR_DILATION`` = 3.
    solver_options : dict, optional
        Keyword arguments of ``cvxpy.Problem.solve``.
    %s
    %s
        Here K is the number of joint states (modes times detector outputs).  With
        ``'forward'`` the result's ``S``, ``Y``, ``F`` are empty and ``P`` is the coupled
        Lyapunov solution of the recovered joint loop.

    Returns
    -------
    DetectorSynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the solver proves the LMIs infeasible.
    mjls.SolverError
        If the solve fails numerically or its answer fails verification.
    ValueError
        On bad arguments or a discrete-time system.

    Examples
    --------
    One gain for two unstable modes (no flag); with the ACC's measurement structure the
    same problem is infeasible (see the user guide):

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[[1.0]], [[2.0]]], 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.detector_ssc_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), bool(res.abscissa < 0), bool(res.gains[0][0, 0] < -2)
    (1, True, True)
    """
    return _synthesise(sys, detector, None, margin, dilation, solver, solver_options,
                       "detector_ssc_synthesis", sample_period, form)


def detector_pgc_synthesis(sys: MarkovJumpSystem, detector: Detector, gamma1: float,
                           gamma2: float, gamma3: float, *, solver: str | None = None,
                           margin: float = PGC_MARGIN, dilation: float | None = None,
                           solver_options: dict | None = None,
                           sample_period: float | None = None) -> DetectorSynthesisResult:
    r"""Performance guaranteed gains indexed by the detector output (problem 39, joint chain).

    Minimises :math:`\gamma_4` subject to :math:`\|B_i F_\ell D_i\|_F \le \gamma_4` for
    every joint state :math:`(i, \ell)`, the eq. 30 LMIs (decay rate
    :math:`\bar\gamma_1`) of the joint chain, :math:`C_i S_{(i,\ell)} = Y_\ell C_i` and
    :math:`\bar\gamma_3^{-1} I \le S_a \le \bar\gamma_2^{-1} I`, exactly as
    :func:`mjls.pgc_synthesis` does per mode; with a perfect detector the two problems
    coincide.  A sufficient condition; the gains are verified on the joint loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system with measurement noise.
    detector : Detector
        Continuous-time detector with ``sys.nmodes`` modes.
    gamma1, gamma2, gamma3 : float
        The design values :math:`\bar\gamma_1 > 0`, :math:`0 < \bar\gamma_2 \le
        \bar\gamma_3` of Proposition 3.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Margin of the LMI blocks relative to :math:`1/\bar\gamma_3` (default 1e-6).
    dilation : float, optional
        :math:`\epsilon > 0` selects the dilated form of the LMIs (module docstring of
        :mod:`mjls.design.congruence`): the product :math:`A_i S_a` is replaced by
        :math:`A_i V_\ell` with a slack :math:`V_\ell` shared by the output, which frees
        :math:`S_a` from the structural constraint; None (default) for the plain form.
    solver_options : dict, optional
        Keyword arguments of ``cvxpy.Problem.solve``.
    %s

    Returns
    -------
    DetectorSynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the solver proves problem 39 on the joint chain infeasible.
    mjls.SolverError
        If the solve fails numerically or its answer fails verification.
    ValueError
        On bad arguments (including ``gamma3 < gamma2``) or a discrete-time system.

    Examples
    --------
    A perfect flag gives back the paper's ACC gains:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> res = mjls.detector_pgc_synthesis(sys, mjls.Detector.perfect(2), 0.8, 0.1, 1.0)
    >>> [K.round(2) + 0.0 for K in res.gains]
    [array([[ 0.  , -2.52]]), array([[-2.61, -1.76]])]
    """
    return _synthesise(sys, detector, (gamma1, gamma2, gamma3), margin, dilation, solver,
                       solver_options, "detector_pgc_synthesis", sample_period)


detector_ssc_synthesis.__doc__ = detector_ssc_synthesis.__doc__ % (SAMPLE_PERIOD_DOC,
                                                                    FORM_DOC)
detector_pgc_synthesis.__doc__ = detector_pgc_synthesis.__doc__ % SAMPLE_PERIOD_DOC
