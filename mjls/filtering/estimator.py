r"""Running a designed filter: on sampled records, and inside :func:`mjls.simulate`.

A continuous-time filter :math:`\dot x_f = A_{f,l} x_f + B_{f,l} y` driven by samples
:math:`y_k` held over the period ``h`` (zero-order hold) is, exactly,

.. math::

    x_{f,k+1} = e^{A_{f,l} h} x_{f,k} + \int_0^h e^{A_{f,l} s} ds\, B_{f,l}\, y_k, \qquad
    \hat z_k = C_{f,l} x_{f,k} + D_{f,l} y_k ,

with ``l = l_k`` the detector output at the sample (both maps from
``mjls._vanloan.interval_maps``); a discrete-time filter runs as designed.  The filter is
linear and its matrices depend on the output only, so many paths run as stacked arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import as_matrix, check_positive, real_array
from .._vanloan import interval_maps
from ..detector.loop import DetectorGain
from ..model import MarkovJumpSystem, check_system
from ..simulation import Controller
from ._problem import FilterMatrices
from .result import FilterDesign

__all__ = ["FilterFeedback", "MarkovFilter"]


def _sampled(A: np.ndarray, B: np.ndarray, dt: float | bool, sample_period: Any):
    """The per-sample maps (Phi, Gamma) of a filter with time base ``dt``."""
    if dt is not True and dt == 0:
        if sample_period is None:
            raise ValueError("sample_period is required to run a continuous-time filter on "
                             "samples")
        h = check_positive(sample_period, "sample_period")
        maps = interval_maps(np.asarray(A, dtype=float), np.asarray(B, dtype=float), None, h)
        return maps.phi, maps.gam, h
    if sample_period is not None and dt is not True and \
            not np.isclose(float(sample_period), float(dt)):
        raise ValueError(f"sample_period must be None or the filter's dt = {dt} for a "
                         f"discrete-time filter, got {sample_period!r}")
    return np.asarray(A, dtype=float), np.asarray(B, dtype=float), dt


class MarkovFilter:
    r"""A filter indexed by the detector output, run on samples for many paths at once.

    Parameters
    ----------
    design : FilterDesign or FilterMatrices
        The filter (a design's :attr:`FilterDesign.filter`, or stacks given directly).
    sample_period : float, optional
        Continuous-time filter: the period ``h`` of the samples (exact ZOH, module
        docstring).  Discrete time: None or the filter's ``dt``.
    dt : float or True, optional
        Time base of ``design`` when it is a :class:`FilterMatrices` (0: continuous).

    Attributes
    ----------
    state : ndarray, shape (n_paths, n) or None
        The filter state of every path (after :meth:`reset`).
    phi, gamma : ndarray
        The per-sample maps, one per output.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], disturbance=[[1.0, 0.0]])
    >>> design = mjls.h2_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])
    >>> filt = mjls.MarkovFilter(design, sample_period=0.01)
    >>> zhat = filt.run(np.ones((1, 2000)), np.zeros(2000, dtype=int))
    >>> round(float(zhat[0, -1]), 2)  # the DC gain K / (1 + K) = 0.29 of Kalman's filter
    0.29
    """

    def __init__(self, design: FilterDesign | FilterMatrices, sample_period: Any = None, *,
                 dt: float | bool | None = None) -> None:
        if isinstance(design, FilterDesign):
            filt, base = design.filter, design.error_loop.dt
        elif isinstance(design, FilterMatrices):
            if dt is None:
                raise ValueError("dt is required with a FilterMatrices (0: continuous time)")
            filt, base = design, dt
        else:
            raise ValueError(f"design must be a FilterDesign or FilterMatrices, got "
                             f"{type(design).__name__}")
        self.filter = FilterMatrices(*(np.asarray(M, dtype=float) for M in filt))
        self.phi, self.gamma, self.sample_period = _sampled(self.filter.A, self.filter.B,
                                                            base, sample_period)
        self.noutputs, self.nstates = self.filter.A.shape[:2]
        self.nmeasurements = self.filter.B.shape[2]
        self.state: np.ndarray | None = None

    def reset(self, n_paths: int = 1, initial_state: Any = None) -> None:
        """Start ``n_paths`` paths at ``initial_state`` (n,) (default zero)."""
        x0 = np.zeros(self.nstates) if initial_state is None else as_matrix(
            np.reshape(initial_state, (1, -1)), "initial_state", (1, self.nstates))[0]
        self.state = np.tile(x0, (int(n_paths), 1))

    def _flags(self, flags: Any, n_paths: int) -> np.ndarray:
        l = np.asarray(flags)
        if l.shape != (n_paths,) or l.dtype.kind not in "iu":
            raise ValueError(f"flags must be an integer array of shape ({n_paths},), got "
                             f"{l.dtype} array of shape {l.shape}")
        if l.size and (l.min() < 0 or l.max() >= self.noutputs):
            raise ValueError(f"flags must lie in 0..{self.noutputs - 1} (detector outputs)")
        return l

    def step(self, y: Any, flags: Any) -> np.ndarray:
        """``z_hat_k`` (n_paths, r) from the samples ``y_k`` (n_paths, p); then advance."""
        if self.state is None:
            raise RuntimeError("call reset(n_paths) before the first sample")
        y = real_array(y, "y")
        n_paths = self.state.shape[0]
        if y.shape != (n_paths, self.nmeasurements) or not np.all(np.isfinite(y)):
            raise ValueError(f"y must be finite with shape ({n_paths}, {self.nmeasurements}),"
                             f" got shape {y.shape}")
        l = self._flags(flags, n_paths)
        f = self.filter
        zhat = (np.einsum("kij,kj->ki", f.C[l], self.state)
                + np.einsum("kij,kj->ki", f.D[l], y))
        self.state = (np.einsum("kij,kj->ki", self.phi[l], self.state)
                      + np.einsum("kij,kj->ki", self.gamma[l], y))
        return zhat

    def run(self, y: Any, flags: Any, initial_state: Any = None) -> np.ndarray:
        """Estimates of a whole record from the start: ``y`` (p, T) or (n_paths, p, T).

        ``flags`` (T,) or (n_paths, T): the detector output at each sample.  Returns
        ``z_hat`` (r, T) or (n_paths, r, T).
        """
        y = real_array(y, "y")
        single = y.ndim == 2
        Y = y[None] if single else y
        L = np.asarray(flags)
        L = L[None] if single else L
        if Y.ndim != 3 or L.shape != (Y.shape[0], Y.shape[2]):
            raise ValueError(f"y must be (p, T) or (n_paths, p, T) and flags (T,) or "
                             f"(n_paths, T) to match, got {y.shape} and {np.shape(flags)}")
        self.reset(Y.shape[0], initial_state)
        out = np.stack([self.step(Y[:, :, k], L[:, k]) for k in range(Y.shape[2])], axis=2)
        return out[0] if single else out


class FilterFeedback(Controller):
    r"""Certainty-equivalent feedback ``u = K z_hat`` on a designed filter, for simulation.

    At each sample the controller forms the filter's flag (the mode itself for a
    mode-observed design, ``0`` for a mode-independent one, otherwise the output of the
    design's detector, simulated from the true modes as :class:`mjls.DetectorGain` does),
    removes from ``y`` the response of the plant to its own past inputs, which it
    predicts with the sampled plant matrices of the mode it sees (exact with the mode
    observed, or when ``A``, ``B``, ``C`` and ``L`` do not switch), feeds the rest to the
    filter, and applies ``u = K (z_hat + L x_u)``.

    Parameters
    ----------
    design : FilterDesign
        The filter; its ``plant`` must have the control inputs of the simulated system.
    gain : array_like, shape (m, r)
        ``u = +K z_hat``.
    sample_period : float
        Sample period ``h`` (continuous-time designs are run by exact ZOH).

    Attributes
    ----------
    estimate : ndarray, shape (n_paths, r) or None
        ``z_hat`` of every path at the last sample.

    Raises
    ------
    ValueError
        If the filter does not see the mode and the plant's ``A``, ``B``, ``C`` or the
        estimated ``L`` switch with it (the input response could not be removed), or shapes
        disagree.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], disturbance=[[1.0, 0.0]])
    >>> design = mjls.h2_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])
    >>> ctrl = mjls.FilterFeedback(design, [[-0.5]], 0.05)
    >>> ctrl.reset(2, np.random.default_rng(0))
    >>> ctrl(0.0, np.ones((2, 1)), np.zeros(2, dtype=int)).shape
    (2, 1)
    """

    def __init__(self, design: FilterDesign, gain: Any, sample_period: float) -> None:
        super().__init__(sample_period)
        if not isinstance(design, FilterDesign):
            raise ValueError(f"design must be a FilterDesign, got {type(design).__name__}")
        plant = design.plant
        self.design = design
        self.gain = as_matrix(gain, "gain", (plant.ninputs, design.estimate.shape[1]))
        self.filter = MarkovFilter(design, self.sample_period if plant.isctime() else None)
        arrays = plant.stacked
        if design.detector is not None:
            for name, M in (("A", arrays.A), ("B", arrays.B), ("C", arrays.C),
                            ("estimate", design.estimate)):
                if not np.allclose(M, M[0]):
                    raise ValueError(
                        f"the filter does not see the mode and the plant's {name} switches "
                        "with it: the response to the control input cannot be removed from y")
        self._phi, self._gam, _ = _sampled(arrays.A, arrays.B, plant.dt,
                                           self.filter.sample_period)
        self._detector = None if design.detector is None else DetectorGain(
            design.detector, np.zeros((design.detector.noutputs, 1, plant.noutputs)),
            self.sample_period)
        self._xu: np.ndarray | None = None
        self.estimate: np.ndarray | None = None

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """The plant must have the design plant's modes, time base and dimensions."""
        sys = check_system(sys, "sys")
        p = self.design.plant
        if (sys.nmodes, sys.nstates, sys.ninputs, sys.noutputs, sys.isctime()) != (
                p.nmodes, p.nstates, p.ninputs, p.noutputs, p.isctime()):
            raise ValueError("sys must have the modes, time base and (n, m, p) of the "
                             "design's plant")

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """Fresh filter and input-response states for ``n_paths`` paths."""
        self.filter.reset(n_paths)
        self._xu = np.zeros((n_paths, self.design.plant.nstates))
        if self._detector is not None:
            self._detector.reset(n_paths, rng)

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``u = K z_hat`` for every path; then the filter and input model advance."""
        if self._xu is None:
            raise RuntimeError("call reset(n_paths, rng) before the first sample")
        mode = np.asarray(mode)
        if self._detector is None:
            flags = mode
        else:
            self._detector(t, y, mode)
            flags = self._detector.outputs
        arrays = self.design.plant.stacked
        yu = np.einsum("kij,kj->ki", arrays.C[mode], self._xu)
        zhat = self.filter.step(y - yu, flags) + np.einsum(
            "kij,kj->ki", self.design.estimate[mode], self._xu)
        u = zhat @ self.gain.T
        self.estimate = zhat
        self._xu = (np.einsum("kij,kj->ki", self._phi[mode], self._xu)
                    + np.einsum("kij,kj->ki", self._gam[mode], u))
        return u
