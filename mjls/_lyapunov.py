r"""The second-moment operator of an MJLS and its coupled Lyapunov equations.

Continuous time: :math:`\mathcal{L}(X)_i = A_i X_i + X_i A_i^T + \sum_j q_{ji} X_j`;
discrete time: :math:`\mathcal{T}(X)_j = \sum_i p_{ij} A_i X_i A_i^T` (Costa, Fragoso and
Todorov 2013, ch. 3; Costa, Fragoso and Marques 2005, ch. 3).  Both maps are positive on
the cone of stacks of positive semidefinite matrices (:math:`\mathcal{L}` resolvent
positive), so their spectral abscissa (radius) is a real eigenvalue with a semidefinite
eigenvector, and for a real shift ``s`` the solution of the shifted equation

.. math::

    (\mathcal{L} - s)(X) = -I \quad (\text{discrete: } (\mathcal{T} - s)(X) = -I)

is positive definite exactly when the abscissa (radius) lies below ``s`` (Damm 2004,
ch. 3).  That is the certificate used here.  A computed ``X`` whose residual
``E = (L - s)(X) + I`` (rounding of its evaluation included) has every block of spectral
norm below :data:`CERTIFICATE_RESIDUAL` decides the question exactly: ``X`` positive
definite means ``X`` and ``-(L - s)(X) = I - E`` are both positive definite, a Lyapunov
certificate that the abscissa is below ``s``; ``X`` with a negative eigenvalue is
impossible when the abscissa is below ``s`` (then ``-(L - s)^{-1}`` maps the positive
definite ``I - E`` to a semidefinite stack), so the abscissa is at least ``s``.  Anything
else is reported as inconclusive, never guessed.  Cheaper when it decides, and tried
first: the Perron vector of the spectrum estimate, whose Collatz-Wielandt bounds (with a
bound on their rounding computed from the operands) bracket the spectrum on both sides.
When they do not decide, dense solves run on modes scaled by a diagonal similarity from
the Perron pair (:func:`perron_scaled`), exact and spectrum-preserving, which keeps
non-normal modes from defeating the residual test.

Dense equations use the Kronecker matrix.  In continuous time, when the chain has a unique
stationary distribution :math:`\pi`, they are written in aggregated coordinates
``y = sum_i X_i``, ``z_k = X_k - pi_k y``: the chain part then acts on ``z`` alone and is
never added to the (possibly much smaller) mode dynamics of ``y``, which keeps the slow
eigenvalue accurate under switching rates far above the modes' own rates.  From
:data:`DENSE_LIMIT` unknowns on, equations are solved matrix-free by GMRES (continuous
time preconditioned by one Lyapunov solve per mode, the regular splitting of Damm and
Hinrichsen) and spectra estimated by ARPACK, with BLAS limited to one thread inside those
loops (:func:`single_thread`), where the many small products otherwise lose more time to
thread synchronisation than they gain.

The module is about 880 lines because it is one idea: the certificates (shifted solves
and Perron-vector bounds) and the solves they check belong together, and splitting them
would make each half import the other's internals.

T. Damm, *Rational Matrix Equations in Stochastic Control*, Springer, 2004.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from . import _markov
from ._linalg import sym
from ._threads import blas_threads
from ._validation import check_option

#: Number of second-moment unknowns N n^2 up to which dense Kronecker matrices are used.
#: Chosen by ``benchmarks/bench_moments.py --switch`` (min of 5 runs, 2 shared cores, one
#: BLAS thread in both paths): the steady-state solve was faster dense up to 288 unknowns
#: (n = 12, N = 2: dense 4.8 ms, matrix-free 6.9 ms) and matrix-free from 392 on (n = 14,
#: N = 2: 7.5 ms vs 5.4 ms; n = 20, N = 2: 36 ms vs 11 ms).  The certified stability test
#: is faster matrix-free already from about 100 unknowns (n = 12, N = 2: 37 ms vs 7.6 ms),
#: but up to this limit its dense form costs at most tens of milliseconds and keeps the
#: tighter tolerance (ABSCISSA_RTOL instead of PERRON_RTOL) and the aggregated
#: coordinates that make fast switching exact, so one switch serves both.
DENSE_LIMIT = 300

#: Krylov subspace size of the matrix-free (ARPACK) spectrum estimate.
ARNOLDI_NCV = 30

#: Restarts of the one-eigenvalue ARPACK estimate before the wider search for several
#: (:func:`_arnoldi_estimate`).  An abscissa of several eigenvalues at once (the own-flag
#: platoon loop of four followers whose decay constraint is active for each) does not
#: converge with one: 20 N n^2 restarts took 520 000 operator applications (75 s) where
#: the wider search then took seconds; the isolated loop of six followers (9216 unknowns)
#: converged in under 1000.
ARNOLDI_FIRST_RESTARTS = 1500

#: Relative residual that the iterative steady-state solver must reach.
STEADY_RTOL = 1e-12

#: Target relative half-width of the certified bracket on the spectral abscissa (radius).
ABSCISSA_RTOL = 1e-6

#: Target relative half-width of the bracket matrix-free, where shifted solves near the
#: abscissa are slow (GMRES on a nearly singular system): a Collatz-Wielandt bracket from
#: the ARPACK Perron vector this narrow is accepted, and probes are placed this far out.
PERRON_RTOL = 1e-4

#: Spectral norm of every block of the residual below which a shifted solve decides.
CERTIFICATE_RESIDUAL = 0.5

#: Relative residuals asked of GMRES in a certificate solve, in turn: the decision needs
#: only the true residual bound below CERTIFICATE_RESIDUAL, which is checked on each
#: result (the preconditioned residual that GMRES controls can hide a larger true one).
CERTIFICATE_RTOLS = (1e-4, 1e-8, 1e-12)

#: Power-iteration steps of the splitting test tried before a matrix-free shifted solve,
#: and the relative margin from 1 that its Collatz-Wielandt ratios must clear.
SPLITTING_STEPS = 25
SPLITTING_MARGIN = 1e-6

#: Ratio of the largest rate to the modes' size beyond which the dense spectrum goes
#: straight to aggregated coordinates (the mode-coordinate certificate's rounding bound
#: grows with the rates; below this ratio it stays under ABSCISSA_RTOL for moderately
#: conditioned Perron vectors).
FAST_SWITCHING = 1e4

#: Unknowns up to which ``ms_stability(method="auto")`` repeats a matrix-free analysis
#: densely when its certified bracket is wider than PERRON_RTOL (fast switching, nearly
#: defective Perron vectors): under a second at 1152 unknowns on two cores.
DENSE_FALLBACK_LIMIT = 1200

#: Largest exponent of the powers of two by which :func:`perron_scaled` scales one
#: coordinate (either way): large enough to bring the Perron eigenvector of the modes
#: that non-normality makes hardest for the dense test (upper-triangular, off-diagonal
#: entries a hundred times the diagonal) to a condition of a few units.
PERRON_SCALE_EXP = 30

#: Bisection steps at most when the spectrum estimate cannot be certified directly.
BISECTION_STEPS = 120

#: BLAS threads inside the matrix-free Krylov loops and the dense solves of at most
#: DENSE_LIMIT unknowns (None: leave BLAS alone).  One thread is faster there, several-fold
#: on a loaded machine: see ``benchmarks/bench_moments.py --threads``.
KRYLOV_BLAS_THREADS: int | None = 1

EPS = np.finfo(float).eps


#: Unknowns below which the BLAS thread limit is skipped: OpenBLAS runs a product of
#: m x k by k x n on one thread anyway while m n k is below 4 * 65536 (its
#: ``GEMM_MULTITHREAD_THRESHOLD`` times ``SMP_THRESHOLD_MIN``), and setting the limit costs
#: tens of microseconds, more than a whole tiny analysis.
SMALL_BLAS = 64


#: Unknowns up to which the dense Perron vector comes with the eigenvalues (LAPACK's
#: ``geev`` with vectors costs about 1.4 times the eigenvalues alone at 18 unknowns and
#: 1.7 times at 48, where two inverse-iteration solves are cheaper).
SMALL_EIG = 16


@contextlib.contextmanager
def single_thread(size: int | None = None) -> Iterator[None]:
    """Limit BLAS to ``KRYLOV_BLAS_THREADS`` for the small products of Krylov loops.

    ``size`` (number of unknowns) below :data:`SMALL_BLAS` leaves BLAS alone.
    """
    if size is not None and size < SMALL_BLAS:
        yield
        return
    with blas_threads(KRYLOV_BLAS_THREADS):
        yield


def _frobenius(X: np.ndarray) -> np.ndarray:
    """Frobenius norm of each matrix of a stack (an upper bound on its spectral norm)."""
    return np.sqrt(np.einsum("iab,iab->i", X, X))


def noise_cov(sys: Any) -> np.ndarray:
    """Stacked G_i G_i^T, the state-noise intensity (covariance per step in discrete time)."""
    G = sys.stacked.process_noise
    return G @ np.swapaxes(G, 1, 2)


# -- the operator ----------------------------------------------------------------------------
def _apply(A: np.ndarray, Q: np.ndarray, discrete: bool, X: np.ndarray) -> np.ndarray:
    if discrete:
        return _chain(Q, A @ X @ np.swapaxes(A, 1, 2))
    return A @ X + X @ np.swapaxes(A, 1, 2) + _chain(Q, X)


def _chain(Q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``sum_j q_ji X_j`` for every i, as one matrix product: with 64 modes of 12 x 12 the
    equivalent ``einsum`` took 0.5 ms a call, a quarter of the time of a matrix-free
    analysis's operator applications."""
    return (Q.T @ X.reshape(X.shape[0], -1)).reshape(X.shape)


