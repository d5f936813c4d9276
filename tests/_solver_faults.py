"""Solver faults injected into cvxpy, for the tests of the status policy.

``break_solver(monkeypatch, fault, when)`` replaces ``cvxpy.Problem.solve``: a problem for
which ``when(problem)`` holds (default: every problem) crashes with
``cvxpy.error.SolverError`` (``fault='crash'``) or ends with the status ``fault`` and no
values, as a solver that gave up would; any other problem is solved for real.
"""

import cvxpy as cp

REAL_SOLVE = cp.Problem.solve


def break_solver(monkeypatch, fault: str, when=None) -> list:
    """Install the fault; return the list that records each faulty call's problem."""
    calls = []

    def solve(problem, *args, **kwargs):
        if when is not None and not when(problem):
            return REAL_SOLVE(problem, *args, **kwargs)
        calls.append(problem)
        if fault == "crash":
            raise cp.error.SolverError("injected solver crash")
        problem._status = fault
        return None

    monkeypatch.setattr(cp.Problem, "solve", solve)
    return calls


def maximising(problem) -> bool:
    """Problems that maximise (the centring step of hinf_norm, the margin of Sinopoli)."""
    return isinstance(problem.objective, cp.Maximize)
