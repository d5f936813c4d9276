"""Command line of the platoon study: ``python -m mjls.platoon [options]``.

Runs :func:`mjls.platoon.study.run_study`, writes the figures, ``metrics.csv`` and
``metrics.md`` into ``--out``, prints the designs, the verdicts and progress lines (standard
error).  The arguments are checked as those of ``python -m mjls.acc`` (the same limits for
``--paths``, ``--seed`` and ``--jobs``, and the same checks of the output folder); a bad one
ends the program with exit status 2 and one line
``python -m mjls.platoon: error: argument --flag: reason``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..acc.__main__ import MAX_SAMPLES, check_out, integer_argument
from ..acc.model import SCENARIOS
from .model import MAX_VEHICLES

PROG = "python -m mjls.platoon"

#: Horizon of every run (s) and the grid's number of samples.
HORIZON, SAMPLES = 20.0, 401

#: Largest platoon of the study: the certified gains of 2^8 = 256 joint modes already take
#: hours with the SDP-based ``mjls.hinf_norm``.
MAX_STUDY_VEHICLES = 8


def _vehicles(text: str) -> list[int]:
    values = []
    for item in text.split(","):
        try:
            K = int(item, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected platoon sizes like 3 or 3,4, got {text!r}") from None
        if not 1 <= K <= min(MAX_VEHICLES, MAX_STUDY_VEHICLES):
            raise argparse.ArgumentTypeError(
                f"must be within 1..{min(MAX_VEHICLES, MAX_STUDY_VEHICLES)}, got {K}")
        values.append(K)
    return sorted(set(values))


def _parser() -> argparse.ArgumentParser:
    from ..acc.study import default_jobs

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="A platoon under imperfect perception: string stability, stationary "
                    "gap errors and Monte Carlo bands of four controllers.")
    add = parser.add_argument
    add("--vehicles", type=_vehicles, default=[3, 4],
        help="number of followers K, or several separated by commas (default: 3,4)")
    add("--out", default="platoon-results", help="output folder (default: ./platoon-results)")
    add("--paths", type=integer_argument("paths"), default=300,
        help="Monte Carlo paths per platoon size, scenario and design (default: 300)")
    add("--seed", type=integer_argument("seed"), default=0, help="seed, >= 0 (default: 0)")
    add("--scenario", default="all", choices=[str(k) for k in sorted(SCENARIOS)] + ["all"],
        help="ACC scenario 1, 2, 3, or all = 2 and 3 (leader acceleration sin t, low and "
             "high misdetection rate; default: all)")
    add("--jobs", type=integer_argument("jobs"), default=default_jobs(),
        help="processes for the runs; the results do not depend on it (default: the number "
             "of cores)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study from command-line arguments; returns the exit status.

    Examples
    --------
    >>> import contextlib, io
    >>> from mjls.platoon.__main__ import main
    >>> err = io.StringIO()
    >>> with contextlib.redirect_stderr(err):
    ...     try:
    ...         main(["--vehicles", "0"])
    ...     except SystemExit as stop:
    ...         print(stop.code)
    2
    >>> err.getvalue().splitlines()[-1]
    'python -m mjls.platoon: error: argument --vehicles: must be within 1..8, got 0'
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.paths * SAMPLES > MAX_SAMPLES:
        parser.error(f"argument --paths: {args.paths} paths x {SAMPLES} samples is more than "
                     f"the {MAX_SAMPLES} stored samples allowed per run")
    folder = check_out(parser, args.out)
    from .report import verdict
    from .study import DEFAULT_SCENARIOS, run_study, write_results

    scenarios = DEFAULT_SCENARIOS if args.scenario == "all" else [int(args.scenario)]
    study = run_study(args.vehicles, scenarios, n_paths=args.paths, horizon=HORIZON,
                      seed=args.seed, jobs=args.jobs, progress=True)
    try:
        files = write_results(study, folder)
    except OSError as exc:
        parser.exit(1, f"{PROG}: error: argument --out: could not write the results: {exc}\n")
    print("Designs")
    for (K, name), design in study.designs.items():
        print(f"  K = {K} {name}: {design}")
    for (K, name), reason in study.unavailable.items():
        print(f"  K = {K} {name}: unavailable ({reason})")
    print()
    for run in study.runs:
        print(f"K = {run.vehicles} scenario {run.scenario} {run.design}: {verdict(run)}")
    print()
    print(f"wrote {len(files)} files to {folder}: " + ", ".join(f.name for f in files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
