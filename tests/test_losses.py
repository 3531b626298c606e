"""The torch SSIM used for training agrees with the numpy metric used for evaluation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phgs_cli.evaluate.metrics import ssim as ssim_np
from phgs_cli.refine.losses import ssim, view_loss


def test_torch_ssim_matches_numpy_ssim():
    rng = np.random.default_rng(0)
    a = rng.random((40, 52, 3))
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    got = float(ssim(torch.from_numpy(a), torch.from_numpy(b)))
    assert got == pytest.approx(ssim_np(b, a, crop=0.0), abs=1e-6)
    assert float(ssim(torch.from_numpy(a), torch.from_numpy(a))) == pytest.approx(1.0)


def test_view_loss_is_mse_plus_half_dssim_and_has_gradients():
    rng = np.random.default_rng(1)
    a = torch.tensor(rng.random((24, 24, 3)), requires_grad=True)
    b = torch.tensor(rng.random((24, 24, 3)))
    loss = view_loss(a, b)
    with torch.no_grad():
        expected = float(((a - b) ** 2).mean()) + 0.5 * (1 - float(ssim(a, b)))
    assert float(loss.detach()) == pytest.approx(expected)
    loss.backward()
    assert torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0
