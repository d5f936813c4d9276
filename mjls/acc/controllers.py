r"""Cruise controllers for the ACC case study: the factories and the registry.

Every controller is a :class:`mjls.Controller`: at each sample time ``t_k = k h`` it receives
the corrupted measurement ``y_k`` (shape (n_paths, 2): distance error and speed error,
corrupted by the perception) and the perception's mode flag ``r_k`` (0 = leader
misdetected, 1 = detected), for all Monte Carlo paths at once, and returns the ego
acceleration held until the next sample.  Only the ideal-perception LQ reference sees the
true state (it runs on :func:`~mjls.acc.ideal_perception_system`, a perfect sensor), as a
documented exception: it bounds from below what perception costs.

The controllers
---------------
``PGC``
    Performance guaranteed control: mode-dependent static output feedback ``u = K_i y``
    from :func:`mjls.pgc_synthesis` with :math:`\bar\gamma = (0.8, 0.1, 1)` (the paper's
    Proposition 3 and Section 5).  Not limited, so that it is exactly the analysed
    linear loop (its peak command is reported).
``SSC``
    Stochastic stabilising control, ``u = K_i y`` from :func:`mjls.ssc_synthesis`
    (Proposition 2).  Not limited.
``IDM``
    The intelligent driver model (Treiber, Hennecke and Helbing 2000) on the perceived gap
    and closing speed; :class:`IDMParameters` lists and cites the values.
``RBC``
    A rule-based controller (:class:`RuleParameters` lists the rules).
``LBC``
    A learning-based controller: a linear policy on ``y`` found by seeded direct policy
    search on the nominal, perfectly perceived plant (:func:`learn_linear_policy`), then
    deployed on the corrupted measurement.  It ignores the mode flag: it was trained
    where misdetection does not exist.
``LQ-ideal``
    Optimal LQ state feedback (:func:`mjls.lqr`, weights :data:`LQ_WEIGHTS`) on the true
    state: the reference no perception-limited controller can beat on that cost.
``KF-PGC``, ``KF-LQR``, ``KF-MPC``
    The PGC gain, certainty-equivalent LQR and constrained MPC on the estimate of the
    mode-aware Kalman filter (:mod:`mjls.acc.kalman`, :mod:`mjls.acc.mpc`).

The baselines IDM, RBC and LBC (:mod:`mjls.acc.baselines`) are limited to
:data:`ACCEL_LIMITS`.  Through a misdetection IDM and RBC dead-reckon the gap, unless the
setting says otherwise (:attr:`Setting.dead_reckoning`, the paper's perception-unaware
baselines).

Where things live (and the one direction of imports)
----------------------------------------------------
:mod:`mjls.acc.setting` holds :class:`Setting` and the designs; the controller modules
(:mod:`~mjls.acc.baselines`, :mod:`~mjls.acc.kalman`, :mod:`~mjls.acc.mpc`) import it and
the model, never this module; this module imports them all and holds the registry.  Their
public names are re-exported here.

Adding a controller
-------------------
Write the controller class in its own module (importing :mod:`mjls.acc.setting` if it
needs the setting or a design), a factory ``f(setting) -> Controller`` here, and add one
line ``"NAME": factory,`` to :data:`CONTROLLERS`.  The study then simulates it in every
scenario, reports its metrics and, if it has a ``describe()`` method, its design.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..model import MarkovJumpSystem
from ..simulation import Controller, StaticGain
from .baselines import (
    IDMController,
    IDMParameters,
    LinearPolicy,
    PerceivedGap,
    RuleBasedController,
    RuleParameters,
    idm_acceleration,
    idm_equilibrium_gap,
    learn_linear_policy,
)
from .hinf import hinf_controller
from .kalman import KalmanLQR, KalmanStateFeedback, filter_model
from .model import ideal_perception_system
from .mpc import KalmanMPC
from .setting import (
    ACCEL_LIMITS,
    DETECTED,
    LQ_WEIGHTS,
    PGC_GAMMAS,
    Setting,
    lq_design,
    pgc_design,
    pgc_sampled_design,
    ssc_design,
)

__all__ = [
    "ACCEL_LIMITS",
    "CONTROLLERS",
    "DETECTED",
    "LQ_WEIGHTS",
    "PGC_GAMMAS",
    "IDMController",
    "IDMParameters",
    "IdealPerceptionLQ",
    "LinearPolicy",
    "PerceivedGap",
    "RuleBasedController",
    "RuleParameters",
    "Setting",
    "idm_acceleration",
    "idm_equilibrium_gap",
    "kf_lqr",
    "kf_mpc",
    "kf_pgc",
    "learn_linear_policy",
    "lq_design",
    "pgc_design",
    "plant_for",
    "ssc_design",
]


# -- static gains ------------------------------------------------------------------------
class IdealPerceptionLQ(StaticGain):
    """State feedback ``u = K_i x`` on the true state (the ideal-perception reference).

    Identical to :class:`mjls.StaticGain`; the class marks that it must be simulated on
    :func:`~mjls.acc.ideal_perception_system` (``y = x``, no noise).

    Examples
    --------
    The LQ gain on the true initial error state (10 m behind, 4 m/s slower than the
    leader) commands a strong acceleration, whatever the perception mode:

    >>> import numpy as np
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.controllers import IdealPerceptionLQ, Setting, lq_design
    >>> setting = Setting.default(get_scenario(1))
    >>> ctrl = IdealPerceptionLQ(lq_design(setting).gains, setting.sample_period)
    >>> ctrl.ideal_perception
    True
    >>> ctrl(0.0, np.array([[-5.0, -4.0], [-5.0, -4.0]]), np.array([0, 1])).round(2)
    array([[30.49],
           [30.49]])
    """

    ideal_perception = True


# -- the Kalman-filter controllers -------------------------------------------------------
def _filter_kwargs(setting: Setting) -> dict:
    return dict(measurement=setting.measurement, initial_state=setting.initial_state)


def kf_pgc(setting: Setting) -> KalmanStateFeedback:
    """``KF-PGC``: the detected-mode PGC gain on the Kalman estimate.

    Examples
    --------
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.controllers import Setting, kf_pgc
    >>> kf_pgc(Setting.default(get_scenario(1))).gain.round(2)
    array([[-2.61, -1.76]])
    """
    gain = np.asarray(pgc_design(setting).gains[DETECTED])
    return KalmanStateFeedback(filter_model(setting.design_plant.generator), gain,
                               setting.sample_period, **_filter_kwargs(setting))


def kf_lqr(setting: Setting) -> KalmanLQR:
    """``KF-LQR``: certainty-equivalent LQR with the study's LQ weights.

    Examples
    --------
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.controllers import Setting, kf_lqr
    >>> kf_lqr(Setting.default(get_scenario(1))).gain.round(3)
    array([[-3.   , -3.873]])
    """
    return KalmanLQR(filter_model(setting.design_plant.generator), LQ_WEIGHTS,
                     setting.sample_period, **_filter_kwargs(setting))


def kf_mpc(setting: Setting) -> KalmanMPC:
    """``KF-MPC``: Kalman filter + constrained MPC (:data:`~mjls.acc.mpc.MPC_PARAMETERS`).

    Examples
    --------
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.controllers import Setting, kf_mpc
    >>> kf_mpc(Setting.default(get_scenario(1))).accel_limits
    (-8.0, 3.0)
    """
    return KalmanMPC(filter_model(setting.design_plant.generator), LQ_WEIGHTS,
                     setting.sample_period, ACCEL_LIMITS, **_filter_kwargs(setting))


# -- the registry ------------------------------------------------------------------------------
def _pgc(setting: Setting) -> Controller:
    return StaticGain(pgc_design(setting).gains, setting.sample_period)


def _pgc_sampled(setting: Setting) -> Controller:
    return StaticGain(pgc_sampled_design(setting).gains, setting.sample_period)


def _ssc(setting: Setting) -> Controller:
    return StaticGain(ssc_design(setting).gains, setting.sample_period)


def _idm(setting: Setting) -> Controller:
    return IDMController(setting.sample_period, initial_speed=setting.initial_ego_speed,
                         initial_gap=setting.initial_gap,
                         dead_reckoning=setting.dead_reckoning)


def _rbc(setting: Setting) -> Controller:
    return RuleBasedController(setting.sample_period, initial_gap=setting.initial_gap,
                               dead_reckoning=setting.dead_reckoning)


def _lbc(setting: Setting) -> Controller:
    theta = setting.memo(("lbc", setting.sample_period, setting.seed),
                         lambda: learn_linear_policy(setting.sample_period, rng=setting.seed))
    return LinearPolicy(setting.sample_period, theta)


def _lq_ideal(setting: Setting) -> Controller:
    return IdealPerceptionLQ(lq_design(setting).gains, setting.sample_period)


#: Name -> factory(setting) of every controller of the study, in table order.
CONTROLLERS: dict[str, Callable[[Setting], Controller]] = {
    "PGC": _pgc,
    "SSC": _ssc,
    "IDM": _idm,
    "RBC": _rbc,
    "LBC": _lbc,
    "LQ-ideal": _lq_ideal,
    "KF-PGC": kf_pgc,
    "KF-LQR": kf_lqr,
    "KF-MPC": kf_mpc,
    "Hinf": hinf_controller,
    "PGC-d": _pgc_sampled,
}


def plant_for(controller: Controller, setting: Setting) -> MarkovJumpSystem:
    """The plant a controller is simulated on: the true plant, or the ideal-perception
    copy for :class:`IdealPerceptionLQ`.

    Examples
    --------
    >>> from mjls import StaticGain
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.controllers import IdealPerceptionLQ, Setting, lq_design, plant_for
    >>> setting = Setting.default(get_scenario(1))
    >>> gains = lq_design(setting).gains
    >>> plant_for(IdealPerceptionLQ(gains, 0.05), setting).C[0]
    array([[1., 0.],
           [0., 1.]])
    >>> plant_for(StaticGain([[[0.0, -2.52]], [[-2.61, -1.76]]], 0.05), setting) is setting.plant
    True
    """
    if getattr(controller, "ideal_perception", False):
        return ideal_perception_system(setting.plant)
    return setting.plant
