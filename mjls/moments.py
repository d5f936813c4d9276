r"""Exact first and second moments of a Markov jump linear system.

For an MJLS with zero control input (an open loop with ``u = 0`` or a closed loop made by
:meth:`MarkovJumpSystem.feedback`) let :math:`\pi_i(t) = \Pr(r(t) = i)`,
:math:`m_i = E[x\,1_{r=i}]` and :math:`X_i = E[x x^T 1_{r=i}]`.  In continuous time these
obey the linear ODEs (Costa, Fragoso and Todorov 2013, ch. 3)

.. math::

    \dot\pi &= Q^T \pi, \\
    \dot m_i &= A_i m_i + \textstyle\sum_j q_{ji} m_j + \pi_i E_i d(t), \\
    \dot X_i &= A_i X_i + X_i A_i^T + \textstyle\sum_j q_{ji} X_j + \pi_i G_i G_i^T
               + E_i d\, m_i^T + m_i d^T E_i^T,

and :math:`E[x x^T] = \sum_i X_i`.  The linear part
:math:`\mathcal{L}(X)_i = A_i X_i + X_i A_i^T + \sum_j q_{ji} X_j` is the second-moment
operator: the system is mean-square stable if and only if :math:`\mathcal{L}` is Hurwitz,
and its spectral abscissa is the exact decay rate of :math:`E|x|^2`.  In discrete time the
operator is :math:`\mathcal{T}(X)_j = \sum_i p_{ij} A_i X_i A_i^T` and stability means
spectral radius below one.

Small problems are solved with the Kronecker (vectorised) form; from
``DENSE_LIMIT`` unknowns on, operators are applied matrix-free so that memory stays
:math:`O(N n^2)`: Arnoldi iterations (ARPACK) for the spectrum and GMRES preconditioned by
one Lyapunov solve per mode for the steady state.  Every verdict is certified by a
shifted coupled Lyapunov solve whose residual is checked (``mjls._lyapunov``): a spectrum
estimate is only a starting point, never the answer.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ._lyapunov import (
    DENSE_FALLBACK_LIMIT,
    DENSE_LIMIT,
    certified_spectrum,
    certified_stationary,
    fast_switching,
    noise_cov,
)
from ._moment_flow import PACKED_LIMIT, augmented_matrix, held_moments, stiff_moments
from ._validation import (
    as_matrix,
    as_vector,
    check_distribution,
    check_flag,
    check_option,
    check_timepts,
    disturbance_function,
)
from ._vanloan import Triple, interval_maps
from .model import MarkovJumpSystem, check_system, plural

__all__ = [
    "MomentResponse",
    "StabilityResult",
    "moment_response",
    "ms_stability",
    "steady_state_moment",
]


# -- stability -------------------------------------------------------------------------------
@dataclass(frozen=True)
class StabilityResult:
    """Mean-square stability verdict, certified by a coupled Lyapunov solve.

    Attributes
    ----------
    stable : bool
        True if and only if the system is mean-square stable.
    abscissa : float
        Continuous time: spectral abscissa of the second-moment operator (the exact
        exponential rate of E|x|^2 without noise).  Discrete time: ``log`` of the spectral
        radius (the rate per step).  Negative if and only if stable.
    radius : float or None
        Discrete time: spectral radius of the second-moment operator; None in continuous
        time.
    method : str
        ``'dense'`` (Kronecker matrix) or ``'arnoldi'`` (matrix-free ARPACK estimate and
        GMRES certificates).
    tolerance : float
        Proven bound on ``|abscissa - exact|``: the abscissa lies in a bracket whose ends
        are certified by shifted coupled Lyapunov solves (or by a priori bounds).  At most
        ``ABSCISSA_RTOL`` (1e-6) times ``|abscissa|`` unless the abscissa is ill-conditioned
        (a defective eigenvalue of a very non-normal loop), then the width reached.
    certified : bool
        True if the verdict ``stable`` is proven by a positive definite solution of the
        shifted coupled Lyapunov equation (stable) or by one with a negative eigenvalue
        (not stable), each with a checked residual.  False only when that solve was
        inconclusive and the verdict comes from the sign of ``abscissa``.

    Examples
    --------
    The result is truthy exactly when the system is mean-square stable:

    >>> import mjls
    >>> res = mjls.ms_stability(mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]]))
    >>> bool(res), res.abscissa, res.certified
    (True, -2.0, True)
    >>> res
    StabilityResult: mean-square stable (certified)
      abscissa -2 (within 3.6e-15), method 'dense'
    """

    stable: bool
    abscissa: float
    radius: float | None
    method: str
    tolerance: float = math.nan
    certified: bool = False

    def __bool__(self) -> bool:
        return self.stable

    def __repr__(self) -> str:
        verdict = "mean-square stable" if self.stable else "not mean-square stable"
        proof = "certified" if self.certified else "not certified"
        radius = "" if self.radius is None else f", radius {self.radius:.4g}"
        return (f"StabilityResult: {verdict} ({proof})\n"
                f"  abscissa {self.abscissa:.4g} (within {self.tolerance:.2g}){radius}, "
                f"method {self.method!r}")

    def _repr_html_(self) -> str:
        return f"<pre>{html.escape(repr(self))}</pre>"


def ms_stability(cl: MarkovJumpSystem, *, method: str = "auto") -> StabilityResult:
    """Exact mean-square stability test of a Markov jump linear system.

    The test is necessary and sufficient: it looks at the spectrum of the second-moment
    operator (module docstring).  Inputs are taken as zero, so pass a closed loop.  The
    verdict is proven by one shifted coupled Lyapunov solve (``mjls._lyapunov``), and the
    abscissa is bracketed by such solves around a spectrum estimate, falling back to
    bisection from a priori bounds when the estimate cannot be confirmed; the result
    states the proven ``tolerance`` and whether the verdict is ``certified``.

    Parameters
    ----------
    cl : MarkovJumpSystem
        The system (usually a closed loop from :meth:`MarkovJumpSystem.feedback`).
    method : {'auto', 'dense', 'arnoldi'}
        ``'dense'`` forms the N n^2 x N n^2 Kronecker matrix (in continuous time in
        coordinates that keep fast switching exact); ``'arnoldi'`` applies the operator
        matrix-free with ARPACK and GMRES (memory O(N n^2)).  ``'auto'`` picks dense up
        to ``DENSE_LIMIT`` unknowns, and repeats a matrix-free analysis densely when its
        bracket is wider than ``PERRON_RTOL`` (or, under switching rates far above the
        modes' size, answers densely at once) when there are at most
        ``DENSE_FALLBACK_LIMIT`` unknowns; ``result.method`` says which answered.

    Returns
    -------
    StabilityResult

    Examples
    --------
    The ACC loop of the source paper with its PGC gains is mean-square stable although
    mode 0 alone is not asymptotically stable:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                             [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]])
    >>> cl = sys.feedback([[[0, -2.52]], [[-2.61, -1.76]]])
    >>> res = mjls.ms_stability(cl)
    >>> res.stable, round(res.abscissa, 2), res.certified
    (True, -1.69, True)
    """
    cl = check_system(cl, "cl")
    check_option(method, "method", ("auto", "dense", "arnoldi"))
    A, Q, discrete = cl.stacked.A, cl.generator, cl.isdtime()
    dim = cl.nmodes * cl.nstates**2
    # "auto" may answer densely up to DENSE_FALLBACK_LIMIT: at once under fast switching,
    # or after a matrix-free bracket that is not tight.
    fallback = method == "auto" and dim <= DENSE_FALLBACK_LIMIT
    if method == "auto":
        dense = dim <= DENSE_LIMIT or (fallback and fast_switching(A, Q, discrete))
        method = "dense" if dense else "arnoldi"
    if method == "arnoldi" and dim < 4:
        method = "dense"
    threshold = 1.0 if discrete else 0.0
    lo, hi, est, tight, below = certified_spectrum(A, Q, discrete, method == "dense",
                                                   threshold)
    if fallback and method == "arnoldi" and not tight:
        method = "dense"
        lo, hi, est, tight, below = certified_spectrum(A, Q, discrete, True, threshold)
    value = est if lo <= est <= hi else 0.5 * (lo + hi)
    stable = below > 0 if below else value < threshold
    if not discrete:
        return StabilityResult(stable, value, None, method, max(hi - value, value - lo),
                               below != 0)
    abscissa = math.log(value) if value > 0 else -math.inf
    tol = (max(math.log(hi) - abscissa, abscissa - math.log(lo)) if lo > 0 and value > 0
           else math.inf)
    return StabilityResult(stable, abscissa, value, method, tol, below != 0)


# -- steady state ----------------------------------------------------------------------------
def steady_state_moment(
    cl: MarkovJumpSystem, *, per_mode: bool = False, method: str = "auto"
) -> np.ndarray:
    r"""Stationary second moment :math:`\lim_{t\to\infty} E[x x^T]` with ``d = 0``.

    Solves :math:`\mathcal{L}(X) = -(\pi_i G_i G_i^T)_i` (continuous time) or
    :math:`X = \mathcal{T}(X) + (\sum_i p_{ij} \pi_i G_i G_i^T)_j` (discrete time) with
    :math:`\pi` the stationary distribution.  The noise is the closed loop's process
    noise, which for a loop made by :meth:`MarkovJumpSystem.feedback` includes the
    measurement noise through the gains, ``B_i K_i D_i``.  Mean-square stability is
    proven on the way by the same equation with right-hand side ``-I`` (its solution is
    positive definite exactly when the loop is stable; ``mjls._lyapunov``); only when that
    check is inconclusive is :func:`ms_stability` consulted.

    Parameters
    ----------
    cl : MarkovJumpSystem
        A mean-square stable system.
    per_mode : bool
        If True return the stack ``X_i = E[x x^T 1{r = i}]`` of shape (N, n, n) instead
        of their sum.
    method : {'auto', 'dense', 'iterative'}
        Kronecker solve, or GMRES preconditioned with one Lyapunov (discrete: none) solve
        per mode and iteration, with memory O(N n^2).

    Returns
    -------
    ndarray
        (n, n) symmetric positive semidefinite matrix, or (N, n, n) with ``per_mode``.

    Raises
    ------
    ValueError
        If ``cl`` is not mean-square stable (no stationary moment exists), or an option
        is not one of those listed (``per_mode`` must be a bool).

    Notes
    -----
    For a periodic transition matrix (discrete time) :math:`E[x x^T]` need not converge;
    the value returned is then the stationary moment of the chain started in its
    stationary distribution.

    Examples
    --------
    One mode reduces to the Lyapunov equation ``A X + X A^T + G G^T = 0``:

    >>> import numpy as np, mjls, control
    >>> A = np.array([[-1.0, 0.5], [0.0, -2.0]])
    >>> sys = mjls.MarkovJumpSystem(A, np.zeros((2, 1)), np.eye(2), [[0.0]],
    ...                             process_noise=np.eye(2))
    >>> np.allclose(mjls.steady_state_moment(sys), control.lyap(A, np.eye(2)))
    True
    """
    cl = check_system(cl, "cl")
    per_mode = check_flag(per_mode, "per_mode")
    check_option(method, "method", ("auto", "dense", "iterative"))
    pi = cl.stationary_distribution()
    failure = None
    try:
        X, sign = certified_stationary(cl, pi, method)
    except RuntimeError as err:   # GMRES did not converge: first decide stability
        failure, sign = err, 0
    if sign == 0:
        verdict = ms_stability(cl, method={"iterative": "arnoldi"}.get(method, method))
        sign = 1 if verdict.stable else -1
        detail = (f"{'abscissa' if cl.isctime() else 'log spectral radius'} "
                  f"{verdict.abscissa:.4g} >= 0")
    else:
        detail = "the coupled Lyapunov equation with right-hand side -I has no positive " \
                 "definite solution"
    if sign < 0:
        raise ValueError(f"cl is not mean-square stable ({detail}): it has no steady-state "
                         "moment")
    if failure is not None:
        raise failure
    return X if per_mode else X.sum(axis=0)


# -- transient moments -------------------------------------------------------------------------
@dataclass(frozen=True)
class MomentResponse:
    """Exact mean and covariance of the state over time.

    Attributes
    ----------
    time : ndarray, shape (T,)
    mean : ndarray, shape (n, T)
        E[x(t)].
    cov : ndarray, shape (n, n, T)
        Cov[x(t)].
    second_moment : ndarray, shape (n, n, T)
        E[x(t) x(t)^T].
    mode_probabilities : ndarray, shape (N, T)
        Pr(r(t) = i).
    state_labels : tuple of str

    Examples
    --------
    Bands of one standard deviation around the exact mean:

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], process_noise=1.0)
    >>> res = mjls.moment_response(sys, [0.0, 1.0, 2.0], [1.0])
    >>> lower, upper = res.mean - res.std, res.mean + res.std
    >>> res.std.shape, res.mean_square.shape
    ((1, 3), (3,))

    Printed, it summarises shapes and the final values rather than the arrays:

    >>> res
    MomentResponse: 1 state, 1 mode, 3 time points in [0, 2]
      mean (1, 3), cov (1, 1, 3), second_moment (1, 1, 3), mode_probabilities (1, 3)
      at t = 2: E|x|^2 = 0.5092, trace Cov = 0.4908
    """

    time: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    second_moment: np.ndarray
    mode_probabilities: np.ndarray
    state_labels: tuple[str, ...]

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of each state, shape (n, T)."""
        return np.sqrt(np.clip(np.einsum("iit->it", self.cov), 0.0, None))

    @property
    def mean_square(self) -> np.ndarray:
        """E|x(t)|^2, shape (T,)."""
        return np.einsum("iit->t", self.second_moment)

    def __repr__(self) -> str:
        n, T = self.mean.shape
        N = self.mode_probabilities.shape[0]
        shapes = ", ".join(f"{name} {getattr(self, name).shape}" for name in
                           ("mean", "cov", "second_moment", "mode_probabilities"))
        return (f"MomentResponse: {plural(n, 'state')}, {plural(N, 'mode')}, "
                f"{plural(T, 'time point')} in [{self.time[0]:.4g}, {self.time[-1]:.4g}]\n"
                f"  {shapes}\n"
                f"  at t = {self.time[-1]:.4g}: E|x|^2 = {self.mean_square[-1]:.4g}, "
                f"trace Cov = {np.trace(self.cov[:, :, -1]):.4g}")

    def _repr_html_(self) -> str:
        return f"<pre>{html.escape(repr(self))}</pre>"


