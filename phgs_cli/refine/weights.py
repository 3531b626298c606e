"""Refiner weights: safetensors with architecture and version in the metadata, checked at load.

Imports torch only to save or load a model; the metadata is read without it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from phgs_cli.errors import PhgsError
from phgs_cli.io.tensorfile import metadata, read_header, shapes

if TYPE_CHECKING:
    from phgs_cli.refine.config import RefinerConfig
    from phgs_cli.refine.model import RefinerModel

ARCHITECTURE = "phgs-recurrent-refiner"
FORMAT_VERSION = "1"
# The bundled refiner for each reduction it learned to repair (phgs compact --method).
WEIGHTS_NAMES = {"prune": "refiner.safetensors", "merge": "refiner_merge.safetensors"}
# A default T above this is no measured default (the bundled refiner was trained at T <= 4);
# each step costs a render, so 100000 would run for days.
MAX_DEFAULT_STEPS = 64
# Metadata names of files written before training and refinement steps had names of their own.
LEGACY_KEYS = {"steps": "train_steps", "default_steps": "default_refine_steps"}


class WeightsError(PhgsError):
    """A weights file is missing, unreadable, or for another architecture or version."""


def default_weights_path(reduction: str = "prune") -> Path:
    """The bundled weights for ``reduction`` (``prune`` or ``merge``): package data when
    installed, ``weights/`` in a source checkout."""
    from importlib import resources

    name = WEIGHTS_NAMES[reduction]
    try:
        p = Path(str(resources.files("phgs_cli.weights") / name))
        if p.is_file():
            return p
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parents[2] / "weights" / name


def resolve_weights_path(path: str | Path | None, reduction: str = "prune") -> Path:
    """``path``, or the bundled weights for ``reduction`` when None; refused when not a file.

    Raises:
        WeightsError: no such file.
    """
    bundled = path is None
    path = default_weights_path(reduction) if bundled else Path(path)
    if not path.is_file():
        why = " (the refiner is not bundled here)" if bundled else ""
        raise WeightsError(f"no such weights file{why}", path)
    return path


def default_steps_for(ratio: float, meta: dict[str, str], path: str | Path | None = None) -> int:
    """The refinement steps ``phgs compact`` uses at keep ratio ``ratio`` when none are asked.

    The weights' ``default_refine_steps`` metadata is a JSON list of ``[max_ratio, T]`` pairs, in
    increasing ``max_ratio``: the first pair with ``ratio <= max_ratio`` gives T. Ratios above
    every pair, and weights without the entry (a user's own, never measured), get 0: prune
    only. The bundled weights record the ratios where refining measured better than pruning
    alone on the test scenes of both layouts (``weights/README.md``).

    Raises:
        WeightsError: the entry is not such a list.
    """
    raw = meta.get("default_refine_steps")
    if raw is None:
        return 0
    try:
        pairs = [(float(r), int(t)) for r, t in json.loads(raw)]
    except (TypeError, ValueError) as exc:
        raise WeightsError(
            f"weights metadata default_refine_steps is not [[ratio, T], ...] ({exc})", path
        ) from None
    for max_ratio, steps in pairs:
        if ratio <= max_ratio + 1e-9:
            if steps > MAX_DEFAULT_STEPS:
                raise WeightsError(
                    "weights metadata default_refine_steps asks for "
                    f"T = {steps} at r <= {max_ratio:g}; "
                    f"at most {MAX_DEFAULT_STEPS} (pass -T N to choose the steps)",
                    path,
                )
            return max(steps, 0)
    return 0


def save_refiner(model: RefinerModel, path: str | Path, overwrite: bool = False, **info) -> None:
    """Write ``model`` with its config and ``info`` (training data, train_steps, ...) as metadata;
    an existing ``path`` is replaced only with ``overwrite``."""
    from safetensors.torch import save

    from phgs_cli.io.atomic import atomic_output

    meta = {
        "architecture": ARCHITECTURE,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(model.cfg.to_dict()),
        **{k: v if isinstance(v, str) else json.dumps(v) for k, v in info.items()},
    }
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    blob = save(state, metadata=meta)
    with atomic_output(path, overwrite=overwrite) as fh:
        fh.write(blob)


def read_metadata(path: str | Path) -> dict[str, str]:
    """The string metadata of a safetensors file (no tensors are read, torch is not imported).

    Raises:
        WeightsError: missing, a pickle, or not a safetensors file.
    """
    return weights_metadata(_header(path))


def weights_metadata(header: dict) -> dict[str, str]:
    """A weights header's metadata, with the names of older files read as today's."""
    meta = metadata(header)
    for old, new in LEGACY_KEYS.items():
        if old in meta and new not in meta:
            meta[new] = meta.pop(old)
    return meta


def _header(path: str | Path) -> dict:
    try:
        return read_header(path, "weights file")
    except WeightsError:
        raise
    except PhgsError as exc:
        raise WeightsError(exc.message, path) from None


def load_refiner(path: str | Path | None = None) -> tuple[RefinerModel, dict[str, str]]:
    """Load a refiner; the architecture, version, config and every tensor's name and shape
    must match before the model is built, and every value must be finite.

    Raises:
        WeightsError: missing file, another architecture or version, a config out of
            bounds, mismatched tensors, or NaN / Inf weights.
    """
    from safetensors.torch import load_file

    from phgs_cli.refine.model import RefinerModel

    path = resolve_weights_path(path)
    cfg, meta = check_weights(path)
    model = RefinerModel(cfg)
    state = load_file(str(path))
    check_finite(state, "weights", path)
    model.load_state_dict(state, strict=True)
    model.eval()
    for prm in model.parameters():
        prm.requires_grad_(False)
    return model, meta


def check_weights(path: str | Path) -> tuple[RefinerConfig, dict[str, str]]:
    """The config and metadata of a weights file, checked from its header alone: the
    architecture, version, a config within bounds, and every tensor's name and shape.

    Raises:
        WeightsError: any of these is wrong (nothing is allocated before).
    """
    from phgs_cli.refine.config import RefinerConfig

    header = _header(path)
    meta = weights_metadata(header)
    if meta.get("architecture") != ARCHITECTURE:
        raise WeightsError(
            f"weights are for {meta.get('architecture')!r}, expected {ARCHITECTURE!r}", path
        )
    if meta.get("format_version") != FORMAT_VERSION:
        raise WeightsError(
            f"weights format version {meta.get('format_version')!r}, expected {FORMAT_VERSION!r}",
            path,
        )
    try:
        cfg = RefinerConfig.from_dict(json.loads(meta["config"]))
    except (KeyError, ValueError, RecursionError) as exc:
        raise WeightsError(f"weights metadata has no valid config ({exc})", path) from None
    check_shapes(shapes(header), cfg.state_shapes(), "weights", path)
    return cfg, meta


def check_shapes(got: dict, want: dict, what: str, path) -> None:
    """Refuse tensors whose names or shapes differ from ``want`` (before any is loaded).

    Raises:
        WeightsError: a tensor is missing, unexpected, or of another shape.
    """
    missing = [k for k in want if k not in got]
    extra = [k for k in got if k not in want]
    if missing or extra:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unexpected {', '.join(extra)}"] if extra else []
        )
        raise WeightsError(f"{what} do not fit the architecture: {'; '.join(parts)}", path)
    for k, shape in want.items():
        if list(got[k]) != list(shape):
            raise WeightsError(
                f"{what} do not fit the architecture: {k} is {list(got[k])} in the file, "
                f"the config needs {list(shape)}",
                path,
            )


def check_finite(state: dict, what: str, path) -> None:
    """Refuse tensors holding NaN or Inf (they would make every output NaN).

    Raises:
        WeightsError: one does.
    """
    import torch

    for k, v in state.items():
        if v.is_floating_point() and not torch.isfinite(v).all():
            raise WeightsError(f"{what} hold NaN or Inf values (in {k})", path)


_SHARED: dict[tuple, tuple] = {}


def load_refiner_shared(
    path: str | Path | None = None, reduction: str = "prune"
) -> tuple[RefinerModel, dict[str, str]]:
    """:func:`load_refiner` (the bundled weights for ``reduction`` when ``path`` is None),
    memoised per process for inference only.

    A batch process (a Dask worker, a sequential manifest run) compacts many scenes with one
    refiner; the cache key holds the file's size and mtime so edited weights are read again.
    The model is frozen: callers must not train it (``train`` loads its own with
    :func:`load_refiner`).

    Raises:
        WeightsError: as :func:`load_refiner`.
    """
    resolved = resolve_weights_path(path, reduction)
    st = resolved.stat()
    key = (str(resolved.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _SHARED:
        _SHARED.clear()  # one refiner a process: the weights are small, a batch uses one
        _SHARED[key] = load_refiner(resolved)
    return _SHARED[key]
