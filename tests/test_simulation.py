"""Monte Carlo engine: exact sampling, controller loops, reproducibility, results and plots.

Statistical tests are seeded, and their tolerances come from the sample: a Monte Carlo
estimate must lie within z standard errors of the exact value, with z chosen so that the
whole family of comparisons in a test fails by chance with probability at most 1e-3
(Bonferroni).  Standard errors are estimated from the same sample (for covariances, from its
fourth moments).
"""

import concurrent.futures

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from conftest import requires
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls
from mjls._linalg import psd_factor
from mjls.simulation import PATHS_PER_STREAM
from mjls.simulation.chain import generate_jumps
from mjls.simulation.flow import Flow
from mjls.simulation.streams import Block

K_REF = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]
X0 = np.array([-5.0, -4.0])
FAMILY_ALPHA = 1e-3


def acc_open(Q=((-4.0, 4.0), (0.5, -0.5))):
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], np.array(Q),
        noise=[np.eye(2), np.diag([0.05, 0.5])], disturbance=[[0], [-1]],
        mode_names=["misdetected", "detected"], states=["gap error", "relative speed"],
        name="acc")


def z_limit(comparisons: int) -> float:
    """Two-sided normal quantile keeping the family-wise false alarm rate at FAMILY_ALPHA."""
    return float(scipy.stats.norm.isf(FAMILY_ALPHA / (2 * comparisons)))


def mean_z(samples, exact):
    """|sample mean - exact| in standard errors; samples (n_paths, k)."""
    se = samples.std(axis=0, ddof=1) / np.sqrt(samples.shape[0])
    return np.abs(samples.mean(axis=0) - exact) / se


def cov_z(samples, exact):
    """|sample covariance - exact| in standard errors, upper triangle; samples (n_paths, k)."""
    dev = samples - samples.mean(axis=0)
    i, j = np.triu_indices(samples.shape[1])
    prods = dev[:, i] * dev[:, j]
    se = prods.std(axis=0, ddof=1) / np.sqrt(samples.shape[0])
    return np.abs(prods.mean(axis=0) - exact[i, j]) / se


def check_moments(states, exact, idx):
    """Mean and covariance of the sample at time indices idx against a MomentResponse."""
    n = states.shape[1]
    z = z_limit(len(idx) * (n + n * (n + 1) // 2))
    for k in idx:
        assert np.all(mean_z(states[:, :, k], exact.mean[:, k]) < z), k
        assert np.all(cov_z(states[:, :, k], exact.cov[:, :, k]) < z), k


# -- exactness against the moment equations -------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("with_disturbance", [False, True])
def test_acc_loop_moments_match_moment_response(with_disturbance):
    cl = acc_open().feedback(K_REF)
    t = np.linspace(0.0, 4.0, 41)
    d = np.sin(t)[None, :] if with_disturbance else None
    res = mjls.simulate(cl, t, X0, 1, n_paths=4000, rng=11, disturbance=d)
    exact = mjls.moment_response(cl, t, X0, 1, disturbance=d)
    check_moments(res.states, exact, [5, 10, 20, 40])
    p = exact.mode_probabilities[:, 1:]
    se = np.sqrt(p * (1 - p) / res.n_paths)
    assert np.all(np.abs(res.mode_probabilities[:, 1:] - p) < z_limit(p.size) * se)


def test_sin_disturbance_moves_the_mean_as_predicted():
    # The disturbance's effect on the mean is large against the Monte Carlo error, so
    # this separates "disturbance applied correctly" from "disturbance ignored".
    cl = acc_open().feedback(K_REF)
    t = np.linspace(0.0, 4.0, 41)
    d = np.sin(t)[None, :]
    res = mjls.simulate(cl, t, X0, 1, n_paths=1000, rng=3, disturbance=d)
    with_d = mjls.moment_response(cl, t, X0, 1, disturbance=d).mean[:, -1]
    without = mjls.moment_response(cl, t, X0, 1).mean[:, -1]
    se = res.std[:, -1] / np.sqrt(1000)
    assert np.all(np.abs(res.mean[:, -1] - with_d) < 5 * se)
    assert np.any(np.abs(res.mean[:, -1] - without) > 10 * se)
    np.testing.assert_array_equal(res.disturbance, d)


def test_many_jumps_inside_each_step_are_integrated_exactly():
    # Grid step 1 against mean holding times of 0.3-0.5: almost every step holds several
    # jumps, so the composition of the pieces (state, noise and disturbance terms) is what
    # is tested.  Mode 1 has no noise and faster decay, so errors in any piece show.
    sys = mjls.MarkovJumpSystem([[[-0.5]], [[-2.0]]], 0.0, 1.0, [[-2.0, 2.0], [3.0, -3.0]],
                                process_noise=[[[1.0]], [[0.0]]],
                                disturbance=[[[1.0]], [[-2.0]]])
    t = np.arange(4.0)
    d = np.array([[1.0, -1.0, 0.5, 0.0]])
    res = mjls.simulate(sys, t, [1.0], 0, n_paths=20000, rng=31, disturbance=d)
    exact = mjls.moment_response(sys, t, [1.0], 0, disturbance=d)
    check_moments(res.states, exact, [1, 2, 3])


class UnitInput(mjls.Controller):
    def __call__(self, t, y, mode):
        return np.ones((y.shape[0], 1))


def test_held_input_is_integrated_exactly_across_jumps():
    # u = 1 held over steps of 1 s while B jumps between 1 and 3: the state is the
    # integral of B_r(t), whose exact moments are those of the same system driven by the
    # known input d = 1 through E = B.
    B = [[[1.0]], [[3.0]]]
    sys = mjls.MarkovJumpSystem(0.0, B, 1.0, [[-2.0, 2.0], [3.0, -3.0]])
    t = np.arange(4.0)
    res = mjls.simulate(sys, t, [0.0], 0, n_paths=20000, rng=32, controller=UnitInput(1.0))
    driven = mjls.MarkovJumpSystem(0.0, np.zeros((1, 1)), 1.0, [[-2.0, 2.0], [3.0, -3.0]],
                                   disturbance=B)
    exact = mjls.moment_response(driven, t, [0.0], 0, disturbance=np.ones((1, 4)))
    check_moments(res.states, exact, [1, 2, 3])


def test_defective_dynamics_and_singular_noise_one_exact_step():
    # Double integrator driven by white acceleration noise: A is defective, the noise
    # intensity diag(0, 1) is singular, and Cov x(1) = [[1/3, 1/2], [1/2, 1]] exactly.
    sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], np.zeros((2, 1)), np.eye(2), [[0.0]],
                                process_noise=[[0.0], [1.0]])
    res = mjls.simulate(sys, [0.0, 1.0], [1.0, 0.0], 0, n_paths=4000, rng=5)
    exact_cov = np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    x1 = res.states[:, :, 1]
    z = z_limit(5)
    assert np.all(mean_z(x1, [1.0, 0.0]) < z)
    assert np.all(cov_z(x1, exact_cov) < z)


