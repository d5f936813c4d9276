"""IMM estimation (filterpy's IMMEstimator) when the mode is not observed.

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
        # mu = mu0 P^k with P row-stochastic (filterpy's code); the transposed reading of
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
