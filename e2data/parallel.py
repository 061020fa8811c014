"""Sharded conversion on Dask distributed: ``run_distributed`` runs shard ``i`` of ``n`` as one Dask task each.

Where it runs: a local cluster of ``workers`` single-thread processes (``local_cluster``, ``--workers N``) or any
Dask cluster (``scheduler=``: an address such as ``tcp://host:8786`` or a cluster object, ``--scheduler``), with
the store where every worker reaches it (a local directory for a local cluster; a shared file system or an
object store for a cluster of machines).

What it guarantees:

- No locks and no coordinator: the shards share nothing but the store path. Each shard writes its own segments
  and commits each episode on its own (``pipeline.run_conversion``), so a worker that dies loses only its
  uncommitted episode; Dask reruns its task on another worker, which skips the episodes already committed.
- Bad options fail once, in one line, before the store exists: every worker first builds the converter
  (``_check_options``); the client never imports a source's libraries. A user error in a worker
  (:class:`~e2data.errors.E2DataError`) comes back as a return value, not a raised exception (Dask's worker would
  log that with its traceback), and the client raises it as the same one line.
- Progress: every shard logs a Dask event per episode under the run's topic; ``progress(advance, description,
  total=None)`` is called in the client for each, with the total once every shard has reported its own.
- Every task runs in a tuned worker process (``tuned_worker``: one core per worker, the allocator, the exit); on
  a local cluster of one worker per core (2 or more, ``pins_workers``) worker ``i`` runs pinned to core ``i``.
- Profiling (:mod:`e2data.profiling`, off unless ``E2DATA_PROFILE=1`` or ``profiling.enable()`` before the
  workers start): each shard records a ``shard`` event (``worker`` = its process id, ``shard`` = its index,
  ``start``, ``first_episode`` (None without an episode) and ``end`` in seconds since the epoch, ``cpu`` = its
  process CPU seconds, ``episodes``, ``cores`` = the CPUs its threads may use) and returns what its process
  recorded since its last task; the client merges it into its own profile.

Dask configuration read here (``dask.config.set(...)``, a Dask YAML file or ``DASK_E2DATA__SHARDS=8``):

- ``e2data.shards``: tasks per run (default: one per worker). Each task pays the source's set-up once, so more
  tasks than workers only help when shards differ in length.
- ``e2data.pin-cores``: ``False`` leaves a local cluster of one worker per core unpinned (default ``True``).
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import sys
import time
import uuid
from contextlib import contextmanager

from . import profiling
from .converters import make_converter
from .errors import E2DataError
from .pipeline import ConversionReport, run_conversion

SHARDS_CONFIG = "e2data.shards"  # tasks per run (module docstring)
PIN_CONFIG = "e2data.pin-cores"  # pin a local cluster of one worker per core (module docstring)
_PINNING = "e2data.local-cluster-pins"  # local_cluster's decision, in its workers' config (_pin_to_core)

MMAP_THRESHOLD = 32 << 20  # glibc's largest dynamic mmap threshold on 64-bit (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 2 * MMAP_THRESHOLD  # what glibc's dynamic threshold would move it to

# a worker's thread pools, one thread each (tuned_worker); a variable the worker's environment sets wins
ONE_CORE = {
    "E2DATA_THREADS": "1",  # the RLDS reader: tf.data parses on the calling thread, no parallel map or prefetch
    "TF_NUM_INTRAOP_THREADS": "1",
    "TF_NUM_INTEROP_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}

# the Dask configuration of a local cluster's workers and nannies (tuned_worker says why)
QUIET_MONITORS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
}

_pinned = False  # this process has decided its core (_pin_to_core)
_frozen = False  # this process has moved its objects out of the collector's reach (tuned_worker)


@contextmanager
def tuned_worker(*, shard: bool):
    """Run a task's body (a shard, or with ``shard=False`` the option check) in a worker process tuned for one
    conversion per core; idempotent, Linux/glibc parts skipped elsewhere.

    Why each knob: Dask's nanny starts every worker with ``MALLOC_TRIM_THRESHOLD_`` set, and setting any glibc
    malloc tunable switches off glibc's dynamic mmap threshold, so every allocation of 128 KiB or more (decoded
    images, parsed tensors, encoded chunks) would be its own ``mmap`` of fresh zeroed pages: the worker sets the
    mmap and trim thresholds back to where the dynamic threshold would take them (``mallopt``). A Dask worker is
    one core (one thread, one worker per core), but tf.data's autotuned parallel map and prefetch, OpenMP and
    OpenCV size their thread pools to the machine, so one worker would keep more than one core busy and the
    workers would contend: every pool is capped to one thread (``ONE_CORE``, unless the worker's environment sets
    the variable, e.g. ``E2DATA_THREADS=4 dask worker ...``; a conversion in one process keeps its threads). On a
    local cluster of one worker per core, the kernel puts a thread that a worker's other thread wakes (tf.data's
    runner, a lock's holder) on the waker's CPU, busy with the other worker, and leaves a core idle until it
    rebalances: worker ``i`` moves itself and all its threads to core ``i`` (``sched_setaffinity``; later threads
    inherit it), and with fewer workers than cores nothing is pinned, so a worker may still move to a free core.
    A worker that imported TensorFlow spends its exit in the interpreter's last garbage collection over
    TensorFlow's module objects, longer than the nanny waits before it kills the worker with a warning: after its
    first shard the worker collects once and moves what is left out of the collector's reach (``gc.freeze``).
    Dask's sampling profiler and its monitors (every 100-500 ms by default) take CPU from the cores the
    conversion runs on: a local cluster runs without the profiler and with its monitors every second
    (``QUIET_MONITORS``, set by ``local_cluster``). docs/scaling.md has the measurements."""
    global _frozen
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6")
        except OSError:  # not glibc (e.g. musl): no fixed thresholds to undo
            libc = None
        if libc is not None:
            m_trim_threshold, m_mmap_threshold = -1, -3  # from glibc's malloc.h
            libc.mallopt(m_mmap_threshold, MMAP_THRESHOLD)
            libc.mallopt(m_trim_threshold, TRIM_THRESHOLD)
    for name, value in ONE_CORE.items():  # read by the libraries when they start: before any import of them
        os.environ.setdefault(name, value)
    if "cv2" in sys.modules:  # already started: told directly
        sys.modules["cv2"].setNumThreads(int(os.environ["OPENCV_FOR_THREADS_NUM"]))
    _pin_to_core()
    yield
    if shard and not _frozen:
        gc.collect()
        gc.freeze()
        _frozen = True


def pins_workers(workers: int) -> bool:
    """Whether a local cluster of ``workers`` pins each to a core: one worker per core this process may use, 2 or
    more (Linux), unless ``e2data.pin-cores`` is false."""
    import dask

    if not dask.config.get(PIN_CONFIG, True):
        return False
    return hasattr(os, "sched_getaffinity") and 2 <= workers == len(os.sched_getaffinity(0))


def _pin_to_core() -> None:
    """In a worker of a ``local_cluster`` that pins (``pins_workers``), worker ``i`` (its Dask name) moves itself and
    every thread it has to core ``i`` of those it may use, once, at its first task."""
    global _pinned
    import dask

    if _pinned or not dask.config.get(_PINNING, False) or not hasattr(os, "sched_setaffinity"):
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


def _take_profile() -> dict | None:
    """What this process's profile recorded since the last call (None while profiling is off), then cleared: a
    worker's tasks each return their own part, so the client merges nothing twice."""
    profile = profiling.active()
    if profile is None:
        return None
    taken = profile.snapshot()
    profile.phases.clear()
    profile.events.clear()
    return taken


