r"""Structured gains: a linear map from free parameters to one gain per mode of a loop.

A gain structure fixes which entries of which gain a design may choose.  It is a linear map
:math:`\theta \in \mathbb{R}^d \mapsto (K_g)_{g < G}` onto a stack of ``G`` gains of shape
(m, p), and an index map :math:`g(i)` from each of the ``N`` modes of the loop's chain to
the gain it uses, so that mode ``i`` applies :math:`K_{g(i)}`.  Mode-dependent gains have
``G = N`` and :math:`g(i) = i`; a mode-independent gain ``G = 1``; gains indexed by a
detector output have :math:`g(a) = l` for the joint state :math:`a = (i, l)`.  Entry masks
fix entries at zero; decentralised gains of a product chain have blocks, block ``k`` a
function of the ``k``-th factor of the joint mode only.

Because the map is linear, the gradient of any cost in the gains maps back to the
parameters by its adjoint (:meth:`GainStructure.project`), and any stack of gains has a
least-squares nearest structured one (:meth:`GainStructure.from_gains`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .._linalg import readonly
from .._validation import check_int

__all__ = ["GainStructure"]


def _mask(mask: Any, count: int, m: int, p: int) -> np.ndarray:
    """The (count, m, p) boolean array of free entries (True: free)."""
    if mask is None:
        return np.ones((count, m, p), dtype=bool)
    arr = np.asarray(mask)
    if arr.dtype != bool:
        raise ValueError(f"mask must be a boolean array (True: free entry), got {arr.dtype}")
    if arr.shape == (m, p):
        return np.broadcast_to(arr, (count, m, p)).copy()
    if arr.shape == (count, m, p):
        return arr.copy()
    raise ValueError(f"mask must have shape ({m}, {p}) or ({count}, {m}, {p}), "
                     f"got {arr.shape}")


def _free_basis(free: np.ndarray) -> np.ndarray:
    """Columns of the identity on the flattened stack at its free entries."""
    flat = np.flatnonzero(free.ravel())
    basis = np.zeros((free.size, flat.size))
    basis[flat, np.arange(flat.size)] = 1.0
    return basis


class GainStructure:
    r"""A linear parametrisation :math:`\theta \mapsto` one (m, p) gain for every mode.

    Build one with the class methods :meth:`mode_dependent`, :meth:`mode_independent`,
    :meth:`indexed` and :meth:`decentralised` rather than the constructor.

    Parameters
    ----------
    basis : array_like, shape (G m p, d)
        Column ``k`` is the (flattened, row-major) gain stack of parameter ``k``.
    index : array_like of int, shape (N,)
        The gain ``0 .. G - 1`` that mode ``i`` of the loop's chain applies.
    shape : tuple of int
        (m, p), the shape of one gain.

    Attributes
    ----------
    nparams : int
        d, the number of free parameters.
    ngains : int
        G, the number of distinct gains.
    nmodes : int
        N, the number of modes of the loop's chain.
    index : ndarray of int
        The gain index of each mode.

    Examples
    --------
    A gain for each of two modes with the (0, 1) entry fixed at zero:

    >>> import numpy as np, mjls
    >>> s = mjls.GainStructure.mode_dependent(2, 1, 2, mask=np.array([[True, False]]))
    >>> s.nparams
    2
    >>> s.gains([-1.0, -2.0])[:, 0, :]
    array([[-1.,  0.],
           [-2.,  0.]])
    """

    def __init__(self, basis: Any, index: Any, shape: tuple[int, int]) -> None:
        m, p = (check_int(v, "shape", minimum=0) for v in shape)
        basis = np.asarray(basis, dtype=float)
        index = np.asarray(index)
        if index.ndim != 1 or index.size == 0 or index.dtype.kind not in "iu":
            raise ValueError(f"index must be a non-empty 1-D integer array, got {index!r}")
        if basis.ndim != 2 or basis.shape[0] % max(m * p, 1) or (m * p == 0 and basis.size):
            raise ValueError(f"basis must have G * {m} * {p} rows, got shape {basis.shape}")
        G = basis.shape[0] // (m * p) if m * p else int(index.max()) + 1
        if index.min() < 0 or index.max() >= G:
            raise ValueError(f"index must lie in 0 .. {G - 1}, got {index.min()} .. "
                             f"{index.max()}")
        self.basis = readonly(basis)
        self.index = index.astype(int)
        self.index.setflags(write=False)
        self.shape = (m, p)
        self.ngains, self.nmodes, self.nparams = G, index.size, basis.shape[1]

    def __repr__(self) -> str:
        m, p = self.shape
        return (f"GainStructure: {self.nparams} parameters, {self.ngains} gains of shape "
                f"({m}, {p}) for {self.nmodes} modes")

    # -- constructors --------------------------------------------------------------------------
    @classmethod
    def mode_dependent(cls, nmodes: int, m: int, p: int, mask: Any = None) -> GainStructure:
        """One free gain per mode (entries outside ``mask`` fixed at zero).

        Parameters
        ----------
        nmodes, m, p : int
            Number of modes and the gain's shape (m, p).
        mask : array_like of bool, optional
            (m, p) for every gain, or (nmodes, m, p): True marks a free entry.

        Returns
        -------
        GainStructure

        Examples
        --------
        >>> import mjls
        >>> mjls.GainStructure.mode_dependent(3, 1, 2).nparams
        6
        """
        N = check_int(nmodes, "nmodes", minimum=1)
        return cls.indexed(np.arange(N), m, p, mask)

    @classmethod
    def mode_independent(cls, nmodes: int, m: int, p: int, mask: Any = None) -> GainStructure:
        """One gain shared by every mode.

        Parameters
        ----------
        nmodes, m, p : int
            Number of modes and the gain's shape (m, p).
        mask : array_like of bool, optional
            (m, p): True marks a free entry.

        Returns
        -------
        GainStructure

        Examples
        --------
        >>> import mjls
        >>> s = mjls.GainStructure.mode_independent(3, 1, 2)
        >>> s.nparams, s.ngains, s.index
        (2, 1, array([0, 0, 0]))
        """
        N = check_int(nmodes, "nmodes", minimum=1)
        return cls.indexed(np.zeros(N, dtype=int), m, p, mask)

    @classmethod
    def indexed(cls, index: Any, m: int, p: int, mask: Any = None) -> GainStructure:
        """Gains indexed by a label of each mode, e.g. the detector output of a joint state.

        Parameters
        ----------
        index : array_like of int, shape (N,)
            The gain ``0 .. G - 1`` of each mode (``G = max(index) + 1``), e.g.
            ``Detector.joint(Q).outputs``.
        m, p : int
            The gain's shape.
        mask : array_like of bool, optional
            (m, p) for every gain, or (G, m, p): True marks a free entry.

        Returns
        -------
        GainStructure

        Examples
        --------
        >>> import mjls
        >>> chain = mjls.Detector.symmetric(2, 0.1).joint([[-1, 1], [2, -2]])
        >>> s = mjls.GainStructure.indexed(chain.outputs, 1, 2)
        >>> s.ngains, s.nmodes
        (2, 4)
        """
        idx = np.asarray(index)
        if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu" or idx.min() < 0:
            raise ValueError(f"index must be a non-empty 1-D array of non-negative integers, "
                             f"got {index!r}")
        m, p = check_int(m, "m", minimum=1), check_int(p, "p", minimum=1)
        free = _mask(mask, int(idx.max()) + 1, m, p)
        return cls(_free_basis(free), idx, (m, p))

    @classmethod
    def decentralised(cls, factors: Any, blocks: Sequence[tuple[Any, Any]], m: int | None = None,
                      p: int | None = None) -> GainStructure:
        """Block gains on a product chain: block ``k`` depends on the ``k``-th factor only.

        Parameters
        ----------
        factors : array_like of int, shape (N, k)
            The factor modes of each joint mode (``product_chain(...).factors``).
        blocks : sequence of k pairs (rows, cols)
            Index arrays of the inputs and measurements of block ``k``; blocks do not
            overlap and the gain is zero outside them.
        m, p : int, optional
            The gain's shape (default: one past the largest row and column index).

        Returns
        -------
        GainStructure
            One gain per joint mode (``G = N``).

        Examples
        --------
        Two vehicles, each with its own flag (two modes) and one input driven by its own
        two measurements:

        >>> import numpy as np, mjls
        >>> factors = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])
        >>> s = mjls.GainStructure.decentralised(factors, [([0], [0, 1]), ([1], [2, 3])])
        >>> s.nparams, s.shape
        (8, (2, 4))
        """
        F = np.asarray(factors)
        if F.ndim != 2 or F.dtype.kind not in "iu" or F.size == 0 or F.min() < 0:
            raise ValueError(f"factors must be an (N, k) array of non-negative integers, "
                             f"got {factors!r}")
        if len(blocks) != F.shape[1]:
            raise ValueError(f"blocks must have one (rows, cols) pair per factor "
                             f"({F.shape[1]}), got {len(blocks)}")
        pairs = [(np.atleast_1d(np.asarray(r, dtype=int)), np.atleast_1d(np.asarray(c, dtype=int)))
                 for r, c in blocks]
        m = max(int(r.max()) for r, _ in pairs) + 1 if m is None else check_int(m, "m", minimum=1)
        p = max(int(c.max()) for _, c in pairs) + 1 if p is None else check_int(p, "p", minimum=1)
        N = F.shape[0]
        columns, taken = [], np.zeros((m, p), dtype=bool)
        for k, (rows, cols) in enumerate(pairs):
            if rows.min() < 0 or rows.max() >= m or cols.min() < 0 or cols.max() >= p:
                raise ValueError(f"block {k} indexes outside a ({m}, {p}) gain")
            cell = np.zeros((m, p), dtype=bool)
            cell[np.ix_(rows, cols)] = True
            if np.any(cell & taken):
                raise ValueError(f"block {k} overlaps an earlier block")
            taken |= cell
            # One parameter per entry of the block and value of its factor, shared by the
            # joint modes with that value.
            for value in np.unique(F[:, k]):
                for a, b in zip(*np.nonzero(cell), strict=True):
                    col = np.zeros((N, m, p))
                    col[F[:, k] == value, a, b] = 1.0
                    columns.append(col.ravel())
        return cls(np.stack(columns, axis=1), np.arange(N), (m, p))

    # -- the map and its adjoint ---------------------------------------------------------------
    def _theta(self, theta: Any) -> np.ndarray:
        t = np.asarray(theta, dtype=float)
        if t.shape != (self.nparams,) or not np.all(np.isfinite(t)):
            raise ValueError(f"theta must be a finite vector of length {self.nparams}, "
                             f"got shape {t.shape}")
        return t

    def stack(self, theta: Any) -> np.ndarray:
        """The (G, m, p) stack of distinct gains for parameters ``theta``."""
        return (self.basis @ self._theta(theta)).reshape(self.ngains, *self.shape)

    def gains(self, theta: Any) -> np.ndarray:
        """The (N, m, p) gain of every mode for parameters ``theta``."""
        return self.stack(theta)[self.index]

    def project(self, dK: Any) -> np.ndarray:
        """The adjoint map: d(cost)/d(theta) from d(cost)/dK_i of every mode (N, m, p)."""
        dK = np.asarray(dK, dtype=float)
        if dK.shape != (self.nmodes, *self.shape):
            raise ValueError(f"dK must have shape {(self.nmodes, *self.shape)}, got {dK.shape}")
        per_gain = np.zeros((self.ngains, *self.shape))
        np.add.at(per_gain, self.index, dK)
        return self.basis.T @ per_gain.ravel()

    def from_gains(self, gains: Any) -> np.ndarray:
        """Parameters whose gains are nearest (least squares over the modes) to ``gains``.

        Parameters
        ----------
        gains : array_like
            One (m, p) gain for every mode, (N, m, p), or a single (m, p) gain.

        Returns
        -------
        ndarray, shape (nparams,)

        Examples
        --------
        The shared gain nearest two mode gains is their mean:

        >>> import mjls
        >>> s = mjls.GainStructure.mode_independent(2, 1, 1)
        >>> s.from_gains([[[1.0]], [[3.0]]])
        array([2.])
        """
        K = np.asarray(gains, dtype=float)
        if K.shape == self.shape:
            K = np.broadcast_to(K, (self.nmodes, *self.shape))
        if K.shape != (self.nmodes, *self.shape) or not np.all(np.isfinite(K)):
            raise ValueError(f"gains must be finite, of shape {self.shape} or "
                             f"{(self.nmodes, *self.shape)}, got {K.shape}")
        T = self.basis.reshape(self.ngains, -1, self.nparams)[self.index].reshape(
            -1, self.nparams)
        return np.linalg.lstsq(T, K.ravel(), rcond=None)[0]
