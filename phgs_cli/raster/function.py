"""The fast path: :mod:`~phgs_cli.raster.numpy_api`'s kernels as a ``torch.autograd.Function``.

Forward: project (per Gaussian) -> bin into tiles -> composite (per tile). Backward: per-tile
re-traversal -> per-Gaussian reduction -> projection backward. All kernels run in float32 on
the pixels (gsplat's precision); other dtypes are converted at the boundary.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from phgs_cli.raster.numpy_api import Settings, backward_numpy, forward_numpy

__all__ = ["RasterizeFunction", "Settings", "backward_numpy", "forward_numpy", "sh_degree_of"]


def _f32(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float32).numpy())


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