#: ``||M h||_1`` of the moment system over the longest step beyond which
#: :func:`moment_response` with several modes takes rational Krylov steps
#: (:mod:`mjls._moment_flow`), whose cost does not grow with the norm, instead of
#: ``expm_multiply``, whose cost does (``benchmarks/bench_moments.py --stiff``).
STIFF_NORM = 1e4


def moment_response(
    cl: MarkovJumpSystem,
    timepts: Any,
    initial_state: Any,
    initial_mode: Any = None,
    disturbance: Callable[[float], Any] | Any = None,
    *,
    initial_cov: Any = None,
) -> MomentResponse:
    r"""Exact mean and covariance of the state of an MJLS over time.

    Integrates the moment equations of the module docstring.  With no disturbance, or a
    disturbance sampled on ``timepts`` (held constant between samples), each step is a
    matrix exponential of the linear moment system, so the result is exact to rounding;
    with one mode, the mean and covariance move by the interval maps of
    :func:`mjls.simulate` (exact, and as fast for a stiff ``A`` as for a mild one); with
    several modes and a stiff step (``||M h||_1`` above ``STIFF_NORM``) the exponential's
    action is taken in a rational Krylov space whose size does not grow with the stiffness
    (:mod:`mjls._moment_flow`), as accurate as a dense exponential.
    A callable disturbance is integrated with an adaptive Runge-Kutta method (DOP853,
    relative tolerance 1e-10, absolute 1e-12).  In discrete time the moment recursion is
    run step by step.

    Parameters
    ----------
    cl : MarkovJumpSystem
        System with zero control input (usually a closed loop).
    timepts : array_like, shape (T,)
        Increasing times; the initial condition holds at ``timepts[0]``.  In discrete time,
        multiples of ``dt`` (sample indices when ``dt`` is True).
    initial_state : array_like, shape (n,)
        Initial mean x0.
    initial_mode : int or array_like, optional
        Initial mode, or a distribution over modes; default the stationary distribution.
    disturbance : callable or array_like, optional
        Known input d(t): a function of time returning shape (l,), or an array of shape
        (l, T) sampled on ``timepts`` and held between samples.
    initial_cov : array_like, shape (n, n), optional
        Covariance of a random initial state (independent of the initial mode); default 0.

    Returns
    -------
    MomentResponse

    Examples
    --------
    A single mode gives the deterministic decay of x0 and its Lyapunov covariance:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], process_noise=1.0)
    >>> res = mjls.moment_response(sys, [0.0, 1.0], [2.0])
    >>> print(f"{res.mean[0, -1]:.6f} {2 * np.exp(-1):.6f}")
    0.735759 0.735759
    >>> print(f"{res.cov[0, 0, -1]:.6f} {(1 - np.exp(-2)) / 2:.6f}")
    0.432332 0.432332
    """
    cl = check_system(cl, "cl")
    N, n, l = cl.nmodes, cl.nstates, cl.ndisturbances
    t = check_timepts(timepts)
    x0 = as_vector(initial_state, "initial_state", n)
    P0 = np.zeros((n, n)) if initial_cov is None else _check_cov(initial_cov, n)
    pi0 = (cl.stationary_distribution() if initial_mode is None
           else check_distribution(initial_mode, N, "initial_mode"))
    dist = disturbance_function(disturbance, t, l)
    if dist is not None and l == 0:
        raise ValueError("disturbance was given but cl has no disturbance inputs (l = 0)")
    m0 = pi0[:, None] * x0
    X0 = pi0[:, None, None] * (np.outer(x0, x0) + P0)
    if cl.isctime():
        pis, ms, Xs = _moments_continuous(cl, t, pi0, m0, X0, dist)
    else:
        pis, ms, Xs = _moments_discrete(cl, t, pi0, m0, X0, dist)
    mean = ms.sum(axis=1).T
    second = np.moveaxis(Xs.sum(axis=1), 0, -1)
    second = 0.5 * (second + np.swapaxes(second, 0, 1))
    cov = second - np.einsum("it,jt->ijt", mean, mean)
    return MomentResponse(t, mean, cov, second, pis.T, cl.state_labels)


