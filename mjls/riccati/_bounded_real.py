r"""The H-infinity norm by coupled Riccati level tests and bisection (no SDP).

The loop is mean-square stable with norm below :math:`\gamma` exactly when the game
equations of ``_game`` without control have a stabilising solution :math:`P \ge 0` at
:math:`g = \gamma^2` (the bounded real lemma in Riccati form).  The level test is run on
the output :math:`[C_i;\ \sqrt{\epsilon} I]`: the solution :math:`P` at :math:`g` then
makes the bounded real matrix of the *given* loop at the same :math:`g` strictly negative
definite (its Schur complement is :math:`-\epsilon I`), with :math:`P > 0`, which is
checked in floating point (``mjls.hinf._check_brl``) and so proves
:math:`\|\mathcal G\|_\infty < \gamma`.  A level whose test fails or whose check does not
pass is treated as "not above" by the bisection; it proves nothing, and the lower end of
the returned bracket is always the exact gain of an explicit disturbance
(``mjls.hinf.WorstCaseDisturbance``).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from .._linalg import readonly, sym
from .._lyapunov import DENSE_LIMIT, balanced, decide_below
from ..exceptions import SolverError
from ._game import GameProblem, GameSolution, solve_game

EPS = np.finfo(float).eps

#: Relative regularisation of the level test, eps = REGULARISATION * g0 / g_x with g0 a
#: lower value of the norm and g_x one of the gain from w to x (both squared), so that
#: it moves the level by about that fraction; raised 100-fold (up to REGULARISATION_MAX)
#: while the first level's check fails.
REGULARISATION = 1e-11
REGULARISATION_MAX = 1e-4

#: Relative width of the bisection's own bracket (its lower end only a failed level test)
#: down to which the upper value is refined whatever ``rtol``: ``norm`` is then accurate
#: to about this, and the certified bracket need only meet ``rtol``.
UPPER_RTOL = 1e-8

#: Smallest relative width of the bisection's own bracket tried before giving up.
BISECTION_FLOOR = 1e-15

#: Regularisation of the balancing Gramians relative to their trace (bounds the condition
#: number of the balancing transformation on non-minimal loops).
BALANCING_FLOOR = 1e-4

#: Lower value without feedback, relative to max ||C_i|| ||E_i|| + ||F_i||, below which the
#: disturbance counts as not reaching the output.
ZERO_GAIN = 1e-13

#: Relative level (to max ||C_i|| ||E_i|| + ||F_i||) first tried as the upper value of a
#: norm that is zero to rounding.
ZERO_LEVEL = 1e-8

#: Factor between trial levels while no upper level has been found.
GROWTH = 4.0


class Bracket(NamedTuple):
    """Certified ends (gamma, not squared), the certificate P and the worst policies."""

    lower: float
    upper: float
    P: np.ndarray
    direction: object
    levels: int


def _problem(A, E, C, F, G, discrete, eps):
    """The level test's game: output [C_i; sqrt(eps) I], no control."""
    N, n = A.shape[0], A.shape[1]
    Creg = np.concatenate([C, np.broadcast_to(math.sqrt(eps) * np.eye(n), (N, n, n))], axis=1)
    Freg = np.concatenate([F, np.zeros((N, n, E.shape[2]))], axis=1)
    return GameProblem(A, np.zeros((N, n, 0)), E, Creg, Freg, np.zeros((N, 0, 0)), G, discrete)


def strictly_feasible(P: np.ndarray, g: float, data, discrete: bool) -> bool:
    """P_i > 0 and the bounded real matrices at level g < 0, rounding of their evaluation
    and eigenvalues bounded.

    The matrices are those of ``mjls.hinf._brl_blocks``; each entry is a sum of at most k
    products, so its rounding is at most gamma_k times the same expression in absolute
    values (Higham 2002, ch. 3); the symmetric eigenvalue solver adds at most
    ``4 d eps ||M||_F`` for a matrix of size d (LAPACK Users' Guide, section 4.7).
    """
    from ..hinf import brl_blocks

    E, C = data[1], data[2]
    N, n, l = E.shape
    k = 3 * n + N + C.shape[1] + l + 3
    gamma_k = k * EPS / (1 - k * EPS)
    with np.errstate(all="ignore"):
        for i, (M, B) in enumerate(zip(brl_blocks(P, g, *data, discrete, np.block),
                                       _abs_blocks(P, g, *data, discrete), strict=True)):
            pad = gamma_k * np.linalg.norm(B) + 4 * (n + l) * EPS * np.linalg.norm(M)
            if not (np.isfinite(pad) and np.linalg.eigvalsh(sym(M))[-1] + pad < 0):
                return False
            if not np.linalg.eigvalsh(P[i])[0] > 4 * n * EPS * np.linalg.norm(P[i]):
                return False
    return True


def _abs_blocks(P, g, A, E, C, F, G, discrete):
    """The bounded real matrices with every term in absolute value (rounding bounds)."""
    aP, aA, aE, aC, aF = np.abs(P), np.abs(A), np.abs(E), np.abs(C), np.abs(F)
    aEP = np.einsum("ij,jab->iab", np.abs(G), aP)
    CtF, FtF = mT(aC) @ aF, mT(aF) @ aF + g * np.eye(E.shape[2])
    if discrete:
        top = mT(aA) @ aEP @ aA + aP + mT(aC) @ aC
        off = mT(aA) @ aEP @ aE + CtF
        bottom = mT(aE) @ aEP @ aE + FtF
    else:
        top = mT(aA) @ aP + aP @ aA + aEP + mT(aC) @ aC
        off = aP @ aE + CtF
        bottom = np.broadcast_to(FtF, (A.shape[0], *FtF.shape[-2:]))
    return [np.block([[t, o], [o.T, b]]) for t, o, b in zip(top, off, bottom, strict=True)]


