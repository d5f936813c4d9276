"""Seeded random Markov chains shared by the tests.

Each function draws from the generator it is given, in a fixed order, so that a test
passing the same generator gets the same numbers wherever the function is used.
"""

import numpy as np


def rate_matrix(rng, N, low=None, high=None):
    """A generator: off-diagonal rates Exp(1), or U(low, high) when given; rows sum to 0."""
    Q = rng.exponential(1.0, (N, N)) if low is None else rng.uniform(low, high, (N, N))
    np.fill_diagonal(Q, 0.0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def transition_matrix(rng, N, low=0.05, high=1.05):
    """A transition matrix: entries U(low, high), each row normalised to sum 1."""
    P = rng.uniform(low, high, (N, N))
    return P / P.sum(axis=1, keepdims=True)


def stable_modes(rng, N, n, dt, margin=0.3):
    """N random (n, n) matrices, each stable (Hurwitz, or spectral radius 0.8)."""
    A = rng.normal(size=(N, n, n))
    for i in range(N):
        eig = np.linalg.eigvals(A[i])
        if dt:
            A[i] *= 0.8 / np.abs(eig).max()
        else:
            A[i] -= (eig.real.max() + margin) * np.eye(n)
    return A


def random_chain(rng, N, dt):
    if dt:
        return rng.dirichlet(np.ones(N), size=N)
    Q = rng.uniform(0.2, 2.0, (N, N))
    np.fill_diagonal(Q, 0.0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def dense_chain(rng, N, discrete):
    """Rates (or, normalised by row, transition weights) U(0.2, 2) between every two modes."""
    return transition_matrix(rng, N, 0.2, 2.0) if discrete else rate_matrix(rng, N, 0.2, 2.0)
