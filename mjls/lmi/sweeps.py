r"""Remark 6 of the source paper: Proposition 3 over a grid of design values.

Problem 39 is built once with its design values as ``cvxpy.Parameter`` objects and
re-solved at every grid point (disciplined parametrised programming); every point is
verified as a single :func:`mjls.pgc_synthesis` would be.  Continuous or discrete time by
``sys.dt``.
"""

from __future__ import annotations

import html
import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import _report
from .._sdp import require_cvxpy, resolve_solver, run
from .._validation import check_positive
from ..design.criteria import GuaranteedCost
from ..exceptions import InfeasibleError, SolverError
from ..model import MarkovJumpSystem, check_system
from ._common import PGC_MARGIN, check_vertices
from ._synthesis_lmi import SynthesisLMI
from .synthesis import verify_synthesis

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["PGCSweep", "pgc_sweep"]

#: Rows of the text summary of a sweep; the HTML form and ``to_markdown`` show them all.
_REPR_ROWS = 12
_SHORT = ("gamma1", "gamma2", "gamma3", "feasible", "gamma4", "proven_bound", "exact")

_COLUMNS = ("gamma1", "gamma2", "gamma3", "feasible", "status", "gamma4", "bound",
            "proven_bound", "exact", "conservatism", "abscissa", "solve_time")


