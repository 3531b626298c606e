"""The compressed formats: round trips within each format's stated quantisation step,
splat-transform 3.10.2's files read back, phgs's files read by splat-transform, SH degrees
and the sidecar camera.

Quantisation bounds are derived from each format's layout (the docstrings of
``phgs_cli.io.formats.*``), never from phgs's own output.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import random_gaussians

from phgs_cli.cli import main
from phgs_cli.gaussians import SH_C0, sigmoid
from phgs_cli.io import formats as F
from phgs_cli.io.camera import camera_from_ply
from phgs_cli.io.formats import compressed_ply, sog, spz
from phgs_cli.io.formats.sidecar import sidecar_path
from phgs_cli.io.ply import read_gaussians, write_gaussians
from phgs_cli.io.ply.sharp import sharp_header

DATA = Path(__file__).parent / "data" / "formats"
ST_CLI = Path(
    os.environ.get(
        "PHGS_SPLAT_TRANSFORM",
        "/work/st/node_modules/@playcanvas/splat-transform/bin/cli.mjs",
    )
)
SQRT1_2 = np.sqrt(0.5)


def unit(q: np.ndarray) -> np.ndarray:
    """Unit quaternions with the largest |component| positive (q and -q are one rotation)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    largest = np.argmax(np.abs(q), axis=1)
    return q * np.sign(q[np.arange(len(q)), largest])[:, None]


def quat_error(a: np.ndarray, b: np.ndarray) -> float:
    qa, qb = unit(a.astype(np.float64)), unit(b.astype(np.float64))
    return float(np.minimum(np.abs(qa - qb).max(1), np.abs(qa + qb).max(1)).max())


def scene(n: int = 2000, k: int = 15, seed: int = 1):
    """Random Gaussians (``k`` SH coefficients a channel) within SPZ's SH range [-1, 1]."""
    gs = random_gaussians(n, k=k, seed=seed)
    gs.sh_rest[:] = np.clip(gs.sh_rest * np.float32(0.3), -0.95, 0.95)
    gs.sh_dc *= np.float32(0.8)
    return gs


def test_splat_round_trip_within_8_bit_steps(tmp_path):
    gs = scene(k=0)
    p = tmp_path / "s.splat"
    assert F.write_any(gs, p) == 32 * len(gs) == p.stat().st_size
    back = F.read_any(p)
    assert np.array_equal(back.means, gs.means)  # float32 on disk
    np.testing.assert_allclose(back.log_scales, gs.log_scales, atol=1e-5)
    # Colour and opacity: 8 bits, rounded, so half a step; colours outside [0, 1] clip.
    colour = 0.5 + SH_C0 * gs.sh_dc
    inside = (colour >= 0) & (colour <= 1)
    dc_step = 1 / (255 * SH_C0)
    assert np.abs(back.sh_dc - gs.sh_dc)[inside].max() <= dc_step / 2 + 1e-5
    np.testing.assert_allclose(
        (0.5 + SH_C0 * back.sh_dc)[~inside], (colour[~inside] > 1), atol=1e-6
    )
    assert np.abs(back.opacities - gs.opacities).max() <= 0.5 / 255 + 1e-6
    # Rotation: 8 bits a component over [-1, 1] (step 1/128), then renormalised.
    assert quat_error(back.quats, gs.quats) <= 1 / 128


def chunk_steps(values: np.ndarray, bits: tuple[int, int, int]) -> np.ndarray:
    """[N, 3] quantisation step of each value: its 256-chunk's range over 2^bits - 1."""
    n = len(values)
    pad = -n % 256
    v = np.concatenate([values, np.repeat(values[-1:], pad, 0)]).reshape(-1, 256, 3)
    span = v.max(1) - v.min(1)
    steps = span / (2.0 ** np.array(bits) - 1)
    return np.repeat(steps, 256, axis=0)[:n]


