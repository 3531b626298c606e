"""ASCII PLY bodies, read.

Every element's rows are checked against the text before anything is allocated for them, and
a body holding more rows than the header declares is refused too, so a changed count cannot
pass as a shorter (or longer) scene.

Elements are parsed a chunk of lines at a time with numpy's C ``loadtxt``, which refuses a
row with one value too many or too few and an integer out of its type's range; a bad chunk
is re-read line by line to name the row and property. Lists of varying length are kept as
the element's raw text, written back verbatim (:mod:`phgs_cli.io.ply.write`).
"""

from __future__ import annotations

import io
import warnings

import numpy as np

from phgs_cli.errors import PlyError
from phgs_cli.io.ply.header import PLY_TYPES, PlyElement, PlyHeader, list_dtype

# Lines of an ASCII element parsed per loadtxt call: bounds its temporary token storage.
ASCII_CHUNK = 65536


def read_ascii(header: PlyHeader, body: bytes, path: str) -> None:
    """Fill ``element.data`` (or ``element.raw``) of every element from the text ``body``."""
    if header.newline == "\r":
        body = body.replace(b"\r", b"\n")
    lines = body.count(b"\n") + (0 if body.endswith(b"\n") else 1)
    declared = sum(e.count for e in header.elements)
    if declared > lines:
        raise PlyError(
            f"truncated body: the header declares {declared} rows but the body has only "
            f"{lines} lines",
            path,
        )
    pos = 0
    for el in header.elements:
        pos = _read_ascii_element(el, body, pos, path)
    if declared and not body[:pos].endswith(b"\n"):
        # A cut inside the last row leaves a shorter number that still parses.
        raise PlyError("the last row has no line break: a truncated file?", path)
    if body[pos:].strip():
        last = header.elements[-1].name if header.elements else "header"
        raise PlyError(
            f"the body holds more rows than the header declares (after element {last!r}): "
            "a row count does not match the data",
            path,
        )


def _after_lines(body: bytes, pos: int, n: int) -> int:
    """Offset after the next ``n`` lines from ``pos`` (the last may lack its newline)."""
    for _ in range(n):
        i = body.find(b"\n", pos)
        if i < 0:
            return len(body)
        pos = i + 1
    return pos


def _read_ascii_element(el: PlyElement, body: bytes, pos: int, path: str) -> int:
    if el.count == 0:
        el.data = np.empty(0, dtype=list_dtype(el, "=", {p.name: 0 for p in el.properties}))
        return pos
    lengths: dict[str, int] | None = {}
    if el.has_lists:
        first = body[pos : _after_lines(body, pos, 1)]
        lengths = _ascii_first_lengths(el, first.split())
    if lengths is not None:
        dt = list_dtype(el, "=", lengths)
        data = np.empty(el.count, dtype=dt)
        start = pos
        for r0 in range(0, el.count, ASCII_CHUNK):
            r = min(ASCII_CHUNK, el.count - r0)
            end = _after_lines(body, pos, r)
            rows = _loadtxt(body[pos:end], dt, r)
            if rows is None or (
                el.has_lists and not all((rows[f"{n}\nlen"] == k).all() for n, k in lengths.items())
            ):
                break
            data[r0 : r0 + r] = rows
            pos = end
        else:
            _check_float_range(el, data, body, start, path)
            el.data = data
            return pos
        pos = start
    # Varying list lengths, or a bad value: row by row, which names the row and property.
    start = pos
    for row in range(el.count):
        end = _after_lines(body, pos, 1)
        _check_ascii_row(el, body[pos:end].split(), row, path)
        pos = end
    if not el.has_lists:  # loadtxt refused a chunk that the row check accepts
        raise PlyError("malformed rows", path, element=el.name)
    el.raw, el.raw_format = body[start:pos], "ascii"
    return pos


