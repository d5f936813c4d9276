"""Is a continuous-time design stable at the rate it runs?  The exact test of the sampled loop.

A gain designed and verified in continuous time is applied by a computer at the sample
times, held in between (zero-order hold).  The loop that runs is then the discrete-time loop
of :func:`mjls.discretize` closed by the same gains, and it can be mean-square unstable
where the continuous-time loop is stable.  Its exact test is one
:func:`mjls.ms_stability` call on ``N n^2`` unknowns, cheap next to any design.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import as_mode_stack, check_measurement, check_option, check_positive
from ..detector import Detector
from ..estimation import discretize
from ..exceptions import InfeasibleError
from ..model import MarkovJumpSystem, check_system
from ..moments import StabilityResult, ms_stability
from .problem import joint_loop

__all__ = ["check_sampled"]


def check_sampled(
    sys: MarkovJumpSystem,
    gains: Any,
    sample_period: float,
    *,
    feedback: str = "output",
    detector: Detector | None = None,
    measurement: str = "white",
) -> StabilityResult:
    """Exact mean-square test of continuous-time gains run at a sample period; raise if unstable.

    Parameters
    ----------
    sys : MarkovJumpSystem
        The continuous-time open loop.
    gains : array_like
        ``u = K_i y`` (output feedback) or ``u = K_i x`` (state feedback): one gain for
        all modes or one per mode; with ``detector``, one per detector output.
    sample_period : float
        The period of the sample-and-hold.
    feedback : {'output', 'state'}
        What the gains multiply.
    detector : Detector, optional
        Gains indexed by this detector's output (the loop on the joint chain).
    measurement : {'white', 'sampled'}
        The per-sample noise model of :func:`mjls.discretize` (it does not change the
        verdict, only the sampled loop's noise).

    Returns
    -------
    StabilityResult
        The verdict of the sampled loop (stable; ``radius`` below 1).

    Raises
    ------
    mjls.InfeasibleError
        If the sampled loop is not mean-square stable; the message gives the exact spectral
        radius of its second-moment operator.
    ValueError
        On bad arguments (a discrete-time ``sys``, gains of the wrong shape).

    Examples
    --------
    A gain that is fine in continuous time, too fast for 10 Hz:

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[0.0]], [[1.0]], [[1.0]], [[-1, 1], [1, -1]])
    >>> bool(mjls.ms_stability(sys.feedback([[-30.0]])).stable)
    True
    >>> mjls.check_sampled(sys, [[-5.0]], 0.1).radius < 1
    True
    >>> mjls.check_sampled(sys, [[-30.0]], 0.1)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mjls.exceptions.InfeasibleError: the loop sampled at ... exact spectral radius 4 of ...
    """
    sys = check_system(sys, "sys", time="continuous")
    h = check_positive(sample_period, "sample_period")
    feedback = check_option(feedback, "feedback", ("state", "output"))
    check_measurement(measurement)
    plant = sys
    if feedback == "state":
        s = sys.stacked
        plant = MarkovJumpSystem(s.A, s.B, np.eye(sys.nstates), sys.generator)
    count, index = sys.nmodes, np.arange(sys.nmodes)
    if detector is not None:
        if not isinstance(detector, Detector):
            raise ValueError(f"detector must be a Detector or None, got "
                             f"{type(detector).__name__}")
        plant, _, index = joint_loop(plant, detector)
        count = detector.noutputs
    K = as_mode_stack(gains, "gains", count, (sys.ninputs, plant.noutputs))
    loop = discretize(plant, h, measurement=measurement).feedback(np.asarray(K)[index])
    verdict = ms_stability(loop)
    if not verdict.stable:
        raise InfeasibleError(
            f"the loop sampled at sample_period {h:g} (zero-order hold) is not mean-square "
            f"stable: exact spectral radius {verdict.radius:.6g} of its second-moment "
            "operator (>= 1)")
    return verdict
