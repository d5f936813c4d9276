"""Performance, comfort and safety metrics of ACC Monte Carlo runs.

All metrics are computed from the paths at the sample times ``t_k`` (uniform, period h)
with the sign convention of :mod:`mjls.acc.model`: gap error ``e = gap - 5 = -x1``.

* ``rms_gap_error``: root mean square of ``e`` over all paths and the samples of the last
  half of the run (``t >= t_end / 2``; ``steady_window``, 10-20 s in the study).
* ``ss_mean_gap_error``, ``ss_std_gap_error``: mean and standard deviation of ``e`` over
  the same pooled samples (``rms^2 = mean^2 + std^2``).
* ``settling_time``: first time after which the Monte Carlo mean of ``e`` stays within
  :data:`SETTLING_TOLERANCE` (5 % of the initial gap error of 5 m, the textbook 5 %
  criterion, e.g. Ogata, *Modern Control Engineering*, ch. 5) until the end of the run.
  It is reported only if the band then holds over at least the last half of the run (the
  steady-state window), otherwise NaN: under the sinusoidal leader a mean that oscillates
  around the band would otherwise "settle" whenever the run happens to end on a
  favourable phase.
* ``rms_accel``: RMS of the command ``u_k`` over all paths and samples.
* ``rms_jerk``: RMS of the command's rate ``(u_k - u_{k-1}) / h`` (the held command is a
  staircase; this is its jerk averaged over one period).
* ``peak_accel``: largest ``|u_k|`` over all paths and samples.
* ``collision_rate``: share of paths whose gap reaches 0 (``gap <= 0``) at some sample.
  Between samples the relative motion is a parabola; a dip below zero missed by the
  grid is at most ``max|u - d| h^2 / 8`` deep (about 1 cm for h = 0.05 s and 30 m/s^2).
* ``median_collision_time``: median over colliding paths of the first sample time with
  ``gap <= 0``; NaN if no path collides.

The simulation goes on after a collision (the model has no contact); only the first
contact counts.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from .model import DESIRED_GAP, gap

__all__ = [
    "METRIC_COLUMNS",
    "SETTLING_TOLERANCE",
    "ACCMetrics",
    "acc_metrics",
    "collision_times",
    "markdown_table",
    "settling_time",
    "write_csv",
]

#: Settling band on the mean gap error, m: 5 % of the initial gap error (10 m - 5 m).
SETTLING_TOLERANCE = 0.25


def collision_times(gap_paths: Any, time: Any) -> np.ndarray:
    """First sample time at which each path's gap is ``<= 0`` (NaN if never).

    Parameters
    ----------
    gap_paths : array_like, shape (n_paths, T)
        Gap ``p_lead - p_ego`` in metres at the sample times.
    time : array_like, shape (T,)

    Returns
    -------
    ndarray, shape (n_paths,)

    Examples
    --------
    >>> import numpy as np
    >>> from mjls.acc.metrics import collision_times
    >>> g = np.array([[3.0, 1.0, 0.0, -1.0], [3.0, 2.0, 1.0, 0.5]])
    >>> collision_times(g, [0.0, 0.1, 0.2, 0.3])
    array([0.2, nan])
    """
    g = np.asarray(gap_paths, dtype=float)
    t = np.asarray(time, dtype=float)
    if g.ndim != 2 or g.shape[1] != t.size:
        raise ValueError(
            f"gap_paths must have shape (n_paths, {t.size}) to match time, got {g.shape}"
        )
    hit = g <= 0.0
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), t[first], np.nan)


def settling_time(error: Any, time: Any, tolerance: float = SETTLING_TOLERANCE,
                  min_hold: float = 0.0) -> float:
    """First time after which ``|error|`` stays within ``tolerance`` to the end.

    Parameters
    ----------
    error : array_like, shape (T,)
    time : array_like, shape (T,)
    tolerance : float
    min_hold : float
        The band must hold for at least this long before the end of the samples.

    Returns
    -------
    float
        NaN if the last sample is outside the band or the band holds for less than
        ``min_hold``.

    Examples
    --------
    >>> from mjls.acc.metrics import settling_time
    >>> settling_time([5.0, 1.0, 0.2, -0.1, 0.3, 0.1], [0, 1, 2, 3, 4, 5], 0.25)
    5.0
    >>> settling_time([1.0, 0.5], [0, 1], 0.25)
    nan
    >>> settling_time([5.0, 1.0, 0.2, -0.1, 0.3, 0.1], [0, 1, 2, 3, 4, 5], 0.25, min_hold=2)
    nan
    """
    e = np.abs(np.asarray(error, dtype=float))
    t = np.asarray(time, dtype=float)
    if e.shape != t.shape or e.ndim != 1:
        raise ValueError(f"error must have the shape of time {t.shape}, got {e.shape}")
    outside = np.flatnonzero(~(e <= tolerance))
    if outside.size == 0:
        settled = float(t[0])
    elif outside[-1] + 1 < t.size:
        settled = float(t[outside[-1] + 1])
    else:
        return math.nan
    return settled if t[-1] - settled >= min_hold else math.nan


@dataclass(frozen=True)
class ACCMetrics:
    """Metrics of one controller in one scenario (module docstring for definitions).

    ``steady_window`` is the (start, end) time in seconds of the window of the RMS, mean
    and std of the gap error (the last half of the run).

    Examples
    --------
    :func:`acc_metrics` returns one; here four paths that stay 1 m too close (gap 4 m)
    with no command.  The gap error never enters the settling band, so there is no
    settling time, and no path collides:

    >>> import numpy as np
    >>> from mjls.acc.metrics import ACCMetrics, acc_metrics
    >>> states = np.zeros((4, 2, 5))
    >>> states[:, 0, :] = 1.0
    >>> m = acc_metrics(np.arange(5) * 0.5, states, np.zeros((4, 1, 5)))
    >>> isinstance(m, ACCMetrics), m.n_paths
    (True, 4)
    >>> m.rms_gap_error, m.ss_mean_gap_error, m.ss_std_gap_error
    (1.0, -1.0, 0.0)
    >>> m.settling_time, m.collision_rate, m.median_collision_time
    (nan, 0.0, nan)
    """

    rms_gap_error: float
    ss_mean_gap_error: float
    ss_std_gap_error: float
    settling_time: float
    rms_accel: float
    rms_jerk: float
    peak_accel: float
    collision_rate: float
    median_collision_time: float
    n_paths: int
    steady_window: tuple[float, float] = (math.nan, math.nan)


#: (field, header, format) of the metrics in table order.  ``{window}`` in a header is
#: replaced by the steady-state window of the run, e.g. "10-20".
METRIC_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("rms_gap_error", "RMS gap error, {window} s [m]", ".3f"),
    ("ss_mean_gap_error", "mean gap error, {window} s [m]", "+.3f"),
    ("ss_std_gap_error", "std gap error, {window} s [m]", ".3f"),
    ("settling_time", "settling time: mean gap error within 0.25 m to the end [s]", ".2f"),
    ("rms_accel", "RMS accel [m/s^2]", ".2f"),
    ("rms_jerk", "RMS jerk [m/s^3]", ".1f"),
    ("peak_accel", "peak abs(accel) [m/s^2]", ".1f"),
    ("collision_rate", "share of paths with gap <= 0", ".3f"),
    ("median_collision_time", "median first collision [s]", ".2f"),
)


def acc_metrics(time: Any, states: Any, inputs: Any) -> ACCMetrics:
    """Metrics of a batch of ACC paths.

    Parameters
    ----------
    time : array_like, shape (T,)
        Uniform sample times.
    states : array_like, shape (n_paths, 2, T)
        Error states ``[x1, x2]``.
    inputs : array_like, shape (n_paths, 1, T)
        Commands ``u_k``.

    Returns
    -------
    ACCMetrics

    Examples
    --------
    Paths that sit at the set point with a constant command:

    >>> import numpy as np
    >>> from mjls.acc.metrics import acc_metrics
    >>> t = np.arange(5) * 0.5
    >>> m = acc_metrics(t, np.zeros((3, 2, 5)), np.ones((3, 1, 5)))
    >>> m.rms_gap_error, m.rms_accel, m.rms_jerk, m.collision_rate
    (0.0, 1.0, 0.0, 0.0)
    """
    t = np.asarray(time, dtype=float)
    x = np.asarray(states, dtype=float)
    u = np.asarray(inputs, dtype=float)
    T = t.size
    if x.ndim != 3 or x.shape[1:] != (2, T):
        raise ValueError(f"states must have shape (n_paths, 2, {T}), got {x.shape}")
    if u.shape != (x.shape[0], 1, T):
        raise ValueError(f"inputs must have shape ({x.shape[0]}, 1, {T}), got {u.shape}")
    if T < 2:
        raise ValueError("time must have at least 2 samples")
    h = float(np.mean(np.diff(t)))
    g = gap(x[:, 0, :])
    e = g - DESIRED_GAP
    half = 0.5 * (t[-1] - t[0])
    late = e[:, t >= t[0] + half]
    hits = collision_times(g, t)
    collided = ~np.isnan(hits)
    cmd = u[:, 0, :]
    return ACCMetrics(
        rms_gap_error=float(np.sqrt(np.mean(late**2))),
        ss_mean_gap_error=float(np.mean(late)),
        ss_std_gap_error=float(np.std(late)),
        settling_time=settling_time(e.mean(axis=0), t, min_hold=half),
        rms_accel=float(np.sqrt(np.mean(cmd**2))),
        rms_jerk=float(np.sqrt(np.mean((np.diff(cmd, axis=1) / h) ** 2))),
        peak_accel=float(np.max(np.abs(cmd))),
        collision_rate=float(np.mean(collided)),
        median_collision_time=float(np.median(hits[collided])) if collided.any() else math.nan,
        n_paths=int(x.shape[0]),
        steady_window=(float(t[0] + half), float(t[-1])),
    )


def _format(value: float, spec: str) -> str:
    return "n/a" if math.isnan(value) else format(value, spec)


def _window(rows: Sequence[tuple[str, str, ACCMetrics]]) -> str:
    windows = {m.steady_window for _, _, m in rows}
    if len(windows) == 1:
        (start, end), = windows
        if not (math.isnan(start) or math.isnan(end)):
            return f"{start:g}-{end:g}"
    return "last half"


def _limit_cell(limits: tuple[float, float] | None) -> str:
    if limits is None:
        return "none (linear loop, see note)"
    return f"[{limits[0]:g}, {limits[1]:g}]"


def markdown_table(rows: Iterable[tuple[str, str, ACCMetrics]],
                   limits: dict[str, tuple[float, float] | None] | None = None) -> str:
    """A Markdown table with one row per (scenario, controller, metrics).

    The headers name the steady-state window of the runs (``{window}`` of
    :data:`METRIC_COLUMNS`) and the settling definition.

    Parameters
    ----------
    rows : iterable of (str, str, ACCMetrics)
    limits : dict, optional
        Controller name -> acceleration range or None (not limited); adds a column.

    Examples
    --------
    >>> import math
    >>> from mjls.acc.metrics import ACCMetrics, markdown_table
    >>> m = ACCMetrics(0.1, 0.0, 0.1, 2.0, 1.0, 10.0, 4.0, 0.0, math.nan, 10, (10.0, 20.0))
    >>> lines = markdown_table([("1", "PGC", m)], limits={"PGC": None}).splitlines()
    >>> lines[0].split(" | ")[3]
    'RMS gap error, 10-20 s [m]'
    >>> print(lines[2][:56])
    | 1 | PGC | none (linear loop, see note) | 0.100 | +0.000
    >>> lines[2].count("|"), lines[2].endswith("| 0.000 | n/a |")
    (13, True)
    """
    rows = list(rows)
    window = _window(rows)
    extra = ["accel limit [m/s^2]"] if limits is not None else []
    header = ["scenario", "controller", *extra]
    header += [h.format(window=window) for _, h, _ in METRIC_COLUMNS]
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([" --- "] * (2 + len(extra)) + [" ---: "] * len(METRIC_COLUMNS))
             + "|"]
    for scenario, name, m in rows:
        cells = [scenario, name]
        if limits is not None:
            cells.append(_limit_cell(limits.get(name)))
        cells += [_format(getattr(m, f), spec) for f, _, spec in METRIC_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _csv_cell(value: Any) -> str:
    if isinstance(value, tuple):
        return "-".join(f"{v:g}" for v in value)
    return "" if isinstance(value, float) and math.isnan(value) else repr(value)


def write_csv(path: str | Path, rows: Sequence[tuple[str, str, ACCMetrics]]) -> Path:
    """Write the metrics as CSV with columns scenario, controller and every metric field.

    NaN is written as an empty cell, the steady-state window as ``start-end``.

    Parameters
    ----------
    path : str or Path
        The CSV file (its folder must exist).
    rows : sequence of (str, str, ACCMetrics)
        Scenario, controller and metrics of each row.

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> import csv, math, tempfile
    >>> from pathlib import Path
    >>> from mjls.acc.metrics import ACCMetrics, write_csv
    >>> m = ACCMetrics(0.1, 0.0, 0.1, 2.0, 1.0, 10.0, 4.0, 0.0, math.nan, 10)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     out = write_csv(Path(tmp) / "metrics.csv", [("1", "PGC", m)])
    ...     rows = list(csv.DictReader(out.read_text().splitlines()))
    >>> out.name, len(rows)
    ('metrics.csv', 1)
    >>> rows[0]["controller"], rows[0]["rms_gap_error"], rows[0]["median_collision_time"]
    ('PGC', '0.1', '')
    """
    path = Path(path)
    names = [f.name for f in fields(ACCMetrics)]
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["scenario", "controller", *names])
        for scenario, name, m in rows:
            values = asdict(m)
            writer.writerow([scenario, name] + [_csv_cell(values[k]) for k in names])
    return path
