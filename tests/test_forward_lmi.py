"""The forward-form and lifted LMI formulations of mjls.design._forward.

Every returned gain is checked here by exact analysis of the loop it makes (mean-square
test, exact H2 norm, certified H-infinity bracket), never by the solver's numbers.
"""

import math

import control
import numpy as np
import pytest

import mjls
from mjls.design import _forward as fw

cp = pytest.importorskip("cvxpy")

TIGHT = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


# -- local helpers: solve, close the loop, verify ---------------------------------------------
def _solve(f, tight: bool = True) -> str:
    problem = f.problem()
    problem.solve(solver="CLARABEL", **(TIGHT if tight else {}))
    return problem.status


def _generator(rng, N: int, discrete: bool) -> np.ndarray:
    if discrete:
        P = rng.uniform(0.1, 1.0, size=(N, N))
        return P / P.sum(axis=1, keepdims=True)
    Q = rng.uniform(0.2, 2.0, size=(N, N))
    np.fill_diagonal(Q, 0.0)
    return Q - np.diag(Q.sum(axis=1))


def _plant(rng, N: int, n: int, m: int, p: int, discrete: bool):
    A = rng.normal(size=(N, n, n)) / math.sqrt(n)
    A = 1.2 * A if discrete else A + 0.3 * np.eye(n)
    B = rng.normal(size=(N, n, m))
    C = rng.normal(size=(N, p, n))
    return A, B, C, _generator(rng, N, discrete)


def _planted(rng, N: int, n: int, m: int, p: int, discrete: bool):
    """Unstable plants that one static output gain K* (shared by every mode) stabilises."""
    Q = _generator(rng, N, discrete)
    while True:
        Abar = rng.normal(size=(N, n, n)) / math.sqrt(n)
        Abar = 0.6 * Abar if discrete else Abar - 1.2 * np.eye(n)
        if _stable(mjls.MarkovJumpSystem(Abar, np.zeros((N, n, 0)), np.zeros((N, 0, n)), Q,
                                         dt=_dt(discrete))):
            break
    B, C = rng.normal(size=(N, n, m)), rng.normal(size=(N, p, n))
    while True:
        A = Abar - B @ rng.normal(size=(m, p)) @ C
        if not _stable(mjls.MarkovJumpSystem(A, np.zeros((N, n, 0)), np.zeros((N, 0, n)), Q,
                                             dt=_dt(discrete))):
            return A, B, C, Q


def _loop(A, B, C, Q, K, discrete, index=None, G=None, E=None, Cz=None, Du=None):
    """The loop u = K_g C_a x with criterion output [Cz x; Du u] (identities by default)."""
    N, n = A.shape[:2]
    m = B.shape[2]
    index = np.arange(N) if index is None else np.asarray(index)
    KC = K[index] @ C
    Cz = np.repeat(np.eye(n)[None], N, 0) if Cz is None else Cz
    Du = np.repeat(np.eye(m)[None], N, 0) if Du is None else Du
    out = np.concatenate([Cz, Du @ KC], axis=1)
    E = np.zeros((N, n, 0)) if E is None else E
    return mjls.MarkovJumpSystem(A + B @ KC, E, out, Q, process_noise=G, dt=_dt(discrete))


def _dt(discrete: bool):
    return True if discrete else 0


def _stable(cl) -> bool:
    return bool(mjls.ms_stability(cl).stable)


# -- H2 state feedback: the forward form is the optimum ---------------------------------------
@pytest.mark.parametrize("discrete,coupling", [(False, "lifted"), (True, "lifted"),
                                               (True, "schur")])
