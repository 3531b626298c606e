"""``phgs stats``: one dict per file describing its storage and contents.

The CLI renders the same dict as a table or prints it as JSON, so both always agree.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import camera_from_ply
from phgs_cli.io.ply import gaussians_from_ply, read_ply
from phgs_cli.io.ply.gaussian_io import as_matrix
from phgs_cli.io.ply.properties import NORMALS
from phgs_cli.reduce.pixels import grid_shape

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


SPARK_BINS = 16


def summarise(values: np.ndarray) -> dict:
    """min/max/mean/median/std over the finite values, NaN and Inf counts, and a
    ``SPARK_BINS``-bin histogram between min and max."""
    return _summarise_owned(np.array(values, copy=True).reshape(-1))


def _summarise_owned(v: np.ndarray) -> dict:
    """:func:`summarise` of a contiguous 1-D array that it sorts in place.

    One in-place sort (SIMD-accelerated in numpy) gives min, max, the exact median and the
    histogram (binary searches of the bin edges), cheaper than a selection plus a binning pass.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(v.sum())
    if np.isfinite(total):
        # A sum is finite only if every value is (a huge finite sum that overflows just takes
        # the slow path below).
        f, n_nan, n_inf = v, 0, 0
    else:
        finite = np.isfinite(v)
        n_nan = int(np.isnan(v).sum())
        n_inf = int(v.size - finite.sum() - n_nan)
        f = v[finite]
        total = float(f.sum(dtype=np.float64))
    if f.size == 0:
        return {"min": None, "max": None, "mean": None, "median": None, "std": None,
                "nan": n_nan, "inf": n_inf, "histogram": []}  # fmt: skip
    n = f.size
    mean = total / n
    with np.errstate(over="ignore", invalid="ignore"):
        d = f - f.dtype.type(mean)
        var = float(np.dot(d, d)) / n
        if not np.isfinite(var):
            d64 = f.astype(np.float64) - mean
            var = float(np.dot(d64, d64)) / n
    del d
    f.sort()
    lo, hi = f[0], f[-1]
    return {
        "min": float(lo),
        "max": float(hi),
        "mean": float(mean),
        "median": (float(f[(n - 1) // 2]) + float(f[n // 2])) / 2,
        "std": float(np.sqrt(var)),
        "nan": n_nan,
        "inf": n_inf,
        "histogram": _histogram_sorted(f),
    }


def _histogram_sorted(f: np.ndarray) -> list[int]:
    """``SPARK_BINS`` equal bins over ``[f[0], f[-1]]`` of sorted ``f``, as np.histogram."""
    lo, hi = float(f[0]), float(f[-1])
    if not hi > lo:
        return [f.size] + [0] * (SPARK_BINS - 1)
    edges = np.linspace(lo, hi, SPARK_BINS + 1)[1:-1]
    if f.dtype == np.float32:
        # float32 edges keep the search on f itself; only values within one float32 step of
        # an edge can land in the neighbouring bin.
        edges = edges.astype(np.float32)
    cuts = np.searchsorted(f, edges, side="left")
    return np.diff(np.concatenate([[0], cuts, [f.size]])).tolist()


# Parameters as summarised: name, GaussianSet column, activation.
_PARAMS = (
    [(a, "means", i, None) for i, a in enumerate("xyz")]
    + [("opacity", "opacity_logits", None, "sigmoid")]
    + [(f"scale_{i}", "log_scales", i, "exp") for i in range(3)]
    + [(f"f_dc_{i}", "sh_dc", i, None) for i in range(3)]
    + [(f"rot_{i}", "quats", i, None) for i in range(4)]
)
_CHUNK = 16384


def param_block(gs: GaussianSet, vertex=None) -> tuple[list[np.ndarray], np.ndarray, bool]:
    """Every summarised value in contiguous rows, and whether all raw values are finite.

    Returns the parameters of ``_PARAMS``, activated, 14 rows ``[N]``; the ``f_rest`` values,
    one row per channel and band in file order, ``[3K, N]``; and the finiteness flag.
    Columns of a .ply body are strided views into its records, so each per-column pass would
    stream the whole file through memory; transposing chunks of records (each stays in cache)
    costs about one pass in all.
    """
    k = gs.sh_rest.shape[1]
    n = len(gs)
    wanted = [name for name, *_ in _PARAMS] + [f"f_rest_{i}" for i in range(3 * k)]
    mat = as_matrix(vertex.data) if vertex is not None and vertex.data is not None else None
    names = [p.name for p in vertex.properties] if mat is not None else []
    rows = [names.index(w) for w in wanted] if mat is not None and len(mat) == n else None
    if rows is not None and rows[len(_PARAMS) :] == list(range(rows[-1] - 3 * k + 1, rows[-1] + 1)):
        full = np.empty((mat.shape[1], n), dtype=mat.dtype.newbyteorder("="))
        for s in range(0, n, _CHUNK):
            full[:, s : s + _CHUNK] = mat[s : s + _CHUNK].T
        params = [full[r] for r in rows[: len(_PARAMS)]]  # row views: no second copy
        rest = full[rows[len(_PARAMS)] : rows[-1] + 1] if k else full[:0]
    else:
        cols = [getattr(gs, attr)[:, i] if i is not None else getattr(gs, attr)
                for _, attr, i, _ in _PARAMS]  # fmt: skip
        dtype = np.result_type(*[c.dtype for c in cols], gs.sh_rest.dtype)
        params = np.empty((len(cols), n), dtype=dtype)
        for s in range(0, n, _CHUNK):
            e = min(n, s + _CHUNK)
            for r, c in enumerate(cols):
                params[r, s:e] = c[s:e]
        rest = np.ascontiguousarray(gs.sh_rest.transpose(2, 1, 0).reshape(3 * k, n), dtype=dtype)
        params = list(params)
    with np.errstate(over="ignore", invalid="ignore"):
        finite = bool(np.isfinite([p.sum() for p in params]).all() and np.isfinite(rest.sum()))
        for r, (_, _, _, act) in enumerate(_PARAMS):
            if act == "sigmoid":
                row = params[r]
                np.negative(row, out=row)
                np.exp(row, out=row)
                row += 1
                np.reciprocal(row, out=row)
            elif act == "exp":
                np.exp(params[r], out=params[r])
    return params, rest, finite


def _map_threads(fn, items: list) -> list:
    """``[fn(x) for x in items]`` on up to 4 threads, largest items first.

    numpy's sorts and reductions release the GIL, so the rows of a large file are
    summarised on every core. Plain threads rather than ``concurrent.futures``, whose import
    would add to the start-up this command is timed on.
    """
    import threading

    out = [None] * len(items)
    order = sorted(range(len(items)), key=lambda i: -items[i].size)
    lock = threading.Lock()
    errors: list[BaseException] = []

    def work() -> None:
        while True:
            with lock:
                if not order or errors:
                    return
                i = order.pop(0)
            try:
                out[i] = fn(items[i])
            except BaseException as exc:  # re-raised in the caller's thread
                errors.append(exc)
                return

    n = min(4, os.cpu_count() or 1, len(items))
    if n <= 1 or sum(x.size for x in items) < 1_000_000:
        return [fn(x) for x in items]
    threads = [threading.Thread(target=work) for _ in range(n - 1)]
    for t in threads:
        t.start()
    work()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return out


def _format_fields(fmt, path: str, n: int) -> dict:
    """The file format, its bytes per Gaussian and how it quantises each parameter."""
    from phgs_cli.io.formats.describe import format_fields

    return format_fields(fmt, path, n)


def file_stats(path: str | Path) -> dict:
    """Everything ``phgs stats`` shows about one Gaussian file.

    Raises:
        PhgsError: the file cannot be read as a Gaussian splatting .ply.
    """
    from phgs_cli.io.formats import detect_format

    path = str(path)
    fmt = detect_format(path)
    if fmt.name == "ply":
        header = read_ply(path)
        gs = gaussians_from_ply(header, path)
    else:
        from phgs_cli.io.formats.describe import as_ply

        header, gs = as_ply(path, fmt)
    layout_id, layout = describe_layout(gs)
    params, rest, raw_finite = param_block(gs, header.element("vertex"))
    opac = params[3].copy()
    names = [name for name, *_ in _PARAMS]
    rows = list(params)
    if rest.size:
        names.append("f_rest")
        rows.append(rest.reshape(-1))
    summaries = dict(zip(names, _map_threads(_summarise_owned, rows), strict=True))
    del params, rest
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
        "invalid_gaussians": int(gs.overflow_mask().sum())
        if raw_finite
        else int(gs.invalid_mask().sum()),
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
        # What reading changed, e.g. +inf opacity logits read as the largest finite one.
        "warnings": list(header.warnings),
        **_format_fields(fmt, path, len(gs)),
    }