_checked: dict = {}  # the converter this process's last _check_options built, for its run's shard to use


def _check_options(source: str, options: dict, session: str) -> str | None:
    """A Dask task: build the converter in a worker (which imports the source's libraries there) and keep it for
    the run's shard on this worker; returns the one-line error of bad options, or None."""
    with tuned_worker(shard=False):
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
) -> tuple[ConversionReport | None, str | None, dict | None]:
    """One Dask task: convert a shard (``kwargs`` as ``run_conversion``'s) in this worker process; returns its
    report, the one-line user error that stopped it (``--strict``; then no report) or None, and its profile
    (module docstring; None while profiling is off). With a ``progress_topic`` it logs a Dask event there at
    its start and after every episode: ``[shard index, episodes done since the last, the shard's total or None,
    description]``."""
    start, cpu = time.time(), time.process_time()
    index = kwargs.get("shard", (0, 1))[0]
    done = {"episodes": 0, "first": None}
    worker = None
    if progress_topic:
        from distributed import get_worker

        worker = get_worker()

    def progress(advance, description, total=None):
        if advance:
            done["episodes"] += advance
            done["first"] = done["first"] or time.time()
        if worker is not None:
            worker.log_event(progress_topic, [index, advance, total, description])

    report, error = None, None
    with tuned_worker(shard=True):
        try:
            converter = _converter(source, options, kwargs.get("session"))
            report = run_conversion(converter, out, progress=progress, **kwargs)
        except E2DataError as exc:
            error = str(exc)
        if profiling.active() is not None:
            profiling.event(
                "shard",
                worker=os.getpid(),
                shard=index,
                start=start,
                first_episode=done["first"],
                end=time.time(),
                cpu=time.process_time() - cpu,
                episodes=done["episodes"],
                cores=_process_cores(),
            )
    return report, error, _take_profile()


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