def test_h2_state_feedback_is_the_lqr_optimum(discrete, coupling):
    rng = np.random.default_rng(11)
    N, n, m = 3, 4, 2
    A, B, _, Q = _plant(rng, N, n, m, n, discrete)
    G = rng.normal(size=(N, n, n))
    f = fw.h2(A, B, Q, G, discrete=discrete, coupling=coupling)
    assert _solve(f) == "optimal"
    K = f.gains()
    sys = mjls.MarkovJumpSystem(A, B, np.eye(n), Q, process_noise=G, dt=_dt(discrete))
    lq = mjls.lqr(sys, np.eye(n), np.eye(m))
    optimum = mjls.h2_norm(_loop(A, B, np.eye(n)[None].repeat(N, 0), Q, np.stack(lq.gains),
                                 discrete, G=G))
    achieved = mjls.h2_norm(_loop(A, B, np.eye(n)[None].repeat(N, 0), Q, K, discrete, G=G))
    assert f.level() == pytest.approx(optimum, rel=1e-7)
    assert achieved == pytest.approx(optimum, rel=1e-7)
    assert np.allclose(K, np.stack(lq.gains), atol=1e-4 * np.abs(lq.gains).max())


def test_one_mode_h2_is_control_lqr_and_lyap():
    rng = np.random.default_rng(3)
    n, m = 3, 2
    A = rng.normal(size=(n, n))
    B, G = rng.normal(size=(n, m)), rng.normal(size=(n, 2))
    Cz, Du = rng.normal(size=(2, n)), np.diag([1.0, 3.0])
    f = fw.h2(A[None], B[None], [[0.0]], G[None], Cz=Cz, Du=Du)
    assert _solve(f) == "optimal"
    Kc, _, _ = control.lqr(A, B, Cz.T @ Cz, Du.T @ Du)
    assert np.allclose(f.gains()[0], -Kc, atol=1e-4 * np.abs(Kc).max())
    X = control.lyap(A - B @ Kc, G @ G.T)
    cost = np.trace(Cz @ X @ Cz.T) + np.trace(Du @ Kc @ X @ Kc.T @ Du.T)
    assert f.level() ** 2 == pytest.approx(cost, rel=1e-7)


def test_one_mode_discrete_h2_is_control_dlqr():
    rng = np.random.default_rng(4)
    n, m = 3, 1
    A, B, G = 1.3 * rng.normal(size=(n, n)) / math.sqrt(n), rng.normal(size=(n, m)), np.eye(n)
    f = fw.h2(A[None], B[None], [[1.0]], G[None], discrete=True)
    assert _solve(f) == "optimal"
    Kd, _, _ = control.dlqr(A, B, np.eye(n), np.eye(m))
    assert np.allclose(f.gains()[0], -Kd, atol=1e-4 * np.abs(Kd).max())
    X = control.dlyap(A - B @ Kd, G @ G.T)
    assert f.level() ** 2 == pytest.approx(np.trace(X) + np.trace(Kd @ X @ Kd.T), rel=1e-7)


# -- stabilisation: necessary and sufficient for state feedback -------------------------------
def _uncontrollable_family(rng, discrete: bool):
    """Plants whose first state is autonomous: stabilisable iff that scalar MJLS is stable."""
    N, n = 2, 3
    Q = _generator(rng, N, discrete)
    a = rng.uniform(-1.0, 1.0, size=N) * (0.8 if discrete else 1.5) + (0.6 if discrete else 0)
    A = rng.normal(size=(N, n, n))
    A[:, 0, 1:] = 0.0
    A[:, 0, 0] = a
    B = np.concatenate([np.zeros((N, 1, 1)), rng.normal(size=(N, n - 1, 1))], axis=1)
    scalar = mjls.MarkovJumpSystem(a[:, None, None], np.zeros((N, 1, 0)), np.zeros((N, 0, 1)),
                                   Q, dt=_dt(discrete))
    return A, B, Q, _stable(scalar)


