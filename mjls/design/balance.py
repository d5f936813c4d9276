r"""Balanced data for the congruence norm LMIs, and the maps back.

An SDP solver works to absolute tolerances, so the same control problem posed in seconds or
in microseconds, in volts or in kilovolts, can be solved or fail.  The norm designs do not
see these units: with a time scale :math:`r` (continuous time), input scales
:math:`s_u` (per input), measurement scales :math:`s_y` (per output, output feedback)
and magnitudes :math:`s_w`, :math:`s_z` of the criterion's input and output, the problem

.. math::

    \tilde A_a = A_a / r,\quad \tilde B_a = B_a \operatorname{diag}(s_u) / r,\quad
    \tilde C^\text{fb}_a = \operatorname{diag}(s_y)^{-1} C^\text{fb}_a,\quad
    \tilde Q = Q / r,\quad \tilde W_a = W_a / (s_w r^{k}),\quad
    \tilde C_{z,a} = C_{z,a} / s_z,\quad
    \tilde D_{u,a} = D_{u,a} \operatorname{diag}(s_u) / s_z

(:math:`k = 1` for the H-infinity disturbance, :math:`1/2` for H2 white noise, :math:`r = 1`
in discrete time) has the gains :math:`\tilde K = \operatorname{diag}(s_u)^{-1} K
\operatorname{diag}(s_y)`, the norms :math:`\|\cdot\| / (s_w s_z)` and the certificates
:math:`\tilde P = r P / s_z^2` of the original one.  The scales are powers of two (exact in
floating point) chosen so that every rate, input column, output row and the criterion's
channels have magnitude about one, as the forward forms do (``_forward``).  No state
similarity: the structural constraint of output feedback depends on the basis.

Data whose scales are all within a factor ``BALANCE_SPREAD`` of one are solved as they
are: the gains of an H-infinity design are a most strictly feasible point, which is not
unique, and a rescaling that the solver does not need would move it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .criteria import BoundedReal

#: Scales within this factor of one leave the data as they are (module docstring).
BALANCE_SPREAD = 16.0


def pow2(x: float) -> float:
    """The power of two nearest to x > 0 (1 for x = 0): an exact floating-point scale."""
    return 2.0 ** round(math.log2(x)) if x > 0 and math.isfinite(x) else 1.0


def _column_scales(M: np.ndarray) -> np.ndarray:
    """Powers of two of the largest Euclidean norm over loop states of each column."""
    return np.array([pow2(x) for x in np.linalg.norm(M, axis=1).max(axis=0)])


class BalancedNorm:
    """A congruence norm formulation solved on balanced data, answering for the original.

    It is a pipeline formulation (``mjls.design``): the inner formulation is built on the
    balanced problem; ``recover``, ``certificate``, ``unit`` and ``level`` are those of the
    original problem, so that the pipeline verifies the gains on the user's data.
    """

    def __init__(self, problem, make) -> None:
        d = problem
        discrete = d.domain.discrete
        rate = 1.0
        if not discrete:
            size = max(np.linalg.norm(d.A, 2, axis=(1, 2)).max(),
                       np.abs(np.diagonal(d.sharing.generators, axis1=1, axis2=2)).max())
            rate = pow2(size)
        self.su = 1.0 / _column_scales(d.B / rate)
        self.sy = (np.ones(d.Cfb.shape[1]) if d.feedback == "state"
                   else _column_scales(np.swapaxes(d.Cfb, 1, 2)))
        hinf = isinstance(d.criterion, BoundedReal)
        W = d.W / (rate if hinf else math.sqrt(rate))
        self.sw = pow2(np.abs(W).max(initial=0.0))
        Du = d.Du * self.su
        self.sz = pow2(max(np.abs(d.Cz).max(initial=0.0), np.abs(Du).max(initial=0.0)))
        self.rate = rate
        sharing = dataclasses.replace(d.sharing, generators=d.sharing.generators / rate)
        scaled = dataclasses.replace(
            d, sharing=sharing, A=d.A / rate, B=d.B * self.su / rate,
            Cfb=d.Cfb / self.sy[:, None], W=W / self.sw, Cz=d.Cz / self.sz,
            Du=Du / self.sz)
        self.inner = make(scaled)
        self.name = self.inner.name
        self.unit = self.inner.unit * self.sw * self.sz

    def needed(self) -> bool:
        """Whether some scale is beyond ``BALANCE_SPREAD`` (else the data are solved as
        they are)."""
        scales = np.concatenate([self.su, self.sy, [self.sw, self.sz, self.rate]])
        return bool(np.any(np.abs(np.log2(scales)) > math.log2(BALANCE_SPREAD)))

    def build(self, cp):
        return self.inner.build(cp)

    def refine(self, cp, solver, solver_options, what) -> float:
        return self.inner.refine(cp, solver, solver_options, what)

    def check(self, checks) -> None:
        self.inner.check(checks)

    def recover(self) -> np.ndarray:
        """The gains of the original problem: ``K = diag(s_u) K~ diag(s_y)^-1``."""
        return self.su[None, :, None] * self.inner.recover() / self.sy[None, None, :]

    def certificate(self) -> np.ndarray:
        """``P = s_z^2 P~ / r``, the certificate of the original problem."""
        return self.inner.certificate() * (self.sz ** 2 / self.rate)

    def level(self, optimum: float) -> float:
        return self.inner.level(optimum)
