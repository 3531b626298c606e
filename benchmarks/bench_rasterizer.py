"""Speed and memory of the bundled rasterizer on backbone-like scenes generated on the fly.

    python benchmarks/bench_rasterizer.py [--runs 7] [--skip-reference] [--skip-sharp]
        [--ply FILE --scene DIR]

Scenes are pixel-aligned like a feed-forward backbone's output: K=2 Gaussians per cell of a
grid spanning the image, depths 1-10 m (a smooth field plus a second layer behind the first),
scales about one grid cell's footprint, opacities spread over (0, 1).

- Flash3D half size: 143,360 Gaussians (2 x 224 x 320 grid), 320x448 image, SH degree 1.
- SHARP size: 1,179,648 Gaussians (2 x 768 x 768), 768x768 image, SH degree 0, eps2d 0.
  Its peak RSS is measured in a child process that renders only that scene.

The PyTorch reference renders the same Flash3D scene (forward, no autograd); its
forward+backward is timed on a 1/8-area version of the scene (both paths on that one), since
its autograd graph for the full scene would not fit in memory. Prints medians.

``--ply FILE --scene DIR`` also times a real file at the scene's first target view (with the
dilation its layout renders with): the synthetic scenes' opacities stop most tiles after a
few entries, a backbone's or a reduced file's walk far more of their lists.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from installed import byte_compile  # noqa: E402 - benchmarks/ is on sys.path

from phgs_cli.io.camera import Camera


def backbone_scene(grid_h, grid_w, width, height, degree, seed=0, k=2):
    """Tensors for ``k * grid_h * grid_w`` pixel-aligned Gaussians, and the camera."""
    rng = np.random.default_rng(seed)
    f = 0.8 * width
    cam = Camera(width, height, f, f, width / 2, height / 2)
    v, u = np.meshgrid(
        (np.arange(grid_h) + 0.5) * height / grid_h,
        (np.arange(grid_w) + 0.5) * width / grid_w,
        indexing="ij",
    )
    yy, xx = v / height, u / width
    # A smooth room-like depth field in [1, 10] m with some per-pixel noise.
    d = 1.0 + 9.0 * (0.5 + 0.25 * np.sin(6 * xx + 1) * np.cos(5 * yy) + 0.2 * np.sin(13 * xx * yy))
    d = np.clip(d * rng.uniform(0.97, 1.03, d.shape), 1.0, 10.0)
    layers = [d, d * rng.uniform(1.05, 1.4, d.shape)]
    cell = width / grid_w  # grid cell size in pixels
    means, scales = [], []
    for li in range(k):
        z = layers[li].reshape(-1)
        x = (u.reshape(-1) - cam.cx) / f * z
        y = (v.reshape(-1) - cam.cy) / f * z
        means.append(np.stack([x, y, z], 1))
        foot = cell * z / f  # metres per grid cell at this depth
        scales.append(foot[:, None] * rng.uniform(0.4, 1.2, (z.size, 3)))
    n = k * grid_h * grid_w
    means = np.concatenate(means).astype(np.float32)
    scales = np.concatenate(scales).astype(np.float32)
    nb = (degree + 1) ** 2
    sh = np.zeros((n, nb, 3), np.float32)
    sh[:, 0] = rng.normal(0, 1.0, (n, 3))
    if nb > 1:
        sh[:, 1:] = rng.normal(0, 0.1, (n, nb - 1, 3))
    t = {
        "means": torch.from_numpy(means),
        "quats": torch.from_numpy(rng.standard_normal((n, 4)).astype(np.float32)),
        "log_scales": torch.from_numpy(np.log(scales)),
        "opacity_logits": torch.from_numpy(rng.normal(0.0, 2.0, n).astype(np.float32)),
        "sh": torch.from_numpy(sh),
    }
    return t, cam


MINIMA: dict[str, float] = {}
CPU: dict[str, float] = {}


def timed(fn, runs, key=None):
    """Median wall time of ``runs`` calls. With ``key``, also keep the minimum (MINIMA) and
    the median CPU time of all threads (CPU): on a shared machine these show what the code
    costs when it gets the cores."""
    times, cpu = [], []
    out = None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    if key:
        MINIMA[key] = min(times)
        CPU[key] = statistics.median(cpu)
    return statistics.median(times), out


def fwd(scene, cam, backend="numba", **kw):
    from phgs_cli.raster import rasterize

    with torch.no_grad():
        return rasterize(**scene, camera=cam, backend=backend, **kw)


def fwd_bwd(scene, cam, backend="numba", **kw):
    from phgs_cli.raster import rasterize

    ps = {k: v.clone().requires_grad_(True) for k, v in scene.items()}
    out = rasterize(**ps, camera=cam, backend=backend, **kw)
    (out.image.sum() + out.alpha.sum() + 0.01 * out.depth.sum()).backward()
    return out


def count_pairs(scene, cam, **kw):
    from phgs_cli.raster.function import Settings, forward_numpy, sh_degree_of

    s = Settings.make(cam, sh_degree_of(scene["sh"], None), kw.get("eps2d", 0.3), 0.01, 1e10)
    arrays = (np.ascontiguousarray(v.detach().numpy(), np.float32) for v in scene.values())
    f = forward_numpy(*arrays, s)
    return int(f["ids"].shape[0])


def time_file(ply: Path, scene_dir: Path, runs: int) -> None:
    """Forward and forward+backward of a real file at a scene's first target view."""
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.io.scene import load_targets
    from phgs_cli.raster import default_eps2d, gaussian_tensors

    gs = read_gaussians(ply)
    scene = gaussian_tensors(gs)
    cam, eps2d = load_targets(scene_dir)[0].camera, default_eps2d(gs)
    fwd_bwd(scene, cam, eps2d=eps2d)  # warm-up
    t_f, _ = timed(lambda: fwd(scene, cam, eps2d=eps2d), runs, "pf")
    t_fb, _ = timed(lambda: fwd_bwd(scene, cam, eps2d=eps2d), max(3, runs - 2), "pfb")
    pairs = count_pairs(scene, cam, eps2d=eps2d)
    print(f"\n{ply}: {len(gs):,} Gaussians, {cam.width}x{cam.height}, eps2d {eps2d:g}")
    print(f"  forward          {t_f * 1e3:8.1f} ms median, {MINIMA['pf'] * 1e3:.1f} min, "
          f"{pairs / t_f / 1e6:.2f} M pairs/s ({pairs:,} tile pairs)")  # fmt: skip
    print(f"  forward+backward {t_fb * 1e3:8.1f} ms median, {MINIMA['pfb'] * 1e3:.1f} min")


