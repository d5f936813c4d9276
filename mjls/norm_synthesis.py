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
:func:`h2_synthesis` reproduces :func:`mjls.lqr` (with ``Q = C_z^T C_z``,
``R = D_u^T D_u``).  In output feedback the criterion's noise input is a fixed matrix
(``input``); the measurement noise that reaches the state through :math:`B_i K_i D_i`
depends on the gain and is not part of it.

**Solver.**  With Clarabel and no ``solver_options`` the first SDP is solved with
tolerances ``TIGHT_CLARABEL`` (1e-10) and, if that does not end "optimal", again with
Clarabel's defaults.

**Verification.**  Every strict inequality is imposed with ``margin``.  After the solve
the gains are recovered, the loop is closed and analysed *independently of the solver's
numbers*: the exact mean-square test (:func:`mjls.ms_stability`), then
:func:`mjls.hinf_norm` (its certified upper value) or the exact :func:`mjls.h2_norm`.  The
gains are returned only if the achieved norm is at most the promised level (the square
root of the SDP optimum) to ``rtol``; otherwise :class:`mjls.InfeasibleError` is raised.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._linalg import readonly, sym
from ._sdp import require_cvxpy, require_optimal, resolve_solver, solve
from ._validation import as_mode_stack, check_positive
from .exceptions import InfeasibleError
from .h2 import h2_norm
from .hinf import HinfCertificate, _input_stack, _output_stack, hinf_norm
from .model import MarkovJumpSystem, check_system
from .moments import ms_stability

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

_FEEDBACK = ("state", "output")


@dataclass(frozen=True, repr=False)
class NormSynthesis:
    r"""Verified mode-dependent gains from :func:`hinf_synthesis` or :func:`h2_synthesis`.

    Attributes
    ----------
    criterion : str
        ``'H2'`` or ``'Hinf'``.
    feedback : str
        ``'state'`` (gains for :math:`u = K_i x`) or ``'output'`` (:math:`u = K_i y`,
        so ``sys.feedback(result.gains)`` closes the loop).
    gains : list of ndarray
        :math:`K_i`, (m, n) for state and (m, p) for output feedback.
    level : float
        The promised norm: the square root of the SDP optimum (H2), or the optimum times
        ``1 + backoff`` (H-infinity).
    optimum : float
        The square root of the SDP optimum (the best level of the LMI).
    norm : float
        The achieved norm of :attr:`closed_loop`, computed by analysis (the certified
        upper value of :func:`mjls.hinf_norm`, or the exact :func:`mjls.h2_norm`).
    analysis : HinfCertificate or None
        The H-infinity certificate of the achieved loop (None for H2).
    P : list of ndarray
        :math:`P_i = Y_i^{-1}` from the synthesis.
    abscissa : float
        Exact mean-square abscissa of the loop (< 0).
    closed_loop : MarkovJumpSystem
        The performance loop: state matrices :math:`A_{cl,i}`, inputs the disturbance
        :math:`E_i` (H-infinity) or none (H2), process noise the H2 noise input, outputs
        :math:`C_{cl,i}`.
    exact : bool
        True for state feedback (the synthesis is the optimum), False for output
        feedback (sufficient condition).
    margin, rtol : float
        Strictness margin and verification tolerance used.
    status, solver : str
        Solver status (``'optimal'``) and name.
    solve_time : float
        Seconds in ``problem.solve``.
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

    criterion: str
    feedback: str
    gains: list
    level: float
    optimum: float
    norm: float
    analysis: HinfCertificate | None
    P: list
    abscissa: float
    closed_loop: MarkovJumpSystem
    exact: bool
    margin: float
    rtol: float
    status: str
    solver: str
    solve_time: float
    verified: bool = True
    outputs: tuple | None = None

    def _title(self) -> str:
        kind = "state" if self.feedback == "state" else "static output"
        if self.outputs is not None:
            kind = "detector-based static output"
        return (f"{self.criterion} {kind}-feedback synthesis: verified, solver {self.solver} "
                f"status {self.status}, {self.solve_time:.3g} s")

    def _label(self, i: int, html_form: bool = False) -> str:
        """``K[i]`` (or ``K<sub>i</sub>``), with the detector output's name if any."""
        name = f"K<sub>{i}</sub>" if html_form else f"K[{i}]"
        if self.outputs is None:
            return name
        label = f"{self.outputs[i]!r}"
        return f"{name} ({html.escape(label) if html_form else label})"

    def _rows(self) -> list[tuple[str, str]]:
        return [("promised level", f"{self.level:.6g}"),
                ("achieved norm (by analysis)", f"{self.norm:.6g}"),
                ("exact MS abscissa", f"{self.abscissa:.4g}"),
                ("condition", "exact (state feedback)" if self.exact
                 else "sufficient (structural constraint C Y = Yhat C)")]

    def __repr__(self) -> str:
        sign = "u = K_i x" if self.feedback == "state" else "u = K_i y"
        if self.outputs is not None:
            sign = "u = K_l y, l the detector output"
        lines = [self._title(), f"  gains ({sign}):"]
        with np.printoptions(precision=4, suppress=True):
            for i, K in enumerate(self.gains):
                lines.append(f"    {self._label(i)} = "
                             + str(K).replace("\n", "\n           "))
        return "\n".join(lines + [f"  {k}: {v}" for k, v in self._rows()])

    def _repr_html_(self) -> str:
        gains = "".join(f"<tr><td>{self._label(i, html_form=True)}</td>"
                        f"<td>{html.escape(np.array2string(K, precision=4))}</td></tr>"
                        for i, K in enumerate(self.gains))
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                       for k, v in self._rows())
        return (f"<div><p><b>{html.escape(self._title())}</b></p>"
                f"<table>{gains}{rows}</table></div>")


