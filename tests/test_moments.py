"""Exact mean-square analysis: stability, steady-state and transient moments."""

import control
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from _systems import rate_matrix, transition_matrix
from hypothesis import assume, given
from hypothesis import strategies as st

import mjls
from mjls._lyapunov import apply_operator
from mjls._lyapunov import stationary_residual as _stationary_residual
from mjls._lyapunov import stationary_rhs as _stationary_rhs

K_REF = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]


def acc_loop(Q=((-4.0, 4.0), (0.5, -0.5))):
    sys = mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], np.array(Q),
        noise=[np.diag([1, 1]), np.diag([0.05, 0.5])], disturbance=[[0], [-1]])
    return sys.feedback(K_REF)


def kron_reference(sys):
    """The second-moment operator built here from numpy's kron (row-major vec of X_i)."""
    n, I = sys.nstates, np.eye(sys.nstates)
    A, P = np.array(sys.A), sys.generator
    if sys.isdtime():
        return np.kron(P.T, np.eye(n * n)) @ scipy.linalg.block_diag(
            *[np.kron(a, a) for a in A])
    return (scipy.linalg.block_diag(*[np.kron(a, I) + np.kron(I, a) for a in A])
            + np.kron(P.T, np.eye(n * n)))


def reference_steady_state(sys):
    """Stationary E[x x^T] by one numpy solve of the Kronecker system (no mjls solver)."""
    M, N, n = kron_reference(sys), sys.nmodes, sys.nstates
    pi = sys.stationary_distribution()
    R = pi[:, None, None] * np.array([G @ G.T for G in sys.process_noise])
    if sys.isdtime():
        rhs = np.einsum("ij,iab->jab", sys.generator, R).reshape(-1)
        X = np.linalg.solve(np.eye(M.shape[0]) - M, rhs)
    else:
        X = np.linalg.solve(M, -R.reshape(-1))
    return X.reshape(N, n, n).sum(axis=0)


def reference_abscissa(sys):
    eig = np.linalg.eigvals(kron_reference(sys))
    return np.log(np.abs(eig).max()) if sys.isdtime() else eig.real.max()


def random_mjls(seed, N, n, shift, dt=0):
    rng = np.random.default_rng(seed)
    if dt:
        P = transition_matrix(rng, N, 0.1, 1.1)
        A = [rng.standard_normal((n, n)) / np.sqrt(n) * shift for _ in range(N)]
        return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), P, dt=dt,
                                     process_noise=[rng.standard_normal((n, 2))
                                                    for _ in range(N)])
    A = [rng.standard_normal((n, n)) - shift * np.eye(n) for _ in range(N)]
    return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), rate_matrix(rng, N),
                                 process_noise=[rng.standard_normal((n, 2)) for _ in range(N)])


systems = st.builds(random_mjls, st.integers(0, 2**32 - 1), st.integers(1, 3),
                    st.integers(1, 4), st.floats(0.0, 3.0))


class TestACCCheckValues:
    def test_abscissa_and_stationary_distribution(self):
        cl = acc_loop()
        res = mjls.ms_stability(cl)
        assert res.stable
        assert res.abscissa == pytest.approx(-1.69, abs=0.005)
        np.testing.assert_allclose(cl.stationary_distribution(), [1 / 9, 8 / 9], rtol=1e-12)

    def test_high_misdetection_loop_is_still_stable(self):
        assert mjls.ms_stability(acc_loop([[-4, 4], [3, -3]])).stable

    def test_steady_moment_matches_reference_value(self):
        # theory.md section 4 gives about 0.55 for the exact stationary E|x|^2.
        assert np.trace(mjls.steady_state_moment(acc_loop())) == pytest.approx(0.55, abs=0.005)


