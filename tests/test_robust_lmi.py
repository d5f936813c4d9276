"""LMIs on hostile but valid systems: stiff, non-normal, fast-switching, near-absorbing.

The property under test, for every family, in both time domains: a call either returns a
certificate or gains that verify independently (the eigenvalues of the returned P_i and of
the coupled Lyapunov expression recomputed here in numpy, the recovered gains and the
structural constraint), or raises ``mjls.InfeasibleError`` (analysis: only for a loop that
is not mean-square stable) or ``mjls.SolverError`` (a numerical failure); never an
unverified answer, never another exception.  Hypothesis is seeded (tests/conftest.py).
"""

import numpy as np
import pytest
from conftest import requires
from hypothesis import given, settings
from hypothesis import strategies as st
from lmi_checks import max_eig, qcal

import mjls

pytestmark = requires("cvxpy")

SEEDS = st.integers(0, 2**32 - 1)
EXAMPLES = 12


def rotation(rng, n):
    U, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return U


def rates(rng, N, log_lo, log_hi):
    Q = 10.0 ** rng.uniform(log_lo, log_hi, (N, N))
    np.fill_diagonal(Q, 0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def transitions(rng, N, log_stay):
    """Rows that leave their mode with probability 10^-log_stay (near-absorbing)."""
    leave = 10.0 ** -rng.uniform(0, log_stay, N)
    P = np.zeros((N, N))
    for i in range(N):
        w = rng.uniform(0.1, 1.0, N - 1)
        P[i, [j for j in range(N) if j != i]] = leave[i] * w / w.sum()
        P[i, i] = 1 - leave[i] if N > 1 else 1.0
    return P


def loop(A, generator, dt, rng):
    n = A[0].shape[0]
    G = [rng.standard_normal((n, 1)) for _ in A]
    return mjls.MarkovJumpSystem(list(A), np.zeros((n, 1)), np.eye(n), generator,
                                 process_noise=G, dt=True if dt else 0)


# -- the families ------------------------------------------------------------------------------
def stiff(seed, N, n, log_ratio, discrete):
    """Eigenvalues spread over log_ratio decades, rotated: stiffness ratio 10^log_ratio."""
    rng = np.random.default_rng(seed)
    A = []
    for _ in range(N):
        spread = np.logspace(-log_ratio / 2, log_ratio / 2, n)
        lam = 1 - 1 / (1 + spread) if discrete else -spread
        U = rotation(rng, n)
        A.append(U @ np.diag(lam * rng.uniform(0.5, 1.0, n)) @ U.T)
    gen = transitions(rng, N, 3) if discrete else rates(rng, N, -2, 2)
    return loop(A, gen, discrete, rng)


def non_normal(seed, N, n, log_ratio, discrete):
    """Stable diagonal d_i with an off-diagonal entry 10^log_ratio times larger."""
    rng = np.random.default_rng(seed)
    A = []
    for _ in range(N):
        d = rng.uniform(0.2, 0.9) if discrete else -rng.uniform(0.5, 2.0)
        Ai = d * np.eye(n)
        Ai[0, n - 1] = abs(d) * 10.0**log_ratio
        A.append(Ai)
    gen = transitions(rng, N, 2) if discrete else rates(rng, N, -1, 1)
    return loop(A, gen, discrete, rng)


def fast_switching(seed, log_rate):
    """Two scalar modes, one unstable, switching at rate 10^log_rate (10^-10 to 10^10)."""
    rng = np.random.default_rng(seed)
    A = [np.array([[rng.uniform(0.0, 1.0)]]), np.array([[-rng.uniform(1.5, 3.0)]])]
    q = 10.0**log_rate
    return loop(A, np.array([[-q, q], [q, -q]]), False, rng)


def near_absorbing(seed, N, log_stay):
    """Discrete chain that leaves its mode with probabilities down to 10^-10."""
    rng = np.random.default_rng(seed)
    A = [rng.uniform(0.3, 1.2) * rotation(rng, 2) for _ in range(N)]
    return loop(A, transitions(rng, N, log_stay), True, rng)


# -- independent verification ------------------------------------------------------------------
def verify_certificate(cl, cert):
    """Everything the certificate claims, recomputed from cert.P in numpy."""
    discrete = bool(cl.dt)
    P = [np.asarray(Pi) for Pi in cert.P]
    assert all(np.linalg.eigvalsh(Pi)[0] > 0 for Pi in P)
    Qc = qcal(cl.A, P, np.asarray(cl.generator), discrete)
    assert all(max_eig(Qi) < 0 for Qi in Qc)
    gamma1 = -max(max_eig(Qi) for Qi in Qc)
    size = max(np.linalg.norm(Qi, 2) for Qi in Qc)
    assert abs(cert.gamma1 - gamma1) <= 1e-8 * size + 1e-9 * gamma1
    gamma2 = min(np.linalg.eigvalsh(Pi)[0] for Pi in P)
    gamma3 = max(np.linalg.eigvalsh(Pi)[-1] for Pi in P)
    assert cert.gamma3 == pytest.approx(gamma3, rel=1e-9)
    assert abs(cert.gamma2 - gamma2) <= 1e-9 * gamma3
    assert cert.bound == pytest.approx(cert.gamma3 * cert.c1 / (cert.gamma1 * cert.gamma2))


def verify_synthesis(sys, res):
    """Gains from F, Y; the structural constraint; P = S^-1 certifies the recovered loop."""
    K = [np.linalg.solve(Y.T, F.T).T for Y, F in zip(res.Y, res.F, strict=True)]
    np.testing.assert_allclose(np.stack(res.gains), np.stack(K), rtol=1e-10, atol=1e-12)
    for C, S, Y in zip(sys.C, res.S, res.Y, strict=True):
        scale = np.linalg.norm(C) * (np.linalg.norm(S) + np.linalg.norm(Y))
        assert np.linalg.norm(C @ S - Y @ C) <= 1e-6 * scale
    cl = sys.feedback(res.gains)
    P = [np.linalg.inv(S) for S in res.S]
    for Q in res.generators:
        assert all(np.linalg.eigvalsh(Pi)[0] > 0 for Pi in P)
        assert all(max_eig(Qi) < 0 for Qi in qcal(cl.A, P, Q, bool(cl.dt)))
    verify_certificate(cl, res.certificate)


def analyse(cl, **kwargs):
    try:
        cert = mjls.ubs_analysis(cl, **kwargs)
    except mjls.InfeasibleError as err:
        # Proposition 1 is necessary for mean-square stability: only the exact test's
        # proof (or, uncertified, the solver's) may say that no certificate exists
        verdict = mjls.ms_stability(cl)
        assert not (verdict.stable and verdict.certified), str(err)
        assert err.status is not None and str(err)
        return None
    except mjls.SolverError as err:
        assert err.solver and err.status is not None and str(err)
        return None
    verify_certificate(cl, cert)
    return cert


def design(sys, gamma1=None):
    try:
        res = (mjls.ssc_synthesis(sys) if gamma1 is None
               else mjls.pgc_synthesis(sys, gamma1, 0.01, 1.0))
    except (mjls.InfeasibleError, mjls.SolverError) as err:
        assert err.status is not None and str(err)
        return None
    verify_synthesis(sys, res)
    return res


def stabilisable(closed: mjls.MarkovJumpSystem, seed: int, m: int):
    """An open loop whose state feedback K gives ``closed``: A_i = A_cl,i - B_i K_i."""
    rng = np.random.default_rng(seed + 7)
    N, n = closed.nmodes, closed.nstates
    B = rng.standard_normal((N, n, m))
    K = rng.standard_normal((N, m, n))
    A = [closed.A[i] - B[i] @ K[i] for i in range(N)]
    return mjls.MarkovJumpSystem(A, list(B), np.eye(n), closed.generator,
                                 noise=0.1 * np.eye(n), dt=closed.dt)


# -- analysis ----------------------------------------------------------------------------------
class TestAnalysis:
    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(2, 4),
           log_ratio=st.floats(0, 12), discrete=st.booleans())
    def test_stiff(self, seed, N, n, log_ratio, discrete):
        analyse(stiff(seed, N, n, log_ratio, discrete), objective="gamma3")

    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, N=st.integers(1, 2), n=st.integers(2, 4),
           log_ratio=st.floats(0, 8), discrete=st.booleans())
    def test_non_normal(self, seed, N, n, log_ratio, discrete):
        analyse(non_normal(seed, N, n, log_ratio, discrete), objective="gamma3")

    @pytest.mark.slow
    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, log_rate=st.floats(-10, 10))
    def test_fast_switching(self, seed, log_rate):
        analyse(fast_switching(seed, log_rate))

    @pytest.mark.slow
    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, N=st.integers(2, 3), log_stay=st.floats(0, 10))
    def test_near_absorbing_chains(self, seed, N, log_stay):
        analyse(near_absorbing(seed, N, log_stay))

    @pytest.mark.slow
    def test_moderate_members_are_certified(self):
        # the property above must not pass by raising everywhere
        for cl in (stiff(1, 2, 3, 3.0, False), stiff(1, 2, 3, 3.0, True),
                   non_normal(2, 2, 2, 2.0, False), non_normal(2, 2, 2, 2.0, True),
                   fast_switching(3, 5.0), near_absorbing(5, 2, 1.0)):
            assert mjls.ms_stability(cl).stable
            assert analyse(cl) is not None

    def test_solver_optimal_but_wrong_is_refused(self):
        # switching at 1e10 per second: the solver reports optimal for P that does not
        # satisfy the inequality in floating point; it must be an error, not a result
        cl = fast_switching(0, 10.0)
        try:
            cert = mjls.ubs_analysis(cl)
        except mjls.SolverError as err:
            assert err.status is not None
        else:
            verify_certificate(cl, cert)

    def test_unstable_members_raise(self):
        cl = non_normal(5, 1, 3, 4.0, False)
        unstable = cl.with_generator(cl.generator)
        A = [-Ai for Ai in unstable.A]   # eigenvalues +d: unstable
        bad = mjls.MarkovJumpSystem(A, np.zeros((3, 1)), np.eye(3), cl.generator,
                                    process_noise=cl.process_noise)
        with pytest.raises(mjls.InfeasibleError):
            mjls.ubs_analysis(bad)


