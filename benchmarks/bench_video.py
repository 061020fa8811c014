"""Video-coded stores (``--image-format av1|h264``) against the JPEG store and LeRobot's export, in one run, on
the same episodes.

Data (real frames only):

* ``metaworld``: Meta-world renders (``--task``, ``--episodes`` episodes, cameras corner, corner2 and
  gripperPOV at ``--size`` px), converted once losslessly (PNG): the source frames. The JPEG (quality 95) and
  video stores are ``curate`` copies of it (the conversion path: ``converters/store.py`` and the writer).
* ``bridge``: the real BridgeData V2 episodes in ``tests/data/bridge_dataset`` (25 episodes of 10 steps, four
  64x64 JPEG cameras), converted with the shipped ``bridge`` spec: its JPEG store keeps the source's bytes, the
  source frames are their decode.

Per store (one row each), all in one run on the same frames:

* bytes/frame: the frames' stored bytes (``frame_index`` lengths) per frame, against the JPEG store's and
  against ``export lerobot`` at LeRobot's defaults (its MP4 files: libsvtav1, yuv420p, crf 30, g=2, preset 12);
* PSNR (dB, over all frames) and SSIM (luma, 11x11 Gaussian window, sigma 1.5, mean over frames) against the
  source frames;
* random read: ``CameraView.frame(t)`` at ``--reads`` random (episode, camera, step) picks, the GOP cache
  emptied before each read (the uncached cost: one range read, crc32s, decodes from the keyframe), as CPU
  microseconds per frame, and its ratio to ``cv2`` decoding the same frames' JPEG bytes (in memory, JPEG
  store, full size) in rounds alternating with the reads; the keyframe of each pick's GOP decoded alone (the
  floor of a read);
* loader: ``StoreDataset.__getitems__`` at each ``--image-size`` on the same random batches (2 cameras, one
  process), as samples per CPU second and its ratio to the JPEG store's (which decodes JPEG at a reduced DCT
  scale): with the default GOP cache, and with no GOP kept from one batch to the next (the cost for a store
  much larger than the cache), and the packets decoded per frame (``video.DECODES``);
* against ``LeRobotDataset`` (lerobot's venv, ``.venv-lerobot`` or ``$E2DATA_LEROBOT_PYTHON``, in a
  subprocess): the same samples in the same batches on the LeRobot export, every camera at its stored size;
* conversion: ``curate`` of the lossless source into each format against the encoder alone on the same frames.

CPU time (``time.process_time``) rather than wall time: the decoders run on one thread, and CPU seconds do not
count the other processes of a shared machine. ``--sweep`` adds the measurement behind the defaults (crf and
gop): bytes, PSNR, random-read cost and the uncached loader of each codec at a few crf and gop values.

    python benchmarks/bench_video.py [--write-docs]
    python benchmarks/bench_video.py --episodes 1 --size 64 --max-steps 20 --reads 20 --batches 2 --rounds 1 \
        --image-size 32 --no-bridge   # smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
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
SWEEP_CRF = {"av1": (20, 25, 30, 35, 40), "h264": (18, 19, 20, 21, 23)}
SWEEP_GOP = (2, 3, 4, 8, 16)
# h264 encoder options other than the defaults' (each the defaults with one choice undone, and the previous
# defaults): (crf, gop or None for the defaults', options)
SWEEP_OPTIONS = (
    (17, 4, {"preset": "veryfast", "tune": "fastdecode"}),
    (None, None, {"preset": "fast", "tune": "fastdecode", "8x8dct": "0"}),
    (None, None, {"preset": "fast", "tune": "fastdecode,psnr"}),
    (None, None, {"preset": "veryfast", "tune": "fastdecode,psnr", "8x8dct": "0"}),
)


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


def random_read_us(path: Path, jpeg_store: Path, chosen, rounds: int, seconds: float = 0.0) -> tuple[float, float]:
    """(CPU microseconds per ``CameraView.frame(t)``, the GOP cache emptied before each read; CPU microseconds
    per ``cv2.imdecode`` of the same frames' JPEG bytes in memory): each the best of at least ``rounds`` rounds,
    more until ``seconds`` of wall time have passed, a round of JPEG decodes right before each round of reads, so
    that the ratio of the two compares CPU seconds spent under the same load of a shared machine (and a burst
    of the other processes' load, which lasts seconds, cannot cover every round of a small store's reads)."""
    import e2data
    from e2data.store import video

    s = e2data.open_store(path)
    cams = {(i, c): s.episode(i).cameras[c] for i, c, _ in chosen}
    for (i, c), cam in cams.items():  # the indexes read once (opening, not reading)
        cam.frame(0)
    js = e2data.open_store(jpeg_store)
    data = [np.frombuffer(js.episode(i).cameras[c].encoded(t), np.uint8) for i, c, t in chosen]

    def reads():
        for i, c, t in chosen:
            video.CACHE.clear()
            cams[i, c].frame(t)

    def decodes():
        for d in data:
            cv2.imdecode(d, cv2.IMREAD_COLOR_RGB)

    read = decode = float("inf")
    start, done = time.perf_counter(), 0
    while done < rounds or time.perf_counter() - start < seconds:
        decode = min(decode, best(decodes, 1))
        read = min(read, best(reads, 1))
        done += 1
    return read / len(chosen) * 1e6, decode / len(chosen) * 1e6


def loader_rate(path: Path, args, cameras: list[str], cache: bool, image_size: int) -> tuple[float, float]:
    """(samples per CPU second, video packets decoded per frame) of ``StoreDataset.__getitems__`` at
    ``image_size`` px on ``args.batches`` seeded random batches (best of ``args.rounds`` passes, after one that
    loads the episodes); without ``cache`` no decoded GOP is kept from one batch to the next (a store much
    larger than the cache)."""
    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.store import video

    video.CACHE.clear()
    limit, video.CACHE.limit = video.CACHE.limit, (video.CACHE.limit if cache else 0)
    config = DataConfig(
        stores=[str(path)],
        cameras=cameras,
        max_cameras=len(cameras),
        image_size=image_size,
        horizon=8,
        val_fraction=0.0,
        include_uncalibrated=True,
    )
    ds = StoreDataset(config, split="all")
    rng = np.random.default_rng(1)
    batches = [rng.integers(0, len(ds), args.batch_size).tolist() for _ in range(args.batches)]

    def epoch():
        for b in batches:
            ds.__getitems__(b)

    try:
        epoch()  # the episodes' arrays loaded (not a frame cost)
        before = video.DECODES.snapshot()[1]
        rate = args.batches * args.batch_size / best(epoch, args.rounds)
        packets = (video.DECODES.snapshot()[1] - before) / (args.rounds * args.batches * args.batch_size * len(cameras))
        return rate, packets
    finally:
        video.CACHE.limit = limit


def keyframe_us(path: Path, chosen, rounds: int) -> float:
    """CPU microseconds of decoding the keyframe of each pick's GOP alone (``video.decode`` of one packet, no
    colour conversion): the floor of a random read."""
    import e2data
    from e2data.store import video

    s = e2data.open_store(path)
    keys = []
    for i, c, t in chosen:
        cam = s.episode(i).cameras[c]
        row = cam._a + t
        first = row - int(cam._seg.gop_position(c)[row])
        keys.append((cam.encoding, cam._seg.frame_bytes(c, first)))

    def decodes():
        for codec, data in keys:
            video.decode(codec, [data])

    return best(decodes, rounds) / len(keys) * 1e6


# Runs inside the lerobot venv (it cannot import e2data): argv = dataset dir, out.json, batches, rounds.
LEROBOT_PROBE = r"""
import json, sys, time
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
torch.set_num_threads(1)
root, out, rounds = sys.argv[1], sys.argv[2], int(sys.argv[4])
batches = [[int(x) for x in b.split(",")] for b in sys.argv[3].split(";")]
ds = LeRobotDataset("e2data/bench", root=root, video_backend="torchcodec")
for i in batches[0]:
    ds[i]  # decoders opened, files mapped (not a frame cost)
