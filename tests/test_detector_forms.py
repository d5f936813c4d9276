"""Detector-indexed designs in the forms whose cones do not grow with the joint chain.

The family: plants stabilised in every mode by one static output gain K0 whose loops
``M_i = A_i + B_i K0 C`` share the Lyapunov function |x|^2 (continuous time
``M_i + M_i^T < 0``, discrete time ``|M_i| < 1``), so gains indexed by any detector exist.
A form that contains that point must be feasible on them.  The forward form of the
second moments ``W_a`` contains it when the structure is weighted by the stationary
distribution (``W_a = pi_a I``); with equal weights (one shared ``Y_l`` or slack ``V_l``
per output) it does not, as soon as the joint states of an output are visited at
different rates, as a detector's right and wrong outputs are.  Every design returned is
verified by the exact analysis (the pipeline's own checks, repeated here).
"""

import math
from functools import partial

import numpy as np
import pytest
from _systems import dense_chain

import mjls
from mjls.design import _clustered, _forward
from mjls.design.criteria import Stabilising
from mjls.design.forward import moment_weights
from mjls.design.problem import DesignProblem, GainSharing

cp = pytest.importorskip("cvxpy")


def _common_lyapunov_family(seed: int, n: int, N: int, discrete: bool, m: int = 2):
    """(plant, K0) with loops M_i = A_i + B_i K0 C sharing the Lyapunov function |x|^2."""
    rng = np.random.default_rng([seed, n, N, int(discrete)])
    p = n // 2
    C = np.eye(n)[:p]
    M = np.empty((N, n, n))
    for i in range(N):
        T = rng.normal(size=(n, n))
        T = 0.25 * T / np.linalg.norm(T, 2)
        if discrete:
            O, R = np.linalg.qr(rng.normal(size=(n, n)))
            M[i] = 0.9 * (O * np.sign(np.diag(R)) + T) / 1.25
        else:
            S = rng.normal(size=(n, n)) / math.sqrt(n)
            M[i] = (S - S.T) + T - 0.5 * np.eye(n)
    Q = dense_chain(rng, N, discrete)
    B = rng.normal(size=(N, n, m))
    dt = True if discrete else 0
    while True:
        K0 = 2.0 * rng.normal(size=(m, p)) / math.sqrt(p)
        A = M - B @ K0 @ C
        if not mjls.ms_stability(mjls.MarkovJumpSystem(A, np.zeros((N, n, 0)),
                                                       np.zeros((N, 0, n)), Q, dt=dt)).stable:
            break
    noise = rng.normal(size=(N, n, 2))
    sys = mjls.MarkovJumpSystem(A, B, C, Q, disturbance=noise, process_noise=noise, dt=dt)
    return sys, K0


def _detector(sys) -> mjls.Detector:
    if sys.isdtime():
        return mjls.Detector.symmetric(sys.nmodes, 0.1, dt=True)
    return mjls.Detector.symmetric(sys.nmodes, 0.1, refresh_rate=3.0)


def _problem(sys) -> DesignProblem:
    detector = _detector(sys)
    return DesignProblem.of(sys, Stabilising(1e-3), GainSharing.by_output(
        sys, detector, partial(mjls.detector_feedback, sys, detector)))


def _fixed_gain_status(problem: DesignProblem, K0, weights, eps: float = 3.0) -> str:
    """The dilated forward form (continuous time) at the fixed gain K0, slack free.

    The gain fixed, the form is linear in (W_a, V_l) without any output structure: a proven
    infeasibility shows that no point of the form has the gain K0 in every output.  In
    the time unit of the largest rate, as the builders balance it.
    """
    A, B, C, Q = problem.A, problem.B, problem.C, problem.sharing.generator
    index, (K, n) = problem.sharing.index, problem.A.shape[:2]
    rate = 2.0 ** round(math.log2(max(np.abs(np.diag(Q)).max(),
                                      np.linalg.norm(A, 2, axis=(1, 2)).max())))
    Acl, Q = (A + B @ K0 @ C) / rate, Q / rate
    W = [cp.Variable((n, n), symmetric=True) for _ in range(K)]
    V = [cp.Variable((n, n)) for _ in range(int(index.max()) + 1)]
    cons = []
    for a in range(K):
        Va = weights[a] * V[index[a]]
        H = Acl[a] @ Va
        cross = W[a] - Va.T + eps * H
        block = cp.bmat([[H + H.T + sum(Q[b, a] * W[b] for b in range(K)), cross],
                         [cross.T, -eps * (Va + Va.T)]])
        cons += [(block + block.T) / 2 << -1e-3 * np.eye(2 * n), W[a] >> np.eye(n)]
    problem = cp.Problem(cp.Minimize(0), cons)
    problem.solve(solver="CLARABEL")
    return problem.status


