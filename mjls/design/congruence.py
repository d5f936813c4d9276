r"""The congruence formulations: LMIs in :math:`S = P^{-1}` and the gain products.

**Lyapunov criteria** (:class:`CongruenceLMI`; the paper's eqs. 24 and 30, Propositions 2
and 3).  Per loop state :math:`a` with mode :math:`i = i(a)` and gain index
:math:`g = g(a)`, :math:`H_a = A_i S_a + B_i F_g C_i` and only the loop states :math:`b`
the chain reaches from :math:`a` (:meth:`TimeDomain.reached`):

.. math::

    \text{continuous: }
    \begin{bmatrix} H_a + H_a^T + (q_{aa} + \bar\gamma_1) S_a & [\sqrt{q_{ab}} S_a]_b \\
    \ast & -\operatorname{diag}(S_b)_b \end{bmatrix} \le 0, \qquad
    \text{discrete: }
    \begin{bmatrix} -(1 - \bar\gamma_1) S_a & [\sqrt{p_{ab}} H_a^T]_b \\
    \ast & -\operatorname{diag}(S_b)_b \end{bmatrix} \le 0 ,

with the structural constraint :math:`C_i S_a = Y_g C_i` and :math:`K_g = F_g Y_g^{-1}`.
The discrete block is the Schur complement of the congruence by :math:`S_a` of
:math:`\mathcal{Q}_a \le -\bar\gamma_1 P_a` (Costa, Fragoso and Marques 2005, ch. 3;
de Souza 2006 for the output-feedback structure).  With ``dilation`` :math:`\epsilon > 0`
(continuous time) the product :math:`A_i S_a` is replaced by :math:`A_i V_g` with a slack
:math:`V_g` shared by the gain, the extra block row
:math:`[S_a - V_g^T + \epsilon H_a,\ -\epsilon (V_g + V_g^T)]` keeping the condition
sufficient, and :math:`C_i V_g = Y_g C_i`.  The problem is homogeneous; the scale is fixed
by :math:`S_a \ge I` (stabilising) or :math:`\bar\gamma_3^{-1} I \le S_a \le
\bar\gamma_2^{-1} I` (PGC) and every block is imposed as :math:`\le -\text{margin}\cdot
s\,I` with :math:`s` the lower bound.  The PGC design values are ``cvxpy.Parameter``
objects, so a sweep re-solves one compiled problem.

**Norm criteria** (:class:`CongruenceNorm`; de Souza and Fragoso 1993, Costa, do Val and
Geromel 1997, Seiler and Sengupta 2003).  With :math:`Y_a = P_a^{-1}` and
:math:`U_a = K_g C^\text{fb}_a Y_a`, :math:`G_a = A_i Y_a + B_i U_a`, the bounded real lemma
(or, without the disturbance row and column, the Gramian inequality with the H2 objective)
is the LMI of :mod:`mjls.norm_synthesis` on the loop states.  :math:`U_a` is a free
variable for state feedback; for output feedback the gain products of the states sharing
gain :math:`g` are tied by :math:`C_i Y_a = V_g Z_g V_g^T C_i`, :math:`U_a = G_g V_g^T C_i`
(:math:`V_g` an orthonormal basis of the sum of the ranges of their :math:`C_i`), or, for a
gain of a single loop state, by the equivalent elimination of :func:`output_structure`.
"""

from __future__ import annotations

import math

import numpy as np

from .._linalg import sym
from .._sdp import EIG_RTOL, FEAS_RTOL, Checks, definite_slack, is_candidate, judge, solve_tight
from .criteria import BoundedReal, GuaranteedCost

#: Relative rank threshold of the output bases :math:`V_g` and of :math:`C_i`.
RANK_RTOL = 1e-12


