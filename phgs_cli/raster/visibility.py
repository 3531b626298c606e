"""Which Gaussians a set of views never shows.

A Gaussian draws nothing at a view when its blending weight there is zero: every pixel it
reaches has stopped before it, or sees it below the alpha threshold. One more case leaves the
weight zero yet matters: gsplat ends a pixel at the Gaussian that would take its
transmittance to 1e-4 or below, without drawing it, so that Gaussian still decides what lies
behind it at that pixel. Such a Gaussian "ends" the pixel and counts as shown.

A Gaussian shown at none of the views and inside all of their frusta can be made smaller
(scales down, nothing else changed) and every one of those renders stays the same bit for
bit: a narrower Gaussian has no larger alpha at any pixel, so it still reaches only pixels
that have stopped, or none above the threshold.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from phgs_cli.parallel import for_ranges
from phgs_cli.raster import consts
from phgs_cli.raster.forward import pixel_alpha, tile_box
from phgs_cli.raster.numpy_api import (
    Settings,
    forward_numpy,
    gaussian_arrays,
    shared_depth_order,
)
from phgs_cli.raster.project import CA, CB, CC, MX, MY, OP
from phgs_cli.raster.scratch import Scratch

# The scan below evaluates alpha in scalar code, the compositing kernel in vector code: a
# float32 rounding apart. A slightly lower bar marks every Gaussian the kernel might have
# stopped a pixel at (and perhaps a few more), never fewer.
_AMIN_SCAN = np.float32(consts.ALPHA_MIN * (1.0 - 1e-3))
_SIGMA_SCAN = np.float32(-1e-6)
# The same margin on the stopping test: a stop takes next T = T (1 - alpha) <= T_MIN, so
# alpha >= 1 - T_MIN / T, and none can once T > T_MIN / (1 - ALPHA_MAX).
_T_MIN_SCAN = np.float32(consts.T_MIN * (1.0 + 1e-3))
_T_CAN_STOP = np.float32(consts.T_MIN / (1.0 - consts.ALPHA_MAX) * (1.0 + 1e-3))


def pixel_enders(proj, offsets, ids, width, height, last, trans, out):
    """Mark the Gaussians that end a pixel without drawing it.

    A pixel still running takes every later Gaussian its alpha test passes, so the first
    entry after a pixel's last contributor that passes the test is the one it stopped at
    (none when the pixel ran to the end of its list). Its transmittance then stays at the
    final one ``T``, so the Gaussian that stopped it has ``alpha >= 1 - T_MIN / T``: entries
    whose peak opacity is below that are passed over unevaluated, and a pixel left above
    ``T_MIN / (1 - ALPHA_MAX)`` (0.1) can have been stopped by none.

    Args:
        proj: [M, 16] packed projection rows in depth order; offsets, ids: the tile lists.
        last: [H, W] int32 tile-list position of each pixel's last contributor (-1: none).
        trans: [H, W] float32 each pixel's final transmittance.
        out: [M] uint8, set to 1 at each row that ends a pixel (others left as they are).
    """
    for_ranges(_enders_range, offsets.shape[0] - 1, proj, offsets, ids, width, height, last,
               trans, out)  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _enders_range(lo, hi, proj, offsets, ids, width, height, last, trans, out):
    tiles_x = (width + consts.TILE - 1) // consts.TILE
    for t in range(lo, hi):
        x0, y0, tw, th = tile_box(t, tiles_x, width, height)
        start, end = offsets[t], offsets[t + 1]
        for iy in range(th):
            for ix in range(tw):
                tr = trans[y0 + iy, x0 + ix]
                if tr > _T_CAN_STOP:
                    continue
                need = max(_AMIN_SCAN, np.float32(1.0) - _T_MIN_SCAN / tr)
                # exp(-sigma) is above 1 by a rounding where sigma is a rounding below 0.
                need_op = need * np.float32(1.0 - 1e-5)
                x = np.float32(x0 + ix) + np.float32(0.5)
                y = np.float32(y0 + iy) + np.float32(0.5)
                for k in range(start + last[y0 + iy, x0 + ix] + 1, end):
                    g = ids[k]
                    if proj[g, OP] < need_op:  # alpha never exceeds the peak opacity
                        continue
                    _, _, sigma, _, _, alpha = pixel_alpha(
                        x, y, proj[g, MX], proj[g, MY], proj[g, CA], proj[g, CB],
                        proj[g, CC], proj[g, OP],
                    )  # fmt: skip
                    if sigma >= _SIGMA_SCAN and alpha >= need:
                        out[g] = 1
                        break


def unseen_in(gs, cameras, eps2d: float) -> np.ndarray:
    """[N] bool: the Gaussians inside every camera's frustum that none of them shows.

    Shown at a view: a non-zero blending weight there, or ending a pixel (module doc).

    Args:
        gs: the set (a GaussianSet).
        cameras: the views, each at its image size.
        eps2d: rasterizer dilation.
    """
    return renders_and_unseen(gs, cameras, eps2d, keep=False)[1]


def renders_and_unseen(
    gs, cameras, eps2d: float, keep: bool = True
) -> tuple[list[np.ndarray], np.ndarray]:
    """The set's render at each camera and :func:`unseen_in`'s mask, from one pass of renders.

    Returns:
        The renders ([H, W, 3] float32 each, over black, not clipped: ``render_colors``'s
        images; none where ``keep`` is False) and the [N] bool mask.
    """
    arrays = gaussian_arrays(gs)
    poses = [Settings.make(c, gs.sh_degree, eps2d, consts.NEAR, consts.FAR) for c in cameras]
    order = shared_depth_order(arrays[0], poses)
    unseen = np.ones(len(gs), bool)
    renders = []
    scratch = Scratch()  # each render's arrays are read before the next one's
    for settings in poses:
        fwd = forward_numpy(*arrays, settings, candidates=order(settings), scratch=scratch)
        ends = np.zeros(len(fwd["order"]), np.uint8)
        h, w = fwd["last"].shape
        pixel_enders(fwd["proj"], fwd["offsets"], fwd["ids"], w, h, fwd["last"], fwd["trans"],
                     ends)  # fmt: skip
        shown = fwd["weight_sum"] > 0
        shown[fwd["order"][ends == 1]] = True
        unseen &= (fwd["radii"][:, 0] > 0) & ~shown
        if keep:
            renders.append(fwd["color"])
    return renders, unseen
