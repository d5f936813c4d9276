"""The paper's adaptive cruise control design, step by step.

A worked example of the whole toolbox on the source paper's ACC model (Section 4):

1. build the Markov jump model of perception (mode 0: the leader is missed and only the
   relative speed is measured; mode 1: detected);
2. design the performance-guaranteed controller of Proposition 3 (problem 39) with the
   paper's design numbers and compare its guarantees with the exact steady state;
3. certify the loop with Proposition 1 and read the convergence rate it proves;
4. compare the exact mean and standard deviation bands with a Monte Carlo run;
5. ask what happens when the perception degrades (the high misdetection rate).

Run:  python examples/acc_design.py [--paths 500] [--out .]
It prints the numbers and writes ``acc_design.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import mjls

LOW = [[-4.0, 4.0], [0.5, -0.5]]    # rates 1/s: q01 = 4 (recovery), q10 = 0.5 (loss)
HIGH = [[-4.0, 4.0], [3.0, -3.0]]


def acc_model(generator) -> mjls.MarkovJumpSystem:
    """Error state x = [gap error, speed difference] of theory section 5."""
    return mjls.MarkovJumpSystem(
        A=[[0, 1], [0, 0]], B=[[0], [1]],
        C=[np.diag([0.0, 1.0]), np.eye(2)],
        generator=generator,
        noise=[np.diag([1.0, 1.0]), np.diag([0.05, 0.5])],
        disturbance=[[0], [-1]],
        mode_names=["misdetected", "detected"],
        states=["x1", "x2"], inputs=["u"], outputs=["y1", "y2"], disturbances=["a_lead"],
        name="acc")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=500, help="Monte Carlo paths")
    parser.add_argument("--out", default=".", help="folder for acc_design.png")
    args = parser.parse_args()

    sys = acc_model(LOW)
    print(sys, "\n")

    # 2. Proposition 3 with gamma_bar = (0.8, 0.1, 1).
    design = mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0)
    print("PGC gains:", [np.round(K, 2).tolist() for K in design.gains])
    print(f"steady-state E|x|^2: paper's figure (eq. 41) {design.bound:.1f}, proven "
          f"{design.proven_bound:.1f}, exact {design.exact:.4f} "
          f"({design.conservatism:.0f}x conservative)")

    # 3. Proposition 1 on the closed loop: a certificate and its rate.
    loop = sys.feedback(design.gains)
    cert = mjls.ubs_analysis(loop)
    exact = mjls.ms_stability(loop)
    print(f"certificate: bound {cert.bound:.2f}, proven rate {cert.rate:.3f} 1/s; exact decay "
          f"rate of E|x|^2 {-exact.abscissa:.3f} 1/s")

    # 4. Exact bands against Monte Carlo from ego 0 m at 1 m/s, leader 10 m at 5 m/s.
    t = np.linspace(0.0, 20.0, 401)
    x0 = [-5.0, -4.0]
    bands = mjls.moment_response(loop, t, x0, initial_mode=1)
    runs = mjls.simulate(loop, t, x0, 1, n_paths=args.paths, rng=1)
    err = np.abs(runs.std[:, -100:] - bands.std[:, -100:]).max()
    print(f"Monte Carlo ({args.paths} paths) vs exact std over the last 5 s: largest "
          f"difference {err:.3f}")

    # 5. The same gains when the perception misses the leader six times as often.
    worse = loop.with_generator(HIGH)
    print(f"high misdetection: mean-square stable {mjls.ms_stability(worse).stable}, "
          f"stationary E|x|^2 {np.trace(mjls.steady_state_moment(worse)):.4f}")
    try:
        mjls.pgc_synthesis(sys.with_generator(HIGH), 0.8, 0.1, 1.0)
    except mjls.InfeasibleError as err_:
        print(f"re-design with the same gamma_bar at high misdetection: {err_}")

    ax = runs.plot(exact=bands).axes[:, 0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ax[0].figure.savefig(out / "acc_design.png", dpi=110)
    print(f"wrote {out / 'acc_design.png'}")


if __name__ == "__main__":
    main()
