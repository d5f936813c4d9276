"""The filter LMIs on the joint chain (the package docstring derives them), in cvxpy.

Continuous time: the Lyapunov matrix of joint state ``a = (i, l)`` is
``P_a = [[X_a, Z_l], [Z_l, Z_l]]`` and the filter variables are ``Ahat_l = Z_l A_f,l``,
``Bhat_l = Z_l B_f,l``, ``C_f,l``, ``D_f,l``.  Discrete time: ``P_a`` is free and the
dilation ``G_a = [[G1_a, G3_l], [G2_a, G3_l]]`` carries ``Ahat_l = G3_l A_f,l``,
``Bhat_l = G3_l B_f,l``.  Every block below is affine in the variables.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ._problem import FilterMatrices, Problem


class Variables(NamedTuple):
    """The decision variables (lists of cvxpy variables) and the margin ``s``."""

    P: list            # CT: X_a (n, n); DT: P_a (2n, 2n)
    Z: list            # CT: Z_l; DT: G3_l (n, n)
    G1: list           # DT only: G1_a, G2_a (n, n); empty in CT
    G2: list
    Ahat: list
    Bhat: list
    Cf: list
    Df: list
    W: list            # H2 only: W_a (q, q)


def variables(cp: Any, prob: Problem, h2: bool) -> Variables:
    K, M = len(prob.chain.modes), prob.noutputs
    n, p, r, q = prob.A.shape[1], prob.C.shape[1], prob.L.shape[1], prob.E.shape[2]
    discrete = prob.sys.isdtime()
    size = 2 * n if discrete else n
    return Variables(
        P=[cp.Variable((size, size), symmetric=True, name=f"P{a}") for a in range(K)],
        Z=[cp.Variable((n, n), symmetric=not discrete, name=f"Z{l}") for l in range(M)],
        G1=[cp.Variable((n, n), name=f"G1_{a}") for a in range(K)] if discrete else [],
        G2=[cp.Variable((n, n), name=f"G2_{a}") for a in range(K)] if discrete else [],
        Ahat=[cp.Variable((n, n), name=f"Ahat{l}") for l in range(M)],
        Bhat=[cp.Variable((n, p), name=f"Bhat{l}") for l in range(M)],
        Cf=[cp.Variable((r, n), name=f"Cf{l}") for l in range(M)],
        Df=[cp.Variable((r, p), name=f"Df{l}") for l in range(M)],
        W=[cp.Variable((q, q), symmetric=True, name=f"W{a}") for a in range(K)] if h2 else [],
    )


def _sym(M):
    return (M + M.T) / 2


def _coupled(G: np.ndarray, a: int, mats: list):
    """``sum_b G[a, b] mats[b]`` over the nonzero entries of row ``a``."""
    return sum(G[a, b] * mats[b] for b in np.flatnonzero(G[a]))


def constraints(cp: Any, prob: Problem, v: Variables, t: Any, s: Any, h2: bool) -> list:
    """The LMIs of every joint state with margin ``s`` (H-infinity: ``t = gamma^2``)."""
    bmat = cp.bmat
    G, outputs = prob.chain.generator, prob.chain.outputs
    K = len(outputs)
    n, q, r = prob.A.shape[1], prob.E.shape[2], prob.L.shape[1]
    discrete = prob.sys.isdtime()
    In, Iq, Ir = np.eye(n), np.eye(q), np.eye(r)
    if not discrete:
        P = [bmat([[v.P[a], v.Z[outputs[a]]], [v.Z[outputs[a]], v.Z[outputs[a]]]])
             for a in range(K)]
    cons = []
    for a in range(K):
        l = outputs[a]
        A, E, C, D, L, F = (prob.A[a], prob.E[a], prob.C[a], prob.D[a], prob.L[a], prob.F[a])
        first, second = (v.G1[a], v.G2[a]) if discrete else (v.P[a], v.Z[l])
        BC, BD = v.Bhat[l] @ C, v.Bhat[l] @ D
        XA = bmat([[first @ A + BC, v.Ahat[l]], [second @ A + BC, v.Ahat[l]]])
        XB = bmat([[first @ E + BD], [second @ E + BD]])
        Ccl = bmat([[L - v.Df[l] @ C, -v.Cf[l]]])
        Dcl = F - v.Df[l] @ D
        Zqn, Zrn = np.zeros((2 * n, q)), np.zeros((r, 2 * n))
        if discrete:
            Ga = bmat([[v.G1[a], v.Z[l]], [v.G2[a], v.Z[l]]])
            mid = Ga + Ga.T - _coupled(G, a, v.P)
            if h2:
                blocks = [bmat([[v.P[a], XA.T, Ccl.T], [XA, mid, Zrn.T], [Ccl, Zrn, Ir]]),
                          bmat([[v.W[a], XB.T, Dcl.T], [XB, mid, Zrn.T], [Dcl, Zrn, Ir]])]
            else:
                blocks = [bmat([[v.P[a], Zqn, XA.T, Ccl.T],
                                [Zqn.T, t * Iq, XB.T, Dcl.T],
                                [XA, XB, mid, Zrn.T],
                                [Ccl, Dcl, Zrn, Ir]])]
            cons += [_sym(B) >> s * np.eye(B.shape[0]) for B in blocks]
            cons.append(v.P[a] >> s * np.eye(2 * n))
            continue
        lyap = XA + XA.T + _coupled(G, a, P)
        if h2:
            cons += [_sym(bmat([[lyap, Ccl.T], [Ccl, -Ir]])) << -s * np.eye(2 * n + r),
                     _sym(bmat([[v.W[a], XB.T], [XB, P[a]]])) >> s * np.eye(q + 2 * n),
                     Dcl == 0]
        else:
            M = bmat([[lyap, XB, Ccl.T], [XB.T, -t * Iq, Dcl.T], [Ccl, Dcl, -Ir]])
            cons.append(_sym(M) << -s * np.eye(2 * n + q + r))
        cons.append(v.P[a] - v.Z[l] >> s * In)
    if not discrete:
        cons += [Z >> s * In for Z in v.Z]
    return cons


def h2_cost(v: Variables, pi: np.ndarray):
    """``sum_a pi_a tr W_a``: the squared H2 level of the LMIs."""
    return sum(pi[a] * v.W[a].trace() for a in range(len(v.W)))


def recover(v: Variables) -> FilterMatrices:
    """The filter from the solved variables: ``A_f = Z^-1 Ahat``, ``B_f = Z^-1 Bhat``."""
    Z = [np.asarray(z.value, dtype=float) for z in v.Z]
    Af = np.stack([np.linalg.solve(z, a.value) for z, a in zip(Z, v.Ahat, strict=True)])
    Bf = np.stack([np.linalg.solve(z, b.value) for z, b in zip(Z, v.Bhat, strict=True)])
    Cf = np.stack([np.asarray(c.value, dtype=float) for c in v.Cf])
    Df = np.stack([np.asarray(d.value, dtype=float) for d in v.Df])
    return FilterMatrices(Af, Bf, Cf, Df)
