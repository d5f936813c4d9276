r"""State estimation for a Markov jump linear system sampled at period ``h``.

A controller running on a computer sees the continuous-time model of
:class:`~mjls.MarkovJumpSystem`,

.. math::

    dx = (A_i x + B_i u + E_i d)\,dt + G_i\,dw_x, \qquad
    y\,dt = C_i x\,dt + D_i\,dw_y, \qquad i = r(t)

(the source paper's eq. (1) with process noise and a known input added), only at the
sample times :math:`t_k = k h`, with the input held over each period (zero-order hold).
Two things have to be turned into a discrete-time model before a Kalman filter can run.

**The dynamics.**  Over one period with the mode fixed,

.. math::

    x_{k+1} = \Phi_i x_k + \Gamma_i u_k + \Gamma_{d,i} d_k + w_k, \quad
    \Phi_i = e^{A_i h},\;
    [\Gamma_i\;\Gamma_{d,i}] = \int_0^h e^{A_i s} [B_i\; E_i]\,ds,\;
    \operatorname{Cov} w_k = \int_0^h e^{A_i s} G_i G_i^T e^{A_i^T s} ds,

all from matrix exponentials of block matrices (Van Loan 1978, "Computing integrals
involving the matrix exponential", IEEE TAC 23(3)).  The mode chain sampled at the grid is
the discrete-time chain with transition matrix :math:`P = e^{Q h}`.  This is exact when
``A``, ``B``, ``E`` and ``G`` are the same in every mode (the chain then switches only the
measurement, as in the ACC model); otherwise the mode at :math:`t_k` is taken to hold
over the period, which is wrong only on the event of a jump inside it, of probability
:math:`O(h)`.

**The measurement noise.**  White noise has no finite value at an instant.  The sample
delivered at :math:`t_k` is taken to be the average of the measurement over one period,
:math:`y_k = C_i x(t_k) + \frac1h \int_{t_k - h}^{t_k} D_i\,dw_y`, whose noise has
covariance :math:`D_i D_i^T / h` (``measurement="white"``, the default of
:func:`mjls.simulate`, theory notes section 6).  The noise is independent of the state
noise and white across samples; the state inside the average is frozen at
:math:`x(t_k)`, as in the simulator.  A sensor that draws :math:`D_i\,N(0, I)` once
per sample is the quieter model ``measurement="sampled"`` (covariance :math:`D_i D_i^T`).
Only the white convention has a limit as ``h -> 0`` (the continuous-time Kalman-Bucy
filter): the information it delivers per unit time does not depend on ``h``.

**The measurement update** uses the mode of the sample (the perception reports it, as
the source paper assumes): :math:`H = C_i`, :math:`R = R_i`.  A mode in which a channel
has a zero row of :math:`C_i` (in the ACC model the distance channel while the leader is
misdetected) still delivers the other channels, so the update is partial, not skipped.
A channel with a zero row carries no information on the state; if its noise is also
uncorrelated with the informative channels it is independent of everything the filter
estimates and the exact Kalman gain on it is zero.  Such channels are dropped from the
update (:attr:`ModeKalmanFilter.channels`): the result is the exact update, the value the
failed detector reports there (a random number, a stale value, NaN) is never read, and a
noise-free dummy channel cannot make the innovation covariance singular.  A zero-row
channel whose noise is correlated with an informative one does carry information (on that
channel's noise) and is kept, so the update stays exact in every case.

**Implementations.**  :class:`ModeKalmanFilter` runs one path on filterpy's
``KalmanFilter`` (``predict(u, B, F, Q)`` and ``update(z, R, H)``; Labbe, "Kalman and
Bayesian Filters in Python").  :class:`BatchKalmanFilter` runs many paths at once with
stacked NumPy arrays for Monte Carlo studies, with the same equations in the same order
(the Joseph form of the covariance update that filterpy uses); the test suite checks the
two agree to 1e-10 step by step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

from ._linalg import psd_factor
from ._validation import MEASUREMENTS as _MEASUREMENTS
from ._validation import (
    as_matrix,
    as_vector,
    check_int,
    check_measurement,
    check_mode,
    check_positive,
    real_array,
)
from ._vanloan import interval_maps
from .model import MarkovJumpSystem, check_system

__all__ = [
    "BatchKalmanFilter",
    "ModeKalmanFilter",
    "discretize",
    "informative_channels",
]

#: The two conventions for the per-sample measurement noise (module docstring); the one
#: definition is :data:`mjls._validation.MEASUREMENTS`.
MEASUREMENTS = _MEASUREMENTS


def _van_loan(A: np.ndarray, B: np.ndarray, GGT: np.ndarray, h: float):
    """Phi = e^{Ah}, Gamma = int_0^h e^{As} B ds and Qd = int_0^h e^{As} GG^T e^{A^T s} ds.

    Van Loan's block exponential over ``h / 2^k`` composed ``k`` times
    (:func:`mjls._vanloan.interval_maps`), so a stiff stable ``A`` does not overflow.
    """
    noisy = bool(np.any(GGT))
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is reported by the caller
        T = interval_maps(A[None], B[None], GGT[None] if noisy else None, h)
    return T.phi[0], T.gam[0], T.sig[0] if noisy else np.zeros_like(A)


def discretize(
    sys: MarkovJumpSystem, sample_period: float, *, measurement: str = "white"
) -> MarkovJumpSystem:
    r"""Sample a continuous-time MJLS: the discrete-time model a sampled estimator sees.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time system (``dt = 0``).
    sample_period : float
        Sampling and hold period ``h`` (seconds).
    measurement : {'white', 'sampled'}
        Per-sample measurement noise: the one-period average of white noise, covariance
        ``D_i D_i^T / h`` (default, what :func:`mjls.simulate` draws by default), or one
        ``D_i N(0, I)`` draw per sample, covariance ``D_i D_i^T``.

    Returns
    -------
    MarkovJumpSystem
        Discrete-time system with ``dt = h``: ``A_i = e^{A_i h}``, ``B_i`` and
        ``disturbance`` the zero-order-hold integrals, ``process_noise`` a square factor of
        the exact per-step covariance (Van Loan integral; (n, 0) if ``sys`` has none),
        ``noise`` ``D_i / sqrt(h)`` or ``D_i``, ``C_i`` unchanged and transition matrix
        ``e^{Q h}``.  Exact when A, B, E and G do not switch (module docstring).

    Raises
    ------
    ValueError
        If ``sys`` is not a continuous-time MarkovJumpSystem, ``sample_period`` is not
        positive or ``measurement`` is unknown.

    Examples
    --------
    The ACC model at 10 Hz: a double integrator, and the detected mode's distance noise
    ``0.05 / sqrt(0.1)``:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                             [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...                             noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> dsys = mjls.discretize(sys, 0.1)
    >>> dsys.A[0].round(3), dsys.B[0].ravel().round(3)
    (array([[1. , 0.1],
           [0. , 1. ]]), array([0.005, 0.1  ]))
    >>> print(f"{dsys.noise[1][0, 0]:.4f}")
    0.1581
    """
    sys = check_system(sys, "sys", time="continuous")
    h = check_positive(sample_period, "sample_period")
    check_measurement(measurement)
    arrays = sys.stacked
    N, n, m = sys.nmodes, sys.nstates, sys.ninputs
    has_noise = arrays.process_noise.shape[2] > 0
    Phi, BE, W = [], [], []
    for i in range(N):
        G = arrays.process_noise[i]
        P_i, BE_i, Q_i = _van_loan(arrays.A[i], np.hstack([arrays.B[i], arrays.disturbance[i]]),
                                   G @ G.T, h)
        if not (np.all(np.isfinite(P_i)) and np.all(np.isfinite(BE_i))
                and np.all(np.isfinite(Q_i))):
            raise ValueError(
                f"the sampled model of mode {i} overflows: e^(A_{i} h) exceeds the float range "
                f"at sample_period = {h:g} (||A_{i}|| h = {np.linalg.norm(arrays.A[i], 1) * h:.3g}"
                "); use a shorter sample_period"
            )
        Phi.append(P_i)
        BE.append(BE_i)
        W.append(psd_factor(Q_i) if has_noise else np.zeros((n, 0)))
    BE = np.stack(BE)
    P = scipy.linalg.expm(sys.generator * h)
    # e^{Qh} is a stochastic matrix; only its rounding errors are removed here.
    P = np.clip(P, 0.0, None)
    P /= P.sum(axis=1, keepdims=True)
    scale = 1.0 / np.sqrt(h) if measurement == "white" else 1.0
    return MarkovJumpSystem(
        np.stack(Phi), BE[:, :, :m], arrays.C, P, noise=arrays.noise * scale,
        process_noise=np.stack(W), disturbance=BE[:, :, m:], dt=h,
        mode_names=sys.mode_names, states=sys.state_labels, inputs=sys.input_labels,
        outputs=sys.output_labels, disturbances=sys.disturbance_labels,
        name=f"{sys.name}-sampled" if sys.name else None,
    )


def informative_channels(sys: MarkovJumpSystem) -> tuple[np.ndarray, ...]:
    """Measurement channels the Kalman update uses in each mode (module docstring).

    A channel is left out in mode ``i`` when its row of ``C_i`` is zero and its noise is
    uncorrelated with every channel whose row is not: it is then independent of the state
    and of the other channels, and the exact Kalman gain on it is zero.

    Parameters
    ----------
    sys : MarkovJumpSystem

    Returns
    -------
    tuple of ndarray
        For each mode, the sorted indices of the channels kept.

    Examples
    --------
    In the ACC model the misdetected mode keeps only the relative speed:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                             [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...                             noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> mjls.informative_channels(sys)
    (array([1]), array([0, 1]))
    """
    arrays = check_system(sys, "sys").stacked
    out = []
    for C, D in zip(arrays.C, arrays.noise, strict=True):
        blind = ~np.any(C != 0, axis=1)
        RR = D @ D.T
        correlated = np.any(RR[np.ix_(blind, ~blind)] != 0)
        out.append(np.arange(C.shape[0]) if correlated else np.flatnonzero(~blind))
    return tuple(out)


class SampledModel:
    """Per-mode matrices of a discrete-time MJLS as the filters use them."""

    def __init__(self, sys: Any) -> None:
        try:
            check_system(sys, "sys", time="discrete")
        except ValueError as exc:
            if not isinstance(sys, MarkovJumpSystem):
                raise
            raise ValueError(f"{exc}; use mjls.discretize(sys, h) for a continuous-time one"
                             ) from None
        arrays = sys.stacked
        self.sys = sys
        self.F = arrays.A
        self.B = arrays.B
        self.E = arrays.disturbance
        G = arrays.process_noise
        self.Q = G @ np.swapaxes(G, 1, 2)
        self.channels = informative_channels(sys)
        D = arrays.noise
        R = D @ np.swapaxes(D, 1, 2)
        self.H = tuple(C[idx] for C, idx in zip(arrays.C, self.channels, strict=True))
        self.R = tuple(Ri[np.ix_(idx, idx)] for Ri, idx in zip(R, self.channels, strict=True))
        for i, (Ri, idx) in enumerate(zip(self.R, self.channels, strict=True)):
            if idx.size and np.linalg.eigvalsh(Ri)[0] <= 0:
                raise ValueError(
                    f"sys.noise[{i}] must give a positive definite covariance D D^T on the "
                    f"informative channels {idx.tolist()} of mode {i}: a noise-free "
                    "measurement makes the Kalman update singular"
                )

    def initial(self, initial_state: Any, initial_cov: Any) -> tuple[np.ndarray, np.ndarray]:
        n = self.sys.nstates
        x0 = np.zeros(n) if initial_state is None else as_vector(
            initial_state, "initial_state", n)
        if initial_cov is None:
            P0 = np.eye(n)
        else:
            P0 = as_matrix(initial_cov, "initial_cov", (n, n))
            if not np.allclose(P0, P0.T) or np.linalg.eigvalsh(0.5 * (P0 + P0.T))[0] < 0:
                raise ValueError("initial_cov must be symmetric positive semidefinite")
        return x0, P0

    def inputs(self, u: Any, d: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Inputs as arrays of shape ``shape + (m,)`` and ``shape + (l,)`` (zero if None)."""
        m, l = self.sys.ninputs, self.sys.ndisturbances
        return _signal(u, "u", shape, m), _signal(d, "d", shape, l)


def _signal(value: Any, name: str, shape: tuple[int, ...], width: int) -> np.ndarray:
    full = (*shape, width)
    if value is None:
        return np.zeros(full)
    arr = real_array(value, name)
    if arr.shape == (width,) and shape:
        arr = np.broadcast_to(arr, full)
    if arr.shape != full:
        raise ValueError(f"{name} must have shape {full}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite entries")
    return arr


class ModeKalmanFilter:
    r"""Kalman filter for one path of a sampled MJLS whose mode is observed (filterpy).

    At each sample call :meth:`update` with the measurement and the mode reported with
    it, then :meth:`predict` with the input held over the coming period.  The state of
    the filter is that of the underlying ``filterpy.kalman.KalmanFilter`` (attribute
    :attr:`kf`); :attr:`x` and :attr:`P` are convenient views of it.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Discrete-time model, for instance from :func:`discretize`.  ``process_noise``
        gives the per-step state-noise covariance ``G_i G_i^T`` and ``noise`` the
        per-sample measurement covariance ``D_i D_i^T``.
    initial_state : array_like, shape (n,), optional
        Prior mean of the first state (default zero).
    initial_cov : array_like, shape (n, n), optional
        Prior covariance of the first state (default identity).

    Attributes
    ----------
    kf : filterpy.kalman.KalmanFilter
    channels : tuple of ndarray
        Per mode, the measurement channels used (:func:`informative_channels`).

    Raises
    ------
    ValueError
        If ``sys`` is not discrete-time, or the measurement covariance of the informative
        channels of a mode is not positive definite.
    ImportError
        If filterpy is not installed (``pip install mjls[kalman]``).

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                             [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...                             noise=[np.eye(2), np.diag([0.05, 0.5])],
    ...                             process_noise=[[0], [0.5]])
    >>> kf = mjls.ModeKalmanFilter(mjls.discretize(sys, 0.1), initial_cov=np.eye(2))
    >>> kf.update([np.nan, -0.2], mode=0)  # misdetected: the distance is not read
    >>> bool(kf.P[0, 0] == 1.0)  # nothing learnt about the distance
    True
    >>> kf.predict(mode=0, u=[1.0])
    >>> kf.x.round(4)
    array([0.0032, 0.0818])
    """

    def __init__(self, sys: MarkovJumpSystem, initial_state: Any = None,
                 initial_cov: Any = None) -> None:
        try:
            from filterpy.kalman import KalmanFilter
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError(
                "ModeKalmanFilter needs filterpy: pip install 'mjls[kalman]'") from exc
        self._model = SampledModel(sys)
        x0, P0 = self._model.initial(initial_state, initial_cov)
        n, p = sys.nstates, sys.noutputs
        self.kf = KalmanFilter(dim_x=n, dim_z=p, dim_u=sys.ninputs + sys.ndisturbances)
        self.kf.x = x0.reshape(n, 1).copy()
        self.kf.P = P0.copy()
        self.channels = self._model.channels

    @property
    def x(self) -> np.ndarray:
        """Current estimate, shape (n,)."""
        return self.kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """Current error covariance, shape (n, n)."""
        return np.array(self.kf.P)

    def update(self, y: Any, mode: int) -> None:
        """Measurement update with the sample ``y`` (shape (p,)) taken in ``mode``.

        Only the informative channels of the mode are read (:attr:`channels`); with none
        the update leaves the prior unchanged.
        """
        model = self._model
        i = check_mode(mode, model.sys.nmodes, "mode")
        idx = model.channels[i]
        y = real_array(y, "y")
        if y.shape != (model.sys.noutputs,):
            raise ValueError(f"y must have shape ({model.sys.noutputs},), got {y.shape}")
        if idx.size == 0:
            self.kf.update(None)
            return
        z = y[idx]
        if not np.all(np.isfinite(z)):
            raise ValueError(f"y must be finite on the channels {idx.tolist()} of mode {i}")
        self.kf.update(z.reshape(-1, 1), R=model.R[i], H=model.H[i])

    def predict(self, mode: int, u: Any = None, d: Any = None) -> None:
        """Time update over one period with the dynamics of ``mode``.

        Parameters
        ----------
        mode : int
            Mode at the start of the period.
        u : array_like, shape (m,), optional
            Input held over the period (default zero).
        d : array_like, shape (l,), optional
            Known disturbance held over the period (default zero).
        """
        model = self._model
        i = check_mode(mode, model.sys.nmodes, "mode")
        u, d = model.inputs(u, d, ())
        B = np.hstack([model.B[i], model.E[i]])
        self.kf.predict(u=np.concatenate([u, d]).reshape(-1, 1), B=B, F=model.F[i],
                        Q=model.Q[i])


class BatchKalmanFilter:
    r"""The filter of :class:`ModeKalmanFilter` for many paths at once (NumPy, no filterpy).

    The same equations in the same order, on stacked arrays: the estimates ``x`` of shape
    (n_paths, n) and covariances ``P`` of shape (n_paths, n, n).  Paths in the same mode
    are updated together.  The covariance update is filterpy's Joseph form
    ``(I - K H) P (I - K H)^T + K R K^T``.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Discrete-time model (:func:`discretize`).
    n_paths : int
        Number of paths.
    initial_state : array_like, shape (n,) or (n_paths, n), optional
        Prior mean (default zero).
    initial_cov : array_like, shape (n, n), optional
        Prior covariance, the same for every path (default identity).

    Attributes
    ----------
    x : ndarray, shape (n_paths, n)
    P : ndarray, shape (n_paths, n, n)
    channels : tuple of ndarray

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                             [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...                             noise=[np.eye(2), np.diag([0.05, 0.5])],
    ...                             process_noise=[[0], [0.5]])
    >>> bank = mjls.BatchKalmanFilter(mjls.discretize(sys, 0.1), 3)
    >>> y = np.array([[np.nan, -0.2], [0.3, -0.2], [0.3, -0.2]])
    >>> bank.update(y, mode=np.array([0, 1, 1]))
    >>> bank.predict(mode=np.array([0, 1, 1]), u=np.ones((3, 1)))
    >>> bank.P[:, 0, 0].round(4)
    array([1.0092, 0.0316, 0.0316])
    """

    def __init__(self, sys: MarkovJumpSystem, n_paths: int, initial_state: Any = None,
                 initial_cov: Any = None) -> None:
        self._model = model = SampledModel(sys)
        n_paths = check_int(n_paths, "n_paths")
        n = sys.nstates
        if initial_state is not None and np.ndim(initial_state) == 2:
            x0 = real_array(initial_state, "initial_state")
            if x0.shape != (n_paths, n) or not np.all(np.isfinite(x0)):
                raise ValueError(
                    f"initial_state must have shape ({n},) or ({n_paths}, {n}) with finite "
                    f"entries, got shape {x0.shape}")
            _, P0 = model.initial(None, initial_cov)
        else:
            x0, P0 = model.initial(initial_state, initial_cov)
        self.n_paths = int(n_paths)
        self.x = np.array(np.broadcast_to(x0, (self.n_paths, n)))
        self.P = np.array(np.broadcast_to(P0, (self.n_paths, n, n)))
        self.channels = model.channels
        self._eye = np.eye(n)

    def _modes(self, mode: Any) -> np.ndarray:
        r = np.asarray(mode)
        if r.shape != (self.n_paths,) or not np.issubdtype(r.dtype, np.integer):
            raise ValueError(
                f"mode must be an integer array of shape ({self.n_paths},), got "
                f"{r.dtype} array of shape {r.shape}")
        if r.size and (r.min() < 0 or r.max() >= self._model.sys.nmodes):
            raise ValueError(f"mode entries must lie in 0..{self._model.sys.nmodes - 1}")
        return r

    def update(self, y: Any, mode: Any) -> None:
        """Measurement update of every path; ``y`` (n_paths, p), ``mode`` (n_paths,) int."""
        model = self._model
        r = self._modes(mode)
        y = real_array(y, "y")
        if y.shape != (self.n_paths, model.sys.noutputs):
            raise ValueError(
                f"y must have shape ({self.n_paths}, {model.sys.noutputs}), got {y.shape}")
        for i, idx in enumerate(model.channels):
            if idx.size == 0:
                continue
            sel = np.flatnonzero(r == i)
            if sel.size == 0:
                continue
            H, R = model.H[i], model.R[i]
            z = y[np.ix_(sel, idx)]
            if not np.all(np.isfinite(z)):
                raise ValueError(f"y must be finite on the channels {idx.tolist()} of mode {i}")
            x, P = self.x[sel], self.P[sel]
            PHT = P @ H.T
            S = H @ PHT + R
            K = PHT @ np.linalg.inv(S)
            innovation = z - x @ H.T
            self.x[sel] = x + np.einsum("sij,sj->si", K, innovation)
            I_KH = self._eye - K @ H
            self.P[sel] = I_KH @ P @ np.swapaxes(I_KH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)

    def predict(self, mode: Any, u: Any = None, d: Any = None) -> None:
        """Time update of every path; ``u`` (n_paths, m) and ``d`` (l,) or (n_paths, l)."""
        model = self._model
        r = self._modes(mode)
        u, d = model.inputs(u, d, (self.n_paths,))
        F = model.F[r]
        self.x = (np.einsum("sij,sj->si", F, self.x) + np.einsum("sij,sj->si", model.B[r], u)
                  + np.einsum("sij,sj->si", model.E[r], d))
        self.P = F @ self.P @ np.swapaxes(F, 1, 2) + model.Q[r]