@pytest.mark.slow
def test_flow_operators_match_closed_forms_for_defective_a():
    A = np.array([[[0.0, 1.0], [0.0, 0.0]], [[-1.0, 2.0], [0.0, -1.0]]])   # both defective
    B = np.array([[[0.0], [1.0]], [[1.0], [1.0]]])
    E = np.zeros((2, 2, 0))
    W = np.array([np.diag([0.0, 1.0]), np.array([[1.0, 0.5], [0.5, 0.25]])])  # singular
    flow = Flow(A, np.concatenate([B, E], axis=2), W, 1, h_max=0.7)
    rng = np.random.default_rng(0)
    lengths = np.concatenate([[0.0, 0.7, 1e-12], rng.uniform(0, 0.7, 40)])
    modes = rng.integers(0, 2, lengths.size)
    maps = flow.maps(modes, lengths)
    Phi, Gam, Sigma = maps.phi, maps.gam, maps.sig
    for k, (i, s) in enumerate(zip(modes, lengths, strict=True)):
        np.testing.assert_allclose(Phi[k], scipy.linalg.expm(A[i] * s), rtol=0, atol=1e-13)
        aug = scipy.linalg.expm(np.block([[A[i], B[i]], [np.zeros((1, 3))]]) * s)
        np.testing.assert_allclose(Gam[k], aug[:2, 2:], rtol=0, atol=1e-13)
        np.testing.assert_allclose(Sigma[k], _sigma_by_quadrature(A[i], W[i], s), rtol=0,
                                   atol=1e-12)
    s = lengths[5]
    double_integrator = np.array([[s**3 / 3, s**2 / 2], [s**2 / 2, s]])
    one = flow.maps(np.array([0]), np.array([s])).sig[0]
    np.testing.assert_allclose(one, double_integrator, rtol=1e-12, atol=1e-15)


def _sigma_by_quadrature(A, W, s):
    """int_0^s e^{Ar} W e^{A^T r} dr by Gauss-Legendre quadrature (the integrand is smooth)."""
    nodes, weights = np.polynomial.legendre.leggauss(30)
    r = 0.5 * s * (nodes + 1)
    out = np.zeros_like(W)
    for ri, wi in zip(r, weights, strict=True):
        F = scipy.linalg.expm(A * ri)
        out += 0.5 * s * wi * F @ W @ F.T
    return out


def test_psd_factor_handles_singular_and_rounding_negative_matrices():
    v = np.array([1.0, 2.0, -1.0])
    S = np.stack([np.outer(v, v), np.zeros((3, 3)), np.diag([1.0, -1e-17, 2.0])])
    L = psd_factor(S)
    target = S.copy()
    target[2] = np.diag([1.0, 0.0, 2.0])
    np.testing.assert_allclose(L @ np.swapaxes(L, 1, 2), target, atol=1e-14)
    assert np.all(np.isfinite(L))


