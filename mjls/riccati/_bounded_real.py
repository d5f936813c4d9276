r"""The H-infinity norm by coupled Riccati level tests and bisection (no SDP).

The loop is mean-square stable with norm below :math:`\gamma` exactly when the game
equations of ``_game`` without control have a stabilising solution :math:`P \ge 0` at
:math:`g = \gamma^2` (the bounded real lemma in Riccati form).  The level test is run on
the output :math:`[C_i;\ \sqrt{\epsilon} I]`: the solution :math:`P` at :math:`g` then
makes the bounded real matrix of the *given* loop at the same :math:`g` strictly negative
definite (its Schur complement is :math:`-\epsilon I`), with :math:`P > 0`, which is
checked in floating point with its rounding bounded (:func:`strictly_feasible`) and so
proves :math:`\|\mathcal G\|_\infty < \gamma`.  A level whose test fails or whose check
does not pass is treated as "not above" by the bisection; it proves nothing, and the lower
end of the returned bracket is always the exact gain of an explicit disturbance
(``mjls.hinf.WorstCaseDisturbance``).

The regularisation moves the level test's own norm up by about
:math:`\epsilon \|G_{wx}\|^2 / (2 \gamma^2)` (relative), :math:`G_{wx}` the map from w to
x, so it is kept as small as the check allows: the check sees a margin of about
:math:`\epsilon` only if its rounding bound is not dominated by the matrix's largest
entries or by cancellation, hence its extended precision, its diagonal equilibration and,
in discrete time, the form of the top block without the cancellation of
:math:`A^T \mathcal E(P) A` against :math:`P` near the unit circle.  Where a level's
solution still fails the check, it is refined by one Newton step, then the level is
repeated with a larger :math:`\epsilon`.

The upper value is refined between the highest failed and the lowest passing level,
each solved from the solution at the lowest passing one, until these are
``upper_target`` apart: closer than ``rtol`` requires, so that ``norm`` is accurate
beyond the certified bracket (``UPPER_RTOL``; ``MATRIX_FREE_UPPER_RTOL`` where the levels
near the norm are expensive).  Geometric bisection needs about 27 levels to reach
``UPPER_RTOL``; the refinement instead uses the shape of the
solution near the norm: as :math:`\gamma \downarrow \gamma^*` the worst-case loop
approaches the stability boundary and :math:`P(\gamma)` has a square-root branch point,
:math:`\|P(\gamma)\| \approx a - b \sqrt{\gamma - \gamma^*}` (measured: its
differences shrink by :math:`\sqrt{10}` per decade of :math:`\gamma - \gamma^*`).
Four passing levels determine :math:`a, b, \gamma^*` and the next term's coefficient
(without it, three levels' estimate stays biased towards the upper value: on random loops
with n = 10 to 40 the four-level error was a quarter of it, and the refinement of an
n = 20, N = 8 loop took 15 levels instead of 18); the next level is tried a tenth of
the way from that estimate to the upper value, and once the estimate is within the
target a level just below the upper value closes the bracket (``next_level``).
Where the estimate is not available or falls outside the bracket the step is the
geometric mean.  Every returned upper value is still a level whose solution passed the
strict check.  On a continuous-time loop with n = 10, N = 4 this took 25 levels instead
of 34, and at n = 20, N = 8 19 levels (21 s) instead of 33 (35 s).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np
import scipy.optimize

from .._linalg import readonly, sym
from .._lyapunov import DENSE_LIMIT, balanced, decide_below, single_thread
from ..exceptions import SolverError
from ._game import GameProblem, GameSolution, cost_dense_limit, solve_game
from ._newton import solve_cost

EPS = np.finfo(float).eps

#: Relative regularisation of the level test, eps = REGULARISATION * g0 / g_x with g0 a
#: lower value of the norm and g_x one of the gain from w to x (both squared), so that
#: it moves the level by about that fraction; raised REGULARISATION_STEP-fold (up to
#: REGULARISATION_MAX) at any level whose solution fails the strict check.  It starts
#: small because the smallest eps that passes the check at the levels near the norm is
#: the one that moves the upper value least.
REGULARISATION = 1e-16
REGULARISATION_MAX = 1e-4

#: Newton steps tried from the solution at a higher level where a level test gave up.
NEWTON_STEPS = 4

#: Factor by which the regularisation is raised when a level's check fails.
REGULARISATION_STEP = 10.0

#: Relative width of the bisection's own bracket (its lower end only a failed level test)
#: down to which the upper value is refined whatever ``rtol``: ``norm`` is then accurate
#: to about this, and the certified bracket need only meet ``rtol``.
UPPER_RTOL = 1e-8

#: ``UPPER_RTOL`` where the level tests' cost solves are matrix-free (N n^2 above
#: ``_game.cost_dense_limit``).  The levels within about 1e-6 of the norm drive a loop
#: so near the stability boundary that each of their GMRES solves takes thousands of
#: matvecs: on the ``lqr`` loop of ``benchmarks/bench_design.py`` at n = 40, N = 8
#: (continuous time) the four levels below 3e-7 took 14 of the 26 s of level tests.
#: 1e-6 still leaves ``norm`` ten times inside the verification tolerance of the
#: syntheses (``mjls.norm_synthesis.NORM_RTOL``).
MATRIX_FREE_UPPER_RTOL = 1e-6

#: Smallest relative width of the bisection's own bracket tried before giving up.
BISECTION_FLOOR = 1e-15

#: Regularisation of the balancing Gramians relative to their trace (bounds the condition
#: number of the balancing transformation on non-minimal loops).
BALANCING_FLOOR = 1e-6

#: Lower value without feedback, relative to max ||C_i|| ||E_i|| + ||F_i||, below which the
#: disturbance counts as not reaching the output.
ZERO_GAIN = 1e-13

#: Relative level (to max ||C_i|| ||E_i|| + ||F_i||) first tried as the upper value of a
#: norm that is zero to rounding.
ZERO_LEVEL = 1e-8

#: Factor between trial levels while no upper level has been found.
GROWTH = 4.0

#: Fraction of the way from the estimated norm to the upper value at which the next level
#: of the refinement is tried (``next_level``).
TURNING_STEP = 0.1


class Bracket(NamedTuple):
    """Certified ends (gamma, not squared), the certificate P and the worst policies."""

    lower: float
    upper: float
    P: np.ndarray
    direction: object
    levels: int


def level_problem(A, E, C, F, G, discrete, eps):
    """The level test's game: output [C_i; sqrt(eps) I], no control."""
    N, n = A.shape[0], A.shape[1]
    Creg = np.concatenate([C, np.broadcast_to(math.sqrt(eps) * np.eye(n), (N, n, n))], axis=1)
    Freg = np.concatenate([F, np.zeros((N, n, E.shape[2]))], axis=1)
    return GameProblem(A, np.zeros((N, n, 0)), E, Creg, Freg, np.zeros((N, 0, 0)), G, discrete)


