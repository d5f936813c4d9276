r"""H-infinity and H2 norms of a Markov jump linear system, as verified LMI certificates.

The analysed system is a closed loop with mode observed, :math:`i = r(t)` (or
:math:`r_k`),

.. math::

    \dot x = A_i x + E_i w, \quad z = C_i x + F_i w
    \qquad\text{or}\qquad
    x_{k+1} = A_i x_k + E_i w_k, \quad z_k = C_i x_k + F_i w_k ,

started at :math:`x = 0`.  Its H-infinity norm is the worst-case mean-square
:math:`L_2` gain :math:`\sup_w \|z\|_2 / \|w\|_2` with
:math:`\|z\|_2^2 = E\int_0^\infty |z|^2 dt` (or :math:`E\sum_k |z_k|^2`), the supremum taken
over disturbances of finite energy that may depend on the past of the state and of the mode,
and over the initial mode.

**Bounded real lemma** (continuous time: de Souza and Fragoso 1993; Costa, Fragoso and
Todorov 2013, ch. 7).  The loop is mean-square stable with gain below :math:`\gamma` iff
there are :math:`P_i > 0` with

.. math::

    \begin{bmatrix} A_i^T P_i + P_i A_i + \sum_j q_{ij} P_j + C_i^T C_i &
                    P_i E_i + C_i^T F_i \\
                    E_i^T P_i + F_i^T C_i & F_i^T F_i - \gamma^2 I \end{bmatrix} < 0 .

Discrete time (Seiler and Sengupta 2003; Costa, Fragoso and Marques 2005, ch. 8), with
:math:`\mathcal{E}_i(P) = \sum_j p_{ij} P_j`:

.. math::

    \begin{bmatrix} A_i^T \mathcal{E}_i(P) A_i - P_i + C_i^T C_i &
                    A_i^T \mathcal{E}_i(P) E_i + C_i^T F_i \\
                    (\cdot)^T & E_i^T \mathcal{E}_i(P) E_i + F_i^T F_i - \gamma^2 I
    \end{bmatrix} < 0 .

Both are necessary and sufficient, so the smallest :math:`\gamma` is the norm itself.
The SDPs are solved in state coordinates :math:`\tilde x = T^{-1} x` that balance the
mode-summed Gramians, with :math:`z` scaled by :math:`1/\gamma_0`, :math:`\gamma_0` the
exact gain of a disturbance without feedback (a lower value), so that the scaled norm is at
least 1.  The norm depends on neither, and a stiff loop with high gains is much better
conditioned so; the floating-point checks are made there, and ``.P`` is transformed back,
:math:`P_i = T^{-T} \tilde P_i T^{-1} / \text{scale}^2`.  A disturbance that reaches no
output (:math:`\gamma_0 = 0`) gets the upper value :math:`10^{-4} \max_i \|C_i\|
\|E_i\|` and a bracket that is not verified.

**How the number is certified** (:func:`hinf_norm`).  The exact mean-square test
(:func:`mjls.ms_stability`) runs first: an unstable loop has norm ``inf``.  Otherwise

1. an SDP minimises :math:`t = \gamma^2` under the LMI;
2. *upper value*: at :math:`t_\uparrow = t^*(1 + \eta)` a second SDP maximises the slack
   :math:`s` of :math:`\text{LMI}_i \le -sI`, :math:`P_i \ge sI`; the returned :math:`P_i`
   are re-checked in floating point (eigenvalues, relative tolerance
   ``mjls._sdp.EIG_RTOL``), which proves :math:`\|\mathcal G\|_\infty < \gamma_\uparrow
   = \sqrt{t_\uparrow}` (:math:`\eta` doubles from ``backoff`` until the check passes);
3. *lower value*, without the LMI: the worst-case disturbance of the game Riccati equation
   is a feedback :math:`w = L_i x`.  Its gains come from policy iteration on the coupled
   Riccati equation at :math:`\gamma_\uparrow` (each step one exact coupled Lyapunov solve).
   The explicit signal :math:`w = L_{r} x + e` with :math:`e` an impulse
   :math:`e_0 = v` (discrete time) or :math:`e(t) = v\,e^{-a t}` (continuous time), started
   in the worst mode, is adapted and of finite energy; :math:`\|z\|_2^2` and
   :math:`\|w\|_2^2` are quadratic forms in :math:`v` given exactly by coupled observability
   Gramians, and the largest ratio (a generalised eigenvalue) is a lower value
   :math:`\gamma_\downarrow \le \|\mathcal G\|_\infty`.  The Gramian of the loop
   augmented by the excitation's own state is block triangular, so the forms of every
   excitation of one :math:`L` follow from two Gramians of the loop
   :math:`A_i + E_i L_i` (the energies of :math:`z` and :math:`w`) and, per excitation,
   a coupled Sylvester equation of :math:`N n l` unknowns and a Lyapunov equation of
   :math:`N l^2`, both diagonal in the excitation's eigenbasis.  By completion of squares
   the ratio is :math:`\gamma^2 (1 - \|e\|^2/\|w\|^2)`, which tends to the norm as the
   worst-case loop approaches the stability boundary, so the bracket is tight.  The
   gap left is of the order of the loop's mean-square margin; the gains are therefore
   also scaled, :math:`w = s L_r x + e`, to bring that margin to a fraction of itself
   (its slope in :math:`s` from two estimates of the second-moment spectrum), which
   leaves a gap of the order of the margin squared.

``.norm`` is :math:`\gamma_\uparrow`; ``.verified`` says that the bracket
:math:`[\gamma_\downarrow, \gamma_\uparrow]` is narrower than ``rtol`` relative, and a
bracket that is not raises :class:`mjls.SolverError` (status ``'rtol not met'``) instead,
but for a norm that is zero to rounding.

**H2** (:func:`h2_certificate`).  With the mode chain stationary, :math:`\pi`, and the loop
driven by white noise through :math:`W_i`, the squared H2 norm is the minimum of
:math:`\sum_i \operatorname{tr}(C_i X_i C_i^T)` over the Gramian inequalities
:math:`A_i X_i + X_i A_i^T + \sum_j q_{ji} X_j + \pi_i W_i W_i^T \le 0` (continuous) or
:math:`\sum_i p_{ij}(A_i X_i A_i^T + \pi_i W_i W_i^T) \le X_j` (discrete): any feasible
:math:`X` dominates the stationary moments, which attain the bound (Costa, Fragoso and
Todorov 2013, ch. 5; Costa, Fragoso and Marques 2005, ch. 4).  The certificate shows the LMI
value next to the exact :func:`mjls.h2_norm`.

cvxpy is imported when one of these functions is called, not by ``import mjls``.  The
module is longer than most (about 1100 lines) because the two-sided certificate needs its own
policy-iteration and excitation machinery (its exact Gramians solve the adjoint of the
second-moment operator of ``mjls._lyapunov``), which the H2 certificate and
``mjls.norm_synthesis`` reuse; split, the pieces would only import each other.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

from ._linalg import readonly, sym
from ._lyapunov import DENSE_LIMIT, moment_matrix, perron_bracket, single_thread
from ._sdp import (
    Checks,
    definite_slack,
    judge,
    norm2,
    numerical_hint,
    require_cvxpy,
    resolve_solver,
    run,
)
from ._validation import (
    INPUT_STACKS,
    check_option,
    check_positive,
    feedthrough_stack,
    input_stack,
    output_stack,
)
from .exceptions import SolverError
from .h2 import h2_norm
from .model import MarkovJumpSystem, check_system
from .moments import ms_stability
from .riccati import solve_cost

__all__ = [
    "H2Certificate",
    "HinfCertificate",
    "WorstCaseDisturbance",
    "h2_certificate",
    "hinf_norm",
]

EPS = np.finfo(float).eps

#: Default ``rtol`` of :func:`hinf_norm`: the bracket is verified when
#: ``(upper - lower) <= rtol * upper``.
HINF_RTOL = 1e-3

#: Default ``backoff`` of :func:`hinf_norm`: first relative step of :math:`t = \gamma^2`
#: above the solver's optimum at which strict feasibility is checked.
HINF_BACKOFF = 1e-8

#: Default ``rtol`` of :func:`h2_certificate`: the LMI value must match the exact H2 norm.
H2_RTOL = 1e-6

#: Largest relative violation of the (non-strict) Gramian inequality accepted from a solver.
GRAMIAN_RTOL = 1e-7


#: Unknowns (N n^2) up to which the coupled Gramians of the lower value are one dense
#: Kronecker LU (all weights at once); beyond, each weight is one matrix-free GMRES solve,
#: which is faster there (measured on random stable loops).
GRAMIAN_DENSE_LIMIT = 1000

#: Unknowns up to which a matrix-free Gramian of the lower value that does not converge is
#: solved densely instead.  Near the stability boundary of the worst-case loop, where the
#: tight lower value lives, GMRES on the regular splitting may not reach
#: GRAMIAN_RESIDUAL at all: on a platoon loop with N = 16, n = 8 (1024 unknowns) every
#: excitation was skipped so, the bracket stayed at [1.03, 1.72] (scaled) and hinf_norm
#: raised SolverError; the dense LU there costs about 0.1 s.
GRAMIAN_FALLBACK_LIMIT = 2500

#: GMRES restarts (of 60 iterations) for one matrix-free Gramian of the lower value.
GRAMIAN_RESTARTS = 20

#: Largest relative residual (to the sum of the norms of its terms) of a matrix-free
#: Gramian of the lower value.
GRAMIAN_RESIDUAL = 1e-12

#: Slow poles of the worst-case loop that get a matched excitation in the lower value.
MATCHED = 3

#: Margins (relative to that of the worst-case loop) to which its gains are scaled in the
#: lower value (``_pushed``; matrix-free, where each costs three GMRES solves, only the
#: second), and the trial step of the scaling that measures the slope.
PUSHED = (1e-1, 1e-2, 1e-3)
PUSH_STEP = 1e-3

#: Decay rates a (relative to the size of A) of the continuous-time excitation e = v e^{-at}.
_DECAYS = np.logspace(-2, 1, 7)


# -- exact quadratic forms: coupled observability Gramians -------------------------------------
def _gramians(A: np.ndarray, Q: np.ndarray, weights: list, discrete: bool,
              check: bool = True, guess: list | None = None) -> list | None:
    """Coupled observability Gramians for each weight stack R; None if not MS stable.

    The check needs no eigenvalues: the operator (a resolvent-positive one) is stable iff
    its Gramian for the weight I is positive definite, so that weight rides along.  Up to
    ``GRAMIAN_DENSE_LIMIT`` unknowns all weights share one dense LU; beyond, each is one
    matrix-free solve (``mjls.riccati``), started from ``guess`` (one stack or None per
    weight) if given, and if one does not converge, the dense LU replaces them up to
    ``GRAMIAN_FALLBACK_LIMIT`` unknowns.  A zero weight has the Gramian 0.
    """
    N, n = A.shape[0], A.shape[1]
    probe = [np.repeat(np.eye(n)[None], N, axis=0)] if check else []
    out = None
    if N * n * n > GRAMIAN_DENSE_LIMIT:
        starts = [None] * (len(weights) + len(probe)) if guess is None else guess
        out = [_matrix_free(A, Q, discrete, R, Z0)
               for R, Z0 in zip([*weights, *probe], starts, strict=True)]
        # an unconverged solve is no exact Gramian: the dense one replaces it where
        # affordable, else the caller skips the weights
        if any(Z is None for Z in out):
            out = None
            if N * n * n > GRAMIAN_FALLBACK_LIMIT:
                return None
    if out is None:
        out = _dense_gramians(A, Q, [*weights, *probe], discrete)
        if out is None:
            return None
    if check and not _positive(out[-1]):
        return None
    return out[:len(weights)]


def _dense_gramians(A: np.ndarray, Q: np.ndarray, weights: list, discrete: bool
                    ) -> list | None:
    """The Gramians of ``_gramians`` by one dense Kronecker LU (None if it fails)."""
    N, n = A.shape[0], A.shape[1]
    # The adjoint of the second-moment operator: Z -> (A_i^T Z_i + Z_i A_i +
    # sum_j q_ij Z_j)_i or (A_i^T E_i(Z) A_i)_i, the transpose of its matrix.
    M = moment_matrix(A, Q, discrete).T
    lhs = np.eye(M.shape[0]) - M if discrete else -M
    rhs = np.stack([R.reshape(-1) for R in weights], axis=1)
    try:
        with single_thread():
            Z = _refined_solve(lhs, rhs)
    except (np.linalg.LinAlgError, ValueError):
        return None
    return [sym(Z[:, k].reshape(N, n, n)) for k in range(rhs.shape[1])]


def _refined_solve(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """lhs^-1 rhs by LU and one step of refinement on the residual in extended precision.

    Near the stability boundary the operator's condition number reaches 1e7 and more;
    the refinement brings the error of the solution back to the rounding of its entries,
    where a plain solve leaves eps times the condition number (a lower value that
    may then exceed the norm).
    """
    lu = scipy.linalg.lu_factor(lhs, check_finite=True)
    Z = scipy.linalg.lu_solve(lu, rhs)
    wide = np.asarray(lhs, dtype=np.longdouble)
    residual = np.asarray(rhs, dtype=np.longdouble) - wide @ np.asarray(Z, dtype=np.longdouble)
    return Z + scipy.linalg.lu_solve(lu, residual.astype(float))


def _positive(Z: np.ndarray) -> bool:
    """Every matrix of the stack is positive definite (and finite)."""
    return bool(np.all(np.isfinite(Z)) and np.linalg.eigvalsh(Z)[:, 0].min() > 0)


def _matrix_free(A, Q, discrete, R, Z=None) -> np.ndarray | None:
    """One Gramian by GMRES cycles (``mjls.riccati.solve_cost``); None if not converged.

    Near the stability boundary the Gramian is large and a residual relative to R alone is
    out of reach in floating point; each cycle is therefore judged by the residual
    relative to the terms of the equation, ``GRAMIAN_RESIDUAL``, and the next one starts
    from its solution (the first from ``Z`` if given).
    """
    if not np.any(R):
        return np.zeros_like(R)
    for _ in range(GRAMIAN_RESTARTS):
        Z = solve_cost(A, Q, discrete, R, 1, 1e-12, x0=Z)
        if not np.all(np.isfinite(Z)):
            return None
        if _gramian_residual(A, Q, discrete, Z, R) <= GRAMIAN_RESIDUAL:
            return Z
    return None


def _gramian_residual(A, Q, discrete, Z, R) -> float:
    """Relative residual of the Gramian equation solved by ``mjls.riccati.solve_cost``."""
    At = np.swapaxes(A, 1, 2)
    EZ = _expect(Q, Z)
    terms = [At @ EZ @ A, -Z, R] if discrete else [At @ Z, Z @ A, EZ, R]
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    return float(np.linalg.norm(sum(terms))) / scale if scale > 0 else 0.0


def _expect(Q: np.ndarray, Z: np.ndarray) -> np.ndarray:
    return np.einsum("ij,jab->iab", Q, Z)


def _worst_feedback(A, E, C, F, Q, g, discrete, L, maxiter=30):
    """Policy iteration for the maximising disturbance w = L_i x of the game at gamma^2 = g.

    Starts from gains ``L`` whose loop is mean-square stable and returns the last gains
    whose loop A_i + E_i L_i is still mean-square stable.  The steps stop when the value
    Z no longer moves, or when its change stops shrinking at the rounding level (near
    the norm the solution is nearly singular and further steps only reshuffle rounding).
    """
    N, n, l = E.shape
    best, previous, step, guess = L, None, math.inf, None
    Ft, Et = np.swapaxes(F, 1, 2), np.swapaxes(E, 1, 2)
    # the stability probe of _gramians, kept here to warm-start its matrix-free solve too
    probe = np.broadcast_to(np.eye(n), (N, n, n))
    for _ in range(maxiter):
        Ccl = C + F @ L
        R = np.swapaxes(Ccl, 1, 2) @ Ccl - g * np.swapaxes(L, 1, 2) @ L
        found = _gramians(A + E @ L, Q, [R, probe], discrete, check=False, guess=guess)
        if found is None or not _positive(found[1]):
            break
        guess = found
        Z, best = found[0], L
        if previous is not None:
            step, last = float(np.max(np.abs(Z - previous))), step
            size = max(1.0, float(np.max(np.abs(Z))))
            if step <= 1e-12 * size or (step <= 1e-9 * size and step > 0.5 * last):
                break
        previous = Z
        if discrete:
            EZ = _expect(Q, Z)
            H, G = g * np.eye(l) - Ft @ F - Et @ EZ @ E, Et @ EZ @ A + Ft @ C
        else:
            H, G = g * np.eye(l) - Ft @ F, Et @ Z + Ft @ C
        try:
            L = np.linalg.solve(H, G)
        except np.linalg.LinAlgError:
            break
    return best


class WorstCaseDisturbance(NamedTuple):
    r"""An explicit disturbance whose mean-square gain is a lower value of the H-infinity norm.

    The signal is :math:`w = L_{r} x + e` with :math:`x(0) = 0`, :math:`r(0)` = ``mode``,
    and :math:`e` an impulse :math:`e_0 = v` at step 0 (discrete time) or
    :math:`e(t) = v\,e^{-a t}` (continuous time, :math:`a` = ``decay``).  An excitation
    matched to a slow pole of the loop (``frequency`` :math:`\omega` not None) is
    :math:`e(t) = e^{-a t} (v_1 \cos \omega t + v_2 \sin \omega t)`, or in discrete time
    :math:`e_k = a^k (v_1 \cos \omega k + v_2 \sin \omega k)`, with
    :math:`v = (v_1, v_2)`.

    Attributes
    ----------
    mode : int
        Initial mode.
    vector : ndarray
        :math:`v`, unit norm, shape (l,) (2 l for a matched excitation of a complex pole).
    feedback : ndarray
        :math:`L_i`, shape (N, l, n).
    decay : float or None
        :math:`a` (continuous time, or the ratio of a matched discrete-time excitation);
        None for the discrete-time impulse.
    gain : float
        Its exact mean-square gain :math:`\|z\|_2/\|w\|_2` (the lower value).
    frequency : float or None
        :math:`\omega` of a matched excitation, else None.  A matched excitation of a
        real pole has ``vector`` of shape (l,) and :math:`\omega = 0`, or
        :math:`\omega = \pi` for a negative discrete-time pole,
        :math:`e_k = (-a)^k v`.

    Examples
    --------
    >>> import mjls
    >>> cl = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]])
    >>> d = mjls.hinf_norm(cl).direction
    >>> d.mode, round(d.gain, 3)
    (0, 1.0)
    """

    mode: int
    vector: np.ndarray
    feedback: np.ndarray
    decay: float | None
    gain: float
    frequency: float | None = None


class _BaseLoop(NamedTuple):
    """The loop of w = L_i x, its Gramians of the energies of z and w, its mean dynamics.

    ``Zz``, ``Zw``: coupled observability Gramians of A_i + E_i L_i with the weights
    Ccl_i^T Ccl_i and L_i^T L_i; ``mean``: the matrix of the adjoint of the first-moment
    operator on the stacked (N n) columns, blockdiag(Acl_i^T) + Q kron I (continuous time)
    or blockdiag(Acl_i^T) (P kron I) (discrete time).
    """

    Acl: np.ndarray
    Ccl: np.ndarray
    L: np.ndarray
    Zz: np.ndarray
    Zw: np.ndarray
    mean: np.ndarray


def _base_loop(A, E, C, F, Q, L, discrete, check=True, guess=None) -> _BaseLoop | None:
    """The Gramians of the loop w = L x that every excitation of ``L`` shares (None if a
    solve fails or, with ``check``, the loop is not mean-square stable: its w has no
    finite energy).  ``guess``: starts of the matrix-free solves (``_gramians``)."""
    n = A.shape[1]
    Acl, Ccl = A + E @ L, C + F @ L
    found = _gramians(Acl, Q, [np.swapaxes(Ccl, 1, 2) @ Ccl, np.swapaxes(L, 1, 2) @ L],
                      discrete, check, guess)
    if found is None:
        return None
    blocks = scipy.linalg.block_diag(*np.swapaxes(Acl, 1, 2))
    coupling = np.kron(Q, np.eye(n))
    mean = blocks @ coupling if discrete else blocks + coupling
    return _BaseLoop(Acl, Ccl, L, found[0], found[1], mean)


def _excited(base: _BaseLoop, E, F, Q, discrete, poles, basis):
    r"""Forms (N_z, N_w) of the excitation e = H xi, xi' = S xi (xi_{k+1} = S xi_k), or
    None if a solve is singular (an excitation that does not decay).

    S = V diag(d) V^H with d = ``poles`` (one real pole, or a pole and its conjugate)
    repeated l times and V = ``basis`` kron I_l unitary, H = [I_l 0].  The coupled
    Gramian of the augmented loop (x, xi), [[A_i + E_i L_i, E_i H], [0, S]], is block
    triangular: its x-x block is the base Gramian Z_i, its cross block X_i solves the
    coupled Sylvester equation Acl_i^T X_i + X_i S + sum_j q_ij X_j + (Z_i E_i + W_i) H = 0
    (discrete time: X_i = Acl_i^T E_i(X) S + (Acl_i^T E_i(Z) E_i + W_i) H), with
    W_i = Ccl_i^T F_i for z and L_i^T for w, and the xi-xi block, the form, solves a
    coupled Lyapunov equation in S (``_xi_block``).  In the eigenbasis of S the cross
    blocks are one N n system per pole, its columns X V solving
    (Acl_i^T + d) Y_i + sum_j q_ij Y_j = -(Z_i E_i + W_i) v (discrete time:
    Y_i - d Acl_i^T E_i(Y) = (.) v), v the first row of ``basis``.
    """
    N, n, l = E.shape
    V = np.kron(basis, np.eye(l))
    S = np.real((V * np.repeat(poles, l)) @ V.conj().T)
    Et = np.swapaxes(E, 1, 2)
    weights = ((base.Zz, np.swapaxes(base.Ccl, 1, 2) @ F, np.swapaxes(F, 1, 2) @ F),
               (base.Zw, np.swapaxes(base.L, 1, 2), np.broadcast_to(np.eye(l), (N, l, l))))
    U = [_expect(Q, Z) if discrete else Z for Z, _, _ in weights]
    B = np.concatenate([(np.swapaxes(base.Acl, 1, 2) @ Ui @ E if discrete else Ui @ E) + W
                        for Ui, (_, W, _) in zip(U, weights, strict=True)], axis=2)
    p, eye = poles[0], np.eye(N * n)
    try:
        with single_thread():
            first = np.linalg.solve(eye - p * base.mean if discrete else base.mean + p * eye,
                                    B.reshape(N * n, 2 * l)).reshape(N, n, 2 * l)
    except np.linalg.LinAlgError:
        return None
    # the second pole is the conjugate of the first, and so is its solution
    cross = [first] if len(poles) == 1 else [first, first.conj()]
    sign = 1.0 if discrete else -1.0
    forms = []
    for w, (Ui, D) in enumerate(zip(U, [D for _, _, D in weights], strict=True)):
        Xt = np.concatenate([sign * basis[0, c] * Y[:, :, w * l:(w + 1) * l]
                             for c, Y in enumerate(cross)], axis=2)
        X = np.real(Xt @ V.conj().T)
        G = np.zeros((N, V.shape[0], V.shape[0]))
        G[:, :l, :] = Et @ _expect(Q, X) @ S if discrete else Et @ X
        G = G + np.swapaxes(G, 1, 2)
        G[:, :l, :l] += Et @ Ui @ E + D if discrete else D
        try:
            forms.append(_xi_block(G, Q, poles, V, l, discrete))
        except np.linalg.LinAlgError:
            return None
    return forms


def _xi_block(G, Q, poles, V, l, discrete):
    """Y with S^T Y_i + Y_i S + sum_j q_ij Y_j + G_i = 0 (Y_i = S^T E_i(Y) S + G_i), S as
    in ``_excited``: in the eigenbasis, one N x N system per pair of poles."""
    N = G.shape[0]
    Ct = V.conj().T @ G @ V
    Yt = np.empty_like(Ct)
    for a, pa in enumerate(poles):
        for b, pb in enumerate(poles):
            rows, cols = slice(a * l, (a + 1) * l), slice(b * l, (b + 1) * l)
            s = np.conj(pa) * pb if discrete else np.conj(pa) + pb
            M = np.eye(N) - s * Q if discrete else -(Q + s * np.eye(N))
            Yt[:, rows, cols] = np.linalg.solve(
                M, Ct[:, rows, cols].reshape(N, l * l)).reshape(N, l, l)
    return sym(np.real(V @ Yt @ V.conj().T))


def _excitation_forms(A, E, C, F, Q, L, discrete, base=None):
    """Quadratic forms (N_z, N_w, decay) of the energies of z and w in the excitation v."""
    base = _base_loop(A, E, C, F, Q, L, discrete) if base is None else base
    if base is None:
        return []
    if discrete:
        found = _signal_forms(base, E, F, Q, True, None, None, False)
        return [] if found is None else [(*found, None)]
    scale = max(norm2(M) for M in A) + np.max(np.abs(np.diag(Q))) + 1e-12
    found = [(_excited(base, E, F, Q, False, np.array([-a]), np.ones((1, 1))), float(a))
             for a in _DECAYS * scale]
    return [(*pair, a) for pair, a in found if pair is not None]


def _matched_forms(A, E, C, F, Q, L, discrete, count=MATCHED, base=None):
    """Forms (N_z, N_w, decay, frequency) of excitations matched to the loop's slow poles.

    The worst-case loop nears the stability boundary as the level nears the norm; an
    excitation that decays (and turns) with its slowest poles, e = H xi with
    xi' = S xi (xi_{k+1} = S xi_k), pumps it for long, which an impulse does not.  The
    ``count`` poles of the modes' A_i + E_i L_i nearest the boundary are used.
    """
    base = _base_loop(A, E, C, F, Q, L, discrete) if base is None else base
    if base is None:
        return []
    eig = np.concatenate([np.linalg.eigvals(Ai) for Ai in base.Acl])
    with np.errstate(all="ignore"):
        margin = 1 - np.abs(eig) if discrete else -eig.real
    poles = [p for _, p in sorted(zip(margin, eig, strict=True), key=lambda t: t[0])
             if np.isfinite(p) and (abs(p) < 1 if discrete else p.real < 0)]
    forms, seen = [], []
    for p in poles:
        if len(forms) == count:
            break
        if any(abs(p - q) <= 1e-9 * abs(p) or abs(p - np.conj(q)) <= 1e-9 * abs(p)
               for q in seen):
            continue
        seen.append(p)
        a, w = (abs(p), abs(np.angle(p))) if discrete else (-p.real, abs(p.imag))
        # a negative real pole (discrete time, w = pi) does not turn: e_k = (-a)^k v
        turning = abs(p.imag) > 1e-9 * max(abs(p), 1e-300)
        w = float(w) if turning or (discrete and p.real < 0) else 0.0
        found = _signal_forms(base, E, F, Q, discrete, float(a), w, turning)
        if found is not None:
            forms.append((*found, float(a), w))
    return forms


def _signal_forms(base, E, F, Q, discrete, decay, frequency, turning):
    """Forms (N_z, N_w) of one excitation of ``WorstCaseDisturbance`` (its decay, its
    frequency, and whether it turns), or None (``_excited``)."""
    if decay is None:
        return _excited(base, E, F, Q, True, np.zeros(1), np.ones((1, 1)))
    if turning:
        # xi = (xi_1, xi_2) turns at the frequency w: S's eigenvectors are (1, +-i)
        first = decay * np.exp(1j * frequency) if discrete else complex(-decay, frequency)
        basis = np.array([[1.0, 1.0], [1j, -1j]]) / math.sqrt(2.0)
        return _excited(base, E, F, Q, discrete, np.array([first, np.conj(first)]), basis)
    real = decay * math.cos(frequency or 0.0) if discrete else -decay
    return _excited(base, E, F, Q, discrete, np.array([real]), np.ones((1, 1)))


def disturbance_gain(A, E, C, F, Q, direction: WorstCaseDisturbance, discrete) -> float:
    """The exact gain of the signal ``direction`` on the loop (A, E, C, F, Q), or 0.0 if
    its loop is not mean-square stable or a solve fails.

    The signal is defined in any state coordinates (its feedback maps them), so this
    evaluates a disturbance found on conditioned data on the data as given: data
    rounded by a state similarity moves a pole at margin m by eps, the norm by about
    eps / m, which the gain on the conditioned data would carry.
    """
    base = _base_loop(A, E, C, F, Q, direction.feedback, discrete)
    if base is None:
        return 0.0
    turning = direction.vector.shape[0] == 2 * E.shape[2]
    found = _signal_forms(base, E, F, Q, discrete, direction.decay, direction.frequency,
                          turning)
    if found is None:
        return 0.0
    v, i = direction.vector, direction.mode
    ratio = float(v @ found[0][i] @ v) / float(v @ found[1][i] @ v) * (1 - 8 * len(v) * EPS)
    return math.sqrt(ratio) if ratio > 0 else 0.0


def _lower_value(A, E, C, F, Q, levels, discrete) -> WorstCaseDisturbance:
    """The best exact gain over policy-iteration gains at each level of gamma^2."""
    N, n, l = E.shape
    L = np.zeros((N, l, n))
    best = best_disturbance(A, E, C, F, Q, L, discrete)
    for g in levels:
        L = _worst_feedback(A, E, C, F, Q, g, discrete, L)
        best = best_disturbance(A, E, C, F, Q, L, discrete, best)
    return best


def best_disturbance(A, E, C, F, Q, L, discrete, best=None,
                     enough: float = math.inf) -> WorstCaseDisturbance:
    """The excitation of w = L_r x + e with the largest exact gain (or ``best``), over the
    gains ``L`` and, while the gain is below ``enough``, their scalings s L that bring
    the loop nearer the stability boundary (``_pushed``)."""
    l = E.shape[2]
    if best is None:
        best = WorstCaseDisturbance(0, readonly(np.eye(l)[0]), readonly(L), None, 0.0)
    # L itself is the caller's stabilising gain; a scaled one is checked
    base = _base_loop(A, E, C, F, Q, L, discrete, check=False)
    if base is None:
        return best
    best = _best_excitation(A, E, C, F, Q, base, discrete, best)
    if not np.any(L) or best.gain >= enough:
        return best
    N, n = A.shape[0], A.shape[1]
    dense = N * n * n <= GRAMIAN_DENSE_LIMIT
    for K in _pushed(A, E, Q, L, discrete, PUSHED if dense else PUSHED[1:2]):
        pushed = _base_loop(A, E, C, F, Q, K, discrete, guess=[base.Zz, base.Zw, None])
        if pushed is not None:
            best = _best_excitation(A, E, C, F, Q, pushed, discrete, best)
        if best.gain >= enough:
            break
    return best


def _pushed(A, E, Q, L, discrete, fractions) -> list:
    """Gains s L whose loop's mean-square margin is ``fractions`` times that of A + E L.

    By completion of squares the gain of w = L x + e at the level of ``L`` is
    gamma^2 (1 - ||e||^2 / ||w||^2); with w = s L x + e the signal e = w - L x has the
    part (s - 1) L x, and ||w|| grows as the loop nears the boundary, so moving the
    margin m (abscissa magnitude, or 1 - spectral radius) by a small s - 1 = O(m)
    trades a gap of order m for one of order m^2.  The margin is linear in s near 1:
    two spectrum estimates (``mjls._lyapunov.perron_bracket``) give its slope.  A loop
    made unstable by rounding (m <= 0, the level just above the norm) is pulled back
    instead, to fractions of the margin at s = 1 - PUSH_STEP.
    """
    dense = A.shape[0] * A.shape[1] ** 2 <= DENSE_LIMIT

    def margin(s):
        est = perron_bracket(A + s * (E @ L), Q, discrete, dense)[0]
        return 1.0 - est if discrete else -est

    m0 = margin(1.0)
    if not np.isfinite(m0):
        return []
    step = PUSH_STEP if m0 > 0 else -PUSH_STEP
    m1 = margin(1.0 + step)
    reference = m0 if m0 > 0 else m1
    if not (np.isfinite(m1) and reference > 0 and m1 != m0):
        return []
    return [(1.0 + step * (f * reference - m0) / (m1 - m0)) * L for f in fractions]


def _best_excitation(A, E, C, F, Q, base, discrete, best) -> WorstCaseDisturbance:
    """The excitation of w = L_r x + e (the loop ``base``) with the largest exact gain, if
    above ``best``."""
    N, L = E.shape[0], base.L
    forms = [(*f, None) for f in _excitation_forms(A, E, C, F, Q, L, discrete, base=base)]
    for Nz, Nw, a, freq in forms + _matched_forms(A, E, C, F, Q, L, discrete, base=base):
        for i in range(N):
            try:
                _, V = scipy.linalg.eigh(sym(Nz[i]), sym(Nw[i]))
            except (np.linalg.LinAlgError, ValueError):
                continue
            v = V[:, -1] / np.linalg.norm(V[:, -1])
            # the ratio evaluated at v, less the rounding of its own two products
            ratio = float(v @ Nz[i] @ v) / float(v @ Nw[i] @ v) * (1 - 8 * len(v) * EPS)
            if ratio > best.gain ** 2:
                best = WorstCaseDisturbance(i, readonly(v), readonly(L), a,
                                            float(math.sqrt(ratio)), freq)
    return best


def balancing(A, E, C, Q, discrete, floor=1e-8) -> np.ndarray:
    """A state transformation T that balances mode-summed Gramians (identity if singular).

    The norm does not depend on the state coordinates; an SDP on a stiff loop (high gains)
    is far better conditioned in balanced ones.  ``floor``: the Gramians' regularisation
    relative to their trace, which bounds the condition number of T.
    """
    n = A.shape[1]
    reg = 1e-9 * np.eye(n)
    try:
        found = (_gramians(np.swapaxes(A, 1, 2), Q.T, [E @ np.swapaxes(E, 1, 2) + reg],
                           discrete, check=False),
                 _gramians(A, Q, [np.swapaxes(C, 1, 2) @ C + reg], discrete, check=False))
        if any(f is None for f in found):
            # no exact Gramian (an unconverged matrix-free solve): no balancing
            return np.eye(n)
        Xc, Yo = (sym(sum(f[0])) for f in found)
        # relative regularisation: unreachable or unobservable directions stay bounded
        Xc += floor * np.trace(Xc) * np.eye(n)
        Yo += floor * np.trace(Yo) * np.eye(n)
        R = np.linalg.cholesky(Xc)
        w, U = np.linalg.eigh(sym(R.T @ Yo @ R))
        if w[0] <= 0 or not np.all(np.isfinite(w)):
            return np.eye(n)
        return R @ U * w ** -0.25
    except np.linalg.LinAlgError:
        return np.eye(n)


# -- the bounded real lemma ---------------------------------------------------------------------
def brl_blocks(P, t, A, E, C, F, Q, discrete, bmat):
    """The LMI matrices of the bounded real lemma, numpy (bmat=np.block) or cvxpy."""
    N = len(A)
    out = []
    for i in range(N):
        EP = sum(Q[i, j] * P[j] for j in range(N) if Q[i, j] != 0)
        l = E[i].shape[1]
        if discrete:
            EP = EP if not isinstance(EP, int) else np.zeros_like(A[i])
            top = A[i].T @ EP @ A[i] - P[i] + C[i].T @ C[i]
            off = A[i].T @ EP @ E[i] + C[i].T @ F[i]
            bottom = E[i].T @ EP @ E[i] + F[i].T @ F[i] - t * np.eye(l)
        else:
            top = A[i].T @ P[i] + P[i] @ A[i] + EP + C[i].T @ C[i]
            off = P[i] @ E[i] + C[i].T @ F[i]
            bottom = F[i].T @ F[i] - t * np.eye(l)
        out.append(bmat([[top, off], [off.T, bottom]]))
    return out


def _check_brl(P, t, data, discrete) -> Checks:
    checks = Checks()
    for i, Pi in enumerate(P):
        slack, tol = definite_slack(Pi, negative=False)
        checks.require(f"P[{i}] > 0", slack, tol)
    for i, M in enumerate(brl_blocks(P, t, *data, discrete, np.block)):
        slack, tol = definite_slack(M, negative=True)
        checks.require(f"bounded real LMI of mode {i} < 0", slack, tol)
    return checks


class _RowDisplay:
    """Short text and HTML views built from a title and (name, value) rows."""

    def __repr__(self) -> str:
        return "\n".join([self._title()] + [f"  {k}: {v}" for k, v in self._rows()])

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                       for k, v in self._rows())
        return f"<div><p><b>{html.escape(self._title())}</b></p><table>{rows}</table></div>"


@dataclass(frozen=True, repr=False)
class HinfCertificate(_RowDisplay):
    r"""A verified H-infinity norm of a Markov jump linear system (bounded real lemma).

    Attributes
    ----------
    norm : float
        :math:`\gamma_\uparrow`, the certified upper value (``inf`` when the loop is not
        mean-square stable); ``float(cert)`` gives it.
    bracket : tuple of float
        ``(lower, upper)``: the exact gain of :attr:`direction` and :attr:`norm`.
    P : list of ndarray or None
        :math:`P_i`, strictly feasible for the LMI at :math:`\gamma_\uparrow` (None when
        unstable).
    direction : WorstCaseDisturbance or None
        The disturbance that attains the lower value.
    optimum : float
        :math:`\sqrt{t^*}`, the solver's optimum (not itself certified).
    backoff : float
        :math:`\eta` with :math:`\gamma_\uparrow^2 = t^*(1+\eta)`.
    rtol : float
        Tolerance on the bracket.
    verified : bool
        ``upper - lower <= rtol * upper`` (always True for an unstable loop, whose norm is
        ``inf`` by the exact test).  :func:`hinf_norm` raises rather than return a wider
        bracket, except where the norm is zero to rounding (the bracket ``(0, upper)``).
    abscissa : float
        Exact mean-square abscissa of the loop.
    dt : float
        The loop's time base (0: continuous time).
    status, solver : str
        Solver status and name (``''`` when no solve was needed).
    solve_time : float
        Seconds spent in the SDP solves.

    Examples
    --------
    >>> import mjls
    >>> cl = mjls.MarkovJumpSystem(-2.0, 1.0, 1.0, [[0.0]])
    >>> cert = mjls.hinf_norm(cl)
    >>> round(float(cert), 6), cert.verified
    (0.5, True)
    """

    norm: float
    bracket: tuple
    P: list | None
    direction: WorstCaseDisturbance | None
    optimum: float
    backoff: float
    rtol: float
    verified: bool
    abscissa: float
    dt: float
    status: str
    solver: str
    solve_time: float

    def __float__(self) -> float:
        return float(self.norm)

    def _title(self) -> str:
        ok = "verified" if self.verified else "NOT verified (bracket wider than rtol)"
        return (f"HinfCertificate: H-infinity norm {self.norm:.6g}, {ok}"
                + (f", solver {self.solver} status {self.status}, {self.solve_time:.3g} s"
                   if self.solver else ""))

    def _rows(self) -> list[tuple[str, str]]:
        lo, hi = self.bracket
        gap = (hi - lo) / hi if np.isfinite(hi) and hi > 0 else 0.0
        rows = [("bracket (lower, upper)", f"({lo:.6g}, {hi:.6g}), relative width {gap:.2g}"),
                ("exact MS abscissa", f"{self.abscissa:.4g}")]
        if self.direction is not None:
            rows.append(("worst-case direction",
                         f"mode {self.direction.mode}, v = {np.round(self.direction.vector, 4)}"))
        return rows


def hinf_norm(
    cl: MarkovJumpSystem,
    input: Any = None,
    output: Any = None,
    *,
    feedthrough: Any = None,
    method: str | None = None,
    solver: str | None = None,
    rtol: float = HINF_RTOL,
    backoff: float = HINF_BACKOFF,
    solver_options: dict | None = None,
) -> HinfCertificate:
    r"""H-infinity norm of a closed loop: its worst-case mean-square L2 gain, mode observed.

    Certifies the norm from both sides (module docstring): an upper value at which the
    bounded real lemma holds strictly in floating point, and a lower value from an
    explicit disturbance whose gain is evaluated exactly.  ``method='riccati'`` (the
    default) finds the upper value by coupled Riccati level tests and bisection, without
    an SDP (``mjls.riccati.riccati_certificate``), on data balanced in time, magnitude and
    state coordinates, with ``rtol`` a target it refines the bracket to or raises
    :class:`mjls.SolverError`; its answer does not depend on the units of the data.
    ``method='lmi'`` finds it by the SDP of the bounded real lemma (continuous time: de
    Souza and Fragoso 1993; discrete time: Seiler and Sengupta 2003, Costa, Fragoso and
    Marques 2005), whose cones grow with n N.

    Parameters
    ----------
    cl : MarkovJumpSystem
        The loop.  Continuous or discrete time by ``cl.dt``.
    input : {None, 'input', 'disturbance', 'process_noise'} or array_like, optional
        Where the disturbance :math:`w` enters: the name of one of the loop's stacks, or
        matrices :math:`E_i` (n, l), one for all modes or a sequence of N.  Default: the
        loop's inputs :math:`B_i` if it has any (for a loop made by
        :meth:`MarkovJumpSystem.feedback` these are its disturbance inputs), else its
        disturbance gain, else its process noise.
    output : {None, 'state'} or array_like, optional
        Performance output :math:`C_i` (r, n); default the loop's outputs; ``'state'``:
        the identity.
    feedthrough : array_like, optional
        :math:`F_i` (r, l) from :math:`w` to :math:`z` (default zero).
    method : {None, 'riccati', 'lmi'}
        How the upper value is found (see above).  ``None`` (default): ``'lmi'`` when
        ``solver`` or ``solver_options`` is given (they choose an SDP solver), else
        ``'riccati'``.
    solver : str, optional
        ``method='lmi'``: an installed cvxpy SDP solver (default ``'CLARABEL'``).
    rtol : float
        Relative width of the bracket, ``upper - lower <= rtol * upper`` (default
        ``HINF_RTOL`` = 1e-3).  ``method='riccati'`` refines the bracket until it holds;
        either method raises :class:`mjls.SolverError` (status ``'rtol not met'``) if the
        bracket it reaches is wider, except for a norm that is zero to rounding, whose
        bracket is ``(0, upper)`` with ``verified`` False.  The upper value itself is
        refined to about ``min(rtol / 8, 1e-8)`` relative, ``min(rtol / 8, 1e-6)`` where
        the level tests' cost solves are matrix-free (``N n^2`` above 1100 unknowns in
        continuous time, 500 in discrete time; ``mjls.riccati._bounded_real``).
    backoff : float
        ``method='lmi'``: first relative step :math:`\eta` above the optimum :math:`t^*`
        (default ``HINF_BACKOFF`` = 1e-8); doubled until the floating-point check passes.
    solver_options : dict, optional
        ``method='lmi'``: keyword arguments for ``cvxpy.Problem.solve``.

    Returns
    -------
    HinfCertificate

    Raises
    ------
    mjls.SolverError
        ``method='riccati'``: if no certified upper level is found, the bracket cannot
        be narrowed to ``rtol``, or the lower value comes out at or above the certified
        upper value (rounding in its evaluation).  Try a larger ``rtol`` (not for the
        last), or ``method='lmi'``.  ``method='lmi'``: if the bracket is wider than
        ``rtol`` (its lower value is not refined: try ``method='riccati'`` or a larger
        ``rtol``), or if the solver crashes or ends
        with a status other than ``'optimal'``, or no strictly feasible point is
        verified up to a backoff of ``max(backoff, 1e-2)``: the loop was found
        mean-square stable, so the bounded real LMI is feasible and each of these is a
        numerical failure, never an :class:`mjls.InfeasibleError` (an unstable loop has
        norm ``inf``).  Try another solver (``solver='SCS'``) or ``method='riccati'``.
    ValueError
        On bad arguments.
    ImportError
        ``method='lmi'``: if cvxpy is not installed.

    Examples
    --------
    One mode: the norm of :math:`1/(s+1)` from :math:`w` to :math:`x` is 1.

    >>> import mjls
    >>> cert = mjls.hinf_norm(mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]]))
    >>> print(f"{cert.norm:.6f}, relative bracket width below 1e-3: "
    ...       f"{cert.bracket[1] - cert.bracket[0] <= 1e-3 * cert.norm}")
    1.000000, relative bracket width below 1e-3: True
    """
    cl = check_system(cl, "cl")
    if method is None:
        method = "riccati" if solver is None and solver_options is None else "lmi"
    check_option(method, "method", ("riccati", "lmi"))
    if method == "riccati" and (solver is not None or solver_options is not None):
        raise ValueError("solver and solver_options apply to method='lmi' only (the SDP); "
                         "method='riccati' solves no SDP")
    rtol = check_positive(rtol, "rtol")
    backoff = check_positive(backoff, "backoff")
    E = input_stack(cl, input, _default_input(cl) if input is None else "input")
    C = output_stack(cl, output)
    F = feedthrough_stack(feedthrough, cl.nmodes, C.shape[1], E.shape[2])
    A, Q, discrete = np.asarray(cl.stacked.A, dtype=float), cl.generator, cl.isdtime()
    dt = float(cl.dt)
    verdict = ms_stability(cl)
    if not verdict.stable:
        return HinfCertificate(math.inf, (math.inf, math.inf), None, None, math.inf, 0.0,
                               rtol, True, verdict.abscissa, dt, "", "", 0.0)
    if method == "riccati":
        from .riccati import riccati_certificate

        fields = riccati_certificate(A, E, C, F, Q, discrete, rtol)
        return HinfCertificate(**fields, rtol=rtol, abscissa=verdict.abscissa, dt=dt)
    return _hinf_lmi(A, E, C, F, Q, discrete, solver, rtol, backoff, solver_options,
                     verdict.abscissa, dt)


def _default_input(cl: MarkovJumpSystem) -> str:
    """The first of the loop's inputs, disturbance gain and process noise that has columns."""
    for name, stack in zip(INPUT_STACKS, (cl.stacked.B, cl.stacked.disturbance,
                                     cl.stacked.process_noise), strict=True):
        if stack.shape[2]:
            return name
    raise ValueError("input must have at least one column; this loop has no inputs, "
                     "disturbance or process noise: pass the matrices E_i")


def _hinf_lmi(A, E, C, F, Q, discrete, solver, rtol, backoff, solver_options, abscissa,
              dt) -> HinfCertificate:
    """``hinf_norm(method='lmi')``: the SDP upper value and the exact lower value."""
    cp = require_cvxpy("hinf_norm")
    solver = resolve_solver(cp, solver)
    # Conditioning (the norm depends on neither): balanced state coordinates, and z scaled by
    # 1/gamma0 with gamma0 the exact gain of a disturbance without feedback (a lower value),
    # so that the scaled norm is at least 1 and the solver's absolute tolerance is relative.
    T = balancing(A, E, C, Q, discrete)
    Ti = np.linalg.inv(T)
    data = (Ti @ A @ T, Ti @ E, C @ T, F, Q)
    gamma0 = _lower_value(*data, (), discrete).gain
    size = max(norm2(Ci) * norm2(Ei) + norm2(Fi) for Ci, Ei, Fi in zip(C, E, F, strict=True))
    # 1/gamma0 first; the unscaled problem if the solver fails there; a w that reaches no z
    # (gamma0 = 0) leaves the floor of _upper_value, 1e-4 * max ||C_i|| ||E_i||, as the value.
    reaches = gamma0 > 1e-12 * size
    scales = [1.0 / gamma0, 1.0] if reaches else [1.0 / max(size, 1e-300)]
    for k, scale in enumerate(scales):
        try:
            scaled = (data[0], data[1], scale * data[2], scale * F, Q)
            t_opt, t_up, Pv, eta, status, elapsed = _upper_value(
                cp, scaled, discrete, solver, backoff, solver_options)
            break
        except SolverError:
            if k == len(scales) - 1:
                raise
    data = scaled
    levels = (t_up, t_opt * (1 + 1e-10), t_opt)
    direction = _lower_value(*data, levels, discrete)
    # back to the original coordinates: w = L~ x~ = L~ T^-1 x, P = T^-T P~ T^-1 / scale^2
    direction = direction._replace(feedback=readonly(direction.feedback @ Ti),
                                   gain=direction.gain / scale)
    upper = math.sqrt(t_up) / scale
    lower = min(direction.gain, upper)
    if reaches:   # a w that reaches no z has the bracket (0, upper) only
        _require_rtol(lower, upper, rtol, solver)
    return HinfCertificate(
        norm=upper, bracket=(lower, upper),
        P=[readonly(sym(Ti.T @ Pi @ Ti) / scale**2) for Pi in Pv],
        direction=direction, optimum=math.sqrt(t_opt) / scale, backoff=eta, rtol=rtol,
        verified=bool(upper - lower <= rtol * upper), abscissa=abscissa, dt=float(dt),
        status=status, solver=solver, solve_time=elapsed)


