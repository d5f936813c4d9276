"""Discrete-time Propositions 1-3: the LMIs dispatched by ``sys.dt > 0``, verified.

References are independent of mjls's own solvers: scipy's and python-control's discrete
Lyapunov solvers for one mode, a dense Kronecker solve and a plain numpy recursion of the
second moments for several modes (tests/lmi_checks.py and below).
"""

import control
import numpy as np
import pytest
import scipy.linalg
from _systems import transition_matrix
from conftest import requires
from hypothesis import given, settings
from hypothesis import strategies as st
from lmi_checks import (
    assert_certifies,
    assert_verified_synthesis,
    max_eig,
    qcal,
    stationary_distribution,
    stationary_second_moment,
)

import mjls

pytestmark = requires("cvxpy")

SEEDS = st.integers(0, 2**32 - 1)


def scaled_loop(seed, N, n, radius, dt=True):
    """A random discrete loop whose second-moment operator has spectral radius ``radius``.

    Scaling every A_i by s scales the operator X -> sum_i p_ij A_i X_i A_i^T by s^2.
    """
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n))
    P = transition_matrix(rng, N, 0.05, 1.0)
    G = [rng.standard_normal((n, 2)) for _ in range(N)]
    base = mjls.MarkovJumpSystem(list(A), np.zeros((n, 1)), np.eye(n), P, process_noise=G,
                                 dt=dt)
    s = np.sqrt(radius / mjls.ms_stability(base).radius)
    return mjls.MarkovJumpSystem(list(s * A), np.zeros((n, 1)), np.eye(n), P,
                                 process_noise=G, dt=dt)


def recursion_second_moment(cl, steps=20000, rtol=1e-13):
    """lim E|x_k|^2 by running X_j <- sum_i p_ij (A_i X_i A_i^T + pi_i W_i W_i^T)."""
    A = np.stack(cl.A)
    W = np.stack(cl.process_noise)
    P = np.asarray(cl.generator)
    pi = stationary_distribution(P, discrete=True)
    N, n = A.shape[0], A.shape[1]
    X = np.zeros((N, n, n))
    for _ in range(steps):
        inner = A @ X @ np.swapaxes(A, 1, 2) + pi[:, None, None] * (W @ np.swapaxes(W, 1, 2))
        Xn = np.einsum("ij,iab->jab", P, inner)
        done = np.abs(Xn - X).max() <= rtol * max(np.abs(Xn).max(), 1e-300)
        X = Xn
        if done:
            break
    return float(np.trace(X.sum(axis=0)))


def stabilisable_system(seed, N, n, m, radius=0.7):
    """A random discrete open loop stabilisable by static state feedback, by construction."""
    rng = np.random.default_rng(seed)
    loop = scaled_loop(seed, N, n, radius)
    B = rng.standard_normal((N, n, m))
    K = [rng.standard_normal((m, n)) for _ in range(N)]
    A = [loop.A[i] - B[i] @ K[i] for i in range(N)]
    return mjls.MarkovJumpSystem(A, list(B), np.eye(n), loop.generator,
                                 noise=0.3 * np.eye(n), dt=True), K


# -- Proposition 1 in discrete time -------------------------------------------------------------
class TestOneMode:
    @pytest.mark.slow
    @settings(max_examples=15)
    @given(seed=SEEDS, n=st.integers(1, 4), radius=st.floats(0.05, 0.95))
    def test_reduces_to_the_discrete_lyapunov_equation(self, seed, n, radius):
        cl = scaled_loop(seed, 1, n, radius)
        A, W = cl.A[0], cl.process_noise[0]
        cert = mjls.ubs_analysis(cl)
        # one mode: A^T P A - P < 0 is the discrete Lyapunov inequality
        P = cert.P[0]
        assert np.linalg.eigvalsh(P)[0] > 0 and max_eig(A.T @ P @ A - P) < 0
        X = scipy.linalg.solve_discrete_lyapunov(A, W @ W.T)
        np.testing.assert_allclose(X, control.dlyap(A, W @ W.T), rtol=1e-8, atol=1e-10)
        assert cert.exact == pytest.approx(np.trace(X), rel=1e-8)
        assert cert.bound >= np.trace(X) * (1 - 1e-9)
        assert cert.dt is True and cert.abscissa == pytest.approx(np.log(radius), abs=1e-9)

    def test_scalar_certificate_is_exact(self):
        cl = mjls.MarkovJumpSystem(0.6, 1.0, 1.0, [[1.0]], process_noise=0.5, dt=0.1)
        cert = mjls.ubs_analysis(cl)
        exact = 0.25 / (1 - 0.36)
        assert cert.exact == pytest.approx(exact, rel=1e-12)
        # scalar: the bound c1 / (rho gamma2) with rho = 1 - a^2 is the exact value
        assert cert.bound == pytest.approx(exact, rel=1e-6)
        assert cert.rate == pytest.approx(1 - 0.36, rel=1e-6)


