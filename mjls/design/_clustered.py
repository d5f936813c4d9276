r"""The lifted H-infinity form with Lyapunov variables shared by the states of a gain.

The lifted congruence form (:func:`mjls.design._forward.hinf`) has one Lyapunov variable
:math:`S_a` per loop state and one cone :math:`[R_{ab}, S_a; S_a, S_b] \ge 0` of size 2n
per edge of the chain.  On the joint chain of a detector every pair of joint states is
typically an edge: 16 joint states (4 modes, 4 outputs) give 240 cones, and the solve of
such a problem at n = 10 takes minutes.  Here the Lyapunov variable is indexed like the
gain, :math:`S_a = S_{h(a)}` with :math:`h` the gain index (the detector output): a
Lyapunov function of what the controller sees, as the gain is.  Then

* an edge inside one index needs no cone, :math:`S_h S_h^{-1} S_h = S_h`;
* in continuous time the edges from index h to index k share one
  :math:`R_{hk} \ge S_h S_k^{-1} S_h`, so the coupling term of state a is
  :math:`q_{aa} S_h + \sum_{b \ne a,\ h(b) = h} q_{ab} S_h + \sum_{k \ne h} (\sum_{h(b) = k}
  q_{ab}) R_{hk}`: one cone per ordered pair of indices, :math:`M (M - 1)` for M outputs;
* in discrete time :math:`\Phi_a \ge \sum_k (\sum_{h(b) = k} p_{ab}) R_{ak}` with
  :math:`[R_{ak}, \Phi_a; \Phi_a, S_k] \ge 0`: one cone per state and index.

It is the congruence bounded real lemma restricted to :math:`S_a = S_{h(a)}`: sufficient,
and more conservative than per-state variables, but it keeps every point with a Lyapunov
function common to the states of an index (in particular a common quadratic one), and with
a perfect detector (one state per index) it is the mode-dependent form exactly.

With ``per_state=True`` the Lyapunov variables stay one per state (the form of
:mod:`mjls.design._forward`, exactly) and only the discrete-time lifting is shared: states
whose transition rows are equal have one :math:`\mathcal{E}_a(P)`, so one :math:`\Phi`
and one :math:`R` per successor (a detector that draws its output afresh at every step
gives all the joint states of a mode one row: N K cones instead of K^2).

In discrete time, when every joint state measures the same subspace, both variants are
built in a basis adapted to it (:mod:`mjls.design._measured`, as
:func:`mjls.design._forward.hinf`): the :math:`S`, :math:`R` and :math:`\Phi` are block
diagonal and each lifted 2n cone splits into cones of 2r and 2(n - r), the same LMI with
fewer unknowns (at n = 10 on a 4 x 4 joint chain about half the unknowns and several
times less solver time).  In continuous time the same split LMI minimised in
:math:`\gamma^2` ended in Clarabel's "NumericalError" on that chain where the full form
ends "optimal" (the split problem is feasible at the level; minimising :math:`\gamma`
itself converges), so the continuous-time form keeps full variables.

The level enters linearly: the blocks of :mod:`mjls.design._forward` with :math:`-\gamma I`
on both the disturbance and the performance rows (instead of :math:`-\gamma^2 I` and
:math:`-I`), the same condition after the congruence :math:`S \to \gamma S` (de Souza and
Fragoso 1993 write it so).  Its Lyapunov variables stay of the order of one where those of
the :math:`\gamma^2` form are of the order of :math:`1/\gamma`: at the benchmark's level
(about 35 in balanced units) the :math:`\gamma^2` form ends "optimal_inaccurate" at any
tolerance, this one "optimal" in fewer iterations.  The objective is :math:`\gamma^2`
(``level = unit * sqrt(objective)`` as for every formulation).  Scaling, gain map and
protocol are those of :mod:`mjls.design._forward`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._sdp import require_cvxpy
from .._validation import check_positive
from ._forward import (
    HINF_MARGIN,
    FormData,
    Formulation,
    GainMap,
    hinf_ct_block,
    hinf_data,
    hinf_dt_block,
    neg_cone,
)
from ._measured import Blocks


def _row_classes(d: FormData, h: np.ndarray) -> np.ndarray:
    r"""Discrete time: the states whose rows to every Lyapunov index are equal share Phi.

    :math:`\mathcal{E}_a(P) = \sum_k \bar p_{ak} S_k^{-1}` with
    :math:`\bar p_{ak} = \sum_{h(b) = k} p_{ab}` depends on these rows only (a detector
    that draws its output afresh at every step gives every output of a mode one row).
    """
    rows = np.stack([np.bincount(h, weights=d.P[a], minlength=int(h.max()) + 1)
                     for a in range(d.N)])
    first = [next(c for c in range(a + 1) if np.array_equal(rows[c], rows[a]))
             for a in range(d.N)]
    return np.unique(first, return_inverse=True)[1]


def _coupling(d: FormData, S: list, h: np.ndarray, blocks: Blocks, cones: list
              ) -> tuple[list, dict, list, list]:
    r"""The lifted coupling with :math:`S_a = S_{h(a)}` (module docstring).

    Returns the constraints, for every state a the map ``b -> X`` of its successors
    (:math:`S_h` or the shared :math:`R`) as the bounded real blocks of
    :mod:`mjls.design._forward` take it, the lifting variables and, discrete time, the
    :math:`\Phi` of every state (one per :func:`_row_classes` class).  The lifting
    variables are ``blocks``' unknowns and their cones ``blocks``' cones (split in the
    coordinates of a common measured subspace).
    """
    cons, lifted, successors = [], {}, {}
    source = _row_classes(d, h) if d.discrete else h
    Phi = [blocks.variable(f"Phi{c}") for c in range(int(source.max()) + 1)] \
        if d.discrete else []
    for a in range(d.N):
        successors[a] = {}
        for b in range(d.N):
            if d.P[a, b] <= 0 or (not d.discrete and b == a):
                continue
            if not d.discrete and h[b] == h[a]:
                successors[a][b] = S[h[a]]       # S_h S_h^-1 S_h = S_h: no cone
                continue
            key = (source[a], h[b])
            if key not in lifted:
                lifted[key] = blocks.variable(f"R{key[0]}_{key[1]}")
                inner = Phi[source[a]] if d.discrete else S[h[a]]
                cons += blocks.psd([[lifted[key], inner], [inner, S[h[b]]]], cones)
            successors[a][b] = lifted[key]
        if d.discrete and successors[a] and source[a] not in source[:a]:
            cons += blocks.psd([[Phi[source[a]] - sum(d.P[a, b] * X
                                                      for b, X in successors[a].items())]], [])
    return cons, successors, list(lifted.values()), [Phi[c] for c in source] if Phi else []


def _symmetric(M, size: int, d: FormData, g):
    """A bounded real block of :mod:`._forward` at level g with -g I on the output rows."""
    out = d.Cz.shape[1] + d.Du.shape[1]
    J = np.zeros((size, size))
    J[size - out:, size - out:] = np.eye(out)     # the output rows come last
    return M + (1 - g) * J


def hinf(A: Any, B: Any, Q: Any, E: Any, C: Any = None, *, Cz: Any = None, Du: Any = None,
         discrete: bool = False, index: Any = None, gamma: float | None = None,
         margin: float = HINF_MARGIN, centred: bool = False,
         per_state: bool = False) -> Formulation:
    r"""H-infinity gains with Lyapunov variables indexed by the gain (module docstring).

    Arguments, objective, ``centred`` and the returned formulation as
    :func:`mjls.design._forward.hinf`; only the Lyapunov variables differ, one
    :math:`S_g` per gain index g instead of one per mode.  ``per_state=True`` keeps one per
    mode and shares only the discrete-time lifting (module docstring).

    Examples
    --------
    One gain (and one Lyapunov variable) for two modes:

    >>> import numpy as np
    >>> f = hinf([[[-1.0]], [[-2.0]]], 1.0, [[-1, 1], [1, -1]], 1.0, index=[0, 0])
    >>> _ = f.problem().solve(solver="CLARABEL")
    >>> f.gains().shape, bool(f.level() > 0)
    ((1, 1, 1), True)
    """
    cp = require_cvxpy("design")
    d, margin, s = hinf_data(cp, A, B, Q, E, C, Cz, Du, discrete, index, gamma, margin,
                             centred)
    cones = []
    # continuous time: full variables (module docstring)
    blocks = Blocks(cp, d.n, d.measured_coordinates() if d.discrete else None)
    h = np.arange(d.N) if per_state else d.index
    S = [blocks.variable(f"S{k}") for k in range(int(h.max()) + 1)]
    S_of = [S[k] for k in h]
    gm = GainMap(cp, d, S_of, blocks)
    cons = list(gm.constraints) + [c for Sg in S for c in blocks.psd([[Sg]], cones, margin)]
    unit = d.wscale * d.zscale
    g = cp.Variable(name="gamma") if gamma is None else check_positive(gamma, "gamma") / unit
    more, successors, lifted, Phi = _coupling(d, S, h, blocks, cones)
    cons += more
    for a in range(d.N):
        if d.discrete:
            M, size = hinf_dt_block(cp, d, S_of, gm.Z, Phi, a, g)
        else:
            M, size = hinf_ct_block(cp, d, S_of, gm.Z, successors[a], a, g)
        cons.append(neg_cone(cp, _symmetric(M, size, d, g), size, cones, margin))
    objective = cp.square(g) if gamma is None else None
    if s is not None:
        cons.append(s <= 1)
        objective = -s

    def level():
        return max(float(g.value) if gamma is None else g, 0.0) * unit
    variables = {"S": S, "R": lifted,
                 **({"Phi": list({id(X): X for X in Phi}.values())} if Phi else {})}
    return Formulation("clustered-hinf", variables, cons, objective,
                       tuple(cones), lambda: d.user_gains(gm.gains()), level, unit=unit)
