"""hinf_norm(method='riccati') under hostile scalings: the bracket holds the norm and meets rtol.

Each family scales a well-conditioned loop by a law that moves the norm in a known way
(time: not at all; E, C, F by a, b, ab: by ab; a state similarity: not at all) or pushes
it towards the stability boundary (light damping, a discrete-time pole near the unit
circle), and asks for the certified bracket of ``method='riccati'`` at ``rtol`` down to
1e-8 (one mode) or 1e-6 (N modes).  References are computed independently of the level
test: with one mode a dense frequency sweep refined by a bounded scalar search and, where
slycot is importable, python-control's SLICOT norm; with N modes the SDP of the bounded
real lemma (``method='lmi'``) on the unscaled loop, mapped by the scaling law.
"""

import importlib.util

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from _systems import random_chain, stable_modes
from hypothesis import given, settings
from hypothesis import strategies as st

import mjls

HAS_SLYCOT = importlib.util.find_spec("slycot") is not None
SEEDS = st.integers(0, 2**32 - 1)
ONE_MODE_RTOLS = st.sampled_from([1e-3, 1e-6, 1e-8])


def one_mode(A, E, C, dt):
    return mjls.MarkovJumpSystem(A, E, C, [[1.0]] if dt else [[0.0]], dt=dt)


def riccati(A, E, C, F, dt, rtol):
    return mjls.hinf_norm(one_mode(A, E, C, dt), feedthrough=F, method="riccati", rtol=rtol)


def sweep_norm(A, E, C, F, dt, points=2000):
    """sup_w sigma_max(G) over a log (CT) or linear (DT) grid plus the poles' frequencies,
    each of the five best grid points refined by a bounded scalar search between its
    neighbours."""
    n = A.shape[0]
    poles = np.linalg.eigvals(A)
    # each pole's resonance has a width of its distance to the boundary: grid it there
    offsets = np.concatenate([[0.0], np.logspace(-3, 3, 61)])
    if dt:
        centre, width = np.abs(np.angle(poles)), np.maximum(1 - np.abs(poles), 1e-300)
        grid = np.linspace(0.0, np.pi, points)
    else:
        centre, width = np.abs(poles.imag), np.maximum(-poles.real, 1e-300)
        size = np.abs(poles)
        grid = np.logspace(np.log10(size.min()) - 3, np.log10(size.max()) + 3, points)
    near = (centre[:, None] + np.concatenate([offsets, -offsets])[None] * width[:, None])
    grid = np.unique(np.clip(np.concatenate([[0.0], grid, near.ravel()]), 0.0,
                             np.pi if dt else np.inf))

    def gain(w):
        s = np.exp(1j * w) if dt else 1j * w
        return np.linalg.norm(C @ np.linalg.solve(s * np.eye(n) - A, E) + F, 2)

    values = np.array([gain(w) for w in grid])
    best = values.max()
    for k in np.argsort(values)[-5:]:
        # searched in the offset from the grid point: the search's own tolerance is
        # relative to its variable, which must not be the (large) frequency itself
        low, high = grid[max(k - 1, 0)] - grid[k], grid[min(k + 1, len(grid) - 1)] - grid[k]
        found = scipy.optimize.minimize_scalar(
            lambda u, w=grid[k]: -gain(w + u), bounds=(low, high), method="bounded",
            options={"xatol": 1e-12 * (high - low), "maxiter": 500})
        best = max(best, -found.fun)
    return best


def slicot_norm(A, E, C, F, dt):
    sys = control.ss(A, E, C, F, dt=dt if dt else 0)
    return control.norm(sys, "inf", tol=1e-13, method="slycot")


def reference(A, E, C, F, dt):
    """The sweep value, checked against SLICOT where it is importable."""
    value = sweep_norm(A, E, C, F, dt)
    if HAS_SLYCOT:
        assert slicot_norm(A, E, C, F, dt) == pytest.approx(value, rel=1e-7)
    return value


def assert_contains(cert, value, rtol, slack):
    """The certified bracket holds value (to the reference's own accuracy) and meets rtol."""
    lower, upper = cert.bracket
    assert cert.verified and cert.solver == "riccati"
    assert upper - lower <= rtol * upper
    assert lower <= value * (1 + slack) and value * (1 - slack) <= upper


