"""Buffers that a loop of renders reuses from one step to the next.

The fit renders and differentiates the same set dozens of times, and every step needs the
same large arrays (the packed projection, the per-pair gradients, the per-Gaussian sums).
Fresh arrays of that size come from fresh pages, which the kernel maps and zeroes on first
touch at every step; a buffer kept across steps is written in place instead. The values
are the same: a buffer handed out by :meth:`Scratch.zeros` is zero-filled, one handed out
by :meth:`Scratch.empty` is only handed where the caller writes every element.
"""

from __future__ import annotations

import numpy as np


class Scratch:
    """Named buffers, each grown to the most rows asked of it and handed out as a prefix.

    A name holds one buffer at a time: asking for it again returns the same memory, so an
    array from an earlier request under that name must no longer be in use.
    """

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def empty(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """An array of ``shape`` and ``dtype`` with undefined contents (C-contiguous)."""
        dtype = np.dtype(dtype)
        rows, rest = shape[0], tuple(shape[1:])
        buf = self._buffers.get(name)
        if buf is None or buf.dtype != dtype or buf.shape[1:] != rest or buf.shape[0] < rows:
            buf = np.empty((rows, *rest), dtype)
            self._buffers[name] = buf
        return buf[:rows]

    def zeros(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """:meth:`empty`, zero-filled."""
        out = self.empty(name, shape, dtype)
        out.fill(0)
        return out


def empty(scratch: Scratch | None, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """``scratch.empty(...)``, or a new array where ``scratch`` is None."""
    return np.empty(shape, dtype) if scratch is None else scratch.empty(name, shape, dtype)


def zeros(scratch: Scratch | None, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """``scratch.zeros(...)``, or a new array where ``scratch`` is None."""
    return np.zeros(shape, dtype) if scratch is None else scratch.zeros(name, shape, dtype)
