r"""The baselines of the ACC study: IDM, a rule-based and a learning-based controller.

All three act on the corrupted measurement ``y_k`` (distance error and speed error) and
are limited to :data:`~mjls.acc.setting.ACCEL_LIMITS`.

Perceived gap (IDM and RBC)
---------------------------
When the leader is detected the gap estimate is the measured one, ``5 - y1``.  During
misdetection the last estimate is propagated with the measured closing speed ``y2``
(``v_ego - v_lead``, available in both modes) by the trapezoidal rule,
``g_k = g_{k-1} - h (y2_{k-1} + y2_k) / 2``, which is exact for the noise-free relative
motion because the relative speed is linear in time over a hold interval.  Before the
first detection the estimate is the known initial gap.  This dead reckoning is what
:class:`PerceivedGap` does by default; with ``dead_reckoning=False`` (the paper's
perception-unaware baselines, ``setup='paper'`` of :func:`mjls.acc.study.run_study`) the
estimate is ``5 - y1`` at every sample, whatever the mode: during a misdetection the
baseline reads the noise of the distance channel as the gap.

Ego speed (IDM)
---------------
IDM needs the ego speed itself, which the perception does not deliver.  The ego vehicle
knows its initial speed and its own commands, and for the double integrator
``v(t_k) = v(0) + h sum_{j<k} u_j`` holds exactly under the zero-order hold, so the IDM
controller integrates its own (limited) commands (odometry, not perception).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import check_flag
from ..simulation import Controller
from .model import DESIRED_GAP, INITIAL_LEADER, acc_system
from .sampled import discretize_plant
from .setting import ACCEL_LIMITS, DETECTED, LQ_WEIGHTS

__all__ = [
    "IDMController",
    "IDMParameters",
    "LinearPolicy",
    "PerceivedGap",
    "RuleBasedController",
    "RuleParameters",
    "idm_acceleration",
    "idm_equilibrium_gap",
    "learn_linear_policy",
]


# -- perceived gap -----------------------------------------------------------------------
class PerceivedGap:
    """Gap and closing-speed estimates from ``y`` and the mode flag (module docstring).

    Parameters
    ----------
    sample_period : float
    initial_gap : float
        Gap estimate used before the first detection.
    dead_reckoning : bool
        Propagate the gap through a misdetection (default); ``False`` reads ``5 - y1`` as
        the gap at every sample, whatever the mode.

    Examples
    --------
    A detection, then two misdetected samples at a measured closing speed of 1 m/s.  The
    dead-reckoned gap shrinks by 0.1 m per sample; the perception-unaware estimate reads
    the misdetected distance channel (here 0: noise only) as a gap of 5 m:

    >>> import numpy as np
    >>> from mjls.acc.controllers import PerceivedGap
    >>> est = PerceivedGap(0.1, initial_gap=10.0)
    >>> est.reset(1)
    >>> ys = [np.array([[-3.0, 1.0]]), np.array([[0.0, 1.0]]), np.array([[0.0, 1.0]])]
    >>> [round(float(est.update(y, np.array([m]))[0][0]), 3) for y, m in zip(ys, (1, 0, 0))]
    [8.0, 7.9, 7.8]
    >>> naive = PerceivedGap(0.1, initial_gap=10.0, dead_reckoning=False)
    >>> naive.reset(1)
    >>> [float(naive.update(y, np.array([m]))[0][0]) for y, m in zip(ys, (1, 0, 0))]
    [8.0, 5.0, 5.0]
    """

    def __init__(self, sample_period: float, initial_gap: float, *,
                 dead_reckoning: bool = True) -> None:
        self.sample_period = float(sample_period)
        self.initial_gap = float(initial_gap)
        self.dead_reckoning = check_flag(dead_reckoning, "dead_reckoning")

    def reset(self, n_paths: int) -> None:
        """Start all paths from the initial gap."""
        self.gap = np.full(n_paths, self.initial_gap)
        self._closing: np.ndarray | None = None

    def update(self, y: np.ndarray, mode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimates at this sample: ``(gap, closing speed v_ego - v_lead)``, each (n_paths,)."""
        closing = y[:, 1]
        if not self.dead_reckoning:
            self.gap = DESIRED_GAP - y[:, 0]
            return self.gap, closing
        if self._closing is not None:
            propagated = self.gap - 0.5 * self.sample_period * (self._closing + closing)
        else:
            propagated = self.gap
        self.gap = np.where(mode == DETECTED, DESIRED_GAP - y[:, 0], propagated)
        self._closing = closing.copy()
        return self.gap, closing


