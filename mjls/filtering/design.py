"""H-infinity and H2 filter design: solve the LMIs, recover the filter, certify its error loop."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._sdp import judge, norm2, require_cvxpy, resolve_solver, run
from .._validation import check_positive
from ..exceptions import InfeasibleError, SolverError
from ..h2 import h2_norm
from ..hinf import hinf_norm
from ..model import MarkovJumpSystem
from ..moments import ms_stability
from . import _lmi
from ._problem import Problem, error_loop, problem
from .result import FilterDesign

__all__ = ["FILTER_BACKOFF", "FILTER_RTOL", "LEVEL_FLOOR", "h2_filter", "hinf_filter"]

#: Default ``rtol``: the certified norm of the error loop may exceed the LMI level by this
#: fraction (the H-infinity certificate's own bracket tolerance is the same).
FILTER_RTOL = 1e-3

#: Smallest level, relative to ``max_i |L_i| |E_i| + |F_i|``, at which a filter is centred:
#: a signal that can be estimated exactly has LMI optimum 0, and an interior-point solver
#: resolves gamma^2 to about 1e-8 of the scale squared, so levels below 1e-3 of the scale
#: are not distinguished from it (the certified norm of such a filter is still exact).
LEVEL_FLOOR = 1e-3

#: Default ``backoff``: the filter is taken at a centred, strictly feasible point of the LMIs
#: at the optimal level times ``sqrt(1 + backoff)``; the backoff is multiplied by 10 (up to
#: 0.1) while the certification fails.  Near the optimum the filter gains often grow without
#: bound (the infimum is not attained), and the backoff keeps them moderate.
FILTER_BACKOFF = 1e-3



def _solve(cp, prob: Problem, h2: bool, solver: str, options: dict | None, what: str):
    """Minimise the level, then centre at ``level (1 + eta)``; yield each centred candidate."""
    v = _lmi.variables(cp, prob, h2)
    t = None if h2 else cp.Variable(name="gamma_squared")
    pi = MarkovJumpSystem(0.0, 0.0, 0.0, prob.chain.generator,
                          dt=prob.sys.dt).stationary_distribution()
    cost = _lmi.h2_cost(v, pi) if h2 else t
    first = cp.Problem(cp.Minimize(cost), _lmi.constraints(cp, prob, v, t, 0.0, h2))
    status, elapsed = run(first, solver, options, what, cp)
    judge(status, what, solver)
    optimum = max(float(cost.value), 0.0)
    bound = cp.Parameter(nonneg=True, name="level_squared")
    s = cp.Variable(name="margin")
    cons = _lmi.constraints(cp, prob, v, None if h2 else bound, s, h2)
    if h2:
        cons.append(cost <= bound)
    centre = cp.Problem(cp.Maximize(s), [*cons, s <= 1])
    return v, bound, centre, s, optimum, status, elapsed


def _design(sys, estimate, detector, estimate_feedthrough, measurement_feedthrough, order,
            rtol, backoff, solver, solver_options, h2: bool) -> FilterDesign:
    rtol = check_positive(rtol, "rtol")
    backoff = check_positive(backoff, "backoff")
    prob = problem(sys, estimate, detector, estimate_feedthrough, measurement_feedthrough,
                   order)
    name = "h2_filter" if h2 else "hinf_filter"
    if h2 and prob.sys.isctime():
        _check_no_white_feedthrough(prob)
    cp = require_cvxpy(name)
    solver = resolve_solver(cp, solver)
    what = f"{'H2' if h2 else 'H-infinity'} filter LMIs"
    v, bound, centre, s, optimum, status, elapsed = _solve(cp, prob, h2, solver,
                                                           solver_options, what)
    # a signal that can be estimated without error has optimum 0, which no strictly
    # feasible point attains: the level is kept above LEVEL_FLOOR times the problem's scale
    scale = max(norm2(L) * norm2(E) + norm2(F) for L, E, F in zip(prob.L, prob.E, prob.F,
                                                                  strict=True))
    floor = (LEVEL_FLOOR * scale) ** 2
    eta, reason = backoff, ""
    while eta <= 0.1 * (1 + 1e-9):
        bound.value = max(optimum, floor) * (1 + eta)
        centre_status, more = run(centre, solver, solver_options, what, cp)
        elapsed += more
        if centre_status == "optimal" and s.value is not None and s.value > 0:
            filt = _lmi.recover(v)
            loop, feedthrough = error_loop(prob, filt)
            level = math.sqrt(bound.value)
            norm, cert, abscissa, reason = _certify(loop, feedthrough, h2, level, rtol,
                                                    solver, solver_options)
            if not reason:
                return FilterDesign(
                    criterion="H2" if h2 else "Hinf", filter=filt, norm=norm, level=level,
                    optimum=math.sqrt(optimum), error_loop=loop, feedthrough=feedthrough,
                    certificate=cert, abscissa=abscissa, verified=True, rtol=rtol,
                    backoff=eta, detector=None if prob.observed else prob.detector,
                    chain=prob.chain, solver=solver, status=status, solve_time=elapsed,
                    plant=prob.sys, estimate=prob.estimate)
        else:
            reason = f"no strictly feasible point (status {centre_status!r})"
        eta *= 10
    raise SolverError(f"{what}: the filter at the LMI level failed certification up to "
                      f"a backoff of 0.1: {reason}", solver=solver, status=status)


def _certify(loop, feedthrough, h2, level, rtol, solver, solver_options):
    """(norm, certificate, abscissa, '') when the loop meets ``level``, else a reason."""
    verdict = ms_stability(loop)
    if not verdict.stable:
        return math.inf, None, verdict.abscissa, (
            f"error loop not mean-square stable (abscissa {verdict.abscissa:.3g})")
    if h2:
        cert = None
        norm = math.hypot(h2_norm(loop), _white_feedthrough(loop, feedthrough))
    else:
        try:
            cert = hinf_norm(loop, feedthrough=feedthrough, rtol=rtol, solver=solver,
                             solver_options=solver_options)
        except (InfeasibleError, SolverError) as exc:  # a high-gain filter: back off
            return math.inf, None, verdict.abscissa, f"certificate failed ({exc.status})"
        norm = cert.norm
        if not cert.verified:
            return norm, cert, verdict.abscissa, "H-infinity certificate not verified"
    if norm > level * (1 + rtol):
        return norm, cert, verdict.abscissa, (
            f"certified norm {norm:.6g} above the level {level:.6g}")
    return norm, cert, verdict.abscissa, ""


def _white_feedthrough(loop: MarkovJumpSystem, feedthrough: np.ndarray) -> float:
    """Root of ``sum_a pi_a |D_a|_F^2``: the feedthrough's share of a discrete-time H2 norm."""
    if loop.isctime():
        return 0.0
    pi = loop.stationary_distribution()
    return math.sqrt(float(np.einsum("a,aij,aij->", pi, feedthrough, feedthrough)))


