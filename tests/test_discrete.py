"""Discrete-time MJLS: transition-matrix validation, exact moments, mean-square stability.

x_{k+1} = A_i x_k + E_i d_k + G_i w_k with P_ij = Pr(r_{k+1} = j | r_k = i).  The exact
moment recursion of mjls.moments is checked against a brute-force Monte Carlo written here,
the stability test against eigenvalues of an operator matrix assembled here independently,
and the matrix-free path (n = 30) against a power iteration.
"""

import numpy as np
import pytest
import scipy.linalg
from _systems import transition_matrix
from hypothesis import given
from hypothesis import strategies as st

import mjls

P2 = np.array([[0.9, 0.1], [0.3, 0.7]])


def random_dt_system(seed, N, n, scale, noise=True):
    rng = np.random.default_rng(seed)
    A = [scale * rng.standard_normal((n, n)) / np.sqrt(n) for _ in range(N)]
    G = [rng.standard_normal((n, 2)) for _ in range(N)] if noise else None
    return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), transition_matrix(rng, N),
                                 process_noise=G, dt=True)


def second_moment_matrix(sys):
    """T(X)_j = sum_i p_ij A_i X_i A_i^T on column-major vec, assembled block by block."""
    N, n = sys.nmodes, sys.nstates
    M = np.zeros((N * n * n, N * n * n))
    for i, Ai in enumerate(sys.A):
        for j in range(N):
            M[j * n * n:(j + 1) * n * n, i * n * n:(i + 1) * n * n] = (
                sys.generator[i, j] * np.kron(Ai, Ai))
    return M


# -- transition-matrix validation --------------------------------------------------------------
class TestTransitionMatrixValidation:
    def test_negative_probability(self):
        with pytest.raises(ValueError, match=r"transition probability matrix.*\[0, 1\].*"
                           r"generator\[1, 0\] = -0\.1"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.5], [-0.1, 1.1]], dt=True)

    def test_probability_above_one(self):
        with pytest.raises(ValueError, match=r"generator\[1, 0\] = 1\.5"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.5], [1.5, -0.5]], dt=0.1)

    def test_rows_must_sum_to_one(self):
        with pytest.raises(ValueError, match=r"every row of generator must sum to 1.*row 1 "
                           r"summing to 0\.9"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.5], [0.5, 0.4]], dt=True)

    def test_a_rate_matrix_is_rejected_in_discrete_time(self):
        with pytest.raises(ValueError, match=r"transition probability matrix \(dt > 0\)"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[-4.0, 4.0], [0.5, -0.5]], dt=True)

    def test_a_transition_matrix_is_rejected_in_continuous_time(self):
        with pytest.raises(ValueError, match="must sum to 0"):
            mjls.MarkovJumpSystem(0.5, 1, 1, P2)

    def test_non_square_and_non_finite(self):
        with pytest.raises(ValueError, match="square N x N"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.5]], dt=True)
        with pytest.raises(ValueError, match="finite"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[np.nan, 1.0], [0.5, 0.5]], dt=True)

    def test_with_generator_keeps_the_time_base(self):
        sys = mjls.MarkovJumpSystem(0.5, 1, 1, P2, dt=0.1)
        assert sys.with_generator([[0.5, 0.5], [0.5, 0.5]]).isdtime()
        with pytest.raises(ValueError, match="transition probability matrix"):
            sys.with_generator([[-1.0, 1.0], [1.0, -1.0]])

    def test_time_base_flags_and_mode_views(self):
        sys = mjls.MarkovJumpSystem(0.5, 1, 1, P2, dt=0.25)
        assert sys.isdtime() and not sys.isctime()
        assert sys.mode(1).dt == 0.25
        assert mjls.MarkovJumpSystem(0.5, 1, 1, P2, dt=True).mode(0).dt is True

    def test_stationary_distribution_is_the_left_eigenvector(self):
        P = transition_matrix(np.random.default_rng(3), 4)
        w, V = np.linalg.eig(P.T)
        v = np.real(V[:, np.argmin(np.abs(w - 1))])
        pi = mjls.MarkovJumpSystem(0.5, 1, 1, P, dt=True).stationary_distribution()
        np.testing.assert_allclose(pi, v / v.sum(), rtol=1e-10)


