r"""LMI formulations whose cones do not grow with the number of modes N.

The congruence form of the paper's Propositions 2 and 3 and of ``norm_synthesis`` works in
:math:`S_i = P_i^{-1}`; its coupling term :math:`\sum_{j \ne i} q_{ij} S_i S_j^{-1} S_i`
needs a Schur block of size :math:`n(N - 1)` per mode, and an interior-point solver pays
for a cone of size s about :math:`s^6`.  This module builds the same designs with cones of
size about 2n, N (or a number of edges) of them:

**The forward (moment) form** (stabilisation and H2).  The second-moment operator
:math:`\mathcal{L}(W)_j = A_j W_j + W_j A_j^T + \sum_i q_{ij} W_i` and its adjoint have the
same spectrum and are resolvent positive, so the loop is mean-square stable iff some
:math:`W_j > 0` has :math:`\mathcal{L}_K(W)_j < 0` for all j.  With :math:`Z_j = K_j C_j W_j`
the continuous-time condition is linear, cones of size n.  In discrete time
:math:`W_j > \sum_i p_{ij} H_i W_i^{-1} H_i^T` (:math:`H_i = A_i W_i + B_i Z_i`); the term
:math:`H_i W_i^{-1} H_i^T` depends on i only, so ``coupling="lifted"`` (default) bounds it
by one :math:`M_i` with :math:`[M_i, H_i; H_i^T, W_i] \ge 0` (N cones of 2n, exact);
``coupling="schur"`` writes one Schur block per j over the modes with :math:`p_{ij} > 0`
(size n times one plus the in-degree).  H2 (Costa, do Val and Geromel 1997; its continuous
time analogue): minimise :math:`\sum_j \operatorname{tr}(C_{z,j} W_j C_{z,j}^T) +
\operatorname{tr} X_j` with the stationary inequality
:math:`\mathcal{L}_K(W)_j + \pi_j G_j G_j^T \le 0` (discrete time:
:math:`W_j \ge \sum_i p_{ij} (H_i W_i^{-1} H_i^T + \pi_i G_i G_i^T)`) and
:math:`[X_j, D_{u,j} Z_j; (\cdot)^T, W_j] \ge 0`.  Any feasible point bounds the
stationary moment from above, so the level is an upper bound of the H2 norm of the loop;
for state feedback it is the optimum (the coupled Riccati cost of :func:`mjls.lqr`).

**H-infinity: the lifted congruence form.**  The bounded real lemma does not pass to the
forward form with its linear coupling.  Dividing the "dual" LMI
:math:`[\mathcal{L}(W)_j, E_j, W_j C_j^T; \cdot, -\gamma I, 0; \cdot, 0, -\gamma I] < 0` by
:math:`\pi_j` turns it, with :math:`V_j = W_j / \pi_j`, into the bounded real lemma of the
system :math:`(A_j^T, C_j^T \sqrt{\pi_j}, E_j^T / \sqrt{\pi_j})` on the time-reversed chain
:math:`\tilde q_{ji} = \pi_i q_{ij} / \pi_j`: a different system, whose norm is above or
below the loop's (both occur on random two-mode loops).  So the H-infinity LMIs stay the
congruence form of ``norm_synthesis``, and only the coupling is lifted, exactly: continuous
time, one :math:`R_{ij} \ge S_i S_j^{-1} S_i` per edge (:math:`[R_{ij}, S_i; S_i, S_j] \ge
0`) replaces the Schur block by :math:`\sum_{j \ne i} q_{ij} R_{ij}`; discrete time,
:math:`\Phi_i \le \mathcal{E}_i(P)^{-1}` takes the place of :math:`\mathcal{E}_i(P)^{-1}`
in the Schur form of the bounded real lemma, by :math:`\Phi_i \ge \sum_j p_{ij} R_{ij}`,
:math:`[R_{ij}, \Phi_i; \Phi_i, S_j] \ge 0`.  Cones of size 2n per edge and one of
:math:`2n + l + r + k` per mode (:math:`n + l + r + k` in continuous time).
When every mode measures the same subspace, the form is built in a basis adapted to it
(:mod:`mjls.design._measured`): :math:`S_a`, :math:`R_{ab}` and :math:`\Phi_a` are block
diagonal and each 2n cone splits in two, the same LMI with fewer unknowns.

**Gains, and the structural trick.**  Every form needs :math:`Z_a = K_{g(a)} C_a W_a`
(:math:`S_a` for H-infinity) for the gain index g(a) of mode a (the mode itself; the
detector output on a joint chain).  A mode with its own gain and an injective
:math:`C_a` (state feedback) has Z free: exact.  Otherwise the modes sharing gain g get
:math:`\hat C_a W_a = Y_g \hat C_a` and :math:`Z_a = F_g \hat C_a`, which gives
:math:`K_g C_a W_a = F_g C_a` with :math:`K_g = F_g Y_g^{-1}` (sufficient, not necessary);
:math:`\hat C_a = U_g^T C_a` with :math:`U_g` an orthonormal basis of the outputs that
some member sees, and :math:`K_g` is zero on the outputs that none of them sees.
Sharing :math:`Y_g` ties the Lyapunov variables of a group together (they must induce one
map on the outputs), which is restrictive when the members' :math:`C_a` differ.  The
*dilated* forward form (``dilation``) moves the structure onto a slack :math:`V_g` shared by
the group (:math:`\hat C_a V_g = Y_g \hat C_a`, :math:`H_a = A_a V_g + B_a F_g C_a =
A_{cl,a} V_g`) and leaves :math:`W_a` free; :math:`V_g = v I` is always admissible, so it
contains the common-scaling condition for any :math:`C_a`.  Continuous time
(multiply by :math:`[I\;\; A_{cl,a}]` and its transpose; with :math:`V = W_a` and small
:math:`\epsilon` it is the original inequality):
:math:`[H_a + H_a^T + R_a, W_a - V^T + \epsilon H_a; (\cdot)^T, -\epsilon(V + V^T)] < 0
\Rightarrow A_{cl,a} W_a + W_a A_{cl,a}^T + R_a < 0`.  Discrete time (de Oliveira,
Bernussou and Geromel 1999): :math:`V + V^T - W \le V^T W^{-1} V`, so
:math:`[M, H; H^T, V + V^T - W] \ge 0 \Rightarrow M \ge A_{cl} W A_{cl}^T`, exact with
:math:`V = W`.  The same bound serves the H2 cost term :math:`X_a`.  (The H-infinity form
has no dilated variant here.)

**Scaling.**  Each builder works in balanced coordinates and maps the answer back: a
diagonal state similarity (power-of-two balancing of :math:`\sum_i |A_i|`), input and
output scalings (unit columns of B and rows of C), unit magnitudes of the criterion's input
and output, and in continuous time a time scale (rates of order 1).  Powers of two make the
change exact in floating point, and the gains and level are those of the user's data.

**Protocol.**  A builder returns a :class:`Formulation`:

* ``variables``: dict of name -> list of cvxpy variables (scaled coordinates);
* ``constraints``: list of cvxpy constraints; ``objective``: a cvxpy expression to
  minimise, or None for a feasibility problem;
* ``gains()``: the (G, m, p) gain stack (``u = K_g y``, G gain indices) from the
  variables' values, in the user's coordinates (``LinAlgError`` on singular values);
* ``level()``: the promised value in the user's units (H2 norm, H-infinity level), or
  None (stabilisation);
* ``cones``: the sizes of the PSD cones (for reports); ``name``: e.g. ``'forward-h2'``;
* ``unit``: the user's unit of the level, ``level = unit * sqrt(objective)``;
* ``problem()``: the cvxpy problem of the above.

The caller solves it (solver choice, status policy), recovers the gains and verifies the
loop by exact analysis; nothing here proves anything about the recovered gains.

The module is about 660 lines: the three formulations share the scaling, the gain map and
the forward-form pieces, and read best next to each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from .._markov import stationary_distribution
from .._sdp import require_cvxpy
from .._validation import (
    as_mode_stack,
    as_vector,
    check_generator,
    check_option,
    check_positive,
    real_array,
)
from ._measured import Blocks, measured_basis
from .balance import pow2
from .congruence import shared_output

__all__ = ["Formulation", "h2", "hinf", "stabilisation"]

#: Strictness margin of the stabilisation LMIs relative to the normalisation W >= I (the
#: problem is homogeneous: any positive value gives the same verdict).
STAB_MARGIN = 1e-2

#: Strictness margin of the H2 stationary inequality, scaled coordinates (it biases the
#: optimum by about this much, relative).
H2_MARGIN = 1e-10

#: Strictness margin of the H-infinity LMIs, scaled coordinates.
HINF_MARGIN = 1e-9

_COUPLINGS = ("lifted", "schur")


@dataclass
class Formulation:
    """An LMI design problem in cvxpy form and how to read its answer (module docstring)."""

    name: str
    variables: dict
    constraints: list
    objective: Any
    cones: tuple
    _gains: Callable[[], np.ndarray] = field(repr=False)
    _level: Callable[[], float | None] = field(repr=False)
    unit: float = 1.0     # level = unit * sqrt(objective) for the norm designs

    def gains(self) -> np.ndarray:
        """The (G, m, p) gain stack ``u = K_g y`` from the variables' values."""
        return self._gains()

    def level(self) -> float | None:
        """The promised value (user units), None for a feasibility design."""
        return self._level()

    def problem(self):
        """The cvxpy problem: minimise the objective (0 if None) under the constraints."""
        cp = require_cvxpy("design")
        goal = cp.Constant(0.0) if self.objective is None else self.objective
        return cp.Problem(cp.Minimize(goal), self.constraints)


