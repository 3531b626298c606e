"""The fast path: numpy/numba pipeline wrapped in a ``torch.autograd.Function``.

Forward: project (per Gaussian) -> bin into tiles -> composite (per tile). Backward: per-tile
re-traversal -> per-Gaussian reduction -> projection backward. All kernels run in float32 on
the pixels (gsplat's precision); other dtypes are converted at the boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch

from phgs_cli.raster.backward import N_GRAD, raster_backward
from phgs_cli.raster.forward import raster_forward, reduce_pairs
from phgs_cli.raster.project import PROJ_COLS, project_backward, project_forward
from phgs_cli.raster.tiles import bin_gaussians

# Tiles differ a lot in cost (empty sky vs. dense foreground); small chunks balance the threads.
_TILE_CHUNK = 4


@dataclass
class Settings:
    """Camera and rasterization settings, as plain numbers the kernels take."""

    view: np.ndarray  # [4, 4] float64 world-to-camera
    campos: np.ndarray  # [3] float64 camera centre in world
    intr: np.ndarray  # [6] float64 fx, fy, cx, cy, width, height
    width: int
    height: int
    degree: int
    eps2d: float
    near: float
    far: float

    @classmethod
    def make(cls, camera, degree, eps2d, near, far) -> Settings:
        view = np.ascontiguousarray(camera.world_to_camera, dtype=np.float64)
        campos = -view[:3, :3].T @ view[:3, 3]
        intr = np.array(
            [camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height], np.float64
        )
        return cls(
            view, campos, intr, int(camera.width), int(camera.height), int(degree),
            float(eps2d), float(near), float(far),
        )  # fmt: skip


def _f32(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float32).numpy())


def forward_numpy(means, quats, log_scales, logits, sh, s: Settings):
    """Render with the kernels from float32 numpy arrays.

    Returns:
        dict of numpy arrays: ``color`` [H, W, 3] (premultiplied), ``trans`` [H, W],
        ``depth`` [H, W] (sum of w z), ``last`` [H, W], ``radii`` [N, 2], ``weight_sum`` [N],
        and for the backward ``order`` (visible Gaussians front to back), ``proj`` (their
        packed rows in that order), ``offsets``, ``ids`` (tile lists into ``proj``).
    """
    n = means.shape[0]
    proj = np.empty((n, PROJ_COLS), np.float32)
    radii = np.empty((n, 2), np.int32)
    project_forward(
        means, quats, log_scales, logits, sh, s.degree, s.view, s.campos, s.intr,
        s.eps2d, s.near, s.far, proj, radii,
    )  # fmt: skip
    order, proj_s, offsets, ids = bin_gaussians(proj, radii, s.width, s.height)
    h, w = s.height, s.width
    color = np.empty((h, w, 3), np.float32)
    trans = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32)
    last = np.empty((h, w), np.int32)
    pair_w = np.zeros(ids.shape[0], np.float32)
    old = numba.set_parallel_chunksize(_TILE_CHUNK)
    try:
        raster_forward(proj_s, offsets, ids, w, h, color, trans, depth, last, pair_w)
    finally:
        numba.set_parallel_chunksize(old)
    weight_sum = np.zeros(n, np.float64)
    weight_sum[order] = reduce_pairs(ids, pair_w, len(order))[:, 0]
    return {
        "color": color, "trans": trans, "depth": depth, "last": last, "radii": radii,
        "weight_sum": weight_sum, "proj": proj_s, "order": order, "offsets": offsets,
        "ids": ids,
    }  # fmt: skip


def backward_numpy(params, fwd, v_color, v_alpha, v_depth, s: Settings):
    """Parameter gradients (float64 numpy, shaped as ``params``) from image gradients."""
    means, quats, log_scales, logits, sh = params
    n = means.shape[0]
    ids = fwd["ids"]
    pair_grad = np.zeros((ids.shape[0], N_GRAD), np.float32)
    old = numba.set_parallel_chunksize(_TILE_CHUNK)
    try:
        raster_backward(
            fwd["proj"], fwd["offsets"], ids, s.width, s.height, fwd["trans"], fwd["last"],
            v_color, v_alpha, v_depth, pair_grad,
        )  # fmt: skip
    finally:
        numba.set_parallel_chunksize(old)
    vg = np.zeros((n, N_GRAD), np.float64)
    vg[fwd["order"]] = reduce_pairs(ids, pair_grad, len(fwd["order"]))
    out = [np.zeros(a.shape, np.float64) for a in params]
    project_backward(
        means, quats, log_scales, logits, sh, s.degree, s.view, s.campos, s.intr, s.eps2d,
        fwd["radii"], vg, *out,
    )  # fmt: skip
    return out


class RasterizeFunction(torch.autograd.Function):
    """Differentiable fast render: outputs premultiplied colour, alpha, sum(w z), radii, weights.

    Background and the expected-depth division are applied outside, in plain torch.
    """

    @staticmethod
    def forward(ctx, means, quats, log_scales, opacity_logits, sh, settings):
        params = tuple(_f32(t) for t in (means, quats, log_scales, opacity_logits, sh))
        fwd = forward_numpy(*params, settings)
        ctx.params = params
        ctx.fwd = fwd
        ctx.settings = settings
        ctx.dtypes = [t.dtype for t in (means, quats, log_scales, opacity_logits, sh)]
        dev = means.device
        dt = means.dtype if means.dtype.is_floating_point else torch.float32
        color = torch.from_numpy(fwd["color"]).to(dev, dt)
        alpha = torch.from_numpy(1.0 - fwd["trans"]).to(dev, dt)
        depth = torch.from_numpy(fwd["depth"]).to(dev, dt)
        radii = torch.from_numpy(fwd["radii"]).to(dev)
        wsum = torch.from_numpy(fwd["weight_sum"]).to(dev, dt)
        ctx.mark_non_differentiable(radii, wsum)
        return color, alpha, depth, radii, wsum

    @staticmethod
    def backward(ctx, v_color, v_alpha, v_depth, _v_radii, _v_wsum):
        dev = v_color.device
        grads = backward_numpy(
            ctx.params, ctx.fwd, _f32(v_color), _f32(v_alpha), _f32(v_depth), ctx.settings
        )
        out = [torch.from_numpy(g).to(dev, dt) for g, dt in zip(grads, ctx.dtypes, strict=True)]
        return (*out, None)


def sh_degree_of(sh: torch.Tensor, sh_degree) -> int:
    k = sh.shape[1]
    have = math.isqrt(k) - 1
    if (have + 1) ** 2 != k or have > 3:
        raise ValueError(f"sh has {k} coefficients per channel, expected 1, 4, 9 or 16")
    if sh_degree is None:
        return have
    if not 0 <= sh_degree <= have:
        need = (sh_degree + 1) ** 2
        raise ValueError(f"sh_degree={sh_degree} needs {need} coefficients per channel, got {k}")
    return int(sh_degree)
