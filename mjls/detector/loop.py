"""The loop closed through a detector: an ordinary MJLS on the joint chain, and its controller."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from .._chain import categorical, cumulative
from .._linalg import readonly
from .._validation import (
    as_mode_stack,
)
from ..model import MarkovJumpSystem, check_system
from ..simulation import Controller
from .detectors import Detector


def _check_timebase(dt: float | bool, detector: Detector, what: str) -> None:
    """Refuse a detector whose time base differs from ``dt`` (named ``what`` in the error).

    A discrete-time detector moves once per sample, so its transition probabilities mean
    something only at its own ``dt``; converting them to another period is not exact in
    general (a p-th root of a stochastic matrix need not be stochastic), so a mismatch is
    refused rather than converted.  ``dt = True`` (discrete time, period unspecified, as
    in python-control) matches any discrete-time period.
    """
    ctime = dt is not True and dt == 0
    if detector.isctime() != ctime:
        raise ValueError(
            f"detector must be {'continuous' if ctime else 'discrete'}-time as {what} = "
            f"{dt!r} says (a system and its detector must both be continuous-time or both "
            f"discrete-time), got detector.dt = {detector.dt!r}")
    if ctime or dt is True or detector.dt is True:
        return
    if not math.isclose(float(dt), float(detector.dt), rel_tol=1e-12):
        raise ValueError(
            f"detector.dt = {detector.dt!r} must equal {what} = {dt!r}: a discrete-time "
            "detector steps once per sample; build it with that dt")


def check_pair(sys: Any, detector: Any) -> tuple[MarkovJumpSystem, Detector]:
    """The system and a detector of its modes with the same time base (every design's check)."""
    sys = check_system(sys, "sys")
    if not isinstance(detector, Detector):
        raise ValueError(f"detector must be a Detector, got {type(detector).__name__}")
    if detector.nmodes != sys.nmodes:
        raise ValueError(f"detector must have {sys.nmodes} modes (as sys), got "
                         f"{detector.nmodes}")
    _check_timebase(sys.dt, detector, "sys.dt")
    return sys, detector


def _output_gains(sys: MarkovJumpSystem, detector: Detector, gains: Any) -> np.ndarray:
    return as_mode_stack(gains, "gains", detector.noutputs, (sys.ninputs, sys.noutputs))


def detector_feedback(sys: MarkovJumpSystem, detector: Detector, gains: Any
                      ) -> MarkovJumpSystem:
    r"""Close the loop ``u = K_l y`` with the detector output ``l``: an MJLS on the joint chain.

    Joint state ``a = (i, l)`` (order: :meth:`Detector.joint`) has the matrices
    ``A_i + B_i K_l C_i``, process noise ``[B_i K_l D_i, G_i]``, disturbance ``E_i`` and
    output ``C_i``, as :meth:`MarkovJumpSystem.feedback` builds them per mode.

    Parameters
    ----------
    sys : MarkovJumpSystem
        The open-loop system (continuous or discrete time, as the detector).
    detector : Detector
        The detector with ``sys.nmodes`` modes.
    gains : array_like
        One (m, p) gain for every output, or a sequence of M of them (``u = +K y``).

    Returns
    -------
    MarkovJumpSystem
        The loop on the joint chain; mode names ``"<mode>|<output>"``; its ``gains``
        attribute holds the gain of each joint state.

    Raises
    ------
    ValueError
        If the detector has another number of modes, or another time base: continuous
        against discrete time, or a discrete-time ``detector.dt`` other than ``sys.dt``
        (refused, not converted; ``dt=True`` matches any period).  Every detector design
        makes the same check.

    Examples
    --------
    The paper's ACC gains driven by a flag that is wrong 20 % of the time:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])],
    ...     mode_names=["misdetected", "detected"])
    >>> cl = mjls.detector_feedback(sys, mjls.Detector.symmetric(2, 0.2),
    ...                             [[[0, -2.52]], [[-2.61, -1.76]]])
    >>> cl.mode_names[1]
    'misdetected|flag=1'
    >>> bool(mjls.ms_stability(cl).stable)
    True
    """
    sys, detector = check_pair(sys, detector)
    K = _output_gains(sys, detector, gains)
    chain = detector.joint(sys.generator)
    arrays = sys.stacked
    i, l = chain.modes, chain.outputs
    B, C, Kj = arrays.B[i], arrays.C[i], K[l]
    W = np.concatenate([B @ Kj @ arrays.noise[i], arrays.process_noise[i]], axis=2)
    names = [f"{sys.mode_names[a]}|{detector.output_names[b]}" for a, b in zip(i, l,
                                                                              strict=True)]
    cl = MarkovJumpSystem(
        arrays.A[i] + B @ Kj @ C, arrays.disturbance[i], C, chain.generator,
        process_noise=W, disturbance=arrays.disturbance[i], dt=sys.dt, mode_names=names,
        states=sys.state_labels, inputs=sys.disturbance_labels, outputs=sys.output_labels,
        disturbances=sys.disturbance_labels,
        name=f"{sys.name}-detector-loop" if sys.name else None)
    cl.gains = tuple(readonly(k) for k in Kj)
    return cl


class DetectorGain(Controller):
    r"""Static output feedback ``u_k = K_l y_k`` with the output ``l`` of a simulated detector.

    For :func:`mjls.simulate` with the open-loop system: at each sample the controller
    receives the true modes, moves its detector accordingly and applies the gain of the
    detector's output.  Discrete time: ``l_k`` is drawn from ``jump[r_{k-1}, r_k,
    l_{k-1}]``, which is exactly the joint chain.  Continuous time: when the sampled mode
    has changed the output moves by ``jump``, then by ``expm(rates[i] h)`` over the period;
    mode jumps between samples are seen only at the next sample, an :math:`O(h)`
    approximation of the joint chain.

    Parameters
    ----------
    detector : Detector
    gains : array_like
        One (m, p) gain per detector output.
    sample_period : float
        Sample period ``h``; a discrete-time detector must have ``dt`` equal to it (or
        ``dt=True``), and the system it is simulated with must have the detector's time
        base (as :func:`detector_feedback` checks).

    Attributes
    ----------
    outputs : ndarray of int or None
        The detector output of each path at the last sample.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> ctrl = mjls.DetectorGain(mjls.Detector.perfect(2), [[[1.0]], [[2.0]]], 0.1)
    >>> ctrl.reset(2, np.random.default_rng(0))
    >>> ctrl(0.0, np.ones((2, 1)), np.array([0, 1]))
    array([[1.],
           [2.]])
    """

    def __init__(self, detector: Detector, gains: Any, sample_period: float) -> None:
        super().__init__(sample_period)
        if not isinstance(detector, Detector):
            raise ValueError(f"detector must be a Detector, got {type(detector).__name__}")
        if not detector.isctime():
            _check_timebase(self.sample_period, detector, "sample_period")
        self.detector = detector
        self.gains = as_mode_stack(gains, "gains", detector.noutputs)
        self._jump_cum = cumulative(np.asarray(detector.jump))
        self._initial_cum = cumulative(np.asarray(detector.initial))
        if detector.isctime():
            step = np.stack([scipy.linalg.expm(R * self.sample_period)
                             for R in detector.rates])
            self._step_cum = cumulative(np.clip(step, 0.0, None))
        self.outputs: np.ndarray | None = None

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """Check modes, time domain and gain shapes against ``sys``."""
        check_pair(sys, self.detector)
        _output_gains(sys, self.detector, list(self.gains))

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """Forget the detector state; draw its randomness from ``rng``."""
        self._rng, self.outputs, self._modes = rng, None, None

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``K_l y`` for every path, after moving the detector to the current modes."""
        mode = np.asarray(mode)
        u = self._rng.random(mode.shape[0])
        if self.outputs is None:
            l = categorical(self._initial_cum[mode], u)
        else:
            l = self.outputs
            moved = mode != self._modes if self.detector.isctime() else np.ones_like(
                mode, dtype=bool)
            if moved.any():
                l = l.copy()
                l[moved] = categorical(
                    self._jump_cum[self._modes[moved], mode[moved], l[moved]], u[moved])
            if self.detector.isctime():
                l = categorical(self._step_cum[mode, l], self._rng.random(mode.shape[0]))
        self.outputs, self._modes = l, mode
        return np.einsum("pij,pj->pi", self.gains[l], y)
