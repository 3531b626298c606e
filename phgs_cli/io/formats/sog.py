"""PlayCanvas SOG (version 2): WebP planes and codebooks in a zip.

Layout (splat-transform 3.10.2's ``write-sog`` / ``read-sog``). The Gaussians are stored in
Morton order, one texel each, in ``W x H`` RGBA lossless WebP images (``W = ceil(sqrt N / 4) *
4``, ``H = ceil(N / W / 4) * 4``):

- ``means_l.webp`` / ``means_u.webp``: low / high bytes of 16 bits per axis of
  ``sign(x) * log(|x| + 1)`` between ``meta.means.mins`` and ``maxs``;
- ``quats.webp``: smallest three of the w-first quaternion, ``255 * (q * sqrt2 * 0.5 + 0.5)``,
  alpha ``252 + index of the largest component``;
- ``scales.webp``: per axis an index into ``meta.scales.codebook`` (256 log-scales);
- ``sh0.webp``: per channel an index into ``meta.sh0.codebook`` (256 ``f_dc`` values), alpha
  ``sigmoid(opacity) * 255``;
- with SH, ``shN_labels.webp`` (16-bit palette index in R, G) and ``shN_centroids.webp``
  (``64 * K`` texels a row, palette entry ``i`` at row ``i // 64``, columns
  ``(i % 64) * K + j`` for coefficient ``j``, RGB indices into ``meta.shN.codebook``).

``meta.json`` holds the codebooks, the count and the file names. The codebooks here are
density-weighted 1-D k-means (:func:`codebook_1d`), the SH palette
k-means (two-level, see :func:`kmeans`) with a bounded number of iterations, both seeded, so a
file is reproducible.
"""

from __future__ import annotations

import io
import json
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numba
import numpy as np

from phgs_cli.errors import FormatError
from phgs_cli.gaussians import SH_REST_COUNTS, GaussianSet, sigmoid
from phgs_cli.io.atomic import atomic_output
from phgs_cli.io.formats.packing import (
    from_smallest_three,
    logit,
    smallest_three,
    write_order,
)
from phgs_cli.parallel import for_ranges

SH_ITERATIONS = 10
CODEBOOK_ITERATIONS = 30
QUANTISATION = {
    "means": "16 bits of sign(x) log(|x| + 1) over the scene's range per axis",
    "log_scales": "256-entry codebook (weighted 1-D k-means over all three axes)",
    "sh_dc": "256-entry codebook (weighted 1-D k-means over the three channels)",
    "opacity": "8 bits after the sigmoid",
    "quats": "smallest three, 8 bits each over [-1/sqrt2, 1/sqrt2]",
    "sh_rest": "palette of up to 65,536 k-means centroids, each an 8-bit codebook index",
}
SQRT2 = np.float32(np.sqrt(2.0))


def texture_size(n: int) -> tuple[int, int]:
    width = int(np.ceil(np.sqrt(n) / 4) * 4)
    return width, int(np.ceil(n / width / 4) * 4)


def palette_size(n: int) -> int:
    """splat-transform's SH palette size for ``n`` Gaussians, at most ``n``."""
    size = min(64, 2 ** int(np.floor(np.log2(max(n / 1024, 1))))) * 1024
    return int(min(size, n))


def codebook_1d(
    values: np.ndarray, k: int = 256, alpha: float = 0.25, iterations: int = CODEBOOK_ITERATIONS
):
    """A ``k``-entry codebook for ``values`` and their labels.

    Weighted Lloyd's algorithm on a fine histogram (``2^14`` bins, each at its values' mean),
    a bin weighing ``count ** alpha``: ``alpha = 1`` minimises the squared error, smaller
    values give sparse tails more entries and the dense middle fewer, so the label images
    compress better (splat-transform weighs its codebook so too, with 0.5); the default's
    size and PSNR beside alpha 1 and splat-transform are in ``docs/formats.md``.
    Cluster bounds are binary searches and means differences of prefix sums, O(k log B) a
    step.

    Returns:
        (codebook [k] float32 ascending, labels with ``values``' shape, uint8).
    """
    flat = values.astype(np.float32).reshape(-1)
    v = flat[np.isfinite(flat)]
    if v.size == 0:
        return np.zeros(k, np.float32), np.zeros(values.shape, np.uint8)
    lo, hi = float(v.min()), float(v.max())
    bins = 1 << 14
    if hi > lo:
        idx = np.minimum(((v - lo) / (hi - lo) * bins).astype(np.int64), bins - 1)
        count = np.bincount(idx, minlength=bins)
        total = np.bincount(idx, weights=v, minlength=bins)
        filled = count > 0
        x = total[filled] / count[filled]
        w = count[filled].astype(np.float64) ** alpha
    else:
        x, w = np.array([lo]), np.array([1.0])
    pw = np.concatenate([[0.0], np.cumsum(w)])
    pwx = np.concatenate([[0.0], np.cumsum(w * x)])
    # Start from equal shares of the weight.
    starts = np.searchsorted(pw[1:], (np.arange(k) + 0.5) / k * pw[-1])
    centres = np.unique(x[np.minimum(starts, len(x) - 1)])
    for _ in range(iterations):
        cuts = np.searchsorted(x, (centres[1:] + centres[:-1]) / 2)
        a = np.concatenate([[0], cuts])
        b = np.concatenate([cuts, [len(x)]])
        full = b > a
        new = centres.copy()
        new[full] = (pwx[b[full]] - pwx[a[full]]) / (pw[b[full]] - pw[a[full]])
        new = np.unique(new)
        done = new.size == centres.size and np.allclose(new, centres, rtol=0, atol=1e-9)
        centres = new
        if done:
            break
    book = np.full(k, centres[-1], np.float32)
    book[: centres.size] = centres
    mids = (book[1:] + book[:-1]) / 2
    labels = np.searchsorted(mids, np.nan_to_num(flat, nan=0.0), side="right")
    return book, np.minimum(labels, k - 1).astype(np.uint8).reshape(values.shape)


