"""Time against state dimension n and number of modes N for every design and analysis call.

Two modes.

* The **scaling table** (default): each design and analysis entry point is timed on one
  seeded plant per size, in its default method beside the formulation it replaced (the
  single congruence SDP whose cones grow with n N), as whole calls with their
  verification, continuous and discrete time.  A method whose case fails or runs over the
  limit is not run at larger sizes (its cost only grows), and the table says why.
* The **targets** (``--targets``): in one run, on the plants n = 20, N = 8, m = 3 of both
  time domains, ``lqr``, ``ssc_synthesis`` on ``C = I``, ``h2_synthesis`` and
  ``hinf_synthesis`` with state feedback, each returned loop checked by the exact test
  (:func:`mjls.ms_stability`; for H2 also that its exact norm is ``lqr``'s optimal cost to
  ``H2_RTOL`` relative) and its time given as a ratio to ``lqr``'s on the same plant;
  ``hinf_norm`` of the ``lqr`` loop at n = 40, N = 8 (both methods); output-feedback
  designs at n = 20, N = 4; detector-indexed designs on a 4 x 4 joint chain
  (:meth:`mjls.Detector.symmetric`, 10 % error) at n = 10.

Every case runs in a child process with a time limit (``--timeout``).

**The plants** are stabilisable by construction, by one mode-independent static output
gain.  With ``p = n / 2`` measured outputs ``C = [I_p, 0]`` and a seeded Gaussian gain
``K0`` (m x p, entries of variance ``GAIN**2 / p``), the modes are
``A_i = M_i - B_i K0 C`` with Gaussian ``B_i`` (n x m), so ``u = K0 y`` closes the loop
``A_i + B_i K0 C = M_i`` in every mode.  The ``M_i`` share the Lyapunov function
``V(x) = |x|^2``:

* continuous time, ``M_i = S_i + T_i - ALPHA I`` with ``S_i`` skew-symmetric (Gaussian
  entries of variance ``SPIN**2 / n``) and a random ``T_i`` of spectral norm
  ``ALPHA / 2``, so ``M_i + M_i^T <= -ALPHA I``;
* discrete time, ``M_i = RADIUS (O_i + T_i) / (1 + ROUGH)`` with ``O_i`` a random
  orthogonal matrix and ``T_i`` of spectral norm ``ROUGH``, so ``|M_i| <= RADIUS < 1``.

A common quadratic Lyapunov function of every mode's loop makes that loop mean-square
stable for any generator or transition matrix (the coupled Lyapunov inequality holds with
``P_i = I``; Costa, Fragoso and Marques 2005, ch. 3): the plant is mean-square
stabilisable by state feedback (``K_i = K0 C``), by static output feedback and by gains
indexed by any detector.  ``K0`` is redrawn until the open loop is not mean-square
stable.  The chain is dense: rates uniform in [0.2, 2] (continuous time), rows of such
draws normalised (discrete time).  The disturbance (H-infinity) and the process noise (H2)
enter through a seeded Gaussian n x 2 matrix per mode; the performance output is
``z = [x; u]``.  The loop analysed by ``hinf_norm`` and ``ms_stability`` is the ``lqr``
loop.

Run: ``python benchmarks/bench_design.py [--timeout 60] [--csv FILE] [--quick]
[--targets [--repeat R] [--only state|norm|output]]``; prints a markdown table and, with
``--csv``, writes ``function, method, time, n, N, seconds, outcome`` rows (the
documentation's scaling page plots such a file) and beside it a JSON file of the same name
with the command, the time limit, the number of cores and the load average when the run
started.  ``--repeat`` gives the targets the least time of R runs of each case.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import mjls

SIZES = [(4, 2), (8, 4), (12, 4), (16, 4), (20, 4), (20, 8)]
QUICK = [(4, 2), (8, 4)]
M_INPUTS = 3
ALPHA, SPIN, GAIN = 0.5, 1.0, 2.0
RADIUS, ROUGH = 0.9, 0.25
#: The accepted relative difference of the H2 design's exact cost and lqr's optimum.
H2_RTOL = 1e-6


# -- the plants -------------------------------------------------------------------------------
def _spectral(rng, n: int, size: float) -> np.ndarray:
    T = rng.standard_normal((n, n))
    return size * T / np.linalg.norm(T, 2)


def _modes(rng, n: int, N: int, discrete: bool) -> np.ndarray:
    """The loop matrices M_i with the common Lyapunov function |x|^2 (module docstring)."""
    M = np.empty((N, n, n))
    for i in range(N):
        if discrete:
            O, R = np.linalg.qr(rng.standard_normal((n, n)))
            O = O * np.sign(np.diag(R))  # Haar-distributed orthogonal matrix
            M[i] = RADIUS * (O + _spectral(rng, n, ROUGH)) / (1 + ROUGH)
        else:
            S = rng.standard_normal((n, n)) * SPIN / np.sqrt(n)
            M[i] = (S - S.T) / np.sqrt(2) + _spectral(rng, n, ALPHA / 2) - ALPHA * np.eye(n)
    return M


def _chain(rng, N: int, discrete: bool) -> np.ndarray:
    Q = rng.uniform(0.2, 2.0, size=(N, N))
    if discrete:
        return Q / Q.sum(axis=1, keepdims=True)
    np.fill_diagonal(Q, 0.0)
    return Q - np.diag(Q.sum(axis=1))


def plant(n: int, N: int, discrete: bool = False, seed: int = 0) -> mjls.MarkovJumpSystem:
    """The seeded plant of the family (module docstring), stabilisable by ``K0 C``."""
    rng = np.random.default_rng([seed, n, N, int(discrete)])
    m, p = M_INPUTS, max(1, n // 2)
    dt = True if discrete else 0
    Q = _chain(rng, N, discrete)
    M = _modes(rng, n, N, discrete)
    B = rng.standard_normal((N, n, m))
    C = np.eye(n)[:p]
    noise = rng.standard_normal((N, n, 2))
    for _ in range(100):
        K0 = GAIN * rng.standard_normal((m, p)) / np.sqrt(p)
        A = M - B @ K0 @ C
        open_loop = mjls.MarkovJumpSystem(A, np.zeros((N, n, 0)), np.zeros((N, 0, n)), Q,
                                          dt=dt)
        if not mjls.ms_stability(open_loop).stable:
            break
    else:
        raise RuntimeError(f"no open-loop unstable draw at n={n}, N={N}")
    return mjls.MarkovJumpSystem(A, B, C, Q, disturbance=noise, process_noise=noise, dt=dt)


def full_state(sys: mjls.MarkovJumpSystem) -> mjls.MarkovJumpSystem:
    """The plant with ``C = I``: output feedback is state feedback."""
    return mjls.MarkovJumpSystem(sys.stacked.A, sys.stacked.B, np.eye(sys.nstates),
                                 sys.generator, disturbance=sys.stacked.disturbance,
                                 process_noise=sys.stacked.process_noise, dt=sys.dt)


def _lqr(sys: mjls.MarkovJumpSystem):
    return mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))


def lqr_loop(sys: mjls.MarkovJumpSystem) -> mjls.MarkovJumpSystem:
    """The ``lqr`` loop from the disturbance to the state."""
    return full_state(sys).feedback(_lqr(sys).gains)


def detector(sys: mjls.MarkovJumpSystem) -> mjls.Detector:
    """A symmetric detector of the plant's modes, wrong 10 % of the time."""
    if sys.isdtime():
        return mjls.Detector.symmetric(sys.nmodes, 0.1, dt=True)
    return mjls.Detector.symmetric(sys.nmodes, 0.1, refresh_rate=3.0)


