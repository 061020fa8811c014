"""Throughput of `e2data convert droid` against the bare cost of decoding and re-encoding its JPEG frames.

Both are measured in this run on the same frames, in steps per CPU-second ("per core": process CPU time
over all threads, so TF's parallel parsing is charged in full):

* conversion: ``run_conversion`` with the DROID converter (tf.data read + parse, geometry, zarr writes of
  the source JPEG bytes, targets), into a fresh store;
* converter alone: ``DroidConverter.episodes`` into normalised Episodes, without the store writer;
* read only: iterating the converter's tf.data pipeline (records parsed to numpy, nothing else);
* baseline: for every step, cv2-decode the three 320x180 JPEG frames and re-encode them at quality 95,
  which is what a converter that did not keep the source bytes would at least have to do;
* durable commits: the same conversion with ``--no-fsync`` (``run_conversion(durable=False)``) in every round,
  in alternating order: the durable conversion's throughput over it (wall and CPU) and the cost per episode;
  then the ``--no-fsync`` store flushed once (``store.durable.sync_tree``: its bytes on the disk, no order).

Without ``--input`` a DROID-format RLDS dataset is written first (tests/droid_fixtures.py, not timed).

Profile of the store writer (issue 15; cProfile of ``StoreWriter.write`` on 20-step synthetic episodes, then
this benchmark): before, every episode made one zarr call per array (16-19 round trips through zarr's event
loop thread, each a chunk read + decode + encode + atomic write), re-opened every array by path (a
``zarr.json`` read each), read ``frame_index`` back to find where the frames end, and committed with
``Group.update_attributes``, which re-encodes the segment's whole record list with Python's indenting JSON
encoder (42 ms at 60 records, growing with the segment). Now the segment keeps its array handles and the
frame end in memory, all of an episode's arrays are written in one batched zarr call, and the commit
writes ``zarr.json`` itself with only the new record serialised (``writer._Segment.commit``): 3-camera
synthetic episodes 122 -> 55 CPU ms each; here (12 x 30-step DROID episodes, same data, both runs on the
same loaded machine) the writer's share fell from 144 to 81 CPU ms per episode and conversion / converter
alone rose from 0.24x to 0.31x.

Second profile (py-spy --threads on ``StoreWriter.write`` alone, 12 x 30-step episodes held in memory): what
was left ran in zarr's event loop thread, in ``Array.__setitem__``'s read-modify-write of every array's
partly filled last chunk: read it back, decode, merge, compare the whole chunk with the fill value
(``NDBuffer.all_equal``, 26 % of the writer, most of it on the 1 MiB frame chunks) and re-encode; then
zstd level 3 on the 256 x 32 x 10 targets chunks (3.7 ms each, level 1: 1.3 ms for 2.5 % more bytes), and
creating a segment's 22 arrays (each ``create_array`` checks and writes every parent group: 190 ms per
segment). Now the writer owns its segments' chunks (``store.append.ChunkAppender``): it keeps each array's
last chunk in memory and stores whole encoded chunks, byte for byte what zarr writes, without reading any
back; targets use zstd level 1; a segment's documents are built by zarr in memory and written in two
batches (``arrays.create_group``); a local store's chunk files are written by a few threads (zarr's
LocalStore makes one thread hop per file). 12 x 30 steps, 3 runs on the loaded machine (load average ~8):
conversion / converter alone 0.63x, 0.70x, 0.63x (was 0.31x), the writer 19-29 CPU ms per episode (was 81).
12 x 150 steps, 2 runs: 0.58x and 0.60x (writer 49-60 ms per episode): what is left grows with the steps
(py-spy: the targets 27 % of the writer, the frames' crc32 20 %, chunk encoding 17 %, joining frame bytes
10 %), so the 0.7x goal is met only for short episodes.

Third profile (cProfile of ``StoreWriter.write`` on the 12 x 150-step episodes held in memory, 56.7 CPU ms
per episode under the profiler): ``action_spaces.encode`` 16 ms per episode (three 3x3 products per camera, one
on a transposed view, which numpy's matmul runs in a slow loop, and an einsum), the frames' ``zlib.crc32``
9.6 ms (zlib 1.2.13: 1.3 GB/s), chunk encoding 14 ms, the frame join 4-6 ms. Now every camera's targets are
one call (``targets.chunk`` on (C,T,4,4) poses: the world delta R*_be R_be^T, camera-independent, is
multiplied once; factors made contiguous; translation as a matmul; 3.5x faster, within 1e-15 of before) and
the crc32 is ISA-L's (``isal``, the same CRC-32, 22 GB/s in cache): under the profiler 31.5 ms per episode,
encode 5.5 ms, crc32 3.6 ms. Without the profiler, writer alone, 2 interleaved runs each of 3 x 12 episodes:
39-45 CPU ms per episode (was 44-57). This benchmark on the shared 2-core machine (load average 3-5, other
engineers' work) spreads more than that gain: 12 x 150 steps, 4 runs: 0.63x, 0.58x, 0.75x, 0.57x (the
writer 24-50 ms per episode); the previous writer in the same sessions 0.52x, 0.53x, 0.66x (35-57 ms);
12 x 30 steps: 0.66x, 0.47x, 0.61x, 0.61x (20-38 ms). What is left at 150 steps: writing the chunk files
(the worker threads, ~13 ms per episode: each episode rewrites the partly filled 1 MiB frame chunk and
256-row targets chunk it ends in), zstd of the targets chunks (~5 ms), the frame join.

Fourth profile (the writer alone on the 12 x 150-step episodes held in memory; per-phase thread CPU time
and cProfile with a CPU clock; load average 7-12): 40-45 CPU ms per episode, of which writing chunk files
~11 ms (zarr's event loop thread and the worker threads ~5 ms more), encoding chunks ~6.5 ms (zstd of the
targets: the fixture's noisy targets take 2 ms per 256-row chunk at level 1), the targets ~5.5 ms, and a
segment's first episode 105 ms (40 ms being the 22 arrays' first growth). Measured on the file system
(ext4): a chunk file replaced by rename costs ~0.2 ms of CPU whatever its size (``auto_da_alloc`` allocates
the new file's blocks at the rename), a new file ~0.5 ms per MiB, bytes written over a file in place
~0.1 ms per MiB; the partly filled 1 MiB frame chunk replaced at every commit was 3 of the 14 MiB written
per episode. Now a local store's frame bytes go into their chunk files in place (``store.append.ByteAppender``:
one ``pwritev`` of the episode's JPEG buffers per chunk file, past the committed bytes, which are never
rewritten; no join; a new chunk file is extended with zeros to the full chunk, what zarr stores), every
local file and commit is written in the calling thread (no event loop, no thread hops), arrays are created
one chunk long and grown by the writer's own metadata writes, the targets are one (6x9)@(9xH) product per
camera and step (``action_spaces.encode_steps``, 4x faster) and zstd's fast mode (-3) on the targets (on real
bridge targets 0.28 instead of 0.49 ms per chunk, 0.135 instead of 0.123 of the raw size). Writer alone:
44-49 -> 26-32 CPU ms per episode (old and new interleaved, same process set-up). This benchmark, before
(the writer of 3a8d490 on the same main) and after in the same session, load average 8-12: 12 x 150 steps
0.64x, 0.60x -> 0.71x, 0.70x (writer 46, 49 -> 31, 34 CPU ms per episode); 12 x 30 steps 0.68x -> 0.73x
(24 -> 17 ms). What is left at 150 steps: writing 11 MB of new frame pages (~5 ms, the bytes themselves),
19 chunk files replaced per episode (the partly filled chunk of every other array, ~0.2 ms each), zstd of
the targets (~2-3 ms), the frames' crc32 and Python glue.

Fifth profile (issue 15, this session; the writer alone on 12 x 150-step episodes held in memory, per-phase
thread CPU time and cProfile, load average 2-5): ~20 CPU ms per episode in ``write`` (2 of them
``Episode.normalise``, which the converter measured alone pays too): rewriting ~20 chunk files per episode
~5-6 ms (each a temporary file + rename, ~0.1-0.15 ms: the partly filled chunk of every small array, and
every fresh chunk too), the frame bytes in place ~4 ms (11 MB of new page-cache pages), zstd + crc32c of the
chunks ~3.5 ms (the fixture's noisy targets), the targets ~2 ms, the frames' crc32 ~1.5 ms, metadata growth
~1 ms (a new zarr metadata object and Python's indenting JSON encoder per doubling), and a segment's
documents ~35 ms of CPU (zarr's ``create_array`` x 25 in its event loop thread), ~3 ms per episode here.
Now a *fresh* chunk (past every row appended before: a new targets chunk, every depth frame) is written at
its key directly, without temporary file and rename (no reader reads it before its commit;
``store.append``); chunk paths are plain strings; a growth puts the rows into JSON text made once; a
segment's array documents are zarr's own, built once per process and (spec, dims) (``arrays.create_group``:
35 -> 8 ms per segment); ``StoreWriter.cpu`` times the phases. Writer alone, old (222415f) and new
interleaved, same episodes, load 3.3: 17.3, 16.1, 20.5, 18.4 -> 16.3, 13.1, 14.1, 13.5 CPU ms per episode
(a segment's first episode 30-54 -> 20-34 ms). What is left at 150 steps (ms per episode, this benchmark's
phases): files ~6-7 (frame bytes ~3.5, ~20 chunk files replaced by rename ~2.5, fresh chunks and the commit),
encode ~3.5-4, rows ~2 (the frames' crc32 and digest), targets ~2, commit ~0.7: the bytes and the atomic
replace of one partly filled chunk per array, not Python. This benchmark (``--rounds 5``, medians, two runs
each, load average 2.8-3.6): 12 x 150 steps 0.82x, 0.73x (rounds 0.55-0.86x; 13-21 ms in ``write``), 12 x 30
steps 0.70x, 0.72x, 0.74x (rounds 0.51-0.85x; 5-10 ms in ``write``, half of it the ~20 chunk files replaced
per episode, the same number whatever the episode's length). The rounds spread because the converter alone
does (47-68 CPU ms per 150-step episode in one run: TF's threads on cores shared with other work), while the
phases in ``write`` stay put; the ratio of the least CPU of each over the rounds: 0.71x (150 steps), 0.67-0.69x
(30 steps).

Each round prints the ratio by CPU and by wall time, the writer's CPU per episode (the conversion's CPU minus
the converter's) and its phases inside ``StoreWriter.write``; the median of the rounds is the figure.

    .venv/bin/python benchmarks/bench_droid.py                      # 12 x 150 steps, 5 rounds
    .venv/bin/python benchmarks/bench_droid.py --steps 30 --rounds 5
    .venv/bin/python benchmarks/bench_droid.py --episodes 6 --steps 100
    .venv/bin/python benchmarks/bench_droid.py --input ~/tensorflow_datasets/droid_100/1.0.0 --limit 20
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

from timing import load, print_rounds, timed  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--input", help="an existing DROID RLDS directory (default: write a fixture dataset)")
    ap.add_argument("--calibration-dir", help="calibration release directory for --input")
    ap.add_argument("--episodes", type=int, default=12, help="fixture episodes")
    ap.add_argument("--steps", type=int, default=150, help="steps per fixture episode")
    ap.add_argument("--limit", type=int, default=None, help="convert only the first N episodes of --input")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of converter alone + conversion, alternating")
    args = ap.parse_args()

    from e2data import profiling
    from e2data.converters import make_converter
    from e2data.converters.droid import CAMERAS as DROID_CAMERAS
    from e2data.pipeline import run_conversion

    tmp = Path(tempfile.mkdtemp(prefix="bench_droid_"))
    try:
        if args.input:
            data, calib = args.input, args.calibration_dir
        else:
            import droid_fixtures

            eps = [
                droid_fixtures.FixtureEpisode(
                    f"e{i}", T=args.steps, seed=i, texture=True, timestamp_dir=f"Mon_Jan__1_10:00:{i:02d}_2024"
                ).build()
                for i in range(args.episodes)
            ]
            data = str(droid_fixtures.write_droid_rlds(tmp / "tfds", eps, version="1.0.1", name="droid", num_shards=2))
            calib = str(droid_fixtures.write_release(tmp / "release", eps))
        opts = dict(input=data, calibration_dir=calib)
        sel = slice(0, args.limit)

        # Warm up TF (graph tracing, thread pools) on one episode so that neither measurement pays for it.
        run_conversion(make_converter("droid", **opts), str(tmp / "warm.zarr"), episodes=slice(0, 1))

        conv = make_converter("droid", **opts)
        ordinals = [it.ordinal for it in conv.items()[sel]]
        examples, w_read, c_read = timed(
            lambda: [
                ex
                for _, ex in conv.rlds.examples(
                    ordinals, select=conv._select, skip_decoding=[f"steps/observation/{k}" for k in DROID_CAMERAS]
                )
            ]
        )
        steps = sum(len(ex["observation"]["cartesian_position"]) for ex in examples)
        frames = [
            bytes(b)
            for ex in examples
            for k in ("exterior_image_1_left", "exterior_image_2_left", "wrist_image_left")
            for b in ex["observation"][k]
        ]

        def translate():  # the converter alone: read, parse, geometry, Episode checks; no store
            n = 0
            for item, ep in make_converter("droid", **opts).episodes(conv.items()[sel]):
                n += len(ep.normalise())
            return n

        def convert(name: str, durable: bool = True):
            """(report, wall, cpu) of one conversion into a new store; --no-fsync: (report, wall, cpu, the wall
            seconds of flushing the whole store once afterwards)."""
            from e2data.store.durable import sync_tree

            out = timed(
                lambda: run_conversion(make_converter("droid", **opts), str(tmp / name), episodes=sel, durable=durable)
            )
            assert out[0].written == len(ordinals), out[0].failed
            if not durable:
                out = (*out, timed(lambda: sync_tree(str(tmp / name)))[1])
            shutil.rmtree(tmp / name)
            return out

        rounds = []  # (converter alone (n, wall, cpu), conversion (report, wall, cpu), load, writer phases)
        scratch = []  # per round: the same conversion with --no-fsync (durable=False)
        waits = []  # per round: the durable conversion's commits (store/durable.py's durable-commit events)
        for r in range(args.rounds):
            alone = timed(translate)
            if r % 2:  # the two conversions in alternating order
                scratch.append(convert(f"scratch{r}.zarr", durable=False))
            profile = profiling.enable(children=False)  # the writer's phases of this conversion
            converted = convert(f"store{r}.zarr")
            profiling.disable()
            rounds.append((alone, converted, load(), dict(profile.phases)))
            waits.append([e for e in profile.events if e["name"] == "durable-commit"])
            if not r % 2:
                scratch.append(convert(f"scratch{r}.zarr", durable=False))

        def recode():
            for b in frames:
                img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
                ok, _ = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])

        _, w_base, c_base = timed(recode)

        (n_tr, w_tr, c_tr), (report, w_conv, c_conv), _, _ = rounds[-1]
        rows = [
            ("conversion (e2data convert droid)", report.steps, w_conv, c_conv),
            ("  converter alone (read + translate, no store)", n_tr, w_tr, c_tr),
            ("  read + parse only (tf.data)", steps, w_read, c_read),
            ("baseline: decode + re-encode 3 JPEGs/step", steps, w_base, c_base),
        ]
        kb = sum(map(len, frames)) / len(frames) / 1024
        print(
            f"DROID benchmark: {len(ordinals)} episodes, {steps} steps, {len(frames)} frames of 320x180, "
            f"{kb:.1f} KiB/frame ({data}); {load()}"
        )
        print(f"{'(last round)':45s} {'steps/s/core':>13s} {'steps/s wall':>13s} {'cpu s':>8s}")
        for name, n, w, c in rows:
            print(f"{name:45s} {n / c:13.1f} {n / w:13.1f} {c:8.2f}")
        print_rounds(rounds, len(ordinals))
        print_durable_cost([c for _, c, _, _ in rounds], scratch, waits)
        ratio = (report.steps / c_conv) / (steps / c_base)
        print(
            f"ratio conversion / baseline (steps per core-second): {ratio:.2f}x "
            f"({'faster' if ratio >= 1 else 'slower'} than only decoding + re-encoding the frames)"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def print_durable_cost(durable: list[tuple], scratch: list[tuple], waits: list[list[dict]]) -> None:
    """Per round and as the median: the durable conversion's steps/s over the ``--no-fsync`` one's (wall time:
    a flush waits for the disk; and CPU), the wall ms per episode that durability adds, the wall ms its commits
    spent on the disk (``durable-commit`` events, on the commit threads, overlapping the next episode) with the
    files and folders flushed per commit, and the ``--no-fsync`` store's one flush at the end (the same bytes
    on the disk without the per-commit order). Issue 29's goal: durable commits cost <= 10 % of the
    throughput (>= 0.90x by wall)."""
    import statistics

    wall, cpu, extra, waited, once = [], [], [], [], []
    for i, ((report, w_d, c_d), (_, w_s, c_s, w_sync), commits) in enumerate(zip(durable, scratch, waits)):
        n = max(report.written, 1)
        wall.append(w_s / w_d)
        cpu.append(c_s / c_d)
        extra.append((w_d - w_s) / n * 1000)
        waited.append(sum(e["seconds"] for e in commits) / n * 1000)
        once.append(w_sync / n * 1000)
        files = statistics.median(e["files"] for e in commits) if commits else 0
        folders = statistics.median(e["folders"] for e in commits) if commits else 0
        print(
            f"round {i + 1}: durable / --no-fsync {wall[-1]:.2f}x by wall, {cpu[-1]:.2f}x by CPU; "
            f"{extra[-1]:+.1f} wall ms per episode; commits on the disk {waited[-1]:.1f} ms per episode "
            f"(median {files:.0f} files and {folders:.0f} folders flushed per commit); the --no-fsync store "
            f"flushed once: {once[-1]:.1f} ms per episode"
        )
    print(
        f"durable commits: throughput durable / --no-fsync, median of {len(wall)}: {statistics.median(wall):.2f}x by "
        f"wall time ({statistics.median(cpu):.2f}x by CPU), {statistics.median(extra):+.1f} wall ms per episode; "
        f"commits on the disk {statistics.median(waited):.1f} ms per episode; the --no-fsync store flushed once "
        f"{statistics.median(once):.1f} ms per episode"
    )


if __name__ == "__main__":
    main()
