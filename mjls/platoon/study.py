r"""The platoon study: every design in every scenario, exact analysis and Monte Carlo.

For each platoon size K, scenario (the ACC study's: 2 = leader acceleration ``sin t`` with
the low misdetection rate, 3 = the same with the high rate) and design
(:mod:`mjls.platoon.designs`; IDM as the perception-unaware baseline of the ACC study), the
study computes

* exact mean-square stability of the loop on the scenario's platoon (:func:`mjls.ms_stability`,
  or for the own-flag loops the same from the followers' own loops,
  :func:`mjls.platoon.cascade.loop_stability`);
* the mean-square L2 gain from the leader's acceleration to follower k's gap error,
  :func:`mjls.hinf_norm` with the output selecting that gap, for every k: *string stability*
  is that gain non-increasing in k (within the certificate's relative accuracy
  :data:`STRING_RTOL`);
* the stationary RMS gap error of every follower under the measurement noise
  (:func:`mjls.steady_state_moment`, no disturbance);
* Monte Carlo paths of the loop (:func:`mjls.simulate`) with the exact mean and covariance
  (:func:`mjls.moment_response`) beside them, from the initial condition of
  :func:`~mjls.platoon.initial_state`.

The linear loops are simulated in continuous time (``u = K_i y`` with white measurement
noise, exact), IDM under sampled-data control at :data:`SAMPLE_PERIOD` with dead reckoning
through a misdetection, as in the ACC study's robust setup.

The gain to follower k of a loop whose followers 1..k use only their own flags and
measurements (the own-flag designs) is computed on the platoon of the first k followers:
their states do not depend on the later followers', and their chain is the product of the
first k factors, so the two loops have the same input-output map in law.  The centralised
design lets every follower use every flag, so its gains are computed on the whole platoon.
"""

from __future__ import annotations

import math
import multiprocessing
import sys as _sys
import time as _time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from .._threads import blas_threads
from .._validation import check_int, check_option
from ..acc.setting import time_grid
from ..exceptions import InfeasibleError, SolverError
from ..hinf import hinf_norm
from ..model import MarkovJumpSystem
from ..moments import moment_response, steady_state_moment
from ..simulation import simulate
from .baseline import PlatoonIDM
from .cascade import loop_stability
from .designs import (
    CRITERIA,
    PlatoonDesign,
    centralised_design,
    decentralised_design,
    isolated_design,
)
from .model import (
    gap_output,
    initial_mode,
    initial_state,
    platoon_chain,
    platoon_model,
    scenario_of,
)

__all__ = [
    "DEFAULT_SCENARIOS",
    "DEFAULT_VEHICLES",
    "MAX_HINF_VEHICLES",
    "REACH_RTOL",
    "SAMPLE_PERIOD",
    "STRING_RTOL",
    "DesignRun",
    "PlatoonStudy",
    "follower_gains",
    "run_study",
    "string_stable",
    "write_results",
]

#: Platoon sizes of the default run.
DEFAULT_VEHICLES = (3, 4)

#: Scenarios of the default run: ``sin t`` leader, low and high misdetection rate.
DEFAULT_SCENARIOS = (2, 3)

#: Period of the sampled IDM baseline (s), the ACC study's.
SAMPLE_PERIOD = 0.05

#: Relative singular value below which a direction is not reached by the disturbance, and
#: relative size of ``output @ V`` below which an output is out of its reach
#: (:func:`follower_gains`).
REACH_RTOL = 1e-10

#: Largest platoon for which the study runs the H-infinity own-flag design: its polish and
#: certificate are :func:`mjls.hinf_norm` level tests on the whole platoon with the
#: measurement noise as disturbance inputs (n = 2K states, 2K + 1 inputs, 2^K modes).
#: The design took 18 s at K = 3 and 125 s at K = 4 (N n^2 = 1024, dense coupled solves);
#: from K = 5 (3200 unknowns) the level tests are matrix-free GMRES solves near the
#: stability boundary: one norm at K = 6 spent 8 minutes on its upper value alone.
MAX_HINF_VEHICLES = 4

