"""Cost of a detector: the joint-chain loop and the simulated-detector controller.

Run: ``python benchmarks/bench_detector.py``.  On the ACC model with the paper's PGC
gains, each measured 7 times (min and median, seconds):

* exact analysis (``ms_stability`` + ``steady_state_moment``) of the mode-dependent loop
  (N = 2 modes) against the loop on the joint chain of a symmetric detector (N M = 4);
* a Monte Carlo of 1000 paths over 10 s at h = 0.05 s with ``StaticGain`` (the flag is the
  mode) against ``DetectorGain`` (the flag moved by a simulated detector);
* one joint-chain synthesis (``detector_pgc_synthesis``, perfect detector) against
  ``pgc_synthesis`` on the same problem;
* the detector constructors and ``Detector.joint`` at N = 25 .. 200 modes (time and
  peak memory): a dense ``jump`` of shape (N, N, M, M) would hold N^4 numbers, 1.3 GB at
  N = M = 100.

The ratios are taken within one run, so machine load affects both sides alike.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np

import mjls
from mjls.acc import INITIAL_STATE, acc_system

REPEAT = 7


def timed(func) -> tuple[float, float]:
    runs = []
    for _ in range(REPEAT):
        start = time.perf_counter()
        func()
        runs.append(time.perf_counter() - start)
    return min(runs), float(np.median(runs))


def main() -> None:
    sys = acc_system()
    K = mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0).gains
    det = mjls.Detector.symmetric(2, 0.2, 2.0)

    def exact(loop):
        return lambda: (mjls.ms_stability(loop), mjls.steady_state_moment(loop))

    h, t = 0.05, 0.05 * np.arange(201)

    def mc(controller):
        return lambda: mjls.simulate(sys, t, INITIAL_STATE, 1, n_paths=1000, rng=0,
                                     controller=controller, return_paths=False)

    pairs = [
        ("exact analysis", exact(sys.feedback(K)), exact(mjls.detector_feedback(sys, det, K))),
        ("Monte Carlo 1000 paths", mc(mjls.StaticGain(K, h)), mc(mjls.DetectorGain(det, K, h))),
        ("PGC synthesis", lambda: mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0),
         lambda: mjls.detector_pgc_synthesis(sys, mjls.Detector.perfect(2), 0.8, 0.1, 1.0)),
    ]
    print(f"{'task':<24} {'reference min/med s':>20} {'detector min/med s':>20} "
          f"{'ratio of medians':>17}")
    for name, ref, new in pairs:
        r, d = timed(ref), timed(new)
        print(f"{name:<24} {r[0]:>9.4f} {r[1]:>9.4f}  {d[0]:>9.4f} {d[1]:>9.4f}  "
              f"{d[1] / r[1]:>16.2f}")


def constructors() -> None:
    """Time and peak traced memory of building a detector and its joint chain."""
    print(f"{'detector':<22} {'N':>4} {'build s':>9} {'joint s':>9} {'joint states':>12} "
          f"{'peak MB':>8}")
    for N in (25, 50, 100, 200):
        Q = np.full((N, N), 1.0 / N)
        np.fill_diagonal(Q, 1.0 / N - 1.0)
        for name, build in (("perfect", lambda N=N: mjls.Detector.perfect(N)),
                            ("lagging", lambda N=N: mjls.Detector.lagging(N, 0.5)),
                            ("symmetric (dt = 0.1)",
                             lambda N=N: mjls.Detector.symmetric(N, 0.1, dt=0.1))):
            if name != "perfect" and N > 50:
                continue        # a joint chain of N^2 states: (N^2)^2 numbers
            P = np.eye(N) + 0.1 * Q
            tracemalloc.start()
            start = time.perf_counter()
            det = build()
            built = time.perf_counter()
            chain = det.joint(P if det.dt else Q)
            done = time.perf_counter()
            peak = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            print(f"{name:<22} {N:>4} {built - start:>9.4f} {done - built:>9.4f} "
                  f"{chain.generator.shape[0]:>12} {peak:>8.1f}")


if __name__ == "__main__":
    main()
    constructors()
