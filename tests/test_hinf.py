"""H-infinity and H2 norms of Markov jump linear systems: the certificates of mjls.hinf.

References written here independently: a frequency sweep of the one-mode transfer
function, python-control's SLICOT norm (when slycot is installed), the exact H2 norm from
stationary moments, and a seeded Monte Carlo of an explicit disturbance signal.
"""

import importlib.util

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from _solver_faults import break_solver, maximising
from _systems import random_chain, stable_modes
from conftest import requires
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls
from mjls.hinf import _excitation_forms, _worst_feedback

pytestmark = requires("cvxpy")

SEEDS = st.integers(0, 2**32 - 1)
DTS = st.sampled_from([0.0, 1.0])
HAS_SLYCOT = importlib.util.find_spec("slycot") is not None


# -- random systems -------------------------------------------------------------------------
def random_loop(seed, dt, N=3, n=3, l=2, r=2):
    rng = np.random.default_rng(seed)
    A = stable_modes(rng, N, n, dt)
    E, C = rng.normal(size=(N, n, l)), rng.normal(size=(N, r, n))
    return mjls.MarkovJumpSystem(A, E, C, random_chain(rng, N, dt), dt=dt, process_noise=E)


def one_mode_plant(rng, n, outputs, dt):
    """A stable (A, E, C) with two disturbance inputs, drawn in that order."""
    A = stable_modes(rng, 1, n, dt)[0]
    return A, rng.normal(size=(n, 2)), rng.normal(size=(outputs, n))


def one_mode(A, E, C, dt):
    """The plant as a one-mode Markov jump system."""
    return mjls.MarkovJumpSystem(A, E, C, [[1.0]] if dt else [[0.0]], dt=dt)


