"""The forward and lifted forms through the public designs (``form=``), verified as every design.

Cross-checks: where both forms are exact (state-feedback stabilisation) their verdicts agree;
the forward form's answers do not depend on how the data are scaled; the sizes at which the
congruence form stops (output-feedback H2 at n = 20, N = 4; a 4 x 4 joint chain at n = 10)
are designed in the forward form.
"""

import math

import numpy as np
import pytest

import mjls

pytest.importorskip("cvxpy")


def _generator(rng, N: int) -> np.ndarray:
    Q = rng.uniform(0.2, 2.0, size=(N, N))
    np.fill_diagonal(Q, 0.0)
    return Q - np.diag(Q.sum(axis=1))


def _stable(A, Q) -> bool:
    N, n = A.shape[:2]
    return bool(mjls.ms_stability(mjls.MarkovJumpSystem(
        A, np.zeros((N, n, 0)), np.zeros((N, 0, n)), Q)).stable)


def _planted(seed: int, N: int = 2, n: int = 3, m: int = 1, p: int = 2) -> mjls.MarkovJumpSystem:
    """An unstable plant that one static output gain (shared by every mode) stabilises."""
    rng = np.random.default_rng(seed)
    Q = _generator(rng, N)
    while True:
        Abar = rng.normal(size=(N, n, n)) / math.sqrt(n) - 1.2 * np.eye(n)
        if _stable(Abar, Q):
            break
    B, C = rng.normal(size=(N, n, m)), rng.normal(size=(N, p, n))
    while True:
        A = Abar - B @ rng.normal(size=(m, p)) @ C
        if not _stable(A, Q):
            return mjls.MarkovJumpSystem(A, B, C, Q, noise=0.1 * np.eye(p),
                                         process_noise=np.eye(n)[:, :2],
                                         disturbance=np.eye(n)[:, :1])


SYS = _planted(1)
DETECTOR = mjls.Detector.symmetric(2, 0.1, refresh_rate=3.0)

DESIGNS = {
    "ssc": lambda sys, **kw: mjls.ssc_synthesis(sys, **kw),
    "h2": lambda sys, **kw: mjls.h2_synthesis(sys, feedback="output", **kw),
    "hinf": lambda sys, **kw: mjls.hinf_synthesis(sys, feedback="output", **kw),
    "detector_ssc": lambda sys, **kw: mjls.detector_ssc_synthesis(sys, DETECTOR, **kw),
    "detector_h2": lambda sys, **kw: mjls.detector_h2_synthesis(sys, DETECTOR, **kw),
    "detector_hinf": lambda sys, **kw: mjls.detector_hinf_synthesis(sys, DETECTOR, **kw),
}


def _check(res, method: str) -> None:
    assert isinstance(res, mjls.DesignResult) and res.verified is True
    assert res.method == method and res.solver.status == "optimal"
    cl = res.closed_loop
    assert mjls.ms_stability(cl).stable and res.abscissa < 0
    if res.criterion == "H2":
        assert mjls.h2_norm(cl) <= res.level * (1 + res.rtol)
    if res.criterion == "Hinf":
        assert res.norm <= res.level * (1 + res.rtol)


@pytest.mark.parametrize("form", ["congruence", "forward"])
@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_both_forms_return_verified_designs(name, form):
    res = DESIGNS[name](SYS, form=form)
    _check(res, f"lmi-{form}")
    if name.startswith("detector"):
        assert len(res.gains) == DETECTOR.noutputs
    else:
        assert mjls.ms_stability(SYS.feedback(res.gains)).stable


def test_auto_is_the_forward_form_when_it_succeeds():
    assert mjls.h2_synthesis(SYS, feedback="output", form="auto").method == "lmi-forward"


def test_auto_falls_back_to_the_congruence_form():
    # the dilated forward form is infeasible here (epsilon = 3 is too large for this loop),
    # the congruence form is not
    sys = mjls.MarkovJumpSystem([[[1.0]], [[-1.0]]], 1.0, 1.0, [[-1, 1], [1, -1]],
                                process_noise=1.0)
    detector = mjls.Detector.symmetric(2, 0.1)
    with pytest.raises(mjls.InfeasibleError):
        mjls.detector_h2_synthesis(sys, detector, form="forward")
    res = mjls.detector_h2_synthesis(sys, detector, form="auto")
    _check(res, "lmi-congruence")


