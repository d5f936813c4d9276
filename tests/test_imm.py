"""IMM estimation (filterpy Kalman filters, mixing in log space) when the mode is not observed.

The data are generated here with plain numpy from the sampled model, independently of the
filters and of the simulator.
"""

import numpy as np
import pytest
from conftest import requires

import mjls

pytestmark = requires("filterpy")

H = 0.05
K_STATE = np.array([[-2.61, -1.76]])


def acc_model(Q=((-4.0, 4.0), (0.5, -0.5))):
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], np.array(Q),
        noise=[np.eye(2), np.diag([0.05, 0.5])], process_noise=[[0], [-1]])


def sample_data(dsys, steps, rng, x0=(-5.0, -4.0), mode0=1):
    """Modes, states and measurements of the sampled model under u = K x (true state)."""
    A, B, C = dsys.stacked.A, dsys.stacked.B, dsys.stacked.C
    G, D = dsys.stacked.process_noise, dsys.stacked.noise
    P = dsys.generator
    x, r = np.array(x0, dtype=float), mode0
    modes, states, ys, us = [], [], [], []
    for _ in range(steps):
        y = C[r] @ x + D[r] @ rng.standard_normal(D.shape[2])
        u = K_STATE @ x
        modes.append(r)
        states.append(x)
        ys.append(y)
        us.append(u)
        x = A[r] @ x + B[r] @ u + G[r] @ rng.standard_normal(G.shape[2])
        r = rng.choice(len(P), p=P[r])
    return np.array(modes), np.array(states), np.array(ys), np.array(us)


class TestTransitionConvention:
    def test_predicted_mode_probabilities_are_mu_times_P(self):
        # identical modes: the measurements say nothing about the mode, so after k updates
        # mu = mu0 P^k with P row-stochastic (filterpy's code); the mT reading of
        # its docstring would give P[:, 0] / sum instead of the row P[0, :]
        P = np.array([[0.9, 0.1], [0.6, 0.4]])
        sys = mjls.MarkovJumpSystem(0.5, 1.0, 1.0, P, dt=1, noise=1.0, process_noise=1.0)
        imm = mjls.IMMFilter(sys, initial_probabilities=0)
        mu = np.array([1.0, 0.0])
        for k in range(4):
            imm.update([0.3 * k])
            mu = mu @ P
            np.testing.assert_allclose(imm.mode_probabilities, mu, atol=1e-12)
            imm.predict()
        assert not np.allclose(P[:, 0] / P[:, 0].sum(), P[0])


class TestModeTracking:
    @pytest.mark.slow
    def test_mode_probabilities_follow_the_true_mode(self):
        # misdetected: the distance channel is pure noise of s.d. 1/sqrt(h) = 4.5 m;
        # detected: s.d. 0.05/sqrt(h) = 0.22 m.  Seeded: argmax mu matches the true mode in
        # at least 95 % of 2000 samples (measured: 98.6 %; 13 % of them misdetected).
        dsys = mjls.discretize(acc_model(), H)
        modes, _, ys, us = sample_data(dsys, 2000, np.random.default_rng(3))
        imm = mjls.IMMFilter(dsys, initial_state=[-5, -4], initial_cov=0.1 * np.eye(2))
        hits = []
        for y, u, r in zip(ys, us, modes, strict=True):
            imm.update(y)
            hits.append(np.argmax(imm.mode_probabilities) == r)
            imm.predict(u)
        assert np.mean(hits) >= 0.95
        assert 0.05 < np.mean(modes == 0) < 0.2  # both modes were visited

    @pytest.mark.slow
    def test_perfect_flag_reduces_the_imm_to_the_mode_aware_filter(self):
        dsys = mjls.discretize(acc_model(), H)
        modes, _, ys, us = sample_data(dsys, 300, np.random.default_rng(4))
        imm = mjls.IMMFilter(dsys, [-5, -4], np.eye(2), flag_likelihood=np.eye(2))
        kf = mjls.ModeKalmanFilter(dsys, [-5, -4], np.eye(2))
        for y, u, r in zip(ys, us, modes, strict=True):
            imm.update(y, flag=int(r))
            kf.update(y, int(r))
            np.testing.assert_allclose(imm.x, kf.x, atol=1e-8)
            np.testing.assert_array_equal(imm.mode_probabilities, np.eye(2)[r])
            imm.predict(u)
            kf.predict(int(r), u)

    @pytest.mark.slow
    def test_without_the_flag_no_better_than_the_mode_aware_filter(self):
        # the mode-aware filter is the exact conditional mean given the modes; the IMM,
        # which must infer them, cannot beat it: paired difference of the per-path mean
        # squared errors, one-sided 3 standard errors
        dsys = mjls.discretize(acc_model(((-4.0, 4.0), (3.0, -3.0))), H)
        rng = np.random.default_rng(9)
        diffs = []
        for _ in range(40):
            modes, xs, ys, us = sample_data(dsys, 100, rng)
            imm = mjls.IMMFilter(dsys, [-5, -4], 0.1 * np.eye(2))
            kf = mjls.ModeKalmanFilter(dsys, [-5, -4], 0.1 * np.eye(2))
            err_imm = err_kf = 0.0
            for x, y, u, r in zip(xs, ys, us, modes, strict=True):
                imm.update(y)
                kf.update(y, int(r))
                err_imm += np.sum((imm.x - x) ** 2)
                err_kf += np.sum((kf.x - x) ** 2)
                imm.predict(u)
                kf.predict(int(r), u)
            diffs.append((err_imm - err_kf) / len(xs))
        diffs = np.array(diffs)
        assert diffs.mean() >= -3 * diffs.std(ddof=1) / np.sqrt(len(diffs))


