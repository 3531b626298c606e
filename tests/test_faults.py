"""Hostile input and faults: pickles, outputs that alias inputs or devices, write faults,
concurrent writers, signals, limits checked before allocation, NaN never written, manifests.

Each case asserts the exact stderr line, the exit code, and that nothing was written.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, digest, ply_bytes, run


def compact_args(scene, *extra, ply=None):
    return [
        "compact", ply or scene / "good.ply", "--image", scene / "source.png",
        "--camera", scene / "camera.json", "--keep", "0.5", "-T", "0", *extra,
    ]  # fmt: skip


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def phgs(*args, **kw) -> subprocess.CompletedProcess:
    """The real CLI in its own process (signals, limits, stdout faults need one)."""
    return subprocess.run(
        [sys.executable, "-m", "phgs_cli", *map(str, args)],
        cwd=ROOT, capture_output=kw.pop("capture_output", True), text=True, **kw,
    )  # fmt: skip


# --- pickles: refused by their first bytes, never unpickled -------------------------------


class _Payload:
    """Unpickling this creates the marker file (a harmless stand-in for any code)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _pickles(tmp_path) -> dict[str, Path]:
    import torch

    marker = tmp_path / "PWNED"
    raw = tmp_path / "evil_raw.bin"
    raw.write_bytes(pickle.dumps({"model": _Payload(marker)}, protocol=4))
    zipped = tmp_path / "evil_torch.bin"
    torch.save({"model": _Payload(marker)}, zipped)
    # The payload is live: unpickling really would run it.
    pickle.loads(raw.read_bytes())
    assert marker.exists()
    marker.unlink()
    torch.load(zipped, weights_only=False)
    assert marker.exists()
    marker.unlink()
    return {"raw": raw, "torch": zipped}


PICKLE_MSG = (
    "{what} is a pickle (torch.save) file; phgs never unpickles files (they can run code): "
    "convert a file you trust with scripts/convert_checkpoint.py"
)


@pytest.mark.parametrize("kind", ["raw", "torch"])
@pytest.mark.parametrize(
    "option, what",
    [
        ("--resume", "checkpoint"),
        ("--init", "weights file"),
        ("--vgg", "VGG-16 weights file"),
        ("--weights", "weights file"),
    ],
)
def test_a_pickle_is_refused_on_every_option_and_runs_no_code(
    example_dir, tmp_path, capsys, kind, option, what
):
    evil = _pickles(tmp_path)[kind]
    if option == "--weights":
        args = ["compact", example_dir / "dense.ply", "--image", example_dir / "source.png",
                "--camera", example_dir / "camera.json", "--keep", "0.5", "-T", "1",
                "--weights", evil, "-o", tmp_path / "out.ply"]  # fmt: skip
    else:
        args = ["train", example_dir, "--out", tmp_path / "w.safetensors", option, evil]
    code, out, err = run(capsys, *args)
    assert (code, out) == (1, "")
    assert err == f"phgs: {evil}: {PICKLE_MSG.format(what=what)}\n"
    assert not (tmp_path / "PWNED").exists()
    assert not (tmp_path / "out.ply").exists() and not (tmp_path / "w.safetensors").exists()


@pytest.mark.parametrize("length", [0x280, 0x380, 0x480, 0x580])
def test_a_safetensors_header_whose_length_starts_like_a_pickle_loads(tmp_path, length):
    # Such a length is written 80 02..80 05 00 ..., the first bytes of a pickle's PROTO opcode.
    import torch
    from safetensors.torch import save

    from phgs_cli.errors import PhgsError
    from phgs_cli.io.tensorfile import read_header

    def blob(pad):
        return save({"w": torch.zeros(3)}, metadata={"pad": "x" * pad})

    pad = next(k for k in range(length) if len(blob(k)) - 8 - 12 == length)
    path = tmp_path / "w.safetensors"
    path.write_bytes(blob(pad))
    head = path.read_bytes()[:3]
    assert head[0] == 0x80 and 2 <= head[1] <= 5 and head[2] == 0
    header = read_header(path, "weights file")
    assert header["__metadata__"]["pad"] == "x" * pad and header["w"]["shape"] == [3]
    # Cut short, it is a truncated safetensors file, not a pickle.
    path.write_bytes(blob(pad)[:100])
    with pytest.raises(PhgsError) as info:
        read_header(path, "weights file")
    assert info.value.message == "not a safetensors weights file (bad header length)"


@pytest.fixture(scope="module")
def ckpt_2180(tmp_path_factory) -> Path:
    """A training checkpoint of the default refiner at step 2180, as ``phgs train`` writes."""
    import random

    import torch

    from phgs_cli.refine import RefinerModel
    from phgs_cli.refine.checkpoint import save_checkpoint

    torch.manual_seed(0)
    model = RefinerModel()
    opt = torch.optim.Adam(model.parameters(), lr=3e-4)
    rngs = (random.Random(0).getstate(), torch.get_rng_state())
    path = tmp_path_factory.mktemp("ckpt") / "refiner.ckpt"
    save_checkpoint(path, model, opt, 2180, rngs, {})
    return path