# -- the mode chain -------------------------------------------------------------------------------
def test_holding_times_and_jump_frequencies_match_the_generator():
    Q = np.array([[-3.0, 1.0, 2.0], [0.5, -0.5, 0.0], [4.0, 4.0, -8.0]])
    N, c = 3, 3 * PATHS_PER_STREAM
    root = np.random.SeedSequence(7)
    streams = [Block(root, b, b * PATHS_PER_STREAM, PATHS_PER_STREAM) for b in range(3)]
    rates = -np.diag(Q)
    jump_cum = np.cumsum((Q - np.diag(np.diag(Q))) / rates[:, None], axis=1)
    mode = np.arange(c) % N
    first = np.random.default_rng(1).exponential(1 / rates[mode])
    jp, jt, jfrom, jto = generate_jumps(streams, mode, first, 60.0, rates, jump_cum)
    assert np.all(jt < 60.0) and np.all(np.diff(jt) >= 0)
    order = np.lexsort((jt, jp))
    jp, jt, jfrom, jto = jp[order], jt[order], jfrom[order], jto[order]
    # each path's jumps chain: the mode left is the mode entered at the previous jump
    same = jp[1:] == jp[:-1]
    np.testing.assert_array_equal(jfrom[1:][same], jto[:-1][same])
    np.testing.assert_array_equal(jfrom[~np.r_[False, same]], mode[jp[~np.r_[False, same]]])
    assert np.all(jfrom != jto)
    # Complete sojourns, in mode jto[:-1].  Only those starting before t = 20 are used:
    # near the horizon long sojourns would be cut off (censored) and the rest biased
    # short; from t = 20 a sojourn outlives the horizon with probability below e^-20.
    early = same & (jt[:-1] < 20.0)
    holding = (jt[1:] - jt[:-1])[early]
    sojourn_mode = jto[:-1][early]
    z = z_limit(N + N * N + N)
    for i in range(N):
        h = holding[sojourn_mode == i]
        assert abs(h.mean() - 1 / rates[i]) < z * (1 / rates[i]) / np.sqrt(h.size)
        assert scipy.stats.kstest(h, "expon", args=(0, 1 / rates[i])).pvalue > FAMILY_ALPHA / N
        dest = jto[jfrom == i]
        for j in range(N):
            pij = Q[i, j] / rates[i] if i != j else 0.0
            freq = np.mean(dest == j)
            assert abs(freq - pij) <= z * np.sqrt(max(pij * (1 - pij), 1e-12) / dest.size)


def test_jump_rate_on_the_grid_matches_the_stationary_rate():
    # Mode changes seen on a fine grid, averaged over paths and time, estimate the
    # stationary jump rate sum_i pi_i q_i (a jump and its return inside one grid step are
    # missed with probability O(h), negligible at h = 1e-3 against the tolerance).
    Q = np.array([[-4.0, 4.0], [0.5, -0.5]])
    sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, Q)
    t = np.linspace(0.0, 20.0, 20001)
    res = mjls.simulate(sys, t, [0.0], None, n_paths=200, rng=2)
    changes = np.sum(res.modes[:, 1:] != res.modes[:, :-1], axis=1) / t[-1]
    pi = sys.stationary_distribution()
    rate = float(pi @ -np.diag(Q))
    assert abs(changes.mean() - rate) < z_limit(1) * changes.std(ddof=1) / np.sqrt(200)


# -- deterministic limits against python-control ------------------------------------------------
def test_single_mode_without_noise_equals_initial_response():
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    sys = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[0.0]])
    t = np.linspace(0.0, 5.0, 51)
    res = mjls.simulate(sys, t, [1.0, -1.0], 0, n_paths=3, rng=0)
    ref = control.initial_response(control.ss(A, np.zeros((2, 1)), np.eye(2), 0), t,
                                   [1.0, -1.0])
    for path in range(3):
        np.testing.assert_allclose(res.states[path], ref.states, rtol=1e-12, atol=1e-12)


def test_non_uniform_grid_is_exact_with_jumps_and_noise():
    t = np.cumsum(np.r_[0.0, np.random.default_rng(3).uniform(0.05, 0.6, 12)])
    sys = mjls.MarkovJumpSystem([[[-0.5]], [[-2.0]]], 0.0, 1.0, [[-2.0, 2.0], [3.0, -3.0]],
                                process_noise=[[[1.0]], [[0.3]]])
    res = mjls.simulate(sys, t, [1.0], 0, n_paths=20000, rng=33)
    exact = mjls.moment_response(sys, t, [1.0], 0)
    check_moments(res.states, exact, [2, 6, 12])


def test_sampled_disturbance_is_held_like_a_zero_order_hold():
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    E = np.array([[0.0], [-1.0]])
    sys = mjls.MarkovJumpSystem(A, E, np.eye(2), [[0.0]], disturbance=E)
    h = 0.1
    t = np.arange(41) * h
    d = np.sin(t)[None, :]
    res = mjls.simulate(sys, t, [1.0, 0.0], 0, rng=0, disturbance=d)
    plant = control.c2d(control.ss(A, E, np.eye(2), 0), h, method="zoh")
    ref = control.forced_response(plant, t, d, [1.0, 0.0])
    np.testing.assert_allclose(res.states[0], ref.states, rtol=1e-11, atol=1e-12)