#: Relative slack of the string-stability verdict: the relative accuracy of the certified
#: gains (``mjls.hinf_norm``'s default ``rtol``).
STRING_RTOL = 1e-3


@dataclass(frozen=True, eq=False)
class DesignRun:
    """One design in one scenario: the exact facts and the Monte Carlo summary.

    Attributes
    ----------
    design : str
    vehicles : int
    scenario : int
    linear : bool
        Whether the loop is linear (exact moments exist), False for IDM.
    stable : bool or None
        Exact mean-square stability on the scenario's platoon (None: not linear).
    abscissa : float
        Mean-square abscissa (NaN if not linear).
    l2_gain : ndarray, shape (K,)
        Certified mean-square L2 gain from the leader's acceleration to each follower's gap
        error (inf if unstable, NaN if not linear).
    stationary_rms : ndarray, shape (K,)
        Stationary RMS gap error under the measurement noise (inf / NaN likewise).
    time : ndarray, shape (T,)
    mean, std : ndarray, shape (K, T)
        Monte Carlo mean and standard deviation of every follower's gap error.
    exact_mean, exact_std : ndarray, shape (K, T) or None
        The exact moments of the same quantities (linear loops).
    rms_gap_error, min_gap, collision_rate : ndarray, shape (K,)
        Per follower over the run: RMS gap error over paths and time, smallest gap of any
        path, share of paths whose gap reached 0.
    mode_path : ndarray, shape (T,)
        Joint mode of the first path (for the mode-path figure).
    seconds, cpu_seconds : float
        Wall and process CPU time the analysis took.
    simulation : Any
        The :class:`~mjls.SimulationResult` (kept for the figures; not pickled into
        reports).
    exact : Any
        The :class:`~mjls.MomentResponse` or None.

    Examples
    --------
    >>> from mjls.platoon.study import run_study
    >>> run = run_study([2], [3], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"]).run(2, 3, "IDM")
    >>> run.linear, run.string_stable, run.mean.shape
    (False, None, (2, 21))
    """

    design: str
    vehicles: int
    scenario: int
    linear: bool
    stable: bool | None
    abscissa: float
    l2_gain: np.ndarray
    stationary_rms: np.ndarray
    time: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    exact_mean: np.ndarray | None
    exact_std: np.ndarray | None
    rms_gap_error: np.ndarray
    min_gap: np.ndarray
    collision_rate: np.ndarray
    mode_path: np.ndarray
    seconds: float
    cpu_seconds: float
    simulation: Any = field(repr=False, default=None)
    exact: Any = field(repr=False, default=None)

    @property
    def string_stable(self) -> bool | None:
        """Gain to follower k non-increasing in k (None: nonlinear, or a gain not certified)."""
        if not self.linear or np.any(np.isnan(self.l2_gain)):
            return None
        return string_stable(self.l2_gain)

    @property
    def late_amplitude(self) -> np.ndarray:
        """Peak of the mean gap error's magnitude over the second half of the run, (K,).

        The exact mean for a linear loop, the Monte Carlo mean for IDM: the forced response
        to the leader's acceleration once the initial transient has died out.
        """
        mean = self.exact_mean if self.exact_mean is not None else self.mean
        return np.abs(mean[:, self.time >= self.time[-1] / 2]).max(axis=1)


@dataclass(frozen=True, eq=False)
class PlatoonStudy:
    """All runs of a study and the designs they used.

    Attributes
    ----------
    runs : list of DesignRun
    designs : dict
        ``(K, name) -> PlatoonDesign``.
    unavailable : dict
        ``(K, name) -> reason`` for designs that were not run or failed.
    seed, n_paths, horizon : int, int, float

    Examples
    --------
    >>> from mjls.platoon.study import run_study
    >>> study = run_study([1], [2], n_paths=10, horizon=1.0)
    >>> [run.design for run in study.runs]
    ['isolated PGC', 'centralised PGC', 'decentralised PGC', 'decentralised Hinf', 'IDM']
    """

    runs: list[DesignRun]
    designs: dict
    unavailable: dict
    seed: int
    n_paths: int
    horizon: float

    def run(self, vehicles: int, scenario: int, design: str) -> DesignRun:
        """The run of one design in one scenario."""
        for r in self.runs:
            if (r.vehicles, r.scenario, r.design) == (vehicles, scenario, design):
                return r
        raise KeyError(f"no run of {design!r} with {vehicles} followers in scenario {scenario}")