class TestUBSDiscrete:
    @pytest.mark.slow
    @settings(max_examples=20)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 4),
           radius=st.floats(0.05, 0.97))
    def test_bound_is_never_below_the_exact_stationary_moment(self, seed, N, n, radius):
        cl = scaled_loop(seed, N, n, radius)
        cert = mjls.ubs_analysis(cl)
        assert_certifies(cl, cert.P)
        exact = float(np.trace(mjls.steady_state_moment(cl)))
        assert exact == pytest.approx(stationary_second_moment(cl), rel=1e-8)
        assert exact == pytest.approx(recursion_second_moment(cl), rel=1e-6)
        assert cert.exact == pytest.approx(exact, rel=1e-12)
        assert cert.bound >= exact * (1 - 1e-9)

    def test_figures_follow_from_P(self):
        cl = scaled_loop(3, 2, 3, 0.6)
        cert = mjls.ubs_analysis(cl, objective="gamma3")
        P, Q = cert.P, cl.generator
        Qc = qcal(cl.A, P, Q, discrete=True)
        gamma1 = -max(max_eig(Qi) for Qi in Qc)
        gamma2 = min(np.linalg.eigvalsh(Pi)[0] for Pi in P)
        gamma3 = max(np.linalg.eigvalsh(Pi)[-1] for Pi in P)
        E = [sum(Q[i, j] * P[j] for j in range(2)) for i in range(2)]
        c1 = max(np.trace(W.T @ Ei @ W) for W, Ei in zip(cl.process_noise, E, strict=True))
        assert cert.gamma1 == pytest.approx(gamma1, rel=1e-9)
        assert cert.c1 == pytest.approx(c1, rel=1e-9)
        assert cert.bound == pytest.approx(gamma3 * c1 / (gamma1 * gamma2), rel=1e-9)
        assert 0 < cert.rate <= cert.decay_rate <= 1
        rho = min(scipy.linalg.eigh(-Qi, Pi, eigvals_only=True)[0]
                  for Qi, Pi in zip(Qc, P, strict=True))
        assert cert.decay_rate == pytest.approx(rho, rel=1e-9)

    def test_transient_bound_dominates_exact_moments(self):
        cl = scaled_loop(5, 2, 2, 0.8)
        cert = mjls.ubs_analysis(cl)
        x0 = np.array([3.0, -2.0])
        k = np.arange(0, 40)
        for mode in (0, 1):
            exact = mjls.moment_response(cl, k, x0, initial_mode=mode).mean_square
            bound = cert.transient_bound(x0, k, initial_mode=mode)
            assert np.all(bound >= exact * (1 - 1e-12))
        assert cert.transient_bound(x0) >= cert.transient_bound(x0, k).max() * (1 - 1e-12)
        # with a sample period, t holds times (multiples of dt), as for moment_response
        timed = mjls.MarkovJumpSystem(list(cl.A), np.zeros((2, 1)), np.eye(2), cl.generator,
                                      process_noise=list(cl.process_noise), dt=0.1)
        cert_t = mjls.ubs_analysis(timed)
        t = 0.1 * k
        exact = mjls.moment_response(timed, t, x0, initial_mode=0).mean_square
        bound = cert_t.transient_bound(x0, t, initial_mode=0)
        assert np.all(bound >= exact * (1 - 1e-12))
        rho = cert_t.decay_rate
        V0 = x0 @ cert_t.P[0] @ x0
        expected = ((1 - rho) ** k * V0 + (1 - (1 - rho) ** k) * cert_t.c1 / rho) / cert_t.gamma2
        np.testing.assert_allclose(bound, expected, rtol=1e-12)

    @pytest.mark.slow
    @settings(max_examples=15)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 3),
           radius=st.floats(1.02, 3.0))
    def test_unstable_loops_raise(self, seed, N, n, radius):
        with pytest.raises(mjls.InfeasibleError) as info:
            mjls.ubs_analysis(scaled_loop(seed, N, n, radius))
        assert info.value.status != "optimal"

    def test_repr_names_the_time_domain(self):
        cert = mjls.ubs_analysis(scaled_loop(1, 2, 2, 0.5))
        assert "discrete time" in repr(cert) and "per step" in repr(cert)