def test_compressed_ply_round_trip_within_chunk_steps(tmp_path):
    gs = scene(k=15)
    p = tmp_path / "s.compressed.ply"
    F.write_any(gs, p)
    back = F.read_any(p)
    ref = gs.subset(compressed_ply.write_order(gs))  # the writer's Morton order
    assert back.sh_degree == 3 and len(back) == len(gs)
    for name, bits in (("means", (11, 10, 11)), ("log_scales", (11, 10, 11))):
        want, got = getattr(ref, name), getattr(back, name)
        step = chunk_steps(want, bits)
        assert (np.abs(got - want) <= step / 2 + 1e-5).all(), name
    colour = ref.sh_dc * SH_C0 + 0.5
    step = chunk_steps(colour, (8, 8, 8))
    assert (np.abs((back.sh_dc * SH_C0 + 0.5) - colour) <= step / 2 + 1e-5).all()
    assert np.abs(back.opacities - ref.opacities).max() <= 0.5 / 255 + 1e-6
    # Three 10-bit components over [-1/sqrt2, 1/sqrt2]; the fourth follows from them.
    assert quat_error(back.quats, ref.quats) <= 4 * np.sqrt(2) / 1023
    # SH: 8 bits over [-4, 4], truncated then read at the bucket centre: 1/32 at most.
    assert np.abs(back.sh_rest - ref.sh_rest).max() <= 1 / 32 + 1e-6


@pytest.mark.parametrize("version", [3, 4])
def test_spz_round_trip_within_fixed_steps(tmp_path, version):
    gs = scene(k=15)
    p = tmp_path / "s.spz"
    F.write_any(gs, p, spz_version=version)
    assert spz.file_version(p) == version
    back = F.read_any(p)
    gs = gs.subset(spz.write_order(gs))  # the writer's Morton order
    assert np.abs(back.means - gs.means).max() <= 0.5 / 4096 + 1e-6  # 12 fractional bits
    assert np.abs(back.log_scales - gs.log_scales).max() <= 0.5 / 16 + 1e-6
    assert np.abs(back.sh_dc - gs.sh_dc).max() <= 0.5 / (0.15 * 255) + 1e-6
    assert np.abs(back.opacities - gs.opacities).max() <= 0.5 / 255 + 1e-6
    # Sign and 9 bits over [0, 1/sqrt2] for three components.
    assert quat_error(back.quats, gs.quats) <= 4 * SQRT1_2 / 511
    # SH: 8 bits (step 1/128), then degree 1 to buckets of 8 and higher ones of 16.
    err = np.abs(back.sh_rest - gs.sh_rest)
    assert err[:, :3].max() <= (0.5 + 4) / 128 + 1e-6
    assert err[:, 3:].max() <= (0.5 + 8) / 128 + 1e-6


def nearest_entry_error(values: np.ndarray, book: np.ndarray) -> np.ndarray:
    return np.abs(values[..., None] - book).min(-1)


def test_sog_round_trip_within_codebooks_and_16_bit_means(tmp_path):
    gs = scene(n=3000, k=3)
    p = tmp_path / "s.sog"
    F.write_any(gs, p)
    back = F.read_any(p)
    ref = gs.subset(sog.write_order(gs))
    # Means: 16 bits of sign(x) log(|x| + 1) over each axis's range.
    t = np.sign(ref.means) * np.log1p(np.abs(ref.means))
    step = (t.max(0) - t.min(0)) / 65535
    bound = np.expm1(np.abs(t) + step) - np.expm1(np.abs(t))
    assert (np.abs(back.means - ref.means) <= bound / 2 + 1e-6).all()
    # Scales and colours: each value decodes to its nearest codebook entry.
    with zipfile_meta(p) as meta:
        scale_book = np.asarray(meta["scales"]["codebook"], np.float32)
        dc_book = np.asarray(meta["sh0"]["codebook"], np.float32)
        assert meta["count"] == len(gs) and meta["shN"]["bands"] == 1
    np.testing.assert_allclose(
        np.abs(back.log_scales - ref.log_scales), nearest_entry_error(ref.log_scales, scale_book),
        atol=1e-5,
    )  # fmt: skip
    np.testing.assert_allclose(
        np.abs(back.sh_dc - ref.sh_dc), nearest_entry_error(ref.sh_dc, dc_book), atol=1e-5
    )
    assert np.abs(back.opacities - ref.opacities).max() <= 0.5 / 255 + 1e-6
    # 8 bits a component over [-1/sqrt2, 1/sqrt2].
    assert quat_error(back.quats, ref.quats) <= 4 * np.sqrt(2) / 255
    # SH through a palette: far closer than dropping it.
    err = np.abs(back.sh_rest - ref.sh_rest).mean()
    assert err < 0.5 * np.abs(ref.sh_rest).mean()


