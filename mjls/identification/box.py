"""Boxes of generators: elementwise rate bounds, their vertices and samples.

The argument that a design made at the vertices holds over the whole box is in the
docstring of :mod:`mjls.identification`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_matrix, check_flag, check_generator, check_int, check_positive
from ._common import (
    assemble,
    diagonal_bounds,
    html_block,
    matrix_html,
    matrix_text,
    off_diagonal,
)
from .generator import GeneratorFit

__all__ = ["GeneratorBox", "generator_box"]

#: Most vertices :meth:`GeneratorBox.vertices` returns before asking for ``by_row=True``.
MAX_VERTICES = 1024


@dataclass(frozen=True, eq=False, repr=False)
class GeneratorBox:
    """All generators whose off-diagonal rates lie between two bounds.

    Parameters
    ----------
    lower, upper : array_like, shape (N, N)
        Bounds on the off-diagonal rates, ``0 <= lower[i, j] <= upper[i, j]``.  Their
        diagonals are not used: the diagonal of a generator is minus its row sum; the
        stored arrays carry the implied diagonal bounds.
    nominal : array_like, shape (N, N), optional
        A generator inside the box used as the design point (default: the centre).

    Attributes
    ----------
    uncertain : tuple of (int, int)
        Positions with ``lower < upper``.
    nvertices : int
        ``2 ** len(uncertain)``.

    Examples
    --------
    >>> import mjls
    >>> box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
    >>> box.nvertices, len(box.vertices(by_row=True))
    (4, 2)
    >>> box.vertices()[0]
    array([[-3. ,  3. ],
           [ 0.4, -0.4]])
    >>> bool(box.contains([[-4, 4], [0.5, -0.5]]))
    True
    >>> box
    GeneratorBox: 2 modes, 2 uncertain rates, 4 vertices
      q[0,1] in [3, 5]
      q[1,0] in [0.4, 0.6]
      nominal:
        [[-4.   4. ]
         [ 0.5 -0.5]]
    """

    lower: np.ndarray
    upper: np.ndarray
    nominal: np.ndarray | None = None

    def __post_init__(self) -> None:
        lo = as_matrix(self.lower, "lower")
        N = lo.shape[0]
        if lo.shape != (N, N):
            raise ValueError(f"lower must be a square N x N matrix, got shape {lo.shape}")
        up = as_matrix(self.upper, "upper", (N, N))
        off = ~np.eye(N, dtype=bool)
        if np.any(lo[off] < 0):
            raise ValueError(
                f"lower must have non-negative off-diagonal rates, got {lo[off].min():g}"
            )
        bad = np.argwhere(off & (up < lo))
        if bad.size:
            i, j = bad[0]
            raise ValueError(
                f"upper must be >= lower off the diagonal, got upper[{i}, {j}] = {up[i, j]:g} "
                f"< lower[{i}, {j}] = {lo[i, j]:g}"
            )
        lo, up = diagonal_bounds(np.where(off, lo, 0.0), np.where(off, up, 0.0))
        if self.nominal is None:
            nominal = (lo + up) / 2
        else:
            nominal = np.array(check_generator(self.nominal, "nominal"))
            if nominal.shape != (N, N) or not self._inside(nominal, lo, up, 1e-12):
                raise ValueError(f"nominal must be an {N} x {N} generator inside the box")
        for arr in (lo, up, nominal):
            arr.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", up)
        object.__setattr__(self, "nominal", nominal)

    def _title(self) -> str:
        k = len(self.uncertain)
        return (f"GeneratorBox: {self.nmodes} modes, {k} uncertain rate{'' if k == 1 else 's'}, "
                f"{self.nvertices} vertices")

    def _rows(self) -> list[tuple[str, str]]:
        return [(f"q[{i},{j}]", f"[{self.lower[i, j]:.4g}, {self.upper[i, j]:.4g}]")
                for i, j in off_diagonal(self.nmodes)]

    def __repr__(self) -> str:
        lines = [self._title()] + [f"  {k} in {v}" for k, v in self._rows()]
        return "\n".join([*lines, "  nominal:", matrix_text(self.nominal, 4)])

    def _repr_html_(self) -> str:
        return html_block(self._title(), [*self._rows(), ("nominal", matrix_html(self.nominal))])

    @staticmethod
    def _inside(Q: np.ndarray, lo: np.ndarray, up: np.ndarray, atol: float) -> bool:
        off = ~np.eye(Q.shape[0], dtype=bool)
        rows_ok = np.allclose(Q.sum(axis=1), 0.0, atol=atol * max(1.0, np.abs(Q).max()))
        in_box = np.all(Q[off] >= lo[off] - atol) and np.all(Q[off] <= up[off] + atol)
        return bool(rows_ok and in_box)

    @property
    def nmodes(self) -> int:
        """Number of modes N."""
        return self.lower.shape[0]

    @property
    def uncertain(self) -> tuple[tuple[int, int], ...]:
        """Off-diagonal positions whose rate is not fixed."""
        return tuple(p for p in off_diagonal(self.nmodes) if self.upper[p] > self.lower[p])

    @property
    def nvertices(self) -> int:
        """Number of vertices of the box (2 to the number of uncertain rates)."""
        return 2 ** len(self.uncertain)

    def contains(self, generator: Any, *, atol: float = 1e-12) -> bool:
        """True if ``generator`` is a generator whose rates lie in the box (to ``atol``)."""
        Q = as_matrix(generator, "generator", (self.nmodes, self.nmodes))
        atol = check_positive(atol, "atol", allow_zero=True)
        return self._inside(Q, self.lower, self.upper, atol)

    def _corner(self, choice: dict[tuple[int, int], int]) -> np.ndarray:
        rates = np.array([
            (self.lower, self.upper)[choice.get(p, 0)][p] for p in off_diagonal(self.nmodes)
        ])
        Q = assemble(self.nmodes, off_diagonal(self.nmodes), rates)
        Q.setflags(write=False)
        return Q

    def vertices(self, *, by_row: bool = False) -> tuple[np.ndarray, ...]:
        """Vertex generators of the box.

        Parameters
        ----------
        by_row : bool
            False: all ``2 ** k`` vertices.  True: ``max_i 2 ** k_i`` generators in which
            every corner of every row's box appears (enough for conditions in which mode
            ``i`` involves only row ``i`` of the generator, such as the synthesis LMIs,
            which then appear once each; see the module docstring).

        Returns
        -------
        tuple of ndarray, shape (N, N) each

        Raises
        ------
        ValueError
            If there would be more than ``MAX_VERTICES``.

        Examples
        --------
        >>> import mjls
        >>> box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
        >>> [(float(Q[0, 1]), float(Q[1, 0])) for Q in box.vertices(by_row=True)]
        [(3.0, 0.4), (5.0, 0.6)]
        """
        unc = self.uncertain
        if not check_flag(by_row, "by_row"):
            if 2 ** len(unc) > MAX_VERTICES:
                raise ValueError(
                    f"the box has 2 ** {len(unc)} vertices (more than MAX_VERTICES = "
                    f"{MAX_VERTICES}); use by_row=True"
                )
            return tuple(self._corner(dict(zip(unc, bits, strict=True)))
                         for bits in itertools.product((0, 1), repeat=len(unc)))
        per_row = [[p for p in unc if p[0] == i] for i in range(self.nmodes)]
        corners = [list(itertools.product((0, 1), repeat=len(r))) for r in per_row]
        count = max(len(c) for c in corners)
        out = []
        for v in range(count):
            choice = {}
            for row, options in zip(per_row, corners, strict=True):
                choice.update(zip(row, options[v % len(options)], strict=True))
            out.append(self._corner(choice))
        return tuple(out)

    def sample(self, n: int, *, rng: int | np.random.Generator | None = None) -> np.ndarray:
        """Generators drawn uniformly from the box, shape (n, N, N).

        Examples
        --------
        >>> import mjls
        >>> box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
        >>> Qs = box.sample(100, rng=0)
        >>> Qs.shape, all(box.contains(Q) for Q in Qs)
        ((100, 2, 2), True)
        """
        n = check_int(n, "n")
        rng = np.random.default_rng(rng)
        pairs = off_diagonal(self.nmodes)
        rows, cols = np.array(pairs).T
        rates = rng.uniform(self.lower[rows, cols], self.upper[rows, cols], size=(n, len(pairs)))
        return np.stack([assemble(self.nmodes, pairs, r) for r in rates])


def generator_box(fit: GeneratorFit) -> GeneratorBox:
    """The box of generators spanned by a fit's confidence intervals.

    The nominal generator is the point estimate.  For a box that covers all rates at once
    with a stated probability, fit with ``simultaneous=True``.

    Parameters
    ----------
    fit : GeneratorFit
        From :func:`fit_generator`.

    Returns
    -------
    GeneratorBox

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(0, 0, 1, [[-4, 4], [0.5, -0.5]])
    >>> fit = mjls.fit_generator(mjls.simulate_jumps(sys, 600.0, rng=3),
    ...                          observation="continuous", simultaneous=True)
    >>> box = mjls.generator_box(fit)
    >>> box.nvertices, bool(box.contains(sys.generator))
    (4, True)
    """
    if not isinstance(fit, GeneratorFit):
        raise ValueError(f"fit must be a GeneratorFit, got {type(fit).__name__}")
    return GeneratorBox(fit.lower, fit.upper, nominal=fit.generator)
