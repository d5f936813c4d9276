"""The result of :func:`mjls.tune`: verified structured gains and the optimisation's record."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._report import Row, matrix, num
from ..design import DesignResult
from .structure import GainStructure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["TuneResult"]


@dataclass(frozen=True, kw_only=True, repr=False, eq=False)
class TuneResult(DesignResult):
    r"""Structured gains tuned on the exact closed-loop cost by :func:`mjls.tune`, verified.

    A :class:`mjls.DesignResult` with the record of the optimisation.

    Attributes
    ----------
    gains : tuple of ndarray
        One (m, p) gain per gain index of :attr:`structure` (``u = K_g y``, or ``x`` for
        state feedback); with a detector, one per detector output.
    closed_loop : MarkovJumpSystem
        The performance loop the verification analysed (at the worst generator of a
        robust design): noise ``[B K D, W]``, output ``[C_z; D_u K C]``; discrete time
        with ``dt = sample_period`` for a sampled design.
    verified : bool
        Always True: the gains pass the exact mean-square test and their cost is the
        exact analysis' value.
    criterion : str
        ``'H2'`` or ``'Hinf'``.
    feedback : str
        ``'state'`` or ``'output'``.
    method : str
        ``'tune'``.
    norm : float
        The achieved criterion by exact analysis: the H2 norm (root of the stationary
        cost, :func:`mjls.h2_norm` plus the held noise of the input in discrete time), or
        the certified upper value of :func:`mjls.hinf_norm`; the worst over ``generators``.
    level : None
        No promised level (there is no bound to promise).
    abscissa : float
        Exact mean-square abscissa of :attr:`closed_loop` (``log`` of the radius in
        discrete time), from :func:`mjls.ms_stability`.
    certificate : HinfCertificate or None
        The H-infinity certificate of the worst loop (None for H2).
    solver : None
        No SDP is solved by the tuning itself.
    outputs : tuple of str or None
        The detector output names that index the gains, if any.
    structure : GainStructure
        The parametrisation that was tuned.
    theta : ndarray
        The tuned parameters (``gains == structure.stack(theta)``).
    history : ndarray
        The H2 norm after each BFGS iteration of the best run, starting at its start; for
        ``'Hinf'`` the certified upper value of the H-infinity norm that ranks the trial
        points (``mjls.tuning.upper``) after each Nelder-Mead iteration of the polish,
        starting at the H2 design.
    start : str
        Name of the start the best run came from.
    starts : tuple of (str, float)
        Every start tried and its H2 norm (of the surrogate for ``'Hinf'``; ``inf``: not
        stabilising, or the design failed, its reason in the name).
    norms : tuple of float
        The achieved criterion at each generator (one entry without ``generators``).
    sample_period : float or None
        The period of the sampled-data loop that was tuned and verified.
    decay : float or None
        The decay-rate constraint: abscissa at most ``-decay``.
    iterations : int
        Iterations of the best run.

    Examples
    --------
    The scalar LQ problem :math:`\dot x = x/2 + u + w`, cost :math:`x^2 + u^2`: the optimal
    cost is the Riccati solution :math:`P = (1 + \sqrt 5)/2`.

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[0.5]], [[1.0]], [[1.0]], [[-1, 1], [1, -1]],
    ...                             process_noise=1.0)
    >>> res = mjls.tune(sys, feedback="state")
    >>> res.verified, res.abscissa < 0, round(res.norm ** 2, 6)
    (True, True, 1.618034)
    """

    method: str = "tune"
    structure: GainStructure
    theta: np.ndarray
    history: np.ndarray
    start: str
    starts: tuple
    norms: tuple
    sample_period: float | None
    decay: float | None
    iterations: int

    def _title(self) -> str:
        kind = "state" if self.feedback == "state" else "output"
        where = (f", sampled at {self.sample_period:g} s" if self.sample_period is not None
                 else "")
        return (f"TuneResult: {self.criterion} {kind}-feedback gains, {self.structure.nparams} "
                f"parameters{where}, verified")

    def _rows(self) -> list[Row]:
        rows: list[Row] = []
        for g, K in enumerate(self.gains):
            label = f"gains[{g}]"
            note = f"output {self.outputs[g]!r}" if self.outputs is not None else ""
            rows.append((label, matrix(K), note))
        worst = " (worst over the generators)" if len(self.norms) > 1 else ""
        rows += [("norm", num(self.norm), f"exact analysis{worst}"),
                 ("abscissa", num(self.abscissa), "exact mean-square abscissa"),
                 ("start", self.start, f"best of {len(self.starts)} starts"),
                 ("iterations", str(self.iterations), f"from {num(self.history[0])}")]
        if self.decay is not None:
            rows.append(("decay", num(self.decay), "constraint: abscissa <= -decay"))
        return rows

    def plot_history(self, ax: Any = None) -> Axes:
        """Plot the criterion against the iteration of the best run (log scale).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Axes to draw on (default: a new figure).

        Returns
        -------
        matplotlib.axes.Axes

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem([[0.5]], [[1.0]], [[1.0]], [[-1, 1], [1, -1]],
        ...                             process_noise=1.0)
        >>> ax = mjls.tune(sys, feedback="state").plot_history()
        >>> ax.get_yscale()
        'log'
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots()
        ax.plot(np.arange(self.history.size), self.history, marker=".")
        ax.set_yscale("log")
        ax.set_xlabel("iteration")
        ax.set_ylabel(f"{self.criterion} norm")
        ax.set_title(f"tune: start {self.start!r}")
        return ax