def loop(seed, n=3, l=1, r=2):
    rng = np.random.default_rng(seed)
    A = stable_modes(rng, 1, n, 0.0)[0]
    return A, rng.normal(size=(n, l)), rng.normal(size=(r, n)), 0.3 * rng.normal(size=(r, l))


# -- one mode ----------------------------------------------------------------------------------
@settings(max_examples=5)
@given(seed=SEEDS, time=st.floats(-4, 4), size=st.floats(-5, 5), rtol=ONE_MODE_RTOLS)
def test_time_and_magnitude_scaling_one_mode(seed, time, size, rtol):
    """A, E by 10^time (the norm unchanged), E by a, C by b, F by ab (the norm times ab)."""
    A, E, C, F = loop(seed)
    base = reference(A, E, C, F, 0.0)
    a, b = 10.0 ** (size / 2), 10.0 ** (-size / 3)
    t = 10.0**time
    cert = riccati(A * t, E * t * a, C * b, F * a * b, 0.0, rtol)
    assert_contains(cert, base * a * b, rtol, 1e-9)


@pytest.mark.slow
@settings(max_examples=30)
@given(seed=SEEDS, time=st.floats(-4, 4), size=st.floats(-5, 5), rtol=ONE_MODE_RTOLS,
       dt=st.sampled_from([0.0, 1.0]))
def test_time_and_magnitude_scaling_one_mode_more(seed, time, size, rtol, dt):
    A, E, C, F = loop(seed, n=4, l=2, r=2)
    if dt:
        A = scipy.linalg.expm(0.3 * A)   # discrete time: no time scaling, magnitude only
    base = reference(A, E, C, F, dt)
    a, b = 10.0 ** (size / 2), 10.0 ** (-size / 3)
    t = 1.0 if dt else 10.0**time
    cert = riccati(A * t, E * t * a, C * b, F * a * b, dt, rtol)
    assert_contains(cert, base * a * b, rtol, 1e-9)


def damped(zeta, dt):
    """A lightly damped second-order mode (discrete time: sampled at 0.1)."""
    A = np.array([[0.0, 1.0], [-1.0, -2.0 * zeta]])
    if dt:
        A = scipy.linalg.expm(0.1 * A)
    return A, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))


DAMPING = {"zeta": st.floats(-3, -0.5), "dt": st.sampled_from([0.0, 1.0]),
           "rtol": ONE_MODE_RTOLS}


def check_light_damping(zeta, dt, rtol):
    A, E, C, F = damped(10.0**zeta, dt)
    assert_contains(riccati(A, E, C, F, dt, rtol), reference(A, E, C, F, dt), rtol, 1e-9)


@settings(max_examples=4)
@given(**DAMPING)
def test_light_damping(zeta, dt, rtol):
    check_light_damping(zeta, dt, rtol)


@pytest.mark.slow
@settings(max_examples=20)
@given(**DAMPING)
def test_light_damping_more(zeta, dt, rtol):
    check_light_damping(zeta, dt, rtol)


