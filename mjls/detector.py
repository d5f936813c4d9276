r"""Control when the mode is seen through a detector: the joint chain, its loop, its synthesis.

Every mode-dependent design assumes the controller knows the mode :math:`r(t)`.  Here it
sees instead a *detector output* :math:`\ell(t) \in \{0, \dots, M-1\}` (a perception
flag that may be wrong or late) and applies the gain :math:`K_\ell`.  Following Costa,
Fragoso and Todorov (2015) in discrete time and Stadtmann and Costa (2017) in continuous
time, the pair :math:`(r, \ell)` is one Markov chain, and the loop is an ordinary
:class:`~mjls.MarkovJumpSystem` on it: every exact tool of mjls (:func:`~mjls.ms_stability`,
:func:`~mjls.steady_state_moment`, :func:`~mjls.h2_norm`, :func:`~mjls.simulate`) applies
unchanged.

The detector model
------------------
A :class:`Detector` with N modes and M outputs is given by

* ``jump[i, j, l, k]``: the probability that the output moves from ``l`` to ``k`` when the
  mode moves from ``i`` to ``j``.  In continuous time only ``j != i`` is used (and
  ``jump[i, i]`` must be the identity); in discrete time it applies at every step,
  ``j == i`` included.
* ``rates[i]`` (continuous time only): the M x M generator of the output's own jumps while
  the mode stays at ``i`` (a late detector catching up, a flag flickering).
* ``initial[i, l]``: the probability of output ``l`` at the start, given mode ``i``.

The joint chain then has, for ``(i, l) != (j, k)``,

.. math::

    G_{(i,l),(j,k)} = q_{ij}\,\mathrm{jump}[i,j,l,k]\;(j \ne i), \qquad
    G_{(i,l),(i,k)} = \mathrm{rates}[i, l, k]

in continuous time and :math:`P_{(i,l),(j,k)} = p_{ij}\,\mathrm{jump}[i,j,l,k]` in discrete
time.  Summed over ``k`` these are the mode chain's own rates (or probabilities): the
detector never changes how the mode moves.  A discrete-time detector matrix
:math:`\Psi_{il} = P(\ell_k = l \mid r_k = i)` (the output drawn afresh at every step,
Costa, Fragoso and Todorov 2015) is ``jump[i, j, l, :] = Psi[j, :]``
(:meth:`Detector.confusion`).

**Joint states and their order.**  The joint chain keeps only the pairs ``(i, l)`` that
can occur: those reachable from a start ``(i, l)`` with ``initial[i, l] > 0`` (a perfect
detector has the N pairs ``(i, i)``, not N^2).  They are ordered lexicographically, mode
first: with all N M pairs present, pair ``(i, l)`` is joint state ``i * M + l``.
:attr:`JointChain.modes` and :attr:`JointChain.outputs` give the pair of each joint state,
and the loop's mode names read ``"<mode name>|<output name>"``, for example
``"misdetected|flag=1"``.

Synthesis
---------
:func:`detector_ssc_synthesis` and :func:`detector_pgc_synthesis` are Propositions 2 and 3
of the source paper (eqs. 23-24 and problem 39) written on the joint chain, with Lyapunov
variables :math:`S_{(i,l)}` per joint state and gain variables :math:`F_\ell, Y_\ell`
*shared by every joint state with the same output* :math:`\ell`, under the structural
constraint :math:`C_i S_{(i,\ell)} = Y_\ell C_i`.  Then
:math:`B_i K_\ell C_i S_{(i,\ell)} = B_i F_\ell C_i` with :math:`K_\ell = F_\ell Y_\ell^{-1}`,
so the LMI is linear and yields one gain per output (the cluster idea of do Val, Geromel
and Goncalves 2002; the detector-based approach of Costa, Fragoso and Todorov 2015).  The
sharing makes the condition **sufficient, not necessary**: an infeasible LMI does not
prove that no gains exist.  With a perfect detector the problem is exactly the mode-
dependent one of :func:`mjls.ssc_synthesis` / :func:`mjls.pgc_synthesis`; with one output
(:meth:`Detector.mode_independent`) it designs a single gain for every mode.  Every
returned design is verified afterwards in floating point (the LMI blocks, the coupled
Lyapunov inequalities of the recovered gains on the joint chain) and by the exact mean-
square test of the joint loop; failures raise :class:`mjls.InfeasibleError`.  Only
continuous time is covered, as in the paper.  H2 and H-infinity detector designs are not
provided here.

**When the sharing binds.**  The structural constraint acts on every mode of an output's
cluster at once.  In the ACC model :math:`C_1 = I` forces :math:`S_{(1,\ell)} = Y_\ell` and
:math:`C_0 = \operatorname{diag}(0, 1)` forces :math:`Y_\ell` diagonal; a diagonal
Lyapunov matrix cannot certify the double integrator, so every imperfect flag (and the
mode-independent gain) is infeasible there although stabilising gains exist.

**The dilated form** (``dilation=eps``) is a second sufficient condition that moves the
structural constraint from :math:`S_a` to a slack :math:`V_\ell` shared by the output
(:math:`C_i V_\ell = Y_\ell C_i`, :math:`F_\ell = K_\ell Y_\ell`).  With
:math:`H_a = A_i V_\ell + B_i F_\ell C_i = A_{cl,a} V_\ell` and the coupling term
:math:`\Pi_a` of eq. 24 (Schur complement as there),

.. math::

    \begin{bmatrix} H_a + H_a^T + \Pi_a & S_a - V_\ell^T + \epsilon H_a \\
    (\cdot)^T & -\epsilon (V_\ell + V_\ell^T) \end{bmatrix} < 0
    \;\Longrightarrow\;
    A_{cl,a} S_a + S_a A_{cl,a}^T + \Pi_a < 0,

since multiplying by :math:`[I\;\; A_{cl,a}]` and its transpose gives exactly the right
side; with :math:`V_\ell = S_a` it is the original inequality plus
:math:`\tfrac{\epsilon}{2} A_{cl} S A_{cl}^T`.

This module is longer than the usual 600 lines: the detector model, its loop, its
simulated controller and the joint-chain synthesis share the joint-state bookkeeping and
read best together.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

from ._chain import categorical, cumulative
from ._linalg import readonly, sym
from ._sdp import (
    EIG_RTOL,
    Checks,
    definite_slack,
    require_cvxpy,
    require_optimal,
    resolve_solver,
    solve,
)
from ._validation import (
    as_mode_stack,
    check_distribution,
    check_labels,
    check_positive,
    check_system,
    real_array,
)
from .exceptions import InfeasibleError
from .model import MarkovJumpSystem
from .moments import ms_stability, steady_state_moment
from .simulation import Controller

__all__ = [
    "Detector",
    "DetectorGain",
    "DetectorSynthesisResult",
    "JointChain",
    "detector_feedback",
    "detector_pgc_synthesis",
    "detector_ssc_synthesis",
]

#: Tolerance on the probabilities of ``jump`` and ``initial`` (rows sum to 1).
PROBABILITY_ATOL = 1e-9

#: Default strictness margins, as in :mod:`mjls.lmi` (SSC relative to S >= I, PGC
#: relative to 1/gamma3_bar).
SSC_MARGIN = 1e-3
PGC_MARGIN = 1e-6

#: Relative tolerances of the verification: non-strict design constraints and the
#: structural constraint C_i S = Y C_i.
FEAS_RTOL = 1e-6
STRUCT_RTOL = 1e-6


class JointChain(NamedTuple):
    """The Markov chain of the pair (mode, detector output), restricted to possible pairs.

    Attributes
    ----------
    generator : ndarray, shape (K, K)
        Rate matrix (continuous time) or transition matrix (discrete time) of the pair.
    modes, outputs : ndarray of int, shape (K,)
        The mode ``i`` and the output ``l`` of each joint state, in lexicographic order.

    Examples
    --------
    >>> import mjls
    >>> chain = mjls.Detector.symmetric(2, 0.1).joint([[-1, 1], [2, -2]])
    >>> chain.modes, chain.outputs
    (array([0, 0, 1, 1]), array([0, 1, 0, 1]))
    """

    generator: np.ndarray
    modes: np.ndarray
    outputs: np.ndarray


def _stochastic(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    arr = real_array(value, name)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or arr.min(initial=0.0) < 0 or arr.max(initial=0.0) > 1:
        raise ValueError(f"{name} must hold probabilities in [0, 1]")
    sums = arr.sum(axis=-1)
    if np.any(np.abs(sums - 1) > PROBABILITY_ATOL):
        raise ValueError(f"every row of {name} (last axis) must sum to 1")
    return arr


class Detector:
    r"""A detector: what the controller sees of the mode, as a Markov model given the mode.

    Parameters
    ----------
    jump : array_like, shape (N, N, M, M)
        ``jump[i, j, l, k]``: probability that the output moves from ``l`` to ``k`` when
        the mode moves from ``i`` to ``j`` (continuous time: ``j != i`` only, and
        ``jump[i, i]`` must be the identity; discrete time: at every step).
    initial : array_like, shape (N, M)
        ``initial[i, l]``: probability of output ``l`` at the start given mode ``i``.
    rates : array_like, shape (N, M, M), optional
        Continuous time: ``rates[i]`` is the generator of the output's own jumps while the
        mode is ``i`` (default: none).  Must be None in discrete time.
    dt : float or True, optional
        0 (default) for continuous time, else discrete time (as the system's ``dt``).
    output_names : sequence of str, optional
        Names of the M outputs (default ``'flag=0'``, ``'flag=1'``, ...).

    Attributes
    ----------
    nmodes, noutputs : int
        N and M.
    jump, initial, rates : ndarray
        The read-only model arrays (``rates`` is all zero in discrete time).

    Raises
    ------
    ValueError
        If a probability is outside [0, 1], a row does not sum to 1 (0 for ``rates``),
        shapes disagree or ``rates`` is given in discrete time.

    Examples
    --------
    A flag that is wrong 10 % of the time, drawn afresh at every mode jump and twice a
    second in between:

    >>> import mjls
    >>> det = mjls.Detector.symmetric(2, 0.1, refresh_rate=2.0)
    >>> det.nmodes, det.noutputs, det.initial.tolist()
    (2, 2, [[0.9, 0.1], [0.1, 0.9]])
    """

    def __init__(self, jump: Any, initial: Any, rates: Any = None, *, dt: float | bool = 0,
                 output_names: Sequence[str] | None = None) -> None:
        probe = MarkovJumpSystem(0.0, 0.0, 0.0, [[1.0]] if _discrete(dt) else [[0.0]], dt=dt)
        self.dt = probe.dt
        arr = real_array(jump, "jump")
        if arr.ndim != 4 or arr.shape[0] != arr.shape[1] or arr.shape[2] != arr.shape[3] \
                or 0 in arr.shape:
            raise ValueError(f"jump must have shape (N, N, M, M) with N, M >= 1, "
                             f"got shape {arr.shape}")
        N, M = arr.shape[0], arr.shape[2]
        self.jump = readonly(_stochastic(arr, "jump", (N, N, M, M)))
        self.initial = readonly(_stochastic(initial, "initial", (N, M)))
        if self.isctime():
            for i in range(N):
                if not np.array_equal(self.jump[i, i], np.eye(M)):
                    raise ValueError(
                        f"jump[{i}, {i}] must be the identity in continuous time (the output "
                        "moves without a mode jump through rates)")
            Lam = np.zeros((N, M, M)) if rates is None else as_mode_stack(rates, "rates", N,
                                                                         (M, M))
            for i in range(N):
                off = Lam[i][~np.eye(M, dtype=bool)]
                negative = off.size > 0 and off.min() < 0
                scale = 1e-9 * max(1.0, np.abs(Lam[i]).max())
                if negative or np.any(np.abs(Lam[i].sum(axis=1)) > scale):
                    raise ValueError(f"rates[{i}] must be a generator (off-diagonal >= 0, "
                                     "rows summing to 0)")
        else:
            if rates is not None:
                raise ValueError("rates must be None for a discrete-time detector")
            Lam = np.zeros((N, M, M))
        self.rates = readonly(np.array(Lam, dtype=float))
        self.output_names = (check_labels(output_names, M, "output_names", "")
                             if output_names is not None
                             else tuple(f"flag={k}" for k in range(M)))

    nmodes = property(lambda self: self.jump.shape[0], doc="Number of modes N.")
    noutputs = property(lambda self: self.jump.shape[2], doc="Number of outputs M.")

    def isctime(self) -> bool:
        """True for a continuous-time detector."""
        return self.dt is not True and self.dt == 0

    def __repr__(self) -> str:
        kind = "continuous-time" if self.isctime() else f"discrete-time (dt={self.dt})"
        return (f"Detector: {kind}, {self.nmodes} modes, {self.noutputs} outputs "
                f"{list(self.output_names)}")

    # -- constructors ---------------------------------------------------------------------
    @classmethod
    def confusion(cls, matrix: Any, refresh_rate: float = 0.0, *, dt: float | bool = 0,
                  output_names: Sequence[str] | None = None) -> Detector:
        r"""A detector that draws its output from ``matrix[i, :]`` given the mode ``i``.

        ``matrix[i, l] = P(l | i)`` is the confusion (detector) matrix :math:`\Psi`.
        Discrete time: the output is drawn afresh at every step (Costa, Fragoso and
        Todorov 2015), independently given the mode.  Continuous time: it is drawn afresh
        at every mode jump and, in between, at the instants of a Poisson process of rate
        ``refresh_rate`` (0: the output holds until the next mode jump).  Either way
        :math:`P(\ell(t) = l \mid r(t) = i) = \Psi_{il}` at all times.

        Examples
        --------
        >>> import mjls
        >>> det = mjls.Detector.confusion([[0.8, 0.2], [0.0, 1.0]], dt=0.1)
        >>> det.jump[0, 1].tolist()
        [[0.0, 1.0], [0.0, 1.0]]
        """
        Psi = real_array(matrix, "matrix")
        if Psi.ndim != 2 or 0 in Psi.shape:
            raise ValueError(f"matrix must be an (N, M) array, got shape {Psi.shape}")
        Psi = _stochastic(Psi, "matrix", Psi.shape)
        N, M = Psi.shape
        nu = check_positive(refresh_rate, "refresh_rate", allow_zero=True)
        jump = np.broadcast_to(Psi[None, :, None, :], (N, N, M, M)).copy()
        rates = None
        if not _discrete(dt):
            jump[np.arange(N), np.arange(N)] = np.eye(M)
            rates = nu * (Psi[:, None, :] - np.eye(M)[None])
        elif nu:
            raise ValueError("refresh_rate applies in continuous time only")
        return cls(jump, Psi, rates, dt=dt, output_names=output_names)

    @classmethod
    def perfect(cls, nmodes: int, *, dt: float | bool = 0) -> Detector:
        """A detector whose output is the mode (``l = i``): the mode-dependent case.

        Examples
        --------
        >>> import mjls
        >>> mjls.Detector.perfect(2).joint([[-1, 1], [2, -2]]).modes
        array([0, 1])
        """
        return cls.confusion(np.eye(_count(nmodes)), dt=dt)

    @classmethod
    def mode_independent(cls, nmodes: int, *, dt: float | bool = 0) -> Detector:
        """No detector: one output (``M = 1``), hence one gain for every mode.

        Examples
        --------
        >>> import mjls
        >>> mjls.Detector.mode_independent(3).noutputs
        1
        """
        return cls.confusion(np.ones((_count(nmodes), 1)), dt=dt, output_names=["any"])

    @classmethod
    def symmetric(cls, nmodes: int, error: float, refresh_rate: float = 0.0, *,
                  dt: float | bool = 0) -> Detector:
        r"""A detector that is wrong with probability ``error``, every wrong output alike.

        The confusion matrix is :math:`(1-\epsilon) I + \epsilon/(N-1)` off the diagonal
        (see :meth:`confusion` for ``refresh_rate``).  At ``error = (N-1)/N`` every row is
        uniform: the output carries no information on the mode.

        Examples
        --------
        >>> import mjls
        >>> mjls.Detector.symmetric(2, 0.5).initial.tolist()
        [[0.5, 0.5], [0.5, 0.5]]
        """
        N = _count(nmodes)
        eps = check_positive(error, "error", allow_zero=True)
        if eps > 1 or (N == 1 and eps > 0):
            raise ValueError(f"error must lie in [0, 1] (0 for one mode), got {error!r}")
        Psi = np.full((N, N), eps / max(N - 1, 1))
        np.fill_diagonal(Psi, 1 - eps)
        return cls.confusion(Psi, refresh_rate, dt=dt)

    @classmethod
    def lagging(cls, nmodes: int, mean_delay: float, *, dt: float | bool = 0) -> Detector:
        r"""A detector that shows the mode, but only after a random delay of given mean.

        Continuous time: after each mode jump the output keeps the old mode for an
        exponential time of mean ``mean_delay``, then shows the new one (if the mode
        jumps again first, it catches up with the latest).  Discrete time: it catches up at
        each step with probability :math:`a = 1/(1 + d)`, :math:`d` = ``mean_delay / dt``
        steps (``dt = True``: steps), so the delay is geometric on 0, 1, ... with mean
        :math:`d`.  At the start the output is right.

        Examples
        --------
        >>> import mjls
        >>> mjls.Detector.lagging(2, 0.5).rates[1].tolist()
        [[-2.0, 2.0], [0.0, 0.0]]
        """
        N = _count(nmodes)
        delay = check_positive(mean_delay, "mean_delay")
        eye = np.eye(N)
        if _discrete(dt):
            steps = delay / (1.0 if dt is True else float(dt))
            a = 1.0 / (1.0 + steps)
            jump = np.empty((N, N, N, N))
            for j in range(N):
                jump[:, j] = (1 - a) * eye + a * eye[j][None, :]
            return cls(jump, eye, dt=dt, output_names=[f"flag={k}" for k in range(N)])
        jump = np.broadcast_to(eye, (N, N, N, N)).copy()
        rates = np.zeros((N, N, N))
        for i in range(N):
            rates[i][:, i] = 1.0 / delay
            rates[i] -= np.diag(rates[i].sum(axis=1))
        return cls(jump, eye, rates, dt=dt)

    # -- the joint chain ------------------------------------------------------------------
    def joint(self, generator: Any) -> JointChain:
        """The chain of (mode, output) for a mode chain with this generator (module docstring).

        Parameters
        ----------
        generator : array_like, shape (N, N)
            The mode chain's rate matrix (continuous time) or transition matrix.

        Returns
        -------
        JointChain

        Examples
        --------
        >>> import mjls
        >>> chain = mjls.Detector.perfect(2).joint([[-1, 1], [2, -2]])
        >>> chain.generator
        array([[-1.,  1.],
               [ 2., -2.]])
        """
        sys = MarkovJumpSystem(0.0, 0.0, 0.0, generator, dt=self.dt)
        Q, N, M = sys.generator, self.nmodes, self.noutputs
        if Q.shape != (N, N):
            raise ValueError(f"generator must have shape ({N}, {N}) for this detector, "
                             f"got shape {Q.shape}")
        # full[i, l, j, k]: rate or probability of (i, l) -> (j, k)
        full = Q[:, None, :, None] * np.transpose(self.jump, (0, 2, 1, 3))
        if self.isctime():
            idx = np.arange(N)
            full[idx, :, idx, :] = self.rates
            full = full.reshape(N * M, N * M)
            full -= np.diag(full.sum(axis=1))
        else:
            full = full.reshape(N * M, N * M)
        keep = (self.initial > 0).ravel()
        edges = (full > 0) & ~np.eye(N * M, dtype=bool)
        while True:
            grown = keep | (keep.astype(float) @ edges > 0)
            if np.array_equal(grown, keep):
                break
            keep = grown
        states = np.flatnonzero(keep)
        G = full[np.ix_(states, states)]
        modes, outputs = states // M, states % M
        modes.setflags(write=False)
        outputs.setflags(write=False)
        return JointChain(readonly(G), modes, outputs)

    def joint_distribution(self, generator: Any, mode_distribution: Any) -> np.ndarray:
        """Initial distribution over the joint states from one over the modes.

        Examples
        --------
        >>> import mjls
        >>> mjls.Detector.symmetric(2, 0.2).joint_distribution([[-1, 1], [1, -1]], 1)
        array([0. , 0. , 0.2, 0.8])
        """
        chain = self.joint(generator)
        p = check_distribution(mode_distribution, self.nmodes, "mode_distribution")
        return p[chain.modes] * self.initial[chain.modes, chain.outputs]


def _discrete(dt: Any) -> bool:
    """True for a discrete-time ``dt``; invalid values are refused later by the model."""
    if dt is True:
        return True
    try:
        return not isinstance(dt, (bool, np.bool_, str, bytes)) and float(dt) > 0
    except (TypeError, ValueError):
        return False


def _count(nmodes: Any) -> int:
    if isinstance(nmodes, (bool, np.bool_)) or not isinstance(nmodes, (int, np.integer)) \
            or nmodes < 1:
        raise ValueError(f"nmodes must be a positive integer, got {nmodes!r}")
    return int(nmodes)


def _check_pair(sys: Any, detector: Any) -> tuple[MarkovJumpSystem, Detector]:
    sys = check_system(sys, "sys")
    if not isinstance(detector, Detector):
        raise ValueError(f"detector must be a Detector, got {type(detector).__name__}")
    if detector.nmodes != sys.nmodes:
        raise ValueError(f"detector must have {sys.nmodes} modes (as sys), got "
                         f"{detector.nmodes}")
    if detector.isctime() != sys.isctime():
        raise ValueError("detector and sys must both be continuous-time or both discrete-time")
    return sys, detector


def _output_gains(sys: MarkovJumpSystem, detector: Detector, gains: Any) -> np.ndarray:
    return as_mode_stack(gains, "gains", detector.noutputs, (sys.ninputs, sys.noutputs))


def detector_feedback(sys: MarkovJumpSystem, detector: Detector, gains: Any
                      ) -> MarkovJumpSystem:
    r"""Close the loop ``u = K_l y`` with the detector output ``l``: an MJLS on the joint chain.

    Joint state ``a = (i, l)`` (order: :meth:`Detector.joint`) has the matrices
    ``A_i + B_i K_l C_i``, process noise ``[B_i K_l D_i, G_i]``, disturbance ``E_i`` and
    output ``C_i``, as :meth:`MarkovJumpSystem.feedback` builds them per mode.

    Parameters
    ----------
    sys : MarkovJumpSystem
        The open-loop system (continuous or discrete time, as the detector).
    detector : Detector
        The detector with ``sys.nmodes`` modes.
    gains : array_like
        One (m, p) gain for every output, or a sequence of M of them (``u = +K y``).

    Returns
    -------
    MarkovJumpSystem
        The loop on the joint chain; mode names ``"<mode>|<output>"``; its ``gains``
        attribute holds the gain of each joint state.

    Examples
    --------
    The paper's ACC gains driven by a flag that is wrong 20 % of the time:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])],
    ...     mode_names=["misdetected", "detected"])
    >>> cl = mjls.detector_feedback(sys, mjls.Detector.symmetric(2, 0.2),
    ...                             [[[0, -2.52]], [[-2.61, -1.76]]])
    >>> cl.mode_names[1]
    'misdetected|flag=1'
    >>> bool(mjls.ms_stability(cl).stable)
    True
    """
    sys, detector = _check_pair(sys, detector)
    K = _output_gains(sys, detector, gains)
    chain = detector.joint(sys.generator)
    arrays = sys.stacked
    i, l = chain.modes, chain.outputs
    B, C, Kj = arrays.B[i], arrays.C[i], K[l]
    W = np.concatenate([B @ Kj @ arrays.noise[i], arrays.process_noise[i]], axis=2)
    names = [f"{sys.mode_names[a]}|{detector.output_names[b]}" for a, b in zip(i, l,
                                                                              strict=True)]
    cl = MarkovJumpSystem(
        arrays.A[i] + B @ Kj @ C, arrays.disturbance[i], C, chain.generator,
        process_noise=W, disturbance=arrays.disturbance[i], dt=sys.dt, mode_names=names,
        states=sys.state_labels, inputs=sys.disturbance_labels, outputs=sys.output_labels,
        disturbances=sys.disturbance_labels,
        name=f"{sys.name}-detector-loop" if sys.name else None)
    cl.gains = tuple(readonly(k) for k in Kj)
    return cl


class DetectorGain(Controller):
    r"""Static output feedback ``u_k = K_l y_k`` with the output ``l`` of a simulated detector.

    For :func:`mjls.simulate` with the open-loop system: at each sample the controller
    receives the true modes, moves its detector accordingly and applies the gain of the
    detector's output.  Discrete time: ``l_k`` is drawn from ``jump[r_{k-1}, r_k,
    l_{k-1}]``, which is exactly the joint chain.  Continuous time: when the sampled mode
    has changed the output moves by ``jump``, then by ``expm(rates[i] h)`` over the period;
    mode jumps between samples are seen only at the next sample, an :math:`O(h)`
    approximation of the joint chain.

    Parameters
    ----------
    detector : Detector
    gains : array_like
        One (m, p) gain per detector output.
    sample_period : float
        Sample period ``h``.

    Attributes
    ----------
    outputs : ndarray of int or None
        The detector output of each path at the last sample.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> ctrl = mjls.DetectorGain(mjls.Detector.perfect(2), [[[1.0]], [[2.0]]], 0.1)
    >>> ctrl.reset(2, np.random.default_rng(0))
    >>> ctrl(0.0, np.ones((2, 1)), np.array([0, 1]))
    array([[1.],
           [2.]])
    """

    def __init__(self, detector: Detector, gains: Any, sample_period: float) -> None:
        super().__init__(sample_period)
        if not isinstance(detector, Detector):
            raise ValueError(f"detector must be a Detector, got {type(detector).__name__}")
        self.detector = detector
        self.gains = as_mode_stack(gains, "gains", detector.noutputs)
        self._jump_cum = cumulative(np.asarray(detector.jump))
        self._initial_cum = cumulative(np.asarray(detector.initial))
        if detector.isctime():
            step = np.stack([scipy.linalg.expm(R * self.sample_period)
                             for R in detector.rates])
            self._step_cum = cumulative(np.clip(step, 0.0, None))
        self.outputs: np.ndarray | None = None

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """Check modes, time domain and gain shapes against ``sys``."""
        _check_pair(sys, self.detector)
        _output_gains(sys, self.detector, list(self.gains))

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """Forget the detector state; draw its randomness from ``rng``."""
        self._rng, self.outputs, self._modes = rng, None, None

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``K_l y`` for every path, after moving the detector to the current modes."""
        mode = np.asarray(mode)
        u = self._rng.random(mode.shape[0])
        if self.outputs is None:
            l = categorical(self._initial_cum[mode], u)
        else:
            l = self.outputs
            moved = mode != self._modes if self.detector.isctime() else np.ones_like(
                mode, dtype=bool)
            if moved.any():
                l = l.copy()
                l[moved] = categorical(
                    self._jump_cum[self._modes[moved], mode[moved], l[moved]], u[moved])
            if self.detector.isctime():
                l = categorical(self._step_cum[mode, l], self._rng.random(mode.shape[0]))
        self.outputs, self._modes = l, mode
        return np.einsum("pij,pj->pi", self.gains[l], y)


