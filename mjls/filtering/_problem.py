"""The filtering problem on the joint chain: the checked plant data and the error loop."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from .._linalg import readonly
from .._validation import as_mode_stack
from ..detector.detectors import Detector, JointChain
from ..model import MarkovJumpSystem, check_system
from ..moments import ms_stability


class FilterMatrices(NamedTuple):
    """The stacks of a filter ``dx_f = A x_f + B y``, ``z_hat = C x_f + D y``, one per output.

    Attributes
    ----------
    A : ndarray, shape (M, n, n)
    B : ndarray, shape (M, n, p)
    C : ndarray, shape (M, r, n)
    D : ndarray, shape (M, r, p)

    Examples
    --------
    >>> import numpy as np, mjls
    >>> f = mjls.FilterMatrices(*(np.zeros((1, 1, 1)) for _ in range(4)))
    >>> f.A.shape
    (1, 1, 1)
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


class Problem(NamedTuple):
    """Plant matrices per joint state ``a = (i, l)`` and the chain they live on."""

    sys: MarkovJumpSystem
    detector: Detector
    observed: bool          # True when the filter is told the mode (detector=None)
    chain: JointChain
    A: np.ndarray           # (K, n, n) plant A_i of each joint state
    E: np.ndarray           # (K, n, q) disturbance E_i
    C: np.ndarray           # (K, p, n) measurement C_i
    D: np.ndarray           # (K, p, q) measurement feedthrough D_i
    L: np.ndarray           # (K, r, n) estimated signal L_i
    F: np.ndarray           # (K, r, q) its feedthrough F_i
    estimate: np.ndarray    # (N, r, n) L_i per mode

    @property
    def noutputs(self) -> int:
        return self.detector.noutputs

    @property
    def mode_names(self) -> list[str]:
        sys, det, chain = self.sys, self.detector, self.chain
        if self.observed:
            return [sys.mode_names[i] for i in chain.modes]
        return [f"{sys.mode_names[i]}|{det.output_names[l]}"
                for i, l in zip(chain.modes, chain.outputs, strict=True)]


def problem(sys: Any, estimate: Any, detector: Any, estimate_feedthrough: Any,
            measurement_feedthrough: Any, order: Any) -> Problem:
    """Check the arguments of a filter design and lay the plant out on the joint chain."""
    sys = check_system(sys, "sys")
    N, n = sys.nmodes, sys.nstates
    arrays = sys.stacked
    q = sys.ndisturbances
    if q == 0:
        raise ValueError("sys must have a disturbance input w (its 'disturbance' stack E_i): "
                         "the filter is designed against it")
    if order is not None and order != n:
        raise ValueError(f"order must be None or {n} (full order, the state size of sys): "
                         f"reduced-order filters are not supported, got {order!r}")
    L = as_mode_stack(estimate, "estimate", N, (None, n))
    r = L.shape[1]
    F = (np.zeros((N, r, q)) if estimate_feedthrough is None
         else as_mode_stack(estimate_feedthrough, "estimate_feedthrough", N, (r, q)))
    D = (np.zeros((N, sys.noutputs, q)) if measurement_feedthrough is None
         else as_mode_stack(measurement_feedthrough, "measurement_feedthrough", N,
                            (sys.noutputs, q)))
    observed = detector is None
    if observed:
        detector = Detector.perfect(N, dt=sys.dt)
    elif not isinstance(detector, Detector):
        raise ValueError(f"detector must be None or a mjls.Detector, got "
                         f"{type(detector).__name__}")
    if detector.nmodes != N:
        raise ValueError(f"detector must have {N} modes (as sys), got {detector.nmodes}")
    if detector.isctime() != sys.isctime():
        raise ValueError("detector and sys must both be continuous-time or both discrete-time")
    plant = MarkovJumpSystem(arrays.A, np.zeros((n, 0)), np.eye(n), sys.generator, dt=sys.dt)
    verdict = ms_stability(plant)
    if not verdict.stable:
        raise ValueError(
            f"sys must be mean-square stable (its exact abscissa is {verdict.abscissa:.4g}): "
            "the filter-error loop contains the plant's state, so no filter makes it "
            "mean-square stable; estimate the state of a stabilised loop instead")
    chain = detector.joint(sys.generator)
    i = chain.modes
    return Problem(sys, detector, observed, chain, np.asarray(arrays.A)[i],
                   np.asarray(arrays.disturbance)[i], np.asarray(arrays.C)[i], D[i], L[i], F[i], L)


def loop_matrices(prob: Problem, filt: FilterMatrices
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The error loop's (A, B, C, D) on every joint state, state ``(x, x_f)``."""
    l = prob.chain.outputs
    Af, Bf, Cf, Df = (np.asarray(M)[l] for M in filt)
    top = np.concatenate([prob.A, np.zeros_like(prob.A)], axis=2)
    bottom = np.concatenate([Bf @ prob.C, Af], axis=2)
    A = np.concatenate([top, bottom], axis=1)
    B = np.concatenate([prob.E, Bf @ prob.D], axis=1)
    C = np.concatenate([prob.L - Df @ prob.C, -Cf], axis=2)
    return A, B, C, prob.F - Df @ prob.D


def error_loop(prob: Problem, filt: FilterMatrices) -> tuple[MarkovJumpSystem, np.ndarray]:
    """The filter-error loop as an MJLS on the joint chain, and its feedthrough stack."""
    A, B, C, Dcl = loop_matrices(prob, filt)
    sys = prob.sys
    n = sys.nstates
    states = [*sys.state_labels, *(f"xf[{k}]" for k in range(n))]
    outputs = [f"e[{k}]" for k in range(C.shape[1])]
    loop = MarkovJumpSystem(
        A, B, C, prob.chain.generator, process_noise=B, disturbance=B, dt=sys.dt,
        mode_names=prob.mode_names, states=states, inputs=sys.disturbance_labels,
        outputs=outputs, disturbances=sys.disturbance_labels,
        name=f"{sys.name}-filter-error" if sys.name else None)
    return loop, readonly(Dcl)
