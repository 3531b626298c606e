"""Files ``phgs stats`` reads that once broke ``compact`` (issue 30, found by fuzzing): one
clear line, or a finite output of exactly floor(r * N) Gaussians, never a hang or a NaN."""

from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import replace

import numpy as np
import pytest
from helpers import digest, random_gaussians, run

from phgs_cli.io.ply import read_gaussians, write_gaussians
from phgs_cli.reduce.matching import greedy_pairs
from phgs_cli.reduce.merge import merge_reduce
from phgs_cli.reduce.neighbours import has_coincident_group, morton_codes, neighbour_lists


@pytest.fixture
def scene(tmp_path, example_dir):
    for name in ("source.png", "camera.json"):
        shutil.copy(example_dir / name, tmp_path / name)
    return tmp_path


def compact(capsys, scene, ply, *extra):
    out = scene / "out.ply"
    args = ["compact", ply, "--image", scene / "source.png", "--camera", scene / "camera.json",
            "--keep", "0.25", "-o", out, "--quiet", *extra]  # fmt: skip
    code, _, err = run(capsys, *args)
    return code, err, out


def assert_finite(gs):
    for name, v in gs.param_arrays().items():
        assert np.isfinite(v).all(), name


# --- Gaussians that share one centre ------------------------------------------------------


def _one_centre(n: int, zero: bool):
    gs = random_gaussians(n, seed=4)
    if zero:  # every value -0.0: identical Gaussians at the origin, costs all equal
        return replace(gs, **{k: np.full_like(v, -0.0) for k, v in gs.param_arrays().items()})
    return replace(gs, means=np.tile(np.float32([0.1, -0.2, 2.0]), (n, 1)))


