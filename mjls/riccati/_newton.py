"""Phase 2 of ``lqr``: Newton-Kleinman from the start-up gains, exact or inexact."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse.linalg

from .._linalg import sym
from .._lyapunov import (
    DENSE_LIMIT,
    gmres_shifted,
    moment_matrix,
    single_thread,
)
from ..exceptions import InfeasibleError
from ..moments import StabilityResult, ms_stability
from ._problem import Problem, matrix_free, mT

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


# -- phase 2: Newton-Kleinman ------------------------------------------------------------------
def newton_verified(prob: Problem, K: np.ndarray, Y: np.ndarray | None, tol: float,
                     maxiter: int) -> tuple[np.ndarray, np.ndarray, int, float, StabilityResult]:
    """Newton-Kleinman from the stabilising start-up gains K, then the exact stability test.

    Matrix-free problems first run the inexact iteration (``NEWTON_FORCING``; ``Y``, the
    cost matrices of K if the start-up computed them, is its first iterate); should it
    fail or end on gains that are not stabilising, the exact iteration runs from K.
    Returns (P, K, steps, residual, verdict); the caller raises on an unstable verdict.
    """
    if NEWTON_FORCING > 0.0 and matrix_free(prob):
        try:
            P, gains, steps, residual = newton(prob, K, tol, maxiter, NEWTON_FORCING, Y)
            verdict = ms_stability(prob.loop(gains))
            if verdict.stable:
                return P, gains, steps, residual, verdict
        except InfeasibleError:
            pass
    P, gains, steps, residual = newton(prob, K, tol, maxiter)
    return P, gains, steps, residual, ms_stability(prob.loop(gains))


def newton(prob: Problem, K: np.ndarray, tol: float, maxiter: int, forcing: float = 0.0,
            P: np.ndarray | None = None, restarts: int = NEWTON_RESTARTS):
    """Policy evaluation and improvement from stabilising gains until the residual <= tol.

    ``forcing`` > 0 makes the matrix-free steps inexact and warm-started (see
    ``NEWTON_FORCING``); after a step that does not lower the residual the next one is
    exact.  ``P``, if given, is the cost of K already computed (the first iterate).
    ``restarts`` bounds each matrix-free solve (a solve that does not converge raises).
    """
    if P is None:
        P = _evaluate(prob, K, _forcing(forcing, 1.0), restarts=restarts)
    K, residual = prob.gains_and_residual(P)
    steps, stalled = 1, 0
    while residual > tol:
        if steps >= maxiter:
            raise InfeasibleError(
                f"Newton-Kleinman iteration did not reach tol = {tol:.1e} in {maxiter} steps "
                f"(relative Riccati residual {residual:.2e})", status="not converged")
        rtol = _forcing(0.0 if stalled else forcing, residual)
        P = _evaluate(prob, K, rtol, P if forcing > 0.0 else None, restarts)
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


def _evaluate(prob: Problem, K: np.ndarray, rtol: float = LYAPUNOV_RTOL,
              x0: np.ndarray | None = None, restarts: int = NEWTON_RESTARTS) -> np.ndarray:
    """Cost matrices of stabilising gains K, checked to solve their cost equation.

    ``rtol`` is the relative residual asked of a matrix-free solve (accepted up to
    ``max(rtol, LYAPUNOV_ACCEPT)``), ``x0`` its starting guess.
    """
    W = prob.stage_weight(K)
    P = _cost_solve(prob, K, W, restarts, rtol, x0)
    with np.errstate(over="ignore", invalid="ignore"):
        lhs = prob.lyapunov(P, K)
        residual = np.linalg.norm(lhs + W) / (np.linalg.norm(lhs) + np.linalg.norm(W))
    if not residual <= max(rtol, LYAPUNOV_ACCEPT):
        raise InfeasibleError(
            "a coupled Lyapunov solve of the Newton-Kleinman iteration failed (relative "
            f"residual {residual:.2e}): the current gains are not (robustly) stabilising",
            status="numerical failure")
    return P


def _cost_solve(prob: Problem, K: np.ndarray, W: np.ndarray, restarts: int,
                rtol: float = LYAPUNOV_RTOL, x0: np.ndarray | None = None) -> np.ndarray:
    """Solve the cost equation of u = K x with stage weight W (see :func:`solve_cost`)."""
    return solve_cost(prob.loop_matrices(K), prob.G, prob.discrete, W, restarts, rtol, x0)


def solve_cost(A: np.ndarray, G: np.ndarray, discrete: bool, W: np.ndarray,
               restarts: int = NEWTON_RESTARTS, rtol: float = LYAPUNOV_RTOL,
               x0: np.ndarray | None = None, dense_limit: int = DENSE_LIMIT) -> np.ndarray:
    """Solve the cost equation of the loop ``A`` with stage weight W (NaN on breakdown).

    Continuous: A_i^T Y_i + Y_i A_i + sum_j q_ij Y_j + W_i = 0.
    Discrete: Y_i = W_i + A_i^T E_i(Y) A_i.

    The operator is the adjoint of the loop's second-moment operator: a Kronecker solve up
    to ``dense_limit`` unknowns (its matrix is the transpose of ``operator_matrix``),
    matrix-free GMRES to the relative residual ``rtol`` from ``x0`` (default 0) with at
    most ``restarts`` restarts of 60 beyond.
    """
    N, n = A.shape[0], A.shape[1]
    sign = 1.0 if discrete else -1.0
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if N * n**2 <= dense_limit:
            M = moment_matrix(A, G, discrete).T
            if discrete:
                M = np.eye(M.shape[0]) - M
            try:
                with single_thread():
                    Y = np.linalg.solve(M, sign * W.reshape(-1)).reshape(N, n, n)
            except np.linalg.LinAlgError:
                return np.full((N, n, n), np.nan)
        else:
            Y = _cost_solve_iterative(A, G, discrete, sign * W, restarts, rtol, x0)
    return sym(Y)


def _cost_solve_iterative(Acl: np.ndarray, G: np.ndarray, discrete: bool, rhs: np.ndarray,
                          restarts: int, rtol: float = LYAPUNOV_RTOL,
                          x0: np.ndarray | None = None) -> np.ndarray:
    """GMRES for L*(Y) = rhs (continuous) or Y - T*(Y) = rhs (discrete), matrix-free.

    Continuous time: L* is the second-moment operator of the mT loop with the
    mT generator (``sum_j q_ij Y_j``), solved on its regular splitting (one Lyapunov
    operator per mode; for a mean-square stable loop the splitting's iteration operator
    has spectral radius < 1): right-preconditioned by those operators through the modes'
    eigenvectors (``_gmres_right``) where these are well conditioned, else by
    ``mjls._lyapunov.gmres_shifted`` (Bartels-Stewart).  Discrete time:
    GMRES on I - T*, whose spectrum lies in the disc of radius rho(T) < 1 around 1.
    """
    if not discrete:
        blocks = EigenLyapunov.of(mT(Acl) + 0.5 * np.diag(G)[:, None, None] * np.eye(
            Acl.shape[1]))
        if blocks is not None:
            return _gmres_right(mT(Acl), G, blocks, rhs, restarts, rtol, x0)
        return gmres_shifted(mT(Acl), G.T, False, 0.0, rhs, rtol=rtol,
                             maxiter=restarts, x0=x0)[0]
    shape, dim = rhs.shape, rhs.size

    def matvec(v: np.ndarray) -> np.ndarray:
        Y = v.reshape(shape)
        return (Y - mT(Acl) @ np.einsum("ij,jab->iab", G, Y) @ Acl).reshape(-1)

    op = scipy.sparse.linalg.LinearOperator((dim, dim), matvec=matvec, dtype=float)
    with single_thread():
        x, _ = scipy.sparse.linalg.gmres(op, rhs.reshape(-1),
                                         None if x0 is None else x0.reshape(-1), rtol=rtol,
                                         atol=0.0, restart=60, maxiter=restarts)
    return x.reshape(shape)


#: Largest condition number of the eigenvectors of a mode for which ``EigenLyapunov``
#: solves its Lyapunov equations: its rounding grows like the square of it, and with
#: 1e2 it stays near 1e-12 relative, the residual GMRES is asked for.
EIGEN_CONDITION = 1e2


class EigenLyapunov:
    """Solves B_i Z + Z B_i^T = F_i through the eigenvectors of B_i (batched products).

    Bartels-Stewart (``mjls._lyapunov.LyapunovBlocks``) spends most of a matrix-free
    continuous-time cost solve in LAPACK's unblocked triangular Sylvester solves, one
    mode at a time: at n = 40, N = 8 a call took 1.2 ms, this one 0.5 ms.  It is only
    used where every mode's eigenvectors are well conditioned (``EIGEN_CONDITION``), and
    only as a right preconditioner, so that GMRES still minimises the residual of the
    equation itself (``_gmres_right``).
    """

    def __init__(self, B: np.ndarray, w: np.ndarray, V: np.ndarray, Vi: np.ndarray) -> None:
        self.B, self.V, self.Vi = B, V, Vi
        self.VT, self.ViT = mT(V), mT(Vi)
        self.denominator = w[:, :, None] + w[:, None, :]

    @classmethod
    def of(cls, B: np.ndarray) -> EigenLyapunov | None:
        """The solver for the stack B, or None if an eigenbasis is ill conditioned."""
        with np.errstate(all="ignore"):
            w, V = np.linalg.eig(B)
            if not np.all(np.isfinite(V)) or not np.all(np.linalg.cond(V) <= EIGEN_CONDITION):
                return None
            return cls(B, w, V, np.linalg.inv(V))

    def solve(self, F: np.ndarray) -> np.ndarray:
        return (self.V @ ((self.Vi @ F @ self.ViT) / self.denominator) @ self.VT).real

    def apply(self, Z: np.ndarray) -> np.ndarray:
        """B Z + Z B^T: the inverse of ``solve``."""
        return self.B @ Z + Z @ mT(self.B)


def _gmres_right(At: np.ndarray, G: np.ndarray, blocks: EigenLyapunov, rhs: np.ndarray,
                 restarts: int, rtol: float, x0: np.ndarray | None) -> np.ndarray:
    """GMRES for At_i Y_i + Y_i At_i^T + sum_j q_ij Y_j = rhs_i, right-preconditioned by
    the modes' own Lyapunov operators (with q_ii): Y = D^-1(u), (I + O D^-1)(u) = rhs,
    O the coupling between modes.  The same splitting as ``gmres_shifted``, so the same
    iterations; its residual is the equation's own."""
    shape, dim = rhs.shape, rhs.size
    off = G - np.diag(np.diag(G))

    def matvec(v: np.ndarray) -> np.ndarray:
        U = v.reshape(shape)
        Y = blocks.solve(U)
        return (U + (off @ Y.reshape(shape[0], -1)).reshape(shape)).reshape(-1)

    u0 = None if x0 is None else blocks.apply(x0).reshape(-1)
    op = scipy.sparse.linalg.LinearOperator((dim, dim), matvec=matvec, dtype=float)
    with single_thread(), np.errstate(all="ignore"):
        u, _ = scipy.sparse.linalg.gmres(op, rhs.reshape(-1), u0, rtol=rtol, atol=0.0,
                                         restart=60, maxiter=restarts)
    return blocks.solve(u.reshape(shape))
