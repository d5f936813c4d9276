r"""Maximum-likelihood generators from event logs and from sampled logs, with intervals.

:func:`fit_generator` dispatches to one estimator per observation model:
:func:`_fit_event_log` (exact jump times, closed form) and :func:`_fit_sampled_log`
(the mode seen every ``h`` seconds, the likelihood of :math:`e^{Qh}` maximised
numerically).  The equations and references are in the docstring of
:mod:`mjls.identification`.

When is a sampled log informative?
----------------------------------
If the chain forgets its mode within one sample, consecutive samples are independent
draws from the stationary distribution :math:`\pi`: the transition matrix is the rank-one
:math:`P = \mathbf 1 \pi^T`, the limit of :math:`e^{Qh}` as every rate grows without
bound, and the data carry no information on the rates beyond :math:`\pi`.  A sampled fit
is accepted only if the log shows memory: the likelihood-ratio statistic

.. math::

    \Lambda = 2 \Big[\ell(\hat Q) - \sum_{ij} n_{ij} \log \hat\pi_j\Big],
    \qquad \hat\pi_j = \frac{\sum_i n_{ij}}{\sum_{ij} n_{ij}},

of the fitted generator against the best memoryless chain must exceed the
:math:`\chi^2` quantile with :math:`(N-1)^2` degrees of freedom (the parameters
:math:`N(N-1)` of a generator minus the :math:`N-1` of :math:`\pi`) at significance
``min(MEMORY_ALPHA, 1 - confidence)``.  Below it the memoryless chain explains the log as
well as any generator, the upper confidence bounds of the rates are infinite, and the fit
raises instead of reporting a finite interval.  Independently, a fit whose rates or
relaxation rate reach ``RATE_CEILING / h`` (the maximiser runs to the memoryless
boundary, as for a log whose consecutive modes are anti-correlated, which no generator
produces) raises the same error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.special

from .._chain import sample_on_grid, sample_path
from .._validation import check_flag, check_int
from ._common import (
    SAMPLE_RTOL,
    assemble,
    check_level,
    diagonal_bounds,
    html_block,
    matrix_html,
    off_diagonal,
)
from .log import PerceptionLog

__all__ = ["GeneratorFit", "fit_generator"]

#: Sampled fits search rates in [RATE_FLOOR / duration, RATE_CEILING / h]: below the floor
#: a rate predicts far fewer than one jump over the whole log (it is reported as 0).  When a
#: rate, or the fastest relaxation rate of the fitted chain (largest -Re of an eigenvalue of
#: Q), reaches RATE_CEILING / h, the chain forgets its mode within one sample up to a
#: factor exp(-10) = 5e-5 and the rates are not identifiable: the fit raises.
RATE_FLOOR = 1e-6
RATE_CEILING = 10.0

#: Significance of the likelihood-ratio test that a sampled log has memory (module
#: docstring); the test runs at ``min(MEMORY_ALPHA, 1 - confidence)``.
MEMORY_ALPHA = 1e-3

#: The observed information counts as singular below this ratio of its extreme eigenvalues.
INFORMATION_RCOND = 1e-8

#: Step in log-rate of the finite differences that give the observed information.
HESSIAN_STEP = 1e-6


@dataclass(frozen=True, eq=False, repr=False)
class GeneratorFit:
    """A fitted generator with confidence intervals (from :func:`fit_generator`).

    Attributes
    ----------
    generator : ndarray, shape (N, N)
        Maximum-likelihood generator ``Q`` (``Q[i, j]``: rate i -> j).
    lower, upper : ndarray, shape (N, N)
        Confidence bounds of each off-diagonal rate; on the diagonal the bounds that the
        row sums imply (``lower[i, i] = -sum_j upper[i, j]``).
    stderr : ndarray, shape (N, N)
        Standard errors (the diagonal from the covariance of the row's rates).
    covariance : ndarray, shape (k, k)
        Covariance of the off-diagonal rates in the order of ``pairs``.
    pairs : tuple of (int, int)
        The off-diagonal positions, row by row.
    counts : ndarray of int, shape (N, N)
        Observed transitions: jumps ``i -> j`` (event log) or consecutive sample pairs
        (sampled log, diagonal included).
    exposure : ndarray, shape (N,)
        Time spent in each mode (``h`` times the samples in it for a sampled log).
    loglik : float
        Maximised log-likelihood.
    observation : {'continuous', 'sampled'}
    interval : {'fisher', 'bootstrap'}
    confidence : float
        Level of each rate's interval (``simultaneous`` already applied).
    dt : float or None
        Sample period of a sampled log.

    Examples
    --------
    >>> import mjls
    >>> log = mjls.PerceptionLog([0, 1, 3, 3.5, 6], [0, 1, 0, 1, 1])  # an event log
    >>> fit = mjls.fit_generator(log, observation="continuous")
    >>> fit.counts.tolist(), fit.exposure.tolist()
    ([[0, 2], [1, 0]], [1.5, 4.5])
    >>> print(fit.generator.round(3))
    [[-1.333  1.333]
     [ 0.222 -0.222]]
    >>> fit
    GeneratorFit: 2 modes, continuous observation, fisher intervals at 95 %
      q[0,1] = 1.333  [0.3335, 5.331]
      q[1,0] = 0.2222  [0.0313, 1.578]
    """

    generator: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    stderr: np.ndarray
    covariance: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    counts: np.ndarray
    exposure: np.ndarray
    loglik: float
    observation: str
    interval: str
    confidence: float
    dt: float | None

    def _title(self) -> str:
        return (f"GeneratorFit: {self.generator.shape[0]} modes, {self.observation} "
                f"observation, {self.interval} intervals at {100 * self.confidence:.4g} %")

    def _rate_rows(self) -> list[tuple[str, str]]:
        return [(f"q[{i},{j}]", f"{self.generator[i, j]:.4g}  "
                 f"[{self.lower[i, j]:.4g}, {self.upper[i, j]:.4g}]") for i, j in self.pairs]

    def __repr__(self) -> str:
        return "\n".join([self._title()] + [f"  {k} = {v}" for k, v in self._rate_rows()])

    __str__ = __repr__

    def _repr_html_(self) -> str:
        return html_block(self._title(), [*self._rate_rows(),
                                          ("generator", matrix_html(self.generator))])


class _Estimate(NamedTuple):
    """What one estimator returns to :func:`fit_generator`."""

    rates: np.ndarray          # (k,) off-diagonal rates in the order of the pairs
    counts: np.ndarray
    exposure: np.ndarray
    loglik: float
    cov: np.ndarray            # (k, k) covariance of the rates
    se_log: np.ndarray         # (k,) standard errors of the log-rates (inf where unknown)
    positive: np.ndarray       # (k,) rates estimated > 0
    h: float | None


def sample_period(log: PerceptionLog, purpose: str) -> float:
    """The log's uniform sample period, or a ``ValueError`` naming ``purpose``."""
    h = log.dt
    if h is None:
        steps = np.diff(log.time)
        raise ValueError(
            f"{purpose} needs a uniformly sampled log (steps within {SAMPLE_RTOL:g} of the "
            f"mean), got steps from {steps.min():g} to {steps.max():g} s"
        )
    return h


def _continuous_stats(log: PerceptionLog) -> tuple[np.ndarray, np.ndarray]:
    N = log.nmodes
    held = np.bincount(log.mode[:-1], weights=np.diff(log.time), minlength=N)
    counts = np.zeros((N, N), dtype=int)
    np.add.at(counts, (log.mode[:-1], log.mode[1:]), 1)
    np.fill_diagonal(counts, 0)
    return counts, held


def _sampled_counts(modes: np.ndarray, N: int) -> np.ndarray:
    return np.bincount(modes[:-1] * N + modes[1:], minlength=N * N).reshape(N, N)


def _check_exposure(exposure: np.ndarray, names: Sequence[str]) -> None:
    empty = np.flatnonzero(exposure <= 0)
    if empty.size:
        i = empty[0]
        raise ValueError(
            f"log never occupies mode {i} ({names[i]!r}) before its last row: the rates out "
            "of that mode cannot be estimated"
        )


def _sampled_loglik(
    theta: np.ndarray, counts: np.ndarray, h: float, pairs
) -> tuple[float, np.ndarray]:
    """Log-likelihood sum n_ij log [expm(Q h)]_ij and its gradient in theta = log q."""
    N = counts.shape[0]
    q = np.exp(theta)
    A = assemble(N, pairs, q) * h
    P = scipy.linalg.expm(A)
    seen = counts > 0
    if np.any(P[seen] <= 0):
        return -np.inf, np.zeros_like(theta)
    ll = float(np.sum(counts[seen] * np.log(P[seen])))
    W = np.where(seen, counts / np.where(seen, P, 1.0), 0.0)
    # d ll = <W, L(A)[h dQ]> = <h L(A^T)[W], dQ> with L the Frechet derivative of expm;
    # L(A^T)[W] is the upper-right block of expm([[A^T, W], [0, A^T]]) (Van Loan 1978).
    block = np.block([[A.T, W], [np.zeros((N, N)), A.T]])
    G = h * scipy.linalg.expm(block)[:N, N:]
    rows, cols = np.array(pairs).T
    return ll, q * (G[rows, cols] - G[rows, rows])


def _sampled_start(counts: np.ndarray, h: float, lo: float, hi: float, pairs) -> np.ndarray:
    """Documented starting rates: log of the empirical transition matrix, else counts."""
    P = counts / counts.sum(axis=1, keepdims=True)
    eig = np.linalg.eigvals(P)
    rows, cols = np.array(pairs).T
    if not np.any((np.abs(eig.imag) < 1e-12) & (eig.real <= 1e-12)):
        L = scipy.linalg.logm(P)
        if np.max(np.abs(np.imag(L))) < 1e-9 * max(1.0, np.max(np.abs(L))):
            return np.clip(np.real(L)[rows, cols] / h, lo, hi)
    return np.clip(counts[rows, cols] / (h * counts.sum(axis=1)[rows]), lo, hi)


def memory_statistic(counts: np.ndarray, loglik: float) -> float:
    """Likelihood-ratio statistic of a fit against the best memoryless chain."""
    pi = counts.sum(axis=0) / counts.sum()
    seen = counts > 0
    ll0 = float(np.sum(counts[seen] * np.log(np.broadcast_to(pi, counts.shape)[seen])))
    return 2.0 * (loglik - ll0)


def _forgets(detail: str) -> ValueError:
    return ValueError(
        f"the estimate forgets its mode within one sample ({detail}): the log is sampled "
        "too coarsely to identify the rates"
    )


def _check_memory(rates, theta, hi, counts, h, loglik, alpha) -> None:
    """Raise unless the fitted chain remembers its mode over one sample (module docstring)."""
    N = counts.shape[0]
    relaxation = -np.min(np.linalg.eigvals(assemble(N, off_diagonal(N), rates)).real) * h
    if relaxation >= RATE_CEILING * (1 - 1e-6) or np.any(theta >= np.log(hi) - 1e-6):
        raise _forgets(f"fastest relaxation rate times h = {relaxation:.3g}, limit "
                       f"RATE_CEILING = {RATE_CEILING:g}")
    stat = memory_statistic(counts, loglik)
    # Upper alpha quantile of chi-square with (N - 1)^2 degrees of freedom.
    threshold = 2 * scipy.special.gammainccinv((N - 1) ** 2 / 2, alpha)
    if not stat > threshold:
        raise _forgets(
            f"likelihood ratio against independent modes at every sample {stat:.3g}, below "
            f"the chi-square({(N - 1) ** 2}) threshold {threshold:.3g} at significance "
            f"{alpha:.3g}")


def _fit_sampled(counts: np.ndarray, h: float, duration: float, alpha: float):
    """Rates, log-rates, free mask and log-likelihood of the sampled MLE (raises if memoryless)."""
    N = counts.shape[0]
    pairs = off_diagonal(N)
    lo, hi = RATE_FLOOR / duration, RATE_CEILING / h
    theta0 = np.log(_sampled_start(counts, h, lo, hi, pairs))
    scale = counts.sum()

    def objective(theta):
        ll, g = _sampled_loglik(theta, counts, h, pairs)
        return -ll / scale, -g / scale

    res = scipy.optimize.minimize(
        objective, theta0, jac=True, method="L-BFGS-B",
        bounds=[(np.log(lo), np.log(hi))] * len(pairs),
        options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 2000},
    )
    theta = res.x
    at_floor = theta <= np.log(lo) + 1e-6
    free = ~at_floor
    if not res.success and np.max(np.abs(res.jac[free]), initial=0.0) > 1e-6:
        raise RuntimeError(f"maximising the sampled likelihood failed: {res.message}")
    rates = np.where(at_floor, 0.0, np.exp(theta))
    ll = -float(res.fun) * scale
    _check_memory(rates, theta, hi, counts, h, ll, alpha)
    return rates, theta, free, ll


