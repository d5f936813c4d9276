r"""Coupled game Riccati equations: H-infinity analysis and state feedback without an SDP.

For a mode-observed MJLS with control ``u`` (input :math:`B_i`, weight :math:`R_i > 0`),
disturbance ``w`` (input :math:`E_i`) and performance output
:math:`z = C_i x + F_i w` (plus the control term :math:`u^T R_i u`), the game of level
:math:`g = \gamma^2`, :math:`\min_u \max_w \|z\|^2 - g \|w\|^2`, has the Riccati operator
(continuous time, :math:`H_i = g I - F_i^T F_i`)

.. math::

    \mathcal{R}(X)_i = A_i^T X_i + X_i A_i + \textstyle\sum_j q_{ij} X_j + C_i^T C_i
    + (X_i E_i + C_i^T F_i) H_i^{-1} (E_i^T X_i + F_i^T C_i) - X_i B_i R_i^{-1} B_i^T X_i

and (discrete time, :math:`\mathcal{E}_i(X) = \sum_j p_{ij} X_j`,
:math:`\bar B_i = [B_i, E_i]`, :math:`S_i = [0, C_i^T F_i]`)

.. math::

    \mathcal{R}(X)_i = C_i^T C_i + A_i^T \mathcal{E}_i(X) A_i - X_i
    - (A_i^T \mathcal{E}_i(X) \bar B_i + S_i) M_i^{-1} (\bar B_i^T \mathcal{E}_i(X) A_i
    + S_i^T),
    \quad M_i = \begin{bmatrix} R_i & 0 \\ 0 & F_i^T F_i - g I \end{bmatrix}
    + \bar B_i^T \mathcal{E}_i(X) \bar B_i ,

the standard completion of squares (Costa, Fragoso and Todorov 2013, ch. 7; Costa,
Fragoso and Marques 2005, ch. 8; Dragan, Morozan and Stoica 2010).  A solution is
*stabilising* when the loop :math:`A_i + B_i K_i + E_i L_i` under the saddle-point
policies :math:`u = K_i x`, :math:`w = L_i x` is mean-square stable; in discrete time the
sign conditions :math:`M_{ww} < 0` and :math:`M_{uu} - M_{uw} M_{ww}^{-1} M_{wu} > 0`
must hold as well (the control does not see the current disturbance).  With control,
the feedthrough :math:`F_i` must be zero (the performance output of the synthesis is
:math:`z = [C_{z,i} x;\ D_{u,i} u]`).

**The recursion** of Lanzon, Feng, Anderson and Rotkowitz (IEEE TAC 53(10), 2008) with
its discrete-time counterpart: from :math:`X_0 = 0` (or any :math:`X_0 \ge 0` below the
stabilising solution with :math:`\mathcal{R}(X_0) \ge 0`, e.g. the solution at a higher
level), :math:`X_{k+1} = X_k + Z_k` where :math:`Z_k` is the stabilising solution of a
Riccati equation with a *sign-definite* quadratic term: the coupled LQ equation of the
loop :math:`A_{k,i} = A_i + B_i K_i + E_i L_i` (policies of :math:`X_k`) with input
:math:`B_i`, state weight :math:`\mathcal{R}(X_k) \ge 0` and control weight :math:`R_i`
(discrete time :math:`R_i + B_i^T \mathcal{E}_i(X_k) B_i`), solved by the
Newton-Kleinman iteration of :func:`mjls.lqr` from :math:`u = 0`, which stabilises that
loop.
Without control it is one coupled Lyapunov equation, and the recursion is Newton's method
(policy iteration of the maximising disturbance).  Dropping the disturbance part of the
quadratic term leaves :math:`\mathcal{R}(X_{k+1}) \ge 0`; the iterates increase
monotonically and converge to the stabilising solution exactly when it exists.

With control, each level is tried first by Newton's method on the whole operator (one
coupled Lyapunov solve a step) from the solution at a nearby level, which is much
cheaper; only a Newton run that does not end on a stabilising, positive semidefinite
solution falls back to the recursion.  Either answer is checked: the loop's exact
mean-square test (``mjls._lyapunov.decide_below``) and :math:`X \ge 0`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .._linalg import sym
from .._lyapunov import DENSE_LIMIT, balanced, decide_below, single_thread
from ..exceptions import InfeasibleError
from ..model import MarkovJumpSystem
from ._newton import NEWTON_FORCING, solve_cost
from ._newton import newton as _newton_kleinman
from ._problem import Problem

#: Relative increment ||Z_k|| / ||X_k|| (Frobenius) at which an iteration has converged.
GAME_TOL = 1e-13

#: Relative residual of the game equations (backward error, as in ``lqr``) accepted.
RESIDUAL_TOL = 1e-13

#: GMRES restarts (of 60 iterations) allowed in a matrix-free step of the recursion.
GAME_RESTARTS = 10

#: GMRES restarts allowed in the steps of Newton's method after the first: a failure there
#: only hands the level to the recursion.
NEWTON_GAME_RESTARTS = 3

#: Relative residual to which each step's LQ equation is solved.
LQ_TOL = 1e-12

#: Steps of the recursion (and, separately, of Newton's method) at one level.
GAME_MAXITER = 80

#: Growth of ||X|| over the first iterate beyond which the iterates count as diverging.
GAME_BLOWUP = 1e14

#: Steps over which the recursion's relative increment ||Z_k|| / ||X_k|| must at least
#: halve (linear convergence at a rate up to about 0.93): where no stabilising solution
#: exists the iterates can grow by a steady few per cent a step for all GAME_MAXITER
#: steps (measured on a discrete-time n = 20, N = 8 plant a little below the optimal
#: level: about 0.05 each step).
GAME_STALL = 10


#: Unknowns N n^2 up to which the cost solves of the game are dense Kronecker solves (one
#: LU), above them matrix-free GMRES: the level tests near the norm drive nearly unstable
#: loops on which GMRES needs many iterations, each with its Python overhead.  The whole
#: hinf_norm(method="riccati") of a random n = 10, N = 4 loop took 1.2 s with dense solves
#: and 3.1 s matrix-free; at n = 10, N = 8 (800 unknowns) dense solves were slower in
#: discrete time (2.9 s against 1.7 s).
COST_DENSE_LIMIT = 500

#: The same limit in continuous time, where a loop near the stability boundary slows the
#: regular splitting's GMRES most: the level tests of a platoon loop with N = 16, n = 8
#: (1024 unknowns) took 0.4 to 3.6 s each with dense solves and 1.7 to 85 s matrix-free,
#: where the last levels near the norm also failed that passed densely (``cost_dense_limit``).
#: Above it GMRES won on the ``lqr`` loop of ``benchmarks/bench_design.py`` at n = 20,
#: N = 4 (1600 unknowns): hinf_norm took 9.6 s with dense solves, 3.7 s matrix-free, and
#: each level near the norm 0.46 s against 0.17 to 0.38 s; a dense LU of N n^2 = 12800
#: unknowns (n = 40, N = 8) would cost 8^3 times that of 1600.
CT_COST_DENSE_LIMIT = 1100

#: Policies kept in a trail (the last ones before a failure).
TRAIL = 3


def cost_dense_limit(discrete: bool) -> int:
    """Unknowns up to which the game's cost solves are dense (COST_DENSE_LIMIT, CT_...)."""
    return COST_DENSE_LIMIT if discrete else CT_COST_DENSE_LIMIT


