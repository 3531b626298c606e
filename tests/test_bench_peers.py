"""bench_peers.py's phgs command line for one- and several-view scene folders."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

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


def test_phgs_runs_from_the_tree_on_pythonpath_when_started_from_a_checkout(tmp_path, monkeypatch):
    # An experiment tree whose phgs_cli only records that it ran.
    marker = tmp_path / "ran"
    fake = tmp_path / "tree" / "phgs_cli"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "__main__.py").write_text(f"open({str(marker)!r}, 'w').write('tree')\n")
    monkeypatch.chdir(ROOT)  # the checkout's root holds the real phgs_cli
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "tree"))
    bench_peers.timed([sys.executable, "-m", "phgs_cli"])
    assert marker.read_text() == "tree"


def test_phgs_cmd_names_absolute_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cmd = bench_peers.phgs_cmd(Path("scene"), 0.5, Path("out.ply"), [])
    assert cmd[4] == str(tmp_path / "scene" / "dense.ply")
    assert cmd[cmd.index("-o") + 1] == str(tmp_path / "out.ply")
