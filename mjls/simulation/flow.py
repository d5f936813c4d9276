r"""The exact flow of the linear SDE of one mode over an interval, for any stiffness.

Over an interval of length :math:`s` in mode :math:`i`, with the input :math:`v` held, the
state moves by the affine Gaussian map

.. math::

    x \mapsto \Phi x + \Gamma v + e, \qquad e \sim N(0, \Sigma), \qquad
    \Phi = e^{A_i s},\ \Gamma = \int_0^s e^{A_i r}\,dr\,[B_i\ E_i],\
    \Sigma = \int_0^s e^{A_i r} W_i e^{A_i^T r}\,dr ,

with :math:`W_i = G_i G_i^T`.  Van Loan (IEEE TAC 23(3), 1978) reads all three off the
exponential of :math:`s\,[[A_i, W_i, [B_i\ E_i]], [0, -A_i^T, 0], [0, 0, 0]]`.  That block
matrix holds :math:`e^{-A_i^T s}`, which overflows for a stiff stable mode (``a = -1e4``,
``s = 0.1`` gives :math:`e^{1000}`) and, well before it overflows, buries the slow
components' covariance under the rounding error of the fast ones.  So the block exponential
is only ever evaluated over intervals short enough that :math:`\|H\|_1 s \le` ``THETA``,
by a Taylor polynomial whose remainder is below rounding, and longer intervals are built by
the semigroup law of the affine Gaussian maps (a *triple* :math:`(\Phi, \Gamma, \Sigma)`):
doing the map ``first`` then ``second`` is

.. math::

    \Phi = \Phi_2 \Phi_1,\quad \Gamma = \Phi_2 \Gamma_1 + \Gamma_2,\quad
    \Sigma = \Phi_2 \Sigma_1 \Phi_2^T + \Sigma_2 ,

in which every term is bounded for a stable mode and :math:`\Sigma` is a sum of positive
semidefinite terms (no cancellation).  This is scaling and squaring carried out on the maps
rather than on the exponential.

Intervals cut by the chain's jumps have random lengths.  Their maps come from a table:
with ``s = h_max (sum_j d_j R^-(j+1)) + rho`` (digits ``d_j`` in base ``R``), the map is the
composition of the tabulated maps of ``h_max d_j R^-(j+1)`` and of the Taylor map of the
short remainder ``rho``, all in the same mode (so they commute).  The block matrices, the
triples, their composition and the maps over one long interval are those of
:mod:`mjls._vanloan`, which :func:`mjls.discretize` uses too.
"""

from __future__ import annotations

import numpy as np

from .._linalg import psd_factor
from .._threads import blas_threads
from .._vanloan import Triple, generator, interval_maps, then, triple

#: BLAS threads while the engine runs: its products are small (:mod:`mjls._threads`);
#: parallelism comes from chunks on an executor instead.
ENGINE_BLAS_THREADS = 1

#: Base of the digits of interval lengths in the table of maps.
RADIX = 256

#: Largest ``||H||_1 s`` at which the block exponential is evaluated by its Taylor series.
TAYLOR_THETA = 2.0**-10

#: Degree of that Taylor series: the remainder is below ``theta^5 / 120 < 1e-17``.
TAYLOR_DEGREE = 4


def _put(table: Triple, index, value: Triple) -> None:
    table.phi[index], table.gam[index] = value.phi, value.gam
    if table.sig is not None:
        table.sig[index] = value.sig


