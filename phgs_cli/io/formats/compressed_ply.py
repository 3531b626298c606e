"""PlayCanvas compressed .ply: chunks of 256 Gaussians, 16 bytes each plus a chunk table.

Layout (as splat-transform 3.10.2 writes and reads it): a binary little-endian PLY with
``element chunk`` (18 floats a chunk: min/max of x y z, of the log-scales and of the colour
``0.5 + SH_C0 * f_dc``), ``element vertex`` of four uint32 (``packed_position`` and
``packed_scale`` 11/10/11 bits of the chunk range, ``packed_rotation`` 2 bits for the largest
component and 3 x 10 bits for the others in [-1/sqrt 2, 1/sqrt 2], ``packed_color`` RGBA 8 bits,
A = sigmoid(opacity)) and, with SH, ``element sh`` of ``uchar f_rest_i``
(``trunc((v / 8 + 0.5) * 256)``). Log-scale bounds are clamped to [-20, 20]. The writer sorts the
Gaussians in Morton order first, as splat-transform does, so chunks span small boxes.
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from phgs_cli.errors import FormatError
from phgs_cli.gaussians import SH_C0, SH_REST_COUNTS, GaussianSet
from phgs_cli.io.atomic import atomic_output
from phgs_cli.io.formats.packing import (
    from_smallest_three,
    logit,
    unit_quat_largest,
    unpack_unorm,
    write_order,
)

CHUNK = 256
CHUNK_PROPS = (
    "min_x", "min_y", "min_z", "max_x", "max_y", "max_z",
    "min_scale_x", "min_scale_y", "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z",
    "min_r", "min_g", "min_b", "max_r", "max_g", "max_b",
)  # fmt: skip
VERTEX_PROPS = ("packed_position", "packed_rotation", "packed_scale", "packed_color")
QUANTISATION = {
    "means": "11/10/11 bits of each 256-Gaussian chunk's range",
    "log_scales": "11/10/11 bits of each chunk's range (bounds clamped to [-20, 20])",
    "sh_dc": "8 bits of each chunk's colour range",
    "opacity": "8 bits after the sigmoid",
    "quats": "smallest three, 10 bits each over [-1/sqrt2, 1/sqrt2]",
    "sh_rest": "8 bits over [-4, 4] (step 1/32)",
}
ROT_NORM = np.float32(np.sqrt(2.0))


@numba.njit(cache=True, nogil=True)
def _unorm(v, lo, hi, bits):
    span = hi - lo
    if span < 1e-5 or v <= lo:
        t = 0.0
    elif v >= hi:
        t = 1.0
    else:
        t = (v - lo) / span
    top = (1 << bits) - 1
    q = np.floor(t * top + 0.5)
    return np.uint32(min(max(q, 0.0), top))


@numba.njit(cache=True, nogil=True)
def _pack(means, log_s, dc, opacity_logit, quats, order, table, packed):
    """Fill the [C, 18] chunk table and the [N, 4] packed words, chunk by chunk, reading
    the Gaussians in ``order``; the last chunk's bounds count its last Gaussian as often as
    needed to fill 256, as splat-transform pads it."""
    n = len(order)
    sh_c0 = 0.28209479177387814
    half_sqrt2 = np.sqrt(2.0) * 0.5
    w = np.empty(4)
    for c in range(table.shape[0]):
        s, e = c * 256, min(n, (c + 1) * 256)
        for a in range(18):
            table[c, a] = np.inf if (a % 6) < 3 else -np.inf
        for i in range(s, e):
            g = order[i]
            for a in range(3):
                for b in range(3):
                    if b == 0:
                        v = np.float64(means[g, a])
                    elif b == 1:
                        v = min(max(np.float64(log_s[g, a]), -20.0), 20.0)
                    else:
                        v = np.float64(dc[g, a]) * sh_c0 + 0.5
                    if v < table[c, 6 * b + a]:
                        table[c, 6 * b + a] = v
                    if v > table[c, 6 * b + 3 + a]:
                        table[c, 6 * b + 3 + a] = v
        for i in range(s, e):
            g = order[i]
            p = np.uint32(0)
            q = np.uint32(0)
            for a in range(3):
                bits = 10 if a == 1 else 11
                shift = (21, 11, 0)[a]
                p |= _unorm(means[g, a], table[c, a], table[c, 3 + a], bits) << shift
                q |= _unorm(log_s[g, a], table[c, 6 + a], table[c, 9 + a], bits) << shift
            packed[i, 0] = p
            packed[i, 2] = q
            largest, sign = unit_quat_largest(quats[g], w, False)
            r = np.uint32(largest)
            for a in range(4):
                if a != largest:
                    r = (r << 10) | _unorm(w[a] * sign * half_sqrt2 + 0.5, 0.0, 1.0, 10)
            packed[i, 1] = r
            col = np.uint32(0)
            for a in range(3):
                col |= _unorm(dc[g, a] * sh_c0 + 0.5, table[c, 12 + a], table[c, 15 + a], 8) << (
                    24 - 8 * a
                )
            alpha = 1.0 / (1.0 + np.exp(-opacity_logit[g]))
            packed[i, 3] = col | _unorm(alpha, 0.0, 1.0, 8)


def encode(gs: GaussianSet) -> bytes:
    """The whole file for ``gs`` (in :func:`write_order`)."""
    order = write_order(gs)
    n = len(gs)
    n_chunks = -(-n // CHUNK)
    table = np.empty((n_chunks, 18), dtype=np.float32)
    packed = np.empty((n, 4), dtype=np.uint32)
    # One row per Gaussian, gathered in Morton order once: a random-order gather from five
    # separate arrays costs five cache misses a Gaussian.
    rows = np.concatenate(
        [gs.means, gs.log_scales, gs.sh_dc, gs.opacity_logits[:, None], gs.quats],
        axis=1,
        dtype=np.float32,
    )[order]
    _pack(rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9], rows[:, 10:14],
          np.arange(n), table, packed)  # fmt: skip
    # The table was filled as min xyz, max xyz per quantity: the file's order.
    k = gs.sh_rest.shape[1]
    parts = [table.astype("<f4").tobytes(), packed.astype("<u4").tobytes()]
    if k:
        # Channel-major on disk (all R coefficients, then G, then B), as in INRIA files.
        rest = gs.sh_rest[order].astype(np.float32).transpose(0, 2, 1).reshape(n, 3 * k)
        parts.append(np.clip(np.trunc((rest / 8 + 0.5) * 256), 0, 255).astype(np.uint8).tobytes())
    return b"".join([_header(n, k), *parts])


def _header(n: int, k: int) -> bytes:
    """The header of ``n`` Gaussians with ``k`` SH coefficients a channel above the DC."""
    lines = ["ply", "format binary_little_endian 1.0", "comment Generated by phgs",
             f"element chunk {-(-n // CHUNK)}"]  # fmt: skip
    lines += [f"property float {p}" for p in CHUNK_PROPS]
    lines += [f"element vertex {n}"] + [f"property uint {p}" for p in VERTEX_PROPS]
    if k:
        lines += [f"element sh {n}"] + [f"property uchar f_rest_{i}" for i in range(3 * k)]
    lines.append("end_header\n")
    return "\n".join(lines).encode("ascii")


def file_bytes(n: int, k: int) -> int:
    """Bytes of the file of ``n`` Gaussians with ``k`` SH coefficients a channel above the DC:
    the header, a chunk table row of 18 float32 a chunk, four uint32 and ``3 k`` bytes a
    Gaussian."""
    return len(_header(n, k)) + -(-n // CHUNK) * len(CHUNK_PROPS) * 4 + n * (16 + 3 * k)


def _unpack_111011(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, chunk: np.ndarray):
    t = np.stack(
        [unpack_unorm(p >> np.uint32(21), 11), unpack_unorm(p >> np.uint32(11), 10),
         unpack_unorm(p, 11)], axis=1,
    )  # fmt: skip
    lo_g = lo[chunk]
    return lo_g + (hi[chunk] - lo_g) * t


def write(gs: GaussianSet, path: str | Path) -> int:
    """Write ``gs`` to ``path`` atomically; returns the bytes written."""
    data = encode(gs)
    with atomic_output(path) as fh:
        fh.write(data)
    return len(data)


def is_compressed(header) -> bool:
    """Whether a parsed PLY header is the compressed layout (a chunk table and packed words)."""
    chunk, vertex = header.element("chunk"), header.element("vertex")
    return (
        chunk is not None
        and vertex is not None
        and "packed_position" in [p.name for p in vertex.properties]
    )


def _columns(el, names, path) -> list[np.ndarray]:
    have = [p.name for p in el.properties]
    missing = [n for n in names if n not in have]
    if missing:
        raise FormatError(f"compressed .ply element {el.name!r} lacks {', '.join(missing)}", path)
    return [np.asarray(el.data[n]) for n in names]


def decode(header, path: str = "") -> GaussianSet:
    """The Gaussians of a parsed compressed PLY (see :func:`is_compressed`).

    Raises:
        FormatError: a required property is missing or the chunk table is too short.
    """
    chunk_el, vertex = header.element("chunk"), header.element("vertex")
    n = vertex.count
    if n == 0:
        raise FormatError("the file holds zero Gaussians", path)
    if chunk_el.count < -(-n // CHUNK):
        raise FormatError(
            f"{chunk_el.count} chunks cannot hold {n} Gaussians ({CHUNK} a chunk)", path
        )
    t = _columns(chunk_el, CHUNK_PROPS[:12], path)
    p_lo, p_hi = np.stack(t[0:3], 1), np.stack(t[3:6], 1)
    s_lo, s_hi = np.stack(t[6:9], 1), np.stack(t[9:12], 1)
    have_colour = "min_r" in [p.name for p in chunk_el.properties]
    pp, pr, ps, pc = (c.astype(np.uint32) for c in _columns(vertex, VERTEX_PROPS, path))
    chunk = np.arange(n) // CHUNK
    means = _unpack_111011(pp, p_lo, p_hi, chunk)
    log_s = _unpack_111011(ps, s_lo, s_hi, chunk)
    rest = np.stack(
        [unpack_unorm(pr >> np.uint32(s), 10) for s in (20, 10, 0)], axis=1
    )  # fmt: skip
    quats = from_smallest_three((pr >> np.uint32(30)).astype(np.int64), (rest - 0.5) * ROT_NORM)
    cn = np.stack([unpack_unorm(pc >> np.uint32(s), 8) for s in (24, 16, 8)], axis=1)
    if have_colour:
        c = _columns(chunk_el, CHUNK_PROPS[12:], path)
        c_lo, c_hi = np.stack(c[0:3], 1)[chunk], np.stack(c[3:6], 1)[chunk]
        cn = c_lo + (c_hi - c_lo) * cn
    sh_dc = (cn - 0.5) / np.float32(SH_C0)
    sh_el = header.element("sh")
    k = 0
    sh_rest = np.zeros((n, 0, 3), np.float32)
    if sh_el is not None:
        n_rest = len(sh_el.properties)
        if n_rest % 3 or n_rest // 3 not in SH_REST_COUNTS.values():
            raise FormatError(f"compressed .ply 'sh' element has {n_rest} properties", path)
        k = n_rest // 3
        b = np.stack(_columns(sh_el, [f"f_rest_{i}" for i in range(3 * k)], path), 1)
        b = b.astype(np.float32)
        v = np.where(b == 0, 0.0, np.where(b == 255, 1.0, (b + 0.5) / 256.0))
        sh_rest = ((v - 0.5) * 8).astype(np.float32).reshape(n, 3, k).transpose(0, 2, 1)
    return GaussianSet(
        means=means.astype(np.float32),
        quats=quats,
        log_scales=log_s.astype(np.float32),
        opacity_logits=logit(unpack_unorm(pc, 8)),
        sh_dc=sh_dc.astype(np.float32),
        sh_rest=np.ascontiguousarray(sh_rest),
    )


def read(path: str | Path) -> GaussianSet:
    """Read a compressed .ply file.

    Raises:
        PlyError: not a readable PLY file.
        FormatError: a PLY file, but not the compressed layout.
    """
    from phgs_cli.io.ply import read_ply

    header = read_ply(path)
    if not is_compressed(header):
        raise FormatError(
            "not a compressed .ply (no 'chunk' element and packed_* vertex properties)", path
        )
    return decode(header, str(path))