class TestSingleMode:
    @given(st.integers(0, 2**32 - 1), st.integers(1, 5))
    def test_stability_is_the_hurwitz_test(self, seed, n):
        rng = np.random.default_rng(seed)
        A = rng.standard_normal((n, n)) - rng.uniform(0, 2) * np.eye(n)
        sys = mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), [[0.0]])
        alpha = np.linalg.eigvals(A).real.max()
        res = mjls.ms_stability(sys)
        assert res.abscissa == pytest.approx(2 * alpha, abs=1e-9)
        assert res.stable == (alpha < 0)

    @given(st.integers(0, 2**32 - 1), st.integers(1, 5))
    def test_steady_moment_is_control_lyap(self, seed, n):
        rng = np.random.default_rng(seed)
        A = rng.standard_normal((n, n)) - 3 * np.sqrt(n) * np.eye(n)
        G = rng.standard_normal((n, 2))
        sys = mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), [[0.0]], process_noise=G)
        np.testing.assert_allclose(mjls.steady_state_moment(sys), control.lyap(A, G @ G.T),
                                   rtol=1e-9, atol=1e-12)

    def test_moment_response_is_the_deterministic_flow_plus_lyapunov_covariance(self):
        A = np.array([[-0.5, 2.0], [-2.0, -0.5]])
        G = np.array([[1.0], [0.3]])
        sys = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[0.0]], process_noise=G)
        t = np.linspace(0, 4, 9)
        x0 = np.array([1.0, -2.0])
        res = mjls.moment_response(sys, t, x0)
        Xinf = control.lyap(A, G @ G.T)
        for k, tk in enumerate(t):
            Phi = scipy.linalg.expm(A * tk)
            np.testing.assert_allclose(res.mean[:, k], Phi @ x0, atol=1e-12)
            np.testing.assert_allclose(res.cov[:, :, k], Xinf - Phi @ Xinf @ Phi.T, atol=1e-12)


class TestIdenticalModes:
    def test_two_identical_modes_behave_as_one(self):
        A = np.array([[-1.0, 1.0], [0.0, -2.0]])
        G = np.array([[1.0], [1.0]])
        one = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[0.0]], process_noise=G)
        two = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[-3.0, 3.0], [1.0, -1.0]],
                                    process_noise=G)
        assert mjls.ms_stability(two).abscissa == pytest.approx(mjls.ms_stability(one).abscissa)
        np.testing.assert_allclose(mjls.steady_state_moment(two), mjls.steady_state_moment(one),
                                   rtol=1e-12)
        t = np.linspace(0, 3, 7)
        r1 = mjls.moment_response(one, t, [1.0, 2.0])
        r2 = mjls.moment_response(two, t, [1.0, 2.0], initial_mode=[0.3, 0.7])
        np.testing.assert_allclose(r2.mean, r1.mean, atol=1e-12)
        np.testing.assert_allclose(r2.cov, r1.cov, atol=1e-12)


class TestRandomSystems:
    @given(systems)
    def test_steady_moment_solves_coupled_equations(self, sys):
        assume(mjls.ms_stability(sys).stable)
        X = mjls.steady_state_moment(sys, per_mode=True)
        rhs = _stationary_rhs(sys, sys.stationary_distribution())
        assert _stationary_residual(sys, X, rhs) < 1e-9
        total = X.sum(axis=0)
        np.testing.assert_array_equal(total, total.T)
        assert np.linalg.eigvalsh(total).min() > -1e-10 * max(1.0, np.abs(total).max())

    @pytest.mark.slow
    @given(systems)
    def test_unstable_systems_have_no_steady_moment(self, sys):
        assume(not mjls.ms_stability(sys).stable)
        with pytest.raises(ValueError, match="not mean-square stable"):
            mjls.steady_state_moment(sys)

    @given(systems)
    def test_operator_matrix_matches_matrix_free_operator(self, sys):
        rng = np.random.default_rng(0)
        X = rng.standard_normal((sys.nmodes, sys.nstates, sys.nstates))
        np.testing.assert_allclose(kron_reference(sys) @ X.reshape(-1),
                                   apply_operator(sys, X).reshape(-1), atol=1e-12)

    @pytest.mark.slow
    @given(st.integers(0, 2**32 - 1), st.floats(0.3, 3.0))
    def test_transient_moments_converge_to_steady_state(self, seed, shift):
        sys = random_mjls(seed, 2, 3, shift)
        assume(mjls.ms_stability(sys).abscissa < -0.2)
        res = mjls.moment_response(sys, [0.0, 200.0], np.ones(3), initial_mode=0)
        np.testing.assert_allclose(res.second_moment[:, :, -1], mjls.steady_state_moment(sys),
                                   rtol=1e-6, atol=1e-9)


