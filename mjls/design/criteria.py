r"""What a design asks of the loop: the criterion objects.

* :class:`Stabilising` -- mean-square stability (the paper's SSC, Proposition 2);
* :class:`GuaranteedCost` -- a decay rate :math:`\bar\gamma_1` of :math:`E[V]` with the
  eigenvalues of :math:`P_i` in :math:`[\bar\gamma_2, \bar\gamma_3]`, minimising
  :math:`\gamma_4` (PGC, Proposition 3);
* :class:`Gramian` -- the H2 norm from white noise (the Gramian inequality);
* :class:`BoundedReal` -- the H-infinity norm (the bounded real lemma).

Each says how the loop it judges is built from the gains (:meth:`loop`) and how that loop
is verified by exact analysis, independently of the solver's numbers (:meth:`verify`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .._sdp import FEAS_RTOL, Checks, failure_hint
from .._validation import check_positive
from ..exceptions import SolverError
from ..h2 import h2_norm
from ..hinf import hinf_norm
from ..model import MarkovJumpSystem
from ..moments import StabilityResult, ms_stability


class LyapunovCheck(NamedTuple):
    """The exact checks of a Lyapunov design at every generator of the loop-state chain."""

    P: np.ndarray                        # the certificate, one matrix per loop state
    rates: tuple                         # verified decay rate at each generator
    verdicts: tuple[StabilityResult, ...]
    first: tuple                         # (Qcal, rate) at the nominal generator


class NormCheck(NamedTuple):
    """The exact analysis of a norm design."""

    abscissa: float
    analysis: Any                        # HinfCertificate or None
    norm: float


def _lyapunov_verify(problem, cl: MarkovJumpSystem, P: np.ndarray, what: str, facts,
                     rate: float | None) -> LyapunovCheck:
    """P = S^-1 certifies the recovered loop at every generator; the exact MS test agrees."""
    checks, generators = Checks(), problem.sharing.generators
    rates, verdicts, first = [], [], None
    for v, generator in enumerate(generators):
        at = f" at generator {v}" if len(generators) > 1 else ""
        Qcal, rho = problem.domain.check_certificate(checks, cl.stacked.A, P, generator, at)
        first = (Qcal, rho) if first is None else first
        rates.append(rho)
        if rate is not None:
            checks.require(f"decay rate >= gamma1{at}", rho - rate * (1 - FEAS_RTOL))
        verdict = ms_stability(cl if v == 0 else cl.with_generator(generator))
        checks.require(f"exact mean-square test{at} (abscissa < 0)", -verdict.abscissa)
        verdicts.append(verdict)
    checks.raise_if_failed(what, facts.status, facts.name)
    return LyapunovCheck(P=P, rates=tuple(rates), verdicts=tuple(verdicts), first=first)


@dataclass(frozen=True)
class Stabilising:
    """Mean-square stability, normalised by :math:`S_i \\ge I` (the paper's SSC)."""

    margin: float
    name = "stabilising"

    def loop(self, problem, gains: np.ndarray) -> MarkovJumpSystem:
        return problem.sharing.close(gains)

    def verify(self, problem, cl, P, level, what, facts, solver_options) -> LyapunovCheck:
        return _lyapunov_verify(problem, cl, P, what, facts, None)


@dataclass(frozen=True)
class GuaranteedCost:
    r"""Decay :math:`\bar\gamma_1`, eigenvalue bounds :math:`[\bar\gamma_2, \bar\gamma_3]`."""

    gamma1: float
    gamma2: float
    gamma3: float
    margin: float
    name = "PGC"

    @classmethod
    def checked(cls, gamma1: Any, gamma2: Any, gamma3: Any, margin: float,
                discrete: bool) -> GuaranteedCost:
        g1 = check_positive(gamma1, "gamma1")
        g2 = check_positive(gamma2, "gamma2")
        g3 = check_positive(gamma3, "gamma3")
        if discrete and g1 >= 1:
            raise ValueError(
                "gamma1 must lie in (0, 1) for a discrete-time system (the guaranteed decay "
                f"of E[V] per step, E V_(k+1) <= (1 - gamma1) E V_k + c1), got gamma1 = {g1:g}"
            )
        if g3 < g2:
            raise ValueError(
                "gamma3 must be >= gamma2 (they bound the eigenvalues of P_i, "
                f"alpha1 = gamma3/gamma2 >= 1), got gamma2 = {g2:g}, gamma3 = {g3:g}"
            )
        return cls(g1, g2, g3, margin)

    @property
    def design(self) -> tuple[float, float, float]:
        return self.gamma1, self.gamma2, self.gamma3

    def loop(self, problem, gains: np.ndarray) -> MarkovJumpSystem:
        return problem.sharing.close(gains)

    def verify(self, problem, cl, P, level, what, facts, solver_options) -> LyapunovCheck:
        return _lyapunov_verify(problem, cl, P, what, facts, self.gamma1)

    @staticmethod
    def gamma4(problem, F: np.ndarray) -> float:
        r""":math:`\max_a \|B_a F_{g(a)} D_a\|_F`, the objective at the solution."""
        index = problem.sharing.index
        return float(max((np.linalg.norm(problem.B[a] @ F[index[a]] @ problem.noise[a])
                          for a in range(len(index))), default=0.0))

    def paper_bound(self, gamma4: float) -> float:
        r"""The paper's eq. 41, :math:`\alpha_1 \bar\gamma_3^3 \gamma_4 / \bar\gamma_1`."""
        return (self.gamma3 / self.gamma2) * self.gamma3 ** 3 * gamma4 / self.gamma1


def _performance_loop(problem, gains: np.ndarray, disturbance: bool) -> MarkovJumpSystem:
    """The loop from the criterion's input to z = [C_z x; D_u u] on the loop states."""
    KC = gains[problem.sharing.index] @ problem.Cfb
    Ccl = np.concatenate([problem.Cz, problem.Du @ KC], axis=1)
    K, n = problem.A.shape[:2]
    E = problem.W if disturbance else np.zeros((K, n, 0))
    names = problem.sharing.mode_names
    labels = {} if names is None else {"mode_names": names,
                                       "states": problem.sys.state_labels}
    return MarkovJumpSystem(problem.loop_matrices(gains), E, Ccl, problem.sharing.generator,
                            process_noise=None if disturbance else problem.W,
                            dt=problem.sys.dt, **labels)


def _norm_verify(cl: MarkovJumpSystem, analysis, level: float, rtol: float, what: str,
                 facts) -> NormCheck:
    """The exact MS test and the achieved norm by analysis; SolverError unless <= level.

    The solver promised ``level``; gains that miss it (or do not stabilise) show that its
    answer was numerically wrong, which proves nothing about the problem.
    """
    if analysis is not None:   # hinf_norm runs the exact mean-square test itself
        stable, abscissa = analysis.P is not None, analysis.abscissa
    else:
        verdict = ms_stability(cl)
        stable, abscissa = verdict.stable, verdict.abscissa
    hint = failure_hint("verification", facts.name)
    if not stable:
        raise SolverError(f"{what}: the recovered gains do not stabilise the loop in mean "
                          f"square (abscissa {abscissa:.3g}){hint}", solver=facts.name,
                          status=facts.status)
    achieved = analysis.norm if analysis is not None else h2_norm(cl)
    if not achieved <= level * (1 + rtol):
        raise SolverError(f"{what}: achieved norm {achieved:.6g} (by analysis) exceeds the "
                          f"promised level {level:.6g}{hint}", solver=facts.name,
                          status=facts.status, margin=level * (1 + rtol) - achieved)
    return NormCheck(abscissa=abscissa, analysis=analysis, norm=float(achieved))


@dataclass(frozen=True)
class Gramian:
    """The H2 norm from white noise entering through ``W`` (Gramian inequality)."""

    margin: float
    rtol: float
    name = "H2"
    disturbance = False

    def loop(self, problem, gains: np.ndarray) -> MarkovJumpSystem:
        return _performance_loop(problem, gains, disturbance=False)

    def verify(self, problem, cl, P, level, what, facts, solver_options) -> NormCheck:
        return _norm_verify(cl, None, level, self.rtol, what, facts)


@dataclass(frozen=True)
class BoundedReal:
    """The H-infinity norm from the disturbance ``W`` (bounded real lemma)."""

    margin: float
    rtol: float
    backoff: float
    name = "Hinf"
    disturbance = True

    def loop(self, problem, gains: np.ndarray) -> MarkovJumpSystem:
        return _performance_loop(problem, gains, disturbance=True)

    def verify(self, problem, cl, P, level, what, facts, solver_options) -> NormCheck:
        # The coupled Riccati level tests, not the SDP that found the gains: their upper
        # value is certified in extended precision on balanced data, so the verdict does
        # not depend on the units of the problem, and it is independent of the solver.
        analysis = hinf_norm(cl, method="riccati")
        return _norm_verify(cl, analysis, level, self.rtol, what, facts)
