"""Structure of the mode chain: communicating classes and the stationary distribution.

Reducibility is decided from the graph of the chain (an edge ``i -> j`` for every positive
off-diagonal rate or probability), never from a numerical rank: a mode that is entered and
left at rate 1e-10 is as much a part of an irreducible chain as any other.  The stationary
distribution of a chain with exactly one closed communicating class is computed on that
class with the Grassmann-Taksar-Heyman state-reduction algorithm (Grassmann, Taksar and
Heyman 1985), which uses only off-diagonal entries and no subtraction, so every entry of
``pi`` is accurate to a few units of rounding relative to itself, however small it is; the
transient modes get probability zero.  Generators (continuous time) and transition matrices
(discrete time) are treated alike: both enter through their off-diagonal part.

W. K. Grassmann, M. I. Taksar and D. P. Heyman, "Regenerative analysis and steady state
distributions for Markov chains", Operations Research 33(5), 1985.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph


def off_diagonal(matrix: np.ndarray) -> np.ndarray:
    """The off-diagonal part (rates, or jump probabilities) with a zero diagonal."""
    out = np.array(matrix, dtype=float)
    np.fill_diagonal(out, 0.0)
    return out


def communicating_classes(matrix: np.ndarray) -> list[np.ndarray]:
    """Communicating classes of the chain, each a sorted index array, in order of first mode."""
    positive = off_diagonal(matrix) > 0
    if positive.sum() == positive.size - positive.shape[0]:
        # every mode reaches every other in one jump: one class (the common case, no graph)
        return [np.arange(positive.shape[0])]
    graph = scipy.sparse.csr_matrix(positive)
    count, labels = scipy.sparse.csgraph.connected_components(
        graph, directed=True, connection="strong")
    classes = [np.flatnonzero(labels == c) for c in range(count)]
    return sorted(classes, key=lambda c: int(c[0]))


def closed_classes(matrix: np.ndarray) -> list[np.ndarray]:
    """The closed (recurrent) communicating classes: no positive rate leaves them."""
    rates = off_diagonal(matrix) > 0
    closed = []
    for members in communicating_classes(matrix):
        outside = np.ones(rates.shape[0], dtype=bool)
        outside[members] = False
        if not rates[np.ix_(members, outside)].any():
            closed.append(members)
    return closed


def gth(rates: np.ndarray) -> np.ndarray:
    """Stationary distribution of an irreducible chain by GTH state reduction.

    ``rates`` holds the off-diagonal rates or probabilities (the diagonal is ignored).  Each
    step censors the last state: its outgoing mass ``s`` is a sum of non-negative terms, and
    the rates of the censored chain are sums of non-negative products, so no digit is lost
    to cancellation.
    """
    W = off_diagonal(rates)
    N = W.shape[0]
    for k in range(N - 1, 0, -1):
        s = W[k, :k].sum()
        W[:k, k] /= s
        W[:k, :k] += np.outer(W[:k, k], W[k, :k])
    x = np.zeros(N)
    x[0] = 1.0
    for j in range(1, N):
        x[j] = x[:j] @ W[:j, j]
    return x / x.sum()


def stationary_distribution(matrix: np.ndarray, names: tuple[str, ...] | None = None
                            ) -> np.ndarray:
    """The unique stationary distribution of a generator or a transition matrix.

    Raises ``ValueError`` naming the closed classes when there are several (then every
    mixture of their distributions is stationary).
    """
    closed = closed_classes(matrix)
    if len(closed) != 1:
        label = (lambda i: repr(names[i])) if names else str
        listed = ", ".join("{" + ", ".join(label(i) for i in c) + "}" for c in closed)
        raise ValueError(
            f"the mode chain has {len(closed)} closed communicating classes ({listed}), "
            "so its stationary distribution is not unique"
        )
    members = closed[0]
    pi = np.zeros(np.shape(matrix)[0])
    pi[members] = gth(np.asarray(matrix, dtype=float)[np.ix_(members, members)])
    return pi
