"""Plots of Monte Carlo results: mean and standard-deviation bands, mode sample paths.

The band plot is the figure control engineers draw for a stochastic loop: per signal, the
sample mean over the paths with a shaded band of plus or minus ``nstd`` sample standard
deviations, optionally overlaid with the exact mean and band from
:func:`mjls.moment_response` (dashed), which shows at a glance whether the Monte Carlo
estimate and the theory agree.  Passing the axes of a first call to a second one overlays
several simulations (for example several controllers) on one figure.

Both functions return a :class:`control.ControlPlot` (python-control's return type for its
plots: ``.lines``, ``.axes``, ``.figure``, ``.legend``), which a notebook does not echo as an
array of axes.  Matplotlib is imported only when a plot is drawn (install the ``plot``
extra).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ._validation import check_int

if TYPE_CHECKING:
    import control

__all__ = ["plot_bands", "plot_modes"]

_SIGNALS = ("states", "outputs", "inputs")


def _signal_moments(result: Any, signal: str):
    if signal not in _SIGNALS:
        raise ValueError(f"signal must be 'states', 'outputs' or 'inputs', got {signal!r}")
    labels = {"states": result.state_labels, "outputs": result.output_labels,
              "inputs": result.input_labels}[signal]
    if signal == "states":
        return result.mean, result.std, labels
    data = getattr(result, signal)
    if data is None:
        raise ValueError(f"plotting {signal} needs the sample paths: simulate with "
                         "return_paths=True")
    if data.shape[1] == 0:
        raise ValueError(f"the result has no {signal} (simulated without a controller?)")
    return data.mean(axis=0), data.std(axis=0), labels


def plot_bands(
    result: Any,
    exact: Any = None,
    *,
    signal: str = "states",
    nstd: float = 1.0,
    ax: Any = None,
    label: str | None = None,
    color: Any = None,
    alpha: float = 0.25,
    title: str | None = None,
) -> control.ControlPlot:
    """Sample mean with plus/minus ``nstd`` standard-deviation bands, one axis per signal.

    Parameters
    ----------
    result : SimulationResult
        A result of :func:`mjls.simulate`.
    exact : MomentResponse, optional
        Exact moments (:func:`mjls.moment_response`) of the same system, drawn dashed
        (mean) and dotted (band) over the Monte Carlo bands.  Only for ``signal='states'``.
    signal : {'states', 'outputs', 'inputs'}
        Which signals to plot; outputs and inputs need the sample paths.
    nstd : float
        Half-width of the bands in standard deviations (default 1).
    ax : ControlPlot or sequence of matplotlib Axes, optional
        One axis per signal, or the return value of an earlier call (to overlay several
        results).  Default: a new figure with stacked axes sharing the time axis.
    label : str, optional
        Legend label of the Monte Carlo curves (default ``'Monte Carlo'``).
    color : matplotlib color, optional
        Colour of the mean and band.
    alpha : float
        Opacity of the band.
    title : str, optional
        Figure title; default the system's name, if any.

    Returns
    -------
    control.ControlPlot
        ``.axes`` (k, 1), one per signal; ``.lines`` (k, 1) lists of the lines drawn;
        ``.figure`` and ``.legend``.

    Raises
    ------
    ValueError
        For an unknown ``signal``, a missing signal, ``exact`` with another signal or with
        a different number of states, or a wrong number of axes.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.5,
    ...                             states=["position"])
    >>> t = np.linspace(0, 2, 21)
    >>> res = mjls.simulate(sys, t, [1.0], 0, n_paths=50, rng=0)
    >>> cplt = mjls.plot_bands(res, mjls.moment_response(sys, t, [1.0], 0))
    >>> cplt.axes[0, 0].get_ylabel()
    'position'
    >>> again = mjls.plot_bands(res, ax=cplt, label="again", color="C1")   # overlay
    """
    import control
    import matplotlib.pyplot as plt

    from ._validation import check_positive

    mean, std, labels = _signal_moments(result, signal)
    nstd = check_positive(nstd, "nstd", allow_zero=True)
    alpha = check_positive(alpha, "alpha", allow_zero=True)
    if alpha > 1:
        raise ValueError(f"alpha must be an opacity in [0, 1], got {alpha!r}")
    if exact is not None:
        if signal != "states":
            raise ValueError("exact moments can only be drawn for signal='states'")
        if getattr(exact, "mean", None) is None or np.shape(exact.mean)[0] != mean.shape[0]:
            raise ValueError(
                f"exact must be a MomentResponse with {mean.shape[0]} states, got {exact!r}"
            )
    k = mean.shape[0]
    if ax is None:
        fig, axes = plt.subplots(k, 1, sharex=True, squeeze=False, figsize=(6.4, 1.0 + 2.0 * k))
        axes = axes[:, 0]
        fig.suptitle(title if title is not None else (result.sysname or ""))
    else:
        if isinstance(ax, control.ControlPlot):
            ax = ax.axes
        axes = np.atleast_1d(np.asarray(ax, dtype=object)).ravel()
        if axes.size != k:
            raise ValueError(f"ax must hold {k} axes (one per signal), got {axes.size}")
        if title is not None:
            axes[0].figure.suptitle(title)
    t = result.time
    name = label if label is not None else "Monte Carlo"
    lines = np.empty((k, 1), dtype=object)
    for i, a in enumerate(axes):
        (line,) = a.plot(t, mean[i], color=color, label=f"{name} mean")
        lines[i, 0] = [line]
        a.fill_between(t, mean[i] - nstd * std[i], mean[i] + nstd * std[i],
                       color=line.get_color(), alpha=alpha, linewidth=0,
                       label=f"{name} ±{nstd:g} std")
        if exact is not None:
            ex_std = exact.std[i]
            lines[i, 0] += a.plot(exact.time, exact.mean[i], "--", color="k", linewidth=1,
                                  label="exact mean")
            lines[i, 0] += a.plot(exact.time, exact.mean[i] + nstd * ex_std, ":", color="k",
                                  linewidth=1, label=f"exact ±{nstd:g} std")
            lines[i, 0] += a.plot(exact.time, exact.mean[i] - nstd * ex_std, ":", color="k",
                                  linewidth=1)
        a.set_ylabel(labels[i])
        a.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time")
    legend = axes[0].legend(loc="best", fontsize="small")
    return control.ControlPlot(lines, axes.reshape(k, 1), axes[0].figure, legend)


def plot_modes(
    result: Any,
    path: int = 0,
    *,
    ax: Any = None,
    color: Any = None,
    label: str | None = None,
    title: str | None = None,
) -> control.ControlPlot:
    """Step plot of the mode ``r(t)`` of one sample path.

    Parameters
    ----------
    result : SimulationResult
        A result of :func:`mjls.simulate` with its paths.
    path : int
        Which path (default 0).
    ax : matplotlib Axes, optional
        Axis to draw on (default: a new figure).
    color : matplotlib color, optional
    label : str, optional
        Legend label (default none).
    title : str, optional
        Axis title; default ``'mode of path <path>'``.

    Returns
    -------
    control.ControlPlot
        ``.axes`` (1, 1) holds the axis, ``.lines`` the step line.

    Raises
    ------
    ValueError
        If the result has no paths or ``path`` is out of range.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-4, 4], [0.5, -0.5]],
    ...                             mode_names=["misdetected", "detected"])
    >>> res = mjls.simulate(sys, [0, 1, 2, 3], [1.0], 1, n_paths=2, rng=0)
    >>> cplt = mjls.plot_modes(res, path=1)
    >>> [tick.get_text() for tick in cplt.axes[0, 0].get_yticklabels()]
    ['misdetected', 'detected']
    """
    import control
    import matplotlib.pyplot as plt

    if result.modes is None:
        raise ValueError("plot_modes needs the sample paths: simulate with return_paths=True")
    path = check_int(path, "path", 0, result.n_paths - 1)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 2.2))
    lines = ax.step(result.time, result.modes[path], where="post", color=color, label=label)
    nmodes = len(result.mode_names)
    ax.set_yticks(range(nmodes))
    ax.set_yticklabels(result.mode_names)
    ax.set_ylim(-0.5, nmodes - 0.5)
    ax.set_ylabel("mode")
    ax.set_xlabel("time")
    ax.set_title(title if title is not None else f"mode of path {path}")
    legend = ax.legend(loc="best", fontsize="small") if label is not None else None
    out = np.empty((1, 1), dtype=object)
    out[0, 0] = lines
    return control.ControlPlot(out, np.array([[ax]], dtype=object), ax.figure, legend)
