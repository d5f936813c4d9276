"""Figures of the ACC case study, in the layout of the paper's Figs. 1-5 (matplotlib).

* :func:`plot_mode_paths`: one sample path of the perception mode for each generator
  (the paper's Figs. 1 and 4).
* :func:`plot_scenario`: for one scenario, the Monte Carlo mean (line) and mean +/- one
  standard deviation (shaded) of the gap error, the relative speed and the acceleration
  of every controller, with the exact mean and mean +/- std of the static-gain
  controllers as dashed lines (the paper's Figs. 2, 3 and 5); the extended figures put
  each controller family (:data:`FAMILIES`) in a column of its own, next to PGC.

The gap error is ``gap - 5 m`` (negative: too close; :mod:`mjls.acc.model`), so the
collision ``gap = 0`` is the dotted red line at -5 m, kept inside the axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .model import DESIRED_GAP, Scenario

__all__ = ["FAMILIES", "collision_axis", "plot_mode_paths", "plot_scenario"]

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


#: Controller families of the extended figures, one column each; PGC, the paper's design,
#: is drawn in every column as the common reference.  Controllers of no family go in a
#: last column "other".
FAMILIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("static output feedback u = K_i y", ("PGC", "SSC", "PGC-d")),
    ("feedback on an estimate (Kalman filter)", ("LQ-ideal", "KF-PGC", "KF-LQR", "KF-MPC")),
    ("H-infinity output feedback", ("Hinf",)),
)

_PANELS = (("gap_error", "gap error: gap - 5 m [m]"),
           ("relative_speed", "relative speed: v_lead - v_ego [m/s]"),
           ("accel", "acceleration u [m/s^2]"))


def _families(runs: Sequence) -> list[tuple[str, list]]:
    """The runs grouped into the columns of an extended figure, PGC first in each."""
    pgc = [r for r in runs if r.controller == "PGC"]
    known = {name for _, names in FAMILIES for name in names}
    columns = [(title, pgc + [r for r in runs if r.controller in names and r not in pgc])
               for title, names in FAMILIES]
    other = [r for r in runs if r.controller not in known]
    if other:
        columns.append(("other", pgc + other))
    return [(title, col) for title, col in columns if any(r not in pgc for r in col)]


def _draw_bands(axes: Sequence, runs: Sequence, colour_of: dict) -> bool:
    """Monte Carlo bands (shaded) and exact bands (dashed) of ``runs`` in three panels."""
    any_exact = False
    for run in runs:
        c = colour_of[run.controller]
        t = run.time
        for ax, (attr, _) in zip(axes, _PANELS, strict=True):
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
    return any_exact


def _collision_line(ax) -> None:
    """The collision level gap = 0 (gap error -5 m), kept inside the axes with a label."""
    low, high = ax.get_ylim()
    low = min(low, -DESIRED_GAP)
    margin = 0.08 * (high - low)
    ax.set_ylim(min(low, -DESIRED_GAP - margin), high)
    ax.axhline(-DESIRED_GAP, color="red", ls=":", lw=1.0, label="collision (gap = 0)")
    ax.annotate("collision: gap = 0", (0.01, -DESIRED_GAP), xycoords=("axes fraction", "data"),
                xytext=(0, 2), textcoords="offset points", color="red", fontsize=7,
                va="bottom")


def collision_axis(ax, rates: Sequence[float], n_paths: int) -> None:
    """Scale a panel of collision shares (0 to 1) and say so when no path collided.

    An axis autoscaled around all-zero data reads as noise about zero; this one starts at
    0, shows at least 0-5 % and, when every share is zero, writes it out.

    Examples
    --------
    >>> from matplotlib.figure import Figure
    >>> from mjls.acc.figures import collision_axis
    >>> ax = Figure().subplots()
    >>> _ = ax.plot([0, 1], [0.0, 0.0])
    >>> collision_axis(ax, [0.0, 0.0], 20)
    >>> [float(v) for v in ax.get_ylim()], ax.texts[0].get_text()
    ([0.0, 0.05], 'no path collided\\n(20 paths per point)')
    """
    from matplotlib.ticker import PercentFormatter

    top = max((float(r) for r in rates), default=0.0)
    ax.set_ylim(0.0, max(1.1 * top, 0.05))
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    if top == 0.0:
        ax.text(0.5, 0.5, f"no path collided\n({n_paths} paths per point)",
                transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.3")


def _legend(ax, any_exact: bool, ncol: int) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if any_exact:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="0.3", ls="--", lw=0.9))
        labels.append("exact mean, mean +/- std")
    ax.legend(handles, labels, fontsize=7, ncol=ncol, loc="upper right")


def plot_scenario(runs: Sequence, scenario: Scenario, path: str | Path, *,
                  subtitle: str | None = None, by_family: bool = False) -> Path:
    """Plot the bands of every controller in one scenario and save as ``path`` (PNG).

    Three panels (gap error, relative speed, acceleration) over time.  With
    ``by_family`` the controllers are split into columns by :data:`FAMILIES`, each with
    PGC as the reference; the gap-error and speed panels share their axes along a row so
    the columns compare directly, while each column's acceleration panel has its own scale
    (the H-infinity design's band, some +-45 m/s^2, would flatten the others), as the
    figure's title says.

    Parameters
    ----------
    runs : sequence of ControllerRun
        The runs of this scenario.
    scenario : Scenario
    path : str or Path
    subtitle : str, optional
        Added to the title (e.g. the setup).
    by_family : bool, optional
        One column per controller family (default False: every controller in one column).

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
    >>> res = run_study(scenarios=[1], controllers=["PGC", "RBC", "SSC", "KF-LQR"], n_paths=5,
    ...                 horizon=1.0, progress=None)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     png = plot_scenario(res.runs[:2], get_scenario(1), Path(tmp) / "scenario1.png")
    ...     print(png.name, imread(png).shape)
    ...     png = plot_scenario([res.runs[0], *res.runs[2:]], get_scenario(1),
    ...                         Path(tmp) / "wide.png", by_family=True)
    ...     print(imread(png).shape)
    scenario1.png (1140, 960, 4)
    (1140, 1200, 4)
    """
    import matplotlib

    columns = _families(runs) if by_family else [("", list(runs))]
    width = len(columns)
    fig = _figure(figsize=(8 if width == 1 else 5 * width, 9.5))
    axes = fig.subplots(3, width, sharex=True, squeeze=False)
    for row in axes[:2]:  # gap error and speed compare across columns; acceleration does not
        for ax in row[1:]:
            ax.sharey(row[0])
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    colour_of = {r.controller: colours[k % len(colours)] for k, r in enumerate(runs)}
    for col, (title, members) in enumerate(columns):
        any_exact = _draw_bands(axes[:, col], members, colour_of)
        if title:
            axes[0, col].set_title(title, fontsize=9)
        _legend(axes[0, col], any_exact, 3 if width == 1 else 2)
    _collision_line(axes[0, 0])  # the row shares its axis
    for ax in axes[0, 1:]:
        ax.axhline(-DESIRED_GAP, color="red", ls=":", lw=1.0)
    for ax in axes.flat:
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.grid(alpha=0.3)
    for ax, (_, label) in zip(axes[:, 0], _PANELS, strict=True):
        ax.set_ylabel(label, fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    n = runs[0].metrics.n_paths if runs else 0
    extra = f"; {subtitle}" if subtitle else ""
    scales = ("\nGap error and relative speed share their axes along each row; each "
              "column's acceleration axis has its own scale") if width > 1 else ""
    fig.suptitle(f"Scenario {scenario.number}: {scenario.title}\n"
                 f"Monte Carlo mean +/- std over {n} paths (shaded){extra}{scales}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return Path(path)