# -- data and scaling --------------------------------------------------------------------------
def _max_norm(M: np.ndarray, axis: int) -> np.ndarray:
    """Largest Euclidean norm over modes of the columns (axis 1) or rows (axis 2)."""
    return np.linalg.norm(M, axis=axis).max(axis=0) if M.size else np.zeros(M.shape[3 - axis])


class FormData:
    """Checked stacks, their balanced copies and the maps back (module docstring)."""

    def __init__(self, A, B, C, Q, discrete, index, inputs=None, Cz=None, Du=None,
                 white: bool = True):
        A = real_array(A, "A")
        if A.ndim != 3 or A.shape[1] != A.shape[2] or A.shape[0] == 0:
            raise ValueError(f"A must be a stack of square matrices (N, n, n), got shape "
                             f"{A.shape}")
        N, n = A.shape[0], A.shape[1]
        B = np.asarray(as_mode_stack(B, "B", N, (n, None)), dtype=float)
        C = np.eye(n) if C is None else C
        C = np.asarray(as_mode_stack(C, "C", N, (None, n)), dtype=float)
        self.discrete = bool(discrete)
        self.Q = np.asarray(check_generator(Q, "Q", self.discrete), dtype=float)
        if self.Q.shape != (N, N):
            raise ValueError(f"Q must be ({N}, {N}) for {N} modes, got {self.Q.shape}")
        self.index = _gain_index(index, N)
        self.N, self.n, self.m, self.p = N, n, B.shape[2], C.shape[1]
        if self.m == 0:
            raise ValueError("B must have at least one column (a control input)")
        self._balance(A, B, C)
        self.In = None if inputs is None else self._input(inputs, white)
        self.Cz = self.Du = None
        if Cz is not None:
            Cz = np.asarray(as_mode_stack(Cz, "Cz", N, (None, n)), dtype=float) @ self.T
            Du = np.asarray(as_mode_stack(np.eye(self.m) if Du is None else Du, "Du", N,
                                          (None, self.m)), dtype=float) * self.su
            self.zscale = pow2(max(np.abs(Cz).max(initial=0), np.abs(Du).max(initial=0)))
            self.Cz, self.Du = Cz / self.zscale, Du / self.zscale

    def _balance(self, A, B, C) -> None:
        _, (t, _) = scipy.linalg.matrix_balance(np.abs(A).sum(axis=0), permute=False,
                                                separate=True)
        self.T = np.diag(t)
        A = A * t[None, None, :] / t[None, :, None]
        B = B / t[None, :, None]
        self.su = np.array([1 / pow2(x) for x in _max_norm(B, 1)])
        B = B * self.su
        C = C * t
        self.sy = np.array([pow2(x) for x in _max_norm(C, 2)])
        C = C / self.sy[:, None]
        self.rate = 1.0
        if not self.discrete:
            size = max(np.linalg.norm(A, 2, axis=(1, 2)).max(), np.abs(np.diag(self.Q)).max())
            self.rate = pow2(size)
        self.A, self.B, self.C = A / self.rate, B / self.rate, C
        self.P = self.Q / self.rate

    def _input(self, inputs, white: bool) -> np.ndarray:
        """T^-1 E over the time scale (its root for white noise), then a unit magnitude."""
        E = np.asarray(as_mode_stack(inputs, "input", self.N, (self.n, None)), dtype=float)
        E = E / np.diag(self.T)[None, :, None] / (math.sqrt(self.rate) if white else self.rate)
        self.wscale = pow2(np.abs(E).max(initial=0.0))
        return E / self.wscale

    def measured_coordinates(self) -> int | None:
        """Rotate the state onto the common measured subspace; its dimension, or None.

        :mod:`mjls.design._measured`: the gains act on the outputs, so the map back is
        unchanged; the fed-back outputs are exactly zero on the complement.
        """
        found = measured_basis(self.C)
        if found is None:
            return None
        T, r = found
        self.A, self.B, self.C = T.T @ self.A @ T, T.T @ self.B, self.C @ T
        self.C[:, :, r:] = 0.0
        if self.In is not None:
            self.In = T.T @ self.In
        if self.Cz is not None:
            self.Cz = self.Cz @ T
        return r

    def user_gains(self, K: np.ndarray) -> np.ndarray:
        """Gains of the scaled problem in the user's coordinates: u = Su u~, y = Sy y~."""
        return self.su[None, :, None] * K / self.sy[None, None, :]


