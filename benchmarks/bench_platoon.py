"""How far the exact analysis of the platoon scales: K followers, n = 2K, N = 2^K.

Run: ``python benchmarks/bench_platoon.py [K ...] [--hinf]`` (default 3 4 6).  For the
isolated design (every follower with the ACC study's single-car PGC gains) on the high-misdetection
platoon it times, in wall and process CPU seconds, with BLAS on one thread:

1. the exact mean-square verdict, on the whole loop (:func:`mjls.ms_stability`) and from
   the followers' own loops (:func:`mjls.platoon.cascade.cascade_stability`);
2. the stationary second moment (:func:`mjls.steady_state_moment`) and the RMS gap error of
   every follower from it;
3. the H2 norm of the gap errors of all followers (:func:`mjls.h2_norm`);
4. the H-infinity norm from the leader's acceleration to the last follower's gap error on
   the whole loop (:func:`mjls.hinf_norm`, no reduction to a shorter platoon), and the same
   on the platoon of the last follower's predecessors and itself computed the study's way
   (:func:`mjls.platoon.study.follower_gains`, every follower), up to K = HINF_VEHICLES
   (``--hinf`` for every K);
5. the centralised PGC design (:func:`mjls.platoon.centralised_design`) up to K = 4.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import mjls
from mjls._threads import blas_threads
from mjls.platoon import centralised_design, gap_errors, gap_output, isolated_design, platoon_model
from mjls.platoon.cascade import cascade_stability
from mjls.platoon.study import follower_gains

#: Largest K whose H-infinity norms are timed by default: at K = 6 (9216 second-moment
#: unknowns) the level tests' cost solves are matrix-free GMRES near the stability boundary,
#: and one norm (the isolated loop, last follower) spent 8 minutes on 20 level tests, the
#: last ones about a minute each, without reaching the lower value.
HINF_VEHICLES = 4


def timed(label: str, compute):
    wall, cpu = time.perf_counter(), time.process_time()
    value = compute()
    print(f"  {label:<44} {time.perf_counter() - wall:8.2f} s wall "
          f"{time.process_time() - cpu:8.2f} s CPU", flush=True)
    return value


def bench(K: int, hinf: bool) -> None:
    print(f"K = {K}: n = {2 * K}, N = {2 ** K}", flush=True)
    design = isolated_design(K)
    loop = platoon_model(K, 3).feedback(design.gains)
    for label, test in (("ms_stability", mjls.ms_stability),
                        ("cascade_stability", lambda cl: cascade_stability(cl, 3))):
        stability = timed(label, lambda test=test: test(loop))
        print(f"    stable {stability.stable}, abscissa {stability.abscissa:.4f} "
              f"(within {stability.tolerance:.2g}), certified {stability.certified}")
    X = timed("steady_state_moment", lambda: mjls.steady_state_moment(loop))
    print(f"    stationary RMS gap errors {np.sqrt(np.diag(X)[0::2]).round(3)}")
    h2 = timed("h2_norm (all gap errors)", lambda: mjls.h2_norm(loop, gap_errors(K)))
    print(f"    H2 {h2:.4f}")
    if not (hinf or K <= HINF_VEHICLES):
        return
    cert = timed("hinf_norm, last follower, whole loop", lambda: mjls.hinf_norm(
        loop, input="disturbance", output=gap_output(K, K)))
    print(f"    H-infinity {cert.norm:.4f}, bracket {np.round(cert.bracket, 4)}")
    gains = timed("follower_gains (shorter platoons)", lambda: follower_gains(design.gains, 3))
    print(f"    gains {gains.round(4)}")
    if K <= 4:
        timed("centralised_design", lambda: centralised_design(K))


if __name__ == "__main__":
    hinf = "--hinf" in sys.argv[1:]
    sizes = [int(a) for a in sys.argv[1:] if a != "--hinf"] or [3, 4, 6]
    with blas_threads(1):
        for K in sizes:
            bench(K, hinf)
