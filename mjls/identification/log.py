"""The perception log: times, mode flags, measurements and ground truth, checked once.

:class:`PerceptionLog` validates its arrays and records, for a log read from a file, the
file line of every row so that errors point into the file.  :meth:`PerceptionLog.to_csv`
writes the CSV that :func:`mjls.load_log` reads; :meth:`PerceptionLog.from_simulation`
and :func:`simulate_jumps` make synthetic logs.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._chain import sample_path
from .._validation import (
    as_matrix,
    check_distribution,
    check_int,
    check_positive,
    real_array,
)
from ..model import MarkovJumpSystem, check_system
from ..simulation import SimulationResult
from ._common import SAMPLE_RTOL, html_block

__all__ = ["PerceptionLog", "simulate_jumps"]

#: Most jumps :func:`simulate_jumps` draws: a window expected (from the stationary chain)
#: to hold more is refused up front, and a path that reaches it stops with an error.
MAX_EVENTS = 1_000_000


def _position(k: int, lines: tuple[int, ...] | None) -> str:
    return f"index {k}" if lines is None else f"line {lines[k]}"


def _number_text(value: Any) -> str:
    value = value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def _check_time(value: Any, lines: tuple[int, ...] | None = None) -> np.ndarray:
    t = real_array(value, "time")
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time must be a 1-D array of at least 2 times, got shape {t.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        where = _position(bad[0], lines)
        raise ValueError(f"time must be finite, got {t[bad[0]]} at {where}")
    steps = np.flatnonzero(np.diff(t) <= 0)
    if steps.size:
        k = steps[0] + 1
        raise ValueError(
            f"time must be strictly increasing: {_position(k, lines)} (t = {t[k]:g}) "
            f"does not come after {_position(k - 1, lines)} (t = {t[k - 1]:g})"
        )
    return t


def _check_modes(value: Any, T: int, names: tuple[str, ...] | None,
                 lines: tuple[int, ...] | None) -> np.ndarray:
    """Mode indices as int64, range and integrality checked before any cast."""
    raw = np.asarray(value) if not isinstance(value, (str, bytes)) else None
    if raw is None or raw.dtype == object or not (
            np.issubdtype(raw.dtype, np.number) or raw.dtype == bool):
        raise ValueError(f"mode must hold integer mode indices, got {value!r:.60}")
    if raw.shape != (T,):
        raise ValueError(f"mode must have shape {(T,)} like time, got shape {raw.shape}")
    if not (np.issubdtype(raw.dtype, np.integer) or raw.dtype == bool):
        arr = real_array(raw, "mode")
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f"mode must hold integer mode indices, got dtype {raw.dtype}")
        raw = arr
    if raw.dtype != bool and np.any(raw < 0):
        k = int(np.flatnonzero(raw < 0)[0])
        raise ValueError(f"mode must be >= 0, got {_number_text(raw[k])} at "
                         f"{_position(k, lines)}")
    if names is not None and np.any(raw >= len(names)):
        k = int(np.flatnonzero(raw >= len(names))[0])
        raise ValueError(
            f"mode must be below the number of modes {len(names)} (mode_names = "
            f"{list(names)}), got {_number_text(raw[k])} at {_position(k, lines)}"
        )
    if names is None and np.any(raw >= T):
        # Without mode_names the modes are 0 .. max(mode): a log of T rows shows at most T
        # modes, and larger indices would only create empty modes (and their memory).
        k = int(np.flatnonzero(raw >= T)[0])
        raise ValueError(
            f"mode {_number_text(raw[k])} at {_position(k, lines)} is beyond what a log of {T} "
            f"rows can show (modes 0 .. {T - 1}); pass mode_names= to declare the modes"
        )
    return raw.astype(np.int64)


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


def check_names(value: Any, count: int | None, name: str, prefix: str) -> tuple[str, ...]:
    """Distinct non-empty strings, ``count`` of them (any number if None)."""
    if value is None:
        return tuple(f"{prefix}[{k}]" for k in range(count or 0))
    names = tuple(value) if not isinstance(value, str) else (value,)
    if count is None and not names:
        raise ValueError(f"{name} must name at least one mode, got {value!r}")
    count = len(names) if count is None else count
    if len(names) != count or not all(isinstance(s, str) and s for s in names):
        raise ValueError(f"{name} must be {count} non-empty strings, got {value!r}")
    if len(set(names)) != count:
        raise ValueError(f"{name} must be distinct, got {value!r}")
    return names


@dataclass(frozen=True, eq=False, repr=False)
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
        Names of the N modes; fixes N.  Without it N is one more than the largest mode
        seen, which must then be below T (a log of T rows shows at most T modes).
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
        NaN or infinite signals, complex or text arrays, or shapes that do not match
        ``time``.

    Examples
    --------
    >>> import mjls
    >>> log = mjls.PerceptionLog(time=[0.0, 0.1, 0.2, 0.3], mode=[1, 1, 0, 1],
    ...                          mode_names=["misdetected", "detected"])
    >>> log.nmodes, round(log.dt, 3), round(log.duration, 3)
    (2, 0.1, 0.3)
    >>> log
    PerceptionLog: 4 rows over 0.3 s (sampled every 0.1 s), 2 modes ('misdetected', 'detected')
    """

    time: np.ndarray
    mode: np.ndarray
    measurement: np.ndarray | None = None
    truth: np.ndarray | None = None
    mode_names: tuple[str, ...] | None = None
    measurement_names: tuple[str, ...] | None = None
    truth_names: tuple[str, ...] | None = None
    _lines: tuple[int, ...] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        t = _check_time(self.time, self._lines)
        labels = None if self.mode_names is None else check_names(
            self.mode_names, None, "mode_names", "")
        mode = _check_modes(self.mode, t.size, labels, self._lines)
        names = labels or tuple(str(k) for k in range(int(mode.max()) + 1))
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
        set_(self, "measurement_names", None if y is None else check_names(
            self.measurement_names, y.shape[0], "measurement_names", "y"))
        set_(self, "truth_names", None if x is None else check_names(
            self.truth_names, x.shape[0], "truth_names", "x"))

    def __len__(self) -> int:
        return self.time.size

    def _summary(self) -> str:
        h = self.dt
        kind = f"sampled every {h:.4g} s" if h is not None else "event times"
        names = ", ".join(repr(s) for s in self.mode_names)
        extra = [f"{arr.shape[0]} {what}" for what, arr in
                 (("measured", self.measurement), ("true states", self.truth))
                 if arr is not None]
        more = (", " + ", ".join(extra)) if extra else ""
        return (f"PerceptionLog: {len(self)} rows over {self.duration:.4g} s ({kind}), "
                f"{self.nmodes} modes ({names}){more}")

    def __repr__(self) -> str:
        return self._summary()

    def _repr_html_(self) -> str:
        counts = np.bincount(self.mode, minlength=self.nmodes)
        rows = [(f"mode {i} ({name})", f"{counts[i]} rows")
                for i, name in enumerate(self.mode_names)]
        return html_block(self._summary(), rows)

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
        path = check_int(path, "path", 0, result.n_paths - 1)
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

        The file is UTF-8 text that :func:`mjls.load_log` reads back exactly (numbers are
        written with ``repr``, which round-trips).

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
        with open(path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow([name for name, _ in columns])
            for k in range(self.time.size):
                writer.writerow([self.mode_names[self.mode[k]] if arr is None else repr(
                    float(arr[k])) for _, arr in columns])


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
    sys = check_system(sys, "sys", time="continuous")
    duration = check_positive(duration, "duration")
    try:
        expected = duration * float(sys.stationary_distribution() @ -np.diag(sys.generator))
    except ValueError:  # several closed classes: the path itself is capped below
        expected = 0.0
    if expected > MAX_EVENTS:
        raise ValueError(
            f"simulate_jumps would draw about {expected:.3g} jumps over duration = "
            f"{duration:g} s (more than MAX_EVENTS = {MAX_EVENTS:g}); shorten the window"
        )
    rng = np.random.default_rng(rng)
    times, modes = sample_path(sys.generator, 0.0, duration, _start_distribution(
        sys, initial_mode), rng, max_jumps=MAX_EVENTS)
    return PerceptionLog(
        np.append(times, duration), np.append(modes, modes[-1]), mode_names=sys.mode_names
    )
