"""Video-coded stores (``--image-format av1|h264``) against the JPEG store and LeRobot's export, in one run, on
the same episodes.

Data (real frames only):

* ``metaworld``: Meta-world renders (``--task``, ``--episodes`` episodes, cameras corner, corner2 and
  gripperPOV at ``--size`` px), converted once losslessly (PNG): the source frames. The JPEG (quality 95) and
  video stores are ``curate`` copies of it (the conversion path: ``converters/store.py`` and the writer).
* ``bridge``: the real BridgeData V2 episodes in ``tests/data/bridge_dataset`` (25 episodes of 10 steps, four
  64x64 JPEG cameras), converted with the shipped ``bridge`` spec: its JPEG store keeps the source's bytes, the
  source frames are their decode.

Per store (one row each):

* bytes/frame: the frames' stored bytes (``frame_index`` lengths) per frame; LeRobot: the MP4 files of
  ``export lerobot`` at its defaults (libsvtav1, yuv420p, crf 30, g=2, preset 12) per frame, exported from the
  source store;
* PSNR (dB, over all frames) and SSIM (luma, 11x11 Gaussian window, sigma 1.5, mean over frames) against the
  source frames;
* random read: ``CameraView.frame(t)`` at ``--reads`` random (episode, camera, step) picks, the GOP cache
  emptied before each read (the uncached cost: one range read, crc32s, decodes from the keyframe), as CPU
  microseconds per frame, and its ratio to ``cv2`` decoding the same frames' JPEG bytes (in memory, JPEG
  store) in the same run;
* loader: ``StoreDataset.__getitems__`` at ``--image-size`` px on the same random batches (one process), as
  samples per CPU second and its ratio to the JPEG store's: with the default GOP cache, and with no GOP kept
  from one batch to the next (the cost for a store much larger than the cache).

CPU time (``time.process_time``) rather than wall time: the decoders run on one thread, and CPU seconds do not
count the other processes of a shared machine. ``--sweep`` adds the measurement behind the defaults (crf and
gop): bytes, PSNR and random-read cost of each codec at a few crf values (gop 8) and gop values (default crf).

    python benchmarks/bench_video.py [--write-docs]
    python benchmarks/bench_video.py --episodes 2 --size 128 --reads 100 --batches 4 --no-bridge   # smoke run
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import av  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)

ROOT = Path(__file__).resolve().parents[1]
BRIDGE = ROOT / "tests" / "data" / "bridge_dataset" / "1.0.0"
SWEEP_CRF = {"av1": (20, 25, 30, 35, 40), "h264": (18, 23, 28, 33)}
SWEEP_GOP = (2, 4, 8, 16, 32)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM (Wang et al. 2004) of the luma of two (H,W,3) uint8 RGB images: 11x11 Gaussian window, sigma
    1.5, C1 = (0.01 * 255)^2, C2 = (0.03 * 255)^2."""
    x = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float64)
    y = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY).astype(np.float64)

    def blur(z):
        return cv2.GaussianBlur(z, (11, 11), 1.5)

    mx, my = blur(x), blur(y)
    vx, vy, cxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(s.mean())


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def source_frames(path: str) -> dict[str, np.ndarray]:
    """camera -> (sum T, H, W, 3) the store's frames, episodes in store order."""
    import e2data

    s = e2data.open_store(path)
    cams = list(s.episode(0).cameras)
    return {c: np.concatenate([ep.cameras[c].rgb for ep in s]) for c in cams}


def convert_metaworld(path: Path, args) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    conv = make_converter(
        "metaworld",
        tasks=[args.task],
        episodes=args.episodes,
        cameras=["corner", "corner2", "gripperPOV"],
        size=args.size,
        max_steps=args.max_steps,
        steps_after_success=8,
    )
    r = run_conversion(conv, str(path), encoding="png")
    print(f"metaworld source {path}: {r.summary()}", file=sys.stderr)


def convert_bridge(path: Path) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    r = run_conversion(make_converter("rlds", input=str(BRIDGE), spec="bridge"), str(path))
    print(f"bridge source {path}: {r.summary()}", file=sys.stderr)


def curate(src: Path, out: Path, encoding: str, crf=None, gop=None) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    r = run_conversion(make_converter("store", input=str(src)), str(out), encoding=encoding, crf=crf, gop=gop)
    assert not r.failed, r.failed


def frame_bytes(path: Path) -> tuple[int, int]:
    """(stored frame bytes, frames) of a store."""
    import e2data

    s = e2data.open_store(path)
    total = frames = 0
    for ep in s:
        for c in ep.cameras:
            fi = ep._seg.frame_index(c)[ep.entry.start : ep.entry.stop]
            total, frames = total + int(fi[:, 1].sum()), frames + len(fi)
    return total, frames


