"""The lifted H-infinity form in coordinates of the measured subspace (mjls.design._measured).

When every mode measures the same subspace, the structural constraint makes the Lyapunov
variables block diagonal in an adapted basis and the lifting variables may be taken block
diagonal too: the same LMI with smaller cones.  Checked against the same LMI built with full
variables, and by the exact analysis of the returned loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
from _systems import dense_chain

import mjls
from mjls.design import _forward as fw
from mjls.design._measured import measured_basis

cp = pytest.importorskip("cvxpy")


def _measured_plant(rng, N: int, n: int, m: int, p: int, discrete: bool):
    """Open-loop unstable modes that one static gain stabilises; every C_a has one row space.

    The row space is a random p-dimensional subspace (not a coordinate one): C_a = L_a V^T.
    """
    dt = True if discrete else 0
    Q = dense_chain(rng, N, discrete)
    V = scipy.stats.ortho_group.rvs(n, random_state=rng)[:, :p]
    C = rng.normal(size=(N, p, p)) @ V.T
    B = rng.normal(size=(N, n, m))
    while True:
        Abar = rng.normal(size=(N, n, n)) / math.sqrt(n)
        Abar = 0.5 * Abar if discrete else Abar - 1.5 * np.eye(n)
        K = rng.normal(size=(m, p))
        A = Abar - B @ K @ C
        stable = [mjls.ms_stability(mjls.MarkovJumpSystem(X, np.zeros((N, n, 0)),
                                                          np.zeros((N, 0, n)), Q,
                                                          dt=dt)).stable for X in (Abar, A)]
        if stable == [True, False]:
            return A, B, C, Q, rng.normal(size=(N, n, 1))


def test_measured_basis_is_orthogonal_and_spans_the_common_row_space():
    rng = np.random.default_rng(5)
    V = scipy.stats.ortho_group.rvs(5, random_state=rng)[:, :2]
    C = rng.normal(size=(3, 4, 2)) @ V.T           # 4 outputs of rank 2 per mode
    T, r = measured_basis(C)
    assert r == 2
    np.testing.assert_allclose(T.T @ T, np.eye(5), atol=1e-12)
    np.testing.assert_allclose(C @ T[:, r:], 0.0, atol=1e-12)
    # a projector test: T_1 spans exactly the row space of V^T
    np.testing.assert_allclose(T[:, :r] @ T[:, :r].T, V @ V.T, atol=1e-12)


@pytest.mark.parametrize("case", ["different row spaces", "full rank", "a blind mode"])
def test_no_common_measured_subspace_is_none(case):
    rng = np.random.default_rng(6)
    C = rng.normal(size=(2, 2, 4))
    if case == "full rank":
        C = rng.normal(size=(2, 4, 4))
    if case == "a blind mode":
        C[1] = 0.0
    assert measured_basis(C) is None


@pytest.mark.parametrize("discrete", [False, True])
def test_split_form_has_the_smaller_cones(discrete):
    rng = np.random.default_rng(7)
    A, B, C, Q, E = _measured_plant(rng, 3, 5, 2, 2, discrete)
    split = fw.hinf(A, B, Q, E, C, discrete=discrete)
    assert {4, 6} <= set(split.cones) and 10 not in split.cones
    # modes that measure different subspaces keep the full cones
    full = fw.hinf(A, B, Q, E, rng.normal(size=(3, 2, 5)), discrete=discrete)
    assert 10 in full.cones


def _level(f) -> float:
    problem = f.problem()
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert problem.status == "optimal"
    return f.level()


@pytest.mark.slow
@pytest.mark.parametrize("discrete", [False, True])
def test_split_form_is_the_full_form_and_its_gains_verify(discrete, monkeypatch):
    rng = np.random.default_rng(11)
    A, B, C, Q, E = _measured_plant(rng, 3, 5, 2, 2, discrete)
    split = _level(fw.hinf(A, B, Q, E, C, discrete=discrete))
    with monkeypatch.context() as m:
        # the same LMI with full (unsplit) variables and cones
        m.setattr(fw, "measured_basis", lambda C: None)
        f = fw.hinf(A, B, Q, E, C, discrete=discrete)
        assert 10 in f.cones
        full = _level(f)
    assert split == pytest.approx(full, rel=1e-6)
    sys = mjls.MarkovJumpSystem(A, B, C, Q, disturbance=E, dt=True if discrete else 0)
    res = mjls.hinf_synthesis(sys, feedback="output", form="forward")
    assert res.method == "lmi-forward" and res.optimum == pytest.approx(split, rel=1e-6)
    assert res.abscissa < 0 and res.norm <= res.level * (1 + res.rtol)
    # an independent analysis of the returned loop
    cert = mjls.hinf_norm(res.closed_loop, rtol=1e-4)
    assert cert.bracket[0] <= res.level * (1 + 1e-6)


def _dissipative_plant(rng, N: int, n: int, m: int, p: int):
    """Modes A_i = M_i - B_i K0 C with M_i + M_i^T <= -I: |x|^2 certifies u = K0 y."""
    C = np.eye(n)[:p]
    B = rng.normal(size=(N, n, m))
    S = rng.normal(size=(N, n, n))
    M = (S - np.swapaxes(S, 1, 2)) / 2 - np.eye(n)
    Q = dense_chain(rng, N, False)
    while True:
        A = M - B @ (2 * rng.normal(size=(m, p)) / math.sqrt(p)) @ C
        if not mjls.ms_stability(mjls.MarkovJumpSystem(A, np.zeros((N, n, 0)),
                                                       np.zeros((N, 0, n)), Q)).stable:
            return A, B, C, Q, rng.normal(size=(N, n, 2))


@pytest.mark.slow
def test_default_output_feedback_hinf_at_n12_is_certified():
    # n K = 48 > 24: the default form is 'auto', the forward (lifted, split) form first
    rng = np.random.default_rng(9)
    A, B, C, Q, E = _dissipative_plant(rng, 4, 12, 3, 6)
    sys = mjls.MarkovJumpSystem(A, B, C, Q, disturbance=E)
    res = mjls.hinf_synthesis(sys, feedback="output")
    assert res.method == "lmi-forward"
    assert mjls.ms_stability(res.closed_loop).stable
    assert res.norm <= res.level * (1 + res.rtol)


def test_blocks_parts_are_the_block_unknowns_and_agree_with_slices():
    from mjls.design._measured import Blocks
    blocks = Blocks(cp, 5, 2)
    X, Y = blocks.variable("X"), blocks.variable("Y")
    X1, X2 = blocks.parts(X)
    # an unknown's blocks are its own variables (no slicing for cvxpy to compile)
    assert isinstance(X1, cp.Variable) and isinstance(X2, cp.Variable)
    assert blocks.measured(X) is X1
    rng = np.random.default_rng(3)
    for V in X.variables() + Y.variables():
        V.value = (lambda M: M + M.T)(rng.normal(size=V.shape))
    Z = X - 0.5 * Y                       # a compound expression: its blocks are slices
    for whole in (X, Z):
        for part, block in zip(blocks.parts(whole), (slice(0, 2), slice(2, 5)), strict=True):
            np.testing.assert_array_equal(part.value, whole.value[block, block])
        np.testing.assert_array_equal(whole.value[:2, 2:], 0.0)
