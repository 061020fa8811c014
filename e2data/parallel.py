"""Sharded conversion on Dask distributed: each task converts shard i/n into its own segments.

Workers share nothing but the store path: every shard writes its own segments and commits them on its
own (no locks), so the same mechanism runs on local processes (``workers=N``) or on a cluster
(``scheduler='tcp://host:8786'``, with the store on a shared file system or object store).
"""

from __future__ import annotations

import uuid

from .errors import E2DataError
from .pipeline import ConversionReport, run_shard_by_name


def run_distributed(source: str, options: dict, out: str, *, workers: int = 2, scheduler: str | None = None,
                    shards: int | None = None, **kwargs) -> ConversionReport:
    """Convert with ``shards`` tasks (default: one per worker) on a Dask cluster; returns the merged report."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise E2DataError("parallel conversion needs Dask distributed: pip install 'e2data[scale]'") from None
    from .converters import make_converter
    from .store.layout import create_or_open

    make_converter(source, **options)  # fail fast on bad options, before starting a cluster
    create_or_open(out)  # create the store once, so shards only add segments
    cluster = None
    if scheduler:
        client = Client(scheduler)
        n = shards or max(1, len(client.scheduler_info().get("workers", {})))
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        n = shards or workers
    try:
        session = uuid.uuid4().hex[:16]  # one run: the store orders all shards' episodes by their input position
        futures = [client.submit(run_shard_by_name, source, options, out, shard=(i, n), pure=False, session=session, **kwargs)
                   for i in range(n)]
        report = ConversionReport()
        for fut in as_completed(futures):
            report.merge(fut.result())
        return report
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
