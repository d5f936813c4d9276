"""Argument checks shared by every public function.

Every rule lives here once, and every error names the argument, what was expected
and what was given.  Nothing is coerced silently: a 1-D array is not guessed to be a
row or a column, a complex or non-finite entry is an error.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: Tolerance on the row sums of a generator (0) or a transition matrix (1), relative to
#: the largest magnitude in the row (at least 1).
ROW_SUM_RTOL = 1e-9


def real_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a real float array; complex, text and object input is refused.

    numpy would cast a complex array to its real part with only a warning and parse strings
    of digits; neither is a number the caller meant, so both are errors here.
    """
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a real number or array, got the string {value!r}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real numeric array; could not convert it: {exc}"
                         ) from None
    if np.iscomplexobj(arr):
        raise ValueError(f"{name} must be real, got a complex array")
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
    ):
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    return arr.astype(float)


def _describe(value: Any) -> str:
    arr = np.asarray(value) if not isinstance(value, np.ndarray) else value
    return f"an array of shape {arr.shape}"


def as_matrix(
    value: Any, name: str, shape: tuple[int | None, int | None] | None = None
) -> np.ndarray:
    """Return `value` as a finite real 2-D float array, or raise ``ValueError``.

    A scalar is accepted as a 1 x 1 matrix.  ``shape`` entries that are not ``None`` must
    match exactly.
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ValueError(f"{name} must be a 2-D array; could not convert it: {exc}") from None
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
    ):
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise ValueError(f"{name} must be real, got a complex array")
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D array (use shape (k, 1) for a column), "
            f"got {_describe(arr)}"
        )
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite entries, got NaN or inf")
    if shape is not None:
        _check_shape(arr.shape, shape, name)
    return arr


def _check_shape(got: tuple[int, ...], expected: tuple[int | None, ...], name: str) -> None:
    for g, e in zip(got, expected, strict=True):
        if e is not None and g != e:
            want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
            raise ValueError(f"{name} must have shape {want}, got shape {got}")


def as_mode_stack(
    value: Any,
    name: str,
    nmodes: int,
    shape: tuple[int | None, int | None] | None = None,
) -> np.ndarray:
    """Return per-mode matrices stacked as a read-only array of shape (N, r, c).

    ``value`` is one matrix shared by every mode, or a sequence (or 3-D array) of
    exactly ``nmodes`` matrices of one shape.
    """
    if isinstance(value, np.ndarray) and value.ndim == 3:
        items: Sequence[Any] | None = list(value)
    elif isinstance(value, (list, tuple)) and len(value) > 0 and _is_matrix_like(value[0]):
        items = list(value)
    else:
        items = None
    if items is None:
        mat = as_matrix(value, name, shape)
        stack = np.repeat(mat[np.newaxis], nmodes, axis=0)
    else:
        if len(items) != nmodes:
            raise ValueError(
                f"{name} must be one matrix or a sequence of {nmodes} matrices "
                f"(one per mode), got {len(items)}"
            )
        mats = [as_matrix(v, f"{name}[{i}]", shape) for i, v in enumerate(items)]
        first = mats[0].shape
        for i, m in enumerate(mats):
            if m.shape != first:
                raise ValueError(
                    f"{name}[{i}] must have the shape of {name}[0], {first}, got {m.shape}"
                )
        stack = np.stack(mats)
    stack.setflags(write=False)
    return stack


def _is_matrix_like(item: Any) -> bool:
    """True when `item` is itself a 2-D array-like (so its parent is a list of matrices)."""
    if isinstance(item, np.ndarray):
        return item.ndim == 2
    if isinstance(item, (list, tuple)):
        return len(item) > 0 and isinstance(item[0], (list, tuple, np.ndarray))
    return False


def check_generator(value: Any, name: str = "generator", discrete: bool = False) -> np.ndarray:
    """Validate a rate matrix (continuous time) or a transition matrix (discrete time).

    A generator needs non-negative off-diagonal rates and rows summing to 0; a transition
    matrix needs entries in [0, 1] and rows summing to 1.  Row sums are checked to
    ``ROW_SUM_RTOL`` times the largest magnitude in the row (at least 1).
    """
    Q = as_matrix(value, name)
    N = Q.shape[0]
    if Q.shape != (N, N) or N == 0:
        raise ValueError(
            f"{name} must be a square N x N matrix with N >= 1, got shape {Q.shape}"
        )
    off = ~np.eye(N, dtype=bool)
    target = 1.0 if discrete else 0.0
    kind = "transition probability matrix" if discrete else "generator"
    if discrete:
        bad = np.argwhere((Q < 0) | (Q > 1))
        if bad.size:
            i, j = bad[0]
            raise ValueError(
                f"{name} is a {kind} (dt > 0): entries must lie in [0, 1], "
                f"got {name}[{i}, {j}] = {Q[i, j]:g}"
            )
    else:
        bad = np.argwhere(off & (Q < 0))
        if bad.size:
            i, j = bad[0]
            raise ValueError(
                f"{name} must have non-negative off-diagonal rates (q_ij >= 0, i != j), "
                f"got {name}[{i}, {j}] = {Q[i, j]:g}"
            )
    sums = Q.sum(axis=1)
    scale = np.maximum(1.0, np.abs(Q).max(axis=1))
    wrong = np.flatnonzero(np.abs(sums - target) > ROW_SUM_RTOL * scale)
    if wrong.size:
        i = wrong[0]
        raise ValueError(
            f"every row of {name} must sum to {target:g} (tolerance {ROW_SUM_RTOL:g} relative "
            f"to the row's largest entry), got row {i} summing to {sums[i]:.6g}"
        )
    Q.setflags(write=False)
    return Q


def check_labels(labels: Any, count: int, name: str, prefix: str) -> tuple[str, ...]:
    """Signal names, python-control style: ``prefix[k]`` unless given explicitly."""
    if labels is None:
        return tuple(f"{prefix}[{k}]" for k in range(count))
    if isinstance(labels, str):
        if count == 1:
            return (labels,)
        raise ValueError(
            f"{name} must be a sequence of {count} strings, got the string {labels!r}"
        )
    labels = tuple(labels)
    if len(labels) != count or not all(isinstance(s, str) for s in labels):
        raise ValueError(f"{name} must be a sequence of {count} strings, got {labels!r}")
    if len(set(labels)) != count:
        raise ValueError(f"{name} must be distinct, got {labels!r}")
    return labels


def check_int(value: Any, name: str, minimum: int = 1, maximum: int | None = None) -> int:
    """A Python or numpy integer (not a bool) in ``minimum..maximum``, as an ``int``."""
    if maximum is not None:
        expected = f"an integer in {minimum}..{maximum}"
    else:
        expected = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or value < minimum or (maximum is not None and value > maximum):
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return int(value)


def check_mode(mode: Any, nmodes: int, name: str = "mode") -> int:
    """An integer mode index in ``range(nmodes)``."""
    return check_int(mode, name, 0, nmodes - 1)


def check_distribution(value: Any, nmodes: int, name: str) -> np.ndarray:
    """A mode index or a probability vector over the modes, returned as a vector."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        out = np.zeros(nmodes)
        out[check_mode(value, nmodes, name)] = 1.0
        return out
    arr = real_array(value, name)
    if arr.shape != (nmodes,):
        raise ValueError(
            f"{name} must be a mode index or a probability vector of shape ({nmodes},), "
            f"got {_describe(arr)}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or abs(arr.sum() - 1) > ROW_SUM_RTOL:
        raise ValueError(
            f"{name} must be non-negative and sum to 1, got {arr.tolist()} "
            f"(sum {arr.sum():.6g})"
        )
    return arr


def as_vector(value: Any, name: str, length: int) -> np.ndarray:
    """A finite real vector of the given length (a (length, 1) column is accepted)."""
    arr = real_array(value, name)
    if arr.shape == (length, 1):
        arr = arr[:, 0]
    if arr.ndim == 0 and length == 1:
        arr = arr.reshape(1)
    if arr.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite entries, got NaN or inf")
    return arr


def check_timepts(value: Any, name: str = "timepts") -> np.ndarray:
    """Strictly increasing finite sample times (at least one)."""
    t = real_array(value, name)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array of times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} must have finite entries")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ValueError(f"{name} must be strictly increasing")
    return t