def quality(frames: dict[str, np.ndarray], source: dict[str, np.ndarray]) -> tuple[float, float]:
    got = np.concatenate([frames[c] for c in source])
    want = np.concatenate([source[c] for c in source])
    step = max(1, len(got) // 400)  # SSIM on at most ~400 frames
    return psnr(got, want), float(np.mean([ssim(a, b) for a, b in zip(got[::step], want[::step])]))


def lerobot_export(src: Path, out: Path) -> tuple[int, dict[str, np.ndarray]]:
    """(MP4 bytes, camera -> decoded frames in episode order) of ``export lerobot`` at its defaults."""
    import e2data
    from e2data.export.lerobot import ExportOptions, export_lerobot

    export_lerobot(e2data.open_store(src), out, ExportOptions())
    mp4s = sorted(out.glob("videos/**/*.mp4"))
    frames: dict[str, list] = {}
    for f in mp4s:  # videos/observation.images.<camera>/chunk-000/file-000.mp4, files in order
        cam = f.parts[-3].removeprefix("observation.images.")
        with av.open(str(f)) as c:
            frames.setdefault(cam, []).extend(fr.to_ndarray(format="rgb24") for fr in c.decode(video=0))
    return sum(f.stat().st_size for f in mp4s), {c: np.stack(v) for c, v in frames.items()}


def picks(path: Path, n: int, seed: int) -> list[tuple[int, str, int]]:
    import e2data

    s = e2data.open_store(path)
    rng = np.random.default_rng(seed)
    eps = [(i, list(ep.cameras), len(ep)) for i, ep in enumerate(s)]
    out = []
    for _ in range(n):
        i, cams, T = eps[int(rng.integers(len(eps)))]
        out.append((i, cams[int(rng.integers(len(cams)))], int(rng.integers(T))))
    return out


def best(fn, rounds: int) -> float:
    """The least CPU seconds of ``rounds`` calls of ``fn``."""
    times = []
    for _ in range(rounds):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


def random_read_us(path: Path, chosen, rounds: int) -> float:
    """CPU microseconds per ``CameraView.frame(t)``, the GOP cache emptied before each read (best round)."""
    import e2data
    from e2data.store import video

    s = e2data.open_store(path)
    cams = {(i, c): s.episode(i).cameras[c] for i, c, _ in chosen}
    for (i, c), cam in cams.items():  # the indexes read once (opening, not reading)
        cam.frame(0)

    def reads():
        for i, c, t in chosen:
            video.CACHE.clear()
            cams[i, c].frame(t)

    return best(reads, rounds) / len(chosen) * 1e6


def jpeg_decode_us(jpeg_store: Path, chosen, rounds: int) -> float:
    import e2data

    s = e2data.open_store(jpeg_store)
    data = [s.episode(i).cameras[c].encoded(t) for i, c, t in chosen]

    def decodes():
        for d in data:
            cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR_RGB)

    return best(decodes, rounds) / len(chosen) * 1e6


def loader_rate(path: Path, args, cameras: list[str], cache: bool) -> float:
    """Samples per CPU second of ``StoreDataset.__getitems__`` on ``args.batches`` seeded random batches (best
    of ``args.rounds`` passes, after one that loads the episodes); without ``cache`` no decoded GOP is kept
    from one batch to the next (a store much larger than the cache)."""
    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.store import video

    video.CACHE.clear()
    limit, video.CACHE.limit = video.CACHE.limit, (video.CACHE.limit if cache else 0)
    ds = StoreDataset(
        DataConfig(
            stores=[str(path)],
            cameras=cameras[:2],
            image_size=args.image_size,
            horizon=8,
            val_fraction=0.0,
            include_uncalibrated=True,
        ),
        split="all",
    )
    rng = np.random.default_rng(1)
    batches = [rng.integers(0, len(ds), args.batch_size).tolist() for _ in range(args.batches)]

    def epoch():
        for b in batches:
            ds.__getitems__(b)

    try:
        epoch()  # the episodes' arrays loaded (not a frame cost)
        return args.batches * args.batch_size / best(epoch, args.rounds)
    finally:
        video.CACHE.limit = limit