def strictly_feasible(P: np.ndarray, g: float, data, discrete: bool) -> bool:
    """P_i > 0 and the bounded real matrices at level g < 0, rounding of their evaluation
    and eigenvalues bounded.

    The matrices are those of ``mjls.hinf.brl_blocks``, evaluated mode by mode in extended
    precision (``numpy.longdouble``, the same as double where the platform has no wider
    type; ``_wide_blocks``), so that a failing mode ends the check before the others cost
    anything; each entry is a sum of at most k products, so its rounding is at most
    gamma_k (of that precision) times the same expression in absolute values (Higham 2002,
    ch. 3), which can exceed the matrix itself by orders of magnitude on a non-normal loop.
    That expression, a sum of nonnegative terms, is evaluated in double precision: its
    own rounding is at most gamma_k of double relative (no cancellation), covered by the
    factor 1 + k eps.  Rounding to double adds ``eps/2`` relative per entry, and the
    symmetric eigenvalue solver at most ``4 d eps ||M||_F`` for a matrix of size d (LAPACK
    Users' Guide, section 4.7).  All bounds are taken after the congruence D M D with D
    the powers of two nearest ``|M_jj|^-1/2`` (exact in floating point, and definiteness
    is invariant under it): a bound relative to the norm of M itself would be dominated
    by its largest block, g I or the fast modes' terms, and miss the small margin (about
    the regularisation) that a graded matrix has in its small entries.
    """
    E, C = data[1], data[2]
    N, n, l = E.shape
    k = 3 * n + 2 * N + C.shape[1] + l + 5
    wide = np.finfo(np.longdouble).eps
    gamma_k = k * wide / (1 - k * wide)
    exact = [np.asarray(x, dtype=np.longdouble) for x in (P, *data)]
    with np.errstate(all="ignore"):
        bounds = _abs_blocks(P, g, *data, discrete)
        for i, M in enumerate(_wide_blocks(exact[0], g, *exact[1:], discrete)):
            d = _equilibration(M.astype(float))
            M = (d[:, None] * M * d).astype(float)
            B = d[:, None] * bounds[i] * d
            pad = (float(gamma_k) * np.linalg.norm(B) * (1 + k * EPS) * (1 + EPS)
                   + (4 * (n + l) + 1) * EPS * np.linalg.norm(M))
            if not (np.isfinite(pad) and np.linalg.eigvalsh(sym(M))[-1] + pad < 0):
                return False
            d = _equilibration(P[i])
            Pi = d[:, None] * P[i] * d
            if not np.linalg.eigvalsh(Pi)[0] > 4 * n * EPS * np.linalg.norm(Pi):
                return False
    return True


