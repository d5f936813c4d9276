"""The syntheses on scaled versions of problems they solve unscaled.

A problem ``(A_i, B_i, E_i, C_i, Q)`` with performance output ``z = [C_z x; D_u u]`` is
changed without changing the control problem by

* a time scale ``c`` (continuous time): ``A, B, E, Q`` times ``c`` and the white noise
  times ``sqrt(c)``.  Gains are unchanged; the H-infinity norm is unchanged (an L2 gain does
  not see the clock), and so is the H2 norm (the Gramian of ``c A`` with noise
  ``c G G^T`` is that of ``A`` with ``G G^T``);
* magnitudes: ``u = s_u u~`` (``B s_u``, ``D_u s_u``), ``y~ = s_y y`` (``s_y C`` and the
  measurement noise ``s_y D``), ``w = s_w w~`` (``E s_w``), ``z~ = s_z z``.  Gains map
  as ``K = s_u K~ s_y``; norms scale by ``s_w s_z``;
* a state similarity ``x = T x~`` (state feedback only: the structural constraint
  ``C_i W_i = Y_i C_i`` of output feedback depends on the basis): ``T^-1 A T``,
  ``T^-1 B``, ``T^-1 E``, ``C_z T``; gains map as ``K = K~ T^-1``, norms are unchanged.

The norm designs in the congruence form solve balanced data (``mjls.design.balance``).
Each test solves the problem unscaled, then scaled, and checks that the scaled design
succeeds, that its optimum follows the law above (to ``RTOL``), and that its gains, mapped
back, are verified on the unscaled loop by the exact analysis.
"""

import math

import numpy as np
import pytest
from conftest import requires

import mjls

pytestmark = requires("cvxpy")

#: Agreement of the optima of a scaled and an unscaled design (the SDP optima are flat:
#: the solver's accuracy, not the law, sets this).
RTOL = 1e-4

TIME = (1e-4, 1e4)

#: A seed whose plant the output-feedback designs and SSC solve unscaled (seeds 0 to 11:
#: only 7 and 10; static output feedback through two of three states is often out of
#: reach of the structural LMI).
OUTPUT_SEED = 7
MAGNITUDE = (1e-5, 1e5)


def plant(seed, dt=0.0, N=2, n=3, m=1, p=2):
    """A small random open loop (modes often unstable), with every channel present."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, n, n)) * 0.6
    if dt:
        A = np.eye(n) + dt * A
        Q = rng.dirichlet(np.ones(N) * 2, size=N)
    else:
        Q = rng.uniform(0.3, 2.0, (N, N))
        np.fill_diagonal(Q, 0.0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
    return mjls.MarkovJumpSystem(A, rng.normal(size=(N, n, m)), rng.normal(size=(N, p, n)),
                                 Q, dt=dt, noise=0.1 * rng.normal(size=(N, p, p)),
                                 process_noise=rng.normal(size=(N, n, 2)),
                                 disturbance=rng.normal(size=(N, n, 1)))


def similarity(seed, n):
    """A random well-conditioned T (condition number below 10)."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return U @ np.diag(np.geomspace(1.0, 5.0, n)) @ V


class Scaling:
    """One scaling of the module docstring: the scaled system, weights and the maps back."""

    def __init__(self, c=1.0, su=1.0, sy=1.0, sw=1.0, sz=1.0, T=None):
        self.c, self.su, self.sy, self.sw, self.sz, self.T = c, su, sy, sw, sz, T

    def system(self, sys):
        c, T = self.c, np.eye(sys.nstates) if self.T is None else self.T
        Ti = np.linalg.inv(T)
        S = sys.stacked
        return mjls.MarkovJumpSystem(
            c * Ti @ S.A @ T, c * Ti @ S.B * self.su, self.sy * S.C @ T,
            sys.generator * (1.0 if sys.isdtime() else c), dt=sys.dt,
            noise=self.sy * S.noise, process_noise=math.sqrt(c) * Ti @ S.process_noise * self.sw,
            disturbance=c * Ti @ S.disturbance * self.sw)

    def weights(self, sys):
        T = np.eye(sys.nstates) if self.T is None else self.T
        return {"output": self.sz * T, "control_weight": self.sz * self.su * np.eye(sys.ninputs)}

    def gains_back(self, gains, feedback):
        if feedback == "output":
            return [self.su * K * self.sy for K in gains]
        Ti = np.eye(gains[0].shape[1]) if self.T is None else np.linalg.inv(self.T)
        return [self.su * K @ Ti for K in gains]

    @property
    def norm_factor(self):
        return self.sw * self.sz

    def __repr__(self):
        return (f"Scaling(c={self.c:g}, su={self.su:g}, sy={self.sy:g}, sw={self.sw:g}, "
                f"sz={self.sz:g}, T={'None' if self.T is None else 'random'})")


def performance_loop(sys, gains, feedback, hinf):
    """The unscaled performance loop z = [x; u] with w through E (H-infinity) or G (H2)."""
    N, n = sys.nmodes, sys.nstates
    S = sys.stacked
    K = np.stack(gains)
    KC = K if feedback == "state" else K @ S.C
    Ccl = np.concatenate([np.repeat(np.eye(n)[None], N, axis=0), KC], axis=1)
    if hinf:
        return mjls.MarkovJumpSystem(S.A + S.B @ KC, S.disturbance, Ccl, sys.generator,
                                     dt=sys.dt)
    return mjls.MarkovJumpSystem(S.A + S.B @ KC, np.zeros((N, n, 0)), Ccl, sys.generator,
                                 process_noise=S.process_noise, dt=sys.dt)


