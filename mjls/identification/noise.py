r"""Per-mode measurement-noise intensities from the residuals of a log with ground truth.

With ground truth, the residuals :math:`e_k = y_k - C_{r_k} x_k` of the :math:`n_i`
samples in mode ``i`` are independent :math:`N(0, R_i / h)`, so
:math:`\hat R_i = (h / n_i) \sum_k e_k e_k^T` is the maximum-likelihood intensity and
:math:`n_i \hat R_{i,jj} / R_{i,jj} \sim \chi^2(n_i)` gives exact intervals for its
diagonal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.special

from .._validation import as_mode_stack, check_flag
from ._common import check_level, html_block, matrix_html
from .generator import sample_period
from .log import PerceptionLog

__all__ = ["NoiseFit", "fit_noise"]


@dataclass(frozen=True, eq=False, repr=False)
class NoiseFit:
    """Fitted measurement-noise intensities per mode (from :func:`fit_noise`).

    Attributes
    ----------
    intensity : ndarray, shape (N, p, p)
        Maximum-likelihood intensity ``R_i = D_i D_i^T`` (per-sample covariance times h).
    lower, upper : ndarray, shape (N, p)
        Chi-square confidence bounds of the diagonal intensities ``R_i[j, j]``.
    noise : ndarray, shape (N, p, p)
        A noise gain for the model: the symmetric square root of ``intensity`` (diagonal
        square roots when the intensity is diagonal).  Pass ``list(fit.noise)`` as
        ``noise=`` to :class:`MarkovJumpSystem`.
    residual_mean : ndarray, shape (N, p)
        Mean residual per mode: the model assumes zero; a value many standard errors
        away signals a detector bias.
    nsamples : ndarray of int, shape (N,)
        Samples in each mode.
    dt : float
        Sample period h.
    confidence : float

    Examples
    --------
    >>> import numpy as np, mjls
    >>> log = mjls.PerceptionLog([0.0, 0.1, 0.2, 0.3], [0, 1, 0, 1],
    ...                          measurement=[[0.1, -0.1, 0.3, -0.2]], truth=[[0, 0, 0, 0]])
    >>> fit = mjls.fit_noise(log, [[1.0]])
    >>> fit.nsamples.tolist(), fit.intensity[:, 0, 0].round(4).tolist()  # h * mean e^2
    ([2, 2], [0.005, 0.0025])
    >>> fit
    NoiseFit: 2 modes, 1 channel, dt = 0.1 s, intervals at 95 %
      mode 0 (2 samples): R[0,0] = 0.005  [0.001355, 0.1975]
      mode 1 (2 samples): R[0,0] = 0.0025  [0.0006777, 0.09874]
    """

    intensity: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    noise: np.ndarray
    residual_mean: np.ndarray
    nsamples: np.ndarray
    dt: float
    confidence: float

    def _title(self) -> str:
        N, p = self.intensity.shape[:2]
        return (f"NoiseFit: {N} modes, {p} channel{'' if p == 1 else 's'}, dt = {self.dt:.4g} s, "
                f"intervals at {100 * self.confidence:.4g} %")

    def _rows(self) -> list[tuple[str, str]]:
        return [(f"mode {i} ({self.nsamples[i]} samples)", "  ".join(
            f"R[{j},{j}] = {self.intensity[i, j, j]:.4g}  [{self.lower[i, j]:.4g}, "
            f"{self.upper[i, j]:.4g}]" for j in range(self.intensity.shape[1])))
            for i in range(self.intensity.shape[0])]

    def __repr__(self) -> str:
        return "\n".join([self._title()] + [f"  {k}: {v}" for k, v in self._rows()])

    def _repr_html_(self) -> str:
        mats = [(f"R[{i}]", matrix_html(R)) for i, R in enumerate(self.intensity)]
        return html_block(self._title(), [*self._rows(), *mats])


def fit_noise(
    log: PerceptionLog, C: Any, *, confidence: float = 0.95, diagonal: bool = False
) -> NoiseFit:
    r"""Per-mode measurement-noise intensities from the residuals ``y - C_i x``.

    In the white-noise convention of the theory page a sample's noise has covariance
    ``R_i / h``; the estimate is :math:`\hat R_i = (h / n_i) \sum_k e_k e_k^T` over the
    :math:`n_i` samples in mode ``i`` (the mean is known to be zero), and
    :math:`n_i \hat R_{i,jj} / R_{i,jj} \sim \chi^2(n_i)` gives the intervals.

    Parameters
    ----------
    log : PerceptionLog
        A uniformly sampled log with ``measurement`` (p, T) and ``truth`` (n, T).
    C : array_like
        Output matrices: one (p, n) array or a sequence of N (e.g. ``sys.C``).
    confidence : float
        Level of the intervals, in (0, 1).
    diagonal : bool
        Treat the measured channels as independent: the off-diagonal intensities are set
        to zero (their sample values are only noise when the sensor's channels are
        independent, and a design would otherwise try to use the spurious correlation).

    Returns
    -------
    NoiseFit

    Raises
    ------
    ValueError
        If the log has no measurement or truth, is not uniformly sampled, a mode has no
        samples, or ``C`` does not match.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> ctrl = mjls.StaticGain([[[0, -2.52]], [[-2.61, -1.76]]], sample_period=0.05)
    >>> res = mjls.simulate(sys, np.arange(0, 60, 0.05), [-5, -4], 1, rng=2,
    ...                     controller=ctrl)
    >>> log = mjls.PerceptionLog.from_simulation(res)
    >>> fit = mjls.fit_noise(log, sys.C)
    >>> int(fit.nsamples.sum()), fit.intensity.shape
    (1200, (2, 2, 2))
    >>> bool(abs(fit.intensity[1, 1, 1] / 0.5**2 - 1) < 0.2)  # standard error 4 %
    True
    """
    if not isinstance(log, PerceptionLog):
        raise ValueError(f"log must be a PerceptionLog, got {type(log).__name__}")
    if log.measurement is None or log.truth is None:
        missing = "measurement" if log.measurement is None else "truth"
        raise ValueError(f"fit_noise needs log.measurement and log.truth; log.{missing} is None")
    confidence = check_level(confidence)
    diagonal = check_flag(diagonal, "diagonal")
    h = sample_period(log, "fit_noise")
    N = log.nmodes
    p, n = log.measurement.shape[0], log.truth.shape[0]
    Cs = as_mode_stack(C, "C", N, (p, n))
    e = log.measurement.T - np.einsum("kpn,nk->kp", Cs[log.mode], log.truth)
    nsamples = np.bincount(log.mode, minlength=N)
    empty = np.flatnonzero(nsamples == 0)
    if empty.size:
        raise ValueError(
            f"log has no samples in mode {empty[0]} ({log.mode_names[empty[0]]!r}); its "
            "noise cannot be estimated"
        )
    R = np.stack([h * e[log.mode == i].T @ e[log.mode == i] / nsamples[i] for i in range(N)])
    if diagonal:
        R = R * np.eye(p)
    mean = np.stack([e[log.mode == i].mean(axis=0) for i in range(N)])
    alpha = 1 - confidence
    diag = np.diagonal(R, axis1=1, axis2=2)
    # Chi-square quantiles with nsamples degrees of freedom: 2 x inverse regularised gamma.
    upper_q = 2 * scipy.special.gammainccinv(nsamples / 2, alpha / 2)
    lower_q = 2 * scipy.special.gammaincinv(nsamples / 2, alpha / 2)
    lower = nsamples[:, None] * diag / upper_q[:, None]
    upper = nsamples[:, None] * diag / lower_q[:, None]
    w, V = np.linalg.eigh(R)
    root = np.einsum("kij,kj,klj->kil", V, np.sqrt(np.clip(w, 0.0, None)), V)
    for arr in (R, lower, upper, root, mean, nsamples):
        arr.setflags(write=False)
    return NoiseFit(R, lower, upper, root, mean, nsamples, h, float(confidence))


