"""Mode-dependent optimal LQ control (coupled Riccati equations) and the H2 norm.

Claims: one mode is python-control's LQR; identical modes are one mode; the coupled
Riccati equations hold to 1e-9 (residual recomputed here); the cost matrices are the exact
cost of the returned gains and no nearby gain does better; the average cost under process
noise is the squared H2 norm of the weighted output (two dual formulas); the H2 norm is the
stationary output power seen by Monte Carlo; QuantEcon's LQMarkov agrees where its
recursion is the Bellman equation; a system that cannot be stabilised raises.
"""

import control
import numpy as np
import pytest
import scipy.linalg
from _systems import rate_matrix, transition_matrix
from conftest import requires
from hypothesis import given
from hypothesis import strategies as st

import mjls

ACC_A, ACC_B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
ACC_Q_LOW = np.array([[-4.0, 4.0], [0.5, -0.5]])
K_PGC = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]


def assert_close(actual, desired, rel):
    """Entrywise agreement relative to the largest entry (a norm-wise relative error)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    err = np.abs(actual - desired).max()
    assert err <= rel * np.abs(desired).max(), f"max error {err:.3g} relative to " \
        f"{np.abs(desired).max():.3g}"


# -- random instances --------------------------------------------------------------------------
def random_weights(rng, n, m, N, cross=True):
    """Per-mode (Q, R, N) with a positive definite joint weight [[Q, N], [N^T, R]]."""
    Qs, Rs, Ns = [], [], []
    for _ in range(N):
        L = rng.standard_normal((n + m, n + m))
        J = L @ L.T / (n + m) + 0.1 * np.eye(n + m)
        Qs.append(J[:n, :n])
        Rs.append(J[n:, n:])
        Ns.append(J[:n, n:] if cross else np.zeros((n, m)))
    return Qs, Rs, Ns


def random_chain(rng, N, discrete):
    return transition_matrix(rng, N) if discrete else rate_matrix(rng, N)


def stabilisable_system(rng, n, m, N, discrete, G=None):
    """A_i = F_i - B_i K_i with F_i strongly stable: u = K_i x stabilises by construction.

    The A_i themselves are arbitrary (typically unstable); F_i = -2 I + S_i with |S_i| <= 1
    in continuous time (mean-square abscissa <= -2), |F_i| <= 0.8 in discrete time.
    """
    A, B = [], []
    for _ in range(N):
        Bi = rng.standard_normal((n, m))
        Ki = rng.standard_normal((m, n))
        S = rng.standard_normal((n, n))
        if discrete:
            F = 0.8 * S / np.linalg.norm(S, 2)
        else:
            F = -2.0 * np.eye(n) + S / np.linalg.norm(S, 2)
        A.append(F - Bi @ Ki)
        B.append(Bi)
    return mjls.MarkovJumpSystem(A, B, np.eye(n), random_chain(rng, N, discrete),
                                 process_noise=G, dt=True if discrete else 0)


def riccati_residual(sys, res, Q, R, N, beta=1.0):
    """Largest |residual| of the coupled Riccati equations, relative to max |P_i|."""
    P = np.stack(res.P)
    out = []
    for i in range(sys.nmodes):
        A, B = sys.A[i], sys.B[i]
        if sys.isctime():
            coupled = sum(sys.generator[i, j] * P[j] for j in range(sys.nmodes))
            F = B.T @ P[i] + N[i].T
            r = A.T @ P[i] + P[i] @ A + coupled + Q[i] - F.T @ np.linalg.solve(R[i], F)
        else:
            E = beta * sum(sys.generator[i, j] * P[j] for j in range(sys.nmodes))
            F = B.T @ E @ A + N[i].T
            H = R[i] + B.T @ E @ B
            r = Q[i] + A.T @ E @ A - F.T @ np.linalg.solve(H, F) - P[i]
        out.append(np.abs(r).max())
    return max(out) / np.abs(P).max()


def policy_cost(sys, K, Q, R, N, beta=1.0):
    """Cost matrices of u = K_i x from a Kronecker solve (column-major vec) written here."""
    n, nm = sys.nstates, sys.nmodes
    blocks = np.zeros((nm * n * n, nm * n * n))
    rhs = []
    for i in range(nm):
        Acl = sys.A[i] + sys.B[i] @ K[i]
        W = Q[i] + K[i].T @ R[i] @ K[i] + N[i] @ K[i] + K[i].T @ N[i].T
        rhs.append(W.reshape(-1, order="F"))
        rows = slice(i * n * n, (i + 1) * n * n)
        for j in range(nm):
            cols = slice(j * n * n, (j + 1) * n * n)
            if sys.isctime():
                # vec(Acl^T P + P Acl) = (I (x) Acl^T + Acl^T (x) I) vec P
                blocks[rows, cols] = sys.generator[i, j] * np.eye(n * n)
                if i == j:
                    blocks[rows, cols] += np.kron(np.eye(n), Acl.T) + np.kron(Acl.T, np.eye(n))
            else:
                blocks[rows, cols] = -beta * sys.generator[i, j] * np.kron(Acl.T, Acl.T)
                if i == j:
                    blocks[rows, cols] += np.eye(n * n)
    sign = -1.0 if sys.isctime() else 1.0
    vec = np.linalg.solve(blocks, sign * np.concatenate(rhs))
    return np.stack([vec[i * n * n:(i + 1) * n * n].reshape(n, n, order="F")
                     for i in range(nm)])


# -- one mode is python-control ------------------------------------------------------------------
class TestOneMode:
    @pytest.mark.parametrize("seed", range(5))
    def test_continuous_time_is_control_lqr(self, seed):
        rng = np.random.default_rng(seed)
        n, m = 3, 2
        A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
        (Q,), (R,), (N,) = random_weights(rng, n, m, 1)
        K_ref, S_ref, _ = control.lqr(A, B, Q, R, N)
        res = mjls.lqr(mjls.MarkovJumpSystem(A, B, np.eye(n), [[0.0]]), Q, R, N)
        # control.lqr returns K for u = -K x; mjls returns K for u = +K x.
        assert_close(res.gains[0], -K_ref, 1e-9)
        assert_close(res.P[0], S_ref, 1e-9)

    @pytest.mark.parametrize("seed", range(5))
    def test_discrete_time_is_control_dlqr(self, seed):
        rng = np.random.default_rng(100 + seed)
        n, m = 3, 2
        A, B = 1.2 * rng.standard_normal((n, n)) / np.sqrt(n), rng.standard_normal((n, m))
        (Q,), (R,), (N,) = random_weights(rng, n, m, 1)
        K_ref, S_ref, _ = control.dlqr(A, B, Q, R, N)
        res = mjls.lqr(mjls.MarkovJumpSystem(A, B, np.eye(n), [[1.0]], dt=True), Q, R, N)
        assert_close(res.gains[0], -K_ref, 1e-9)
        assert_close(res.P[0], S_ref, 1e-9)

    def test_discount_is_dlqr_of_the_scaled_system(self):
        rng = np.random.default_rng(7)
        A, B = 1.5 * rng.standard_normal((2, 2)), rng.standard_normal((2, 1))
        (Q,), (R,), (N,) = random_weights(rng, 2, 1, 1)
        beta = 0.8
        root = np.sqrt(beta)
        # With x~_k = beta^(k/2) x_k and u~_k = beta^(k/2) u_k the discounted cost is the
        # undiscounted cost of x~+ = sqrt(beta) (A x~ + B u~), with the same Q, R and N.
        K_ref, S_ref, _ = control.dlqr(root * A, root * B, Q, R, N)
        res = mjls.lqr(mjls.MarkovJumpSystem(A, B, np.eye(2), [[1.0]], dt=True), Q, R, N,
                       discount=beta)
        assert_close(res.gains[0], -K_ref, 1e-9)
        assert_close(res.P[0], S_ref, 1e-9)
        assert res.discount == beta

    def test_unstable_open_loop_with_zero_state_weight(self):
        # Q = 0: the stabilising solution mirrors the unstable pole (P = 2a for b = r = 1).
        res = mjls.lqr(mjls.MarkovJumpSystem(1.5, 1.0, 1.0, [[0.0]]), 0.0, 1.0)
        assert res.P[0][0, 0] == pytest.approx(3.0, rel=1e-10)
        assert res.gains[0][0, 0] == pytest.approx(-3.0, rel=1e-10)
        assert res.stability.stable

    def test_zero_state_weight_with_switching(self):
        # Q = 0 makes P = 0, K = 0 a solution of the coupled equations, but the open loop
        # (two stable modes, destabilised by fast switching) is not mean-square stable: the
        # stabilising solution is the one returned, and it is not zero.
        A0 = np.array([[-1.0, 10.0], [0.0, -1.0]])
        A1 = np.array([[-1.0, 0.0], [10.0, -1.0]])
        sys = mjls.MarkovJumpSystem([A0, A1], np.eye(2), np.eye(2),
                                    [[-50.0, 50.0], [50.0, -50.0]])
        assert not mjls.ms_stability(sys).stable
        res = mjls.lqr(sys, np.zeros((2, 2)), np.eye(2))
        assert res.stability.stable and res.residual < 1e-9
        assert min(np.abs(Pi).max() for Pi in res.P) > 1e-3
        single = mjls.lqr(mjls.MarkovJumpSystem(1.5, 1.0, 1.0, [[-2.0, 2.0], [2.0, -2.0]]),
                          0.0, 1.0)
        for Pi in single.P:
            assert Pi[0, 0] == pytest.approx(3.0, rel=1e-10)


# -- identical modes ------------------------------------------------------------------------------
@pytest.mark.slow
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), st.booleans())
def test_identical_modes_give_the_single_mode_answer(seed, N, discrete):
    rng = np.random.default_rng(seed)
    one = stabilisable_system(rng, 2, 1, 1, discrete)
    (Q,), (R,), (Nw,) = random_weights(rng, 2, 1, 1)
    single = mjls.lqr(one, Q, R, Nw)
    chain = random_chain(rng, N, discrete)
    many = mjls.MarkovJumpSystem(one.A[0], one.B[0], np.eye(2), chain, dt=one.dt)
    res = mjls.lqr(many, Q, R, Nw)
    for Pi, Ki in zip(res.P, res.gains, strict=True):
        assert_close(Pi, single.P[0], 1e-9)
        assert_close(Ki, single.gains[0], 1e-9)


# -- the coupled equations, optimality ------------------------------------------------------------
@pytest.mark.slow
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(1, 4), st.booleans())
def test_coupled_riccati_residual_below_1e_9(seed, N, n, discrete):
    rng = np.random.default_rng(seed)
    m = max(1, n - 1)
    sys = stabilisable_system(rng, n, m, N, discrete)
    Q, R, Nw = random_weights(rng, n, m, N)
    beta = 0.9 if discrete else 1.0
    res = mjls.lqr(sys, Q, R, Nw, discount=beta)
    assert res.residual < 1e-9
    assert riccati_residual(sys, res, Q, R, Nw, beta) < 1e-9
    assert all(np.linalg.eigvalsh(Pi).min() > -1e-10 * np.abs(Pi).max() for Pi in res.P)
    assert res.stability.stable
    assert res.startup_iterations >= 1
    assert res.iterations >= 1 or (discrete and res.iteration == "value iteration")


@pytest.mark.parametrize("discrete", [False, True])
def test_cost_matrices_are_the_cost_of_the_gains_and_no_nearby_gain_is_cheaper(discrete):
    rng = np.random.default_rng(11 if discrete else 12)
    n, m, N = 3, 2, 3
    sys = stabilisable_system(rng, n, m, N, discrete)
    Q, R, Nw = random_weights(rng, n, m, N)
    res = mjls.lqr(sys, Q, R, Nw)
    K = np.stack(res.gains)
    P = policy_cost(sys, K, Q, R, Nw)
    assert_close(np.stack(res.P), P, 1e-9)
    for _ in range(5):
        other = policy_cost(sys, K + 1e-2 * rng.standard_normal(K.shape), Q, R, Nw)
        # Optimal for every initial state and mode: P(K + dK) - P(K) is >= 0 in each mode.
        gap = np.linalg.eigvalsh(other - P)
        assert gap.min() > -1e-10 * np.abs(P).max()
        assert gap.max() > 0


@pytest.mark.parametrize("discrete", [False, True])
def test_average_cost_is_the_squared_h2_norm_of_the_weighted_output(discrete):
    # Dual formulas: the stationary power of z = L [x; u] (moments, mjls.h2_norm) and
    # sum_i pi_i tr(G_i^T P_i G_i) (continuous) or sum_i pi_i tr(G_i^T E_i(P) G_i)
    # (discrete) from the Riccati solution.
    rng = np.random.default_rng(21 if discrete else 22)
    n, m, N = 3, 1, 2
    G = [rng.standard_normal((n, 2)) for _ in range(N)]
    sys = stabilisable_system(rng, n, m, N, discrete, G=G)
    Q, R, Nw = random_weights(rng, n, m, N)
    res = mjls.lqr(sys, Q, R, Nw)
    out = [scipy.linalg.cholesky(np.block([[Q[i], Nw[i]], [Nw[i].T, R[i]]]))
           @ np.vstack([np.eye(n), res.gains[i]]) for i in range(N)]
    h2 = mjls.h2_norm(res.closed_loop, output=out)
    pi = sys.stationary_distribution()
    P = np.stack(res.P)
    if discrete:
        P = np.einsum("ij,jab->iab", sys.generator, P)
    average = sum(pi[i] * np.trace(G[i].T @ P[i] @ G[i]) for i in range(N))
    assert h2**2 == pytest.approx(average, rel=1e-9)


@pytest.mark.slow
def test_discounted_cost_matches_monte_carlo():
    # E sum_k beta^k (x'Qx + u'Ru + 2x'Nu) from x0 in mode 0, paths written here with the
    # timing x_{k+1} = A_{r_k} x_k + B_{r_k} u_k, u_k = K_{r_k} x_k.
    rng = np.random.default_rng(31)
    n, m, N, beta = 2, 1, 2, 0.9
    sys = stabilisable_system(rng, n, m, N, True)
    Q, R, Nw = random_weights(rng, n, m, N)
    res = mjls.lqr(sys, Q, R, Nw, discount=beta)
    x0 = np.array([1.0, -1.0])
    n_paths, steps = 20000, 250   # beta^250 < 1e-11: truncation far below the interval
    A, B, K = np.stack(sys.A), np.stack(sys.B), np.stack(res.gains)
    W = np.stack([Q[i] + K[i].T @ R[i] @ K[i] + Nw[i] @ K[i] + K[i].T @ Nw[i].T
                  for i in range(N)])
    cum = np.cumsum(sys.generator, axis=1)
    x = np.tile(x0, (n_paths, 1))
    r = np.zeros(n_paths, dtype=int)
    total = np.zeros(n_paths)
    for k in range(steps):
        total += beta**k * np.einsum("pa,pab,pb->p", x, W[r], x)
        x = np.einsum("pab,pb->pa", A[r] + B[r] @ K[r], x)
        r = np.minimum((rng.random(n_paths)[:, None] > cum[r]).sum(axis=1), N - 1)
    exact = res.cost(x0, 0)
    assert exact == pytest.approx(x0 @ res.P[0] @ x0)
    assert abs(total.mean() - exact) <= 4 * total.std(ddof=1) / np.sqrt(n_paths)


# -- the closed loop ------------------------------------------------------------------------------
class TestClosedLoop:
    def test_acc_ideal_perception(self):
        # The ACC model with the state and the mode known: both modes share A and B, so
        # the mode-dependent optimum is the single-mode LQR in each mode.
        sys = mjls.MarkovJumpSystem(ACC_A, ACC_B, [np.diag([0.0, 1.0]), np.eye(2)], ACC_Q_LOW,
                                    noise=[np.eye(2), np.diag([0.05, 0.5])],
                                    disturbance=[[0.0], [-1.0]])
        Qx, Ru = np.diag([1.0, 0.5]), 0.2
        res = mjls.lqr(sys, Qx, Ru)
        K_ref, _, _ = control.lqr(ACC_A, ACC_B, Qx, Ru)
        for Ki in res.gains:
            np.testing.assert_allclose(Ki, -K_ref, rtol=1e-9)
        cl = res.closed_loop
        np.testing.assert_allclose(cl.A[0], ACC_A - ACC_B @ K_ref, rtol=1e-9)
        np.testing.assert_array_equal(cl.disturbance[1], [[0.0], [-1.0]])
        assert cl.process_noise[0].shape == (2, 0)   # no measurement noise on the true state
        assert mjls.ms_stability(cl).stable

    def test_feedback_is_the_same_loop_when_c_is_the_identity(self):
        rng = np.random.default_rng(41)
        sys = stabilisable_system(rng, 3, 2, 2, False, G=[np.eye(3), np.eye(3)])
        res = mjls.lqr(sys, np.eye(3), np.eye(2))
        a, b = sys.feedback(res.gains), res.closed_loop
        for i in range(2):
            np.testing.assert_allclose(a.A[i], b.A[i])
            np.testing.assert_allclose(a.process_noise[i][:, -3:], b.process_noise[i])

    def test_closed_loop_checks_sizes(self):
        res = mjls.lqr(mjls.MarkovJumpSystem(ACC_A, ACC_B, np.eye(2), ACC_Q_LOW), np.eye(2), 1)
        with pytest.raises(ValueError, match="2 modes, 2 states and 1 inputs"):
            res.close(mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[0.0]]))


# -- not stabilisable, bad input ------------------------------------------------------------------
class TestErrors:
    def test_uncontrollable_unstable_mode(self):
        # Mode 0 has no input and A_0 + q_00/2 = 0.5 > 0: not stabilisable.
        sys = mjls.MarkovJumpSystem([[[1.0]], [[1.0]]], [[[0.0]], [[1.0]]], 1.0,
                                    [[-1.0, 1.0], [1.0, -1.0]])
        with pytest.raises(mjls.InfeasibleError, match=r"mode 0.*not mean-square stabilis"):
            mjls.lqr(sys, 1.0, 1.0)

    def test_stable_modes_destabilised_by_switching(self):
        # No input at all, and fast switching between two stable modes whose average
        # [[-1, 5], [5, -1]] is unstable: every decoupled equation is solvable, the
        # coupled problem is not.  The exact test agrees that the open loop is unstable.
        A0 = np.array([[-1.0, 10.0], [0.0, -1.0]])
        A1 = np.array([[-1.0, 0.0], [10.0, -1.0]])
        sys = mjls.MarkovJumpSystem([A0, A1], np.zeros((2, 1)), np.eye(2),
                                    [[-50.0, 50.0], [50.0, -50.0]])
        assert not mjls.ms_stability(sys).stable
        with pytest.raises(mjls.InfeasibleError, match="not mean-square stabilisable"):
            mjls.lqr(sys, np.eye(2), 1.0, maxiter=30)

    def test_discrete_not_stabilisable(self):
        sys = mjls.MarkovJumpSystem([[[2.0]], [[0.5]]], [[[0.0]], [[1.0]]], 1.0,
                                    [[0.9, 0.1], [0.5, 0.5]], dt=True)
        with pytest.raises(mjls.InfeasibleError, match="not mean-square stabilisable"):
            mjls.lqr(sys, 1.0, 1.0)

    @pytest.mark.parametrize(("kwargs", "match"), [
        ({"Q": np.ones((3, 3))}, r"Q must have shape \(2, 2\)"),
        ({"Q": [[1.0, 1.0], [0.0, 1.0]]}, "Q must be symmetric"),
        ({"R": 0.0}, "R must be positive definite"),
        ({"R": [[[1.0]], [[-1.0]]]}, "R must be positive definite.*mode 1"),
        ({"N": [[5.0], [0.0]]}, r"joint weight \[\[Q, N\], \[N\^T, R\]\] must be positive "
                                "semidefinite"),
        ({"N": np.ones((1, 2))}, r"N must have shape \(2, 1\)"),
        ({"Q": [np.eye(2)] * 3}, "sequence of 2 matrices"),
        ({"discount": 0.9}, "discount must be 1 for a continuous-time system"),
        ({"tol": 0.0}, "tol must be finite and > 0"),
        ({"maxiter": 0}, "maxiter must be a positive integer"),
    ])
    def test_bad_arguments(self, kwargs, match):
        sys = mjls.MarkovJumpSystem(ACC_A, ACC_B, np.eye(2), ACC_Q_LOW)
        args = {"Q": np.eye(2), "R": 1.0, **kwargs}
        with pytest.raises(ValueError, match=match):
            mjls.lqr(sys, **args)

    def test_bad_discount_in_discrete_time(self):
        sys = mjls.MarkovJumpSystem(ACC_A, ACC_B, np.eye(2), [[0.5, 0.5], [0.5, 0.5]], dt=1)
        for beta in (0.0, 1.5, np.nan):
            with pytest.raises(ValueError, match="discount"):
                mjls.lqr(sys, np.eye(2), 1.0, discount=beta)

    def test_not_a_system(self):
        with pytest.raises(ValueError, match="sys must be a MarkovJumpSystem"):
            mjls.lqr(control.ss(ACC_A, ACC_B, np.eye(2), 0), np.eye(2), 1.0)


# -- H2 norm --------------------------------------------------------------------------------------
class TestH2Norm:
    @pytest.mark.parametrize("dt", [0, True])
    def test_one_mode_is_control_norm(self, dt):
        A = np.array([[-0.5, 1.0], [-1.0, -0.8]]) if dt == 0 else np.array([[0.5, 0.4],
                                                                             [-0.3, 0.6]])
        W, C = np.array([[1.0, 0.0], [0.3, 0.5]]), np.array([[1.0, 2.0]])
        cl = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), C, [[1.0 if dt else 0.0]],
                                   process_noise=W, dt=dt)
        ref = control.norm(control.ss(A, W, C, np.zeros((1, 2)), dt=dt), 2)
        assert mjls.h2_norm(cl) == pytest.approx(ref, rel=1e-10)

    def test_output_argument_overrides_c(self):
        cl = mjls.MarkovJumpSystem(-1.0, 0.0, 5.0, [[0.0]], process_noise=1.0)
        # E x^2 = 1/2 for dx = -x dt + dw.
        assert mjls.h2_norm(cl, output=[[1.0]]) == pytest.approx(np.sqrt(0.5), rel=1e-12)
        assert mjls.h2_norm(cl) == pytest.approx(5 * np.sqrt(0.5), rel=1e-12)
        with pytest.raises(ValueError, match=r"output must have shape \(\*, 1\)"):
            mjls.h2_norm(cl, output=np.ones((1, 2)))
        with pytest.raises(ValueError, match="cl must be a MarkovJumpSystem"):
            mjls.h2_norm(control.ss(-1, 1, 1, 0))

    def test_unstable_loop_has_infinite_norm(self):
        cl = mjls.MarkovJumpSystem([[[1.0]], [[-3.0]]], 0.0, 1.0, [[-1.0, 1.0], [1.0, -1.0]],
                                   process_noise=1.0)
        assert not mjls.ms_stability(cl).stable
        assert mjls.h2_norm(cl) == np.inf

    def test_acc_pgc_loop_reference_value(self):
        sys = mjls.MarkovJumpSystem(ACC_A, ACC_B, [np.diag([0.0, 1.0]), np.eye(2)], ACC_Q_LOW,
                                    noise=[np.eye(2), np.diag([0.05, 0.5])])
        cl = sys.feedback(K_PGC)
        assert mjls.h2_norm(cl, output=np.eye(2)) ** 2 == pytest.approx(0.5455, abs=5e-4)

    @pytest.mark.parametrize("dt", [0, True])
    def test_equals_monte_carlo_within_its_confidence_interval(self, dt):
        if dt == 0:
            sys = mjls.MarkovJumpSystem(ACC_A, ACC_B, [np.diag([0.0, 1.0]), np.eye(2)],
                                        ACC_Q_LOW, noise=[np.eye(2), np.diag([0.05, 0.5])])
            cl = sys.feedback(K_PGC)
            horizon = 12.0      # abscissa -1.69: the transient is below e^-20 of the value
        else:
            rng = np.random.default_rng(51)
            G = [rng.standard_normal((2, 2)) for _ in range(2)]
            sys = stabilisable_system(rng, 2, 1, 2, True, G=G)
            cl = mjls.lqr(sys, np.eye(2), 1.0).closed_loop
            horizon = 60
        out = [np.array([[1.0, 0.5]]), np.array([[0.0, 2.0]])]
        h2 = mjls.h2_norm(cl, output=out)
        # Precondition, exact: from x0 = 0 and the stationary mode distribution, E|z|^2 at
        # the horizon is the stationary value up to a gap far below the Monte Carlo error.
        X = mjls.moment_response(cl, [0.0, horizon], np.zeros(2)).second_moment[:, :, -1]
        assert np.trace(X) == pytest.approx(np.trace(mjls.steady_state_moment(cl)), rel=1e-8)
        n_paths = 10000
        sim = mjls.simulate(cl, [0.0, horizon], np.zeros(2), None, n_paths=n_paths, rng=2024)
        x, r = sim.states[:, :, -1], sim.modes[:, -1]
        z2 = np.array([float(np.sum((out[ri] @ xi) ** 2)) for xi, ri in zip(x, r,
                                                                             strict=True)])
        # Independent paths: a 4-sigma interval of the sample mean (false alarm ~6e-5).
        half = 4 * z2.std(ddof=1) / np.sqrt(n_paths)
        assert abs(z2.mean() - h2**2) <= half
        assert half < 0.1 * h2**2      # the interval is informative


# -- QuantEcon's LQMarkov ------------------------------------------------------------------------
def quantecon_instance(seed, chain):
    """A random discounted discrete-time problem in mjls and in QuantEcon notation.

    QuantEcon (quantecon.LQMarkov, read in its source): minimise
    E sum_t beta^t (x' R_s x + u' Q_s u + 2 u' N_s x) subject to
    x_{t+1} = A_{s_t} x_t + B_{s_t} u_t + C_{s_t} w_{t+1}, policy u = -F_s x, value
    x' P_s x + d_s.  So its R is mjls's Q (state weight), its Q is mjls's R (input weight),
    its N (k x n) is the transpose of mjls's N (n x m), F = -K, and P is P.  Both discount
    from t = 0 and let the mode at time t select A, B and the stage cost.
    """
    rng = np.random.default_rng(seed)
    n, m, N = 3, 2, chain.shape[0]
    sys = stabilisable_system(rng, n, m, N, True)
    sys = sys.with_generator(chain)
    Q, R, Nw = random_weights(rng, n, m, N)
    beta = 0.9
    return sys, Q, R, Nw, beta


@requires("quantecon")
class TestQuantEcon:
    @pytest.mark.slow
    @pytest.mark.parametrize("seed", range(4))
    def test_agrees_when_the_next_mode_is_determined(self, seed):
        # With a deterministic chain (a cyclic permutation here) QuantEcon's fixed point is
        # the Bellman equation of the problem; it iterates from P = I to an absolute change
        # of 1e-10 per sweep, which limits agreement to about 1e-9.
        import quantecon as qe

        chain = np.roll(np.eye(3), 1, axis=1)
        sys, Q, R, Nw, beta = quantecon_instance(seed, chain)
        res = mjls.lqr(sys, Q, R, Nw, discount=beta)
        lq = qe.LQMarkov(chain, R, Q, list(sys.A), list(sys.B),
                         Ns=[Ni.T for Ni in Nw], beta=beta)
        Ps, _, Fs = lq.stationary_values(max_iter=100000)
        assert_close(np.stack(res.P), Ps, 1e-8)
        assert_close(np.stack(res.gains), -Fs, 1e-8)

    @pytest.mark.slow
    @pytest.mark.parametrize("seed", range(3))
    def test_general_chain_quantecon_averages_the_minimum_over_the_next_mode(self, seed):
        # For a chain that is not deterministic QuantEcon 0.11 (solve_discrete_riccati_system)
        # iterates P_i = R_i + sum_j p_ij min_u [...](P_j), a minimum taken after the next
        # mode is known, instead of P_i = R_i + min_u [...](sum_j p_ij P_j).  Its policies F
        # are then computed with the correct formula from those P.  Checked here: mjls's P
        # is the exact cost of mjls's gains (so a value of the problem), QuantEcon's policy
        # costs at least as much in every mode, and QuantEcon's P is the fixed point of the
        # recursion written above (so the two differ by the formula, not by accuracy).
        import quantecon as qe

        rng = np.random.default_rng(1000 + seed)
        chain = random_chain(rng, 3, True)
        sys, Q, R, Nw, beta = quantecon_instance(seed, chain)
        res = mjls.lqr(sys, Q, R, Nw, discount=beta)
        lq = qe.LQMarkov(chain, R, Q, list(sys.A), list(sys.B),
                         Ns=[Ni.T for Ni in Nw], beta=beta)
        Ps, _, Fs = lq.stationary_values(max_iter=100000)
        ours = policy_cost(sys, np.stack(res.gains), Q, R, Nw, beta)
        assert_close(np.stack(res.P), ours, 1e-9)
        theirs = policy_cost(sys, -Fs, Q, R, Nw, beta)
        assert np.linalg.eigvalsh(theirs - ours).min() > -1e-10 * np.abs(ours).max()
        anticipative = []
        for i in range(3):
            A, B = sys.A[i], sys.B[i]
            total = Q[i].copy()
            for j in range(3):
                F = beta * B.T @ Ps[j] @ A + Nw[i].T
                H = R[i] + beta * B.T @ Ps[j] @ B
                total += chain[i, j] * (beta * A.T @ Ps[j] @ A - F.T @ np.linalg.solve(H, F))
            anticipative.append(total)
        assert_close(np.stack(anticipative), Ps, 1e-8)
        assert np.abs(Ps - np.stack(res.P)).max() > 1e-4 * np.abs(Ps).max()