class TestInterface:
    @pytest.mark.parametrize("call, match", [
        (lambda: mjls.IMMFilter(acc_model()), "discrete"),
        (lambda: mjls.IMMFilter(mjls.MarkovJumpSystem(0.5, 1, 1, [[1.0]], dt=1, noise=1)),
         "two modes"),
        (lambda: mjls.IMMFilter(mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.5], [0.5, 0.5]],
                                                      dt=1)), "positive definite"),
        (lambda: mjls.IMMFilter(mjls.discretize(acc_model(), H)).update([1.0, 2.0], flag=0),
         "flag_likelihood"),
        (lambda: mjls.IMMFilter(mjls.discretize(acc_model(), H),
                                flag_likelihood=[[1.0, 0.5], [0.0, 1.0]]), "summing"),
    ])
    def test_bad_arguments_are_refused(self, call, match):
        with pytest.raises(ValueError, match=match):
            call()

    @pytest.mark.slow
    def test_imm_controller_in_the_monte_carlo_loop(self):
        # the IMM controller keeps the ACC loop near the desired gap: the mean distance
        # error after 6 s is within 4 standard errors of zero
        model = acc_model()
        plant = mjls.MarkovJumpSystem(model.A, model.B, model.C, model.generator,
                                      noise=model.noise)
        ctrl = mjls.IMMStateFeedback(model, K_STATE, H, initial_state=[-5, -4])
        t = H * np.arange(121)
        sim = mjls.simulate(plant, t, [-5, -4], 1, n_paths=20, rng=2, controller=ctrl)
        x1 = sim.states[:, 0, -1]
        assert abs(x1.mean()) <= 4 * x1.std(ddof=1) / np.sqrt(20)
        assert np.all(np.abs(sim.states[:, 0, :20].mean(axis=0)) > 0)


def issue_model(P=((0.85, 0.15), (0.3, 0.7)), noise=((0.3,), (0.1,))):
    """Two DT modes that differ in dynamics, output and measurement noise."""
    return mjls.MarkovJumpSystem(
        [[[1, 0.1], [0, 0.95]], [[0.9, 0], [0.2, 1]]], [[0], [0.1]],
        [[[1, 0]], [[1, 1]]], np.array(P), dt=0.1,
        noise=[[[noise[0][0]]], [[noise[1][0]]]], process_noise=[[0.05], [0.1]])


def first_update_log_likelihoods(sys, x0, P0, y):
    """log N(y; C_i x0, C_i P0 C_i^T + D_i D_i^T) per mode, from scipy directly."""
    from scipy.stats import multivariate_normal
    C, D = sys.stacked.C, sys.stacked.noise
    return np.array([multivariate_normal.logpdf(y, C[i] @ x0, C[i] @ P0 @ C[i].T + D[i] @ D[i].T)
                     for i in range(sys.nmodes)])