def string_stable(gains: Any, rtol: float = STRING_RTOL) -> bool:
    """Whether ``gains[k + 1] <= (1 + rtol) gains[k]`` for every k (and all finite).

    Examples
    --------
    >>> from mjls.platoon.study import string_stable
    >>> string_stable([0.9, 0.8, 0.8]), string_stable([0.5, 0.6])
    (True, False)
    """
    g = np.asarray(gains, dtype=float)
    return bool(np.all(np.isfinite(g)) and np.all(g[1:] <= (1.0 + rtol) * g[:-1]))


def _prefix_gains(gains: np.ndarray, k: int) -> np.ndarray | None:
    """Gains of the first k followers' loop if they use only the first k flags and outputs."""
    N, K = gains.shape[0], gains.shape[1]
    per_prefix = gains.reshape(2**k, N // 2**k, K, 2 * K)[:, :, :k, :]
    if np.any(per_prefix[..., 2 * k:]) or np.any(per_prefix != per_prefix[:, :1]):
        return None
    return per_prefix[:, 0, :, :2 * k]


def _reachable(loop: MarkovJumpSystem) -> np.ndarray:
    """Orthonormal basis of the smallest subspace holding every ``E_i`` and invariant under
    every ``A_i``: whatever the mode path, the disturbance moves the state only inside it."""
    A, E = loop.stacked.A, loop.stacked.disturbance
    # singular values below REACH_RTOL (relative) are rounding, not directions
    V = scipy.linalg.orth(np.hstack(list(E)), rcond=REACH_RTOL)
    while V.shape[1] < loop.nstates:
        W = scipy.linalg.orth(np.hstack([V, *(a @ V for a in A)]), rcond=REACH_RTOL)
        if W.shape[1] == V.shape[1]:
            break
        V = W
    return V


def _gain(loop: MarkovJumpSystem, output: np.ndarray, solver: str | None) -> float:
    """Certified upper value of the gain from the disturbance to ``output``, NaN if none.

    An output that the disturbance cannot reach (:func:`_reachable`; the centralised design
    decouples the later followers from the leader) has gain 0 exactly, where the bounded
    real lemma is degenerate.  If the solver fails on another loop, no number is claimed.
    """
    V = _reachable(loop)
    if np.linalg.norm(output @ V) <= REACH_RTOL * np.linalg.norm(output):
        return 0.0
    try:
        return float(hinf_norm(loop, input="disturbance", output=output, solver=solver).norm)
    except (InfeasibleError, SolverError):
        return math.nan


def follower_gains(gains: Any, scenario: Any, *, solver: str | None = None) -> np.ndarray:
    """Mean-square L2 gain from the leader's acceleration to each follower's gap error.

    Parameters
    ----------
    gains : array_like, shape (N, K, 2K)
        Joint-mode gains ``u = K_i y`` of the platoon.
    scenario : int or Scenario
        Whose perception generator the loop has.
    solver : str, optional
        Passed to :func:`mjls.hinf_norm`.

    Returns
    -------
    ndarray, shape (K,)
        The certified upper value of :func:`mjls.hinf_norm` (``inf`` if the loop is not
        mean-square stable).  Followers whose gains depend only on their own and their
        predecessors' flags and measurements are analysed on the shorter platoon (module
        docstring).  A follower whose gap the disturbance cannot reach in any mode path
        (the smallest subspace containing every ``E_i`` and invariant under every ``A_i``
        is orthogonal to its output, to :data:`REACH_RTOL`) has gain 0.  NaN where the
        solver fails to certify a gain.

    Examples
    --------
    >>> from mjls.platoon import isolated_design
    >>> from mjls.platoon.study import follower_gains
    >>> follower_gains(isolated_design(2).gains, 1).round(3)
    array([0.48 , 0.601])
    """
    gains = np.asarray(gains, dtype=float)
    K = gains.shape[1]
    out = np.empty(K)
    for k in range(1, K + 1):
        sub = _prefix_gains(gains, k)
        if sub is not None:
            loop, output = platoon_model(k, scenario).feedback(sub), gap_output(k, k)
        else:
            loop, output = platoon_model(K, scenario).feedback(gains), gap_output(K, k)
        out[k - 1] = _gain(loop, output, solver)
    return out


def _gap_moments(x: np.ndarray) -> np.ndarray:
    """Gap errors ``-x_{1,k}`` from states (..., 2K, T)."""
    return -x[..., 0::2, :]


def _exact_part(loop: MarkovJumpSystem, scenario: Any, t: np.ndarray, K: int, d: np.ndarray):
    stability = loop_stability(loop, scenario)
    rms = np.full(K, np.inf)
    if stability.stable:
        X = steady_state_moment(loop)
        rms = np.sqrt(np.diag(X)[0::2])
    exact = moment_response(loop, t, initial_state(K), initial_mode(K), d)
    return stability, rms, exact


@dataclass(frozen=True)
class _Job:
    vehicles: int
    scenario: int
    name: str
    gains: np.ndarray | None
    n_paths: int
    horizon: float
    seed: int
    index: int


def _run_job(job: _Job) -> DesignRun:
    # the jobs are the parallelism; BLAS threads on small matrices only contend (mjls._threads)
    with blas_threads(1):
        return _analyse(job)


def _analyse(job: _Job) -> DesignRun:
    start = (_time.perf_counter(), _time.process_time())
    K = job.vehicles
    scenario = scenario_of(job.scenario)
    plant = platoon_model(K, scenario)
    t = time_grid(job.horizon, SAMPLE_PERIOD)
    d = scenario.disturbance(t)
    rng = np.random.default_rng([job.seed, K, job.scenario, job.index])
    common = {"n_paths": job.n_paths, "rng": rng, "disturbance": d}
    if job.gains is None:
        chain = platoon_chain(K, scenario.generator)
        controller = PlatoonIDM(SAMPLE_PERIOD, chain.factors)
        sim = simulate(plant, t, initial_state(K), initial_mode(K), controller=controller,
                       **common)
        nan = np.full(K, np.nan)
        facts = dict(linear=False, stable=None, abscissa=math.nan, l2_gain=nan,
                     stationary_rms=nan, exact=None)
    else:
        loop = plant.feedback(job.gains)
        sim = simulate(loop, t, initial_state(K), initial_mode(K), **common)
        stability, rms, exact = _exact_part(loop, scenario, t, K, d)
        l2 = follower_gains(job.gains, scenario) if stability.stable else np.full(K, np.inf)
        facts = dict(linear=True, stable=bool(stability.stable),
                     abscissa=float(stability.abscissa), l2_gain=l2, stationary_rms=rms,
                     exact=exact)
    return _summarise(job, sim, facts, _time.perf_counter() - start[0],
                      _time.process_time() - start[1])


def _summarise(job: _Job, sim: Any, facts: dict, seconds: float, cpu: float) -> DesignRun:
    e = _gap_moments(np.asarray(sim.states))
    gap = 5.0 + e
    exact = facts["exact"]
    ex_mean = ex_std = None
    if exact is not None:
        ex_mean = _gap_moments(exact.mean)
        ex_std = exact.std[0::2]
    return DesignRun(
        job.name, job.vehicles, job.scenario, time=np.asarray(sim.time),
        mean=e.mean(axis=0), std=e.std(axis=0), exact_mean=ex_mean, exact_std=ex_std,
        rms_gap_error=np.sqrt(np.mean(e**2, axis=(0, 2))), min_gap=gap.min(axis=(0, 2)),
        collision_rate=np.mean(np.any(gap <= 0.0, axis=2), axis=0),
        mode_path=np.asarray(sim.modes)[0], seconds=seconds, cpu_seconds=cpu, simulation=sim,
        **facts)


def _makers() -> list:
    makers = [("isolated PGC", isolated_design), ("centralised PGC", centralised_design)]
    return makers + [(f"decentralised {c}", lambda K, c=c: decentralised_design(K, c))
                     for c in CRITERIA]


#: Every linear design of the study, in the order they are run (IDM runs besides).
DESIGN_NAMES = tuple(name for name, _ in _makers())


def _plan(vehicles: Sequence[int], scenarios: Sequence[int], names: Sequence[str]):
    """The designs to make, the runs as (K, scenario, design) and the designs not run."""
    wanted, skipped = [], {}
    for K in vehicles:
        for name in (n for n in DESIGN_NAMES if n in names):
            if name == "decentralised Hinf" and K > MAX_HINF_VEHICLES:
                skipped[K, name] = (f"run for K <= {MAX_HINF_VEHICLES} only: its certificate "
                                    f"is mjls.hinf_norm on the whole platoon")
            else:
                wanted.append((K, name))
    slots = [(K, s, name) for K in vehicles for s in scenarios
             for name in [n for k, n in wanted if k == K] + ["IDM"]]
    return wanted, slots, skipped


def _make(key: tuple[int, str]) -> tuple[PlatoonDesign | str, float]:
    """One design, or the reason it failed, and its wall time (in any process)."""
    K, name = key
    start = _time.perf_counter()
    with blas_threads(1):
        try:
            design: PlatoonDesign | str = dict(_makers())[name](K)
        except (InfeasibleError, SolverError) as err:
            design = str(err).split("\n")[0]
    return design, _time.perf_counter() - start


def _stderr(message: str) -> None:
    print(message, file=_sys.stderr, flush=True)


def run_study(
    vehicles: Sequence[int] = DEFAULT_VEHICLES,
    scenarios: Sequence[int] = DEFAULT_SCENARIOS,
    *,
    n_paths: int = 300,
    horizon: float = 20.0,
    seed: int = 0,
    jobs: int = 1,
    progress: bool = False,
    designs: Sequence[str] | None = None,
) -> PlatoonStudy:
    """Design, verify and analyse every platoon controller (module docstring).

    Parameters
    ----------
    vehicles : sequence of int
        Platoon sizes K.
    scenarios : sequence of int
        ACC scenarios (1, 2, 3).
    n_paths : int
        Monte Carlo paths per run.
    horizon : float
        Simulated time in seconds, a multiple of :data:`SAMPLE_PERIOD`.
    seed : int
        Seed of every random draw.
    jobs : int
        Processes for the designs and runs (1: one after the other; with more, a design's
        runs start as soon as it is made); the results do not depend on it.
    progress : bool
        Write progress lines to standard error.
    designs : sequence of str, optional
        The linear designs to run, names from ``DESIGN_NAMES`` (default all of them;
        the own-flag H-infinity design takes about two minutes at K = 4).  IDM
        runs in any case.

    Returns
    -------
    PlatoonStudy

    Examples
    --------
    >>> from mjls.platoon.study import run_study
    >>> study = run_study([2], [2], n_paths=20, horizon=2.0,
    ...                   designs=["isolated PGC", "centralised PGC"])
    >>> run = study.run(2, 2, "isolated PGC")
    >>> run.stable, run.l2_gain.round(3), run.string_stable
    (True, array([0.48 , 0.601]), False)
    """
    vehicles = [check_int(K, "vehicles", 1, 8) for K in vehicles]
    scenarios = [scenario_of(s).number for s in scenarios]
    n_paths = check_int(n_paths, "n_paths")
    seed = check_int(seed, "seed", 0)
    jobs = check_int(jobs, "jobs")
    time_grid(horizon, SAMPLE_PERIOD)
    say = _stderr if progress else (lambda message: None)
    names = DESIGN_NAMES if designs is None else tuple(designs)
    for name in names:
        check_option(name, "designs", DESIGN_NAMES)
    wanted, slots, skipped = _plan(vehicles, scenarios, names)
    made, runs = _execute(wanted, slots, (n_paths, float(horizon), seed), jobs, say)
    designs, unavailable = {}, {}
    for K in vehicles:
        for name in (n for n in DESIGN_NAMES if n in names):
            found = made.get((K, name), skipped.get((K, name)))
            (designs if isinstance(found, PlatoonDesign) else unavailable)[K, name] = found
    return PlatoonStudy(runs, designs, unavailable, seed, n_paths, float(horizon))


def _execute(wanted: list, slots: list, params: tuple, jobs: int, say):
    """Every design and run; with several jobs a design's runs start as soon as it is made.

    The run of slot k draws its paths from the seed and k alone, so the results do not
    depend on ``jobs``.  Returns the designs (or why they failed) and the runs in slot order.
    """
    made: dict = {}

    def designed(key, design, seconds) -> list[int]:
        made[key] = design
        if isinstance(design, str):
            say(f"K = {key[0]} {key[1]}: failed ({design})")
            return []
        say(f"K = {key[0]} {key[1]}: designed and verified in {seconds:.2f} s")
        return [k for k, (K, _, name) in enumerate(slots) if (K, name) == key]

    def job(k: int) -> _Job:
        K, s, name = slots[k]
        gains = None if name == "IDM" else made[K, name].gains
        return _Job(K, s, name, gains, *params, k)

    def report(run: DesignRun) -> DesignRun:
        say(f"K = {run.vehicles} scenario {run.scenario} {run.design:>16}: "
            f"{run.seconds:6.2f} s ({run.cpu_seconds:6.2f} s CPU), "
            f"L2 gains {np.round(run.l2_gain, 3)}")
        return run

    baseline = [k for k, slot in enumerate(slots) if slot[2] == "IDM"]
    if jobs == 1:
        ready = [k for key in wanted for k in designed(key, *_make(key))]
        return made, [report(_run_job(job(k))) for k in sorted(ready + baseline)]
    # spawned, not forked: a fork inherits the SDP solver's thread pool and its locks, and
    # the child's first solve waits on them for ever.  The slowest designs (H-infinity, the
    # largest platoons) go first, so that the pool is not left waiting for them.
    first = sorted(wanted, key=lambda key: (key[1] != "decentralised Hinf", -key[0]))
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(slots) + len(wanted)),
                             mp_context=context) as pool:
        pending = {pool.submit(_make, key): key for key in first}
        futures = {k: pool.submit(_run_job, job(k)) for k in baseline}
        for done in as_completed(pending):
            for k in designed(pending[done], *done.result()):
                futures[k] = pool.submit(_run_job, job(k))
        return made, [report(futures[k].result()) for k in sorted(futures)]


