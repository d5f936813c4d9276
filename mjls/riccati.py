r"""Mode-dependent optimal LQ state feedback: the coupled algebraic Riccati equations.

When the controller sees the state *and* the mode, the optimal linear-quadratic policy of a
Markov jump linear system is a mode-dependent state feedback ``u = K_i x``.  It is the
benchmark ("ideal perception") that every perception-limited controller is measured
against.

Continuous time (``dt = 0``; Costa, Fragoso and Todorov 2013, ch. 4).  For
:math:`\dot x = A_i x + B_i u` with generator :math:`Q = (q_{ij})` minimise

.. math::

    J = E \int_0^\infty \left( x^T Q_i x + u^T R_i u + 2 x^T N_i u \right) dt,
    \qquad i = r(t).

The value is :math:`E[x_0^T P_{r_0} x_0]` where :math:`P_i \succeq 0` solve the coupled
algebraic Riccati equations

.. math::

    A_i^T P_i + P_i A_i + \textstyle\sum_j q_{ij} P_j + Q_i
    - (P_i B_i + N_i) R_i^{-1} (B_i^T P_i + N_i^T) = 0,
    \qquad K_i = -R_i^{-1} (B_i^T P_i + N_i^T).

Discrete time (``dt > 0``; Costa, Fragoso and Marques 2005, ch. 4).  For
:math:`x_{k+1} = A_i x_k + B_i u_k` with transition matrix :math:`P = (p_{ij})` and a
discount factor :math:`0 < \beta \le 1` minimise
:math:`E \sum_k \beta^k (x_k^T Q_i x_k + u_k^T R_i u_k + 2 x_k^T N_i u_k)`.  With
:math:`\mathcal{E}_i(P) = \sum_j p_{ij} P_j`:

.. math::

    P_i = Q_i + \beta A_i^T \mathcal{E}_i(P) A_i
    - (\beta A_i^T \mathcal{E}_i(P) B_i + N_i)
      (R_i + \beta B_i^T \mathcal{E}_i(P) B_i)^{-1}
      (\beta B_i^T \mathcal{E}_i(P) A_i + N_i^T),

    K_i = -(R_i + \beta B_i^T \mathcal{E}_i(P) B_i)^{-1}
          (\beta B_i^T \mathcal{E}_i(P) A_i + N_i^T).

The discounted problem is the undiscounted one for :math:`\sqrt\beta A_i, \sqrt\beta B_i`
(substitute :math:`\tilde x_k = \beta^{k/2} x_k`), which is how it is solved here.

The mode chain enters the control only through the coupling term: the controller at time
k knows :math:`r_k` but not :math:`r_{k+1}`, so the expectation :math:`\mathcal{E}_i(P)`
sits *inside* the minimisation.  Additive process noise does not change the gains
(certainty equivalence); it only adds a constant to the cost.

Method.  Two phases, both built on ``scipy.linalg`` solvers.

1. Start-up (decoupled Riccati sweeps, the "Lyapunov iterations" of Gajic and Borno 1995):
   from :math:`P = 0`, each sweep solves for every mode the algebraic Riccati equation in
   which the coupling to the other modes is frozen, with ``solve_continuous_are`` on
   :math:`A_i + \tfrac{q_{ii}}{2} I` and state weight
   :math:`Q_i + \sum_{j \ne i} q_{ij} P_j` (continuous time) or ``solve_discrete_are`` on
   :math:`\sqrt{p_{ii}} A_i, \sqrt{p_{ii}} B_i` with the other modes folded into the weights
   (discrete time).  In continuous time, from the second sweep on, a mode's equation is
   solved by Kleinman steps (one ``solve_continuous_lyapunov`` each) from its solution in
   the previous sweep, whose gain stabilises :math:`A_i + \tfrac{q_{ii}}{2} I + B_i K_i`
   whatever the coupling term.  The sweeps increase monotonically and are bounded by the
   cost of any stabilising gain, so they converge when the system is mean-square
   stabilisable and grow without bound when it is not.  They stop at the first sweep whose
   gains the exact test of ``mjls._lyapunov`` certifies mean-square stabilising (a
   certificate whose rounding is bounded; an inconclusive test counts as "not yet").
   Small or discrete-time problems use ``decide_below`` (a-priori bounds, the splitting
   test, the shifted moment equation with right-hand side -I).  Matrix-free
   continuous-time problems use the a-priori bounds and the splitting test while these
   decide, then loose GMRES solves of the gains' cost equation: a positive definite
   solution on which the loop's adjoint moment operator is negative definite certifies
   stability (Collatz-Wielandt bounds) and is the first Newton iterate; an indefinite
   solution with a residual below the stage weight shows instability.  If the state weight
   is singular (the Schur complement :math:`Q_i - N_i R_i^{-1} N_i^T` is not positive
   definite in some mode) the sweeps use :math:`Q_i + s I`, with ``s`` the largest norm of
   the :math:`Q_i` (at least 1), so that they reach a stabilising gain whenever one
   exists; the true weights are used from phase 2 on.
2. Newton-Kleinman (policy iteration; Kleinman 1968 for one mode): evaluate the cost of the
   current gains by the coupled Lyapunov equations of the closed loop, update the gains
   from it, repeat.  From a stabilising start the iterates stay stabilising, decrease
   monotonically and converge quadratically to the stabilising solution.  The coupled
   Lyapunov equations are solved by a Kronecker solve for small problems and, beyond
   ``mjls._lyapunov.DENSE_LIMIT`` unknowns, matrix-free by GMRES (continuous time
   preconditioned with one Lyapunov solve per mode), so that memory stays
   :math:`O(N n^2)`.  The matrix-free steps are inexact (Dembo, Eisenstat and Steihaug
   1982; Feitzinger, Hylla and Sachs 2009 for Kleinman's iteration): each asks GMRES for a
   relative residual of ``NEWTON_FORCING`` times the current Riccati residual and starts
   from the previous cost matrices, which keeps the fast convergence at a fraction of the
   cost; should that iteration fail, it is repeated with exact solves from zero.

The iteration stops when the relative residual of the coupled Riccati equations (the
Frobenius norm of the stacked residual divided by the sum of the norms of the terms of
the equations) is at most ``tol``.  A system that is not mean-square stabilisable raises
:class:`mjls.InfeasibleError`, as does a solve that does not reach ``tol``: no gains are
returned that have not been verified.

The module holds the whole solver (validation of the weights, both phases with their
stability tests and fallbacks, the value iteration and their verification) and is
therefore about 950 lines.

References
----------
O. L. V. Costa, M. D. Fragoso and M. G. Todorov, *Continuous-Time Markov Jump Linear
Systems*, Springer, 2013.  O. L. V. Costa, M. D. Fragoso and R. P. Marques, *Discrete-Time
Markov Jump Linear Systems*, Springer, 2005.  Z. Gajic and I. Borno, "Lyapunov iterations
for optimal control of jump linear systems at steady state", IEEE Trans. Automatic Control
40(11), 1995.  D. L. Kleinman, "On an iterative technique for Riccati equation
computations", IEEE Trans. Automatic Control 13(1), 1968.  R. S. Dembo, S. C. Eisenstat and
T. Steihaug, "Inexact Newton methods", SIAM J. Numerical Analysis 19(2), 1982.
F. Feitzinger, T. Hylla and E. W. Sachs, "Inexact Kleinman-Newton method for Riccati
equations", SIAM J. Matrix Analysis and Applications 31(2), 2009.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse.linalg

from ._linalg import readonly, sym
from ._lyapunov import (
    DENSE_LIMIT,
    a_priori_bracket,
    balanced,
    collatz_wielandt,
    decide_below,
    gmres_shifted,
    operator_matrix,
    single_thread,
    splitting_sign,
)
from ._validation import as_mode_stack, as_vector, check_distribution, check_positive
from .exceptions import InfeasibleError
from .model import MarkovJumpSystem, check_system
from .moments import StabilityResult, ms_stability

__all__ = ["LQRResult", "lqr"]

#: Default relative residual of the coupled Riccati equations at which `lqr` stops.
RICCATI_TOL = 1e-12

#: Default cap on the number of start-up sweeps and, separately, of Newton steps.
RICCATI_MAXITER = 100

#: Relative residual asked of GMRES in the matrix-free coupled Lyapunov solves.
LYAPUNOV_RTOL = 1e-12

#: Relative residual of the coupled Lyapunov equation accepted when GMRES stops early.
LYAPUNOV_ACCEPT = 1e-9

#: GMRES restarts (of 60 iterations) allowed in a Newton step's coupled Lyapunov solve.
NEWTON_RESTARTS = 200

#: Inexact Newton (matrix-free problems): a step's GMRES solve is asked for the relative
#: residual NEWTON_FORCING times the current Riccati residual (at most NEWTON_FORCING, at
#: least LYAPUNOV_RTOL) and starts from the previous cost matrices; the iteration still
#: stops only at a Riccati residual <= tol, and if it fails it is repeated with exact
#: solves.  0 solves every step from zero to LYAPUNOV_RTOL.  At n = 30, N = 4 the whole
#: solve was 2.2x faster with 0.1 than with 0 (``benchmarks/bench_riccati.py --compare``,
#: min of 7 runs on 2 shared cores), 0.03 and 0.3 slightly slower than 0.1.
NEWTON_FORCING = 0.1

#: Start-up stability test of matrix-free continuous-time problems: ``"cost"`` certifies
#: from loose solves of the gains' cost equation (reused as the first Newton iterate),
#: ``"exact"`` runs ``mjls._lyapunov.decide_below`` after every sweep (see _StartupTest).
#: ``"cost"`` made the whole solve 1.4x faster at n = 30, N = 4 (same benchmark).
STARTUP_TEST = "cost"

#: GMRES tolerances of the ``"cost"`` test, tried in turn, with at most STARTUP_RESTARTS
#: restarts of 60 iterations each.
STARTUP_RTOLS = (1e-2, 1e-4)
STARTUP_RESTARTS = 2

#: Continuous time: from the second sweep on, ``"kleinman"`` solves a mode's decoupled
#: Riccati equation by Kleinman steps from its previous solution, ``"care"`` by
#: ``scipy.linalg.solve_continuous_are`` every time (always in the first sweep and when
#: Kleinman's iteration does not converge within KLEINMAN_STEPS to KLEINMAN_RTOL).
#: ``"kleinman"`` made the whole solve 1.15x faster at n = 30, N = 4 (same benchmark).
SWEEP_METHOD = "kleinman"
KLEINMAN_STEPS = 30
KLEINMAN_RTOL = 1e-13

#: Discrete time: ``"auto"`` tries value iteration first (up to VALUE_ITERATION_STEPS,
#: then Newton-Kleinman from the start-up sweeps), ``"newton"`` always runs the latter.
#: Value iteration was 1.0-1.6x faster than Newton-Kleinman with inexact matrix-free steps
#: at n = 10-30, N = 2-4 (``benchmarks/bench_riccati.py --compare``, min of 7 runs); both
#: results are verified the same way.
DISCRETE_METHOD = "auto"
VALUE_ITERATION_STEPS = 300

#: Relative tolerance of the symmetry and semidefiniteness checks on the weights.
WEIGHT_RTOL = 1e-10

_EPS = np.finfo(float).eps


@dataclass(frozen=True, eq=False)
class LQRResult:
    """Mode-dependent optimal state feedback and the coupled Riccati solution.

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
        ``'newton'`` (start-up sweeps then Newton-Kleinman) or, in discrete time,
        ``'value iteration'`` (the coupled Riccati map iterated from 0; then
        ``startup_iterations`` counts its steps and ``iterations`` is 0).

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

    gains: tuple[np.ndarray, ...]
    P: tuple[np.ndarray, ...]
    residual: float
    iterations: int
    startup_iterations: int
    stability: StabilityResult
    discount: float
    system: MarkovJumpSystem = field(repr=False)
    method: str = "newton"

    def __repr__(self) -> str:
        verdict = "mean-square stable" if self.stability.stable else "NOT mean-square stable"
        return (f"LQRResult: {len(self.gains)} modes, gains of shape {self.gains[0].shape}, "
                f"discount {self.discount:.4g}\n"
                f"  residual {self.residual:.2e} by {self.method}: "
                f"{self.startup_iterations} start-up steps, {self.iterations} Newton steps\n"
                f"  loop {verdict}: abscissa {self.stability.abscissa:.4g}")

    def _repr_html_(self) -> str:
        return f"<pre>{html.escape(repr(self))}</pre>"

    def closed_loop(self, sys: MarkovJumpSystem | None = None) -> MarkovJumpSystem:
        """The state-feedback loop ``A_i + B_i K_i`` as a :class:`MarkovJumpSystem`.

        :meth:`MarkovJumpSystem.feedback` closes ``u = K_i y``; it gives this loop directly
        only when every ``C_i`` is the identity.  This method closes ``u = K_i x`` for any
        system with the same sizes: the result keeps the process noise ``G_i`` and the
        disturbance gain ``E_i`` of ``sys`` (measurement noise plays no part), its inputs
        are the disturbance inputs and its outputs the full state.

        Parameters
        ----------
        sys : MarkovJumpSystem, optional
            The system to close the loop on (default: the one the gains were computed for).

        Returns
        -------
        MarkovJumpSystem

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.diag([0, 1]),
        ...                             [[-4, 4], [0.5, -0.5]])
        >>> res = mjls.lqr(sys, np.eye(2), 1.0)
        >>> cl = res.closed_loop()
        >>> np.allclose(cl.A[1], sys.A[1] + sys.B[1] @ res.gains[1])
        True
        """
        sys = self.system if sys is None else sys
        check_system(sys, "sys")
        N, n, m = len(self.gains), *self.gains[0].shape[::-1]
        if (sys.nmodes, sys.nstates, sys.ninputs) != (N, n, m):
            raise ValueError(
                f"sys must have {N} modes, {n} states and {m} inputs like the system the "
                f"gains were computed for, got {sys.nmodes}, {sys.nstates} and {sys.ninputs}"
            )
        state_output = MarkovJumpSystem(
            sys.stacked.A, sys.stacked.B, np.eye(n), sys.generator,
            process_noise=sys.stacked.process_noise,
            disturbance=sys.stacked.disturbance, dt=sys.dt, mode_names=sys.mode_names,
            states=sys.state_labels, inputs=sys.input_labels, outputs=sys.state_labels,
            disturbances=sys.disturbance_labels, name=sys.name,
        )
        return state_output.feedback(self.gains)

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


