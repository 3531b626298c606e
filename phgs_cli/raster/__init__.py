"""Differentiable 3D Gaussian rasterizer, bundled for CPUs, with gsplat 1.5.3's conventions.

``rasterize`` renders torch tensors (gradients flow to means, quaternions, log-scales,
opacity logits and SH coefficients); ``rasterize_gaussians`` renders a
:class:`~phgs_cli.gaussians.GaussianSet`. Backends: ``"numba"`` (compiled tile kernels, the
default for CPU tensors) and ``"torch"`` (a slow pure-PyTorch twin for tests; any dtype).
See docs/conventions.md, "Rasterizer", for the exact rules both follow.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from phgs_cli.raster.consts import DEFAULT_EPS2D, DEPTH_ALPHA_EPS, FAR, NEAR, SHARP_EPS2D

if TYPE_CHECKING:  # torch is imported by the calls that take tensors, not by this package
    import torch

__all__ = [
    "DEFAULT_EPS2D", "FAR", "NEAR", "SHARP_EPS2D", "RenderOutput", "default_eps2d",
    "gaussian_arrays", "gaussian_tensors", "rasterize", "rasterize_gaussians", "render_image",
    "render_layers", "render_numpy",
]  # fmt: skip


def default_eps2d(gs) -> float:
    """The 2D dilation a set is rendered with: 0 for SHARP-layout sets, 0.3 otherwise."""
    return SHARP_EPS2D if getattr(gs, "layout", "inria") == "sharp" else DEFAULT_EPS2D


def __getattr__(name):
    # The torch-free entry points, without importing the kernels until they are asked for.
    if name in ("gaussian_arrays", "render_image", "render_layers", "render_numpy"):
        from phgs_cli.raster import numpy_api

        return getattr(numpy_api, name)
    raise AttributeError(f"module 'phgs_cli.raster' has no attribute {name!r}")


@dataclass
class RenderOutput:
    """One rendered view.

    Attributes:
        image: [H, W, 3] colour, composited over ``background``.
        alpha: [H, W] accumulated opacity ``1 - T_final``.
        depth: [H, W] expected depth ``sum_i(w_i z_i) / max(alpha, 1e-10)`` with ``w_i`` the
            blending weights and ``z_i`` camera-frame depths (gsplat's "ED" mode): the mean
            depth of what was drawn, not pulled towards 0 where alpha is small.
        radii: [N, 2] int32 per-axis pixel radii, ``ceil(3.33 sqrt(cov2d_ii))``; 0 = culled
            (behind the near plane, beyond far, outside the image, opacity < 1/255). gsplat
            1.5.3 reports the opacity-tightened ``ceil(min(3.33, sqrt(2 ln(255 o))) ...)``
            instead; the images are the same (pixels between the two have alpha < 1/255).
        weight_sum: [N] sum over pixels of each Gaussian's blending weight ``alpha * T``
            (not differentiable).
    """

    image: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor
    radii: torch.Tensor
    weight_sum: torch.Tensor


def rasterize(
    means: torch.Tensor,
    quats: torch.Tensor,
    log_scales: torch.Tensor,
    opacity_logits: torch.Tensor,
    sh: torch.Tensor,
    camera,
    *,
    sh_degree: int | None = None,
    background: torch.Tensor | None = None,
    eps2d: float = DEFAULT_EPS2D,
    near: float = 0.01,
    far: float = 1e10,
    backend: str = "auto",
) -> RenderOutput:
    """Render N Gaussians seen by ``camera``.

    Args:
        means: [N, 3] centres (world frame of ``camera.world_to_camera``).
        quats: [N, 4] rotations, w first, any norm.
        log_scales: [N, 3] log standard deviations.
        opacity_logits: [N] opacity before the sigmoid.
        sh: [N, K, 3] SH coefficients, DC first, K in {1, 4, 9, 16}.
        camera: :class:`phgs_cli.io.camera.Camera` (pinhole, OpenCV axes, pixel centres at +0.5).
        sh_degree: degree to evaluate (default: all of ``sh``).
        background: [3] colour behind the Gaussians (default black).
        eps2d: added to the 2D covariance diagonal (0.3 as 3DGS; SHARP renders with 0).
        near, far: camera-depth culling planes.
        backend: ``"auto"``/``"numba"`` (compiled CPU kernels; tensors on another device are
            copied to the CPU and results back) or ``"torch"`` (dense reference, slow).

    Returns:
        :class:`RenderOutput`.
    """
    from phgs_cli.raster.function import RasterizeFunction, Settings, sh_degree_of

    degree = sh_degree_of(sh, sh_degree)
    if backend == "torch":
        from phgs_cli.raster.torch_impl import rasterize_torch

        image, alpha, depth, radii, wsum = rasterize_torch(
            means, quats, log_scales, opacity_logits, sh, camera, sh_degree=degree,
            background=background, eps2d=eps2d, near=near, far=far,
        )  # fmt: skip
        return RenderOutput(image, alpha, depth, radii, wsum)
    if backend not in ("auto", "numba"):
        raise ValueError(f"unknown backend {backend!r}: expected 'auto', 'numba' or 'torch'")
    settings = Settings.make(camera, degree, eps2d, near, far)
    color, alpha, depth_acc, radii, wsum = RasterizeFunction.apply(
        means, quats, log_scales, opacity_logits, sh, settings
    )
    if background is not None:
        bg = background.to(color.device, color.dtype)
        color = color + (1.0 - alpha)[..., None] * bg
    depth = depth_acc / alpha.clamp_min(DEPTH_ALPHA_EPS)
    return RenderOutput(color, alpha, depth, radii, wsum)


def gaussian_tensors(gs, dtype=None, device="cpu") -> dict[str, torch.Tensor]:
    """A :class:`GaussianSet`'s parameters as the tensors ``rasterize`` takes (float32 default)."""
    import torch

    dtype = torch.float32 if dtype is None else dtype
    sh = np.concatenate([gs.sh_dc[:, None, :], gs.sh_rest], axis=1)

    def t(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)

    return {
        "means": t(gs.means),
        "quats": t(gs.quats),
        "log_scales": t(gs.log_scales),
        "opacity_logits": t(gs.opacity_logits),
        "sh": t(sh),
    }


def rasterize_gaussians(gs, camera, **kw) -> RenderOutput:
    """Render a :class:`~phgs_cli.gaussians.GaussianSet` (keyword arguments as ``rasterize``).

    Runs without autograd; use :func:`gaussian_tensors` and :func:`rasterize` for gradients.
    """
    import torch

    with torch.no_grad():
        return rasterize(**gaussian_tensors(gs), camera=camera, **kw)
