r"""Van Loan's interval maps of a linear SDE, without overflow for stiff modes.

Over an interval of length :math:`s`, with the input :math:`v` held, the state of
:math:`dx = (A x + B v)\,dt + G\,dw` moves by the affine Gaussian map (a *triple*)

.. math::

    x \mapsto \Phi x + \Gamma v + e, \qquad e \sim N(0, \Sigma), \qquad
    \Phi = e^{A s},\ \Gamma = \int_0^s e^{A r}\,dr\,B,\
    \Sigma = \int_0^s e^{A r} W e^{A^T r}\,dr ,

with :math:`W = G G^T`.  Van Loan (IEEE TAC 23(3), 1978) reads all three off the first block
row of the exponential of :math:`s H`, :math:`H = [[A, W, B], [0, -A^T, 0], [0, 0, 0]]`.
That exponential holds :math:`e^{-A^T s}`, which overflows for a stiff stable mode
(``a = -1e4``, ``s = 0.1`` gives :math:`e^{1000}`).  So it is evaluated only over
``s / 2^k`` with :math:`\|H\|_1 s / 2^k \le 1`, and the map over ``s`` is that map composed
with itself ``k`` times by the semigroup law (:func:`then`), in which every term is bounded
for a stable mode and :math:`\Sigma` is a sum of positive semidefinite terms.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from ._linalg import sym


class Triple:
    """Stacks ``(Phi, Gamma, Sigma)`` of affine Gaussian maps; ``Sigma`` None if noiseless."""

    __slots__ = ("gam", "phi", "sig")

    def __init__(self, phi: np.ndarray, gam: np.ndarray, sig: np.ndarray | None) -> None:
        self.phi, self.gam, self.sig = phi, gam, sig

    def take(self, index) -> Triple:
        return Triple(self.phi[index], self.gam[index],
                      None if self.sig is None else self.sig[index])


def then(first: Triple, second: Triple) -> Triple:
    """The map ``first`` followed by ``second`` (stacks broadcast against each other)."""
    P = second.phi
    sig = None
    if first.sig is not None:        # symmetric up to rounding; factors symmetrise
        sig = P @ first.sig @ np.swapaxes(P, -1, -2) + second.sig
    return Triple(P @ first.phi, P @ first.gam + second.gam, sig)


def generator(A: np.ndarray, Bin: np.ndarray, W: np.ndarray | None) -> np.ndarray:
    """Van Loan's block matrices ``H`` of stacks ``A`` (N, n, n), ``Bin`` (N, n, r), ``W``.

    Without noise (``W`` None) the middle block row and column are left out.
    """
    N, n = A.shape[:2]
    r = Bin.shape[2]
    K = n + r if W is None else 2 * n + r
    H = np.zeros((N, K, K))
    H[:, :n, :n] = A
    H[:, :n, K - r:] = Bin
    if W is not None:
        H[:, :n, n:2 * n] = W
        H[:, n:2 * n, n:2 * n] = -np.swapaxes(A, 1, 2)
    return H


def triple(F: np.ndarray, n: int, r: int, noisy: bool) -> Triple:
    """The maps in (the first block rows of) block exponentials ``F`` of bounded norm."""
    phi = np.ascontiguousarray(F[:, :n, :n])          # contiguous stacks multiply faster
    gam = np.ascontiguousarray(F[:, :n, F.shape[2] - r:])
    sig = sym(F[:, :n, n:2 * n] @ np.swapaxes(phi, 1, 2)) if noisy else None
    return Triple(phi, gam, sig)


def _piece(T: np.ndarray, Bin: np.ndarray, W: np.ndarray | None, t: float):
    """``(E, Gamma, Sigma)`` over ``t`` for a quasi-triangular ``T`` with ``||T t|| <= 1``.

    ``E = e^{Tt} - I = T int_0^t e^{Tr} dr`` (identity columns appended to the input), so
    slow modes, whose ``e^{Tt}`` is close to ``I``, keep their digits as ``expm1`` does.  The
    integral is linear in ``W``, which enters scaled to ``||W t||_1 = 1``: the exponential is
    accurate relative to its norm, and this makes that norm the size of the integral.
    """
    n, r = Bin.shape
    norm = float(np.linalg.norm(W, 1)) if W is not None else 0.0
    H = generator(T[None], np.hstack([Bin, np.eye(n)])[None], None if W is None else W[None])[0]
    M = H * t
    if norm > 0:                      # the block W t / (||W||_1 t), without underflow of t
        M[:n, n:2 * n] = W / norm
    F = scipy.linalg.expm(M)
    K = F.shape[1]
    E = T @ F[:n, K - n:]
    sig = None
    if W is not None:
        sig = (norm * t) * sym(F[:n, n:2 * n] @ (np.eye(n) + E).T)
    return E, F[:n, K - n - r:K - n], sig


def interval_maps(A: np.ndarray, Bin: np.ndarray, W: np.ndarray | None, s: float) -> Triple:
    """Maps over one length ``s`` of any size of stacks ``A`` (N, n, n), ``Bin``, ``W``.

    Per mode, in the real Schur basis ``A = U T U^T``: the maps over ``s / 2^k`` with
    ``||A||_1 s / 2^k <= 1`` (:func:`_piece`), composed with themselves ``k`` times by
    :func:`then`, with ``Gamma`` and ``Sigma`` carried in ``E = Phi - I``:
    ``E <- 2E + E^2``, ``Gamma <- 2 Gamma + E Gamma``,
    ``Sigma <- 2 Sigma + E Sigma + Sigma E^T + E Sigma E^T``, and ``Phi <- Phi^2`` itself (for
    a fast decaying mode ``I + E`` would cancel).  Every ``Sigma`` is positive
    semidefinite and grows with the length, so the sums lose nothing to cancellation.  An
    unstable mode whose ``e^{A s}`` exceeds the float range gives non-finite maps (the caller
    reports them).  ``W`` None: no noise, ``Sigma`` None.
    """
    N, n = A.shape[:2]
    phi, gam = np.empty_like(A), np.empty_like(Bin)
    sig = None if W is None else np.empty_like(A)
    for i in range(N):
        norm = float(np.linalg.norm(A[i], 1)) * s
        k = max(0, math.ceil(math.log2(norm))) if norm > 1 else 0
        if k == 0:                    # one piece: no basis change, no rounding from it
            E, G, S = _piece(A[i], Bin[i], None if W is None else W[i], s)
            phi[i], gam[i] = np.eye(n) + E, G
            if sig is not None:
                sig[i] = S
            continue
        T, U = scipy.linalg.schur(A[i], output="real")
        E, G, S = _piece(T, U.T @ Bin[i], None if W is None else U.T @ W[i] @ U, s / 2.0**k)
        P = np.eye(n) + E
        for _ in range(k):
            P = P @ P
            if S is not None:
                ES = E @ S
                S = 2 * S + ES + ES.T + ES @ E.T
            G = 2 * G + E @ G
            E = 2 * E + E @ E
        phi[i] = U @ P @ U.T
        gam[i] = U @ G
        if sig is not None:
            sig[i] = sym(U @ S @ U.T)
    return Triple(phi, gam, sig)
