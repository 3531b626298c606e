"""Convert a pickle file you trust to the safetensors files phgs reads.

phgs never unpickles anything (a pickle can run code when loaded). This one-off tool does, so
run it only on files you made or trust:

- a training checkpoint of an older phgs (``torch.save`` of model, optimiser, step, RNG
  state) -> the safetensors checkpoint ``phgs train --resume`` reads;
- ``--state-dict``: a plain tensor dict such as torchvision's VGG-16 ``.pth`` (read with
  ``torch.load(weights_only=True)``, which builds only tensors and containers) -> a
  .safetensors file for ``phgs train --vgg``.

Usage::

    python scripts/convert_checkpoint.py --trust old.ckpt new.ckpt
    python scripts/convert_checkpoint.py --state-dict vgg16-397923af.pth vgg16.safetensors
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from phgs_cli.refine.checkpoint import load_checkpoint, write_checkpoint


def convert_checkpoint(src: Path, dst: Path) -> int:
    """Rewrite a trusted pickle checkpoint as safetensors; check the round trip; return step."""
    state = torch.load(src, weights_only=False, map_location="cpu")
    write_checkpoint(dst, state, overwrite=False)
    back = load_checkpoint(dst)
    for k, v in state["model"].items():
        if not torch.equal(back["model"][k], v):
            raise SystemExit(f"{dst}: model tensor {k} differs after conversion")
    for i, entry in state["optimizer"]["state"].items():
        for key, v in entry.items():
            if not torch.equal(torch.as_tensor(back["optimizer"]["state"][i][key]), v):
                raise SystemExit(f"{dst}: optimiser state {i}/{key} differs after conversion")
    if back["rng"] != state["rng"] or not torch.equal(back["torch_rng"], state["torch_rng"]):
        raise SystemExit(f"{dst}: RNG state differs after conversion")
    return int(back["step"])


def convert_state_dict(src: Path, dst: Path) -> int:
    """Rewrite a plain tensor dict (``state_dict`` key or the dict itself) as safetensors."""
    from safetensors.torch import save

    from phgs_cli.io.atomic import atomic_output

    state = torch.load(src, weights_only=True, map_location="cpu")
    state = state.get("state_dict", state)
    tensors = {k: v.contiguous() for k, v in state.items() if torch.is_tensor(v)}
    with atomic_output(dst) as fh:
        fh.write(save(tensors))
    return len(tensors)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    how = ap.add_mutually_exclusive_group(required=True)
    how.add_argument("--trust", action="store_true", help="unpickle SRC: a phgs checkpoint")
    how.add_argument("--state-dict", action="store_true", help="SRC is a plain tensor dict")
    args = ap.parse_args(argv)
    if args.trust:
        print(f"{args.dst}: checkpoint at step {convert_checkpoint(args.src, args.dst)}")
    else:
        print(f"{args.dst}: {convert_state_dict(args.src, args.dst)} tensors")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