def check_positive(value: Any, name: str, allow_zero: bool = False) -> float:
    """A finite positive (or non-negative) real number (not a string, a bool or complex)."""
    if isinstance(value, (str, bytes, bool, np.bool_, complex, np.complexfloating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return x


def check_option(value: Any, name: str, options: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of the strings ``options``."""
    if not isinstance(value, str) or value not in options:
        listed = ", ".join(repr(o) for o in options)
        raise ValueError(f"{name} must be one of {listed}, got {value!r}")
    return value


def check_flag(value: Any, name: str) -> bool:
    """Return ``value`` as a bool if it is one (``"no"`` and 0/1 are not flags)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


#: The two measurement models: ``"white"`` (the SDE: white noise of intensity D D^T, the
#: default everywhere) and ``"sampled"`` (a sensor that draws N(0, D D^T) per sample).
MEASUREMENTS = ("white", "sampled")


def check_measurement(value: Any, name: str = "measurement") -> str:
    """Return ``value`` if it names a measurement model of :data:`MEASUREMENTS`."""
    if not isinstance(value, str) or value not in MEASUREMENTS:
        raise ValueError(f"{name} must be 'white' or 'sampled', got {value!r}")
    return value


def disturbance_function(disturbance: Any, t: np.ndarray, l: int):
    """Normalise a known input: ``None``, a callable ``d(t) -> (l,)`` or an (l, T) array.

    Returns ``None``, a callable that checks each value, or the finite (l, T) array.
    """
    if disturbance is None:
        return None
    if callable(disturbance):
        def call(s: float) -> np.ndarray:
            return as_vector(disturbance(s), "disturbance(t)", l)
        return call
    arr = real_array(disturbance, "disturbance")
    if arr.ndim == 1 and l == 1:
        arr = arr[None, :]
    if arr.shape != (l, t.size):
        raise ValueError(
            f"disturbance must be a callable or an array of shape ({l}, {t.size}) sampled "
            f"on timepts, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("disturbance must have finite entries")
    return arr


#: The stacks of a system that may serve as the input of a norm or a design criterion.
INPUT_STACKS = ("input", "disturbance", "process_noise")


def input_stack(sys: Any, value: Any, default: str) -> np.ndarray:
    """The (N, n, l) input matrices of a criterion: a stack of ``sys`` by name, or matrices.

    ``value`` None means the stack named ``default``; a name must be one of
    :data:`INPUT_STACKS`; matrices are (n, l), one for all modes or one per mode.  An input
    without columns is a ``ValueError`` naming ``input``.
    """
    name = default if value is None else value
    if isinstance(name, str):
        if name not in INPUT_STACKS:
            raise ValueError(
                f"input must be one of {INPUT_STACKS}, matrices, or None, got {name!r}")
        stack = {"input": sys.stacked.B, "disturbance": sys.stacked.disturbance,
                 "process_noise": sys.stacked.process_noise}[name]
    else:
        stack = as_mode_stack(value, "input", sys.nmodes, (sys.nstates, None))
    if stack.shape[2] == 0:
        if not isinstance(name, str):
            raise ValueError("input must have at least one column")
        others = [k for k, v in zip(INPUT_STACKS, (sys.stacked.B, sys.stacked.disturbance,
                                                   sys.stacked.process_noise), strict=True)
                  if v.shape[2]]
        raise ValueError(f"input must have at least one column; {name!r} of this system has "
                         "none" + (f" (these have: {', '.join(map(repr, others))})"
                                   if others else ""))
    return np.asarray(stack, dtype=float)


def output_stack(sys: Any, value: Any) -> np.ndarray:
    """The (N, r, n) output matrices of a criterion: ``C_i`` (None), the state, or matrices."""
    if value is None:
        stack = sys.stacked.C
    elif isinstance(value, str):
        if value != "state":
            raise ValueError(f"output must be 'state', matrices, or None, got {value!r}")
        stack = np.repeat(np.eye(sys.nstates)[None], sys.nmodes, axis=0)
    else:
        stack = as_mode_stack(value, "output", sys.nmodes, (None, sys.nstates))
    if stack.shape[1] == 0:
        raise ValueError("output must have at least one row")
    return np.asarray(stack, dtype=float)


def feedthrough_stack(value: Any, N: int, r: int, l: int) -> np.ndarray:
    """The (N, r, l) feedthrough of a criterion from its input to its output (None: zero)."""
    if value is None:
        return np.zeros((N, r, l))
    return np.asarray(as_mode_stack(value, "feedthrough", N, (r, l)), dtype=float)
