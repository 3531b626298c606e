"""The Dask side of :func:`phgs_cli.batch.compact_many`: tasks, worker warm-up, clusters.

Imported only when a batch runs on a client, so the core install never needs Dask.
"""

from __future__ import annotations

import contextlib
import os
import time
import traceback
from collections.abc import Iterator
from pathlib import Path

from phgs_cli.batch.rows import RowResult, input_size, run_row
from phgs_cli.errors import OutputError, PhgsError, UsageError
from phgs_cli.io.manifest import row_output
from phgs_cli.pipeline import CompactOptions

DASK_MISSING = 'this needs Dask: pip install "phgs[dask]"'


def run_on_dask(todo, options, client, retries, before_row) -> Iterator[RowResult]:
    """:func:`~phgs_cli.batch.compact_many` on a client: one task a row, largest first.

    Args:
        todo: each row with whether it may overwrite its output.

    Yields:
        Results in the order rows finish; refused rows first.
    """
    from distributed import as_completed

    client.register_plugin(WarmWorker(options), name="phgs-warm-worker")
    rows, refused = _claim_outputs(todo)
    yield from refused
    order = sorted(rows, key=input_size, reverse=True)
    futures = {}
    for rank, row in enumerate(order):
        fut = client.submit(
            run_row,
            row,
            options,
            True,  # _claim_outputs checked them; a rerun must overwrite its own output
            before_row,
            key=f"phgs-row-{row['row']}-{os.getpid()}-{time.monotonic_ns()}",
            retries=retries,
            priority=len(order) - rank,  # Dask runs higher priorities first
            pure=False,
        )
        futures[fut] = row
    for fut in as_completed(list(futures)):
        row = futures.pop(fut)
        if fut.status == "finished":
            yield fut.result()
        else:
            yield RowResult(row, row_output(row), "failed", error=_task_error(fut, retries))
        fut.release()


def _claim_outputs(todo: list[tuple[dict, bool]]) -> tuple[list[dict], list[RowResult]]:
    """Check every output here, before any task runs, and let tasks overwrite them.

    Dask may run a finished row again (its worker died before the result was fetched), and
    that run must not fail on the output its first run wrote. So the refusals a task would
    make (the output exists, is the input, has no folder) are made here, once, and two rows
    writing one file are refused too: which would win depends on the order they finish.

    Args:
        todo: each row with whether it may overwrite its output.

    Returns:
        The rows to run and the failed results of those refused.
    """
    from phgs_cli.pipeline import check_output

    claimed: dict[str, int] = {}
    run, refused = [], []
    for row, overwrite in todo:
        out = row_output(row)
        try:
            check_output(row["ply"], out, overwrite)
            key = os.path.realpath(out)
            if key in claimed:
                raise OutputError(f"row {claimed[key]} writes this output too", out)
            claimed[key] = row["row"]
        except PhgsError as exc:
            refused.append(RowResult(row, out, "failed", error=str(exc)))
        else:
            run.append(row)
    return run, refused


def _task_error(fut, retries: int) -> str:
    exc = fut.exception()
    try:
        from distributed import KilledWorker
    except ImportError:  # pragma: no cover - dask is there when a client is
        KilledWorker = ()  # noqa: N806
    if isinstance(exc, KilledWorker):
        return (
            f"the worker running this row died {retries + 1} times (out of memory, or killed); "
            "the row was not finished"
        )
    where = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    at = f" at {Path(where[0].filename).name}:{where[0].lineno}" if where else ""
    return f"{type(exc).__name__}: {exc}{at} (after {retries + 1} tries)"


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # the core install: no Dask, no plugin base class needed
    _WorkerPlugin = object


class WarmWorker(_WorkerPlugin):
    """Loads what every row needs once when a worker starts: numba's kernels, and torch and
    the refiner when the options refine. They stay in the worker process for all its rows.

    Thread counts come from the worker's environment (``OMP_NUM_THREADS`` for torch,
    ``NUMBA_NUM_THREADS``), read when the process starts: :func:`local_client` sets them.
    """

    def __init__(self, options: CompactOptions):
        self.options = options

    def setup(self, worker=None) -> None:
        warm_up(self.options)


def warm_up(options: CompactOptions) -> None:
    """Import the kernels (and, when ``options`` may refine, torch and the refiner), so that
    the first row on a worker pays no more than the rest."""
    import phgs_cli.reduce.merge  # noqa: F401 - numba kernels and the k-d tree of the merge
    import phgs_cli.reduce.scores  # noqa: F401

    if options.refiner.steps == 0 and not options.refiner.check:
        from phgs_cli.memory import return_freed_memory

        return_freed_memory()  # as `phgs compact -T 0` does: peak memory is the figure there
        return
    import phgs_cli.raster  # noqa: F401
    import phgs_cli.refine.refine  # noqa: F401 - torch

    if options.refiner.steps != 0:
        from phgs_cli.refine.weights import WeightsError, load_refiner_shared

        with contextlib.suppress(WeightsError):  # each row reports it on its own line
            load_refiner_shared(options.refiner.weights, options.reduce.method)


def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


@contextlib.contextmanager
def local_client(n_workers: int, retries: int = 1, log_level: str | None = None):
    """A Dask client on a LocalCluster of ``n_workers`` processes on this machine.

    Each worker runs one row at a time with ``cores // n_workers`` (at least 1) threads for
    numba, torch and OpenMP, so the workers together do not oversubscribe the cores.

    Args:
        n_workers: worker processes.
        retries: how often a row may lose its worker and be run again.
        log_level: Dask's log level here and in the workers (``"error"``: the CLI's, whose
            rows report their own failures); None keeps Dask's configuration.

    Raises:
        UsageError: ``n_workers`` below 1, or Dask is not installed.
    """
    if n_workers < 1:
        raise UsageError(f"--workers must be at least 1, got {n_workers}")
    dask, distributed = import_dask()
    threads = max(1, usable_cores() // n_workers)
    names = ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
    env = {k: str(threads) for k in names}
    if log_level is not None:
        import logging

        logging.getLogger("distributed").setLevel(log_level.upper())
        env["DASK_LOGGING__DISTRIBUTED"] = log_level
    # Saturation 1.0: a worker holds only the row it runs, so one that dies takes no queued
    # row down with it (each death counts against every row on the worker).
    config = {
        "distributed.scheduler.allowed-failures": retries,
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with dask.config.set(config):
        cluster = distributed.LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,  # one row at a time: a row is the unit of memory
            processes=True,
            dashboard_address=":0",  # a free port: 8787 may be taken by another cluster
            env=env,
        )
        try:
            with distributed.Client(cluster) as client:
                yield client
        finally:
            cluster.close()


def connect(address: str):
    """A Dask client for the scheduler at ``address`` (``tcp://HOST:8786``).

    Raises:
        UsageError: Dask is not installed.
        PhgsError: no scheduler answers there.
    """
    _, distributed = import_dask()
    try:
        return distributed.Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise PhgsError(f"no Dask scheduler answers at {address}: {exc}") from None


def import_dask():
    """``(dask, distributed)``, or one line saying how to install them.

    Raises:
        UsageError: Dask is not installed.
    """
    try:
        import dask
        import distributed
    except ImportError:
        raise UsageError(DASK_MISSING) from None
    return dask, distributed
