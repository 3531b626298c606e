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
from phgs_cli.pixels import grid_shape
from phgs_cli.ply import gaussians_from_ply, read_ply
from phgs_cli.ply.properties import NORMALS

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


BUCKETS = 4096
SPARK_BINS = 16


def _bucketed(v: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Bucket index per value and cumulative counts over ``BUCKETS + 1`` equal buckets."""
    with np.errstate(over="ignore"):
        span = v.dtype.type(hi) - v.dtype.type(lo)
    if hi <= lo or not np.isfinite(span):
        return None  # a constant column, or a range that overflows the bucket arithmetic
    scale = v.dtype.type(BUCKETS / (float(hi) - float(lo)))
    # Values equal to hi land in bucket BUCKETS, a bucket of their own; that is still exact.
    idx = ((v - lo) * scale).astype(np.int32)
    return idx, np.cumsum(np.bincount(idx, minlength=BUCKETS + 1))


def kth_smallest(v: np.ndarray, ks, lo: float, hi: float, buckets=None) -> list[float]:
    """Exact order statistics of finite 1-D ``v`` (values in ``[lo, hi]``) in O(N).

    Bucketing is monotone, so the k-th value lies in the bucket whose cumulative count first
    exceeds k; only that bucket is partitioned. Several times faster than ``np.partition``
    on the whole array for the usual spread of Gaussian parameters.
    """
    if hi <= lo:
        return [float(lo)] * len(ks)
    buckets = buckets if buckets is not None else _bucketed(v, lo, hi)
    if buckets is None:
        part = np.partition(v, list(ks))
        return [float(part[k]) for k in ks]
    idx, cum = buckets
    out = []
    for k in ks:
        b = int(np.searchsorted(cum, k, side="right"))
        below = int(cum[b - 1]) if b else 0
        sub = v[idx == b]
        out.append(float(np.partition(sub, k - below)[k - below]))
    return out


def summarise(values: np.ndarray) -> dict:
    """min/max/mean/median/std over the finite values, NaN and Inf counts, and a
    ``SPARK_BINS``-bin histogram between min and max."""
    v = np.ravel(values)
    total = v.sum(dtype=np.float64)
    if np.isfinite(total):
        # A float64 sum of float32 values is finite only if every value is.
        f, n_nan, n_inf = v, 0, 0
    else:
        finite = np.isfinite(v)
        n_nan = int(np.isnan(v).sum())
        n_inf = int(v.size - finite.sum() - n_nan)
        f = v[finite]
        total = f.sum(dtype=np.float64)
    if f.size == 0:
        return {"min": None, "max": None, "mean": None, "median": None, "std": None,
                "nan": n_nan, "inf": n_inf, "histogram": []}  # fmt: skip
    lo, hi = f.min(), f.max()
    n = f.size
    mean = total / n
    buckets = _bucketed(f, lo, hi)
    a, b = kth_smallest(f, ((n - 1) // 2, n // 2), lo, hi, buckets)
    if buckets is None:
        hist = np.histogram(f.astype(np.float64), bins=SPARK_BINS)[0] if hi > lo else np.array([n])
    else:
        edges = np.linspace(0, BUCKETS + 1, SPARK_BINS + 1).astype(np.int64)
        cum = np.concatenate([[0], buckets[1]])
        hist = np.diff(cum[edges])
    d = f.astype(np.float64) - mean if buckets is None else f - f.dtype.type(mean)
    return {
        "min": float(lo),
        "max": float(hi),
        "mean": float(mean),
        "median": (a + b) / 2,
        "std": float(np.sqrt(np.dot(d.astype(np.float64), d) / n)),
        "nan": n_nan,
        "inf": n_inf,
        "histogram": hist.tolist(),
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
    means, scales, dc, rots = gs.means.T, gs.scales.T, gs.sh_dc.T, gs.quats.T
    opac = gs.opacities
    params = {
        "x": means[0], "y": means[1], "z": means[2],
        "opacity": opac,
        "scale_0": scales[0], "scale_1": scales[1], "scale_2": scales[2],
        "f_dc_0": dc[0], "f_dc_1": dc[1], "f_dc_2": dc[2],
        "rot_0": rots[0], "rot_1": rots[1], "rot_2": rots[2], "rot_3": rots[3],
    }  # fmt: skip
    if gs.sh_rest.shape[1]:
        params["f_rest"] = gs.sh_rest.reshape(-1)
    summaries = {k: summarise(v) for k, v in params.items()}
    finite_op = opac if summaries["opacity"]["nan"] == 0 else opac[np.isfinite(opac)]
    edges = np.linspace(0.0, 1.0, HIST_BINS + 1)
    counts = np.bincount(
        np.minimum((finite_op * HIST_BINS).astype(np.int64), HIST_BINS - 1), minlength=HIST_BINS
    )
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
        "parameters": summaries,
        "invalid_gaussians": int(gs.invalid_mask().sum()),
        "opacity_histogram": {"edges": edges.tolist(), "counts": counts.tolist()},
        "low_opacity_share": float((finite_op < LOW_OPACITY).mean()) if finite_op.size else 0.0,
        # Per-axis ranges over finite values (a Gaussian with one bad axis still counts).
        "bbox": {
            "min": None if summaries["x"]["min"] is None else [summaries[a]["min"] for a in "xyz"],
            "max": None if summaries["x"]["max"] is None else [summaries[a]["max"] for a in "xyz"],
        },
        "camera": cam.to_dict() if cam is not None else None,
        "camera_error": cam_error,
        "grid": None
        if grid is None
        else {"name": grid[0], "K": grid[1], "H": grid[2], "W": grid[3]},
        "elements": [
            {"name": e.name, "count": e.count} for e in header.elements if e.name != "vertex"
        ],
        "comments": header.comments,
    }
