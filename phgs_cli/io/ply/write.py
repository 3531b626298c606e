"""PLY bodies written: binary in either byte order, or ASCII.

Elements read as arrays are written from their ``data``; elements kept as raw bytes or text
(lists of varying length) are copied verbatim where the format is unchanged, else converted
row by row.
"""

from __future__ import annotations

import io

import numpy as np

from phgs_cli.io.ply.header import FORMATS, PLY_TYPES, PlyElement, PlyHeader


def element_rows(el: PlyElement) -> list[list]:
    """Every row of an element kept as raw bytes, as lists of values per property."""
    if el.raw_format == "ascii":
        out = []
        for line in bytes(el.raw).splitlines():
            tokens, i, row = line.split(), 0, []
            if not tokens:
                continue
            for p in el.properties:
                if p.is_list:
                    n = int(tokens[i])
                    row.append(np.array(tokens[i + 1 : i + 1 + n], dtype=np.float64))
                    i += 1 + n
                else:
                    row.append(float(tokens[i]))
                    i += 1
            out.append(row)
        return out
    order = FORMATS[el.raw_format]
    buf, pos, out = bytes(el.raw), 0, []
    for _ in range(el.count):
        row = []
        for p in el.properties:
            vt = np.dtype(order + PLY_TYPES[p.type])
            if p.is_list:
                ct = np.dtype(order + PLY_TYPES[p.list_count_type])
                n = int(np.frombuffer(buf, ct, 1, pos)[0])
                pos += ct.itemsize
                row.append(np.frombuffer(buf, vt, n, pos))
                pos += n * vt.itemsize
            else:
                row.append(np.frombuffer(buf, vt, 1, pos)[0])
                pos += vt.itemsize
        out.append(row)
    return out


def write_body(header: PlyHeader, out) -> None:
    """Write every element's ``data`` to the binary stream ``out`` in the header's format."""
    if header.format == "ascii":
        _write_ascii(header, out)
        return
    order = FORMATS[header.format]
    for el in header.elements:
        write_element(el, out, order)


def write_element(el: PlyElement, out, order: str) -> None:
    """Write one element's rows to ``out`` in binary byte ``order`` (``<`` or ``>``)."""
    if el.data is None and el.raw is not None:
        if el.raw_format != "ascii" and FORMATS[el.raw_format] == order:
            out.write(el.raw)
            return
        for row in element_rows(el):
            for p, v in zip(el.properties, row, strict=True):
                if p.is_list:
                    arr = np.asarray(v)
                    out.write(np.array(len(arr), order + PLY_TYPES[p.list_count_type]).tobytes())
                    out.write(arr.astype(order + PLY_TYPES[p.type]).tobytes())
                else:
                    out.write(np.array(v, order + PLY_TYPES[p.type]).tobytes())
        return
    data = el.data
    dt = np.dtype([(f, data.dtype.fields[f][0].newbyteorder(order)) for f in data.dtype.names])
    if data.dtype != dt:
        data = data.astype(dt)
    out.write(np.ascontiguousarray(data))


def _fmt(type_code: str) -> str:
    # float32 needs 9 significant digits and float64 17 to read back to the same bits.
    return {"f4": "%.9g", "f8": "%.17g"}.get(type_code, "%d")


def _write_ascii(header: PlyHeader, out) -> None:
    nl = header.newline
    for el in header.elements:
        if el.count == 0:
            continue
        if el.data is None and el.raw is not None:
            if el.raw_format == "ascii":
                raw = bytes(el.raw)
                out.write(raw if raw.endswith(b"\n") else raw + nl.encode())
                continue
            for row in element_rows(el):
                parts = []
                for p, v in zip(el.properties, row, strict=True):
                    f = _fmt(PLY_TYPES[p.type])
                    if p.is_list:
                        arr = np.asarray(v)
                        parts.append(str(len(arr)))
                        parts.extend(f % x for x in arr.tolist())
                    else:
                        parts.append(f % v)
                out.write((" ".join(parts) + nl).encode("ascii"))
            continue
        fmts, cols = [], []
        for f in el.data.dtype.names:
            col = el.data[f].reshape(el.count, -1)
            code = el.data.dtype.fields[f][0].base.str[1:]
            fmts += [_fmt(code)] * col.shape[1]
            cols.append(col)
        table = np.empty((el.count, len(fmts)), dtype=object)
        j = 0
        for c in cols:
            is_float = c.dtype.kind == "f"
            table[:, j : j + c.shape[1]] = c.astype(np.float64 if is_float else np.int64)
            j += c.shape[1]
        buf = io.StringIO()
        np.savetxt(buf, table, fmt=fmts, delimiter=" ", newline=nl)
        out.write(buf.getvalue().encode("ascii"))
