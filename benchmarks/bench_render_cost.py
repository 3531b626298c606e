"""Render cost of phgs's output beside splat-transform's at the same keep ratio.

For each scene folder: ``phgs compact --keep R`` (defaults) and ``splat-transform -g cpu -d P%``
on the same dense.ply, then both outputs rendered at every target view with the bundled
rasterizer. Prints the work of a render, the same on any machine (the Gaussian-tile pairs
binned; the tile-list entries the compositing kernel walks, which stops a tile only once all
of its pixels have run out of transmittance, and the 16-pixel rows it evaluates for them;
the entries each pixel reaches on its own, the work of a renderer that stops pixels one by
one; the fragments a sorted-quad viewer shades, as web and headset viewers draw splats: every
visible splat's ellipse out to alpha 1/255, occluded or not), the
median wall time of rendering all target views (``--runs`` times, the two sets alternated)
and the paired median of their ratio per run. ``--phgs-args`` adds options to phgs's run;
``--score`` also prints each set's target-view PSNR, so that a trade of quality for render
work reads in one run.

Usage::

    python benchmarks/bench_render_cost.py SCENE_DIR [...] --keep 0.5 --cache /work/st
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import DEFAULT_CACHE, phgs_cmd, score, splat_transform, timed  # noqa: E402

from phgs_cli.io.ply import read_gaussians  # noqa: E402
from phgs_cli.io.scene import load_source, load_targets  # noqa: E402
from phgs_cli.raster import (  # noqa: E402
    FAR,
    NEAR,
    consts,  # noqa: E402
    default_eps2d,
)
from phgs_cli.raster.forward import (  # noqa: E402
    GATHER,
    live_rows,
    pixel_alpha,
    tile_box,
    tile_rows,
)
from phgs_cli.raster.numpy_api import Settings, forward_numpy, gaussian_arrays  # noqa: E402
from phgs_cli.raster.project import CA, CB, CC, EY, MX, MY, OP  # noqa: E402


def quad_fragments(proj: np.ndarray) -> float:
    """Pixels a viewer that alpha-blends every splat shades: each visible splat's ellipse
    ``sigma <= log(255 o)``, of area ``2 pi log(255 o) / sqrt(det conic)``, summed (off-screen
    parts included).

    Args:
        proj: [M, 16] packed projection rows of the visible splats.
    """
    # Only these columns: the row's padding is never written.
    ca, cb, cc, op = proj[:, [CA, CB, CC, OP]].astype(np.float64).T
    det = ca * cc - cb**2
    return float(np.sum(2 * np.pi * np.log(op / consts.ALPHA_MIN) / np.sqrt(det)))


@njit(cache=True)
def kernel_work(proj, offsets, ids, width, height) -> tuple[int, int]:
    """Tile-list entries and 16-pixel rows that ``raster_forward`` evaluates, by its rules.

    The kernel walks a tile's list until every pixel of the tile has stopped and evaluates
    the rows of the tile a Gaussian's ellipse reaches, less those above the first and below
    the last row still running (both checked before each batch of ``GATHER`` entries); this
    replays that walk with the kernel's own per-pixel test (scalar, so slow, but exact).
    """
    tiles_x = (width + consts.TILE - 1) // consts.TILE
    tp = np.empty(consts.TILE * consts.TILE, np.float32)
    entries = rows = 0
    for t in range(offsets.shape[0] - 1):
        x0, y0, tw, th = tile_box(t, tiles_x, width, height)
        for p in range(tp.shape[0]):
            tp[p] = 1.0 if (p % consts.TILE < tw and p // consts.TILE < th) else -1.0
        start = offsets[t]
        lo, hi = 0, consts.TILE - 1
        for k in range(start, offsets[t + 1]):
            if (k - start) % GATHER == 0 and k > start:
                lo, hi = live_rows(tp)
                if hi < lo:
                    break
            entries += 1
            g = ids[k]
            r0, r1 = tile_rows(np.float64(proj[g, MY]), np.float64(proj[g, EY]), y0, th)
            r0, r1 = max(r0, lo), min(r1, hi)
            if r1 < r0:
                continue
            rows += r1 - r0 + 1
            for p in range(r0 * consts.TILE, (r1 + 1) * consts.TILE):
                if tp[p] <= 0:
                    continue
                x = np.float32(x0 + p % consts.TILE) + np.float32(0.5)
                y = np.float32(y0 + p // consts.TILE) + np.float32(0.5)
                _, _, sigma, _, _, alpha = pixel_alpha(
                    x, y, proj[g, MX], proj[g, MY], proj[g, CA], proj[g, CB], proj[g, CC],
                    proj[g, OP],
                )  # fmt: skip
                if sigma < 0 or alpha < consts.ALPHA_MIN:
                    continue
                nt = tp[p] * (np.float32(1.0) - alpha)
                tp[p] = nt if nt > consts.T_MIN else -1.0
    return entries, rows


def render_views(gs, views, eps2d: float) -> list[dict]:
    """The forward pass at every view (what the timing measures)."""
    arrays = gaussian_arrays(gs)
    return [
        forward_numpy(*arrays, Settings.make(v.camera, gs.sh_degree, eps2d, NEAR, FAR))
        for v in views
    ]


def composite_work(outs: list[dict]) -> dict[str, int]:
    """The work of the renders ``outs``, summed over the views (module doc).

    A pixel's own reach is the last entry it composited, plus one: lower opacities send a
    pixel further down its list. The kernel stops a tile only at its slowest pixel, so its
    walk is what its time follows.
    """
    work = {"pairs": 0, "walked": 0, "rows": 0, "reached": 0, "fragments": 0.0}
    for out in outs:
        h, w = out["trans"].shape
        walked, rows = kernel_work(out["proj"], out["offsets"], out["ids"], w, h)
        work["pairs"] += out["ids"].shape[0]
        work["walked"] += walked
        work["rows"] += rows
        work["reached"] += int((out["last"].astype(np.int64) + 1).sum())
        work["fragments"] += quad_fragments(out["proj"])
    return work


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", type=Path, nargs="+")
    ap.add_argument("--keep", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="npm install folder")
    ap.add_argument(
        "--phgs-args", default="", help="extra phgs compact options, e.g. '--antialias 0'"
    )
    ap.add_argument("--score", action="store_true", help="also print target-view PSNR")
    args = ap.parse_args()
    st = splat_transform(args.cache)
    for scene in args.scenes:
        with tempfile.TemporaryDirectory() as tmp:
            timed(phgs_cmd(scene, args.keep, Path(tmp) / "p.ply", shlex.split(args.phgs_args)))
            pct = f"{round(args.keep * 100, 4):g}%"
            dense = str(scene / "dense.ply")
            timed([*st, "-g", "cpu", "-q", "-w", dense, "-d", pct, f"{tmp}/s.ply"])
            sets = {"phgs": read_gaussians(Path(tmp) / "p.ply")}
            sets["splat-transform"] = read_gaussians(Path(tmp) / "s.ply")
        views = load_targets(scene)
        eps2d = default_eps2d(read_gaussians(scene / "dense.ply"))  # one filter for both
        # The first render also compiles.
        work = {k: composite_work(render_views(gs, views, eps2d)) for k, gs in sets.items()}
        times: dict[str, list[float]] = {k: [] for k in sets}
        for _ in range(args.runs):
            for k, gs in sets.items():
                t = time.perf_counter()
                render_views(gs, views, eps2d)
                times[k].append(time.perf_counter() - t)
        psnr = {}
        if args.score:
            src = load_source(scene)
            psnr = {k: score(gs, views, src, eps2d)["psnr"] for k, gs in sets.items()}
        for k in sets:
            w = work[k]
            print(
                f"{scene.name} keep {args.keep} {k:>15}: {len(sets[k]):,} Gaussians, "
                f"{w['pairs']:,} tile pairs over {len(views)} views, the kernel walks "
                f"{w['walked']:,} entries and {w['rows']:,} rows, pixels reach "
                f"{w['reached']:,} entries, a quad viewer shades {w['fragments']:,.0f} "
                "fragments, "
                f"{statistics.median(times[k]):.3f} s to render them (median of {args.runs})"
                + (f", target-view PSNR {psnr[k]:.4f} dB" if k in psnr else "")
            )
        # Each run renders both sets back to back: their ratio cancels the machine's drift.
        ratios = [a / b for a, b in zip(times["phgs"], times["splat-transform"], strict=True)]
        rel = {m: work["phgs"][m] / work["splat-transform"][m] for m in work["phgs"]}
        print(
            f"{scene.name} keep {args.keep}: phgs / splat-transform "
            f"{statistics.median(ratios):.3f}x render time (paired median of {args.runs}), "
            f"{rel['pairs']:.4f}x tile pairs, {rel['walked']:.4f}x entries and "
            f"{rel['rows']:.4f}x rows walked, {rel['fragments']:.4f}x quad fragments"
        )


if __name__ == "__main__":
    main()
