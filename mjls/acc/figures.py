"""Figures of the ACC case study, in the layout of the paper's Figs. 1-5 (matplotlib).

* :func:`plot_mode_paths`: one sample path of the perception mode for each generator
  (the paper's Figs. 1 and 4).
* :func:`plot_scenario`: for one scenario, the Monte Carlo mean (line) and mean +/- one
  standard deviation (shaded) of the gap error, the relative speed and the acceleration
  of every controller, with the exact mean and mean +/- std of the static-gain
  controllers as dashed lines (the paper's Figs. 2, 3 and 5).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .model import DESIRED_GAP, Scenario

__all__ = ["plot_mode_paths", "plot_scenario"]

_TITLES = {"low": "low misdetection rate", "high": "high misdetection rate"}


def _figure(**kwargs):
    # A bare Figure renders with Agg whatever pyplot's backend is and is never shown.
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def plot_mode_paths(mode_paths: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path
                    ) -> Path:
    """Plot one mode sample path per generator and save it as ``path`` (PNG).

    Parameters
    ----------
    mode_paths : dict
        Label (``'low'``, ``'high'``) -> (time, modes).
    path : str or Path

    Returns
    -------
    Path

    Examples
    --------
    A mode path misdetected for the first half second, one panel of 840 x 264 pixels:

    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> from matplotlib.image import imread
    >>> from mjls.acc.figures import plot_mode_paths
    >>> t = np.arange(21) * 0.05
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     png = plot_mode_paths({"low": (t, (t >= 0.5).astype(int))}, Path(tmp) / "m.png")
    ...     print(png.name, imread(png).shape)
    m.png (264, 840, 4)
    """
    fig = _figure(figsize=(7, 2.2 * len(mode_paths)))
    axes = fig.subplots(len(mode_paths), 1, sharex=True, squeeze=False)
    for ax, (label, (t, modes)) in zip(axes[:, 0], mode_paths.items(), strict=True):
        share = 1.0 - float(np.mean(modes))
        ax.step(t, modes, where="post", color="tab:blue", lw=1.0)
        ax.set_yticks([0, 1], ["misdetected (0)", "detected (1)"])
        ax.set_ylim(-0.2, 1.2)
        ax.set_title(f"{_TITLES.get(label, label)}: misdetected {100 * share:.0f} % of the time",
                     fontsize=10)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return Path(path)


def plot_scenario(runs: Sequence, scenario: Scenario, path: str | Path, *,
                  subtitle: str | None = None) -> Path:
    """Plot the bands of every controller in one scenario and save as ``path`` (PNG).

    Parameters
    ----------
    runs : sequence of ControllerRun
        The runs of this scenario.
    scenario : Scenario
    path : str or Path
    subtitle : str, optional
        Added to the title (e.g. the setup).

    Returns
    -------
    Path

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from matplotlib.image import imread
    >>> from mjls.acc import get_scenario
    >>> from mjls.acc.figures import plot_scenario
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["PGC", "RBC"], n_paths=5, horizon=1.0,
    ...                 progress=None)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     png = plot_scenario(res.runs, get_scenario(1), Path(tmp) / "scenario1.png")
    ...     print(png.name, imread(png).shape)
    scenario1.png (1140, 960, 4)
    """
    import matplotlib

    fig = _figure(figsize=(8, 9.5))
    axes = fig.subplots(3, 1, sharex=True)
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    panels = (("gap_error", "gap error: gap - 5 m [m]"),
              ("relative_speed", "relative speed: v_lead - v_ego [m/s]"),
              ("accel", "acceleration u [m/s^2]"))
    any_exact = False
    for k, run in enumerate(runs):
        c = colours[k % len(colours)]
        t = run.time
        for ax, (attr, _) in zip(axes, panels, strict=True):
            mean, std = getattr(run, attr)
            ax.fill_between(t, mean - std, mean + std, color=c, alpha=0.15, lw=0)
            ax.plot(t, mean, color=c, lw=1.3, label=run.controller)
        if run.exact is not None:
            any_exact = True
            ex = run.exact
            bands = ((-ex.state_mean[0], ex.state_std[0]), (-ex.state_mean[1], ex.state_std[1]),
                     (ex.input_mean[0], ex.input_std[0]))
            for ax, (mean, std) in zip(axes, bands, strict=True):
                ax.plot(t, mean, color=c, lw=0.9, ls="--")
                ax.plot(t, mean - std, color=c, lw=0.6, ls="--")
                ax.plot(t, mean + std, color=c, lw=0.6, ls="--")
    axes[0].axhline(-DESIRED_GAP, color="red", ls=":", lw=1.0, label="collision (gap = 0)")
    for ax, (_, label) in zip(axes, panels, strict=True):
        ax.set_ylabel(label, fontsize=9)
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    if any_exact:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="0.3", ls="--", lw=0.9))
        labels.append("exact mean, mean +/- std")
    axes[0].legend(handles, labels, fontsize=8, ncol=3, loc="upper right")
    n = runs[0].metrics.n_paths if runs else 0
    extra = f"; {subtitle}" if subtitle else ""
    fig.suptitle(f"Scenario {scenario.number}: {scenario.title}\n"
                 f"Monte Carlo mean +/- std over {n} paths (shaded){extra}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return Path(path)
