"""What a controller of the ACC study is built for: the :class:`Setting` and the designs.

A controller factory ``f(setting) -> Controller`` (the registry
:data:`~mjls.acc.controllers.CONTROLLERS`) reads everything it needs from a
:class:`Setting`: the scenario, the true plant, the model the designs use, the sample
period, the measurement model, the seed, the initial condition and whether the baselines
dead-reckon through a misdetection.  The model-based designs (:func:`pgc_design`,
:func:`pgc_sampled_design`, :func:`ssc_design`, :func:`lq_design`) are computed once per
design model and shared through :meth:`Setting.memo`.

This module depends on the model and the sampled plant only, so any controller module may
import it; the registry in :mod:`mjls.acc.controllers` imports the controller modules,
never the other way round.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import check_flag, check_measurement, check_positive
from ..model import MarkovJumpSystem
from .model import (
    DESIRED_GAP,
    INITIAL_LEADER,
    INITIAL_STATE,
    LOW_MISDETECTION,
    Scenario,
    acc_system,
    measurement_covariance,
)

if TYPE_CHECKING:
    from ..lmi import SynthesisResult
    from ..riccati import LQRResult

__all__ = [
    "ACCEL_LIMITS",
    "DETECTED",
    "LQ_WEIGHTS",
    "PGC_GAMMAS",
    "Setting",
    "lq_design",
    "pgc_design",
    "pgc_sampled_design",
    "ssc_design",
    "time_grid",
]

#: Acceleration range of the baselines, m/s^2.  -8 m/s^2 (0.8 g) is about the tyre-road
#: friction limit on dry asphalt (friction coefficient about 0.8; Wong, *Theory of Ground
#: Vehicles*, 4th ed., 2008, ch. 1); +3 m/s^2 is about what an ordinary passenger car
#: achieves at full throttle from low speed (0-100 km/h in about 9 s averages 3.1 m/s^2).
ACCEL_LIMITS = (-8.0, 3.0)

#: Design numbers (gamma1_bar, gamma2_bar, gamma3_bar) of the paper's PGC (Section 5).
PGC_GAMMAS = (0.8, 0.1, 1.0)

#: Weights (Q, R) of the LQ reference and of the learned policy's training cost, by
#: Bryson's rule (Bryson and Ho 1975, sec. 5.4; Franklin, Powell and Emami-Naeini,
#: *Feedback Control of Dynamic Systems*): 1 / (largest acceptable value)^2 with 1 m of
#: distance error, 1 m/s of speed error and 3 m/s^2 (the acceleration limit) of command.
LQ_WEIGHTS = (np.eye(2), np.array([[1.0 / 9.0]]))

#: Mode index of the detected leader (mode 0 is misdetection).
DETECTED = 1


# -- the setting a controller is built for -----------------------------------------------
@dataclass(eq=False)
class Setting:
    """Everything a controller factory may use.

    Attributes
    ----------
    scenario : Scenario
    plant : MarkovJumpSystem
        The true plant of the scenario (its generator).
    design_plant : MarkovJumpSystem
        The model the model-based designs use (by default the low-misdetection model in
        every scenario: the designer does not know the weather).
    sample_period : float
        Perception and control period ``h``.
    measurement : {'white', 'sampled'}
        Measurement-noise model of the simulation.
    seed : int
        Seed for anything random in a design (the learned policy).
    initial_state : ndarray, shape (2,)
        Error state at t = 0 (known to the controllers that need a prior).
    initial_leader_speed : float
        Leader speed at t = 0 (m/s).
    cache : dict
        Shared between the settings of one study, see :meth:`memo`.
    dead_reckoning : bool
        Whether the gap-based baselines (IDM, RBC) propagate the last detected gap through
        a misdetection (default, the ``robust`` setup) or read the corrupted distance
        channel as the gap at every sample, as perception-unaware controllers do (the
        ``paper`` setup; :mod:`mjls.acc.baselines`).

    Examples
    --------
    The study's setting for the high-misdetection scenario: the true plant has the
    scenario's generator, the designs use the low-misdetection model.

    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.setting import Setting
    >>> setting = Setting.default(get_scenario(3))
    >>> print(setting.plant.generator[1, 0], setting.design_plant.generator[1, 0])
    3.0 0.5
    >>> setting.sample_period, setting.initial_gap, setting.initial_ego_speed
    (0.05, 10.0, 1.0)
    >>> setting.measurement_covariance()[1].diagonal().round(2)
    array([0.05, 5.  ])

    :meth:`memo` computes a value once per key:

    >>> setting.memo("answer", lambda: 42), setting.memo("answer", lambda: 0)
    (42, 42)
    """

    scenario: Scenario
    plant: MarkovJumpSystem
    design_plant: MarkovJumpSystem
    sample_period: float
    measurement: str = "white"
    seed: int = 0
    initial_state: np.ndarray = field(default_factory=lambda: INITIAL_STATE.copy())
    initial_leader_speed: float = INITIAL_LEADER[1]
    cache: dict = field(default_factory=dict)
    dead_reckoning: bool = True

    def __post_init__(self) -> None:
        check_measurement(self.measurement)
        check_flag(self.dead_reckoning, "dead_reckoning")

    @property
    def initial_gap(self) -> float:
        """Gap at t = 0 in metres."""
        return DESIRED_GAP - float(self.initial_state[0])

    @property
    def initial_ego_speed(self) -> float:
        """Ego speed at t = 0 in m/s."""
        return self.initial_leader_speed + float(self.initial_state[1])

    def measurement_covariance(self) -> np.ndarray:
        """Per-sample measurement covariance ``R_i`` of the simulated sensor, (N, p, p)."""
        return measurement_covariance(self.plant, self.sample_period, self.measurement)

    def memo(self, key: Any, compute: Callable[[], Any]) -> Any:
        """``compute()`` once per key for all settings sharing this cache."""
        if key not in self.cache:
            self.cache[key] = compute()
        return self.cache[key]

    @classmethod
    def default(cls, scenario: Scenario, sample_period: float = 0.05, **kwargs: Any) -> Setting:
        """The study's setting for a scenario: design on the low-misdetection model."""
        return cls(scenario, scenario.system(), acc_system(LOW_MISDETECTION), sample_period,
                   **kwargs)


