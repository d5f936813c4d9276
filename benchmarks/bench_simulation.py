"""Speed, accuracy and memory of the Monte Carlo engine on the ACC reference loop.

Run: ``python benchmarks/bench_simulation.py`` (add ``--quick`` for a shorter run).

The loop is the adaptive cruise control closed loop of the theory notes (section 5) with the
PGC gains K_0 = [0, -2.52], K_1 = [-2.61, -1.76] and the low-misdetection generator, from
x(0) = [-5, -4] in the detected mode, over 20 s.  Both simulators report the state on an
output grid of 0.01 s (2001 times, the resolution a band plot of a 20 s run needs).

* ``mjls.simulate``: exact chain (exponential holding times) and exact flow between jumps.
* The reference, written here: Euler-Maruyama with step 1e-3, the mode switched by a
  per-step draw from the rows of I + Q dt, vectorised over paths with per-path gathers of
  the mode's matrices.
* The lean floor, written here: one generator (PCG64, numpy's default, as the engine; and
  once with SFC64 to show what the generator alone is worth), all normals of a window of
  64 steps in one contiguous draw, one product and one per-path pick per grid step.  No
  simulator that reports every grid step from numpy can be much faster.
* The floor, written here: what any exact grid simulator must do and nothing else.  It
  draws the same normals as the engine (the same streams, blocks and batches) and per grid
  step makes the one product of ``[x, xi]`` with the per-mode one-step maps side by side
  and the per-path pick, on one BLAS thread as the engine; the modes stay at their initial
  values (no chain, no jumps).

Reported: engine against floor and against the reference, as min and median over the
repetitions of runs interleaved in one process (the ratios are what is meaningful on a
shared machine); the estimate of
E|x(20)|^2 from 2000 paths against the exact value from ``mjls.moment_response``, with its
Monte Carlo standard error; peak traced memory (``tracemalloc``) of each 500-path run;
and 100 000 paths through a two-worker ``ProcessPoolExecutor`` with
``return_paths=False``, in paths per second.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import scipy.linalg
import threadpoolctl

import mjls

HORIZON = 20.0
GRID = 0.01
EULER_STEP = 1e-3
X0 = np.array([-5.0, -4.0])
MODE0 = 1


def acc_loop() -> mjls.MarkovJumpSystem:
    sys = mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
        noise=[np.eye(2), np.diag([0.05, 0.5])], disturbance=[[0], [-1]],
        mode_names=["misdetected", "detected"],
    )
    return sys.feedback([[[0, -2.52]], [[-2.61, -1.76]]])


def euler_maruyama(cl: mjls.MarkovJumpSystem, n_paths: int, seed: int) -> np.ndarray:
    """Reference: states (n_paths, n, T) on the output grid by Euler-Maruyama."""
    rng = np.random.default_rng(seed)
    A, W = cl.stacked.A, cl.stacked.process_noise
    n, q = A.shape[1], W.shape[2]
    steps = round(HORIZON / EULER_STEP)
    every = round(GRID / EULER_STEP)
    cum = np.cumsum(np.eye(cl.nmodes) + cl.generator * EULER_STEP, axis=1)
    x = np.tile(X0, (n_paths, 1))
    r = np.full(n_paths, MODE0)
    out = np.empty((n_paths, n, steps // every + 1))
    out[:, :, 0] = x
    sq = np.sqrt(EULER_STEP)
    for k in range(1, steps + 1):
        dw = sq * rng.standard_normal((n_paths, q))
        x = x + EULER_STEP * np.einsum("pij,pj->pi", A[r], x) + np.einsum("pij,pj->pi", W[r], dw)
        r = np.sum(rng.random(n_paths)[:, None] >= cum[r, :-1], axis=1)
        if k % every == 0:
            out[:, :, k // every] = x
    return out


def exact_simulate(cl: mjls.MarkovJumpSystem, n_paths: int, seed: int) -> np.ndarray:
    t = np.linspace(0.0, HORIZON, round(HORIZON / GRID) + 1)
    return mjls.simulate(cl, t, X0, MODE0, n_paths=n_paths, rng=seed).states


def _step_loop(cl: mjls.MarkovJumpSystem, n_paths: int, draw) -> np.ndarray:
    """Per grid step one product of ``[x, xi]`` with the modes' one-step maps side by side
    and one per-path pick, modes held at MODE0; ``draw(k)`` gives (k, n_paths, n) normals."""
    arrays = cl.stacked
    N, n = cl.nmodes, cl.nstates
    steps = round(HORIZON / GRID)
    # exact one-step maps of each mode (Van Loan): x -> Phi x + L xi, side by side
    parts = []
    for A, G in zip(arrays.A, arrays.process_noise, strict=True):
        F = scipy.linalg.expm(np.block([[A, G @ G.T], [np.zeros((n, n)), -A.T]]) * GRID)
        parts.append(np.vstack([F[:n, :n].T, np.linalg.cholesky(F[:n, n:] @ F[:n, :n].T).T]))
    ops = np.concatenate(parts, axis=1)                            # (2n, N n)
    window = 64
    flat = np.arange(n_paths) * N + MODE0
    out = np.empty((steps + 1, n_paths, n))
    out[0] = X0
    tmp = np.empty((n_paths, N * n))
    rows = tmp.reshape(-1, n)
    Z = np.empty((window, n_paths, 2 * n))
    with threadpoolctl.threadpool_limits(limits=1, user_api="blas"):   # as the engine
        for s0 in range(0, steps, window):
            k = min(window, steps - s0)
            Z[:k, :, n:] = draw(k)
            for i in range(k):
                z = Z[i]
                z[:, :n] = out[s0 + i]
                np.matmul(z, ops, out=tmp)
                rows.take(flat, axis=0, out=out[s0 + i + 1])
    return out


def floor(cl: mjls.MarkovJumpSystem, n_paths: int, seed: int) -> np.ndarray:
    """The floor: the engine's normal draws (streams per block of 100 paths) and per-step
    products, without the chain."""
    root = np.random.SeedSequence(seed)
    per, n = 100, cl.nstates
    gens = [np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=(0, b, 1)))
            for b in range(-(-n_paths // per))]

    def draw(k: int) -> np.ndarray:
        return np.concatenate([g.standard_normal((k, min(per, n_paths - b * per), n))
                               for b, g in enumerate(gens)], axis=1)

    return _step_loop(cl, n_paths, draw)


def lean_floor(cl: mjls.MarkovJumpSystem, n_paths: int, seed: int,
               bit_generator: type = np.random.PCG64) -> np.ndarray:
    """The leanest floor: one generator, one contiguous draw per window, one product and
    one pick per grid step (no streams per block of paths, no chain)."""
    gen = np.random.Generator(bit_generator(seed))
    return _step_loop(cl, n_paths, lambda k: gen.standard_normal((k, n_paths, cl.nstates)))


def lean_floor_sfc64(cl: mjls.MarkovJumpSystem, n_paths: int, seed: int) -> np.ndarray:
    """:func:`lean_floor` drawing from SFC64 instead of PCG64 (numpy's default)."""
    return lean_floor(cl, n_paths, seed, np.random.SFC64)


def timings(funcs, args, repeat: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Wall-clock and CPU times of each function, runs interleaved, ``repeat`` rounds.

    On a shared machine the CPU time of this process (``time.process_time``) is the steadier
    of the two: it leaves out the time spent waiting for a core.
    """
    wall = {name: [] for name in funcs}
    cpu = {name: [] for name in funcs}
    for _ in range(repeat):
        for name, func in funcs.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            func(*args)
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return ({name: np.array(v) for name, v in wall.items()},
            {name: np.array(v) for name, v in cpu.items()})


def ratio_line(label: str, num: np.ndarray, den: np.ndarray) -> str:
    return (f"  {label}: {np.min(num) / np.min(den):.2f}x (min/min), "
            f"{np.median(num) / np.median(den):.2f}x (median/median)")


def peak_mb(func, *args) -> float:
    tracemalloc.start()
    func(*args)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def mean_square_end(states: np.ndarray) -> tuple[float, float]:
    sq = np.sum(states[:, :, -1] ** 2, axis=1)
    return float(sq.mean()), float(sq.std(ddof=1) / np.sqrt(sq.size))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one repetition, 20 000 paths")
    parser.add_argument("--repeat", type=int, default=7, help="interleaved runs (default 7)")
    parser.add_argument("--no-euler", action="store_true", help="skip the slow reference")
    parser.add_argument("--no-pool", action="store_true", help="skip the process-pool run")
    args = parser.parse_args()
    repeat = 1 if args.quick else args.repeat
    cl = acc_loop()
    exact = mjls.moment_response(cl, [0.0, HORIZON], X0, MODE0).mean_square[-1]

    funcs = {"engine": exact_simulate, "floor": floor, "lean": lean_floor,
             "lean-sfc": lean_floor_sfc64, "euler": euler_maruyama}
    if args.no_euler:
        funcs.pop("euler")
    wall, cpu = timings(funcs, (cl, 500, 1), repeat)
    print(f"500 paths, 20 s, output grid {GRID} s, {repeat} interleaved runs:")
    for kind, runs in (("wall", wall), ("CPU", cpu)):
        for name, v in runs.items():
            print(f"  {kind:4s} {name:7s} min {v.min():.3f} s, median {np.median(v):.3f} s")
        print(ratio_line(f"{kind} engine / floor", runs["engine"], runs["floor"]))
        print(ratio_line(f"{kind} engine / lean floor", runs["engine"], runs["lean"]))
        print(ratio_line(f"{kind} lean floor PCG64 / SFC64", runs["lean"], runs["lean-sfc"]))
        if "euler" in runs:
            print(ratio_line(f"{kind} Euler-Maruyama (h={EULER_STEP}) / engine",
                             runs["euler"], runs["engine"]))
            print(ratio_line(f"{kind} Euler-Maruyama / floor", runs["euler"], runs["floor"]))
            print(ratio_line(f"{kind} Euler-Maruyama / lean floor", runs["euler"],
                             runs["lean"]))

    checks = [("mjls.simulate", exact_simulate)]
    if not args.no_euler:
        checks.append(("Euler-Maruyama", euler_maruyama))
    for name, func in checks:
        est, se = mean_square_end(func(cl, 2000, 2))
        print(f"E|x(20)|^2 from 2000 paths, {name}: {est:.4f} +/- {se:.4f} (1 s.e.), exact "
              f"{exact:.4f}: estimate / exact = {est / exact:.4f} "
              f"(error {100 * abs(est / exact - 1):.2f} %, s.e. {100 * se / exact:.2f} %)")

    print(f"peak traced memory, 500 paths: mjls.simulate {peak_mb(exact_simulate, cl, 500, 1):.1f}"
          f" MB, floor {peak_mb(floor, cl, 500, 1):.1f} MB")
    if args.no_pool:
        return

    n_big = 20_000 if args.quick else 100_000
    t = np.linspace(0.0, HORIZON, round(HORIZON / GRID) + 1)
    with ProcessPoolExecutor(max_workers=2) as pool:
        mjls.simulate(cl, t[:3], X0, MODE0, n_paths=200, rng=0, executor=pool)  # warm up
        start = time.perf_counter()
        res = mjls.simulate(cl, t, X0, MODE0, n_paths=n_big, rng=3, executor=pool,
                            return_paths=False)
        elapsed = time.perf_counter() - start
    print(f"{n_big} paths through a 2-worker ProcessPoolExecutor (return_paths=False): "
          f"{elapsed:.2f} s, {n_big / elapsed:.0f} paths/s; E|x(20)|^2 = "
          f"{res.mean_square[-1]:.4f} (exact {exact:.4f})")


if __name__ == "__main__":
    main()