class _GapController(Controller):
    """A baseline acting on the :class:`PerceivedGap` estimates, limited to ``limits``."""

    def __init__(self, sample_period: float, *, initial_gap: float,
                 limits: tuple[float, float], dead_reckoning: bool) -> None:
        super().__init__(sample_period)
        self.limits = limits
        self._estimator = PerceivedGap(sample_period, initial_gap,
                                       dead_reckoning=dead_reckoning)

    def reset(self, n_paths: int, rng: np.random.Generator | None = None) -> None:
        self._estimator.reset(n_paths)


# -- IDM -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class IDMParameters:
    """Parameters of the intelligent driver model.

    Desired speed, maximum acceleration, comfortable deceleration, exponent and jam
    distance are the standard values of Treiber, Hennecke and Helbing (2000), Table I
    (v0 = 120 km/h, a = 0.73 m/s^2, b = 1.67 m/s^2, delta = 4, s0 = 2 m).  The time gap
    (1.6 s there) is adapted so that the equilibrium gap at the leader's speed of 5 m/s
    is the paper's 5 m: ``T = (5 sqrt(1 - (5/v0)^delta) - s0) / 5`` = 0.5997 s
    (:meth:`adapted`).  A 1.6 s gap at 5 m/s would be 10 m.

    Attributes
    ----------
    desired_speed : float
        v0, m/s.
    time_gap : float
        T, s.
    jam_distance : float
        s0, m.
    max_acceleration : float
        a, m/s^2.
    comfortable_deceleration : float
        b, m/s^2 (positive).
    exponent : float
        delta.

    Examples
    --------
    With the standard 1.6 s time gap the equilibrium gap at 5 m/s is 10 m; the adapted
    parameters bring it to the paper's 5 m:

    >>> from mjls.acc.controllers import IDMParameters, idm_equilibrium_gap
    >>> standard, adapted = IDMParameters(), IDMParameters.adapted()
    >>> print(f"{float(idm_equilibrium_gap(5.0, standard)):.2f}")
    10.00
    >>> print(f"{adapted.time_gap:.4f} {float(idm_equilibrium_gap(5.0, adapted)):.2f}")
    0.5997 5.00
    """

    desired_speed: float = 120.0 / 3.6
    time_gap: float = 1.6
    jam_distance: float = 2.0
    max_acceleration: float = 0.73
    comfortable_deceleration: float = 1.67
    exponent: float = 4.0

    @classmethod
    def adapted(cls, gap: float = DESIRED_GAP, speed: float = INITIAL_LEADER[1]
                ) -> IDMParameters:
        """Standard values with the time gap that makes ``s_e(speed) = gap``.

        Examples
        --------
        >>> from mjls.acc.controllers import IDMParameters, idm_equilibrium_gap
        >>> p = IDMParameters.adapted()
        >>> print(f"{p.time_gap:.4f} {float(idm_equilibrium_gap(5.0, p)):.6f}")
        0.5997 5.000000
        """
        base = cls()
        root = np.sqrt(1.0 - (speed / base.desired_speed) ** base.exponent)
        T = (gap * root - base.jam_distance) / speed
        if T <= 0:
            raise ValueError(f"no positive time gap gives gap {gap} m at speed {speed} m/s")
        return cls(time_gap=float(T))


