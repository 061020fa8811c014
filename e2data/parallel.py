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

A worker process that has imported tensorflow took 1.7-2.4 s to exit at a load average of 4 (after its atexit
handlers: the interpreter's last garbage collection walking ~400,000 objects of tensorflow's modules), so Dask's
nanny gave up after 4 s, killed it and logged a warning for each worker. After its first shard a worker collects
once (~0.2 CPU-s) and moves what is left to the collector's permanent generation (``gc.freeze``): exit 0.25 s.
The local cluster's workers run without Dask's sampling profiler (``distributed.worker.profile``), which cost a
busy worker about 0.025 CPU-s per second, on the cores the conversion runs on.

On a local cluster of one worker per core (``--workers`` equal to the cores this process may use, 2 or more), each
worker runs on a core of its own (``_pin_to_core``: worker ``i`` on core ``i``, all its threads). Unpinned, the
kernel put a thread that a worker's other thread woke (tf.data's runner thread, a lock's holder) on the CPU of the
other worker, already busy, and left its own CPU idle until it balanced them: profiled with ``perf record -e
sched:sched_switch`` (64 episodes x 360 steps, 2 workers, idle cores), a core was idle for 0.6-0.9 of the 8-9.6
CPU-s of each 2-worker run with both workers runnable, and the tasks ran on 0.87 of their wall; pinned, idle
0.06-0.35 CPU-s and 0.92-0.95; ``benchmarks/bench_scale.py``'s 2 workers against its 1-worker cluster, in the same
runs: 1.79x and 1.89x pinned, 1.50x and 1.61x unpinned (docs/scaling.md). With fewer workers than cores nothing is
pinned (the kernel may move a worker to a free core, and two conversions side by side would share the first
cores). Dask's own monitors (the system monitor of every
server, the nanny's memory monitor) run every second instead of every 100-500 ms on a local cluster: idle, the
client process (scheduler, nannies) spent 48 ms per second and each worker 20 at Dask's defaults, 29 and 13 with
that (cores the conversion runs on).

The client imports no converter: each worker builds it first (``_check_options``), which is where a bad option
fails (one line, before the store is created) and where the source's libraries load anyway. A task returns such a
user error instead of raising it, since Dask's worker logs a raised exception with its traceback. Every shard
logs a Dask event per episode under the run's topic, and ``run_distributed(progress=...)`` draws them.

Every task returns its timing beside its report (``run_distributed(timeline=[])`` collects them): the worker, the
wall-clock start, the end of its first episode and its end, its process CPU seconds and episodes, the cores its
threads may run on; the client adds
when it submitted. ``benchmarks/bench_scale.py`` prints each worker's busy fraction, set-up and tail from them.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import sys
import time
import uuid

from .converters import make_converter
from .errors import E2DataError
from .pipeline import ConversionReport, run_conversion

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


