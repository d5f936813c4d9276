"""H-infinity by coupled game Riccati equations: the level test, the norm, state feedback.

References written here or taken from elsewhere: scipy's algebraic Riccati solvers with an
indefinite weight (one mode), python-control's SLICOT norm (one mode), the SDP of the
bounded real lemma (``method='lmi'``, N modes) and the SDP synthesis of
``mjls.hinf_synthesis``.
"""

import functools
import importlib.util

import control
import numpy as np
import pytest
import scipy.linalg
from _systems import random_chain as chain
from _systems import stable_modes as stable
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls
from mjls.hinf import brl_blocks
from mjls.norm_synthesis import NORM_RTOL
from mjls.riccati._bounded_real import (
    MATRIX_FREE_UPPER_RTOL,
    UPPER_RTOL,
    _wide_blocks,
    next_level,
    strictly_feasible,
    upper_target,
)
from mjls.riccati._game import GameProblem, cost_dense_limit, solve_game
from mjls.riccati._hinf_feedback import _sign_level, hinf_state_feedback

#: The subject of this file: hinf_norm by coupled Riccati level tests.
riccati_norm = functools.partial(mjls.hinf_norm, method="riccati")

HAS_SLYCOT = importlib.util.find_spec("slycot") is not None
SEEDS = st.integers(0, 2**32 - 1)
DTS = st.sampled_from([0.0, 1.0])


def one_mode(A, E, C, dt):
    return mjls.MarkovJumpSystem(A, E, C, [[1.0]] if dt else [[0.0]], dt=dt)


def slicot(A, E, C, dt):
    sys = control.ss(A, E, C, np.zeros((C.shape[0], E.shape[1])), dt=dt if dt else 0)
    return control.norm(sys, "inf", tol=1e-12, method="slycot")


def assert_bracket(cert, reference, rtol, slack=1e-10):
    lower, upper = cert.bracket
    assert lower <= reference * (1 + slack) and upper >= reference * (1 - slack)
    assert upper - lower <= rtol * upper
    assert cert.verified and cert.solver == "riccati"


# -- the level test -------------------------------------------------------------------------
@settings(max_examples=10, deadline=None)
@given(seed=SEEDS, dt=DTS)
def test_game_riccati_one_mode_equals_scipy_with_indefinite_weight(seed, dt):
    """One mode: the game equation is an ARE with weight diag(R, -g I) on [B, E]."""
    rng = np.random.default_rng(seed)
    n, m, l = 3, 2, 2
    A = rng.normal(size=(n, n)) * (0.5 if dt else 1.0)
    B, E, C = rng.normal(size=(n, m)), rng.normal(size=(n, l)), rng.normal(size=(2, n))
    R = np.eye(m)
    g = 400.0                                   # far above the optimal level
    prob = GameProblem(A[None], B[None], E[None], C[None], np.zeros((1, 2, l)), R[None],
                       np.array([[1.0 if dt else 0.0]]), bool(dt))
    found = solve_game(prob, g)
    assert found is not None
    solver = scipy.linalg.solve_discrete_are if dt else scipy.linalg.solve_continuous_are
    X = solver(A, np.hstack([B, E]), C.T @ C, scipy.linalg.block_diag(R, -g * np.eye(l)))
    assert found.X[0] == pytest.approx(X, rel=1e-8, abs=1e-10 * np.abs(X).max())


@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_level_test_fails_below_and_passes_above_the_norm(dt):
    rng = np.random.default_rng(3)
    A, E, C = stable(rng, 1, 3, dt)[0], rng.normal(size=(3, 2)), rng.normal(size=(2, 3))
    norm = slicot(A, E, C, dt) if HAS_SLYCOT else riccati_norm(one_mode(A, E, C, dt)).norm
    prob = GameProblem(A[None], np.zeros((1, 3, 0)), E[None], C[None], np.zeros((1, 2, 2)),
                       np.zeros((1, 0, 0)), np.array([[1.0 if dt else 0.0]]), bool(dt))
    assert solve_game(prob, (norm * (1 + 1e-4)) ** 2) is not None
    assert solve_game(prob, (norm * (1 - 1e-4)) ** 2) is None


