"""Tuning where the LMIs bind: lane keeping whose modes measure different channels.

The model (a 4-state lateral-error bicycle model at 20 m/s, states lateral offset, its
rate, heading error, yaw-rate error; steering input; road curvature as process noise): with
the lane seen the camera gives offset and heading error and the IMU the yaw rate; with the
lane lost only the yaw rate.  Claims: every detector LMI design fails on it while `tune`
returns a verified detector-based design better than the best mode-independent gain; the
continuous-time design is mean-square unstable at the 20 Hz camera rate while the design
tuned on the sampled loop is stable there; `check_sampled` and `simulate` say so.
"""

import numpy as np
import pytest

import mjls

RATE = 0.05  # 20 Hz camera
OFFSET_AND_HEADING = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
WEIGHTS = {"output": OFFSET_AND_HEADING, "control_weight": [[0.1]]}


def lane_keeping(speed=20.0):
    """Lateral-error model (Rajamani, Vehicle Dynamics and Control, 2nd ed., sec. 2.5)."""
    m, Iz, lf, lr, Cf, Cr = 1573.0, 2873.0, 1.1, 1.58, 80000.0, 80000.0
    a22 = -(2 * Cf + 2 * Cr) / (m * speed)
    a24 = (-2 * Cf * lf + 2 * Cr * lr) / (m * speed)
    a42 = -(2 * Cf * lf - 2 * Cr * lr) / (Iz * speed)
    a44 = -(2 * Cf * lf**2 + 2 * Cr * lr**2) / (Iz * speed)
    A = [[0, 1, 0, 0], [0, a22, -a22 * speed, a24], [0, 0, 0, 1],
         [0, a42, -a42 * speed, a44]]
    B = [[0], [2 * Cf / m], [0], [2 * Cf * lf / Iz]]
    curvature = 0.05 * np.array([[0], [a24 - speed], [0], [a44]])
    seen = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    lost = np.diag([0.0, 0.0, 1.0]) @ seen
    return mjls.MarkovJumpSystem(
        A, B, [lost, seen], [[-2.0, 2.0], [0.2, -0.2]], noise=np.diag([0.05, 0.01, 0.01]),
        process_noise=curvature, disturbance=curvature, mode_names=["lost", "seen"])


@pytest.fixture(scope="module")
def sys():
    return lane_keeping()


@pytest.fixture(scope="module")
def ct_design(sys):
    return mjls.tune(sys, rng=0, **WEIGHTS)


@pytest.mark.slow
def test_every_detector_lmi_fails_and_tune_beats_the_mode_independent_gain(sys):
    det = mjls.Detector.symmetric(2, 0.1)
    designs = [
        lambda: mjls.detector_h2_synthesis(sys, det, input="process_noise", **WEIGHTS),
        lambda: mjls.detector_hinf_synthesis(sys, det, input="disturbance", **WEIGHTS),
        lambda: mjls.detector_ssc_synthesis(sys, det),
        lambda: mjls.detector_ssc_synthesis(sys, det, dilation=1.0),
        lambda: mjls.detector_pgc_synthesis(sys, det, 0.1, 0.5, 2.0),
        lambda: mjls.detector_h2_synthesis(sys, mjls.Detector.mode_independent(2),
                                           input="process_noise", **WEIGHTS),
    ]
    for design in designs:
        # InfeasibleError, or the solver-failure error: both are RuntimeErrors.
        with pytest.raises(RuntimeError):
            design()
    tuned = mjls.tune(sys, detector=det, rng=0, **WEIGHTS)
    shared = mjls.tune(sys, structure=mjls.GainStructure.mode_independent(2, 1, 3), rng=0,
                       **WEIGHTS)
    assert tuned.verified and tuned.outputs == tuple(det.output_names)
    assert tuned.norm < 0.95 * shared.norm
    # Verified independently: the detector loop of the detector layer, its exact H2 norm.
    loop = mjls.detector_feedback(sys, det, tuned.gains)
    K = np.stack(loop.gains)
    z = np.concatenate([np.broadcast_to(OFFSET_AND_HEADING, (K.shape[0], 2, 4)),
                        0.1 * K @ loop.stacked.C], axis=1)
    assert mjls.ms_stability(loop).stable
    assert mjls.h2_norm(loop, output=z) == pytest.approx(tuned.norm, rel=1e-9)


@pytest.mark.slow
def test_the_sampled_loop_design_is_stable_at_its_period_where_the_ct_one_is_not(
        sys, ct_design):
    with pytest.raises(mjls.InfeasibleError, match="not mean-square stable"):
        mjls.check_sampled(sys, ct_design.gains, RATE)
    sampled = mjls.tune(sys, sample_period=RATE, rng=0, **WEIGHTS)
    assert sampled.sample_period == RATE and sampled.closed_loop.dt == RATE
    verdict = mjls.check_sampled(sys, sampled.gains, RATE)
    assert verdict.stable and verdict.radius < 1
    # The same loop built by hand: discretize, then close it.
    direct = mjls.ms_stability(mjls.discretize(sys, RATE).feedback(sampled.gains))
    assert direct.radius == pytest.approx(verdict.radius, rel=1e-9)


def test_check_sampled_agrees_with_discretize_and_feedback(sys, ct_design):
    for h in (0.001, 0.002):
        verdict = mjls.check_sampled(sys, ct_design.gains, h)
        direct = mjls.ms_stability(mjls.discretize(sys, h).feedback(ct_design.gains))
        assert verdict.radius == pytest.approx(direct.radius, rel=1e-12)
    lq = mjls.lqr(mjls.MarkovJumpSystem(sys.stacked.A, sys.stacked.B, np.eye(4),
                                        sys.generator), np.eye(4), 1.0)
    assert mjls.check_sampled(sys, lq.gains, 0.01, feedback="state").stable
    with pytest.raises(ValueError, match="continuous-time"):
        mjls.check_sampled(mjls.discretize(sys, RATE), ct_design.gains, RATE)


# The diverging paths overflow on the way to the non-finite inputs the message is about.
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_simulate_names_the_unstable_sampled_loop(sys, ct_design):
    t = np.arange(0, 1000) * RATE
    radius = mjls.ms_stability(mjls.discretize(sys, RATE).feedback(ct_design.gains)).radius
    assert radius > 1
    with pytest.raises(ValueError, match=r"sampled at sample_period 0\.05") as err:
        mjls.simulate(sys, t, [0.1, 0, 0, 0], 1, rng=0,
                      controller=mjls.StaticGain(ct_design.gains, RATE))
    assert f"{radius:.6g}" in str(err.value)


@pytest.mark.slow
def test_sampled_detector_design_passes_check_sampled(sys):
    det = mjls.Detector.symmetric(2, 0.1)
    res = mjls.tune(sys, detector=det, sample_period=RATE, rng=0, restarts=0, **WEIGHTS)
    verdict = mjls.check_sampled(sys, res.gains, RATE, detector=det)
    assert verdict.radius == pytest.approx(np.exp(res.abscissa), rel=1e-9)
    assert verdict.radius < 1
