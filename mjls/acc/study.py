"""The ACC case study: every scenario, every controller, Monte Carlo and exact bands.

:func:`run_study` simulates the controllers of :data:`~mjls.acc.controllers.CONTROLLERS`
in each scenario with :func:`mjls.simulate` (zero-order hold at the perception period,
exact integration between samples), computes the metrics of :mod:`mjls.acc.metrics` and,
for the static-gain controllers, the exact moment bands of the sampled-data loop
(:func:`~mjls.acc.sampled.sampled_moments`).  :func:`write_results` writes the figures,
a CSV and a Markdown report (:mod:`mjls.acc.report`).

Two setups (:data:`SETUPS`)
---------------------------
``robust`` (default)
    Every controller of the registry; white measurement noise of intensity ``D_i D_i^T``
    (:func:`~mjls.acc.model.measurement_covariance`, ``'white'``); IDM and RBC
    dead-reckon the gap through a misdetection.  Stronger baselines than the paper's.
``paper``
    The paper's comparison as its Section 5 describes it: PGC, IDM, RBC and LBC only;
    a per-sample ``N(0, sigma^2)`` measurement error, ``y_k = C_i x_k + D_i xi_k``
    (``'sampled'``); baselines that take the corrupted measurement for the truth
    (perception-unaware: during a misdetection they read the noise-only distance channel
    ``y1 = xi_1`` as the gap error).

Conventions of the study
------------------------
* Horizon 20 s, period h = 0.05 s, 500 paths, the paper's initial condition, the
  perception in the detected mode at t = 0 (:data:`~mjls.acc.model.INITIAL_MODE`).
* Model-based designs (PGC, SSC, LQ) use the low-misdetection model in all three
  scenarios: the designer does not know the weather; scenario 3 tests robustness.
* Engine: by default :func:`mjls.simulate` runs the continuous-time plant under its
  zero-order-hold controller loop.  ``engine='discrete'`` simulates the exact
  discrete-time equivalent of the sampled-data plant instead
  (:func:`~mjls.acc.sampled.sampled_plant`): A, B and E of the ACC model do not switch,
  so its paths at the sample times have the same law (a cross-check, and a fallback
  that needs no matrix exponential per jump of the chain).
* Designs are described in the outputs from the static gains, the learned policy, the
  IDM and rule parameters, and for any other controller from its ``describe()`` method
  if it has one (returning a line of text).
* Common random numbers: within a scenario every controller sees the same mode paths and
  the same noise draws (the same seed), so differences between rows are not sampling
  luck of different paths.
* Parallel runs: the (scenario, controller) jobs are independent.  With ``jobs > 1`` this
  process builds (and designs) each controller once and hands the job to a process pool,
  the longest jobs first, so that the workers simulate while the next designs are
  computed; each job's random numbers depend on the seed and the scenario only, so the
  results are identical to the serial run's (tested).
"""

from __future__ import annotations

import os
import sys as _sys
import time as _time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._chain import sample_on_grid
from .._validation import check_int, check_measurement
from ..moments import ms_stability
from ..simulation import Controller, StaticGain, simulate
from .controllers import CONTROLLERS, plant_for
from .figures import plot_mode_paths, plot_scenario
from .metrics import ACCMetrics, acc_metrics, markdown_table, write_csv
from .model import (
    HIGH_MISDETECTION,
    INITIAL_MODE,
    INITIAL_STATE,
    LOW_MISDETECTION,
    SCENARIOS,
    get_scenario,
)
from .report import describe_designs, metrics_report
from .sampled import (
    SampledMoments,
    mode_gains,
    sampled_closed_loop,
    sampled_moments,
    sampled_plant,
)
from .setting import Setting, time_grid

__all__ = [
    "PAPER_CONTROLLERS",
    "SETUPS",
    "ControllerRun",
    "Setup",
    "StudyResult",
    "default_jobs",
    "run_study",
    "write_results",
]