def sharp_child(runs):
    """Runs in a fresh process: SHARP-size forward time and this process's peak RSS."""
    scene, cam = backbone_scene(768, 768, 768, 768, degree=0, seed=1)
    fwd(scene, cam, eps2d=0.0)  # load the cached kernels, first-touch the buffers
    t, _ = timed(lambda: fwd(scene, cam, eps2d=0.0), runs, "s")
    pairs = count_pairs(scene, cam, eps2d=0.0)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    print(json.dumps({"forward_s": t, "min_s": MINIMA["s"], "cpu_s": CPU["s"], "pairs": pairs,
                      "peak_rss_mib": rss}))  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--skip-sharp", action="store_true")
    ap.add_argument(
        "--cold-compile",
        action="store_true",
        help="also time the first JIT compile (forward + backward) with an empty numba cache",
    )
    ap.add_argument("--ply", type=Path, help="also time this Gaussian file ...")
    ap.add_argument("--scene", type=Path, help="... at this scene folder's first target view")
    ap.add_argument("--sharp-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sharp_child:
        sharp_child(max(3, args.runs // 2))
        return

    import numba

    byte_compile()
    print(f"torch {torch.__version__}, numba {numba.__version__}, {numba.get_num_threads()} "
          f"threads; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")  # fmt: skip
    # Fresh process: import + one tiny render, i.e. the start cost with the on-disk JIT cache.
    code = (
        "import time; t=time.perf_counter(); import torch; from phgs_cli.raster import rasterize;"
        "from phgs_cli.io.camera import Camera; c=Camera(16,16,10.,10.,8.,8.);"
        "z=torch.zeros; rasterize(torch.tensor([[0.,0.,2.]]), torch.tensor([[1.,0,0,0]]),"
        "z(1,3)-3, z(1), z(1,1,3), c); print(time.perf_counter()-t)"
    )
    t_start = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                   check=True).stdout)  # fmt: skip
    code_torch = "import time; t=time.perf_counter(); import torch; print(time.perf_counter()-t)"
    t_torch = float(subprocess.run([sys.executable, "-c", code_torch], capture_output=True,
                                   text=True, check=True).stdout)  # fmt: skip
    print(
        f"fresh process, import + first render (JIT cache on disk): {t_start:.2f} s, "
        f"of which 'import torch' alone takes {t_torch:.2f} s"
    )

    if args.cold_compile:
        # The same start with an empty cache: what the first `phgs` run after install pays.
        code_cold = (
            "import time; t=time.perf_counter(); import torch; from phgs_cli.raster import "
            "rasterize; from phgs_cli.io.camera import Camera; c=Camera(16,16,10.,10.,8.,8.);"
            "z=torch.zeros; m=torch.tensor([[0.,0.,2.]], requires_grad=True);"
            "rasterize(m, torch.tensor([[1.,0,0,0]]), z(1,3)-3, z(1), z(1,1,3), c).image.sum()"
            ".backward(); print(time.perf_counter()-t)"
        )
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            t_cold = float(subprocess.run([sys.executable, "-c", code_cold], capture_output=True,
                                          text=True, check=True, env=env).stdout)  # fmt: skip
        print(f"first process after install, empty JIT cache (forward + backward compile): "
              f"{t_cold:.1f} s  (target < 60)")  # fmt: skip

    scene, cam = backbone_scene(224, 320, 448, 320, degree=1)
    n = scene["means"].shape[0]
    fwd(scene, cam)
    fwd_bwd(scene, cam)  # warm-up
    t_f, out = timed(lambda: fwd(scene, cam), args.runs, "f")
    t_fb, _ = timed(lambda: fwd_bwd(scene, cam), max(3, args.runs - 2), "fb")
    pairs = count_pairs(scene, cam)
    print(f"\nFlash3D half size: {n:,} Gaussians, {cam.width}x{cam.height}, SH 1")
    print(f"  visible {(out.radii[:, 0] > 0).sum().item():,}, tile pairs {pairs:,}, "
          f"mean alpha {out.alpha.mean():.3f}")  # fmt: skip
    print(
        f"  forward          {t_f * 1e3:8.1f} ms median, {MINIMA['f'] * 1e3:.1f} min, "
        f"{CPU['f'] * 1e3:.0f} ms CPU  (target < 150)   {pairs / t_f / 1e6:.2f} M pairs/s"
    )
    print(f"  forward+backward {t_fb * 1e3:8.1f} ms median, {MINIMA['fb'] * 1e3:.1f} min, "
          f"{CPU['fb'] * 1e3:.0f} ms CPU  (target < 600)")  # fmt: skip

    if args.ply:
        time_file(args.ply, args.scene, args.runs)

    if not args.skip_reference:
        t_ref, ref = timed(lambda: fwd(scene, cam, backend="torch"), 1)
        # Both run float32 here; the rare pixel where the two exp implementations fall on
        # either side of the 1/255 alpha threshold differs by up to alpha * T * colour.
        err = (ref.image - out.image).abs().max().item()
        print(f"  torch reference forward {t_ref:8.2f} s   -> fast path {t_ref / t_f:5.0f}x faster"
              f"   (max |image diff| {err:.1e})")  # fmt: skip
        small, cam_s = backbone_scene(80, 112, 160, 112, degree=1)
        fwd_bwd(small, cam_s)
        ts_fast, _ = timed(lambda: fwd_bwd(small, cam_s), args.runs)
        ts_ref, _ = timed(lambda: fwd_bwd(small, cam_s, backend="torch"), 1)
        print(
            f"  1/8-area scene ({small['means'].shape[0]:,} G, 160x112) forward+backward: "
            f"fast {ts_fast * 1e3:.1f} ms, reference {ts_ref:.2f} s -> {ts_ref / ts_fast:.0f}x"
        )

    if not args.skip_sharp:
        res = subprocess.run(
            [sys.executable, __file__, "--sharp-child", "--runs", str(args.runs)],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        r = json.loads(res.stdout.strip().splitlines()[-1])
        print("\nSHARP size: 1,179,648 Gaussians, 768x768, SH 0, eps2d 0")
        print(f"  forward {r['forward_s'] * 1e3:8.1f} ms median, {r['min_s'] * 1e3:.1f} min, "
              f"{r['cpu_s'] * 1e3:.0f} ms CPU  (target < 1000)   tile pairs {r['pairs']:,}, "
              f"{r['pairs'] / r['forward_s'] / 1e6:.2f} M pairs/s")  # fmt: skip
        print(f"  peak RSS of the process {r['peak_rss_mib']:.0f} MiB  (target < 2048)")


if __name__ == "__main__":
    main()
