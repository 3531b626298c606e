"""``phgs train``: train the recurrent refiner on folders of scenes."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from phgs_cli.cli.console import err, print_json, stderr_console
from phgs_cli.cli.options import ForceOpt, JsonOpt, QuietOpt, SeedOpt
from phgs_cli.refine.train_options import TrainOptions

_DEFAULTS = TrainOptions()


def train(
    data: Annotated[
        Path, typer.Argument(help="Scene folder, folder with manifest.json, or manifest.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Weights to write (.safetensors).")],
    steps: Annotated[
        int,
        typer.Option(
            "--train-steps", "--steps", help="Optimiser steps in all (--steps: the same)."
        ),
    ] = _DEFAULTS.train_steps,
    batch: Annotated[int, typer.Option("--batch", help="Scenes per step.")] = _DEFAULTS.batch,
    run_steps: Annotated[
        int | None,
        typer.Option("--run-steps", help="Stop this run after N steps (continue with --resume)."),
    ] = None,
    lr: Annotated[
        float, typer.Option("--lr", help="Adam learning rate (also for a resumed run).")
    ] = _DEFAULTS.lr,
    keep: Annotated[
        list[float] | None,
        typer.Option(
            "--keep",
            help="Keep ratios to draw from (repeat; default krMix "
            + " ".join(map(str, _DEFAULTS.keep_ratios))
            + ").",
        ),
    ] = None,
    reduction: Annotated[
        str,
        typer.Option(
            "--reduction",
            help="What the refiner learns to repair: prune (the paper's IM sample) or merge "
            "(phgs compact's default reduction).",
        ),
    ] = _DEFAULTS.reduction,
    resume: Annotated[
        Path | None, typer.Option("--resume", help="Checkpoint to resume from.")
    ] = None,
    checkpoint: Annotated[
        Path | None, typer.Option("--checkpoint", help="Checkpoint path (default OUT.ckpt).")
    ] = None,
    checkpoint_every: Annotated[
        float, typer.Option("--checkpoint-every", help="Seconds between checkpoints.")
    ] = _DEFAULTS.checkpoint_every_s,
    log: Annotated[Path | None, typer.Option("--log", help="CSV log of the loss per step.")] = None,
    val: Annotated[Path | None, typer.Option("--val", help="Validation scenes.")] = None,
    val_every: Annotated[
        int, typer.Option("--val-every", help="Steps between validations.")
    ] = _DEFAULTS.val_every,
    init: Annotated[
        Path | None,
        typer.Option("--init", help="Start from trained weights (fine-tune), fresh optimiser."),
    ] = None,
    vgg: Annotated[
        Path | None,
        typer.Option("--vgg", help="Initialise the encoder from VGG-16 weights (features.0/2)."),
    ] = None,
    no_hidden_state: Annotated[
        bool, typer.Option("--no-hidden-state", help="Ablation: no hidden state Z.")
    ] = False,
    no_error: Annotated[
        bool, typer.Option("--no-error", help="Ablation: no source-view error feature.")
    ] = False,
    seed: SeedOpt = _DEFAULTS.seed,
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
    force: ForceOpt = False,
) -> int:
    """Train the refiner (krMix, T from 1..4, MSE + 0.5 D-SSIM at source and target views).

    Example: phgs train bench/train --out my.safetensors --train-steps 2000 --log train.csv
    """
    from phgs_cli.errors import UsageError
    from phgs_cli.refine.model import RefinerConfig
    from phgs_cli.refine.train import TrainingInterrupted
    from phgs_cli.refine.train import train as run_train
    from phgs_cli.refine.train_options import KEEP_RATIOS

    if init is not None and resume is not None:
        raise UsageError("--init and --resume exclude each other (a checkpoint holds the weights)")
    if steps < 1 or batch < 1:
        raise UsageError("--train-steps and --batch must be at least 1")
    if run_steps is not None and run_steps < 1:
        raise UsageError(f"--run-steps must be at least 1, got {run_steps}")
    if not (math.isfinite(lr) and lr > 0):
        raise UsageError(f"--lr must be a positive number, got {lr}")
    if not (math.isfinite(checkpoint_every) and checkpoint_every >= 0):
        raise UsageError(f"--checkpoint-every must be seconds >= 0, got {checkpoint_every}")
    if val_every < 0:
        raise UsageError(f"--val-every must be >= 0, got {val_every}")
    ratios = tuple(keep) if keep else KEEP_RATIOS
    if any(not 0 < r <= 1 for r in ratios):
        raise UsageError("--keep ratios must be in (0, 1]")
    cfg = RefinerConfig(use_hidden_state=not no_hidden_state, use_error=not no_error)
    opts = TrainOptions(
        train_steps=steps, batch=batch, lr=lr, keep_ratios=ratios, seed=seed,
        checkpoint_every_s=checkpoint_every, val_every=val_every, config=cfg, run_steps=run_steps,
        reduction=reduction,
    )  # fmt: skip
    show = not (quiet or json_out) and err.is_terminal
    if show:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        progress = Progress(
            TextColumn("train"), BarColumn(), MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]:.4f}"), TimeRemainingColumn(),
            console=stderr_console(),
        )  # fmt: skip
        task = progress.add_task("train", total=steps, loss=float("nan"))
        progress.start()

        def on_step(step: int, loss: float) -> None:
            progress.update(task, completed=step, loss=loss)
    elif not (quiet or json_out):
        # Piped stderr (background runs): a log line every 10 steps instead of a bar.
        def on_step(step: int, loss: float) -> None:
            if step % 10 == 0 or step == steps:
                err.print(f"train: step {step}/{steps} loss {loss:.4f}")
    else:
        on_step = None
    try:
        try:
            summary = run_train(
                data, out, opts, checkpoint=checkpoint, resume=resume, log_csv=log,
                val_data=val, vgg=vgg, init=init, on_step=on_step, force=force,
            )  # fmt: skip
        finally:
            if show:
                progress.stop()
    except TrainingInterrupted as stop:
        sys.stderr.write(
            f"phgs: interrupted after step {stop.step} of {steps}; checkpoint written to "
            f"{stop.checkpoint} (continue with --resume {stop.checkpoint})\n"
        )
        raise typer.Exit(130) from None
    if json_out:
        print_json(summary)
    elif not quiet:
        loss = summary["final_loss"]
        how = "no steps this run" if loss is None else f"final loss {loss:.4f}"
        # One line however long the path: logs and tests read it whole.
        err.print(f"wrote {out}: {summary['train_steps']} training steps, {how}", soft_wrap=True)
        for v in summary["validation"]:
            err.print(f"  step {v['step']}: validation gain {v['gain_db']:+.3f} dB")
    return 0
