"""Image quality metrics as the paper reports them: PSNR and SSIM on a border-cropped image.

Images are ``[H, W, 3]`` (or ``[H, W]``) arrays with values in ``[0, 1]``; torch tensors are
accepted and converted. SSIM is the standard one of Wang et al. (2004): an 11x11 Gaussian window
with sigma 1.5, ``K1 = 0.01``, ``K2 = 0.03``, data range 1, computed per channel over the
window positions that fit inside the image ("valid", as the reference MATLAB code and
pytorch-msssim do), then averaged.
"""

from __future__ import annotations

import math

import numpy as np

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_K1 = 0.01
SSIM_K2 = 0.03
DEFAULT_CROP = 0.05


def _as_array(img) -> np.ndarray:
    if hasattr(img, "detach"):
        img = img.detach().cpu().numpy()
    arr = np.asarray(img, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise ValueError(f"expected an [H, W, C] or [H, W] image, got shape {arr.shape}")
    return arr


def crop_border(img: np.ndarray, crop: float = DEFAULT_CROP) -> np.ndarray:
    """Drop ``floor(crop * H)`` rows and ``floor(crop * W)`` columns on each side.

    Args:
        img: [H, W, ...] image.
        crop: fraction of each dimension removed from each side, in ``[0, 0.5)``.
    """
    if not 0 <= crop < 0.5:
        raise ValueError(f"crop must be in [0, 0.5), got {crop}")
    h, w = img.shape[:2]
    ch, cw = int(math.floor(crop * h)), int(math.floor(crop * w))
    return img[ch : h - ch, cw : w - cw]


def _pair(pred, target, crop: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = _as_array(pred), _as_array(target)
    if a.shape != b.shape:
        raise ValueError(f"image shapes differ: {a.shape} vs {b.shape}")
    return crop_border(a, crop), crop_border(b, crop)


def mse(pred, target, crop: float = 0.0) -> float:
    """Mean squared error over all pixels and channels of the cropped images."""
    a, b = _pair(pred, target, crop)
    return float(np.mean((a - b) ** 2))


def psnr(pred, target, crop: float = DEFAULT_CROP, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(range^2 / MSE)``; ``inf`` for equal images.

    Args:
        pred: [H, W, 3] rendered image.
        target: [H, W, 3] reference image.
        crop: border fraction removed from each side before comparing.
        data_range: the value range of the images (1 for images in [0, 1]).
    """
    return psnr_of_mse(mse(pred, target, crop), data_range)


def psnr_of_mse(err: float, data_range: float = 1.0) -> float:
    """``10 log10(range^2 / err)`` in dB; ``inf`` for an error of 0."""
    if err == 0:
        return math.inf
    return 10.0 * math.log10(data_range**2 / err)


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> np.ndarray:
    """[size] normalised 1D Gaussian; the 2D window is its outer product."""
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2.0
    g = np.exp(-(x**2) / (2.0 * sigma**2))
    return g / g.sum()


def _filter_valid(img: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Separable 'valid' correlation of [H, W, C] with the window ``g`` [k] along both axes."""
    k = len(g)
    h, w = img.shape[:2]
    # Sum of shifted slices: exact, no padding, and fast enough for evaluation-sized images.
    rows = sum(g[i] * img[i : h - k + 1 + i] for i in range(k))
    return sum(g[j] * rows[:, j : w - k + 1 + j] for j in range(k))


def ssim_map(pred, target, data_range: float = 1.0) -> np.ndarray:
    """[H-10, W-10, C] per-window SSIM of two uncropped images."""
    a, b = _pair(pred, target, 0.0)
    if min(a.shape[:2]) < SSIM_WINDOW:
        raise ValueError(f"SSIM needs images of at least {SSIM_WINDOW}x{SSIM_WINDOW} pixels")
    g = gaussian_window()
    c1 = (SSIM_K1 * data_range) ** 2
    c2 = (SSIM_K2 * data_range) ** 2
    mu_a, mu_b = _filter_valid(a, g), _filter_valid(b, g)
    var_a = _filter_valid(a * a, g) - mu_a**2
    var_b = _filter_valid(b * b, g) - mu_b**2
    cov = _filter_valid(a * b, g) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return num / den


def ssim(pred, target, crop: float = DEFAULT_CROP, data_range: float = 1.0) -> float:
    """Mean SSIM (11x11 Gaussian window, sigma 1.5) of the border-cropped images.

    Args:
        pred: [H, W, 3] rendered image.
        target: [H, W, 3] reference image.
        crop: border fraction removed from each side before comparing.
        data_range: the value range of the images.
    """
    a, b = _pair(pred, target, crop)
    return float(np.mean(ssim_map(a, b, data_range)))
