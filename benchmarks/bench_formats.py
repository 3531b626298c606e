"""Write/read time, size and round-trip quality of each compressed format, phgs beside
splat-transform, on the same scene in the same run.

For each scene folder (``phgs synth`` layout: ``dense.ply`` and ``targets/``) and each format
(.compressed.ply, .spz, .sog, .splat): phgs's write and read time (median of ``--runs``, after
one warm-up that compiles the numba kernels), the file's size and bytes per Gaussian, and
the PSNR at the target views of the file read back; beside them splat-transform's time for
the same conversion (``dense.ply -> X``, a whole process: node start-up and reading the
.ply included, median of ``--st-runs``), its file's size and that file's PSNR read by phgs.
splat-transform writes no .splat. The dense file's PSNR is the reference.

Usage:
    python -m phgs_cli synth DIR --preset sharp --scenes 1 --split test
    PYTHONPATH=. python benchmarks/bench_formats.py DIR/test_20000 [...] \
        --out benchmarks/results/formats
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from phgs_cli.evaluate import evaluate_gaussians
from phgs_cli.io.formats import format_for_output, read_any, write_any
from phgs_cli.io.scene import load_targets
from phgs_cli.raster import default_eps2d

FORMATS = ["compressed.ply", "spz", "sog", "splat"]
ST_WRITES = {"compressed.ply", "spz", "sog"}
DEFAULT_ST = "/work/st/node_modules/@playcanvas/splat-transform/bin/cli.mjs"


def timed(fn, runs: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(runs):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def psnr_of(gs, views, eps2d: float) -> float:
    # One dilation for every file: a decoded file without its sidecar reads as INRIA layout,
    # whose default (0.3) differs from SHARP's (0).
    return evaluate_gaussians(gs, views, eps2d=eps2d, with_lpips=False)["psnr"]


def bench_scene(scene: Path, args, tmp: Path) -> dict:
    dense = read_any(scene / "dense.ply")
    views = load_targets(scene)
    eps2d = default_eps2d(dense)
    n = len(dense)
    rows = []
    out = {
        "scene": str(scene),
        "gaussians": n,
        "sh_degree": dense.sh_degree,
        "float32_bytes": dense.float32_bytes(),
        "eps2d": eps2d,
        "load_average_start": os.getloadavg()[0],
        "dense_psnr": psnr_of(dense, views, eps2d),
        "rows": rows,
    }
    for name in FORMATS:
        fmt = format_for_output(f"x.{name}")
        path = tmp / f"phgs.{name}"
        write_any(dense, path, fmt)  # warm-up: numba kernels load from their cache
        t_write, size = timed(lambda p=path, f=fmt: write_any(dense, p, f), args.runs)
        t_read, back = timed(lambda p=path: read_any(p), args.runs)
        row = {
            "format": name,
            "phgs_write_s": t_write,
            "phgs_read_s": t_read,
            "phgs_bytes": size,
            "phgs_bytes_per_gaussian": size / n,
            "phgs_psnr": psnr_of(back, views, eps2d),
        }
        st_path = tmp / f"st.{name}"
        if args.st and name in ST_WRITES and name in args.st_formats:
            cmd = ["node", args.st, "-q", "-w", "-g", "cpu", str(scene / "dense.ply"), str(st_path)]
            t_st, _ = timed(lambda c=cmd: subprocess.run(c, check=True, capture_output=True),
                            args.st_runs)  # fmt: skip
            st_size = st_path.stat().st_size
            row.update(
                st_write_s=t_st,
                st_bytes=st_size,
                st_bytes_per_gaussian=st_size / n,
                st_psnr=psnr_of(read_any(st_path), views, eps2d),
            )
        rows.append(row)
        print(json.dumps(row), flush=True)
    return out


def markdown(results: list[dict], args) -> str:
    lines = [
        "# Formats: phgs vs splat-transform 3.10.2",
        "",
        f"`python benchmarks/bench_formats.py ... --runs {args.runs} --st-runs {args.st_runs}` "
        f"on {os.cpu_count()} CPU cores. phgs times: median in-process write / read; "
        "splat-transform: median whole process `dense.ply -> X` with `-g cpu` (node start-up and "
        "reading the .ply included). PSNR: mean over the target views of the file read back.",
        "",
    ]
    for r in results:
        lines += [
            f"## {r['scene']}: {r['gaussians']:,} Gaussians, SH degree {r['sh_degree']}, "
            f"float32 {r['float32_bytes'] / 1e6:.2f} MB, dense PSNR {r['dense_psnr']:.4f} dB "
            f"(eps2d {r['eps2d']}); load average {r['load_average_start']:.1f} at the start",
            "",
            "| format | phgs write s | phgs read s | phgs MB (B/G) | phgs PSNR | "
            "st write s | st MB (B/G) | st PSNR |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in r["rows"]:
            st = (
                f"{row['st_write_s']:.2f} | {row['st_bytes'] / 1e6:.3f} "
                f"({row['st_bytes_per_gaussian']:.2f}) | {row['st_psnr']:.4f}"
                if "st_bytes" in row
                else "- | - | -"
            )
            lines.append(
                f"| {row['format']} | {row['phgs_write_s']:.2f} | {row['phgs_read_s']:.2f} | "
                f"{row['phgs_bytes'] / 1e6:.3f} ({row['phgs_bytes_per_gaussian']:.2f}) | "
                f"{row['phgs_psnr']:.4f} | {st} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+", type=Path)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--st-runs", type=int, default=3)
    ap.add_argument(
        "--st",
        default=DEFAULT_ST if Path(DEFAULT_ST).exists() else None,
        help="splat-transform's cli.mjs (default: the pinned install if present)",
    )
    ap.add_argument(
        "--st-formats",
        default=",".join(sorted(ST_WRITES)),
        help="formats to run splat-transform for (its CPU SOG with SH takes minutes)",
    )
    ap.add_argument("--out", type=Path, help="write OUT.json and OUT.md")
    args = ap.parse_args()  # fmt: skip
    args.st_formats = set(args.st_formats.split(","))
    if args.st and shutil.which("node") is None:
        args.st = None
    tmp = Path(tempfile.mkdtemp(prefix="bench_formats_"))
    try:
        results = [bench_scene(s, args, tmp) for s in args.scenes]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    md = markdown(results, args)
    print(md)
    if args.out:
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
        args.out.with_suffix(".md").write_text(md + "\n")


if __name__ == "__main__":
    main()
