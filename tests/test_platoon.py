"""The platoon case study: the model, the designs' verification, Monte Carlo, the command."""

import contextlib
import importlib
import inspect
import io
import pathlib
import re

import numpy as np
import pytest

import mjls
from mjls.acc import LOW_MISDETECTION, acc_system, get_scenario
from mjls.acc.baselines import IDMController
from mjls.acc.setting import PGC_GAMMAS, Setting, pgc_design
from mjls.platoon import (
    blocks,
    centralised_design,
    decentralised_design,
    gap_errors,
    gap_output,
    initial_mode,
    isolated_design,
    platoon_chain,
    platoon_model,
    transfer_matrices,
)
from mjls.platoon.__main__ import main
from mjls.platoon.baseline import PlatoonIDM
from mjls.platoon.designs import CONTROL_WEIGHT, DESIGN_SCENARIO
from mjls.platoon.report import verdict
from mjls.platoon.study import (
    _prefix_gains,
    follower_gains,
    run_study,
    string_stable,
)

#: The designs that take under a second; the own-flag H-infinity tuning has tests of its own.
FAST = ["isolated PGC", "centralised PGC", "decentralised PGC"]


# -- the model ----------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", [1, 3])
def test_one_follower_is_the_acc_model(scenario):
    one, acc = platoon_model(1, scenario), get_scenario(scenario).system()
    for name in acc.stacked._fields:
        np.testing.assert_array_equal(getattr(one.stacked, name), getattr(acc.stacked, name))
    np.testing.assert_array_equal(one.generator, acc.generator)
    assert one.mode_names == acc.mode_names
    assert (one.state_labels, one.input_labels) == (acc.state_labels, acc.input_labels)


def _physical(K, v2v_gain=0.0):
    """Cars 0..K as double integrators, [p0, v0, ..., pK, vK]; inputs [d, u_1..u_K] with the
    V2V feedforward a_k = u_k + g a_{k-1} applied car by car."""
    def flow(z, d, u):
        a = [d]
        for k in range(K):
            a.append(u[k] + v2v_gain * a[-1])
        dz = np.empty_like(z)
        dz[0::2], dz[1::2] = z[1::2], a
        return dz

    M = np.zeros((2 * K, 2 * K + 2))
    for k in range(K):
        for j in (0, 1):  # x_{j,k} = (p or v) of car k+1 minus that of car k
            M[2 * k + j, 2 * (k + 1) + j], M[2 * k + j, 2 * k + j] = 1.0, -1.0
    return flow, M


@pytest.mark.parametrize(("K", "v2v", "gain"), [(3, False, 0.0), (4, True, 0.6),
                                                (2, True, 1.0)])
def test_dynamics_are_those_of_the_cars(K, v2v, gain):
    # the error dynamics against K + 1 double integrators in physical coordinates
    sys = platoon_model(K, v2v=v2v, v2v_gain=gain)
    flow, M = _physical(K, gain if v2v else 0.0)
    rng = np.random.default_rng(3)
    for _ in range(5):
        z, d, u = rng.standard_normal(2 * K + 2), rng.standard_normal(), rng.standard_normal(K)
        x = M @ z    # the +5 offset of x1 is constant and drops out of the derivative
        for i in range(sys.nmodes):
            dx = sys.A[i] @ x + sys.B[i] @ u + sys.disturbance[i][:, 0] * d
            np.testing.assert_allclose(dx, M @ flow(z, d, u), atol=1e-12)


def test_only_the_first_follower_sees_the_leader_and_each_its_predecessor():
    sys = platoon_model(3)
    B, E = sys.B[0], sys.disturbance[0]
    np.testing.assert_array_equal(E[:, 0], [0, -1, 0, 0, 0, 0])
    np.testing.assert_array_equal(B[3], [-1, 1, 0])
    np.testing.assert_array_equal(B[5], [0, -1, 1])
    T, s = transfer_matrices(3, 1.0)
    np.testing.assert_array_equal(platoon_model(3, v2v=True).disturbance[0], 0.0)
    np.testing.assert_array_equal(T, np.tril(np.ones((3, 3))))
    np.testing.assert_array_equal(s, 1.0)


