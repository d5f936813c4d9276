"""The ACC case study: model and sign convention, sampled-data loop, controllers, metrics, CLI."""

import csv
import dataclasses
import math
from pathlib import Path

import control
import numpy as np
import pytest
from conftest import requires
from hypothesis import given
from hypothesis import strategies as st

import mjls
from mjls.acc import (
    DESIRED_GAP,
    HIGH_MISDETECTION,
    INITIAL_MODE,
    INITIAL_STATE,
    LOW_MISDETECTION,
    acc_system,
    collided,
    from_physical,
    gap,
    get_scenario,
    ideal_perception_system,
    measurement_covariance,
    relative_distance,
    sampled_closed_loop,
    sampled_moments,
    to_physical,
)
from mjls.acc.controllers import (
    ACCEL_LIMITS,
    CONTROLLERS,
    IdealPerceptionLQ,
    IDMController,
    IDMParameters,
    PerceivedGap,
    Setting,
    idm_acceleration,
    idm_equilibrium_gap,
    learn_linear_policy,
    pgc_design,
    plant_for,
)
from mjls.acc.metrics import acc_metrics, collision_times, settling_time
from mjls.acc.sampled import discretize_plant, sampled_plant

K_PGC_REF = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]
H = 0.05

finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)


# -- the model and the sign convention --------------------------------------------------------
def test_model_matches_the_paper():
    sys = acc_system()
    assert np.array_equal(sys.A[0], [[0, 1], [0, 0]]) and np.array_equal(sys.B[1], [[0], [1]])
    assert np.array_equal(sys.C[0], np.diag([0, 1])) and np.array_equal(sys.C[1], np.eye(2))
    assert np.array_equal(sys.noise[0], np.eye(2))
    assert np.array_equal(sys.noise[1], np.diag([0.05, 0.5]))
    assert np.array_equal(sys.disturbance[0], [[0], [-1]])
    assert np.array_equal(sys.generator, [[-4, 4], [0.5, -0.5]])
    assert np.array_equal(get_scenario(3).generator, [[-4, 4], [3, -3]])
    assert get_scenario(1).disturbance([0.0, 1.0]).tolist() == [[0.0, 0.0]]
    assert np.allclose(get_scenario(2).disturbance([0.0, 1.0]), [[0.0, np.sin(1.0)]])


def test_initial_state_is_the_papers_initial_condition():
    # ego at 0 m with 1 m/s, leader at 10 m with 5 m/s -> gap 10 m, x(0) = [-5, -4].
    assert np.array_equal(INITIAL_STATE, [-5.0, -4.0])
    assert np.array_equal(from_physical(10.0 - 0.0, 1.0, 5.0), INITIAL_STATE)
    g, v = to_physical(INITIAL_STATE, 5.0)
    assert (float(g), float(v)) == (10.0, 1.0)


def test_gap_positive_behind_and_collision_at_zero_gap():
    # x1 = p_ego - p_lead + 5: ego 3 m behind -> x1 = 2, gap 3 > 0; ego level -> x1 = 5.
    assert float(gap(2.0)) == 3.0
    assert float(relative_distance(2.0)) == -3.0   # the paper's delta_1 = p_ego - p_lead
    assert collided([2.0, 5.0, 7.0]).tolist() == [False, True, True]
    assert np.array_equal(collided([4.0, 5.0, 6.0]), relative_distance([4.0, 5.0, 6.0]) >= 0)


@given(finite, finite, finite)
def test_conversions_round_trip(g, ve, vl):
    x = from_physical(g, ve, vl)
    g2, ve2 = to_physical(x, vl)
    assert math.isclose(float(g2), g, abs_tol=1e-9) and math.isclose(float(ve2), ve, abs_tol=1e-9)
    # the error dynamics: d(gap)/dt = v_lead - v_ego = -x2
    assert math.isclose(-x[1], vl - ve, abs_tol=1e-9)


def test_leader_speed_integrates_the_held_acceleration():
    t = np.arange(201) * H
    v = get_scenario(2).leader_speed(t)
    a = np.sin(t)
    assert v[0] == 5.0
    assert np.allclose(np.diff(v), H * a[:-1])
    assert np.allclose(get_scenario(1).leader_speed(t), 5.0)


def test_physical_quantities_of_paths():
    # A leader accelerating at sin t and an ego car 1 m/s faster and 3 m closer than set.
    scen = get_scenario(2)
    t = np.arange(5) * 0.5
    vl = scen.leader_speed(t)
    x = np.stack([from_physical(2.0, vl + 1.0, vl).T] * 3)      # (3, 2, T)
    g, ve, vl2 = scen.physical(t, x)
    assert np.allclose(g, 2.0) and np.allclose(ve, vl + 1.0) and np.array_equal(vl2, vl)
    assert np.allclose(x[:, 0, :], 3.0) and np.allclose(x[:, 1, :], 1.0)


