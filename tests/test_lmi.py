"""LMI analysis and synthesis: Propositions 1, 2 and 3, and their verification.

Every claim is checked against an independent computation written in plain numpy and
scipy (tests/lmi_checks.py: the coupled Lyapunov expression, the structural constraint, a
dense Kronecker solve for the stationary second moment) and against the exact mean-square
test of :mod:`mjls.moments`.
"""

import subprocess
import sys as _sys

import numpy as np
import pytest
from _solver_faults import break_solver
from _systems import rate_matrix
from conftest import requires
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from lmi_checks import assert_certifies, max_eig, qcal, stationary_second_moment
from lmi_checks import assert_verified_synthesis as _assert_verified_synthesis

import mjls

pytestmark = requires("cvxpy")

K_REF = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]
Q_LOW = np.array([[-4.0, 4.0], [0.5, -0.5]])
Q_HIGH = np.array([[-4.0, 4.0], [3.0, -3.0]])
SEEDS = st.integers(0, 2**32 - 1)


def acc(Q=Q_LOW):
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], Q,
        noise=[np.diag([1, 1]), np.diag([0.05, 0.5])], disturbance=[[0], [-1]])


# -- independent re-computations (tests/lmi_checks.py) ---------------------------------------
def exact_mean_square(cl):
    return stationary_second_moment(cl)


def assert_verified_synthesis(sys, res):
    _assert_verified_synthesis(sys, res, mjls.ms_stability)


# -- random systems ---------------------------------------------------------------------------
def shifted_loop(seed, N, n, abscissa):
    """A random closed loop whose exact mean-square abscissa is exactly ``abscissa``.

    Shifting every A_i by -s I shifts the second-moment operator by -2 s.
    """
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n))
    Q = rate_matrix(rng, N)
    G = [rng.standard_normal((n, 2)) for _ in range(N)]
    base = mjls.MarkovJumpSystem(list(A), np.zeros((n, 1)), np.eye(n), Q, process_noise=G)
    s = (mjls.ms_stability(base).abscissa - abscissa) / 2
    return mjls.MarkovJumpSystem(list(A - s * np.eye(n)), np.zeros((n, 1)), np.eye(n), Q,
                                 process_noise=G)


def stabilisable_system(seed, N, n, m, C=None):
    """A random open loop made mean-square stabilisable by construction, and its gains.

    Draw B_i, K_i and a mean-square stable A_cl,i; set A_i = A_cl,i - B_i K_i C_i.
    """
    rng = np.random.default_rng(seed)
    C = [np.eye(n)] * N if C is None else C
    loop = shifted_loop(seed, N, n, -rng.uniform(0.1, 2.0))
    B = rng.standard_normal((N, n, m))
    K = [2 * rng.standard_normal((m, Ci.shape[0])) for Ci in C]
    A = [loop.A[i] - B[i] @ K[i] @ C[i] for i in range(N)]
    p = C[0].shape[0]
    sys = mjls.MarkovJumpSystem(A, list(B), C, loop.generator, noise=0.3 * np.eye(p))
    return sys, K


def rank_deficient_outputs(seed, N, n, p):
    """Per-mode C_i of shape (p, n) with rank below p (zero rows or a low-rank product)."""
    rng = np.random.default_rng(seed + 1)
    C = []
    for _ in range(N):
        r = int(rng.integers(0, min(p, n)))
        C.append(rng.standard_normal((p, r)) @ rng.standard_normal((r, n)) if r else
                 np.zeros((p, n)))
    return C


