"""Tests of mjls.intermittent: Sinopoli et al. (2004) bounds and Gilbert-Elliott Monte Carlo."""

import numpy as np
import pytest
from conftest import requires

import mjls

TOL = 1e-4


def random_unstable(n, seed, radius=1.3):
    """A random n x n matrix rescaled to spectral radius ``radius``."""
    A = np.random.default_rng(seed).normal(size=(n, n))
    return A * radius / np.max(np.abs(np.linalg.eigvals(A)))


# -- the critical arrival probability -------------------------------------------------------
@requires("cvxpy")
def test_scalar_critical_probability_is_one_minus_one_over_a_squared():
    """a = 1.2, c = 1: lambda_c = 1 - 1/1.44, and the bisection brackets it within tol."""
    res = mjls.critical_arrival_probability([[1.2]], [[1.0]], tol=TOL)
    exact = 1 - 1 / 1.44
    assert res.lower == pytest.approx(exact, abs=1e-15)
    assert res.upper - res.bracket[0] <= TOL
    assert exact <= res.upper <= exact + TOL


@requires("cvxpy")
@pytest.mark.parametrize(("n", "seed"), [(2, 0), (2, 1), (3, 2)])
def test_bounds_coincide_for_invertible_C(n, seed):
    """With C invertible the LMI bound equals 1 - 1/rho(A)^2 (Sinopoli et al., Sec. VI)."""
    A = random_unstable(n, seed)
    C = np.random.default_rng(50 + seed).normal(size=(n, n)) + 2 * np.eye(n)
    res = mjls.critical_arrival_probability(A, C, tol=TOL)
    exact = 1 - 1 / 1.3**2
    assert res.lower == pytest.approx(exact, abs=1e-12)
    assert exact <= res.upper <= exact + TOL


@requires("cvxpy")
def test_lmi_certificate_gain_bounds_the_covariance_at_the_upper_bound():
    """The certificate's gain K gives F = A + K C with (1-l) A X A' + l F X F' < X at l = upper.

    Checked independently of the LMI: the linear map X -> (1-l) A X A^T + l F X F^T has
    spectral radius below 1, so the covariance recursion with that fixed gain is bounded.
    """
    A = np.array([[1.25, 1.0], [0.0, 0.9]])
    C = np.array([[1.0, 0.0]])
    res = mjls.critical_arrival_probability(A, C, tol=TOL)
    assert res.lower <= res.upper
    lam = res.upper
    F = A + res.gain @ C
    M = (1 - lam) * np.kron(A, A) + lam * np.kron(F, F)
    assert np.max(np.abs(np.linalg.eigvals(M))) < 1


@requires("cvxpy")
def test_stable_system_has_critical_probability_zero():
    res = mjls.critical_arrival_probability([[0.5, 0.2], [0.0, 0.8]], [[1.0, 0.0]])
    assert res.lower == 0.0 and res.upper == 0.0


@requires("cvxpy")
def test_undetectable_pair_is_rejected():
    A = np.diag([1.2, 1.1])
    with pytest.raises(ValueError, match="not detectable"):
        mjls.critical_arrival_probability(A, [[1.0, 0.0]])


# -- expected covariance bounds, i.i.d. arrivals -----------------------------------------------
def test_lower_bound_is_the_lyapunov_solution():
    A = random_unstable(2, 3, radius=1.15)
    Q = np.eye(2)
    lam = 0.6
    b = mjls.expected_covariance_bounds(A, [[1.0, 0.5]], Q, [[0.5]], lam)
    np.testing.assert_allclose(b.lower, (1 - lam) * A @ b.lower @ A.T + Q, atol=1e-10)
    assert np.linalg.eigvalsh(b.upper - b.lower)[0] >= -1e-10


def test_upper_bound_solves_the_modified_riccati_equation():
    A = random_unstable(2, 4, radius=1.15)
    C, Q, R, lam = np.array([[1.0, 0.5]]), np.eye(2), np.array([[0.5]]), 0.6
    V = mjls.expected_covariance_bounds(A, C, Q, R, lam).upper
    gain_term = A @ V @ C.T @ np.linalg.solve(C @ V @ C.T + R, C @ V @ A.T)
    np.testing.assert_allclose(V, A @ V @ A.T + Q - lam * gain_term, atol=1e-9)