def _check_cov(value: Any, n: int) -> np.ndarray:
    P = as_matrix(value, "initial_cov", (n, n))
    if not np.allclose(P, P.T, atol=1e-12) or np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-12:
        raise ValueError("initial_cov must be symmetric positive semidefinite")
    return P


def _moments_continuous(cl, t, pi0, m0, X0, dist):
    N, n = cl.nmodes, cl.nstates
    if N == 1 and not callable(dist):
        return _moments_one_mode(cl, t, pi0[0], m0[0], X0[0], dist)
    z0 = np.concatenate([pi0, m0.reshape(-1), X0.reshape(-1)])
    dim = z0.size
    T = t.size
    Z = np.empty((T, dim))
    Z[0] = z0
    sparse = cl.nmodes * n * n > DENSE_LIMIT
    if not callable(dist) and T > 1 and N * n * (n + 1) // 2 <= PACKED_LIMIT:
        norm = abs(augmented_matrix(cl, None, True)).sum(axis=0).max() * np.diff(t).max()
        if norm > STIFF_NORM:
            return stiff_moments(cl, t, pi0, m0, X0, dist)
    if isinstance(dist, np.ndarray):
        return held_moments(cl, t, pi0, m0, X0, dist)
    if dist is None:
        cache: dict[float, np.ndarray] = {}
        M = augmented_matrix(cl, None, sparse)
        for k in range(T - 1):
            h = t[k + 1] - t[k]
            if sparse:
                Z[k + 1] = scipy.sparse.linalg.expm_multiply(M * h, Z[k])
                continue
            key = round(h, 14)
            if key not in cache:
                cache[key] = scipy.linalg.expm(M * h)
            Z[k + 1] = cache[key] @ Z[k]
    else:
        M0 = augmented_matrix(cl, None, sparse)
        l = cl.ndisturbances
        # The disturbance enters linearly: M(d) = M0 + sum_k d_k (M(e_k) - M0).
        parts = [augmented_matrix(cl, np.eye(l)[k], sparse) - M0 for k in range(l)]

        def rhs(s, z):
            d = dist(s)
            out = M0 @ z
            for dk, Mk in zip(d, parts, strict=True):
                if dk:
                    out = out + dk * (Mk @ z)
            return out

        sol = scipy.integrate.solve_ivp(rhs, (t[0], t[-1]), z0, method="DOP853", t_eval=t,
                                        rtol=1e-10, atol=1e-12)
        if not sol.success:
            raise RuntimeError(f"moment integration failed: {sol.message}")
        Z = sol.y.T
    pis = Z[:, :N]
    ms = Z[:, N:N + N * n].reshape(T, N, n)
    Xs = Z[:, N + N * n:].reshape(T, N, n, n)
    return pis, ms, Xs


