r"""H2 and H-infinity static output feedback indexed by the detector output.

The loop :math:`u = K_\ell y` closed through a detector is an ordinary MJLS on the joint
chain :math:`a = (i, \ell)` (:meth:`Detector.joint`) with :math:`A_{cl,a} = A_i + B_i
K_\ell C_i`, so the output-feedback LMIs of :mod:`mjls.norm_synthesis` apply to it
with one change: the gain variables are shared by every joint state with the same output
:math:`\ell`.  With :math:`Y_a = P_a^{-1}` per joint state, an orthonormal basis
:math:`V_\ell` of the sum of the ranges of the :math:`C_i` met with output :math:`\ell`,
and free :math:`Z_\ell`, :math:`G_\ell` shared by the output,

.. math::

    C_i Y_a = V_\ell Z_\ell V_\ell^T C_i, \qquad U_a = G_\ell V_\ell^T C_i
    \quad\Longrightarrow\quad U_a = K_\ell C_i Y_a, \qquad
    K_\ell = G_\ell Z_\ell^{-1} V_\ell^T,

the structural constraint :math:`C_i Y_a = \hat Y_\ell C_i` of
:mod:`mjls.detector.synthesis` with :math:`\hat Y_\ell = V_\ell Z_\ell V_\ell^T`.  The
bounded real lemma or the H2 Gramian LMI of every joint state, written in
:math:`(Y_a, U_a)` on the joint generator (continuous time) or transition matrix (discrete
time), is then linear.  An output met by a single joint state (a perfect detector) takes
the equivalent elimination of :func:`mjls.design.congruence.output_structure` instead of
:math:`Z_\ell`; the formulation is that of :mod:`mjls.design.congruence` on the joint
chain, run by the design pipeline.
The sharing makes the condition **sufficient, not necessary**.  With a perfect detector
it is exactly the problem of :func:`mjls.hinf_synthesis` / :func:`mjls.h2_synthesis` with
``feedback="output"``; with one output (:meth:`Detector.mode_independent`) it designs one
gain for every mode.

Every design is verified independently of the solver: the loop is closed by
:func:`detector_feedback`, tested by the exact mean-square test and its norm computed by
:func:`mjls.hinf_norm` (certified upper value) or :func:`mjls.h2_norm`; the gains are
returned only if that norm is at most the promised level times ``1 + rtol``.
"""

from __future__ import annotations

from functools import partial
from typing import Any

from .._validation import check_positive
from ..design.criteria import BoundedReal, Gramian
from ..design.forward import DETECTOR_DILATION, FORM_DOC
from ..design.pipeline import SAMPLE_PERIOD_DOC, check_period, verify_sampled
from ..design.problem import DesignProblem, GainSharing
from ..model import MarkovJumpSystem
from ..norm_synthesis import (
    HINF_SYNTH_BACKOFF,
    HINF_SYNTH_MARGIN,
    NORM_MARGIN,
    NORM_RTOL,
    NormSynthesis,
    norm_design,
)
from .detectors import Detector
from .loop import check_pair, detector_feedback


def _design(sys: Any, detector: Any, criterion, input: Any, output: Any,
            control_weight: Any, solver: str | None, solver_options: dict | None,
            caller: str, default_input: str, sample_period: Any,
            form: Any) -> NormSynthesis:
    sys, detector = check_pair(sys, detector)
    period = check_period(sys, sample_period)
    sharing = GainSharing.by_output(sys, detector, partial(detector_feedback, sys, detector))
    problem = DesignProblem.of(sys, criterion, sharing, "output", input, output,
                               control_weight, default_input)
    result = norm_design(problem, solver, solver_options, caller,
                         outputs=tuple(detector.output_names), form=form,
                         dilation=DETECTOR_DILATION)
    return verify_sampled(result, sys, period, detector)


_DOCS = {"head": """
    sys : MarkovJumpSystem
        The open loop, continuous or discrete time by ``sys.dt``.
    detector : Detector
        A detector with ``sys.nmodes`` modes, in the time domain of ``sys``.
    input : {'disturbance', 'process_noise', 'input'} or array_like, optional
        Where the disturbance (H-infinity, default ``'disturbance'``: the system's
        :math:`E_i`) or the white noise (H2, default ``'process_noise'``: the system's
        :math:`G_i`) enters: a stack of ``sys`` by name, or matrices (n, l), one for all
        modes or a sequence of N (per mode, not per joint state), as in
        :func:`mjls.hinf_synthesis`.
    output : {None, 'state'} or array_like, optional
        :math:`C_{z,i}` (r, n), the state part of the performance output: default (None)
        the system's measurement matrices :math:`C_i`, ``'state'`` the identity (the
        default of :func:`mjls.hinf_synthesis`), or matrices, one or N.
    control_weight : array_like, optional
        :math:`D_{u,i}` (k, m), the control part of the performance output; default the
        identity.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).""", "rtol": """
    rtol : float
        Accepted relative excess of the achieved norm over the promised level (default
        ``NORM_RTOL`` = 1e-5).""", "tail": """
    solver_options : dict, optional
        Keyword arguments for ``cvxpy.Problem.solve``.
    """ + SAMPLE_PERIOD_DOC + "\n    " + FORM_DOC + """
        Here K is the number of joint states (modes times detector outputs).  The forward
        H2 form is the dilated one with
        :math:`\\epsilon` = ``DETECTOR_DILATION`` = 3, its structure weighted by the
        stationary distribution of the joint chain; the forward H-infinity form shares
        the Lyapunov variables like the gains in continuous time (user guide, LMI
        forms).""", "returns": """
    NormSynthesis
        ``.gains`` one (m, p) gain per detector output (``u = K_l y``); ``.level`` the
        promised norm, ``.norm`` the achieved one by analysis of ``.closed_loop``, the
        performance loop on the joint chain (mode names ``"<mode>|<output>"``);
        ``.P`` one matrix per joint state; ``.optimal`` False (sufficient condition);
        ``.outputs`` the detector's output names.""", "raises": """
    mjls.InfeasibleError
        If the solver proves the LMIs infeasible (which does not prove that no such gains
        exist), or (``sample_period``) the sampled loop is not mean-square stable.
    mjls.SolverError
        If the solve fails numerically, or the recovered gains fail the analysis (not
        mean-square stabilising on the joint chain, or achieved norm above the promised
        level).
    ValueError
        On bad arguments, or if ``sys`` and ``detector`` disagree.
    ImportError
        If cvxpy is not installed."""}