def lqr(
    sys: MarkovJumpSystem,
    Q: Any,
    R: Any,
    N: Any = None,
    *,
    discount: float = 1.0,
    tol: float = RICCATI_TOL,
    maxiter: int = RICCATI_MAXITER,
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

    Returns
    -------
    LQRResult
        ``.gains`` (u = K_i x), ``.P``, ``.residual``, ``.iterations``,
        ``.startup_iterations``, ``.stability`` and ``.closed_loop()``.  If every ``C_i`` of
        ``sys`` is the identity, ``sys.feedback(result.gains)`` is the same loop.

    Raises
    ------
    ValueError
        If a weight has the wrong shape, is not symmetric, ``R_i`` is not positive definite,
        the joint weight is not positive semidefinite, or ``discount``, ``tol`` or
        ``maxiter`` is out of range.
    InfeasibleError
        If the system is not mean-square stabilisable by mode-dependent state feedback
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
    :func:`mjls.h2_norm` of ``result.closed_loop()`` with output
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
    check_system(sys, "sys")
    if sys.ninputs == 0:
        raise ValueError("sys must have at least one input (m >= 1), got m = 0")
    tol = check_positive(tol, "tol")
    if isinstance(maxiter, (bool, np.bool_)) or not isinstance(maxiter, (int, np.integer)) \
            or maxiter < 1:
        raise ValueError(f"maxiter must be a positive integer, got {maxiter!r}")
    beta = _check_discount(discount, sys)
    prob = _Problem(sys, *_check_weights(sys, Q, R, N), beta)
    found = _value_iteration(prob, tol) if prob.discrete and DISCRETE_METHOD == "auto" else None
    verdict = None if found is None else ms_stability(prob.loop(found[1]))
    if verdict is not None and verdict.stable:
        P, K, sweeps, residual = found
        newton, method = 0, "value iteration"
    else:
        K, sweeps, Y = _startup(prob, int(maxiter))
        P, K, newton, residual, verdict = _newton_verified(prob, K, Y, tol, int(maxiter))
        method = "newton"
    if not verdict.stable:
        raise InfeasibleError(
            "the coupled Riccati solution does not give a mean-square stabilising loop "
            f"(log spectral radius / abscissa {verdict.abscissa:.3g})",
            margin=-verdict.abscissa,
        )
    return LQRResult(
        gains=_frozen(K), P=_frozen(P), residual=residual, iterations=newton,
        startup_iterations=sweeps, stability=verdict, discount=beta, system=sys,
        method=method,
    )


def _value_iteration(prob: _Problem, tol: float):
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
            P = sym(prob.stage_weight(K) + _T(Acl) @ prob.coupling(P) @ Acl)
    return None


# -- validation --------------------------------------------------------------------------------
def _check_discount(discount: Any, sys: MarkovJumpSystem) -> float:
    beta = check_positive(discount, "discount")
    if sys.isctime() and beta != 1.0:
        raise ValueError(
            "discount must be 1 for a continuous-time system (for a discount rate rho use "
            f"A_i - rho/2 I), got {discount!r}"
        )
    if beta > 1.0:
        raise ValueError(f"discount must lie in (0, 1], got {discount!r}")
    return beta


def _check_symmetric(stack: np.ndarray, name: str) -> np.ndarray:
    for i, M in enumerate(stack):
        asym = float(np.abs(M - M.T).max())
        if asym > WEIGHT_RTOL * max(1.0, float(np.abs(M).max())):
            raise ValueError(f"{name} must be symmetric in every mode, got "
                             f"max |{name} - {name}^T| = {asym:.3g} in mode {i}")
    return sym(stack)


def _check_weights(sys: MarkovJumpSystem, Q: Any, R: Any, N: Any):
    nm, n, m = sys.nmodes, sys.nstates, sys.ninputs
    Qs = _check_symmetric(as_mode_stack(Q, "Q", nm, (n, n)), "Q")
    Rs = _check_symmetric(as_mode_stack(R, "R", nm, (m, m)), "R")
    Ns = np.zeros((nm, n, m)) if N is None else as_mode_stack(N, "N", nm, (n, m))
    for i in range(nm):
        eig_r = np.linalg.eigvalsh(Rs[i])
        if eig_r[0] <= WEIGHT_RTOL * max(1.0, eig_r[-1]):
            raise ValueError(f"R must be positive definite in every mode, got smallest "
                             f"eigenvalue {eig_r[0]:.3g} in mode {i}")
        joint = np.block([[Qs[i], Ns[i]], [Ns[i].T, Rs[i]]])
        eig = np.linalg.eigvalsh(joint)
        if eig[0] < -WEIGHT_RTOL * max(1.0, eig[-1]):
            raise ValueError(
                "the joint weight [[Q, N], [N^T, R]] must be positive semidefinite in every "
                f"mode, got smallest eigenvalue {eig[0]:.3g} in mode {i}"
            )
    return Qs, Rs, Ns


def _frozen(stack: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(readonly(stack))


# -- the problem in solver form ------------------------------------------------------------
class _Problem:
    """Stacked data; discrete-time matrices scaled by sqrt(discount) (module docstring)."""

    def __init__(self, sys: MarkovJumpSystem, Q: np.ndarray, R: np.ndarray, S: np.ndarray,
                 beta: float) -> None:
        self.sys = sys
        self.discrete = sys.isdtime()
        root = np.sqrt(beta)
        self.A = root * sys.stacked.A if self.discrete else sys.stacked.A
        self.B = root * sys.stacked.B if self.discrete else sys.stacked.B
        self.Q, self.R, self.S = Q, R, S
        self.G = sys.generator
        self.N, self.n = sys.nmodes, sys.nstates

    def coupling(self, P: np.ndarray) -> np.ndarray:
        """sum_j q_ij P_j (continuous) or E_i(P) = sum_j p_ij P_j (discrete)."""
        return np.einsum("ij,jab->iab", self.G, P)

    def gains_and_residual(self, P: np.ndarray) -> tuple[np.ndarray, float]:
        """Optimal gains for P and the relative residual of the Riccati equations at P."""
        A, B, AT, BT = self.A, self.B, _T(self.A), _T(self.B)
        coupled = self.coupling(P)
        if self.discrete:
            H = self.R + BT @ coupled @ B
            F = BT @ coupled @ A + _T(self.S)
            terms = [AT @ coupled @ A, -P]
        else:
            H = self.R
            F = BT @ P + _T(self.S)
            terms = [AT @ P + P @ A, coupled]
        K = -np.linalg.solve(H, F)
        terms += [self.Q, _T(F) @ K]
        scale = sum(np.linalg.norm(t) for t in terms)
        residual = np.linalg.norm(sum(terms))
        return K, float(residual / scale) if scale > 0 else 0.0

    def loop_matrices(self, K: np.ndarray) -> np.ndarray:
        return self.A + self.B @ K

    def loop(self, K: np.ndarray) -> MarkovJumpSystem:
        """The (scaled) state-feedback loop, for the exact stability test."""
        return MarkovJumpSystem(self.loop_matrices(K), np.zeros((self.n, 0)), np.eye(self.n),
                                self.G, dt=self.sys.dt)

    def stage_weight(self, K: np.ndarray) -> np.ndarray:
        """Q + K^T R K + S K + K^T S^T: the stage cost of u = K x."""
        SK = self.S @ K
        return self.Q + _T(K) @ self.R @ K + SK + _T(SK)

    def lyapunov(self, P: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Adjoint moment operator of the loop at P: negative definite certifies stability.

        Continuous: Acl_i^T P_i + P_i Acl_i + sum_j q_ij P_j.
        Discrete: Acl_i^T E_i(P) Acl_i - P_i.
        """
        Acl = self.loop_matrices(K)
        if self.discrete:
            return _T(Acl) @ self.coupling(P) @ Acl - P
        return _T(Acl) @ P + P @ Acl + self.coupling(P)


def _T(stack: np.ndarray) -> np.ndarray:
    return np.swapaxes(stack, -1, -2)


def _stabilises(prob: _Problem, K: np.ndarray) -> bool:
    """Exact mean-square stability test of u = K x through one coupled Lyapunov solve.

    The loop is stable if and only if the shifted equation of its moment operator with
    right-hand side -I has a positive definite solution; ``mjls._lyapunov`` decides that
    from the residual of the computed solution, so a loose solve suffices and an
    inconclusive one counts as "no" (the sweeps go on).
    """
    dense = prob.N * prob.n**2 <= DENSE_LIMIT
    return decide_below(prob.loop_matrices(K), prob.G, prob.discrete, dense,
                        1.0 if prob.discrete else 0.0) > 0


def _matrix_free(prob: _Problem) -> bool:
    """Whether the coupled Lyapunov equations are solved by GMRES (beyond DENSE_LIMIT)."""
    return prob.N * prob.n**2 > DENSE_LIMIT


class _StartupTest:
    """The start-up's stability test of each sweep's gains: True only when certified.

    Dense or discrete-time problems, or ``STARTUP_TEST = "exact"``: :func:`_stabilises` on
    every sweep.  Matrix-free continuous time (``"cost"``): the a-priori bounds and the
    splitting test of ``mjls._lyapunov`` while they decide, then
    :func:`_cost_certificate`, with :func:`_stabilises` for what neither decides.  A cost
    solve that does not converge counts as "not yet", as an inconclusive certificate of
    the exact test does; so that a stable loop whose solve is merely slow is not passed
    over for ever, the 4th, 8th, 16th, ... such sweep runs the exact test as well.  ``Y``
    holds the cost matrices of the certified gains when they were computed on the way (the
    first Newton iterate, for the true weights only), else None.
    """

    def __init__(self, prob: _Problem, shift: float) -> None:
        self.prob, self.shift = prob, shift
        self.cost = STARTUP_TEST == "cost" and not prob.discrete and _matrix_free(prob)
        self.quick = True
        self.slow = 0
        self.Y: np.ndarray | None = None

    def __call__(self, K: np.ndarray) -> bool:
        if not self.cost:
            return _stabilises(self.prob, K)
        verdict = 0
        if self.quick:
            verdict = _quick_sign(self.prob, K)
            # Once the sweeps near the boundary the splitting test stops deciding.
            self.quick = verdict != 0
        if verdict != 0:
            return verdict > 0
        verdict, Y, converged = _cost_certificate(self.prob, K, self.shift)
        self.Y = Y if self.shift == 0.0 else None
        if verdict != 0:
            return verdict > 0
        if not converged:
            self.slow += 1
            # Powers of two from 4 on: at most log2(maxiter) exact tests in all.
            if self.slow < 4 or self.slow & (self.slow - 1):
                return False
        return _stabilises(self.prob, K)


def _quick_sign(prob: _Problem, K: np.ndarray) -> int:
    """The solve-free part of the exact test (continuous time): +1, -1 or 0 undecided."""
    A = prob.loop_matrices(K)
    lo, hi = a_priori_bracket(A, prob.G, False)
    if lo >= 0.0:
        return -1
    if hi < 0.0:
        return 1
    with single_thread():
        return splitting_sign(balanced(A), prob.G, False, 0.0)


def _cost_certificate(prob: _Problem, K: np.ndarray, shift: float
                      ) -> tuple[int, np.ndarray | None, bool]:
    """Decide the stability of u = K x (continuous time) from loose solves of its cost.

    ``Y`` solves ``L*(Y) = -W + E``: ``L*`` the adjoint moment operator of the loop
    (``Acl_i^T Y_i + Y_i Acl_i + sum_j q_ij Y_j``, the same spectrum as the moment
    operator), ``W`` the stage weight plus ``shift I`` (positive definite), ``E`` the
    residual of the solve.  Positive definite ``Y`` with ``L*(Y)`` negative definite is a
    Lyapunov certificate of stability (``mjls._lyapunov.collatz_wielandt``, rounding
    included).  ``Y`` with a negative eigenvalue while every ``W_i - E_i`` is positive
    definite proves instability (for a stable loop ``-L*^{-1}`` maps positive definite
    stacks to positive definite ones; the rounding of ``E`` is not bounded here, as this
    verdict only lets the sweeps go on).  The solves are tightened through
    ``STARTUP_RTOLS`` (each from the previous one) until one of the two holds.

    Returns (+1, Y, True), (-1, None, True) or (0, None, converged): undecided, with
    ``converged`` False if GMRES did not reach a tolerance within ``STARTUP_RESTARTS``.
    """
    At, Gt = _T(prob.loop_matrices(K)), prob.G.T
    W = prob.stage_weight(K) + shift * np.eye(prob.n)
    low_w = np.linalg.eigvalsh(W)[:, 0]
    Y = None
    for rtol in STARTUP_RTOLS:
        Y, info = gmres_shifted(At, Gt, False, 0.0, -W, rtol=rtol, maxiter=STARTUP_RESTARTS,
                                x0=Y)
        Y = sym(Y)
        if not np.all(np.isfinite(Y)):
            return 0, None, False
        bounds = collatz_wielandt(At, Gt, False, Y)
        if bounds is not None and bounds[1] < 0.0:
            return 1, Y, True
        with np.errstate(over="ignore", invalid="ignore"):
            E = np.linalg.norm(prob.lyapunov(Y, K) + W, axis=(1, 2))
            low_y = np.linalg.eigvalsh(Y)[:, 0]
        margin = 64 * prob.n * _EPS * np.linalg.norm(Y, axis=(1, 2))
        if np.any(low_y < -margin) and np.all(E < 0.5 * low_w):
            return -1, None, True
        if info != 0:
            return 0, None, False
    return 0, None, True


# -- phase 1: decoupled Riccati sweeps ---------------------------------------------------------
def _startup(prob: _Problem, maxiter: int) -> tuple[np.ndarray, int, np.ndarray | None]:
    """Decoupled Riccati sweeps from P = 0 until their gains are stabilising.

    Returns the gains, the number of sweeps and the gains' cost matrices if the stability
    test computed them (see :class:`_StartupTest`), else None.
    """
    N, n = prob.N, prob.n
    schur = sym(prob.Q - prob.S @ np.linalg.solve(prob.R, _T(prob.S)))
    scale = max(1.0, max(np.linalg.norm(Qi, 2) for Qi in prob.Q))
    singular = np.linalg.eigvalsh(schur).min() <= WEIGHT_RTOL * scale
    shift = scale if singular else 0.0
    Qhat = prob.Q + shift * np.eye(n)
    diag = np.diag(prob.G)
    off = prob.G - np.diag(diag)
    P = np.zeros((N, n, n))
    test = _StartupTest(prob, shift)
    for sweep in range(1, maxiter + 1):
        for i in range(N):
            # Gauss-Seidel: modes already updated in this sweep enter with their new P_j.
            coupled = np.einsum("j,jab->ab", off[i], P)
            try:
                P[i] = _decoupled_riccati(prob, i, diag[i], coupled, Qhat[i],
                                          P[i] if sweep > 1 else None)
            except np.linalg.LinAlgError as exc:
                pair = "sqrt(p_ii) (A_i, B_i)" if prob.discrete else "(A_i + q_ii/2 I, B_i)"
                raise InfeasibleError(
                    f"the decoupled Riccati equation of mode {i} has no stabilising solution "
                    f"at sweep {sweep} ({exc}; cost matrices of norm {np.linalg.norm(P):.3g}"
                    f"): either {pair} is not stabilisable, or the sweeps diverge; in both "
                    "cases the system is not mean-square stabilisable by mode-dependent "
                    "state feedback", status="not stabilisable") from None
        K, _ = prob.gains_and_residual(P)
        if test(K):
            return K, sweep, test.Y
    raise InfeasibleError(
        f"no mean-square stabilising gain after {maxiter} decoupled Riccati sweeps (the "
        f"cost matrices grew to norm {np.linalg.norm(P):.3g}): the system is not "
        "mean-square stabilisable by mode-dependent state feedback, or only barely "
        "(raise maxiter to keep trying)",
        status="not stabilisable",
    )


def _decoupled_riccati(prob: _Problem, i: int, qii: float, coupled: np.ndarray,
                       Qi: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Mode i's Riccati equation with the other modes frozen in ``coupled``.

    ``previous`` is mode i's solution in the previous sweep (continuous time, with
    ``SWEEP_METHOD = "kleinman"``: Kleinman steps from its gain, see
    :func:`_decoupled_kleinman`).  Raises ``numpy.linalg.LinAlgError`` if the equation has
    no (finite) stabilising solution.
    """
    n = prob.n
    A, B, R, S = prob.A[i], prob.B[i], prob.R[i], prob.S[i]
    if previous is not None and not prob.discrete and SWEEP_METHOD == "kleinman":
        Pi = _decoupled_kleinman(A + 0.5 * qii * np.eye(n), B, Qi + coupled, R, S, previous)
        if Pi is not None:
            return Pi
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            if prob.discrete:
                root = np.sqrt(qii)
                Pi = scipy.linalg.solve_discrete_are(
                    root * A, root * B, Qi + A.T @ coupled @ A, R + B.T @ coupled @ B,
                    s=S + A.T @ coupled @ B)
            else:
                Pi = scipy.linalg.solve_continuous_are(
                    A + 0.5 * qii * np.eye(n), B, Qi + coupled, R, s=S)
        except ValueError as exc:     # non-finite data reaching scipy's checks
            raise np.linalg.LinAlgError(str(exc)) from None
    if not np.all(np.isfinite(Pi)):
        raise np.linalg.LinAlgError("the solution is not finite")
    return sym(Pi)


def _decoupled_kleinman(A: np.ndarray, B: np.ndarray, Qc: np.ndarray, R: np.ndarray,
                        S: np.ndarray, previous: np.ndarray) -> np.ndarray | None:
    """Kleinman's iteration for ``A^T X + X A + Qc - (X B + S) R^-1 (B^T X + S^T) = 0``.

    Starts from the gain of ``previous``, the stabilising solution of the same equation
    with another ``Qc`` (the previous sweep's coupling), so a gain that stabilises
    ``A + B K``: each step is one ``solve_continuous_lyapunov``, the iterates decrease
    monotonically to the stabilising solution (Kleinman 1968).  Returns the solution once
    a step changes it by at most ``KLEINMAN_RTOL`` (relative, Frobenius), or None if
    ``KLEINMAN_STEPS`` do not get there or an iterate is not finite (the caller then uses
    ``solve_continuous_are``).
    """
    X = previous
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(KLEINMAN_STEPS):
            K = -np.linalg.solve(R, B.T @ X + S.T)
            SK = S @ K
            try:
                new = sym(scipy.linalg.solve_continuous_lyapunov(
                    (A + B @ K).T, -(Qc + K.T @ R @ K + SK + SK.T)))
            except (ValueError, np.linalg.LinAlgError):
                return None
            if not np.all(np.isfinite(new)):
                return None
            if np.linalg.norm(new - X) <= KLEINMAN_RTOL * np.linalg.norm(new):
                return new
            X = new
    return None


# -- phase 2: Newton-Kleinman ------------------------------------------------------------------
def _newton_verified(prob: _Problem, K: np.ndarray, Y: np.ndarray | None, tol: float,
                     maxiter: int) -> tuple[np.ndarray, np.ndarray, int, float, StabilityResult]:
    """Newton-Kleinman from the stabilising start-up gains K, then the exact stability test.

    Matrix-free problems first run the inexact iteration (``NEWTON_FORCING``; ``Y``, the
    cost matrices of K if the start-up computed them, is its first iterate); should it
    fail or end on gains that are not stabilising, the exact iteration runs from K.
    Returns (P, K, steps, residual, verdict); the caller raises on an unstable verdict.
    """
    if NEWTON_FORCING > 0.0 and _matrix_free(prob):
        try:
            P, gains, steps, residual = _newton(prob, K, tol, maxiter, NEWTON_FORCING, Y)
            verdict = ms_stability(prob.loop(gains))
            if verdict.stable:
                return P, gains, steps, residual, verdict
        except InfeasibleError:
            pass
    P, gains, steps, residual = _newton(prob, K, tol, maxiter)
    return P, gains, steps, residual, ms_stability(prob.loop(gains))


def _newton(prob: _Problem, K: np.ndarray, tol: float, maxiter: int, forcing: float = 0.0,
            P: np.ndarray | None = None):
    """Policy evaluation and improvement from stabilising gains until the residual <= tol.

    ``forcing`` > 0 makes the matrix-free steps inexact and warm-started (see
    ``NEWTON_FORCING``); after a step that does not lower the residual the next one is
    exact.  ``P``, if given, is the cost of K already computed (the first iterate).
    """
    if P is None:
        P = _evaluate(prob, K, _forcing(forcing, 1.0))
    K, residual = prob.gains_and_residual(P)
    steps, stalled = 1, 0
    while residual > tol:
        if steps >= maxiter:
            raise InfeasibleError(
                f"Newton-Kleinman iteration did not reach tol = {tol:.1e} in {maxiter} steps "
                f"(relative Riccati residual {residual:.2e})", status="not converged")
        rtol = _forcing(0.0 if stalled else forcing, residual)
        P = _evaluate(prob, K, rtol, P if forcing > 0.0 else None)
        K, new = prob.gains_and_residual(P)
        steps += 1
        stalled = stalled + 1 if new >= residual else 0
        residual = new
        if stalled >= 2:
            raise InfeasibleError(
                f"Newton-Kleinman iteration stalled at relative Riccati residual "
                f"{residual:.2e} > tol = {tol:.1e} (the rounding level of this problem; "
                "pass a larger tol)", status="stalled")
    return P, K, steps, residual


def _forcing(forcing: float, residual: float) -> float:
    """GMRES tolerance of an inexact Newton step at the given Riccati residual."""
    return max(LYAPUNOV_RTOL, forcing * min(1.0, residual))


def _evaluate(prob: _Problem, K: np.ndarray, rtol: float = LYAPUNOV_RTOL,
              x0: np.ndarray | None = None) -> np.ndarray:
    """Cost matrices of stabilising gains K, checked to solve their cost equation.

    ``rtol`` is the relative residual asked of a matrix-free solve (accepted up to
    ``max(rtol, LYAPUNOV_ACCEPT)``), ``x0`` its starting guess.
    """
    W = prob.stage_weight(K)
    P = _cost_solve(prob, K, W, NEWTON_RESTARTS, rtol, x0)
    with np.errstate(over="ignore", invalid="ignore"):
        lhs = prob.lyapunov(P, K)
        residual = np.linalg.norm(lhs + W) / (np.linalg.norm(lhs) + np.linalg.norm(W))
    if not residual <= max(rtol, LYAPUNOV_ACCEPT):
        raise InfeasibleError(
            "a coupled Lyapunov solve of the Newton-Kleinman iteration failed (relative "
            f"residual {residual:.2e}): the current gains are not (robustly) stabilising",
            status="numerical failure")
    return P


def _cost_solve(prob: _Problem, K: np.ndarray, W: np.ndarray, restarts: int,
                rtol: float = LYAPUNOV_RTOL, x0: np.ndarray | None = None) -> np.ndarray:
    """Solve the cost equation of u = K x with stage weight W (NaN if the solve breaks down).

    Continuous: Acl_i^T Y_i + Y_i Acl_i + sum_j q_ij Y_j + W_i = 0.
    Discrete: Y_i = W_i + Acl_i^T E_i(Y) Acl_i.

    The operator is the adjoint of the loop's second-moment operator: a Kronecker solve up
    to ``DENSE_LIMIT`` unknowns (its matrix is the transpose of ``operator_matrix``),
    matrix-free GMRES to the relative residual ``rtol`` from ``x0`` (default 0) with at
    most ``restarts`` restarts of 60 beyond.
    """
    N, n = prob.N, prob.n
    loop = prob.loop(K)
    sign = 1.0 if prob.discrete else -1.0
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if not _matrix_free(prob):
            M = operator_matrix(loop).T
            if prob.discrete:
                M = np.eye(M.shape[0]) - M
            try:
                with single_thread():
                    Y = np.linalg.solve(M, sign * W.reshape(-1)).reshape(N, n, n)
            except np.linalg.LinAlgError:
                return np.full((N, n, n), np.nan)
        else:
            Y = _cost_solve_iterative(prob, loop.stacked.A, sign * W, restarts, rtol, x0)
    return sym(Y)


def _cost_solve_iterative(prob: _Problem, Acl: np.ndarray, rhs: np.ndarray,
                          restarts: int, rtol: float = LYAPUNOV_RTOL,
                          x0: np.ndarray | None = None) -> np.ndarray:
    """GMRES for L*(Y) = rhs (continuous) or Y - T*(Y) = rhs (discrete), matrix-free.

    Continuous time: L* is the second-moment operator of the transposed loop with the
    transposed generator (``sum_j q_ij Y_j``), solved by ``mjls._lyapunov.gmres_shifted``
    on its regular splitting (one Lyapunov operator per mode; for a mean-square stable
    loop the splitting's iteration operator has spectral radius < 1).  Discrete time:
    GMRES on I - T*, whose spectrum lies in the disc of radius rho(T) < 1 around 1.
    """
    if not prob.discrete:
        return gmres_shifted(_T(Acl), prob.G.T, False, 0.0, rhs, rtol=rtol,
                             maxiter=restarts, x0=x0)[0]
    shape, dim = rhs.shape, rhs.size

    def matvec(v: np.ndarray) -> np.ndarray:
        Y = v.reshape(shape)
        return (Y - _T(Acl) @ prob.coupling(Y) @ Acl).reshape(-1)

    op = scipy.sparse.linalg.LinearOperator((dim, dim), matvec=matvec, dtype=float)
    with single_thread():
        x, _ = scipy.sparse.linalg.gmres(op, rhs.reshape(-1),
                                         None if x0 is None else x0.reshape(-1), rtol=rtol,
                                         atol=0.0, restart=60, maxiter=restarts)
    return x.reshape(shape)
