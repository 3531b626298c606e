"""Wall time of ``phgs compact`` for every kind of input, on the same Gaussians.

One scene (a folder with ``dense.ply``, ``source.png``, ``camera.json`` and ``targets/``, as
``phgs synth`` writes) is handed to ``compact`` in each way a user can hand a file over:

- ``image``: the photo and its camera (the single-view default, the reference);
- ``camera``: the camera without its photo;
- ``grid``: nothing (the per-pixel grid's camera is derived);
- ``orbit``: nothing, from a copy with the rows shuffled and the centres moved to the origin
  (an object: derived orbit cameras);
- ``views2``: a views file, the photo and one target photo with their cameras;
- ``cameras``: an INRIA ``cameras.json`` of the source and target cameras, without photos;
- ``cameras+images``: the same with ``--images`` (the photos, by ``img_name``).

Every kind works on the same number of Gaussians, so a kind's time over the ``image`` time of
the same round is its cost per Gaussian relative to the default. Whole processes, taking turns
(one warm-up round first); prints the median wall seconds and the paired median ratio.

Usage::

    python benchmarks/bench_input_kinds.py SCENE --keep 0.25 --runs 3 [--kinds image orbit]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_compact_time import run  # noqa: E402

KINDS = ("image", "camera", "grid", "orbit", "views2", "cameras", "cameras+images")


def _inria_entry(i: int, name: str, cam) -> dict:
    w2c = np.asarray(cam.world_to_camera, dtype=np.float64)
    rot = w2c[:3, :3].T  # camera-to-world
    return {"id": i, "img_name": name, "width": cam.width, "height": cam.height,
            "fx": cam.fx, "fy": cam.fy, "position": (-rot @ w2c[:3, 3]).tolist(),
            "rotation": rot.tolist()}  # fmt: skip


def prepare(scene: Path, tmp: Path) -> dict[str, list[str]]:
    """The ``compact`` arguments (after the input file) of every kind, with their files."""
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.ply import read_gaussians, write_gaussians

    dense, img, cam = scene / "dense.ply", scene / "source.png", scene / "camera.json"
    target = sorted((scene / "targets").glob("*.json"))
    views = tmp / "views.json"
    views.write_text(json.dumps([
        {"image": str(img), "camera": str(cam)},
        {"image": str(target[0].with_suffix(".png")), "camera": str(target[0])},
    ]))  # fmt: skip
    photos = tmp / "images"
    photos.mkdir()
    entries = [_inria_entry(0, "source", load_camera(cam))]
    shutil.copy(img, photos / "source.png")
    for i, t in enumerate(target, 1):
        entries.append(_inria_entry(i, t.stem, load_camera(t)))
        shutil.copy(t.with_suffix(".png"), photos / f"{t.stem}.png")
    (tmp / "cameras.json").write_text(json.dumps(entries))
    gs = read_gaussians(dense)
    order = np.random.default_rng(0).permutation(len(gs))
    obj = gs.subset(order)
    from dataclasses import replace

    obj = replace(obj, means=obj.means - np.median(obj.means, axis=0))
    write_gaussians(obj, tmp / "object.ply")
    d = str(dense)
    return {
        "image": [d, "--image", str(img), "--camera", str(cam)],
        "camera": [d, "--camera", str(cam)],
        "grid": [d],
        "orbit": [str(tmp / "object.ply")],
        "views2": [d, "--views", str(views)],
        "cameras": [d, "--cameras", str(tmp / "cameras.json")],
        "cameras+images": [d, "--cameras", str(tmp / "cameras.json"), "--images", str(photos)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--keep", type=float, default=0.25)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    kinds = ["image", *[k for k in args.kinds if k != "image"]]
    with tempfile.TemporaryDirectory() as tmp:
        given = prepare(args.scene, Path(tmp))
        cmds = {
            k: [sys.executable, "-m", "phgs_cli", "compact", *given[k], "--keep", str(args.keep),
                "-o", f"{tmp}/{k}.ply", "--quiet", "--force"]
            for k in kinds
        }  # fmt: skip
        for cmd in cmds.values():
            run(cmd)  # warm-up
        walls: dict[str, list[float]] = {k: [] for k in kinds}
        for _ in range(args.runs):
            for k, cmd in cmds.items():
                walls[k].append(run(cmd)[0])
    print(f"{args.scene}, keep {args.keep}, {args.runs} alternated runs, {os.cpu_count()} CPUs")
    table = {}
    for k, w in walls.items():
        ratio = statistics.median(a / b for a, b in zip(w, walls["image"], strict=True))
        table[k] = {"wall_s": statistics.median(w), "range_s": [min(w), max(w)], "ratio": ratio}
        print(f"{k:>15}: {table[k]['wall_s']:6.2f} s ({min(w):.2f}-{max(w):.2f}), "
              f"{ratio:.2f}x the image default (paired median)")  # fmt: skip
    if args.json:
        args.json.write_text(
            json.dumps(
                {"scene": str(args.scene), "keep": args.keep, "runs": args.runs, "kinds": table},
                indent=1,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
