r"""Propositions 2 and 3 of the source paper: verified static output-feedback syntheses.

**Proposition 2** (paper eqs. 23-24, :func:`ssc_synthesis`).  With :math:`S_i = P_i^{-1}`,
:math:`F_i = K_i Y_i` and the structural constraint :math:`C_i S_i = Y_i C_i`, the Schur
complement turns eq. 17 into the LMIs

.. math::

    \begin{bmatrix} \Delta_i & \Lambda_i \\ \Lambda_i^T & -\Xi_i \end{bmatrix} < 0,
    \qquad
    \Delta_i = S_i A_i^T + A_i S_i + C_i^T F_i^T B_i^T + B_i F_i C_i
               + (q_{ii} + \bar\gamma_1) S_i ,

with :math:`\Lambda_i = [\sqrt{q_{ij}}\, S_i]_{j \ne i}` and
:math:`\Xi_i = \operatorname{diag}(S_j)_{j \ne i}` (modes with :math:`q_{ij} = 0` are left
out), :math:`\bar\gamma_1 = 0`, :math:`S_i > 0`, :math:`Y_i > 0`.  The gains are
:math:`K_i = F_i Y_i^{-1}`.  When :math:`C_i = I` the change of variables loses nothing and
the LMI is necessary as well; when :math:`C_i` is rank deficient the structural constraint
forces structure on :math:`S_i` and the LMI is only sufficient.

**Proposition 3** (problem 39, :func:`pgc_synthesis`).  With design numbers
:math:`\bar\gamma_1 > 0` (a decay rate: :math:`\mathcal{Q}_i \le -\bar\gamma_1 P_i`),
:math:`\bar\gamma_2 \le \bar\gamma_3` (eigenvalue bounds on :math:`P_i`, i.e.
:math:`\bar\gamma_3^{-1} I \le S_i \le \bar\gamma_2^{-1} I`), minimise :math:`\gamma_4`
subject to :math:`\|B_i F_i D_i\|_F \le \gamma_4` (the reading of the paper's trace term
that type-checks and reproduces its gains).  The paper's figure (eq. 41) is
:math:`\alpha_1 \bar\gamma_3^3 \gamma_4^* / \bar\gamma_1` with
:math:`\alpha_1 = \bar\gamma_3 / \bar\gamma_2`.  Its derivation mixes two different rates,
so it is reported as the paper's number next to the bound that the synthesis does prove:
:math:`\mathcal{Q}_i \le -\bar\gamma_1 P_i` gives
:math:`\frac{d}{dt}E[V] \le -\bar\gamma_1 E[V] + c_1`, hence

.. math::

    \limsup_{t\to\infty} E|x(t)|^2 \le \frac{c_1}{\bar\gamma_1 \min_i \lambda_{\min}(P_i)}

with :math:`c_1` evaluated on the recovered gains.  Every result also carries the exact
stationary :math:`E|x|^2` of the loop (:func:`mjls.steady_state_moment`) and the ratio.

**Discrete time** (``sys.dt > 0``, transition matrix :math:`p_{ij}`).  The same
structural trick with the Schur complement form of the discrete coupled Lyapunov
inequality (Costa, Fragoso and Marques 2005, ch. 3):

.. math::

    \begin{bmatrix} -(1 - \bar\gamma_1) S_i & [\sqrt{p_{ij}}\,(A_i S_i + B_i F_i C_i)^T]_j \\
    \ast & -\operatorname{diag}(S_j)_j \end{bmatrix} < 0

over the modes :math:`j` with :math:`p_{ij} > 0`; SSC takes :math:`\bar\gamma_1 = 0`, PGC a
decay per step :math:`0 < \bar\gamma_1 < 1`, i.e. :math:`E V_{k+1} \le (1 - \bar\gamma_1)
E V_k + c_1`, with the same bounds on :math:`S_i` and the same objective :math:`\gamma_4`.
Proven bound: :math:`c_1 / (\rho \min_i \lambda_{\min}(P_i))` with
:math:`c_1 = \max_i \operatorname{tr}(W_i^T \mathcal{E}_i(P) W_i)`.  There is no paper
figure in discrete time: ``bound`` is then Proposition 1's eq. 16 analogue for
:math:`P = S^{-1}`.  As in continuous time, static output feedback makes these conditions
sufficient only (necessary as well for :math:`C_i = I`).

**Normalisation and strictness.**  The LMIs are homogeneous: a certificate scaled by any
positive number is again one, so a solver could answer "optimal" with every variable near
its tolerance.  The scale is fixed (:math:`S_i \ge I`, or the PGC bounds on :math:`S_i`)
and every strict inequality :math:`X < 0` is imposed as
:math:`X \le -\text{margin}\cdot s\, I` with :math:`s` the lower bound on :math:`S_i`.

**Verification.**  Both are entry points of the design pipeline (:mod:`mjls.design`):
the congruence formulation with one gain per mode (the perfect detector of the
detector-based designs).  After every solve the result is re-checked in floating point (the
eigenvalues of :math:`S_i, Y_i`, the LMI blocks, the residual of :math:`C_i S_i = Y_i C_i`,
the design bounds, Proposition 1 on the *recovered* gains and the exact mean-square test
of :func:`mjls.ms_stability` at every generator).  A proven infeasibility (solver status
``'infeasible'``) raises :class:`mjls.InfeasibleError`; any numerical failure, including
an "optimal" answer that fails these checks, :class:`mjls.SolverError`.  Gains are never
returned unverified.

**Robust synthesis.**  ``generators=`` imposes the LMIs at several generators (transition
matrices in discrete time) with common :math:`S, Y, F`.  For fixed :math:`(S, F, Y)` the
inequality behind each block is affine in the rates (continuous:
:math:`q_{ii} S_i + \sum_{j\ne i} q_{ij} S_i S_j^{-1} S_i`; discrete:
:math:`\sum_j p_{ij} H_i^T S_j^{-1} H_i`), and so is :math:`\mathcal{Q}_i` for fixed
:math:`P`: the vertex LMIs certify the whole polytope with the common Lyapunov function
:math:`x^T S_i^{-1} x`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _report
from .._linalg import readonly
from .._sdp import require_cvxpy, resolve_solver
from .._validation import check_positive
from ..design.criteria import GuaranteedCost, LyapunovCheck, Stabilising
from ..design.forward import FORM_DOC, resolve_form, run_form
from ..design.pipeline import (
    SAMPLE_PERIOD_DOC,
    Design,
    check_period,
    design,
    finish,
    verify_sampled,
)
from ..design.problem import DesignProblem, GainSharing
from ..design.result import DesignResult, SolverFacts, frozen_gains
from ..model import MarkovJumpSystem, check_system
from ._common import PGC_MARGIN, SSC_MARGIN, check_vertices, conservatism
from ._synthesis_lmi import SynthesisLMI
from .analysis import UBSCertificate, make_certificate

__all__ = ["SynthesisResult", "pgc_synthesis", "ssc_synthesis"]


@dataclass(frozen=True, kw_only=True, repr=False, eq=False)
class SynthesisResult(DesignResult):
    r"""Verified gains from Proposition 2 (SSC) or Proposition 3 (PGC).

    A :class:`mjls.DesignResult` (``criterion`` ``'stabilising'`` or ``'PGC'``, ``method``
    ``'lmi-congruence'``, ``feedback`` ``'output'``) with the numbers of the propositions.

    Attributes
    ----------
    gains : tuple of ndarray
        :math:`K_i = F_i Y_i^{-1}`, each (m, p), for ``u = K_i y``
        (``sys.feedback(result.gains)`` closes the loop).
    S, Y, F : tuple of ndarray
        The LMI variables (empty for ``form='forward'``, whose variables are moments).
    P : tuple of ndarray
        :math:`P_i = S_i^{-1}`, the Lyapunov matrices of the certificate (with
        ``form='forward'`` the coupled Lyapunov solution of the recovered loop).
    gamma1, gamma2, gamma3 : float or None
        PGC design values :math:`\bar\gamma_{1,2,3}`, the arguments of
        :func:`pgc_synthesis` (None for SSC).
    gamma4 : float or None
        PGC: :math:`\max_i \|B_i F_i D_i\|_F` at the optimum (None for SSC).
    bound : float
        PGC in continuous time: the paper's figure, eq. 41,
        :math:`\alpha_1 \bar\gamma_3^3 \gamma_4^*/\bar\gamma_1`.  SSC, and PGC in discrete
        time: eq. 16 of the certificate :math:`P = S^{-1}`.
    proven_bound : float
        :math:`c_1 / (\rho \min_i \lambda_{\min}(P_i))` with :math:`c_1` on the recovered
        gains and :math:`\rho` the verified decay rate (PGC: at most
        :math:`\bar\gamma_1`).  With several generators it holds for every generator in
        their convex hull.
    exact : float
        Exact stationary :math:`E|x|^2` of the loop with ``sys.generator``.
    conservatism : float
        ``proven_bound / exact``.
    decay_rate : float
        :math:`\rho`: :math:`\mathcal{Q}_i \le -\rho P_i` at every generator.
    certificate : UBSCertificate
        The Proposition 1 check of the recovered gains with :math:`P = S^{-1}`.
    abscissa : float
        Exact mean-square abscissa of the loop with ``sys.generator`` (< 0; discrete time:
        log spectral radius).
    vertex_abscissae : tuple of float
        The same for every generator the LMIs were imposed at (``sys.generator`` first).
    generators : tuple of ndarray
        Those generators.
    closed_loop : MarkovJumpSystem
        ``sys.feedback(gains)``.
    margin : float
        Strictness margin used.
    solver : SolverFacts
        Solver name, status (``'optimal'``), time and problem size; ``status`` and
        ``solve_time`` read them.
    verified : bool
        Always True (unverified gains are never returned).
    dt : float or True
        Time domain of the design: 0 for continuous time, else the sample period.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.ssc_synthesis(sys)
    >>> res.criterion, res.abscissa < 0, res.proven_bound >= res.exact
    ('stabilising', True, True)
    >>> cl = sys.feedback(res.gains)    # u = K_i y
    """

    S: tuple
    Y: tuple
    F: tuple
    P: tuple
    gamma1: float | None
    gamma2: float | None
    gamma3: float | None
    gamma4: float | None
    bound: float
    proven_bound: float
    exact: float
    conservatism: float
    decay_rate: float
    certificate: UBSCertificate
    vertex_abscissae: tuple
    generators: tuple
    margin: float
    dt: float = 0.0

    def _title(self) -> str:
        pgc = self.criterion == "PGC"
        prop = "Proposition 3" if pgc else "Proposition 2"
        domain = "discrete" if self.dt else "continuous"
        robust = f", robust over {len(self.generators)} generators" \
            if len(self.generators) > 1 else ""
        return (f"SynthesisResult: {'PGC' if pgc else 'SSC'} ({prop}, {domain} time){robust}, "
                f"verified; {self.solver.describe()}")

    def _rows(self) -> list[_report.Row]:
        names = self.closed_loop.mode_names
        rows = [(f"gains[{i}]", _report.matrix(K), f"K_i of mode {names[i]!r}, u = K_i y")
                for i, K in enumerate(self.gains)]
        if self.criterion == "PGC":
            per = ", per step" if self.dt else ""
            rows += [
                ("gamma1", _report.num(self.gamma1), f"design decay rate of E[V]{per}"),
                ("gamma2, gamma3", _report.nums((self.gamma2, self.gamma3)),
                 "design bounds gamma2 I <= P_i <= gamma3 I"),
                ("gamma4", _report.num(self.gamma4), "max_i ||B_i F_i D_i||_F, minimised"),
            ]
        note = ("paper eq. 41" if self.criterion == "PGC" and not self.dt
                else "eq. 16 of P = S^-1")
        rows += [
            ("bound", _report.num(self.bound), note),
            ("proven_bound", _report.num(self.proven_bound), "c1 / (rho min lambda_min P_i)"),
            ("exact", _report.num(self.exact), "stationary E|x|^2"),
            ("conservatism", _report.num(self.conservatism), "proven_bound / exact"),
            ("decay_rate", _report.num(self.decay_rate), "rho, Qcal_i <= -rho P_i"),
            ("vertex_abscissae" if len(self.generators) > 1 else "abscissa",
             _report.nums(self.vertex_abscissae), "exact mean-square test, < 0"),
        ]
        return rows


def lyapunov_figures(problem, design_: Design, F: np.ndarray, what: str,
                     ) -> tuple[UBSCertificate, float, float | None, float, float]:
    r"""The Proposition 1 certificate of a verified Lyapunov design and its figures.

    Returns the certificate, the decay rate :math:`\rho` (PGC: at most
    :math:`\bar\gamma_1`), :math:`\gamma_4` (None for SSC), the paper's eq. 41 in
    continuous-time PGC (else eq. 16 of the certificate), and the proven bound
    :math:`c_1 / (\rho \min \lambda_{\min}(P))`.
    """
    check: LyapunovCheck = design_.check
    facts, criterion = design_.solver, problem.criterion
    certificate = make_certificate(
        design_.closed_loop, check.P, objective="synthesis", margin=criterion.margin,
        status=facts.status, solver=facts.name, solve_time=facts.solve_time,
        what=f"{what}: Proposition 1 check", verdict=check.verdicts[0], checked=check.first)
    pgc = isinstance(criterion, GuaranteedCost)
    rho = min(*check.rates, criterion.gamma1) if pgc else min(check.rates)
    gamma4 = criterion.gamma4(problem, F) if pgc else None
    bound = criterion.paper_bound(gamma4) if pgc and not problem.domain.discrete \
        else certificate.bound
    return certificate, rho, gamma4, bound, certificate.c1 / (rho * certificate.gamma2)


def _result(lmi: SynthesisLMI, design_: Design, what: str, problem=None,
            formulation=None) -> SynthesisResult:
    """The result of a solved design: ``lmi``'s, or that of ``problem``, ``formulation``."""
    problem = lmi.design_problem if problem is None else problem
    formulation = lmi.formulation if formulation is None else formulation
    S, Y, F, _ = (formulation.values() if formulation.name == "lmi-congruence"
                  else ((), (), (), None))
    certificate, rho, gamma4, bound, proven = lyapunov_figures(problem, design_, F, what)
    criterion = problem.criterion
    pgc = isinstance(criterion, GuaranteedCost)
    g1, g2, g3 = criterion.design if pgc else (None, None, None)
    verdicts = design_.check.verdicts
    return SynthesisResult(
        gains=frozen_gains(design_.gains), closed_loop=design_.closed_loop,
        criterion=criterion.name, feedback="output", method=formulation.name,
        abscissa=verdicts[0].abscissa, certificate=certificate, solver=design_.solver,
        S=frozen_gains(S), Y=frozen_gains(Y), F=frozen_gains(F), P=certificate.P,
        gamma1=g1, gamma2=g2, gamma3=g3, gamma4=gamma4, bound=bound, proven_bound=proven,
        exact=certificate.exact, conservatism=conservatism(proven, certificate.exact),
        decay_rate=rho, vertex_abscissae=tuple(v.abscissa for v in verdicts),
        generators=tuple(readonly(Q) for Q in lmi.vertices), margin=lmi.margin,
        dt=lmi.sys.dt,
    )


