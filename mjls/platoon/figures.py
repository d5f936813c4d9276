"""Figures of the platoon study: gap-error bands, mode paths, gains down the string.

Every function draws on a bare Matplotlib ``Figure`` (rendered with Agg, never shown) and
saves a PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..acc.figures import plot_mode_paths
from ..acc.model import get_scenario
from ..plotting import plot_bands
from .model import platoon_chain

if TYPE_CHECKING:
    from .study import DesignRun, PlatoonStudy

__all__ = ["plot_gain_profile", "plot_gap_bands", "plot_platoon_modes"]

_WHAT = {
    "l2_gain": "L2 gain, leader accel. -> gap error",
    "stationary_rms": "stationary RMS gap error [m]",
}


def _figure(**kwargs):
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def plot_gap_bands(run: DesignRun, path: str | Path) -> Path:
    """Monte Carlo mean and std bands of every follower's error state, exact moments dashed.

    One row per follower: ``x1[k]`` (minus the gap error, m) and ``x2[k]`` (minus the
    relative speed, m/s), drawn by :func:`mjls.plot_bands`.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.figures import plot_gap_bands
    >>> run = run_study([2], [2], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"]).runs[0]
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     print(plot_gap_bands(run, Path(tmp) / "g.png").name)
    g.png
    """
    K = run.vehicles
    fig = _figure(figsize=(9, 1.0 + 1.9 * K))
    axes = fig.subplots(K, 2, sharex=True, squeeze=False)
    plot_bands(run.simulation, run.exact, ax=axes.ravel(), label=run.design,
               title=f"{run.design}, {K} followers, scenario {run.scenario}: "
                     f"{get_scenario(run.scenario).title}")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return Path(path)


def plot_platoon_modes(run: DesignRun, path: str | Path) -> Path:
    """The perception flag of every follower along the first Monte Carlo path.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.figures import plot_platoon_modes
    >>> run = run_study([2], [3], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"]).runs[0]
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     print(plot_platoon_modes(run, Path(tmp) / "m.png").name)
    m.png
    """
    factors = platoon_chain(run.vehicles, get_scenario(run.scenario).generator).factors
    flags = factors[run.mode_path]
    return plot_mode_paths({f"follower {k + 1}": (run.time, flags[:, k])
                            for k in range(run.vehicles)}, path)


def plot_gain_profile(study: PlatoonStudy, vehicles: int, what: str, path: str | Path
                      ) -> Path:
    """``what`` (``'l2_gain'`` or ``'stationary_rms'``) against k, one line per design.

    One panel per scenario; a line that rises from left to right is string unstable.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.figures import plot_gain_profile
    >>> study = run_study([2], [2, 3], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"])
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     print(plot_gain_profile(study, 2, "l2_gain", Path(tmp) / "l2.png").name)
    l2.png
    """
    runs = [r for r in study.runs if r.vehicles == vehicles and r.linear]
    scenarios = sorted({r.scenario for r in runs})
    fig = _figure(figsize=(4.5 * len(scenarios), 3.6))
    axes = fig.subplots(1, len(scenarios), squeeze=False)[0]
    k = np.arange(1, vehicles + 1)
    for ax, s in zip(axes, scenarios, strict=True):
        for r in (r for r in runs if r.scenario == s):
            values = getattr(r, what)
            label = r.design if np.all(np.isfinite(values)) else f"{r.design} (unstable)"
            ax.plot(k, np.where(np.isfinite(values), values, np.nan), "o-", label=label)
        ax.set_xticks(k)
        ax.set_xlabel("follower k")
        ax.set_title(get_scenario(s).title, fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel(_WHAT[what], fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return Path(path)
