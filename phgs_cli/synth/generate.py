"""Generate benchmark scenes: ray-cast views plus a simulated backbone's dense .ply.

A scene folder holds::

    source.png        the source view (8-bit sRGB)
    camera.json       the source camera (identity pose: the world is its frame)
    dense.ply         the simulated backbone output, in the source camera frame
    targets/NN.png    target views, ray-cast exactly
    targets/NN.json   their cameras (world-to-camera = source-to-target)
    meta.json         seed, preset, grid, frame offsets, timings

Several context views (``views=K``, ``K > 1``, Flash3D preset): view ``m`` is the source
camera moved ``m`` baselines sideways (``BASELINE_FRACTION`` of the source view's median depth,
to the right, or to the left where the room has no space), each view gets its own simulated
backbone grid and brief fit (as the source's, its nearby fit views placed along the target
trajectory from that view), and ``dense.ply`` is the K grids concatenated in the world frame,
source first. As ``benchmarks/make_rgbd_scenes.py --views K`` writes them:

    views.json        the K photos and cameras (``phgs compact --views``'s format)
    views/NN.png      context view NN (1 to K - 1; the source is view 0)
    views/NN.json     its camera

Everything is a deterministic function of the seed, preset, size and options.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from phgs_cli.errors import OutputError
from phgs_cli.gaussians import concatenate
from phgs_cli.io.camera import Camera, save_camera
from phgs_cli.io.ply import write_gaussians
from phgs_cli.raster import DEFAULT_EPS2D, SHARP_EPS2D
from phgs_cli.synth.backbone import BackboneStyle, simulate_flash3d, simulate_sharp
from phgs_cli.synth.cameras import camera_at, source_camera, target_cameras
from phgs_cli.synth.defaults import (
    DEFAULT_FIT_STEPS,
    DEFAULT_PRESET,
    DEFAULT_SIZE,
    DEFAULT_TARGETS,
    PRESETS,
)
from phgs_cli.synth.families import DRAWN_FAMILIES, FAMILIES, apply_family, draw_family
from phgs_cli.synth.raycast import camera_rays, cast, prepare, render_view
from phgs_cli.synth.scene import ROOM_PRESET, ROOM_WIDE, random_scene
from phgs_cli.synth.splits import split_of

FLASH3D_PAD = 32
GENERATOR_VERSION = 3
# Sideways step between context views / median source depth: about a two-view backbone's
# stereo baseline at walking-pace frame gaps, a few times the fit views' motion.
BASELINE_FRACTION = 0.1


def _workers() -> int:
    """Threads for a scene's independent views: the cores this process may use, 2 to 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(2, min(4, n))


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def quantise(img: np.ndarray) -> np.ndarray:
    """The image as it is after an 8-bit PNG round trip, in ``[0, 1]``."""
    return to_uint8(img).astype(np.float64) / 255.0


def write_png(path: Path, img: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(to_uint8(img), cv2.COLOR_RGB2BGR)):
        raise OutputError("cannot write image", path)


def rng_streams(seed: int) -> dict[str, np.random.Generator]:
    # Independent streams: changing how many numbers one stage draws leaves the others alone.
    # "family" came last: spawned children depend on their index only, so the others kept
    # their streams.
    # "views" (the extra context views' backbones) came after "family" for the same reason.
    names = ("scene", "cameras", "backbone", "fit", "family", "views")
    kids = np.random.SeedSequence([seed, 0x50484753]).spawn(len(names))
    return {n: np.random.default_rng(k) for n, k in zip(names, kids, strict=True)}


def fit_view_frames(target_frames: list[int], n: int = 2) -> list[int]:
    """Frame offsets near the source for the fit's extra views, never a target's frame."""
    out = []
    for f in (3, -3, 6, -6, 2, -2, 8, -8):
        if f not in target_frames and len(out) < n:
            out.append(f)
    return out


def median_depth(scene, camera: Camera, n: int = 24) -> float:
    """Median depth of the surfaces an ``n x n`` grid of rays through ``camera`` hits."""
    us, vs = np.meshgrid(
        (np.arange(n) + 0.5) * camera.width / n, (np.arange(n) + 0.5) * camera.height / n
    )
    o, dirs = camera_rays(camera, us.ravel(), vs.ravel())
    hit = cast(scene, o, dirs)
    return float(np.median(hit.t[hit.valid])) if hit.valid.any() else 1.0