class TestMatrixFree:
    """The structured solvers agree with the Kronecker forms where both can run."""

    @pytest.mark.parametrize("dt", [0, 1])
    @pytest.mark.parametrize("method", ["iterative", "dense"])
    def test_steady_state_equals_kronecker_reference(self, dt, method):
        sys = random_mjls(11, 3, 9, 4.0 if not dt else 0.7, dt=dt)
        np.testing.assert_allclose(mjls.steady_state_moment(sys, method=method),
                                   reference_steady_state(sys), rtol=1e-10, atol=1e-12)

    @pytest.mark.parametrize(("dt", "shift"), [(0, 2.0), (0, 0.5), (1, 0.7), (1, 1.3)])
    @pytest.mark.parametrize("method", ["arnoldi", "dense"])
    def test_abscissa_equals_kronecker_eigenvalues(self, dt, shift, method):
        sys = random_mjls(5, 3, 8, shift, dt=dt)
        res = mjls.ms_stability(sys, method=method)
        exact = reference_abscissa(sys)
        assert res.method == method and res.certified
        assert abs(res.abscissa - exact) <= res.tolerance + 1e-12 * abs(exact)
        assert res.tolerance <= 1e-4 * abs(exact)
        assert res.stable == (exact < 0)

    def test_large_system_uses_structured_methods(self):
        sys = random_mjls(2, 4, 40, 8.0)
        res = mjls.ms_stability(sys)
        assert res.method == "arnoldi" and res.stable
        X = mjls.steady_state_moment(sys, per_mode=True)
        rhs = _stationary_rhs(sys, sys.stationary_distribution())
        assert _stationary_residual(sys, X, rhs) < 1e-9


