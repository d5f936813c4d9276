"""Sampling the mode chain: the one home of every draw of a Markov chain in mjls.

Continuous time: holding times are exponential with rate ``-Q[i, i]`` and the next mode is
drawn from the embedded jump chain ``Q[i, j] / -Q[i, i]`` (exact, no time step).  Discrete
time, and the continuous chain seen on a grid: one categorical draw per step from a
transition matrix.  The primitives here (:func:`cumulative`, :func:`categorical`,
:func:`holding`, :func:`jump_table`) are the ones the Monte Carlo engine batches over paths;
:func:`sample_path` and :func:`sample_on_grid` are the plain samplers that event logs and
bootstraps use.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def cumulative(P: np.ndarray) -> np.ndarray:
    """Row-wise cumulative probabilities of ``P`` (..., N), normalised to end at 1."""
    cum = np.cumsum(P, axis=-1)
    cum /= cum[..., -1:]
    return cum


def categorical(cum: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices drawn from rows of cumulative probabilities ``cum`` (k, N) by uniforms ``u``."""
    return np.sum(u[:, None] >= cum[:, :-1], axis=1)


def holding(e: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """Holding times from standard exponentials ``e``; infinite in absorbing modes."""
    out = np.full(e.shape, np.inf)
    np.divide(e, rates, out=out, where=rates > 0)
    return out


def jump_table(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leaving rates ``-Q[i, i]`` and the cumulative jump probabilities of the embedded chain.

    An absorbing mode (rate 0) gets the row of a self-loop, which is never used because its
    holding time is infinite.
    """
    N = Q.shape[0]
    rates = np.clip(-np.diag(Q), 0.0, None)
    off = Q - np.diag(np.diag(Q))
    return rates, cumulative(np.where(rates[:, None] > 0, off, np.eye(N)))


def sample_path(
    Q: np.ndarray, t0: float, t1: float, start: np.ndarray, rng: np.random.Generator,
    max_jumps: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact path of one chain on [t0, t1): the times it enters a mode and the modes.

    ``start`` is the distribution of the mode at ``t0``; the first entry is ``(t0, r(t0))``.
    A path with more than ``max_jumps`` jumps raises ``ValueError`` (no limit if None).
    """
    rates, cum = jump_table(Q)
    mode = int(categorical(cumulative(np.asarray(start, dtype=float))[None, :],
                           rng.random(1))[0])
    times, modes = [t0], [mode]
    t = t0
    while rates[mode] > 0:
        t += rng.exponential(1.0 / rates[mode])
        if t >= t1:
            break
        mode = int(categorical(cum[mode][None, :], rng.random(1))[0])
        if max_jumps is not None and len(times) > max_jumps:
            raise ValueError(
                f"the mode chain jumps more than {max_jumps} times on [{t0:g}, {t1:g}]: "
                "its rates are too fast for an exact path of that length"
            )
        times.append(t)
        modes.append(mode)
    return np.array(times), np.array(modes, dtype=int)


def sample_on_grid(
    Q: np.ndarray, timepts: np.ndarray, initial_mode: int, n_paths: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Modes of ``n_paths`` continuous-time chains at ``timepts`` (exact skeleton).

    Between two grid points the chain moves by the transition matrix ``expm(Q h)``, so the
    modes on the grid are a (time-varying) discrete chain; shape (n_paths, T).
    """
    t = np.asarray(timepts, dtype=float)
    modes = np.empty((n_paths, t.size), dtype=np.int64)
    modes[:, 0] = initial_mode
    steps = np.diff(t)
    tables: dict[float, np.ndarray] = {}
    u = rng.random((n_paths, steps.size))
    for k, h in enumerate(steps):
        key = float(h)
        if key not in tables:
            tables[key] = cumulative(np.clip(scipy.linalg.expm(Q * h), 0.0, None))
        modes[:, k + 1] = categorical(tables[key][modes[:, k]], u[:, k])
    return modes
