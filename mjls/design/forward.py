r"""The forward and lifted formulations as formulations of the design pipeline.

:class:`ForwardFormulation` runs the builders of :mod:`mjls.design._forward` (cones of size
about 2n, whatever the number of loop states) through :func:`mjls.design.pipeline.design`,
on the loop states of a :class:`~mjls.design.problem.DesignProblem`:

* :class:`~mjls.design.criteria.Stabilising`: the forward (moment) form
  :math:`A_{cl,a} W_a + W_a A_{cl,a}^T + \sum_b q_{ba} W_b < 0` (discrete time its lifted
  counterpart), dilated with :math:`\epsilon` = ``dilation`` when asked;
* :class:`~mjls.design.criteria.Gramian` (H2): the forward form with the stationary
  inequality (Costa, do Val and Geromel 1997);
* :class:`~mjls.design.criteria.BoundedReal` (H-infinity): the congruence bounded real
  lemma with the coupling lifted onto one cone of size 2n per edge of the chain; as in the
  congruence form, the gains are those of the most strictly feasible point at the level
  ``(1 + backoff)`` times the optimum.

When loop states share a gain (a detector's joint chain), the structure of the stabilisation
and H2 forms is weighted by the stationary distribution (:func:`moment_weights`), and the
H-infinity form is that of :mod:`mjls.design._clustered` (continuous time: Lyapunov
variables shared like the gains).

The forward variables certify the *adjoint* of the coupled Lyapunov inequality.  The
certificate the Lyapunov criteria verify is therefore computed from the recovered loop: the
solution :math:`P` of :math:`\mathcal{L}^*(P) = -I` (continuous time;
:math:`\mathcal{T}^*(P) - P = -I` in discrete time), which is positive definite exactly when
the loop is mean-square stable (Costa, Fragoso and Marques 2005, ch. 3) and is then checked
as every certificate is (:meth:`mjls.design.domain.TimeDomain.check_certificate`).  The norm
designs report the same stack; their proof is the exact analysis of the loop.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from .._linalg import sym
from .._lyapunov import operator_matrix
from .._sdp import Checks, is_candidate, judge, solve_tight
from .._validation import check_option
from ..exceptions import InfeasibleError, SolverError
from ..model import MarkovJumpSystem
from . import _clustered, _forward
from .balance import BalancedNorm
from .criteria import BoundedReal, Gramian

#: The forms an entry point offers (``form=``); ``'auto'`` tries the forward form first.
FORMS = ("congruence", "forward", "auto")


class ForwardFormulation:
    """The pipeline's formulation protocol (:mod:`mjls.design`) over :mod:`._forward`."""

    name = "lmi-forward"

    def __init__(self, problem, dilation: float | None = None) -> None:
        if len(problem.sharing.generators) > 1:
            raise ValueError("generators: the forward form designs at one generator; use "
                             "form='congruence' for a robust design over several")
        if problem.feedback == "state" and problem.sharing.ngains != len(problem.sharing.modes):
            raise ValueError("state feedback is designed with one gain per mode")
        self.problem, self.dilation = problem, dilation
        self.weights = moment_weights(problem)
        self.hinf = isinstance(problem.criterion, BoundedReal)
        self.built = self.current = None
        self.gains = None

    def _common(self) -> dict:
        d = self.problem
        return {"A": d.A, "B": d.B, "Q": d.sharing.generator, "C": d.Cfb,
                "discrete": d.domain.discrete, "index": d.sharing.index}

    def _weights(self) -> dict:
        d = self.problem
        return {"Cz": d.Cz, "Du": d.Du}

    def build(self, cp) -> tuple[list, Any]:
        d, criterion = self.problem, self.problem.criterion
        if self.hinf:
            f = self._hinf_builder()(E=d.W, margin=criterion.margin, **self._common(),
                                     **self._weights())
        elif isinstance(criterion, Gramian):
            f = _forward.h2(G=d.W, margin=criterion.margin, dilation=self.dilation,
                            weights=self.weights, **self._common(), **self._weights())
        else:
            f = _forward.stabilisation(margin=criterion.margin, dilation=self.dilation,
                                       weights=self.weights, **self._common())
        self.built = self.current = f
        return f.constraints, f.objective

    def _hinf_builder(self):
        """Shared gains: the lifted form of :mod:`._clustered`, fewer cones than per edge.

        One Lyapunov variable per loop state needs a lifted cone per edge of the chain, and
        a detector's joint chain has nearly every edge.  Continuous time: the Lyapunov
        variables shared like the gains.  Discrete time: per state (the shared ones ended
        "optimal_inaccurate" on the test family, tests/test_detector_forms.py, where these
        end "optimal"), the lifting shared by states with equal transition rows.
        """
        if self.weights is None:
            return _forward.hinf
        return partial(_clustered.hinf, per_state=self.problem.domain.discrete)

    @property
    def unit(self) -> float:
        return self.built.unit

    def level(self, optimum: float) -> float | None:
        """The promised level: the optimum (H2), times ``1 + backoff`` (H-infinity)."""
        if self.hinf:
            return optimum * (1 + self.problem.criterion.backoff)
        return None if self.built.level() is None else optimum

    def refine(self, cp, solver, solver_options, what) -> float:
        """H-infinity: the most strictly feasible point at the promised level.

        As in the congruence form, the infimum over gains need not be attained; the
        centred point just above it has well-conditioned variables.
        """
        if not self.hinf:
            return 0.0
        d = self.problem
        level = self.level(self.built.level())
        centre = self._hinf_builder()(E=d.W, gamma=level, centred=True, **self._common(),
                                      **self._weights())
        compiled = centre.problem()
        status, elapsed = solve_tight(compiled, solver, solver_options, what, cp)
        # The centre point is only a candidate: the analysis of the loop is its proof.
        if not is_candidate(status, *compiled.variables()):
            judge(status, what, solver)
        self.current = centre
        return elapsed

    def check(self, checks: Checks) -> None:
        """The Lyapunov variables positive definite; the exact analysis follows."""
        for key in ("W", "S"):
            for a, X in enumerate(self.current.variables.get(key, ())):
                if X.value is None:
                    checks.require(f"{key}[{a}] has a value", -1.0)
                    continue
                checks.definite(f"{key}[{a}] > 0", np.asarray(X.value))

    def recover(self) -> np.ndarray:
        try:
            K = self.current.gains()
        except (TypeError, AttributeError, ValueError):
            raise np.linalg.LinAlgError("singular variables") from None
        # gains that act in no loop state are zero (the builders count up to the last used)
        full = np.zeros((self.problem.sharing.ngains, *K.shape[1:]))
        full[:len(K)] = K
        self.gains = full
        return full

    def certificate(self) -> np.ndarray:
        """:math:`P` with :math:`\\mathcal{L}^*(P) = -I` on the recovered loop (docstring)."""
        return adjoint_certificate(self.problem, self.gains)


