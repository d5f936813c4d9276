"""Perception error models from data: logs, estimators, intervals and robust designs.

Statistical tolerances are derived from the sample sizes in each test (stated next to the
assertion); every random thing is seeded.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from conftest import requires

import mjls

Q_LOW = np.array([[-4.0, 4.0], [0.5, -0.5]])
ACC = dict(
    A=[[0, 1], [0, 0]], B=[[0], [1]], C=[np.diag([0.0, 1.0]), np.eye(2)],
    noise=[np.eye(2), np.diag([0.05, 0.5])], mode_names=["misdetected", "detected"],
)
PGC_GAINS = [[[0, -2.52]], [[-2.61, -1.76]]]


def acc(Q=Q_LOW) -> mjls.MarkovJumpSystem:
    return mjls.MarkovJumpSystem(generator=Q, **ACC)


def chain(Q) -> mjls.MarkovJumpSystem:
    """A system that is only its mode chain (for simulating mode sequences)."""
    return mjls.MarkovJumpSystem(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), Q)


def sampled_logs(Q, duration: float, h: float, n: int, seed: int) -> list[mjls.PerceptionLog]:
    res = mjls.simulate(chain(Q), np.arange(round(duration / h)) * h, [0.0], None,
                        n_paths=n, rng=seed)
    return [mjls.PerceptionLog(res.time, res.modes[k]) for k in range(n)]


def off_diagonal(Q) -> np.ndarray:
    Q = np.asarray(Q)
    return Q[~np.eye(Q.shape[0], dtype=bool)]


def covers(fit, Q) -> np.ndarray:
    q = off_diagonal(Q)
    return (off_diagonal(fit.lower) <= q) & (q <= off_diagonal(fit.upper))


# -- the log format --------------------------------------------------------------------


@pytest.fixture
def controlled_log() -> mjls.PerceptionLog:
    ctrl = mjls.StaticGain(PGC_GAINS, sample_period=0.05)
    res = mjls.simulate(acc(), np.arange(200) * 0.05, [-5, -4], 1, rng=7, controller=ctrl)
    return mjls.PerceptionLog.from_simulation(res)


def test_csv_round_trip(tmp_path, controlled_log):
    path = tmp_path / "log.csv"
    controlled_log.to_csv(path)
    header = path.read_text().splitlines()[0]
    assert header == "time,mode,y[0],y[1],x[0],x[1]"
    back = mjls.load_log(path, measurement=["y[0]", "y[1]"], truth=["x[0]", "x[1]"],
                         mode_names=["misdetected", "detected"])
    for name in ("time", "mode", "measurement", "truth"):
        np.testing.assert_array_equal(getattr(back, name), getattr(controlled_log, name))
    assert back.mode_names == ("misdetected", "detected")
    assert back.dt == pytest.approx(0.05)


def test_from_simulation_without_controller_has_no_measurement():
    res = mjls.simulate(acc().feedback(PGC_GAINS), np.arange(50) * 0.1, [-5, -4], 1, rng=0)
    log = mjls.PerceptionLog.from_simulation(res)
    assert log.measurement is None
    np.testing.assert_array_equal(log.truth, res.states[0])
    with pytest.raises(ValueError, match=r"path must be an integer in 0\.\.0"):
        mjls.PerceptionLog.from_simulation(res, path=1)


def write(tmp_path, text: str):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "kwargs", "message"),
    [
        ("time,mode\n0,0\n1,1\n", {"measurement": ["d"]},
         r"bad.csv: missing column\(s\) 'd'; the header has 'time', 'mode'"),
        ("time,mode,d\n0,0,1\n0.2,1,1\n0.1,1,1\n", {"measurement": ["d"]},
         r"time must be strictly increasing: line 4 \(t = 0.1\) does not come after line 3"),
        ("time,mode,d\n0,0,1\n0.1,1,nan\n", {"measurement": ["d"]},
         r"line 3, column 'd': nan is not allowed \(NaN or infinite\)"),
        ("time,mode,d\n0,0,1\n0.1,1,\n", {"measurement": ["d"]},
         r"line 3, column 'd': empty cell"),
        ("time,mode,d\n0,0,1\n0.1,1,far\n", {"measurement": ["d"]},
         r"line 3, column 'd': 'far' is not a number"),
        ("time,mode\n0,seen\n0.1,gone\n", {"mode_names": ["lost", "seen"]},
         r"line 3, column 'mode': unknown mode label 'gone'; expected one of 'lost', 'seen'"),
        ("time,mode\n0,1\n0.1,1.5\n", {},
         r"line 3, column 'mode': mode label '1.5' is not a non-negative integer"),
        ("time,mode\n0,1\n0.1\n", {}, r"line 3: expected 2 fields like the header, got 1"),
        ("time,mode\n0,1\n", {}, r"a log needs at least 2 data rows, got 1"),
        ("", {}, r"the file is empty"),
        ("time,mode,time\n0,1,0\n1,1,1\n", {}, r"duplicated column name\(s\) \['time'\]"),
    ],
)
def test_bad_csv_gives_clear_errors(tmp_path, text, kwargs, message):
    with pytest.raises(ValueError, match=message):
        mjls.load_log(write(tmp_path, text), **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"time": [0, 1, 1], "mode": [0, 1, 0]},
         r"time must be strictly increasing: index 2 \(t = 1\) does not come after index 1"),
        ({"time": [0, np.nan], "mode": [0, 1]}, r"time must be finite, got nan at index 1"),
        ({"time": [0, 1], "mode": [0, 2], "mode_names": ["a", "b"]},
         r"mode must be below the number of modes 2 .* got 2 at index 1"),
        ({"time": [0, 1], "mode": [0, -1]}, r"mode must be >= 0, got -1 at index 1"),
        ({"time": [0, 1], "mode": [0.5, 1]}, r"mode must hold integer mode indices"),
        ({"time": [0, 1], "mode": [0, 1, 1]}, r"mode must have shape \(2,\) like time"),
        ({"time": [0, 1], "mode": [0, 1], "measurement": [1, 2]},
         r"measurement must be a 2-D array"),
        ({"time": [0, 1], "mode": [0, 1], "truth": [[1, 2, 3]]},
         r"truth must have shape \(signals, 2\)"),
        ({"time": [0, 1], "mode": [0, 1], "truth": [[1, np.inf]]},
         r"truth must have finite entries"),
    ],
)
def test_bad_arrays_give_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mjls.PerceptionLog(**kwargs)


def test_fits_reject_logs_they_cannot_use():
    irregular = mjls.PerceptionLog([0.0, 0.1, 0.3, 0.4], [0, 1, 0, 1])
    assert irregular.dt is None
    with pytest.raises(ValueError, match=r"observation='sampled' needs a uniformly sampled log"):
        mjls.fit_generator(irregular)
    stuck = mjls.PerceptionLog([0.0, 1.0, 2.0], [1, 1, 0])
    with pytest.raises(ValueError, match=r"never occupies mode 0 \('0'\) before its last row"):
        mjls.fit_generator(stuck, observation="continuous")
    with pytest.raises(ValueError, match=r"log.truth is None"):
        mjls.fit_noise(mjls.PerceptionLog([0.0, 1.0], [0, 1], measurement=[[1, 2]]), 1)
    log = mjls.PerceptionLog([0.0, 1.0], [0, 1])
    with pytest.raises(ValueError, match="observation must be 'sampled' or 'continuous'"):
        mjls.fit_generator(log, observation="exact")
    with pytest.raises(ValueError, match=r"confidence must lie in \(0, 1\), got 95"):
        mjls.fit_generator(log, confidence=95)
    with pytest.raises(ValueError, match="n_boot must be an integer >= 20"):
        mjls.fit_generator(log, interval="bootstrap", n_boot=5)


def test_coarse_sampling_is_reported():
    # Strict alternation (p01 = p10 = 1) cannot come from any 2-state generator, whose
    # p01 + p10 = 1 - exp(-(q01 + q10) h) < 1: the likelihood pushes the rates to infinity.
    modes = np.arange(100) % 2
    with pytest.raises(ValueError, match=r"sampled too coarsely to identify"):
        mjls.fit_generator(mjls.PerceptionLog(np.arange(100.0), modes))


# -- simulated event logs --------------------------------------------------------------


@pytest.mark.slow
def test_simulated_jumps_follow_the_generator():
    log = mjls.simulate_jumps(acc(), 20_000.0, initial_mode=0, rng=11)
    hold = np.diff(log.time)[:-1]
    left = log.mode[:-2]
    # Holding times in mode i are exponential with rate -q_ii (Kolmogorov-Smirnov; the
    # level 1e-3 makes a false alarm rare and a wrong rate, e.g. 10 % off with ~2000
    # holding times, certain to fail).
    for i, rate in enumerate(-np.diag(Q_LOW)):
        assert scipy.stats.kstest(hold[left == i], "expon", args=(0, 1 / rate)).pvalue > 1e-3
    # Occupation fraction of mode 0 -> pi_0 = 1/9; its standard error for a two-state chain
    # is sqrt(2 pi_0 pi_1 / ((q01 + q10) T)) = 0.0015.
    share = np.sum(np.diff(log.time)[log.mode[:-1] == 0]) / log.duration
    assert abs(share - 1 / 9) < 4 * np.sqrt(2 * (1 / 9) * (8 / 9) / (4.5 * 20_000))
    again = mjls.simulate_jumps(acc(), 20_000.0, initial_mode=0, rng=11)
    np.testing.assert_array_equal(again.time, log.time)


# -- the generator ---------------------------------------------------------------------


def test_continuous_estimate_is_counts_over_holding_times():
    # Mode 0 for 1 s + 0.5 s, mode 1 for 2 s + 2.5 s; jumps 0->1 twice, 1->0 once.
    log = mjls.PerceptionLog([0, 1, 3, 3.5, 6], [0, 1, 0, 1, 1])
    fit = mjls.fit_generator(log, observation="continuous")
    np.testing.assert_allclose(fit.generator, [[-2 / 1.5, 2 / 1.5], [1 / 4.5, -1 / 4.5]])
    np.testing.assert_allclose(fit.exposure, [1.5, 4.5])
    np.testing.assert_array_equal(fit.counts, [[0, 2], [1, 0]])
    # Observed information: var(q_ij) = N_ij / T_i^2; log-scale interval exp(+-z/sqrt(N)).
    z = scipy.stats.norm.ppf(0.975)
    assert fit.stderr[0, 1] == pytest.approx(np.sqrt(2) / 1.5)
    assert fit.upper[0, 1] == pytest.approx(2 / 1.5 * np.exp(z / np.sqrt(2)))
    assert fit.loglik == pytest.approx(2 * np.log(2 / 1.5) - 2 + np.log(1 / 4.5) - 1)


def test_sampled_estimate_is_the_matrix_logarithm_when_embeddable():
    # For two modes the MLE over all stochastic matrices is the empirical one; when its
    # logarithm is a generator, that generator is the constrained MLE.
    (log,) = sampled_logs(Q_LOW, 400.0, 0.05, 1, seed=3)
    fit = mjls.fit_generator(log)
    P = fit.counts / fit.counts.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(fit.generator, scipy.linalg.logm(P).real / 0.05, rtol=1e-6)


@pytest.mark.slow
def test_sampled_estimate_maximises_the_likelihood_for_three_modes():
    Q = np.array([[-3.0, 1.0, 2.0], [0.5, -1.0, 0.5], [1.0, 2.0, -3.0]])
    (log,) = sampled_logs(Q, 1000.0, 0.2, 1, seed=5)
    fit = mjls.fit_generator(log)
    counts = fit.counts

    def loglik(G):
        return np.sum(counts * np.log(scipy.linalg.expm(G * 0.2)))

    assert loglik(fit.generator) == pytest.approx(fit.loglik, rel=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(20):
        bumped = fit.generator * np.exp(0.01 * rng.standard_normal((3, 3)))
        np.fill_diagonal(bumped, 0)
        np.fill_diagonal(bumped, -bumped.sum(axis=1))
        assert loglik(bumped) < fit.loglik
    assert covers(fit, Q).all()


def test_sampled_fit_tends_to_the_continuous_fit_as_h_shrinks():
    # Same path: the two estimates differ only through sojourns shorter than h (expected
    # number about 220 sojourns x 4 h = 1 at h = 1 ms, each moving a rate by ~1/220) and
    # holding times rounded to the grid, so they agree to ~1 %; their common sampling
    # error is ~7 %.
    events = mjls.simulate_jumps(acc(), 500.0, initial_mode=1, rng=2)
    t = np.arange(0, 500, 0.001)
    sampled = mjls.PerceptionLog(t, events.mode[np.searchsorted(events.time, t, "right") - 1])
    exact = mjls.fit_generator(events, observation="continuous")
    fit = mjls.fit_generator(sampled)
    np.testing.assert_allclose(off_diagonal(fit.generator), off_diagonal(exact.generator),
                               rtol=0.02)
    assert off_diagonal(exact.stderr / exact.generator).min() > 0.05


def relative_error(fit) -> float:
    return float(np.sqrt(np.mean((off_diagonal(fit.generator) / off_diagonal(Q_LOW) - 1) ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("observation", ["continuous", "sampled"])
def test_error_shrinks_as_one_over_sqrt_duration(observation):
    # For Q_LOW both rates have E[N_ij] = 4T/9 jumps, so the squared relative error is about
    # (9/4T) chi2_2 / 2 per log.  Averaged over S = 20 seeds, log(RMS error) has standard
    # deviation 0.5/sqrt(S) = 0.11; over 4 durations a factor 4 apart the fitted slope has
    # standard error 0.11 / sqrt(sum (log T - mean)^2) = 0.036.  The tolerance 0.15 is four
    # standard errors (sampling at h = 0.1 s loses a little information, not the rate).
    durations = 100.0 * 4.0 ** np.arange(4)
    rms = []
    for k, T in enumerate(durations):
        if observation == "continuous":
            logs = [mjls.simulate_jumps(acc(), T, rng=100 * k + s) for s in range(20)]
        else:
            logs = sampled_logs(Q_LOW, T, 0.1, 20, seed=k)
        errors = [relative_error(mjls.fit_generator(log, observation=observation))
                  for log in logs]
        rms.append(np.sqrt(np.mean(np.square(errors))))
    slope = np.polyfit(np.log(durations), np.log(rms), 1)[0]
    assert abs(slope + 0.5) < 0.15, slope
    # and the level matches the information: RMS ~ sqrt(9 / (4 T)) within sampling noise
    assert 0.6 < rms[-1] / np.sqrt(9 / (4 * durations[-1])) < 1.6


@pytest.mark.slow
@pytest.mark.parametrize(("observation", "n_logs"), [("continuous", 300), ("sampled", 200)])
def test_interval_coverage(observation, n_logs):
    # Each log contributes two 95 % intervals (about 90 jumps each); with 2 n_logs
    # intervals the empirical coverage of a correct procedure has standard deviation at most
    # sqrt(0.95 * 0.05 / 400) = 0.011, so 0.9 and 0.99 are >= 3.6 standard deviations away.
    if observation == "continuous":
        logs = [mjls.simulate_jumps(acc(), 200.0, rng=s) for s in range(n_logs)]
    else:
        logs = sampled_logs(Q_LOW, 200.0, 0.05, n_logs, seed=1)
    hits = np.array([covers(mjls.fit_generator(log, observation=observation), Q_LOW)
                     for log in logs])
    coverage = hits.mean()
    assert 0.9 <= coverage <= 0.99, coverage
    # The simultaneous (Bonferroni) box holds both rates at once in >= 95 % of logs, up to
    # 3 standard deviations of the empirical rate (0.95 +- 3 * 0.0126 for 300 logs).
    if observation == "continuous":
        joint = np.mean([covers(mjls.fit_generator(log, observation=observation,
                                                   simultaneous=True), Q_LOW).all()
                         for log in logs])
        assert joint >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / n_logs), joint


@pytest.mark.slow
def test_bootstrap_agrees_with_the_information():
    # Two independent uncertainty estimates of the same estimator.  With B replicates the
    # bootstrap standard deviation has relative error ~ 1/sqrt(2B): 3.5 % for B = 400
    # (tolerance 15 %) and 9 % for B = 60 (tolerance 30 %).
    events = mjls.simulate_jumps(acc(), 300.0, initial_mode=1, rng=4)
    fisher = mjls.fit_generator(events, observation="continuous")
    boot = mjls.fit_generator(events, observation="continuous", interval="bootstrap",
                              n_boot=400, rng=0)
    np.testing.assert_allclose(off_diagonal(boot.stderr), off_diagonal(fisher.stderr),
                               rtol=0.15)
    (log,) = sampled_logs(Q_LOW, 300.0, 0.05, 1, seed=4)
    fisher = mjls.fit_generator(log)
    boot = mjls.fit_generator(log, interval="bootstrap", n_boot=60, rng=0)
    np.testing.assert_allclose(off_diagonal(boot.stderr), off_diagonal(fisher.stderr),
                               rtol=0.3)
    again = mjls.fit_generator(log, interval="bootstrap", n_boot=60, rng=0)
    np.testing.assert_array_equal(again.upper, boot.upper)
    np.testing.assert_array_equal(boot.generator, fisher.generator)


@pytest.mark.slow
def test_rates_never_observed():
    Q = np.array([[-1.0, 1.0, 0.0], [0.5, -1.0, 0.5], [0.0, 1.0, -1.0]])
    sys = mjls.MarkovJumpSystem(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), Q)
    events = mjls.simulate_jumps(sys, 500.0, rng=6)
    fit = mjls.fit_generator(events, observation="continuous")
    assert fit.generator[0, 2] == 0 and fit.generator[2, 0] == 0
    # the exact Poisson bound for zero events in the exposure T_0
    assert fit.upper[0, 2] == pytest.approx(-np.log(0.025) / fit.exposure[0])
    # Sampled, a pair 0 -> 2 needs two jumps within one sample (probability about
    # q01 q12 h^2 / 2 = 6e-4 per sample in mode 0), so the estimate is 0 or tiny.
    (log,) = sampled_logs(Q, 500.0, 0.05, 1, seed=6)
    fit = mjls.fit_generator(log)
    if fit.counts[0, 2] == 0:
        assert fit.generator[0, 2] == 0 and fit.lower[0, 2] == 0
    assert fit.generator[0, 2] < 0.1 and fit.generator[2, 0] < 0.1
    positive = off_diagonal(Q) > 0
    assert covers(fit, Q)[positive].all()


def test_simultaneous_widens_each_interval():
    events = mjls.simulate_jumps(acc(), 300.0, rng=8)
    single = mjls.fit_generator(events, observation="continuous")
    joint = mjls.fit_generator(events, observation="continuous", simultaneous=True)
    assert joint.confidence == pytest.approx(1 - 0.05 / 2)
    assert np.all(off_diagonal(joint.lower) < off_diagonal(single.lower))
    assert np.all(off_diagonal(joint.upper) > off_diagonal(single.upper))
    # the diagonal carries the bounds implied by the row sums
    assert joint.lower[0, 0] == pytest.approx(-joint.upper[0, 1])


# -- the noise -------------------------------------------------------------------------


def white_noise_log(h: float, T: float, seed: int, substeps: int = 20) -> mjls.PerceptionLog:
    """A sampled log whose noise is white noise averaged over each sample, built from a
    fine Wiener path (independently of the simulator)."""
    rng = np.random.default_rng(seed)
    events = mjls.simulate_jumps(acc(), T, initial_mode=1, rng=rng)
    t = np.arange(round(T / h)) * h
    mode = events.mode[np.searchsorted(events.time, t, "right") - 1]
    x = np.vstack([np.sin(t), np.cos(0.3 * t)])
    dw = rng.normal(0.0, np.sqrt(h / substeps), (t.size, substeps, 2)).sum(axis=1)
    sysm = acc()
    y = np.einsum("kpn,nk->pk", sysm._C[mode], x) + np.einsum("kpq,kq->pk", sysm._D[mode],
                                                               dw) / h
    return mjls.PerceptionLog(t, mode, y, x, mode_names=sysm.mode_names)


TRUE_INTENSITY = np.array([np.ones(2), np.array([0.05, 0.5]) ** 2])


def test_fit_noise_recovers_intensities():
    log = white_noise_log(0.02, 600.0, seed=1)
    fit = mjls.fit_noise(log, acc().C)
    # relative error of each diagonal estimate ~ sqrt(2 / n_i): 4 standard errors
    rel = np.abs(np.diagonal(fit.intensity, axis1=1, axis2=2) / TRUE_INTENSITY - 1)
    assert np.all(rel < 4 * np.sqrt(2 / fit.nsamples)[:, None])
    # channels are independent: the cross intensity is zero within 4 standard errors
    cross = fit.intensity[:, 0, 1]
    assert np.all(np.abs(cross) < 4 * np.sqrt(
        fit.intensity[:, 0, 0] * fit.intensity[:, 1, 1] / fit.nsamples))
    np.testing.assert_allclose(fit.noise @ fit.noise, fit.intensity, atol=1e-14)
    assert fit.dt == pytest.approx(0.02)
    independent = mjls.fit_noise(log, acc().C, diagonal=True)
    np.testing.assert_array_equal(independent.intensity,
                                  fit.intensity * np.eye(2))
    np.testing.assert_allclose(independent.noise,
                               np.sqrt(independent.intensity), atol=1e-15)


def test_noise_intensity_does_not_depend_on_the_sample_period():
    # Per-sample variance is intensity / h: a 10x faster sensor is 10x noisier per sample,
    # with the same intensity.  Each log estimate has relative standard error sqrt(2 / n),
    # so the log-ratio of the two has standard error sqrt(2 / n_fast + 2 / n_slow).
    fast = mjls.fit_noise(white_noise_log(0.01, 300.0, seed=2), acc().C)
    slow = mjls.fit_noise(white_noise_log(0.1, 3000.0, seed=3), acc().C)
    ratio = np.log(np.diagonal(fast.intensity, axis1=1, axis2=2)
                   / np.diagonal(slow.intensity, axis1=1, axis2=2))
    se = np.sqrt(2 / fast.nsamples + 2 / slow.nsamples)[:, None]
    assert np.all(np.abs(ratio) < 4 * se)
    per_sample = [np.var(log.measurement[1][log.mode == 1] - log.truth[1][log.mode == 1])
                  for log in (white_noise_log(0.01, 100.0, seed=4),
                              white_noise_log(0.1, 1000.0, seed=4))]
    assert per_sample[0] / per_sample[1] == pytest.approx(10, rel=0.15)


@pytest.mark.slow
def test_noise_interval_coverage():
    # The chi-square interval is exact: over 100 logs x 4 intensities the empirical coverage
    # of the 95 % intervals has standard deviation 0.011.
    hits = [(f.lower < TRUE_INTENSITY) & (TRUE_INTENSITY < f.upper)
            for f in (mjls.fit_noise(white_noise_log(0.05, 60.0, seed=s), acc().C)
                      for s in range(100))]
    assert abs(np.mean(hits) - 0.95) < 3.5 * np.sqrt(0.95 * 0.05 / 400)


def test_fit_noise_on_the_monte_carlo_engine(controlled_log):
    # The simulator's measurement (white noise averaged over the period) gives the same
    # intensities: a cross-check of two implementations of the noise convention.
    ctrl = mjls.StaticGain(PGC_GAINS, sample_period=0.05)
    res = mjls.simulate(acc(), np.arange(4000) * 0.05, [-5, -4], 1, rng=9, controller=ctrl)
    fit = mjls.fit_noise(mjls.PerceptionLog.from_simulation(res), acc().C)
    rel = np.abs(np.diagonal(fit.intensity, axis1=1, axis2=2) / TRUE_INTENSITY - 1)
    assert np.all(rel < 4 * np.sqrt(2 / fit.nsamples)[:, None])
    with pytest.raises(ValueError, match=r"C must have shape \(2, 2\)"):
        mjls.fit_noise(controlled_log, np.eye(3))
    only_detected = mjls.PerceptionLog(controlled_log.time, np.ones(200, int),
                                       controlled_log.measurement, controlled_log.truth,
                                       mode_names=["misdetected", "detected"])
    with pytest.raises(ValueError, match=r"no samples in mode 0 \('misdetected'\)"):
        mjls.fit_noise(only_detected, acc().C)


# -- boxes of generators ---------------------------------------------------------------


def test_box_vertices_and_samples():
    box = mjls.GeneratorBox([[0, 3, 1], [0.4, 0, 0], [1, 2, 0]],
                            [[0, 5, 1], [0.6, 0, 0.2], [1.5, 2, 0]])
    assert box.uncertain == ((0, 1), (1, 0), (1, 2), (2, 0))
    vertices = box.vertices()
    assert len(vertices) == box.nvertices == 16
    corners = {tuple(off_diagonal(Q)) for Q in vertices}
    assert len(corners) == 16
    for Q in vertices:
        mjls.MarkovJumpSystem(0, 0, 1, Q)  # a valid generator
        assert box.contains(Q)
    # by row: every corner of every row's box appears (rows have 1, 2, 1 uncertain rates)
    rows = box.vertices(by_row=True)
    assert len(rows) == 4
    for i in range(3):
        assert {tuple(Q[i]) for Q in rows} == {tuple(Q[i]) for Q in vertices}
    samples = box.sample(200, rng=0)
    assert all(box.contains(Q) for Q in samples)
    np.testing.assert_allclose(samples.sum(axis=2), 0, atol=1e-12)
    assert box.contains([[-6, 5, 1], [0.5, -0.5, 0], [1, 2, -3]])
    assert not box.contains([[-6.5, 5, 1.5], [0.5, -0.5, 0], [1, 2, -3]])  # q_02 fixed at 1
    assert not box.contains([[-6, 5, 1], [0.5, -0.6, 0], [1, 2, -3]])  # row sum


def test_box_rejects_bad_bounds():
    with pytest.raises(ValueError, match=r"upper\[0, 1\] = 2 < lower\[0, 1\] = 3"):
        mjls.GeneratorBox([[0, 3], [1, 0]], [[0, 2], [1, 0]])
    with pytest.raises(ValueError, match="non-negative off-diagonal rates"):
        mjls.GeneratorBox([[0, -1], [1, 0]], [[0, 2], [1, 0]])
    with pytest.raises(ValueError, match="nominal must be an 2 x 2 generator inside"):
        mjls.GeneratorBox([[0, 3], [1, 0]], [[0, 4], [1, 0]], nominal=[[-5, 5], [1, -1]])
    big = mjls.GeneratorBox(np.zeros((5, 5)), np.ones((5, 5)))
    with pytest.raises(ValueError, match=r"2 \*\* 20 vertices .* use by_row=True"):
        big.vertices()
    assert len(big.vertices(by_row=True)) == 16


# -- designs that survive a wrong generator --------------------------------------------


def certified_rate(gains, P, Q) -> float:
    """Largest rho with Qcal_i <= -rho P_i for all modes (Proposition 1 with given P)."""
    cl = acc().feedback(gains)
    rates = []
    for i in range(2):
        Acl = cl.A[i]
        Qcal = Acl.T @ P[i] + P[i] @ Acl + sum(Q[i, j] * P[j] for j in range(2))
        rates.append(scipy.linalg.eigvalsh(-Qcal, P[i])[0])
    return min(rates)


@pytest.fixture(scope="module")
def acc_box() -> mjls.GeneratorBox:
    """The 95 % box of five minutes of detector flags."""
    events = mjls.simulate_jumps(acc(), 300.0, initial_mode=1, rng=21)
    return mjls.generator_box(mjls.fit_generator(events, observation="continuous",
                                                 simultaneous=True))


@pytest.fixture(scope="module")
def robust_designs(acc_box) -> dict[str, mjls.SynthesisResult]:
    design = acc().with_generator(acc_box.nominal)
    # The row-paired set lists each distinct row of the box once; the four corners repeat
    # each row twice (mode i's LMI involves only row i of Q).
    return {
        "rows": mjls.pgc_synthesis(design, 0.8, 0.1, 1.0,
                                   generators=acc_box.vertices(by_row=True)),
        "corners": mjls.pgc_synthesis(design, 0.8, 0.1, 1.0, generators=acc_box.vertices()),
    }


@requires("cvxpy")
@pytest.mark.parametrize("vertices", ["rows", "corners"])
def test_robust_pgc_holds_over_the_box(acc_box, robust_designs, vertices):
    robust = robust_designs[vertices]
    interior = acc_box.sample(100, rng=1)
    for Q in (*acc_box.vertices(), *interior):
        # the exact test, and the common certificate itself (the vertex argument):
        # Qcal_i <= -gamma1_bar P_i with the one P = S^-1 at every generator of the box
        assert mjls.ms_stability(robust.closed_loop.with_generator(Q)).abscissa < 0
        assert certified_rate(robust.gains, robust.P, Q) >= 0.8 * (1 - 1e-6)


@requires("cvxpy")
def test_row_paired_vertices_impose_the_same_constraints(robust_designs):
    # Same feasible set, hence the same optimal gamma4 (to the interior-point accuracy).
    assert robust_designs["rows"].gamma4 == pytest.approx(robust_designs["corners"].gamma4,
                                                          rel=1e-6)
    assert len(robust_designs["rows"].generators) < len(robust_designs["corners"].generators)


@requires("cvxpy")
def test_nominal_design_loses_its_guarantee_in_the_box(acc_box):
    # Shows the test above can fail: the design made for the estimate alone certifies its
    # decay rate 0.8 at the estimate but not at every corner of the box.
    nominal = mjls.pgc_synthesis(acc().with_generator(acc_box.nominal), 0.8, 0.1, 1.0)
    assert certified_rate(nominal.gains, nominal.P, acc_box.nominal) >= 0.8 * (1 - 1e-6)
    assert min(certified_rate(nominal.gains, nominal.P, Q) for Q in acc_box.vertices()) < 0.8


@requires("cvxpy")
def test_robust_ssc_holds_over_the_box():
    # from rare to frequent misdetection: the paper's two generators are both inside
    box = mjls.GeneratorBox([[0, 2], [0.2, 0]], [[0, 8], [3, 0]])
    robust = mjls.ssc_synthesis(acc().with_generator(box.nominal),
                                generators=box.vertices(by_row=True))
    for Q in (*box.vertices(), *box.sample(100, rng=2)):
        assert mjls.ms_stability(robust.closed_loop.with_generator(Q)).abscissa < 0
        assert certified_rate(robust.gains, robust.P, Q) > 0


def test_results_print_short():
    sys = mjls.MarkovJumpSystem(0, 0, 1, [[-4, 4], [0.5, -0.5]])
    log = mjls.simulate_jumps(sys, 2000.0, rng=0)
    fit = mjls.fit_generator(log, observation="continuous")
    noisy = mjls.PerceptionLog(np.arange(4000) * 0.1, np.arange(4000) % 2,
                               measurement=np.ones((1, 4000)), truth=np.zeros((1, 4000)))
    noise = mjls.fit_noise(noisy, [[1.0]])
    box = mjls.generator_box(fit)
    for obj, title in ((log, "PerceptionLog:"), (fit, "GeneratorFit:"), (noise, "NoiseFit:"),
                       (box, "GeneratorBox:"), (noisy, "PerceptionLog:")):
        text, page = repr(obj), obj._repr_html_()
        assert text.startswith(title) and len(text) < 600, text
        assert page.startswith("<div>") and len(page) < 3000
    assert f"{len(log)} rows" in repr(log) and "event times" in repr(log)
    assert "sampled every 0.1 s" in repr(noisy)
