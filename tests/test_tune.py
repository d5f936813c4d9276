"""mjls.tune and GainStructure: the exact cost and its gradient, the optimum, the structures.

Claims: the cost is the exact stationary H2 cost (h2_norm of the loop, plus the held noise
of the input in discrete time; one mode: control.lyap), its gradient matches central
differences, tuning never ends worse than its start and always passes the exact test, and
on the ACC model it reaches the LQ optimum, beats h2_synthesis on the true output-feedback
cost, and with a perfect detector equals the mode-dependent design.
"""

import control
import numpy as np
import pytest

import mjls
from mjls.acc import acc_system
from mjls.tuning.problem import TuneProblem


def _random_problem(rng, discrete, N=3, n=3, m=2, p=2):
    """A random output-feedback problem that the zero gain stabilises (a start exists)."""
    A = rng.normal(size=(N, n, n))
    if discrete:
        A *= 0.6 / max(np.abs(np.linalg.eigvals(a)).max() for a in A)
        Q = rng.uniform(0.1, 1.0, size=(N, N))
        Q /= Q.sum(axis=1, keepdims=True)
    else:
        A -= (np.abs(np.linalg.eigvals(A)).max() + 0.5) * np.eye(n)
        Q = rng.uniform(0.1, 1.0, size=(N, N))
        np.fill_diagonal(Q, 0)
        Q -= np.diag(Q.sum(axis=1))
    return mjls.MarkovJumpSystem(
        A, rng.normal(size=(N, n, m)), rng.normal(size=(N, p, n)), Q,
        noise=0.3 * rng.normal(size=(N, p, 2)), process_noise=rng.normal(size=(N, n, 2)),
        dt=0.1 if discrete else 0)


def _cost(sys, feedback="output", **kw):
    problem = TuneProblem(sys, feedback, None, kw.get("output"), kw.get("control_weight"),
                          kw.get("input"), None, "white", None)
    return problem.costs[0]


# -- the cost ------------------------------------------------------------------------------
@pytest.mark.parametrize("discrete", [False, True])
def test_cost_is_the_h2_norm_of_the_loop_with_noise_through_the_gain(discrete):
    rng = np.random.default_rng(1)
    sys = _random_problem(rng, discrete)
    K = 0.1 * rng.normal(size=(3, 2, 2))
    lc = _cost(sys)
    J = lc.evaluate(K, gradient=False).cost
    # The loop of MarkovJumpSystem.feedback carries [B K D, G] as its process noise.
    z = np.concatenate([np.broadcast_to(np.eye(3), (3, 3, 3)), K @ sys.stacked.C], axis=1)
    expected = mjls.h2_norm(sys.feedback(K), output=z) ** 2
    if discrete:
        # The held input also carries its sample's noise: E|K D v|^2.
        pi = sys.stationary_distribution()
        KD = K @ sys.stacked.noise
        expected += float(np.einsum("i,iab,iab->", pi, KD, KD))
    assert J == pytest.approx(expected, rel=1e-10)


def test_one_mode_cost_is_control_lyap():
    A, B, C = np.array([[0.0, 1.0], [-2.0, -1.0]]), np.array([[0.0], [1.0]]), np.eye(2)
    D, G, K = 0.2 * np.eye(2), np.array([[0.0], [1.0]]), np.array([[-0.5, -0.3]])
    sys = mjls.MarkovJumpSystem(A, B, C, [[0.0]], noise=D, process_noise=G)
    J = _cost(sys).evaluate(K[None], gradient=False).cost
    Acl, W = A + B @ K @ C, np.hstack([B @ K @ D, G])
    X = control.lyap(Acl, W @ W.T)
    assert J == pytest.approx(np.trace(X) + np.trace(K @ X @ K.T), rel=1e-10)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("decay", [None, 0.05])
