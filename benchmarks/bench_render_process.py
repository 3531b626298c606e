"""`phgs render` as a whole process against its render stage, and where the rest goes.

Runs ``phgs render FILE --json`` ``--runs`` times (whole process, wall clock) and reads the
stage's own ``seconds`` (the render, the numba kernels' first load from their cache and the PNG
write) from its JSON; prints the medians and their ratio. Then the start-up pieces, each as a
process of its own (median of ``--runs``): the interpreter, ``import typer``, ``import numpy``,
``import numba``, the raster kernels' modules and ``import cv2``.

Usage::

    python benchmarks/bench_render_process.py /work/scenes/sharp_test/test_20000/dense.ply --runs 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PIECES = {
    "interpreter": "pass",
    "typer": "import typer",
    "numpy": "import numpy",
    "numba": "import numba",
    "raster kernels": "import phgs_cli.raster.numpy_api",
    "cv2": "import cv2",
}


def wall(cmd: list[str]) -> tuple[float, str]:
    t = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ply", type=Path)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "phgs_cli", "render", str(args.ply), "--json", "--force",
               "-o", str(Path(tmp) / "r.png")]  # fmt: skip
        wall(cmd)  # the kernels' cache is written on a first run
        whole, stage = [], []
        for _ in range(args.runs):
            w, out = wall(cmd)
            whole.append(w)
            doc = json.loads(out)  # one view: an object; several: a list of them
            stage.append(sum(v["seconds"] for v in (doc if isinstance(doc, list) else [doc])))
    w, s = statistics.median(whole), statistics.median(stage)
    print(f"{args.ply}: whole process {w:.3f} s (min {min(whole):.3f}, max {max(whole):.3f})")
    print(f"render stage {s:.3f} s (min {min(stage):.3f}, max {max(stage):.3f})")
    ratios = [a / b for a, b in zip(whole, stage, strict=True)]
    print(f"whole / stage: median {statistics.median(ratios):.2f}x "
          f"({min(ratios):.2f}-{max(ratios):.2f}x), outside the stage {w - s:.3f} s")  # fmt: skip
    print("start-up pieces, each a process of its own (median s):")
    for name, code in PIECES.items():
        t = statistics.median(wall([sys.executable, "-c", code])[0] for _ in range(args.runs))
        print(f"  {name:16s} {t:.3f}")


if __name__ == "__main__":
    main()
