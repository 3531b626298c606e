"""Apple SHARP's .ply layout: 14 float vertex properties plus seven one-property elements."""

from __future__ import annotations

import copy

import numpy as np

from phgs_cli.io.ply.header import PlyElement, PlyHeader, PlyProperty

SHARP_VERTEX = [
    "x",
    "y",
    "z",
    "f_dc_0",
    "f_dc_1",
    "f_dc_2",
    "opacity",
    "scale_0",
    "scale_1",
    "scale_2",
    "rot_0",
    "rot_1",
    "rot_2",
    "rot_3",
]


def _element(name: str, ply_type: str, np_type: str, values) -> PlyElement:
    vals = np.asarray(values, dtype=np_type)
    data = np.empty(len(vals), dtype=[(name, "=" + np_type)])
    data[name] = vals
    return PlyElement(name, len(vals), [PlyProperty(name, ply_type)], data)


def sharp_header(
    n: int,
    width: int,
    height: int,
    focal: float,
    *,
    legacy: bool = False,
    disparity: tuple[float, float] = (0.1, 1.0),
) -> PlyHeader:
    """A SHARP header for ``n`` Gaussians from a ``width x height`` image with focal ``focal``.

    Args:
        legacy: write the older 4-value ``intrinsic`` and 12-value ``extrinsic``.

    The vertex element's data is left empty; a :class:`GaussianSet` with this header fills it
    when written.
    """
    if legacy:
        intrinsic = [focal, focal, width / 2, height / 2]
        extrinsic = np.eye(4)[:3].reshape(-1)
    else:
        intrinsic = [focal, 0, width / 2, 0, focal, height / 2, 0, 0, 1]
        extrinsic = np.eye(4).reshape(-1)
    vertex = PlyElement("vertex", n, [PlyProperty(p, "float") for p in SHARP_VERTEX])
    elements = [
        vertex,
        _element("extrinsic", "float", "f4", extrinsic),
        _element("intrinsic", "float", "f4", intrinsic),
        _element("image_size", "uint", "u4", [width, height]),
        _element("frame", "int", "i4", [1, n]),
        _element("disparity", "float", "f4", list(disparity)),
        # 0 = sRGB: SHARP's save_ply converts its linear colours to sRGB and always writes 0.
        _element("color_space", "uchar", "u1", [0]),
        _element("version", "uchar", "u1", [1, 5, 0]),
    ]
    layout = [("element", i) for i in range(len(elements))]
    return PlyHeader("binary_little_endian", "1.0", elements, layout)


def sharp_disparity(means: np.ndarray) -> np.ndarray:
    """SHARP's ``disparity`` element for [N, 3] centres: the 10% and 90% quantiles of 1 / z
    (as its ``save_ply`` computes them), [2] float32."""
    with np.errstate(divide="ignore"):
        disparity = 1.0 / means[:, 2].astype(np.float64)
    return np.quantile(disparity, [0.1, 0.9]).astype(np.float32)


def with_sharp_disparity(gs):
    """``gs`` with its header's ``disparity`` element recomputed from its own centres, so a
    subset describes its own range, not its source's; unchanged if it has no such element."""
    from dataclasses import replace

    el = None if gs.header is None else gs.header.element("disparity")
    if el is None or el.has_lists or el.count != 2 or len(el.properties) != 1 or len(gs) == 0:
        return gs
    header = copy.copy(gs.header)
    data = np.array(el.data, copy=True)
    data[el.properties[0].name] = sharp_disparity(gs.means)
    header.elements = [copy.copy(e) if e is el else e for e in gs.header.elements]
    new = header.element("disparity")
    new.data = data
    return replace(gs, header=header)
