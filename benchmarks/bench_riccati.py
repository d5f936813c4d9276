"""Time and iterations of ``mjls.lqr``: coupled Riccati equations with n = 30, N = 4.

Target: the continuous-time problem (n = 30 states, N = 4 modes, m = 3 inputs: 3600
unknowns, so the coupled Lyapunov solves run matrix-free) is solved to the default
tolerance in under 10 s on a 2-core machine.

The instances are random and open-loop mean-square unstable: continuous time, each A_i a
scaled Gaussian matrix shifted by -0.3 I with rates drawn uniformly in [0.5, 2]; discrete
time, Gaussian A_i of spectral radius about 1.03 with random transition probabilities.
Run as a script, ``python benchmarks/bench_riccati.py``: it prints the best of
``--repeat`` runs with the start-up sweeps, Newton-Kleinman steps, final residual, the
open- and closed-loop mean-square rates and the load average (the machine may be shared).
Or with pytest-benchmark: ``pytest benchmarks/bench_riccati.py --benchmark-only
-p no:cacheprovider``.

``python benchmarks/bench_riccati.py --compare`` measures the choices made in
``mjls.riccati`` (settings of its private modules) within one run, alternating the
variants (min and median of
``--repeat`` runs, default 5; speed-up medians are of the per-round ratios): in continuous
time at n = 30, N = 4 the current method against the former one (``FORMER``: exact
stability test after every start-up sweep, ``solve_continuous_are`` in every sweep, exact
Newton steps from zero) and each of its three changes against the current method with
only that change undone; in discrete time value iteration against Newton-Kleinman
(``DISCRETE_METHOD``) at n = 10-30, N = 2-4.  ``--only continuous`` or
``--only discrete`` runs one part.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import mjls

TARGET_SECONDS = 10.0

#: Settings of ``mjls.riccati`` that give the former continuous-time method.
FORMER = {"STARTUP_TEST": "exact", "SWEEP_METHOD": "care", "NEWTON_FORCING": 0.0}


def instance(n: int = 30, N: int = 4, m: int = 3, *, discrete: bool = False,
             seed: int = 0) -> mjls.MarkovJumpSystem:
    """Random mean-square-unstable but stabilisable MJLS (checked by the solve itself)."""
    rng = np.random.default_rng(seed)
    if discrete:
        A = 1.03 * rng.standard_normal((N, n, n)) / np.sqrt(n)
        P = rng.uniform(0.5, 2.0, (N, N))
        chain = P / P.sum(axis=1, keepdims=True)
    else:
        A = rng.standard_normal((N, n, n)) / np.sqrt(n) - 0.3 * np.eye(n)
        chain = rng.uniform(0.5, 2.0, (N, N))
        np.fill_diagonal(chain, 0.0)
        np.fill_diagonal(chain, -chain.sum(axis=1))
    B = rng.standard_normal((N, n, m))
    return mjls.MarkovJumpSystem(list(A), list(B), np.eye(n), chain, dt=True if discrete else 0)


def solve(sys: mjls.MarkovJumpSystem) -> mjls.LQRResult:
    return mjls.lqr(sys, np.eye(sys.nstates), np.eye(sys.ninputs))


def test_continuous_n30_N4(benchmark):
    sys = instance()
    res = benchmark.pedantic(solve, args=(sys,), rounds=1, iterations=1)
    benchmark.extra_info.update(newton=res.iterations, sweeps=res.startup_iterations,
                                residual=res.residual)
    assert res.stability.stable and res.residual < 1e-9
    assert benchmark.stats.stats.max < TARGET_SECONDS


def test_discrete_n30_N4(benchmark):
    sys = instance(discrete=True)
    res = benchmark.pedantic(solve, args=(sys,), rounds=1, iterations=1)
    assert res.stability.stable and res.residual < 1e-9


def _alternate(variants, repeat: int) -> dict:
    times: dict = {name: [] for name, _ in variants}
    for _name, func in variants:      # warm-up
        func()
    for _ in range(repeat):
        for name, func in variants:
            start = time.perf_counter()
            func()
            times[name].append(time.perf_counter() - start)
    return {name: np.array(t) for name, t in times.items()}


def _ratio_line(label: str, old: np.ndarray, new: np.ndarray) -> str:
    return (f"{label:<40} before min {old.min():7.3f} s median {np.median(old):7.3f} s | "
            f"after min {new.min():7.3f} s median {np.median(new):7.3f} s | speed-up min "
            f"{old.min() / new.min():5.2f} median {np.median(old / new):5.2f}")


def _with_settings(settings: dict, func):
    from mjls.riccati import _solver, newton, startup

    home = {"STARTUP_TEST": startup, "SWEEP_METHOD": startup, "NEWTON_FORCING": newton,
            "DISCRETE_METHOD": _solver}

    def run():
        saved = {name: getattr(home[name], name) for name in settings}
        for name, value in settings.items():
            setattr(home[name], name, value)
        try:
            return func()
        finally:
            for name, value in saved.items():
                setattr(home[name], name, value)
    return run


def compare_continuous(repeat: int) -> None:
    sys = instance()
    variants = [("former", _with_settings(FORMER, lambda: solve(sys))),
                ("current", lambda: solve(sys))]
    variants += [(name, _with_settings({name: value}, lambda: solve(sys)))
                 for name, value in FORMER.items()]
    t = _alternate(variants, repeat)
    print(_ratio_line("lqr continuous n=30 N=4 (former -> current)", t["former"],
                      t["current"]))
    for name, value in FORMER.items():
        print(_ratio_line(f"  {name} = {value!r} -> current", t[name], t["current"]))


def compare_discrete(repeat: int) -> None:
    for n, N in ((10, 2), (10, 4), (30, 2), (30, 4)):
        dsys = instance(n, N, 3, discrete=True)
        t = _alternate([("newton", _with_settings({"DISCRETE_METHOD": "newton"},
                                                  lambda s=dsys: solve(s))),
                        ("auto", _with_settings({"DISCRETE_METHOD": "auto"},
                                                lambda s=dsys: solve(s)))], repeat)
        print(_ratio_line(f"lqr discrete n={n} N={N} (Newton -> value it.)", t["newton"],
                          t["auto"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=None)
    parser.add_argument("--compare", action="store_true")
    parser.add_argument("--only", choices=("continuous", "discrete"), default=None)
    args = parser.parse_args()
    if args.compare:
        if args.only != "discrete":
            compare_continuous(args.repeat or 5)
        if args.only != "continuous":
            compare_discrete(args.repeat or 5)
        return
    args.repeat = args.repeat or 3
    for discrete in (False, True):
        sys = instance(discrete=discrete)
        open_loop = mjls.ms_stability(sys)
        before = os.getloadavg()[0]
        best = np.inf
        for _ in range(args.repeat):
            start = time.perf_counter()
            res = solve(sys)
            best = min(best, time.perf_counter() - start)
        after = os.getloadavg()[0]
        kind = "discrete" if discrete else "continuous"
        verdict = "" if discrete else (" (within target)" if best < TARGET_SECONDS
                                       else " (OVER target)")
        print(f"{kind:>10}: n=30 N=4 m=3: best of {args.repeat} {best:.2f} s{verdict}; "
              f"{res.startup_iterations} start-up sweeps, {res.iterations} Newton steps, "
              f"residual {res.residual:.1e}; open-loop rate {open_loop.abscissa:+.3f}, "
              f"closed-loop rate {res.stability.abscissa:+.3f}; load average {before:.2f} -> "
              f"{after:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
