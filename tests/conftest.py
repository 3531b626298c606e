"""Fixtures the tests share; plain helpers are in helpers.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from helpers import EXAMPLE, SHARED_DATA, ply_bytes


@pytest.fixture
def example_dir() -> Path:
    if not (EXAMPLE / "dense.ply").exists():
        pytest.skip("bundled example missing")
    return EXAMPLE


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("shared/data is not present")
    return SHARED_DATA


@pytest.fixture
def scene(tmp_path, example_dir) -> Path:
    """A folder with the example's source.png and camera.json and a 40-Gaussian good.ply."""
    for name in ("source.png", "camera.json"):
        shutil.copy(example_dir / name, tmp_path / name)
    (tmp_path / "good.ply").write_bytes(ply_bytes(40, 40))
    return tmp_path
