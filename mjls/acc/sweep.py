"""PGC against the Kalman-filter controllers as misdetections become more frequent.

:func:`misdetection_sweep` runs the study's controllers (the registry
:data:`~mjls.acc.controllers.CONTROLLERS`) on the ACC plant for a range of misdetection
rates, with the study's conventions (initial condition, designs on the low-misdetection
model, common random numbers across controllers), and reports the closed-loop metrics
together with what the mode-aware Kalman filter claims and achieves.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import check_positive
from ..estimation import BatchKalmanFilter
from ..simulation import simulate
from .controllers import CONTROLLERS, Setting, kf_lqr
from .figures import collision_axis
from .kalman import KalmanController
from .metrics import acc_metrics
from .model import INITIAL_MODE, INITIAL_STATE, Scenario
from .setting import time_grid

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["SWEEP_CONTROLLERS", "SweepResult", "misdetection_sweep"]


#: Controllers compared in :func:`misdetection_sweep` by default.
SWEEP_CONTROLLERS = ("PGC", "KF-PGC", "KF-LQR", "KF-MPC")


@dataclass(frozen=True)
class SweepResult:
    """Closed-loop metrics against the recovery rate of a misdetection.

    Attributes
    ----------
    q10 : ndarray, shape (K,)
        Misdetection rates: the generator entry from mode 1 (detected) to mode 0
        (misdetected) of ``[[-q01, q01], [q10, -q10]]``.
    q01 : float
    controllers : tuple of str
    rms_gap_error : dict of str to ndarray (K,)
        Steady RMS gap error (last half of the run, :mod:`mjls.acc.metrics`), m.
    collision_rate : dict of str to ndarray (K,)
        Share of paths whose gap reaches 0.
    rms_jerk : dict of str to ndarray (K,)
        RMS jerk of the command, m/s^3.
    filter_cov : ndarray, shape (K, 2, 2)
        Mean over paths and the last half of the run of the filter's error covariance
        ``P_{k|k}`` (it depends on the mode path only, not on the controller).
    error_cov : ndarray, shape (K, 2, 2)
        Mean of ``e e^T`` for the actual estimation error ``e = x - x_hat`` of the
        ``KF-LQR`` run, same window: what the filter achieves against the sinusoidal
        leader it models as white noise.
    misdetected_share : ndarray, shape (K,)
        Stationary probability of the misdetected mode, ``q10 / (q01 + q10)``.
    n_paths : int

    Examples
    --------
    A one-rate sweep of ``KF-LQR`` on a few short paths (the study uses hundreds):

    >>> import numpy as np
    >>> from matplotlib.figure import Figure
    >>> from mjls.acc.sweep import misdetection_sweep
    >>> res = misdetection_sweep([2.0], controllers=["KF-LQR"], n_paths=5, horizon=1.0)
    >>> res.q10, res.misdetected_share.round(3)
    (array([2.]), array([0.333]))
    >>> res.rms_gap_error["KF-LQR"].shape, res.filter_cov.shape
    ((1,), (1, 2, 2))

    The filter's standard deviations end below the prior's 1 m and 1 m/s; the table has a
    header, a rule and one row per rate; :meth:`plot` draws three panels:

    >>> bool((np.sqrt(res.filter_cov[0].diagonal()) < 1.0).all())
    True
    >>> len(res.table().splitlines())
    3
    >>> len(res.plot(Figure(figsize=(11, 3.4))).axes)
    3
    """

    q10: np.ndarray
    q01: float
    controllers: tuple[str, ...]
    rms_gap_error: dict[str, np.ndarray]
    collision_rate: dict[str, np.ndarray]
    rms_jerk: dict[str, np.ndarray]
    filter_cov: np.ndarray
    error_cov: np.ndarray
    misdetected_share: np.ndarray
    n_paths: int

    def table(self) -> str:
        """Markdown table: one row per rate, RMS gap error and collision rate per controller,
        and the filter's distance and speed standard deviations (claimed and actual)."""
        head = ["q10", "P(misdet.)"]
        head += [f"RMS gap err {c} [m]" for c in self.controllers]
        head += [f"collisions {c}" for c in self.controllers]
        head += ["filter std dist [m]", "actual std dist [m]", "filter std speed [m/s]",
                 "actual std speed [m/s]"]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for k, q in enumerate(self.q10):
            cells = [f"{q:g}", f"{self.misdetected_share[k]:.3f}"]
            cells += [f"{self.rms_gap_error[c][k]:.3f}" for c in self.controllers]
            cells += [f"{self.collision_rate[c][k]:.3f}" for c in self.controllers]
            P, E = self.filter_cov[k], self.error_cov[k]
            cells += [f"{np.sqrt(P[0, 0]):.3f}", f"{np.sqrt(E[0, 0]):.3f}",
                      f"{np.sqrt(P[1, 1]):.3f}", f"{np.sqrt(E[1, 1]):.3f}"]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def plot(self, fig: Any = None) -> Figure:
        """Three panels against ``q10``: RMS gap error, collision rate, filter std.

        Returns
        -------
        matplotlib.figure.Figure
        """
        import matplotlib.pyplot as plt

        fig = fig if fig is not None else plt.figure(figsize=(11, 3.4))
        axes = fig.subplots(1, 3)
        for c in self.controllers:
            axes[0].plot(self.q10, self.rms_gap_error[c], "o-", label=c)
            axes[1].plot(self.q10, self.collision_rate[c], "o-", label=c)
        axes[0].set_ylabel("steady RMS gap error [m]")
        axes[1].set_ylabel("share of paths with a collision")
        collision_axis(axes[1], np.concatenate([np.ravel(v) for v in
                                                self.collision_rate.values()]), self.n_paths)
        for j, (label, color) in enumerate((("distance [m]", "C6"), ("speed [m/s]", "C9"))):
            axes[2].plot(self.q10, np.sqrt(self.filter_cov[:, j, j]), "o-", color=color,
                         label=f"filter's P, {label}")
            axes[2].plot(self.q10, np.sqrt(self.error_cov[:, j, j]), "s--", color=color,
                         label=f"actual error, {label}")
        axes[2].set_ylabel("estimation error std")
        for ax in axes:
            ax.set_xlabel("misdetection rate q10 [1/s]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        return fig


def misdetection_sweep(
    q10: Sequence[float] = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0), *, q01: float = 4.0,
    controllers: Sequence[str] = SWEEP_CONTROLLERS, n_paths: int = 200,
    horizon: float = 20.0, sample_period: float = 0.05, measurement: str = "white",
    leader_acceleration: Any = np.sin, seed: int = 0,
) -> SweepResult:
    """PGC against the Kalman-filter controllers as misdetections become more frequent.

    For each rate the plant's generator is ``[[-q01, q01], [q10, -q10]]`` (mode 0
    misdetected, mode 1 detected): ``q10`` is the rate at which a detected leader is lost,
    ``q01`` the rate at which it is found again.  Everything else is the study's:
    the paper's initial condition, the detected mode at t = 0, the designs on the
    low-misdetection model (the designer does not know the rate), the study's registry of
    controllers (:data:`~mjls.acc.controllers.CONTROLLERS`) and common random numbers
    across controllers for each rate.

    Parameters
    ----------
    q10 : sequence of float
        Misdetection rates (1/s).
    q01 : float
        Recovery rate (1/s).
    controllers : sequence of str
        Names in the study's registry.
    n_paths : int
        Paths per rate and controller.
    horizon, sample_period : float
        Run length and perception period (s).
    measurement : {'white', 'sampled'}
    leader_acceleration : callable
        Vectorised leader acceleration ``a(t)`` (default ``sin t``, scenarios 2 and 3).
    seed : int

    Returns
    -------
    SweepResult

    Examples
    --------
    >>> from mjls.acc.sweep import misdetection_sweep
    >>> res = misdetection_sweep([0.5, 6.0], controllers=["PGC", "KF-LQR"], n_paths=20,
    ...                          horizon=4.0)
    >>> res.rms_gap_error["KF-LQR"].shape, res.filter_cov.shape
    ((2,), (2, 2, 2))
    """
    rates = np.asarray(q10, dtype=float)
    if rates.ndim != 1 or rates.size == 0 or np.any(~np.isfinite(rates)) or np.any(rates <= 0):
        raise ValueError(f"q10 must be a non-empty sequence of positive rates, got {q10!r}")
    q01 = check_positive(q01, "q01")
    names = tuple(controllers)
    unknown = [c for c in names if c not in CONTROLLERS]
    if unknown or not names:
        raise ValueError(f"controllers must be names in {list(CONTROLLERS)}, got {list(names)}")
    time = time_grid(horizon, sample_period)
    h = float(time[1])
    late = time >= 0.5 * time[-1]
    rms = {c: np.empty(rates.size) for c in names}
    coll = {c: np.empty(rates.size) for c in names}
    jerk = {c: np.empty(rates.size) for c in names}
    filter_cov = np.empty((rates.size, 2, 2))
    error_cov = np.full((rates.size, 2, 2), np.nan)
    cache: dict = {}
    for k, q in enumerate(rates):
        generator = np.array([[-q01, q01], [q, -q]])
        scenario = Scenario(0, f"leader acceleration, q10 = {q:g}", generator,
                            leader_acceleration, "swept")
        setting = Setting.default(scenario, h, measurement=measurement, seed=seed, cache=cache)
        d = scenario.disturbance(time)
        modes = None
        for c in names:
            controller = CONTROLLERS[c](setting)
            sim = simulate(setting.plant, time, INITIAL_STATE, INITIAL_MODE,
                           n_paths=n_paths, rng=np.random.default_rng([seed, k]),
                           disturbance=d, controller=controller, measurement=measurement)
            m = acc_metrics(sim.time, sim.states, sim.inputs)
            rms[c][k], coll[c][k], jerk[c][k] = m.rms_gap_error, m.collision_rate, m.rms_jerk
            modes = np.asarray(sim.modes)
            if c == "KF-LQR":
                error_cov[k] = _estimation_error(controller, sim, late)
        filter_cov[k] = _filter_covariance(setting, modes, late)
    return SweepResult(
        q10=rates, q01=q01, controllers=names, rms_gap_error=rms, collision_rate=coll,
        rms_jerk=jerk, filter_cov=filter_cov, error_cov=error_cov,
        misdetected_share=rates / (rates + q01), n_paths=int(n_paths),
    )


