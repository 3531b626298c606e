"""Render cost of phgs's output beside splat-transform's at the same keep ratio.

For each scene folder: ``phgs compact --keep R`` (defaults) and ``splat-transform -g cpu -d P%``
on the same dense.ply, then both outputs rendered at every target view with the bundled
rasterizer. Prints the work of a render, the same on any machine (the Gaussian-tile pairs
binned and the tile-list entries the pixels reach before their transmittance runs out), the
median wall time of rendering all target views (``--runs`` times, the two sets alternated)
and the paired median of their ratio per run. ``--phgs-args`` adds options to phgs's run.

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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import DEFAULT_CACHE, phgs_cmd, splat_transform, timed  # noqa: E402

from phgs_cli.io.ply import read_gaussians  # noqa: E402
from phgs_cli.io.scene import load_targets  # noqa: E402
from phgs_cli.raster import FAR, NEAR, default_eps2d  # noqa: E402
from phgs_cli.raster.numpy_api import Settings, forward_numpy, gaussian_arrays  # noqa: E402


def composite_work(gs, views, eps2d: float) -> tuple[int, int]:
    """Gaussian-tile pairs and tile-list entries reached, summed over every view's pixels.

    A pixel walks its tile's depth-sorted list until its transmittance runs out, so the list
    entries it reaches (the last one it composited, plus one) measure the compositing work,
    which the pair count alone does not: lower opacities send pixels further down the lists.
    """
    arrays, pairs, entries = gaussian_arrays(gs), 0, 0
    for v in views:
        out = forward_numpy(*arrays, Settings.make(v.camera, gs.sh_degree, eps2d, NEAR, FAR))
        pairs += out["ids"].shape[0]
        entries += int((out["last"].astype(np.int64) + 1).sum())
    return pairs, entries


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", type=Path, nargs="+")
    ap.add_argument("--keep", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="npm install folder")
    ap.add_argument(
        "--phgs-args", default="", help="extra phgs compact options, e.g. '--antialias 0'"
    )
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
        work = {k: composite_work(gs, views, eps2d) for k, gs in sets.items()}  # also compiles
        pairs = {k: w[0] for k, w in work.items()}
        times: dict[str, list[float]] = {k: [] for k in sets}
        for _ in range(args.runs):
            for k, gs in sets.items():
                t = time.perf_counter()
                composite_work(gs, views, eps2d)
                times[k].append(time.perf_counter() - t)
        for k in sets:
            print(
                f"{scene.name} keep {args.keep} {k:>15}: {len(sets[k]):,} Gaussians, "
                f"{pairs[k]:,} tile pairs over {len(views)} views, "
                f"{work[k][1]:,} list entries reached, "
                f"{statistics.median(times[k]):.3f} s to render them (median of {args.runs})"
            )
        # Each run renders both sets back to back: their ratio cancels the machine's drift.
        ratios = [a / b for a, b in zip(times["phgs"], times["splat-transform"], strict=True)]
        print(
            f"{scene.name} keep {args.keep}: phgs / splat-transform "
            f"{statistics.median(ratios):.3f}x render time (paired median of {args.runs}), "
            f"{pairs['phgs'] / pairs['splat-transform']:.4f}x tile pairs"
        )


if __name__ == "__main__":
    main()