def apply_operator(sys: Any, X: np.ndarray) -> np.ndarray:
    """The second-moment operator applied to a stack ``X`` of shape (N, n, n).

    Continuous time: ``L(X)_i = A_i X_i + X_i A_i^T + sum_j q_ji X_j``.
    Discrete time: ``T(X)_j = sum_i p_ij A_i X_i A_i^T``.
    """
    return _apply(sys.stacked.A, sys.generator, sys.isdtime(), X)


def _kron_sums(A: np.ndarray) -> np.ndarray:
    """The stack of ``A_i kron I + I kron A_i`` (row-major vec), built in one broadcast."""
    N, n = A.shape[0], A.shape[1]
    eye = np.eye(n)
    K = (A[:, :, None, :, None] * eye[None, None, :, None, :]
         + eye[None, :, None, :, None] * A[:, None, :, None, :])
    return K.reshape(N, n * n, n * n)


def moment_matrix(A: np.ndarray, Q: np.ndarray, discrete: bool) -> np.ndarray:
    N, m = A.shape[0], A.shape[1] ** 2
    if discrete:
        blocks = (A[:, :, None, :, None] * A[:, None, :, None, :]).reshape(N, m, m)
        # (P^T kron I) blockdiag(A_i kron A_i): block (j, i) is p_ij A_i kron A_i.
        return (Q.T[:, None, :, None] * blocks[None, :, :, :].transpose(0, 2, 1, 3)
                ).reshape(N * m, N * m)
    M = (Q.T[:, None, :, None] * np.eye(m)[None, :, None, :]).reshape(N * m, N * m)
    K = _kron_sums(A)
    for i in range(N):
        M[i * m:(i + 1) * m, i * m:(i + 1) * m] += K[i]
    return M


