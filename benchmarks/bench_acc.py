"""Wall-clock time of the full ACC case study, serial against parallel, in one run.

Target: the default run (``python -m mjls.acc``: 3 scenarios, every controller, 500 paths,
20 s horizon, figures and tables written) in under :data:`TARGET_SECONDS` seconds on a
2-core machine with the default ``--jobs`` (the number of cores).

Run as a script, ``python benchmarks/bench_acc.py [--repeat 5] [--setup robust]``: it
times the command end to end in a subprocess (interpreter start, imports, designs,
simulations, figures), alternating ``--jobs 1`` and ``--jobs <cores>`` so that both see
the same machine load, and prints min and median of each and their ratio, with the load
average.  Or with pytest-benchmark:
``pytest benchmarks/bench_acc.py --benchmark-only -p no:cacheprovider``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

TARGET_SECONDS = 10.0


def time_command(extra: list[str]) -> float:
    """Seconds taken by ``python -m mjls.acc`` (defaults plus ``extra``) in a subprocess."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        # Run from the current folder, so that ``-m`` imports the mjls found there first.
        subprocess.run([sys.executable, "-m", "mjls.acc", "--out", out, *extra], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - start


def test_full_default_study(benchmark, tmp_path):
    from mjls.acc.study import default_jobs, run_study, write_results

    def run():
        write_results(run_study(progress=None, jobs=default_jobs()), tmp_path)

    benchmark.pedantic(run, rounds=1, iterations=1)
    assert benchmark.stats.stats.max < TARGET_SECONDS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", default="continuous", choices=["continuous", "discrete"])
    parser.add_argument("--setup", default="robust", choices=["robust", "paper"])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))  # the default of --jobs
    times: dict[int, list[float]] = {1: [], cores: []}
    before = os.getloadavg()[0]
    for _ in range(args.repeat):
        for jobs in times:
            times[jobs].append(time_command(["--engine", args.engine, "--setup", args.setup,
                                             "--jobs", str(jobs)]))
    after = os.getloadavg()[0]
    for jobs, values in times.items():
        best, median = min(values), statistics.median(values)
        verdict = "" if jobs == 1 else \
            f" ({'within' if median < TARGET_SECONDS else 'OVER'} the {TARGET_SECONDS:g} s target)"
        print(f"python -m mjls.acc --setup {args.setup} --jobs {jobs}: min {best:.1f} s, "
              f"median {median:.1f} s over {len(values)} runs{verdict}")
    serial, parallel = (statistics.median(times[j]) for j in times)
    print(f"serial / parallel (medians): {serial / parallel:.2f}; min ratio "
          f"{min(times[1]) / min(times[cores]):.2f}; load average {before:.2f} -> {after:.2f} "
          f"on {cores} cores")


if __name__ == "__main__":
    main()