best = float("inf")
for _ in range(rounds):
    t0 = time.process_time()
    for b in batches:
        for i in b:
            ds[i]
    best = min(best, time.process_time() - t0)
first = ds[batches[0][0]]
json.dump({"samples_per_cpu_s": sum(map(len, batches)) / best, "len": len(ds),
           "ee_pose": first["observation.ee_pose"].tolist(),
           "images": sorted(k for k in first if k.startswith("observation.images."))}, open(out, "w"))
"""


def lerobot_python() -> str | None:
    for candidate in (os.environ.get("E2DATA_LEROBOT_PYTHON"), str(ROOT / ".venv-lerobot/bin/python")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


def against_lerobot(python: str, export: Path, stores: list, args, tmp: Path) -> list[list]:
    """Rows (store, e2data samples/s, LeRobotDataset samples/s, ratio): every camera at its stored size (what
    ``LeRobotDataset[i]`` returns), the same (episode, step) samples in the same batches, CPU time of one
    process each (LeRobot in the lerobot venv, one torch thread); e2data with no GOP kept between batches."""
    import json
    import subprocess

    import e2data
    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.store import video

    s = e2data.open_store(stores[0][2])
    cams = list(s.episode(0).cameras)
    size = max(s.episode(0).cameras[c].width for c in cams)
    offsets = np.cumsum([0] + [len(ep) for ep in s])
    config = DataConfig(
        stores=[str(stores[0][2])],
        cameras=cams,
        max_cameras=len(cams),
        image_size=size,
        horizon=8,
        val_fraction=0.0,
        include_uncalibrated=True,
        shuffle_cameras=False,
    )
    ds = StoreDataset(config, split="all")
    rng = np.random.default_rng(2)
    ours = [rng.integers(0, len(ds), args.batch_size).tolist() for _ in range(args.batches)]
    theirs = []
    for b in ours:
        theirs.append([int(offsets[ds.locate(i)[0].episode] + ds.locate(i)[1]) for i in b])
    out = tmp / "probe.json"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_CACHE": str(tmp / "hf-cache"), "OMP_NUM_THREADS": "1"}
    arg = ";".join(",".join(map(str, b)) for b in theirs)
    cmd = [python, "-c", LEROBOT_PROBE, str(export), str(out), arg, str(args.rounds)]
    subprocess.run(cmd, check=True, env=env, stdout=sys.stderr)
    got = json.loads(out.read_text())
    entry, t = ds.locate(ours[0][0])
    want = s.episode(entry.episode).ee_pose[t].reshape(-1)
    assert np.allclose(got["ee_pose"], want, atol=1e-6), "LeRobot's first sample is not the store's"
    assert len(got["images"]) == len(cams), got["images"]
    rows = []
    for fmt, _, path in stores:
        ds = StoreDataset(dataclasses.replace(config, stores=[str(path)]), split="all")
        for b in ours:
            ds.__getitems__(b)  # the episodes' arrays loaded (not a frame cost)
        limit, video.CACHE.limit = video.CACHE.limit, 0

        def epoch(ds=ds):
            for b in ours:
                ds.__getitems__(b)

        try:
            rate = sum(map(len, ours)) / best(epoch, args.rounds)
        finally:
            video.CACHE.limit = limit
        rows.append([fmt, f"{rate:.0f}", f"{got['samples_per_cpu_s']:.0f}", f"{rate / got['samples_per_cpu_s']:.1f}"])
    return rows


def conversion_rates(src: Path, tmp: Path, source: dict[str, np.ndarray], args) -> list[list]:
    """Rows (format, conversion frames per CPU second, the encoder alone, ratio): ``curate`` of the source store
    (reading and decoding its PNG frames, encoding, writing, committing) against the encoder alone on the same
    frames in memory (``video.encode`` per episode-camera at the defaults; JPEG: ``images.encode`` per frame)."""
    import e2data
    from e2data.images import VIDEO_CODECS, encode
    from e2data.store import video

    s = e2data.open_store(src)
    streams = []
    start = 0
    for ep in s:
        streams += [source[c][start : start + len(ep)] for c in source]
        start += len(ep)
    frames = sum(len(x) for x in streams)
    rows = []
    for fmt in ("jpeg", "av1", "h264"):
        out = tmp / f"convert-{fmt}.zarr"
        t0 = time.process_time()
        curate(src, out, fmt)
        convert = frames / (time.process_time() - t0)
        shutil.rmtree(out)
        t0 = time.process_time()
        for x in streams:
            if fmt == "jpeg":
                for f in x:
                    encode(f, "jpeg", 95)
            else:
                spec = VIDEO_CODECS[fmt]
                video.encode(x, fmt, spec.crf, spec.gop)
        alone = frames / (time.process_time() - t0)
        rows.append([fmt, f"{convert:.0f}", f"{alone:.0f}", f"{convert / alone:.2f}"])
    return rows


def measure(name: str, src: Path, jpeg: Path, tmp: Path, args, out: dict) -> None:
    import e2data

    source = source_frames(str(src))
    cams = list(source)
    chosen = picks(src, args.reads, seed=0)
    jpeg_bytes, n = frame_bytes(jpeg)
    mp4_bytes, exported = lerobot_export(src, tmp / f"{name}-lerobot")
    stores = [("jpeg", "q95", jpeg)]
    for codec in ("av1", "h264"):
        path = tmp / f"{name}-{codec}.zarr"
        curate(src, path, codec)
        seg = e2data.open_store(path).segments[0].info.cameras[cams[0]]
        stores.append((codec, f"crf {seg.crf}, gop {seg.gop}", path))
    for fmt, settings, path in stores:
        nbytes, frames = frame_bytes(path)
        p, q = quality(source_frames(str(path)), source)
        read, base_us = random_read_us(path, jpeg, chosen, args.read_rounds, args.read_seconds)
        key = keyframe_us(path, chosen, args.rounds) if fmt != "jpeg" else base_us
        out["frames"].append(
            [name, fmt, settings, f"{nbytes / frames:.0f}", f"{nbytes / jpeg_bytes:.2f}", f"{nbytes / mp4_bytes:.2f}"]
            + [f"{p:.2f}", f"{q:.4f}", f"{key:.0f}", f"{read:.0f}", f"{read / base_us:.2f}"]
        )
    p, q = quality(exported, source)
    out["frames"].append(
        [name, "LeRobot export", "av1 crf 30, g=2", f"{mp4_bytes / n:.0f}", f"{mp4_bytes / jpeg_bytes:.2f}", "1.00"]
        + [f"{p:.2f}", f"{q:.4f}", "", "", ""]
    )
    for size in args.image_size:
        jpeg_rate = None
        for fmt, _, path in stores:
            rate, _ = loader_rate(path, args, cams[:2], True, size)
            cold, packets = loader_rate(path, args, cams[:2], False, size)
            jpeg_rate = jpeg_rate or rate
            out["loader"].append(
                [name, fmt, size, f"{rate:.0f}", f"{rate / jpeg_rate:.2f}", f"{cold:.0f}", f"{cold / jpeg_rate:.2f}"]
                + ["" if fmt == "jpeg" else f"{packets:.2f}"]
            )
    python = lerobot_python()
    if python:
        out["lerobot"] += [[name] + r for r in against_lerobot(python, tmp / f"{name}-lerobot", stores, args, tmp)]
    if args.conversion:
        out["conversion"] += [[name] + r for r in conversion_rates(src, tmp, source, args)]
    if args.sweep:
        sweep(name, src, jpeg, source, chosen, cams, tmp, args, out["sweep"])


def options_text(options: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in options.items())


def sweep(name, src, jpeg, source, chosen, cams, tmp, args, rows) -> None:
    """Rows of the defaults' measurement: each codec at the sweep's crf values (its default gop) and gop values
    (its default crf), then h264 with the other encoder options of ``SWEEP_OPTIONS`` (the codec's entry in
    ``images.VIDEO_CODECS`` replaced for the conversion, then restored)."""
    from e2data import images

    for codec in ("av1", "h264"):
        spec = images.VIDEO_CODECS[codec]
        settings = [(c, spec.gop, None) for c in SWEEP_CRF[codec]]
        settings += [(spec.crf, g, None) for g in SWEEP_GOP if g != spec.gop]
        if codec == "h264":
            settings += [(crf or spec.crf, gop or spec.gop, options) for crf, gop, options in SWEEP_OPTIONS]
        for k, (crf, gop, options) in enumerate(settings):
            out = tmp / f"{name}-{codec}-{k}.zarr"
            if options is not None:
                images.VIDEO_CODECS[codec] = dataclasses.replace(spec, options=options)
            try:
                curate(src, out, codec, crf=crf, gop=gop)
            finally:
                images.VIDEO_CODECS[codec] = spec
            nbytes, frames = frame_bytes(out)
            p, q = quality(source_frames(str(out)), source)
            read, base_us = random_read_us(out, jpeg, chosen, args.read_rounds, args.read_seconds)
            cold, _ = loader_rate(out, args, cams[:2], False, args.image_size[0])
            rows.append(
                [name, codec, crf, gop, options_text(options or spec.options), f"{nbytes / frames:.0f}"]
                + [f"{p:.2f}", f"{q:.4f}", f"{read:.0f}", f"{read / base_us:.2f}", f"{cold:.0f}"]
            )
            shutil.rmtree(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="button-press-topdown-v3")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--max-steps", type=int, default=80)
    ap.add_argument("--reads", type=int, default=400, help="random single-frame reads per store")
    ap.add_argument(
        "--image-size", default="64,224", type=lambda v: [int(x) for x in v.split(",")], help="loader input sizes (px)"
    )
    ap.add_argument("--batches", type=int, default=16)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds; the best (least CPU) is reported")
    ap.add_argument(
        "--read-rounds",
        type=int,
        default=7,
        help="rounds of random reads, each after a round of the JPEG decodes it is compared with (best of each)",
    )
    ap.add_argument(
        "--read-seconds", type=float, default=3.0, help="more such rounds until this much wall time has passed"
    )
    ap.add_argument("--sweep", action="store_true", help="also measure the crf and gop settings behind the defaults")
    ap.add_argument("--no-conversion", dest="conversion", action="store_false", help="skip the conversion rates")
    ap.add_argument("--no-bridge", action="store_true", help="skip the BridgeData V2 frames (needs tensorflow)")
    add_argument(ap)
    args = ap.parse_args()
    args.load = [os.getloadavg()[0]]
    tmp = Path(tempfile.mkdtemp(prefix="bench_video_"))
    out = {"frames": [], "loader": [], "lerobot": [], "conversion": [], "sweep": []}
    try:
        src = tmp / "metaworld-png.zarr"
        convert_metaworld(src, args)
        jpeg = tmp / "metaworld-jpeg.zarr"
        curate(src, jpeg, "jpeg")
        measure("metaworld", src, jpeg, tmp, args, out)
        if not args.no_bridge:
            bridge = tmp / "bridge-jpeg.zarr"
            convert_bridge(bridge)
            measure("bridge", bridge, bridge, tmp, args, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    args.load.append(os.getloadavg()[0])
    report(args, out, lerobot_python())


def report(args, out: dict, python: str | None) -> None:
    header = ["data", "frames", "settings", "bytes/frame", "x JPEG bytes", "x LeRobot bytes", "PSNR dB", "SSIM"]
    header += ["keyframe decode us (CPU)", "random read us (CPU)", "x JPEG decode"]
    body = table(header, out["frames"])
    body += (
        f"\n\nMeta-world: {args.task}, {args.episodes} episodes, 3 cameras at {args.size} px, against the lossless "
        "renders; bridge: 25 real BridgeData V2 episodes of 10 steps, 4 cameras at 64x64, against the decoded "
        "source JPEGs (its JPEG store holds those bytes, hence PSNR inf). x LeRobot bytes: against `export "
        "lerobot` at LeRobot's defaults (the MP4 files, libsvtav1 crf 30, g=2); av1 and h264 at the store's "
        "defaults (`images.VIDEO_CODECS`: av1 preset 12; h264 preset fast, tune fastdecode+psnr, no 8x8 "
        "transform). Random read: `CameraView.frame(t)` "
        f"at {args.reads} random (episode, camera, step) picks, the GOP cache emptied before every read (one range "
        "read, crc32s, the decodes from the keyframe up to t, the colour conversion of t alone); keyframe decode: "
        "the pick's GOP keyframe decoded alone (the floor of a read; for JPEG the JPEG decode); x JPEG decode: "
        "against `cv2.imdecode` of the same frames' JPEG q95 bytes, full size, in memory (JPEG store), each "
        f"store's reads and the JPEG decodes in alternate rounds, at least {args.read_rounds} and for at least "
        f"{args.read_seconds:g} s, the best round of each (the ratio under the same load; the sweep's rows alike)."
        "\n\n"
    )
    body += table(
        ["data", "frames", "input px", "loader samples/s (CPU)", "x JPEG store", "no GOP cache", "x JPEG store"]
        + ["packets decoded per frame (no cache)"],
        out["loader"],
    )
    body += (
        f"\n\nLoader: `StoreDataset.__getitems__`, 2 cameras, batches of {args.batch_size}, {args.batches} seeded "
        "random batches, one process, samples per CPU second; x JPEG store: against the JPEG store's loader on the "
        "same batches, which decodes JPEG at a reduced DCT scale (1/2 for 224 px frames into 64 px) and resizes "
        "with OpenCV; video frames are decoded full size and scaled to the input in their colour conversion "
        "(swscale). With the store's GOP cache these small stores end up wholly in it (the figure for a store "
        "that fits the cache); with none each batch decodes the GOPs it needs (a store much larger than the "
        "cache)."
    )
    if out["lerobot"]:
        body += "\n\n" + table(
            ["data", "e2data store", "e2data samples/s (CPU)", "LeRobotDataset samples/s (CPU)", "x LeRobot"],
            out["lerobot"],
        )
        body += (
            "\n\nAgainst the real `LeRobotDataset` (lerobot 0.4.4, torchcodec, one torch thread, its own venv) on "
            "the LeRobot export above: the same (episode, step) samples in the same batches, every camera at its "
            "stored size (what `LeRobotDataset[i]` returns; e2data: `image_size` = the stored size, no resize), "
            "one process each, CPU seconds; e2data with no GOP cache, LeRobot one `ds[i]` per sample (its loader "
            "has no batched fetch)."
        )
    elif python is None:
        body += "\n\nNo lerobot venv (`make venv-lerobot`): `LeRobotDataset` not measured."
    if out["conversion"]:
        body += "\n\n" + table(
            ["data", "frames", "conversion frames/s (CPU)", "encoder alone frames/s (CPU)", "x encoder alone"],
            out["conversion"],
        )
        body += (
            "\n\nConversion: `curate` of the lossless source store into the format (read and decode the source "
            "PNGs, encode, write, commit), against the encoder alone on the same frames in memory "
            "(`video.encode` per episode-camera stream at the defaults, one thread; JPEG: `images.encode` per "
            "frame), frames (steps x cameras) per CPU second of the process, all its threads."
        )
    if out["sweep"]:
        body += (
            "\n\nThe defaults' measurement (gop at the default crf, crf at the default gop, then h264 with each "
            "of the defaults' encoder options undone, and the previous defaults; measured after the tables above, "
            "under the load of its own minutes: its rows at the defaults repeat the first table's stores, and "
            "their difference is this machine's noise):\n\n"
        )
        body += table(
            ["data", "codec", "crf", "gop", "encoder options", "bytes/frame", "PSNR dB", "SSIM"]
            + ["random read us (CPU)", "x JPEG decode", f"loader, no GOP cache ({args.image_size[0]} px)"],
            out["sweep"],
        )
    body += (
        "\n\nCPU time (`time.process_time`) rather than wall time: the decoders run on one thread, and CPU seconds "
        "count less of the other processes of a shared machine (they still share its caches and cores). Load "
        f"average {args.load[0]:.1f} at the start, {args.load[1]:.1f} at the end, on {os.cpu_count()} cores: compare "
        "ratios within this run."
    )
    emit(args, "video", "Video-coded frames (bench_video.py)", body)


if __name__ == "__main__":
    main()
