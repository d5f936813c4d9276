"""IDM in the platoon: every follower runs the ACC study's IDM on its own perception.

Follower k's :class:`~mjls.acc.baselines.IDMController` gets its two measurements (gap and
speed errors to car k - 1) and its own flag, the k-th factor of the joint mode; it dead
reckons the gap through a misdetection and integrates its own commands for its speed, as in
the ACC study (:mod:`mjls.acc.baselines`).  It knows its initial speed and gap
(:func:`~mjls.platoon.initial_state`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..acc.baselines import IDMController
from ..acc.model import DESIRED_GAP, INITIAL_LEADER
from ..model import MarkovJumpSystem
from ..simulation import Controller
from .model import initial_state

__all__ = ["PlatoonIDM"]


class PlatoonIDM(Controller):
    """One IDM per follower on its own measurements and flag (module docstring).

    Parameters
    ----------
    sample_period : float
    factors : array_like of int, shape (N, K)
        :attr:`~mjls.ProductChain.factors` of the platoon's chain.

    Examples
    --------
    >>> import numpy as np
    >>> from mjls.platoon import platoon_chain
    >>> from mjls.platoon.baseline import PlatoonIDM
    >>> idm = PlatoonIDM(0.05, platoon_chain(2, [[-1, 1], [1, -1]]).factors)
    >>> idm.reset(1, None)
    >>> idm(0.0, np.array([[-5.0, -4.0, 0.0, 0.0]]), np.array([3])).round(2)
    array([[0.7 , 0.53]])
    """

    def __init__(self, sample_period: float, factors: Any) -> None:
        super().__init__(sample_period)
        self.factors = np.asarray(factors, dtype=int)
        K = self.factors.shape[1]
        x0 = initial_state(K)
        speeds = INITIAL_LEADER[1] + np.cumsum(x0[1::2])
        self._cars = [IDMController(sample_period, initial_speed=float(speeds[k]),
                                    initial_gap=float(DESIRED_GAP - x0[2 * k]))
                      for k in range(K)]

    def check_system(self, sys: MarkovJumpSystem) -> None:
        K = len(self._cars)
        if (sys.nmodes, sys.ninputs, sys.noutputs) != (self.factors.shape[0], K, 2 * K):
            raise ValueError(f"PlatoonIDM is for {K} followers on {self.factors.shape[0]} "
                             f"modes, got a system with {sys.nmodes} modes, {sys.ninputs} "
                             f"inputs and {sys.noutputs} outputs")

    def reset(self, n_paths: int, rng: np.random.Generator | None = None) -> None:
        for car in self._cars:
            car.reset(n_paths, rng)

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        flags = self.factors[mode]
        return np.hstack([car(t, y[:, 2 * k:2 * k + 2], flags[:, k])
                          for k, car in enumerate(self._cars)])