def test_measurement_covariance_models():
    sys = acc_system()
    white = measurement_covariance(sys, 0.04, "white")
    sampled = measurement_covariance(sys, 0.04, "sampled")
    assert np.allclose(white, sampled / 0.04)
    assert np.allclose(sampled[1], np.diag([0.05**2, 0.25]))
    with pytest.raises(ValueError, match="measurement"):
        measurement_covariance(sys, 0.04, "pink")


def test_ideal_perception_system_sees_the_state():
    ideal = ideal_perception_system(acc_system(HIGH_MISDETECTION))
    assert all(np.array_equal(C, np.eye(2)) for C in ideal.C)
    assert ideal.noise[0].shape == (2, 0)
    assert np.array_equal(ideal.generator, HIGH_MISDETECTION)


# -- the exact sampled-data loop --------------------------------------------------------------
def test_zoh_matrices_agree_with_python_control():
    sys = acc_system()
    Phi, Gamma, Gamma_d, P = discretize_plant(sys, 0.1)
    d = control.c2d(control.ss(sys.A[0], np.hstack([sys.B[0], sys.disturbance[0]]),
                               np.eye(2), 0), 0.1, method="zoh")
    assert np.allclose(Phi, d.A) and np.allclose(np.hstack([Gamma, Gamma_d]), d.B)
    # the mode chain over one period: P = expm(Q h), a stochastic matrix
    assert np.allclose(P.sum(axis=1), 1.0) and P[0, 1] > 0.3


def test_sampled_loop_rejects_switching_flow():
    sys = mjls.MarkovJumpSystem([np.eye(2), 2 * np.eye(2)], [[0], [1]], np.eye(2),
                                LOW_MISDETECTION)
    with pytest.raises(ValueError, match="same in every mode"):
        sampled_closed_loop(sys, [[0.0, 0.0]], 0.1)


def test_input_moments_match_the_per_mode_formula():
    # u_k = K_i (C_i x_k + v_k): E[u^2] = sum_i K_i C_i X_i C_i^T K_i^T + pi_i K_i R_i K_i^T,
    # with X_i the per-mode stationary moments of the discrete loop, against the augmented
    # state of sampled_moments at the end of a long run.
    sys = acc_system()
    loop = sampled_closed_loop(sys, K_PGC_REF, H)
    X = mjls.steady_state_moment(loop, per_mode=True)
    pi = loop.stationary_distribution()
    R = measurement_covariance(sys, H)
    K = np.stack(K_PGC_REF)
    KC = K @ sys.stacked.C
    var_u = sum(KC[i] @ X[i] @ KC[i].T + pi[i] * K[i] @ R[i] @ K[i].T for i in range(2)).item()
    t = np.arange(1201) * H
    mom = sampled_moments(sys, K_PGC_REF, t, INITIAL_STATE, loop.stationary_distribution())
    assert math.isclose(mom.input_cov[0, 0, -1] + mom.input_mean[0, -1] ** 2, var_u, rel_tol=1e-6)


def _within(sample: np.ndarray, mean: float, var: float, z: float = 4.5) -> tuple[bool, bool]:
    """Sample mean and variance against exact values, tolerances from the sample size."""
    n = sample.size
    se_mean = math.sqrt(var / n)
    m4 = float(np.mean((sample - sample.mean()) ** 4))
    se_var = math.sqrt(max(m4 - var**2, 0.0) / n) + 1e-12
    return (abs(sample.mean() - mean) <= z * se_mean,
            abs(sample.var(ddof=1) - var) <= z * se_var)


def test_sampled_plant_closed_with_gains_is_the_sampled_loop():
    sys = acc_system(HIGH_MISDETECTION)
    a = sampled_closed_loop(sys, K_PGC_REF, H, measurement="sampled")
    b = sampled_plant(sys, H, "sampled").feedback(K_PGC_REF)
    for name in ("_A", "_G", "_E", "_C"):
        assert np.allclose(getattr(a, name), getattr(b, name)), name
    assert np.allclose(a.generator, b.generator) and a.dt == b.dt == H


@pytest.mark.parametrize("engine, measurement",
                         [("continuous", "white"), ("discrete", "white"),
                          ("discrete", "sampled")])
def test_sampled_discrete_mjls_equals_monte_carlo(engine, measurement):
    # Scenario 3 (sin t leader, high misdetection) under the PGC gains: Monte Carlo with
    # mjls.simulate (the continuous-time plant under its zero-order-hold controller loop,
    # or the discrete-time equivalent plant) against the exact moments of the discrete MJLS.
    scen = get_scenario(3)
    sys = scen.system()
    t = np.arange(31) * H
    d = scen.disturbance(t)
    n = 1500
    plant = sys if engine == "continuous" else sampled_plant(sys, H, measurement)
    sim = mjls.simulate(plant, t, INITIAL_STATE, 1, n_paths=n, rng=7, disturbance=d,
                        controller=mjls.StaticGain(K_PGC_REF, H), measurement=measurement)
    mom = sampled_moments(sys, K_PGC_REF, t, INITIAL_STATE, 1, d, measurement=measurement)
    for k in (5, 15, 30):
        for i in range(2):
            ok_mean, ok_var = _within(sim.states[:, i, k], mom.state_mean[i, k],
                                      mom.state_cov[i, i, k])
            assert ok_mean and ok_var, (k, i)
        ok_mean, ok_var = _within(sim.inputs[:, 0, k], mom.input_mean[0, k],
                                  mom.input_cov[0, 0, k])
        assert ok_mean and ok_var, (k, "u")
    # the mode shares follow P = expm(Q h) exactly as well
    share = sim.modes[:, -1].mean()
    Pk = np.linalg.matrix_power(discretize_plant(sys, H)[3], 30)[1, 1]
    assert abs(share - Pk) <= 4.5 * math.sqrt(Pk * (1 - Pk) / n)