# -- synthesis ---------------------------------------------------------------------------------
class TestSynthesis:
    @pytest.mark.slow
    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, N=st.integers(1, 2), n=st.integers(2, 3),
           log_ratio=st.floats(0, 8), discrete=st.booleans())
    def test_stiff_open_loops(self, seed, N, n, log_ratio, discrete):
        design(stabilisable(stiff(seed, N, n, log_ratio, discrete), seed, 1))

    @pytest.mark.slow
    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, N=st.integers(1, 2), n=st.integers(2, 3),
           log_ratio=st.floats(0, 6), discrete=st.booleans(),
           gamma1=st.floats(0.001, 0.1))
    def test_non_normal_open_loops(self, seed, N, n, log_ratio, discrete, gamma1):
        sys = stabilisable(non_normal(seed, N, n, log_ratio, discrete), seed, 1)
        design(sys)
        design(sys, gamma1)

    @pytest.mark.slow
    @settings(max_examples=EXAMPLES)
    @given(seed=SEEDS, log_stay=st.floats(0, 10))
    def test_near_absorbing_open_loops(self, seed, log_stay):
        design(stabilisable(near_absorbing(seed, 2, log_stay), seed, 1))

    def test_moderate_members_are_designed(self):
        for closed in (stiff(1, 2, 3, 2.0, False), non_normal(2, 2, 2, 1.0, True)):
            assert design(stabilisable(closed, 1, 1)) is not None


def test_chain_with_a_rare_mode_keeps_its_certificate():
    # leaving probabilities near 1e-10: the certificate does not need the stationary
    # distribution; the exact moment is either right or reported as unknown (nan)
    from lmi_checks import stationary_second_moment

    cl = near_absorbing(15, 2, 10.0)   # stationary_distribution() fails on it today
    leave = 1 - np.diag(np.asarray(cl.generator))
    assert leave.min() < 1e-6
    cert = analyse(cl)
    assert cert is not None
    if not np.isnan(cert.exact):
        assert cert.exact == pytest.approx(stationary_second_moment(cl), rel=1e-6)
        assert cert.bound >= cert.exact * (1 - 1e-9)
    else:
        assert np.isnan(cert.conservatism)