# -- hinf_norm ------------------------------------------------------------------------------
@pytest.mark.skipif(not HAS_SLYCOT, reason="slycot is not installed")
@settings(max_examples=6, deadline=None)
@given(seed=SEEDS, dt=DTS, rtol=st.sampled_from([1e-3, 1e-6, 1e-8]))
def test_one_mode_bracket_contains_slicot_and_meets_rtol(seed, dt, rtol):
    rng = np.random.default_rng(seed)
    A, E, C = stable(rng, 1, 4, dt)[0], rng.normal(size=(4, 2)), rng.normal(size=(3, 4))
    assert_bracket(riccati_norm(one_mode(A, E, C, dt), rtol=rtol), slicot(A, E, C, dt), rtol)


@pytest.mark.slow
@settings(max_examples=5, deadline=None)
@given(seed=SEEDS, dt=DTS)
def test_n_modes_agree_with_the_sdp(seed, dt):
    """Both brackets hold the norm, so they overlap wherever the Riccati one is returned.

    With several modes the explicit disturbances of the lower value are not always tight,
    so at rtol = 1e-4 and 1e-6 the bracket is met or a SolverError says it cannot be (a
    limitation of the method, not a wrong answer: no returned bracket is wider than rtol).
    """
    rng = np.random.default_rng(seed)
    N, n = 3, 3
    cl = mjls.MarkovJumpSystem(stable(rng, N, n, dt), rng.normal(size=(N, n, 2)),
                               rng.normal(size=(N, 2, n)), chain(rng, N, dt), dt=dt)
    lmi = mjls.hinf_norm(cl, method="lmi")
    if not np.isfinite(lmi.norm):   # the draw is not mean-square stable: both say so
        assert np.isinf(riccati_norm(cl).norm)
        return
    for rtol in (1e-4, 1e-6):
        try:
            ric = riccati_norm(cl, rtol=rtol)
        except mjls.SolverError as err:
            assert err.status == "rtol not met"
            continue
        assert ric.bracket[1] - ric.bracket[0] <= rtol * ric.bracket[1]
        assert max(ric.bracket[0], lmi.bracket[0]) <= min(ric.bracket[1],
                                                          lmi.bracket[1]) * (1 + 1e-9)
    assert lmi.solver != "riccati" and ric.status.startswith("certified")


@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_certificate_is_strict_for_the_given_loop(dt):
    """The returned P, in the user's coordinates, passes the rounding-bounded check."""
    rng = np.random.default_rng(5)
    N, n = 2, 3
    A, E, C = stable(rng, N, n, dt), rng.normal(size=(N, n, 2)), rng.normal(size=(N, 2, n))
    Q = chain(rng, N, dt)
    cert = riccati_norm(mjls.MarkovJumpSystem(A, E, C, Q, dt=dt), rtol=1e-6)
    P, g = np.stack(cert.P), cert.norm**2
    F = np.zeros((N, 2, 2))
    assert strictly_feasible(P, g, (A, E, C, F, Q), bool(dt))
    for Pi, M in zip(P, brl_blocks(P, g, A, E, C, F, Q, bool(dt), np.block), strict=True):
        assert np.linalg.eigvalsh(Pi)[0] > 0 and np.linalg.eigvalsh(M)[-1] < 0


@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_strict_check_evaluates_the_bounded_real_matrices(dt):
    """Mode by mode in extended precision, the matrices of ``brl_blocks`` (to the rounding
    of double); a P whose last mode fails is refused."""
    rng = np.random.default_rng(6)
    N, n, l = 3, 4, 2
    A, E, C = stable(rng, N, n, dt), rng.normal(size=(N, n, l)), rng.normal(size=(N, 2, n))
    F, Q = rng.normal(size=(N, 2, l)) * 0.1, chain(rng, N, dt)
    P = np.stack([X @ X.T for X in rng.normal(size=(N, n, n))])
    wide = [np.asarray(x, dtype=np.longdouble) for x in (P, A, E, C, F, Q)]
    blocks = brl_blocks(P, 3.0, A, E, C, F, Q, bool(dt), np.block)
    for M, W in zip(blocks, _wide_blocks(wide[0], 3.0, *wide[1:], bool(dt)), strict=True):
        assert W.dtype == np.longdouble
        assert np.allclose(W.astype(float), M, rtol=1e-12, atol=1e-12 * np.abs(M).max())
    cert = riccati_norm(mjls.MarkovJumpSystem(A, E, C, Q, dt=dt), rtol=1e-6)
    P, g = np.stack(cert.P), cert.norm**2
    zero = np.zeros((N, 2, l))
    assert strictly_feasible(P, g, (A, E, C, zero, Q), bool(dt))
    P[-1] *= -1
    assert not strictly_feasible(P, g, (A, E, C, zero, Q), bool(dt))