def _observed_information(theta: np.ndarray, free: np.ndarray, counts, h, pairs) -> np.ndarray:
    """Minus the Hessian of the sampled log-likelihood in the free log-rates.

    Forward differences of the exact gradient (step ``HESSIAN_STEP`` in log-rate, a
    relative error of that order in the information, far below its sampling error).
    """
    idx = np.flatnonzero(free)

    def gradient(z: np.ndarray) -> np.ndarray:
        full = theta.copy()
        full[idx] = z
        return _sampled_loglik(full, counts, h, pairs)[1][idx]

    H = -np.atleast_2d(scipy.optimize.approx_fprime(theta[idx], gradient, HESSIAN_STEP))
    return (H + H.T) / 2


def _fit_event_log(log: PerceptionLog) -> _Estimate:
    """Closed-form MLE ``N_ij / T_i`` of an event log and its log-scale standard errors."""
    pairs = off_diagonal(log.nmodes)
    rows, cols = np.array(pairs).T
    counts, exposure = _continuous_stats(log)
    _check_exposure(exposure, log.mode_names)
    n = counts[rows, cols]
    rates = n / exposure[rows]
    positive = rates > 0
    ll = float(np.sum(n[positive] * np.log(rates[positive])) - np.sum(rates * exposure[rows]))
    cov = np.diag(n / exposure[rows] ** 2)
    se_log = np.where(positive, 1 / np.sqrt(np.maximum(n, 1)), np.inf)
    return _Estimate(rates, counts, exposure, ll, cov, se_log, positive, None)