#: The least weight of a loop state relative to the largest (a state the chain hardly visits
#: keeps a variable of its own scale).
MIN_WEIGHT = 1e-6


def moment_weights(problem) -> np.ndarray | None:
    r"""The weights :math:`w_a \propto \pi_a` of the forward form when a gain is shared.

    The second moment of loop state a is of the order of its stationary probability
    :math:`\pi_a`: a loop with the common Lyapunov function :math:`x^T X^{-1} x` has
    :math:`W_a = \pi_a X` in the forward form.  Structure imposed with equal weights,
    :math:`\hat C_a W_a = Y_g \hat C_a` (or one slack :math:`V_g`), asks the members of a
    gain to have second moments of one scale; with :math:`w_a = \pi_a` it holds at that
    point (:func:`mjls.design._forward.stabilisation`).  None when no gain is shared (the
    weights would only rescale the variables) or the stationary distribution is not
    unique.
    """
    sharing = problem.sharing
    if all(len(sharing.members(g)) <= 1 for g in range(sharing.ngains)):
        return None
    try:
        pi = problem.stationary()
    except ValueError:  # several closed classes: no one scale per state, equal weights
        return None
    return np.maximum(pi / pi.max(), MIN_WEIGHT)


def adjoint_certificate(problem, gains: np.ndarray) -> np.ndarray:
    r"""The coupled Lyapunov solution of :math:`\mathcal{L}^*(P) = -I` on the loop states.

    The adjoint of the second-moment operator is the transpose of its matrix
    (:func:`mjls._lyapunov.operator_matrix`, row-major vec).  A singular or indefinite
    answer is returned as it is: the certificate check rejects it.
    """
    d = problem
    K, n = d.A.shape[:2]
    loop = MarkovJumpSystem(d.loop_matrices(gains), np.zeros((n, 0)), np.eye(n),
                            d.sharing.generator, dt=d.sys.dt)
    M = operator_matrix(loop).T
    if d.domain.discrete:
        M = M - np.eye(M.shape[0])
    rhs = -np.broadcast_to(np.eye(n), (K, n, n)).reshape(-1)
    try:
        P = np.linalg.solve(M, rhs).reshape(K, n, n)
    except np.linalg.LinAlgError:
        return np.full((K, n, n), np.nan)
    return sym(P)


