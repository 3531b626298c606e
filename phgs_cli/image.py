"""Source images: read any 8- or 16-bit PNG/JPEG as float RGB in [0, 1]."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phgs_cli.errors import ImageError


def load_image(path: str | Path) -> np.ndarray:
    """Read an image file.

    Returns:
        [H, W, 3] float32 RGB in [0, 1] (grey images are repeated, alpha is dropped).

    Raises:
        ImageError: missing or undecodable file.
    """
    import cv2  # noqa: PLC0415 - cv2 costs ~0.1 s to import; only commands with images pay it

    path = str(path)
    if not Path(path).is_file():
        raise ImageError("no such image file", path)
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise ImageError("cannot decode the image (not a PNG/JPEG/... file, or truncated)", path)
    if img.dtype == np.uint8:
        scale = 255.0
    elif img.dtype == np.uint16:
        scale = 65535.0
    elif img.dtype.kind == "f":
        scale = 1.0
    else:
        raise ImageError(f"unsupported pixel type {img.dtype}", path)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise ImageError(f"unsupported channel count {img.shape[2]}", path)
    return np.clip(img.astype(np.float32) / scale, 0.0, 1.0)


def save_image(path: str | Path, rgb: np.ndarray, overwrite: bool = True) -> None:
    """Write [H, W, 3] float RGB in [0, 1] (or uint8) as an 8-bit image, atomically
    (replacing an existing file only with ``overwrite``)."""
    import cv2  # noqa: PLC0415

    from phgs_cli.atomic import atomic_output

    arr = np.asarray(rgb)
    if arr.dtype != np.uint8:
        arr = (np.clip(arr, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ext = Path(path).suffix or ".png"
    ok, enc = cv2.imencode(ext, arr)
    if not ok:
        raise ImageError(f"cannot encode an image as {ext}", path)
    with atomic_output(path, overwrite=overwrite) as fh:
        fh.write(enc.tobytes())


def grayscale(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 3] -> [H, W] luma with the Rec. 601 weights (what OpenCV's RGB2GRAY uses)."""
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def fit_long_side(rgb: np.ndarray, max_side: int | None) -> np.ndarray:
    """Downscale [H, W, 3] so that its longer side is at most ``max_side`` (area averaging).

    The aspect ratio is kept to the nearest pixel; an image that already fits (or
    ``max_side`` None or 0) is returned as it is.
    """
    h, w = rgb.shape[:2]
    if not max_side or max(h, w) <= max_side:
        return rgb
    import cv2  # noqa: PLC0415

    s = max_side / max(h, w)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
