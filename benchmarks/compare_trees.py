"""Whether another checkout's ``phgs compact`` writes what this one writes, scene by scene.

For each ``SCENE:KEEP`` (a folder with ``dense.ply``, ``source.png``, ``camera.json`` and
``targets/``, as ``phgs synth`` and ``make_rgbd_scenes.py`` write), both checkouts compact the
scene with their defaults (``python -m phgs_cli`` from each checkout's root imports its own
code); the script prints the largest difference of every parameter between the two outputs
and their target-view PSNR (``phgs eval``, 5% crop). A change meant to leave the outputs alone
shows 0 everywhere; one that only rounds differently shows differences of float32 size and a
PSNR difference far below any quality table's resolution.

Usage::

    python benchmarks/compare_trees.py --tree DIR flash3d_test/test_20000:0.25 sharp/x:0.1
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import phgs_cmd  # noqa: E402


def compact(tree: Path, scene: Path, keep: str, out: Path) -> None:
    """``scene`` compacted at ``keep`` with ``tree``'s defaults into ``out``."""
    subprocess.run(phgs_cmd(scene, float(keep), out, []), check=True, cwd=tree)


def target_psnr(scene: Path, plys: list[Path]) -> list[float]:
    cmd = [sys.executable, "-m", "phgs_cli", "eval", str(scene), *map(str, plys), "--json", "-q"]
    res = subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True, text=True)
    return [row["psnr"] for row in json.loads(res.stdout)["summary"]]


def main() -> None:
    from phgs_cli.io.ply import read_gaussians

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="SCENE:KEEP")
    ap.add_argument("--tree", type=Path, required=True, help="the other checkout")
    args = ap.parse_args()
    print(f"this checkout against {args.tree}: largest parameter difference, target-view PSNR")
    print("| scene | r | largest difference (parameter) | PSNR other | PSNR this | this - other |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for run in args.runs:
            where, _, keep = run.rpartition(":")
            scene = Path(where).resolve()
            ours, theirs = Path(tmp) / "this.ply", Path(tmp) / "other.ply"
            compact(ROOT, scene, keep, ours)
            compact(args.tree.resolve(), scene, keep, theirs)
            a, b = read_gaussians(theirs).param_arrays(), read_gaussians(ours).param_arrays()
            diffs = {k: float(np.abs(a[k].astype(np.float64) - b[k]).max(initial=0.0)) for k in a}
            name = max(diffs, key=diffs.get)
            p_other, p_this = target_psnr(scene, [theirs, ours])
            print(f"| {scene.parent.name}/{scene.name} | {keep} | {diffs[name]:.2g} ({name}) "
                  f"| {p_other:.6f} | {p_this:.6f} | {p_this - p_other:+.1e} |")  # fmt: skip


if __name__ == "__main__":
    main()