#: The four controllers of the paper's Figures 2, 3 and 5, in its order.
PAPER_CONTROLLERS = ("PGC", "IDM", "RBC", "LBC")


@dataclass(frozen=True)
class Setup:
    """How a study compares the controllers: measurement model, baselines, controllers.

    Attributes
    ----------
    name : str
    description : str
        One sentence for the report.
    measurement : {'white', 'sampled'}
        Default measurement-noise model.
    dead_reckoning : bool
        Whether IDM and RBC propagate the gap through a misdetection
        (:attr:`~mjls.acc.setting.Setting.dead_reckoning`).
    controllers : tuple of str or None
        Default controllers; None means every controller of the registry.

    Examples
    --------
    >>> from mjls.acc.study import SETUPS
    >>> paper = SETUPS["paper"]
    >>> paper.measurement, paper.dead_reckoning, paper.controllers
    ('sampled', False, ('PGC', 'IDM', 'RBC', 'LBC'))
    >>> SETUPS["robust"].controller_names()[:3]
    ('PGC', 'SSC', 'IDM')
    """

    name: str
    description: str
    measurement: str
    dead_reckoning: bool
    controllers: tuple[str, ...] | None = None

    def controller_names(self) -> tuple[str, ...]:
        """The default controllers, in table order."""
        return tuple(CONTROLLERS) if self.controllers is None else self.controllers


#: The study's setups by name (module docstring).
SETUPS: dict[str, Setup] = {
    "robust": Setup(
        "robust", "every controller; white measurement noise of intensity D D^T; IDM and "
        "RBC dead-reckon the gap through a misdetection", "white", True),
    "paper": Setup(
        "paper", "the paper's four controllers; per-sample N(0, sigma^2) measurement error; "
        "perception-unaware baselines that read the corrupted measurement as the truth",
        "sampled", False, PAPER_CONTROLLERS),
}


@dataclass(frozen=True)
class ControllerRun:
    """One controller in one scenario: bands, metrics and (if linear) exact moments.

    Attributes
    ----------
    scenario : int
    controller : str
    time : ndarray, shape (T,)
    gap_error : (ndarray, ndarray)
        Monte Carlo mean and standard deviation of ``gap - 5`` (m), each (T,).
    relative_speed : (ndarray, ndarray)
        Mean and std of ``v_lead - v_ego`` (m/s).
    accel : (ndarray, ndarray)
        Mean and std of the command (m/s^2).
    metrics : ACCMetrics
    exact : SampledMoments or None
        Exact moments for a static-gain controller, else None.
    gains : tuple of ndarray or None
        The static gains ``K_i`` (``u = K_i y``; true state for the LQ reference).
    abscissa : float or None
        Exact mean-square decay rate per second of the sampled loop (log spectral radius
        over h) for a static-gain controller; negative means mean-square stable.
    limits : (float, float) or None
        The controller's acceleration range, or None if it is not limited.

    Examples
    --------
    The LQ reference is a static gain, so its run carries the exact moments of the
    sampled loop.  Every path starts with a gap error of 5 m (10 m gap):

    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["LQ-ideal"], n_paths=5, horizon=1.0,
    ...                 progress=None)
    >>> run = res.run(1, "LQ-ideal")
    >>> run.time.shape, run.metrics.n_paths
    ((21,), 5)
    >>> mean, std = run.gap_error
    >>> float(mean[0]), float(std[0]), float(-run.exact.state_mean[0, 0])
    (5.0, 0.0, 5.0)
    >>> run.gains[1].round(3), run.abscissa < 0
    (array([[-3.   , -3.873]]), True)
    """

    scenario: int
    controller: str
    time: np.ndarray
    gap_error: tuple[np.ndarray, np.ndarray]
    relative_speed: tuple[np.ndarray, np.ndarray]
    accel: tuple[np.ndarray, np.ndarray]
    metrics: ACCMetrics
    exact: SampledMoments | None = None
    gains: tuple[np.ndarray, ...] | None = None
    abscissa: float | None = None
    limits: tuple[float, float] | None = None


