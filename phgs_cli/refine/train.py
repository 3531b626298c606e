"""Training the refiner (paper Sec. 3.3 and 4.1) on folders of scenes.

Per step and scene: a keep ratio from {0.25, 0.5, 0.75} (krMix), the set reduced to that ratio
(the IM sample, or the image-guided merge with ``reduction="merge"``), T drawn from {1..4};
loss ``sum_t 0.9^(T-t) (L_src(t) + lambda_tgt L_tgt(t))`` with
``L = MSE + 0.5 D-SSIM`` at the source view and at one random target view;
``lambda_tgt`` 0 -> 0.1 -> 0.5 over thirds of training; Adam, batch of scenes.
Checkpoints hold model, optimiser, step and RNG state so training resumes exactly
(safetensors with JSON metadata, :mod:`phgs_cli.refine.checkpoint`).
"""

from __future__ import annotations

import csv
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from phgs_cli.errors import PhgsError, UsageError
from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source, load_targets, scenes_of
from phgs_cli.reduce.prune import prune
from phgs_cli.refine.checkpoint import load_checkpoint, save_checkpoint
from phgs_cli.refine.losses import view_loss
from phgs_cli.refine.model import RefinerConfig, RefinerModel
from phgs_cli.refine.refine import make_renderer, pixel_index, unroll
from phgs_cli.refine.refine import refinable_tensors as tensors
from phgs_cli.refine.train_options import GAMMA, TrainOptions


@dataclass
class Scene:
    name: str
    gs: object
    image: torch.Tensor
    camera: object
    targets: list
    eps2d: float
    # Merged sets by keep ratio: the merge is deterministic and costs seconds, a step less.
    merged: dict = field(default_factory=dict)


def reduced(scene: Scene, keep: float, reduction: str, seed: int):
    """``scene``'s dense set reduced to ``floor(keep * N)`` by ``reduction`` (module doc)."""
    if reduction == "prune":
        return prune(scene.gs, scene.image.numpy(), scene.camera, keep, seed=seed)
    if keep not in scene.merged:
        from phgs_cli.reduce import merge_for_view
        from phgs_cli.reduce.sampling import keep_count

        m = keep_count(len(scene.gs), keep=keep)
        merged = merge_for_view(scene.gs, scene.image.numpy(), scene.camera, m)
        scene.merged[keep] = merged.gaussians
    return scene.merged[keep]


def load_scenes(data: str | Path) -> list[Scene]:
    """Every scene under ``data`` (a scene folder, a folder with manifest.json, or a manifest)."""
    from phgs_cli.raster import default_eps2d

    scenes = []
    for d in scenes_of(data):
        src = load_source(d)
        gs = read_gaussians(Path(d) / "dense.ply")
        views = load_targets(d)
        targets = [(torch.from_numpy(v.image.astype(np.float32)), v.camera) for v in views]
        img = torch.from_numpy(src.image.astype(np.float32))
        scenes.append(Scene(Path(d).name, gs, img, src.camera, targets, default_eps2d(gs)))
    if not scenes:
        raise PhgsError("no scenes found", data)
    return scenes