def test_static_gain_controller_is_an_exact_sampled_data_loop():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    K = np.array([[-1.0, -1.5]])
    h = 0.1
    sys = mjls.MarkovJumpSystem(A, B, np.eye(2), [[0.0]])
    t = np.arange(31) * h
    res = mjls.simulate(sys, t, [1.0, 0.0], 0, controller=mjls.StaticGain(K, h), rng=0)
    plant = control.c2d(control.ss(A, B, np.eye(2), 0), h, method="zoh")
    x = np.array([1.0, 0.0])
    for k in range(t.size):
        np.testing.assert_allclose(res.states[0, :, k], x, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(res.inputs[0, :, k], K @ x, rtol=1e-12, atol=1e-13)
        x = (plant.A + plant.B @ K) @ x


@pytest.mark.slow
def test_static_gain_loop_at_small_period_approaches_the_exact_closed_loop():
    # With white measurement noise, u = K y held over h tends to the closed loop of
    # feedback(K); the sampled-data bias is O(h) (about 0.1 % here), far below the
    # Monte Carlo tolerance, so the comparison checks the measurement and hold model.
    sys = acc_open()
    h = 0.002
    t = np.arange(1001) * h
    res = mjls.simulate(sys, t, X0, 1, n_paths=2000, rng=21,
                        controller=mjls.StaticGain(K_REF, h))
    exact = mjls.moment_response(sys.feedback(K_REF), t, X0, 1)
    check_moments(res.states, exact, [250, 500, 1000])


def test_sampled_measurement_is_much_quieter_than_white():
    sys = acc_open()
    h = 0.01
    t = np.arange(101) * h
    kw = dict(n_paths=500, rng=4, controller=mjls.StaticGain(K_REF, h))
    z = z_limit(8)
    for measurement, scale in (("white", 1 / h), ("sampled", 1.0)):
        res = mjls.simulate(sys, t, X0, 1, measurement=measurement, **kw)
        C = np.stack(sys.C)[res.modes]                         # (paths, T, p, n)
        noise = res.outputs - np.einsum("ktpn,knt->kpt", C, res.states)
        for i in range(2):
            Dd = np.stack([np.diag(D @ D.T) for D in sys.noise])[:, i] * scale  # per mode
            for mode in range(2):
                sel = noise[:, i, :][res.modes == mode]
                var = np.mean(sel**2)
                se = np.std(sel**2, ddof=1) / np.sqrt(sel.size)
                assert abs(var - Dd[mode]) < z * se, (measurement, i, mode)


class ModeEcho(mjls.Controller):
    """u = (mode flag, chunk size): lets a test see what the controller was given."""

    def reset(self, n_paths, rng):
        self.n_paths = n_paths

    def __call__(self, t, y, mode):
        return np.stack([mode.astype(float), np.full(mode.size, float(self.n_paths))], 1)


def test_controller_sees_the_mode_flags_and_is_reset_per_chunk():
    sys = mjls.MarkovJumpSystem(-1.0, np.zeros((1, 2)), 1.0, [[-4, 4], [0.5, -0.5]])
    ctrl = ModeEcho(0.1)
    t = np.arange(21) * 0.1
    res = mjls.simulate(sys, t, [1.0], 1, n_paths=300, rng=1, controller=ctrl, chunk_size=100)
    np.testing.assert_array_equal(res.inputs[:, 0, :], res.modes)
    np.testing.assert_array_equal(res.inputs[:, 1, :], 100.0)
    assert not hasattr(ctrl, "n_paths")                      # the user's object is untouched


# -- discrete time -----------------------------------------------------------------------------
def discrete_system():
    P = np.array([[0.7, 0.3], [0.2, 0.8]])
    A = [np.array([[0.9, 0.2], [0.0, 0.7]]), np.array([[1.05, 0.1], [-0.2, 0.8]])]
    G = [np.array([[0.3], [0.1]]), np.array([[0.0, 0.2], [0.4, 0.0]])]
    E = [np.array([[0.0], [1.0]]), np.array([[0.5], [0.0]])]
    return mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), P, dt=0.1,
                                 process_noise=[np.hstack([G[0], np.zeros((2, 1))]), G[1]],
                                 disturbance=E)


def test_discrete_time_moments_match_moment_response():
    sys = discrete_system()
    t = np.arange(31) * 0.1
    d = np.cos(np.arange(31))[None, :]
    res = mjls.simulate(sys, t, [1.0, -1.0], [0.5, 0.5], n_paths=4000, rng=8, disturbance=d)
    exact = mjls.moment_response(sys, t, [1.0, -1.0], [0.5, 0.5], disturbance=d)
    check_moments(res.states, exact, [1, 5, 15, 30])
    p = exact.mode_probabilities                  # from t = 0: the initial draw counts too
    se = np.sqrt(p * (1 - p) / res.n_paths)
    assert np.all(np.abs(res.mode_probabilities - p) < z_limit(p.size) * se)


