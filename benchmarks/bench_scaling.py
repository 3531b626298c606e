"""How ``phgs compact``'s time grows with the file, in-process: strided subsets of one scene,
or scenes of several sizes.

With one scene, every ``s``-th Gaussian of its dense file (a coarser grid of the same scene,
seen in the same photo) is compacted; with several (``phgs synth --size`` at several view
sizes: a backbone's files as its input photos grow), each whole file with its own photo.
Each set is compacted at ``--keep`` with the defaults through
:func:`phgs_cli.pipeline.compact_gaussians` after a warm-up, ``--runs`` times; prints the
median seconds of the merge, the fit and the whole call, and microseconds per input Gaussian,
for each size, and the largest over the smallest time per Gaussian of each. The fit works on
the source photo at most ``refiner.size`` pixels on its long side: subsets of one scene share
that per-pixel work, so the smallest pay the most per Gaussian; scenes of growing photos
share it only from that size on. ``--out`` writes the table (.md), the figures (.json) and a
plot of the time per Gaussian against N (.png, with matplotlib).

Usage::

    python benchmarks/bench_scaling.py SCENE_DIR --strides 32 16 8 4 2 1 --keep 0.5 --runs 2 \\
        --out benchmarks/results/scaling_flash3d_big
    python benchmarks/bench_scaling.py SCENE_DIR [SCENE_DIR ...] --keep 0.5 --runs 3 \\
        --out benchmarks/results/scaling_flash3d_sizes
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
from pathlib import Path

import numpy as np

from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source
from phgs_cli.options import CompactOptions, ReduceOptions
from phgs_cli.pipeline import compact_gaussians

STAGES = ("merge", "fit", "total")


def measure(scene: Path, strides, keep: float, runs: int) -> list[dict]:
    """Median stage seconds of each strided subset: ``{"n", "merge", "fit", "total"}``."""
    dense = read_gaussians(scene / "dense.ply")
    src = load_source(scene)
    options = _warm_up(dense, src, keep)
    return [_time(dense.subset(np.arange(0, len(dense), s)), src, options, runs) for s in strides]


def measure_scenes(scenes: list[Path], keep: float, runs: int) -> list[dict]:
    """Median stage seconds of each scene's whole file, smallest first."""
    rows = []
    options = None
    for scene in scenes:
        dense = read_gaussians(scene / "dense.ply")
        src = load_source(scene)
        options = options or _warm_up(dense, src, keep)
        rows.append(_time(dense, src, options, runs))
    return sorted(rows, key=lambda r: r["n"])


def _warm_up(dense, src, keep: float) -> CompactOptions:
    """The options, after one compaction of a small subset (numba's caches loaded)."""
    options = CompactOptions(reduce=ReduceOptions(keep=keep))
    compact_gaussians(dense.subset(np.arange(0, len(dense), 64)), src.image, src.camera, options)
    return options


def _time(gs, src, options, runs: int) -> dict:
    got = [
        compact_gaussians(gs, src.image, src.camera, options)[1]["timings_s"] for _ in range(runs)
    ]
    row = {"n": len(gs), **{k: statistics.median(r[k] for r in got) for k in STAGES[:2]}}
    row["total"] = statistics.median(sum(r.values()) for r in got)
    print(f"N = {len(gs):,}: {row['total']:.2f} s", file=sys.stderr, flush=True)
    return row


def table(rows: list[dict]) -> str:
    lines = [
        "| N | merge s | fit s | total s | us per Gaussian (merge / fit / total) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        per = " / ".join(f"{1e6 * r[k] / r['n']:.2f}" for k in STAGES)
        lines.append(
            f"| {r['n']:,} | {r['merge']:.2f} | {r['fit']:.2f} | {r['total']:.2f} | {per} |"
        )
    spread = []
    for k in STAGES:
        per = [r[k] / r["n"] for r in rows]
        spread.append(f"{k} {max(per) / min(per):.2f}x")
    lines += ["", "Largest over smallest time per Gaussian: " + ", ".join(spread) + "."]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], title: str, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no plot", file=sys.stderr)
        return
    n = [r["n"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for k in STAGES:
        ax.plot(n, [1e6 * r[k] / r["n"] for r in rows], marker="o", label=k)
    ax.set_xscale("log")
    ax.set_xlabel("Gaussians in the file")
    ax.set_ylabel("microseconds per Gaussian")
    ax.set_ylim(bottom=0)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path, nargs="+", help="one scene (strided) or several")
    ap.add_argument("--strides", type=int, nargs="+", default=[16, 8, 4, 2, 1])
    ap.add_argument("--keep", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--out", type=Path, help="output prefix (.md, .json, .png)")
    args = ap.parse_args()
    if len(args.scene) == 1:
        rows = measure(args.scene[0], args.strides, args.keep, args.runs)
        name = args.scene[0].name
    else:
        rows = measure_scenes(args.scene, args.keep, args.runs)
        name = f"{len(args.scene)} scenes"
    header = (
        f"{name}, keep {args.keep}, median of {args.runs} in-process runs, {os.cpu_count()} CPUs"
    )
    text = table(rows)
    print(header + "\n\n" + text)
    if args.out:
        command = f"python benchmarks/{Path(__file__).name} {shlex.join(sys.argv[1:])}"
        args.out.with_suffix(".md").write_text(f"# {header}\n\n{text}\nCommand: `{command}`\n")
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
        plot(rows, header, args.out.with_suffix(".png"))


if __name__ == "__main__":
    main()
