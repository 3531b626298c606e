"""The PLY reader's holes found by fuzzing: each refused with its exact one-line message, or
read correctly where the file is valid."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import BASE_PROPS as BASE
from plyfile import PlyData

from phgs_cli.cli import main
from phgs_cli.errors import PlyError
from phgs_cli.io.ply import read_gaussians, read_ply, write_gaussians
from phgs_cli.stats import file_stats

F32_MAX = float(np.finfo(np.float32).max)


def head(fmt="binary_little_endian", n=4, props=BASE, types=None, extra="", comment=""):
    types = types or ["float"] * len(props)
    lines = ["ply", f"format {fmt} 1.0"] + ([comment] if comment else [])
    lines += [f"element vertex {n}"] + [
        f"property {t} {p}" for t, p in zip(types, props, strict=True)
    ]
    lines += [extra] if extra else []
    return ("\n".join(lines + ["end_header"]) + "\n").encode()


def values(n=4, width=14, seed=0):
    v = np.random.default_rng(seed).standard_normal((n, width)).astype(np.float32)
    v[:, 2] = np.abs(v[:, 2]) + 1
    return v


def ascii_rows(v) -> bytes:
    return "".join(" ".join(repr(float(x)) for x in row) + "\n" for row in v).encode()


def refused(tmp_path, data: bytes) -> str:
    p = tmp_path / "bad.ply"
    p.write_bytes(data)
    with pytest.raises(PlyError) as exc:
        read_gaussians(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg
    return msg[len(f"{p}: ") :]


def test_comment_containing_end_header_is_accepted(tmp_path):
    v = values()
    raw = head(comment="comment written before end_header by a tool") + v.tobytes()
    p = tmp_path / "c.ply"
    p.write_bytes(raw)
    gs = read_gaussians(p)
    np.testing.assert_array_equal(gs.means, v[:, :3])
    out = tmp_path / "out.ply"
    write_gaussians(gs, out)
    assert out.read_bytes() == raw


def test_end_header_inside_a_line_does_not_end_the_header(tmp_path):
    # The real end_header line is gone; a property line that ends in the word must not be
    # taken for it (the old reader read the rest as x = 2.5e38).
    raw = head().replace(b"property float rot_3\nend_header\n", b"property float rot_3end_header\n")
    assert refused(tmp_path, raw + values().tobytes()) == (
        "no 'end_header' line before non-ASCII bytes on header line 18: a corrupt or "
        "truncated header"
    )


def test_ascii_row_with_one_value_too_many_or_too_few(tmp_path):
    v = values()
    rows = ascii_rows(v).split(b"\n")
    long = rows.copy()
    long[2] += b" 7.0"
    assert refused(tmp_path, head("ascii") + b"\n".join(long)) == (
        "element 'vertex', row 2: 15 values, expected 14: the row has 1 too many"
    )
    short = rows.copy()
    short[1] = short[1].rsplit(b" ", 1)[0]
    assert refused(tmp_path, head("ascii") + b"\n".join(short)) == (
        "element 'vertex', row 1, property 'rot_3': the row ends early (13 values)"
    )


def test_binary_body_longer_than_declared(tmp_path):
    v = values(8)
    # A halved count must not drop half the rows silently.
    assert refused(tmp_path, head(n=4) + v.tobytes()) == (
        "the body holds 224 bytes more than the header declares (after element 'vertex'): "
        "a row count does not match the data"
    )


def test_ascii_body_with_a_binary_header(tmp_path):
    body = ascii_rows(values(40))
    n = len(body) // 56  # a count that makes the sizes agree
    assert len(body) >= 56
    data = head(n=n) + body[: n * 56]
    assert refused(tmp_path, data) == (
        "the header says binary_little_endian but the body is plain text (an ASCII body with "
        "a binary header?)"
    )


def test_ascii_values_out_of_their_type_range(tmp_path):
    props, types = BASE + ["red"], ["float"] * 14 + ["uchar"]
    rows = [" ".join(["0.5"] * 14 + [v]) for v in ("12", "300.7")]
    data = head("ascii", 2, props, types) + ("\n".join(rows) + "\n").encode()
    assert refused(tmp_path, data) == (
        "element 'vertex', row 1, property 'red': '300.7' is not an integer 0..255 (uchar)"
    )
    props, types = BASE + ["label"], ["float"] * 14 + ["int"]
    data = head("ascii", 1, props, types) + (" ".join(["0.5"] * 14 + ["nan"]) + "\n").encode()
    assert refused(tmp_path, data) == (
        "element 'vertex', row 0, property 'label': 'nan' is not an integer "
        "-2147483648..2147483647 (int)"
    )
    # 1e39 does not fit a float32; only a written inf may be infinite.
    data = head("ascii", 1) + (" ".join(["0.5"] * 13 + ["1e39"]) + "\n").encode()
    assert refused(tmp_path, data) == (
        "element 'vertex', row 0, property 'rot_3': '1e39' is not a float32 number (float)"
    )


def test_sharp_elements_missing_a_property_or_not_finite(tmp_path):
    v = values()
    extra = "element intrinsic 9"
    assert refused(tmp_path, head(extra=extra) + v.tobytes()) == (
        "element 'intrinsic': declares 9 rows but no properties"
    )
    extra = "element intrinsic 2\nproperty float intrinsic\nproperty float other"
    body = v.tobytes() + np.zeros(4, "<f4").tobytes()
    assert refused(tmp_path, head(extra=extra) + body) == (
        "element 'intrinsic': a SHARP element holds one number per row: expected one property "
        "that is not a list, found 2"
    )
    intr = np.array([500, 0, 320, 0, 500, np.nan, 0, 0, 1], "<f4")
    extra = "element intrinsic 9\nproperty float intrinsic"
    assert refused(tmp_path, head(extra=extra) + v.tobytes() + intr.tobytes()) == (
        "element 'intrinsic', row 5: nan is not a finite number"
    )
    extra = "element image_size 2\nproperty float image_size"
    size = np.array([640, np.inf], "<f4")
    assert refused(tmp_path, head(extra=extra) + v.tobytes() + size.tobytes()) == (
        "element 'image_size', row 1: inf is not a finite number"
    )


def test_list_counts_that_are_not_integers(tmp_path):
    extra = "element face 1\nproperty list uchar int vertex_indices"
    data = head("ascii", extra=extra) + ascii_rows(values()) + b"nan 1 2 3\n"
    assert refused(tmp_path, data) == (
        "element 'face', row 0, property 'vertex_indices': 'nan' is not an integer 0..255 "
        "(a list length)"
    )
    data = head("ascii", extra=extra) + ascii_rows(values()) + b"inf 1 2 3\n"
    assert "'inf' is not an integer 0..255 (a list length)" in refused(tmp_path, data)
    extra = "element face 1\nproperty list float int vertex_indices"
    assert refused(tmp_path, head(extra=extra) + values().tobytes()) == (
        "element 'face': header line 19: malformed property line "
        "'property list float int vertex_indices'"
    )


def test_vertex_properties_all_uchar(tmp_path):
    data = head(types=["uchar"] * 14) + bytes(4 * 14)
    assert refused(tmp_path, data) == (
        "element 'vertex', property 'x': is uchar: Gaussian parameters must be float or double"
    )


def test_two_vertex_elements(tmp_path):
    extra = "element vertex 1\nproperty float x"
    assert refused(tmp_path, head(extra=extra) + values().tobytes() + bytes(4)) == (
        "header line 18: a second element 'vertex'"
    )


def test_ascii_property_less_element_of_1e12_rows(tmp_path):
    extra = "element junk 1000000000000"
    assert refused(tmp_path, head("ascii", extra=extra) + ascii_rows(values())) == (
        "element 'junk': declares 1000000000000 rows but no properties"
    )
    extra = "element junk 1000000000000\nproperty uchar j"
    assert refused(tmp_path, head("ascii", extra=extra) + ascii_rows(values())) == (
        "truncated body: the header declares 1000000000004 rows but the body has only 4 lines"
    )


def _face_file(tmp_path, lists: list[list[int]], fmt="binary_little_endian"):
    v = values()
    extra = f"element face {len(lists)}\nproperty list uchar int vertex_indices"
    if fmt == "ascii":
        body = (
            ascii_rows(v)
            + "".join(" ".join(str(x) for x in [len(f), *f]) + "\n" for f in lists).encode()
        )
    else:
        body = v.tobytes() + b"".join(
            np.array([len(f)], "u1").tobytes() + np.array(f, "<i4").tobytes() for f in lists
        )
    p = tmp_path / f"face_{fmt}_{len(lists)}.ply"
    p.write_bytes(head(fmt, extra=extra) + body)
    return p


@pytest.mark.parametrize(
    "lists",
    [[[]] * 1000, [[0, 1, 2]] * 5, [[0, 1, 2], [3], [], [1, 2, 3, 0]]],
    ids=["empty", "triangles", "varying"],
)
def test_face_lists_round_trip_and_match_plyfile(tmp_path, lists):
    p = _face_file(tmp_path, lists)
    gs = read_gaussians(p)
    out = tmp_path / "out.ply"
    write_gaussians(gs, out)
    assert out.read_bytes() == p.read_bytes()
    asc = tmp_path / "ascii.ply"
    write_gaussians(gs, asc, format="ascii")
    ref = PlyData.read(str(asc))["face"]["vertex_indices"]
    assert [list(r) for r in ref] == lists
    # And back from ASCII to binary gives the input again.
    write_gaussians(read_gaussians(asc), out, format="binary_little_endian")
    assert out.read_bytes() == p.read_bytes()


def test_empty_face_lists_are_mapped_not_read_row_by_row(tmp_path):
    header = read_ply(_face_file(tmp_path, [[]] * 1000))
    face = header.element("face")
    # One record array (memory proportional to the file), not a Python object per row.
    assert face.data.dtype.itemsize == 1 and len(face.data) == 1000


def test_infinite_opacity_logit_is_read_as_the_largest_finite(tmp_path, capsys):
    v = values(6)
    v[[1, 4], 6] = np.inf
    p = tmp_path / "opaque.ply"
    p.write_bytes(head(n=6) + v.tobytes())
    gs = read_gaussians(p)
    assert gs.opacity_logits[1] == F32_MAX and gs.opacity_logits[4] == F32_MAX
    assert np.isfinite(gs.opacity_logits).all()
    warning = (
        f"{p}: 2 opacity logits are +inf (fully opaque); read as 3.40282347e+38, the largest "
        "finite float32"
    )
    assert gs.header.warnings == [warning]
    st = file_stats(p)
    assert st["parameters"]["opacity"]["inf"] == 0 and st["invalid_gaussians"] == 0
    assert st["parameters"]["opacity"]["max"] == 1.0
    assert st["warnings"] == [warning]
    # The table and the JSON say the same.
    assert main(["stats", "--json", str(p)]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["files"][0]["warnings"] == [warning]
    assert main(["stats", str(p)]) == 0
    cap = capsys.readouterr()
    assert f"phgs: warning: {warning}\n" in cap.err
    assert "0 / 0" in cap.err  # NaN / Inf row


def test_a_megabyte_of_comments_reads_and_round_trips(tmp_path):
    # Past the size phgs hands to plyfile (whose header parser reads a byte at a time).
    comments = "\n".join(["comment " + "x" * 90] * 10000)
    v = values()
    raw = head(comment=comments) + v.tobytes()
    p = tmp_path / "long_header.ply"
    p.write_bytes(raw)
    gs = read_gaussians(p)
    np.testing.assert_array_equal(gs.log_scales, v[:, 7:10])
    out = tmp_path / "out.ply"
    write_gaussians(gs, out)
    assert out.read_bytes() == raw


def test_printable_uchar_element_before_the_vertex_is_not_taken_for_text(tmp_path):
    v = values()
    text = b"written by a tool " * 300  # 5,400 printable bytes, more than the text probe
    raw = head().replace(
        b"element vertex", f"element note {len(text)}\nproperty uchar c\nelement vertex".encode()
    )
    raw += text + v.tobytes()
    p = tmp_path / "note.ply"
    p.write_bytes(raw)
    np.testing.assert_array_equal(read_gaussians(p).means, v[:, :3])
