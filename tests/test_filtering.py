"""H-infinity and H2 filters indexed by the detector output (mjls.filtering)."""

import control
import numpy as np
import pytest
import scipy.linalg

import mjls
from tests.conftest import requires

pytestmark = requires("cvxpy")


def random_plant(seed, dt=0, N=2, n=2, p=1, q=2):
    """A mean-square stable plant with w = (process part, measurement noise)."""
    rng = np.random.default_rng(seed)
    A = []
    for _ in range(N):
        M = rng.normal(size=(n, n))
        A.append(M - (np.max(np.linalg.eigvals(M).real) + 1.0) * np.eye(n))
    if dt:
        A = [0.6 * a / max(abs(np.linalg.eigvals(a))) for a in A]
        Q = rng.uniform(0.2, 1.0, size=(N, N))
        Q /= Q.sum(axis=1, keepdims=True)
    else:
        Q = rng.uniform(0.5, 2.0, size=(N, N))
        np.fill_diagonal(Q, 0)
        Q -= np.diag(Q.sum(axis=1))
    C = [rng.normal(size=(p, n)) for _ in range(N)]
    E = [np.hstack([rng.normal(size=(n, q - p)), np.zeros((n, p))]) for _ in range(N)]
    D = [np.hstack([np.zeros((p, q - p)), rng.uniform(0.3, 1.0) * np.eye(p)])
         for _ in range(N)]
    L = [rng.normal(size=(1, n)) for _ in range(N)]
    sys = mjls.MarkovJumpSystem(A, np.zeros((n, 0)), C, Q, disturbance=E, dt=dt)
    return sys, L, D


def loop_by_hand(sys, L, D, filt, detector=None, F=None):
    """The error loop of the filter stacks, its joint states from the detector's chain."""
    det = detector or mjls.Detector.perfect(sys.nmodes, dt=sys.dt)
    chain = det.joint(sys.generator)
    A, B, C = [], [], []
    Ft = []
    for i, l in zip(chain.modes, chain.outputs, strict=True):
        Af, Bf, Cf, Df = (M[l] for M in filt)
        Ai, Ei, Ci = sys.A[i], sys.disturbance[i], sys.C[i]
        Di, Li = np.asarray(D[i]), np.asarray(L[i])
        Fi = np.zeros((Li.shape[0], Ei.shape[1])) if F is None else np.asarray(F[i])
        A.append(np.block([[Ai, np.zeros_like(Ai)], [Bf @ Ci, Af]]))
        B.append(np.vstack([Ei, Bf @ Di]))
        C.append(np.hstack([Li - Df @ Ci, -Cf]))
        Ft.append(Fi - Df @ Di)
    loop = mjls.MarkovJumpSystem(A, B, C, chain.generator, process_noise=B, dt=sys.dt)
    return loop, np.array(Ft)


CASES = [(0, "hinf"), (0, "h2"), (0.1, "hinf"), (0.1, "h2")]


@pytest.mark.slow
@pytest.mark.parametrize(("dt", "criterion"), CASES)
def test_every_filter_is_certified_on_its_error_loop(dt, criterion):
    sys, L, D = random_plant(3, dt)
    design_fn = mjls.hinf_filter if criterion == "hinf" else mjls.h2_filter
    for det in (None, mjls.Detector.symmetric(2, 0.2, dt=dt),
                mjls.Detector.mode_independent(2, dt=dt)):
        design = design_fn(sys, L, detector=det, measurement_feedthrough=D)
        assert design.verified and design.norm <= design.level * (1 + design.rtol)
        assert mjls.ms_stability(design.error_loop).stable
        loop, Ft = loop_by_hand(sys, L, D, design.filter, design.detector)
        np.testing.assert_allclose(loop.stacked.A, design.error_loop.stacked.A)
        np.testing.assert_allclose(Ft, design.feedthrough, atol=1e-14)
        if criterion == "hinf":
            again = mjls.hinf_norm(loop, feedthrough=Ft)
            assert again.norm <= design.norm * (1 + design.rtol)
            assert again.norm <= design.level * (1 + design.rtol)
        else:
            pi = loop.stationary_distribution()
            extra = 0.0 if dt == 0 else float(np.einsum("a,aij,aij->", pi, Ft, Ft))
            exact = np.sqrt(mjls.h2_norm(loop) ** 2 + extra)
            assert exact == pytest.approx(design.norm, rel=1e-9)
            assert exact <= design.level * (1 + design.rtol)


