"""mjls: Markov jump linear systems for python-control.

Control under imperfect (AI-based) perception: a Markov chain switches the measurement
equation (misdetection) and a Wiener process corrupts it (noise).  mjls gives the model
class, exact mean-square analysis, the LMI certificates and syntheses of the source paper,
a seeded Monte Carlo engine and the adaptive cruise control case study.

Heavy optional dependencies (cvxpy, filterpy, matplotlib, piqp) are imported only by the
functions that need them.
"""

from __future__ import annotations

from .detector import (
    Detector,
    DetectorGain,
    DetectorSynthesisResult,
    JointChain,
    detector_feedback,
    detector_h2_synthesis,
    detector_hinf_synthesis,
    detector_pgc_synthesis,
    detector_ssc_synthesis,
)
from .estimation import BatchKalmanFilter, ModeKalmanFilter, discretize, informative_channels
from .exceptions import InfeasibleError, SolverError
from .h2 import h2_norm
from .hinf import H2Certificate, HinfCertificate, WorstCaseDisturbance, h2_certificate, hinf_norm
from .identification import (
    GeneratorBox,
    GeneratorFit,
    NoiseFit,
    PerceptionLog,
    fit_generator,
    fit_noise,
    generator_box,
    load_log,
    simulate_jumps,
)
from .imm import IMMFilter, IMMStateFeedback
from .intermittent import (
    CovarianceBounds,
    CriticalProbability,
    RiccatiMonteCarlo,
    critical_arrival_probability,
    expected_covariance_bounds,
    gilbert_elliott_covariance,
)
from .lmi import (
    PGCSweep,
    SynthesisResult,
    UBSCertificate,
    pgc_sweep,
    pgc_synthesis,
    ssc_synthesis,
    ubs_analysis,
)
from .model import MarkovJumpSystem, ModeArrays
from .moments import (
    MomentResponse,
    StabilityResult,
    moment_response,
    ms_stability,
    steady_state_moment,
)
from .norm_synthesis import NormSynthesis, h2_synthesis, hinf_synthesis
from .plotting import plot_bands, plot_modes
from .riccati import LQRResult, lqr
from .simulation import Controller, SimulationResult, StaticGain, simulate

__version__ = "0.2.0"

__all__ = [
    "BatchKalmanFilter",
    "Controller",
    "CovarianceBounds",
    "CriticalProbability",
    "Detector",
    "DetectorGain",
    "DetectorSynthesisResult",
    "GeneratorBox",
    "GeneratorFit",
    "H2Certificate",
    "HinfCertificate",
    "IMMFilter",
    "IMMStateFeedback",
    "InfeasibleError",
    "JointChain",
    "LQRResult",
    "MarkovJumpSystem",
    "ModeArrays",
    "ModeKalmanFilter",
    "MomentResponse",
    "NoiseFit",
    "NormSynthesis",
    "PGCSweep",
    "PerceptionLog",
    "RiccatiMonteCarlo",
    "SimulationResult",
    "SolverError",
    "StabilityResult",
    "StaticGain",
    "SynthesisResult",
    "UBSCertificate",
    "WorstCaseDisturbance",
    "critical_arrival_probability",
    "detector_feedback",
    "detector_h2_synthesis",
    "detector_hinf_synthesis",
    "detector_pgc_synthesis",
    "detector_ssc_synthesis",
    "discretize",
    "expected_covariance_bounds",
    "fit_generator",
    "fit_noise",
    "generator_box",
    "gilbert_elliott_covariance",
    "h2_certificate",
    "h2_norm",
    "h2_synthesis",
    "hinf_norm",
    "hinf_synthesis",
    "informative_channels",
    "load_log",
    "lqr",
    "moment_response",
    "ms_stability",
    "pgc_sweep",
    "pgc_synthesis",
    "plot_bands",
    "plot_modes",
    "simulate",
    "simulate_jumps",
    "ssc_synthesis",
    "steady_state_moment",
    "ubs_analysis",
]