def formulation_for(problem, form: str, dilation: float | None = None):
    """The pipeline formulation of ``form`` (``'congruence'`` or ``'forward'``)."""
    from .congruence import CongruenceLMI, CongruenceNorm

    if form == "forward":
        return ForwardFormulation(problem, dilation)
    if isinstance(problem.criterion, (Gramian, BoundedReal)):
        balanced = BalancedNorm(problem, CongruenceNorm)
        return balanced if balanced.needed() else CongruenceNorm(problem)
    return CongruenceLMI(problem, dilation)


#: The slack parameter of the dilated forward form for gains indexed by a detector output
#: (the measured default, docs/user_guide/forms.md).
DETECTOR_DILATION = 3.0

#: The size ``n K`` (loop states times chain states) up to which the default form is the
#: congruence form; above it the default is ``'auto'``.  Measured by
#: ``benchmarks/bench_forms.py --only crossover`` (docs/user_guide/forms.md): up to this
#: size the congruence form certified at least as many output-feedback and detector
#: problems as the forward form (more for H-infinity) in about the same time; above it the
#: forward form certified more (stabilisation and H2), as fast or faster.
DEFAULT_CONGRUENCE_LIMIT = 24

FORM_DOC = """form : {None, 'congruence', 'forward', 'auto'}
        The LMI formulation.  ``'congruence'``: the congruence form in :math:`S = P^{-1}`,
        whose coupling needs a Schur block of size n (N - 1) per mode.  ``'forward'``: the
        linear-coupling forms, whose cones have size about 2n for any N: the forward
        (moment) form for stabilisation and H2, the congruence bounded real lemma with a
        lifted coupling (one 2n cone per chain edge) for H-infinity; for gains shared by
        several chain states (a detector), the structure weighted by the stationary
        distribution and, continuous-time H-infinity, Lyapunov variables shared like the
        gains (one cone per pair of gains).  ``'auto'``: the
        forward form, and the congruence form if that fails numerically or is infeasible
        (both are sufficient conditions).  ``None``: ``'congruence'`` while n K (loop
        states times chain states) is at most ``DEFAULT_CONGRUENCE_LIMIT`` = 24, which
        keeps every design at the source paper's sizes as the paper's, and ``'auto'``
        above it, where the forward form certified more stabilisation and H2 problems in
        the measurement of the user guide's page on forms.  Each is a sufficient
        condition for output feedback and returns gains verified the same way;
        ``.method`` says which one produced them (``'lmi-congruence'`` or
        ``'lmi-forward'``)."""


def resolve_form(form: Any, nstates: int, nchain: int) -> str:
    """``form`` checked, ``None`` resolved by the size rule (``FORM_DOC``).

    ``nstates`` is the number of loop states n, ``nchain`` the number K of states of the
    chain the design is made on (modes, or joint states of a detector).
    """
    if form is None:
        return "congruence" if nstates * nchain <= DEFAULT_CONGRUENCE_LIMIT else "auto"
    return check_option(form, "form", FORMS)


def run_form(form: Any, problem, attempt, dilation: float | None = None,
             forward_dilation: float | None = None):
    """``attempt(formulation)`` with the formulation(s) of ``form`` (``FORM_DOC``).

    ``dilation`` is the congruence form's, ``forward_dilation`` the forward form's (None:
    undilated).  ``None`` is the size rule of :func:`resolve_form`.  ``'auto'`` falls
    back to the congruence form when the forward one fails numerically or is infeasible
    (both forms are sufficient conditions for output feedback, so an infeasible forward
    LMI proves nothing about the other), and designs over several generators in the
    congruence form directly.
    """
    nchain, nstates = problem.A.shape[:2]
    form = resolve_form(form, nstates, nchain)
    if form == "congruence" or (form == "auto" and len(problem.sharing.generators) > 1):
        return attempt(formulation_for(problem, "congruence", dilation))
    if form == "forward":
        return attempt(formulation_for(problem, "forward", forward_dilation))
    try:
        return attempt(formulation_for(problem, "forward", forward_dilation))
    except (SolverError, InfeasibleError):
        return attempt(formulation_for(problem, "congruence", dilation))
