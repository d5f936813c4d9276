r"""The sampled-data loop of a static-gain controller as an exact discrete-time MJLS.

In the Monte Carlo loop (:func:`mjls.simulate` with a controller) the perception delivers
``y_k = C_{r_k} x(t_k) + v_k`` at ``t_k = k h``, the controller answers ``u_k = K_{r_k} y_k``
and ``u_k`` is held over ``[t_k, t_{k+1})``; the leader's acceleration is held likewise.
When, as in the ACC model, ``A``, ``B`` and ``E`` do not depend on the mode, jumps of the
chain inside an interval do not change the flow, and with

.. math::

    \Phi = e^{A h}, \quad \Gamma = \int_0^h e^{A s} B\, ds, \quad
    \Gamma_d = \int_0^h e^{A s} E\, ds, \quad P = e^{Q h}

the samples obey exactly the discrete-time MJLS

.. math::

    x_{k+1} = (\Phi + \Gamma K_i C_i)\, x_k + \Gamma K_i D_i\, s\, \xi_k + \Gamma_d\, d_k,
    \qquad i = r_k, \quad \Pr(r_{k+1} = j \mid r_k = i) = P_{ij},

with :math:`\xi_k \sim N(0, I)` and ``s = 1/sqrt(h)`` for the white-noise measurement
(per-sample covariance ``D_i D_i^T / h``) or ``s = 1`` for the ``'sampled'`` sensor.
Its exact moments (:func:`mjls.moment_response`) are then the exact mean and covariance
of the Monte Carlo paths at the sample times, with no discretisation error: the
continuous-time model with the held input and disturbance is what is simulated.

The same holds for any controller, linear or not, that acts at the sample times: the
open-loop plant seen from the controller is exactly the discrete-time MJLS
``x_{k+1} = Phi x_k + Gamma u_k + Gamma_d d_k``, ``y_k = C_i x_k + s D_i xi_k`` with
transition matrix ``P`` (:func:`sampled_plant`).  Simulating it in discrete time gives
paths with the same joint law at the sample times as the continuous-time loop, without
a matrix exponential per jump of the chain.

Augmenting the state with the last command, ``z_k = [x_k; u_{k-1}]``, gives the exact
moments of the command ``u_k`` as well (it is the second block of ``z_{k+1}``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import (
    as_mode_stack,
    as_vector,
    check_distribution,
    check_measurement,
    check_timepts,
    disturbance_function,
)
from ..estimation import discretize
from ..model import MarkovJumpSystem, check_system
from ..moments import moment_response

__all__ = [
    "SampledMoments",
    "discretize_plant",
    "mode_gains",
    "sampled_closed_loop",
    "sampled_moments",
    "sampled_plant",
]


def mode_gains(sys: MarkovJumpSystem, gains: Any) -> np.ndarray:
    """Static gains ``K_i`` of ``u = K_i y`` for ``sys`` as an (N, m, p) stack.

    One (m, p) gain is repeated for every mode; a sequence of N gains is stacked.

    Examples
    --------
    >>> from mjls.acc import acc_system
    >>> from mjls.acc.sampled import mode_gains
    >>> mode_gains(acc_system(), [[-1.0, -2.0]]).shape
    (2, 1, 2)
    """
    return as_mode_stack(gains, "gains", sys.nmodes, (sys.ninputs, sys.noutputs))


def discretize_plant(
    sys: MarkovJumpSystem, sample_period: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order-hold matrices of a plant whose A, B, E do not depend on the mode.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time plant without process noise, with ``A_i``, ``B_i`` and ``E_i``
        equal in every mode (only ``C_i`` and ``D_i`` switch, as in the ACC model).
    sample_period : float
        Hold period ``h`` in seconds.

    Returns
    -------
    Phi, Gamma, Gamma_d : ndarray
        ``e^{Ah}``, ``int_0^h e^{As} B ds`` and ``int_0^h e^{As} E ds``, from one matrix
        exponential of the block matrix ``[[A, B, E], [0, 0, 0]] h``.
    P : ndarray
        Transition matrix ``e^{Qh}`` of the mode chain over one period.

    Raises
    ------
    ValueError
        If ``sys`` is discrete-time, has process noise, or its A, B or E switch.

    Examples
    --------
    >>> from mjls.acc import acc_system
    >>> from mjls.acc.sampled import discretize_plant
    >>> Phi, Gamma, Gamma_d, P = discretize_plant(acc_system(), 0.1)
    >>> Gamma.ravel().round(4), Gamma_d.ravel().round(4)
    (array([0.005, 0.1  ]), array([-0.005, -0.1  ]))
    """
    _check_shared_flow(sys)
    sampled = discretize(sys, sample_period)
    stacked = sampled.stacked
    return stacked.A[0], stacked.B[0], stacked.disturbance[0], sampled.generator


