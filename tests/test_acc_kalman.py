"""Tests of mjls.acc.kalman and mjls.acc.mpc: the Kalman-filter-based ACC controllers, the
MPC's QP, and the misdetection sweep (mjls.acc.sweep)."""

import copy

import numpy as np
import pytest
from conftest import requires

import mjls
from mjls.acc import get_scenario
from mjls.acc.controllers import (
    ACCEL_LIMITS,
    CONTROLLERS,
    LQ_WEIGHTS,
    Setting,
    kf_lqr,
    lq_design,
)
from mjls.acc.kalman import KalmanLQR, filter_model
from mjls.acc.model import INITIAL_MODE, INITIAL_STATE
from mjls.acc.mpc import KalmanMPC, MPCParameters
from mjls.acc.sweep import misdetection_sweep

H = 0.05


def make_mpc(**params):
    return KalmanMPC(filter_model(), LQ_WEIGHTS, H, ACCEL_LIMITS,
                     params=MPCParameters(**params), screen=False)


def solve_one(mpc, xhat, u_prev):
    """First input and the whole piqp solution z of one hand-built QP."""
    mpc.reset(1, np.random.default_rng(0))
    u0 = mpc.solve_paths(np.atleast_2d(xhat), np.array([u_prev]))[0, 0]
    return u0, np.array(mpc._solvers[0].result.x)


def cvxpy_mpc(mpc, xhat, u_prev):
    """The MPC problem of the KalmanMPC docstring, written independently with cvxpy."""
    import cvxpy as cp

    p = mpc.params
    N, Tc = p.horizon, p.control_period
    Q, R = LQ_WEIGHTS
    Phi, Gam, Pf = mpc.Phi, mpc.Gamma, mpc.terminal
    x = cp.Variable((N + 1, 2))
    u = cp.Variable(N)
    s, sj = cp.Variable(nonneg=True), cp.Variable(nonneg=True)
    du = cp.hstack([u[0] - u_prev, u[1:] - u[:-1]])
    cost = sum(cp.quad_form(x[j], Q) * Tc for j in range(1, N)) + cp.quad_form(x[N], Pf)
    cost += R[0, 0] * Tc * cp.sum_squares(u) + p.jerk_weight / Tc * cp.sum_squares(du)
    (g1, g2), (j1, j2) = p.slack_weights, p.jerk_slack_weights
    cost += g1 * s + g2 * cp.square(s) + j1 * sj + j2 * cp.square(sj)
    cons = [x[0] == xhat]
    cons += [x[j + 1] == Phi @ x[j] + Gam[:, 0] * u[j] for j in range(N)]
    cons += [u >= ACCEL_LIMITS[0], u <= ACCEL_LIMITS[1]]
    cons += [x[1:, 0] - s <= 5.0 - p.min_gap]
    cons += [cp.abs(du) <= p.jerk_limit * Tc + sj]
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return u.value, s.value, sj.value, prob.value


def predicted_states(mpc, xhat, u):
    """x_1 .. x_N of the sampled model under the inputs u, by plain recursion."""
    x, out = np.asarray(xhat, float), []
    for uj in u:
        x = mpc.Phi @ x + mpc.Gamma[:, 0] * uj
        out.append(x)
    return np.array(out)


def piqp_objective(mpc, z, xhat, u_prev):
    """The MPC cost (as in the docstring and the cvxpy problem) at piqp's z = [u, s, s_J]."""
    p = mpc.params
    N, Tc = p.horizon, p.control_period
    Q, R = LQ_WEIGHTS
    u, s, sj = z[:N], z[N], z[N + 1]
    x = predicted_states(mpc, xhat, u)
    du = np.diff(np.concatenate([[u_prev], u]))
    cost = sum(x[j] @ Q @ x[j] * Tc for j in range(N - 1)) + x[-1] @ mpc.terminal @ x[-1]
    cost += R[0, 0] * Tc * u @ u + p.jerk_weight / Tc * du @ du
    (g1, g2), (j1, j2) = p.slack_weights, p.jerk_slack_weights
    return cost + g1 * s + g2 * s**2 + j1 * sj + j2 * sj**2