# -- Proposition 1 ----------------------------------------------------------------------------
class TestUBSAnalysis:
    def test_acc_reference_loop_is_certified(self):
        cl = acc().feedback(K_REF)
        cert = mjls.ubs_analysis(cl)
        assert cert.status == "optimal" and cert.solver == "CLARABEL"
        assert_certifies(cl, cert.P)
        assert cert.exact == pytest.approx(exact_mean_square(cl), rel=1e-12)
        assert cert.exact == pytest.approx(0.5455, abs=5e-4)
        assert cert.abscissa == pytest.approx(mjls.ms_stability(cl).abscissa, rel=1e-12)
        assert cert.bound >= cert.exact
        assert cert.conservatism == pytest.approx(cert.bound / cert.exact)

    def test_figures_follow_from_P(self):
        cl = acc().feedback(K_REF)
        cert = mjls.ubs_analysis(cl, objective="gamma3")
        Qc = qcal(cl.A, cert.P, cl.generator)
        W = cl.process_noise
        gamma1 = -max(max_eig(Qi) for Qi in Qc)
        gamma2 = min(np.linalg.eigvalsh(P)[0] for P in cert.P)
        gamma3 = max(np.linalg.eigvalsh(P)[-1] for P in cert.P)
        c1 = max(np.trace(Wi.T @ Pi @ Wi) for Wi, Pi in zip(W, cert.P, strict=True))
        assert cert.gamma1 == pytest.approx(gamma1, rel=1e-9)
        assert cert.gamma2 == pytest.approx(gamma2, rel=1e-9)
        assert cert.gamma3 == pytest.approx(gamma3, rel=1e-9)
        assert cert.c1 == pytest.approx(c1, rel=1e-9)
        assert cert.bound == pytest.approx(gamma3 * c1 / (gamma1 * gamma2), rel=1e-9)
        assert cert.rate == pytest.approx(gamma1 / gamma3, rel=1e-9)
        # the stated normalisation: P_i >= I and Qcal_i <= -margin I (margin 1)
        assert gamma2 >= 1 - 1e-6 and gamma1 >= 1 - 1e-6
        assert cert.decay_rate >= cert.rate * (1 - 1e-9)

    def test_bound_objective_is_never_worse_than_gamma3(self):
        cl = acc().feedback(K_REF)
        best = mjls.ubs_analysis(cl, objective="bound")
        cheap = mjls.ubs_analysis(cl, objective="gamma3")
        assert best.objective == "bound" and cheap.objective == "gamma3"
        assert best.exact <= best.bound <= cheap.bound

    def test_transient_bound_dominates_exact_moments(self):
        cl = acc().feedback(K_REF)
        cert = mjls.ubs_analysis(cl)
        x0 = np.array([-5.0, -4.0])
        t = np.linspace(0, 10, 41)
        for mode in (0, 1):
            exact = mjls.moment_response(cl, t, x0, initial_mode=mode).mean_square
            bound = cert.transient_bound(x0, t, initial_mode=mode)
            assert np.all(bound >= exact)
            assert bound[0] == pytest.approx(x0 @ cert.P[mode] @ x0 / cert.gamma2)
        overall = cert.transient_bound(x0)
        assert overall >= cert.transient_bound(x0, t).max() * (1 - 1e-12)
        assert overall <= max(cert.gamma3 / cert.gamma2 * x0 @ x0, cert.bound)

    @pytest.mark.slow
    @settings(max_examples=20)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 4),
           abscissa=st.floats(-3.0, -0.05))
    def test_stable_loops_get_a_certificate_whose_bound_is_above_exact(
            self, seed, N, n, abscissa):
        cl = shifted_loop(seed, N, n, abscissa)
        cert = mjls.ubs_analysis(cl)
        assert_certifies(cl, cert.P)
        gamma1 = -max(max_eig(Qi) for Qi in qcal(cl.A, cert.P, cl.generator))
        assert cert.gamma1 == pytest.approx(gamma1, rel=1e-9)
        # a single scalar mode makes eq. 16 exact: allow for the last digit only
        assert cert.bound >= exact_mean_square(cl) * (1 - 1e-9)

    @pytest.mark.slow
    @settings(max_examples=20)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 4),
           abscissa=st.floats(0.02, 3.0))
    def test_unstable_loops_raise(self, seed, N, n, abscissa):
        cl = shifted_loop(seed, N, n, abscissa)
        with pytest.raises(mjls.InfeasibleError) as info:
            mjls.ubs_analysis(cl)
        assert info.value.status != "optimal"
        assert info.value.margin == pytest.approx(-mjls.ms_stability(cl).abscissa)

    def test_repr_and_html(self):
        cert = mjls.ubs_analysis(acc().feedback(K_REF))
        text = repr(cert)
        assert "Proposition 1" in text and "continuous time" in text
        for name in ("bound", "exact", "conservatism", "c1", "rate", "decay_rate",
                     "abscissa"):
            assert f"\n  {name} " in text  # the attribute names, as a user reads them back
            assert f"{getattr(cert, name):.4g}" in text
        assert len(text) < 1200 and "e-16" not in text
        html = cert._repr_html_()
        assert "<table>" in html and f"{cert.bound:.4g}" in html


