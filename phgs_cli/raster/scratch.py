"""Buffers that a loop of renders reuses from one step to the next.

The fit renders and differentiates the same set dozens of times, and every step needs the
same large arrays (the packed projection, the per-pair gradients, the per-Gaussian sums).
Fresh arrays of that size come from fresh pages, which the kernel maps and zeroes on first
touch at every step; a buffer kept across steps is written in place instead. The values
are the same: a buffer handed out by :meth:`Scratch.zeros` is zero-filled, and one handed out
by :meth:`Scratch.empty` goes only where the caller reads no element it has not written.
"""

from __future__ import annotations

import numpy as np


class Scratch:
    """Named buffers, each grown to the most bytes asked of it and handed out as a prefix.

    A name holds one buffer at a time: asking for it again returns the same memory, whatever
    the shape and dtype, so an array from an earlier request under that name must no longer
    be in use. Arrays whose lives do not overlap (a step's full projection table, dead once
    its listed rows are gathered, and its per-pair gradients) share one name
    (:data:`TRANSIENT`), so keeping them costs no more memory than the largest of them.
    """

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def empty(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """An array of ``shape`` and ``dtype`` with undefined contents (C-contiguous)."""
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        buf = self._buffers.get(name)
        if buf is None or buf.nbytes < nbytes:
            buf = np.empty(nbytes, np.uint8)
            self._buffers[name] = buf
        return buf[:nbytes].view(dtype).reshape(shape)

    def zeros(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """:meth:`empty`, zero-filled."""
        out = self.empty(name, shape, dtype)
        out.fill(0)
        return out

    def zeros_parts(self, name: str, specs) -> list[np.ndarray]:
        """Zero-filled arrays ``[(shape, dtype), ...]`` side by side in one buffer (each
        start aligned to 64 bytes), for arrays that live and die together."""
        sizes = [int(np.prod(shape, dtype=np.int64)) * np.dtype(dt).itemsize for shape, dt in specs]
        starts = np.concatenate([[0], np.cumsum([-(-n // 64) * 64 for n in sizes])])
        buf = self.empty(name, (int(starts[-1]),), np.uint8)
        buf.fill(0)
        return [buf[a : a + n].view(dt).reshape(shape)
                for a, n, (shape, dt) in zip(starts, sizes, specs, strict=False)]  # fmt: skip


# The name of the buffer that arrays used only inside one call share.
TRANSIENT = "transient"


def empty(scratch: Scratch | None, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """``scratch.empty(...)``, or a new array where ``scratch`` is None."""
    return np.empty(shape, dtype) if scratch is None else scratch.empty(name, shape, dtype)


def zeros(scratch: Scratch | None, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """``scratch.zeros(...)``, or a new array where ``scratch`` is None."""
    return np.zeros(shape, dtype) if scratch is None else scratch.zeros(name, shape, dtype)


def zeros_parts(scratch: Scratch | None, name: str, specs) -> list[np.ndarray]:
    """``scratch.zeros_parts(...)``, or new arrays where ``scratch`` is None."""
    if scratch is None:
        return [np.zeros(shape, dt) for shape, dt in specs]
    return scratch.zeros_parts(name, specs)