def lqr_cost(sys: mjls.MarkovJumpSystem, P) -> float:
    """The optimal H2 cost of ``lqr``'s Riccati solution: sum_i pi_i tr(G_i' P_i G_i)."""
    P, G = np.stack(P), sys.stacked.process_noise
    if sys.isdtime():
        P = np.einsum("ij,jab->iab", sys.generator, P)
    pi = sys.stationary_distribution()
    return float(np.einsum("i,iak,iab,ibk->", pi, G, P, G))


# -- the cases --------------------------------------------------------------------------------
#: (function, method) -> call on the plant; the first method of a function is its default.
CASES = {
    ("lqr", "riccati"): _lqr,
    ("h2_synthesis state", "riccati"): lambda s: mjls.h2_synthesis(s, feedback="state"),
    ("h2_synthesis state", "lmi"): lambda s: mjls.h2_synthesis(s, feedback="state",
                                                              method="lmi"),
    ("hinf_synthesis state", "riccati"): lambda s: mjls.hinf_synthesis(
        s, feedback="state", method="riccati"),
    ("hinf_synthesis state", "lmi"): lambda s: mjls.hinf_synthesis(s, feedback="state",
                                                                  method="lmi"),
    ("ssc_synthesis (C = I)", "forward"): lambda s: mjls.ssc_synthesis(full_state(s),
                                                                       form="forward"),
    ("ssc_synthesis (C = I)", "congruence"): lambda s: mjls.ssc_synthesis(
        full_state(s), form="congruence"),
    ("h2_synthesis output", "forward"): lambda s: mjls.h2_synthesis(s, feedback="output",
                                                                   form="forward"),
    ("h2_synthesis output", "congruence"): lambda s: mjls.h2_synthesis(
        s, feedback="output", form="congruence"),
    ("hinf_norm", "riccati"): lambda s: mjls.hinf_norm(lqr_loop(s), method="riccati"),
    ("hinf_norm", "lmi"): lambda s: mjls.hinf_norm(lqr_loop(s), method="lmi"),
    ("ms_stability", "exact"): lambda s: mjls.ms_stability(lqr_loop(s)),
}


