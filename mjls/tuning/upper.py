r"""A certified upper value of the H-infinity norm from level tests alone: the polish's cost.

:func:`mjls.hinf_norm` certifies a bracket: an upper value, and a lower value from explicit
disturbances whose exact gains take most of its time.  A derivative-free search only has
to rank trial points, and an upper value that is itself proven serves for that:
:func:`upper_value` bisects on the level :math:`\gamma` with the coupled game Riccati level
test of ``mjls.riccati`` (the bounded real lemma in Riccati form, on the output
:math:`[C_i;\ \sqrt{\epsilon} I]`), each passed level checked strictly in floating point
(``strictly_feasible``), so that every value returned satisfies
:math:`\|\mathcal G\|_\infty < \gamma`.  A failed level proves nothing; it only ends the
bisection from below, so the value is within ``rtol`` of the smallest level the test
passes, not of the norm.  The bisection starts at ``guess`` (the best value so far) and
warm-starts each level test from the solution at a higher level, so a trial point near
the best one costs a few level tests.
"""

from __future__ import annotations

import math

import numpy as np

from ..model import MarkovJumpSystem
from ..riccati import level_problem, solve_game, strictly_feasible

#: Regularisation of the level test relative to the level (with E and C scaled to unit
#: size), raised 100-fold up to REGULARISATION_MAX while a solution fails the strict check.
REGULARISATION, REGULARISATION_MAX = 1e-9, 1e-5

#: Factor between trial levels while the bracket is being found.
STEP = 1.25

#: Level tests without a bracket before the point counts as failed (a value of ``inf``).
SEARCH_LEVELS = 40


def _level(data, discrete: bool, gamma: float, X0):
    """The level test at gamma: its solution if it passed the strict check, else None."""
    g = gamma**2
    eps = REGULARISATION * g
    while eps <= REGULARISATION_MAX * g:
        found = solve_game(level_problem(*data, discrete, eps), g, X0)
        if found is None:
            return None
        if strictly_feasible(found.X, g, data, discrete):
            return found.X
        eps *= 100
    return None


def upper_value(loop: MarkovJumpSystem, F: np.ndarray, guess: float, rtol: float) -> float:
    """Certified upper value of the norm of a mean-square stable loop, bisected to ``rtol``.

    The norm is from the inputs ``B_i`` of ``loop`` (as :meth:`LoopCost.hinf_loop` builds
    it) to its outputs, ``F`` the feedthrough; ``guess`` > 0 is the first level tried.
    Returns ``inf`` when no level within :data:`SEARCH_LEVELS` steps of the guess passes.
    """
    s = loop.stacked
    A, E, C = (np.asarray(M, dtype=float) for M in (s.A, s.B, s.C))
    # the norm scales with max|E| max|C|; unit data keep the regularisation relative
    size = float(np.abs(E).max()) * float(np.abs(C).max())
    if size == 0.0:
        return float(max(np.linalg.norm(Fi, 2) for Fi in F)) if F.size else 0.0
    data = (A, E / np.abs(E).max(), C / np.abs(C).max(), F / size, loop.generator)
    discrete = loop.isdtime()
    upper = below = None
    gamma, X = guess / size, None
    for _ in range(SEARCH_LEVELS):
        found = _level(data, discrete, gamma, X)
        if found is not None:
            upper, X = gamma, found
            if below is not None:
                break
            gamma /= STEP
        else:
            below = gamma
            if upper is not None:
                break
            gamma *= STEP
    if upper is None:
        return math.inf
    while below is not None and upper - below > rtol * upper:
        mid = math.sqrt(below * upper)
        found = _level(data, discrete, mid, X)
        if found is None:
            below = mid
        else:
            upper, X = mid, found
    return upper * size