def _check_shared_flow(sys: MarkovJumpSystem) -> None:
    """The exact sampled-data model needs A, B, E equal in every mode and no process noise."""
    check_system(sys, "sys", time="continuous")
    stacked = sys.stacked
    for label, stack in (("A", stacked.A), ("B", stacked.B), ("disturbance", stacked.disturbance)):
        if not np.all(stack == stack[0]):
            raise ValueError(
                f"sys.{label} must be the same in every mode for the exact sampled-data "
                "model (a jump inside a hold interval would change the flow)"
            )
    if stacked.process_noise.shape[2] and np.any(stacked.process_noise):
        raise ValueError("sys must have no process noise for the exact sampled-data model")


def sampled_plant(
    sys: MarkovJumpSystem, sample_period: float, measurement: str = "white"
) -> MarkovJumpSystem:
    """The open-loop plant seen by a sampled-data controller, as a discrete-time MJLS.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time plant (as for :func:`discretize_plant`).
    sample_period : float
        Sampling and hold period ``h``.
    measurement : {'white', 'sampled'}
        Measurement-noise gain ``D_i / sqrt(h)`` (the white-noise measurement averaged
        over one period, default) or ``D_i``.

    Returns
    -------
    MarkovJumpSystem
        ``dt = h``, state matrix ``Phi``, input matrix ``Gamma``, disturbance gain
        ``Gamma_d``, outputs ``C_i``, noise ``s D_i``, transition matrix ``e^{Qh}``.  Under
        :func:`mjls.simulate` with a controller of period ``h`` its paths have the law of
        the continuous-time sampled-data loop at the sample times, and
        ``sampled_plant(sys, h).feedback(K)`` is :func:`sampled_closed_loop`.

    Examples
    --------
    >>> from mjls.acc import acc_system
    >>> from mjls.acc.sampled import sampled_plant
    >>> plant = sampled_plant(acc_system(), 0.04)
    >>> plant.dt, plant.noise[1].diagonal().round(3)
    (0.04, array([0.25, 2.5 ]))
    """
    check_measurement(measurement)
    _check_shared_flow(sys)
    return discretize(sys, sample_period, measurement=measurement)