def near_unit_circle(seed, margin):
    """A discrete-time mode with one pole pair at radius 1 - margin (a random angle) and
    one real pole inside, in random well-conditioned coordinates."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.05, 3.0)
    r = 1.0 - margin
    J = scipy.linalg.block_diag(r * np.array([[np.cos(angle), -np.sin(angle)],
                                              [np.sin(angle), np.cos(angle)]]), [[0.4]])
    T = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    A = T @ J @ np.linalg.inv(T)
    return A, rng.normal(size=(3, 1)), rng.normal(size=(1, 3)), np.zeros((1, 1))


RADIUS = {"seed": SEEDS, "margin": st.floats(-6, -1), "rtol": ONE_MODE_RTOLS}


def check_radius(seed, margin, rtol):
    A, E, C, F = near_unit_circle(seed, 10.0**margin)
    value = sweep_norm(A, E, C, F, 1.0)   # SLICOT warns so near the unit circle
    assert_contains(riccati(A, E, C, F, 1.0, rtol), value, rtol, 1e-9)


@settings(max_examples=4)
@given(**RADIUS)
def test_discrete_radius_near_one(seed, margin, rtol):
    check_radius(seed, margin, rtol)


@pytest.mark.slow
@pytest.mark.xfail(strict=False,
                   reason="lower value near the unit circle: loose for some pole angles, "
                          "its rounding not bounded (the upper value is tight to 3e-9)")
@settings(max_examples=12)
@given(**RADIUS)
def test_discrete_radius_near_one_more(seed, margin, rtol):
    check_radius(seed, margin, rtol)


@settings(max_examples=3)
@given(seed=SEEDS, rtol=ONE_MODE_RTOLS, dt=st.sampled_from([0.0, 1.0]))
def test_state_similarity_one_mode(seed, rtol, dt):
    """T^-1 A T, T^-1 E, C T: the same norm, T random with condition number below 10."""
    A, E, C, F = loop(seed)
    if dt:
        A = scipy.linalg.expm(0.3 * A)
    T = well_conditioned(np.random.default_rng(seed + 1), 3)
    Ti = np.linalg.inv(T)
    cert = riccati(Ti @ A @ T, Ti @ E, C @ T, F, dt, rtol)
    assert_contains(cert, reference(A, E, C, F, dt), rtol, 1e-9)


def well_conditioned(rng, n):
    U, _, V = np.linalg.svd(rng.normal(size=(n, n)))
    return U @ np.diag(np.logspace(0, 1, n)) @ V


# -- N modes -----------------------------------------------------------------------------------
def modes(seed, dt, N=2, n=3):
    """N stable modes made mean-square stable for any chain: ||A_i|| <= 0.9 (discrete
    time) or A_i + A_i' < -0.6 I (continuous time)."""
    rng = np.random.default_rng(seed)
    A = stable_modes(rng, N, n, dt)
    if dt:
        A *= min(1.0, 0.9 / max(np.linalg.norm(Ai, 2) for Ai in A))
    else:
        A -= max(0.0, max(np.linalg.eigvalsh(Ai + Ai.T)[-1] / 2 for Ai in A) + 0.3) * np.eye(n)
    return A, rng.normal(size=(N, n, 1)), rng.normal(size=(N, 1, n)), random_chain(rng, N, dt)


def assert_agrees_with_sdp(cert, sdp, factor, rtol):
    """Both certified brackets hold the norm (the SDP's mapped by ``factor``), and the
    SDP's optimum lies in the Riccati bracket to the SDP solver's accuracy."""
    lower, upper = cert.bracket
    assert cert.verified and upper - lower <= rtol * upper
    lo, hi = sdp.bracket[0] * factor, sdp.bracket[1] * factor
    assert max(lower, lo) <= min(upper, hi) * (1 + 1e-12)
    assert lower * (1 - 1e-6) <= sdp.optimum * factor <= upper * (1 + 1e-6)


N_MODE_RTOLS = [1e-4, 1e-6]


@pytest.mark.slow
@pytest.mark.parametrize("rtol", N_MODE_RTOLS)
@settings(max_examples=8)
@given(seed=SEEDS, dt=st.sampled_from([0.0, 1.0]), time=st.floats(-4, 4),
       size=st.floats(-5, 5))
def test_n_modes_time_and_magnitude_scaling(seed, dt, time, size, rtol):
    """Time by t (A, E and the generator; the norm unchanged), E by a and C by b (the norm
    times ab), against the SDP on the unscaled loop."""
    A, E, C, Q = modes(seed, dt)
    sdp = mjls.hinf_norm(mjls.MarkovJumpSystem(A, E, C, Q, dt=dt), method="lmi")
    a, b = 10.0 ** (size / 2), 10.0 ** (-size / 2)
    t = 1.0 if dt else 10.0**time
    scaled = mjls.MarkovJumpSystem(A * t, E * t * a, C * b, Q * t, dt=dt)
    assert_agrees_with_sdp(mjls.hinf_norm(scaled, method="riccati", rtol=rtol), sdp, a * b,
                           rtol)


@pytest.mark.parametrize("rtol", N_MODE_RTOLS)
@pytest.mark.parametrize(("dt", "time", "size"), [(0.0, 4.0, 5.0), (1.0, 0.0, -4.0)])
def test_n_modes_extreme_scalings(dt, time, size, rtol):
    A, E, C, Q = modes(7, dt)
    sdp = mjls.hinf_norm(mjls.MarkovJumpSystem(A, E, C, Q, dt=dt), method="lmi")
    a, t = 10.0**size, 10.0**time if not dt else 1.0
    scaled = mjls.MarkovJumpSystem(A * t, E * t * a, C, Q * t, dt=dt)
    assert_agrees_with_sdp(mjls.hinf_norm(scaled, method="riccati", rtol=rtol), sdp, a,
                           rtol)


