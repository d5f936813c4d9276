"""The one result type of every synthesis: :class:`DesignResult` and its solver facts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _report
from .._linalg import readonly
from ..model import MarkovJumpSystem

__all__ = ["DesignResult", "SolverFacts"]


@dataclass(frozen=True)
class SolverFacts:
    """What the numerical solver did: its name, final status, time and the problem's size.

    Attributes
    ----------
    name : str
        The cvxpy solver name (``'CLARABEL'``, ``'SCS'``, ...).
    status : str
        Its final status (``'optimal'`` for every returned design).
    solve_time : float
        Wall-clock seconds of the solves, compilation included.
    sizes : dict
        ``'variables'`` (scalar unknowns), ``'constraints'`` and ``'largest_cone'`` (the
        order of the largest semidefinite cone) of the first problem solved.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> facts = mjls.ssc_synthesis(sys).solver
    >>> facts.name, facts.status, facts.sizes["largest_cone"]
    ('CLARABEL', 'optimal', 2)
    """

    name: str
    status: str
    solve_time: float
    sizes: dict = field(default_factory=dict)

    @classmethod
    def of(cls, problem, name: str, status: str, solve_time: float) -> SolverFacts:
        """The facts of a solved cvxpy problem."""
        from cvxpy.constraints import PSD

        cones = [c.args[0].shape[0] for c in problem.constraints if isinstance(c, PSD)]
        sizes = {"variables": int(sum(v.size for v in problem.variables())),
                 "constraints": len(problem.constraints),
                 "largest_cone": max(cones, default=0)}
        return cls(name=name, status=status, solve_time=float(solve_time), sizes=sizes)

    def describe(self) -> str:
        return f"{self.name} {self.status}, {self.solve_time:.3g} s"


@dataclass(frozen=True, kw_only=True, repr=False, eq=False)
class DesignResult(_report.Summary):
    r"""Verified feedback gains and the loop they close: the result of every synthesis.

    Every design function returns one (or a subclass that adds the method's own numbers);
    none returns gains that the exact analysis of the closed loop has not verified.

    Attributes
    ----------
    gains : tuple of ndarray
        One gain per gain index: :math:`u = K_g x` (state feedback) or :math:`u = K_g y`
        (output feedback), the index being the mode or the detector output.
    closed_loop : MarkovJumpSystem
        The loop the verification analysed.
    verified : bool
        True: a result is never returned unverified.
    criterion : str
        ``'stabilising'``, ``'PGC'``, ``'H2'``, ``'Hinf'`` or ``'LQR'``.
    feedback : str
        ``'state'`` or ``'output'``.
    method : str
        The family of the method that computed the gains: ``'lmi-congruence'`` (the
        change of variables :math:`S_i = P_i^{-1}`) or ``'riccati'`` (the coupled Riccati
        equations of :func:`mjls.lqr`, also behind H2 state feedback).
    norm : float or None
        The achieved value of the criterion by exact analysis of :attr:`closed_loop`
        (H2 norm, certified H-infinity upper value); None where the criterion is no norm.
    level : float or None
        The value the method promised (the LMI optimum); None where it promises none.
    abscissa : float
        Exact mean-square abscissa of the loop (< 0; log spectral radius in discrete time).
    certificate : object
        The method's certificate: the Lyapunov stack, a :class:`mjls.UBSCertificate`, a
        :class:`mjls.HinfCertificate`, the Riccati solution.
    solver : SolverFacts or None
        The numerical solver's facts (None for methods that solve no SDP).
    outputs : tuple of str or None
        The detector output names that index the gains, if any.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], disturbance=1.0)
    >>> res = mjls.hinf_synthesis(sys)
    >>> isinstance(res, mjls.DesignResult), res.criterion, res.verified, type(res.gains)
    (True, 'Hinf', True, <class 'tuple'>)
    """

    gains: tuple
    closed_loop: MarkovJumpSystem
    verified: bool = True
    criterion: str
    feedback: str
    method: str
    norm: float | None = None
    level: float | None = None
    abscissa: float
    certificate: Any = None
    solver: SolverFacts | None = None
    outputs: tuple | None = None

    @property
    def status(self) -> str | None:
        """The solver's final status (``solver.status``), None without a solver."""
        return None if self.solver is None else self.solver.status

    @property
    def solve_time(self) -> float | None:
        """Seconds in the solver (``solver.solve_time``), None without a solver."""
        return None if self.solver is None else self.solver.solve_time

    def _title(self) -> str:
        facts = "" if self.solver is None else f"; {self.solver.describe()}"
        return (f"{type(self).__name__}: {self.criterion} {self.feedback}-feedback design "
                f"({self.method}), verified{facts}")

    def _gain_rows(self) -> list[_report.Row]:
        sign = "u = K x" if self.feedback == "state" else "u = K y"
        rows = []
        for g, K in enumerate(self.gains):
            name = f"K[{g}]" if self.outputs is None else f"K[{g}] ({self.outputs[g]!r})"
            rows.append((name, _report.matrix(K), sign if g == 0 else ""))
        return rows

    def _rows(self) -> list[_report.Row]:
        rows = self._gain_rows()
        if self.level is not None:
            rows.append(("level", _report.num(self.level, 6), "promised level"))
        if self.norm is not None:
            rows.append(("norm", _report.num(self.norm, 6), "achieved, by exact analysis"))
        rows.append(("abscissa", _report.num(self.abscissa), "exact mean-square test, < 0"))
        return rows


def frozen_gains(K: np.ndarray) -> tuple:
    """A gain stack as the tuple of read-only arrays that results hold."""
    return tuple(readonly(Kg) for Kg in K)