def _equilibration(M: np.ndarray) -> np.ndarray:
    """Powers of two d_j nearest |M_jj|^-1/2 (1 where M_jj is zero or not finite)."""
    diag = np.abs(np.diag(M))
    with np.errstate(divide="ignore", invalid="ignore"):
        exponent = np.where((diag > 0) & np.isfinite(diag), -0.5 * np.log2(diag), 0.0)
    return np.ldexp(1.0, np.clip(np.round(exponent), -480, 480).astype(int))


def _abs_blocks(P, g, A, E, C, F, G, discrete):
    """The bounded real matrices with every term in absolute value (rounding bounds)."""
    aP, aA, aE, aC, aF = np.abs(P), np.abs(A), np.abs(E), np.abs(C), np.abs(F)
    aEP = np.einsum("ij,jab->iab", np.abs(G), aP)
    CtF, FtF = mT(aC) @ aF, mT(aF) @ aF + g * np.eye(E.shape[2])
    if discrete:
        aD, aK = np.abs(_step(A)), np.abs(_shifted(G))
        aKP = np.einsum("ij,jab->iab", aK, aP)
        top = mT(aD) @ aEP @ aD + mT(aD) @ aEP + aEP @ aD + aKP + mT(aC) @ aC
        off = mT(aA) @ aEP @ aE + CtF
        bottom = mT(aE) @ aEP @ aE + FtF
    else:
        top = mT(aA) @ aP + aP @ aA + aEP + mT(aC) @ aC
        off = aP @ aE + CtF
        bottom = np.broadcast_to(FtF, (A.shape[0], *FtF.shape[-2:]))
    return [np.block([[t, o], [o.T, b]]) for t, o, b in zip(top, off, bottom, strict=True)]


def _step(A: np.ndarray) -> np.ndarray:
    """D_i = A_i - I: exact for diagonal entries in [1/2, 2] (Sterbenz), else one more
    rounding, which the operation count of ``strictly_feasible`` includes."""
    return A - np.eye(A.shape[1], dtype=A.dtype)


def _shifted(G: np.ndarray) -> np.ndarray:
    """The transition matrix minus I (its rounding counted like that of ``_step``)."""
    return G - np.eye(G.shape[0], dtype=G.dtype)


def _wide_blocks(P, g, A, E, C, F, G, discrete):
    """The bounded real matrices of ``mjls.hinf.brl_blocks``, one mode at a time.

    In discrete time the top block A_i' E_i(P) A_i - P_i + C_i' C_i is evaluated as
    D' E(P) D + D' E(P) + E(P) D + sum_j (p_ij - delta_ij) P_j + C' C with D = A - I:
    near the unit circle the terms A' E(P) A and P nearly cancel (by the factor
    1 - rho^2), and their rounding would swamp the margin; in this form there is nothing
    to cancel.
    """
    EP = np.einsum("ij,jab->iab", G, P)
    KP = np.einsum("ij,jab->iab", _shifted(G), P) if discrete else None
    eye = np.eye(E.shape[2], dtype=P.dtype)
    for i in range(A.shape[0]):
        Ai, Ei, Ci, Fi, EPi = A[i], E[i], C[i], F[i], EP[i]
        if discrete:
            D = _step(Ai)
            top = D.T @ EPi @ D + D.T @ EPi + EPi @ D + KP[i] + Ci.T @ Ci
            off = Ai.T @ EPi @ Ei + Ci.T @ Fi
            bottom = Ei.T @ EPi @ Ei + Fi.T @ Fi - g * eye
        else:
            top = Ai.T @ P[i] + P[i] @ Ai + EPi + Ci.T @ Ci
            off = P[i] @ Ei + Ci.T @ Fi
            bottom = Fi.T @ Fi - g * eye
        yield np.block([[top, off], [off.T, bottom]])


