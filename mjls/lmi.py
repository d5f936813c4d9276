r"""LMI analysis and synthesis: Propositions 1, 2 and 3 of the source paper, verified.

All three results rest on the stochastic Lyapunov function :math:`V(x, i) = x^T P_i x`
of a continuous-time Markov jump linear system in closed loop,
:math:`dx = A_{cl,i} x\,dt + W_i\,dw` with :math:`A_{cl,i} = A_i + B_i K_i C_i` and
:math:`W_i = B_i K_i D_i` (plus any process noise :math:`G_i`).  Its generator is
:math:`\mathcal{L}V = x^T \mathcal{Q}_i x + \operatorname{tr}(W_i^T P_i W_i)` with

.. math::

    \mathcal{Q}_i = A_{cl,i}^T P_i + P_i A_{cl,i} + \textstyle\sum_j q_{ij} P_j .

**Proposition 1** (paper eq. 8, :func:`ubs_analysis`).  If :math:`P_i > 0` and
:math:`\mathcal{Q}_i < 0` for every mode, the loop is mean-square ultimately bounded:
with :math:`\gamma_1 = -\max_i \lambda_{\max}(\mathcal{Q}_i)`,
:math:`\gamma_2 = \min_i \lambda_{\min}(P_i)`, :math:`\gamma_3 = \max_i \lambda_{\max}(P_i)`
and :math:`c_1 = \max_i \operatorname{tr}(W_i^T P_i W_i)`,

.. math::

    \limsup_{t\to\infty} E|x(t)|^2 \le \frac{\gamma_3 c_1}{\gamma_1 \gamma_2}
    \quad\text{(eq. 16)},

:math:`E[V]` converges at a rate of at least :math:`\gamma_1/\gamma_3` (Remark 2), and
:math:`E|x(t)|^2 \le \max(V(x_0)/\gamma_2, \gamma_3 c_1 / (\gamma_1\gamma_2))` for all
time (Remark 3).  For a continuous-time MJLS the coupled Lyapunov inequalities are also
*necessary* for mean-square stability (Costa, Fragoso and Todorov 2013, ch. 3), so the LMI
is feasible exactly when :func:`mjls.ms_stability` says stable; only the bound is
conservative.

**Proposition 2** (eqs. 23-24, :func:`ssc_synthesis`).  With :math:`S_i = P_i^{-1}`,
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
so this module reports it as the paper's number and adds the bound that the synthesis
does prove: :math:`\mathcal{Q}_i \le -\bar\gamma_1 P_i` gives
:math:`\frac{d}{dt}E[V] \le -\bar\gamma_1 E[V] + c_1`, hence

.. math::

    \limsup_{t\to\infty} E|x(t)|^2 \le \frac{c_1}{\bar\gamma_1 \min_i \lambda_{\min}(P_i)}

with :math:`c_1` evaluated on the recovered gains.  Next to both, every result carries
the exact stationary :math:`E|x|^2` of the loop (:func:`mjls.steady_state_moment`) and
their ratio, so the conservatism of the guarantee is visible at once.

**Normalisation and strictness.**  The LMIs of Propositions 1 and 2 are homogeneous: a
certificate scaled by any positive number is again one.  A solver can therefore answer
"optimal" with every variable near its tolerance and the inequality not really strict.
The scale is fixed explicitly (Proposition 1: :math:`P_i \ge I`; Proposition 2:
:math:`S_i \ge I`; Proposition 3: the design bounds on :math:`S_i`) and every strict
inequality :math:`X < 0` is imposed as :math:`X \le -\text{margin}\cdot s\, I` with
``margin`` a named argument and :math:`s` the lower bound imposed on :math:`S_i`.

**Verification.**  A solver's "optimal" is not a proof.  After every solve the result is
re-checked in floating point: the eigenvalues of :math:`P_i` or :math:`S_i, Y_i`, of the
LMI blocks and of :math:`\mathcal{Q}_i` on the *recovered* gains (each with the relative
tolerance ``EIG_RTOL``), the residual of :math:`C_i S_i = Y_i C_i` (``STRUCT_RTOL``), the
design bounds of problem 39 (``FEAS_RTOL``) and the exact mean-square test.  Any failure,
or a solver status other than optimal, raises :class:`mjls.InfeasibleError` with the
status and the worst violated margin; gains are never returned unverified.

**Robust synthesis.**  ``generators=`` imposes the synthesis LMIs at several generators
with common :math:`S, Y, F`.  For fixed :math:`(S, F, Y)` the left side of eq. 23 is
affine in the rates :math:`q_{ij}` (they enter as :math:`q_{ii} S_i + \sum_{j\ne i} q_{ij}
S_i S_j^{-1} S_i`), and so is :math:`\mathcal{Q}_i` for fixed :math:`P`.  A convex
combination of generators that satisfy the inequality therefore satisfies it too: the
vertex LMIs certify the whole polytope, with the common Lyapunov function
:math:`x^T S_i^{-1} x`.

Only continuous time (``dt = 0``) is covered, as in the paper.  cvxpy is imported when one
of these functions is called, not by ``import mjls``.
"""

from __future__ import annotations

import html
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
import scipy.optimize

from ._linalg import readonly, sym
from ._sdp import (
    EIG_RTOL,
    Checks,
    definite_slack,
    norm2,
    require_cvxpy,
    require_optimal,
    resolve_solver,
    solve,
)
from ._validation import as_vector, check_generator, check_mode, check_positive
from .exceptions import InfeasibleError
from .model import MarkovJumpSystem
from .moments import StabilityResult, _solve_stationary, ms_stability

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "PGCSweep",
    "SynthesisResult",
    "UBSCertificate",
    "pgc_sweep",
    "pgc_synthesis",
    "ssc_synthesis",
    "ubs_analysis",
]

#: Default ``margin`` of :func:`ubs_analysis`: :math:`\mathcal{Q}_i \le -I` with
#: :math:`P_i \ge I` (any positive value gives the same feasibility verdict).
ANALYSIS_MARGIN = 1.0

#: Default ``margin`` of :func:`ssc_synthesis`: the LMI blocks are imposed as
#: :math:`\le -\text{margin}\cdot I` with :math:`S_i \ge I`.
SSC_MARGIN = 1e-3

