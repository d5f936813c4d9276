"""Tests of mjls.estimation: sampling a continuous-time MJLS and the mode-aware Kalman filter."""

import numpy as np
import pytest
import scipy.signal
from conftest import requires

import mjls
from mjls.estimation import _van_loan

ACC_C = [np.diag([0.0, 1.0]), np.eye(2)]
ACC_D = [np.eye(2), np.diag([0.05, 0.5])]
ACC_Q = [[-4.0, 4.0], [0.5, -0.5]]


def acc_like(process_noise=((0.0,), (0.5,))):
    """The ACC model with a process noise (leader acceleration as white noise)."""
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], ACC_C, ACC_Q, noise=ACC_D,
        process_noise=np.array(process_noise), disturbance=[[0], [-1]])


def sample_cov_tolerance(Sigma, n_samples, z=4.5):
    """z standard errors of the entries of a sample covariance of Gaussian data.

    Var(S_ij) = (Sigma_ii Sigma_jj + Sigma_ij^2) / n for the sample covariance of n
    independent Gaussian vectors.
    """
    d = np.diag(Sigma)
    return z * np.sqrt((np.outer(d, d) + Sigma**2) / n_samples)


# -- discretisation ----------------------------------------------------------------------------
def test_sampled_dynamics_are_the_zero_order_hold_of_scipy():
    """Phi and Gamma agree with scipy.signal.cont2discrete (ZOH), an independent formula."""
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    E = np.array([[1.0], [0.3]])
    sys = mjls.MarkovJumpSystem(A, B, np.eye(2), [[0.0]], disturbance=E)
    dsys = mjls.discretize(sys, 0.3)
    Ad, BEd, *_ = scipy.signal.cont2discrete((A, np.hstack([B, E]), np.eye(2),
                                              np.zeros((2, 2))), 0.3, method="zoh")
    np.testing.assert_allclose(dsys.A[0], Ad, atol=1e-13)
    np.testing.assert_allclose(dsys.B[0], BEd[:, :1], atol=1e-13)
    np.testing.assert_allclose(dsys.disturbance[0], BEd[:, 1:], atol=1e-13)
    assert dsys.dt == 0.3


def test_sampled_chain_is_the_matrix_exponential_of_the_generator():
    """Two states: P_01(h) = q01 / (q01 + q10) (1 - exp(-(q01 + q10) h)) in closed form."""
    dsys = mjls.discretize(acc_like(), 0.2)
    q01, q10 = 4.0, 0.5
    p01 = q01 / (q01 + q10) * (1 - np.exp(-(q01 + q10) * 0.2))
    p10 = q10 / (q01 + q10) * (1 - np.exp(-(q01 + q10) * 0.2))
    np.testing.assert_allclose(dsys.generator, [[1 - p01, p01], [p10, 1 - p10]], atol=1e-14)


@pytest.mark.slow
def test_process_noise_covariance_against_a_fine_step_simulation():
    """The Van Loan covariance equals the spread of x(h) from x(0) = 0 under fine Euler steps.

    20 000 paths of the SDE dx = A x dt + G dw over one period h = 0.5 with 1 000
    Euler-Maruyama steps: the scheme's bias is O(|A| h / 1000), about 1e-3 relative, thirty
    times below the statistical tolerance (4.5 standard errors of a sample covariance).
    """
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    G = np.array([[0.3, 0.0], [1.0, 0.4]])
    h, steps, n_paths = 0.5, 1000, 20_000
    sys = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[0.0]], process_noise=G)
    dsys = mjls.discretize(sys, h)
    Qd = dsys.process_noise[0] @ dsys.process_noise[0].T
    rng = np.random.default_rng(20240611)
    dt = h / steps
    x = np.zeros((n_paths, 2))
    for _ in range(steps):
        x = x + dt * x @ A.T + np.sqrt(dt) * rng.standard_normal((n_paths, 2)) @ G.T
    S = np.cov(x.T)
    assert np.all(np.abs(S - Qd) <= sample_cov_tolerance(Qd, n_paths))


def test_van_loan_integral_matches_a_quadrature():
    """int_0^h e^{As} GG^T e^{A^T s} ds by the Van Loan exponential and by quadrature."""
    import scipy.integrate
    import scipy.linalg

    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    GGT = np.array([[0.09, 0.3], [0.3, 1.16]])
    h = 0.7
    _, _, Qd = _van_loan(A, np.zeros((2, 1)), GGT, h)

    def integrand(s):
        F = scipy.linalg.expm(A * s)
        return (F @ GGT @ F.T).ravel()

    quad, _ = scipy.integrate.quad_vec(integrand, 0.0, h, epsabs=1e-13, epsrel=1e-13)
    np.testing.assert_allclose(Qd, quad.reshape(2, 2), atol=1e-12)