def sampled_closed_loop(
    sys: MarkovJumpSystem,
    gains: Any,
    sample_period: float,
    *,
    measurement: str = "white",
    input_states: bool = False,
) -> MarkovJumpSystem:
    """Exact discrete-time MJLS of the sampled-data loop ``u_k = K_{r_k} y_k`` (module doc).

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop plant (see :func:`discretize_plant` for what it may be).
    gains : array_like
        ``K_i`` of shape (m, p), one for all modes or one per mode (``u = +K_i y``).
    sample_period : float
        Sampling and hold period ``h``.
    measurement : {'white', 'sampled'}
        Per-sample measurement noise ``D_i xi / sqrt(h)`` (default) or ``D_i xi``.
    input_states : bool
        If True, append the previous command ``u_{k-1}`` to the state (initial value 0),
        so that moments of the commands come out of :func:`mjls.moment_response`.

    Returns
    -------
    MarkovJumpSystem
        Discrete-time (``dt = h``) with state matrices ``Phi + Gamma K_i C_i``, process
        noise ``Gamma K_i D_i s``, disturbance gain ``Gamma_d`` (also its ``B``, as for
        :meth:`MarkovJumpSystem.feedback`), transition matrix ``e^{Qh}``, outputs
        ``C_i x`` and ``gains`` set.

    Examples
    --------
    The paper's PGC gains on the low-misdetection ACC model, sampled at 20 Hz, stay
    mean-square stable, with a decay rate per second close to the continuous loop's
    -1.69 (Section 2 of the theory notes):

    >>> import numpy as np, mjls
    >>> from mjls.acc import acc_system
    >>> from mjls.acc.sampled import sampled_closed_loop
    >>> K = [[[0.0, -2.52]], [[-2.61, -1.76]]]
    >>> cl = sampled_closed_loop(acc_system(), K, 0.05)
    >>> res = mjls.ms_stability(cl)
    >>> print(res.stable, f"{res.abscissa / 0.05:.2f}")
    True -1.70
    """
    check_measurement(measurement)
    Phi, Gamma, Gamma_d, P = discretize_plant(sys, sample_period)
    h = float(sample_period)
    K = mode_gains(sys, gains)
    scale = 1.0 / np.sqrt(h) if measurement == "white" else 1.0
    stacked = sys.stacked
    KC = K @ stacked.C
    KD = scale * (K @ stacked.noise)
    Acl = Phi + Gamma @ KC
    W = Gamma @ KD
    C, E = stacked.C, np.broadcast_to(Gamma_d, stacked.disturbance.shape)
    states = list(sys.state_labels)
    if input_states:
        N, n, m = sys.nmodes, sys.nstates, sys.ninputs
        Acl = np.concatenate([np.concatenate([Acl, np.zeros((N, n, m))], axis=2),
                              np.concatenate([KC, np.zeros((N, m, m))], axis=2)], axis=1)
        W = np.concatenate([W, KD], axis=1)
        E = np.concatenate([E, np.zeros((N, m, E.shape[2]))], axis=1)
        C = np.concatenate([C, np.zeros((N, C.shape[1], m))], axis=2)
        states += [f"{label}_prev" for label in sys.input_labels]
    cl = MarkovJumpSystem(
        Acl, E, C, P, process_noise=W, disturbance=E, dt=h, mode_names=sys.mode_names,
        states=states, inputs=sys.disturbance_labels, outputs=sys.output_labels,
        disturbances=sys.disturbance_labels,
        name=f"{sys.name}-sampled-loop" if sys.name else None,
    )
    cl.gains = tuple(K)
    return cl


@dataclass(frozen=True)
class SampledMoments:
    """Exact moments of a sampled-data static-gain loop at the sample times.

    Attributes
    ----------
    time : ndarray, shape (T,)
    state_mean : ndarray, shape (n, T)
    state_cov : ndarray, shape (n, n, T)
    input_mean : ndarray, shape (m, T)
        Mean of the command ``u_k`` issued at ``t_k``.
    input_cov : ndarray, shape (m, m, T)

    Examples
    --------
    :func:`sampled_moments` returns one.  The initial state is deterministic, so its
    standard deviation is zero at t = 0, and the first command of the detected mode is
    ``K_1 x(0)`` on average:

    >>> import numpy as np
    >>> from mjls.acc import INITIAL_STATE, acc_system
    >>> from mjls.acc.sampled import sampled_moments
    >>> K = [[[0.0, -2.52]], [[-2.61, -1.76]]]
    >>> mom = sampled_moments(acc_system(), K, np.arange(5) * 0.05, INITIAL_STATE, 1)
    >>> mom.state_mean.shape, mom.state_cov.shape, mom.input_cov.shape
    ((2, 5), (2, 2, 5), (1, 1, 5))
    >>> mom.state_std[:, 0]
    array([0., 0.])
    >>> print(f"{mom.input_mean[0, 0]:.2f}")
    20.09
    """

    time: np.ndarray
    state_mean: np.ndarray
    state_cov: np.ndarray
    input_mean: np.ndarray
    input_cov: np.ndarray

    @property
    def state_std(self) -> np.ndarray:
        """Standard deviation of each state, shape (n, T)."""
        return np.sqrt(np.clip(np.einsum("iit->it", self.state_cov), 0.0, None))

    @property
    def input_std(self) -> np.ndarray:
        """Standard deviation of each command, shape (m, T)."""
        return np.sqrt(np.clip(np.einsum("iit->it", self.input_cov), 0.0, None))


