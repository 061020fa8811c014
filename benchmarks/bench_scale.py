"""Conversion scaling: the same DROID conversion on 1 and on 2 Dask workers in one run, the projection
for the whole of DROID on 128 cores, and what the store would hold.

1. A DROID-format RLDS dataset is written with tensorflow-datasets (tests/droid_fixtures.py: DROID's
   feature spec, textured 320x180 JPEG frames of realistic size, ``--files`` TFRecord files), not timed.
2. ``run_distributed`` converts it on three Dask ``LocalCluster`` s in turn (separate processes, one thread
   each, one shard per worker dealt out as whole TFRecord files), into fresh local stores: 1 worker; 2 workers
   pinned to a core each (what ``--workers 2`` runs on 2 cores), which alternate with one shard of everything
   on 1 of them (the other idle): the goal's pairs, the median pair its number; and the same 2 workers
   unpinned, the comparison for the pinning. Two times per run: cold (cluster start, imports and TensorFlow
   start-up in every worker included: what one command costs) and warm (the workers had imported TensorFlow
   and the converter: the part that grows with the data, and the one the projection scales). The warm
   conversion runs ``--rounds`` times (default 3; pairs on the pinned cluster), each into a fresh store; the
   fastest round of each configuration is the table's and every round is printed. Every timed run starts with no dirty pages
   (``os.sync``), and each finished store is deleted before the next run (see the findings).
   The warm run's timeline is printed per worker from the timings every task returns (``run_distributed(
   timeline=...)``): when its task started and ended, its set-up (start to first episode, less one episode),
   its busy fraction of the makespan and its idle time before, after and between tasks, and the CPU of the
   client process (client, scheduler and the nannies of a ``LocalCluster`` all run in it).
3. Per-core rate = steps / CPU-second of a single in-process conversion (process CPU time over all
   threads, so TensorFlow's parallel parsing is charged in full, as in bench_droid.py).
4. The same conversion of 5 episodes into a moto S3 server (tests/s3_server.py) counts the object-store
   requests per episode (s3fs calls, by kind), apart from the first episode of a segment, which creates it.
5. Projection for DROID 1.0.1 (76,000 episodes, 27,000,000 steps, 3 cameras): wall time on 128 cores from
   the per-core rate times 128 times the measured 2-worker efficiency (speedup / 2); the store's bytes from
   the measured bytes per step; its objects from the chunk layout of the written store (every array's
   chunk rows, 1 MiB frame chunks) for 128 shards of 256-episode segments.

The CPUs of this machine are shared with other work; the load average is printed before and after, and a
speedup below the goal on a loaded machine says more about the neighbours than about the code. The CPU seconds
per worker are printed too: on idle cores a CPU-bound run's speedup is 2 x (CPU of 1 worker) / (CPU of 2), when
each worker uses one core (cores used = CPU / wall, meaningful on idle cores only). An idle Dask worker spends
0.02-0.03 CPU-s per second (heartbeats, its event loop); the workers' idle rate is measured for 3 s before each
run and the CPU-bound speedup is also printed without it, since on a loaded machine the long wall time makes it
a large share of the 2-worker excess. ``--threaded-workers`` runs the workers with their libraries' default
thread pools (as before ``e2data.parallel`` capped them), for a comparison on the same machine.

Findings (profiled with per-thread CPU sampled from ``/proc/self/task``; py-spy ``--threads`` sees only the
Python threads, py-spy ``--native`` the tensorflow frames; off-CPU time with ``perf record -a -g -e
sched:sched_switch -e sched:sched_wakeup``):

- What left a core idle in the 2-worker run (15 December 2026, evening, idle cores, 64 x 360; the perf trace's
  idle intervals of each CPU against the workers' threads at that moment): of 0.81 idle CPU-s in a 4.6 s run,
  none was a worker fully blocked. One always had a thread runnable, queued on the other worker's busy CPU: the
  kernel had put the thread it woke (tf.data's runner thread, a lock's holder; ~3,000 hand-offs per run) on the
  waker's CPU and left its own idle. Pinning each worker to a core (``taskset -a -cp`` on the live workers, then
  ``e2data.parallel._pin_to_core``): idle 0.06-0.35 CPU-s against 0.64-0.89, the tasks on CPU 0.92-0.95 of
  their wall against 0.87; in this benchmark 1.79x and 1.89x against the 1-worker cluster, 1.50x and 1.61x
  unpinned in the same runs. What is left: ~0.14 CPU-s of synchronous discards in ``rename`` (the writer's
  replace of a partly filled chunk frees the old file's blocks, and this VM's ext4 root is mounted with
  ``discard``, no journal; the 1-worker run pays the same per episode), the tail (0.02-0.2 s), the client
  process (~0.2 CPU-s), and the VM itself: each vCPU does 5-8 % less per CPU-second while the other is busy
  (a pinned worker with a JPEG decode loop pinned on the other core: 3-8 % slower; the ceiling below). A pinned
  single worker is often 5-10 % faster than an unpinned one (no migrations), so the pairs on the pinned cluster
  are the stricter comparison: medians 1.55x, 1.74x, 1.70x, 1.81x, 1.83x, 1.82x in six runs (the first three in a
  slow phase of the VM), 95-97 % of the bound the runs' own CPU sets (``bounds``: a lone worker keeps 1.05-1.15
  cores busy, its own plus the kernel's and Dask's work on the idle core).

- Where the 2-worker run lost its idle cores (15 December 2026, 32 x 360, per-task timeline with each task
  thread's run, run-queue wait and blocked time from ``/proc/thread-self/schedstat``, load average 2.4-4.9):
  the client is not it: 0.05-0.07 s from the call to the first task's start (converter check, store, connect,
  dispatch), 0.01-0.02 s after the last task, 0.17-0.36 CPU-s in the client process over the run. The tail is
  short (the second worker ends 0.15-0.17 s after the first; both shards hold 4 equal files). What did differ
  between the two runs was the kernel's writeback: the runs came one after the other into stores of ~850 MB
  each, and Linux writes dirty pages back once they are 30 s old (``vm.dirty_expire_centisecs``) or above 10 %
  of memory, so the 2-worker run, last, was the one that paid for the in-process and 1-worker stores: 601 MB
  written back during it against 67 MB during the 1-worker run (``/proc/vmstat nr_written``), the writers'
  blocked time in ``write`` 0.39-0.52 s per worker against 0.14 s for all of the 1-worker run, and the kernel's
  flusher on the same 2 cores. With ``os.sync()`` before each run: 65 MB written back in either, blocked time in
  writes 0.07-0.15 s per worker. A task thread is also "blocked" while tf.data computes the next record on its
  private one-thread pool (``private_threadpool_size=1``: 0.9 CPU-s of 3.6 in that thread, which ends with the
  iterator); that is a hand-off, the process still uses one core. Each shard's set-up before its first
  episode is 0.25-0.47 CPU-s (tf.data build and trace 0.11-0.16, iterator 0.05-0.06, make_converter 0.015,
  the new segment), paid once per worker in parallel, so it does not shrink with 2 workers: with ~0.3 s of
  set-up and 3.4 CPU-s of work the CPU-bound ceiling is (0.3 + 3.4) / (0.3 + 1.7) = 1.85x. Dask's sampling
  profiler cost a busy worker ~0.025 CPU-s per second (the worker's event-loop thread 0.13-0.18 CPU-s per run
  with it, 0.08-0.15 without), and a worker with tensorflow took 1.7-2.4 s to exit (the interpreter's last
  garbage collection), so the nanny killed it after 4 s with a warning: ``e2data.parallel`` now starts its
  local cluster without the profiler and freezes a worker's objects out of the collector after its first shard
  (exit 0.25 s). Dask's ~40 INFO lines per run reached the terminal because tensorflow-datasets (absl) had given
  the root logger a handler before ``distributed`` was imported, so Dask did not install its own quiet one.

- A "single-threaded" worker used ~1.6 cores: of one shard's 3.3-3.5 CPU-s (16 episodes x 360 steps), 1.3 in
  the main thread, 1.3 in tensorflow's 5 threads (tf.data's autotuned parallel map and prefetch), 0.5 in the
  writer's chunk threads and zarr's I/O thread. Every Dask task now keeps its worker on one core
  (``e2data.parallel._one_core``: ``E2DATA_THREADS=1``, tensorflow's, OpenMP's and OpenCV's variables): 2.9
  CPU-s for that shard. 32 x 360, two back-to-back pairs (load 6-13): 2-worker CPU / 1-worker CPU 1.18-1.37x
  capped against 1.23-1.66x threaded, CPU-bound speedup 1.46-1.77x against 1.20-1.63x.
- Each shard pays ~0.3 CPU-s of set-up once the worker is warm (intercept of 1- and 3-episode runs): half is
  tf.data tracing the parse function (tfds ``deserialize_example``), a fifth the iterator instantiating it
  (grappler), the rest the store's new segment. Reusing a traced ``tf.function`` across shards saved only
  0.05-0.1 of it and was not kept then; measured again (15 December 2026, in process, cached and uncached
  interleaved, load 2.5-3.7) it saves 0.09-0.2 CPU-s per shard at no cost per episode (12-episode shards 1.51-1.61
  against 1.60-2.26 CPU-s, 1-episode shards 0.28-0.39 against 0.34-0.58), so the RLDS reader now keeps the traced
  parse function per process (``rlds_reader._PARSERS``, for DROID) and a worker's later shards reuse it: here the
  warm runs of both worker counts, whose workers traced it in their warm-up shard.
- Dask workers (not the in-process run) used 1.4-1.7x the CPU per step until ``e2data.parallel`` undid the
  fixed malloc thresholds Dask's nanny sets (``MALLOC_TRIM_THRESHOLD_``: every allocation >= 128 KiB was an
  mmap of fresh pages): minor page faults per step in the worker ~310 -> ~20.
- On S3 the writer's requests per episode were 166 before this benchmark's first profile (s3fs sent a HEAD
  before every whole-object GET: ``store/remote.py storage_options``), 93 after, and now only PUTs.
- The machine's own ceiling (``parallel_ceiling``, printed beside the speedup): the same JPEG decode loop in one
  process, then in 2 processes at once, one OpenCV thread each, gives 2 x (alone) / (together) = 1.68-1.97x on
  this VM's 2 vCPUs at load < 1 (15 December 2026, six measurements), not 2.0: each process runs 3-12 % slower
  when the other vCPU is busy too (shared caches, memory bandwidth, the host). So a 2-worker speedup reads against
  that ceiling, measured in the same run, before and after the Dask runs.
- Where the rest of the 2 cores goes (``machine_cpu``, all CPUs from ``/proc/stat`` over each warm run; one idle-core
  run, 64 x 360, 1.64x warm against a ceiling of 1.90x): of the 2-worker run's 15.5 CPU-s (7.74 s x 2), user 10.71,
  system 2.90, idle + iowait 1.50, steal 0.25, interrupts 0.08. The workers' own CPU was 12.9 s (0.85 of their
  wall each), the client process's (client, scheduler) 0.71 s: the 2 workers spent 1.06x the CPU of one for
  the same episodes (0.23 against 0.19 s per episode), the client took 5 % of the 2 cores, and for 10 % of the
  time a core sat idle while a worker was off CPU without using it (neither the tail, 0.02-0.25 s, nor fsync:
  the writer calls none): the kernel's placement of woken threads (first finding).

    .venv/bin/python benchmarks/bench_scale.py --fixture-dir /tmp/bench_scale_fixtures    # 64 x 360 steps, 8 files

The default workload is 64 episodes x 360 steps (it was 16 x 120, and the documented runs used 32 x 360): at 32
episodes a warm 2-worker run lasted ~2 s on idle cores, so each worker's fixed part (set-up 0.2-0.4 s, 0.05 s of
dispatch, the tail) was 15-20 % of it; a DROID shard (~600 episodes per worker on 128 cores) amortises it. Writing
the 64 x 360 fixture takes ~4 minutes once (1.6 GB; keep it with ``--fixture-dir``); the benchmark then runs in
about 3 minutes. On this VM even CPU seconds depend on the neighbours' load (the same 1-worker run took 5.2 and 7.2
CPU-s, 0.077 and 0.124 CPU-s per episode, at load 3 and 5), so compare the CPU columns within one run only.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

DROID_EPISODES, DROID_STEPS, CORES, SEGMENT_EPISODES = 76_000, 27_000_000, 128, 256
IDLE_SECONDS = 3
CEILING_DECODES = 5000  # ~2 s of one core per measurement (320x180 frames)
UNPINNED = "2u"  # the runs' key of the 2 workers that e2data.parallel does not pin to a core each
PINNED_ONE = "1p"  # the runs' key of one shard on the cluster of 2 pinned workers (the other idle)
LABELS = {1: "1 worker", 2: "2 workers (pinned)", PINNED_ONE: "1 of 2 pinned workers", UNPINNED: "2 workers, unpinned"}


def human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}"
        n /= 1024


def objects_per_segment(store_path: Path, rows: int, frame_bytes_per_step: dict[str, float]) -> int:
    """Objects (chunks + zarr.json) one segment of ``rows`` steps would hold, from the written layout."""
    import zarr

    seg = next(iter(zarr.open_group(str(store_path / "segments"), mode="r").groups()))[1]
    count = 1  # the segment group's zarr.json
    groups = [("", seg)]
    while groups:
        prefix, group = groups.pop()
        for name, arr in group.arrays():
            if name == "frames":
                camera = prefix.rstrip("/").split("/")[-1]
                count += 1 + math.ceil(rows * frame_bytes_per_step[camera] / arr.chunks[0])
            else:
                count += 1 + math.ceil(rows / arr.chunks[0])
        for name, sub in group.groups():
            count += 1
            groups.append((f"{prefix}{name}/", sub))
    return count


class Run(NamedTuple):
    """One Dask run: cold and warm wall seconds, CPU seconds per worker, page faults, the workers' idle CPU per
    second, the client process's CPU (client, scheduler and nannies), the tasks' timings (seconds from the start
    of the warm run), the warm run's length on the same clock, the MB the kernel wrote back to disk during it and
    the whole machine's CPU seconds by kind meanwhile (``machine_cpu``)."""

    cold: float
    warm: float
    per_worker: list
    faults: int
    idle_rate: float
    client_cpu: float
    timeline: list
    span: float
    disk_mb: float
    machine: dict