class TestMomentResponse:
    def test_exponential_equals_independent_ode_integration(self):
        # Independent formulation: integrate the per-mode matrix ODEs of theory.md section 2.
        cl = acc_loop()
        Acl, W, Q = np.array(cl.A), np.array(cl.process_noise), cl.generator
        N, n = 2, 2
        pi0 = np.array([0.0, 1.0])
        x0 = np.array([-5.0, -4.0])

        def rhs(t, z):
            pi, m, X = z[:N], z[N:N + N * n].reshape(N, n), z[N + N * n:].reshape(N, n, n)
            dpi = Q.T @ pi
            dm = np.einsum("iab,ib->ia", Acl, m) + Q.T @ m
            dX = (Acl @ X + X @ np.swapaxes(Acl, 1, 2) + np.einsum("ji,jab->iab", Q, X)
                  + pi[:, None, None] * (W @ np.swapaxes(W, 1, 2)))
            return np.concatenate([dpi, dm.ravel(), dX.ravel()])

        z0 = np.concatenate([pi0, (pi0[:, None] * x0).ravel(),
                             (pi0[:, None, None] * np.outer(x0, x0)).ravel()])
        t = np.linspace(0, 6, 13)
        sol = scipy.integrate.solve_ivp(rhs, (0, 6), z0, t_eval=t, rtol=1e-12, atol=1e-12,
                                        method="DOP853")
        ref_second = sol.y[N + N * n:].reshape(N, n, n, -1).sum(axis=0)
        res = mjls.moment_response(cl, t, x0, initial_mode=1)
        np.testing.assert_allclose(res.second_moment, ref_second, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(res.mode_probabilities[:, -1],
                                   pi0 @ scipy.linalg.expm(Q * 6), atol=1e-12)

    def test_nonuniform_grid_equals_uniform(self):
        cl = acc_loop()
        fine = mjls.moment_response(cl, np.linspace(0, 2, 21), [-5, -4], initial_mode=1)
        odd = mjls.moment_response(cl, [0, 0.3, 0.4, 1.1, 2.0], [-5, -4], initial_mode=1)
        np.testing.assert_allclose(odd.cov[:, :, -1], fine.cov[:, :, -1], atol=1e-12)

    def test_callable_disturbance_matches_held_samples(self):
        # A piecewise-constant d given as a callable and as held samples gives one answer.
        cl = acc_loop()
        t = np.linspace(0, 4, 5)
        samples = np.array([[1.0, -1.0, 0.5, 0.0, 0.0]])

        def d(s):
            return [samples[0, min(int(np.floor(s + 1e-12)), 4)]]

        held = mjls.moment_response(cl, t, [-5, -4], 1, disturbance=samples)
        called = mjls.moment_response(cl, t, [-5, -4], 1, disturbance=d)
        np.testing.assert_allclose(called.mean, held.mean, atol=1e-6)
        np.testing.assert_allclose(called.cov, held.cov, atol=1e-6)

    def test_sine_disturbance_mean_matches_independent_integration(self):
        # The per-mode means with d(t) = sin t, integrated independently of the library.
        cl = acc_loop()
        Acl, E, Q = np.array(cl.A), np.array(cl.disturbance), cl.generator
        pi0 = np.array([1.0, 0.0])
        x0 = np.array([-5.0, -4.0])

        def rhs(t, z):
            pi, m = z[:2], z[2:].reshape(2, 2)
            dm = (np.einsum("iab,ib->ia", Acl, m) + Q.T @ m
                  + pi[:, None] * (E[:, :, 0] * np.sin(t)))
            return np.concatenate([Q.T @ pi, dm.ravel()])

        t = np.linspace(0, 10, 11)
        sol = scipy.integrate.solve_ivp(rhs, (0, 10), np.concatenate([pi0, np.outer(pi0, x0)
                                                                       .ravel()]),
                                        t_eval=t, rtol=1e-12, atol=1e-12, method="DOP853")
        res = mjls.moment_response(cl, t, x0, initial_mode=0, disturbance=lambda s: [np.sin(s)])
        np.testing.assert_allclose(res.mean, sol.y[2:].reshape(2, 2, -1).sum(axis=0),
                                   atol=1e-8)
        for k in range(t.size):
            assert np.linalg.eigvalsh(res.cov[:, :, k]).min() > -1e-9

    def test_initial_covariance(self):
        sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]])
        res = mjls.moment_response(sys, [0, 1], [0.0], initial_cov=[[4.0]])
        assert res.cov[0, 0, -1] == pytest.approx(4 * np.exp(-2))

    def test_bad_arguments(self):
        cl = acc_loop()
        with pytest.raises(ValueError, match=r"initial_state must have shape \(2,\)"):
            mjls.moment_response(cl, [0, 1], [1.0])
        with pytest.raises(ValueError, match="timepts must be strictly increasing"):
            mjls.moment_response(cl, [0, 2, 1], [1.0, 0.0])
        with pytest.raises(ValueError, match=r"initial_mode must be an integer in 0\.\.1"):
            mjls.moment_response(cl, [0, 1], [1.0, 0.0], initial_mode=2)
        with pytest.raises(ValueError, match="initial_mode must be non-negative and sum to 1"):
            mjls.moment_response(cl, [0, 1], [1.0, 0.0], initial_mode=[0.5, 0.6])
        with pytest.raises(ValueError, match=r"disturbance must be a callable or an array of "
                                             r"shape \(1, 2\)"):
            mjls.moment_response(cl, [0, 1], [1.0, 0.0], disturbance=np.zeros((1, 3)))
        with pytest.raises(ValueError, match=r"disturbance\(t\) must have shape \(1,\)"):
            mjls.moment_response(cl, [0, 1], [1.0, 0.0], disturbance=lambda t: [1.0, 2.0])
        with pytest.raises(ValueError, match="initial_cov must be symmetric positive"):
            mjls.moment_response(cl, [0, 1], [1.0, 0.0], initial_cov=-np.eye(2))
        with pytest.raises(ValueError, match="cl must be a MarkovJumpSystem"):
            mjls.ms_stability(control.ss(-1, 1, 1, 0))
        with pytest.raises(ValueError, match="method must be"):
            mjls.ms_stability(cl, method="qr")


