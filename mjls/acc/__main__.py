"""Command line of the ACC case study: ``python -m mjls.acc [options]``.

Runs :func:`mjls.acc.study.run_study`, writes the figures, ``metrics.csv`` and
``metrics.md`` into ``--out``, prints the designs (gains), the metrics table with its
notes and the paper's claims to standard output, in at most 100 columns
(:func:`mjls.acc.report.terminal_report`; the full-width tables are in ``metrics.md``), and
progress lines to standard error.

Every argument is checked before any work starts; a bad one ends the program with exit
status 2 and one line ``python -m mjls.acc: error: argument --flag: reason``.  The bounds
(:data:`LIMITS`) keep a run within what a workstation holds: a sample period of 1 ms to
1 s, a horizon of at most 10 minutes, at most :data:`MAX_SAMPLES` stored path samples
per job (paths times samples; about 50 bytes each), and an output folder that is, or can
be created as, a writable directory.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import textwrap
from collections.abc import Sequence
from pathlib import Path

from .model import MEASUREMENTS, SCENARIOS

PROG = "python -m mjls.acc"

#: Bounds of the numeric arguments: name -> (smallest, largest).
LIMITS = {
    "sample_period": (1e-3, 1.0),
    "horizon": (0.0, 600.0),
    "paths": (1, 1_000_000),
    "seed": (0, 2**63 - 1),
    "jobs": (1, 256),
}

#: Largest number of stored samples per job, paths x (horizon / sample period + 1).
MAX_SAMPLES = 20_000_000


def integer_argument(name: str):
    low, high = LIMITS[name]

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be within {low}..{high}, got {value}")
        return value

    return parse


def _seconds(name: str, *, open_low: bool):
    low, high = LIMITS[name]

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}"
                                             ) from None
        inside = (low < value if open_low else low <= value) and value <= high
        if not math.isfinite(value) or not inside:
            bracket = "(" if open_low else "["
            raise argparse.ArgumentTypeError(
                f"must be within {bracket}{low:g}, {high:g}] s, got {text}")
        return value

    return parse


def _parser() -> argparse.ArgumentParser:
    from .study import SETUPS, default_jobs

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Adaptive cruise control under imperfect perception: the case study of "
                    "the source paper (three scenarios, all controllers, Monte Carlo and "
                    "exact moment bands).",
    )
    add = parser.add_argument
    add("--setup", default="robust", choices=list(SETUPS),
        help="'robust' (default): every controller, white measurement noise, baselines "
             "that dead-reckon through a misdetection; 'paper': the paper's four "
             "controllers, per-sample N(0, sigma^2) noise, perception-unaware baselines")
    add("--out", default="acc-results", help="output folder (default: ./acc-results)")
    add("--paths", type=integer_argument("paths"), default=500,
        help="Monte Carlo paths per scenario and controller (default: 500)")
    add("--seed", type=integer_argument("seed"), default=0, help="seed, >= 0 (default: 0)")
    add("--scenario", default="all", choices=[str(k) for k in sorted(SCENARIOS)] + ["all"],
        help="scenario 1, 2, 3 or all (default: all)")
    add("--horizon", type=_seconds("horizon", open_low=True), default=20.0,
        help="simulated time in seconds, at most 600 (default: 20)")
    add("--sample-period", type=_seconds("sample_period", open_low=False), default=0.05,
        help="perception and control period h in seconds, 0.001 to 1 (default: 0.05)")
    add("--measurement", default=None, choices=list(MEASUREMENTS),
        help="measurement noise per sample: 'white' (covariance D D^T / h) or 'sampled' "
             "(D D^T); default: the setup's ('white' for robust, 'sampled' for paper)")
    add("--engine", default="continuous", choices=["continuous", "discrete"],
        help="simulate the continuous-time plant under the zero-order-hold controller "
             "loop (default) or its exact discrete-time equivalent at the sample times")
    add("--jobs", type=integer_argument("jobs"), default=default_jobs(),
        help="processes for the (scenario, controller) jobs; 1 runs them one after the "
             "other; the results do not depend on it (default: the number of cores)")
    return parser


def _check_grid(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    h, horizon = args.sample_period, args.horizon
    steps = round(horizon / h)
    if steps < 2 or abs(steps * h - horizon) > 1e-9 * max(1.0, horizon):
        parser.error(f"argument --horizon: must be a multiple (at least 2) of --sample-period "
                     f"({h:g} s), got {horizon:g} s")
    samples = args.paths * (steps + 1)
    if samples > MAX_SAMPLES:
        parser.error(f"argument --paths: {args.paths} paths x {steps + 1} samples = {samples} "
                     f"stored samples per job, more than the {MAX_SAMPLES} allowed (fewer "
                     "paths, a shorter --horizon or a longer --sample-period)")


def check_out(parser: argparse.ArgumentParser, text: str) -> Path:
    """The output folder must be, or be creatable as, a writable directory."""
    if not text.strip():
        parser.error("argument --out: must name a folder, got an empty path")
    folder = Path(text)
    probe = folder
    while not probe.exists():
        if probe.is_symlink():
            parser.error(f"argument --out: {probe} is a broken symbolic link")
        probe = probe.parent
    if not probe.is_dir():
        what = "is a file" if probe == folder else f"lies under the file {probe}"
        parser.error(f"argument --out: {text} {what}, not a folder")
    if not _writable(probe):
        verb = "folder is" if probe == folder else f"folder would be created in {probe}, which is"
        parser.error(f"argument --out: the {verb} not writable")
    return folder


def _writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (permissions and read-only mounts alike)."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study from command-line arguments; returns the exit status.

    Examples
    --------
    >>> import contextlib, io
    >>> from mjls.acc.__main__ import main
    >>> err = io.StringIO()
    >>> with contextlib.redirect_stderr(err):
    ...     try:
    ...         main(["--sample-period", "1e-9"])
    ...     except SystemExit as stop:
    ...         print(stop.code)
    2
    >>> err.getvalue().splitlines()[-1][:57]
    'python -m mjls.acc: error: argument --sample-period: must'
    """
    parser = _parser()
    args = parser.parse_args(argv)
    _check_grid(parser, args)
    folder = check_out(parser, args.out)
    from .report import TERMINAL_WIDTH, terminal_report
    from .study import run_study, write_results

    scenarios = sorted(SCENARIOS) if args.scenario == "all" else [int(args.scenario)]
    try:
        result = run_study(setup=args.setup, scenarios=scenarios, n_paths=args.paths,
                           horizon=args.horizon, sample_period=args.sample_period,
                           measurement=args.measurement, seed=args.seed, engine=args.engine,
                           jobs=args.jobs)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        files = write_results(result, folder, jobs=args.jobs)
    except OSError as exc:
        parser.exit(1, f"{PROG}: error: argument --out: could not write the results: {exc}\n")
    print(terminal_report(result))
    print()
    print(textwrap.fill(f"wrote {len(files)} files to {folder}: "
                        + ", ".join(f.name for f in files), TERMINAL_WIDTH,
                        subsequent_indent="  ", break_on_hyphens=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