def written_back() -> float:
    """MB the kernel has written back to disk since boot (``/proc/vmstat nr_written``, 4 KiB pages; 0 elsewhere)."""
    try:
        with open("/proc/vmstat") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("nr_written ")) * 4 / 1024
    except (OSError, StopIteration):
        return 0.0


def machine_cpu() -> dict:
    """CPU seconds of all CPUs since boot by kind (``/proc/stat``: user, system, iowait, irq + softirq, steal,
    idle); empty where there is no /proc."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(v) for v in f.readline().split()[1:9]]
    except OSError:
        return {}
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, idle, iowait, irq, softirq, steal = (t / hz for t in ticks)
    return {"user": user + nice, "system": system, "iowait": iowait, "irq": irq + softirq, "steal": steal, "idle": idle}


def busy_cpu(run: Run) -> float:
    """CPU seconds all CPUs spent on anything during a warm run (user, system, interrupts, steal): the work's whole
    cost, the workers' and the kernel's and Dask's together."""
    return sum(run.machine.get(kind, 0.0) for kind in ("user", "system", "irq", "steal"))


def idle_cpu(run: Run) -> float:
    """CPU seconds during a warm run in which a CPU ran nothing (idle and iowait)."""
    return run.machine.get("idle", 0.0) + run.machine.get("iowait", 0.0)


