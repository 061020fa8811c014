"""Conversion scaling: the same DROID conversion on 1 and on 2 Dask workers in one run, and the projection for
the whole of DROID on 128 cores.

What it measures, each against its baseline in the same run:

- **the goal's number**: 2 workers pinned one per core (what ``--workers 2`` runs on 2 cores) against one shard
  of everything on one of the same 2 workers (the other idle), alternating on one cluster, ``--rounds`` pairs;
  the median pair;
- 2 pinned workers and 2 unpinned workers (``e2data.pin-cores`` false) against a cluster of 1 worker, fastest
  warm round each: what the pinning gives;
- per run: cold wall time (cluster start, imports and TensorFlow start-up in every worker) and warm (after each
  worker converted one episode), CPU seconds per worker, page faults, all CPUs' time by kind (``/proc/stat``),
  and each worker's timeline from the shards' ``shard`` events (``e2data.profiling``);
- this machine's own ceiling for 2 processes (one JPEG decode loop alone, then 2 at once), before and after the
  Dask runs, and the idle Dask workers' own CPU per second;
- the per-core rate (steps per CPU-second of one in-process conversion) and the S3 requests per episode (a moto
  server, ``tests/s3_server.py``), and from them the projection for DROID 1.0.1 (76,000 episodes, 27 M steps)
  on 128 cores: wall time, the store's bytes and objects (from the written store's chunk layout).

The input is a DROID-format RLDS dataset written with tensorflow-datasets (``tests/droid_fixtures.py``: DROID's
feature spec, 3 textured 320x180 JPEG cameras, ``--files`` TFRecord files, the unit of sharding), kept with
``--fixture-dir``. Every timed run writes a fresh store with no dirty pages left from an earlier one
(``os.sync``), deleted after it is measured. The CPUs may be shared: the load average is printed before and
after, and ratios compare runs of the same invocation only. It prints every round and the timelines, then the
result table (``--write-docs``: also into docs/performance.md); docs/scaling.md discusses the results.

    python benchmarks/bench_scale.py --fixture-dir /tmp/bench_scale_fixtures         # 64 episodes x 360 steps
    python benchmarks/bench_scale.py --episodes 4 --steps 20 --files 2 --rounds 1    # a quick end-to-end check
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
sys.path.insert(0, str(Path(__file__).resolve().parent))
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
    second, the client process's CPU (client, scheduler and nannies), the shards' ``shard`` events (their times in
    seconds from the start of the warm run), the warm run's length on the same clock, the MB the kernel wrote back
    to disk during it and the whole machine's CPU seconds by kind meanwhile (``machine_cpu``)."""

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
    workers = sorted({t["worker"] for t in run.timeline})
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
    for n, worker in enumerate(workers, 1):
        tasks = [t for t in run.timeline if t["worker"] == worker]
        busy = sum(t["end"] - t["start"] for t in tasks)
        cpu = sum(t["cpu"] for t in tasks)
        episodes = sum(t["episodes"] for t in tasks)
        rest = sum(t["end"] - t["first_episode"] for t in tasks)  # after each task's first episode
        per_episode = rest / max(1, episodes - len(tasks))
        setup = sum(t["first_episode"] - t["start"] for t in tasks) - per_episode * len(tasks)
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

    _convert_shard("droid", options, f"{scratch}/warm-{os.getpid()}.zarr", episodes=slice(0, 1))  # its profile: dropped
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
    import report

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
        help="workers keep their libraries' default thread pools (no one-thread cap, for a comparison)",
    )
    report.add_argument(ap)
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


