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
the equivalent elimination of :mod:`mjls.norm_synthesis` instead of :math:`Z_\ell`.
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

from typing import Any

import numpy as np

from .._linalg import readonly, sym
from .._sdp import require_cvxpy, resolve_solver
from .._validation import as_mode_stack, check_positive
from ..exceptions import InfeasibleError
from ..hinf import _input_stack, _output_stack
from ..model import MarkovJumpSystem
from ..norm_synthesis import (
    HINF_SYNTH_BACKOFF,
    HINF_SYNTH_MARGIN,
    NORM_MARGIN,
    NORM_RTOL,
    NormSynthesis,
    _Data,
    _output_structure,
    _solve_lmis,
    _verify,
)
from .detectors import Detector, JointChain
from .loop import _check_pair, detector_feedback

#: Relative rank threshold of the output bases :math:`V_\ell`.
RANK_RTOL = 1e-12


def _joint_data(sys: MarkovJumpSystem, chain: JointChain, input: Any, output: Any,
                control_weight: Any, default_input: str) -> _Data:
    """The problem data of the joint chain: the mode's matrices at every joint state."""
    i = chain.modes
    W = _input_stack(sys, input, default_input)[i]
    Cz = _output_stack(sys, output)[i]
    Du = (None if control_weight is None else
          np.asarray(as_mode_stack(control_weight, "control_weight", sys.nmodes,
                                   (None, sys.ninputs)), dtype=float)[i])
    arrays = sys.stacked
    joint = MarkovJumpSystem(arrays.A[i], arrays.B[i], arrays.C[i], chain.generator,
                             dt=sys.dt)
    return _Data(joint, "output", W, Cz, Du, default_input)


def _shared_variables(cp, d: _Data, chain: JointChain, M: int):
    """Y_a per joint state, U_a = G_l V_l^T C_i with the structural constraint; gains.

    An output met by one joint state only takes the elimination of
    :mod:`mjls.norm_synthesis` (the same problem, better conditioned).
    """
    n, m, p = d.n, d.m, d.Cfb.shape[1]
    Y = [cp.Variable((n, n), symmetric=True, name=f"Y{a}") for a in range(d.N)]
    cons = [Ya >> 0 for Ya in Y]
    U: list = [None] * d.N
    recover = []
    for k in range(M):
        members = np.flatnonzero(chain.outputs == k)
        if len(members) == 0:  # an output that never occurs: its gain is never applied
            recover.append(lambda: np.zeros((m, p)))
            continue
        if len(members) == 1:
            more, U[members[0]], gain = _output_structure(cp, d.Cfb[members[0]],
                                                          Y[members[0]], m, f"G{k}")
            cons += more
            recover.append(gain)
            continue
        ranges = np.concatenate([d.Cfb[a] for a in members], axis=1)
        Uc, sv, _ = np.linalg.svd(ranges)
        r = int(np.sum(sv > RANK_RTOL * max(sv.max(initial=0.0), 1e-300)))
        if r == 0:  # every C_i of the output is zero: no measurement, no gain
            for a in members:
                U[a] = np.zeros((m, n))
            recover.append(lambda: np.zeros((m, p)))
            continue
        V = Uc[:, :r]
        Z, G = cp.Variable((r, r), name=f"Z{k}"), cp.Variable((m, r), name=f"G{k}")
        for a in members:
            cons.append(d.Cfb[a] @ Y[a] == V @ Z @ (V.T @ d.Cfb[a]))
            U[a] = G @ (V.T @ d.Cfb[a])
        recover.append(lambda Z=Z, G=G, V=V: np.linalg.solve(Z.value.T, G.value.T).T @ V.T)

    def gains() -> np.ndarray:
        return np.stack([gain() for gain in recover])
    return Y, U, cons, gains


def _performance_loop(sys: MarkovJumpSystem, detector: Detector, d: _Data, K: np.ndarray,
                      hinf: bool) -> MarkovJumpSystem:
    """:func:`detector_feedback` of the gains, with the criterion's input and output."""
    cl = detector_feedback(sys, detector, K)
    KC = np.stack(cl.gains) @ d.Cfb
    Ccl = np.concatenate([d.Cz, d.Du @ KC], axis=1)
    E = d.W if hinf else np.zeros((d.N, d.n, 0))
    return MarkovJumpSystem(cl.stacked.A, E, Ccl, cl.generator,
                            process_noise=None if hinf else d.W, dt=sys.dt,
                            mode_names=cl.mode_names, states=sys.state_labels)


