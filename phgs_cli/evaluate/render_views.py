"""Rendering helpers behind ``phgs render``: depth colour maps and comparison sheets."""

from __future__ import annotations

import numpy as np

from phgs_cli.evaluate.metrics import psnr


def colorize_depth(depth: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """[H, W] depth -> [H, W, 3] uint8 turbo colour map of inverse depth (near = warm).

    Normalised between the 1st and 99th percentile of covered pixels (alpha > 0.5), so a
    few far or near outliers do not flatten the map; uncovered pixels are black.
    """
    import cv2

    covered = alpha > 0.5
    out = np.zeros((*depth.shape, 3), np.uint8)
    if not covered.any():
        return out
    inv = np.where(covered, 1.0 / np.maximum(depth, 1e-6), 0.0)
    lo, hi = np.percentile(inv[covered], [1, 99])
    norm = np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1)
    cm = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[covered] = cv2.cvtColor(cm, cv2.COLOR_BGR2RGB)[covered]
    return out


def comparison_sheet(
    a: np.ndarray, b: np.ndarray, label_a: str, label_b: str, amplify: float = 4.0
) -> tuple[np.ndarray, float]:
    """Side by side ``a | b | |a - b| * amplify`` with a caption; returns the sheet and PSNR.

    Args:
        a, b: [H, W, 3] float images in [0, 1].

    Returns:
        [H + caption, 3W, 3] uint8 RGB sheet and PSNR(b, a) in dB (no crop).
    """
    import cv2

    p = psnr(b, a, crop=0.0)
    diff = np.clip(np.abs(a - b) * amplify, 0, 1)
    row = np.concatenate([a, b, diff], axis=1)
    row8 = (np.clip(row, 0, 1) * 255 + 0.5).astype(np.uint8)
    h, w = a.shape[:2]
    scale = max(0.35, min(1.0, w / 640))
    bar = int(28 * scale) + 8
    sheet = np.full((h + bar, row8.shape[1], 3), 255, np.uint8)
    sheet[bar:] = row8
    captions = [label_a, label_b, f"|diff| x{amplify:g}   PSNR {p:.2f} dB"]
    for i, text in enumerate(captions):
        cv2.putText(sheet, text, (i * w + 4, bar - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    return sheet, p