def test_discrete_time_with_gaps_records_the_same_paths():
    sys = discrete_system()
    full = mjls.simulate(sys, np.arange(21) * 0.1, [1.0, 0.0], 0, n_paths=150, rng=2)
    steps = np.array([0, 3, 4, 11, 20])
    part = mjls.simulate(sys, steps * 0.1, [1.0, 0.0], 0, n_paths=150, rng=2)
    np.testing.assert_array_equal(part.states, full.states[:, :, steps])
    np.testing.assert_array_equal(part.modes, full.modes[:, steps])


def test_discrete_static_gain_loop_equals_closed_loop_recursion():
    sys = mjls.MarkovJumpSystem([[1.0, 0.1], [0.0, 1.0]], [[0.0], [0.1]], np.eye(2),
                                [[0.9, 0.1], [0.3, 0.7]], dt=0.1)
    K = [np.array([[-2.0, -3.0]]), np.array([[-1.0, -1.0]])]
    t = np.arange(16) * 0.1
    res = mjls.simulate(sys, t, [1.0, 1.0], 0, n_paths=20, rng=3,
                        controller=mjls.StaticGain(K, 0.1))
    cl = sys.feedback(K)
    for path in range(20):
        x = np.array([1.0, 1.0])
        for k in range(t.size):
            np.testing.assert_allclose(res.states[path, :, k], x, atol=1e-13)
            x = cl.A[res.modes[path, k]] @ x


# -- reproducibility and scale-out --------------------------------------------------------------
def _noisy_run(**kw):
    cl = acc_open().feedback(K_REF)
    t = np.linspace(0.0, 3.0, 31)
    return mjls.simulate(cl, t, X0, None, n_paths=650, rng=99, disturbance=np.sin(t)[None],
                         events={"close": close_to_leader}, **kw)


def close_to_leader(t, x):
    return x[:, 0] > -0.5


def test_results_do_not_depend_on_chunking():
    one = _noisy_run()
    seven = _noisy_run(chunk_size=PATHS_PER_STREAM)
    for key in ("states", "modes"):
        np.testing.assert_array_equal(getattr(seven, key), getattr(one, key))
    np.testing.assert_array_equal(seven.events["close"], one.events["close"])
    m_one = _noisy_run(return_paths=False)
    m_seven = _noisy_run(return_paths=False, chunk_size=2 * PATHS_PER_STREAM)
    np.testing.assert_array_equal(m_seven.mean, m_one.mean)
    np.testing.assert_array_equal(m_seven.cov(), m_one.cov())
    np.testing.assert_array_equal(m_seven.events["close"], one.events["close"])


@settings(max_examples=15)
@given(st.integers(1, 320), st.integers(1, 3), st.booleans())
def test_any_chunking_gives_the_same_paths(n_paths, blocks_per_chunk, discrete):
    sys = discrete_system() if discrete else acc_open().feedback(K_REF)
    t = np.arange(6) * 0.1
    kw = dict(n_paths=n_paths, rng=n_paths, disturbance=np.ones((1, 6)))
    whole = mjls.simulate(sys, t, [1.0, -1.0], None, **kw)
    parts = mjls.simulate(sys, t, [1.0, -1.0], None, chunk_size=blocks_per_chunk * 100, **kw)
    np.testing.assert_array_equal(parts.states, whole.states)
    np.testing.assert_array_equal(parts.modes, whole.modes)


def test_controller_loop_does_not_depend_on_chunking():
    sys = acc_open()
    t = np.arange(51) * 0.02
    kw = dict(n_paths=350, rng=5, controller=mjls.StaticGain(K_REF, 0.02))
    one = mjls.simulate(sys, t, X0, 1, **kw)
    four = mjls.simulate(sys, t, X0, 1, chunk_size=100, **kw)
    for key in ("states", "outputs", "inputs", "modes"):
        np.testing.assert_array_equal(getattr(four, key), getattr(one, key))


