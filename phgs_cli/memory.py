"""Process memory settings shared by the CLI and batch workers."""

from __future__ import annotations

import sys


def return_freed_memory() -> None:
    """Make glibc give large freed blocks back to the OS at once.

    Its default mmap threshold grows to the size of the first large block freed, after which
    every [N]-sized numpy temporary comes from the heap and is kept: peak RSS then counts
    temporaries long dead. A fixed 1 MiB threshold keeps the peak at the live data
    (about 5% of a compact run). No-op where glibc is absent.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 1 << 20)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass
