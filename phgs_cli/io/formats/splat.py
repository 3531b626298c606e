"""antimatter15's ``.splat``: 32 bytes a Gaussian, no SH, no header.

Record layout (little-endian): position ``3 x f32``; linear scale (after exp) ``3 x f32``;
colour ``RGBA u8`` with ``RGB = (0.5 + SH_C0 * f_dc) * 255`` and ``A = sigmoid(opacity) * 255``;
rotation ``4 x u8`` w first, ``q / |q| * 128 + 128``. The reader of splat-transform 3.10.2
decodes the rotation as ``u8 / 255 * 2 - 1`` and renormalises, so either offset reads back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phgs_cli.errors import FormatError
from phgs_cli.gaussians import SH_C0, GaussianSet
from phgs_cli.io.atomic import atomic_output
from phgs_cli.io.formats.packing import logit, normalised_quats, u8

QUANTISATION = {
    "means": "float32",
    "log_scales": "float32 (stored after exp)",
    "sh_dc": f"8 bit, step {1 / (255 * SH_C0):.4f}",
    "opacity": "8 bit after the sigmoid, step 1/255",
    "quats": "8 bit per component after normalising, step 1/128",
}
RECORD = np.dtype([("pos", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)])


def encode(gs: GaussianSet) -> np.ndarray:
    """[N] records of :data:`RECORD` for ``gs`` (SH bands above 0 are not stored)."""
    rec = np.empty(len(gs), dtype=RECORD)
    rec["pos"] = gs.means
    with np.errstate(over="ignore"):
        rec["scale"] = np.exp(gs.log_scales.astype(np.float32))
    rec["rgba"][:, :3] = u8((0.5 + SH_C0 * gs.sh_dc) * 255.0)
    rec["rgba"][:, 3] = u8(gs.opacities * 255.0)
    rec["rot"] = u8(normalised_quats(gs.quats) * 128.0 + 128.0)
    return rec


def decode(rec: np.ndarray) -> GaussianSet:
    """The Gaussians of [N] :data:`RECORD` records."""
    n = len(rec)
    q = normalised_quats((rec["rot"].astype(np.float32) - 128.0) / 128.0)
    rgba = rec["rgba"].astype(np.float32)
    with np.errstate(divide="ignore"):
        log_scales = np.log(rec["scale"].astype(np.float32))
    return GaussianSet(
        means=np.ascontiguousarray(rec["pos"], dtype=np.float32),
        quats=q,
        log_scales=log_scales,
        opacity_logits=logit(rgba[:, 3] / 255.0),
        sh_dc=((rgba[:, :3] / 255.0 - 0.5) / SH_C0).astype(np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
    )


def file_bytes(n: int) -> int:
    """Bytes of the file of ``n`` Gaussians."""
    return n * RECORD.itemsize


def write(gs: GaussianSet, path: str | Path) -> int:
    """Write ``gs`` to ``path`` atomically; returns the bytes written."""
    rec = encode(gs)
    with atomic_output(path) as fh:
        fh.write(rec.tobytes())
    return rec.nbytes


def read(path: str | Path) -> GaussianSet:
    """Read a ``.splat`` file.

    Raises:
        FormatError: the size is not a positive multiple of 32 bytes.
    """
    buf = Path(path).read_bytes()
    if not buf or len(buf) % RECORD.itemsize:
        raise FormatError(
            f"a .splat file holds 32-byte records; {len(buf)} bytes is not a positive multiple",
            path,
        )
    return decode(np.frombuffer(buf, dtype=RECORD))
