"""A platoon of K followers, each perceiving its predecessor on its own Markov chain.

``python -m mjls.platoon`` runs the study: string stability (the mean-square L2 gain from
the leader's acceleration to each follower's gap error, non-increasing in k), stationary
gap errors and Monte Carlo bands of four kinds of controller, in the low and the high
misdetection scenario of the ACC study.

Modules
-------
:mod:`mjls.platoon.model`
    The error model as a :class:`~mjls.MarkovJumpSystem` on the
    :func:`~mjls.product_chain` of the followers' perception chains (K = 1 is the ACC
    model), optionally with V2V feedforward.
:mod:`mjls.platoon.cascade`
    Exact mean-square stability of an own-flag loop from its followers' own 2-state loops.
:mod:`mjls.platoon.designs`
    The designs: the ACC study's single-car PGC on every follower, own-flag gains tuned on
    the platoon, centralised gains that know every flag; each verified before use.
:mod:`mjls.platoon.baseline`
    IDM on every follower (the ACC study's baseline).
:mod:`mjls.platoon.study`, :mod:`mjls.platoon.report`, :mod:`mjls.platoon.figures`
    The study, its tables and verdicts, its figures.

Imports go one way: model -> cascade -> designs, baseline -> study -> report, figures.
"""

from __future__ import annotations

from .designs import (
    PlatoonDesign,
    blocks,
    centralised_design,
    decentralised_design,
    gap_errors,
    isolated_design,
    own_flag_gains,
)
from .model import (
    MAX_VEHICLES,
    gap_output,
    initial_mode,
    initial_state,
    platoon_chain,
    platoon_model,
    scenario_of,
    transfer_matrices,
)

__all__ = [
    "MAX_VEHICLES",
    "PlatoonDesign",
    "blocks",
    "centralised_design",
    "decentralised_design",
    "gap_errors",
    "gap_output",
    "initial_mode",
    "initial_state",
    "isolated_design",
    "own_flag_gains",
    "platoon_chain",
    "platoon_model",
    "scenario_of",
    "transfer_matrices",
]