def _filter_covariance(setting: Setting, modes: np.ndarray, late: np.ndarray) -> np.ndarray:
    """Mean filter covariance P_{k|k} over paths and the late samples (it needs the modes only)."""
    ctrl = kf_lqr(setting)
    bank = BatchKalmanFilter(ctrl.sampled, modes.shape[0], ctrl.initial_state,
                             ctrl.initial_cov)
    zeros = np.zeros((modes.shape[0], 2))
    total, count = np.zeros((2, 2)), 0
    for j in range(modes.shape[1]):
        bank.update(zeros, modes[:, j])
        if late[j]:
            total += bank.P.sum(axis=0)
            count += modes.shape[0]
        bank.predict(modes[:, j], np.zeros((modes.shape[0], 1)))
    return total / count


def _estimation_error(controller: KalmanController, sim: Any, late: np.ndarray) -> np.ndarray:
    """Mean e e^T of the controller's own estimates, recomputed from the simulated data."""
    x, y = np.asarray(sim.states), np.asarray(sim.outputs)
    u, r = np.asarray(sim.inputs), np.asarray(sim.modes)
    bank = BatchKalmanFilter(controller.sampled, x.shape[0], controller.initial_state,
                             controller.initial_cov)
    total, count = np.zeros((2, 2)), 0
    for j in range(x.shape[2]):
        bank.update(y[:, :, j], r[:, j])
        if late[j]:
            e = x[:, :, j] - bank.x
            total += e.T @ e
            count += x.shape[0]
        bank.predict(r[:, j], u[:, :, j])
    return total / count