# -- the QP ------------------------------------------------------------------------------------
@requires("piqp")
@requires("cvxpy")
@pytest.mark.parametrize(("xhat", "u_prev"), [
    ([-5.0, -4.0], 0.0),   # far behind and slower: acceleration and jerk limits active
    ([2.0, 3.0], 1.0),     # 3 m gap, closing at 3 m/s: the gap constraint decides
    ([4.5, 4.0], 0.0),     # 0.5 m gap, closing fast: no hard solution, slacks active
])
def test_mpc_matches_an_independent_cvxpy_solve(xhat, u_prev):
    """Same optimal cost (relative 1e-9) and the same applied command (1e-6).

    The later inputs of the horizon are compared more loosely (1e-4): where the slacks are
    active the cost is nearly flat in them, and two solvers stopping at relative accuracy
    1e-9 of a cost of order 1e3 may leave them 1e-5 apart.
    """
    mpc = make_mpc()
    u0, z = solve_one(mpc, xhat, u_prev)
    u_ref, s_ref, sj_ref, cost_ref = cvxpy_mpc(mpc, np.array(xhat), u_prev)
    Sx, Su = mpc.prediction
    np.testing.assert_allclose(Sx @ xhat + Su @ z[:mpc.params.horizon],
                               predicted_states(mpc, xhat, z[:mpc.params.horizon]).ravel(),
                               rtol=1e-12, atol=1e-12)
    N = mpc.params.horizon
    assert piqp_objective(mpc, z, xhat, u_prev) == pytest.approx(cost_ref, rel=1e-9)
    assert u0 == z[0]
    assert u0 == pytest.approx(u_ref[0], abs=1e-6)
    np.testing.assert_allclose(z[:N], u_ref, atol=1e-4)
    np.testing.assert_allclose(z[-2:], [s_ref, sj_ref], atol=1e-6)


@requires("piqp")
def test_mpc_respects_its_constraints_when_they_can_be_met():
    """With an expensive jerk slack the exact penalty returns the hard-constrained solution:
    accelerating from far behind, u stays in range, jerk within J Tc, gap above g_min.

    (With the default, cheaper jerk slack the jerk limit yields in this large transient:
    comfort gives way, by design.)
    """
    mpc = make_mpc(jerk_slack_weights=(1e3, 1e3))
    u0, z = solve_one(mpc, [-5.0, -4.0], 0.0)
    p, N = mpc.params, mpc.params.horizon
    u = z[:N]
    x1 = predicted_states(mpc, [-5.0, -4.0], u)[:, 0]
    tol = 1e-6
    assert np.all(u >= ACCEL_LIMITS[0] - tol) and np.all(u <= ACCEL_LIMITS[1] + tol)
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], u]))) <= p.jerk_limit * 0.1 + tol)
    assert np.all(5.0 - x1 >= p.min_gap - tol)
    assert np.all(np.abs(z[-2:]) <= tol)
    assert u0 == pytest.approx(p.jerk_limit * p.control_period, abs=tol)


@requires("piqp")
def test_mpc_softens_the_gap_when_it_cannot_be_kept_and_keeps_the_accel_range():
    mpc = make_mpc()
    _, z = solve_one(mpc, [4.5, 4.0], 0.0)
    u = z[:mpc.params.horizon]
    assert z[-2] > 0.1                      # the gap is violated
    assert np.all(u >= ACCEL_LIMITS[0] - 1e-6)
    assert mpc.stats.failures == 0


@requires("piqp")
def test_screening_gives_the_qp_solution():
    """Where the unconstrained solution is feasible it is the QP's: screen on == off."""
    rng = np.random.default_rng(3)
    xhat = rng.normal(size=(40, 2)) * [0.5, 0.3]
    u_prev = rng.normal(size=40) * 0.2
    screened = KalmanMPC(filter_model(), LQ_WEIGHTS, H, ACCEL_LIMITS)
    plain = make_mpc()
    for mpc in (screened, plain):
        mpc.reset(40, rng)
    a = screened.solve_paths(xhat, u_prev)
    b = plain.solve_paths(xhat, u_prev)
    assert 0 < screened.stats.screened < 40     # both branches are exercised
    # piqp stops at its default accuracy (duality gap 1e-9 relative), a few 1e-6 on u.
    np.testing.assert_allclose(a, b, atol=1e-5)


@requires("piqp")
def test_failed_solve_is_counted_and_replaced_by_the_clipped_unconstrained_command():
    mpc = make_mpc()
    mpc.reset(1, np.random.default_rng(0))
    mpc._solver(0).settings.max_iter = 1
    u = mpc.solve_paths(np.array([[-5.0, -4.0]]), np.array([0.0]))
    assert mpc.stats.failures == 1
    assert u[0, 0] == pytest.approx(mpc.params.jerk_limit * mpc.params.control_period)