def test_a_checkpoint_round_trips_model_adam_and_rng(tmp_path):
    import random

    import torch

    from phgs_cli.refine import RefinerConfig, RefinerModel
    from phgs_cli.refine.checkpoint import load_checkpoint, save_checkpoint

    torch.manual_seed(0)
    model = RefinerModel(RefinerConfig(hidden=8))
    opt = torch.optim.Adam(model.parameters(), lr=3e-4)
    model.update.fc2.bias.grad = torch.ones_like(model.update.fc2.bias)
    opt.step()
    rng = random.Random(5)
    rngs = (rng.getstate(), torch.get_rng_state())
    save_checkpoint(tmp_path / "c.ckpt", model, opt, 7, rngs, {"steps": 9})
    back = load_checkpoint(tmp_path / "c.ckpt")
    assert back["step"] == 7 and back["options"] == {"steps": 9}
    assert back["rng"] == rngs[0] and torch.equal(back["torch_rng"], rngs[1])
    opt2 = torch.optim.Adam(RefinerModel(RefinerConfig(hidden=8)).parameters(), lr=1.0)
    opt2.load_state_dict(back["optimizer"])
    states = opt.state_dict()["state"].values(), opt2.state_dict()["state"].values()
    for a, b in zip(*states, strict=True):
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(a[key], b[key])
    assert opt2.param_groups[0]["lr"] == 3e-4


def _vgg(tmp_path, name="vgg.safetensors", conv1=64, nan=False) -> Path:
    import torch
    from safetensors.torch import save_file

    f = tmp_path / name
    save_file({
        "features.0.weight": torch.zeros(conv1, 3, 3, 3), "features.0.bias": torch.zeros(conv1),
        "features.2.weight": torch.zeros(64, 64, 3, 3),
        "features.2.bias": torch.full((64,), float("nan") if nan else 0.0),
    }, str(f))  # fmt: skip
    return f


def test_vgg_text_truncated_and_wrong_files_are_one_line(example_dir, tmp_path, capsys):
    text = tmp_path / "vgg.txt"
    text.write_text("these are not weights, just a note\n")
    good = _vgg(tmp_path)
    blob = good.read_bytes()
    (n,) = np.frombuffer(blob[:8], "<u8")
    header = json.loads(blob[8 : 8 + int(n)])
    last = max((k for k in header if k != "__metadata__"),
               key=lambda k: header[k]["data_offsets"][1])  # fmt: skip
    cut = tmp_path / "vgg_cut.safetensors"
    cut.write_bytes(blob[:-4])
    shape = header[last]["shape"]
    cases = {
        text: "not a safetensors VGG-16 weights file (bad header length)",
        cut: f"truncated or corrupt VGG-16 weights file: tensor {last!r} {shape} "
        "does not fit the file",
        tmp_path / "none.safetensors": "no such VGG-16 weights file",
        _vgg(tmp_path, "narrow.safetensors", conv1=32): "VGG-16 weights do not fit the encoder: "
        "features.0.weight is [32, 3, 3, 3] in the file, the encoder needs [64, 3, 3, 3]",
        _vgg(
            tmp_path, "nan.safetensors", nan=True
        ): "VGG-16 weights hold NaN or Inf values (in features.2.bias)",
        example_dir / "dense.ply": "not a safetensors VGG-16 weights file (bad header length)",
    }
    for f, message in cases.items():
        code, out, err = run(capsys, "train", example_dir, "--out", tmp_path / "w.st", "--vgg", f)
        assert (code, out, err) == (1, "", f"phgs: {f}: {message}\n")
    assert not (tmp_path / "w.st").exists()


# --- outputs: never an input, never another output, never a device ------------------------


def test_report_or_output_aliasing_an_input_or_each_other_is_refused(scene, capsys):
    ply, img = scene / "good.ply", scene / "source.png"
    (scene / "alias.ply").hardlink_to(ply)
    (scene / "link.png").symlink_to(img)
    out = scene / "out.ply"
    before = {p: digest(p) for p in (ply, img)}
    cases = [
        (["--report", ply], f"{ply}: report is the input {ply}; inputs are never modified"),
        (["--report", scene / "." / "source.png"],
         f"{scene / '.' / 'source.png'}: report is the input {img}; inputs are never modified"),
        (["-o", out, "--report", out], f"{out}: report is the same file as the output ({out})"),
        (["-o", img], f"{img}: output is the input {img}; inputs are never modified"),
        (["-o", scene / "alias.ply"],
         f"{scene / 'alias.ply'}: output is the input {ply}; inputs are never modified"),
        (["-o", scene / "link.png"],
         f"{scene / 'link.png'}: output is the input {img}; inputs are never modified"),
    ]  # fmt: skip
    for extra, message in cases:
        for force in ([], ["--force"]):
            code, stdout, err = run(capsys, *compact_args(scene, *extra, *force))
            assert (code, stdout, err) == (1, "", f"phgs: {message}\n"), extra
    assert {p: digest(p) for p in (ply, img)} == before
    assert listing(scene) == ["alias.ply", "camera.json", "good.ply", "link.png", "source.png"]


