"""Gains indexed by the detector output: Propositions 2 and 3 on the joint chain.

The LMIs and their floating-point verification; the conditions are sufficient only (the
package docstring has the equations).
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._linalg import readonly, sym
from .._sdp import (
    EIG_RTOL,
    FEAS_RTOL,
    Checks,
    definite_slack,
    require_cvxpy,
    require_optimal,
    resolve_solver,
    solve,
    values,
)
from .._validation import check_positive
from ..exceptions import InfeasibleError
from ..lmi._common import PGC_MARGIN, SSC_MARGIN, coupled_lyapunov, decay_rate, noise_term
from ..model import MarkovJumpSystem, check_system
from ..moments import ms_stability, steady_state_moment
from .detectors import Detector, JointChain
from .loop import _check_pair, detector_feedback

# The strictness margins (SSC relative to S >= I, PGC relative to 1/gamma3_bar) and the
# verification tolerances are those of mjls.lmi.


# -- synthesis on the joint chain -----------------------------------------------------------
@dataclass(frozen=True, repr=False)
class DetectorSynthesisResult:
    r"""Verified gains, one per detector output, from the joint-chain LMIs.

    Attributes
    ----------
    method : str
        ``'SSC'`` (Proposition 2) or ``'PGC'`` (Proposition 3).
    gains : list of ndarray
        :math:`K_\ell = F_\ell Y_\ell^{-1}`, one (m, p) gain per output, ``u = K_l y``.
    S, P : list of ndarray
        :math:`S_a` and :math:`P_a = S_a^{-1}` per joint state.
    Y, F : list of ndarray
        The shared gain variables, one per output.
    gamma4 : float or None
        PGC: :math:`\max_a \|B_i F_\ell D_i\|_F` at the optimum.
    bound : float or None
        PGC: the paper's figure (eq. 41) :math:`\alpha_1 \bar\gamma_3^3\gamma_4/\bar\gamma_1`.
    proven_bound : float
        :math:`c_1 / (\rho \min_a \lambda_{\min}(P_a))` on the joint chain.
    decay_rate : float
        :math:`\rho`, the verified rate: :math:`\mathcal{Q}_a \le -\rho P_a` for every
        joint state.
    exact : float
        Exact stationary :math:`E|x|^2` of the joint loop.
    abscissa : float
        Exact mean-square abscissa of the joint loop (< 0).
    closed_loop : MarkovJumpSystem
        :func:`detector_feedback` of the gains.
    chain : JointChain
    detector : Detector
    status, solver : str
    solve_time : float

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.detector_ssc_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), res.abscissa < 0
    (1, True)
    """

    method: str
    gains: list
    S: list
    P: list
    Y: list
    F: list
    gamma4: float | None
    bound: float | None
    proven_bound: float
    decay_rate: float
    exact: float
    abscissa: float
    closed_loop: MarkovJumpSystem
    chain: JointChain
    detector: Detector
    status: str
    solver: str
    solve_time: float

    def __repr__(self) -> str:
        lines = [f"Detector-based {self.method} synthesis: verified, solver {self.solver} "
                 f"status {self.status}, {self.solve_time:.3g} s"]
        for k, K in enumerate(self.gains):
            lines.append(f"  K[{k}] ({self.detector.output_names[k]!r}) = "
                         + np.array2string(K, precision=4).replace("\n", "\n    "))
        lines += [f"  {k}: {v}" for k, v in self._rows()]
        return "\n".join(lines)

    def _rows(self) -> list[tuple[str, str]]:
        rows = [] if self.gamma4 is None else [("gamma4*", f"{self.gamma4:.4g}"),
                                               ("bound, paper eq. 41", f"{self.bound:.4g}")]
        return [*rows, ("proven bound", f"{self.proven_bound:.4g}"),
                ("exact stationary E|x|^2", f"{self.exact:.4g}"),
                ("decay rate rho of E[V]", f"{self.decay_rate:.4g}"),
                ("exact MS abscissa (joint chain)", f"{self.abscissa:.4g}")]

    def _repr_html_(self) -> str:
        cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                        for k, v in self._rows())
        gains = "".join(
            f"<tr><td>K<sub>{k}</sub> ({html.escape(self.detector.output_names[k])})</td>"
            f"<td>{html.escape(np.array2string(K, precision=4))}</td></tr>"
            for k, K in enumerate(self.gains))
        return (f"<div><p><b>Detector-based {self.method} synthesis</b> (verified, "
                f"{html.escape(self.solver)})</p><table>{gains}{cells}</table></div>")


class _JointLMI:
    """Propositions 2 / 3 on the joint chain with F_l, Y_l (and V_l) shared by output l."""

    def __init__(self, cp, sys: MarkovJumpSystem, chain: JointChain, M: int,
                 design: tuple[float, float, float] | None, margin: float,
                 dilation: float | None) -> None:
        arrays = sys.stacked
        K, n, m, p = len(chain.modes), sys.nstates, sys.ninputs, sys.noutputs
        dilated = dilation is not None
        self.S = [cp.Variable((n, n), symmetric=True, name=f"S{a}") for a in range(K)]
        self.Y = [cp.Variable((p, p), symmetric=not dilated, name=f"Y{k}") for k in range(M)]
        self.F = [cp.Variable((m, p), name=f"F{k}") for k in range(M)]
        self.V = [cp.Variable((n, n), name=f"V{k}") for k in range(M)] if dilated else None
        rate, lower = (0.0, 1.0) if design is None else (design[0], 1.0 / design[2])
        eye_n, eye_p = np.eye(n), np.eye(p)
        cons, bounded = [], set()
        for a, (i, k) in enumerate(zip(chain.modes, chain.outputs, strict=True)):
            C = arrays.C[i]
            shaped = self.V[k] if dilated else self.S[a]
            cons += [self.S[a] >> lower * eye_n, C @ shaped == self.Y[k] @ C]
            # as in mjls.lmi: Y_l needs its own bound only where some C_i of its cluster is
            # rank deficient (otherwise C_i S = Y C_i already bounds it)
            if k not in bounded and any(np.linalg.matrix_rank(arrays.C[j]) < p
                                        for j in chain.modes[chain.outputs == k]):
                bounded.add(k)
                Yk = self.Y[k] if not dilated else (self.Y[k] + self.Y[k].T) / 2
                cons.append(Yk >> lower * eye_p)
        for a in range(K):
            block = _block(cp.bmat, self.S, self.F, self.V, sys, chain, a, rate, dilation)
            cons.append(_sym_expr(block, dilated) << -margin * lower * np.eye(block.shape[0]))
        if design is None:
            t = cp.Variable(name="t")
            cons += [S << t * eye_n for S in self.S]
            cons += [cp.norm(F, "fro") <= t for F in self.F]
            cons += [cp.norm(V, "fro") <= t for V in self.V or ()]
            objective = t
        else:
            self.gamma4 = cp.Variable(nonneg=True, name="gamma4")
            cons += [S << (1.0 / design[1]) * eye_n for S in self.S]
            if arrays.noise.shape[2]:
                cons += [cp.norm(arrays.B[i] @ self.F[k] @ arrays.noise[i], "fro")
                         <= self.gamma4 for i, k in zip(chain.modes, chain.outputs,
                                                        strict=True)]
            objective = self.gamma4
        self.problem = cp.Problem(cp.Minimize(objective), cons)


def _sym_expr(block, dilated: bool):
    # the dilated block is symmetric by construction but built from non-symmetric
    # variables; cvxpy needs the symmetry stated
    return (block + block.T) / 2 if dilated else block


def _block(bmat, S, F, V, sys: MarkovJumpSystem, chain: JointChain, a: int, rate,
           dilation: float | None):
    """The eq. 24 / eq. 30 block of joint state a with the output's shared F (numpy or cvxpy).

    With ``dilation`` = eps > 0 the product A_cl S is replaced by A_cl V with a slack V
    shared by the output (module docstring of the dilated form).
    """
    arrays, G = sys.stacked, chain.generator
    i, k = chain.modes[a], chain.outputs[a]
    A, B, C = arrays.A[i], arrays.B[i], arrays.C[i]
    H = A @ (S[a] if V is None else V[k]) + B @ F[k] @ C
    Delta = H + H.T + (G[a, a] + rate) * S[a]
    others = [b for b in range(len(S)) if b != a and G[a, b] > 0]
    zero = np.zeros(A.shape)
    if V is None:
        head, lead = [Delta], []
    else:
        cross = S[a] - V[k].T + dilation * H
        head, lead = [Delta, cross], [[cross.T, -dilation * (V[k] + V[k].T)]
                                      + [zero] * len(others)]
    if not others and V is None:
        return Delta
    pad = [zero] * (len(head) - 1)
    rows = [head + [math.sqrt(G[a, b]) * S[a] for b in others], *lead]
    for c, b in enumerate(others):
        rows.append([math.sqrt(G[a, b]) * S[a], *pad]
                    + [-S[b] if d == c else zero for d in range(len(others))])
    return bmat(rows)


def _synthesise(sys: Any, detector: Any, design: tuple[float, float, float] | None,
                margin: float, dilation: float | None, solver: str | None,
                solver_options: dict | None, caller: str) -> DetectorSynthesisResult:
    cp = require_cvxpy(caller)
    sys, detector = _check_pair(check_system(sys, "sys", time="continuous"), detector)
    margin = check_positive(margin, "margin")
    if dilation is not None:
        dilation = check_positive(dilation, "dilation")
    solver = resolve_solver(cp, solver)
    chain = detector.joint(sys.generator)
    method = "SSC" if design is None else "PGC"
    what = f"detector-based {method} synthesis"
    lmi = _JointLMI(cp, sys, chain, detector.noutputs, design, margin, dilation)
    status, elapsed = solve(lmi.problem, solver, solver_options, what, cp)
    require_optimal(status, what, solver)
    S, Y, F = values(lmi.S), values(lmi.Y), values(lmi.F)
    V = None if dilation is None else values(lmi.V)
    if S is None or Y is None or F is None or (dilation is not None and V is None):
        raise InfeasibleError(f"{what}: the solver returned no values", status=status)
    S = sym(S)
    if dilation is None:
        Y = sym(Y)
    checks = Checks()
    _check_variables(checks, sys, chain, S, Y, F, V, design, dilation)
    checks.raise_if_failed(what, status)
    gains = np.stack([np.linalg.solve(Yk.T, Fk.T).T for Yk, Fk in zip(Y, F, strict=True)])
    cl = detector_feedback(sys, detector, gains)
    P = sym(np.linalg.inv(S))
    rho = _check_lyapunov(checks, cl, P)
    if design is not None:
        checks.require("decay rate >= gamma1_bar", rho - design[0] * (1 - FEAS_RTOL))
    verdict = ms_stability(cl)
    checks.require("exact mean-square test on the joint chain (abscissa < 0)",
                   -verdict.abscissa)
    checks.raise_if_failed(what, status)
    c1 = noise_term(cl.stacked.process_noise, P, cl.generator, discrete=False)
    gamma2 = min(float(np.linalg.eigvalsh(Pa)[0]) for Pa in P)
    if design is not None:
        rho = min(rho, design[0])
        arrays = sys.stacked
        gamma4 = float(max((np.linalg.norm(arrays.B[i] @ F[k] @ arrays.noise[i])
                            for i, k in zip(chain.modes, chain.outputs, strict=True)),
                           default=0.0))
        bound = (design[2] / design[1]) * design[2] ** 3 * gamma4 / design[0]
    else:
        gamma4 = bound = None
    return DetectorSynthesisResult(
        method=method, gains=[readonly(K) for K in gains], S=[readonly(M) for M in S],
        P=[readonly(M) for M in P], Y=[readonly(M) for M in Y], F=[readonly(M) for M in F],
        gamma4=gamma4, bound=bound, proven_bound=c1 / (rho * gamma2), decay_rate=rho,
        exact=float(np.trace(steady_state_moment(cl))), abscissa=verdict.abscissa,
        closed_loop=cl, chain=chain, detector=detector, status=status, solver=solver,
        solve_time=elapsed)


def _check_variables(checks: Checks, sys: MarkovJumpSystem, chain: JointChain,
                     S: np.ndarray, Y: np.ndarray, F: np.ndarray, V: np.ndarray | None,
                     design: tuple[float, float, float] | None,
                     dilation: float | None) -> None:
    C = sys.stacked.C
    for k, Yk in enumerate(Y):
        if V is None:
            checks.definite(f"Y[{k}] > 0", Yk)
        else:
            sv = np.linalg.svd(Yk, compute_uv=False)
            checks.require(f"Y[{k}] invertible", sv[-1] - EIG_RTOL * sv[0])
    rate = 0.0 if design is None else design[0]
    for a, (i, k) in enumerate(zip(chain.modes, chain.outputs, strict=True)):
        checks.definite(f"S[{a}] > 0", S[a])
        shaped = S[a] if V is None else V[k]
        checks.equality(f"C[{i}] S[{a}] = Y[{k}] C[{i}]",
                        np.linalg.norm(C[i] @ shaped - Y[k] @ C[i]),
                        np.linalg.norm(C[i]) * (np.linalg.norm(shaped) + np.linalg.norm(Y[k])))
        block = _block(np.block, S, F, V, sys, chain, a, rate, dilation)
        if design is None:
            checks.definite(f"LMI block of joint state {a} < 0", block, negative=True)
        else:
            slack, tol = definite_slack(block, negative=True)
            eig = np.linalg.eigvalsh(S[a])
            checks.require(f"lambda_min(S[{a}]) >= 1/gamma3_bar",
                           eig[0] - (1 - FEAS_RTOL) / design[2])
            checks.require(f"lambda_max(S[{a}]) <= 1/gamma2_bar",
                           (1 + FEAS_RTOL) / design[1] - eig[-1])
            checks.require(f"LMI block of joint state {a} <= 0", slack,
                           -FEAS_RTOL * tol / EIG_RTOL)


def _check_lyapunov(checks: Checks, cl: MarkovJumpSystem, P: np.ndarray) -> float:
    """Check Q_a = Acl^T P_a + P_a Acl + sum_b g_ab P_b < 0; return the rate rho."""
    Qcal, _ = coupled_lyapunov(cl.stacked.A, P, cl.generator, discrete=False)
    for a, Qa in enumerate(Qcal):
        checks.definite(f"coupled Lyapunov inequality of joint state {a} < 0", Qa,
                        negative=True)
    return decay_rate(Qcal, P)


def detector_ssc_synthesis(sys: MarkovJumpSystem, detector: Detector, *,
                           solver: str | None = None, margin: float = SSC_MARGIN,
                           dilation: float | None = None,
                           solver_options: dict | None = None) -> DetectorSynthesisResult:
    r"""Stabilising gains indexed by the detector output (Proposition 2 on the joint chain).

    The LMIs of eq. 24 for every joint state :math:`a = (i, \ell)` with the generator of
    the joint chain, :math:`S_a \ge I`, the shared :math:`F_\ell, Y_\ell` and
    :math:`C_i S_a = Y_\ell C_i` (module docstring), minimising
    :math:`\max(\lambda_{\max}(S_a), \|F_\ell\|_F)` as :func:`mjls.ssc_synthesis` does.  A
    sufficient condition; the gains are verified on the joint loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system.
    detector : Detector
        Continuous-time detector with ``sys.nmodes`` modes.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Strictness margin of the LMI blocks relative to :math:`S_a \ge I` (default 1e-3).
    solver_options : dict, optional
        Keyword arguments of ``cvxpy.Problem.solve``.

    Returns
    -------
    DetectorSynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the LMIs are infeasible, the solver's status is not optimal or the verification
        fails.
    ValueError
        On bad arguments or a discrete-time system.

    Examples
    --------
    One gain for two unstable modes (no flag); with the ACC's measurement structure the
    same problem is infeasible (see the user guide):

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[[1.0]], [[2.0]]], 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.detector_ssc_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), bool(res.abscissa < 0), bool(res.gains[0][0, 0] < -2)
    (1, True, True)
    """
    return _synthesise(sys, detector, None, margin, dilation, solver, solver_options,
                       "detector_ssc_synthesis")


def detector_pgc_synthesis(sys: MarkovJumpSystem, detector: Detector, gamma1: float,
                           gamma2: float, gamma3: float, *, solver: str | None = None,
                           margin: float = PGC_MARGIN, dilation: float | None = None,
                           solver_options: dict | None = None) -> DetectorSynthesisResult:
    r"""Performance guaranteed gains indexed by the detector output (problem 39, joint chain).

    Minimises :math:`\gamma_4` subject to :math:`\|B_i F_\ell D_i\|_F \le \gamma_4` for
    every joint state :math:`(i, \ell)`, the eq. 30 LMIs (decay rate
    :math:`\bar\gamma_1`) of the joint chain, :math:`C_i S_{(i,\ell)} = Y_\ell C_i` and
    :math:`\bar\gamma_3^{-1} I \le S_a \le \bar\gamma_2^{-1} I`, exactly as
    :func:`mjls.pgc_synthesis` does per mode; with a perfect detector the two problems
    coincide.  A sufficient condition; the gains are verified on the joint loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system with measurement noise.
    detector : Detector
        Continuous-time detector with ``sys.nmodes`` modes.
    gamma1, gamma2, gamma3 : float
        The design values :math:`\bar\gamma_1 > 0`, :math:`0 < \bar\gamma_2 \le
        \bar\gamma_3` of Proposition 3.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Margin of the LMI blocks relative to :math:`1/\bar\gamma_3` (default 1e-6).
    solver_options : dict, optional
        Keyword arguments of ``cvxpy.Problem.solve``.

    Returns
    -------
    DetectorSynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If problem 39 on the joint chain is infeasible, not solved to optimality or fails
        verification.
    ValueError
        On bad arguments (including ``gamma3 < gamma2``) or a discrete-time system.

    Examples
    --------
    A perfect flag gives back the paper's ACC gains:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> res = mjls.detector_pgc_synthesis(sys, mjls.Detector.perfect(2), 0.8, 0.1, 1.0)
    >>> [K.round(2) + 0.0 for K in res.gains]
    [array([[ 0.  , -2.52]]), array([[-2.61, -1.76]])]
    """
    g1 = check_positive(gamma1, "gamma1")
    g2 = check_positive(gamma2, "gamma2")
    g3 = check_positive(gamma3, "gamma3")
    if g3 < g2:
        raise ValueError(f"gamma3 must be >= gamma2, got gamma2 = {g2:g}, gamma3 = {g3:g}")
    return _synthesise(sys, detector, (g1, g2, g3), margin, dilation, solver, solver_options,
                       "detector_pgc_synthesis")
