"""Random single-frame reads from a store against the bare JPEG decode of the same frames, in the same run.

Per frame, best of 3 interleaved rounds over the same random (episode, camera, step) picks:

* bare JPEG decode (the baseline): ``cv2`` decode of the frame's bytes, already in memory;
* store read, bytes only: the frame index lookup and one ``pread`` of the frame's byte range;
* store read + decode: ``CameraView.frame``, what a data loader pays per image;
* open episode + read + decode: the same through a new ``store.episode(i)`` per frame;
* plain zarr slice, bytes only: the same bytes through zarr's own indexing.

Without ``--store`` it builds a store of real 224x224 Meta-world renders (one rendered episode, its frames
reused across 40 episodes x 3 cameras so that the store spans many chunks).

    python benchmarks/bench_read.py [--store PATH] [--samples 2000] [--write-docs]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)


def build_store(path: str) -> None:
    from e2data.episode import Camera, Episode
    from e2data.sim.metaworld import MetaworldSim
    from e2data.store import RunInfo, StoreWriter

    sim = MetaworldSim("pick-place-v3", cameras=["corner"], size=224)
    obs, policy, frames, poses, ee = sim.reset(0), sim.expert(), [], [], []
    for _ in range(40):
        o = sim.observe(obs)
        frames.append(o.rgb["corner"])
        poses.append(o.T_base_cam["corner"])
        ee.append(o.ee_pose)
        obs, _ = sim.step(np.clip(policy.get_action(obs), -1, 1))
    K = sim.K["corner"]
    sim.close()
    rgb, poses, ee = np.stack(frames), np.stack(poses), np.stack(ee)
    w = StoreWriter(path, RunInfo(source="bench", input="metaworld-frames"))
    rng = np.random.default_rng(0)
    for i in range(40):
        T = 200
        idx = rng.integers(0, len(rgb), size=T)
        cams = {c: Camera(K=K, T_base_cam=poses[idx], rgb=rgb[idx]) for c in ("a", "b", "c")}
        w.write(
            Episode(
                source="bench",
                source_id=str(i),
                ee_pose=ee[idx],
                gripper=np.ones(T),
                timestamps=np.arange(T) * 0.05,
                cameras=cams,
                language=["x"],
            ),
            key=str(i),
            ordinal=i,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store")
    ap.add_argument("--samples", type=int, default=2000)
    add_argument(ap)
    args = ap.parse_args()
    import e2data
    from e2data import images

    tmp = None
    path = args.store
    if path is None:
        tmp = tempfile.mkdtemp()
        path = os.path.join(tmp, "bench.zarr")
        t0 = time.perf_counter()
        build_store(path)
        print(f"built {path} in {time.perf_counter() - t0:.1f} s")
    store = e2data.open_store(path)
    rng = np.random.default_rng(1)
    picks = []
    for _ in range(args.samples):
        i = int(rng.integers(len(store)))
        ep = store.episode(i)
        cam = list(ep.cameras)[int(rng.integers(len(ep.cameras)))]
        picks.append((i, cam, int(rng.integers(len(ep)))))
    views = {i: store.episode(i) for i in {p[0] for p in picks}}
    for i, c, t in picks[:50]:  # warm the per-segment index caches and the OS page cache
        views[i].cameras[c].frame(t)

    def timeit(fn):
        t0 = time.perf_counter()
        for p in picks:
            fn(*p)
        return (time.perf_counter() - t0) / len(picks) * 1e3

    blobs = {p: views[p[0]].cameras[p[1]].encoded(p[2]) for p in picks}

    def zarr_bytes(i, c, t):
        ep = views[i]
        seg = ep._seg
        off, n, _ = seg.frame_index(c)[ep.record["start"] + t]
        return seg.array(f"cameras/{c}/frames")[off : off + n]

    methods = {
        "decode": lambda i, c, t: images.decode(blobs[(i, c, t)]),
        "bytes": lambda i, c, t: views[i].cameras[c].encoded(t),
        "read": lambda i, c, t: views[i].cameras[c].frame(t),
        "open_read": lambda i, c, t: store.episode(i).cameras[c].frame(t),
        "zarr": zarr_bytes,
    }
    best = {k: float("inf") for k in methods}
    for _ in range(3):  # interleaved rounds, best of 3: the machine is noisy
        for k, fn in methods.items():
            best[k] = min(best[k], timeit(fn))
    t_decode, t_bytes, t_read, t_open_read, t_zarr = (best[k] for k in ("decode", "bytes", "read", "open_read", "zarr"))
    kib = np.mean([len(b) for b in blobs.values()]) / 1024
    rows = [
        ("bare JPEG decode (the baseline)", t_decode),
        ("store read, bytes only", t_bytes),
        ("store read + decode (`CameraView.frame`)", t_read),
        ("open episode + read + decode", t_open_read),
        ("plain zarr slice, bytes only", t_zarr),
    ]
    head = f"{len(picks)} random frames, {kib:.0f} KiB JPEG, best of 3 interleaved rounds"
    body = table([head, "ms/frame", "vs the bare decode"], [[n, f"{t:.3f}", f"{t / t_decode:.2f}x"] for n, t in rows])
    body += f"\n\nA plain zarr slice of the same bytes takes {t_zarr / t_bytes:.0f}x the store's byte read.\n"
    emit(args, "bench_read", "Random frame reads against the bare JPEG decode", body)
    if tmp:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
