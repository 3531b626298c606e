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

from phgs_cli.io.camera import Camera


@dataclass
class SourcePixels:
    """Per-Gaussian source-pixel lookup.

    Attributes:
        col, row: [N] int32 pixel coordinates (may lie outside the image).
        depth: [N] camera depth.
        inside: [N] bool, the centre projects into the image in front of the camera.
        layer: [N] int32 rank by depth among Gaussians of the same pixel (0 = front);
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
        # int32: an image has far fewer than 2^31 pixels.
        idx = np.where(self.inside, self.row, 0)
        idx *= self.width
        idx += np.where(self.inside, self.col, 0)
        return idx


def source_pixels(means: np.ndarray, camera: Camera) -> SourcePixels:
    """Project [N, 3] centres into ``camera`` and rank them by depth per pixel."""
    col, row, z, front, inside = _project(means, camera)
    layer = _depth_ranks(col, row, np.where(front, z, 0.0), front)
    return SourcePixels(col, row, z, inside, layer, camera.width)


def pixel_values(means: np.ndarray, camera: Camera, pixel_map: np.ndarray) -> np.ndarray:
    """[N] float64 value of the [H, W] ``pixel_map`` at each centre's pixel in ``camera``, 0
    where the centre is outside the image or behind the camera: what
    ``ScoreContext.gather`` gives, without the depth ranking (for views beside the first)."""
    col, row, _, _, inside = _project(means, camera)
    out = np.zeros(len(col), dtype=np.float64)
    out[inside] = pixel_map[row[inside], col[inside]]
    return out


def _project(means: np.ndarray, camera: Camera):
    """[N] int32 column and row, depth, in front of the camera, and inside the image."""
    u, v, z = camera.project(means)
    front = z > 0
    col = _pixel_coord(u, front)
    del u
    row = _pixel_coord(v, front)
    del v
    inside = front & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    return col, row, z, front, inside


# Pixel coordinates are clipped to +-2^30: far outside any image, and int32 holds them
# (int32 rather than int64 keeps a SHARP-size file's lookup 10 MB smaller).
_LIMIT = 2**30


def _pixel_coord(x: np.ndarray, front: np.ndarray) -> np.ndarray:
    """[N] int32 floor of the coordinates; 0 behind the camera or where not a number."""
    c = np.floor(x)
    np.clip(c, -_LIMIT, _LIMIT, out=c)
    c[~front | np.isnan(c)] = 0
    return c.astype(np.int32)


def _depth_ranks(col, row, z, front) -> np.ndarray:
    """[N] int32 rank by ``z`` among the Gaussians in front that share a pixel (ties by
    index), 0 behind the camera: ``np.lexsort((z, col, row, ~front))``'s groups ranked.

    A per-pixel file lists its Gaussians pixel by pixel in each layer: the pixel keys come
    nearly sorted, and their stable sort is fast (a four-key lexsort sorts all N four
    times). Where every pixel's run is then in depth order already (front layer first), a
    Gaussian's rank is its place in the run; otherwise a kernel sorts each run by depth.
    """
    layer = np.zeros(len(col), dtype=np.int32)
    ahead = np.flatnonzero(front)
    if ahead.size == 0:
        return layer
    # Coordinates lie within +-2^30 (_pixel_coord): shifted, each fits 32 bits.
    key = (row[ahead].astype(np.uint64) + np.uint64(_LIMIT)) << np.uint64(32)
    key |= col[ahead].astype(np.uint64) + np.uint64(_LIMIT)
    perm = np.argsort(key, kind="stable")
    key = key[perm]
    order = ahead[perm]
    zs = z[order]
    first = np.empty(len(perm), dtype=bool)
    first[0] = True
    np.not_equal(key[1:], key[:-1], out=first[1:])
    if not (~first[1:] & (zs[1:] < zs[:-1])).any():
        starts = np.flatnonzero(first)
        layer[order] = np.arange(len(perm)) - starts[np.cumsum(first) - 1]
        return layer
    from phgs_cli.reduce.pixel_runs import rank_runs

    rank_runs(order, key, np.ascontiguousarray(z, np.float64), layer)
    return layer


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
    return np.repeat(np.arange(k, dtype=np.int32), h * w)
