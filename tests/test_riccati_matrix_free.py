"""The matrix-free path of ``mjls.lqr``: its accelerations leave the answer unchanged.

Claims, on seeded instances above ``mjls._lyapunov.DENSE_LIMIT`` second-moment unknowns
(open-loop unstable, several start-up sweeps): the inexact, warm-started Newton iteration
ends at the P and gains of exact solves from zero (1e-10 relative), in continuous and in
discrete time; Kleinman steps in the start-up sweeps solve the decoupled Riccati equations
that ``solve_continuous_are`` solves and lead to the same sweeps and answer; the start-up
test from loose cost solves agrees with the exact mean-square stability test on every gain
it decides and stops at the same sweep as the exact test; the fallbacks (exact Newton after
a failed inexact run, the exact start-up test after slow cost solves) give the same answer;
a GMRES solve started from a guess reaches the solution of one started from zero.
"""

import numpy as np
import pytest
import scipy.linalg

import mjls
from mjls import _lyapunov
from mjls.exceptions import InfeasibleError
from mjls.riccati import _newton, _solver, _startup

#: The settings of the former method (exact test after every sweep, CARE in every sweep,
#: exact Newton steps from zero).
FORMER = {"STARTUP_TEST": "exact", "SWEEP_METHOD": "care", "NEWTON_FORCING": 0.0}

#: The private module of mjls.riccati that owns each setting.
HOME = {"STARTUP_TEST": _startup, "SWEEP_METHOD": _startup, "NEWTON_FORCING": _newton,
        "DISCRETE_METHOD": _solver}


def unstable_system(seed, n=10, N=4, m=2, discrete=False):
    """Random open-loop mean-square-unstable MJLS with N n^2 > DENSE_LIMIT unknowns."""
    assert N * n * n > _lyapunov.DENSE_LIMIT
    rng = np.random.default_rng(seed)
    if discrete:
        A = 1.05 * rng.standard_normal((N, n, n)) / np.sqrt(n)
        chain = rng.uniform(0.5, 2.0, (N, N))
        chain /= chain.sum(axis=1, keepdims=True)
    else:
        A = rng.standard_normal((N, n, n)) / np.sqrt(n)
        chain = rng.uniform(0.5, 2.0, (N, N))
        np.fill_diagonal(chain, 0.0)
        np.fill_diagonal(chain, -chain.sum(axis=1))
    B = rng.standard_normal((N, n, m))
    return mjls.MarkovJumpSystem(list(A), list(B), np.eye(n), chain, dt=True if discrete else 0)


def solve(sys, settings=(), Q=None):
    """``mjls.lqr`` with unit weights (or state weight Q) under the given module settings."""
    Q = np.eye(sys.nstates) if Q is None else Q
    with pytest.MonkeyPatch.context() as patch:
        for name, value in dict(settings).items():
            patch.setattr(HOME[name], name, value)
        return mjls.lqr(sys, Q, np.eye(sys.ninputs))


def assert_same(a, b, rel=1e-10):
    assert a.stability.stable and b.stability.stable
    assert a.residual <= 1e-12 and b.residual <= 1e-12
    for x, y in zip(a.P + a.gains, b.P + b.gains, strict=True):
        err = np.abs(x - y).max()
        assert err <= rel * np.abs(y).max(), f"max error {err:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_current_and_former_method_give_the_same_answer(seed):
    sys = unstable_system(seed)
    new = solve(sys)
    old = solve(sys, FORMER)
    assert new.startup_iterations == old.startup_iterations >= 2
    assert_same(new, old)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3])
def test_inexact_warm_started_newton_is_exact_newton(seed):
    sys = unstable_system(seed)
    inexact = solve(sys)
    exact = solve(sys, {"NEWTON_FORCING": 0.0})
    assert_same(inexact, exact)


def test_inexact_newton_in_discrete_time():
    sys = unstable_system(4, n=9, discrete=True)
    inexact = solve(sys, {"DISCRETE_METHOD": "newton"})
    exact = solve(sys, {"DISCRETE_METHOD": "newton", "NEWTON_FORCING": 0.0})
    assert inexact.iteration == exact.iteration == "newton"
    assert_same(inexact, exact)