def _check_loop(res) -> str:
    """'ok' if the returned loop passes the exact mean-square test."""
    verdict = mjls.ms_stability(res.closed_loop)
    return "ok" if verdict.stable else f"NOT MS-stable (abscissa {verdict.abscissa:.3g})"


def _check_h2(res, sys) -> str:
    outcome = _check_loop(res)
    if outcome != "ok":
        return outcome
    cost = lqr_cost(sys, _lqr(sys).P)
    gap = abs(res.norm**2 - cost) / cost
    return "ok" if gap <= H2_RTOL else f"H2 cost {res.norm**2:.8g} vs lqr {cost:.8g}"


def _state(name: str):
    calls = {
        "lqr": (_lqr, lambda res, s: "ok" if mjls.ms_stability(
            full_state(s).feedback(res.gains)).stable else "NOT MS-stable"),
        "ssc_synthesis (C = I, forward)": (
            lambda s: mjls.ssc_synthesis(full_state(s), form="forward"),
            lambda res, s: _check_loop(res)),
        "h2_synthesis state": (lambda s: mjls.h2_synthesis(s, feedback="state"), _check_h2),
        "hinf_synthesis state": (lambda s: mjls.hinf_synthesis(s, feedback="state"),
                                 lambda res, s: _check_loop(res)),
    }
    return calls[name]


def _output(name: str):
    calls = {
        "ssc_synthesis output": lambda s: mjls.ssc_synthesis(s, form="forward"),
        "h2_synthesis output": lambda s: mjls.h2_synthesis(s, feedback="output",
                                                           form="forward"),
        "hinf_synthesis output": lambda s: mjls.hinf_synthesis(s, feedback="output",
                                                               form="forward"),
        "detector_ssc_synthesis": lambda s: mjls.detector_ssc_synthesis(s, detector(s),
                                                                        form="forward"),
        "detector_h2_synthesis": lambda s: mjls.detector_h2_synthesis(s, detector(s),
                                                                      form="forward"),
        "detector_hinf_synthesis": lambda s: mjls.detector_hinf_synthesis(s, detector(s),
                                                                          form="forward"),
    }
    return calls[name], lambda res, s: _check_loop(res)


def _target(kind: str, name: str):
    if kind == "state":
        return _state(name)
    if kind == "norm":
        method = name.split()[-1]
        return (lambda s: mjls.hinf_norm(lqr_loop(s), method=method),
                lambda res, s: "ok" if np.isfinite(res.norm) else "no norm")
    return _output(name)


#: (kind, name, n, N) of the targets; the ratio of a "state" case is to lqr at its size.
TARGETS = [
    *[("state", name, 20, 8) for name in ("lqr", "ssc_synthesis (C = I, forward)",
                                          "h2_synthesis state", "hinf_synthesis state")],
    *[("norm", f"hinf_norm {method}", 40, 8) for method in ("riccati", "lmi")],
    *[("output", name, 20, 4) for name in ("ssc_synthesis output", "h2_synthesis output",
                                           "hinf_synthesis output")],
    *[("output", name, 10, 4) for name in ("detector_ssc_synthesis",
                                           "detector_h2_synthesis",
                                           "detector_hinf_synthesis")],
]


