r"""Kalman filtering with intermittent observations (Sinopoli et al. 2004).

The discrete-time system :math:`x_{t+1} = A x_t + w_t`, :math:`y_t = C x_t + v_t`
(:math:`w \sim N(0, Q)`, :math:`v \sim N(0, R)`) sends its measurement over a channel
that delivers it (:math:`\gamma_t = 1`) or loses it (:math:`\gamma_t = 0`).  The Kalman
filter that knows :math:`\gamma_t` is still optimal; its prediction covariance
:math:`P_t = \operatorname{Cov}(x_t \mid y_0, \dots, y_{t-1})` follows the *random*
Riccati recursion

.. math::

    P_{t+1} = A P_t A^T + Q - \gamma_t\, A P_t C^T (C P_t C^T + R)^{-1} C P_t A^T .

With i.i.d. arrivals of probability :math:`\lambda`, B. Sinopoli, L. Schenato,
M. Franceschetti, K. Poolla, M. I. Jordan and S. S. Sastry, "Kalman filtering with
intermittent observations", IEEE Trans. Automat. Control 49(9):1453-1464, 2004, show that
:math:`E[P_t]` stays bounded for every initial condition if and only if :math:`\lambda`
exceeds a critical value :math:`\lambda_c`, and bound it:

* lower bound :math:`\lambda_c \ge \lambda_{min} = 1 - 1/\rho(A)^2` (without any
  measurement the covariance grows like :math:`\rho(A)^{2t}` and a loss run of length
  ``t`` has probability :math:`(1-\lambda)^t`);
* upper bound :math:`\lambda_c \le \bar\lambda`, the smallest :math:`\lambda` for which
  the LMI :math:`\Psi_\lambda(Y, Z) > 0`, :math:`0 \le Y \le I` of their Theorem 5 is
  feasible, with

  .. math::

      \Psi_\lambda(Y, Z) = \begin{bmatrix}
          Y & \sqrt{\lambda}\,(Y A + Z C) & \sqrt{1-\lambda}\, Y A \\
          \ast & Y & 0 \\ \ast & 0 & Y \end{bmatrix}

  (``Y`` is the inverse of a covariance, ``Z = Y K`` a filter gain in disguise).
  Feasibility is monotone in :math:`\lambda`, so :func:`critical_arrival_probability`
  bisects on it, each step a semidefinite program.  When ``C`` is invertible both bounds
  equal :math:`\lambda_c = 1 - 1/\rho(A)^2` (their Section VI).
* for :math:`\lambda` above the critical value, :math:`\bar S \le \lim E[P_t] \le \bar V`
  with :math:`\bar S = (1 - \lambda) A \bar S A^T + Q` (a Lyapunov equation) and
  :math:`\bar V` the fixed point of their modified algebraic Riccati equation
  :math:`\bar V = A \bar V A^T + Q - \lambda A \bar V C^T (C \bar V C^T + R)^{-1}
  C \bar V A^T` (:func:`expected_covariance_bounds`).

**Markovian (Gilbert-Elliott) arrivals.**  When losses come in bursts, a two-state chain
with transition matrix :math:`T_{ij} = \Pr(s_{t+1} = j \mid s_t = i)`
(state 0 = lost, 1 = delivered, :math:`\gamma_t = s_t`) drives the arrivals, as the
perception chain does in the ACC model.  :func:`gilbert_elliott_covariance` estimates
:math:`E[P_t]` by seeded Monte Carlo of the random Riccati recursion over many channel
paths.  Dropping the (positive semidefinite) update term gives
:math:`P_{t+1} \succeq (1-\gamma_t) A P_t A^T + Q`, the second moment of the jump linear
system :math:`x_{t+1} = A_{s_t} x_t + Q^{1/2} \xi_t` with :math:`A_0 = A`,
:math:`A_1 = 0`; its exact stationary moment (:func:`mjls.steady_state_moment`) is a lower
bound on :math:`\lim E[P_t]`, exact when ``C`` is invertible and ``R = 0``, and it exists
if and only if that jump system is mean-square stable (for i.i.d. arrivals it is
:math:`\bar S`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from . import _report
from ._linalg import psd_factor, sym
from ._sdp import judge, require_cvxpy, resolve_solver, run, values
from ._validation import (
    as_matrix,
    check_distribution,
    check_generator,
    check_int,
    check_positive,
)
from .model import MarkovJumpSystem
from .moments import ms_stability, steady_state_moment

__all__ = [
    "CovarianceBounds",
    "CriticalProbability",
    "RiccatiMonteCarlo",
    "critical_arrival_probability",
    "expected_covariance_bounds",
    "gilbert_elliott_covariance",
]


def _spectral_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def _check_psd(M: np.ndarray, name: str) -> np.ndarray:
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise ValueError(f"{name} must be symmetric")
    M = sym(M)
    lam = np.linalg.eigvalsh(M)[0]
    if lam < -1e-12 * max(1.0, np.abs(M).max()):
        raise ValueError(f"{name} must be positive semidefinite, got eigenvalue {lam:.3g}")
    return M


def _system(A: Any, C: Any) -> tuple[np.ndarray, np.ndarray]:
    A = as_matrix(A, "A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square (n, n), got shape {A.shape}")
    C = as_matrix(C, "C", (None, n))
    return A, C


def _noises(Q: Any, R: Any, n: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    Q = _check_psd(as_matrix(Q, "Q", (n, n)), "Q")
    R = _check_psd(as_matrix(R, "R", (p, p)), "R")
    return Q, R


def _probability(value: Any, name: str) -> float:
    lam = check_positive(value, name, allow_zero=True)
    if lam > 1:
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    return lam


#: Default ``margin`` of :func:`critical_arrival_probability`: the smallest eigenvalue of
#: Psi (with Y <= I) that counts as strictly feasible.
SINOPOLI_MARGIN = 1e-7


# -- the critical arrival probability ------------------------------------------------------
@dataclass(frozen=True, repr=False)
class CriticalProbability:
    """Bounds on the critical arrival probability of Sinopoli et al. (2004).

    Attributes
    ----------
    lower : float
        ``1 - 1/rho(A)^2`` (0 if ``rho(A) <= 1``), their Theorem 3.
    upper : float
        Upper end of the final bisection bracket on their LMI bound (Theorem 5): the LMI
        was verified strictly feasible there in floating point, so ``upper`` is a proven
        upper bound on the critical value.
    bracket : tuple of float
        ``(infeasible, feasible)`` arrival probabilities at the end of the bisection; the
        LMI bound lies in between (up to the solver's accuracy at the lower end).
    spectral_radius : float
        ``rho(A)``.
    gain : ndarray, shape (n, p)
        ``K = Y^{-1} Z`` of the certificate at ``upper``: a (sub-optimal) predictor gain
        ``x_{t+1} = A x_t - K (y_t - C x_t)`` whose error covariance stays bounded there.
    margin : float
        Strictness margin used: ``Psi`` was required to have eigenvalues ``>= margin``.
    solver : str
        The cvxpy solver that solved the semidefinite programs.

    Examples
    --------
    >>> import mjls
    >>> res = mjls.critical_arrival_probability([[1.5, 1.0], [0.0, 0.5]], [[1.0, 0.0]])
    >>> print(f"{res.lower:.4f} <= lambda_c <= {res.upper:.4f}")
    0.5556 <= lambda_c <= 0.5560
    """

    lower: float
    upper: float
    bracket: tuple[float, float]
    spectral_radius: float
    gain: np.ndarray
    margin: float
    solver: str = ""

    def _rows(self) -> list[_report.Row]:
        return [
            ("lower", _report.num(self.lower, 6), "1 - 1/rho(A)^2, Theorem 3"),
            ("upper", _report.num(self.upper, 6), "verified LMI bound, Theorem 5"),
            ("bracket", _report.nums(self.bracket, 6), "final bisection bracket"),
            ("spectral_radius", _report.num(self.spectral_radius), "rho(A)"),
            ("gain", _report.matrix(self.gain), "predictor gain K at upper"),
            ("margin", _report.num(self.margin), "strictness margin"),
        ]

    def __repr__(self) -> str:
        return _report.text(f"CriticalProbability: {self.lower:.4g} <= lambda_c <= "
                            f"{self.upper:.4g} (solver {self.solver})", self._rows())

    def _repr_html_(self) -> str:
        return _report.html_table(f"CriticalProbability (solver {self.solver})", self._rows())


class _SinopoliLMI:
    """The LMI of Sinopoli et al. (2004, Theorem 5) as a parametrised cvxpy problem."""

    def __init__(self, cp, A: np.ndarray, C: np.ndarray, solver: str) -> None:
        n, p = A.shape[0], C.shape[0]
        self.cp, self.A, self.C, self.solver = cp, A, C, solver
        self.Y = cp.Variable((n, n), symmetric=True)
        self.Z = cp.Variable((n, p))
        self.t = cp.Variable()
        self.a = cp.Parameter(nonneg=True)  # sqrt(lambda)
        self.b = cp.Parameter(nonneg=True)  # sqrt(1 - lambda)
        Y, Z = self.Y, self.Z
        off1 = self.a * (Y @ A + Z @ C)
        off2 = self.b * (Y @ A)
        zero = np.zeros((n, n))
        Psi = cp.bmat([[Y, off1, off2], [off1.T, Y, zero], [off2.T, zero, Y]])
        self.problem = cp.Problem(
            cp.Maximize(self.t),
            [Psi - self.t * np.eye(3 * n) >> 0, Y << np.eye(n)],
        )

    def psi(self, lam: float, Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
        A, C = self.A, self.C
        n = A.shape[0]
        off1 = np.sqrt(lam) * (Y @ A + Z @ C)
        off2 = np.sqrt(1 - lam) * (Y @ A)
        zero = np.zeros((n, n))
        return np.block([[Y, off1, off2], [off1.T, Y, zero], [off2.T, zero, Y]])

    def margin_at(self, lam: float) -> tuple[float, np.ndarray, np.ndarray]:
        """Smallest eigenvalue of Psi (computed in NumPy) at the solver's best (Y, Z)."""
        self.a.value, self.b.value = np.sqrt(lam), np.sqrt(1.0 - lam)
        what = f"the LMI of Sinopoli et al. at lambda = {lam:.6g}"
        status, _ = run(self.problem, self.solver, None, what, self.cp)
        judge(status, what, self.solver, feasible="the problem is always feasible and "
              "bounded (the margin t is free, and t <= 1 by Y <= I)")
        Y, Z = values([self.Y]), values([self.Z])
        Y, Z = sym(Y[0]), Z[0]
        return float(np.linalg.eigvalsh(self.psi(lam, Y, Z))[0]), Y, Z


def critical_arrival_probability(
    A: Any, C: Any, *, tol: float = 1e-4, margin: float = SINOPOLI_MARGIN,
    solver: str | None = None,
) -> CriticalProbability:
    r"""Lower and upper bounds on the critical arrival probability (Sinopoli et al. 2004).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix of :math:`x_{t+1} = A x_t + w_t`.
    C : array_like, shape (p, n)
        Measurement matrix; ``(A, C)`` must be detectable.
    tol : float
        Width of the final bisection bracket on the LMI bound.
    margin : float
        The LMI counts as feasible at ``lambda`` when the smallest eigenvalue of
        :math:`\Psi_\lambda(Y, Z)`, recomputed in NumPy at the solver's ``(Y, Z)`` with
        ``Y <= I``, is at least ``margin``.  Its effect on the bound is of order
        ``margin``; keep it well below ``tol`` (default ``SINOPOLI_MARGIN`` = 1e-7).
    solver : str, optional
        An installed cvxpy solver for semidefinite programs (default ``'CLARABEL'``,
        ``'SCS'`` if Clarabel is missing); the same choice and status policy as the LMI
        functions of :mod:`mjls.lmi` (only ``'optimal'`` is accepted).

    Returns
    -------
    CriticalProbability
        ``lower`` (Theorem 3) and ``upper`` (Theorem 5, verified) with the bracket and the
        certificate's gain.

    Raises
    ------
    ValueError
        If the shapes disagree, ``tol`` or ``margin`` is not positive, ``solver`` is not
        an installed SDP solver, or the LMI is infeasible even with every measurement
        delivered (``(A, C)`` not detectable).
    mjls.SolverError
        If the solver crashes or ends with any status other than ``'optimal'``: the
        problem maximising the margin is always feasible and bounded, so every such
        failure is numerical (infeasibility of the LMI itself shows as a margin below
        ``margin``, never as an error).
    ImportError
        If cvxpy is not installed.

    Examples
    --------
    A scalar unstable system, ``a = 1.2``: with ``C`` invertible both bounds are the exact
    critical value ``1 - 1/1.44``.

    >>> import mjls
    >>> res = mjls.critical_arrival_probability([[1.2]], [[1.0]])
    >>> print(f"{res.lower:.4f} {res.upper:.4f} {1 - 1 / 1.44:.4f}")
    0.3056 0.3056 0.3056
    """
    cp = require_cvxpy("critical_arrival_probability")
    A, C = _system(A, C)
    tol = check_positive(tol, "tol")
    margin = check_positive(margin, "margin")
    solver = resolve_solver(cp, solver)
    rho = _spectral_radius(A)
    lower = max(0.0, 1.0 - 1.0 / rho**2) if rho > 0 else 0.0
    lmi = _SinopoliLMI(cp, A, C, solver)
    eig, Y, Z = lmi.margin_at(1.0)
    if eig < margin:
        raise ValueError(
            "the LMI of Sinopoli et al. is infeasible with every measurement delivered "
            "(lambda = 1): (A, C) is not detectable, so no arrival rate bounds the covariance"
        )
    lo, hi, best = lower, 1.0, (Y, Z)
    eig, Y, Z = lmi.margin_at(lo)
    if eig >= margin:
        hi, best = lo, (Y, Z)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        eig, Y, Z = lmi.margin_at(mid)
        if eig >= margin:
            hi, best = mid, (Y, Z)
        else:
            lo = mid
    Y, Z = best
    return CriticalProbability(
        lower=lower, upper=hi, bracket=(lo, hi), spectral_radius=rho,
        gain=np.linalg.solve(Y, Z), margin=margin, solver=solver,
    )


# -- expected covariance bounds for i.i.d. arrivals -------------------------------------------
@dataclass(frozen=True, repr=False)
class CovarianceBounds(_report.Summary):
    r"""Bounds :math:`\bar S \le \lim E[P_t] \le \bar V` for independent arrivals.

    Attributes
    ----------
    lower : ndarray, shape (n, n)
        :math:`\bar S = (1-\lambda) A \bar S A^T + Q`.
    upper : ndarray, shape (n, n)
        :math:`\bar V`, fixed point of the modified algebraic Riccati equation.
    arrival_probability : float
    iterations : int
        Fixed-point iterations used for :math:`\bar V`.

    Examples
    --------
    >>> import mjls
    >>> b = mjls.expected_covariance_bounds([[1.2]], [[1.0]], [[1.0]], [[1.0]], 0.9)
    >>> print(f"{b.lower[0, 0]:.3f} {b.upper[0, 0]:.3f}")
    1.168 2.211
    """

    lower: np.ndarray
    upper: np.ndarray
    arrival_probability: float
    iterations: int

    def _rows(self) -> list[_report.Row]:
        return [
            ("lower", _report.matrix(self.lower), "S_bar, Lyapunov equation"),
            ("upper", _report.matrix(self.upper), "V_bar, modified Riccati equation"),
            ("trace(lower), trace(upper)",
             _report.nums((np.trace(self.lower), np.trace(self.upper))), ""),
            ("arrival_probability", _report.num(self.arrival_probability), "lambda"),
            ("iterations", str(self.iterations), "fixed-point iterations for upper"),
        ]

    def _title(self) -> str:
        return "CovarianceBounds: lower <= lim E[P_t] <= upper"


def _riccati_step(A, C, Q, R, P, gamma):
    """One step of the (random) Riccati recursion for a stack P (..., n, n)."""
    APCt = A @ P @ C.T
    S = C @ P @ C.T + R
    correction = APCt @ np.linalg.solve(S, np.swapaxes(APCt, -1, -2))
    Pn = A @ P @ A.T + Q - gamma * correction
    return sym(Pn)


def expected_covariance_bounds(
    A: Any, C: Any, Q: Any, R: Any, arrival_probability: float, *,
    rtol: float = 1e-12, max_iter: int = 100_000,
) -> CovarianceBounds:
    r"""Sinopoli et al.'s bounds on the limit of the expected prediction covariance.

    Parameters
    ----------
    A, C : array_like
        System matrices, shapes (n, n) and (p, n).
    Q, R : array_like
        Process and measurement noise covariances, (n, n) and (p, p), positive
        semidefinite; ``C V C^T + R`` must be invertible along the iteration.
    arrival_probability : float
        :math:`\lambda`, the probability that a measurement is delivered.
    rtol : float
        The iteration :math:`V_{k+1} = g_\lambda(V_k)` from :math:`V_0 = Q` (monotone)
        stops when the Frobenius norm of the step falls below ``rtol`` times that of
        :math:`V_{k+1}`.
    max_iter : int
        Iteration cap.

    Returns
    -------
    CovarianceBounds

    Raises
    ------
    ValueError
        If :math:`\lambda \le 1 - 1/\rho(A)^2` (no bounded expected covariance: the
        Lyapunov equation for the lower bound has no solution), or if the modified
        Riccati iteration does not converge within ``max_iter`` (``lambda`` at or below
        the critical value of that equation, which lies between the two bounds of
        :func:`critical_arrival_probability`).

    Examples
    --------
    >>> import mjls
    >>> b = mjls.expected_covariance_bounds([[1.2]], [[1.0]], [[1.0]], [[1.0]], 0.8)
    >>> print(f"{b.lower[0, 0]:.3f} <= lim E[P] <= {b.upper[0, 0]:.3f}")
    1.404 <= lim E[P] <= 2.569
    """
    A, C = _system(A, C)
    n, p = A.shape[0], C.shape[0]
    Q, R = _noises(Q, R, n, p)
    lam = _probability(arrival_probability, "arrival_probability")
    rtol = check_positive(rtol, "rtol")
    rho = _spectral_radius(A)
    if (1.0 - lam) * rho**2 >= 1.0:
        raise ValueError(
            f"arrival_probability = {lam:g} is not above 1 - 1/rho(A)^2 = "
            f"{1 - 1 / rho**2:.6g}: the expected error covariance is unbounded")
    S = scipy.linalg.solve_discrete_lyapunov(np.sqrt(1.0 - lam) * A, Q)
    V = Q.copy()
    for k in range(1, int(max_iter) + 1):
        Vn = _riccati_step(A, C, Q, R, V, lam)
        step = np.linalg.norm(Vn - V)
        V = Vn
        if not np.all(np.isfinite(V)):
            break
        if step <= rtol * np.linalg.norm(V):
            return CovarianceBounds(lower=sym(S), upper=V, arrival_probability=lam,
                                    iterations=k)
    raise ValueError(
        f"the modified algebraic Riccati iteration did not converge in {max_iter} steps at "
        f"arrival_probability = {lam:g}: it is at or below the critical value of that "
        "equation (or increase max_iter)")


# -- Markovian arrivals: Monte Carlo of the random Riccati recursion ------------------------
@dataclass(frozen=True, repr=False)
class RiccatiMonteCarlo(_report.Summary):
    r"""Monte Carlo estimate of :math:`E[P_t]` under Gilbert-Elliott arrivals.

    Attributes
    ----------
    mean : ndarray, shape (steps + 1, n, n)
        Sample mean of :math:`P_t` over the channel paths, ``t = 0..steps``.
    stderr : ndarray, shape (steps + 1, n, n)
        Standard error of each entry of ``mean`` (sample standard deviation over
        ``sqrt(n_paths)``).
    arrival_rate : float
        Stationary probability of a delivered measurement.
    lower : ndarray or None, shape (n, n)
        The exact stationary lower bound of the module docstring (the jump system with
        ``A_0 = A``, ``A_1 = 0``), None if that system is not mean-square stable (then
        :math:`E[P_t]` grows without bound).
    n_paths : int

    Examples
    --------
    >>> import mjls
    >>> mc = mjls.gilbert_elliott_covariance([[1.2]], [[1.0]], [[1.0]], [[1.0]],
    ...                                      [[0.5, 0.5], [0.25, 0.75]], 50, rng=0)
    >>> mc.mean.shape, bool(mc.steady[0, 0] >= mc.lower[0, 0])
    ((51, 1, 1), True)
    """

    mean: np.ndarray
    stderr: np.ndarray
    arrival_rate: float
    lower: np.ndarray | None
    n_paths: int

    @property
    def steady(self) -> np.ndarray:
        """The estimate at the last step, ``mean[-1]``."""
        return self.mean[-1]

    def _rows(self) -> list[_report.Row]:
        lower = None if self.lower is None else _report.matrix(self.lower)
        return [
            ("steady", _report.matrix(self.steady), "mean[-1], the estimate at the last step"),
            ("max stderr[-1]", _report.num(np.max(self.stderr[-1])),
             "largest standard error of an entry of steady"),
            ("lower", str(lower), "exact stationary lower bound (None: unbounded)"),
            ("arrival_rate", _report.num(self.arrival_rate), "stationary arrival probability"),
            ("mean, stderr", f"{self.mean.shape[0]} time points of "
             f"{self.mean.shape[1]} x {self.mean.shape[2]}", "per-step arrays"),
            ("n_paths", str(self.n_paths), "channel paths"),
        ]

    def _title(self) -> str:
        return "RiccatiMonteCarlo: E[P_t] under Gilbert-Elliott arrivals"


def gilbert_elliott_covariance(
    A: Any, C: Any, Q: Any, R: Any, transition: Any, steps: int, *,
    n_paths: int = 2000, rng: Any = None, initial_cov: Any = None,
    initial_distribution: Any = None,
) -> RiccatiMonteCarlo:
    r"""Expected Kalman prediction covariance under Markovian arrivals, by Monte Carlo.

    Parameters
    ----------
    A, C, Q, R : array_like
        As in :func:`expected_covariance_bounds`.
    transition : array_like, shape (2, 2)
        Transition matrix of the channel, ``transition[i, j] = P(s_{t+1} = j | s_t = i)``;
        state 0 loses the measurement, state 1 delivers it.  I.i.d. arrivals of
        probability ``lam`` are ``[[1 - lam, lam], [1 - lam, lam]]``.
    steps : int
        Number of steps of the recursion.
    n_paths : int
        Number of channel paths.
    rng : int or numpy.random.Generator, optional
        Seed or generator; the same seed gives the same estimate.
    initial_cov : array_like, shape (n, n), optional
        :math:`P_0` (default ``Q``).
    initial_distribution : array_like, shape (2,), optional
        Distribution of :math:`s_0` (default the stationary distribution).

    Returns
    -------
    RiccatiMonteCarlo

    Examples
    --------
    Bursty losses (a lost measurement is followed by another one with probability 0.5)
    against i.i.d. losses with the same arrival rate 2/3:

    >>> import mjls
    >>> args = ([[1.2]], [[1.0]], [[1.0]], [[1.0]])
    >>> bursty = mjls.gilbert_elliott_covariance(*args, [[0.5, 0.5], [0.25, 0.75]], 100,
    ...                                          rng=1)
    >>> iid = mjls.gilbert_elliott_covariance(*args, [[1/3, 2/3], [1/3, 2/3]], 100, rng=1)
    >>> print(f"{bursty.arrival_rate:.3f} {iid.arrival_rate:.3f}")
    0.667 0.667
    >>> bool(bursty.steady[0, 0] > iid.steady[0, 0])
    True
    """
    A, C = _system(A, C)
    n, p = A.shape[0], C.shape[0]
    Q, R = _noises(Q, R, n, p)
    T = check_generator(transition, "transition", discrete=True)
    if T.shape != (2, 2):
        raise ValueError(f"transition must have shape (2, 2), got shape {T.shape}")
    steps = check_int(steps, "steps")
    n_paths = check_int(n_paths, "n_paths", 2)
    P0 = Q if initial_cov is None else _check_psd(
        as_matrix(initial_cov, "initial_cov", (n, n)), "initial_cov")

    # The jump system whose second moment bounds E[P_t] from below (module docstring).
    bound_sys = MarkovJumpSystem([A, np.zeros((n, n))], np.zeros((n, 0)), np.eye(n), T,
                                 process_noise=psd_factor(Q), dt=True)
    pi = bound_sys.stationary_distribution()
    if initial_distribution is None:
        p0 = pi
    else:
        p0 = check_distribution(initial_distribution, 2, "initial_distribution")
    lower = steady_state_moment(bound_sys) if ms_stability(bound_sys).stable else None

    gen = np.random.default_rng(rng)
    s = (gen.random(n_paths) < p0[1]).astype(np.intp)
    P = np.broadcast_to(P0, (n_paths, n, n)).copy()
    mean = np.empty((steps + 1, n, n))
    stderr = np.empty((steps + 1, n, n))
    mean[0], stderr[0] = P0, 0.0
    for t in range(1, steps + 1):
        P = _riccati_step(A, C, Q, R, P, s[:, None, None].astype(float))
        mean[t] = P.mean(axis=0)
        stderr[t] = P.std(axis=0, ddof=1) / np.sqrt(n_paths)
        s = (gen.random(n_paths) < T[s, 1]).astype(np.intp)
    return RiccatiMonteCarlo(mean=mean, stderr=stderr, arrival_rate=float(pi[1]),
                             lower=lower, n_paths=int(n_paths))
