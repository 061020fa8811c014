"""Sharded conversion on Dask distributed: each task converts shard i/n into its own segments.

Workers share nothing but the store path: every shard writes its own segments and commits them on its
own (no locks), so the same mechanism runs on local processes (``workers=N``) or on a cluster
(``scheduler='tcp://host:8786'``, with the store on a shared file system or object store).

Dask's nanny starts every worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (``distributed.nanny.pre-spawn-environ``).
Setting any glibc malloc tunable switches off glibc's dynamic mmap threshold, so every allocation of 128 KiB or
more (decoded images, a step's parsed tensors, encoded chunks) became its own ``mmap`` + ``munmap`` with fresh
zeroed pages. Measured on the DROID fixture of ``benchmarks/bench_scale.py`` (16 episodes x 120 steps, 3 cameras,
same process, interleaved runs): 4.7-5.0 CPU-s with that variable against 2.6-3.5 without, and 2.9-3.1 with it
once the worker raises the thresholds again (``_tune_allocator``), so each shard does that before converting.

A Dask worker is one core (``threads_per_worker=1``, one worker per core on a cluster), but a conversion process
left to itself is not: tensorflow's tf.data parses records on an autotuned thread pool with prefetching, and
OpenCV/OpenMP size their pools to the machine. Measured on that fixture (one shard of 16 episodes x 360 steps,
per-thread CPU sampled from ``/proc/self/task``, when the writer still stored chunk files from 4 threads): 1.3
CPU-s in the main thread, 1.3 in tensorflow's 5 threads and 0.5 in the chunk writers and zarr's I/O thread, so one
worker used about 1.6 cores and a second worker on 2 cores had little left to use. ``_one_core`` caps every pool
to one thread before the shard runs (``E2DATA_THREADS=1``, read by the RLDS reader: no parallel map, no prefetch;
tensorflow's, OpenMP's and OpenCV's own variables), which also costs less CPU for the same work (no autotuning,
no hand-offs): 2.9 instead of 3.3-3.5 CPU-s (load average 7-8).
A variable the worker's environment already sets wins, so ``E2DATA_THREADS=4 dask worker ...`` gives threads back.
A local conversion in one process keeps its threads.
"""

from __future__ import annotations

import ctypes
import os
import sys
import uuid

from .errors import E2DataError
from .pipeline import ConversionReport, run_shard_by_name


MMAP_THRESHOLD = 32 << 20  # glibc's largest dynamic mmap threshold on 64-bit (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 2 * MMAP_THRESHOLD  # what glibc's dynamic threshold would move it to


def _tune_allocator() -> None:
    """Undo the worker's fixed malloc thresholds (see the module docstring); glibc on Linux only."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc (e.g. musl): nothing to undo
        return
    m_trim_threshold, m_mmap_threshold = -1, -3  # from glibc's malloc.h
    libc.mallopt(m_mmap_threshold, MMAP_THRESHOLD)
    libc.mallopt(m_trim_threshold, TRIM_THRESHOLD)


ONE_CORE = {"E2DATA_THREADS": "1", "TF_NUM_INTRAOP_THREADS": "1", "TF_NUM_INTEROP_THREADS": "1",
            "OMP_NUM_THREADS": "1", "OPENCV_FOR_THREADS_NUM": "1"}


def _one_core() -> None:
    """Keep this worker process on one core (see the module docstring). Tensorflow, OpenMP and OpenCV read their
    variables when they start, so a worker that already started them keeps what it had; OpenCV is also told."""
    for name, value in ONE_CORE.items():
        os.environ.setdefault(name, value)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(int(os.environ["OPENCV_FOR_THREADS_NUM"]))


def _convert_shard(source: str, options: dict, out: str, **kwargs) -> ConversionReport:
    """One Dask task: convert a shard in this worker process."""
    _tune_allocator()
    _one_core()
    return run_shard_by_name(source, options, out, **kwargs)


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
        futures = [client.submit(_convert_shard, source, options, out, shard=(i, n), pure=False, session=session, **kwargs)
                   for i in range(n)]
        report = ConversionReport()
        for fut in as_completed(futures):
            report.merge(fut.result())
        return report
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
