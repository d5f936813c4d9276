r"""The exact stationary H2 cost of a static-gain loop and its gradient in the gains.

The open loop :math:`\dot x = A_i x + B_i u + W_i w` (or :math:`x_{k+1} = A_i x_k + B_i u_k
+ W_i w_k`) is closed by :math:`u = K_i (C_i x + D_i v)`: state feedback has
:math:`C_i = I, D_i = 0`, output feedback the measurement matrices and measurement-noise
gains of the model, so the measurement noise :math:`v` reaches the state through
:math:`B_i K_i D_i`, as in :meth:`mjls.MarkovJumpSystem.feedback`.  With
:math:`A_{K,i} = A_i + B_i K_i C_i`, the noise intensity (covariance per step)
:math:`V_i = B_i K_i D_i D_i^T K_i^T B_i^T + W_i W_i^T` and the weights
:math:`Q_i = C_{z,i}^T C_{z,i}`, :math:`R_i = D_{u,i}^T D_{u,i}`, the cost is

.. math::

    J(K) = \lim_{t\to\infty} E\left(|C_z x|^2 + |D_u u|^2\right)
         = \sum_i \operatorname{tr}(M_i X_i) + c, \qquad
    M_i = Q_i + C_i^T K_i^T R_i K_i C_i ,

with :math:`X` the stationary second moments: :math:`\mathcal{L}_K(X) + \pi V = 0` in
continuous time, :math:`X = \mathcal{T}_K(X) + \mathcal{E}^T(\pi V)` in discrete time
(``mjls._lyapunov``).  In discrete time the held input also carries the noise of its
sample, :math:`c = \sum_i \pi_i \operatorname{tr}(R_i K_i D_i D_i^T K_i^T)`; in continuous
time that part is white (of infinite power), so only :math:`K_i C_i x` is weighted, as in
:func:`mjls.h2_synthesis`, while the noise still drives the state.

**Gradient by one adjoint solve.**  With :math:`P` the solution of the adjoint equation
:math:`\mathcal{L}_K^*(P) + M = 0` (discrete: :math:`P = \mathcal{T}_K^*(P) + M`),
:math:`J - c = \sum_i \operatorname{tr}(P_i\,\pi_i V_i)` and differentiating the two
equations (Rautert and Sachs 1997 for one mode; the Markov case alike) gives

.. math::

    \tfrac12 \nabla_{K_i} J = (B_i^T \hat P_i \hat A_i + R_i K_i C_i) X_i C_i^T
        + \pi_i (B_i^T \hat P_i B_i + \delta R_i) K_i D_i D_i^T ,

with :math:`\hat P_i = P_i`, :math:`\hat A_i = I`, :math:`\delta = 0` in continuous time
and :math:`\hat P_i = \sum_j p_{ij} P_j`, :math:`\hat A_i = A_{K,i}`, :math:`\delta = 1` in
discrete time.  Both equations are solved with one LU factorisation of the Kronecker matrix
of the second-moment operator (:func:`mjls._lyapunov.operator_matrix`), the adjoint by its
transpose.

**Stability guard and decay rate.**  The same factorisation solves the equation with
right-hand side :math:`-I`; its solution is positive definite exactly when the loop is mean-
square stable (:func:`mjls._lyapunov.certificate_sign`), otherwise the cost is ``inf``.  A
decay constraint (mean-square abscissa at most :math:`-\alpha`, discrete: spectral radius at
most :math:`e^{-\alpha}`, as the decay rate of the paper's PGC design) is the same test at
the shifted operator, and :math:`b(K) = \sum_i \operatorname{tr} X^\alpha_i` of that shifted
solve is a barrier: finite inside, unbounded at the constraint, with the gradient of the
same form (:math:`V = I/\pi`, :math:`M = I`, no :math:`K` in either).

T. Rautert and E. W. Sachs, "Computational design of optimal output feedback controllers",
*SIAM J. Optimization* 7(3), 1997.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np
import scipy.linalg

from .._linalg import sym
from .._lyapunov import certificate_sign, operator_matrix, single_thread
from ..model import MarkovJumpSystem


class Evaluation(NamedTuple):
    """Cost, its gradient in the gains of every mode (None when not asked), barrier value."""

    cost: float
    gradient: np.ndarray | None
    barrier: float
    barrier_gradient: np.ndarray | None


UNSTABLE = Evaluation(math.inf, None, math.inf, None)


class LoopCost:
    """The stacks of one loop ``u = K_i (C_i x + D_i v)`` and its exact H2 cost (module doc).

    Parameters are stacks (N, ., .) of floats: ``A``, ``B``, ``C`` (the measured output,
    the identity for state feedback), ``D`` (its noise gain, (N, p, 0) without), ``W`` (the
    process-noise input), ``Cz``, ``Du``; ``Q`` the generator, ``dt`` the time domain.
    """

    def __init__(self, A, B, C, D, W, Cz, Du, Q, dt) -> None:
        self.A, self.B, self.C, self.D, self.W = A, B, C, D, W
        self.Cz, self.Du, self.dt = Cz, Du, dt
        N, n = A.shape[:2]
        self.pattern = MarkovJumpSystem(A, np.zeros((N, n, 0)), np.zeros((N, 0, n)), Q, dt=dt)
        self.Q, self.discrete = self.pattern.generator, self.pattern.isdtime()
        self.pi = self.pattern.stationary_distribution()
        T = lambda M: np.swapaxes(M, 1, 2)  # noqa: E731
        self.QQ, self.R = T(Cz) @ Cz, T(Du) @ Du
        self.DD, self.WW = D @ T(D), W @ T(W)
        self.eye = np.broadcast_to(np.eye(n), (N, n, n))

    @property
    def nmodes(self) -> int:
        return self.A.shape[0]

    def closed(self, K: np.ndarray) -> np.ndarray:
        return self.A + self.B @ K @ self.C

    def loop(self, K: np.ndarray) -> MarkovJumpSystem:
        """The H2 performance loop: noise ``[B K D, W]``, output ``[C_z; D_u K C]``."""
        noise = np.concatenate([self.B @ K @ self.D, self.W], axis=2)
        out = np.concatenate([self.Cz, self.Du @ K @ self.C], axis=1)
        N, n = self.A.shape[:2]
        return MarkovJumpSystem(self.closed(K), np.zeros((N, n, 0)), out, self.Q,
                                process_noise=noise, dt=self.dt)

    def hinf_loop(self, K: np.ndarray) -> tuple[MarkovJumpSystem, np.ndarray]:
        """The H-infinity loop, disturbance ``[v; w]`` (measurement noise first), feedthrough."""
        E = np.concatenate([self.B @ K @ self.D, self.W], axis=2)
        out = np.concatenate([self.Cz, self.Du @ K @ self.C], axis=1)
        q, r = self.D.shape[2], self.Cz.shape[1]
        F = np.zeros((self.nmodes, out.shape[1], E.shape[2]))
        F[:, r:, :q] = self.Du @ K @ self.D
        return MarkovJumpSystem(self.closed(K), E, out, self.Q, dt=self.dt), F

    def held_noise(self, K: np.ndarray) -> float:
        """The cost of the noise the held input carries (discrete time; 0 in continuous)."""
        if not self.discrete:
            return 0.0
        KDK = K @ self.DD @ np.swapaxes(K, 1, 2)
        return float(np.einsum("i,iab,iba->", self.pi, self.R, KDK))

    def _shift(self, decay: float) -> float:
        return math.exp(-decay) if self.discrete else -decay

    def _solve(self, Ms: np.ndarray, rhs: list[np.ndarray], trans: int = 0):
        with warnings.catch_warnings():
            # A singular operator (a loop on the stability boundary) is caught by the
            # certificate test of the solution, not by the factorisation.
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            lu = scipy.linalg.lu_factor(Ms, check_finite=False)
        return lu, [scipy.linalg.lu_solve(lu, r.reshape(-1), trans=trans, check_finite=False)
                    .reshape(r.shape) for r in rhs]

    def _certified(self, Ms: np.ndarray, lu, X: np.ndarray) -> bool:
        residual = (Ms @ X.reshape(-1) + self.eye.reshape(-1)).reshape(X.shape)
        res = float(np.sqrt(np.einsum("iab,iab->i", residual, residual)).max())
        return certificate_sign(X, res) == 1

    def _hat(self, P: np.ndarray) -> np.ndarray:
        return np.einsum("ij,jab->iab", self.Q, P) if self.discrete else P

    def _dynamics_gradient(self, Acl, P, X) -> np.ndarray:
        """The part of the gradient from d(A_K): 2 B^T Phat Ahat X C^T."""
        Ph = self._hat(P)
        AX = Acl @ X if self.discrete else X
        return 2.0 * np.swapaxes(self.B, 1, 2) @ Ph @ AX @ np.swapaxes(self.C, 1, 2)

    def evaluate(self, K: np.ndarray, gradient: bool = True,
                 decay: float | None = None) -> Evaluation:
        """Exact cost (and gradient) of the gains ``K`` (N, m, p); ``inf`` if not stable."""
        if not np.all(np.isfinite(K)):
            return UNSTABLE
        # One BLAS thread, as the dense solves of mjls._lyapunov (faster on shared cores).
        with single_thread(self.nmodes * self.A.shape[1] ** 2):
            return self._evaluate(K, gradient, decay)

    def _evaluate(self, K: np.ndarray, gradient: bool, decay: float | None) -> Evaluation:
        Acl = self.closed(K)
        with np.errstate(all="ignore"):
            M = operator_matrix(MarkovJumpSystem(
                Acl, self.pattern.stacked.B, self.pattern.stacked.C, self.Q, dt=self.dt))
        if not np.all(np.isfinite(M)):
            return UNSTABLE
        I = np.eye(M.shape[0])
        Ms = M - I if self.discrete else M
        BK = self.B @ K
        V = BK @ self.DD @ np.swapaxes(BK, 1, 2) + self.WW
        piV = self.pi[:, None, None] * V
        rhs = np.einsum("ij,iab->jab", self.Q, piV) if self.discrete else piV
        KC = K @ self.C
        Mw = self.QQ + np.swapaxes(KC, 1, 2) @ self.R @ KC
        try:
            lu, (X, XI) = self._solve(Ms, [-rhs, -self.eye])
        except (ValueError, np.linalg.LinAlgError):
            return UNSTABLE
        if not self._certified(Ms, lu, XI):
            return UNSTABLE
        X = sym(X)
        cost = float(np.einsum("iab,iba->", Mw, X)) + self.held_noise(K)
        barrier, dbar = self._barrier(M, I, Acl, decay, gradient)
        if not math.isfinite(barrier):
            return UNSTABLE
        if not gradient:
            return Evaluation(cost, None, barrier, None)
        P = sym(scipy.linalg.lu_solve(lu, -Mw.reshape(-1), trans=1, check_finite=False)
                .reshape(Mw.shape))
        Bt = np.swapaxes(self.B, 1, 2)
        noise_part = Bt @ self._hat(P) @ self.B
        if self.discrete:
            noise_part = noise_part + self.R
        grad = (self._dynamics_gradient(Acl, P, X)
                + 2.0 * self.R @ KC @ X @ np.swapaxes(self.C, 1, 2)
                + 2.0 * self.pi[:, None, None] * noise_part @ K @ self.DD)
        return Evaluation(cost, grad, barrier, dbar)

    def _barrier(self, M, I, Acl, decay, gradient):
        """The decay barrier sum_i tr X^alpha_i and its gradient (0, None without decay)."""
        if decay is None:
            return 0.0, None
        Ms = M - self._shift(decay) * I
        try:
            lu, (Xa,) = self._solve(Ms, [-self.eye])
        except (ValueError, np.linalg.LinAlgError):
            return math.inf, None
        if not self._certified(Ms, lu, Xa):
            return math.inf, None
        Xa = sym(Xa)
        value = float(np.trace(Xa, axis1=1, axis2=2).sum())
        if not gradient:
            return value, None
        Pa = sym(scipy.linalg.lu_solve(lu, -self.eye.reshape(-1), trans=1,
                                       check_finite=False).reshape(Xa.shape))
        return value, self._dynamics_gradient(Acl, Pa, Xa)
