r"""Proposition 1 of the source paper: a verified certificate of mean-square boundedness.

For the closed loop :math:`dx = A_{cl,i} x\,dt + W_i\,dw` (continuous time) and the
stochastic Lyapunov function :math:`V(x, i) = x^T P_i x`, the generator is
:math:`\mathcal{L}V = x^T \mathcal{Q}_i x + \operatorname{tr}(W_i^T P_i W_i)` with
:math:`\mathcal{Q}_i = A_{cl,i}^T P_i + P_i A_{cl,i} + \sum_j q_{ij} P_j` (paper eq. 8).

**Proposition 1** (:func:`ubs_analysis`).  If :math:`P_i > 0` and
:math:`\mathcal{Q}_i < 0` for every mode, the loop is mean-square ultimately bounded:
with :math:`\gamma_1 = -\max_i \lambda_{\max}(\mathcal{Q}_i)`,
:math:`\gamma_2 = \min_i \lambda_{\min}(P_i)`, :math:`\gamma_3 = \max_i \lambda_{\max}(P_i)`
and :math:`c_1 = \max_i \operatorname{tr}(W_i^T P_i W_i)`,

.. math::

    \limsup_{t\to\infty} E|x(t)|^2 \le \frac{\gamma_3 c_1}{\gamma_1 \gamma_2}
    \quad\text{(paper eq. 16)},

:math:`E[V]` converges at a rate of at least :math:`\gamma_1/\gamma_3` (Remark 2), and
:math:`E|x(t)|^2 \le \max(V(x_0)/\gamma_2, \gamma_3 c_1 / (\gamma_1\gamma_2))` for all
time (Remark 3).  The coupled Lyapunov inequalities are also *necessary* for mean-square
stability (Costa, Fragoso and Todorov 2013, ch. 3), so the LMI is feasible exactly when
:func:`mjls.ms_stability` says stable; only the bound is conservative.

**Discrete time** (``dt > 0``, transition matrix :math:`p_{ij}`,
:math:`x_{k+1} = A_{cl,i} x_k + W_i w_k`).  With
:math:`\mathcal{E}_i(P) = \sum_j p_{ij} P_j`,
:math:`E[V_{k+1} \mid x_k, r_k = i] - V(x_k, i) = x_k^T \mathcal{Q}_i x_k
+ \operatorname{tr}(W_i^T \mathcal{E}_i(P) W_i)` with
:math:`\mathcal{Q}_i = A_{cl,i}^T \mathcal{E}_i(P) A_{cl,i} - P_i`.  The coupled
inequalities :math:`P_i > 0`, :math:`\mathcal{Q}_i < 0` are necessary and sufficient for
mean-square stability (Costa, Fragoso and Marques 2005, Theorem 3.9).  With
:math:`\gamma_{1,2,3}` as above, :math:`c_1 = \max_i \operatorname{tr}(W_i^T
\mathcal{E}_i(P) W_i)` and :math:`\rho = \gamma_1/\gamma_3 \le 1` (the rate per step),

.. math::

    E V_{k+1} \le (1 - \rho) E V_k + c_1
    \;\Rightarrow\;
    \limsup_{k\to\infty} E|x_k|^2 \le \frac{c_1}{\rho\,\gamma_2}
    = \frac{\gamma_3 c_1}{\gamma_1 \gamma_2},

the same expression as eq. 16; Remark 3's bound over all time holds as stated.
``decay_rate`` is the largest :math:`\rho` with :math:`\mathcal{Q}_i \le -\rho P_i`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize

from .. import _report
from .._linalg import readonly, sym
from .._sdp import PROVEN_STATUSES, Checks, judge, require_cvxpy, resolve_solver, run
from .._validation import as_vector, check_mode, check_positive
from ..exceptions import InfeasibleError, SolverError
from ..model import MarkovJumpSystem, check_system
from ..moments import StabilityResult, ms_stability
from ._common import (
    ANALYSIS_MARGIN,
    check_certificate,
    conservatism,
    coupled_lyapunov,
    noise_term,
    stationary_mean_square,
)

__all__ = ["UBSCertificate", "ubs_analysis"]

_OBJECTIVES = ("bound", "gamma3")


@dataclass(frozen=True, repr=False)
class UBSCertificate(_report.Summary):
    r"""A verified Proposition 1 certificate of mean-square ultimate boundedness.

    Attributes
    ----------
    P : list of ndarray
        The Lyapunov matrices :math:`P_i` (n, n), positive definite.
    gamma1 : float
        :math:`-\max_i \lambda_{\max}(\mathcal{Q}_i) > 0`.
    gamma2, gamma3 : float
        :math:`\min_i \lambda_{\min}(P_i)` and :math:`\max_i \lambda_{\max}(P_i)`.
    c1 : float
        :math:`\max_i \operatorname{tr}(W_i^T P_i W_i)` (discrete time:
        :math:`W_i^T \mathcal{E}_i(P) W_i`), the noise term.
    bound : float
        Paper eq. 16: :math:`\limsup E|x|^2 \le \gamma_3 c_1 / (\gamma_1 \gamma_2)`.
    rate : float
        :math:`\gamma_1/\gamma_3`, the guaranteed convergence rate of :math:`E[V]`
        (Remark 2; per step in discrete time).
    decay_rate : float
        The largest :math:`\rho` with :math:`\mathcal{Q}_i \le -\rho P_i` (at least
        ``rate``): :math:`\frac{d}{dt}E[V] \le -\rho E[V] + c_1` (discrete time:
        :math:`E V_{k+1} \le (1-\rho) E V_k + c_1`).
    exact : float
        The exact stationary :math:`E|x|^2` (trace of :func:`mjls.steady_state_moment`);
        nan if it cannot be computed (a chain whose stationary distribution is not
        determined to working accuracy), which leaves the certificate valid.
    conservatism : float
        ``bound / exact`` (``inf`` if the loop has no noise but ``c1 > 0``).
    abscissa : float
        Exact mean-square test (:func:`mjls.ms_stability`): the spectral abscissa of the
        second-moment operator (discrete time: the log of its spectral radius), < 0.
    objective : str
        How ``P`` was chosen (see :func:`ubs_analysis`); ``'synthesis'`` when ``P`` is
        :math:`S^{-1}` of a synthesis.
    margin : float
        The strictness margin used.
    status, solver : str
        Solver status (always ``'optimal'``) and solver name.
    solve_time : float
        Wall-clock seconds spent in ``problem.solve`` (compilation included).
    verified : bool
        Always True: a certificate that fails the floating-point check is never returned.
    dt : float or True
        The loop's time domain: 0 for continuous time, else its sample period.

    Examples
    --------
    One mode, :math:`dx = -x\,dt + 0.5\,dw`: the stationary :math:`E x^2 = 0.125` and
    Proposition 1 is exact for a scalar mode.

    >>> import mjls
    >>> cl = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], process_noise=0.5)
    >>> cert = mjls.ubs_analysis(cl)
    >>> print(f"bound {cert.bound:.4f}, exact {cert.exact:.4f}, rate {cert.rate:.3f}")
    bound 0.1250, exact 0.1250, rate 2.000
    """

    P: list
    gamma1: float
    gamma2: float
    gamma3: float
    c1: float
    bound: float
    rate: float
    decay_rate: float
    exact: float
    conservatism: float
    abscissa: float
    objective: str
    margin: float
    status: str
    solver: str
    solve_time: float
    verified: bool = True
    dt: float = 0.0

    def transient_bound(self, x0: Any, t: Any = None,
                        initial_mode: int | None = None) -> float | np.ndarray:
        r"""Bound on :math:`E|x(t)|^2` from the initial state (Remark 3).

        With :math:`V_0 = x_0^T P_{r_0} x_0` (the largest over the modes when the
        initial mode is not given; never more than :math:`\gamma_3 |x_0|^2`) and
        :math:`\rho` = ``decay_rate``, the comparison lemma applied to
        :math:`\frac{d}{dt}E[V] \le -\rho E[V] + c_1` gives

        .. math::

            E|x(t)|^2 \le \frac{e^{-\rho t} V_0 + (1 - e^{-\rho t})\, c_1/\rho}{\gamma_2}
            \le \max\Big(\frac{V_0}{\gamma_2}, \frac{c_1}{\rho \gamma_2}\Big),

        and the right-hand maximum, with :math:`\gamma_1/\gamma_3` in place of
        :math:`\rho`, is Remark 3's bound over all time.  In discrete time
        :math:`e^{-\rho t}` becomes :math:`(1-\rho)^k` after :math:`k = t/dt` steps (as
        for :func:`mjls.moment_response`, ``t`` holds multiples of ``dt``, or sample
        indices when ``dt`` is True).  Valid for ``d = 0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        t : array_like, optional
            Times (>= 0; discrete time: multiples of ``dt``).  If omitted, return
            Remark 3's bound over all time.
        initial_mode : int, optional
            Known initial mode.

        Returns
        -------
        float or ndarray
            The bound over all time (``t`` omitted), or one bound per time.

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]],
        ...                             process_noise=0.5)
        >>> cert = mjls.ubs_analysis(sys)
        >>> float(cert.transient_bound([2.0])) >= 4.0
        True
        """
        n = self.P[0].shape[0]
        x0 = as_vector(x0, "x0", n)
        P = np.stack(self.P)
        if initial_mode is None:
            V0 = float(np.max(np.einsum("a,iab,b->i", x0, P, x0)))
        else:
            V0 = float(x0 @ P[check_mode(initial_mode, len(self.P), "initial_mode")] @ x0)
        if t is None:
            return max(V0 / self.gamma2, self.bound)
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise ValueError("t must hold finite times >= 0")
        rho = self.decay_rate
        if self.dt:
            steps = t if self.dt is True else t / float(self.dt)
            decay = (1.0 - rho) ** steps
        else:
            decay = np.exp(-rho * t)
        return (decay * V0 + (1 - decay) * self.c1 / rho) / self.gamma2

    def _rows(self) -> list[_report.Row]:
        P = np.stack(self.P)
        return [
            ("bound", _report.num(self.bound), "limsup E|x|^2 <= gamma3 c1 / (gamma1 gamma2)"),
            ("exact", _report.num(self.exact), "stationary E|x|^2"),
            ("conservatism", _report.num(self.conservatism), "bound / exact"),
            ("gamma1, gamma2, gamma3", _report.nums((self.gamma1, self.gamma2, self.gamma3)),
             ""),
            ("c1", _report.num(self.c1), "noise term"),
            ("rate", _report.num(self.rate), "gamma1 / gamma3, Remark 2"
             + (", per step" if self.dt else "")),
            ("decay_rate", _report.num(self.decay_rate), "largest rho with Qcal_i <= -rho P_i"),
            ("abscissa", _report.num(self.abscissa), "exact mean-square test, < 0"),
            ("P", f"{P.shape[0]} x ({P.shape[1]}, {P.shape[2]}) matrices",
             "Lyapunov matrices P_i"),
        ]

    def _title(self) -> str:
        domain = "discrete" if self.dt else "continuous"
        return (f"UBSCertificate (Proposition 1, {domain} time, objective "
                f"{self.objective!r}): verified; {self.solver} {self.status}, "
                f"{self.solve_time:.3g} s")


def make_certificate(cl: MarkovJumpSystem, P: np.ndarray, *, objective: str, margin: float,
                     status: str, solver: str, solve_time: float,
                     what: str = "Proposition 1 certificate",
                     verdict: StabilityResult | None = None,
                     checked: tuple[np.ndarray, float] | None = None) -> UBSCertificate:
    """Verify P for the loop cl in floating point and compute the Proposition 1 figures.

    ``verdict`` is the loop's exact stability result and ``checked`` the (Qcal, decay
    rate) of a :func:`check_certificate` that already passed for ``P`` at
    ``cl.generator``, if the caller has them.
    """
    checks = Checks()
    P = sym(np.asarray(P, dtype=float))
    discrete = cl.isdtime()
    if checked is None:
        Qcal, rho = check_certificate(checks, cl.stacked.A, P, cl.generator, "", discrete)
    else:
        Qcal, rho = checked
    verdict = ms_stability(cl) if verdict is None else verdict
    if not verdict.stable:
        raise _unstable(what, status, verdict)
    checks.raise_if_failed(what, status, solver)
    eigP = np.linalg.eigvalsh(P)
    gamma1 = float(-max(np.linalg.eigvalsh(Qi)[-1] for Qi in Qcal))
    gamma2, gamma3 = float(eigP[:, 0].min()), float(eigP[:, -1].max())
    c1 = noise_term(cl.stacked.process_noise, P, cl.generator, discrete)
    bound = gamma3 * c1 / (gamma1 * gamma2)
    # The loop is mean-square stable (checked above), so the stationary moment exists.
    exact = stationary_mean_square(cl)
    return UBSCertificate(
        P=[readonly(Pi) for Pi in P], gamma1=gamma1, gamma2=gamma2, gamma3=gamma3, c1=c1,
        bound=bound, rate=gamma1 / gamma3, decay_rate=rho, exact=exact,
        conservatism=conservatism(bound, exact), abscissa=verdict.abscissa,
        objective=objective, margin=margin, status=status, solver=solver,
        solve_time=solve_time, dt=cl.dt,
    )


def _verdict_text(verdict: StabilityResult) -> str:
    certified = "" if verdict.certified else ", not certified"
    return (f"the exact test gives abscissa {verdict.abscissa:.4g} (mean-square "
            f"{'stable' if verdict.stable else 'unstable'}{certified})")


def _unstable(what: str, status: str, verdict: StabilityResult) -> InfeasibleError:
    """The proof that no certificate exists: the loop is not mean-square stable."""
    return InfeasibleError(
        f"{what}: no Proposition 1 certificate exists: {_verdict_text(verdict)}, and the "
        f"coupled Lyapunov inequalities hold only for a mean-square stable loop",
        status=status, margin=-verdict.abscissa)


def _judge_first(status: str, verdict: StabilityResult, what: str, solver: str,
                 crash: SolverError | None) -> None:
    """The status policy for the first solve, with the exact test as the arbiter.

    The LMI is feasible exactly when the loop is mean-square stable, so a certified
    verdict decides: unstable is a proof that no certificate exists, whatever the solver
    said; stable makes every failure numerical.  An uncertified verdict leaves the
    solver's own proof of infeasibility, which shows only that this test cannot certify
    the loop.
    """
    if status == "optimal":
        return
    if not verdict.stable and verdict.certified:
        raise _unstable(what, status, verdict)
    if crash is not None:
        raise crash
    if verdict.certified:
        judge(status, what, solver, feasible=f"{_verdict_text(verdict)}, so a certificate "
              "exists in exact arithmetic: the problem is too badly conditioned for this "
              "solver")
    if status in PROVEN_STATUSES:
        raise InfeasibleError(
            f"{what}: solver {solver} shows the LMI infeasible (status {status!r}): "
            f"Proposition 1 cannot certify this loop; {_verdict_text(verdict)}",
            status=status)
    judge(status, what, solver)


def _bound_of(cl: MarkovJumpSystem, P: np.ndarray) -> float:
    """Eq. 16 for a candidate P (inf unless P > 0 and Qcal < 0)."""
    P = sym(P)
    eigP = np.linalg.eigvalsh(P)
    if eigP[:, 0].min() <= 0:
        return np.inf
    discrete = cl.isdtime()
    Qcal, _ = coupled_lyapunov(cl.stacked.A, P, cl.generator, discrete)
    gamma1 = -max(np.linalg.eigvalsh(Qi)[-1] for Qi in Qcal)
    if gamma1 <= 0:
        return np.inf
    c1 = noise_term(cl.stacked.process_noise, P, cl.generator, discrete)
    return float(eigP[:, -1].max() * c1 / (gamma1 * eigP[:, 0].min()))


def _lyapunov_lmis(cp, cl: MarkovJumpSystem, P: list, margin: float) -> list:
    """Qcal_i <= -margin I in cvxpy, continuous or discrete time."""
    A, Q, N = cl.stacked.A, cl.generator, cl.nmodes
    eye = np.eye(cl.nstates)
    out = []
    for i in range(N):
        mix = sum(Q[i, j] * P[j] for j in range(N) if Q[i, j] != 0)
        if cl.isdtime():
            Qi = A[i].T @ mix @ A[i] - P[i]
        else:
            Qi = A[i].T @ P[i] + P[i] @ A[i] + mix
        out.append(Qi << -margin * eye)
    return out


def _noise_weights(cp, cl: MarkovJumpSystem, P: list) -> list:
    """The cvxpy expression of tr(W_i^T Pi_i W_i) for each mode (affine in P)."""
    G = cl.stacked.process_noise
    noise = G @ np.swapaxes(G, 1, 2)
    if cl.isdtime():
        Q = cl.generator
        weights = [sum(Q[i, j] * P[j] for j in range(cl.nmodes) if Q[i, j] != 0)
                   for i in range(cl.nmodes)]
    else:
        weights = P
    return [cp.sum(cp.multiply(noise[i], weights[i])) for i in range(cl.nmodes)]


def _kappa_search(evaluate: Callable[[float], float], log_kappa0: float) -> None:
    """Minimise evaluate(log kappa) for kappa >= 1: log grid, then a bounded Brent step."""
    top = log_kappa0 + math.log(100.0)
    for _ in range(3):
        grid = np.linspace(0.0, top, 9)
        values = [evaluate(s) for s in grid]
        best = int(np.argmin(values))
        if best < len(grid) - 1 or not np.isfinite(values[best]):
            break
        top += math.log(100.0)
    if not np.isfinite(values[best]):
        return
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    # an infeasible kappa evaluates to inf, which Brent's step handles (and warns about)
    with np.errstate(invalid="ignore", over="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        scipy.optimize.minimize_scalar(evaluate, bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-2})


def _bound_search(cp, cl, margin, solver, solver_options, what, first: np.ndarray,
                  candidates: list) -> float:
    """The 'bound' objective: min c1 at condition number kappa, searched over kappa."""
    N, n, eye = cl.nmodes, cl.nstates, np.eye(cl.nstates)
    kappa = cp.Parameter(pos=True, name="kappa")
    P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
    lam, c = cp.Variable(nonneg=True, name="lambda"), cp.Variable(name="c1")
    noise = _noise_weights(cp, cl, P)
    search = cp.Problem(cp.Minimize(c), _lyapunov_lmis(cp, cl, P, margin) + [
        con for i in range(N)
        for con in (P[i] >> lam * eye, P[i] << kappa * lam * eye, noise[i] <= c)])
    elapsed = 0.0

    def evaluate(log_kappa: float) -> float:
        nonlocal elapsed
        kappa.value = math.exp(log_kappa)
        try:
            s, dt_ = run(search, solver, solver_options, what, cp)
        except SolverError:
            # a kappa too small is infeasible; the search only needs its value to be inf
            return np.inf
        elapsed += dt_
        if s != "optimal":
            return np.inf
        Pv = np.stack([Pi.value for Pi in P])
        b = _bound_of(cl, Pv)
        candidates.append((b, Pv))
        return b

    eig0 = np.linalg.eigvalsh(first)
    kappa0 = eig0[:, -1].max() / eig0[:, 0].min() if np.isfinite(candidates[0][0]) else 1.0
    _kappa_search(evaluate, math.log(max(kappa0, 1.0)))
    return elapsed


def ubs_analysis(
    cl: MarkovJumpSystem,
    *,
    solver: str | None = None,
    margin: float = ANALYSIS_MARGIN,
    objective: str = "bound",
    solver_options: dict | None = None,
) -> UBSCertificate:
    r"""Certify mean-square ultimate boundedness of a closed loop (Proposition 1).

    Finds :math:`P_i > 0` with :math:`\mathcal{Q}_i < 0` (paper eq. 8; in discrete time
    :math:`A_i^T \mathcal{E}_i(P) A_i - P_i < 0`, module docstring) for the loop's
    matrices and generator (transition matrix when ``cl.dt > 0``), verifies it in floating
    point and returns the paper's figures (eq. 16, Remarks 2 and 3) next to the exact
    stationary moment.  Inputs are taken as zero, so pass a closed loop
    (:meth:`MarkovJumpSystem.feedback`); its process noise, which includes
    :math:`B_i K_i D_i`, is the :math:`W_i` of the paper.

    The LMI is homogeneous in :math:`P`, so it is normalised by
    :math:`\mathcal{Q}_i \le -\text{margin}\cdot I`; the bound (eq. 16) does not depend
    on the scale of :math:`P`.  Which certificate is returned:

    * ``objective='gamma3'``: minimise :math:`\gamma_3` subject to :math:`P_i \ge I` and
      :math:`\mathcal{Q}_i \le -\text{margin}\, I` (one solve; the bound then depends on
      ``margin``).
    * ``objective='bound'`` (default): minimise eq. 16 itself.  For a fixed condition
      number :math:`\kappa`, minimising :math:`c_1` subject to
      :math:`\lambda I \le P_i \le \kappa \lambda I` and
      :math:`\mathcal{Q}_i \le -\text{margin}\, I` is an SDP whose value :math:`f(\kappa)`
      gives :math:`\text{bound} \le \kappa f(\kappa)/\text{margin}`, with equality at the
      optimum; :math:`\kappa` is searched on a logarithmic grid and refined by a bounded
      scalar minimisation, re-solving one parametrised problem.  The result is never
      worse than ``'gamma3'``.

    Parameters
    ----------
    cl : MarkovJumpSystem
        A closed loop, continuous or discrete time.
    solver : str, optional
        Any installed cvxpy solver that handles semidefinite constraints (case
        insensitive), e.g. ``'CLARABEL'`` (default; ``'SCS'`` if Clarabel is missing),
        ``'SCS'``, ``'MOSEK'``.
    margin : float
        Normalisation of the strict inequality, :math:`\mathcal{Q}_i \le -\text{margin}\,I`
        (default ``ANALYSIS_MARGIN`` = 1).  By homogeneity any positive value gives the
        same feasibility verdict.
    objective : {'bound', 'gamma3'}
        Which certificate to return (above).
    solver_options : dict, optional
        Keyword arguments passed to ``cvxpy.Problem.solve``.

    Returns
    -------
    UBSCertificate

    Raises
    ------
    mjls.InfeasibleError
        If no certificate exists: the exact test (:func:`mjls.ms_stability`) shows the
        loop not mean-square stable (the inequalities are necessary for mean-square
        stability), whatever the solver reports; or, when that test is not certified,
        the solver shows the LMI infeasible (status ``'infeasible'``), which proves only
        that Proposition 1 cannot certify the loop.
    mjls.SolverError
        If the loop is mean-square stable (so a certificate exists) and the solver crashes,
        ends with a status other than ``'optimal'``, or returns a point that fails the
        floating-point verification: a numerical failure; try another solver
        (``solver='SCS'``) or better-scaled data.
    ValueError
        On bad arguments.
    ImportError
        If cvxpy is not installed.

    Examples
    --------
    The ACC loop of the paper with its PGC gains:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> cert = mjls.ubs_analysis(sys.feedback([[[0, -2.52]], [[-2.61, -1.76]]]))
    >>> cert.bound >= cert.exact
    True
    >>> print(f"exact {cert.exact:.4f}")
    exact 0.5455

    In discrete time, one mode :math:`x_{k+1} = 0.5 x_k + w_k`: the stationary
    :math:`E x^2 = 1/(1 - 0.25)` and the scalar certificate is exact again.

    >>> dcl = mjls.MarkovJumpSystem(0.5, 1.0, 1.0, [[1.0]], process_noise=1.0, dt=True)
    >>> cert = mjls.ubs_analysis(dcl)
    >>> print(f"bound {cert.bound:.4f}, exact {cert.exact:.4f}")
    bound 1.3333, exact 1.3333
    """
    cp = require_cvxpy("ubs_analysis")
    cl = check_system(cl, "cl")
    margin = check_positive(margin, "margin")
    if objective not in _OBJECTIVES:
        raise ValueError(f"objective must be one of {_OBJECTIVES}, got {objective!r}")
    solver = resolve_solver(cp, solver)
    N, n, eye = cl.nmodes, cl.nstates, np.eye(cl.nstates)
    what = "Proposition 1 (ubs_analysis)"
    P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
    t = cp.Variable(name="gamma3")
    problem = cp.Problem(cp.Minimize(t), _lyapunov_lmis(cp, cl, P, margin)
                         + [c for Pi in P for c in (Pi >> eye, Pi << t * eye)])
    crash = None
    try:
        status, elapsed = run(problem, solver, solver_options, what, cp)
    except SolverError as exc:
        crash, status, elapsed = exc, exc.status, 0.0
    verdict = ms_stability(cl)
    _judge_first(status, verdict, what, solver, crash)
    first = np.stack([Pi.value for Pi in P])
    candidates = [(_bound_of(cl, first), first)]
    if objective == "bound" and np.any(cl.stacked.process_noise):
        elapsed += _bound_search(cp, cl, margin, solver, solver_options, what, first,
                                 candidates)
    candidates.sort(key=lambda item: item[0])
    first_error = None
    for _, Pv in candidates:
        try:
            return make_certificate(cl, Pv, objective=objective, margin=margin,
                                    status=status, solver=solver, solve_time=elapsed,
                                    what=what, verdict=verdict)
        except SolverError as exc:
            first_error = first_error or exc
    raise first_error