def measure(name: str, src: Path, jpeg: Path, tmp: Path, args, rows: list, sweep: list) -> None:
    import e2data

    source = source_frames(str(src))
    cams = list(source)
    chosen = picks(src, args.reads, seed=0)
    base_us = jpeg_decode_us(jpeg, chosen, args.rounds)
    jpeg_bytes, n = frame_bytes(jpeg)
    stores = [("jpeg", "q95", jpeg)]
    for codec in ("av1", "h264"):
        out = tmp / f"{name}-{codec}.zarr"
        curate(src, out, codec)
        seg = e2data.open_store(out).segments[0].info.cameras[cams[0]]
        stores.append((codec, f"crf {seg.crf}, gop {seg.gop}", out))
    jpeg_rate = None
    for fmt, settings, path in stores:
        nbytes, frames = frame_bytes(path)
        p, q = quality(source_frames(str(path)), source)
        read = random_read_us(path, chosen, args.rounds)
        rate, cold = loader_rate(path, args, cams, cache=True), loader_rate(path, args, cams, cache=False)
        jpeg_rate = jpeg_rate or rate
        rows.append(
            [
                name,
                fmt,
                settings,
                f"{nbytes / frames:.0f}",
                f"{nbytes / jpeg_bytes:.2f}",
                f"{p:.2f}",
                f"{q:.4f}",
                f"{read:.0f}",
                f"{read / base_us:.2f}",
                f"{rate:.0f}",
                f"{rate / jpeg_rate:.2f}",
                f"{cold:.0f}",
                f"{cold / jpeg_rate:.2f}",
            ]
        )
    mp4_bytes, exported = lerobot_export(src, tmp / f"{name}-lerobot")
    p, q = quality(exported, source)
    rows.append(
        [name, "LeRobot export", "av1 crf 30, g=2", f"{mp4_bytes / n:.0f}", f"{mp4_bytes / jpeg_bytes:.2f}"]
        + [f"{p:.2f}", f"{q:.4f}", "", "", "", "", "", ""]
    )
    if not args.sweep:
        return
    from e2data.images import VIDEO_CODECS

    for codec in ("av1", "h264"):
        spec = VIDEO_CODECS[codec]
        settings = [(c, spec.gop) for c in SWEEP_CRF[codec]] + [(spec.crf, g) for g in SWEEP_GOP if g != spec.gop]
        for crf, gop in settings:
            out = tmp / f"{name}-{codec}-{crf}-{gop}.zarr"
            curate(src, out, codec, crf=crf, gop=gop)
            nbytes, frames = frame_bytes(out)
            p, _ = quality(source_frames(str(out)), source)
            read = random_read_us(out, chosen, args.rounds)
            cold = loader_rate(out, args, cams, cache=False)
            sweep.append(
                [name, codec, crf, gop, f"{nbytes / frames:.0f}", f"{p:.2f}", f"{read:.0f}", f"{read / base_us:.2f}"]
                + [f"{cold:.0f}"]
            )
            shutil.rmtree(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="button-press-topdown-v3")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--max-steps", type=int, default=80)
    ap.add_argument("--reads", type=int, default=400, help="random single-frame reads per store")
    ap.add_argument("--image-size", type=int, default=64, help="the loader's model input (px)")
    ap.add_argument("--batches", type=int, default=16)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds; the best (least CPU) is reported")
    ap.add_argument("--sweep", action="store_true", help="also measure the crf and gop settings behind the defaults")
    ap.add_argument("--no-bridge", action="store_true", help="skip the BridgeData V2 frames (needs tensorflow)")
    add_argument(ap)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_video_"))
    rows, sweep = [], []
    try:
        src = tmp / "metaworld-png.zarr"
        convert_metaworld(src, args)
        jpeg = tmp / "metaworld-jpeg.zarr"
        curate(src, jpeg, "jpeg")
        measure("metaworld", src, jpeg, tmp, args, rows, sweep)
        if not args.no_bridge:
            bridge = tmp / "bridge-jpeg.zarr"
            convert_bridge(bridge)
            measure("bridge", bridge, bridge, tmp, args, rows, sweep)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    header = [
        "data",
        "frames",
        "settings",
        "bytes/frame",
        "x JPEG bytes",
        "PSNR dB",
        "SSIM",
        "random read us (CPU)",
        "x JPEG decode",
        f"loader samples/s (CPU, {args.image_size} px)",
        "x JPEG store",
        "loader, no GOP cache",
        "x JPEG store",
    ]
    body = table(header, rows)
    body += (
        f"\n\nMeta-world: {args.task}, {args.episodes} episodes, 3 cameras at {args.size} px, against the lossless "
        "renders; bridge: 25 real BridgeData V2 episodes of 10 steps, 4 cameras at 64x64, against the decoded "
        "source JPEGs (its JPEG store holds those bytes, hence PSNR inf). Random read: the GOP cache emptied "
        "before every read; the JPEG decode is of the same frames' bytes in memory. Loader: 2 cameras, batches "
        f"of {args.batch_size}, one process; with the store's GOP cache (these small stores end up wholly in it: "
        "the figure for a store that fits the cache) and with none (each batch decodes the GOPs it needs: a "
        "store much larger than the cache); the JPEG loader decodes at a reduced DCT scale."
    )
    if sweep:
        body += "\n\nThe defaults' measurement (gop at the default crf, crf at gop 8):\n\n" + table(
            ["data", "codec", "crf", "gop", "bytes/frame", "PSNR dB", "random read us (CPU)", "x JPEG decode"]
            + ["loader, no GOP cache"],
            sweep,
        )
    emit(args, "video", "Video-coded frames (bench_video.py)", body)


if __name__ == "__main__":
    main()
