"""Cameras derived from the Gaussians alone, for a file that comes with none.

The rules, tried in this order (:func:`derive_views`):

1. **Grid.** Feed-forward backbones write one or more Gaussians per pixel of the source view,
   in image order, in that view's camera frame (a pinhole at the origin looking +z). The
   centres then lie on the pixels' rays: ``x / z`` grows by ``1 / fx`` from column to column
   and ``y / z`` by ``1 / fy`` from row to row. :func:`detect_grid` reads the row length
   from where ``x / z`` jumps back (the end of each row), the layer size from where ``y / z``
   jumps back (at least 8 x 8 cells), fits ``fx, cx`` and ``fy, cy`` by least squares on the
   first rows, and accepts the grid when at least 80 % of the first layer's centres (sampled)
   lie within half a cell of the ray of their pixel. Layers may come one after the other
   (``(k, h, w)`` order) or interleaved per pixel (``(h, w, k)``). The camera returned covers
   the whole grid (a padded grid, as Flash3D writes, gives a camera wider than the photo by
   the padding) with square pixels (a grid stretched over a wider photo, as SHARP's
   768 x 768, is given the photo's aspect ratio). A file whose rows were reordered is no
   grid. Several views' grids concatenated (multi-view backbones, all in the first view's
   frame) give the first view's camera; the other blocks are counted as off its rays.
2. **Origin.** Almost every centre in front of the origin (z > 0), the nearest of them (2nd
   percentile) at least a twentieth of the median depth away, and spread over a field of view
   wider than 30 degrees: a backbone's output in its camera frame, rows reordered. One camera
   at the origin looking +z, with the field of view the centres fill.
3. **Orbit (an object).** Otherwise the set is judged from its centre (the per-axis median of
   the centres): where some direction from there meets no Gaussians (26 directions, in the
   frame of the set's principal axes), the set is an object seen from outside, and 6 cameras
   of 448 x 448 pixels on a sphere around it look at the centre, far enough that the bounding
   sphere (the 95th percentile of the distances from the centre, so floaters do not count)
   fills a 50-degree field of view; they are spread over the sphere by the golden-angle
   spiral about the axis along which the set is thinnest.
4. **Inside (a room).** Where every direction from the centre meets Gaussians, the centre is
   surrounded, as a room's middle is: 6 cameras at the centre look out along the principal
   axes with 90-degree fields of view, which together see every direction.
5. **None.** Fewer than :data:`MIN_GAUSSIANS` finite centres, or centres that span no volume:
   no sensible view, and the reason says why (the caller then merges without fitting).

A closed shell seen from inside is the same point set as one seen from outside: a fully
enclosed object (a statue captured all round, its middle empty) reads as a room by rule 4.
Such a file should come with its cameras (``--cameras``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from phgs_cli.io.camera import Camera
from phgs_cli.views.base import SourceView, Views, look_at

MIN_GAUSSIANS = 16
DEFAULT_SIZE = 512
# Orbit views: each is a dense render and a share of the fit's steps, so their pixels are
# what the mode costs; fewer and smaller than 8 at 512 px scored as well at held-out views of
# a trained object (benchmarks/results/heldout_orbit_donut.md).
ORBIT_VIEWS = 6
ORBIT_SIZE = 448
ORBIT_FOV_DEG = 50.0
ORIGIN_MIN_FOV_DEG = 30.0
# The grid's analysis reads this many rows' worth of the file's head; enough rows to count
# rows and fit a line through them, a small share of any real file.
GRID_HEAD = 1 << 16
# A grid's layer must be found on its rays for at least this share of sampled Gaussians: real
# backbones move a few off their ray (offsets, clamped depths), a reordered file puts most off.
GRID_MIN_SHARE = 0.8
GRID_SAMPLE = 20_000
MAX_INTERLEAVE = 4
# Fewer rows or columns than this is no image a backbone ran on, and too few to fit a line.
MIN_GRID_SIDE = 8
ANALYSIS_SAMPLE = 200_000


@dataclass(frozen=True)
class GridFit:
    """A per-pixel grid found in a file's row order.

    Attributes:
        camera: the grid's camera (square pixels, the grid's size, world = its frame).
        rows: grid rows.
        cols: grid columns.
        blocks: how many ``rows x cols`` blocks follow each other (layers, or views).
        interleave: how many Gaussians each cell holds one after the other.
        fitted_blocks: how many blocks lie on the first block's rays.
        share: the share of the first block's sampled Gaussians on their cell's ray.
    """

    camera: Camera
    rows: int
    cols: int
    blocks: int
    interleave: int
    fitted_blocks: int
    share: float


def _ratios(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y, z = (m[:, i].astype(np.float64) for i in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = np.isfinite(x) & np.isfinite(y) & (z > 0) & np.isfinite(z)
        a = np.where(ok, x / np.where(ok, z, 1.0), np.nan)
        b = np.where(ok, y / np.where(ok, z, 1.0), np.nan)
    return a, b


def _interleave(a: np.ndarray) -> int:
    """How many consecutive Gaussians share a cell (1 when each cell's come one per block)."""
    da = np.diff(a)
    da = da[np.isfinite(da)]
    if da.size < 8:
        return 1
    span = float(np.nanpercentile(a, 99) - np.nanpercentile(a, 1))
    inrow = np.abs(da[np.abs(da) < 0.25 * span]) if span > 0 else np.abs(da)
    if inrow.size == 0:
        return 1
    step = float(np.percentile(inrow, 90))
    if step <= 0:
        return 1
    frac = float(np.mean(inrow > 0.5 * step))
    s = round(1.0 / frac) if frac > 0 else 1
    return s if 1 <= s <= MAX_INTERLEAVE and abs(1.0 / frac - s) < 0.25 else 1


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float] | None:
    """Least-squares ``y = slope x + intercept`` over finite points, refitted without outliers."""
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return None
    x, y = x[ok].astype(np.float64), y[ok]
    for _ in range(2):
        if x.size < 2 or np.ptp(x) == 0:
            return None
        slope, icept = np.polyfit(x, y, 1)
        res = np.abs(y - (slope * x + icept))
        mad = float(np.median(res))
        keep = res <= max(3.0 * mad, 1e-12)
        x, y = x[keep], y[keep]
    return float(slope), float(icept)


