r"""Monte Carlo simulation of Markov jump linear systems, exact at the sample times.

What is sampled
---------------
In continuous time the mode :math:`r(t)` is a Markov chain with generator :math:`Q`.  It is
sampled exactly: in mode :math:`i` the chain stays for an exponential time of rate
:math:`q_i = -q_{ii}` and then jumps to :math:`j \ne i` with probability
:math:`q_{ij} / q_i` (the jump chain; Norris, *Markov Chains*, 1997, section 2.6).  Between
two jumps the state obeys a linear SDE with constant coefficients,

.. math::

    dx = (A_i x + B_i u + E_i d)\,dt + G_i\,dw ,

whose solution over a time :math:`s` with :math:`u, d` held constant is Gaussian,

.. math::

    x(s) = e^{A_i s} x(0) + \int_0^s e^{A_i r}\,dr\,(B_i u + E_i d) + v, \qquad
    v \sim N\Big(0, \Sigma_i(s)\Big), \quad
    \Sigma_i(s) = \int_0^s e^{A_i r} G_i G_i^T e^{A_i^T r}\,dr .

All three terms come out of one matrix exponential (Van Loan, *Computing integrals
involving the matrix exponential*, IEEE TAC 23(3), 1978): the exponential of
:math:`s\,[[A_i, G_i G_i^T, [B_i\ E_i]], [0, -A_i^T, 0], [0, 0, 0]]` holds
:math:`e^{A_i s}` and the input integral in its first block row, and :math:`\Sigma_i(s)` is
its (1, 2) block times :math:`e^{A_i^T s}`.  Defective :math:`A_i` and singular
:math:`\Sigma_i` need no special care: the covariance is factored by a symmetric eigenvalue
decomposition with round-off negatives clipped to zero, not by a Cholesky factorisation.
So the statistics at the requested times carry no discretisation error at all: only
Monte Carlo error.

Steps without a jump (most of them) reuse per-mode operators computed once per step
length.  A step in which a path's chain jumps is cut at the jump times; the exact flows of
the pieces compose into one affine map plus one Gaussian term whose covariance accumulates
those of the pieces, so every step of every path uses one normal draw.  The exponentials of
the pieces, of random lengths, are products of tabulated exponentials over the base-16
digits of the lengths (the semigroup property) rather than one ``expm`` call each.

The measurement and the controller
----------------------------------
With a :class:`Controller` the open-loop system is simulated under sampled-data control:
at each sample time :math:`t_k` the controller sees, for all paths at once,

.. math::

    y_k = C_{r(t_k)} x(t_k) + D_{r(t_k)}\,\xi_k / \sqrt{h}, \qquad \xi_k \sim N(0, I),

and the mode flags :math:`r(t_k)`; its output :math:`u_k` is held over
:math:`[t_k, t_k + h)` (zero-order hold).  The :math:`1/\sqrt{h}` is the paper's white-noise
measurement (:math:`y\,dt = C x\,dt + D\,dw`) averaged over one sample period: the
average of white noise of intensity :math:`D D^T` over a window of length :math:`h` has
covariance :math:`D D^T / h` (theory notes, section 6).  With ``u = K y`` this loop tends
to the closed loop :meth:`MarkovJumpSystem.feedback` as :math:`h \to 0`.  The option
``measurement="sampled"`` instead draws :math:`D_i \xi_k` (a sensor with unit-variance
samples), a much quieter model that the paper does not use.

Discrete time (``dt > 0``) runs the recursion
:math:`x_{k+1} = A_i x_k + B_i u_k + E_i d_k + G_i w_k`, :math:`r_{k+1} \sim P_{r_k, \cdot}`,
with :math:`y_k = C_i x_k + D_i w'_k` (both measurement options coincide there).

Reproducibility and scale-out
-----------------------------
Paths are grouped in blocks of :data:`PATHS_PER_STREAM`; block ``b`` draws from its own
streams, children of one :class:`numpy.random.SeedSequence` with spawn keys ``(0, b, s)``
(numpy's scheme for independent parallel streams).  Normal draws are made for
:data:`STEPS_PER_DRAW` grid steps at a time and the chain's holding times and destinations
for :data:`JUMPS_PER_DRAW` jumps at a time, both per block.  A block therefore sees the same
numbers whichever chunk or worker simulates it, and results are bit-for-bit identical
whatever ``chunk_size`` and ``executor``.  Chunks go to any :class:`concurrent.futures.Executor`,
for example a :class:`~concurrent.futures.ProcessPoolExecutor` or the executor of a
``dask.distributed`` client (``client.get_executor()``).  For process-based executors
everything a chunk needs is pickled: controllers and event predicates must be picklable
(module-level functions or classes, not lambdas or closures).  A callable disturbance is
evaluated on the time grid before dispatch and need not be picklable.
"""

from __future__ import annotations

import abc
import copy
from collections.abc import Callable, Mapping
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ._linalg import psd_factor
from ._validation import (
    as_mode_stack,
    as_vector,
    check_distribution,
    check_positive,
    check_timepts,
    disturbance_function,
)
from .model import MarkovJumpSystem
from .moments import _check_system

if TYPE_CHECKING:
    import control
    from matplotlib.axes import Axes

__all__ = ["Controller", "SimulationResult", "StaticGain", "simulate"]

#: Paths per block of random streams.  Results do not depend on chunking because every block
#: draws from its own streams; changing this constant changes the random numbers.
PATHS_PER_STREAM = 100

#: Grid steps per batch of pre-drawn random numbers (bounds memory; part of the stream layout).
STEPS_PER_DRAW = 64

#: Jump destinations and holding times drawn per path at a time (part of the stream layout).
JUMPS_PER_DRAW = 16

#: Default number of paths per chunk (bounds the working memory of one chunk).
DEFAULT_CHUNK_PATHS = 10_000

#: With an executor and no ``chunk_size``, the paths are split into about this many chunks.
EXECUTOR_CHUNKS = 16

#: Relative tolerance for the spacing of ``timepts`` against a controller's sample period.
SPACING_RTOL = 1e-9

_MEASUREMENTS = ("white", "sampled")


# -- controllers -------------------------------------------------------------------------------
class Controller(abc.ABC):
    """Base class for controllers in the Monte Carlo loop, vectorised over paths.

    A controller is called once per sample time with the measurements and mode flags of all
    paths and returns the inputs of all paths, held constant until the next sample
    (zero-order hold).  It may keep per-path internal state (filters, integrators), which it
    allocates in :meth:`reset`.  :func:`simulate` works on a private deep copy per chunk of
    paths, so the object passed in is never modified.

    Parameters
    ----------
    sample_period : float
        The period ``h`` at which the controller samples; the ``timepts`` of
        :func:`simulate` must be uniformly spaced by ``h``.

    Notes
    -----
    Subclasses implement :meth:`__call__` and, if they keep state, :meth:`reset`.  They may
    override :meth:`check_system` to validate their dimensions before a simulation starts.
    For process-based executors they must be picklable (defined at module level).  The
    generator given to :meth:`reset` is tied to the chunk: a controller that draws random
    numbers gives results reproducible for a fixed ``chunk_size``; deterministic controllers
    give results independent of the chunking.

    Examples
    --------
    A proportional controller on the first measured signal:

    >>> import numpy as np, mjls
    >>> class Proportional(mjls.Controller):
    ...     def __init__(self, gain, sample_period):
    ...         super().__init__(sample_period)
    ...         self.gain = gain
    ...     def __call__(self, t, y, mode):
    ...         return self.gain * y[:, :1]
    >>> ctrl = Proportional(-2.0, 0.1)
    >>> ctrl(0.0, np.ones((3, 2)), np.zeros(3, dtype=int))[:, 0]
    array([-2., -2., -2.])
    """

    sample_period: float

    def __init__(self, sample_period: float) -> None:
        self.sample_period = check_positive(sample_period, "sample_period")

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:  # noqa: B027
        """Allocate per-path internal state for ``n_paths`` paths (default: nothing).

        Called once per chunk, on a private deep copy, before the first sample.
        """

    def check_system(self, sys: MarkovJumpSystem) -> None:  # noqa: B027
        """Raise ``ValueError`` if the controller does not fit ``sys`` (default: accept)."""

    @abc.abstractmethod
    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """Inputs ``u`` (n_paths, m) from measurements ``y`` (n_paths, p) and modes (n_paths,)."""