def sweep_norm(A, E, C, dt):
    """Peak of sigma_max(C (sI - A)^-1 E) over frequency: a grid, then a bounded refinement."""
    n = A.shape[0]

    def gain(w):
        s = np.exp(1j * w) if dt else 1j * w
        return np.linalg.norm(C @ np.linalg.solve(s * np.eye(n) - A, E), 2)

    grid = np.linspace(0, np.pi, 4001) if dt else np.concatenate([[0], np.logspace(-3, 3, 4000)])
    values = np.array([gain(w) for w in grid])
    k = int(np.argmax(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    res = scipy.optimize.minimize_scalar(lambda w: -gain(w), bounds=(lo, hi), method="bounded",
                                         options={"xatol": 1e-12})
    return max(-res.fun, values.max())


# -- one mode: the classical norm -------------------------------------------------------------
@pytest.mark.slow
@settings(max_examples=8)
@given(seed=SEEDS, dt=DTS)
def test_one_mode_equals_the_frequency_sweep(seed, dt):
    A, E, C = one_mode_plant(np.random.default_rng(seed), 3, 2, dt)
    cert = mjls.hinf_norm(one_mode(A, E, C, dt))
    assert cert.verified
    assert cert.norm == pytest.approx(sweep_norm(A, E, C, dt), rel=1e-6)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_SLYCOT, reason="slycot is not installed")
@settings(max_examples=8)
@given(seed=SEEDS, dt=DTS)
def test_one_mode_equals_slicot(seed, dt):
    A, E, C = one_mode_plant(np.random.default_rng(seed), 4, 3, dt)
    sys = control.ss(A, E, C, np.zeros((3, 2)), dt=dt if dt else 0)
    reference = control.norm(sys, "inf", tol=1e-10, method="slycot")
    cert = mjls.hinf_norm(one_mode(A, E, C, dt))
    assert cert.norm == pytest.approx(reference, rel=1e-6)


@pytest.mark.slow
@settings(max_examples=6)
@given(seed=SEEDS, dt=DTS)
def test_identical_modes_give_the_one_mode_norm(seed, dt):
    rng = np.random.default_rng(seed)
    A, E, C = one_mode_plant(rng, 3, 2, dt)
    one = mjls.hinf_norm(one_mode(A, E, C, dt))
    many = mjls.hinf_norm(mjls.MarkovJumpSystem(A, E, C, random_chain(rng, 3, dt), dt=dt))
    assert many.norm == pytest.approx(one.norm, rel=1e-6)


def test_scalar_closed_form():
    """dx = -a x dt + w dt, z = x: the norm is 1/a (peak at frequency 0)."""
    cert = mjls.hinf_norm(mjls.MarkovJumpSystem(-4.0, 1.0, 1.0, [[0.0]]))
    assert float(cert) == pytest.approx(0.25, rel=1e-7)
    assert cert.bracket[0] <= cert.bracket[1] == cert.norm


# -- several modes: the sandwich ----------------------------------------------------------------
@pytest.mark.slow
@settings(max_examples=10)
@given(seed=SEEDS, dt=DTS)
def test_upper_and_lower_values_sandwich_the_norm(seed, dt):
    cl = random_loop(seed, dt)
    cert = mjls.hinf_norm(cl)
    lower, upper = cert.bracket
    assert 0 < lower <= upper == cert.norm
    assert (upper - lower) / upper < 0.02
    assert cert.verified == ((upper - lower) <= cert.rtol * upper)
    # the lower value is the exact gain of the explicit disturbance it names
    d = cert.direction
    assert d.gain == pytest.approx(lower)
    assert np.linalg.norm(d.vector) == pytest.approx(1.0)
    assert d.feedback.shape == (cl.nmodes, 2, cl.nstates)


@pytest.mark.slow
@settings(max_examples=6)
@given(seed=SEEDS, dt=DTS)
def test_certificate_satisfies_the_bounded_real_lemma(seed, dt):
    """P_i > 0 and the LMI at the upper value, evaluated here mode by mode."""
    cl = random_loop(seed, dt)
    cert = mjls.hinf_norm(cl)
    A, E, C, Q = cl.stacked.A, cl.stacked.B, cl.stacked.C, cl.generator
    g2 = cert.norm**2
    for i, P in enumerate(cert.P):
        assert np.linalg.eigvalsh(P)[0] > 0
        EP = sum(Q[i, j] * cert.P[j] for j in range(cl.nmodes))
        if dt:
            M = np.block([[A[i].T @ EP @ A[i] - P + C[i].T @ C[i], A[i].T @ EP @ E[i]],
                          [E[i].T @ EP @ A[i], E[i].T @ EP @ E[i] - g2 * np.eye(2)]])
        else:
            M = np.block([[A[i].T @ P + P @ A[i] + EP + C[i].T @ C[i], P @ E[i]],
                          [E[i].T @ P, -g2 * np.eye(2)]])
        assert np.linalg.eigvalsh(M)[-1] < 1e-7 * np.linalg.norm(M, 2)


def exact_gain(cl, L, mode, v, a):
    """The exact gain of w = L x + e through the module's quadratic forms (shared code)."""
    A, E, C = cl.stacked.A, cl.stacked.B, cl.stacked.C
    F = np.zeros((cl.nmodes, C.shape[1], E.shape[2]))
    for Nz, Nw, decay in _excitation_forms(A, E, C, F, cl.generator, L, cl.isdtime()):
        if decay == a:
            return np.sqrt((v @ Nz[mode] @ v) / (v @ Nw[mode] @ v))
    raise AssertionError("decay not on the grid")


@pytest.mark.slow
@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_explicit_disturbance_gain_agrees_with_monte_carlo(dt):
    """The energies of z and w under w = L_r x + e, simulated path by path."""
    cl = random_loop(7, dt, N=2, n=2, l=1, r=1)
    A, E, C, Q = cl.stacked.A, cl.stacked.B, cl.stacked.C, cl.generator
    cert = mjls.hinf_norm(cl)
    F = np.zeros((2, 1, 1))
    # a well-damped disturbance policy (a level far above the norm) keeps the horizon short
    L = _worst_feedback(A, E, C, F, Q, 4 * cert.norm**2, bool(dt), np.zeros((2, 1, 2)))
    v = np.array([1.0])
    mode = 0
    forms = _excitation_forms(A, E, C, F, Q, L, bool(dt))
    a = forms[len(forms) // 2][2]
    gain = exact_gain(cl, L, mode, v, a)
    assert gain <= cert.norm
    loop = mjls.MarkovJumpSystem(A + E @ L, np.zeros((2, 2, 0)), np.eye(2), Q,
                                 disturbance=E, dt=dt)
    if dt:
        t = np.arange(0.0, 200.0)
        e = (t == 0).astype(float)[None, :] * v[:, None]
    else:
        t = np.linspace(0.0, 20.0, 2001)
        e = v[:, None] * np.exp(-a * t)[None, :]
    sim = mjls.simulate(loop, t, np.zeros(2), mode, n_paths=2000, rng=11, disturbance=e)
    x, r = sim.states, sim.modes
    w = np.einsum("ptab,pbt->pat", L[r], x) + e[None]
    z = np.einsum("ptab,pbt->pat", C[r], x)
    if dt:
        energy_z, energy_w = (z**2).sum(axis=(1, 2)), (w**2).sum(axis=(1, 2))
    else:
        energy_z = np.trapezoid((z**2).sum(axis=1), t, axis=1)
        energy_w = np.trapezoid((w**2).sum(axis=1), t, axis=1)
    estimate = np.sqrt(energy_z.mean() / energy_w.mean())
    assert estimate == pytest.approx(gain, rel=0.05)


# -- stability, arguments ------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_unstable_loop_has_infinite_norm(dt):
    A = 1.5 if dt else 0.5
    cl = mjls.MarkovJumpSystem(A, 1.0, 1.0, [[1.0]] if dt else [[0.0]], dt=dt,
                               process_noise=1.0)
    cert = mjls.hinf_norm(cl)
    assert cert.norm == np.inf and cert.bracket == (np.inf, np.inf) and cert.P is None
    assert not mjls.ms_stability(cl).stable
    assert mjls.h2_certificate(cl).norm == np.inf


def test_mode_switching_can_destabilise_stable_modes():
    """Each mode stable, the jump loop not: the norm is inf (exact test first)."""
    A = [np.array([[-0.1, 5.0], [0.0, -0.1]]), np.array([[-0.1, 0.0], [5.0, -0.1]])]
    cl = mjls.MarkovJumpSystem(A, np.eye(2), np.eye(2), [[-5, 5], [5, -5]])
    assert not mjls.ms_stability(cl).stable
    assert mjls.hinf_norm(cl).norm == np.inf


@pytest.mark.slow
def test_input_and_output_selection():
    sys = mjls.MarkovJumpSystem([[-1.0, 0.0], [0.0, -2.0]], [[1.0], [0.0]], [[1.0, 1.0]],
                                [[-1, 1], [1, -1]], disturbance=[[0.0], [1.0]])
    assert mjls.hinf_norm(sys).norm == pytest.approx(1.0, rel=1e-6)
    assert mjls.hinf_norm(sys, "disturbance").norm == pytest.approx(0.5, rel=1e-6)
    assert mjls.hinf_norm(sys, [[0.0], [1.0]]).norm == pytest.approx(0.5, rel=1e-6)
    unreached = mjls.hinf_norm(sys, output=[[0.0, 1.0]])   # w does not reach z
    assert unreached.bracket[0] == 0 and unreached.norm <= 1e-4 * (1 + 1e-6)
    assert not unreached.verified
    assert mjls.hinf_norm(sys, output="state").norm == pytest.approx(1.0, rel=1e-6)
    with_f = mjls.hinf_norm(sys, output=[[1.0, 0.0]], feedthrough=[[1.0]])
    assert with_f.norm == pytest.approx(2.0, rel=1e-6)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"input": "noise"}, "input must be one of"),
    ({"input": np.ones((3, 1))}, "input"),
    ({"output": np.ones((1, 3))}, "output"),
    ({"output": "x"}, "output must be"),
    ({"feedthrough": np.ones((2, 2))}, "feedthrough"),
    ({"rtol": 0.0}, "rtol"),
    ({"input": "process_noise"}, "no"),
])
def test_bad_arguments(kwargs, match):
    sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]])
    with pytest.raises(ValueError, match=match):
        mjls.hinf_norm(sys, **kwargs)


