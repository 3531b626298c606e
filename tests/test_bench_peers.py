"""bench_peers.py's phgs command line for one- and several-view scene folders."""

from __future__ import annotations

import importlib.util
import json

import pytest
from helpers import ROOT

_spec = importlib.util.spec_from_file_location(
    "bench_peers", ROOT / "benchmarks" / "bench_peers.py"
)
bench_peers = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_peers)


def test_a_single_view_folder_runs_with_its_photo_and_camera(tmp_path):
    assert bench_peers.source_view_args(tmp_path, with_images=True) == [
        "--image", str(tmp_path / "source.png"), "--camera", str(tmp_path / "camera.json"),
    ]  # fmt: skip
    assert bench_peers.source_view_args(tmp_path, with_images=False) == [
        "--camera", str(tmp_path / "camera.json"),
    ]  # fmt: skip


def test_a_views_folder_runs_with_the_views_file_or_its_cameras_without_photos(tmp_path):
    views = {"views": [{"image": "source.png", "camera": "camera.json"},
                       {"image": "views/01.png", "camera": "views/01.json"}]}  # fmt: skip
    (tmp_path / "views.json").write_text(json.dumps(views))
    assert bench_peers.source_view_args(tmp_path, with_images=True) == [
        "--views", str(tmp_path / "views.json"),
    ]  # fmt: skip
    assert bench_peers.source_view_args(tmp_path, with_images=False) == [
        "--camera", str(tmp_path / "camera.json"), "--camera", str(tmp_path / "views" / "01.json"),
    ]  # fmt: skip
    cmd = bench_peers.phgs_cmd(tmp_path, 0.25, tmp_path / "o.ply", ["--no-image", "--seed", "1"])
    assert "--image" not in cmd and "--views" not in cmd and "--no-image" not in cmd
    assert cmd[-2:] == ["--seed", "1"] and cmd.count("--camera") == 2


def test_an_inline_camera_cannot_become_a_camera_flag(tmp_path):
    cam = {"width": 4, "height": 4, "fx": 4, "fy": 4, "cx": 2, "cy": 2}
    (tmp_path / "views.json").write_text(json.dumps([{"camera": cam}]))
    with pytest.raises(ValueError, match="entry 0: the camera is not a file name"):
        bench_peers.source_view_args(tmp_path, with_images=False)
