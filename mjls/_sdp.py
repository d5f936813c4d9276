"""The semidefinite-programming core shared by every LMI in mjls.

One place for: which cvxpy solver runs (:data:`DEFAULT_SOLVER`, then
:data:`FALLBACK_SOLVER`), how a solve is run and how its status is judged (only
``"optimal"`` is accepted: ``"optimal_inaccurate"`` is a failure), and the floating-point
checks that turn a solver's answer into a certificate (:class:`Checks`,
:func:`definite_slack`).  Nothing here knows about Markov jump systems.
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


def require_cvxpy(caller: str):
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
        raise InfeasibleError(f"{what}: the solver {solver} failed: {exc}",
                              status="solver_error") from None
    return str(problem.status), time.perf_counter() - start


def require_optimal(status: str, what: str, solver: str) -> None:
    if status != "optimal":
        raise InfeasibleError(
            f"{what}: solver {solver} did not return an optimal solution", status=status
        )
