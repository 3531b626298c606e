"""The first run: kernels cached where the install is read-only, the cold-cache notice."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import phgs_cli

PACKAGE = Path(phgs_cli.__file__).resolve().parent

# Compiles one small kernel, reports whether numba took it from the cache, and where the
# cache is (the rasterizer's folder, as the cold-cache notice names it).
_PROBE = textwrap.dedent(
    """
    import numpy as np
    from phgs_cli import warmup
    from phgs_cli.reduce import neighbours
    neighbours.spatial_order(np.random.default_rng(0).normal(size=(10, 3)))
    stats = neighbours.morton_codes.stats
    print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
    print(stats.cache_path)
    print(warmup.cache_folder())
    """
)


def _copy_package(tmp_path: Path) -> Path:
    root = tmp_path / "site"
    shutil.copytree(PACKAGE, root / "phgs_cli", ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _run_read_only(root: Path, home: Path) -> list[str]:
    """The probe with ``root`` mounted read-only (a user and mount namespace)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(HOME=str(home), PYTHONPATH=str(root), XDG_CACHE_HOME=str(home / ".cache"))
    script = (
        f"mount --bind {root} {root} && mount -o remount,bind,ro {root} && "
        f'! touch {root}/probe 2>/dev/null && exec {sys.executable} -c "$PROBE"'
    )
    env["PROBE"] = _PROBE
    res = subprocess.run(
        ["unshare", "-rm", "sh", "-c", script], env=env, capture_output=True, text=True,
        cwd=home,  # not the checkout: python -c imports from its working folder first
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return res.stdout.split("\n")


def _can_mount_read_only() -> bool:
    if shutil.which("unshare") is None:
        return False
    res = subprocess.run(["unshare", "-rm", "true"], capture_output=True)
    return res.returncode == 0


@pytest.mark.skipif(not _can_mount_read_only(), reason="needs unshare -rm (user namespaces)")
def test_a_read_only_install_caches_its_kernels_in_the_user_folder(tmp_path):
    root = _copy_package(tmp_path)
    home = tmp_path / "home"
    home.mkdir()
    counts, path, folder, _ = _run_read_only(root, home)
    assert counts == "0 1"  # cache hits, misses: compiled on the first run
    assert Path(path).is_relative_to(home / ".cache")
    assert Path(folder).is_relative_to(home / ".cache")  # what the notice names
    assert list(Path(path).glob("neighbours.morton_codes-*.nbi"))
    assert not list(root.rglob("*.nbi"))  # nothing written into the install
    counts, *_ = _run_read_only(root, home)
    assert counts == "1 0"  # the second run loads it


@pytest.mark.slow
def test_the_cold_cache_notice_appears_once_and_names_the_cache(tmp_path):
    example = Path(__file__).resolve().parent.parent / "examples" / "room"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    script = Path(sys.executable).parent / "phgs"  # the installed command, as a user runs it
    if not script.exists():
        pytest.skip("no installed phgs command beside this interpreter")
    cmd = [
        str(script), "compact", str(example / "dense.ply"),
        "--image", str(example / "source.png"), "--camera", str(example / "camera.json"),
        "--keep", "0.25", "-o", str(tmp_path / "out.ply"), "--json",
    ]  # fmt: skip
    # Run from a folder holding another copy of the package, as the README's example runs from
    # a checkout beside an install: the helpers must compile the running copy's kernels.
    work = _copy_package(tmp_path / "checkout")
    cold = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=work)
    assert cold.returncode == 0, cold.stderr
    assert len(list((tmp_path / "cache").glob("raster_*"))) == 1
    notices = [x for x in cold.stderr.splitlines() if "compiling phgs's CPU kernels" in x]
    assert len(notices) == 1
    assert str(tmp_path / "cache") in notices[0]
    warm = subprocess.run([*cmd, "--force"], env=env, capture_output=True, text=True, cwd=work)
    assert warm.returncode == 0, warm.stderr
    assert "compiling" not in warm.stderr
    # The warm run compiled nothing: the fit waited for no background compile.
    assert '"compile_wait"' not in warm.stdout
    assert '"compile_wait"' in cold.stdout