class TestLogSpaceModeProbabilities:
    X0, P0 = np.array([0.5, -0.2]), 1e-12 * np.eye(2)

    @pytest.mark.parametrize("noise, y, winner", [
        (((0.3,), (0.1,)), 12.5, 0),   # the reported case: mode 0 ~6600 nats ahead
        (((0.3,), (0.1,)), -30.0, 0),
        (((0.1,), (0.3,)), 12.5, 1),   # noise swapped: mode 1 explains it better
        (((0.1,), (0.3,)), -30.0, 1),
    ])
    def test_underflowing_likelihoods_still_pick_the_likelier_mode(self, noise, y, winner):
        sys = issue_model(noise=noise)
        prior = np.array([0.4, 0.6]) @ sys.generator
        ell = first_update_log_likelihoods(sys, self.X0, self.P0, [y])
        assert np.all(ell < np.log(np.finfo(float).tiny))  # exp underflows for both
        imm = mjls.IMMFilter(sys, initial_state=self.X0, initial_cov=self.P0,
                             initial_probabilities=[0.4, 0.6])
        with pytest.warns(mjls.MeasurementOutlierWarning, match="every possible mode"):
            imm.update([y])
        np.testing.assert_allclose(imm.log_likelihoods, ell, rtol=1e-10)
        log_post = np.log(prior) + ell
        expected = np.exp(log_post - log_post.max())
        np.testing.assert_allclose(imm.mode_probabilities, expected / expected.sum(),
                                   rtol=1e-12, atol=1e-300)
        assert imm.mode_probabilities[winner] == pytest.approx(1.0, abs=1e-12)
        assert not np.allclose(imm.mode_probabilities, prior, atol=0.1)

    def test_agrees_with_filterpy_where_nothing_underflows(self):
        # filterpy's IMMEstimator over the same filters: identical for ordinary samples
        from filterpy.kalman import IMMEstimator
        sys = issue_model()
        rng = np.random.default_rng(11)
        imm = mjls.IMMFilter(sys, initial_state=self.X0, initial_cov=np.eye(2),
                             initial_probabilities=[0.4, 0.6])
        reference = mjls.IMMFilter(sys, initial_state=self.X0, initial_cov=np.eye(2),
                                   initial_probabilities=[0.4, 0.6])
        ref = IMMEstimator(reference.filters, np.array([0.4, 0.6]), np.array(sys.generator))
        for _ in range(30):
            y, u = rng.normal(0, 0.5, 1), rng.normal(0, 1, 1)
            imm.update(y)
            ref.update(y.reshape(-1, 1))
            np.testing.assert_allclose(imm.mode_probabilities, ref.mu, rtol=1e-10)
            np.testing.assert_allclose(imm.x, ref.x[:, 0], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(imm.P, ref.P, rtol=1e-10, atol=1e-12)
            imm.predict(u)
            ref.predict(u.reshape(-1, 1))

    def test_ordinary_samples_do_not_warn(self):
        import warnings
        sys = issue_model()
        imm = mjls.IMMFilter(sys, initial_state=self.X0, initial_cov=0.01 * np.eye(2))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            imm.update([0.6])

    def test_the_outlier_level_is_the_chi_square_quantile(self):
        # one mode, innovation variance S: the warning starts where y^2 / S crosses the
        # quantile of chi2(1) at 1 - alpha (here alpha = 0.01: 6.635)
        import warnings
        sys = issue_model(noise=((1.0,), (1.0,)))
        for y, warns in [(2.5, False), (2.7, True)]:  # S = 1 + 1e-12 in both modes
            imm = mjls.IMMFilter(sys, initial_state=[0, 0], initial_cov=1e-12 * np.eye(2),
                                 outlier_probability=0.01)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                imm.update([y])
            assert any(issubclass(w.category, mjls.MeasurementOutlierWarning)
                       for w in caught) == warns

    @pytest.mark.parametrize("alpha", [0, 1, 1.5, -0.1])
    def test_outlier_probability_is_checked(self, alpha):
        with pytest.raises(ValueError, match="outlier_probability"):
            mjls.IMMFilter(issue_model(), outlier_probability=alpha)


class TestZeroProbabilityModes:
    @pytest.mark.parametrize("P, mu0, dead", [
        (((0.5, 0.5), (0.0, 1.0)), (0, 1), [0]),            # absorbed in mode 1
        (((1.0, 0.0, 0.0), (0.0, 0.5, 0.5), (0.0, 0.5, 0.5)), (0, 0.5, 0.5), [0]),
        (((0.2, 0.8, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)), (0, 0, 1), [0, 1]),
    ])
    def test_unreachable_modes_stay_at_zero_without_nan(self, P, mu0, dead):
        import warnings
        N = len(P)
        sys = mjls.MarkovJumpSystem([[[1, 0.1], [0, 0.95]]] * N, [[0], [0.1]],
                                    [[[1, 0.5 * i]] for i in range(N)], np.array(P), dt=0.1,
                                    noise=[[[0.3]]] * N, process_noise=[[0.05], [0.1]])
        imm = mjls.IMMFilter(sys, initial_state=[1, 0], initial_probabilities=mu0)
        live = N - 1  # every chain above ends in its last mode
        kf = mjls.ModeKalmanFilter(sys, [1, 0], np.eye(2))
        rng = np.random.default_rng(5)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no division by zero, no outlier
            for _ in range(20):
                y, u = rng.normal(1, 0.3, 1), rng.normal(0, 1, 1)
                imm.update(y)
                kf.update(y, live)
                assert np.all(imm.mode_probabilities[dead] == 0)
                assert all(np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.P))
                           for f in imm.filters)
                if len(dead) == N - 1:  # only one mode possible: the mode-aware filter
                    np.testing.assert_allclose(imm.x, kf.x, rtol=1e-10, atol=1e-12)
                imm.predict(u)
                kf.predict(live, u)

    def test_the_reported_absorbing_chain(self):
        sys = issue_model(P=((0.5, 0.5), (0.0, 1.0)))
        imm = mjls.IMMFilter(sys, initial_probabilities=[0, 1])
        for y in ([0.3], [0.1], [-0.2]):
            imm.update(y)
            np.testing.assert_array_equal(imm.mode_probabilities, [0.0, 1.0])
            imm.predict([0.5])
        assert np.all(np.isfinite(imm.x)) and np.all(np.isfinite(imm.P))

    def test_a_mode_that_becomes_reachable_gets_ordinary_weights(self):
        # mode 0 -> 1 -> absorbing: starting in mode 0, mode 1 has probability 0 at the
        # first update and p_01 after one step
        sys = issue_model(P=((0.5, 0.5), (0.0, 1.0)))
        imm = mjls.IMMFilter(sys, initial_probabilities=[1, 0])
        assert np.all(imm.mode_probabilities >= 0)
        imm.update([0.1])
        assert 0 < imm.mode_probabilities[1] < 1
        imm.predict()
        imm.update([0.2])
        assert np.all(np.isfinite(imm.x))


class TestArgumentChecks:
    @pytest.mark.parametrize("flag", [True, False, np.True_, 1.0, "1", -1, 2])
    def test_a_flag_must_be_an_integer_output(self, flag):
        imm = mjls.IMMFilter(mjls.discretize(acc_model(), H), flag_likelihood=np.eye(2))
        with pytest.raises(ValueError, match=r"flag must be an integer in 0\.\.1"):
            imm.update([1.0, 2.0], flag=flag)

    @pytest.mark.parametrize("cov", [-np.eye(2), [[1.0, 0.5], [0.0, 1.0]],
                                     [[1.0, 2.0], [2.0, 1.0]]])
    def test_initial_cov_must_be_symmetric_positive_semidefinite(self, cov):
        with pytest.raises(ValueError, match="initial_cov must be symmetric positive semi"):
            mjls.IMMFilter(mjls.discretize(acc_model(), H), initial_cov=cov)

    def test_a_singular_initial_cov_is_accepted(self):
        imm = mjls.IMMFilter(mjls.discretize(acc_model(), H), initial_cov=np.diag([1.0, 0]))
        imm.update([0.0, 0.0])
        assert np.all(np.isfinite(imm.P))
