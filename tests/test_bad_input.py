"""Every kind of bad input: one stderr line naming the file and the problem, no output written."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import BASE_PROPS, digest, ply_bytes, run

from phgs_cli.cli import main
from phgs_cli.errors import PhgsError

PROPS = BASE_PROPS


def _nan_values():
    v = np.random.default_rng(0).standard_normal((40, 14))
    v[:, 2] = np.abs(v[:, 2]) + 1
    v[7, 6] = np.nan
    v[9, 0] = np.inf
    return v


CASES = [
    # (name, ply bytes or None for good.ply, extra args, exit code, expected stderr after "phgs: ")
    ("not a ply", b"hello world\n", [], 1, "{ply}: not a PLY file (it does not start with 'ply')"),
    (
        "truncated body",
        ply_bytes(40, 25),
        [],
        1,
        "{ply}: element 'vertex': truncated body: the header declares 40 rows (2240 bytes) "
        "but the file holds only 1400 bytes for them (about 25 rows)",
    ),
    (
        "header claims far more than the file",
        ply_bytes(10**12, 3),
        [],
        1,
        "{ply}: element 'vertex': truncated body: the header declares 1000000000000 rows "
        "(56000000000000 bytes) but the file holds only 168 bytes for them (about 3 rows)",
    ),
    (
        "missing properties",
        ply_bytes(5, 5, PROPS[:6] + PROPS[7:]),
        [],
        1,
        "{ply}: element 'vertex': missing required properties: opacity",
    ),
    (
        "zero gaussians",
        ply_bytes(0, 0),
        [],
        1,
        "{ply}: element 'vertex': the file holds zero Gaussians",
    ),
    (
        "nan and inf",
        ply_bytes(40, 40, values=_nan_values()),
        [],
        1,
        "{ply}: 2 Gaussians have NaN or Inf parameters (first: row 7, opacity_logits); "
        "pass --drop-invalid to drop them",
    ),
    (
        "keep above one",
        None,
        ["--keep", "1.5"],
        2,
        "keep ratio must be in (0, 1], got 1.5",
    ),
    ("keep zero", None, ["--keep", "0"], 2, "keep ratio must be in (0, 1], got 0.0"),
    (
        "keep and count",
        None,
        ["--keep", "0.5", "--count", "3"],
        2,
        "give only one of --keep, --count, --max-mb",
    ),
    (
        "unknown score",
        None,
        ["--score", "magic"],
        2,
        "unknown score 'magic'; choose from im, opacity, edge, entropy, random, "
        "contribution, lightgaussian, pup",
    ),
    ("negative steps", None, ["-T", "-1"], 2, "--refine-steps must be >= 0"),
    (
        "tiny refine size",
        None,
        ["--refine-size", "8"],
        2,
        "--refine-size must be 0 (full size) or at least 16 pixels, got 8",
    ),
]


@pytest.mark.parametrize("name,data,extra,code,message", CASES, ids=[c[0] for c in CASES])
def test_bad_ply_and_options(scene, capsys, name, data, extra, code, message):
    ply = scene / "in.ply"
    ply.write_bytes(data if data is not None else (scene / "good.ply").read_bytes())
    before = digest(ply)
    args = ["compact", ply, "--image", scene / "source.png", "--camera", scene / "camera.json"]
    if "--keep" not in extra and "--count" not in extra:
        args += ["--keep", "0.5"]
    got, out, err = run(capsys, *args, *extra)
    assert got == code
    assert err == "phgs: " + message.format(ply=ply) + "\n"
    assert out == ""
    assert not (scene / "in.compact.ply").exists()
    assert digest(ply) == before
    assert sorted(p.name for p in scene.iterdir()) == [
        "camera.json",
        "good.ply",
        "in.ply",
        "source.png",
    ]


def test_drop_invalid_drops_and_reports(scene, capsys):
    ply = scene / "in.ply"
    ply.write_bytes(ply_bytes(40, 40, values=_nan_values()))
    got, out, _ = run(
        capsys,
        "compact",
        ply,
        "--image",
        scene / "source.png",
        "--camera",
        scene / "camera.json",
        "--keep",
        "0.5",
        "--drop-invalid",
        "--json",
    )
    assert got == 0
    rep = json.loads(out)
    assert rep["dropped_invalid"] == 2
    assert rep["gaussians_before"] == 40
    assert rep["gaussians_after"] == 19  # floor(0.5 * 38 valid)


IMAGE_CAMERA_OUTPUT = [
    (
        "unreadable image",
        "image",
        b"not an image",
        1,
        "{f}: cannot decode the image (not a PNG/JPEG/... file, or truncated)",
    ),
    # A named input that is not there, or two inputs that do not fit together, is a usage
    # error (docs/views.md); one that is there but malformed is not.
    ("missing image", "image", None, 2, "{f}: --image: no such image file"),
    (
        "bad camera json",
        "camera",
        b"{width: 3",
        1,
        "{f}: camera file is not valid JSON "
        "(Expecting property name enclosed in double quotes, line 1)",
    ),
    (
        "camera lacks keys",
        "camera",
        b'{"width": 128, "height": 96, "fx": 100}',
        1,
        "{f}: camera is missing fy, cx, cy",
    ),
    ("missing camera", "camera", None, 2, "{f}: --camera: no such camera file"),
    (
        "aspect mismatch",
        "camera",
        b'{"width": 100, "height": 100, "fx": 90, "fy": 90, "cx": 50, "cy": 50}',
        2,
        "{f}: image is 96x64 but the camera is 100x100: aspect ratios differ (1.5000 vs 1.0000)",
    ),
]


@pytest.mark.parametrize(
    "name,which,data,code,message", IMAGE_CAMERA_OUTPUT, ids=[c[0] for c in IMAGE_CAMERA_OUTPUT]
)
def test_bad_image_and_camera(scene, capsys, name, which, data, code, message):
    f = scene / ("bad.png" if which == "image" else "bad.json")
    if data is not None:
        f.write_bytes(data)
    image = f if which == "image" else scene / "source.png"
    camera = f if which == "camera" else scene / "camera.json"
    ply = scene / "good.ply"
    got, out, err = run(
        capsys, "compact", ply, "--image", image, "--camera", camera, "--keep", "0.5"
    )
    assert (got, out) == (code, "")
    assert err == "phgs: " + message.format(f=f) + "\n"
    assert not (scene / "good.compact.ply").exists()


def test_no_camera_anywhere(scene, capsys):
    ply = scene / "good.ply"
    got, _, err = run(capsys, "compact", ply, "--image", scene / "source.png", "--keep", "0.5")
    assert got == 2
    assert err == f"phgs: {ply}: the file embeds no camera: pass --camera CAM.json\n"
    assert not (scene / "good.compact.ply").exists()


@pytest.mark.parametrize("case", ["folder missing", "equals input", "exists"])
def test_bad_output(scene, capsys, case):
    ply = scene / "good.ply"
    before = digest(ply)
    out_path = {
        "folder missing": scene / "nope" / "out.ply",
        "equals input": scene / "." / "good.ply",
        "exists": scene / "old.ply",
    }[case]
    (scene / "old.ply").write_bytes(b"an earlier output")
    expected = {
        "folder missing": f"output folder '{scene / 'nope'}' does not exist",
        "equals input": f"output is the input {ply}; inputs are never modified",
        "exists": "output exists (pass --force to overwrite)",
    }[case]
    img_before = digest(scene / "source.png")
    got, _, err = run(
        capsys,
        "compact",
        ply,
        "--image",
        scene / "source.png",
        "--camera",
        scene / "camera.json",
        "--keep",
        "0.5",
        "-o",
        out_path,
    )
    assert got == 1
    assert err == f"phgs: {out_path}: {expected}\n"
    assert digest(ply) == before and digest(scene / "source.png") == img_before
    assert not (scene / "nope").exists()


def test_stats_bad_file_is_one_line(tmp_path, capsys):
    p = tmp_path / "x.ply"
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n")
    got, out, err = run(capsys, "stats", p)
    assert got == 1 and out == ""
    assert err == f"phgs: {p}: no 'end_header' line found: not a PLY file or a truncated header\n"


def test_debug_shows_traceback(tmp_path):
    p = tmp_path / "x.ply"
    p.write_bytes(b"junk")
    from phgs_cli.errors import PlyError

    with pytest.raises(PlyError):
        main(["--debug", "stats", str(p)])


def test_debug_is_the_root_option_not_a_word_anywhere(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # A file called --debug is a file: no traceback, one line.
    assert main(["stats", "--", "--debug"]) == 1
    assert capsys.readouterr().err == "phgs: --debug: no such file\n"
    # After the command it is no option of the command (as before): a usage error.
    assert main(["stats", "--debug", "x.ply"]) == 2
    assert "No such option: --debug" in capsys.readouterr().err
    # The root option ends with the run: the next run without it reports one line again.
    with pytest.raises(PhgsError):
        main(["--debug", "stats", "x.ply"])
    assert main(["stats", "x.ply"]) == 1
    assert capsys.readouterr().err.endswith("phgs: x.ply: no such file\n")


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--init", "{tmp}/none.safetensors"], "{tmp}/none.safetensors: no such weights file"),
        (
            ["--init", "{tmp}/none.safetensors", "--resume", "{tmp}/x.ckpt"],
            "--init and --resume exclude each other (a checkpoint holds the weights)",
        ),
        (["--resume", "{tmp}/none.ckpt"], "{tmp}/none.ckpt: no such checkpoint"),
        (
            ["--resume", "{tmp}/junk.ckpt"],
            "{tmp}/junk.ckpt: not a safetensors checkpoint (bad header length)",
        ),
        (
            ["--resume", "{tmp}/dict.ckpt"],
            "{tmp}/dict.ckpt: checkpoint is a pickle (torch.save) file; phgs never unpickles "
            "files (they can run code): convert a file you trust with "
            "scripts/convert_checkpoint.py",
        ),
        (["--train-steps", "0"], "--train-steps and --batch must be at least 1"),
        (["--steps", "0"], "--train-steps and --batch must be at least 1"),
        (["--keep", "1.5"], "--keep ratios must be in (0, 1]"),
    ],
)
def test_train_bad_options(example_dir, tmp_path, capsys, extra, message):
    import torch

    out = tmp_path / "w.safetensors"
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    torch.save({"model": {}}, tmp_path / "dict.ckpt")
    args = [a.format(tmp=tmp_path) for a in extra]
    got, stdout, err = run(capsys, "train", example_dir, "--out", out, *args)
    assert got != 0 and stdout == ""
    assert err.strip().endswith(message.format(tmp=tmp_path)) and err.count("\n") == 1
    assert not out.exists()


def _library_calls():
    """(call, message) pairs: public library calls with bad options."""
    from phgs_cli.fit import FitOptions
    from phgs_cli.options import (
        CompactOptions,
        Limits,
        OutputOptions,
        ReduceOptions,
        RefinerOptions,
    )
    from phgs_cli.pipeline import compact_gaussians
    from phgs_cli.reduce import MergeOptions, merge_reduce, prune

    def compact(keep=0.5, **parts):
        """A compaction whose options are built inside the call (so their checks run there)."""

        def call(gs, img, cam):
            built = {name: kind(**kw) for name, (kind, kw) in parts.items()}
            opts = CompactOptions(reduce=ReduceOptions(keep=keep), **built)
            return compact_gaussians(gs, img, cam, opts)

        return call

    def kw(kind, **values):
        return kind, values

    return [
        (compact(output=kw(OutputOptions, sh_degree=5)), "--sh-degree must be 0, 1, 2 or 3, got 5"),
        (lambda gs, img, cam: ReduceOptions(score="x"), "unknown score 'x'; choose from im, "),
        (lambda gs, img, cam: ReduceOptions(method="y"), "unknown method 'y'; choose from merge, "),
        (compact(keep=2.0), "keep ratio must be in (0, 1], got 2.0"),
        (compact(fit=kw(FitOptions, iterations=-1)), "fit iterations must be 0..10000, got -1"),
        (compact(refiner=kw(RefinerOptions, steps=-1)), "--refine-steps must be >= 0"),
        (compact(refiner=kw(RefinerOptions, size=8)), "--refine-size must be 0 (full size) or "),
        (compact(limits=kw(Limits, max_image_megapixels=0.0)), "--max-megapixels must be a "),
        (lambda gs, img, cam: CompactOptions(fit=20), "CompactOptions.fit must be a FitOptions"),
        (
            lambda gs, img, cam: CompactOptions(merge=FitOptions()),
            "CompactOptions.merge must be a MergeOptions, got FitOptions",
        ),
        (lambda gs, img, cam: merge_reduce(gs, len(gs) + 1), "cannot keep 40961 of 40960"),
        (lambda gs, img, cam: MergeOptions(neighbours=0), "merge neighbours must be 1..64"),
        (compact(fit=kw(FitOptions, nearby_views=7)), "fit nearby views must be 0..6, got 7"),
        (compact(fit=kw(FitOptions, antialias=-1.0)), "fit antialias must be 0..4 px, got -1.0"),
        (compact(fit=kw(FitOptions, antialias=float("nan"))), "fit antialias must be 0..4 px"),
        (lambda gs, img, cam: FitOptions(footprint=-1.0), "fit footprint weight must be >= 0"),
        (lambda gs, img, cam: FitOptions(footprint=float("inf")), "fit footprint weight must"),
        (lambda gs, img, cam: FitOptions(baseline=0.0), "fit baseline must be in (0, 1]"),
        (
            lambda gs, img, cam: FitOptions(nearby_scale=0.1),
            "fit view scale must be in [0.125, 1], got 0.1",
        ),
        (lambda gs, img, cam: FitOptions(nearby_scale=float("nan")), "fit view scale must be"),
        (lambda gs, img, cam: prune(gs, img, cam, 0.5, score="z"), "unknown score 'z'"),
        (lambda gs, img, cam: gs.with_sh_degree(4), "SH degree must be 0, 1, 2 or 3, got 4"),
    ]


@pytest.mark.parametrize("case", range(len(_library_calls())))
def test_library_calls_refuse_bad_options_with_usage_errors(example_dir, case):
    from phgs_cli.errors import UsageError
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import load_image
    from phgs_cli.io.ply import read_gaussians

    call, message = _library_calls()[case]
    gs = read_gaussians(example_dir / "dense.ply")
    img = load_image(example_dir / "source.png")
    cam = load_camera(example_dir / "camera.json").scaled_to(img.shape[1], img.shape[0])
    with pytest.raises(UsageError) as exc:
        call(gs, img, cam)
    assert str(exc.value).startswith(message)
