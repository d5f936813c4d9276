"""The loops a tuning problem optimises: weights, noise, the detector's joint chain, sampling.

One :class:`TuneProblem` holds, for each generator of the design (the system's own, or the
vertices of a box), the open loop in the form the cost needs (``LoopCost``): on the
detector's joint chain when gains are indexed by a detector output (each joint state
``(i, l)`` has the matrices of mode ``i``), and sampled with a zero-order hold
(:func:`mjls.discretize`) when a sample period is given, so that the loop tuned and verified
is the sampled-data loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import (
    as_mode_stack,
    check_generator,
    check_positive,
    input_stack,
    output_stack,
)
from ..detector import Detector
from ..estimation import discretize
from ..model import MarkovJumpSystem
from .cost import LoopCost
from .structure import GainStructure


def joint_loop(plant: MarkovJumpSystem, detector: Detector):
    """The open loop on the joint chain of (mode, detector output), and its index maps."""
    if detector.nmodes != plant.nmodes or detector.isctime() != plant.isctime():
        raise ValueError(f"detector must have {plant.nmodes} modes and the time domain of sys")
    chain = detector.joint(plant.generator)
    i, s = chain.modes, plant.stacked
    joint = MarkovJumpSystem(s.A[i], s.B[i], s.C[i], chain.generator, noise=s.noise[i],
                             process_noise=s.process_noise[i], dt=plant.dt)
    return joint, np.asarray(chain.modes), np.asarray(chain.outputs)


class TuneProblem:
    """Validated data of one call of :func:`mjls.tune` (module docstring)."""

    def __init__(self, sys: MarkovJumpSystem, feedback: str, detector: Any, output: Any,
                 control_weight: Any, input: Any, sample_period: Any, measurement: str,
                 generators: Any) -> None:
        self.sys, self.feedback = sys, feedback
        N, n, m = sys.nmodes, sys.nstates, sys.ninputs
        if m == 0:
            raise ValueError("sys must have at least one control input (B has no columns)")
        if detector is not None and not isinstance(detector, Detector):
            raise ValueError(f"detector must be a Detector or None, got {type(detector).__name__}")
        self.detector = detector
        self.sample_period = (None if sample_period is None
                              else check_positive(sample_period, "sample_period"))
        if self.sample_period is not None and not sys.isctime():
            raise ValueError("sample_period needs a continuous-time sys (it is sampled here)")
        self.measurement = measurement
        self.Cz = output_stack(sys, "state" if output is None else output)
        self.Du = (np.repeat(np.eye(m)[None], N, axis=0) if control_weight is None
                   else np.asarray(as_mode_stack(control_weight, "control_weight", N,
                                                 (None, m)), dtype=float))
        W = (np.asarray(sys.stacked.process_noise, dtype=float) if input is None
             else input_stack(sys, input, "process_noise"))
        state = feedback == "state"
        C = np.repeat(np.eye(n)[None], N, axis=0) if state else sys.stacked.C
        D = np.zeros((N, C.shape[1], 0)) if state else sys.stacked.noise
        if W.shape[2] == 0 and not np.any(D):
            raise ValueError("no noise drives the loop: sys has no process noise and no "
                             "measurement noise reaches the state; pass input= (e.g. "
                             "'disturbance')")
        self.base = MarkovJumpSystem(sys.stacked.A, sys.stacked.B, C, sys.generator, noise=D,
                                     process_noise=W, dt=sys.dt)
        self.generators = self._generators(generators)
        self.mode_plants, self.costs = [], []
        for Q in self.generators:
            plant = self.base.with_generator(Q)
            mode_plant = self._sampled(plant)
            if detector is None:
                self.modes, self.outputs, loop_plant = np.arange(N), None, mode_plant
            else:
                joint, modes, outputs = joint_loop(plant, detector)
                self._check_chain(modes, outputs)
                loop_plant = self._sampled(joint)
            self.mode_plants.append(mode_plant)
            self.costs.append(self._cost(loop_plant))

    def _generators(self, generators: Any) -> list[np.ndarray]:
        if generators is None:
            return [self.sys.generator]
        if isinstance(generators, np.ndarray) and generators.ndim == 2:
            generators = [generators]
        Qs = [check_generator(Q, f"generators[{k}]", self.sys.isdtime())
              for k, Q in enumerate(generators)]
        if not Qs:
            raise ValueError("generators must hold at least one generator")
        for k, Q in enumerate(Qs):
            if Q.shape != (self.sys.nmodes,) * 2:
                raise ValueError(f"generators[{k}] must have shape {(self.sys.nmodes,) * 2}, "
                                 f"got {Q.shape}")
        return Qs

    def _check_chain(self, modes: np.ndarray, outputs: np.ndarray) -> None:
        if hasattr(self, "modes") and not (np.array_equal(self.modes, modes)
                                           and np.array_equal(self.outputs, outputs)):
            raise ValueError("the detector's joint chain has different states at different "
                             "generators; give generators with the same zero pattern")
        self.modes, self.outputs = modes, outputs

    def _sampled(self, plant: MarkovJumpSystem) -> MarkovJumpSystem:
        if self.sample_period is None:
            return plant
        return discretize(plant, self.sample_period, measurement=self.measurement)

    def _cost(self, plant: MarkovJumpSystem) -> LoopCost:
        s, i = plant.stacked, self.modes
        return LoopCost(np.asarray(s.A), np.asarray(s.B), np.asarray(s.C),
                        np.asarray(s.noise), np.asarray(s.process_noise), self.Cz[i],
                        self.Du[i], plant.generator, plant.dt)

    @property
    def gain_shape(self) -> tuple[int, int]:
        return self.sys.ninputs, self.base.noutputs

    def structure(self, structure: Any) -> GainStructure:
        """The given structure, checked, or the default: one gain per mode (detector output)."""
        m, p = self.gain_shape
        if structure is None:
            if self.detector is None:
                return GainStructure.mode_dependent(self.sys.nmodes, m, p)
            return GainStructure.indexed(self.outputs, m, p)
        if not isinstance(structure, GainStructure):
            raise ValueError(f"structure must be a GainStructure or None, got "
                             f"{type(structure).__name__}")
        count = self.modes.size
        if structure.shape != (m, p) or structure.nmodes != count:
            raise ValueError(f"structure must give ({m}, {p}) gains for {count} modes of the "
                             f"loop's chain, got {structure!r}")
        return structure

    def expand(self, K: np.ndarray) -> np.ndarray:
        """Per-mode gains (N, m, p) of sys onto the modes of the loop's chain."""
        return K[self.modes]