# -- Propositions 2 and 3 -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def reference():
    """The paper's ACC design, gamma_bar = (0.8, 0.1, 1), low misdetection."""
    return mjls.pgc_synthesis(acc(), 0.8, 0.1, 1.0)


class TestPGCReference:
    @pytest.fixture
    def result(self, reference):
        return reference

    def test_reference_gains(self, result):
        np.testing.assert_array_equal(np.round(result.gains[0], 2) + 0.0, K_REF[0])
        np.testing.assert_array_equal(np.round(result.gains[1], 2), K_REF[1])

    def test_reference_bounds(self, result):
        sys = acc()
        gamma4 = max(np.linalg.norm(B @ F @ D) for B, F, D in
                     zip(sys.B, result.F, sys.noise, strict=True))
        assert result.gamma4 == pytest.approx(gamma4, rel=1e-12)
        assert result.bound == pytest.approx(10 * 1.0**3 * gamma4 / 0.8, rel=1e-12)
        P = [np.linalg.inv(S) for S in result.S]
        W = [B @ K @ D for B, K, D in zip(sys.B, result.gains, sys.noise, strict=True)]
        c1 = max(np.trace(Wi.T @ Pi @ Wi) for Wi, Pi in zip(W, P, strict=True))
        proven = c1 / (0.8 * min(np.linalg.eigvalsh(Pi)[0] for Pi in P))
        assert result.proven_bound == pytest.approx(proven, rel=1e-6)
        assert result.bound == pytest.approx(50, abs=1)
        assert result.proven_bound == pytest.approx(34, abs=0.5)
        assert result.exact == pytest.approx(0.55, abs=0.01)
        assert result.exact == pytest.approx(exact_mean_square(sys.feedback(result.gains)))
        assert result.conservatism == pytest.approx(result.proven_bound / result.exact)

    def test_design_constraints_hold(self, result):
        assert_verified_synthesis(acc(), result)
        for S in result.S:
            eig = np.linalg.eigvalsh(S)
            assert eig[0] >= 1.0 * (1 - 1e-6) and eig[-1] <= 10.0 * (1 + 1e-6)
        cl = result.closed_loop
        for Q, P in [(cl.generator, result.P)]:
            for Qi, Pi in zip(qcal(cl.A, P, Q), P, strict=True):
                # Qcal_i <= -gamma1_bar P_i: the decay rate of the design
                assert max_eig(Qi + 0.8 * (1 - 1e-6) * Pi) <= 0
        assert result.decay_rate == pytest.approx(0.8, rel=1e-6)
        assert result.abscissa == pytest.approx(-1.69, abs=0.01)

    def test_structural_constraint_makes_S0_diagonal(self, result):
        # C_0 = diag(0, 1) blinds the distance channel: C_0 S_0 = Y_0 C_0 forces s_01 = 0
        assert abs(result.S[0][0, 1]) <= 1e-8 * np.linalg.norm(result.S[0])

    def test_certificate_is_proposition_1_on_the_recovered_gains(self, result):
        cert = result.certificate
        assert cert.objective == "synthesis"
        assert_certifies(result.closed_loop, cert.P)
        np.testing.assert_allclose(np.stack(cert.P), np.stack(result.P))
        assert cert.bound >= cert.exact == result.exact

    def test_repr_and_html(self, result):
        text = repr(result)
        for piece in ("Proposition 3", "gains[0]", f"{result.gains[0][0, 1]:.4g}", "eq. 41",
                      "proven_bound", "exact", f"{result.gamma4:.4g}"):
            assert piece in text
        # the design values are named as pgc_synthesis names its parameters
        assert "\n  gamma1 " in text and "gamma2, gamma3" in text and "_bar" not in text
        assert len(text) < 1500
        assert "<table>" in result._repr_html_()


