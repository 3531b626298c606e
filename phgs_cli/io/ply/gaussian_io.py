"""Gaussian sets to and from PLY files, preserving the input's exact layout."""

from __future__ import annotations

import copy
import io
import os
import stat
from pathlib import Path

import numpy as np

from phgs_cli.errors import PlyError
from phgs_cli.gaussians import SH_REST_COUNTS, GaussianSet
from phgs_cli.io.atomic import atomic_output
from phgs_cli.io.ply import properties as P
from phgs_cli.io.ply.ascii import read_ascii
from phgs_cli.io.ply.binary import read_binary
from phgs_cli.io.ply.header import (
    FORMATS,
    MAX_HEADER_BYTES,
    PLY_TYPES,
    PlyElement,
    PlyHeader,
    PlyProperty,
    parse_header,
)
from phgs_cli.io.ply.write import write_body, write_element

VERTEX = "vertex"


def read_ply(path: str | Path) -> PlyHeader:
    """Read any PLY file into a header whose elements hold their data.

    Binary bodies are memory-mapped copy-on-write: arrays are writable, and the input file
    is never changed. Big-endian records are swapped to native order in place (in the private
    copy), so later passes need no second, swapped copy.

    Raises:
        PlyError: the file is missing, not a PLY file, or malformed or truncated.
    """
    path = str(path)
    try:
        with open(path, "rb") as fh:
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise PlyError("is not a regular file", path)
            header, offset = parse_header(fh.read(MAX_HEADER_BYTES), path)
            if header.format == "ascii":
                fh.seek(offset)
                body = fh.read()
            else:
                buf = np.memmap(fh, dtype=np.uint8, mode="c")
    except FileNotFoundError:
        raise PlyError("no such file", path) from None
    except IsADirectoryError:
        raise PlyError("is a folder, not a PLY file", path) from None
    except OSError as exc:
        raise PlyError(f"cannot read: {exc.strerror}", path) from None
    if header.format == "ascii":
        read_ascii(header, body, path)
        del body
    else:
        read_binary(header, path, buf, offset)
        for el in header.elements:
            if el.data is not None and el.data.dtype.names and el.count:
                el.data = _native(el.data)
    _check_sharp_elements(header, path)
    return header


def _native(data: np.ndarray) -> np.ndarray:
    """``data`` in native byte order, swapped in place where it is not."""
    native = np.dtype([(f, data.dtype.fields[f][0].newbyteorder("=")) for f in data.dtype.names])
    if native == data.dtype:
        return data
    data.byteswap(inplace=True)
    return data.view(native)


# SHARP elements the camera is read from: their values must be finite numbers.
_CAMERA_ELEMENTS = ("intrinsic", "extrinsic", "image_size")


def _check_sharp_elements(header: PlyHeader, path: str) -> None:
    for name in P.SHARP_ELEMENTS:
        el = header.element(name)
        if el is None or el.count == 0:
            continue
        if len(el.properties) != 1 or el.has_lists:
            raise PlyError(
                "a SHARP element holds one number per row: expected one property that is "
                f"not a list, found {len(el.properties)}",
                path,
                element=name,
            )
        col = el.data[el.properties[0].name]
        if name in _CAMERA_ELEMENTS and col.dtype.kind == "f" and not np.isfinite(col).all():
            row = int(np.flatnonzero(~np.isfinite(col))[0])
            raise PlyError(f"{col[row]} is not a finite number", path, element=name, row=row)


def _column(data, name: str) -> np.ndarray:
    col = data[name]
    # Native byte order so arithmetic and torch work; the value is unchanged.
    return col.astype(col.dtype.newbyteorder("=")) if col.dtype.byteorder == ">" else col


def as_matrix(data: np.ndarray) -> np.ndarray | None:
    """[N, P] native view of a structured array whose fields all share one type, else None.

    Gathering columns from this view is about twice as fast as stacking the fields.
    """
    types = {data.dtype.fields[f][0] for f in data.dtype.names}
    if len(types) != 1:
        return None
    (t,) = types
    if data.dtype.itemsize != t.itemsize * len(data.dtype.names):
        return None
    mat = data.view(t).reshape(len(data), len(data.dtype.names))
    return mat.astype(t.newbyteorder("=")) if t.byteorder == ">" else mat