@pytest.mark.slow
def test_failed_inexact_newton_falls_back_to_exact_steps(monkeypatch):
    sys = unstable_system(1)
    reference = solve(sys, {"NEWTON_FORCING": 0.0})
    newton, forcings = _newton.newton, []

    def failing(prob, K, tol, maxiter, forcing=0.0, P=None):
        forcings.append(forcing)
        if forcing > 0.0:
            raise InfeasibleError("inexact step failed", status="numerical failure")
        return newton(prob, K, tol, maxiter, forcing, P)

    monkeypatch.setattr(_newton, "newton", failing)
    res = mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))
    assert forcings == [_newton.NEWTON_FORCING, 0.0]
    assert_same(res, reference, rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_kleinman_sweeps_are_care_sweeps(seed):
    sys = unstable_system(seed)
    kleinman = solve(sys)
    care = solve(sys, {"SWEEP_METHOD": "care"})
    assert kleinman.startup_iterations == care.startup_iterations
    assert_same(kleinman, care)


def test_kleinman_steps_solve_the_decoupled_riccati_equation():
    rng = np.random.default_rng(7)
    n, m = 8, 2
    A = rng.standard_normal((n, n)) - 0.5 * np.eye(n)
    B = rng.standard_normal((n, m))
    R, S = np.eye(m), 0.1 * rng.standard_normal((n, m))
    L = rng.standard_normal((n, n))
    Q0, Q1 = np.eye(n), np.eye(n) + L @ L.T
    previous = scipy.linalg.solve_continuous_are(A, B, Q0, R, s=S)
    X = _startup._decoupled_kleinman(A, B, Q1, R, S, previous)
    reference = scipy.linalg.solve_continuous_are(A, B, Q1, R, s=S)
    np.testing.assert_allclose(X, reference, rtol=0, atol=1e-11 * np.abs(reference).max())


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_cost_certificate_agrees_with_the_exact_test(monkeypatch, seed):
    sys = unstable_system(seed)
    certificate, seen = _startup._cost_certificate, []

    def recording(prob, K, shift):
        out = certificate(prob, K, shift)
        seen.append((out[0], mjls.ms_stability(prob.loop(K)).stable))
        return out

    monkeypatch.setattr(_startup, "_cost_certificate", recording)
    res = mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))
    decided = [(verdict > 0, stable) for verdict, stable in seen if verdict != 0]
    assert decided and all(a == b for a, b in decided)
    assert seen[-1][0] == 1 and res.stability.stable


@pytest.mark.slow
def test_cost_certificate_with_a_singular_state_weight():
    sys = unstable_system(2)
    Q = np.zeros((sys.nstates, sys.nstates))
    new = solve(sys, Q=Q)
    old = solve(sys, FORMER, Q=Q)
    assert new.startup_iterations == old.startup_iterations
    assert_same(new, old)


@pytest.mark.slow
def test_slow_cost_solves_fall_back_to_the_exact_test_on_powers_of_two(monkeypatch):
    sys = unstable_system(0)
    reference = solve(sys, FORMER)
    exact, tested = _startup._stabilises, []

    def counting(prob, K):
        tested.append(True)
        return exact(prob, K)

    monkeypatch.setattr(_startup, "_quick_sign", lambda prob, K: 0)
    monkeypatch.setattr(_startup, "_cost_certificate", lambda prob, K, shift: (0, None, False))
    monkeypatch.setattr(_startup, "_stabilises", counting)
    res = mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))
    # The former method stops at sweep s; the exact test now runs at sweeps 4, 8, 16, ...
    s = reference.startup_iterations
    power = 4
    while power < s:
        power *= 2
    assert res.startup_iterations == power
    assert len(tested) == int(np.log2(power)) - 1
    assert_same(res, reference)


