"""Which source pixel each Gaussian came from, and its layer among that pixel's Gaussians.

Works for any file: a Gaussian's pixel is where its centre projects in the source camera.
Feed-forward backbones place the K Gaussians of a pixel on (nearly) the same camera ray, so
ranking by depth among the Gaussians that share a projected pixel recovers the layer (0 =
front). Pixels outside the image (Flash3D's 32-px padding) still get integer coordinates and
layers; only their edge response is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phgs_cli.camera import Camera


@dataclass
class SourcePixels:
    """Per-Gaussian source-pixel lookup.

    Attributes:
        col, row: [N] int64 pixel coordinates (may lie outside the image).
        depth: [N] camera depth.
        inside: [N] bool, the centre projects into the image in front of the camera.
        layer: [N] int64 rank by depth among Gaussians of the same pixel (0 = front);
            Gaussians behind the camera are all layer 0.
        width: image width, for ``flat_index``.
    """

    col: np.ndarray
    row: np.ndarray
    depth: np.ndarray
    inside: np.ndarray
    layer: np.ndarray
    width: int

    @property
    def flat_index(self) -> np.ndarray:
        """[N] row-major pixel index into the image, 0 where not ``inside``."""
        return np.where(self.inside, self.row * self.width + self.col, 0)


def source_pixels(means: np.ndarray, camera: Camera) -> SourcePixels:
    """Project [N, 3] centres into ``camera`` and rank them by depth per pixel."""
    u, v, z = camera.project(means)
    front = z > 0
    # Behind-camera Gaussians get a sentinel pixel so they form one group of their own.
    big = np.iinfo(np.int64).max // 4
    with np.errstate(invalid="ignore"):
        col = np.where(front, np.floor(np.nan_to_num(u, nan=0.0, posinf=big, neginf=-big)), 0)
        row = np.where(front, np.floor(np.nan_to_num(v, nan=0.0, posinf=big, neginf=-big)), 0)
    col = np.clip(col, -big, big).astype(np.int64)
    row = np.clip(row, -big, big).astype(np.int64)
    inside = front & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    layer = _depth_ranks(col, row, np.where(front, z, 0.0), front)
    return SourcePixels(col, row, z, inside, layer, camera.width)


def _depth_ranks(col, row, z, front) -> np.ndarray:
    n = len(col)
    # Group key: (front, row, col); order by depth inside a group. lexsort keys: last is primary.
    order = np.lexsort((z, col, row, ~front))
    c, r, f = col[order], row[order], front[order]
    new_group = np.ones(n, dtype=bool)
    new_group[1:] = (c[1:] != c[:-1]) | (r[1:] != r[:-1]) | (f[1:] != f[:-1])
    starts = np.flatnonzero(new_group)
    group_start = np.repeat(starts, np.diff(np.append(starts, n)))
    ranks_sorted = np.arange(n) - group_start
    ranks_sorted[~f] = 0
    layer = np.empty(n, dtype=np.int64)
    layer[order] = ranks_sorted
    return layer


# Pixel grids of known backbones: (padding in pixels, fixed grid size or None for image size).
KNOWN_GRIDS = {
    "flash3d": (32, None),
    "pixel-aligned": (0, None),
    "sharp": (0, (768, 768)),
}


def grid_shape(n: int, camera: Camera) -> tuple[str, int, int, int] | None:
    """Recognise a layer-major ``K x H x W`` grid from the count alone.

    Returns:
        ``(name, K, H, W)`` of the first known grid with ``n == K * H * W``, else None.
    """
    for name, (pad, fixed) in KNOWN_GRIDS.items():
        h, w = fixed if fixed else (camera.height + 2 * pad, camera.width + 2 * pad)
        if n % (h * w) == 0 and 1 <= n // (h * w) <= 4:
            return name, n // (h * w), h, w
    return None


def grid_layers(n: int, camera: Camera) -> np.ndarray | None:
    """[N] layer index from a known grid order (layer-major), or None if no grid matches."""
    shape = grid_shape(n, camera)
    if shape is None:
        return None
    _, k, h, w = shape
    return np.repeat(np.arange(k, dtype=np.int64), h * w)
