"""Time of the H-infinity and H2 analysis and synthesis.

Run: ``python benchmarks/bench_hinf.py [repeats]`` (default 5).  Measurements, each the
min and median wall time over the repeats, verification included:

1. :func:`mjls.hinf_norm` of a random mean-square stable loop with n = 10, N = 4, l = 2
   disturbance inputs, continuous and discrete time (two SDPs, the exact lower value);
2. :func:`mjls.hinf_synthesis` (state feedback, m = 3) for an open loop with n = 10,
   N = 4, continuous time, including the independent analysis of the achieved loop;
3. the ACC H-infinity design (:func:`mjls.acc.hinf.hinf_design`);
4. H2 state feedback (:func:`mjls.h2_synthesis`) against the coupled Riccati solver
   :func:`mjls.lqr` on the same n = 10, N = 4 system: the time ratio, measured in one run,
   and the largest gain difference.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

import mjls
from mjls.acc.hinf import hinf_design


def chain(rng, N: int, discrete: bool) -> np.ndarray:
    if discrete:
        return rng.dirichlet(2 * np.ones(N), size=N)
    Q = rng.uniform(0.2, 2.0, (N, N))
    np.fill_diagonal(Q, 0.0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def stable_loop(discrete: bool, seed: int = 0, n: int = 10, N: int = 4, l: int = 2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n)) / np.sqrt(n)
    for i in range(N):
        eig = np.linalg.eigvals(A[i])
        A[i] = 0.8 * A[i] / np.abs(eig).max() if discrete \
            else A[i] - (eig.real.max() + 0.5) * np.eye(n)
    return mjls.MarkovJumpSystem(A, rng.standard_normal((N, n, l)),
                                 rng.standard_normal((N, 2, n)), chain(rng, N, discrete),
                                 dt=1.0 if discrete else 0.0)


def open_loop(seed: int = 1, n: int = 10, N: int = 4, m: int = 3):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n)) / np.sqrt(n)
    B = rng.standard_normal((N, n, m))
    return mjls.MarkovJumpSystem(A, B, np.eye(n), chain(rng, N, False),
                                 process_noise=np.eye(n),
                                 disturbance=rng.standard_normal((N, n, 2)))


def timed(func, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - start)
    return min(times), statistics.median(times), out


def report(label: str, stats) -> None:
    print(f"{label:<48s} min {stats[0]:7.3f} s   median {stats[1]:7.3f} s")


def main(repeat: int = 5) -> None:
    for discrete in (False, True):
        loop = stable_loop(discrete)
        stats = timed(lambda loop=loop: mjls.hinf_norm(loop), repeat)
        cert = stats[2]
        lo, hi = cert.bracket
        report(f"hinf_norm n=10 N=4 ({'discrete' if discrete else 'continuous'})", stats)
        print(f"    norm {cert.norm:.6g}, bracket width {(hi - lo) / hi:.1e}, "
              f"verified {cert.verified}")
    plant = open_loop()
    stats = timed(lambda: mjls.hinf_synthesis(plant), repeat)
    report("hinf_synthesis state feedback n=10 N=4 m=3", stats)
    res = stats[2]
    print(f"    optimum {res.optimum:.5g}, level {res.level:.5g}, achieved {res.norm:.5g}")
    stats = timed(hinf_design, repeat)
    report("ACC H-infinity design (output feedback)", stats)
    print(f"    gains {[np.round(K, 3).tolist() for K in stats[2].gains]}, gap-error norm "
          f"{stats[2].gap_norm.norm:.4g}")
    h2, lq = [], []
    for _ in range(repeat):    # interleaved: the ratio is measured within one run
        start = time.perf_counter()
        res = mjls.h2_synthesis(plant)
        h2.append(time.perf_counter() - start)
        start = time.perf_counter()
        ref = mjls.lqr(plant, np.eye(10), np.eye(3))
        lq.append(time.perf_counter() - start)
    report("h2_synthesis state feedback n=10 N=4 m=3", (min(h2), statistics.median(h2)))
    report("lqr (coupled Riccati), same system", (min(lq), statistics.median(lq)))
    ratios = [a / b for a, b in zip(h2, lq, strict=True)]
    diff = np.max(np.abs(np.stack(res.gains) - np.stack(ref.gains)))
    print(f"    time ratio h2_synthesis / lqr: min {min(ratios):.1f}, median "
          f"{statistics.median(ratios):.1f}; largest gain difference {diff:.1e}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
