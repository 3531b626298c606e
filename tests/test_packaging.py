"""Packaging: every subpackage is listed in pyproject.toml, so a plain install is complete."""

from __future__ import annotations

from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent


def test_every_subpackage_is_listed():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "phgs_cli").rglob("__init__.py")
    }
    assert found | {"phgs_cli.weights"} == listed