@dataclass(frozen=True)
class _Mode:
    """What :func:`_result` reads of a :class:`SynthesisLMI` when none was compiled."""

    sys: MarkovJumpSystem
    vertices: np.ndarray
    margin: float


def verify_synthesis(lmi: SynthesisLMI, status: str, solver: str, solve_time: float,
                     design: tuple[float, float, float] | None) -> SynthesisResult:
    """The pipeline after a solve of ``lmi.problem`` (:func:`mjls.design.pipeline.finish`).

    ``design`` is the PGC design the problem was solved at (None for SSC).
    """
    what = f"{'SSC' if design is None else 'PGC'} synthesis"
    facts = SolverFacts.of(lmi.problem, solver, status, solve_time)
    done = finish(lmi.design_problem, lmi.formulation, lmi.problem, facts, what)
    return _result(lmi, done, what)


def ssc_synthesis(
    sys: MarkovJumpSystem,
    *,
    solver: str | None = None,
    margin: float = SSC_MARGIN,
    generators: Sequence[Any] | None = None,
    solver_options: dict | None = None,
    sample_period: float | None = None,
    form: str | None = None,
) -> SynthesisResult:
    r"""Stochastic stabilising control by LMIs: Proposition 2 (paper equations 23 and 24).

    Solves the LMIs of eq. 24 (in discrete time their Schur-complement counterpart,
    module docstring) with :math:`C_i S_i = Y_i C_i`, :math:`Y_i` symmetric
    positive definite, normalised by :math:`S_i \ge I` and :math:`Y_i \ge I`, each block
    imposed as :math:`\le -\text{margin}\cdot I`.  Among the solutions it takes the one
    minimising :math:`\max_i(\lambda_{\max}(S_i), \|F_i\|_F)` (a well-conditioned
    certificate and no arbitrary gain components), recovers
    :math:`K_i = F_i Y_i^{-1}` and verifies everything in floating point (module
    docstring).

    Parameters
    ----------
    sys : MarkovJumpSystem
        Open-loop system, continuous time (generator) or discrete time (transition
        matrix).
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``, ``'SCS'`` if Clarabel is
        missing).
    margin : float
        Strictness margin of the LMI blocks relative to the normalisation
        :math:`S_i \ge I` (default ``SSC_MARGIN`` = 1e-3).  The problem is
        homogeneous, so any positive value gives the same feasibility verdict.
    generators : sequence of array_like, optional
        Further generators (vertices of a polytope of rate matrices; transition matrices
        in discrete time).  The LMIs are
        imposed at ``sys.generator`` and at each of them with common :math:`S, Y, F`,
        which certifies every generator in their convex hull (module docstring).
    solver_options : dict, optional
        Keyword arguments passed to ``cvxpy.Problem.solve``.
    %s
    %s
        The congruence form is Proposition 2 itself, whose certificate and gains are the
        paper's (the default up to n N = 24).  With ``'forward'`` the result's ``S``,
        ``Y``, ``F`` are empty and ``P`` is the coupled Lyapunov solution of the recovered
        loop (:mod:`mjls.design.forward`); ``generators`` needs ``'congruence'`` (the
        default and ``'auto'`` design over several generators in it).

    Returns
    -------
    SynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the solver proves the LMIs infeasible.
    mjls.SolverError
        If the solve fails numerically (a status other than optimal or infeasible) or
        its answer fails verification.
    ValueError
        On bad arguments.
    ImportError
        If cvxpy is not installed.

    Notes
    -----
    Static output feedback through :math:`C_i S_i = Y_i C_i` is a sufficient condition
    only: an infeasible LMI does not prove that no stabilising static gain exists.

    Examples
    --------
    The ACC model with frequent misdetection:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [3, -3]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> res = mjls.ssc_synthesis(sys)
    >>> res.abscissa < 0, res.proven_bound >= res.exact
    (True, True)

    The same plant sampled at 10 Hz, designed directly in discrete time:

    >>> dres = mjls.ssc_synthesis(mjls.discretize(sys, 0.1))
    >>> dres.dt, mjls.ms_stability(dres.closed_loop).stable
    (0.1, True)
    """
    cp = require_cvxpy("ssc_synthesis")
    sys = check_system(sys, "sys")
    period = check_period(sys, sample_period)
    margin = check_positive(margin, "margin")
    solver = resolve_solver(cp, solver)
    vertices = check_vertices(sys, generators)
    form = resolve_form(form, sys.nstates, sys.nmodes)
    if form == "congruence" or (form == "auto" and generators is not None):
        lmi = SynthesisLMI(cp, sys, vertices, Stabilising(margin))
        done = design(lmi.design_problem, lmi.formulation, cp, solver, solver_options,
                      "SSC synthesis", compiled=lmi.problem)
        return verify_sampled(_result(lmi, done, "SSC synthesis"), sys, period)
    problem = DesignProblem.of(sys, Stabilising(margin),
                               GainSharing.mode_dependent(sys, vertices))
    lmi = _Mode(sys=sys, vertices=vertices, margin=margin)

    def attempt(formulation):
        done = design(problem, formulation, cp, solver, solver_options, "SSC synthesis")
        return _result(lmi, done, "SSC synthesis", problem, formulation)
    return verify_sampled(run_form(form, problem, attempt), sys, period)


