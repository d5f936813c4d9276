"""The forward (moment) and lifted LMI forms against today's congruence forms.

For stabilisation, H2 and H-infinity, state and output feedback, continuous and discrete
time, and detector-indexed gains on a joint chain, on a seeded random family: the fraction
of problems certified (gains whose loop passes :func:`mjls.ms_stability` and, for the
norms, whose exact :func:`mjls.h2_norm` or certified :func:`mjls.hinf_norm` is at most the
promised level), and the wall time (solve and verification).  Each case runs in a child
process with a time limit; a case over the limit counts as not certified.

Families (``m = 3`` inputs; ``p = n / 2`` outputs for output feedback):

* state feedback: ``A_i`` Gaussian / sqrt(n), shifted by +0.3 (continuous time) or scaled
  by 1.2 (discrete time): usually unstable, stabilisable;
* output feedback and detectors: plants ``A_i = Abar_i - B_i K* C_i`` with a mean-square
  stable ``Abar`` and one shared gain ``K*``, redrawn until the open loop is unstable: every
  problem has a static (even mode-independent) stabilising output feedback.

The ``crossover`` group times the public entry points in both forms, per size, on the
output-feedback and detector families (two seeds each): a design counts as certified when
the entry point returns (it verifies its own result).  Its rows, written to a CSV with
``--csv``, are the measurement behind the default ``form`` (docs/user_guide/forms.md reads
``docs/user_guide/data/forms_crossover.csv``).

Run: ``python benchmarks/bench_forms.py [--quick] [--timeout 150] [--only state|output|
detector|solvers|crossover] [--csv FILE]``; it prints one markdown table per group.
"""

from __future__ import annotations

import argparse
import csv
import math
import multiprocessing as mp
import time
import warnings

import numpy as np

import mjls
from mjls.design import _forward as fw

TIGHT = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
CANDIDATE = ("optimal", "optimal_inaccurate")
HINF_BACKOFF, RTOL = 1e-3, 1e-5
HEADER = ("| case | certified | median s | max s | median s in the solves |\n"
          "| --- | --- | --- | --- | --- |")


# -- the families -----------------------------------------------------------------------------
def _generator(rng, N: int, discrete: bool) -> np.ndarray:
    if discrete:
        return rng.dirichlet(2 * np.ones(N), size=N)
    Q = rng.uniform(0.2, 2.0, size=(N, N))
    np.fill_diagonal(Q, 0.0)
    return Q - np.diag(Q.sum(axis=1))


def _dt(discrete: bool):
    return True if discrete else 0


def _stable(A, Q, discrete) -> bool:
    N, n = A.shape[:2]
    return bool(mjls.ms_stability(mjls.MarkovJumpSystem(
        A, np.zeros((N, n, 0)), np.zeros((N, 0, n)), Q, dt=_dt(discrete))).stable)