def operator_matrix(sys: Any) -> np.ndarray:
    """Dense matrix of the second-moment operator on ``vec`` of the stacked moments.

    The ordering is row-major ``X.reshape(-1)`` of the (N, n, n) stack; the matrix is
    ``blockdiag(I kron A_i + A_i kron I) + Q^T kron I`` in continuous time and
    ``(P^T kron I) blockdiag(A_i kron A_i)`` in discrete time.
    """
    return moment_matrix(sys.stacked.A, sys.generator, sys.isdtime())


def operator_sparse(sys: Any) -> scipy.sparse.csr_matrix:
    """Sparse form of the continuous-time operator, for matrix exponentials at scale."""
    n = sys.nstates
    eye_n = scipy.sparse.identity(n, format="csr")
    blocks = [scipy.sparse.kron(Ai, eye_n) + scipy.sparse.kron(eye_n, Ai)
              for Ai in sys.stacked.A]
    return (scipy.sparse.block_diag(blocks)
            + scipy.sparse.kron(sys.generator.T, scipy.sparse.identity(n * n))).tocsr()


class LyapunovBlocks:
    """Solves (A_i + (q_ii - s)/2 I) Z + Z (A_i + (q_ii - s)/2 I)^T = Y_i, Schur forms once."""

    def __init__(self, A: np.ndarray, Q: np.ndarray, shift: float = 0.0) -> None:
        n = A.shape[1]
        shifted = A + 0.5 * (np.diag(Q) - shift)[:, None, None] * np.eye(n)
        self.schur = [scipy.linalg.schur(Ai, output="real") for Ai in shifted]

        self.T = np.stack([T for T, _ in self.schur])
        self.U = np.stack([U for _, U in self.schur])

    def solve(self, Y: np.ndarray) -> np.ndarray:
        # the basis changes as stacked products, the triangular solves mode by mode
        F = np.swapaxes(self.U, 1, 2) @ Y @ self.U
        for i, T in enumerate(self.T):
            Z, scale, info = scipy.linalg.lapack.dtrsyl(T, T, F[i], tranb="T")
            if info < 0:
                raise RuntimeError(f"LAPACK trsyl failed with info={info}")
            F[i] = Z / scale
        return self.U @ F @ np.swapaxes(self.U, 1, 2)


def _splitting(A: np.ndarray, Q: np.ndarray, shift: float
               ) -> tuple[LyapunovBlocks, Callable[[np.ndarray], np.ndarray]]:
    """Regular splitting L - s = D + O (continuous time): D's blocks and X -> D^-1 O(X).

    D(X)_i is the Lyapunov operator of A_i + (q_ii - s)/2 I, O(X)_i = sum_{j != i} q_ji X_j.
    """
    blocks = LyapunovBlocks(A, Q, shift)
    off = Q - np.diag(np.diag(Q))

    def coupled(X: np.ndarray) -> np.ndarray:
        return blocks.solve(_chain(off, X))

    return blocks, coupled