class zipfile_meta:
    def __init__(self, path):
        import zipfile

        self.zf = zipfile.ZipFile(path)

    def __enter__(self):
        return json.loads(self.zf.read("meta.json"))

    def __exit__(self, *exc):
        self.zf.close()


def test_codebook_1d_is_optimal_on_a_hand_worked_case():
    # Two clusters, two entries: the entries are the cluster means.
    values = np.array([0.0, 0.1, 0.2, 10.0, 10.2], np.float32)
    book, labels = sog.codebook_1d(values, k=2)
    np.testing.assert_allclose(book, [0.1, 10.1], atol=1e-6)
    assert labels.tolist() == [0, 0, 0, 1, 1]


@pytest.mark.parametrize("name", ["tiny.compressed.ply", "tiny.spz", "tiny_v3.spz", "tiny.sog"])
def test_reads_splat_transform_files_as_it_does(name):
    """Files written by splat-transform 3.10.2 decode as splat-transform decodes them."""
    ours = F.read_any(DATA / name)
    theirs = read_gaussians(DATA / f"{name}.decoded.ply")
    assert ours.sh_degree == theirs.sh_degree == 1
    for key, want in theirs.param_arrays().items():
        np.testing.assert_allclose(getattr(ours, key), want, atol=2e-5, err_msg=key)
    # And what splat-transform stored is the source within the format's quantisation
    # (loosely: the coarsest step of any of them, as the order may differ).
    src = read_gaussians(DATA / "tiny.ply")
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(src.means).query(ours.means)
    assert len(ours) == len(src) and dist.max() < 5e-3


def test_detects_formats_by_extension_and_header(tmp_path):
    assert F.detect_format("a.spz").name == "spz"
    assert F.detect_format("a.COMPRESSED.PLY").name == "compressed.ply"
    plain = tmp_path / "named.ply"  # a compressed .ply under a plain name
    shutil.copy(DATA / "tiny.compressed.ply", plain)
    assert F.detect_format(plain).name == "compressed.ply"
    assert F.detect_format(DATA / "tiny.ply").name == "ply"
    with pytest.raises(F.UsageError, match="cannot write .ksplat"):
        F.format_for_output("x.ksplat")


def splat_transform(*args) -> None:
    if shutil.which("node") is None or not ST_CLI.exists():
        pytest.skip("splat-transform (node) is not installed")
    subprocess.run(
        ["node", str(ST_CLI), "-q", "-w", "-g", "cpu", *map(str, args)],
        check=True,
        capture_output=True,
        timeout=120,
    )


@pytest.mark.parametrize("ext", ["splat", "compressed.ply", "spz", "sog"])
def test_splat_transform_reads_phgs_files(tmp_path, ext):
    gs = scene(n=700, k=0 if ext == "splat" else 8)
    p = tmp_path / f"s.{ext}"
    F.write_any(gs, p)
    out = tmp_path / "back.ply"
    splat_transform(p, out)
    theirs, ours = read_gaussians(out), F.read_any(p)
    assert len(theirs) == len(ours) and theirs.sh_degree == ours.sh_degree
    for key, want in ours.param_arrays().items():
        got = getattr(theirs, key)
        if key == "quats" and ext == "splat":
            # splat-transform decodes the byte as u8/255*2-1, phgs as (u8-128)/128.
            assert quat_error(got, want) <= 1 / 128
        elif key == "opacity_logits":  # both clamp p to [1e-6, 1 - 1e-6], phgs in float32
            np.testing.assert_allclose(sigmoid(got), sigmoid(want), atol=1e-6)
        else:
            np.testing.assert_allclose(got, want, atol=2e-5, err_msg=key)


def test_spz_v3_written_by_phgs_is_read_by_splat_transform(tmp_path):
    gs = scene(n=500, k=3)
    p = tmp_path / "s.spz"
    F.write_any(gs, p, spz_version=3)
    splat_transform(p, tmp_path / "b.ply")
    np.testing.assert_allclose(
        read_gaussians(tmp_path / "b.ply").means, F.read_any(p).means, atol=1e-6
    )


