"""How ``phgs compact``'s time grows with the file: strided subsets of one scene, in-process.

Every ``s``-th Gaussian of the scene's dense file (a coarser grid of the same scene) is
compacted at ``--keep`` with the defaults through :func:`phgs_cli.pipeline.compact_gaussians`
after a warm-up, ``--runs`` times; prints the median seconds of the merge, the fit and the
whole call, and microseconds per input Gaussian, for each size. The fit works on the source
image at its fixed size, so its per-pixel work does not grow with the file.

Usage::

    python benchmarks/bench_scaling.py SCENE_DIR --strides 16 8 4 2 1 --keep 0.5 --runs 2
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

import numpy as np

from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source
from phgs_cli.options import CompactOptions, ReduceOptions
from phgs_cli.pipeline import compact_gaussians


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--strides", type=int, nargs="+", default=[16, 8, 4, 2, 1])
    ap.add_argument("--keep", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=2)
    args = ap.parse_args()
    dense = read_gaussians(args.scene / "dense.ply")
    src = load_source(args.scene)
    options = CompactOptions(reduce=ReduceOptions(keep=args.keep))
    compact_gaussians(dense.subset(np.arange(0, len(dense), 64)), src.image, src.camera, options)
    print(f"{args.scene}, keep {args.keep}, median of {args.runs}, {os.cpu_count()} CPUs")
    print("| N | merge s | fit s | total s | us per Gaussian (merge / fit / total) |")
    print("|---|---|---|---|---|")
    for s in args.strides:
        gs = dense.subset(np.arange(0, len(dense), s))
        rows = [
            compact_gaussians(gs, src.image, src.camera, options)[1]["timings_s"]
            for _ in range(args.runs)
        ]
        med = {k: statistics.median(r[k] for r in rows) for k in ("merge", "fit")}
        med["total"] = statistics.median(sum(r.values()) for r in rows)
        per = " / ".join(f"{1e6 * med[k] / len(gs):.2f}" for k in ("merge", "fit", "total"))
        print(
            f"| {len(gs):,} | {med['merge']:.2f} | {med['fit']:.2f} | {med['total']:.2f} | {per} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
