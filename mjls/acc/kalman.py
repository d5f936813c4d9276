r"""Kalman-filter-based cruise controllers: the filter model and state feedback on the estimate.

The static controllers of the study (PGC, SSC) feed the raw perception ``y_k`` back.
With white measurement noise sampled at ``h = 0.05`` s that sample is very noisy (the
detected-mode speed channel has standard deviation ``0.5 / sqrt(h) = 2.2`` m/s), and
during a misdetection the distance channel is pure noise.  The controllers here first
estimate the error state with the mode-aware Kalman filter of :mod:`mjls.estimation`
(:class:`~mjls.BatchKalmanFilter` on the exact sampled model, :func:`~mjls.discretize`),
which uses the perception's mode flag: in mode 0 it updates with the relative speed only,
in mode 1 with both channels.  Then they act on the estimate :math:`\hat x_{k|k}`:

``KF-PGC``
    The PGC gain of the detected mode, ``u = K_1 \hat x`` in every mode (the filter
    supplies a distance estimate even while the leader is misdetected).
``KF-LQR``
    Certainty-equivalent LQR, ``u = -K \hat x`` with ``K`` from ``control.lqr`` on the
    continuous-time model (A, B) and the study's LQ weights
    (:data:`~mjls.acc.controllers.LQ_WEIGHTS`): the gain of the ideal-perception LQ
    reference, so that the two rows differ by the estimation alone.  Applied at the
    sample period ``h`` under zero-order hold.
``KF-MPC``
    Constrained model predictive control on the same estimate
    (:class:`~mjls.acc.mpc.KalmanMPC`, its own module :mod:`mjls.acc.mpc`).

The factories of the study's registry (``kf_pgc``, ``kf_lqr``, ``kf_mpc``) live with the
other factories in :mod:`mjls.acc.controllers`; the misdetection-rate sweep that compares
these controllers with PGC is :func:`mjls.acc.sweep.misdetection_sweep`.

The filter's model of the leader
--------------------------------
The ego car does not know the leader's acceleration ``d(t)``.  The filter models it as
white noise entering like ``d`` (``G = E sigma``) with intensity
:data:`LEADER_ACCEL_INTENSITY`; without that process noise the filter's covariance of a
double integrator would shrink to zero and the estimate would stop following a leader
that accelerates.  The same filter design serves every scenario (the designer does not
know whether the leader will accelerate).

The filter's prior is the initial error state the study gives every controller
(``Setting.initial_state``) with the covariance :data:`PRIOR_COVARIANCE`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _validation
from .._validation import as_matrix, check_positive
from ..estimation import BatchKalmanFilter, discretize
from ..model import MarkovJumpSystem
from ..simulation import Controller
from .model import LOW_MISDETECTION, acc_system

__all__ = [
    "LEADER_ACCEL_INTENSITY",
    "PRIOR_COVARIANCE",
    "KalmanController",
    "KalmanLQR",
    "KalmanStateFeedback",
    "filter_model",
]

#: Intensity q (m^2/s^3) of the white noise the filter takes the leader's acceleration for.
#: A white noise of intensity q has power q w / pi in the band |omega| < w; with w = 1.6
#: rad/s, the bandwidth of the PGC loop (natural frequency of s^2 + 1.76 s + 2.61), q = 1
#: gives the power 1/2 m^2/s^4 of the sinusoidal leader acceleration of scenarios 2 and 3.
LEADER_ACCEL_INTENSITY = 1.0

#: Prior covariance of the initial error state: 1 m on the distance, 1 m/s on the speed.
PRIOR_COVARIANCE = np.diag([1.0, 1.0])


def filter_model(generator: Any = LOW_MISDETECTION,
                 intensity: float = LEADER_ACCEL_INTENSITY) -> MarkovJumpSystem:
    """The ACC model the filter uses: the leader's acceleration as white process noise.

    Parameters
    ----------
    generator : array_like, shape (2, 2)
        Generator of the mode chain (the filter does not use it: it is told the mode).
    intensity : float
        sigma^2 of the white leader acceleration; ``process_noise = E sigma``.

    Returns
    -------
    MarkovJumpSystem

    Examples
    --------
    >>> from mjls.acc.kalman import filter_model
    >>> filter_model().process_noise[0].ravel()
    array([ 0., -1.])
    """
    sigma = np.sqrt(check_positive(intensity, "intensity", allow_zero=True))
    base = acc_system(generator)
    stacked = base.stacked
    return MarkovJumpSystem(
        stacked.A, stacked.B, stacked.C, base.generator, noise=stacked.noise,
        process_noise=stacked.disturbance * sigma, disturbance=stacked.disturbance,
        mode_names=base.mode_names,
        states=base.state_labels, inputs=base.input_labels, outputs=base.output_labels,
        disturbances=base.disturbance_labels, name="acc-filter-model",
    )


class KalmanController(Controller):
    """A controller that acts on the mode-aware Kalman estimate (base class).

    At each sample ``t_k`` it updates the filter with ``y_k`` and the mode flag, asks
    :meth:`act` for the command from the estimate :math:`\\hat x_{k|k}`, and predicts
    over the hold period with that command.  Subclasses implement :meth:`act`.

    Parameters
    ----------
    model : MarkovJumpSystem
        Continuous-time model the filter is built on (:func:`filter_model`); it is sampled
        at ``sample_period`` with :func:`mjls.discretize`.
    sample_period : float
        Perception period ``h``.
    measurement : {'white', 'sampled'}
        The simulated sensor's noise convention (must match the simulation's).
    initial_state : array_like, shape (n,), optional
        Prior mean (default zero).
    initial_cov : array_like, shape (n, n), optional
        Prior covariance (default :data:`PRIOR_COVARIANCE`).

    Attributes
    ----------
    filter : BatchKalmanFilter
        The filter of the current chunk of paths (after :meth:`reset`).

    Examples
    --------
    A subclass that holds the speed (``u = 0``), run for one sample on two paths, one
    misdetected and one detected.  Only the detected path's measurement tells the filter
    about the distance, so only its distance variance drops below the prior's 1 m^2:

    >>> import numpy as np
    >>> from mjls.acc.kalman import KalmanController, filter_model
    >>> class HoldSpeed(KalmanController):
    ...     def act(self, t, xhat, mode):
    ...         return np.zeros((xhat.shape[0], 1))
    >>> ctrl = HoldSpeed(filter_model(), 0.05, initial_state=[-5.0, -4.0])
    >>> ctrl.reset(2, np.random.default_rng(0))
    >>> ctrl(0.0, np.array([[-5.0, -4.0], [-5.0, -4.0]]), np.array([0, 1]))
    array([[0.],
           [0.]])
    >>> ctrl.filter.P[:, 0, 0].round(3)
    array([1.002, 0.05 ])
    """

    def __init__(self, model: MarkovJumpSystem, sample_period: float, *,
                 measurement: str = "white", initial_state: Any = None,
                 initial_cov: Any = None) -> None:
        super().__init__(sample_period)
        _validation.check_system(model, "model", time="continuous")
        self.model = model
        self.sampled = discretize(model, self.sample_period, measurement=measurement)
        self.measurement = measurement
        self.initial_state = initial_state
        self.initial_cov = PRIOR_COVARIANCE if initial_cov is None else initial_cov
        BatchKalmanFilter(self.sampled, 1, initial_state, self.initial_cov)  # validates
        self.filter: BatchKalmanFilter | None = None

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """The plant must have the filter model's numbers of states, inputs and outputs."""
        m = self.model
        if (sys.nstates, sys.ninputs, sys.noutputs) != (m.nstates, m.ninputs, m.noutputs):
            raise ValueError(
                f"the plant has (n, m, p) = {(sys.nstates, sys.ninputs, sys.noutputs)}, the "
                f"filter model {(m.nstates, m.ninputs, m.noutputs)}")

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """A fresh filter for ``n_paths`` paths, at the prior."""
        self.filter = BatchKalmanFilter(self.sampled, n_paths, self.initial_state,
                                        self.initial_cov)

    def act(self, t: float, xhat: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """Command (n_paths, m) from the filtered estimate (n_paths, n)."""
        raise NotImplementedError

    def describe(self) -> str:
        """The filter's design in one line (used by the study's report)."""
        G = self.model.stacked.process_noise[0]
        return (f"mode-aware Kalman filter at h = {self.sample_period:g} s "
                f"('{self.measurement}' measurement noise), process noise intensity "
                f"{float((G.T @ G).trace()):g}, prior cov diag "
                f"{np.diag(np.asarray(self.initial_cov, dtype=float)).tolist()}")

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """Filter, act on the estimate, predict over the hold period."""
        if self.filter is None:
            raise RuntimeError("call reset(n_paths, rng) before the first sample")
        self.filter.update(y, mode)
        u = self.act(t, self.filter.x, mode)
        self.filter.predict(mode, u)
        return u


class KalmanStateFeedback(KalmanController):
    """``u = K \\hat x`` with one state-feedback gain for every mode (``u = +K x``).

    Parameters
    ----------
    model, sample_period
        As in :class:`KalmanController`.
    gain : array_like, shape (m, n)
        State-feedback gain in the package's sign convention ``u = +K x``.
    **kwargs
        ``measurement``, ``initial_state``, ``initial_cov`` of :class:`KalmanController`.

    Examples
    --------
    The PGC gain of the detected mode applied to the estimate (``KF-PGC``):

    >>> import numpy as np
    >>> from mjls.acc.kalman import KalmanStateFeedback, filter_model
    >>> ctrl = KalmanStateFeedback(filter_model(), [[-2.61, -1.76]], 0.05)
    >>> ctrl.reset(2, np.random.default_rng(0))
    >>> ctrl(0.0, np.zeros((2, 2)), np.array([1, 1])).shape
    (2, 1)
    """

    def __init__(self, model: MarkovJumpSystem, gain: Any, sample_period: float,
                 **kwargs: Any) -> None:
        super().__init__(model, sample_period, **kwargs)
        self.gain = as_matrix(gain, "gain", (model.ninputs, model.nstates))

    def act(self, t: float, xhat: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``K \\hat x`` for every path."""
        return xhat @ self.gain.T

    def describe(self) -> str:
        """Gain and filter in one line."""
        return f"u = K x_hat, K = {self.gain.round(4).tolist()}; " + super().describe()


class KalmanLQR(KalmanStateFeedback):
    """Certainty-equivalent LQR: ``u = -K \\hat x``, ``K`` from ``control.lqr(A, B, Q, R)``.

    The gain is the continuous-time LQR gain of the model's (mode-independent) A and B.

    Parameters
    ----------
    model, sample_period
        As in :class:`KalmanController`.
    weights : (array_like, array_like)
        ``(Q, R)`` of the quadratic cost.
    **kwargs
        As in :class:`KalmanController`.

    Raises
    ------
    ValueError
        If the model's A or B switch with the mode.

    Examples
    --------
    >>> import numpy as np
    >>> from mjls.acc.kalman import KalmanLQR, filter_model
    >>> ctrl = KalmanLQR(filter_model(), (np.eye(2), [[1 / 9]]), 0.05)
    >>> ctrl.gain.round(3)
    array([[-3.   , -3.873]])
    """

    def __init__(self, model: MarkovJumpSystem, weights: tuple[Any, Any],
                 sample_period: float, **kwargs: Any) -> None:
        import control

        A, B = shared_dynamics(model, "KalmanLQR")
        Q, R = weights
        K, _, _ = control.lqr(A, B, Q, R)
        super().__init__(model, -np.asarray(K), sample_period, **kwargs)
        self.weights = (np.asarray(Q, dtype=float), np.asarray(R, dtype=float))


def shared_dynamics(model: MarkovJumpSystem, who: str) -> tuple[np.ndarray, np.ndarray]:
    """The (A, B) of a model whose A and B do not switch, else ``ValueError`` naming ``who``."""
    A, B = model.stacked.A, model.stacked.B
    if not (np.all(A == A[0]) and np.all(B == B[0])):
        raise ValueError(f"{who} needs A and B that do not switch with the mode")
    return A[0], B[0]
