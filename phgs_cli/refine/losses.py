"""Training losses in torch: MSE and D-SSIM (LPIPS's stand-in, see docs/conventions.md)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

_WINDOWS: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def _window(size: int, sigma: float, channels: int, dtype, device):
    """The separable halves of the normalised 2D Gaussian window, for grouped convs."""
    key = (size, sigma, channels, dtype, device)
    if key not in _WINDOWS:
        x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
        g = torch.exp(-(x**2) / (2 * sigma**2))
        g = (g / g.sum()).to(dtype=dtype, device=device)
        _WINDOWS[key] = (
            g.view(1, 1, size, 1).expand(channels, 1, size, 1).contiguous(),
            g.view(1, 1, 1, size).expand(channels, 1, 1, size).contiguous(),
        )
    return _WINDOWS[key]


def ssim(pred: torch.Tensor, target: torch.Tensor, size: int = 11, sigma: float = 1.5):
    """Mean SSIM of [H, W, 3] images in [0, 1] (11x11 Gaussian window, valid region).

    The window is separable, so the five local moments are filtered in one grouped
    column pass and one row pass (about 5x cheaper than an 11x11 convolution).
    """
    x = pred.permute(2, 0, 1)
    y = target.permute(2, 0, 1)
    stack = torch.cat([x, y, x * x, y * y, x * y], dim=0)[None]  # [1, 15, H, W]
    wv, wh = _window(size, sigma, stack.shape[1], pred.dtype, pred.device)
    m = F.conv2d(F.conv2d(stack, wv, groups=stack.shape[1]), wh, groups=stack.shape[1])[0]
    mx, my, exx, eyy, exy = m[0:3], m[3:6], m[6:9], m[9:12], m[12:15]
    sxx, syy, sxy = exx - mx * mx, eyy - my * my, exy - mx * my
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return s.mean()


def view_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-step loss of one view: ``1.0 * MSE + 0.5 * (1 - SSIM)`` (paper Sec. 3.3)."""
    return F.mse_loss(pred, target) + 0.5 * (1.0 - ssim(pred, target))
