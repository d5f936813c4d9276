r"""H-infinity state feedback by the coupled game Riccati equations and bisection on gamma.

For :math:`\dot x = A_i x + B_i u + E_i w` (or :math:`x_{k+1} = \dots`), mode observed,
and :math:`z = [C_{z,i} x;\ D_{u,i} u]`, the level :math:`\gamma` is achievable by a
mode-dependent state feedback exactly when the game equations of ``_game`` (state weight
:math:`C_z^T C_z`, control weight :math:`R_i = D_u^T D_u > 0`) have a stabilising
solution :math:`X \ge 0` (Costa, Fragoso and Todorov 2013, ch. 7; Costa, Fragoso and
Marques 2005, ch. 8; Dragan, Morozan and Stoica 2010); the gains of the saddle point,
:math:`K_i = -R_i^{-1} B_i^T X_i` (discrete time the control rows of
:math:`-M_i^{-1} \bar B_i^T \mathcal{E}_i(X) A_i`), then achieve a norm below
:math:`\gamma`.  Every level is solved from the LQ solution :math:`P` of
:func:`mjls.lqr` (the game operator is :math:`\ge 0` there at every level, a valid start of
the recursion) or from the solution at the lowest passing level so far.  In continuous time
the first bracket starts at :math:`\gamma_0^2 = \max_i \lambda_{\max}(E_i^T P_i E_i)`
and steps down by ``LEVEL_STEP`` while the levels pass (up by its square while they
fail); the level is then refined to ``rtol`` (``_bounded_real.next_level``).  A failed
level proves nothing (the iterations can miss a solution near an optimum that needs high
gains), so the bracket is not a proof of optimality.

In discrete time the disturbance's sign condition
:math:`\gamma^2 I > E_i^T \mathcal{E}_i(X) E_i` gives a proven lower end instead.  The
game's value :math:`x^T X_i x` (min over u, max over w) is at least the LQ value
(w = 0) and does not increase with :math:`\gamma`, so the solution at any level below a
passing level :math:`\gamma_1` is :math:`\ge X(\gamma_1) \ge P`: no level at or below
:math:`\max_i \lambda_{\max}(E_i^T \mathcal{E}_i(X) E_i)^{1/2}`, X the solution at the
lowest passing level (or P), has a stabilising solution (``_sign_level``).  The search
starts ``SIGN_STEP`` above that bound of P, and each passing level raises the lower end
to its own bound; where the sign condition is what limits the level, that bound closes
the bracket without a failing level near the optimum, the most expensive kind (the
iterations there run until they stall).

The gains are those of the lowest passing level, verified by :func:`mjls.ms_stability`
and a certified upper value of the closed loop's norm: with :math:`u = K x` the game
solution :math:`X` solves the closed loop's bounded real Riccati equation at the same
level (the saddle point), so the level test of ``_bounded_real`` on the loop (output
regularised by :math:`\sqrt\epsilon I`) starts from :math:`X` with its operator
:math:`\epsilon I \ge 0` and converges in a step or two; its solution passes
``strictly_feasible`` at the level, which proves the norm below it (its regularisation
``CERTIFICATE_REGULARISATION``, moved while it fails).  The lower end of the certificate
is the exact gain of the game's worst disturbance :math:`w = L x`
(``mjls.hinf.best_disturbance``, its search stopped once within ``rtol`` of the level).
Should the check fail, :func:`mjls.hinf_norm` by level tests runs instead.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from .._linalg import readonly, sym
from ..exceptions import SolverError
from ..model import MarkovJumpSystem
from ..moments import ms_stability
from ._bounded_real import (
    REGULARISATION,
    REGULARISATION_MAX,
    level_problem,
    next_level,
    strictly_feasible,
)
from ._game import GameProblem, mT, solve_game
from ._solver import lqr

#: Default relative width of the bisection on gamma.
HINF_FEEDBACK_RTOL = 1e-3

#: Ratio of the first bracket's ends: from the first level the search steps down by this
#: factor while the levels pass, up by its square while they fail.
LEVEL_STEP = 2.0

#: Discrete time: the first level tried, relative to the sign bound of the LQ solution
#: (module docstring).  The optimum was 1.04 to 1.15 times that bound on the n = 20, N = 8
#: plants of ``benchmarks/bench_design.py`` (seeds 0 to 5).
SIGN_STEP = 1.25

#: Levels tried at most in the search for the first bracket.
SEARCH_LEVELS = 40

#: Regularisation (relative to max ||C_i||^2) of the certificate's first level test.  The
#: strict check needs a margin above its rounding bound, about (4 (n + l) + 1) eps ||M||
#: (1e-13 to 1e-12 of the regularisation at n = 20), while the 1e-10-relative move of the
#: loop's norm is far below the design's slack: on the DT n = 20, N = 8 plants of
#: ``benchmarks/bench_design.py`` every value from 1e-11 to 1e-6 passed and 1e-16 to 1e-13
#: failed the check, each a wasted level test.  Lowered (down to ``REGULARISATION``) while
#: the test finds no solution, raised (up to ``REGULARISATION_MAX``) while the check fails.
CERTIFICATE_REGULARISATION = 1e-10


class HinfStateFeedback(NamedTuple):
    """Gains ``K`` (N, m, n) for u = K_i x, the promised ``level`` (achieved norm below it,
    certified), the ``lower`` end: the highest failed level (a failed level test proves
    nothing: near an optimum that needs high gains the iterations can miss an existing
    solution) or, in discrete time, the sign bound where higher (a proof),
    the achieved ``norm`` (certified upper value of the analysis), the game solution ``P``,
    the number of ``levels`` tried and the analysis certificate."""

    gains: np.ndarray
    level: float
    lower: float
    norm: float
    P: np.ndarray
    levels: int
    analysis: object


def hinf_state_feedback(A, B, E, Cz, Du, G, discrete: bool,
                        rtol: float = HINF_FEEDBACK_RTOL) -> HinfStateFeedback:
    """Mode-dependent state feedback minimising the H-infinity norm from w to z.

    Parameters: stacks ``A`` (N, n, n), ``B`` (N, n, m), ``E`` (N, n, l), ``Cz``
    (N, r, n), ``Du`` (N, k, m) with ``Du_i^T Du_i`` positive definite, the generator or
    transition matrix ``G`` (N, N), ``discrete``, and the relative width ``rtol`` of the
    bisection (the level is within ``rtol`` of the optimum).

    Raises InfeasibleError if the system is not mean-square stabilisable (from
    :func:`mjls.lqr`), SolverError if no level passes or the gains fail verification.
    """
    N, n = B.shape[0], B.shape[1]
    R = sym(np.swapaxes(Du, 1, 2) @ Du)
    if not np.all(np.linalg.eigvalsh(R)[:, 0] > 1e-12 * np.abs(R).max(axis=(1, 2))):
        raise ValueError("control_weight must have full column rank in every mode "
                         "(Du_i^T Du_i positive definite)")
    dt = 1.0 if discrete else 0.0
    plant = MarkovJumpSystem(A, B, np.eye(n), G, dt=dt)
    P0 = np.stack(lqr(plant, sym(np.swapaxes(Cz, 1, 2) @ Cz), R).P)
    prob = GameProblem(A, B, E, Cz, np.zeros((N, Cz.shape[1], E.shape[2])), R, G, discrete)
    lower, upper, best, levels = _first_bracket(prob, P0)
    passes = [(upper, float(np.linalg.norm(best.X)))]
    while 0.0 < lower and upper - lower > rtol * upper:
        mid = next_level(lower, upper, passes, rtol)
        found = solve_game(prob, mid**2, best.X)
        levels += 1
        if found is None:
            lower = mid
        else:
            upper, best = mid, found
            passes.append((mid, float(np.linalg.norm(found.X))))
            lower = max(lower, _sign_level(prob, found.X))
    K = best.K
    cl = _loop(A, B, E, Cz, Du, G, dt, K)
    verdict = ms_stability(cl)
    if not verdict.stable:
        raise SolverError("the game gains are not mean-square stabilising", solver="riccati",
                          status="verification failed")
    analysis = _certificate(cl, verdict.abscissa, upper, best, rtol)
    if not analysis.norm <= upper * (1 + 1e-6):
        raise SolverError(f"the achieved norm {analysis.norm:.6g} exceeds the level "
                          f"{upper:.6g}", solver="riccati", status="verification failed")
    return HinfStateFeedback(readonly(K), upper, lower, float(analysis.norm),
                             readonly(best.X), levels, analysis)


def _first_bracket(prob: GameProblem, P0: np.ndarray):
    """(lower, upper, solution at upper, levels): a passing level and a failed one (or, in
    discrete time, a sign bound) below it, searched from the level of the LQ solution P0
    (module docstring).

    Every level is solved from the solution at the lowest passing level so far, or from
    P0 (the game operator is >= 0 at P0 at every level: a valid start of the recursion).
    """
    lower = _sign_level(prob, P0)
    if lower > 0.0:
        gamma = lower * SIGN_STEP
    else:
        gain = max(float(np.linalg.eigvalsh(sym(Ei.T @ Pi @ Ei))[-1]) for Ei, Pi in
                   zip(prob.E, P0, strict=True))
        gamma = math.sqrt(max(gain, 1e-300))
    upper, best = math.inf, None
    for levels in range(1, SEARCH_LEVELS + 1):
        found = solve_game(prob, gamma**2, P0 if best is None else best.X)
        if found is None:
            lower = gamma
        else:
            upper, best = gamma, found
            lower = max(lower, _sign_level(prob, found.X))
        if best is not None and lower > 0.0:
            return lower, upper, best, levels
        gamma = gamma / LEVEL_STEP if best is not None else gamma * LEVEL_STEP**2
    if best is None:
        raise SolverError("the game Riccati equations have no stabilising solution at any "
                          "level tried", solver="riccati", status="no upper level")
    return lower, upper, best, SEARCH_LEVELS


def _sign_level(prob: GameProblem, X: np.ndarray) -> float:
    """Discrete time: max_i lambda_max(E_i^T E_i(X) E_i)^(1/2), the level at or below which
    the disturbance's sign condition fails at X and at every larger X (module docstring);
    0 in continuous time, which has no such condition."""
    if not prob.discrete:
        return 0.0
    weight = sym(mT(prob.E) @ prob.coupling(X) @ prob.E)
    return math.sqrt(max(float(np.linalg.eigvalsh(weight)[:, -1].max()), 0.0))


def _certificate(cl: MarkovJumpSystem, abscissa: float, level: float, game, rtol: float):
    """``mjls.HinfCertificate`` of the loop with the upper value ``level`` (module
    docstring), or the full :func:`mjls.hinf_norm` by level tests if that check fails."""
    from ..hinf import HinfCertificate, best_disturbance, hinf_norm

    start = time.perf_counter()
    A, E, C = (np.asarray(S, dtype=float) for S in (cl.stacked.A, cl.stacked.B, cl.stacked.C))
    F, G, discrete = np.zeros((cl.nmodes, C.shape[1], E.shape[2])), cl.generator, cl.isdtime()
    size = max(float(np.linalg.norm(Ci, 2)) for Ci in C) ** 2
    eps, step = CERTIFICATE_REGULARISATION * size, None
    while REGULARISATION * size <= eps <= REGULARISATION_MAX * size:
        found = solve_game(level_problem(A, E, C, F, G, discrete, eps), level**2, game.X)
        if found is not None and strictly_feasible(found.X, level**2, (A, E, C, F, G),
                                                   discrete):
            # its search for a larger gain stops once the bracket meets rtol
            direction = best_disturbance(A, E, C, F, G, game.L, discrete,
                                         enough=(1 - rtol) * level)
            lower = min(direction.gain, level)
            return HinfCertificate(
                norm=level, bracket=(lower, level), P=[readonly(Pi) for Pi in found.X],
                direction=direction, optimum=level, backoff=0.0, rtol=rtol,
                verified=bool(level - lower <= rtol * level), abscissa=abscissa,
                dt=float(cl.dt), status="certified at the level", solver="riccati",
                solve_time=time.perf_counter() - start)
        # no solution: the regularisation moved the loop's norm above the level (less);
        # a solution that fails the check needs a wider margin (more): one direction only
        wanted = 100.0 if found is not None else 0.01
        if step is not None and wanted != step:
            break
        eps, step = eps * wanted, wanted
    return hinf_norm(cl, method="riccati", rtol=rtol)


def _loop(A, B, E, Cz, Du, G, dt, K) -> MarkovJumpSystem:
    """The performance loop of u = K x: inputs E, outputs [Cz; Du K]."""
    return MarkovJumpSystem(A + B @ K, E, np.concatenate([Cz, Du @ K], axis=1), G, dt=dt)


__all__ = ["HinfStateFeedback", "hinf_state_feedback"]