# -- synthesis on the joint chain -----------------------------------------------------------
@dataclass(frozen=True, repr=False)
class DetectorSynthesisResult:
    r"""Verified gains, one per detector output, from the joint-chain LMIs.

    Attributes
    ----------
    method : str
        ``'SSC'`` (Proposition 2) or ``'PGC'`` (Proposition 3).
    gains : list of ndarray
        :math:`K_\ell = F_\ell Y_\ell^{-1}`, one (m, p) gain per output, ``u = K_l y``.
    S, P : list of ndarray
        :math:`S_a` and :math:`P_a = S_a^{-1}` per joint state.
    Y, F : list of ndarray
        The shared gain variables, one per output.
    gamma4 : float or None
        PGC: :math:`\max_a \|B_i F_\ell D_i\|_F` at the optimum.
    bound : float or None
        PGC: the paper's figure (eq. 41) :math:`\alpha_1 \bar\gamma_3^3\gamma_4/\bar\gamma_1`.
    proven_bound : float
        :math:`c_1 / (\rho \min_a \lambda_{\min}(P_a))` on the joint chain.
    decay_rate : float
        :math:`\rho`, the verified rate: :math:`\mathcal{Q}_a \le -\rho P_a` for every
        joint state.
    exact : float
        Exact stationary :math:`E|x|^2` of the joint loop.
    abscissa : float
        Exact mean-square abscissa of the joint loop (< 0).
    closed_loop : MarkovJumpSystem
        :func:`detector_feedback` of the gains.
    chain : JointChain
    detector : Detector
    status, solver : str
    solve_time : float

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(1.0, 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.detector_ssc_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), res.abscissa < 0
    (1, True)
    """

    method: str
    gains: list
    S: list
    P: list
    Y: list
    F: list
    gamma4: float | None
    bound: float | None
    proven_bound: float
    decay_rate: float
    exact: float
    abscissa: float
    closed_loop: MarkovJumpSystem
    chain: JointChain
    detector: Detector
    status: str
    solver: str
    solve_time: float

    def __repr__(self) -> str:
        lines = [f"Detector-based {self.method} synthesis: verified, solver {self.solver} "
                 f"status {self.status}, {self.solve_time:.3g} s"]
        for k, K in enumerate(self.gains):
            lines.append(f"  K[{k}] ({self.detector.output_names[k]!r}) = "
                         + np.array2string(K, precision=4).replace("\n", "\n    "))
        lines += [f"  {k}: {v}" for k, v in self._rows()]
        return "\n".join(lines)

    def _rows(self) -> list[tuple[str, str]]:
        rows = [] if self.gamma4 is None else [("gamma4*", f"{self.gamma4:.4g}"),
                                               ("bound, paper eq. 41", f"{self.bound:.4g}")]
        return [*rows, ("proven bound", f"{self.proven_bound:.4g}"),
                ("exact stationary E|x|^2", f"{self.exact:.4g}"),
                ("decay rate rho of E[V]", f"{self.decay_rate:.4g}"),
                ("exact MS abscissa (joint chain)", f"{self.abscissa:.4g}")]

    def _repr_html_(self) -> str:
        cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                        for k, v in self._rows())
        gains = "".join(
            f"<tr><td>K<sub>{k}</sub> ({html.escape(self.detector.output_names[k])})</td>"
            f"<td>{html.escape(np.array2string(K, precision=4))}</td></tr>"
            for k, K in enumerate(self.gains))
        return (f"<div><p><b>Detector-based {self.method} synthesis</b> (verified, "
                f"{html.escape(self.solver)})</p><table>{gains}{cells}</table></div>")


