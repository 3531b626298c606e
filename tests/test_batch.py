"""Batches: compact_many here and on a real two-process Dask cluster, resume, failure, retry."""

from __future__ import annotations

import functools
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from phgs_cli.batch import compact_many
from phgs_cli.batch.cluster import local_client
from phgs_cli.batch.resume import output_complete
from phgs_cli.cli import main
from phgs_cli.fit import FitOptions
from phgs_cli.io.manifest import read_manifest
from phgs_cli.io.ply import read_gaussians
from phgs_cli.options import CompactOptions, ReduceOptions, RefinerOptions

distributed = pytest.importorskip("distributed")

# No refinement and no fit: their float sums depend on the thread count, which differs
# between this process and a 1-thread worker; the merge does not.
T0 = CompactOptions(
    reduce=ReduceOptions(keep=0.5), refiner=RefinerOptions(steps=0), fit=FitOptions(iterations=0)
)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> list[Path]:
    """Two tiny Flash3D-like scenes (32x48 view, about 21k Gaussians each)."""
    from phgs_cli.synth.generate import generate_scene

    root = tmp_path_factory.mktemp("scenes")
    for seed in (0, 1):
        generate_scene(root / f"s{seed}", seed, size=(32, 48), n_targets=1, fit_steps=0)
    return [root / "s0", root / "s1"]


@pytest.fixture(scope="module")
def client():
    with local_client(2, retries=1) as c:
        yield c