def _loadtxt(text: bytes, dt: np.dtype, rows: int) -> np.ndarray | None:
    """``rows`` records of ``dt`` from ``text``, or None if any row does not parse."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" is checked below
            out = np.loadtxt(io.BytesIO(text), dtype=dt, comments=None, ndmin=1, encoding=None)
    except (ValueError, OverflowError):
        return None
    return out if len(out) == rows else None


def _ascii_first_lengths(el: PlyElement, tokens: list[bytes]) -> dict[str, int] | None:
    lengths, i = {}, 0
    for p in el.properties:
        if p.is_list:
            try:
                n = int(tokens[i])
            except (IndexError, ValueError):
                return None
            if n < 0 or i + 1 + n > len(tokens):  # the row-by-row check names the row
                return None
            lengths[p.name] = n
            i += 1 + n
        else:
            i += 1
    return lengths


def _ascii_value(tok: bytes, ply_type: str) -> None:
    """Raise ValueError unless ``tok`` is a value of ``ply_type``."""
    code = PLY_TYPES[ply_type]
    if b"_" in tok:  # Python reads 1_0 as 10; numpy and other PLY readers do not
        raise ValueError
    if code[0] in "iu":
        v = int(tok)
        info = np.iinfo(code)
        if not info.min <= v <= info.max:
            raise ValueError
    else:
        v = float(tok)
        if abs(v) == float("inf"):
            if tok.lstrip(b"+-").lower() not in (b"inf", b"infinity"):
                raise ValueError  # beyond the double range
        elif code == "f4" and abs(v) > float(np.finfo(np.float32).max) * (1 + 2**-24):
            raise ValueError


def _type_hint(ply_type: str) -> str:
    code = PLY_TYPES[ply_type]
    if code[0] in "iu":
        info = np.iinfo(code)
        return f"an integer {info.min}..{info.max}"
    return "a number" if code == "f8" else "a float32 number"


def _check_ascii_row(el: PlyElement, tokens: list[bytes], row: int, path: str) -> None:
    """Raise the PlyError that names what is wrong with one ASCII row, if anything."""

    def take(i: int, ply_type: str, prop: str, is_count: bool = False) -> int:
        """Check ``tokens[i]`` as a ``ply_type`` value; returns it as a list length."""
        if i >= len(tokens):
            raise PlyError(
                f"the row ends early ({len(tokens)} values)",
                path,
                element=el.name,
                row=row,
                prop=prop,
            )
        try:
            _ascii_value(tokens[i], ply_type)
            n = int(tokens[i]) if is_count else 0
            if n < 0:
                raise ValueError
        except ValueError:
            what = "a list length" if is_count else ply_type
            text = tokens[i].decode("ascii", "replace")
            raise PlyError(
                f"{text!r} is not {_type_hint(ply_type)} ({what})",
                path,
                element=el.name,
                row=row,
                prop=prop,
            ) from None
        return n

    i = 0
    for p in el.properties:
        if not p.is_list:
            take(i, p.type, p.name)
            i += 1
            continue
        n = take(i, p.list_count_type, p.name, is_count=True)
        for j in range(i + 1, i + 1 + n):
            take(j, p.type, p.name)
        i += 1 + n
    if i != len(tokens):
        raise PlyError(
            f"{len(tokens)} values, expected {i}: the row has {len(tokens) - i} too many",
            path,
            element=el.name,
            row=row,
        )


def _check_float_range(el: PlyElement, data: np.ndarray, body: bytes, start: int, path: str):
    """loadtxt turns a value beyond its type's range into inf; only a written inf may be."""
    for p in el.properties:
        if PLY_TYPES[p.type][0] != "f" or p.is_list:
            continue
        col = data[p.name]
        with np.errstate(invalid="ignore"):
            if np.isfinite(col.sum(dtype=np.float64)) or not np.isinf(col).any():
                continue
        bad = np.flatnonzero(np.isinf(col))
        pos = start
        done = 0
        for row in bad.tolist():
            pos = _after_lines(body, pos, row - done)
            done = row
            end = _after_lines(body, pos, 1)
            _check_ascii_row(el, body[pos:end].split(), row, path)