class _JointLMI:
    """Propositions 2 / 3 on the joint chain with F_l, Y_l (and V_l) shared by output l."""

    def __init__(self, cp, sys: MarkovJumpSystem, chain: JointChain, M: int,
                 design: tuple[float, float, float] | None, margin: float,
                 dilation: float | None) -> None:
        arrays = sys.stacked
        K, n, m, p = len(chain.modes), sys.nstates, sys.ninputs, sys.noutputs
        dilated = dilation is not None
        self.S = [cp.Variable((n, n), symmetric=True, name=f"S{a}") for a in range(K)]
        self.Y = [cp.Variable((p, p), symmetric=not dilated, name=f"Y{k}") for k in range(M)]
        self.F = [cp.Variable((m, p), name=f"F{k}") for k in range(M)]
        self.V = [cp.Variable((n, n), name=f"V{k}") for k in range(M)] if dilated else None
        rate, lower = (0.0, 1.0) if design is None else (design[0], 1.0 / design[2])
        eye_n, eye_p = np.eye(n), np.eye(p)
        cons, bounded = [], set()
        for a, (i, k) in enumerate(zip(chain.modes, chain.outputs, strict=True)):
            C = arrays.C[i]
            shaped = self.V[k] if dilated else self.S[a]
            cons += [self.S[a] >> lower * eye_n, C @ shaped == self.Y[k] @ C]
            # as in mjls.lmi: Y_l needs its own bound only where some C_i of its cluster is
            # rank deficient (otherwise C_i S = Y C_i already bounds it)
            if k not in bounded and any(np.linalg.matrix_rank(arrays.C[j]) < p
                                        for j in chain.modes[chain.outputs == k]):
                bounded.add(k)
                Yk = self.Y[k] if not dilated else (self.Y[k] + self.Y[k].T) / 2
                cons.append(Yk >> lower * eye_p)
        for a in range(K):
            block = _block(cp.bmat, self.S, self.F, self.V, sys, chain, a, rate, dilation)
            cons.append(_sym_expr(block, dilated) << -margin * lower * np.eye(block.shape[0]))
        if design is None:
            t = cp.Variable(name="t")
            cons += [S << t * eye_n for S in self.S]
            cons += [cp.norm(F, "fro") <= t for F in self.F]
            cons += [cp.norm(V, "fro") <= t for V in self.V or ()]
            objective = t
        else:
            self.gamma4 = cp.Variable(nonneg=True, name="gamma4")
            cons += [S << (1.0 / design[1]) * eye_n for S in self.S]
            if arrays.noise.shape[2]:
                cons += [cp.norm(arrays.B[i] @ self.F[k] @ arrays.noise[i], "fro")
                         <= self.gamma4 for i, k in zip(chain.modes, chain.outputs,
                                                        strict=True)]
            objective = self.gamma4
        self.problem = cp.Problem(cp.Minimize(objective), cons)


