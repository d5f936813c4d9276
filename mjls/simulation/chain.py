"""The mode chain inside the engine: its draws per block of paths and the steps it cuts.

Continuous time: every jump of every path over the horizon comes from exponential holding
times and the embedded jump chain (:mod:`mjls._chain`), drawn block by block.  A grid step
``[t_k, t_{k+1})`` of a path with jumps at ``tau_1 < ... < tau_J`` is split into pieces
``[t_k, tau_1), ..., [tau_J, t_{k+1})`` in the successive modes.  Composing the pieces'
exact flows (:mod:`.flow`) gives ``x_{k+1} = Phi x_k + Gamma_u u_k + Gamma_d d_k + e`` with
``e ~ N(0, Sigma)`` independent of the past, ``Sigma`` accumulating the pieces'
covariances.  The noise is drawn as ``e = L xi_k`` with ``L L^T = Sigma`` and the step's own
normal draw ``xi_k`` (the one a step without jumps uses), so each step of each path uses
one normal draw.  The maps of all jumping (path, step) pairs of several windows are built
in one vectorised pass, in batches of at most :data:`JUMP_BATCH` jumps.

Discrete time: one categorical draw per path and step from the transition matrix.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._chain import categorical, cumulative, holding, jump_table
from .._linalg import psd_factor
from .flow import Flow, Triple, then
from .streams import JUMPS_PER_DRAW, STEPS_PER_DRAW, Block

#: Jumps whose step maps are built in one vectorised pass (bounds that pass's memory).
JUMP_BATCH = 2**15


def initial_modes(pi0: np.ndarray, streams: list[Block], c: int) -> np.ndarray:
    pi_cum = cumulative(pi0)[None, :]
    mode = np.empty(c, dtype=np.int64)
    for b in streams:
        mode[b.slice] = categorical(np.repeat(pi_cum, b.size, 0), b.chain.random(b.size))
    return mode


def generate_jumps(streams: list[Block], mode: np.ndarray, next_jump: np.ndarray,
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
            to = categorical(jump_cum[md[live]], u[live, j])
            paths.append(idx[live])
            times.append(tt[live])
            froms.append(md[live])
            tos.append(to)
            md[live] = to
            tt[live] = tt[live] + holding(e[live, j], rates[to])
        mode[idx], when[idx] = md, tt
    if not paths:
        empty = np.empty(0, dtype=np.int64)
        return empty, np.empty(0), empty, empty
    jt = np.concatenate(times)
    order = np.argsort(jt, kind="stable")
    return (np.concatenate(paths)[order], jt[order], np.concatenate(froms)[order],
            np.concatenate(tos)[order])


class JumpMaps:
    """Exact maps of the (path, step) pairs in which the chain jumps, sorted by step and path.

    ``step``, ``path``, ``mode`` (the mode at the end of the step), ``phi`` (G, n, n),
    ``gam_u`` (G, n, m) and ``noise`` (G, n, l + nz): the map of ``[d_k, xi_k]``, that is
    ``[Gamma_d, L]``.
    """

    def __init__(self, flow: Flow, t: np.ndarray, jp, jt, jfrom, jto) -> None:
        kj = np.searchsorted(t, jt, side="right") - 1
        order = np.lexsort((jt, jp, kj))                  # by step, path, then time
        jp, jt, jfrom, jto, kj = jp[order], jt[order], jfrom[order], jto[order], kj[order]
        J = jp.size
        new = np.ones(J, dtype=bool)
        new[1:] = (jp[1:] != jp[:-1]) | (kj[1:] != kj[:-1])
        group = np.cumsum(new) - 1
        rank = np.arange(J) - np.flatnonzero(new)[group]
        start = t[kj]
        start[1:] = np.where(new[1:], start[1:], jt[:-1])
        last = np.append(new[1:], True)
        gk, gp, gmode = kj[last], jp[last], jto[last]     # one per (path, step) group
        pieces = flow.maps(np.concatenate([jfrom, gmode]),
                           np.concatenate([jt - start, t[gk + 1] - jt[last]]))
        total = _compose_groups(pieces, group, rank)
        self.step, self.path, self.mode = gk, gp, gmode
        m = flow.m
        self.phi = total.phi
        self.gam_u = total.gam[:, :, :m]
        parts = [total.gam[:, :, m:]]
        if total.sig is not None:
            parts.append(psd_factor(total.sig))
        self.noise = np.concatenate(parts, axis=2)


def _compose_groups(pieces: Triple, group: np.ndarray, rank: np.ndarray) -> Triple:
    """Compose the pieces of each group in time order: pieces[:J] by rank, then pieces[J:]."""
    J = group.size
    first = np.flatnonzero(rank == 0)          # every group has its first piece, in order
    acc = pieces.take(first)
    for k in range(1, int(rank.max()) + 1):
        idx = np.flatnonzero(rank == k)
        g = group[idx]
        step = then(acc.take(g), pieces.take(idx))
        acc.phi[g], acc.gam[g] = step.phi, step.gam
        if acc.sig is not None:
            acc.sig[g] = step.sig
    return then(acc, pieces.take(slice(J, None)))


class WindowJumps:
    """The jumping (path, step) pairs of one window, ready for the step loop."""

    def __init__(self, maps: JumpMaps, lo: int, hi: int, s0: int, nint: int,
                 dxi: np.ndarray) -> None:
        self.s0 = s0
        self.step = maps.step[lo:hi] - s0
        self.path = maps.path[lo:hi]
        self.mode = maps.mode[lo:hi]
        self.phi = maps.phi[lo:hi]
        self.gam_u = maps.gam_u[lo:hi] if maps.gam_u.shape[2] else None
        known = dxi[self.step, self.path]                 # [d_k, xi_k] of each pair
        self.offset = np.einsum("gij,gj->gi", maps.noise[lo:hi], known)
        self.ptr = np.searchsorted(self.step, np.arange(nint + 1)).tolist()

    def apply(self, i: int, x: np.ndarray, u: np.ndarray | None, x_next: np.ndarray) -> None:
        """Overwrite ``x_next`` for the paths whose chain jumps during window step ``i``."""
        lo, hi = self.ptr[i], self.ptr[i + 1]
        p = self.path[lo:hi]
        out = np.matmul(self.phi[lo:hi], x[p][:, :, None])[:, :, 0]
        out += self.offset[lo:hi]
        if u is not None and self.gam_u is not None:
            out += np.matmul(self.gam_u[lo:hi], u[p][:, :, None])[:, :, 0]
        x_next[p] = out


class ContinuousChain:
    """Continuous-time mode chain (exponential holding times) and its jumping steps."""

    def __init__(self, plan: Any, streams: list[Block], c: int) -> None:
        self.plan, self.streams, self.c = plan, streams, c
        self.times = plan.time
        self.npoints = plan.time.size
        self.rates, self.jump_cum = jump_table(plan.generator)
        self._maps: JumpMaps | None = None
        self._maps_end = -1

    def initial_modes(self) -> np.ndarray:
        mode = initial_modes(self.plan.pi0, self.streams, self.c)
        first = np.empty(self.c)
        for b in self.streams:
            e = b.chain.standard_exponential(b.size)
            first[b.slice] = self.times[0] + holding(e, self.rates[mode[b.slice]])
        self.jumps = generate_jumps(self.streams, mode, first, self.times[-1], self.rates,
                                    self.jump_cum)
        return mode

    def _segment(self, s0: int) -> None:
        """Build the maps of the jumps from grid point ``s0`` on, window by window, until
        :data:`JUMP_BATCH` jumps are reached (at least one window)."""
        jp, jt, jfrom, jto = self.jumps
        t = self.times
        ends = np.arange(s0 + STEPS_PER_DRAW, self.npoints - 1 + STEPS_PER_DRAW,
                         STEPS_PER_DRAW).clip(max=self.npoints - 1)
        lo = np.searchsorted(jt, t[s0])
        counts = np.searchsorted(jt, t[ends]) - lo
        k = max(1, int(np.searchsorted(counts, JUMP_BATCH, side="right")))
        end = int(ends[min(k, ends.size) - 1])
        hi = lo + int(counts[min(k, ends.size) - 1])
        sl = slice(lo, hi)
        self._maps = JumpMaps(self.plan.flow, t, jp[sl], jt[sl], jfrom[sl], jto[sl])
        self._maps_end = end

    def window(self, s0: int, nint: int, mode: np.ndarray, dxi: np.ndarray):
        """Modes at the window's points and its jumping steps; ``dxi`` = [d_k, xi_k]."""
        jt = self.jumps[1]
        lo, hi = np.searchsorted(jt, [self.times[s0], self.times[s0 + nint]])
        if lo == hi:
            return np.broadcast_to(mode, (nint + 1, self.c)), None
        if s0 + nint > self._maps_end:
            self._segment(s0)
        maps = self._maps
        a, b = np.searchsorted(maps.step, [s0, s0 + nint])
        pieces = WindowJumps(maps, int(a), int(b), s0, nint, dxi)
        return self._modes(lo, hi, s0, nint, mode), pieces

    def _modes(self, lo: int, hi: int, s0: int, nint: int, mode: np.ndarray) -> np.ndarray:
        """Modes at the window's grid points (nint + 1, c) from its jumps ``lo:hi``.

        Each jump changes its path's mode by ``to - from`` from the next grid point on;
        the changes of a path telescope, so a cumulative sum gives the modes.
        """
        jp, jt, jfrom, jto = (a[lo:hi] for a in self.jumps)
        k = np.searchsorted(self.times, jt, side="right") - s0        # next grid point
        change = np.bincount(k * self.c + jp, weights=jto - jfrom,
                             minlength=(nint + 1) * self.c).reshape(nint + 1, self.c)
        return np.cumsum(change, axis=0).astype(np.int64) + mode

    def recorded(self, s: int) -> bool:
        return True


