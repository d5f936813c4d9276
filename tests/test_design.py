"""The design core: one pipeline, one result type, one status policy.

Mode-dependent designs are the detector-based ones with a perfect detector; every synthesis
returns a DesignResult; a numerical failure is a SolverError, never an InfeasibleError;
``solver_options`` is checked by every function that takes it.
"""

import numpy as np
import pytest
from conftest import requires

import mjls
from mjls import _sdp
from mjls.design.domain import CONTINUOUS, DISCRETE

pytestmark = requires("cvxpy")


def plant(dt=0.0):
    A = [[[0.0, 1.0], [-1.0, 0.5]], [[0.0, 1.0], [0.5, -1.0]]]
    P = [[0.8, 0.2], [0.3, 0.7]] if dt else [[-2.0, 2.0], [3.0, -3.0]]
    return mjls.MarkovJumpSystem(A, [[0.0], [1.0]], [np.eye(2), np.diag([1.0, 0.0])], P,
                                 noise=0.1 * np.eye(2), process_noise=[[0.0], [1.0]],
                                 disturbance=[[0.0], [1.0]], dt=dt)


ACC = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
                            [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
PERFECT = mjls.Detector.perfect(2)


def designs():
    """Every synthesis, as a call on ACC or the plant above."""
    sys = plant()
    return {
        "ssc": lambda **kw: mjls.ssc_synthesis(ACC, **kw),
        "pgc": lambda **kw: mjls.pgc_synthesis(ACC, 0.8, 0.1, 1.0, **kw),
        "detector_ssc": lambda **kw: mjls.detector_ssc_synthesis(ACC, PERFECT, **kw),
        "detector_pgc": lambda **kw: mjls.detector_pgc_synthesis(ACC, PERFECT, 0.8, 0.1, 1.0,
                                                                 **kw),
        "h2": lambda **kw: mjls.h2_synthesis(sys, feedback="output", **kw),
        "hinf": lambda **kw: mjls.hinf_synthesis(sys, feedback="output", **kw),
        # the detector designs' default performance output is C_i, the others' the state
        "detector_h2": lambda **kw: mjls.detector_h2_synthesis(sys, PERFECT, output="state",
                                                               **kw),
        "detector_hinf": lambda **kw: mjls.detector_hinf_synthesis(sys, PERFECT,
                                                                   output="state", **kw),
    }


SOLVER_OPTION_USERS = {
    **designs(),
    "pgc_sweep": lambda **kw: mjls.pgc_sweep(ACC, [0.8], 0.1, 1.0, **kw),
    "ubs_analysis": lambda **kw: mjls.ubs_analysis(
        ACC.feedback([[[0.0, -2.52]], [[-2.61, -1.76]]]), **kw),
    "hinf_norm": lambda **kw: mjls.hinf_norm(plant().feedback([[[-1.0, -1.0]]] * 2),
                                             input="disturbance", **{"method": "lmi", **kw}),
    "h2_certificate": lambda **kw: mjls.h2_certificate(plant().feedback([[[-1.0, -1.0]]] * 2),
                                                       input="process_noise", **kw),
}


# -- solver_options ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(SOLVER_OPTION_USERS))
@pytest.mark.parametrize("options", [{"bogus": 1}, [1], {1: 2}])
def test_bad_solver_options_are_a_value_error_naming_the_argument(name, options):
    with pytest.raises(ValueError, match="solver_options"):
        SOLVER_OPTION_USERS[name](solver_options=options)


def test_check_solver_options():
    assert _sdp.check_solver_options(None) == {}
    options = {"max_iter": 50}
    checked = _sdp.check_solver_options(options)
    assert checked == options and checked is not options


# -- the status policy ----------------------------------------------------------------------------
def test_solver_error_is_not_an_infeasible_error():
    assert issubclass(mjls.SolverError, RuntimeError)
    assert not issubclass(mjls.SolverError, mjls.InfeasibleError)
    assert not issubclass(mjls.InfeasibleError, mjls.SolverError)


@pytest.mark.parametrize("status", ["optimal_inaccurate", "infeasible_inaccurate",
                                    "unbounded_inaccurate", "user_limit", "solver_error"])
def test_unproven_statuses_are_solver_errors_naming_solver_status_and_remedy(status):
    with pytest.raises(mjls.SolverError) as info:
        _sdp.judge(status, "a design", "CLARABEL")
    err = info.value
    assert (err.solver, err.status) == ("CLARABEL", status)
    text = str(err)
    assert "CLARABEL" in text and repr(status) in text
    assert "solver='SCS'" in text and "scaled" in text


@pytest.mark.parametrize("status", ["infeasible", "unbounded"])
def test_proven_statuses_are_infeasible_errors(status):
    with pytest.raises(mjls.InfeasibleError) as info:
        _sdp.judge(status, "a design", "CLARABEL")
    assert info.value.status == status and "solver=" not in str(info.value)
    _sdp.judge("optimal", "a design", "CLARABEL")   # returns


def test_a_crash_is_a_solver_error():
    import cvxpy as cp

    class Crashing:
        def solve(self, **kwargs):
            raise cp.error.SolverError("boom")

    with pytest.raises(mjls.SolverError, match="boom") as info:
        _sdp.run(Crashing(), "CLARABEL", None, "a design", cp)
    assert info.value.status == "solver_error" and info.value.solver == "CLARABEL"
    assert not hasattr(_sdp, "solve") and not hasattr(_sdp, "require_optimal")


@pytest.mark.parametrize("status", ["infeasible", "unbounded", "optimal_inaccurate"])
def test_a_problem_known_feasible_proves_nothing_by_its_status(status):
    with pytest.raises(mjls.SolverError) as info:
        _sdp.judge(status, "an analysis", "CLARABEL", feasible="the loop is stable")
    err = info.value
    assert not isinstance(err, mjls.InfeasibleError) and err.status == status
    assert "the loop is stable" in str(err) and "solver='SCS'" in str(err)
    _sdp.judge("optimal", "an analysis", "CLARABEL", feasible="the loop is stable")


@pytest.mark.parametrize("name", ["ubs_analysis", "hinf_norm", "h2_certificate", "pgc_sweep"])
def test_a_crash_in_an_analysis_is_a_solver_error(monkeypatch, name):
    from _solver_faults import break_solver

    break_solver(monkeypatch, "crash")
    if name == "pgc_sweep":   # a sweep records a failed point, with the crash's status
        row = SOLVER_OPTION_USERS[name]().table[0]
        assert not row["feasible"] and row["status"] == "solver_error"
        assert "injected solver crash" in row["message"]
        return
    with pytest.raises(mjls.SolverError, match="injected solver crash") as info:
        SOLVER_OPTION_USERS[name]()
    assert (info.value.solver, info.value.status) == ("CLARABEL", "solver_error")


def test_candidate_policy_accepts_only_points_with_values():
    import cvxpy as cp

    x = cp.Variable()
    assert not _sdp.is_candidate("optimal_inaccurate", x)
    x.value = 1.0
    assert _sdp.is_candidate("optimal_inaccurate", x) and _sdp.is_candidate("optimal", x)
    assert not _sdp.is_candidate("infeasible_inaccurate", x)


# -- one result type --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def results():
    return {name: call() for name, call in designs().items()}


@pytest.mark.parametrize("name", sorted(designs()))
def test_every_synthesis_returns_one_result_type(results, name):
    res = results[name]
    assert isinstance(res, mjls.DesignResult) and res.verified is True
    assert isinstance(res.gains, tuple) and all(not K.flags.writeable for K in res.gains)
    assert isinstance(res.closed_loop, mjls.MarkovJumpSystem)
    assert res.method == "lmi-congruence" and res.feedback == "output"
    assert isinstance(res.solver, mjls.SolverFacts)
    assert res.solver.status == res.status == "optimal" and res.solver.solve_time > 0
    assert res.solver.sizes["largest_cone"] >= 2
    assert res.abscissa == pytest.approx(mjls.ms_stability(res.closed_loop).abscissa)
    assert res.abscissa < 0 and res.certificate is not None
    assert (res.outputs is not None) == name.startswith("detector")
    text, markup = repr(res), res._repr_html_()
    assert "verified" in text and "<table>" in markup


def test_lqr_returns_the_result_type_with_the_loop_as_a_field():
    sys = plant()
    res = mjls.lqr(sys, np.eye(2), 1.0)
    assert isinstance(res, mjls.DesignResult) and isinstance(res, mjls.LQRResult)
    assert res.criterion == "LQR" and res.feedback == "state" and res.solver is None
    assert isinstance(res.gains, tuple)
    for i in range(2):
        np.testing.assert_allclose(res.closed_loop.A[i], sys.A[i] + sys.B[i] @ res.gains[i])
    assert res.abscissa == res.stability.abscissa < 0
    assert repr(res).startswith("LQRResult: 2 modes") and "<table>" in res._repr_html_()


# -- the perfect detector is the mode-dependent design --------------------------------------------
@pytest.mark.parametrize(("mode", "detector"), [("ssc", "detector_ssc"),
                                                ("pgc", "detector_pgc"),
                                                ("hinf", "detector_hinf"),
                                                ("h2", "detector_h2")])
def test_perfect_detector_designs_equal_mode_dependent_ones(results, mode, detector):
    a, b = results[mode], results[detector]
    np.testing.assert_allclose(np.stack(a.gains), np.stack(b.gains), rtol=1e-9, atol=1e-12)
    if a.norm is not None:
        assert b.norm == pytest.approx(a.norm, rel=1e-9)
    else:
        assert b.exact == pytest.approx(a.exact, rel=1e-12)


def test_pgc_reproduces_the_paper_gains_through_both_entry_points(results):
    for name in ("pgc", "detector_pgc"):
        K = [np.round(Ki, 2) + 0.0 for Ki in results[name].gains]
        np.testing.assert_array_equal(K[0], [[0.0, -2.52]])
        np.testing.assert_array_equal(K[1], [[-2.61, -1.76]])


# -- the time domain ----------------------------------------------------------------------------
@pytest.mark.parametrize("domain", [CONTINUOUS, DISCRETE])
def test_coupling_and_lyapunov_map_against_explicit_sums(domain):
    rng = np.random.default_rng(3)
    N, n = 3, 2
    A = rng.standard_normal((N, n, n))
    M = rng.standard_normal((N, n, n))
    P = M @ np.swapaxes(M, 1, 2) + np.eye(n)
    Q = rng.uniform(0.1, 1.0, (N, N))
    if domain.discrete:
        Q /= Q.sum(axis=1, keepdims=True)
    else:
        np.fill_diagonal(Q, 0.0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
    E = domain.coupling(P, Q)
    Qcal, _ = domain.lyapunov(A, P, Q)
    for i in range(N):
        Ei = sum(Q[i, j] * P[j] for j in range(N))
        np.testing.assert_allclose(E[i], Ei, atol=1e-12)
        expected = A[i].T @ Ei @ A[i] - P[i] if domain.discrete \
            else A[i].T @ P[i] + P[i] @ A[i] + Ei
        np.testing.assert_allclose(Qcal[i], expected, atol=1e-12)


def test_lyapunov_map_of_the_exact_gramian_is_minus_the_weight():
    # An independent route: the stationary Gramian of a stable one-mode loop solves the
    # Lyapunov equation of scipy; the map must return -I on it.
    import scipy.linalg

    A = np.array([[-1.0, 2.0], [0.0, -3.0]])
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))
    Qcal, _ = CONTINUOUS.lyapunov(A[None], P[None], np.zeros((1, 1)))
    np.testing.assert_allclose(Qcal[0], -np.eye(2), atol=1e-12)
    Ad = 0.5 * A / 3
    Pd = scipy.linalg.solve_discrete_lyapunov(Ad.T, np.eye(2))
    Qd, _ = DISCRETE.lyapunov(Ad[None], Pd[None], np.ones((1, 1)))
    np.testing.assert_allclose(Qd[0], -np.eye(2), atol=1e-12)
