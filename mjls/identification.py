r"""Perception error models from data: logs, estimators and generator boxes.

The source paper takes the misdetection generator :math:`Q` and the noise intensities
:math:`D_i D_i^T` as known and names this as its main limitation (its concluding
section).  This module estimates both from a *perception log* and turns the statistical
uncertainty into a box of generators over which a design can be made robust.

The perception error model
--------------------------
A detector is in mode :math:`r(t)` (for the adaptive cruise control of the paper:
0 = leader misdetected, 1 = detected), a continuous-time Markov chain with generator
:math:`Q`, ``Q[i, j]`` the rate of jumping from mode ``i`` to mode ``j``.  Its output is
:math:`y = C_i x + D_i \omega` (the paper's model (1); for the ACC (51)-(53)) with white
noise :math:`\omega`.  A sensor sampled every :math:`h` seconds reports the average of
:math:`y` over the sample, so (the noise convention of the theory page) the noise of one
sample is Gaussian with covariance :math:`D_i D_i^T / h`: the *intensity*
:math:`R_i = D_i D_i^T` is the per-sample covariance times :math:`h`.

The log
-------
:class:`PerceptionLog` holds ``time`` (T,), ``mode`` (T,) and optionally ``measurement``
(p, T) and ``truth`` (n, T) (signals along the first axis, time along the second, as in
python-control).  Two readings of the same table are supported:

* a *sampled* log: a sample every ``h`` seconds (uniform times), the mode being the
  detector's flag at that sample;
* an *event* log: one row per change of mode, with the mode held until the next row and
  the last row closing the observation window (the jump times are observed exactly).

:func:`load_log` reads either from a CSV file (one row per sample; columns named by the
caller) and :meth:`PerceptionLog.to_csv` writes one.  Synthetic logs come from the Monte
Carlo engine: :meth:`PerceptionLog.from_simulation` turns a path of :func:`mjls.simulate`
(run with a controller, so that the outputs are the corrupted measurements the controller
saw) into a sampled log, and :func:`simulate_jumps` draws an event log.

Estimating the generator
------------------------
*Event log* (``observation='continuous'``).  With :math:`N_{ij}` the number of observed
``i -> j`` jumps and :math:`T_i` the total time spent in mode ``i``, the log-likelihood
:math:`\sum_{i \ne j} N_{ij} \log q_{ij} - q_{ij} T_i` is maximised in closed form by
:math:`\hat q_{ij} = N_{ij} / T_i` (Albert 1962; Guttorp 1995, ch. 3).  Its
observed Fisher information is :math:`N_{ij} / q_{ij}^2`, so
:math:`\mathrm{var}\,\hat q_{ij} \approx \hat q_{ij}^2 / N_{ij}` and, on the log scale,
:math:`\mathrm{var} \log \hat q_{ij} \approx 1 / N_{ij}`.  The interval
:math:`\hat q_{ij} \exp(\pm z / \sqrt{N_{ij}})` is used (it stays positive).

*Sampled log* (``observation='sampled'``).  Consecutive samples are draws of the
transition matrix :math:`P(h) = e^{Qh}`; with :math:`n_{ij}` the number of consecutive
pairs ``(i, j)`` the log-likelihood is :math:`\sum_{ij} n_{ij} \log [e^{Qh}]_{ij}`
(Bladt and Sørensen 2005).  It is maximised over the log-rates :math:`\theta_{ij} = \log
q_{ij}` by L-BFGS-B with the exact gradient (the adjoint of the Fréchet derivative of the
matrix exponential), started from the matrix logarithm of the empirical transition
matrix projected onto generators (negative off-diagonal rates raised to a floor, the
diagonal reset to minus the row sum), or, when that logarithm is not a real matrix, from
the jump-count estimate :math:`n_{ij} / (h \sum_j n_{ij})`.  Intervals come from the
observed information (forward differences of the exact gradient in :math:`\theta`, again on
the log scale) or from a seeded parametric bootstrap.  A log so coarsely sampled that the
fitted chain forgets its mode within one sample is refused (``RATE_CEILING``).

A rate never observed in an event log is estimated as 0, and so is a sampled rate whose
estimate reaches the floor ``RATE_FLOOR / duration``; its interval is
:math:`[0, -\log(\alpha/2) / T_i]`, the exact (Garwood 1936) Poisson upper bound for zero
events in the exposure :math:`T_i`.  (A rate that is exactly zero can still show a few
``i -> j`` pairs in a sampled log, two jumps within one sample; it then gets a small
positive estimate whose log-scale interval excludes 0.  Check ``counts`` when a rate may
be structurally zero.)  Intervals are per rate: for a box that covers all
``k`` rates at once with probability at least about ``confidence``, pass
``simultaneous=True`` (Bonferroni: each rate at level ``1 - (1 - confidence) / k``).

Estimating the noise
--------------------
With ground truth, the residuals :math:`e_k = y_k - C_{r_k} x_k` of the :math:`n_i`
samples in mode ``i`` are independent :math:`N(0, R_i / h)`, so
:math:`\hat R_i = (h / n_i) \sum_k e_k e_k^T` is the maximum-likelihood intensity and
:math:`n_i \hat R_{i,jj} / R_{i,jj} \sim \chi^2(n_i)` gives exact intervals for its
diagonal.

Designs that survive a wrong generator
--------------------------------------
A :class:`GeneratorBox` holds elementwise bounds on the off-diagonal rates.  Every
generator whose rates lie in the box is a convex combination of the box's vertices, and
the generator is affine in the rates.  The synthesis conditions of the paper are affine in
:math:`Q` once the decision variables are fixed: with :math:`S_i = P_i^{-1}` the condition
(paper eq. 18, 23)

.. math::

    S_i A_i^T + A_i S_i + C_i^T F_i^T B_i^T + B_i F_i C_i
    + S_i \Big[\sum_j q_{ij} S_j^{-1}\Big] S_i < 0

is affine in row ``i`` of :math:`Q`, and the LMI (24) is equivalent to it by a Schur
complement for every generator.  If the LMIs hold at every vertex with *common*
:math:`S, F, Y`, then (23) holds at every vertex, hence (a convex combination of negative
definite matrices being negative definite) at every generator of the box, hence (24)
holds there too: the common gains :math:`K_i = F_i Y_i^{-1}` and the common Lyapunov
matrices :math:`P_i = S_i^{-1}` certify mean-square stability (and, for PGC, the decay
rate) over the whole box.  The same holds for the PGC constraints, whose other terms do
not involve :math:`Q`.  This is the polytopic-uncertainty argument of Boyd, El Ghaoui,
Feron and Balakrishnan (1994, ch. 5) applied to the mode-coupling term.
``mjls.ssc_synthesis`` and ``mjls.pgc_synthesis`` take the vertices through their
``generators=`` keyword, for example
``mjls.pgc_synthesis(sys.with_generator(box.nominal), 0.8, 0.1, 1, generators=box.vertices())``.

Because mode ``i``'s condition involves only row ``i`` of :math:`Q` and the box is a
product of per-row boxes, it suffices that every corner of every row's box appears in
*some* vertex generator: :meth:`GeneratorBox.vertices` with ``by_row=True`` returns
:math:`\max_i 2^{k_i}` generators instead of :math:`2^{\sum_i k_i}` (``k_i`` uncertain
rates in row ``i``); the synthesis imposes each distinct row's LMI once either way, so
both give the same design.  That reduction holds for the synthesis conditions; the exact
mean-square test couples the rows, so check a design with it at :meth:`vertices` (all of
them) and at interior points (:meth:`GeneratorBox.sample`).

References
----------
A. Albert (1962), Estimating the infinitesimal generator of a continuous time, finite state
Markov process, *Ann. Math. Statist.* 33(2), 727-753.
M. Bladt and M. Sørensen (2005), Statistical inference for discretely observed Markov jump
processes, *J. R. Statist. Soc. B* 67(3), 395-410.
S. Boyd, L. El Ghaoui, E. Feron and V. Balakrishnan (1994), *Linear Matrix Inequalities in
System and Control Theory*, SIAM.
F. Garwood (1936), Fiducial limits for the Poisson distribution, *Biometrika* 28, 437-442.
P. Guttorp (1995), *Stochastic Modeling of Scientific Data*, Chapman & Hall.
C. Van Loan (1978), Computing integrals involving the matrix exponential, *IEEE Trans.
Automat. Control* 23(3), 395-404.
"""