def test_engines_agree_for_a_nonlinear_controller():
    # The rule-based controller (a relay with a dead band, fed by a dead-reckoning
    # estimator) on the continuous-time plant and on its exact discrete-time equivalent:
    # the same law at the sample times, checked by a two-sample test on different streams.
    scen = get_scenario(2)
    setting = Setting.default(scen, H)
    t = np.arange(61) * H
    d = scen.disturbance(t)
    n = 600
    runs = []
    for plant, seed in ((scen.system(), 11), (sampled_plant(scen.system(), H), 12)):
        sim = mjls.simulate(plant, t, INITIAL_STATE, 1, n_paths=n, rng=seed, disturbance=d,
                            controller=CONTROLLERS["RBC"](setting))
        runs.append(np.concatenate([sim.states[:, :, -1], sim.inputs[:, :, 30]], axis=1))
    a, b = runs
    for j in range(3):
        se = math.sqrt((a[:, j].var() + b[:, j].var()) / n)
        assert abs(a[:, j].mean() - b[:, j].mean()) <= 4.5 * se, j
        se_var = math.sqrt((np.var((a[:, j] - a[:, j].mean()) ** 2)
                            + np.var((b[:, j] - b[:, j].mean()) ** 2)) / n)
        assert abs(a[:, j].var() - b[:, j].var()) <= 4.5 * se_var, j


# -- controllers ----------------------------------------------------------------------------------
@pytest.mark.slow
@requires("cvxpy")
@pytest.mark.parametrize("number", [1, 2, 3])
def test_pgc_gains_are_the_reference_ones(number):
    setting = Setting.default(get_scenario(number), H)
    ctrl = CONTROLLERS["PGC"](setting)
    for K, ref in zip(ctrl.gains, K_PGC_REF, strict=True):
        assert np.array_equal(np.round(K, 2), ref)
    assert np.array_equal(pgc_design(setting).gains[0].round(2), K_PGC_REF[0])


def test_idm_textbook_equilibrium_formula():
    p = IDMParameters.adapted()
    assert math.isclose(float(idm_equilibrium_gap(5.0, p)), DESIRED_GAP, rel_tol=1e-12)
    for v in (0.0, 3.0, 12.0, 25.0):
        s = float(idm_equilibrium_gap(v, p))
        assert abs(float(idm_acceleration(s, v, 0.0, p))) < 1e-12
        # closer than equilibrium brakes, farther accelerates
        assert idm_acceleration(0.9 * s, v, 0.0, p) < 0 < idm_acceleration(1.1 * s, v, 0.0, p)


@pytest.mark.parametrize("leader_speed", [5.0, 12.0])
def test_idm_reaches_its_equilibrium_gap_behind_a_constant_speed_leader(leader_speed):
    # Noise-free perception, always detected: IDM in the loop converges to s_e(v_lead).
    sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[-1.0, 1.0], [0, 0]],
                                disturbance=[[0], [-1]])
    p = IDMParameters.adapted()
    s_e = float(idm_equilibrium_gap(leader_speed, p))
    x0 = from_physical(1.6 * s_e, leader_speed - 2.0, leader_speed)
    ctrl = IDMController(H, p, initial_speed=leader_speed - 2.0, initial_gap=1.6 * s_e)
    t = np.arange(1601) * H
    sim = mjls.simulate(sys, t, x0, 1, rng=0, controller=ctrl)
    final_gap = float(gap(sim.states[0, 0, -1]))
    assert math.isclose(final_gap, s_e, rel_tol=1e-4)
    assert abs(sim.states[0, 1, -1]) < 1e-4                 # speeds matched


def test_perceived_gap_propagation_is_exact_without_noise():
    # Relative motion with constant relative acceleration: the trapezoidal dead reckoning
    # during misdetection reproduces the gap exactly.
    h, c0, a = 0.1, 1.0, -0.4                       # closing speed c(t) = c0 + a t
    t = np.arange(11) * h
    closing = c0 + a * t
    true_gap = 8.0 - (c0 * t + 0.5 * a * t**2)
    est = PerceivedGap(h, initial_gap=100.0)
    est.reset(1)
    modes = np.array([1, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0])
    for k in range(t.size):
        y = np.array([[DESIRED_GAP - true_gap[k], closing[k]]])
        g, c = est.update(y, modes[k:k + 1])
        assert math.isclose(g[0], true_gap[k], abs_tol=1e-12) and c[0] == closing[k]