# -- scalings: hypothesis families (one mode against SLICOT, N modes against the unscaled)
def damped(zeta, dt):
    """A lightly damped second-order mode (discrete time: sampled at 0.1)."""
    A = np.array([[0.0, 1.0], [-1.0, -2.0 * zeta]])
    if dt:
        A = scipy.linalg.expm(0.1 * A)
    return A, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])


@pytest.mark.skipif(not HAS_SLYCOT, reason="slycot is not installed")
@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(seed=SEEDS, time=st.floats(-4, 4), size=st.floats(-5, 5),
       rtol=st.sampled_from([1e-3, 1e-6, 1e-8]))
def test_time_and_magnitude_scaling(seed, time, size, rtol):
    rng = np.random.default_rng(seed)
    A, E, C = stable(rng, 1, 3, 0.0)[0], rng.normal(size=(3, 1)), rng.normal(size=(2, 3))
    A, E, C = A * 10.0**time, E * 10.0 ** (size / 2), C * 10.0 ** (size / 2)
    assert_bracket(riccati_norm(one_mode(A, E, C, 0.0), rtol=rtol), slicot(A, E, C, 0.0), rtol)


@pytest.mark.skipif(not HAS_SLYCOT, reason="slycot is not installed")
@pytest.mark.slow
@settings(max_examples=10, deadline=None)
@given(zeta=st.floats(-3, -1), dt=DTS, rtol=st.sampled_from([1e-3, 1e-6]))
def test_light_damping(zeta, dt, rtol):
    A, E, C = damped(10.0**zeta, dt)
    assert_bracket(riccati_norm(one_mode(A, E, C, dt), rtol=rtol), slicot(A, E, C, dt), rtol)


@pytest.mark.slow
@settings(max_examples=5, deadline=None)
@given(seed=SEEDS, dt=DTS, time=st.floats(-4, 4), size=st.floats(-5, 5))
def test_n_modes_scaled_contain_the_unscaled_sdp_value(seed, dt, time, size):
    rng = np.random.default_rng(seed)
    N, n = 2, 3
    A, E, C = stable(rng, N, n, dt), rng.normal(size=(N, n, 1)), rng.normal(size=(N, 1, n))
    Q = chain(rng, N, dt)
    reference = mjls.hinf_norm(mjls.MarkovJumpSystem(A, E, C, Q, dt=dt), method="lmi")
    t = 1.0 if dt else 10.0**time
    # time scaled by t with the input scaled by t too: the same norm
    scaled = mjls.MarkovJumpSystem(A * t, E * t * 10.0**size, C, Q * t, dt=dt)
    cert = riccati_norm(scaled, rtol=1e-4)
    lower, upper = (v / 10.0**size for v in cert.bracket)
    assert upper - lower <= 1e-4 * upper
    assert max(lower, reference.bracket[0]) <= min(upper, reference.bracket[1]) * (1 + 1e-9)


# -- the issue's reproducers ------------------------------------------------------------------
A_ISSUE = np.array([[-1.0, 2.0], [0.0, -3.0]])
E_ISSUE, C_ISSUE = np.array([[1.0], [1.0]]), np.array([[1.0, 1.0]])


@pytest.mark.parametrize(("scale", "norm"), [(1e5, 2e-5), (1e6, 2e-6)])
def test_fast_loop(scale, norm):
    cert = riccati_norm(one_mode(A_ISSUE * scale, E_ISSUE, C_ISSUE, 0.0))
    assert_bracket(cert, norm, 1e-3, slack=1e-12)