from __future__ import annotations

import csv
import itertools
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats

from ._chain import sample_on_grid, sample_path
from ._validation import (
    as_matrix,
    as_mode_stack,
    check_distribution,
    check_generator,
    check_positive,
)
from .model import MarkovJumpSystem
from .simulation import SimulationResult

__all__ = [
    "GeneratorBox",
    "GeneratorFit",
    "NoiseFit",
    "PerceptionLog",
    "fit_generator",
    "fit_noise",
    "generator_box",
    "load_log",
    "simulate_jumps",
]

#: Largest relative deviation of a time step from the mean step for a log to count as
#: uniformly sampled.
SAMPLE_RTOL = 1e-3

#: Sampled fits search rates in [RATE_FLOOR / duration, RATE_CEILING / h]: below the floor
#: a rate predicts far fewer than one jump over the whole log (it is reported as 0).  When a
#: rate, or the fastest relaxation rate of the fitted chain (largest -Re of an eigenvalue of
#: Q), reaches RATE_CEILING / h, the chain forgets its mode within one sample up to a
#: factor exp(-10) = 5e-5 and the rates are not identifiable: the fit raises.
RATE_FLOOR = 1e-6
RATE_CEILING = 10.0

#: The observed information counts as singular below this ratio of its extreme eigenvalues.
INFORMATION_RCOND = 1e-8

#: Step in log-rate of the finite differences that give the observed information.
HESSIAN_STEP = 1e-6

#: Most vertices :meth:`GeneratorBox.vertices` returns before asking for ``by_row=True``.
MAX_VERTICES = 1024


# -- the log ---------------------------------------------------------------------------


def _position(k: int, first_line: int | None) -> str:
    return f"index {k}" if first_line is None else f"line {k + first_line}"