def test_white_measurement_noise_is_the_period_average_of_white_noise():
    """(1/h) int_0^h D dw over fine steps has covariance D D^T / h, what discretize gives.

    Against the 'sampled' convention the factor is 1/h (here 20): both are checked.
    """
    D = np.array([[0.05, 0.0], [0.2, 0.5]])
    h, steps, n_paths = 0.05, 50, 20_000
    sys = mjls.MarkovJumpSystem(np.zeros((2, 2)), np.zeros((2, 1)), np.eye(2), [[0.0]],
                                noise=D)
    R_white = mjls.discretize(sys, h).noise[0] @ mjls.discretize(sys, h).noise[0].T
    R_sampled = (mjls.discretize(sys, h, measurement="sampled").noise[0]
                 @ mjls.discretize(sys, h, measurement="sampled").noise[0].T)
    np.testing.assert_allclose(R_white, D @ D.T / h, rtol=1e-14)
    np.testing.assert_allclose(R_sampled, D @ D.T, rtol=1e-14)
    rng = np.random.default_rng(7)
    dt = h / steps
    increments = np.sqrt(dt) * rng.standard_normal((steps, n_paths, 2))
    average = increments.sum(axis=0) @ D.T / h
    S = np.cov(average.T)
    assert np.all(np.abs(S - R_white) <= sample_cov_tolerance(R_white, n_paths))


def test_discretize_rejects_bad_input():
    sys = acc_like()
    with pytest.raises(ValueError, match="sample_period"):
        mjls.discretize(sys, 0.0)
    with pytest.raises(ValueError, match="measurement"):
        mjls.discretize(sys, 0.1, measurement="pointwise")
    with pytest.raises(ValueError, match="continuous-time"):
        mjls.discretize(mjls.discretize(sys, 0.1), 0.1)
    with pytest.raises(ValueError, match="MarkovJumpSystem"):
        mjls.discretize("acc", 0.1)


# -- which channels the update reads -------------------------------------------------------
def test_blind_uncorrelated_channel_is_dropped_and_correlated_one_kept():
    assert [c.tolist() for c in mjls.informative_channels(acc_like())] == [[1], [0, 1]]
    correlated = mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], ACC_C, ACC_Q,
        noise=[np.array([[1.0, 0.0], [0.6, 0.8]]), ACC_D[1]])
    assert [c.tolist() for c in mjls.informative_channels(correlated)] == [[0, 1], [0, 1]]


@requires("filterpy")
def test_dropping_a_blind_channel_is_the_exact_update():
    """The update without the blind channel equals filterpy's update with all channels."""
    from filterpy.kalman import KalmanFilter

    dsys = mjls.discretize(acc_like(), 0.05)
    P0 = np.array([[2.0, 0.3], [0.3, 0.5]])
    x0 = np.array([-1.0, 0.4])
    y = np.array([3.7, -0.2])
    ours = mjls.ModeKalmanFilter(dsys, x0, P0)
    ours.update(y, mode=0)
    full = KalmanFilter(dim_x=2, dim_z=2)
    full.x, full.P = x0.reshape(2, 1), P0.copy()
    full.update(y.reshape(2, 1), R=dsys.noise[0] @ dsys.noise[0].T, H=dsys.C[0])
    np.testing.assert_allclose(ours.x, full.x[:, 0], atol=1e-14)
    np.testing.assert_allclose(ours.P, full.P, atol=1e-14)


@requires("filterpy")
def test_value_in_a_blind_channel_is_never_read():
    """A misdetection may report anything on the distance channel (here NaN or 1e6)."""
    dsys = mjls.discretize(acc_like(), 0.05)
    estimates = []
    for junk in (0.0, 1e6, np.nan):
        kf = mjls.ModeKalmanFilter(dsys, [1.0, 2.0], np.eye(2))
        kf.update([junk, 0.5], mode=0)
        estimates.append((kf.x, kf.P))
    for x, P in estimates[1:]:
        np.testing.assert_array_equal(x, estimates[0][0])
        np.testing.assert_array_equal(P, estimates[0][1])
    bank = mjls.BatchKalmanFilter(dsys, 2, [1.0, 2.0], np.eye(2))
    bank.update(np.array([[np.nan, 0.5], [1e6, 0.5]]), np.array([0, 0]))
    np.testing.assert_array_equal(bank.x[0], estimates[0][0])
    np.testing.assert_array_equal(bank.x[1], estimates[0][0])


def test_noise_free_informative_channel_is_rejected():
    sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], ACC_C, ACC_Q,
                                noise=[np.eye(2), np.diag([0.0, 0.5])])
    with pytest.raises(ValueError, match=r"noise\[1\].*positive definite"):
        mjls.BatchKalmanFilter(mjls.discretize(sys, 0.1), 3)


# -- filterpy is the reference; the vectorised filter must equal it ---------------------------
def _random_jump_system(seed):
    """Two modes with different dynamics, one with a blind and one with a correlated channel."""
    rng = np.random.default_rng(seed)
    A = [rng.normal(size=(3, 3)) * 0.5 for _ in range(2)]
    B = [rng.normal(size=(3, 1)) for _ in range(2)]
    C0 = rng.normal(size=(2, 3))
    C0[0] = 0.0
    C = [C0, rng.normal(size=(2, 3))]
    D = [np.diag(rng.uniform(0.2, 1.0, 2)), np.tril(rng.uniform(0.2, 1.0, (2, 2)))]
    G = [rng.normal(size=(3, 2)) * 0.3 for _ in range(2)]
    E = [rng.normal(size=(3, 1)) for _ in range(2)]
    return mjls.MarkovJumpSystem(A, B, C, [[-1.0, 1.0], [2.0, -2.0]], noise=D,
                                 process_noise=G, disturbance=E)


