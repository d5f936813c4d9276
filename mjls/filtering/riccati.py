r"""The stationary Markov-jump Kalman filter: the mode-observed H2 optimum, by duality.

With the mode observed, the filter ``dx_hat = A_i x_hat dt + K_i (dy - C_i x_hat dt)``
leaves the error ``e = x - x_hat`` the dynamics ``de = (A_i - K_i C_i) e + (E_i - K_i D_i) w``.
Its stationary moments :math:`Y_i = E[e e^T 1\{r = i\}]` satisfy

.. math::

    (A_i - K_i C_i) Y_i + Y_i (A_i - K_i C_i)^T + \sum_j q_{ji} Y_j
    + \pi_i (E_i - K_i D_i)(E_i - K_i D_i)^T = 0 ,

and the gains that make every :math:`Y_i` smallest solve the filtering coupled algebraic
Riccati equations (Costa, Fragoso and Todorov 2013, ch. 6; Fragoso and Costa 2005).  With
:math:`\tilde Y_i = Y_i / \pi_i` the equations are those of an LQ problem for
:math:`(A_i^T, C_i^T)` on the *time-reversed* chain
:math:`\tilde q_{ij} = \pi_j q_{ji} / \pi_i`, with weights
:math:`Q_i = E_i E_i^T`, :math:`R_i = D_i D_i^T`, :math:`N_i = E_i D_i^T`; so
:func:`mjls.lqr` solves them and :math:`K_i = -K^{LQ\,T}_i`.

This filter is *stationary*: its gains depend on the current mode only.  The Kalman filter
that is told the mode path (:class:`mjls.ModeKalmanFilter`) is time-varying, its
covariance driven by the path, and has a smaller error; the two coincide for one mode,
and the stationary one is the best of the filters whose matrices are indexed by the
current mode, which is the class the LMIs of :func:`mjls.h2_filter` search.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import as_mode_stack
from ..model import MarkovJumpSystem, check_system
from ..riccati import lqr
from ._problem import FilterMatrices

__all__ = ["markov_kalman_filter"]


def markov_kalman_filter(sys: MarkovJumpSystem, estimate: Any, *,
                         measurement_feedthrough: Any) -> FilterMatrices:
    r"""Stationary mode-indexed Kalman filter of a continuous-time MJLS (module docstring).

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time plant; ``w`` enters through ``sys.disturbance``.
    estimate : array_like
        ``L_i`` (r, n), one or per mode: the filter's output is ``L_i x_hat``.
    measurement_feedthrough : array_like
        ``D_i`` (p, q) with ``D_i D_i^T`` positive definite.

    Returns
    -------
    FilterMatrices
        ``A_f,i = A_i - K_i C_i``, ``B_f,i = K_i``, ``C_f,i = L_i``, ``D_f,i = 0``.

    Raises
    ------
    ValueError
        If ``sys`` is not continuous-time or the shapes disagree.
    mjls.InfeasibleError
        If the filtering Riccati equations have no stabilising solution.

    Examples
    --------
    One mode: the steady-state Kalman-Bucy gain, as ``control.lqe`` gives it.

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[0.0]], disturbance=[[1.0, 0.0]])
    >>> f = mjls.markov_kalman_filter(sys, 1.0, measurement_feedthrough=[[0.0, 1.0]])
    >>> round(float(f.B[0, 0, 0]), 6)  # sqrt(2) - 1
    0.414214
    """
    sys = check_system(sys, "sys", time="continuous")
    arrays = sys.stacked
    N, n, p = sys.nmodes, sys.nstates, sys.noutputs
    E = np.asarray(arrays.disturbance)
    D = as_mode_stack(measurement_feedthrough, "measurement_feedthrough", N, (p, E.shape[2]))
    L = as_mode_stack(estimate, "estimate", N, (None, n))
    pi = sys.stationary_distribution()
    Q = np.asarray(sys.generator)
    reversed_chain = (Q.T * pi[None, :]) / pi[:, None]
    At, Ct = np.swapaxes(arrays.A, 1, 2), np.swapaxes(arrays.C, 1, 2)
    dual = MarkovJumpSystem(At, Ct, np.eye(n), reversed_chain)
    Dt = np.swapaxes(D, 1, 2)
    res = lqr(dual, E @ np.swapaxes(E, 1, 2), D @ Dt, E @ Dt)
    K = -np.swapaxes(np.stack(res.gains), 1, 2)
    return FilterMatrices(np.asarray(arrays.A) - K @ arrays.C, K, L,
                          np.zeros((N, L.shape[1], p)))