def _moments_one_mode(cl, t, p, m, X, dist):
    """One mode: the mean and covariance move by the exact interval maps of ``simulate``.

    Over a step of length ``h`` with ``d`` held, ``m <- Phi m + Gamma d`` and
    ``Cov <- Phi Cov Phi^T + Sigma`` (:mod:`mjls._vanloan`), at a cost of O(n^3) however
    stiff ``A`` is; the linear moment system of the general case has N n^2 unknowns and
    its exponential costs grow with the stiffness.
    """
    n, T = cl.nstates, t.size
    E = cl.stacked.disturbance
    if E.shape[2] == 0:
        E = np.zeros((1, n, 1))
    d = np.zeros((E.shape[2], T)) if dist is None else dist
    W = noise_cov(cl)
    ms, Xs = np.empty((T, 1, n)), np.empty((T, 1, n, n))
    ms[0, 0], Xs[0, 0] = m, X
    m, X = m / p, X / p                      # moments given the mode (p is 1 to rounding)
    cov = X - np.outer(m, m)
    cache: dict[float, Triple] = {}
    for k in range(T - 1):
        h = float(t[k + 1] - t[k])
        key = round(h, 14)
        if key not in cache:
            cache[key] = interval_maps(cl.stacked.A, E, W, h)
        maps = cache[key]
        m = maps.phi[0] @ m + maps.gam[0] @ d[:, k]
        cov = maps.phi[0] @ cov @ maps.phi[0].T + maps.sig[0]
        ms[k + 1, 0], Xs[k + 1, 0] = p * m, p * (cov + np.outer(m, m))
    return np.full((T, 1), p), ms, Xs