class TestDiscreteTime:
    def test_single_mode_reduces_to_dlyap(self):
        A = np.array([[0.5, 0.2], [0.0, -0.3]])
        G = np.array([[1.0], [0.5]])
        sys = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[1.0]], process_noise=G,
                                    dt=0.1)
        res = mjls.ms_stability(sys)
        assert res.radius == pytest.approx(max(abs(np.linalg.eigvals(A))) ** 2)
        np.testing.assert_allclose(mjls.steady_state_moment(sys), control.dlyap(A, G @ G.T),
                                   rtol=1e-10)

    def test_recursion_converges_to_steady_state(self):
        sys = random_mjls(4, 2, 3, 0.6, dt=1)
        assert mjls.ms_stability(sys).stable
        res = mjls.moment_response(sys, np.arange(0, 400), np.ones(3), initial_mode=0)
        np.testing.assert_allclose(res.second_moment[:, :, -1], mjls.steady_state_moment(sys),
                                   rtol=1e-8, atol=1e-12)


def test_arnoldi_falls_back_to_a_wider_subspace(monkeypatch):
    # If the one-eigenvalue Arnoldi run does not converge, the wider run still gives the
    # dense answer (and no ARPACK exception reaches the user).
    import scipy.sparse.linalg as sla

    calls = []
    real_eigs = sla.eigs

    def flaky(*args, **kwargs):
        calls.append(kwargs["k"])
        if kwargs["k"] == 1:
            raise sla.ArpackNoConvergence("no convergence", np.array([]), np.array([]))
        return real_eigs(*args, **kwargs)

    monkeypatch.setattr(sla, "eigs", flaky)
    sys = random_mjls(5, 3, 8, 2.0)
    res = mjls.ms_stability(sys, method="arnoldi")
    assert calls == [1, 6]
    assert res.abscissa == pytest.approx(mjls.ms_stability(sys, method="dense").abscissa,
                                         abs=1e-8)


# -- one mode: the interval maps of simulate -----------------------------------------------------
def moment_exponential(sys, t, x0, d=None):
    """The moment system's exponential (the general method), step by step, on mjls's matrix."""
    from mjls._moment_flow import augmented_matrix as _augmented_matrix

    n = sys.nstates
    z = np.concatenate([[1.0], x0, np.outer(x0, x0).ravel()])
    out = [z]
    for k in range(t.size - 1):
        M = _augmented_matrix(sys, None if d is None else d[:, k], sparse=False)
        z = scipy.linalg.expm(M * (t[k + 1] - t[k])) @ z
        out.append(z)
    Z = np.array(out)
    return Z[:, 1:1 + n].T, np.moveaxis(Z[:, 1 + n:].reshape(-1, n, n), 0, -1)


