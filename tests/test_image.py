"""phgs_cli.io.image: reading pixels as float RGB, grey, and downscaling."""

from __future__ import annotations

import cv2
import numpy as np

from phgs_cli.io.image import grayscale, load_image


def test_fit_long_side_averages_blocks_and_keeps_small_images():
    from phgs_cli.io.image import fit_long_side

    blocks = np.arange(6, dtype=np.float32).reshape(2, 3)  # one value per 2x2 block
    img = np.repeat(np.repeat(blocks, 2, axis=0), 2, axis=1)[:, :, None].repeat(3, axis=2)
    img[0, 0] = 4.0  # block 0 now averages (4 + 0 + 0 + 0) / 4
    got = fit_long_side(img, 3)
    want = blocks.copy()
    want[0, 0] = 1.0
    assert got.shape == (2, 3, 3)
    np.testing.assert_allclose(got[:, :, 0], want, atol=1e-6)
    assert fit_long_side(img, 6) is img and fit_long_side(img, 0) is img
    assert fit_long_side(np.zeros((1024, 1536, 3), np.float32), 512).shape == (341, 512, 3)


def test_load_image_reads_rgb_order_bit_depths_grey_and_alpha(tmp_path):
    bgr = np.zeros((2, 3, 3), np.uint16)
    bgr[0, 0] = (65535, 0, 0)  # blue in OpenCV's order
    bgr[1, 2] = (0, 0, 32768)  # red at half scale
    cv2.imwrite(str(tmp_path / "deep.png"), bgr)
    img = load_image(tmp_path / "deep.png")
    assert img.dtype == np.float32 and img.shape == (2, 3, 3)
    np.testing.assert_allclose(img[0, 0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(img[1, 2], [32768 / 65535, 0.0, 0.0], rtol=1e-6)
    grey = np.full((2, 2), 51, np.uint8)
    cv2.imwrite(str(tmp_path / "grey.png"), grey)
    np.testing.assert_allclose(load_image(tmp_path / "grey.png"), 0.2, atol=1e-6)
    bgra = np.zeros((1, 1, 4), np.uint8)
    bgra[0, 0] = (0, 255, 0, 10)  # green, nearly transparent: alpha is dropped
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    np.testing.assert_allclose(load_image(tmp_path / "a.png")[0, 0], [0.0, 1.0, 0.0])


def test_grayscale_uses_rec601_weights_like_opencv():
    rgb = np.random.default_rng(0).random((4, 5, 3)).astype(np.float32)
    np.testing.assert_allclose(grayscale(np.eye(3)[None]), [[0.299, 0.587, 0.114]])
    want = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    np.testing.assert_allclose(grayscale(rgb), want, atol=1e-6)