@pytest.mark.parametrize("factor", [1e-5, 1e-4, 1e4, 1e5])
def test_scaled_input_and_output(factor):
    cert = riccati_norm(one_mode(A_ISSUE, E_ISSUE * factor, C_ISSUE * factor, 0.0),
                          rtol=1e-8)
    assert_bracket(cert, 2.0 * factor**2, 1e-8, slack=1e-12)


def test_two_modes_scaled_by_a_million():
    A = [A_ISSUE, np.array([[-2.0, 0.0], [1.0, -1.0]])]
    Q = np.array([[-1.0, 1.0], [2.0, -2.0]])
    plain = riccati_norm(mjls.MarkovJumpSystem(A, E_ISSUE, C_ISSUE, Q), rtol=1e-4)
    for s in (1e-6, 1e6):
        cert = riccati_norm(mjls.MarkovJumpSystem(A, E_ISSUE * s, C_ISSUE * s, Q), rtol=1e-4)
        assert cert.norm == pytest.approx(plain.norm * s**2, rel=1e-7)
        assert cert.bracket[1] - cert.bracket[0] <= 1e-4 * cert.norm


def test_zero_disturbance_input():
    cert = riccati_norm(one_mode(A_ISSUE, np.zeros((2, 1)), C_ISSUE, 0.0))
    assert cert.norm == 0.0 and cert.bracket == (0.0, 0.0) and cert.verified


@pytest.mark.parametrize("rtol", [1e-3, 1e-6, 1e-8])
def test_discrete_loop_meets_each_rtol(rtol):
    """x+ = 0.3 x + w, z = 1.7 x: the norm is 1.7 / 0.7 = 2.428571... (doubled: 4.857...)."""
    cert = riccati_norm(mjls.MarkovJumpSystem(0.3, 1.0, 3.4, [[1.0]], dt=1.0), rtol=rtol)
    assert_bracket(cert, 3.4 / 0.7, rtol, slack=1e-12)


def test_lightly_damped_loop_meets_the_default_rtol():
    A, E, C = damped(1e-2, 0.0)
    assert_bracket(riccati_norm(one_mode(A, E, C, 0.0)), 1 / (2e-2 * np.sqrt(1 - 1e-4)),
                   1e-3, slack=1e-9)


@pytest.mark.parametrize("name", ["abscissa", "radius", "damping", "jordan", "stiff"])
def test_hard_loops_give_a_right_answer_or_a_solver_error(name):
    """Right to rtol, or SolverError (never InfeasibleError, never a quiet verified=False)."""
    if name == "abscissa":
        A, E, C, dt = np.array([[-1e-7, 1.0], [0.0, -1.0]]), E_ISSUE, C_ISSUE, 0.0
    elif name == "radius":
        A, E, C, dt = np.array([[1 - 1e-7, 0.1], [0.0, 0.5]]), E_ISSUE, C_ISSUE, 1.0
    elif name == "damping":
        (A, E, C), dt = damped(1e-4, 0.0), 0.0
    elif name == "jordan":
        A, dt = -np.eye(6) + np.diag(10.0 * np.ones(5), 1), 0.0
        E, C = np.eye(6)[:, [5]], np.eye(6)[[0]]
    else:
        A, E, C, dt = np.diag([-1e-6, -1e6]), np.ones((2, 1)), np.ones((1, 2)), 0.0
    n = A.shape[0]
    G = C @ np.linalg.solve((1.0 if dt else 0.0) * np.eye(n) - A, E)
    try:
        cert = riccati_norm(one_mode(A, E, C, dt))
    except mjls.SolverError as err:
        assert not isinstance(err, mjls.InfeasibleError) and err.solver == "riccati"
        return
    # the peak is at frequency 0 for all but the damped loop (there at 1 rad/s); SLICOT
    # declines the pole at radius 1 - 1e-7 (its norm is inf there)
    if name == "damping":
        reference = slicot(A, E, C, dt) if HAS_SLYCOT else 1 / (2e-4 * np.sqrt(1 - 1e-8))
    else:
        reference = abs(G[0, 0])
    assert_bracket(cert, reference, 1e-3, slack=1e-9)