def _generator_key(sys: MarkovJumpSystem) -> tuple:
    return tuple(np.asarray(sys.generator).ravel().round(12))


def pgc_design(setting: Setting) -> SynthesisResult:
    """PGC synthesis result (:func:`mjls.pgc_synthesis`, gammas :data:`PGC_GAMMAS`).

    Computed once per design generator for all settings sharing the cache.

    Examples
    --------
    The paper's detected-mode gain (Section 5); a second call returns the cached result:

    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.setting import Setting, pgc_design
    >>> setting = Setting.default(get_scenario(1))
    >>> result = pgc_design(setting)
    >>> result.gains[1].round(2)
    array([[-2.61, -1.76]])
    >>> pgc_design(setting) is result
    True
    """
    from ..lmi import pgc_synthesis

    return setting.memo(("pgc", _generator_key(setting.design_plant)),
                        lambda: pgc_synthesis(setting.design_plant, *PGC_GAMMAS))


def pgc_sampled_design(setting: Setting) -> SynthesisResult:
    """PGC designed directly on the sampled plant at the study's sample period.

    The discrete-time Proposition 3 (:func:`mjls.pgc_synthesis` on
    :func:`~mjls.acc.sampled.sampled_plant`) with the continuous design numbers of
    :data:`PGC_GAMMAS` carried over: the decay rate ``gamma1`` per second becomes the decay
    ``1 - exp(-gamma1 h)`` of E[V] per sample, the bounds ``gamma2, gamma3`` on P stay.
    Cached like :func:`pgc_design`.

    Examples
    --------
    The misdetected mode still ignores the blind distance channel:

    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.setting import Setting, pgc_sampled_design
    >>> result = pgc_sampled_design(Setting.default(get_scenario(1)))
    >>> float(result.gains[0][0, 0]), result.gains[1].shape
    (0.0, (1, 2))
    """
    from ..lmi import pgc_synthesis
    from .sampled import sampled_plant

    gamma1, gamma2, gamma3 = PGC_GAMMAS
    h = setting.sample_period
    key = ("pgc-sampled", h, _generator_key(setting.design_plant))
    return setting.memo(key, lambda: pgc_synthesis(
        sampled_plant(setting.design_plant, h), -np.expm1(-gamma1 * h), gamma2, gamma3))


def ssc_design(setting: Setting) -> SynthesisResult:
    """SSC synthesis result (:func:`mjls.ssc_synthesis`), cached like :func:`pgc_design`.

    Examples
    --------
    The gains stabilise the design model in the mean-square sense:

    >>> import mjls
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.setting import Setting, ssc_design
    >>> setting = Setting.default(get_scenario(1))
    >>> result = ssc_design(setting)
    >>> mjls.ms_stability(setting.design_plant.feedback(result.gains)).stable
    True
    >>> ssc_design(setting) is result
    True
    """
    from ..lmi import ssc_synthesis

    return setting.memo(("ssc", _generator_key(setting.design_plant)),
                        lambda: ssc_synthesis(setting.design_plant))


def lq_design(setting: Setting) -> LQRResult:
    """LQ state-feedback result (:func:`mjls.lqr`, weights :data:`LQ_WEIGHTS`), cached.

    Examples
    --------
    A and B do not switch, so both modes get the LQR gain of the double integrator:

    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.setting import Setting, lq_design
    >>> result = lq_design(Setting.default(get_scenario(1)))
    >>> [K.round(3) for K in result.gains]
    [array([[-3.   , -3.873]]), array([[-3.   , -3.873]])]
    >>> result.stability.stable
    True
    """
    from ..riccati import lqr

    return setting.memo(("lq", _generator_key(setting.design_plant)),
                        lambda: lqr(setting.design_plant, *LQ_WEIGHTS))


def time_grid(horizon: float, sample_period: float) -> np.ndarray:
    """Sample times ``0, h, ..., horizon`` of a run; ``horizon`` a multiple (>= 2) of ``h``.

    Raises
    ------
    ValueError
        If either is not a positive finite number or the horizon is not a multiple.

    Examples
    --------
    >>> from mjls.acc.setting import time_grid
    >>> time_grid(1.0, 0.25)
    array([0.  , 0.25, 0.5 , 0.75, 1.  ])
    """
    h = check_positive(sample_period, "sample_period")
    horizon = check_positive(horizon, "horizon")
    steps = round(horizon / h)
    if steps < 2 or abs(steps * h - horizon) > 1e-9 * max(1.0, horizon):
        raise ValueError(
            f"horizon ({horizon} s) must be a multiple (at least 2) of sample_period ({h} s)")
    return np.arange(steps + 1) * h