def test_not_a_system():
    with pytest.raises(ValueError, match="cl must be a MarkovJumpSystem"):
        mjls.hinf_norm(np.eye(2))


def test_display():
    cert = mjls.hinf_norm(mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]]))
    assert "H-infinity norm" in repr(cert) and "bracket" in repr(cert)
    assert "<table>" in cert._repr_html_()
    h2 = mjls.h2_certificate(mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], process_noise=1.0))
    assert "exact" in repr(h2) and "<table>" in h2._repr_html_()


# -- the status policy: a solver failure on a stable loop is numerical -------------------------
STABLE_LOOP = mjls.MarkovJumpSystem([[[-1.0, 1.0], [0.0, -2.0]], [[-3.0, 0.0], [1.0, -1.0]]],
                                    [[0.0], [1.0]], np.eye(2), [[-1, 1], [2, -2]],
                                    process_noise=[[1.0], [0.5]])


def assert_numerical(info, status):
    err = info.value
    assert not isinstance(err, mjls.InfeasibleError)
    assert (err.solver, err.status) == ("CLARABEL", status)
    assert "CLARABEL" in str(err) and "solver='SCS'" in str(err)


@pytest.mark.parametrize("fault", ["crash", "optimal_inaccurate", "user_limit", "infeasible",
                                   "unbounded"])