@pytest.mark.slow
def test_hinf_design_is_certified_and_reports():
    sys, L, D = random_plant(3, 0)
    design = mjls.hinf_filter(sys, L, measurement_feedthrough=D)
    loop, Ft = loop_by_hand(sys, L, D, design.filter, design.detector)
    cert = mjls.hinf_norm(loop, feedthrough=Ft)
    assert mjls.ms_stability(loop).stable
    assert cert.norm <= design.level * (1 + design.rtol)
    assert design.optimum <= design.level
    text = repr(design)
    assert "certified norm" in text and "filter.A[1]" in text
    assert "<table>" in design._repr_html_()


@pytest.mark.slow
def test_estimate_feedthrough_reaches_the_error_loop():
    """z = L x + F w in discrete time (H-infinity and H2) and continuous time (H-infinity)."""
    for dt in (0.1, 0):
        sys, L, D = random_plant(10, dt)
        F = [np.array([[0.5, 0.0]]), np.array([[0.0, 0.2]])]
        for design_fn in (mjls.hinf_filter, mjls.h2_filter) if dt else (mjls.hinf_filter,):
            design = design_fn(sys, L, measurement_feedthrough=D, estimate_feedthrough=F)
            loop, Ft = loop_by_hand(sys, L, D, design.filter, F=F)
            np.testing.assert_allclose(Ft, design.feedthrough, atol=1e-14)
            assert np.abs(Ft).max() > 1e-3
            if design_fn is mjls.hinf_filter:
                assert mjls.hinf_norm(loop, feedthrough=Ft).norm <= design.norm * (1 + 1e-3)
            else:
                pi = loop.stationary_distribution()
                exact = np.sqrt(mjls.h2_norm(loop) ** 2
                                + np.einsum("a,aij,aij->", pi, Ft, Ft))
                assert exact == pytest.approx(design.norm, rel=1e-9)
            assert design.norm <= design.level * (1 + design.rtol)


@pytest.mark.slow
@pytest.mark.parametrize("dt", [0, 0.1])
@pytest.mark.parametrize("criterion", ["hinf", "h2"])
def test_information_orders_the_levels(dt, criterion):
    design_fn = mjls.hinf_filter if criterion == "hinf" else mjls.h2_filter
    for seed in (1, 2) if criterion == "h2" else (1,):
        sys, L, D = random_plant(seed, dt)
        level = {}
        for name, det in [("observed", None),
                          ("perfect", mjls.Detector.perfect(2, dt=dt)),
                          ("detector", mjls.Detector.confusion([[0.8, 0.2], [0.3, 0.7]],
                                                               dt=dt)),
                          ("uninformative", mjls.Detector.confusion([[0.6, 0.4], [0.6, 0.4]],
                                                                    dt=dt)),
                          ("independent", mjls.Detector.mode_independent(2, dt=dt))]:
            level[name] = design_fn(sys, L, detector=det, measurement_feedthrough=D).optimum
        tol = 1e-5
        assert level["observed"] <= level["detector"] * (1 + tol)
        assert level["detector"] <= level["independent"] * (1 + tol)
        assert level["perfect"] == pytest.approx(level["observed"], rel=tol)
        assert level["uninformative"] == pytest.approx(level["independent"], rel=tol)


@pytest.mark.slow
def test_information_orders_the_levels_with_a_refreshing_detector():
    sys, L, D = random_plant(4, 0)
    det = mjls.Detector.confusion([[0.9, 0.1], [0.2, 0.8]], refresh_rate=3.0)
    levels = [mjls.hinf_filter(sys, L, detector=d, measurement_feedthrough=D).optimum
              for d in (None, det, mjls.Detector.mode_independent(2))]
    assert levels[0] <= levels[1] * (1 + 1e-5) <= levels[2] * (1 + 2e-5)
    assert levels[0] < 0.999 * levels[2]  # the information is worth something here


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mode_observed_h2_filter_is_the_stationary_markov_kalman_filter(seed):
    sys, L, D = random_plant(seed, 0, N=3)
    design = mjls.h2_filter(sys, L, measurement_feedthrough=D, backoff=1e-6)
    reference = mjls.markov_kalman_filter(sys, L, measurement_feedthrough=D)
    loop, _ = loop_by_hand(sys, L, D, reference)
    assert design.optimum == pytest.approx(mjls.h2_norm(loop), rel=1e-6)
    assert design.norm == pytest.approx(mjls.h2_norm(loop), rel=1e-5)


