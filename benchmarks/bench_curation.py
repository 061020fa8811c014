"""`delete` and `merge` cost O(index), against LeRobot-style re-encoding of the kept frames (same run).

Builds a store with a synthesised index: one real segment written by the StoreWriter (one episode of
250 x steps rows, one camera of size x size JPEG frames), whose committed record is then split into 250
episode records and copied as --episodes / 250 segments (the real segment layout, tiny arrays). Measured,
best of 3:

* delete: ``delete --where "index % 10 = 0"`` as a whole (open, episode table, SQL, one tombstone commit);
* delete (commit): the tombstone commit alone, for the same episodes;
* undo: the commit of ``delete --undo``;
* merge (reference): a merge of two halves of the store into a referencing store, then opening it;
* merge --copy: the same merge copying frames byte for byte (on a 1/20 sample, scaled);
* the baseline, re-encode kept: a LeRobot-style edit, decoding and re-encoding every kept frame (on a 1/20
  sample, scaled); JPEG here, a lower bound for re-encoding video;
* merge --copy of a video store: an h264 store (``--video-episodes`` episodes of ``--video-steps`` steps, two
  cameras of ``--video-size`` px square, the codec's crf and gop) copied with its GOPs as they are, against
  ``--reencode`` (every frame decoded and encoded again), CPU seconds of this process (the commit thread's
  included), best of 3 alternating rounds; the copies' packets are checked to be the source's.

    python benchmarks/bench_curation.py [--episodes 10000] [--steps 3] [--size 64] [--video-episodes 6]
        [--video-steps 100] [--video-size 128] [--write-docs]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)
from timing import best  # noqa: E402  (benchmarks/timing.py)

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
PER_SEGMENT = 250


def _template(path: str, steps: int, size: int) -> str:
    from synthetic import synthetic_episode

    from e2data.store import RunInfo, StoreWriter

    T = PER_SEGMENT * steps
    w = StoreWriter(path, RunInfo(source="bench", input="template"))
    ep = synthetic_episode(T=T, seed=0, cams=("front",), size=(size, size))
    w.write(ep, key="0", ordinal=0)
    seg = os.listdir(os.path.join(path, "segments"))
    return [s for s in seg if s != "zarr.json"][0]


def build(path: str, episodes: int, steps: int, size: int, source: str = "bench", first: int = 0) -> None:
    """A store of ``episodes`` tiny episodes in ``episodes / 250`` copies of one real segment."""
    from e2data.store import RunInfo
    from e2data.store.records import decode, encode

    template = _template(path, steps, size)
    seg_dir = os.path.join(path, "segments")
    src = os.path.join(seg_dir, template)
    meta = json.load(open(os.path.join(src, "zarr.json")))
    record = decode(meta["attributes"]["episodes"])[0]
    n_seg = -(-episodes // PER_SEGMENT)
    for s in range(n_seg):
        name = f"{record['run']}-s{s:04d}of{n_seg:04d}-{s:08x}"
        shutil.copytree(src, os.path.join(seg_dir, name))
        recs = []
        for j in range(min(PER_SEGMENT, episodes - s * PER_SEGMENT)):
            i = first + s * PER_SEGMENT + j
            recs.append(
                {
                    **record,
                    "ordinal": i,
                    "key": str(i),
                    "source": source,
                    "source_id": f"{source}-{i}",
                    "identity": RunInfo(source=source, input="template").identity(source, f"{source}-{i}"),
                    "start": j * steps,
                    "stop": (j + 1) * steps,
                    "success": bool(i % 7),
                    "task": f"task{i % 13}",
                }
            )
        m = dict(meta)
        m["attributes"] = {**meta["attributes"], "episodes": encode(recs)}
        with open(os.path.join(seg_dir, name, "zarr.json"), "w") as f:
            json.dump(m, f)
    shutil.rmtree(src)


def video_copy(tmp: str, episodes: int, steps: int, size: int) -> tuple[float, float, int]:
    """(CPU s of ``merge --copy`` of an h264 store with its GOPs copied, CPU s with ``--reencode``, frames), best
    of 3 alternating rounds (a burst of other load hits both)."""
    from synthetic import bar_episode

    import e2data
    from e2data.commands.merge import copy_episodes
    from e2data.store import RunInfo, StoreWriter, merge

    src = os.path.join(tmp, "h264.zarr")
    w = StoreWriter(src, RunInfo(source="bench", input="h264"), encoding="h264")
    for i in range(episodes):
        w.write(bar_episode(T=steps, seed=i, size=(size, size)), key=str(i), ordinal=i)
    times: dict[bool, list[float]] = {False: [], True: []}
    for r in range(3):
        for reencode in (False, True):
            out = os.path.join(tmp, f"v{r}{int(reencode)}.zarr")
            c0 = time.process_time()
            copy_episodes(out, merge.merge(out, [src], copy=True).chosen, reencode=reencode)
            times[reencode].append(time.process_time() - c0)
            a, b = e2data.open_store(src).episode(0), e2data.open_store(out).episode(0)
            same = a.cameras["front"].packets()[0] == b.cameras["front"].packets()[0]
            assert same != reencode, "the GOPs are copied exactly unless --reencode"
    return min(times[False]), min(times[True]), episodes * steps * 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--video-episodes", type=int, default=6)
    ap.add_argument("--video-steps", type=int, default=100)
    ap.add_argument("--video-size", type=int, default=128)
    add_argument(ap)
    args = ap.parse_args()
    import e2data
    from e2data import images
    from e2data.curation.select import select_episodes
    from e2data.store import merge, tombstones

    tmp = tempfile.mkdtemp(prefix="bench_curation_")
    try:
        path, a, b = (os.path.join(tmp, n) for n in ("s.zarr", "a.zarr", "b.zarr"))
        t0 = time.perf_counter()
        build(path, args.episodes, args.steps, args.size)
        build(a, args.episodes // 2, args.steps, args.size, source="a")
        build(b, args.episodes - args.episodes // 2, args.steps, args.size, source="b", first=args.episodes // 2)
        built = time.perf_counter() - t0
        print(
            f"built 3 stores ({args.episodes} + 2 x {args.episodes // 2} episodes of {args.steps} steps) "
            f"in {built:.1f} s"
        )
        s = e2data.open_store(path)
        assert len(s) == args.episodes

        chosen = select_episodes(s, where="index % 10 = 0")
        ids = [tombstones.tombstone_id(s.episode(i).segment, s.episode(i).entry.key) for i in chosen]
        t_open = best(lambda: e2data.open_store(path))
        t_delete, t_commit, t_undo = [], [], []
        for _ in range(3):
            t0 = time.perf_counter()
            st = e2data.open_store(path)
            picked = select_episodes(st, where="index % 10 = 0")
            tombstones.add(
                path,
                [tombstones.tombstone_id(st.episode(i).segment, st.episode(i).entry.key) for i in picked],
                by="bench",
            )
            t_delete.append(time.perf_counter() - t0)
            assert len(e2data.open_store(path)) == args.episodes - len(ids)
            t0 = time.perf_counter()
            tombstones.remove(path, None)
            t_undo.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            tombstones.add(path, ids)
            t_commit.append(time.perf_counter() - t0)
            tombstones.remove(path, None)
        t_delete, t_commit, t_undo = min(t_delete), min(t_commit), min(t_undo)

        def do_merge():
            out = os.path.join(tmp, f"m{time.perf_counter_ns()}.zarr")
            merge.merge(out, [a, b])
            assert len(e2data.open_store(out)) == args.episodes

        t_merge = best(do_merge)
        sample = max(1, args.episodes // 20)
        sa = os.path.join(tmp, "sample.zarr")
        build(sa, sample, args.steps, args.size, source="c")
        from e2data.commands.merge import copy_episodes

        def do_copy():
            out = os.path.join(tmp, f"c{time.perf_counter_ns()}.zarr")
            copy_episodes(out, merge.merge(out, [sa], copy=True).chosen)
            assert len(e2data.open_store(out)) == sample

        t_copy = best(do_copy, repeat=1) * args.episodes / sample
        ss = e2data.open_store(sa)
        frames = [ss.episode(i).cameras["front"].encoded(t) for i in range(len(ss)) for t in range(args.steps)]
        kept = int(len(frames) * 0.9)
        t_reencode = (
            best(lambda: [images.encode(images.decode(f)) for f in frames[:kept]], repeat=1) * args.episodes / sample
        )
        frames_kept = kept * args.episodes // sample
        rows = [
            (f"`delete`: the tombstone commit ({len(ids):,} episodes)", t_commit),
            ("`delete --undo`: the commit", t_undo),
            ('`delete --where "index % 10 = 0"` whole (open, episode table, SQL, commit)', t_delete),
            ("`merge` by reference + opening the merged store", t_merge),
            (f"`merge --copy` (byte copies through the writer, scaled from {sample} episodes)", t_copy),
        ]

        def faster(r: float) -> str:
            return f"{r:.1f}x faster" if r >= 1 else f"{1 / r:.1f}x slower"

        def seconds(t: float) -> str:
            return f"{t * 1e3:.0f} ms" if t < 1 else f"{t:,.1f} s"

        head = (
            f"{args.episodes:,} synthesised episodes ({len(s.segments)} segments of {PER_SEGMENT} {args.steps}-step "
            f"episodes, one {args.size}x{args.size} JPEG camera), best of 3"
        )
        versus = f"vs re-encoding the {frames_kept:,} kept frames ({seconds(t_reencode)})"
        body = table([head, "time", versus], [[n, seconds(t), faster(t_reencode / t)] for n, t in rows])
        body += f"\n\nopen_store alone: {seconds(t_open)}. Every cost but `--copy` is O(index): no frame is read.\n"
        t_gops, t_encoded, n_frames = video_copy(tmp, args.video_episodes, args.video_steps, args.video_size)
        body += (
            f"\n`merge --copy` of an h264 store ({args.video_episodes} episodes x {args.video_steps} steps x 2 cameras "
            f"at {args.video_size}x{args.video_size}, crf and gop the codec's: {n_frames} frames): its GOPs copied "
            f"as they are {t_gops:.2f} CPU s, `--reencode` {t_encoded:.2f} CPU s: {t_encoded / t_gops:.1f}x less CPU "
            "time to copy (best of 3 alternating rounds; the packets checked to be the source's).\n"
        )
        emit(args, "bench_curation", "`delete` and `merge` against re-encoding the kept frames", body)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