# -- the default form: the size rule --------------------------------------------------------
def test_default_form_is_the_size_rule():
    from mjls.design.forward import DEFAULT_CONGRUENCE_LIMIT, resolve_form

    assert resolve_form(None, DEFAULT_CONGRUENCE_LIMIT // 4, 4) == "congruence"
    assert resolve_form(None, DEFAULT_CONGRUENCE_LIMIT + 1, 1) == "auto"
    assert resolve_form("forward", 100, 100) == "forward"
    with pytest.raises(ValueError, match="form"):
        resolve_form("moment", 2, 2)


@pytest.mark.parametrize("name", ["ssc", "detector_h2"])
def test_default_form_below_the_limit_is_the_congruence_design(name):
    # n K = 6 (SYS) and 12 (its 2 x 2 joint chain): the congruence form, to the last digit
    default, congruence = DESIGNS[name](SYS), DESIGNS[name](SYS, form="congruence")
    assert default.method == "lmi-congruence"
    np.testing.assert_array_equal(np.stack(default.gains), np.stack(congruence.gains))


@pytest.mark.parametrize("name", ["ssc", "detector_ssc"])
def test_default_form_above_the_limit_is_auto(name, monkeypatch):
    from mjls.design import forward

    monkeypatch.setattr(forward, "DEFAULT_CONGRUENCE_LIMIT", 4)
    res = DESIGNS[name](SYS)
    _check(res, "lmi-forward")
    np.testing.assert_allclose(np.stack(res.gains),
                               np.stack(DESIGNS[name](SYS, form="forward").gains))


def test_default_form_above_the_limit_falls_back_to_the_congruence_form(monkeypatch):
    from mjls.design import forward

    # the problem of test_auto_falls_back_to_the_congruence_form, n K = 4 > 2
    monkeypatch.setattr(forward, "DEFAULT_CONGRUENCE_LIMIT", 2)
    sys = mjls.MarkovJumpSystem([[[1.0]], [[-1.0]]], 1.0, 1.0, [[-1, 1], [1, -1]],
                                process_noise=1.0)
    _check(mjls.detector_h2_synthesis(sys, mjls.Detector.symmetric(2, 0.1)), "lmi-congruence")


def test_forms_are_checked():
    with pytest.raises(ValueError, match="form"):
        mjls.ssc_synthesis(SYS, form="moment")
    with pytest.raises(ValueError, match="generators"):
        mjls.ssc_synthesis(SYS, form="forward", generators=[2 * SYS.generator])
    with pytest.raises(ValueError, match="form applies to method='lmi'"):
        mjls.h2_synthesis(SYS, form="forward")
    # several generators: 'auto' designs in the congruence form
    res = mjls.ssc_synthesis(SYS, form="auto", generators=[2 * SYS.generator])
    assert res.method == "lmi-congruence" and len(res.vertex_abscissae) == 2


def test_forward_certificate_is_the_coupled_lyapunov_solution():
    res = mjls.ssc_synthesis(SYS, form="forward")
    P, cl = np.stack(res.P), res.closed_loop
    A = cl.stacked.A
    lhs = (np.swapaxes(A, 1, 2) @ P + P @ A + np.einsum("ij,jab->iab", cl.generator, P))
    np.testing.assert_allclose(lhs, -np.broadcast_to(np.eye(3), P.shape), atol=1e-8)
    assert all(np.linalg.eigvalsh(Pi)[0] > 0 for Pi in P)
    assert res.S == res.Y == res.F == ()


# -- where both forms are exact -----------------------------------------------------------------
def _state_plant(seed: int) -> mjls.MarkovJumpSystem:
    """C = I: static output feedback is state feedback, and both LMIs are exact."""
    rng = np.random.default_rng(seed)
    N, n = 2, 2
    A = rng.normal(size=(N, n, n)) + rng.uniform(-0.5, 1.5) * np.eye(n)
    B = rng.normal(size=(N, n, 1)) * (rng.uniform(size=(N, 1, 1)) < 0.6)
    return mjls.MarkovJumpSystem(A, B, np.eye(n), _generator(rng, N))


def _verdict(sys, form: str) -> bool | None:
    """True: stabilised; False: proven infeasible; None: the solve was inconclusive."""
    try:
        res = mjls.ssc_synthesis(sys, form=form)
    except mjls.InfeasibleError:
        return False
    except mjls.SolverError:
        return None
    assert res.method == f"lmi-{form}"
    return True


def test_state_feedback_stabilisation_verdicts_agree():
    cases = [_state_plant(seed) for seed in range(8)]
    # not stabilisable: an unstable mode without input, and the chain stays in it
    cases.append(mjls.MarkovJumpSystem([[[2.0]], [[-1.0]]], [[[0.0]], [[1.0]]], 1.0,
                                       [[-0.1, 0.1], [1.0, -1.0]]))
    verdicts = [(_verdict(s, "congruence"), _verdict(s, "forward")) for s in cases]
    both = [(a, b) for a, b in verdicts if a is not None and b is not None]
    assert all(a == b for a, b in both), verdicts
    assert len(both) >= 7 and {a for a, _ in both} == {True, False}
    # the forward form decides every case (the congruence form ends one inaccurate)
    assert all(b is not None for _, b in verdicts)


# -- scaling ------------------------------------------------------------------------------------
def _scaled(sys: mjls.MarkovJumpSystem, kind: str, s: float) -> tuple:
    """The plant with inputs, outputs or time scaled by s, and the equivalent weights."""
    A, B, C = sys.stacked.A, sys.stacked.B, sys.stacked.C
    G, E, Q = sys.stacked.process_noise, sys.stacked.disturbance, sys.generator
    weight = None
    if kind == "input":      # B' = s B, u = s u': the same loop with the control weight s I
        B, weight = B * s, s * np.eye(B.shape[2])
    elif kind == "output":
        C = C * s
    else:                    # time t = s t': rates, drift and noise intensity scale
        A, B, Q, G, E = A * s, B * s, Q * s, G * math.sqrt(s), E * s
    return mjls.MarkovJumpSystem(A, B, C, Q, process_noise=G, disturbance=E), weight


@pytest.mark.parametrize("s", [1e-3, 1e3])
@pytest.mark.parametrize("kind", ["input", "output", "time"])
def test_output_feedback_designs_hold_under_scaling(kind, s):
    sys, weight = _scaled(SYS, kind, s)
    ssc = mjls.ssc_synthesis(sys, form="forward")
    _check(ssc, "lmi-forward")
    h2 = mjls.h2_synthesis(sys, feedback="output", form="forward", control_weight=weight)
    _check(h2, "lmi-forward")
    base = mjls.h2_synthesis(SYS, feedback="output", form="forward")
    # the H2 problem is the same one in other units: the level is invariant
    assert h2.level == pytest.approx(base.level, rel=1e-3)


@pytest.mark.parametrize("s", [1e-3, 1e3])
@pytest.mark.parametrize("kind", ["input", "output", "time"])
def test_output_feedback_hinf_holds_under_scaling(kind, s):
    sys, weight = _scaled(SYS, kind, s)
    res = mjls.hinf_synthesis(sys, feedback="output", form="forward", control_weight=weight)
    _check(res, "lmi-forward")
    base = mjls.hinf_synthesis(SYS, feedback="output", form="forward")
    # the achieved norm; the SDP optimum is an infimum approached by high gain, and how
    # close the solver gets to it is not scale-invariant (11 % at the time scale 1e-3)
    assert res.norm == pytest.approx(base.norm, rel=1e-2)


# -- the sizes of the issue ---------------------------------------------------------------------
@pytest.mark.slow
def test_output_feedback_h2_at_n20_N4():
    big = _planted(0, N=4, n=20, m=2, p=3)
    res = mjls.h2_synthesis(big, feedback="output", form="forward")
    _check(res, "lmi-forward")
    assert res.solver.sizes["largest_cone"] <= 2 * 20


@pytest.mark.slow
def test_detector_design_on_a_4x4_joint_chain_at_n10():
    rng = np.random.default_rng(0)
    n, N = 10, 4
    Q = _generator(rng, N)
    A = -np.eye(n) + 0.3 * rng.normal(size=(N, n, n)) / math.sqrt(n)
    A[:, 0, 0] += 2.0                    # one unstable direction, actuated
    B = np.zeros((N, n, 1))
    B[:, 0, 0] = 1.0
    B += 0.1 * rng.normal(size=(N, n, 1))
    C = np.eye(n)[:3] + 0.1 * rng.normal(size=(N, 3, n))
    sys = mjls.MarkovJumpSystem(A, B, C, Q)
    assert not mjls.ms_stability(sys).stable
    detector = mjls.Detector.symmetric(N, 0.15, refresh_rate=3.0)
    res = mjls.detector_ssc_synthesis(sys, detector, form="forward")
    _check(res, "lmi-forward")
    assert len(res.chain.modes) == 16 and len(res.gains) == 4