# -- problem data ------------------------------------------------------------------------------
class _Data:
    """Validated stacks of one synthesis problem."""

    def __init__(self, sys, feedback, input, output, control_weight, default_input):
        if feedback not in _FEEDBACK:
            raise ValueError(f"feedback must be one of {_FEEDBACK}, got {feedback!r}")
        self.sys, self.feedback = sys, feedback
        self.discrete = sys.isdtime()
        self.N, self.n, self.m = sys.nmodes, sys.nstates, sys.ninputs
        if self.m == 0:
            raise ValueError("sys must have at least one control input (B has no columns)")
        self.A = np.asarray(sys.stacked.A, dtype=float)
        self.B = np.asarray(sys.stacked.B, dtype=float)
        self.Cfb = (np.repeat(np.eye(self.n)[None], self.N, axis=0) if feedback == "state"
                    else np.asarray(sys.stacked.C, dtype=float))
        self.W = _input_stack(sys, input, default_input)
        self.Cz = _output_stack(sys, "state" if output is None else output)
        self.Du = (np.repeat(np.eye(self.m)[None], self.N, axis=0) if control_weight is None
                   else np.asarray(as_mode_stack(control_weight, "control_weight", self.N,
                                                 (None, self.m)), dtype=float))
        self.Q = sys.generator

    def loop(self, K: np.ndarray, hinf: bool) -> MarkovJumpSystem:
        KC = K @ self.Cfb
        Ccl = np.concatenate([self.Cz, self.Du @ KC], axis=1)
        E = self.W if hinf else np.zeros((self.N, self.n, 0))
        return MarkovJumpSystem(self.A + self.B @ KC, E, Ccl, self.Q,
                                process_noise=None if hinf else self.W, dt=self.sys.dt)


def _variables(cp, d: _Data):
    """Y_i, the product U_i = K_i C_i Y_i, and the gain recovery."""
    N, n, m = d.N, d.n, d.m
    Y = [cp.Variable((n, n), symmetric=True, name=f"Y{i}") for i in range(N)]
    cons = [Yi >> 0 for Yi in Y]
    if d.feedback == "state":
        W = [cp.Variable((m, n), name=f"W{i}") for i in range(N)]

        def gains():
            return np.stack([np.linalg.solve(sym(Y[i].value).T, W[i].value.T).T
                             for i in range(N)])
        return Y, W, cons, gains
    parts = [_output_structure(cp, d.Cfb[i], Y[i], m, f"G{i}") for i in range(N)]
    cons += [c for part in parts for c in part[0]]

    def gains():
        return np.stack([part[2]() for part in parts])
    return Y, [part[1] for part in parts], cons, gains


