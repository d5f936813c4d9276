"""BLAS thread limits around loops of small dense products, safe across Python threads.

On many threads OpenBLAS spends more time waking and synchronising its workers than
computing small products (20x slower products measured on a loaded two-core machine), so
the Krylov loops of the moment equations and the simulation engine run BLAS on one thread
and take their parallelism elsewhere (chunks on an executor).  The limit is process-wide:
concurrent users (chunks on a thread executor) share one limit, set by the first to enter
and restored by the last to leave; a nested or concurrent request for another limit keeps
the one in force.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import threadpoolctl

_lock = threading.Lock()
_users = 0
_limiter = None
_controller: threadpoolctl.ThreadpoolController | None = None


@contextmanager
def blas_threads(limit: int | None) -> Iterator[None]:
    """Limit BLAS to ``limit`` threads while any caller in this process is inside it.

    ``limit`` None leaves BLAS alone.
    """
    if limit is None:
        yield
        return
    global _users, _limiter, _controller
    with _lock:
        if _users == 0:
            if _controller is None:   # inspecting the loaded libraries costs about a millisecond
                _controller = threadpoolctl.ThreadpoolController()
            _limiter = _controller.limit(limits=limit, user_api="blas")
        _users += 1
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0 and _limiter is not None:
                _limiter.restore_original_limits()
                _limiter = None
