"""Mean-square analysis on hostile but valid systems: right to the stated tolerance, or a
clear error.  Every reference here is computed independently of mjls's solvers (closed
forms, 50-digit arithmetic, detailed balance, control.lyap)."""

import control
import mpmath
import numpy as np
import pytest
import scipy.linalg
from _systems import rate_matrix
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls
from mjls import _lyapunov, _markov
from mjls.riccati import lqr


def one_state(a, Q, dt=0):
    return mjls.MarkovJumpSystem([[[x]] for x in a], np.zeros((1, 1)), 1.0, Q, dt=dt)


def exact_one_state_abscissa(a, Q):
    """Abscissa of diag(2 a) + Q^T in 50-digit arithmetic (the operator for n = 1)."""
    with mpmath.workdps(50):
        M = mpmath.matrix(np.asarray(Q, float).T.tolist())
        for i, ai in enumerate(a):
            M[i, i] += 2 * mpmath.mpf(ai)
        return float(max(mpmath.re(e) for e in mpmath.eig(M, left=False, right=False)))


def assert_within_stated(res, exact):
    slack = 1e-12 * abs(exact)
    assert abs(res.abscissa - exact) <= res.tolerance + slack, (res, exact)
    if res.certified:
        assert res.stable == (exact < 0)


def kronecker_spectrum(A, Q, discrete):
    """Extreme eigenvalue of the operator's Kronecker matrix, built here from its definition."""
    n, eye = A[0].shape[0], np.eye(A[0].shape[0])
    if discrete:
        M = np.kron(np.asarray(Q).T, np.eye(n * n)) @ scipy.linalg.block_diag(
            *[np.kron(a, a) for a in A])
        return float(np.abs(np.linalg.eigvals(M)).max())
    M = scipy.linalg.block_diag(*[np.kron(a, eye) + np.kron(eye, a) for a in A])
    M = M + np.kron(np.asarray(Q).T, np.eye(n * n))
    return float(np.linalg.eigvals(M).real.max())


# -- regressions of the examples ---------------------------------------------------------------
def nonnormal_loop():
    n = 31
    A = -np.eye(n)
    A[0, 0] = A[1, 1] = -1e-3
    A[0, 1] = 1e4
    return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), [[0.0]])


@pytest.mark.parametrize("method", ["auto", "arnoldi", "dense"])
def test_nonnormal_loop_is_certified_stable_with_the_right_abscissa(method):
    res = mjls.ms_stability(nonnormal_loop(), method=method)
    assert res.stable and res.certified
    assert_within_stated(res, -2e-3)
    assert res.tolerance <= 1e-2 * 2e-3


@pytest.mark.parametrize("rate", [1e-10, 1e-5, 1.0, 1e5, 1e10])
def test_fast_and_slow_switching_abscissa_to_relative_tolerance(rate):
    res = mjls.ms_stability(one_state([-1e-6, -1e-6], [[-rate, rate], [rate, -rate]]))
    assert res.stable and res.certified
    assert abs(res.abscissa + 2e-6) <= res.tolerance
    assert res.tolerance <= _lyapunov.ABSCISSA_RTOL * 2e-6 * 1.001


@pytest.mark.parametrize("rate", [1e-10, 1e-3, 1.0, 1e4, 1e10])
def test_fast_switching_between_different_modes(rate):
    a, Q = [-1e-6, -3e-6], [[-rate, rate], [2 * rate, -2 * rate]]
    exact = exact_one_state_abscissa(a, Q)
    res = mjls.ms_stability(one_state(a, Q))
    assert res.certified and res.stable
    assert_within_stated(res, exact)
    assert res.tolerance <= _lyapunov.ABSCISSA_RTOL * abs(exact) * 1.001


def test_h2_norm_of_a_huge_output_is_finite_and_exact():
    A = np.array([[-1.0, 1.0], [0.0, -2.0]])
    W = np.array([[0.0], [1.0]])
    cl = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), [[1e200, 0.0]], [[0.0]], process_noise=W)
    reference = control.norm(control.ss(A, W, [[1.0, 0.0]], 0), 2)
    assert mjls.h2_norm(cl) == pytest.approx(1e200 * reference, rel=1e-10)


