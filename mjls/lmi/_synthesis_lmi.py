r"""The semidefinite programs of Propositions 2 and 3 and the check of their solutions.

Built once per call (or per sweep) as a cvxpy problem whose PGC design values are
``cvxpy.Parameter`` objects, so a sweep re-solves one compiled problem (disciplined
parametrised programming).  The block matrix of mode :math:`i` is, with
:math:`H_i = A_i S_i + B_i F_i C_i` and only the modes :math:`j \ne i` (continuous) or
:math:`j` (discrete) that the chain can reach from :math:`i`,

.. math::

    \text{continuous (paper eqs. 24, 30): }
    \begin{bmatrix} H_i + H_i^T + (q_{ii} + \bar\gamma_1) S_i & [\sqrt{q_{ij}} S_i]_j \\
    \ast & -\operatorname{diag}(S_j)_j \end{bmatrix} \le 0, \qquad
    \text{discrete: }
    \begin{bmatrix} -(1 - \bar\gamma_1) S_i & [\sqrt{p_{ij}} H_i^T]_j \\
    \ast & -\operatorname{diag}(S_j)_j \end{bmatrix} \le 0 .

The discrete block is the Schur complement form of
:math:`S_i A_{cl,i}^T \mathcal{E}_i(S^{-1}) A_{cl,i} S_i \le (1 - \bar\gamma_1) S_i`,
the congruence by :math:`S_i` of :math:`\mathcal{Q}_i \le -\bar\gamma_1 P_i` (Costa,
Fragoso and Marques 2005, ch. 3; de Souza 2006 for the output-feedback structure).
"""

from __future__ import annotations

import math

import numpy as np

from .._linalg import sym
from .._sdp import EIG_RTOL, FEAS_RTOL, Checks, require_optimal, values
from ..exceptions import InfeasibleError
from ..model import MarkovJumpSystem


def lmi_block(bmat, S, F, sys: MarkovJumpSystem, Q: np.ndarray, i: int, rate):
    """The block matrix of mode i (module docstring), for numpy or cvxpy operands."""
    arrays = sys.stacked
    A, B, C = arrays.A[i], arrays.B[i], arrays.C[i]
    n = A.shape[0]
    H = A @ S[i] + B @ F[i] @ C
    discrete = sys.isdtime()
    if discrete:
        corner = -(1 - rate) * S[i]
        others = [j for j in range(len(S)) if Q[i, j] > 0]
        below = [math.sqrt(Q[i, j]) * H for j in others]
        right = [math.sqrt(Q[i, j]) * H.T for j in others]
    else:
        corner = H + H.T + (Q[i, i] + rate) * S[i]
        others = [j for j in range(len(S)) if j != i and Q[i, j] > 0]
        below = right = [math.sqrt(Q[i, j]) * S[i] for j in others]  # S_i is symmetric
    if not others:
        return corner
    zero = np.zeros((n, n))
    rows = [[corner, *right]]
    for a, j in enumerate(others):
        rows.append([below[a]] + [-S[j] if b == a else zero for b in range(len(others))])
    return bmat(rows)