def _check_no_white_feedthrough(prob: Problem) -> None:
    """Continuous-time H2 needs ``F_i = D_f,l D_i`` on every joint state (else the norm is inf)."""
    for l in range(prob.noutputs):
        rows = np.flatnonzero(prob.chain.outputs == l)
        D = np.concatenate(list(prob.D[rows]), axis=1)
        F = np.concatenate(list(prob.F[rows]), axis=1)
        Df = np.linalg.lstsq(D.T, F.T, rcond=None)[0].T
        if np.linalg.norm(Df @ D - F) > 1e-9 * max(1.0, np.linalg.norm(F)):
            raise ValueError(
                "estimate_feedthrough: in continuous time the H2 norm is finite only if "
                "z - z_hat has no white-noise feedthrough, F_i = D_f D_i for some D_f on the "
                f"modes seen as output {l}; here no D_f does it")


def hinf_filter(sys: MarkovJumpSystem, estimate: Any, *, detector: Any = None,
                estimate_feedthrough: Any = None, measurement_feedthrough: Any = None,
                order: int | None = None, rtol: float = FILTER_RTOL,
                backoff: float = FILTER_BACKOFF, solver: str | None = None,
                solver_options: dict | None = None) -> FilterDesign:
    r"""Full-order H-infinity filter indexed by what it sees of the mode, with certified gain.

    Minimises over the filters ``dx_f = A_f,l x_f + B_f,l y``,
    ``z_hat = C_f,l x_f + D_f,l y`` (``l`` the detector output) the level of the LMIs of
    :mod:`mjls.filtering` for the mean-square L2 gain from ``w`` to ``z - z_hat``, then
    certifies the recovered filter: :func:`mjls.hinf_norm` of the error loop on the joint
    chain must be at most the level times ``1 + rtol``.  With the mode observed (or one
    mode) the LMIs contain every full-order filter whose error loop has a Lyapunov
    function of the block form used; with a detector they share the filter variables
    across joint states with the same output, which is sufficient only.

%(shared)s
    Examples
    --------
    One mode: a noisy measurement of a first-order lag.  At frequency 0 any filter leaves
    an error gain of at least ``min_f (1 - f)^2 + f^2 = 1/2``, so the optimum is
    ``1/sqrt(2)``:

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], disturbance=[[1.0, 0.0]])
    >>> design = mjls.hinf_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])
    >>> print(f"{design.norm:.3f} {design.norm <= design.level * (1 + design.rtol)}")
    0.707 True
    """
    return _design(sys, estimate, detector, estimate_feedthrough, measurement_feedthrough,
                   order, rtol, backoff, solver, solver_options, h2=False)