def _output_structure(cp, C: np.ndarray, Y, m: int, name: str):
    """Constraints, U = K C Y and the gain recovery of ``u = K y`` for one Lyapunov variable.

    C Y = Yhat C for some Yhat  <=>  Y maps null(C) into itself, i.e. V_r^T Y V_0 = 0 with
    C = U_r S V_r^T (SVD, rank r) and V_0 a basis of null(C).  Then K C Y = G V_r^T with
    G = K U_r S (V_r^T Y V_r), a free variable; the recovered K is the minimum-norm one
    (no gain on output directions that C does not reach).
    """
    Uc, sv, Vt = np.linalg.svd(C)
    r = int(np.sum(sv > 1e-12 * max(sv.max(initial=0.0), 1e-300)))
    Ur, sv, Vr, V0 = Uc[:, :r], sv[:r], Vt[:r].T, Vt[r:].T
    cons = [Vr.T @ Y @ V0 == 0] if r and V0.shape[1] else []
    G = cp.Variable((m, r), name=name) if r else None

    def gain():
        if G is None:
            return np.zeros((m, C.shape[0]))
        core = Vr.T @ sym(Y.value) @ Vr
        return np.linalg.solve(core.T, G.value.T).T / sv @ Ur.T
    return cons, (G @ Vr.T if G is not None else np.zeros((m, C.shape[1]))), gain


def _blocks(cp, d: _Data, Y, U, i: int, t, hinf: bool):
    """The synthesis LMI of mode i (module docstring): [[corner, S^T], [S, diag]]."""
    n, l = d.n, d.W.shape[2]
    G = d.A[i] @ Y[i] + d.B[i] @ U[i]

    def row(x_part, w_part):
        return [x_part] + ([w_part] if hinf else [])

    rz, ru = d.Cz.shape[1], d.Du.shape[1]
    stacks = [row(d.Cz[i] @ Y[i], np.zeros((rz, l))), row(d.Du[i] @ U[i], np.zeros((ru, l)))]
    diag = [-np.eye(rz), -np.eye(ru)]
    if d.discrete:
        for j in (j for j in range(d.N) if d.Q[i, j] > 0):
            root = math.sqrt(d.Q[i, j])
            stacks.append(row(root * G, root * d.W[i]))
            diag.append(-Y[j])
        corner = [row(-Y[i], np.zeros((n, l)))]
        if hinf:
            corner.append([np.zeros((l, n)), -t * np.eye(l)])
    else:
        for j in (j for j in range(d.N) if j != i and d.Q[i, j] > 0):
            stacks.append(row(math.sqrt(d.Q[i, j]) * Y[i], np.zeros((n, l))))
            diag.append(-Y[j])
        corner = [row(G + G.T + d.Q[i, i] * Y[i], d.W[i])]
        if hinf:
            corner.append([d.W[i].T, -t * np.eye(l)])
    dims = [M.shape[0] for M in diag]
    rows = [list(r) + [cp.transpose(s[a]) if isinstance(s[a], cp.Expression) else s[a].T
                       for s in stacks] for a, r in enumerate(corner)]
    rows += [list(s) + [diag[b] if c == b else np.zeros((dims[b], dims[c]))
                        for c in range(len(stacks))] for b, s in enumerate(stacks)]
    return cp.bmat(rows)


def _h2_objective(cp, d: _Data, Y):
    """Sum_i pi_i tr(W_i^T E_i(Y^-1) W_i) (discrete) or tr(W_i^T Y_i^-1 W_i), by epigraph."""
    pi = d.sys.stationary_distribution()
    g = d.W.shape[2]
    terms, cons = [], []
    pairs = ([(i, j, pi[i] * d.Q[i, j]) for i in range(d.N) for j in range(d.N)
              if d.Q[i, j] > 0] if d.discrete else [(i, i, pi[i]) for i in range(d.N)])
    for i, j, weight in pairs:
        if weight <= 0:
            continue
        Z = cp.Variable((g, g), symmetric=True)
        cons.append(cp.bmat([[Z, d.W[i].T], [d.W[i], Y[j]]]) >> 0)
        terms.append(weight * cp.trace(Z))
    return cp.sum(cp.hstack(terms)) if terms else cp.Constant(0.0), cons


#: Clarabel tolerances tried first when no ``solver_options`` are given: the H2 optimum is
#: flat in the gains, so gains accurate to about 1e-5 need an objective accurate to ~1e-10.
TIGHT_CLARABEL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


def _solve_tight(problem, solver, solver_options, what, cp):
    """Solve with tight Clarabel tolerances; if that is not 'optimal', with the defaults."""
    elapsed = 0.0
    if solver == "CLARABEL" and solver_options is None:
        try:
            status, elapsed = solve(problem, solver, TIGHT_CLARABEL, what, cp)
        except InfeasibleError:
            status = "solver_error"
        if status == "optimal":
            return status, elapsed
    status, more = solve(problem, solver, solver_options, what, cp)
    return status, elapsed + more