def gaussians_from_ply(header: PlyHeader, path: str = "") -> GaussianSet:
    """Build a :class:`GaussianSet` from a parsed PLY (its ``vertex`` element)."""
    vertex = header.element(VERTEX)
    if vertex is None:
        raise PlyError("no 'vertex' element: not a Gaussian splatting file", path)
    if vertex.has_lists:
        raise PlyError("list properties are not supported for Gaussians", path, element=VERTEX)
    names = [p.name for p in vertex.properties]
    missing = [n for n in P.REQUIRED if n not in names]
    if missing:
        raise PlyError(f"missing required properties: {', '.join(missing)}", path, element=VERTEX)
    if vertex.count == 0:
        raise PlyError("the file holds zero Gaussians", path, element=VERTEX)
    for p in vertex.properties:
        if P.is_gaussian_property(p.name) and PLY_TYPES[p.type][0] != "f":
            raise PlyError(
                f"is {p.type}: Gaussian parameters must be float or double",
                path,
                element=VERTEX,
                prop=p.name,
            )
    rest_idx = sorted(i for i in (P.f_rest_index(n) for n in names) if i is not None)
    n_rest = len(rest_idx)
    if n_rest % 3 or n_rest // 3 not in SH_REST_COUNTS.values() or rest_idx != list(range(n_rest)):
        raise PlyError(
            f"{n_rest} f_rest properties do not form SH degree 1, 2 or 3 (expected 9, 24 or 45 "
            "named f_rest_0 upwards)",
            path,
            element=VERTEX,
        )
    k = n_rest // 3
    data = vertex.data
    _clamp_opaque(header, data, path)

    matrix = as_matrix(data)

    def stack(cols) -> np.ndarray:
        if matrix is not None:
            idx = [names.index(c) for c in cols]
            if idx == list(range(idx[0], idx[0] + len(idx))):
                return matrix[:, idx[0] : idx[0] + len(idx)]  # adjacent columns: a view
            return matrix[:, idx]
        return np.stack([_column(data, c) for c in cols], axis=1)

    n = vertex.count
    if k:
        # Channel-major on disk: [N, 3, K] -> [N, K, 3], a view when the bands are adjacent
        # (consumers that need contiguous memory copy; stats and subsets never do).
        sh_rest = stack([f"f_rest_{i}" for i in range(3 * k)]).reshape(n, 3, k).transpose(0, 2, 1)
    else:
        sh_rest = np.zeros((n, 0, 3), dtype=_column(data, "f_dc_0").dtype)
    extra = {nm: _column(data, nm) for nm in names if not P.is_gaussian_property(nm)}
    return GaussianSet(
        means=stack(P.MEANS),
        quats=stack(P.ROTS),
        log_scales=stack(P.SCALES),
        opacity_logits=_column(data, P.OPACITY),
        sh_dc=stack(P.SH_DC),
        sh_rest=sh_rest,
        extra=extra,
        header=header,
        layout=P.detect_layout([e.name for e in header.elements], n_rest),
    )


# Stored for fully opaque splats by converters that write sigmoid^-1(1) = +inf.
OPAQUE_LOGIT = float(np.finfo(np.float32).max)


def _clamp_opaque(header: PlyHeader, data: np.ndarray, path: str) -> None:
    """Read a +inf opacity logit as the largest finite float32 one, and say so.

    Changed in the (private, writable) records, so stats, compact and a write all see the
    same finite value.
    """
    col = data[P.OPACITY]
    with np.errstate(invalid="ignore", over="ignore"):
        if np.isfinite(col.sum(dtype=np.float64)):
            return
    opaque = np.isposinf(col)
    n = int(opaque.sum())
    if n:
        col[opaque] = OPAQUE_LOGIT
        header.warnings.append(
            f"{path}: {n} opacity logits are +inf (fully opaque); read as {OPAQUE_LOGIT:.9g}, "
            "the largest finite float32"
        )


def read_gaussians(path: str | Path) -> GaussianSet:
    """Read a Gaussian splatting .ply (INRIA or SHARP layout, any PLY format)."""
    return gaussians_from_ply(read_ply(path), str(path))


