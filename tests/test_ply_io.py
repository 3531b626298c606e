"""PLY round trips for every layout, checked byte for byte and against plyfile."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import BASE_PROPS as BASE
from helpers import random_gaussians
from plyfile import PlyData

from phgs_cli.io.ply import read_gaussians, read_ply, write_gaussians
from phgs_cli.io.ply.sharp import sharp_header


def _hand_file(path, props, rows, fmt="binary_little_endian", extra_header="", types=None):
    """Write a PLY file by hand (independent of phgs's writer)."""
    types = types or ["float"] * len(props)
    lines = ["ply", f"format {fmt} 1.0", "comment made by hand", f"element vertex {len(rows)}"]
    lines += [f"property {t} {p}" for t, p in zip(types, props, strict=True)]
    lines += [extra_header] if extra_header else []
    lines += ["end_header"]
    head = ("\n".join(lines) + "\n").encode()
    np_types = {"float": "f4", "double": "f8", "uchar": "u1", "float32": "f4", "int": "i4"}
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if order is None:
        body = "".join(" ".join(repr(float(v)) for v in r) + "\n" for r in rows).encode()
    else:
        dt = np.dtype([(p, order + np_types[t]) for t, p in zip(types, props, strict=True)])
        arr = np.array([tuple(r) for r in rows], dtype=dt)
        body = arr.tobytes()
    path.write_bytes(head + body)
    return head + body


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("normals", [False, True])
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_inria_round_trip_is_bit_identical(tmp_path, degree, normals, fmt):
    k = {0: 0, 1: 3, 2: 8, 3: 15}[degree]
    props = (
        ["x", "y", "z"] + (["nx", "ny", "nz"] if normals else []) + ["f_dc_0", "f_dc_1", "f_dc_2"]
    )
    props += [f"f_rest_{i}" for i in range(3 * k)] + BASE[6:]
    rng = np.random.default_rng(degree)
    rows = rng.standard_normal((50, len(props))).astype(np.float32)
    src = tmp_path / "in.ply"
    raw = _hand_file(src, props, rows, fmt)
    gs = read_gaussians(src)
    assert gs.sh_degree == degree and len(gs) == 50
    out = tmp_path / "out.ply"
    write_gaussians(gs, out)
    assert out.read_bytes() == raw


def test_values_match_plyfile_and_f_rest_is_channel_major(tmp_path):
    # Property order shuffled: everything must be found by name, not position.
    props = [
        "opacity",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
        "z",
        "y",
        "x",
        "scale_2",
        "scale_1",
        "scale_0",
        "f_dc_2",
        "f_dc_1",
        "f_dc_0",
    ]
    props += [f"f_rest_{i}" for i in reversed(range(9))]
    rows = np.random.default_rng(1).standard_normal((20, len(props))).astype(np.float32)
    src = tmp_path / "shuffled.ply"
    _hand_file(src, props, rows)
    gs = read_gaussians(src)
    ref = PlyData.read(str(src))["vertex"]
    np.testing.assert_array_equal(gs.means[:, 0], ref["x"])
    np.testing.assert_array_equal(gs.quats[:, 0], ref["rot_0"])
    np.testing.assert_array_equal(gs.log_scales[:, 2], ref["scale_2"])
    np.testing.assert_array_equal(gs.opacity_logits, ref["opacity"])
    # f_rest_{c*K + j} is coefficient j of channel c (K = 3 at degree 1).
    for c in range(3):
        for j in range(3):
            np.testing.assert_array_equal(gs.sh_rest[:, j, c], ref[f"f_rest_{c * 3 + j}"])
    out = tmp_path / "out.ply"
    write_gaussians(gs, out)
    assert out.read_bytes() == src.read_bytes()


def test_extra_properties_types_and_elements_survive(tmp_path):
    props = BASE + ["red", "confidence"]
    types = ["float"] * 14 + ["uchar", "double"]
    rows = np.abs(np.random.default_rng(2).standard_normal((10, 16))) * 10
    src = tmp_path / "extra.ply"
    raw = _hand_file(
        src,
        props,
        rows,
        types=types,
        extra_header="element camera 2\nproperty double fov\ncomment trailing",
    )
    # The hand file declared an extra element: append its body.
    raw += np.array([0.5, 0.7], "<f8").tobytes()
    src.write_bytes(raw)
    gs = read_gaussians(src)
    assert gs.extra["red"].dtype == np.uint8
    out = tmp_path / "out.ply"
    write_gaussians(gs, out)
    assert out.read_bytes() == raw
    sub = gs.subset(np.array([1, 3]))
    write_gaussians(sub, out)
    ref = PlyData.read(str(out))
    assert ref["vertex"].count == 2
    np.testing.assert_array_equal(ref["vertex"]["confidence"], rows[[1, 3], 15])
    np.testing.assert_array_equal(ref["camera"]["fov"], [0.5, 0.7])
    assert "made by hand" in ref.comments[0]


def test_ascii_round_trip_keeps_values(tmp_path):
    props = BASE + [f"f_rest_{i}" for i in range(9)]
    rows = np.random.default_rng(3).standard_normal((30, len(props))).astype(np.float32)
    src = tmp_path / "a.ply"
    _hand_file(src, props, rows, fmt="ascii")
    gs = read_gaussians(src)
    ref = PlyData.read(str(src))["vertex"]
    np.testing.assert_array_equal(gs.means[:, 1], ref["y"])
    out = tmp_path / "b.ply"
    write_gaussians(gs, out)
    again = read_gaussians(out)
    for a, b in zip(gs.param_arrays().values(), again.param_arrays().values(), strict=True):
        np.testing.assert_array_equal(a, b)
    # Once written by phgs, an ASCII file round-trips byte for byte.
    out2 = tmp_path / "c.ply"
    write_gaussians(again, out2)
    assert out2.read_bytes() == out.read_bytes()


@pytest.mark.parametrize("legacy", [False, True])
def test_sharp_round_trip_and_counts(tmp_path, legacy):
    n = 64
    header = sharp_header(n, 640, 480, 500.0, legacy=legacy)
    gs = random_gaussians(n, k=0, header=header)
    first = tmp_path / "sharp.ply"
    write_gaussians(gs, first)
    ref = PlyData.read(str(first))
    assert [e.name for e in ref.elements] == [
        "vertex",
        "extrinsic",
        "intrinsic",
        "image_size",
        "frame",
        "disparity",
        "color_space",
        "version",
    ]
    assert len(ref["intrinsic"]["intrinsic"]) == (4 if legacy else 9)
    back = read_gaussians(first)
    assert back.layout == "sharp"
    second = tmp_path / "again.ply"
    write_gaussians(back, second)
    assert second.read_bytes() == first.read_bytes()
    kept = back.subset(np.arange(0, n, 4))
    third = tmp_path / "kept.ply"
    write_gaussians(kept, third)
    ref = PlyData.read(str(third))
    assert list(ref["frame"]["frame"]) == [1, n // 4]
    assert ref["vertex"].count == n // 4
    assert list(ref["image_size"]["image_size"]) == [640, 480]


def test_sh_degree_and_normals_dropped_on_request(tmp_path):
    gs = random_gaussians(12, k=15, normals=True)
    p = tmp_path / "full.ply"
    write_gaussians(gs, p)
    gs = read_gaussians(p)
    out = tmp_path / "small.ply"
    write_gaussians(gs.with_sh_degree(1).without_normals(), out)
    names = [p.name for p in PlyData.read(str(out))["vertex"].properties]
    assert (
        names
        == ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(9)]
        + BASE[6:]
    )
    small = read_gaussians(out)
    np.testing.assert_array_equal(small.sh_rest, gs.sh_rest[:, :3])


def test_real_files_round_trip(tmp_path, shared_data):
    for f in sorted(shared_data.glob("*/*.ply")):
        gs = read_gaussians(f)
        out = tmp_path / f.name
        write_gaussians(gs, out)
        assert out.read_bytes() == f.read_bytes(), f


def test_header_preserves_crlf_and_obj_info(tmp_path):
    head = b"ply\r\nformat binary_little_endian 1.0\r\nobj_info generator x\r\nelement vertex 2\r\n"
    head += b"".join(f"property float {p}\r\n".encode() for p in BASE) + b"end_header\r\n"
    body = np.arange(28, dtype="<f4").tobytes()
    src = tmp_path / "crlf.ply"
    src.write_bytes(head + body)
    out = tmp_path / "out.ply"
    write_gaussians(read_gaussians(src), out)
    assert out.read_bytes() == head + body
    assert read_ply(src).element("vertex").count == 2
