"""Exceptions raised by mjls."""

from __future__ import annotations

__all__ = ["InfeasibleError", "SolverError"]


class InfeasibleError(RuntimeError):
    """A synthesis or analysis problem has no verified solution.

    Raised when the solver reports infeasibility or an inaccurate solution, or when the
    solution it returns fails the floating-point re-verification.  No gains or
    certificates are ever returned in that case.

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
        details = []
        if status is not None:
            details.append(f"solver status {status!r}")
        if margin is not None:
            details.append(f"worst margin {margin:.3g}")
        super().__init__(message + (f" ({', '.join(details)})" if details else ""))
        self.status = status
        self.margin = margin


class SolverError(RuntimeError):
    """A numerical method failed: no result, and no proof that none exists.

    Distinct from :class:`InfeasibleError`, which means that the problem was shown to
    have no solution: a solver that stops early, reports an inaccurate solution or cannot
    reach the requested tolerance raises this instead.

    Parameters
    ----------
    message : str
        What failed and what to try.
    solver : str
        The method or solver (e.g. ``'riccati'``, ``'CLARABEL'``).
    status : str
        Its status (e.g. ``'rtol not met'``).

    Examples
    --------
    >>> import mjls
    >>> err = mjls.SolverError("bracket too wide", solver="riccati", status="rtol not met")
    >>> err.solver, err.status, isinstance(err, mjls.InfeasibleError)
    ('riccati', 'rtol not met', False)
    """

    def __init__(self, message: str, *, solver: str, status: str) -> None:
        super().__init__(f"{message} (solver {solver!r}, status {status!r})")
        self.solver = solver
        self.status = status
