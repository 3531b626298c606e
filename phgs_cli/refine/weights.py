"""Refiner weights: safetensors with architecture and version in the metadata, checked at load.

Imports torch only to save or load a model; the metadata is read without it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from phgs_cli.errors import PhgsError

if TYPE_CHECKING:
    from phgs_cli.refine.model import RefinerModel

ARCHITECTURE = "phgs-recurrent-refiner"
FORMAT_VERSION = "1"
WEIGHTS_NAME = "refiner.safetensors"


class WeightsError(PhgsError):
    """A weights file is missing, unreadable, or for another architecture or version."""


def default_weights_path() -> Path:
    """The bundled weights: package data when installed, ``weights/`` in a source checkout."""
    from importlib import resources

    try:
        p = Path(str(resources.files("phgs_cli.weights") / WEIGHTS_NAME))
        if p.is_file():
            return p
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parents[2] / "weights" / WEIGHTS_NAME


def resolve_weights_path(path: str | Path | None) -> Path:
    """``path``, or the bundled weights when None; refused when it is not a file.

    Raises:
        WeightsError: no such file.
    """
    bundled = path is None
    path = default_weights_path() if bundled else Path(path)
    if not path.is_file():
        why = " (the refiner is not bundled here)" if bundled else ""
        raise WeightsError(f"no such weights file{why}", path)
    return path


def default_steps_for(ratio: float, meta: dict[str, str], path: str | Path | None = None) -> int:
    """The refinement steps ``phgs compact`` uses at keep ratio ``ratio`` when none are asked.

    The weights' ``default_steps`` metadata is a JSON list of ``[max_ratio, T]`` pairs, in
    increasing ``max_ratio``: the first pair with ``ratio <= max_ratio`` gives T. Ratios above
    every pair, and weights without the entry (a user's own, never measured), get 0: prune
    only. The bundled weights record the ratios where refining measured better than pruning
    alone on the test scenes of both layouts (``weights/README.md``).

    Raises:
        WeightsError: the entry is not such a list.
    """
    raw = meta.get("default_steps")
    if raw is None:
        return 0
    try:
        pairs = [(float(r), int(t)) for r, t in json.loads(raw)]
    except (TypeError, ValueError) as exc:
        raise WeightsError(
            f"weights metadata default_steps is not [[ratio, T], ...] ({exc})", path
        ) from None
    for max_ratio, steps in pairs:
        if ratio <= max_ratio + 1e-9:
            return max(steps, 0)
    return 0


def save_refiner(model: RefinerModel, path: str | Path, **info) -> None:
    """Write ``model`` with its config and ``info`` (training data, steps, ...) as metadata."""
    from safetensors.torch import save_file

    from phgs_cli.atomic import atomic_output

    meta = {
        "architecture": ARCHITECTURE,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(model.cfg.to_dict()),
        **{k: v if isinstance(v, str) else json.dumps(v) for k, v in info.items()},
    }
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    save_file(state, str(tmp), metadata=meta)
    with atomic_output(path) as fh:
        fh.write(tmp.read_bytes())
    tmp.unlink()


def read_metadata(path: str | Path) -> dict[str, str]:
    """The string metadata of a safetensors file (no tensors are read, torch is not imported).

    Raises:
        WeightsError: missing or not a safetensors file.
    """
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="np") as f:
            return dict(f.metadata() or {})
    except FileNotFoundError:
        raise WeightsError("no such weights file", path) from None
    except Exception as exc:  # safetensors raises its own error types
        raise WeightsError(f"not a safetensors weights file ({exc})", path) from None


def load_refiner(path: str | Path | None = None) -> tuple[RefinerModel, dict[str, str]]:
    """Load a refiner; the architecture, version and every tensor name must match exactly.

    Raises:
        WeightsError: missing file, another architecture or version, or mismatched tensors.
    """
    from safetensors.torch import load_file

    from phgs_cli.refine.model import RefinerConfig, RefinerModel

    path = resolve_weights_path(path)
    meta = read_metadata(path)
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
        cfg = RefinerConfig(**json.loads(meta["config"]))
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise WeightsError(f"weights metadata has no valid config ({exc})", path) from None
    model = RefinerModel(cfg)
    try:
        model.load_state_dict(load_file(str(path)), strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise WeightsError(f"weights do not fit the architecture: {first}", path) from None
    model.eval()
    for prm in model.parameters():
        prm.requires_grad_(False)
    return model, meta


_SHARED: dict[tuple, tuple] = {}


def load_refiner_shared(path: str | Path | None = None) -> tuple[RefinerModel, dict[str, str]]:
    """:func:`load_refiner`, memoised per process for inference only.

    A batch process (a Dask worker, a sequential manifest run) compacts many scenes with one
    refiner; the cache key holds the file's size and mtime so edited weights are read again.
    The model is frozen: callers must not train it (``train`` loads its own with
    :func:`load_refiner`).

    Raises:
        WeightsError: as :func:`load_refiner`.
    """
    resolved = resolve_weights_path(path)
    st = resolved.stat()
    key = (str(resolved.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _SHARED:
        _SHARED.clear()  # one refiner a process: the weights are small, a batch uses one
        _SHARED[key] = load_refiner(resolved)
    return _SHARED[key]