def test_devices_fifos_and_folders_are_never_outputs(scene, capsys):
    fifo = scene / "pipe"
    os.mkfifo(fifo)
    folder = scene / "sub"
    folder.mkdir()
    cases = [
        (["-o", "/dev/null"], "/dev/null: output is a device; phgs writes only regular files"),
        (["-o", fifo], f"{fifo}: output is a FIFO; phgs writes only regular files"),
        (["-o", folder], f"{folder}: output is a folder; phgs writes only regular files"),
        (["--report", folder], f"{folder}: report is a folder; phgs writes only regular files"),
        (["--report", scene / "no" / "r.json"],
         f"{scene / 'no' / 'r.json'}: report folder '{scene / 'no'}' does not exist"),
    ]  # fmt: skip
    for extra, message in cases:
        code, stdout, err = run(capsys, *compact_args(scene, *extra, "--force"))
        assert (code, stdout, err) == (1, "", f"phgs: {message}\n"), extra
    assert Path("/dev/null").is_char_device()
    assert listing(scene) == ["camera.json", "good.ply", "pipe", "source.png", "sub"]
    assert listing(folder) == []


def test_an_unwritable_output_folder_is_refused_before_the_work(scene, capsys, tmp_path):
    if os.geteuid() == 0:
        folder = Path("/sys/kernel")  # root may write anywhere else; sysfs makes no files
        if not folder.is_dir():
            pytest.skip("no read-only folder for root here")
    else:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
    out = folder / "out.ply"
    code, stdout, err = run(capsys, *compact_args(scene, "-o", out))
    assert (code, stdout) == (1, "")
    assert err == f"phgs: {out}: cannot write in the output folder: Permission denied\n"


def test_publishing_never_replaces_a_file_that_appeared_meanwhile(tmp_path):
    from phgs_cli.errors import OutputError
    from phgs_cli.io.atomic import atomic_output

    target = tmp_path / "out.ply"
    with pytest.raises(OutputError) as exc:
        with atomic_output(target, overwrite=False) as fh:
            fh.write(b"mine")
            target.write_bytes(b"theirs")  # a second run publishes first
    assert str(exc.value) == (
        f"{target}: output exists (written by another process meanwhile?); "
        "pass --force to overwrite"
    )
    assert target.read_bytes() == b"theirs" and listing(tmp_path) == ["out.ply"]
    with atomic_output(target, overwrite=True) as fh:
        fh.write(b"forced")
    assert target.read_bytes() == b"forced" and listing(tmp_path) == ["out.ply"]


def test_two_runs_racing_for_one_new_output_never_both_succeed(scene):
    out = scene / "race.ply"
    cmd = [sys.executable, "-m", "phgs_cli", *map(str, compact_args(scene, "-o", out, "-q"))]
    procs = [subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True) for _ in "ab"]
    results = sorted((p.wait(), p.stderr.read()) for p in procs)
    # The loser is refused before its work (the file was there) or at publishing.
    assert results[0] == (0, "")
    assert results[1] in [
        (1, f"phgs: {out}: output exists (pass --force to overwrite)\n"),
        (1, f"phgs: {out}: output exists (written by another process meanwhile?); "
            "pass --force to overwrite\n"),
    ]  # fmt: skip
    assert listing(scene) == ["camera.json", "good.ply", "race.ply", "source.png"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_writing_removes_the_temporary_file(tmp_path, sig):
    code = f"""
import os, signal, sys, time
from phgs_cli.io.atomic import atomic_output, install_signal_cleanup
install_signal_cleanup()
with atomic_output({str(tmp_path / "out.ply")!r}) as fh:
    fh.write(b"half")
    fh.flush()
    print(sorted(os.listdir({str(tmp_path)!r})), flush=True)
    os.kill(os.getpid(), {int(sig)})
    time.sleep(10)
"""

    # A shell that starts jobs in the background sets SIGINT to ignored; the child here must
    # see the signal as a terminal would deliver it.
    def default_sigint():
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    p = subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL, text=True, preexec_fn=default_sigint,
    )  # fmt: skip
    stdout, _ = p.communicate()
    assert p.returncode != 0
    during = eval(stdout.strip().splitlines()[0])  # noqa: S307 - our own list literal
    assert len(during) == 1 and during[0].startswith(f".out.ply.phgs-tmp-{p.pid}-")
    assert listing(tmp_path) == []


