"""H2 and H-infinity gains indexed by the detector output, verified on the joint chain.

Cross-checks: a perfect detector gives the mode-dependent output-feedback design of
:mod:`mjls.norm_synthesis`; the achieved norm is recomputed here on a loop built from
:func:`mjls.detector_feedback`; a forced failure of the verification raises.
"""

import numpy as np
import pytest
from _systems import rate_matrix
from conftest import requires
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import mjls
from mjls.design import criteria
from mjls.design.problem import DesignProblem

pytestmark = requires("cvxpy")

SEEDS = st.integers(0, 2**32 - 1)
DESIGNS = [(mjls.detector_hinf_synthesis, mjls.hinf_synthesis, True),
           (mjls.detector_h2_synthesis, mjls.h2_synthesis, False)]


def plant(dt=0.0):
    """Two modes, one unstable, the second measuring one state only; or a discrete one."""
    if dt:
        rng = np.random.default_rng(4)
        A = np.eye(3) + dt * 0.6 * rng.normal(size=(2, 3, 3))
        return mjls.MarkovJumpSystem(A, rng.normal(size=(2, 3, 1)), rng.normal(size=(2, 2, 3)),
                                     rng.dirichlet([2.0, 2.0], size=2), dt=dt,
                                     process_noise=np.eye(3),
                                     disturbance=rng.normal(size=(2, 3, 1)))
    A = np.array([[[1.0, 0.5], [0.0, -1.0]], [[-1.0, 1.0], [0.3, 0.2]]])
    return mjls.MarkovJumpSystem(A, [[0], [1]], [np.eye(2), np.diag([1.0, 0.0])],
                                 [[-1.0, 1.0], [2.0, -2.0]], disturbance=np.eye(2),
                                 process_noise=np.eye(2))