@dataclass(frozen=True, repr=False)
class PGCSweep:
    """PGC designs over a grid of design values (Remark 6).

    Attributes
    ----------
    table : list of dict
        One row per grid point with keys ``gamma1, gamma2, gamma3, feasible, status,
        gamma4, bound, proven_bound, exact, conservatism, abscissa, solve_time`` and
        ``message`` (why an infeasible point failed; empty otherwise).  Infeasible points
        have NaN in the numeric columns.
    results : list of SynthesisResult or None
        The verified designs, None where infeasible.
    is_dpp : bool
        Whether the parametrised problem is DPP, so every re-solve skipped compilation.
    total_time : float
        Wall-clock seconds for the whole sweep.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> sweep = mjls.pgc_sweep(sys, gamma1=[0.4, 0.8, 3.2], gamma2=0.1, gamma3=1.0)
    >>> [row["feasible"] for row in sweep.table]
    [True, True, False]
    >>> sweep.results[2] is None
    True
    """

    table: list
    results: list
    is_dpp: bool
    total_time: float

    def to_markdown(self, digits: int = 4) -> str:
        """The table as a Markdown (pipe) table.

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(
        ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
        ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
        >>> sweep = mjls.pgc_sweep(sys, gamma1=[0.4, 0.8], gamma2=0.1, gamma3=1.0)
        >>> print(sweep.to_markdown().splitlines()[0])
        | gamma1 | gamma2 | gamma3 | feasible | status | gamma4 | bound | ...
        """
        cols = [*_COLUMNS, "message"]

        def cell(value: Any) -> str:
            if isinstance(value, (bool, np.bool_)):
                return "yes" if value else "no"
            if isinstance(value, float):
                return f"{value:.{digits}g}"
            return str(value).replace("|", "/")

        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(cell(row[c]) for c in cols) + " |" for row in self.table]
        return "\n".join(lines)

    def plot(self, ax: Any = None) -> Axes:
        """Plot the paper's bound (equation 41), proven bound and exact E|x|^2 against gamma1.

        One set of curves per (gamma2, gamma3) pair; infeasible points are left
        out.  matplotlib is imported here.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Axes to draw on (default: a new figure).

        Returns
        -------
        matplotlib.axes.Axes

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
        >>> ax = mjls.pgc_sweep(sys, gamma1=[0.5, 1.0], gamma2=0.5, gamma3=1.0).plot()
        >>> ax.get_yscale()
        'log'
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots()
        pairs = sorted({(r["gamma2"], r["gamma3"]) for r in self.table})
        for k, (g2, g3) in enumerate(pairs):
            rows = [r for r in self.table if (r["gamma2"], r["gamma3"]) == (g2, g3)
                    and r["feasible"]]
            x = [r["gamma1"] for r in rows]
            suffix = f" (gamma2={g2:g}, gamma3={g3:g})" if len(pairs) > 1 else ""
            color = f"C{k % 10}"
            ax.plot(x, [r["bound"] for r in rows], "o-", color=color,
                    label="eq. 41 bound" + suffix)
            ax.plot(x, [r["proven_bound"] for r in rows], "s--", color=color,
                    label="proven bound" + suffix)
            ax.plot(x, [r["exact"] for r in rows], "^:", color=color,
                    label="exact E|x|^2" + suffix)
        ax.set_yscale("log")
        ax.set_xlabel(r"$\bar\gamma_1$ (guaranteed decay rate)")
        ax.set_ylabel(r"stationary $E|x|^2$")
        ax.set_title("PGC design sweep (Remark 6)")
        ax.legend(fontsize="small")
        return ax

    def _title(self) -> str:
        feasible = sum(r["feasible"] for r in self.table)
        return (f"PGCSweep: {len(self.table)} points, {feasible} feasible, "
                f"{self.total_time:.3g} s (parametrised problem, is_dpp={self.is_dpp})")

    def __repr__(self) -> str:
        def cell(value: Any) -> str:
            if isinstance(value, (bool, np.bool_)):
                return "yes" if value else "no"
            return _report.num(value)

        rows = [[cell(r[c]) for c in _SHORT] for r in self.table[:_REPR_ROWS]]
        widths = [max(len(c), *(len(row[k]) for row in rows)) if rows else len(c)
                  for k, c in enumerate(_SHORT)]
        lines = [self._title(), "  " + "  ".join(c.rjust(w) for c, w in zip(_SHORT, widths,
                                                                              strict=True))]
        lines += ["  " + "  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True))
                  for row in rows]
        if len(self.table) > _REPR_ROWS:
            lines.append(f"  ... {len(self.table) - _REPR_ROWS} more rows (.table, "
                         ".to_markdown())")
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        cols = [*_COLUMNS, "message"]
        head = "".join(f"<th>{c}</th>" for c in cols)

        def cell(value: Any) -> str:
            if isinstance(value, float):
                return f"{value:.4g}"
            return html.escape(str(value))

        body = "".join("<tr>" + "".join(f"<td>{cell(r[c])}</td>" for c in cols) + "</tr>"
                       for r in self.table)
        return (f"<div><p><b>{html.escape(self._title())}</b></p>"
                f"<table><tr>{head}</tr>{body}</table></div>")


def _grid(value: Any, name: str) -> list[float]:
    arr = np.atleast_1d(np.asarray(value, dtype=float)) \
        if not isinstance(value, str) else None
    if arr is None or arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a positive number or a non-empty 1-D sequence, "
                         f"got {value!r}")
    return [check_positive(v, f"{name}[{k}]") for k, v in enumerate(arr)]


def pgc_sweep(
    sys: MarkovJumpSystem,
    gamma1: Any,
    gamma2: Any,
    gamma3: Any,
    *,
    solver: str | None = None,
    margin: float = PGC_MARGIN,
    generators: Sequence[Any] | None = None,
    solver_options: dict | None = None,
) -> PGCSweep:
    r"""Solve PGC over a grid of design values (Remark 6: rate versus accuracy).

    Problem 39 is built once with :math:`\bar\gamma_1, \bar\gamma_3^{-1},
    \bar\gamma_2^{-1}` as ``cvxpy.Parameter`` objects (disciplined parametrised
    programming) and re-solved at every point of the Cartesian grid
    ``gamma1 x gamma2 x gamma3``; each solution is verified as in
    :func:`pgc_synthesis`.  Infeasible points are recorded, not raised; a point with
    ``gamma3 < gamma2`` is recorded as infeasible by definition.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Open-loop system, continuous or discrete time.
    gamma1, gamma2, gamma3 : float or sequence of float
        Grid values of :math:`\bar\gamma_1, \bar\gamma_2, \bar\gamma_3` (in discrete
        time every ``gamma1`` must lie in (0, 1)).
    solver, margin, generators, solver_options
        As for :func:`pgc_synthesis`.

    Returns
    -------
    PGCSweep
        ``.table``, ``.results``, ``.to_markdown()``, ``.plot()``.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> sweep = mjls.pgc_sweep(sys, gamma1=[0.2, 0.8, 3.2], gamma2=0.1, gamma3=1.0)
    >>> sweep.is_dpp
    True

    A decay rate of 3.2 is too much to ask with :math:`P_i \le I`:

    >>> [(row["gamma1"], row["feasible"], row["status"]) for row in sweep.table]
    [(0.2, True, 'optimal'), (0.8, True, 'optimal'), (3.2, False, 'infeasible')]
    >>> [round(row["exact"], 3) for row in sweep.table[:2]]
    [0.178, 0.545]
    """
    cp = require_cvxpy("pgc_sweep")
    sys = check_system(sys, "sys")
    g1s, g2s, g3s = _grid(gamma1, "gamma1"), _grid(gamma2, "gamma2"), _grid(gamma3, "gamma3")
    if sys.isdtime() and max(g1s) >= 1:
        raise ValueError("every gamma1 must lie in (0, 1) for a discrete-time system (a "
                         f"decay of E[V] per step), got {max(g1s):g}")
    margin = check_positive(margin, "margin")
    solver = resolve_solver(cp, solver)
    vertices = check_vertices(sys, generators)
    start = time.perf_counter()
    # the design values are parameters of the compiled problem, set point by point
    lmi = SynthesisLMI(cp, sys, vertices, GuaranteedCost(g1s[0], g2s[0], g3s[0], margin))
    table, results = [], []
    for design in itertools.product(g1s, g2s, g3s):
        row, result = _sweep_point(cp, lmi, design, solver, solver_options)
        table.append(row)
        results.append(result)
    return PGCSweep(table=table, results=results, is_dpp=bool(lmi.problem.is_dpp()),
                    total_time=time.perf_counter() - start)


def _sweep_point(cp, lmi: SynthesisLMI, design: tuple[float, float, float], solver: str,
                 solver_options: dict | None) -> tuple[dict, Any]:
    """Solve and verify one grid point; an infeasible point is a row, not an error."""
    g1, g2, g3 = design
    row = {"gamma1": g1, "gamma2": g2, "gamma3": g3}
    result, status, elapsed, message = None, "", math.nan, ""
    if g3 < g2:
        status, message = "not_run", "gamma3 < gamma2"
    else:
        lmi.set_design(g1, g2, g3)
        try:
            status, elapsed = run(lmi.problem, solver, solver_options, "PGC synthesis", cp)
            result = verify_synthesis(lmi, status, solver, elapsed, design)
        except (InfeasibleError, SolverError) as exc:
            status, message = exc.status or status, str(exc)
    nan = math.nan
    row.update(
        feasible=result is not None, status=status,
        gamma4=result.gamma4 if result else nan, bound=result.bound if result else nan,
        proven_bound=result.proven_bound if result else nan,
        exact=result.exact if result else nan,
        conservatism=result.conservatism if result else nan,
        abscissa=result.abscissa if result else nan, solve_time=elapsed, message=message,
    )
    return row, result
