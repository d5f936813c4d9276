"""The result of a filter design: the filter, its certified norm and the loop that proved it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._report import Row, Summary, matrix, num
from ..detector.detectors import Detector, JointChain
from ..model import MarkovJumpSystem
from ._problem import FilterMatrices

__all__ = ["FilterDesign"]


@dataclass(frozen=True, repr=False)
class FilterDesign(Summary):
    r"""A verified filter whose matrices are indexed by the detector output.

    Attributes
    ----------
    criterion : str
        ``'Hinf'`` or ``'H2'``.
    filter : FilterMatrices
        The stacks ``(A_f, B_f, C_f, D_f)``, one entry per detector output (per mode when
        the mode is observed, one when mode-independent).
    norm : float
        The certified value: the upper value of :func:`mjls.hinf_norm` of
        :attr:`error_loop` (H-infinity), or its exact H2 norm.
    level : float
        The level the LMIs promise for this filter; ``norm <= level * (1 + rtol)``.
    optimum : float
        The LMIs' optimal level (``level`` is it backed off by ``backoff``).
    error_loop : MarkovJumpSystem
        The filter-error system on the joint chain, state ``(x, x_f)``: ``A`` the blocks
        ``[[A_i, 0], [B_f,l C_i, A_f,l]]``, inputs, ``disturbance`` and ``process_noise``
        ``[[E_i], [B_f,l D_i]]`` (``w``), output ``[L_i - D_f,l C_i, -C_f,l]``.
    feedthrough : ndarray, shape (K, r, q)
        ``F_i - D_f,l D_i`` of every joint state (a :class:`MarkovJumpSystem` has no
        feedthrough; pass it to :func:`mjls.hinf_norm` as ``feedthrough``).
    certificate : HinfCertificate or None
        The H-infinity certificate of the error loop (None for H2).
    abscissa : float
        Exact mean-square abscissa of the error loop (< 0; discrete time: radius - 1).
    verified : bool
        Always True: a design that fails its certification raises instead.
    rtol, backoff : float
        The tolerance of the certification and the backoff that passed it.
    detector : Detector or None
        None when the filter sees the mode.
    chain : JointChain
        The joint chain of (mode, output) the error loop lives on.
    solver, status : str
    solve_time : float
        Seconds in the design SDP solves (the certificate has its own ``solve_time``).
    plant : MarkovJumpSystem
        The plant the filter was designed for.
    estimate : ndarray, shape (N, r, n)
        ``L_i`` of every mode.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], disturbance=[[1.0, 0.0]])
    >>> design = mjls.h2_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])
    >>> design.filter.B.shape, design.verified
    ((1, 1, 1), True)
    """

    criterion: str
    filter: FilterMatrices
    norm: float
    level: float
    optimum: float
    error_loop: MarkovJumpSystem
    feedthrough: np.ndarray
    certificate: Any
    abscissa: float
    verified: bool
    rtol: float
    backoff: float
    detector: Detector | None
    chain: JointChain
    solver: str
    status: str
    solve_time: float
    plant: MarkovJumpSystem
    estimate: np.ndarray

    @property
    def outputs(self) -> tuple[str, ...]:
        """Names of what indexes the filters: the mode names, or the detector outputs."""
        if self.detector is None:
            return tuple(self.error_loop.mode_names)
        return tuple(self.detector.output_names)

    def _title(self) -> str:
        name = "H-infinity" if self.criterion == "Hinf" else "H2"
        seen = ("mode observed" if self.detector is None else
                "mode-independent" if self.detector.noutputs == 1 else
                f"detector with {self.detector.noutputs} outputs")
        return (f"{name} filter ({seen}): certified norm {self.norm:.6g}, verified; solver "
                f"{self.solver} status {self.status}, {self.solve_time:.3g} s")

    def _rows(self) -> list[Row]:
        rows: list[Row] = [
            ("norm", num(self.norm, 6), "certified on error_loop"),
            ("level", num(self.level, 6), "LMI level at the backoff"),
            ("optimum", num(self.optimum, 6), "LMI optimum"),
            ("abscissa", num(self.abscissa), "exact mean-square abscissa of error_loop"),
        ]
        names = ("A", "B", "C", "D")
        for k, label in enumerate(self.outputs):
            for name, M in zip(names, self.filter, strict=True):
                rows.append((f"filter.{name}[{k}]", matrix(M[k]), label if name == "A" else ""))
        return rows