def mT(stack: np.ndarray) -> np.ndarray:
    return np.swapaxes(stack, -1, -2)


class GameSolution(NamedTuple):
    """A stabilising solution of the game Riccati equations at one level.

    ``X`` (N, n, n), the policies ``K`` (N, m, n) and ``L`` (N, l, n), the number of
    steps and the relative residual of the equations.
    """

    X: np.ndarray
    K: np.ndarray
    L: np.ndarray
    steps: int
    residual: float


class GameProblem:
    """Stacked data of the game: ``A, B, E, C, F, R`` and the generator ``G``.

    ``B`` may have no columns (analysis, then ``R`` is (N, 0, 0)); with control, ``F``
    must be zero.
    """

    def __init__(self, A, B, E, C, F, R, G, discrete: bool) -> None:
        self.A, self.B, self.E, self.C, self.F, self.R = A, B, E, C, F, R
        self.G, self.discrete = G, discrete
        self.N, self.n = A.shape[0], A.shape[1]
        self.m, self.l = B.shape[2], E.shape[2]
        if self.m and np.any(F):
            raise ValueError("with control the feedthrough F must be zero")
        self.CC = sym(mT(C) @ C)
        self.CF = mT(C) @ F
        self.FF = mT(F) @ F

    def coupling(self, X: np.ndarray) -> np.ndarray:
        return np.einsum("ij,jab->iab", self.G, X)

    def policies(self, X: np.ndarray, g: float):
        """(K, L, terms) for X at level g, or None where the sign conditions fail.

        ``terms`` are the terms of R(X) (their sum is the residual, their norms its scale).
        """
        A, B, E = self.A, self.B, self.E
        m, l = self.m, self.l
        EX = self.coupling(X)
        if not self.discrete:
            H = g * np.eye(l) - self.FF
            if not _definite(H):
                return None
            G = mT(E) @ X + mT(self.CF)
            L = np.linalg.solve(H, G)
            K = -np.linalg.solve(self.R, mT(B) @ X) if m else np.zeros((self.N, 0, self.n))
            quad = sym(mT(G) @ L) - (sym(X @ B @ -K) if m else 0.0)
            return K, L, [mT(A) @ X, X @ A, EX, self.CC, quad]
        Bb = np.concatenate([B, E], axis=2)
        M = mT(Bb) @ EX @ Bb
        M[:, :m, :m] += self.R
        M[:, m:, m:] += self.FF - g * np.eye(l)
        Muu, Muw, Mww = M[:, :m, :m], M[:, :m, m:], M[:, m:, m:]
        # u_k cannot see w_k: w maximises for given u (M_ww < 0), then u minimises
        if not _definite(-Mww) or (m and not _definite(
                Muu - Muw @ np.linalg.solve(Mww, mT(Muw)))):
            return None
        rhs = mT(Bb) @ EX @ A
        rhs[:, m:] += mT(self.CF)
        gains = -np.linalg.solve(M, rhs)
        return gains[:, :m], gains[:, m:], [self.CC, mT(A) @ EX @ A, -X, sym(mT(rhs) @ gains)]

    def loop(self, K: np.ndarray, L: np.ndarray) -> np.ndarray:
        return self.A + self.B @ K + self.E @ L

    def stage(self, K: np.ndarray, L: np.ndarray, g: float) -> np.ndarray:
        """Stage weight of the policies: |z|^2 + u'Ru - g|w|^2 as a form in x."""
        Ccl = self.C + self.F @ L
        W = mT(Ccl) @ Ccl - g * mT(L) @ L
        if self.m:
            W = W + mT(K) @ self.R @ K
        return sym(W)

    def stable(self, Acl: np.ndarray) -> bool:
        """Certified mean-square stability of a loop (an undecided test counts as no)."""
        dense = self.N * self.n**2 <= DENSE_LIMIT
        return decide_below(balanced(Acl), self.G, self.discrete, dense,
                            1.0 if self.discrete else 0.0) > 0