def test_bounds_coincide_for_invertible_C_without_measurement_noise():
    """C invertible and R = 0: g_lambda(V) = (1 - lambda) A V A^T + Q, so V_bar = S_bar."""
    A = random_unstable(2, 5, radius=1.2)
    b = mjls.expected_covariance_bounds(A, np.eye(2), np.eye(2), np.zeros((2, 2)), 0.7)
    np.testing.assert_allclose(b.upper, b.lower, rtol=1e-9)


def test_below_the_critical_value_there_is_no_bound():
    with pytest.raises(ValueError, match="unbounded"):
        mjls.expected_covariance_bounds([[1.2]], [[1.0]], [[1.0]], [[1.0]], 0.3)


def test_monte_carlo_mean_lies_between_the_bounds():
    """I.i.d. arrivals: S_bar <= E[P] <= V_bar, with 4.5 standard errors of slack.

    The parameters keep the fourth moment finite ((1 - lambda) a^4 = 0.62 < 1), so the
    standard error is meaningful; with R = 1 both bounds are strict (1.40 and 2.57).
    """
    lam = 0.8
    b = mjls.expected_covariance_bounds([[1.2]], [[1.0]], [[1.0]], [[1.0]], lam)
    mc = mjls.gilbert_elliott_covariance([[1.2]], [[1.0]], [[1.0]], [[1.0]],
                                         [[1 - lam, lam], [1 - lam, lam]], 150,
                                         n_paths=4000, rng=3)
    mean, se = mc.steady[0, 0], mc.stderr[-1, 0, 0]
    assert b.lower[0, 0] + 4.5 * se < b.upper[0, 0] - 4.5 * se
    assert b.lower[0, 0] - 4.5 * se <= mean <= b.upper[0, 0] + 4.5 * se


# -- Markovian arrivals -------------------------------------------------------------------------
@pytest.mark.slow
def test_gilbert_elliott_lower_bound_is_exact_for_invertible_C_and_no_noise():
    """C invertible, R = 0: P_{t+1} = (1 - gamma_t) A P_t A^T + Q exactly, the second moment
    of a jump linear system.  Monte Carlo of the Riccati recursion and the exact stationary
    moment of mjls.steady_state_moment agree within 4.5 standard errors per entry."""
    A = random_unstable(2, 6, radius=1.2)
    T = [[0.3, 0.7], [0.2, 0.8]]
    mc = mjls.gilbert_elliott_covariance(A, np.eye(2), np.eye(2), np.zeros((2, 2)), T, 120,
                                         n_paths=4000, rng=9)
    assert mc.arrival_rate == pytest.approx(0.7 / 0.9)
    assert np.all(np.abs(mc.steady - mc.lower) <= 4.5 * mc.stderr[-1] + 1e-12)


def test_gilbert_elliott_lower_bound_reduces_to_s_bar_for_iid_arrivals():
    """Two formulations of the same bound: the jump system's moment and the Lyapunov S_bar."""
    A, C, Q, R, lam = [[1.2]], [[1.0]], [[1.0]], [[1.0]], 0.7
    mc = mjls.gilbert_elliott_covariance(A, C, Q, R, [[1 - lam, lam], [1 - lam, lam]], 5,
                                         n_paths=10, rng=0)
    b = mjls.expected_covariance_bounds(A, C, Q, R, lam)
    np.testing.assert_allclose(mc.lower, b.lower, rtol=1e-10)


def test_bursty_losses_cost_more_than_iid_losses_at_the_same_rate():
    """Same arrival rate 2/3; losses in bursts give a larger mean covariance (seeded)."""
    args = ([[1.2]], [[1.0]], [[1.0]], [[1.0]])
    bursty = mjls.gilbert_elliott_covariance(*args, [[0.5, 0.5], [0.25, 0.75]], 150,
                                             n_paths=4000, rng=1)
    iid = mjls.gilbert_elliott_covariance(*args, [[1 / 3, 2 / 3], [1 / 3, 2 / 3]], 150,
                                          n_paths=4000, rng=2)
    gap = bursty.steady[0, 0] - iid.steady[0, 0]
    assert gap > 4.5 * np.hypot(bursty.stderr[-1, 0, 0], iid.stderr[-1, 0, 0])


