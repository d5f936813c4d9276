r"""H2 and H-infinity synthesis of mode-dependent feedback for Markov jump linear systems.

The open loop :math:`\dot x = A_i x + B_i u + E_i w` (or
:math:`x_{k+1} = A_i x_k + B_i u_k + E_i w_k`), mode :math:`i = r(t)` observed, is closed by

* state feedback (``feedback="state"``): :math:`u = K_i x`, or
* static output feedback (``feedback="output"``): :math:`u = K_i y = K_i C_i x`,

and judged on the performance output :math:`z = [C_{z,i} x;\ D_{u,i} u]` (``output`` and
``control_weight``), so :math:`|z|^2 = x^T C_z^T C_z x + u^T D_u^T D_u u`, the LQ weights
:math:`Q_i = C_{z,i}^T C_{z,i}`, :math:`R_i = D_{u,i}^T D_{u,i}`.  With :math:`K_i C^\text{fb}_i`
(:math:`C^\text{fb}_i = I` or :math:`C_i`) the closed loop is
:math:`A_{cl,i} = A_i + B_i K_i C^\text{fb}_i`, :math:`C_{cl,i} = [C_{z,i};\ D_{u,i} K_i
C^\text{fb}_i]`.

**Change of variables.**  With :math:`Y_i = P_i^{-1}` the bounded real lemma and the H2
Gramian inequality of ``mjls.hinf`` become LMIs in :math:`Y_i` and
:math:`U_i = K_i C^\text{fb}_i Y_i`:

* state feedback: :math:`U_i = W_i` is free, :math:`K_i = W_i Y_i^{-1}`; the change of
  variables loses nothing, so the synthesis is *exact* (the optimum over mode-dependent
  state feedback);
* output feedback: the structural constraint :math:`C_i Y_i = \hat Y_i C_i` of the
  paper's Proposition 2 gives :math:`K_i C_i Y_i = F_i C_i` with :math:`F_i = K_i \hat Y_i`; the
  gains are the minimum-norm solution of :math:`K_i C_i Y_i = F_i C_i` (no gain on an output
  that :math:`C_i` blinds).  It is a *sufficient* condition only: the level found is
  achieved, but a better static output feedback may exist.

Continuous time, with :math:`G_i = A_i Y_i + B_i U_i`,
:math:`\Lambda_i = [\sqrt{q_{ij}}\,Y_i]_{j \ne i}` and :math:`\Xi_i = \operatorname{diag}
(Y_j)_{j \ne i}` (modes with :math:`q_{ij} = 0` left out), the H-infinity LMI
(de Souza and Fragoso 1993; Costa, Fragoso and Todorov 2013, ch. 7) is

.. math::

    \begin{bmatrix}
    G_i + G_i^T + q_{ii} Y_i & E_i & Y_i C_{z,i}^T & U_i^T D_{u,i}^T & \Lambda_i \\
    E_i^T & -\gamma^2 I & 0 & 0 & 0 \\
    C_{z,i} Y_i & 0 & -I & 0 & 0 \\
    D_{u,i} U_i & 0 & 0 & -I & 0 \\
    \Lambda_i^T & 0 & 0 & 0 & -\Xi_i
    \end{bmatrix} < 0 ,

and the H2 LMI drops the :math:`E_i` row and column and adds
:math:`\begin{bmatrix} Z_i & W_i^T \\ W_i & Y_i \end{bmatrix} \ge 0`, minimising
:math:`\sum_i \pi_i \operatorname{tr} Z_i` (:math:`W_i` the noise input,
:math:`\pi` the stationary distribution; Costa, do Val and Geromel 1997).  Discrete time
(Seiler and Sengupta 2003; Costa, Fragoso and Marques 2005, ch. 4 and 8) replaces the
Lyapunov part by the Schur complement of
:math:`\mathcal{E}_i(P) = \sum_j p_{ij} P_j`: the block row
:math:`[\sqrt{p_{ij}}\,(G_i,\ E_i)]_j` against :math:`-\operatorname{diag}(Y_j)`, with
:math:`-Y_i` in the corner, and the H2 objective
:math:`\sum_i \pi_i \sum_j p_{ij} \operatorname{tr} Z_{ij}`,
:math:`Z_{ij} \ge W_i^T Y_j^{-1} W_i`.

For state feedback the H2 optimum is the coupled Riccati solution, so
:func:`h2_synthesis` solves it with :func:`mjls.lqr` by default (``method="riccati"``,
with ``Q = C_z^T C_z``, ``R = D_u^T D_u`` and no cross weight, since the two parts of
:math:`z` are separate rows): the exact optimum at the cost of a few coupled Lyapunov
solves, where the LMI's cones grow with :math:`nN`; ``method="lmi"`` keeps the SDP.

In output feedback the criterion's noise input is a fixed matrix
(``input``); the measurement noise that reaches the state through :math:`B_i K_i D_i`
depends on the gain and is not part of it.

**Solver.**  The SDPs are solved under the named retry of :func:`mjls._sdp.solve_tight`
(Clarabel with tolerances 1e-10 first, then its defaults).

**Verification.**  Every strict inequality is imposed with ``margin``.  After the solve
the gains are recovered, the loop is closed and analysed *independently of the solver's
numbers*: the exact mean-square test (:func:`mjls.ms_stability`), then
:func:`mjls.hinf_norm` (its certified upper value, by the coupled Riccati level tests
whichever solver found the gains, so that the verdict does not depend on the data's units)
or the exact :func:`mjls.h2_norm`.  The gains are returned only if the achieved norm is at
most the promised level (the square root of the SDP optimum) to ``rtol``; otherwise
:class:`mjls.SolverError` is raised (a solver's optimum whose gains do not keep its
promise is a numerical failure).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._sdp import require_cvxpy, resolve_solver
from ._validation import check_option, check_positive
from .design.criteria import BoundedReal, Gramian
from .design.forward import FORM_DOC, run_form
from .design.pipeline import SAMPLE_PERIOD_DOC, Design, check_period, design, verify_sampled
from .design.problem import DesignProblem, GainSharing
from .design.result import DesignResult, frozen_gains
from .exceptions import SolverError
from .h2 import h2_norm
from .hinf import HinfCertificate
from .model import MarkovJumpSystem, check_system
from .moments import ms_stability
from .riccati import lqr

__all__ = ["NormSynthesis", "h2_synthesis", "hinf_synthesis"]

#: Default ``margin`` of :func:`h2_synthesis`: every strict LMI is imposed as
#: ``<= -margin * I`` (small: it biases the H2 optimum).
NORM_MARGIN = 1e-10

#: Default ``margin`` of :func:`hinf_synthesis` (the gains come from the most strictly
#: feasible point above the optimum, so this only keeps the first solve well posed).
HINF_SYNTH_MARGIN = 1e-8

#: Default ``rtol``: the achieved norm (by analysis) may exceed the promised level by
#: this fraction (solver tolerance and the analysis' own backoff).
NORM_RTOL = 1e-5

#: Default ``backoff`` of :func:`hinf_synthesis`: gains are computed at the level
#: ``(1 + backoff)`` times the optimum, where the LMI has a well-conditioned interior.
HINF_SYNTH_BACKOFF = 1e-3

#: State-feedback H-infinity synthesis with ``method='auto'``: the SDP is tried first while
#: n N (states times modes) is at most this, the game Riccati equations directly above it.
#: At the ACC's sizes the SDP takes well under a second and proves its level optimal; at
#: n = 10, N = 4 it took 8-17 s against about 1.4 s for the game equations, and at n = 16,
#: N = 4 it failed after minutes (``benchmarks/bench_design.py``).
HINF_SDP_LIMIT = 24


@dataclass(frozen=True, kw_only=True, repr=False, eq=False)
class NormSynthesis(DesignResult):
    r"""Verified gains from :func:`hinf_synthesis`, :func:`h2_synthesis` or their detector forms.

    A :class:`mjls.DesignResult` (``criterion`` ``'H2'`` or ``'Hinf'``, ``method``
    ``'lmi-congruence'``, ``'lmi-forward'`` or, for H2 state feedback, ``'riccati'``;
    ``certificate`` the
    Lyapunov stack ``P``) with the design's numbers.

    Attributes
    ----------
    criterion : str
        ``'H2'`` or ``'Hinf'``.
    feedback : str
        ``'state'`` (gains for :math:`u = K_i x`) or ``'output'`` (:math:`u = K_i y`,
        so ``sys.feedback(result.gains)`` closes the loop).
    gains : tuple of ndarray
        :math:`K_i`, (m, n) for state and (m, p) for output feedback.
    level : float
        The promised norm: the square root of the SDP optimum (H2), or the optimum times
        ``1 + backoff`` (H-infinity).  With ``method='riccati'`` the Riccati solution is
        the exact optimum and promises exactly what the loop achieves: the level is the
        achieved exact H2 norm.
    optimum : float
        The square root of the SDP optimum (the best level of the LMI); with
        ``method='riccati'`` the optimal H2 norm.
    norm : float
        The achieved norm of :attr:`closed_loop`, computed by analysis (the certified
        upper value of :func:`mjls.hinf_norm`, or the exact :func:`mjls.h2_norm`).
    analysis : HinfCertificate or None
        The H-infinity certificate of the achieved loop (None for H2).
    P : tuple of ndarray
        :math:`P_i = Y_i^{-1}` from the synthesis (the coupled Riccati solution with
        ``method='riccati'``; with ``form='forward'`` the coupled Lyapunov solution of
        the recovered loop, :mod:`mjls.design.forward`).
    abscissa : float
        Exact mean-square abscissa of the loop (< 0).
    closed_loop : MarkovJumpSystem
        The performance loop: state matrices :math:`A_{cl,i}`, inputs the disturbance
        :math:`E_i` (H-infinity) or none (H2), process noise the H2 noise input, outputs
        :math:`C_{cl,i}`.
    optimal : bool
        True for state feedback by the SDP or (H2) the Riccati equations: the synthesis is
        the optimum over the gains; False for output feedback (sufficient condition) and
        for H-infinity state feedback by the game Riccati equations (the level is achieved,
        not proven optimal).  (``exact`` is a deprecated alias.)
    margin, rtol : float
        Strictness margin and verification tolerance used.
    solver : SolverFacts or None
        Solver name, status (``'optimal'``), time and problem size; None with
        ``method='riccati'`` (no SDP).
    verified : bool
        Always True: unverified gains are never returned.
    outputs : tuple of str or None
        Detector-based designs (:func:`mjls.detector_hinf_synthesis`,
        :func:`mjls.detector_h2_synthesis`): the names of the detector outputs that index
        the gains; None for mode-dependent gains.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], disturbance=1.0)
    >>> res = mjls.hinf_synthesis(sys)
    >>> res.abscissa < 0, res.norm <= res.level * (1 + res.rtol)
    (True, True)
    """

    optimum: float
    analysis: HinfCertificate | None
    P: tuple
    optimal: bool
    margin: float
    rtol: float

    @property
    def exact(self) -> bool:
        """Deprecated alias of :attr:`optimal` (``exact`` is an exact value elsewhere)."""
        warnings.warn("NormSynthesis.exact is deprecated; use NormSynthesis.optimal",
                      DeprecationWarning, stacklevel=2)
        return self.optimal

    def _title(self) -> str:
        kind = "state" if self.feedback == "state" else "static output"
        if self.outputs is not None:
            kind = "detector-based static output"
        how = "coupled Riccati" if self.solver is None else self.solver.describe()
        return f"{self.criterion} {kind}-feedback synthesis: verified; {how}"

    def _rows(self):
        sign = "u = K_i x" if self.feedback == "state" else "u = K_i y"
        if self.outputs is not None:
            sign = "u = K_l y, l the detector output"
        rows = [(name, value, sign if g == 0 else "")
                for g, (name, value, _) in enumerate(self._gain_rows())]
        condition = ("optimal (state feedback)" if self.optimal
                     else "level achieved, not proven optimal (game Riccati)"
                     if self.method == "riccati"
                     else "sufficient (structural constraint C Y = Yhat C)")
        return [*rows,
                ("level", f"{self.level:.6g}", "promised level"),
                ("norm", f"{self.norm:.6g}", "achieved norm, by analysis"),
                ("abscissa", f"{self.abscissa:.4g}", "exact mean-square test"),
                ("optimal", str(self.optimal), condition)]


def norm_result(problem: DesignProblem, formulation, done: Design,
                outputs: tuple | None = None) -> NormSynthesis:
    """The :class:`NormSynthesis` of a norm design that passed the pipeline."""
    criterion = problem.criterion
    P = frozen_gains(formulation.certificate())
    return NormSynthesis(
        gains=frozen_gains(done.gains), closed_loop=done.closed_loop,
        criterion=criterion.name, feedback=problem.feedback, method=formulation.name,
        norm=done.check.norm, level=done.level, abscissa=done.check.abscissa,
        certificate=P, solver=done.solver, outputs=outputs, optimum=done.optimum,
        analysis=done.check.analysis, P=P, optimal=problem.feedback == "state",
        margin=criterion.margin, rtol=criterion.rtol)


def norm_design(problem: DesignProblem, solver: str | None, solver_options: dict | None,
                caller: str, outputs: tuple | None = None, form: Any = None,
                dilation: float | None = None) -> NormSynthesis:
    """Run the pipeline on a norm problem (solved under :func:`mjls._sdp.solve_tight`).

    ``form`` as :data:`mjls.design.forward.FORM_DOC`; ``dilation`` that of the forward
    H2 form (None: undilated).
    """
    cp = require_cvxpy(caller)
    solver = resolve_solver(cp, solver)
    name = "H-infinity" if isinstance(problem.criterion, BoundedReal) else "H2"
    what = (f"detector-based {name} synthesis" if outputs is not None
            else f"{name} {problem.feedback}-feedback synthesis")

    def attempt(formulation):
        done = design(problem, formulation, cp, solver, solver_options, what, tight=True)
        return norm_result(problem, formulation, done, outputs)
    return run_form(form, problem, attempt, forward_dilation=dilation)


def riccati_h2(problem: DesignProblem) -> NormSynthesis:
    r"""H2 state feedback from :func:`mjls.lqr`'s coupled Riccati solution, verified.

    The weights are :math:`Q_i = C_{z,i}^T C_{z,i}`, :math:`R_i = D_{u,i}^T D_{u,i}` and no
    cross weight.  The loop is verified as the LMI designs are: the exact mean-square test,
    the exact :func:`mjls.h2_norm`, and that norm's agreement (to ``rtol``) with the
    Riccati value :math:`\sum_i \pi_i \operatorname{tr}(W_i^T \Pi_i W_i)`.
    """
    criterion, what = problem.criterion, "H2 state-feedback synthesis (coupled Riccati)"
    Q = np.swapaxes(problem.Cz, 1, 2) @ problem.Cz
    R = np.swapaxes(problem.Du, 1, 2) @ problem.Du
    if np.linalg.eigvalsh(R)[:, 0].min() <= 0:
        raise ValueError("control_weight: D_u^T D_u must be positive definite in every mode "
                         "for method='riccati' (use method='lmi' otherwise)")
    lq = lqr(problem.sys, Q, R)
    gains, P = np.stack(lq.gains), np.stack(lq.P)
    cl = criterion.loop(problem, gains)
    verdict = ms_stability(cl)
    if not verdict.stable:
        raise SolverError(f"{what}: the Riccati gains do not stabilise the loop in mean "
                          f"square (abscissa {verdict.abscissa:.3g})", solver="riccati",
                          status="verification")
    norm = h2_norm(cl)
    Pi = problem.domain.noise_weight(P, problem.sharing.generator)
    value = math.sqrt(max(float(problem.stationary() @ np.einsum(
        "iak,iab,ibk->i", problem.W, Pi, problem.W)), 0.0))
    if not math.isclose(norm, value, rel_tol=criterion.rtol):
        raise SolverError(f"{what}: exact H2 norm {norm:.8g} of the loop differs from the "
                          f"Riccati value {value:.8g} by more than rtol", solver="riccati",
                          status="verification")
    return NormSynthesis(
        gains=frozen_gains(gains), closed_loop=cl, criterion=criterion.name,
        feedback="state", method="riccati", norm=norm, level=norm, abscissa=verdict.abscissa,
        certificate=lq.P, solver=None, optimum=norm, analysis=None, P=lq.P, optimal=True,
        margin=criterion.margin, rtol=criterion.rtol)


def riccati_hinf(problem: DesignProblem) -> NormSynthesis:
    r"""H-infinity state feedback from the coupled game Riccati equations, verified.

    The level is bisected on the game equations (``mjls.riccati.hinf_state_feedback``) to
    the criterion's ``backoff``; the gains of the lowest level at which they were solved
    are verified by the exact mean-square test and a certified upper value of the closed
    loop's norm at most the level (the bounded real level test of the loop, started from
    the game solution and checked strictly in floating point; :func:`mjls.hinf_norm` by
    level tests if that check fails).  A level at which the
    iteration finds no stabilising solution is not a proof that none exists (near an
    optimum that needs high gains it can miss one), so the result is achieved and
    certified but not claimed optimal (``optimal`` False, ``optimum`` = ``level``).
    """
    from .riccati import hinf_state_feedback

    criterion = problem.criterion
    game = hinf_state_feedback(problem.A, problem.B, problem.W, problem.Cz, problem.Du,
                               problem.sharing.generator, problem.sys.isdtime(),
                               rtol=criterion.backoff)
    gains = np.asarray(game.gains)
    cl = criterion.loop(problem, gains)
    verdict = ms_stability(cl)
    return NormSynthesis(
        gains=frozen_gains(gains), closed_loop=cl, criterion=criterion.name,
        feedback="state", method="riccati", norm=game.norm, level=game.level,
        abscissa=verdict.abscissa, certificate=game.analysis, solver=None,
        optimum=game.level, analysis=game.analysis, P=tuple(game.P), optimal=False,
        margin=criterion.margin, rtol=criterion.rtol)


def _mode_problem(sys: Any, criterion, feedback: Any, input: Any, output: Any,
                  control_weight: Any, default_input: str) -> DesignProblem:
    sys = check_system(sys, "sys")
    return DesignProblem.of(sys, criterion, GainSharing.mode_dependent(sys), feedback, input,
                            "state" if output is None else output, control_weight,
                            default_input)


_DOCS = {
    "system": """
    sys : MarkovJumpSystem
        The open loop, continuous or discrete time by ``sys.dt``.
    feedback : {'state', 'output'}
        ``'state'``: :math:`u = K_i x` (exact).  ``'output'``: :math:`u = K_i y`
        (sufficient condition, structural constraint :math:`C_i Y_i = \\hat Y_i C_i`).""",
    "weights": """
    input : {'disturbance', 'process_noise', 'input'} or array_like, optional
        Where the disturbance (H-infinity, default ``'disturbance'``) or the white noise
        (H2, default ``'process_noise'``) enters: a stack of ``sys`` by name, or matrices
        (n, l), one for all modes or a sequence of N.
    output : {None, 'state'} or array_like, optional
        :math:`C_{z,i}` (r, n), the state part of the performance output; default
        ``'state'`` (the identity).
    control_weight : array_like, optional
        :math:`D_{u,i}` (k, m), the control part of the performance output; default the
        identity.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).""",
    "rtol": """
    rtol : float
        Accepted relative excess of the achieved norm over the promised level (default
        ``NORM_RTOL`` = 1e-5).""",
    "options": """
    solver_options : dict, optional
        Keyword arguments for ``cvxpy.Problem.solve``.
    """ + SAMPLE_PERIOD_DOC,
    "raises": """
    mjls.InfeasibleError
        If the solver proves the LMIs infeasible, or (``sample_period``) the sampled loop
        is not mean-square stable.
    mjls.SolverError
        If the solve fails numerically, or the recovered gains fail the analysis (not
        mean-square stabilising, or achieved norm above the promised level): a solver's
        optimum that does not keep its promise.
    ValueError
        On bad arguments.
    ImportError
        If cvxpy is not installed (not needed by ``method='riccati'``).""",
    "form": "\n    " + FORM_DOC + """
        Default ``'congruence'``.""",
}


def hinf_synthesis(
    sys: MarkovJumpSystem,
    *,
    feedback: str = "state",
    input: Any = None,
    output: Any = None,
    control_weight: Any = None,
    solver: str | None = None,
    margin: float = HINF_SYNTH_MARGIN,
    rtol: float = NORM_RTOL,
    backoff: float = HINF_SYNTH_BACKOFF,
    solver_options: dict | None = None,
    sample_period: float | None = None,
    form: str | None = None,
    method: str | None = None,
) -> NormSynthesis:
    r"""Mode-dependent feedback that minimises the H-infinity norm from w to z.

    Minimises :math:`\gamma^2` under the synthesis LMI of the module docstring (bounded
    real lemma after the change of variables :math:`Y_i = P_i^{-1}`) to the optimum
    :math:`\gamma^*`.  The infimum over gains need not be attained (it may need infinite
    gain), so the gains are taken at the promised level
    :math:`\gamma = (1 + \text{backoff})\,\gamma^*` as the most strictly feasible point
    (largest :math:`s` with every LMI :math:`\le -sI` and :math:`Y_i \ge sI`).  They are
    verified by analysis: exact mean-square test and :func:`mjls.hinf_norm` of the closed
    loop, computed anew.

    Parameters
    ----------%(system)s%(weights)s
    margin : float
        Strictness margin of the LMIs (default ``HINF_SYNTH_MARGIN`` = 1e-8).%(rtol)s
    backoff : float
        Relative step of the level above the optimum (default ``HINF_SYNTH_BACKOFF`` =
        1e-3); ``.optimum`` holds :math:`\gamma^*`.%(options)s%(form)s
    method : {None, 'lmi', 'riccati', 'auto'}
        State feedback only: ``'lmi'`` the synthesis SDP; ``'riccati'`` the coupled game
        Riccati equations (Costa, Fragoso and Todorov 2013, ch. 7), the level bisected to
        ``backoff`` relative; the level is certified achieved but, unlike the SDP's, not
        proven optimal (``.optimal`` False); no SDP is solved, and ``solver``,
        ``margin`` and ``form`` do not apply; ``'auto'`` (the default for state feedback,
        ``None``) the SDP, and the game equations when it fails numerically
        (:class:`mjls.SolverError`), while n N is at most ``HINF_SDP_LIMIT`` = 24; the
        game equations directly above it (the SDP's cost grows like (n N)^6).  Output
        feedback: ``'lmi'`` only.

    Returns
    -------
    NormSynthesis
        ``.level`` the promised :math:`\gamma`, ``.norm`` the achieved one (certified upper
        value of the analysis), ``.analysis`` its certificate.

    Raises
    ------%(raises)s

    Examples
    --------
    A scalar mode :math:`\dot x = -x + u + w` with :math:`z = [x; u]`: the gain
    :math:`K = -1` attains the optimum :math:`1/\sqrt 2`.

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[-1.0]], [[1.0]], [[1.0]], [[0.0]], disturbance=1.0)
    >>> res = mjls.hinf_synthesis(sys)
    >>> print(f"K = {res.gains[0][0, 0]:.2f}, optimum {res.optimum:.4f}, "
    ...       f"achieved {res.norm:.4f} <= level {res.level:.4f}")
    K = -1.00, optimum 0.7071, achieved 0.7071 <= level 0.7078
    """
    criterion = BoundedReal(check_positive(margin, "margin"), check_positive(rtol, "rtol"),
                            check_positive(backoff, "backoff"))
    problem = _mode_problem(sys, criterion, feedback, input, output, control_weight,
                            "disturbance")
    period = check_period(problem.sys, sample_period)
    method = _hinf_method(method, problem.feedback)
    if method == "auto" and problem.A.shape[0] * problem.A.shape[1] > HINF_SDP_LIMIT:
        method = "riccati"
    if method == "riccati":
        result = riccati_hinf(problem)
    else:
        try:
            result = norm_design(problem, solver, solver_options, "hinf_synthesis", form=form)
        except SolverError:
            if method != "auto":
                raise
            result = riccati_hinf(problem)
    return verify_sampled(result, problem.sys, period)


def _hinf_method(method: Any, feedback: str) -> str:
    if method is None:
        return "auto" if feedback == "state" else "lmi"
    method = check_option(method, "method", ("lmi", "riccati", "auto"))
    if method != "lmi" and feedback != "state":
        raise ValueError(f"method={method!r} needs feedback='state' (the game Riccati "
                         "equations give state feedback); use method='lmi' for output "
                         "feedback")
    return method


def h2_synthesis(
    sys: MarkovJumpSystem,
    *,
    feedback: str = "state",
    method: str | None = None,
    input: Any = None,
    output: Any = None,
    control_weight: Any = None,
    solver: str | None = None,
    margin: float = NORM_MARGIN,
    rtol: float = NORM_RTOL,
    solver_options: dict | None = None,
    sample_period: float | None = None,
    form: str | None = None,
) -> NormSynthesis:
    r"""Mode-dependent feedback that minimises the H2 norm from white noise to z.

    State feedback (default ``method='riccati'``): the optimum is the coupled Riccati
    solution of :func:`mjls.lqr` with :math:`Q_i = C_{z,i}^T C_{z,i}`,
    :math:`R_i = D_{u,i}^T D_{u,i}` (module docstring).  ``method='lmi'`` (the only method
    for output feedback) minimises the squared H2 norm,
    :math:`\sum_i \pi_i \operatorname{tr}(W_i^T P_i W_i)` (continuous time) or
    :math:`\sum_i \pi_i \operatorname{tr}(W_i^T \mathcal{E}_i(P) W_i)` (discrete time),
    under the Gramian LMI of the module docstring and recovers the gains (for state
    feedback the same optimum, and the same gains when every :math:`W_i W_i^T > 0`).
    Either way the gains are verified with the exact :func:`mjls.h2_norm` of the closed
    loop.

    Parameters
    ----------%(system)s
    method : {'riccati', 'lmi'}, optional
        How to compute the gains: ``'riccati'`` (the coupled Riccati equations; state
        feedback only, its default) or ``'lmi'`` (the SDP; the default for output
        feedback).  ``solver``, ``margin`` and ``solver_options`` apply to ``'lmi'``
        only.%(weights)s
    margin : float
        Strictness margin of the LMIs (default ``NORM_MARGIN`` = 1e-10).%(rtol)s
        With ``method='riccati'``: the accepted relative difference between the exact
        norm of the loop and the Riccati value.%(options)s%(form)s
        With ``method='lmi'`` only.

    Returns
    -------
    NormSynthesis
        ``.level`` the promised H2 norm (with ``method='riccati'``, the exact optimum,
        equal to ``.norm``), ``.norm`` the exact one of the achieved loop, ``.method``
        ``'riccati'`` or ``'lmi-congruence'``.

    Raises
    ------%(raises)s

    Examples
    --------
    The LQ regulator is the H2-optimal state feedback:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.eye(2),
    ...                             [[-4, 4], [0.5, -0.5]], process_noise=np.eye(2))
    >>> res = mjls.h2_synthesis(sys, input="process_noise")
    >>> lq = mjls.lqr(sys, np.eye(2), 1.0)
    >>> res.method, bool(np.allclose(res.gains, lq.gains, atol=1e-10))
    ('riccati', True)
    >>> lmi = mjls.h2_synthesis(sys, input="process_noise", method="lmi")
    >>> lmi.method, bool(np.allclose(lmi.gains, lq.gains, atol=1e-4))
    ('lmi-congruence', True)
    """
    criterion = Gramian(check_positive(margin, "margin"), check_positive(rtol, "rtol"))
    problem = _mode_problem(sys, criterion, feedback, input, output, control_weight,
                            "process_noise")
    period = check_period(problem.sys, sample_period)
    method = _h2_method(method, problem.feedback, solver, solver_options)
    if method == "riccati" and form is not None:
        raise ValueError("form applies to method='lmi' only; method='riccati' solves no SDP")
    result = (riccati_h2(problem) if method == "riccati"
              else norm_design(problem, solver, solver_options, "h2_synthesis", form=form))
    return verify_sampled(result, problem.sys, period)


def _h2_method(method: Any, feedback: str, solver: Any, solver_options: Any) -> str:
    if method is None:
        return "riccati" if feedback == "state" else "lmi"
    method = check_option(method, "method", ("riccati", "lmi"))
    if method == "riccati" and feedback != "state":
        raise ValueError("method='riccati' needs feedback='state' (the coupled Riccati "
                         "solution is the optimum over state feedback); use method='lmi' "
                         "for output feedback")
    if method == "riccati" and (solver is not None or solver_options is not None):
        raise ValueError("solver and solver_options apply to method='lmi' only; "
                         "method='riccati' solves no SDP")
    return method


hinf_synthesis.__doc__ = hinf_synthesis.__doc__ % _DOCS
h2_synthesis.__doc__ = h2_synthesis.__doc__ % _DOCS