@requires("piqp")
def test_copies_share_the_stats_and_make_their_own_solvers():
    """simulate works on deep copies: they must share the statistics, and a controller that
    already holds (uncopyable) piqp solvers must still copy."""
    mpc = make_mpc()
    mpc.reset(2, np.random.default_rng(0))
    mpc.solve_paths(np.array([[-5.0, -4.0], [0.0, 0.0]]), np.zeros(2))
    twin = copy.deepcopy(mpc)
    assert twin.stats is mpc.stats
    assert twin._solvers == [None, None] and mpc._solvers[0] is not None
    xhat = np.array([[-5.0, -4.0], [0.0, 0.0]])
    # A fresh solver and a re-used one agree to rounding (piqp's iterates start afresh).
    np.testing.assert_allclose(twin.solve_paths(xhat, np.zeros(2)),
                               mpc.solve_paths(xhat, np.zeros(2)), rtol=0, atol=1e-12)


def test_mpc_rejects_a_control_period_that_is_not_a_multiple():
    with pytest.raises(ValueError, match="multiple"):
        KalmanMPC(filter_model(), LQ_WEIGHTS, 0.03, ACCEL_LIMITS)
    with pytest.raises(ValueError, match="accel_limits"):
        KalmanMPC(filter_model(), LQ_WEIGHTS, H, (1.0, 3.0))


# -- the controllers in the loop -------------------------------------------------------------
def test_kalman_controllers_are_in_the_study_registry():
    assert {"KF-PGC", "KF-LQR", "KF-MPC"} <= set(CONTROLLERS)


def test_kf_lqr_gain_is_the_ideal_perception_lq_gain():
    """control.lqr on (A, B) and the jump-system LQR of the reference agree: the chain does
    not enter the ACC dynamics, so estimation is all that separates the two rows."""
    setting = Setting.default(get_scenario(1), H)
    K_ref = lq_design(setting).gains
    for K in K_ref:
        np.testing.assert_allclose(kf_lqr(setting).gain, K, atol=1e-8)


@requires("filterpy")
def test_kf_lqr_commands_match_an_independent_kalman_filter():
    """filterpy's KalmanFilter, one per path, on the sampled model (Phi, Gamma, G G^T, C_i,
    R_i) and the simulated measurements gives the estimates the controller acted on."""
    from filterpy.kalman import KalmanFilter

    setting = Setting.default(get_scenario(3), H)
    ctrl = kf_lqr(setting)
    t = np.arange(41) * H
    sim = mjls.simulate(setting.plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=4, rng=2,
                        disturbance=get_scenario(3).disturbance(t), controller=ctrl)
    s = ctrl.sampled.stacked
    y, r, u = np.asarray(sim.outputs), np.asarray(sim.modes), np.asarray(sim.inputs)
    for p in range(4):
        kf = KalmanFilter(dim_x=2, dim_z=2, dim_u=1)
        kf.x, kf.P = np.array(INITIAL_STATE, dtype=float), np.array(ctrl.initial_cov, float)
        kf.F, kf.B = s.A[0], s.B[0]
        kf.Q = s.process_noise[0] @ s.process_noise[0].T
        for k in range(t.size):
            i = r[p, k]
            # Mode 0: the distance row of C_0 is zero, so updating with both channels is
            # the update with the speed channel alone (independent noises).
            kf.update(y[p, :, k], R=s.noise[i] @ s.noise[i].T, H=s.C[i])
            np.testing.assert_allclose(ctrl.gain @ kf.x, u[p, :, k], rtol=1e-9, atol=1e-9)
            kf.predict(u=u[p, :, k])


@requires("piqp")
def test_mpc_holds_its_command_between_control_instants():
    setting = Setting.default(get_scenario(2), H)
    mpc = CONTROLLERS["KF-MPC"](setting)
    t = np.arange(21) * H
    sim = mjls.simulate(setting.plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=5, rng=1,
                        disturbance=get_scenario(2).disturbance(t), controller=mpc)
    u = sim.inputs[:, 0, :]
    np.testing.assert_array_equal(u[:, 1::2], u[:, 0:-1:2])
    assert mpc.stats.decisions == 5 * 11
    assert np.all((u >= ACCEL_LIMITS[0] - 1e-6) & (u <= ACCEL_LIMITS[1] + 1e-6))


def test_kalman_lqr_rejects_switching_dynamics():
    base = filter_model()
    switching = mjls.MarkovJumpSystem(
        [base.A[0], 2 * base.A[0]], base.B[0], list(base.C), base.generator,
        noise=list(base.noise), process_noise=base.process_noise[0])
    with pytest.raises(ValueError, match="do not switch"):
        KalmanLQR(switching, LQ_WEIGHTS, H)


