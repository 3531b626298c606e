"""CPU and wall seconds of the fit stage alone, for this checkout and others, alternated.

The fit runs in process on a fixed reduced set (``phgs compact --fit-steps 0`` of the scene,
made once by this checkout), with the dense file's renders beside the source as its targets:
the stage ``compact`` runs after the merge, without the start-up, the read and the merge
around it. Each checkout runs in its own child process (``PYTHONPATH`` set to it), taking
turns; each child times ``--runs`` fits after one warm-up and reports them. CPU seconds
(``time.process_time``, all threads) drift much less than wall seconds on a shared VM, so the
paired CPU ratio is the figure to compare checkouts by.

Usage::

    python benchmarks/bench_fit.py SCENE --keep 0.5 --runs 3 --pairs 3 --tree before=DIR
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import phgs_cmd  # noqa: E402

_CHILD = """
import json, sys, time
import numpy as np
from phgs_cli.fit import FitOptions, fit_source_view
from phgs_cli.io.camera import load_camera
from phgs_cli.io.image import fit_long_side, load_image
from phgs_cli.io.ply import read_gaussians
from phgs_cli.options import RefinerOptions
from phgs_cli.raster import default_eps2d

scene, reduced, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
dense = read_gaussians(scene + "/dense.ply")
red = read_gaussians(reduced)
img = fit_long_side(load_image(scene + "/source.png"), RefinerOptions().size)
img = np.ascontiguousarray(img, dtype=np.float32)
cam = load_camera(scene + "/camera.json").scaled_to(img.shape[1], img.shape[0])
eps2d = default_eps2d(dense)
cpu, wall = [], []
for r in range(runs + 1):
    c, w = time.process_time(), time.perf_counter()
    res = fit_source_view(red, img, cam, FitOptions(), eps2d, dense=dense)
    if r:
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
print(json.dumps({"cpu": cpu, "wall": wall, "psnr": res.psnr_by_iteration[-1]}))
"""


def reduced_set(scene: Path, keep: float, out: Path) -> None:
    """The merge's output of ``scene`` at ``keep`` (no fit), by this checkout."""
    subprocess.run(phgs_cmd(scene, keep, out, ["--fit-steps", "0"]), check=True, cwd=ROOT)


def child(folder: Path, scene: Path, reduced: Path, runs: int) -> dict:
    """One child's fits, importing phgs from ``folder``."""
    env = {**os.environ, "PYTHONPATH": str(folder)}
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, str(scene), str(reduced), str(runs)],
        env=env, capture_output=True, text=True, check=True, cwd=folder,
    )  # fmt: skip
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path, help="folder with dense.ply, source.png, camera.json")
    ap.add_argument("--keep", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=3, help="timed fits per child")
    ap.add_argument("--pairs", type=int, default=3, help="children per checkout, alternated")
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR")
    args = ap.parse_args()
    trees = {"phgs": ROOT, **{t.partition("=")[0]: Path(t.partition("=")[2]).resolve()
                              for t in args.tree}}  # fmt: skip
    scene = args.scene.resolve()
    with tempfile.TemporaryDirectory() as tmp:
        reduced = Path(tmp) / "reduced.ply"
        reduced_set(scene, args.keep, reduced)
        got: dict[str, list[dict]] = {k: [] for k in trees}
        for _ in range(args.pairs):
            for name, folder in trees.items():
                got[name].append(child(folder, scene, reduced, args.runs))
    print(f"{scene}, keep {args.keep}: the fit, {args.pairs} alternated children x "
          f"{args.runs} fits, {os.cpu_count()} CPUs")  # fmt: skip
    base = [statistics.median(g["cpu"]) for g in got["phgs"]]
    for name, rows in got.items():
        cpu = [statistics.median(g["cpu"]) for g in rows]
        wall = [statistics.median(g["wall"]) for g in rows]
        line = (
            f"{name:>10}: cpu {statistics.median(cpu):6.2f} s ({min(cpu):.2f}-{max(cpu):.2f}),"
            f" wall {statistics.median(wall):5.2f} s, source view {rows[0]['psnr']:.4f} dB"
        )
        if name != "phgs":
            ratio = statistics.median(c / b for c, b in zip(cpu, base, strict=True))
            line += f", {ratio:.2f}x phgs's cpu (paired median)"
        print(line)


if __name__ == "__main__":
    main()
