r"""ACC with a wrong mode flag: the detection error sweep.

The paper's PGC design switches its gain on the perception's flag "leader detected".  Here
the flag reaches the controller through a symmetric detector (:meth:`mjls.Detector.symmetric`)
that reports the wrong mode with probability :math:`\epsilon`; the wrong flag is drawn
afresh at every mode jump and at rate :data:`REFRESH_RATE` in between, so
:math:`P(\text{flag} \ne \text{mode}) = \epsilon` at all times and a wrong flag lasts at
most :math:`1/\text{REFRESH\_RATE}` on average.  At :math:`\epsilon = 0.5` the flag carries
no information on the mode.  Four controllers are compared at each :math:`\epsilon`:

``nominal PGC``
    The paper's mode-dependent PGC gains (gamma_bar = (0.8, 0.1, 1)), indexed by the flag.
``detector-based``
    Gains :math:`K_0, K_1` designed for the detector.  The LMIs of Proposition 3 on the
    joint chain (:func:`mjls.detector_pgc_synthesis`) are tried first and their verdict
    is reported: for the ACC they are infeasible as soon as :math:`\epsilon > 0`, since a
    cluster holding both the detected mode (:math:`C_1 = I`) and the misdetected one
    (:math:`C_0 = \operatorname{diag}(0, 1)`) forces a diagonal :math:`S`, which cannot
    certify the double integrator (the condition is only sufficient).  The gains used
    are then, at every :math:`\epsilon` alike (so the rows compare detectors, not
    objectives), the gains minimising the exact stationary :math:`E|x|^2` of the joint
    loop driven by the sensor noise *and* by the leader's acceleration taken as white
    noise of intensity :data:`LEADER_ACCEL_INTENSITY` (:func:`mjls.steady_state_moment`;
    Nelder-Mead started at the nominal gains, each candidate checked by
    :func:`mjls.ms_stability`).  Without the leader term the optimum would be the zero
    gain: the sensor noise alone rewards not acting.
``mode-independent``
    One gain for both modes, the same two-step design with one detector output
    (:meth:`mjls.Detector.mode_independent`), started at the detected-mode PGC gain.
``IMM``
    The flag is ignored: an IMM filter bank (:class:`mjls.IMMStateFeedback`) estimates
    the state and the mode from the measurements, and the detected-mode PGC gain acts on
    the estimate.  It does not depend on :math:`\epsilon`.

The designs use the low-misdetection model (the designer does not know the weather); the
exact numbers and the Monte Carlo use the scenario's plant.

Exact numbers (the three static-gain loops are MJLSs on the joint chain): the mean-square
decay rate (minus the abscissa of :func:`mjls.ms_stability`) and the stationary
:math:`E|x|^2` under the sensor noise alone (the paper's figure, 0.545 for the nominal
design with a perfect flag) and with the white leader acceleration added.  Monte Carlo
(all four, the scenario's leader, :func:`mjls.simulate` with the sampled controller of
period ``h``): the share of paths that collide (``gap <= 0`` at a sample time), the 1 %
quantile over paths of the smallest gap, and the RMS gap error over paths and time.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.optimize

from ..detector import Detector, DetectorGain, detector_feedback, detector_pgc_synthesis
from ..exceptions import InfeasibleError, SolverError
from ..imm import IMMStateFeedback
from ..lmi import pgc_synthesis
from ..model import MarkovJumpSystem
from ..moments import ms_stability, steady_state_moment
from ..simulation import simulate
from .figures import collision_axis
from .model import INITIAL_MODE, INITIAL_STATE, acc_system, collided, gap, get_scenario
from .setting import PGC_GAMMAS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["EPSILONS", "REFRESH_RATE", "DetectorSweep", "detector_sweep"]

#: Detection error probabilities swept: from a perfect flag to a flag with no information.
EPSILONS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5)

#: Rate (1/s) at which the detector redraws its flag between mode jumps.
REFRESH_RATE = 2.0

#: Intensity of the white noise the IMM takes the leader's acceleration for (m^2/s^3).
LEADER_ACCEL_INTENSITY = 1.0

CONTROLLERS = ("nominal PGC", "detector-based", "mode-independent", "IMM")


@dataclass(frozen=True)
class DetectorSweep:
    """Result of :func:`detector_sweep`.

    Attributes
    ----------
    rows : list of dict
        One row per (epsilon, controller): ``epsilon, controller, design, gains,
        decay_rate, stationary, stationary_leader, collision_rate, min_gap,
        rms_gap_error`` (NaN where the loop is not linear).
    n_paths : int
    scenario : int
    refresh_rate : float
    elapsed : float
        Wall-clock seconds.

    Examples
    --------
    >>> from mjls.acc.detector_study import detector_sweep
    >>> sweep = detector_sweep([0.0], n_paths=4, imm=False, horizon=1.0)
    >>> [row["controller"] for row in sweep.rows]
    ['nominal PGC', 'detector-based', 'mode-independent']
    """

    rows: list
    n_paths: int
    scenario: int
    refresh_rate: float
    elapsed: float

    def table(self) -> str:
        """The sweep as a Markdown table.

        Examples
        --------
        >>> from mjls.acc.detector_study import detector_sweep
        >>> print(detector_sweep([0.0], n_paths=4, imm=False, horizon=1.0).table()
        ...       .splitlines()[0])
        | epsilon | controller | design | MS decay rate [1/s] | E[x'x] noise | E[x'x] +leader | ...
        """
        head = ("| epsilon | controller | design | MS decay rate [1/s] | E[x'x] noise | "
                "E[x'x] +leader | collisions | min gap p1 [m] | RMS gap error [m] |")
        lines = [head, "|" + "---|" * 9]
        for r in self.rows:
            lines.append(
                f"| {r['epsilon']:.2f} | {r['controller']} | {r['design']} | "
                f"{_fmt(r['decay_rate'], '.3f')} | {_fmt(r['stationary'], '.3f')} | "
                f"{_fmt(r['stationary_leader'], '.3f')} | "
                f"{r['collision_rate']:.1%} | {r['min_gap']:.2f} | "
                f"{r['rms_gap_error']:.3f} |")
        return "\n".join(lines)

    def plot(self, fig: Any = None) -> Figure:
        """Stationary E|x|^2, RMS gap error and collision rate against epsilon.

        Examples
        --------
        >>> from mjls.acc.detector_study import detector_sweep
        >>> fig = detector_sweep([0.0, 0.5], n_paths=4, imm=False, horizon=1.0).plot()
        >>> len(fig.axes)
        3
        """
        import matplotlib.pyplot as plt

        fig = fig or plt.figure(figsize=(11, 3.4), layout="constrained")
        axes = fig.subplots(1, 3)
        keys = [("stationary_leader", "exact stationary E|x|^2 (noise + leader)"),
                ("rms_gap_error", "RMS gap error (m), Monte Carlo"),
                ("collision_rate", "share of paths with a collision, Monte Carlo")]
        for name in dict.fromkeys(r["controller"] for r in self.rows):
            rows = [r for r in self.rows if r["controller"] == name]
            eps = [r["epsilon"] for r in rows]
            for ax, (key, _) in zip(axes, keys, strict=True):
                ax.plot(eps, [r[key] for r in rows], marker="o", label=name)
        for ax, (_, title) in zip(axes, keys, strict=True):
            ax.set_xlabel("detection error probability epsilon")
            ax.set_title(title, fontsize=10)
        collision_axis(axes[2], [r["collision_rate"] for r in self.rows], self.n_paths)
        axes[1].set_ylabel("m")
        axes[0].legend(fontsize=8)
        return fig


def _fmt(value: float, spec: str) -> str:
    return "n/a" if not np.isfinite(value) else format(value, spec)


def _with_leader_noise(sys: MarkovJumpSystem) -> MarkovJumpSystem:
    """The ACC model with the leader's acceleration as white process noise."""
    return MarkovJumpSystem(sys.A, sys.B, sys.C, sys.generator, noise=sys.noise,
                            process_noise=np.sqrt(LEADER_ACCEL_INTENSITY)
                            * sys.stacked.disturbance, mode_names=sys.mode_names)


