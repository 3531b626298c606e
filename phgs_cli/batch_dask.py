"""Deprecated path, kept for one release: use phgs_cli.batch.cluster."""

from phgs_cli.batch.cluster import (
    DASK_MISSING,
    WarmWorker,
    connect,
    import_dask,
    local_client,
    run_on_dask,
    usable_cores,
    warm_up,
)

__all__ = [
    "DASK_MISSING",
    "WarmWorker",
    "connect",
    "import_dask",
    "local_client",
    "run_on_dask",
    "usable_cores",
    "warm_up",
]