def test_moments_without_paths_equal_those_of_the_paths():
    paths = _noisy_run()
    moments = _noisy_run(return_paths=False)
    assert moments.states is None and moments.modes is None
    np.testing.assert_allclose(moments.mean, paths.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(moments.cov(ddof=1), paths.cov(ddof=1), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(moments.std, paths.std, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(moments.mean_square, paths.mean_square, rtol=1e-12)
    np.testing.assert_array_equal(moments.mode_probabilities, paths.mode_probabilities)
    with pytest.raises(ValueError, match="return_paths=True"):
        moments.quantile(0.5)


def test_same_seed_same_paths_and_streams_are_per_block():
    a = mjls.simulate(acc_open().feedback(K_REF), [0, 0.5, 1], X0, 1, n_paths=250, rng=4)
    b = mjls.simulate(acc_open().feedback(K_REF), [0, 0.5, 1], X0, 1, n_paths=250, rng=4)
    c = mjls.simulate(acc_open().feedback(K_REF), [0, 0.5, 1], X0, 1, n_paths=100, rng=4)
    d = mjls.simulate(acc_open().feedback(K_REF), [0, 0.5, 1], X0, 1, n_paths=250, rng=5)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.states[:100], c.states)    # block 0 is block 0
    assert not np.allclose(a.states[:, :, -1], d.states[:, :, -1])
    gen = np.random.default_rng(0)
    e = mjls.simulate(acc_open().feedback(K_REF), [0, 1], X0, 1, n_paths=5, rng=gen)
    f = mjls.simulate(acc_open().feedback(K_REF), [0, 1], X0, 1, n_paths=5, rng=gen)
    assert not np.allclose(e.states, f.states)                  # a Generator advances


def test_process_pool_gives_the_serial_result():
    serial = _noisy_run(chunk_size=PATHS_PER_STREAM)
    with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
        pooled = _noisy_run(chunk_size=PATHS_PER_STREAM, executor=pool)
        moments = _noisy_run(executor=pool, return_paths=False)
    np.testing.assert_array_equal(pooled.states, serial.states)
    np.testing.assert_array_equal(pooled.events["close"], serial.events["close"])
    np.testing.assert_array_equal(moments.mean, _noisy_run(return_paths=False).mean)


@pytest.mark.slow
@requires("distributed")
def test_dask_cluster_gives_the_serial_result():
    from distributed import Client, LocalCluster

    cl = acc_open().feedback(K_REF)
    t = np.linspace(0.0, 2.0, 21)
    kw = dict(n_paths=450, rng=12, chunk_size=PATHS_PER_STREAM)
    serial = mjls.simulate(cl, t, X0, 1, **kw)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        remote = mjls.simulate(cl, t, X0, 1, executor=client.get_executor(), **kw)
    np.testing.assert_array_equal(remote.states, serial.states)
    np.testing.assert_array_equal(remote.modes, serial.modes)


# -- events -----------------------------------------------------------------------------------
def below_half(t, x):
    return x[:, 0] < 0.5


def never(t, x):
    return np.zeros(x.shape[0], dtype=bool)


def test_events_record_the_first_grid_time():
    sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]])
    t = np.linspace(0.0, 2.0, 201)
    res = mjls.simulate(sys, t, [1.0], 0, n_paths=3, rng=0,
                        events={"half": below_half, "never": never})
    first = t[np.argmax(np.exp(-t) < 0.5)]
    np.testing.assert_array_equal(res.events["half"], first)
    assert np.all(np.isnan(res.events["never"]))


def test_events_agree_with_the_recorded_paths():
    cl = acc_open(((-4.0, 4.0), (3.0, -3.0))).feedback(K_REF)
    t = np.linspace(0.0, 3.0, 61)
    res = mjls.simulate(cl, t, X0, 1, n_paths=300, rng=6, events={"close": close_to_leader})
    hit = res.states[:, 0, :] > -0.5
    expected = np.where(hit.any(axis=1), t[np.argmax(hit, axis=1)], np.nan)
    np.testing.assert_array_equal(res.events["close"], expected)
    assert np.isnan(expected).any() and not np.isnan(expected).all()


# -- results ------------------------------------------------------------------------------------
def test_result_shapes_quantiles_and_timeresponse():
    import matplotlib.pyplot as plt

    sys = acc_open()
    h = 0.05
    t = np.arange(21) * h
    res = mjls.simulate(sys, t, X0, 1, n_paths=7, rng=0, controller=mjls.StaticGain(K_REF, h))
    assert res.states.shape == (7, 2, 21) and res.outputs.shape == (7, 2, 21)
    assert res.inputs.shape == (7, 1, 21) and res.modes.shape == (7, 21)
    assert np.issubdtype(res.modes.dtype, np.integer)
    q = res.quantile([0.1, 0.5, 0.9])
    assert q.shape == (3, 2, 21) and np.all(q[0] <= q[1]) and np.all(q[1] <= q[2])
    np.testing.assert_allclose(res.quantile(0.5), np.median(res.states, axis=0))
    resp = res.to_timeresponse()
    assert isinstance(resp, control.TimeResponseData)
    assert resp.ntraces == 7 and resp.x.shape == (2, 7, 21) and resp.u.shape == (1, 7, 21)
    assert resp.state_labels == ["gap error", "relative speed"]
    np.testing.assert_array_equal(resp.x[:, 3, :], res.states[3])
    assert "7 paths" in repr(res)
    lines = resp.plot().lines                      # python-control's own multi-trace plot
    assert lines.shape == (3, 7)                   # 2 outputs and 1 input, 7 traces
    plt.close("all")