def _sym_expr(block, dilated: bool):
    # the dilated block is symmetric by construction but built from non-symmetric
    # variables; cvxpy needs the symmetry stated
    return (block + block.T) / 2 if dilated else block


def _block(bmat, S, F, V, sys: MarkovJumpSystem, chain: JointChain, a: int, rate,
           dilation: float | None):
    """The eq. 24 / eq. 30 block of joint state a with the output's shared F (numpy or cvxpy).

    With ``dilation`` = eps > 0 the product A_cl S is replaced by A_cl V with a slack V
    shared by the output (module docstring of the dilated form).
    """
    arrays, G = sys.stacked, chain.generator
    i, k = chain.modes[a], chain.outputs[a]
    A, B, C = arrays.A[i], arrays.B[i], arrays.C[i]
    H = A @ (S[a] if V is None else V[k]) + B @ F[k] @ C
    Delta = H + H.T + (G[a, a] + rate) * S[a]
    others = [b for b in range(len(S)) if b != a and G[a, b] > 0]
    zero = np.zeros(A.shape)
    if V is None:
        head, lead = [Delta], []
    else:
        cross = S[a] - V[k].T + dilation * H
        head, lead = [Delta, cross], [[cross.T, -dilation * (V[k] + V[k].T)]
                                      + [zero] * len(others)]
    if not others and V is None:
        return Delta
    pad = [zero] * (len(head) - 1)
    rows = [head + [math.sqrt(G[a, b]) * S[a] for b in others], *lead]
    for c, b in enumerate(others):
        rows.append([math.sqrt(G[a, b]) * S[a], *pad]
                    + [-S[b] if d == c else zero for d in range(len(others))])
    return bmat(rows)