@pytest.mark.slow
@pytest.mark.parametrize("discrete", [False, True])
def test_state_stabilisation_is_feasible_exactly_when_the_congruence_form_is(discrete):
    rng = np.random.default_rng(21 + discrete)
    verdicts = []
    for _ in range(8):
        A, B, Q, truth = _uncontrollable_family(rng, discrete)
        f = fw.stabilisation(A, B, Q, discrete=discrete)
        status = _solve(f, tight=False)
        assert status in ("optimal", "infeasible"), status
        sys = mjls.MarkovJumpSystem(A, B, np.eye(3), Q, dt=_dt(discrete))
        try:
            mjls.ssc_synthesis(sys)
            congruence = True
        except mjls.InfeasibleError:
            congruence = False
        assert (status == "optimal") == congruence == truth
        if status == "optimal":
            assert _stable(_loop(A, B, np.eye(3)[None].repeat(2, 0), Q, f.gains(), discrete))
        verdicts.append(truth)
    assert any(verdicts) and not all(verdicts)


@pytest.mark.parametrize("discrete", [False, True])
def test_decay_rate_is_met(discrete):
    rng = np.random.default_rng(5)
    A, B, _, Q = _plant(rng, 3, 3, 1, 3, discrete)
    alpha = 0.1
    f = fw.stabilisation(A, B, Q, discrete=discrete, alpha=alpha)
    assert _solve(f, tight=False) == "optimal"
    verdict = mjls.ms_stability(_loop(A, B, np.eye(3)[None].repeat(3, 0), Q, f.gains(),
                                      discrete))
    if discrete:
        assert verdict.radius < 1 - alpha
    else:
        assert verdict.abscissa < -2 * alpha


# -- output feedback: verified gains and honest levels ----------------------------------------
@pytest.mark.parametrize("discrete", [False, True])
def test_output_feedback_stabilisation_passes_the_exact_test(discrete):
    rng = np.random.default_rng(7)
    A, B, C, Q = _planted(rng, 3, 4, 2, 3, discrete)
    f = fw.stabilisation(A, B, Q, C, discrete=discrete)
    assert _solve(f, tight=False) == "optimal"
    K = f.gains()
    assert K.shape == (3, 2, 3)
    assert _stable(_loop(A, B, C, Q, K, discrete))


