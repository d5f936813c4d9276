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

The package's private modules: ``_solver`` (``lqr``, its result and the discrete-time
value iteration), ``_problem`` (the weights' checks and the problem in solver form),
``startup`` (phase 1 and its stability tests) and ``newton`` (phase 2).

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

from ._bounded_real import level_problem as level_problem
from ._bounded_real import riccati_certificate as riccati_certificate
from ._bounded_real import strictly_feasible as strictly_feasible
from ._game import solve_game as solve_game
from ._hinf_feedback import hinf_state_feedback as hinf_state_feedback
from ._newton import solve_cost as solve_cost
from ._solver import LQRResult, lqr

__all__ = ["LQRResult", "lqr"]

# The coupled Lyapunov cost solve and the Riccati level test of the bounded real lemma are
# shared with mjls.hinf and the polish of mjls.tune; they are not part of the public API.