def test_monte_carlo_is_reproducible_and_validates_input():
    args = ([[1.2]], [[1.0]], [[1.0]], [[1.0]], [[0.5, 0.5], [0.25, 0.75]], 20)
    a = mjls.gilbert_elliott_covariance(*args, n_paths=50, rng=4)
    b = mjls.gilbert_elliott_covariance(*args, n_paths=50, rng=4)
    np.testing.assert_array_equal(a.mean, b.mean)
    with pytest.raises(ValueError, match="transition"):
        mjls.gilbert_elliott_covariance(*args[:4], [[0.5, 0.6], [0.2, 0.8]], 20)
    with pytest.raises(ValueError, match="steps"):
        mjls.gilbert_elliott_covariance(*args[:5], 0)
    with pytest.raises(ValueError, match="R must be positive semidefinite"):
        mjls.gilbert_elliott_covariance(*args[:3], [[-1.0]], *args[4:])


# -- the SDP core: solver choice, status policy, optional dependency ------------------------
@requires("cvxpy")
def test_unknown_solver_is_a_value_error_naming_solver():
    with pytest.raises(ValueError, match="solver 'FOO' is not a cvxpy solver name"):
        mjls.critical_arrival_probability([[1.2]], [[1.0]], solver="FOO")
    with pytest.raises(ValueError, match="'HIGHS' cannot solve semidefinite"):
        mjls.critical_arrival_probability([[1.2]], [[1.0]], solver="HIGHS")
    res = mjls.critical_arrival_probability([[1.2]], [[1.0]], solver="clarabel")
    assert res.solver == "CLARABEL"


@requires("cvxpy")
def test_only_an_optimal_status_is_accepted(monkeypatch):
    # the status policy of the LMI functions: optimal_inaccurate is a numerical failure
    import mjls.intermittent

    monkeypatch.setattr(mjls.intermittent, "run",
                        lambda problem, solver, options, what, cp: ("optimal_inaccurate", 0.0))
    with pytest.raises(mjls.SolverError) as info:
        mjls.critical_arrival_probability([[1.2]], [[1.0]])
    assert not isinstance(info.value, mjls.InfeasibleError)
    assert (info.value.solver, info.value.status) == ("CLARABEL", "optimal_inaccurate")
    assert "numerical failure" in str(info.value)


@requires("cvxpy")
@pytest.mark.parametrize("fault", ["crash", "infeasible", "unbounded", "user_limit"])
def test_every_solver_failure_is_a_solver_error(monkeypatch, fault):
    """The margin problem is always feasible and bounded: no status proves anything."""
    from _solver_faults import break_solver

    break_solver(monkeypatch, fault)
    with pytest.raises(mjls.SolverError) as info:
        mjls.critical_arrival_probability([[1.5, 1.0], [0.0, 0.5]], [[1.0, 0.0]])
    err = info.value
    assert not isinstance(err, mjls.InfeasibleError)
    assert (err.solver, err.status) == ("CLARABEL",
                                        "solver_error" if fault == "crash" else fault)
    assert "solver='SCS'" in str(err)


def test_import_error_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "cvxpy", None)
    with pytest.raises(ImportError, match=r'critical_arrival_probability needs cvxpy.*'
                                          r'pip install "mjls\[lmi\]"'):
        mjls.critical_arrival_probability([[1.2]], [[1.0]])


@pytest.mark.slow
@requires("cvxpy")
def test_result_summaries_are_short_and_use_attribute_names():
    crit = mjls.critical_arrival_probability([[1.5, 1.0], [0.0, 0.5]], [[1.0, 0.0]])
    bounds = mjls.expected_covariance_bounds([[1.2]], [[1.0]], [[1.0]], [[1.0]], 0.9)
    mc = mjls.gilbert_elliott_covariance([[1.2]], [[1.0]], [[1.0]], [[1.0]],
                                         [[0.5, 0.5], [0.25, 0.75]], 500, rng=0)
    for result, names in [(crit, ("lower", "upper", "bracket", "gain")),
                          (bounds, ("lower", "upper", "arrival_probability")),
                          (mc, ("steady", "lower", "arrival_rate", "n_paths"))]:
        text = repr(result)
        assert len(text) < 800 and text.count("\n") < 10
        for name in names:
            assert f"\n  {name} " in text
        assert "<table>" in result._repr_html_()
    assert f"{crit.upper:.6g}" in repr(crit)
    assert f"{bounds.upper[0, 0]:.4g}" in repr(bounds)
