"""The bundled rasterizer: fast kernels against the PyTorch twin, hand-computed values, and an
independent derivation of the 2D covariance."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from phgs_cli.io.camera import Camera
from phgs_cli.raster import rasterize, rasterize_gaussians
from phgs_cli.raster.torch_impl import project as torch_project

SH_C0 = 0.28209479177387814
SH_C1 = 0.48860251190292
PARAMS = ("means", "quats", "log_scales", "opacity_logits", "sh")


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return q if np.linalg.det(q) > 0 else -q


def make_scene(n=300, w=56, h=40, seed=0, degree=3, rotated=True, spread=1.0, big=False):
    """Random Gaussians in front of a (possibly rotated, off-origin) camera.

    ``spread`` > 1 puts some of them outside the field of view (Jacobian clipping and
    culling); ``big`` adds large elongated ones that cover many tiles.
    """
    g = torch.Generator().manual_seed(seed)
    w2c = np.eye(4)
    if rotated:
        w2c[:3, :3] = _rotation(seed)
        w2c[:3, 3] = [0.1, -0.2, 0.3]
    cam = Camera(w, h, 50.0, 52.0, 0.5 * w + 0.3, 0.5 * h - 0.3, w2c)
    xy = torch.randn(n, 2, generator=g, dtype=torch.float64) * 0.8 * spread
    z = torch.rand(n, 1, generator=g, dtype=torch.float64) * 3 + 1.0
    pc = torch.cat([xy * z / 2.5, z], 1)
    rot = torch.tensor(w2c[:3, :3])
    means = (pc - torch.tensor(w2c[:3, 3])) @ rot  # camera frame -> world
    scales = torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.08 + 0.01
    if big:
        scales[: n // 10] *= torch.tensor([8.0, 1.0, 3.0], dtype=torch.float64)
    params = {
        "means": means,
        "quats": torch.randn(n, 4, generator=g, dtype=torch.float64),
        "log_scales": torch.log(scales),
        "opacity_logits": torch.randn(n, generator=g, dtype=torch.float64) * 1.5 + 0.5,
        "sh": torch.randn(n, (degree + 1) ** 2, 3, generator=g, dtype=torch.float64) * 0.3,
    }
    return params, cam


def render(params, cam, backend, dtype, **kw):
    ps = {k: v.to(dtype) for k, v in params.items()}
    if "background" in kw and kw["background"] is not None:
        kw["background"] = kw["background"].to(dtype)
    return rasterize(**ps, camera=cam, backend=backend, **kw)


SCENES = {
    "plain": dict(seed=0),
    "wide_fov_clipping": dict(seed=1, spread=3.0),
    "big_elongated": dict(seed=2, big=True, n=150),
    "unrotated_deg1": dict(seed=3, rotated=False, degree=1),
    "opaque_stack": dict(seed=4, n=400),
}


def scene_params(name):
    """SCENES[name]; the opaque stack's opacities make pixels stop part-way down the lists
    (which run to several of the kernels' GATHER batches in every scene but the wide one)."""
    params, cam = make_scene(**SCENES[name])
    if name == "opaque_stack":
        params["opacity_logits"] = params["opacity_logits"].abs() + 4.0
    return params, cam


@pytest.mark.parametrize("name", list(SCENES))
def test_forward_matches_reference(name):
    params, cam = scene_params(name)
    bg = torch.tensor([0.1, 0.2, 0.3])
    fast = render(params, cam, "numba", torch.float32, background=bg)
    ref = render(params, cam, "torch", torch.float64, background=bg)
    assert fast.image.shape == (cam.height, cam.width, 3)
    assert (fast.radii == ref.radii).all()
    assert (fast.radii[:, 0] > 0).sum() > 0.15 * len(fast.radii)
    np.testing.assert_allclose(fast.image.double(), ref.image, atol=1e-5, rtol=0)
    np.testing.assert_allclose(fast.alpha.double(), ref.alpha, atol=1e-5, rtol=0)
    drawn = ref.alpha > 1e-3
    np.testing.assert_allclose(fast.depth.double()[drawn], ref.depth[drawn], rtol=1e-5)
    np.testing.assert_allclose(fast.weight_sum.double(), ref.weight_sum, rtol=1e-5, atol=1e-5)
    if name == "opaque_stack":
        # Some pixels stopped early: their transmittance stayed just above 1e-4.
        t_final = 1 - ref.alpha
        assert ((t_final > 1e-4) & (t_final < 1e-2)).any()


@pytest.mark.parametrize("name", list(SCENES))
def test_gradients_match_reference(name):
    params, cam = scene_params(name)
    g = torch.Generator().manual_seed(10)
    wi = torch.rand(cam.height, cam.width, 3, generator=g, dtype=torch.float64)
    wa = torch.rand(cam.height, cam.width, generator=g, dtype=torch.float64)
    wd = torch.rand(cam.height, cam.width, generator=g, dtype=torch.float64)
    bg = torch.tensor([0.3, 0.2, 0.1], dtype=torch.float64)

    def grads(backend, dtype):
        ps = {k: v.to(dtype).requires_grad_(True) for k, v in params.items()}
        out = rasterize(**ps, camera=cam, background=bg.to(dtype), backend=backend)
        loss = (
            (out.image * wi.to(dtype)).sum()
            + (out.alpha * wa.to(dtype)).sum()
            + 0.1 * (out.depth * wd.to(dtype)).sum()
        )
        loss.backward()
        return {k: v.grad.double() for k, v in ps.items()}

    fast, ref = grads("numba", torch.float32), grads("torch", torch.float64)
    for k in PARAMS:
        assert ref[k].norm() > 0, k
        rel = ((fast[k] - ref[k]).norm() / ref[k].norm()).item()
        assert rel < 1e-3, (k, rel)


def test_gradcheck_reference_float64():
    params, cam = make_scene(n=4, w=20, h=18, seed=5, degree=1, spread=0.4)
    params["log_scales"] = params["log_scales"] + 0.7  # a few pixels wide each
    g = torch.Generator().manual_seed(1)
    wi = torch.rand(cam.height, cam.width, 3, generator=g, dtype=torch.float64)
    wd = torch.rand(cam.height, cam.width, generator=g, dtype=torch.float64)

    def f(*ps):
        out = rasterize(*ps, camera=cam, background=torch.full((3,), 0.2, dtype=torch.float64),
                        backend="torch")  # fmt: skip
        return (out.image * wi).sum() + (out.alpha * wd).sum() + 0.1 * (out.depth * wd).sum()

    inputs = tuple(params[k].clone().requires_grad_(True) for k in PARAMS)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.slow
def test_fast_gradient_matches_finite_differences_of_reference():
    """The hand-written backward against central differences of the float64 twin."""
    params, cam = make_scene(n=6, w=24, h=20, seed=6, degree=2, spread=0.4)
    params["log_scales"] = params["log_scales"] + 0.7
    g = torch.Generator().manual_seed(2)
    wi = torch.rand(cam.height, cam.width, 3, generator=g, dtype=torch.float64)

    def loss(ps, backend, dtype):
        out = rasterize(**{k: v.to(dtype) for k, v in ps.items()}, camera=cam, backend=backend)
        return (out.image.double() * wi).sum()

    ps = {k: v.float().requires_grad_(True) for k, v in params.items()}
    loss(ps, "numba", torch.float32).backward()
    for k in PARAMS:
        flat = params[k].reshape(-1)
        fd = torch.zeros_like(flat)
        for j in range(flat.numel()):
            hi, lo = {**params}, {**params}
            d = torch.zeros_like(flat)
            d[j] = 1e-6
            hi[k] = (flat + d).reshape(params[k].shape)
            lo[k] = (flat - d).reshape(params[k].shape)
            fd[j] = (loss(hi, "torch", torch.float64) - loss(lo, "torch", torch.float64)) / 2e-6
        got = ps[k].grad.double().reshape(-1)
        assert ((got - fd).norm() / fd.norm()).item() < 1e-3, k


def test_one_gaussian_on_the_optical_axis_by_hand():
    # One isotropic Gaussian at depth 2 on the axis of a 32x32 camera, f = 40, c = (16, 16).
    z, s, f = 2.0, 0.05, 40.0
    var = (f * s / z) ** 2 + 0.3  # EWA: J = f/z I on the axis, plus eps2d -> 1.3 px^2
    dc, sh_z = 0.7, 0.3  # degree 1: dir = +z, so only the z basis (index 2) contributes
    color = SH_C0 * dc + SH_C1 * sh_z + 0.5
    opacity = 0.5  # logit 0
    bg = 0.2
    cam = Camera(32, 32, f, f, 16.0, 16.0)
    sh = torch.zeros(1, 4, 3)
    sh[0, 0] = dc
    sh[0, 2] = sh_z
    kw = dict(
        means=torch.tensor([[0.0, 0.0, z]]),
        quats=torch.tensor([[0.3, -0.2, 0.5, 0.1]]),  # any rotation of an isotropic Gaussian
        log_scales=torch.full((1, 3), math.log(s)),
        opacity_logits=torch.zeros(1),
        sh=sh,
        camera=cam,
        background=torch.full((3,), bg),
    )

    def expected_alpha(row, col):
        dx, dy = col + 0.5 - 16.0, row + 0.5 - 16.0
        a = opacity * math.exp(-0.5 * (dx * dx + dy * dy) / var)
        return a if a >= 1 / 255 else 0.0

    for backend in ("numba", "torch"):
        out = rasterize(**kw, backend=backend)
        # Pixel (16, 16) has its centre at (16.5, 16.5): offset (0.5, 0.5) from the mean.
        a = opacity * math.exp(-0.25 / var)
        assert out.alpha[16, 16].item() == pytest.approx(a, rel=1e-6)
        assert out.image[16, 16, 0].item() == pytest.approx(a * color + (1 - a) * bg, rel=1e-6)
        assert out.depth[16, 16].item() == pytest.approx(z, rel=1e-6)
        # Column 19: sigma = 6.25 / 1.3, alpha = 0.0041 >= 1/255, drawn; column 20: 1.9e-4, not.
        assert out.alpha[16, 19].item() == pytest.approx(expected_alpha(16, 19), rel=1e-5)
        assert out.alpha[16, 20].item() == 0.0
        assert out.image[16, 20, 1].item() == pytest.approx(bg)
        # radius = ceil(3.33 * sqrt(1.3)) = ceil(3.797) = 4 on both axes.
        assert out.radii.tolist() == [[4, 4]]
        total = sum(expected_alpha(r, c) for r in range(32) for c in range(32))
        assert out.weight_sum.item() == pytest.approx(total, rel=1e-5)


def _projection_jacobian_fd(p: np.ndarray, fx, fy, cx, cy) -> np.ndarray:
    """d(u, v)/d(x, y, z) of the pinhole map by central differences."""

    def proj(q):
        return np.array([fx * q[0] / q[2] + cx, fy * q[1] / q[2] + cy])

    jac = np.zeros((2, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-6
        jac[:, j] = (proj(p + d) - proj(p - d)) / 2e-6
    return jac


@pytest.mark.parametrize("clipped", [False, True])
def test_cov2d_against_finite_difference_jacobian(clipped):
    from phgs_cli.raster.function import Settings, forward_numpy
    from phgs_cli.raster.project import CA, CB, CC

    w2c = np.eye(4)
    w2c[:3, :3] = _rotation(7)
    w2c[:3, 3] = [0.2, 0.1, -0.3]
    cam = Camera(64, 48, 60.0, 55.0, 31.0, 25.0, w2c)
    # Camera-frame mean; the clipped one sits beyond the 1.3x FoV limit in x (0.9 vs 0.71).
    pc = np.array([1.8, 0.3, 2.0]) if clipped else np.array([0.4, -0.3, 2.5])
    lim_x = (cam.width - cam.cx) / cam.fx + 0.3 * 0.5 * cam.width / cam.fx
    q = np.array([0.8, 0.1, -0.4, 0.3])
    log_s = np.log([1.0, 0.5, 0.8]) if clipped else np.log([0.05, 0.02, 0.04])
    mean_w = w2c[:3, :3].T @ (pc - w2c[:3, 3])

    # Independent derivation: Sigma = R S S R^T from the quaternion via scipy-free Rodrigues.
    qn = q / np.linalg.norm(q)
    angle = 2 * math.acos(qn[0])
    axis = qn[1:] / np.linalg.norm(qn[1:])
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx
    sigma_w = rot @ np.diag(np.exp(2 * log_s)) @ rot.T
    sigma_c = w2c[:3, :3] @ sigma_w @ w2c[:3, :3].T
    # EWA linearises at the mean, moved onto the clipping limit when outside it.
    p_lin = pc.copy()
    if clipped:
        assert pc[0] / pc[2] > lim_x
        p_lin[0] = lim_x * pc[2]
    jac = _projection_jacobian_fd(p_lin, cam.fx, cam.fy, cam.cx, cam.cy)
    expected = jac @ sigma_c @ jac.T + 0.3 * np.eye(2)

    t = dict(
        means=torch.tensor(mean_w[None]),
        quats=torch.tensor(q[None]),
        log_scales=torch.tensor(log_s[None]),
        opacity_logits=torch.tensor([2.0]),
    )
    ref = torch_project(**t, camera=cam, eps2d=0.3, near=0.01, far=1e10)
    np.testing.assert_allclose(ref["cov2d"][0].numpy(), expected, rtol=1e-6)

    f32 = {k: v.float().numpy() for k, v in t.items()}
    s = Settings.make(cam, 0, 0.3, 0.01, 1e10)
    fwd = forward_numpy(
        f32["means"], f32["quats"], f32["log_scales"], f32["opacity_logits"],
        np.zeros((1, 1, 3), np.float32), s,
    )  # fmt: skip
    assert fwd["radii"][0, 0] > 0
    a, b, c = (float(fwd["proj"][0, i]) for i in (CA, CB, CC))
    cov_fast = np.linalg.inv(np.array([[a, b], [b, c]]))
    np.testing.assert_allclose(cov_fast, expected, rtol=1e-5, atol=1e-6)


def test_culled_gaussians_get_zero_radius_weight_and_gradient():
    params, cam = make_scene(n=60, seed=8, rotated=False)
    keep = {k: v.clone() for k, v in params.items()}
    culled_means = torch.tensor(
        [
            [0.0, 0.0, -2.0],  # behind the camera
            [0.0, 0.0, 0.005],  # in front of the near plane
            [50.0, 0.0, 2.0],  # far outside the field of view
            [0.0, -40.0, 1.5],
            [0.0, 0.0, 3.0],  # in view but opacity < 1/255
        ],
        dtype=torch.float64,
    )
    n_c = len(culled_means)
    full = {
        "means": torch.cat([params["means"], culled_means]),
        "quats": torch.cat([params["quats"], torch.tensor([[1.0, 0, 0, 0]] * n_c).double()]),
        "log_scales": torch.cat([params["log_scales"], torch.full((n_c, 3), -3.0).double()]),
        "opacity_logits": torch.cat(
            [params["opacity_logits"], torch.tensor([2.0, 2.0, 2.0, 2.0, -8.0]).double()]
        ),
        "sh": torch.cat([params["sh"], torch.ones(n_c, *params["sh"].shape[1:]).double()]),
    }
    for backend, dtype in (("numba", torch.float32), ("torch", torch.float64)):
        ps = {k: v.to(dtype).requires_grad_(True) for k, v in full.items()}
        out = rasterize(**ps, camera=cam, backend=backend)
        assert (out.radii[-n_c:] == 0).all()
        assert (out.weight_sum[-n_c:] == 0).all()
        (out.image.sum() + out.alpha.sum()).backward()
        for k in PARAMS:
            assert (ps[k].grad[-n_c:] == 0).all(), (backend, k)
        base = render(keep, cam, backend, dtype)
        np.testing.assert_allclose(out.image.detach().numpy(), base.image.numpy(), atol=1e-12)


def test_sh_degree_below_stored_and_default_background():
    params, cam = make_scene(n=80, seed=9, degree=3)
    fast = render(params, cam, "numba", torch.float32, sh_degree=1)
    ref = render({**params, "sh": params["sh"][:, :4]}, cam, "torch", torch.float64)
    np.testing.assert_allclose(fast.image.double(), ref.image, atol=1e-5)
    with pytest.raises(ValueError):
        render(params, cam, "numba", torch.float32, sh_degree=4)


def test_eps2d_zero_matches_reference():
    params, cam = make_scene(n=120, seed=11)
    fast = render(params, cam, "numba", torch.float32, eps2d=0.0)
    ref = render(params, cam, "torch", torch.float64, eps2d=0.0)
    np.testing.assert_allclose(fast.image.double(), ref.image, atol=1e-5)


def test_rasterize_gaussians_from_gaussian_set():
    from helpers import random_gaussians

    gs = random_gaussians(200, k=3, seed=3)
    gs.means[:, :2] *= 0.5
    cam = Camera(48, 32, 40.0, 40.0, 24.0, 16.0)
    out = rasterize_gaussians(gs, cam)
    sh = np.concatenate([gs.sh_dc[:, None], gs.sh_rest], axis=1)
    ref = rasterize(
        torch.tensor(gs.means).double(), torch.tensor(gs.quats).double(),
        torch.tensor(gs.log_scales).double(), torch.tensor(gs.opacity_logits).double(),
        torch.tensor(sh).double(), cam, backend="torch",
    )  # fmt: skip
    assert out.image.requires_grad is False
    assert out.alpha.max() > 0.1
    np.testing.assert_allclose(out.image.double(), ref.image, atol=1e-5)


def test_numpy_render_matches_the_torch_reference():
    from helpers import random_gaussians

    from phgs_cli.raster.numpy_api import render_layers

    gs = random_gaussians(200, k=3, seed=4)
    gs.means[:, :2] *= 0.5
    cam = Camera(48, 32, 40.0, 40.0, 24.0, 16.0)
    bg = (0.2, 0.5, 0.9)
    out = render_layers(gs, cam, eps2d=0.3, background=bg)
    sh = np.concatenate([gs.sh_dc[:, None], gs.sh_rest], axis=1)
    ref = rasterize(
        torch.tensor(gs.means).double(), torch.tensor(gs.quats).double(),
        torch.tensor(gs.log_scales).double(), torch.tensor(gs.opacity_logits).double(),
        torch.tensor(sh).double(), cam, backend="torch", background=torch.tensor(bg).double(),
    )  # fmt: skip
    covered = ref.alpha.numpy() > 0.05
    assert covered.mean() > 0.2
    np.testing.assert_allclose(out["image"], ref.image.numpy(), atol=1e-5)
    np.testing.assert_allclose(out["alpha"], ref.alpha.numpy(), atol=1e-5)
    np.testing.assert_allclose(out["depth"][covered], ref.depth.numpy()[covered], rtol=1e-4)


def test_library_import_stays_torch_free():
    code = "import sys, phgs_cli, phgs_cli.gaussians; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("n", [0, 1])
def test_empty_and_fully_culled_scenes_render_background(n):
    cam = Camera(20, 18, 20.0, 20.0, 10.0, 9.0)
    means = torch.tensor([[0.0, 0.0, -1.0]])[:n].requires_grad_(True)  # behind the camera
    kw = dict(quats=torch.tensor([[1.0, 0, 0, 0]])[:n], log_scales=torch.zeros(n, 3),
              opacity_logits=torch.zeros(n), sh=torch.zeros(n, 1, 3), camera=cam,
              background=torch.tensor([0.2, 0.4, 0.6]))  # fmt: skip
    for backend in ("numba", "torch"):
        out = rasterize(means, backend=backend, **kw)
        assert torch.allclose(out.image, torch.tensor([0.2, 0.4, 0.6]).expand(18, 20, 3))
        assert (out.alpha == 0).all() and (out.depth == 0).all()
    rasterize(means, **kw).image.sum().backward()
    assert means.grad.shape == (n, 3) and (means.grad == 0).all()
