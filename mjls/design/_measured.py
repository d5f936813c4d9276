r"""Output feedback in coordinates adapted to the measured subspace: block Lyapunov variables.

The structural constraint of output feedback (:func:`mjls.design.congruence.shared_output`)
is :math:`\hat C_a S_a = Y_g \hat C_a`.  Transposed, :math:`S_a \hat C_a^T = \hat C_a^T
Y_g^T`: the symmetric :math:`S_a` maps the row space :math:`\mathcal{V}_a` of :math:`C_a`
into itself, hence also its orthogonal complement.  When every loop state measures the
same subspace :math:`\mathcal{V}` of dimension :math:`0 < r < n`, an orthogonal change of
state coordinates :math:`x = T \tilde x` with :math:`T = [T_1, T_2]`, :math:`T_1` an
orthonormal basis of :math:`\mathcal{V}`, makes every admissible :math:`S_a` block diagonal,
:math:`\operatorname{diag}(S_{a,1}, S_{a,2})` with blocks r and n - r.  Nothing is lost
by writing it so; and the lifting variables of the H-infinity form may then be taken block
diagonal as well, exactly: the least :math:`R_{ab} \ge S_a S_b^{-1} S_a` is the block
diagonal product itself, and in discrete time :math:`\Phi_a = \mathcal{E}_a(P)^{-1}`, the
best admissible value, is block diagonal with its :math:`R_{ab} = \Phi_a S_b^{-1}
\Phi_a`.  Each lifted cone of size 2n then splits into cones of 2r and 2(n - r), and each
n x n symmetric unknown has :math:`r(r+1)/2 + (n-r)(n-r+1)/2` entries instead of
:math:`n(n+1)/2`.  An interior-point solver's work per iteration grows like the cube of
the number of unknowns that share cones, so at n = 20 with r = 10 this is several times
less work for the same LMI (``benchmarks/bench_design.py --targets --only output``).

The gains act on the measurements, :math:`u = K_g y`, and do not see the change of state
coordinates.  When the loop states measure different subspaces (or every state), the
variables stay full and nothing here applies.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .congruence import RANK_RTOL


def measured_basis(C: np.ndarray) -> tuple[np.ndarray, int] | None:
    """``(T, r)``: an orthogonal T whose first r columns span the common row space of C.

    None unless every ``C[a]`` (a stack (K, p, n)) has the same row space, of dimension
    strictly between 0 and n.
    """
    n = C.shape[2]
    stacked = np.concatenate(list(C), axis=0)
    basis = scipy.linalg.orth(stacked.T, rcond=RANK_RTOL)
    r = basis.shape[1]
    if not 0 < r < n:
        return None
    for Ca in C:
        if np.linalg.matrix_rank(Ca, tol=RANK_RTOL * max(np.abs(Ca).max(initial=0.0),
                                                          np.finfo(float).tiny)) != r:
            return None
    return np.hstack([basis, scipy.linalg.null_space(basis.T)]), r


class Blocks:
    """Symmetric unknowns and PSD cones in the block form of the module docstring.

    ``r`` is the dimension of the measured subspace in the rotated coordinates, or None
    for the full (unstructured) form, in which everything is one block.
    """

    def __init__(self, cp, n: int, r: int | None) -> None:
        self.cp, self.n, self.r = cp, n, r
        # id of each split unknown -> (the unknown, its block variables): the cones and the
        # structure then use the blocks themselves, not slices of the assembled matrix
        # (which cvxpy compiles more slowly)
        self._blocks: dict[int, tuple] = {}

    def variable(self, name: str):
        """An n x n symmetric unknown: block diagonal (r, n - r) when the form is split."""
        cp, n, r = self.cp, self.n, self.r
        if r is None:
            return cp.Variable((n, n), symmetric=True, name=name)
        X1 = cp.Variable((r, r), symmetric=True, name=f"{name}_1")
        X2 = cp.Variable((n - r, n - r), symmetric=True, name=f"{name}_2")
        X = cp.bmat([[X1, np.zeros((r, n - r))], [np.zeros((n - r, r)), X2]])
        self._blocks[id(X)] = (X, [X1, X2])
        return X

    def parts(self, X) -> list:
        """The diagonal blocks of a block-diagonal expression (the whole one if unsplit)."""
        if self.r is None:
            return [X]
        known = self._blocks.get(id(X))
        if known is not None and known[0] is X:
            return known[1]
        r = self.r
        return [X[:r, :r], X[r:, r:]]

    def measured(self, X):
        """The block of X on the measured subspace (X itself when unsplit)."""
        return X if self.r is None else self.parts(X)[0]

    def psd(self, rows: list, cones: list, margin=0.0) -> list:
        """``bmat(rows) >= margin I`` for a square array of n x n block-diagonal terms.

        Split, it is one cone per block position (sizes ``len(rows)`` times r and n - r):
        a permutation of the rows and columns of the whole matrix, which is block
        diagonal.
        """
        cp = self.cp
        pieces = [rows] if self.r is None else [
            [[part for part in (self.parts(X)[k] for X in row)] for row in rows]
            for k in range(2)]
        out = []
        for piece in pieces:
            M = piece[0][0] if len(piece) == 1 else cp.bmat(piece)
            size = M.shape[0]
            cones.append(size)
            zero = isinstance(margin, float) and margin == 0
            out.append(M >> 0 if zero else M >> margin * np.eye(size))
        return out
