r"""H-infinity state feedback by the coupled game Riccati equations and bisection on gamma.

For :math:`\dot x = A_i x + B_i u + E_i w` (or :math:`x_{k+1} = \dots`), mode observed,
and :math:`z = [C_{z,i} x;\ D_{u,i} u]`, the level :math:`\gamma` is achievable by a
mode-dependent state feedback exactly when the game equations of ``_game`` (state weight
:math:`C_z^T C_z`, control weight :math:`R_i = D_u^T D_u > 0`) have a stabilising
solution :math:`X \ge 0` (Costa, Fragoso and Todorov 2013, ch. 7; Costa, Fragoso and
Marques 2005, ch. 8; Dragan, Morozan and Stoica 2010); the gains of the saddle point,
:math:`K_i = -R_i^{-1} B_i^T X_i` (discrete time the control rows of
:math:`-M_i^{-1} \bar B_i^T \mathcal{E}_i(X) A_i`), then achieve a norm below
:math:`\gamma`.  The level is bisected (geometrically) between a level known to fail and
one known to pass, from the norm of the LQ regulator's loop (:func:`mjls.lqr`) as the
first upper level, each level solved from the solution at the level above; the returned
gains are those of the lowest passing level, verified by :func:`mjls.ms_stability` and
:func:`mjls.hinf_norm` of the closed loop.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .._linalg import readonly, sym
from ..exceptions import SolverError
from ..model import MarkovJumpSystem
from ..moments import ms_stability
from ._game import GameProblem, solve_game
from ._solver import lqr

#: Default relative width of the bisection on gamma.
HINF_FEEDBACK_RTOL = 1e-3

#: Smallest level tried, relative to the first upper level.
LEVEL_RANGE = 1e-6


class HinfStateFeedback(NamedTuple):
    """Gains ``K`` (N, m, n) for u = K_i x, the promised ``level`` (achieved norm below it,
    certified), the highest failed ``lower`` level (the optimum lies in [lower, level]),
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
    from ..hinf import hinf_norm

    N, n = B.shape[0], B.shape[1]
    R = sym(np.swapaxes(Du, 1, 2) @ Du)
    if not np.all(np.linalg.eigvalsh(R)[:, 0] > 1e-12 * np.abs(R).max(axis=(1, 2))):
        raise ValueError("control_weight must have full column rank in every mode "
                         "(Du_i^T Du_i positive definite)")
    dt = 1.0 if discrete else 0.0
    plant = MarkovJumpSystem(A, B, np.eye(n), G, dt=dt)
    K0 = np.stack(lqr(plant, sym(np.swapaxes(Cz, 1, 2) @ Cz), R).gains)
    first = hinf_norm(_loop(A, B, E, Cz, Du, G, dt, K0), rtol=1e-2)
    prob = GameProblem(A, B, E, Cz, np.zeros((N, Cz.shape[1], E.shape[2])), R, G, discrete)
    upper, levels = first.norm * (1 + 1e-6), 1
    best = solve_game(prob, upper**2)
    while best is None and levels < 8:
        upper, levels = upper * 2, levels + 1
        best = solve_game(prob, upper**2)
    if best is None:
        raise SolverError("the game Riccati equations have no stabilising solution above "
                          "the norm of the LQ regulator's loop", solver="riccati",
                          status="no upper level")
    lower = upper * LEVEL_RANGE
    while upper - lower > rtol * upper:
        mid = math.sqrt(lower * upper)
        found = solve_game(prob, mid**2, best.X)
        levels += 1
        if found is None:
            lower = mid
        else:
            upper, best = mid, found
    K = best.K
    cl = _loop(A, B, E, Cz, Du, G, dt, K)
    if not ms_stability(cl).stable:
        raise SolverError("the game gains are not mean-square stabilising", solver="riccati",
                          status="verification failed")
    analysis = hinf_norm(cl, rtol=rtol)
    if not analysis.norm <= upper * (1 + 1e-6):
        raise SolverError(f"the achieved norm {analysis.norm:.6g} exceeds the level "
                          f"{upper:.6g}", solver="riccati", status="verification failed")
    return HinfStateFeedback(readonly(K), upper, lower, float(analysis.norm),
                             readonly(best.X), levels, analysis)


def _loop(A, B, E, Cz, Du, G, dt, K) -> MarkovJumpSystem:
    """The performance loop of u = K x: inputs E, outputs [Cz; Du K]."""
    return MarkovJumpSystem(A + B @ K, E, np.concatenate([Cz, Du @ K], axis=1), G, dt=dt)


__all__ = ["HinfStateFeedback", "hinf_state_feedback"]