def _assign(points, centroids, labels):
    """labels[i] = index of the nearest centroid to points[i] (squared Euclidean)."""
    for_ranges(_assign_range, len(points), points, centroids, labels)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _assign_range(lo, hi, points, centroids, labels):
    k, d = centroids.shape
    for i in range(lo, hi):
        best, best_j = np.inf, 0
        for j in range(k):
            dist = 0.0
            for a in range(d):
                diff = points[i, a] - centroids[j, a]
                dist += diff * diff
            if dist < best:
                best, best_j = dist, j
        labels[i] = best_j


@numba.njit(cache=True, nogil=True)
def _update(points, labels, centroids):
    """Move each centroid to the mean of its points; returns the [k] counts."""
    k, d = centroids.shape
    sums = np.zeros((k, d))
    counts = np.zeros(k, np.int64)
    for i in range(len(points)):
        c = labels[i]
        counts[c] += 1
        for a in range(d):
            sums[c, a] += points[i, a]
    for c in range(k):
        if counts[c]:
            for a in range(d):
                centroids[c, a] = sums[c, a] / counts[c]
    return counts


def _lloyd(points: np.ndarray, k: int, iterations: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Plain k-means of [N, D] ``points`` into ``k <= N`` centroids; empty ones reseeded."""
    n = len(points)
    centroids = points[rng.choice(n, size=k, replace=False)].copy()
    labels = np.empty(n, np.int64)
    _assign(points, centroids, labels)
    for _ in range(iterations):
        counts = _update(points, labels, centroids)
        empty = counts == 0
        if empty.any():
            centroids[empty] = points[rng.choice(n, size=int(empty.sum()), replace=False)]
        _assign(points, centroids, labels)
    return centroids, labels


def kmeans(points: np.ndarray, k: int, iterations: int = SH_ITERATIONS, seed: int = 0):
    """k-means of [N, D] ``points`` into ``k`` centroids, as a two-level tree.

    A flat k-means with SOG's palette (up to 65,536 entries) costs N * k * D per iteration
    (minutes on a CPU for a Flash3D file); here ``sqrt k`` coarse clusters are found first
    and each is split into its share of the ``k`` entries by its own k-means, which costs
    about ``N * 2 sqrt(k) * D`` per iteration.

    Returns:
        ([k, D] float32 centroids, [N] int64 labels).
    """
    rng = np.random.default_rng(seed)
    pts = np.ascontiguousarray(points, dtype=np.float32)
    n = len(pts)
    k = min(k, n)
    coarse_k = max(1, min(k, int(np.sqrt(k))))
    _, coarse = _lloyd(pts, coarse_k, iterations, rng)
    members = np.bincount(coarse, minlength=coarse_k)
    # Each coarse cluster's share of the k entries, by largest remainder, at most its size.
    share = members / n * k
    alloc = np.minimum(np.floor(share).astype(np.int64), members)
    for c in np.argsort(-(share - alloc)):
        if alloc.sum() >= k:
            break
        if alloc[c] < members[c]:
            alloc[c] += 1
    while alloc.sum() < k:  # rare: fill wherever points remain
        c = int(np.argmax(members - alloc))
        alloc[c] += 1
    centroids = np.zeros((k, pts.shape[1]), np.float32)
    labels = np.empty(n, np.int64)
    order = np.argsort(coarse, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(members)])
    offset = 0
    for c in range(coarse_k):
        idx = order[bounds[c] : bounds[c + 1]]
        if alloc[c] == 0:
            continue
        cen, lab = _lloyd(pts[idx], int(alloc[c]), iterations, rng)
        centroids[offset : offset + alloc[c]] = cen
        labels[idx] = lab + offset
        offset += int(alloc[c])
    return centroids, labels


def _log_transform(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


def _webp(rgba: np.ndarray) -> bytes:
    import cv2

    # OpenCV's channel order is BGRA; PRESERVE_COLOR keeps RGB under alpha 0 (sh0's colour of
    # fully transparent Gaussians) that plain lossless WebP would discard.
    ok, buf = cv2.imencode(
        ".webp",
        rgba[..., [2, 1, 0, 3]],
        [cv2.IMWRITE_WEBP_LOSSLESS_MODE, cv2.IMWRITE_WEBP_LOSSLESS_PRESERVE_COLOR],
    )
    if not ok:
        raise RuntimeError("OpenCV could not encode a lossless WebP image")
    return buf.tobytes()


def _plane(n: int, width: int, height: int, channels: list[np.ndarray], alpha=255) -> np.ndarray:
    img = np.zeros((height * width, 4), np.uint8)
    for c, v in enumerate(channels):
        img[:n, c] = v
    img[:n, 3] = alpha
    if not np.isscalar(alpha):
        img[n:, 3] = 255
    else:
        img[n:, 3] = alpha
    return img.reshape(height, width, 4)


def encode(gs: GaussianSet, iterations: int = SH_ITERATIONS) -> bytes:
    """The whole ``.sog`` (zip) for ``gs``, Gaussians in Morton order."""
    order = write_order(gs)
    n = len(gs)
    width, height = texture_size(n)
    means = _log_transform(gs.means[order].astype(np.float64))
    mins, maxs = means.min(axis=0), means.max(axis=0)
    span = np.where(maxs > mins, maxs - mins, 1.0)
    m16 = np.clip(np.rint((means - mins) / span * 65535), 0, 65535).astype(np.uint16)
    images = {
        "means_l.webp": _plane(n, width, height, [m16[:, a] & 0xFF for a in range(3)]),
        "means_u.webp": _plane(n, width, height, [m16[:, a] >> 8 for a in range(3)]),
    }
    largest, rest = smallest_three(gs.quats[order])
    rest *= SQRT2
    qb = np.clip(np.rint(255 * (rest * 0.5 + 0.5)), 0, 255).astype(np.uint8)
    images["quats.webp"] = _plane(
        n, width, height, [qb[:, 0], qb[:, 1], qb[:, 2]], (252 + largest).astype(np.uint8)
    )
    scale_book, scale_labels = codebook_1d(gs.log_scales[order])
    images["scales.webp"] = _plane(n, width, height, [scale_labels[:, a] for a in range(3)])
    dc_book, dc_labels = codebook_1d(gs.sh_dc[order])
    alpha = np.clip(np.rint(sigmoid(gs.opacity_logits[order].astype(np.float32)) * 255), 0, 255)
    images["sh0.webp"] = _plane(
        n, width, height, [dc_labels[:, a] for a in range(3)], alpha.astype(np.uint8)
    )
    meta = {
        "version": 2,
        "asset": {"generator": "phgs"},
        "count": n,
        "means": {"mins": mins.tolist(), "maxs": maxs.tolist(),
                  "files": ["means_l.webp", "means_u.webp"]},
        "scales": {"codebook": scale_book.tolist(), "files": ["scales.webp"]},
        "quats": {"files": ["quats.webp"]},
        "sh0": {"codebook": dc_book.tolist(), "files": ["sh0.webp"]},
    }  # fmt: skip
    k = gs.sh_rest.shape[1]
    if k:
        # Palette vectors channel-major, as splat-transform clusters them.
        sh = gs.sh_rest[order].astype(np.float32).transpose(0, 2, 1).reshape(n, 3 * k)
        count = palette_size(n)
        centroids, labels = kmeans(sh, count, iterations)
        book, cb = codebook_1d(centroids)  # [count, 3K] indices
        rows_c = -(-count // 64)
        cen = np.zeros((rows_c * 64 * k, 4), np.uint8)
        per = cb.reshape(count, 3, k).transpose(0, 2, 1).reshape(count * k, 3)
        cen[: count * k, :3] = per
        cen[:, 3] = 255
        images["shN_centroids.webp"] = cen.reshape(rows_c, 64 * k, 4)
        images["shN_labels.webp"] = _plane(
            n, width, height, [labels & 0xFF, (labels >> 8) & 0xFF, np.zeros(n, np.uint8)]
        )
        meta["shN"] = {"count": count, "bands": gs.sh_degree, "codebook": book.tolist(),
                       "files": ["shN_centroids.webp", "shN_labels.webp"]}  # fmt: skip
    with ThreadPoolExecutor(max_workers=4) as pool:  # cv2 encodes without the GIL
        encoded = dict(zip(images, pool.map(_webp, images.values()), strict=True))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, data in encoded.items():
            zf.writestr(zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0)), data)
        zf.writestr(zipfile.ZipInfo("meta.json", (1980, 1, 1, 0, 0, 0)), json.dumps(meta))
    return out.getvalue()


def write(gs: GaussianSet, path: str | Path, iterations: int = SH_ITERATIONS) -> int:
    """Write ``gs`` to ``path`` atomically; returns the bytes written."""
    data = encode(gs, iterations)
    with atomic_output(path) as fh:
        fh.write(data)
    return len(data)


def _image(zf: zipfile.ZipFile, name: str, path) -> np.ndarray:
    import cv2

    try:
        raw = zf.read(name)
    except KeyError:
        raise FormatError(f"SOG archive lacks {name}", path) from None
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 3:
        raise FormatError(f"SOG image {name} is not a readable WebP image", path)
    if img.shape[2] == 3:
        img = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], axis=2)
    return img[..., [2, 1, 0, 3]].reshape(-1, 4)  # BGRA -> RGBA texels


def read(path: str | Path) -> GaussianSet:
    """Read a bundled ``.sog`` file (SOG version 2).

    Raises:
        FormatError: not a zip, no or a bad ``meta.json``, or images too small.
    """
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise FormatError(f"not a SOG file (not a zip archive: {exc})", path) from None
    with zf:
        try:
            meta = json.loads(zf.read("meta.json"))
        except KeyError:
            raise FormatError("SOG archive has no meta.json", path) from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FormatError(f"SOG meta.json is not valid JSON: {exc}", path) from None
        try:
            return _decode(zf, meta, path)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise FormatError(f"SOG meta.json is malformed ({exc!r})", path) from None


def _decode(zf: zipfile.ZipFile, meta: dict, path) -> GaussianSet:
    if meta.get("version") != 2:
        raise FormatError(f"SOG version {meta.get('version')} is not supported (2 is)", path)
    n = int(meta["count"])
    if n <= 0:
        raise FormatError("the file holds zero Gaussians", path)
    planes = {}
    for key, files in (("means", 2), ("quats", 1), ("scales", 1), ("sh0", 1)):
        for i in range(files):
            name = meta[key]["files"][i]
            img = _image(zf, name, path)
            if len(img) < n:
                raise FormatError(f"SOG image {name} has {len(img)} texels for {n} Gaussians", path)
            planes[(key, i)] = img[:n]
    lo, hi = planes[("means", 0)], planes[("means", 1)]
    m16 = lo[:, :3].astype(np.float64) + 256.0 * hi[:, :3]
    mins, maxs = np.asarray(meta["means"]["mins"], float), np.asarray(meta["means"]["maxs"], float)
    t = mins + (maxs - mins) * (m16 / 65535.0)
    means = (np.sign(t) * np.expm1(np.abs(t))).astype(np.float32)
    qt = planes[("quats", 0)]
    tag = qt[:, 3].astype(np.int64)
    valid = (tag >= 252) & (tag <= 255)
    rest = ((qt[:, :3].astype(np.float32) / 255.0) * 2 - 1) / SQRT2
    quats = from_smallest_three(np.where(valid, tag - 252, 0), rest)
    quats[~valid] = [1, 0, 0, 0]
    scale_book = np.asarray(meta["scales"]["codebook"], np.float32)
    dc_book = np.asarray(meta["sh0"]["codebook"], np.float32)
    sc, s0 = planes[("scales", 0)], planes[("sh0", 0)]
    sh_rest = np.zeros((n, 0, 3), np.float32)
    shn = meta.get("shN")
    if shn and SH_REST_COUNTS.get(int(shn["bands"]), 0):
        k = SH_REST_COUNTS[int(shn["bands"])]
        book = np.asarray(shn["codebook"], np.float32)
        cen = _image(zf, shn["files"][0], path)
        lab = _image(zf, shn["files"][1], path)[:n]
        count = int(shn["count"])
        if len(cen) < count * k:
            raise FormatError("SOG shN centroids image is too small for its palette", path)
        palette = book[cen[: count * k, :3]].reshape(count, k, 3)  # [count, K, RGB]
        label = lab[:, 0].astype(np.int64) | (lab[:, 1].astype(np.int64) << 8)
        ok = label < count
        sh_rest = np.where(ok[:, None, None], palette[np.minimum(label, count - 1)], 0.0)
        sh_rest = sh_rest.astype(np.float32)
    return GaussianSet(
        means=means,
        quats=quats,
        log_scales=scale_book[sc[:, :3]],
        opacity_logits=logit(s0[:, 3].astype(np.float32) / 255.0),
        sh_dc=dc_book[s0[:, :3]],
        sh_rest=sh_rest,
    )
