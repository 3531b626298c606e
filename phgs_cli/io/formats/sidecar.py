"""``NAME.camera.json``: what a compressed format cannot hold, kept beside it.

The sidecar is a camera file phgs reads anywhere (``--camera NAME.camera.json`` works: its
top level holds ``width, height, fx, fy, cx, cy, world_to_camera``) plus, under ``elements``,
the source file's extra PLY elements verbatim (SHARP's ``extrinsic``, ``intrinsic``,
``image_size``, ``frame``, ``disparity``, ``color_space``, ``version``) and whether the input
carried all-zero normals. Reading ``X.spz`` (or ``.sog``, ``.splat``, ``.compressed.ply``)
looks for ``X.camera.json`` and rebuilds the header from it, so the camera is embedded again
and writing back to ``.ply`` restores SHARP's layout.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.ply.properties import NORMALS

SUFFIX = ".camera.json"
VERSION = 1


def sidecar_path(path: str | Path) -> Path:
    """``X.spz`` / ``X.sog`` / ``X.compressed.ply`` -> ``X.camera.json`` beside it."""
    p = Path(path)
    name = p.name
    for ext in (".compressed.ply", ".spz", ".sog", ".splat", ".ply"):
        if name.lower().endswith(ext):
            return p.with_name(name[: -len(ext)] + SUFFIX)
    return p.with_name(name + SUFFIX)


def normals_are_zero(gs: GaussianSet) -> bool:
    return all(n in gs.extra and not np.any(gs.extra[n]) for n in NORMALS)


def sidecar_document(gs: GaussianSet) -> dict | None:
    """The sidecar for ``gs``, or None when the formats lose nothing it could keep."""
    from phgs_cli.io.ply import to_ply_header

    # The header phgs would write for this set as .ply: counts (SHARP's ``frame``) follow it.
    header = None if gs.header is None else to_ply_header(gs, fill=False)
    elements = [] if header is None else [e for e in header.elements if e.name != "vertex"]
    zero_normals = any(n in gs.extra for n in NORMALS) and normals_are_zero(gs)
    if not elements and not zero_normals:
        return None
    doc: dict = {"phgs_sidecar": VERSION, "layout": gs.layout}
    if elements:
        from phgs_cli.io.camera import camera_from_ply

        try:
            cam = camera_from_ply(header)
        except CameraError:
            cam = None
        if cam is not None:
            doc.update(cam.to_dict())
    doc["elements"] = [
        {
            "name": e.name,
            "properties": [{"name": p.name, "type": p.type} for p in e.properties],
            "values": {p.name: np.asarray(e.data[p.name]).tolist() for p in e.properties},
        }
        for e in elements
        if not e.has_lists
    ]
    doc["normals"] = "zeros" if zero_normals else None
    return doc


def check_sidecar(out_path: str | Path, force: bool) -> Path:
    """Refuse an existing sidecar for ``out_path`` before any work, like the output itself.

    Raises:
        OutputError: the sidecar exists and ``force`` is not set, or cannot be written.
    """
    from phgs_cli.io.outputs import check_output_path

    return check_output_path(sidecar_path(out_path), force, "sidecar camera file")


def write_sidecar(gs: GaussianSet, out_path: str | Path) -> Path | None:
    """Write ``gs``'s sidecar beside ``out_path`` atomically; None when none is needed."""
    from phgs_cli.io.atomic import atomic_output

    doc = sidecar_document(gs)
    if doc is None:
        return None
    path = sidecar_path(out_path)
    with atomic_output(path, "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    return path


def attach_sidecar(gs: GaussianSet, path: str | Path) -> GaussianSet:
    """``gs`` read from ``path`` with its sidecar's elements and normals, if one exists.

    Raises:
        CameraError: the sidecar exists but is not a phgs sidecar or is malformed.
    """
    side = sidecar_path(path)
    if not side.is_file():
        return gs
    try:
        doc = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CameraError(f"cannot read sidecar camera file: {exc}", side) from None
    if not isinstance(doc, dict) or doc.get("phgs_sidecar") != VERSION:
        return gs  # a plain camera file of the same name: --camera uses it, nothing to attach
    try:
        header = _header(gs, doc)
    except (KeyError, TypeError, ValueError) as exc:
        raise CameraError(f"malformed sidecar camera file ({exc})", side) from None
    extra = dict(gs.extra)
    if doc.get("normals") == "zeros":
        for n in NORMALS:
            extra[n] = np.zeros(len(gs), dtype=np.float32)
    layout = doc.get("layout") if doc.get("layout") in ("inria", "sharp") else gs.layout
    return replace(gs, header=header, extra=extra, layout=layout)


def _header(gs: GaussianSet, doc: dict):
    from phgs_cli.io.ply import PlyElement, PlyHeader, PlyProperty
    from phgs_cli.io.ply.header import PLY_TYPES
    from phgs_cli.io.ply.properties import default_vertex_properties
    from phgs_cli.io.ply.sharp import SHARP_VERTEX

    k = gs.sh_rest.shape[1]
    if doc.get("layout") == "sharp" and k == 0:
        names = list(SHARP_VERTEX)
    else:
        names = default_vertex_properties(k, normals=doc.get("normals") == "zeros")
    elements = [PlyElement("vertex", len(gs), [PlyProperty(n, "float") for n in names])]
    for e in doc.get("elements", []):
        props = [PlyProperty(str(p["name"]), str(p["type"])) for p in e["properties"]]
        for p in props:
            if p.type not in PLY_TYPES:
                raise ValueError(f"element {e['name']!r} has unknown type {p.type!r}")
        columns = {p.name: np.asarray(e["values"][p.name]) for p in props}
        count = len(next(iter(columns.values()))) if columns else 0
        data = np.empty(count, dtype=[(p.name, "=" + PLY_TYPES[p.type]) for p in props])
        for p in props:
            data[p.name] = columns[p.name]
        elements.append(PlyElement(str(e["name"]), count, props, data))
    layout = [("element", i) for i in range(len(elements))]
    return PlyHeader("binary_little_endian", "1.0", elements, layout)