def _check_time(value: Any, first_line: int | None = None) -> np.ndarray:
    try:
        t = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"time must be a 1-D array of numbers, got {value!r:.60}") from None
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time must be a 1-D array of at least 2 times, got shape {t.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        where = _position(bad[0], first_line)
        raise ValueError(f"time must be finite, got {t[bad[0]]} at {where}")
    steps = np.flatnonzero(np.diff(t) <= 0)
    if steps.size:
        k = steps[0] + 1
        raise ValueError(
            f"time must be strictly increasing: {_position(k, first_line)} (t = {t[k]:g}) "
            f"does not come after {_position(k - 1, first_line)} (t = {t[k - 1]:g})"
        )
    return t


def _signals(value: Any, name: str, T: int) -> np.ndarray | None:
    if value is None:
        return None
    arr = as_matrix(value, name)
    if arr.shape[1] != T:
        raise ValueError(
            f"{name} must have shape (signals, {T}) (one column per time), got shape "
            f"{arr.shape}"
        )
    return arr


def _names(value: Any, count: int, name: str, prefix: str) -> tuple[str, ...]:
    if value is None:
        return tuple(f"{prefix}[{k}]" for k in range(count))
    names = tuple(value) if not isinstance(value, str) else (value,)
    if len(names) != count or not all(isinstance(s, str) and s for s in names):
        raise ValueError(f"{name} must be {count} non-empty strings, got {value!r}")
    if len(set(names)) != count:
        raise ValueError(f"{name} must be distinct, got {value!r}")
    return names


@dataclass(frozen=True, eq=False)
class PerceptionLog:
    """A detector log: times, mode flags and optionally measurements and ground truth.

    Parameters
    ----------
    time : array_like, shape (T,)
        Strictly increasing times in seconds (T >= 2).
    mode : array_like of int, shape (T,)
        Mode at each time, an integer in ``0 .. N-1`` (for the ACC: 0 = misdetected,
        1 = detected; a boolean detection flag reads as 0 and 1).  In an event log the
        mode holds until the next row.
    measurement : array_like, shape (p, T), optional
        Measured outputs ``y`` at each time.
    truth : array_like, shape (n, T), optional
        Ground-truth state ``x`` at each time (from a reference sensor or a simulation).
    mode_names : sequence of str, optional
        Names of the N modes; fixes N (default: ``'0'``, ``'1'``, ... up to the largest
        mode seen).
    measurement_names, truth_names : sequence of str, optional
        Column names (default ``y[k]`` and ``x[k]``).

    Attributes
    ----------
    nmodes : int
        Number of modes N.
    dt : float or None
        The sample period when the times are uniform (to ``SAMPLE_RTOL``), else None.
    duration : float
        ``time[-1] - time[0]``.

    Raises
    ------
    ValueError
        For unsorted or non-finite times, mode values that are not integers in range,
        NaN or infinite signals, or shapes that do not match ``time``.

    Examples
    --------
    >>> import mjls
    >>> log = mjls.PerceptionLog(time=[0.0, 0.1, 0.2, 0.3], mode=[1, 1, 0, 1],
    ...                          mode_names=["misdetected", "detected"])
    >>> log.nmodes, round(log.dt, 3), round(log.duration, 3)
    (2, 0.1, 0.3)
    """

    time: np.ndarray
    mode: np.ndarray
    measurement: np.ndarray | None = None
    truth: np.ndarray | None = None
    mode_names: tuple[str, ...] | None = None
    measurement_names: tuple[str, ...] | None = None
    truth_names: tuple[str, ...] | None = None
    _first_line: int | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        t = _check_time(self.time, self._first_line)
        mode = np.asarray(self.mode)
        if mode.shape != t.shape:
            raise ValueError(f"mode must have shape {t.shape} like time, got shape {mode.shape}")
        if not (np.issubdtype(mode.dtype, np.integer) or mode.dtype == bool):
            as_float = np.asarray(mode, dtype=float)
            if not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float)):
                raise ValueError(f"mode must hold integer mode indices, got dtype {mode.dtype}")
            mode = as_float
        mode = mode.astype(int)
        if np.any(mode < 0):
            k = int(np.flatnonzero(mode < 0)[0])
            where = _position(k, self._first_line)
            raise ValueError(f"mode must be >= 0, got {mode[k]} at {where}")
        if self.mode_names is None:
            names = tuple(str(k) for k in range(int(mode.max()) + 1))
        else:
            names = _names(self.mode_names, len(tuple(self.mode_names)), "mode_names", "")
        if np.any(mode >= len(names)):
            k = int(np.flatnonzero(mode >= len(names))[0])
            raise ValueError(
                f"mode must be below the number of modes {len(names)} (mode_names = "
                f"{list(names)}), got {mode[k]} at {_position(k, self._first_line)}"
            )
        y = _signals(self.measurement, "measurement", t.size)
        x = _signals(self.truth, "truth", t.size)
        for arr in (t, mode, y, x):
            if arr is not None:
                arr.setflags(write=False)
        set_(self, "time", t)
        set_(self, "mode", mode)
        set_(self, "measurement", y)
        set_(self, "truth", x)
        set_(self, "mode_names", names)
        set_(self, "measurement_names", None if y is None else _names(
            self.measurement_names, y.shape[0], "measurement_names", "y"))
        set_(self, "truth_names", None if x is None else _names(
            self.truth_names, x.shape[0], "truth_names", "x"))

    def __len__(self) -> int:
        return self.time.size

    @property
    def nmodes(self) -> int:
        """Number of modes N."""
        return len(self.mode_names)

    @property
    def duration(self) -> float:
        """Length of the log in seconds."""
        return float(self.time[-1] - self.time[0])

    @property
    def dt(self) -> float | None:
        """Sample period if the times are uniform (to ``SAMPLE_RTOL``), else None."""
        h = self.duration / (self.time.size - 1)
        if np.max(np.abs(np.diff(self.time) - h)) > SAMPLE_RTOL * h:
            return None
        return h

    @classmethod
    def from_simulation(cls, result: SimulationResult, path: int = 0) -> PerceptionLog:
        """One path of :func:`mjls.simulate` as a log.

        With a controller, ``result.outputs`` are the corrupted measurements the
        controller received (white-noise convention) and become ``measurement``; without
        one they are noise-free and are left out.  The states are the ground truth.

        Parameters
        ----------
        result : SimulationResult
            From :func:`mjls.simulate` with ``return_paths=True``.
        path : int
            Which sample path.

        Returns
        -------
        PerceptionLog

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(
        ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
        ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
        >>> ctrl = mjls.StaticGain([[[0, -2.52]], [[-2.61, -1.76]]], sample_period=0.05)
        >>> res = mjls.simulate(sys, np.arange(0, 60, 0.05), [-5, -4], 1, rng=0,
        ...                     controller=ctrl)
        >>> log = mjls.PerceptionLog.from_simulation(res)
        >>> log.measurement.shape, log.truth.shape, log.mode_names
        ((2, 1200), (2, 1200), ('0', '1'))
        """
        if not isinstance(result, SimulationResult):
            raise ValueError(f"result must be a SimulationResult, got {type(result).__name__}")
        if result.states is None:
            raise ValueError("result has no sample paths: simulate with return_paths=True")
        if not isinstance(path, (int, np.integer)) or not 0 <= path < result.n_paths:
            raise ValueError(f"path must be an integer in 0..{result.n_paths - 1}, got {path!r}")
        measured = result.inputs.shape[1] > 0
        return cls(
            result.time, result.modes[path],
            result.outputs[path] if measured else None, result.states[path],
            mode_names=result.mode_names,
            measurement_names=result.output_labels if measured else None,
            truth_names=result.state_labels,
        )

    def to_csv(self, path: str | os.PathLike) -> None:
        """Write the log as CSV: ``time``, ``mode`` (by name), measurements, truth.

        Examples
        --------
        >>> import os, tempfile, mjls
        >>> log = mjls.PerceptionLog([0.0, 0.5, 1.0], [0, 1, 1],
        ...                          measurement=[[0.1, 0.2, 0.3]], measurement_names=["gap"])
        >>> path = os.path.join(tempfile.mkdtemp(), "log.csv")
        >>> log.to_csv(path)
        >>> print(open(path).read().splitlines()[1])
        0.0,0,0.1
        """
        columns = [("time", self.time), ("mode", None)]
        for names, arr in ((self.measurement_names, self.measurement),
                           (self.truth_names, self.truth)):
            if arr is not None:
                columns += list(zip(names, arr, strict=True))
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow([name for name, _ in columns])
            for k in range(self.time.size):
                writer.writerow([self.mode_names[self.mode[k]] if arr is None else repr(
                    float(arr[k])) for _, arr in columns])


