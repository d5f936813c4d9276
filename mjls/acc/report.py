"""The report of the ACC study: the paper's claims checked against the metrics, and ``metrics.md``.

:func:`paper_claims` states each claim of the paper's Section 5 about its Figures 2, 3
and 5 as a criterion on the metrics of :mod:`mjls.acc.metrics` and says, from the
numbers of a :class:`~mjls.acc.study.StudyResult`, whether it holds.  Nothing is
hard-coded: a claim whose scenarios or controllers were not run is "not evaluated".

The criteria (the paper argues from the plotted mean and std bands; these are the
closest statements on the metrics):

1. *PGC converges fastest with the best steady-state accuracy* (scenarios 1 and 2):
   PGC has the smallest RMS gap error over the steady-state window, and a settling time
   no later than any of IDM, RBC, LBC (a controller that never settles counts as
   infinitely slow; if PGC never settles the claim fails).
2. *PGC is the smoothest* (every scenario run): PGC has the smallest RMS jerk of the four.
3. *LBC is the jerkiest* (every scenario run): LBC has the largest RMS jerk of the four.
4. *Under high misdetection only PGC stays stable* (scenario 3): no PGC path collides,
   and each of IDM, RBC, LBC collides on at least half of its paths.
5. *The others collide around 4 and 7 s* (scenario 3): the median first-collision time
   of each of IDM, RBC, LBC lies within 3-8 s.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .baselines import IDMParameters, RuleParameters
from .metrics import METRIC_COLUMNS, ACCMetrics
from .model import get_scenario
from .setting import ACCEL_LIMITS

if TYPE_CHECKING:
    from .study import ControllerRun, StudyResult

__all__ = ["Claim", "claims_table", "describe_designs", "metrics_report", "paper_claims",
           "terminal_report"]

#: Widest line that :func:`terminal_report` prints (``metrics.md`` keeps the full table).
TERMINAL_WIDTH = 100

#: Short terminal headers of the metrics (:data:`~mjls.acc.metrics.METRIC_COLUMNS` order)
#: and the legend that explains them.
_SHORT = {"rms_gap_error": "rms e", "ss_mean_gap_error": "mean e", "ss_std_gap_error": "std e",
          "settling_time": "settle", "rms_accel": "rms u", "rms_jerk": "jerk",
          "peak_accel": "peak u", "collision_rate": "coll", "median_collision_time": "t coll"}

_OTHERS = ("IDM", "RBC", "LBC")
_FOUR = ("PGC", *_OTHERS)
HOLDS, FAILS, UNKNOWN = "holds", "does not hold", "not evaluated"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, its criterion on the metrics, and the verdict.

    Attributes
    ----------
    claim : str
    criterion : str
    verdict : {'holds', 'does not hold', 'not evaluated'}
    measured : str
        The numbers the verdict rests on.

    Examples
    --------
    >>> from mjls.acc.report import Claim
    >>> Claim("PGC is the smoothest", "smallest RMS jerk", "holds", "12 vs 24 m/s^3").verdict
    'holds'
    """

    claim: str
    criterion: str
    verdict: str
    measured: str


def _table(result: StudyResult) -> dict[tuple[int, str], ACCMetrics]:
    return {(r.scenario, r.controller): r.metrics for r in result.runs}


def _have(table: dict, scenarios: Sequence[int], names: Sequence[str]) -> list[int]:
    return [s for s in scenarios if all((s, c) in table for c in names)]


def _settle(m: ACCMetrics) -> float:
    return math.inf if math.isnan(m.settling_time) else m.settling_time


def _fmt_s(value: float) -> str:
    return "never" if math.isinf(value) or math.isnan(value) else f"{value:.2f} s"


def _fastest(table: dict, scenarios: list[int]) -> tuple[bool, str]:
    ok, parts = True, []
    for s in scenarios:
        pgc = table[s, "PGC"]
        rms_other = min(_OTHERS, key=lambda c: table[s, c].rms_gap_error)
        settle_other = min(_OTHERS, key=lambda c: _settle(table[s, c]))
        good = (pgc.rms_gap_error < table[s, rms_other].rms_gap_error
                and _settle(pgc) <= _settle(table[s, settle_other])
                and not math.isinf(_settle(pgc)))
        ok &= good
        best = _settle(table[s, settle_other])
        rival = "no other settles" if math.isinf(best) else \
            f"best other {settle_other} {_fmt_s(best)}"
        parts.append(
            f"scenario {s}: PGC settles {_fmt_s(_settle(pgc))} ({rival}), RMS "
            f"{pgc.rms_gap_error:.3f} m (best other {rms_other} "
            f"{table[s, rms_other].rms_gap_error:.3f} m)")
    return ok, "; ".join(parts)


