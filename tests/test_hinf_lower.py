"""The exact lower value of the H-infinity norm: the quadratic forms of its excitations.

``mjls.hinf`` computes the energies of z and w under w = L_r x + e, e = H xi, from the
block-triangular structure of the augmented loop (x, xi): base Gramians of N n^2 unknowns,
a coupled Sylvester equation for the cross block and a small coupled Lyapunov equation for
the form.  The reference here builds the augmented loop [[A_i + E_i L_i, E_i H], [0, S]]
and solves its coupled observability Gramian with one Kronecker matrix, written in this
file; the two must agree to rounding.
"""

import numpy as np
import pytest
from _systems import rate_matrix, stable_modes, transition_matrix

import mjls
from mjls.hinf import _excitation_forms, _gramians, _matched_forms, best_disturbance


def adjoint_matrix(A, Q, dt):
    """Row-major Kronecker matrix of Z -> (A_i^T Z_i + Z_i A_i + sum_j q_ij Z_j)_i, or of
    Z -> (A_i^T sum_j p_ij Z_j A_i)_i."""
    N, m = A.shape[0], A.shape[1]
    eye = np.eye(m)
    M = np.zeros((N * m * m, N * m * m))
    for i in range(N):
        rows = slice(i * m * m, (i + 1) * m * m)
        for j in range(N):
            cols = slice(j * m * m, (j + 1) * m * m)
            M[rows, cols] = Q[i, j] * (np.kron(A[i].T, A[i].T) if dt else np.eye(m * m))
        if not dt:
            M[rows, rows] += np.kron(A[i].T, eye) + np.kron(eye, A[i].T)
    return M


def augmented_forms(A, E, C, F, Q, L, S, dt):
    """(N_z, N_w) from the Gramians of the augmented loop, e = H xi with H = [I 0]."""
    N, n, l = E.shape
    k = S.shape[0]
    H = np.eye(l, k)
    Aa = np.zeros((N, n + k, n + k))
    Aa[:, :n, :n], Aa[:, :n, n:], Aa[:, n:, n:] = A + E @ L, E @ H, S
    Cz = np.concatenate([C + F @ L, F @ H], axis=2)
    Cw = np.concatenate([L, np.broadcast_to(H, (N, l, k))], axis=2)
    M = adjoint_matrix(Aa, Q, dt)
    lhs = np.eye(M.shape[0]) - M if dt else -M
    out = []
    for Cx in (Cz, Cw):
        R = np.swapaxes(Cx, 1, 2) @ Cx
        Z = np.linalg.solve(lhs, R.reshape(-1)).reshape(N, n + k, n + k)
        out.append(Z[:, n:, n:])
    return out


def excitation_matrix(decay, frequency, l, dt):
    """S of the excitation named by (decay, frequency) as WorstCaseDisturbance describes it."""
    if frequency is None:
        # the continuous-time decay e = v e^{-at}; the discrete-time impulse e_0 = v
        return np.zeros((l, l)) if dt else -decay * np.eye(l)
    if frequency == 0.0 or (dt and frequency == np.pi):
        return (np.cos(frequency) * decay if dt else -decay) * np.eye(l)
    c, s = np.cos(frequency), np.sin(frequency)
    base = decay * np.array([[c, s], [-s, c]]) if dt else \
        np.array([[-decay, frequency], [-frequency, -decay]])
    return np.kron(base, np.eye(l))


def random_case(seed, dt, N=3, n=3, l=2, r=2):
    rng = np.random.default_rng(seed)
    A = stable_modes(rng, N, n, dt, margin=1.0)
    Q = transition_matrix(rng, N) if dt else rate_matrix(rng, N)
    E, C = rng.normal(size=(N, n, l)), rng.normal(size=(N, r, n))
    F, L = rng.normal(size=(N, r, l)), 0.1 * rng.normal(size=(N, l, n))
    loop = mjls.MarkovJumpSystem(A + E @ L, np.zeros((N, n, 0)), np.eye(n), Q, dt=dt)
    assert mjls.ms_stability(loop).stable
    return A, E, C, F, Q, L


def relative(X, Y):
    return float(np.max(np.abs(X - Y)) / np.max(np.abs(Y)))