ONE_CORE = {
    "E2DATA_THREADS": "1",
    "TF_NUM_INTRAOP_THREADS": "1",
    "TF_NUM_INTEROP_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}


def _one_core() -> None:
    """Keep this worker process on one core (see the module docstring). Tensorflow, OpenMP and OpenCV read their
    variables when they start, so a worker that already started them keeps what it had; OpenCV is also told."""
    for name, value in ONE_CORE.items():
        os.environ.setdefault(name, value)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(int(os.environ["OPENCV_FOR_THREADS_NUM"]))


PIN_CONFIG = "e2data.pin-cores"  # set by local_cluster in its workers' Dask config: pin worker i to core i
_pinned = False  # this process runs on one core (_pin_to_core)


def pins_workers(workers: int) -> bool:
    """Whether a local cluster of ``workers`` pins each to a core: one worker per core this process may use, 2 or
    more (Linux)."""
    return hasattr(os, "sched_getaffinity") and 2 <= workers == len(os.sched_getaffinity(0))


def _pin_to_core() -> None:
    """On a local cluster of one worker per core (``local_cluster`` sets ``e2data.pin-cores`` in its workers' Dask
    config), worker ``i`` (its Dask name) moves itself and every thread it has to core ``i`` of those it may use;
    threads it starts later inherit that. Linux only; at a process's first task (module docstring)."""
    global _pinned
    import dask

    if _pinned or not dask.config.get(PIN_CONFIG, False) or not hasattr(os, "sched_setaffinity"):
        return
    from distributed import get_worker

    try:
        name = get_worker().name
    except ValueError:  # not inside a task (Client.run): the worker's next task pins it
        return
    _pinned = True
    if not isinstance(name, int):  # not one of a LocalCluster's workers
        return
    cores = sorted(os.sched_getaffinity(0))
    core = {cores[name % len(cores)]}
    _each_thread(lambda tid: os.sched_setaffinity(tid, core))


def _each_thread(call) -> list:
    """``call(tid)`` for every thread of this process (Linux), skipping threads that end meanwhile."""
    results = []
    for tid in os.listdir("/proc/self/task"):
        try:
            results.append(call(int(tid)))
        except OSError:  # a thread that ended meanwhile
            pass
    return results


def _process_cores() -> list[int]:
    """The cores any thread of this process may run on (Linux; empty elsewhere)."""
    if not hasattr(os, "sched_getaffinity"):
        return []
    return sorted(set().union(*_each_thread(os.sched_getaffinity)))


_frozen = False  # this process has moved its modules' objects out of the collector's reach (module docstring)


_checked: dict = {}  # the converter this process's last _check_options built, for its run's shard to use


def _check_options(source: str, options: dict, session: str) -> str | None:
    """A Dask task: build the converter in a worker (which imports the source's libraries there) and keep it for
    the run's shard on this worker; returns the one-line error of bad options (returned, not raised: Dask's worker
    would log a raised one with its traceback), or None."""
    _one_core()
    _checked.clear()
    try:
        _checked[(session, source, repr(options))] = make_converter(source, **options)
    except E2DataError as exc:
        return str(exc)
    return None


def _converter(source: str, options: dict, session: str | None):
    """The converter ``_check_options`` built here for this run (once: a later shard builds its own), or a new one."""
    return _checked.pop((session, source, repr(options)), None) or make_converter(source, **options)


def _convert_shard(
    source: str, options: dict, out: str, *, progress_topic: str | None = None, **kwargs
) -> tuple[ConversionReport | None, dict]:
    """One Dask task: convert a shard in this worker process; returns its report and its timing (wall-clock
    ``start``, ``first`` (its first episode done, None without one) and ``end`` in seconds since the epoch, ``cpu``
    seconds of this process, ``episodes``, ``pid``, ``cores``); a user error that stops the shard (``--strict``)
    comes back as the timing's ``error`` and no report, as in ``_check_options``. With a ``progress_topic`` it logs
    a Dask event there at its start and after every episode: ``[shard index, episodes done since the last, the
    shard's total or None, description]``."""
    global _frozen
    start, cpu = time.time(), time.process_time()
    _tune_allocator()
    _one_core()
    _pin_to_core()
    timing = {"pid": os.getpid(), "start": start, "first": None, "episodes": 0}
    index = kwargs.get("shard", (0, 1))[0]
    worker = None
    if progress_topic:
        from distributed import get_worker

        worker = get_worker()

    def progress(advance, description, total=None):
        if advance:
            timing["episodes"] += advance
            timing["first"] = timing["first"] or time.time()
        if worker is not None:
            worker.log_event(progress_topic, [index, advance, total, description])

    try:
        converter = _converter(source, options, kwargs.get("session"))
        report = run_conversion(converter, out, progress=progress, **kwargs)
    except E2DataError as exc:
        report, timing["error"] = None, str(exc)
    timing.update(end=time.time(), cpu=time.process_time() - cpu, cores=_process_cores())
    if not _frozen:
        gc.collect()
        gc.freeze()
        _frozen = True
    return report, timing


def _silence_dask_logs() -> None:
    logging.getLogger("distributed").setLevel(logging.CRITICAL)


def silence_workers(client) -> None:
    """Before closing a local cluster: keep what its workers log while the scheduler goes away (a heartbeat that
    finds it gone is an error with a traceback) off the terminal; the results are in by then."""
    try:
        client.run(_silence_dask_logs)
    except Exception:  # a worker already gone: nothing to silence there
        pass


def _progress_handler(progress, shards: int):
    """The client's handler of the shards' progress events (``_convert_shard``): one ``progress`` call per event,
    the total summed over the shards (a shard that runs again after its worker died reports its remaining part,
    on top of what it had done)."""
    done, totals = [0] * shards, [None] * shards

    def handle(event):
        index, advance, total, description = event[1]
        if total is not None:
            totals[index] = done[index] + total
        done[index] += advance
        known = [t for t in totals if t is not None]
        progress(advance, description, sum(known) if len(known) == shards else None)

    return handle


def local_cluster(workers: int, pin: bool = True):
    """A quiet Dask ``LocalCluster`` of ``workers`` processes of one thread, without Dask's sampling profiler and
    with Dask's monitors every second; with one worker per core (2 or more), each on a core of its own unless
    ``pin`` is false (module docstring).

    Dask logs its start and shutdown at INFO (~40 lines a run). It silences that with its own handler, which it
    installs only when the root logger has none when ``distributed`` is imported; tensorflow-datasets (absl) adds
    one, so in a process that opened a TFDS dataset first every line reached the terminal. Here Dask's loggers keep
    their warnings only, in this process and in the workers. The scheduler's HTTP server takes a free port (not
    8787, with a warning when that is taken).
    """
    import dask
    from dask.distributed import LocalCluster

    logging.getLogger("distributed").setLevel(logging.WARNING)
    # the workers: their environment at spawn (read when they import distributed) and their config (from the nannies)
    with dask.config.set(
        {
            "distributed.nanny.pre-spawn-environ.DASK_LOGGING__DISTRIBUTED": "warning",
            "distributed.admin.system-monitor.interval": "1s",
            "distributed.worker.memory.monitor-interval": "1s",
            PIN_CONFIG: pin and pins_workers(workers),
            "distributed.worker.profile.enabled": False,
        }
    ):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        )


