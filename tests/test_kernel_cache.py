"""phgs's cached kernels load without numba's compiler start-up, and still compute the same."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

from phgs_cli.kernel_cache import _ours

ROOT = Path(__file__).resolve().parent.parent

# Sorts with an allocating kernel (the runtime must be up) and a threaded one (chunks on
# several threads at once), then reports numba's cache hits and whether its compiler's
# lowering modules were imported.
_PROBE = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from phgs_cli.raster.tiles import depth_order
    from phgs_cli.reduce.covariance import covariances
    rng = np.random.default_rng(0)
    d = rng.integers(1, 50, 5000).astype(np.float32)
    order = depth_order(d)
    q = rng.normal(size=(3000, 4)).astype(np.float32)
    s = rng.normal(-2, 0.5, (3000, 3)).astype(np.float32)
    cov = covariances(q, s)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    r = np.stack([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]).transpose(2, 0, 1)
    full = np.einsum("nij,nj,nkj->nik", r, np.exp(2.0 * s.astype(np.float64)), r)
    ref = full[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    from phgs_cli import sorting
    print(json.dumps({
        "sorted": bool((order == np.argsort(d, kind="stable")).all()),
        "cov": cov.tolist(),
        "cov_error": float(np.abs(cov - ref).max() / np.abs(ref).max()),
        "hits": sum(sorting._radix_pass.stats.cache_hits.values()),
        "linalg": "numba.np.linalg" in sys.modules,
    }))
    """
)


def _probe(cache: Path, extra_env: dict | None = None) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), **(extra_env or {}))
    res = subprocess.run(
        [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, cwd=ROOT
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_cached_kernels_load_without_the_compiler_and_agree(tmp_path):
    cold = _probe(tmp_path / "cache")
    assert cold["sorted"] and cold["hits"] == 0
    assert cold["linalg"]  # compiling refreshes numba's compiler
    warm = _probe(tmp_path / "cache")
    assert warm["hits"] == 1
    assert warm["sorted"]
    assert not warm["linalg"]  # loaded from the cache without it
    assert warm["cov"] == cold["cov"]
    assert warm["cov_error"] < 1e-6


def test_other_packages_kernels_keep_numbas_own_load():
    def kernel():
        return None

    for module, ours in [
        ("phgs_cli.raster.tiles", True),
        ("phgs_cli", True),
        ("phgs_cli_extra.x", False),
        ("numpy", False),
        (None, False),
    ]:
        kernel.__module__ = module
        assert _ours(types.SimpleNamespace(_py_func=kernel)) is ours, module
    assert _ours(types.SimpleNamespace()) is False


def test_other_numba_internals_leave_numbas_own_load(monkeypatch):
    from numba.core import caching

    from phgs_cli import kernel_cache

    class Renamed:  # a numba whose cache loads under another name
        def load_overload(self, sig, target_context):
            return "numba's own"

    class Resigned(Renamed):  # ... or takes other arguments
        def _load_overload(self, sig, target_context, extra):
            return None

        def _guard_against_spurious_io_errors(self):
            return None

    for fake in (Renamed, Resigned):
        monkeypatch.setattr(kernel_cache, "_installed", False)
        monkeypatch.setattr(caching, "Cache", fake)
        assert kernel_cache.install() is False
        assert fake().load_overload(None, None) == "numba's own"