def _stationary(sys: MarkovJumpSystem, det: Detector, gains: np.ndarray) -> float:
    cl = detector_feedback(sys, det, gains)
    if not ms_stability(cl).stable:
        return np.inf
    return float(np.trace(steady_state_moment(cl)))


def _exact(plant: MarkovJumpSystem, leader_plant: MarkovJumpSystem, det: Detector,
           gains: np.ndarray) -> dict:
    """Decay rate and stationary E|x|^2 (noise alone, with the leader) of the joint loop.

    The two plants differ in their process noise only, so one stability test serves both.
    """
    verdict = ms_stability(detector_feedback(plant, det, gains))
    if not verdict.stable:
        return dict(decay_rate=-verdict.abscissa, stationary=np.inf, stationary_leader=np.inf)
    return dict(decay_rate=-verdict.abscissa,
                stationary=float(np.trace(steady_state_moment(
                    detector_feedback(plant, det, gains)))),
                stationary_leader=float(np.trace(steady_state_moment(
                    detector_feedback(leader_plant, det, gains)))))


def _row(name: str, how: str, gains: np.ndarray, exact: dict, mc: tuple) -> dict:
    return dict(controller=name, design=how, gains=[np.round(k, 3).tolist() for k in gains],
                **exact, collision_rate=mc[0], rms_gap_error=mc[1], min_gap=mc[2])


def _lmi_verdict(sys: MarkovJumpSystem, det: Detector) -> str:
    try:
        detector_pgc_synthesis(sys, det, *PGC_GAMMAS)
    except InfeasibleError:
        return "infeasible"
    except SolverError:
        return "not solved"
    return "feasible"


