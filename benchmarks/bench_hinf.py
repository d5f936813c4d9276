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

``python benchmarks/bench_hinf.py --riccati [repeats]`` (default 1) measures instead:

5. :func:`mjls.hinf_norm` by coupled Riccati level tests (``method='riccati'``) against the
   SDP (``method='lmi'``, up to n N = 40) for growing n and N, continuous time;
6. H-infinity state feedback by the game Riccati equations
   (``mjls.riccati._hinf_feedback.hinf_state_feedback``) against :func:`mjls.lqr` on the
   same plant (n = 20, N = 8, m = 3, continuous and discrete time): the time ratio.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

import mjls
from mjls.acc.hinf import hinf_design
from mjls.riccati._hinf_feedback import hinf_state_feedback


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


def riccati(repeat: int = 1) -> None:
    for n, N in ((4, 2), (10, 4), (20, 4), (20, 8), (40, 8)):
        loop = stable_loop(False, n=n, N=N)
        methods = ("riccati", "lmi") if n * N <= 40 else ("riccati",)
        for method in methods:
            stats = timed(lambda loop=loop, m=method: mjls.hinf_norm(loop, method=m), repeat)
            lo, hi = stats[2].bracket
            report(f"hinf_norm {method} n={n} N={N}", stats)
            print(f"    norm {hi:.8g}, bracket width {(hi - lo) / hi:.1e}")
    for discrete in (False, True):
        plant = open_loop(n=20, N=8, m=3)
        if discrete:
            A = plant.stacked.A
            rho = max(np.abs(np.linalg.eigvals(Ai)).max() for Ai in A)
            plant = mjls.MarkovJumpSystem(1.2 * A / rho, plant.stacked.B, np.eye(20),
                                          chain(np.random.default_rng(2), 8, True),
                                          disturbance=plant.stacked.disturbance, dt=1.0)
        N, n, m = 8, 20, 3
        game, lq = [], []
        for _ in range(repeat):
            start = time.perf_counter()
            res = hinf_state_feedback(plant.stacked.A, plant.stacked.B,
                                      plant.stacked.disturbance,
                                      np.repeat(np.eye(n)[None], N, 0),
                                      np.repeat(np.eye(m)[None], N, 0), plant.generator,
                                      discrete)
            game.append(time.perf_counter() - start)
            start = time.perf_counter()
            mjls.lqr(plant, np.eye(n), np.eye(m))
            lq.append(time.perf_counter() - start)
        kind = "discrete" if discrete else "continuous"
        report(f"hinf state feedback (game) n=20 N=8 m=3 {kind}", (min(game), min(game)))
        report("lqr, same plant", (min(lq), min(lq)))
        print(f"    level {res.level:.6g} (optimum >= {res.lower:.6g}), achieved "
              f"{res.norm:.6g}; time ratio {min(game) / min(lq):.1f}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--riccati":
        riccati(int(sys.argv[2]) if len(sys.argv) > 2 else 1)
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