@pytest.mark.slow
def test_learned_policy_is_deterministic_under_the_seed():
    a = learn_linear_policy(H, rng=3, maxiter=15)
    b = learn_linear_policy(H, rng=3, maxiter=15)
    c = learn_linear_policy(H, rng=4, maxiter=15)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # a stabilising policy of the nominal plant: u = theta . x on the double integrator
    assert np.all(np.linalg.eigvals(np.array([[0.0, 1.0], a])).real < 0)


def test_ideal_lq_runs_on_the_true_state():
    setting = Setting.default(get_scenario(2), H)
    ctrl = CONTROLLERS["LQ-ideal"](setting)
    assert isinstance(ctrl, IdealPerceptionLQ)
    plant = plant_for(ctrl, setting)
    t = np.arange(81) * H
    d = get_scenario(2).disturbance(t)
    sim = mjls.simulate(plant, t, INITIAL_STATE, 1, n_paths=5, rng=0, disturbance=d,
                        controller=ctrl)
    mom = sampled_moments(plant, ctrl.gains, t, INITIAL_STATE, 1, d)
    # no perception noise: every path is the deterministic sampled LQ loop
    assert np.allclose(sim.states, mom.state_mean[None], atol=1e-9)
    assert np.allclose(mom.state_std, 0.0, atol=1e-6)


@pytest.mark.slow
def test_every_controller_consumes_y_and_mode_and_returns_one_input_per_path():
    setting = Setting.default(get_scenario(1), H)
    rng = np.random.default_rng(0)
    y = rng.standard_normal((7, 2))
    mode = np.array([0, 1, 1, 0, 1, 1, 1])
    for name in ("IDM", "RBC", "LBC"):
        ctrl = CONTROLLERS[name](setting)
        ctrl.reset(7, rng)
        u = ctrl(0.0, y, mode)
        assert u.shape == (7, 1) and np.all((u >= -8.0) & (u <= 3.0)), name


# -- metrics --------------------------------------------------------------------------------------
def _paths_from_gaps(gaps: np.ndarray) -> np.ndarray:
    x = np.zeros((gaps.shape[0], 2, gaps.shape[1]))
    x[:, 0, :] = DESIRED_GAP - gaps
    return x


def test_collision_detection_on_hand_built_trajectories():
    t = np.arange(6) * 0.5
    gaps = np.array([
        [10.0, 6.0, 2.0, -1.0, -3.0, 1.0],   # through zero between samples 2 and 3 -> 1.5 s
        [5.0, 3.0, 0.0, 2.0, 4.0, 5.0],      # touches exactly 0 at 1.0 s: a collision
        [5.0, 3.0, 1e-9, 2.0, 4.0, 5.0],     # comes within a nanometre but never touches
        [0.0, 5.0, 5.0, 5.0, 5.0, 5.0],      # starts in contact
        [-2.0, -1.0, -3.0, 4.0, -1.0, 1.0],  # several contacts: only the first counts
    ])
    times = collision_times(gaps, t)
    assert np.array_equal(times[[0, 1, 3, 4]], [1.5, 1.0, 0.0, 0.0]) and np.isnan(times[2])
    m = acc_metrics(t, _paths_from_gaps(gaps), np.zeros((5, 1, 6)))
    assert m.collision_rate == 4 / 5
    assert m.median_collision_time == float(np.median([1.5, 1.0, 0.0, 0.0]))
    safe = acc_metrics(t, _paths_from_gaps(gaps[[2]]), np.zeros((1, 1, 6)))
    assert safe.collision_rate == 0.0 and np.isnan(safe.median_collision_time)


def test_metric_definitions_on_a_known_signal():
    t = np.arange(101) * 0.1
    e = 2.0 * np.exp(-t)                             # gap error, settles into 0.25 at ln 8
    x = _paths_from_gaps(DESIRED_GAP + np.vstack([e, e]))
    u = np.vstack([np.sin(t), -np.sin(t)])[:, None, :]
    m = acc_metrics(t, x, u)
    late = e[t >= 5.0]
    assert math.isclose(m.rms_gap_error, math.sqrt(np.mean(late**2)))
    assert math.isclose(m.ss_mean_gap_error, late.mean())
    assert math.isclose(m.ss_std_gap_error, late.std())
    first_inside = t[np.argmax(e <= 0.25)]
    assert m.settling_time == first_inside and abs(first_inside - math.log(8)) < 0.1
    assert math.isclose(m.rms_accel, math.sqrt(np.mean(np.sin(t) ** 2)))
    assert math.isclose(m.rms_jerk, math.sqrt(np.mean((np.diff(np.sin(t)) / 0.1) ** 2)))
    assert m.peak_accel == np.max(np.abs(np.sin(t)))
    assert np.isnan(settling_time([1.0, 0.0, 1.0], [0.0, 1.0, 2.0], 0.5))


