"""When does a Kalman-filter controller beat the static PGC of the paper, and when not?

The paper's PGC feeds the raw perception back, ``u = K_i y``.  A production ACC first
estimates the state with a filter.  This script compares PGC with three controllers built
on the mode-aware Kalman filter of mjls (``KF-PGC``: PGC's detected-mode gain on the
estimate; ``KF-LQR``: certainty-equivalent LQR; ``KF-MPC``: constrained MPC solved with
piqp) in the ACC model of the paper:

1. a sweep over the misdetection rate q10 (0.5 ... 6 1/s, recovery rate q01 = 4 1/s) with
   the leader accelerating as sin t (the paper's scenarios 2 and 3);
2. three stress cases that target the filter's weak spots: a quiet sensor, a leader that
   accelerates harder and faster than the filter's model expects, and an emergency stop;
3. the filter's estimation error: the covariance it claims against the error it makes.

It prints the tables and a verdict, writes ``kalman_vs_pgc.png`` (the sweep) and reports
the MPC's solve time per step.

Run:  python examples/kalman_vs_pgc.py [--paths 300] [--out .]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import mjls
from mjls.acc.controllers import CONTROLLERS, Setting
from mjls.acc.metrics import acc_metrics
from mjls.acc.model import INITIAL_MODE, INITIAL_STATE, Scenario
from mjls.acc.mpc import SolveStats
from mjls.acc.sweep import SWEEP_CONTROLLERS, misdetection_sweep

H = 0.05
HORIZON = 20.0


def emergency_stop(t):
    """The leader brakes at 4 m/s^2 for 1.5 s at t = 10 s (a stop from 6 m/s)."""
    return np.where((t >= 10.0) & (t < 11.5), -4.0, 0.0)


def aggressive(t):
    """A leader that accelerates three times harder and twice as fast as in the paper."""
    return 3.0 * np.sin(2.0 * t)


STRESS = {
    "quiet sensor (D xi per sample)": dict(leader=np.sin, measurement="sampled"),
    "aggressive leader 3 sin 2t": dict(leader=aggressive, measurement="white"),
    "emergency stop at t = 10 s": dict(leader=emergency_stop, measurement="white"),
}


def stress_case(leader, measurement, q10, n_paths, seed=0):
    """Metrics of every compared controller in one case; and the MPC's solve statistics."""
    t = np.arange(round(HORIZON / H) + 1) * H
    scenario = Scenario(0, "stress", np.array([[-4.0, 4.0], [q10, -q10]]), leader, "stress")
    setting = Setting.default(scenario, H, measurement=measurement, seed=seed)
    out, stats = {}, None
    for name in SWEEP_CONTROLLERS:
        controller = CONTROLLERS[name](setting)
        sim = mjls.simulate(setting.plant, t, INITIAL_STATE, INITIAL_MODE, n_paths=n_paths,
                            rng=np.random.default_rng([seed, 7]),
                            disturbance=scenario.disturbance(t), controller=controller,
                            measurement=measurement)
        out[name] = acc_metrics(sim.time, sim.states, sim.inputs)
        if name == "KF-MPC":
            stats = controller.stats
    return out, stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=300, help="paths per run (default 300)")
    parser.add_argument("--out", default=".", help="folder for kalman_vs_pgc.png")
    args = parser.parse_args()

    tick = time.perf_counter()
    sweep = misdetection_sweep(n_paths=args.paths)
    print(f"1. Misdetection-rate sweep, leader acceleration sin t, {args.paths} paths per "
          f"point ({time.perf_counter() - tick:.0f} s)\n")
    print(sweep.table())
    print("\nRMS jerk [m/s^3]: " + "; ".join(
        f"{c} {sweep.rms_jerk[c].min():.0f}-{sweep.rms_jerk[c].max():.0f}"
        for c in sweep.controllers))

    fig = sweep.plot()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = Path(args.out) / "kalman_vs_pgc.png"
    fig.savefig(path, dpi=120)
    print(f"\nwrote {path}")

    print("\n2. Stress cases (RMS gap error [m] / collision rate / RMS jerk [m/s^3])\n")
    rows = []
    mpc_stats = []
    for label, case in STRESS.items():
        for q10 in (0.5, 3.0):
            metrics, stats = stress_case(case["leader"], case["measurement"], q10, args.paths)
            mpc_stats.append(stats)
            rows.append((label, q10, metrics))
    head = "| case | q10 | " + " | ".join(SWEEP_CONTROLLERS) + " |"
    print(head)
    print("|" + "---|" * (2 + len(SWEEP_CONTROLLERS)))
    for label, q10, metrics in rows:
        cells = [f"{m.rms_gap_error:.2f} / {m.collision_rate:.3f} / {m.rms_jerk:.0f}"
                 for m in (metrics[c] for c in SWEEP_CONTROLLERS)]
        print(f"| {label} | {q10:g} | " + " | ".join(cells) + " |")

    print("\n3. Verdict\n")
    err = sweep.rms_gap_error
    gain = {c: err["PGC"] / err[c] for c in sweep.controllers}
    smoother = sweep.rms_jerk["PGC"] / sweep.rms_jerk["KF-PGC"]
    best = min(sweep.controllers, key=lambda c: err[c].mean())
    print(f"* The paper's white-noise perception, leader sin t: with the same gain, KF-PGC has "
          f"{gain['KF-PGC'].min():.2f}-{gain['KF-PGC'].max():.2f} times less RMS gap error "
          f"than PGC and a {smoother.min():.0f}-{smoother.max():.0f} times smaller RMS jerk; "
          f"KF-LQR has {gain['KF-LQR'].min():.2f}-{gain['KF-LQR'].max():.2f} times less "
          f"error; the best on average is {best}.  From q10 = {sweep.q10[0]:g} to "
          f"{sweep.q10[-1]:g} PGC's error grows {err['PGC'][-1] / err['PGC'][0]:.2f}-fold, "
          f"KF-PGC's {err['KF-PGC'][-1] / err['KF-PGC'][0]:.2f}-fold: during a misdetection "
          "the filter predicts the distance from the measured speed instead of reading "
          "noise.")
    mpc_vs_pgc = err["KF-MPC"] < err["PGC"]
    print(f"* KF-MPC beats PGC on RMS gap error at q10 in {sweep.q10[mpc_vs_pgc].tolist()} "
          f"and loses at {sweep.q10[~mpc_vs_pgc].tolist()}: its jerk limit and jerk cost buy "
          f"an RMS jerk of {sweep.rms_jerk['KF-MPC'].mean():.1f} m/s^3 (PGC "
          f"{sweep.rms_jerk['PGC'].mean():.0f}) with slower tracking of the leader.")
    for label, q10, metrics in rows:
        pgc, kf = metrics["PGC"], metrics["KF-PGC"]
        winner = "PGC" if pgc.rms_gap_error < kf.rms_gap_error else "KF-PGC"
        crashes = [c for c in SWEEP_CONTROLLERS if metrics[c].collision_rate > 0]
        print(f"* {label}, q10 = {q10:g}: {winner} has the smaller RMS gap error with the same "
              f"gain (PGC {pgc.rms_gap_error:.2f} m, KF-PGC {kf.rms_gap_error:.2f} m); "
              + ("collisions: " + ", ".join(f"{c} {metrics[c].collision_rate:.2f}"
                                           for c in crashes) if crashes else "no collisions"))
    print("* Where PGC wins or the filter-based controllers collide, the leader left the "
          "filter's model (white acceleration of intensity 1, zero acceleration predicted by "
          "the MPC) or the sensor was quiet enough that filtering adds lag but little "
          "information.  PGC, feeding back the raw measurement, has no estimation lag.")
    P, E = sweep.filter_cov, sweep.error_cov
    print(f"* The filter's claimed distance std grows from {np.sqrt(P[0, 0, 0]):.3f} m to "
          f"{np.sqrt(P[-1, 0, 0]):.3f} m over the sweep; its actual distance error is "
          f"{np.sqrt(E[0, 0, 0]):.3f}-{np.sqrt(E[-1, 0, 0]):.3f} m.")

    total = SolveStats()
    for s in mpc_stats:
        for field in ("decisions", "screened", "solves", "solve_time", "iterations",
                      "failures", "decision_time"):
            setattr(total, field, getattr(total, field) + getattr(s, field))
        total.max_solve_time = max(total.max_solve_time, s.max_solve_time)
    print(f"\nKF-MPC in the stress cases: {total.summary()}")


if __name__ == "__main__":
    main()
