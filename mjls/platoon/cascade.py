r"""Exact mean-square stability of a platoon loop from its followers' own loops.

Follower k's states are driven by its own and its predecessors' states only, so a loop
whose gains give follower k's input from follower k's measurements and its predecessors'
(the isolated and own-flag designs) is block lower triangular, ``A_i[k, p] = 0`` for
``p > k`` in blocks of two states; if moreover its diagonal block ``A_i[k, k]`` depends on
follower k's flag alone (the k-th factor of the joint mode), the second-moment operator on
the joint chain is block triangular in the blocks ``X^{kl}`` (``l <= k``) of the moments,
and its spectrum is the union of the spectra of the diagonal operators

.. math::

    \mathcal L_{kl}(Y)_i = A^{kk}_{i_k} Y_i + Y_i (A^{ll}_{i_l})^T + \sum_j q_{ji} Y_j .

The generator is a Kronecker sum over the factors, so :math:`\mathcal L_{kl}` is the
Kronecker sum of the same operator on factors k and l alone and of the generator of the
others, whose abscissa is 0: :math:`\mathcal L_{kl}` has the abscissa of its two-factor
form.  That form is the cross block of the second-moment operator of the two decoupled
loops :math:`\operatorname{diag}(A^{kk}, A^{ll})`, whose abscissa (the growth rate of
:math:`E|x_k|^2 + E|x_l|^2`) is the larger of the two followers' own.  The loop's
mean-square abscissa is therefore the largest of the K followers' own abscissae, each that
of a 2-state loop on a 2-mode chain (Costa, Fragoso and Todorov 2013, ch. 3, for the
spectrum of the second-moment operator; Damm 2004, ch. 3, for the abscissa of a positive
operator as the rate of its cone).

:func:`cascade_stability` checks both structural conditions exactly on the given matrices
and returns None when either fails (the centralised design), so that the caller falls back
to :func:`mjls.ms_stability` on the whole loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..model import MarkovJumpSystem
from ..moments import StabilityResult, ms_stability
from .model import platoon_chain, scenario_of

__all__ = ["cascade_stability", "loop_stability", "own_loops"]


def own_loops(loop: MarkovJumpSystem, scenario: Any) -> list[MarkovJumpSystem] | None:
    """Follower k's own loop, ``A_i[k, k]`` on the scenario's 2-mode chain, for every k;
    None if ``loop`` is not a platoon loop on that scenario's chain, block lower
    triangular with diagonal blocks of own flags (module docstring).

    Examples
    --------
    >>> from mjls.platoon import isolated_design, platoon_model
    >>> from mjls.platoon.cascade import own_loops
    >>> loops = own_loops(platoon_model(3, 1).feedback(isolated_design(3).gains), 1)
    >>> [(one.nstates, one.nmodes) for one in loops]
    [(2, 2), (2, 2), (2, 2)]
    """
    A = loop.stacked.A
    K, rem = divmod(A.shape[1], 2)
    generator = np.asarray(scenario_of(scenario).generator, dtype=float)
    if loop.isdtime() or rem or K < 1 or A.shape[0] != 2**K:
        return None
    chain = platoon_chain(K, generator)
    if not np.array_equal(loop.generator, chain.generator):
        return None
    blocks = A.reshape(A.shape[0], K, 2, K, 2)
    upper = np.triu_indices(K, 1)
    if np.any(blocks[:, upper[0], :, upper[1], :]):
        return None
    factors = np.asarray(chain.factors)
    out = []
    for k in range(K):
        own = blocks[:, k, :, k, :]
        first = [int(np.flatnonzero(factors[:, k] == f)[0]) for f in range(2)]
        # exact equality: the block of every joint mode is the one of its own flag
        if not np.array_equal(own, own[first][factors[:, k]]):
            return None
        out.append(MarkovJumpSystem(own[first], np.zeros((2, 2, 0)), np.zeros((2, 0, 2)),
                                    generator))
    return out


def cascade_stability(loop: MarkovJumpSystem, scenario: Any) -> StabilityResult | None:
    """Mean-square stability of a platoon loop from its followers' own loops (or None).

    The abscissa is the largest of the followers' own (module docstring), each from
    :func:`mjls.ms_stability` on a 2-state loop; the result is certified when every
    follower's verdict is (stable) or the largest one's is (not stable).  None if the
    loop lacks the structure; then use :func:`mjls.ms_stability`.

    Examples
    --------
    >>> import mjls
    >>> from mjls.platoon import isolated_design, platoon_model
    >>> from mjls.platoon.cascade import cascade_stability
    >>> loop = platoon_model(3, 3).feedback(isolated_design(3).gains)
    >>> fast = cascade_stability(loop, 3)
    >>> full = mjls.ms_stability(loop)
    >>> bool(fast.stable), bool(abs(fast.abscissa - full.abscissa) <= full.tolerance
    ...                          + fast.tolerance)
    (True, True)
    """
    loops = own_loops(loop, scenario)
    if loops is None:
        return None
    parts = [ms_stability(one) for one in loops]
    worst = max(parts, key=lambda r: r.abscissa)
    stable = all(r.stable for r in parts)
    certified = all(r.certified for r in parts) if stable else worst.certified
    return StabilityResult(stable, worst.abscissa, None, "cascade",
                           max(r.tolerance for r in parts), certified)



def loop_stability(loop: MarkovJumpSystem, scenario: Any) -> StabilityResult:
    """:func:`cascade_stability` where the loop has the structure, else :func:`mjls.ms_stability`.

    Examples
    --------
    >>> from mjls.platoon import centralised_design, platoon_model
    >>> from mjls.platoon.cascade import loop_stability
    >>> loop = platoon_model(2, 1).feedback(centralised_design(2).gains)
    >>> loop_stability(loop, 1).method
    'dense'
    """
    found = cascade_stability(loop, scenario)
    return ms_stability(loop) if found is None else found
