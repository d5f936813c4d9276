"""The Monte Carlo engine on hostile inputs: right to a stated tolerance, or a clear error.

Stiff modes (stiffness ratios up to 1e12), chains too fast to simulate jump by jump,
interrupted executor runs and malformed arguments.  Statistical comparisons follow
tests/test_simulation.py: a sample estimate must lie within z standard errors of the exact
value, z chosen so that a test's family of comparisons fails by chance with probability at
most 1e-3 (Bonferroni); the standard errors come from the sample itself.
"""

import concurrent.futures
import threading
import warnings

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls
from mjls.simulation import MAX_JUMPS, chain
from mjls.simulation.flow import Flow

FAMILY_ALPHA = 1e-3


def z_limit(comparisons: int) -> float:
    return float(scipy.stats.norm.isf(FAMILY_ALPHA / (2 * comparisons)))


def assert_moments_match(states: np.ndarray, exact, comparisons_elsewhere: int = 0) -> None:
    """Sample mean and covariance at the last time against a MomentResponse."""
    x = states[:, :, -1]
    n = x.shape[1]
    i, j = np.triu_indices(n)
    z = z_limit(n + i.size + comparisons_elsewhere)
    se = x.std(axis=0, ddof=1) / np.sqrt(x.shape[0])
    assert np.all(np.abs(x.mean(axis=0) - exact.mean[:, -1]) <= z * se + 1e-300)
    dev = x - x.mean(axis=0)
    prods = dev[:, i] * dev[:, j]
    se_cov = prods.std(axis=0, ddof=1) / np.sqrt(x.shape[0])
    assert np.all(np.abs(prods.mean(axis=0) - exact.cov[i, j, -1]) <= z * se_cov + 1e-300)


def two_mode(A, G, Q=((-1.0, 1.0), (1.0, -1.0))):
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    return mjls.MarkovJumpSystem([A, 0.5 * A], np.zeros((n, 1)), np.eye(n), np.array(Q),
                                 process_noise=np.atleast_2d(G))


# -- stiff modes: the exact flow stays exact --------------------------------------------------
@pytest.mark.parametrize("A, G", [
    (-1e4, 1.0),                                            # the reported example
    (np.diag([-1e6, -1e-6]), np.eye(2)),                    # stiffness ratio 1e12
    (np.array([[-1e6, 1e3], [0.0, -1e-6]]), np.eye(2)),     # and coupled
])
def test_stiff_modes_give_finite_paths_with_the_exact_moments(A, G):
    sys = two_mode(A, G)
    t = np.arange(11) * 0.1
    n = sys.nstates
    with warnings.catch_warnings():
        warnings.simplefilter("error")                     # no overflow on the way
        res = mjls.simulate(sys, t, np.ones(n), 0, n_paths=4000, rng=3)
    assert np.all(np.isfinite(res.states))
    assert_moments_match(res.states, mjls.moment_response(sys, t, np.ones(n), 0))


def _closed_form(a: np.ndarray, W: np.ndarray, b: np.ndarray, s: float):
    """Maps of dx = (diag(a) x + b v) dt + dw, cov(dw) = W dt, over s: no exponential of a
    positive number anywhere (expm1 keeps the small rates accurate)."""
    phi = np.diag(np.exp(a * s))
    total = a[:, None] + a[None, :]
    sig = W * np.where(total != 0, -np.expm1(total * s) / np.where(total != 0, -total, 1), s)
    gam = (np.where(a != 0, np.expm1(a * s) / np.where(a != 0, a, 1), s))[:, None] * b
    return phi, sig, gam


@given(fast=st.floats(0.0, 7.0), ratio=st.floats(0.0, 12.0), h=st.floats(-3.0, 0.0),
       frac=st.floats(0.0, 1.0), rotate=st.booleans(), seed=st.integers(0, 2**16))