def _design(sys: MarkovJumpSystem, det: Detector, start: np.ndarray) -> tuple[np.ndarray, str]:
    """The exact-moment optimum from ``start``, and the joint-chain LMI's verdict."""
    shape, noisy = start.shape, _with_leader_noise(sys)

    def cost(theta: np.ndarray) -> float:
        return _stationary(noisy, det, theta.reshape(shape))

    opt = scipy.optimize.minimize(cost, start.ravel(), method="Nelder-Mead",
                                  options={"xatol": 1e-4, "fatol": 1e-7, "maxiter": 4000})
    if not np.isfinite(opt.fun):
        raise InfeasibleError("no mean-square stabilising gains found for the detector",
                              status="search_failed")
    return opt.x.reshape(shape), f"exact-moment search (LMI: {_lmi_verdict(sys, det)})"


def _monte_carlo(plant, controller, t, d, n_paths, seed) -> tuple[float, float]:
    sim = simulate(plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=n_paths, rng=seed,
                   disturbance=d, controller=controller)
    x1 = sim.states[:, 0, :]
    return (float(np.mean(np.any(collided(x1), axis=1))), float(np.sqrt(np.mean(x1**2))),
            float(np.quantile(gap(x1).min(axis=1), 0.01)))


def detector_sweep(
    epsilons: Sequence[float] = EPSILONS,
    *,
    scenario: int = 2,
    n_paths: int = 500,
    refresh_rate: float = REFRESH_RATE,
    horizon: float = 10.0,
    sample_period: float = 0.05,
    seed: int = 0,
    imm: bool = True,
) -> DetectorSweep:
    """Sweep the flag's error probability for the four controllers (module docstring).

    Parameters
    ----------
    epsilons : sequence of float
        Detection error probabilities in [0, 0.5].
    scenario : int
        The paper's scenario (1, 2 or 3) for the Monte Carlo: its generator and leader.
    n_paths : int
        Monte Carlo paths per controller and epsilon (the same seed for all).
    refresh_rate : float
        The detector's redraw rate between mode jumps (1/s).
    horizon : float
        Simulated time (s).
    sample_period : float
        Perception and control period ``h`` (s).
    seed : int
        Seed of every Monte Carlo run.
    imm : bool
        Include the IMM controller (a Python loop over paths: the slow one).

    Returns
    -------
    DetectorSweep

    Examples
    --------
    >>> from mjls.acc.detector_study import detector_sweep
    >>> sweep = detector_sweep([0.0], n_paths=4, imm=False, horizon=1.0)
    >>> sweep.rows[1]["design"]
    'exact-moment search (LMI: feasible)'
    """
    start = time.perf_counter()
    setting = get_scenario(scenario)
    plant = setting.system()
    design_plant = acc_system()
    h = sample_period
    t = h * np.arange(round(horizon / h) + 1)
    d = setting.disturbance(t)
    nominal = np.stack(pgc_synthesis(design_plant, *PGC_GAMMAS).gains)
    leader_plant = _with_leader_noise(plant)
    # the mode-independent and IMM loops do not depend on epsilon: evaluated once
    mi_det = Detector.mode_independent(2)
    mi_gains, mi_how = _design(design_plant, mi_det, nominal[1:2])
    mi_row = _row("mode-independent", mi_how, mi_gains,
                  _exact(plant, leader_plant, mi_det, mi_gains),
                  _monte_carlo(plant, DetectorGain(mi_det, mi_gains, h), t, d, n_paths, seed))
    imm_row = None
    if imm:
        ctrl = IMMStateFeedback(_with_leader_noise(design_plant), nominal[1], h,
                                initial_state=INITIAL_STATE)
        imm_row = _row("IMM", "IMM estimate, detected-mode PGC gain, flag unused",
                       nominal[1:2], dict(decay_rate=np.nan, stationary=np.nan,
                                          stationary_leader=np.nan),
                       _monte_carlo(plant, ctrl, t, d, n_paths, seed))
    rows = []
    for eps in epsilons:
        det = Detector.symmetric(2, float(eps), refresh_rate)
        det_gains, det_how = _design(design_plant, det, nominal)
        for name, gains, how in (("nominal PGC", nominal, "mode-dependent PGC"),
                                 ("detector-based", det_gains, det_how)):
            mc = _monte_carlo(plant, DetectorGain(det, gains, h), t, d, n_paths, seed)
            rows.append(dict(epsilon=float(eps), **_row(
                name, how, gains, _exact(plant, leader_plant, det, gains), mc)))
        rows += [dict(epsilon=float(eps), **row) for row in (mi_row, imm_row) if row]
    return DetectorSweep(rows=rows, n_paths=int(n_paths), scenario=int(scenario),
                         refresh_rate=float(refresh_rate),
                         elapsed=time.perf_counter() - start)
