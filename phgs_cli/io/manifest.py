"""Batch manifests for ``phgs compact --manifest``: CSV or JSONL rows of scenes.

A row that does not parse or names bad paths is reported and skipped; the other rows still
run. Before any row runs, every row's output is checked against every row's inputs and the
earlier rows' outputs, so no row can overwrite what another reads or wrote.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from phgs_cli.errors import OutputError, PhgsError

COLUMNS = ("ply", "image", "camera", "output", "keep")
PATH_COLUMNS = ("ply", "image", "camera", "output")


def read_manifest(path: str | Path) -> list[dict]:
    """Rows ``{"row", "ply", "image", "camera", "output", "keep"}`` with paths made absolute
    relative to the manifest's folder. ``.jsonl`` files hold one JSON object a line; anything
    else is read as CSV with a header row. A UTF-8 byte-order mark is accepted.

    A row that cannot be used comes back as ``{"row", "error"}`` (plus ``ply`` where known)
    so the caller reports it and runs the others.

    Raises:
        PhgsError: the manifest is missing, unreadable, has no usable header, or no rows.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise PhgsError("no such manifest file", path) from None
    except IsADirectoryError:
        raise PhgsError("manifest is a folder", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PhgsError(f"cannot read manifest: {exc}", path) from None
    raw: list[tuple[int, object]] = []
    if path.suffix.lower() in (".jsonl", ".ndjson"):
        for i, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as exc:
                obj = f"not valid JSON ({exc.msg})"
            except (ValueError, RecursionError):
                obj = "not valid JSON (too deeply nested or a number too long)"
            if not isinstance(obj, (dict, str)):
                obj = "not a JSON object"
            raw.append((i, obj))
    else:
        reader = csv.DictReader(text.splitlines())
        try:
            fields = reader.fieldnames
        except csv.Error as exc:
            raise PhgsError(f"CSV header does not parse ({exc})", path) from None
        if fields is None or not {"ply", "image"} <= set(fields):
            raise PhgsError("CSV manifest needs a header row with at least ply and image", path)
        i = 1
        try:
            for i, obj in enumerate(reader, start=2):
                if None in obj:
                    obj = "has more values than the header has columns"
                elif None in obj.values():
                    obj = "has fewer values than the header has columns"
                raw.append((i, obj))
        except csv.Error as exc:
            raw.append((i + 1, f"does not parse as CSV ({exc})"))
    if not raw:
        raise PhgsError("manifest lists no scenes", path)
    return [_row(i, obj, path.parent) for i, obj in raw]


def _row(i: int, obj, base: Path) -> dict:
    """One manifest row, or ``{"row", "error"}`` saying what is wrong with it."""
    if isinstance(obj, str):
        return {"row": i, "error": obj}
    unknown = [str(k) for k in obj if k not in COLUMNS]
    if unknown:
        return {"row": i, "error": f"unknown column(s) {', '.join(sorted(unknown))}"}
    for req in ("ply", "image"):
        if not obj.get(req):
            return {"row": i, "error": f"missing {req}"}
    row: dict = {"row": i}
    for key in PATH_COLUMNS:
        v = obj.get(key)
        if v is not None and not isinstance(v, str):
            return {"row": i, "error": f"{key} must be a path (a string), got {json.dumps(v)}"}
        if v and "\0" in v:
            return {"row": i, "error": f"{key} holds a NUL character"}
        row[key] = str(base / v) if v else None
    keep = obj.get("keep")
    if keep in (None, ""):
        row["keep"] = None
    else:
        try:
            if isinstance(keep, bool):
                raise TypeError
            row["keep"] = float(keep)
        except (TypeError, ValueError, OverflowError):
            return {"row": i, "ply": row["ply"], "error": f"keep {keep!r} is not a number"}
    return row


def row_output(row: dict) -> str:
    """The output a row writes: its ``output``, or ``scene.compact.ply`` beside its .ply."""
    from phgs_cli.pipeline import default_output

    return row["output"] or str(default_output(row["ply"]))


def mark_conflicts(rows: list[dict]) -> None:
    """Set ``error`` on each row whose output is another row's input or an earlier row's
    output (compared as files), so it is reported and skipped rather than run."""
    from phgs_cli.io.outputs import same_file

    inputs = [
        (r["row"], r[k]) for r in rows if not r.get("error") for k in ("ply", "image", "camera")
    ]
    earlier: list[tuple[int, str]] = []
    for r in rows:
        if r.get("error"):
            continue
        out = row_output(r)
        clash = next(
            (f"output {out} is row {n}'s input" for n, p in inputs
             if p is not None and n != r["row"] and same_file(out, p)),
            None,
        ) or next(
            (f"output {out} is also row {n}'s output" for n, p in earlier if same_file(out, p)),
            None,
        )  # fmt: skip
        if clash:
            r["error"] = clash
        else:
            earlier.append((r["row"], out))


def check_manifest_report(manifest: str | Path, rows: list[dict], report: str | Path, force):
    """Refuse a ``--report`` path that is the manifest or any row's input or output.

    Raises:
        OutputError: it is, or it cannot be written.
    """
    from phgs_cli.io.outputs import check_output_path, same_file

    files = [manifest]
    for r in rows:
        if not r.get("error"):
            files += [r["ply"], r["image"], r["camera"], row_output(r)]
    for f in files:
        if f is not None and same_file(report, f):
            raise OutputError(f"report is {f}, a file the manifest reads or writes", report)
    check_output_path(report, force, "report")