# -- running cases with a time limit ----------------------------------------------------------
def _child(job, queue) -> None:
    kind, key, n, N, discrete = job
    sys = plant(n, N, discrete)
    if kind == "scaling":
        call, check = CASES[key], None
    else:
        call, check = _target(kind, key)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = call(sys)
        seconds = time.perf_counter() - start
        queue.put((seconds, "ok" if check is None else check(res, sys)))
    except Exception as exc:  # the table records why a case failed
        queue.put((time.perf_counter() - start, f"{type(exc).__name__}"))


def run_case(job, timeout: float) -> tuple[float, str]:
    """Seconds and outcome of one case in a child process ('over the limit' if killed)."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(job, queue))
    proc.start()
    proc.join(timeout)
    if proc.is_alive():
        proc.kill()
        proc.join()
        return timeout, "over the limit"
    return queue.get() if not queue.empty() else (float("nan"), "crashed")


def scaling(sizes, timeout: float) -> list[tuple]:
    rows = []
    for discrete in (False, True):
        domain = "DT" if discrete else "CT"
        for key in CASES:
            stopped = ""
            for n, N in sizes:
                if stopped:
                    rows.append((*key, domain, n, N, float("nan"), f"not run ({stopped} below)"))
                    continue
                seconds, outcome = run_case(("scaling", key, n, N, discrete), timeout)
                rows.append((*key, domain, n, N, seconds, outcome))
                if outcome != "ok":
                    stopped = outcome
                print(f"{domain} {key[0]:<24} {key[1]:<11} n={n:<3} N={N:<2} {seconds:8.2f} s"
                      f"  {outcome}", flush=True)
    return rows


def print_scaling(rows, sizes) -> None:
    header = " | ".join(f"n={n}, N={N}" for n, N in sizes)
    print(f"\n| time | function | method | {header} |\n|---|---|---|" + "---|" * len(sizes))
    for domain in ("CT", "DT"):
        for key in CASES:
            cells = [f"{s:.2f} s" if o == "ok" else o for (*k, d, _, _, s, o) in rows
                     if tuple(k) == key and d == domain]
            print(f"| {domain} | {key[0]} | {key[1]} | " + " | ".join(cells) + " |")


def best_of(job, timeout: float, repeat: int) -> tuple[float, str]:
    """The least seconds of ``repeat`` runs of a case; the first failure if one fails."""
    runs = [run_case(job, timeout) for _ in range(repeat)]
    failed = [run for run in runs if run[1] != "ok"]
    return failed[0] if failed else min(runs)


def targets(timeout: float, repeat: int, only: str | None = None) -> None:
    print("| time | call | n | N | seconds | / lqr | outcome |\n"
          "| --- | --- | --- | --- | --- | --- | --- |")
    for discrete in (False, True):
        domain, reference = ("DT" if discrete else "CT"), None
        for kind, name, n, N in TARGETS:
            if only is not None and kind != only:
                continue
            if discrete and name == "detector_ssc_synthesis":
                print(f"| {domain} | {name} | {n} | {N} | - | - | continuous time only |")
                continue
            seconds, outcome = best_of((kind, name, n, N, discrete), timeout, repeat)
            if name == "lqr":
                reference = seconds if outcome == "ok" else None
            ratio = (f"{seconds / reference:.1f}" if kind == "state" and reference
                     and outcome == "ok" else "-")
            print(f"| {domain} | {name} | {n} | {N} | {seconds:.2f} | {ratio} | {outcome} |",
                  flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--csv", default=None)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--targets", action="store_true",
                        help="the issue's target sizes in one run (module docstring)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="targets: the least time of this many runs of each case")
    parser.add_argument("--only", choices=["state", "norm", "output"],
                        help="targets: only the cases of this kind")
    args = parser.parse_args()
    if args.targets:
        targets(args.timeout, args.repeat, args.only)
        return
    sizes = QUICK if args.quick else SIZES
    facts = {"command": " ".join(["python", "benchmarks/bench_design.py", *sys.argv[1:]]),
             "timeout": args.timeout, "cores": os.cpu_count(),
             "load_average": os.getloadavg()[0], "python": platform.python_version(),
             "mjls": mjls.__version__, "started": time.strftime("%Y-%m-%d", time.gmtime())}
    rows = scaling(sizes, args.timeout)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["function", "method", "time", "n", "N", "seconds", "outcome"])
            writer.writerows(rows)
        Path(args.csv).with_suffix(".json").write_text(json.dumps(facts, indent=1) + "\n")
    print_scaling(rows, sizes)


if __name__ == "__main__":
    main()