def _synthesise(sys: Any, detector: Any, design: tuple[float, float, float] | None,
                margin: float, dilation: float | None, solver: str | None,
                solver_options: dict | None, caller: str) -> DetectorSynthesisResult:
    cp = require_cvxpy(caller)
    sys, detector = _check_pair(sys, detector)
    if not sys.isctime():
        raise ValueError(f"sys must be a continuous-time system (dt = 0), got dt = {sys.dt!r}")
    margin = check_positive(margin, "margin")
    if dilation is not None:
        dilation = check_positive(dilation, "dilation")
    solver = resolve_solver(cp, solver)
    chain = detector.joint(sys.generator)
    method = "SSC" if design is None else "PGC"
    what = f"detector-based {method} synthesis"
    lmi = _JointLMI(cp, sys, chain, detector.noutputs, design, margin, dilation)
    status, elapsed = solve(lmi.problem, solver, solver_options, what, cp)
    require_optimal(status, what, solver)
    if any(v.value is None for v in (*lmi.S, *lmi.Y, *lmi.F, *(lmi.V or ()))):
        raise InfeasibleError(f"{what}: the solver returned no values", status=status)
    S = np.stack([sym(v.value) for v in lmi.S])
    Y = np.stack([v.value if dilation else sym(v.value) for v in lmi.Y])
    F = np.stack([v.value for v in lmi.F])
    V = None if dilation is None else np.stack([v.value for v in lmi.V])
    checks = Checks()
    _check_variables(checks, sys, chain, S, Y, F, V, design, dilation)
    checks.raise_if_failed(what, status)
    gains = np.stack([np.linalg.solve(Yk.T, Fk.T).T for Yk, Fk in zip(Y, F, strict=True)])
    cl = detector_feedback(sys, detector, gains)
    P = sym(np.linalg.inv(S))
    rho = _check_lyapunov(checks, cl, P)
    if design is not None:
        checks.require("decay rate >= gamma1_bar", rho - design[0] * (1 - FEAS_RTOL))
    verdict = ms_stability(cl)
    checks.require("exact mean-square test on the joint chain (abscissa < 0)",
                   -verdict.abscissa)
    checks.raise_if_failed(what, status)
    W = cl.stacked.process_noise
    c1 = max(float(np.trace(W[a].T @ P[a] @ W[a])) for a in range(len(P)))
    gamma2 = min(float(np.linalg.eigvalsh(Pa)[0]) for Pa in P)
    if design is not None:
        rho = min(rho, design[0])
        arrays = sys.stacked
        gamma4 = float(max((np.linalg.norm(arrays.B[i] @ F[k] @ arrays.noise[i])
                            for i, k in zip(chain.modes, chain.outputs, strict=True)),
                           default=0.0))
        bound = (design[2] / design[1]) * design[2] ** 3 * gamma4 / design[0]
    else:
        gamma4 = bound = None
    return DetectorSynthesisResult(
        method=method, gains=[readonly(K) for K in gains], S=[readonly(M) for M in S],
        P=[readonly(M) for M in P], Y=[readonly(M) for M in Y], F=[readonly(M) for M in F],
        gamma4=gamma4, bound=bound, proven_bound=c1 / (rho * gamma2), decay_rate=rho,
        exact=float(np.trace(steady_state_moment(cl))), abscissa=verdict.abscissa,
        closed_loop=cl, chain=chain, detector=detector, status=status, solver=solver,
        solve_time=elapsed)