def h2_filter(sys: MarkovJumpSystem, estimate: Any, *, detector: Any = None,
              estimate_feedthrough: Any = None, measurement_feedthrough: Any = None,
              order: int | None = None, rtol: float = FILTER_RTOL,
              backoff: float = FILTER_BACKOFF, solver: str | None = None,
              solver_options: dict | None = None) -> FilterDesign:
    r"""Full-order H2 filter indexed by what it sees of the mode, with its exact H2 norm.

    ``w`` is white noise (unit intensity; discrete time: unit covariance per step) and
    the criterion the stationary mean square of ``z - z_hat`` with the joint chain
    stationary; the norm of the recovered filter is evaluated exactly
    (:func:`mjls.h2_norm` of the error loop, plus the feedthrough term
    :math:`\sum_a \pi_a \|F_i - D_{f,l} D_i\|_F^2` in discrete time).  Continuous time
    requires ``F_i = D_f,l D_i`` (no white noise passes straight to the error); there, with
    the mode observed, the optimum is the stationary Markov-jump Kalman filter of the
    filtering coupled Riccati equations (:func:`mjls.markov_kalman_filter`), the best
    filter indexed by the current mode (the Kalman filter told the whole mode path does
    better, with time-varying gains).

%(shared)s
    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], disturbance=[[1.0, 0.0]])
    >>> design = mjls.h2_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])
    >>> print(f"{design.norm:.4f}")  # Kalman filter error: sqrt(sqrt(2) - 1)
    0.6436
    """
    return _design(sys, estimate, detector, estimate_feedthrough, measurement_feedthrough,
                   order, rtol, backoff, solver, solver_options, h2=True)


# the arguments, results and errors the two filter designs share
_SHARED = """    Parameters
    ----------
    sys : MarkovJumpSystem
        The plant, continuous or discrete time, mean-square stable (the error loop
        contains its state).  ``w`` enters its state through ``sys.disturbance`` (E_i)
        and the measurement is ``y = C_i x + D_i w`` with ``C_i`` = ``sys.C``.
    estimate : array_like
        ``L_i`` (r, n), one for all modes or a sequence of N: the signal
        ``z = L_i x + F_i w`` to estimate.
    detector : Detector, optional
        What the filter sees of the mode.  None (default): the mode itself, one filter
        per mode; :meth:`Detector.mode_independent`: one filter for every mode; any other
        detector (same number of modes and time domain as ``sys``): one filter per output.
    estimate_feedthrough : array_like, optional
        ``F_i`` (r, q) (default zero).
    measurement_feedthrough : array_like, optional
        ``D_i`` (p, q) (default zero: a noise-free measurement).
    order : int, optional
        Filter order; only None or ``sys.nstates`` (full order) is supported.
    rtol : float
        The certified norm may exceed :attr:`FilterDesign.level` by this fraction
        (default ``FILTER_RTOL`` = 1e-3).
    backoff : float
        First relative step above the LMI optimum (default ``FILTER_BACKOFF`` = 1e-3).
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    solver_options : dict, optional
        Keyword arguments for ``cvxpy.Problem.solve``.

    Returns
    -------
    FilterDesign
        The filter stacks, the certified ``norm``, the LMI ``level`` and the
        ``error_loop`` that certified it.

    Raises
    ------
    ValueError
        On bad arguments, a plant that is not mean-square stable, a detector of another
        size or time domain, or ``order`` other than full.
    mjls.InfeasibleError
        If the solver proves the LMIs infeasible (the conditions are sufficient when the
        filter does not see the mode: that does not prove that no filter exists).
    mjls.SolverError
        If the solver fails numerically, or the recovered filter fails the certification.
    ImportError
        If cvxpy is not installed.
"""

hinf_filter.__doc__ = hinf_filter.__doc__ % {"shared": _SHARED}
h2_filter.__doc__ = h2_filter.__doc__ % {"shared": _SHARED}
