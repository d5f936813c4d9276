r"""The design core: how mjls turns a design problem into a verified gain, written once.

Every synthesis function of mjls (:func:`mjls.ssc_synthesis`, :func:`mjls.pgc_synthesis`,
:func:`mjls.h2_synthesis`, :func:`mjls.hinf_synthesis` and their detector-based forms) is a
thin entry point over the same four pieces and one pipeline:

* :mod:`~mjls.design.problem` -- the **problem**: the plant's stacks on the loop states, the
  criterion, and the information structure (:class:`~mjls.design.problem.GainSharing`:
  which gain acts in which loop state; mode-dependent gains are the perfect detector).
* :mod:`~mjls.design.domain` -- the **time domain**: the coupling term
  :math:`\mathcal{E}_i(P)`, the coupled Lyapunov map, the stability region (in place of a
  ``discrete`` flag).
* :mod:`~mjls.design.criteria` -- the **criterion**: stabilising (SSC), guaranteed cost
  (PGC), H2 (Gramian), H-infinity (bounded real lemma); each builds the loop it judges and
  verifies it by exact analysis.
* :mod:`~mjls.design.congruence` -- the **formulations** in congruence form, and
  :mod:`~mjls.design.forward` those with a linear (forward, moment) or lifted coupling,
  whose cones do not grow with the number of loop states.
* :mod:`~mjls.design.pipeline` -- the **pipeline**: build -> solve (status policy of
  :mod:`mjls._sdp`) -> refine -> re-check -> recover -> close the loop -> verify.
* :mod:`~mjls.design.result` -- the one result type, :class:`DesignResult`, with its
  :class:`SolverFacts`.

**The formulation protocol.**  A formulation is an object built from a
:class:`~mjls.design.problem.DesignProblem` with

``name``
    The :attr:`DesignResult.method` it produces (``'lmi-congruence'``, ``'lmi-forward'``).
``unit``
    The user's unit of the objective: the level at the optimum is ``unit`` times the
    square root of the objective's value (1 when the formulation works in the user's
    data; the forward forms and the congruence norm forms, :mod:`mjls.design.balance`,
    solve balanced data).
``build(cp) -> (constraints, objective)``
    Create the cvxpy variables, keep them, and return the constraint list and the
    expression to *minimise* (a norm design minimises the squared norm).
``refine(cp, solver, solver_options, what) -> float``
    An optional second solve after the optimum (the H-infinity designs move to the most
    strictly feasible point above it); returns its solve time, 0 when there is none.
``check(checks)``
    Re-check the variables' values in floating point, recording every condition the gains'
    proof rests on in :class:`mjls._sdp.Checks` (a failure is a
    :class:`mjls.SolverError`); the exact analysis of the loop follows in any case.
``recover() -> ndarray``
    The gain stack (G, m, p) from the variables' values (``numpy.linalg.LinAlgError`` if
    they are singular).
``certificate()``
    The certificate the criterion verifies (the Lyapunov stack :math:`P = S^{-1}` of the
    Lyapunov criteria) or reports.
``level(optimum) -> float or None``
    The promised value of the criterion from the level at the optimum (None for criteria
    without a level).

Modules of this package have public names so that the analysis and entry-point modules may
import them; the package's public API is :class:`DesignResult` and :class:`SolverFacts`,
exported from :mod:`mjls`.
"""

from .result import DesignResult, SolverFacts

__all__ = ["DesignResult", "SolverFacts"]