def test_flow_maps_are_exact_for_stiffness_ratios_up_to_1e12(fast, ratio, h, frac, rotate,
                                                             seed):
    # Eigenvalues -10^fast and -10^(fast - ratio), optionally coupled by a random rotation
    # (then compared normwise in the rotated frame, where entries mix both scales).
    # Tolerance: 100 ulp times (1 + |a| s), the relative condition number of exp(a s) in
    # a s (a s itself carries a rounding error of ulp |a s|: exp(-100) is computed to
    # about 106 ulp by any method), relative for decoupled states; coupled, normwise with
    # the condition number (1 + ||A|| s) of the exponential of a normal matrix (the rotated
    # A itself carries rounding errors of ulp ||A||).
    rng = np.random.default_rng(seed)
    a = -np.array([10.0**fast, 10.0 ** (fast - ratio)])
    G = rng.standard_normal((2, 2))
    W = G @ G.T
    b = rng.standard_normal((2, 1))
    R = np.linalg.qr(rng.standard_normal((2, 2)))[0] if rotate else np.eye(2)
    A = R @ np.diag(a) @ R.T
    h_max = 10.0**h
    flow = Flow(A[None], (R @ b)[None], (R @ W @ R.T)[None], 0, h_max)
    s = frac * h_max
    maps = flow.maps(np.array([0]), np.array([s]))
    phi, sig, gam = _closed_form(a, W, b, s)
    ulp = np.finfo(float).eps
    tol = 100 * ulp * (1 + np.abs(a).max() * s)
    for got, want in ((maps.phi[0], R @ phi @ R.T), (maps.sig[0], R @ sig @ R.T),
                      (maps.gam[0], R @ gam)):
        assert np.all(np.isfinite(got))
        scale = np.abs(want).max() if rotate else np.abs(want)
        assert np.all(np.abs(got - want) <= tol * scale + 1e-300)
    assert np.all(np.linalg.eigvalsh(maps.sig[0]) >= -tol * np.abs(sig).max())


@settings(max_examples=12)
@given(fast=st.floats(0.0, 6.0), ratio=st.floats(0.0, 12.0), seed=st.integers(0, 2**16))
def test_simulate_matches_the_moments_for_stiffness_ratios_up_to_1e12(fast, ratio, seed):
    A = np.diag([-(10.0**fast), -(10.0 ** (fast - ratio))])
    A[0, 1] = 10.0 ** (fast / 2)                             # couple the fast to the slow
    sys = two_mode(A, np.eye(2), Q=((-2.0, 2.0), (1.0, -1.0)))
    t = np.array([0.0, 0.25, 0.5])
    res = mjls.simulate(sys, t, [1.0, -1.0], 0, n_paths=2000, rng=seed)
    assert np.all(np.isfinite(res.states))
    assert_moments_match(res.states, mjls.moment_response(sys, t, [1.0, -1.0], 0))


# -- chains too fast to simulate jump by jump ----------------------------------------------
@pytest.mark.parametrize("rate", [1e8, 1e300])
def test_huge_rates_are_refused_with_the_expected_number_of_jumps(rate):
    sys = two_mode(-1.0, 1.0, Q=((-rate, rate), (rate, -rate)))
    with pytest.raises(ValueError, match=r"up to \S+ jumps.*max_jumps"):
        mjls.simulate(sys, np.linspace(0, 1, 5), [1.0], 0, n_paths=1, rng=0)


def test_the_jump_budget_counts_paths_rates_and_horizon_and_can_be_raised():
    sys = two_mode(-1.0, 1.0, Q=((-50.0, 50.0), (1.0, -1.0)))
    t = np.linspace(0, 2, 5)
    # 10 paths x 50 per second x 2 s = 1000 expected jumps at most
    with pytest.raises(ValueError, match="1e\\+03 jumps"):
        mjls.simulate(sys, t, [1.0], 0, n_paths=10, rng=0, max_jumps=999)
    res = mjls.simulate(sys, t, [1.0], 0, n_paths=10, rng=0, max_jumps=1000)
    assert np.all(np.isfinite(res.states))
    assert MAX_JUMPS == 5e7


