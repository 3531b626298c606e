"""Packaging: every subpackage is listed in pyproject.toml, so a plain install is complete, and
the top-level API hands on the objects of the modules that own them."""

from __future__ import annotations

import importlib
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent


def test_every_subpackage_is_listed():
    # setuptools cannot find phgs_cli.weights (the top-level weights/ folder) by itself, so the
    # list is written out and this test keeps it whole.
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "phgs_cli").rglob("__init__.py")
    }
    assert found | {"phgs_cli.weights"} == listed


def test_the_top_level_api_names_its_owners():
    import phgs_cli

    for name in phgs_cli.__all__:
        assert getattr(phgs_cli, name) is not None, name
    assert (
        phgs_cli.compact_gaussians is importlib.import_module("phgs_cli.pipeline").compact_gaussians
    )
    assert phgs_cli.read_gaussians is importlib.import_module("phgs_cli.io.ply").read_gaussians