def _gain_index(index, N: int) -> np.ndarray:
    if index is None:
        return np.arange(N)
    idx = np.asarray(index)
    if idx.shape != (N,) or not np.issubdtype(idx.dtype, np.integer) or idx.min() < 0:
        raise ValueError(f"index must hold {N} non-negative integers (the gain index of "
                         f"each mode), got {index!r}")
    return idx


# -- the gains: Z_a = K_g C_a W_a --------------------------------------------------------------
class GainMap:
    """The products Z_a = K_{g(a)} C_a W_a, their constraints and the gain recovery.

    A gain of one loop state with injective C_a has Z_a free; every other gain has the
    output structure of :func:`mjls.design.congruence.shared_output`.
    """

    def __init__(self, cp, d: FormData, W: list, blocks: Blocks | None = None,
                 weights: np.ndarray | None = None):
        self.Z, self.constraints, self.free, self._parts = [None] * d.N, [], [], []
        self.W, self.m, self.p, self.weights = W, d.m, d.p, weights
        # split coordinates (mjls.design._measured): the structure lives on the first block
        self.blocks = Blocks(cp, d.n, None) if blocks is None else blocks
        for g in range(int(d.index.max()) + 1):
            members = np.flatnonzero(d.index == g)
            self._parts.append(self._group(cp, d, members))

    def _group(self, cp, d: FormData, members: np.ndarray):
        n, m = d.n, d.m
        if len(members) == 0:
            return None
        if len(members) == 1 and np.linalg.matrix_rank(d.C[members[0]]) == n:
            a = members[0]
            Z = cp.Variable((m, n), name=f"Z{a}")
            self.Z[a] = Z
            self.free.append(Z)
            return ("free", a, Z, np.linalg.pinv(d.C[a]))
        r = self.blocks.r
        C = d.C[members] if r is None else d.C[members][:, :, :r]
        w = None if self.weights is None else self.weights[members]
        cons, products, gain, F = shared_output(cp, C, [self.blocks.measured(self.W[a])
                                                        for a in members], m,
                                                f"{members[0]}", w)
        self.constraints += cons
        self.free += [] if F is None else [F]
        for a, product in zip(members, products, strict=True):
            self.Z[a] = product if r is None else cp.hstack([product, np.zeros((m, n - r))])
        return ("shared", gain)

    def gains(self) -> np.ndarray:
        K = np.zeros((len(self._parts), self.m, self.p))
        for g, part in enumerate(self._parts):
            if part is None:
                continue
            if part[0] == "free":
                _, a, Z, Cpinv = part
                W = np.asarray(self.W[a].value)
                K[g] = np.linalg.solve(W.T, Z.value.T).T @ Cpinv
            else:
                K[g] = part[1]()
        return K