# -- Lyapunov criteria ------------------------------------------------------------------------
def lyapunov_block(bmat, S, F, V, problem, G: np.ndarray, a: int, rate, dilation):
    """The block of loop state a at the generator G (module docstring), numpy or cvxpy."""
    i_gain = problem.sharing.index[a]
    A, B, C = problem.A[a], problem.B[a], problem.C[a]
    n = A.shape[0]
    H = A @ (S[a] if V is None else V[i_gain]) + B @ F[i_gain] @ C
    others = problem.domain.reached(G, a)
    zero = np.zeros((n, n))
    if problem.domain.discrete:
        corner = -(1 - rate) * S[a]
        below = [math.sqrt(G[a, b]) * H for b in others]
        right = [math.sqrt(G[a, b]) * H.T for b in others]
    else:
        corner = H + H.T + (G[a, a] + rate) * S[a]
        below = right = [math.sqrt(G[a, b]) * S[a] for b in others]  # S_a is symmetric
    if V is None:
        head, lead = [corner, *right], []
    else:
        cross = S[a] - V[i_gain].T + dilation * H
        head = [corner, cross, *right]
        lead = [[cross.T, -dilation * (V[i_gain] + V[i_gain].T)] + [zero] * len(others)]
    if not others and V is None:
        return corner
    pad = [zero] * (len(head) - len(others) - 1)
    rows = [head, *lead]
    for c, b in enumerate(others):
        rows.append([below[c], *pad] + [-S[b] if d == c else zero
                                        for d in range(len(others))])
    return bmat(rows)


