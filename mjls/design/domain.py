r"""The time domain of a design: the coupling term, the Lyapunov map, the stability region.

For :math:`V(x, i) = x^T P_i x` the expected infinitesimal (continuous time) or one-step
(discrete time) change along the loop :math:`A_{cl,i}` is :math:`x^T \mathcal{Q}_i x` plus
the noise term :math:`\operatorname{tr}(W_i^T \Pi_i W_i)`, with the coupling term
:math:`\mathcal{E}_i(P) = \sum_j q_{ij} P_j` (rates) or :math:`\sum_j p_{ij} P_j`
(probabilities):

.. math::

    \text{continuous: } \mathcal{Q}_i = A_{cl,i}^T P_i + P_i A_{cl,i} + \mathcal{E}_i(P),
    \ \Pi_i = P_i; \qquad
    \text{discrete: } \mathcal{Q}_i = A_{cl,i}^T \mathcal{E}_i(P) A_{cl,i} - P_i,
    \ \Pi_i = \mathcal{E}_i(P)

(Costa, Fragoso and Marques 2005, ch. 3; Costa, Fragoso and Todorov 2013, ch. 3).  The loop
is mean-square stable exactly when some :math:`P > 0` makes every :math:`\mathcal{Q}_i < 0`;
the stability region of :func:`mjls.ms_stability`'s abscissa is the open left half line in
both domains (it reports the log spectral radius in discrete time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .._linalg import sym
from .._sdp import EIG_RTOL, Checks, norm2


@dataclass(frozen=True)
class TimeDomain:
    """Continuous (``discrete=False``) or discrete time, as the design formulas see it."""

    discrete: bool

    @property
    def name(self) -> str:
        return "discrete" if self.discrete else "continuous"

    def coupling(self, P: np.ndarray, rates: np.ndarray) -> np.ndarray:
        r"""The stack :math:`\mathcal{E}_i(P) = \sum_j q_{ij} P_j` (rates or probabilities)."""
        return np.einsum("ij,jab->iab", rates, P)

    def noise_weight(self, P: np.ndarray, rates: np.ndarray) -> np.ndarray:
        r"""The weight :math:`\Pi_i` of the noise term (module docstring)."""
        return self.coupling(P, rates) if self.discrete else P

    def lyapunov(self, Acl: np.ndarray, P: np.ndarray,
                 rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""The stack :math:`\mathcal{Q}_i` and the size of the terms that form each."""
        norms_P = np.array([norm2(Pi) for Pi in P])
        E = self.coupling(P, rates)
        if self.discrete:
            Qcal = sym(np.swapaxes(Acl, 1, 2) @ E @ Acl - P)
            scale = np.array([norm2(Acl[i]) ** 2 * (rates[i] @ norms_P) + norms_P[i]
                              for i in range(len(P))])
            return Qcal, scale
        AP = np.swapaxes(Acl, 1, 2) @ P
        Qcal = sym(AP + np.swapaxes(AP, 1, 2) + E)
        scale = np.array([2 * norm2(AP[i]) + np.abs(rates[i]) @ norms_P
                          for i in range(len(P))])
        return Qcal, scale

    def noise_term(self, W: np.ndarray, P: np.ndarray, rates: np.ndarray) -> float:
        r""":math:`c_1 = \max_i \operatorname{tr}(W_i^T \Pi_i W_i)`."""
        Pi = self.noise_weight(P, rates)
        return float(np.max(np.einsum("iak,iab,ibk->i", W, Pi, W)))

    def check_certificate(self, checks: Checks, Acl: np.ndarray, P: np.ndarray,
                          rates: np.ndarray, label: str) -> tuple[np.ndarray, float]:
        r"""Record :math:`P_i > 0` and :math:`\mathcal{Q}_i < 0`; return Qcal and the rate.

        The rate is :func:`decay_rate` (nan if P is not positive definite).
        """
        positive = all([checks.definite(f"P[{i}] > 0", Pi) for i, Pi in enumerate(P)])
        Qcal, scale = self.lyapunov(Acl, P, rates)
        for i in range(len(P)):
            slack = -np.linalg.eigvalsh(Qcal[i])[-1]
            checks.require(f"Qcal[{i}] < 0{label}", slack, EIG_RTOL * scale[i])
        return Qcal, (decay_rate(Qcal, P) if positive else np.nan)

    def reached(self, rates: np.ndarray, i: int) -> list[int]:
        """The modes in the Schur block of mode i: q_ij > 0, j != i in continuous time."""
        return [j for j in range(rates.shape[0])
                if rates[i, j] > 0 and (self.discrete or j != i)]

    @staticmethod
    def stable(abscissa: float) -> bool:
        """Whether an exact mean-square abscissa lies in the stability region."""
        return bool(abscissa < 0)


def decay_rate(Qcal: np.ndarray, P: np.ndarray) -> float:
    r"""Largest :math:`\rho` with :math:`\mathcal{Q}_i \le -\rho P_i` for every i.

    Continuous time: :math:`\frac{d}{dt} E[V] \le -\rho E[V] + c_1`; discrete time:
    :math:`E[V_{k+1}] \le (1 - \rho) E[V_k] + c_1`.
    """
    return float(min(scipy.linalg.eigh(-Qcal[i], P[i], eigvals_only=True)[0]
                     for i in range(len(P))))


CONTINUOUS = TimeDomain(discrete=False)
DISCRETE = TimeDomain(discrete=True)


def domain_of(sys) -> TimeDomain:
    """The time domain of a system (``sys.dt``)."""
    return DISCRETE if sys.isdtime() else CONTINUOUS
