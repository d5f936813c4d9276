"""Small dense linear-algebra helpers shared by every module (one home for each)."""

from __future__ import annotations

import numpy as np


def psd_factor(S: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L L^T = S`` for symmetric positive semidefinite ``S`` (stacked).

    Uses a symmetric eigendecomposition, so singular ``S`` (noise of low rank) is fine;
    eigenvalues below zero, which only round-off produces, are set to zero.
    """
    w, V = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
    return V * np.sqrt(np.clip(w, 0.0, None))[..., None, :]


def sym(M: np.ndarray) -> np.ndarray:
    """The symmetric part ``(M + M^T) / 2`` of a matrix or of a stack of matrices."""
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def readonly(M: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``M`` (results handed to users must not alias solver data)."""
    out = np.array(M, dtype=float)
    out.setflags(write=False)
    return out
