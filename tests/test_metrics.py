"""PSNR and SSIM against cases whose values follow from the definitions by hand."""

import math

import numpy as np
import pytest

from phgs_cli.evaluate.metrics import crop_border, gaussian_window, psnr, ssim

RNG = np.random.default_rng(0)


def test_psnr_constant_offset():
    img = RNG.uniform(0.2, 0.8, size=(40, 60, 3))
    # Every pixel off by 0.1: MSE = 0.01, PSNR = 10 log10(1 / 0.01) = 20 dB.
    assert psnr(img + 0.1, img) == pytest.approx(20.0, abs=1e-9)
    # Off by 1/255 (one 8-bit step): 20 log10(255) = 48.13 dB.
    assert psnr(img + 1 / 255, img) == pytest.approx(20 * math.log10(255), abs=1e-9)


def test_psnr_identical_is_inf():
    img = RNG.uniform(size=(20, 20, 3))
    assert psnr(img, img) == math.inf


def test_psnr_half_pixels_wrong():
    a = np.zeros((10, 10, 3))
    b = a.copy()
    b[:5] = 1.0  # half the values off by 1 -> MSE 0.5 -> 3.0103 dB
    assert psnr(a, b, crop=0.0) == pytest.approx(10 * math.log10(2), abs=1e-9)


def test_crop_removes_five_percent_each_side():
    img = np.zeros((100, 200, 3))
    assert crop_border(img, 0.05).shape == (90, 180, 3)
    a = np.zeros((100, 200, 3))
    b = a.copy()
    b[:5] = 1.0  # only the cropped border differs
    assert psnr(a, b, crop=0.05) == math.inf
    assert psnr(a, b, crop=0.0) < 20


def test_ssim_identical_is_one():
    img = RNG.uniform(size=(32, 48, 3))
    assert ssim(img, img) == pytest.approx(1.0, abs=1e-12)


def test_ssim_constant_images_closed_form():
    # Flat images: variances and covariance vanish, so
    # SSIM = (2ab + C1) / (a^2 + b^2 + C1), with C1 = (0.01)^2.
    a, b = 0.3, 0.6
    c1 = 0.01**2
    expected = (2 * a * b + c1) / (a * a + b * b + c1)
    got = ssim(np.full((30, 30, 3), a), np.full((30, 30, 3), b))
    assert got == pytest.approx(expected, rel=1e-9)


def test_ssim_contrast_inverted_is_negative():
    # y = 1 - x around mean 0.5: equal means and variances, covariance = -var, so
    # SSIM ~ (-2 var + C2) / (2 var + C2) < 0 wherever the window has texture.
    x = RNG.uniform(size=(40, 40, 1))
    assert ssim(x, 1 - x, crop=0.0) < -0.9


def test_gaussian_window():
    g = gaussian_window()
    assert g.shape == (11,)
    assert g.sum() == pytest.approx(1.0)
    # Ratio of neighbouring taps: exp(-(1^2 - 0^2) / (2 * 1.5^2)).
    assert g[6] / g[5] == pytest.approx(math.exp(-1 / 4.5))


def test_ssim_matches_scikit_image_if_present():
    metrics = pytest.importorskip("skimage.metrics")
    a = RNG.uniform(size=(48, 64, 3))
    b = np.clip(a + RNG.normal(0, 0.1, size=a.shape), 0, 1)
    ref = metrics.structural_similarity(
        a,
        b,
        channel_axis=2,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
    )
    # scikit-image pads and crops instead of taking valid windows; agree closely, not exactly.
    assert ssim(a, b, crop=0.0) == pytest.approx(ref, abs=0.01)


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        psnr(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)))
