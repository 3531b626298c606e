"""The recurrent refinement loop (paper Sec. 3.2), shared by inference and training.

Each step renders the current Gaussians at the source view, forms the residual
``R = [I - I_hat ; phi(I) - phi(I_hat)]`` (3 + 64 channels), gathers it at every Gaussian's
source pixel (the pixel its centre projected to before refinement, so the K Gaussians of a
pixel share it; 0 for Gaussians outside the image) and applies one bounded update.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from phgs_cli.evaluate.metrics import psnr_of_mse
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.raster import DEFAULT_EPS2D
from phgs_cli.reduce.pixels import source_pixels
from phgs_cli.refine.model import DC, OPA, POS, ROT, SCL, RefinerModel


@dataclass
class Frame:
    """The source camera frame and scene scale that normalise parameters."""

    rot: torch.Tensor  # [3, 3] world-to-camera rotation
    trans: torch.Tensor  # [3]
    scale: torch.Tensor  # [] median camera depth

    @staticmethod
    def of(means: torch.Tensor, camera: Camera) -> Frame:
        w2c = torch.as_tensor(np.asarray(camera.world_to_camera), dtype=means.dtype)
        rot, trans = w2c[:3, :3], w2c[:3, 3]
        depth = (means.detach() @ rot.T + trans)[:, 2]
        front = depth[depth > 0]
        scale = front.median() if front.numel() else depth.abs().median()
        return Frame(rot, trans, scale.clamp_min(1e-6))


def normalise(p: dict[str, torch.Tensor], frame: Frame) -> torch.Tensor:
    """Gaussian tensors -> [M, 14] normalised parameters."""
    cam = (p["means"] @ frame.rot.T + frame.trans) / frame.scale
    q = p["quats"] / p["quats"].norm(dim=1, keepdim=True).clamp_min(1e-12)
    return torch.cat(
        [cam, p["opacity_logits"][:, None], p["log_scales"] - frame.scale.log(), q, p["sh_dc"]],
        dim=1,
    )


def denormalise(g: torch.Tensor, frame: Frame) -> dict[str, torch.Tensor]:
    """[M, 14] normalised parameters -> Gaussian tensors (means back in the world frame)."""
    cam = g[:, POS] * frame.scale
    return {
        "means": (cam - frame.trans) @ frame.rot,
        "opacity_logits": g[:, OPA].squeeze(1),
        "log_scales": g[:, SCL] + frame.scale.log(),
        "quats": g[:, ROT],
        "sh_dc": g[:, DC],
    }


def pixel_index(means: np.ndarray, camera: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """[M] flat source-pixel index and [M] bool inside-image mask."""
    px = source_pixels(means, camera)
    return torch.from_numpy(px.flat_index), torch.from_numpy(px.inside)


def gather(fmap: torch.Tensor, idx: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """[C, H, W] map -> [M, C] values at each Gaussian's pixel (0 outside the image)."""
    # Rows of a pixel-major copy: each Gaussian reads one contiguous run of C values.
    rows = fmap.reshape(fmap.shape[0], -1).T.contiguous()
    return rows.index_select(0, idx).masked_fill_(~inside[:, None], 0.0)


Renderer = Callable[[dict[str, torch.Tensor]], torch.Tensor]  # params -> [H, W, 3] image


def make_renderer(camera: Camera, sh_rest: torch.Tensor, eps2d: float = DEFAULT_EPS2D) -> Renderer:
    """Render parameters at ``camera`` with the bundled rasterizer; SH rest is held fixed."""
    from phgs_cli.raster import rasterize

    def render(p: dict[str, torch.Tensor]) -> torch.Tensor:
        sh = torch.cat([p["sh_dc"][:, None, :], sh_rest], dim=1)
        out = rasterize(
            p["means"], p["quats"], p["log_scales"], p["opacity_logits"], sh, camera, eps2d=eps2d
        )
        return out.image

    return render


