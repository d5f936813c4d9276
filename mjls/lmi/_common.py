r"""Pieces shared by the analysis, synthesis and sweep modules of :mod:`mjls.lmi`.

The coupled Lyapunov expression of a loop in either time domain, the validation of the
vertex generators every LMI function takes, the decay rate of :math:`E[V]` and the
floating-point check of a certificate.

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
import scipy.linalg

from .._linalg import sym
from .._lyapunov import solve_stationary
from .._sdp import EIG_RTOL, Checks, norm2
from .._validation import check_generator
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
        Q = check_generator(item, f"generators[{k}]", discrete=sys.isdtime())
        if Q.shape != (N, N):
            raise ValueError(
                f"generators[{k}] must have shape ({N}, {N}) like sys.generator, "
                f"got shape {Q.shape}"
            )
        if not any(np.array_equal(Q, V) for V in vertices):
            vertices.append(Q)
    return np.stack(vertices)


def conservatism(bound: float, exact: float) -> float:
    if np.isnan(exact):
        return np.nan
    if exact > 0:
        return bound / exact
    return 1.0 if bound == 0 else np.inf


def expected_next(P: np.ndarray, Q: np.ndarray, discrete: bool) -> np.ndarray:
    """The weight Pi_i of the noise term: P_i (continuous) or E_i(P) (discrete)."""
    return np.einsum("ij,jab->iab", Q, P) if discrete else P


def coupled_lyapunov(Acl: np.ndarray, P: np.ndarray, Q: np.ndarray,
                     discrete: bool) -> tuple[np.ndarray, np.ndarray]:
    """Stack of Qcal_i (module docstring) and the size of the terms that form each."""
    norms_P = np.array([norm2(Pi) for Pi in P])
    if discrete:
        E = np.einsum("ij,jab->iab", Q, P)
        Qcal = sym(np.swapaxes(Acl, 1, 2) @ E @ Acl - P)
        scale = np.array([norm2(Acl[i]) ** 2 * (Q[i] @ norms_P) + norms_P[i]
                          for i in range(len(P))])
        return Qcal, scale
    AP = np.swapaxes(Acl, 1, 2) @ P
    Qcal = sym(AP + np.swapaxes(AP, 1, 2) + np.einsum("ij,jab->iab", Q, P))
    scale = np.array([2 * norm2(AP[i]) + np.abs(Q[i]) @ norms_P for i in range(len(P))])
    return Qcal, scale


def decay_rate(Qcal: np.ndarray, P: np.ndarray) -> float:
    """Largest rho with Qcal_i <= -rho P_i for every i.

    Continuous time: d/dt E[V] <= -rho E[V] + c1; discrete time:
    E[V_{k+1}] <= (1 - rho) E[V_k] + c1.
    """
    return float(min(scipy.linalg.eigh(-Qcal[i], P[i], eigvals_only=True)[0]
                     for i in range(len(P))))


def check_certificate(checks: Checks, Acl: np.ndarray, P: np.ndarray, Q: np.ndarray,
                      label: str, discrete: bool) -> tuple[np.ndarray, float]:
    """Record P_i > 0 and Qcal_i < 0; return Qcal and the decay rate (nan if P is not > 0)."""
    positive = all([checks.definite(f"P[{i}] > 0", Pi) for i, Pi in enumerate(P)])
    Qcal, scale = coupled_lyapunov(Acl, P, Q, discrete)
    for i in range(len(P)):
        slack = -np.linalg.eigvalsh(Qcal[i])[-1]
        checks.require(f"Qcal[{i}] < 0{label}", slack, EIG_RTOL * scale[i])
    return Qcal, (decay_rate(Qcal, P) if positive else np.nan)


def noise_term(W: np.ndarray, P: np.ndarray, Q: np.ndarray, discrete: bool) -> float:
    """c1 = max_i tr(W_i^T Pi_i W_i)."""
    Pi = expected_next(P, Q, discrete)
    return float(np.max(np.einsum("iak,iab,ibk->i", W, Pi, W)))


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
