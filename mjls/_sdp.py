"""The semidefinite-programming core shared by every LMI in mjls.

One place for: which cvxpy solver runs (:data:`DEFAULT_SOLVER`, then
:data:`FALLBACK_SOLVER`), how a solve is run and how its status is judged, the named
tolerances of the floating-point verification, and the checks that turn a solver's answer
into a certificate (:class:`Checks`, :func:`definite_slack`).  Nothing here knows about
Markov jump systems.  Used by :mod:`mjls.design`, :mod:`mjls.lmi`, :mod:`mjls.hinf` and
:mod:`mjls.intermittent`.

**Solver choice.**  ``solver=None`` means :data:`DEFAULT_SOLVER` (Clarabel, an
interior-point solver), or :data:`FALLBACK_SOLVER` (SCS) when Clarabel is not installed.
A named solver must be an installed cvxpy solver that accepts semidefinite constraints;
anything else is a ``ValueError`` naming ``solver``.

**Status policy** (:func:`judge`, used by every design and analysis).  Only the status
``"optimal"`` is accepted.  ``"infeasible"`` and ``"unbounded"`` are the solver's
certificate that no solution exists and raise :class:`mjls.InfeasibleError`; every other
status (``"optimal_inaccurate"``, the inaccurate forms of infeasible and unbounded, a
limit reached) and a solver crash (:func:`run`) raise :class:`mjls.SolverError`, which
names the solver, its status and what to try.  So does an "optimal" answer that fails
the floating-point verification (:meth:`Checks.raise_if_failed`): the solver claimed a
point that is not one, which proves nothing about the problem.  An analysis whose SDP an
exact test has already shown feasible (the bounded real and Gramian LMIs of a loop that
is mean-square stable, the LMI of Sinopoli et al. with its free margin) passes the reason
to :func:`judge`: there an infeasible status contradicts a proof and is a
:class:`mjls.SolverError` as well.

**Bad options.**  ``solver_options`` must be a dict with string keys
(:func:`check_solver_options`); a key the chosen solver does not know is a ``ValueError``
naming ``solver_options``, not the solver's own ``TypeError``.

**No silent retry.**  A numerically failed solve is *not* retried with the fallback
solver: an interior-point failure is rarely cured by a first-order method of lower
accuracy, whose answer would then fail the floating-point verification anyway, and a retry
would make a result depend on which of two solvers happened to answer.  The error message
of a numerical failure says how to try another solver (``solver='SCS'``); whatever solver
answers, its result goes through the same verification.  Two named exceptions, each used
where its docstring says why: :func:`solve_tight` (the same solver, tight tolerances
first) and :func:`is_candidate` (an inaccurate point accepted as a *candidate* that an
exact analysis then proves or rejects).

**Verification.**  A solver's "optimal" is not a proof.  Every certificate is re-checked in
floating point: a matrix that must be definite passes when its extreme eigenvalue clears
zero by :data:`EIG_RTOL` times the size of the terms that form it; a non-strict design
constraint may be violated by at most :data:`FEAS_RTOL` (relative); an equality constraint
has a relative residual of at most :data:`EQ_RTOL`.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ._linalg import sym
from .exceptions import InfeasibleError, SolverError

#: Solver used when ``solver=None``; ``FALLBACK_SOLVER`` if it is not installed.
DEFAULT_SOLVER = "CLARABEL"
FALLBACK_SOLVER = "SCS"

#: A matrix that must be definite passes when its extreme eigenvalue clears zero by this
#: fraction of the size of the terms that form it (floating-point roundoff is ~1e-16).
EIG_RTOL = 1e-9

#: Relative tolerance on non-strict constraints (bounds, decay rates) as returned by a
#: solver (an interior-point solver meets them to about its own tolerance, 1e-8).
FEAS_RTOL = 1e-6

#: Largest accepted relative residual of a linear equality constraint.
EQ_RTOL = 1e-6

#: Statuses that mean the solver proved (to its tolerance) that no solution exists; any
#: other non-optimal status is a numerical failure.
PROVEN_STATUSES = ("infeasible", "unbounded")


def require_cvxpy(caller: str):
    """Import and return cvxpy; the one ImportError text names ``caller`` and the extra."""
    try:
        import cvxpy
    except ImportError as exc:
        raise ImportError(
            f"mjls.{caller} needs cvxpy, which is not installed; install the LMI extra with "
            'pip install "mjls[lmi]"'
        ) from exc
    return cvxpy


def sdp_solvers(cp) -> list[str]:
    """Installed cvxpy solvers that accept semidefinite constraints."""
    from cvxpy.constraints import PSD, SvecPSD
    from cvxpy.reductions.solvers.defines import SOLVER_MAP_CONIC

    installed = set(cp.installed_solvers())
    return [name for name, solver in SOLVER_MAP_CONIC.items()
            if name in installed
            and any(c in solver.SUPPORTED_CONSTRAINTS for c in (PSD, SvecPSD))]


def resolve_solver(cp, solver: str | None) -> str:
    """The cvxpy name of the solver to use (policy in the module docstring)."""
    available = sdp_solvers(cp)
    if solver is None:
        for name in (DEFAULT_SOLVER, FALLBACK_SOLVER):
            if name in available:
                return name
        raise ImportError(
            "no semidefinite solver for cvxpy is installed (mjls uses "
            f"{DEFAULT_SOLVER}, or {FALLBACK_SOLVER}); install the LMI extra with "
            'pip install "mjls[lmi]"'
        )
    if not isinstance(solver, str):
        raise ValueError(
            f"solver must be None or the name of a cvxpy SDP solver, got {solver!r}"
        )
    name = solver.upper()
    if name in available:
        return name
    if name not in cp.settings.SOLVERS:
        reason = "is not a cvxpy solver name"
    elif name not in cp.installed_solvers():
        reason = "is not installed"
    else:
        reason = "cannot solve semidefinite programs"
    raise ValueError(
        f"solver {solver!r} {reason}; expected one of the installed SDP solvers "
        f"{available} (or None for {DEFAULT_SOLVER})"
    )


def norm2(M: np.ndarray) -> float:
    """Spectral norm (0 for an empty matrix)."""
    return float(np.linalg.norm(M, 2)) if M.size else 0.0


class Checks:
    """Floating-point verification: named slacks, positive when satisfied."""

    def __init__(self) -> None:
        self.failures: list[tuple[str, float]] = []
        self.worst = np.inf

    def require(self, label: str, slack: float, threshold: float = 0.0) -> None:
        """Record a check that passes when ``slack > threshold``; keep ``slack - threshold``."""
        excess = float(slack) - threshold
        self.worst = min(self.worst, excess)
        if not excess > 0:
            self.failures.append((label, excess))

    def definite(self, label: str, M: np.ndarray, negative: bool = False) -> bool:
        """Record ``M > 0`` (or ``M < 0``) with the tolerance of :func:`definite_slack`."""
        slack, tol = definite_slack(M, negative)
        self.require(label, slack, tol)
        return slack > tol

    def equality(self, label: str, residual: float, scale: float) -> None:
        """Record a linear equality whose residual norm is ``residual``, terms ``scale``."""
        relative = residual / scale if scale > 0 else 0.0
        self.require(label, EQ_RTOL - relative)

    def raise_if_failed(self, what: str, status: str, solver: str) -> None:
        """Raise :class:`mjls.SolverError` if a check failed.

        The checked point is the answer of ``solver`` with ``status``; a failure of its
        floating-point check is a numerical one (module docstring), not a proof.
        """
        if not self.failures:
            return
        worst = min(self.failures, key=lambda item: item[1])
        listed = "; ".join(f"{label} (margin {s:.3g})" for label, s in self.failures[:4])
        more = f" and {len(self.failures) - 4} more" if len(self.failures) > 4 else ""
        message = f"{what} failed floating-point verification: {listed}{more}"
        raise SolverError(message + numerical_hint(solver), solver=solver, status=status,
                          margin=worst[1])


def definite_slack(M: np.ndarray, negative: bool) -> tuple[float, float]:
    """Slack of ``M > 0`` (or ``M < 0``) as an eigenvalue, and its roundoff scale."""
    eig = np.linalg.eigvalsh(sym(M))
    slack = -eig[-1] if negative else eig[0]
    return float(slack), EIG_RTOL * max(norm2(M), np.finfo(float).tiny)


def check_solver_options(solver_options) -> dict:
    """``solver_options`` as a dict of keyword arguments (``{}`` for None), or ValueError."""
    if solver_options is None:
        return {}
    if not isinstance(solver_options, dict) or not all(isinstance(k, str)
                                                       for k in solver_options):
        raise ValueError(
            "solver_options must be None or a dict of keyword arguments for "
            f"cvxpy.Problem.solve (str keys), got {solver_options!r}"
        )
    return dict(solver_options)


def run(problem, solver: str, solver_options: dict | None, what: str,
        cp) -> tuple[str, float]:
    """Solve once; return (status, wall time).  A crash is a :class:`mjls.SolverError`."""
    options = check_solver_options(solver_options)
    # cvxpy's default warm start hands the previous solution to the solver; for re-solved
    # parametrised problems that makes the answer depend on the order of the solves (and
    # was slower here), so it is off unless solver_options asks for it.
    options = {"warm_start": False, **options}
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # an inaccurate status is judged by the caller's policy
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver=solver, **options)
    except cp.error.SolverError as exc:
        raise SolverError(f"{what}: the solver {solver} failed: {exc}"
                          f"{numerical_hint(solver)}",
                          solver=solver, status="solver_error") from None
    except TypeError as exc:
        # the solver's own complaint about a keyword it does not know
        if set(options) - {"warm_start"}:
            raise ValueError(f"solver_options has a key that solver {solver} does not "
                             f"accept: {exc}") from None
        raise
    return str(problem.status), time.perf_counter() - start


def judge(status: str, what: str, solver: str, feasible: str | None = None) -> None:
    """The status policy (module docstring): return only on ``"optimal"``.

    ``feasible``: why the problem is known to be feasible and bounded (an exact test has
    shown it), for the analyses whose SDP always has a solution; then no status proves
    anything, and ``"infeasible"`` or ``"unbounded"`` is a numerical failure too.
    """
    if status == "optimal":
        return
    message = (f"{what}: solver {solver} did not return an optimal solution (status "
               f"{status!r})")
    if feasible is None and status in PROVEN_STATUSES:
        raise InfeasibleError(message, status=status)
    if feasible is not None:
        message += f"; {feasible}"
    raise SolverError(message + numerical_hint(solver), solver=solver, status=status)


#: Clarabel tolerances that :func:`solve_tight` tries first.
TIGHT_CLARABEL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


def solve_tight(problem, solver: str, solver_options: dict | None, what: str,
                cp) -> tuple[str, float]:
    """Clarabel with :data:`TIGHT_CLARABEL`, then once with its defaults if that fails.

    The one sanctioned retry, for the H2 and H-infinity designs: their optimum is flat in
    the gains, so gains accurate to about 1e-5 need an objective accurate to about 1e-10,
    beyond Clarabel's default tolerance; tolerances that tight sometimes end short of
    "optimal" where the defaults succeed.  It is the same solver on the same problem (not
    a solver of another kind), and the answer goes through the same verification.  With
    another solver or explicit ``solver_options`` it is a single :func:`run`.  Returns the
    status and the total time; the caller judges the status.
    """
    elapsed = 0.0
    if solver == "CLARABEL" and solver_options is None:
        try:
            status, elapsed = run(problem, solver, TIGHT_CLARABEL, what, cp)
        except SolverError:
            status = "solver_error"
        if status == "optimal":
            return status, elapsed
    status, more = run(problem, solver, solver_options, what, cp)
    return status, elapsed + more


#: Statuses whose point may serve as a candidate that an exact test then decides.
CANDIDATE_STATUSES = ("optimal", "optimal_inaccurate")


def is_candidate(status: str, *variables) -> bool:
    """Whether a solve left a point worth handing to an exact test.

    Only for a point whose use is proven independently of the solver's numbers (the
    H-infinity designs' most strictly feasible point, whose gains the exact analysis of
    the closed loop verifies): on the thin feasible set just above an optimum an interior-
    point method often ends "optimal_inaccurate" with a valid point, and rejecting it
    would turn a provable answer into an error.  Never a substitute for :func:`judge` on
    the solve whose value is reported.
    """
    return status in CANDIDATE_STATUSES and all(v.value is not None for v in variables)


def failure_hint(status: str, solver: str) -> str:
    """Advice appended to the message of a failed solve ('' when infeasibility is proven)."""
    return "" if status in PROVEN_STATUSES else numerical_hint(solver)


def numerical_hint(solver: str) -> str:
    """Advice appended to the message of a numerical failure: what to try."""
    other = FALLBACK_SOLVER if solver != FALLBACK_SOLVER else DEFAULT_SOLVER
    return (f"; this is a numerical failure, not a proof of infeasibility: another "
            f"solver (solver={other!r}) may succeed, as may data scaled so that states, "
            f"inputs and outputs have comparable magnitudes; any answer is verified the "
            f"same way")


def values(variables) -> np.ndarray | None:
    """The values of a list of same-shape cvxpy variables, stacked; None if any is unset."""
    if any(v.value is None for v in variables):
        return None
    return np.stack([np.asarray(v.value, dtype=float) for v in variables])