def test_h2_norm_beyond_the_float_range_raises():
    cl = mjls.MarkovJumpSystem(-1.0, np.zeros((1, 0)), 1e200, [[0.0]], process_noise=1e200)
    with pytest.raises(OverflowError, match="floating-point range"):
        mjls.h2_norm(cl)


def test_h2_norm_of_an_unstable_loop_is_inf():
    cl = mjls.MarkovJumpSystem(0.5, np.zeros((1, 0)), 1.0, [[0.0]], process_noise=1.0)
    assert mjls.h2_norm(cl) == np.inf


def test_rare_but_reachable_mode_has_a_unique_stationary_distribution():
    sys = one_state([-1.0, -2.0], [[-1e-10, 1e-10], [1e-10, -1e-10]])
    np.testing.assert_allclose(sys.stationary_distribution(), [0.5, 0.5], rtol=1e-14)


def test_tiny_stationary_probabilities_are_accurate():
    # Birth-death chain: pi_{k+1} / pi_k = q_{k,k+1} / q_{k+1,k} (detailed balance).
    Q = np.array([[-1.0, 1.0, 0.0], [1e-10, -2e-10, 1e-10], [0.0, 1e10, -1e10]])
    pi = one_state([-1.0] * 3, Q).stationary_distribution()
    ratios = np.array([1.0, 1e10, 1e-20])
    expected = np.cumprod(ratios) / np.cumprod(ratios).sum()
    np.testing.assert_allclose(pi, expected, rtol=1e-14)


def test_several_closed_classes_are_named():
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, np.zeros((3, 3)), mode_names=["a", "b", "c"])
    match = r"3 closed communicating classes \({'a'}, {'b'}, {'c'}\)"
    with pytest.raises(ValueError, match=match):
        sys.stationary_distribution()


def test_transient_modes_get_probability_zero():
    Q = [[-1.0, 1.0, 0.0], [0.0, -2.0, 2.0], [0.0, 3.0, -3.0]]
    np.testing.assert_allclose(one_state([-1.0] * 3, Q).stationary_distribution(),
                               [0.0, 0.6, 0.4], rtol=1e-14)


def test_discrete_chain_with_rare_mode():
    P = [[1 - 1e-12, 1e-12], [1e-12, 1 - 1e-12]]
    pi = one_state([0.5, 0.5], P, dt=True).stationary_distribution()
    np.testing.assert_allclose(pi, [0.5, 0.5], rtol=1e-14)


@pytest.mark.parametrize("value", ["no", 1, 0, None, "True"])
def test_per_mode_must_be_a_bool(value):
    with pytest.raises(ValueError, match="per_mode must be True or False"):
        mjls.steady_state_moment(one_state([-1.0], [[0.0]]), per_mode=value)


@pytest.mark.parametrize("value", [1, "Dense", None])
def test_method_must_be_a_listed_string(value):
    sys = one_state([-1.0], [[0.0]])
    with pytest.raises(ValueError, match="method must be one of"):
        mjls.ms_stability(sys, method=value)
    with pytest.raises(ValueError, match="method must be one of"):
        mjls.steady_state_moment(sys, method=value)


def test_steady_state_refuses_an_unstable_loop_without_an_eigenvalue_test(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("the certificate should have decided")

    monkeypatch.setattr(mjls.moments, "ms_stability", forbidden)
    with pytest.raises(ValueError, match="not mean-square stable"):
        mjls.steady_state_moment(one_state([1.0, -1.0], [[-1.0, 1.0], [1.0, -1.0]]))
    X = mjls.steady_state_moment(mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]],
                                                       process_noise=1.0))
    np.testing.assert_allclose(X, [[0.5]], rtol=1e-14)