def sampled_moments(
    sys: MarkovJumpSystem,
    gains: Any,
    timepts: Any,
    initial_state: Any,
    initial_mode: Any,
    disturbance: Any = None,
    *,
    measurement: str = "white",
) -> SampledMoments:
    """Exact mean and covariance of state and command of the sampled-data loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time plant (as for :func:`sampled_closed_loop`).
    gains : array_like
        ``K_i`` (``u = +K_i y``).
    timepts : array_like, shape (T,)
        Uniform sample times ``t_0 + k h``; ``h`` is their spacing.
    initial_state : array_like, shape (n,)
        Deterministic ``x(t_0)``.
    initial_mode : int or array_like
        Mode at ``t_0`` or its distribution.
    disturbance : array_like, shape (l, T), optional
        Known input sampled on ``timepts`` (held between samples).
    measurement : {'white', 'sampled'}

    Returns
    -------
    SampledMoments

    Examples
    --------
    After 20 s the mean error of the PGC loop has decayed, while the white measurement
    noise keeps the command's standard deviation at several m/s^2:

    >>> import numpy as np
    >>> from mjls.acc import acc_system, INITIAL_STATE
    >>> from mjls.acc.sampled import sampled_moments
    >>> t = np.arange(401) * 0.05
    >>> mom = sampled_moments(acc_system(), [[[0.0, -2.52]], [[-2.61, -1.76]]], t,
    ...                       INITIAL_STATE, 1)
    >>> print(f"{abs(mom.state_mean[0, -1]):.3f} {mom.input_std[0, -1]:.2f}")
    0.000 5.54
    """
    t = check_timepts(timepts)
    if t.size < 2:
        raise ValueError("timepts must have at least 2 sample times")
    steps = np.diff(t)
    h = float(steps.mean())
    if not np.allclose(steps, h, rtol=1e-9, atol=0.0):
        raise ValueError("timepts must be uniformly spaced (spacing = the sample period)")
    n, m, l = sys.nstates, sys.ninputs, sys.ndisturbances
    x0 = as_vector(initial_state, "initial_state", n)
    pi0 = check_distribution(initial_mode, sys.nmodes, "initial_mode")
    cl = sampled_closed_loop(sys, gains, h, measurement=measurement, input_states=True)
    # One extra sample: u_k is the second block of z_{k+1}.
    ext = np.arange(t.size + 1) * h
    if callable(disturbance):
        raise ValueError("disturbance must be an array sampled on timepts, got a callable")
    d = disturbance_function(disturbance, t, l)
    if d is not None:
        d = np.concatenate([d, d[:, -1:]], axis=1)
    res = moment_response(cl, ext, np.concatenate([x0, np.zeros(m)]), pi0, d)
    return SampledMoments(
        time=t,
        state_mean=res.mean[:n, :-1],
        state_cov=res.cov[:n, :n, :-1],
        input_mean=res.mean[n:, 1:],
        input_cov=res.cov[n:, n:, 1:],
    )