class SynthesisLMI:
    """The cvxpy problem of Proposition 2 (``kind='ssc'``) or 3 (``'pgc'``), built once.

    PGC design values enter as cvxpy Parameters (gamma1, 1/gamma3, 1/gamma2).
    """

    def __init__(self, cp, sys: MarkovJumpSystem, vertices: np.ndarray, kind: str,
                 margin: float) -> None:
        N, n, m, p = sys.nmodes, sys.nstates, sys.ninputs, sys.noutputs
        self.kind, self.sys, self.vertices, self.margin = kind, sys, vertices, margin
        self.S = [cp.Variable((n, n), symmetric=True, name=f"S{i}") for i in range(N)]
        self.Y = [cp.Variable((p, p), symmetric=True, name=f"Y{i}") for i in range(N)]
        self.F = [cp.Variable((m, p), name=f"F{i}") for i in range(N)]
        if kind == "pgc":
            self.gamma1 = cp.Parameter(pos=True, name="gamma1")
            self.s_lo = cp.Parameter(pos=True, name="inv_gamma3")
            self.s_hi = cp.Parameter(pos=True, name="inv_gamma2")
            rate, lower = self.gamma1, self.s_lo
        else:
            rate, lower = 0.0, 1.0
        cons = self._structure(cp, lower) + self._blocks(cp, rate, lower)
        eye_n, arrays = np.eye(n), sys.stacked
        if kind == "pgc":
            self.gamma4 = cp.Variable(nonneg=True, name="gamma4")
            cons += [S << self.s_hi * eye_n for S in self.S]
            cons += [cp.norm(arrays.B[i] @ self.F[i] @ arrays.noise[i], "fro") <= self.gamma4
                     for i in range(N) if arrays.noise.shape[2]]
            objective = self.gamma4
        else:
            # Any strictly feasible point scales into S_i >= I; among those, take the one
            # with the smallest max(lambda_max(S_i), ||F_i||_F): a well-conditioned P and
            # no arbitrary growth of F in directions the LMI does not see.
            t = cp.Variable(name="t")
            cons += [S << t * eye_n for S in self.S]
            cons += [cp.norm(Fi, "fro") <= t for Fi in self.F]
            objective = t
        self.problem = cp.Problem(cp.Minimize(objective), cons)

    def _structure(self, cp, lower) -> list:
        """S_i >= lower I and C_i S_i = Y_i C_i (plus Y_i >= lower I where needed)."""
        sys, cons = self.sys, []
        n, p = sys.nstates, sys.noutputs
        for i, C in enumerate(sys.stacked.C):
            cons += [self.S[i] >> lower * np.eye(n), C @ self.S[i] == self.Y[i] @ C]
            # For full row rank C_i, C_i S_i = Y_i C_i already gives Y_i >= lambda_min(S_i);
            # the redundant cone would only make the dual degenerate.  Otherwise Y_i has a
            # free part (it acts on outputs that carry noise only) that needs the bound.
            if np.linalg.matrix_rank(C) < p:
                cons.append(self.Y[i] >> lower * np.eye(p))
        return cons

    def _blocks(self, cp, rate, lower) -> list:
        cons = []
        for i in range(self.sys.nmodes):
            # Mode i's LMI depends on row i of the generator only: impose it once per
            # distinct row (repeated identical cones make the problem dual degenerate).
            rows: list[np.ndarray] = []
            for Q in self.vertices:
                if any(np.array_equal(Q[i], r) for r in rows):
                    continue
                rows.append(Q[i])
                # cvxpy's PSD constraint acts on the symmetric part, which is M itself.
                M = lmi_block(cp.bmat, self.S, self.F, self.sys, Q, i, rate)
                cons.append(M << -self.margin * lower * np.eye(M.shape[0]))
        return cons

    def set_design(self, gamma1: float, gamma2: float, gamma3: float) -> None:
        self.gamma1.value, self.s_lo.value, self.s_hi.value = gamma1, 1 / gamma3, 1 / gamma2

    def solution(self, status: str, solver: str, what: str) -> tuple[np.ndarray, ...]:
        """(S, Y, F) of an optimal solve, or InfeasibleError."""
        require_optimal(status, what, solver)
        S, Y, F = values(self.S), values(self.Y), values(self.F)
        if S is None or Y is None or F is None:
            raise InfeasibleError(f"{what}: the solver returned no values", status=status)
        return sym(S), sym(Y), F


def check_variables(checks: Checks, sys: MarkovJumpSystem, S, Y,
                    design: tuple[float, float, float] | None) -> None:
    """S_i > 0, Y_i > 0, C_i S_i = Y_i C_i and (PGC) the eigenvalue bounds on S_i."""
    for i, C in enumerate(sys.stacked.C):
        checks.definite(f"S[{i}] > 0", S[i])
        checks.definite(f"Y[{i}] > 0", Y[i])
        checks.equality(f"C[{i}] S[{i}] = Y[{i}] C[{i}]", np.linalg.norm(C @ S[i] - Y[i] @ C),
                        np.linalg.norm(C) * (np.linalg.norm(S[i]) + np.linalg.norm(Y[i])))
        if design is not None:
            eig = np.linalg.eigvalsh(S[i])
            checks.require(f"lambda_min(S[{i}]) >= 1/gamma3",
                           eig[0] - (1 - FEAS_RTOL) / design[2])
            checks.require(f"lambda_max(S[{i}]) <= 1/gamma2",
                           (1 + FEAS_RTOL) / design[1] - eig[-1])


def check_blocks(checks: Checks, sys: MarkovJumpSystem, vertices: np.ndarray, S, F,
                 design: tuple[float, float, float] | None) -> None:
    """The LMI block of every mode at every vertex, recomputed in numpy."""
    rate = 0.0 if design is None else design[0]
    for v, Q in enumerate(vertices):
        at = f" at generator {v}" if len(vertices) > 1 else ""
        for i in range(sys.nmodes):
            M = lmi_block(np.block, S, F, sys, Q, i, rate)
            if design is None:
                checks.definite(f"LMI block of mode {i}{at} < 0", M, negative=True)
            else:
                # eq. 30 needs only <= 0: the decay rate gamma1 > 0 makes it strict.
                slack = -np.linalg.eigvalsh(M)[-1]
                tol = EIG_RTOL * max(np.linalg.norm(M, 2), np.finfo(float).tiny)
                checks.require(f"LMI block of mode {i}{at} <= 0", slack,
                               -FEAS_RTOL * tol / EIG_RTOL)