def random_plant(seed, n=2, spread=0.6, dt=0.0):
    """Random modes with the same sensors in every mode (mode-dependent sensors make the
    shared structural constraint bind: Y_a = C_i^-1 Yhat_l C_i for every mode i); with
    ``dt`` its Euler discretisation."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(2, n, n)) * spread - 0.3 * np.eye(n)
    Q = rate_matrix(rng, 2, 0.3, 2.0)
    B, C, E = rng.normal(size=(2, n, 1)), rng.normal(size=(n, n)), rng.normal(size=(2, n, 1))
    if dt:
        return mjls.MarkovJumpSystem(np.eye(n) + dt * A, dt * B, C, np.eye(2) + dt * Q,
                                     process_noise=np.sqrt(dt) * np.eye(n),
                                     disturbance=np.sqrt(dt) * E, dt=dt)
    return mjls.MarkovJumpSystem(A, B, C, Q, process_noise=np.eye(n), disturbance=E)


def achieved(sys, detector, gains, hinf, state=False):
    """The norm of the loop closed here, z = [C_i x; K_l y] (or [x; K_l y]), joint chain."""
    cl = mjls.detector_feedback(sys, detector, gains)
    chain = detector.joint(sys.generator)
    C = sys.stacked.C[chain.modes]
    z = [np.vstack([np.eye(sys.nstates) if state else Ca, K @ Ca])
         for Ca, K in zip(C, cl.gains, strict=True)]
    assert mjls.ms_stability(cl).stable
    if hinf:
        return mjls.hinf_norm(cl, input="disturbance", output=z).norm
    return mjls.h2_norm(cl, output=z)


@pytest.mark.parametrize(("design", "reference", "hinf"), DESIGNS)
@pytest.mark.parametrize("dt", [0.0, 0.2])
def test_perfect_detector_is_the_mode_dependent_design(design, reference, hinf, dt):
    sys = plant(dt)
    res = design(sys, mjls.Detector.perfect(2, dt=dt), output="state")
    ref = reference(sys, feedback="output", output="state")
    assert res.norm == pytest.approx(ref.norm, rel=1e-4)
    assert res.level == pytest.approx(ref.level, rel=1e-4)
    assert res.norm <= res.level * (1 + res.rtol)
    assert not res.optimal and res.feedback == "output" and len(res.gains) == 2


@pytest.mark.parametrize(("design", "reference", "hinf"), DESIGNS)
def test_mode_independent_gives_one_gain_for_every_mode(design, reference, hinf):
    sys = mjls.MarkovJumpSystem([[[1.0]], [[-1.0]]], 1.0, 1.0, [[-1, 1], [1, -1]],
                                disturbance=1.0, process_noise=1.0)
    det = mjls.Detector.mode_independent(2)
    res = design(sys, det)
    assert len(res.gains) == 1
    cl = mjls.detector_feedback(sys, det, res.gains)
    assert len(cl.gains) == 2 and np.array_equal(cl.gains[0], cl.gains[1])
    A = res.closed_loop.stacked.A
    K = res.gains[0][0, 0]
    np.testing.assert_allclose(A[:, 0, 0], [1.0 + K, -1.0 + K], rtol=1e-12)
    assert K < -1.0  # mode 0 is unstable without feedback
    # the default output is the system's C: here z = [x; u]
    assert achieved(sys, det, res.gains, hinf) == pytest.approx(res.norm, rel=1e-4)
    # one shared gain cannot beat the optimum over mode-dependent gains (C = 1: exact)
    assert res.norm >= reference(sys, feedback="state").optimum * (1 - 1e-4)


@pytest.mark.slow
@pytest.mark.parametrize(("design", "reference", "hinf"), DESIGNS)
@settings(max_examples=6)
@given(seed=SEEDS, error=st.sampled_from([0.0, 0.1, 0.3, 0.5]))
def test_random_problems_verified_or_infeasible(design, reference, hinf, seed, error):
    sys = random_plant(seed)
    det = mjls.Detector.symmetric(2, error, refresh_rate=1.0)
    try:
        res = design(sys, det)
    except (mjls.InfeasibleError, mjls.SolverError):
        # the LMI is only sufficient: an infeasible draw is a counted rejection
        assume(False)
    assert len(res.gains) == 2 and res.abscissa < 0
    assert res.norm <= res.level * (1 + res.rtol)
    assert achieved(sys, det, res.gains, hinf) <= res.level * (1 + res.rtol) + 1e-8


@pytest.mark.slow
@pytest.mark.parametrize(("design", "reference", "hinf"), DESIGNS)
@pytest.mark.parametrize("seed", [0, 4])
@pytest.mark.parametrize("dt", [0.0, 0.2])
def test_a_flag_never_does_worse_than_none(design, reference, hinf, seed, dt):
    # Y_(i,l) = Y_i and K_l = K of the mode-independent design is feasible for the
    # detector's LMIs (the detector does not change how the mode moves), so the optimum
    # with a flag is at most the one without
    sys = random_plant(seed, dt=dt)
    blind = design(sys, mjls.Detector.mode_independent(2, dt=dt))
    det = (mjls.Detector.symmetric(2, 0.1, dt=dt) if dt
           else mjls.Detector.symmetric(2, 0.1, refresh_rate=1.0))
    flagged = design(sys, det)
    assert flagged.optimum <= blind.optimum * (1 + 1e-4)
    assert len(flagged.gains) == 2 and len(flagged.P) == 4
    assert achieved(sys, det, flagged.gains, hinf) == pytest.approx(flagged.norm, rel=1e-4)


@pytest.mark.parametrize(("design", "reference", "hinf"), DESIGNS)
def test_unseen_output_and_blind_output_get_no_gain(design, reference, hinf):
    sys = mjls.MarkovJumpSystem([[[-0.5]], [[-2.0]], [[-1.0]]], 1.0,
                                [[[0.0]], [[0.0]], [[1.0]]],
                                [[-2, 1, 1], [1, -2, 1], [1, 1, -2]], disturbance=1.0,
                                process_noise=1.0)
    # output 0 is shown in the two modes that measure nothing, output 2 never
    det = mjls.Detector.confusion([[1, 0, 0], [1, 0, 0], [0, 1, 0]])
    res = design(sys, det, output="state")
    assert res.gains[0][0, 0] == 0.0 and res.gains[2][0, 0] == 0.0
    assert res.gains[1][0, 0] < 0
    assert achieved(sys, det, res.gains, hinf, state=True) == pytest.approx(res.norm,
                                                                           rel=1e-4)


def test_failed_stability_check_raises(monkeypatch):
    sys = plant()
    real = DesignProblem.loop_matrices

    def zero_gains(self, gains):
        return real(self, np.zeros_like(np.asarray(gains)))
    monkeypatch.setattr(DesignProblem, "loop_matrices", zero_gains)
    with pytest.raises(mjls.SolverError, match="do not stabilise"):
        mjls.detector_h2_synthesis(sys, mjls.Detector.perfect(2))


def test_failed_norm_check_raises(monkeypatch):
    real = criteria.h2_norm
    monkeypatch.setattr(criteria, "h2_norm", lambda cl: 2 * real(cl) + 1)
    with pytest.raises(mjls.SolverError, match="exceeds the promised level"):
        mjls.detector_h2_synthesis(plant(), mjls.Detector.perfect(2))


def test_bad_arguments():
    sys = plant()
    with pytest.raises(ValueError, match="detector must have 2 modes"):
        mjls.detector_hinf_synthesis(sys, mjls.Detector.perfect(3))
    with pytest.raises(ValueError, match="detector must be a Detector"):
        mjls.detector_h2_synthesis(sys, np.eye(2))
    with pytest.raises(ValueError, match="both be continuous-time"):
        mjls.detector_h2_synthesis(sys, mjls.Detector.perfect(2, dt=0.2))
    with pytest.raises(ValueError, match="margin"):
        mjls.detector_hinf_synthesis(sys, mjls.Detector.perfect(2), margin=-1.0)
    with pytest.raises(ValueError, match="input"):
        mjls.detector_hinf_synthesis(sys, mjls.Detector.perfect(2), input="nonsense")


def test_repr():
    res = mjls.detector_h2_synthesis(plant(), mjls.Detector.perfect(2))
    assert "H2 detector-based static output-feedback synthesis: verified" in repr(res)
    assert "K[1] ('flag=1') =" in repr(res) and res.outputs == ("flag=0", "flag=1")
    assert "static output-feedback synthesis" in repr(mjls.h2_synthesis(plant(),
                                                                    feedback="output"))
    assert "<table>" in res._repr_html_()