def test_outputs_without_controller_are_the_noise_free_measurements():
    cl = acc_open().feedback(K_REF)
    res = mjls.simulate(cl, np.linspace(0, 1, 11), X0, None, n_paths=120, rng=1)
    C = np.stack(cl.C)[res.modes]
    np.testing.assert_allclose(res.outputs, np.einsum("ktpn,knt->kpt", C, res.states),
                               atol=1e-14)
    assert res.inputs.shape == (120, 0, 11)
    resp = res.to_timeresponse()
    assert resp.u is None and resp.y.shape == (2, 120, 11)


def test_band_and_mode_plots_use_the_signal_names():
    import matplotlib.pyplot as plt

    cl = acc_open().feedback(K_REF)
    t = np.linspace(0.0, 2.0, 21)
    res = mjls.simulate(cl, t, X0, 1, n_paths=50, rng=0)
    exact = mjls.moment_response(cl, t, X0, 1)
    cplt = res.plot(exact)
    assert isinstance(cplt, control.ControlPlot) and cplt.axes.shape == (2, 1)
    axes = cplt.axes[:, 0]
    assert [a.get_ylabel() for a in axes] == ["gap error", "relative speed"]
    assert len(axes[0].get_lines()) == 4                       # mean, exact mean, 2 bounds
    assert len(cplt.lines[0, 0]) == 4 and cplt.figure is axes[0].figure
    again = mjls.plot_bands(res, ax=cplt, label="second", color="C3")
    assert len(again.axes[0, 0].get_lines()) == 5
    assert len(mjls.plot_bands(res, ax=axes).axes[1, 0].get_lines()) == 6
    ax = res.plot_modes(path=2).axes[0, 0]
    assert [tick.get_text() for tick in ax.get_yticklabels()] == ["misdetected", "detected"]
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), res.modes[2])
    with pytest.raises(ValueError, match="2 axes"):
        mjls.plot_bands(res, ax=axes[:1])
    with pytest.raises(ValueError, match="no inputs"):
        mjls.plot_bands(res, signal="inputs")
    with pytest.raises(ValueError, match="path"):
        res.plot_modes(path=50)
    plt.close("all")


# -- bad input ---------------------------------------------------------------------------------
class BadShape(mjls.Controller):
    def __call__(self, t, y, mode):
        return np.zeros((y.shape[0], 3))


class ReturnsNaN(mjls.Controller):
    def __call__(self, t, y, mode):
        return np.full((y.shape[0], 1), np.nan)


def wrong_event(t, x):
    return x[:, 0]


CL = acc_open().feedback(K_REF)
OPEN = acc_open()
T = np.linspace(0.0, 1.0, 11)


@pytest.mark.parametrize("call, match", [
    (lambda: mjls.simulate("sys", T, X0, 1), "sys must be a MarkovJumpSystem"),
    (lambda: mjls.simulate(CL, T, [1.0], 1), r"initial_state must have shape \(2,\)"),
    (lambda: mjls.simulate(CL, T, X0, 2), "initial_mode"),
    (lambda: mjls.simulate(CL, T, X0, [0.5, 0.6]), "initial_mode"),
    (lambda: mjls.simulate(CL, T[::-1], X0, 1), "strictly increasing"),
    (lambda: mjls.simulate(CL, T, X0, 1, n_paths=0), "n_paths must be a positive"),
    (lambda: mjls.simulate(CL, T, X0, 1, n_paths=2.5), "n_paths must be a positive"),
    (lambda: mjls.simulate(CL, T, X0, 1, rng="seed"), "rng must be"),
    (lambda: mjls.simulate(CL, T, X0, 1, disturbance=np.ones((1, 5))),
     r"disturbance must be a callable or an array of shape \(1, 11\)"),
    (lambda: mjls.simulate(mjls.MarkovJumpSystem(-1, 0, 1, [[0.0]]), T, [1.0], 0,
                           disturbance=np.ones((1, 11))), "no disturbance inputs"),
    (lambda: mjls.simulate(CL, T, X0, 1, measurement="ideal"), "measurement must be"),
    (lambda: mjls.simulate(CL, T, X0, 1, events=[below_half]), "events must be a dict"),
    (lambda: mjls.simulate(CL, T, X0, 1, events={"e": 3}), "events must map"),
    (lambda: mjls.simulate(CL, T, X0, 1, events={"e": wrong_event}), "event 'e' must return"),
    (lambda: mjls.simulate(CL, T, X0, 1, executor=object()), "executor must be"),
    (lambda: mjls.simulate(CL, T, X0, 1, n_paths=300, chunk_size=150), "multiple of"),
    (lambda: mjls.simulate(CL, T, X0, 1, return_paths=1), "return_paths must be"),
    (lambda: mjls.simulate(OPEN, T, X0, 1, controller=lambda t, y, m: y),
     "controller must be an instance"),
    (lambda: mjls.simulate(OPEN, T, X0, 1, controller=mjls.StaticGain(K_REF, 0.05)),
     "uniformly spaced by controller.sample_period"),
    (lambda: mjls.simulate(OPEN, T, X0, 1, controller=mjls.StaticGain(np.zeros((1, 3)), 0.1)),
     r"gains must have shape \(1, 2\)"),
    (lambda: mjls.simulate(OPEN, T, X0, 1, controller=mjls.StaticGain(K_REF * 3, 0.1)),
     "one per mode"),
    (lambda: mjls.simulate(OPEN, T, X0, 1, controller=BadShape(0.1)), r"shape \(1, 1\)"),
    (lambda: mjls.simulate(OPEN, T, X0, 1, controller=ReturnsNaN(0.1)), "NaN"),
    (lambda: mjls.StaticGain(K_REF, 0.0), "sample_period must be finite and > 0"),
    (lambda: mjls.simulate(discrete_system(), [0.0, 0.15], [0, 0], 0), "multiples of dt"),
    (lambda: mjls.simulate(discrete_system(), [0.0, 0.2], [0, 0], 0,
                           disturbance=np.ones((1, 2))), "consecutive"),
    (lambda: mjls.simulate(discrete_system(), np.arange(3) * 0.1, [0, 0], 0,
                           controller=mjls.StaticGain(np.zeros((1, 2)), 0.2)), "must equal"),
])
def test_bad_input_raises_value_error_naming_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_result_rejects_bad_ddof():
    res = mjls.simulate(CL, T, X0, 1, n_paths=2, rng=0)
    with pytest.raises(ValueError, match="ddof"):
        res.cov(ddof=2)