def settle() -> None:
    """Write back every dirty page now, so no timed run pays for an earlier one's writes (module docstring)."""
    os.sync()


def store_holdings(store_path: Path, steps_total: int) -> tuple[float, dict[str, float], float]:
    """Bytes per step, frame bytes per step per camera, and objects per DROID shard's segments, of a written store."""
    from e2data.store.reader import open_store

    files = [f for f in store_path.rglob("*") if f.is_file()]
    bytes_per_step = sum(f.stat().st_size for f in files) / steps_total
    frame_bytes = {}
    for ep in open_store(store_path):
        for name, cam in ep.cameras.items():
            frame_bytes[name] = frame_bytes.get(name, 0) + sum(cam.frame_request(t)[2] for t in range(len(cam)))
    frame_bytes = {k: v / steps_total for k, v in frame_bytes.items()}
    steps_per_episode = DROID_STEPS / DROID_EPISODES
    full, rest = divmod(DROID_EPISODES / CORES, SEGMENT_EPISODES)
    segment_objects = full * objects_per_segment(
        store_path, int(SEGMENT_EPISODES * steps_per_episode), frame_bytes
    ) + objects_per_segment(store_path, int(rest * steps_per_episode), frame_bytes)
    return bytes_per_step, frame_bytes, segment_objects


