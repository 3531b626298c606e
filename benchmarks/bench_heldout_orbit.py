"""phgs (no photo, derived orbit views) beside splat-transform on an object, at held-out cameras.

A trained object file comes without photos or cameras: ``phgs compact FILE --keep R`` derives
six orbit cameras (:func:`phgs_cli.views.derive_views`) and fits the reduced set to the dense
file's renders there. This scores the outputs of both tools at other cameras: ``--views``
cameras on a second golden-angle spiral, turned so that none coincides with a fitted one, at
the same distance and field of view, with the dense file's own renders (2 x 2 samples per
pixel) as targets. PSNR / SSIM without border crop (the object sits on a black background),
wall time of each tool's whole process.

Usage::

    python benchmarks/bench_heldout_orbit.py ../shared/data/3dgs_donut_v3dg/fused.ply \\
        --cache /work/stjs --out benchmarks/results/heldout_orbit_donut
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from phgs_cli.evaluate.metrics import psnr, ssim
from phgs_cli.fit import dense_targets
from phgs_cli.io.camera import Camera
from phgs_cli.io.ply import read_gaussians
from phgs_cli.raster import default_eps2d
from phgs_cli.raster import render_image as render
from phgs_cli.views import derive_views
from phgs_cli.views.derived import orbit_cameras, principal_frame

ST_VERSION = "3.10.2"
# The held-out spiral is turned by this angle from the fitted one, so no camera coincides.
TURN = 0.5


def heldout_cameras(means: np.ndarray, n: int, size: int) -> list[Camera]:
    """``n`` cameras on a golden-angle spiral around the set, turned by ``TURN`` from the
    derived orbit's, at its distance and field of view."""
    pts = means.astype(np.float64)
    centre = np.median(pts, axis=0)
    dist = np.linalg.norm(pts - centre, axis=1)
    radius = float(np.percentile(dist, 95))
    axes = principal_frame(pts[dist <= radius], centre)
    # Away from the poles (spread 0.9), where an orbit rarely looks.
    return orbit_cameras(centre, radius, axes, n, size, turn=TURN, spread=0.9)[0]


def timed(cmd: list[str]) -> float:
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed:\n{res.stderr[-2000:]}")
    return time.perf_counter() - t


def score(gs, cams, targets, eps2d) -> dict:
    pairs = [(np.clip(render(gs, c, eps2d), 0, 1), t) for c, t in zip(cams, targets, strict=True)]
    return {
        "n": len(gs),
        "psnr": float(np.mean([psnr(r, t, crop=0.0) for r, t in pairs])),
        "ssim": float(np.mean([ssim(r, t, crop=0.0) for r, t in pairs])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ply", type=Path)
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    ap.add_argument("--views", type=int, default=16, help="held-out cameras")
    ap.add_argument("--size", type=int, default=512, help="held-out image side (pixels)")
    ap.add_argument("--cache", type=Path, required=True, help="splat-transform's npm folder")
    ap.add_argument("--out", type=Path, required=True, help="output prefix (.json, .md)")
    args = ap.parse_args()
    dense = read_gaussians(args.ply)
    eps2d = default_eps2d(dense)
    fitted = derive_views(dense.means)
    cams = heldout_cameras(dense.means, args.views, args.size)
    targets = dense_targets(dense, cams, eps2d, 2)
    cli = args.cache / "node_modules" / "@playcanvas" / "splat-transform" / "bin" / "cli.mjs"
    st = ["node", str(cli)]
    nearest = min(
        float(np.linalg.norm(h.world_to_camera[:3, 3] - v.camera.world_to_camera[:3, 3]))
        for h in cams
        for v in fitted
    )
    results = {
        "input": str(args.ply),
        "gaussians": len(dense),
        "eps2d": eps2d,
        "fit_views": fitted.source,
        "fit_view_notes": list(fitted.notes),
        "heldout_views": args.views,
        "size": args.size,
        "nearest_heldout_to_fitted_camera": nearest,
        "dense": score(dense, cams, targets, eps2d),
        "rows": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for r in args.ratios:
            out = Path(tmp) / "phgs.ply"
            cmd = [sys.executable, "-m", "phgs_cli", "compact", str(args.ply), "--keep", str(r)]
            wall = timed([*cmd, "-o", str(out), "--quiet", "--force"])
            row = {"phgs": {**score(read_gaussians(out), cams, targets, eps2d), "wall_s": wall}}
            out = Path(tmp) / "st.ply"
            pct = f"{round(r * 100, 4):g}%"
            wall = timed([*st, "-g", "cpu", "-q", "-w", str(args.ply), "-d", pct, str(out)])
            row["splat-transform"] = {
                **score(read_gaussians(out), cams, targets, eps2d),
                "wall_s": wall,
            }
            results["rows"][str(r)] = row
            print(f"r = {r}: {json.dumps(row)}", file=sys.stderr, flush=True)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    lines = [
        f"# Held-out orbit views: {args.ply.name} ({len(dense):,} Gaussians)",
        "",
        f"phgs compact with no photo and no camera ({fitted.source} views derived) beside "
        f"splat-transform {ST_VERSION} (`-g cpu -d P%`), scored at {args.views} other orbit "
        f"cameras ({args.size} px, PSNR / SSIM against the dense file's render, no crop). "
        f"Dense vs its supersampled render: {results['dense']['psnr']:.2f} dB.",
        "",
        "| keep | tool | PSNR | SSIM | wall s |",
        "|---|---|---|---|---|",
    ]
    for r, row in results["rows"].items():
        for tool, v in row.items():
            lines.append(
                f"| {r} | {tool} | {v['psnr']:.2f} | {v['ssim']:.4f} | {v['wall_s']:.1f} |"
            )
    cmd = "python benchmarks/bench_heldout_orbit.py " + shlex.join(sys.argv[1:])
    lines += ["", f"Command: `{cmd}`"]
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