def idm_acceleration(gap: Any, speed: Any, closing_speed: Any, params: IDMParameters
                     ) -> np.ndarray:
    r"""Acceleration of the intelligent driver model, from Treiber and Kesting (2013), chapter 11.

    .. math::

        a \left[1 - (v / v_0)^\delta - (s^*(v, \Delta v) / s)^2\right], \quad
        s^* = s_0 + \max\!\left(0,\; v T + \frac{v \Delta v}{2 \sqrt{a b}}\right)

    with ``Delta v = v - v_lead`` the closing speed.  A gap below 1 cm is taken as 1 cm
    (the braking term is infinite at 0; the caller limits the result).

    Parameters
    ----------
    gap, speed, closing_speed : array_like
        s (m), v (m/s), Delta v (m/s), broadcast together.
    params : IDMParameters

    Returns
    -------
    ndarray

    Examples
    --------
    At the equilibrium gap the acceleration is zero:

    >>> from mjls.acc.controllers import IDMParameters, idm_acceleration
    >>> p = IDMParameters.adapted()
    >>> print(f"{abs(float(idm_acceleration(5.0, 5.0, 0.0, p))):.1e}")
    0.0e+00
    """
    s = np.maximum(np.asarray(gap, dtype=float), 0.01)
    v = np.asarray(speed, dtype=float)
    dv = np.asarray(closing_speed, dtype=float)
    p = params
    interaction = v * p.time_gap + v * dv / (2.0 * np.sqrt(p.max_acceleration
                                                          * p.comfortable_deceleration))
    s_star = p.jam_distance + np.maximum(0.0, interaction)
    return p.max_acceleration * (1.0 - (v / p.desired_speed) ** p.exponent - (s_star / s) ** 2)


def idm_equilibrium_gap(speed: Any, params: IDMParameters) -> np.ndarray:
    r"""Textbook IDM equilibrium gap :math:`s_e(v) = (s_0 + v T) / \sqrt{1 - (v/v_0)^\delta}`.

    Treiber and Kesting (2013), ch. 11; valid for ``0 <= v < v0``.

    Examples
    --------
    >>> from mjls.acc.controllers import IDMParameters, idm_equilibrium_gap
    >>> print(f"{float(idm_equilibrium_gap(0.0, IDMParameters())):.1f}")
    2.0
    """
    v = np.asarray(speed, dtype=float)
    p = params
    return (p.jam_distance + v * p.time_gap) / np.sqrt(1.0 - (v / p.desired_speed) ** p.exponent)


class IDMController(_GapController):
    """The IDM on the perceived gap and closing speed, with the ego speed integrated.

    Parameters
    ----------
    sample_period : float
    params : IDMParameters, optional
        Default :meth:`IDMParameters.adapted`.
    initial_speed : float
        Ego speed at t = 0 (known to the ego vehicle), m/s.
    initial_gap : float
        Gap estimate before the first detection, m.
    limits : (float, float)
        Acceleration range, default :data:`ACCEL_LIMITS`.
    dead_reckoning : bool
        Gap estimate of :class:`PerceivedGap` (default True).

    Examples
    --------
    Two paths at the initial speed of 1 m/s: one 10 m behind a faster leader (it speeds
    up gently), one 1 m behind and closing in at 1 m/s (it brakes hard):

    >>> import numpy as np
    >>> from mjls.acc.controllers import IDMController
    >>> idm = IDMController(0.05, initial_speed=1.0, initial_gap=10.0)
    >>> idm.reset(2)
    >>> y = np.array([[-5.0, -4.0], [4.0, 1.0]])
    >>> idm(0.0, y, np.array([1, 1])).round(2)
    array([[ 0.7 ],
           [-6.07]])
    """

    def __init__(self, sample_period: float, params: IDMParameters | None = None, *,
                 initial_speed: float, initial_gap: float,
                 limits: tuple[float, float] = ACCEL_LIMITS,
                 dead_reckoning: bool = True) -> None:
        super().__init__(sample_period, initial_gap=initial_gap, limits=limits,
                         dead_reckoning=dead_reckoning)
        self.params = IDMParameters.adapted() if params is None else params
        self.initial_speed = float(initial_speed)

    def reset(self, n_paths: int, rng: np.random.Generator | None = None) -> None:
        super().reset(n_paths, rng)
        self._speed = np.full(n_paths, self.initial_speed)
        self._last: np.ndarray | None = None

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        if self._last is not None:
            self._speed = self._speed + self.sample_period * self._last
        gap, closing = self._estimator.update(y, mode)
        u = np.clip(idm_acceleration(gap, self._speed, closing, self.params), *self.limits)
        self._last = u
        return u[:, None]


