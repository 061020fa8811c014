"""`e2data view` on a 500-step, 3-camera episode: how fast a recording is ready and how big it is, against a
recording of the same frames decoded to pixels (the baseline, measured in the same run).

Without ``--store`` it converts one real Meta-world pick-place episode (MuJoCo renders, cameras corner,
corner2, gripperPOV at ``--size`` px, JPEG q95) recorded for exactly ``--steps`` steps. Measured:

* the store: the one-episode store on disk, and its JPEG bytes alone;
* ``e2data view episode 0 --save``: wall time of the whole command in a fresh process (imports included);
* the recording built in-process: store read + ``log_episode`` + flush (what a viewer waits for), and the
  ``.rrd`` size against the store's;
* the images alone, as the stored JPEG bytes (``EncodedImage``) and, the baseline, decoded and logged as
  ``rr.Image`` (what re-decoding would cost): time and size;
* with ``--viewer``: a headless rerun viewer spawned and loading the ``.rrd`` (needs a Vulkan driver).

    python benchmarks/bench_view.py [--store PATH] [--steps 500] [--size 224] [--viewer] [--write-docs]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)


def build_store(path: str, steps: int, size: int) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    conv = make_converter(
        "metaworld",
        tasks=["pick-place-v3"],
        episodes=1,
        cameras=["corner", "corner2", "gripperPOV"],
        size=size,
        max_steps=steps,
        steps_after_success=steps,
    )
    report = run_conversion(conv, path)
    assert report.written == 1, report.failed


def _images_only(path, ep, decoded: bool) -> float:
    """A recording of just the camera frames: stored bytes (EncodedImage) or decoded pixels (Image)."""
    import rerun as rr

    from e2data.viewer import paths

    t0 = time.perf_counter()
    rec = rr.RecordingStream("e2data-bench", recording_id=f"images-{decoded}")
    rec.save(str(path))
    T = len(ep)
    idx = [rr.TimeColumn("step", sequence=np.arange(T))]
    for name, cam in ep.cameras.items():
        if decoded:
            for t in range(T):
                rec.set_time("step", sequence=t)
                rec.log(paths.image(name), rr.Image(cam.frame(t)))
        else:
            rec.send_columns(
                paths.image(name),
                idx,
                rr.EncodedImage.columns(blob=[cam.encoded(t) for t in range(T)], media_type=["image/jpeg"] * T),
            )
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--viewer", action="store_true")
    add_argument(ap)
    args = ap.parse_args()

    import rerun as rr

    import e2data
    from e2data.viewer.blueprint import episode_blueprint, scene_eye
    from e2data.viewer.recording import log_episode

    tmp = Path(tempfile.mkdtemp(prefix="bench_view_"))
    store = args.store or str(tmp / "store.zarr")
    if not args.store:
        t0 = time.perf_counter()
        build_store(store, args.steps, args.size)
        print(
            f"built a {args.steps}-step Meta-world store ({args.size}px, 3 cameras) in {time.perf_counter() - t0:.1f} s"
        )
    s = e2data.open_store(store)
    ep = s.episode(0)
    T, cams = len(ep), list(ep.cameras)
    jpeg = sum(int(ep.cameras[c]._seg.frame_index(c)[ep.record["start"] : ep.record["stop"], 1].sum()) for c in cams)
    disk = s.size_bytes() if len(s) == 1 else None
    print(f"episode: {T} steps, cameras {', '.join(f'{c} {ep.cameras[c].width}x{ep.cameras[c].height}' for c in cams)}")
    if disk:
        print(f"store episode size        : {disk / 1e6:8.2f} MB on disk ({jpeg / 1e6:.2f} MB of it JPEG frames)")
    else:
        print(f"store episode size        : {jpeg / 1e6:8.2f} MB of JPEG frames (store holds {len(s)} episodes)")
    ref = disk or jpeg

    # 1. the command as a user runs it (fresh process: imports, store open, recording, file)
    out = tmp / "ep.rrd"
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "e2data.cli", "view", "episode", "0", "--store", store, "--save", str(out)],
        check=True,
        capture_output=True,
    )
    cli = time.perf_counter() - t0
    print(f"e2data view --save        : {cli:8.2f} s wall (fresh process)")

    # 2. in-process: store read + recording built and flushed
    out2 = tmp / "ep2.rrd"
    t0 = time.perf_counter()
    ep = e2data.open_store(store).episode(0)
    rec = rr.RecordingStream("e2data", recording_id="bench")
    rec.save(str(out2), default_blueprint=episode_blueprint(cams, eye=scene_eye(ep, cams)))
    log_episode(rec, ep)
    rec.flush()
    rec.disconnect()
    built = time.perf_counter() - t0
    rrd = out2.stat().st_size
    print(f"recording built           : {built:8.2f} s in-process ({T / built:,.0f} steps/s)")
    print(f".rrd size                 : {rrd / 1e6:8.2f} MB = {rrd / ref:.2f} x the store's episode")

    # 3. baseline: the frames decoded to pixels (as a viewer fed rr.Image would need) vs stored bytes
    enc_t = _images_only(tmp / "enc.rrd", ep, decoded=False)
    dec_t = _images_only(tmp / "dec.rrd", ep, decoded=True)
    enc_b, dec_b = (tmp / "enc.rrd").stat().st_size, (tmp / "dec.rrd").stat().st_size
    print(f"images only, encoded      : {enc_t:8.2f} s, {enc_b / 1e6:8.2f} MB")
    print(f"images only, decoded      : {dec_t:8.2f} s, {dec_b / 1e6:8.2f} MB  (baseline)")
    print(f"ratio decoded / encoded   : {dec_t / enc_t:8.1f} x time, {dec_b / enc_b:.1f} x size")

    store_size = f"{disk / 1e6:.1f} MB on disk ({jpeg / 1e6:.1f} MB JPEG)" if disk else f"{jpeg / 1e6:.1f} MB JPEG"
    rows = [
        ["the store, that episode", "", store_size],
        [
            "`e2data view episode 0 --save` (fresh process, imports included)",
            f"{cli:.1f} s",
            f"{rrd / 1e6:.1f} MB `.rrd` ({rrd / ref:.2f}x the store)",
        ],
        ["recording built in-process (store read, logging, flush)", f"{built:.2f} s", ""],
        ["images alone as stored JPEG bytes", f"{enc_t:.2f} s", f"{enc_b / 1e6:.1f} MB"],
        [
            "images alone decoded to pixels (`rr.Image`, the baseline)",
            f"{dec_t:.1f} s ({dec_t / enc_t:.0f}x)",
            f"{dec_b / 1e6:.0f} MB ({dec_b / enc_b:.0f}x)",
        ],
    ]
    if args.viewer:
        from e2data.viewer.screenshot import open_headless, vulkan_available

        if not vulkan_available():
            print("headless viewer           : skipped (no Vulkan driver)")
        else:
            t0 = time.perf_counter()
            views = open_headless(out2, settle_s=0.0)
            seconds = time.perf_counter() - t0
            rows.append(["headless rerun viewer, spawn + load of the `.rrd`", f"{seconds:.1f} s", ""])
            print(f"headless viewer: {len(views)} views, {sum(len(v.reports) for v in views)} reports")
    head = f"a {T}-step Meta-world episode, {len(cams)} cameras at {ep.cameras[cams[0]].width} px"
    body = table([head, "time", "size"], rows) + "\n"
    emit(args, "bench_view", "`e2data view`: start-up and recording size against a recording of decoded pixels", body)


if __name__ == "__main__":
    main()
