r"""Pieces shared by the analysis, synthesis and sweep modules of :mod:`mjls.lmi`.

The validation of the vertex generators every LMI function takes, the exact stationary
moment reported next to a bound, and the time-domain formulas in the form the analysis
functions call them (their one home is :mod:`mjls.design.domain`).

For :math:`V(x, i) = x^T P_i x` the expected one-step (or infinitesimal) change is
:math:`x^T \mathcal{Q}_i x + \operatorname{tr}(W_i^T \Pi_i W_i)` with

.. math::

    \text{continuous time: } \mathcal{Q}_i = A_i^T P_i + P_i A_i + \sum_j q_{ij} P_j,
    \quad \Pi_i = P_i; \qquad
    \text{discrete time: } \mathcal{Q}_i = A_i^T \mathcal{E}_i(P) A_i - P_i,
    \quad \Pi_i = \mathcal{E}_i(P) = \sum_j p_{ij} P_j .
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._lyapunov import solve_stationary
from .._sdp import Checks
from .._validation import check_generator
from ..design.domain import CONTINUOUS, DISCRETE
from ..model import MarkovJumpSystem

#: Default ``margin`` of :func:`ubs_analysis`: :math:`\mathcal{Q}_i \le -I` with
#: :math:`P_i \ge I` (any positive value gives the same feasibility verdict).
ANALYSIS_MARGIN = 1.0

#: Default ``margin`` of :func:`ssc_synthesis`: the LMI blocks are imposed as
#: :math:`\le -\text{margin}\cdot I` with :math:`S_i \ge I`.
SSC_MARGIN = 1e-3

#: Up to this many unknowns (N n^2) the exact stationary moment reported next to a bound
#: is a dense Kronecker solve; above it, the matrix-free solve of
#: :func:`mjls.steady_state_moment` (GMRES to relative tolerance 1e-12, residual checked),
#: with the dense solve as the fallback.  The loop's stability has been verified already.
EXACT_DENSE_LIMIT = 100

#: Default ``margin`` of :func:`pgc_synthesis` and :func:`pgc_sweep`: the LMI blocks are
#: imposed as :math:`\le -\text{margin}\,\bar\gamma_3^{-1} I`.  Strictness itself comes
#: from :math:`\bar\gamma_1 > 0`; the margin keeps the decay-rate claim clear of the
#: solver's tolerance.
PGC_MARGIN = 1e-6


def check_vertices(sys: MarkovJumpSystem, generators: Any) -> np.ndarray:
    """The generators at which the LMIs are imposed: sys.generator first, then the others.

    In discrete time these are transition matrices (rows summing to 1).
    """
    vertices = [sys.generator]
    if generators is None:
        return np.stack(vertices)
    if isinstance(generators, np.ndarray) and generators.ndim == 3:
        items = list(generators)
    elif isinstance(generators, (list, tuple)):
        items = list(generators)
    else:
        raise ValueError(
            "generators must be a sequence of (N, N) generators (the vertices of a "
            f"polytope), got {type(generators).__name__}"
        )
    if not items:
        raise ValueError("generators must contain at least one generator, got none")
    N = sys.nmodes
    for k, item in enumerate(items):
        generator = check_generator(item, f"generators[{k}]", discrete=sys.isdtime())
        if generator.shape != (N, N):
            raise ValueError(
                f"generators[{k}] must have shape ({N}, {N}) like sys.generator, "
                f"got shape {generator.shape}"
            )
        if not any(np.array_equal(generator, V) for V in vertices):
            vertices.append(generator)
    return np.stack(vertices)


def conservatism(bound: float, exact: float) -> float:
    if np.isnan(exact):
        return np.nan
    if exact > 0:
        return bound / exact
    return 1.0 if bound == 0 else np.inf


def _domain(discrete: bool):
    return DISCRETE if discrete else CONTINUOUS


def coupled_lyapunov(Acl: np.ndarray, P: np.ndarray, rates: np.ndarray,
                     discrete: bool) -> tuple[np.ndarray, np.ndarray]:
    """Stack of Qcal_i (module docstring) and the size of the terms that form each."""
    return _domain(discrete).lyapunov(Acl, P, rates)


def check_certificate(checks: Checks, Acl: np.ndarray, P: np.ndarray, rates: np.ndarray,
                      label: str, discrete: bool) -> tuple[np.ndarray, float]:
    """Record P_i > 0 and Qcal_i < 0; return Qcal and the decay rate (nan if P is not > 0)."""
    return _domain(discrete).check_certificate(checks, Acl, P, rates, label)


def noise_term(W: np.ndarray, P: np.ndarray, rates: np.ndarray, discrete: bool) -> float:
    """c1 = max_i tr(W_i^T Pi_i W_i)."""
    return _domain(discrete).noise_term(W, P, rates)


def stationary_mean_square(cl: MarkovJumpSystem) -> float:
    """Exact stationary E|x|^2 of a verified mean-square stable loop (nan if unavailable).

    nan when no method can compute it, e.g. a chain whose stationary distribution is not
    determined to working accuracy; a certificate does not depend on it.
    """
    methods = ["dense"] if cl.nmodes * cl.nstates**2 <= EXACT_DENSE_LIMIT \
        else ["iterative", "dense"]
    for method in methods:
        try:
            pi = cl.stationary_distribution()
            return float(np.trace(solve_stationary(cl, pi, method).sum(axis=0)))
        except (ValueError, RuntimeError):
            continue
    return float("nan")
