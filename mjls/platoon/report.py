"""The platoon study's tables: per-follower metrics and the string-stability verdicts.

``metrics.csv`` has one row per (platoon size, scenario, design, follower);
``metrics.md`` gives the verdict per design (the gains to followers 1..K, and whether they
are non-increasing in k) and the per-follower table.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..acc.model import get_scenario

if TYPE_CHECKING:
    from .study import DesignRun, PlatoonStudy

__all__ = ["COLUMNS", "metrics_markdown", "metrics_rows", "verdict", "write_metrics_csv"]

#: Columns of ``metrics.csv``.
COLUMNS = ("vehicles", "scenario", "misdetection", "design", "follower", "ms_stable",
           "string_stable", "l2_gain", "stationary_rms", "mc_rms_gap_error",
           "exact_rms_gap_error", "late_amplitude", "min_gap", "collision_rate")


def _exact_rms(run: DesignRun) -> np.ndarray:
    if run.exact_mean is None:
        return np.full(run.vehicles, math.nan)
    return np.sqrt(np.mean(run.exact_mean**2 + run.exact_std**2, axis=1))


def metrics_rows(study: PlatoonStudy) -> list[dict]:
    """One dict per (K, scenario, design, follower) with the keys :data:`COLUMNS`.

    Examples
    --------
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.report import metrics_rows
    >>> rows = metrics_rows(run_study([1], [2], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"]))
    >>> rows[0]["design"], round(rows[0]["l2_gain"], 3)
    ('isolated PGC', 0.48)
    """
    rows = []
    for run in study.runs:
        exact = _exact_rms(run)
        for k in range(run.vehicles):
            rows.append(dict(
                vehicles=run.vehicles, scenario=run.scenario,
                misdetection=get_scenario(run.scenario).misdetection, design=run.design,
                follower=k + 1, ms_stable=run.stable, string_stable=run.string_stable,
                l2_gain=float(run.l2_gain[k]), stationary_rms=float(run.stationary_rms[k]),
                mc_rms_gap_error=float(run.rms_gap_error[k]),
                exact_rms_gap_error=float(exact[k]),
                late_amplitude=float(run.late_amplitude[k]), min_gap=float(run.min_gap[k]),
                collision_rate=float(run.collision_rate[k])))
    return rows


def write_metrics_csv(study: PlatoonStudy, path: str | Path) -> Path:
    """Write :func:`metrics_rows` as CSV (empty cells for values that do not exist).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.report import write_metrics_csv
    >>> study = run_study([1], [2], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"])
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     text = write_metrics_csv(study, Path(tmp) / "m.csv").read_text()
    >>> text.splitlines()[0][:38]
    'vehicles,scenario,misdetection,design,'
    """
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        for row in metrics_rows(study):
            writer.writerow({k: "" if v is None or (isinstance(v, float) and math.isnan(v))
                             else v for k, v in row.items()})
    return Path(path)


def verdict(run: DesignRun) -> str:
    """The string-stability verdict of a run, with the numbers it rests on.

    Examples
    --------
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.report import verdict
    >>> print(verdict(run_study([2], [2], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"]).runs[0]))
    string unstable: L2 gains 0.4796, 0.6009 rise from follower 1 to 2
    """
    if not run.linear:
        rms = ", ".join(f"{v:.3f}" for v in run.rms_gap_error)
        late = ", ".join(f"{v:.3f}" for v in run.late_amplitude)
        return (f"not linear (no L2 gain); Monte Carlo RMS gap errors {rms} m, late mean "
                f"gap-error amplitudes {late} m")
    if not run.stable:
        return f"not mean-square stable (abscissa {run.abscissa:.3g})"
    g = run.l2_gain
    numbers = ", ".join(f"{v:.4f}" for v in g)
    if run.string_stable is None:
        missing = ", ".join(str(k + 1) for k in np.flatnonzero(np.isnan(g)))
        late = ", ".join(f"{v:.4f}" for v in run.late_amplitude)
        return (f"not certified: the solver failed on the gain to follower(s) {missing} "
                f"(L2 gains {numbers}); late mean gap-error amplitudes {late} m")
    if run.string_stable:
        return f"string stable: L2 gains {numbers} non-increasing"
    k = int(np.flatnonzero(g[1:] > g[:-1])[0])
    return f"string unstable: L2 gains {numbers} rise from follower {k + 1} to {k + 2}"


def _cell(value: float, spec: str = ".3f") -> str:
    return "n/a" if math.isnan(value) else ("inf" if math.isinf(value) else format(value, spec))


def metrics_markdown(study: PlatoonStudy) -> str:
    """``metrics.md``: the verdicts, then the per-follower metrics.

    Examples
    --------
    >>> from mjls.platoon.study import run_study
    >>> from mjls.platoon.report import metrics_markdown
    >>> text = metrics_markdown(run_study([1], [2], n_paths=10, horizon=1.0,
    ...                   designs=["isolated PGC", "centralised PGC"]))
    >>> text.splitlines()[0]
    '# Platoon study: string stability'
    """
    lines = ["# Platoon study: string stability", "",
             f"{study.n_paths} Monte Carlo paths per run, {study.horizon:g} s, seed "
             f"{study.seed}.", "",
             "| K | scenario | design | verdict |", "|---|---|---|---|"]
    for run in study.runs:
        level = get_scenario(run.scenario).misdetection
        lines.append(f"| {run.vehicles} | {run.scenario} ({level}) | {run.design} "
                     f"| {verdict(run)} |")
    for (K, name), reason in study.unavailable.items():
        lines.append(f"| {K} | all | {name} | unavailable: {reason} |")
    lines += ["", "## Per follower", "",
              "| K | scenario | design | k | L2 gain | stationary RMS [m] | RMS gap error MC "
              "[m] | exact [m] | late amplitude [m] | min gap [m] | collisions |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in metrics_rows(study):
        lines.append(
            f"| {row['vehicles']} | {row['scenario']} | {row['design']} | {row['follower']} "
            f"| {_cell(row['l2_gain'], '.4f')} | {_cell(row['stationary_rms'])} "
            f"| {_cell(row['mc_rms_gap_error'])} | {_cell(row['exact_rms_gap_error'])} "
            f"| {_cell(row['late_amplitude'])} "
            f"| {_cell(row['min_gap'], '.2f')} | {_cell(row['collision_rate'], '.3f')} |")
    return "\n".join(lines) + "\n"
