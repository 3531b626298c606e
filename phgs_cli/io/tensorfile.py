"""Tensor files from users: safetensors only, checked before anything is loaded.

A pickle (``torch.save``, ``.pth``, old phgs checkpoints) can run code when loaded, so every
option that takes a tensor file (``--resume``, ``--init``, ``--vgg``, ``--weights``) reads
safetensors, whose header is plain JSON, and refuses a pickle by its first bytes without
ever unpickling it.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

from phgs_cli.errors import PhgsError

# A safetensors header is JSON; even a large model's is a few hundred KB.
MAX_HEADER_BYTES = 100 * 1024 * 1024
CONVERT_HINT = "convert a file you trust with scripts/convert_checkpoint.py"
_DTYPE_BYTES = {
    "BOOL": 1, "U8": 1, "I8": 1, "F8_E5M2": 1, "F8_E4M3": 1, "I16": 2, "U16": 2, "F16": 2,
    "BF16": 2, "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8,
}  # fmt: skip


def is_pickle(head: bytes) -> bool:
    """Whether the first bytes are a pickle stream or torch's zip-of-pickle format.

    After ``PROTO n`` comes an opcode, and no opcode is ``00``: the length prefix of a
    safetensors header (``80 02 00 ...``, truncated, say) is not taken for a pickle.
    """
    if head[:4] == b"PK\x03\x04":
        return True
    proto = len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5
    return proto and (len(head) < 3 or head[2] != 0)


def read_header(path: str | Path, what: str = "tensor file") -> dict:
    """The parsed safetensors header ``{name: {"dtype", "shape", "data_offsets"}, ...}``.

    Only the header is read. The ``__metadata__`` entry, if present, is kept as it is.

    Raises:
        PhgsError: missing, a folder, a pickle, or not a well-formed safetensors file (a
            header that does not parse, tensors that do not fit the file).
    """
    p = Path(path)
    if not p.exists():
        raise PhgsError(f"no such {what}", p)
    if not p.is_file():
        raise PhgsError(f"{what} is not a regular file", p)
    size = p.stat().st_size
    try:
        with open(p, "rb") as fh:
            head = fh.read(9)
            # The header length can itself begin 80 02..80 05 like a pickle (a header of
            # 640, 896, 1152 or 1408 bytes), so the safetensors reading is tried first.
            n = struct.unpack("<Q", head[:8])[0] if len(head) >= 8 else -1
            plausible = 0 < n <= min(MAX_HEADER_BYTES, size - 8) and head[8:9] == b"{"
            if not plausible and is_pickle(head):
                raise PhgsError(
                    f"{what} is a pickle (torch.save) file; phgs never unpickles files "
                    f"(they can run code): {CONVERT_HINT}",
                    p,
                )
            if len(head) < 8:
                raise PhgsError(f"not a safetensors {what} (only {len(head)} bytes)", p)
            if n > min(MAX_HEADER_BYTES, size - 8):
                raise PhgsError(f"not a safetensors {what} (bad header length)", p)
            fh.seek(8)
            raw = fh.read(n)
    except OSError as exc:
        raise PhgsError(f"cannot read {what}: {exc.strerror}", p) from None
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise PhgsError(f"not a safetensors {what} (its header is not JSON)", p) from None
    if not isinstance(header, dict):
        raise PhgsError(f"not a safetensors {what} (its header is not a JSON object)", p)
    data_bytes = size - 8 - n
    for name, info in header.items():
        if name == "__metadata__":
            continue
        _check_entry(p, what, name, info, data_bytes)
    return header


def _check_entry(p: Path, what: str, name: str, info, data_bytes: int) -> None:
    ok = (
        isinstance(info, dict)
        and info.get("dtype") in _DTYPE_BYTES
        and isinstance(info.get("shape"), list)
        and all(type(d) is int and d >= 0 for d in info["shape"])
        and isinstance(info.get("data_offsets"), list)
        and len(info["data_offsets"]) == 2
        and all(type(o) is int for o in info["data_offsets"])
    )
    if not ok:
        raise PhgsError(f"not a safetensors {what} (bad entry for tensor {name!r})", p)
    a, b = info["data_offsets"]
    need = math.prod(info["shape"]) * _DTYPE_BYTES[info["dtype"]]
    if not 0 <= a <= b <= data_bytes or b - a != need:
        raise PhgsError(
            f"truncated or corrupt {what}: tensor {name!r} {info['shape']} does not fit the file",
            p,
        )


def metadata(header: dict) -> dict[str, str]:
    """The string metadata of a parsed header (empty when there is none)."""
    meta = header.get("__metadata__") or {}
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        return {}
    return meta


def shapes(header: dict) -> dict[str, list[int]]:
    """Tensor name -> shape of a parsed header."""
    return {k: v["shape"] for k, v in header.items() if k != "__metadata__"}


def load_tensors(path: str | Path, names: list[str] | None = None, what: str = "tensor file"):
    """Torch tensors of a safetensors file (all, or only ``names``), after :func:`read_header`.

    Raises:
        PhgsError: as :func:`read_header`, or a listed tensor is absent.
    """
    from safetensors import safe_open

    header = read_header(path, what)
    keys = list(shapes(header)) if names is None else names
    missing = [k for k in keys if k not in header]
    if missing:
        raise PhgsError(f"{what} lacks {', '.join(missing)}", path)
    try:
        with safe_open(str(path), framework="pt") as f:
            return {k: f.get_tensor(k) for k in keys}
    except Exception as exc:  # safetensors raises its own error types
        raise PhgsError(f"not a safetensors {what} ({exc})", path) from None