def _verified(res) -> None:
    assert res.verified is True and res.method == "lmi-forward"
    cl = res.closed_loop
    assert mjls.ms_stability(cl).stable and res.abscissa < 0
    if res.criterion == "H2":
        assert mjls.h2_norm(cl) <= res.level * (1 + res.rtol)
    if res.criterion == "Hinf":
        assert mjls.hinf_norm(cl).norm <= res.level * (1 + res.rtol)


# -- the common-Lyapunov point ---------------------------------------------------------------
def test_stationary_weights_hold_the_common_lyapunov_point():
    # W_a = pi_a I: L(W)_a = pi_a (M_a + M_a^T) + (pi Q)_a I = pi_a (M_a + M_a^T) < 0, and
    # C W_a = pi_a C = w_a Y C with Y = pi_max I: the weighted structure holds exactly
    sys, K0 = _common_lyapunov_family(0, 4, 3, False)
    problem = _problem(sys)
    pi, w = problem.stationary(), moment_weights(problem)
    np.testing.assert_allclose(w, pi / pi.max())
    assert pi.max() / pi.min() > 5          # the joint states are visited at unequal rates
    W = pi[:, None, None] * np.eye(4)
    Acl = problem.loop_matrices(np.repeat(K0[None], 3, axis=0))
    L = (Acl @ W + W @ np.swapaxes(Acl, 1, 2)
         + np.einsum("ba,bij->aij", problem.sharing.generator, W))
    assert np.linalg.eigvalsh(L).max() < 0
    for a, Ca in enumerate(problem.C):
        np.testing.assert_allclose(Ca @ W[a], w[a] * pi.max() * Ca, atol=1e-15)


def test_equal_weights_exclude_the_common_lyapunov_gain():
    # the cause of the InfeasibleError of the dilated forward form on the benchmark family
    sys, K0 = _common_lyapunov_family(0, 4, 3, False)
    problem = _problem(sys)
    assert _fixed_gain_status(problem, K0, np.ones(len(problem.A))) == "infeasible"
    assert _fixed_gain_status(problem, K0, moment_weights(problem)) == "optimal"


def test_no_weights_without_shared_gains():
    sys, _ = _common_lyapunov_family(0, 4, 3, False)
    perfect = mjls.Detector.perfect(3)
    problem = DesignProblem.of(sys, Stabilising(1e-3), GainSharing.by_output(
        sys, perfect, partial(mjls.detector_feedback, sys, perfect)))
    assert moment_weights(problem) is None


def test_equal_weights_when_the_joint_chain_has_several_closed_classes():
    # no jumps of the mode: each mode with its outputs is a closed class
    sys = mjls.MarkovJumpSystem([[[1.0]], [[-1.0]]], 1.0, 1.0, np.zeros((2, 2)))
    detector = mjls.Detector.symmetric(2, 0.1, refresh_rate=3.0)
    problem = DesignProblem.of(sys, Stabilising(1e-3), GainSharing.by_output(
        sys, detector, partial(mjls.detector_feedback, sys, detector)))
    assert moment_weights(problem) is None
    res = mjls.detector_ssc_synthesis(sys, detector, form="forward")
    assert mjls.ms_stability(res.closed_loop).stable


# -- the designs on the family ---------------------------------------------------------------
@pytest.mark.parametrize("design,discrete", [("ssc", False), ("h2", False), ("h2", True),
                                             ("hinf", False), ("hinf", True)])
def test_detector_designs_certify_on_the_common_lyapunov_family(design, discrete):
    sys, _ = _common_lyapunov_family(1, 4, 3, discrete)
    call = {"ssc": mjls.detector_ssc_synthesis, "h2": mjls.detector_h2_synthesis,
            "hinf": mjls.detector_hinf_synthesis}[design]
    res = call(sys, _detector(sys), form="forward")
    _verified(res)
    assert len(res.gains) == 3


def _optimum(f) -> float:
    """The level of a formulation solved to 1e-8; the solve must end optimal."""
    compiled = f.problem()
    compiled.solve(solver="CLARABEL", tol_gap_abs=1e-8, tol_gap_rel=1e-8, tol_feas=1e-8)
    assert compiled.status == "optimal"
    return f.level()


@pytest.mark.parametrize("discrete", [False, True])
def test_shared_lyapunov_hinf_with_a_perfect_detector_is_the_per_mode_form(discrete):
    # one loop state per gain index: S_a = S_g(a) is no restriction
    sys, _ = _common_lyapunov_family(2, 4, 3, discrete)
    args = (sys.stacked.A, sys.stacked.B, sys.generator, sys.stacked.disturbance,
            sys.stacked.C)
    levels = []
    for build in (_clustered.hinf, _forward.hinf):
        f = build(*args, discrete=discrete, index=[0, 1, 2])
        levels.append(_optimum(f))
    assert levels[0] == pytest.approx(levels[1], rel=1e-5)


