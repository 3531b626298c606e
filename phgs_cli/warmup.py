"""The first run: the rasterizer's kernels compiled in other processes while this one merges.

numba compiles one kernel at a time on one core and keeps the machine code in its cache:
beside the installed package, or, where that folder is read-only, in the user's cache folder
(``~/.cache/numba``; ``NUMBA_CACHE_DIR`` moves it). On a cold cache ``phgs compact`` needs
the merge's kernels first and the rasterizer's for the fit after them. :func:`start` starts
two child processes, one compiling the render path and one the gradient path on a tiny
scene, while this process reads the file and compiles and runs the merge; the fit calls
:func:`wait` and loads the kernels from the cache.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

_children: list[subprocess.Popen] = []


@dataclass(frozen=True)
class ColdCache:
    """Which kernel groups have nothing cached yet, and where the cache is.

    Attributes:
        groups: cold groups, of ``merge`` and ``raster``.
        folder: the folder numba caches the rasterizer's kernels in.
        background: whether a child process compiles the rasterizer's kernels.
    """

    groups: tuple[str, ...]
    folder: str
    background: bool


def _probes(group: str) -> list:
    """A few kernels of ``group`` whose cache entries stand for the group's."""
    if group == "merge":
        from phgs_cli.reduce import merge, merge_costs, neighbours

        return [merge_costs.KERNELS[0], merge.KERNELS[0], neighbours.KERNELS[0]]
    from phgs_cli.raster import backward, fixed, forward

    return [forward.KERNELS[0], backward.KERNELS[0], fixed.KERNELS[0]]


def _index_path(dispatcher) -> Path | None:
    """The cache index file numba reads for ``dispatcher`` (None: not known)."""
    try:
        return Path(dispatcher._cache._cache_file._index_path)
    except AttributeError:  # numba internals moved: treat the cache as warm
        return None


def cold_groups(groups: tuple[str, ...] = ("merge", "raster")) -> tuple[str, ...]:
    """The kernel groups with a kernel numba has no cache entry for."""
    out = []
    for g in groups:
        paths = [_index_path(d) for d in _probes(g)]
        if any(p is not None and not p.exists() for p in paths):
            out.append(g)
    return tuple(out)


def cache_folder() -> str:
    """Where numba caches the rasterizer's kernels (created by numba when it first writes)."""
    path = _index_path(_probes("raster")[0])
    return "" if path is None else str(path.parent)


def start(fit: bool, merge: bool) -> ColdCache | None:
    """Start compiling the rasterizer's kernels in the background where their cache is cold.

    Args:
        fit: the command will fit (so needs the rasterizer's kernels).
        merge: the command will merge.

    Returns:
        What is cold (None: nothing the command needs).
    """
    wanted = tuple(g for g, need in (("merge", merge), ("raster", fit)) if need)
    cold = cold_groups(wanted)
    if not cold:
        return None
    background = "raster" in cold and not _children
    if background:
        # Two children, the render path and the gradient path: about the merge's compile
        # each, so the three share the two cores.
        _children.extend(
            subprocess.Popen(
                [sys.executable, "-m", "phgs_cli.warmup", step],
                # -m imports from the working folder first: run it where this process's
                # phgs_cli lives, so the child compiles the same files into the same cache
                # (from a checkout's root it would take the checkout's copy, not the install).
                cwd=Path(__file__).resolve().parent.parent,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for step in _STEPS
        )
    return ColdCache(cold, cache_folder(), background)


def wait() -> float:
    """Wait for the background compile, if one runs (the kernels then load from the cache).

    Returns:
        Seconds waited (0.0: none ran).
    """
    if not _children:
        return 0.0
    t = time.perf_counter()
    for child in _children:
        child.wait()
    _children.clear()
    return time.perf_counter() - t


def _tiny_scene():
    """A 64-Gaussian set in front of a 32 x 24 camera, in the dtypes a .ply gives."""
    import numpy as np

    from phgs_cli.gaussians import GaussianSet
    from phgs_cli.io.camera import Camera

    rng = np.random.default_rng(0)
    n = 64
    gs = GaussianSet(
        means=(rng.normal(0, 0.3, (n, 3)) + [0, 0, 3]).astype(np.float32),
        quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
        log_scales=np.full((n, 3), -2.5, np.float32),
        opacity_logits=np.zeros(n, np.float32),
        sh_dc=rng.normal(0, 0.5, (n, 3)).astype(np.float32),
        sh_rest=np.zeros((n, 3, 3), np.float32),
    )
    return gs, Camera(32, 24, 30.0, 30.0, 16, 12)


def compile_forward() -> None:
    """Compile the render path: projection, binning, compositing, the visibility scan.

    The depth sort comes first: the other child needs it too, late, and loads it from the
    cache instead of compiling it a second time.
    """
    import numpy as np

    from phgs_cli.raster.tiles import depth_order
    from phgs_cli.raster.visibility import unseen_in

    depth_order(np.ones(4, np.float32))
    gs, cam = _tiny_scene()
    unseen_in(gs, [cam], 0.3)


def compile_backward() -> None:
    """Compile the fit's path (its fixed-geometry projection and the compositing's backward)
    on arrays typed as the fit passes them; the forward compositing is the other child's.

    The compositing's backward comes first, while the other child compiles the depth sort
    that the fixed projection then loads from the cache.
    """
    import numpy as np

    from phgs_cli.fit.adam import adam_range
    from phgs_cli.parallel import for_ranges
    from phgs_cli.raster import fixed
    from phgs_cli.raster.numpy_api import (
        Settings,
        backward_fixed,
        colour_gradients,
        fixed_view,
        gaussian_arrays,
    )

    gs, cam = _tiny_scene()
    means, quats, log_scales, logits, sh = gaussian_arrays(gs)
    dc = sh[:, 0, :].copy()
    h, w, m = cam.height, cam.width, len(gs)
    tiles = ((w + 15) // 16) * ((h + 15) // 16)
    fwd = {
        "proj": np.zeros((m, 16), np.float32),
        "offsets": np.zeros(tiles + 1, np.int64),
        "ids": np.zeros(0, np.int32),
        "trans": np.ones((h, w), np.float32),
        "last": np.full((h, w), -1, np.int32),
        "order": np.arange(m, dtype=np.int32),
        "radii": np.zeros((m, 2), np.int32),
    }
    colour_gradients(fwd, np.zeros((h, w, 3), np.float32), w, h)
    s = Settings.make(cam, gs.sh_degree, 0.3, 0.01, 1e10)
    fv = fixed_view(means, quats, sh, s)
    radii = np.empty((m, 2), np.int32)
    fixed.project(fv, log_scales, logits, dc, np.empty((m, 16), np.float32), radii)
    bins = fixed.ViewBins(fwd["order"], fwd["offsets"], fwd["ids"], np.ones(m, bool), 1.0, 1.0)
    fixed.project_binned(fv, bins, log_scales, logits, dc, np.empty((m, 16), np.float32), radii)
    grads = backward_fixed(fv, log_scales, logits, dc, fwd, np.zeros((h, w, 3), np.float32), w, h)
    m = np.zeros(dc.size, np.float32)
    for_ranges(adam_range, dc.size, dc.reshape(-1), grads[2].reshape(-1), m, m.copy(),
               0.01, 0.9, 0.999, 1e-8, 1.0)  # fmt: skip


_STEPS = {"forward": compile_forward, "backward": compile_backward}

if __name__ == "__main__":
    _STEPS[sys.argv[1]]()
