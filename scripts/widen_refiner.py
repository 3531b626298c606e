"""Widen a refiner checkpoint's hidden layer without changing what it computes.

A capacity experiment for the refiner: f_theta's
hidden layer grows from the checkpoint's width to ``--hidden``; the new units get freshly
initialised input weights and zero output weights, so the widened model's updates equal the
old model's exactly (checked here on random inputs before anything is written), and Adam's
moments of the new entries start at zero. ``phgs train --resume`` then goes on from it at the
checkpoint's step with the new width.

Usage::

    python scripts/widen_refiner.py refiner.ckpt w256.ckpt --hidden 256
    phgs train mix.json --out w256.safetensors --steps 2600 --run-steps 120 \\
        --resume w256.ckpt --checkpoint w256.ckpt
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch

from phgs_cli.refine.checkpoint import load_checkpoint, write_checkpoint
from phgs_cli.refine.model import RefinerConfig, RefinerModel


def widen(state: dict, hidden: int, seed: int = 0) -> dict:
    """A copy of the checkpoint ``state`` with f_theta ``hidden`` wide (>= the current width)."""
    old_cfg = RefinerConfig(**state["config"])
    if hidden < old_cfg.hidden:
        raise SystemExit(f"--hidden {hidden} is narrower than the checkpoint's {old_cfg.hidden}")
    h = old_cfg.hidden
    torch.manual_seed(seed)
    wide = RefinerModel(replace(old_cfg, hidden=hidden))
    new = wide.state_dict()
    for key, val in state["model"].items():
        if key in ("update.fc1.weight", "update.fc1.bias"):
            new[key][:h] = val  # rows h.. keep nn.Linear's initialisation
        elif key == "update.fc2.weight":
            new[key].zero_()
            new[key][:, :h] = val
        else:
            new[key].copy_(val)
    out = dict(state, model=new, config=replace(old_cfg, hidden=hidden).to_dict())
    # Adam's state is keyed by the position in model.parameters(), the same in both models.
    shapes = [p.shape for p in wide.parameters()]
    opt = {**state["optimizer"], "state": {}}
    for i, s in state["optimizer"]["state"].items():
        s = dict(s)
        for key in ("exp_avg", "exp_avg_sq"):
            grown = torch.zeros(shapes[i])
            grown[tuple(slice(0, n) for n in s[key].shape)] = s[key]
            s[key] = grown
        opt["state"][i] = s
    out["optimizer"] = opt
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--hidden", type=int, required=True)
    args = ap.parse_args(argv)
    state = load_checkpoint(args.checkpoint)
    out = widen(state, args.hidden)
    before = RefinerModel(RefinerConfig(**state["config"]))
    before.load_state_dict(state["model"])
    after = RefinerModel(RefinerConfig(**out["config"]))
    after.load_state_dict(out["model"])
    x = torch.randn(4096, before.cfg.local_dim)
    diff = (before.update(x) - after.update(x)).abs().max().item()
    if diff != 0.0:
        raise SystemExit(f"widened model differs from the original by {diff}")
    write_checkpoint(args.out, out, overwrite=False)
    print(f"{args.out}: hidden {before.cfg.hidden} -> {args.hidden} at step {out['step']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
