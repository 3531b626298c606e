"""Source images: read any 8- or 16-bit PNG/JPEG as float RGB in [0, 1]."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from phgs_cli.errors import ImageError

# 100 MP is 12,000 x 8,000 pixels, beyond any source view a backbone is run at; decoded as float
# RGB it is 1.2 GB, and the scores and refiner hold several such maps.
DEFAULT_MAX_MEGAPIXELS = 100.0


# The long side ``compact`` works at: far above any backbone's resolution (its Gaussians'
# pixel grid), and the fit works on a smaller copy still; a larger photo is reduced as it is
# decoded instead of being held as float RGB at full size.
WORK_MAX_SIDE = 4096
_JPEG_REDUCED = ((8, "IMREAD_REDUCED_COLOR_8"), (4, "IMREAD_REDUCED_COLOR_4"),
                 (2, "IMREAD_REDUCED_COLOR_2"))  # fmt: skip


def load_image(
    path: str | Path,
    max_megapixels: float = DEFAULT_MAX_MEGAPIXELS,
    max_side: int | None = None,
) -> np.ndarray:
    """Read an image file; its size is read from the header and checked before decoding.

    Args:
        path: a PNG, JPEG, TIFF, BMP (or other format OpenCV reads).
        max_megapixels: refuse images with more pixels than this (in 10^6).
        max_side: reduce a larger image so that its longer side is this many pixels (as
            :func:`fit_long_side` does) while it is decoded: a JPEG by the decoder's own
            1/2, 1/4 or 1/8 scaling first, and every image before its float conversion,
            so memory follows the reduced size (None: full size).

    Returns:
        [H, W, 3] float32 RGB in [0, 1] (grey images are repeated, alpha is dropped).

    Raises:
        ImageError: missing, undecodable, too large, or NaN / Inf in a float image.
    """
    import cv2  # noqa: PLC0415 - cv2 is slow to import; only commands with images pay it

    path = str(path)
    if not Path(path).is_file():
        raise ImageError("no such image file", path)
    try:
        with open(path, "rb") as fh:
            size = header_size(fh.read(65536))
    except OSError as exc:
        raise ImageError(f"cannot read: {exc.strerror}", path) from None
    if size is not None:
        _check_pixels(*size, max_megapixels, path)
    data = np.fromfile(path, dtype=np.uint8)
    flags = cv2.IMREAD_UNCHANGED
    if max_side and size is not None and data[:2].tobytes() == b"\xff\xd8":
        for f, name in _JPEG_REDUCED:
            if max(size) // f >= max_side:
                # Colour, as UNCHANGED decodes a JPEG, and the stored orientation as it does.
                flags = getattr(cv2, name) | cv2.IMREAD_IGNORE_ORIENTATION
                break
    img = cv2.imdecode(data, flags) if data.size else None
    del data
    if img is None:
        raise ImageError("cannot decode the image (not a PNG/JPEG/... file, or truncated)", path)
    if flags == cv2.IMREAD_UNCHANGED:
        _check_pixels(img.shape[1], img.shape[0], max_megapixels, path)
    h, w = img.shape[:2]
    full = size if flags != cv2.IMREAD_UNCHANGED else (w, h)
    if max_side and max(full) > max_side and img.dtype.kind in "uf":
        # The size fit_long_side gives the full image, whatever scale the decoder chose.
        target = _fit_size(*full, max_side)
        if (w, h) != target:
            img = cv2.resize(img, target, interpolation=cv2.INTER_AREA)
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        raise ImageError("image holds NaN or Inf pixel values", path)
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


def megapixels(n: int) -> str:
    """``n`` pixels in MP for messages: one decimal, three below 0.1 MP."""
    return f"{n / 1e6:.1f}" if n >= 1e5 else f"{n / 1e6:.3f}"


def _check_pixels(w: int, h: int, max_megapixels: float, path: str) -> None:
    if w * h > max_megapixels * 1e6:
        raise ImageError(
            f"image is {w}x{h} ({megapixels(w * h)} MP), above the {max_megapixels:g} MP "
            "limit (--max-megapixels raises it)",
            path,
        )


def header_size(head: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG, JPEG, TIFF or BMP header, or None (another format, or a
    header this does not understand: the decoder then decides)."""
    try:
        return _header_size(head)
    except struct.error:  # a header cut short
        return None


def _header_size(head: bytes) -> tuple[int, int] | None:
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    if head[:2] == b"\xff\xd8":
        return _jpeg_size(head)
    if head[:4] in (b"II*\0", b"MM\0*"):
        return _tiff_size(head)
    if head[:2] == b"BM" and len(head) >= 26:
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    return None


def _jpeg_size(head: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD9)):  # no length field
            i += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", head[i + 5 : i + 9])
            return w, h
        i += 2 + struct.unpack(">H", head[i + 2 : i + 4])[0]
    return None


def _tiff_size(head: bytes) -> tuple[int, int] | None:
    e = "<" if head[:2] == b"II" else ">"
    (ifd,) = struct.unpack(e + "I", head[4:8])
    if ifd + 2 > len(head):
        return None
    (n,) = struct.unpack(e + "H", head[ifd : ifd + 2])
    dims: dict[int, int] = {}
    for k in range(n):
        at = ifd + 2 + 12 * k
        if at + 12 > len(head):
            break
        tag, typ = struct.unpack(e + "HH", head[at : at + 4])
        if tag in (256, 257):
            fmt = e + ("H" if typ == 3 else "I")
            dims[tag] = struct.unpack(fmt, head[at + 8 : at + 8 + struct.calcsize(fmt)])[0]
    return (dims[256], dims[257]) if len(dims) == 2 else None


def save_image(path: str | Path, rgb: np.ndarray, overwrite: bool = True) -> None:
    """Write [H, W, 3] float RGB in [0, 1] (or uint8) as an 8-bit image, atomically
    (replacing an existing file only with ``overwrite``)."""
    import cv2  # noqa: PLC0415

    from phgs_cli.io.atomic import atomic_output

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

    return cv2.resize(rgb, _fit_size(w, h, max_side), interpolation=cv2.INTER_AREA)


def _fit_size(w: int, h: int, max_side: int) -> tuple[int, int]:
    """(width, height) of a ``w`` x ``h`` image scaled so its longer side is ``max_side``."""
    s = max_side / max(h, w)
    return max(1, round(w * s)), max(1, round(h * s))