@dataclass
class StudyResult:
    """All runs of a study plus what is needed to report it.

    Attributes
    ----------
    runs : list of ControllerRun
        In scenario order, then controller order.
    mode_paths : dict
        ``'low'``/``'high'`` -> (time, modes) of one sample path of the mode chain.
    designs : dict
        Text lines describing the designs (gains, policy, parameters).
    config : dict
        The arguments of :func:`run_study` (``setup`` and the resolved ``measurement``
        and ``controllers`` included).
    elapsed : float
        Wall-clock seconds.

    Examples
    --------
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1, 3], controllers=["IDM", "RBC"], n_paths=5,
    ...                 horizon=1.0, progress=None)
    >>> [(r.scenario, r.controller) for r in res.runs]
    [(1, 'IDM'), (1, 'RBC'), (3, 'IDM'), (3, 'RBC')]
    >>> res.run(3, "RBC").controller, sorted(res.mode_paths), res.config["n_paths"]
    ('RBC', ['high', 'low'], 5)

    The table has a header, a rule and one row per run:

    >>> len(res.rows()), len(res.table().splitlines())
    (4, 6)
    """

    runs: list[ControllerRun]
    mode_paths: dict[str, tuple[np.ndarray, np.ndarray]]
    designs: dict[str, str]
    config: dict[str, Any]
    elapsed: float = 0.0

    def table(self) -> str:
        """The metrics as a Markdown table."""
        return markdown_table(self.rows(), limits=self.limits())

    def rows(self) -> list[tuple[str, str, ACCMetrics]]:
        """(scenario, controller, metrics) for every run."""
        return [(str(r.scenario), r.controller, r.metrics) for r in self.runs]

    def limits(self) -> dict[str, tuple[float, float] | None]:
        """Controller name -> its acceleration range (None: not limited)."""
        return {r.controller: r.limits for r in self.runs}

    def run(self, scenario: int, controller: str) -> ControllerRun:
        """The run of one controller in one scenario."""
        for r in self.runs:
            if r.scenario == scenario and r.controller == controller:
                return r
        raise KeyError(f"no run for scenario {scenario} and controller {controller!r}")


def _check_choice(values: Sequence[Any] | None, allowed: Sequence[Any], name: str,
                  default: Sequence[Any] | None = None) -> list:
    if values is None:
        return list(allowed if default is None else default)
    chosen = list(values)
    bad = [v for v in chosen if v not in allowed]
    if bad or not chosen:
        raise ValueError(f"{name} must be a non-empty subset of {list(allowed)}, got {chosen}")
    return chosen


def _stderr(message: str) -> None:
    print(message, file=_sys.stderr, flush=True)


@dataclass(frozen=True)
class _Job:
    """One (scenario, controller) simulation with its built controller, picklable."""

    scenario: int
    controller_name: str
    controller: Controller
    plant: Any
    simulated: Any
    time: np.ndarray
    disturbance: np.ndarray
    n_paths: int
    seed: int
    measurement: str


def _make_job(number: int, name: str, setting: Setting, time: np.ndarray, n_paths: int,
              engine: str) -> _Job:
    """Build (and design) the controller of one job, here."""
    controller = CONTROLLERS[name](setting)
    plant = plant_for(controller, setting)
    simulated = (sampled_plant(plant, setting.sample_period, setting.measurement)
                 if engine == "discrete" else plant)
    return _Job(number, name, controller, plant, simulated, time,
                setting.scenario.disturbance(time), n_paths, setting.seed, setting.measurement)


def _run_job(job: _Job) -> tuple[ControllerRun, float]:
    """Simulate one job and summarise it; returns the run and the seconds it took."""
    tick = _time.perf_counter()
    sim = simulate(
        job.simulated, job.time, INITIAL_STATE, INITIAL_MODE, n_paths=job.n_paths,
        rng=np.random.default_rng([job.seed, job.scenario]), disturbance=job.disturbance,
        controller=job.controller, measurement=job.measurement,
    )
    return _summarise(job, sim), _time.perf_counter() - tick