def psd_cone(cp, M, size: int, cones: list, margin: float = 0.0):
    """M >= margin I as a cvxpy constraint; record the cone size."""
    cones.append(size)
    # the margin may be a cvxpy variable (the centred H-infinity problem)
    return M >> 0 if isinstance(margin, float) and margin == 0 else M >> margin * np.eye(size)


def neg_cone(cp, M, size: int, cones: list, margin: float):
    cones.append(size)
    return M << -margin * np.eye(size)


# -- the forward-form stability part -----------------------------------------------------------
class _Forward:
    """W_a, the products H_a = A_cl,a V_a (V_a = W_a, or the slack V_g of the dilated form)."""

    def __init__(self, cp, d: FormData, dilation: float | None, weights: np.ndarray | None):
        n = d.n
        self.d, self.dilation = d, dilation
        self.W = [cp.Variable((n, n), symmetric=True, name=f"W{a}") for a in range(d.N)]
        self.V = self.W
        self.slack = []
        if dilation is not None:
            self.slack = [cp.Variable((n, n), name=f"V{g}") for g in range(int(d.index.max()) + 1)]
            w = np.ones(d.N) if weights is None else weights
            # the slack of state a is w_a V_g: C V_g = Y_g C is the structure of every member
            self.V = [w[a] * self.slack[g] for a, g in enumerate(d.index)]
        self.gm = GainMap(cp, d, self.V, weights=weights)
        self.Z = self.gm.Z
        self.H = [d.A[a] @ self.V[a] + d.B[a] @ self.Z[a] for a in range(d.N)]

    def symmetric(self, block):
        # built from the non-symmetric slack, the block is symmetric only by construction
        return block if self.dilation is None else (block + block.T) / 2

    def variables(self) -> dict:
        return {"W": self.W, **({"V": self.slack} if self.slack else {})}

    def inverse_bound(self, a: int):
        """D_a with H D_a^-1 H' >= A_cl W_a A_cl' (de Oliveira, Bernussou, Geromel 1999)."""
        if self.dilation is None:
            return self.W[a]
        return self.V[a] + self.V[a].T - self.W[a]

    def ct_constraint(self, cp, a: int, extra, margin: float, cones: list):
        """L_K(W)_a + extra_a <= -margin I; dilated: its sufficient 2n x 2n form."""
        d, W, H = self.d, self.W, self.H[a]
        R = sum(d.P[b, a] * W[b] for b in range(d.N) if d.P[b, a] != 0) + extra
        if self.dilation is None:
            return neg_cone(cp, H + H.T + R, d.n, cones, margin)
        eps, V = self.dilation, self.V[a]
        cross = W[a] - V.T + eps * H
        block = cp.bmat([[H + H.T + R, cross], [cross.T, -eps * (V + V.T)]])
        return neg_cone(cp, self.symmetric(block), 2 * d.n, cones, margin)

    def dt_constraints(self, cp, extra: list, margin: float, coupling: str, cones: list,
                       scale: float = 1.0) -> tuple[list, dict]:
        """scale W_a - sum_b p_ba (H_b D_b^-1 H_b' + extra_b) >= margin I for every a."""
        d, n, W, H = self.d, self.d.n, self.W, self.H
        D = [self.inverse_bound(b) for b in range(d.N)]
        cons: list = []
        if coupling == "lifted":
            M = [cp.Variable((n, n), symmetric=True, name=f"M{b}") for b in range(d.N)]
            for b in range(d.N):
                block = self.symmetric(cp.bmat([[M[b], H[b]], [H[b].T, D[b]]]))
                cons.append(psd_cone(cp, block, 2 * n, cones))
            for a in range(d.N):
                rhs = sum(d.P[b, a] * (M[b] + extra[b]) for b in range(d.N) if d.P[b, a] > 0)
                cons.append(psd_cone(cp, scale * W[a] - rhs, n, cones, margin))
            return cons, {"M": M}
        for a in range(d.N):
            pred = [b for b in range(d.N) if d.P[b, a] > 0]
            corner = scale * W[a] - sum(d.P[b, a] * extra[b] for b in pred) - margin * np.eye(n)
            row = [math.sqrt(d.P[b, a]) * H[b] for b in pred]
            rows = [[corner, *row]] + [
                [row[k].T] + [D[pred[c]] if c == k else np.zeros((n, n))
                              for c in range(len(pred))] for k in range(len(pred))]
            cons.append(psd_cone(cp, self.symmetric(cp.bmat(rows)), n * (1 + len(pred)), cones))
        return cons, {}