class Flow:
    """Exact interval maps of every mode of ``dx = (A x + Bin v) dt + G dw``.

    Parameters
    ----------
    A : ndarray (N, n, n)
    Bin : ndarray (N, n, r)
        Held inputs, here ``[B, E]`` (``m`` columns of ``B``).
    W : ndarray (N, n, n)
        Noise intensities ``G G^T``.
    m : int
        Number of columns of ``Bin`` that are controller inputs.
    h_max : float
        Longest interval asked for.
    """

    def __init__(self, A: np.ndarray, Bin: np.ndarray, W: np.ndarray, m: int,
                 h_max: float) -> None:
        N, n = A.shape[:2]
        r = Bin.shape[2]
        self.n, self.m, self.r = n, m, r
        self.noisy = bool(np.any(W))
        self.A, self.Bin, self.W = A, Bin, (W if self.noisy else None)
        self.H = H = generator(A, Bin, self.W)
        K = H.shape[1]
        self.h_max = float(h_max)
        norm = float(np.abs(H).sum(axis=1).max()) * self.h_max
        self.levels = 0
        while norm / float(RADIX) ** self.levels > TAYLOR_THETA:
            self.levels += 1
        powers = [np.broadcast_to(np.eye(K), H.shape)]
        for k in range(1, TAYLOR_DEGREE + 1):
            powers.append(powers[-1] @ H / k)
        # first block rows of H_i^k / k!, flattened: (N, degree + 1, n K)
        self.taylor_rows = np.stack(powers, axis=1)[:, :, :n, :].reshape(N, TAYLOR_DEGREE + 1, -1)
        # small dense products: more BLAS threads only wait for each other
        with blas_threads(ENGINE_BLAS_THREADS):
            self.table = [self._level(j) for j in range(self.levels)]

    # -- building blocks ---------------------------------------------------------------------
    def _short(self, modes: np.ndarray, lengths: np.ndarray) -> Triple:
        """Maps over lengths with ``||H||_1 s <= TAYLOR_THETA``, from the Taylor polynomial."""
        coef = np.empty((lengths.size, TAYLOR_DEGREE + 1))     # powers of the lengths
        coef[:, 0] = 1.0
        for k in range(1, TAYLOR_DEGREE + 1):
            np.multiply(coef[:, k - 1], lengths, out=coef[:, k])
        K, n = self.H.shape[1], self.n
        F = np.empty((lengths.size, n, K))          # the first block row holds every map
        for i in np.unique(modes):                  # one product per mode
            sel = modes == i
            F[sel] = (coef[sel] @ self.taylor_rows[i]).reshape(-1, n, K)
        return triple(F, n, self.r, self.noisy)

    def _level(self, j: int) -> Triple:
        """Table level ``j``: maps over ``h_max d / R^(j+1)`` for ``d = 0..R-1``, (R, N, ...)."""
        N = self.H.shape[0]
        one = interval_maps(self.A, self.Bin, self.W, self.h_max / float(RADIX) ** (j + 1))
        n, r = self.n, self.r
        phi = np.empty((RADIX, N, n, n))
        gam = np.empty((RADIX, N, n, r))
        sig = np.empty((RADIX, N, n, n)) if self.noisy else None
        phi[0], gam[0] = np.eye(n), 0.0
        phi[1], gam[1] = one.phi, one.gam
        if sig is not None:
            sig[0], sig[1] = 0.0, one.sig
        table = Triple(phi, gam, sig)
        width = 1
        while width < RADIX:           # entries width .. 2 width - 1 from earlier ones
            if width > 1:
                half = table.take(width // 2)
                _put(table, width, then(half, half))
            e = np.arange(1, width)
            if e.size:
                _put(table, width + e, then(table.take(e), table.take(width)))
            width *= 2
        return table

    # -- the maps asked for ------------------------------------------------------------------
    def maps(self, modes: np.ndarray, lengths: np.ndarray) -> Triple:
        """Triples for intervals of the given lengths (``<= h_max``) in the given modes."""
        units = float(RADIX) ** self.levels
        count = np.clip(np.floor(lengths / self.h_max * units), 0, units - 1).astype(np.int64)
        rho = np.clip(lengths - self.h_max * (count / units), 0.0, None)
        T = self._short(modes, rho)
        for j in range(self.levels):
            digit = (count // RADIX ** (self.levels - 1 - j)) % RADIX
            T = then(T, self.table[j].take((digit, modes)))
        return T

    def step(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(Phi, Gamma, L)`` stacks (N, ...) of a step of length ``h`` without jumps.

        ``L L^T = Sigma`` (None without noise).
        """
        N = self.H.shape[0]
        T = self.maps(np.arange(N), np.full(N, float(h)))
        return T.phi, T.gam, None if T.sig is None else psd_factor(T.sig)