def _resolve(setup: str, controllers: Sequence[str] | None, measurement: str | None
             ) -> tuple[Setup, list[str], str]:
    if not isinstance(setup, str) or setup not in SETUPS:
        raise ValueError(f"setup must be one of {list(SETUPS)}, got {setup!r}")
    chosen = SETUPS[setup]
    names = _check_choice(controllers, list(CONTROLLERS), "controllers",
                          chosen.controller_names())
    measurement = chosen.measurement if measurement is None else measurement
    return chosen, names, check_measurement(measurement)


def run_study(
    *,
    setup: str = "robust",
    scenarios: Sequence[int] | None = None,
    controllers: Sequence[str] | None = None,
    n_paths: int = 500,
    horizon: float = 20.0,
    sample_period: float = 0.05,
    measurement: str | None = None,
    seed: int = 0,
    engine: str = "continuous",
    jobs: int = 1,
    progress: Callable[[str], None] | None = _stderr,
) -> StudyResult:
    """Run the ACC case study.

    Parameters
    ----------
    setup : {'robust', 'paper'}
        The comparison (:data:`SETUPS`, module docstring): its default controllers,
        measurement model and baselines.
    scenarios : sequence of int, optional
        Subset of (1, 2, 3); default all.
    controllers : sequence of str, optional
        Names in :data:`~mjls.acc.controllers.CONTROLLERS`; default the setup's.
    n_paths : int
        Monte Carlo paths per scenario and controller.
    horizon : float
        Length of each run in seconds.
    sample_period : float
        Perception and control period ``h``; ``horizon`` must be a multiple of it.
    measurement : {'white', 'sampled'}, optional
        Measurement-noise model (:func:`~mjls.acc.model.measurement_covariance`);
        default the setup's.
    seed : int
        Seed of everything random (paths and the learned policy).
    engine : {'continuous', 'discrete'}
        Simulate the continuous-time plant (default) or the exact discrete-time
        equivalent of the sampled-data plant (module docstring).
    jobs : int
        Processes that simulate the (scenario, controller) jobs; 1 runs them here, one
        after the other.  The results do not depend on it.
    progress : callable or None
        Called with a line of text after each step (default: print to stderr).

    Returns
    -------
    StudyResult

    Raises
    ------
    ValueError
        For an unknown setup, scenario or controller, a non-positive ``n_paths``,
        ``horizon``, ``sample_period`` or ``jobs``, or a horizon that is not a multiple
        of the period.

    Examples
    --------
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["PGC", "IDM"], n_paths=20,
    ...                 horizon=2.0, progress=None)
    >>> [r.controller for r in res.runs]
    ['PGC', 'IDM']
    >>> res.run(1, "PGC").exact is not None, res.run(1, "IDM").exact is None
    (True, True)

    The paper's setup runs its four controllers on the per-sample measurement error:

    >>> paper = run_study(setup="paper", scenarios=[3], n_paths=5, horizon=1.0,
    ...                   progress=None)
    >>> [r.controller for r in paper.runs], paper.config["measurement"]
    (['PGC', 'IDM', 'RBC', 'LBC'], 'sampled')
    """
    start = _time.perf_counter()
    chosen_setup, chosen, measurement = _resolve(setup, controllers, measurement)
    chosen_scenarios = _check_choice(scenarios, sorted(SCENARIOS), "scenarios")
    n_paths = check_int(n_paths, "n_paths", 1)
    seed = check_int(seed, "seed", 0)
    jobs = check_int(jobs, "jobs", 1)
    if engine not in ("continuous", "discrete"):
        raise ValueError(f"engine must be 'continuous' or 'discrete', got {engine!r}")
    time = time_grid(horizon, sample_period)
    h = float(time[1])
    say = progress if progress is not None else (lambda message: None)
    cache: dict = {}
    specs = []
    for number in chosen_scenarios:
        setting = Setting.default(get_scenario(number), h, measurement=measurement, seed=seed,
                                  cache=cache, dead_reckoning=chosen_setup.dead_reckoning)
        specs += [(number, name, setting) for name in chosen]

    def build(k: int) -> _Job:
        number, name, setting = specs[k]
        return _make_job(number, name, setting, time, n_paths, engine)

    runs, described = _execute(build, [name for _, name, _ in specs], jobs, say)
    mode_paths = _mode_paths(time, seed)
    designs = describe_designs(runs)
    designs.update((k, v) for k, v in described.items() if k not in designs)
    config = dict(setup=chosen_setup.name, setup_description=chosen_setup.description,
                  scenarios=chosen_scenarios, controllers=chosen,
                  n_paths=n_paths, horizon=float(time[-1]), sample_period=h,
                  measurement=measurement, seed=seed, engine=engine, jobs=jobs)
    elapsed = _time.perf_counter() - start
    say(f"study finished in {elapsed:.1f} s")
    return StudyResult(runs, mode_paths, designs, config, elapsed)


