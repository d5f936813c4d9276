"""One BLAS thread while the engine runs, safely when chunks run in several threads."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import threadpoolctl

#: BLAS threads inside a chunk.  Its products are small; on more threads OpenBLAS spends
#: more time waking and synchronising workers than computing (20x slower products measured
#: on a loaded two-core machine).  Parallelism comes from chunks on an executor instead.
ENGINE_BLAS_THREADS = 1

_lock = threading.Lock()
_users = 0
_limit: threadpoolctl.threadpool_limits | None = None


@contextmanager
def engine_blas_threads() -> Iterator[None]:
    """Limit BLAS to :data:`ENGINE_BLAS_THREADS` while any chunk of this process runs.

    The limit is process-wide, so concurrent chunks (a thread executor) share one limit,
    set by the first to enter and restored by the last to leave.
    """
    global _users, _limit
    with _lock:
        if _users == 0:
            _limit = threadpoolctl.threadpool_limits(limits=ENGINE_BLAS_THREADS,
                                                     user_api="blas")
        _users += 1
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0 and _limit is not None:
                _limit.restore_original_limits()
                _limit = None
