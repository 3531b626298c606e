from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"
EXAMPLE = ROOT / "examples" / "room"

sys.path.insert(0, str(Path(__file__).parent))

# The 14 properties every Gaussian file has (DESIGN.md: SHARP's layout, INRIA's without
# normals and f_rest), written out here rather than taken from the library under test.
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


@pytest.fixture
def example_dir() -> Path:
    if not (EXAMPLE / "dense.ply").exists():
        pytest.skip("bundled example missing")
    return EXAMPLE


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("shared/data is not present")
    return SHARED_DATA