# -- the sweep -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_sweep_reports_every_rate_and_controller():
    res = misdetection_sweep([0.5, 6.0], controllers=["PGC", "KF-LQR"], n_paths=10,
                             horizon=2.0)
    assert res.q10.tolist() == [0.5, 6.0]
    assert set(res.rms_gap_error) == {"PGC", "KF-LQR"}
    np.testing.assert_allclose(res.misdetected_share, [0.5 / 4.5, 6.0 / 10.0])
    # More misdetection, less information: the filter's distance variance grows.
    assert res.filter_cov[1, 0, 0] > res.filter_cov[0, 0, 0]
    assert res.table().count("\n") == 3
    with pytest.raises(ValueError, match="controllers"):
        misdetection_sweep([1.0], controllers=["nope"])
    with pytest.raises(ValueError, match="q10"):
        misdetection_sweep([-1.0])


# -- the active-set shortcut -------------------------------------------------------------------
@pytest.mark.slow
@requires("piqp")
def test_active_set_shortcut_gives_the_piqp_commands_along_a_closed_loop():
    """A receding-horizon run with the shortcut equals the one without it (piqp accuracy),
    and the shortcut settles QPs on the way."""
    rng = np.random.default_rng(7)
    fast = KalmanMPC(filter_model(), LQ_WEIGHTS, H, ACCEL_LIMITS)
    slow = KalmanMPC(filter_model(), LQ_WEIGHTS, H, ACCEL_LIMITS, shortcut=False)
    for mpc in (fast, slow):
        mpc.reset(30, np.random.default_rng(0))
    x = rng.normal(size=(30, 2)) * [4.0, 3.0]
    u = np.zeros(30)
    for _ in range(25):
        a = fast.solve_paths(x, u)[:, 0]
        b = slow.solve_paths(x, u)[:, 0]
        np.testing.assert_allclose(a, b, atol=1e-5)
        x = x @ fast.Phi.T + np.outer(a, fast.Gamma[:, 0]) + rng.normal(size=x.shape) * 0.05
        u = a
    assert fast.stats.shortcuts > 0 and slow.stats.shortcuts == 0
    assert fast.stats.solves < slow.stats.solves


@requires("piqp")
@requires("cvxpy")
def test_a_verified_active_set_is_the_exact_optimum_and_a_wrong_one_is_refused():
    mpc = make_mpc()
    xhat, u_prev = np.array([-5.0, -4.0]), 0.0
    mpc.reset(1, np.random.default_rng(0))
    mpc.solve_paths(xhat[None], np.array([u_prev]))
    key = mpc._keys[0]
    assert key                                    # acceleration and jerk limits are active
    c, hl, hu = mpc._qp_vectors(xhat[None], np.array([u_prev]))
    lower = np.hstack([hl, mpc._xl[None]])
    upper = np.hstack([hu, mpc._xu[None]])
    z, ok = mpc._active.solve(key, c, lower, upper)
    assert ok[0]
    u_ref, s_ref, sj_ref, cost_ref = cvxpy_mpc(mpc, xhat, u_prev)
    assert piqp_objective(mpc, z[0], xhat, u_prev) == pytest.approx(cost_ref, rel=1e-9)
    np.testing.assert_allclose(z[0, :mpc.params.horizon], u_ref, atol=1e-4)
    np.testing.assert_allclose(z[0, -2:], [s_ref, sj_ref], atol=1e-6)
    # Every input at its upper bound is not optimal here: the check refuses it.
    N = mpc.params.horizon
    wrong = tuple(3 * N + j + 1 for j in range(N))
    assert not mpc._active.solve(wrong, c, lower, upper)[1][0]
    # Nor is the empty set (the unconstrained solution breaks the limits).
    assert not mpc._active.solve((), c, lower, upper)[1][0]


def test_shifted_active_set_moves_every_step_one_earlier():
    from mjls.acc.mpc import _ActiveSets

    N = 10
    # Row 2 of block 0 at its upper bound, row 0 of block 1 at its lower (it leaves),
    # the last step of block 3 (stays, and its predecessor joins), a slack bound (kept).
    key = (3, -(N + 1), 3 * N + N, -(4 * N + 1))
    assert _ActiveSets.shifted(key, N, 4) == (2, 3 * N + N - 1, 3 * N + N, -(4 * N + 1))
