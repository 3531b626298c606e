"""Training checkpoints as safetensors: tensors in the body, everything else as JSON metadata.

Tensors: ``model/NAME`` (the model's state dict), ``optimizer/I/KEY`` (the optimiser's
per-parameter state, Adam's moments and step counts) and ``torch_rng``. Metadata (JSON strings):
``step``, ``rng`` (Python's ``random`` state), ``config``, ``options`` and ``optimizer`` (its
param groups and any non-tensor state). Nothing is unpickled when a checkpoint is read.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from phgs_cli.errors import PhgsError
from phgs_cli.io.tensorfile import load_tensors, metadata, read_header

CHECKPOINT_FORMAT = "phgs-train-checkpoint"
CHECKPOINT_VERSION = "2"
CHECKPOINT_KEYS = ("model", "optimizer", "step", "rng", "torch_rng", "config")
_META_KEYS = ("step", "rng", "config", "optimizer")


def checkpoint_tensors(state: dict) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Split a checkpoint dict (``model``, ``optimizer``, ``step``, ``rng``, ``torch_rng``,
    ``config``, ``options``) into the tensors and the string metadata of the file."""
    tensors = {f"model/{k}": v.detach().contiguous() for k, v in state["model"].items()}
    opt = state["optimizer"]
    scalars: dict[str, dict] = {}
    for i, entry in opt["state"].items():
        for key, val in entry.items():
            if torch.is_tensor(val):
                tensors[f"optimizer/{i}/{key}"] = val.detach().contiguous()
            else:
                scalars.setdefault(str(i), {})[key] = val
    tensors["torch_rng"] = state["torch_rng"].contiguous()
    version, internal, gauss = state["rng"]
    meta = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "step": json.dumps(int(state["step"])),
        "rng": json.dumps([version, list(internal), gauss]),
        "config": json.dumps(state["config"]),
        "options": json.dumps(state.get("options", {})),
        "optimizer": json.dumps({"param_groups": opt["param_groups"], "state": scalars}),
    }
    return tensors, meta


def write_checkpoint(path: str | Path, state: dict, overwrite: bool = True) -> None:
    """Write a checkpoint dict (see :func:`checkpoint_tensors`) atomically."""
    from safetensors.torch import save

    from phgs_cli.io.atomic import atomic_output

    tensors, meta = checkpoint_tensors(state)
    blob = save(tensors, metadata=meta)
    with atomic_output(path, overwrite=overwrite) as fh:
        fh.write(blob)


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint written by :func:`write_checkpoint`, as the dict it was made from.

    Raises:
        PhgsError: the file is missing, a pickle (older phgs checkpoints; never unpickled),
            not safetensors, or lacks one of ``CHECKPOINT_KEYS``.
    """
    p = Path(path)
    if not p.exists():
        raise PhgsError("no such checkpoint", p)
    header = read_header(p, "checkpoint")
    meta = metadata(header)
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise PhgsError("not a training checkpoint (a safetensors file of something else)", p)
    if meta.get("format_version") != CHECKPOINT_VERSION:
        raise PhgsError(
            f"checkpoint format version {meta.get('format_version')!r}, "
            f"expected {CHECKPOINT_VERSION!r}",
            p,
        )
    missing = [k for k in _META_KEYS if k not in meta]
    if missing:
        raise PhgsError(f"not a training checkpoint (no {', '.join(missing)})", p)
    try:
        step = json.loads(meta["step"])
        version, internal, gauss = json.loads(meta["rng"])
        config = json.loads(meta["config"])
        options = json.loads(meta.get("options", "{}"))
        opt_meta = json.loads(meta["optimizer"])
        groups = opt_meta["param_groups"]
        scalars = opt_meta.get("state", {})
        if type(step) is not int or step < 0 or not isinstance(config, dict):
            raise ValueError
        rng = (int(version), tuple(int(v) for v in internal), gauss)
    except (ValueError, TypeError, KeyError, RecursionError):
        raise PhgsError("not a training checkpoint (its metadata does not parse)", p) from None
    tensors = load_tensors(p, what="checkpoint")
    if "torch_rng" not in tensors:
        raise PhgsError("not a training checkpoint (no torch_rng)", p)
    model = {k[6:]: v for k, v in tensors.items() if k.startswith("model/")}
    opt_state: dict[int, dict] = {}
    for k, v in tensors.items():
        if k.startswith("optimizer/"):
            _, i, key = k.split("/", 2)
            opt_state.setdefault(int(i), {})[key] = v
    for i, entry in scalars.items():
        opt_state.setdefault(int(i), {}).update(entry)
    for g in groups:
        if isinstance(g.get("betas"), list):
            g["betas"] = tuple(g["betas"])
    return {
        "model": model,
        "optimizer": {"state": opt_state, "param_groups": groups},
        "step": step,
        "rng": rng,
        "torch_rng": tensors["torch_rng"],
        "config": config,
        "options": options,
    }


def save_checkpoint(path: Path, model, opt, step: int, rngs: tuple, options: dict) -> None:
    """Write model, optimiser, ``step`` and ``rngs`` (Python and torch RNG states)."""
    write_checkpoint(
        path,
        {
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "rng": rngs[0],
            "torch_rng": rngs[1],
            "config": model.cfg.to_dict(),
            "options": options,
        },
    )


__all__ = ["CHECKPOINT_KEYS", "load_checkpoint", "save_checkpoint", "write_checkpoint"]