def test_gradient_matches_central_differences(seed, discrete, decay):
    rng = np.random.default_rng(seed)
    sys = _random_problem(rng, discrete)
    lc = _cost(sys, control_weight=[[1.0, 0.5]])
    K = 0.05 * rng.normal(size=(3, 2, 2))
    ev = lc.evaluate(K, decay=decay)
    assert np.isfinite(ev.cost)
    h = 1e-6 * max(1.0, np.abs(K).max())
    for name, value, grad in (("cost", "cost", ev.gradient),
                              ("barrier", "barrier", ev.barrier_gradient)):
        if grad is None:
            continue
        fd = np.zeros_like(K)
        for idx in np.ndindex(K.shape):
            E = np.zeros_like(K)
            E[idx] = h
            up = getattr(lc.evaluate(K + E, False, decay), value)
            down = getattr(lc.evaluate(K - E, False, decay), value)
            fd[idx] = (up - down) / (2 * h)
        assert np.abs(grad - fd).max() <= 1e-6 * np.abs(fd).max(), name


def test_unstable_gains_cost_inf():
    sys = mjls.MarkovJumpSystem([[0.5]], [[1.0]], [[1.0]], [[-1, 1], [1, -1]],
                                process_noise=1.0)
    lc = _cost(sys, "state")
    assert lc.evaluate(np.full((2, 1, 1), 0.1)).cost == np.inf
    assert np.isfinite(lc.evaluate(np.full((2, 1, 1), -1.0)).cost)


# -- the structures ------------------------------------------------------------------------
def test_structure_maps_and_adjoint():
    rng = np.random.default_rng(0)
    chain = mjls.Detector.symmetric(3, 0.1).joint(-3 * np.eye(3) + np.ones((3, 3)))
    mask = np.array([[True, False, True], [True, True, False]])
    factors = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])
    structures = [
        mjls.GainStructure.mode_dependent(4, 2, 3, mask=mask),
        mjls.GainStructure.mode_independent(4, 2, 3),
        mjls.GainStructure.indexed(chain.outputs, 2, 3, mask=mask),
        mjls.GainStructure.decentralised(factors, [([0], [0, 1]), ([1], [2])], p=3),
    ]
    for s in structures:
        theta = rng.normal(size=s.nparams)
        K = s.gains(theta)
        dK = rng.normal(size=K.shape)
        # <dK, T theta> = <T^* dK, theta>: project is the adjoint of gains.
        assert np.sum(dK * K) == pytest.approx(s.project(dK) @ theta, rel=1e-12)
        np.testing.assert_allclose(s.from_gains(K), theta, atol=1e-12)
    masked = structures[0].gains(rng.normal(size=structures[0].nparams))
    assert np.all(masked[:, ~mask] == 0)
    dec = structures[3].gains(rng.normal(size=structures[3].nparams))
    # Block 0 (input 0, measurements 0, 1) depends on factor 0 only, block 1 on factor 1.
    np.testing.assert_array_equal(dec[0, 0, :2], dec[1, 0, :2])
    np.testing.assert_array_equal(dec[0, 1, 2], dec[2, 1, 2])
    assert dec[0, 0, 0] != dec[2, 0, 0] and dec[0, 1, 2] != dec[1, 1, 2]
    assert np.all(dec[:, 0, 2] == 0) and np.all(dec[:, 1, :2] == 0)


def test_structure_rejects_bad_input():
    with pytest.raises(ValueError, match="mask must have shape"):
        mjls.GainStructure.mode_dependent(2, 1, 2, mask=np.ones((3, 3), dtype=bool))
    with pytest.raises(ValueError, match="blocks must have one"):
        mjls.GainStructure.decentralised([[0, 0], [1, 1]], [([0], [0])])
    with pytest.raises(ValueError, match="overlaps"):
        mjls.GainStructure.decentralised([[0, 0], [1, 1]], [([0], [0]), ([0], [0])])
    with pytest.raises(ValueError, match="theta must be"):
        mjls.GainStructure.mode_independent(2, 1, 1).gains([1.0, 2.0])


# -- tuning --------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("discrete", [False, True])
def test_tuned_cost_is_never_worse_than_the_start_and_verified(seed, discrete):
    sys = _random_problem(np.random.default_rng(10 + seed), discrete)
    res = mjls.tune(sys, rng=seed, restarts=1)
    start = min(c for _, c in res.starts)
    assert res.verified and res.norm <= start * (1 + 1e-12)
    assert res.history[-1] <= res.history[0]
    assert mjls.ms_stability(res.closed_loop).stable
    lc = _cost(sys)
    assert np.sqrt(lc.evaluate(np.stack(res.gains), False).cost) == pytest.approx(res.norm)