def test_perception_per_follower_on_the_product_chain():
    sys = platoon_model(3, 3)
    chain = mjls.product_chain(*[acc_system(get_scenario(3).generator)] * 3)
    np.testing.assert_array_equal(sys.generator, chain.generator)
    assert sys.mode_names == chain.mode_names
    acc = acc_system()
    for i, flags in enumerate(chain.factors):
        for k, f in enumerate(flags):
            rows = slice(2 * k, 2 * k + 2)
            np.testing.assert_array_equal(sys.C[i][rows, rows], acc.C[f])
            np.testing.assert_array_equal(sys.noise[i][rows, rows], acc.noise[f])
        np.testing.assert_array_equal(np.count_nonzero(sys.C[i]), 6 - np.sum(flags == 0))
    assert initial_mode(3) == int(np.flatnonzero((chain.factors == 1).all(axis=1))[0])


def test_model_arguments():
    with pytest.raises(ValueError, match="vehicles"):
        platoon_model(0)
    with pytest.raises(ValueError, match="v2v_gain"):
        platoon_model(2, v2v=True, v2v_gain=1.5)
    with pytest.raises(ValueError, match="v2v"):
        platoon_model(2, v2v="yes")
    with pytest.raises(ValueError, match="scenario"):
        platoon_model(2, 7)
    np.testing.assert_array_equal(platoon_model(2, v2v=True, v2v_gain=0.0).B[0],
                                  platoon_model(2).B[0])


# -- the designs and their verification --------------------------------------------------
@pytest.mark.slow
def test_isolated_design_is_the_acc_gain_per_own_flag():
    design = isolated_design(3)
    single = pgc_design(Setting.default(get_scenario(1))).gains
    chain = platoon_chain(3, LOW_MISDETECTION)
    for i, flags in enumerate(chain.factors):
        for k, f in enumerate(flags):
            np.testing.assert_array_equal(design.gains[i][k, 2 * k:2 * k + 2], single[f][0])
        assert np.count_nonzero(design.gains[i]) == np.count_nonzero(
            [single[f] for f in flags])
    stability = mjls.ms_stability(platoon_model(3).feedback(design.gains))
    assert stability.stable and stability.abscissa == pytest.approx(design.abscissa)


@pytest.mark.slow
def test_follower_gains_on_the_short_platoon_equal_the_whole_loop():
    # the reduction of the study: the gain to follower k computed on k followers
    design = isolated_design(2)
    loop = platoon_model(2, 3).feedback(design.gains)
    reported = follower_gains(design.gains, 3)
    for k in (1, 2):
        cert = mjls.hinf_norm(loop, input="disturbance", output=gap_output(2, k))
        assert cert.verified
        assert reported[k - 1] == pytest.approx(cert.norm, rel=2e-3)
    # one follower alone is the ACC loop with the ACC gains
    acc_loop = get_scenario(3).system().feedback(pgc_design(Setting.default(get_scenario(1))
                                                            ).gains)
    acc = mjls.hinf_norm(acc_loop, input="disturbance", output=[[-1.0, 0.0]]).norm
    assert reported[0] == pytest.approx(acc, rel=2e-3)


@pytest.mark.slow
def test_centralised_design_is_verified_and_uses_every_flag():
    design = centralised_design(2)
    assert design.information == "all flags"
    loop = platoon_model(2).feedback(design.gains)
    stability = mjls.ms_stability(loop)
    assert stability.stable and stability.abscissa == pytest.approx(design.abscissa)
    assert _prefix_gains(design.gains, 1) is None      # follower 1 reads follower 2's flag
    reported = follower_gains(design.gains, 1)
    for k in (1, 2):
        _check_gain(reported[k - 1], loop, gap_output(2, k))


def _check_gain(reported, loop, output):
    """The reported gain is hinf_norm's certified value, 0 only for an output the leader
    cannot reach (its exact mean response to a disturbance is zero), NaN only if the
    solver fails."""
    if reported == 0.0:
        t = np.linspace(0.0, 5.0, 51)
        d = np.sin(3 * t)[None, :]
        mean = mjls.moment_response(loop, t, np.zeros(loop.nstates), None, d).mean
        assert np.abs(output @ mean).max() < 1e-9
        assert np.abs(mean).max() > 1e-2          # while other states do move
    elif np.isnan(reported):
        with pytest.raises(mjls.InfeasibleError):
            mjls.hinf_norm(loop, input="disturbance", output=output)
    else:
        cert = mjls.hinf_norm(loop, input="disturbance", output=output)
        assert reported == pytest.approx(cert.norm, rel=2e-3)


def test_stationary_rms_two_ways():
    loop = platoon_model(3, 2).feedback(isolated_design(3).gains)
    X = mjls.steady_state_moment(loop)
    for k in (1, 2, 3):
        assert np.sqrt(X[2 * k - 2, 2 * k - 2]) == pytest.approx(
            mjls.h2_norm(loop, gap_output(3, k)), rel=1e-8)