def _require_rtol(lower: float, upper: float, rtol: float, solver: str) -> None:
    """SolverError unless the bracket of ``hinf_norm(method='lmi')`` meets ``rtol``.

    The SDP fixes the upper value; the lower value, the exact gain of the explicit
    disturbances of the worst-case policies at that level, is not refined further, so a
    bracket that misses ``rtol`` stays missed.  The Riccati level tests refine both ends.
    """
    if upper - lower <= rtol * upper:
        return
    raise SolverError(
        f"H-infinity norm (bounded real lemma): the bracket [{lower:.10g}, {upper:.10g}] is "
        f"{(upper - lower) / upper:.2g} wide (relative), wider than rtol = {rtol:.1e}; its "
        "upper value is certified, but the explicit disturbances of the lower value are not "
        "tight enough here: pass a larger rtol, or method='riccati' (which refines the "
        "bracket)", solver=solver, status="rtol not met")


def _upper_value(cp, data, discrete, solver, backoff, solver_options):
    """Minimise t = gamma^2, then find a strictly feasible point at t_up = t*(1 + eta)."""
    A, N = data[0], len(data[0])
    n = A.shape[1]
    what = "H-infinity norm (bounded real lemma)"
    stable = ("the exact test shows the loop mean-square stable, so the bounded real LMI "
              "holds at every level above the norm")
    P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(N)]
    t = cp.Variable(name="gamma_squared")
    cons = [Pi >> 0 for Pi in P] + [M << 0 for M in brl_blocks(P, t, *data, discrete, cp.bmat)]
    status, elapsed = run(cp.Problem(cp.Minimize(t), cons), solver, solver_options, what, cp)
    judge(status, what, solver, feasible=stable)
    F = data[3]
    # the floor keeps the upper value strictly feasible when the norm is (nearly) zero
    t_opt = max(float(t.value), float(max(norm2(Fi) for Fi in F)) ** 2, 1e-8)
    t_up = cp.Parameter(nonneg=True, name="t_up")
    s = cp.Variable(name="slack")
    cons = ([Pi >> s * np.eye(n) for Pi in P] + [s <= 1]
            + [M << -s * np.eye(M.shape[0])
               for M in brl_blocks(P, t_up, *data, discrete, cp.bmat)])
    centre = cp.Problem(cp.Maximize(s), cons)
    eta, centre_status = backoff, "not solved"
    # at least one try, also when backoff itself exceeds 1e-2
    while eta <= max(1e-2, backoff):
        t_up.value = t_opt * (1 + eta)
        try:
            centre_status, more = run(centre, solver, solver_options, what, cp)
            elapsed += more
        except SolverError:
            centre_status = "solver_error"
        # The candidate is proven by the eigenvalue check below, not by the status: a
        # thin feasible set near t* often ends in "optimal_inaccurate" with a valid point.
        if centre_status in ("optimal", "optimal_inaccurate") and s.value is not None \
                and s.value > 0:
            Pv = sym(np.stack([Pi.value for Pi in P]))
            if not _check_brl(Pv, t_up.value, data, discrete).failures:
                return t_opt, float(t_up.value), Pv, eta, status, elapsed
        eta *= 2
    raise SolverError(f"{what}: no strictly feasible point verified up to a backoff of "
                      f"{max(1e-2, backoff):.3g} above the optimum {t_opt:.6g} of t = "
                      f"gamma^2; {stable}, so this is a numerical failure"
                      f"{numerical_hint(solver)}", solver=solver, status=centre_status)


