"""The table of PLY property names for Gaussian files, and layout detection.

This module is the only place that knows how Gaussian parameters map to PLY properties:
``f_rest`` is channel-major (all R coefficients, then G, then B), quaternions are w first.
"""

from __future__ import annotations

import re

MEANS = ("x", "y", "z")
NORMALS = ("nx", "ny", "nz")
SH_DC = ("f_dc_0", "f_dc_1", "f_dc_2")
OPACITY = "opacity"
SCALES = ("scale_0", "scale_1", "scale_2")
ROTS = ("rot_0", "rot_1", "rot_2", "rot_3")
REQUIRED = (*MEANS, *SH_DC, OPACITY, *SCALES, *ROTS)

# The extra one-property elements of Apple SHARP's .ply files.
SHARP_ELEMENTS = (
    "extrinsic",
    "intrinsic",
    "image_size",
    "frame",
    "disparity",
    "color_space",
    "version",
)

_F_REST = re.compile(r"^f_rest_(\d+)$")


def f_rest_index(name: str) -> int | None:
    m = _F_REST.match(name)
    return int(m.group(1)) if m else None


def is_gaussian_property(name: str) -> bool:
    return name in REQUIRED or f_rest_index(name) is not None


def default_vertex_properties(k: int, normals: bool) -> list[str]:
    """INRIA 3DGS property order for ``k`` SH-rest coefficients per channel."""
    names = list(MEANS)
    if normals:
        names += NORMALS
    names += list(SH_DC)
    names += [f"f_rest_{i}" for i in range(3 * k)]
    names += [OPACITY, *SCALES, *ROTS]
    return names


def detect_layout(element_names: list[str], n_rest: int) -> str:
    """``"sharp"`` when the file carries SHARP's extra elements, else ``"inria"``."""
    if n_rest == 0 and any(e in element_names for e in ("intrinsic", "extrinsic", "image_size")):
        return "sharp"
    return "inria"