class StaticGain(Controller):
    """Mode-dependent static output feedback ``u_k = K_{r_k} y_k`` under zero-order hold.

    Parameters
    ----------
    gains : array_like
        One (m, p) gain for every mode or a sequence of N gains (sign convention
        ``u = +K y``, as :meth:`MarkovJumpSystem.feedback`).
    sample_period : float
        Sample period ``h``.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> ctrl = mjls.StaticGain([[[0.0, -2.52]], [[-2.61, -1.76]]], sample_period=0.01)
    >>> y = np.array([[1.0, 1.0], [1.0, 1.0]])
    >>> ctrl(0.0, y, np.array([0, 1]))
    array([[-2.52],
           [-4.37]])
    """

    def __init__(self, gains: Any, sample_period: float) -> None:
        super().__init__(sample_period)
        if (isinstance(gains, np.ndarray) and gains.ndim == 3) or (
            isinstance(gains, (list, tuple)) and len(gains) > 0 and np.ndim(gains[0]) == 2
        ):
            self.gains = as_mode_stack(gains, "gains", len(gains))
        else:
            self.gains = as_mode_stack(gains, "gains", 1)

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """Check that there is one gain, or one per mode, of shape (m, p)."""
        count = self.gains.shape[0]
        if count not in (1, sys.nmodes):
            raise ValueError(
                f"gains must be one matrix or {sys.nmodes} matrices (one per mode), got {count}"
            )
        sys._check_gains(list(self.gains) if count == sys.nmodes else self.gains[0])

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``K_{mode} y`` for every path."""
        if self.gains.shape[0] == 1:
            return y @ self.gains[0].T
        return np.einsum("pij,pj->pi", self.gains[mode], y)


# -- the result ----------------------------------------------------------------------------------
class SimulationResult:
    """Sample paths (or their running moments) of a Monte Carlo simulation.

    Attributes
    ----------
    time : ndarray, shape (T,)
    states : ndarray, shape (n_paths, n, T), or None
        None when simulated with ``return_paths=False``.
    outputs : ndarray, shape (n_paths, p, T), or None
        With a controller, the corrupted measurements ``y_k`` it received; without, the
        noise-free ``C_{r(t)} x(t)``.
    inputs : ndarray, shape (n_paths, m, T), or None
        The inputs ``u_k`` (held over the following period); zero columns without a
        controller.
    modes : ndarray of int, shape (n_paths, T), or None
        The mode ``r(t_k)`` of each path.
    events : dict of str to ndarray, shape (n_paths,)
        For each event, the first time on the grid at which its predicate held (NaN if
        never).  Kept also with ``return_paths=False``.
    disturbance : ndarray, shape (l, T)
        The known input ``d`` at the sample times (held over the following interval).
    mode_probabilities : ndarray, shape (N, T)
        Share of paths in each mode at each time.
    n_paths : int
    state_labels, output_labels, input_labels, mode_names : tuple of str
    sysname : str or None

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.5)
    >>> res = mjls.simulate(sys, np.linspace(0, 1, 11), [1.0], 0, n_paths=200, rng=0)
    >>> res.mean().shape, res.std().shape, res.quantile([0.05, 0.95]).shape
    ((1, 11), (1, 11), (2, 1, 11))
    >>> se = res.std()[0, -1] / np.sqrt(res.n_paths)      # the exact mean is exp(-1)
    >>> bool(abs(res.mean()[0, -1] - np.exp(-1)) < 4 * se)
    True
    """

    def __init__(self, *, time: np.ndarray, states: np.ndarray | None,
                 outputs: np.ndarray | None, inputs: np.ndarray | None,
                 modes: np.ndarray | None, events: dict[str, np.ndarray],
                 disturbance: np.ndarray, n_paths: int, mean: np.ndarray | None,
                 m2: np.ndarray | None, mode_counts: np.ndarray | None,
                 state_labels: tuple[str, ...], output_labels: tuple[str, ...],
                 input_labels: tuple[str, ...], mode_names: tuple[str, ...],
                 sysname: str | None, output_matrices: np.ndarray | None) -> None:
        self.time = time
        self.states = states
        self._outputs = outputs
        self._C = output_matrices
        self.inputs = inputs
        self.modes = modes
        self.events = events
        self.disturbance = disturbance
        self.n_paths = n_paths
        self._mean = mean
        self._m2 = m2
        self._mode_counts = mode_counts
        self.state_labels = state_labels
        self.output_labels = output_labels
        self.input_labels = input_labels
        self.mode_names = mode_names
        self.sysname = sysname

    @property
    def mode_probabilities(self) -> np.ndarray:
        """Share of the paths in each mode at each time, shape (N, T)."""
        if self._mode_counts is None:
            self._mode_counts = _mode_counts(self.modes.T, len(self.mode_names))
        return self._mode_counts / self.n_paths

    @property
    def outputs(self) -> np.ndarray | None:
        """Outputs (n_paths, p, T); without a controller computed on first use as ``C_r x``."""
        if self._outputs is None and self.states is not None:
            # (N, n_paths, p, T): every mode's output, then each path's own mode picked
            every = np.einsum("ipn,knt->ikpt", self._C, self.states)
            pick = self.modes[None, :, None, :]
            self._outputs = np.take_along_axis(every, pick, axis=0)[0]
        return self._outputs

    def __repr__(self) -> str:
        kept = "paths kept" if self.states is not None else "moments only"
        label = f" of {self.sysname!r}" if self.sysname else ""
        return (f"SimulationResult{label}: {self.n_paths} paths, {len(self.state_labels)} "
                f"states, {self.time.size} times ({kept})")

    def _require_paths(self, what: str) -> np.ndarray:
        if self.states is None:
            raise ValueError(f"{what} needs the sample paths: simulate with return_paths=True")
        return self.states

    def _check_ddof(self, ddof: int) -> None:
        if not isinstance(ddof, (int, np.integer)) or not 0 <= ddof < self.n_paths:
            raise ValueError(
                f"ddof must be an integer in 0..{self.n_paths - 1} (n_paths - 1), got {ddof!r}"
            )

    def mean(self) -> np.ndarray:
        """Sample mean of the state, shape (n, T)."""
        return self._mean if self.states is None else self.states.mean(axis=0)

    def cov(self, ddof: int = 0) -> np.ndarray:
        """Sample covariance of the state, shape (n, n, T) (``ddof`` as in numpy)."""
        self._check_ddof(ddof)
        if self.states is None:
            return self._m2 / (self.n_paths - ddof)
        dev = self.states - self.states.mean(axis=0)
        return np.einsum("pit,pjt->ijt", dev, dev) / (self.n_paths - ddof)

    def std(self, ddof: int = 0) -> np.ndarray:
        """Sample standard deviation of each state, shape (n, T)."""
        self._check_ddof(ddof)
        if self.states is None:
            var = np.einsum("iit->it", self._m2) / (self.n_paths - ddof)
            return np.sqrt(np.clip(var, 0.0, None))
        return self.states.std(axis=0, ddof=ddof)

    def mean_square(self) -> np.ndarray:
        """Sample mean of ``|x(t)|^2``, shape (T,)."""
        if self.states is None:
            return np.einsum("iit->t", self._m2) / self.n_paths + np.sum(self._mean**2, axis=0)
        return np.einsum("pit,pit->t", self.states, self.states) / self.n_paths

    def quantile(self, q: Any) -> np.ndarray:
        """Sample quantiles of each state: shape (n, T), or (len(q), n, T) for several ``q``."""
        states = self._require_paths("quantile")
        q_arr = np.asarray(q, dtype=float)
        if q_arr.ndim > 1 or not np.all((q_arr >= 0) & (q_arr <= 1)):
            raise ValueError(f"q must be a number or a 1-D array of numbers in [0, 1], got {q!r}")
        return np.quantile(states, q_arr, axis=0)

    def to_timeresponse(self) -> control.TimeResponseData:
        """The paths as a multi-trace :class:`control.TimeResponseData` (one trace per path).

        Returns
        -------
        control.TimeResponseData
            ``states`` indexed (state, trace, time), ``outputs`` (output, trace, time) and,
            with a controller, ``inputs`` (input, trace, time).

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]], process_noise=0.1)
        >>> resp = mjls.simulate(sys, [0, 0.5, 1], [1.0], 0, n_paths=3, rng=0).to_timeresponse()
        >>> resp.ntraces, resp.x.shape
        (3, (1, 3, 3))
        """
        import control

        states = self._require_paths("to_timeresponse")
        m = len(self.input_labels)
        inputs = np.moveaxis(self.inputs, 0, 1) if m else None
        return control.TimeResponseData(
            self.time, np.moveaxis(self.outputs, 0, 1), np.moveaxis(states, 0, 1), inputs,
            issiso=(m == 1 and len(self.output_labels) == 1),
            output_labels=list(self.output_labels), state_labels=list(self.state_labels),
            input_labels=list(self.input_labels) if m else None,
            title="Monte Carlo simulation" + (f" of {self.sysname}" if self.sysname else ""),
            sysname=self.sysname, multi_trace=True,
            trace_labels=[f"path {k}" for k in range(self.n_paths)],
            trace_types=["sample path"] * self.n_paths, plot_inputs=bool(m),
        )

    def plot(self, exact: Any = None, **kwargs: Any) -> np.ndarray:
        """Mean and standard-deviation bands per signal; see :func:`mjls.plotting.plot_bands`."""
        from .plotting import plot_bands

        return plot_bands(self, exact, **kwargs)

    def plot_modes(self, path: int = 0, **kwargs: Any) -> Axes:
        """Step plot of the mode of one path; see :func:`mjls.plotting.plot_modes`."""
        from .plotting import plot_modes

        return plot_modes(self, path, **kwargs)


# -- the plan shipped to workers --------------------------------------------------------------
@dataclass
class _Plan:
    """Everything a chunk needs, validated and picklable."""

    discrete: bool
    dt: float                        # sample period in discrete time, 0 in continuous time
    time: np.ndarray                 # (T,) sample times
    steps: np.ndarray | None         # discrete time: step index of each sample time
    A: np.ndarray                    # (N, n, n)
    B: np.ndarray                    # (N, n, m), m = 0 without a controller
    E: np.ndarray                    # (N, n, l)
    G: np.ndarray                    # (N, n, g)
    C: np.ndarray                    # (N, p, n)
    D: np.ndarray                    # (N, p, q)
    generator: np.ndarray            # (N, N) rates or transition probabilities
    x0: np.ndarray                   # (n,)
    pi0: np.ndarray                  # (N,)
    dist: np.ndarray                 # (l, K): d per interval (continuous) or per step
    controller: Controller | None
    meas_scale: float
    flow: _Flow | None               # continuous time: exact one-step operators
    events: dict[str, Callable[[float, np.ndarray], Any]] = field(default_factory=dict)
    return_paths: bool = True


@dataclass
class _ChunkOut:
    states: np.ndarray | None        # (T, c, n), time-major
    outputs: np.ndarray | None       # (T, c, p), with a controller only
    inputs: np.ndarray | None        # (T, c, m), with a controller only
    modes: np.ndarray | None         # (T, c)
    block_mean: np.ndarray | None    # (nb, n, T), without paths only
    block_m2: np.ndarray | None      # (nb, n, n, T)
    block_sizes: list[int]
    mode_counts: np.ndarray | None   # (N, T), without paths only
    events: dict[str, np.ndarray]


# -- simulate --------------------------------------------------------------------------------
def simulate(
    sys: MarkovJumpSystem,
    timepts: Any,
    initial_state: Any,
    initial_mode: Any,
    *,
    n_paths: int = 1,
    rng: Any = None,
    disturbance: Callable[[float], Any] | Any = None,
    controller: Controller | None = None,
    measurement: str = "white",
    events: Mapping[str, Callable[[float, np.ndarray], Any]] | None = None,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    return_paths: bool = True,
) -> SimulationResult:
    r"""Monte Carlo sample paths of a Markov jump linear system.

    Without a controller ``sys`` is simulated with ``u = 0`` (pass a closed loop from
    :meth:`MarkovJumpSystem.feedback`): the chain by exponential holding times and the
    linear SDE between jumps by matrix exponentials and exact noise covariances (module
    docstring), so the statistics at ``timepts`` have no discretisation bias.  With a
    ``controller`` the open-loop ``sys`` runs under sampled-data control: at each
    ``t_k`` the controller gets the corrupted measurements and mode flags of all paths and
    its output is held until ``t_{k+1}``; the flow over each interval, jumps of the chain
    inside it included, is again exact.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous- or discrete-time system.
    timepts : array_like, shape (T,)
        Increasing sample times; the initial condition holds at ``timepts[0]``.  With a
        controller they must be uniformly spaced by ``controller.sample_period``.  In
        discrete time, non-negative multiples of ``dt`` (every step in between is
        simulated; consecutive steps are required with a controller or a sampled
        disturbance).
    initial_state : array_like, shape (n,)
        Initial state, the same for every path.
    initial_mode : int or array_like or None
        Initial mode, or a distribution over the modes from which each path draws its own;
        None means the stationary distribution.
    n_paths : int, optional
        Number of sample paths (default 1).
    rng : int, numpy.random.SeedSequence, numpy.random.Generator or None, optional
        Seed.  The same seed gives the same paths; a Generator contributes entropy (and
        advances), None takes fresh entropy from the operating system.
    disturbance : callable or array_like, optional
        Known input ``d(t)``: a function of time returning shape (l,), or an array (l, T)
        sampled on ``timepts``.  It is held constant over each interval at its value at
        ``t_k`` (zero-order hold), which matches :func:`mjls.moment_response` exactly for
        the sampled array.
    controller : Controller, optional
        Controller closing the loop around the open-loop ``sys``; see :class:`Controller`
        and :class:`StaticGain`.
    measurement : {'white', 'sampled'}, optional
        Measurement model seen by the controller in continuous time: ``'white'`` (default)
        ``y_k = C_i x + D_i xi / sqrt(h)``, the white-noise measurement averaged over one
        period; ``'sampled'`` ``y_k = C_i x + D_i xi``.  In discrete time both mean
        ``y_k = C_i x_k + D_i w_k``.
    events : dict of str to callable, optional
        Predicates ``f(t, x) -> bool array (n_paths_in_chunk,)`` with ``x`` of shape
        (n_paths_in_chunk, n); the result records the first grid time at which each holds.
    executor : concurrent.futures.Executor, optional
        Runs the chunks, e.g. a ``ProcessPoolExecutor`` or ``client.get_executor()`` of a
        ``dask.distributed`` client.  The results are identical to a serial run.
    chunk_size : int, optional
        Paths per chunk: a multiple of :data:`PATHS_PER_STREAM`, or at least ``n_paths``.
        Default :data:`DEFAULT_CHUNK_PATHS`, or about :data:`EXECUTOR_CHUNKS` chunks with an
        executor.  The results do not depend on it.
    return_paths : bool, optional
        If False keep only the running mean and covariance of the state, the mode shares
        and the events (memory independent of ``n_paths``).

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        On arguments of the wrong type, shape or value, naming the argument, and if a
        controller returns inputs of the wrong shape or non-finite values, or an event
        predicate returns the wrong shape.

    Examples
    --------
    The ACC loop of the source paper with its PGC gains: the Monte Carlo mean of the
    distance error after 2 s against the exact mean.

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...     noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> cl = sys.feedback([[[0, -2.52]], [[-2.61, -1.76]]])
    >>> t = np.linspace(0, 2, 21)
    >>> res = mjls.simulate(cl, t, [-5, -4], 1, n_paths=400, rng=1)
    >>> exact = mjls.moment_response(cl, t, [-5, -4], 1)
    >>> res.states.shape, res.modes.shape
    ((400, 2, 21), (400, 21))
    >>> se = res.std()[0, -1] / np.sqrt(400)
    >>> bool(abs(res.mean()[0, -1] - exact.mean[0, -1]) < 4 * se)
    True

    The same loop under a sampled-data static-gain controller with period 0.01 s:

    >>> ctrl = mjls.StaticGain([[[0, -2.52]], [[-2.61, -1.76]]], sample_period=0.01)
    >>> res = mjls.simulate(sys, np.arange(201) * 0.01, [-5, -4], 1, n_paths=50, rng=1,
    ...                     controller=ctrl)
    >>> res.inputs.shape
    (50, 1, 201)
    """
    sys = _check_system(sys, "sys")
    t = check_timepts(timepts)
    N, n, l = sys.nmodes, sys.nstates, sys.ndisturbances
    x0 = as_vector(initial_state, "initial_state", n)
    pi0 = (sys.stationary_distribution() if initial_mode is None
           else check_distribution(initial_mode, N, "initial_mode"))
    n_paths = _check_count(n_paths, "n_paths")
    root = _root_seed(rng)
    if measurement not in _MEASUREMENTS:
        raise ValueError(f"measurement must be 'white' or 'sampled', got {measurement!r}")
    if not isinstance(return_paths, (bool, np.bool_)):
        raise ValueError(f"return_paths must be True or False, got {return_paths!r}")
    events = _check_events(events)
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise ValueError(
            "executor must be a concurrent.futures.Executor (an object with a submit "
            f"method), got {type(executor).__name__}"
        )
    discrete = sys.isdtime()
    dt = (1.0 if sys.dt is True else float(sys.dt)) if discrete else 0.0
    steps = _discrete_steps(t, dt) if discrete else None
    consecutive = steps is None or bool(np.all(np.diff(steps) == 1))
    if controller is not None:
        _check_controller(controller, sys, t, dt, consecutive)
    dist_grid = _disturbance_grid(disturbance, t, l, steps, dt, consecutive)
    if controller is None:
        B = np.zeros((N, n, 0))
        meas_scale = 0.0
    else:
        B = sys._B
        meas_scale = (1.0 / np.sqrt(controller.sample_period)
                      if measurement == "white" and not discrete else 1.0)
    plan = _Plan(
        discrete=discrete, dt=dt, time=t, steps=steps, A=np.asarray(sys._A), B=np.asarray(B),
        E=np.asarray(sys._E), G=np.asarray(sys._G), C=np.asarray(sys._C),
        D=np.asarray(sys._D), generator=np.asarray(sys.generator), x0=x0, pi0=pi0,
        dist=dist_grid, controller=controller, meas_scale=meas_scale, events=events,
        return_paths=bool(return_paths),
        flow=None if discrete else _Flow(
            sys._A, B, sys._E, sys._G @ np.swapaxes(sys._G, 1, 2),
            float(np.max(np.diff(t))) if t.size > 1 else 0.0),
    )
    chunks = _chunks(n_paths, chunk_size, executor is not None)
    if executor is None:
        outs = (_run_chunk(plan, root, blocks, c) for c, blocks in enumerate(chunks))
    else:
        futures = [executor.submit(_run_chunk, plan, root, blocks, c)
                   for c, blocks in enumerate(chunks)]
        outs = (f.result() for f in futures)
    return _merge(outs, plan, n_paths, sys)


# -- argument checks -------------------------------------------------------------------------
def _check_count(value: Any, name: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value}")
    return int(value)


def _root_seed(rng: Any) -> np.random.SeedSequence:
    if isinstance(rng, np.random.SeedSequence):
        return rng
    if isinstance(rng, np.random.Generator):
        return np.random.SeedSequence(rng.integers(0, 2**63, size=4).tolist())
    if rng is None:
        return np.random.SeedSequence()
    if isinstance(rng, (bool, np.bool_)):
        raise ValueError(f"rng must be a seed, a SeedSequence or a Generator, got {rng!r}")
    try:
        return np.random.SeedSequence(rng)
    except (TypeError, ValueError):
        raise ValueError(
            "rng must be None, a non-negative integer (or sequence of them), a "
            f"numpy.random.SeedSequence or a numpy.random.Generator, got {rng!r}"
        ) from None


def _check_events(events: Any) -> dict[str, Callable]:
    if events is None:
        return {}
    if not isinstance(events, Mapping):
        raise ValueError(
            f"events must be a dict of name -> predicate, got {type(events).__name__}"
        )
    for name, pred in events.items():
        if not isinstance(name, str) or not callable(pred):
            raise ValueError(
                f"events must map names (str) to callables f(t, x), got {name!r}: {pred!r}"
            )
    return dict(events)


def _discrete_steps(t: np.ndarray, dt: float) -> np.ndarray:
    steps = t / dt
    k = np.rint(steps).astype(np.int64)
    if not np.allclose(steps, k, rtol=0, atol=1e-9) or np.any(k < 0):
        raise ValueError(
            f"timepts must be non-negative multiples of dt = {dt:g} for a discrete-time system"
        )
    return k


def _check_controller(controller: Any, sys: MarkovJumpSystem, t: np.ndarray, dt: float,
                      consecutive: bool) -> None:
    if not isinstance(controller, Controller):
        raise ValueError(
            f"controller must be an instance of mjls.Controller, got {type(controller).__name__}"
        )
    h = check_positive(getattr(controller, "sample_period", None), "controller.sample_period")
    if dt:
        if abs(h - dt) > SPACING_RTOL * dt:
            raise ValueError(
                f"controller.sample_period ({h:g}) must equal the system's dt ({dt:g}) in "
                "discrete time"
            )
        if not consecutive:
            raise ValueError("timepts must be consecutive steps when a controller is used")
    elif t.size > 1 and not np.allclose(np.diff(t), h, rtol=SPACING_RTOL, atol=0):
        raise ValueError(
            "timepts must be uniformly spaced by controller.sample_period "
            f"({h:g}) when a controller is used, got spacings from {np.diff(t).min():g} "
            f"to {np.diff(t).max():g}"
        )
    controller.check_system(sys)


def _disturbance_grid(disturbance: Any, t: np.ndarray, l: int, steps: np.ndarray | None,
                      dt: float, consecutive: bool) -> np.ndarray:
    """The known input at every sample time (continuous) or every step (discrete)."""
    if disturbance is not None and l == 0:
        raise ValueError("disturbance was given but sys has no disturbance inputs (l = 0)")
    dist = disturbance_function(disturbance, t, l)
    if steps is None:
        if dist is None:
            return np.zeros((l, t.size))
        if callable(dist):
            return np.stack([dist(s) for s in t], axis=1) if t.size else np.zeros((l, 0))
        return dist
    all_steps = np.arange(steps[0], steps[-1] + 1)
    if dist is None:
        return np.zeros((l, all_steps.size))
    if callable(dist):
        return np.stack([dist(k * dt) for k in all_steps], axis=1)
    if not consecutive:
        raise ValueError(
            "a sampled disturbance needs timepts at every step (consecutive samples) "
            "in discrete time"
        )
    return dist


def _chunks(n_paths: int, chunk_size: Any, with_executor: bool) -> list[list[tuple[int, int]]]:
    """Chunks as lists of (block index, block size)."""
    n_blocks = -(-n_paths // PATHS_PER_STREAM)
    if chunk_size is None:
        per = -(-DEFAULT_CHUNK_PATHS // PATHS_PER_STREAM)
        if with_executor:
            per = min(per, max(1, -(-n_blocks // EXECUTOR_CHUNKS)))
    else:
        chunk_size = _check_count(chunk_size, "chunk_size")
        if chunk_size >= n_paths:
            per = n_blocks
        elif chunk_size % PATHS_PER_STREAM:
            raise ValueError(
                f"chunk_size must be a multiple of PATHS_PER_STREAM = {PATHS_PER_STREAM} "
                f"(paths share random streams in blocks of that size) or at least n_paths "
                f"= {n_paths}, got {chunk_size}"
            )
        else:
            per = chunk_size // PATHS_PER_STREAM
    sizes = [min(PATHS_PER_STREAM, n_paths - b * PATHS_PER_STREAM) for b in range(n_blocks)]
    return [list(zip(range(s, min(s + per, n_blocks)), sizes[s:s + per], strict=True))
            for s in range(0, n_blocks, per)]


# -- random streams ---------------------------------------------------------------------------
def _stream(root: np.random.SeedSequence, *key: int) -> np.random.Generator:
    seq = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, *key),
                                 pool_size=root.pool_size)
    return np.random.default_rng(seq)


class _Block:
    """The random streams of one block of paths and its place in the chunk."""

    def __init__(self, root: np.random.SeedSequence, index: int, start: int, size: int):
        self.size = size
        self.slice = slice(start, start + size)
        self.chain = _stream(root, 0, index, 0)      # initial modes, holding times, jumps
        self.step = _stream(root, 0, index, 1)       # per-step process noise
        self.meas = _stream(root, 0, index, 2)       # measurement noise


def _categorical(cum: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Index drawn from rows of cumulative probabilities ``cum`` (k, N) by uniforms ``u``."""
    return np.sum(u[:, None] >= cum[:, :-1], axis=1)


