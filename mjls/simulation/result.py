"""The result of a Monte Carlo run: the paths, or their running moments, and their summaries."""

from __future__ import annotations

import html
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import check_int

if TYPE_CHECKING:
    import control

__all__ = ["SimulationResult"]


def mode_counts(modes: np.ndarray, N: int) -> np.ndarray:
    """(N, k) number of paths in each mode, from modes of shape (k, c)."""
    k = modes.shape[0]
    flat = (modes + N * np.arange(k)[:, None]).ravel()
    return np.bincount(flat, minlength=N * k).reshape(k, N).T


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
    mean, std : ndarray, shape (n, T)
        Sample mean and standard deviation (``ddof = 0``) of the state, as properties like
        those of :class:`~mjls.MomentResponse`; :meth:`cov` takes a ``ddof``.
    mean_square : ndarray, shape (T,)
        Sample mean of ``|x(t)|^2``.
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
    >>> res
    SimulationResult: 200 paths, 1 state, 11 times from 0 to 1 (paths kept)
    >>> res.mean.shape, res.std.shape, res.quantile([0.05, 0.95]).shape
    ((1, 11), (1, 11), (2, 1, 11))
    >>> se = res.std[0, -1] / np.sqrt(res.n_paths)      # the exact mean is exp(-1)
    >>> bool(abs(res.mean[0, -1] - np.exp(-1)) < 4 * se)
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
        self._output_matrices = output_matrices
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
            self._mode_counts = mode_counts(self.modes.T, len(self.mode_names))
        return self._mode_counts / self.n_paths

    @property
    def outputs(self) -> np.ndarray | None:
        """Outputs (n_paths, p, T); without a controller computed on first use as ``C_r x``."""
        if self._outputs is None and self.states is not None:
            # (N, n_paths, p, T): every mode's output, then each path's own mode picked
            every = np.einsum("ipn,knt->ikpt", self._output_matrices, self.states)
            pick = self.modes[None, :, None, :]
            self._outputs = np.take_along_axis(every, pick, axis=0)[0]
        return self._outputs

    # -- display -----------------------------------------------------------------------------
    def _summary(self) -> str:
        n = len(self.state_labels)
        kept = "paths kept" if self.states is not None else "moments only"
        label = f" of {self.sysname!r}" if self.sysname else ""
        span = (f" from {self.time[0]:.4g} to {self.time[-1]:.4g}" if self.time.size else "")
        T = self.time.size
        return (f"SimulationResult{label}: {self.n_paths} path{'s' * (self.n_paths != 1)}, "
                f"{n} state{'s' * (n != 1)}, {T} time{'s' * (T != 1)}{span} ({kept})")

    def __repr__(self) -> str:
        return self._summary()

    def _repr_html_(self) -> str:
        rows = "".join(
            f"<tr><td>{html.escape(name)}</td><td>{self.mean[i, -1]:.4g}</td>"
            f"<td>{self.std[i, -1]:.4g}</td></tr>"
            for i, name in enumerate(self.state_labels)
        ) if self.time.size else ""
        return (f"<p>{html.escape(self._summary())}</p>"
                "<table><tr><th>state</th><th>mean at the end</th><th>std at the end</th></tr>"
                f"{rows}</table>")

    # -- summaries ---------------------------------------------------------------------------
    def _require_paths(self, what: str) -> np.ndarray:
        if self.states is None:
            raise ValueError(f"{what} needs the sample paths: simulate with return_paths=True")
        return self.states

    def _check_ddof(self, ddof: int) -> None:
        check_int(ddof, "ddof", 0, self.n_paths - 1)

    @property
    def mean(self) -> np.ndarray:
        """Sample mean of the state, shape (n, T)."""
        return self._mean if self.states is None else self.states.mean(axis=0)

    @property
    def std(self) -> np.ndarray:
        """Sample standard deviation of each state (``ddof = 0``), shape (n, T)."""
        if self.states is not None:
            return self.states.std(axis=0)
        var = np.einsum("iit->it", self._m2) / self.n_paths
        return np.sqrt(np.clip(var, 0.0, None))

    def cov(self, ddof: int = 0) -> np.ndarray:
        """Sample covariance of the state, shape (n, n, T) (``ddof`` as in numpy).

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]], process_noise=1)
        >>> res = mjls.simulate(sys, [0, 1], [0.0], 0, n_paths=100, rng=0)
        >>> res.cov(ddof=1).shape
        (1, 1, 2)
        """
        self._check_ddof(ddof)
        if self.states is None:
            return self._m2 / (self.n_paths - ddof)
        dev = self.states - self.states.mean(axis=0)
        return np.einsum("pit,pjt->ijt", dev, dev) / (self.n_paths - ddof)

    @property
    def mean_square(self) -> np.ndarray:
        """Sample mean of ``|x(t)|^2``, shape (T,)."""
        if self.states is None:
            return np.einsum("iit->t", self._m2) / self.n_paths + np.sum(self._mean**2, axis=0)
        return np.einsum("pit,pit->t", self.states, self.states) / self.n_paths

    def quantile(self, q: Any) -> np.ndarray:
        """Sample quantiles of each state: shape (n, T), or (len(q), n, T) for several ``q``.

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]], process_noise=1)
        >>> res = mjls.simulate(sys, [0, 1], [0.0], 0, n_paths=100, rng=0)
        >>> res.quantile(0.5).shape
        (1, 2)
        """
        from .._validation import real_array

        states = self._require_paths("quantile")
        q_arr = real_array(q, "q")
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

    def plot(self, exact: Any = None, **kwargs: Any) -> control.ControlPlot:
        """Mean and standard-deviation bands per signal; see :func:`mjls.plotting.plot_bands`.

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]], process_noise=1)
        >>> cplt = mjls.simulate(sys, [0, 0.5, 1], [0.0], 0, n_paths=20, rng=0).plot()
        >>> cplt.axes.shape
        (1, 1)
        """
        from ..plotting import plot_bands

        return plot_bands(self, exact, **kwargs)

    def plot_modes(self, path: int = 0, **kwargs: Any) -> control.ControlPlot:
        """Step plot of the mode of one path; see :func:`mjls.plotting.plot_modes`.

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1.0, 0.0, 1.0, [[-1, 1], [1, -1]])
        >>> cplt = mjls.simulate(sys, [0, 1, 2], [1.0], 0, n_paths=2, rng=0).plot_modes(1)
        >>> cplt.axes[0, 0].get_ylabel()
        'mode'
        """
        from ..plotting import plot_modes

        return plot_modes(self, path, **kwargs)
