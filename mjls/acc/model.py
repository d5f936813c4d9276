r"""The adaptive cruise control (ACC) error model, its scenarios and its units.

The ego vehicle and the leader are double integrators on a line (the source paper,
Section 4, eqs. (46)-(47)); the ego vehicle commands its acceleration ``u`` and the
leader's acceleration ``d(t)`` is an exogenous input.  With the desired relative
distance :math:`\delta_1^d = -5` m (the ego car 5 m behind) the error state

.. math::

    x_1 = p_{ego} - p_{lead} - \delta_1^d, \qquad x_2 = v_{ego} - v_{lead}

obeys (paper eq. (49), with the leader's acceleration added as in its Section 5)

.. math::

    \dot x = A x + B u + E d, \quad
    A = \begin{bmatrix} 0 & 1 \\ 0 & 0 \end{bmatrix},\;
    B = \begin{bmatrix} 0 \\ 1 \end{bmatrix},\;
    E = \begin{bmatrix} 0 \\ -1 \end{bmatrix}.

The perception (paper eqs. (51)-(53)) measures ``y = C_i x + D_i w`` with mode
``i = 0`` = leader misdetected (``C_0 = diag(0, 1)``: only the relative speed is seen) and
``i = 1`` = leader detected (``C_1 = I``); ``D_0 = diag(1, 1)``, ``D_1 = diag(0.05, 0.5)``.

Sign convention (one for the whole package)
-------------------------------------------
* **gap** = :math:`p_{lead} - p_{ego}` = ``5 - x1`` metres: positive while the ego car
  is behind the leader, 5 m at the set point.
* **collision** when ``gap <= 0``, i.e. ``x1 >= 5``.  The paper's relative distance
  :math:`\delta_1 = p_{ego} - p_{lead} = x_1 - 5` is then ``>= 0``; the paper writes the
  collision as :math:`\delta_1 < 0` with the opposite sign, the code uses the one above.
* **gap error** = ``gap - 5 = -x1`` (negative: too close) and **relative speed**
  = :math:`v_{lead} - v_{ego}` = ``-x2`` = the rate of change of the gap (negative:
  closing in).  These two are what the figures show.

Initial condition (paper, Section 5): ego at 0 m with 1 m/s, leader at 10 m with 5 m/s,
so ``x(0) = [-5, -4]`` and the initial gap is 10 m.

Scenarios (paper, Section 5): (1) leader at constant speed, low misdetection rate;
(2) leader acceleration ``sin t``, low misdetection; (3) ``sin t``, high misdetection.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import MEASUREMENTS as _MEASUREMENTS
from .._validation import check_measurement, check_positive, check_timepts
from ..model import MarkovJumpSystem, check_system

__all__ = [
    "DESIRED_GAP",
    "HIGH_MISDETECTION",
    "INITIAL_EGO",
    "INITIAL_LEADER",
    "INITIAL_MODE",
    "INITIAL_STATE",
    "LOW_MISDETECTION",
    "MEASUREMENTS",
    "NOISE_GAINS",
    "SCENARIOS",
    "Scenario",
    "acc_system",
    "collided",
    "from_physical",
    "gap",
    "get_scenario",
    "ideal_perception_system",
    "measurement_covariance",
    "relative_distance",
    "to_physical",
]

#: Desired gap between the vehicles in metres (the paper's :math:`\delta_1^d = -5`).
DESIRED_GAP = 5.0

#: Low misdetection rate generator (paper, Section 5): mode 0 = misdetected, 1 = detected.
LOW_MISDETECTION = np.array([[-4.0, 4.0], [0.5, -0.5]])

#: High misdetection rate generator (paper, Section 5, third scenario).
HIGH_MISDETECTION = np.array([[-4.0, 4.0], [3.0, -3.0]])

#: Measurement-noise gains ``(D_0, D_1)``: sigma_00 = sigma_01 = 1, sigma_10 = 0.05,
#: sigma_11 = 0.5 (paper, Section 5).
NOISE_GAINS = (np.diag([1.0, 1.0]), np.diag([0.05, 0.5]))

#: Ego vehicle at t = 0: (position m, speed m/s).
INITIAL_EGO = (0.0, 1.0)

#: Leader at t = 0: (position m, speed m/s).
INITIAL_LEADER = (10.0, 5.0)

#: Error state at t = 0, ``[-5, -4]``.
INITIAL_STATE = np.array([
    INITIAL_EGO[0] - INITIAL_LEADER[0] + DESIRED_GAP, INITIAL_EGO[1] - INITIAL_LEADER[1]
])

#: Perception mode at t = 0: detected (the paper does not say; the leader is in view).
INITIAL_MODE = 1

#: Measurement models: ``'white'`` (per-sample covariance D D^T / h) and ``'sampled'``
#: (D D^T); the package's one tuple of names (:data:`mjls._validation.MEASUREMENTS`).
MEASUREMENTS = _MEASUREMENTS

_C = (np.diag([0.0, 1.0]), np.eye(2))
_MODE_NAMES = ("misdetected", "detected")
_STATES = ("x1", "x2")


def acc_system(generator: Any = LOW_MISDETECTION) -> MarkovJumpSystem:
    """The ACC error model as a continuous-time Markov jump linear system.

    Parameters
    ----------
    generator : array_like, shape (2, 2)
        Generator of the perception mode chain (mode 0 misdetected, mode 1 detected);
        default the paper's low misdetection rate.

    Returns
    -------
    MarkovJumpSystem
        Two modes, states ``x1`` (distance error, m) and ``x2`` (speed error, m/s),
        input ``u`` (ego acceleration), disturbance ``d`` (leader acceleration),
        measurement noise ``D_i``.

    Examples
    --------
    >>> from mjls.acc import acc_system, HIGH_MISDETECTION
    >>> sys = acc_system()
    >>> sys.mode_names, sys.disturbance[0].ravel()
    (('misdetected', 'detected'), array([ 0., -1.]))
    >>> acc_system(HIGH_MISDETECTION).stationary_distribution().round(3)
    array([0.429, 0.571])
    """
    return MarkovJumpSystem(
        [[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], list(_C), generator,
        noise=list(NOISE_GAINS), disturbance=[[0.0], [-1.0]], mode_names=_MODE_NAMES,
        states=_STATES, inputs=("u",), outputs=("y1", "y2"), disturbances=("d",),
        name="acc",
    )


def ideal_perception_system(sys: MarkovJumpSystem) -> MarkovJumpSystem:
    """The same plant seen by a perfect sensor: ``y = x`` in every mode, no noise.

    Used only by the ideal-perception LQ reference, the one controller allowed to use the
    true state; the mode chain is kept (it no longer affects anything).

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time plant.

    Returns
    -------
    MarkovJumpSystem

    Examples
    --------
    >>> from mjls.acc import acc_system, ideal_perception_system
    >>> ideal = ideal_perception_system(acc_system())
    >>> ideal.C[0], ideal.noise[0].shape
    (array([[1., 0.],
           [0., 1.]]), (2, 0))
    """
    check_system(sys, "sys")
    n, stacked = sys.nstates, sys.stacked
    return MarkovJumpSystem(
        stacked.A, stacked.B, np.eye(n), sys.generator, process_noise=stacked.process_noise,
        disturbance=stacked.disturbance, dt=sys.dt, mode_names=sys.mode_names,
        states=sys.state_labels,
        inputs=sys.input_labels, disturbances=sys.disturbance_labels,
        name=f"{sys.name}-ideal-perception" if sys.name else None,
    )


def measurement_covariance(
    sys: MarkovJumpSystem, sample_period: float, measurement: str = "white"
) -> np.ndarray:
    """Covariance of the measurement noise of one sample, per mode.

    ``'white'``: the sample average over one period of white noise of intensity
    ``D_i D_i^T``, i.e. ``D_i D_i^T / h`` (theory.md section 6); ``'sampled'``: a sensor
    that draws ``D_i N(0, I)`` once per sample, covariance ``D_i D_i^T``.  This is what a
    filter running on the sampled measurements must use as ``R_i``.

    Parameters
    ----------
    sys : MarkovJumpSystem
    sample_period : float
        Sampling period ``h`` in seconds.
    measurement : {'white', 'sampled'}

    Returns
    -------
    ndarray, shape (N, p, p)

    Examples
    --------
    >>> from mjls.acc import acc_system, measurement_covariance
    >>> R = measurement_covariance(acc_system(), 0.05)
    >>> R[1].diagonal().round(4)
    array([0.05, 5.  ])
    """
    h = check_positive(sample_period, "sample_period")
    check_system(sys, "sys")
    check_measurement(measurement)
    D = sys.stacked.noise
    DD = D @ np.swapaxes(D, 1, 2)
    return DD / h if measurement == "white" else DD.copy()


# -- conversions --------------------------------------------------------------------------
def gap(x1: Any) -> np.ndarray:
    """Gap between the vehicles, ``p_lead - p_ego = 5 - x1`` (m; > 0 while behind).

    Parameters
    ----------
    x1 : array_like
        The gap error state :math:`x_1` (m), any shape.

    Examples
    --------
    >>> from mjls.acc import gap, INITIAL_STATE
    >>> float(gap(INITIAL_STATE[0]))
    10.0
    """
    return DESIRED_GAP - np.asarray(x1, dtype=float)


def relative_distance(x1: Any) -> np.ndarray:
    r"""The paper's relative distance :math:`\delta_1 = p_{ego} - p_{lead} = x_1 - 5` (m).

    It is the negative of :func:`gap`; a collision is :math:`\delta_1 \ge 0`.

    Parameters
    ----------
    x1 : array_like
        The gap error state :math:`x_1` (m), any shape.

    Examples
    --------
    >>> from mjls.acc import relative_distance
    >>> float(relative_distance(-5.0))
    -10.0
    """
    return np.asarray(x1, dtype=float) - DESIRED_GAP


def collided(x1: Any) -> np.ndarray:
    """True where the vehicles touch or overlap: ``gap <= 0``, i.e. ``x1 >= 5``.

    Parameters
    ----------
    x1 : array_like
        The gap error state :math:`x_1` (m), any shape.

    Examples
    --------
    >>> from mjls.acc import collided
    >>> collided([4.9, 5.0, 6.0])
    array([False,  True,  True])
    """
    return gap(x1) <= 0.0


def to_physical(x: Any, leader_speed: Any = INITIAL_LEADER[1]) -> tuple[np.ndarray, np.ndarray]:
    """Gap and ego speed from the error state and the leader's speed.

    Parameters
    ----------
    x : array_like, shape (..., 2)
        Error states ``[x1, x2]`` along the last axis.
    leader_speed : array_like
        Leader speed in m/s, broadcast against ``x[..., 0]``.

    Returns
    -------
    gap : ndarray
        ``5 - x1`` in metres.
    ego_speed : ndarray
        ``leader_speed + x2`` in m/s.

    Examples
    --------
    >>> from mjls.acc import to_physical, INITIAL_STATE
    >>> g, v = to_physical(INITIAL_STATE, 5.0)
    >>> float(g), float(v)
    (10.0, 1.0)
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[-1] != 2:
        raise ValueError(f"x must have the 2 error states on its last axis, got shape {x.shape}")
    return gap(x[..., 0]), np.asarray(leader_speed, dtype=float) + x[..., 1]