def _check_variables(checks: Checks, sys: MarkovJumpSystem, chain: JointChain,
                     S: np.ndarray, Y: np.ndarray, F: np.ndarray, V: np.ndarray | None,
                     design: tuple[float, float, float] | None,
                     dilation: float | None) -> None:
    C = sys.stacked.C
    for k, Yk in enumerate(Y):
        if V is None:
            checks.require(f"Y[{k}] > 0", *definite_slack(Yk, negative=False))
        else:
            sv = np.linalg.svd(Yk, compute_uv=False)
            checks.require(f"Y[{k}] invertible", sv[-1] - EIG_RTOL * sv[0])
    rate = 0.0 if design is None else design[0]
    for a, (i, k) in enumerate(zip(chain.modes, chain.outputs, strict=True)):
        checks.require(f"S[{a}] > 0", *definite_slack(S[a], negative=False))
        shaped = S[a] if V is None else V[k]
        residual = np.linalg.norm(C[i] @ shaped - Y[k] @ C[i])
        size = np.linalg.norm(C[i]) * (np.linalg.norm(shaped) + np.linalg.norm(Y[k]))
        checks.require(f"C[{i}] S[{a}] = Y[{k}] C[{i}]",
                       STRUCT_RTOL - (residual / size if size > 0 else 0.0))
        slack, tol = definite_slack(_block(np.block, S, F, V, sys, chain, a, rate, dilation),
                                    negative=True)
        if design is None:
            checks.require(f"LMI block of joint state {a} < 0", slack, tol)
        else:
            eig = np.linalg.eigvalsh(S[a])
            checks.require(f"lambda_min(S[{a}]) >= 1/gamma3_bar",
                           eig[0] - (1 - FEAS_RTOL) / design[2])
            checks.require(f"lambda_max(S[{a}]) <= 1/gamma2_bar",
                           (1 + FEAS_RTOL) / design[1] - eig[-1])
            checks.require(f"LMI block of joint state {a} <= 0", slack,
                           -FEAS_RTOL * tol / EIG_RTOL)