def write_results(study: PlatoonStudy, out: str | Path) -> list[Path]:
    """Write the figures (PNG), ``metrics.csv`` and ``metrics.md`` into ``out``.

    Examples
    --------
    >>> import tempfile
    >>> from mjls.platoon.study import run_study, write_results
    >>> study = run_study([1], [2], n_paths=10, horizon=1.0)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     names = sorted(p.name for p in write_results(study, tmp))
    >>> [name for name in names if name.startswith("gaps")]  # doctest: +NORMALIZE_WHITESPACE
    ['gaps_K1_s2_IDM.png', 'gaps_K1_s2_centralised_PGC.png',
     'gaps_K1_s2_decentralised_Hinf.png', 'gaps_K1_s2_decentralised_PGC.png',
     'gaps_K1_s2_isolated_PGC.png']
    """
    from .figures import plot_gain_profile, plot_gap_bands, plot_platoon_modes
    from .report import metrics_markdown, write_metrics_csv

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for run in study.runs:
        slug = run.design.replace(" ", "_")
        files.append(plot_gap_bands(run, folder / f"gaps_K{run.vehicles}_s{run.scenario}_"
                                                   f"{slug}.png"))
    for K in sorted({r.vehicles for r in study.runs}):
        for s in sorted({r.scenario for r in study.runs}):
            first = next(r for r in study.runs if (r.vehicles, r.scenario) == (K, s))
            files.append(plot_platoon_modes(first, folder / f"modes_K{K}_s{s}.png"))
        for what in ("l2_gain", "stationary_rms"):
            files.append(plot_gain_profile(study, K, what, folder / f"{what}_K{K}.png"))
    files.append(write_metrics_csv(study, folder / "metrics.csv"))
    md = folder / "metrics.md"
    md.write_text(metrics_markdown(study), encoding="utf-8")
    files.append(md)
    return files