class TestPGC:
    @pytest.mark.slow
    @settings(max_examples=15)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 3), m=st.integers(1, 2),
           gamma1=st.floats(0.01, 1.0))
    def test_proven_bound_is_never_below_exact(self, seed, N, n, m, gamma1):
        sys, _ = stabilisable_system(seed, N, n, m)
        try:
            res = mjls.pgc_synthesis(sys, gamma1, 0.01, 1.0)
        except (mjls.InfeasibleError, mjls.SolverError):
            # the LMI is only sufficient: an infeasible draw is a counted rejection
            assume(False)
        assert_verified_synthesis(sys, res)
        assert res.decay_rate <= gamma1
        assert res.proven_bound >= res.exact * (1 - 1e-9)

    def test_infeasible_design_raises_with_status(self):
        with pytest.raises(mjls.InfeasibleError) as info:
            mjls.pgc_synthesis(acc(), 3.2, 0.1, 1.0)
        assert info.value.status == "infeasible"

    def test_noise_free_system_has_zero_gamma4(self):
        sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]])
        res = mjls.pgc_synthesis(sys, 0.5, 0.5, 1.0)
        assert res.gamma4 == 0 and res.exact == 0 and res.proven_bound == 0
        assert res.abscissa < 0


class TestSSC:
    def test_high_misdetection_acc(self):
        sys = acc(Q_HIGH)
        res = mjls.ssc_synthesis(sys)
        assert res.criterion == "stabilising" and res.gamma4 is None
        assert_verified_synthesis(sys, res)
        assert res.abscissa == pytest.approx(
            mjls.ms_stability(sys.feedback(res.gains)).abscissa)
        assert all(np.linalg.eigvalsh(S)[0] >= 1 - 1e-6 for S in res.S)

    def test_scs_gives_verified_gains_or_an_error(self):
        # theory.md: un-normalised and unverified, SCS returned destabilising gains here
        sys = acc(Q_HIGH)
        try:
            res = mjls.ssc_synthesis(sys, solver="SCS")
        except (mjls.InfeasibleError, mjls.SolverError) as err:
            assert err.status is not None
            return
        assert res.solver.name == "SCS"
        assert_verified_synthesis(sys, res)

    @pytest.mark.slow
    @settings(max_examples=20)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(1, 4), m=st.integers(1, 2))
    def test_state_feedback_stabilisable_systems_are_stabilised(self, seed, N, n, m):
        sys, K = stabilisable_system(seed, N, n, m)
        assert mjls.ms_stability(sys.feedback(K)).stable
        res = mjls.ssc_synthesis(sys)
        assert mjls.ms_stability(sys.feedback(res.gains)).stable
        assert_verified_synthesis(sys, res)

    @pytest.mark.slow
    @settings(max_examples=20)
    @given(seed=SEEDS, N=st.integers(1, 3), n=st.integers(2, 4), p=st.integers(2, 3),
           open_loop=st.floats(-1.0, 2.0))
    def test_rank_deficient_outputs_never_give_unverified_gains(self, seed, N, n, p,
                                                                open_loop):
        # open-loop abscissa up to +2 with blind channels: some are not stabilisable
        loop = shifted_loop(seed, N, n, open_loop)
        B = np.random.default_rng(seed + 2).standard_normal((N, n, 1))
        sys = mjls.MarkovJumpSystem(loop.A, list(B), rank_deficient_outputs(seed, N, n, p),
                                    loop.generator, noise=0.3 * np.eye(p))
        try:
            res = mjls.ssc_synthesis(sys)
        except (mjls.InfeasibleError, mjls.SolverError) as err:
            assert err.status is not None
            return
        assert_verified_synthesis(sys, res)

    def test_failed_verification_raises_even_when_the_solver_says_optimal(self):
        # a margin far below the verification tolerance cannot pass the strictness check
        with pytest.raises(mjls.SolverError) as info:
            mjls.ssc_synthesis(acc(), margin=1e-12)
        assert info.value.status == "optimal"
        assert info.value.margin < 0
        assert "verification" in str(info.value)


