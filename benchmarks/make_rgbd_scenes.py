"""Benchmark scene folders from a real RGB-D clip (7-Scenes layout), for the refiner on real photos.

Each frame of the clip becomes a source view: its colour and measured depth make a Flash3D-like
grid (:func:`phgs_cli.synth.rgbd.rgbd_gaussians`), briefly fitted to the source image as the
synthetic benchmark's backbone is (:mod:`phgs_cli.synth.fit`, source view only: the clip's
other frames are the targets), and the frames ``--offsets`` positions away in the clip, with
their ground-truth poses, are its target views. Images are resized to 0.6x and cropped to
256x384, the benchmark's size. The folders are what ``phgs synth`` writes (``dense.ply``,
``source.png``, ``camera.json``, ``targets/``, ``manifest.json``), so ``bench_refiner.py``,
``bench_refiner_study.py`` and ``phgs evaluate`` read them unchanged.

Input layout (7-Scenes as ``tsdf-fusion-python`` ships it): ``camera-intrinsics.txt`` (3x3 K)
and ``frames/frame-NNNNNN.{color.jpg,depth.png,pose.txt}`` (depth in mm, 0 = none; pose a 4x4
camera-to-world matrix, OpenCV axes).

Usage::

    python benchmarks/make_rgbd_scenes.py ../shared/data/7scenes_redkitchen --out real7
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from phgs_cli.camera import Camera, save_camera
from phgs_cli.ply import write_gaussians
from phgs_cli.synth.fit import fit_gaussians
from phgs_cli.synth.generate import quantise, write_manifest, write_png
from phgs_cli.synth.rgbd import load_7scenes_frame, relative_world_to_camera, rgbd_gaussians

SCALE = 0.6  # 640x480 -> 384x288
CROP_TOP, HEIGHT = 16, 256  # then the middle 256 rows: 256x384


def resize_crop(img: np.ndarray, interp: int) -> np.ndarray:
    h, w = img.shape[:2]
    out = cv2.resize(img, (round(w * SCALE), round(h * SCALE)), interpolation=interp)
    return out[CROP_TOP : CROP_TOP + HEIGHT]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip", type=Path, help="folder with camera-intrinsics.txt and frames/")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--offsets", type=int, nargs="+", default=[-2, -1, 1, 2])
    ap.add_argument("--fit-steps", type=int, default=24)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    k = np.loadtxt(args.clip / "camera-intrinsics.txt")
    stems = sorted(
        p.with_name(p.name[: -len(".color.jpg")])
        for p in (args.clip / "frames").glob("*.color.jpg")
    )
    if not stems:
        raise SystemExit(f"{args.clip}: no frames/*.color.jpg")
    try:
        frames = [load_7scenes_frame(s) for s in stems]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    fx, fy = k[0, 0] * SCALE, k[1, 1] * SCALE
    cx, cy = k[0, 2] * SCALE, k[1, 2] * SCALE - CROP_TOP
    width = round(frames[0][0].shape[1] * SCALE)
    images = [quantise(resize_crop(f[0], cv2.INTER_AREA)) for f in frames]
    depths = [resize_crop(f[1], cv2.INTER_NEAREST) for f in frames]
    args.out.mkdir(parents=True, exist_ok=True)
    names = []
    for i, stem in enumerate(stems):
        t = time.perf_counter()
        name = f"{args.clip.name}_{stem.name.split('-')[-1]}"
        d = args.out / name
        (d / "targets").mkdir(parents=True, exist_ok=True)
        src = Camera(width, HEIGHT, fx, fy, cx, cy)
        rng = np.random.default_rng([args.seed, i])
        gs = rgbd_gaussians(images[i], depths[i], src, rng)
        gs, fit = fit_gaussians(gs, [(src, images[i])], steps=args.fit_steps)
        write_gaussians(gs, d / "dense.ply")
        write_png(d / "source.png", images[i])
        save_camera(src, d / "camera.json")
        targets = [i + o for o in args.offsets if 0 <= i + o < len(stems)]
        for n, j in enumerate(targets):
            w2c = relative_world_to_camera(frames[i][2], frames[j][2])
            write_png(d / "targets" / f"{n:02d}.png", images[j])
            tgt = dataclasses.replace(src, world_to_camera=w2c)
            save_camera(tgt, d / "targets" / f"{n:02d}.json")
        meta = {
            "source": f"{args.clip.name}/frames/{stem.name}",
            "targets": [stems[j].name for j in targets],
            "size": [HEIGHT, width],
            "gaussians": len(gs),
            "valid_depth": float((depths[i] > 0).mean()),
            "fit": fit,
        }
        (d / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        names.append(name)
        print(f"[{i + 1}/{len(stems)}] {name}: {len(targets)} targets, fit "
              f"{fit['source_psnr_before']:.2f} -> {fit['source_psnr_after']:.2f} dB, "
              f"{time.perf_counter() - t:.1f} s", file=sys.stderr)  # fmt: skip
    write_manifest(args.out, names, {"source": str(args.clip), "preset": "flash3d", "real": True})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