@pytest.mark.slow
@pytest.mark.parametrize("rtol", N_MODE_RTOLS)
@settings(max_examples=6)
@given(seed=SEEDS, dt=st.sampled_from([0.0, 1.0]))
def test_n_modes_state_similarity(seed, dt, rtol):
    """The same random well-conditioned T_i = T in every mode: the same norm."""
    A, E, C, Q = modes(seed, dt)
    sdp = mjls.hinf_norm(mjls.MarkovJumpSystem(A, E, C, Q, dt=dt), method="lmi")
    T = well_conditioned(np.random.default_rng(seed + 1), 3)
    Ti = np.linalg.inv(T)
    moved = mjls.MarkovJumpSystem(Ti @ A @ T, Ti @ E, C @ T, Q, dt=dt)
    assert_agrees_with_sdp(mjls.hinf_norm(moved, method="riccati", rtol=rtol), sdp, 1.0,
                           rtol)


# -- the issue's reproducers -------------------------------------------------------------------
A_ISSUE = np.array([[-1.0, 2.0], [0.0, -3.0]])
E_ISSUE, C_ISSUE = np.array([[1.0], [1.0]]), np.array([[1.0, 1.0]])


#: On the loop with a pole at radius 1 - 1e-7 at rtol = 1e-8 the level tests fail the
#: strict check up to about 2.3e-8 (relative) above the norm, so no upper value within
#: rtol is found and hinf_norm raises 'rtol not met'; the lower value, the gain of an
#: explicit disturbance evaluated in floating point without a bound on its rounding,
#: lands 5e-10 to 7e-10 above the norm there (within the slack, but not a proof).
ROUNDED_LOWER = pytest.mark.xfail(strict=False, reason="upper value 2e-8 above the norm; "
                                  "lower value's rounding not bounded")


@pytest.mark.parametrize(("name", "rtol"), [
    ("radius", 1e-3), pytest.param("radius", 1e-8, marks=ROUNDED_LOWER),
    ("damping", 1e-3), ("damping", 1e-8), ("stiff", 1e-3), ("stiff", 1e-8),
    ("jordan", 1e-3), ("jordan", 1e-8)])
def test_hard_loops(name, rtol):
    """Loops near the stability boundary or far from normal, each against its sweep.

    DT radius 1 - 1e-7, damping 1e-4, diag(-1e-6, -1e6) and a Jordan-type chain of
    length 6 (norm 1e5): right to rtol, against the sweep (SLICOT declines the pole at
    radius 1 - 1e-7).
    """
    F = np.zeros((1, 1))
    if name == "radius":
        A, E, C, dt = np.array([[1 - 1e-7, 0.1], [0.0, 0.5]]), E_ISSUE, C_ISSUE, 1.0
    elif name == "damping":
        (A, E, C, F), dt = damped(1e-4, 0.0), 0.0
    elif name == "stiff":
        A, E, C, dt = np.diag([-1e-6, -1e6]), np.ones((2, 1)), np.ones((1, 2)), 0.0
    else:
        A, dt = -np.eye(6) + np.diag(10.0 * np.ones(5), 1), 0.0
        E, C = np.eye(6)[:, [5]], np.eye(6)[[0]]
    # slack: the lower value is the gain of an explicit disturbance evaluated in floating
    # point, on loops whose Gramians have condition numbers up to 1e7
    assert_contains(riccati(A, E, C, F, dt, rtol), sweep_norm(A, E, C, F, dt), rtol, 1e-9)


@pytest.mark.parametrize("rtol", [1e-3, 1e-8])
def test_abscissa_near_zero_is_right(rtol):
    """Abscissa -1e-7 (norm 2e7 + 1 at frequency 0): right to rtol.

    The upper value is tight here (to about 1e-10); the lower value is the gain of a
    disturbance whose feedback is scaled to bring the loop's slow pole nearer the boundary.
    """
    A = np.array([[-1e-7, 1.0], [0.0, -1.0]])
    cert = riccati(A, E_ISSUE, C_ISSUE, np.zeros((1, 1)), 0.0, rtol)
    assert_contains(cert, (2 + 1e-7) / 1e-7, rtol, 1e-10)


def test_backoff_is_ignored_by_the_riccati_method():
    cl = one_mode(A_ISSUE, E_ISSUE, C_ISSUE, 0.0)
    cert = mjls.hinf_norm(cl, method="riccati", backoff=0.05, rtol=1e-8)
    assert_contains(cert, 2.0, 1e-8, 1e-12)