VERTICES = [np.array([[-2.0, 2.0], [0.5, -0.5]]), np.array([[-2.0, 2.0], [3.0, -3.0]]),
            Q_HIGH, Q_LOW]
GAMMA1 = [0.1, 0.4, 0.8, 1.2, 3.2]


@pytest.fixture(scope="module")
def robust():
    """PGC over the box of generators with q_01 in [2, 4] and q_10 in [0.5, 3]."""
    return mjls.pgc_synthesis(acc(), 0.1, 0.1, 1.0, generators=VERTICES)


@pytest.fixture(scope="module")
def sweep():
    return mjls.pgc_sweep(acc(), gamma1=GAMMA1, gamma2=0.1, gamma3=1.0)


class TestRobust:
    @pytest.fixture
    def result(self, robust):
        return robust

    def test_vertices(self, result):
        # sys.generator (= Q_LOW) comes first and is not repeated
        assert len(result.generators) == 4 and len(result.vertex_abscissae) == 4
        np.testing.assert_array_equal(result.generators[0], Q_LOW)
        for Q, a in zip(result.generators, result.vertex_abscissae, strict=True):
            assert a == pytest.approx(mjls.ms_stability(
                acc(Q).feedback(result.gains)).abscissa)
            assert a < 0
        assert_verified_synthesis(acc(), result)

    def test_interior_generators_are_certified(self, result):
        rng = np.random.default_rng(8)
        cl = result.closed_loop
        P = result.P
        for w in rng.dirichlet(np.ones(4), size=100):
            Q = np.einsum("v,vij->ij", w, np.stack(result.generators))
            inner = cl.with_generator(Q)
            assert mjls.ms_stability(inner).stable
            for Qi, Pi in zip(qcal(cl.A, P, Q), P, strict=True):
                assert max_eig(Qi + result.decay_rate * (1 - 1e-9) * Pi) <= 0
            assert exact_mean_square(inner) <= result.proven_bound

    def test_nominal_design_does_not_certify_the_polytope(self):
        nominal = mjls.pgc_synthesis(acc(), 0.1, 0.1, 1.0)
        cl = nominal.closed_loop
        worst = max(max_eig(Qi) for Q in VERTICES for Qi in qcal(cl.A, nominal.P, Q))
        assert worst > 0

    def test_robust_ssc(self):
        res = mjls.ssc_synthesis(acc(), generators=[Q_HIGH])
        assert len(res.vertex_abscissae) == 2 and max(res.vertex_abscissae) < 0
        assert_verified_synthesis(acc(), res)