def _jerk(table: dict, scenarios: list[int], who: str, largest: bool) -> tuple[bool, str]:
    """Whether ``who`` has the largest (smallest) RMS jerk of the four, with its rank."""
    ok, parts = True, []
    word = "largest" if largest else "smallest"
    for s in scenarios:
        ranked = sorted(_FOUR, key=lambda c: table[s, c].rms_jerk, reverse=largest)
        place = ranked.index(who)
        mine = table[s, who].rms_jerk
        ok &= place == 0 and table[s, ranked[1]].rms_jerk != mine
        if place == 0:
            rival = f"next {ranked[1]} {table[s, ranked[1]].rms_jerk:.1f}"
            parts.append(f"scenario {s}: {who} {mine:.1f} ({word}), {rival} m/s^3")
        else:
            top = f"{word} {ranked[0]} {table[s, ranked[0]].rms_jerk:.1f}"
            parts.append(f"scenario {s}: {who} {mine:.1f} ({_ORDINALS[place]} {word} of 4), "
                         f"{top} m/s^3")
    return ok, "; ".join(parts)


_ORDINALS = ("1st", "2nd", "3rd", "4th")


def _collisions(m: ACCMetrics) -> str:
    when = "" if math.isnan(m.median_collision_time) else \
        f" (median {m.median_collision_time:.1f} s)"
    return f"{m.collision_rate:.1%}{when}"


def _stable(table: dict) -> tuple[bool, str]:
    pgc = table[3, "PGC"]
    ok = pgc.collision_rate == 0.0 and all(table[3, c].collision_rate >= 0.5 for c in _OTHERS)
    text = ", ".join(f"{c} {_collisions(table[3, c])}" for c in _FOUR)
    return ok, "paths colliding: " + text


def _collision_times(table: dict) -> tuple[bool, str]:
    times = {c: table[3, c].median_collision_time for c in _OTHERS}
    ok = all(not math.isnan(t) and 3.0 <= t <= 8.0 for t in times.values())
    return ok, ", ".join(f"{c} {_fmt_s(t)}" for c, t in times.items()) + " (median first contact)"


def paper_claims(result: StudyResult) -> list[Claim]:
    """The paper's claims about its Figures 2, 3 and 5, each checked on ``result``.

    Parameters
    ----------
    result : StudyResult

    Returns
    -------
    list of Claim
        In the order of the module docstring.

    Examples
    --------
    >>> from mjls.acc.report import paper_claims
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["PGC", "IDM", "RBC", "LBC"], n_paths=10,
    ...                 horizon=2.0, progress=None)
    >>> claims = paper_claims(res)
    >>> len(claims), claims[3].verdict
    (5, 'not evaluated')
    >>> claims[1].verdict in ("holds", "does not hold")
    True
    """
    table = _table(result)
    ran = sorted({r.scenario for r in result.runs})
    low, every, high = _have(table, [1, 2], _FOUR), _have(table, ran, _FOUR), \
        _have(table, [3], _FOUR)
    specs = [
        ("PGC converges fastest with the best steady-state accuracy (scenarios 1, 2)",
         "smallest RMS gap error over the steady-state window, and settles no later than "
         "IDM, RBC, LBC; never settling counts as infinitely slow, so the claim fails if "
         "PGC never settles", low, lambda: _fastest(table, low)),
        ("PGC is the smoothest", "smallest RMS jerk of the four, every scenario", every,
         lambda: _jerk(table, every, "PGC", largest=False)),
        ("LBC is the jerkiest", "largest RMS jerk of the four, every scenario", every,
         lambda: _jerk(table, every, "LBC", largest=True)),
        ("under high misdetection only PGC stays stable (scenario 3)",
         "no PGC path collides; IDM, RBC, LBC each collide on >= 50 % of the paths", high,
         lambda: _stable(table)),
        ("the others collide around 4 and 7 s (scenario 3)",
         "median first collision of IDM, RBC, LBC within 3-8 s", high,
         lambda: _collision_times(table)),
    ]
    claims = []
    for claim, criterion, scenarios, check in specs:
        if not scenarios:
            claims.append(Claim(claim, criterion, UNKNOWN, "scenario or controllers not run"))
            continue
        ok, measured = check()
        claims.append(Claim(claim, criterion, HOLDS if ok else FAILS, measured))
    return claims