def test_one_mode_markov_kalman_filter_is_lqe():
    A = np.array([[-1.0, 1.0], [0.0, -2.0]])
    E = np.array([[1.0, 0.0], [0.5, 0.0]])
    C = np.array([[1.0, 0.0]])
    D = np.array([[0.0, 0.4]])
    sys = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), C, [[0.0]], disturbance=E)
    f = mjls.markov_kalman_filter(sys, np.eye(2), measurement_feedthrough=D)
    K, _, _ = control.lqe(A, E, C, np.eye(2), D @ D.T)  # E D^T = 0: uncorrelated
    np.testing.assert_allclose(f.B[0], K, rtol=1e-8)


def test_one_mode_h2_filter_meets_the_kalman_filter():
    A = np.array([[-1.0, 1.0], [0.0, -2.0]])
    E = np.array([[1.0, 0.0], [0.5, 0.0]])
    C = np.array([[1.0, 0.0]])
    D = np.array([[0.0, 0.4]])
    L = np.array([[0.0, 1.0]])
    sys = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), C, [[0.0]], disturbance=E)
    design = mjls.h2_filter(sys, L, measurement_feedthrough=D, backoff=1e-6)
    _, P, _ = control.lqe(A, E, C, np.eye(2), D @ D.T)
    assert design.norm == pytest.approx(np.sqrt(np.trace(L @ P @ L.T)), rel=1e-5)


def test_one_mode_discrete_h2_filter_meets_the_filtered_kalman_estimate():
    A = np.array([[0.9, 0.2], [0.0, 0.5]])
    E = np.array([[1.0, 0.0], [0.3, 0.0]])
    C = np.array([[1.0, 1.0]])
    D = np.array([[0.0, 0.5]])
    L = np.array([[1.0, -1.0]])
    sys = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), C, [[1.0]], disturbance=E, dt=1)
    design = mjls.h2_filter(sys, L, measurement_feedthrough=D, backoff=1e-6)
    _, P, _ = control.dlqe(A, E, C, np.eye(2), D @ D.T)  # predicted covariance
    S = C @ P @ C.T + D @ D.T
    filtered = P - P @ C.T @ np.linalg.solve(S, C @ P)
    assert design.norm == pytest.approx(np.sqrt(np.trace(L @ filtered @ L.T)), rel=1e-5)
    # with one mode, the mode-aware Kalman filter converges to the same filter
    model = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), C, [[1.0]], noise=D, process_noise=E,
                                  dt=1)
    kf = mjls.BatchKalmanFilter(model, 1)
    for _ in range(200):
        kf.update(np.zeros((1, 1)), np.zeros(1, dtype=int))
        steady = kf.P[0]
        kf.predict(np.zeros(1, dtype=int))
    assert design.norm == pytest.approx(np.sqrt(np.trace(L @ steady @ L.T)), rel=1e-5)


def test_kalman_filter_told_the_mode_path_beats_the_stationary_mode_indexed_optimum():
    """The H2 filter is the best filter indexed by the current mode; the Kalman filter that
    is told the whole mode path (time-varying gains) is better, and with one mode equal."""
    sys, L, D = random_plant(0, 0.1)
    design = mjls.h2_filter(sys, L, measurement_feedthrough=D, backoff=1e-6)
    S = sys.stacked
    model = mjls.MarkovJumpSystem(S.A, np.zeros((2, 0)), S.C, sys.generator, noise=D,
                                  process_noise=S.disturbance, dt=0.1)  # E D^T = 0
    n_paths, T = 4000, 200
    rng = np.random.default_rng(0)
    kf = mjls.BatchKalmanFilter(model, n_paths)
    cum = np.cumsum(np.asarray(sys.generator), axis=1)
    r = (rng.random(n_paths)[:, None] > np.cumsum(sys.stationary_distribution())[:-1]).sum(1)
    for k in range(T):
        kf.update(np.zeros((n_paths, 1)), r)  # the covariance does not depend on y
        if k < T - 1:
            kf.predict(r)
            r = (rng.random(n_paths)[:, None] > cum[r, :-1]).sum(1)
    Lr = np.asarray(L)[r]
    path_kalman = np.einsum("pij,pjk,pik->p", Lr, kf.P, Lr)
    bound = path_kalman.mean() + 4 * path_kalman.std() / np.sqrt(n_paths)
    assert bound <= design.norm**2
    assert path_kalman.mean() < 0.7 * design.norm**2