def test_stale_temporaries_of_dead_processes_are_removed(scene, capsys):
    proc = subprocess.Popen(["true"])
    proc.wait()
    dead = proc.pid  # reaped: no process has this id now
    stale = scene / f".good.compact.ply.phgs-tmp-{dead}-0badf00d"
    alive = scene / ".good.compact.ply.phgs-tmp-1-0badf00d"  # pid 1 always runs
    nested = scene / f"..good.compact.ply.phgs-tmp-{dead}-0badf00d.phgs-tmp-{dead}-1badf00d"
    stale.write_bytes(b"left by a killed run")
    nested.write_bytes(b"left by the writer it staged")
    alive.write_bytes(b"another run, still writing")
    code, _, err = run(capsys, *compact_args(scene, "--quiet"))
    assert (code, err) == (0, "")
    assert not stale.exists() and not nested.exists() and alive.exists()
    assert (scene / "good.compact.ply").exists()


def test_manifest_rows_may_not_overwrite_each_others_inputs_or_outputs(scene, capsys):
    for name in "abcd":
        shutil.copy(scene / "good.ply", scene / f"{name}.ply")
    man = scene / "m.jsonl"
    rows = [
        {"ply": "a.ply", "image": "source.png", "camera": "camera.json", "output": "b.ply"},
        {"ply": "b.ply", "image": "source.png", "camera": "camera.json", "output": "x.ply"},
        {"ply": "c.ply", "image": "source.png", "camera": "camera.json", "output": "x.ply"},
        {"ply": "d.ply", "image": "source.png", "camera": "camera.json", "output": "d.ply"},
    ]
    man.write_text("".join(json.dumps(r) + "\n" for r in rows))
    before = {n: digest(scene / f"{n}.ply") for n in "abcd"}
    code, out, err = run(
        capsys, "compact", "--manifest", man, "-T", "0", "-r", "0.5", "--force", "-q"
    )
    assert (code, out) == (1, "")
    assert err.splitlines() == [
        f"phgs: {man}: row 1: output {scene / 'b.ply'} is row 2's input",
        f"phgs: {man}: row 3: output {scene / 'x.ply'} is also row 2's output",
        f"phgs: {man}: row 4: {scene / 'd.ply'}: output is the input {scene / 'd.ply'}; "
        "inputs are never modified",
    ]
    assert {n: digest(scene / f"{n}.ply") for n in "abcd"} == before
    assert (scene / "x.ply").exists()


def test_manifest_report_may_not_be_a_file_of_the_manifest(scene, capsys):
    man = scene / "m.csv"
    man.write_text("ply,image,camera\ngood.ply,source.png,camera.json\n")
    out = scene / "good.compact.ply"
    for report in (man, out, scene / "good.ply"):
        code, _, err = run(
            capsys, "compact", "--manifest", man, "--report", report, "-f", "-r", "0.5"
        )
        expected = man if report == man else report
        assert code == 1
        assert err == f"phgs: {report}: report is {expected}, a file the manifest reads or writes\n"
    assert not out.exists()


# --- write faults -------------------------------------------------------------------------


def test_stdout_full_disk_is_one_line(example_dir):
    with open("/dev/full", "w") as full:
        p = phgs("stats", example_dir / "dense.ply", "--json", stdout=full, capture_output=False,
                 stderr=subprocess.PIPE)  # fmt: skip
    assert p.returncode == 1
    assert p.stderr == "phgs: stdout: cannot write: No space left on device\n"


def test_closed_stdout_is_quiet(scene):
    proc = subprocess.Popen(
        [sys.executable, "-m", "phgs_cli", *map(str, compact_args(scene, "--json"))],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    proc.stdout.close()  # `phgs compact --json | true`
    err = proc.stderr.read()
    assert proc.wait() == 1 and err == ""
    from phgs_cli.io.ply import read_gaussians

    assert len(read_gaussians(scene / "good.compact.ply")) == 20  # written whole before


def test_a_file_size_limit_is_one_line_and_leaves_nothing(scene):
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))

    out = scene / "out.ply"
    p = phgs(*compact_args(scene, "-o", out), preexec_fn=limit)
    assert (p.returncode, p.stdout) == (1, "")
    assert p.stderr == f"phgs: {out}: cannot write: File too large\n"
    assert listing(scene) == ["camera.json", "good.ply", "source.png"]


def test_a_failing_report_leaves_no_ply_either(scene, capsys, monkeypatch):
    import phgs_cli.pipeline.file as C
    from phgs_cli.errors import OutputError

    def full_disk(tmp, doc, path):
        raise OutputError("cannot write: No space left on device", path)

    monkeypatch.setattr(C, "write_report", full_disk)
    rep = scene / "r.json"
    code, out, err = run(capsys, *compact_args(scene, "--report", rep))
    assert (code, out, err) == (1, "", f"phgs: {rep}: cannot write: No space left on device\n")
    assert listing(scene) == ["camera.json", "good.ply", "source.png"]


