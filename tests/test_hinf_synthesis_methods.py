"""H-infinity state feedback by the SDP, by the game Riccati equations, and the fallback."""

import numpy as np
import pytest

import mjls


def plant(seed: int, dt=0):
    rng = np.random.default_rng(seed)
    N, n, m = 2, 3, 2
    A = rng.standard_normal((N, n, n)) / np.sqrt(n) + (0.3 * np.eye(n) if dt == 0 else 0)
    if dt:
        A = 1.1 * A
    B = rng.standard_normal((N, n, m))
    Q = np.array([[-1.0, 1.0], [2.0, -2.0]]) if dt == 0 else np.array([[0.8, 0.2],
                                                                          [0.4, 0.6]])
    return mjls.MarkovJumpSystem(A, B, np.eye(n), Q, disturbance=rng.standard_normal((N, n, 1)),
                                 dt=dt)


@pytest.mark.parametrize("dt", [0, 1.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_riccati_gains_are_certified_and_never_better_than_the_sdp_optimum(seed, dt):
    sys = plant(seed, dt)
    sdp = mjls.hinf_synthesis(sys, method="lmi")
    game = mjls.hinf_synthesis(sys, method="riccati")
    assert game.method == "riccati" and game.solver is None and not game.optimal
    cl = sys.feedback(game.gains)
    assert mjls.ms_stability(cl).stable
    # certified independently: the loop's norm from w to [x; u] is at most the level
    loop = mjls.MarkovJumpSystem(np.stack([cl.stacked.A[i] for i in range(sys.nmodes)]),
                                 sys.stacked.disturbance,
                                 [np.vstack([np.eye(3), K]) for K in game.gains],
                                 sys.generator, dt=dt)
    assert mjls.hinf_norm(loop).norm <= game.level * (1 + 1e-5)
    # the SDP is exact for state feedback: no achieved level is below its optimum
    assert game.norm >= sdp.optimum * (1 - 1e-6)


def test_auto_falls_back_to_the_game_equations_when_the_sdp_fails(monkeypatch):
    from mjls import norm_synthesis

    def failing(*args, **kwargs):
        raise mjls.SolverError("forced", solver="CLARABEL", status="optimal_inaccurate")

    monkeypatch.setattr(norm_synthesis, "norm_design", failing)
    res = mjls.hinf_synthesis(plant(0))
    assert res.method == "riccati" and res.verified
    with pytest.raises(mjls.SolverError, match="forced"):
        mjls.hinf_synthesis(plant(0), method="lmi")


def test_bad_methods_are_refused():
    with pytest.raises(ValueError, match="method"):
        mjls.hinf_synthesis(plant(0), method="newton")
    sys = plant(0)
    out = mjls.MarkovJumpSystem(sys.stacked.A, sys.stacked.B, np.eye(3)[:2], sys.generator,
                                disturbance=sys.stacked.disturbance)
    with pytest.raises(ValueError, match="feedback='state'"):
        mjls.hinf_synthesis(out, feedback="output", method="riccati")