class CongruenceLMI:
    """Propositions 2 and 3 on the loop states, with the gain variables shared by index."""

    name = "lmi-congruence"
    unit = 1.0

    def __init__(self, problem, dilation: float | None = None) -> None:
        if dilation is not None and problem.domain.discrete:
            raise ValueError("dilation is a continuous-time form; use dilation=None")
        self.problem, self.dilation = problem, dilation
        self.pgc = isinstance(problem.criterion, GuaranteedCost)

    def build(self, cp) -> tuple[list, object]:
        d, sharing = self.problem, self.problem.sharing
        K, G, n, m, p = len(sharing.modes), sharing.ngains, d.nstates, d.B.shape[2], \
            d.C.shape[1]
        dilated = self.dilation is not None
        self.S = [cp.Variable((n, n), symmetric=True, name=f"S{a}") for a in range(K)]
        self.Y = [cp.Variable((p, p), symmetric=not dilated, name=f"Y{g}") for g in range(G)]
        self.F = [cp.Variable((m, p), name=f"F{g}") for g in range(G)]
        self.V = [cp.Variable((n, n), name=f"V{g}") for g in range(G)] if dilated else None
        if self.pgc:
            self.gamma1 = cp.Parameter(pos=True, name="gamma1")
            self.s_lo = cp.Parameter(pos=True, name="inv_gamma3")
            self.s_hi = cp.Parameter(pos=True, name="inv_gamma2")
            self.set_design(*d.criterion.design)
            rate, lower = self.gamma1, self.s_lo
        else:
            rate, lower = 0.0, 1.0
        cons = self._structure(lower) + self._blocks(rate, lower)
        eye_n = np.eye(n)
        if self.pgc:
            self.gamma4 = cp.Variable(nonneg=True, name="gamma4")
            cons += [S << self.s_hi * eye_n for S in self.S]
            if d.noise.shape[2]:
                cons += [cp.norm(d.B[a] @ self.F[g] @ d.noise[a], "fro") <= self.gamma4
                         for a, g in enumerate(sharing.index)]
            return cons, self.gamma4
        # Any strictly feasible point scales into S_a >= I; among those, take the one with
        # the smallest max(lambda_max(S_a), ||F_g||_F): a well-conditioned P and no
        # arbitrary growth of F in directions the LMI does not see.
        t = cp.Variable(name="t")
        cons += [S << t * eye_n for S in self.S]
        cons += [cp.norm(Fg, "fro") <= t for Fg in self.F]
        cons += [cp.norm(Vg, "fro") <= t for Vg in self.V or ()]
        return cons, t

    def _structure(self, lower) -> list:
        """S_a >= lower I, C_i S_a = Y_g C_i (plus Y_g >= lower I where needed)."""
        d, sharing, cons, bounded = self.problem, self.problem.sharing, [], set()
        n, p = d.nstates, d.C.shape[1]
        for a, g in enumerate(sharing.index):
            shaped = self.S[a] if self.V is None else self.V[g]
            cons += [self.S[a] >> lower * np.eye(n), d.C[a] @ shaped == self.Y[g] @ d.C[a]]
            # For full row rank C_i, C_i S = Y C_i already gives Y >= lambda_min(S); the
            # redundant cone would only make the dual degenerate.  Otherwise Y_g has a free
            # part (it acts on outputs that carry noise only) that needs the bound.
            if g not in bounded and any(np.linalg.matrix_rank(d.C[b]) < p
                                        for b in sharing.members(g)):
                bounded.add(g)
                Yg = self.Y[g] if self.V is None else (self.Y[g] + self.Y[g].T) / 2
                cons.append(Yg >> lower * np.eye(p))
        return cons

    def _blocks(self, rate, lower) -> list:
        import cvxpy as cp

        cons = []
        for a in range(len(self.S)):
            # The block of a depends on row a of the generator only: impose it once per
            # distinct row (repeated identical cones make the problem dual degenerate).
            rows: list[np.ndarray] = []
            for G in self.problem.sharing.generators:
                if any(np.array_equal(G[a], r) for r in rows):
                    continue
                rows.append(G[a])
                M = lyapunov_block(cp.bmat, self.S, self.F, self.V, self.problem, G, a, rate,
                                   self.dilation)
                # the dilated block is symmetric by construction, from non-symmetric parts
                M = (M + M.T) / 2 if self.V is not None else M
                cons.append(M << -self.problem.criterion.margin * lower * np.eye(M.shape[0]))
        return cons

    def set_design(self, gamma1: float, gamma2: float, gamma3: float) -> None:
        self.gamma1.value, self.s_lo.value, self.s_hi.value = gamma1, 1 / gamma3, 1 / gamma2

    def refine(self, cp, solver, solver_options, what) -> float:
        return 0.0

    def level(self, optimum: float) -> float | None:
        return None

    def values(self) -> tuple:
        """(S, Y, F, V) at the solution (Y and S symmetrised; V None without dilation)."""
        S = sym(np.stack([v.value for v in self.S]))
        Y = np.stack([v.value for v in self.Y])
        Y = Y if self.V is not None else sym(Y)
        F = np.stack([v.value for v in self.F])
        V = None if self.V is None else np.stack([v.value for v in self.V])
        return S, Y, F, V

    def check(self, checks: Checks) -> None:
        """S_a > 0, Y_g > 0 (invertible if dilated), the structure, the bounds, the blocks."""
        d, sharing = self.problem, self.problem.sharing
        S, Y, F, V = self.values()
        for g, Yg in enumerate(Y):
            if V is None:
                checks.definite(f"Y[{g}] > 0", Yg)
            else:
                sv = np.linalg.svd(Yg, compute_uv=False)
                checks.require(f"Y[{g}] invertible", sv[-1] - EIG_RTOL * sv[0])
        design = d.criterion.design if self.pgc else None
        for a, g in enumerate(sharing.index):
            checks.definite(f"S[{a}] > 0", S[a])
            shaped = S[a] if V is None else V[g]
            checks.equality(f"C[{a}] S[{a}] = Y[{g}] C[{a}]",
                            np.linalg.norm(d.C[a] @ shaped - Y[g] @ d.C[a]),
                            np.linalg.norm(d.C[a]) * (np.linalg.norm(shaped)
                                                      + np.linalg.norm(Y[g])))
            if design is not None:
                eig = np.linalg.eigvalsh(S[a])
                checks.require(f"lambda_min(S[{a}]) >= 1/gamma3",
                               eig[0] - (1 - FEAS_RTOL) / design[2])
                checks.require(f"lambda_max(S[{a}]) <= 1/gamma2",
                               (1 + FEAS_RTOL) / design[1] - eig[-1])
        rate = 0.0 if design is None else design[0]
        generators = sharing.generators
        for v, G in enumerate(generators):
            at = f" at generator {v}" if len(generators) > 1 else ""
            for a in range(len(S)):
                M = lyapunov_block(np.block, S, F, V, d, G, a, rate, self.dilation)
                label = f"LMI block of {sharing.label(a)}{at}"
                if design is None:
                    checks.definite(f"{label} < 0", M, negative=True)
                else:
                    # eq. 30 needs only <= 0: the decay rate gamma1 > 0 makes it strict.
                    slack, tol = definite_slack(M, negative=True)
                    checks.require(f"{label} <= 0", slack, -FEAS_RTOL * tol / EIG_RTOL)

    def recover(self) -> np.ndarray:
        _, Y, F, _ = self.values()
        return np.stack([np.linalg.solve(Yg.T, Fg.T).T for Yg, Fg in zip(Y, F, strict=True)])

    def certificate(self) -> np.ndarray:
        """:math:`P_a = S_a^{-1}`."""
        return sym(np.linalg.inv(self.values()[0]))