# -- H2 by Gramian LMIs ---------------------------------------------------------------------
def _gramian_blocks(X, A, W, Q, pi, discrete):
    """Left sides of the Gramian inequalities (<= 0), numpy or cvxpy."""
    N = len(A)
    out = []
    for j in range(N):
        if discrete:
            out.append(sum(Q[i, j] * (A[i] @ X[i] @ A[i].T + pi[i] * W[i] @ W[i].T)
                           for i in range(N) if Q[i, j] != 0) - X[j])
        else:
            out.append(A[j] @ X[j] + X[j] @ A[j].T
                       + sum(Q[i, j] * X[i] for i in range(N) if Q[i, j] != 0)
                       + pi[j] * W[j] @ W[j].T)
    return out


@dataclass(frozen=True, repr=False)
class H2Certificate(_RowDisplay):
    r"""The H2 norm of a Markov jump linear system from Gramian LMIs, beside the exact value.

    Attributes
    ----------
    norm : float
        :math:`\sqrt{\sum_i \operatorname{tr}(C_i X_i C_i^T)}` at the LMI optimum;
        ``float(cert)`` gives it.
    exact : float
        :func:`mjls.h2_norm` of the same loop (stationary moments, no solver).
    relative_gap : float
        ``|norm - exact| / exact``.
    X : list of ndarray or None
        The Gramians :math:`X_i` (None when unstable).
    residual : float
        Largest eigenvalue of the Gramian inequalities relative to their size (<= 0 up to
        ``GRAMIAN_RTOL``).
    rtol : float
        Tolerance on ``relative_gap``.
    verified : bool
        The inequalities hold to ``GRAMIAN_RTOL`` and ``relative_gap <= rtol``: always
        True (:func:`h2_certificate` raises :class:`mjls.SolverError` otherwise).
    status, solver : str
        Solver facts (``''`` when no solve was needed).
    solve_time : float
        Seconds in the solve.

    Examples
    --------
    >>> import mjls
    >>> cl = mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[0.0]], process_noise=1.0)
    >>> cert = mjls.h2_certificate(cl)
    >>> print(f"{cert.norm:.6f} {cert.exact:.6f}", cert.verified)
    0.707107 0.707107 True
    """

    norm: float
    exact: float
    relative_gap: float
    X: list | None
    residual: float
    rtol: float
    verified: bool
    status: str
    solver: str
    solve_time: float

    def __float__(self) -> float:
        return float(self.norm)

    def _rows(self) -> list[tuple[str, str]]:
        return [("H2 norm, Gramian LMI", f"{self.norm:.8g}"),
                ("H2 norm, exact (stationary moments)", f"{self.exact:.8g}"),
                ("relative gap", f"{self.relative_gap:.2g} (rtol {self.rtol:g})"),
                ("Gramian inequality residual", f"{self.residual:.2g}")]

    def _title(self) -> str:
        return (f"H2Certificate: {'verified' if self.verified else 'NOT verified'}"
                + (f", solver {self.solver} status {self.status}, {self.solve_time:.3g} s"
                   if self.solver else ""))