# -- design sweep -------------------------------------------------------------------------------
class TestSweep:
    def test_parametrised_equals_rebuilt(self, sweep):
        assert sweep.is_dpp
        assert [r["gamma1"] for r in sweep.table] == GAMMA1
        for row, res in zip(sweep.table, sweep.results, strict=True):
            try:
                alone = mjls.pgc_synthesis(acc(), row["gamma1"], 0.1, 1.0)
            except (mjls.InfeasibleError, mjls.SolverError) as err:
                assert res is None and not row["feasible"] and row["status"] == err.status
                continue
            assert row["feasible"]
            np.testing.assert_allclose(np.stack(res.gains), np.stack(alone.gains), atol=1e-6)
            assert row["bound"] == pytest.approx(alone.bound, rel=1e-6)
            assert row["proven_bound"] == pytest.approx(alone.proven_bound, rel=1e-6)

    def test_table_contents(self, sweep):
        feasible = [r for r in sweep.table if r["feasible"]]
        assert 0 < len(feasible) < len(sweep.table)  # 3.2 is infeasible
        for row, res in zip(sweep.table, sweep.results, strict=True):
            if row["feasible"]:
                assert row["proven_bound"] >= row["exact"] > 0
                assert row["exact"] == pytest.approx(exact_mean_square(res.closed_loop))
                assert row["message"] == ""
            else:
                assert np.isnan(row["bound"]) and row["message"]

    def test_grid_is_cartesian_and_skips_gamma3_below_gamma2(self):
        sweep = mjls.pgc_sweep(acc(), gamma1=0.8, gamma2=[0.1, 2.0], gamma3=[1.0, 1.5])
        assert [(r["gamma2"], r["gamma3"]) for r in sweep.table] == [
            (0.1, 1.0), (0.1, 1.5), (2.0, 1.0), (2.0, 1.5)]
        assert [r["status"] for r in sweep.table[2:]] == ["not_run", "not_run"]

    def test_markdown_and_plot(self, sweep):
        lines = sweep.to_markdown().splitlines()
        assert len(lines) == 2 + len(GAMMA1)
        assert lines[0].startswith("| gamma1 |")
        ax = sweep.plot()
        assert ax.get_yscale() == "log" and len(ax.get_lines()) == 3
        _x, y = ax.get_lines()[2].get_data()
        np.testing.assert_allclose(y, [r["exact"] for r in sweep.table if r["feasible"]])
        assert "<table>" in sweep._repr_html_()
        text = repr(sweep).splitlines()
        assert len(text) == 2 + len(GAMMA1)
        assert text[1].split() == ["gamma1", "gamma2", "gamma3", "feasible", "gamma4",
                                   "proven_bound", "exact"]
        assert text[2].split()[0] == f"{GAMMA1[0]:.4g}"


# -- solvers, inputs, optional dependency ------------------------------------------------------
class TestSolverChoice:
    def test_names_are_validated(self):
        cl = acc().feedback(K_REF)
        with pytest.raises(ValueError, match="'FOO' is not a cvxpy solver name"):
            mjls.ubs_analysis(cl, solver="FOO")
        with pytest.raises(ValueError, match="'HIGHS' cannot solve semidefinite"):
            mjls.pgc_synthesis(acc(), 0.8, 0.1, 1.0, solver="HIGHS")
        with pytest.raises(ValueError, match="must be None or the name"):
            mjls.ssc_synthesis(acc(), solver=3)

    def test_uninstalled_solver(self):
        import cvxpy

        if "MOSEK" in cvxpy.installed_solvers():
            pytest.skip("MOSEK is installed")
        with pytest.raises(ValueError, match="'MOSEK' is not installed"):
            mjls.ubs_analysis(acc().feedback(K_REF), solver="MOSEK")

    def test_case_insensitive_and_scs(self):
        cl = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.5)
        cert = mjls.ubs_analysis(cl, solver="scs")
        assert cert.solver == "SCS"
        # one mode in effect: the bound is exact, 0.5^2 / 2
        assert cert.bound == pytest.approx(0.125, rel=1e-3)

    def test_fallback_to_scs_without_clarabel(self, monkeypatch):
        import mjls._sdp

        monkeypatch.setattr(mjls._sdp, "sdp_solvers", lambda cp: ["SCS"])
        cl = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.5)
        assert mjls.ubs_analysis(cl).solver == "SCS"
        monkeypatch.setattr(mjls._sdp, "sdp_solvers", lambda cp: [])
        with pytest.raises(ImportError, match="no semidefinite solver"):
            mjls.ubs_analysis(cl)