def test_acc_state_feedback_reaches_the_lq_optimum_from_a_poor_start():
    sys = acc_system()
    lq = mjls.lqr(sys, np.eye(2), 1.0)
    res = mjls.tune(sys, feedback="state", input="disturbance", initial=[[-0.2, -0.3]],
                    restarts=0)
    optimum = np.sqrt(_cost(sys, "state", input="disturbance").evaluate(
        np.stack(lq.gains), False).cost)
    assert res.history[0] > 1.3 * optimum
    assert res.norm == pytest.approx(optimum, rel=1e-8)
    np.testing.assert_allclose(np.stack(res.gains)[0], lq.gains[0], atol=1e-4)


def test_acc_output_feedback_beats_h2_synthesis_on_the_true_cost():
    sys = acc_system()
    res = mjls.tune(sys, input="disturbance", rng=0)
    lmi = mjls.h2_synthesis(sys, feedback="output", input="disturbance")
    true_lmi = np.sqrt(_cost(sys, input="disturbance").evaluate(np.stack(lmi.gains),
                                                                 False).cost)
    assert res.norm <= true_lmi
    # The LMI's own level leaves the measurement noise through the gain out.
    assert lmi.norm < true_lmi


def test_acc_perfect_detector_equals_the_mode_dependent_design():
    sys = acc_system()
    md = mjls.tune(sys, input="disturbance", rng=0, restarts=0)
    det = mjls.tune(sys, input="disturbance", detector=mjls.Detector.perfect(2), rng=0,
                    restarts=0)
    assert det.outputs == tuple(mjls.Detector.perfect(2).output_names)
    assert det.norm == pytest.approx(md.norm, rel=1e-8)
    # The gain on the blind distance channel of mode 0 has no effect; the others agree.
    np.testing.assert_allclose(det.gains[1], md.gains[1], rtol=1e-4)
    np.testing.assert_allclose(det.gains[0][0, 1], md.gains[0][0, 1], rtol=1e-4)


def test_decay_constraint_holds():
    sys = acc_system()
    free = mjls.tune(sys, input="disturbance", rng=0, restarts=0)
    res = mjls.tune(sys, input="disturbance", decay=1.5, rng=0, restarts=0)
    assert free.abscissa > -1.5
    assert res.abscissa <= -1.5 and mjls.ms_stability(res.closed_loop).abscissa <= -1.5
    assert res.norm >= free.norm


@pytest.mark.slow
def test_robust_design_over_generators_is_no_worse_at_its_worst():
    sys = acc_system()
    box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [3, 0]])
    res = mjls.tune(sys, input="disturbance", generators=box.vertices(), rng=0, restarts=0)
    nominal = mjls.tune(sys, input="disturbance", rng=0, restarts=0)
    problem = TuneProblem(sys, "output", None, None, None, "disturbance", None, "white",
                          box.vertices())
    worst = max(np.sqrt(c.evaluate(np.stack(nominal.gains), False).cost)
                for c in problem.costs)
    assert len(res.norms) == 4 and res.norm == max(res.norms)
    assert res.norm < worst
    for Q, value in zip(box.vertices(), res.norms, strict=True):
        loop = sys.with_generator(Q)
        z = np.concatenate([np.broadcast_to(np.eye(2), (2, 2, 2)),
                            np.stack(res.gains) @ loop.stacked.C], axis=1)
        fb = mjls.MarkovJumpSystem(sys.stacked.A, sys.stacked.B, sys.stacked.C, Q,
                                   noise=sys.stacked.noise,
                                   process_noise=sys.stacked.disturbance).feedback(res.gains)
        assert mjls.h2_norm(fb, output=z) == pytest.approx(value, rel=1e-9)


@pytest.mark.slow
def test_hinf_tuning_improves_the_certified_norm():
    sys = acc_system()
    res = mjls.tune(sys, input="disturbance", criterion="hinf", rng=0, restarts=0,
                    hinf_evaluations=30)
    assert res.criterion == "Hinf" and res.certificate.verified
    assert res.norm <= res.history[0]
    loop, F = _cost(sys, input="disturbance").hinf_loop(np.stack(res.gains))
    assert mjls.hinf_norm(loop, feedthrough=F).norm == pytest.approx(res.norm, rel=1e-6)


