"""Independent references for the LMI tests, written out in numpy and scipy.

Nothing here calls mjls's own moment or Lyapunov code: the stationary second moment is a
dense Kronecker solve built from the per-mode matrices, the coupled Lyapunov expressions
are written mode by mode.
"""

import numpy as np
import scipy.linalg


def stationary_distribution(Q, discrete):
    """pi with pi Q = 0 (continuous) or pi P = pi (discrete), sum 1.

    Two modes: the closed form pi = (q_10, q_01) / (q_01 + q_10), exact even when the
    chain almost never leaves a mode; more modes: a null space.
    """
    if len(Q) == 2:
        return np.array([Q[1, 0], Q[0, 1]]) / (Q[0, 1] + Q[1, 0])
    M = (Q - np.eye(len(Q))) if discrete else Q
    v = scipy.linalg.null_space(M.T)[:, 0]
    return v / v.sum()


def stationary_second_moment(cl):
    """trace of lim E[x x^T] of a closed loop (inputs zero), by one dense Kronecker solve."""
    A = [np.asarray(a) for a in cl.A]
    W = [np.asarray(w) for w in cl.process_noise]
    Q = np.asarray(cl.generator)
    N, n = len(A), A[0].shape[0]
    discrete = bool(cl.dt)
    pi = stationary_distribution(Q, discrete)
    eye = np.eye(n)
    noise = [pi[i] * (W[i] @ W[i].T).reshape(-1) for i in range(N)]
    if discrete:
        # X_j = sum_i p_ij (A_i X_i A_i^T + pi_i W_i W_i^T)
        T = np.block([[Q[i, j] * np.kron(A[i], A[i]) for i in range(N)] for j in range(N)])
        b = np.concatenate([sum(Q[i, j] * noise[i] for i in range(N)) for j in range(N)])
        x = np.linalg.solve(np.eye(N * n * n) - T, b)
    else:
        # 0 = A_j X_j + X_j A_j^T + sum_i q_ij X_i + pi_j W_j W_j^T
        L = scipy.linalg.block_diag(*[np.kron(eye, a) + np.kron(a, eye) for a in A])
        L = L + np.kron(Q.T, np.eye(n * n))
        x = np.linalg.solve(L, -np.concatenate(noise))
    X = x.reshape(N, n, n).sum(axis=0)
    return float(np.trace(X))


def qcal(A, P, Q, discrete=False):
    """The coupled Lyapunov expression of every mode, written out."""
    N = len(P)
    if discrete:
        return [A[i].T @ sum(Q[i, j] * P[j] for j in range(N)) @ A[i] - P[i]
                for i in range(N)]
    return [A[i].T @ P[i] + P[i] @ A[i] + sum(Q[i, j] * P[j] for j in range(N))
            for i in range(N)]


def max_eig(M):
    return np.linalg.eigvalsh(0.5 * (M + M.T))[-1]


def assert_certifies(cl, P, Q=None):
    """P_i > 0 and Qcal_i < 0 for the loop cl (at generator Q, default its own)."""
    Q = np.asarray(cl.generator) if Q is None else Q
    assert all(np.linalg.eigvalsh(Pi)[0] > 0 for Pi in P)
    assert all(max_eig(Qi) < 0 for Qi in qcal(cl.A, P, Q, bool(cl.dt)))


def assert_verified_synthesis(sys, res, ms_stability):
    """The claims a returned synthesis makes, re-derived from its S, Y, F."""
    K = [np.linalg.solve(Y.T, F.T).T for Y, F in zip(res.Y, res.F, strict=True)]
    np.testing.assert_allclose(np.stack(res.gains), np.stack(K), rtol=1e-10, atol=1e-12)
    for C, S, Y in zip(sys.C, res.S, res.Y, strict=True):
        scale = np.linalg.norm(C) * (np.linalg.norm(S) + np.linalg.norm(Y))
        assert np.linalg.norm(C @ S - Y @ C) <= 1e-6 * scale
        assert np.linalg.eigvalsh(S)[0] > 0 and np.linalg.eigvalsh(Y)[0] > 0
    cl = sys.feedback(res.gains)
    P = [np.linalg.inv(S) for S in res.S]
    for Q in res.generators:
        assert_certifies(cl, P, Q)
        assert ms_stability(cl.with_generator(Q)).stable
    # one scalar mode makes the bound exact: allow for the last digits only
    assert res.proven_bound >= stationary_second_moment(cl) * (1 - 1e-9)
