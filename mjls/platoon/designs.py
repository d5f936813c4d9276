r"""The platoon's controllers: who knows which perception flag, and how the gains are found.

Every linear design is mode-dependent static output feedback ``u = K_i y`` on the joint
mode ``i`` of the :func:`~mjls.platoon.platoon_chain`; they differ in what the gain of
follower k may depend on:

``isolated``
    Every follower uses the single-car PGC gains of the ACC study
    (:func:`mjls.acc.setting.pgc_design`: Proposition 2 of the paper on the one-car model,
    designed without the platoon in view), indexed by its own flag.  The joint gain is
    block-diagonal, block k = the ACC gain of flag ``factors[i, k]``.
``decentralised``
    Block-diagonal as well, block k depending on follower k's flag only, but tuned on the
    whole platoon by :func:`mjls.tune` with :meth:`mjls.GainStructure.decentralised`
    (:func:`decentralised_design`): the H2 cost with the PGC decay rate, or H-infinity.
``centralised``
    A full gain per joint mode (every car knows every flag and every measurement), by
    :func:`mjls.pgc_synthesis` on the platoon: the bound on what information buys.

A design is returned only after the exact mean-square test of :func:`mjls.ms_stability`
(for own-flag loops its equivalent on the followers' own loops,
:func:`mjls.platoon.cascade.loop_stability`) passed on its loop with the design model (the
low-misdetection platoon, as in the ACC study: the designer does not know the weather).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .._validation import check_int, check_option
from ..acc.setting import LQ_WEIGHTS, PGC_GAMMAS, Setting, pgc_design
from ..exceptions import InfeasibleError
from ..model import MarkovJumpSystem
from .cascade import loop_stability
from .model import gap_output, platoon_chain, platoon_model, scenario_of

__all__ = [
    "CONTROL_WEIGHT",
    "CRITERIA",
    "DESIGN_SCENARIO",
    "HINF_EVALUATIONS",
    "PlatoonDesign",
    "blocks",
    "centralised_design",
    "decentralised_design",
    "gap_errors",
    "isolated_design",
    "own_flag_gains",
]

#: Scenario whose generator the designs use (1: low misdetection rate).
DESIGN_SCENARIO = 1

#: Criteria of the structured own-flag design.
CRITERIA = ("PGC", "Hinf")

#: Weight of the command in the own-flag designs' performance output: the square root of
#: the ACC study's Bryson-rule weight (:data:`~mjls.acc.setting.LQ_WEIGHTS`, R = 1/9: 3 m/s^2
#: acceptable), so 1 m of gap error costs as much as 3 m/s^2 of command.
CONTROL_WEIGHT = float(np.sqrt(LQ_WEIGHTS[1][0, 0]))

#: Trial points of the H-infinity own-flag design's polish (each a certified Riccati upper
#: value; :func:`mjls.hinf_norm` certifies only the end point).
HINF_EVALUATIONS = 40


@dataclass(frozen=True, eq=False)
class PlatoonDesign:
    """A verified platoon controller: its joint-mode gains and how they were found.

    Attributes
    ----------
    name : str
        ``'isolated PGC'``, ``'centralised PGC'``, ``'decentralised PGC'``, ...
    information : str
        ``'own flag'`` or ``'all flags'``: what follower k's gain depends on.
    gains : ndarray, shape (N, K, 2K)
        ``u = K_i y`` per joint mode (read-only).
    closed_loop : MarkovJumpSystem
        The loop on the design model that the verification analysed.
    abscissa : float
        Its exact mean-square abscissa (< 0).

    Examples
    --------
    >>> from mjls.platoon import isolated_design
    >>> design = isolated_design(2)
    >>> design.gains.shape, design.information
    ((4, 2, 4), 'own flag')
    >>> bool(design.abscissa < 0)
    True
    """

    name: str
    information: str
    gains: np.ndarray
    closed_loop: MarkovJumpSystem
    abscissa: float

    @property
    def vehicles(self) -> int:
        """Number of followers K."""
        return self.gains.shape[1]

    def loop(self, plant: MarkovJumpSystem) -> MarkovJumpSystem:
        """The loop of these gains around ``plant`` (e.g. another scenario's platoon)."""
        return plant.feedback(self.gains)

    def __repr__(self) -> str:
        return (f"PlatoonDesign({self.name!r}, {self.vehicles} followers, "
                f"{self.information}, abscissa {self.abscissa:.4g})")


def _verified(name: str, information: str, gains: np.ndarray, plant: MarkovJumpSystem
              ) -> PlatoonDesign:
    cl = plant.feedback(gains)
    # the own-flag loops' verdict from their followers' own loops (exact, mjls.platoon.cascade)
    stability = loop_stability(cl, DESIGN_SCENARIO)
    if not stability.stable:
        raise InfeasibleError(f"the {name} gains do not stabilise the platoon in the mean-square "
                              f"sense (abscissa {stability.abscissa:.4g})")
    K = np.array(gains, dtype=float)
    K.setflags(write=False)
    return PlatoonDesign(name, information, K, cl, float(stability.abscissa))


def own_flag_gains(per_flag: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Joint-mode gains from own-flag gains: block k of mode i is ``per_flag[k, factors[i, k]]``.

    Parameters
    ----------
    per_flag : array_like, shape (K, F, m_k, p_k)
        Follower k's gain for each value of its flag.
    factors : array_like of int, shape (N, K)
        :attr:`~mjls.ProductChain.factors` of the joint chain.

    Returns
    -------
    ndarray, shape (N, K m_k, K p_k)

    Examples
    --------
    >>> import numpy as np
    >>> from mjls.platoon import own_flag_gains, platoon_chain
    >>> chain = platoon_chain(2, [[-1, 1], [1, -1]])
    >>> per_flag = np.array([[[[0.0, -1.0]], [[-2.0, -3.0]]]] * 2)
    >>> own_flag_gains(per_flag, chain.factors)[1]
    array([[ 0., -1.,  0.,  0.],
           [ 0.,  0., -2., -3.]])
    """
    per_flag = np.asarray(per_flag, dtype=float)
    return np.stack([scipy.linalg.block_diag(*(per_flag[k, f] for k, f in enumerate(row)))
                     for row in np.asarray(factors)])


def blocks(vehicles: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Follower k's block of the joint gain: (its input row, its two measurement columns).

    Examples
    --------
    >>> from mjls.platoon import blocks
    >>> rows, cols = blocks(3)[2]
    >>> rows, cols
    (array([2]), array([4, 5]))
    """
    K = check_int(vehicles, "vehicles")
    return [(np.array([k]), np.array([2 * k, 2 * k + 1])) for k in range(K)]


def isolated_design(vehicles: int) -> PlatoonDesign:
    """Every follower with the ACC study's single-car PGC gains, indexed by its own flag.

    Examples
    --------
    >>> from mjls.platoon import isolated_design
    >>> isolated_design(1).gains[1].round(2)
    array([[-2.61, -1.76]])
    """
    K = check_int(vehicles, "vehicles")
    scenario = scenario_of(DESIGN_SCENARIO)
    single = np.asarray(pgc_design(Setting.default(scenario)).gains)
    chain = platoon_chain(K, scenario.generator)
    gains = own_flag_gains(np.repeat(single[None], K, axis=0), chain.factors)
    return _verified("isolated PGC", "own flag", gains, platoon_model(K, scenario))


def centralised_design(vehicles: int) -> PlatoonDesign:
    """A gain per joint mode by the paper's Proposition 2 on the whole platoon (PGC).

    :func:`mjls.pgc_synthesis` with the ACC study's design numbers
    :data:`~mjls.acc.setting.PGC_GAMMAS`, on the design model.

    Examples
    --------
    >>> from mjls.platoon import centralised_design
    >>> design = centralised_design(2)
    >>> design.information, design.gains.shape
    ('all flags', (4, 2, 4))
    """
    from ..lmi import pgc_synthesis

    plant = platoon_model(check_int(vehicles, "vehicles"), DESIGN_SCENARIO)
    result = pgc_synthesis(plant, *PGC_GAMMAS)
    return _verified("centralised PGC", "all flags", np.asarray(result.gains), plant)


def decentralised_design(vehicles: int, criterion: str = "PGC") -> PlatoonDesign:
    r"""Own-flag gains tuned on the whole platoon: block k of joint mode i uses flag k only.

    :func:`mjls.tune` on the design model with the structure
    :meth:`mjls.GainStructure.decentralised` on the joint chain's factors and follower k's
    block (:func:`blocks`: its input row and its two measurement columns), started from the
    :func:`isolated_design` gains (stabilising, and of that structure).  The performance
    output is ``z = [gap errors; R^(1/2) u]`` (:func:`gap_errors`, the ACC study's
    Bryson-rule control weight :data:`CONTROL_WEIGHT`): without the control weight the
    gap-error optimum drives the gains to hundreds of m/s^2 per metre, since only the
    measurement noise they pass on limits them.

    ``criterion='PGC'``, the PGC-like design: the exact stationary H2 cost of ``z`` under the
    model's measurement noise (the only noise of the platoon model) with the decay-rate
    constraint of the paper's PGC design, mean-square abscissa at most ``-gamma1``,
    ``gamma1`` = :data:`~mjls.acc.setting.PGC_GAMMAS`\ ``[0]`` = 0.8 (``decay=``).  That is the
    rate the isolated and centralised PGC designs certify (their Lyapunov function decays at
    ``gamma1``), so the three designs meet the same decay requirement; the isolated start
    satisfies it with room (abscissa -1.69).  ``'Hinf'``: the certified H-infinity norm of
    :func:`mjls.tune` from the leader's acceleration (``input='disturbance'``) to ``z``; that
    criterion also counts the measurement noise as a disturbance input.  Its polish ranks
    :data:`HINF_EVALUATIONS` trial points by certified upper values from Riccati level
    tests, and :func:`mjls.hinf_norm` certifies the end point once (most of the design's
    time from K = 2 on).

    Raises
    ------
    mjls.SolverError
        If the tuner fails (no stabilising start, or the tuned gains fail its exact test).
    mjls.InfeasibleError
        If the tuned gains do not stabilise the platoon.

    Examples
    --------
    >>> from mjls.platoon import decentralised_design
    >>> design = decentralised_design(2)
    >>> design.information, design.gains.shape, bool(design.abscissa <= -0.8)
    ('own flag', (4, 2, 4), True)
    """
    from ..tuning import GainStructure, tune

    K = check_int(vehicles, "vehicles")
    criterion = check_option(criterion, "criterion", CRITERIA)
    plant = platoon_model(K, DESIGN_SCENARIO)
    chain = platoon_chain(K, scenario_of(DESIGN_SCENARIO).generator)
    structure = GainStructure.decentralised(chain.factors, blocks(K))
    common = dict(feedback="output", structure=structure, output=gap_errors(K),
                  control_weight=CONTROL_WEIGHT * np.eye(K),
                  initial=isolated_design(K).gains, rng=0)
    if criterion == "PGC":
        # one run: the restarts cost a minute at K = 4 and the start is already good
        result = tune(plant, criterion="h2", decay=PGC_GAMMAS[0], restarts=0, **common)
    else:
        result = tune(plant, criterion="hinf", input="disturbance",
                      hinf_evaluations=HINF_EVALUATIONS, **common)
    return _verified(f"decentralised {criterion}", "own flag", np.stack(result.gains), plant)


def gap_errors(vehicles: int) -> np.ndarray:
    """Performance output ``(K, 2K)``: the gap errors of all followers.

    Examples
    --------
    >>> from mjls.platoon import gap_errors
    >>> gap_errors(2)
    array([[-1.,  0.,  0.,  0.],
           [ 0.,  0., -1.,  0.]])
    """
    return np.vstack([gap_output(vehicles, k) for k in range(1, vehicles + 1)])