def test_own_flag_design_refuses_an_unknown_criterion():
    with pytest.raises(ValueError, match="criterion"):
        decentralised_design(2, "LQR")


def _own_flag_cost(gains, K):
    """Root of the stationary E|gap errors|^2 + E|CONTROL_WEIGHT K_i C_i x|^2 under the
    measurement noise, from the per-mode second moments of the platoon loop (independent of
    the tuner's cost code)."""
    plant = platoon_model(K, DESIGN_SCENARIO)
    X = mjls.steady_state_moment(plant.feedback(gains), per_mode=True)
    Cz = gap_errors(K)
    gap = np.einsum("ab,ibc,ac->", Cz, X, Cz)
    U = CONTROL_WEIGHT * np.asarray(gains) @ plant.stacked.C
    control = np.einsum("iab,ibc,iac->", U, X, U)
    return float(np.sqrt(gap + control))


def _assert_own_flag_structure(gains, K):
    factors = platoon_chain(K, LOW_MISDETECTION).factors
    for i, row in enumerate(factors):
        mask = np.zeros(gains.shape[1:], dtype=bool)
        for k, (rows, cols) in enumerate(blocks(K)):
            mask[np.ix_(rows, cols)] = True
            same_flag = np.flatnonzero(factors[:, k] == row[k])
            block = gains[i][np.ix_(rows, cols)]
            for j in same_flag:      # block k depends on follower k's flag only
                assert np.array_equal(gains[j][np.ix_(rows, cols)], block)
        assert not np.any(gains[i][~mask])           # block-diagonal
    # and it does depend on the flag: the misdetected gain ignores the blind gap channel
    assert np.any(gains[0] != gains[-1])


def _check_own_flag(K, criterion):
    design = decentralised_design(K, criterion)
    _assert_own_flag_structure(design.gains, K)
    stability = mjls.ms_stability(platoon_model(K, DESIGN_SCENARIO).feedback(design.gains))
    assert stability.stable and stability.abscissa == pytest.approx(design.abscissa)
    return design


def test_own_flag_pgc_like_design_two_followers():
    K = 2
    design = _check_own_flag(K, "PGC")
    # the decay-rate constraint of the paper's PGC design holds
    assert design.abscissa <= -PGC_GAMMAS[0]
    isolated = isolated_design(K)
    assert _own_flag_cost(design.gains, K) <= _own_flag_cost(isolated.gains, K)
    # more information: the full mode-dependent gain tuned on the same criterion from the
    # own-flag gains does at least as well (the centralised PGC design has another
    # criterion, so only its decay rate is comparable)
    full = mjls.tune(platoon_model(K, DESIGN_SCENARIO), decay=PGC_GAMMAS[0],
                     output=gap_errors(K), control_weight=CONTROL_WEIGHT * np.eye(K),
                     initial=design.gains, restarts=0)
    assert _own_flag_cost(np.stack(full.gains), K) <= _own_flag_cost(design.gains, K) * (1 + 1e-9)
    assert full.norm == pytest.approx(_own_flag_cost(np.stack(full.gains), K), rel=1e-6)
    assert centralised_design(K).abscissa <= -PGC_GAMMAS[0]


def test_own_flag_pgc_like_design_three_followers():
    design = _check_own_flag(3, "PGC")
    assert design.abscissa <= -PGC_GAMMAS[0]
    assert _own_flag_cost(design.gains, 3) < _own_flag_cost(isolated_design(3).gains, 3)


def test_own_flag_hinf_design_one_follower():
    design = _check_own_flag(1, "Hinf")
    # the study's certified gain of it is hinf_norm's on its loop
    loop = platoon_model(1, DESIGN_SCENARIO).feedback(design.gains)
    _check_gain(follower_gains(design.gains, DESIGN_SCENARIO)[0], loop, gap_output(1, 1))


@pytest.mark.slow
def test_own_flag_hinf_design_two_followers():
    # its polish used to end in a numerical failure of one trial point's norm
    design = _check_own_flag(2, "Hinf")
    gains = follower_gains(design.gains, DESIGN_SCENARIO)
    assert np.all(np.isfinite(gains)) and np.all(gains > 0)


def test_string_stability_verdict():
    assert string_stable([1.0, 1.0, 0.9]) and not string_stable([1.0, 1.01])
    assert not string_stable([1.0, np.inf])


# -- the study -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_study():
    return run_study([2], [2, 3], n_paths=400, horizon=3.0, seed=5, designs=FAST)