def _cumulative(P: np.ndarray) -> np.ndarray:
    cum = np.cumsum(P, axis=-1)
    cum /= cum[..., -1:]
    return cum


# -- exact flow operators (Van Loan) --------------------------------------------------------
class _Flow:
    """Exact one-interval operators ``x -> Phi x + Gamma v + L xi`` of each mode.

    ``v`` stacks the held input and disturbance, ``L L^T = Sigma`` is the exact noise
    covariance over the interval.  Intervals cut by jumps have random lengths
    ``s <= h_max``, and one :func:`scipy.linalg.expm` call per interval would cost tens of
    microseconds per small matrix.  The semigroup property avoids it: with
    ``s = h_max (sum_j d_j R^-j) + rho`` (digits ``d_j`` in base ``R``), ``exp(H s)`` is the
    product of the tabulated ``exp(H h_max d_j R^-j)`` and of ``exp(H rho)``, where
    ``rho < h_max R^-L`` is so short (``|H rho|_1 <= TAYLOR_THETA``) that the Taylor
    polynomial of degree ``TAYLOR_DEGREE`` is exact to rounding (remainder below
    ``theta^5 / 120 < 1e-17``).  The level bases come from ``expm``; the table entry for
    digit ``d`` is a product of two earlier entries (``d = 2k`` or ``2k + 1``), at most
    ``2 log2(R)`` products deep, so the table is accurate to a few tens of ulps.  For
    the usual step lengths one level suffices.
    """

    RADIX = 256
    TAYLOR_THETA = 2.0**-10
    TAYLOR_DEGREE = 4

    def __init__(self, A: np.ndarray, B: np.ndarray, E: np.ndarray, W: np.ndarray,
                 h_max: float) -> None:
        N, n = A.shape[:2]
        Bin = np.concatenate([B, E], axis=2)
        r = Bin.shape[2]
        self.n, self.m, self.r = n, B.shape[2], r
        self.noisy = bool(np.any(W))
        if self.noisy:
            H = np.zeros((N, 2 * n + r, 2 * n + r))
            H[:, :n, :n] = A
            H[:, :n, n:2 * n] = W
            H[:, n:2 * n, n:2 * n] = -np.swapaxes(A, 1, 2)
            H[:, :n, 2 * n:] = Bin
        else:
            H = np.zeros((N, n + r, n + r))
            H[:, :n, :n] = A
            H[:, :n, n:] = Bin
        self.H = H
        self.h_max = h_max
        R = self.RADIX
        scale = float(np.abs(H).sum(axis=1).max()) * h_max
        L = 0
        while scale / float(R) ** L > self.TAYLOR_THETA:
            L += 1
        # table[j, d, i] = exp(H_i h_max d / R^(j+1)), d = 0..R-1
        table = np.empty((L, R, *H.shape))
        table[:, 0] = np.eye(H.shape[1])
        if L:
            table[:, 1] = _expm(H[None] * (h_max / float(R) ** np.arange(1, L + 1))[
                :, None, None, None])
            for d in range(2, R):
                table[:, d] = table[:, d // 2] @ table[:, d - d // 2]
        self.table = table
        # H_i^k / k! for the Taylor polynomial of the remainder
        powers = [np.broadcast_to(np.eye(H.shape[1]), H.shape)]
        for k in range(1, self.TAYLOR_DEGREE + 1):
            powers.append(powers[-1] @ H / k)
        self.taylor = np.stack(powers, axis=1)                    # (N, degree + 1, K, K)
        self._full: dict[float, np.ndarray] = {}

    def operators(self, modes: np.ndarray, lengths: np.ndarray):
        """(Phi, Gamma, Sigma) stacks for intervals of given lengths (<= h_max) and modes."""
        L, R = self.table.shape[:2]
        units = float(R) ** L
        count = np.clip(np.floor(lengths / self.h_max * units), 0, units - 1).astype(np.int64)
        rho = np.clip(lengths - self.h_max * (count / units), 0.0, None)
        coef = rho[:, None] ** np.arange(self.TAYLOR_DEGREE + 1)
        F = np.einsum("sk,skab->sab", coef, self.taylor[modes])
        for j in range(L):
            F = self.table[j, (count // R ** (L - 1 - j)) % R, modes] @ F
        n = self.n
        Phi = F[:, :n, :n]
        if not self.noisy:
            return Phi, F[:, :n, n:], None
        return Phi, F[:, :n, 2 * n:], F[:, :n, n:2 * n] @ np.swapaxes(Phi, 1, 2)

    def full_step(self, h: float) -> np.ndarray:
        """``[Phi_i, Gamma_i, L_i]^T`` of all modes side by side, (2n + r, N n) or (n + r, N n).

        The operators of a step of length ``h`` without jumps, for ``z = [x, u, d, xi]``.
        """
        if h not in self._full:
            N = self.H.shape[0]
            Phi, Gam, Sigma = self.operators(np.arange(N), np.full(N, h))
            parts = [Phi, Gam] if Sigma is None else [Phi, Gam, psd_factor(Sigma)]
            self._full[h] = _side_by_side(np.concatenate(parts, axis=2))
        return self._full[h]


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of each matrix of a stack, by :func:`scipy.sparse.linalg.expm`.

    The sparse variant (the same Pade scaling-and-squaring algorithm of Al-Mohy and
    Higham, 2009) solves with SuperLU.  The dense :func:`scipy.linalg.expm` solves with
    LAPACK, whose OpenBLAS worker threads then spin-wait for a while even after tiny
    problems; on a loaded machine that costs more CPU than a short simulation itself.
    """
    flat = M.reshape(-1, *M.shape[-2:])
    out = [scipy.sparse.linalg.expm(scipy.sparse.csc_matrix(m)).toarray() for m in flat]
    return np.stack(out).reshape(M.shape)


# -- one chunk -------------------------------------------------------------------------------
def _run_chunk(plan: _Plan, root: np.random.SeedSequence, blocks: list[tuple[int, int]],
               chunk_index: int) -> _ChunkOut:
    starts = np.cumsum([0] + [size for _, size in blocks])
    streams = [_Block(root, b, int(s), size)
               for (b, size), s in zip(blocks, starts[:-1], strict=True)]
    c = int(starts[-1])
    controller = None
    if plan.controller is not None:
        controller = copy.deepcopy(plan.controller)
        controller.reset(c, _stream(root, 1, chunk_index))
    chain_type = _DiscreteChain if plan.discrete else _ContinuousChain
    chain = chain_type(plan, streams, c)
    rec = _Recorder(plan, streams, c)
    _run(plan, chain, streams, c, controller, rec)
    return rec.output()


def _readonly(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


def _check_event(hit: Any, name: str, c: int) -> np.ndarray:
    arr = np.asarray(hit)
    if arr.shape != (c,) or arr.dtype != bool:
        raise ValueError(
            f"event {name!r} must return a boolean array of shape ({c},) (one per path in "
            f"the chunk), got {arr.dtype} array of shape {arr.shape}"
        )
    return arr


def _check_input(u: Any, c: int, m: int) -> np.ndarray:
    try:
        arr = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"the controller must return a real array of shape ({c}, {m}), got {u!r}"
        ) from None
    if arr.shape != (c, m):
        raise ValueError(
            f"the controller must return an array of shape ({c}, {m}) (n_paths, m), got "
            f"shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("the controller returned NaN or infinite inputs")
    return arr


def _fill_normals(out: np.ndarray, streams: list[_Block], attr: str) -> None:
    """Fill ``out`` (count, c, dim) with standard normals, each block from its own stream."""
    if out.size:
        for b in streams:
            out[:, b.slice] = getattr(b, attr).standard_normal((out.shape[0], b.size,
                                                                out.shape[2]))


def _mode_counts(modes: np.ndarray, N: int) -> np.ndarray:
    """(N, k) number of paths in each mode, from modes of shape (k, c)."""
    k = modes.shape[0]
    flat = (modes + N * np.arange(k)[:, None]).ravel()
    return np.bincount(flat, minlength=N * k).reshape(k, N).T


class _Recorder:
    """Stores the paths (time-major) or per-block moments, and the event times of a chunk."""

    def __init__(self, plan: _Plan, streams: list[_Block], c: int) -> None:
        N, n = plan.A.shape[:2]
        p, m, T = plan.C.shape[1], plan.B.shape[2], plan.time.size
        self.N = N
        self.keep = plan.return_paths
        self.sizes = [b.size for b in streams]
        self.c = c
        self.states = self.modes = self.outputs = self.inputs = None
        self.mean = self.m2 = self.mode_counts = None
        if self.keep:
            self.states = np.empty((T, c, n))
            self.modes = np.empty((T, c), dtype=np.int64)
            if plan.controller is not None:
                self.outputs = np.empty((T, c, p))
                self.inputs = np.empty((T, c, m))
        else:
            self.nfull = sum(1 for s in self.sizes if s == PATHS_PER_STREAM)
            self.mean = np.empty((len(self.sizes), n, T))
            self.m2 = np.empty((len(self.sizes), n, n, T))
            self.mode_counts = np.zeros((N, T), dtype=np.int64)
        self.events = plan.events
        self.first = {name: np.full(c, np.nan) for name in plan.events}

    def check_events(self, t: float, x: np.ndarray) -> None:
        view = _readonly(x)
        for name, pred in self.events.items():
            hit = _check_event(pred(t, view), name, self.c)
            first = self.first[name]
            first[hit & np.isnan(first)] = t

    def record(self, j0: int, X: np.ndarray, Y: np.ndarray | None, U: np.ndarray | None,
               modes: np.ndarray, in_place: bool) -> None:
        """Store the sample times ``j0, j0 + 1, ...``: states X (k, c, n), modes (k, c).

        ``in_place``: X, Y and U are already views of the storage.
        """
        k = X.shape[0]
        j1 = j0 + k
        if self.keep:
            self.modes[j0:j1] = modes
            if in_place:
                return
            self.states[j0:j1] = X
            if self.outputs is not None:
                self.outputs[j0:j1] = Y
                self.inputs[j0:j1] = U
            return
        self.mode_counts[:, j0:j1] = _mode_counts(modes, self.N)
        B, nf, n = PATHS_PER_STREAM, self.nfull, X.shape[2]
        parts = [X[:, :nf * B].reshape(k, nf, B, n)] if nf else []
        if nf < len(self.sizes):
            parts.append(X[:, nf * B:].reshape(k, 1, self.sizes[-1], n))
        b0 = 0
        for xb in parts:
            mb = xb.mean(axis=2)                                  # (k, nb, n)
            dev = xb - mb[:, :, None, :]
            m2 = np.swapaxes(dev, 2, 3) @ dev                      # (k, nb, n, n)
            nb = xb.shape[1]
            self.mean[b0:b0 + nb, :, j0:j1] = mb.transpose(1, 2, 0)
            self.m2[b0:b0 + nb, :, :, j0:j1] = m2.transpose(1, 2, 3, 0)
            b0 += nb

    def output(self) -> _ChunkOut:
        return _ChunkOut(self.states, self.outputs, self.inputs, self.modes, self.mean,
                         self.m2, self.sizes, self.mode_counts, self.first)


def _run(plan: _Plan, chain: Any, streams: list[_Block], c: int,
         controller: Controller | None, rec: _Recorder) -> None:
    """The step loop shared by both time domains.

    Each step maps ``x_k`` to ``Phi_i x_k + Gamma_i [u_k, d_k] + L_i xi_k`` with
    ``i = r(t_k)``: one product of ``z_k = [x_k, u_k, d_k, xi_k]`` with the operators of all
    modes side by side, from which each path takes its own mode's columns.  The chain does
    not depend on the state, so per window of ``STEPS_PER_DRAW`` grid points the modes at
    the grid points, the normal draws and the exact maps of the steps in which a path's
    chain jumps (continuous time) are prepared before the window's steps are taken.
    """
    N, n = plan.A.shape[:2]
    m, l = plan.B.shape[2], plan.E.shape[2]
    p = plan.C.shape[1]
    nz = chain.noise_dim
    total = chain.npoints
    t_of = chain.times
    ar = np.arange(c)
    q = plan.D.shape[2] if controller is not None and np.any(plan.D) else 0
    direct = rec.keep and chain.direct
    W = min(STEPS_PER_DRAW, total)
    Zbuf = np.empty((W, c, n + m + l + nz))     # z_k of the window's steps
    Xbuf = None if direct else np.empty((W + 1, c, n))
    tmp = np.empty((c, N * n))
    tmp_rows = tmp.reshape(c * N, n)
    if controller is not None:
        CD_T = _side_by_side(np.concatenate([plan.C, plan.meas_scale * plan.D[:, :, :q]], 2))
        Mbuf = np.empty((W, c, n + q))          # [x_k, measurement noise]
        Ybuf = None if direct else np.empty((W, c, p))
        Ubuf = None if direct else np.empty((W, c, m))
        tmp_y = np.empty((c, N * p))
    mode = chain.initial_modes()
    x = np.tile(plan.x0, (c, 1))
    for s0 in range(0, total, STEPS_PER_DRAW):
        s1 = min(s0 + STEPS_PER_DRAW, total)
        nint = min(s1, total - 1) - s0
        npts = s1 - s0
        Z = Zbuf[:nint]
        Z[:, :, n + m:n + m + l] = plan.dist[:, s0:s0 + nint].T[:, None, :]
        _fill_normals(Z[:, :, n + m + l:], streams, "step")
        mode_at, fix = chain.window(s0, nint, mode, Z[:, :, n + m:])
        flat = ar * N + mode_at                 # row of each path's own mode in (c N, .)
        ops = [chain.operator(s) for s in range(s0, s0 + nint)]
        jumping = None if fix is None else fix.ptr      # jumping paths of step i: [i, i + 1)
        X = rec.states[s0:s0 + nint + 1] if direct else Xbuf[:nint + 1]
        X[0] = x
        Y = U = None
        if controller is not None:
            Y = rec.outputs[s0:s1] if direct else Ybuf[:npts]
            U = rec.inputs[s0:s1] if direct else Ubuf[:npts]
            Mw = Mbuf[:npts]
            _fill_normals(Mw[:, :, n:], streams, "meas")
        for i in range(npts):
            s = s0 + i
            x = X[i]
            u = None
            if controller is not None:
                Mw[i, :, :n] = x
                np.matmul(Mw[i], CD_T, out=tmp_y)
                y = np.take(tmp_y.reshape(c * N, p), flat[i], axis=0, out=Y[i])
                u = _check_input(controller(float(t_of[s]), _readonly(y), _readonly(mode_at[i])),
                                 c, m)
                U[i] = u
            if rec.events and chain.recorded(s):
                rec.check_events(float(t_of[s]), x)
            if i == nint:
                break
            z = Z[i]
            z[:, :n] = x
            if m:
                z[:, n:n + m] = u
            np.matmul(z, ops[i], out=tmp)
            x_next = tmp_rows.take(flat[i], axis=0, out=X[i + 1])
            if jumping is not None and jumping[i + 1] > jumping[i]:
                fix.apply(s, x, u, x_next)
        mode = mode_at[nint]
        x = X[nint] if direct else X[nint].copy()
        chain.record(rec, s0, X[:npts], Y, U, mode_at[:npts], direct)


def _transposed(M: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.swapaxes(M, -1, -2))


def _side_by_side(M: np.ndarray) -> np.ndarray:
    """``[M_0^T, ..., M_{N-1}^T]`` (a, N b) from a stack M (N, b, a): one product for all modes."""
    return np.ascontiguousarray(np.concatenate(list(_transposed(M)), axis=1))


# -- continuous time ---------------------------------------------------------------------------
def _holding(e: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """Holding times from standard exponentials; infinite in absorbing modes."""
    out = np.full(e.shape, np.inf)
    np.divide(e, rates, out=out, where=rates > 0)
    return out


def _generate_jumps(streams: list[_Block], mode: np.ndarray, next_jump: np.ndarray,
                    t_end: float, rates: np.ndarray, jump_cum: np.ndarray):
    """Every jump before ``t_end`` of every path: (path, time, from, to), sorted by time.

    ``mode`` and ``next_jump`` are the modes at the start and the first jump times.  A
    block draws ``JUMPS_PER_DRAW`` destinations and holding times per path at a time, for
    as long as one of its paths has not reached ``t_end``, so the numbers a block uses do
    not depend on the other blocks simulated with it.
    """
    mode, when = mode.copy(), next_jump.copy()
    paths, times, froms, tos = [], [], [], []
    while True:
        need = [b for b in streams if np.any(when[b.slice] < t_end)]
        if not need:
            break
        idx = np.concatenate([np.arange(b.slice.start, b.slice.stop) for b in need])
        u = np.concatenate([b.chain.random((b.size, JUMPS_PER_DRAW)) for b in need])
        e = np.concatenate([b.chain.standard_exponential((b.size, JUMPS_PER_DRAW))
                            for b in need])
        md, tt = mode[idx], when[idx]
        for j in range(JUMPS_PER_DRAW):
            live = np.flatnonzero(tt < t_end)
            if live.size == 0:
                break
            to = _categorical(jump_cum[md[live]], u[live, j])
            paths.append(idx[live])
            times.append(tt[live])
            froms.append(md[live])
            tos.append(to)
            md[live] = to
            tt[live] = tt[live] + _holding(e[live, j], rates[to])
        mode[idx], when[idx] = md, tt
    if not paths:
        empty = np.empty(0, dtype=np.int64)
        return empty, np.empty(0), empty, empty
    jt = np.concatenate(times)
    order = np.argsort(jt, kind="stable")
    return (np.concatenate(paths)[order], jt[order], np.concatenate(froms)[order],
            np.concatenate(tos)[order])


class _WindowJumps:
    """The steps of one window in which some path's chain jumps, as exact affine maps.

    A step ``[t_k, t_{k+1})`` of a path with jumps at ``tau_1 < ... < tau_J`` is split into
    pieces ``[t_k, tau_1), ..., [tau_J, t_{k+1})`` in the successive modes.  Composing the
    pieces' exact flows gives ``x_{k+1} = Phi x_k + Gamma_u u_k + Gamma_d d_k + e`` with
    ``e ~ N(0, Sigma)`` independent of the past, where
    ``Sigma = Phi_J Sigma_{J-1} Phi_J^T + Sigma_J`` accumulates the pieces' covariances.
    The noise is drawn as ``e = L xi_k`` with ``L L^T = Sigma`` and the step's own normal
    draw ``xi_k`` (the one a step without jumps uses), so each jumping path takes one map
    per step.
    """

    def __init__(self, flow: _Flow, t: np.ndarray, s0: int, nint: int, jp, jt, jfrom, jto,
                 dxi: np.ndarray) -> None:
        self.s0 = s0
        n, m = flow.n, flow.m
        order = np.lexsort((jt, jp))
        jp, jt, jfrom, jto = jp[order], jt[order], jfrom[order], jto[order]
        kj = np.searchsorted(t, jt, side="right") - 1
        J = jp.size
        new = np.ones(J, dtype=bool)
        new[1:] = (jp[1:] != jp[:-1]) | (kj[1:] != kj[:-1])
        group = np.cumsum(new) - 1
        rank = np.arange(J) - np.flatnonzero(new)[group]
        start = t[kj]
        start[1:] = np.where(new[1:], start[1:], jt[:-1])
        last = np.append(new[1:], True)
        gk, gp, gmode = kj[last], jp[last], jto[last]   # one per (path, step) group
        G = gk.size
        modes = np.concatenate([jfrom, gmode])
        lengths = np.concatenate([jt - start, t[gk + 1] - jt[last]])
        Phi, Gam, Sig = flow.operators(modes, lengths)
        Pacc = np.broadcast_to(np.eye(n), (G, n, n)).copy()
        Gacc = np.zeros((G, n, Gam.shape[2]))
        Sacc = np.zeros((G, n, n)) if Sig is not None else None
        for k in range(int(rank.max()) + 1):
            idx = np.flatnonzero(rank == k)
            g = group[idx]
            P = Phi[idx]
            Pacc[g] = P @ Pacc[g]
            Gacc[g] = P @ Gacc[g] + Gam[idx]
            if Sacc is not None:
                Sacc[g] = P @ Sacc[g] @ np.swapaxes(P, 1, 2) + Sig[idx]
        P = Phi[J:]
        Ptot, Gtot = P @ Pacc, P @ Gacc + Gam[J:]
        o = np.lexsort((gp, gk))  # by step, then path
        self.gk, self.gp, self.gmode = gk[o], gp[o], gmode[o]
        self.phi, self.gu = Ptot[o], Gtot[o][:, :, :m]
        # Terms known before the step: Gamma_d d_k and the noise L xi_k.
        steps, rows = self.gk - s0, self.gp
        l = Gtot.shape[2] - m
        known = dxi[steps, rows]                               # [d_k, xi_k] of each group
        self.c = np.einsum("sij,sj->si", Gtot[o][:, :, m:], known[:, :l])
        if Sacc is not None:
            L = psd_factor(P @ Sacc @ np.swapaxes(P, 1, 2) + Sig[J:])[o]
            self.c += np.einsum("sij,sj->si", L, known[:, l:])
        self.ptr = np.searchsorted(steps, np.arange(nint + 1)).tolist()
        self.with_input = self.gu.shape[2] > 0

    def modes_at(self, mode: np.ndarray, nint: int) -> np.ndarray:
        """Modes at the window's grid points (nint + 1, c), starting from ``mode``."""
        # Index of the latest jumping step ending at or before each grid point; the steps
        # are sorted by time, so for every path the index grows with time.
        latest = np.full((nint + 1, mode.size), -1, dtype=np.int64)
        latest[self.gk - self.s0 + 1, self.gp] = np.arange(self.gp.size)
        latest = np.maximum.accumulate(latest, axis=0)
        return np.where(latest >= 0, self.gmode[latest], mode[None, :])

    def apply(self, s: int, x: np.ndarray, u: np.ndarray | None, x_next: np.ndarray) -> None:
        """Overwrite ``x_next`` for the paths whose chain jumps during step ``s``."""
        i = s - self.s0
        lo, hi = self.ptr[i], self.ptr[i + 1]
        p = self.gp[lo:hi]
        out = (self.phi[lo:hi] @ x[p][:, :, None])[:, :, 0] + self.c[lo:hi]
        if u is not None and self.with_input:
            out += (self.gu[lo:hi] @ u[p][:, :, None])[:, :, 0]
        x_next[p] = out


class _ContinuousChain:
    """Continuous-time mode chain (exponential holding times) and exact flow."""

    direct = True

    def __init__(self, plan: _Plan, streams: list[_Block], c: int) -> None:
        self.plan, self.streams, self.c = plan, streams, c
        t = plan.time
        self.times = t
        self.npoints = t.size
        Q = plan.generator
        N = Q.shape[0]
        self.rates = np.clip(-np.diag(Q), 0.0, None)
        off = Q - np.diag(np.diag(Q))
        self.jump_cum = _cumulative(np.where(self.rates[:, None] > 0, off, np.eye(N)))
        self.flow = plan.flow
        self.noise_dim = plan.A.shape[1] if self.flow.noisy else 0

    def initial_modes(self) -> np.ndarray:
        pi_cum = _cumulative(self.plan.pi0)[None, :]
        mode = np.empty(self.c, dtype=np.int64)
        first = np.empty(self.c)
        for b in self.streams:
            mode[b.slice] = _categorical(np.repeat(pi_cum, b.size, 0), b.chain.random(b.size))
            e = b.chain.standard_exponential(b.size)
            first[b.slice] = self.times[0] + _holding(e, self.rates[mode[b.slice]])
        self.jumps = _generate_jumps(self.streams, mode, first, self.times[-1], self.rates,
                                     self.jump_cum)
        return mode

    def window(self, s0: int, nint: int, mode: np.ndarray, dxi: np.ndarray):
        """Modes at the window's points and its jumping steps; ``dxi`` = [d_k, xi_k]."""
        jp, jt, jfrom, jto = self.jumps
        lo, hi = np.searchsorted(jt, [self.times[s0], self.times[s0 + nint]])
        if lo == hi:
            return np.broadcast_to(mode, (nint + 1, self.c)), None
        pieces = _WindowJumps(self.flow, self.times, s0, nint, jp[lo:hi], jt[lo:hi],
                              jfrom[lo:hi], jto[lo:hi], dxi)
        return pieces.modes_at(mode, nint), pieces

    def operator(self, s: int) -> np.ndarray:
        return self.flow.full_step(float(self.times[s + 1] - self.times[s]))

    def recorded(self, s: int) -> bool:
        return True

    def record(self, rec: _Recorder, s0: int, X, Y, U, modes, direct: bool) -> None:
        rec.record(s0, X, Y, U, modes, direct)


# -- discrete time -----------------------------------------------------------------------------
class _DiscreteChain:
    """Discrete-time mode chain (transition matrix) and the one-step recursion."""

    def __init__(self, plan: _Plan, streams: list[_Block], c: int) -> None:
        self.plan, self.streams, self.c = plan, streams, c
        steps = plan.steps
        self.first = int(steps[0])
        self.npoints = int(steps[-1]) - self.first + 1
        self.record_at = np.full(self.npoints, -1, dtype=np.int64)
        self.record_at[steps - self.first] = np.arange(steps.size)
        self.times = (np.arange(self.npoints) + self.first) * plan.dt
        self.times[steps - self.first] = plan.time
        # Every step is a sample time: states can be stored in place.
        self.direct = bool(steps.size == self.npoints)
        self.trans_cum = _cumulative(plan.generator)
        g = plan.G.shape[2] if np.any(plan.G) else 0
        self.noise_dim = g
        self.op = _side_by_side(np.concatenate([plan.A, plan.B, plan.E, plan.G[:, :, :g]], 2))

    def initial_modes(self) -> np.ndarray:
        pi_cum = _cumulative(self.plan.pi0)[None, :]
        mode = np.empty(self.c, dtype=np.int64)
        for b in self.streams:
            mode[b.slice] = _categorical(np.repeat(pi_cum, b.size, 0), b.chain.random(b.size))
        return mode

    def window(self, s0: int, nint: int, mode: np.ndarray, dxi: np.ndarray):
        u = np.empty((nint, self.c))
        for b in self.streams:
            u[:, b.slice] = b.chain.random((nint, b.size))
        modes = np.empty((nint + 1, self.c), dtype=np.int64)
        modes[0] = mode
        for i in range(nint):
            modes[i + 1] = _categorical(self.trans_cum[modes[i]], u[i])
        return modes, None

    def operator(self, s: int) -> np.ndarray:
        return self.op

    def recorded(self, s: int) -> bool:
        return self.record_at[s] >= 0

    def record(self, rec: _Recorder, s0: int, X, Y, U, modes, direct: bool) -> None:
        if direct:
            rec.record(s0, X, Y, U, modes, direct)
            return
        at = self.record_at[s0:s0 + X.shape[0]]
        sel = np.flatnonzero(at >= 0)
        if sel.size:
            rec.record(int(at[sel[0]]), X[sel], None if Y is None else Y[sel],
                       None if U is None else U[sel], modes[sel], False)


# -- merging chunks ----------------------------------------------------------------------------
def _merge(outs, plan: _Plan, n_paths: int, sys: MarkovJumpSystem) -> SimulationResult:
    N, n = plan.A.shape[:2]
    T = plan.time.size
    keys = ("states", "outputs", "inputs", "modes")
    paths: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    events: dict[str, list[np.ndarray]] = {name: [] for name in plan.events}
    counts = np.zeros((N, T), dtype=np.int64)
    total = 0
    mean = np.zeros((n, T))
    m2 = np.zeros((n, n, T))
    for out in outs:
        for name in events:
            events[name].append(out.events[name])
        if plan.return_paths:
            for key in keys:
                paths[key].append(getattr(out, key))
            continue
        counts += out.mode_counts
        # Chan, Golub and LeVeque's pairwise update, block by block in block order.
        for size, mb, m2b in zip(out.block_sizes, out.block_mean, out.block_m2, strict=True):
            new = total + size
            delta = mb - mean
            mean = mean + delta * (size / new)
            m2 = m2 + m2b + np.einsum("it,jt->ijt", delta, delta) * (total * size / new)
            total = new
    arrays = {}
    if plan.return_paths:
        # Chunks store time-major (T, c, ...) arrays; the result exposes (n_paths, ..., T)
        # views of them.
        for key in keys:
            parts = paths[key]
            arrays[key] = (None if parts[0] is None else
                           parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1))
        counts = None
        if arrays["inputs"] is None:
            arrays["inputs"] = np.empty((T, n_paths, 0))
        arrays = {key: None if arr is None else arr.T if arr.ndim == 2 else arr.transpose(1, 2, 0)
                  for key, arr in arrays.items()}
    dist = plan.dist[:, plan.steps - plan.steps[0]] if plan.discrete else plan.dist
    return SimulationResult(
        time=plan.time, states=arrays.get("states"), outputs=arrays.get("outputs"),
        inputs=arrays.get("inputs"), modes=arrays.get("modes"),
        events={name: np.concatenate(v) for name, v in events.items()},
        disturbance=dist,
        n_paths=n_paths, mean=None if plan.return_paths else mean,
        m2=None if plan.return_paths else 0.5 * (m2 + np.swapaxes(m2, 0, 1)),
        mode_counts=counts, state_labels=sys.state_labels,
        output_labels=sys.output_labels,
        input_labels=sys.input_labels if plan.controller is not None else (),
        mode_names=sys.mode_names, sysname=sys.name, output_matrices=plan.C,
    )
