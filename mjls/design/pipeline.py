"""The one pipeline from a design problem to a verified gain.

validate (the entry point builds a :class:`DesignProblem`) -> build (the formulation's
constraints and objective) -> solve (the status policy of :mod:`mjls._sdp`) -> refine
(an optional second solve of the formulation) -> re-check the solver's variables in
floating point -> recover the gains -> close the loop (the criterion's loop) -> verify it
by exact analysis (the criterion's test) -> a :class:`Design` the entry point turns into
its result.  :func:`design` runs it all; :func:`finish` is the part after the solve, for a
caller that re-solves one compiled problem (:func:`mjls.pgc_sweep`).

A continuous-time design may be asked to hold at the rate a computer applies it
(``sample_period``): :func:`check_period` validates the request before the solve and
:func:`verify_sampled` tests the returned gains on the sampled loop, for every entry point.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol

import numpy as np

from .._sdp import Checks, judge, run, solve_tight
from .._validation import check_positive
from ..exceptions import SolverError
from ..model import MarkovJumpSystem, check_system
from .result import SolverFacts


class Formulation(Protocol):
    """What the pipeline needs of a formulation (see the package docstring)."""

    name: str
    unit: float

    def build(self, cp) -> tuple[list, Any]: ...

    def refine(self, cp, solver: str, solver_options: dict | None, what: str) -> float: ...

    def check(self, checks: Checks) -> None: ...

    def recover(self) -> np.ndarray: ...

    def certificate(self) -> Any: ...

    def level(self, optimum: float) -> float | None: ...


class Design(NamedTuple):
    """What the pipeline hands back to an entry point."""

    gains: np.ndarray
    closed_loop: MarkovJumpSystem
    solver: SolverFacts
    optimum: float
    level: float | None
    check: Any            # the criterion's verification (LyapunovCheck or NormCheck)


def compile_problem(formulation: Formulation, cp):
    """The cvxpy problem of a formulation (built once; re-solvable when parametrised)."""
    constraints, objective = formulation.build(cp)
    return cp.Problem(cp.Minimize(objective), constraints)


def design(problem, formulation: Formulation, cp, solver: str,
           solver_options: dict | None, what: str, tight: bool = False,
           compiled=None) -> Design:
    """Build, solve, refine and :func:`finish`.

    ``tight``: solve under the named retry :func:`mjls._sdp.solve_tight` (the norm
    designs) instead of a single :func:`mjls._sdp.run`.  ``compiled``: the formulation's
    problem if :func:`compile_problem` has built it already.
    """
    compiled = compile_problem(formulation, cp) if compiled is None else compiled
    status, elapsed = (solve_tight if tight else run)(compiled, solver, solver_options,
                                                      what, cp)
    judge(status, what, solver)
    optimum = formulation.unit * _root(compiled.objective.value)
    elapsed += formulation.refine(cp, solver, solver_options, what)
    facts = SolverFacts.of(compiled, solver, status, elapsed)
    return finish(problem, formulation, compiled, facts, what, solver_options, optimum)


def _root(value) -> float:
    """The square root of an objective value (the norm designs minimise a squared norm)."""
    return math.sqrt(max(float(value), 0.0)) if value is not None else math.nan


def finish(problem, formulation: Formulation, compiled, facts: SolverFacts, what: str,
           solver_options: dict | None = None, optimum: float | None = None) -> Design:
    """Judge, re-check, recover, close the loop and verify it; SolverError on a bad answer.

    ``optimum`` is the level at the solve, ``unit`` times the square root of the
    objective (default: its value now).
    """
    judge(facts.status, what, facts.name)
    if any(v.value is None for v in compiled.variables()):
        raise SolverError(f"{what}: the solver returned no values", solver=facts.name,
                          status=facts.status)
    checks = Checks()
    formulation.check(checks)
    checks.raise_if_failed(what, facts.status, facts.name)
    try:
        gains = formulation.recover()
    except np.linalg.LinAlgError:
        raise SolverError(f"{what}: singular variables, no gains", solver=facts.name,
                          status=facts.status) from None
    criterion = problem.criterion
    cl = criterion.loop(problem, gains)
    optimum = (formulation.unit * _root(compiled.objective.value) if optimum is None
               else optimum)
    level = formulation.level(optimum)
    check = criterion.verify(problem, cl, formulation.certificate(), level, what, facts,
                             solver_options)
    return Design(gains=gains, closed_loop=cl, solver=facts, optimum=optimum, level=level,
                  check=check)


SAMPLE_PERIOD_DOC = """sample_period : float, optional
        Continuous time only: also verify the gains at this sample period with a zero-order
        hold (:func:`mjls.check_sampled`, the exact mean-square test of the sampled loop)
        and raise :class:`mjls.InfeasibleError` if that loop is not mean-square stable.
        Default None: no sampled-loop check."""


def check_period(sys: MarkovJumpSystem, sample_period: Any) -> float | None:
    """``sample_period`` validated before a design is computed (None: no sampled check)."""
    if sample_period is None:
        return None
    check_system(sys, "sys", time="continuous")
    return check_positive(sample_period, "sample_period")


def verify_sampled(result, sys: MarkovJumpSystem, sample_period: float | None,
                   detector=None):
    """``result`` if its gains keep the loop sampled at ``sample_period`` stable, else raise.

    The InfeasibleError of :func:`mjls.check_sampled` is the verdict: the exact test shows
    that these gains fail at that period.
    """
    if sample_period is None:
        return result
    # mjls.tuning builds on the detector layer, which builds on this module
    from ..tuning.sampled import check_sampled

    check_sampled(sys, result.gains, sample_period, feedback=result.feedback,
                  detector=detector)
    return result