def _check_forward(coupling: str, margin: float, dilation: Any) -> tuple[str, float, Any]:
    coupling = check_option(coupling, "coupling", _COUPLINGS)
    margin = check_positive(margin, "margin")
    if dilation is not None:
        dilation = check_positive(dilation, "dilation")
    return coupling, margin, dilation


def _check_weights(weights: Any, N: int) -> np.ndarray | None:
    if weights is None:
        return None
    w = as_vector(weights, "weights", N)
    if not np.all(w > 0):
        raise ValueError(f"weights must be positive (one per mode), got {weights!r}")
    return w


def stabilisation(A: Any, B: Any, Q: Any, C: Any = None, *, discrete: bool = False,
                  index: Any = None, alpha: float = 0.0, coupling: str = "lifted",
                  dilation: float | None = None, margin: float = STAB_MARGIN,
                  weights: Any = None) -> Formulation:
    r"""Mean-square stabilising gains ``u = K_g C_a x`` in the forward form (module docstring).

    Continuous time: :math:`\mathcal{L}_K(W)_a + 2\alpha W_a \le -\text{margin}\,I`
    (the loop's second-moment abscissa below :math:`-2\alpha`); discrete time:
    :math:`(1 - \alpha) W_a - \sum_b p_{ba} H_b W_b^{-1} H_b^T \ge \text{margin}\,I` (the
    second-moment spectral radius below :math:`1 - \alpha`); :math:`W_a \ge I`.  Of the
    solutions it takes one minimising :math:`s \ge \lambda_{\max}(W_a)` and
    :math:`s \ge \|Z_a\|_F` (or :math:`\|F_g\|_F`): a bounded certificate and no
    arbitrarily large gains.  Exact (necessary and sufficient) for state feedback with
    mode-dependent gains; sufficient otherwise.  With ``weights`` :math:`w_a` the
    structure of the shared gains is :math:`\hat C_a W_a = w_a Y_g \hat C_a` (dilated:
    the slack of mode a is :math:`w_a V_g`) and the bounds scale alike,
    :math:`w_a I \le W_a \le s\,w_a I`.

    Parameters
    ----------
    A, B : array_like
        Stacks (N, n, n) and (N, n, m).
    Q : array_like
        Generator (continuous time) or transition matrix (``discrete=True``), (N, N).
    C : array_like, optional
        The fed-back output (N, p, n); default the state.
    discrete : bool
    index : array_like of int, optional
        Gain index of each mode (default: its own gain); G = max + 1 gains.
    alpha : float
        Decay margin (module docstring), default 0.
    coupling : {'lifted', 'schur'}
        Discrete time only: the coupling term (module docstring).
    dilation : float, optional
        Use the dilated form (module docstring) with the slack :math:`V_g` shared by the
        modes of gain g.  Continuous time: the value is :math:`\epsilon` in units of the
        balanced time scale; discrete time: the form has no parameter and any positive
        value selects it.
    margin : float
        Strictness relative to :math:`W_a \ge I` (default ``STAB_MARGIN``).
    weights : array_like, optional
        Positive scalars, one per mode, that let the variables of modes sharing a gain
        differ in scale (:func:`mjls.design.congruence.shared_output`): with the
        stationary distribution the form contains :math:`W_a = \pi_a X`, the second
        moments of a loop with the common Lyapunov function :math:`x^T X^{-1} x`.
        Default: all one.

    Returns
    -------
    Formulation

    Examples
    --------
    >>> import numpy as np, cvxpy as cp
    >>> f = stabilisation([[[1.0]], [[2.0]]], [[[1.0]], [[1.0]]], [[-1, 1], [1, -1]])
    >>> f.problem().solve(solver="CLARABEL") is not None
    True
    >>> bool(np.all(np.array([[1.0], [2.0]])[:, :, None] + f.gains() < 0))
    True
    """
    cp = require_cvxpy("design")
    d = FormData(A, B, C, Q, discrete, index)
    alpha = check_positive(alpha, "alpha", allow_zero=True)
    coupling, margin, dilation = _check_forward(coupling, margin, dilation)
    weights = _check_weights(weights, d.N)
    if d.discrete and alpha >= 1:
        raise ValueError(f"alpha must be below 1 in discrete time, got {alpha!r}")
    n, cones = d.n, []
    form = _Forward(cp, d, dilation, weights)
    w = np.ones(d.N) if weights is None else weights
    s = cp.Variable(name="s")
    cons = list(form.gm.constraints)
    cons += [psd_cone(cp, Wa - wa * np.eye(n), n, cones) for Wa, wa in zip(form.W, w, strict=True)]
    cons += [Wa << s * wa * np.eye(n) for Wa, wa in zip(form.W, w, strict=True)]
    cons += [cp.norm(V, "fro") <= s for V in form.gm.free + form.slack]
    extra_vars = {}
    if d.discrete:
        more, extra_vars = form.dt_constraints(cp, [np.zeros((n, n))] * d.N, margin,
                                               coupling, cones, scale=1 - alpha)
        cons += more
    else:
        shift = 2 * alpha / d.rate
        cons += [form.ct_constraint(cp, a, shift * form.W[a], margin, cones)
                 for a in range(d.N)]
    return Formulation("forward-stabilisation", {**form.variables(), **extra_vars}, cons, s,
                       tuple(cones), lambda: d.user_gains(form.gm.gains()), lambda: None)