@pytest.mark.slow
def test_monte_carlo_within_its_standard_error_of_the_exact_moments(small_study):
    for run in small_study.runs:
        if not run.linear:
            continue
        se = run.std / np.sqrt(small_study.n_paths)
        z = np.abs(run.mean - run.exact_mean)[:, 1:] / se[:, 1:]
        assert np.max(z) < 4.5, (run.design, run.scenario, np.max(z))
        # the standard deviation within 15 % (about 4 standard errors of it at 400 paths)
        ratio = run.std[:, 1:] / run.exact_std[:, 1:]
        assert np.all(np.abs(ratio - 1) < 0.15), (run.design, ratio.min(), ratio.max())


@pytest.mark.slow
def test_reported_numbers_recomputed_on_the_loop(small_study):
    for run in small_study.runs:
        if not run.linear:
            assert np.all(np.isnan(run.l2_gain)) and run.string_stable is None
            continue
        loop = platoon_model(2, run.scenario).feedback(
            small_study.designs[2, run.design].gains)
        stability = mjls.ms_stability(loop)
        assert stability.stable == run.stable
        assert stability.abscissa == pytest.approx(run.abscissa)
        for k in (1, 2):
            _check_gain(run.l2_gain[k - 1], loop, gap_output(2, k))
        if np.any(np.isnan(run.l2_gain)):
            assert run.string_stable is None and verdict(run).startswith("not certified")
        else:
            assert run.string_stable == string_stable(run.l2_gain)
            assert verdict(run).startswith("string stable" if run.string_stable
                                           else "string unstable")


@pytest.mark.slow
def test_seeded_and_reproducible(small_study):
    again = run_study([2], [2], n_paths=400, horizon=3.0, seed=5, designs=FAST)
    first = small_study.run(2, 2, "IDM")
    np.testing.assert_array_equal(again.run(2, 2, "IDM").mean, first.mean)
    other = run_study([2], [2], n_paths=400, horizon=3.0, seed=6, designs=FAST)
    assert not np.array_equal(other.run(2, 2, "IDM").mean, first.mean)


@pytest.mark.slow
def test_results_do_not_depend_on_jobs(small_study):
    # the pool makes the designs and starts each design's runs as soon as it is made
    pooled = run_study([2], [2, 3], n_paths=400, horizon=3.0, seed=5, designs=FAST, jobs=2)
    assert list(pooled.designs) == list(small_study.designs)
    assert pooled.unavailable == small_study.unavailable
    for run, again in zip(small_study.runs, pooled.runs, strict=True):
        assert (run.design, run.scenario) == (again.design, again.scenario)
        np.testing.assert_array_equal(again.mean, run.mean)
        np.testing.assert_array_equal(again.l2_gain, run.l2_gain)


def test_platoon_idm_with_one_follower_is_the_acc_idm():
    idm = PlatoonIDM(0.05, platoon_chain(1, LOW_MISDETECTION).factors)
    acc = IDMController(0.05, initial_speed=1.0, initial_gap=10.0)
    idm.reset(3)
    acc.reset(3)
    rng = np.random.default_rng(0)
    for step in range(5):
        y, modes = rng.standard_normal((3, 2)), rng.integers(0, 2, 3)
        np.testing.assert_array_equal(idm(0.05 * step, y, modes), acc(0.05 * step, y, modes))