def _fit_sampled_log(log: PerceptionLog, fisher: bool, alpha: float) -> _Estimate:
    """Numerical MLE of a sampled log and, for ``fisher``, its observed information."""
    N = log.nmodes
    pairs = off_diagonal(N)
    k = len(pairs)
    h = sample_period(log, "observation='sampled'")
    counts = _sampled_counts(log.mode, N)
    exposure = h * counts.sum(axis=1)
    _check_exposure(exposure, log.mode_names)
    rates, theta, free, ll = _fit_sampled(counts, h, log.duration, alpha)
    cov = np.zeros((k, k))
    se_log = np.full(k, np.inf)
    if fisher and np.any(free):
        H = _observed_information(theta, free, counts, h, pairs)
        eig = np.linalg.eigvalsh(H)
        if eig[0] <= INFORMATION_RCOND * eig[-1]:
            raise ValueError(
                "the observed information of the sampled likelihood is singular (smallest "
                f"to largest eigenvalue {eig[0] / eig[-1]:.2g}): some combination of rates "
                "is not identifiable from this log"
            )
        cov_theta = np.linalg.inv(H)
        idx = np.flatnonzero(free)
        se_log[idx] = np.sqrt(np.diag(cov_theta))
        cov[np.ix_(idx, idx)] = cov_theta * np.outer(rates[idx], rates[idx])
    return _Estimate(rates, counts, exposure, ll, cov, se_log, free, h)


