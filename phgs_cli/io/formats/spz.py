"""Niantic SPZ: quantised attribute streams, gzip (version 2 and 3) or zstd (version 4).

Layout (Niantic's spz ``load-spz.cc``; splat-transform 3.10.2 writes version 4 by default and
reads 2 to 4). Attribute streams, in this order: positions ``3 x int24`` fixed point with
12 fractional bits; alphas ``u8 = sigmoid * 255``; colours ``u8 = f_dc * 0.15 * 255 + 127.5``;
scales ``u8 = (log_scale + 10) * 16``; rotations (v3/v4: ``u32`` smallest three of the xyzw
quaternion, 2 bits for the largest component's index, then 10 bits per other component, sign
bit and 9-bit magnitude over [0, 1/sqrt 2]; v2: ``3 x u8`` of xyz with w >= 0); SH ``u8 =
round(v * 128) + 128`` coefficient-major with RGB inner, degree-1 coefficients rounded to
5 bits and the higher ones to 4 (Niantic's and splat-transform's defaults).

Versions 2 and 3: one gzip stream of a 16-byte header (``NGSP``, version, count, SH degree,
fractional bits, flags, reserved) and the attribute streams. Version 4: a plain 32-byte
header (the same fields, then stream count, TOC offset and 12 reserved bytes), a TOC of
``(compressed, uncompressed)`` u64 pairs, one zstd frame per stream. Coordinates are stored
as given (splat-transform writes and reads them with no axis conversion; so does phgs).

phgs writes the Gaussians in Morton order: neighbours in space are neighbours in every
stream, which on a SHARP-size file makes zstd level 6 pack 5% smaller than the input's order
does at level 12, in a sixth of the time.
"""

from __future__ import annotations

import gzip
import struct
import zlib
from pathlib import Path

import numba
import numpy as np

from phgs_cli.errors import FormatError
from phgs_cli.gaussians import SH_REST_COUNTS, GaussianSet
from phgs_cli.io.atomic import atomic_output
from phgs_cli.io.formats.packing import (
    from_smallest_three,
    logit,
    unit_quat_largest,
    write_order,
)

MAGIC = 0x5053474E  # "NGSP"
VERSIONS = (2, 3, 4)
FRACTIONAL_BITS = 12
COLOR_SCALE = 0.15
SH1_BUCKET = 1 << (8 - 5)
SH_REST_BUCKET = 1 << (8 - 4)
ZSTD_LEVEL = 6
SQRT1_2 = np.float32(np.sqrt(0.5))
SQRT1_2_F = float(np.sqrt(0.5))
QUANTISATION = {
    "means": f"24-bit fixed point, step 1/{1 << FRACTIONAL_BITS}",
    "log_scales": "8 bits, step 1/16 over [-10, 5.94]",
    "sh_dc": f"8 bits, step {1 / (COLOR_SCALE * 255):.4f}",
    "opacity": "8 bits after the sigmoid",
    "quats": "smallest three, sign + 9 bits each over [0, 1/sqrt2]",
    "sh_rest": "degree 1: 5 bits (step 1/16), higher: 4 bits (step 1/8)",
}