@pytest.mark.parametrize("name", ["hinf_norm", "h2_certificate"])
def test_solver_failures_of_the_norm_lmis_are_solver_errors(monkeypatch, name, fault):
    """The loop is mean-square stable, so its LMI is feasible: even 'infeasible' proves
    nothing here but a numerical failure."""
    calls = break_solver(monkeypatch, fault)
    kw = {"method": "lmi"} if name == "hinf_norm" else {}
    with pytest.raises(mjls.SolverError) as info:
        getattr(mjls, name)(STABLE_LOOP, **kw)
    assert_numerical(info, "solver_error" if fault == "crash" else fault)
    assert calls   # the fault was reached
    if fault in ("infeasible", "unbounded"):
        assert "mean-square stable" in str(info.value)


def test_no_strictly_feasible_point_is_a_solver_error(monkeypatch):
    # the optimum is solved for real; every centring step fails
    break_solver(monkeypatch, "crash", when=maximising)
    with pytest.raises(mjls.SolverError, match="no strictly feasible point") as info:
        mjls.hinf_norm(STABLE_LOOP, method="lmi")
    assert_numerical(info, "solver_error")
    assert "numerical failure" in str(info.value)


# -- rtol is a target: one missed is a SolverError, never a quiet verified=False --------------
def test_a_missed_rtol_of_the_hinf_lmi_is_a_solver_error():
    """The SDP's bracket on this loop is about 1e-8 wide: within rtol = 1e-6, and out of
    reach at 1e-10 (its lower value is not refined), which raises."""
    cert = mjls.hinf_norm(STABLE_LOOP, method="lmi", rtol=1e-6)
    lower, upper = cert.bracket
    assert cert.verified and upper - lower <= 1e-6 * upper
    with pytest.raises(mjls.SolverError, match=r"wider than rtol = 1\.0e-10") as info:
        mjls.hinf_norm(STABLE_LOOP, method="lmi", rtol=1e-10)
    err = info.value
    assert not isinstance(err, mjls.InfeasibleError)
    assert (err.solver, err.status) == ("CLARABEL", "rtol not met")
    assert f"{upper:.10g}" in str(err) and "method='riccati'" in str(err)


