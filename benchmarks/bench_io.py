"""Whole-process timings of ``phgs stats`` and ``phgs compact --keep 0.5 -T 0`` (pruning only).

Files are generated on the fly: a Flash3D-size file (286,720 Gaussians, SH degree 1, the
32-px padded 320x448 grid of a 256x384 image, K=2) and a SHARP-size file (1,179,648
Gaussians, SHARP layout, 768x768x2 grid). Prints the median of several runs and the peak
resident memory of the process, and runs splat-transform's statistics (``--summary``, the
successor of ``--stats``) on the same file when ``splat-transform`` is on PATH
(``npm install -g @playcanvas/splat-transform``).

Usage: python benchmarks/bench_io.py [--runs 5] [--keep-files DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from installed import byte_compile  # noqa: E402 - benchmarks/ is on sys.path

from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera, save_camera
from phgs_cli.io.image import save_image
from phgs_cli.io.ply import write_gaussians
from phgs_cli.io.ply.sharp import sharp_header


def grid_scene(h, w, k, pad, cam: Camera, sh_k: int, seed=0) -> GaussianSet:
    """K Gaussians per cell of an (h+2p) x (w+2p) grid on the pixel rays, layer-major."""
    rng = np.random.default_rng(seed)
    gh, gw = h + 2 * pad, w + 2 * pad
    j, i = np.meshgrid(np.arange(gw) - pad + 0.5, np.arange(gh) - pad + 0.5)
    ray = np.stack([(j - cam.cx) / cam.fx, (i - cam.cy) / cam.fy, np.ones_like(j)], -1).reshape(
        -1, 3
    )
    depth = np.concatenate([rng.uniform(1, 10, gh * gw) * (1 + 0.5 * layer) for layer in range(k)])
    means = (np.tile(ray, (k, 1)) * depth[:, None]).astype(np.float32)
    n = len(means)
    return GaussianSet(
        means=means,
        quats=rng.standard_normal((n, 4)).astype(np.float32),
        log_scales=np.log(np.repeat((depth / cam.fx)[:, None], 3, 1)).astype(np.float32),
        opacity_logits=rng.normal(1, 2, n).astype(np.float32),
        sh_dc=rng.standard_normal((n, 3)).astype(np.float32),
        sh_rest=(0.1 * rng.standard_normal((n, sh_k, 3))).astype(np.float32),
    )


def file_table(root: Path) -> dict[str, dict]:
    return {
        "flash3d": {"ply": root / "flash3d.ply", "image": root / "flash3d.png",
                    "camera": root / "flash3d.json"},
        "sharp": {"ply": root / "sharp.ply", "image": root / "sharp.png", "camera": None},
    }  # fmt: skip


def make_files(root: Path) -> dict[str, dict]:
    rng = np.random.default_rng(0)
    out = {}
    cam = Camera(384, 256, 345.6, 345.6, 192.0, 128.0)
    gs = grid_scene(256, 384, 2, 32, cam, sh_k=3)
    write_gaussians(gs, root / "flash3d.ply")
    save_camera(cam, root / "flash3d.json")
    save_image(root / "flash3d.png", rng.random((256, 384, 3)))
    out["flash3d"] = {
        "ply": root / "flash3d.ply",
        "image": root / "flash3d.png",
        "camera": root / "flash3d.json",
    }
    # SHARP: a 768x768 grid over a 1536x1536 source, image given at 768x768.
    cam = Camera(768, 768, 700.0, 700.0, 384.0, 384.0)
    gs = grid_scene(768, 768, 2, 0, cam, sh_k=0, seed=1)
    gs.header, gs.layout = sharp_header(len(gs), 1536, 1536, 1400.0), "sharp"
    write_gaussians(gs, root / "sharp.ply")
    save_image(root / "sharp.png", rng.random((768, 768, 3)))
    out["sharp"] = {"ply": root / "sharp.ply", "image": root / "sharp.png", "camera": None}
    return out


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB, 10^6 bytes like the file sizes) of one process."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.read().decode()}")
    return wall, usage.ru_maxrss * 1024 / 1e6  # ru_maxrss is in KiB on Linux


def bench(cmd: list[str], runs: int) -> tuple[float, float]:
    timed(cmd)  # warm the page cache
    res = [timed(cmd) for _ in range(runs)]
    return statistics.median(r[0] for r in res), max(r[1] for r in res)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--make", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.make:
        make_files(Path(args.make))
        return
    base = bench([sys.executable, "-c", "import numpy"], args.runs)[0]
    byte_compile()
    print(f"machine speed reference: python -c 'import numpy' takes {base:.3f} s")
    phgs = [sys.executable, "-m", "phgs_cli"]
    splat = shutil.which("splat-transform")
    with tempfile.TemporaryDirectory() as tmp:
        # Generate in a child: a forked child's peak RSS counts the parent's pages, so the
        # parent stays small to keep the measured peaks honest.
        subprocess.run([sys.executable, __file__, "--make", tmp], check=True)
        files = file_table(Path(tmp))
        print(f"{'file':10} {'command':24} {'median s':>9} {'peak MB':>8} {'file MB':>8}")
        for name, f in files.items():
            size = f["ply"].stat().st_size / 1e6
            t, mem = bench(phgs + ["stats", "--json", str(f["ply"])], args.runs)
            print(f"{name:10} {'phgs stats':24} {t:9.3f} {mem:8.0f} {size:8.1f}")
            if splat:
                t2, mem2 = bench([splat, str(f["ply"]), "--summary", "null"], args.runs)
                print(
                    f"{name:10} {'splat-transform --summary':24} {t2:9.3f} {mem2:8.0f} {size:8.1f}"
                    f"   (phgs {t2 / t:.2f}x faster)"
                )
            cmd = phgs + [
                "compact",
                str(f["ply"]),
                "--image",
                str(f["image"]),
                "--keep",
                "0.5",
                "-T",
                "0",
                "--quiet",
                "--force",
                "-o",
                str(Path(tmp) / f"{name}.out.ply"),
            ]
            if f["camera"]:
                cmd += ["--camera", str(f["camera"])]
            t, mem = bench(cmd, args.runs)
            print(
                f"{name:10} {'phgs compact -r 0.5 -T 0':24} {t:9.3f} {mem:8.0f} {size:8.1f}"
                f"   (peak {mem / size:.2f}x file)"
            )
        if not splat:
            print("splat-transform not on PATH: its --stats was not measured")


if __name__ == "__main__":
    main()
