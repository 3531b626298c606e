"""Deprecated path, kept for one release: use phgs_cli.evaluate.metrics."""

from phgs_cli.evaluate.metrics import (
    DEFAULT_CROP,
    SSIM_K1,
    SSIM_K2,
    SSIM_SIGMA,
    SSIM_WINDOW,
    crop_border,
    gaussian_window,
    mse,
    psnr,
    psnr_of_mse,
    ssim,
    ssim_map,
)

__all__ = [
    "DEFAULT_CROP",
    "SSIM_K1",
    "SSIM_K2",
    "SSIM_SIGMA",
    "SSIM_WINDOW",
    "crop_border",
    "gaussian_window",
    "mse",
    "psnr",
    "psnr_of_mse",
    "ssim",
    "ssim_map",
]