def _definite(M: np.ndarray) -> bool:
    """Every matrix of the stack positive definite (Cholesky succeeds)."""
    try:
        np.linalg.cholesky(sym(M))
    except np.linalg.LinAlgError:
        return False
    return True


def _saddle(prob: GameProblem, X: np.ndarray, g: float):
    """(K, L, R(X), relative residual) for the saddle policies of X; None if they fail."""
    found = prob.policies(X, g)
    if found is None:
        return None
    K, L, terms = found
    return (K, L, *_residual(terms))


def _residual(terms: list) -> tuple[np.ndarray, float]:
    total = sym(sum(terms))
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    return total, float(np.linalg.norm(total) / scale) if scale > 0 else 0.0


def _psd_part(W: np.ndarray) -> np.ndarray:
    """The positive semidefinite part of each matrix (the recursion's weight, >= 0 in exact
    arithmetic; rounding may leave eigenvalues of order eps below zero)."""
    w, V = np.linalg.eigh(W)
    return sym((V * np.clip(w, 0.0, None)[:, None, :]) @ mT(V))


def solve_game(prob: GameProblem, g: float, X0: np.ndarray | None = None,
               tol: float = GAME_TOL, trail: list | None = None) -> GameSolution | None:
    """The stabilising solution at level g, or None if none was found.

    ``X0``: a start below the stabilising solution with R(X0) >= 0 (the solution at a
    higher level), default 0.  With control, Newton's method runs first (module docstring).
    ``trail``, if given, receives the policies (K, L) of the recursion's steps whose
    increment was accepted (not certified stabilising: for the caller to test).
    """
    X0 = np.zeros((prob.N, prob.n, prob.n)) if X0 is None else X0
    # Every product here is of n x n blocks: BLAS threads only cost their wake-ups (4x the
    # whole level test at n = 40, N = 8 on a loaded two-core machine, mostly in the
    # threaded dot products of norms of 12800 entries and in stacked eigh).
    with single_thread():
        if prob.m:
            found = newton(prob, g, X0, tol)
            if found is _UNSTABLE_START:
                # The recursion's first step is a cost solve of the same loop (the policies
                # of X0): it would fail the same way, and a stabilising solution needs that
                # loop stable (module docstring).
                return None
            if found is not None:
                return found
        return _recursion(prob, g, X0, tol, [] if trail is None else trail)