def unroll(
    model: RefinerModel,
    params: dict[str, torch.Tensor],
    image: torch.Tensor,
    camera: Camera,
    idx: torch.Tensor,
    inside: torch.Tensor,
    refine_steps: int,
    render: Renderer,
    on_step: Callable[[int], None] | None = None,
) -> list[tuple[dict[str, torch.Tensor], torch.Tensor]]:
    """Run ``refine_steps`` (T) refinement steps.

    Args:
        params: ``means, quats, log_scales, opacity_logits, sh_dc`` tensors of the survivors.
        image: [H, W, 3] source image at the camera's size.
        idx, inside: from :func:`pixel_index`.
        render: source-view renderer.
        on_step: called with t after each step (progress display).

    Returns:
        For t = 1..T: the parameters after step t and their source-view render.
    """
    frame = Frame.of(params["means"], camera)
    g = normalise(params, frame)
    img_chw = image.permute(2, 0, 1)[None]
    feat_src = model.encoder(img_chw)[0]
    z = gather(feat_src, idx, inside)
    current = render(params)
    out = []
    for _ in range(refine_steps):
        feat_hat = model.encoder(current.permute(2, 0, 1)[None])[0]
        resid = torch.cat([img_chw[0] - current.permute(2, 0, 1), feat_src - feat_hat], dim=0)
        e = gather(resid, idx, inside)
        g, z = model.step(g, z, e)
        p = denormalise(g, frame)
        current = render(p)
        out.append((p, current))
        if on_step is not None:
            on_step(len(out))
    return out


def refinable_tensors(gs: GaussianSet) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """The refined parameters of ``gs`` as float32 tensors, and its fixed [N, K, 3] SH rest."""

    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))

    names = ("means", "quats", "log_scales", "opacity_logits", "sh_dc")
    return {k: t(getattr(gs, k)) for k in names}, t(gs.sh_rest)


def _source_psnr(render: torch.Tensor, image: torch.Tensor) -> float:
    """PSNR of a source-view render against the source image (clipped as evaluation clips)."""
    return psnr_of_mse(float(((render.clamp(0.0, 1.0) - image) ** 2).mean()))


def _finite(p: dict[str, torch.Tensor]) -> bool:
    return all(bool(torch.isfinite(v).all()) for v in p.values())


@dataclass
class RefineResult:
    """A refinement run: the step kept and the source-view renders it made anyway.

    Attributes:
        gaussians: the set at the step kept (the input itself when step 0 was best).
        render: [H, W, 3] its source-view render (unclipped).
        initial_render: [H, W, 3] the source-view render of the set as given.
        psnr_by_step: source-view PSNR of every step, step 0 first (-inf: non-finite).
        step_kept: index into ``psnr_by_step``.
    """

    gaussians: GaussianSet
    render: np.ndarray
    initial_render: np.ndarray
    psnr_by_step: list[float]
    step_kept: int


def refine_gaussians(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    model: RefinerModel,
    refine_steps: int = 4,
    eps2d: float = DEFAULT_EPS2D,
    on_step: Callable[[int], None] | None = None,
) -> RefineResult:
    """Refine a reduced set at inference and keep its best step (no autograd graph is kept).

    Every step's source-view render exists anyway, so the step returned is the one whose
    render is closest to the source image (PSNR), step 0 (the set as given) included: a
    refiner that only hurts leaves the set unchanged. Steps with non-finite parameters are
    never kept.

    Args:
        gs: the survivors.
        image: [H, W, 3] source image in [0, 1].
        camera: source camera at the image's size.
        model: a trained :class:`RefinerModel`.
        refine_steps: T, the most steps run.
        eps2d: rasterizer dilation.
        on_step: called with the step number after each step.

    Returns:
        The step kept (same layout, extras and order; SH rest unchanged) and the
        source-view renders made on the way.
    """
    from dataclasses import replace

    idx, inside = pixel_index(gs.means, camera)
    p, sh_rest = refinable_tensors(gs)
    render = make_renderer(camera, sh_rest, eps2d)
    img = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))
    model.eval()
    with torch.no_grad():
        first = render(p)
        results = [(p, first)]
        if refine_steps > 0:
            results += unroll(model, p, img, camera, idx, inside, refine_steps, render, on_step)
    scores = [_source_psnr(r, img) if _finite(q) else float("-inf") for q, r in results]
    best = int(np.argmax(scores))  # the earliest of equals: step 0 wins a tie
    final, last = results[best]
    if best == 0:
        return RefineResult(gs, last.numpy(), first.numpy(), scores, 0)

    def back(name, like):
        return final[name].numpy().astype(like.dtype, copy=False)

    out = replace(
        gs,
        means=back("means", gs.means),
        quats=back("quats", gs.quats),
        log_scales=back("log_scales", gs.log_scales),
        opacity_logits=back("opacity_logits", gs.opacity_logits),
        sh_dc=back("sh_dc", gs.sh_dc),
    )
    return RefineResult(out, last.numpy(), first.numpy(), scores, best)
