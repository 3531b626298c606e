"""The recurrent refiner: update rule, weights files, training and compact integration."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from phgs_cli.cli import main
from phgs_cli.errors import UsageError
from phgs_cli.refine import RefinerConfig, RefinerModel, load_refiner, save_refiner
from phgs_cli.refine.checkpoint import load_checkpoint
from phgs_cli.refine.model import STEP_BOUNDS
from phgs_cli.refine.refine import Frame, denormalise, normalise
from phgs_cli.refine.weights import WeightsError


def _params(n=50, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "means": torch.randn(n, 3, generator=g) + torch.tensor([0, 0, 4.0]),
        "quats": torch.randn(n, 4, generator=g),
        "log_scales": torch.randn(n, 3, generator=g) - 3,
        "opacity_logits": torch.randn(n, generator=g),
        "sh_dc": torch.randn(n, 3, generator=g),
    }


def test_normalise_round_trip_with_a_posed_camera():
    from phgs_cli.io.camera import Camera

    a = 0.3
    w2c = np.eye(4)
    w2c[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    w2c[:3, 3] = [0.2, -0.1, 0.5]
    cam = Camera(64, 48, 50, 50, 32, 24, w2c)
    p = _params()
    frame = Frame.of(p["means"], cam)
    back = denormalise(normalise(p, frame), frame)
    for k in ("means", "log_scales", "opacity_logits", "sh_dc"):
        torch.testing.assert_close(back[k], p[k], rtol=1e-5, atol=1e-5)
    q = p["quats"] / p["quats"].norm(dim=1, keepdim=True)
    torch.testing.assert_close(back["quats"], q)
    # Scene scale is the median camera depth: positions are metric-free.
    cam_z = (p["means"] @ torch.tensor(w2c[:3, :3]).float().T + torch.tensor(w2c[:3, 3]).float())[
        :, 2
    ]
    assert float(frame.scale) == pytest.approx(float(cam_z.median()), rel=1e-6)


def test_each_step_is_bounded_by_L():
    model = RefinerModel()
    with torch.no_grad():
        model.update.fc2.bias.fill_(100.0)  # tanh saturates: the update equals L exactly
    g = torch.randn(10, 14)
    z = torch.randn(10, 64)
    e = torch.randn(10, 67)
    g2, z2 = model.step(g, z, e)
    torch.testing.assert_close(g2 - g, torch.tensor(STEP_BOUNDS).expand(10, 14))
    assert STEP_BOUNDS[3] == 0.5 and STEP_BOUNDS[4:7] == [0.2] * 3
    assert torch.allclose(z2 - z, torch.full((10, 64), 100.0))


def test_untrained_refiner_changes_nothing():
    model = RefinerModel()
    g, z, e = torch.randn(7, 14), torch.randn(7, 64), torch.randn(7, 67)
    g2, z2 = model.step(g, z, e)
    torch.testing.assert_close(g2, g)
    torch.testing.assert_close(z2, z)


@pytest.mark.parametrize("flag", ["use_hidden_state", "use_error"])
def test_ablations_ignore_their_input(flag):
    torch.manual_seed(0)
    model = RefinerModel(RefinerConfig(**{flag: False}))
    torch.nn.init.normal_(model.update.fc2.weight)
    g, z, e = torch.randn(5, 14), torch.randn(5, 64), torch.randn(5, 67)
    other_z, other_e = (z * 3, e) if flag == "use_hidden_state" else (z, e * 3)
    a, _ = model.step(g, z, e)
    b, _ = model.step(g, other_z, other_e)
    torch.testing.assert_close(a, b)


def test_weights_round_trip_and_checks(tmp_path):
    torch.manual_seed(1)
    model = RefinerModel(RefinerConfig(hidden=32))
    torch.nn.init.normal_(model.update.fc2.weight)
    p = tmp_path / "w.safetensors"
    save_refiner(model, p, train_steps=12, training_data="unit test")
    back, meta = load_refiner(p)
    assert back.cfg.hidden == 32 and meta["train_steps"] == "12"
    for (k, a), (_, b) in zip(model.state_dict().items(), back.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    from safetensors.torch import load_file, save_file

    state = load_file(str(p))
    save_file(state, str(tmp_path / "other.safetensors"), metadata={"architecture": "resnet"})
    with pytest.raises(WeightsError, match="weights are for 'resnet'"):
        load_refiner(tmp_path / "other.safetensors")
    del state["update.fc1.bias"]
    meta = {"architecture": "phgs-recurrent-refiner", "format_version": "1",
            "config": json.dumps(RefinerConfig(hidden=32).to_dict())}  # fmt: skip
    save_file(state, str(tmp_path / "short.safetensors"), metadata=meta)
    with pytest.raises(WeightsError, match="do not fit the architecture"):
        load_refiner(tmp_path / "short.safetensors")
    with pytest.raises(WeightsError, match="no such weights file"):
        load_refiner(tmp_path / "missing.safetensors")


def test_vgg_weights_load_into_the_encoder(tmp_path):
    from safetensors.torch import save_file

    from phgs_cli.refine.train import load_state

    torch.manual_seed(2)
    vgg = {
        "features.0.weight": torch.randn(64, 3, 3, 3), "features.0.bias": torch.randn(64),
        "features.2.weight": torch.randn(64, 64, 3, 3), "features.2.bias": torch.randn(64),
        "features.5.weight": torch.randn(128, 64, 3, 3),  # later layers are ignored
    }  # fmt: skip
    save_file(vgg, str(tmp_path / "vgg16.safetensors"))
    model = RefinerModel()
    model.encoder.load_vgg_conv1(load_state(tmp_path / "vgg16.safetensors"))
    assert torch.equal(model.encoder.conv1.weight, vgg["features.0.weight"])
    assert torch.equal(model.encoder.conv2.bias, vgg["features.2.bias"])
    with pytest.raises(KeyError, match="features.2.weight"):
        RefinerModel().encoder.load_vgg_conv1({"features.0.weight": vgg["features.0.weight"]})


@pytest.mark.slow
def test_training_resumes_where_it_stopped(example_dir, tmp_path):
    from phgs_cli.refine.train import TrainOptions, train

    opts = TrainOptions(train_steps=4, batch=1, lr=1e-3, checkpoint_every_s=1e9)
    train(example_dir, tmp_path / "full.safetensors", opts, log_csv=tmp_path / "full.csv")
    first = TrainOptions(train_steps=4, batch=1, lr=1e-3, checkpoint_every_s=1e9, run_steps=2)
    train(example_dir, tmp_path / "a.safetensors", first, checkpoint=tmp_path / "a.ckpt")
    assert load_checkpoint(tmp_path / "a.ckpt")["step"] == 2
    train(example_dir, tmp_path / "b.safetensors", opts, resume=tmp_path / "a.ckpt")
    full, meta = load_refiner(tmp_path / "full.safetensors")
    resumed, _ = load_refiner(tmp_path / "b.safetensors")
    assert meta["train_steps"] == "4"
    assert torch.count_nonzero(full.update.fc2.bias) > 0
    for (k, a), (_, b) in zip(full.state_dict().items(), resumed.state_dict().items(), strict=True):
        # Parallel gradient sums may round differently between runs: near-equal, not equal.
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=k)
    rows = (tmp_path / "full.csv").read_text().splitlines()
    assert rows[0] == "step,seconds,loss,lambda_tgt" and len(rows) == 5
    assert all(np.isfinite(float(r.split(",")[2])) for r in rows[1:])


def test_a_resumed_run_takes_the_learning_rate_asked_for(example_dir, tmp_path):
    from phgs_cli.refine.train import TrainOptions, train

    first = TrainOptions(train_steps=3, batch=1, lr=1e-3, checkpoint_every_s=1e9, run_steps=1)
    train(example_dir, tmp_path / "a.safetensors", first, checkpoint=tmp_path / "a.ckpt")
    lower = TrainOptions(train_steps=3, batch=1, lr=2.5e-5, checkpoint_every_s=1e9, run_steps=1)
    train(example_dir, tmp_path / "b.safetensors", lower, checkpoint=tmp_path / "b.ckpt",
          resume=tmp_path / "a.ckpt")  # fmt: skip
    a = load_checkpoint(tmp_path / "a.ckpt")
    b = load_checkpoint(tmp_path / "b.ckpt")
    assert [g["lr"] for g in a["optimizer"]["param_groups"]] == [1e-3]
    assert [g["lr"] for g in b["optimizer"]["param_groups"]] == [2.5e-5]
    # Adam's moments came along: the step count goes on from the first run's.
    steps = {int(s["step"]) for s in b["optimizer"]["state"].values()}
    assert b["step"] == 2 and steps == {2}
    assert json.loads(load_refiner(tmp_path / "b.safetensors")[1]["lr"]) == 2.5e-5


def test_a_resumed_run_keeps_the_checkpoints_layer_sizes(example_dir, tmp_path):
    from phgs_cli.refine.train import TrainOptions, train

    narrow = RefinerConfig(hidden=16)
    first = TrainOptions(train_steps=2, batch=1, checkpoint_every_s=1e9, run_steps=1, config=narrow)
    train(example_dir, tmp_path / "a.safetensors", first, checkpoint=tmp_path / "a.ckpt")
    # The rest of the run with the default options (hidden 128), as `phgs train --resume` has.
    rest = TrainOptions(train_steps=2, batch=1, checkpoint_every_s=1e9)
    train(example_dir, tmp_path / "b.safetensors", rest, resume=tmp_path / "a.ckpt")
    model, meta = load_refiner(tmp_path / "b.safetensors")
    assert model.cfg.hidden == 16 and model.update.fc1.weight.shape[0] == 16
    assert json.loads(meta["config"])["hidden"] == 16 and meta["train_steps"] == "2"


@pytest.mark.slow
def test_ctrl_c_saves_the_last_finished_step_and_resumes_exactly(
    example_dir, tmp_path, monkeypatch
):
    import phgs_cli.refine.train as T

    opts = T.TrainOptions(train_steps=4, batch=1, lr=1e-3, checkpoint_every_s=1e9)
    T.train(example_dir, tmp_path / "full.safetensors", opts)
    real, calls = T.scene_loss, []

    def interrupted_in_step_3(*args):
        calls.append(1)
        if len(calls) == 3:  # batch 1: the third call is step 3, before its optimiser step
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(T, "scene_loss", interrupted_in_step_3)
    with pytest.raises(T.TrainingInterrupted) as stop:
        T.train(example_dir, tmp_path / "a.safetensors", opts, checkpoint=tmp_path / "a.ckpt")
    assert stop.value.step == 2 and stop.value.checkpoint == tmp_path / "a.ckpt"
    assert load_checkpoint(tmp_path / "a.ckpt")["step"] == 2
    assert not (tmp_path / "a.safetensors").exists()
    # Resuming with --steps at the checkpoint's step trains nothing and writes its weights.
    T.train(
        example_dir,
        tmp_path / "a.safetensors",
        T.TrainOptions(train_steps=2),
        resume=stop.value.checkpoint,
    )
    saved = load_checkpoint(tmp_path / "a.ckpt")["model"]
    at_2, meta = load_refiner(tmp_path / "a.safetensors")
    assert meta["train_steps"] == "2"
    for k, v in at_2.state_dict().items():
        torch.testing.assert_close(v, saved[k], rtol=0, atol=0, msg=k)
    monkeypatch.setattr(T, "scene_loss", real)
    T.train(example_dir, tmp_path / "b.safetensors", opts, resume=tmp_path / "a.ckpt")
    full, _ = load_refiner(tmp_path / "full.safetensors")
    resumed, _ = load_refiner(tmp_path / "b.safetensors")
    for (k, a), (_, b) in zip(full.state_dict().items(), resumed.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=k)


def test_ctrl_c_in_phgs_train_says_where_to_resume(example_dir, tmp_path, monkeypatch, capsys):
    import phgs_cli.refine.train as T

    def interrupt(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "scene_loss", interrupt)
    out = tmp_path / "w.safetensors"
    code = main(["train", str(example_dir), "--out", str(out), "--steps", "3", "--quiet"])
    ckpt = tmp_path / "w.ckpt"
    assert code == 130 and not out.exists()
    assert load_checkpoint(ckpt)["step"] == 0
    assert capsys.readouterr().err == (
        f"phgs: interrupted after step 0 of 3; checkpoint written to {ckpt} "
        f"(continue with --resume {ckpt})\n"
    )


def test_compact_with_refinement_reports_the_source_view(example_dir, tmp_path, capsys):
    torch.manual_seed(3)
    model = RefinerModel()
    torch.nn.init.normal_(model.update.fc2.weight, std=1e-3)
    w = tmp_path / "w.safetensors"
    save_refiner(model, w, train_steps=0)
    out = tmp_path / "o.ply"
    code = main([
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"), "--keep", "0.5", "-T", "2",
        "--weights", str(w), "-o", str(out), "--json",
    ])  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert code == 0
    sv = rep["source_view"]
    assert {"psnr_dense_vs_source", "psnr_pruned_vs_source", "psnr_output_vs_source"} <= set(sv)
    assert rep["refiner"]["architecture"] == "phgs-recurrent-refiner"
    from phgs_cli.io.ply import read_gaussians

    got = read_gaussians(out)
    assert len(got) == rep["gaussians_after"]
    # SH rest bands pass through unchanged; refined parameters moved.
    dense = read_gaussians(example_dir / "dense.ply")
    assert not np.array_equal(got.opacity_logits, dense.opacity_logits[: len(got)])


@pytest.mark.parametrize("keep, warned", [(0.8, False), (0.81, True), (0.9, True)])
def test_compact_warns_when_refining_above_the_trained_ratios(
    example_dir, tmp_path, capsys, keep, warned
):
    w = tmp_path / "w.safetensors"
    save_refiner(RefinerModel(), w, train_steps=0, keep_ratios=[0.25, 0.5, 0.75])
    code = main([
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"), "--keep", str(keep), "-T", "1",
        "--weights", str(w), "-o", str(tmp_path / "o.ply"), "--json",
    ])  # fmt: skip
    cap = capsys.readouterr()
    assert code == 0
    text = (
        f"keep ratio {keep:.2f} is above the ratios the refiner was trained at (0.25-0.75): "
        "refinement may lower quality there (-T 0 prunes only)"
    )
    assert json.loads(cap.out).get("warnings") == ([text] if warned else None)
    assert cap.err == (f"phgs: warning: {text}\n" if warned else "")


def test_bundled_weights_load_and_refine_the_example(example_dir):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import load_image
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.refine import default_weights_path, refine_gaussians

    path = default_weights_path()
    if not path.is_file():
        pytest.skip("no bundled weights")
    model, meta = load_refiner()
    assert meta["architecture"] == "phgs-recurrent-refiner" and int(meta["train_steps"]) > 0
    gs = read_gaussians(example_dir / "dense.ply").subset(np.arange(0, 40960, 2))
    cam = load_camera(example_dir / "camera.json")
    res = refine_gaussians(gs, load_image(example_dir / "source.png"), cam, model, 2)
    out, render = res.gaussians, res.render
    assert render.shape == (cam.height, cam.width, 3) and np.isfinite(render).all()
    # Bounded updates: at most 2 steps of 0.5 on the opacity logit, 0.2 on log-scales.
    assert np.abs(out.opacity_logits - gs.opacity_logits).max() <= 1.0 + 1e-5
    assert np.abs(out.log_scales - gs.log_scales).max() <= 0.4 + 1e-5
    np.testing.assert_array_equal(out.sh_rest, gs.sh_rest)


def test_update_mlp_equals_the_concatenated_formula():
    torch.manual_seed(0)
    cfg = RefinerConfig(hidden=32)
    mlp = RefinerModel(cfg).update
    torch.nn.init.normal_(mlp.fc2.weight, std=0.1)
    local = torch.randn(500, cfg.local_dim)
    ctx = local.mean(dim=0, keepdim=True).expand_as(local)
    ref = mlp.fc2(torch.relu(mlp.fc1(torch.cat([local, ctx], dim=1))))
    torch.testing.assert_close(mlp(local), ref, rtol=1e-5, atol=1e-5)


def test_refine_hands_back_the_renders_it_made(example_dir):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import load_image
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.raster import render_image as render
    from phgs_cli.refine import refine_gaussians

    torch.manual_seed(1)
    model = RefinerModel(RefinerConfig(hidden=16))
    torch.nn.init.normal_(model.update.fc2.weight, std=0.1)
    gs = read_gaussians(example_dir / "dense.ply").subset(np.arange(0, 40960, 3))
    cam = load_camera(example_dir / "camera.json")
    res = refine_gaussians(gs, load_image(example_dir / "source.png"), cam, model, 2, 0.3)
    # The same pictures a separate render of the input and of the output gives.
    np.testing.assert_allclose(np.clip(res.initial_render, 0, 1), render(gs, cam, 0.3), atol=1e-6)
    np.testing.assert_allclose(
        np.clip(res.render, 0, 1), render(res.gaussians, cam, 0.3), atol=1e-6
    )
    assert len(res.psnr_by_step) == 3 and 0 <= res.step_kept <= 2


def test_chunked_inference_step_equals_the_training_step():
    torch.manual_seed(2)
    model = RefinerModel(RefinerConfig(hidden=32))
    torch.nn.init.normal_(model.update.fc2.weight, std=0.3)
    m, f = 20_000, model.cfg.feat_dim  # more than one chunk
    g, z, e = torch.randn(m, 14), torch.randn(m, f), torch.randn(m, 3 + f)
    g_ref, z_ref = model.step(g, z, e)  # grad enabled: the one-block path
    with torch.no_grad():
        g_new, z_new = model.step(g, z, e)
    torch.testing.assert_close(g_new, g_ref.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(z_new, z_ref.detach(), rtol=1e-5, atol=1e-5)


def test_gather_reads_each_gaussians_pixel_and_zeroes_outside():
    from phgs_cli.refine.refine import gather

    fmap = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)
    idx = torch.tensor([0, 5, 11, 5], dtype=torch.int32)
    inside = torch.tensor([True, True, True, False])
    out = gather(fmap, idx, inside)
    # Pixel 5 is row 1, column 1: channel 0 holds 5, channel 1 holds 12 + 5.
    assert out.tolist() == [[0.0, 12.0], [5.0, 17.0], [11.0, 23.0], [0.0, 0.0]]


def test_training_from_init_weights_starts_where_they_are(example_dir, tmp_path):
    from phgs_cli.refine.train import TrainOptions, train
    from phgs_cli.refine.weights import WeightsError

    model = RefinerModel()
    torch.nn.init.normal_(model.update.fc2.weight, std=1e-3)
    save_refiner(model, tmp_path / "init.safetensors", train_steps=7)
    # lr = 0: the optimiser moves nothing, so the output is exactly the weights it started from.
    frozen = TrainOptions(train_steps=1, batch=1, lr=0.0, checkpoint_every_s=1e9)
    train(example_dir, tmp_path / "a.safetensors", frozen, init=tmp_path / "init.safetensors")
    again, meta = load_refiner(tmp_path / "a.safetensors")
    for (k, a), (_, b) in zip(model.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert meta["initialised_from"] == str(tmp_path / "init.safetensors")
    assert meta["initial_train_steps"] == "7"
    # A run resumed from that fine-tune's checkpoint still says where its weights started.
    more = TrainOptions(train_steps=2, batch=1, lr=0.0, checkpoint_every_s=1e9)
    train(example_dir, tmp_path / "a.safetensors", more, resume=tmp_path / "a.ckpt")
    _, meta = load_refiner(tmp_path / "a.safetensors")
    assert meta["train_steps"] == "2"
    assert meta["initialised_from"] == str(tmp_path / "init.safetensors")
    assert meta["initial_train_steps"] == "7"
    # An ablation switch applies on top of the architecture read from the file.
    opts = TrainOptions(train_steps=1, batch=1, lr=1e-3, checkpoint_every_s=1e9)
    opts.config = RefinerConfig(use_error=False)
    train(example_dir, tmp_path / "b.safetensors", opts, init=tmp_path / "init.safetensors")
    tuned, _ = load_refiner(tmp_path / "b.safetensors")
    assert not tuned.cfg.use_error and tuned.cfg.use_hidden_state
    assert not torch.equal(tuned.update.fc2.weight, model.update.fc2.weight)
    opts.config = RefinerConfig(hidden=32)
    with pytest.raises(WeightsError, match="hidden 128, training asks for 64 / 32"):
        train(example_dir, tmp_path / "c.safetensors", opts, init=tmp_path / "init.safetensors")
    assert not (tmp_path / "c.safetensors").exists()


@pytest.mark.parametrize(
    "raw, ratio, steps",
    [
        (None, 0.25, 0),  # weights that record no default: prune only
        ("[[0.5, 4]]", 0.25, 4),
        ("[[0.5, 4]]", 0.5, 4),
        ("[[0.5, 4]]", 0.51, 0),
        ("[[0.3, 4], [0.6, 2]]", 0.3, 4),
        ("[[0.3, 4], [0.6, 2]]", 0.45, 2),
        ("[[0.3, 4], [0.6, 2]]", 0.9, 0),
        ("[]", 0.25, 0),
    ],
)
def test_default_steps_follow_the_metadata_table(raw, ratio, steps):
    from phgs_cli.refine.weights import default_steps_for

    meta = {} if raw is None else {"default_refine_steps": raw}
    assert default_steps_for(ratio, meta) == steps


@pytest.mark.parametrize("raw", ["4", "[4]", "[[0.5]]", '[["a", 4]]', "not json"])
def test_malformed_default_steps_are_refused(raw):
    from phgs_cli.refine.weights import default_steps_for

    with pytest.raises(
        WeightsError, match=r"^w\.st: weights metadata default_refine_steps is not "
    ):
        default_steps_for(0.5, {"default_refine_steps": raw}, "w.st")


def _noisy_weights(path, **info):
    torch.manual_seed(5)
    model = RefinerModel()
    torch.nn.init.normal_(model.update.fc2.weight, std=1e-3)
    save_refiner(model, path, train_steps=0, **info)


def test_compact_without_T_uses_the_weights_default(example_dir, tmp_path, capsys):
    w = tmp_path / "w.safetensors"
    _noisy_weights(w, default_steps=[[0.5, 2]])
    base = [
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"),
        "--method", "prune", "--fit-steps", "0", "--weights", str(w), "--json",
    ]  # fmt: skip

    def run(*extra):
        out = tmp_path / f"o{len(list(tmp_path.iterdir()))}.ply"
        assert main([*base, *extra, "-o", str(out)]) == 0
        return json.loads(capsys.readouterr().out), out.read_bytes()

    rep, auto = run("--keep", "0.5")
    assert (rep["refine_steps"], rep["refine_steps_default"]) == (2, True)
    assert "source_view" in rep
    explicit_rep, explicit = run("--keep", "0.5", "-T", "2")
    assert auto == explicit and explicit_rep["refine_steps_default"] is False
    assert run("--keep", "0.5", "-T", "0")[1] != auto
    rep, auto = run("--keep", "0.75")
    assert (rep["refine_steps"], rep["refine_steps_default"]) == (0, True)
    assert auto == run("--keep", "0.75", "-T", "0")[1]


def test_compact_says_how_many_steps_it_refined(example_dir, tmp_path, capsys):
    w = tmp_path / "w.safetensors"
    _noisy_weights(w, default_steps=[[0.5, 1]])
    code = main([
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"),
        "--method", "prune", "--fit-steps", "0", "--weights", str(w), "--keep", "0.5",
        "-o", str(tmp_path / "o.ply"),
    ])  # fmt: skip
    assert code == 0
    assert "refined 1 steps (the weights' default at r = 0.50; -T N sets it)" in (
        " ".join(capsys.readouterr().err.split())
    )


def test_compact_refuses_weights_with_a_malformed_default(example_dir, tmp_path, capsys):
    w = tmp_path / "w.safetensors"
    _noisy_weights(w, default_steps="[[0.5]]")
    out = tmp_path / "o.ply"
    code = main([
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"),
        "--method", "prune", "--fit-steps", "0", "--weights", str(w), "--keep", "0.5",
        "-o", str(out),
    ])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1 and not out.exists()
    assert err.startswith(
        f"phgs: {w}: weights metadata default_refine_steps is not [[ratio, T], ...]"
    )
    assert err.count("\n") == 1


def test_bundled_default_refines_only_within_the_trained_ratios():
    from phgs_cli.refine.weights import default_steps_for, default_weights_path, read_metadata

    path = default_weights_path()
    if not path.is_file():
        pytest.skip("no bundled weights")
    meta = read_metadata(path)
    trained = json.loads(meta["keep_ratios"])
    # README: the default refines at r = 0.25 (where it gains most) and never above the
    # ratios the weights were trained at.
    assert default_steps_for(0.25, meta, path) > 0
    assert default_steps_for(max(trained) + 0.06, meta, path) == 0


def test_compact_refines_at_the_downscaled_source_view(example_dir, tmp_path, capsys):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import fit_long_side, load_image
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.refine import refine_gaussians

    w = tmp_path / "w.safetensors"
    _noisy_weights(w)
    base = [
        "compact", str(example_dir / "dense.ply"), "--image", str(example_dir / "source.png"),
        "--camera", str(example_dir / "camera.json"),
        "--method", "prune", "--fit-steps", "0", "--keep", "0.5", "--json",
    ]  # fmt: skip
    pruned = tmp_path / "p.ply"
    assert main([*base, "-T", "0", "-o", str(pruned)]) == 0
    capsys.readouterr()
    out = tmp_path / "o.ply"
    code = main([*base, "-T", "1", "--weights", str(w), "--refine-size", "48", "-o", str(out)])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0 and rep["source_view"]["view_size"] == [48, 32]
    # The same refinement by hand: the pruned set, the image and camera at 48x32.
    model, _ = load_refiner(w)
    img = fit_long_side(load_image(example_dir / "source.png"), 48)
    cam = load_camera(example_dir / "camera.json").scaled_to(48, 32)
    want = refine_gaussians(read_gaussians(pruned), img, cam, model, 1, eps2d=0.3).gaussians
    got = read_gaussians(out)
    for name in ("means", "opacity_logits", "log_scales", "quats", "sh_dc"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-6, atol=1e-6)
    # At full size (the example is 96x64) the result differs.
    full = tmp_path / "f.ply"
    assert main([*base, "-T", "1", "--weights", str(w), "--refine-size", "0", "-o", str(full)]) == 0
    assert json.loads(capsys.readouterr().out)["source_view"]["view_size"] == [96, 64]
    assert not np.allclose(read_gaussians(full).means, got.means)


def test_older_weights_metadata_names_read_as_todays():
    from phgs_cli.refine.weights import default_steps_for, weights_metadata

    old = {"__metadata__": {"steps": "2180", "default_steps": "[[0.5, 3]]", "batch": "2"}}
    meta = weights_metadata(old)
    assert meta == {"train_steps": "2180", "default_refine_steps": "[[0.5, 3]]", "batch": "2"}
    assert default_steps_for(0.25, meta) == 3 and default_steps_for(0.75, meta) == 0
    both = {"__metadata__": {"steps": "1", "train_steps": "5"}}
    assert weights_metadata(both)["train_steps"] == "5"  # today's name wins


def test_training_on_merged_sets_starts_from_the_compact_merge(example_dir, tmp_path):
    from phgs_cli.reduce import merge_for_view
    from phgs_cli.refine.train import TrainOptions, load_scenes, reduced, train
    from phgs_cli.refine.weights import read_metadata

    scene = load_scenes(example_dir)[0]
    n = len(scene.gs)
    merged = reduced(scene, 0.3, "merge", seed=5)
    assert len(merged) == int(0.3 * n)
    again = merge_for_view(scene.gs, scene.image.numpy(), scene.camera, int(0.3 * n))
    np.testing.assert_array_equal(merged.means, again.gaussians.means)
    assert reduced(scene, 0.3, "merge", seed=9) is merged  # deterministic: made once
    assert len(reduced(scene, 0.3, "prune", seed=5)) == int(0.3 * n)
    with pytest.raises(UsageError, match="reduction must be one of prune, merge, got 'cut'"):
        TrainOptions(reduction="cut")
    opts = TrainOptions(train_steps=1, batch=1, checkpoint_every_s=1e9, reduction="merge")
    train(example_dir, tmp_path / "m.safetensors", opts)
    assert read_metadata(tmp_path / "m.safetensors")["reduction"] == "merge"


def test_merged_sets_are_refined_with_the_weights_trained_on_merged_sets(example_dir, tmp_path):
    from phgs_cli.pipeline import default_refine_steps
    from phgs_cli.refine.weights import default_weights_path, load_refiner_shared, read_metadata

    merge_path, prune_path = default_weights_path("merge"), default_weights_path("prune")
    assert merge_path != prune_path
    assert read_metadata(merge_path)["reduction"] == "merge"
    assert read_metadata(prune_path).get("reduction", "prune") == "prune"
    # Each is what the refiner loads for its reduction when no --weights is given.
    _, meta = load_refiner_shared(None, "merge")
    assert meta["reduction"] == "merge"
    _, meta = load_refiner_shared(None, "prune")
    assert "reduction" not in meta
    # The merge weights record no default T: the defaults stay the fit alone.
    assert default_refine_steps(0.25, None, "merge") == 0
    assert default_refine_steps(0.25, None, "prune") == 4
