r"""Steps of the moment system of several modes whose matrices are stiff.

The moments of the module docstring of :mod:`mjls.moments` obey one linear ODE
:math:`\dot z = M z` in :math:`z = (\pi, m, X)` (the disturbance held over a step), and a
step of length :math:`h` is :math:`z \mapsto e^{M h} z`.  With several modes the modes
are coupled by the rates :math:`q_{ij}`, so there is no per-mode interval map as with one
mode (:mod:`mjls._vanloan`); and the cost of a polynomial method (``expm_multiply``)
grows with :math:`\|M h\|`, that of scaling and squaring with its logarithm times
:math:`(N n^2)^3`.  A stiff ``A_i`` (eigenvalues from -1 to -1e8) makes both slow.

Here :math:`e^{Mh} z` is computed in the rational Krylov space of the shift-and-invert
matrix :math:`S = (I - \gamma h M)^{-1}` (van den Eshof and Hochbruck, SIAM J. Sci.
Comput. 27(4), 2006): with the Arnoldi relation :math:`S V_k = V_k H_k + \ldots`,
:math:`e^{Mh} z \approx \|z\| V_k \exp((I - H_k^{-1}) / \gamma) e_1`.  Its convergence
does not depend on :math:`\|M h\|` (only on the width of the spectrum's angle), so a
stiff step costs what a mild one does: one factorisation of :math:`I - \gamma h M`
reused by every step of the same length, then a few dozen triangular solves per step.
The solves use the block-triangular structure of :math:`M` (:math:`\pi` drives ``m``
and ``X``; ``m`` drives ``X`` only through the disturbance), so only the diagonal
blocks, which do not depend on the disturbance, are factorised; ``X`` is carried as the
upper triangles of its symmetric blocks, which halves the dimension.  A step is accepted
when successive Krylov approximations agree to ``KRYLOV_RTOL`` or, for a stiffer step,
to the rounding unit times :math:`\|M h\|_1`: the accuracy the data allow (the rounding
of a stiff ``A_i`` alone perturbs the slow moments that much; against a 50-digit
exponential the steps were within it, a dense ``scipy.linalg.expm`` about 5 times
closer).

The module also builds that matrix (:func:`augmented_matrix`) and steps the moments of a
mild loop driven by held disturbance samples (:func:`held_moments`): with the samples as
a held state the matrix is the same at every step, so its exponential is taken once per
step length.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ._lyapunov import DENSE_LIMIT, noise_cov, operator_matrix, operator_sparse, single_thread
from .model import MarkovJumpSystem

#: Relative agreement of successive rational Krylov approximations at which a step stops,
#: unless the data allow less (the rounding unit times ``||M h||_1``).
KRYLOV_RTOL = 1e-12

#: Largest number of packed unknowns ``N n (n + 1) / 2`` of the second moments for which
#: the dense factorisation is made (72 MB at the limit; about as long as a dense product
#: of that size); beyond it ``moment_response`` stays with ``expm_multiply``.
PACKED_LIMIT = 3300

#: Largest rational Krylov space; a step that has not converged there raises.
KRYLOV_MAXDIM = 150

#: The pole ``1 / (gamma h)`` of the shift-and-invert matrix, as ``gamma`` in units of the
#: step (van den Eshof and Hochbruck take ``gamma`` a tenth of the step).
KRYLOV_SHIFT = 0.1


class _ShiftInvert:
    """The solve ``y = (I - gamma h M)^{-1} v`` of the moment system in packed coordinates.

    ``v`` is ``(pi, vec m, upper triangles of X_i)``.  The triangles' off-diagonal entries
    stand for two entries of ``X_i``, so the Lyapunov blocks add the columns of both.
    """

    def __init__(self, cl: MarkovJumpSystem, h: float, gamma: float) -> None:
        N, n = cl.nmodes, cl.nstates
        A = cl.stacked.A
        self.N, self.n, self.g = N, n, gamma * h
        rows, cols = np.triu_indices(n)
        self.rows, self.cols = rows, cols
        upper, lower = rows * n + cols, cols * n + rows
        eye_n = np.eye(n)
        packed = []
        for Ai in A:
            K = np.kron(Ai, eye_n) + np.kron(eye_n, Ai)
            Kp = K[upper][:, upper] + np.where(rows != cols, 1.0, 0.0) * K[upper][:, lower]
            packed.append(Kp)
        nv = rows.size
        self.nv = nv
        Qt = cl.generator.T
        Mx = np.kron(Qt, np.eye(nv)) + scipy.linalg.block_diag(*packed)
        Mm = np.kron(Qt, eye_n) + scipy.linalg.block_diag(*A)
        g = self.g
        self.lu_p = scipy.linalg.lu_factor(np.eye(N) - g * Qt)
        self.lu_m = scipy.linalg.lu_factor(np.eye(N * n) - g * Mm)
        self.lu_x = scipy.linalg.lu_factor(np.eye(N * nv) - g * Mx)
        norm = max(np.abs(Mx).sum(axis=0).max(), np.abs(Mm).sum(axis=0).max())
        self.rtol = max(KRYLOV_RTOL, np.finfo(float).eps * h * norm)
        self.noise = noise_cov(cl)[:, rows, cols]          # (N, nv)
        self.Ed = np.zeros((N, n))

    def pack(self, X: np.ndarray) -> np.ndarray:
        return X[:, self.rows, self.cols].reshape(-1)

    def unpack(self, x: np.ndarray) -> np.ndarray:
        X = np.zeros((self.N, self.n, self.n))
        X[:, self.rows, self.cols] = x.reshape(self.N, self.nv)
        X[:, self.cols, self.rows] = x.reshape(self.N, self.nv)
        return X

    def __call__(self, v: np.ndarray) -> np.ndarray:
        N, n, g = self.N, self.n, self.g
        vp, vm, vx = v[:N], v[N:N + N * n], v[N + N * n:]
        yp = scipy.linalg.lu_solve(self.lu_p, vp)
        ym = scipy.linalg.lu_solve(self.lu_m, vm + g * (self.Ed * yp[:, None]).reshape(-1))
        m = ym.reshape(N, n)
        cross = self.Ed[:, :, None] * m[:, None, :]
        cross = cross + np.swapaxes(cross, 1, 2)
        drive = self.noise * yp[:, None] + cross[:, self.rows, self.cols]
        yx = scipy.linalg.lu_solve(self.lu_x, vx + g * drive.reshape(-1))
        return np.concatenate([yp, ym, yx])


def _krylov_step(solve: _ShiftInvert, v: np.ndarray, gamma: float) -> np.ndarray:
    """``e^{M h} v`` in the rational Krylov space of ``(I - gamma h M)^{-1}``.

    Stops when two successive pairs of approximations agree to ``solve.rtol``.
    """
    beta = float(np.linalg.norm(v))
    if beta == 0.0:
        return v.copy()
    V = np.zeros((KRYLOV_MAXDIM + 1, v.size))
    H = np.zeros((KRYLOV_MAXDIM + 1, KRYLOV_MAXDIM))
    V[0] = v / beta
    previous, agreed = None, 0
    for j in range(KRYLOV_MAXDIM):
        w = solve(V[j])
        for _ in range(2):          # twice is enough (Giraud et al., Numer. Math. 2005)
            c = V[:j + 1] @ w
            w -= c @ V[:j + 1]
            H[:j + 1, j] += c
        H[j + 1, j] = np.linalg.norm(w)
        k = j + 1
        Hk = H[:k, :k]
        # a Ritz value of a non-normal S can lie where exp overflows; such a space is
        # not yet good and the next one is tried
        with np.errstate(over="ignore", invalid="ignore"):
            F = scipy.linalg.expm((np.eye(k) - np.linalg.inv(Hk)) / gamma)
            y = beta * (F[:, 0] @ V[:k])
        if not np.all(np.isfinite(y)):
            previous, agreed = None, 0
        elif previous is not None:
            close = np.linalg.norm(y - previous) <= solve.rtol * np.linalg.norm(y)
            agreed = agreed + 1 if close else 0
        if agreed == 2 or (previous is not None
                           and H[j + 1, j] <= 1e-14 * np.linalg.norm(Hk[:, j])):
            return y
        previous = y if np.all(np.isfinite(y)) else None
        V[j + 1] = w / H[j + 1, j]
    raise RuntimeError(f"the rational Krylov step did not converge in {KRYLOV_MAXDIM} "
                       "dimensions")


def stiff_moments(cl: MarkovJumpSystem, t: np.ndarray, pi0: np.ndarray, m0: np.ndarray,
                  X0: np.ndarray, dist: np.ndarray | None):
    """Moments on ``t`` by rational Krylov steps; ``dist`` is None or sampled (l, T)."""
    N, n, T = cl.nmodes, cl.nstates, t.size
    E = cl.stacked.disturbance
    steps = np.diff(t)
    # one factorisation per step length, with the threads BLAS has; the Krylov loops then
    # run on small products, which extra threads only slow down
    solvers = {key: _ShiftInvert(cl, float(key), KRYLOV_SHIFT)
               for key in {round(float(h), 14) for h in steps}}
    pis, ms, Xs = np.empty((T, N)), np.empty((T, N, n)), np.empty((T, N, n, n))
    pis[0], ms[0], Xs[0] = pi0, m0, X0
    some = next(iter(solvers.values()))
    z = np.concatenate([pi0, m0.reshape(-1), some.pack(X0)])
    with single_thread():
        for k, h in enumerate(steps):
            solve = solvers[round(float(h), 14)]
            solve.Ed = np.zeros((N, n)) if dist is None else E @ dist[:, k]
            z = _krylov_step(solve, z, KRYLOV_SHIFT)
            pis[k + 1], ms[k + 1] = z[:N], z[N:N + N * n].reshape(N, n)
            Xs[k + 1] = some.unpack(z[N + N * n:])
    return pis, ms, Xs


def augmented_matrix(cl: MarkovJumpSystem, d: np.ndarray | None, sparse: bool):
    """Matrix of the linear ODE for z = [pi, vec m, vec X] with d held constant."""
    N, n = cl.nmodes, cl.nstates
    Q = cl.generator
    lib = scipy.sparse if sparse else None
    eye_n = np.eye(n)
    Mmm = scipy.linalg.block_diag(*cl.stacked.A) + np.kron(Q.T, eye_n)
    Mxx = operator_sparse(cl) if sparse else operator_matrix(cl)
    GG = noise_cov(cl).reshape(N, n * n)
    Mxp = scipy.linalg.block_diag(*[g[:, None] for g in GG])  # (N n^2, N)
    Mmp = np.zeros((N * n, N))
    Mxm = np.zeros((N * n * n, N * n))
    if d is not None:
        Ed = cl.stacked.disturbance @ d  # (N, n)
        Mmp = scipy.linalg.block_diag(*[e[:, None] for e in Ed])
        # X_i += E_i d m_i^T + m_i d^T E_i^T, linear in m_i: kron(e, I) m + kron(I, e) m
        Mxm = scipy.linalg.block_diag(
            *[np.kron(e[:, None], eye_n) + np.kron(eye_n, e[:, None]) for e in Ed]
        )
    Mpp = Q.T
    blocks = [[Mpp, None, None], [Mmp, Mmm, None], [Mxp, Mxm, Mxx]]
    if lib is None:
        sizes = [N, N * n, N * n * n]
        out = np.zeros((sum(sizes), sum(sizes)))
        offs = np.cumsum([0, *sizes])
        for r, row in enumerate(blocks):
            for c, blk in enumerate(row):
                if blk is not None:
                    out[offs[r]:offs[r + 1], offs[c]:offs[c + 1]] = blk
        return out
    return scipy.sparse.bmat(
        [[scipy.sparse.csr_matrix(b) if b is not None and not scipy.sparse.issparse(b) else b
          for b in row] for row in blocks], format="csr")


def held_moments(cl, t, pi0, m0, X0, dist):
    """Several modes, a sampled disturbance: the loop with d as a state held over a step.

    On [t_k, t_k+1) the disturbance d_k is constant, so [x; d] follows the loop
    ``[[A_i, E_i], [0, 0]]`` whose moment system has one matrix for every step: its
    exponential is taken once per step length (the matrix of the loop alone depends on
    d_k, and would need an exponential per step).  At each step the d-blocks of the
    augmented moments are set exactly: ``E[d 1_i] = pi_i d_k``,
    ``E[x d^T 1_i] = m_i d_k^T``, ``E[d d^T 1_i] = pi_i d_k d_k^T``.
    """
    N, n, T = cl.nmodes, cl.nstates, t.size
    s = cl.stacked
    l = s.disturbance.shape[2]
    Aa = np.zeros((N, n + l, n + l))
    Aa[:, :n, :n], Aa[:, :n, n:] = s.A, s.disturbance
    Ga = np.concatenate([s.process_noise, np.zeros((N, l, s.process_noise.shape[2]))], axis=1)
    held = MarkovJumpSystem(Aa, np.zeros((N, n + l, 1)), np.zeros((N, 1, n + l)),
                            cl.generator, process_noise=Ga)
    k_size = n + l
    sparse = N * k_size * k_size > DENSE_LIMIT
    M = augmented_matrix(held, None, sparse)
    cache: dict[float, np.ndarray] = {}
    pis, ms, Xs = np.empty((T, N)), np.empty((T, N, n)), np.empty((T, N, n, n))
    pis[0], ms[0], Xs[0] = pi0, m0, X0
    pi, m, X = pi0, m0, X0
    for k in range(T - 1):
        d = dist[:, k]
        ma = np.concatenate([m, pi[:, None] * d], axis=1)
        Xa = np.empty((N, k_size, k_size))
        Xa[:, :n, :n], Xa[:, :n, n:] = X, m[:, :, None] * d
        Xa[:, n:, :n] = np.swapaxes(Xa[:, :n, n:], 1, 2)
        Xa[:, n:, n:] = pi[:, None, None] * np.outer(d, d)
        z = np.concatenate([pi, ma.reshape(-1), Xa.reshape(-1)])
        h = t[k + 1] - t[k]
        if sparse:
            z = scipy.sparse.linalg.expm_multiply(M * h, z)
        else:
            key = round(h, 14)
            if key not in cache:
                cache[key] = scipy.linalg.expm(M * h)
            z = cache[key] @ z
        pi = z[:N]
        m = z[N:N + N * k_size].reshape(N, k_size)[:, :n]
        X = z[N + N * k_size:].reshape(N, k_size, k_size)[:, :n, :n]
        pis[k + 1], ms[k + 1], Xs[k + 1] = pi, m, X
    return pis, ms, Xs
