"""The LQ problem in solver form: checked weights, stacked data, the loop's operators."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._linalg import readonly, sym
from .._lyapunov import (
    DENSE_LIMIT,
)
from .._validation import as_mode_stack, check_positive
from ..model import MarkovJumpSystem

#: Relative tolerance of the symmetry and semidefiniteness checks on the weights.
WEIGHT_RTOL = 1e-10

EPS = np.finfo(float).eps


# -- validation --------------------------------------------------------------------------------
def check_discount(discount: Any, sys: MarkovJumpSystem) -> float:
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


def check_weights(sys: MarkovJumpSystem, Q: Any, R: Any, N: Any):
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


def frozen(stack: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(readonly(stack))


# -- the problem in solver form ------------------------------------------------------------
class Problem:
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
        A, B, AT, BT = self.A, self.B, mT(self.A), mT(self.B)
        coupled = self.coupling(P)
        if self.discrete:
            H = self.R + BT @ coupled @ B
            F = BT @ coupled @ A + mT(self.S)
            terms = [AT @ coupled @ A, -P]
        else:
            H = self.R
            F = BT @ P + mT(self.S)
            terms = [AT @ P + P @ A, coupled]
        K = -np.linalg.solve(H, F)
        terms += [self.Q, mT(F) @ K]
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
        return self.Q + mT(K) @ self.R @ K + SK + mT(SK)

    def lyapunov(self, P: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Adjoint moment operator of the loop at P: negative definite certifies stability.

        Continuous: Acl_i^T P_i + P_i Acl_i + sum_j q_ij P_j.
        Discrete: Acl_i^T E_i(P) Acl_i - P_i.
        """
        Acl = self.loop_matrices(K)
        if self.discrete:
            return mT(Acl) @ self.coupling(P) @ Acl - P
        return mT(Acl) @ P + P @ Acl + self.coupling(P)


def mT(stack: np.ndarray) -> np.ndarray:
    return np.swapaxes(stack, -1, -2)


def matrix_free(prob: Problem) -> bool:
    """Whether the coupled Lyapunov equations are solved by GMRES (beyond DENSE_LIMIT)."""
    return prob.N * prob.n**2 > DENSE_LIMIT