def mT(stack: np.ndarray) -> np.ndarray:
    return np.swapaxes(stack, -1, -2)


class _LevelTest:
    """The regularised level test and its strict check, ``(found, ok) = test(gamma, X0)``.

    A solution that fails the check needs a stronger regularisation to be strict in
    floating point (its margin is about eps): it is polished by a Newton step, then eps
    raised for this level and the test repeated from the solution found (below the new
    solution, which only grows with eps, and with R(X) >= 0 there: the raise adds
    (eps' - eps) I to the residual).  A level starts from the eps of the last level
    that passed (nearby levels need about the same); a raise that ends in a failed level
    is dropped, since it moves the regularised norm up, and with it the lowest level that
    can pass.  ``levels`` counts the level tests run.
    """

    def __init__(self, data, discrete: bool, eps: float, cap: float) -> None:
        self.data, self.discrete = data, discrete
        self.eps, self.cap = eps, cap
        self.levels = 0

    def __call__(self, gamma: float, X0, trail=None) -> tuple[GameSolution | None, bool]:
        # one BLAS thread for the small products of the whole test (see ``solve_game``)
        with single_thread():
            return self._test(gamma, X0, trail)

    def _test(self, gamma: float, X0, trail) -> tuple[GameSolution | None, bool]:
        g, local = gamma**2, self.eps
        while True:
            self.levels += 1
            prob = level_problem(*self.data, self.discrete, local)
            found = solve_game(prob, g, X0, trail=trail)
            ok = found is not None and strictly_feasible(found.X, g, self.data, self.discrete)
            if not ok and (found is not None or X0 is not None):
                # polish the solution, or (near the upper value found so far) try Newton
                # from the solution at that higher level where the test gave up
                start = found.X if found is not None else X0
                candidate = _newton_candidate(prob, g, start, 1 if found is not None
                                              else NEWTON_STEPS)
                if candidate is not None and strictly_feasible(candidate.X, g, self.data,
                                                               self.discrete):
                    found, ok = candidate, True
            if ok or found is None or local >= self.cap:
                self.eps = local if ok else self.eps
                return found, ok
            # The solution only grows with eps and R(X) grows by the raise itself, so the
            # solution found is a valid start below the next one: a step or two from it
            # instead of a whole solve (the class docstring).
            X0, local = found.X, local * REGULARISATION_STEP


