"""The controller interface of the Monte Carlo loop: one vectorised call serves all paths."""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import as_mode_stack, check_positive

if TYPE_CHECKING:
    from ..model import MarkovJumpSystem

__all__ = ["Controller", "StaticGain"]


class Controller(abc.ABC):
    """Base class for controllers in the Monte Carlo loop, vectorised over paths.

    A controller is called once per sample time with the measurements and mode flags of all
    paths and returns the inputs of all paths, held constant until the next sample
    (zero-order hold).  It may keep per-path internal state (filters, integrators), which it
    allocates in :meth:`reset`.  :func:`simulate` works on a private deep copy per chunk of
    paths, so the object passed in is never modified.

    Parameters
    ----------
    sample_period : float
        The period ``h`` at which the controller samples; the ``timepts`` of
        :func:`simulate` must be uniformly spaced by ``h``.

    Notes
    -----
    Subclasses implement :meth:`__call__` and, if they keep state, :meth:`reset`.  They may
    override :meth:`check_system` to validate their dimensions before a simulation starts.
    For process-based executors they must be picklable (defined at module level).  The
    generator given to :meth:`reset` is tied to the chunk: a controller that draws random
    numbers gives results reproducible for a fixed ``chunk_size``; deterministic controllers
    give results independent of the chunking.

    Examples
    --------
    A proportional controller on the first measured signal:

    >>> import numpy as np, mjls
    >>> class Proportional(mjls.Controller):
    ...     def __init__(self, gain, sample_period):
    ...         super().__init__(sample_period)
    ...         self.gain = gain
    ...     def __call__(self, t, y, mode):
    ...         return self.gain * y[:, :1]
    >>> ctrl = Proportional(-2.0, 0.1)
    >>> ctrl(0.0, np.ones((3, 2)), np.zeros(3, dtype=int))[:, 0]
    array([-2., -2., -2.])
    """

    sample_period: float

    def __init__(self, sample_period: float) -> None:
        self.sample_period = check_positive(sample_period, "sample_period")

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:  # noqa: B027
        """Allocate per-path internal state for ``n_paths`` paths (default: nothing).

        Called once per chunk, on a private deep copy, before the first sample.
        """

    def check_system(self, sys: MarkovJumpSystem) -> None:  # noqa: B027
        """Raise ``ValueError`` if the controller does not fit ``sys`` (default: accept)."""

    @abc.abstractmethod
    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """Inputs ``u`` (n_paths, m) from measurements ``y`` (n_paths, p) and modes (n_paths,)."""


class StaticGain(Controller):
    """Mode-dependent static output feedback ``u_k = K_{r_k} y_k`` under zero-order hold.

    Parameters
    ----------
    gains : array_like
        One (m, p) gain for every mode or a sequence of N gains (sign convention
        ``u = +K y``, as :meth:`MarkovJumpSystem.feedback`).
    sample_period : float
        Sample period ``h``.

    Raises
    ------
    ValueError
        If the gains are not real finite matrices, and when called with a mode outside
        ``0 .. N - 1`` (a negative mode is not read from the end of the list).

    Examples
    --------
    >>> import numpy as np, mjls
    >>> ctrl = mjls.StaticGain([[[0.0, -2.52]], [[-2.61, -1.76]]], sample_period=0.01)
    >>> y = np.array([[1.0, 1.0], [1.0, 1.0]])
    >>> ctrl(0.0, y, np.array([0, 1]))
    array([[-2.52],
           [-4.37]])
    """

    def __init__(self, gains: Any, sample_period: float) -> None:
        super().__init__(sample_period)
        if (isinstance(gains, np.ndarray) and gains.ndim == 3) or (
            isinstance(gains, (list, tuple)) and len(gains) > 0 and np.ndim(gains[0]) == 2
        ):
            self.gains = as_mode_stack(gains, "gains", len(gains))
        else:
            self.gains = as_mode_stack(gains, "gains", 1)

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """Check that there is one gain, or one per mode, of shape (m, p)."""
        count = self.gains.shape[0]
        if count not in (1, sys.nmodes):
            raise ValueError(
                f"gains must be one matrix or {sys.nmodes} matrices (one per mode), got {count}"
            )
        shape = (sys.ninputs, sys.noutputs)
        as_mode_stack(list(self.gains) if count > 1 else self.gains[0], "gains", count, shape)

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``K_{mode} y`` for every path."""
        mode = np.asarray(mode)
        if mode.dtype.kind not in "iu" or mode.shape != np.shape(y)[:1]:
            raise ValueError(
                f"mode must be an integer array of shape ({np.shape(y)[0]},), got "
                f"{mode.dtype} array of shape {mode.shape}"
            )
        count = self.gains.shape[0]
        if mode.size and (mode.min() < 0 or (count > 1 and mode.max() >= count)):
            raise ValueError(
                f"mode must hold mode indices in 0..{count - 1}, got values from "
                f"{mode.min()} to {mode.max()}"
            )
        if count == 1:
            return y @ self.gains[0].T
        return np.einsum("pij,pj->pi", self.gains[mode], y)