def test_sh_bands_a_format_cannot_store_are_reported(tmp_path):
    gs = scene(n=300, k=8)  # SH degree 2
    fmt = F.format_for_output("x.splat")
    warnings = F.losses(gs, fmt)
    assert any("SH degree 2 is reduced to 0" in w for w in warnings)
    F.write_any(gs, tmp_path / "x.splat")
    assert F.read_any(tmp_path / "x.splat").sh_degree == 0
    # SPZ keeps degree 2; what it changes is the order.
    assert F.losses(gs, F.format_for_output("x.spz")) == [
        "spz stores the Gaussians in Morton order, not the input's"
    ]


def sharp_scene(tmp_path, n=1500):
    import cv2

    w, h, f = 48, 32, 40.0
    gs = random_gaussians(n, k=0, seed=3, header=sharp_header(n, w, h, f))
    gs.means[:, :2] *= np.float32(0.3)
    ply = tmp_path / "sharp.ply"
    write_gaussians(gs, ply)
    img = tmp_path / "src.png"
    cv2.imwrite(str(img), np.random.default_rng(0).integers(0, 255, (h, w, 3), np.uint8))
    return ply, img


def run(capsys, *args):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.parametrize("ext", ["spz", "sog"])
def test_sharp_camera_survives_in_the_sidecar(tmp_path, capsys, ext):
    ply, img = sharp_scene(tmp_path)
    out = tmp_path / f"c.{ext}"
    code, stdout, err = run(
        capsys, "compact", ply, "-i", img, "-r", "0.5", "-T", "0", "-o", out, "--json"
    )
    assert code == 0, err
    rep = json.loads(stdout)
    side = sidecar_path(out)
    assert rep["sidecar"] == str(side) and side.exists()
    assert rep["format"] == ext and rep["file_bytes_after"] == out.stat().st_size
    assert any("written to" in w and "intrinsic" in w for w in rep["warnings"])
    back = F.read_any(out)
    cam_in = camera_from_ply(read_gaussians(ply).header)
    cam_back = camera_from_ply(back.header)
    assert cam_back.to_dict() == cam_in.to_dict()
    assert back.layout == "sharp"
    frame = back.header.element("frame").data
    assert frame[frame.dtype.names[0]].tolist() == [1, len(back)]
    # compact can use it again (no --camera), and back to .ply in SHARP's layout.
    again = tmp_path / "again.ply"
    code, _, err = run(capsys, "compact", out, "-i", img, "-r", "0.5", "-T", "0", "-o", again)
    assert code == 0, err
    assert read_gaussians(again).layout == "sharp"
    # The sidecar follows the output's no-overwrite rule.
    other = tmp_path / f"c.{'sog' if ext == 'spz' else 'spz'}"
    code, _, err = run(capsys, "compact", ply, "-i", img, "-r", "0.5", "-T", "0", "-o", other)
    assert code == 1 and "sidecar camera file exists" in err and not other.exists()


def test_unwritable_extension_is_a_usage_error_before_work(tmp_path, capsys):
    ply, img = sharp_scene(tmp_path)
    code, _, err = run(capsys, "compact", ply, "-i", img, "-r", "0.5", "-o", tmp_path / "x.ksplat")
    assert code == 2 and "cannot write .ksplat" in err
    assert not (tmp_path / "x.ksplat").exists()


def sh1_scene(tmp_path):
    """An SH degree 1 .ply, a source image and a camera file."""
    import cv2

    ply = tmp_path / "d.ply"
    write_gaussians(scene(n=400, k=3), ply)
    img = tmp_path / "i.png"
    cv2.imwrite(str(img), np.zeros((32, 48, 3), np.uint8))
    cam = tmp_path / "c.json"
    cam.write_text(json.dumps({"width": 48, "height": 32, "fx": 40, "fy": 40, "cx": 24, "cy": 16}))
    return ply, img, cam


