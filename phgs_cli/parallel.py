"""Parallel loops over compiled chunk kernels, driven from a pool of Python threads.

Every parallel kernel is a plain ``@njit(nogil=True)`` function over one chunk of its loop;
the threads here call it chunk after chunk (each takes the next unclaimed chunk, so busy and
empty chunks balance), and numba releases the GIL inside it. The same loops under numba's
``prange`` cost far more first compile each (its parfor analysis and gufunc wrapper), and
typed the tile loops' chunk index twice (int64 and uint64), compiling them twice; a plain
function compiles once.

The chunk kernels are compiled with ``error_model="numpy"`` (a division by zero gives inf
or NaN, as under ``prange``, whose loop bodies numba compiles that way): the default
``"python"`` model checks every division to raise, which stopped LLVM from vectorising the
backward's pixel loops.

The thread count is numba's (``NUMBA_NUM_THREADS``, else the CPU count), so the settings
that bound numba's threads bound these too.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numba

from phgs_cli.kernel_cache import install as _install_kernel_cache

# numba's own hook installs it at the first dispatch, but two threads dispatching at once
# race past that hook; installed here, it is in place before any pool thread starts.
_install_kernel_cache()

_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None


def _forget_pool() -> None:
    # A forked child inherits the pool object but none of its threads: work submitted to it
    # would never run. The child starts a pool of its own on first use.
    global _pool
    _pool = None


os.register_at_fork(after_in_child=_forget_pool)


def thread_count() -> int:
    """Threads a parallel loop uses (numba's configured count)."""
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(thread_count(), thread_name_prefix="phgs-kernel")
        return _pool


def for_chunks(kernel: Callable, n_chunks: int, *args) -> None:
    """Run ``kernel(c, n_chunks, *args)`` for every chunk ``c`` in ``0..n_chunks-1``.

    The chunks must write disjoint outputs. The first exception a chunk raises is raised
    here once every thread has stopped.
    """
    threads = min(thread_count(), n_chunks)
    if threads <= 1:
        for c in range(n_chunks):
            kernel(c, n_chunks, *args)
        return
    chunks = iter(range(n_chunks))  # next() on a range iterator is atomic under the GIL
    stop = threading.Event()

    def work():
        try:
            for c in chunks:
                if stop.is_set():
                    return
                kernel(c, n_chunks, *args)
        except BaseException:
            stop.set()
            raise

    futures = [_executor().submit(work) for _ in range(threads - 1)]
    try:
        work()  # the calling thread takes chunks too
    finally:
        errors = [f.exception() for f in futures]
    for e in errors:
        if e is not None:
            raise e


def for_ranges(kernel: Callable, n: int, *args, chunks: int = 64) -> None:
    """Run ``kernel(lo, hi, *args)`` over ``chunks`` contiguous ranges covering ``0..n-1``."""
    size = max(1, -(-n // chunks))
    bounds = [(lo, min(n, lo + size)) for lo in range(0, n, size)]

    def one(c, _n, *a):
        lo, hi = bounds[c]
        kernel(lo, hi, *a)

    if bounds:
        for_chunks(one, len(bounds), *args)


__all__ = ["for_chunks", "for_ranges", "thread_count"]