def _recursion(prob: GameProblem, g: float, X: np.ndarray, tol: float, trail: list
               ) -> GameSolution | None:
    """The Lanzon-Feng-Anderson-Rotkowitz recursion from X (module docstring)."""
    first, increments = None, []
    with np.errstate(all="ignore"):
        for step in range(1, GAME_MAXITER + 1):
            found = _saddle(prob, X, g)
            if found is None:
                return None
            K, L, W, residual = found
            if not np.isfinite(residual):
                return None
            if residual <= RESIDUAL_TOL and step > 1:
                return _accept(prob, g, X, step - 1)
            Acl = prob.loop(K, L)
            W = _psd_part(W)
            Z = _increment(prob, Acl, X, W)
            if Z is None:
                # the step's own solve can fail at the rounding level of the weight
                return _accept(prob, g, X, step - 1) if residual <= 1e3 * RESIDUAL_TOL \
                    and step > 1 else None
            trail.append((K, L))
            del trail[:-TRAIL]
            X = sym(X + Z)
            size = float(np.linalg.norm(X))
            first = size if first is None else first
            if not np.isfinite(size) or size > GAME_BLOWUP * max(first, 1e-300):
                return None
            increments.append(float(np.linalg.norm(Z)) / size)
            if increments[-1] <= tol:
                return _accept(prob, g, X, step)
            if step > GAME_STALL and increments[-1] > 0.5 * increments[-1 - GAME_STALL]:
                return None
    return None


def _increment(prob: GameProblem, Acl: np.ndarray, X: np.ndarray, W: np.ndarray
               ) -> np.ndarray | None:
    """Z_k: the sign-definite equation of one step (LQ with control, else Lyapunov)."""
    if not prob.m:
        Z = _checked_cost(prob, Acl, W)
        if Z is None:
            return None
        return Z if _semidefinite(Z) else None
    R = prob.R
    if prob.discrete:
        R = sym(R + mT(prob.B) @ prob.coupling(X) @ prob.B)
    sys = MarkovJumpSystem(Acl, prob.B, np.eye(prob.n), prob.G,
                           dt=1.0 if prob.discrete else 0.0)
    lq = Problem(sys, W, R, np.zeros((prob.N, prob.n, prob.m)), 1.0)
    if np.any(X):
        # u = 0 stabilises the loop of the policies of X_k > 0 (module docstring), so
        # Newton-Kleinman needs no start-up sweeps; its first cost solve (of that loop) is
        # the checked, capped one: an unstable loop shows at once that no stabilising
        # solution exists at this level, where an uncapped GMRES would run for minutes.
        first = _checked_cost(prob, Acl, W)
        if first is None or not _semidefinite(first):
            return None
        try:
            return _newton_kleinman(lq, np.zeros((prob.N, prob.m, prob.n)), LQ_TOL,
                                    GAME_MAXITER, NEWTON_FORCING, first, GAME_RESTARTS)[0]
        except (InfeasibleError, np.linalg.LinAlgError):
            # then that loop is not stable: no stabilising solution at this level
            return None
    from ._solver import lqr

    try:
        return sym(np.stack(lqr(sys, W, R).P))
    except (InfeasibleError, ValueError, np.linalg.LinAlgError):
        return None


