"""``lqr`` and its result: the two phases, or value iteration in discrete time."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _report
from .._linalg import sym
from .._validation import as_vector, check_distribution, check_int, check_positive
from ..design.result import DesignResult
from ..exceptions import InfeasibleError
from ..model import MarkovJumpSystem, check_system
from ..moments import StabilityResult, ms_stability
from ._newton import newton_verified
from ._problem import Problem, check_discount, check_weights, frozen, mT
from ._startup import startup

#: Default relative residual of the coupled Riccati equations at which `lqr` stops.
RICCATI_TOL = 1e-12

#: Default cap on the number of start-up sweeps and, separately, of Newton steps.
RICCATI_MAXITER = 100

#: Discrete time: ``"auto"`` tries value iteration first (up to VALUE_ITERATION_STEPS,
#: then Newton-Kleinman from the start-up sweeps), ``"newton"`` always runs the latter.
#: Value iteration was 1.0-1.6x faster than Newton-Kleinman with inexact matrix-free steps
#: at n = 10-30, N = 2-4 (``benchmarks/bench_riccati.py --compare``, min of 7 runs); both
#: results are verified the same way.
DISCRETE_METHOD = "auto"
VALUE_ITERATION_STEPS = 300


@dataclass(frozen=True, kw_only=True, repr=False, eq=False)
class LQRResult(DesignResult):
    """Mode-dependent optimal state feedback and the coupled Riccati solution.

    A :class:`mjls.DesignResult` (``criterion`` ``'LQR'``, ``feedback`` ``'state'``,
    ``certificate`` the Riccati solution ``P``, no ``solver``) with the Riccati numbers.

    Attributes
    ----------
    gains : tuple of ndarray
        ``K_i``, shape (m, n) each, for ``u = K_i x`` (mjls's sign; ``control.lqr`` returns
        the negative, for ``u = -K x``).
    P : tuple of ndarray
        ``P_i``, shape (n, n) each, symmetric positive semidefinite: the optimal cost from
        state ``x`` in mode ``i`` is ``x^T P_i x``.
    residual : float
        Relative residual of the coupled Riccati equations at ``P``: the Frobenius norm of
        the stacked residual divided by the sum of the Frobenius norms of the equations'
        terms (a backward-error measure, independent of the scaling of the weights).
    iterations : int
        Newton-Kleinman steps (coupled Lyapunov solves).
    startup_iterations : int
        Decoupled Riccati sweeps before the first stabilising gain.
    stability : StabilityResult
        Exact mean-square stability test of the loop ``A_i + B_i K_i`` (discrete time with
        ``discount < 1``: of the loop ``sqrt(discount) (A_i + B_i K_i)``, whose stability is
        what makes the discounted cost finite; the undiscounted loop need not be stable).
    discount : float
        The discount factor (1 in continuous time).
    system : MarkovJumpSystem
        The system the gains were computed for.
    method : str
        ``'riccati'``: the family of the method, as in every :class:`mjls.DesignResult`.
    iteration : str
        Which Riccati iteration solved it: ``'newton'`` (start-up sweeps then
        Newton-Kleinman) or, in discrete time, ``'value iteration'`` (the coupled Riccati
        map iterated from 0; then ``startup_iterations`` counts its steps and
        ``iterations`` is 0).
    closed_loop : MarkovJumpSystem
        The state-feedback loop ``A_i + B_i K_i`` of :attr:`system` (:meth:`close`).
    abscissa : float
        ``stability.abscissa``.

    Examples
    --------
    >>> import mjls
    >>> res = mjls.lqr(mjls.MarkovJumpSystem(0.5, 1.0, 1.0, [[0.9, 0.1], [0.2, 0.8]],
    ...                                      dt=True), 1.0, 1.0)
    >>> len(res.gains), res.gains[0].shape, res.stability.stable
    (2, (1, 1), True)
    >>> res.residual < 1e-12
    True

    Printed, it gives sizes and the convergence record, not the arrays:

    >>> print(repr(res).splitlines()[0])
    LQRResult: 2 modes, gains of shape (1, 1), discount 1
    """

    P: tuple[np.ndarray, ...]
    residual: float
    iterations: int
    startup_iterations: int
    stability: StabilityResult
    discount: float
    system: MarkovJumpSystem = field(repr=False)
    method: str = "riccati"
    iteration: str = "newton"

    def _title(self) -> str:
        return (f"LQRResult: {len(self.gains)} modes, gains of shape {self.gains[0].shape}, "
                f"discount {self.discount:.4g}")

    def _rows(self) -> list[_report.Row]:
        verdict = "mean-square stable" if self.stability.stable else "NOT mean-square stable"
        return [("residual", f"{self.residual:.2e}", f"by {self.iteration}"),
                ("startup_iterations", str(self.startup_iterations), "start-up steps"),
                ("iterations", str(self.iterations), "Newton steps"),
                ("abscissa", _report.num(self.abscissa), f"loop {verdict}")]

    def close(self, sys: MarkovJumpSystem | None = None) -> MarkovJumpSystem:
        """The state-feedback loop ``A_i + B_i K_i`` as a :class:`MarkovJumpSystem`.

        :meth:`MarkovJumpSystem.feedback` closes ``u = K_i y``; it gives this loop directly
        only when every ``C_i`` is the identity.  This method closes ``u = K_i x`` for any
        system with the same sizes: the result keeps the process noise ``G_i`` and the
        disturbance gain ``E_i`` of ``sys`` (measurement noise plays no part), its inputs
        are the disturbance inputs and its outputs the full state.

        Parameters
        ----------
        sys : MarkovJumpSystem, optional
            The system to close the loop on (default: the one the gains were computed for,
            whose loop is :attr:`closed_loop`).

        Returns
        -------
        MarkovJumpSystem

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.diag([0, 1]),
        ...                             [[-4, 4], [0.5, -0.5]])
        >>> res = mjls.lqr(sys, np.eye(2), 1.0)
        >>> other = sys.with_generator([[-1, 1], [1, -1]])
        >>> cl = res.close(other)
        >>> np.allclose(cl.A[1], sys.A[1] + sys.B[1] @ res.gains[1]), float(cl.generator[0, 1])
        (True, 1.0)
        """
        if sys is None:
            return self.closed_loop
        check_system(sys, "sys")
        N, n, m = len(self.gains), *self.gains[0].shape[::-1]
        if (sys.nmodes, sys.nstates, sys.ninputs) != (N, n, m):
            raise ValueError(
                f"sys must have {N} modes, {n} states and {m} inputs like the system the "
                f"gains were computed for, got {sys.nmodes}, {sys.nstates} and {sys.ninputs}"
            )
        return close_state_feedback(sys, self.gains)

    def cost(self, initial_state: Any, initial_mode: Any = None) -> float:
        """Optimal cost ``E[x0^T P_{r0} x0]`` of the noise-free problem.

        Parameters
        ----------
        initial_state : array_like, shape (n,)
        initial_mode : int or array_like, optional
            Initial mode or a distribution over the modes (default: the stationary
            distribution).

        Returns
        -------
        float

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[0.0]])
        >>> res = mjls.lqr(sys, 1.0, 1.0)
        >>> print(f"{res.cost([1.0], 0):.6f}")   # P solves 2P - P^2 + 1 = 0
        2.414214
        """
        N, n = len(self.P), self.P[0].shape[0]
        x0 = as_vector(initial_state, "initial_state", n)
        mu = (self.system.stationary_distribution() if initial_mode is None
              else check_distribution(initial_mode, N, "initial_mode"))
        return float(sum(w * x0 @ Pi @ x0 for w, Pi in zip(mu, self.P, strict=True)))


def close_state_feedback(sys: MarkovJumpSystem, gains) -> MarkovJumpSystem:
    """``u = K_i x`` on ``sys``, keeping its noise and disturbance; outputs the state."""
    n = sys.nstates
    state_output = MarkovJumpSystem(
        sys.stacked.A, sys.stacked.B, np.eye(n), sys.generator,
        process_noise=sys.stacked.process_noise,
        disturbance=sys.stacked.disturbance, dt=sys.dt, mode_names=sys.mode_names,
        states=sys.state_labels, inputs=sys.input_labels, outputs=sys.state_labels,
        disturbances=sys.disturbance_labels, name=sys.name,
    )
    return state_output.feedback(gains)


def lqr(
    sys: MarkovJumpSystem,
    Q: Any,
    R: Any,
    N: Any = None,
    *,
    discount: float = 1.0,
    tol: float = RICCATI_TOL,
    maxiter: int = RICCATI_MAXITER,
    sample_period: float | None = None,
) -> LQRResult:
    r"""Mode-dependent optimal LQ state feedback ``u = K_i x``.

    Solves the coupled algebraic Riccati equations of the module docstring (continuous or
    discrete time according to ``sys.dt``) by decoupled Riccati sweeps followed by
    Newton-Kleinman iterations, and verifies the closed loop with the exact mean-square
    stability test.  Only ``A_i``, ``B_i``, the mode chain and ``dt`` of ``sys`` are used;
    the controller is assumed to see the state and the mode exactly.

    Parameters
    ----------
    sys : MarkovJumpSystem
        The open-loop system.
    Q : array_like
        State weight, (n, n) symmetric, shared or one per mode.
    R : array_like
        Input weight, (m, m) symmetric positive definite, shared or one per mode.
    N : array_like, optional
        Cross weight (n, m) in ``2 x^T N u``, shared or per mode (default 0), as in
        ``control.lqr``.  ``[[Q_i, N_i], [N_i^T, R_i]]`` must be positive semidefinite.
    discount : float
        Discount factor ``0 < discount <= 1`` of a discrete-time cost
        ``sum_k discount^k (...)``.  Must be 1 in continuous time (for a discount rate
        ``rho`` there, pass the system with ``A_i - rho/2 I``).
    tol : float
        Relative residual of the coupled Riccati equations at which to stop (default
        ``RICCATI_TOL`` = 1e-12; see :attr:`LQRResult.residual`).
    maxiter : int
        Maximum number of start-up sweeps, and separately of Newton steps (default 100).
    sample_period : float, optional
        Continuous time only: also verify the gains on the loop that runs when they are
        applied every ``sample_period`` seconds through a zero-order hold
        (:func:`mjls.check_sampled`, the exact mean-square test of the sampled loop), and
        raise if it is unstable.  Default None: no sampled-loop check.

    Returns
    -------
    LQRResult
        ``.gains`` (u = K_i x), ``.P``, ``.residual``, ``.iterations``,
        ``.startup_iterations``, ``.stability`` and ``.closed_loop``.  If every ``C_i`` of
        ``sys`` is the identity, ``sys.feedback(result.gains)`` is the same loop.

    Raises
    ------
    ValueError
        If a weight has the wrong shape, is not symmetric, ``R_i`` is not positive definite,
        the joint weight is not positive semidefinite, or ``discount``, ``tol`` or
        ``maxiter`` is out of range.
    InfeasibleError
        If the gains are mean-square unstable at ``sample_period``, or if the system is
        not mean-square stabilisable by mode-dependent state feedback
        (a mode's decoupled Riccati equation has no stabilising solution, or the sweeps
        grow without reaching a stabilising gain within ``maxiter``), or if the Newton
        iteration does not reach ``tol``, or the final loop fails the exact stability test.
        An infeasible control problem is a property of the data, not a malformed argument,
        hence this error rather than ``ValueError``.

    Notes
    -----
    Sign convention: mjls closes loops with ``u = +K_i x``; ``control.lqr`` and
    ``control.dlqr`` return ``K`` for ``u = -K x``.  With one mode, ``mjls.lqr(...).gains[0]``
    equals ``-control.lqr(...)[0]``.

    With process noise ``G_i`` the same gains minimise the long-run average cost, which is
    ``sum_i pi_i tr(G_i^T P_i G_i)`` in continuous time and
    ``sum_i pi_i tr(G_i^T E_i(P) G_i)`` in discrete time (``discount = 1``): the squared
    :func:`mjls.h2_norm` of ``result.closed_loop`` with output
    ``L_i [I; K_i]``, ``L_i^T L_i = [[Q_i, N_i], [N_i^T, R_i]]``.

    Examples
    --------
    The ACC error model with ideal perception (state and mode known):

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.eye(2),
    ...                             [[-4, 4], [0.5, -0.5]])
    >>> res = mjls.lqr(sys, np.eye(2), 1.0)
    >>> res.gains[0].round(4)
    array([[-1.    , -1.7321]])
    >>> res.residual < 1e-12, res.stability.stable
    (True, True)

    Both modes share A and B here, so the gains equal the single-mode LQR gain; the
    closed loop is then ``sys.feedback(res.gains)`` because ``C_i = I``.
    """
    # the design layer (and its sampled-loop check) builds on this solver
    from ..design.pipeline import check_period, verify_sampled

    check_system(sys, "sys")
    period = check_period(sys, sample_period)
    if sys.ninputs == 0:
        raise ValueError("sys must have at least one input (m >= 1), got m = 0")
    tol = check_positive(tol, "tol")
    maxiter = check_int(maxiter, "maxiter")
    beta = check_discount(discount, sys)
    prob = Problem(sys, *check_weights(sys, Q, R, N), beta)
    found = _value_iteration(prob, tol) if prob.discrete and DISCRETE_METHOD == "auto" else None
    verdict = None if found is None else ms_stability(prob.loop(found[1]))
    if verdict is not None and verdict.stable:
        P, K, sweeps, residual = found
        newton, method = 0, "value iteration"
    else:
        K, sweeps, Y = startup(prob, int(maxiter))
        P, K, newton, residual, verdict = newton_verified(prob, K, Y, tol, int(maxiter))
        method = "newton"
    if not verdict.stable:
        raise InfeasibleError(
            "the coupled Riccati solution does not give a mean-square stabilising loop "
            f"(log spectral radius / abscissa {verdict.abscissa:.3g})",
            margin=-verdict.abscissa,
        )
    gains = frozen(K)
    return verify_sampled(LQRResult(
        gains=gains, closed_loop=close_state_feedback(sys, gains), criterion="LQR",
        feedback="state", abscissa=verdict.abscissa, certificate=frozen(P), P=frozen(P),
        residual=residual, iterations=newton, startup_iterations=sweeps, stability=verdict,
        discount=beta, system=sys, iteration=method,
    ), sys, period)


def _value_iteration(prob: Problem, tol: float):
    """Discrete time: iterate the coupled Riccati map from P = 0 until the residual <= tol.

    ``P <- W(K(P)) + Acl^T E(P) Acl`` with ``K(P)`` the optimal gains for P: the value
    iteration of dynamic programming, monotone from P = 0.  Returns (P, K, steps, residual)
    or None if ``VALUE_ITERATION_STEPS`` do not reach ``tol`` (then Newton-Kleinman runs);
    the caller verifies that the gains are mean-square stabilising.
    """
    P = np.zeros((prob.N, prob.n, prob.n))
    with np.errstate(all="ignore"):
        for step in range(1, VALUE_ITERATION_STEPS + 1):
            K, residual = prob.gains_and_residual(P)
            if not np.isfinite(residual):
                return None
            if residual <= tol and step > 1:
                return P, K, step - 1, residual
            Acl = prob.loop_matrices(K)
            P = sym(prob.stage_weight(K) + mT(Acl) @ prob.coupling(P) @ Acl)
    return None