def dask_runs(args: argparse.Namespace, tmp: Path, options: dict) -> dict:
    """Every warm run of the three clusters, by key (``LABELS``), in the order they ran."""
    import dask
    from dask.distributed import Client

    from e2data import profiling
    from e2data.parallel import PIN_CONFIG, SHARDS_CONFIG, local_cluster, run_distributed, silence_workers
    from e2data.store.reader import open_store

    rounds: dict = {}
    # (workers, pinned, the shards of each warm run in turn, the key each run is filed under): the pinned cluster
    # alternates its 2 workers with 1 (one shard of everything, the other worker idle) for the goal's pairs
    clusters = [
        (1, False, [1] * args.rounds, [1] * args.rounds),
        (2, True, [2, 1] * args.rounds, [2, PINNED_ONE] * args.rounds),
        (2, False, [2] * args.rounds, [UNPINNED] * args.rounds),
    ]
    for workers, pin, schedule, keys in clusters:
        t0 = time.perf_counter()
        with dask.config.set({PIN_CONFIG: pin}):
            cluster = local_cluster(workers)
        with cluster, Client(cluster) as client:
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
                profile = profiling.enable()  # a fresh profile: this run's shard events only
                client_cpu0, epoch1, t1 = time.process_time(), time.time(), time.perf_counter()
                with dask.config.set({SHARDS_CONFIG: shards}):
                    result = run_distributed("droid", options, str(out), scheduler=cluster.scheduler_address)
                t2, epoch2, client_cpu = time.perf_counter(), time.time(), time.process_time() - client_cpu0
                after = client.run(worker_cpu)
                per_worker = sorted(after[w][0] - c for w, (c, _) in before.items())
                faults = sum(after[w][1] - f for w, (_, f) in before.items())
                cold = t2 - t0 - (idle_end - i0)  # the cluster's first run only: from the cluster's start
                events = [
                    {**e, **{k: (e[k] or e["end"]) - epoch1 for k in ("start", "first_episode", "end")}}
                    for e in profile.events
                    if e["name"] == "shard"
                ]
                rounds.setdefault(key, []).append(
                    Run(
                        cold,
                        t2 - t1,
                        per_worker,
                        faults,
                        idle_rate,
                        client_cpu,
                        events,
                        epoch2 - epoch1,
                        written_back() - disk0,
                        {k: v - machine0[k] for k, v in machine_cpu().items()},
                    )
                )
                assert result.written == args.episodes and len(open_store(out)) == args.episodes, result.failed
                assert len(events) == shards, events
                shutil.rmtree(out)
            silence_workers(client)
    return rounds


def s3_requests(options: dict) -> tuple[float, int, str]:
    """Object-store requests per episode of a conversion of 5 episodes into a moto S3 server (the first episode
    of a segment apart: it also creates the segment's arrays): per episode, for the first, and by kind."""
    from s3_server import S3Server

    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    server = S3Server()
    old = server.apply_env()
    try:
        server.make_bucket("bench")
        counts = count_s3_requests()
        marks = []  # request counts after each episode

        def progress(advance, description, total=None):
            if advance:
                marks.append(dict(counts))

        run_conversion(
            make_converter("droid", **options), "s3://bench/droid.zarr", episodes=slice(0, 5), progress=progress
        )
    finally:
        server.stop()
        S3Server.restore_env(old)
    first, last, n = marks[0], marks[-1], len(marks) - 1
    steady = {k: (last.get(k, 0) - first.get(k, 0)) / n for k in last}
    by_kind = ", ".join(f"{k} {v:.0f}" for k, v in sorted(steady.items(), key=lambda kv: -kv[1]) if v)
    return sum(steady.values()), sum(first.values()), by_kind