# -- the whole study ----------------------------------------------------------------------------
@pytest.mark.slow
@requires("cvxpy")
def test_short_run_writes_every_file(tmp_path, capsys):
    from mjls.acc.__main__ import main

    out = tmp_path / "res"
    assert main(["--out", str(out), "--paths", "6", "--horizon", "1", "--seed", "3"]) == 0
    names = {"modes.png", "scenario1.png", "scenario2.png", "scenario3.png", "metrics.csv",
             "metrics.md"}
    assert names <= {p.name for p in out.iterdir()}
    for name in names:
        assert (out / name).stat().st_size > 0
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * len(CONTROLLERS)
    assert {r["controller"] for r in rows} == set(CONTROLLERS)
    captured = capsys.readouterr()
    # the terminal gets the 100-column report; metrics.md keeps the full Markdown table
    lines = captured.out.splitlines()
    assert any(line.startswith("controller") and "rms e" in line for line in lines)
    assert "PGC*" in captured.out
    assert max(map(len, lines)) <= 100
    assert "Not limited: " in captured.out
    assert "| scenario | controller |" in (out / "metrics.md").read_text()
    assert "PGC: K_0 = [[0.0, -2.5" in captured.out and "LBC: theta" in captured.out
    assert "scenario 3" in captured.err                  # progress on stderr


def test_study_rejects_bad_arguments():
    from mjls.acc.study import run_study

    with pytest.raises(ValueError, match="scenarios"):
        run_study(scenarios=[4], progress=None)
    with pytest.raises(ValueError, match="controllers"):
        run_study(controllers=["MPC?"], progress=None)
    with pytest.raises(ValueError, match="multiple"):
        run_study(horizon=1.01, sample_period=0.05, progress=None)
    with pytest.raises(ValueError, match="n_paths"):
        run_study(n_paths=0, progress=None)
    with pytest.raises(ValueError, match="engine"):
        run_study(engine="euler", progress=None)


# -- the command line: every argument checked before any work --------------------------------
@pytest.mark.parametrize("args, flag, reason", [
    (["--sample-period", "1e-9"], "--sample-period", "within"),
    (["--sample-period", "nan"], "--sample-period", "within"),
    (["--horizon", "-1"], "--horizon", "within"),
    (["--horizon", "1.01"], "--horizon", "multiple"),
    (["--paths", "0"], "--paths", "within"),
    (["--paths", "2.5"], "--paths", "integer"),
    (["--paths", "200000", "--horizon", "600"], "--paths", "stored samples"),
    (["--seed", "-1"], "--seed", "within"),
    (["--jobs", "0"], "--jobs", "within"),
    (["--setup", "fancy"], "--setup", "invalid choice"),
    (["--out", ""], "--out", "empty"),
])
def test_cli_rejects_bad_arguments_in_one_line(args, flag, reason, capsys, monkeypatch):
    from mjls.acc import __main__ as cli

    def refuse(**kwargs):  # pragma: no cover - reached only if validation fails
        raise AssertionError("the study ran despite a bad argument")

    monkeypatch.setattr("mjls.acc.study.run_study", refuse)
    with pytest.raises(SystemExit) as stop:
        cli.main(args)
    assert stop.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"python -m mjls.acc: error: argument {flag}")
    assert reason in last


def test_cli_rejects_unusable_output_folders(tmp_path, capsys, monkeypatch):
    from mjls.acc import __main__ as cli

    monkeypatch.setattr("mjls.acc.study.run_study", lambda **kw: pytest.fail("ran"))
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [(str(a_file), "is a file"), (str(a_file / "sub"), "lies under the file")]
    if Path("/proc").is_dir():           # a read-only mount, also for a privileged user
        cases.append(("/proc/acc-results", "not writable"))
    for out, reason in cases:
        with pytest.raises(SystemExit) as stop:
            cli.main(["--out", out])
        assert stop.value.code == 2
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert last.startswith("python -m mjls.acc: error: argument --out") and reason in last


@pytest.mark.slow
@requires("cvxpy")
def test_cli_runs_the_paper_setup(tmp_path, capsys):
    from mjls.acc.__main__ import main

    out = tmp_path / "paper"
    assert main(["--setup", "paper", "--out", str(out), "--paths", "6", "--horizon", "1",
                 "--jobs", "1"]) == 0
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["controller"] for r in rows[:4]] == ["PGC", "IDM", "RBC", "LBC"]
    assert len(rows) == 12
    assert not list(out.glob("*_extended.png"))        # nothing beyond the paper's four
    text = (out / "metrics.md").read_text()
    assert "setup 'paper'" in text and "measurement model 'sampled'" in text
    assert "## The paper's claims" in text and "RMS gap error, 0.5-1 s [m]" in text
    printed = capsys.readouterr().out
    assert "The paper's claims" in printed and "1. PGC converges fastest" in printed
    assert "| paper's claim |" in text