def context_poses(scene, src: Camera, k: int) -> tuple[list[np.ndarray], float]:
    """Camera-to-world poses of context views 1 to ``k - 1`` and the baseline (m).

    View ``m`` is ``m`` baselines along the source camera's x axis, to the right where the
    path there is free space, else to the left, else at half the baseline (a cramped room).
    """
    base = BASELINE_FRACTION * median_depth(scene, src)
    for step in (base, -base, base / 2, -base / 2):
        path = np.zeros((8 * (k - 1), 3))
        path[:, 0] = np.linspace(0, step * (k - 1), len(path))
        if scene.free_space(path).all():
            break
    poses = []
    for m in range(1, k):
        c2w = np.eye(4)
        c2w[0, 3] = step * m
        poses.append(c2w)
    return poses, float(step)


def generate_scene(
    out_dir: str | Path,
    seed: int,
    preset: str = DEFAULT_PRESET,
    size: tuple[int, int] = DEFAULT_SIZE,
    *,
    n_targets: int = DEFAULT_TARGETS,
    fit_steps: int = DEFAULT_FIT_STEPS,
    supersample: int = 2,
    style: BackboneStyle | None = None,
    family: str = "preset",
    views: int = 1,
    force: bool = False,
) -> dict:
    """Generate one scene folder.

    Args:
        out_dir: the scene folder (created; must not hold a scene unless ``force``).
        seed: the scene's seed.
        preset: ``flash3d`` (padded grid, K=2, SH 1) or ``sharp`` (768x768x2, SHARP layout).
        size: ``(height, width)`` of the source and target views.
        n_targets: number of target views (at least 4 for the benchmark).
        fit_steps: optimiser steps of the brief fit (0: none, much faster but the
            backbone then renders blurrier than a trained one), see :mod:`phgs_cli.synth.fit`.
        supersample: rays per pixel along each axis for the ground-truth views.
        style: backbone simulation knobs.
        family: ``preset`` (the preset's backbone, ``style``), ``varied`` (style, SH degree,
            fit and row order drawn from the seed: :mod:`phgs_cli.synth.families`; Flash3D
            preset only) or ``wide`` (as ``varied``, the room drawn from wider ranges).
        views: context views the backbone ran from (module docstring; above 1: Flash3D
            preset and ``preset`` family only). One view writes what it always wrote.
        force: overwrite an existing scene.

    Returns:
        The scene's metadata (what ``meta.json`` holds).

    Raises:
        OutputError: the folder already holds a scene and ``force`` is not set.
        ValueError: unknown preset or bad size.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    h, w = size
    if h < 16 or w < 16:
        raise ValueError(f"size {h}x{w} is too small (at least 16x16)")
    out = Path(out_dir)
    if (out / "dense.ply").exists() and not force:
        raise OutputError("already holds a scene (use force to overwrite)", out)
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; expected one of {', '.join(FAMILIES)}")
    if family in DRAWN_FAMILIES and preset != "flash3d":
        raise ValueError(f"the {family} family simulates Flash3D-layout files only")
    if views < 1:
        raise ValueError(f"views must be at least 1, not {views}")
    if views > 1 and (preset != "flash3d" or family != "preset"):
        # A SHARP-layout file holds one grid; the drawn families reorder one grid's rows.
        raise ValueError("several context views need the flash3d preset and preset family")
    style = style or BackboneStyle()
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    rng = rng_streams(seed)
    draw = None
    if family in DRAWN_FAMILIES:
        draw = draw_family(rng["family"])
        style = draw.style
        fit_steps = fit_steps if draw.fitted else 0

    scene = random_scene(rng["scene"], ROOM_WIDE if family == "wide" else ROOM_PRESET)
    src = source_camera(rng["cameras"], size)
    targets, frames, traj = target_cameras(rng["cameras"], src, scene.free_space, n_targets)
    timings["layout"] = time.perf_counter() - t0

    if preset == "flash3d":
        grid = {
            "layers": 2,
            "height": h + 2 * FLASH3D_PAD,
            "width": w + 2 * FLASH3D_PAD,
            "pad": FLASH3D_PAD,
            "order": "layer, row, column",
        }
    else:
        grid = {"layers": 2, "height": 768, "width": 768, "pad": 0, "order": "layer, row, column"}

    def source_and_backbone():
        # The backbone needs only the source view, so it runs while the targets are cast.
        t = time.perf_counter()
        img = quantise(render_view(scene, src, supersample)[0])
        t_src = time.perf_counter() - t
        t = time.perf_counter()
        write_png(out / "source.png", img)
        save_camera(src, out / "camera.json")
        t_write = time.perf_counter() - t
        t = time.perf_counter()
        if preset == "flash3d":
            gs = simulate_flash3d(scene, src, img, rng["backbone"], FLASH3D_PAD, style)
        else:
            gs = simulate_sharp(scene, src, img, rng["backbone"], style)
        return img, gs, t_src, time.perf_counter() - t, t_write

    def target_view(i, cam):
        t = time.perf_counter()
        img = quantise(render_view(scene, cam, supersample)[0])
        dt = time.perf_counter() - t
        t = time.perf_counter()
        write_png(out / "targets" / f"{i:02d}.png", img)
        save_camera(cam, out / "targets" / f"{i:02d}.json")
        return dt, time.perf_counter() - t

    def extra_view(cam):
        t = time.perf_counter()
        return quantise(render_view(scene, cam, supersample)[0]), time.perf_counter() - t

    extra_frames = fit_view_frames(frames) if fit_steps > 0 else []
    extra_cams = [camera_at(src, traj.pose(f)) for f in extra_frames]

    # Independent work in threads (the kernels and numpy release the GIL); every view and the
    # backbone compute exactly what they compute one after the other.
    t = time.perf_counter()
    prepare(scene)
    (out / "targets").mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=_workers()) as pool:
        first = pool.submit(source_and_backbone)
        tgt = [pool.submit(target_view, i, cam) for i, cam in enumerate(targets)]
        extra = [pool.submit(extra_view, cam) for cam in extra_cams]
        src_img, gs, t_src, t_backbone, t_write_source = first.result()
        tgt_done = [f.result() for f in tgt]
        extra_done = [f.result() for f in extra]
    # Stage times: views and backbone overlap, so these are busy times per stage and the
    # stages' sum exceeds the elapsed ``views_and_backbone``.
    timings["raycast_views"] = t_src + sum(dt for dt, _ in tgt_done)
    timings["backbone"] = t_backbone
    timings["views_and_backbone"] = time.perf_counter() - t
    t_write_views = t_write_source + sum(dt for _, dt in tgt_done)

    fit_info = None
    if fit_steps > 0:
        from phgs_cli.synth.fit import fit_gaussians

        t = time.perf_counter()
        fit_views = [(src, src_img)]
        fit_views += [(cam, img) for cam, (img, _) in zip(extra_cams, extra_done, strict=True)]
        timings["raycast_fit_views"] = sum(dt for _, dt in extra_done)
        gs, fit_info = fit_gaussians(
            gs,
            fit_views,
            steps=fit_steps,
            rng=rng["fit"],
            eps2d=SHARP_EPS2D if preset == "sharp" else DEFAULT_EPS2D,
        )
        fit_info["extra_view_frames"] = extra_frames
        timings["fit"] = time.perf_counter() - t

    views_info = None
    if views > 1:
        t = time.perf_counter()
        gs, views_info = _context_views(
            out, scene, src, gs, traj, frames, views, rng["views"], style, fit_steps, supersample
        )
        timings["context_views"] = time.perf_counter() - t

    if draw is not None:
        gs = apply_family(gs, draw, rng["family"])
        if draw.shuffled:
            grid["order"] = "shuffled"
    t = time.perf_counter()
    file_bytes = write_gaussians(gs, out / "dense.ply")
    # The images and cameras were written as their views finished (their time counts here).
    timings["write"] = time.perf_counter() - t + t_write_views
    timings["total"] = time.perf_counter() - t0

    meta = {
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "split": split_of(int(seed)),
        "preset": preset,
        "size": [h, w],
        "supersample": supersample,
        "grid": grid,
        "gaussians": len(gs),
        "file_bytes": file_bytes,
        "target_frames": frames,
        "trajectory": {
            "velocity_m_per_frame": traj.velocity.tolist(),
            "turn_rad_per_frame": traj.turn.tolist(),
        },
        "scene": scene.info,
        "fit": fit_info,
        **({"views": views_info} if views_info else {}),
        "family": family if draw is None else {"name": family, **draw.info()},
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def _context_views(out, scene, src, gs, traj, frames, k, rng, style, fit_steps, supersample):
    """Context views 1 to ``k - 1``: images, cameras, fitted grids; returns the concatenated
    set (``gs``, the source's, first) and the meta's ``views`` entry. Writes ``views/`` and
    ``views.json``."""
    poses, step = context_poses(scene, src, k)
    (out / "views").mkdir(exist_ok=True)
    sets, fits = [gs], []
    entries = [{"image": "source.png", "camera": "camera.json"}]
    extra_frames = fit_view_frames(frames) if fit_steps > 0 else []
    for m, c2w in enumerate(poses, start=1):
        cam = camera_at(src, c2w)
        img = quantise(render_view(scene, cam, supersample)[0])
        write_png(out / "views" / f"{m:02d}.png", img)
        save_camera(cam, out / "views" / f"{m:02d}.json")
        entries.append({"image": f"views/{m:02d}.png", "camera": f"views/{m:02d}.json"})
        g = simulate_flash3d(scene, cam, img, rng, FLASH3D_PAD, style)
        if fit_steps > 0:
            from phgs_cli.synth.fit import fit_gaussians

            # The view's own nearby views: the trajectory's motion, started from this view.
            near = [camera_at(src, c2w @ traj.pose(f)) for f in extra_frames]
            fit_views = [(cam, img)]
            fit_views += [(c, quantise(render_view(scene, c, supersample)[0])) for c in near]
            g, fit = fit_gaussians(g, fit_views, steps=fit_steps, eps2d=DEFAULT_EPS2D)
            fits.append(fit)
        sets.append(g)
    (out / "views.json").write_text(json.dumps({"views": entries}, indent=2) + "\n")
    info = {
        "count": k,
        "baseline_m": round(step, 4),
        "baseline_fraction": BASELINE_FRACTION,
        "gaussians_per_view": len(gs),
        "fit": fits,
    }
    return concatenate(sets), info


def scene_name(split: str | None, seed: int) -> str:
    return f"{split or 'scene'}_{seed:05d}"


def generate_split(
    out_root: str | Path,
    seeds: list[int],
    *,
    preset: str = DEFAULT_PRESET,
    size: tuple[int, int] = DEFAULT_SIZE,
    skip_existing: bool = False,
    info: dict | None = None,
    progress=None,
    **kwargs,
) -> list[dict]:
    """Generate one scene per seed under ``out_root`` and its ``manifest.json``.

    Scene folders are named ``<split>_<seed>`` by the split each seed belongs to.

    Args:
        out_root: folder for the scene folders and the manifest.
        seeds: the scenes' seeds.
        preset, size: as for :func:`generate_scene`.
        skip_existing: keep a scene folder that already holds a scene (its ``meta.json``
            is returned) instead of overwriting it.
        info: extra manifest fields (preset and size are always recorded).
        progress: optional callable ``(i, n, meta)`` after each scene.
        **kwargs: passed to :func:`generate_scene`.

    Returns:
        Each scene's metadata with its folder ``name``.
    """
    root = Path(out_root)
    root.mkdir(parents=True, exist_ok=True)
    metas = []
    for i, seed in enumerate(seeds):
        name = scene_name(split_of(seed), seed)
        d = root / name
        if skip_existing and (d / "dense.ply").exists() and (d / "meta.json").exists():
            meta = json.loads((d / "meta.json").read_text())
        else:
            meta = generate_scene(d, seed, preset, size, **kwargs)
        metas.append({"name": name, **meta})
        if progress is not None:
            progress(i + 1, len(seeds), metas[-1])
    write_manifest(
        root, [m["name"] for m in metas], {"preset": preset, "size": list(size), **(info or {})}
    )
    return metas


def write_manifest(root: Path, scenes: list[str], info: dict) -> Path:
    """``manifest.json``: the scene folders (relative to it) and how they were made."""
    path = Path(root) / "manifest.json"
    path.write_text(json.dumps({**info, "scenes": scenes}, indent=2) + "\n")
    return path
