"""A detector's time base must be its system's: detector_feedback, DetectorGain, designs.

A discrete-time detector's transition probabilities are per sample; with another dt the
joint chain would describe other delays (Detector.lagging(2, 1.0, dt=0.5) catches up with
probability 1/3 per step, a 1 s mean delay only at dt = 0.5).  A mismatch is refused.
"""

import numpy as np
import pytest
from conftest import requires

import mjls

GAINS = [[[0.1]], [[0.2]]]


def dt_system(dt=0.1):
    return mjls.MarkovJumpSystem([[[0.5]], [[0.9]]], 1.0, 1.0, [[0.9, 0.1], [0.2, 0.8]], dt=dt,
                                 noise=0.1, process_noise=1.0)


def ct_system():
    return mjls.MarkovJumpSystem([[[-1.0]], [[0.5]]], 1.0, 1.0, [[-1.0, 1.0], [2.0, -2.0]],
                                 noise=0.1, process_noise=1.0)


class TestDetectorFeedback:
    @pytest.mark.parametrize("sys_dt, det_dt", [(0.1, 0.5), (0.1, 0.05), (0.5, 0.1),
                                                (1, 2)])
    def test_a_different_period_is_refused_with_both_values(self, sys_dt, det_dt):
        det = mjls.Detector.lagging(2, 1.0, dt=det_dt)
        with pytest.raises(ValueError, match="detector") as info:
            mjls.detector_feedback(dt_system(sys_dt), det, GAINS)
        assert f"detector.dt = {det_dt!r}" in str(info.value)
        assert f"sys.dt = {sys_dt!r}" in str(info.value)

    def test_the_reported_case(self):
        with pytest.raises(ValueError, match=r"detector.dt = 0.5 must equal sys.dt = 0.1"):
            mjls.detector_feedback(dt_system(0.1), mjls.Detector.lagging(2, 1.0, dt=0.5),
                                   GAINS)

    @pytest.mark.parametrize("det_dt", [0.1, 0.1 * (1 + 1e-15), True])
    def test_the_same_period_or_an_unspecified_one_is_accepted(self, det_dt):
        det = mjls.Detector.lagging(2, 1.0, dt=det_dt)
        cl = mjls.detector_feedback(dt_system(0.1), det, GAINS)
        assert cl.dt == 0.1
        # the catch-up probability of the joint chain is 1 / (1 + mean delay in steps)
        steps = 1.0 if det_dt is True else 1.0 / 0.1
        assert det.jump[0, 1, 0, 1] == pytest.approx(1 / (1 + steps))

    def test_an_unspecified_system_period_accepts_any_detector_period(self):
        cl = mjls.detector_feedback(dt_system(True), mjls.Detector.lagging(2, 1.0, dt=0.5),
                                    GAINS)
        assert cl.dt is True

    def test_continuous_detector_with_discrete_system_and_vice_versa(self):
        with pytest.raises(ValueError, match=r"detector must be discrete-time as sys\.dt"):
            mjls.detector_feedback(dt_system(), mjls.Detector.lagging(2, 1.0), GAINS)
        with pytest.raises(ValueError, match=r"detector must be continuous-time as sys\.dt"):
            mjls.detector_feedback(ct_system(), mjls.Detector.lagging(2, 1.0, dt=0.1), GAINS)


class TestDetectorGain:
    def test_a_discrete_detector_must_step_at_the_sample_period(self):
        with pytest.raises(ValueError, match=r"detector.dt = 0.5 must equal sample_period = 0.1"):
            mjls.DetectorGain(mjls.Detector.lagging(2, 1.0, dt=0.5), GAINS, 0.1)
        mjls.DetectorGain(mjls.Detector.lagging(2, 1.0, dt=0.1), GAINS, 0.1)
        mjls.DetectorGain(mjls.Detector.lagging(2, 1.0, dt=True), GAINS, 0.1)

    def test_the_system_is_checked_when_simulated(self):
        ctrl = mjls.DetectorGain(mjls.Detector.lagging(2, 1.0, dt=True), GAINS, 0.1)
        ctrl.check_system(dt_system(0.1))
        with pytest.raises(ValueError, match="detector must be continuous-time"):
            ctrl.check_system(ct_system())
        ctrl = mjls.DetectorGain(mjls.Detector.lagging(2, 1.0), GAINS, 0.1)
        with pytest.raises(ValueError, match="detector must be discrete-time"):
            mjls.simulate(dt_system(0.1), 0.1 * np.arange(5), [1.0], 0, controller=ctrl,
                          rng=0)


@requires("cvxpy")
class TestDesigns:
    @pytest.mark.parametrize("design", ["detector_hinf_synthesis", "detector_h2_synthesis"])
    def test_norm_designs_refuse_another_period(self, design):
        with pytest.raises(ValueError, match=r"detector.dt = 0.5 must equal sys.dt = 0.1"):
            getattr(mjls, design)(dt_system(0.1), mjls.Detector.lagging(2, 1.0, dt=0.5))

    @pytest.mark.parametrize("design, args", [("detector_ssc_synthesis", ()),
                                              ("detector_pgc_synthesis", (1.0, 1.0, 1.0)),
                                              ("detector_hinf_synthesis", ())])
    def test_designs_refuse_a_discrete_detector_for_a_continuous_system(self, design, args):
        with pytest.raises(ValueError, match="detector must be continuous-time"):
            getattr(mjls, design)(ct_system(), mjls.Detector.lagging(2, 1.0, dt=0.1), *args)
