"""Helpers shared by the estimators: rate layouts and the short displays of the results."""

from __future__ import annotations

import html
from collections.abc import Sequence

import numpy as np

#: Largest relative deviation of a time step from the mean step for a log to count as
#: uniformly sampled.
SAMPLE_RTOL = 1e-3


def off_diagonal(N: int) -> tuple[tuple[int, int], ...]:
    """The off-diagonal positions of an N x N generator, row by row."""
    return tuple((i, j) for i in range(N) for j in range(N) if i != j)


def assemble(N: int, pairs: Sequence[tuple[int, int]], rates: np.ndarray) -> np.ndarray:
    """The generator with ``rates`` at ``pairs`` and the diagonal minus the row sums."""
    Q = np.zeros((N, N))
    if pairs:
        Q[tuple(np.array(pairs).T)] = rates
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def diagonal_bounds(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Off-diagonal bounds with the diagonal bounds that the row sums imply."""
    lo, up = lower.copy(), upper.copy()
    off = ~np.eye(lo.shape[0], dtype=bool)
    np.fill_diagonal(lo, -np.where(off, upper, 0).sum(axis=1))
    np.fill_diagonal(up, -np.where(off, lower, 0).sum(axis=1))
    return lo, up


def check_level(value: object, name: str = "confidence") -> float:
    """A real number strictly between 0 and 1."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(
            value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number in (0, 1), got {value!r}")
    if not 0 < value < 1:
        raise ValueError(f"{name} must lie in (0, 1), got {value!r}")
    return float(value)


def matrix_text(M: np.ndarray, indent: int = 4) -> str:
    """A matrix printed with four significant digits, indented."""
    with np.printoptions(precision=4, suppress=True):
        return "\n".join(" " * indent + line for line in str(np.asarray(M)).splitlines())


def matrix_html(M: np.ndarray) -> str:
    """A matrix as an inline HTML table, four significant digits."""
    rows = "".join("<tr>" + "".join(f"<td>{v:.4g}</td>" for v in row) + "</tr>"
                   for row in np.atleast_2d(M))
    return f"<table style='display:inline-table'>{rows}</table>"


def html_block(title: str, rows: Sequence[tuple[str, str]]) -> str:
    """A bold title over a two-column table; the values are HTML already."""
    body = "".join(f"<tr><td>{html.escape(k)}</td><td>{v}</td></tr>" for k, v in rows)
    return f"<div><p><b>{html.escape(title)}</b></p><table>{body}</table></div>"