def print_timeline(run: Run) -> None:
    """Each worker's part of the warm run: when its task started and ended, its set-up, busy fraction and idle time."""
    workers = sorted({t["pid"] for t in run.timeline})
    first_start = min(t["start"] for t in run.timeline)
    last_end = max(t["end"] for t in run.timeline)
    print(
        f"  makespan {run.span:.2f} s: client before the first task starts {first_start:.2f} s (converter check, "
        f"store, connect, dispatch), after the last task ends {run.span - last_end:.2f} s; client process CPU "
        f"{run.client_cpu:.2f} s (client, scheduler, nannies); the kernel wrote back {run.disk_mb:.0f} MB meanwhile"
    )
    if run.machine:
        print(
            f"  all {os.cpu_count()} CPUs meanwhile, CPU s: "
            + ", ".join(f"{k} {v:.2f}" for k, v in run.machine.items())
            + " (user: the workers, client, scheduler; system: the kernel on their behalf, writes included)"
        )
    for n, pid in enumerate(workers, 1):
        tasks = [t for t in run.timeline if t["pid"] == pid]
        busy = sum(t["end"] - t["start"] for t in tasks)
        cpu = sum(t["cpu"] for t in tasks)
        episodes = sum(t["episodes"] for t in tasks)
        rest = sum(t["end"] - t["first"] for t in tasks)  # after each task's first episode
        per_episode = rest / max(1, episodes - len(tasks))
        setup = sum(t["first"] - t["start"] for t in tasks) - per_episode * len(tasks)
        start, end = min(t["start"] for t in tasks), max(t["end"] for t in tasks)
        print(
            f"  worker {n}: {len(tasks)} task(s), {episodes} episodes, {start:.2f} -> {end:.2f} s; busy {busy:.2f} s "
            f"= {busy / run.span:.0%} of the makespan, idle {run.span - busy:.2f} s ({start:.2f} before, "
            f"{run.span - end:.2f} after, {end - start - busy:.2f} between tasks); task CPU {cpu:.2f} s = "
            f"{cpu / busy:.2f} of its wall; set-up {setup:.2f} s, then {per_episode:.3f} s per episode"
        )


