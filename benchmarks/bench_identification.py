"""Time of the perception-error-model estimators at growing log length and mode count.

Run: ``python benchmarks/bench_identification.py [--repeat 5]``.  For N in {2, 3, 5} modes
(random generators) it times ``fit_generator`` on an event log and on a sampled log (20 Hz)
of one hour, the bootstrap (100 replicates) on a five-minute sampled log, ``fit_noise`` on a
one-hour log with two measured channels, ``load_log`` on that log written as CSV, and
``discretize`` of the ACC model and of a stiff model (which takes the doubling path).
Each time is printed as min / median of the repeats.  The sampled fit costs do not grow
with the log length: the likelihood depends on the data only through the N x N transition
counts.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

import mjls
import mjls.acc

H = 0.05


def random_generator(N: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    Q = rng.uniform(0.2, 2.0, (N, N))
    np.fill_diagonal(Q, 0)
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def sampled_log(Q: np.ndarray, duration: float, seed: int = 1) -> mjls.PerceptionLog:
    chain = mjls.MarkovJumpSystem(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), Q)
    t = np.arange(round(duration / H)) * H
    res = mjls.simulate(chain, t, [0.0], None, rng=seed)
    return mjls.PerceptionLog(res.time, res.modes[0])


REPEAT = 5


def timed(func, *args, **kwargs) -> str:
    """``min / median`` seconds over REPEAT calls."""
    times = []
    for _ in range(REPEAT):
        start = time.perf_counter()
        func(*args, **kwargs)
        times.append(time.perf_counter() - start)
    return f"{min(times):.4f} / {statistics.median(times):.4f}"


def main() -> None:
    global REPEAT
    parser = argparse.ArgumentParser(description="time the identification estimators")
    parser.add_argument("--repeat", type=int, default=5)
    REPEAT = parser.parse_args().repeat
    print("seconds, min / median of", REPEAT)
    for N in (2, 3, 5):
        Q = random_generator(N)
        sys = mjls.MarkovJumpSystem(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), Q)
        events = mjls.simulate_jumps(sys, 3600.0, rng=2)
        hour = sampled_log(Q, 3600.0)
        short = sampled_log(Q, 300.0)
        event = timed(mjls.fit_generator, events, observation="continuous")
        sampled = timed(mjls.fit_generator, hour)
        boot = timed(mjls.fit_generator, short, interval="bootstrap", n_boot=100, rng=0)
        print(f"N = {N}: event 1 h {event} | sampled 1 h {sampled} | bootstrap 5 min {boot}")

    acc = mjls.acc.acc_system()
    t = np.arange(round(3600.0 / H)) * H
    ctrl = mjls.StaticGain([[[0, -2.52]], [[-2.61, -1.76]]], sample_period=H)
    log = mjls.PerceptionLog.from_simulation(
        mjls.simulate(acc, t, [-5.0, -4.0], 1, rng=3, controller=ctrl))
    noise = timed(mjls.fit_noise, log, acc.C)
    print(f"fit_noise, ACC, 1 h at 20 Hz ({len(log)} samples): {noise}")
    path = os.path.join(tempfile.mkdtemp(), "log.csv")
    log.to_csv(path)
    read = timed(mjls.load_log, path, measurement=list(log.measurement_names),
                 mode_names=list(log.mode_names),
                 truth=list(log.truth_names))
    print(f"load_log of that log as CSV: {read}")
    stiff = mjls.MarkovJumpSystem(np.diag([-1e4, -1e-2]), np.ones((2, 1)), np.eye(2),
                                  [[-1.0, 1.0], [1.0, -1.0]], process_noise=np.eye(2))
    print(f"discretize ACC at h = 0.1: {timed(mjls.discretize, acc, 0.1)}"
          f" | stiff (|a| h = 1e3): {timed(mjls.discretize, stiff, 0.1)}")


if __name__ == "__main__":
    main()