def test_coincident_means_get_a_band_of_distinct_neighbours():
    mu = np.zeros((3000, 3))
    mu[2000:] = np.random.default_rng(0).normal(size=(1000, 3))
    nbr = neighbour_lists(mu, 8)
    group = nbr[:2000]
    # Each member of the group lists 8 other members, none twice, and the lists spread
    # over the whole group instead of naming the same few.
    assert ((group >= 0) & (group < 2000)).all()
    assert all(len(set(row)) == 8 and i not in row for i, row in enumerate(group.tolist()))
    assert len(np.unique(group)) == 2000
    # The other points list what a k-d tree over all of them gives, up to the order of
    # equally far partners: the same distances.
    from pykdtree.kdtree import KDTree

    ref, _ = KDTree(mu).query(mu[2000:], k=9)
    got = np.linalg.norm(mu[nbr[2000:]] - mu[2000:, None], axis=2)
    np.testing.assert_allclose(got, ref[:, 1:], rtol=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_the_coincident_group_check_matches_a_count_of_equal_points(seed):
    rng = np.random.default_rng(seed)
    # Groups of 8-11 equal points (some -0.0 against 0.0), distinct points a hair apart
    # (one Morton code, no group), and a spread of ordinary points.
    groups = [np.tile(rng.normal(size=3), (int(rng.integers(8, 12)), 1)) for _ in range(3)]
    hair = rng.normal(size=3) + np.arange(20)[:, None] * 1e-9
    signed = np.zeros((int(rng.integers(8, 12)), 3))
    signed[::2] = -0.0
    mu = np.concatenate([*groups, hair, signed, rng.normal(size=(300, 3))])
    mu = mu[rng.permutation(len(mu))]
    key = mu + 0.0
    codes = morton_codes(key)
    order = np.argsort(codes, kind="stable").astype(np.int64)
    biggest = np.unique(key, axis=0, return_counts=True)[1].max()
    got = [has_coincident_group(key, codes, order, size) for size in range(6, 14)]
    assert got == [biggest > size for size in range(6, 14)]


def test_a_small_coincident_group_fills_up_from_the_nearest_centres():
    mu = np.concatenate([np.zeros((10, 3)), [[1.0, 0, 0], [2.0, 0, 0]]])  # 10 at 0, 2 out
    nbr = neighbour_lists(mu, 10)
    assert sorted(nbr[0, :9].tolist()) == list(range(1, 10))
    assert nbr[0, 9] == 10  # the nearest other centre next


def test_equal_costs_pair_most_of_the_set_in_one_matching():
    n, k = 4000, 8
    nbr = neighbour_lists(np.zeros((n, 3)), k)
    partner = greedy_pairs(np.ones((n, k)), nbr, n // 2)
    assert (partner >= 0).mean() > 0.8


@pytest.mark.parametrize("zero", [False, True], ids=["same-mean", "all-minus-zero"])
def test_merge_of_one_centre_takes_as_many_passes_as_a_normal_file(zero):
    gs = _one_centre(4000, zero)
    res = merge_reduce(gs, 1000)
    normal = merge_reduce(random_gaussians(4000, seed=4), 1000)
    assert len(res.gaussians) == 1000 and res.parts.sum() == 4000
    assert res.passes <= normal.passes + 1
    assert_finite(res.gaussians)


@pytest.mark.parametrize("zero", [False, True], ids=["same-mean", "all-minus-zero"])
def test_compact_of_one_centre_writes_the_exact_count(capsys, scene, zero):
    ply = scene / "one.ply"
    write_gaussians(_one_centre(4000, zero), ply)
    before = digest(ply)
    code, err, out = compact(capsys, scene, ply)
    assert (code, err) == (0, "")
    res = read_gaussians(out)
    assert len(res) == 1000
    assert_finite(res)
    assert digest(ply) == before


# --- finite log-scales whose exp overflows ------------------------------------------------


def _huge_scales(path, value: float, rows=slice(3, None, 100)):
    gs = random_gaussians(2000, seed=5)
    ls = gs.log_scales.copy()
    ls[rows, 1] = value
    write_gaussians(replace(gs, log_scales=ls), path)
    return int(np.zeros(2000)[rows].size)


@pytest.mark.parametrize("value", [1e30, 88.8])
def test_a_log_scale_whose_exp_overflows_is_refused_naming_row_and_property(capsys, scene, value):
    ply = scene / "huge.ply"
    n_bad = _huge_scales(ply, value)
    before = digest(ply)
    code, err, out = compact(capsys, scene, ply)
    assert (code, err) == (
        1,
        f"phgs: {ply}: {n_bad} Gaussians have NaN or Inf parameters or a scale that overflows "
        f"float32 (first: row 3, scale_1 = {value:g}); pass --drop-invalid to drop them\n",
    )
    assert not out.exists() and digest(ply) == before
    code, doc, _ = run(capsys, "stats", "--json", ply)  # stats reads it, and counts them
    assert code == 0 and json.loads(doc)["files"][0]["invalid_gaussians"] == n_bad


def test_drop_invalid_drops_the_overflowing_scales_and_writes_finite(capsys, scene):
    ply = scene / "huge.ply"
    n_bad = _huge_scales(ply, 1e30)
    before = digest(ply)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, err, out = compact(capsys, scene, ply, "--drop-invalid")
    assert (code, err) == (0, "")
    assert not [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    res = read_gaussians(out)
    assert len(res) == (2000 - n_bad) // 4
    assert_finite(res)
    assert not res.invalid_mask().any()
    assert digest(ply) == before


def test_large_scales_that_stay_finite_compact_without_overflow(capsys, scene):
    ply = scene / "large.ply"
    _huge_scales(ply, 80.0)  # exp(80) is a finite float32; its square is not
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, err, out = compact(capsys, scene, ply)
    assert (code, err) == (0, "")
    assert not [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    res = read_gaussians(out)
    assert len(res) == 500
    assert_finite(res)
    assert not res.invalid_mask().any()


def test_a_merge_of_far_apart_means_caps_the_scale_below_overflow():
    gs = random_gaussians(2, seed=6)
    same = {k: np.repeat(v[:1], 2, axis=0) for k, v in gs.param_arrays().items()}
    # Equal weights: the merged spread along x is the half distance, a float32's largest.
    big = np.finfo(np.float32).max
    same["means"] = np.float32([[-big, 0, 0], [big, 0, 0]])
    gs = replace(gs, **same)
    res = merge_reduce(gs, 1)
    assert_finite(res.gaussians)
    assert not res.gaussians.invalid_mask().any()


# --- a list property whose count is really a value -----------------------------------------


def test_an_absurd_binary_list_length_is_one_line_for_stats_and_compact(capsys, scene):
    good = scene / "good.ply"
    write_gaussians(random_gaussians(2000, seed=7), good)
    raw = good.read_bytes()
    ply = scene / "list.ply"
    # The opacity's float bytes become a uint count of doubles: far past the file's end.
    data = raw.replace(b"property float opacity\n", b"property list uint double opacity\n")
    ply.write_bytes(data)
    before = digest(ply)
    head = data[: data.index(b"end_header\n") + len(b"end_header\n")]
    props = [ln.split()[-1] for ln in head.split(b"\n") if ln.startswith(b"property")]
    at = len(head) + 4 * props.index(b"opacity")  # every property before it is a float
    n = int(np.frombuffer(data, "<u4", 1, at)[0])
    left = len(data) - at - 4
    line = (
        f"phgs: {ply}: element 'vertex', row 0, property 'opacity': list length {n} needs "
        f"{8 * n} bytes but the file holds only {left} after it (a wrong list count type, "
        "or a truncated file?)\n"
    )
    assert run(capsys, "stats", ply) == (1, "", line)
    code, err, out = compact(capsys, scene, ply)
    assert (code, err) == (1, line)
    assert not out.exists() and digest(ply) == before


def test_an_absurd_ascii_list_length_is_one_line(capsys, tmp_path):
    ply = tmp_path / "list.ply"
    ply.write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
        b"property list uint double y\nend_header\n1 4000000000 2\n1 1 2\n"
    )
    assert run(capsys, "stats", ply) == (
        1,
        "",
        f"phgs: {ply}: element 'vertex', row 0, property 'y': the row ends early (3 values)\n",
    )


# --- a photo far larger than the work needs --------------------------------------------------


def _photo(path, w, h, quality=90):
    import cv2

    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([x / w, y / h, 0.5 + 0.5 * np.sin(x / 9) * np.cos(y / 13)], -1) * 255
    cv2.imwrite(str(path), img.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return path


@pytest.mark.parametrize("ext", ["jpg", "png"])
def test_a_large_image_is_reduced_while_decoded_to_what_fit_long_side_gives(tmp_path, ext):
    from phgs_cli.io.image import fit_long_side, load_image

    path = _photo(tmp_path / f"big.{ext}", 2400, 1350)
    full = fit_long_side(load_image(path), 512)
    got = load_image(path, max_side=512)
    assert got.shape == full.shape == (288, 512, 3) and got.dtype == np.float32
    # PNG: area averaging before the float conversion (8-bit rounding); JPEG: the
    # decoder's 1/4 scaling first, a filter of its own (and a lossy format's).
    if ext == "png":
        assert np.abs(got - full).max() <= 1 / 255
    else:
        assert np.abs(got - full).mean() < 0.01
    assert load_image(path, max_side=4096).shape == (1350, 2400, 3)  # fits: untouched


def test_a_large_jpeg_decodes_in_memory_for_its_reduced_size(tmp_path):
    import subprocess
    import sys

    path = _photo(tmp_path / "big.jpg", 6000, 4000, quality=60)  # 24 MP: 288 MB as float
    # VmHWM, the peak RSS of this process image (ru_maxrss keeps the forking parent's).
    code = (
        "import sys\n"
        "from phgs_cli.io.image import load_image\n"
        "def peak():\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM:'):\n"
        "            return int(line.split()[1]) // 1024\n"
        "base = peak()\n"
        f"img = load_image({str(path)!r}, max_side=int(sys.argv[1]))\n"
        "print(img.shape[1], peak() - base)\n"
    )
    grown = {}
    for side in ("512", "0"):
        out = subprocess.run([sys.executable, "-c", code, side], capture_output=True, text=True,
                             check=True).stdout.split()  # fmt: skip
        grown[side] = (int(out[0]), int(out[1]))
    assert grown["512"][0] == 512 and grown["0"][0] == 6000
    assert grown["0"][1] > 288  # the float image at full size, at the least
    assert grown["512"][1] < 64  # the file's bytes and a 1/8-scale decode
