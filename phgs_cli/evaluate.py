"""Score .ply files against a scene folder's target views: PSNR, SSIM, size, (LPIPS).

A scene folder (the layout ``phgs synth`` writes, and the one a user's own data can follow)::

    source.png, camera.json        the source view the backbone saw
    targets/NN.png, targets/NN.json  target views and their cameras (world = the .ply's frame)

Each .ply is rendered at every target camera with the bundled rasterizer and compared after
the paper's border crop. LPIPS is computed only when the ``lpips`` package and the torchvision
backbone weights it needs are already on this machine; otherwise the result says why it is
unavailable, never a made-up number.
"""

from __future__ import annotations

import importlib.util
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phgs_cli.camera import Camera, load_camera
from phgs_cli.errors import PhgsError
from phgs_cli.image import load_image
from phgs_cli.metrics import DEFAULT_CROP, psnr, ssim
from phgs_cli.raster import default_eps2d  # noqa: F401 - its home is the raster package


@dataclass
class View:
    """A reference view: its name, camera and [H, W, 3] image in ``[0, 1]``."""

    name: str
    camera: Camera
    image: np.ndarray


def load_targets(scene_dir: str | Path) -> list[View]:
    """The target views of a scene folder, sorted by name.

    Raises:
        PhgsError: no ``targets/`` folder, no views in it, or an image without a camera.
    """
    tdir = Path(scene_dir) / "targets"
    if not tdir.is_dir():
        raise PhgsError("no targets/ folder (expected targets/NN.png + targets/NN.json)", scene_dir)
    views = []
    for img_path in sorted(tdir.glob("*.png")) + sorted(tdir.glob("*.jpg")):
        cam_path = img_path.with_suffix(".json")
        if not cam_path.exists():
            raise PhgsError(f"target image {img_path.name} has no camera {cam_path.name}", tdir)
        img = load_image(img_path).astype(np.float64)
        cam = load_camera(cam_path).scaled_to(img.shape[1], img.shape[0], str(cam_path))
        views.append(View(img_path.stem, cam, img))
    if not views:
        raise PhgsError("targets/ holds no .png or .jpg views", tdir)
    return views


def load_source(scene_dir: str | Path) -> View:
    """The source view (``source.png`` + ``camera.json``) of a scene folder."""
    d = Path(scene_dir)
    img = load_image(d / "source.png").astype(np.float64)
    cam = load_camera(d / "camera.json").scaled_to(img.shape[1], img.shape[0])
    return View("source", cam, img)


def lpips_status() -> tuple[bool, str]:
    """Whether LPIPS can run offline here, and why not if it cannot."""
    if importlib.util.find_spec("lpips") is None:
        return False, "the lpips package is not installed"
    hub = (
        Path(os.environ.get("TORCH_HOME", Path.home() / ".cache" / "torch")) / "hub" / "checkpoints"
    )
    if not any(hub.glob("alexnet-*.pth")):
        return False, f"the AlexNet weights LPIPS needs are not in {hub} (no download attempted)"
    return True, "lpips (AlexNet)"


class _Lpips:
    """Lazily built LPIPS model; only constructed when :func:`lpips_status` says it can be."""

    model = None

    @classmethod
    def score(cls, pred: np.ndarray, target: np.ndarray) -> float:
        import torch

        if cls.model is None:
            import lpips  # noqa: PLC0415 - optional dependency

            cls.model = lpips.LPIPS(net="alex", verbose=False).eval()

        def t(x):
            return torch.as_tensor(x, dtype=torch.float32).permute(2, 0, 1)[None] * 2 - 1

        with torch.no_grad():
            return float(cls.model(t(pred), t(target)).item())


def render(gs, camera: Camera, eps2d: float | None = None, background=(0.0, 0.0, 0.0)):
    """:func:`phgs_cli.raster.numpy_api.render_image` (kept here for existing callers)."""
    from phgs_cli.raster.numpy_api import render_image

    return render_image(gs, camera, eps2d, background)


def evaluate_gaussians(
    gs,
    views: list[View],
    *,
    crop: float = DEFAULT_CROP,
    eps2d: float | None = None,
    with_lpips: bool | None = None,
    background=(0.0, 0.0, 0.0),
) -> dict:
    """Metrics of one GaussianSet over views.

    Args:
        gs: the Gaussians (in the views' world frame).
        views: reference views.
        crop: border fraction removed before comparing.
        eps2d: rasterizer dilation (default 0 for SHARP-layout sets, 0.3 otherwise).
        with_lpips: compute LPIPS (default: when available).
        background: colour behind the Gaussians.

    Returns:
        ``{"gaussians", "float32_bytes", "psnr", "ssim", "lpips", "render_s", "views": [...]}``
        with means over views; ``lpips`` is None when not computed.
    """
    if with_lpips is None:
        with_lpips = lpips_status()[0]
    per_view = []
    t_render = 0.0
    for v in views:
        t = time.perf_counter()
        img = render(gs, v.camera, eps2d, background)
        t_render += time.perf_counter() - t
        row = {"view": v.name, "psnr": psnr(img, v.image, crop), "ssim": ssim(img, v.image, crop)}
        if with_lpips:
            from phgs_cli.metrics import crop_border

            row["lpips"] = _Lpips.score(crop_border(img, crop), crop_border(v.image, crop))
        per_view.append(row)
    return {
        "gaussians": len(gs),
        "float32_bytes": gs.float32_bytes(),
        "psnr": float(np.mean([r["psnr"] for r in per_view])),
        "ssim": float(np.mean([r["ssim"] for r in per_view])),
        "lpips": float(np.mean([r["lpips"] for r in per_view])) if with_lpips else None,
        "render_s": t_render,
        "views": per_view,
    }