# --- phgs train argument holes ------------------------------------------------------------


@pytest.mark.parametrize(
    "extra, code, message",
    [
        (["--run-steps", "0"], 2, "--run-steps must be at least 1, got 0"),
        (["--lr", "-1"], 2, "--lr must be a positive number, got -1.0"),
        (["--lr", "nan"], 2, "--lr must be a positive number, got nan"),
        (["--checkpoint-every", "nan"], 2, "--checkpoint-every must be seconds >= 0, got nan"),
        (["--log", "{tmp}/no/log.csv"], 1,
         "{tmp}/no/log.csv: log folder '{tmp}/no' does not exist"),
        (["--log", "{tmp}"], 1, "{tmp}: log is a folder; phgs writes only regular files"),
        (["--log", "{tmp}/old.csv"], 1, "{tmp}/old.csv: log exists (pass --force to overwrite)"),
        (["--checkpoint", "{tmp}"], 1,
         "{tmp}: checkpoint is a folder; phgs writes only regular files"),
        (["--checkpoint", "{tmp}/no/c.ckpt"], 1,
         "{tmp}/no/c.ckpt: checkpoint folder '{tmp}/no' does not exist"),
        (["--log", "{tmp}/w.safetensors"], 1,
         "{tmp}/w.safetensors: log is the same file as the output ({tmp}/w.safetensors)"),
        (["--resume", "{ckpt}", "--steps", "100"], 2,
         "the checkpoint is at step 2180, past --steps 100: pass --steps 2180 to write its "
         "weights, more to train on"),
    ],
)  # fmt: skip
def test_train_bad_arguments_are_one_line(
    example_dir, tmp_path, capsys, ckpt_2180, extra, code, message
):
    (tmp_path / "old.csv").write_text("step\n")
    fmt = {"tmp": tmp_path, "ckpt": ckpt_2180}
    args = [a.format(**fmt) for a in extra]
    got, out, err = run(capsys, "train", example_dir, "--out", tmp_path / "w.safetensors", *args)
    assert (got, out, err) == (code, "", f"phgs: {message.format(**fmt)}\n")
    assert listing(tmp_path) == ["old.csv"]


@pytest.mark.parametrize("case", ["out folder", "out missing folder", "out is dense.ply"])
def test_train_out_paths(example_dir, tmp_path, capsys, case):
    scene_copy = tmp_path / "room"
    shutil.copytree(example_dir, scene_copy)
    out, message = {
        "out folder": (tmp_path, f"{tmp_path}: output is a folder; phgs writes only regular files"),
        "out missing folder": (
            tmp_path / "no" / "w.st", f"{tmp_path / 'no' / 'w.st'}: output folder "
            f"'{tmp_path / 'no'}' does not exist"),
        "out is dense.ply": (
            scene_copy / "dense.ply", f"{scene_copy / 'dense.ply'}: output is the input "
            f"{scene_copy / 'dense.ply'}; inputs are never modified"),
    }[case]  # fmt: skip
    before = digest(scene_copy / "dense.ply")
    got, _, err = run(capsys, "train", scene_copy, "--out", out, "--force")
    assert (got, err) == (1, f"phgs: {message}\n")
    assert digest(scene_copy / "dense.ply") == before


def test_a_checkpoint_with_a_hostile_config_is_one_line(example_dir, tmp_path, capsys, ckpt_2180):
    from phgs_cli.refine.checkpoint import load_checkpoint, write_checkpoint

    state = load_checkpoint(ckpt_2180)
    for config, why in [
        ({"feat_dim": 64, "hidden": -3}, "config hidden must be an integer in 1..8192, got -3"),
        ({"feat_dim": "64", "hidden": 128},
         "config feat_dim must be an integer in 1..512, got '64'"),
    ]:  # fmt: skip
        ckpt = tmp_path / "bad.ckpt"
        write_checkpoint(ckpt, {**state, "config": config})
        code, _, err = run(capsys, "train", example_dir, "--out", tmp_path / "w.st",
                           "--resume", ckpt, "--steps", "2181")  # fmt: skip
        assert (code, err) == (1, f"phgs: {ckpt}: checkpoint has no valid config ({why})\n")
    assert listing(tmp_path) == ["bad.ckpt"]