# -- rule-based ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RuleParameters:
    """The rules of the rule-based controller, evaluated in this order on the estimates.

    1. Emergency: if the gap estimate is below ``emergency_gap`` and the vehicles are
       closing in (closing speed > 0), brake with ``emergency_brake``.
    2. Otherwise track a target closing speed
       ``c* = clip(gap_gain (gap - 5), -max_closing, max_closing)`` with three
       commands: ``accelerate`` if the closing speed is below ``c* - band``, ``brake``
       if it is above ``c* + band``, and 0 (hold speed) in between.

    The gap error thus decays at about ``gap_gain`` per second once the speed tracks;
    the command levels are of the order of IDM's a and b.

    Attributes
    ----------
    gap_gain : float
        1/s.
    max_closing : float
        m/s.
    band : float
        m/s.
    accelerate, brake, emergency_brake : float
        m/s^2.
    emergency_gap : float
        m.

    Examples
    --------
    The target closing speed 10 m behind the leader is capped at ``max_closing``; a
    variant with a wider dead band is a :func:`dataclasses.replace` away:

    >>> import dataclasses
    >>> import numpy as np
    >>> from mjls.acc.controllers import RuleParameters
    >>> r = RuleParameters()
    >>> print(np.clip(r.gap_gain * (10.0 - 5.0), -r.max_closing, r.max_closing))
    2.0
    >>> dataclasses.replace(r, band=0.5).band
    0.5
    """

    gap_gain: float = 0.5
    max_closing: float = 2.0
    band: float = 0.25
    accelerate: float = 1.5
    brake: float = -2.0
    emergency_brake: float = -6.0
    emergency_gap: float = 2.0


class RuleBasedController(_GapController):
    """Rule-based cruise control on the perceived gap (:class:`RuleParameters`).

    Parameters
    ----------
    sample_period : float
    rules : RuleParameters, optional
    initial_gap : float
        Gap estimate before the first detection, m.
    limits : (float, float)
        Acceleration range, default :data:`ACCEL_LIMITS`.
    dead_reckoning : bool
        Gap estimate of :class:`PerceivedGap` (default True).

    Examples
    --------
    Three detected paths: 10 m behind and slower than the leader (accelerate), 1 m
    behind and closing in (emergency brake), at the set point (hold the speed):

    >>> import numpy as np
    >>> from mjls.acc.controllers import RuleBasedController
    >>> rbc = RuleBasedController(0.05, initial_gap=10.0)
    >>> rbc.reset(3)
    >>> y = np.array([[-5.0, -4.0], [4.0, 1.0], [0.0, 0.0]])
    >>> rbc(0.0, y, np.array([1, 1, 1]))
    array([[ 1.5],
           [-6. ],
           [ 0. ]])
    """

    def __init__(self, sample_period: float, rules: RuleParameters | None = None, *,
                 initial_gap: float, limits: tuple[float, float] = ACCEL_LIMITS,
                 dead_reckoning: bool = True) -> None:
        super().__init__(sample_period, initial_gap=initial_gap, limits=limits,
                         dead_reckoning=dead_reckoning)
        self.rules = RuleParameters() if rules is None else rules

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        r = self.rules
        gap, closing = self._estimator.update(y, mode)
        target = np.clip(r.gap_gain * (gap - DESIRED_GAP), -r.max_closing, r.max_closing)
        u = np.where(closing < target - r.band, r.accelerate,
                     np.where(closing > target + r.band, r.brake, 0.0))
        u = np.where((gap < r.emergency_gap) & (closing > 0.0), r.emergency_brake, u)
        return np.clip(u, *self.limits)[:, None]


