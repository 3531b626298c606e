"""The brief fit: make a simulated backbone's output behave like a trained network's.

A network trained to reconstruct its input view renders that view almost exactly, and it gets
there by making neighbouring Gaussians cooperate: colours are sharpened against the blur of
their overlap, opacities and sizes are traded off. Heuristic parameters lack that
cooperation (they render blurrier than they could, so pruning them can even help), which is
the wrong behaviour for a compaction benchmark. A few dozen Adam steps of colour, opacity
and log-scale on the source view and one or two nearby views (never a scene's target views)
restore it. Means and rotations stay fixed: geometry is the backbone's, errors included.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from phgs_cli.evaluate.metrics import psnr
from phgs_cli.raster import DEFAULT_EPS2D

DEFAULT_STEPS = 24
LR_COLOUR = 0.1  # SH DC units (colour = 0.282 * dc)
LR_OPACITY = 0.15  # logit units
LR_SCALE = 0.03  # log units


def source_weighted_schedule(n_views: int, steps: int) -> list[int]:
    """Which view each step fits: the source two steps in three, the extra views in between.

    Not the compaction fit's round-robin (``phgs_cli.fit.view_schedule``): the
    generator imitates a backbone trained on its source view, and the scenes it writes are
    benchmark data that must stay the same from one version to the next.
    """
    if n_views == 1:
        return [0] * steps
    extra = list(range(1, n_views))
    return [0 if k % 3 != 2 else extra[(k // 3) % len(extra)] for k in range(steps)]


def fit_gaussians(
    gs,
    views: list,
    steps: int = DEFAULT_STEPS,
    rng=None,
    eps2d: float = DEFAULT_EPS2D,
    lr: tuple[float, float, float] = (LR_COLOUR, LR_OPACITY, LR_SCALE),
):
    """Fit colour (SH DC), opacity and scale of ``gs`` to views with the rasterizer's gradients.

    Args:
        gs: the GaussianSet (not modified).
        views: ``[(camera, image [H, W, 3]), ...]``; the first is the source view.
        steps: Adam steps, one view per step (see :func:`source_weighted_schedule`).
        rng: unused (the fit is deterministic); accepted so callers pass their stream.
        eps2d: rasterizer dilation the scene will be rendered with.
        lr: learning rates for colour, opacity logit and log-scale.

    Returns:
        The fitted GaussianSet (float32) and ``{"steps", "source_psnr_before",
        "source_psnr_after", "seconds"}``.
    """
    import torch

    from phgs_cli.raster import gaussian_tensors, rasterize

    t0 = time.perf_counter()
    p = gaussian_tensors(gs)
    dc = p["sh"][:, 0].clone().requires_grad_(True)
    rest = p["sh"][:, 1:]
    op = p["opacity_logits"].clone().requires_grad_(True)
    ls = p["log_scales"].clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [
            {"params": [dc], "lr": lr[0]},
            {"params": [op], "lr": lr[1]},
            {"params": [ls], "lr": lr[2]},
        ]
    )
    # Linear decay to a tenth: large early steps sharpen, small late ones settle.
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 1.0 - 0.9 * k / max(steps, 1))
    images = [torch.as_tensor(np.asarray(img), dtype=torch.float32) for _, img in views]

    def render(cam):
        sh = torch.cat([dc[:, None], rest], dim=1)
        return rasterize(p["means"], p["quats"], ls, op, sh, cam, eps2d=eps2d).image

    with torch.no_grad():
        before = psnr(render(views[0][0]).clamp(0, 1).numpy(), views[0][1])
    for k in source_weighted_schedule(len(views), steps):
        img = render(views[k][0])
        loss = (img - images[k]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        after = psnr(render(views[0][0]).clamp(0, 1).numpy(), views[0][1])
    fitted = replace(
        gs,
        sh_dc=dc.detach().numpy().astype(np.float32),
        opacity_logits=op.detach().numpy().astype(np.float32),
        log_scales=ls.detach().numpy().astype(np.float32),
    )
    info = {
        "steps": steps,
        "source_psnr_before": round(before, 3),
        "source_psnr_after": round(after, 3),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    return fitted, info
