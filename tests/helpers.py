"""Helpers the tests share: paths, the base PLY properties, random sets and small files.

Tests import it as a module (``from helpers import random_gaussians``); pytest puts tests/ on
``sys.path`` (``pythonpath`` in pyproject.toml). Fixtures live in conftest.py.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"
EXAMPLE = ROOT / "examples" / "room"

# The 14 properties every Gaussian file has (docs/conventions.md: SHARP's layout, INRIA's
# without normals and f_rest), written out here rather than taken from the library under test.
BASE_PROPS = [
    "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
    "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
]  # fmt: skip


def random_gaussians(n: int, k: int = 3, seed: int = 0, normals: bool = False, header=None):
    from phgs_cli.gaussians import GaussianSet

    rng = np.random.default_rng(seed)
    extra = {}
    if normals:
        extra = {a: rng.standard_normal(n).astype(np.float32) for a in ("nx", "ny", "nz")}
    means = rng.standard_normal((n, 3)).astype(np.float32)
    means[:, 2] = np.abs(means[:, 2]) + 1.0
    return GaussianSet(
        means=means,
        quats=rng.standard_normal((n, 4)).astype(np.float32),
        log_scales=rng.normal(-3, 0.5, (n, 3)).astype(np.float32),
        opacity_logits=rng.normal(0, 2, n).astype(np.float32),
        sh_dc=rng.standard_normal((n, 3)).astype(np.float32),
        sh_rest=rng.standard_normal((n, k, 3)).astype(np.float32),
        extra=extra,
        header=header,
        layout="sharp" if header is not None else "inria",
    )


def logit(a: float) -> float:
    return math.log(a / (1 - a))


def make_set(means, log_scales, alphas, dc, quats=None, sh_rest=None):
    """A set written out by hand: opacities as alphas in (0, 1), identity rotations by default."""
    from phgs_cli.gaussians import GaussianSet

    n = len(means)
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if quats is None else quats
    return GaussianSet(
        means=np.asarray(means, dtype=np.float32),
        quats=np.asarray(quats, dtype=np.float32),
        log_scales=np.asarray(log_scales, dtype=np.float32),
        opacity_logits=np.asarray([logit(a) for a in alphas], dtype=np.float32),
        sh_dc=np.asarray(dc, dtype=np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32) if sh_rest is None else sh_rest,
    )


def ply_bytes(n_header: int, n_body: int, props=BASE_PROPS, values=None) -> bytes:
    """A binary PLY whose header announces ``n_header`` vertices and whose body holds
    ``n_body`` (random, in front of the camera, unless ``values`` are given)."""
    head = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n_header}\n"
    head += "".join(f"property float {p}\n" for p in props) + "end_header\n"
    if values is None:
        values = np.random.default_rng(0).standard_normal((n_body, len(props)))
        values[:, 2] = np.abs(values[:, 2]) + 1  # in front of the camera
    return head.encode() + np.asarray(values, "<f4").tobytes()


def run(capsys, *args):
    """``phgs *args`` in this process: (exit code, stdout, stderr)."""
    from phgs_cli.cli import main

    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
