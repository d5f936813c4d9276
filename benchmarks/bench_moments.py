"""Time and peak memory of the exact mean-square analysis, and the two choices it rests on.

Run from a checkout::

    python benchmarks/bench_moments.py            # time and memory at growing size
    python benchmarks/bench_moments.py --switch   # dense vs matrix-free across DENSE_LIMIT
    python benchmarks/bench_moments.py --threads  # BLAS limited to one thread vs default
    python benchmarks/bench_moments.py --certify  # steady_state_moment vs a plain solve
    python benchmarks/bench_moments.py --stiff    # moment_response, stiff vs mild A

For each size a random mean-square-stable MJLS is analysed.  Every comparison is measured
within one run, alternating the two variants, and reported as min and median of the
repeats (``--repeat``, default 5); ratios above 1 mean the first variant is slower.  A
dense Kronecker matrix for n = 60, N = 4 would need (N n^2)^2 * 8 bytes = 1.66 GB.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np
import scipy.linalg
import scipy.sparse.linalg

import mjls
from mjls import _lyapunov, _moment_flow


def random_stable(n: int, N: int, seed: int = 0) -> mjls.MarkovJumpSystem:
    rng = np.random.default_rng(seed)
    A = [rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n) for _ in range(N)]
    Q = rng.exponential(1.0, (N, N))
    np.fill_diagonal(Q, 0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    G = [rng.standard_normal((n, 2)) for _ in range(N)]
    return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), Q, process_noise=G)


def timed(func, *args, **kwargs) -> float:
    start = time.perf_counter()
    func(*args, **kwargs)
    return time.perf_counter() - start


def compare(first, second, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """Times of two zero-argument callables, alternated ``repeat`` times after a warm-up."""
    first(), second()
    a, b = [], []
    for _ in range(repeat):
        a.append(timed(first))
        b.append(timed(second))
    return np.array(a), np.array(b)


def line(label: str, a: np.ndarray, b: np.ndarray) -> str:
    ratio = a / b
    return (f"{label:<34} {np.min(a):9.4f} {np.median(a):9.4f} | {np.min(b):9.4f} "
            f"{np.median(b):9.4f} | ratio min {np.min(a) / np.min(b):6.2f} "
            f"median {np.median(ratio):6.2f}")


def sizes_table(repeat: int) -> None:
    print(f"{'n':>3} {'N':>2} {'unknowns':>9} | {'ms_stability s':>14} {'MB':>7} | "
          f"{'steady_state s':>14} {'MB':>7} | method")
    for n in (2, 10, 30, 60):
        for N in (2, 4):
            sys = random_stable(n, N)
            t1 = min(timed(mjls.ms_stability, sys) for _ in range(repeat))
            t2 = min(timed(mjls.steady_state_moment, sys) for _ in range(repeat))
            m1, m2 = peak(mjls.ms_stability, sys), peak(mjls.steady_state_moment, sys)
            method = mjls.ms_stability(sys).method
            print(f"{n:>3} {N:>2} {N * n * n:>9} | {t1:>14.4f} {m1:>7.1f} | {t2:>14.4f} "
                  f"{m2:>7.1f} | {method}")


def peak(func, *args) -> float:
    tracemalloc.start()
    func(*args)
    out = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out / 2**20


def switch(repeat: int) -> None:
    print(f"dense vs matrix-free (DENSE_LIMIT = {_lyapunov.DENSE_LIMIT}); columns: dense "
          "min/median s | matrix-free min/median s")
    for n, N in ((6, 2), (8, 2), (10, 2), (8, 4), (12, 2), (10, 4), (14, 2), (12, 4),
                 (16, 2), (20, 2), (16, 4)):
        sys = random_stable(n, N)
        a, b = compare(lambda s=sys: mjls.ms_stability(s, method="dense"),
                       lambda s=sys: mjls.ms_stability(s, method="arnoldi"), repeat)
        print(line(f"ms_stability n={n} N={N} ({N * n * n})", a, b))
        a, b = compare(lambda s=sys: mjls.steady_state_moment(s, method="dense"),
                       lambda s=sys: mjls.steady_state_moment(s, method="iterative"), repeat)
        print(line(f"steady_state n={n} N={N} ({N * n * n})", a, b))


def threads(repeat: int) -> None:
    print("default BLAS threads vs one thread in the Krylov loops; columns: default "
          "min/median s | one thread min/median s")

    def run(func, sys, limit):
        _lyapunov.KRYLOV_BLAS_THREADS = limit
        try:
            func(sys)
        finally:
            _lyapunov.KRYLOV_BLAS_THREADS = 1

    for n, N in ((40, 2), (60, 2), (100, 2)):
        sys = random_stable(n, N)
        for name, func in (("ms_stability", lambda s: mjls.ms_stability(s, method="arnoldi")),
                           ("steady_state", lambda s: mjls.steady_state_moment(
                               s, method="iterative"))):
            a, b = compare(lambda f=func, s=sys: run(f, s, None),
                           lambda f=func, s=sys: run(f, s, 1), repeat)
            print(line(f"{name} n={n} N={N} ({N * n * n})", a, b))


def certify(repeat: int) -> None:
    print("steady_state_moment (certified solve) vs a plain dense Kronecker solve; columns: "
          "steady_state min/median s | plain solve min/median s")
    for n, N in ((10, 2), (10, 4), (10, 8)):
        sys = random_stable(n, N)
        if N * n * n > _lyapunov.DENSE_LIMIT:
            method = "dense"
        else:
            method = "auto"

        def plain(s=sys):
            pi = s.stationary_distribution()
            M = _lyapunov.operator_matrix(s)
            rhs = _lyapunov.stationary_rhs(s, pi)
            return scipy.linalg.solve(M, rhs.reshape(-1))

        a, b = compare(lambda s=sys, m=method: mjls.steady_state_moment(s, method=m), plain,
                       repeat)
        print(line(f"dense steady_state n={n} N={N} ({N * n * n})", a, b))


def stiff(repeat: int) -> None:
    """``moment_response`` at 6 time points, stiff against mild, one to four modes.

    The stiff modes have eigenvalues from -1 to -3e5 (and -1e8), the mild ones from -1 to
    -10, each mode in its own non-orthogonal basis, with process noise and a non-zero
    mean.  One mode moves by the interval maps of ``simulate``; several modes by rational
    Krylov steps when stiff (beyond ``moments.STIFF_NORM``), by ``expm_multiply`` (or a
    dense exponential up to ``DENSE_LIMIT`` unknowns) when mild.  Last, one step of
    ``expm_multiply`` against the Krylov steps at growing ``||M h||_1``, for the choice of
    ``STIFF_NORM``.
    """
    print("moment_response, t = 0..5 (6 points); columns: stiff min/median s | "
          "mild min/median s")
    t = np.linspace(0.0, 5.0, 6)
    for N, n, top in ((1, 23, 3e5), (2, 10, 1e8), (2, 23, 3e5), (3, 16, 1e8), (4, 23, 3e5),
                      (4, 23, 1e8)):
        a, b = compare(lambda N=N, n=n, top=top: mjls.moment_response(
                           stiff_loop(N, n, top), t, np.ones(n)),
                       lambda N=N, n=n: mjls.moment_response(stiff_loop(N, n, 10.0), t,
                                                             np.ones(n)), repeat)
        print(line(f"N={N} n={n} ratio {top:.0e}", a, b))
    print("one step of the two-mode moment system, n = 16; columns: expm_multiply "
          "min/median s | Krylov steps min/median s")
    for top in (1e2, 1e3, 1e4):
        sys = stiff_loop(2, 16, top)
        M = _moment_flow.augmented_matrix(sys, None, True)
        z = np.ones(M.shape[0])
        norm = abs(M).sum(axis=0).max()
        X0 = np.full((2, 16, 16), 0.5)
        a, b = compare(lambda M=M, z=z: scipy.sparse.linalg.expm_multiply(M, z),
                       lambda sys=sys, X0=X0: _moment_flow.stiff_moments(
                           sys, np.array([0.0, 1.0]), np.full(2, 0.5), X0[:, 0], X0, None),
                       repeat)
        print(line(f"||M h||_1 = {norm:.3g}", a, b))


def stiff_loop(N: int, n: int, top: float, seed: int = 0) -> mjls.MarkovJumpSystem:
    """Modes with eigenvalues from -1 to -top, each in its own basis, with noise."""
    rng = np.random.default_rng(seed)
    A = []
    for _ in range(N):
        T = np.eye(n) + 0.2 * rng.standard_normal((n, n)) / np.sqrt(n)
        J = -np.diag(np.logspace(0, np.log10(top), n)) + 0.3 * np.triu(
            rng.standard_normal((n, n)), 1)
        A.append(T @ J @ np.linalg.inv(T))
    Q = rng.exponential(1.0, (N, N))
    np.fill_diagonal(Q, 0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    G = [rng.standard_normal((n, 2)) for _ in range(N)]
    return mjls.MarkovJumpSystem(A, np.zeros((n, 1)), np.eye(n), Q, process_noise=G)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--switch", action="store_true")
    parser.add_argument("--threads", action="store_true")
    parser.add_argument("--certify", action="store_true")
    parser.add_argument("--stiff", action="store_true")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    chosen = [f for f, on in ((switch, args.switch), (threads, args.threads),
                              (certify, args.certify), (stiff, args.stiff)) if on]
    for func in chosen or [sizes_table]:
        func(args.repeat)


if __name__ == "__main__":
    main()