CEILING_CODE = """
import os, sys, time
import cv2
if hasattr(os, "sched_setaffinity"):  # one core each, as the pinned workers
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[int(sys.argv[3]) % len(cores)]})
cv2.setNumThreads(1)
data = open(sys.argv[1], "rb").read()
import numpy as np
buf = np.frombuffer(data, np.uint8)
sys.stdin.readline()  # start together
t = time.perf_counter()
for _ in range(int(sys.argv[2])):
    cv2.imdecode(buf, cv2.IMREAD_COLOR)
print(time.perf_counter() - t)
"""


def parallel_ceiling(jpeg: Path, decodes: int) -> float:
    """What this machine gives 2 processes of pure, independent CPU work at once: the same JPEG decoded
    ``decodes`` times by one process, then by each of 2 processes started together (one OpenCV thread and one core
    each, as the pinned workers);
    returns 2 x (time alone) / (the slower of the two together). 2.0 on 2 ideal cores; less where the 2 vCPUs
    share a physical core's caches, memory bandwidth or clock, or the host takes time from them."""
    import subprocess

    def run(n: int) -> list[float]:
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", CEILING_CODE, str(jpeg), str(decodes), str(i)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            for i in range(n)
        ]
        time.sleep(0.5)  # all interpreters started and waiting
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        return [float(p.communicate()[0]) for p in procs]

    alone = run(1)[0]
    return 2 * alone / max(run(2))


def warm_worker(options: dict, scratch: str) -> tuple[float, int]:
    """Convert one episode into a scratch store in this worker the way a shard runs (imports, TensorFlow
    started with the worker's thread settings, graph tracing), as the in-process warm-up does; returns the
    worker's CPU seconds and page faults so far."""
    from e2data.parallel import _convert_shard

    _convert_shard("droid", options, f"{scratch}/warm-{os.getpid()}.zarr", episodes=slice(0, 1))
    return worker_cpu()