# -- regression: the rebuilt engine draws the same paths as before ---------------------------
def test_paths_for_a_seed_are_those_of_the_engine_before_its_rebuild():
    # Reference numbers computed once by running the previous engine (one module, before the
    # jump steps were rebuilt) on these calls; a regression check only, the statistical
    # tests above are the proof of correctness.  The random streams are unchanged, so the
    # paths agree to rounding (the operators are now composed differently).
    cl = acc_open().feedback(K_REF)
    t = np.linspace(0, 2, 41)
    res = mjls.simulate(cl, t, [-5, -4], 1, n_paths=250, rng=7,
                        disturbance=lambda s: [np.sin(s)])
    np.testing.assert_allclose(res.states[[0, 123, 249], :, -1], [
        [-0.00455284097858038, 0.758910254506093],
        [0.03365054207159809, 1.409016012710241],
        [-0.03500726381748184, 1.4840848525163017]], rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(res.states[:, :, 20].sum(axis=0),
                               [-813.1083819789659, 1015.1107866722532], rtol=1e-11)
    assert res.modes[:, -1].sum() == 216
    ctrl = mjls.StaticGain(K_REF, 0.05)
    res = mjls.simulate(acc_open(), t, [-5, -4], None, n_paths=150, rng=11, controller=ctrl)
    np.testing.assert_allclose(res.states[[0, 77, 149], :, -1], [
        [0.14320580517311332, 1.62407650115355],
        [0.5368943807590506, 2.248559127585621],
        [0.2144571991241288, 1.7530279195208949]], rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(res.inputs[:, 0, 10].sum(), 1105.441972077102, rtol=1e-11)
    np.testing.assert_allclose(res.outputs[3, :, 5], [-4.945511795136649, 2.131727704970894],
                               rtol=1e-11)
    res = mjls.simulate(cl, t, [-5, -4], 1, n_paths=300, rng=3, return_paths=False)
    np.testing.assert_allclose(res.mean[:, -1], [-0.173377693949629, 1.6230215658909393],
                               rtol=1e-9)
    np.testing.assert_allclose(res.cov()[:, :, -1], [[0.9744018845211834, -0.25420826747864683],
                                                     [-0.25420826747864683, 0.771971739945043]],
                               rtol=1e-9)
    d = mjls.MarkovJumpSystem([[[0.9, 0.1], [0, 0.8]], [[1.1, 0], [0.2, 0.5]]], [[0], [1]],
                              np.eye(2), [[0.9, 0.1], [0.3, 0.7]],
                              process_noise=np.eye(2) * 0.1, dt=0.1)
    res = mjls.simulate(d, np.arange(30) * 0.1, [1, 1], 0, n_paths=120, rng=5)
    np.testing.assert_allclose(res.states[[0, 119], :, -1], [
        [0.26819470315418553, 0.17902422126665718],
        [0.28235259651281336, 0.0201146488265191]], rtol=1e-12)
    assert res.modes.sum() == 811


def test_results_print_a_short_summary_in_text_and_html():
    t = np.linspace(0.0, 20.0, 2001)
    res = mjls.simulate(CL, t, X0, 1, n_paths=300, rng=0)
    text = repr(res)
    assert text.startswith("SimulationResult of 'acc-closed-loop': 300 paths, 2 states, 2001")
    assert len(text) < 120 and "[" not in text                 # no arrays echoed
    page = res._repr_html_()
    assert len(page) < 1000 and page.count("<tr>") == 3         # header + one row per state
    assert f"{res.mean[0, -1]:.4g}" in page
    moments = mjls.simulate(CL, t, X0, 1, n_paths=300, rng=0, return_paths=False)
    assert repr(moments).endswith("(moments only)")
