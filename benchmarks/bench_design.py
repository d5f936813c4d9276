"""Time against state dimension n and number of modes N for every design and analysis call.

Each design and analysis entry point is timed on one seeded random plant per size, in its
default method beside the formulation it replaced (the single congruence SDP whose cones
grow with n N), as whole calls with their verification.  Each case runs in a child process
with a time limit; a method whose case fails or runs over the limit is not run at larger
sizes (its cost only grows), and the table says why.

Plants: ``A_i`` Gaussian / sqrt(n) shifted by +0.3 (usually unstable, stabilisable through
``m = 3`` inputs), a dense generator with rates in [0.2, 2], ``p = n / 2`` measured outputs
(the first p states) for output feedback, the disturbance entering through ``B``.  The
closed loop analysed by ``hinf_norm`` and ``ms_stability`` is the ``lqr`` loop.

Run: ``python benchmarks/bench_design.py [--timeout 60] [--csv FILE] [--quick]``; prints a
markdown table and, with ``--csv``, writes ``function, method, n, N, seconds, outcome``
rows (the documentation's scaling page plots such a file).
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import time

import numpy as np

import mjls

SIZES = [(4, 2), (8, 4), (12, 4), (16, 4), (20, 4), (20, 8)]
QUICK = [(4, 2), (8, 4)]


def plant(n: int, N: int, seed: int = 0, m: int = 3) -> mjls.MarkovJumpSystem:
    rng = np.random.default_rng([seed, n, N])
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) + 0.3 * np.eye(n)
    B = rng.standard_normal((N, n, m))
    Q = rng.uniform(0.2, 2.0, size=(N, N))
    np.fill_diagonal(Q, 0.0)
    Q -= np.diag(Q.sum(axis=1))
    p = max(1, n // 2)
    C = np.eye(n)[:p]
    return mjls.MarkovJumpSystem(A, B, C, Q, disturbance=B, process_noise=B)


def full_state(sys: mjls.MarkovJumpSystem) -> mjls.MarkovJumpSystem:
    return mjls.MarkovJumpSystem(sys.stacked.A, sys.stacked.B, np.eye(sys.nstates),
                                 sys.generator, disturbance=sys.stacked.disturbance,
                                 process_noise=sys.stacked.process_noise)


def lqr_loop(sys: mjls.MarkovJumpSystem) -> mjls.MarkovJumpSystem:
    res = mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))
    return full_state(sys).feedback(res.gains)


#: (function, method) -> call on the plant; the first method of a function is its default.
CASES = {
    ("lqr", "riccati"): lambda s: mjls.lqr(s, np.eye(s.nstates), np.eye(s.ninputs)),
    ("h2_synthesis state", "riccati"): lambda s: mjls.h2_synthesis(s, feedback="state"),
    ("h2_synthesis state", "lmi"): lambda s: mjls.h2_synthesis(s, feedback="state",
                                                              method="lmi"),
    ("hinf_synthesis state", "riccati"): lambda s: mjls.hinf_synthesis(s, feedback="state"),
    ("hinf_synthesis state", "lmi"): lambda s: mjls.hinf_synthesis(s, feedback="state",
                                                                  method="lmi"),
    ("ssc_synthesis (C = I)", "forward"): lambda s: mjls.ssc_synthesis(full_state(s),
                                                                       form="forward"),
    ("ssc_synthesis (C = I)", "congruence"): lambda s: mjls.ssc_synthesis(
        full_state(s), form="congruence"),
    ("h2_synthesis output", "forward"): lambda s: mjls.h2_synthesis(s, feedback="output",
                                                                   form="forward"),
    ("h2_synthesis output", "congruence"): lambda s: mjls.h2_synthesis(
        s, feedback="output", form="congruence"),
    ("hinf_norm", "riccati"): lambda s: mjls.hinf_norm(lqr_loop(s)),
    ("hinf_norm", "lmi"): lambda s: mjls.hinf_norm(lqr_loop(s), method="lmi"),
    ("ms_stability", "exact"): lambda s: mjls.ms_stability(lqr_loop(s)),
}


def _child(key, n, N, queue) -> None:
    sys = plant(n, N)
    start = time.perf_counter()
    try:
        CASES[key](sys)
        queue.put((time.perf_counter() - start, "ok"))
    except Exception as exc:  # the table records why a case failed
        queue.put((time.perf_counter() - start, f"{type(exc).__name__}"))


def run_case(key, n: int, N: int, timeout: float) -> tuple[float, str]:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(key, n, N, queue))
    proc.start()
    proc.join(timeout)
    if proc.is_alive():
        proc.kill()
        proc.join()
        return timeout, "over the limit"
    return queue.get() if not queue.empty() else (float("nan"), "crashed")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--csv", default=None)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    sizes = QUICK if args.quick else SIZES
    rows = []
    for key in CASES:
        stopped = ""
        for n, N in sizes:
            if stopped:
                rows.append((*key, n, N, float("nan"), f"not run ({stopped} below)"))
                continue
            seconds, outcome = run_case(key, n, N, args.timeout)
            rows.append((*key, n, N, seconds, outcome))
            if outcome != "ok":
                stopped = outcome
            print(f"{key[0]:<24} {key[1]:<11} n={n:<3} N={N:<2} {seconds:8.2f} s  {outcome}",
                  flush=True)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["function", "method", "n", "N", "seconds", "outcome"])
            writer.writerows(rows)
    header = " | ".join(f"n={n}, N={N}" for n, N in sizes)
    print(f"\n| function | method | {header} |\n|---|---|" + "---|" * len(sizes))
    for key in CASES:
        cells = [f"{s:.2f} s" if o == "ok" else o for (*k, _, _, s, o) in rows
                 if tuple(k) == key]
        print(f"| {key[0]} | {key[1]} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