def test_resume_at_the_checkpoints_step_writes_its_weights(example_dir, tmp_path, capsys):
    from phgs_cli.refine import load_refiner

    w = tmp_path / "w.safetensors"
    assert run(capsys, "train", example_dir, "--out", w, "--steps", "1", "--quiet")[0] == 0
    w2 = tmp_path / "w2.safetensors"
    ckpt = tmp_path / "w.ckpt"
    code, out, err = run(capsys, "train", example_dir, "--out", w2, "--resume", ckpt,
                         "--steps", "1")  # fmt: skip
    assert (code, out, err) == (0, "", f"wrote {w2}: 1 training steps, no steps this run\n")
    a, _ = load_refiner(w)
    b, _ = load_refiner(w2)
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert np.array_equal(x.numpy(), y.numpy()), k


# --- weights: shapes, sizes and values checked before the model is built ------------------


def _weights(tmp_path, name="w.safetensors", config=None, default_steps=None, nan=False):
    import torch

    from phgs_cli.refine import RefinerModel, save_refiner

    model = RefinerModel()
    if nan:
        with torch.no_grad():
            model.update.fc2.bias[3] = float("nan")
    path = tmp_path / name
    info = {} if default_steps is None else {"default_refine_steps": default_steps}
    save_refiner(model, path, **info)
    if config is not None:  # rewrite the metadata's config, keep the tensors
        from safetensors.torch import load_file, save_file

        from phgs_cli.refine.weights import read_metadata

        meta = read_metadata(path)
        meta["config"] = json.dumps(config)
        save_file(load_file(str(path)), str(path), metadata=meta)
    return path


@pytest.mark.parametrize(
    "config, message",
    [
        ({"feat_dim": 64, "hidden": 2000000}, "weights metadata has no valid config "
         "(config hidden must be an integer in 1..8192, got 2000000)"),
        ({"feat_dim": 64, "hidden": "128"}, "weights metadata has no valid config "
         "(config hidden must be an integer in 1..8192, got '128')"),
        ({"feat_dim": -64, "hidden": 128}, "weights metadata has no valid config "
         "(config feat_dim must be an integer in 1..512, got -64)"),
        ({"feat_dim": 64, "hidden": 128, "depth": 3}, "weights metadata has no valid config "
         "(unknown config key(s) depth)"),
        # 290 = 2 x (14 + 64 + 3 + 64): f_theta's input, worked out by hand.
        ({"feat_dim": 64, "hidden": 4096}, "weights do not fit the architecture: "
         "update.fc1.weight is [128, 290] in the file, the config needs [4096, 290]"),
    ],
)  # fmt: skip
def test_weights_configs_are_checked_before_the_model_is_built(
    example_dir, tmp_path, capsys, config, message
):
    w = _weights(tmp_path, config=config)
    for args in (
        ["train", example_dir, "--out", tmp_path / "o.safetensors", "--init", w],
        compact_args(example_dir, "-T", "1", "--weights", w, "-o", tmp_path / "o.ply",
                     ply=example_dir / "dense.ply"),
    ):  # fmt: skip
        code, out, err = run(capsys, *args)
        assert (code, out, err) == (1, "", f"phgs: {w}: {message}\n")
    assert listing(tmp_path) == ["w.safetensors"]


def test_nan_weights_and_a_runaway_default_steps_are_refused(example_dir, tmp_path, capsys):
    nan = _weights(tmp_path, "nan.safetensors", nan=True)
    slow = _weights(tmp_path, "slow.safetensors", default_steps="[[0.5, 100000]]")
    base = ["compact", example_dir / "dense.ply", "--image", example_dir / "source.png",
            "--camera", example_dir / "camera.json", "--keep", "0.5"]  # fmt: skip
    code, _, err = run(capsys, *base, "-T", "1", "--weights", nan, "-o", tmp_path / "o.ply")
    assert (code, err) == (1, f"phgs: {nan}: weights hold NaN or Inf values (in update.fc2.bias)\n")
    code, _, err = run(
        capsys, *base, "--method", "prune", "--weights", slow, "-o", tmp_path / "o.ply"
    )
    assert (code, err) == (
        1,
        f"phgs: {slow}: weights metadata default_refine_steps asks for T = 100000 at r <= 0.5; "
        "at most 64 (pass -T N to choose the steps)\n",
    )
    assert not (tmp_path / "o.ply").exists()


def test_state_shapes_match_the_model():
    from phgs_cli.refine import RefinerConfig, RefinerModel

    for cfg in (RefinerConfig(), RefinerConfig(feat_dim=8, hidden=3)):
        got = {k: list(v.shape) for k, v in RefinerModel(cfg).state_dict().items()}
        assert got == cfg.state_shapes()


# --- images and cameras: limits before allocation -----------------------------------------


def _png_header(w: int, h: int) -> bytes:
    ihdr = b"IHDR" + np.array([w, h], ">u4").tobytes() + bytes([8, 2, 0, 0, 0])
    return (b"\x89PNG\r\n\x1a\n" + len(ihdr[4:]).to_bytes(4, "big") + ihdr
            + zlib.crc32(ihdr).to_bytes(4, "big"))  # fmt: skip