def _moments_discrete(cl, t, pi0, m0, X0, dist):
    dt = 1.0 if cl.dt is True else cl.dt
    steps = t / dt
    k_idx = np.rint(steps).astype(int)
    if not np.allclose(steps, k_idx, rtol=0, atol=1e-9) or np.any(k_idx < 0):
        raise ValueError("timepts must be non-negative multiples of dt for a discrete-time system")
    if isinstance(dist, np.ndarray) and not np.all(np.diff(k_idx) == 1):
        raise ValueError("a sampled disturbance needs timepts at every step (consecutive samples)")
    P, A, E = cl.generator, cl.stacked.A, cl.stacked.disturbance
    GG = noise_cov(cl)
    AT = np.swapaxes(A, 1, 2)
    pi, m, X = pi0.copy(), m0.copy(), X0.copy()
    T = t.size
    pis, ms, Xs = np.empty((T, *pi.shape)), np.empty((T, *m.shape)), np.empty((T, *X.shape))
    pis[0], ms[0], Xs[0] = pi, m, X
    out = 1
    for k in range(k_idx[0], k_idx[-1]):
        if dist is None:
            Ed = np.zeros_like(m)
        elif isinstance(dist, np.ndarray):
            Ed = E @ dist[:, k - k_idx[0]]
        else:
            Ed = E @ dist(k * dt)
        Am = np.einsum("iab,ib->ia", A, m)
        inner = (A @ X @ AT + np.einsum("ia,ib->iab", Am, Ed) + np.einsum("ia,ib->iab", Ed, Am)
                 + pi[:, None, None] * (np.einsum("ia,ib->iab", Ed, Ed) + GG))
        m = np.einsum("ij,ia->ja", P, Am + pi[:, None] * Ed)
        X = np.einsum("ij,iab->jab", P, inner)
        pi = P.T @ pi
        if k + 1 == k_idx[out]:
            pis[out], ms[out], Xs[out] = pi, m, X
            out += 1
    return pis, ms, Xs