class TestOneModeMaps:
    @pytest.mark.parametrize("seed", range(4))
    def test_agrees_with_the_moment_exponential_on_mild_loops(self, seed):
        rng = np.random.default_rng(seed)
        n = 4
        A = rng.standard_normal((n, n)) - 2 * np.eye(n)
        sys = mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), [[0.0]],
                                    process_noise=rng.standard_normal((n, 2)),
                                    disturbance=rng.standard_normal((n, 1)))
        t = np.array([0.0, 0.3, 0.5, 1.4, 2.0, 3.5])
        x0, d = rng.standard_normal(n), rng.standard_normal((1, t.size))
        for dist in (None, d):
            res = mjls.moment_response(sys, t, x0, disturbance=dist)
            mean, second = moment_exponential(sys, t, x0, dist)
            np.testing.assert_allclose(res.mean, mean, rtol=1e-10, atol=1e-10 * abs(mean).max())
            np.testing.assert_allclose(res.second_moment, second, rtol=1e-10,
                                       atol=1e-10 * abs(second).max())

    def test_stiff_diagonal_loop_matches_the_scalar_closed_form(self):
        # a_i from -1 to -3e5: mean e^{a_i t} x_i, covariance W_ij (e^{(a_i + a_j) t} - 1) /
        # (a_i + a_j), entry by entry.  The maps over t = 1 are a map over 2^-19 squared 19
        # times, and each squaring can double the relative rounding of the slow entries:
        # 2^19 * 2^-52 = 1.2e-10 per step, k times that after k steps.
        n = 23
        a = -np.logspace(0, np.log10(3e5), n)
        G = np.random.default_rng(3).standard_normal((n, 2))
        sys = mjls.MarkovJumpSystem(np.diag(a), np.zeros((n, 1)), np.eye(n), [[0.0]],
                                    process_noise=G)
        t = np.linspace(0.0, 5.0, 6)
        x0 = np.ones(n)
        res = mjls.moment_response(sys, t, x0)
        s = a[:, None] + a[None, :]
        for k, tk in enumerate(t):
            rtol = k * 2.0**(19 - 52)
            np.testing.assert_allclose(res.mean[:, k], np.exp(a * tk) * x0, rtol=rtol,
                                       atol=1e-300)
            cov = (G @ G.T) * np.expm1(s * tk) / s
            np.testing.assert_allclose(res.cov[:, :, k], cov, rtol=rtol,
                                       atol=rtol * abs(cov).max())

    @pytest.mark.slow
    def test_two_identical_stiff_modes_equal_the_one_mode_maps(self):
        # N n^2 = 512 with ||M h||_1 about 6e5: the dense exponential of the moment system;
        # one mode: the interval maps.  Both square about 2^19 times per unit step.
        n = 16
        rng = np.random.default_rng(7)
        A = -np.diag(np.logspace(0, np.log10(3e5), n)) + 0.3 * np.triu(
            rng.standard_normal((n, n)), 1)
        G = rng.standard_normal((n, 2))
        t = np.linspace(0.0, 5.0, 6)
        one = mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), [[0.0]], process_noise=G)
        two = mjls.MarkovJumpSystem([A, A], np.zeros((n, 1)), np.eye(n),
                                    [[-1.0, 1.0], [1.0, -1.0]], process_noise=G)
        r1, r2 = (mjls.moment_response(s, t, np.ones(n)) for s in (one, two))
        scale = abs(r1.second_moment).max(axis=(0, 1))
        rtol = 5 * 2.0**(20 - 52)
        assert np.all(abs(r2.second_moment - r1.second_moment).max(axis=(0, 1))
                      <= rtol * scale)
        np.testing.assert_allclose(r2.mean, r1.mean, rtol=rtol, atol=rtol)


# -- several stiff modes: rational Krylov steps --------------------------------------------------
def stiff_loop(N, n, ratio, seed, noise=True):
    """Modes with eigenvalues from -1 to -ratio, each in its own non-orthogonal basis."""
    rng = np.random.default_rng(seed)
    A = []
    for _ in range(N):
        T = np.eye(n) + 0.2 * rng.standard_normal((n, n)) / np.sqrt(n)
        J = -np.diag(np.logspace(0, np.log10(ratio), n)) + 0.3 * np.triu(
            rng.standard_normal((n, n)), 1)
        A.append(T @ J @ np.linalg.inv(T))
    return mjls.MarkovJumpSystem(
        A, np.zeros((n, 1)), np.eye(n), rate_matrix(rng, N),
        process_noise=[rng.standard_normal((n, 2)) for _ in range(N)] if noise else None,
        disturbance=[rng.standard_normal((n, 1)) for _ in range(N)])


