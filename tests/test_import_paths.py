"""Deprecated import paths hand on the very objects of the modules that own them, and nothing
inside the project imports through them."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# Deprecated path -> the module that owns its names (docs/library.md, "Import paths").
SHIMS = {
    "phgs_cli.atomic": "phgs_cli.io.atomic",
    "phgs_cli.camera": "phgs_cli.io.camera",
    "phgs_cli.image": "phgs_cli.io.image",
    "phgs_cli.manifest": "phgs_cli.io.manifest",
    "phgs_cli.outputs": "phgs_cli.io.outputs",
    "phgs_cli.tensorfile": "phgs_cli.io.tensorfile",
    "phgs_cli.ply": "phgs_cli.io.ply",
    "phgs_cli.formats": "phgs_cli.io.formats",
    "phgs_cli.metrics": "phgs_cli.evaluate.metrics",
    "phgs_cli.render_views": "phgs_cli.evaluate.render_views",
    "phgs_cli.pixels": "phgs_cli.reduce.pixels",
    "phgs_cli.scores": "phgs_cli.reduce.scores",
    "phgs_cli.sampling": "phgs_cli.reduce.sampling",
    "phgs_cli.compact": "phgs_cli.pipeline",
    "phgs_cli.batch_dask": "phgs_cli.batch.cluster",
    "phgs_cli.resume": "phgs_cli.batch.resume",
}

# Packages at old module paths: each answers every name its module defines...
OLD_MODULES = {
    "phgs_cli.batch": "phgs_cli.batch.rows",
    "phgs_cli.evaluate": "phgs_cli.evaluate.quality",
}
# ...and, for one release, these names owned elsewhere: name -> (module, name there).
OLD_NAMES = {
    "phgs_cli.evaluate": {
        "View": ("phgs_cli.io.scene", "View"),
        "load_source": ("phgs_cli.io.scene", "load_source"),
        "load_targets": ("phgs_cli.io.scene", "load_targets"),
        "scenes_of": ("phgs_cli.io.scene", "scenes_of"),
        "default_eps2d": ("phgs_cli.raster", "default_eps2d"),
        "render": ("phgs_cli.raster", "render_image"),
    },
}


def _source(module: str) -> Path:
    path = ROOT.joinpath(*module.split("."))
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


def _defined_names(module: str) -> set[str]:
    """The module's ``__all__``, else the public names its own top-level code binds."""
    tree = ast.parse(_source(module).read_text())
    names = set()
    for node in tree.body:
        targets = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, ast.AnnAssign):
            targets = [node.target]
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        for t in targets:
            if isinstance(t, ast.Name) and t.id == "__all__":
                return set(ast.literal_eval(node.value))
            if isinstance(t, ast.Name):
                names.add(t.id)
    return {n for n in names if not n.startswith("_")}


@pytest.mark.parametrize("old, new", sorted({**SHIMS, **OLD_MODULES}.items()))
def test_an_old_path_exposes_the_objects_of_its_new_path(old, new):
    shim, owner = importlib.import_module(old), importlib.import_module(new)
    names = _defined_names(new)
    assert names
    assert set(shim.__all__) == names
    for name in names:
        assert getattr(shim, name) is getattr(owner, name), f"{old}.{name}"


@pytest.mark.parametrize("package", sorted(OLD_NAMES))
def test_a_package_at_an_old_module_path_answers_its_old_names(package):
    pkg = importlib.import_module(package)
    for name, (module, real) in OLD_NAMES[package].items():
        assert getattr(pkg, name) is getattr(importlib.import_module(module), real), name


def test_the_top_level_api_names_its_owners():
    import phgs_cli

    for name in phgs_cli.__all__:
        assert getattr(phgs_cli, name) is not None, name
    assert (
        phgs_cli.compact_gaussians is importlib.import_module("phgs_cli.pipeline").compact_gaussians
    )
    assert phgs_cli.read_gaussians is importlib.import_module("phgs_cli.io.ply").read_gaussians


def _imported_modules(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module
            for alias in node.names:  # `from phgs_cli import camera`
                yield node.lineno, f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name


def test_the_project_imports_no_deprecated_path():
    shim_files = {_source(old) for old in SHIMS}
    old_names = {f"{package}.{name}" for package, names in OLD_NAMES.items() for name in names}
    found = []
    for folder in ("phgs_cli", "tests", "benchmarks", "examples"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path in shim_files or path == Path(__file__).resolve():
                continue
            for line, module in _imported_modules(path):
                if module in old_names or any(
                    module == old or module.startswith(old + ".") for old in SHIMS
                ):
                    found.append(f"{path.relative_to(ROOT)}:{line}: {module}")
    assert not found, found