def _design(sys: Any, detector: Any, hinf: bool, input: Any, output: Any,
            control_weight: Any, solver: str | None, margin: float, rtol: float,
            backoff: float, solver_options: dict | None, caller: str) -> NormSynthesis:
    cp = require_cvxpy(caller)
    sys, detector = _check_pair(sys, detector)
    if sys.ninputs == 0:
        raise ValueError("sys must have at least one control input (B has no columns)")
    solver = resolve_solver(cp, solver)
    chain = detector.joint(sys.generator)
    d = _joint_data(sys, chain, input, output, control_weight,
                    "disturbance" if hinf else "process_noise")
    Y, U, cons, gains = _shared_variables(cp, d, chain, detector.noutputs)
    what = f"detector-based {'H-infinity' if hinf else 'H2'} synthesis"
    status, elapsed, optimum, level = _solve_lmis(cp, d, Y, U, cons, hinf, solver, margin,
                                                  backoff, solver_options, what)
    try:
        K = gains()
    except (np.linalg.LinAlgError, TypeError, AttributeError):
        raise InfeasibleError(f"{what}: singular variables, no gains", status=status) from None
    cl = _performance_loop(sys, detector, d, K, hinf)
    abscissa, analysis, achieved = _verify(cl, hinf, level, rtol, solver, solver_options, what,
                                           status)
    Yv = sym(np.stack([Ya.value for Ya in Y]))
    return NormSynthesis(
        criterion="Hinf" if hinf else "H2", feedback="output",
        gains=[readonly(Kl) for Kl in K], level=level, optimum=optimum, norm=achieved,
        analysis=analysis, P=[readonly(np.linalg.inv(Ya)) for Ya in Yv],
        abscissa=abscissa, closed_loop=cl, exact=False, margin=margin, rtol=rtol,
        status=status, solver=solver, solve_time=elapsed,
        outputs=tuple(detector.output_names))


_PARAMETERS = """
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
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    rtol : float
        Accepted relative excess of the achieved norm over the promised level (default
        ``NORM_RTOL`` = 1e-5).
    solver_options : dict, optional
        Keyword arguments for ``cvxpy.Problem.solve``."""

_RETURNS = """
    NormSynthesis
        ``.gains`` one (m, p) gain per detector output (``u = K_l y``); ``.level`` the
        promised norm, ``.norm`` the achieved one by analysis of ``.closed_loop``, the
        performance loop on the joint chain (mode names ``"<mode>|<output>"``);
        ``.P`` one matrix per joint state; ``.exact`` False (sufficient condition);
        ``.outputs`` the detector's output names."""

_RAISES = """
    mjls.InfeasibleError
        If the LMIs are infeasible (which does not prove that no such gains exist), the
        solver's status is not optimal, or the recovered gains fail the analysis (not
        mean-square stabilising on the joint chain, or achieved norm above the promised
        level).
    ValueError
        On bad arguments, or if ``sys`` and ``detector`` disagree.
    ImportError
        If cvxpy is not installed."""


def detector_hinf_synthesis(
    sys: MarkovJumpSystem, detector: Detector, *, input: Any = None, output: Any = None,
    control_weight: Any = None, solver: str | None = None,
    margin: float = HINF_SYNTH_MARGIN, rtol: float = NORM_RTOL,
    backoff: float = HINF_SYNTH_BACKOFF, solver_options: dict | None = None,
) -> NormSynthesis:
    r"""Static output feedback indexed by the detector output that bounds the H-infinity norm.

    Minimises :math:`\gamma^2` under the bounded real lemma LMI of every joint state
    :math:`(i, \ell)` (module docstring of :mod:`mjls.norm_synthesis`, on the joint
    generator) with the gain variables shared by the output :math:`\ell` (module
    docstring), then takes the gains at the level :math:`(1 + \text{backoff})\gamma^*` as
    :func:`mjls.hinf_synthesis` does.  A sufficient condition only: a better detector-
    based gain may exist.  Verified by :func:`mjls.hinf_norm` of the joint loop.

    Parameters
    ----------%s
    margin : float
        Strictness margin of the LMIs (default ``HINF_SYNTH_MARGIN`` = 1e-8).
    backoff : float
        Relative step of the level above the optimum (default 1e-3).

    Returns
    -------%s

    Raises
    ------%s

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
    return _design(sys, detector, True, input, output, control_weight, solver,
                   check_positive(margin, "margin"), check_positive(rtol, "rtol"),
                   check_positive(backoff, "backoff"), solver_options,
                   "detector_hinf_synthesis")


def detector_h2_synthesis(
    sys: MarkovJumpSystem, detector: Detector, *, input: Any = None, output: Any = None,
    control_weight: Any = None, solver: str | None = None, margin: float = NORM_MARGIN,
    rtol: float = NORM_RTOL, solver_options: dict | None = None,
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
    ----------%s
    margin : float
        Strictness margin of the LMIs (default ``NORM_MARGIN`` = 1e-10).

    Returns
    -------%s

    Raises
    ------%s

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
    return _design(sys, detector, False, input, output, control_weight, solver,
                   check_positive(margin, "margin"), check_positive(rtol, "rtol"), 0.0,
                   solver_options, "detector_h2_synthesis")


detector_hinf_synthesis.__doc__ = detector_hinf_synthesis.__doc__ % (_PARAMETERS, _RETURNS,
                                                                     _RAISES)
detector_h2_synthesis.__doc__ = detector_h2_synthesis.__doc__ % (_PARAMETERS, _RETURNS,
                                                                 _RAISES)