@pytest.mark.slow
def test_search_upper_value_is_certified_and_close_to_the_norm():
    from mjls.tuning.upper import upper_value

    # one mode: a lightly damped resonance, against control.linfnorm
    A, B, C = [[0.0, 1.0], [-1.0, -0.4]], [[0.0], [1.0]], [[1.0, 0.0]]
    norm = control.linfnorm(control.ss(A, B, C, 0.0))[0]
    value = upper_value(mjls.MarkovJumpSystem(A, B, C, [[0.0]]), np.zeros((1, 1, 1)), 1.0,
                        1e-2)
    assert norm < value <= norm * (1 + 1.1e-2)
    # two modes with feedthrough: above the certified lower value, within rtol of the norm
    loop, F = _cost(acc_system(), input="disturbance").hinf_loop(
        np.array([[[-1.0, -1.5]], [[-2.0, -2.0]]]))
    cert = mjls.hinf_norm(loop, feedthrough=F)
    for guess in (0.1, 10.0):
        value = upper_value(loop, F, guess, 1e-2)
        assert cert.bracket[0] <= value <= cert.norm * (1 + 1.1e-2)


def _solver_error():
    return mjls.SolverError("injected failure", solver="test", status="injected")


def _failing_at(calls, every, error=_solver_error):
    """A wrapper of a function that raises ``error()`` at every ``every``-th call."""
    def wrap(function):
        def failing(*args, **kw):
            calls.append(len(calls))
            if len(calls) % every == 0:
                raise error()
            return function(*args, **kw)
        return failing
    return wrap


@pytest.mark.slow
def test_hinf_polish_moves_on_from_trial_points_whose_evaluation_fails(monkeypatch):
    from mjls.tuning import optimise

    calls = []
    monkeypatch.setattr(optimise, "upper_value", _failing_at(calls, 3)(optimise.upper_value))
    sys = acc_system()
    res = mjls.tune(sys, input="disturbance", criterion="hinf", rng=0, restarts=0,
                    hinf_evaluations=20)
    assert len(calls) >= 6  # failures happened, and the search went on
    assert res.certificate.verified and res.norm <= res.history[0]
    loop, F = _cost(sys, input="disturbance").hinf_loop(np.stack(res.gains))
    assert mjls.hinf_norm(loop, feedthrough=F).norm == pytest.approx(res.norm, rel=1e-6)


@pytest.mark.slow
def test_hinf_certification_failure_falls_back_to_the_h2_design(monkeypatch):
    from mjls.tuning import optimise

    sys = acc_system()
    common = dict(input="disturbance", rng=0, restarts=0)
    h2 = mjls.tune(sys, **common)
    # the end point's certification fails: the H2 design is certified instead
    first = []

    def fail_first(*args, **kw):
        first.append(1)
        if len(first) == 1:
            raise _solver_error()
        return mjls.hinf_norm(*args, **kw)

    monkeypatch.setattr(optimise, "hinf_norm", fail_first)
    res = mjls.tune(sys, criterion="hinf", hinf_evaluations=20, **common)
    assert len(first) == 2 and res.certificate.verified
    np.testing.assert_array_equal(np.stack(res.gains), np.stack(h2.gains))
    loop, F = _cost(sys, input="disturbance").hinf_loop(np.stack(res.gains))
    assert mjls.hinf_norm(loop, feedthrough=F).norm == pytest.approx(res.norm, rel=1e-6)
    # no certificate at all: no gains
    infeasible = _failing_at([], 1, lambda: mjls.InfeasibleError("injected"))
    monkeypatch.setattr(optimise, "hinf_norm", infeasible(mjls.hinf_norm))
    with pytest.raises(mjls.SolverError, match="failed on every candidate"):
        mjls.tune(sys, criterion="hinf", hinf_evaluations=20, **common)


def test_hinf_polish_does_not_swallow_bad_input(monkeypatch):
    from mjls.tuning import optimise

    bad_input = _failing_at([], 1, lambda: ValueError("injected failure"))
    monkeypatch.setattr(optimise, "upper_value", bad_input(optimise.upper_value))
    with pytest.raises(ValueError, match="injected failure"):
        mjls.tune(acc_system(), input="disturbance", criterion="hinf", rng=0, restarts=0,
                  maxiter=5, hinf_evaluations=3)