def _check_lyapunov(checks: Checks, cl: MarkovJumpSystem, P: np.ndarray) -> float:
    """Check Q_a = Acl^T P_a + P_a Acl + sum_b g_ab P_b < 0; return the rate rho."""
    A, G = cl.stacked.A, cl.generator
    rho = np.inf
    for a in range(len(P)):
        Qa = A[a].T @ P[a] + P[a] @ A[a] + np.tensordot(G[a], P, axes=1)
        checks.require(f"coupled Lyapunov inequality of joint state {a} < 0",
                       *definite_slack(Qa, negative=True))
        rho = min(rho, float(scipy.linalg.eigh(-sym(Qa), P[a], eigvals_only=True)[0]))
    return rho


def detector_ssc_synthesis(sys: MarkovJumpSystem, detector: Detector, *,
                           solver: str | None = None, margin: float = SSC_MARGIN,
                           dilation: float | None = None,
                           solver_options: dict | None = None) -> DetectorSynthesisResult:
    r"""Stabilising gains indexed by the detector output (Proposition 2 on the joint chain).

    The LMIs of eq. 24 for every joint state :math:`a = (i, \ell)` with the generator of
    the joint chain, :math:`S_a \ge I`, the shared :math:`F_\ell, Y_\ell` and
    :math:`C_i S_a = Y_\ell C_i` (module docstring), minimising
    :math:`\max(\lambda_{\max}(S_a), \|F_\ell\|_F)` as :func:`mjls.ssc_synthesis` does.  A
    sufficient condition; the gains are verified on the joint loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system.
    detector : Detector
        Continuous-time detector with ``sys.nmodes`` modes.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Strictness margin of the LMI blocks relative to :math:`S_a \ge I` (default 1e-3).
    solver_options : dict, optional
        Keyword arguments of ``cvxpy.Problem.solve``.

    Returns
    -------
    DetectorSynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If the LMIs are infeasible, the solver's status is not optimal or the verification
        fails.
    ValueError
        On bad arguments or a discrete-time system.

    Examples
    --------
    One gain for two unstable modes (no flag); with the ACC's measurement structure the
    same problem is infeasible (see the user guide):

    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem([[[1.0]], [[2.0]]], 1.0, 1.0, [[-1, 1], [1, -1]], noise=0.1)
    >>> res = mjls.detector_ssc_synthesis(sys, mjls.Detector.mode_independent(2))
    >>> len(res.gains), bool(res.abscissa < 0), bool(res.gains[0][0, 0] < -2)
    (1, True, True)
    """
    return _synthesise(sys, detector, None, margin, dilation, solver, solver_options,
                       "detector_ssc_synthesis")