def family(kind: str, n: int, N: int, discrete: bool, seed: int) -> dict:
    rng = np.random.default_rng([seed, n, N, discrete])
    m, p = 3, max(n // 2, 1)
    Q = _generator(rng, N, discrete)
    B = rng.normal(size=(N, n, m))
    if kind == "state":
        A = rng.normal(size=(N, n, n)) / math.sqrt(n)
        A = 1.2 * A if discrete else A + 0.3 * np.eye(n)
        C = np.repeat(np.eye(n)[None], N, axis=0)
    else:
        C = rng.normal(size=(N, p, n))
        while True:
            Abar = rng.normal(size=(N, n, n)) / math.sqrt(n)
            Abar = 0.6 * Abar if discrete else Abar - 1.2 * np.eye(n)
            if _stable(Abar, Q, discrete):
                break
        while True:
            A = Abar - B @ (rng.normal(size=(m, p)) / math.sqrt(p)) @ C
            if not _stable(A, Q, discrete):
                break
    return {"A": A, "B": B, "C": C, "Q": Q, "G": rng.normal(size=(N, n, 2)),
            "E": rng.normal(size=(N, n, 2)), "discrete": discrete}


def _system(data: dict) -> mjls.MarkovJumpSystem:
    return mjls.MarkovJumpSystem(data["A"], data["B"], data["C"], data["Q"],
                                 process_noise=data["G"], disturbance=data["E"],
                                 dt=_dt(data["discrete"]))


# -- the local pipeline for the new forms: solve, recover, verify -----------------------------
#: Clarabel settings tried in turn (tight tolerances only for H2, whose optimum is flat in
#: the gains); the last one is the cure for the NumericalError at the first iteration that
#: Clarabel's equilibration meets on some lifted discrete-time problems.
ATTEMPTS = {"CLARABEL": [TIGHT, {}, {"static_regularization_constant": 1e-6}]}


def _solve(f, solver: str, tight: bool) -> str:
    problem = f.problem()
    attempts = ATTEMPTS.get(solver, [{}])
    status = "solver_error"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for options in attempts if tight else attempts[1:] or attempts:
            try:
                problem.solve(solver=solver, **options)
                status = str(problem.status)
            except Exception:  # a solver crash is a failure of this attempt only
                status = "solver_error"
            if status == "optimal":
                break
    return status


def _loop(data: dict, K: np.ndarray, index, criterion: str) -> mjls.MarkovJumpSystem:
    A, B, C, Q = data["A"], data["B"], data["C"], data["Q"]
    if index is not None:
        A, B, C, Q = A[index[0]], B[index[0]], C[index[0]], index[2]
    N, n = A.shape[:2]
    gain = K[np.arange(N) if index is None else index[1]] @ C
    out = np.concatenate([np.repeat(np.eye(n)[None], N, 0), gain], axis=1)
    G = data["G"] if index is None else data["G"][index[0]]
    E = data["E"] if index is None else data["E"][index[0]]
    return mjls.MarkovJumpSystem(A + B @ gain, E if criterion == "Hinf" else np.zeros((N, n, 0)),
                                 out, Q, process_noise=G, dt=_dt(data["discrete"]))


def forward(data: dict, design: str, index=None, solver: str = "CLARABEL",
            dilation=None) -> dict:
    """Build, solve, recover and verify one new-form design; certified True/False."""
    A, B, C, Q = data["A"], data["B"], data["C"], data["Q"]
    if index is not None:
        A, B, C, Q = A[index[0]], B[index[0]], C[index[0]], index[2]
    kw = {"discrete": data["discrete"], "index": None if index is None else index[1]}
    sub = (lambda X: X) if index is None else (lambda X: X[index[0]])
    start = time.perf_counter()
    if design == "stab":
        f = fw.stabilisation(A, B, Q, C, dilation=dilation, **kw)
    elif design == "H2":
        f = fw.h2(A, B, Q, sub(data["G"]), C, dilation=dilation, **kw)
    else:
        f = fw.hinf(A, B, Q, sub(data["E"]), C, **kw)
    status = _solve(f, solver, tight=design == "H2")
    if status in CANDIDATE and design == "Hinf":
        f = fw.hinf(A, B, Q, sub(data["E"]), C, gamma=f.level() * (1 + HINF_BACKOFF), **kw)
        status = _solve(f, solver, tight=False)
    solved = time.perf_counter() - start
    result = {"status": status, "certified": False, "solve": solved, "cones": max(f.cones)}
    if status not in CANDIDATE:
        result["time"] = solved
        return result
    try:
        K = f.gains()
    except (np.linalg.LinAlgError, TypeError):
        result["time"] = time.perf_counter() - start
        return result
    cl = _loop(data, K, index, design)
    result.update(_verify(cl, design, f.level()))
    result["time"] = time.perf_counter() - start
    return result


def _verify(cl, design: str, level) -> dict:
    if design == "Hinf":
        cert = mjls.hinf_norm(cl)
        return {"certified": bool(cert.abscissa < 0 and cert.norm <= level * (1 + RTOL)),
                "norm": cert.norm, "level": level}
    if not mjls.ms_stability(cl).stable:
        return {"certified": False}
    if design == "stab":
        return {"certified": True}
    norm = mjls.h2_norm(cl)
    return {"certified": bool(norm <= level * (1 + RTOL)), "norm": norm, "level": level}


def congruence(data: dict, design: str, feedback: str, detector=None) -> dict:
    """Today's public synthesis call (it verifies its own result)."""
    sys = _system(data)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if detector is not None:
                call = {"stab": mjls.detector_ssc_synthesis, "H2": mjls.detector_h2_synthesis,
                        "Hinf": mjls.detector_hinf_synthesis}[design]
                res = call(sys, detector)
            elif design == "stab":
                res = mjls.ssc_synthesis(sys)
            else:
                call = mjls.h2_synthesis if design == "H2" else mjls.hinf_synthesis
                res = call(sys, feedback=feedback)
        level = getattr(res, "level", None)
        ok, norm = True, getattr(res, "norm", None)
    except (mjls.InfeasibleError, ValueError) as exc:
        ok, level, norm = False, None, type(exc).__name__
    return {"certified": ok, "time": time.perf_counter() - start, "level": level,
            "norm": norm}


def lqr_time(data: dict) -> float:
    """Seconds of mjls.lqr on the plant (nan when it finds no stabilising gain)."""
    start = time.perf_counter()
    try:
        mjls.lqr(_system(data), np.eye(data["A"].shape[1]), np.eye(data["B"].shape[2]))
    except mjls.InfeasibleError:
        return float("nan")
    return time.perf_counter() - start


# -- running cases with a time limit ----------------------------------------------------------
def _child(conn, fn, args):
    try:
        conn.send(fn(*args))
    except Exception as exc:  # e.g. the H-infinity analysis failing: counted in the table
        conn.send({"certified": False, "time": float("nan"), "error": repr(exc)[:120]})
    conn.close()


def limited(fn, args, timeout: float) -> dict:
    parent, child = mp.Pipe(duplex=False)
    proc = mp.get_context("fork").Process(target=_child, args=(child, fn, args))
    start = time.perf_counter()
    proc.start()
    if parent.poll(timeout):
        out = parent.recv()
        proc.join()
        return out
    proc.kill()
    proc.join()
    return {"certified": False, "time": time.perf_counter() - start, "timeout": True}


def _detector_index(data: dict, M: int):
    N = data["A"].shape[0]
    if data["discrete"]:
        det = mjls.Detector.symmetric(N, 0.1, dt=True)
    else:
        det = mjls.Detector.symmetric(N, 0.1, refresh_rate=3.0)
    chain = det.joint(data["Q"])
    return det, (chain.modes, chain.outputs, chain.generator)


# -- the groups -------------------------------------------------------------------------------
def _row(label: str, results: list[dict]) -> str:
    if all("skipped" in r for r in results):
        return f"| {label} | n/a ({results[0]['skipped']}) | - | - | - |"
    ok = sum(r["certified"] for r in results)
    times = [r["time"] for r in results if np.isfinite(r.get("time", np.nan))]
    over = sum(bool(r.get("timeout")) for r in results)
    med = f"{np.median(times):.2f}" if times else "-"
    solves = [r["solve"] for r in results if "solve" in r]
    solve = f"{np.median(solves):.2f}" if solves else "-"
    errors = sum("error" in r for r in results)
    notes = [f"{over} over the limit"] * bool(over) + [f"{errors} raised"] * bool(errors)
    note = f" ({', '.join(notes)})" if notes else ""
    return (f"| {label} | {ok}/{len(results)}{note} | {med} | {max(times, default=0):.2f} | "
            f"{solve} |")


def _seeds(n: int, seeds: int) -> int:
    """Fewer seeds at n >= 10, where one case takes up to a minute."""
    return seeds if n < 10 else max(1, seeds - 1)


def group(kind: str, sizes, seeds: int, timeout: float, designs=("stab", "H2", "Hinf")):
    print(f"\n### {kind} feedback\n")
    print(HEADER)
    for discrete in (False, True):
        for n, N in sizes:
            cases = [family(kind, n, N, discrete, s) for s in range(_seeds(n, seeds))]
            tag = f"{'DT' if discrete else 'CT'} n={n} N={N}"
            if kind == "state":
                lq = [lqr_time(d) for d in cases]
                ok = [t for t in lq if np.isfinite(t)]
                med, top = (f"{np.median(ok):.3f}", f"{max(ok):.3f}") if ok else ("-", "-")
                print(f"| {tag} lqr | {len(ok)}/{len(lq)} | {med} | {top} | - |")
            for design in designs:
                new = [limited(forward, (d, design), timeout) for d in cases]
                print(_row(f"{tag} {design} new", new), flush=True)
                # today's forms are known to fail at n = 16, N = 4: one seed there
                few = cases if n * N <= 40 else cases[:1]
                old = [limited(congruence, (d, design, kind), timeout) for d in few]
                print(_row(f"{tag} {design} congruence", old), flush=True)


def detector_group(sizes, seeds: int, timeout: float):
    print("\n### detector-indexed output feedback (Detector.symmetric, 10 % error)\n")
    print(HEADER)
    for discrete in (False, True):
        for n, N in sizes:
            cases = [family("output", n, N, discrete, s) for s in range(_seeds(n, seeds))]
            tag = f"{'DT' if discrete else 'CT'} n={n} {N}x{N} joint"
            for design in ("stab", "H2"):
                variants = [(None, "new"), (3.0, "new dilated")]
                for dilation, name in variants:
                    new = [limited(_detector_forward, (d, design, dilation), timeout)
                           for d in cases]
                    print(_row(f"{tag} {design} {name}", new), flush=True)
                old = [limited(_detector_congruence, (d, design), timeout) for d in cases]
                print(_row(f"{tag} {design} congruence", old), flush=True)


def _detector_forward(data, design, dilation):
    _, index = _detector_index(data, data["A"].shape[0])
    return forward(data, design, index=index, dilation=dilation)


def _detector_congruence(data, design):
    det, _ = _detector_index(data, data["A"].shape[0])
    if design == "stab" and data["discrete"]:
        return {"certified": False, "time": float("nan"), "skipped": "continuous time only"}
    return congruence(data, design, "output", detector=det)


def solver_group(seeds: int, timeout: float):
    import cvxpy

    solvers = [s for s in ("CLARABEL", "SCS", "CVXOPT", "SDPA", "MOSEK")
               if s in cvxpy.installed_solvers()]
    print(f"\n### SDP solvers on the new forms (installed: {', '.join(solvers)})\n")
    print(HEADER)
    for solver in solvers:
        for kind, design in (("state", "H2"), ("output", "stab"), ("output", "H2"),
                             ("state", "Hinf")):
            cases = [family(kind, 10, 4, False, s) for s in range(seeds)]
            res = [limited(forward, (d, design, None, solver), timeout) for d in cases]
            print(_row(f"{solver} CT n=10 N=4 {kind} {design}", res), flush=True)


#: (design, n, N) of the crossover group: n K (loop states times chain states) from 4 to 40.
CROSSOVER = [(design, n, N) for design in ("stab", "H2", "Hinf")
             for n, N in ((2, 2), (4, 2), (4, 3), (6, 3), (6, 4), (8, 4), (10, 4))]
CROSSOVER_DETECTOR = [(design, n, 2) for design in ("stab", "H2") for n in (2, 4, 6, 10)]
CROSSOVER_FIELDS = ("design", "feedback", "time", "n", "N", "chain_states", "form", "seed",
                    "certified", "seconds", "outcome")


def _public(data: dict, design: str, form: str, detector: bool) -> dict:
    """One public entry point in one form; its result is verified by the entry point."""
    sys = _system(data)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if detector:
                det, _ = _detector_index(data, data["A"].shape[0])
                call = {"stab": mjls.detector_ssc_synthesis,
                        "H2": mjls.detector_h2_synthesis}[design]
                call(sys, det, form=form)
            elif design == "stab":
                mjls.ssc_synthesis(sys, form=form)
            else:
                call = mjls.h2_synthesis if design == "H2" else mjls.hinf_synthesis
                call(sys, feedback="output", form=form)
        outcome = "ok"
    except (mjls.InfeasibleError, mjls.SolverError) as exc:
        outcome = type(exc).__name__
    return {"certified": outcome == "ok", "time": time.perf_counter() - start,
            "outcome": outcome}


def crossover_group(seeds: int, timeout: float, quick: bool) -> list[dict]:
    print("\n### the public designs in both forms, per size (output feedback)\n")
    print("| case | n K | congruence: certified, median s | forward: certified, median s |\n"
          "| --- | --- | --- | --- |")
    cases = [(d, n, N, False) for d, n, N in CROSSOVER]
    cases += [(d, n, N, True) for d, n, N in CROSSOVER_DETECTOR]
    if quick:
        cases = [c for c in cases if c[1] * c[2] <= 8]
    rows = []
    for discrete in (False, True):
        for design, n, N, detector in cases:
            if detector and design == "stab" and discrete:
                continue  # the congruence detector SSC design is continuous time only
            K = N * N if detector else N
            cells = []
            for form in ("congruence", "forward"):
                out = [limited(_public, (family("output", n, N, discrete, s), design, form,
                                         detector), timeout) for s in range(seeds)]
                for s, r in enumerate(out):
                    outcome = "over the limit" if r.get("timeout") else r.get(
                        "outcome", r.get("error", "raised"))
                    rows.append({"design": design,
                                 "feedback": "detector" if detector else "output",
                                 "time": "DT" if discrete else "CT", "n": n, "N": N,
                                 "chain_states": K, "form": form, "seed": s,
                                 "certified": r["certified"], "seconds": r["time"],
                                 "outcome": outcome})
                ok = sum(r["certified"] for r in out)
                cells.append(f"{ok}/{len(out)}, {np.median([r['time'] for r in out]):.2f}")
            tag = f"{'DT' if discrete else 'CT'} {design} {'detector' if detector else 'output'}"
            print(f"| {tag} n={n} N={N} | {n * K} | {cells[0]} | {cells[1]} |", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, two seeds")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=150.0)
    parser.add_argument("--only", choices=["state", "output", "detector", "solvers",
                                           "crossover"])
    parser.add_argument("--csv", default=None, help="the crossover group's rows")
    args = parser.parse_args()
    seeds = 2 if args.quick else args.seeds
    state = [(4, 3), (10, 4)] if args.quick else [(4, 3), (10, 4), (20, 8)]
    output = [(4, 3)] if args.quick else [(4, 3), (10, 4), (20, 4)]
    detector = [(4, 2)] if args.quick else [(10, 2), (10, 4)]
    if args.only in (None, "state"):
        group("state", state, seeds, args.timeout)
    if args.only in (None, "output"):
        group("output", output, seeds, args.timeout)
    if args.only in (None, "detector"):
        detector_group(detector, seeds, args.timeout)
    if args.only in (None, "solvers"):
        solver_group(seeds, args.timeout)
    if args.only in (None, "crossover"):
        rows = crossover_group(2, args.timeout, args.quick)
        if args.csv:
            with open(args.csv, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=CROSSOVER_FIELDS)
                writer.writeheader()
                writer.writerows(rows)


if __name__ == "__main__":
    main()
