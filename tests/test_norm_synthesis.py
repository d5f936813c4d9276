"""H2 and H-infinity synthesis: gains verified by independent analysis, never unverified.

The H2 state-feedback optimum is checked against the coupled Riccati equations
(:func:`mjls.lqr`); every other synthesis against the exact mean-square test and a fresh
:func:`mjls.hinf_norm` / :func:`mjls.h2_norm` of the closed loop built here.
"""

import numpy as np
import pytest
from conftest import requires
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import mjls
from mjls.design import criteria

pytestmark = requires("cvxpy")

SEEDS = st.integers(0, 2**32 - 1)
DTS = st.sampled_from([0.0, 0.2])


def random_open_loop(seed, dt, N=2, n=3, m=1, p=2, spread=0.6):
    """A random open loop (often unstable modes), its chain, noise and disturbance."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, n, n)) * spread
    if dt:
        A = np.eye(n) + dt * A
        Q = rng.dirichlet(np.ones(N) * 2, size=N)
    else:
        Q = rng.uniform(0.3, 2.0, (N, N))
        np.fill_diagonal(Q, 0.0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
    B = rng.normal(size=(N, n, m))
    C = rng.normal(size=(N, p, n))
    return mjls.MarkovJumpSystem(A, B, C, Q, dt=dt, process_noise=np.eye(n),
                                 disturbance=rng.normal(size=(N, n, 1)))


def closed_loop(sys, gains, feedback, hinf):
    """The performance loop written out here: z = [x; u], w through E (or G for H2)."""
    N, n = sys.nmodes, sys.nstates
    A, B, C = sys.stacked.A, sys.stacked.B, sys.stacked.C
    K = np.stack(gains)
    KC = K if feedback == "state" else K @ C
    Ccl = np.concatenate([np.repeat(np.eye(n)[None], N, axis=0), KC], axis=1)
    if hinf:
        return mjls.MarkovJumpSystem(A + B @ KC, sys.stacked.disturbance, Ccl, sys.generator,
                                     dt=sys.dt)
    return mjls.MarkovJumpSystem(A + B @ KC, np.zeros((N, n, 0)), Ccl, sys.generator,
                                 process_noise=sys.stacked.process_noise, dt=sys.dt)


# -- H2 state feedback is the LQ regulator --------------------------------------------------
@pytest.mark.slow
@settings(max_examples=8)
@given(seed=SEEDS, dt=DTS)
def test_h2_state_feedback_reproduces_lqr(seed, dt):
    sys = random_open_loop(seed, dt, m=2, spread=0.4)
    try:
        lq = mjls.lqr(sys, np.eye(3), np.eye(2))
    except mjls.InfeasibleError:
        with pytest.raises((mjls.InfeasibleError, mjls.SolverError)):
            mjls.h2_synthesis(sys)
        return
    res = mjls.h2_synthesis(sys)
    np.testing.assert_allclose(np.stack(res.gains), np.stack(lq.gains), atol=1e-4)
    pi = sys.stationary_distribution()
    G = sys.stacked.process_noise
    if dt:
        EP = np.einsum("ij,jab->iab", sys.generator, np.stack(lq.P))
        cost = sum(pi[i] * np.trace(G[i].T @ EP[i] @ G[i]) for i in range(2))
    else:
        cost = sum(pi[i] * np.trace(G[i].T @ lq.P[i] @ G[i]) for i in range(2))
    assert res.norm**2 == pytest.approx(cost, rel=1e-7)    # exact cost of the LMI gains
    assert res.level**2 == pytest.approx(cost, rel=1e-5)   # the SDP optimum itself


def test_h2_weights_map_to_lqr_weights():
    sys = random_open_loop(3, 0.0)
    Qw, R = np.diag([1.0, 4.0, 0.25]), np.array([[9.0]])
    res = mjls.h2_synthesis(sys, output=np.sqrt(Qw), control_weight=np.sqrt(R))
    lq = mjls.lqr(sys, Qw, R)
    np.testing.assert_allclose(np.stack(res.gains), np.stack(lq.gains), atol=1e-4)


# -- every synthesis: verified or InfeasibleError -------------------------------------------
def bounded_real_lemma_holds(cl, P, gamma):
    """P_i > 0 and the bounded real LMI at level gamma, evaluated here mode by mode."""
    A, E, C, Q = cl.stacked.A, cl.stacked.B, cl.stacked.C, cl.generator
    I = np.eye(E.shape[2])
    for i in range(cl.nmodes):
        EP = sum(Q[i, j] * P[j] for j in range(cl.nmodes))
        if cl.isdtime():
            M = np.block([[A[i].T @ EP @ A[i] - P[i] + C[i].T @ C[i], A[i].T @ EP @ E[i]],
                          [E[i].T @ EP @ A[i], E[i].T @ EP @ E[i] - gamma**2 * I]])
        else:
            M = np.block([[A[i].T @ P[i] + P[i] @ A[i] + EP + C[i].T @ C[i], P[i] @ E[i]],
                          [E[i].T @ P[i], -gamma**2 * I]])
        if np.linalg.eigvalsh(P[i])[0] <= 0 or np.linalg.eigvalsh(M)[-1] > 1e-7 * abs(M).max():
            return False
    return True


@pytest.mark.slow
@settings(max_examples=8)
@given(seed=SEEDS, dt=DTS, feedback=st.sampled_from(["state", "output"]),
       criterion=st.sampled_from(["hinf", "h2"]))
def test_synthesis_is_verified_by_independent_analysis(seed, dt, feedback, criterion):
    sys = random_open_loop(seed, dt)
    design = mjls.hinf_synthesis if criterion == "hinf" else mjls.h2_synthesis
    try:
        res = design(sys, feedback=feedback)
    except (mjls.InfeasibleError, mjls.SolverError):
        if feedback == "state":
            # exact for state feedback: infeasible only without a stabilising gain
            with pytest.raises(mjls.InfeasibleError):
                mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))
        # output feedback: the structural LMI is only sufficient, nothing to compare
        assume(feedback == "state")
        return
    cl = closed_loop(sys, res.gains, feedback, criterion == "hinf")
    assert mjls.ms_stability(cl).stable
    if criterion == "hinf":
        achieved = mjls.hinf_norm(cl)
        assert achieved.norm <= res.level * (1 + res.rtol)
        # the reported norm, checked without hinf_norm: an upper value by the bounded real
        # lemma evaluated here, a lower one by the explicit disturbance's exact gain
        assert bounded_real_lemma_holds(cl, achieved.P, res.norm * (1 + 1e-5))
        assert achieved.direction.gain <= res.norm * (1 + 1e-9)
        if res.optimal:   # exact synthesis: no gain beats its optimum
            assert res.optimum <= achieved.bracket[1] * (1 + 1e-5)
    else:
        assert mjls.h2_norm(cl) <= res.level * (1 + res.rtol)
        assert mjls.h2_norm(cl) == pytest.approx(res.norm, rel=1e-9)
    if feedback == "output":
        np.testing.assert_allclose(sys.feedback(res.gains).A, cl.A)


@pytest.mark.slow
def test_output_feedback_with_full_measurements_equals_state_feedback():
    """With C_i = I the structural constraint is void: the same optimum."""
    sys = random_open_loop(1, 0.0, m=2, spread=0.4)
    sys = mjls.MarkovJumpSystem(sys.stacked.A, sys.stacked.B, np.eye(3), sys.generator,
                                process_noise=np.eye(3))
    stable = mjls.MarkovJumpSystem([[[-1.0]], [[-2.0]]], 1.0, 1.0, [[-1, 1], [2, -2]],
                                   disturbance=1.0)
    for design, plant in ((mjls.h2_synthesis, sys), (mjls.hinf_synthesis, stable)):
        state, output = design(plant, feedback="state"), design(plant, feedback="output")
        assert output.optimum == pytest.approx(state.optimum, rel=1e-5)
        assert state.optimal and not output.optimal


def test_scalar_hinf_optimum():
    """dx = (-x + u + w) dt, z = [x; u]: K = -1 attains 1/sqrt(2)."""
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], disturbance=1.0)
    res = mjls.hinf_synthesis(sys)
    assert res.optimum == pytest.approx(2**-0.5, rel=1e-5)
    assert res.gains[0][0, 0] == pytest.approx(-1.0, abs=0.05)
    assert res.norm <= res.level <= res.optimum * (1 + 1e-3) * (1 + 1e-9)


def units_plant(c):
    """Two modes, two states, the clock in units 1/c."""
    return mjls.MarkovJumpSystem(c * np.array([[-1.0, -0.5], [0.0, -2.0]]), c * np.ones((2, 1)),
                                 np.eye(2), [[-c, c], [2 * c, -2 * c]],
                                 disturbance=c * np.array([[1.0], [0.3]]))


@pytest.mark.parametrize(("c", "sz"), [(1e-4, 1e5), (1e4, 1e-5)])
def test_lmi_hinf_design_is_verified_in_any_units(c, sz):
    """The SDP analysis of these loops failed ('infeasible', a crash); the Riccati one holds.

    The gains are verified by the coupled Riccati analysis, not by the SDP solver; the
    achieved norm, mapped back (it scales with z), is that of the unscaled design, and the
    SDP analysis of the loop in unit data agrees with it.
    """
    base = mjls.hinf_synthesis(units_plant(1.0), method="lmi")
    res = mjls.hinf_synthesis(units_plant(c), method="lmi", output=sz * np.eye(2),
                              control_weight=[[sz]])
    assert res.analysis.solver == "riccati"
    assert res.norm / sz == pytest.approx(base.norm, rel=1e-6)
    assert res.norm <= res.level * (1 + res.rtol)
    unit_loop = closed_loop(units_plant(1.0), res.gains, "state", hinf=True)
    lmi = mjls.hinf_norm(unit_loop, method="lmi")
    assert lmi.verified and lmi.norm == pytest.approx(res.norm / sz, rel=1e-6)


def test_acc_output_feedback_puts_no_gain_on_the_blind_channel():
    sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
                                [[-4, 4], [0.5, -0.5]], disturbance=[[0], [-1]])
    res = mjls.hinf_synthesis(sys, feedback="output", output=[[1.0, 0.0]], backoff=0.5)
    assert res.gains[0][0, 0] == 0.0
    assert mjls.ms_stability(sys.feedback(res.gains)).stable


def test_unverified_gains_are_never_returned(monkeypatch):
    """If the analysis disagrees with the promise, SolverError, not gains."""
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], disturbance=1.0)

    def pessimist(cl, **kwargs):
        cert = mjls.hinf_norm(cl, **kwargs)
        return cert.__class__(**{**cert.__dict__, "norm": 10 * cert.norm})

    monkeypatch.setattr(criteria, "hinf_norm", pessimist)
    with pytest.raises(mjls.SolverError, match="exceeds the promised level"):
        mjls.hinf_synthesis(sys, method="lmi")


def test_unstabilisable_system_raises():
    sys = mjls.MarkovJumpSystem(1.0, 0.0, 1.0, [[0.0]], disturbance=1.0, process_noise=1.0)
    for design in (mjls.hinf_synthesis, mjls.h2_synthesis):
        # the solver may prove it (InfeasibleError) or fail on it (SolverError): never gains
        with pytest.raises((mjls.InfeasibleError, mjls.SolverError)):
            design(sys)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"feedback": "dynamic"}, "feedback must be one of"),
    ({"output": np.ones((1, 3))}, "output"),
    ({"control_weight": np.ones((1, 2))}, "control_weight"),
    ({"margin": -1.0}, "margin"),
    ({"input": "noise"}, "input"),
])
def test_bad_arguments(kwargs, match):
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], disturbance=1.0)
    with pytest.raises(ValueError, match=match):
        mjls.hinf_synthesis(sys, **kwargs)


def test_no_control_input():
    sys = mjls.MarkovJumpSystem(-1.0, np.zeros((1, 0)), 1.0, [[0.0]], disturbance=1.0)
    with pytest.raises(ValueError, match="control input"):
        mjls.h2_synthesis(sys, input="disturbance")


def test_display():
    res = mjls.hinf_synthesis(mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], disturbance=1.0))
    assert "u = K_i x" in repr(res) and "promised level" in repr(res)
    assert "<table>" in res._repr_html_()


# -- the ACC design -------------------------------------------------------------------------
@pytest.mark.slow
def test_acc_hinf_design_beats_pgc_on_the_worst_case_gap_gain():
    from mjls.acc import acc_system
    from mjls.acc.hinf import hinf_design

    plant = acc_system()
    design = hinf_design(plant)
    assert design.gains[0][0, 0] == 0.0                       # C_0 blinds the distance
    cl = plant.feedback(design.gains)
    assert mjls.ms_stability(cl).stable
    assert design.gap_norm.norm == pytest.approx(
        mjls.hinf_norm(cl, output=[[1.0, 0.0]]).norm, rel=1e-6)
    pgc = plant.feedback(mjls.pgc_synthesis(plant, 0.8, 0.1, 1.0).gains)
    pgc_gap = mjls.hinf_norm(pgc, output=[[1.0, 0.0]])
    assert design.gap_norm.bracket[1] < pgc_gap.bracket[0]
    # ... and PGC keeps the smaller stationary noise response
    assert np.trace(mjls.steady_state_moment(pgc)) < design.stationary_mean_square