# -- stability ---------------------------------------------------------------------------------
class TestStability:
    @given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.integers(1, 3),
           st.floats(0.2, 1.6))
    def test_radius_is_that_of_the_assembled_operator(self, seed, N, n, scale):
        sys = random_dt_system(seed, N, n, scale, noise=False)
        radius = np.abs(np.linalg.eigvals(second_moment_matrix(sys))).max()
        res = mjls.ms_stability(sys)
        assert res.radius == pytest.approx(radius, rel=1e-9, abs=1e-13)
        assert res.stable == (radius < 1)
        assert res.abscissa == pytest.approx(np.log(radius), rel=1e-9, abs=1e-12)

    def test_one_mode_radius_is_spectral_radius_squared(self):
        A = np.array([[0.5, 2.0], [0.0, -0.9]])
        res = mjls.ms_stability(mjls.MarkovJumpSystem(A, 0 * A[:, :1], np.eye(2), [[1.0]],
                                                      dt=True))
        assert res.radius == pytest.approx(0.81, rel=1e-12)

    def test_stable_modes_can_switch_into_instability(self):
        # Both modes are Schur stable, but the chain alternates them (p_01 = p_10 = 1)
        # and A_1 A_0 has spectral radius 2.25 > 1.
        A0 = np.array([[0.0, 3.0], [0.0, 0.0]])
        A1 = np.array([[0.0, 0.0], [0.75, 0.0]])
        sys = mjls.MarkovJumpSystem([A0, A1], np.zeros((2, 1)), np.eye(2),
                                    [[0.0, 1.0], [1.0, 0.0]], dt=True)
        res = mjls.ms_stability(sys)
        assert not res.stable
        assert res.radius == pytest.approx(2.25, rel=1e-9)


# -- moments vs Monte Carlo --------------------------------------------------------------------
def brute_force_moments(sys, steps, x0, cov0, mu0, d, n_paths, rng):
    """Sample paths of x_{k+1} = A_r x + E_r d_k + G_r w, r_{k+1} ~ P[r_k]."""
    n, N = sys.nstates, sys.nmodes
    A, E, G = np.stack(sys.A), np.stack(sys.disturbance), np.stack(sys.process_noise)
    x = x0 + rng.standard_normal((n_paths, n)) @ np.linalg.cholesky(cov0).T
    r = rng.choice(N, size=n_paths, p=mu0)
    cum = np.cumsum(sys.generator, axis=1)
    states, modes = [x], [r]
    for k in range(steps):
        w = rng.standard_normal((n_paths, G.shape[2]))
        x = (np.einsum("pab,pb->pa", A[r], x) + E[r] @ d[:, k]
             + np.einsum("pab,pb->pa", G[r], w))
        u = rng.random(n_paths)
        r = np.minimum((u[:, None] > cum[r]).sum(axis=1), N - 1)
        states.append(x)
        modes.append(r)
    return np.stack(states, axis=-1), np.stack(modes, axis=-1)


class TestMomentsAgainstMonteCarlo:
    def test_mean_second_moment_and_mode_probabilities(self):
        rng = np.random.default_rng(20240601)
        sys = mjls.MarkovJumpSystem(
            [np.array([[0.9, 0.3], [-0.2, 0.6]]), np.array([[1.1, 0.0], [0.4, 0.5]])],
            np.zeros((2, 1)), np.eye(2), [[0.8, 0.2], [0.5, 0.5]],
            process_noise=[0.3 * np.eye(2), np.array([[0.5, 0.0], [0.1, 0.0]])],
            disturbance=[[[1.0], [0.0]], [[0.0], [-1.0]]], dt=0.5)
        steps = 12
        timepts = 0.5 * np.arange(steps + 1)
        d = np.sin(timepts)[None, :]
        x0, cov0, mu0 = np.array([1.0, -2.0]), np.diag([0.2, 0.1]), np.array([0.3, 0.7])
        exact = mjls.moment_response(sys, timepts, x0, mu0, d, initial_cov=cov0)
        n_paths = 40000
        X, R = brute_force_moments(sys, steps, x0, cov0, mu0, d, n_paths, rng)
        # 2 mean + 3 second-moment + 1 mode series at 13 times: 78 comparisons; z = 4.5
        # keeps the family-wise false-alarm rate near 1e-4 (Bonferroni).
        z = 4.5
        mean_mc = X.mean(axis=0)
        sem = X.std(axis=0, ddof=1) / np.sqrt(n_paths)
        assert np.all(np.abs(mean_mc - exact.mean) <= z * sem + 1e-12)
        for a, b in [(0, 0), (0, 1), (1, 1)]:
            prod = X[:, a] * X[:, b]
            err = np.abs(prod.mean(axis=0) - exact.second_moment[a, b])
            assert np.all(err <= z * prod.std(axis=0, ddof=1) / np.sqrt(n_paths) + 1e-12)
        share = (R == 1).mean(axis=0)
        p1 = exact.mode_probabilities[1]
        assert np.all(np.abs(share - p1) <= z * np.sqrt(p1 * (1 - p1) / n_paths) + 1e-12)

    def test_stationary_mean_square_matches_long_run_paths(self):
        rng = np.random.default_rng(7)
        sys = random_dt_system(8, 3, 2, 0.5)
        assert mjls.ms_stability(sys).stable
        exact = np.trace(mjls.steady_state_moment(sys))
        n_paths, steps = 20000, 80
        mu = sys.stationary_distribution()
        X, _ = brute_force_moments(sys, steps, np.zeros(2), 1e-300 * np.eye(2), mu,
                                   np.zeros((0, steps)), n_paths, rng)
        # From x0 = 0 the mean square rises to its stationary value at the rate of the
        # operator; after 80 steps the gap is below 1e-9 of it, far inside the interval.
        gap = exact - mjls.moment_response(sys, [0, steps], np.zeros(2)).mean_square[-1]
        assert abs(gap) < 1e-9 * exact
        sq = (X[:, :, -1] ** 2).sum(axis=1)
        assert abs(sq.mean() - exact) <= 4 * sq.std(ddof=1) / np.sqrt(n_paths)


