"""Import cost of mjls, each time in a fresh interpreter, next to that of python-control.

Run: ``python benchmarks/bench_import.py [--runs 9] [--source DIR ...]``.  Each run starts a
new interpreter that imports mjls alone (python-control is imported only where it is
used), and another that imports python-control alone for reference.  It reports which heavy
modules came with mjls: it must not import cvxpy, filterpy, dask or python-control, and
(the estimators import it where they use it) not ``scipy.stats`` either.  With several
``--source`` checkouts the runs alternate between them, so that their ratio is measured in
one run on a noisy machine.  Prints min and median of the runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

CODE = """
import sys, time
t0 = time.perf_counter()
import {module}
t1 = time.perf_counter()
heavy = [m for m in ("cvxpy", "filterpy", "piqp", "dask", "control", "scipy.stats")
         if m in sys.modules]
print(t1 - t0, ",".join(heavy) or "-")
"""


def one_run(source: str | None, module: str) -> tuple[float, str]:
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.path.abspath(source)
    out = subprocess.run([sys.executable, "-c", CODE.format(module=module)],
                         capture_output=True, text=True, check=True, env=env,
                         cwd=source or os.getcwd()).stdout.split()
    return float(out[0]), out[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=9)
    parser.add_argument("--source", action="append", default=None,
                        help="a checkout whose mjls to import (repeat to compare)")
    args = parser.parse_args()
    sources = args.source or [None]
    times: dict[str | None, list[float]] = {s: [] for s in sources}
    heavy: dict[str | None, str] = {}
    ctrl = []
    for _ in range(args.runs):
        ctrl.append(one_run(None, "control")[0])
        for s in sources:
            m, h = one_run(s, "mjls")
            times[s].append(m)
            heavy[s] = h
    print(f"import control: min {min(ctrl):.3f} s, median {statistics.median(ctrl):.3f} s")
    for s in sources:
        t = times[s]
        print(f"import mjls [{s or 'installed'}]: min {min(t) * 1e3:.0f} ms, "
              f"median {statistics.median(t) * 1e3:.0f} ms; heavy modules: {heavy[s]}")
    if len(sources) == 2:
        a, b = (statistics.median(times[s]) for s in sources)
        print(f"median ratio second / first: {b / a:.2f}")
    if heavy[sources[-1]] != "-":
        raise SystemExit(f"import mjls pulled in {heavy[sources[-1]]}")


if __name__ == "__main__":
    main()
