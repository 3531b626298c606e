"""The formats people ship splats in: one module per format, chosen by extension.

=====================  ===============================  =====================================
name                   module                           extensions
=====================  ===============================  =====================================
``ply``                :mod:`phgs_cli.io.ply`           ``.ply`` (float32, the input's layout)
``compressed.ply``     :mod:`.compressed_ply`           ``.compressed.ply``
``spz``                :mod:`.spz`                      ``.spz``
``sog``                :mod:`.sog`                      ``.sog``
``splat``              :mod:`.splat`                    ``.splat``
=====================  ===============================  =====================================

What a format cannot store is reported by :func:`losses`; SHARP's camera elements (and
all-zero normals) go to a sidecar ``NAME.camera.json`` (:mod:`.sidecar`) that the readers
pick up again, so a SHARP scene keeps its camera through any format.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import GaussianSet


@dataclass(frozen=True)
class Format:
    """One file format: its name, extensions, module and what it can hold."""

    name: str
    extensions: tuple[str, ...]
    module: str
    max_sh_degree: int
    reorders: bool  # the writer stores the Gaussians in another order (Morton)
    keeps_extra: bool  # extra per-vertex properties and elements survive

    def load(self):
        return importlib.import_module(self.module)


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format("ply", (".ply",), "phgs_cli.io.ply", 3, False, True),
        Format("compressed.ply", (".compressed.ply",), "phgs_cli.io.formats.compressed_ply", 3,
               True, False),
        Format("spz", (".spz",), "phgs_cli.io.formats.spz", 3, True, False),
        Format("sog", (".sog",), "phgs_cli.io.formats.sog", 3, True, False),
        Format("splat", (".splat",), "phgs_cli.io.formats.splat", 0, False, False),
    )
}  # fmt: skip

# Formats others use that phgs names but cannot write: a clear refusal, not a .ply in disguise.
UNSUPPORTED = {".ksplat": "ksplat", ".glb": "glb", ".gltf": "gltf", ".lcc": "lcc"}

PLY_FORMATS = ("binary_little_endian", "binary_big_endian", "ascii")


def check_write_options(fmt: Format, spz_version: int = 4, ply_format: str | None = None) -> None:
    """Refuse writer options that make no sense for ``fmt``.

    Raises:
        UsageError: an SPZ version other than 3 or 4, an unknown PLY format, or a PLY format
            for a non-PLY output.
    """
    if spz_version not in (3, 4):
        raise UsageError(f"--spz-version must be 3 or 4, got {spz_version}")
    if ply_format is not None:
        if ply_format not in PLY_FORMATS:
            raise UsageError(
                f"unknown PLY format {ply_format!r}; choose from {', '.join(PLY_FORMATS)}"
            )
        if fmt.name != "ply":
            raise UsageError(f"--ply-format applies to .ply output, not {fmt.name}")


def format_names() -> list[str]:
    return list(FORMATS)


def format_from_name(name: str) -> Format:
    """The format called ``name`` (``--format``), case-insensitive, a leading dot allowed.

    Raises:
        UsageError: an unknown name.
    """
    key = name.lower().lstrip(".")
    if key not in FORMATS:
        raise UsageError(f"unknown format {name!r}; choose from {', '.join(FORMATS)}")
    return FORMATS[key]


def format_for_output(path: str | Path, name: str | None = None) -> Format:
    """The format to write ``path`` in: ``name`` if given, else the extension's.

    Raises:
        UsageError: an unknown name, or an extension phgs cannot write.
    """
    if name is not None:
        return format_from_name(name)
    lower = Path(path).name.lower()
    for fmt in sorted(FORMATS.values(), key=lambda f: -max(len(e) for e in f.extensions)):
        if lower.endswith(fmt.extensions):
            return fmt
    suffix = Path(lower).suffix
    known = ", ".join(e for f in FORMATS.values() for e in f.extensions)
    if suffix in UNSUPPORTED:
        raise UsageError(
            f"{path}: phgs cannot write {suffix} files; write one of {known} "
            "(splat-transform converts them further)"
        )
    raise UsageError(
        f"{path}: unknown output extension {suffix or '(none)'!r}; use one of {known} "
        "or --format NAME"
    )


def detect_format(path: str | Path) -> Format:
    """The format of an existing file: by extension, and a ``.ply`` by its header too
    (a compressed .ply may be named plain ``.ply``). Unknown extensions are read as PLY."""
    lower = Path(path).name.lower()
    for fmt in sorted(FORMATS.values(), key=lambda f: -max(len(e) for e in f.extensions)):
        if fmt.name != "ply" and lower.endswith(fmt.extensions):
            return fmt
    if _looks_compressed_ply(path):
        return FORMATS["compressed.ply"]
    return FORMATS["ply"]


def _looks_compressed_ply(path: str | Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    end = head.find(b"end_header")
    text = head[: end if end >= 0 else len(head)]
    return text.startswith(b"ply") and b"element chunk" in text and b"packed_position" in text


def read_any(path: str | Path) -> GaussianSet:
    """Read a Gaussian file in any supported format, with its sidecar camera if there is one.

    Raises:
        PhgsError: the file is missing, malformed or not a Gaussian file.
    """
    from phgs_cli.io.formats.sidecar import attach_sidecar

    fmt = detect_format(path)
    if fmt.name == "ply":
        from phgs_cli.io.ply import read_gaussians

        return read_gaussians(path)
    _check_readable(path)
    return attach_sidecar(fmt.load().read(path), path)


def _check_readable(path: str | Path) -> None:
    from phgs_cli.errors import FormatError

    p = Path(path)
    if not p.exists():
        raise FormatError("no such file", path)
    if p.is_dir():
        raise FormatError("is a folder, not a Gaussian file", path)


def write_any(gs: GaussianSet, path: str | Path, fmt: str | Format | None = None, **options) -> int:
    """Write ``gs`` to ``path`` atomically in ``fmt`` (default: by extension).

    Options: ``spz_version`` (3 or 4, default 4) for SPZ; ``ply_format`` (``ascii``,
    ``binary_little_endian``, ``binary_big_endian``; default the source's) for PLY.
    SH bands above the format's maximum are dropped (see :func:`losses`). No sidecar is
    written here: see :func:`phgs_cli.io.formats.sidecar.write_sidecar`.

    Returns:
        The number of bytes written.
    """
    if not isinstance(fmt, Format):
        fmt = format_for_output(path, fmt)
    module = fmt.load()
    if fmt.name == "ply":
        return module.write_gaussians(gs, path, format=options.get("ply_format"))
    if gs.sh_degree > fmt.max_sh_degree:
        gs = gs.with_sh_degree(fmt.max_sh_degree)
    if fmt.name == "spz":
        return module.write(gs, path, version=options.get("spz_version") or 4)
    return module.write(gs, path)


def losses(gs: GaussianSet, fmt: Format, sidecar: str | Path | None = None) -> list[str]:
    """What writing ``gs`` in ``fmt`` loses or moves, one warning each."""
    from phgs_cli.io.ply.properties import NORMALS

    out = []
    if gs.sh_degree > fmt.max_sh_degree:
        out.append(
            f"{fmt.name} stores SH up to degree {fmt.max_sh_degree}: the input's SH degree "
            f"{gs.sh_degree} is reduced to {fmt.max_sh_degree} (higher bands dropped)"
        )
    if fmt.keeps_extra:
        return out
    normals = [n for n in NORMALS if n in gs.extra]
    others = [k for k in gs.extra if k not in NORMALS]
    if normals:
        from phgs_cli.io.formats.sidecar import normals_are_zero

        if normals_are_zero(gs):
            out.append(f"{fmt.name} has no normals: they are all zero, recorded in {sidecar}")
        else:
            out.append(f"{fmt.name} has no normals: the input's non-zero normals are dropped")
    if others:
        out.append(f"{fmt.name} cannot store {', '.join(others)}: dropped")
    elements = _extra_elements(gs)
    if elements:
        out.append(
            f"{fmt.name} cannot store the elements {', '.join(elements)}: written to {sidecar}"
        )
    if fmt.reorders:
        out.append(f"{fmt.name} stores the Gaussians in Morton order, not the input's")
    return out


def _extra_elements(gs: GaussianSet) -> list[str]:
    if gs.header is None:
        return []
    return [e.name for e in gs.header.elements if e.name != "vertex"]


def quantisation(fmt: Format) -> dict[str, str]:
    """Per parameter, how ``fmt`` stores it (float32 for PLY)."""
    if fmt.name == "ply":
        return {}
    return dict(fmt.load().QUANTISATION)