# -- the faster paths give the same results ------------------------------------------------------
def random_stable(n, N, seed=0):
    rng = np.random.default_rng(seed)
    A = [rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n) for _ in range(N)]
    Q = rate_matrix(rng, N)
    G = [rng.standard_normal((n, 2)) for _ in range(N)]
    return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), Q, process_noise=G)


@pytest.mark.parametrize(("n", "N"), [(3, 2), (10, 2), (12, 3)])
def test_steady_state_matches_a_plain_kronecker_solve_to_1e_12(n, N):
    sys = random_stable(n, N)
    I = np.eye(n)
    M = (scipy.linalg.block_diag(*[np.kron(a, I) + np.kron(I, a) for a in sys.A])
         + np.kron(sys.generator.T, np.eye(n * n)))
    pi = sys.stationary_distribution()
    R = pi[:, None, None] * np.array([G @ G.T for G in sys.process_noise])
    plain = np.linalg.solve(M, -R.reshape(-1)).reshape(N, n, n).sum(axis=0)
    for method in ("dense", "iterative"):
        got = mjls.steady_state_moment(sys, method=method)
        rtol = 1e-12 if method == "dense" else 1e-10   # GMRES stops at STEADY_RTOL
        np.testing.assert_allclose(got, plain, rtol=rtol, atol=rtol * np.abs(plain).max())


def test_one_blas_thread_gives_the_same_moments(monkeypatch):
    sys = random_stable(12, 3)
    one = mjls.steady_state_moment(sys, method="iterative")
    verdict = mjls.ms_stability(sys, method="arnoldi")
    monkeypatch.setattr(_lyapunov, "KRYLOV_BLAS_THREADS", None)
    np.testing.assert_allclose(mjls.steady_state_moment(sys, method="iterative"), one,
                               rtol=1e-12)
    assert mjls.ms_stability(sys, method="arnoldi").abscissa == pytest.approx(
        verdict.abscissa, rel=1e-12)


def _stabilises_by_cost_solve(prob, K):
    """The former start-up test: an accurate cost solve checked as a Lyapunov certificate.

    Y solves the cost equation with unit stage weight; u = K x is mean-square stable if
    Y_i > 0 and the loop's adjoint moment operator at Y is < 0 in every mode.
    """
    from mjls.riccati import _newton, _problem

    Y = _newton._cost_solve(prob, K, np.broadcast_to(np.eye(prob.n), (prob.N, prob.n, prob.n)), 5)
    if not np.all(np.isfinite(Y)):
        return False
    eig_y = np.linalg.eigvalsh(Y)
    eig_m = np.linalg.eigvalsh(mjls._linalg.sym(prob.lyapunov(Y, K)))
    return bool(eig_y.min() > _problem.WEIGHT_RTOL * np.abs(eig_y).max()
                and eig_m.max() < -_problem.WEIGHT_RTOL * np.abs(eig_m).max())


@pytest.mark.parametrize("dt", [0, True])
def test_lqr_startup_tests_agree(monkeypatch, dt):
    rng = np.random.default_rng(3)
    n, N = 6, 3
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) + (0.1 if not dt else 0.0) * np.eye(n)
    if dt:
        chain = rng.uniform(0.5, 2.0, (N, N))
        chain /= chain.sum(axis=1, keepdims=True)
        A = 1.1 * A
    else:
        chain = rng.uniform(0.5, 2.0, (N, N))
        np.fill_diagonal(chain, 0.0)
        np.fill_diagonal(chain, -chain.sum(axis=1))
    sys = mjls.MarkovJumpSystem(list(A), list(rng.standard_normal((N, n, 2))), np.eye(n),
                                chain, dt=dt)
    new = lqr(sys, np.eye(n), np.eye(2))
    monkeypatch.setattr(mjls.riccati._startup, "_stabilises", _stabilises_by_cost_solve)
    old = lqr(sys, np.eye(n), np.eye(2))
    for Kn, Ko in zip(new.gains, old.gains, strict=True):
        np.testing.assert_allclose(Kn, Ko, rtol=1e-9, atol=1e-12)