# -- Propositions 2 and 3 in discrete time -----------------------------------------------------
class TestSynthesisDiscrete:
    @pytest.mark.slow
    @settings(max_examples=15)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 3), m=st.integers(1, 2))
    def test_ssc_stabilises_or_raises(self, seed, N, n, m):
        sys, K = stabilisable_system(seed, N, n, m)
        assert mjls.ms_stability(sys.feedback(K)).stable
        try:
            res = mjls.ssc_synthesis(sys)
        except (mjls.InfeasibleError, mjls.SolverError) as err:
            assert err.status is not None
            return
        assert res.dt is True and res.criterion == "stabilising"
        assert_verified_synthesis(sys, res, mjls.ms_stability)

    @pytest.mark.slow
    @settings(max_examples=15)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 3), m=st.integers(1, 2),
           gamma1=st.floats(0.005, 0.5))
    def test_pgc_decay_per_step_or_raises(self, seed, N, n, m, gamma1):
        sys, _ = stabilisable_system(seed, N, n, m)
        try:
            res = mjls.pgc_synthesis(sys, gamma1, 0.01, 1.0)
        except (mjls.InfeasibleError, mjls.SolverError) as err:
            assert err.status is not None
            return
        assert_verified_synthesis(sys, res, mjls.ms_stability)
        cl = res.closed_loop
        # E V_{k+1} <= (1 - gamma1) E V_k: Qcal_i <= -gamma1 P_i, recomputed here
        for Qi, Pi in zip(qcal(cl.A, res.P, cl.generator, True), res.P, strict=True):
            assert max_eig(Qi + gamma1 * (1 - 1e-6) * Pi) <= 0
        for S in res.S:
            eig = np.linalg.eigvalsh(S)
            assert eig[0] >= 1.0 * (1 - 1e-6) and eig[-1] <= 100.0 * (1 + 1e-6)
        gamma4 = max(np.linalg.norm(B @ F @ D) for B, F, D in
                     zip(sys.B, res.F, sys.noise, strict=True))
        assert res.gamma4 == pytest.approx(gamma4, rel=1e-9)
        assert res.proven_bound >= res.exact * (1 - 1e-9)

    def test_output_feedback_structure(self):
        # the sampled double integrator, one mode blind to the distance
        sys = mjls.discretize(mjls.MarkovJumpSystem(
            [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
            [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])]), 0.1)
        res = mjls.ssc_synthesis(sys)
        assert_verified_synthesis(sys, res, mjls.ms_stability)
        assert abs(res.gains[0][0, 0]) <= 1e-8 * np.abs(res.gains[0]).max()

    def test_robust_over_transition_matrices(self):
        sys, _ = stabilisable_system(11, 2, 2, 1)
        P0 = np.asarray(sys.generator)
        other = np.array([[0.5, 0.5], [0.5, 0.5]])
        res = mjls.ssc_synthesis(sys, generators=[other])
        assert len(res.generators) == 2 and max(res.vertex_abscissae) < 0
        rng = np.random.default_rng(2)
        for w in rng.uniform(0, 1, 20):
            inner = res.closed_loop.with_generator(w * P0 + (1 - w) * other)
            assert mjls.ms_stability(inner).stable
            assert_certifies(inner, res.P)

    def test_infeasible_decay_raises(self):
        sys, _ = stabilisable_system(4, 2, 2, 1)
        with pytest.raises(mjls.InfeasibleError):
            # P_i between I and 1.0001 I leaves no room for a decay of 99 % per step
            mjls.pgc_synthesis(sys, 0.99, 1.0, 1.0001)


# -- the sampled ACC model --------------------------------------------------------------------
class TestSampledACC:
    H = 0.05  # the study's sample period (run_study's default)

    def test_discrete_pgc_on_the_sampled_plant(self):
        from mjls.acc import acc_system
        from mjls.acc.sampled import sampled_closed_loop, sampled_plant

        plant = sampled_plant(acc_system(), self.H)
        gamma1 = 1 - np.exp(-0.8 * self.H)  # the paper's 0.8 / s as a decay per step
        res = mjls.pgc_synthesis(plant, gamma1, 0.1, 1.0)
        assert res.dt == self.H
        assert_verified_synthesis(plant, res, mjls.ms_stability)
        loop = sampled_closed_loop(acc_system(), res.gains, self.H)
        assert mjls.ms_stability(loop).stable
        assert float(np.trace(mjls.steady_state_moment(loop))) == pytest.approx(
            res.exact, rel=1e-8)
        assert res.decay_rate >= gamma1 * (1 - 1e-6)
        sweep = mjls.pgc_sweep(plant, [gamma1 / 4, gamma1], 0.1, 1.0)
        assert [r["feasible"] for r in sweep.table] == [True, True]
        np.testing.assert_allclose(np.stack(sweep.results[1].gains), np.stack(res.gains),
                                   atol=1e-6)