def test_huge_images_are_refused_from_their_header(scene, capsys):
    import cv2

    big = scene / "big.png"
    big.write_bytes(_png_header(24000, 16000) + b"\0" * 1000)  # no pixel data needed
    jpg = scene / "big.jpg"
    # SOI, then a baseline SOF0 segment: length 17, precision 8, height 9000, width 12000.
    sof = b"\xff\xc0" + (17).to_bytes(2, "big") + b"\x08" + (9000).to_bytes(2, "big")
    jpg.write_bytes(b"\xff\xd8" + sof + (12000).to_bytes(2, "big") + b"\x03" + b"\0" * 9)
    cases = [
        (big, [], "image is 24000x16000 (384.0 MP), above the 100 MP limit "
         "(--max-megapixels raises it)"),
        (jpg, [], "image is 12000x9000 (108.0 MP), above the 100 MP limit "
         "(--max-megapixels raises it)"),
        (scene / "source.png", ["--max-megapixels", "0.006"],
         "image is 96x64 (0.006 MP), above the 0.006 MP limit (--max-megapixels raises it)"),
    ]  # fmt: skip
    assert cv2.imread(str(scene / "source.png")).shape[:2] == (64, 96)
    for img, extra, message in cases:
        args = compact_args(scene, *extra)
        args[args.index("--image") + 1] = img
        code, out, err = run(capsys, *args)
        assert (code, out, err) == (1, "", f"phgs: {img}: {message}\n")
    assert not (scene / "good.compact.ply").exists()


def test_image_headers_cut_anywhere_never_raise():
    import cv2

    from phgs_cli.io.image import header_size

    for ext in (".png", ".jpg", ".tiff", ".bmp"):
        ok, enc = cv2.imencode(ext, np.zeros((37, 53, 3), np.uint8))
        blob = enc.tobytes()
        assert header_size(blob) == (53, 37), ext
        for n in range(min(len(blob), 400)):
            assert header_size(blob[:n]) in (None, (53, 37)), (ext, n)


def test_a_float_tiff_with_nan_is_one_line(scene, capsys):
    import cv2

    pixels = np.full((64, 96, 3), 0.5, np.float32)
    pixels[3, 4, 1] = np.nan
    tif = scene / "src.tiff"
    ok, enc = cv2.imencode(".tiff", pixels)
    tif.write_bytes(enc.tobytes())
    args = compact_args(scene)
    args[args.index("--image") + 1] = tif
    code, _, err = run(capsys, *args)
    assert (code, err) == (1, f"phgs: {tif}: image holds NaN or Inf pixel values\n")


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"width": 96, "height": 64, "fx": 1%s, "fy": 90, "cx": 48, "cy": 32}' % ("0" * 400),
         "camera values must be finite"),
        ("[" * 100000, "camera file is not valid JSON (nested too deeply)"),
        ('{"width": %s}' % ("9" * 5000),
         "camera file is not valid JSON (a number with too many digits)"),
        ('{"width": 96, "height": 64, "fx": 90, "fy": 90, "cx": 48, "cy": 32, '
         '"world_to_camera": [[1%s]]}' % ("0" * 400),
         "world_to_camera must be a 4x4 matrix of numbers"),
    ],
)  # fmt: skip
def test_hostile_camera_json_is_one_line(scene, capsys, text, message):
    cam = scene / "bad.json"
    cam.write_text(text)
    args = compact_args(scene)
    args[args.index("--camera") + 1] = cam
    code, _, err = run(capsys, *args)
    assert (code, err) == (1, f"phgs: {cam}: {message}\n")


def test_render_refuses_a_huge_camera_before_rendering(example_dir, tmp_path, capsys):
    cam = tmp_path / "big.json"
    cam.write_text(json.dumps(
        {"width": 100000, "height": 100000, "fx": 5e4, "fy": 5e4, "cx": 5e4, "cy": 5e4}
    ))  # fmt: skip
    out = tmp_path / "r.png"
    code, _, err = run(capsys, "render", example_dir / "dense.ply", "-c", cam, "-o", out)
    assert (code, err) == (
        1,
        f"phgs: {cam}: camera is 100000x100000 (10000.0 MP), above the 64 MP limit "
        "(--max-megapixels raises it)\n",
    )
    assert not out.exists()


# --- no NaN or Inf in any output ----------------------------------------------------------


def _nan_file(path: Path) -> Path:
    v = np.random.default_rng(0).standard_normal((40, 14))
    v[:, 2] = np.abs(v[:, 2]) + 1
    v[5, 3] = np.nan  # f_dc_0
    path.write_bytes(ply_bytes(40, 40, values=v))
    return path


