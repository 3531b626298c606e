"""Binary PLY bodies (both byte orders), read.

Every element's rows are checked against the file before anything is allocated for them, and
a body holding more than the header declares is refused too, so a changed count cannot pass
as a shorter (or longer) scene.

Binary elements without list properties, and elements whose lists all have one length
(``face`` lists of 3, or of 0), are memory-mapped: by plyfile where it can parse the header,
else by numpy directly (the same mapping). Lists of varying length are scanned row by row
and kept as the element's raw bytes, written back verbatim (:mod:`phgs_cli.io.ply.write`).
"""

from __future__ import annotations

import struct

import numpy as np

from phgs_cli.errors import PlyError
from phgs_cli.io.ply.header import FORMATS, PLY_TYPES, PlyElement, PlyHeader, list_dtype

# Longer headers are not handed to plyfile (see read_binary).
PLYFILE_MAX_HEADER = 65536
# Bytes at the start of a binary body tested for being plain text.
TEXT_PROBE = 4096
_TEXT_BYTES = np.zeros(256, dtype=bool)
_TEXT_BYTES[[9, 10, 13, 32]] = True
_TEXT_BYTES[33:127] = True


def read_binary(header: PlyHeader, path: str, buf: np.ndarray, offset: int) -> None:
    """Fill ``element.data`` (or ``element.raw``) of every element from ``buf[offset:]``.

    Args:
        header: the parsed header (binary format).
        path: the file, for messages and for plyfile's mapping.
        buf: [file size] uint8, the whole file (a copy-on-write map or an owned buffer).
        offset: where the body starts.
    """
    order = FORMATS[header.format]
    total = len(buf)
    pos = offset
    mapped: list[tuple[PlyElement, np.dtype, int]] = []
    probed = False
    for el in header.elements:
        if not probed and el.count and any(PLY_TYPES[p.type][1] != "1" for p in el.properties):
            # Bytes of 1-byte properties may all be printable; wider values practically never.
            _refuse_text_body(header, buf, pos, path)
            probed = True
        lengths = _first_row_lengths(el, buf, pos, order, path) if el.has_lists else {}
        dt = list_dtype(el, order, lengths) if lengths is not None else None
        if dt is not None and (not el.has_lists or _lists_have_lengths(el, buf, pos, dt, lengths)):
            need = el.count * dt.itemsize
            if need > total - pos:
                raise _truncated(el, need, total - pos, dt.itemsize, path)
            mapped.append((el, dt, pos))
            pos += need
        else:
            end = _scan_lists(el, buf, pos, order, path)
            el.raw, el.raw_format = buf[pos:end], header.format
            pos = end
    if pos < total:
        last = header.elements[-1].name if header.elements else "header"
        raise PlyError(
            f"the body holds {total - pos} bytes more than the header declares (after "
            f"element {last!r}): a row count does not match the data",
            path,
        )
    # plyfile drops a list's count field, which a verbatim write needs, and reads a header
    # a byte at a time (0.6 s for 1 MB of comments): own mapping there.
    lists = any(e.has_lists for e in header.elements)
    arrays = None if lists or offset > PLYFILE_MAX_HEADER else _plyfile_arrays(path, header)
    for el, dt, start in mapped:
        if arrays is not None:
            el.data = arrays[el.name]
        else:
            el.data = np.frombuffer(buf, dtype=dt, count=el.count, offset=start)


def _plyfile_arrays(path: str, header: PlyHeader) -> dict | None:
    """Each element's records as plyfile maps them, or None where plyfile cannot.

    plyfile's header parser is stricter than the PLY spec in places (``obj_info`` after an
    element) and cannot map an empty element at the end of a file; phgs maps the same bytes
    itself there. The file was checked against the header already, so a disagreement only
    means plyfile is not used, never that the file is accepted.
    """
    import plyfile

    try:
        ply = plyfile.PlyData.read(path, mmap="c")
    except (plyfile.PlyParseError, ValueError, OSError, UnicodeDecodeError):
        return None
    out = {}
    for el in header.elements:
        try:
            data = ply[el.name].data
        except KeyError:
            return None
        if len(data) != el.count or data.dtype.names != tuple(p.name for p in el.properties):
            return None
        out[el.name] = data
    return out


