"""PLY header: parse and write back byte for byte.

The header is kept as an ordered list of lines so that comments and ``obj_info`` lines stay
where the input had them; only ``element`` count lines and property lines are regenerated
from the element table when a file is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phgs_cli.errors import PlyError

# PLY type names (both spellings) -> numpy type character codes.
PLY_TYPES: dict[str, str] = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}

FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class PlyProperty:
    """One property of an element, with its type spelled as in the input file."""

    name: str
    type: str
    list_count_type: str | None = None  # set for ``property list <count> <type> name``

    @property
    def is_list(self) -> bool:
        return self.list_count_type is not None

    def line(self) -> str:
        if self.is_list:
            return f"property list {self.list_count_type} {self.type} {self.name}"
        return f"property {self.type} {self.name}"


@dataclass
class PlyElement:
    """An element: its properties and its rows.

    ``data`` is a numpy structured array (fields named like the properties, in the file's byte
    order) when no property is a list; otherwise a dict of property name to object array.
    """

    name: str
    count: int
    properties: list[PlyProperty]
    data: object = None

    @property
    def has_lists(self) -> bool:
        return any(p.is_list for p in self.properties)

    def dtype(self, byte_order: str = "<") -> np.dtype:
        """Structured dtype of one row (only for elements without list properties)."""
        return np.dtype([(p.name, byte_order + PLY_TYPES[p.type]) for p in self.properties])

    def property(self, name: str) -> PlyProperty | None:
        for p in self.properties:
            if p.name == name:
                return p
        return None


@dataclass
class PlyHeader:
    """Parsed header. ``lines`` holds the verbatim non-element lines and element placeholders."""

    format: str
    version: str
    elements: list[PlyElement]
    # Entries are ("raw", text) for comment/obj_info lines or ("element", index).
    layout: list[tuple[str, object]] = field(default_factory=list)
    newline: str = "\n"

    @property
    def comments(self) -> list[str]:
        return [
            t[len("comment ") :]
            for kind, t in self.layout
            if kind == "raw" and t.startswith("comment")
        ]

    def element(self, name: str) -> PlyElement | None:
        for e in self.elements:
            if e.name == name:
                return e
        return None

    def to_bytes(self) -> bytes:
        nl = self.newline
        out = ["ply", f"format {self.format} {self.version}"]
        for kind, value in self.layout:
            if kind == "raw":
                out.append(value)
            else:
                el = self.elements[value]
                out.append(f"element {el.name} {el.count}")
                out.extend(p.line() for p in el.properties)
        out.append("end_header")
        return (nl.join(out) + nl).encode("ascii")


MAX_HEADER_BYTES = 1 << 20


def parse_header(buf: bytes, path: str) -> tuple[PlyHeader, int]:
    """Parse the header at the start of ``buf``.

    Returns:
        The header and the byte offset where the body starts.

    Raises:
        PlyError: not a PLY file, or a malformed header.
    """
    if not buf.startswith(b"ply"):
        raise PlyError("not a PLY file (it does not start with 'ply')", path)
    end = buf.find(b"end_header", 0, MAX_HEADER_BYTES)
    if end < 0:
        raise PlyError("no 'end_header' line found: not a PLY file or a truncated header", path)
    # The body starts after the newline (\n or \r\n) that ends the end_header line.
    stop = end + len(b"end_header")
    if buf[stop : stop + 2] == b"\r\n":
        body, newline = stop + 2, "\r\n"
    elif buf[stop : stop + 1] in (b"\n", b"\r"):
        body, newline = stop + 1, "\n" if buf[stop : stop + 1] == b"\n" else "\r"
    else:
        raise PlyError("'end_header' is not followed by a line break", path)
    try:
        text = buf[:end].decode("ascii")
    except UnicodeDecodeError as exc:
        raise PlyError("the header is not ASCII text", path) from exc
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if not lines or lines[0].strip() != "ply":
        raise PlyError("not a PLY file (first line is not 'ply')", path)
    fmt = version = None
    elements: list[PlyElement] = []
    layout: list[tuple[str, object]] = []
    for lineno, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key in ("comment", "obj_info"):
            layout.append(("raw", line))
        elif key == "format":
            if len(words) != 3 or words[1] not in FORMATS:
                raise PlyError(f"header line {lineno}: unknown format {line!r}", path)
            fmt, version = words[1], words[2]
        elif key == "element":
            if len(words) != 3:
                raise PlyError(f"header line {lineno}: malformed element line {line!r}", path)
            try:
                count = int(words[2])
            except ValueError:
                raise PlyError(
                    f"header line {lineno}: element count {words[2]!r} is not an integer", path
                ) from None
            if count < 0:
                raise PlyError(f"header line {lineno}: negative element count {count}", path)
            layout.append(("element", len(elements)))
            elements.append(PlyElement(words[1], count, []))
        elif key == "property":
            if not elements:
                raise PlyError(f"header line {lineno}: property before any element", path)
            el = elements[-1]
            if len(words) == 3 and words[1] in PLY_TYPES:
                prop = PlyProperty(words[2], words[1])
            elif (
                len(words) == 5
                and words[1] == "list"
                and words[2] in PLY_TYPES
                and words[3] in PLY_TYPES
            ):
                prop = PlyProperty(words[4], words[3], words[2])
            else:
                raise PlyError(
                    f"header line {lineno}: malformed property line {line!r}", path, element=el.name
                )
            if el.property(prop.name) is not None:
                raise PlyError(f"duplicate property {prop.name!r}", path, element=el.name)
            el.properties.append(prop)
        else:
            raise PlyError(f"header line {lineno}: unexpected keyword {key!r}", path)
    if fmt is None:
        raise PlyError("the header has no 'format' line", path)
    return PlyHeader(fmt, version, elements, layout, newline), body