def lambda_tgt(step: int, total: int, schedule) -> float:
    third = min(2, 3 * step // max(total, 1))
    return schedule[third]


def scene_loss(
    model: RefinerModel, scene: Scene, keep: float, refine_steps: int, target_i: int,
    lam: float, seed: int, reduction: str = "prune",
) -> torch.Tensor:  # fmt: skip
    """The unrolled, step-weighted loss of one scene at one keep ratio."""
    kept = reduced(scene, keep, reduction, seed)
    p, sh_rest = tensors(kept)
    idx, inside = pixel_index(kept.means, scene.camera)
    render_src = make_renderer(scene.camera, sh_rest, scene.eps2d)
    tgt_img, tgt_cam = scene.targets[target_i]
    render_tgt = make_renderer(tgt_cam, sh_rest, scene.eps2d)
    outs = unroll(model, p, scene.image, scene.camera, idx, inside, refine_steps, render_src)
    loss = scene.image.new_zeros(())
    for t, (params, src_render) in enumerate(outs, start=1):
        term = view_loss(src_render, scene.image)
        if lam > 0:
            term = term + lam * view_loss(render_tgt(params), tgt_img)
        loss = loss + GAMMA ** (refine_steps - t) * term
    return loss


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, after the checkpoint of the last finished step was written."""

    def __init__(self, step: int, checkpoint: Path):
        super().__init__(step, checkpoint)
        self.step, self.checkpoint = step, checkpoint


def train(
    data: str | Path,
    out: str | Path,
    opts: TrainOptions,
    *,
    checkpoint: str | Path | None = None,
    resume: str | Path | None = None,
    log_csv: str | Path | None = None,
    val_data: str | Path | None = None,
    vgg: str | Path | None = None,
    init: str | Path | None = None,
    on_step: Callable[[int, float], None] | None = None,
    force: bool = False,
) -> dict:
    """Train a refiner and write its weights to ``out``.

    Every output (weights, checkpoint, log) is checked against every input and the others
    before any work; ``out`` and the log may exist when resuming, the checkpoint when it is
    the one resumed from, anything with ``force``.

    ``init`` starts from trained weights (fine-tuning, e.g. the bundled refiner on a user's own
    backbone outputs) with a fresh optimiser; the ablation switches of ``opts.config`` apply on
    top of the architecture read from the file. ``resume`` continues a checkpoint exactly.

    Returns:
        A summary: steps, wall time, final loss, validation curve.
    """
    from phgs_cli.refine.weights import save_refiner

    ckpt = Path(checkpoint) if checkpoint else Path(out).with_suffix(".ckpt")
    check_train_outputs(data, out, ckpt, log_csv, [resume, init, vgg, val_data], resume, force)
    torch.manual_seed(opts.seed)
    rng = random.Random(opts.seed)
    provenance: dict[str, str] = {}
    state = None
    if resume is not None:
        state = load_checkpoint(resume)
        # The layer sizes are the checkpoint's own (a widened model, say); the ablation
        # switches are this run's, as for --init.
        saved = _checkpoint_config(state, resume)
        model = RefinerModel(replace(opts.config, feat_dim=saved.feat_dim, hidden=saved.hidden))
        if state["step"] > opts.train_steps:
            raise UsageError(
                f"the checkpoint is at step {state['step']}, past --steps {opts.train_steps}: "
                f"pass --steps {state['step']} to write its weights, more to train on"
            )
    elif init is not None:
        model, init_file_meta = _init_model(init, opts.config)
    else:
        model = RefinerModel(opts.config)
    if vgg is not None:
        _load_vgg(model, vgg)
    scenes = load_scenes(data)
    val_scenes = load_scenes(val_data) if val_data else []
    opt = torch.optim.Adam(model.parameters(), lr=opts.lr)
    start = 0
    if state is not None:
        model.load_state_dict(state["model"], strict=True)
        try:
            opt.load_state_dict(state["optimizer"])
        except (ValueError, KeyError, TypeError, RuntimeError) as exc:
            raise PhgsError(f"checkpoint's optimiser state does not fit ({exc})", resume) from None
        # The checkpoint's optimiser state carries its own rate; the one asked for now wins,
        # so that a run can go on at a lower rate (Adam's moments are kept).
        for group in opt.param_groups:
            group["lr"] = opts.lr
        start = int(state["step"])
        try:
            rng.setstate(state["rng"])
            torch.set_rng_state(state["torch_rng"])
        except (ValueError, TypeError, RuntimeError) as exc:
            raise PhgsError(f"checkpoint's RNG state is corrupt ({exc})", resume) from None
    run_opts = {k: v for k, v in asdict(opts).items() if k != "config"}
    # Where the weights started: kept in every checkpoint, so a resumed fine-tune says so too.
    if init is not None:
        provenance = {
            "initialised_from": str(init),
            "initial_train_steps": init_file_meta.get("train_steps", "unknown"),
        }
    elif state is not None:
        saved = state.get("options") or {}
        keys = ("initialised_from", "initial_train_steps")
        provenance = {k: saved[k] for k in keys if k in saved}
    run_opts.update(provenance)
    log = _open_log(log_csv, resume is not None)
    t0 = time.perf_counter()
    last_ckpt = t0
    losses, curve = [], []
    model.train()
    stop = opts.train_steps
    if opts.run_steps is not None:
        stop = min(stop, start + opts.run_steps)
    # The last finished step and the RNG states it left: what Ctrl-C saves, so that resuming
    # repeats the interrupted step exactly (its half-done gradients are dropped).
    done = (start, rng.getstate(), torch.get_rng_state())
    try:
        for step in range(start, stop):
            total = _train_step(model, opt, scenes, rng, opts, step)
            done = (step + 1, rng.getstate(), torch.get_rng_state())
            losses.append(total)
            if log is not None:
                row = [step + 1, f"{time.perf_counter() - t0:.1f}", f"{total:.6f}"]
                log[1].writerow([*row, lambda_tgt(step, opts.train_steps, opts.lambda_tgt)])
                log[0].flush()
            if on_step is not None:
                on_step(step + 1, total)
            if opts.val_every and val_scenes and (step + 1) % opts.val_every == 0:
                curve.append(
                    {"step": step + 1, **validate(model, val_scenes, reduction=opts.reduction)}
                )
                model.train()
            if time.perf_counter() - last_ckpt > opts.checkpoint_every_s:
                save_checkpoint(ckpt, model, opt, done[0], done[1:], run_opts)
                last_ckpt = time.perf_counter()
    except KeyboardInterrupt:
        save_checkpoint(ckpt, model, opt, done[0], done[1:], run_opts)
        if log is not None:
            log[0].close()
        raise TrainingInterrupted(done[0], ckpt) from None
    save_checkpoint(ckpt, model, opt, stop, done[1:], run_opts)
    wall = time.perf_counter() - t0
    info = {
        "training_data": str(data),
        "training_scenes": len(scenes),
        "train_steps": stop,
        "batch": opts.batch,
        "lr": opts.lr,
        "keep_ratios": list(opts.keep_ratios),
        "reduction": opts.reduction,
        "train_seconds_this_run": round(wall, 1),
    }
    info.update(provenance)
    save_refiner(model, out, overwrite=force or resume is not None, **info)
    if log is not None:
        log[0].close()
    return {**info, "final_loss": losses[-1] if losses else None, "validation": curve}


def _train_step(model, opt, scenes, rng, opts: TrainOptions, step: int) -> float:
    """One optimiser step over ``opts.batch`` random draws; returns the mean loss."""
    lam = lambda_tgt(step, opts.train_steps, opts.lambda_tgt)
    opt.zero_grad()
    total = 0.0
    for _ in range(opts.batch):
        scene = rng.choice(scenes)
        keep = rng.choice(opts.keep_ratios)
        refine_steps = rng.randint(1, opts.max_refine_steps)
        target_i = rng.randrange(len(scene.targets))
        seed = rng.randrange(2**31)
        loss = scene_loss(model, scene, keep, refine_steps, target_i, lam, seed, opts.reduction)
        (loss / opts.batch).backward()
        total += float(loss.detach()) / opts.batch
    opt.step()
    return total


def validate(
    model: RefinerModel,
    scenes: list[Scene],
    keep: float = 0.5,
    refine_steps: int = 4,
    reduction: str = "prune",
):
    """Mean target-view PSNR at T=0 and T=refine_steps over ``scenes`` reduced to ``keep``."""
    from phgs_cli.evaluate.metrics import psnr

    model.eval()
    p0, p1 = [], []
    with torch.no_grad():
        for s in scenes:
            kept = reduced(s, keep, reduction, 0)
            p, sh_rest = tensors(kept)
            idx, inside = pixel_index(kept.means, s.camera)
            outs = unroll(model, p, s.image, s.camera, idx, inside, refine_steps,
                          make_renderer(s.camera, sh_rest, s.eps2d))  # fmt: skip
            final = outs[-1][0]
            for img, cam in s.targets:
                r = make_renderer(cam, sh_rest, s.eps2d)
                p0.append(psnr(r(p).numpy(), img.numpy()))
                p1.append(psnr(r(final).numpy(), img.numpy()))
    return {"psnr_t0": float(np.mean(p0)), f"psnr_t{refine_steps}": float(np.mean(p1)),
            "gain_db": float(np.mean(p1) - np.mean(p0))}  # fmt: skip


def check_train_outputs(data, out, ckpt, log, inputs, resume, force: bool) -> None:
    """Refuse outputs that are inputs (scene files included) or each other, before any work.

    Raises:
        OutputError: see :func:`phgs_cli.io.outputs.check_outputs`.
    """
    from phgs_cli.io.outputs import check_outputs, same_file

    ins = [p for p in inputs if p is not None]
    # Resuming rewrites the checkpoint it read (the usual way to train in chunks).
    if resume is not None and same_file(ckpt, resume):
        ins = [p for p in ins if p is not resume]
    data = Path(data)
    if data.is_file():
        ins.append(data)
    if data.exists():
        for d in scenes_of(data):
            ins += [d / "dense.ply", d / "source.png", d / "camera.json", d / "manifest.json"]
    resuming = resume is not None
    outs = [(out, "output", force or resuming), (ckpt, "checkpoint", force or resuming)]
    check_outputs(ins, [*outs, (log, "log", force or resuming)], force)


def _checkpoint_config(state: dict, path) -> RefinerConfig:
    """The checkpoint's architecture, with its tensors' shapes and values checked.

    Raises:
        WeightsError: a config out of bounds, tensors that do not fit it, NaN or Inf.
    """
    from phgs_cli.refine.weights import WeightsError, check_finite, check_shapes

    try:
        cfg = RefinerConfig.from_dict(state["config"])
    except ValueError as exc:
        raise WeightsError(f"checkpoint has no valid config ({exc})", path) from None
    got = {k: list(v.shape) for k, v in state["model"].items()}
    check_shapes(got, cfg.state_shapes(), "checkpoint's model tensors", path)
    check_finite(state["model"], "checkpoint's model tensors", path)
    return cfg


def _init_model(path: str | Path, cfg: RefinerConfig) -> tuple[RefinerModel, dict[str, str]]:
    """The refiner in ``path``, made trainable, with ``cfg``'s ablation switches."""
    from phgs_cli.refine.weights import WeightsError, load_refiner

    loaded, meta = load_refiner(path)
    if (loaded.cfg.feat_dim, loaded.cfg.hidden) != (cfg.feat_dim, cfg.hidden):
        raise WeightsError(
            f"weights have feat_dim {loaded.cfg.feat_dim} / hidden {loaded.cfg.hidden}, "
            f"training asks for {cfg.feat_dim} / {cfg.hidden}",
            path,
        )
    # The switches only zero inputs in RefinerModel.step, so the loaded model is reused.
    loaded.cfg = replace(loaded.cfg, use_hidden_state=cfg.use_hidden_state, use_error=cfg.use_error)
    loaded.requires_grad_(True)  # load_refiner freezes it for inference
    return loaded, meta


# torchvision's VGG-16 conv1_1 / conv1_2 -> the encoder's layers.
VGG_TENSORS = {
    "features.0.weight": "encoder.conv1.weight", "features.0.bias": "encoder.conv1.bias",
    "features.2.weight": "encoder.conv2.weight", "features.2.bias": "encoder.conv2.bias",
}  # fmt: skip


def load_state(path: str | Path, names=tuple(VGG_TENSORS)) -> dict[str, torch.Tensor]:
    """The tensors ``names`` of a .safetensors file (user-supplied VGG-16 weights).

    Only those tensors are read, so a whole VGG-16 file costs no more than its first layers.
    A pickle (a torchvision ``.pth``) is refused unread.

    Raises:
        PhgsError: missing, a pickle, not safetensors, truncated, or lacking a tensor.
    """
    from phgs_cli.io.tensorfile import load_tensors

    return load_tensors(path, list(names), what="VGG-16 weights file")


def _load_vgg(model: RefinerModel, path: str | Path) -> None:
    """Initialise the encoder from VGG-16 conv1_1 / conv1_2, shapes checked from the header.

    Raises:
        PhgsError: the file cannot be read, or its tensors have other shapes or NaN / Inf.
    """
    from phgs_cli.io.tensorfile import read_header, shapes
    from phgs_cli.refine.weights import check_finite

    got = shapes(read_header(path, "VGG-16 weights file"))
    want = model.cfg.state_shapes()
    for name, layer in VGG_TENSORS.items():
        if name in got and got[name] != want[layer]:
            raise PhgsError(
                f"VGG-16 weights do not fit the encoder: {name} is {got[name]} in the file, "
                f"the encoder needs {want[layer]}",
                path,
            )
    state = load_state(path)
    check_finite(state, "VGG-16 weights", path)
    model.encoder.load_vgg_conv1(state)


def _open_log(path, append: bool):
    if path is None:
        return None
    p = Path(path)
    new = not (append and p.exists())
    try:
        fh = open(p, "w" if new else "a", newline="")  # noqa: SIM115 - closed at the end of train
    except OSError as exc:
        from phgs_cli.errors import OutputError

        raise OutputError(f"cannot write the log: {exc.strerror}", p) from None
    w = csv.writer(fh)
    if new:
        w.writerow(["step", "seconds", "loss", "lambda_tgt"])
    return fh, w


__all__ = ["TrainOptions", "load_scenes", "train", "validate"]
