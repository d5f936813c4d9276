r"""The H2 norm of a mean-square stable Markov jump linear system.

For a closed loop driven by its process noise, :math:`dx = A_i x\,dt + W_i\,dw` in
continuous time (``w`` a standard Wiener process) or
:math:`x_{k+1} = A_i x_k + W_i w_k` in discrete time (``w_k`` independent standard normal),
and a performance output :math:`z = C_i x` (:math:`i = r(t)`), the H2 norm is

.. math::

    \|\mathcal{G}\|_2^2 = \lim_{t \to \infty} E\,|z(t)|^2
    = \sum_i \operatorname{tr}\left(C_i X_i C_i^T\right),

with :math:`X_i = E[x x^T 1\{r = i\}]` the stationary second moments (the mode chain in
its stationary distribution :math:`\pi`), obtained exactly by
:func:`mjls.steady_state_moment`.  Costa, Fragoso and Todorov (2013, ch. 5) in continuous
time and Costa, Fragoso and Marques (2005, ch. 4) in discrete time define the H2 norm as
the energy of the output's responses to an impulse in each noise channel, with the initial
mode drawn from :math:`\pi`, and show that it equals this stationary output power.  For a
single mode it is the H2 norm of python-control's ``control.norm(sys, 2)`` with input
matrix ``W`` and output matrix ``C``.

The H2 norm is finite exactly when the loop is mean-square stable; :func:`h2_norm` returns
``inf`` otherwise, as ``control.norm`` does for unstable systems.  Stability is proven by
the coupled Lyapunov certificate of ``mjls._lyapunov``, never inferred from an overflow:
the output and noise matrices are scaled to unit size before the solve and the scales
multiplied back at the end, so an H2 norm that is finite in floating point is returned
whatever the size of ``C`` or ``W``, and one that is not raises ``OverflowError``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._lyapunov import certified_stationary
from ._validation import as_mode_stack
from .model import MarkovJumpSystem, check_system
from .moments import ms_stability

__all__ = ["h2_norm"]


def h2_norm(cl: MarkovJumpSystem, output: Any = None) -> float:
    r"""H2 norm of a closed loop: the stationary root-mean-square of its output.

    Defined (module docstring) as :math:`\sqrt{\lim_{t\to\infty} E|z(t)|^2}` for
    :math:`z = C_i x`, the loop driven by its process noise ``cl.process_noise`` (for a loop
    made by :meth:`MarkovJumpSystem.feedback` that includes the measurement noise through
    the gains) with the mode chain stationary (Costa, Fragoso and Todorov 2013, ch. 5;
    Costa, Fragoso and Marques 2005, ch. 4).  Continuous or discrete time by ``cl.dt``;
    in discrete time the noise has unit covariance per step.

    Parameters
    ----------
    cl : MarkovJumpSystem
        The system with zero control input (usually a closed loop).
    output : array_like, optional
        Performance output matrix (r, n), one for all modes or a sequence of N; default
        the system's own output matrices ``C_i``.  For the LQ cost use
        ``[[Q^(1/2)], [R^(1/2) K_i]]``.

    Returns
    -------
    float
        The H2 norm; ``inf`` if ``cl`` is not mean-square stable.

    Raises
    ------
    ValueError
        If ``cl`` is not a MarkovJumpSystem or ``output`` has the wrong shape.
    OverflowError
        If the (finite) H2 norm is larger than the largest float.

    Examples
    --------
    One mode gives the H2 norm of the linear system (compare ``control.norm``):

    >>> import numpy as np, control, mjls
    >>> A, W = np.array([[-1.0, 1.0], [0.0, -2.0]]), np.array([[0.0], [1.0]])
    >>> cl = mjls.MarkovJumpSystem(A, np.zeros((2, 0)), [[1.0, 0.0]], [[0.0]],
    ...                            process_noise=W)
    >>> print(f"{mjls.h2_norm(cl):.6f} {control.norm(control.ss(A, W, [[1, 0]], 0), 2):.6f}")
    0.288675 0.288675
    """
    check_system(cl, "cl")
    C = cl.stacked.C if output is None else as_mode_stack(output, "output", cl.nmodes,
                                                          (None, cl.nstates))
    G = cl.stacked.process_noise
    c_scale, g_scale = _scale(C), _scale(G)
    unit = MarkovJumpSystem(cl.stacked.A, np.zeros((cl.nstates, 0)), np.eye(cl.nstates),
                            cl.generator, process_noise=G / g_scale, dt=cl.dt)
    X, sign = certified_stationary(unit, unit.stationary_distribution())
    if sign == 0:
        sign = 1 if ms_stability(cl).stable else -1
    if sign < 0:
        return math.inf
    Cu = C / c_scale
    root = math.sqrt(max(float(np.einsum("iab,ibc,iac->", Cu, X, Cu)), 0.0))
    with np.errstate(over="raise"):
        try:
            return float(np.float64(root) * c_scale * g_scale)
        except FloatingPointError:
            raise OverflowError(
                f"the H2 norm of cl exceeds the floating-point range (it is {root:.4g} "
                f"times {c_scale:.4g} times {g_scale:.4g})") from None


def _scale(M: np.ndarray) -> float:
    """The largest magnitude in M (1 if M is zero): a scale to divide out before squaring."""
    top = float(np.abs(M).max()) if M.size else 0.0
    return top if top > 0 else 1.0