def measure(args: argparse.Namespace, tmp: Path) -> None:
    """Build the fixture in ``tmp``, run every measurement and print the results."""
    import droid_fixtures
    import report

    from e2data import profiling
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion
    from e2data.store.reader import open_store

    profiling.enable()  # before any worker starts: every Dask worker profiles too (its shard events)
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
    shutil.rmtree(tmp / "single.zarr")  # before its pages are written back

    # the machine's own 2-process ceiling, before and after the Dask runs (the same decode of a fixture frame)
    warm_episode = open_store(tmp / "warm.zarr").episode(0)
    jpeg = tmp / "frame.jpg"
    jpeg.write_bytes(next(iter(warm_episode.cameras.values())).encoded(0))
    ceilings = [parallel_ceiling(jpeg, CEILING_DECODES)]
    rounds = dask_runs(args, tmp, options)
    ceilings.append(parallel_ceiling(jpeg, CEILING_DECODES))
    ceiling = sum(ceilings) / len(ceilings)
    requests, creation, by_kind = s3_requests(options)
    load_after = os.getloadavg()

    runs = {}
    for key, done in rounds.items():
        best = min(done, key=lambda run: run.warm)  # the least disturbed round (the table's numbers)
        runs[key] = best._replace(cold=done[0].cold)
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

    # diagnostics: every round and each configuration's timeline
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
    print(
        f"idle, the Dask workers spent {idle1:.3f} / {idle2:.3f} CPU s per second (1 / 2 workers: heartbeats, "
        f"Dask's own loop); without that over the warm wall time: {work1:.1f} and {work2:.1f} CPU s"
    )
    busy2 = [
        sum(t["end"] - t["start"] for t in runs[2].timeline if t["worker"] == worker) / runs[2].span
        for worker in sorted({t["worker"] for t in runs[2].timeline})
    ]

    rows = [
        [
            "in-process (no Dask)",
            f"{wall_single:.2f}",
            f"{wall_single:.2f}",
            f"{steps_total / wall_single:.0f}",
            f"{cpu_single:.1f}",
            "-",
            f"{cpu_single / wall_single:.2f}",
            f"{faults_single / steps_total:.0f}",
        ]
    ]
    for key, run in runs.items():
        rows.append(
            [
                f"Dask, {LABELS[key]}",
                "-" if key == PINNED_ONE else f"{run.cold:.2f}",  # its cluster's cold run is the 2 workers'
                f"{run.warm:.2f}",
                f"{steps_total / run.warm:.0f}",
                f"{sum(run.per_worker):.1f}",
                " / ".join(f"{c:.1f}" for c in run.per_worker),
                f"{sum(run.per_worker) / run.warm:.2f}",
                f"{run.faults / steps_total:.0f}",
            ]
        )
    header = ["run", "cold wall s", "warm wall s", "steps/s", "CPU s", "CPU s per worker", "cores used", "faults/step"]
    threads = "libraries' default thread pools" if args.threaded_workers else "one thread per worker"
    notes = [
        f"{args.episodes} episodes x {args.steps} steps, 3 cameras 320x180, {args.files} TFRecord files, one shard "
        f"per worker, {threads}; load average {load_before[0]:.1f} -> {load_after[0]:.1f} on {os.cpu_count()} "
        "CPUs. Cold: cluster start, imports and TensorFlow start-up included; warm: after each worker converted one "
        "episode; cores used: CPU s / warm wall s; each Dask row is its configuration's fastest warm round.",
        "",
        f"- **2 workers vs 1: {speedup_paired:.2f}x** warm wall (goal 1.8x; median of {len(pairs)} pairs on the "
        f"pinned cluster: {', '.join(f'{x:.2f}' for x in pairs)}); {speedup_warm:.2f}x against the 1-worker "
        f"cluster, {speedup_cold:.2f}x cold; unpinned {speedup_unpinned:.2f}x",
        f"- CPU: the 2 workers spent {cpu2 / cpu1:.2f}x the CPU of 1 (CPU-bound speedup {2 * cpu1 / cpu2:.2f}x, "
        f"{2 * work1 / work2:.2f}x without the idle workers' own CPU); bound from the pairs' own CPU "
        f"{statistics.median(bounds) if bounds else float('nan'):.2f}x (a lone worker kept "
        f"{statistics.median(helped):.2f} cores busy); 2-worker busy {' / '.join(f'{b:.0%}' for b in busy2)} of "
        f"the makespan; CPUs idle during the 2-worker run {idle_cpu(runs[2]):.2f} CPU s pinned, "
        f"{idle_cpu(runs[UNPINNED]):.2f} unpinned",
        f"- this machine's 2-process ceiling (a JPEG decode loop alone and 2 at once): "
        f"{' / '.join(f'{c:.2f}x' for c in ceilings)} before / after; the 2-worker warm speedup is "
        f"{speedup_warm / ceiling:.2f} of it",
        f"- per-core rate: {rate:.0f} steps per CPU-second ({cpu_single:.1f} CPU s for {steps_total} steps, "
        "in-process)",
        f"- S3 (moto): {requests:.0f} requests per episode of {args.steps} steps ({by_kind}), plus {creation} for the "
        "first episode of a segment (creating its arrays)",
        f"- projection for DROID ({DROID_EPISODES:,} episodes, {DROID_STEPS:,} steps, 3 cameras) on {CORES} cores: "
        f"{droid_seconds / 60:.1f} min at the measured 2-worker efficiency {efficiency:.2f}, "
        f"{droid_linear / 60:.1f} min at linear scaling ({DROID_STEPS / rate / 3600:.1f} CPU-hours; conversion "
        "only, no S3 or input waits)",
        f"- store: {human(bytes_per_step * DROID_STEPS)} ({bytes_per_step / 1024:.1f} KiB/step) in "
        f"{int(droid_objects):,} objects ({CORES} shards x {math.ceil(per_shard / SEGMENT_EPISODES)} segments of "
        f"<= {SEGMENT_EPISODES} episodes); {droid_requests / 1e6:.1f} M S3 requests, "
        f"{droid_requests / droid_linear:.0f}/s across the cluster at linear scaling",
    ]
    body = report.table(header, rows) + "\n\n" + "\n".join(notes)
    report.emit(args, "scale", "Conversion scaling (bench_scale.py)", body)


if __name__ == "__main__":
    main()