# -- properties ------------------------------------------------------------------------------
rates = st.floats(-10, 10).map(lambda e: 10.0**e)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-3, 1), min_size=2, max_size=3), st.data())
def test_one_state_abscissa_over_twenty_decades_of_rates(log_a, data):
    N = len(log_a)
    a = [-(10.0**e) if k % 2 == 0 else -(10.0**e) * 0.5 for k, e in enumerate(log_a)]
    Q = np.array([[data.draw(rates) if i != j else 0.0 for j in range(N)] for i in range(N)])
    np.fill_diagonal(Q, -Q.sum(axis=1))
    exact = exact_one_state_abscissa(a, Q)
    res = mjls.ms_stability(one_state(a, Q))
    assert_within_stated(res, exact)
    assert res.certified and res.stable
    assert res.tolerance <= _lyapunov.ABSCISSA_RTOL * abs(exact) * 1.001


def triangular_loop(seed, log_ratio, log_gap, N):
    """Every mode the same upper-triangular A; returns the system and its exact abscissa.

    The operator's abscissa is exactly 2 max(diag A) whatever the chain (its eigenvalues
    are those of A (+) A plus Q's).
    """
    n = 13 if N > 1 else 18
    rng = np.random.default_rng(seed)
    diag = -rng.uniform(0.5, 2.0, n)
    diag[0] = -(10.0**log_gap) if rng.random() < 0.8 else 10.0**log_gap
    A = np.diag(diag) + np.triu(rng.standard_normal((n, n)), 1) * 10.0**log_ratio / n
    Q = rate_matrix(rng, N)
    return mjls.MarkovJumpSystem([A] * N, np.zeros((n, 1)), np.eye(n), Q), 2 * diag.max()


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0, 8), st.floats(-2, 1), st.integers(1, 3))
def test_nonnormal_loops_above_the_dense_threshold(seed, log_ratio, log_gap, N):
    sys, exact = triangular_loop(seed, log_ratio, log_gap, N)
    assert sys.nmodes * sys.nstates**2 > _lyapunov.DENSE_LIMIT
    # Matrix-free alone: right within the stated tolerance, whose width non-normality can
    # make large (shifted solves near the abscissa stall), and a certified verdict.
    res = mjls.ms_stability(sys, method="arnoldi")
    assert res.method == "arnoldi"
    assert_within_stated(res, exact)
    if log_ratio <= 2:
        assert res.certified
    # "auto" answers matrix-free, or densely when the matrix-free bracket is not tight.
    auto = mjls.ms_stability(sys)
    assert_within_stated(auto, exact)
    if auto.method == "dense":
        assert res.tolerance > _lyapunov.PERRON_RTOL * abs(res.abscissa)
    if log_ratio <= 2:
        assert auto.certified and auto.tolerance <= 1e-3 * abs(exact)


def test_dense_test_of_a_nearly_rank_one_perron_vector_is_tight():
    # Off-diagonal entries a hundred times the diagonal: the Perron eigenvector is rank one
    # with entries over seven orders of magnitude and the operator's eigenvalue condition
    # about 1e14, so without a Perron-vector scaling no shifted solve within 0.06 of the
    # abscissa passed its residual test and the dense bracket stayed 0.58 wide.
    sys, exact = triangular_loop(0, 2.0, 0.0, 2)
    res = mjls.ms_stability(sys, method="dense")
    assert res.method == "dense"
    assert_within_stated(res, exact)
    assert res.certified and res.stable
    assert res.tolerance <= _lyapunov.ABSCISSA_RTOL * abs(exact) * 1.001


@settings(max_examples=40, deadline=None)
@given(st.lists(rates, min_size=2, max_size=6), st.lists(rates, min_size=5, max_size=5),
       st.booleans())