def detect_grid(means: np.ndarray) -> GridFit | None:
    """The per-pixel grid a backbone file's row order follows, or None (rule 1 above).

    Args:
        means: [N, 3] Gaussian centres in file order.
    """
    m = np.asarray(means)
    n = len(m)
    if n < MIN_GAUSSIANS or m.ndim != 2 or m.shape[1] != 3:
        return None
    s = _interleave(_ratios(m[:GRID_HEAD])[0])
    if n % s:
        return None
    cells = n // s
    a_head, _ = _ratios(m[: s * GRID_HEAD : s])
    if np.isnan(a_head).mean() > 0.05:
        return None
    span = float(np.nanpercentile(a_head, 99) - np.nanpercentile(a_head, 1))
    if not span > 0:
        return None
    wraps = np.flatnonzero(np.diff(a_head) < -0.5 * span)
    if wraps.size < 2:
        return None
    # A Gaussian far off its ray adds a jump of its own; the row length is the commonest gap
    # between jumps, and most rows of the head must end where it says.
    gaps, counts = np.unique(np.diff(wraps), return_counts=True)
    cols = int(gaps[np.argmax(counts)])
    ends = np.arange(cols - 1, len(a_head) - 1, cols)
    if cols < MIN_GRID_SIDE or cells % cols or ends.size < 2 or np.isin(ends, wraps).mean() < 0.8:
        return None
    total_rows = cells // cols
    # One b per row (a few columns' median), for every row of the file: cheap, and it finds
    # where the first block's rows end.
    picks = np.unique(np.linspace(0, cols - 1, min(cols, 16)).astype(np.int64))
    idx = (np.arange(total_rows)[:, None] * cols + picks[None, :]) * s
    _, b_rows = _ratios(m[idx.ravel()])
    if np.isnan(b_rows).mean() > 0.05:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a row of only NaN is told below
        b_rows = np.nanmedian(b_rows.reshape(total_rows, -1), axis=1)
    if np.isnan(b_rows).any():
        return None
    b_span = float(np.percentile(b_rows, 99) - np.percentile(b_rows, 1))
    if not b_span > 0:
        return None
    drops = np.flatnonzero(np.diff(b_rows) < -0.5 * b_span)
    rows = int(drops[0]) + 1 if drops.size else total_rows
    if rows < MIN_GRID_SIDE or total_rows % rows:
        return None
    blocks = total_rows // rows
    head_rows = min(rows, max(2, len(a_head) // cols))
    jj = np.tile(np.arange(cols), head_rows)
    fit_x = _line(jj, a_head[: head_rows * cols])
    fit_y = _line(np.arange(rows), b_rows[:rows])
    if fit_x is None or fit_y is None or fit_x[0] <= 0 or fit_y[0] <= 0:
        return None
    (ax, bx), (ay, by) = fit_x, fit_y
    # Check every block (and every Gaussian of a cell) on a strided sample of the file.
    t = np.unique(np.linspace(0, n - 1, min(n, GRID_SAMPLE)).astype(np.int64))
    cell = t // s
    block = cell // (rows * cols)
    r, c = (cell % (rows * cols)) // cols, cell % cols
    a, b = _ratios(m[t])
    with np.errstate(invalid="ignore"):
        on = (np.abs(a - (ax * c + bx)) < 0.5 * ax) & (np.abs(b - (ay * r + by)) < 0.5 * ay)
    sampled = np.bincount(block, minlength=blocks)
    shares = np.bincount(block, weights=on, minlength=blocks) / np.maximum(sampled, 1)
    if shares[0] < GRID_MIN_SHARE:
        return None
    fx, cx = 1.0 / ax, 0.5 - bx / ax
    fy, cy = 1.0 / ay, 0.5 - by / ay
    height = rows
    if abs(fx / fy - 1.0) > 0.01:
        # Square pixels: the grid's rows stretched to the photo's aspect ratio.
        height = max(1, round(rows * fx / fy))
        fy, cy = fy * height / rows, cy * height / rows
    camera = Camera(cols, height, fx, fy, cx, cy)
    fitted = int((shares >= GRID_MIN_SHARE).sum())
    return GridFit(camera, rows, cols, blocks, s, fitted, float(shares[0]))


def principal_frame(pts: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """[3, 3] columns: the set's principal axes, largest spread first, signs made definite."""
    rel = pts - centre
    _, vecs = np.linalg.eigh(rel.T @ rel)
    axes = vecs[:, ::-1].copy()
    for k in range(3):
        if axes[np.argmax(np.abs(axes[:, k])), k] < 0:
            axes[:, k] *= -1
    if np.linalg.det(axes) < 0:
        axes[:, 1] *= -1
    return axes


def _directions_26() -> np.ndarray:
    d = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], float)
    d = d[np.abs(d).sum(axis=1) > 0]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def surrounded(
    pts: np.ndarray, centre: np.ndarray, axes: np.ndarray, min_share: float = 0.005
) -> bool:
    """Whether every one of 26 directions from ``centre`` holds at least ``min_share`` of the
    points (each point counted in the direction nearest its own, in the ``axes`` frame)."""
    rel = (pts - centre) @ axes
    dist = np.linalg.norm(rel, axis=1)
    rel = rel[dist > 0]
    if rel.size == 0:
        return False
    nearest = np.argmax(rel @ _directions_26().T, axis=1)
    counts = np.bincount(nearest, minlength=26)
    return bool(counts.min() >= max(1, min_share * len(rel)))


def _origin_camera(pts: np.ndarray, size: int) -> Camera | None:
    front = pts[:, 2] > 0
    if front.mean() < 0.95:
        return None
    p = pts[front]
    # A set at the origin (an object centred there) has it among its Gaussians, not behind
    # them: the nearest centres must keep a depth of their own.
    if np.percentile(p[:, 2], 2) < 0.05 * np.median(p[:, 2]):
        return None
    a, b = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    lim = math.tan(math.radians(75.0))
    tx = min(lim, max(abs(float(np.percentile(a, 1))), abs(float(np.percentile(a, 99)))))
    ty = min(lim, max(abs(float(np.percentile(b, 1))), abs(float(np.percentile(b, 99)))))
    need = math.tan(math.radians(ORIGIN_MIN_FOV_DEG / 2))
    if tx < need or ty < need:
        return None
    # A margin, so the outermost centres fall inside the image rather than on its edge.
    tx, ty = 1.02 * tx, 1.02 * ty
    if tx >= ty:
        w, h = size, max(16, round(size * ty / tx))
    else:
        w, h = max(16, round(size * tx / ty)), size
    f = min(w / 2 / tx, h / 2 / ty)
    return Camera(w, h, f, f, w / 2, h / 2)


def orbit_cameras(
    centre: np.ndarray,
    radius: float,
    axes: np.ndarray,
    n: int,
    size: int,
    *,
    turn: float = 0.0,
    spread: float = 1.0,
) -> tuple[list[Camera], float]:
    """``n`` square cameras on a golden-angle spiral around ``centre``, each looking at it.

    They sit where a ``ORBIT_FOV_DEG`` field of view holds the sphere of ``radius`` (5% to
    spare), ``axes[:, 2]`` up.

    Args:
        centre: [3] the point looked at. radius: the sphere to hold.
        axes: [3, 3] the set's frame (:func:`principal_frame`), one axis per column.
        n: how many. size: their side, in pixels.
        turn: radians added to every camera's azimuth (another spiral, none in common).
        spread: the share of the heights between the poles that the spiral covers.

    Returns:
        The cameras and their distance from ``centre``.
    """
    half = math.radians(ORBIT_FOV_DEG / 2)
    f = size / 2 / math.tan(half)
    distance = radius / math.sin(half) * 1.05
    up, e1, e2 = axes[:, 2], axes[:, 0], axes[:, 1]
    golden = math.pi * (3.0 - math.sqrt(5.0))
    cams = []
    for k in range(n):
        h = spread * (1.0 - (2 * k + 1) / n)
        ring = math.sqrt(max(0.0, 1.0 - h * h))
        a = k * golden + turn
        d = h * up + ring * (math.cos(a) * e1 + math.sin(a) * e2)
        w2c = look_at(centre + distance * d, centre, up)
        cams.append(Camera(size, size, f, f, size / 2, size / 2, w2c))
    return cams, distance


def derive_views(means: np.ndarray, size: int = DEFAULT_SIZE) -> Views:
    """Source views for a set without cameras, by the rules of this module's docstring.

    Args:
        means: [N, 3] Gaussian centres in file order (the order matters to rule 1).
        size: the long side, in pixels, of the cameras of rules 2-4 (orbit cameras at most
            ``ORBIT_SIZE``).

    Returns:
        The views (no photos), ``source`` naming the rule, and one note saying why; rule 5
        gives no view.
    """
    m = np.asarray(means)
    finite = (
        np.isfinite(m).all(axis=1) if m.ndim == 2 and m.shape[1:] == (3,) else np.zeros(0, bool)
    )
    count = int(finite.sum())
    if count < MIN_GAUSSIANS:
        why = f"only {count} Gaussians with finite centres (at least {MIN_GAUSSIANS} needed)"
        return Views([], "none", (f"no view derived: {why}",))
    grid = detect_grid(m)
    if grid is not None:
        cam = grid.camera
        per = grid.blocks * grid.interleave
        layers = f"{per} Gaussian{'s' if per > 1 else ''} per cell"
        if grid.fitted_blocks < grid.blocks:
            # Feed-forward models of several views concatenate one grid per view; the others
            # are in the first view's world, off its rays, and get no camera of their own.
            layers = (
                f"{grid.blocks} blocks of cells, {grid.fitted_blocks} on the first block's "
                "rays; the others (another view's grid?) get no camera"
            )
        note = (
            f"camera derived from the per-pixel grid in the file's order: {grid.cols}x{grid.rows} "
            f"cells ({layers}), {cam.width}x{cam.height} at fx {cam.fx:.4g}"
        )
        return Views([SourceView(cam, None, "grid camera")], "grid", (note,))
    pts = m[finite]
    if len(pts) > ANALYSIS_SAMPLE:
        # A strided sample: the medians, percentiles and direction counts below barely move,
        # and the 26-direction test would otherwise hold 26 floats per Gaussian.
        pts = pts[np.linspace(0, len(pts) - 1, ANALYSIS_SAMPLE).astype(np.int64)]
    pts = pts.astype(np.float64)
    centre = np.median(pts, axis=0)
    dist = np.linalg.norm(pts - centre, axis=1)
    radius = float(np.percentile(dist, 95))
    scale = max(1.0, float(np.abs(centre).max()))
    if not radius > 1e-9 * scale or not math.isfinite(radius):
        why = "the Gaussians' centres span no volume (all at one point)"
        return Views([], "none", (f"no view derived: {why}",))
    cam = _origin_camera(pts, size)
    if cam is not None:
        note = (
            "camera derived at the origin looking +z: the Gaussians lie in front of it, as a "
            "backbone's output in its camera frame does (not in grid order)"
        )
        return Views([SourceView(cam, None, "origin camera")], "origin", (note,))
    axes = principal_frame(pts[dist <= radius], centre)
    if surrounded(pts, centre, axes):
        f = size / 2  # 90 degrees: six views see every direction
        views = []
        for k, (axis, sign) in enumerate((a, s) for a in range(3) for s in (1, -1)):
            target = centre + sign * radius * axes[:, axis]
            w2c = look_at(centre, target, axes[:, 2])
            views.append(SourceView(Camera(size, size, f, f, size / 2, size / 2, w2c), None,
                                    f"inside view {k + 1}/6"))  # fmt: skip
        note = (
            "6 cameras derived at the Gaussians' centre looking out: Gaussians surround it in "
            "every direction (a room)"
        )
        return Views(views, "inside", (note,))
    cams, distance = orbit_cameras(centre, radius, axes, ORBIT_VIEWS, min(size, ORBIT_SIZE))
    views = [
        SourceView(cam, None, f"orbit view {k + 1}/{ORBIT_VIEWS}") for k, cam in enumerate(cams)
    ]
    note = (
        f"{ORBIT_VIEWS} cameras derived around the Gaussians' centre looking in, at {distance:.3g} "
        f"from it: some directions from the centre meet no Gaussians (an object)"
    )
    return Views(views, "orbit", (note,))