def test_no_stabilising_start_is_a_clear_error():
    # Mode 0 is unstable and its input does not reach the state.
    sys = mjls.MarkovJumpSystem([[[1.0]], [[1.0]]], [[[0.0]], [[0.0]]], [[1.0]],
                                [[-1, 1], [1, -1]], process_noise=1.0)
    with pytest.raises(mjls.SolverError, match=r"lqr.*zero gain: not stabilising"):
        mjls.tune(sys, feedback="state")


def test_tune_rejects_bad_arguments():
    sys = acc_system()
    with pytest.raises(ValueError, match="criterion"):
        mjls.tune(sys, criterion="h3", input="disturbance")
    with pytest.raises(ValueError, match="no noise drives the loop"):
        mjls.tune(sys, feedback="state")
    with pytest.raises(ValueError, match="structure must give"):
        mjls.tune(sys, input="disturbance",
                  structure=mjls.GainStructure.mode_dependent(3, 1, 2))
    with pytest.raises(ValueError, match="sample_period needs a continuous-time"):
        mjls.tune(mjls.discretize(sys, 0.1), input="disturbance", sample_period=0.1)


def test_result_reprs_and_history_plot():
    pytest.importorskip("matplotlib")
    res = mjls.tune(acc_system(), input="disturbance", rng=0, restarts=0)
    assert "TuneResult: H2 output-feedback gains" in repr(res)
    assert "<table>" in res._repr_html_()
    ax = res.plot_history()
    assert ax.get_yscale() == "log" and len(ax.lines[0].get_xdata()) == res.history.size


def test_decentralised_gains_on_a_product_chain_keep_their_blocks():
    # Two vehicles, each a scalar loop with its own two-mode flag; the joint chain is the
    # product (mode = (flag 0, flag 1)), each input may use only its own measurement.
    q0, q1 = np.array([[-1.0, 1.0], [2.0, -2.0]]), np.array([[-0.5, 0.5], [1.0, -1.0]])
    Q = np.kron(q0, np.eye(2)) + np.kron(np.eye(2), q1)
    factors = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])
    A = np.array([[0.3, 0.2], [0.0, 0.3]])
    C = [np.diag([0.2 + f0, 0.2 + f1]) for f0, f1 in factors]
    sys = mjls.MarkovJumpSystem(A, np.eye(2), C, Q, noise=0.1 * np.eye(2),
                                process_noise=np.eye(2))
    structure = mjls.GainStructure.decentralised(factors, [([0], [0]), ([1], [1])])
    res = mjls.tune(sys, structure=structure, initial=-2 * np.eye(2), rng=0)
    K = np.stack(res.gains)
    assert np.all(K[:, 0, 1] == 0) and np.all(K[:, 1, 0] == 0)
    # Vehicle 0's gain follows its own flag only, vehicle 1's its own.
    np.testing.assert_array_equal(K[0, 0, 0], K[1, 0, 0])
    np.testing.assert_array_equal(K[0, 1, 1], K[2, 1, 1])
    assert res.norm < res.history[0] and mjls.ms_stability(res.closed_loop).stable


@pytest.mark.slow
def test_restarts_are_seeded():
    sys = _random_problem(np.random.default_rng(21), False)
    a, b = (mjls.tune(sys, rng=5, restarts=1) for _ in range(2))
    np.testing.assert_array_equal(a.theta, b.theta)


@pytest.mark.slow
def test_sampled_cost_agrees_with_monte_carlo_of_the_sampled_data_loop():
    acc = acc_system()
    sys = mjls.MarkovJumpSystem(acc.stacked.A, acc.stacked.B, acc.stacked.C, acc.generator,
                                noise=acc.stacked.noise, process_noise=acc.stacked.disturbance)
    h = 0.1
    res = mjls.tune(sys, sample_period=h, rng=0, restarts=0)
    t = np.arange(301) * h
    runs = mjls.simulate(sys, t, np.zeros(2), 1, n_paths=4000, rng=7,
                         controller=mjls.StaticGain(res.gains, h))
    late = t >= 15
    x, u = runs.states[:, :, late], runs.inputs[:, :, late]
    # E|x_k|^2 + E|u_k|^2 at the samples, u_k = K (C x_k + noise of the sample).
    estimate = np.mean(np.sum(x**2, axis=1) + np.sum(u**2, axis=1))
    assert estimate == pytest.approx(res.norm**2, rel=0.02)