def test_backoff_is_accepted_by_both_methods():
    cl = one_mode(A_ISSUE, E_ISSUE, C_ISSUE, 0.0)
    assert riccati_norm(cl, backoff=0.05).norm == pytest.approx(2.0, rel=1e-3)
    # the SDP's upper value is then about 2.5 % above the norm: a bracket within rtol = 0.05,
    # and a SolverError at the default rtol, which it cannot meet
    assert mjls.hinf_norm(cl, method="lmi", backoff=0.05, rtol=0.05).norm >= 2.0
    with pytest.raises(mjls.SolverError, match="wider than rtol") as info:
        mjls.hinf_norm(cl, method="lmi", backoff=0.05)
    assert info.value.status == "rtol not met"


def test_default_input_of_a_loop_without_inputs():
    """The README's loop has no inputs: the disturbance or process noise is used instead."""
    sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
                                [[-4, 4], [0.5, -0.5]],
                                noise=[np.diag([1, 1]), np.diag([0.05, 0.5])])
    cl = sys.feedback([[[0, -2.52]], [[-2.61, -1.76]]])
    assert cl.ninputs == 0
    cert = riccati_norm(cl)
    assert cert.norm == pytest.approx(riccati_norm(cl, "process_noise").norm)
    with pytest.raises(ValueError, match="'process_noise'"):
        riccati_norm(cl, "input")
    bare = mjls.MarkovJumpSystem(-1.0, np.zeros((1, 0)), 1.0, [[0.0]])
    with pytest.raises(ValueError, match="no inputs, disturbance or process noise"):
        riccati_norm(bare)


def test_bad_method():
    with pytest.raises(ValueError, match="method"):
        mjls.hinf_norm(one_mode(A_ISSUE, E_ISSUE, C_ISSUE, 0.0), method="sdp")


# -- state feedback -----------------------------------------------------------------------------
def plant(seed, dt, N=2, n=3, m=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) * (0.9 if dt else 1.0)
    B, W = rng.standard_normal((N, n, m)), rng.standard_normal((N, n, 2))
    return mjls.MarkovJumpSystem(A, B, np.eye(n), chain(rng, N, dt), disturbance=W, dt=dt)


def game_feedback(sys, rtol=1e-3):
    N, n, m = sys.nmodes, sys.nstates, sys.ninputs
    return hinf_state_feedback(sys.stacked.A, sys.stacked.B, sys.stacked.disturbance,
                               np.repeat(np.eye(n)[None], N, 0),
                               np.repeat(np.eye(m)[None], N, 0), sys.generator,
                               sys.isdtime(), rtol=rtol)