def bounded_real_bracket(A, E, C, F, G, discrete: bool, rtol: float, lower: float,
                         lower_value, state_gain: float) -> Bracket:
    """Bracket [lower, upper] of the norm with (upper - lower) <= rtol * upper.

    ``lower`` is a certified lower value to start from (> 0); ``lower_value(L, enough)``
    returns a WorstCaseDisturbance for the policies ``L`` (its ``gain`` an exact lower
    value; its search may stop at a gain of ``enough``); ``state_gain`` a lower value
    of the gain from w to x, which sets the regularisation (its effect on the level is
    about REGULARISATION relative).  Raises SolverError when the bracket cannot be
    narrowed to ``rtol``.
    """
    dense = A.shape[0] * A.shape[1] ** 2 <= DENSE_LIMIT

    def stable(L) -> bool:
        return decide_below(balanced(A + E @ L), G, discrete, dense,
                            1.0 if discrete else 0.0) > 0

    size = lower**2 / max(state_gain, 1e-300) ** 2
    certified = _LevelTest((A, E, C, F, G), discrete, REGULARISATION * size,
                           REGULARISATION_MAX * size)
    floor = float(max(np.linalg.norm(Fi, 2) for Fi in F)) if F.size else 0.0
    below = max(lower, floor)
    gamma = max(below * (1 + 1e-3), below + 1e-300) * GROWTH
    best = None
    for _ in range(80):
        best, ok = certified(gamma, None)
        if ok:
            break
        below, gamma, best = gamma, gamma * GROWTH, None
    if best is None:
        raise SolverError("no level at which the coupled Riccati equation has a certified "
                          "stabilising solution was found", solver="riccati",
                          status="no upper level")
    upper, passes = gamma, [(gamma, float(np.linalg.norm(best.X)))]
    target = upper_target(rtol, A.shape[0], A.shape[1], discrete)
    # far above the norm the scaled gains of the lower value gain little: not tried
    direction = lower_value(best.L, 0.0)
    trail, gap = [], math.inf
    while True:
        while upper - below > target * upper:
            mid = next_level(below, upper, passes, target)
            if not below < mid < upper:
                break
            attempt: list = []
            found, ok = certified(mid, best.X, attempt)
            if not ok:
                # a level that fails at once (sign conditions) leaves no policies: the
                # trail of the next failed level above is kept for the lower value
                below, trail = mid, attempt or trail
            else:
                upper, best = mid, found
                passes.append((mid, float(np.linalg.norm(found.X))))
        # The policies of the highest failed level drive a loop near the stability
        # boundary: their excitation gives the tight lower value (module docstring).
        for L in [best.L, *[L for _, L in reversed(trail) if stable(L)][:1]]:
            candidate = lower_value(L, (1 - rtol) * upper)
            direction = candidate if candidate.gain > direction.gain else direction
        if upper - direction.gain <= rtol * upper:
            return Bracket(direction.gain, upper, best.X, direction, certified.levels)
        gap, previous = upper - direction.gain, gap
        # A round that does not narrow the gap by a tenth will not reach rtol either.
        if target <= BISECTION_FLOOR or gap > 0.9 * previous:
            raise SolverError(
                f"the H-infinity bracket [{direction.gain:.10g}, {upper:.10g}] (scaled) is "
                f"wider than rtol = {rtol:.1e}, and refining the upper value no longer "
                "narrows it (the explicit disturbances of the lower value are not tight "
                "enough here); pass a larger rtol, or method='lmi'", solver="riccati",
                status="rtol not met")
        target /= 64


def upper_target(rtol: float, N: int, n: int, discrete: bool) -> float:
    """Relative width of the bisection's own bracket to which the upper value is refined
    first: rtol / 8, at most ``UPPER_RTOL``, or ``MATRIX_FREE_UPPER_RTOL`` where the cost
    solves of the level tests are matrix-free."""
    matrix_free = N * n**2 > cost_dense_limit(discrete)
    return min(rtol / 8, MATRIX_FREE_UPPER_RTOL if matrix_free else UPPER_RTOL)


def _newton_candidate(prob: GameProblem, g: float, X: np.ndarray, steps: int
                      ) -> GameSolution | None:
    """``steps`` Newton steps on the level test's equation from X, whatever the stopping
    rules of ``_game`` would say (None if a step cannot be taken).

    The level test stops at a relative residual of ``_game.RESIDUAL_TOL`` and then asks
    the exact test for the stability of the worst-case loop; near the norm, or near the
    stability boundary, the error that residual leaves in P (times the inverse margin of
    that loop) can exceed the loop's margin and the check's, about eps.  A Newton step
    is limited only by the rounding of one coupled Lyapunov solve, and the strict check,
    which proves stability and the level by itself, decides about the result.
    """
    with np.errstate(all="ignore"):
        for _ in range(steps):
            found = prob.policies(X, g)
            if found is None:
                return None
            K, L, _ = found
            X = sym(solve_cost(prob.loop(K, L), prob.G, prob.discrete, prob.stage(K, L, g),
                               dense_limit=cost_dense_limit(prob.discrete)))
            if not np.all(np.isfinite(X)):
                return None
        found = prob.policies(X, g)
    return None if found is None else GameSolution(X, found[0], found[1], steps, math.nan)