def h2(A: Any, B: Any, Q: Any, G: Any, C: Any = None, *, Cz: Any = None, Du: Any = None,
       discrete: bool = False, index: Any = None, coupling: str = "lifted",
       dilation: float | None = None, margin: float = H2_MARGIN,
       weights: Any = None) -> Formulation:
    r"""H2 gains in the forward form (Costa, do Val and Geromel 1997; module docstring).

    The loop :math:`dx = (A_a + B_a K_g C_a) x\,dt + G_a\,dw`, performance output
    :math:`z = [C_{z,a} x; D_{u,a} u]`; the objective is the squared H2 level in scaled
    units, and ``level()`` its square root in the user's.  The optimum for state feedback
    with mode-dependent gains; an upper bound of the loop's H2 norm otherwise.  Needs a
    unique stationary distribution of Q.

    Parameters
    ----------
    A, B, Q, C, discrete, index, coupling, dilation, weights
        As :func:`stabilisation`.
    G : array_like
        Noise input (N, n, l), one for all modes or a stack.
    Cz : array_like, optional
        State part of the performance output (r, n); default the identity.
    Du : array_like, optional
        Control part (k, m); default the identity.
    margin : float
        Strictness of the stationary inequality in scaled units (``H2_MARGIN``).

    Returns
    -------
    Formulation

    Examples
    --------
    >>> import numpy as np
    >>> f = h2([[[-1.0]]], [[[1.0]]], [[0.0]], [[[1.0]]])
    >>> _ = f.problem().solve(solver="CLARABEL")
    >>> print(f"{f.gains()[0, 0, 0]:.4f} {f.level():.4f}")   # control.lqr: K = 1 - sqrt(2)
    -0.4142 0.6436
    """
    cp = require_cvxpy("design")
    d = FormData(A, B, C, Q, discrete, index, inputs=G, Cz=np.eye(np.shape(A)[-1]) if Cz is None
              else Cz, Du=Du)
    coupling, margin, dilation = _check_forward(coupling, margin, dilation)
    pi = stationary_distribution(d.Q)
    n, k, cones = d.n, d.Du.shape[1], []
    form = _Forward(cp, d, dilation, _check_weights(weights, d.N))
    X = [cp.Variable((k, k), symmetric=True, name=f"X{a}") for a in range(d.N)]
    noise = [pi[a] * d.In[a] @ d.In[a].T for a in range(d.N)]
    cons = list(form.gm.constraints)
    for a in range(d.N):
        U = d.Du[a] @ form.Z[a]
        block = form.symmetric(cp.bmat([[X[a], U], [U.T, form.inverse_bound(a)]]))
        cons.append(psd_cone(cp, block, n + k, cones))
    extra_vars = {}
    if d.discrete:
        more, extra_vars = form.dt_constraints(cp, noise, margin, coupling, cones)
        cons += more
    else:
        cons += [form.ct_constraint(cp, a, noise[a], margin, cones) for a in range(d.N)]
    W = form.W
    objective = sum(cp.trace(d.Cz[a] @ W[a] @ d.Cz[a].T) + cp.trace(X[a]) for a in range(d.N))

    def level():
        return math.sqrt(max(float(objective.value), 0.0)) * d.wscale * d.zscale
    return Formulation("forward-h2", {**form.variables(), "X": X, **extra_vars}, cons,
                       objective, tuple(cones), lambda: d.user_gains(form.gm.gains()), level,
                       unit=d.wscale * d.zscale)