@settings(max_examples=15)
@given(log_rate=st.floats(-10.0, 10.0))
def test_rates_from_1e_minus_10_to_1e10_are_right_or_refused(log_rate):
    rate = 10.0**log_rate
    sys = two_mode(-1.0, 1.0, Q=((-rate, rate), (rate, -rate)))
    n_paths, budget = 300, 2e5
    t = np.array([0.0, 0.5, 1.0])
    if n_paths * rate * 1.0 > budget:
        with pytest.raises(ValueError, match="jumps"):
            mjls.simulate(sys, t, [1.0], 0, n_paths=n_paths, rng=1, max_jumps=budget)
        return
    res = mjls.simulate(sys, t, [1.0], 0, n_paths=n_paths, rng=1, max_jumps=budget)
    assert np.all(np.isfinite(res.states))
    # symmetric chain from mode 0: P(mode 0 at t) = (1 + exp(-2 r t)) / 2
    p = (1 + np.exp(-2 * rate * t[1:])) / 2
    share = res.mode_probabilities[0, 1:]
    se = np.sqrt(np.maximum(p * (1 - p), 1e-12) / n_paths)
    assert np.all(np.abs(share - p) <= z_limit(2) * se + 1e-12)


def test_results_do_not_depend_on_the_jump_batch(monkeypatch):
    sys = two_mode([[-1.0, 1.0], [0.0, -2.0]], np.eye(2), Q=((-6.0, 6.0), (3.0, -3.0)))
    t = np.linspace(0, 3, 301)
    one = mjls.simulate(sys, t, [1.0, 1.0], 0, n_paths=300, rng=5)
    monkeypatch.setattr(chain, "JUMP_BATCH", 37)
    many = mjls.simulate(sys, t, [1.0, 1.0], 0, n_paths=300, rng=5)
    np.testing.assert_array_equal(one.modes, many.modes)
    np.testing.assert_allclose(one.states, many.states, rtol=0, atol=1e-13)


# -- executors: a failure or an interrupt cancels what has not started ------------------------
class _Failing(mjls.Controller):
    """Counts the chunks that start; the first one raises ``error``."""

    def __init__(self, error: BaseException, log: list, lock: threading.Lock) -> None:
        super().__init__(0.1)
        self.error, self.log, self.lock = error, log, lock

    def __deepcopy__(self, memo):             # chunks share the log
        return _Failing(self.error, self.log, self.lock)

    def reset(self, n_paths, rng):
        with self.lock:
            self.log.append(n_paths)
            first = len(self.log) == 1
        if first:
            raise self.error

    def __call__(self, t, y, mode):
        return np.zeros((y.shape[0], 1))


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_a_failing_chunk_cancels_the_queued_chunks(error):
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.1)
    log: list = []
    ctrl = _Failing(error, log, threading.Lock())
    t = np.arange(3) * 0.1
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        with pytest.raises(type(error)):
            mjls.simulate(sys, t, [1.0], 0, n_paths=2000, rng=0, controller=ctrl,
                          executor=pool, chunk_size=100)
    # 20 chunks were queued on one worker; at most the one running when the error
    # arrived may have started after the failing one.
    assert 1 <= len(log) <= 3


def test_a_user_executor_stays_usable_after_a_failed_run():
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.1)
    t = np.arange(3) * 0.1
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        ctrl = _Failing(RuntimeError("boom"), [], threading.Lock())
        with pytest.raises(RuntimeError):
            mjls.simulate(sys, t, [1.0], 0, n_paths=400, rng=0, controller=ctrl,
                          executor=pool, chunk_size=100)
        res = mjls.simulate(sys, t, [1.0], 0, n_paths=400, rng=0, executor=pool,
                            chunk_size=100)
    serial = mjls.simulate(sys, t, [1.0], 0, n_paths=400, rng=0)
    np.testing.assert_array_equal(res.states, serial.states)


