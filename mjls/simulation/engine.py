"""One chunk of paths: the step loop shared by both time domains, and what it records.

Each step maps ``x_k`` to ``Phi_i x_k + Gamma_i [u_k, d_k] + L_i xi_k`` with ``i = r(t_k)``:
one product of ``z_k = [x_k, u_k, d_k, xi_k]`` for all paths with the operators of all
modes side by side, from which each path takes its own mode's columns.  The chain does not
depend on the state, so per window of :data:`~.streams.STEPS_PER_DRAW` grid points the
normal draws, the modes at the grid points and the exact maps of the steps in which a
path's chain jumps (:mod:`.chain`) are prepared before the window's steps are taken; in a
step, only the few paths whose chain jumps in it take their own map instead.  The loop
runs on one BLAS thread (:mod:`.threads`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._threads import blas_threads
from .chain import ContinuousChain, DiscreteChain
from .controller import Controller
from .flow import ENGINE_BLAS_THREADS, Flow
from .result import mode_counts
from .streams import PATHS_PER_STREAM, STEPS_PER_DRAW, Block, fill_normals, stream


@dataclass
class Plan:
    """Everything a chunk needs, validated and picklable."""

    discrete: bool
    dt: float                        # sample period in discrete time, 0 in continuous time
    time: np.ndarray                 # (T,) sample times
    steps: np.ndarray | None         # discrete time: step index of each sample time
    dims: tuple[int, int, int, int, int]   # N, n, m, l, nz (noise columns)
    C: np.ndarray                    # (N, p, n)
    D: np.ndarray                    # (N, p, q)
    generator: np.ndarray            # (N, N) rates or transition probabilities
    x0: np.ndarray                   # (n,)
    pi0: np.ndarray                  # (N,)
    dist: np.ndarray                 # (l, K): d per interval (continuous) or per step
    controller: Controller | None
    meas_scale: float
    flow: Flow | None                # continuous time: exact maps of pieces of steps
    ops: list[np.ndarray]            # distinct step operators (n+m+l+nz, N n)
    op_of_step: np.ndarray           # (K,) index into ops of every step
    events: dict[str, Callable[[float, np.ndarray], Any]] = field(default_factory=dict)
    return_paths: bool = True


@dataclass
class ChunkOut:
    states: np.ndarray | None        # (T, c, n), time-major
    outputs: np.ndarray | None       # (T, c, p), with a controller only
    inputs: np.ndarray | None        # (T, c, m), with a controller only
    modes: np.ndarray | None         # (T, c)
    block_mean: np.ndarray | None    # (nb, n, T), without paths only
    block_m2: np.ndarray | None      # (nb, n, n, T)
    block_sizes: list[int]
    mode_counts: np.ndarray | None   # (N, T), without paths only
    events: dict[str, np.ndarray]


def side_by_side(M: np.ndarray) -> np.ndarray:
    """``[M_0^T, ..., M_{N-1}^T]`` (a, N b) from a stack M (N, b, a): one product for all modes."""
    return np.ascontiguousarray(np.concatenate(list(np.swapaxes(M, -1, -2)), axis=1))


def read_only_view(a: np.ndarray) -> np.ndarray:
    """A read-only view (no copy) of engine storage handed to user code."""
    view = a.view()
    view.flags.writeable = False
    return view


def run_chunk(plan: Plan, root: np.random.SeedSequence, blocks: list[tuple[int, int]],
              chunk_index: int) -> ChunkOut:
    """Simulate the blocks ``(index, size)`` of one chunk."""
    starts = np.cumsum([0] + [size for _, size in blocks])
    streams = [Block(root, b, int(s), size)
               for (b, size), s in zip(blocks, starts[:-1], strict=True)]
    c = int(starts[-1])
    controller = None
    if plan.controller is not None:
        controller = copy.deepcopy(plan.controller)
        controller.reset(c, stream(root, 1, chunk_index))
    chain = (DiscreteChain if plan.discrete else ContinuousChain)(plan, streams, c)
    rec = Recorder(plan, streams, c)
    with blas_threads(ENGINE_BLAS_THREADS):
        Loop(plan, chain, streams, c, controller, rec).run()
    return rec.output()


def check_event(hit: Any, name: str, c: int) -> np.ndarray:
    arr = np.asarray(hit)
    if arr.shape != (c,) or arr.dtype != bool:
        raise ValueError(
            f"event {name!r} must return a boolean array of shape ({c},) (one per path in "
            f"the chunk), got {arr.dtype} array of shape {arr.shape}"
        )
    return arr


class NonFiniteInputs(ValueError):
    """The controller returned NaN or infinite inputs (the driver adds the likely cause)."""


def check_input(u: Any, c: int, m: int) -> np.ndarray:
    arr = np.asarray(u)
    if arr.dtype.kind not in "fiu" or arr.shape != (c, m):
        raise ValueError(
            f"the controller must return a real array of shape ({c}, {m}) (n_paths, m), got "
            f"{arr.dtype} array of shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise NonFiniteInputs("the controller returned NaN or infinite inputs")
    return arr


class Recorder:
    """Stores the paths (time-major) or per-block moments, and the event times of a chunk."""

    def __init__(self, plan: Plan, streams: list[Block], c: int) -> None:
        N, n, m = plan.dims[:3]
        p, T = plan.C.shape[1], plan.time.size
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
        view = read_only_view(x)
        for name, pred in self.events.items():
            hit = check_event(pred(t, view), name, self.c)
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
            if not in_place:
                self.states[j0:j1] = X
                if self.outputs is not None:
                    self.outputs[j0:j1] = Y
                    self.inputs[j0:j1] = U
            return
        self.mode_counts[:, j0:j1] = mode_counts(modes, self.N)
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

    def record_window(self, chain: Any, s0: int, X, Y, U, modes, direct: bool) -> None:
        """Store a window's grid points that are sample times (all but skipped steps)."""
        record_at = getattr(chain, "record_at", None)
        if direct or record_at is None:
            self.record(s0, X, Y, U, modes, direct)
            return
        at = record_at[s0:s0 + X.shape[0]]
        sel = np.flatnonzero(at >= 0)
        if sel.size:
            self.record(int(at[sel[0]]), X[sel], None if Y is None else Y[sel],
                        None if U is None else U[sel], modes[sel], False)

    def output(self) -> ChunkOut:
        return ChunkOut(self.states, self.outputs, self.inputs, self.modes, self.mean,
                        self.m2, self.sizes, self.mode_counts, self.first)


