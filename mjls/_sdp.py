"""The semidefinite-programming core shared by every LMI in mjls.

One place for: which cvxpy solver runs (:data:`DEFAULT_SOLVER`, then
:data:`FALLBACK_SOLVER`), how a solve is run and how its status is judged, the named
tolerances of the floating-point verification, and the checks that turn a solver's answer
into a certificate (:class:`Checks`, :func:`definite_slack`).  Nothing here knows about
Markov jump systems.  Used by :mod:`mjls.lmi` and :mod:`mjls.intermittent`.

**Solver choice.**  ``solver=None`` means :data:`DEFAULT_SOLVER` (Clarabel, an
interior-point solver), or :data:`FALLBACK_SOLVER` (SCS) when Clarabel is not installed.
A named solver must be an installed cvxpy solver that accepts semidefinite constraints;
anything else is a ``ValueError`` naming ``solver``.

**Status policy.**  Only the status ``"optimal"`` is accepted.  ``"optimal_inaccurate"``,
``"infeasible"``, ``"unbounded"`` (and their inaccurate forms) and a solver crash all raise
:class:`mjls.InfeasibleError` carrying the status.

**No silent retry.**  A numerically failed solve is *not* retried with the fallback
solver: an interior-point failure is rarely cured by a first-order method of lower
accuracy, whose answer would then fail the floating-point verification anyway, and a retry
would make a result depend on which of two solvers happened to answer.  The error message
of a numerical failure says how to try another solver (``solver='SCS'``); whatever solver
answers, its result goes through the same verification.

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
from .exceptions import InfeasibleError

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

    def raise_if_failed(self, what: str, status: str) -> None:
        if self.failures:
            worst = min(self.failures, key=lambda item: item[1])
            listed = "; ".join(f"{label} (margin {s:.3g})" for label, s in self.failures[:4])
            more = f" and {len(self.failures) - 4} more" if len(self.failures) > 4 else ""
            raise InfeasibleError(
                f"{what} failed floating-point verification: {listed}{more}",
                status=status, margin=worst[1],
            )


def definite_slack(M: np.ndarray, negative: bool) -> tuple[float, float]:
    """Slack of ``M > 0`` (or ``M < 0``) as an eigenvalue, and its roundoff scale."""
    eig = np.linalg.eigvalsh(sym(M))
    slack = -eig[-1] if negative else eig[0]
    return float(slack), EIG_RTOL * max(norm2(M), np.finfo(float).tiny)


def solve(problem, solver: str, solver_options: dict | None, what: str, cp) -> tuple[str, float]:
    """Solve; return (status, wall time).  A solver crash becomes InfeasibleError."""
    # cvxpy's default warm start hands the previous solution to the solver; for re-solved
    # parametrised problems that makes the answer depend on the order of the solves (and
    # was slower here), so it is off unless solver_options asks for it.
    options = {"warm_start": False, **(solver_options or {})}
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # an inaccurate status is raised as InfeasibleError by the caller
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver=solver, **options)
    except cp.error.SolverError as exc:
        raise InfeasibleError(f"{what}: the solver {solver} failed: {exc}"
                              f"{failure_hint('solver_error', solver)}",
                              status="solver_error") from None
    return str(problem.status), time.perf_counter() - start


def require_optimal(status: str, what: str, solver: str) -> None:
    """Raise :class:`mjls.InfeasibleError` unless ``status`` is ``"optimal"``."""
    if status != "optimal":
        raise InfeasibleError(
            f"{what}: solver {solver} did not return an optimal solution (status "
            f"{status!r}){failure_hint(status, solver)}", status=status
        )


def failure_hint(status: str, solver: str) -> str:
    """Advice appended to the message of a failed solve ('' when infeasibility is proven)."""
    if status in PROVEN_STATUSES:
        return ""
    other = FALLBACK_SOLVER if solver != FALLBACK_SOLVER else DEFAULT_SOLVER
    return (f"; this is a numerical failure, not a proof of infeasibility: another "
            f"solver (solver={other!r}) may succeed, and its answer is verified the same way")


def values(variables) -> np.ndarray | None:
    """The values of a list of same-shape cvxpy variables, stacked; None if any is unset."""
    if any(v.value is None for v in variables):
        return None
    return np.stack([np.asarray(v.value, dtype=float) for v in variables])