def next_level(below: float, upper: float, passes: list, target: float) -> float:
    """The next level of the upper value's refinement (module docstring): just above the
    turning point estimated from the lowest passing levels, else the geometric mean.

    Near the norm the solution has a square-root branch point, ||P(gamma)|| = a - b
    sqrt(gamma - gamma*) + c (gamma - gamma*) + ...; four passing levels give a, b, c and
    gamma* (three, without the linear term, while there are only three or the four-point
    fit has no root).  The level tried is a tenth of the way from gamma* to ``upper`` (at
    least ``target`` relative below it): a pass moves ``upper`` close to gamma* and
    sharpens the next estimate, a failure lifts ``below`` to within the estimate's error.
    """
    bisect = math.sqrt(below * upper)
    lowest = sorted(passes, reverse=True)[-4:]
    sizes = [s for _, s in lowest]
    if len(lowest) < 3 or not all(np.diff(sizes) > 0):
        return bisect
    turning = None
    if len(lowest) == 4:
        turning = _branch_point(below, lowest, target * upper)
    if turning is None:
        turning = _branch_point(below, lowest[-3:], target * upper)
    if turning is None:
        return bisect
    return min(turning + TURNING_STEP * (upper - turning), upper * (1 - 0.9 * target))


def _branch_point(below: float, points: list, xtol: float) -> float | None:
    """gamma* in (below, lowest level) at which the sizes fit a - b sqrt(gamma - gamma*)
    (+ c (gamma - gamma*) with four points) exactly, the root nearest the lowest level;
    None without one.

    The fit is exact where the columns 1, sqrt(u - gamma*), (u - gamma*) and the sizes
    are linearly dependent: the determinant of that (column-scaled) matrix vanishes.  On
    loops with n = 10 to 40 the four-point estimate's error was a quarter of the
    three-point one's, which is biased towards the upper value far from the norm.
    """
    u = np.array([p[0] for p in points])
    s = np.array([p[1] for p in points])
    top = float(u.min())
    if not below < top:
        return None

    def mismatch(c: float) -> float:
        d = u - c
        M = np.column_stack([*[np.ones_like(u), np.sqrt(d), d][:len(u) - 1], s])
        return float(np.linalg.det(M / np.linalg.norm(M, axis=0)))

    # from the lowest level down: the first sign change is the root nearest to it
    grid = top - (top - below) * np.logspace(-12, 0, 121)
    values = [mismatch(c) for c in grid]
    for k in range(len(grid) - 1):
        if values[k] * values[k + 1] < 0:
            return scipy.optimize.brentq(mismatch, grid[k + 1], grid[k], xtol=xtol)
    return None


