"""H2 state feedback by the coupled Riccati solver, and the sampled-loop check of designs."""

import time

import numpy as np
import pytest
from _systems import rate_matrix, transition_matrix

import mjls


def random_plant(seed, n, N, m, dt):
    """A seeded random plant with full process noise (so the H2 optimal gains are unique)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, n, n)) / np.sqrt(n)
    if dt:
        A *= 0.9
        chain = transition_matrix(rng, N)
    else:
        A -= 0.5 * np.eye(n)
        chain = rate_matrix(rng, N)
    B = rng.normal(size=(N, n, m))
    return mjls.MarkovJumpSystem(A, B, np.eye(n), chain, process_noise=np.eye(n),
                                 dt=1.0 if dt else 0.0)


def riccati_value(sys, P):
    """sum_i pi_i tr(G_i^T Pi_i G_i): the optimal H2 cost from the Riccati solution."""
    P, G, pi = np.stack(P), sys.stacked.process_noise, sys.stationary_distribution()
    Pi = np.einsum("ij,jab->iab", sys.generator, P) if sys.isdtime() else P
    return float(pi @ np.einsum("iak,iab,ibk->i", G, Pi, G))


# -- H2 state feedback: Riccati and LMI agree ------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("dt", [False, True])
@pytest.mark.parametrize("seed", [0, 2, 3])
def test_riccati_and_lmi_agree(seed, dt):
    sys = random_plant(seed, n=3, N=2, m=2, dt=dt)
    weights = {"output": np.diag([1.0, 2.0, 0.5]), "control_weight": np.diag([1.0, 3.0])}
    ric = mjls.h2_synthesis(sys, **weights)
    lmi = mjls.h2_synthesis(sys, method="lmi", **weights)
    assert (ric.method, lmi.method) == ("riccati", "lmi-congruence")
    assert ric.solver is None and lmi.solver is not None
    assert ric.norm == pytest.approx(lmi.norm, rel=1e-6)
    assert ric.norm <= lmi.norm * (1 + 1e-9)            # the Riccati gains are optimal
    np.testing.assert_allclose(np.stack(ric.gains), np.stack(lmi.gains), atol=1e-4)
    # the weights map to lqr's Q = C_z^T C_z, R = D_u^T D_u
    lq = mjls.lqr(sys, weights["output"] ** 2, weights["control_weight"] ** 2)
    np.testing.assert_allclose(np.stack(ric.gains), np.stack(lq.gains), rtol=1e-10,
                               atol=1e-12)
    assert ric.norm ** 2 == pytest.approx(riccati_value(sys, lq.P), rel=1e-9)
    assert ric.level == ric.norm and ric.optimal and ric.verified


@pytest.mark.parametrize("dt", [False, True])
def test_riccati_result_fields(dt):
    sys = random_plant(5, n=2, N=2, m=1, dt=dt)
    res = mjls.h2_synthesis(sys)
    assert isinstance(res, mjls.NormSynthesis) and isinstance(res.gains, tuple)
    assert res.criterion == "H2" and res.feedback == "state" and res.abscissa < 0
    assert res.norm == pytest.approx(mjls.h2_norm(res.closed_loop), rel=1e-12)
    assert np.allclose(np.stack(res.P), np.stack(mjls.lqr(sys, np.eye(2), 1.0).P))
    assert "coupled Riccati" in repr(res)


def test_riccati_at_size_where_the_lmi_failed():
    """n = 16, N = 4: the coupled Riccati path returns a verified optimum in seconds."""
    sys = random_plant(21, n=16, N=4, m=3, dt=False)
    start = time.perf_counter()
    res = mjls.h2_synthesis(sys)
    elapsed = time.perf_counter() - start
    assert res.method == "riccati" and res.abscissa < 0
    assert elapsed < 20.0, elapsed
    lq = mjls.lqr(sys, np.eye(16), np.eye(3))
    assert res.norm ** 2 == pytest.approx(riccati_value(sys, lq.P), rel=1e-9)


def test_method_arguments():
    sys = random_plant(3, n=2, N=2, m=1, dt=False)
    with pytest.raises(ValueError, match="method='riccati' needs feedback='state'"):
        mjls.h2_synthesis(sys, feedback="output", method="riccati")
    with pytest.raises(ValueError, match="method"):
        mjls.h2_synthesis(sys, method="newton")
    with pytest.raises(ValueError, match="solver"):
        mjls.h2_synthesis(sys, method="riccati", solver="SCS")
    with pytest.raises(ValueError, match="control_weight"):
        mjls.h2_synthesis(sys, control_weight=np.zeros((1, 1)))


def test_deprecated_exact_alias():
    res = mjls.h2_synthesis(random_plant(4, n=2, N=2, m=1, dt=False))
    with pytest.warns(DeprecationWarning, match="optimal"):
        assert res.exact is res.optimal is True


# -- sample_period: the loop that runs at the sample rate -----------------------------------
#: Both modes open-loop unstable: at a long hold every fixed gain (other than an exact
#: dead-beat value) is unstable, at a short hold the loop is the continuous one.
SAMPLED = mjls.MarkovJumpSystem([[[1.0]], [[0.5]]], 1.0, 1.0, [[-1, 1], [1, -1]],
                                noise=0.1, process_noise=1.0, disturbance=1.0)
PERFECT = mjls.Detector.perfect(2)
LONG, SHORT = 10.0, 1e-5

DESIGNS = {
    "ssc": lambda **kw: mjls.ssc_synthesis(SAMPLED, **kw),
    "pgc": lambda **kw: mjls.pgc_synthesis(SAMPLED, 0.5, 0.1, 10.0, **kw),
    "h2_riccati": lambda **kw: mjls.h2_synthesis(SAMPLED, **kw),
    "h2_output": lambda **kw: mjls.h2_synthesis(SAMPLED, feedback="output", **kw),
    "hinf": lambda **kw: mjls.hinf_synthesis(SAMPLED, **kw),
    "detector_ssc": lambda **kw: mjls.detector_ssc_synthesis(SAMPLED, PERFECT, **kw),
    "detector_pgc": lambda **kw: mjls.detector_pgc_synthesis(SAMPLED, PERFECT, 0.5, 0.1,
                                                             10.0, **kw),
    "detector_h2": lambda **kw: mjls.detector_h2_synthesis(SAMPLED, PERFECT, **kw),
    "detector_hinf": lambda **kw: mjls.detector_hinf_synthesis(SAMPLED, PERFECT, **kw),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGNS)
def test_sample_period_refuses_a_design_unstable_at_that_period(name):
    design = DESIGNS[name]
    plain = design()
    fine = design(sample_period=SHORT)
    np.testing.assert_allclose(np.stack(fine.gains), np.stack(plain.gains), atol=1e-6)
    detector = PERFECT if name.startswith("detector") else None
    # the check's verdict is the exact test of the sampled loop, computed here anew
    with pytest.raises(mjls.InfeasibleError, match="sample_period"):
        mjls.check_sampled(SAMPLED, plain.gains, LONG, feedback=plain.feedback,
                           detector=detector)
    with pytest.raises(mjls.InfeasibleError, match=r"sample_period 10 .*not mean-square"):
        design(sample_period=LONG)


def test_sample_period_stable_verdict_matches_discretize():
    """The short-period pass is the exact test of discretize(...).feedback(K)."""
    res = mjls.h2_synthesis(SAMPLED)
    plant = mjls.MarkovJumpSystem(SAMPLED.stacked.A, SAMPLED.stacked.B, 1.0,
                                  SAMPLED.generator)
    for h, stable in ((SHORT, True), (LONG, False)):
        loop = mjls.discretize(plant, h).feedback(res.gains)
        assert bool(mjls.ms_stability(loop).stable) is stable


@pytest.mark.parametrize("kwargs, error, match", [
    ({"sample_period": -0.1}, ValueError, "sample_period"),
    ({"sample_period": 0.0}, ValueError, "sample_period"),
])
def test_bad_sample_period(kwargs, error, match):
    with pytest.raises(error, match=match):
        mjls.h2_synthesis(SAMPLED, **kwargs)
    with pytest.raises(error, match=match):
        mjls.ssc_synthesis(SAMPLED, **kwargs)


def test_sample_period_needs_continuous_time():
    dt = mjls.MarkovJumpSystem(0.5, 1.0, 1.0, [[0.9, 0.1], [0.2, 0.8]], dt=True,
                               process_noise=1.0)
    with pytest.raises(ValueError, match="continuous"):
        mjls.h2_synthesis(dt, sample_period=0.1)


def test_lqr_checks_the_sampled_loop():
    # a fast mode: the LQ gain that stabilises it in continuous time fails when held 1 s
    sys = mjls.MarkovJumpSystem([[[2.0]], [[1.0]]], 1.0, 1.0, [[-1, 1], [1, -1]])
    res = mjls.lqr(sys, 100.0, 0.01, sample_period=1e-4)
    assert mjls.check_sampled(sys, res.gains, 1e-4, feedback="state").stable
    with pytest.raises(mjls.InfeasibleError, match="not mean-square stable"):
        mjls.lqr(sys, 100.0, 0.01, sample_period=1.0)
    with pytest.raises(ValueError, match="sample_period"):
        mjls.lqr(sys, 1.0, 1.0, sample_period=-1.0)