def evaluate(
    plys: list[str | Path],
    scene_dir: str | Path,
    *,
    crop: float = DEFAULT_CROP,
    eps2d: float | None = None,
    background=(0.0, 0.0, 0.0),
    drop_invalid: bool = False,
) -> dict:
    """Evaluate .ply files against one scene folder's target views.

    Args:
        plys: the files (dense and compacted variants of the same scene).
        scene_dir: the scene folder.
        crop: border fraction removed from each side (the paper: 0.05).
        eps2d: rasterizer dilation (default: 0 for SHARP files, 0.3 otherwise).
        background: colour behind the Gaussians.
        drop_invalid: drop Gaussians with NaN / Inf parameters instead of refusing the file
            (as ``phgs compact`` does).

    Returns:
        ``{"scene", "crop", "views", "lpips": {"available", "detail"}, "results": [...]}``, one
        result per file with its path, file bytes and the metrics of
        :func:`evaluate_gaussians`.

    Raises:
        PhgsError: a missing or malformed scene folder or .ply, or NaN / Inf parameters.
    """
    from phgs_cli.compact import check_valid
    from phgs_cli.formats import detect_format, read_any

    views = load_targets(scene_dir)
    available, detail = lpips_status()
    results = []
    for p in plys:
        gs, n_bad = check_valid(read_any(p), str(p), drop_invalid)
        res = evaluate_gaussians(
            gs, views, crop=crop, eps2d=eps2d, with_lpips=available, background=background
        )
        results.append(
            {
                "ply": str(p),
                "format": detect_format(p).name,
                "file_bytes": os.path.getsize(p),
                "bytes_per_gaussian": os.path.getsize(p) / max(len(gs), 1),
                "dropped_invalid": n_bad,
                **res,
            }  # fmt: skip
        )
    return {
        "scene": str(scene_dir),
        "crop": crop,
        "views": [v.name for v in views],
        "lpips": {"available": available, "detail": detail},
        "results": results,
    }


def scenes_of(path: str | Path) -> list[Path]:
    """Scene folders named by ``path``: a scene folder itself, or a ``manifest.json``.

    A manifest is a JSON object whose ``scenes`` list holds folders relative to it (what
    ``phgs synth`` writes).
    """
    p = Path(path)
    if p.is_dir():
        if (p / "targets").is_dir():
            return [p]
        if (p / "manifest.json").exists():
            p = p / "manifest.json"
        else:
            raise PhgsError(
                "neither a scene folder (no targets/) nor a folder with manifest.json", p
            )
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise PhgsError("no such scene folder or manifest", p) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PhgsError(f"cannot read manifest: {exc}", p) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("scenes"), list) or not doc["scenes"]:
        raise PhgsError("manifest must be a JSON object with a non-empty 'scenes' list", p)
    return [p.parent / str(s) for s in doc["scenes"]]


def evaluate_many(scene_or_manifest: str | Path, plys: list[str], **kw) -> dict:
    """Evaluate per-scene .ply files over a scene folder or a manifest of them.

    For a single scene folder, ``plys`` are paths. For a manifest, they are file names looked
    up inside every scene folder (e.g. ``dense.ply compact.ply``) and the summary averages
    each name's metrics over scenes.

    Returns:
        ``{"scenes": [evaluate(...) per scene], "summary": [{"ply", "psnr", "ssim", ...}],
        "lpips": {...}, "crop"}``.
    """
    src = Path(scene_or_manifest)
    single = src.is_dir() and (src / "targets").is_dir()
    scenes = scenes_of(src)
    per_scene = []
    for sd in scenes:
        files = [Path(p) for p in plys] if single else [sd / p for p in plys]
        per_scene.append(evaluate(files, sd, **kw))
    summary = []
    for k, name in enumerate(plys):
        rows = [s["results"][k] for s in per_scene]
        lp = [r["lpips"] for r in rows]
        summary.append(
            {
                "ply": str(name),
                "format": rows[0]["format"],
                "scenes": len(rows),
                "gaussians": float(np.mean([r["gaussians"] for r in rows])),
                "float32_bytes": float(np.mean([r["float32_bytes"] for r in rows])),
                "file_bytes": float(np.mean([r["file_bytes"] for r in rows])),
                "bytes_per_gaussian": float(np.mean([r["bytes_per_gaussian"] for r in rows])),
                "psnr": float(np.mean([r["psnr"] for r in rows])),
                "ssim": float(np.mean([r["ssim"] for r in rows])),
                "lpips": None if any(v is None for v in lp) else float(np.mean(lp)),
                "render_s": float(np.sum([r["render_s"] for r in rows])),
            }
        )
    return {
        "source": str(src),
        "crop": per_scene[0]["crop"],
        "lpips": per_scene[0]["lpips"],
        "summary": summary,
        "scenes": per_scene,
    }