def riccati_certificate(A, E, C, F, G, discrete: bool, rtol: float) -> dict:
    """The fields of ``mjls.HinfCertificate`` for a mean-square stable loop (no SDP).

    The data are conditioned first (the norm depends on none of it): time scaled by the
    size of the modes and rates (continuous time), states balanced (``balancing``), and
    z scaled by 1/gamma0, gamma0 the exact gain of a disturbance without feedback.
    """
    from ..hinf import balancing, best_disturbance, disturbance_gain

    start = time.perf_counter()
    N, n, l = E.shape
    if not (np.any(E) and np.any(C)):
        # w reaches z only through F: the norm is the largest ||F_i|| exactly.
        value = float(max(np.linalg.norm(Fi, 2) for Fi in F)) if F.size else 0.0
        return dict(norm=value, bracket=(value, value), P=None, direction=None,
                    optimum=value, backoff=0.0, verified=True, status="exact",
                    solver="riccati", solve_time=time.perf_counter() - start)
    tau = 1.0
    if not discrete:
        tau = float(max(np.linalg.norm(Ai, 2) for Ai in A)) + float(np.abs(np.diag(G)).max())
    A, E, G = A / tau, E / tau, G / tau
    # magnitudes: the norm scales with max|C| max|E| (F is scaled with them)
    e_size, c_size = float(np.abs(E).max()), float(np.abs(C).max())
    E, C, F = E / e_size, C / c_size, F / (e_size * c_size)
    T = balancing(A, E, C, G, discrete, BALANCING_FLOOR)
    Ti = np.linalg.inv(T)
    given = (A, E, C)
    A, E, C = Ti @ A @ T, Ti @ E, C @ T
    gamma0 = best_disturbance(A, E, C, F, G, np.zeros((N, l, n)), discrete).gain
    size = max(np.linalg.norm(Ci, 2) * np.linalg.norm(Ei, 2) + np.linalg.norm(Fi, 2)
               for Ci, Ei, Fi in zip(C, E, F, strict=True))
    eye = np.broadcast_to(np.eye(n), (N, n, n))
    state_gain = best_disturbance(A, E, eye, np.zeros((N, n, l)), G, np.zeros((N, l, n)),
                                   discrete).gain
    if not gamma0 > ZERO_GAIN * size:
        # w reaches z at most at the rounding level: only an upper value can be certified.
        upper, P = _small_upper(A, E, C, F, G, discrete, size, state_gain)
        magnitude = e_size * c_size
        return dict(norm=upper * magnitude, bracket=(0.0, upper * magnitude),
                    P=[readonly(sym(Ti.T @ Pi @ Ti) * c_size**2 / tau) for Pi in P],
                    direction=None, optimum=0.0, backoff=0.0, verified=False,
                    status="zero to rounding: upper value only", solver="riccati",
                    solve_time=time.perf_counter() - start)
    scale = 1.0 / (gamma0 * e_size * c_size)
    C, F = C / gamma0, F / gamma0

    evaluated: dict = {}

    def lower_value(L, enough=math.inf):
        # the bisection may hand the same policies back (an unchanged best level)
        key = L.tobytes()
        if key not in evaluated or (evaluated[key][0].gain < enough
                                    and evaluated[key][1] < enough):
            d = best_disturbance(A, E, C, F, G, L, discrete, enough=enough)
            # the same signal on the data before the state similarity, whose rounding
            # moves a pole near the boundary and so the norm (``disturbance_gain``)
            moved = d._replace(feedback=d.feedback @ Ti)
            exact = disturbance_gain(given[0], given[1], given[2] / gamma0, F, G, moved,
                                     discrete) if d.gain > 0 else 0.0
            evaluated[key] = (d._replace(gain=min(d.gain, exact)), enough)
        return evaluated[key][0]

    found = bounded_real_bracket(A, E, C, F, G, discrete, rtol, 1.0, lower_value, state_gain)
    if not found.lower < found.upper:
        # The upper value is proven strict, so a lower value at or above it carries a
        # rounding error at least that large: neither end can be trusted to rtol.
        raise SolverError(
            f"the lower value {found.lower:.12g} of the H-infinity bracket (scaled) is not "
            f"below its certified upper value {found.upper:.12g}: the explicit disturbance's "
            "gain is not accurate enough on this loop; try method='lmi'",
            solver="riccati", status="lower value inaccurate")
    d = found.direction
    direction = d._replace(feedback=readonly(d.feedback @ Ti), gain=d.gain / scale,
                           decay=None if d.decay is None else d.decay * tau)
    upper = found.upper / scale
    lower = found.lower / scale
    # P = T^-T P~ T^-1 / (tau s_z^2), s_z = 1 / (max|C| gamma0) the output scaling
    output_scale = 1.0 / (gamma0 * c_size)
    P = [readonly(sym(Ti.T @ Pi @ Ti) / (tau * output_scale**2)) for Pi in found.P]
    return dict(norm=upper, bracket=(lower, upper), P=P, direction=direction,
                optimum=upper, backoff=0.0, verified=bool(upper - lower <= rtol * upper),
                status=f"certified ({found.levels} levels)", solver="riccati",
                solve_time=time.perf_counter() - start)


def _small_upper(A, E, C, F, G, discrete, size, state_gain):
    """A certified upper value of a norm that is zero to rounding: the smallest level
    ZERO_LEVEL * size * 10^k at which the level test passes the strict check."""
    floor = float(max(np.linalg.norm(Fi, 2) for Fi in F)) if F.size else 0.0
    gamma = max(ZERO_LEVEL * size, 2 * floor)
    # eps relative to the size of the loop, not to the (tiny) level: the check's margin
    scale = size**2 / max(state_gain, 1e-300) ** 2
    test = _LevelTest((A, E, C, F, G), discrete, REGULARISATION * scale,
                      REGULARISATION_MAX * scale)
    for _ in range(12):
        found, ok = test(gamma, None)
        if ok:
            return gamma, found.X
        gamma *= 10
    raise SolverError("no certified upper value of a norm that is zero to rounding",
                      solver="riccati", status="no upper level")