@pytest.mark.parametrize("dt", [0.0, 1.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_state_feedback_reaches_the_sdp_optimum(seed, dt):
    sys = plant(seed, dt)
    res = game_feedback(sys)
    sdp = mjls.hinf_synthesis(sys)
    # the optimum lies in [lower, level]; the SDP's optimum is the same number
    assert res.lower <= sdp.optimum * (1 + 1e-6) and sdp.optimum <= res.level * (1 + 1e-6)
    assert res.level - res.lower <= 1e-3 * res.level
    # the gains: exact mean-square test and the certified norm of the loop
    n = sys.nstates
    loop = mjls.MarkovJumpSystem(sys.stacked.A + sys.stacked.B @ res.gains,
                                 sys.stacked.disturbance,
                                 np.concatenate([np.repeat(np.eye(n)[None], 2, 0), res.gains],
                                                axis=1), sys.generator, dt=dt)
    assert mjls.ms_stability(loop).stable
    assert riccati_norm(loop).norm <= res.level * (1 + 1e-6)


@pytest.mark.slow
def test_state_feedback_one_mode_scalar_closed_form():
    """dx = -x + u + w, z = [x; u]: the optimum 1/sqrt(2) with K -> -1 (hinf_synthesis doc)."""
    sys = mjls.MarkovJumpSystem([[-1.0]], [[1.0]], [[1.0]], [[0.0]], disturbance=1.0)
    res = game_feedback(sys, rtol=1e-6)
    assert res.lower <= 1 / np.sqrt(2) <= res.level <= 1 / np.sqrt(2) * (1 + 1e-6)
    assert res.gains[0, 0, 0] == pytest.approx(-1.0, abs=1e-2)


def test_state_feedback_rejects_a_singular_control_weight():
    sys = plant(0, 0.0)
    with pytest.raises(ValueError, match="control_weight"):
        hinf_state_feedback(sys.stacked.A, sys.stacked.B, sys.stacked.disturbance,
                            np.repeat(np.eye(3)[None], 2, 0), np.zeros((2, 1, 2)),
                            sys.generator, False)


def stabilisable(seed, dt, N=3, n=6, m=2):
    """Open-loop unstable modes A_i = M_i - B_i K_i whose M_i share the Lyapunov function
    |x|^2 (CT: -0.3 I plus a skew part; DT: 0.9 times a rotation): u = K_i x stabilises."""
    rng = np.random.default_rng(seed)
    skew = rng.normal(size=(N, n, n)) / np.sqrt(n)
    skew = skew - np.swapaxes(skew, 1, 2)
    M = (np.stack([0.9 * scipy.linalg.expm(S) for S in skew]) if dt
         else skew - 0.3 * np.eye(n))
    B, K = rng.normal(size=(N, n, m)), rng.normal(size=(N, m, n))
    return mjls.MarkovJumpSystem(M - B @ K, B, np.eye(n), chain(rng, N, dt),
                                 disturbance=rng.normal(size=(N, n, 2)) / np.sqrt(n), dt=dt)


@pytest.mark.slow
@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_state_feedback_on_open_loop_unstable_plants_is_certified_by_the_sdp(dt):
    """n = 5, N = 2: gains certified by the SDP of the bounded real lemma, level at the SDP
    synthesis optimum (the bracket [lower, level] contains it)."""
    sys = stabilisable(3, dt, N=2, n=5)
    assert not mjls.ms_stability(sys).stable
    res = game_feedback(sys)
    n, N = sys.nstates, sys.nmodes
    loop = mjls.MarkovJumpSystem(sys.stacked.A + sys.stacked.B @ res.gains,
                                 sys.stacked.disturbance,
                                 np.concatenate([np.repeat(np.eye(n)[None], N, 0), res.gains],
                                                axis=1), sys.generator, dt=dt)
    assert mjls.ms_stability(loop).stable
    sdp_norm = mjls.hinf_norm(loop).norm
    assert sdp_norm <= res.level * (1 + 1e-6) and res.norm <= res.level
    assert res.analysis.bracket[0] <= sdp_norm
    sdp = mjls.hinf_synthesis(sys, method="lmi")
    assert res.lower <= sdp.optimum * (1 + 1e-6) and sdp.optimum <= res.level * (1 + 1e-6)


def hamiltonian_level(A, B, E, dt, rtol=1e-9):
    """One mode, z = [x; u]: the smallest level at which scipy's ARE with the indefinite
    weight diag(I, -g I) on [B, E] has a stabilising solution X >= 0 (discrete time also
    g I - E^T X E > 0), by bisection."""
    n, m, l = A.shape[0], B.shape[1], E.shape[1]

    def passes(gamma):
        R = scipy.linalg.block_diag(np.eye(m), -gamma**2 * np.eye(l))
        BE = np.hstack([B, E])
        try:
            solve = scipy.linalg.solve_discrete_are if dt else scipy.linalg.solve_continuous_are
            X = solve(A, BE, np.eye(n), R)
        except (np.linalg.LinAlgError, ValueError):
            return False
        ok = np.all(np.isfinite(X)) and np.linalg.eigvalsh((X + X.T) / 2)[0] > -1e-9
        return bool(ok and (not dt or np.linalg.eigvalsh(gamma**2 * np.eye(l)
                                                         - E.T @ X @ E)[0] > 0))

    lo, hi = 1e-6, 1.0
    while not passes(hi):
        lo, hi = hi, 2 * hi
    while hi - lo > rtol * hi:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if passes(mid) else (mid, hi)
    return hi


@pytest.mark.parametrize("dt", [0.0, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_state_feedback_one_mode_level_is_the_scipy_riccati_level(seed, dt):
    """One mode: the level is at most 2e-3 above the optimum found with scipy's ARE solvers
    (the full-information H-infinity Riccati equation; SLICOT's hinfsyn needs a noisy
    measurement, D21 of full row rank, so it does not pose this problem) and never below.

    These plants need high gains near the optimum (the solution grows without bound as
    the level approaches it), where the iterations can miss existing solutions: ``lower``
    is then above the optimum, which is why it is not a proof."""
    sys = stabilisable(seed, dt, N=1, n=4)
    A, B, E = sys.stacked.A[0], sys.stacked.B[0], sys.stacked.disturbance[0]
    reference = hamiltonian_level(A, B, E, dt)
    res = game_feedback(sys, rtol=1e-4)
    assert reference <= res.level * (1 + 1e-8) and res.level <= reference * (1 + 2e-3)
    assert res.level - res.lower <= 1e-4 * res.level


@pytest.mark.parametrize("seed", [0, *[pytest.param(s, marks=pytest.mark.slow) for s in (1, 2)]])
def test_discrete_sign_bound_is_below_the_optimum(seed):
    """Discrete time: max_i lambda_max(E_i' E_i(X) E_i)^(1/2) of the LQ solution and of the
    solution at any passing level is a lower value of the optimum (scipy's ARE level with
    one mode; the SDP synthesis optimum with two modes), and it grows as the level falls."""
    one = stabilisable(seed, 1.0, N=1, n=4)
    A, B, E = one.stacked.A[0], one.stacked.B[0], one.stacked.disturbance[0]
    two = plant(seed, 1.0)
    references = [hamiltonian_level(A, B, E, 1.0), mjls.hinf_synthesis(two, method="lmi").optimum]
    for sys, reference in zip([one, two], references, strict=True):
        N, n, m = sys.nmodes, sys.nstates, sys.ninputs
        Cz = np.concatenate([np.repeat(np.eye(n)[None], N, 0), np.zeros((N, m, n))], axis=1)
        E = sys.stacked.disturbance
        prob = GameProblem(sys.stacked.A, sys.stacked.B, E, Cz, np.zeros((N, n + m, E.shape[2])),
                           np.repeat(np.eye(m)[None], N, 0), sys.generator, True)
        P0 = np.stack(mjls.lqr(sys, np.eye(n), np.eye(m)).P)
        bounds = [_sign_level(prob, P0)]
        for factor in (2.0, 1.1, 1.01):
            found = solve_game(prob, (factor * reference) ** 2, P0)
            assert found is not None
            bounds.append(_sign_level(prob, found.X))
        assert 0 < bounds[0] and np.all(np.diff(bounds) >= -1e-12 * reference)
        assert bounds[-1] <= reference * (1 + 1e-6)
        res = game_feedback(sys)
        assert bounds[0] <= res.lower <= reference * (1 + 1e-6)
        assert reference <= res.level * (1 + 2e-6)


@pytest.mark.parametrize("dt", [0.0, 1.0])
@pytest.mark.parametrize("start", [1e-16, 1e-4])
def test_certificate_moves_its_regularisation_until_the_check_passes(monkeypatch, dt, start):
    """From a regularisation too small for the strict check (raised) or so large that the
    loop's regularised norm is above the level (lowered), the certificate still ends at
    the level, with the same gains."""
    from mjls.riccati import _hinf_feedback

    sys = plant(0, dt)
    reference = game_feedback(sys)
    monkeypatch.setattr(_hinf_feedback, "CERTIFICATE_REGULARISATION", start)
    res = game_feedback(sys)
    assert res.analysis.status == "certified at the level"
    assert res.norm == res.level == reference.level
    assert np.array_equal(res.gains, reference.gains)


def test_next_level_finds_the_branch_point_of_a_square_root_model():
    """||P(gamma)|| = 2 - 3 sqrt(gamma - 0.9): the estimate is 0.9, the level a tenth of the
    way up from it; without three decreasing sizes, or with the branch point outside the
    bracket, the geometric mean."""
    size = [(g, 2 - 3 * np.sqrt(g - 0.9)) for g in (1.0, 0.95, 0.92)]
    assert next_level(0.5, 0.92, size, 1e-8) == pytest.approx(0.902, rel=1e-9)
    assert next_level(0.5, 0.92, size[:2], 1e-8) == pytest.approx(np.sqrt(0.5 * 0.92))
    assert next_level(0.91, 0.92, size, 1e-8) == pytest.approx(np.sqrt(0.91 * 0.92))
    flat = [(g, 1.0) for g in (1.0, 0.95, 0.92)]
    assert next_level(0.5, 0.92, flat, 1e-8) == pytest.approx(np.sqrt(0.5 * 0.92))
    # within the target of the estimate: a level just below the upper value closes it
    near = [(g, 2 - 3 * np.sqrt(g - 0.9)) for g in (0.9 + 1e-6, 0.9 + 1e-7, 0.9 + 1e-9)]
    assert next_level(0.5, 0.9 + 1e-9, near, 1e-3) == pytest.approx((0.9 + 1e-9) * (1 - 9e-4))


def test_next_level_fits_the_linear_term_with_four_levels():
    """||P(gamma)|| = 2 - 3 sqrt(gamma - 0.9) + 4 (gamma - 0.9): four passing levels find
    the branch point 0.9 exactly, three (no linear term) an estimate well above it."""
    def size(g):
        return 2 - 3 * np.sqrt(g - 0.9) + 4 * (g - 0.9)

    four = [(g, size(g)) for g in (1.0, 0.96, 0.94, 0.92)]
    assert next_level(0.5, 0.92, four, 1e-8) == pytest.approx(0.902, rel=1e-9)
    three = next_level(0.5, 0.92, four[1:], 1e-8)
    assert 0.9025 < three < 0.92


def test_upper_target_is_looser_only_where_the_cost_solves_are_matrix_free():
    """The upper value is refined past rtol to UPPER_RTOL while the level tests are dense,
    to MATRIX_FREE_UPPER_RTOL above the dense limit of the cost solves, never past rtol/8
    loosened."""
    for discrete in (False, True):
        limit = cost_dense_limit(discrete)
        n = 10
        dense, free = limit // n**2, limit // n**2 + 1
        assert upper_target(1e-3, dense, n, discrete) == UPPER_RTOL
        assert upper_target(1e-3, free, n, discrete) == MATRIX_FREE_UPPER_RTOL
        assert upper_target(1e-8, free, n, discrete) == upper_target(1e-8, dense, n,
                                                                     discrete) == 1.25e-9
    assert UPPER_RTOL < MATRIX_FREE_UPPER_RTOL <= NORM_RTOL / 10


@pytest.mark.slow
@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_matrix_free_norm_is_accurate_to_the_matrix_free_target(dt):
    """Above the dense limit (N n^2 = 1152 unknowns) the default call stops refining at
    MATRIX_FREE_UPPER_RTOL: its bracket still meets rtol and overlaps the one refined to
    1.25e-8 (rtol = 1e-7), and its norm is within 2e-6 of that bracket's, in fewer levels."""
    rng = np.random.default_rng(7)
    N, n = 8, 12
    cl = mjls.MarkovJumpSystem(stable(rng, N, n, dt), rng.normal(size=(N, n, 2)),
                               rng.normal(size=(N, 2, n)), chain(rng, N, dt), dt=dt)
    assert N * n**2 > cost_dense_limit(bool(dt))
    fast, fine = riccati_norm(cl), riccati_norm(cl, rtol=1e-7)
    assert fast.verified and fast.bracket[1] - fast.bracket[0] <= 1e-3 * fast.norm
    assert fine.bracket[1] - fine.bracket[0] <= 1e-7 * fine.norm
    assert fast.bracket[0] <= fine.bracket[1] and fine.bracket[0] <= fast.bracket[1]
    assert fine.norm <= fast.norm <= fine.bracket[0] * (1 + 2e-6)

    def levels(cert):
        return int(cert.status.split("(")[1].split()[0])

    assert levels(fast) < levels(fine)
