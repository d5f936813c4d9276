"""A design problem: the plant's stacks, the criterion, and who sees what.

The *information structure* (:class:`GainSharing`) says which gain acts in which loop
state.  The loop of a design lives on a chain of loop states :math:`a`, each with a plant
mode :math:`i(a)` and a gain index :math:`g(a)`: with mode-dependent gains the chain is the
mode chain itself and :math:`g(a) = i(a) = a` (the perfect detector); with gains indexed by
a detector output it is the joint chain of (mode, output) (:meth:`mjls.Detector.joint`)
and :math:`g(a)` the output.  The LMIs of every formulation are written once, on the loop
states, with the gain variables of index :math:`g` shared by the states that carry it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._markov import stationary_distribution
from .._validation import as_mode_stack, check_option, input_stack, output_stack
from ..model import MarkovJumpSystem
from .domain import TimeDomain, domain_of

FEEDBACK = ("state", "output")


@dataclass(frozen=True, eq=False)
class GainSharing:
    """Which gain acts in which loop state, and how the real loop is closed.

    Attributes
    ----------
    modes : ndarray of int, shape (K,)
        The plant mode of each loop state.
    index : ndarray of int, shape (K,)
        The gain index of each loop state.
    ngains : int
        Number of gains (some may act in no loop state: their gain is zero).
    generators : ndarray, shape (V, K, K)
        The generators (transition matrices) of the loop-state chain at which the design
        holds, the nominal one first (several only for robust mode-dependent designs).
    kind : str
        What a loop state is called in messages: ``'mode'`` or ``'joint state'``.
    outputs : tuple of str or None
        The names of the gain indices when they are detector outputs.
    close : callable
        ``close(gains) -> MarkovJumpSystem``: the loop of the real plant under the gains.
    mode_names : tuple of str or None
        Names of the loop states for the loops a criterion builds (None: the defaults).
    """

    modes: np.ndarray
    index: np.ndarray
    ngains: int
    generators: np.ndarray
    kind: str
    outputs: tuple | None
    close: Callable[[np.ndarray], MarkovJumpSystem]
    mode_names: tuple | None = None

    @classmethod
    def mode_dependent(cls, sys: MarkovJumpSystem,
                       vertices: np.ndarray | None = None) -> GainSharing:
        """One gain per mode: the perfect detector, whose output is the mode."""
        N = sys.nmodes
        generators = np.stack([sys.generator]) if vertices is None else vertices
        return cls(modes=np.arange(N), index=np.arange(N), ngains=N, generators=generators,
                   kind="mode", outputs=None, close=sys.feedback)

    @classmethod
    def by_output(cls, sys: MarkovJumpSystem, detector: Any,
                  close: Callable[[np.ndarray], MarkovJumpSystem]) -> GainSharing:
        """One gain per detector output, on the joint chain of (mode, output)."""
        chain = detector.joint(sys.generator)
        names = tuple(f"{sys.mode_names[i]}|{detector.output_names[k]}"
                      for i, k in zip(chain.modes, chain.outputs, strict=True))
        return cls(modes=np.asarray(chain.modes), index=np.asarray(chain.outputs),
                   ngains=detector.noutputs, generators=chain.generator[None],
                   kind="joint state", outputs=tuple(detector.output_names), close=close,
                   mode_names=names)

    @property
    def generator(self) -> np.ndarray:
        return self.generators[0]

    def members(self, g: int) -> np.ndarray:
        """The loop states that carry gain g."""
        return np.flatnonzero(self.index == g)

    def label(self, a: int) -> str:
        return f"{self.kind} {a}"


@dataclass(frozen=True, eq=False)
class DesignProblem:
    """The plant's stacks on the loop states, the criterion and the information structure.

    ``A, B, C, noise`` are the plant's matrices at each loop state; ``Cfb`` what the gain
    sees (the identity for state feedback, ``C`` for output feedback); ``W, Cz, Du`` the
    criterion's input, state output and control weight (empty for the Lyapunov criteria).
    """

    sys: MarkovJumpSystem
    domain: TimeDomain
    criterion: Any
    sharing: GainSharing
    feedback: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Cfb: np.ndarray
    noise: np.ndarray
    W: np.ndarray
    Cz: np.ndarray
    Du: np.ndarray

    @classmethod
    def of(cls, sys: MarkovJumpSystem, criterion: Any, sharing: GainSharing,
           feedback: str = "output", input: Any = None, output: Any = None,
           control_weight: Any = None, default_input: str | None = None) -> DesignProblem:
        """Validate the stacks and take them at every loop state.

        ``default_input`` names the criterion's default input stack (None: the criterion
        has no input, as the Lyapunov criteria).
        """
        feedback = check_option(feedback, "feedback", FEEDBACK)
        if sys.ninputs == 0:
            raise ValueError("sys must have at least one control input (B has no columns)")
        a, arrays = sharing.modes, sys.stacked
        N, n, m = sys.nmodes, sys.nstates, sys.ninputs
        K = len(a)
        C = np.asarray(arrays.C, dtype=float)[a]
        Cfb = np.repeat(np.eye(n)[None], K, axis=0) if feedback == "state" else C
        if default_input is None:
            W, Cz, Du = np.zeros((K, n, 0)), np.zeros((K, 0, n)), np.zeros((K, 0, m))
        else:
            W = input_stack(sys, input, default_input)[a]
            Cz = output_stack(sys, output)[a]
            Du = (np.repeat(np.eye(m)[None], K, axis=0) if control_weight is None
                  else np.asarray(as_mode_stack(control_weight, "control_weight", N,
                                                (None, m)), dtype=float)[a])
        return cls(sys=sys, domain=domain_of(sys), criterion=criterion, sharing=sharing,
                   feedback=feedback, A=np.asarray(arrays.A, dtype=float)[a],
                   B=np.asarray(arrays.B, dtype=float)[a], C=C, Cfb=Cfb,
                   noise=np.asarray(arrays.noise, dtype=float)[a], W=W, Cz=Cz, Du=Du)

    @property
    def nstates(self) -> int:
        return self.A.shape[1]

    def loop_matrices(self, gains: np.ndarray) -> np.ndarray:
        """:math:`A_a + B_a K_{g(a)} C^\\text{fb}_a` at every loop state."""
        return self.A + self.B @ gains[self.sharing.index] @ self.Cfb

    def stationary(self) -> np.ndarray:
        """The stationary distribution of the nominal loop-state chain."""
        return stationary_distribution(self.sharing.generator)
