"""Time of ``mjls.tune`` against the number of states n and modes N, and its cost per iteration.

Each instance is a random continuous-time MJLS whose open loop is mean-square stable
(Gaussian A_i scaled by 1/sqrt(n) and shifted by -1.5 I, rates uniform in [0.5, 2]), with
m = 2 inputs, process noise I and weights I; it is tuned with mode-dependent state feedback
from the zero gain (``initial``, ``restarts=0``), so that the optimum is the one of
``mjls.lqr`` and the run has to travel to it.  For each (n, N) the script prints the best of
``--repeat`` runs of

* ``tune``: the whole call (starts, BFGS, exact verification) and its BFGS iterations;
* ``eval``: one exact cost-and-gradient evaluation (one LU factorisation of the dense
  N n^2 x N n^2 second-moment operator, the forward, certificate and adjoint solves);
* ``lqr``: ``mjls.lqr`` on the same problem (coupled Riccati sweeps and Newton-Kleinman);
* the relative gap between the tuned cost and the LQ cost.

An evaluation costs O((N n^2)^3) (the dense LU), an ``lqr`` iteration O(N n^3) per
Lyapunov sweep: tuning is for structures that ``lqr`` cannot give (output feedback, masks,
detector-indexed or shared gains), not a replacement for it.  Run as
``python benchmarks/bench_tune.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import mjls
from mjls.tuning.problem import TuneProblem

SIZES = ((2, 2), (4, 2), (8, 2), (12, 2), (16, 2), (20, 2), (4, 4), (8, 4), (4, 8), (8, 8))


def instance(n: int, N: int, m: int = 2, seed: int = 0) -> mjls.MarkovJumpSystem:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
    chain = rng.uniform(0.5, 2.0, (N, N))
    np.fill_diagonal(chain, 0.0)
    np.fill_diagonal(chain, -chain.sum(axis=1))
    B = rng.standard_normal((N, n, m))
    return mjls.MarkovJumpSystem(list(A), list(B), np.eye(n), chain, process_noise=np.eye(n))


def best(fn, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def run(n: int, N: int, repeat: int) -> str:
    sys = instance(n, N)
    m = sys.ninputs
    zero = np.zeros((N, m, n))
    t_tune, res = best(lambda: mjls.tune(sys, feedback="state", initial=zero, restarts=0),
                       repeat)
    cost = TuneProblem(sys, "state", None, None, None, None, None, "white", None).costs[0]
    K = np.stack(res.gains)
    t_eval, _ = best(lambda: cost.evaluate(K), max(repeat, 5))
    t_lqr, lq = best(lambda: mjls.lqr(sys, np.eye(n), np.eye(m)), repeat)
    optimum = cost.evaluate(np.stack(lq.gains), gradient=False).cost
    gap = res.norm**2 / optimum - 1
    return (f"n={n:3d} N={N:2d} unknowns={N * n * n:5d}  tune {t_tune:7.3f} s "
            f"({res.iterations:3d} it, {1e3 * t_tune / max(res.iterations, 1):7.2f} ms/it)  "
            f"eval {1e3 * t_eval:8.3f} ms  lqr {1e3 * t_lqr:8.2f} ms  gap {gap:.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    for n, N in SIZES:
        print(run(n, N, args.repeat), flush=True)


def test_tune_benchmark(benchmark):
    sys = instance(6, 2)
    benchmark(lambda: mjls.tune(sys, feedback="state", initial=np.zeros((2, 2, 6)),
                                restarts=0))


if __name__ == "__main__":
    main()