def claims_table(claims: Sequence[Claim]) -> str:
    """The claims as a Markdown table: claim, criterion, verdict, measured.

    Examples
    --------
    >>> from mjls.acc.report import Claim, claims_table
    >>> print(claims_table([Claim("c", "k", "holds", "1 m")]).splitlines()[2])
    | c | k | holds | 1 m |
    """
    lines = ["| paper's claim | criterion on the metrics | verdict | measured |",
             "| --- | --- | --- | --- |"]
    lines += [f"| {c.claim} | {c.criterion} | {c.verdict} | {c.measured} |" for c in claims]
    return "\n".join(lines)


def _unlimited_note(result: StudyResult) -> str:
    free = sorted({r.controller for r in result.runs if r.limits is None})
    if not free:
        return ""
    peaks = ", ".join(f"{r.controller} {r.metrics.peak_accel:.1f}" for r in result.runs
                      if r.limits is None and r.scenario == result.config["scenarios"][0])
    return (f"Not limited: {', '.join(free)}.  These controllers are exactly the linear loops "
            "the analysis covers (u = K y, or K on the filter's estimate), so no acceleration "
            "limit is applied; their peak abs(accel) (here, first scenario: "
            f"{peaks} m/s^2) is what that linear loop commands, mostly in the first samples "
            "(10 m behind and 4 m/s slower at t = 0) and on noisy samples.  A car could "
            "not follow such peaks; the limited controllers stay within their range.")


def describe_designs(runs: Sequence[ControllerRun]) -> dict[str, str]:
    """Text lines describing the designs of a study's runs (gains, policy, parameters).

    Parameters
    ----------
    runs : sequence of ControllerRun

    Returns
    -------
    dict of str to str

    Examples
    --------
    >>> from mjls.acc.report import describe_designs
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["PGC", "RBC"], n_paths=4, horizon=1.0,
    ...                 progress=None)
    >>> lines = describe_designs(res.runs)
    >>> lines["PGC"][:22], sorted(lines)[-1]
    ('K_0 = [[0.0, -2.5195]]', 'limits')
    """
    lines: dict[str, str] = {}
    with np.printoptions(precision=4, suppress=True):
        seen = set()
        for r in runs:
            if r.gains is not None and r.controller not in seen:
                seen.add(r.controller)
                lines[r.controller] = "; ".join(
                    f"K_{i} = {np.asarray(k).round(4).tolist()}" for i, k in enumerate(r.gains))
        for r in runs:
            if r.abscissa is not None:
                lines[f"{r.controller} sampled loop, scenario {r.scenario}"] = (
                    f"exact mean-square decay rate {r.abscissa:+.3f} 1/s")
    names = {r.controller for r in runs}
    if "IDM" in names:
        p = IDMParameters.adapted()
        lines["IDM"] = (f"v0 = {p.desired_speed:.2f} m/s, T = {p.time_gap:.4f} s, "
                        f"s0 = {p.jam_distance} m, a = {p.max_acceleration} m/s^2, "
                        f"b = {p.comfortable_deceleration} m/s^2, delta = {p.exponent:g}")
    if "RBC" in names:
        lines["RBC"] = str(RuleParameters())
    if names & {"IDM", "RBC", "LBC"}:
        lines["limits"] = f"IDM, RBC, LBC accelerations limited to {list(ACCEL_LIMITS)} m/s^2"
    return lines


def _definitions(window: tuple[float, float]) -> str:
    return (
        "Gap error = gap - 5 m (negative: too close).  RMS, mean and std of the gap error: "
        f"pooled over the paths and the steady-state window {window[0]:g}-{window[1]:g} s "
        "(the last half of the run).  Settling time: first time after which the Monte Carlo "
        "mean gap error stays within 0.25 m (5 % of the initial 5 m error) to the end, "
        "reported only if that holds over at least the last half of the run (n/a: it does "
        "not).  RMS accel and jerk ((u_k - u_(k-1)) / h) and peak abs(accel): all paths and "
        "samples.  Collision: gap <= 0 at a sample time; the share of paths, and the median "
        "over colliding paths of the first contact time.")


def _steady_window(result: StudyResult) -> tuple[float, float]:
    return result.runs[0].metrics.steady_window if result.runs else (math.nan, math.nan)


def _wrap(text: str, indent: str = "", later: str | None = None) -> list[str]:
    return textwrap.wrap(text, TERMINAL_WIDTH, initial_indent=indent,
                         subsequent_indent=indent if later is None else later,
                         break_on_hyphens=False) or [""]