def kron_moment_matrix(sys, d):
    """The moment system of z = (pi, vec m, vec X) with d held, from numpy's kron here."""
    N, n = sys.nmodes, sys.nstates
    A, E, Q = np.array(sys.A), np.array(sys.disturbance) @ d, sys.generator
    G = np.array(sys.process_noise)
    I = np.eye(n)
    Mmm = scipy.linalg.block_diag(*A) + np.kron(Q.T, I)
    Mmp = scipy.linalg.block_diag(*[e[:, None] for e in E])
    Mxp = scipy.linalg.block_diag(*[(g @ g.T).reshape(-1, 1) for g in G])
    Mxm = scipy.linalg.block_diag(*[np.kron(e[:, None], I) + np.kron(I, e[:, None]) for e in E])
    return np.block([[Q.T, np.zeros((N, N * n)), np.zeros((N, N * n * n))],
                     [Mmp, Mmm, np.zeros((N * n, N * n * n))],
                     [Mxp, Mxm, kron_reference(sys)]])


def split_moments(sys, Z):
    N, n = sys.nmodes, sys.nstates
    ms = Z[:, N:N + N * n].reshape(-1, N, n).sum(axis=1).T
    Xs = Z[:, N + N * n:].reshape(-1, N, n, n).sum(axis=1)
    return ms, np.moveaxis(Xs, 0, -1)


class TestStiffModes:
    """Several stiff modes: rational Krylov steps of the coupled moment system."""

    @pytest.mark.parametrize(("N", "n", "ratio", "seed"),
                             [(2, 5, 1e5, 0), (3, 4, 1e7, 1), (4, 3, 1e8, 2)])
    def test_agrees_with_the_kronecker_exponential(self, N, n, ratio, seed, monkeypatch):
        # the reference takes scipy's dense exponential of a matrix built here; both are
        # accurate to the rounding unit times ||M h||_1 (the rounding of a stiff A alone
        # perturbs the slow moments that much), stated as 100 eps ||M h||_1 per step
        from mjls import moments
        calls = []
        real = moments.stiff_moments
        monkeypatch.setattr(moments, "stiff_moments",
                            lambda *args: calls.append(1) or real(*args))
        sys = stiff_loop(N, n, ratio, seed)
        rng = np.random.default_rng(seed)
        t = np.array([0.0, 0.1, 0.6, 1.6, 2.6, 4.0])
        x0, d = rng.standard_normal(n), rng.standard_normal((1, t.size))
        P0 = np.diag(rng.uniform(0.1, 1.0, n))
        pi0 = rng.dirichlet(np.ones(N))
        for dist in (None, d):
            res = mjls.moment_response(sys, t, x0, pi0, dist, initial_cov=P0)
            z = np.concatenate([pi0, np.kron(pi0, x0),
                                np.kron(pi0, (np.outer(x0, x0) + P0).ravel())])
            Z, bound = [z], 0.0
            for k in range(t.size - 1):
                M = kron_moment_matrix(sys, np.zeros(1) if dist is None else dist[:, k])
                h = t[k + 1] - t[k]
                Z.append(scipy.linalg.expm(M * h) @ Z[-1])
                bound += 100 * np.finfo(float).eps * h * abs(M).sum(axis=0).max()
            mean, second = split_moments(sys, np.array(Z))
            assert abs(res.second_moment - second).max() <= bound * abs(second).max()
            assert abs(res.mean - mean).max() <= bound * abs(second).max() ** 0.5
            np.testing.assert_allclose(res.mode_probabilities[:, -1],
                                       scipy.linalg.expm(sys.generator.T * 4.0) @ pi0,
                                       rtol=0, atol=bound)
        assert len(calls) == 2

    @pytest.mark.slow
    def test_agrees_with_an_implicit_integration_of_the_moment_ode(self):
        # Radau with the exact Jacobian at relative tolerance 1e-11: an independent method
        N, n = 3, 4
        sys = stiff_loop(N, n, 1e5, 5)
        t = np.linspace(0.0, 2.0, 5)
        x0 = np.linspace(-1.0, 2.0, n)
        res = mjls.moment_response(sys, t, x0, [1.0, 0.0, 0.0])
        M = kron_moment_matrix(sys, np.zeros(1))
        z0 = np.concatenate([[1.0, 0.0, 0.0], x0, np.zeros(2 * n), np.outer(x0, x0).ravel(),
                             np.zeros(2 * n * n)])
        sol = scipy.integrate.solve_ivp(lambda s, z: M @ z, (0.0, 2.0), z0, method="Radau",
                                        jac=M, t_eval=t, rtol=1e-11, atol=1e-14)
        mean, second = split_moments(sys, sol.y.T)
        scale = abs(second).max(axis=(0, 1))
        assert np.all(abs(res.second_moment - second).max(axis=(0, 1)) <= 1e-7 * scale)
        np.testing.assert_allclose(res.mean, mean, rtol=1e-7, atol=1e-7 * abs(mean).max())

    def test_stiff_and_noiseless_modes_converge_to_the_steady_state(self):
        # no noise, a non-zero mean decaying: the moments vanish; with noise they tend to
        # the stationary moment of steady_state_moment (its own certified solve)
        sys = stiff_loop(2, 6, 1e6, 9)
        quiet = stiff_loop(2, 6, 1e6, 9, noise=False)
        t = np.array([0.0, 20.0, 40.0])
        x0 = np.ones(6)
        assert abs(mjls.moment_response(quiet, t, x0).second_moment[:, :, -1]).max() < 1e-12
        res = mjls.moment_response(sys, t, x0)
        np.testing.assert_allclose(res.second_moment[:, :, -1], mjls.steady_state_moment(sys),
                                   rtol=1e-8, atol=1e-8)