def _refuse_text_body(header: PlyHeader, buf: np.ndarray, offset: int, path: str) -> None:
    """A binary header over a text body would be read as garbage values: refused."""
    probe = np.asarray(buf[offset : offset + TEXT_PROBE])
    if probe.size >= 16 and _TEXT_BYTES[probe].all():
        raise PlyError(
            f"the header says {header.format} but the body is plain text (an ASCII body "
            "with a binary header?)",
            path,
        )


def _first_row_lengths(
    el: PlyElement, buf, pos: int, order: str, path: str
) -> dict[str, int] | None:
    """The list lengths of the element's first row, or None where they cannot be read.

    Raises:
        PlyError: a first row whose list runs past the end of the file (a count that is
            really a value, ``property list uint double opacity``): refused here, before
            a row dtype with that length is built (numpy refuses absurd ones untidily).
    """
    lengths: dict[str, int] = {}
    if el.count == 0:
        return {p.name: 0 for p in el.properties if p.is_list}
    for p in el.properties:
        vt = np.dtype(order + PLY_TYPES[p.type])
        if not p.is_list:
            pos += vt.itemsize
            continue
        ct = np.dtype(order + PLY_TYPES[p.list_count_type])
        if pos + ct.itemsize > len(buf):
            return None
        n = int(np.frombuffer(buf, ct, 1, pos)[0])
        if n < 0:
            return None
        left = len(buf) - pos - ct.itemsize
        if n * vt.itemsize > left:
            raise PlyError(
                f"list length {n} needs {n * vt.itemsize} bytes but the file holds only "
                f"{left} after it (a wrong list count type, or a truncated file?)",
                path,
                element=el.name,
                row=0,
                prop=p.name,
            )
        if n > np.iinfo(np.int32).max:  # beyond a dtype's shape: the row-by-row scan
            return None
        lengths[p.name] = n
        pos += ct.itemsize + n * vt.itemsize
    return lengths


def _lists_have_lengths(el: PlyElement, buf, pos: int, dt: np.dtype, lengths) -> bool:
    """Whether every row's lists have the first row's lengths (one vectorised pass)."""
    if el.count * dt.itemsize > len(buf) - pos:
        return False
    rows = np.frombuffer(buf, dtype=dt, count=el.count, offset=pos)
    return all(bool((rows[f"{name}\nlen"] == n).all()) for name, n in lengths.items())


_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I"}


def _scan_lists(el: PlyElement, buf, pos: int, order: str, path: str) -> int:
    """End offset of an element whose lists vary in length, checked row by row."""
    steps = []
    min_row = 0
    for p in el.properties:
        size = np.dtype(PLY_TYPES[p.type]).itemsize
        if p.is_list:
            code = PLY_TYPES[p.list_count_type]
            fmt = struct.Struct(order + _STRUCT[code])
            steps.append((p.name, fmt, size))
            min_row += fmt.size
        else:
            steps.append((p.name, None, size))
            min_row += size
    total = len(buf)
    # Every row takes at least min_row bytes: a huge count is refused before the loop.
    if el.count * min_row > total - pos:
        raise _truncated(el, el.count * min_row, total - pos, min_row, path)
    mv = memoryview(buf)
    for row in range(el.count):
        for name, fmt, size in steps:
            if fmt is None:
                pos += size
                continue
            if pos + fmt.size > total:
                raise PlyError("truncated body", path, element=el.name, row=row, prop=name)
            (n,) = fmt.unpack_from(mv, pos)
            if n < 0:
                raise PlyError(
                    f"negative list length {n}", path, element=el.name, row=row, prop=name
                )
            pos += fmt.size + n * size
        if pos > total:
            raise PlyError("truncated body", path, element=el.name, row=row)
    return pos


def _truncated(el: PlyElement, need: int, have: int, itemsize: int, path: str) -> PlyError:
    rows = have // itemsize if itemsize else 0
    return PlyError(
        f"truncated body: the header declares {el.count} rows ({need} bytes) "
        f"but the file holds only {have} bytes for them (about {rows} rows)",
        path,
        element=el.name,
    )
