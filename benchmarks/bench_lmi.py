"""Time of the LMI syntheses and of a parametrised design sweep.

Run: ``python benchmarks/bench_lmi.py``.  Four measurements:

1. one PGC solve (problem 39) for the ACC system, gamma_bar = (0.8, 0.1, 1);
2. the same for a random system with n = 10, N = 4, m = p = 3 (C_i = [I 0]: the first
   three states are measured; the rest are stable and not driven by the measured ones, so
   static output feedback can stabilise it);
3. a 50-point sweep of gamma1_bar: :func:`mjls.pgc_sweep` (problem built once with
   ``cvxpy.Parameter``, re-solved) against :func:`mjls.pgc_synthesis` called per point
   (problem rebuilt every time).  Both verify every point in full.  Target: the sweep at
   least 3 times faster, with the same gains to 1e-6;
4. Proposition 1 (:func:`mjls.ubs_analysis`) on the ACC loop and on the n = 10 loop, with
   both objectives (``'bound'`` re-solves one parametrised problem some 20 times);
5. the discrete-time counterparts on the ACC plant sampled at h = 0.05 s (the study's
   period): one PGC solve with the decay per step 1 - exp(-0.8 h), and Proposition 1 on
   its loop.

Dense linear algebra is timed single-threaded when the BLAS threads are pinned
(``OMP_NUM_THREADS=1``); on a shared machine multithreaded eigenvalue solves vary by an
order of magnitude from run to run.

Times are the best of a few repeats, wall clock, including the floating-point
verification; ``solve`` is the part spent in ``cvxpy.Problem.solve`` (compilation and
solver).
"""

from __future__ import annotations

import functools
import time

import numpy as np

import mjls


def acc() -> mjls.MarkovJumpSystem:
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
        [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])


def medium(seed: int = 0, n: int = 10, N: int = 4, m: int = 3, p: int = 3):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(0.2, 2.0, (N, N))
    np.fill_diagonal(Q, 0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    A = []
    for _ in range(N):
        Ai = rng.standard_normal((n, n)) / np.sqrt(n)
        Ai[p:, :p] = 0
        Ai[p:, p:] -= 1.5 * np.eye(n - p)
        Ai[:p, :p] += 0.5 * np.eye(p)
        A.append(Ai)
    B = [np.vstack([np.eye(m) + 0.3 * rng.standard_normal((m, m)),
                    0.3 * rng.standard_normal((n - p, m))]) for _ in range(N)]
    C = np.hstack([np.eye(p), np.zeros((p, n - p))])
    return mjls.MarkovJumpSystem(A, B, C, Q, noise=[0.1 * np.eye(p)] * N)


def best_of(func, repeat: int):
    """Shortest wall time over ``repeat`` calls, and the output of that call."""
    best, out = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        result = func()
        elapsed = time.perf_counter() - start
        if elapsed < best:
            best, out = elapsed, result
    return best, out


def synthesis(label: str, sys: mjls.MarkovJumpSystem, design, repeat: int) -> None:
    elapsed, res = best_of(lambda: mjls.pgc_synthesis(sys, *design), repeat)
    print(f"{label:<28} total {elapsed:8.3f} s   solve {res.solve_time:8.3f} s   "
          f"abscissa {res.abscissa:+.3f}   proven/exact {res.conservatism:.3g}")


def analysis(label: str, cl: mjls.MarkovJumpSystem, repeat: int) -> None:
    for objective in ("gamma3", "bound"):
        elapsed, cert = best_of(functools.partial(mjls.ubs_analysis, cl, objective=objective),
                                repeat)
        print(f"{label + ' ' + objective:<28} total {elapsed:8.3f} s   solve "
              f"{cert.solve_time:8.3f} s   bound/exact {cert.conservatism:.3g}")


def sweep(sys: mjls.MarkovJumpSystem, gamma1: np.ndarray, repeat: int) -> None:
    t_param, swept = best_of(lambda: mjls.pgc_sweep(sys, gamma1, 0.1, 1.0), repeat)

    def rebuilt():
        out = []
        for g1 in gamma1:
            try:
                out.append(mjls.pgc_synthesis(sys, g1, 0.1, 1.0))
            except mjls.InfeasibleError:
                out.append(None)
        return out

    t_rebuild, alone = best_of(rebuilt, repeat)
    same_pattern = [r is None for r in swept.results] == [r is None for r in alone]
    diff = max(np.abs(np.stack(a.gains) - np.stack(b.gains)).max()
               for a, b in zip(swept.results, alone, strict=True) if a is not None)
    feasible = sum(r is not None for r in swept.results)
    print(f"{len(gamma1)}-point gamma1 sweep ({feasible} feasible), DPP: {swept.is_dpp}")
    print(f"  parametrised  {t_param:8.3f} s")
    print(f"  rebuilt       {t_rebuild:8.3f} s   speed-up {t_rebuild / t_param:.1f}x")
    print(f"  same feasible points: {same_pattern}; max |gain difference| {diff:.1e}")


def main() -> None:
    mjls.pgc_synthesis(acc(), 0.8, 0.1, 1.0)  # import cvxpy and warm caches once
    synthesis("ACC PGC (n=2, N=2)", acc(), (0.8, 0.1, 1.0), repeat=5)
    synthesis("PGC n=10, N=4, m=p=3", medium(), (0.1, 0.1, 1.0), repeat=3)
    gains = [[[0, -2.52]], [[-2.61, -1.76]]]
    analysis("UBS ACC", acc().feedback(gains), repeat=3)
    analysis("UBS n=10", mjls.pgc_synthesis(medium(), 0.1, 0.1, 1.0).closed_loop, repeat=1)
    sweep(acc(), np.geomspace(0.05, 2.0, 50), repeat=3)
    h = 0.05
    sampled = mjls.discretize(acc(), h)
    synthesis("discrete ACC PGC (h=0.05)", sampled, (1 - np.exp(-0.8 * h), 0.1, 1.0),
              repeat=5)
    analysis("discrete UBS ACC",
             mjls.pgc_synthesis(sampled, 1 - np.exp(-0.8 * h), 0.1, 1.0).closed_loop,
             repeat=3)


if __name__ == "__main__":
    main()