def test_compact_to_splat_reports_the_dropped_bands_and_stored_size(tmp_path, capsys):
    ply, img, cam = sh1_scene(tmp_path)
    out = tmp_path / "o.splat"
    code, stdout, err = run(
        capsys, "compact", ply, "-i", img, "-c", cam, "-r", "0.5", "-T", "0", "-o", out, "--json"
    )
    assert code == 0, err
    rep = json.loads(stdout)
    assert rep["format"] == "splat" and rep["sh_degree"] == 0
    assert rep["floats_per_gaussian_after"] == 14
    assert rep["float32_bytes_after"] == 200 * 14 * 4
    assert rep["file_bytes_after"] == 200 * 32 and rep["bytes_per_gaussian_after"] == 32
    assert any("SH degree 1 is reduced to 0" in w for w in rep["warnings"])


def test_sh_degree_above_the_input_is_refused(tmp_path, capsys):
    ply, img, cam = sh1_scene(tmp_path)
    code, _, err = run(
        capsys, "compact", ply, "-i", img, "-c", cam, "-r", "0.5", "--sh-degree", "2",
        "-o", tmp_path / "o.ply",
    )  # fmt: skip
    assert code == 2 and "SH degree 1" in err and not (tmp_path / "o.ply").exists()


def test_stats_names_the_format_and_json_has_one_shape(tmp_path, capsys):
    code, out, _ = run(capsys, "stats", DATA / "tiny.spz", "--json")
    (d,) = json.loads(out)["files"]
    assert code == 0 and d["format"] == "spz v4" and d["gaussians"] == 300
    assert d["bytes_per_gaussian"] == pytest.approx((DATA / "tiny.spz").stat().st_size / 300)
    assert d["quantisation"]["means"].startswith("24-bit fixed point")
    bad = tmp_path / "bad.spz"
    bad.write_bytes(b"not an spz file at all")
    code, out, err = run(capsys, "stats", bad, "--json")
    (e,) = json.loads(out)["files"]
    assert code == 1 and "error" in e and "NGSP" in e["error"]
    assert err.count("\n") == 1 and str(bad) in err


def test_sigmoid_helper_matches_logit_inverse():
    from phgs_cli.io.formats.packing import logit

    p = np.linspace(0.01, 0.99, 50, dtype=np.float32)
    np.testing.assert_allclose(sigmoid(logit(p)), p, atol=1e-6)


def test_sharp_output_recomputes_disparity_as_sharps_writer(tmp_path, capsys):
    ply, img = sharp_scene(tmp_path)
    out = tmp_path / "c.ply"
    code, _, err = run(capsys, "compact", ply, "-i", img, "-r", "0.3", "-T", "0", "-o", out)
    assert code == 0, err
    kept = read_gaussians(out)
    el = kept.header.element("disparity")
    got = el.data[el.properties[0].name]
    # SHARP's save_ply: torch.quantile(1 / z, [0.1, 0.9]) (linear interpolation).
    want = np.quantile(1.0 / kept.means[:, 2].astype(np.float64), [0.1, 0.9])
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # and SHARP's writer always writes colour space 0 (sRGB).
    cs = kept.header.element("color_space")
    assert cs.data[cs.properties[0].name].tolist() == [0]


def test_ply_format_option_writes_little_endian(tmp_path, capsys):
    ply, img = sharp_scene(tmp_path)
    gs = read_gaussians(ply)
    big = tmp_path / "big.ply"
    write_gaussians(gs, big, format="binary_big_endian")
    out = tmp_path / "le.ply"
    code, _, err = run(
        capsys, "compact", big, "-i", img, "-r", "0.5", "-T", "0", "-o", out,
        "--ply-format", "binary_little_endian",
    )  # fmt: skip
    assert code == 0, err
    assert out.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    code, _, err = run(
        capsys, "compact", big, "-i", img, "-r", "0.5", "-o", tmp_path / "x.spz",
        "--ply-format", "ascii",
    )  # fmt: skip
    assert code == 2 and "applies to .ply output" in err


def test_render_uses_the_sidecar_camera_of_a_compressed_file(tmp_path, capsys):
    ply, img = sharp_scene(tmp_path, n=600)
    out = tmp_path / "c.spz"
    assert run(capsys, "compact", ply, "-i", img, "-r", "0.5", "-T", "0", "-o", out)[0] == 0
    png = tmp_path / "c.png"
    code, _, err = run(capsys, "render", out, "-o", png)
    assert code == 0, err
    import cv2

    assert cv2.imread(str(png)).shape[:2] == (32, 48)  # the embedded camera's image size
