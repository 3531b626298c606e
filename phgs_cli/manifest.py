"""Batch manifests for ``phgs compact --manifest``: CSV or JSONL rows of scenes."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from phgs_cli.errors import PhgsError

COLUMNS = ("ply", "image", "camera", "output", "keep")


def read_manifest(path: str | Path) -> list[dict]:
    """Rows ``{"row", "ply", "image", "camera", "output", "keep"}`` with paths made absolute
    relative to the manifest's folder. ``.jsonl`` files hold one JSON object a line; anything
    else is read as CSV with a header row.

    Raises:
        PhgsError: the manifest is missing, malformed, or a row lacks ply or image.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise PhgsError("no such manifest file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PhgsError(f"cannot read manifest: {exc}", path) from None
    raw: list[tuple[int, dict]] = []
    if path.suffix.lower() in (".jsonl", ".ndjson"):
        for i, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as exc:
                raise PhgsError(f"line {i} is not valid JSON ({exc.msg})", path) from None
            if not isinstance(obj, dict):
                raise PhgsError(f"line {i} is not a JSON object", path)
            raw.append((i, obj))
    else:
        reader = csv.DictReader(text.splitlines())
        if reader.fieldnames is None or not {"ply", "image"} <= set(reader.fieldnames):
            raise PhgsError("CSV manifest needs a header row with at least ply and image", path)
        for i, obj in enumerate(reader, start=2):
            raw.append((i, obj))
    if not raw:
        raise PhgsError("manifest lists no scenes", path)
    base = path.parent
    rows = []
    for i, obj in raw:
        unknown = set(obj) - set(COLUMNS)
        if unknown:
            raise PhgsError(f"row {i}: unknown column(s) {', '.join(sorted(unknown))}", path)
        for req in ("ply", "image"):
            if not obj.get(req):
                raise PhgsError(f"row {i}: missing {req}", path)
        row = {"row": i}
        for key in ("ply", "image", "camera", "output"):
            v = obj.get(key)
            row[key] = str(base / v) if v else None
        keep = obj.get("keep")
        if keep in (None, ""):
            row["keep"] = None
        else:
            try:
                row["keep"] = float(keep)
            except (TypeError, ValueError):
                raise PhgsError(f"row {i}: keep {keep!r} is not a number", path) from None
        rows.append(row)
    return rows