def detector_hinf_synthesis(
    sys: MarkovJumpSystem, detector: Detector, *, input: Any = None, output: Any = None,
    control_weight: Any = None, solver: str | None = None,
    margin: float = HINF_SYNTH_MARGIN, rtol: float = NORM_RTOL,
    backoff: float = HINF_SYNTH_BACKOFF, solver_options: dict | None = None,
    sample_period: float | None = None, form: str | None = None,
) -> NormSynthesis:
    r"""Static output feedback indexed by the detector output that bounds the H-infinity norm.

    Minimises :math:`\gamma^2` under the bounded real lemma LMI of every joint state
    :math:`(i, \ell)` (module docstring of :mod:`mjls.norm_synthesis`, on the joint
    generator) with the gain variables shared by the output :math:`\ell` (module
    docstring), then takes the gains at the level :math:`(1 + \text{backoff})\gamma^*` as
    :func:`mjls.hinf_synthesis` does.  A sufficient condition only: a better detector-
    based gain may exist.  Verified by :func:`mjls.hinf_norm` of the joint loop.

    Parameters
    ----------%(head)s
    margin : float
        Strictness margin of the LMIs (default ``HINF_SYNTH_MARGIN`` = 1e-8).%(rtol)s
    backoff : float
        Relative step of the level above the optimum (default 1e-3).%(tail)s

    Returns
    -------%(returns)s

    Raises
    ------%(raises)s

    Examples
    --------
    One gain for two modes when the flag carries no information:

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[[-0.5]], [[-2.0]]], 1.0, 1.0, [[-1, 1], [1, -1]],
    ...                             disturbance=1.0)
    >>> res = mjls.detector_hinf_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), bool(res.norm <= res.level * (1 + res.rtol))
    (1, True)
    """
    criterion = BoundedReal(check_positive(margin, "margin"), check_positive(rtol, "rtol"),
                            check_positive(backoff, "backoff"))
    return _design(sys, detector, criterion, input, output, control_weight, solver,
                   solver_options, "detector_hinf_synthesis", "disturbance", sample_period,
                   form)


def detector_h2_synthesis(
    sys: MarkovJumpSystem, detector: Detector, *, input: Any = None, output: Any = None,
    control_weight: Any = None, solver: str | None = None, margin: float = NORM_MARGIN,
    rtol: float = NORM_RTOL, solver_options: dict | None = None,
    sample_period: float | None = None, form: str | None = None,
) -> NormSynthesis:
    r"""Static output feedback indexed by the detector output that bounds the H2 norm.

    Minimises the squared H2 bound :math:`\sum_a \pi_a \operatorname{tr}(W_i^T Y_a^{-1}
    W_i)` (continuous time; :math:`\pi` the stationary distribution of the joint chain,
    discrete time as in :func:`mjls.h2_synthesis`) under the Gramian LMI of every joint
    state with the gain variables shared by the output (module docstring).  A sufficient
    condition only.  Verified by the exact :func:`mjls.h2_norm` of the joint loop driven
    by the fixed noise input (measurement noise entering through the gains is not part of
    the criterion, as in :func:`mjls.h2_synthesis`).

    Parameters
    ----------%(head)s
    margin : float
        Strictness margin of the LMIs (default ``NORM_MARGIN`` = 1e-10).%(rtol)s%(tail)s

    Returns
    -------%(returns)s

    Raises
    ------%(raises)s

    Examples
    --------
    A flag that is wrong 10 %% of the time, two gains:

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[[1.0]], [[-1.0]]], 1.0, 1.0, [[-1, 1], [1, -1]],
    ...                             process_noise=1.0)
    >>> res = mjls.detector_h2_synthesis(sys, mjls.Detector.symmetric(2, 0.1))
    >>> len(res.gains), bool(res.abscissa < 0), bool(res.norm <= res.level * (1 + res.rtol))
    (2, True, True)
    """
    criterion = Gramian(check_positive(margin, "margin"), check_positive(rtol, "rtol"))
    return _design(sys, detector, criterion, input, output, control_weight, solver,
                   solver_options, "detector_h2_synthesis", "process_noise", sample_period,
                   form)


detector_hinf_synthesis.__doc__ = detector_hinf_synthesis.__doc__ % _DOCS
detector_h2_synthesis.__doc__ = detector_h2_synthesis.__doc__ % _DOCS