def _bootstrap(log, Q, observation, h, n_boot, alpha, rng) -> np.ndarray:
    """Rates refitted on ``n_boot`` logs simulated from ``Q`` (shape (n_boot, k))."""
    N = Q.shape[0]
    pairs = off_diagonal(N)
    rows, cols = np.array(pairs).T
    start = np.eye(N)[log.mode[0]]
    reps = np.empty((n_boot, len(pairs)))
    if observation == "continuous":
        for b in range(n_boot):
            times, modes = sample_path(Q, 0.0, log.duration, start, rng)
            counts, held = _continuous_stats(PerceptionLog(
                np.append(times, log.duration), np.append(modes, modes[-1]),
                mode_names=log.mode_names))
            _check_replicate(held)
            reps[b] = counts[rows, cols] / held[rows]
        return reps
    # The sampled chain is the skeleton of the continuous one: sample it exactly.
    modes = sample_on_grid(Q, log.time, int(log.mode[0]), n_boot, rng)
    for b in range(n_boot):
        c = _sampled_counts(modes[b], N)
        _check_replicate(c.sum(axis=1))
        try:
            reps[b] = _fit_sampled(c, h, log.duration, alpha)[0]
        except ValueError as exc:
            raise ValueError(f"a bootstrap replicate is not identifiable, so the bootstrap "
                             f"upper bounds are not finite: {exc}") from None
    return reps


