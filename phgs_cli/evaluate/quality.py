"""Score .ply files against a scene folder's target views: PSNR, SSIM, size, (LPIPS).

Each .ply is rendered at every target camera of a scene folder (:mod:`phgs_cli.io.scene`)
with the bundled rasterizer and compared after the paper's border crop. LPIPS is computed only
when the ``lpips`` package and the torchvision backbone weights it needs are already on this
machine; otherwise the result says why it is unavailable, never a made-up number.
"""

from __future__ import annotations

import importlib.util
import os
import time
from pathlib import Path

import numpy as np

from phgs_cli.evaluate.metrics import DEFAULT_CROP, crop_border, psnr, ssim
from phgs_cli.io.scene import View, load_targets, scenes_of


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
    # The compiled kernels load on the first render, not when this module is imported.
    from phgs_cli.raster.numpy_api import render_image

    if with_lpips is None:
        with_lpips = lpips_status()[0]
    per_view = []
    t_render = 0.0
    for v in views:
        t = time.perf_counter()
        img = render_image(gs, v.camera, eps2d, background)
        t_render += time.perf_counter() - t
        row = {"view": v.name, "psnr": psnr(img, v.image, crop), "ssim": ssim(img, v.image, crop)}
        if with_lpips:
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
    from phgs_cli.gaussians import check_valid
    from phgs_cli.io.formats import detect_format, read_any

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