class Loop:
    """The buffers of one chunk and its step loop."""

    def __init__(self, plan: Plan, chain: Any, streams: list[Block], c: int,
                 controller: Controller | None, rec: Recorder) -> None:
        self.plan, self.chain, self.streams, self.c = plan, chain, streams, c
        self.controller, self.rec = controller, rec
        N, n, m, l, nz = plan.dims
        self.total = chain.npoints
        W = min(STEPS_PER_DRAW, self.total)
        # Every grid point is a sample time (always in continuous time): store in place.
        self.direct = rec.keep and chain.npoints == plan.time.size
        self.Z = np.empty((W, c, n + m + l + nz))            # z_k = [x_k, u_k, d_k, xi_k]
        self.X = None if self.direct else np.empty((W + 1, c, n))
        self.tmp = np.empty((c, N * n))
        self.q = plan.D.shape[2] if controller is not None and np.any(plan.D) else 0
        if controller is not None:
            CD = np.concatenate([plan.C, plan.meas_scale * plan.D[:, :, :self.q]], 2)
            self.cd = side_by_side(CD)
            p = plan.C.shape[1]
            self.meas = np.empty((W, c, n + self.q))          # [x_k, measurement noise]
            self.Y = None if self.direct else np.empty((W, c, p))
            self.U = None if self.direct else np.empty((W, c, m))
            self.tmp_y = np.empty((c, N * p))

    def run(self) -> None:
        x = np.tile(self.plan.x0, (self.c, 1))
        mode = self.chain.initial_modes()
        for s0 in range(0, self.total, STEPS_PER_DRAW):
            x, mode = self.window(s0, x, mode)

    def window(self, s0: int, x: np.ndarray, mode: np.ndarray):
        """Prepare and take the steps of the window starting at grid point ``s0``."""
        plan, c, rec = self.plan, self.c, self.rec
        N, n, m, l = plan.dims[:4]
        s1 = min(s0 + STEPS_PER_DRAW, self.total)
        nint, npts = min(s1, self.total - 1) - s0, s1 - s0
        Z = self.Z[:nint]
        Z[:, :, n + m:n + m + l] = plan.dist[:, s0:s0 + nint].T[:, None, :]
        fill_normals(Z[:, :, n + m + l:], self.streams, "step")
        mode_at, jumps = self.chain.window(s0, nint, mode, Z[:, :, n + m:])
        flat = np.arange(c) * N + mode_at                   # row of each path's own mode
        X = rec.states[s0:s0 + nint + 1] if self.direct else self.X[:nint + 1]
        X[0] = x
        Y = U = None
        if self.controller is not None:
            Y = rec.outputs[s0:s1] if self.direct else self.Y[:npts]
            U = rec.inputs[s0:s1] if self.direct else self.U[:npts]
            fill_normals(self.meas[:npts, :, n:], self.streams, "meas")
        self.steps(s0, npts, nint, X, Y, U, mode_at, flat, jumps)
        rec.record_window(self.chain, s0, X[:npts], Y, U, mode_at[:npts], self.direct)
        return (X[nint] if self.direct else X[nint].copy()), mode_at[nint]

    def steps(self, s0: int, npts: int, nint: int, X, Y, U, mode_at, flat, jumps) -> None:
        """The step loop: the only per-step Python code of the engine."""
        plan, chain, rec, controller = self.plan, self.chain, self.rec, self.controller
        n, m = plan.dims[1], plan.dims[2]
        ops = [plan.ops[k] for k in plan.op_of_step[s0:s0 + nint]]
        tmp, Z = self.tmp, self.Z
        rows = tmp.reshape(-1, n)
        t_of = chain.times
        ptr = None if jumps is None else jumps.ptr
        for i in range(npts):
            s = s0 + i
            x = X[i]
            u = None
            if controller is not None:
                u = self.control(i, float(t_of[s]), x, mode_at[i], flat[i], Y[i])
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
            x_next = rows.take(flat[i], axis=0, out=X[i + 1])
            if ptr is not None and ptr[i + 1] > ptr[i]:
                jumps.apply(i, x, u, x_next)

    def control(self, i: int, t: float, x: np.ndarray, mode: np.ndarray, flat: np.ndarray,
                y_out: np.ndarray) -> np.ndarray:
        """Measure ``y = C x + D xi`` into ``y_out`` and call the controller."""
        meas = self.meas[i]
        meas[:, :self.plan.dims[1]] = x
        np.matmul(meas, self.cd, out=self.tmp_y)
        y = np.take(self.tmp_y.reshape(-1, y_out.shape[1]), flat, axis=0, out=y_out)
        u = self.controller(t, read_only_view(y), read_only_view(mode))
        return check_input(u, self.c, self.plan.dims[2])
