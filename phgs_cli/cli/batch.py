"""``phgs compact --manifest``: many scenes, here, on a local Dask cluster, or on a remote one."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

from phgs_cli.cli.console import err, finite_json, json_default, print_json, stderr_console
from phgs_cli.errors import OutputError, UsageError


def run_manifest(
    manifest: Path,
    opts,
    *,
    workers: int | None,
    scheduler: str | None,
    skip_existing: bool,
    results: Path | None,
    force: bool,
    quiet: bool,
    json_out: bool,
    report: Path | None = None,
) -> tuple[dict, int]:
    """Run every row of ``manifest``; return the summary document and the exit code.

    Rows run in this process unless ``workers`` (a LocalCluster) or ``scheduler`` (an
    existing Dask cluster) is given. Each finished row is appended to ``results`` at once.

    Raises:
        PhgsError: a bad manifest, results path or options, or Dask missing for a cluster.
    """
    from phgs_cli.batch import compact_many
    from phgs_cli.io.manifest import check_manifest_report, mark_conflicts, read_manifest

    if workers is not None and scheduler is not None:
        raise UsageError("give --workers N or --scheduler ADDRESS, not both")
    rows = read_manifest(manifest)
    if report is not None:
        check_manifest_report(manifest, rows, report, force)
    mark_conflicts(rows)
    if results is not None and not results.parent.is_dir():
        raise OutputError(f"results folder {str(results.parent)!r} does not exist", results)
    with contextlib.ExitStack() as stack:
        client = None
        if workers is not None:
            from phgs_cli.batch.cluster import local_client

            client = stack.enter_context(local_client(workers, log_level="error"))
        elif scheduler is not None:
            import logging

            from phgs_cli.batch.cluster import connect

            logging.getLogger("distributed").setLevel(logging.ERROR)  # rows report failures
            client = stack.enter_context(connect(scheduler))
        log = stack.enter_context(open(results, "a")) if results is not None else None
        bar = stack.enter_context(_progress(not (quiet or json_out), len(rows)))
        done: list = []
        for res in compact_many(rows, opts, client, force=force, skip_existing=skip_existing):
            done.append(res)
            if log is not None:
                log.write(json.dumps(finite_json(res.to_json()), default=json_default) + "\n")
                log.flush()
            bar(res.status)
            _say(res, manifest, quiet, json_out)
    done.sort(key=lambda r: r.row["row"])
    failed = sum(r.status == "failed" for r in done)
    skipped = sum(r.status == "skipped" for r in done)
    doc = {
        "manifest": str(manifest),
        "scenes": len(rows),
        "failed": failed,
        "skipped": skipped,
        "results": [_summary(r) for r in done],
    }
    if json_out:
        print_json(doc)
    elif not quiet:
        tail = f", {skipped} skipped (complete already)" if skipped else ""
        err.print(f"{len(rows) - failed - skipped} of {len(rows)} scenes compacted{tail}")
    return doc, 1 if failed else 0


def _summary(res) -> dict:
    row = res.row["row"]
    if res.status == "ok":
        return {"row": row, "ok": True, **res.report}
    if res.status == "skipped":
        return {
            "row": row,
            "ok": True,
            "skipped": True,
            "ply": res.row["ply"],
            "output": res.output,
        }
    return {"row": row, "ok": False, "ply": res.row.get("ply"), "error": res.error}


def _say(res, manifest: Path, quiet: bool, json_out: bool) -> None:
    if res.status == "failed":
        if not json_out:
            err.print(
                f"phgs: {manifest}: row {res.row['row']}: {res.error}", markup=False, soft_wrap=True
            )
    elif not (quiet or json_out):
        if res.status == "skipped":
            err.print(
                f"{res.row['ply']} -> {res.output}: complete already, skipped",
                markup=False,
                soft_wrap=True,
            )
        else:
            rep = res.report
            err.print(
                f"{rep['input']} -> {rep['output']}: {rep['gaussians_before']:,} -> "
                f"{rep['gaussians_after']:,} Gaussians",
                markup=False,
                soft_wrap=True,
            )


@contextlib.contextmanager
def _progress(enabled: bool, total: int):
    """One bar for the batch on stderr: rows done, failed, elapsed and time left.

    Yields ``advance(status)``; a no-op for ``--quiet``/``--json`` or a stderr that is not a
    terminal (logs get the per-row lines only).
    """
    if not enabled or not err.is_terminal:
        yield lambda _status: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("[bold]compact"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[failed]} failed"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=stderr_console(),
        transient=True,
    ) as progress:
        task = progress.add_task("rows", total=total, failed=0)
        n_failed = [0]

        def advance(status: str) -> None:
            n_failed[0] += status == "failed"
            progress.update(task, advance=1, failed=n_failed[0])

        yield advance
