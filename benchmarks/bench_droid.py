"""Throughput of `e2data convert droid` against the converter alone and against decoding and re-encoding its
JPEG frames, in the same run.

Steps per CPU-second ("per core": process CPU time over all threads, so TF's parallel parsing is charged in
full), each measured after a warm-up on one episode:

* conversion: ``run_conversion`` with the DROID converter (tf.data read + parse, geometry, the source JPEG
  bytes kept, targets, the store writer), into a fresh store;
* the baseline, converter alone: ``DroidConverter.episodes`` into normalised Episodes, without the store
  writer. Conversion / converter alone is what the store writer costs (goal: >= 0.7x). The two alternate
  for ``--rounds`` rounds; the median ratio is the figure, with the range and the ratio of the least CPU
  each took over the rounds (contention on a shared machine only adds CPU time);
* read only: iterating the converter's tf.data pipeline (records parsed to numpy, nothing else);
* a second baseline: for every step, cv2-decode the three 320x180 JPEG frames and re-encode them at quality 95,
  which is what a converter that did not keep the source bytes would at least have to do;
* durable commits: the same conversion with ``--no-fsync`` (``run_conversion(durable=False)``) in every round,
  in alternating order: the durable conversion's throughput over it (wall and CPU) and the cost per episode;
  then the ``--no-fsync`` store flushed once (``store.durable.sync_tree``: its bytes on the disk, no order).

Each round also prints the writer's CPU per episode (the conversion's CPU minus the converter's) and its
phases inside ``StoreWriter.write`` (``e2data.profiling``, which the benchmark enables). Without ``--input`` a
DROID-format RLDS dataset is written first (tests/droid_fixtures.py, not timed).

    python benchmarks/bench_droid.py [--write-docs]          # 12 x 150 steps, 5 rounds
    python benchmarks/bench_droid.py --steps 30 --rounds 5
    python benchmarks/bench_droid.py --input ~/tensorflow_datasets/droid_100/1.0.0 --limit 20
    python benchmarks/bench_droid.py --episodes 2 --steps 10 --rounds 1   # smoke run
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)
from timing import load, print_rounds, timed  # noqa: E402


def ratio_tables(rounds, rows) -> str:
    """The rounds' conversion / converter alone ratios (median, range, least CPU of each) and the last round's
    rates, as Markdown. ``rounds``: (converter alone (steps, wall, cpu), conversion (report, wall, cpu), load)."""
    cpu = sorted((r.steps / c) / (n / ct) for (n, _, ct), (r, _, c), _ in rounds)
    wall = sorted((r.steps / w) / (n / wt) for (n, wt, _), (r, w, _), _ in rounds)
    least = (rounds[0][1][0].steps / min(c for _, (_, _, c), _ in rounds)) / (
        rounds[0][0][0] / min(c for (_, _, c), _, _ in rounds)
    )
    ratios = [
        [f"median of {len(rounds)} rounds", f"{statistics.median(cpu):.2f}x", f"{statistics.median(wall):.2f}x"],
        ["range over the rounds", f"{cpu[0]:.2f}x-{cpu[-1]:.2f}x", f"{wall[0]:.2f}x-{wall[-1]:.2f}x"],
        ["least CPU of each over the rounds", f"{least:.2f}x", ""],
    ]
    rates = [[name.strip(), f"{n / c:,.0f}", f"{n / w:,.0f}", f"{c:.2f}"] for name, n, w, c in rows]
    return (
        table(["conversion / converter alone", "steps per CPU-second", "steps per wall second"], ratios)
        + "\n\n"
        + table(["last round", "steps per CPU-second", "steps per wall second", "CPU s"], rates)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--input", help="an existing DROID RLDS directory (default: write a fixture dataset)")
    ap.add_argument("--calibration-dir", help="calibration release directory for --input")
    ap.add_argument("--episodes", type=int, default=12, help="fixture episodes")
    ap.add_argument("--steps", type=int, default=150, help="steps per fixture episode")
    ap.add_argument("--limit", type=int, default=None, help="convert only the first N episodes of --input")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of converter alone + conversion, alternating")
    add_argument(ap)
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
        body = ratio_tables(rounds, rows) + (
            f"\n\n{len(ordinals)} DROID-format episodes, {steps} steps, 3 cameras of 320x180 JPEG ({kb:.1f} KiB per "
            f"frame). The conversion is {ratio:.2f}x the bare decode + re-encode of the same frames (they are kept, "
            "not re-encoded). Goal: >= 0.7x the converter alone.\n"
        )
        title = "`convert droid` against the converter alone and a decode + re-encode of its frames"
        emit(args, "bench_droid", title, body)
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