def write_manifest(path: Path, scenes: list[Path], outdir: Path, n: int, keeps=None) -> Path:
    """A CSV manifest of ``n`` rows cycling over ``scenes``, outputs ``outdir/rK.ply``."""
    lines = ["ply,image,camera,output,keep"]
    for k in range(n):
        s = scenes[k % len(scenes)]
        keep = "" if keeps is None else keeps[k]
        lines.append(f"{s}/dense.ply,{s}/source.png,{s}/camera.json,{outdir}/r{k}.ply,{keep}")
    outdir.mkdir(exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def record_and_kill(row: dict, log: str, kill_rows: tuple, times: int) -> None:
    """Runs on the worker before a row: log the attempt, and for a row in ``kill_rows`` end
    the worker process abruptly on its first ``times`` attempts (as the OOM killer would)."""
    with open(log, "a") as fh:
        fh.write(f"{row['row']} {os.getpid()}\n")
    if row["row"] in kill_rows:
        tries = [ln.split()[0] for ln in Path(log).read_text().splitlines()]
        if tries.count(str(row["row"])) <= times:
            os._exit(1)


def record_and_raise(row: dict, log: str, bad_row: int) -> None:
    """Runs on the worker before a row: log the attempt; a bug (not bad input) in one row."""
    with open(log, "a") as fh:
        fh.write(f"{row['row']} {os.getpid()}\n")
    if row["row"] == bad_row:
        raise RuntimeError("a bug in this row")


def attempts(log: Path) -> dict[int, int]:
    counts: dict[int, int] = {}
    for ln in log.read_text().splitlines():
        r = int(ln.split()[0])
        counts[r] = counts.get(r, 0) + 1
    return counts


@pytest.fixture(autouse=True)
def _ship_this_module():
    # The hooks above run on the workers: send them by value, not as an import of this file.
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def test_cluster_outputs_are_the_sequential_bytes(scenes, client, tmp_path):
    keeps = [0.5, 0.25, 0.75, 0.1, 0.5, 0.3]
    seq = read_manifest(write_manifest(tmp_path / "a.csv", scenes, tmp_path / "seq", 6, keeps))
    par = read_manifest(write_manifest(tmp_path / "b.csv", scenes, tmp_path / "par", 6, keeps))
    got_seq = list(compact_many(seq, T0))
    got_par = list(compact_many(par, T0, client))
    assert [r.row["row"] for r in got_seq] == [2, 3, 4, 5, 6, 7]  # manifest order here
    assert sorted(r.row["row"] for r in got_par) == [2, 3, 4, 5, 6, 7]
    assert {r.status for r in got_seq + got_par} == {"ok"}
    workers = set(client.scheduler_info()["workers"])
    assert {r.worker for r in got_par} <= workers and {r.worker for r in got_seq} == {"local"}
    n = len(read_gaussians(scenes[0] / "dense.ply"))
    for k, keep in enumerate(keeps):
        a = (tmp_path / "seq" / f"r{k}.ply").read_bytes()
        assert a == (tmp_path / "par" / f"r{k}.ply").read_bytes()
        assert len(read_gaussians(tmp_path / "par" / f"r{k}.ply")) == int(keep * n)


def test_worker_threads_follow_the_cores(client):
    from phgs_cli.batch.cluster import usable_cores

    def threads():
        import numba

        return os.environ["OMP_NUM_THREADS"], numba.get_num_threads()

    want = max(1, usable_cores() // 2)
    assert set(client.run(threads).values()) == {(str(want), want)}


def test_bad_rows_fail_once_and_the_rest_go_on(scenes, client, tmp_path):
    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 4)
    text = m.read_text().splitlines()
    text[2] = text[2].replace("dense.ply", "missing.ply", 1)  # row 3: no such input
    text[4] = text[4].replace("camera.json", "source.png", 1)  # row 5: a PNG as camera
    m.write_text("\n".join(text) + "\n")
    log = tmp_path / "tries.log"
    hook = functools.partial(record_and_kill, log=str(log), kill_rows=(), times=0)
    got = {r.row["row"]: r for r in compact_many(read_manifest(m), T0, client, _before_row=hook)}
    assert {k: r.status for k, r in got.items()} == {2: "ok", 3: "failed", 4: "ok", 5: "failed"}
    assert "missing.ply" in got[3].error and "no such file" in got[3].error
    assert "source.png" in got[5].error
    assert attempts(log) == {2: 1, 3: 1, 4: 1, 5: 1}  # bad input is not retried
    assert not (tmp_path / "out" / "r1.ply").exists()
    assert (tmp_path / "out" / "r2.ply").exists()


def test_a_worker_killed_mid_row_is_retried_to_the_right_output(scenes, client, tmp_path):
    ref = read_manifest(write_manifest(tmp_path / "ref.csv", scenes, tmp_path / "ref", 3))
    list(compact_many(ref, T0))
    rows = read_manifest(write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 3))
    log = tmp_path / "tries.log"
    hook = functools.partial(record_and_kill, log=str(log), kill_rows=(3,), times=1)
    got = {r.row["row"]: r for r in compact_many(rows, T0, client, _before_row=hook)}
    assert {r.status for r in got.values()} == {"ok"}
    assert attempts(log)[3] == 2
    for k in range(3):
        assert (tmp_path / "out" / f"r{k}.ply").read_bytes() == (
            tmp_path / "ref" / f"r{k}.ply"
        ).read_bytes()


def test_a_row_that_kills_its_worker_twice_fails_alone(scenes, client, tmp_path):
    rows = read_manifest(write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 3))
    log = tmp_path / "tries.log"
    hook = functools.partial(record_and_kill, log=str(log), kill_rows=(2,), times=99)
    got = {r.row["row"]: r for r in compact_many(rows, T0, client, _before_row=hook)}
    assert {k: r.status for k, r in got.items()} == {2: "failed", 3: "ok", 4: "ok"}
    assert "died 2 times" in got[2].error
    assert attempts(log)[2] == 2  # retries=1: two tries, then given up
    assert not (tmp_path / "out" / "r0.ply").exists()