def quantise_sh(v: np.ndarray, bucket: int) -> np.ndarray:
    """Niantic's ``quantizeSH``: 8 bits, then to the nearest multiple of ``bucket``."""
    q = np.rint(v * 128.0).astype(np.int32) + 128
    q = (q + bucket // 2) // bucket * bucket
    return np.clip(q, 0, 255).astype(np.uint8)


@numba.njit(cache=True, nogil=True)
def _pack(order, means, log_s, dc, opacity_logit, quats, pos, alpha, colour, scale, rot):
    """Fill the five fixed-size streams (byte arrays [9N], [N], [3N], [3N], u32 [N]) with the
    Gaussians in ``order``: gathering inside the loop is faster than permuting the (possibly
    strided, file-backed) input arrays first."""
    one = 1 << FRACTIONAL_BITS
    q = np.empty(4)
    for i in range(len(order)):
        src = order[i]
        for a in range(3):
            f = np.float64(means[src, a]) * one
            f = min(max(np.rint(f), -8388608.0), 8388607.0)
            v = np.int64(f) & 0xFFFFFF
            pos[9 * i + 3 * a] = v & 0xFF
            pos[9 * i + 3 * a + 1] = (v >> 8) & 0xFF
            pos[9 * i + 3 * a + 2] = (v >> 16) & 0xFF
            c = np.rint(dc[src, a] * (COLOR_SCALE * 255.0) + 127.5)
            colour[3 * i + a] = min(max(c, 0), 255)
            scale[3 * i + a] = min(max(np.rint((log_s[src, a] + 10.0) * 16.0), 0), 255)
        op = 1.0 / (1.0 + np.exp(-np.float64(opacity_logit[src])))
        alpha[i] = min(max(np.rint(op * 255.0), 0), 255)
        # xyzw order (the file's); phgs's quaternions are w first.
        largest, sign = unit_quat_largest(quats[src], q, True)
        word = np.uint32(largest)
        for a in range(4):
            if a != largest:
                v = q[a] * sign
                mag = np.uint32(min(np.rint(abs(v) / SQRT1_2_F * 511.0), 511.0))
                word = (word << 10) | (np.uint32(1 << 9) if v < 0 else np.uint32(0)) | mag
        rot[i] = word


def encode_streams(gs: GaussianSet, order: np.ndarray | None = None) -> list[bytes]:
    """The uncompressed attribute streams of ``gs`` (rotations as version 3/4 store them).

    Args:
        gs: the set.
        order: [N] the order to store the Gaussians in (None: as given).
    """
    n = len(gs)
    order = np.arange(n) if order is None else np.asarray(order, np.int64)
    pos = np.empty(9 * n, np.uint8)
    alpha = np.empty(n, np.uint8)
    colour = np.empty(3 * n, np.uint8)
    scale = np.empty(3 * n, np.uint8)
    rot = np.empty(n, "<u4")
    _pack(order, gs.means, gs.log_scales, gs.sh_dc, gs.opacity_logits, gs.quats,
          pos, alpha, colour, scale, rot)  # fmt: skip
    streams = [pos.tobytes(), alpha.tobytes(), colour.tobytes(), scale.tobytes(), rot.tobytes()]
    k = gs.sh_rest.shape[1]
    if k:
        sh = gs.sh_rest[order].astype(np.float32).reshape(n, 3 * k)  # [N, K, 3]: RGB inner
        q = np.empty(sh.shape, np.uint8)
        q[:, :9] = quantise_sh(sh[:, :9], SH1_BUCKET)
        q[:, 9:] = quantise_sh(sh[:, 9:], SH_REST_BUCKET)
        streams.append(q.tobytes())
    return streams


def _zstd_frames(streams: list[bytes]) -> list[bytes]:
    """One zstd frame per stream, compressed in parallel (zstd releases the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    import zstandard

    def frame(i: int) -> bytes:
        # The rotation words are close to random: a low level packs them as small, faster.
        level = 3 if i == 4 else ZSTD_LEVEL
        return zstandard.ZstdCompressor(level=level).compress(streams[i])

    with ThreadPoolExecutor(max_workers=len(streams)) as pool:
        return list(pool.map(frame, range(len(streams))))


def encode(gs: GaussianSet, version: int = 4) -> bytes:
    """The whole ``.spz`` file for ``gs`` (in Morton order) in SPZ ``version`` 3 or 4."""
    if version not in (3, 4):
        raise ValueError(f"phgs writes SPZ version 3 or 4, not {version}")
    streams = encode_streams(gs, write_order(gs))
    n, degree = len(gs), gs.sh_degree
    if version == 3:
        head = struct.pack("<IIIBBBB", MAGIC, 3, n, degree, FRACTIONAL_BITS, 0, 0)
        # Level 6 with mtime 0: the same input always gives the same bytes.
        return gzip.compress(head + b"".join(streams), compresslevel=6, mtime=0)
    frames = _zstd_frames(streams)
    head = struct.pack("<IIIBBBBI12x", MAGIC, 4, n, degree, FRACTIONAL_BITS, 0, len(frames), 32)
    toc = b"".join(struct.pack("<QQ", len(f), len(s)) for f, s in zip(frames, streams, strict=True))
    return b"".join([head, toc, *frames])


def write(gs: GaussianSet, path: str | Path, version: int = 4) -> int:
    """Write ``gs`` to ``path`` atomically as SPZ ``version``; returns the bytes written."""
    data = encode(gs, version)
    with atomic_output(path) as fh:
        fh.write(data)
    return len(data)


def file_version(path: str | Path) -> int:
    """The SPZ version of a file (reads the header only)."""
    with open(path, "rb") as fh:
        head = fh.read(2)
        if head == b"\x1f\x8b":
            fh.seek(0)
            with gzip.GzipFile(fileobj=fh) as gz:
                head = gz.read(8)
        else:
            head += fh.read(6)
    return struct.unpack("<II", head)[1] if len(head) == 8 else -1


def _sections(raw: bytes, n: int, version: int, k: int, path) -> list[bytes]:
    sizes = [9 * n, n, 3 * n, 3 * n, (3 if version == 2 else 4) * n]
    if k:
        sizes.append(3 * k * n)
    if version < 4:
        need = 16 + sum(sizes)
        if len(raw) < need:
            raise FormatError(f"SPZ payload is {len(raw)} bytes, expected {need}", path)
        out, off = [], 16
        for s in sizes:
            out.append(raw[off : off + s])
            off += s
        return out
    import zstandard

    n_streams, toc = raw[15], struct.unpack_from("<I", raw, 16)[0]
    if n_streams != len(sizes) or toc < 32 or toc + 16 * n_streams > len(raw):
        raise FormatError(
            f"SPZ v4 has {n_streams} streams at offset {toc}, expected {len(sizes)}", path
        )
    dctx = zstandard.ZstdDecompressor()
    out, off = [], toc + 16 * n_streams
    for i, size in enumerate(sizes):
        csize, usize = struct.unpack_from("<QQ", raw, toc + 16 * i)
        if usize != size or off + csize > len(raw):
            raise FormatError(f"SPZ v4 stream {i} is {usize} bytes, expected {size}", path)
        try:
            data = dctx.decompress(raw[off : off + csize], max_output_size=size)
        except zstandard.ZstdError as exc:
            raise FormatError(f"SPZ v4 stream {i} does not decompress: {exc}", path) from None
        if len(data) != size:
            raise FormatError(f"SPZ v4 stream {i} decompresses to {len(data)} bytes", path)
        out.append(data)
        off += csize
    return out


def decode(raw: bytes, path: str = "") -> GaussianSet:
    """The Gaussians of a whole ``.spz`` file's bytes (versions 2 to 4).

    Raises:
        FormatError: bad magic, an unsupported version or SH degree, or short streams.
    """
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise FormatError(f"SPZ gzip stream is corrupt: {exc}", path) from None
    if len(raw) < 16:
        raise FormatError("too short for an SPZ header", path)
    magic, version, n, degree, frac = struct.unpack_from("<IIIBB", raw)
    if magic != MAGIC:
        raise FormatError("not an SPZ file (no NGSP header)", path)
    if version not in VERSIONS:
        raise FormatError(f"SPZ version {version} is not supported (2, 3 and 4 are)", path)
    if degree not in SH_REST_COUNTS:
        raise FormatError(f"SPZ SH degree {degree} is not supported (0 to 3 are)", path)
    if n == 0:
        raise FormatError("the file holds zero Gaussians", path)
    k = SH_REST_COUNTS[degree]
    pos, alpha, colour, scale, rot, *sh = _sections(raw, n, version, k, path)
    b = np.frombuffer(pos, np.uint8).reshape(n * 3, 3).astype(np.int32)
    fixed = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
    fixed = np.where(fixed & 0x800000, fixed - (1 << 24), fixed)
    means = (fixed.astype(np.float32) / np.float32(1 << frac)).reshape(n, 3)
    if version == 2:
        xyz = np.frombuffer(rot, np.uint8).reshape(n, 3).astype(np.float32) / 127.5 - 1.0
        w = np.sqrt(np.maximum(0.0, 1.0 - (xyz * xyz).sum(1)))
        quats = np.column_stack([w, xyz]).astype(np.float32)
    else:
        words = np.frombuffer(rot, "<u4").astype(np.uint32)
        largest = (words >> np.uint32(30)).astype(np.int64)
        comps = []
        for i in range(3):
            c = (words >> np.uint32(10 * (2 - i))) & np.uint32(0x3FF)
            v = (c & np.uint32(0x1FF)).astype(np.float32) * (SQRT1_2 / 511.0)
            comps.append(np.where(c & np.uint32(0x200), -v, v))
        xyzw = from_smallest_three(largest, np.stack(comps, axis=1))
        quats = xyzw[:, [3, 0, 1, 2]]
    col = np.frombuffer(colour, np.uint8).reshape(n, 3).astype(np.float32)
    sh_rest = np.zeros((n, 0, 3), np.float32)
    if k:
        q = np.frombuffer(sh[0], np.uint8).reshape(n, k, 3).astype(np.float32)
        sh_rest = (q - 128.0) / 128.0
    return GaussianSet(
        means=means,
        quats=np.ascontiguousarray(quats),
        log_scales=np.frombuffer(scale, np.uint8).reshape(n, 3).astype(np.float32) / 16.0 - 10.0,
        opacity_logits=logit(np.frombuffer(alpha, np.uint8).astype(np.float32) / 255.0),
        sh_dc=(col / 255.0 - 0.5) / np.float32(COLOR_SCALE),
        sh_rest=sh_rest,
    )


def read(path: str | Path) -> GaussianSet:
    """Read a ``.spz`` file (versions 2 to 4)."""
    return decode(Path(path).read_bytes(), str(path))
