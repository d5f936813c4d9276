"""The random streams of the engine: one set per block of paths, whatever the chunking."""

from __future__ import annotations

import numpy as np

#: Paths per block of random streams.  Results do not depend on chunking because every block
#: draws from its own streams; changing this constant changes the random numbers.
PATHS_PER_STREAM = 100

#: Grid steps per batch of pre-drawn random numbers (bounds memory; part of the stream layout).
STEPS_PER_DRAW = 64

#: Jump destinations and holding times drawn per path at a time (part of the stream layout).
JUMPS_PER_DRAW = 16


def stream(root: np.random.SeedSequence, *key: int) -> np.random.Generator:
    """The generator of the child of ``root`` with spawn key ``key`` (numpy's PCG64)."""
    seq = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, *key),
                                 pool_size=root.pool_size)
    return np.random.default_rng(seq)


class Block:
    """The random streams of one block of paths and its place in the chunk."""

    def __init__(self, root: np.random.SeedSequence, index: int, start: int, size: int):
        self.size = size
        self.slice = slice(start, start + size)
        self.chain = stream(root, 0, index, 0)       # initial modes, holding times, jumps
        self.step = stream(root, 0, index, 1)        # per-step process noise
        self.meas = stream(root, 0, index, 2)        # measurement noise


def fill_normals(out: np.ndarray, streams: list[Block], attr: str) -> None:
    """Fill ``out`` (count, c, dim) with standard normals, each block from its own stream."""
    if out.size:
        for b in streams:
            out[:, b.slice] = getattr(b, attr).standard_normal((out.shape[0], b.size,
                                                                out.shape[2]))
