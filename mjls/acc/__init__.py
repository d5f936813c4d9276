"""The adaptive cruise control (ACC) case study of the source paper, end to end.

``python -m mjls.acc`` runs it: three scenarios (paper, Section 5), every controller, 500
Monte Carlo paths each, figures, a metrics table and the paper's claims checked on it
(see :mod:`mjls.acc.study`; ``--setup paper`` for the paper's own comparison).

Modules
-------
:mod:`mjls.acc.model`
    The error model as a :class:`~mjls.MarkovJumpSystem`, the generators, the scenarios
    and the conversions between error state and physical quantities, with the package's
    one sign convention (gap = ``5 - x1`` > 0 while behind; collision when gap <= 0).
:mod:`mjls.acc.sampled`
    The sampled-data loop of a static-gain controller as an exact discrete-time MJLS,
    and its exact moments.
:mod:`mjls.acc.setting`
    What a controller is built for (:class:`~mjls.acc.setting.Setting`) and the
    model-based designs (PGC, SSC, LQ), shared through a cache.
:mod:`mjls.acc.baselines`, :mod:`mjls.acc.kalman`, :mod:`mjls.acc.mpc`
    IDM, a rule-based and a learning-based controller; the mode-aware Kalman filter and
    state feedback on its estimate; constrained MPC on the estimate.
:mod:`mjls.acc.hinf`
    The H-infinity static output-feedback design from the leader's acceleration to the
    gap error (row ``Hinf`` of the study).
:mod:`mjls.acc.controllers`
    The factories and the registry :data:`~mjls.acc.controllers.CONTROLLERS` (PGC, SSC,
    IDM, RBC, LBC, the ideal-perception LQ reference, KF-PGC, KF-LQR, KF-MPC), in the
    Monte Carlo loop's controller interface.
:mod:`mjls.acc.metrics`
    Performance, comfort and safety metrics.
:mod:`mjls.acc.study`, :mod:`mjls.acc.report`, :mod:`mjls.acc.figures`
    The study (setups ``robust`` and ``paper``, parallel jobs), its report (the paper's
    claims checked on the metrics) and its figures.
:mod:`mjls.acc.sweep`
    PGC against the Kalman-filter controllers over a range of misdetection rates.
:mod:`mjls.acc.detector_study`
    The flag seen through a detector with error probability epsilon: the nominal design on
    a wrong flag against detector-based, mode-independent and IMM-based control.

Imports go one way: model, sampled -> setting -> baselines, kalman -> mpc -> controllers
-> study, sweep -> report, figures.

The controllers are imported on first use of :mod:`mjls.acc.controllers` (they need the
simulation engine); this package itself only loads the model.
"""

from __future__ import annotations

from .model import (
    DESIRED_GAP,
    HIGH_MISDETECTION,
    INITIAL_EGO,
    INITIAL_LEADER,
    INITIAL_MODE,
    INITIAL_STATE,
    LOW_MISDETECTION,
    MEASUREMENTS,
    NOISE_GAINS,
    SCENARIOS,
    Scenario,
    acc_system,
    collided,
    from_physical,
    gap,
    get_scenario,
    ideal_perception_system,
    measurement_covariance,
    relative_distance,
    to_physical,
)
from .sampled import SampledMoments, discretize_plant, sampled_closed_loop, sampled_moments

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
    "SampledMoments",
    "Scenario",
    "acc_system",
    "collided",
    "discretize_plant",
    "from_physical",
    "gap",
    "get_scenario",
    "ideal_perception_system",
    "measurement_covariance",
    "relative_distance",
    "sampled_closed_loop",
    "sampled_moments",
    "to_physical",
]
