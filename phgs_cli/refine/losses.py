"""Training losses in torch: MSE and D-SSIM (LPIPS's stand-in, see DESIGN.md)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

_WINDOWS: dict[tuple, torch.Tensor] = {}


def _window(size: int, sigma: float, dtype, device) -> torch.Tensor:
    key = (size, sigma, dtype, device)
    if key not in _WINDOWS:
        x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
        g = torch.exp(-(x**2) / (2 * sigma**2))
        g = (g / g.sum()).to(dtype=dtype, device=device)
        _WINDOWS[key] = (g[:, None] * g[None, :]).expand(3, 1, size, size).contiguous()
    return _WINDOWS[key]


def ssim(pred: torch.Tensor, target: torch.Tensor, size: int = 11, sigma: float = 1.5):
    """Mean SSIM of [H, W, 3] images in [0, 1] (11x11 Gaussian window, valid region)."""
    w = _window(size, sigma, pred.dtype, pred.device)
    x = pred.permute(2, 0, 1)[None]
    y = target.permute(2, 0, 1)[None]
    mx, my = F.conv2d(x, w, groups=3), F.conv2d(y, w, groups=3)
    sxx = F.conv2d(x * x, w, groups=3) - mx * mx
    syy = F.conv2d(y * y, w, groups=3) - my * my
    sxy = F.conv2d(x * y, w, groups=3) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return s.mean()


def view_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-step loss of one view: ``1.0 * MSE + 0.5 * (1 - SSIM)`` (paper Sec. 3.3)."""
    return F.mse_loss(pred, target) + 0.5 * (1.0 - ssim(pred, target))