class TestStatusPolicy:
    def test_inaccurate_is_a_failure_and_is_not_retried(self, monkeypatch):
        import mjls.design.pipeline

        calls = []

        def inaccurate(problem, solver, options, what, cp):
            calls.append(solver)
            return "optimal_inaccurate", 0.0

        monkeypatch.setattr(mjls.design.pipeline, "run", inaccurate)
        with pytest.raises(mjls.SolverError) as info:
            mjls.ssc_synthesis(acc())
        assert info.value.status == "optimal_inaccurate"
        assert calls == ["CLARABEL"]   # one solve: no silent retry with SCS
        assert "solver='SCS'" in str(info.value)

    def test_proven_infeasibility_gives_no_solver_advice(self):
        with pytest.raises(mjls.InfeasibleError) as info:
            mjls.pgc_synthesis(acc(), 3.2, 0.1, 1.0)
        assert info.value.status == "infeasible" and "solver=" not in str(info.value)

    @pytest.mark.parametrize("fault", ["crash", "optimal_inaccurate", "infeasible_inaccurate",
                                       "infeasible"])
    def test_analysis_failure_on_a_stable_loop_is_a_solver_error(self, monkeypatch, fault):
        """Proposition 1's LMI is feasible exactly when the loop is mean-square stable: on
        a stable loop every failure, a claim of infeasibility included, is numerical."""
        cl = acc().feedback(K_REF)
        assert mjls.ms_stability(cl).certified
        break_solver(monkeypatch, fault)
        with pytest.raises(mjls.SolverError) as info:
            mjls.ubs_analysis(cl)
        err = info.value
        assert not isinstance(err, mjls.InfeasibleError)
        assert (err.solver, err.status) == ("CLARABEL",
                                            "solver_error" if fault == "crash" else fault)
        assert "solver='SCS'" in str(err)

    @pytest.mark.parametrize("fault", ["crash", "optimal_inaccurate", "infeasible"])
    def test_analysis_of_an_unstable_loop_is_infeasible_whatever_the_solver(self, monkeypatch,
                                                                            fault):
        """The exact test proves that no certificate exists; the solver cannot undo it."""
        cl = acc().feedback([[[0, 3.0]], [[-2.61, -1.76]]])
        verdict = mjls.ms_stability(cl)
        assert not verdict.stable and verdict.certified
        break_solver(monkeypatch, fault)
        with pytest.raises(mjls.InfeasibleError, match="no Proposition 1 certificate") as info:
            mjls.ubs_analysis(cl)
        assert info.value.margin == pytest.approx(-verdict.abscissa)
        assert "solver=" not in str(info.value)

    def test_analysis_of_an_unstable_loop_solved_for_real(self):
        cl = acc().feedback([[[0, 3.0]], [[-2.61, -1.76]]])
        with pytest.raises(mjls.InfeasibleError) as info:
            mjls.ubs_analysis(cl)
        assert info.value.status in ("infeasible", "infeasible_inaccurate")

    def test_uncertified_verdict_leaves_the_solver_proof(self, monkeypatch):
        """Without a certified exact verdict, 'infeasible' proves only that the test
        cannot certify; any other failure is numerical."""
        import dataclasses

        import mjls.lmi.analysis as analysis

        cl = acc().feedback(K_REF)
        real = analysis.ms_stability
        monkeypatch.setattr(analysis, "ms_stability",
                            lambda loop: dataclasses.replace(real(loop), certified=False))
        break_solver(monkeypatch, "infeasible")
        with pytest.raises(mjls.InfeasibleError, match="cannot certify") as info:
            mjls.ubs_analysis(cl)
        assert info.value.status == "infeasible"
        break_solver(monkeypatch, "optimal_inaccurate")
        with pytest.raises(mjls.SolverError):
            mjls.ubs_analysis(cl)

    def test_failed_verification_of_an_optimal_certificate_is_a_solver_error(self):
        # a margin far below the verification tolerance cannot pass the strictness check
        with pytest.raises(mjls.SolverError, match="verification") as info:
            mjls.ubs_analysis(acc().feedback(K_REF), margin=1e-13, objective="gamma3")
        assert info.value.status == "optimal" and info.value.margin < 0