def mT(stack: np.ndarray) -> np.ndarray:
    return np.swapaxes(stack, -1, -2)


def bounded_real_bracket(A, E, C, F, G, discrete: bool, rtol: float, lower: float,
                         lower_value, state_gain: float) -> Bracket:
    """Bracket [lower, upper] of the norm with (upper - lower) <= rtol * upper.

    ``lower`` is a certified lower value to start from (> 0); ``lower_value(L)``
    returns a WorstCaseDisturbance for the policies ``L`` (its ``gain`` an exact lower
    value); ``state_gain`` a lower value of the gain from w to x, which sets the
    regularisation (its effect on the level is about REGULARISATION relative).  Raises
    SolverError when the bracket cannot be narrowed to ``rtol``.
    """
    dense = A.shape[0] * A.shape[1] ** 2 <= DENSE_LIMIT

    def stable(L) -> bool:
        return decide_below(balanced(A + E @ L), G, discrete, dense,
                            1.0 if discrete else 0.0) > 0

    data = (A, E, C, F, G)
    size = lower**2 / max(state_gain, 1e-300) ** 2
    eps = REGULARISATION * size
    floor = float(max(np.linalg.norm(Fi, 2) for Fi in F)) if F.size else 0.0
    below = max(lower, floor)
    levels = 0

    def certified(gamma: float, X0, trail=None) -> tuple[GameSolution | None, bool]:
        """The level test at gamma and whether its solution passed the strict check."""
        nonlocal levels
        levels += 1
        found = solve_game(_problem(A, E, C, F, G, discrete, eps), gamma**2, X0,
                           trail=trail)
        return found, found is not None and strictly_feasible(found.X, gamma**2, data,
                                                              discrete)

    gamma = max(below * (1 + 1e-3), below + 1e-300) * GROWTH
    best = None
    for _ in range(80):
        best, ok = certified(gamma, None)
        # A solution that fails the check needs a stronger regularisation to be strict in
        # floating point (its margin is about eps).
        while best is not None and not ok and eps < REGULARISATION_MAX * size:
            eps *= 100
            best, ok = certified(gamma, None)
        if ok:
            break
        below, gamma, best = gamma, gamma * GROWTH, None
    if best is None:
        raise SolverError("no level at which the coupled Riccati equation has a certified "
                          "stabilising solution was found", solver="riccati",
                          status="no upper level")
    upper = gamma
    target = min(rtol / 8, UPPER_RTOL)
    direction = lower_value(best.L)
    trail: list = []
    gap = math.inf
    while True:
        while upper - below > target * upper:
            mid = math.sqrt(below * upper)
            if not below < mid < upper:
                break
            attempt: list = []
            found, ok = certified(mid, best.X, attempt)
            if not ok:
                below, trail = mid, attempt
            else:
                upper, best = mid, found
        # The policies of the highest failed level drive a loop near the stability
        # boundary: their excitation gives the tight lower value (module docstring).
        for L in [best.L, *[L for _, L in reversed(trail) if stable(L)][:1]]:
            candidate = lower_value(L)
            direction = candidate if candidate.gain > direction.gain else direction
        if upper - direction.gain <= rtol * upper:
            return Bracket(direction.gain, upper, best.X, direction, levels)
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


def riccati_certificate(A, E, C, F, G, discrete: bool, rtol: float) -> dict:
    """The fields of ``mjls.HinfCertificate`` for a mean-square stable loop (no SDP).

    The data are conditioned first (the norm depends on none of it): time scaled by the
    size of the modes and rates (continuous time), states balanced (``balancing``), and
    z scaled by 1/gamma0, gamma0 the exact gain of a disturbance without feedback.
    """
    from ..hinf import balancing, best_disturbance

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

    def lower_value(L):
        # the bisection may hand the same policies back (an unchanged best level)
        key = L.tobytes()
        if key not in evaluated:
            evaluated[key] = best_disturbance(A, E, C, F, G, L, discrete)
        return evaluated[key]

    found = bounded_real_bracket(A, E, C, F, G, discrete, rtol, 1.0, lower_value, state_gain)
    d = found.direction
    direction = d._replace(feedback=readonly(d.feedback @ Ti), gain=d.gain / scale,
                           decay=None if d.decay is None else d.decay * tau)
    upper = found.upper / scale
    lower = min(found.lower / scale, upper)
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
    for _ in range(12):
        # relative to the size of the loop, not to the (tiny) level: the check's margin
        eps = REGULARISATION * size**2 / max(state_gain, 1e-300) ** 2
        found = solve_game(_problem(A, E, C, F, G, discrete, eps), gamma**2)
        if found is not None and strictly_feasible(found.X, gamma**2, (A, E, C, F, G),
                                                   discrete):
            return gamma, found.X
        gamma *= 10
    raise SolverError("no certified upper value of a norm that is zero to rounding",
                      solver="riccati", status="no upper level")
