"""PLY bodies: binary (both byte orders) and ASCII, read and written.

Binary elements without list properties are read with one ``np.frombuffer`` after the file
size has been checked against the header, so a header that claims more rows than the file
holds is refused before anything is allocated for them.
"""

from __future__ import annotations

import io

import numpy as np

from phgs_cli.errors import PlyError
from phgs_cli.ply.header import FORMATS, PLY_TYPES, PlyElement, PlyHeader


def read_body(header: PlyHeader, buf: bytes | memoryview, offset: int, path: str) -> None:
    """Fill ``element.data`` for every element of ``header`` from ``buf[offset:]``."""
    if header.format == "ascii":
        _read_ascii(header, bytes(buf[offset:]), path)
        return
    order = FORMATS[header.format]
    pos = offset
    total = len(buf)
    for el in header.elements:
        if el.has_lists:
            pos = _read_binary_lists(el, buf, pos, order, path)
            continue
        dt = el.dtype(order)
        need = el.count * dt.itemsize
        have = total - pos
        if need > have:
            rows = have // dt.itemsize if dt.itemsize else 0
            raise PlyError(
                f"truncated body: the header declares {el.count} rows ({need} bytes) "
                f"but the file holds only {have} bytes for them (about {rows} rows)",
                path,
                element=el.name,
            )
        el.data = np.frombuffer(buf, dtype=dt, count=el.count, offset=pos)
        pos += need


def _read_binary_lists(el: PlyElement, buf, pos: int, order: str, path: str) -> int:
    """Slow path for elements with list properties (rare in Gaussian files)."""
    cols: dict[str, list] = {p.name: [] for p in el.properties}
    total = len(buf)
    for row in range(el.count):
        for p in el.properties:
            if p.is_list:
                ct = np.dtype(order + PLY_TYPES[p.list_count_type])
                if pos + ct.itemsize > total:
                    raise PlyError("truncated body", path, element=el.name, row=row, prop=p.name)
                n = int(np.frombuffer(buf, ct, 1, pos)[0])
                pos += ct.itemsize
                vt = np.dtype(order + PLY_TYPES[p.type])
                if n < 0 or pos + n * vt.itemsize > total:
                    raise PlyError("truncated body", path, element=el.name, row=row, prop=p.name)
                cols[p.name].append(np.frombuffer(buf, vt, n, pos).copy())
                pos += n * vt.itemsize
            else:
                vt = np.dtype(order + PLY_TYPES[p.type])
                if pos + vt.itemsize > total:
                    raise PlyError("truncated body", path, element=el.name, row=row, prop=p.name)
                cols[p.name].append(np.frombuffer(buf, vt, 1, pos)[0])
                pos += vt.itemsize
    el.data = {k: _as_column(v) for k, v in cols.items()}
    return pos


def _as_column(values: list) -> np.ndarray:
    if values and isinstance(values[0], np.ndarray):
        out = np.empty(len(values), dtype=object)
        out[:] = values
        return out
    return np.asarray(values)


def _read_ascii(header: PlyHeader, body: bytes, path: str) -> None:
    tokens = body.split()
    pos = 0
    for el in header.elements:
        if not el.has_lists:
            width = len(el.properties)
            need = el.count * width
            if need > len(tokens) - pos:
                raise PlyError(
                    f"truncated body: the header declares {el.count} rows of {width} values "
                    f"but only {max(0, (len(tokens) - pos) // max(width, 1))} full rows follow",
                    path,
                    element=el.name,
                )
            block = np.array(tokens[pos : pos + need], dtype="S").reshape(el.count, width)
            pos += need
            data = np.empty(el.count, dtype=el.dtype("<"))
            for j, p in enumerate(el.properties):
                try:
                    col = block[:, j].astype(np.float64)
                except ValueError:
                    raise PlyError(
                        "a value is not a number", path, element=el.name, prop=p.name
                    ) from None
                data[p.name] = col.astype(data.dtype[p.name])
            el.data = data
            continue
        cols: dict[str, list] = {p.name: [] for p in el.properties}
        for row in range(el.count):
            for p in el.properties:
                try:
                    if p.is_list:
                        n = int(tokens[pos])
                        vals = tokens[pos + 1 : pos + 1 + n]
                        if len(vals) != n:
                            raise IndexError
                        cols[p.name].append(
                            np.array(vals, dtype=np.float64).astype(PLY_TYPES[p.type])
                        )
                        pos += 1 + n
                    else:
                        cols[p.name].append(np.dtype(PLY_TYPES[p.type]).type(float(tokens[pos])))
                        pos += 1
                except IndexError:
                    raise PlyError(
                        "truncated body", path, element=el.name, row=row, prop=p.name
                    ) from None
                except ValueError:
                    raise PlyError(
                        "a value is not a number", path, element=el.name, row=row, prop=p.name
                    ) from None
        el.data = {k: _as_column(v) for k, v in cols.items()}


def write_body(header: PlyHeader, out) -> None:
    """Write every element's ``data`` to the binary stream ``out`` in the header's format."""
    if header.format == "ascii":
        _write_ascii(header, out)
        return
    order = FORMATS[header.format]
    for el in header.elements:
        write_element(el, out, order)


def write_element(el: PlyElement, out, order: str) -> None:
    """Write one element's ``data`` to ``out`` in binary byte ``order`` (``<`` or ``>``)."""
    if el.has_lists:
        for row in range(el.count):
            for p in el.properties:
                v = el.data[p.name][row]
                if p.is_list:
                    arr = np.asarray(v)
                    out.write(np.array(len(arr), order + PLY_TYPES[p.list_count_type]).tobytes())
                    out.write(arr.astype(order + PLY_TYPES[p.type]).tobytes())
                else:
                    out.write(np.array(v, order + PLY_TYPES[p.type]).tobytes())
        return
    dt = el.dtype(order)
    data = el.data
    if data.dtype != dt:
        data = data.astype(dt)
    out.write(np.ascontiguousarray(data))


def _fmt(type_code: str) -> str:
    # float32 needs 9 significant digits and float64 17 to read back to the same bits.
    return {"f4": "%.9g", "f8": "%.17g"}.get(type_code, "%d")


def _write_ascii(header: PlyHeader, out) -> None:
    nl = header.newline
    for el in header.elements:
        if not el.has_lists:
            if el.count == 0:
                continue
            fmts = [_fmt(PLY_TYPES[p.type]) for p in el.properties]
            cols = [el.data[p.name] for p in el.properties]
            table = np.empty((el.count, len(cols)), dtype=object)
            for j, c in enumerate(cols):
                table[:, j] = c.astype(np.float64) if fmts[j] != "%d" else c.astype(np.int64)
            buf = io.StringIO()
            np.savetxt(buf, table, fmt=fmts, delimiter=" ", newline=nl)
            out.write(buf.getvalue().encode("ascii"))
            continue
        for row in range(el.count):
            parts = []
            for p in el.properties:
                v = el.data[p.name][row]
                f = _fmt(PLY_TYPES[p.type])
                if p.is_list:
                    arr = np.asarray(v)
                    parts.append(str(len(arr)))
                    parts.extend(f % x for x in arr.tolist())
                else:
                    parts.append(f % v)
            out.write((" ".join(parts) + nl).encode("ascii"))
