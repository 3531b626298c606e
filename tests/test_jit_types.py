"""Each kernel is compiled once (the tile loops once per index type): one type and layout in.

A second signature is a second cold compile (seconds per kernel on a first run or a fresh
CI machine), so these call each entry with the variants users produce (origins as [3] and
[M, 3], Fortran- and C-ordered parameters, the forward and backward pass) and count.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from helpers import make_set

from phgs_cli import sorting
from phgs_cli.io.camera import Camera
from phgs_cli.raster import backward, forward, gaussian_tensors, rasterize
from phgs_cli.raster.numpy_api import (
    Settings,
    backward_fixed,
    fixed_view,
    forward_fixed,
    gaussian_arrays,
)
from phgs_cli.reduce import covariance, matching, merge, merge_costs, neighbours
from phgs_cli.synth import kernels
from phgs_cli.synth.raycast import camera_rays, cast
from phgs_cli.synth.scene import random_scene


def test_the_tile_kernels_compile_once():
    rng = np.random.default_rng(0)
    n = 64
    gs = make_set(
        rng.normal(0, 0.3, (n, 3)) + [0, 0, 3], np.full((n, 3), -2.5), rng.uniform(0.2, 0.9, n),
        rng.normal(0, 0.5, (n, 3)),
    )  # fmt: skip
    cam = Camera(48, 32, 40.0, 40.0, 24, 16)
    params = {k: v.requires_grad_(True) for k, v in gaussian_tensors(gs).items()}
    rasterize(**params, camera=cam).image.sum().backward()
    assert params["means"].grad.abs().sum() > 0
    # The fit's colour-only backward, through its fixed-geometry path.
    means, quats, log_scales, logits, sh = gaussian_arrays(gs)
    s = Settings.make(cam, gs.sh_degree, 0.3, 0.01, 1e10)
    fv = fixed_view(means, quats, sh, s)
    dc = np.ascontiguousarray(sh[:, 0, :])
    fwd = forward_fixed(fv, log_scales, logits, dc, cam.width, cam.height)
    v_color = np.ones((cam.height, cam.width, 3), np.float32)
    assert np.abs(backward_fixed(fv, log_scales, logits, dc, fwd, v_color, 48, 32)[1]).sum() > 0
    # Under numba's prange the tile loops compiled twice (the chunk index typed uint64 and
    # int64); called from Python threads, once.
    loops = (forward._forward_tiles, backward._backward_tiles, backward._colour_tiles)
    for kernel in loops:
        assert len(kernel.signatures) == 1, kernel


def test_the_merge_kernels_compile_once_for_any_memory_order():
    rng = np.random.default_rng(1)
    n = 200
    gs = make_set(
        rng.normal(0, 1, (n, 3)), np.full((n, 3), -2.0), rng.uniform(0.2, 0.9, n),
        rng.normal(0, 0.5, (n, 3)),
    )  # fmt: skip
    merge.merge_reduce(gs, n // 2)
    gs = dataclasses.replace(gs, means=np.asfortranarray(gs.means))
    merge.merge_reduce(gs, n // 2)
    for module in (covariance, matching, merge, merge_costs, neighbours, sorting):
        for kernel in module.KERNELS:
            assert len(kernel.signatures) <= 1, kernel  # 0: not needed by this merge
        assert len(module.KERNELS[0].signatures) == 1, module


def test_the_ray_kernels_compile_once_for_shared_and_per_ray_origins():
    scene = random_scene(np.random.default_rng(5))
    cam = Camera(16, 12, 15.0, 15.0, 8, 6)
    jj, ii = np.meshgrid(np.arange(16) + 0.5, np.arange(12) + 0.5)
    o, d = camera_rays(cam, jj.ravel(), ii.ravel())
    cast(scene, o, d)
    cast(scene, o, d[:1])  # one ray: its broadcast origin counts as contiguous
    cast(scene, np.array(np.broadcast_to(o, d.shape)), d)
    assert len(kernels.nearest_hit.signatures) == 1
    assert len(kernels.surface_info.signatures) == 1