def test_birth_death_stationary_distribution_by_detailed_balance(up, down, discrete):
    N = len(up)
    Q = np.zeros((N, N))
    for k in range(N - 1):
        Q[k, k + 1], Q[k + 1, k] = up[k], down[k]
    if discrete:
        Q = Q / (2 * max(Q.sum(axis=1).max(), 1.0))
        np.fill_diagonal(Q, 1 - Q.sum(axis=1))
    else:
        np.fill_diagonal(Q, -Q.sum(axis=1))
    ratios = np.ones(N)
    for k in range(N - 1):
        ratios[k + 1] = Q[k, k + 1] / Q[k + 1, k]
    log_pi = np.cumsum(np.log(ratios))
    expected = np.exp(log_pi - log_pi.max())
    expected /= expected.sum()
    pi = _markov.stationary_distribution(Q)
    keep = expected > 1e-300
    np.testing.assert_allclose(pi[keep], expected[keep], rtol=1e-12)


def test_discrete_value_iteration_agrees_with_newton(monkeypatch):
    rng = np.random.default_rng(5)
    n, N = 8, 3
    A = 1.05 * rng.standard_normal((N, n, n)) / np.sqrt(n)
    chain = rng.uniform(0.5, 2.0, (N, N))
    chain /= chain.sum(axis=1, keepdims=True)
    sys = mjls.MarkovJumpSystem(list(A), list(rng.standard_normal((N, n, 2))), np.eye(n),
                                chain, dt=True)
    fast = lqr(sys, np.eye(n), np.eye(2))
    monkeypatch.setattr(mjls.riccati._solver, "DISCRETE_METHOD", "newton")
    slow = lqr(sys, np.eye(n), np.eye(2))
    assert (fast.iteration, slow.iteration) == ("value iteration", "newton")
    for a, b in zip(fast.P + fast.gains, slow.P + slow.gains, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11 * np.abs(b).max())


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5), st.integers(1, 4), st.booleans(),
       st.floats(-1, 1))
def test_perron_certificate_brackets_the_kronecker_spectrum(seed, n, N, discrete, shift):
    # The fast path's bracket comes from the Perron vector alone (no shifted solve); it
    # must contain the extreme eigenvalue of an independently built Kronecker matrix.
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) + shift * np.eye(n)
    Q = rng.exponential(1.0, (N, N))
    if discrete:
        Q /= Q.sum(axis=1, keepdims=True)
    else:
        np.fill_diagonal(Q, 0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
    exact = kronecker_spectrum(A, Q, discrete)
    lo, hi, _, tight, below = _lyapunov.certified_spectrum(A, Q, discrete, True,
                                                           1.0 if discrete else 0.0)
    slack = 1e-12 * max(abs(exact), 1.0)
    assert lo - slack <= exact <= hi + slack
    if tight:
        assert hi - lo <= 2 * _lyapunov.ABSCISSA_RTOL * max(abs(exact), 1e-12) * 1.01
    threshold = 1.0 if discrete else 0.0
    if below and abs(exact - threshold) > 1e-9:
        assert below == (1 if exact < threshold else -1)


def test_fast_switching_above_the_dense_threshold_is_answered_densely():
    # Same diagonal in both modes, different strictly upper parts: the operator is block
    # triangular and its abscissa is exactly 2 max(diag) whatever the rates, while rates of
    # 1e10 swamp the mode-coordinate certificates in rounding.
    n, rng = 13, np.random.default_rng(5)
    diag = -rng.uniform(0.5, 2.0, n)
    A = [np.diag(diag) + 0.3 * np.triu(rng.standard_normal((n, n)), 1) for _ in range(2)]
    sys = mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n),
                                [[-1e10, 1e10], [3e10, -3e10]])
    assert 2 * n * n > _lyapunov.DENSE_LIMIT
    res = mjls.ms_stability(sys)
    assert res.method == "dense" and res.certified and res.stable
    assert_within_stated(res, 2 * diag.max())
    assert res.tolerance <= _lyapunov.ABSCISSA_RTOL * 2 * abs(diag.max()) * 1.001