def load_log(
    path: str | os.PathLike,
    *,
    time: str = "time",
    mode: str = "mode",
    measurement: Sequence[str] = (),
    truth: Sequence[str] = (),
    mode_names: Sequence[str] | None = None,
    delimiter: str = ",",
) -> PerceptionLog:
    """Read a perception log from a CSV file with a header row.

    Parameters
    ----------
    path : str or path-like
        The CSV file, one row per sample (or per mode change for an event log).
    time, mode : str
        Names of the time column (seconds) and of the mode column.
    measurement, truth : sequence of str
        Names of the measured-output columns and of the ground-truth state columns, in
        order (empty: not read).
    mode_names : sequence of str, optional
        The mode labels used in the mode column, in mode order (e.g.
        ``["misdetected", "detected"]`` or ``["0", "1"]``).  Without it the column must
        hold non-negative integers.
    delimiter : str
        Field separator.

    Returns
    -------
    PerceptionLog

    Raises
    ------
    ValueError
        If a column is missing, a cell is empty, not a number, NaN or infinite, a mode
        label is unknown, or times are not strictly increasing; the message names the
        file, the line and the column.

    Examples
    --------
    >>> import os, tempfile, mjls
    >>> path = os.path.join(tempfile.mkdtemp(), "log.csv")
    >>> _ = open(path, "w").write("time,flag,d\\n0,lost,1.5\\n0.1,seen,1.4\\n0.2,seen,1.2\\n")
    >>> log = mjls.load_log(path, mode="flag", measurement=["d"],
    ...                     mode_names=["lost", "seen"])
    >>> log.mode.tolist(), log.measurement.shape
    ([0, 1, 1], (1, 3))
    >>> mjls.load_log(path, mode="flag", mode_names=["lost", "found"])
    Traceback (most recent call last):
    ...
    ValueError: ...log.csv, line 3, column 'flag': unknown mode label 'seen'; expected ...
    """
    where = os.fspath(path)
    labels = None if mode_names is None else _names(mode_names, len(tuple(mode_names)),
                                                    "mode_names", "")
    with open(path, newline="") as handle:
        reader = csv.reader(handle, delimiter=delimiter)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{where}: the file is empty; expected a header row")
        header = [h.strip() for h in header]
        rows = list(reader)
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ValueError(f"{where}: duplicated column name(s) {dup} in the header")
    wanted = [time, mode, *measurement, *truth]
    missing = [c for c in wanted if c not in header]
    if missing:
        raise ValueError(
            f"{where}: missing column(s) {', '.join(repr(c) for c in missing)}; the header "
            f"has {', '.join(repr(c) for c in header)}"
        )
    if len(rows) < 2:
        raise ValueError(f"{where}: a log needs at least 2 data rows, got {len(rows)}")
    index = {c: header.index(c) for c in wanted}

    def cell(k: int, column: str) -> str:
        row = rows[k]
        if len(row) != len(header):
            raise ValueError(
                f"{where}, line {k + 2}: expected {len(header)} fields like the header, "
                f"got {len(row)}"
            )
        text = row[index[column]].strip()
        if not text:
            raise ValueError(f"{where}, line {k + 2}, column {column!r}: empty cell")
        return text

    def number(k: int, column: str) -> float:
        text = cell(k, column)
        try:
            value = float(text)
        except ValueError:
            raise ValueError(
                f"{where}, line {k + 2}, column {column!r}: {text!r} is not a number"
            ) from None
        if not np.isfinite(value):
            raise ValueError(
                f"{where}, line {k + 2}, column {column!r}: {text} is not allowed (NaN or "
                "infinite); drop or repair the row"
            )
        return value

    def mode_index(k: int) -> int:
        text = cell(k, mode)
        if labels is not None:
            if text not in labels:
                raise ValueError(
                    f"{where}, line {k + 2}, column {mode!r}: unknown mode label {text!r}; "
                    f"expected one of {', '.join(repr(s) for s in labels)}"
                )
            return labels.index(text)
        if not text.isdigit():
            raise ValueError(
                f"{where}, line {k + 2}, column {mode!r}: mode label {text!r} is not a "
                "non-negative integer; pass mode_names= to use text labels"
            )
        return int(text)

    K = len(rows)
    t = np.array([number(k, time) for k in range(K)])
    modes = np.array([mode_index(k) for k in range(K)], dtype=int)

    def block(columns: Sequence[str]) -> np.ndarray | None:
        if not columns:
            return None
        return np.array([[number(k, c) for k in range(K)] for c in columns])

    try:
        return PerceptionLog(
            t, modes, block(measurement), block(truth), mode_names=labels,
            measurement_names=tuple(measurement) or None, truth_names=tuple(truth) or None,
            _first_line=2,
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


# -- simulated logs --------------------------------------------------------------------


def _check_ctime(sys: Any, name: str = "sys") -> MarkovJumpSystem:
    if not isinstance(sys, MarkovJumpSystem):
        raise ValueError(f"{name} must be a MarkovJumpSystem, got {type(sys).__name__}")
    if not sys.isctime():
        raise ValueError(
            f"{name} must be a continuous-time system (dt = 0): the perception error model "
            f"is a rate matrix and white measurement noise, got dt = {sys.dt}"
        )
    return sys


def _start_distribution(sys: MarkovJumpSystem, initial_mode: Any) -> np.ndarray:
    if initial_mode is None:
        return sys.stationary_distribution()
    return check_distribution(initial_mode, sys.nmodes, "initial_mode")


def simulate_jumps(
    sys: MarkovJumpSystem,
    duration: float,
    *,
    initial_mode: int | Sequence[float] | None = None,
    rng: int | np.random.Generator | None = None,
) -> PerceptionLog:
    """Simulate an event log: the exact jump times of the mode chain of ``sys``.

    Holding times are exponential with rate ``-Q[i, i]`` and the next mode is drawn with
    probabilities ``Q[i, j] / -Q[i, i]``, so the path is exact (no time step).

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous-time system whose generator drives the modes.
    duration : float
        Length of the observation window [0, duration] in seconds.
    initial_mode : int or array_like, optional
        Mode at time 0, or a distribution to draw it from (default: stationary).
    rng : int or numpy.random.Generator, optional
        Seed or generator.

    Returns
    -------
    PerceptionLog
        One row at time 0, one per jump, and a last row at ``duration`` closing the
        window; read it with ``fit_generator(log, observation='continuous')``.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(0, 0, 1, [[-4, 4], [0.5, -0.5]])
    >>> log = mjls.simulate_jumps(sys, 60.0, initial_mode=1, rng=0)
    >>> float(log.time[0]), float(log.time[-1]), int(log.mode[0])
    (0.0, 60.0, 1)
    >>> bool(all(log.mode[1:-1] != log.mode[:-2]))  # every inner row is a jump
    True
    """
    sys = _check_ctime(sys)
    duration = check_positive(duration, "duration")
    rng = np.random.default_rng(rng)
    times, modes = sample_path(sys.generator, 0.0, duration, _start_distribution(
        sys, initial_mode), rng)
    return PerceptionLog(
        np.append(times, duration), np.append(modes, modes[-1]), mode_names=sys.mode_names
    )


# -- the generator ---------------------------------------------------------------------


def _sample_period(log: PerceptionLog, purpose: str) -> float:
    h = log.dt
    if h is None:
        steps = np.diff(log.time)
        raise ValueError(
            f"{purpose} needs a uniformly sampled log (steps within {SAMPLE_RTOL:g} of the "
            f"mean), got steps from {steps.min():g} to {steps.max():g} s"
        )
    return h


@dataclass(frozen=True, eq=False)
class GeneratorFit:
    """A fitted generator with confidence intervals (from :func:`fit_generator`).

    Attributes
    ----------
    generator : ndarray, shape (N, N)
        Maximum-likelihood generator ``Q`` (``Q[i, j]``: rate i -> j).
    lower, upper : ndarray, shape (N, N)
        Confidence bounds of each off-diagonal rate; on the diagonal the bounds that the
        row sums imply (``lower[i, i] = -sum_j upper[i, j]``).
    stderr : ndarray, shape (N, N)
        Standard errors (the diagonal from the covariance of the row's rates).
    covariance : ndarray, shape (k, k)
        Covariance of the off-diagonal rates in the order of ``pairs``.
    pairs : tuple of (int, int)
        The off-diagonal positions, row by row.
    counts : ndarray of int, shape (N, N)
        Observed transitions: jumps ``i -> j`` (event log) or consecutive sample pairs
        (sampled log, diagonal included).
    exposure : ndarray, shape (N,)
        Time spent in each mode (``h`` times the samples in it for a sampled log).
    loglik : float
        Maximised log-likelihood.
    observation : {'continuous', 'sampled'}
    interval : {'fisher', 'bootstrap'}
    confidence : float
        Level of each rate's interval (``simultaneous`` already applied).
    dt : float or None
        Sample period of a sampled log.

    Examples
    --------
    >>> import mjls
    >>> log = mjls.PerceptionLog([0, 1, 3, 3.5, 6], [0, 1, 0, 1, 1])  # an event log
    >>> fit = mjls.fit_generator(log, observation="continuous")
    >>> fit.counts.tolist(), fit.exposure.tolist()
    ([[0, 2], [1, 0]], [1.5, 4.5])
    >>> print(fit.generator.round(3))
    [[-1.333  1.333]
     [ 0.222 -0.222]]
    """

    generator: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    stderr: np.ndarray
    covariance: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    counts: np.ndarray
    exposure: np.ndarray
    loglik: float
    observation: str
    interval: str
    confidence: float
    dt: float | None

    def __str__(self) -> str:
        lines = [f"Generator fit ({self.observation} observation, {self.interval} "
                 f"intervals at {100 * self.confidence:.4g} %):"]
        for i, j in self.pairs:
            lines.append(f"  q[{i},{j}] = {self.generator[i, j]:.4g}  "
                         f"[{self.lower[i, j]:.4g}, {self.upper[i, j]:.4g}]")
        return "\n".join(lines)


def _off_diagonal(N: int) -> tuple[tuple[int, int], ...]:
    return tuple((i, j) for i in range(N) for j in range(N) if i != j)


def _assemble(N: int, pairs: Sequence[tuple[int, int]], rates: np.ndarray) -> np.ndarray:
    Q = np.zeros((N, N))
    if pairs:
        Q[tuple(np.array(pairs).T)] = rates
    np.fill_diagonal(Q, -Q.sum(axis=1))
    return Q


def _diagonal_bounds(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, up = lower.copy(), upper.copy()
    off = ~np.eye(lo.shape[0], dtype=bool)
    np.fill_diagonal(lo, -np.where(off, upper, 0).sum(axis=1))
    np.fill_diagonal(up, -np.where(off, lower, 0).sum(axis=1))
    return lo, up


def _continuous_stats(log: PerceptionLog) -> tuple[np.ndarray, np.ndarray]:
    N = log.nmodes
    held = np.bincount(log.mode[:-1], weights=np.diff(log.time), minlength=N)
    counts = np.zeros((N, N), dtype=int)
    np.add.at(counts, (log.mode[:-1], log.mode[1:]), 1)
    np.fill_diagonal(counts, 0)
    return counts, held


def _sampled_counts(modes: np.ndarray, N: int) -> np.ndarray:
    return np.bincount(modes[:-1] * N + modes[1:], minlength=N * N).reshape(N, N)


def _check_exposure(exposure: np.ndarray, names: Sequence[str]) -> None:
    empty = np.flatnonzero(exposure <= 0)
    if empty.size:
        i = empty[0]
        raise ValueError(
            f"log never occupies mode {i} ({names[i]!r}) before its last row: the rates out "
            "of that mode cannot be estimated"
        )


def _sampled_loglik(
    theta: np.ndarray, counts: np.ndarray, h: float, pairs
) -> tuple[float, np.ndarray]:
    """Log-likelihood sum n_ij log [expm(Q h)]_ij and its gradient in theta = log q."""
    N = counts.shape[0]
    q = np.exp(theta)
    A = _assemble(N, pairs, q) * h
    P = scipy.linalg.expm(A)
    seen = counts > 0
    if np.any(P[seen] <= 0):
        return -np.inf, np.zeros_like(theta)
    ll = float(np.sum(counts[seen] * np.log(P[seen])))
    W = np.where(seen, counts / np.where(seen, P, 1.0), 0.0)
    # d ll = <W, L(A)[h dQ]> = <h L(A^T)[W], dQ> with L the Frechet derivative of expm;
    # L(A^T)[W] is the upper-right block of expm([[A^T, W], [0, A^T]]) (Van Loan 1978).
    block = np.block([[A.T, W], [np.zeros((N, N)), A.T]])
    G = h * scipy.linalg.expm(block)[:N, N:]
    rows, cols = np.array(pairs).T
    return ll, q * (G[rows, cols] - G[rows, rows])


def _sampled_start(counts: np.ndarray, h: float, lo: float, hi: float, pairs) -> np.ndarray:
    """Documented starting rates: log of the empirical transition matrix, else counts."""
    P = counts / counts.sum(axis=1, keepdims=True)
    eig = np.linalg.eigvals(P)
    rows, cols = np.array(pairs).T
    if not np.any((np.abs(eig.imag) < 1e-12) & (eig.real <= 1e-12)):
        L = scipy.linalg.logm(P)
        if np.max(np.abs(np.imag(L))) < 1e-9 * max(1.0, np.max(np.abs(L))):
            return np.clip(np.real(L)[rows, cols] / h, lo, hi)
    return np.clip(counts[rows, cols] / (h * counts.sum(axis=1)[rows]), lo, hi)


def _fit_sampled(counts: np.ndarray, h: float, duration: float):
    N = counts.shape[0]
    pairs = _off_diagonal(N)
    lo, hi = RATE_FLOOR / duration, RATE_CEILING / h
    theta0 = np.log(_sampled_start(counts, h, lo, hi, pairs))
    scale = counts.sum()

    def objective(theta):
        ll, g = _sampled_loglik(theta, counts, h, pairs)
        return -ll / scale, -g / scale

    res = scipy.optimize.minimize(
        objective, theta0, jac=True, method="L-BFGS-B",
        bounds=[(np.log(lo), np.log(hi))] * len(pairs),
        options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 2000},
    )
    theta = res.x
    at_floor = theta <= np.log(lo) + 1e-6
    free = ~at_floor
    if not res.success and np.max(np.abs(res.jac[free]), initial=0.0) > 1e-6:
        raise RuntimeError(f"maximising the sampled likelihood failed: {res.message}")
    rates = np.where(at_floor, 0.0, np.exp(theta))
    relaxation = -np.min(np.linalg.eigvals(_assemble(N, pairs, rates)).real) * h
    if relaxation >= RATE_CEILING * (1 - 1e-6) or np.any(theta >= np.log(hi) - 1e-6):
        raise ValueError(
            f"the estimate forgets its mode within one sample (fastest relaxation rate times "
            f"h = {relaxation:.3g}, limit RATE_CEILING = {RATE_CEILING:g}): the log is sampled "
            "too coarsely to identify the rates"
        )
    return rates, theta, free, -float(res.fun) * scale


def _observed_information(theta: np.ndarray, free: np.ndarray, counts, h, pairs) -> np.ndarray:
    """Minus the Hessian of the sampled log-likelihood in the free log-rates.

    Forward differences of the exact gradient (step ``HESSIAN_STEP`` in log-rate, a
    relative error of that order in the information, far below its sampling error).
    """
    idx = np.flatnonzero(free)

    def gradient(z: np.ndarray) -> np.ndarray:
        full = theta.copy()
        full[idx] = z
        return _sampled_loglik(full, counts, h, pairs)[1][idx]

    H = -np.atleast_2d(scipy.optimize.approx_fprime(theta[idx], gradient, HESSIAN_STEP))
    return (H + H.T) / 2


def fit_generator(
    log: PerceptionLog,
    *,
    observation: Literal["sampled", "continuous"] = "sampled",
    confidence: float = 0.95,
    simultaneous: bool = False,
    interval: Literal["fisher", "bootstrap"] = "fisher",
    n_boot: int = 200,
    rng: int | np.random.Generator | None = None,
) -> GeneratorFit:
    r"""Maximum-likelihood generator of the mode chain, with confidence intervals.

    Parameters
    ----------
    log : PerceptionLog
        The detector log (only ``time`` and ``mode`` are used).
    observation : {'sampled', 'continuous'}
        ``'sampled'``: the mode is observed every ``h`` seconds (uniform times) and the
        likelihood of :math:`e^{Qh}` is maximised numerically.  ``'continuous'``: an event
        log whose rows are the exact jump times (mode held until the next row, last row
        closing the window); closed form :math:`N_{ij} / T_i`.
    confidence : float
        Level of the intervals, in (0, 1).
    simultaneous : bool
        Widen each rate's interval to level ``1 - (1 - confidence) / k`` (Bonferroni over
        the ``k = N (N - 1)`` rates) so that the box they form covers all rates together
        with probability at least about ``confidence``.
    interval : {'fisher', 'bootstrap'}
        ``'fisher'``: log-scale Wald intervals from the observed information (closed form
        for an event log, numerical Hessian for a sampled one).  ``'bootstrap'``:
        percentile intervals over ``n_boot`` logs of the same length simulated from the
        estimate and refitted with the same estimator.
    n_boot : int
        Bootstrap replicates.
    rng : int or numpy.random.Generator, optional
        Seed for the bootstrap.

    Returns
    -------
    GeneratorFit

    Raises
    ------
    ValueError
        If a mode is never occupied, a sampled log is not uniform, a rate is beyond
        ``RATE_CEILING / h``, or an argument is out of range.
    RuntimeError
        If the numerical maximisation fails.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(0, 0, 1, [[-4, 4], [0.5, -0.5]])
    >>> events = mjls.simulate_jumps(sys, 2000.0, initial_mode=1, rng=1)
    >>> print(mjls.fit_generator(events, observation="continuous"))
    Generator fit (continuous observation, fisher intervals at 95 %):
      q[0,1] = 3.925  [3.676, 4.192]
      q[1,0] = 0.5006  [0.4688, 0.5347]

    The same chain sampled at 10 Hz (a simulation of ``sys`` gives the modes); the
    standard errors are about 5 %:

    >>> import numpy as np
    >>> res = mjls.simulate(sys, np.arange(0, 1000, 0.1), [0.0], 1, rng=1)
    >>> fit = mjls.fit_generator(mjls.PerceptionLog.from_simulation(res))
    >>> int(fit.counts.sum()), round(fit.dt, 6)
    (9999, 0.1)
    >>> bool(np.all(np.abs(fit.generator / sys.generator - 1) < 0.25))
    True
    """
    if not isinstance(log, PerceptionLog):
        raise ValueError(f"log must be a PerceptionLog, got {type(log).__name__}")
    if observation not in ("sampled", "continuous"):
        raise ValueError(f"observation must be 'sampled' or 'continuous', got {observation!r}")
    if interval not in ("fisher", "bootstrap"):
        raise ValueError(f"interval must be 'fisher' or 'bootstrap', got {interval!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if interval == "bootstrap" and (not isinstance(n_boot, (int, np.integer)) or n_boot < 20):
        raise ValueError(f"n_boot must be an integer >= 20, got {n_boot!r}")
    N = log.nmodes
    if N < 2:
        raise ValueError("log has a single mode: there are no rates to estimate")
    pairs = _off_diagonal(N)
    k = len(pairs)
    level = 1 - (1 - confidence) / k if simultaneous else confidence
    alpha = 1 - level
    z = scipy.stats.norm.ppf(1 - alpha / 2)
    rows, cols = np.array(pairs).T

    if observation == "continuous":
        h = None
        counts, exposure = _continuous_stats(log)
        _check_exposure(exposure, log.mode_names)
        rates = counts[rows, cols] / exposure[rows]
        positive = rates > 0
        ll = float(np.sum(counts[rows, cols][positive] * np.log(rates[positive]))
                   - np.sum(rates * exposure[rows]))
        cov = np.diag(counts[rows, cols] / exposure[rows] ** 2)
        se_log = np.where(positive, 1 / np.sqrt(np.maximum(counts[rows, cols], 1)), np.inf)
    else:
        h = _sample_period(log, "observation='sampled'")
        counts = _sampled_counts(log.mode, N)
        exposure = h * counts.sum(axis=1)
        _check_exposure(exposure, log.mode_names)
        rates, theta, free, ll = _fit_sampled(counts, h, log.duration)
        positive = free
        cov = np.zeros((k, k))
        se_log = np.full(k, np.inf)
        if interval == "fisher" and np.any(free):
            H = _observed_information(theta, free, counts, h, pairs)
            eig = np.linalg.eigvalsh(H)
            if eig[0] <= INFORMATION_RCOND * eig[-1]:
                raise ValueError(
                    "the observed information of the sampled likelihood is singular (smallest "
                    f"to largest eigenvalue {eig[0] / eig[-1]:.2g}): some combination of rates "
                    "is not identifiable from this log"
                )
            cov_theta = np.linalg.inv(H)
            idx = np.flatnonzero(free)
            se_log[idx] = np.sqrt(np.diag(cov_theta))
            cov[np.ix_(idx, idx)] = cov_theta * np.outer(rates[idx], rates[idx])

    spread = np.exp(z * np.where(positive, se_log, 0.0))
    lower = np.where(positive, rates / spread, 0.0)
    upper = np.where(positive, rates * spread, -np.log(alpha / 2) / exposure[rows])
    if interval == "bootstrap":
        Q = _assemble(N, pairs, rates)
        reps = _bootstrap(log, Q, observation, h, n_boot, np.random.default_rng(rng))
        cov = np.atleast_2d(np.cov(reps, rowvar=False))
        lo_b, up_b = np.quantile(reps, [alpha / 2, 1 - alpha / 2], axis=0)
        lower = np.where(positive, lo_b, 0.0)
        upper = np.where(positive, up_b, upper)

    generator = _assemble(N, pairs, rates)
    lo_m, up_m = _diagonal_bounds(_assemble(N, pairs, lower), _assemble(N, pairs, upper))
    stderr = np.zeros((N, N))
    stderr[rows, cols] = np.sqrt(np.diag(cov))
    for i in range(N):
        in_row = rows == i
        stderr[i, i] = np.sqrt(cov[np.ix_(in_row, in_row)].sum())
    for arr in (generator, lo_m, up_m, stderr, cov, counts, exposure):
        arr.setflags(write=False)
    return GeneratorFit(generator, lo_m, up_m, stderr, cov, pairs, counts, exposure, ll,
                        observation, interval, float(level), h)


def _bootstrap(log, Q, observation, h, n_boot, rng) -> np.ndarray:
    """Rates refitted on ``n_boot`` logs simulated from ``Q`` (shape (n_boot, k))."""
    N = Q.shape[0]
    pairs = _off_diagonal(N)
    rows, cols = np.array(pairs).T
    start = np.eye(N)[log.mode[0]]
    reps = np.empty((n_boot, len(pairs)))
    if observation == "continuous":
        for b in range(n_boot):
            times, modes = sample_path(Q, 0.0, log.duration, start, rng)
            counts, held = _continuous_stats(PerceptionLog(
                np.append(times, log.duration), np.append(modes, modes[-1]),
                mode_names=log.mode_names))
            _check_replicate(held)
            reps[b] = counts[rows, cols] / held[rows]
        return reps
    # The sampled chain is the skeleton of the continuous one: sample it exactly.
    modes = sample_on_grid(Q, log.time, int(log.mode[0]), n_boot, rng)
    for b in range(n_boot):
        c = _sampled_counts(modes[b], N)
        _check_replicate(c.sum(axis=1))
        reps[b] = _fit_sampled(c, h, log.duration)[0]
    return reps


def _check_replicate(exposure: np.ndarray) -> None:
    if np.any(exposure == 0):
        raise ValueError(
            f"a bootstrap log never occupies mode {int(np.flatnonzero(exposure == 0)[0])}: "
            "the log is too short for a bootstrap; use interval='fisher'"
        )


# -- the noise -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NoiseFit:
    """Fitted measurement-noise intensities per mode (from :func:`fit_noise`).

    Attributes
    ----------
    intensity : ndarray, shape (N, p, p)
        Maximum-likelihood intensity ``R_i = D_i D_i^T`` (per-sample covariance times h).
    lower, upper : ndarray, shape (N, p)
        Chi-square confidence bounds of the diagonal intensities ``R_i[j, j]``.
    noise : ndarray, shape (N, p, p)
        A noise gain for the model: the symmetric square root of ``intensity`` (diagonal
        square roots when the intensity is diagonal).  Pass ``list(fit.noise)`` as
        ``noise=`` to :class:`MarkovJumpSystem`.
    residual_mean : ndarray, shape (N, p)
        Mean residual per mode: the model assumes zero; a value many standard errors
        away signals a detector bias.
    nsamples : ndarray of int, shape (N,)
        Samples in each mode.
    dt : float
        Sample period h.
    confidence : float

    Examples
    --------
    >>> import numpy as np, mjls
    >>> log = mjls.PerceptionLog([0.0, 0.1, 0.2, 0.3], [0, 1, 0, 1],
    ...                          measurement=[[0.1, -0.1, 0.3, -0.2]], truth=[[0, 0, 0, 0]])
    >>> fit = mjls.fit_noise(log, [[1.0]])
    >>> fit.nsamples.tolist(), fit.intensity[:, 0, 0].round(4).tolist()  # h * mean e^2
    ([2, 2], [0.005, 0.0025])
    """

    intensity: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    noise: np.ndarray
    residual_mean: np.ndarray
    nsamples: np.ndarray
    dt: float
    confidence: float


def fit_noise(
    log: PerceptionLog, C: Any, *, confidence: float = 0.95, diagonal: bool = False
) -> NoiseFit:
    r"""Per-mode measurement-noise intensities from the residuals ``y - C_i x``.

    In the white-noise convention of the theory page a sample's noise has covariance
    ``R_i / h``; the estimate is :math:`\hat R_i = (h / n_i) \sum_k e_k e_k^T` over the
    :math:`n_i` samples in mode ``i`` (the mean is known to be zero), and
    :math:`n_i \hat R_{i,jj} / R_{i,jj} \sim \chi^2(n_i)` gives the intervals.

    Parameters
    ----------
    log : PerceptionLog
        A uniformly sampled log with ``measurement`` (p, T) and ``truth`` (n, T).
    C : array_like
        Output matrices: one (p, n) array or a sequence of N (e.g. ``sys.C``).
    confidence : float
        Level of the intervals, in (0, 1).
    diagonal : bool
        Treat the measured channels as independent: the off-diagonal intensities are set
        to zero (their sample values are only noise when the sensor's channels are
        independent, and a design would otherwise try to use the spurious correlation).

    Returns
    -------
    NoiseFit

    Raises
    ------
    ValueError
        If the log has no measurement or truth, is not uniformly sampled, a mode has no
        samples, or ``C`` does not match.

    Examples
    --------
    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)],
    ...     [[-4, 4], [0.5, -0.5]], noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> ctrl = mjls.StaticGain([[[0, -2.52]], [[-2.61, -1.76]]], sample_period=0.05)
    >>> res = mjls.simulate(sys, np.arange(0, 60, 0.05), [-5, -4], 1, rng=2,
    ...                     controller=ctrl)
    >>> log = mjls.PerceptionLog.from_simulation(res)
    >>> fit = mjls.fit_noise(log, sys.C)
    >>> int(fit.nsamples.sum()), fit.intensity.shape
    (1200, (2, 2, 2))
    >>> bool(abs(fit.intensity[1, 1, 1] / 0.5**2 - 1) < 0.2)  # standard error 4 %
    True
    """
    if not isinstance(log, PerceptionLog):
        raise ValueError(f"log must be a PerceptionLog, got {type(log).__name__}")
    if log.measurement is None or log.truth is None:
        missing = "measurement" if log.measurement is None else "truth"
        raise ValueError(f"fit_noise needs log.measurement and log.truth; log.{missing} is None")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if not isinstance(diagonal, (bool, np.bool_)):
        raise ValueError(f"diagonal must be True or False, got {diagonal!r}")
    h = _sample_period(log, "fit_noise")
    N = log.nmodes
    p, n = log.measurement.shape[0], log.truth.shape[0]
    Cs = as_mode_stack(C, "C", N, (p, n))
    e = log.measurement.T - np.einsum("kpn,nk->kp", Cs[log.mode], log.truth)
    nsamples = np.bincount(log.mode, minlength=N)
    empty = np.flatnonzero(nsamples == 0)
    if empty.size:
        raise ValueError(
            f"log has no samples in mode {empty[0]} ({log.mode_names[empty[0]]!r}); its "
            "noise cannot be estimated"
        )
    R = np.stack([h * e[log.mode == i].T @ e[log.mode == i] / nsamples[i] for i in range(N)])
    if diagonal:
        R = R * np.eye(p)
    mean = np.stack([e[log.mode == i].mean(axis=0) for i in range(N)])
    alpha = 1 - confidence
    diag = np.diagonal(R, axis1=1, axis2=2)
    lower = nsamples[:, None] * diag / scipy.stats.chi2.ppf(1 - alpha / 2, nsamples)[:, None]
    upper = nsamples[:, None] * diag / scipy.stats.chi2.ppf(alpha / 2, nsamples)[:, None]
    w, V = np.linalg.eigh(R)
    root = np.einsum("kij,kj,klj->kil", V, np.sqrt(np.clip(w, 0.0, None)), V)
    for arr in (R, lower, upper, root, mean, nsamples):
        arr.setflags(write=False)
    return NoiseFit(R, lower, upper, root, mean, nsamples, h, float(confidence))


# -- boxes of generators ---------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GeneratorBox:
    """All generators whose off-diagonal rates lie between two bounds.

    Parameters
    ----------
    lower, upper : array_like, shape (N, N)
        Bounds on the off-diagonal rates, ``0 <= lower[i, j] <= upper[i, j]``.  Their
        diagonals are not used: the diagonal of a generator is minus its row sum; the
        stored arrays carry the implied diagonal bounds.
    nominal : array_like, shape (N, N), optional
        A generator inside the box used as the design point (default: the centre).

    Attributes
    ----------
    uncertain : tuple of (int, int)
        Positions with ``lower < upper``.
    nvertices : int
        ``2 ** len(uncertain)``.

    Examples
    --------
    >>> import mjls
    >>> box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
    >>> box.nvertices, len(box.vertices(by_row=True))
    (4, 2)
    >>> box.vertices()[0]
    array([[-3. ,  3. ],
           [ 0.4, -0.4]])
    >>> bool(box.contains([[-4, 4], [0.5, -0.5]]))
    True
    """

    lower: np.ndarray
    upper: np.ndarray
    nominal: np.ndarray | None = None

    def __post_init__(self) -> None:
        lo = as_matrix(self.lower, "lower")
        N = lo.shape[0]
        if lo.shape != (N, N):
            raise ValueError(f"lower must be a square N x N matrix, got shape {lo.shape}")
        up = as_matrix(self.upper, "upper", (N, N))
        off = ~np.eye(N, dtype=bool)
        if np.any(lo[off] < 0):
            raise ValueError(
                f"lower must have non-negative off-diagonal rates, got {lo[off].min():g}"
            )
        bad = np.argwhere(off & (up < lo))
        if bad.size:
            i, j = bad[0]
            raise ValueError(
                f"upper must be >= lower off the diagonal, got upper[{i}, {j}] = {up[i, j]:g} "
                f"< lower[{i}, {j}] = {lo[i, j]:g}"
            )
        lo, up = _diagonal_bounds(np.where(off, lo, 0.0), np.where(off, up, 0.0))
        if self.nominal is None:
            nominal = (lo + up) / 2
        else:
            nominal = np.array(check_generator(self.nominal, "nominal"))
            if nominal.shape != (N, N) or not self._inside(nominal, lo, up, 1e-12):
                raise ValueError(f"nominal must be an {N} x {N} generator inside the box")
        for arr in (lo, up, nominal):
            arr.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", up)
        object.__setattr__(self, "nominal", nominal)

    @staticmethod
    def _inside(Q: np.ndarray, lo: np.ndarray, up: np.ndarray, atol: float) -> bool:
        off = ~np.eye(Q.shape[0], dtype=bool)
        rows_ok = np.allclose(Q.sum(axis=1), 0.0, atol=atol * max(1.0, np.abs(Q).max()))
        in_box = np.all(Q[off] >= lo[off] - atol) and np.all(Q[off] <= up[off] + atol)
        return bool(rows_ok and in_box)

    @property
    def nmodes(self) -> int:
        """Number of modes N."""
        return self.lower.shape[0]

    @property
    def uncertain(self) -> tuple[tuple[int, int], ...]:
        """Off-diagonal positions whose rate is not fixed."""
        return tuple(p for p in _off_diagonal(self.nmodes) if self.upper[p] > self.lower[p])

    @property
    def nvertices(self) -> int:
        """Number of vertices of the box (2 to the number of uncertain rates)."""
        return 2 ** len(self.uncertain)

    def contains(self, generator: Any, *, atol: float = 1e-12) -> bool:
        """True if ``generator`` is a generator whose rates lie in the box (to ``atol``)."""
        Q = as_matrix(generator, "generator", (self.nmodes, self.nmodes))
        return self._inside(Q, self.lower, self.upper, atol)

    def _corner(self, choice: dict[tuple[int, int], int]) -> np.ndarray:
        rates = np.array([
            (self.lower, self.upper)[choice.get(p, 0)][p] for p in _off_diagonal(self.nmodes)
        ])
        Q = _assemble(self.nmodes, _off_diagonal(self.nmodes), rates)
        Q.setflags(write=False)
        return Q

    def vertices(self, *, by_row: bool = False) -> tuple[np.ndarray, ...]:
        """Vertex generators of the box.

        Parameters
        ----------
        by_row : bool
            False: all ``2 ** k`` vertices.  True: ``max_i 2 ** k_i`` generators in which
            every corner of every row's box appears (enough for conditions in which mode
            ``i`` involves only row ``i`` of the generator, such as the synthesis LMIs,
            which then appear once each; see the module docstring).

        Returns
        -------
        tuple of ndarray, shape (N, N) each

        Raises
        ------
        ValueError
            If there would be more than ``MAX_VERTICES``.

        Examples
        --------
        >>> import mjls
        >>> box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
        >>> [(float(Q[0, 1]), float(Q[1, 0])) for Q in box.vertices(by_row=True)]
        [(3.0, 0.4), (5.0, 0.6)]
        """
        unc = self.uncertain
        if not by_row:
            if 2 ** len(unc) > MAX_VERTICES:
                raise ValueError(
                    f"the box has 2 ** {len(unc)} vertices (more than MAX_VERTICES = "
                    f"{MAX_VERTICES}); use by_row=True"
                )
            return tuple(self._corner(dict(zip(unc, bits, strict=True)))
                         for bits in itertools.product((0, 1), repeat=len(unc)))
        per_row = [[p for p in unc if p[0] == i] for i in range(self.nmodes)]
        corners = [list(itertools.product((0, 1), repeat=len(r))) for r in per_row]
        count = max(len(c) for c in corners)
        out = []
        for v in range(count):
            choice = {}
            for row, options in zip(per_row, corners, strict=True):
                choice.update(zip(row, options[v % len(options)], strict=True))
            out.append(self._corner(choice))
        return tuple(out)

    def sample(self, n: int, *, rng: int | np.random.Generator | None = None) -> np.ndarray:
        """Generators drawn uniformly from the box, shape (n, N, N).

        Examples
        --------
        >>> import mjls
        >>> box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
        >>> Qs = box.sample(100, rng=0)
        >>> Qs.shape, all(box.contains(Q) for Q in Qs)
        ((100, 2, 2), True)
        """
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        rng = np.random.default_rng(rng)
        pairs = _off_diagonal(self.nmodes)
        rows, cols = np.array(pairs).T
        rates = rng.uniform(self.lower[rows, cols], self.upper[rows, cols], size=(n, len(pairs)))
        return np.stack([_assemble(self.nmodes, pairs, r) for r in rates])


def generator_box(fit: GeneratorFit) -> GeneratorBox:
    """The box of generators spanned by a fit's confidence intervals.

    The nominal generator is the point estimate.  For a box that covers all rates at once
    with a stated probability, fit with ``simultaneous=True``.

    Parameters
    ----------
    fit : GeneratorFit
        From :func:`fit_generator`.

    Returns
    -------
    GeneratorBox

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(0, 0, 1, [[-4, 4], [0.5, -0.5]])
    >>> fit = mjls.fit_generator(mjls.simulate_jumps(sys, 600.0, rng=3),
    ...                          observation="continuous", simultaneous=True)
    >>> box = mjls.generator_box(fit)
    >>> box.nvertices, bool(box.contains(sys.generator))
    (4, True)
    """
    if not isinstance(fit, GeneratorFit):
        raise ValueError(f"fit must be a GeneratorFit, got {type(fit).__name__}")
    return GeneratorBox(fit.lower, fit.upper, nominal=fit.generator)