def _execute(build: Callable[[int], _Job], names: list[str], jobs: int,
             say: Callable[[str], None]) -> tuple[list[ControllerRun], dict[str, str]]:
    """Build job ``k`` with ``build(k)`` here and run it here (``jobs == 1``) or in a pool.

    With a pool, the jobs are built and submitted longest first (the Kalman MPC needs no
    design), so that the workers simulate while this process designs the next
    controllers.  Returns the runs in job order and controller name -> ``describe()``.
    """
    described: dict[str, str] = {}

    def note(job: _Job) -> _Job:
        describe = getattr(job.controller, "describe", None)
        if callable(describe) and job.controller_name not in described:
            described[job.controller_name] = str(describe())
        return job

    def report(run: ControllerRun, seconds: float) -> ControllerRun:
        m = run.metrics
        say(f"scenario {run.scenario} {run.controller:>9}: {m.n_paths} paths in "
            f"{seconds:5.2f} s, collision rate {m.collision_rate:.3f}, "
            f"RMS gap error {m.rms_gap_error:.3f} m")
        return run

    if jobs == 1 or len(names) == 1:
        return [report(*_run_job(note(build(k)))) for k in range(len(names))], described
    order = sorted(range(len(names)), key=lambda k: -_COSTS.get(names[k], 1.0))
    results: list[ControllerRun | None] = [None] * len(names)
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(names)))
    try:
        futures = {pool.submit(_run_job, note(build(k))): k for k in order}
        for future in as_completed(futures):
            results[futures[future]] = report(*future.result())
    except BaseException:
        # An error or Ctrl-C: drop the queued jobs and return at once.
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    ordered = {n: described[n] for n in dict.fromkeys(names) if n in described}
    return [r for r in results if r is not None], ordered


#: Relative cost of a controller's job, for scheduling only (a QP per decision, a filter).
_COSTS = {"KF-MPC": 10.0, "KF-PGC": 2.0, "KF-LQR": 2.0}


def _summarise(job: _Job, sim: Any) -> ControllerRun:
    t = np.asarray(sim.time)
    x = np.asarray(sim.states)
    u = np.asarray(sim.inputs)
    metrics = acc_metrics(t, x, u)
    e, w, a = -x[:, 0, :], -x[:, 1, :], u[:, 0, :]
    exact = gains = abscissa = None
    controller, plant = job.controller, job.plant
    measurement, disturbance = job.measurement, job.disturbance
    if isinstance(controller, StaticGain):
        h = float(t[1] - t[0])
        gains = tuple(np.asarray(k) for k in mode_gains(plant, controller.gains))
        exact = sampled_moments(plant, gains, t, INITIAL_STATE, INITIAL_MODE, disturbance,
                                measurement=measurement)
        loop = sampled_closed_loop(plant, gains, h, measurement=measurement)
        abscissa = ms_stability(loop).abscissa / h
    limits = getattr(controller, "limits", None) or getattr(controller, "accel_limits", None)
    return ControllerRun(
        job.scenario, job.controller_name, t, (e.mean(0), e.std(0)), (w.mean(0), w.std(0)),
        (a.mean(0), a.std(0)), metrics, exact, gains, abscissa,
        None if limits is None else tuple(float(v) for v in limits),
    )