# -- norm criteria ------------------------------------------------------------------------------
def output_structure(cp, C: np.ndarray, Y, m: int, name: str):
    """Constraints, U = K C Y and the gain recovery of ``u = K y`` for one Lyapunov variable.

    C Y = Yhat C for some Yhat  <=>  Y maps null(C) into itself, i.e. V_r^T Y V_0 = 0 with
    C = U_r S V_r^T (SVD, rank r) and V_0 a basis of null(C).  Then K C Y = G V_r^T with
    G = K U_r S (V_r^T Y V_r), a free variable; the recovered K is the minimum-norm one
    (no gain on output directions that C does not reach).
    """
    Uc, sv, Vt = np.linalg.svd(C)
    r = int(np.sum(sv > RANK_RTOL * max(sv.max(initial=0.0), 1e-300)))
    Ur, sv, Vr, V0 = Uc[:, :r], sv[:r], Vt[:r].T, Vt[r:].T
    cons = [Vr.T @ Y @ V0 == 0] if r and V0.shape[1] else []
    G = cp.Variable((m, r), name=name) if r else None

    def gain():
        if G is None:
            return np.zeros((m, C.shape[0]))
        core = Vr.T @ sym(Y.value) @ Vr
        return np.linalg.solve(core.T, G.value.T).T / sv @ Ur.T
    return cons, (G @ Vr.T if G is not None else np.zeros((m, C.shape[1]))), gain


def shared_output(cp, C: np.ndarray, X: list, m: int, name: str,
                  weights: np.ndarray | None = None):
    r"""Constraints, products :math:`K C_a X_a` and the gain recovery of one shared gain.

    For the loop states a that share ``u = K y`` (measurements ``C[a]``, Lyapunov-type
    variables ``X[a]``): with :math:`U` an orthonormal basis of the outputs some member
    sees and :math:`\hat C_a = U^T C_a`, impose :math:`\hat C_a X_a = w_a Y \hat C_a` and
    write :math:`K C_a X_a = w_a F \hat C_a`; then :math:`K = F Y^{-1} U^T` (zero on the
    outputs no member sees).  The positive scalars :math:`w_a` (``weights``, default one)
    let the members' variables differ in scale, as second moments do.  Every form's output
    structure (congruence, forward, lifted) is this one.  Returns the constraints, the
    products, ``gain()`` and the variable :math:`F` (None when no member measures
    anything).
    """
    p = C.shape[1]
    Uc, sv, _ = np.linalg.svd(np.concatenate(list(C), axis=1))
    r = int(np.sum(sv > RANK_RTOL * max(sv.max(initial=0.0), np.finfo(float).tiny)))
    if r == 0:  # every C_a of the gain is zero: no measurement, no gain
        return [], [np.zeros((m, C.shape[2]))] * len(C), lambda: np.zeros((m, p)), None
    U = Uc[:, :r]
    Y, F = cp.Variable((r, r), name=f"Z{name}"), cp.Variable((m, r), name=f"G{name}")
    hats = [U.T @ Ca for Ca in C]
    w = np.ones(len(C)) if weights is None else np.asarray(weights, dtype=float)
    cons = [hat @ Xa == wa * Y @ hat for hat, Xa, wa in zip(hats, X, w, strict=True)]

    def gain():
        return np.linalg.solve(Y.value.T, F.value.T).T @ U.T
    return cons, [wa * F @ hat for hat, wa in zip(hats, w, strict=True)], gain, F