#: Default ``margin`` of :func:`pgc_synthesis` and :func:`pgc_sweep`: the LMI blocks are
#: imposed as :math:`\le -\text{margin}\,\bar\gamma_3^{-1} I`.  Strictness itself comes
#: from :math:`\bar\gamma_1 > 0`; the margin keeps the decay-rate claim clear of the
#: solver's tolerance.
PGC_MARGIN = 1e-6

#: Relative tolerance on the non-strict design constraints of problem 39 (eigenvalue bounds
#: on S_i and the decay rate gamma1_bar) as returned by the solver.
FEAS_RTOL = 1e-6

#: Largest accepted relative residual of C_i S_i = Y_i C_i.
STRUCT_RTOL = 1e-6

_OBJECTIVES = ("bound", "gamma3")


def _check_continuous(sys: Any, name: str) -> MarkovJumpSystem:
    if not isinstance(sys, MarkovJumpSystem):
        raise ValueError(f"{name} must be a MarkovJumpSystem, got {type(sys).__name__}")
    if not sys.isctime():
        raise ValueError(
            f"{name} must be a continuous-time system (dt = 0): Propositions 1-3 are "
            f"stated for a generator, got dt = {sys.dt}"
        )
    return sys


def _check_vertices(sys: MarkovJumpSystem, generators: Any) -> np.ndarray:
    """The generators at which the LMIs are imposed: sys.generator first, then the others."""
    vertices = [sys.generator]
    if generators is not None:
        if isinstance(generators, np.ndarray) and generators.ndim == 3:
            items = list(generators)
        elif isinstance(generators, (list, tuple)):
            items = list(generators)
        else:
            raise ValueError(
                "generators must be a sequence of (N, N) generators (the vertices of a "
                f"polytope), got {type(generators).__name__}"
            )
        if not items:
            raise ValueError("generators must contain at least one generator, got none")
        N = sys.nmodes
        for k, item in enumerate(items):
            Q = check_generator(item, f"generators[{k}]")
            if Q.shape != (N, N):
                raise ValueError(
                    f"generators[{k}] must have shape ({N}, {N}) like sys.generator, "
                    f"got shape {Q.shape}"
                )
            if not any(np.array_equal(Q, V) for V in vertices):
                vertices.append(Q)
    return np.stack(vertices)


def _check_margin(margin: Any) -> float:
    return check_positive(margin, "margin")


# -- plumbing (verification and solving live in mjls._sdp) ---------------------------------
def _conservatism(bound: float, exact: float) -> float:
    if exact > 0:
        return bound / exact
    return 1.0 if bound == 0 else np.inf


def _fmt_matrix(M: np.ndarray) -> str:
    with np.printoptions(precision=4, suppress=True):
        return str(np.asarray(M))


def _html_matrix(M: np.ndarray) -> str:
    rows = "".join("<tr>" + "".join(f"<td>{v:.4g}</td>" for v in row) + "</tr>"
                   for row in np.atleast_2d(M))
    return f"<table style='display:inline-table'>{rows}</table>"


