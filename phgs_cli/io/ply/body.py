"""PLY bodies: binary (both byte orders) and ASCII, read and written.

Every element's rows are checked against the file before anything is allocated for them, and
a body holding more than the header declares is refused too, so a changed count cannot pass
as a shorter (or longer) scene.

- Binary elements without list properties, and elements whose lists all have one length
  (``face`` lists of 3, or of 0), are memory-mapped: by plyfile where it can parse the header,
  else by numpy directly (the same mapping). Lists of varying length are scanned row by row
  and kept as the element's raw bytes, written back verbatim.
- ASCII elements are parsed a chunk of lines at a time with numpy's C ``loadtxt``, which
  refuses a row with one value too many or too few and an integer out of its type's range;
  a bad chunk is re-read line by line to name the row and property.
"""

from __future__ import annotations

import io
import struct
import warnings

import numpy as np

from phgs_cli.errors import PlyError
from phgs_cli.io.ply.header import FORMATS, PLY_TYPES, PlyElement, PlyHeader

# Lines of an ASCII element parsed per loadtxt call: bounds its temporary token storage.
ASCII_CHUNK = 65536
# Longer headers are not handed to plyfile (see read_binary).
PLYFILE_MAX_HEADER = 65536
# Bytes at the start of a binary body tested for being plain text.
TEXT_PROBE = 4096
_TEXT_BYTES = np.zeros(256, dtype=bool)
_TEXT_BYTES[[9, 10, 13, 32]] = True
_TEXT_BYTES[33:127] = True


def list_dtype(el: PlyElement, order: str, lengths: dict[str, int]) -> np.dtype:
    """Row dtype of ``el`` when each list property ``p`` holds ``lengths[p]`` values.

    A list's count is the field ``"<name>\\nlen"`` (plyfile's naming) before its values.
    """
    fields = []
    for p in el.properties:
        if p.is_list:
            fields.append((f"{p.name}\nlen", order + PLY_TYPES[p.list_count_type]))
            fields.append((p.name, order + PLY_TYPES[p.type], (lengths[p.name],)))
        else:
            fields.append((p.name, order + PLY_TYPES[p.type]))
    return np.dtype(fields)


def _truncated(el: PlyElement, need: int, have: int, itemsize: int, path: str) -> PlyError:
    rows = have // itemsize if itemsize else 0
    return PlyError(
        f"truncated body: the header declares {el.count} rows ({need} bytes) "
        f"but the file holds only {have} bytes for them (about {rows} rows)",
        path,
        element=el.name,
    )


# ---------------------------------------------------------------------------------- binary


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


# ----------------------------------------------------------------------------------- ASCII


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


# ---------------------------------------------------------------------------------- writing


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