def _solve_lmis(cp, d: _Data, Y, U, cons, hinf: bool, solver, margin, backoff,
                solver_options, what):
    """Solve the H2 / H-infinity LMIs in Y_i, U_i; return status, time, optimum, level.

    For H-infinity the variables are left at the most strictly feasible point at the
    level ``(1 + backoff)`` times the optimum.
    """
    if hinf:
        t = cp.Variable(name="gamma_squared")
        objective = t
    else:
        t = None
        objective, more = _h2_objective(cp, d, Y)
        cons = cons + more
    lmis = [_blocks(cp, d, Y, U, i, t, hinf) for i in range(d.N)]
    problem = cp.Problem(cp.Minimize(objective),
                         cons + [M << -margin * np.eye(M.shape[0]) for M in lmis])
    status, elapsed = _solve_tight(problem, solver, solver_options, what, cp)
    require_optimal(status, what, solver)
    optimum = math.sqrt(max(float(objective.value), 0.0))
    level = optimum
    if hinf:
        # The infimum over gains need not be attained (high gain); at a level just above it
        # the most strictly feasible point has well-conditioned variables.
        level = optimum * (1 + backoff)
        s = cp.Variable(name="slack")
        centre = cp.Problem(cp.Maximize(s), cons + [s <= 1] + [Yi >> s * np.eye(d.n) for Yi in Y]
                            + [M << -s * np.eye(M.shape[0])
                               for M in lmis] + [t == level ** 2])
        centre_status, more = _solve_tight(centre, solver, solver_options, what, cp)
        elapsed += more
        # The centre point is only a candidate: the analysis below is its proof, so an
        # inaccurate end on this thin feasible set is accepted if the values exist.
        if centre_status not in ("optimal", "optimal_inaccurate") or s.value is None:
            require_optimal(centre_status, what, solver)
    return status, elapsed, optimum, level


def _verify(cl: MarkovJumpSystem, hinf: bool, level: float, rtol: float, solver,
            solver_options, what: str, status: str):
    """Exact MS test and the achieved norm by analysis; raise unless it is <= level.

    Returns the abscissa, the H-infinity certificate (None for H2) and the achieved norm.
    :func:`mjls.hinf_norm` runs the exact mean-square test itself (no P when unstable), so
    it is not repeated here.
    """
    analysis = hinf_norm(cl, solver=solver, solver_options=solver_options) if hinf else None
    if hinf:
        stable, abscissa = analysis.P is not None, analysis.abscissa
    else:
        verdict = ms_stability(cl)
        stable, abscissa = verdict.stable, verdict.abscissa
    if not stable:
        raise InfeasibleError(f"{what}: the recovered gains do not stabilise the loop in mean "
                              f"square (abscissa {abscissa:.3g})", status=status)
    achieved = analysis.norm if hinf else h2_norm(cl)
    if not achieved <= level * (1 + rtol):
        raise InfeasibleError(f"{what}: achieved norm {achieved:.6g} (by analysis) exceeds the "
                              f"promised level {level:.6g}", status=status,
                              margin=level * (1 + rtol) - achieved)
    return abscissa, analysis, float(achieved)


def _synthesise(d: _Data, hinf: bool, solver, margin, rtol, backoff, solver_options,
                caller):
    cp = require_cvxpy(caller)
    solver = resolve_solver(cp, solver)
    Y, U, cons, gains = _variables(cp, d)
    what = f"{'H-infinity' if hinf else 'H2'} {d.feedback}-feedback synthesis"
    status, elapsed, optimum, level = _solve_lmis(cp, d, Y, U, cons, hinf, solver, margin,
                                                  backoff, solver_options, what)
    try:
        K = gains()
    except (np.linalg.LinAlgError, TypeError):
        raise InfeasibleError(f"{what}: singular variables, no gains", status=status) from None
    cl = d.loop(K, hinf)
    abscissa, analysis, achieved = _verify(cl, hinf, level, rtol, solver, solver_options, what,
                                          status)
    Yv = sym(np.stack([Yi.value for Yi in Y]))
    return NormSynthesis(
        criterion="Hinf" if hinf else "H2", feedback=d.feedback,
        gains=[readonly(Ki) for Ki in K], level=level, optimum=optimum, norm=achieved,
        analysis=analysis,
        P=[readonly(np.linalg.inv(Yi)) for Yi in Yv], abscissa=abscissa,
        closed_loop=cl, exact=d.feedback == "state", margin=margin, rtol=rtol,
        status=status, solver=solver, solve_time=elapsed)