def test_an_unexpected_error_is_retried_once_then_the_row_fails(scenes, client, tmp_path):
    rows = read_manifest(write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 3))
    log = tmp_path / "tries.log"
    hook = functools.partial(record_and_raise, log=str(log), bad_row=3)
    got = {r.row["row"]: r for r in compact_many(rows, T0, client, _before_row=hook)}
    assert {k: r.status for k, r in got.items()} == {2: "ok", 3: "failed", 4: "ok"}
    assert got[3].error.startswith("RuntimeError: a bug in this row")
    assert "after 2 tries" in got[3].error
    assert attempts(log) == {2: 1, 3: 2, 4: 1}


def test_resume_skips_complete_outputs_and_redoes_partial_ones(scenes, tmp_path, capsys):
    """A first run killed after two rows (and a torn third output); the second run with
    --skip-existing does only rows 3 and 4 and ends with every output as a full run's."""
    full = write_manifest(tmp_path / "full.csv", scenes, tmp_path / "full", 4)
    assert (
        main(
            [
                "compact",
                "--manifest",
                str(full),
                "--keep",
                "0.5",
                "-T",
                "0",
                "--fit-steps",
                "0",
                "-q",
            ]
        )
        == 0
    )
    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 4)
    first = tmp_path / "first.csv"
    first.write_text("\n".join(m.read_text().splitlines()[:3]) + "\n")
    assert (
        main(
            [
                "compact",
                "--manifest",
                str(first),
                "--keep",
                "0.5",
                "-T",
                "0",
                "--fit-steps",
                "0",
                "-q",
            ]
        )
        == 0
    )
    torn = (tmp_path / "full" / "r2.ply").read_bytes()
    (tmp_path / "out" / "r2.ply").write_bytes(torn[: len(torn) // 2])
    results = tmp_path / "results.jsonl"
    args = [
        "compact",
        "--manifest",
        str(m),
        "--keep",
        "0.5",
        "-T",
        "0",
        "--fit-steps",
        "0",
        "--skip-existing",
    ]
    assert main([*args, "--results", str(results), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["skipped"] == 2 and doc["failed"] == 0
    lines = [json.loads(ln) for ln in results.read_text().splitlines()]
    assert {ln["row"]: ln["status"] for ln in lines} == {
        2: "skipped", 3: "skipped", 4: "ok", 5: "ok"
    }  # fmt: skip
    assert (
        lines[2]["report"]["gaussians_after"] == len(read_gaussians(scenes[0] / "dense.ply")) // 2
    )
    for k in range(4):
        got = (tmp_path / "out" / f"r{k}.ply").read_bytes()
        assert got == (tmp_path / "full" / f"r{k}.ply").read_bytes()


def test_output_complete_reads_the_header_and_the_size(scenes, tmp_path):
    rows = read_manifest(write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 1))
    row = rows[0]
    assert not output_complete(row, T0)  # no output yet
    list(compact_many(rows, T0))
    out = Path(row["output"])
    good = out.read_bytes()
    assert output_complete(row, T0)
    assert not output_complete(row, replace(T0, reduce=ReduceOptions(keep=0.25)))  # another count
    assert output_complete(row, replace(T0, reduce=ReduceOptions(count=len(read_gaussians(out)))))
    out.write_bytes(good + b"\0")  # padded
    assert not output_complete(row, T0)
    out.write_bytes(good[:-1])  # one byte short
    assert not output_complete(row, T0)
    out.write_bytes(b"ply\nformat binary_little_endian 1.0\n")  # header cut off
    assert not output_complete(row, T0)


def test_cli_workers_writes_results_and_exits_1_on_a_failed_row(scenes, tmp_path, capsys):
    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 3)
    text = m.read_text().replace(f"{scenes[1]}/dense.ply", f"{scenes[1]}/nope.ply")
    m.write_text(text)
    results = tmp_path / "r.jsonl"
    args = [
        "compact",
        "--manifest",
        str(m),
        "--keep",
        "0.5",
        "-T",
        "0",
        "--fit-steps",
        "0",
        "--workers",
        "2",
    ]
    assert main([*args, "--results", str(results)]) == 1
    err = capsys.readouterr().err
    assert f"row 3: {scenes[1]}/nope.ply: no such file" in err
    assert "2 of 3 scenes compacted" in err
    lines = [json.loads(ln) for ln in results.read_text().splitlines()]
    assert sorted((ln["row"], ln["status"]) for ln in lines) == [(2, "ok"), (3, "failed"),
                                                                 (4, "ok")]  # fmt: skip
    assert all(ln["worker"].startswith("tcp://") for ln in lines)
    ok = [ln for ln in lines if ln["status"] == "ok"]
    for ln in ok:
        n_in = len(read_gaussians(ln["input"]))
        assert ln["seconds"] > 0 and len(read_gaussians(ln["output"])) == n_in // 2
    assert "no such file" in next(ln["error"] for ln in lines if ln["status"] == "failed")


def test_cluster_options_without_dask_say_how_to_install(tmp_path, capsys, monkeypatch, scenes):
    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 1)
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    for opt in (["--workers", "2"], ["--scheduler", "tcp://127.0.0.1:1"]):
        assert main(["compact", "--manifest", str(m), "--keep", "0.5", *opt]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and 'pip install "phgs[dask]"' in err
    assert not (tmp_path / "out" / "r0.ply").exists()


@pytest.mark.parametrize(
    "option",
    [["--workers", "2"], ["--scheduler", "tcp://127.0.0.1:1"], ["--skip-existing"],
     ["--results", "r.jsonl"]],
)  # fmt: skip
def test_batch_options_need_a_manifest(scenes, capsys, tmp_path, option):
    s = scenes[0]
    out = tmp_path / "o.ply"
    args = ["compact", str(s / "dense.ply"), "-i", str(s / "source.png"), "--keep", "0.5"]
    for argv in ([*args, *option, "-o", str(out)], ["compact", *option, *args[1:], "-o", str(out)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err == f"phgs: {option[0]} needs --manifest: it applies to a batch of scenes\n"
    assert not out.exists()


def test_refiner_is_loaded_once_per_worker(scenes, client, tmp_path):
    def count_loads():
        import phgs_cli.refine.weights as w

        if not hasattr(w, "_real_load"):
            w._real_load = w.load_refiner
            w.calls = 0

            def counting(*a, **k):
                w.calls += 1
                return w._real_load(*a, **k)

            w.load_refiner = counting
        return w.calls

    def restore():
        import phgs_cli.refine.weights as w

        w.load_refiner = w._real_load
        del w._real_load
        return w.calls

    assert set(client.run(count_loads).values()) == {0}
    rows = read_manifest(write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 4))
    opts = replace(T0, refiner=RefinerOptions(steps=1))
    got = list(compact_many(rows, opts, client))
    assert {r.status for r in got} == {"ok"} and {r.report["refine_steps"] for r in got} == {1}
    # The plugin loaded the refiner once on each worker as it registered; no row did again.
    assert set(client.run(restore).values()) == {1}


def test_a_sequential_batch_does_not_import_dask(scenes, tmp_path):
    import subprocess

    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 2)
    argv = [
        "compact",
        "--manifest",
        str(m),
        "--keep",
        "0.5",
        "-T",
        "0",
        "--fit-steps",
        "0",
        "-q",
        "--skip-existing",
    ]
    code = (
        "import sys\nfrom phgs_cli.cli import main\n"
        f"assert main({argv!r}) == 0\n"
        "assert not {'dask', 'distributed'} & set(sys.modules), 'Dask was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    assert len(list((tmp_path / "out").glob("r*.ply"))) == 2


def on_terminal(args: list[str]) -> tuple[int, str]:
    """Run ``python -m phgs_cli ARGS`` with stderr on a pseudo-terminal; its code and stderr."""
    import subprocess

    master, slave = os.openpty()
    root = Path(__file__).resolve().parent.parent
    cmd = [sys.executable, "-m", "phgs_cli", *args]
    env = {**os.environ, "COLUMNS": "100"}
    proc = subprocess.Popen(cmd, cwd=root, stderr=slave, stdout=subprocess.DEVNULL, env=env)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(), b"".join(chunks).decode(errors="replace")


def test_progress_bars_draw_on_a_terminal(scenes, tmp_path):
    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", 2)
    code, text = on_terminal(
        ["compact", "--manifest", str(m), "--keep", "0.5", "-T", "0", "--fit-steps", "0"]
    )
    assert code == 0, text
    assert "2/2" in text and "0 failed" in text and "ETA" in text
    assert "2 of 2 scenes compacted" in text
    s = scenes[0]
    one = ["compact", s / "dense.ply", "-i", s / "source.png", "-c", s / "camera.json",
           "--keep", "0.5", "-T", "0", "--fit-steps", "0", "-o", tmp_path / "one.ply"]  # fmt: skip
    one = [str(a) for a in one]
    code, text = on_terminal(one)
    assert code == 0, text
    # The bar (its stage names may come and go between refreshes), then the report table.
    assert "\u2501" in text and "Gaussians" in text and (tmp_path / "one.ply").exists()


def test_the_largest_inputs_start_first(scenes, client, tmp_path):
    from phgs_cli.synth.generate import generate_scene

    big = tmp_path / "big"
    generate_scene(big, 7, size=(64, 96), n_targets=1, fit_steps=0)
    m = write_manifest(tmp_path / "m.csv", [scenes[0], scenes[1], big, big], tmp_path / "out", 4)
    got = list(compact_many(read_manifest(m), T0, client))
    assert {r.status for r in got} == {"ok"}
    by_start = sorted(got, key=lambda r: r.started)
    # Two workers take the two largest rows (manifest rows 4 and 5) before the small ones.
    assert {r.row["row"] for r in by_start[:2]} == {4, 5}
    assert os.path.getsize(big / "dense.ply") > os.path.getsize(scenes[0] / "dense.ply")


@pytest.mark.slow
def test_a_batch_killed_outright_resumes_with_only_the_rest(scenes, tmp_path):
    """SIGKILL a sequential batch once some rows are in its results file; the rerun with
    --skip-existing runs exactly the rows not finished, and every output is a full run's."""
    import signal
    import subprocess
    import time

    n = 12
    full = write_manifest(tmp_path / "full.csv", scenes, tmp_path / "full", n)
    assert (
        main(
            [
                "compact",
                "--manifest",
                str(full),
                "--keep",
                "0.5",
                "-T",
                "0",
                "--fit-steps",
                "0",
                "-q",
            ]
        )
        == 0
    )
    m = write_manifest(tmp_path / "m.csv", scenes, tmp_path / "out", n)
    results = tmp_path / "r.jsonl"
    args = ["compact", "--manifest", str(m), "--keep", "0.5", "-T", "0", "--fit-steps", "0", "-q",
            "--skip-existing",
            "--results", str(results)]  # fmt: skip
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "phgs_cli", *args], cwd=root)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 3:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_first = {json.loads(ln)["row"] for ln in results.read_text().splitlines()}
    assert 3 <= len(done_first) < n, "the batch ended before it could be killed"
    assert main(args) == 0
    lines = [json.loads(ln) for ln in results.read_text().splitlines()]
    second = {ln["row"]: ln["status"] for ln in lines[len(done_first) :]}
    skipped = {r for r, st in second.items() if st == "skipped"}
    redone = {r for r, st in second.items() if st == "ok"}
    # The killed row may have renamed its output into place before its results line.
    assert done_first <= skipped and len(skipped - done_first) <= 1
    assert skipped | redone == set(range(2, n + 2)) and not skipped & redone
    for k in range(n):
        got = (tmp_path / "out" / f"r{k}.ply").read_bytes()
        assert got == (tmp_path / "full" / f"r{k}.ply").read_bytes()