def worker_cpu() -> tuple[float, int]:
    """This process's CPU seconds and minor page faults so far."""
    return time.process_time(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def count_s3_requests():
    """Patch s3fs to count its S3 calls by kind; returns the counter."""
    import s3fs.core

    counts: dict[str, int] = {}
    original = s3fs.core.S3FileSystem._call_s3

    async def counted(self, method, *args, **kwargs):
        counts[method] = counts.get(method, 0) + 1
        return await original(self, method, *args, **kwargs)

    s3fs.core.S3FileSystem._call_s3 = counted
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=64, help="fixture episodes")
    ap.add_argument("--steps", type=int, default=360, help="steps per fixture episode")
    ap.add_argument("--files", type=int, default=8, help="TFRecord files of the fixture (the unit of sharding)")
    ap.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="warm runs per configuration (the pinned cluster: pairs of 2 workers and 1)",
    )
    ap.add_argument("--fixture-dir", help="keep the fixture here and reuse it in later runs (default: a temporary one)")
    ap.add_argument(
        "--threaded-workers",
        action="store_true",
        help="workers keep their libraries' default thread pools (as before e2data.parallel capped them)",
    )
    args = ap.parse_args()
    if args.threaded_workers:  # the workers inherit these; e2data.parallel only sets what is unset
        from e2data.parallel import ONE_CORE

        os.environ.update(
            {name: "0" for name in ONE_CORE},
            OMP_NUM_THREADS=str(os.cpu_count()),
            OPENCV_FOR_THREADS_NUM=str(os.cpu_count()),
        )

    tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    try:
        measure(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def measure(args: argparse.Namespace, tmp: Path) -> None:
    """Build the fixture in ``tmp``, run every measurement and print the results."""
    import droid_fixtures

    from e2data.converters import make_converter
    from e2data.parallel import local_cluster, run_distributed, silence_workers
    from e2data.pipeline import run_conversion
    from e2data.store.reader import open_store

    load_before = os.getloadavg()
    fixture = Path(args.fixture_dir or tmp) / f"droid-{args.episodes}x{args.steps}-{args.files}"
    if not (fixture / "release").is_dir():
        episodes = [
            droid_fixtures.FixtureEpisode(
                f"e{i}", T=args.steps, seed=i, texture=True, timestamp_dir=f"Mon_Jan__1_10:00:{i:02d}_2024"
            ).build()
            for i in range(args.episodes)
        ]
        droid_fixtures.write_droid_rlds(
            fixture / "tfds", episodes, version="1.0.1", name="droid", num_shards=args.files
        )
        droid_fixtures.write_release(fixture / "release", episodes)
    options = dict(input=str(fixture / "tfds" / "droid" / "1.0.1"), calibration_dir=str(fixture / "release"))
    steps_total = args.episodes * args.steps

    # per-core rate: one in-process conversion after a warm-up episode (TF graph tracing, thread pools)
    run_conversion(make_converter("droid", **options), str(tmp / "warm.zarr"), episodes=slice(0, 1))
    settle()
    w0, (c0, f0) = time.perf_counter(), worker_cpu()
    single = run_conversion(make_converter("droid", **options), str(tmp / "single.zarr"))
    (c1, f1), wall_single = worker_cpu(), time.perf_counter() - w0
    cpu_single, faults_single = c1 - c0, f1 - f0
    assert single.written == args.episodes, single.failed
    held = store_holdings(tmp / "single.zarr", steps_total)
    shutil.rmtree(tmp / "single.zarr")  # before its pages are written back (module docstring)

    # the machine's own 2-process ceiling, before and after the Dask runs (the same decode of a fixture frame)
    warm_episode = open_store(tmp / "warm.zarr").episode(0)
    jpeg = tmp / "frame.jpg"
    jpeg.write_bytes(next(iter(warm_episode.cameras.values())).encoded(0))
    ceilings = [parallel_ceiling(jpeg, CEILING_DECODES)]

    from dask.distributed import Client

    runs, rounds = {}, {}
    # (workers, pinned, the shards of each warm run in turn, the key each run is filed under): the pinned cluster
    # alternates its 2 workers with 1 (one shard of everything, the other worker idle) for the goal's pairs
    clusters = [
        (1, False, [1] * args.rounds, [1] * args.rounds),
        (2, True, [2, 1] * args.rounds, [2, PINNED_ONE] * args.rounds),
        (2, False, [2] * args.rounds, [UNPINNED] * args.rounds),
    ]
    for workers, pin, schedule, keys in clusters:
        t0 = time.perf_counter()
        with local_cluster(workers, pin=pin) as cluster, Client(cluster) as client:
            client.run(warm_worker, options, str(tmp))
            settle()
            idle0, i0 = client.run(worker_cpu), time.perf_counter()
            time.sleep(IDLE_SECONDS)  # what an idle worker spends per second (heartbeats, Dask's own loop)
            idle_end = time.perf_counter()
            idle_rate = sum(c - idle0[w][0] for w, (c, _) in client.run(worker_cpu).items()) / (idle_end - i0)
            for r, (shards, key) in enumerate(zip(schedule, keys)):  # into a fresh store each, no dirty pages left
                out = tmp / f"dask{key}-{r}.zarr"
                if r:
                    settle()
                before = client.run(worker_cpu)
                disk0, machine0 = written_back(), machine_cpu()
                timeline, client_cpu0, epoch1, t1 = [], time.process_time(), time.time(), time.perf_counter()
                report = run_distributed(
                    "droid", options, str(out), scheduler=cluster.scheduler_address, shards=shards, timeline=timeline
                )
                t2, epoch2, client_cpu = time.perf_counter(), time.time(), time.process_time() - client_cpu0
                after = client.run(worker_cpu)
                per_worker = sorted(after[w][0] - c for w, (c, _) in before.items())
                faults = sum(after[w][1] - f for w, (_, f) in before.items())
                cold = t2 - t0 - (idle_end - i0)  # the cluster's first run only: from the cluster's start
                rounds.setdefault(key, []).append(
                    Run(
                        cold,
                        t2 - t1,
                        per_worker,
                        faults,
                        idle_rate,
                        client_cpu,
                        [
                            {**t, **{k: (t[k] or t["end"]) - epoch1 for k in ("start", "first", "end", "submitted")}}
                            for t in timeline
                        ],
                        epoch2 - epoch1,
                        written_back() - disk0,
                        {k: v - machine0[k] for k, v in machine_cpu().items()},
                    )
                )
                assert report.written == args.episodes and len(open_store(out)) == args.episodes, report.failed
                shutil.rmtree(out)
            silence_workers(client)
    for key, done in rounds.items():
        best = min(done, key=lambda run: run.warm)  # the least disturbed round (the table's numbers)
        runs[key] = best._replace(cold=done[0].cold)

    ceilings.append(parallel_ceiling(jpeg, CEILING_DECODES))
    ceiling = sum(ceilings) / len(ceilings)

    # object-store requests per episode, on a real S3 API
    from s3_server import S3Server

    server = S3Server()
    old = server.apply_env()
    try:
        server.make_bucket("bench")
        counts = count_s3_requests()
        marks = []  # request counts after each episode: the first one also creates the segment

        def progress(advance, description, total=None):
            if advance:
                marks.append(dict(counts))

        run_conversion(
            make_converter("droid", **options), "s3://bench/droid.zarr", episodes=slice(0, 5), progress=progress
        )
        first, last, n = marks[0], marks[-1], len(marks) - 1
        steady = {k: (last.get(k, 0) - first.get(k, 0)) / n for k in last}
        requests, creation = sum(steady.values()), sum(first.values())
        by_kind = ", ".join(f"{k} {v:.0f}" for k, v in sorted(steady.items(), key=lambda kv: -kv[1]) if v)
    finally:
        server.stop()
        S3Server.restore_env(old)
    load_after = os.getloadavg()

    bytes_per_step, frame_bytes, segment_objects = held
    (cold1, warm1, per1, _, idle1, *_), (cold2, warm2, per2, _, idle2, *_) = runs[1], runs[2]
    cpu1, cpu2 = sum(per1), sum(per2)
    # the same without the idle workers' own CPU over the wall time (it grows with the wall time, not the work)
    work1, work2 = cpu1 - idle1 * warm1, cpu2 - idle2 * warm2
    speedup_cold, speedup_warm = cold1 / cold2, warm1 / warm2
    speedup_unpinned = warm1 / runs[UNPINNED].warm
    # the goal's number: each 2-worker run against the 1-shard run right after it on the same pinned cluster
    pairs = [one.warm / two.warm for two, one in zip(rounds[2], rounds[PINNED_ONE])]
    speedup_paired = statistics.median(pairs)
    # what the pair could reach with both cores busy all the time: the whole cost of the 2-worker run (all CPUs'
    # busy time) in half the 1-worker wall; above the 1 worker's own CPU by the part the idle core took for it
    bounds = [2 * one.warm / busy_cpu(two) for two, one in zip(rounds[2], rounds[PINNED_ONE]) if busy_cpu(two)]
    helped = [busy_cpu(one) / one.warm for one in rounds[PINNED_ONE]]
    rate = steps_total / cpu_single  # steps per CPU-second
    efficiency = min(1.0, speedup_paired / 2)
    droid_seconds = DROID_STEPS / (rate * CORES * efficiency)
    droid_linear = DROID_STEPS / (rate * CORES)
    per_shard = DROID_EPISODES / CORES
    droid_objects = CORES * segment_objects + 3
    droid_requests = DROID_EPISODES * requests + CORES * math.ceil(per_shard / SEGMENT_EPISODES) * creation

    print(
        f"DROID conversion scaling: {args.episodes} episodes x {args.steps} steps, 3 cameras 320x180, "
        f"{args.files} TFRecord files, one shard per worker, "
        f"{'threaded workers' if args.threaded_workers else 'one thread pool of one thread per worker'}; load average before {load_before[0]:.1f}, "
        f"after {load_after[0]:.1f} on {os.cpu_count()} CPUs"
    )
    print(
        f"{'run':26s} {'cold wall s':>11s} {'warm wall s':>11s} {'steps/s':>8s} {'CPU s':>6s} "
        f"{'CPU s per worker':>17s} {'cores used':>10s} {'faults/step':>11s}"
    )
    print(
        f"{'in-process (no Dask)':26s} {wall_single:11.1f} {wall_single:11.1f} {steps_total / wall_single:8.0f} "
        f"{cpu_single:6.1f} {'-':>17s} {cpu_single / wall_single:10.2f} {faults_single / steps_total:11.0f}"
    )
    for key, run in runs.items():
        cold = f"{'-':>11s}" if key == PINNED_ONE else f"{run.cold:11.1f}"  # its cluster's cold run is the 2 workers'
        print(
            f"{f'Dask, {LABELS[key]}':26s} {cold} {run.warm:11.1f} {steps_total / run.warm:8.0f} "
            f"{sum(run.per_worker):6.1f} {' / '.join(f'{c:.1f}' for c in run.per_worker):>17s} "
            f"{sum(run.per_worker) / run.warm:10.2f} {run.faults / steps_total:11.0f}"
        )
    print(
        "  cold: cluster start, imports and TensorFlow start-up in every worker included; warm: after each worker "
        "converted one episode (as the in-process run); cores used: CPU s / warm wall s"
    )
    print(
        f"speedup with 2 workers: {speedup_warm:.2f}x warm, {speedup_cold:.2f}x cold (goal 1.8x on 2 otherwise idle "
        f"cores); the 2 workers spent {cpu2 / cpu1:.2f}x the CPU of 1 for the same work, so on 2 idle cores, with "
        f"each worker on one core, the CPU-bound speedup is {2 * cpu1 / cpu2:.2f}x (what is above 1x CPU: each "
        f"shard's own set-up, which a DROID shard of ~600 episodes amortises)"
    )
    print(
        f"  idle, the workers spent {idle1:.3f} / {idle2:.3f} CPU s per second (1 / 2 workers: heartbeats, Dask's "
        f"own loop); without that over the warm wall time: {work1:.1f} and {work2:.1f} CPU s, "
        f"{2 * work1 / work2:.2f}x CPU-bound speedup"
    )
    print(
        f"cores used over the warm wall time (meaningful on otherwise idle cores): {cpu1 / warm1:.2f} of 1 with 1 "
        f"worker, {cpu2 / warm2:.2f} of 2 with 2 workers"
    )
    print(
        f"this machine's ceiling for 2 processes of pure CPU work (one JPEG decode loop per process, alone and 2 "
        f"at once): {' and '.join(f'{c:.2f}x' for c in ceilings)} (before / after the Dask runs); the 2-worker "
        f"warm speedup is {speedup_warm / ceiling:.2f} of it"
    )
    for key, run in runs.items():
        print(f"timeline of the warm run, {LABELS[key]} (seconds from its start; busy = inside a task):")
        print_timeline(run)
    print(
        "warm wall per round: 1 worker "
        + ", ".join(f"{run.warm:.2f}" for run in rounds[1])
        + " s; 2 unpinned workers "
        + ", ".join(f"{run.warm:.2f}" for run in rounds[UNPINNED])
        + " s; the pinned cluster, 2 workers then 1 of them: "
        + ", ".join(
            f"{two.warm:.2f} / {one.warm:.2f} s ({one.warm / two.warm:.2f}x)"
            for two, one in zip(rounds[2], rounds[PINNED_ONE])
        )
        + "; the table and the timelines are each configuration's fastest round"
    )
    busy2 = [
        sum(t["end"] - t["start"] for t in run.timeline if t["pid"] == pid) / run.span
        for run in [runs[2]]
        for pid in sorted({t["pid"] for t in run.timeline})
    ]
    print(
        f"summary (goal 1.8x): 2 workers vs 1: {speedup_paired:.2f}x warm wall (median of {len(pairs)} pairs on "
        f"the pinned cluster: {', '.join(f'{x:.2f}' for x in pairs)}), {speedup_warm:.2f}x fastest against fastest "
        f"1-worker cluster, {speedup_cold:.2f}x cold wall, "
        f"{2 * cpu1 / cpu2:.2f}x CPU-bound; bound from the pairs' own CPU {statistics.median(bounds):.2f}x (one worker "
        f"kept {statistics.median(helped):.2f} cores busy: the idle core took the kernel's and Dask's share); machine ceiling {ceiling:.2f}x (speedup / ceiling {speedup_warm / ceiling:.2f}); cores used {cpu1 / warm1:.2f} / {cpu2 / warm2:.2f}; 2-worker busy "
        f"{' / '.join(f'{b:.0%}' for b in busy2)}; unpinned {speedup_unpinned:.2f}x; CPUs idle during the 2-worker "
        f"run {idle_cpu(runs[2]):.2f} CPU s pinned, {idle_cpu(runs[UNPINNED]):.2f} unpinned; load average "
        f"{load_before[0]:.1f} -> {load_after[0]:.1f}"
    )
    print(
        f"per-core rate: {rate:.0f} steps per CPU-second ({cpu_single:.1f} CPU s for {steps_total} steps, in-process)"
    )
    print(
        f"S3 (moto): {requests:.0f} requests per episode of {args.steps} steps ({by_kind}), plus {creation} for "
        f"the first episode of a segment (creating its arrays)"
    )
    print(
        f"projection for DROID ({DROID_EPISODES:,} episodes, {DROID_STEPS:,} steps, 3 cameras) on {CORES} cores: "
        f"{droid_seconds / 60:.1f} min at the measured 2-worker efficiency {efficiency:.2f}, "
        f"{droid_linear / 60:.1f} min at linear scaling ({DROID_STEPS / rate / 3600:.1f} CPU-hours; conversion only, "
        f"no S3 or input waits)"
    )
    print(
        f"  store: {human(bytes_per_step * DROID_STEPS)} ({bytes_per_step / 1024:.1f} KiB/step) in "
        f"{int(droid_objects):,} objects ({CORES} shards x {math.ceil(per_shard / SEGMENT_EPISODES)} segments of "
        f"<= {SEGMENT_EPISODES} episodes); {droid_requests / 1e6:.1f} M S3 requests, "
        f"{droid_requests / droid_linear:.0f}/s across the cluster at linear scaling"
    )


if __name__ == "__main__":
    main()