def _terminal_metrics(result: StudyResult) -> list[str]:
    """The metrics as an aligned text table, one block per scenario, short headers."""
    header = ["controller", *(_SHORT[f] for f, _, _ in METRIC_COLUMNS)]
    body = []
    for r in result.runs:
        name = r.controller + ("*" if r.limits is None else "")
        body.append((r.scenario, [name] + [
            "n/a" if math.isnan(getattr(r.metrics, f)) else format(getattr(r.metrics, f), spec)
            for f, _, spec in METRIC_COLUMNS]))
    widths = [max(len(row[k]) for row in [header] + [cells for _, cells in body])
              for k in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join([cells[0].ljust(widths[0])]
                         + [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)])

    out, last = [], None
    for scenario, cells in body:
        if scenario != last:
            out += ([""] if last is not None else []) + [
                f"Scenario {scenario}: {get_scenario(scenario).title}", line(header)]
            last = scenario
        out.append(line(cells))
    return out


def terminal_report(result: StudyResult) -> str:
    """What ``python -m mjls.acc`` prints: designs, metrics, notes and claims in 100 columns.

    The same numbers as ``metrics.md`` (:func:`metrics_report`), with short headers
    explained in a legend, the note on the controllers that are not limited, and the
    claims as wrapped paragraphs instead of wide Markdown tables.  No line is longer than
    :data:`TERMINAL_WIDTH`.

    Examples
    --------
    >>> from mjls.acc.report import TERMINAL_WIDTH, terminal_report
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["PGC", "RBC"], n_paths=4, horizon=1.0,
    ...                 progress=None)
    >>> text = terminal_report(res)
    >>> max(map(len, text.splitlines())) <= TERMINAL_WIDTH, "PGC*" in text
    (True, True)
    >>> "Not limited: PGC" in text
    True
    """
    window = _steady_window(result)
    span = _window_text(window)
    out = ["Designs"]
    for key, value in result.designs.items():
        out += _wrap(f"{key}: {value}", "  ", "      ")
    out += ["", "Metrics (full table and definitions: metrics.md)", ""]
    out += _terminal_metrics(result)
    legend = (f"e = gap error = gap - 5 m [m] (negative: too close); rms, mean and std e over "
              f"{span}; settle: settling time [s], mean e within 0.25 m to the end (n/a: "
              "never); rms u, peak u: acceleration [m/s^2]; jerk: RMS jerk [m/s^3]; coll: "
              "share of paths with gap <= 0; t coll: median first collision [s]; *: no "
              "acceleration limit (note).")
    out += ["", *_wrap(legend)]
    note = _unlimited_note(result)
    if note:
        out += ["", *_wrap(note)]
    out += ["", "The paper's claims"]
    for k, c in enumerate(paper_claims(result), start=1):
        out += ["", *_wrap(f"{k}. {c.claim}: {c.verdict.upper()}", "", "   ")]
        out += _wrap(f"criterion: {c.criterion}", "   ", "      ")
        out += _wrap(f"measured: {c.measured}", "   ", "      ")
    return "\n".join(out)


def _window_text(window: tuple[float, float]) -> str:
    if math.isnan(window[0]):
        return "the last half of the run"
    return f"the steady-state window {window[0]:g}-{window[1]:g} s"


def metrics_report(result: StudyResult) -> str:
    """The text of ``metrics.md``: setup, metrics table, definitions, claims and designs.

    Examples
    --------
    >>> from mjls.acc.report import metrics_report
    >>> from mjls.acc.study import run_study
    >>> res = run_study(scenarios=[1], controllers=["PGC", "RBC"], n_paths=5, horizon=1.0,
    ...                 progress=None)
    >>> text = metrics_report(res)
    >>> "## The paper's claims" in text, "RMS gap error, 0.5-1 s [m]" in text
    (True, True)
    """
    c = result.config
    window = _steady_window(result)
    text = [
        f"# ACC case study: metrics (setup '{c['setup']}')",
        "",
        f"Setup '{c['setup']}': {c.get('setup_description', 'as configured')}.",
        "",
        f"{c['n_paths']} paths per scenario and controller, horizon {c['horizon']:g} s, "
        f"period {c['sample_period']:g} s, measurement model '{c['measurement']}', "
        f"seed {c['seed']}, engine '{c['engine']}'.",
        "",
        "Scenarios: " + "; ".join(f"{n}: {get_scenario(n).title}" for n in c["scenarios"]) + ".",
        "",
        result.table(),
        "",
        _definitions(window),
        "",
        _unlimited_note(result),
        "",
        "## The paper's claims",
        "",
        claims_table(paper_claims(result)),
        "",
        "## Designs",
        "",
        *[f"* {key}: {value}" for key, value in result.designs.items()],
        "",
    ]
    return "\n".join(text)