_COMMON_PARAMETERS = """
    sys : MarkovJumpSystem
        The open loop, continuous or discrete time by ``sys.dt``.
    feedback : {'state', 'output'}
        ``'state'``: :math:`u = K_i x` (exact).  ``'output'``: :math:`u = K_i y`
        (sufficient condition, structural constraint :math:`C_i Y_i = \\hat Y_i C_i`).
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
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Strictness margin of the LMIs (H2 default ``NORM_MARGIN`` = 1e-10).
    rtol : float
        Accepted relative excess of the achieved norm over the promised level (default
        ``NORM_RTOL`` = 1e-5).
    solver_options : dict, optional
        Keyword arguments for ``cvxpy.Problem.solve``."""

_COMMON_RAISES = """
    mjls.InfeasibleError
        If the LMIs are infeasible, the solver's status is not optimal, or the recovered
        gains fail the analysis (not mean-square stabilising, or achieved norm above the
        promised level).
    ValueError
        On bad arguments.
    ImportError
        If cvxpy is not installed."""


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
    ----------%s

    margin : float
        Here the default is ``HINF_SYNTH_MARGIN`` = 1e-8.
    backoff : float
        Relative step of the level above the optimum (default ``HINF_SYNTH_BACKOFF`` =
        1e-3); ``.optimum`` holds :math:`\gamma^*`.

    Returns
    -------
    NormSynthesis
        ``.level`` the promised :math:`\gamma`, ``.norm`` the achieved one (certified upper
        value of the analysis), ``.analysis`` its certificate.

    Raises
    ------%s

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
    d = _Data(check_system(sys, "sys"), feedback, input, output, control_weight,
              "disturbance")
    return _synthesise(d, True, solver, check_positive(margin, "margin"),
                       check_positive(rtol, "rtol"), check_positive(backoff, "backoff"),
                       solver_options, "hinf_synthesis")


def h2_synthesis(
    sys: MarkovJumpSystem,
    *,
    feedback: str = "state",
    input: Any = None,
    output: Any = None,
    control_weight: Any = None,
    solver: str | None = None,
    margin: float = NORM_MARGIN,
    rtol: float = NORM_RTOL,
    solver_options: dict | None = None,
) -> NormSynthesis:
    r"""Mode-dependent feedback that minimises the H2 norm from white noise to z.

    Minimises the squared H2 norm, :math:`\sum_i \pi_i \operatorname{tr}(W_i^T P_i W_i)`
    (continuous time) or :math:`\sum_i \pi_i \operatorname{tr}(W_i^T \mathcal{E}_i(P)
    W_i)` (discrete time), under the Gramian LMI of the module docstring, recovers the
    gains and verifies them with the exact :func:`mjls.h2_norm` of the closed loop.  For
    state feedback the optimum is that of :func:`mjls.lqr` with
    :math:`Q_i = C_{z,i}^T C_{z,i}`, :math:`R_i = D_{u,i}^T D_{u,i}` (the same gains when
    every :math:`W_i W_i^T > 0`).

    Parameters
    ----------%s

    Returns
    -------
    NormSynthesis
        ``.level`` the promised H2 norm, ``.norm`` the exact one of the achieved loop.

    Raises
    ------%s

    Examples
    --------
    The LQ regulator is the H2-optimal state feedback:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.eye(2),
    ...                             [[-4, 4], [0.5, -0.5]], process_noise=np.eye(2))
    >>> res = mjls.h2_synthesis(sys, input="process_noise")
    >>> lq = mjls.lqr(sys, np.eye(2), 1.0)
    >>> bool(np.allclose(res.gains, lq.gains, atol=1e-4))
    True
    """
    d = _Data(check_system(sys, "sys"), feedback, input, output, control_weight,
              "process_noise")
    return _synthesise(d, False, solver, check_positive(margin, "margin"),
                       check_positive(rtol, "rtol"), 0.0, solver_options, "h2_synthesis")


hinf_synthesis.__doc__ = hinf_synthesis.__doc__ % (_COMMON_PARAMETERS, _COMMON_RAISES)
h2_synthesis.__doc__ = h2_synthesis.__doc__ % (_COMMON_PARAMETERS, _COMMON_RAISES)