def test_render_and_eval_refuse_non_finite_input_like_compact(example_dir, tmp_path, capsys):
    bad = _nan_file(tmp_path / "bad.ply")
    message = (
        f"phgs: {bad}: 1 Gaussians have NaN or Inf parameters (first: row 5, sh_dc); "
        "pass --drop-invalid to drop them\n"
    )
    cam = example_dir / "camera.json"
    code, _, err = run(capsys, "render", bad, "-c", cam, "-o", tmp_path / "r.png")
    assert (code, err) == (1, message)
    assert not (tmp_path / "r.png").exists()
    scene = tmp_path / "scene"
    shutil.copytree(example_dir, scene)
    code, _, err = run(capsys, "eval", scene, bad)
    assert (code, err) == (1, message)
    code, _, err = run(capsys, "render", bad, "-c", cam, "-o", tmp_path / "r.png",
                       "--drop-invalid", "--quiet")  # fmt: skip
    assert (code, err) == (0, "") and (tmp_path / "r.png").exists()
    code, out, _ = run(capsys, "eval", scene, bad, "--drop-invalid", "--json")
    assert code == 0
    assert json.loads(out)["scenes"][0]["results"][0]["dropped_invalid"] == 1


def test_extreme_positions_never_give_a_non_finite_output(example_dir, tmp_path, capsys):
    from phgs_cli.io.ply import read_gaussians

    gs = read_gaussians(example_dir / "dense.ply")
    far = tmp_path / "far.ply"
    from phgs_cli.io.ply import write_gaussians

    means = gs.means.copy()
    means[::2] = 3e38  # finite float32, but any arithmetic on them overflows
    from dataclasses import replace

    write_gaussians(replace(gs, means=means), far)
    out = tmp_path / "o.ply"
    code, stdout, err = run(capsys, "compact", far, "--image", example_dir / "source.png",
                            "--camera", example_dir / "camera.json", "--keep", "0.5",
                            "--method", "prune", "--fit-steps", "0", "-T", "2", "-o", out,
                            "--json")  # fmt: skip
    assert code == 0
    res = read_gaussians(out)
    assert all(np.isfinite(v).all() for v in res.param_arrays().values())
    rep = json.loads(stdout)
    # Every refinement step overflowed: the guard kept step 0 and says so, and the file is
    # byte for byte what -T 0 writes.
    assert rep["refine_step_kept"] == 0
    assert rep["warnings"] == [
        "refinement gave NaN or Inf parameters at steps 1, 2: they were not kept"
    ]
    pruned = tmp_path / "p.ply"
    code, _, _ = run(capsys, "compact", far, "--image", example_dir / "source.png",
                     "--camera", example_dir / "camera.json", "--keep", "0.5",
                     "--method", "prune", "--fit-steps", "0", "-T", "0", "-o", pruned,
                     "--quiet")  # fmt: skip
    assert code == 0 and pruned.read_bytes() == out.read_bytes()


# --- manifests ----------------------------------------------------------------------------


def test_bad_manifest_rows_are_reported_and_the_others_run(scene, capsys):
    for n in ("a", "b"):
        shutil.copy(scene / "good.ply", scene / f"{n}.ply")
    man = scene / "m.jsonl"
    man.write_text(
        "\ufeff" + json.dumps({"ply": "a.ply", "image": "source.png", "camera": "camera.json"})
        + "\n" + json.dumps({"ply": "b.ply", "image": "source.png", "shoe": 9}) + "\n"
        + json.dumps({"ply": 5, "image": "source.png"}) + "\n"
        + '{"ply": "b.ply", "image": \n'
        + json.dumps({"ply": "b.ply", "image": "source.png", "camera": "camera.json"}) + "\n",
        encoding="utf-8",
    )  # fmt: skip
    code, out, err = run(capsys, "compact", "--manifest", man, "-T", "0", "-r", "0.5", "--quiet")
    assert (code, out) == (1, "")
    assert err.splitlines() == [
        f"phgs: {man}: row 2: unknown column(s) shoe",
        f"phgs: {man}: row 3: ply must be a path (a string), got 5",
        f"phgs: {man}: row 4: not valid JSON (Expecting value)",
    ]
    assert (scene / "a.compact.ply").exists() and (scene / "b.compact.ply").exists()


def test_csv_manifest_with_bom_and_ragged_rows(scene, capsys):
    man = scene / "m.csv"
    man.write_bytes(
        "\ufeffply,image,camera\n"
        "good.ply,source.png,camera.json\n"
        "good.ply,source.png,camera.json,extra\n"
        "good.ply\n".encode()
    )
    code, out, err = run(capsys, "compact", "--manifest", man, "-T", "0", "-r", "0.5", "--quiet")
    assert (code, out) == (1, "")
    assert err.splitlines() == [
        f"phgs: {man}: row 3: has more values than the header has columns",
        f"phgs: {man}: row 4: has fewer values than the header has columns",
    ]
    assert (scene / "good.compact.ply").exists()