# -- learning-based -------------------------------------------------------------------------
class LinearPolicy(Controller):
    """A learned linear policy ``u = clip(theta @ y)`` that ignores the mode flag.

    Parameters
    ----------
    sample_period : float
    theta : array_like, shape (2,)
    limits : (float, float)

    Examples
    --------
    The command is ``theta @ y`` limited to :data:`ACCEL_LIMITS`, the same in both modes:

    >>> import numpy as np
    >>> from mjls.acc.controllers import LinearPolicy
    >>> policy = LinearPolicy(0.05, [-1.0, -2.0])
    >>> policy(0.0, np.array([[-5.0, -4.0], [1.0, 0.0]]), np.array([0, 1]))
    array([[ 3.],
           [-1.]])
    """

    def __init__(self, sample_period: float, theta: Any,
                 limits: tuple[float, float] = ACCEL_LIMITS) -> None:
        super().__init__(sample_period)
        self.theta = np.asarray(theta, dtype=float).reshape(2)
        self.limits = limits

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        return np.clip(y @ self.theta, *self.limits)[:, None]

    def describe(self) -> str:
        """The policy in one line (used by the study's report)."""
        return f"theta = {self.theta.round(4).tolist()} (u = theta . y)"


def learn_linear_policy(
    sample_period: float,
    *,
    rng: Any = 0,
    n_initial: int = 32,
    horizon: float = 10.0,
    weights: tuple[np.ndarray, np.ndarray] = LQ_WEIGHTS,
    limits: tuple[float, float] = ACCEL_LIMITS,
    bounds: tuple[tuple[float, float], ...] = ((-10.0, 0.0), (-10.0, 0.0)),
    maxiter: int = 60,
) -> np.ndarray:
    r"""Fit the learning-based controller's policy by direct policy search.

    The training environment is the nominal plant with perfect perception: the ACC error
    model sampled with period ``h`` (zero-order hold, exact), ``y = x``, a leader at
    constant speed, commands limited to ``limits``.  The training data are ``n_initial``
    initial error states drawn uniformly from [-10, 10] m x [-5, 5] m/s with ``rng``.
    The policy ``u = clip(theta . x)`` minimises the empirical cost

    .. math::

        J(\theta) = \frac{1}{n} \sum_{\text{runs}} \sum_k h \left(x_k^T Q x_k
        + R u_k^2\right) \quad \text{over } [0, \text{horizon}]

    found by differential evolution (Storn and Price 1997; ``scipy.optimize``), seeded
    with ``rng``, so the result is deterministic under the seed.  This is policy search
    in the sense of reinforcement learning restricted to linear policies (Mania, Guy and
    Recht 2018): no model of the plant is used, only rollouts.

    Parameters
    ----------
    sample_period : float
    rng : int or numpy.random.Generator
        Seed of the training data and of the search.
    n_initial : int
        Number of training runs.
    horizon : float
        Length of each training run, s.
    weights : (Q, R)
        Cost weights, default :data:`LQ_WEIGHTS`.
    limits : (float, float)
        Command range used in training.
    bounds : sequence of (low, high)
        Search box for theta.
    maxiter : int
        Generations of the search.

    Returns
    -------
    ndarray, shape (2,)
        ``theta`` (m/s^2 per m, m/s^2 per m/s).

    Examples
    --------
    >>> from mjls.acc.controllers import learn_linear_policy
    >>> theta = learn_linear_policy(0.05, rng=0, maxiter=20)
    >>> bool((theta < 0).all())
    True
    """
    import scipy.optimize

    generator = np.random.default_rng(rng)
    Phi, Gamma, _, _ = discretize_plant(acc_system(), sample_period)
    Qw, Rw = weights
    x0 = generator.uniform([-10.0, -5.0], [10.0, 5.0], size=(n_initial, 2))
    steps = round(horizon / sample_period)
    h = float(sample_period)

    def cost(theta: np.ndarray) -> np.ndarray:
        th = theta.T[:, None, :]  # (S, 1, 2)
        x = np.broadcast_to(x0, (th.shape[0], *x0.shape)).copy()
        total = np.zeros(th.shape[0])
        for _ in range(steps):
            u = np.clip((x * th).sum(axis=2), *limits)
            total += h * (np.einsum("sna,ab,snb->s", x, Qw, x) + Rw[0, 0] * (u * u).sum(1))
            x = x @ Phi.T + u[..., None] * Gamma[:, 0]
        return total / n_initial

    result = scipy.optimize.differential_evolution(
        cost, bounds, rng=generator, maxiter=maxiter, vectorized=True,
        updating="deferred", polish=False, tol=1e-8,
    )
    return np.asarray(result.x, dtype=float)
