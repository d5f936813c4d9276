"""Exceptions raised by mjls.

Two failures are kept apart: :class:`InfeasibleError` says that a problem has no solution
(the solver proved it, or an exact test did), :class:`SolverError` that the numerics failed
and nothing was proven either way.  Neither ever comes with a result.
"""

from __future__ import annotations

__all__ = ["InfeasibleError", "SolverError"]


class InfeasibleError(RuntimeError):
    """A synthesis or analysis problem has no verified solution.

    Raised when infeasibility is shown: the solver's status is ``'infeasible'`` or
    ``'unbounded'`` (a certificate of infeasibility), or an exact test proves that no
    solution of the asked kind exists (for example an exact mean-square test of a loop
    that is unstable).  No gains or certificates are ever returned in that case.  A
    numerical failure is never reported with it (:class:`SolverError`).

    Parameters
    ----------
    message : str
        What failed.
    status : str, optional
        The solver's status string (e.g. ``'infeasible'``, ``'optimal_inaccurate'``).
    margin : float, optional
        The worst violated margin found in verification (negative means violated).

    Examples
    --------
    >>> import mjls
    >>> err = mjls.InfeasibleError("LMI infeasible", status="infeasible")
    >>> err.status
    'infeasible'
    >>> isinstance(err, RuntimeError)
    True
    """

    def __init__(self, message: str, *, status: str | None = None,
                 margin: float | None = None) -> None:
        super().__init__(message + _details(status, margin))
        self.status = status
        self.margin = margin


class SolverError(RuntimeError):
    """A solve failed numerically: no answer, and no proof that none exists.

    Raised when the solver crashes, ends with a status other than ``'optimal'`` that is not
    a proof of infeasibility (``'optimal_inaccurate'``, ``'infeasible_inaccurate'``, a
    limit reached, ...), or returns an "optimal" point that fails the floating-point
    verification of a design.  It is not an :class:`InfeasibleError`: another solver,
    tighter or looser tolerances, or better-scaled data may succeed, and the message says
    which solver failed, how, and what to try.

    Parameters
    ----------
    message : str
        What failed.
    solver : str
        The cvxpy name of the solver that ran.
    status : str
        Its status string (``'solver_error'`` for a crash).
    margin : float, optional
        The worst violated margin found in verification (negative means violated).

    Examples
    --------
    >>> import mjls
    >>> err = mjls.SolverError("SSC synthesis failed", solver="SCS", status="optimal_inaccurate")
    >>> err.solver, err.status, isinstance(err, mjls.InfeasibleError)
    ('SCS', 'optimal_inaccurate', False)
    """

    def __init__(self, message: str, *, solver: str, status: str,
                 margin: float | None = None) -> None:
        super().__init__(message + _details(status, margin, solver))
        #: the message without the solver facts appended
        self.reason = message
        self.solver = solver
        self.status = status
        self.margin = margin


def _details(status: str | None, margin: float | None, solver: str | None = None) -> str:
    details = [] if solver is None else [f"solver {solver}"]
    if status is not None:
        details.append(f"solver status {status!r}")
    if margin is not None:
        details.append(f"worst margin {margin:.3g}")
    return f" ({', '.join(details)})" if details else ""
