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

    ``data`` is a numpy structured array [count], fields named like the properties; a list
    property whose rows all hold L values is a field of shape [L] after its count field
    ``"<name>\\nlen"``. Lists whose lengths vary are kept as the element's bytes instead:
    ``raw`` in ``raw_format`` (the file's format), with ``data`` None.
    """

    name: str
    count: int
    properties: list[PlyProperty]
    data: object = None
    raw: object = None
    raw_format: str = ""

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
    # What reading changed or found worth saying (one line each), e.g. clamped values.
    warnings: list[str] = field(default_factory=list)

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


def _split_header_lines(buf: bytes, path: str) -> tuple[list[str], int, str]:
    """The header's lines (newlines removed), the body's offset and the newline sequence.

    The header ends at the first line that is exactly ``end_header``: a comment that merely
    contains the word does not end it, and no byte after that line belongs to the header.
    """
    if not buf.startswith(b"ply"):
        raise PlyError("not a PLY file (it does not start with 'ply')", path)
    if buf[3:5] == b"\r\n":
        newline = "\r\n"
    elif buf[3:4] in (b"\n", b"\r"):
        newline = buf[3:4].decode()
    else:
        raise PlyError("not a PLY file (first line is not 'ply')", path)
    nl = newline.encode()
    lines: list[str] = []
    pos = 3 + len(nl)
    while True:
        stop = buf.find(nl, pos, MAX_HEADER_BYTES)
        if stop < 0:
            raise PlyError("no 'end_header' line found: not a PLY file or a truncated header", path)
        raw = buf[pos:stop]
        pos = stop + len(nl)
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            raise PlyError(
                f"no 'end_header' line before non-ASCII bytes on header line {len(lines) + 2}: "
                "a corrupt or truncated header",
                path,
            ) from None
        if "\r" in line or "\n" in line:
            raise PlyError(f"header line {len(lines) + 2} mixes line endings", path)
        if line == "end_header":
            return lines, pos, newline
        lines.append(line)


def parse_header(buf: bytes, path: str) -> tuple[PlyHeader, int]:
    """Parse the header at the start of ``buf``.

    Returns:
        The header and the byte offset where the body starts.

    Raises:
        PlyError: not a PLY file, or a malformed header.
    """
    lines, body, newline = _split_header_lines(buf, path)
    fmt = version = None
    elements: list[PlyElement] = []
    layout: list[tuple[str, object]] = []
    for lineno, line in enumerate(lines, start=2):
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key in ("comment", "obj_info"):
            layout.append(("raw", line))
        elif key == "format":
            if fmt is not None:
                raise PlyError(f"header line {lineno}: a second 'format' line", path)
            if len(words) != 3 or words[1] not in FORMATS:
                raise PlyError(f"header line {lineno}: unknown format {line!r}", path)
            if words[2] != "1.0":
                raise PlyError(f"header line {lineno}: PLY version {words[2]!r} is not 1.0", path)
            fmt, version = words[1], words[2]
        elif key == "element":
            if fmt is None:
                raise PlyError(f"header line {lineno}: 'element' before the 'format' line", path)
            if len(words) != 3:
                raise PlyError(f"header line {lineno}: malformed element line {line!r}", path)
            if not words[2].isdigit():
                raise PlyError(
                    f"header line {lineno}: element count {words[2]!r} is not a "
                    "non-negative integer",
                    path,
                )
            if any(e.name == words[1] for e in elements):
                raise PlyError(f"header line {lineno}: a second element {words[1]!r}", path)
            _check_has_properties(elements, path)
            layout.append(("element", len(elements)))
            elements.append(PlyElement(words[1], int(words[2]), []))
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
                and PLY_TYPES[words[2]][0] in "iu"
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
    _check_has_properties(elements, path)
    return PlyHeader(fmt, version, elements, layout, newline), body


def _check_has_properties(elements: list[PlyElement], path: str) -> None:
    """Rows without properties hold nothing, so no file size bounds their count: refused."""
    if elements and elements[-1].count and not elements[-1].properties:
        el = elements[-1]
        raise PlyError(f"declares {el.count} rows but no properties", path, element=el.name)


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