def _check_replicate(exposure: np.ndarray) -> None:
    if np.any(exposure == 0):
        raise ValueError(
            f"a bootstrap log never occupies mode {int(np.flatnonzero(exposure == 0)[0])}: "
            "the log is too short for a bootstrap; use interval='fisher'"
        )


def _check_arguments(log, observation, confidence, simultaneous, interval, n_boot) -> float:
    if not isinstance(log, PerceptionLog):
        raise ValueError(f"log must be a PerceptionLog, got {type(log).__name__}")
    if observation not in ("sampled", "continuous"):
        raise ValueError(f"observation must be 'sampled' or 'continuous', got {observation!r}")
    if interval not in ("fisher", "bootstrap"):
        raise ValueError(f"interval must be 'fisher' or 'bootstrap', got {interval!r}")
    confidence = check_level(confidence)
    check_flag(simultaneous, "simultaneous")
    if interval == "bootstrap":
        check_int(n_boot, "n_boot", 20)
    if log.nmodes < 2:
        raise ValueError("log has a single mode: there are no rates to estimate")
    return confidence


def _result(log, est, lower, upper, cov, observation, interval, level) -> GeneratorFit:
    N = log.nmodes
    pairs = off_diagonal(N)
    rows, cols = np.array(pairs).T
    generator = assemble(N, pairs, est.rates)
    lo_m, up_m = diagonal_bounds(assemble(N, pairs, lower), assemble(N, pairs, upper))
    stderr = np.zeros((N, N))
    stderr[rows, cols] = np.sqrt(np.diag(cov))
    for i in range(N):
        in_row = rows == i
        stderr[i, i] = np.sqrt(cov[np.ix_(in_row, in_row)].sum())
    for arr in (generator, lo_m, up_m, stderr, cov, est.counts, est.exposure):
        arr.setflags(write=False)
    return GeneratorFit(generator, lo_m, up_m, stderr, cov, pairs, est.counts, est.exposure,
                        est.loglik, observation, interval, float(level), est.h)