@pytest.mark.parametrize("seed", range(4))
def test_decay_forms_equal_the_augmented_gramians(seed):
    A, E, C, F, Q, L = random_case(seed, 0.0)
    forms = _excitation_forms(A, E, C, F, Q, L, False)
    assert len(forms) == 7
    for Nz, Nw, a in forms:
        Rz, Rw = augmented_forms(A, E, C, F, Q, L, -a * np.eye(2), False)
        assert relative(Nz, Rz) < 1e-10 and relative(Nw, Rw) < 1e-10


@pytest.mark.parametrize("dt", [0.0, 1.0])
@pytest.mark.parametrize("seed", range(4))
def test_matched_forms_equal_the_augmented_gramians(seed, dt):
    A, E, C, F, Q, L = random_case(seed, dt)
    forms = _matched_forms(A, E, C, F, Q, L, bool(dt))
    assert len(forms) == 3
    for Nz, Nw, a, w in forms:
        S = excitation_matrix(a, w, 2, dt)
        assert Nz.shape == (3, *S.shape)
        Rz, Rw = augmented_forms(A, E, C, F, Q, L, S, bool(dt))
        assert relative(Nz, Rz) < 1e-10 and relative(Nw, Rw) < 1e-10


def test_impulse_forms_equal_the_gramians_of_the_loop():
    """Discrete time: e_0 = v, so N_z = F^T F + E^T E(Z) E with Z the loop's Gramian."""
    A, E, C, F, Q, L = random_case(3, 1.0)
    (Nz, Nw, decay), = _excitation_forms(A, E, C, F, Q, L, True)
    assert decay is None
    Rz, Rw = augmented_forms(A, E, C, F, Q, L, np.zeros((2, 2)), True)
    assert relative(Nz, Rz) < 1e-10 and relative(Nw, Rw) < 1e-10


def near_boundary(A, Q, dt, margin):
    """The modes shifted (scaled) so that the mean-square abscissa is -margin |abscissa|
    (the spectral radius 1 - margin)."""
    N, n = A.shape[0], A.shape[1]
    verdict = mjls.ms_stability(mjls.MarkovJumpSystem(A, np.zeros((N, n, 0)), np.eye(n), Q,
                                                      dt=dt))
    if dt:
        return A * np.sqrt((1 - margin) / verdict.radius)
    return A - 0.5 * verdict.abscissa * (1 - margin) * np.eye(n)


@pytest.mark.parametrize("margin", [None, 1e-6])
@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_matrix_free_gramians_equal_the_dense_ones(dt, margin, monkeypatch):
    """Beyond the dense limit the same equations are solved by GMRES, also near the
    stability boundary, where the Gramian is large (about 1/margin)."""
    rng = np.random.default_rng(5)
    N, n = 3, 12
    A = stable_modes(rng, N, n, dt)
    Q = transition_matrix(rng, N) if dt else rate_matrix(rng, N)
    if margin is not None:
        A = near_boundary(A, Q, dt, margin)
    R = [np.stack([M.T @ M for M in rng.normal(size=(N, 2, n))])]
    M = adjoint_matrix(A, Q, dt)
    lhs = np.eye(M.shape[0]) - M if dt else -M
    dense = np.linalg.solve(lhs, R[0].reshape(-1)).reshape(N, n, n)
    monkeypatch.setattr(mjls.hinf, "GRAMIAN_DENSE_LIMIT", 0)
    (free,) = _gramians(A, Q, R, bool(dt))
    terms = M @ free.reshape(-1), free.reshape(-1), R[0].reshape(-1)
    residual = (terms[0] - terms[1] if dt else terms[0]) + terms[2]
    assert np.linalg.norm(residual) <= 1e-11 * sum(np.linalg.norm(t) for t in terms)
    # the conditioning (about 1/margin) bounds the agreement with the dense solve
    assert relative(free, dense) < 1e-9 * (1.0 if margin is None else 1 / margin)


@pytest.mark.parametrize("dt", [0.0, 1.0])
def test_best_disturbance_is_attained_by_its_excitation(dt):
    """The returned gain is the ratio of the augmented energies of the named signal."""
    A, E, C, F, Q, L = random_case(1, dt)
    d = best_disturbance(A, E, C, F, Q, L, bool(dt))
    assert d.gain > 0
    S = excitation_matrix(d.decay, d.frequency, 2, dt)
    Rz, Rw = augmented_forms(A, E, C, F, Q, d.feedback, S, bool(dt))
    v, i = d.vector, d.mode
    assert np.sqrt((v @ Rz[i] @ v) / (v @ Rw[i] @ v)) == pytest.approx(d.gain, rel=1e-10)
