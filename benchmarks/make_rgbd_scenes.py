"""Benchmark scene folders from a real RGB-D clip, for the refiner on real photos.

Each frame of the clip becomes a source view: its colour and measured depth make a Flash3D-like
grid (:func:`phgs_cli.synth.rgbd.rgbd_gaussians`), briefly fitted to the source image as the
synthetic benchmark's backbone is (:mod:`phgs_cli.synth.fit`, source view only: the clip's
other frames are the targets), and the frames ``--offsets`` positions away in the clip, with
their poses, are its target views. Frames lose ``--crop`` first, are scaled to 384 wide and
keep their middle 256 rows (the benchmark's size; 7-Scenes: 0.6x). The folders are what
``phgs synth`` writes (``dense.ply``, ``source.png``, ``camera.json``, ``targets/``,
``manifest.json``), so ``bench_refiner.py``, ``bench_refiner_study.py`` and ``phgs evaluate``
read them unchanged.

Several source views (``--views K``, ``K > 1``): a scene's sources are K frames ``--stride``
positions apart, ``s, s + stride, ..., s + (K - 1) stride`` for each start ``s`` of ``--frames``
(default: every start whose frames are in the clip). Each frame's grid is made and fitted in
its own camera's frame as above, then moved into the first source's frame
(:func:`phgs_cli.synth.rgbd.move_gaussians`), and the K grids are concatenated into
``dense.ply``. ``views.json`` lists the K photos and cameras (``phgs compact --views``'s
format), ``source.png`` / ``camera.json`` are the first source view, and the targets are the
clip's frames from ``s - margin`` to ``s + (K - 1) stride + margin`` that are not sources: the
frames between the sources and ``--margin`` beyond each end (``--offsets`` is unused). Only
the Flash3D layout (a SHARP-layout file holds one camera's grid).

Input layouts:

- 7-Scenes as ``tsdf-fusion-python`` ships it: ``camera-intrinsics.txt`` (3x3 K) and
  ``frames/frame-NNNNNN.{color.jpg,depth.png,pose.txt}`` (depth in mm, 0 = none; pose a 4x4
  camera-to-world matrix, OpenCV axes).
- slambook2 ``ch5/rgbd``: ``color/N.png``, ``depth/N.pgm``, ``pose.txt``
  (:func:`phgs_cli.synth.rgbd.load_slambook_clip`); no intrinsics ship, so ``--intrinsics``.

Usage::

    python benchmarks/make_rgbd_scenes.py ../shared/data/7scenes_redkitchen --out real7
    python benchmarks/make_rgbd_scenes.py ../shared/data/slambook2_rgbd5 --out real5 \
        --intrinsics 518 519 325.5 253.5 --crop 44 12 40 40 --offsets -1 1
    # two-view scenes: frames s and s + 2, targets s - 1, s + 1, s + 3
    python benchmarks/make_rgbd_scenes.py ../shared/data/7scenes_redkitchen --out pairs7 \
        --views 2 --stride 2 --frames 2 9 16 23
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

from phgs_cli.gaussians import concatenate
from phgs_cli.io.camera import Camera, save_camera
from phgs_cli.io.ply import write_gaussians
from phgs_cli.raster import DEFAULT_EPS2D, SHARP_EPS2D
from phgs_cli.synth.fit import fit_gaussians
from phgs_cli.synth.generate import quantise, write_manifest, write_png
from phgs_cli.synth.rgbd import (
    load_7scenes_frame,
    load_slambook_clip,
    move_gaussians,
    relative_world_to_camera,
    rgbd_gaussians,
    rgbd_sharp_gaussians,
)

WIDTH, HEIGHT = 384, 256  # the benchmark's size
EPS2D = {"flash3d": DEFAULT_EPS2D, "sharp": SHARP_EPS2D}


def view_geometry(shape: tuple[int, ...], crop: tuple[int, int, int, int]):
    """What :func:`fit_view` does to a frame of ``shape``: its rows at WIDTH, the first row
    kept and the x and y scales (from the cropped frame to the view)."""
    h, w = shape[0] - crop[0] - crop[1], shape[1] - crop[2] - crop[3]
    rows = round(h * WIDTH / w)
    if rows < HEIGHT:
        raise SystemExit(f"the cropped frames are {rows} rows at width {WIDTH}, under {HEIGHT}")
    return rows, (rows - HEIGHT) // 2, WIDTH / w, rows / h


def fit_view(img: np.ndarray, interp: int, crop: tuple[int, int, int, int]) -> np.ndarray:
    """Drop ``crop`` (top, bottom, left, right), scale to WIDTH, keep the middle HEIGHT rows."""
    rows, first, _, _ = view_geometry(img.shape, crop)
    top, bottom, left, right = crop
    img = img[top : img.shape[0] - bottom, left : img.shape[1] - right]
    out = cv2.resize(img, (WIDTH, rows), interpolation=interp)
    return out[first : first + HEIGHT]


def load_clip(clip: Path, intrinsics: list[float] | None):
    """Frame names, frames (RGB, depth in metres, camera-to-world) and [3, 3] K of a clip."""
    if (clip / "pose.txt").is_file():  # slambook2 ch5/rgbd layout
        if intrinsics is None:
            raise SystemExit(
                f"{clip}: this layout ships no intrinsics; give --intrinsics FX FY CX CY"
            )
        frames = load_slambook_clip(clip)
        labels = [f"color/{n}.png" for n in range(1, len(frames) + 1)]
    else:
        stems = sorted(
            p.with_name(p.name[: -len(".color.jpg")]) for p in (clip / "frames").glob("*.color.jpg")
        )
        if not stems:
            raise SystemExit(f"{clip}: no frames/*.color.jpg and no pose.txt")
        frames = [load_7scenes_frame(s) for s in stems]
        labels = [f"frames/{s.name}" for s in stems]
    if intrinsics is None:
        return labels, frames, np.loadtxt(clip / "camera-intrinsics.txt")
    fx, fy, cx, cy = intrinsics
    return labels, frames, np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def frame_gaussians(image, depth, src: Camera, i: int, args) -> tuple:
    """Frame ``i``'s grid in its camera's frame, fitted to its photo (source view only)."""
    rng = np.random.default_rng([args.seed, i])
    if args.layout == "sharp":
        gs = rgbd_sharp_gaussians(image, depth, src, rng)
    else:
        gs = rgbd_gaussians(image, depth, src, rng)
    fitted, fit = fit_gaussians(gs, [(src, image)], steps=args.fit_steps, eps2d=EPS2D[args.layout])
    return dataclasses.replace(fitted, header=gs.header, layout=gs.layout), fit


def write_targets(d: Path, src: Camera, frames, images, origin: int, targets: list[int]) -> None:
    """``targets/NN.png`` and ``.json``: the photos of frames ``targets`` and their cameras in
    frame ``origin``'s camera frame (the scene's frame)."""
    for n, j in enumerate(targets):
        w2c = relative_world_to_camera(frames[origin][2], frames[j][2])
        write_png(d / "targets" / f"{n:02d}.png", images[j])
        tgt = dataclasses.replace(src, world_to_camera=w2c)
        save_camera(tgt, d / "targets" / f"{n:02d}.json")


def multi_view_scenes(args, labels, frames, images, depths, src: Camera) -> list[str]:
    """The ``--views K`` scene folders (module docstring); returns their names."""
    k, stride = args.views, args.stride
    span = (k - 1) * stride
    starts = range(len(frames) - span) if args.frames is None else args.frames
    names = []
    for n_done, s in enumerate(starts):
        t = time.perf_counter()
        sources = [s + stride * m for m in range(k)]
        if sources[0] < 0 or sources[-1] >= len(frames):
            raise SystemExit(f"--frames {s}: frames {sources} are not all in the clip")
        near = range(max(s - args.margin, 0), min(s + span + args.margin + 1, len(frames)))
        targets = [j for j in near if j not in sources]
        stems = [labels[j].split("/")[-1].removesuffix(".png").split("-")[-1] for j in sources]
        name = f"{args.clip.name}_{stems[0]:0>2}-{stems[-1]:0>2}_v{k}"
        d = args.out / name
        for sub in ("targets", "views"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        sets, fits, entries = [], [], []
        for m, j in enumerate(sources):
            gs, fit = frame_gaussians(images[j], depths[j], src, j, args)
            # Every frame's grid is made in its own camera's frame; the scene's frame is the
            # first source's, where that camera sits at world_to_camera.
            w2c = relative_world_to_camera(frames[s][2], frames[j][2])
            sets.append(gs if m == 0 else move_gaussians(gs, np.linalg.inv(w2c)))
            fits.append(fit)
            if m == 0:
                write_png(d / "source.png", images[j])
                save_camera(src, d / "camera.json")
                entries.append({"image": "source.png", "camera": "camera.json"})
                continue
            write_png(d / "views" / f"{m:02d}.png", images[j])
            save_camera(
                dataclasses.replace(src, world_to_camera=w2c), d / "views" / f"{m:02d}.json"
            )
            entries.append({"image": f"views/{m:02d}.png", "camera": f"views/{m:02d}.json"})
        gs = concatenate(sets)
        write_gaussians(gs, d / "dense.ply")
        (d / "views.json").write_text(json.dumps({"views": entries}, indent=2) + "\n")
        write_targets(d, src, frames, images, s, targets)
        meta = {
            "sources": [f"{args.clip.name}/{labels[j]}" for j in sources],
            "targets": [labels[j] for j in targets],
            "size": [HEIGHT, WIDTH],
            "gaussians": len(gs),
            "valid_depth": [float((depths[j] > 0).mean()) for j in sources],
            "fit": fits,
        }
        (d / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        names.append(name)
        after = " ".join(f"{f['source_psnr_after']:.2f}" for f in fits)
        print(f"[{n_done + 1}/{len(starts)}] {name}: {k} sources, {len(targets)} targets, "
              f"fit to {after} dB, {time.perf_counter() - t:.1f} s", file=sys.stderr)  # fmt: skip
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "clip",
        type=Path,
        help="7-Scenes folder (camera-intrinsics.txt, frames/) "
        "or slambook2 folder (color/, depth/, pose.txt)",
    )
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--offsets", type=int, nargs="+", default=[-2, -1, 1, 2])
    ap.add_argument(
        "--intrinsics",
        type=float,
        nargs=4,
        metavar=("FX", "FY", "CX", "CY"),
        help="pinhole intrinsics of the full frames (required for the slambook2 layout)",
    )
    ap.add_argument(
        "--crop",
        type=int,
        nargs=4,
        default=[0, 0, 0, 0],
        metavar=("TOP", "BOTTOM", "LEFT", "RIGHT"),
        help="pixels to drop from each side first (a border without image or depth)",
    )
    ap.add_argument(
        "--layout",
        choices=["flash3d", "sharp"],
        default="flash3d",
        help="flash3d: a padded pixel grid, SH 1, rendered with 0.3 px dilation; sharp: "
        "768 x 768 sub-pixel cells, SH 0, rendered without dilation",
    )
    ap.add_argument(
        "--frames", type=int, nargs="+", help="which frames become scenes (default: all)"
    )
    ap.add_argument(
        "--views",
        type=int,
        default=1,
        help="source frames per scene (K > 1: --frames are each scene's first source)",
    )
    ap.add_argument("--stride", type=int, default=2, help="clip positions between sources")
    ap.add_argument(
        "--margin", type=int, default=1, help="targets beyond the first and last source"
    )
    ap.add_argument("--fit-steps", type=int, default=24)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.views < 1 or args.stride < 1 or args.margin < 0:
        ap.error("--views and --stride must be at least 1, --margin at least 0")
    if args.views > 1 and args.layout == "sharp":
        ap.error("--views > 1 needs --layout flash3d (a SHARP-layout file holds one grid)")

    try:
        labels, frames, k = load_clip(args.clip, args.intrinsics)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    crop = tuple(args.crop)
    _, top, sx, sy = view_geometry(frames[0][0].shape, crop)
    fx, fy = k[0, 0] * sx, k[1, 1] * sy
    cx, cy = (k[0, 2] - crop[2]) * sx, (k[1, 2] - crop[0]) * sy - top
    images = [quantise(fit_view(f[0], cv2.INTER_AREA, crop)) for f in frames]
    depths = [fit_view(f[1], cv2.INTER_NEAREST, crop) for f in frames]
    args.out.mkdir(parents=True, exist_ok=True)
    if args.views > 1:
        src = Camera(WIDTH, HEIGHT, fx, fy, cx, cy)
        names = multi_view_scenes(args, labels, frames, images, depths, src)
        info = {"views": args.views, "stride": args.stride, "margin": args.margin}
        write_manifest(
            args.out, names, {"source": str(args.clip), "preset": args.layout, "real": True, **info}
        )
        return 0
    names = []
    picked = range(len(labels)) if args.frames is None else args.frames
    for n_done, i in enumerate(picked):
        label = labels[i]
        t = time.perf_counter()
        stem = label.split("/")[-1].removesuffix(".png")
        name = f"{args.clip.name}_{stem.split('-')[-1]:0>2}"
        d = args.out / name
        (d / "targets").mkdir(parents=True, exist_ok=True)
        src = Camera(WIDTH, HEIGHT, fx, fy, cx, cy)
        gs, fit = frame_gaussians(images[i], depths[i], src, i, args)
        write_gaussians(gs, d / "dense.ply")
        write_png(d / "source.png", images[i])
        save_camera(src, d / "camera.json")
        targets = [i + o for o in args.offsets if 0 <= i + o < len(frames)]
        write_targets(d, src, frames, images, i, targets)
        meta = {
            "source": f"{args.clip.name}/{label}",
            "targets": [labels[j] for j in targets],
            "size": [HEIGHT, WIDTH],
            "gaussians": len(gs),
            "valid_depth": float((depths[i] > 0).mean()),
            "fit": fit,
        }
        (d / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        names.append(name)
        print(f"[{n_done + 1}/{len(picked)}] {name}: {len(targets)} targets, fit "
              f"{fit['source_psnr_before']:.2f} -> {fit['source_psnr_after']:.2f} dB, "
              f"{time.perf_counter() - t:.1f} s", file=sys.stderr)  # fmt: skip
    write_manifest(args.out, names, {"source": str(args.clip), "preset": args.layout, "real": True})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