# -- the command line ------------------------------------------------------------------------
def _error(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    return err.getvalue().splitlines()[-1]


@pytest.mark.parametrize(("argv", "message"), [
    (["--vehicles", "0"], "argument --vehicles: must be within 1..8, got 0"),
    (["--vehicles", "3,x"], "argument --vehicles: expected platoon sizes"),
    (["--paths", "0"], "argument --paths: must be within 1..1000000, got 0"),
    (["--paths", "100000"], "argument --paths: 100000 paths x 401 samples"),
    (["--seed", "-1"], "argument --seed: must be within"),
    (["--jobs", "0"], "argument --jobs: must be within 1..256"),
    (["--scenario", "4"], "argument --scenario: invalid choice"),
    (["--out", ""], "argument --out: must name a folder"),
])
def test_command_line_arguments_are_checked(argv, message):
    assert message in _error(argv)


def test_command_line_refuses_a_file_as_output(tmp_path):
    file = tmp_path / "f"
    file.write_text("x")
    assert "is a file, not a folder" in _error(["--out", str(file)])


# -- documentation -----------------------------------------------------------------------------
PLATOON_MODULES = ["mjls.platoon", "mjls.platoon.designs", "mjls.platoon.baseline",
                   "mjls.platoon.study", "mjls.platoon.report", "mjls.platoon.figures"]


@pytest.mark.parametrize("module", PLATOON_MODULES)
def test_platoon_public_names_are_documented(module):
    mod = importlib.import_module(module)
    text = (pathlib.Path(__file__).parents[1] / "docs" / "api" / "platoon.rst").read_text()
    listed = set(re.findall(r"^   (\w+)$", text, flags=re.M))
    for name in mod.__all__:
        obj = getattr(mod, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert name in listed, f"{module}.{name} is missing from docs/api/platoon.rst"
            assert "Examples\n" in inspect.getdoc(obj), f"{module}.{name} has no Examples"
        else:
            assert f"``{name}``" in text, f"constant {module}.{name} is not named"


def test_lower_value_falls_back_to_dense_gramians_where_gmres_fails(monkeypatch):
    """Past GRAMIAN_DENSE_LIMIT the lower value's Gramians are GMRES solves, which near the
    worst-case loop's stability boundary may not converge (the own-flag PGC loop with four
    followers, 1024 unknowns, under the high misdetection rate): without an exact Gramian
    no excitation is evaluated and the bracket cannot close.  Here every matrix-free
    Gramian of a loop with less than half the given loop's mean-square margin fails: the
    dense fallback certifies the same norm, and without it hinf_norm raises."""
    import mjls.hinf
    from mjls._lyapunov import perron_bracket

    loop = platoon_model(2, 3).feedback(isolated_design(2).gains)
    kwargs = dict(input="disturbance", output=gap_output(2, 2))
    reference = mjls.hinf_norm(loop, **kwargs)
    solve, first = mjls.hinf._matrix_free, []

    def failing(A, Q, discrete, R, Z=None):
        # the first solve is of the given loop (time-scaled; the ratio below is not)
        estimate = perron_bracket(A, Q, discrete, True)[0]
        first.append(first[0] if first else estimate)
        return None if estimate > 0.5 * first[0] else solve(A, Q, discrete, R, Z)

    monkeypatch.setattr(mjls.hinf, "GRAMIAN_DENSE_LIMIT", 0)
    monkeypatch.setattr(mjls.hinf, "_matrix_free", failing)
    fallback = mjls.hinf_norm(loop, **kwargs)
    assert reference.verified and fallback.verified
    assert fallback.bracket[0] <= reference.norm and reference.bracket[0] <= fallback.norm
    monkeypatch.setattr(mjls.hinf, "GRAMIAN_FALLBACK_LIMIT", 0)
    first.clear()
    with pytest.raises(mjls.SolverError, match="rtol"):
        mjls.hinf_norm(loop, **kwargs)


@pytest.mark.parametrize("K, scenario, sign", [(2, 1, 1.0), (3, 3, 1.0), (3, 3, -0.3),
                                               (2, 3, 0.05)])
def test_cascade_stability_is_that_of_the_whole_loop(K, scenario, sign):
    """The largest of the followers' own abscissae is the whole loop's (mjls.platoon.cascade),
    stable or not: the gains scaled by ``sign`` (negative: unstable followers)."""
    from mjls.platoon.cascade import cascade_stability

    loop = platoon_model(K, scenario).feedback(sign * np.asarray(isolated_design(K).gains))
    fast, full = cascade_stability(loop, scenario), mjls.ms_stability(loop, method="dense")
    assert fast.method == "cascade" and fast.certified and full.certified
    assert fast.stable == full.stable
    assert abs(fast.abscissa - full.abscissa) <= fast.tolerance + full.tolerance + 1e-12


def test_cascade_stability_refuses_loops_without_the_structure():
    from mjls.platoon.cascade import cascade_stability, own_loops

    # the centralised design's gain of follower 2 reads follower 1's flag and states
    gains = np.asarray(isolated_design(2).gains).copy()
    loop = platoon_model(2, 3).feedback(gains)
    assert own_loops(loop, 3) is not None
    assert cascade_stability(loop, 1) is None  # another chain
    coupled = gains.copy()
    coupled[:, 0, 2] = 0.1  # follower 1 reads follower 2's gap
    assert cascade_stability(platoon_model(2, 3).feedback(coupled), 3) is None
    flagged = gains.copy()
    flagged[1, 1, 2] += 0.1  # follower 2's gain depends on follower 1's flag
    assert cascade_stability(platoon_model(2, 3).feedback(flagged), 3) is None