class DiscreteChain:
    """Discrete-time mode chain (transition matrix): one categorical draw per step."""

    def __init__(self, plan: Any, streams: list[Block], c: int) -> None:
        self.plan, self.streams, self.c = plan, streams, c
        steps = plan.steps
        self.first = int(steps[0])
        self.npoints = int(steps[-1]) - self.first + 1
        self.record_at = np.full(self.npoints, -1, dtype=np.int64)
        self.record_at[steps - self.first] = np.arange(steps.size)
        self.times = (np.arange(self.npoints) + self.first) * plan.dt
        self.times[steps - self.first] = plan.time
        self.trans_cum = cumulative(plan.generator)

    def initial_modes(self) -> np.ndarray:
        return initial_modes(self.plan.pi0, self.streams, self.c)

    def window(self, s0: int, nint: int, mode: np.ndarray, dxi: np.ndarray):
        u = np.empty((nint, self.c))
        for b in self.streams:
            u[:, b.slice] = b.chain.random((nint, b.size))
        modes = np.empty((nint + 1, self.c), dtype=np.int64)
        modes[0] = mode
        for i in range(nint):
            modes[i + 1] = categorical(self.trans_cum[modes[i]], u[i])
        return modes, None

    def recorded(self, s: int) -> bool:
        return self.record_at[s] >= 0
