"""The refinement guard: the step kept is the one closest to the source image, step 0 included."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from phgs_cli.cli import main
from phgs_cli.io.camera import load_camera
from phgs_cli.io.image import load_image
from phgs_cli.io.ply import read_gaussians
from phgs_cli.raster import render_image as render
from phgs_cli.refine import refine as refine_mod


def _scene(example_dir, n=4000):
    gs = read_gaussians(example_dir / "dense.ply").subset(np.arange(n))
    img = load_image(example_dir / "source.png")
    cam = load_camera(example_dir / "camera.json").scaled_to(img.shape[1], img.shape[0])
    return gs, img, cam


def _fake_unroll(steps_params):
    """An ``unroll`` that returns the given parameter sets, rendered for real."""

    def unroll(model, params, image, camera, idx, inside, steps, render_fn, on_step=None):
        return [(p, render_fn(p)) for p in steps_params(params)][:steps]

    return unroll


def _dark(p):
    return {**p, "opacity_logits": torch.full_like(p["opacity_logits"], -20.0)}


def test_a_refiner_that_only_hurts_leaves_the_set_as_given(example_dir, monkeypatch):
    gs, img, cam = _scene(example_dir)
    monkeypatch.setattr(refine_mod, "unroll", _fake_unroll(lambda p: [_dark(p)] * 3))
    res = refine_mod.refine_gaussians(gs, img, cam, model=_Model(), refine_steps=3)
    assert res.gaussians is gs
    assert res.step_kept == 0
    assert len(res.psnr_by_step) == 4
    assert max(res.psnr_by_step[1:]) < res.psnr_by_step[0]
    np.testing.assert_allclose(np.clip(res.render, 0, 1), render(gs, cam, 0.3), atol=1e-6)


def test_the_best_step_is_kept_and_non_finite_steps_never(example_dir, monkeypatch):
    # The source image is the render of the set as given; step 0 is that set with its
    # colours shifted, step 2 the original back (the best), step 3 has a NaN.
    gs, img, cam = _scene(example_dir)
    truth = render(gs, cam, 0.3)
    shifted = replace(gs, sh_dc=gs.sh_dc + 0.5)

    def steps(p):
        orig = {k: torch.from_numpy(np.ascontiguousarray(getattr(gs, k))) for k in p}
        nan = {**orig, "sh_dc": orig["sh_dc"].clone()}
        nan["sh_dc"][0, 0] = float("nan")
        return [_dark(p), orig, nan]

    monkeypatch.setattr(refine_mod, "unroll", _fake_unroll(steps))
    res = refine_mod.refine_gaussians(shifted, truth, cam, _Model(), refine_steps=3)
    assert res.step_kept == 2
    assert res.psnr_by_step[3] == float("-inf")
    np.testing.assert_array_equal(res.gaussians.sh_dc, gs.sh_dc)


class _Model(torch.nn.Module):
    """Stands in for the refiner where ``unroll`` is replaced."""


def test_compact_reports_the_guard_and_writes_the_unrefined_set(
    example_dir, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(refine_mod, "unroll", _fake_unroll(lambda p: [_dark(p)] * 2))
    base = [
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"), "--keep", "0.5", "--fit-steps", "0",
        "--json",
    ]  # fmt: skip
    assert main([*base, "-T", "2", "-o", str(tmp_path / "r.ply")]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["refine_step_kept"] == 0
    assert rep["refine_note"].startswith("no step improved the source view")
    sv = rep["source_view"]
    assert sv["psnr_output_vs_source"] == pytest.approx(sv["psnr_pruned_vs_source"])
    assert main([*base, "-T", "0", "-o", str(tmp_path / "p.ply")]) == 0
    assert (tmp_path / "r.ply").read_bytes() == (tmp_path / "p.ply").read_bytes()