@pytest.mark.slow
def test_each_criterion_beats_the_other_design_on_its_own_norm():
    """The H-infinity design has the smaller H-infinity norm, the H2 design the smaller
    H2 norm (mode observed, discrete time: a feedthrough has a finite H2 cost)."""
    sys, L, D = random_plant(11, 0.1)
    hinf = mjls.hinf_filter(sys, L, measurement_feedthrough=D)
    h2 = mjls.h2_filter(sys, L, measurement_feedthrough=D, backoff=1e-6)
    h2_of_hinf = np.sqrt(mjls.h2_norm(hinf.error_loop) ** 2 + np.einsum(
        "a,aij,aij->", hinf.error_loop.stationary_distribution(), hinf.feedthrough,
        hinf.feedthrough))
    assert hinf.optimum <= mjls.hinf_norm(h2.error_loop,
                                          feedthrough=h2.feedthrough).norm * (1 + 1e-6)
    assert h2.norm <= h2_of_hinf * (1 + 1e-6)
    assert h2.norm < 0.99 * h2_of_hinf  # the criteria differ


def _riccati_hinf_filter_level(A, E, C, R, L):
    """Infimum of gamma with a stabilising Y >= 0 of the H-infinity filter Riccati equation.

    A Y + Y A^T + E E^T - Y (C^T R^-1 C - gamma^-2 L^T L) Y = 0 (Nagpal and Khargonekar
    1991), by bisection; scipy solves it with the indefinite weight diag(R, -gamma^2 I).
    """
    def feasible(g):
        B = np.hstack([C.T, L.T])
        W = scipy.linalg.block_diag(R, -g**2 * np.eye(L.shape[0]))
        try:
            Y = scipy.linalg.solve_continuous_are(A.T, B, E @ E.T, W)
        except (np.linalg.LinAlgError, ValueError):
            return False
        closed = A - Y @ (C.T @ np.linalg.solve(R, C) - L.T @ L / g**2)
        return (np.linalg.eigvalsh((Y + Y.T) / 2)[0] > -1e-9
                and np.linalg.eigvals(closed).real.max() < 0)

    lo, hi = 1e-3, 1e3
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return hi


@pytest.mark.slow
def test_one_mode_hinf_filter_meets_the_riccati_filter():
    A = np.array([[-1.0, 1.0], [-1.0, -0.5]])
    E = np.array([[1.0, 0.0], [0.0, 0.0]])
    C = np.array([[0.0, 1.0]])
    D = np.array([[0.0, 0.5]])
    L = np.array([[1.0, 0.0]])
    sys = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), C, [[0.0]], disturbance=E)
    design = mjls.hinf_filter(sys, L, measurement_feedthrough=D)
    reference = _riccati_hinf_filter_level(A, E, C, D @ D.T, L)
    assert design.optimum == pytest.approx(reference, rel=1e-4)
    assert reference * (1 - 1e-4) <= design.norm <= design.level * (1 + design.rtol)