def _close_quietly(cluster) -> None:
    """Close a local cluster. A worker that takes longer than its nanny's grace period to exit (a loaded
    machine, a process that imported TensorFlow) is killed with a warning; every result is in by then, so
    that warning stays off the terminal (the nanny's logger is raised to ERROR while closing)."""
    nanny = logging.getLogger("distributed.nanny")
    level = nanny.level
    nanny.setLevel(logging.ERROR)
    try:
        cluster.close()
    finally:
        nanny.setLevel(level)


def local_cluster(workers: int):
    """A quiet Dask ``LocalCluster`` of ``workers`` processes of one thread, with ``QUIET_MONITORS``; with one
    worker per core (``pins_workers``), each on a core of its own (``tuned_worker``).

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
            _PINNING: pins_workers(workers),
            **QUIET_MONITORS,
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
    scheduler=None,
    progress=None,
    **kwargs,
) -> ConversionReport:
    """Convert ``source`` (``options`` as ``make_converter``'s) into the store ``out`` with one task per worker
    (``e2data.shards`` to change that) on a local cluster of ``workers`` or on ``scheduler``; returns the merged
    report. ``progress`` is ``run_conversion``'s, fed by the shards' Dask events; ``kwargs`` go to every shard's
    ``run_conversion``. Needs ``e2data[scale]`` on the client and the source's extra on the workers."""
    try:
        import dask
        from dask.distributed import Client, as_completed
    except ImportError:
        raise E2DataError("parallel conversion needs Dask distributed: pip install 'e2data[scale]'") from None
    from .store.layout import create_or_open

    cluster = None
    if scheduler:
        client = Client(scheduler)
        n = max(1, len(client.scheduler_info().get("workers", {})))
    else:
        cluster = local_cluster(workers)
        client = Client(cluster)
        n = workers
    n = int(dask.config.get(SHARDS_CONFIG, None) or n)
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
            shard_report, error, profile = fut.result()
            profiling.merge(profile)
            if error:
                raise E2DataError(error)
            report.merge(shard_report)
        return report
    finally:
        if subscribed:
            client.unsubscribe_topic(topic)
        if cluster is not None:
            silence_workers(client)
        client.close()
        if cluster is not None:
            _close_quietly(cluster)