@pytest.mark.parametrize("discrete", [False, True])
def test_output_feedback_h2_level_bounds_the_exact_norm(discrete):
    rng = np.random.default_rng(8)
    A, B, C, Q = _planted(rng, 3, 4, 2, 3, discrete)
    G = rng.normal(size=(3, 4, 2))
    f = fw.h2(A, B, Q, G, C, discrete=discrete)
    assert _solve(f) == "optimal"
    cl = _loop(A, B, C, Q, f.gains(), discrete, G=G)
    assert _stable(cl)
    exact = mjls.h2_norm(cl)
    assert exact <= f.level() * (1 + 1e-7)
    # the state-feedback optimum is below every output-feedback design
    state = fw.h2(A, B, Q, G, discrete=discrete)
    assert _solve(state) == "optimal"
    assert state.level() <= exact * (1 + 1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("discrete", [False, True])
def test_output_feedback_hinf_level_bounds_the_exact_norm(discrete):
    rng = np.random.default_rng(9)
    A, B, C, Q = _planted(rng, 3, 3, 2, 2, discrete)
    E = rng.normal(size=(3, 3, 1))
    f = fw.hinf(A, B, Q, E, C, discrete=discrete)
    assert _solve(f) == "optimal"
    cl = _loop(A, B, C, Q, f.gains(), discrete, E=E)
    cert = mjls.hinf_norm(cl, rtol=1e-4)
    assert cert.abscissa < 0
    assert cert.bracket[0] <= f.level() * (1 + 1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("discrete", [False, True])
def test_lifted_hinf_state_feedback_matches_the_congruence_form(discrete):
    rng = np.random.default_rng(0)
    A, B, _, Q = _plant(rng, 3, 3, 2, 3, discrete)
    A = 0.7 * A
    E = rng.normal(size=(3, 3, 1))
    f = fw.hinf(A, B, Q, E, discrete=discrete)
    assert _solve(f, tight=False) == "optimal"
    sys = mjls.MarkovJumpSystem(A, B, np.eye(3), Q, disturbance=E, dt=_dt(discrete))
    today = mjls.hinf_synthesis(sys)
    assert f.level() == pytest.approx(today.optimum, rel=1e-5)
    # the level is the optimum; gains taken at a level 0.1 % above it must achieve it
    g = fw.hinf(A, B, Q, E, discrete=discrete, gamma=1.001 * f.level())
    assert _solve(g, tight=False) == "optimal"
    cert = mjls.hinf_norm(_loop(A, B, np.eye(3)[None].repeat(3, 0), Q, g.gains(), discrete,
                                E=E), rtol=1e-4)
    assert cert.bracket[0] <= g.level() * (1 + 1e-6)


def _dual_brl_level(A, E, C, Q) -> float:
    """The minimum gamma of the 'dual' bounded real lemma with the linear coupling."""
    N, n = A.shape[:2]
    l, r = E.shape[2], C.shape[1]
    W = [cp.Variable((n, n), symmetric=True) for _ in range(N)]
    g = cp.Variable()
    cons = []
    for j in range(N):
        L = A[j] @ W[j] + W[j] @ A[j].T + sum(Q[i, j] * W[i] for i in range(N))
        M = cp.bmat([[L, E[j], W[j] @ C[j].T], [E[j].T, -g * np.eye(l), np.zeros((l, r))],
                     [C[j] @ W[j], np.zeros((r, l)), -g * np.eye(r)]])
        cons += [W[j] >> 0, M << -1e-9 * np.eye(n + l + r)]
    cp.Problem(cp.Minimize(g), cons).solve(solver="CLARABEL", **TIGHT)
    return float(g.value)


@pytest.mark.slow
def test_the_dual_brl_is_the_norm_of_the_reversed_adjoint_not_of_the_loop():
    rng = np.random.default_rng(0)
    below = above = 0
    for _ in range(6):
        A = rng.normal(size=(2, 2, 2)) - 1.5 * np.eye(2)
        E, C = rng.normal(size=(2, 2, 1)), rng.normal(size=(2, 1, 2))
        Q = _generator(rng, 2, False)
        cl = mjls.MarkovJumpSystem(A, E, C, Q)
        if not _stable(cl):
            continue
        dual = _dual_brl_level(A, E, C, Q)
        pi = cl.stationary_distribution()
        reversed_q = (Q.T * pi[None, :]) / pi[:, None]
        adjoint = mjls.MarkovJumpSystem(np.transpose(A, (0, 2, 1)),
                                        np.transpose(C, (0, 2, 1)) * np.sqrt(pi)[:, None, None],
                                        np.transpose(E, (0, 2, 1)) / np.sqrt(pi)[:, None, None],
                                        reversed_q)
        assert dual == pytest.approx(mjls.hinf_norm(adjoint, rtol=1e-6).norm, rel=1e-4)
        truth = mjls.hinf_norm(cl, rtol=1e-6).bracket
        below += dual < truth[0]
        above += dual > truth[1]
    assert below and above


# -- detector-indexed gains -------------------------------------------------------------------
@pytest.mark.parametrize("discrete,dilation", [(False, None), (False, 3.0), (True, None),
                                                (True, 1.0)])
def test_detector_gains_are_shared_and_verified(discrete, dilation):
    rng = np.random.default_rng(12)
    N, n, m, p = 2, 4, 2, 3
    A, B, C, Q = _planted(rng, N, n, m, p, discrete)
    detector = (mjls.Detector.symmetric(N, 0.15, dt=True) if discrete
                else mjls.Detector.symmetric(N, 0.15, refresh_rate=3.0))
    chain = detector.joint(Q)
    i, l = chain.modes, chain.outputs
    sys = mjls.MarkovJumpSystem(A, B, C, Q, dt=_dt(discrete))
    s = fw.stabilisation(A[i], B[i], chain.generator, C[i], discrete=discrete, index=l,
                         dilation=dilation)
    assert _solve(s, tight=False) == "optimal"
    assert s.gains().shape == (detector.noutputs, m, p)
    assert _stable(mjls.detector_feedback(sys, detector, list(s.gains())))
    G = rng.normal(size=(N, n, 2))
    f = fw.h2(A[i], B[i], chain.generator, G[i], C[i], discrete=discrete, index=l,
              dilation=dilation)
    assert _solve(f) == "optimal"
    cl = _loop(A[i], B[i], C[i], chain.generator, f.gains(), discrete, index=l, G=G[i])
    assert _stable(cl)
    assert mjls.h2_norm(cl) <= f.level() * (1 + 1e-7)


def test_dilation_certifies_where_the_shared_lyapunov_structure_does_not():
    # seed 1 of the planted family: the shared Y_l binds, the dilated slack does not
    rng = np.random.default_rng(1)
    N, n, m, p = 2, 4, 2, 3
    A, B, C, Q = _planted(rng, N, n, m, p, False)
    chain = mjls.Detector.symmetric(N, 0.15, refresh_rate=3.0).joint(Q)
    i, l = chain.modes, chain.outputs
    plain = fw.stabilisation(A[i], B[i], chain.generator, C[i], index=l)
    assert _solve(plain, tight=False) == "infeasible"
    dilated = fw.stabilisation(A[i], B[i], chain.generator, C[i], index=l, dilation=3.0)
    assert _solve(dilated, tight=False) == "optimal"
    assert _stable(_loop(A[i], B[i], C[i], chain.generator, dilated.gains(), False, index=l))


# -- scaling: the answer is that of the user's data -------------------------------------------
def _scaled(rng, A, B, C, Q, G, discrete, state: bool):
    """The same plant in units x = T x~, u = Su u~, y~ = Sy y, time t~ = t / w."""
    n, m, p = A.shape[1], B.shape[2], C.shape[1]
    T = np.diag(10.0 ** rng.uniform(-4, 4, n)) if state else np.eye(n)
    Su, Sy = np.diag(10.0 ** rng.uniform(-4, 4, m)), np.diag(10.0 ** rng.uniform(-4, 4, p))
    Ti, w = np.linalg.inv(T), 1.0 if discrete else 1e3
    data = (w * Ti @ A @ T, w * Ti @ B @ Su, Q if discrete else w * Q, math.sqrt(w) * Ti @ G,
            Sy @ C @ T)
    return data, {"Cz": T, "Du": Su}, (Su, Sy)


@pytest.mark.parametrize("discrete", [False, True])
def test_state_feedback_h2_is_invariant_to_every_scaling(discrete):
    rng = np.random.default_rng(13)
    A, B, _, Q = _plant(rng, 2, 3, 2, 3, discrete)
    G = rng.normal(size=(2, 3, 2))
    base = fw.h2(A, B, Q, G, discrete=discrete)
    assert _solve(base) == "optimal"
    (As, Bs, Qs, Gs, Cs), weights, (Su, Sy) = _scaled(rng, A, B, np.eye(3)[None].repeat(2, 0),
                                                      Q, G, discrete, state=True)
    scaled = fw.h2(As, Bs, Qs, Gs, Cs, discrete=discrete, **weights)
    assert _solve(scaled) == "optimal"
    assert scaled.level() == pytest.approx(base.level(), rel=1e-6)
    Kback = Su @ scaled.gains() @ Sy
    assert np.allclose(Kback, base.gains(), atol=1e-4 * np.abs(base.gains()).max())


@pytest.mark.parametrize("discrete", [False, True])
def test_output_feedback_h2_under_scaling(discrete):
    """Input, output and time scalings leave the structural condition unchanged; a state
    similarity does not (C W = Y C is not invariant under x = T x~ unless T is orthogonal),
    so there the design must still succeed and verify, at a level of its own."""
    rng = np.random.default_rng(14)
    A, B, C, Q = _planted(rng, 2, 3, 2, 2, discrete)
    G = rng.normal(size=(2, 3, 2))
    base = fw.h2(A, B, Q, G, C, discrete=discrete)
    assert _solve(base) == "optimal"
    for state in (False, True):
        (As, Bs, Qs, Gs, Cs), weights, (Su, Sy) = _scaled(rng, A, B, C, Q, G, discrete, state)
        scaled = fw.h2(As, Bs, Qs, Gs, Cs, discrete=discrete, **weights)
        assert _solve(scaled) == "optimal"
        Kback = Su @ scaled.gains() @ Sy
        cl = _loop(A, B, C, Q, Kback, discrete, G=G)
        assert mjls.h2_norm(cl) <= scaled.level() * (1 + 1e-6)
        if not state:
            assert scaled.level() == pytest.approx(base.level(), rel=1e-6)
            assert np.allclose(Kback, base.gains(), atol=1e-4 * np.abs(base.gains()).max())


def test_hostile_magnitudes_hinf():
    # A = diag(1e-3, -1e3), B = [1, 1e3], E = [1e-3, 1e3]: today's H-infinity synthesis
    # promises 1.00001 and achieves 245 here
    A = np.array([[[1e-3, 0.0], [0.0, -1e3]]])
    B = np.array([[[1.0], [1e3]]])
    E = np.array([[[1e-3], [1e3]]])
    f = fw.hinf(A, B, [[0.0]], E)
    # the infimum needs infinite gain: the solver ends near it, not at an attained optimum
    assert _solve(f, tight=False) in ("optimal", "optimal_inaccurate")
    g = fw.hinf(A, B, [[0.0]], E, gamma=1.01 * f.level())
    assert _solve(g, tight=False) == "optimal"
    cl = _loop(A, B, np.eye(2)[None], np.zeros((1, 1)), g.gains(), False, E=E)
    cert = mjls.hinf_norm(cl, rtol=1e-4)
    assert cert.abscissa < 0 and cert.norm <= g.level()


# -- the protocol and bad input ---------------------------------------------------------------
def test_formulation_protocol():
    rng = np.random.default_rng(14)
    A, B, C, Q = _plant(rng, 2, 3, 1, 2, True)
    f = fw.stabilisation(A, B, Q, C, discrete=True)
    assert f.name == "forward-stabilisation" and f.level() is None
    assert max(f.cones) == 6 and all(isinstance(c, cp.Constraint) for c in f.constraints)
    assert f.objective is not None and {"W", "M"} <= set(f.variables)
    schur = fw.stabilisation(A, B, Q, C, discrete=True, coupling="schur")
    assert max(schur.cones) == 9


@pytest.mark.parametrize("kwargs,match", [
    ({"coupling": "dense"}, "coupling"),
    ({"index": [0, 1.5]}, "index"),
    ({"alpha": -1.0}, "alpha"),
    ({"margin": 0.0}, "margin"),
])
def test_bad_arguments(kwargs, match):
    A, B = np.zeros((2, 2, 2)), np.ones((2, 2, 1))
    with pytest.raises(ValueError, match=match):
        fw.stabilisation(A, B, [[-1, 1], [1, -1]], **kwargs)


def test_bad_shapes():
    with pytest.raises(ValueError, match="A must be a stack"):
        fw.stabilisation(np.zeros((2, 3)), np.ones((2, 1)), [[0.0]])
    with pytest.raises(ValueError, match="Q must be"):
        fw.stabilisation(np.zeros((2, 2, 2)), np.ones((2, 2, 1)), [[0.0]])
    with pytest.raises(ValueError, match="B must have at least one column"):
        fw.stabilisation(np.zeros((1, 2, 2)), np.ones((1, 2, 0)), [[0.0]])