def gmres_shifted(A: np.ndarray, Q: np.ndarray, discrete: bool, shift: float,
                  rhs: np.ndarray, rtol: float = STEADY_RTOL, maxiter: int = 200,
                  x0: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """GMRES for (L - s)(X) = rhs or (T - s)(X) = rhs, matrix-free; returns (X, info).

    Continuous time: the regular splitting L - s = D + O with D(X)_i the Lyapunov operator
    of A_i + (q_ii - s)/2 I and O(X)_i = sum_{j != i} q_ji X_j >= 0; when the abscissa is
    below s, rho(D^-1 O) < 1 and GMRES runs on the well-conditioned I + D^-1 O.  ``x0``
    (shape of ``rhs``, default 0) is the starting guess; the stopping test is the same.
    """
    shape = rhs.shape
    dim = rhs.size
    if discrete:
        def matvec(v: np.ndarray) -> np.ndarray:
            X = v.reshape(shape)
            return (X - _apply(A, Q, True, X) / shift).reshape(-1)

        b = (-rhs / shift).reshape(-1)
    else:
        blocks, coupled = _splitting(A, Q, shift)

        def matvec(v: np.ndarray) -> np.ndarray:
            X = v.reshape(shape)
            return (X + coupled(X)).reshape(-1)

        b = blocks.solve(rhs).reshape(-1)
    op = scipy.sparse.linalg.LinearOperator((dim, dim), matvec=matvec, dtype=float)
    with single_thread(), np.errstate(all="ignore"):
        x, info = scipy.sparse.linalg.gmres(op, b, None if x0 is None else x0.reshape(-1),
                                            rtol=rtol, atol=0.0, restart=60, maxiter=maxiter)
    return x.reshape(shape), info


# -- dense shifted solves, aggregated in continuous time -------------------------------------
class DenseOperator:
    """The operator's dense matrix, in aggregated coordinates when that is possible."""

    def __init__(self, A: np.ndarray, Q: np.ndarray, discrete: bool) -> None:
        self.N, self.n = A.shape[0], A.shape[1]
        self.pi = None if discrete or self.N == 1 else _unique_pi(Q)
        if self.pi is None:
            self.M = moment_matrix(A, Q, discrete)
        else:
            self.ref = int(np.argmax(self.pi))
            self.rest = np.array([k for k in range(self.N) if k != self.ref])
            self.M = self._aggregated(A, Q)

    def _aggregated(self, A: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Matrix in coordinates (y, z): y = sum_i X_i, z_k = X_k - pi_k y (k != ref)."""
        N, m, r, F, pi = self.N, self.n**2, self.ref, self.rest, self.pi
        K = _kron_sums(A)
        Kbar = np.einsum("i,iab->ab", pi, K)
        dK = K[F] - K[r]
        M = np.empty((N * m, N * m))
        M[:m, :m] = Kbar
        M[:m, m:] = np.concatenate(list(dK), axis=1)
        M[m:, :m] = np.concatenate(list(pi[F, None, None] * (K[F] - Kbar)), axis=0)
        ff = -np.einsum("a,kxy->axky", pi[F], dK).reshape((N - 1) * m, (N - 1) * m)
        ff += scipy.linalg.block_diag(*K[F])
        # Chain on the sum-zero subspace: (Q^T W)_ak = q_ka - q_ra (its pi-part is zero).
        ff += np.kron((Q[F][:, F] - Q[r, F][None, :]).T, np.eye(m))
        M[m:, m:] = ff
        return M

    def to_vec(self, X: np.ndarray) -> np.ndarray:
        if self.pi is None:
            return X.reshape(-1)
        y = X.sum(axis=0)
        z = X[self.rest] - self.pi[self.rest, None, None] * y
        return np.concatenate([y[None], z]).reshape(-1)

    def from_vec(self, v: np.ndarray) -> np.ndarray:
        N, n = self.N, self.n
        if self.pi is None:
            return v.reshape(N, n, n)
        parts = v.reshape(N, n, n)
        y, z = parts[0], parts[1:]
        X = np.empty((N, n, n))
        X[self.rest] = self.pi[self.rest, None, None] * y + z
        X[self.ref] = self.pi[self.ref] * y - z.sum(axis=0)
        return X

    def solve(self, shift: float, rhs: list[np.ndarray]) -> list[tuple[np.ndarray, float]]:
        """Solve (M - s)(X) = R for each stack R; return each X with its residual bound.

        The bound is the largest Frobenius norm over the modes of the residual plus a
        bound on the rounding of its evaluation; X is symmetrised before it is measured.
        """
        dim = self.M.shape[0]
        Ms = self.M - shift * np.eye(dim)
        B = np.stack([self.to_vec(R) for R in rhs], axis=1)
        with warnings.catch_warnings(), np.errstate(all="ignore"), single_thread(dim):
            warnings.simplefilter("ignore")
            try:
                V = scipy.linalg.lu_solve(scipy.linalg.lu_factor(Ms, check_finite=False), B,
                                          check_finite=False)
            except (ValueError, np.linalg.LinAlgError):
                return [(np.full_like(R, np.nan), np.inf) for R in rhs]
            V = sym(V.T.reshape(len(rhs), self.N, self.n, self.n)).reshape(len(rhs), -1).T
            E = Ms @ V - B
            # Rounding of the residual: dot products of at most `terms` nonzero products.
            terms = 2 * self.n * self.N + self.N + 2
            bound = terms * EPS * (np.abs(Ms) @ np.abs(V) + np.abs(B))
        out = []
        for k in range(len(rhs)):
            res = self._modes_abs(E[:, k]) + self._modes_abs(bound[:, k])
            out.append((self.from_vec(V[:, k]), float(res.max())))
        return out

    def _modes_abs(self, v: np.ndarray) -> np.ndarray:
        """Per-mode Frobenius norm of the stack with coordinates v (an upper bound)."""
        parts = np.abs(v).reshape(self.N, -1)
        if self.pi is None:
            return np.linalg.norm(parts, axis=1)
        y, z = parts[0], parts[1:]
        modes = np.empty_like(parts)
        modes[self.rest] = self.pi[self.rest, None] * y + z
        modes[self.ref] = self.pi[self.ref] * y + z.sum(axis=0)
        return np.linalg.norm(modes, axis=1)

    def estimate(self, discrete: bool) -> float:
        with single_thread(self.M.shape[0]):
            eig = np.linalg.eigvals(self.M)
        return float(np.max(np.abs(eig))) if discrete else float(np.max(eig.real))


def _dense_perron(A: np.ndarray, Q: np.ndarray, discrete: bool
                  ) -> tuple[float, np.ndarray | None]:
    """Spectrum estimate from the plain Kronecker matrix and its Perron vector (or None).

    The extreme eigenvalue ``s`` is real (module doc).  Up to :data:`SMALL_EIG` unknowns
    its eigenvector comes with the eigenvalues; above, where that costs more than the
    eigenvalues alone, from two steps of inverse iteration with ``M - s'``, ``s'`` a hair
    above ``s``, started on the stack of identities (LAPACK's ``getrf``/``getrs``
    directly: a singular pivot gives a non-finite vector, which the caller's certificate
    rejects).
    """
    N, n = A.shape[0], A.shape[1]
    M = moment_matrix(A, Q, discrete)
    if M.shape[0] <= SMALL_EIG:
        eig, vecs = np.linalg.eig(M)
        best = int(np.argmax(np.abs(eig) if discrete else eig.real))
        value = float(abs(eig[best]) if discrete else eig[best].real)
        return value, vecs[:, best].real.reshape(N, n, n)
    with single_thread(M.shape[0]), np.errstate(all="ignore"):
        eig = np.linalg.eigvals(M)
        value = float(np.max(np.abs(eig))) if discrete else float(np.max(eig.real))
        if not np.isfinite(value):
            return value, None
        vectors = _inverse_iteration(M, value, N, left=False)
    return value, None if vectors is None else vectors[0]


def _inverse_iteration(M: np.ndarray, value: float, N: int, left: bool
                       ) -> tuple[np.ndarray, np.ndarray | None] | None:
    """Right (and left) Perron stacks of N modes by two steps of inverse iteration.

    The shift ``s'`` is a hair above ``value``; the iteration starts on the stack of
    identities, and ``M`` is overwritten by the factors of ``M - s'``.  None if the factorization
    fails (a singular pivot gives non-finite vectors, which the callers reject).
    """
    n = round((M.shape[0] // N) ** 0.5)
    M.flat[::M.shape[0] + 1] -= value + 1e-10 * (abs(value) + np.abs(M).max()) + 1e-300
    lu, piv, info = scipy.linalg.lapack.dgetrf(M, overwrite_a=1)
    if info < 0:
        return None
    out = []
    for trans in (0, 1) if left else (0,):
        v = np.broadcast_to(np.eye(n).reshape(-1), (N, n * n)).reshape(-1)
        for _ in range(2):
            v, _ = scipy.linalg.lapack.dgetrs(lu, piv, v, trans=trans)
            v = v / np.abs(v).max()
        out.append(v.reshape(N, n, n))
    return out[0], out[1] if left else None


def perron_scaled(A: np.ndarray, Q: np.ndarray, discrete: bool, value: float) -> np.ndarray:
    """``D^-1 A_i D`` for one diagonal D of powers of two that conditions the Perron pair.

    Non-normal modes can make the Perron eigenvector nearly rank one with entries spread
    over many orders of magnitude, and the eigenvalue so ill-conditioned (about the square
    of the modes' eigenvalue condition) that no shifted solve near it passes the residual
    test.  With right and left Perron stacks ``X`` and ``W`` (eigenvalue near ``value``),
    the similarity ``X_i -> D^-1 X_i D^-1``, ``W_i -> D W_i D`` with ``d_j = (sum_i |X_i|_jj
    / sum_i |W_i|_jj)^(1/4)`` makes the two comparable in every coordinate, which lowers
    the condition ``||X|| ||W|| / <W, X>``.  Like :func:`balanced` it leaves the spectrum
    unchanged and is exact: A is returned as it is unless every scaled entry maps back
    to the original exactly (no overflow or underflow).
    """
    N = A.shape[0]
    with single_thread(N * A.shape[1] ** 2), np.errstate(all="ignore"):
        vectors = _inverse_iteration(moment_matrix(A, Q, discrete), value, N, left=True)
        if vectors is None:
            return A
        x, w = (np.abs(np.diagonal(V, axis1=1, axis2=2)).sum(axis=0) for V in vectors)
        e = 0.25 * (np.log2(x) - np.log2(w))
    finite = np.isfinite(e)
    if not finite.any():
        return A
    e = np.where(np.isnan(e), 0.0, e - np.median(e[finite]))
    e = np.clip(np.round(e), -PERRON_SCALE_EXP, PERRON_SCALE_EXP)
    ratio = 2.0 ** (e[None, :] - e[:, None])
    scaled = A * ratio
    if not (e.any() and np.array_equal(scaled / ratio, A)):
        return A
    return scaled


def _unique_pi(Q: np.ndarray) -> np.ndarray | None:
    try:
        return _markov.stationary_distribution(Q)
    except ValueError:
        return None


# -- the certified spectrum ------------------------------------------------------------------
class Shifted:
    """Shifted solves (L - s)(X) = R of one system, dense or matrix-free, with residuals."""

    def __init__(self, A: np.ndarray, Q: np.ndarray, discrete: bool, dense: bool) -> None:
        self.A, self.Q, self.discrete = A, Q, discrete
        self.dense = DenseOperator(A, Q, discrete) if dense else None
        # Norm-based bound on the rounding of one evaluation of the operator.
        self._scale = (2 * np.linalg.norm(A, axis=(1, 2)).max() if not discrete else
                       np.linalg.norm(A, axis=(1, 2)).max() ** 2) + np.abs(Q).max()

    def solve(self, shift: float, rhs: list[np.ndarray]) -> list[tuple[np.ndarray, float]]:
        if self.dense is not None:
            return self.dense.solve(shift, rhs)
        out = []
        n = self.A.shape[1]
        for R in rhs:
            # GMRES's own residual is that of the preconditioned system; on non-normal
            # modes it can be small while the true one is not, so ask again more tightly.
            for rtol in CERTIFICATE_RTOLS:
                X, _ = gmres_shifted(self.A, self.Q, self.discrete, shift, R, rtol=rtol,
                                     maxiter=5)
                X = sym(X)
                with np.errstate(all="ignore"):
                    E = _apply(self.A, self.Q, self.discrete, X) - shift * X - R
                    norms = np.linalg.norm(X, axis=(1, 2))
                    res = (np.linalg.norm(E, axis=(1, 2))
                           + 8 * n * EPS * (self._scale + abs(shift)) * norms.max())
                res = float(res.max()) if np.all(np.isfinite(res)) else np.inf
                if res < CERTIFICATE_RESIDUAL:
                    break
            out.append((X, res))
        return out

    def sign(self, shift: float, solve: bool = True) -> int:
        """+1 if the abscissa (radius) is certified below ``shift``, -1 if at least, else 0.

        ``solve=False`` stops before the shifted solve (matrix-free: after the splitting
        test).
        """
        if self.dense is None:
            with single_thread():
                quick = splitting_sign(self.A, self.Q, self.discrete, shift)
            if quick:
                return quick
        if not solve:
            return 0
        eye = np.broadcast_to(np.eye(self.A.shape[1]), self.A.shape)
        X, res = self.solve(shift, [-eye])[0]
        return certificate_sign(X, res)


def splitting_sign(A: np.ndarray, Q: np.ndarray, discrete: bool, shift: float,
                   steps: int = SPLITTING_STEPS) -> int:
    """Decide the sign of ``shift - abscissa`` by power iteration on a positive splitting.

    Continuous time: with ``D`` the mode-diagonal part of ``L - s`` (one Lyapunov operator
    per mode, stable when every ``A_i + (q_ii - s)/2 I`` is) and ``O >= 0`` the rest,
    ``P = -D^{-1} O`` is positive and ``L - s`` is stable if and only if ``rho(P) < 1``
    (Damm 2004, ch. 3).  Discrete time: ``P = T / s``.  For a positive definite iterate X,
    ``P(X) < X`` proves ``rho(P) < 1`` and ``P(X) > X`` proves ``rho(P) > 1``
    (Collatz-Wielandt); each step costs one operator application.  0 if undecided.
    """
    n = A.shape[1]
    if discrete:
        def positive(X: np.ndarray) -> np.ndarray:
            return _apply(A, Q, True, X) / shift
    else:
        if np.any(2 * np.linalg.eigvals(A).real.max(axis=1) + np.diag(Q) >= shift):
            return 0
        _, coupled = _splitting(A, Q, shift)

        def positive(X: np.ndarray) -> np.ndarray:
            return -coupled(X)

    X = np.broadcast_to(np.eye(n), A.shape).copy()
    with np.errstate(all="ignore"):
        for _ in range(steps):
            Y = sym(positive(X))
            try:
                w = [scipy.linalg.eigh(Yi, Xi, eigvals_only=True)
                     for Yi, Xi in zip(Y, X, strict=True)]
            except (np.linalg.LinAlgError, ValueError):
                return 0
            if max(wi[-1] for wi in w) < 1 - SPLITTING_MARGIN:
                return 1
            if min(wi[0] for wi in w) > 1 + SPLITTING_MARGIN:
                return -1
            scale = np.abs(Y).max()
            if not (np.isfinite(scale) and scale > 0):
                return 0
            X = Y / scale
    return 0


def certificate_sign(X: np.ndarray, residual: float) -> int:
    """Decide from a solve of (L - s)(X) = -I with the given residual bound (module doc)."""
    if not (residual < CERTIFICATE_RESIDUAL and np.all(np.isfinite(X))):
        return 0
    low = np.linalg.eigvalsh(sym(X))[:, 0]
    margin = 64 * X.shape[1] * EPS * np.linalg.norm(X, axis=(1, 2))
    if np.all(low > margin):
        return 1
    return -1 if np.any(low < -margin) else 0


def _arnoldi_estimate(A: np.ndarray, Q: np.ndarray, discrete: bool
                      ) -> tuple[float, np.ndarray | None]:
    """ARPACK estimate of the abscissa (radius) and its eigenvector (None if not real)."""
    N, n = A.shape[0], A.shape[1]
    dim = N * n * n

    def matvec(v: np.ndarray) -> np.ndarray:
        return _apply(A, Q, discrete, v.reshape(N, n, n)).reshape(-1)

    op = scipy.sparse.linalg.LinearOperator((dim, dim), matvec=matvec, dtype=float)
    # The extreme eigenvalue is real with a semidefinite eigenvector, so one eigenvalue
    # from a start near that cone suffices; asking ARPACK for more slows it several-fold.
    v0 = np.tile(np.eye(n).reshape(-1), N) + 1e-3 * np.random.default_rng(0).standard_normal(dim)
    kwargs = dict(which="LM" if discrete else "LR", v0=v0, tol=1e-12)
    eig, vec = np.array([]), None
    with single_thread():
        for k, ncv, rounds in ((1, ARNOLDI_NCV, 20), (min(6, dim - 2), 4 * ARNOLDI_NCV, 50)):
            cap = ARNOLDI_FIRST_RESTARTS if k == 1 else rounds * dim
            try:
                eig, vec = scipy.sparse.linalg.eigs(op, k=k, ncv=min(dim, ncv),
                                                    maxiter=min(rounds * dim, cap), **kwargs)
                break
            except scipy.sparse.linalg.ArpackNoConvergence as exc:
                eig, vec = exc.eigenvalues, exc.eigenvectors
                if eig.size:
                    break
    if eig.size == 0:
        return np.nan, None
    best = int(np.argmax(np.abs(eig) if discrete else eig.real))
    value = float(np.abs(eig[best]) if discrete else eig[best].real)
    v = vec[:, best]
    if abs(eig[best].imag) > 1e-8 * abs(eig[best]):
        return value, None
    v = v.real if np.abs(v.real).max() >= np.abs(v.imag).max() else v.imag
    return value, sym(v.reshape(N, n, n))


def collatz_wielandt(A: np.ndarray, Q: np.ndarray, discrete: bool, V: np.ndarray | None
                     ) -> tuple[float, float] | None:
    """Proven bounds on the abscissa (radius) from a positive definite stack V.

    With ``L(V)_i - s V_i`` negative definite in every mode, ``V`` is a Lyapunov
    certificate that the abscissa is below ``s``; with it positive semidefinite the
    abscissa is at least ``s`` (``-(L - s)^{-1}`` would map it to ``-V``, outside the cone,
    were the abscissa below ``s``).  The extreme ``s`` are generalized eigenvalues of the
    pairs ``(L(V)_i, V_i)``, widened by a bound on the rounding; tight when ``V`` is the
    (definite) Perron eigenvector.  None if V is not definite.

    The rounding of ``L(V)`` is bounded elementwise by ``gamma_k (|A_i||V_i| + |V_i||A_i|^T
    + sum_j |q_ji||V_j|)`` (discrete: ``gamma_k sum_i p_ij |A_i||V_i||A_i|^T``), ``gamma_k
    = k eps / (1 - k eps)`` with ``k`` the length of the longest dot product (Higham 2002,
    ch. 3); that of the eigenvalue solve by ``2 n eps (||L(V)_i|| + |w| ||V_i||)`` (LAPACK
    Users' Guide, section 4.10).  Both are divided by the smallest eigenvalue of ``V_i``.
    """
    if V is None or not np.all(np.isfinite(V)):
        return None
    V = sym(V)
    V = V if np.trace(V.sum(axis=0)) > 0 else -V
    n, N = A.shape[1], A.shape[0]
    with np.errstate(all="ignore"):
        # eigvalsh reads one triangle: LV and the reduced matrix need no symmetrising (the
        # rounding bound below covers the computed entries of that triangle).
        LV = _apply(A, Q, discrete, V)
        low = np.linalg.eigvalsh(V)[:, 0]
        if not ((low > 0).all() and np.isfinite(LV).all()):
            return None
        try:
            Linv = np.linalg.inv(np.linalg.cholesky(V))
        except np.linalg.LinAlgError:
            return None
        w = np.linalg.eigvalsh(Linv @ LV @ np.swapaxes(Linv, 1, 2))
        err = _apply(np.abs(A), np.abs(Q), discrete, np.abs(V))
        k = 2 * n + N if discrete else n + N + 2
        gamma = k * EPS / (1 - k * EPS)
        wmax = np.abs(w).max(axis=1)
        pad = ((1 + 1e-6) * gamma * _frobenius(err)
               + 2 * n * EPS * (_frobenius(LV) + wmax * _frobenius(V))) / low
        lo, hi = float(np.min(w[:, 0] - pad)), float(np.max(w[:, -1] + pad))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    return lo, hi


def a_priori_bracket(A: np.ndarray, Q: np.ndarray, discrete: bool) -> tuple[float, float]:
    """Bounds on the abscissa (radius) that need no solve.

    Upper: ``d/dt sum_i tr X_i = sum_i tr((A_i + A_i^T) X_i)`` (the chain term sums to
    zero), so the abscissa is at most twice the largest eigenvalue of the ``sym(A_i)``;
    in discrete time the radius is at most the largest ``sigma_max(A_i)^2``.  Lower: the
    operator dominates its mode-diagonal part (the rest is positive), so the abscissa is
    at least the largest ``2 alpha(A_i) + q_ii`` and the radius at least the largest
    ``p_ii rho(A_i)^2``.
    """
    eig = np.linalg.eigvals(A)
    diag = np.diag(Q)
    if discrete:
        hi = float(np.linalg.norm(A, 2, axis=(1, 2)).max() ** 2) * (1 + 1e-12)
        lo = float((diag * np.abs(eig).max(axis=1) ** 2).max()) * (1 - 1e-12)
        return lo, hi
    hi = 2 * float(np.linalg.eigvalsh(sym(A)).max())
    lo = float((2 * eig.real.max(axis=1) + diag).max())
    return lo - 1e-12 * (abs(lo) + np.abs(diag).max()), hi + 1e-12 * abs(hi)


def balanced(A: np.ndarray) -> np.ndarray:
    """``D^-1 A_i D`` for one diagonal D of powers of two that balances ``sum_i |A_i|``.

    A similarity common to all modes leaves the operator's spectrum unchanged (the cone is
    mapped to itself) and is exact in floating point; it tames non-normal A_i whose large
    off-diagonal entries would otherwise swamp the certificate's residual in rounding.
    """
    with np.errstate(all="ignore"):
        total = np.abs(A).sum(axis=0)
        if not np.all(np.isfinite(total)):
            return A
        _, _, _, scale, info = scipy.linalg.lapack.dgebal(total, scale=1, permute=0)
    if info != 0 or not (np.isfinite(scale).all() and (scale > 0).all()):
        return A
    if (scale == 1.0).all():
        return A
    return A * scale[None, None, :] / scale[None, :, None]


def certified_spectrum(A: np.ndarray, Q: np.ndarray, discrete: bool, dense: bool,
                       threshold: float) -> tuple[float, float, float, bool, int]:
    """Certified bracket ``lo <= value <= hi`` on the abscissa (radius), and the verdict.

    First the spectrum estimate's Perron vector is tried as a two-sided certificate
    (:func:`collatz_wielandt`): when its bracket is already as narrow as the target and
    does not contain ``threshold``, that is the answer.  Otherwise the bracket (a priori
    bounds and those Collatz-Wielandt bounds) is narrowed by decisive shifted solves around
    the estimate, then by bisection.

    Returns ``(lo, hi, estimate, tight, below)``: the bracket is proven; ``tight`` is False
    if a shifted solve was inconclusive before the bracket reached the relative width
    ``2 ABSCISSA_RTOL`` (matrix-free ``2 PERRON_RTOL``);
    ``below`` is +1 if the value is proven below ``threshold``, -1 if proven at least
    ``threshold``, 0 if undecided.
    """
    A = balanced(A)
    target = ABSCISSA_RTOL if dense else PERRON_RTOL
    # Absolute floor of the tolerance, from the size of the modes (not of the rates).
    size = float(_frobenius(A).max())
    floor = 1e-12 * (size**2 if discrete else 2 * size) + 1e-300

    def narrow(low: float, high: float, rtol: float = target) -> bool:
        return high - low <= 2 * rtol * max(abs(0.5 * (low + high)), floor)

    # Fast path: the Perron vector of the spectrum estimate as a two-sided certificate.
    # Rates far above the modes' size make its rounding bound too wide to decide
    # (Collatz-Wielandt in the mode coordinates), so dense fast switching goes straight
    # to the aggregated solves.
    est, bounds = np.nan, None
    if not (dense and fast_switching(A, Q, discrete, size)):
        est, bounds = perron_bracket(A, Q, discrete, dense)
        if bounds is not None and narrow(*bounds) and not bounds[0] < threshold <= bounds[1]:
            return bounds[0], bounds[1], est, True, 1 if bounds[1] < threshold else -1
        if dense and np.isfinite(est):
            A = perron_scaled(A, Q, discrete, est)
    shifted = Shifted(A, Q, discrete, dense)
    if shifted.dense is not None and not np.isfinite(est):
        # In aggregated coordinates when possible, where fast switching cannot blur it.
        est = shifted.dense.estimate(discrete)
    lo, hi = a_priori_bracket(A, Q, discrete)
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])

    def narrow_enough(rtol: float = target) -> bool:
        return narrow(lo, hi, rtol)

    def probe(point: float) -> int:
        nonlocal lo, hi
        verdict = shifted.sign(point)
        if verdict > 0:
            hi = min(hi, point)
        elif verdict < 0:
            lo = max(lo, point)
        return verdict

    if np.isfinite(est) and lo < est < hi and not narrow_enough():
        half = 0.999 * target * max(abs(est), floor)
        for side in (1, -1):
            step = half
            # Widen geometrically until the shifted solve on this side of est decides.
            while lo < est + side * step < hi and probe(est + side * step) != side:
                step *= 4.0
    tight = True
    for _ in range(BISECTION_STEPS):
        if narrow_enough():
            break
        if probe(0.5 * (lo + hi)) == 0:
            tight = False
            break
    tight = tight and narrow_enough()
    if hi < threshold:
        below = 1
    elif lo >= threshold:
        below = -1
    else:
        below = shifted.sign(threshold)
    return lo, hi, est, tight, below


def perron_bracket(A: np.ndarray, Q: np.ndarray, discrete: bool, dense: bool
                   ) -> tuple[float, tuple[float, float] | None]:
    """Spectrum estimate and the Collatz-Wielandt bounds of its Perron vector (or None)."""
    with single_thread(A.shape[0] * A.shape[1] ** 2):
        est, V = _dense_perron(A, Q, discrete) if dense else _arnoldi_estimate(A, Q, discrete)
        return est, collatz_wielandt(A, Q, discrete, V)


def fast_switching(A: np.ndarray, Q: np.ndarray, discrete: bool,
                   size: float | None = None) -> bool:
    """Continuous-time rates above FAST_SWITCHING times the modes' (Frobenius) size."""
    if discrete or Q.shape[0] == 1:
        return False
    size = float(_frobenius(A).max()) if size is None else size
    return not discrete and Q.shape[0] > 1 and float(np.abs(Q).max()) > FAST_SWITCHING * size


def decide_below(A: np.ndarray, Q: np.ndarray, discrete: bool, dense: bool,
                 threshold: float, solve: bool = True) -> int:
    """Certified sign of ``threshold - abscissa`` (+1 below, -1 not below, 0 undecided).

    ``solve=False`` uses only the solve-free tests: the a priori bounds and, matrix-free,
    the splitting test.
    """
    lo, hi = a_priori_bracket(A, Q, discrete)
    if lo >= threshold:
        return -1
    if hi < threshold:
        return 1
    return Shifted(balanced(A), Q, discrete, dense).sign(threshold, solve)


# -- the stationary second moment ------------------------------------------------------------
def stationary_rhs(cl: Any, pi: np.ndarray) -> np.ndarray:
    """Right-hand side: L(X) = rhs (continuous) or X - T(X) = rhs (discrete)."""
    R = pi[:, None, None] * noise_cov(cl)
    if cl.isctime():
        return -R
    return np.einsum("ij,iab->jab", cl.generator, R)


def stationary_residual(cl: Any, X: np.ndarray, rhs: np.ndarray) -> float:
    """Relative residual of the stationary equation at X."""
    LX = apply_operator(cl, X)
    if cl.isctime():
        res, scale = LX - rhs, np.linalg.norm(rhs) + np.linalg.norm(LX)
    else:
        res, scale = X - LX - rhs, np.linalg.norm(rhs) + np.linalg.norm(X)
    return float(np.linalg.norm(res) / scale) if scale > 0 else 0.0


def _resolve(method: str, dim: int) -> str:
    check_option(method, "method", ("auto", "dense", "iterative"))
    if method == "auto":
        return "dense" if dim <= DENSE_LIMIT else "iterative"
    return method


def solve_stationary(cl: Any, pi: np.ndarray, method: str = "auto") -> np.ndarray:
    """Stack X solving L(X) = -(pi_i G_i G_i^T)_i (continuous) or X = T(X) + R' (discrete).

    The caller has established mean-square stability; see :func:`certified_stationary`
    for a solve that proves it on the way.
    """
    return certified_stationary(cl, pi, method, certify=False)[0]


def certified_stationary(cl: Any, pi: np.ndarray, method: str = "auto",
                         certify: bool = True) -> tuple[np.ndarray, int]:
    """The stationary moments and, with ``certify``, the sign of the stability certificate.

    The certificate is the shifted solve at s = 0 (continuous) or 1 (discrete) with
    right-hand side -I, decided by :func:`certificate_sign`: +1 proves mean-square
    stability, -1 proves its absence, 0 is inconclusive (sign 0 without ``certify``).
    """
    A, Q, discrete = cl.stacked.A, cl.generator, cl.isdtime()
    shift = 1.0 if discrete else 0.0
    target = -stationary_rhs(cl, pi) if discrete else stationary_rhs(cl, pi)
    rhs = [target]
    if certify:
        rhs.append(-np.broadcast_to(np.eye(cl.nstates), A.shape))
    if _resolve(method, cl.nmodes * cl.nstates**2) == "dense":
        solved = DenseOperator(A, Q, discrete).solve(shift, rhs)
        X = solved[0][0]
    else:
        X, info = gmres_shifted(A, Q, discrete, shift, target)
        X = sym(X)
        residual = stationary_residual(cl, X, stationary_rhs(cl, pi))
        if info != 0 and residual > 1e-9:
            raise RuntimeError(f"steady-state GMRES did not converge (info={info}, "
                               f"relative residual {residual:.2e})")
        if certify:
            solved = [None, Shifted(A, Q, discrete, dense=False).solve(shift, rhs[1:])[0]]
    sign = certificate_sign(*solved[1]) if certify else 0
    return sym(X), sign