@pytest.mark.slow
def test_empirical_l2_gain_stays_below_the_certified_level():
    sys, L, D = random_plant(5, 0.1)
    design = mjls.hinf_filter(sys, L, detector=mjls.Detector.symmetric(2, 0.2, dt=0.1),
                              measurement_feedthrough=D)
    # the error loop driven by w alone (its process_noise would add white noise)
    cl = design.error_loop
    loop = mjls.MarkovJumpSystem(cl.stacked.A, cl.stacked.B, cl.stacked.C, cl.generator,
                                 disturbance=cl.stacked.disturbance, dt=cl.dt)
    Ft = design.feedthrough
    T = 200
    k = np.arange(T)
    n_paths = 400
    gains = []
    for omega in (0.0, 0.3, 1.0, 2.0, np.pi):
        for direction in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.6, 0.8])):
            w = np.outer(direction, np.cos(omega * k) * np.exp(-k / 60.0))  # finite energy
            res = mjls.simulate(loop, k * 0.1, np.zeros(4), None, n_paths=n_paths, rng=7,
                                disturbance=w)
            C = loop.stacked.C[res.modes]                     # (paths, T, r, 2n)
            e = (np.einsum("ptij,pjt->pit", C, res.states)
                 + np.einsum("ptij,jt->pit", Ft[res.modes], w))
            energy = (e**2).sum(axis=(1, 2))
            gains.append((energy.mean() + 3 * energy.std() / np.sqrt(n_paths))
                         / (w**2).sum())
    assert max(gains) <= design.norm**2
    assert max(gains) > 0.05 * design.norm**2  # the family is not trivially small


def test_markov_filter_runs_the_zoh_discretisation_of_a_continuous_filter():
    sys, L, D = random_plant(6, 0)
    design = mjls.h2_filter(sys, L, measurement_feedthrough=D)
    h = 0.05
    runner = mjls.MarkovFilter(design, sample_period=h)
    rng = np.random.default_rng(0)
    y = rng.normal(size=(1, 40))
    flags = np.array([0] * 20 + [1] * 20)
    zhat = runner.run(y, flags)
    x = np.zeros(2)
    for k in range(40):
        l = flags[k]
        f = control.c2d(control.ss(*(M[l] for M in design.filter)), h, "zoh")
        np.testing.assert_allclose(zhat[:, k], f.C @ x + f.D @ y[:, k], atol=1e-10)
        x = f.A @ x + f.B @ y[:, k]
    paths = runner.run(np.stack([y, 2 * y]), np.stack([flags, flags]))
    np.testing.assert_allclose(paths[1], 2 * zhat, atol=1e-12)


@pytest.mark.parametrize("observed", [True, False])
def test_filter_feedback_removes_its_own_input_exactly(observed):
    """Discrete time: the estimation error does not depend on the gain, with the mode
    observed (A, B, C switch) or through a detector (only the disturbance gains switch)."""
    rng = np.random.default_rng(1)
    sys0, _, D = random_plant(7, 0.1)
    if observed:
        A, B, C = sys0.stacked.A, [np.array([[1.0], [0.5]]), np.array([[0.0], [1.0]])], \
            sys0.stacked.C
        det = None
    else:
        A, B, C = sys0.stacked.A[0], np.array([[1.0], [0.5]]), sys0.stacked.C[0]
        det = mjls.Detector.symmetric(2, 0.3, dt=0.1)
    sys = mjls.MarkovJumpSystem(A, B, C, sys0.generator,
                                disturbance=sys0.stacked.disturbance, dt=0.1)
    design = mjls.hinf_filter(sys, np.eye(2), measurement_feedthrough=D, detector=det)
    T, paths = 30, 3
    w = rng.normal(size=(paths, T, 2))
    modes = rng.integers(0, 2, size=(paths, T))
    errors = []
    for gain in (np.zeros((1, 2)), np.array([[-0.3, 0.2]])):
        ctrl = mjls.FilterFeedback(design, gain, 0.1)
        ctrl.reset(paths, np.random.default_rng(0))
        x = np.zeros((paths, 2))
        err = []
        for k in range(T):
            r = modes[:, k]
            y = np.einsum("pij,pj->pi", sys.stacked.C[r], x) + np.einsum(
                "pij,pj->pi", np.asarray(D)[r], w[:, k])
            u = ctrl(k * 0.1, y, r)
            err.append(x - ctrl.estimate)
            x = (np.einsum("pij,pj->pi", sys.stacked.A[r], x)
                 + np.einsum("pij,pj->pi", sys.stacked.B[r], u)
                 + np.einsum("pij,pj->pi", sys.stacked.disturbance[r], w[:, k]))
        errors.append(np.array(err))
    np.testing.assert_allclose(errors[0], errors[1], atol=1e-10)
    assert np.abs(errors[0]).max() > 1e-3