class TestSampledDisturbance:
    """Several modes with held disturbance samples: the loop with d as a held state."""

    @pytest.mark.parametrize(("N", "n", "l", "noise", "seed"),
                             [(2, 3, 1, False, 0), (3, 4, 2, True, 1), (4, 2, 3, True, 2)])
    def test_agrees_with_the_kronecker_exponential_per_step(self, N, n, l, noise, seed):
        # reference: the moment system of the loop alone with d_k in its matrix, one
        # exponential per step (independent of the held-state construction)
        rng = np.random.default_rng(seed)
        A = [rng.standard_normal((n, n)) - 2.0 * np.eye(n) for _ in range(N)]
        sys = mjls.MarkovJumpSystem(
            A, np.zeros((n, 1)), np.eye(n), rate_matrix(rng, N),
            process_noise=[rng.standard_normal((n, 2)) for _ in range(N)] if noise else None,
            disturbance=[rng.standard_normal((n, l)) for _ in range(N)])
        t = np.array([0.0, 0.2, 0.5, 0.5 + 0.3, 1.1, 2.0, 2.3])
        x0, d = rng.standard_normal(n), rng.standard_normal((l, t.size))
        pi0 = rng.dirichlet(np.ones(N))
        res = mjls.moment_response(sys, t, x0, pi0, d)
        Z = [np.concatenate([pi0, np.kron(pi0, x0), np.kron(pi0, np.outer(x0, x0).ravel())])]
        for k in range(t.size - 1):
            Z.append(scipy.linalg.expm(kron_moment_matrix(sys, d[:, k]) * (t[k + 1] - t[k]))
                     @ Z[-1])
        mean, second = split_moments(sys, np.array(Z))
        np.testing.assert_allclose(res.second_moment, second, rtol=0,
                                   atol=1e-12 * abs(second).max())
        np.testing.assert_allclose(res.mean, mean, rtol=0, atol=1e-12 * abs(mean).max())