# -- the coupled Lyapunov expression (Proposition 1) ------------------------------------------
def _lyapunov(Acl: np.ndarray, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stack of Qcal_i = Acl_i^T P_i + P_i Acl_i + sum_j q_ij P_j and the size of its terms."""
    AP = np.swapaxes(Acl, 1, 2) @ P
    Qcal = sym(AP + np.swapaxes(AP, 1, 2) + np.einsum("ij,jab->iab", Q, P))
    norms_P = np.array([norm2(Pi) for Pi in P])
    scale = np.array([2 * norm2(AP[i]) + np.abs(Q[i]) @ norms_P for i in range(len(P))])
    return Qcal, scale


def _decay_rate(Qcal: np.ndarray, P: np.ndarray) -> float:
    """Largest rho with Qcal_i <= -rho P_i for every i (so d/dt E[V] <= -rho E[V] + c1)."""
    return float(min(scipy.linalg.eigh(-Qcal[i], P[i], eigvals_only=True)[0]
                     for i in range(len(P))))


def _check_certificate(checks: Checks, Acl: np.ndarray, P: np.ndarray, Q: np.ndarray,
                       label: str) -> tuple[np.ndarray, float]:
    """Record P_i > 0 and Qcal_i < 0; return Qcal and the decay rate (nan if P is not > 0)."""
    positive = True
    for i, Pi in enumerate(P):
        slack, tol = definite_slack(Pi, negative=False)
        checks.require(f"P[{i}] > 0", slack, tol)
        positive &= slack > tol
    Qcal, scale = _lyapunov(Acl, P, Q)
    for i in range(len(P)):
        slack = -np.linalg.eigvalsh(Qcal[i])[-1]
        checks.require(f"Qcal[{i}] < 0{label}", slack, EIG_RTOL * scale[i])
    return Qcal, (_decay_rate(Qcal, P) if positive else np.nan)


# -- Proposition 1 ------------------------------------------------------------------------------
@dataclass(frozen=True, repr=False)
class UBSCertificate:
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
        :math:`\max_i \operatorname{tr}(W_i^T P_i W_i)`, the noise term.
    bound : float
        Paper eq. 16: :math:`\limsup E|x|^2 \le \gamma_3 c_1 / (\gamma_1 \gamma_2)`.
    rate : float
        :math:`\gamma_1/\gamma_3`, the guaranteed convergence rate of :math:`E[V]`
        (Remark 2).
    decay_rate : float
        The largest :math:`\rho` with :math:`\mathcal{Q}_i \le -\rho P_i` (at least
        ``rate``): :math:`\frac{d}{dt}E[V] \le -\rho E[V] + c_1`.
    exact : float
        The exact stationary :math:`E|x|^2` (trace of :func:`mjls.steady_state_moment`).
    conservatism : float
        ``bound / exact`` (``inf`` if the loop has no noise but ``c1 > 0``).
    abscissa : float
        Spectral abscissa of the second-moment operator (exact mean-square test, < 0).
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
        :math:`\rho`, is Remark 3's bound over all time.  Valid for ``d = 0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        t : array_like, optional
            Times (>= 0).  If omitted, return Remark 3's bound over all time.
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
        decay = np.exp(-rho * t)
        return (decay * V0 + (1 - decay) * self.c1 / rho) / self.gamma2

    def _rows(self) -> list[tuple[str, str]]:
        return [
            ("gamma1, gamma2, gamma3", f"{self.gamma1:.4g}, {self.gamma2:.4g}, {self.gamma3:.4g}"),
            ("c1", f"{self.c1:.4g}"),
            ("bound (eq. 16)", f"{self.bound:.4g}"),
            ("exact stationary E|x|^2", f"{self.exact:.4g}"),
            ("conservatism (bound / exact)", f"{self.conservatism:.3g}"),
            ("rate gamma1/gamma3 (Remark 2)", f"{self.rate:.4g}"),
            ("decay rate of E[V]", f"{self.decay_rate:.4g}"),
            ("exact MS abscissa", f"{self.abscissa:.4g}"),
        ]

    def _title(self) -> str:
        return (f"UBSCertificate (Proposition 1): verified, objective {self.objective!r}, "
                f"solver {self.solver} status {self.status}, {self.solve_time:.3g} s")

    def __repr__(self) -> str:
        lines = [self._title()] + [f"  {k}: {v}" for k, v in self._rows()]
        for i, Pi in enumerate(self.P):
            lines.append(f"  P[{i}] =")
            lines += ["    " + row for row in _fmt_matrix(Pi).splitlines()]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v}</td></tr>"
                       for k, v in self._rows())
        mats = " ".join(f"P<sub>{i}</sub> = {_html_matrix(Pi)}" for i, Pi in enumerate(self.P))
        return (f"<div><p><b>{html.escape(self._title())}</b></p><table>{rows}</table>"
                f"<p>{mats}</p></div>")


def _make_certificate(cl: MarkovJumpSystem, P: np.ndarray, *, objective: str, margin: float,
                      status: str, solver: str, solve_time: float,
                      what: str = "Proposition 1 certificate",
                      verdict: StabilityResult | None = None) -> UBSCertificate:
    """Verify P for the loop cl in floating point and compute the Proposition 1 figures.

    ``verdict`` is the loop's exact stability result if it has been computed already.
    """
    checks = Checks()
    P = sym(np.asarray(P, dtype=float))
    Qcal, rho = _check_certificate(checks, cl._A, P, cl.generator, "")
    verdict = ms_stability(cl) if verdict is None else verdict
    checks.require("exact mean-square test (abscissa < 0)", -verdict.abscissa)
    checks.raise_if_failed(what, status)
    eigP = np.linalg.eigvalsh(P)
    gamma1 = float(-max(np.linalg.eigvalsh(Qi)[-1] for Qi in Qcal))
    gamma2, gamma3 = float(eigP[:, 0].min()), float(eigP[:, -1].max())
    W = cl._G
    c1 = float(np.max(np.einsum("iak,iab,ibk->i", W, P, W)))
    bound = gamma3 * c1 / (gamma1 * gamma2)
    # The loop is mean-square stable (checked above), so the stationary moment exists.
    exact = float(np.trace(_solve_stationary(cl, cl.stationary_distribution()).sum(axis=0)))
    return UBSCertificate(
        P=[readonly(Pi) for Pi in P], gamma1=gamma1, gamma2=gamma2, gamma3=gamma3, c1=c1,
        bound=bound, rate=gamma1 / gamma3, decay_rate=rho, exact=exact,
        conservatism=_conservatism(bound, exact), abscissa=verdict.abscissa,
        objective=objective, margin=margin, status=status, solver=solver,
        solve_time=solve_time,
    )


def _bound_of(cl: MarkovJumpSystem, P: np.ndarray) -> float:
    """Eq. 16 for a candidate P (inf unless P > 0 and Qcal < 0)."""
    P = sym(P)
    if np.linalg.eigvalsh(P)[:, 0].min() <= 0:
        return np.inf
    Qcal, _ = _lyapunov(cl._A, P, cl.generator)
    gamma1 = -max(np.linalg.eigvalsh(Qi)[-1] for Qi in Qcal)
    if gamma1 <= 0:
        return np.inf
    eigP = np.linalg.eigvalsh(P)
    c1 = np.max(np.einsum("iak,iab,ibk->i", cl._G, P, cl._G))
    return float(eigP[:, -1].max() * c1 / (gamma1 * eigP[:, 0].min()))


def ubs_analysis(
    cl: MarkovJumpSystem,
    *,
    solver: str | None = None,
    margin: float = ANALYSIS_MARGIN,
    objective: str = "bound",
    solver_options: dict | None = None,
) -> UBSCertificate:
    r"""Certify mean-square ultimate boundedness of a closed loop (Proposition 1, eq. 8).

    Finds :math:`P_i > 0` with :math:`\mathcal{Q}_i < 0` for the loop's matrices and
    generator, verifies it in floating point and returns the paper's figures (eq. 16,
    Remarks 2 and 3) next to the exact stationary moment.  Inputs are taken as zero, so
    pass a closed loop (:meth:`MarkovJumpSystem.feedback`); its process noise, which
    includes :math:`B_i K_i D_i`, is the :math:`W_i` of the paper.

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
        A continuous-time loop.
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
        If no certificate is found or the one found fails verification (for instance the
        loop is not mean-square stable).
    ValueError
        On bad arguments or a discrete-time loop.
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
    >>> cert.verified, cert.bound >= cert.exact
    (True, True)
    >>> print(f"exact {cert.exact:.4f}")
    exact 0.5455
    """
    cp = require_cvxpy("ubs_analysis")
    cl = _check_continuous(cl, "cl")
    margin = _check_margin(margin)
    if objective not in _OBJECTIVES:
        raise ValueError(f"objective must be one of {_OBJECTIVES}, got {objective!r}")
    solver = resolve_solver(cp, solver)
    N, n = cl.nmodes, cl.nstates
    Acl, Q, eye = cl._A, cl.generator, np.eye(n)
    noise = cl._G @ np.swapaxes(cl._G, 1, 2)

    def lyapunov_lmis(P):
        out = []
        for i in range(N):
            Qi = Acl[i].T @ P[i] + P[i] @ Acl[i] + sum(Q[i, j] * P[j] for j in range(N))
            out.append(Qi << -margin * eye)
        return out

    what = "Proposition 1 (ubs_analysis)"
    P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
    t = cp.Variable(name="gamma3")
    problem = cp.Problem(cp.Minimize(t), lyapunov_lmis(P)
                         + [c for Pi in P for c in (Pi >> eye, Pi << t * eye)])
    status, elapsed = solve(problem, solver, solver_options, what, cp)
    verdict = ms_stability(cl)
    if status != "optimal":
        raise InfeasibleError(
            f"{what}: solver {solver} found no certificate; the exact test gives "
            f"abscissa {verdict.abscissa:.4g} (mean-square "
            f"{'stable' if verdict.stable else 'unstable'})",
            status=status, margin=-verdict.abscissa if not verdict.stable else None)
    candidates = [(_bound_of(cl, np.stack([Pi.value for Pi in P])),
                   np.stack([Pi.value for Pi in P]))]

    if objective == "bound" and np.any(noise):
        kappa = cp.Parameter(pos=True, name="kappa")
        P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
        lam, c = cp.Variable(nonneg=True, name="lambda"), cp.Variable(name="c1")
        search = cp.Problem(cp.Minimize(c), lyapunov_lmis(P) + [
            con for i in range(N) for con in (
                P[i] >> lam * eye, P[i] << kappa * lam * eye,
                cp.sum(cp.multiply(noise[i], P[i])) <= c)])

        def evaluate(log_kappa: float) -> float:
            nonlocal elapsed
            kappa.value = math.exp(log_kappa)
            try:
                s, dt_ = solve(search, solver, solver_options, what, cp)
            except InfeasibleError:
                return np.inf
            elapsed += dt_
            if s != "optimal":
                return np.inf
            Pv = np.stack([Pi.value for Pi in P])
            b = _bound_of(cl, Pv)
            candidates.append((b, Pv))
            return b

        eig0 = np.linalg.eigvalsh(candidates[0][1])
        kappa0 = eig0[:, -1].max() / eig0[:, 0].min() if np.isfinite(candidates[0][0]) else 1.0
        _kappa_search(evaluate, math.log(max(kappa0, 1.0)))

    candidates.sort(key=lambda item: item[0])
    first_error = None
    for _, Pv in candidates:
        try:
            return _make_certificate(cl, Pv, objective=objective, margin=margin,
                                     status=status, solver=solver, solve_time=elapsed,
                                     what=what, verdict=verdict)
        except InfeasibleError as exc:
            first_error = first_error or exc
    raise first_error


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
    scipy.optimize.minimize_scalar(evaluate, bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-2})


# -- Propositions 2 and 3 -----------------------------------------------------------------------
def _lmi_block(bmat, S, F, sys: MarkovJumpSystem, Q: np.ndarray, i: int, rate):
    """The block matrix of eq. 24 (rate 0) or eq. 30 (rate gamma1_bar), numpy or cvxpy."""
    A, B, C = sys._A[i], sys._B[i], sys._C[i]
    n = A.shape[0]
    H = A @ S[i] + B @ F[i] @ C
    Delta = H + H.T + (Q[i, i] + rate) * S[i]
    others = [j for j in range(len(S)) if j != i and Q[i, j] > 0]
    if not others:
        return Delta
    zero = np.zeros((n, n))
    rows = [[Delta] + [math.sqrt(Q[i, j]) * S[i] for j in others]]
    for a, j in enumerate(others):
        rows.append([math.sqrt(Q[i, j]) * S[i]]
                    + [-S[j] if b == a else zero for b in range(len(others))])
    return bmat(rows)


class _SynthesisLMI:
    """The cvxpy problem of Proposition 2 or 3 (problem 39), built once.

    PGC design values enter as cvxpy Parameters (gamma1_bar, 1/gamma3_bar, 1/gamma2_bar),
    so a sweep re-solves the same compiled problem (disciplined parametrised programming).
    """

    def __init__(self, cp, sys: MarkovJumpSystem, vertices: np.ndarray, kind: str,
                 margin: float) -> None:
        N, n, m, p = sys.nmodes, sys.nstates, sys.ninputs, sys.noutputs
        self.kind, self.sys, self.vertices, self.margin = kind, sys, vertices, margin
        self.S = [cp.Variable((n, n), symmetric=True, name=f"S{i}") for i in range(N)]
        self.Y = [cp.Variable((p, p), symmetric=True, name=f"Y{i}") for i in range(N)]
        self.F = [cp.Variable((m, p), name=f"F{i}") for i in range(N)]
        eye_n, eye_p = np.eye(n), np.eye(p)
        if kind == "pgc":
            self.gamma1 = cp.Parameter(pos=True, name="gamma1_bar")
            self.s_lo = cp.Parameter(pos=True, name="inv_gamma3_bar")
            self.s_hi = cp.Parameter(pos=True, name="inv_gamma2_bar")
            rate, lower = self.gamma1, self.s_lo
        else:
            rate, lower = 0.0, 1.0
        cons = []
        for i in range(N):
            cons += [self.S[i] >> lower * eye_n,
                     sys._C[i] @ self.S[i] == self.Y[i] @ sys._C[i]]
            # For full row rank C_i, C_i S_i = Y_i C_i already gives Y_i >= lambda_min(S_i);
            # the redundant cone would only make the dual degenerate.  Otherwise Y_i has a
            # free part (it acts on outputs that carry noise only) that needs the bound.
            if np.linalg.matrix_rank(sys._C[i]) < p:
                cons.append(self.Y[i] >> lower * eye_p)
        for i in range(N):
            # Mode i's LMI depends on row i of the generator only: impose it once per
            # distinct row (repeated identical cones make the problem dual degenerate).
            rows: list[np.ndarray] = []
            for Q in vertices:
                if any(np.array_equal(Q[i], r) for r in rows):
                    continue
                rows.append(Q[i])
                # cvxpy's PSD constraint acts on the symmetric part, which is M itself.
                M = _lmi_block(cp.bmat, self.S, self.F, sys, Q, i, rate)
                cons.append(M << -margin * lower * np.eye(M.shape[0]))
        if kind == "pgc":
            self.gamma4 = cp.Variable(nonneg=True, name="gamma4")
            cons += [S << self.s_hi * eye_n for S in self.S]
            cons += [cp.norm(sys._B[i] @ self.F[i] @ sys._D[i], "fro") <= self.gamma4
                     for i in range(N) if sys._D.shape[2]]
            objective = self.gamma4
        else:
            # Any strictly feasible point scales into S_i >= I; among those, take the one
            # with the smallest max(lambda_max(S_i), ||F_i||_F): a well-conditioned P and
            # no arbitrary growth of F in directions the LMI does not see.
            t = cp.Variable(name="t")
            cons += [S << t * eye_n for S in self.S]
            cons += [cp.norm(Fi, "fro") <= t for Fi in self.F]
            objective = t
        self.problem = cp.Problem(cp.Minimize(objective), cons)

    def set_design(self, gamma1: float, gamma2: float, gamma3: float) -> None:
        self.gamma1.value, self.s_lo.value, self.s_hi.value = gamma1, 1 / gamma3, 1 / gamma2

    def values(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if any(v.value is None for v in (*self.S, *self.Y, *self.F)):
            return None
        return (np.stack([v.value for v in self.S]), np.stack([v.value for v in self.Y]),
                np.stack([v.value for v in self.F]))


@dataclass(frozen=True, repr=False)
class SynthesisResult:
    r"""Verified gains from Proposition 2 (SSC) or Proposition 3 (PGC).

    Attributes
    ----------
    method : str
        ``'SSC'`` or ``'PGC'``.
    gains : list of ndarray
        :math:`K_i = F_i Y_i^{-1}`, each (m, p), for ``u = K_i y``
        (``sys.feedback(result.gains)`` closes the loop).
    S, Y, F : list of ndarray
        The LMI variables.
    P : list of ndarray
        :math:`P_i = S_i^{-1}`, the Lyapunov matrices of the certificate.
    gamma1, gamma2, gamma3 : float or None
        PGC design values :math:`\bar\gamma_{1,2,3}` (None for SSC).
    gamma4 : float or None
        PGC: :math:`\max_i \|B_i F_i D_i\|_F` at the optimum (None for SSC).
    bound : float
        PGC: the paper's figure, eq. 41, :math:`\alpha_1 \bar\gamma_3^3 \gamma_4^*/
        \bar\gamma_1`.  SSC: eq. 16 of the certificate :math:`P = S^{-1}`.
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
        Exact mean-square abscissa of the loop with ``sys.generator`` (< 0).
    vertex_abscissae : tuple of float
        The same for every generator the LMIs were imposed at (``sys.generator`` first).
    generators : tuple of ndarray
        Those generators.
    closed_loop : MarkovJumpSystem
        ``sys.feedback(gains)``.
    margin : float
        Strictness margin used.
    status, solver : str
        Solver status (``'optimal'``) and name.
    solve_time : float
        Wall-clock seconds of ``problem.solve`` (compilation included).

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.ssc_synthesis(sys)
    >>> res.method, res.abscissa < 0, res.proven_bound >= res.exact
    ('SSC', True, True)
    >>> cl = sys.feedback(res.gains)    # u = K_i y
    """

    method: str
    gains: list
    S: list
    Y: list
    F: list
    P: list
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
    abscissa: float
    vertex_abscissae: tuple
    generators: tuple
    closed_loop: MarkovJumpSystem
    margin: float
    status: str
    solver: str
    solve_time: float
    verified: bool = field(default=True)

    def _title(self) -> str:
        prop = "Proposition 2" if self.method == "SSC" else "Proposition 3"
        robust = f", robust over {len(self.generators)} generators" \
            if len(self.generators) > 1 else ""
        return (f"{self.method} synthesis ({prop}){robust}: verified, solver {self.solver} "
                f"status {self.status}, {self.solve_time:.3g} s")

    def _rows(self) -> list[tuple[str, str]]:
        rows = []
        if self.method == "PGC":
            rows.append(("design gamma1_bar, gamma2_bar, gamma3_bar",
                         f"{self.gamma1:.4g}, {self.gamma2:.4g}, {self.gamma3:.4g} "
                         f"(alpha1 = {self.gamma3 / self.gamma2:.4g})"))
            rows.append(("gamma4*", f"{self.gamma4:.4g}"))
            rows.append(("bound, paper eq. 41", f"{self.bound:.4g}"))
        else:
            rows.append(("bound, eq. 16 of P = S^-1", f"{self.bound:.4g}"))
        rows += [
            ("proven bound c1 / (rho min lambda_min P)", f"{self.proven_bound:.4g}"),
            ("exact stationary E|x|^2", f"{self.exact:.4g}"),
            ("conservatism (proven / exact)", f"{self.conservatism:.3g}"),
            ("decay rate rho of E[V]", f"{self.decay_rate:.4g}"),
            ("exact MS abscissa", ", ".join(f"{a:.4g}" for a in self.vertex_abscissae)),
        ]
        return rows

    def _mode_names(self) -> tuple[str, ...]:
        return self.closed_loop.mode_names

    def __repr__(self) -> str:
        lines = [self._title(), "  gains (u = K_i y):"]
        for i, K in enumerate(self.gains):
            lines.append(f"    K[{i}] ({self._mode_names()[i]!r}) = "
                         + _fmt_matrix(K).replace("\n", "\n      "))
        lines += [f"  {k}: {v}" for k, v in self._rows()]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        gains = "".join(
            f"<tr><td>K<sub>{i}</sub> ({html.escape(self._mode_names()[i])})</td>"
            f"<td>{_html_matrix(K)}</td></tr>" for i, K in enumerate(self.gains))
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v}</td></tr>"
                       for k, v in self._rows())
        return (f"<div><p><b>{html.escape(self._title())}</b></p>"
                f"<table>{gains}{rows}</table></div>")


def _verify_synthesis(lmi: _SynthesisLMI, status: str, solver: str, solve_time: float,
                      design: tuple[float, float, float] | None) -> SynthesisResult:
    """Recover the gains, re-check everything in floating point, build the result."""
    method = "PGC" if lmi.kind == "pgc" else "SSC"
    what = f"{method} synthesis"
    require_optimal(status, what, solver)
    values = lmi.values()
    if values is None:
        raise InfeasibleError(f"{what}: the solver returned no values", status=status)
    S, Y, F = sym(values[0]), sym(values[1]), values[2]
    sys, vertices, N = lmi.sys, lmi.vertices, lmi.sys.nmodes
    checks = Checks()
    lower = 1.0 if design is None else 1.0 / design[2]
    for i in range(N):
        slack, tol = definite_slack(S[i], negative=False)
        checks.require(f"S[{i}] > 0", slack, tol)
        slack, tol = definite_slack(Y[i], negative=False)
        checks.require(f"Y[{i}] > 0", slack, tol)
        C = sys._C[i]
        residual = np.linalg.norm(C @ S[i] - Y[i] @ C)
        size = np.linalg.norm(C) * (np.linalg.norm(S[i]) + np.linalg.norm(Y[i]))
        checks.require(f"C[{i}] S[{i}] = Y[{i}] C[{i}]",
                       STRUCT_RTOL - (residual / size if size > 0 else 0.0))
        if design is not None:
            eig = np.linalg.eigvalsh(S[i])
            checks.require(f"lambda_min(S[{i}]) >= 1/gamma3_bar",
                           eig[0] - lower * (1 - FEAS_RTOL))
            checks.require(f"lambda_max(S[{i}]) <= 1/gamma2_bar",
                           (1 + FEAS_RTOL) / design[1] - eig[-1])
    rate = 0.0 if design is None else design[0]
    for v, Q in enumerate(vertices):
        at = f" at generator {v}" if len(vertices) > 1 else ""
        for i in range(N):
            M = _lmi_block(np.block, S, F, sys, Q, i, rate)
            slack, tol = definite_slack(M, negative=True)
            if design is None:
                checks.require(f"LMI block of mode {i}{at} < 0", slack, tol)
            else:
                # eq. 30 needs only <= 0: the decay rate gamma1_bar > 0 makes it strict.
                checks.require(f"LMI block of mode {i}{at} <= 0", slack,
                               -FEAS_RTOL * tol / EIG_RTOL)
    checks.raise_if_failed(what, status)

    gains = np.stack([np.linalg.solve(Y[i].T, F[i].T).T for i in range(N)])
    cl = sys.feedback(gains)
    P = sym(np.linalg.inv(S))
    rhos, verdicts = [], []
    for v, Q in enumerate(vertices):
        at = f" at generator {v}" if len(vertices) > 1 else ""
        _, rho = _check_certificate(checks, cl._A, P, Q, at)
        rhos.append(rho)
        if design is not None:
            checks.require(f"decay rate >= gamma1_bar{at}", rho - design[0] * (1 - FEAS_RTOL))
        verdict = ms_stability(cl.with_generator(Q))
        checks.require(f"exact mean-square test{at} (abscissa < 0)", -verdict.abscissa)
        verdicts.append(verdict)
    checks.raise_if_failed(what, status)

    certificate = _make_certificate(cl, P, objective="synthesis", margin=lmi.margin,
                                    status=status, solver=solver, solve_time=solve_time,
                                    what=f"{what}: Proposition 1 check", verdict=verdicts[0])
    abscissae = [verdict.abscissa for verdict in verdicts]
    rho = min(rhos)
    if design is not None:
        rho = min(rho, design[0])
    proven = certificate.c1 / (rho * certificate.gamma2)
    if design is not None:
        g1, g2, g3 = design
        gamma4 = float(max((np.linalg.norm(sys._B[i] @ F[i] @ sys._D[i]) for i in range(N)),
                           default=0.0))
        bound = (g3 / g2) * g3**3 * gamma4 / g1
    else:
        g1 = g2 = g3 = gamma4 = None
        bound = certificate.bound
    return SynthesisResult(
        method=method, gains=[readonly(K) for K in gains], S=[readonly(M) for M in S],
        Y=[readonly(M) for M in Y], F=[readonly(M) for M in F],
        P=certificate.P, gamma1=g1, gamma2=g2, gamma3=g3, gamma4=gamma4, bound=bound,
        proven_bound=proven, exact=certificate.exact,
        conservatism=_conservatism(proven, certificate.exact), decay_rate=rho,
        certificate=certificate, abscissa=abscissae[0], vertex_abscissae=tuple(abscissae),
        generators=tuple(readonly(Q) for Q in vertices), closed_loop=cl,
        margin=lmi.margin, status=status, solver=solver, solve_time=solve_time,
    )


def _check_design(gamma1: Any, gamma2: Any, gamma3: Any) -> tuple[float, float, float]:
    g1 = check_positive(gamma1, "gamma1")
    g2 = check_positive(gamma2, "gamma2")
    g3 = check_positive(gamma3, "gamma3")
    if g3 < g2:
        raise ValueError(
            "gamma3 must be >= gamma2 (they bound the eigenvalues of P_i, "
            f"alpha1 = gamma3/gamma2 >= 1), got gamma2 = {g2:g}, gamma3 = {g3:g}"
        )
    return g1, g2, g3


def ssc_synthesis(
    sys: MarkovJumpSystem,
    *,
    solver: str | None = None,
    margin: float = SSC_MARGIN,
    generators: Sequence[Any] | None = None,
    solver_options: dict | None = None,
) -> SynthesisResult:
    r"""Stochastic stabilising control by LMIs (Proposition 2, eqs. 23-24).

    Solves the LMIs of eq. 24 with :math:`C_i S_i = Y_i C_i`, :math:`Y_i` symmetric
    positive definite, normalised by :math:`S_i \ge I` and :math:`Y_i \ge I`, each block
    imposed as :math:`\le -\text{margin}\cdot I`.  Among the solutions it takes the one
    minimising :math:`\max_i(\lambda_{\max}(S_i), \|F_i\|_F)` (a well-conditioned
    certificate and no arbitrary gain components), recovers
    :math:`K_i = F_i Y_i^{-1}` and verifies everything in floating point (module
    docstring).

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``, ``'SCS'`` if Clarabel is
        missing).
    margin : float
        Strictness margin of the LMI blocks relative to the normalisation
        :math:`S_i \ge I` (default ``SSC_MARGIN`` = 1e-3).  The problem is
        homogeneous, so any positive value gives the same feasibility verdict.
    generators : sequence of array_like, optional
        Further generators (vertices of a polytope of rate matrices).  The LMIs are
        imposed at ``sys.generator`` and at each of them with common :math:`S, Y, F`,
        which certifies every generator in their convex hull (module docstring).
    solver_options : dict, optional
        Keyword arguments passed to ``cvxpy.Problem.solve``.

    Returns
    -------
    SynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the LMIs are infeasible, the solver's status is not optimal, or the solution
        fails verification.
    ValueError
        On bad arguments or a discrete-time system.
    ImportError
        If cvxpy is not installed.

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
    """
    cp = require_cvxpy("ssc_synthesis")
    sys = _check_continuous(sys, "sys")
    margin = _check_margin(margin)
    solver = resolve_solver(cp, solver)
    vertices = _check_vertices(sys, generators)
    lmi = _SynthesisLMI(cp, sys, vertices, "ssc", margin)
    status, elapsed = solve(lmi.problem, solver, solver_options, "SSC synthesis", cp)
    return _verify_synthesis(lmi, status, solver, elapsed, None)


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
) -> SynthesisResult:
    r"""Performance guaranteed control by LMIs (Proposition 3, problem 39).

    Minimises :math:`\gamma_4` subject to :math:`\|B_i F_i D_i\|_F \le \gamma_4`, the
    LMIs of eq. 30 (decay rate :math:`\bar\gamma_1`), :math:`C_i S_i = Y_i C_i` and
    :math:`\bar\gamma_3^{-1} I \le S_i \le \bar\gamma_2^{-1} I` (eqs. 29-30), with
    :math:`Y_i \ge \bar\gamma_3^{-1} I` (no loss: for full-row-rank :math:`C_i` it
    follows from the structural constraint, and :math:`Y_i` enters the LMI nowhere
    else).  The gains :math:`K_i = F_i Y_i^{-1}` are verified in floating point (module
    docstring), and the result reports the paper's figure (eq. 41), the bound the
    synthesis proves, and the exact stationary moment.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system with measurement noise ``noise`` (:math:`D_i`).
    gamma1 : float
        :math:`\bar\gamma_1 > 0`, the guaranteed decay rate of :math:`E[V]`.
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

    Returns
    -------
    SynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If problem 39 is infeasible for these design values, the solver's status is not
        optimal, or the solution fails verification.
    ValueError
        On bad arguments (including ``gamma3 < gamma2``) or a discrete-time system.
    ImportError
        If cvxpy is not installed.

    Notes
    -----
    Problem 39 bounds only the largest :math:`\|B_i F_i D_i\|_F`.  When one mode's term
    is not active at the optimum, that mode's gain is one of many optimal ones and which
    one is returned depends on the solver's path; all of them carry the same guarantees.
    For the paper's ACC design both terms are active.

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
    sys = _check_continuous(sys, "sys")
    design = _check_design(gamma1, gamma2, gamma3)
    margin = _check_margin(margin)
    solver = resolve_solver(cp, solver)
    vertices = _check_vertices(sys, generators)
    lmi = _SynthesisLMI(cp, sys, vertices, "pgc", margin)
    lmi.set_design(*design)
    status, elapsed = solve(lmi.problem, solver, solver_options, "PGC synthesis", cp)
    return _verify_synthesis(lmi, status, solver, elapsed, design)


# -- design sweep (Remark 6) --------------------------------------------------------------------
_COLUMNS = ("gamma1", "gamma2", "gamma3", "feasible", "status", "gamma4", "bound",
            "proven_bound", "exact", "conservatism", "abscissa", "solve_time")


@dataclass(frozen=True, repr=False)
class PGCSweep:
    """PGC designs over a grid of design values (Remark 6).

    Attributes
    ----------
    table : list of dict
        One row per grid point with keys ``gamma1, gamma2, gamma3, feasible, status,
        gamma4, bound, proven_bound, exact, conservatism, abscissa, solve_time`` and
        ``message`` (why an infeasible point failed; empty otherwise).  Infeasible points
        have NaN in the numeric columns.
    results : list of SynthesisResult or None
        The verified designs, None where infeasible.
    is_dpp : bool
        Whether the parametrised problem is DPP, so every re-solve skipped compilation.
    total_time : float
        Wall-clock seconds for the whole sweep.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> sweep = mjls.pgc_sweep(sys, gamma1=[0.4, 0.8, 3.2], gamma2=0.1, gamma3=1.0)
    >>> [row["feasible"] for row in sweep.table]
    [True, True, False]
    >>> sweep.results[2] is None
    True
    """

    table: list
    results: list
    is_dpp: bool
    total_time: float

    def to_markdown(self, digits: int = 4) -> str:
        """The table as a Markdown (pipe) table.

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(
        ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
        ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
        >>> sweep = mjls.pgc_sweep(sys, gamma1=[0.4, 0.8], gamma2=0.1, gamma3=1.0)
        >>> print(sweep.to_markdown().splitlines()[0])
        | gamma1 | gamma2 | gamma3 | feasible | status | gamma4 | bound | ...
        """
        cols = [*_COLUMNS, "message"]

        def cell(value: Any) -> str:
            if isinstance(value, (bool, np.bool_)):
                return "yes" if value else "no"
            if isinstance(value, float):
                return f"{value:.{digits}g}"
            return str(value).replace("|", "/")

        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(cell(row[c]) for c in cols) + " |" for row in self.table]
        return "\n".join(lines)

    def plot(self, ax: Any = None) -> Axes:
        """Bound (eq. 41), proven bound and exact E|x|^2 versus gamma1_bar, log scale.

        One set of curves per (gamma2_bar, gamma3_bar) pair; infeasible points are left
        out.  matplotlib is imported here.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Axes to draw on (default: a new figure).

        Returns
        -------
        matplotlib.axes.Axes

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
        >>> ax = mjls.pgc_sweep(sys, gamma1=[0.5, 1.0], gamma2=0.5, gamma3=1.0).plot()
        >>> ax.get_yscale()
        'log'
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots()
        pairs = sorted({(r["gamma2"], r["gamma3"]) for r in self.table})
        for k, (g2, g3) in enumerate(pairs):
            rows = [r for r in self.table if (r["gamma2"], r["gamma3"]) == (g2, g3)
                    and r["feasible"]]
            x = [r["gamma1"] for r in rows]
            suffix = f" (gamma2={g2:g}, gamma3={g3:g})" if len(pairs) > 1 else ""
            color = f"C{k % 10}"
            ax.plot(x, [r["bound"] for r in rows], "o-", color=color,
                    label="eq. 41 bound" + suffix)
            ax.plot(x, [r["proven_bound"] for r in rows], "s--", color=color,
                    label="proven bound" + suffix)
            ax.plot(x, [r["exact"] for r in rows], "^:", color=color,
                    label="exact E|x|^2" + suffix)
        ax.set_yscale("log")
        ax.set_xlabel(r"$\bar\gamma_1$ (guaranteed decay rate)")
        ax.set_ylabel(r"stationary $E|x|^2$")
        ax.set_title("PGC design sweep (Remark 6)")
        ax.legend(fontsize="small")
        return ax

    def __repr__(self) -> str:
        feasible = sum(r["feasible"] for r in self.table)
        return (f"PGCSweep: {len(self.table)} points, {feasible} feasible, "
                f"{self.total_time:.3g} s (parametrised problem, DPP: {self.is_dpp})\n"
                + self.to_markdown())

    def _repr_html_(self) -> str:
        cols = [*_COLUMNS, "message"]
        head = "".join(f"<th>{c}</th>" for c in cols)

        def cell(value: Any) -> str:
            if isinstance(value, float):
                return f"{value:.4g}"
            return html.escape(str(value))

        body = "".join("<tr>" + "".join(f"<td>{cell(r[c])}</td>" for c in cols) + "</tr>"
                       for r in self.table)
        return (f"<div><p><b>PGCSweep: {len(self.table)} points</b></p>"
                f"<table><tr>{head}</tr>{body}</table></div>")


def _grid(value: Any, name: str) -> list[float]:
    arr = np.atleast_1d(np.asarray(value, dtype=float)) \
        if not isinstance(value, str) else None
    if arr is None or arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a positive number or a non-empty 1-D sequence, "
                         f"got {value!r}")
    return [check_positive(v, f"{name}[{k}]") for k, v in enumerate(arr)]


def pgc_sweep(
    sys: MarkovJumpSystem,
    gamma1: Any,
    gamma2: Any,
    gamma3: Any,
    *,
    solver: str | None = None,
    margin: float = PGC_MARGIN,
    generators: Sequence[Any] | None = None,
    solver_options: dict | None = None,
) -> PGCSweep:
    r"""Solve PGC over a grid of design values (Remark 6: rate versus accuracy).

    Problem 39 is built once with :math:`\bar\gamma_1, \bar\gamma_3^{-1},
    \bar\gamma_2^{-1}` as ``cvxpy.Parameter`` objects (disciplined parametrised
    programming) and re-solved at every point of the Cartesian grid
    ``gamma1 x gamma2 x gamma3``; each solution is verified as in
    :func:`pgc_synthesis`.  Infeasible points are recorded, not raised; a point with
    ``gamma3 < gamma2`` is recorded as infeasible by definition.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system.
    gamma1, gamma2, gamma3 : float or sequence of float
        Grid values of :math:`\bar\gamma_1, \bar\gamma_2, \bar\gamma_3`.
    solver, margin, generators, solver_options
        As for :func:`pgc_synthesis`.

    Returns
    -------
    PGCSweep
        ``.table``, ``.results``, ``.to_markdown()``, ``.plot()``.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> sweep = mjls.pgc_sweep(sys, gamma1=[0.2, 0.8, 3.2], gamma2=0.1, gamma3=1.0)
    >>> sweep.is_dpp
    True

    A decay rate of 3.2 is too much to ask with :math:`P_i \le I`:

    >>> [(row["gamma1"], row["feasible"], row["status"]) for row in sweep.table]
    [(0.2, True, 'optimal'), (0.8, True, 'optimal'), (3.2, False, 'infeasible')]
    >>> [round(row["exact"], 3) for row in sweep.table[:2]]
    [0.178, 0.545]
    """
    cp = require_cvxpy("pgc_sweep")
    sys = _check_continuous(sys, "sys")
    g1s, g2s, g3s = _grid(gamma1, "gamma1"), _grid(gamma2, "gamma2"), _grid(gamma3, "gamma3")
    margin = _check_margin(margin)
    solver = resolve_solver(cp, solver)
    vertices = _check_vertices(sys, generators)
    start = time.perf_counter()
    lmi = _SynthesisLMI(cp, sys, vertices, "pgc", margin)
    is_dpp = bool(lmi.problem.is_dpp())
    table, results = [], []
    for g1, g2, g3 in itertools.product(g1s, g2s, g3s):
        row = {"gamma1": g1, "gamma2": g2, "gamma3": g3}
        result, status, elapsed, message = None, "", math.nan, ""
        if g3 < g2:
            status, message = "not_run", "gamma3 < gamma2"
        else:
            lmi.set_design(g1, g2, g3)
            try:
                status, elapsed = solve(lmi.problem, solver, solver_options,
                                         "PGC synthesis", cp)
                result = _verify_synthesis(lmi, status, solver, elapsed, (g1, g2, g3))
            except InfeasibleError as exc:
                status, message = exc.status or status, str(exc)
        nan = math.nan
        row.update(
            feasible=result is not None, status=status,
            gamma4=result.gamma4 if result else nan, bound=result.bound if result else nan,
            proven_bound=result.proven_bound if result else nan,
            exact=result.exact if result else nan,
            conservatism=result.conservatism if result else nan,
            abscissa=result.abscissa if result else nan, solve_time=elapsed, message=message,
        )
        table.append(row)
        results.append(result)
    return PGCSweep(table=table, results=results, is_dpp=is_dpp,
                    total_time=time.perf_counter() - start)