def from_physical(gap: Any, ego_speed: Any, leader_speed: Any) -> np.ndarray:
    """Error state ``[5 - gap, ego_speed - leader_speed]`` from physical quantities.

    Parameters
    ----------
    gap : array_like
        ``p_lead - p_ego`` in metres.
    ego_speed, leader_speed : array_like
        Speeds in m/s; all three are broadcast together.

    Returns
    -------
    ndarray, shape (..., 2)

    Examples
    --------
    >>> from mjls.acc import from_physical
    >>> from_physical(10.0, 1.0, 5.0)
    array([-5., -4.])
    """
    g, ve, vl = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                      (gap, ego_speed, leader_speed)))
    return np.stack([DESIRED_GAP - g, ve - vl], axis=-1)


# -- scenarios ----------------------------------------------------------------------------
def _constant_speed(t: np.ndarray) -> np.ndarray:
    return np.zeros_like(t)


@dataclass(frozen=True, eq=False)
class Scenario:
    """One driving scenario of the paper's Section 5.

    Attributes
    ----------
    number : int
        1, 2 or 3.
    title : str
    generator : ndarray, shape (2, 2)
        Generator of the perception mode chain.
    leader_acceleration : callable
        Vectorised ``a(t)`` in m/s^2.
    misdetection : str
        ``'low'`` or ``'high'``.

    Examples
    --------
    The paper's scenarios come from :func:`get_scenario`:

    >>> import numpy as np
    >>> from mjls.acc import LOW_MISDETECTION, Scenario, get_scenario
    >>> s2 = get_scenario(2)
    >>> s2.title
    'leader acceleration sin t, low misdetection rate'
    >>> s2.disturbance([0.0, np.pi / 2]).round(3)
    array([[0., 1.]])
    >>> s2.system().generator
    array([[-4. ,  4. ],
           [ 0.5, -0.5]])

    A new scenario, here a leader braking at 1 m/s^2:

    >>> braking = Scenario(0, "braking leader", LOW_MISDETECTION,
    ...                    lambda t: -np.ones_like(t), "low")
    >>> braking.leader_speed([0.0, 1.0, 2.0])
    array([5., 4., 3.])
    """

    number: int
    title: str
    generator: np.ndarray
    leader_acceleration: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    misdetection: str

    def system(self) -> MarkovJumpSystem:
        """The ACC model with this scenario's generator (see :func:`acc_system`)."""
        return acc_system(self.generator)

    def disturbance(self, timepts: Any) -> np.ndarray:
        """Leader acceleration sampled on ``timepts``, shape (1, T).

        Between samples the simulation holds it (zero-order hold), as the moment
        equations do for a sampled disturbance, so the simulated leader's acceleration is
        this staircase.
        """
        t = check_timepts(timepts)
        return np.asarray(self.leader_acceleration(t), dtype=float).reshape(1, t.size)

    def leader_speed(self, timepts: Any) -> np.ndarray:
        """Leader speed at ``timepts`` under the held acceleration, shape (T,).

        Exact for the staircase of :meth:`disturbance`:
        ``v(t_k) = v(t_0) + sum_{j<k} a(t_j) (t_{j+1} - t_j)``.

        Examples
        --------
        >>> import numpy as np
        >>> from mjls.acc import get_scenario
        >>> v = get_scenario(2).leader_speed(np.arange(0, 2 * np.pi, 0.001))
        >>> print(f"{v.max():.3f}")
        7.000
        """
        t = check_timepts(timepts)
        a = self.disturbance(t)[0]
        steps = np.concatenate([[0.0], np.cumsum(a[:-1] * np.diff(t))])
        return INITIAL_LEADER[1] + steps

    def physical(self, timepts: Any, states: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gap, ego speed and leader speed of simulated paths.

        Parameters
        ----------
        timepts : array_like, shape (T,)
            Sample times of the paths (starting at t = 0, where the leader has its
            initial speed).
        states : array_like, shape (..., 2, T)
            Error states, e.g. ``SimulationResult.states`` of shape (n_paths, 2, T).

        Returns
        -------
        gap, ego_speed : ndarray, shape (..., T)
        leader_speed : ndarray, shape (T,)

        Examples
        --------
        >>> import numpy as np
        >>> from mjls.acc import get_scenario, INITIAL_STATE
        >>> g, ve, vl = get_scenario(1).physical([0.0], INITIAL_STATE[:, None])
        >>> float(g[0]), float(ve[0]), float(vl[0])
        (10.0, 1.0, 5.0)
        """
        t = check_timepts(timepts)
        x = np.asarray(states, dtype=float)
        if x.ndim < 2 or x.shape[-2:] != (2, t.size):
            raise ValueError(f"states must have shape (..., 2, {t.size}), got {x.shape}")
        vl = self.leader_speed(t)
        g, ve = to_physical(np.moveaxis(x, -2, -1), vl)
        return g, ve, vl


SCENARIOS: dict[int, Scenario] = {
    1: Scenario(1, "constant-speed leader, low misdetection rate", LOW_MISDETECTION,
                _constant_speed, "low"),
    2: Scenario(2, "leader acceleration sin t, low misdetection rate", LOW_MISDETECTION,
                np.sin, "low"),
    3: Scenario(3, "leader acceleration sin t, high misdetection rate", HIGH_MISDETECTION,
                np.sin, "high"),
}


def get_scenario(number: int) -> Scenario:
    """Scenario 1, 2 or 3 of the paper's Section 5.

    Parameters
    ----------
    number : int
        1, 2 or 3.

    Raises
    ------
    ValueError
        For any other number.

    Examples
    --------
    >>> from mjls.acc import get_scenario
    >>> get_scenario(3).misdetection
    'high'
    """
    if isinstance(number, bool) or number not in SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {number!r}")
    return SCENARIOS[number]