# -- H-infinity: the congruence form with a lifted coupling ------------------------------------
def hinf_ct_block(cp, d: FormData, S, Z, R: dict, a: int, t):
    """The bounded real lemma of mode a after congruence by S_a; R: successor b -> R_ab."""
    n, l = d.n, d.In.shape[2]
    r, k = d.Cz.shape[1], d.Du.shape[1]
    H = d.A[a] @ S[a] + d.B[a] @ Z[a]
    corner = H + H.T + d.P[a, a] * S[a] + sum(d.P[a, b] * Rb for b, Rb in R.items())
    Dz = d.Du[a] @ Z[a]
    zero = np.zeros
    return cp.bmat([
        [corner, d.In[a], S[a] @ d.Cz[a].T, Dz.T],
        [d.In[a].T, -t * np.eye(l), zero((l, r)), zero((l, k))],
        [d.Cz[a] @ S[a], zero((r, l)), -np.eye(r), zero((r, k))],
        [Dz, zero((k, l)), zero((k, r)), -np.eye(k)]]), n + l + r + k


def hinf_dt_block(cp, d: FormData, S, Z, Phi, a: int, t):
    """Schur form of the discrete bounded real lemma with Phi_a in place of E_a(P)^-1."""
    n, l = d.n, d.In.shape[2]
    r, k = d.Cz.shape[1], d.Du.shape[1]
    H = d.A[a] @ S[a] + d.B[a] @ Z[a]
    Dz = d.Du[a] @ Z[a]
    zero = np.zeros
    return cp.bmat([
        [-S[a], zero((n, l)), H.T, S[a] @ d.Cz[a].T, Dz.T],
        [zero((l, n)), -t * np.eye(l), d.In[a].T, zero((l, r)), zero((l, k))],
        [H, d.In[a], -Phi[a], zero((n, r)), zero((n, k))],
        [d.Cz[a] @ S[a], zero((r, l)), zero((r, n)), -np.eye(r), zero((r, k))],
        [Dz, zero((k, l)), zero((k, n)), zero((k, r)), -np.eye(k)]]), 2 * n + l + r + k


def _edges(d: FormData) -> dict:
    """Successors b of every mode a with q_ab > 0 (b != a in continuous time)."""
    out: dict = {}
    for a in range(d.N):
        succ = [b for b in range(d.N) if d.P[a, b] > 0 and (d.discrete or b != a)]
        if succ:
            out[a] = succ
    return out