def norm_design(criterion, sys, scaling, feedback, **options):
    design = mjls.hinf_synthesis if criterion == "hinf" else mjls.h2_synthesis
    return design(scaling.system(sys), feedback=feedback, **scaling.weights(sys), **options)


def check_norm_design(criterion, seed, dt, feedback, scaling, **options):
    sys = plant(seed, dt)
    base = norm_design(criterion, sys, Scaling(), feedback, **options)
    res = norm_design(criterion, sys, scaling, feedback, **options)
    factor = scaling.norm_factor
    assert res.optimum == pytest.approx(base.optimum * factor, rel=RTOL)
    gains = scaling.gains_back(res.gains, feedback)
    cl = performance_loop(sys, gains, feedback, criterion == "hinf")
    assert mjls.ms_stability(cl).stable
    achieved = mjls.hinf_norm(cl).norm if criterion == "hinf" else mjls.h2_norm(cl)
    assert achieved == pytest.approx(res.norm / factor, rel=RTOL)
    assert achieved <= res.level / factor * (1 + res.rtol)
    return base, res, gains


# -- H2 state feedback: the unique optimum maps back ----------------------------------------
H2_STATE = [Scaling(c=TIME[0]), Scaling(c=TIME[1]), Scaling(su=MAGNITUDE[1], sw=MAGNITUDE[0]),
            Scaling(su=MAGNITUDE[0], sz=MAGNITUDE[1]), Scaling(T=similarity(0, 3)),
            Scaling(c=10.0, su=1e-3, sw=1e3, sz=1e-2, T=similarity(1, 3))]


@pytest.mark.parametrize("scaling", H2_STATE, ids=repr)
@pytest.mark.parametrize("dt", [0.0, 0.2])
def test_h2_state_feedback_is_invariant(scaling, dt):
    if dt and scaling.c != 1.0:
        pytest.skip("a discrete-time loop has no time scale")
    base, _, gains = check_norm_design("h2", 11, dt, "state", scaling)
    np.testing.assert_allclose(np.stack(gains), np.stack(base.gains), rtol=1e-6,
                               atol=1e-6 * abs(np.stack(base.gains)).max())


# -- H-infinity state feedback, H2 and H-infinity output feedback -----------------------------
FAST = [pytest.param(Scaling(c=TIME[1]), id="time 1e4"),
        pytest.param(Scaling(su=MAGNITUDE[0], sw=MAGNITUDE[1], sz=MAGNITUDE[0]),
                     id="magnitudes 1e-5, 1e5, 1e-5")]
STATE_ONLY = [pytest.param(Scaling(T=similarity(2, 3)), id="similarity")]
FAMILY = {"time 1e-4": Scaling(c=TIME[0]), "input 1e5": Scaling(su=MAGNITUDE[1]),
          "measurement 1e-5": Scaling(sy=MAGNITUDE[0]),
          "measurement 1e5": Scaling(sy=MAGNITUDE[1], sw=MAGNITUDE[0]),
          "performance 1e5": Scaling(sz=MAGNITUDE[1]),
          "all": Scaling(c=1e3, su=1e-4, sy=1e4, sw=1e-3, sz=1e3)}


@pytest.mark.parametrize("scaling", FAST + STATE_ONLY)
def test_hinf_state_feedback_is_invariant(scaling):
    check_norm_design("hinf", 11, 0.0, "state", scaling)


@pytest.mark.slow
@pytest.mark.parametrize("scaling", FAST)
@pytest.mark.parametrize("criterion", ["h2", "hinf"])
def test_output_feedback_is_invariant(criterion, scaling):
    check_norm_design(criterion, OUTPUT_SEED, 0.0, "output", scaling)


@pytest.mark.slow
@pytest.mark.parametrize("name", [*FAMILY, "similarity"])
@pytest.mark.parametrize(("criterion", "dt"), [("hinf", 0.0), ("hinf", 0.2), ("h2", 0.0),
                                               ("h2", 0.2)])
def test_state_feedback_scaling_families(criterion, dt, name):
    scaling = Scaling(T=similarity(2, 3)) if name == "similarity" else FAMILY[name]
    if dt and scaling.c != 1.0:
        pytest.skip("a discrete-time loop has no time scale")
    # H2: the LMI (the Riccati default is the test above); H-infinity: the default method
    options = {"method": "lmi"} if criterion == "h2" else {}
    check_norm_design(criterion, 11, dt, "state", scaling, **options)


@pytest.mark.slow
@pytest.mark.parametrize("name", FAMILY)
@pytest.mark.parametrize(("criterion", "dt"), [("hinf", 0.0), ("h2", 0.0), ("h2", 0.2)])
def test_output_feedback_scaling_families(criterion, dt, name):
    scaling = FAMILY[name]
    if dt and scaling.c != 1.0:
        pytest.skip("a discrete-time loop has no time scale")
    check_norm_design(criterion, OUTPUT_SEED, dt, "output", scaling)


# -- the paper's SSC (output feedback) --------------------------------------------
SSC_PGC = [Scaling(c=TIME[0]), Scaling(c=TIME[1]), Scaling(su=MAGNITUDE[1], sy=MAGNITUDE[0]),
           Scaling(su=MAGNITUDE[0], sy=MAGNITUDE[1])]


@pytest.mark.parametrize("scaling", SSC_PGC, ids=repr)
def test_ssc_is_invariant(scaling):
    sys = plant(OUTPUT_SEED)
    mjls.ssc_synthesis(sys)
    res = mjls.ssc_synthesis(scaling.system(sys))
    cl = sys.feedback(scaling.gains_back(res.gains, "output"))
    assert mjls.ms_stability(cl).stable