@pytest.mark.parametrize("discrete", [False, True])
def test_gmres_from_a_guess_reaches_the_same_solution(discrete):
    rng = np.random.default_rng(9)
    N, n = 3, 11
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) - (0.0 if discrete else 1.5) * np.eye(n)
    if discrete:
        A *= 0.5
        Q = rng.uniform(0.5, 2.0, (N, N))
        Q /= Q.sum(axis=1, keepdims=True)
        shift = 1.0
    else:
        Q = rng.uniform(0.5, 2.0, (N, N))
        np.fill_diagonal(Q, 0.0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
        shift = 0.0
    rhs = -np.broadcast_to(np.eye(n), (N, n, n))
    cold, info = _lyapunov.gmres_shifted(A, Q, discrete, shift, rhs, rtol=1e-13)
    assert info == 0
    guess = cold + 1e-3 * rng.standard_normal(cold.shape)
    warm, info = _lyapunov.gmres_shifted(A, Q, discrete, shift, rhs, rtol=1e-13, x0=guess)
    assert info == 0
    np.testing.assert_allclose(warm, cold, rtol=0, atol=1e-10 * np.abs(cold).max())
    # Started at the solution, it stays there.
    again, info = _lyapunov.gmres_shifted(A, Q, discrete, shift, rhs, rtol=1e-8, x0=cold)
    assert info == 0 and np.array_equal(again, cold)


@pytest.mark.parametrize("discrete", [False, True])
def test_dense_cost_solve_of_the_game_is_the_matrix_free_one(discrete):
    """Between DENSE_LIMIT and the game's COST_DENSE_LIMIT the level tests' cost solves are
    Kronecker solves: the same cost as GMRES's (and as the Lyapunov equation's residual)."""
    from mjls.riccati._game import COST_DENSE_LIMIT

    rng = np.random.default_rng(11)
    N, n = 4, 10
    assert _lyapunov.DENSE_LIMIT < N * n**2 <= COST_DENSE_LIMIT
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) - (0.0 if discrete else 1.5) * np.eye(n)
    Q = rng.uniform(0.5, 2.0, (N, N))
    if discrete:
        A *= 0.5
        Q /= Q.sum(axis=1, keepdims=True)
    else:
        np.fill_diagonal(Q, 0.0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
    W = rng.standard_normal((N, n, n))
    W = W @ np.swapaxes(W, 1, 2)
    iterative = _newton.solve_cost(A, Q, discrete, W)
    dense = _newton.solve_cost(A, Q, discrete, W, dense_limit=COST_DENSE_LIMIT)
    np.testing.assert_allclose(dense, iterative, rtol=0, atol=1e-9 * np.abs(dense).max())
    EY = np.einsum("ij,jab->iab", Q, dense)
    At = np.swapaxes(A, 1, 2)
    residual = (At @ EY @ A - dense + W) if discrete else (At @ dense + dense @ A + EY + W)
    assert np.abs(residual).max() <= 1e-10 * np.abs(W).max()


def _ct_loop(rng, N, n):
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
    Q = rng.uniform(0.5, 2.0, (N, N))
    np.fill_diagonal(Q, 0.0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    W = rng.standard_normal((N, n, n))
    return A, Q, W @ np.swapaxes(W, 1, 2)


def test_eigenvector_preconditioned_cost_solve_is_the_bartels_stewart_one():
    """Continuous time, well-conditioned eigenvectors: the right-preconditioned GMRES
    (EigenLyapunov) gives the Kronecker solve's cost and the splitting GMRES's, from zero
    and from a guess, with the equation's residual at the rounding level."""
    rng = np.random.default_rng(12)
    N, n = 4, 12
    A, Q, W = _ct_loop(rng, N, n)
    assert _newton.EigenLyapunov.of(np.swapaxes(A, 1, 2)) is not None
    dense = _newton.solve_cost(A, Q, False, W, dense_limit=N * n**2)
    cold = _newton.solve_cost(A, Q, False, W, dense_limit=0)
    split = _lyapunov.gmres_shifted(np.swapaxes(A, 1, 2), Q.T, False, 0.0, -W, rtol=1e-12)[0]
    guess = dense + 1e-3 * np.abs(dense).max() * rng.standard_normal(dense.shape)
    warm = _newton.solve_cost(A, Q, False, W, x0=guess, dense_limit=0)
    for X in (cold, split, warm):
        np.testing.assert_allclose(X, dense, rtol=0, atol=1e-11 * np.abs(dense).max())
    EY = np.einsum("ij,jab->iab", Q, cold)
    residual = np.swapaxes(A, 1, 2) @ cold + cold @ A + EY + W
    assert np.abs(residual).max() <= 1e-10 * np.abs(W).max()


def test_ill_conditioned_eigenvectors_keep_the_bartels_stewart_splitting():
    """A mode with a near-Jordan block has eigenvectors of condition about 1e8: no
    EigenLyapunov, and the cost solve (the splitting's GMRES) is still the dense one."""
    rng = np.random.default_rng(13)
    N, n = 3, 6
    A, Q, W = _ct_loop(rng, N, n)
    A[0] = -np.eye(n) + np.diag(np.ones(n - 1), 1) + 1e-8 * np.diag(np.arange(n))
    assert _newton.EigenLyapunov.of(np.swapaxes(A, 1, 2)) is None
    dense = _newton.solve_cost(A, Q, False, W, dense_limit=N * n**2)
    iterative = _newton.solve_cost(A, Q, False, W, dense_limit=0)
    np.testing.assert_allclose(iterative, dense, rtol=0, atol=1e-10 * np.abs(dense).max())