class TestExactMoments:
    def test_one_mode_steady_state_is_the_stein_equation(self):
        A = np.array([[0.5, 0.4], [-0.3, 0.7]])
        G = np.array([[1.0], [0.5]])
        sys = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[1.0]],
                                    process_noise=G, dt=True)
        np.testing.assert_allclose(mjls.steady_state_moment(sys),
                                   scipy.linalg.solve_discrete_lyapunov(A, G @ G.T),
                                   rtol=1e-12)

    def test_steady_state_is_the_limit_of_the_recursion(self):
        sys = random_dt_system(2, 2, 3, 0.9)
        X = mjls.steady_state_moment(sys, per_mode=True)
        late = mjls.moment_response(sys, [0, 400], np.ones(3))
        np.testing.assert_allclose(late.second_moment[:, :, -1], X.sum(axis=0), rtol=1e-9)

    def test_timepts_must_be_multiples_of_dt(self):
        sys = mjls.MarkovJumpSystem(0.5, 0, 1, P2, dt=0.5)
        with pytest.raises(ValueError, match="multiples of dt"):
            mjls.moment_response(sys, [0.0, 0.7], [1.0])
        res = mjls.moment_response(sys, [0.0, 1.0, 2.5], [1.0], 0)
        assert res.mean.shape == (1, 3)

    def test_unstable_system_has_no_steady_state(self):
        sys = mjls.MarkovJumpSystem(1.2, 0, 1, P2, dt=True, process_noise=1.0)
        with pytest.raises(ValueError, match="not mean-square stable"):
            mjls.steady_state_moment(sys)

    def test_feedback_carries_measurement_noise_per_step(self):
        # x+ = a x + b k (x + s w) : stationary E x^2 = (b k s)^2 / (1 - (a + b k)^2).
        a, b, k, s = 1.2, 1.0, -0.9, 0.3
        sys = mjls.MarkovJumpSystem(a, b, 1.0, [[1.0]], noise=s, dt=True)
        X = mjls.steady_state_moment(sys.feedback(k))
        assert X[0, 0] == pytest.approx((b * k * s) ** 2 / (1 - (a + b * k) ** 2), rel=1e-12)


# -- matrix-free at n = 30 ---------------------------------------------------------------------
class TestMatrixFree:
    @pytest.fixture(scope="class")
    @staticmethod
    def big():
        return random_dt_system(30, 2, 30, 0.6)

    def test_arnoldi_radius_matches_power_iteration(self, big):
        res = mjls.ms_stability(big)
        assert res.method == "arnoldi"
        # T is a positive operator: its spectral radius is an eigenvalue with a positive
        # semidefinite eigenvector, reached by power iteration from the identity.
        X = np.stack([np.eye(30)] * 2)
        A = np.stack(big.A)
        for _ in range(300):
            Y = np.einsum("ij,iab->jab", big.generator, A @ X @ np.swapaxes(A, 1, 2))
            ratio = np.trace(Y.sum(axis=0)) / np.trace(X.sum(axis=0))
            X = Y / np.trace(Y.sum(axis=0))
        assert res.radius == pytest.approx(ratio, rel=1e-8)

    def test_iterative_steady_state_is_the_neumann_series(self, big):
        X = mjls.steady_state_moment(big, per_mode=True, method="iterative")
        pi = big.stationary_distribution()
        GG = np.stack([G @ G.T for G in big.process_noise])
        A = np.stack(big.A)
        term = np.einsum("ij,iab->jab", big.generator, pi[:, None, None] * GG)
        total = term.copy()
        for _ in range(400):
            term = np.einsum("ij,iab->jab", big.generator, A @ term @ np.swapaxes(A, 1, 2))
            total += term
        np.testing.assert_allclose(X, total, rtol=1e-9, atol=1e-12 * np.abs(total).max())