def run_distributed(
    source: str,
    options: dict,
    out: str,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    shards: int | None = None,
    timeline: list | None = None,
    progress=None,
    **kwargs,
) -> ConversionReport:
    """Convert with ``shards`` tasks (default: one per worker) on a Dask cluster; returns the merged report.

    Every worker first builds the converter (``_check_options``: bad options fail there, in one line, before the
    store is created; the client itself never imports the source's libraries, so it needs only ``e2data[scale]``
    on a cluster, and a local run does not import TensorFlow three times over on the same cores). ``progress``
    (``progress(advance, description, total=None)``, as ``run_conversion``'s) follows every shard's episodes
    through Dask events. ``timeline``, when given, receives each task's timing (``_convert_shard``) with
    ``submitted``, when the client submitted it (seconds since the epoch)."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise E2DataError("parallel conversion needs Dask distributed: pip install 'e2data[scale]'") from None
    from .store.layout import create_or_open

    cluster = None
    if scheduler:
        client = Client(scheduler)
        n = shards or max(1, len(client.scheduler_info().get("workers", {})))
    else:
        cluster = local_cluster(workers)
        client = Client(cluster)
        n = shards or workers
    session = uuid.uuid4().hex[:16]  # one run: the store orders all shards' episodes by their input position
    topic, subscribed = f"e2data-progress-{session}" if progress else None, False
    try:
        checks = [
            client.submit(
                _check_options, source, options, session, workers=[address], allow_other_workers=True, pure=False
            )
            for address in client.scheduler_info().get("workers", {})
        ]
        for error in client.gather(checks):
            if error:
                raise E2DataError(error)
        create_or_open(out)  # create the store once, so shards only add segments
        if progress:
            client.subscribe_topic(topic, _progress_handler(progress, n))
            subscribed = True
        submitted = time.time()
        futures = [
            client.submit(
                _convert_shard,
                source,
                options,
                out,
                shard=(i, n),
                pure=False,
                session=session,
                progress_topic=topic,
                **kwargs,
            )
            for i in range(n)
        ]
        report = ConversionReport()
        for fut in as_completed(futures):
            shard_report, timing = fut.result()
            if timing.get("error"):
                raise E2DataError(timing["error"])
            report.merge(shard_report)
            if timeline is not None:
                timeline.append({**timing, "submitted": submitted})
        return report
    finally:
        if subscribed:
            client.unsubscribe_topic(topic)
        if cluster is not None:
            silence_workers(client)
        client.close()
        if cluster is not None:
            cluster.close()