@pytest.mark.slow
def test_filter_feedback_runs_inside_simulate():
    sys0, _, D = random_plant(8, 0)
    sys = mjls.MarkovJumpSystem(sys0.stacked.A, [[0.0], [1.0]], sys0.stacked.C,
                                sys0.generator, noise=np.asarray(D)[:, :, 1:],
                                disturbance=sys0.stacked.disturbance)
    design = mjls.hinf_filter(sys, np.eye(2), measurement_feedthrough=D)
    ctrl = mjls.FilterFeedback(design, [[-0.5, -0.5]], 0.05)
    res = mjls.simulate(sys, np.arange(0, 2.0, 0.05), [1.0, -1.0], 0, n_paths=20, rng=3,
                        controller=ctrl)
    assert res.states.shape == (20, 2, 40) and np.all(np.isfinite(res.states))
    with pytest.raises(ValueError, match="switches"):
        mjls.FilterFeedback(mjls.hinf_filter(sys, np.eye(2), measurement_feedthrough=D,
                                             detector=mjls.Detector.mode_independent(2)),
                            [[-0.5, -0.5]], 0.05)


# -- bad input ------------------------------------------------------------------------------
def _plant():
    return random_plant(9, 0)


def test_bad_shapes_are_named():
    sys, L, D = _plant()
    with pytest.raises(ValueError, match="estimate"):
        mjls.hinf_filter(sys, np.ones((1, 3)), measurement_feedthrough=D)
    with pytest.raises(ValueError, match="measurement_feedthrough"):
        mjls.hinf_filter(sys, L, measurement_feedthrough=np.ones((1, 3)))
    with pytest.raises(ValueError, match="estimate_feedthrough"):
        mjls.hinf_filter(sys, L, measurement_feedthrough=D, estimate_feedthrough=[[1.0]])
    with pytest.raises(ValueError, match="order"):
        mjls.hinf_filter(sys, L, measurement_feedthrough=D, order=1)
    bare = mjls.MarkovJumpSystem(sys.stacked.A, np.zeros((2, 0)), sys.stacked.C,
                                 sys.generator)
    with pytest.raises(ValueError, match="disturbance"):
        mjls.h2_filter(bare, L)


def test_unstable_plant_is_refused():
    sys = mjls.MarkovJumpSystem([[0.5]], [[0.0]], [[1.0]], [[-1, 1], [1, -1]],
                                disturbance=[[1.0, 0.0]])
    with pytest.raises(ValueError, match="mean-square stable"):
        mjls.hinf_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])


def test_detector_of_another_size_or_time_domain_is_refused():
    sys, L, D = _plant()
    with pytest.raises(ValueError, match="must have 2 modes"):
        mjls.hinf_filter(sys, L, detector=mjls.Detector.perfect(3), measurement_feedthrough=D)
    with pytest.raises(ValueError, match="discrete-time"):
        mjls.hinf_filter(sys, L, detector=mjls.Detector.perfect(2, dt=0.1),
                         measurement_feedthrough=D)
    with pytest.raises(ValueError, match="detector must be"):
        mjls.hinf_filter(sys, L, detector=np.eye(2), measurement_feedthrough=D)


def test_continuous_h2_with_white_feedthrough_is_refused():
    sys, L, _ = _plant()
    with pytest.raises(ValueError, match="feedthrough"):
        mjls.h2_filter(sys, L, estimate_feedthrough=[[1.0, 0.0]])


def test_markov_filter_bad_input():
    sys, L, D = _plant()
    design = mjls.h2_filter(sys, L, measurement_feedthrough=D)
    with pytest.raises(ValueError, match="sample_period"):
        mjls.MarkovFilter(design)
    runner = mjls.MarkovFilter(design, sample_period=0.1)
    with pytest.raises(ValueError, match="flags"):
        runner.run(np.zeros((1, 5)), np.full(5, 2))
    with pytest.raises(ValueError, match="y must"):
        runner.run(np.zeros((2, 5)), np.zeros(5, dtype=int))
