"""Exceptions raised by the phgs library.

Every error names the file it concerns (when there is one) so the CLI can print a single line
``path: message`` and exit with code 1.
"""

from __future__ import annotations

from pathlib import Path


class PhgsError(Exception):
    """Base class: a known failure caused by the input, not a bug."""

    def __init__(self, message: str, path: str | Path | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        super().__init__(self.__str__())

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class PlyError(PhgsError):
    """A PLY file is malformed, truncated, or lacks what a Gaussian file needs.

    Carries the element, row and property where known, like plyfile's errors.
    """

    def __init__(
        self,
        message: str,
        path: str | Path | None = None,
        *,
        element: str | None = None,
        row: int | None = None,
        prop: str | None = None,
    ):
        self.element = element
        self.row = row
        self.prop = prop
        where = []
        if element is not None:
            where.append(f"element {element!r}")
        if row is not None:
            where.append(f"row {row}")
        if prop is not None:
            where.append(f"property {prop!r}")
        full = f"{', '.join(where)}: {message}" if where else message
        super().__init__(full, path)


class CameraError(PhgsError):
    """A camera file is missing, malformed, or does not fit the image."""


class ImageError(PhgsError):
    """An image cannot be read."""


class InvalidGaussiansError(PhgsError):
    """Gaussian parameters contain NaN or Inf values."""


class UsageError(PhgsError):
    """Arguments that make no sense together (exit code 2 in the CLI)."""


class OutputError(PhgsError):
    """An output path cannot be written (exists, folder missing, equals the input)."""


class FormatError(PhgsError):
    """A compressed Gaussian file (.splat, .spz, .sog, .compressed.ply) is malformed."""