def test_a_missed_rtol_of_the_h2_lmi_is_a_solver_error():
    """The Gramian LMI's value agrees with the exact H2 norm to about 1e-10 here."""
    cert = mjls.h2_certificate(STABLE_LOOP)
    assert cert.verified and cert.relative_gap <= cert.rtol
    with pytest.raises(mjls.SolverError, match=r"more than rtol = 1\.0e-14") as info:
        mjls.h2_certificate(STABLE_LOOP, rtol=1e-14)
    err = info.value
    assert (err.solver, err.status) == ("CLARABEL", "rtol not met")
    assert f"{cert.exact:.10g}" in str(err) and err.margin < 0


def test_violated_gramian_inequalities_are_a_solver_error(monkeypatch):
    # no Gramian satisfies the inequalities with a relative margin of 1
    monkeypatch.setattr(mjls.hinf, "GRAMIAN_RTOL", -1.0)
    with pytest.raises(mjls.SolverError, match="Gramian inequalities") as info:
        mjls.h2_certificate(STABLE_LOOP)
    assert_numerical(info, "optimal")


# -- H2 by Gramian LMIs -------------------------------------------------------------------------
def stationary_h2(cl):
    """sqrt(sum_i tr C_i X_i C_i^T), X the stationary moments by one Kronecker solve here."""
    N, n = cl.nmodes, cl.nstates
    A, C, G = cl.stacked.A, cl.stacked.C, cl.stacked.process_noise
    pi, Q, I = cl.stationary_distribution(), cl.generator, np.eye(n)
    R = np.concatenate([pi[i] * (G[i] @ G[i].T).ravel() for i in range(N)])
    if cl.isdtime():     # X_j = sum_i p_ij (A_i X_i A_i^T + pi_i G_i G_i^T)
        T = np.kron(Q.T, np.eye(n * n)) @ scipy.linalg.block_diag(*[np.kron(a, a) for a in A])
        X = np.linalg.solve(np.eye(N * n * n) - T, np.kron(Q.T, np.eye(n * n)) @ R)
    else:
        L = (scipy.linalg.block_diag(*[np.kron(a, I) + np.kron(I, a) for a in A])
             + np.kron(Q.T, np.eye(n * n)))
        X = np.linalg.solve(L, -R)
    X = X.reshape(N, n, n)
    return np.sqrt(sum(np.trace(C[i] @ X[i] @ C[i].T) for i in range(N)))


@pytest.mark.slow
@settings(max_examples=10)
@given(seed=SEEDS, dt=DTS)
def test_h2_lmi_equals_the_exact_norm(seed, dt):
    cl = random_loop(seed, dt)
    cert = mjls.h2_certificate(cl)
    assert cert.verified
    exact = stationary_h2(cl)
    assert cert.norm == pytest.approx(exact, rel=1e-6)
    assert cert.exact == pytest.approx(exact, rel=1e-9)


@settings(max_examples=5)
@given(seed=SEEDS, dt=DTS)
def test_h2_one_mode_equals_python_control(seed, dt):
    rng = np.random.default_rng(seed)
    A = stable_modes(rng, 1, 3, dt)[0]
    W, C = rng.normal(size=(3, 2)), rng.normal(size=(2, 3))
    cl = mjls.MarkovJumpSystem(A, np.zeros((3, 0)), C, [[1.0]] if dt else [[0.0]],
                               process_noise=W, dt=dt)
    reference = control.norm(control.ss(A, W, C, 0, dt=dt if dt else 0), 2)
    assert float(mjls.h2_certificate(cl)) == pytest.approx(reference, rel=1e-6)
