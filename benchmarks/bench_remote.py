"""Random frame reads from a store on S3: one ranged GET per frame against plain zarr slicing, same run.

Everything runs against one moto S3 server (``tests/s3_server.py``, its own process on 127.0.0.1) and one
store, written locally with the real StoreWriter and uploaded object for object; DROID-sized frames (320x180
JPEG, textured so that they compress like camera images). Per frame, interleaved rounds, best of 3:

* local pread: the local store's fast path (``CameraView.encoded``), the floor;
* S3 ranged GET: ``CameraView.encoded`` on the s3:// store, one ``cat_file(path, start, end)`` of the frame's
  bytes inside its chunk object;
* the baseline, S3 zarr slice: ``frames[offset:offset + length]`` through zarr's FsspecStore, which GETs the
  whole 1 MiB chunk to return the frame;
* S3 batched ranged: ``Store.encoded_frames`` of ``--batch`` frames at once (one ``cat_ranges``, the GETs
  concurrent on fsspec's event loop), per frame;
* loader batch: ``StoreDataset.__getitems__`` (the batch's frames in one ranged-read round) against
  ``[dataset[i] for i in batch]`` (one GET after another), per sample, decode and resize included.

moto answers one request at a time, so on this server a batch's concurrency cannot show; against a real
object store, where a GET waits 10-50 ms for its first byte, a batch costs about one round trip.

    python benchmarks/bench_remote.py [--frames 200] [--batch 32] [--episodes 6 --steps 60] [--write-docs]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)
from timing import best  # noqa: E402  (benchmarks/timing.py)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def textured_episode(seed: int, steps: int):
    """tests/synthetic.py's geometry with 320x180 frames of smooth noise (about the size of DROID's)."""
    from synthetic import synthetic_episode

    ep = synthetic_episode(T=steps, seed=seed, cams=("front", "wrist"), size=(320, 180))
    rng = np.random.default_rng(seed)
    for cam in ep.cameras.values():
        coarse = rng.integers(0, 255, size=(steps, 12, 20, 3), dtype=np.uint8)
        cam.rgb = np.stack([cv2.resize(c, (320, 180), interpolation=cv2.INTER_CUBIC) for c in coarse])
    return ep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--frames", type=int, default=200, help="random frames read per method and round")
    ap.add_argument("--batch", type=int, default=32, help="frames per batched read / samples per loader batch")
    add_argument(ap)
    args = ap.parse_args()

    from s3_server import S3Server

    import e2data
    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.store.writer import RunInfo, StoreWriter

    server = S3Server()
    old = server.apply_env()
    try:
        tmp = Path(tempfile.mkdtemp(prefix="bench_remote_"))
        local = tmp / "s.zarr"
        writer = StoreWriter(str(local), RunInfo(source="synthetic", input="bench_remote"))
        for i in range(args.episodes):
            writer.write(textured_episode(i, args.steps), key=f"ep{i}", ordinal=i)
        fs = server.filesystem()
        server.make_bucket("bench")
        fs.put(str(local), "bench/", recursive=True)
        url = "s3://bench/s.zarr"
        here, remote = e2data.open_store(local), e2data.open_store(url)

        rng = np.random.default_rng(0)
        picks = []
        for _ in range(args.frames):
            e = int(rng.integers(len(here)))
            cam = ["front", "wrist"][int(rng.integers(2))]
            picks.append((e, cam, int(rng.integers(args.steps))))
        here_cams = {(e, c): here.episode(e).cameras[c] for e, c, _ in picks}
        remote_cams = {(e, c): remote.episode(e).cameras[c] for e, c, _ in picks}
        requests = [remote_cams[e, c].frame_request(t) for e, c, t in picks]  # warms the frame indices
        for view in here_cams.values():
            view.frame_request(0)
        frames = {cam: remote.segments[0].array(f"cameras/{cam}/frames") for cam in ("front", "wrist")}
        chunk = int(frames["front"].chunks[0])
        sizes = [n for _, _, n in requests]
        expected = [here_cams[e, c].encoded(t) for e, c, t in picks]
        assert remote.encoded_frames([(remote_cams[e, c], t) for e, c, t in picks]) == expected

        def pread():
            for e, c, t in picks:
                here_cams[e, c].encoded(t)

        def ranged():
            for e, c, t in picks:
                remote_cams[e, c].encoded(t)

        def zarr_slice():
            for (e, c, t), (_, off, n) in zip(picks, requests):
                frames[c][off : off + n].tobytes()

        def batched():
            for i in range(0, len(picks), args.batch):
                remote.encoded_frames([(remote_cams[e, c], t) for e, c, t in picks[i : i + args.batch]])

        config = dict(cameras=["front", "wrist"], image_size=96, horizon=16, val_fraction=0.0)
        dataset = StoreDataset(DataConfig(stores=[url], **config), split="all")
        samples = [int(i) for i in rng.integers(len(dataset), size=args.batch * 4)]
        dataset.__getitems__(samples)  # warm the episode views (poses, K, targets are read once per episode)

        def loader_batched():
            for i in range(0, len(samples), args.batch):
                dataset.__getitems__(samples[i : i + args.batch])

        def loader_one_by_one():
            for i in samples:
                dataset[i]

        batch_name = f"S3 batched ranged ({args.batch}/batch)"
        methods = {"local pread": pread, "S3 ranged GET": ranged, "S3 zarr slice": zarr_slice, batch_name: batched}
        results = {name: [] for name in methods}
        for _ in range(3):  # interleaved rounds
            for name, fn in methods.items():
                results[name].append(best(fn, 1))
        per = {name: min(ts) / len(picks) * 1e3 for name, ts in results.items()}
        loader = {
            "loader, batch via __getitems__": best(loader_batched) / len(samples) * 1e3,
            "loader, one sample after another": best(loader_one_by_one) / len(samples) * 1e3,
        }

        kib = np.mean(sizes) / 1024
        moved = {"local pread": kib, "S3 ranged GET": kib, "S3 zarr slice": chunk / 1024, batch_name: kib}
        names = {
            "local pread": "local `pread` (the floor)",
            "S3 ranged GET": "S3 ranged GET (`CameraView.encoded`)",
            "S3 zarr slice": "S3 plain zarr slice of the same bytes (the baseline)",
            batch_name: f"S3 batched ranged GETs, {args.batch} per `cat_ranges`",
        }
        ranged = per["S3 ranged GET"]
        rows = [
            [
                names[name],
                f"{ms:.3f}",
                "-" if name == "local pread" else f"{ms / ranged:.2f}x",
                f"{moved[name]:.0f} KiB",
            ]
            for name, ms in per.items()
        ]
        head = f"{len(picks)} random frames, 320x180 JPEG at {kib:.0f} KiB, best of 3 interleaved rounds"
        body = table([head, "ms/frame", "vs ranged GET", "bytes moved per frame"], rows)
        one, batch = loader["loader, one sample after another"], loader["loader, batch via __getitems__"]
        body += (
            f"\n\nThe loader: a batch of {args.batch} samples via `__getitems__` {batch:.1f} ms/sample against "
            f"{one:.1f} ms/sample one sample after another ({one / batch:.2f}x faster). The ranged GET is "
            f"{per['S3 zarr slice'] / ranged:.1f}x faster than the zarr slice and moves {chunk / 1024 / kib:.0f}x "
            f"fewer bytes ({chunk // 1024} KiB chunks, moto S3 on 127.0.0.1).\n"
        )
        emit(args, "bench_remote", "Frames from S3: one ranged GET against plain zarr slicing", body)
    finally:
        server.stop()
        S3Server.restore_env(old)


if __name__ == "__main__":
    main()