def fit_generator(
    log: PerceptionLog,
    *,
    observation: Literal["sampled", "continuous"] = "sampled",
    confidence: float = 0.95,
    simultaneous: bool = False,
    interval: Literal["fisher", "bootstrap"] = "fisher",
    n_boot: int = 200,
    rng: int | np.random.Generator | None = None,
) -> GeneratorFit:
    r"""Maximum-likelihood generator of the mode chain, with confidence intervals.

    Parameters
    ----------
    log : PerceptionLog
        The detector log (only ``time`` and ``mode`` are used).
    observation : {'sampled', 'continuous'}
        ``'sampled'``: the mode is observed every ``h`` seconds (uniform times) and the
        likelihood of :math:`e^{Qh}` is maximised numerically.  ``'continuous'``: an event
        log whose rows are the exact jump times (mode held until the next row, last row
        closing the window); closed form :math:`N_{ij} / T_i`.
    confidence : float
        Level of the intervals, in (0, 1).
    simultaneous : bool
        Widen each rate's interval to level ``1 - (1 - confidence) / k`` (Bonferroni over
        the ``k = N (N - 1)`` rates) so that the box they form covers all rates together
        with probability at least about ``confidence``.
    interval : {'fisher', 'bootstrap'}
        ``'fisher'``: log-scale Wald intervals from the observed information (closed form
        for an event log, numerical Hessian for a sampled one).  ``'bootstrap'``:
        percentile intervals over ``n_boot`` logs of the same length simulated from the
        estimate and refitted with the same estimator.
    n_boot : int
        Bootstrap replicates.
    rng : int or numpy.random.Generator, optional
        Seed for the bootstrap.

    Returns
    -------
    GeneratorFit

    Raises
    ------
    ValueError
        If a mode is never occupied, a sampled log is not uniform, a sampled log shows no
        memory from one sample to the next (the likelihood-ratio test of
        :mod:`mjls.identification.generator`) or a rate reaches ``RATE_CEILING / h``,
        or an argument is out of range.
    RuntimeError
        If the numerical maximisation fails.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(0, 0, 1, [[-4, 4], [0.5, -0.5]])
    >>> events = mjls.simulate_jumps(sys, 2000.0, initial_mode=1, rng=1)
    >>> print(mjls.fit_generator(events, observation="continuous"))
    GeneratorFit: 2 modes, continuous observation, fisher intervals at 95 %
      q[0,1] = 3.925  [3.676, 4.192]
      q[1,0] = 0.5006  [0.4688, 0.5347]

    The same chain sampled at 10 Hz (a simulation of ``sys`` gives the modes); the
    standard errors are about 5 %:

    >>> import numpy as np
    >>> res = mjls.simulate(sys, np.arange(0, 1000, 0.1), [0.0], 1, rng=1)
    >>> fit = mjls.fit_generator(mjls.PerceptionLog.from_simulation(res))
    >>> int(fit.counts.sum()), round(fit.dt, 6)
    (9999, 0.1)
    >>> bool(np.all(np.abs(fit.generator / sys.generator - 1) < 0.25))
    True
    """
    confidence = _check_arguments(log, observation, confidence, simultaneous, interval, n_boot)
    pairs = off_diagonal(log.nmodes)
    level = 1 - (1 - confidence) / len(pairs) if simultaneous else confidence
    alpha = 1 - level
    memory_alpha = min(MEMORY_ALPHA, alpha)
    if observation == "continuous":
        est = _fit_event_log(log)
    else:
        est = _fit_sampled_log(log, interval == "fisher", memory_alpha)
    rows = np.array(pairs)[:, 0]
    # -ndtri(alpha / 2): the upper alpha / 2 quantile of the standard normal.
    spread = np.exp(-scipy.special.ndtri(alpha / 2) * np.where(est.positive, est.se_log, 0.0))
    lower = np.where(est.positive, est.rates / spread, 0.0)
    upper = np.where(est.positive, est.rates * spread, -np.log(alpha / 2) / est.exposure[rows])
    cov = est.cov
    if interval == "bootstrap":
        Q = assemble(log.nmodes, pairs, est.rates)
        reps = _bootstrap(log, Q, observation, est.h, n_boot, memory_alpha,
                          np.random.default_rng(rng))
        cov = np.atleast_2d(np.cov(reps, rowvar=False))
        lo_b, up_b = np.quantile(reps, [alpha / 2, 1 - alpha / 2], axis=0)
        lower = np.where(est.positive, lo_b, 0.0)
        upper = np.where(est.positive, up_b, upper)
    return _result(log, est, lower, upper, cov, observation, interval, level)
