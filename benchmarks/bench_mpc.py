"""Solve time of the Kalman-filter MPC of the ACC study (piqp, one sparse QP per path).

Targets, on a 2-core machine: one piqp ``update`` + ``solve`` of the MPC's QP (horizon 10,
32 variables) under :data:`TARGET_SOLVE_US` microseconds, and one scenario of the study
with ``KF-MPC`` (500 paths, 20 s, a decision every 0.1 s: 100 500 decisions) under
:data:`TARGET_SCENARIO_S` seconds, so that the three controllers built on the Kalman
filter keep the full ``python -m mjls.acc`` run short (``benchmarks/bench_acc.py``).

Run as a script, ``python benchmarks/bench_mpc.py``, for the solve statistics of the three
scenarios (solves, share of decisions that need a QP, time per solve and per decision) and
the load average, since a shared machine slows everything down.  Or with pytest-benchmark:
``pytest benchmarks/bench_mpc.py --benchmark-only -p no:cacheprovider``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

TARGET_SOLVE_US = 150.0
TARGET_SCENARIO_S = 10.0


def _mpc(screen=True):
    from mjls.acc.controllers import ACCEL_LIMITS, LQ_WEIGHTS
    from mjls.acc.kalman import filter_model
    from mjls.acc.mpc import KalmanMPC

    return KalmanMPC(filter_model(), LQ_WEIGHTS, 0.05, ACCEL_LIMITS, screen=screen)


def run_scenario(number: int, n_paths: int = 500, seed: int = 0):
    """Wall-clock seconds of KF-MPC in one study scenario, and its solve statistics."""
    import mjls
    from mjls.acc import get_scenario
    from mjls.acc.controllers import CONTROLLERS, Setting
    from mjls.acc.model import INITIAL_MODE, INITIAL_STATE

    scenario = get_scenario(number)
    setting = Setting.default(scenario, 0.05)
    t = np.arange(401) * 0.05
    controller = CONTROLLERS["KF-MPC"](setting)
    start = time.perf_counter()
    mjls.simulate(setting.plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=n_paths,
                  rng=np.random.default_rng([seed, number]),
                  disturbance=scenario.disturbance(t), controller=controller)
    return time.perf_counter() - start, controller.stats


def test_one_qp_solve(benchmark):
    """update + solve of one path's QP with active acceleration and jerk constraints."""
    mpc = _mpc(screen=False)
    mpc.reset(1, np.random.default_rng(0))
    xhat, u_prev = np.array([[-5.0, -4.0]]), np.array([0.0])
    mpc.solve_paths(xhat, u_prev)
    benchmark(mpc.solve_paths, xhat, u_prev)
    assert mpc.stats.failures == 0
    assert benchmark.stats.stats.median * 1e6 < TARGET_SOLVE_US


def test_decision_for_500_paths(benchmark):
    """One control instant for 500 paths near the set point (screening settles most)."""
    rng = np.random.default_rng(1)
    mpc = _mpc()
    mpc.reset(500, rng)
    xhat = rng.normal(size=(500, 2)) * [0.4, 0.4]
    u_prev = rng.normal(size=500) * 0.3
    benchmark(mpc.solve_paths, xhat, u_prev)


def test_scenario_2_with_kf_mpc(benchmark):
    seconds = benchmark.pedantic(lambda: run_scenario(2)[0], rounds=1, iterations=1)
    assert seconds < TARGET_SCENARIO_S


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=500)
    args = parser.parse_args()
    for number in (1, 2, 3):
        before = os.getloadavg()[0]
        seconds, stats = run_scenario(number, args.paths)
        after = os.getloadavg()[0]
        verdict = "within" if seconds < TARGET_SCENARIO_S else "OVER"
        print(f"scenario {number}: {seconds:.1f} s ({verdict} the {TARGET_SCENARIO_S:.0f} s "
              f"target); load average {before:.2f} -> {after:.2f} on {os.cpu_count()} cores")
        print(f"  {stats.summary()}")


if __name__ == "__main__":
    main()
