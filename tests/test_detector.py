"""Detectors: the joint (mode, output) chain, its loop, and synthesis with shared gains.

The joint chain is checked against its definition (the mode marginal is the mode chain,
the confusion detector's law of the output given the mode), the joint loop against a Monte
Carlo of the original system driven by a simulated detector, and the synthesis against
the mode-dependent synthesis (perfect detector) and the exact test on the joint chain.
"""

import numpy as np
import pytest
from _systems import rate_matrix
from conftest import requires
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls

Q_LOW = np.array([[-4.0, 4.0], [0.5, -0.5]])
K_REF = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]
SEEDS = st.integers(0, 2**32 - 1)


def acc(Q=Q_LOW):
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], Q,
        noise=[np.diag([1, 1]), np.diag([0.05, 0.5])], mode_names=["misdetected", "detected"])


def detectors(N=2):
    return [mjls.Detector.perfect(N), mjls.Detector.mode_independent(N),
            mjls.Detector.symmetric(N, 0.2), mjls.Detector.symmetric(N, 0.3, 1.5),
            mjls.Detector.lagging(N, 0.4),
            mjls.Detector.confusion(np.full((N, 3), 1 / 3), 2.0)]


# -- the joint chain ---------------------------------------------------------------------------
class TestJointChain:
    @pytest.mark.parametrize("det", detectors(), ids=repr)
    def test_mode_marginal_is_the_mode_chain(self, det):
        Q = Q_LOW
        chain = det.joint(Q)
        G = chain.generator
        np.testing.assert_allclose(G.sum(axis=1), 0, atol=1e-12)
        for a, i in enumerate(chain.modes):
            for j in range(2):
                if j != i:
                    assert G[a, chain.modes == j].sum() == pytest.approx(Q[i, j])

    @pytest.mark.parametrize("dt", [0.0, 0.1])
    def test_constructors_equal_the_detector_of_their_dense_jump(self, dt):
        # the constructors keep jump by target mode; the dense jump they report, given back
        # to Detector, must make the same detector and exactly the same joint chain
        P = np.array([[0.6, 0.3, 0.1], [0.2, 0.5, 0.3], [0.4, 0.4, 0.2]])
        Q = P - np.eye(3)
        for det in [mjls.Detector.perfect(3, dt=dt), mjls.Detector.symmetric(3, 0.2, dt=dt),
                    mjls.Detector.lagging(3, 0.4, dt=dt),
                    mjls.Detector.confusion(np.full((3, 2), 0.5), dt=dt)]:
            dense = mjls.Detector(det.jump, det.initial, None if dt else det.rates, dt=dt)
            assert det.jump.shape == (3, 3, det.noutputs, det.noutputs)
            assert not det.jump.flags.writeable
            for a, b in zip(det.joint(P if dt else Q), dense.joint(P if dt else Q),
                            strict=True):
                np.testing.assert_array_equal(a, b)

    def test_a_perfect_detector_of_many_modes_needs_no_n4_memory(self):
        import tracemalloc

        N = 100                                  # a dense jump array: N^4 * 8 B = 800 MB
        Q = np.full((N, N), 1.0 / N)
        np.fill_diagonal(Q, 1.0 / N - 1.0)
        tracemalloc.start()
        chain = mjls.Detector.perfect(N).joint(Q)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 100 * 2**20
        np.testing.assert_array_equal(chain.generator, Q)
        assert chain.modes.tolist() == chain.outputs.tolist() == list(range(N))

    def test_joint_state_order_is_mode_major(self):
        chain = mjls.Detector.symmetric(3, 0.3).joint(-3 * np.eye(3) + 1)
        assert chain.modes.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
        assert chain.outputs.tolist() == [0, 1, 2] * 3

    def test_perfect_detector_keeps_only_the_diagonal_pairs(self):
        chain = mjls.Detector.perfect(3).joint(-3 * np.eye(3) + 1)
        assert chain.modes.tolist() == chain.outputs.tolist() == [0, 1, 2]
        np.testing.assert_array_equal(chain.generator, -3 * np.eye(3) + 1)

    @pytest.mark.parametrize("refresh", [0.0, 3.0])
    def test_confusion_detector_output_law_given_mode(self, refresh):
        # P(l | i) = Psi[i, l] in the stationary joint distribution, whatever the refresh rate
        Psi = np.array([[0.7, 0.2, 0.1], [0.25, 0.5, 0.25]])
        det = mjls.Detector.confusion(Psi, refresh)
        chain = det.joint(Q_LOW)
        pi = mjls.MarkovJumpSystem(0.0, 0.0, 0.0, chain.generator).stationary_distribution()
        pi_mode = mjls.MarkovJumpSystem(0.0, 0.0, 0.0, Q_LOW).stationary_distribution()
        np.testing.assert_allclose(pi, pi_mode[chain.modes] * Psi[chain.modes, chain.outputs],
                                   atol=1e-12)

    def test_lagging_detector_mean_delay(self):
        # one jump 1 -> 0 and no jump back: the output leaves 1 after mean_delay on average
        det = mjls.Detector.lagging(2, 0.4)
        chain = det.joint([[0.0, 0.0], [5.0, -5.0]])
        a = np.flatnonzero((chain.modes == 0) & (chain.outputs == 1))[0]
        assert -chain.generator[a, a] == pytest.approx(1 / 0.4)

    def test_discrete_confusion_is_the_costa_fragoso_todorov_chain(self):
        P = np.array([[0.9, 0.1], [0.3, 0.7]])
        Psi = np.array([[0.8, 0.2], [0.1, 0.9]])
        chain = mjls.Detector.confusion(Psi, dt=1).joint(P)
        expected = np.kron(P, np.ones((1, 2))) * np.tile(Psi.ravel(), (2, 1))
        np.testing.assert_allclose(chain.generator, np.repeat(expected, 2, axis=0))

    def test_discrete_lag_is_geometric(self):
        det = mjls.Detector.lagging(2, 3.0, dt=1.0)
        # catch-up probability per step 1/(1 + 3)
        assert det.jump[1, 0, 1, 0] == pytest.approx(0.25)
        assert det.jump[1, 0, 1, 1] == pytest.approx(0.75)

    @pytest.mark.parametrize("kwargs, match", [
        (dict(jump=np.ones((2, 2, 2, 2)), initial=np.eye(2)), "sum to 1"),
        (dict(jump=np.ones((2, 2, 2)), initial=np.eye(2)), "shape"),
        (dict(jump=np.broadcast_to(np.eye(2), (2, 2, 2, 2)), initial=np.eye(2),
              rates=np.ones((2, 2, 2))), "generator"),
        (dict(jump=np.broadcast_to(np.eye(2), (2, 2, 2, 2)), initial=np.eye(2),
              rates=np.zeros((2, 2, 2)), dt=0.1), "rates must be None"),
        (dict(jump=np.broadcast_to(np.eye(2), (2, 2, 2, 2)), initial=[[1.0, 0.0]]),
         "initial"),
    ])
    def test_bad_detectors_are_refused(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            mjls.Detector(**kwargs)

    @pytest.mark.parametrize("call, match", [
        (lambda: mjls.Detector.symmetric(2, 1.5), "error"),
        (lambda: mjls.Detector.lagging(2, 0.0), "mean_delay"),
        (lambda: mjls.Detector.perfect(0), "nmodes"),
        (lambda: mjls.Detector.perfect(2).joint(np.zeros((3, 3))), "generator"),
        (lambda: mjls.detector_feedback(acc(), mjls.Detector.perfect(3), K_REF), "modes"),
        (lambda: mjls.detector_feedback(acc(), mjls.Detector.perfect(2, dt=0.1), K_REF),
         "discrete"),
        (lambda: mjls.detector_feedback(acc(), mjls.Detector.perfect(2), [K_REF[0]] * 3),
         "gains"),
    ])
    def test_bad_arguments_are_refused(self, call, match):
        with pytest.raises(ValueError, match=match):
            call()


# -- the loop on the joint chain ---------------------------------------------------------------
class TestDetectorFeedback:
    def test_perfect_detector_loop_is_the_mode_dependent_loop(self):
        sys = acc()
        cl = mjls.detector_feedback(sys, mjls.Detector.perfect(2), K_REF)
        ref = sys.feedback(K_REF)
        for name in ("A", "process_noise", "C"):
            np.testing.assert_array_equal(getattr(cl.stacked, name), getattr(ref.stacked, name))
        assert mjls.ms_stability(cl).abscissa == pytest.approx(mjls.ms_stability(ref).abscissa)

    def test_h2_norm_applies_unchanged(self):
        sys = acc()
        perfect = mjls.detector_feedback(sys, mjls.Detector.perfect(2), K_REF)
        assert mjls.h2_norm(perfect) == pytest.approx(mjls.h2_norm(sys.feedback(K_REF)),
                                                      rel=1e-12)
        noisy_flag = mjls.detector_feedback(sys, mjls.Detector.symmetric(2, 0.2, 2.0), K_REF)
        assert mjls.h2_norm(noisy_flag) > mjls.h2_norm(perfect)

    def test_simulated_detector_refuses_a_mismatched_system(self):
        ctrl = mjls.DetectorGain(mjls.Detector.perfect(3), [K_REF[0]] * 3, 0.05)
        with pytest.raises(ValueError, match="modes"):
            mjls.simulate(acc(), [0.0, 0.05], [0.0, 0.0], 1, controller=ctrl, rng=0)

    def test_numpy_integer_sample_period_is_discrete(self):
        assert not mjls.Detector.perfect(2, dt=np.int64(1)).isctime()

    def test_mode_names_and_gains_per_joint_state(self):
        cl = mjls.detector_feedback(acc(), mjls.Detector.symmetric(2, 0.1), K_REF)
        assert cl.mode_names == ("misdetected|flag=0", "misdetected|flag=1",
                                 "detected|flag=0", "detected|flag=1")
        np.testing.assert_array_equal(cl.gains[1], K_REF[1])
        np.testing.assert_array_equal(cl.A[1], np.array([[0, 1], [0, -1.76]]))

    def test_uninformative_flag_equals_random_gain(self):
        # at error 0.5 with refresh the output is independent of the mode: the joint loop's
        # stationary moment does not depend on which mode the flag "names"
        sys = acc()
        swapped = mjls.detector_feedback(sys, mjls.Detector.symmetric(2, 0.5, 1.0),
                                         K_REF[::-1])
        same = mjls.detector_feedback(sys, mjls.Detector.symmetric(2, 0.5, 1.0), K_REF)
        assert np.trace(mjls.steady_state_moment(same)) == pytest.approx(
            np.trace(mjls.steady_state_moment(swapped)), rel=1e-9)

    def test_discrete_time_moments_match_a_simulated_detector(self):
        # discrete time: the controller's detector is exactly the joint chain
        P = np.array([[0.8, 0.2], [0.3, 0.7]])
        sys = mjls.MarkovJumpSystem([[1.0, 0.2], [0.0, 0.9]], [[0.0], [1.0]],
                                    [np.diag([0, 1]), np.eye(2)], P, dt=0.1,
                                    noise=[0.3 * np.eye(2), 0.1 * np.eye(2)],
                                    process_noise=0.1 * np.eye(2))
        det = mjls.Detector.symmetric(2, 0.25, dt=0.1)
        K = [np.array([[0.0, -0.5]]), np.array([[-0.6, -0.8]])]
        cl = mjls.detector_feedback(sys, det, K)
        t = 0.1 * np.arange(31)
        p0 = det.joint_distribution(P, 1)
        exact = mjls.moment_response(cl, t, [1.0, 0.5], p0)
        n = 4000
        sim = mjls.simulate(sys, t, [1.0, 0.5], 1, n_paths=n, rng=11,
                            controller=mjls.DetectorGain(det, K, 0.1))
        _assert_moments_agree(sim, exact, n)

    @pytest.mark.slow
    def test_continuous_time_moments_match_a_simulated_detector(self):
        # continuous time: the sampled controller approximates the joint chain to O(h);
        # h = 0.005 makes that bias small against the Monte Carlo error of 4000 paths
        sys = acc()
        det = mjls.Detector.symmetric(2, 0.2, 2.0)
        cl = mjls.detector_feedback(sys, det, K_REF)
        h = 0.005
        t = h * np.arange(401)
        exact = mjls.moment_response(cl, t, [-5.0, -4.0], det.joint_distribution(Q_LOW, 1))
        n = 4000
        sim = mjls.simulate(sys, t, [-5.0, -4.0], 1, n_paths=n, rng=5,
                            controller=mjls.DetectorGain(det, K_REF, h), return_paths=True)
        _assert_moments_agree(sim, exact, n, every=40)


def _assert_moments_agree(sim, exact, n, every=5, z=4.5):
    """Mean and E|x|^2 within z standard errors (from the sample) at every `every`-th time."""
    X = sim.states
    for k in range(0, X.shape[2], every):
        x = X[:, :, k]
        se = x.std(axis=0, ddof=1) / np.sqrt(n)
        assert np.all(np.abs(x.mean(axis=0) - exact.mean[:, k]) <= z * se + 1e-12), k
        sq = (x**2).sum(axis=1)
        se2 = sq.std(ddof=1) / np.sqrt(n)
        assert abs(sq.mean() - np.trace(exact.cov[:, :, k]) - exact.mean[:, k] @ exact.mean[:, k]
                   ) <= z * se2 + 1e-12, k


# -- synthesis -----------------------------------------------------------------------------------
@requires("cvxpy")
class TestSynthesis:
    def test_perfect_detector_pgc_is_the_mode_dependent_pgc(self):
        sys = acc()
        ref = mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0)
        res = mjls.detector_pgc_synthesis(sys, mjls.Detector.perfect(2), 0.8, 0.1, 1.0)
        for K, Kref in zip(res.gains, ref.gains, strict=True):
            np.testing.assert_allclose(K, Kref, atol=1e-6)
        assert res.gamma4 == pytest.approx(ref.gamma4, rel=1e-6)
        assert res.exact == pytest.approx(ref.exact, rel=1e-6)
        assert res.proven_bound >= res.exact

    def test_perfect_detector_ssc_is_the_mode_dependent_ssc(self):
        sys = three_mode_system(3)
        ref = mjls.ssc_synthesis(sys)
        res = mjls.detector_ssc_synthesis(sys, mjls.Detector.perfect(3))
        for K, Kref in zip(res.gains, ref.gains, strict=True):
            np.testing.assert_allclose(K, Kref, atol=1e-6)

    def test_mode_independent_gain_is_one_gain_for_every_mode(self):
        A = [np.array([[0.0, 1.0], [a, b]]) for a, b in [(1.0, 0.0), (0.5, -0.5), (2.0, 0.3)]]
        sys = mjls.MarkovJumpSystem(A, [[0.0], [1.0]], np.eye(2), -3 * np.eye(3) + 1,
                                    noise=0.1 * np.eye(2))
        res = mjls.detector_pgc_synthesis(sys, mjls.Detector.mode_independent(3), 0.2, 0.05,
                                          1.0)
        assert len(res.gains) == 1
        cl = res.closed_loop
        assert cl.nmodes == 3
        for K in cl.gains:
            np.testing.assert_array_equal(K, res.gains[0])
        assert mjls.ms_stability(sys.feedback(res.gains[0])).abscissa == pytest.approx(
            res.abscissa)

    def test_shared_structure_makes_the_acc_flag_design_infeasible(self):
        # C_1 = I and C_0 = diag(0, 1) in one cluster force Y_l, hence S_(1,l), diagonal:
        # a diagonal Lyapunov matrix cannot certify the double integrator (sufficient only);
        # the solver may prove it or fail on it, and neither gives gains
        with pytest.raises((mjls.InfeasibleError, mjls.SolverError)):
            mjls.detector_ssc_synthesis(acc(), mjls.Detector.symmetric(2, 0.1, 2.0))

    def test_infeasible_problem_raises(self):
        unstable_unactuated = mjls.MarkovJumpSystem(1.0, 0.0, 1.0, [[-1, 1], [1, -1]],
                                                    noise=0.1)
        with pytest.raises(mjls.InfeasibleError):
            mjls.detector_ssc_synthesis(unstable_unactuated, mjls.Detector.symmetric(2, 0.2))
        with pytest.raises(mjls.InfeasibleError):
            mjls.detector_pgc_synthesis(unstable_unactuated,
                                        mjls.Detector.mode_independent(2), 0.5, 0.1, 1.0)

    def test_dilated_form_verifies_and_reports(self):
        res = mjls.detector_pgc_synthesis(acc(), mjls.Detector.perfect(2), 0.8, 0.1, 1.0,
                                          dilation=0.5)
        assert res.abscissa < 0 and res.proven_bound >= res.exact
        assert "Detector-based PGC" in repr(res) and "<table>" in res._repr_html_()

    def test_discrete_time_is_refused(self):
        dsys = mjls.MarkovJumpSystem(0.5, 1.0, 1.0, [[0.9, 0.1], [0.1, 0.9]], dt=1)
        with pytest.raises(ValueError, match="continuous"):
            mjls.detector_ssc_synthesis(dsys, mjls.Detector.perfect(2, dt=1))

    @pytest.mark.slow
    @settings(max_examples=12)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 3),
           error=st.floats(0.0, 0.5), refresh=st.floats(0.0, 3.0),
           kind=st.sampled_from(["symmetric", "lagging", "none"]))
    def test_returned_gains_pass_the_exact_test_on_the_joint_chain(self, seed, N, n, error,
                                                                   refresh, kind):
        sys = random_system(seed, N, n)
        det = {"symmetric": lambda: mjls.Detector.symmetric(N, error * (N > 1), refresh),
               "lagging": lambda: mjls.Detector.lagging(N, 0.1 + error),
               "none": lambda: mjls.Detector.mode_independent(N)}[kind]()
        for design in (lambda: mjls.detector_ssc_synthesis(sys, det),
                       lambda: mjls.detector_pgc_synthesis(sys, det, 0.1, 0.01, 1.0)):
            try:
                res = design()
            except (mjls.InfeasibleError, mjls.SolverError):
                continue
            cl = mjls.detector_feedback(sys, det, res.gains)
            verdict = mjls.ms_stability(cl)
            assert verdict.stable and verdict.abscissa == pytest.approx(res.abscissa)
            assert res.proven_bound >= res.exact * (1 - 1e-9)


def three_mode_system(seed):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(0.2, 2.0, (3, 3))
    np.fill_diagonal(Q, 0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    A = [rng.normal(size=(2, 2)) + 0.3 * np.eye(2) for _ in range(3)]
    return mjls.MarkovJumpSystem(A, [[0.0], [1.0]], np.eye(2), Q, noise=0.1 * np.eye(2))


def random_system(seed, N, n):
    rng = np.random.default_rng(seed)
    Q = rate_matrix(rng, N, 0.1, 2.0)
    A = [rng.normal(size=(n, n)) for _ in range(N)]
    B = [rng.normal(size=(n, 1)) for _ in range(N)]
    return mjls.MarkovJumpSystem(A, B, np.eye(n), Q, noise=0.1 * np.eye(n))