# -- malformed input: a clear ValueError, nothing coerced ------------------------------------
def test_static_gain_refuses_modes_outside_the_range():
    ctrl = mjls.StaticGain([np.ones((1, 1)), 2 * np.ones((1, 1))], 0.1)
    y = np.ones((2, 1))
    np.testing.assert_array_equal(ctrl(0.0, y, np.array([0, 1])), [[1.0], [2.0]])
    for bad in ([0, -1], [0, 2]):
        with pytest.raises(ValueError, match=r"mode must hold mode indices in 0\.\.1"):
            ctrl(0.0, y, np.array(bad))
    with pytest.raises(ValueError, match="integer array"):
        ctrl(0.0, y, np.array([0.0, 1.0]))


_SYS = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.5)
_T = np.linspace(0, 1, 5)


@pytest.mark.parametrize("kwargs, match", [
    (dict(timepts=[False, True]), "timepts must hold numbers"),
    (dict(timepts=_T + 0j), "timepts must be real"),
    (dict(timepts="0 1"), "timepts"),
    (dict(initial_state=[True]), "initial_state must hold numbers"),
    (dict(initial_state=[1 + 1j]), "initial_state must be real"),
    (dict(initial_state=["1"]), "initial_state"),
    (dict(initial_mode=-1), "initial_mode"),
    (dict(initial_mode=True), "initial_mode"),
    (dict(initial_mode=[0.5 + 0j, 0.5]), "initial_mode must be real"),
    (dict(n_paths=2.0), "n_paths"),
    (dict(n_paths=True), "n_paths"),
    (dict(chunk_size=True), "chunk_size"),
    (dict(rng="a"), "rng"),
    (dict(rng=True), "rng"),
    (dict(measurement=1), "measurement"),
    (dict(return_paths="no"), "return_paths"),
    (dict(max_jumps="5"), "max_jumps"),
    (dict(max_jumps=True), "max_jumps"),
    (dict(max_jumps=float("nan")), "max_jumps"),
    (dict(max_jumps=-1.0), "max_jumps"),
])
def test_simulate_refuses_malformed_arguments(kwargs, match):
    args = dict(timepts=_T, initial_state=[1.0], initial_mode=0)
    args.update({k: v for k, v in kwargs.items() if k in args})
    rest = {k: v for k, v in kwargs.items() if k not in args}
    with pytest.raises(ValueError, match=match):
        mjls.simulate(_SYS, args["timepts"], args["initial_state"], args["initial_mode"],
                      **rest)


@pytest.mark.parametrize("call, match", [
    (lambda r: r.cov(ddof=True), "ddof"),
    (lambda r: r.quantile(0.5j), "q must be real"),
    (lambda r: r.quantile("0.5"), "q"),
    (lambda r: mjls.plot_bands(r, nstd="1"), "nstd"),
    (lambda r: mjls.plot_bands(r, nstd=True), "nstd"),
    (lambda r: mjls.plot_bands(r, nstd=1j), "nstd"),
    (lambda r: mjls.plot_bands(r, alpha="x"), "alpha"),
    (lambda r: mjls.plot_bands(r, alpha=2.0), "alpha"),
    (lambda r: mjls.plot_modes(r, path=True), "path"),
    (lambda r: mjls.StaticGain(np.ones((1, 1)) + 1j, 0.1), "gains must be real"),
    (lambda r: mjls.StaticGain("1", 0.1), "gains"),
    (lambda r: mjls.StaticGain(1.0, "0.1"), "sample_period"),
    (lambda r: mjls.StaticGain(1.0, True), "sample_period"),
])
def test_result_and_controller_refuse_malformed_arguments(call, match):
    res = mjls.simulate(_SYS, _T, [1.0], 0, n_paths=3, rng=0)
    with pytest.raises(ValueError, match=match):
        call(res)


def test_the_blas_thread_limit_is_restored_after_a_threaded_run():
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def blas_threads():
        return [lib["num_threads"] for lib in threadpoolctl.threadpool_info()
                if lib["user_api"] == "blas"]

    before = blas_threads()
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        mjls.simulate(_SYS, _T, [1.0], 0, n_paths=800, rng=0, executor=pool, chunk_size=100)
    assert blas_threads() == before
