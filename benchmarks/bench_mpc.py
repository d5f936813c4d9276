"""Solve time of the Kalman-filter MPC of the ACC study (piqp, one dense QP per path).

Targets, on a 2-core machine: one piqp ``update`` + ``solve`` of the MPC's condensed QP
(horizon 10, 12 variables) under :data:`TARGET_SOLVE_US` microseconds, and one scenario of
the study with ``KF-MPC`` (500 paths, 20 s, a decision every 0.1 s: 100 500 decisions) under
:data:`TARGET_SCENARIO_S` seconds, so that the three controllers built on the Kalman
filter keep the full ``python -m mjls.acc`` run short (``benchmarks/bench_acc.py``).

Run as a script, ``python benchmarks/bench_mpc.py``, for the solve statistics of the three
scenarios (solves, share of decisions that need a QP, time per solve and per decision) and
the load average, since a shared machine slows everything down.  Or with pytest-benchmark:
``pytest benchmarks/bench_mpc.py --benchmark-only -p no:cacheprovider``.

``python benchmarks/bench_mpc.py --compare`` times the condensed dense QP that
:class:`~mjls.acc.mpc.KalmanMPC` solves against the same problem with the states kept as
variables (sparse dynamics equalities, 32 variables, ``piqp.SparseSolver``), built here
from the controller's model, on the same 400 random decisions (one call of
``solve_paths`` for all of them against a loop over the sparse solver), alternating the two
(min and median of ``--repeat`` rounds), and checks that they return the same command.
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


class SparseReference:
    """The MPC's QP with the states kept: z = [x_1 .. x_N, u_0 .. u_{N-1}, s, s_J]."""

    def __init__(self, mpc) -> None:
        import piqp
        import scipy.sparse as sp

        p, (Phi, Gam, Pf) = mpc.params, (mpc.Phi, mpc.Gamma, mpc.terminal)
        N, n, Tc = p.horizon, Phi.shape[0], p.control_period
        Qw, Rw = mpc.weights[0] * Tc, mpc.weights[1] * Tc
        (g1, g2), (j1, j2) = p.slack_weights, p.jerk_slack_weights
        wj = p.jerk_weight / Tc
        jerk = sp.eye(N) - sp.eye(N, k=-1)
        Hu = sp.kron(sp.eye(N), Rw) + wj * (jerk.T @ jerk)
        H = sp.block_diag([sp.kron(sp.eye(N - 1), Qw), Pf, Hu, sp.diags([g2, j2])]) * 2.0
        self.nx, self.N, self.n, self.wj = n * N, N, n, wj
        self.c = np.zeros(n * N + N + 2)
        self.c[-2:] = g1, j1
        Aeq = sp.kron(sp.eye(N), sp.eye(n)) - sp.kron(sp.eye(N, k=-1), Phi)
        Aeq = sp.hstack([Aeq, -sp.kron(sp.eye(N), Gam), sp.csc_matrix((n * N, 2))]).tocsc()
        self.b = np.zeros(n * N)
        col = np.ones((N, 1))
        zx, zu = sp.csc_matrix((N, n * N)), sp.csc_matrix((N, N))
        G = sp.vstack([sp.hstack([sp.kron(sp.eye(N), np.eye(1, n)), zu, -col, 0 * col]),
                       sp.hstack([zx, jerk, 0 * col, -col]),
                       sp.hstack([zx, jerk, 0 * col, col])]).tocsc()
        dj = p.jerk_limit * Tc
        self.dj = dj
        self.hl = np.concatenate([np.full(2 * N, -np.inf), np.full(N, -dj)])
        self.hu = np.concatenate([np.full(N, 5.0 - p.min_gap), np.full(N, dj),
                                  np.full(N, np.inf)])
        a_min, a_max = mpc.accel_limits
        xl = np.concatenate([np.full(n * N, -np.inf), np.full(N, a_min), [0.0, 0.0]])
        xu = np.concatenate([np.full(n * N, np.inf), np.full(N, a_max), [np.inf, np.inf]])
        self.Phi = Phi
        self.solver = piqp.SparseSolver()
        self.solver.settings.preconditioner_reuse_on_update = True
        self.solver.setup(sp.triu(H, format="csc"), self.c, Aeq, self.b, G, self.hl,
                          self.hu, xl, xu)

    def command(self, xhat: np.ndarray, u_prev: float) -> float:
        N, nx = self.N, self.nx
        self.b[:self.n] = self.Phi @ xhat
        c, hl, hu = self.c.copy(), self.hl.copy(), self.hu.copy()
        hu[N], hl[2 * N] = u_prev + self.dj, u_prev - self.dj
        c[nx] = -2.0 * self.wj * u_prev
        self.solver.update(c=c, b=self.b, h_l=hl, h_u=hu)
        self.solver.solve()
        return float(self.solver.result.x[nx])


def compare(repeat: int) -> None:
    """Condensed dense QP (the controller's) against the sparse one, same decisions."""
    rng = np.random.default_rng(0)
    xs = rng.normal(0.0, [3.0, 2.0], (400, 2))
    ups = rng.uniform(-3.0, 2.0, 400)
    mpc = _mpc(screen=False)
    mpc.reset(len(xs), rng)
    sparse = SparseReference(mpc)

    def dense_round() -> np.ndarray:
        # One decision for all paths, as in a simulation (one solver per path).
        return mpc.solve_paths(xs, ups)[:, 0]

    def sparse_round() -> np.ndarray:
        return np.array([sparse.command(x, u) for x, u in zip(xs, ups, strict=True)])

    gap = np.abs(dense_round() - sparse_round()).max()
    a, b = [], []
    for _ in range(repeat):
        for func, out in ((dense_round, a), (sparse_round, b)):
            start = time.perf_counter()
            func()
            out.append((time.perf_counter() - start) / len(xs) * 1e6)
    print(f"per decision, us: condensed dense min {min(a):.1f} median {np.median(a):.1f} | "
          f"sparse min {min(b):.1f} median {np.median(b):.1f} | ratio sparse/dense min "
          f"{min(b) / min(a):.2f} median {np.median(b) / np.median(a):.2f}")
    print(f"largest difference of the commands: {gap:.2e} m/s^2 (solver tolerance)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=500)
    parser.add_argument("--compare", action="store_true")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    if args.compare:
        compare(args.repeat)
        return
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