def h2_certificate(
    cl: MarkovJumpSystem,
    input: Any = None,
    output: Any = None,
    *,
    solver: str | None = None,
    rtol: float = H2_RTOL,
    solver_options: dict | None = None,
) -> H2Certificate:
    r"""H2 norm of a closed loop from the Gramian LMIs, checked against the exact value.

    Minimises :math:`\sum_i \operatorname{tr}(C_i X_i C_i^T)` over the coupled Gramian
    inequalities of the module docstring (continuous or discrete time by ``cl.dt``) and
    returns that value next to :func:`mjls.h2_norm`, which needs no solver.

    Parameters
    ----------
    cl : MarkovJumpSystem
        The loop.
    input : {None, 'process_noise', 'disturbance', 'input'} or array_like, optional
        The white-noise input matrices :math:`W_i`; default ``'process_noise'`` (as
        :func:`mjls.h2_norm`).
    output : {None, 'state'} or array_like, optional
        Performance output :math:`C_i`; default the loop's outputs.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    rtol : float
        Largest accepted relative gap between the LMI value and the exact one (default
        ``H2_RTOL`` = 1e-6); a larger gap raises :class:`mjls.SolverError`.
    solver_options : dict, optional
        Keyword arguments for ``cvxpy.Problem.solve``.

    Returns
    -------
    H2Certificate

    Raises
    ------
    mjls.SolverError
        If the solver crashes or ends with a status other than ``'optimal'``, if its
        Gramians violate the inequalities by more than ``GRAMIAN_RTOL`` (relative), or if
        the LMI value misses the exact one by more than ``rtol`` (status
        ``'rtol not met'``; try a larger ``rtol``, tighter solver tolerances or another
        solver).  A loop with a finite H2 norm is mean-square stable, so the Gramian LMI
        is feasible and each of these is a numerical failure (an unstable loop has norm
        ``inf``).
    ValueError
        On bad arguments.
    ImportError
        If cvxpy is not installed.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> cl = mjls.MarkovJumpSystem([[-1.0]], [[0.0]], [[1.0]], [[-1, 1], [2, -2]],
    ...                            process_noise=[[[1.0]], [[0.5]]])
    >>> cert = mjls.h2_certificate(cl)
    >>> cert.verified, abs(cert.norm - mjls.h2_norm(cl)) < 1e-6
    (True, True)
    """
    cl = check_system(cl, "cl")
    rtol = check_positive(rtol, "rtol")
    W = input_stack(cl, input, "process_noise")
    C = output_stack(cl, output)
    A, Q, discrete = np.asarray(cl.stacked.A, dtype=float), cl.generator, cl.isdtime()
    probe = MarkovJumpSystem(A, np.zeros((cl.nstates, 0)), C, Q, process_noise=W, dt=cl.dt)
    exact = h2_norm(probe)
    if not math.isfinite(exact):
        return H2Certificate(math.inf, math.inf, 0.0, None, 0.0, rtol, True, "", "", 0.0)
    cp = require_cvxpy("h2_certificate")
    solver = resolve_solver(cp, solver)
    N, n = cl.nmodes, cl.nstates
    pi = cl.stationary_distribution()
    X = [cp.Variable((n, n), symmetric=True, name=f"X{i}") for i in range(N)]
    cons = [Xi >> 0 for Xi in X] + [M << 0 for M in _gramian_blocks(X, A, W, Q, pi, discrete)]
    objective = cp.Minimize(sum(cp.trace(C[i] @ X[i] @ C[i].T) for i in range(N)))
    what = "H2 norm (Gramian LMI)"
    status, elapsed = run(cp.Problem(objective, cons), solver, solver_options, what, cp)
    judge(status, what, solver, feasible="the loop is mean-square stable (its exact H2 norm "
          "is finite), so the Gramian LMI is feasible and its minimum is that norm squared")
    Xv = sym(np.stack([Xi.value for Xi in X]))
    residual = max(np.linalg.eigvalsh(M)[-1] / max(norm2(M), norm2(Xv[j]), 1e-300)
                   for j, M in enumerate(_gramian_blocks(Xv, A, W, Q, pi, discrete)))
    checks = Checks()
    checks.require(f"Gramian inequalities <= 0 to a relative {GRAMIAN_RTOL:g} (largest "
                   f"relative eigenvalue {residual:.3g})", GRAMIAN_RTOL - residual)
    checks.raise_if_failed(what, status, solver)
    value = math.sqrt(max(float(np.einsum("iab,ibc,iac->", C, Xv, C)), 0.0))
    gap = abs(value - exact) / exact if exact > 0 else abs(value)
    if not gap <= rtol:
        raise SolverError(
            f"{what}: the LMI value {value:.10g} differs from the exact H2 norm {exact:.10g} "
            f"by {gap:.2g} (relative), more than rtol = {rtol:.1e}: the solver's optimum is "
            "not that accurate here; pass a larger rtol, a tighter solver tolerance through "
            "solver_options, or another solver (mjls.h2_norm gives the exact value without "
            "one)", solver=solver, status="rtol not met", margin=rtol - gap)
    return H2Certificate(value, exact, gap, [readonly(M) for M in Xv], float(residual), rtol,
                         True, status, solver, elapsed)