# -- parallel jobs --------------------------------------------------------------------------------
@pytest.mark.slow
@requires("cvxpy")
def test_parallel_study_is_identical_to_the_serial_one():
    from mjls.acc.study import run_study

    kwargs = dict(scenarios=[1, 3], controllers=["PGC", "IDM", "LBC", "KF-LQR"], n_paths=12,
                  horizon=2.0, seed=7, progress=None)
    serial, parallel = run_study(jobs=1, **kwargs), run_study(jobs=2, **kwargs)
    assert serial.table() == parallel.table()
    for a, b in zip(serial.runs, parallel.runs, strict=True):
        assert (a.scenario, a.controller) == (b.scenario, b.controller)
        # Bit for bit (NaN where no path collides compares equal here).
        for f in dataclasses.fields(a.metrics):
            np.testing.assert_array_equal(getattr(a.metrics, f.name), getattr(b.metrics, f.name))
        for attr in ("gap_error", "relative_speed", "accel"):
            for x, y in zip(getattr(a, attr), getattr(b, attr), strict=True):
                np.testing.assert_array_equal(x, y)
    other_seed = run_study(jobs=2, **{**kwargs, "seed": 8})
    assert other_seed.table() != serial.table()


# -- the paper's setup: perception-unaware baselines, per-sample noise ---------------------------
def _paper_setting(number):
    from mjls.acc.study import SETUPS

    paper = SETUPS["paper"]
    return Setting.default(get_scenario(number), H, measurement=paper.measurement,
                           dead_reckoning=paper.dead_reckoning)


def test_paper_baselines_act_on_exactly_the_corrupted_measurement():
    """IDM and RBC of the paper setup, replayed from the simulated measurements with the
    textbook formulas and gap = 5 - y1 at every sample (no dead reckoning)."""
    from mjls.acc.controllers import idm_acceleration

    setting = _paper_setting(3)
    t = np.arange(81) * H
    d = get_scenario(3).disturbance(t)
    for name in ("IDM", "RBC"):
        ctrl = CONTROLLERS[name](setting)
        sim = mjls.simulate(setting.plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=20, rng=4,
                            disturbance=d, controller=ctrl, measurement="sampled")
        y, u, r = np.asarray(sim.outputs), np.asarray(sim.inputs)[:, 0, :], np.asarray(sim.modes)
        assert (r == 0).any()                            # misdetections happen
        gap_seen, closing = 5.0 - y[:, 0, :], y[:, 1, :]
        if name == "IDM":
            speed = setting.initial_ego_speed + H * np.cumsum(
                np.concatenate([np.zeros((20, 1)), u[:, :-1]], axis=1), axis=1)
            expected = np.clip(idm_acceleration(gap_seen, speed, closing, ctrl.params),
                               *ACCEL_LIMITS)
        else:
            rules = ctrl.rules
            target = np.clip(rules.gap_gain * (gap_seen - 5.0), -rules.max_closing,
                             rules.max_closing)
            expected = np.where(closing < target - rules.band, rules.accelerate,
                                np.where(closing > target + rules.band, rules.brake, 0.0))
            expected = np.where((gap_seen < rules.emergency_gap) & (closing > 0),
                                rules.emergency_brake, expected)
        np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)


def test_robust_baselines_dead_reckon_instead():
    setting = Setting.default(get_scenario(3), H)
    ctrl = CONTROLLERS["RBC"](setting)
    ctrl.reset(1)
    y_misdetected = np.array([[0.0, 0.0]])             # the distance channel is noise
    ctrl(0.0, np.array([[-3.0, 0.0]]), np.array([1]))   # detected: gap 8 m
    # Dead-reckoned, the gap stays 8 m (closing speed 0) and the rule accelerates; read
    # as the truth, y1 = 0 would mean the set point and the rule would hold the speed.
    assert ctrl(H, y_misdetected, np.array([0]))[0, 0] == ctrl.rules.accelerate
    naive = CONTROLLERS["RBC"](_paper_setting(3))
    naive.reset(1)
    naive(0.0, np.array([[-3.0, 0.0]]), np.array([1]))
    assert naive(H, y_misdetected, np.array([0]))[0, 0] == 0.0


