r"""Control when the mode is seen through a detector: the joint chain, its loop, its synthesis.

Every mode-dependent design assumes the controller knows the mode :math:`r(t)`.  Here it
sees instead a *detector output* :math:`\ell(t) \in \{0, \dots, M-1\}` (a perception
flag that may be wrong or late) and applies the gain :math:`K_\ell`.  Following Costa,
Fragoso and Todorov (2015) in discrete time and Stadtmann and Costa (2017) in continuous
time, the pair :math:`(r, \ell)` is one Markov chain, and the loop is an ordinary
:class:`~mjls.MarkovJumpSystem` on it: every exact tool of mjls (:func:`~mjls.ms_stability`,
:func:`~mjls.steady_state_moment`, :func:`~mjls.h2_norm`, :func:`~mjls.simulate`) applies
unchanged.

The detector model
------------------
A :class:`Detector` with N modes and M outputs is given by

* ``jump[i, j, l, k]``: the probability that the output moves from ``l`` to ``k`` when the
  mode moves from ``i`` to ``j``.  In continuous time only ``j != i`` is used (and
  ``jump[i, i]`` must be the identity); in discrete time it applies at every step,
  ``j == i`` included.
* ``rates[i]`` (continuous time only): the M x M generator of the output's own jumps while
  the mode stays at ``i`` (a late detector catching up, a flag flickering).
* ``initial[i, l]``: the probability of output ``l`` at the start, given mode ``i``.

The joint chain then has, for ``(i, l) != (j, k)``,

.. math::

    G_{(i,l),(j,k)} = q_{ij}\,\mathrm{jump}[i,j,l,k]\;(j \ne i), \qquad
    G_{(i,l),(i,k)} = \mathrm{rates}[i, l, k]

in continuous time and :math:`P_{(i,l),(j,k)} = p_{ij}\,\mathrm{jump}[i,j,l,k]` in discrete
time.  Summed over ``k`` these are the mode chain's own rates (or probabilities): the
detector never changes how the mode moves.  A discrete-time detector matrix
:math:`\Psi_{il} = P(\ell_k = l \mid r_k = i)` (the output drawn afresh at every step,
Costa, Fragoso and Todorov 2015) is ``jump[i, j, l, :] = Psi[j, :]``
(:meth:`Detector.confusion`).

**Joint states and their order.**  The joint chain keeps only the pairs ``(i, l)`` that
can occur: those reachable from a start ``(i, l)`` with ``initial[i, l] > 0`` (a perfect
detector has the N pairs ``(i, i)``, not N^2).  They are ordered lexicographically, mode
first: with all N M pairs present, pair ``(i, l)`` is joint state ``i * M + l``.
:attr:`JointChain.modes` and :attr:`JointChain.outputs` give the pair of each joint state,
and the loop's mode names read ``"<mode name>|<output name>"``, for example
``"misdetected|flag=1"``.

Synthesis
---------
:func:`detector_ssc_synthesis` and :func:`detector_pgc_synthesis` are Propositions 2 and 3
of the source paper (eqs. 23-24 and problem 39) written on the joint chain, with Lyapunov
variables :math:`S_{(i,l)}` per joint state and gain variables :math:`F_\ell, Y_\ell`
*shared by every joint state with the same output* :math:`\ell`, under the structural
constraint :math:`C_i S_{(i,\ell)} = Y_\ell C_i`.  Then
:math:`B_i K_\ell C_i S_{(i,\ell)} = B_i F_\ell C_i` with :math:`K_\ell = F_\ell Y_\ell^{-1}`,
so the LMI is linear and yields one gain per output (the cluster idea of do Val, Geromel
and Goncalves 2002; the detector-based approach of Costa, Fragoso and Todorov 2015).  The
sharing makes the condition **sufficient, not necessary**: an infeasible LMI does not
prove that no gains exist.  With a perfect detector the problem is exactly the mode-
dependent one of :func:`mjls.ssc_synthesis` / :func:`mjls.pgc_synthesis`; with one output
(:meth:`Detector.mode_independent`) it designs a single gain for every mode.  Every
returned design is verified afterwards in floating point (the LMI blocks, the coupled
Lyapunov inequalities of the recovered gains on the joint chain) and by the exact mean-
square test of the joint loop; failures raise :class:`mjls.InfeasibleError`.  Only
continuous time is covered, as in the paper.  H2 and H-infinity detector designs,
continuous and discrete time, are :func:`detector_h2_synthesis` and
:func:`detector_hinf_synthesis` (:mod:`mjls.detector.norms`).

**When the sharing binds.**  The structural constraint acts on every mode of an output's
cluster at once.  In the ACC model :math:`C_1 = I` forces :math:`S_{(1,\ell)} = Y_\ell` and
:math:`C_0 = \operatorname{diag}(0, 1)` forces :math:`Y_\ell` diagonal; a diagonal
Lyapunov matrix cannot certify the double integrator, so every imperfect flag (and the
mode-independent gain) is infeasible there although stabilising gains exist.

**The dilated form** (``dilation=eps``) is a second sufficient condition that moves the
structural constraint from :math:`S_a` to a slack :math:`V_\ell` shared by the output
(:math:`C_i V_\ell = Y_\ell C_i`, :math:`F_\ell = K_\ell Y_\ell`).  With
:math:`H_a = A_i V_\ell + B_i F_\ell C_i = A_{cl,a} V_\ell` and the coupling term
:math:`\Pi_a` of eq. 24 (Schur complement as there),

.. math::

    \begin{bmatrix} H_a + H_a^T + \Pi_a & S_a - V_\ell^T + \epsilon H_a \\
    (\cdot)^T & -\epsilon (V_\ell + V_\ell^T) \end{bmatrix} < 0
    \;\Longrightarrow\;
    A_{cl,a} S_a + S_a A_{cl,a}^T + \Pi_a < 0,

since multiplying by :math:`[I\;\; A_{cl,a}]` and its transpose gives exactly the right
side; with :math:`V_\ell = S_a` it is the original inequality plus
:math:`\tfrac{\epsilon}{2} A_{cl} S A_{cl}^T`.

The package is split by role: the detector model and its joint chain (``detectors``),
the loop and the simulated controller (``loop``), the joint-chain syntheses
(``synthesis``) and the norm designs (``norms``).
"""

from __future__ import annotations

# the margins and verification tolerances are those of mjls.lmi
from ..lmi import FEAS_RTOL as FEAS_RTOL
from ..lmi import PGC_MARGIN as PGC_MARGIN
from ..lmi import SSC_MARGIN as SSC_MARGIN
from ..lmi import STRUCT_RTOL as STRUCT_RTOL
from .detectors import PROBABILITY_ATOL as PROBABILITY_ATOL
from .detectors import Detector, JointChain
from .loop import DetectorGain, detector_feedback
from .norms import detector_h2_synthesis, detector_hinf_synthesis
from .synthesis import (
    DetectorSynthesisResult,
    detector_pgc_synthesis,
    detector_ssc_synthesis,
)

__all__ = [
    "Detector",
    "DetectorGain",
    "DetectorSynthesisResult",
    "JointChain",
    "detector_feedback",
    "detector_h2_synthesis",
    "detector_hinf_synthesis",
    "detector_pgc_synthesis",
    "detector_ssc_synthesis",
]
