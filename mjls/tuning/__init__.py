"""Structured gains tuned on the exact closed-loop criterion, and the sampled-loop check.

* ``structure``: :class:`GainStructure`, a linear map from free parameters to one gain per
  mode of the loop's chain (mode-dependent, mode-independent, indexed by a detector
  output, masked, decentralised on a product chain);
* ``cost``: the exact stationary H2 cost of a static-gain loop, measurement noise through
  the gain included, and its gradient by one adjoint coupled Lyapunov solve;
* ``problem``: the loops of one design (generators, the detector's joint chain, sampling);
* ``optimise``: :func:`tune`, the starts, the BFGS runs, the H-infinity polish and the
  verification; ``result``: :class:`TuneResult`;
* ``sampled``: :func:`check_sampled`, the exact mean-square test of a continuous-time
  design run at a sample period.
"""

from __future__ import annotations

from .optimise import tune
from .result import TuneResult
from .sampled import check_sampled
from .structure import GainStructure

__all__ = ["GainStructure", "TuneResult", "check_sampled", "tune"]