def pgc_synthesis(
    sys: MarkovJumpSystem,
    gamma1: float,
    gamma2: float,
    gamma3: float,
    *,
    solver: str | None = None,
    margin: float = PGC_MARGIN,
    generators: Sequence[Any] | None = None,
    solver_options: dict | None = None,
    sample_period: float | None = None,
) -> SynthesisResult:
    r"""Performance guaranteed control by LMIs (Proposition 3, problem 39).

    Minimises :math:`\gamma_4` subject to :math:`\|B_i F_i D_i\|_F \le \gamma_4`, the
    LMIs of eq. 30 (decay rate :math:`\bar\gamma_1`), :math:`C_i S_i = Y_i C_i` and
    :math:`\bar\gamma_3^{-1} I \le S_i \le \bar\gamma_2^{-1} I` (eqs. 29-30), with
    :math:`Y_i \ge \bar\gamma_3^{-1} I` (no loss: for full-row-rank :math:`C_i` it
    follows from the structural constraint, and :math:`Y_i` enters the LMI nowhere
    else).  The gains :math:`K_i = F_i Y_i^{-1}` are verified in floating point (module
    docstring), and the result reports the paper's figure (eq. 41), the bound the
    synthesis proves, and the exact stationary moment.  A discrete-time system
    (``sys.dt > 0``) gets the discrete counterpart (module docstring), with
    :math:`\bar\gamma_1` a decay per step.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Open-loop system with measurement noise ``noise`` (:math:`D_i`), continuous or
        discrete time.
    gamma1 : float
        :math:`\bar\gamma_1 > 0`, the guaranteed decay rate of :math:`E[V]`
        (discrete time: :math:`0 < \bar\gamma_1 < 1`,
        :math:`E V_{k+1} \le (1 - \bar\gamma_1) E V_k + c_1`).
    gamma2, gamma3 : float
        :math:`0 < \bar\gamma_2 \le \bar\gamma_3`, bounds on the eigenvalues of
        :math:`P_i` (:math:`\alpha_1 = \bar\gamma_3/\bar\gamma_2`).
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        The LMI blocks are imposed as :math:`\le -\text{margin}\,\bar\gamma_3^{-1} I`
        (default ``PGC_MARGIN`` = 1e-6); this keeps the decay-rate claim clear of
        the solver's tolerance.
    generators : sequence of array_like, optional
        Further generators; the LMIs hold at each of them and at ``sys.generator`` with
        common :math:`S, Y, F` (robust design over their convex hull).
    solver_options : dict, optional
        Keyword arguments passed to ``cvxpy.Problem.solve``.
    %s

    Returns
    -------
    SynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the solver proves problem 39 infeasible for these design values.
    mjls.SolverError
        If the solve fails numerically or its answer fails verification.
    ValueError
        On bad arguments (including ``gamma3 < gamma2``, and ``gamma1 >= 1`` in discrete
        time).
    ImportError
        If cvxpy is not installed.

    Notes
    -----
    Problem 39 bounds only the largest :math:`\|B_i F_i D_i\|_F`.  When one mode's term
    is not active at the optimum, that mode's gain is one of many optimal ones and which
    one is returned depends on the solver's path; all of them carry the same guarantees.
    For the paper's ACC design both terms are active.  Static output feedback through
    :math:`C_i S_i = Y_i C_i` makes problem 39 a sufficient condition only.

    Examples
    --------
    The paper's ACC design, gamma_bar = (0.8, 0.1, 1):

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> res = mjls.pgc_synthesis(sys, 0.8, 0.1, 1.0)
    >>> [K.round(2) + 0.0 for K in res.gains]
    [array([[ 0.  , -2.52]]), array([[-2.61, -1.76]])]
    >>> print(f"eq. 41: {res.bound:.1f}, proven: {res.proven_bound:.1f}, "
    ...       f"exact: {res.exact:.3f}")
    eq. 41: 50.3, proven: 34.0, exact: 0.545
    """
    cp = require_cvxpy("pgc_synthesis")
    sys = check_system(sys, "sys")
    period = check_period(sys, sample_period)
    margin = check_positive(margin, "margin")
    criterion = GuaranteedCost.checked(gamma1, gamma2, gamma3, margin, sys.isdtime())
    solver = resolve_solver(cp, solver)
    vertices = check_vertices(sys, generators)
    lmi = SynthesisLMI(cp, sys, vertices, criterion)
    lmi.set_design(*criterion.design)
    done = design(lmi.design_problem, lmi.formulation, cp, solver, solver_options,
                  "PGC synthesis", compiled=lmi.problem)
    return verify_sampled(_result(lmi, done, "PGC synthesis"), sys, period)


ssc_synthesis.__doc__ = ssc_synthesis.__doc__ % (SAMPLE_PERIOD_DOC, FORM_DOC)
pgc_synthesis.__doc__ = pgc_synthesis.__doc__ % SAMPLE_PERIOD_DOC
