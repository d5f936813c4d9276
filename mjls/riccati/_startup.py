"""Phase 1 of ``lqr``: decoupled Riccati sweeps until a certified stabilising gain."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse.linalg

from .._linalg import sym
from .._lyapunov import (
    collatz_wielandt,
    decide_below,
    gmres_shifted,
)
from ..exceptions import InfeasibleError
from ._problem import EPS, WEIGHT_RTOL, Problem, matrix_free, mT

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


def _stabilises(prob: Problem, K: np.ndarray) -> bool:
    """Exact mean-square stability test of u = K x through one coupled Lyapunov solve.

    The loop is stable if and only if the shifted equation of its moment operator with
    right-hand side -I has a positive definite solution; ``mjls._lyapunov`` decides that
    from the residual of the computed solution, so a loose solve suffices and an
    inconclusive one counts as "no" (the sweeps go on).
    """
    return decide_below(prob.loop_matrices(K), prob.G, prob.discrete, not matrix_free(prob),
                        1.0 if prob.discrete else 0.0) > 0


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

    def __init__(self, prob: Problem, shift: float) -> None:
        self.prob, self.shift = prob, shift
        self.cost = STARTUP_TEST == "cost" and not prob.discrete and matrix_free(prob)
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


def _quick_sign(prob: Problem, K: np.ndarray) -> int:
    """The solve-free part of the exact test (continuous time, matrix-free): +1, -1 or 0."""
    return decide_below(prob.loop_matrices(K), prob.G, False, False, 0.0, solve=False)


def _cost_certificate(prob: Problem, K: np.ndarray, shift: float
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
    At, Gt = mT(prob.loop_matrices(K)), prob.G.T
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
        margin = 64 * prob.n * EPS * np.linalg.norm(Y, axis=(1, 2))
        if np.any(low_y < -margin) and np.all(E < 0.5 * low_w):
            return -1, None, True
        if info != 0:
            return 0, None, False
    return 0, None, True


# -- phase 1: decoupled Riccati sweeps ---------------------------------------------------------
def startup(prob: Problem, maxiter: int) -> tuple[np.ndarray, int, np.ndarray | None]:
    """Decoupled Riccati sweeps from P = 0 until their gains are stabilising.

    Returns the gains, the number of sweeps and the gains' cost matrices if the stability
    test computed them (see :class:`_StartupTest`), else None.
    """
    N, n = prob.N, prob.n
    schur = sym(prob.Q - prob.S @ np.linalg.solve(prob.R, mT(prob.S)))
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


def _decoupled_riccati(prob: Problem, i: int, qii: float, coupled: np.ndarray,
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