@pytest.mark.parametrize("measurement, scale", [("sampled", 1.0), ("white", 1 / math.sqrt(H))])
def test_measurement_error_is_per_sample_gaussian_with_the_stated_variance(measurement, scale):
    """y_k - C_i x_k = D_i xi_k: standardised errors are N(0, 1), independent across
    samples ('sampled': D_i xi_k; 'white': D_i xi_k / sqrt(h)), seeded z-tests.  The
    outputs are what a controller receives (the baselines' replay test above)."""
    plant = acc_system(HIGH_MISDETECTION)
    t = np.arange(201) * H
    sim = mjls.simulate(plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=200, rng=11,
                        controller=mjls.StaticGain([[0.0, 0.0]], H), measurement=measurement)
    x, r, y = np.asarray(sim.states), np.asarray(sim.modes), np.asarray(sim.outputs)
    C, D = plant.stacked.C, plant.stacked.noise
    for mode in (0, 1):
        picked = np.moveaxis(y - np.einsum("ij,pjt->pit", C[mode], x), 1, 2)[r == mode]
        z = picked / (scale * np.diagonal(D[mode]))
        n = z.shape[0]
        assert np.all(np.abs(z.mean(axis=0)) * math.sqrt(n) < 4.0)
        assert np.all(np.abs(z.var(axis=0) - 1.0) < 4.0 * math.sqrt(2.0 / n))
    # Per sample: no correlation between consecutive errors of a detected path.
    both = (r[:, 1:] == 1) & (r[:, :-1] == 1)
    e1 = np.moveaxis(y - x, 1, 2)[..., 1] / (scale * D[1][1, 1])
    a, b = e1[:, 1:][both], e1[:, :-1][both]
    assert abs(np.corrcoef(a, b)[0, 1]) * math.sqrt(a.size) < 4.0


# -- the claims report -------------------------------------------------------------------------
def _fake_result(values):
    """A StudyResult whose metrics are set per (scenario, controller): the claims read them."""
    from mjls.acc.metrics import ACCMetrics
    from mjls.acc.study import ControllerRun, StudyResult

    runs = []
    for (s, c), (rms, settle, jerk, coll, t_coll) in values.items():
        m = ACCMetrics(rms, 0.0, rms, settle, 1.0, jerk, 3.0, coll, t_coll, 100, (10.0, 20.0))
        z = np.zeros(3)
        runs.append(ControllerRun(s, c, z, (z, z), (z, z), (z, z), m))
    config = dict(setup="paper", scenarios=sorted({s for s, _ in values}), n_paths=100,
                  horizon=20.0, sample_period=0.05, measurement="sampled", seed=0,
                  engine="continuous")
    return StudyResult(runs, {}, {}, config)


def test_claims_follow_the_metrics():
    from mjls.acc.report import metrics_report, paper_claims

    nan = math.nan
    good = {}
    for s in (1, 2, 3):
        good[s, "PGC"] = (0.1, 3.0, 10.0, 0.0, nan)
        good[s, "IDM"] = (1.0, nan, 20.0, 0.9, 4.0)
        good[s, "RBC"] = (0.5, 6.0, 30.0, 0.8, 7.0)
        good[s, "LBC"] = (0.2, 5.0, 90.0, 0.6, 6.5)
    claims = paper_claims(_fake_result(good))
    assert [c.verdict for c in claims] == ["holds"] * 5
    assert "PGC settles 3.00 s" in claims[0].measured
    bad = dict(good)
    bad[1, "LBC"] = (0.05, 5.0, 5.0, 0.6, 6.5)            # LBC: more accurate, smoothest
    bad[3, "PGC"] = (0.1, 3.0, 10.0, 0.01, 2.0)           # one PGC path collides
    bad[3, "RBC"] = (0.5, 6.0, 30.0, 0.8, 12.0)           # collides late
    verdicts = [c.verdict for c in paper_claims(_fake_result(bad))]
    assert verdicts == ["does not hold"] * 5
    only_low = {k: v for k, v in good.items() if k[0] == 1}
    verdicts = [c.verdict for c in paper_claims(_fake_result(only_low))]
    assert verdicts[3:] == ["not evaluated"] * 2 and verdicts[0] == "holds"
    text = metrics_report(_fake_result(good))
    assert "RMS gap error, 10-20 s [m]" in text and "within 0.25 m to the end" in text
    assert "Not limited: IDM, LBC, PGC, RBC" in text     # the fake runs carry no limits


def test_claims_say_the_whole_rule_and_rank_the_jerk():
    from mjls.acc.report import paper_claims

    nan = math.nan
    values = {}
    for s in (1, 2, 3):
        # PGC has the best RMS but never settles; LBC 109.1 is second to PGC's 159.0
        values[s, "PGC"] = (0.1, nan, 159.0, 0.0, nan)
        values[s, "IDM"] = (1.0, nan, 20.0, 0.9, 4.0)
        values[s, "RBC"] = (0.5, 6.0, 30.0, 0.8, 7.0)
        values[s, "LBC"] = (0.2, 5.0, 109.1, 0.6, 6.5)
    claims = paper_claims(_fake_result(values))
    assert claims[0].verdict == "does not hold"
    assert "fails if PGC never settles" in claims[0].criterion
    assert claims[2].verdict == "does not hold"
    assert "LBC 109.1 (2nd largest of 4), largest PGC 159.0 m/s^3" in claims[2].measured
    assert "next" not in claims[2].measured
    values[1, "PGC"] = (0.1, 3.0, 10.0, 0.0, nan)
    values[1, "LBC"] = (0.2, 5.0, 90.0, 0.6, 6.5)
    claims = paper_claims(_fake_result(values))
    assert "scenario 1: LBC 90.0 (largest), next RBC 30.0 m/s^3" in claims[2].measured
    assert "scenario 1: PGC 10.0 (smallest), next IDM 20.0 m/s^3" in claims[1].measured