def _vertex_values(gs: GaussianSet, name: str) -> np.ndarray:
    k = gs.sh_rest.shape[1]
    if name in P.MEANS:
        return gs.means[:, P.MEANS.index(name)]
    if name in P.SH_DC:
        return gs.sh_dc[:, P.SH_DC.index(name)]
    if name == P.OPACITY:
        return gs.opacity_logits
    if name in P.SCALES:
        return gs.log_scales[:, P.SCALES.index(name)]
    if name in P.ROTS:
        return gs.quats[:, P.ROTS.index(name)]
    idx = P.f_rest_index(name)
    if idx is not None:
        return gs.sh_rest[:, idx % k, idx // k]
    return gs.extra[name]


def to_ply_header(gs: GaussianSet, *, fill: bool = True) -> PlyHeader:
    """The header (with data) that writes ``gs`` in its source file's layout.

    Properties keep the source's order and types; ``f_rest`` bands that ``gs`` no longer has
    and extras it dropped (``--drop-normals``) are left out; counts follow ``len(gs)``.
    A set with no source header gets the INRIA layout, binary little-endian float32.
    With ``fill=False`` the vertex element's ``data`` stays None (see :func:`vertex_rows`).
    """
    k = gs.sh_rest.shape[1]
    if gs.header is None:
        names = P.default_vertex_properties(k, normals=False)
        names += [n for n in gs.extra if n not in names]
        header = PlyHeader("binary_little_endian", "1.0", [], [])
        props = [PlyProperty(n, "float") for n in names]
        vertex = PlyElement(VERTEX, len(gs), props)
        header.elements.append(vertex)
        header.layout.append(("element", 0))
    else:
        header = copy.copy(gs.header)
        header.elements = [copy.copy(e) for e in gs.header.elements]
        header.layout = list(gs.header.layout)
        vertex = header.element(VERTEX)
        keep = []
        for p in vertex.properties:
            idx = P.f_rest_index(p.name)
            if idx is not None and idx >= 3 * k:
                continue
            if not P.is_gaussian_property(p.name) and p.name not in gs.extra:
                continue
            keep.append(p)
        present = {p.name for p in keep}
        keep += [PlyProperty(n, "float") for n in gs.extra if n not in present]
        vertex.properties = keep
        vertex.count = len(gs)
    vertex.data = vertex_rows(gs, vertex, 0, len(gs), "=") if fill else None
    _update_counts(header, len(gs))
    return header


def vertex_rows(gs: GaussianSet, vertex: PlyElement, start: int, stop: int, order: str):
    """Records ``start:stop`` of the vertex element of :func:`to_ply_header` for ``gs``."""
    data = np.empty(stop - start, dtype=vertex.dtype(order))
    for p in vertex.properties:
        data[p.name] = _vertex_values(gs, p.name)[start:stop]
    return data


def _update_counts(header: PlyHeader, n: int) -> None:
    """Counts that extra elements carry: SHARP's ``frame`` element is ``[1, N]``."""
    frame = header.element("frame")
    if frame is not None and frame.data is not None and not frame.has_lists and frame.count == 2:
        data = np.array(frame.data, copy=True)
        field = frame.properties[0].name
        data[field][1] = n
        frame.data = data


def write_gaussians(gs: GaussianSet, path: str | Path, *, format: str | None = None) -> int:
    """Write ``gs`` to ``path`` atomically in its source layout.

    Args:
        gs: the Gaussians.
        path: destination; replaced only once the whole file is written.
        format: override the PLY format (``ascii``, ``binary_little_endian``,
            ``binary_big_endian``); default: the source's.

    Returns:
        The number of bytes written.
    """
    fmt = format or (gs.header.format if gs.header is not None else "binary_little_endian")
    header = to_ply_header(gs, fill=fmt == "ascii")
    header.format = fmt
    with atomic_output(path) as fh:
        fh.write(header.to_bytes())
        if fmt == "ascii":
            write_body(header, fh)
        else:
            # Records are built and written a chunk at a time: the output is never held
            # in memory twice (compacting stays within a few times the input's size).
            order = FORMATS[fmt]
            for el in header.elements:
                if el.name != VERTEX:
                    write_element(el, fh, order)
                    continue
                for start in range(0, el.count, WRITE_CHUNK):
                    stop = min(el.count, start + WRITE_CHUNK)
                    fh.write(vertex_rows(gs, el, start, stop, order))
    return os.path.getsize(path)


WRITE_CHUNK = 16384


def binary_file_bytes(header: PlyHeader, n: int) -> int:
    """Bytes of the binary PLY file of ``header`` with ``n`` vertices: the header's text at
    that count, ``n`` vertex records and every other element as :func:`write_gaussians`
    writes it.

    Raises:
        ValueError: an ASCII header (its size depends on the values).
    """
    if header.format == "ascii":
        raise ValueError("an ASCII PLY file's size depends on its values")
    sized = copy.copy(header)
    sized.elements = [copy.copy(e) for e in header.elements]
    vertex = sized.element(VERTEX)
    vertex.count = n
    others = io.BytesIO()  # list rows vary in length: as written
    fixed = 0
    for el in sized.elements:
        if el.name == VERTEX:
            continue
        if el.has_lists:
            write_element(el, others, FORMATS[header.format])
        else:
            fixed += el.count * el.dtype().itemsize
    body = n * vertex.dtype().itemsize + fixed + len(others.getvalue())
    return len(sized.to_bytes()) + body


def file_bytes(gs: GaussianSet, n: int, *, format: str | None = None) -> int | None:
    """Bytes :func:`write_gaussians` writes for ``n`` Gaussians with the properties, header
    and extra elements of ``gs`` (``format`` as there); None for ASCII, whose size depends
    on the values."""
    fmt = format or (gs.header.format if gs.header is not None else "binary_little_endian")
    if fmt == "ascii":
        return None
    header = to_ply_header(gs.subset(np.arange(min(1, len(gs)))), fill=False)
    header.format = fmt
    return binary_file_bytes(header, n)
