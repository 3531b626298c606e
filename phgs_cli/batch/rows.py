"""Many scenes at once: :func:`compact_many` runs manifest rows in this process or on Dask.

Without a client the rows run one after another here, exactly as ``phgs compact --manifest``
always has. With a ``distributed.Client`` each row is one task: the largest inputs go first
so the last task to finish is a short one, each worker process keeps the compiled kernels
and the refiner between rows, and a row whose worker dies is run again a bounded number of
times. Dask is imported only by :mod:`phgs_cli.batch.cluster`, only when a client is used.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace

from phgs_cli.errors import PhgsError
from phgs_cli.io.manifest import row_output
from phgs_cli.pipeline import CompactOptions, compact_file

LOCAL = "local"  # the worker name of rows run in this process


@dataclass
class RowResult:
    """What one manifest row produced.

    ``status`` is ``"ok"`` (``report`` holds the storage report), ``"failed"`` (``error``
    holds the one-line reason) or ``"skipped"`` (a complete output was already there).
    """

    row: dict
    output: str
    status: str
    report: dict | None = None
    error: str | None = None
    seconds: float = 0.0
    worker: str = LOCAL
    started: float | None = None  # Unix time the row began, on the worker's clock
    cpu_seconds: float | None = None  # CPU time of the process (all its threads) on the row

    def to_json(self) -> dict:
        """The row's line of a ``--results`` file."""
        doc = {
            "row": self.row["row"],
            "input": self.row.get("ply"),
            "output": self.output,
            "status": self.status,
            "seconds": round(self.seconds, 3),
            "worker": self.worker,
        }
        if self.started is not None:
            doc["started"] = round(self.started, 3)
        if self.cpu_seconds is not None:
            doc["cpu_seconds"] = round(self.cpu_seconds, 3)
        if self.report is not None:
            doc["report"] = self.report
        if self.error is not None:
            doc["error"] = self.error
        return doc


def row_options(row: dict, options: CompactOptions) -> CompactOptions:
    """The options for one row: a manifest ``keep`` replaces the command line's target."""
    if row.get("keep") is None:
        return options
    target = replace(options.reduce, keep=row["keep"], count=None, max_mb=None)
    return replace(options, reduce=target)


def compact_row(row: dict, options: CompactOptions, force: bool = False) -> dict:
    """Compact one manifest row; return the storage report (what ``compact_file`` returns).

    Raises:
        PhgsError: bad input or output for this row.
    """
    return compact_file(
        row["ply"],
        row["image"],
        row_options(row, options),
        camera_path=row.get("camera"),
        output=row.get("output"),
        force=force,
    )


def compact_many(
    rows: Iterable[dict],
    options: CompactOptions,
    client=None,
    *,
    force: bool = False,
    skip_existing: bool = False,
    retries: int = 1,
    _before_row: Callable[[dict], None] | None = None,
) -> Iterator[RowResult]:
    """Compact manifest rows, yielding one :class:`RowResult` per row as each finishes.

    Args:
        rows: rows as :func:`phgs_cli.io.manifest.read_manifest` returns them (``row``, ``ply``,
            ``image``, ``camera``, ``output``, ``keep``).
        options: the options every row shares (a row's ``keep`` overrides the target).
        client: a ``distributed.Client``; None runs the rows here in manifest order.
        force: overwrite existing outputs.
        skip_existing: report a row ``"skipped"`` when its output is already a complete file
            of the expected count (:func:`phgs_cli.batch.resume.output_complete`).
        retries: with a client, how many more times a row runs after an unexpected failure
            (a crash, a worker lost). Bad input (a ``PhgsError``) fails at once: it would
            fail again. The client's scheduler decides how often a task may lose its worker
            (``distributed.scheduler.allowed-failures``;
            :func:`~phgs_cli.batch.cluster.local_client` sets it to ``retries``).
        _before_row: tests only: called on the worker with the row before it runs.

    Yields:
        One result per row: in manifest order without a client, in completion order with one.
    """
    from phgs_cli.batch.resume import output_complete

    todo = []  # (row, may overwrite its output)
    for row in rows:
        if row.get("error"):  # unreadable, or its output clashes with another row's files
            yield RowResult(row, row.get("output"), "failed", error=row["error"])
        elif not skip_existing:
            todo.append((row, force))
        elif output_complete(row, row_options(row, options)):
            yield RowResult(row, row_output(row), "skipped")
        else:
            # An output there but incomplete (a torn copy, another count) is redone.
            todo.append((row, force or os.path.isfile(row_output(row))))
    if client is None:
        for row, overwrite in todo:
            yield run_row(row, options, overwrite, _before_row)
    else:
        from phgs_cli.batch.cluster import run_on_dask

        yield from run_on_dask(todo, options, client, retries, _before_row)


def run_row(row, options, force, before_row) -> RowResult:
    """Run and time one row. Only a ``PhgsError`` becomes a failed row; anything else (a
    bug, memory, a lost file system) is raised: here as ``phgs compact`` always raised it,
    on a worker for Dask to retry."""
    worker, started = _worker_name(), time.time()
    t0, cpu0 = time.perf_counter(), time.process_time()
    if before_row is not None:
        before_row(row)
    try:
        report = compact_row(row, options, force)
        status, out, error = "ok", report["output"], None
    except PhgsError as exc:
        status, out, report, error = "failed", row_output(row), None, str(exc)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    return RowResult(row, out, status, report, error, seconds, worker, started, cpu)


def _worker_name() -> str:
    if "distributed" not in sys.modules:  # a sequential run: no Dask imported for the name
        return LOCAL
    from distributed import get_worker

    try:
        return str(get_worker().address)
    except ValueError:  # Dask is imported but this is not a worker
        return LOCAL


def input_size(row: dict) -> int:
    try:
        return os.path.getsize(row["ply"])
    except OSError:
        return 0  # a missing input fails fast on whichever worker takes it