class CongruenceNorm:
    """The H2 / H-infinity LMIs in (Y_a, U_a) on the loop states (module docstring)."""

    name = "lmi-congruence"
    unit = 1.0

    def __init__(self, problem) -> None:
        self.problem = problem
        self.hinf = isinstance(problem.criterion, BoundedReal)
        if problem.feedback == "state" and problem.sharing.ngains != len(problem.sharing.modes):
            raise ValueError("state feedback is designed with one gain per mode")

    def _variables(self, cp) -> list:
        d, sharing = self.problem, self.problem.sharing
        K, n, m, p = len(sharing.modes), d.nstates, d.B.shape[2], d.Cfb.shape[1]
        self.Y = [cp.Variable((n, n), symmetric=True, name=f"Y{a}") for a in range(K)]
        cons = [Ya >> 0 for Ya in self.Y]
        self.U, self._recover = [None] * K, []
        if d.feedback == "state":
            W = [cp.Variable((m, n), name=f"W{a}") for a in range(K)]
            self.U = W
            self._recover = [lambda a=a, W=W: np.linalg.solve(sym(self.Y[a].value).T,
                                                              W[a].value.T).T
                             for a in range(K)]
            return cons
        for g in range(sharing.ngains):
            members = sharing.members(g)
            if len(members) == 0:  # a gain that never acts
                self._recover.append(lambda: np.zeros((m, p)))
                continue
            if len(members) == 1:
                a = members[0]
                more, self.U[a], gain = output_structure(cp, d.Cfb[a], self.Y[a], m, f"G{g}")
                cons += more
                self._recover.append(gain)
                continue
            more, products, gain, _ = shared_output(cp, d.Cfb[members],
                                                 [self.Y[a] for a in members], m, f"{g}")
            cons += more
            for a, product in zip(members, products, strict=True):
                self.U[a] = product
            self._recover.append(gain)
        return cons

    def _block(self, cp, a: int, t):
        """The LMI of loop state a: [[corner, S^T], [S, diag]]; t = gamma^2 or None (H2)."""
        d, Y, U = self.problem, self.Y, self.U
        n, l = d.nstates, d.W.shape[2]
        G = d.A[a] @ Y[a] + d.B[a] @ U[a]
        rates = d.sharing.generator

        def row(x_part, w_part):
            return [x_part] + ([w_part] if t is not None else [])

        rz, ru = d.Cz.shape[1], d.Du.shape[1]
        stacks = [row(d.Cz[a] @ Y[a], np.zeros((rz, l))),
                  row(d.Du[a] @ U[a], np.zeros((ru, l)))]
        diag = [-np.eye(rz), -np.eye(ru)]
        for b in d.domain.reached(rates, a):
            root = math.sqrt(rates[a, b])
            stacks.append(row(root * G, root * d.W[a]) if d.domain.discrete
                          else row(root * Y[a], np.zeros((n, l))))
            diag.append(-Y[b])
        if d.domain.discrete:
            corner = [row(-Y[a], np.zeros((n, l)))]
            if t is not None:
                corner.append([np.zeros((l, n)), -t * np.eye(l)])
        else:
            corner = [row(G + G.T + rates[a, a] * Y[a], d.W[a])]
            if t is not None:
                corner.append([d.W[a].T, -t * np.eye(l)])
        dims = [M.shape[0] for M in diag]
        rows = [list(r) + [cp.transpose(s[k]) if isinstance(s[k], cp.Expression) else s[k].T
                           for s in stacks] for k, r in enumerate(corner)]
        rows += [list(s) + [diag[b] if c == b else np.zeros((dims[b], dims[c]))
                            for c in range(len(stacks))] for b, s in enumerate(stacks)]
        return cp.bmat(rows)

    def _h2_objective(self, cp):
        """Sum_a pi_a tr(W_a^T E_a(Y^-1) W_a) (discrete) or tr(W_a^T Y_a^-1 W_a), by epigraph."""
        d, Y = self.problem, self.Y
        pi, rates, K = d.stationary(), d.sharing.generator, len(self.Y)
        g = d.W.shape[2]
        terms, cons = [], []
        pairs = ([(a, b, pi[a] * rates[a, b]) for a in range(K) for b in range(K)
                  if rates[a, b] > 0]
                 if d.domain.discrete else [(a, a, pi[a]) for a in range(K)])
        for a, b, weight in pairs:
            if weight <= 0:
                continue
            Z = cp.Variable((g, g), symmetric=True)
            cons.append(cp.bmat([[Z, d.W[a].T], [d.W[a], Y[b]]]) >> 0)
            terms.append(weight * cp.trace(Z))
        return cp.sum(cp.hstack(terms)) if terms else cp.Constant(0.0), cons

    def build(self, cp) -> tuple[list, object]:
        cons = self._variables(cp)
        margin = self.problem.criterion.margin
        if self.hinf:
            self.t = cp.Variable(name="gamma_squared")
            objective = self.t
        else:
            self.t = None
            objective, more = self._h2_objective(cp)
            cons = cons + more
        self.lmis = [self._block(cp, a, self.t) for a in range(len(self.Y))]
        self.structure = cons
        self.objective = objective
        return cons + [M << -margin * np.eye(M.shape[0]) for M in self.lmis], objective

    def level(self, optimum: float) -> float:
        """The promised norm: the optimum (H2) or the optimum times ``1 + backoff``."""
        return optimum * (1 + self.problem.criterion.backoff) if self.hinf else optimum

    def refine(self, cp, solver, solver_options, what) -> float:
        """H-infinity: move to the most strictly feasible point at the promised level.

        The infimum over gains need not be attained (high gain); at a level just above it
        the most strictly feasible point has well-conditioned variables.
        """
        if not self.hinf:
            return 0.0
        level = self.level(math.sqrt(max(float(self.objective.value), 0.0)))
        s = cp.Variable(name="slack")
        n = self.problem.nstates
        centre = cp.Problem(cp.Maximize(s), self.structure + [s <= 1]
                            + [Ya >> s * np.eye(n) for Ya in self.Y]
                            + [M << -s * np.eye(M.shape[0]) for M in self.lmis]
                            + [self.t == level ** 2])
        status, elapsed = solve_tight(centre, solver, solver_options, what, cp)
        # The centre point is only a candidate: the analysis of the loop is its proof.
        if not is_candidate(status, s):
            judge(status, what, solver)
        return elapsed

    def check(self, checks: Checks) -> None:
        """Nothing to re-check here: the exact analysis of the loop is the proof."""

    def recover(self) -> np.ndarray:
        try:
            return np.stack([gain() for gain in self._recover])
        except (np.linalg.LinAlgError, TypeError, AttributeError):
            raise np.linalg.LinAlgError("singular variables") from None

    def certificate(self) -> np.ndarray:
        """:math:`P_a = Y_a^{-1}`."""
        return np.linalg.inv(sym(np.stack([Ya.value for Ya in self.Y])))