def _mode_paths(time: np.ndarray, seed: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """One sample path of the mode chain for each generator (paper Figs. 1 and 4)."""
    out = {}
    for k, (label, Q) in enumerate((("low", LOW_MISDETECTION), ("high", HIGH_MISDETECTION))):
        rng = np.random.default_rng([seed, 100 + k])
        out[label] = (time, sample_on_grid(Q, time, INITIAL_MODE, 1, rng)[0])
    return out


def write_results(result: StudyResult, out: str | Path, *, jobs: int = 1) -> list[Path]:
    """Write figures (PNG), ``metrics.csv`` and ``metrics.md`` into ``out``.

    ``scenario<k>.png`` shows the paper's four controllers (its Figures 2, 3 and 5),
    ``scenario<k>_extended.png`` the other controllers of the run (if any), one column
    per controller family with PGC in each;
    ``modes.png`` the mode paths (its Figures 1 and 4).

    Parameters
    ----------
    result : StudyResult
    out : str or Path
        Folder, created if missing.
    jobs : int
        Processes that draw the figures (1: here, one after the other).

    Returns
    -------
    list of Path
        The files written.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from mjls.acc.study import run_study, write_results
    >>> res = run_study(scenarios=[1], controllers=["RBC", "KF-LQR"], n_paths=5, horizon=1.0,
    ...                 progress=None)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     files = write_results(res, Path(tmp) / "acc")
    ...     print(sorted(f.name for f in files), all(f.exists() for f in files))
    ['metrics.csv', 'metrics.md', 'modes.png', 'scenario1.png', 'scenario1_extended.png'] True
    """
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = check_int(jobs, "jobs", 1)
    figures: list[tuple[Callable[..., Path], tuple, dict]] = [
        (plot_mode_paths, (result.mode_paths, folder / "modes.png"), {})]
    for number in result.config["scenarios"]:
        runs = [r for r in result.runs if r.scenario == number]
        paper = [r for r in runs if r.controller in PAPER_CONTROLLERS]
        extended = [r for r in runs if r.controller not in PAPER_CONTROLLERS]
        scenario = get_scenario(number)
        setup = f"setup '{result.config.get('setup', 'robust')}'"
        if paper:
            figures.append((plot_scenario, (paper, scenario, folder / f"scenario{number}.png"),
                            dict(subtitle=setup)))
        if extended:
            pgc = [r for r in runs if r.controller == "PGC"]
            figures.append((plot_scenario, (pgc + extended, scenario,
                                            folder / f"scenario{number}_extended.png"),
                            dict(subtitle=f"{setup}, extended controllers",
                                 by_family=True)))
    if jobs == 1:
        written = [draw(*args, **kwargs) for draw, args, kwargs in figures]
    else:
        import matplotlib.figure  # noqa: F401  (loaded once here, inherited by the workers)

        with ProcessPoolExecutor(max_workers=min(jobs, len(figures))) as pool:
            futures = [pool.submit(draw, *args, **kwargs) for draw, args, kwargs in figures]
            written = [f.result() for f in futures]
    written.append(write_csv(folder / "metrics.csv", result.rows()))
    md = folder / "metrics.md"
    md.write_text(metrics_report(result))
    written.append(md)
    return written


def default_jobs() -> int:
    """Number of cores this process may use (the CLI's default ``--jobs``).

    Examples
    --------
    >>> from mjls.acc.study import default_jobs
    >>> default_jobs() >= 1
    True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on every platform
        return max(1, os.cpu_count() or 1)
