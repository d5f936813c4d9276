r"""An H-infinity cruise controller: worst-case gain from the leader's acceleration to the gap.

The ACC error model (:func:`mjls.acc.acc_system`) has the leader's acceleration enter as the
disturbance :math:`d`, :math:`E = [0; -1]`, and the paper's perception model: in mode 0
(misdetected) only the speed error is measured, in mode 1 both.  The design is
mode-dependent static output feedback :math:`u = K_i y` (continuous time) minimising the
H-infinity norm from :math:`d` to

.. math::

    z = \begin{bmatrix} x_1 \\ \rho\, u \end{bmatrix}
    \qquad (x_1 \text{ the gap error}, \ \rho = \text{``control_weight''}),

by :func:`mjls.hinf_synthesis` with ``feedback="output"`` (the structural constraint of
the paper's Proposition 2: a sufficient condition).

The disturbance is matched (:math:`E = -B`): with unbounded gains the controller could
cancel it, so the infimum of the criterion is :math:`\rho` and is not attained.  The
design therefore asks for the level :math:`(1 + \text{backoff})\,\rho`; with the defaults
(:math:`\rho = 1`, ``HINF_BACKOFF`` = 0.5) the detected-mode gain is close to the paper's PGC
gain and the misdetected-mode speed gain about five times larger.  Measurement noise is not
in the criterion; its effect is reported next to it (the exact stationary :math:`E|x|^2` of
the loop), and in the Monte Carlo study (``python -m mjls.acc``, row ``Hinf``) that noise
makes its accelerations much larger than PGC's.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..hinf import HinfCertificate, hinf_norm
from ..model import MarkovJumpSystem
from ..moments import steady_state_moment
from ..norm_synthesis import NormSynthesis, hinf_synthesis
from ..simulation import StaticGain
from .model import LOW_MISDETECTION, acc_system

__all__ = ["HINF_BACKOFF", "HINF_CONTROL_WEIGHT", "HinfDesign", "hinf_controller",
           "hinf_design"]

#: Default weight :math:`\rho` of the acceleration in the performance output.
HINF_CONTROL_WEIGHT = 1.0

#: Default relative level above the (unattained) infimum :math:`\rho`.
HINF_BACKOFF = 0.5

#: The gap-error output of the error state.
_GAP_ERROR = np.array([[1.0, 0.0]])


@dataclass(frozen=True, repr=False)
class HinfDesign:
    r"""A verified H-infinity ACC design and the facts that compare it with other designs.

    Attributes
    ----------
    gains : list of ndarray
        :math:`K_i` (1, 2) for :math:`u = K_i y`.
    synthesis : NormSynthesis
        The synthesis result (level, achieved norm, solver facts).
    gap_norm : HinfCertificate
        H-infinity norm of the loop from :math:`d` to the gap error alone.
    stationary_mean_square : float
        Exact stationary :math:`E|x|^2` of the loop under the measurement noise (d = 0).

    Examples
    --------
    >>> from mjls.acc.hinf import hinf_design
    >>> design = hinf_design()
    >>> bool(design.gains[0][0, 0] == 0.0), design.synthesis.norm <= design.synthesis.level
    (True, True)
    """

    gains: list
    synthesis: NormSynthesis
    gap_norm: HinfCertificate
    stationary_mean_square: float

    def _rows(self) -> list[tuple[str, str]]:
        s = self.synthesis
        with np.printoptions(precision=3, suppress=True):
            gains = "; ".join(f"K{i} = {K}" for i, K in enumerate(self.gains))
        return [("gains (u = K_i y)", gains),
                ("level asked / achieved (d -> [x1; rho u])", f"{s.level:.4g} / {s.norm:.4g}"),
                ("H-infinity norm d -> gap error", f"{self.gap_norm.norm:.4g}"),
                ("stationary E|x|^2 (noise)", f"{self.stationary_mean_square:.4g}")]

    def __repr__(self) -> str:
        return "\n".join(["HinfDesign (ACC, static output feedback)"]
                         + [f"  {k}: {v}" for k, v in self._rows()])

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                       for k, v in self._rows())
        return f"<div><p><b>HinfDesign (ACC)</b></p><table>{rows}</table></div>"


def hinf_design(
    sys: MarkovJumpSystem | None = None,
    *,
    control_weight: float = HINF_CONTROL_WEIGHT,
    backoff: float = HINF_BACKOFF,
    solver: str | None = None,
) -> HinfDesign:
    r"""Design the mode-dependent H-infinity output feedback of the ACC loop.

    Minimises the H-infinity norm from the leader's acceleration to
    :math:`[x_1; \rho u]` over :math:`u = K_i y` (module docstring) and reports the
    verified gains with the norm to the gap error alone and the stationary noise response.

    Parameters
    ----------
    sys : MarkovJumpSystem, optional
        The ACC error model; default ``acc_system(LOW_MISDETECTION)``.
    control_weight : float
        :math:`\rho` (default ``HINF_CONTROL_WEIGHT`` = 1).
    backoff : float
        Level asked above the infimum (default ``HINF_BACKOFF`` = 0.5).
    solver : str, optional
        cvxpy SDP solver (default Clarabel).

    Returns
    -------
    HinfDesign

    Raises
    ------
    mjls.InfeasibleError
        If the synthesis is shown infeasible (:func:`mjls.hinf_synthesis`).
    mjls.SolverError
        If a solve of the synthesis or of :func:`mjls.hinf_norm` fails numerically, or the
        gains fail verification.

    Examples
    --------
    >>> from mjls.acc.hinf import hinf_design
    >>> design = hinf_design()
    >>> print(f"gap-error norm {design.gap_norm.norm:.2f}")
    gap-error norm 0.39
    """
    sys = acc_system(LOW_MISDETECTION) if sys is None else sys
    result = hinf_synthesis(sys, feedback="output", input="disturbance", output=_GAP_ERROR,
                            control_weight=[[float(control_weight)]], backoff=backoff,
                            solver=solver)
    cl = sys.feedback(result.gains)
    gap_norm = hinf_norm(cl, output=_GAP_ERROR, solver=solver)
    mean_square = float(np.trace(steady_state_moment(cl)))
    return HinfDesign(list(result.gains), result, gap_norm, mean_square)


def hinf_controller(setting: Any) -> StaticGain:
    """The study's controller factory: the H-infinity gains on the design plant, held per sample.

    ``setting`` is a :class:`mjls.acc.controllers.Setting` (its ``design_plant``,
    ``sample_period`` and ``memo`` are used); the design is computed once per design
    generator.

    Parameters
    ----------
    setting : Setting
        The study's setting.

    Returns
    -------
    StaticGain

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> from mjls.acc import acc_system
    >>> from mjls.acc.hinf import hinf_controller
    >>> setting = SimpleNamespace(design_plant=acc_system(), sample_period=0.05,
    ...                           memo=lambda key, compute: compute())
    >>> hinf_controller(setting).gains[0].shape
    (1, 2)
    """
    plant = setting.design_plant
    key = ("hinf", tuple(np.asarray(plant.generator).ravel().round(12)))
    design = setting.memo(key, lambda: hinf_design(plant))
    return StaticGain(design.gains, setting.sample_period)