class TestBadInput:
    def test_messages(self):
        sys = acc()
        cases = [
            (lambda: mjls.ubs_analysis("loop"), "cl must be a MarkovJumpSystem, got str"),
            (lambda: mjls.ubs_analysis(sys.feedback(K_REF), objective="best"),
             "objective must be one of"),
            (lambda: mjls.ubs_analysis(sys.feedback(K_REF), margin=0), "margin must be"),
            (lambda: mjls.pgc_synthesis(sys, 0.8, 1.0, 0.1), "gamma3 must be >= gamma2"),
            (lambda: mjls.pgc_synthesis(sys, -0.8, 0.1, 1.0), "gamma1 must be finite and > 0"),
            (lambda: mjls.pgc_synthesis(sys, 0.8, 0.1, np.nan), "gamma3 must be finite"),
            (lambda: mjls.ssc_synthesis(sys, margin=-1), "margin must be finite and > 0"),
            (lambda: mjls.ssc_synthesis(sys, generators=Q_HIGH),
             "generators must be a sequence of"),
            (lambda: mjls.ssc_synthesis(sys, generators=[]), "at least one generator"),
            (lambda: mjls.ssc_synthesis(sys, generators=[1 - 3 * np.eye(3)]),
             r"generators\[0\] must have shape \(2, 2\)"),
            (lambda: mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0, generators=[[[-1, 1], [-1, 1]]]),
             r"generators\[0\] must have non-negative off-diagonal"),
            (lambda: mjls.pgc_sweep(sys, gamma1=[], gamma2=0.1, gamma3=1.0),
             "gamma1 must be a positive number or a non-empty"),
            (lambda: mjls.pgc_sweep(sys, gamma1=[0.8, -1], gamma2=0.1, gamma3=1.0),
             r"gamma1\[1\] must be finite and > 0"),
        ]
        for call, message in cases:
            with pytest.raises(ValueError, match=message):
                call()

    def test_discrete_time_arguments(self):
        sys = mjls.MarkovJumpSystem(0.5, 1.0, 1.0, [[0.9, 0.1], [0.2, 0.8]], dt=0.1)
        with pytest.raises(ValueError, match=r"gamma1 must lie in \(0, 1\)"):
            mjls.pgc_synthesis(sys, 1.0, 0.1, 1.0)
        with pytest.raises(ValueError, match=r"every gamma1 must lie in \(0, 1\)"):
            mjls.pgc_sweep(sys, [0.1, 2.0], 0.1, 1.0)
        # a rate matrix is not a transition matrix
        with pytest.raises(ValueError, match=r"generators\[0\] is a transition"):
            mjls.ssc_synthesis(sys, generators=[[[-1.0, 1.0], [1.0, -1.0]]])

    def test_transient_bound_arguments(self):
        cert = mjls.ubs_analysis(acc().feedback(K_REF))
        with pytest.raises(ValueError, match="x0 must have shape"):
            cert.transient_bound([1.0, 2.0, 3.0])
        with pytest.raises(ValueError, match="t must hold finite times >= 0"):
            cert.transient_bound([1.0, 2.0], t=[-1.0])
        with pytest.raises(ValueError, match="initial_mode must be an integer"):
            cert.transient_bound([1.0, 2.0], initial_mode=2)


class TestWithoutCvxpy:
    def test_import_error_names_the_extra(self, monkeypatch):
        monkeypatch.setitem(_sys.modules, "cvxpy", None)
        sys = acc()
        calls = [lambda: mjls.ubs_analysis(sys.feedback(K_REF)),
                 lambda: mjls.ssc_synthesis(sys),
                 lambda: mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0),
                 lambda: mjls.pgc_sweep(sys, 0.8, 0.1, 1.0)]
        for call in calls:
            with pytest.raises(ImportError, match=r'pip install "mjls\[lmi\]"'):
                call()

    def test_import_mjls_does_not_import_cvxpy(self):
        code = "import sys, mjls; print('cvxpy' in sys.modules)"
        out = subprocess.run([_sys.executable, "-c", code], capture_output=True, text=True,
                             check=True)
        assert out.stdout.strip() == "False"
