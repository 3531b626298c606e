"""Render-based scores: checked against hand counts and against autograd through the twin."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import random_gaussians

from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.raster import gaussian_tensors, rasterize
from phgs_cli.reduce.render_scores import contribution_score, lightgaussian_score, pup_score


def one_gaussian(logit=0.0, log_scale=-2.995732) -> GaussianSet:  # log(0.05)
    f32 = np.float32
    return GaussianSet(
        means=np.array([[0.0, 0.0, 2.0]], f32),
        quats=np.array([[1.0, 0.0, 0.0, 0.0]], f32),
        log_scales=np.full((1, 3), log_scale, f32),
        opacity_logits=np.array([logit], f32),
        sh_dc=np.full((1, 3), 0.5, f32),
        sh_rest=np.zeros((1, 0, 3), f32),
    )


def test_scores_of_one_gaussian_by_hand():
    # As in test_raster: variance 1.3 px^2 at the centre of a 32x32 view, opacity 0.5.
    cam = Camera(32, 32, 40.0, 40.0, 16.0, 16.0)
    alphas = []
    for r in range(32):
        for c in range(32):
            a = 0.5 * math.exp(-0.5 * ((c + 0.5 - 16) ** 2 + (r + 0.5 - 16) ** 2) / 1.3)
            alphas.append(a if a >= 1 / 255 else 0.0)
    gs = one_gaussian()
    assert contribution_score(gs, cam)[0] == pytest.approx(sum(alphas), rel=1e-5)
    hits = sum(a > 0 for a in alphas)
    # One Gaussian: V_ref is its own volume, so the volume term is 1.
    assert lightgaussian_score(gs, cam)[0] == pytest.approx(hits * 0.5, rel=1e-6)


def test_lightgaussian_volume_term_and_culling():
    gs = random_gaussians(50, k=0, seed=4)
    gs.means[:, :2] *= 0.3
    gs.means[0] = [0.0, 0.0, -1.0]  # behind the camera
    cam = Camera(40, 30, 30.0, 30.0, 20.0, 15.0)
    score = lightgaussian_score(gs, cam)
    contrib = contribution_score(gs, cam)
    assert score[0] == 0 and contrib[0] == 0
    assert (score >= 0).all() and (score > 0).sum() > 20
    # Doubling every scale multiplies all volumes, and V_ref, by 8: the term is unchanged,
    # but the footprints grow, so hits (and the score) of visible Gaussians grow.
    big = GaussianSet(gs.means, gs.quats, gs.log_scales + np.float32(math.log(2)),
                      gs.opacity_logits, gs.sh_dc, gs.sh_rest)  # fmt: skip
    assert lightgaussian_score(big, cam).sum() > score.sum()


def test_pup_matches_autograd_fisher_of_the_twin():
    gs = random_gaussians(3, k=0, seed=1)
    gs.means[:, :2] *= 0.2
    gs.means[:, 2] = [2.0, 2.5, 3.0]
    gs.log_scales[:] = -2.5
    cam = Camera(12, 10, 20.0, 20.0, 6.0, 5.0)
    ts = {k: v.double() for k, v in gaussian_tensors(gs).items()}
    fisher = np.zeros((3, 6, 6))
    for r in range(cam.height):
        for c in range(cam.width):
            for ch in range(3):
                m = ts["means"].clone().requires_grad_(True)
                ls = ts["log_scales"].clone().requires_grad_(True)
                out = rasterize(m, ts["quats"], ls, ts["opacity_logits"], ts["sh"], cam,
                                backend="torch")  # fmt: skip
                out.image[r, c, ch].backward()
                g = torch.cat([m.grad, ls.grad], 1).numpy()
                fisher += g[:, :, None] * g[:, None, :]
    eig = np.linalg.eigvalsh(fisher)
    assert (eig[:, 0] < 1e-9 * eig[:, -1]).all()  # one view: rank 5
    expected = np.log(eig[:, 1:]).sum(axis=1)
    np.testing.assert_allclose(pup_score(gs, cam), expected, rtol=1e-4, atol=1e-4)