@pytest.mark.parametrize("discrete", [False, True])
def test_shared_lyapunov_hinf_needs_fewer_cones(discrete):
    sys, _ = _common_lyapunov_family(1, 4, 3, discrete)
    A, B, C, Q = _problem(sys).A, _problem(sys).B, _problem(sys).C, \
        _problem(sys).sharing.generator
    index = _problem(sys).sharing.index
    E = sys.stacked.disturbance[_problem(sys).sharing.modes]
    shared = _clustered.hinf(A, B, Q, E, C, discrete=discrete, index=index)
    per_state = _forward.hinf(A, B, Q, E, C, discrete=discrete, index=index)
    K, M = len(index), 3
    # continuous time one R per ordered pair of outputs; discrete time one per mode (the
    # outputs of a mode share a transition row) and output
    lifted = M * (M - 1) if not discrete else sys.nmodes * M
    # the family measures one subspace (C = [I_p, 0]) in every mode, so the per-state form,
    # and in discrete time the shared one, split each lifted 2n cone into two of 2p and
    # 2(n - p) (mjls.design._measured)
    assert per_state.cones.count(8) == 0
    if discrete:
        assert shared.cones.count(8) == 0 and shared.cones.count(4) == 2 * lifted
    else:
        assert shared.cones.count(8) == lifted
    assert per_state.cones.count(4) == 2 * sum(
        1 for a in range(K) for b in range(K) if Q[a, b] > 0 and (discrete or a != b))


def test_weights_are_checked():
    A, B, Q = [[[1.0]], [[2.0]]], [[[1.0]], [[1.0]]], [[-1, 1], [1, -1]]
    for bad in ([1.0], [1.0, 0.0], [1.0, np.inf], [[1.0, 1.0]]):
        with pytest.raises(ValueError, match="weights"):
            _forward.stabilisation(A, B, Q, index=[0, 0], weights=bad)
    with pytest.raises(ValueError, match="weights"):
        _forward.h2(A, B, Q, [[[1.0]], [[1.0]]], index=[0, 0], weights=[-1.0, 1.0])


@pytest.mark.slow
def test_detector_designs_at_n10_on_a_4x4_joint_chain():
    # the size of the target: 16 joint states, n = 10, three inputs
    sys, _ = _common_lyapunov_family(0, 10, 4, False, m=3)
    detector = _detector(sys)
    assert len(detector.joint(sys.generator).modes) == 16
    for call in (mjls.detector_ssc_synthesis, mjls.detector_h2_synthesis,
                 mjls.detector_hinf_synthesis):
        res = call(sys, detector, form="forward")
        _verified(res)
        assert len(res.gains) == 4


@pytest.mark.slow
def test_discrete_time_detector_hinf_at_n10_on_a_4x4_joint_chain():
    # the per-state form with its lifted cones split in the measured subspace's coordinates
    sys, _ = _common_lyapunov_family(0, 10, 4, True, m=3)
    res = mjls.detector_hinf_synthesis(sys, _detector(sys), form="forward")
    _verified(res)
    assert len(res.gains) == 4


def test_per_state_lifting_shared_by_equal_rows_is_the_per_state_form():
    # discrete time, a detector that draws its output afresh: the joint states of a mode
    # have one transition row, one Phi and one R per successor, and the same optimum
    sys, _ = _common_lyapunov_family(1, 4, 3, True)
    problem = _problem(sys)
    args = (problem.A, problem.B, problem.sharing.generator,
            sys.stacked.disturbance[problem.sharing.modes], problem.C)
    index = problem.sharing.index
    shared = _clustered.hinf(*args, discrete=True, index=index, per_state=True)
    per_edge = _forward.hinf(*args, discrete=True, index=index)
    K = len(index)
    # both forms split each lifted cone in the measured subspace's coordinates
    assert shared.cones.count(4) // 2 == 3 * K < per_edge.cones.count(4) // 2 == K * K
    levels = []
    for f in (shared, per_edge):
        levels.append(_optimum(f))
    assert levels[0] == pytest.approx(levels[1], rel=1e-5)


@pytest.mark.parametrize("per_state", [False, True])
def test_split_shared_lyapunov_hinf_is_the_unsplit_form(per_state, monkeypatch):
    # the measured subspace's coordinates (mjls.design._measured) change the unknowns, not
    # the LMI: the same optimum as the form built with full variables and cones
    sys, _ = _common_lyapunov_family(3, 4, 2, True)
    problem = _problem(sys)
    args = (problem.A, problem.B, problem.sharing.generator,
            sys.stacked.disturbance[problem.sharing.modes], problem.C)
    kwargs = {"discrete": True, "index": problem.sharing.index, "per_state": per_state}
    levels = []
    for split in (True, False):
        with monkeypatch.context() as m:
            if not split:
                m.setattr(_forward, "measured_basis", lambda C: None)
            f = _clustered.hinf(*args, **kwargs)
            assert (8 in f.cones) is not split
            levels.append(_optimum(f))
    assert levels[0] == pytest.approx(levels[1], rel=1e-6)
