"""``phgs stats``: one dict per file describing its storage and contents.

The CLI renders the same dict as a table or prints it as JSON, so both always agree.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from phgs_cli.camera import camera_from_ply
from phgs_cli.errors import CameraError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.ply import gaussians_from_ply, read_ply
from phgs_cli.ply.properties import NORMALS
from phgs_cli.pixels import grid_shape

LOW_OPACITY = 1.0 / 255.0
HIST_BINS = 10


def describe_layout(gs: GaussianSet) -> tuple[str, str]:
    """(``inria`` | ``sharp`` | ``other``, a human description)."""
    extras = [k for k in gs.extra if k not in NORMALS]
    if gs.layout == "sharp":
        return "sharp", "SHARP (14 floats + camera elements)"
    if extras:
        return "other", f"INRIA-like SH degree {gs.sh_degree} with extra {', '.join(extras)}"
    normals = " with normals" if all(n in gs.extra for n in NORMALS) else ""
    return "inria", f"INRIA SH degree {gs.sh_degree}{normals}"


def summarise(values: np.ndarray) -> dict:
    """min/max/mean/median over the finite values, plus NaN and Inf counts."""
    v = np.asarray(values)
    finite = np.isfinite(v)
    n_nan = int(np.isnan(v).sum())
    n_inf = int(v.size - finite.sum() - n_nan)
    f = v[finite] if n_nan or n_inf else v
    if f.size == 0:
        return {"min": None, "max": None, "mean": None, "median": None, "nan": n_nan, "inf": n_inf}
    return {
        "min": float(f.min()),
        "max": float(f.max()),
        "mean": float(f.mean(dtype=np.float64)),
        "median": float(np.median(f)),
        "nan": n_nan,
        "inf": n_inf,
    }


def file_stats(path: str | Path) -> dict:
    """Everything ``phgs stats`` shows about one Gaussian file.

    Raises:
        PhgsError: the file cannot be read as a Gaussian splatting .ply.
    """
    path = str(path)
    header = read_ply(path)
    gs = gaussians_from_ply(header, path)
    layout_id, layout = describe_layout(gs)
    opac = gs.opacities
    scales = gs.scales
    params = {
        "x": gs.means[:, 0], "y": gs.means[:, 1], "z": gs.means[:, 2],
        "opacity": opac,
        "scale_0": scales[:, 0], "scale_1": scales[:, 1], "scale_2": scales[:, 2],
        "f_dc_0": gs.sh_dc[:, 0], "f_dc_1": gs.sh_dc[:, 1], "f_dc_2": gs.sh_dc[:, 2],
    }  # fmt: skip
    if gs.sh_rest.shape[1]:
        params["f_rest"] = gs.sh_rest.reshape(-1)
    finite_op = opac[np.isfinite(opac)]
    counts, edges = np.histogram(finite_op, bins=HIST_BINS, range=(0.0, 1.0))
    finite_rows = np.isfinite(gs.means).all(axis=1)
    pts = gs.means[finite_rows]
    try:
        cam = camera_from_ply(header, path)
    except CameraError as exc:
        cam, cam_error = None, exc.message
    else:
        cam_error = None
    grid = grid_shape(len(gs), cam) if cam is not None else None
    vertex = header.element("vertex")
    return {
        "file": path,
        "file_bytes": os.path.getsize(path),
        "format": header.format,
        "layout": layout,
        "layout_id": layout_id,
        "sh_degree": gs.sh_degree,
        "gaussians": len(gs),
        "properties": [p.name for p in vertex.properties],
        "property_types": sorted({p.type for p in vertex.properties}),
        "floats_per_gaussian": gs.stored_floats,
        "float32_bytes": gs.float32_bytes(),
        "parameters": {k: summarise(v) for k, v in params.items()},
        "invalid_gaussians": int(gs.invalid_mask().sum()),
        "opacity_histogram": {"edges": edges.tolist(), "counts": counts.tolist()},
        "low_opacity_share": float((finite_op < LOW_OPACITY).mean()) if finite_op.size else 0.0,
        "bbox": {
            "min": pts.min(axis=0).tolist() if len(pts) else None,
            "max": pts.max(axis=0).tolist() if len(pts) else None,
        },
        "camera": cam.to_dict() if cam is not None else None,
        "camera_error": cam_error,
        "grid": None if grid is None else {"name": grid[0], "K": grid[1], "H": grid[2], "W": grid[3]},
        "elements": [{"name": e.name, "count": e.count} for e in header.elements if e.name != "vertex"],
        "comments": header.comments,
    }