def _semidefinite(Z: np.ndarray) -> bool:
    """Z >= 0 to rounding.  With the loop stable and the weight W >= 0 the cost is >= 0:
    anything else shows that the loop is not stable, so that no stabilising solution
    exists at this level (a dense solve gives the indefinite cost of an unstable loop)."""
    low = np.linalg.eigvalsh(Z)[:, 0]
    return bool(np.min(low) >= -1e-9 * max(float(np.linalg.norm(Z)), 1e-300))


def _checked_cost(prob: GameProblem, Acl: np.ndarray, W: np.ndarray,
                  restarts: int = GAME_RESTARTS, x0: np.ndarray | None = None
                  ) -> np.ndarray | None:
    """The cost of the loop Acl with stage weight W, or None if the solve does not reach
    a relative residual of 1e-9 within ``restarts`` (matrix-free: GMRES does not converge
    on an unstable loop, and one near the boundary is not worth the iterations).  ``x0``:
    a guess of the cost, the start of a matrix-free solve."""
    Z = solve_cost(Acl, prob.G, prob.discrete, W, restarts, x0=x0,
                   dense_limit=cost_dense_limit(prob.discrete))
    if not np.all(np.isfinite(Z)) or _lyapunov_residual(prob, Acl, Z, W) > 1e-9:
        return None
    return Z


def _lyapunov_residual(prob: GameProblem, Acl: np.ndarray, Z: np.ndarray, W: np.ndarray
                       ) -> float:
    """Relative residual of the cost equation of the loop Acl at Z (see solve_cost)."""
    EZ = prob.coupling(Z)
    terms = [mT(Acl) @ EZ @ Acl, -Z, W] if prob.discrete else [mT(Acl) @ Z, Z @ Acl, EZ, W]
    _, residual = _residual(terms)
    return residual


#: What :func:`newton` returns when the cost solve of the loop of its start fails.
_UNSTABLE_START = object()


def newton(prob: GameProblem, g: float, X: np.ndarray, tol: float):
    """Newton's method on R from X: each step the cost of the current saddle policies.

    Returns the solution, None, or ``_UNSTABLE_START`` if the first step's cost solve (of
    the loop under the policies of X) failed.
    """
    previous = np.inf
    with np.errstate(all="ignore"):
        for step in range(1, GAME_MAXITER + 1):
            found = _saddle(prob, X, g)
            if found is None:
                return None
            K, L, _, residual = found
            # Where it converges (to a solution near the start) the residual falls at
            # every step after the second; a rise shows a level with no solution near
            # (measured at n = 20, N = 8: the iterates then wander for all 9 steps)
            if not np.isfinite(residual) or (step > 2 and residual > previous) or (
                    step > 8 and residual > 0.5 * previous):
                return None
            if residual <= RESIDUAL_TOL and step > 1:
                return _accept(prob, g, X, step)
            previous = residual
            # the cost of the new policies is near the current iterate: GMRES starts there
            new = _checked_cost(prob, prob.loop(K, L), prob.stage(K, L, g),
                                GAME_RESTARTS if step == 1 else NEWTON_GAME_RESTARTS, X)
            if new is None:
                return _UNSTABLE_START if step == 1 else None
            change = float(np.linalg.norm(new - X))
            X = new
            if change <= tol * float(np.linalg.norm(X)):
                return _accept(prob, g, X, step)
    return None


def _accept(prob: GameProblem, g: float, X: np.ndarray, steps: int) -> GameSolution | None:
    """The solution if X >= 0, the sign conditions hold and the loop is MS stable."""
    found = prob.policies(X, g)
    if found is None:
        return None
    K, L, terms = found
    _, residual = _residual(terms)
    low = np.linalg.eigvalsh(X)[:, 0].min()
    if low < -1e-9 * float(np.linalg.norm(X)) or not prob.stable(prob.loop(K, L)):
        return None
    return GameSolution(X, K, L, steps, residual)
