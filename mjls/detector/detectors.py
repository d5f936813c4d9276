"""Detector models: what the controller sees of the mode, and the joint chain of both."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from .._linalg import readonly
from .._validation import (
    as_mode_stack,
    check_distribution,
    check_int,
    check_labels,
    check_positive,
    real_array,
)
from ..model import MarkovJumpSystem

#: Tolerance on the probabilities of ``jump`` and ``initial`` (rows sum to 1).
PROBABILITY_ATOL = 1e-9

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
        N, M = self._store_jump(jump)
        self.initial = readonly(_stochastic(initial, "initial", (N, M)))
        if self.isctime():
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

    nmodes = property(lambda self: self.initial.shape[0], doc="Number of modes N.")
    noutputs = property(lambda self: self.initial.shape[1], doc="Number of outputs M.")

    # -- storage of jump ------------------------------------------------------------------
    def _store_jump(self, jump: Any) -> tuple[int, int]:
        """Check and keep ``jump`` (dense, or by target mode); return ``(N, M)``."""
        if isinstance(jump, _ByTarget):
            N, M = jump.kernel.shape[:2]
            self._kernel = readonly(_stochastic(jump.kernel, "jump", (N, M, M)))
            self._jump = None
            return N, M
        arr = real_array(jump, "jump")
        if arr.ndim != 4 or arr.shape[0] != arr.shape[1] or arr.shape[2] != arr.shape[3] \
                or 0 in arr.shape:
            raise ValueError(f"jump must have shape (N, N, M, M) with N, M >= 1, "
                             f"got shape {arr.shape}")
        N, M = arr.shape[0], arr.shape[2]
        self._jump = readonly(_stochastic(arr, "jump", (N, N, M, M)))
        self._kernel = None
        if self.isctime():
            for i in range(N):
                if not np.array_equal(self._jump[i, i], np.eye(M)):
                    raise ValueError(
                        f"jump[{i}, {i}] must be the identity in continuous time (the output "
                        "moves without a mode jump through rates)")
        return N, M

    @property
    def jump(self) -> np.ndarray:
        """``jump[i, j, l, k]``, shape (N, N, M, M), read-only.

        The constructors keep only ``jump[:, j]``, which does not depend on ``i``
        (N M^2 numbers); the full array is assembled here, when asked for.
        """
        if self._jump is not None:
            return self._jump
        N, M = self.nmodes, self.noutputs
        full = np.broadcast_to(self._kernel[None], (N, N, M, M))
        if self.isctime():
            full = full.copy()
            full[np.arange(N), np.arange(N)] = np.eye(M)
        return readonly(full)

    def _rows(self, Q: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Rows of the joint chain (module docstring) from the joint states ``i M + l``."""
        N, M = self.nmodes, self.noutputs
        i, l = np.divmod(states, M)
        moves = (np.swapaxes(self._kernel[:, l, :], 0, 1) if self._jump is None
                 else self._jump[i, :, l, :])             # (K, N, M): jump[i, :, l, :]
        rows = Q[i][:, :, None] * moves
        if self.isctime():
            ends = np.arange(states.size)
            rows[ends, i] = self.rates[i, l]
            rows = rows.reshape(states.size, N * M)
            rows[ends, states] -= rows.sum(axis=1)
            return rows
        return rows.reshape(states.size, N * M)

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
        rates = None
        if not _discrete(dt):
            rates = nu * (Psi[:, None, :] - np.eye(M)[None])
        elif nu:
            raise ValueError("refresh_rate applies in continuous time only")
        kernel = np.broadcast_to(Psi[:, None, :], (N, M, M))
        return cls(_ByTarget(kernel), Psi, rates, dt=dt, output_names=output_names)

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
            kernel = (1 - a) * eye[None] + a * eye[:, None, :]
            return cls(_ByTarget(kernel), eye, dt=dt,
                       output_names=[f"flag={k}" for k in range(N)])
        rates = np.zeros((N, N, N))
        for i in range(N):
            rates[i][:, i] = 1.0 / delay
            rates[i] -= np.diag(rates[i].sum(axis=1))
        return cls(_ByTarget(np.broadcast_to(eye, (N, N, N))), eye, rates, dt=dt)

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
        # Only the pairs reachable from the start are built, a generation at a time, so
        # the memory is that of the chain returned (a perfect detector: N states, not N M).
        keep = (self.initial > 0).ravel()
        frontier = np.flatnonzero(keep)
        found, rows = [], []
        while frontier.size:
            block = self._rows(Q, frontier)
            found.append(frontier)
            rows.append(block)
            reached = (block > 0).any(axis=0) & ~keep
            keep |= reached
            frontier = np.flatnonzero(reached)
        found_all = np.concatenate(found)
        order = np.argsort(found_all)
        states = found_all[order]
        G = np.concatenate(rows)[order][:, states]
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


class _ByTarget(NamedTuple):
    """``jump`` of a detector whose output moves by ``kernel[j]`` on a jump into mode ``j``,
    whatever the mode left (``jump[i, j] = kernel[j]``, ``i != j`` in continuous time)."""

    kernel: np.ndarray


def _discrete(dt: Any) -> bool:
    """True for a discrete-time ``dt``; invalid values are refused later by the model."""
    if dt is True:
        return True
    try:
        return not isinstance(dt, (bool, np.bool_, str, bytes)) and float(dt) > 0
    except (TypeError, ValueError):
        return False


def _count(nmodes: Any) -> int:
    return check_int(nmodes, "nmodes")