@requires("filterpy")
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_filter_equals_filterpy_step_by_step(seed):
    """Same data, same modes: estimates and covariances agree to 1e-10 at every step."""
    dsys = mjls.discretize(_random_jump_system(seed), 0.1)
    rng = np.random.default_rng(100 + seed)
    n_paths, steps = 6, 60
    x0 = rng.normal(size=(n_paths, 3))
    P0 = np.diag([2.0, 1.0, 0.5])
    bank = mjls.BatchKalmanFilter(dsys, n_paths, x0, P0)
    singles = [mjls.ModeKalmanFilter(dsys, x0[k], P0) for k in range(n_paths)]
    for _ in range(steps):
        y = rng.normal(size=(n_paths, 2)) * 3
        mode = rng.integers(0, 2, n_paths)
        u = rng.normal(size=(n_paths, 1))
        d = rng.normal(size=1)
        bank.update(y, mode)
        bank.predict(mode, u, d)
        for k, kf in enumerate(singles):
            kf.update(y[k], int(mode[k]))
            kf.predict(int(mode[k]), u[k], d)
            np.testing.assert_allclose(bank.x[k], kf.x, rtol=0, atol=1e-10)
            np.testing.assert_allclose(bank.P[k], kf.P, rtol=0, atol=1e-10)


def test_batch_filter_rejects_bad_input():
    bank = mjls.BatchKalmanFilter(mjls.discretize(acc_like(), 0.1), 3)
    with pytest.raises(ValueError, match="mode"):
        bank.update(np.zeros((3, 2)), np.array([0, 1]))
    with pytest.raises(ValueError, match="mode"):
        bank.update(np.zeros((3, 2)), np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="y must have shape"):
        bank.update(np.zeros((3, 3)), np.array([0, 1, 1]))
    with pytest.raises(ValueError, match="finite"):
        bank.update(np.full((3, 2), np.nan), np.array([0, 1, 1]))
    with pytest.raises(ValueError, match="u must have shape"):
        bank.predict(np.array([0, 1, 1]), u=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="discrete-time"):
        mjls.BatchKalmanFilter(acc_like(), 3)
    with pytest.raises(ValueError, match="n_paths"):
        mjls.BatchKalmanFilter(mjls.discretize(acc_like(), 0.1), 0)
    with pytest.raises(ValueError, match="initial_cov"):
        mjls.BatchKalmanFilter(mjls.discretize(acc_like(), 0.1), 2,
                               initial_cov=[[1.0, 0.0], [0.0, -1.0]])


# -- the filter against the simulator's measurements ---------------------------------------------
class _Silent(mjls.Controller):
    """u = 0: only there to make the simulator deliver the corrupted measurements."""

    def __call__(self, t, y, mode):
        return np.zeros((y.shape[0], 1))


def test_filter_is_consistent_with_the_simulated_white_measurements():
    """On paths of the continuous-time simulator, the error covariance is the filter's P.

    For the exact sampled model the Kalman error given the modes is N(0, P_k), so the
    normalised error e^T P^{-1} e is chi-square with n = 2 degrees of freedom (mean 2,
    variance 4) and the sample mean of e is 0; both are checked at the last sample with 4.5
    standard errors for 1 000 paths.  A mismatch of the measurement convention ('sampled'
    noise would be 20 times too small) or of the discretisation breaks it.
    """
    sys = acc_like()
    h, n_paths = 0.05, 1000
    t = np.arange(0, 41) * h
    x0 = np.array([-5.0, -4.0])
    P0 = np.diag([1.0, 0.25])
    # Prior means drawn around the true initial state, so that the initial error is N(0, P0).
    prior = x0 + np.random.default_rng(5).multivariate_normal(np.zeros(2), P0, size=n_paths)
    res = mjls.simulate(sys, t, x0, None, n_paths=n_paths, rng=11, controller=_Silent(h))
    bank = mjls.BatchKalmanFilter(mjls.discretize(sys, h), n_paths, prior, P0)
    for k in range(t.size - 1):
        bank.update(res.outputs[:, :, k], res.modes[:, k])
        bank.predict(res.modes[:, k], res.inputs[:, :, k])
    bank.update(res.outputs[:, :, -1], res.modes[:, -1])
    e = res.states[:, :, -1] - bank.x
    nees = np.einsum("si,sij,sj->s", e, np.linalg.inv(bank.P), e)
    assert abs(nees.mean() - 2.0) <= 4.5 * np.sqrt(4.0 / n_paths)
    se = np.sqrt(bank.P.mean(axis=0).diagonal() / n_paths)
    assert np.all(np.abs(e.mean(axis=0)) <= 4.5 * se)