def detector_pgc_synthesis(sys: MarkovJumpSystem, detector: Detector, gamma1: float,
                           gamma2: float, gamma3: float, *, solver: str | None = None,
                           margin: float = PGC_MARGIN, dilation: float | None = None,
                           solver_options: dict | None = None) -> DetectorSynthesisResult:
    r"""Performance guaranteed gains indexed by the detector output (problem 39, joint chain).

    Minimises :math:`\gamma_4` subject to :math:`\|B_i F_\ell D_i\|_F \le \gamma_4` for
    every joint state :math:`(i, \ell)`, the eq. 30 LMIs (decay rate
    :math:`\bar\gamma_1`) of the joint chain, :math:`C_i S_{(i,\ell)} = Y_\ell C_i` and
    :math:`\bar\gamma_3^{-1} I \le S_a \le \bar\gamma_2^{-1} I`, exactly as
    :func:`mjls.pgc_synthesis` does per mode; with a perfect detector the two problems
    coincide.  A sufficient condition; the gains are verified on the joint loop.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time open-loop system with measurement noise.
    detector : Detector
        Continuous-time detector with ``sys.nmodes`` modes.
    gamma1, gamma2, gamma3 : float
        The design values :math:`\bar\gamma_1 > 0`, :math:`0 < \bar\gamma_2 \le
        \bar\gamma_3` of Proposition 3.
    solver : str, optional
        An installed cvxpy SDP solver (default ``'CLARABEL'``).
    margin : float
        Margin of the LMI blocks relative to :math:`1/\bar\gamma_3` (default 1e-6).
    solver_options : dict, optional
        Keyword arguments of ``cvxpy.Problem.solve``.

    Returns
    -------
    DetectorSynthesisResult

    Raises
    ------
    mjls.InfeasibleError
        If problem 39 on the joint chain is infeasible, not solved to optimality or fails
        verification.
    ValueError
        On bad arguments (including ``gamma3 < gamma2``) or a discrete-time system.

    Examples
    --------
    A perfect flag gives back the paper's ACC gains:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> res = mjls.detector_pgc_synthesis(sys, mjls.Detector.perfect(2), 0.8, 0.1, 1.0)
    >>> [K.round(2) + 0.0 for K in res.gains]
    [array([[ 0.  , -2.52]]), array([[-2.61, -1.76]])]
    """
    g1 = check_positive(gamma1, "gamma1")
    g2 = check_positive(gamma2, "gamma2")
    g3 = check_positive(gamma3, "gamma3")
    if g3 < g2:
        raise ValueError(f"gamma3 must be >= gamma2, got gamma2 = {g2:g}, gamma3 = {g3:g}")
    return _synthesise(sys, detector, (g1, g2, g3), margin, dilation, solver, solver_options,
                       "detector_pgc_synthesis")
