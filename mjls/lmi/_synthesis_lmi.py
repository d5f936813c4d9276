"""Propositions 2 and 3 with one gain per mode, as one compiled problem.

The formulation is the congruence form of :mod:`mjls.design.congruence` on the mode chain
(the perfect detector); this module holds it compiled, with the PGC design values as
``cvxpy.Parameter`` objects, so that :func:`mjls.pgc_sweep` re-solves one problem
(disciplined parametrised programming) and every entry point verifies it the same way.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..design.congruence import CongruenceLMI
from ..design.criteria import GuaranteedCost, Stabilising
from ..design.pipeline import compile_problem
from ..design.problem import DesignProblem, GainSharing
from ..model import MarkovJumpSystem


class SynthesisLMI:
    """The cvxpy problem of Proposition 2 (``Stabilising``) or 3 (``GuaranteedCost``), once.

    A :class:`~mjls.design.criteria.GuaranteedCost` criterion's design values are
    ``cvxpy.Parameter`` objects of the compiled problem, set (and reset) with
    :meth:`set_design`.
    """

    def __init__(self, cp, sys: MarkovJumpSystem, vertices: np.ndarray,
                 criterion: Stabilising | GuaranteedCost) -> None:
        self.sys, self.vertices, self.margin = sys, vertices, criterion.margin
        self.design_problem = DesignProblem.of(
            sys, criterion, GainSharing.mode_dependent(sys, vertices))
        self.formulation = CongruenceLMI(self.design_problem)
        self.problem = compile_problem(self.formulation, cp)

    def set_design(self, gamma1: float, gamma2: float, gamma3: float) -> None:
        self.design_problem = replace(self.design_problem, criterion=GuaranteedCost(
            gamma1, gamma2, gamma3, self.margin))
        self.formulation.problem = self.design_problem
        self.formulation.set_design(gamma1, gamma2, gamma3)