def test_terminal_report_fits_100_columns_with_its_notes():
    from mjls.acc.report import TERMINAL_WIDTH, terminal_report

    nan = math.nan
    values = {}
    names = ["PGC", "SSC", "IDM", "RBC", "LBC", "LQ-ideal", "KF-PGC", "KF-LQR", "KF-MPC",
             "Hinf", "PGC-d"]
    for s in (1, 2, 3):
        for k, c in enumerate(names):
            # wide numbers on purpose: five-digit jerks, negative means
            values[s, c] = (10.0 + k, nan if k % 2 else 3.25, 12345.6 * (k + 1), 0.5, 7.0)
    text = terminal_report(_fake_result(values))
    lines = text.splitlines()
    assert TERMINAL_WIDTH == 100 and max(map(len, lines)) <= 100
    assert sum(line.startswith("Scenario ") for line in lines) == 3
    assert "Not limited: " in text and "*: no acceleration limit (note)" in text
    assert "e = gap error = gap - 5 m [m]" in text
    assert text.count("criterion: ") == 5


def test_pgc_row_says_it_is_not_limited():
    from mjls.acc.study import run_study

    res = run_study(scenarios=[1], controllers=["PGC", "RBC"], n_paths=4, horizon=1.0,
                    progress=None)
    rows = res.table().splitlines()
    assert "accel limit [m/s^2]" in rows[0]
    assert "| PGC | none (linear loop, see note) |" in rows[2]
    assert "| RBC | [-8, 3] |" in rows[3]


# -- the package's layers -----------------------------------------------------------------------
def test_measurement_names_are_the_package_ones():
    from mjls import _validation

    assert mjls.acc.MEASUREMENTS is _validation.MEASUREMENTS


_LAYERS = {  # module -> the modules of mjls.acc it may import (at run time, any level)
    "model": set(), "sampled": {"model"}, "metrics": {"model"},
    "setting": {"model", "sampled"}, "baselines": {"model", "sampled", "setting"},
    "kalman": {"model"}, "mpc": {"model", "kalman"}, "figures": {"model"},
    "report": {"model", "metrics", "baselines", "setting"},
}


@pytest.mark.parametrize("module", sorted(_LAYERS))
def test_imports_go_one_way(module):
    """No controller module imports the registry or the study: no cycle to break by
    function-level imports (TYPE_CHECKING imports are for annotations only)."""
    import ast

    path = Path(mjls.__file__).parent / "acc" / f"{module}.py"
    tree = ast.parse(path.read_text())
    typing_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            typing_only.update(id(n) for n in ast.walk(node))
    used = {node.module for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module
            and id(node) not in typing_only}
    assert used <= _LAYERS[module], f"mjls.acc.{module} imports {sorted(used - _LAYERS[module])}"


@pytest.mark.parametrize(("disturbance", "message"), [
    (np.zeros((1, 11)) + 0j, "real"),
    (np.zeros((1, 10)), "shape"),
    (lambda s: [0.0], "callable"),
    (np.full((1, 11), np.nan), "finite"),
])
def test_sampled_moments_refuses_a_bad_disturbance(disturbance, message):
    t = np.arange(11) * 0.05
    with pytest.raises(ValueError, match=message):
        sampled_moments(acc_system(), K_PGC_REF, t, INITIAL_STATE, 1, disturbance)


# -- the figures --------------------------------------------------------------------------------
@requires("matplotlib")
def test_extended_figure_columns_are_the_families_with_pgc_in_each():
    from mjls.acc.figures import FAMILIES, _families

    names = ["PGC", "SSC", "LQ-ideal", "KF-PGC", "KF-LQR", "KF-MPC", "Hinf", "PGC-d", "new"]
    runs = [_fake_result({(1, c): (1.0, 1.0, 1.0, 0.0, math.nan)}).runs[0] for c in names]
    columns = _families(runs)
    assert [title for title, _ in columns] == [t for t, _ in FAMILIES] + ["other"]
    assert all(col[0].controller == "PGC" for _, col in columns)
    assert [r.controller for r in columns[2][1]] == ["PGC", "Hinf"]    # the outlier alone
    assert sorted(r.controller for _, col in columns for r in col[1:]) == sorted(names[1:])
    # a family with no run of its own is left out
    assert [t for t, _ in _families(runs[:2])] == [FAMILIES[0][0]]


@requires("matplotlib")
@pytest.mark.parametrize("low", [-4.99, -5.0, -2.0, -9.0])
def test_the_collision_line_is_inside_the_axes(low):
    from matplotlib.figure import Figure

    from mjls.acc.figures import _collision_line

    ax = Figure().subplots()
    ax.plot([0, 1], [low, 8.0])
    _collision_line(ax)
    bottom, top = ax.get_ylim()
    assert bottom < -5.0 - 0.05 * (top - bottom) and top >= 8.0
    assert any(text.get_text() == "collision: gap = 0" for text in ax.texts)