def hinf_data(cp, A, B, Q, E, C, Cz, Du, discrete: bool, index, gamma, margin: float,
              centred: bool):
    """The data of an H-infinity form, its margin and the centring variable (or None).

    Centred, the margin is the variable s that the problem maximises.
    """
    d = FormData(A, B, C, Q, discrete, index, inputs=E,
                 Cz=np.eye(np.shape(A)[-1]) if Cz is None else Cz, Du=Du, white=False)
    margin = check_positive(margin, "margin")
    if centred and gamma is None:
        raise ValueError("centred=True needs a level gamma (the point is centred at it)")
    s = cp.Variable(name="s") if centred else None
    return d, margin if s is None else s, s


def hinf(A: Any, B: Any, Q: Any, E: Any, C: Any = None, *, Cz: Any = None, Du: Any = None,
         discrete: bool = False, index: Any = None, gamma: float | None = None,
         margin: float = HINF_MARGIN, centred: bool = False) -> Formulation:
    r"""H-infinity gains in the congruence form with a lifted coupling (module docstring).

    The loop :math:`\dot x = (A_a + B_a K_g C_a) x + E_a w`,
    :math:`z = [C_{z,a} x; D_{u,a} u]`, mode observed.  With ``gamma=None`` the objective
    is :math:`\gamma^2` in scaled units and ``level()`` the optimum :math:`\gamma`; with a
    level ``gamma`` it is a feasibility problem at that level (the caller may then seek a
    well-centred point).  Exactly today's congruence LMI (:func:`mjls.hinf_synthesis`),
    with cones of size 2n per edge of the chain instead of a block that grows with N:
    the optimum for mode-dependent state feedback, sufficient otherwise.

    Parameters
    ----------
    A, B, Q, C, discrete, index
        As :func:`stabilisation`.
    E : array_like
        Disturbance input (N, n, l).
    Cz, Du : array_like, optional
        As :func:`h2`.
    gamma : float, optional
        Fixed level (user units); default: minimise it.
    margin : float
        Strictness of the LMIs in scaled units (``HINF_MARGIN``).
    centred : bool
        With ``gamma``: seek the most strictly feasible point at that level instead, the
        largest :math:`s \le 1` with :math:`S_a \ge sI` and every bounded real block
        :math:`\le -sI` (``margin`` is then unused; the objective is :math:`-s`).

    Returns
    -------
    Formulation

    Examples
    --------
    >>> f = hinf([[[-1.0]]], [[[1.0]]], [[0.0]], [[[1.0]]])
    >>> _ = f.problem().solve(solver="CLARABEL")
    >>> print(f"{f.level():.4f}")   # 1/sqrt(2), approached by high gain
    0.7071
    """
    cp = require_cvxpy("design")
    d, margin, s = hinf_data(cp, A, B, Q, E, C, Cz, Du, discrete, index, gamma, margin,
                             centred)
    n, cones, edges = d.n, [], _edges(d)
    blocks = Blocks(cp, n, d.measured_coordinates())
    S = [blocks.variable(f"S{a}") for a in range(d.N)]
    gm = GainMap(cp, d, S, blocks)
    cons = list(gm.constraints) + [c for Sa in S for c in blocks.psd([[Sa]], cones, margin)]
    unit = d.wscale * d.zscale
    t = cp.Variable(name="gamma2") if gamma is None else (
        check_positive(gamma, "gamma") / unit) ** 2
    R = {(a, b): blocks.variable(f"R{a}_{b}") for a, succ in edges.items() for b in succ}
    Phi = [blocks.variable(f"Phi{a}") for a in range(d.N)]
    for a, succ in edges.items():
        for b in succ:
            inner = Phi[a] if d.discrete else S[a]
            cons += blocks.psd([[R[a, b], inner], [inner, S[b]]], cones)
        if d.discrete:
            cons += blocks.psd([[Phi[a] - sum(d.P[a, b] * R[a, b] for b in succ)]], [])
    Rmap = {a: {b: R[a, b] for b in succ} for a, succ in edges.items()}
    for a in range(d.N):
        if d.discrete:
            M, size = hinf_dt_block(cp, d, S, gm.Z, Phi, a, t)
        else:
            M, size = hinf_ct_block(cp, d, S, gm.Z, Rmap.get(a, {}), a, t)
        cons.append(neg_cone(cp, M, size, cones, margin))
    objective = t if gamma is None else None
    if s is not None:
        cons.append(s <= 1)
        objective = -s

    def level():
        value = float(t.value) if gamma is None else t
        return math.sqrt(max(value, 0.0)) * unit
    variables = {"S": S, "R": list(R.values())}
    if d.discrete:
        variables["Phi"] = Phi
    return Formulation("lifted-hinf", variables, cons, objective, tuple(cones),
                       lambda: d.user_gains(gm.gains()), level, unit=unit)

