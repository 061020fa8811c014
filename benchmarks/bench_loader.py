"""Loader throughput: e2data's StoreDataset vs (a) bare JPEG decoding of the same frames and (b) the
storage of the paper's code (one HDF5 file per episode, JPEG rows in a vlen uint8 dataset, the file opened
and the whole pose/gripper arrays read for every sample, targets computed at load time).

All three produce the same samples (same episodes, steps, cameras; same resize to --image-size), measured
in the same run with 0 and 2 DataLoader workers. Prints samples/s and the ratios.

    .venv/bin/python benchmarks/bench_loader.py                      # generates a small Meta-world store
    .venv/bin/python benchmarks/bench_loader.py --store store.zarr --samples 2000
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.utils.data import DataLoader, Dataset  # noqa: E402

from e2data import geometry  # noqa: E402
from e2data import images as imgs  # noqa: E402
from e2data.learning.dataset import DataConfig, StoreDataset  # noqa: E402
from e2data.learning.observation import build_observation  # noqa: E402
from e2data.store.reader import open_store  # noqa: E402


def make_store(path: Path, episodes: int, size: int) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    conv = make_converter("metaworld", tasks=["button-press-topdown-v3"], episodes=episodes,
                          cameras=["corner", "corner2", "gripperPOV"], size=size, max_steps=80, steps_after_success=8)
    r = run_conversion(conv, str(path))
    print(f"generated {path}: {r.summary()}", file=sys.stderr)


def write_h5_baseline(store_path: str, out_dir: Path, cameras: list[str]) -> list[str]:
    """One .h5 per episode like the paper's converters: contiguous arrays, JPEG bytes as vlen rows."""
    s = open_store(store_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(len(s)):
        ep = s.episode(i)
        f = out_dir / f"{i:04d}.h5"
        with h5py.File(f, "w") as h:
            h["ee_pose"] = ep.ee_pose.astype(np.float32)
            h["gripper"] = ep.gripper.astype(np.float32)
            if ep.gripper_cmd is not None:
                h["gripper_desired"] = ep.gripper_cmd.astype(np.float32)
            h["timestamp"] = ep.timestamps.astype(np.float32)
            for c in cameras:
                v = ep.cameras[c]
                rows = h.create_dataset(f"{c}/rgb", (len(ep),), dtype=h5py.vlen_dtype(np.uint8))
                for t in range(len(ep)):
                    rows[t] = np.frombuffer(v.encoded(t), np.uint8)
                h[f"{c}/pose"] = v.pose.astype(np.float32)
                h[f"{c}/K"] = v.K.astype(np.float32)
            h.attrs["prompt_text"] = ep.language[0] if ep.language else ""
            h.attrs["compress"] = True
        files.append(str(f))
    return files


class H5Baseline(Dataset):
    """The paper's access pattern: open the episode file per sample, read the whole ee_pose/gripper arrays,
    decode the needed JPEG rows, compute the camera-frame targets now."""

    def __init__(self, files, samples, cameras, size, horizon, max_cameras):
        self.files, self.samples, self.cameras = files, samples, cameras
        self.size, self.horizon, self.N = size, horizon, max_cameras

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        e, t = self.samples[i]
        with h5py.File(self.files[e], "r") as h:
            ee = h["ee_pose"][:].astype(np.float64)
            grip = h["gripper_desired"][:] if "gripper_desired" in h else h["gripper"][:]
            g_now = float(h["gripper"][t])
            frames = [imgs.decode(h[f"{c}/rgb"][t]) for c in self.cameras]
            K = [h[f"{c}/K"][t].astype(np.float64) for c in self.cameras]
            poses = [h[f"{c}/pose"][t].astype(np.float64) for c in self.cameras]
            prompt = h.attrs["prompt_text"]
        obs = build_observation(frames, K, poses, ee[t], g_now, self.size, self.N)
        T = len(ee)
        fi = np.minimum(t + np.arange(1, self.horizon + 1), T - 1)
        y = geometry.encode(poses[0], ee[t], ee[fi])
        obs["target"] = np.concatenate([y, geometry.gripper_to_target(grip[fi])[:, None]], -1).astype(np.float32)
        obs["language"] = str(prompt)
        return obs


class BareDecode(Dataset):
    """Only the JPEG decoding of the same frames (bytes already in memory)."""

    def __init__(self, blobs):
        self.blobs = blobs

    def __len__(self):
        return len(self.blobs)

    def __getitem__(self, i):
        return {"images": np.stack([imgs.decode(b) for b in self.blobs[i]])}


class Indexed(Dataset):
    """StoreDataset evaluated at fixed global indices (camera order fixed: same frames as the others)."""

    def __init__(self, ds, indices):
        self.ds, self.indices = ds, indices

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        return self.ds[self.indices[i]]


def rate(dataset, workers: int, batch: int) -> float:
    kw = dict(persistent_workers=False, prefetch_factor=4) if workers else {}
    dl = DataLoader(dataset, batch_size=batch, shuffle=False, num_workers=workers, **kw)
    t0 = time.perf_counter()
    n = 0
    for b in dl:
        n += len(b["images"])
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", help="existing store (default: generate a Meta-world one in a temp dir)")
    ap.add_argument("--episodes", type=int, default=4, help="episodes to generate")
    ap.add_argument("--size", type=int, default=224, help="render size of the generated store")
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--samples", type=int, default=600)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--workers", default="0,2")
    ap.add_argument("--rounds", type=int, default=2, help="repeat and keep the best of each")
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_loader_"))
    store = args.store or str(tmp / "store.zarr")
    if not args.store:
        make_store(Path(store), args.episodes, args.size)
    s = open_store(store)
    cameras = [c for c in s.episode(0).cameras][:3]
    cfg = DataConfig(stores=[store], cameras=cameras, max_cameras=len(cameras), image_size=args.image_size, horizon=args.horizon, val_fraction=0.0)
    ds = StoreDataset(cfg, "all")
    rng = np.random.default_rng(0)
    idx = [int(i) for i in rng.integers(0, len(ds), args.samples)]
    located = [ds.locate(i) for i in idx]
    samples = [(e.episode, t) for e, t in located]
    files = write_h5_baseline(store, tmp / "h5", cameras)
    blobs = [[s.episode(e).cameras[c].encoded(t) for c in cameras] for e, t in samples]
    # same samples: check one
    a, b = ds[idx[0]], H5Baseline(files, samples, cameras, args.image_size, args.horizon, len(cameras))[0]
    assert np.array_equal(a["images"], b["images"]) and np.allclose(a["target"], b["target"], atol=1e-5)

    w, h = s.episode(0).cameras[cameras[0]].width, s.episode(0).cameras[cameras[0]].height
    print(f"store {store}: {len(s)} episodes, cameras {cameras} at {w}x{h}, {args.samples} samples of "
          f"{len(cameras)} frames -> {args.image_size}px, horizon {args.horizon}, batch {args.batch_size}")
    print(f"{'workers':>7} {'bare decode':>12} {'e2data':>10} {'h5/episode':>11} {'e2data/h5':>10} {'e2data/bare':>12}   (samples/s)")
    for wk in [int(x) for x in args.workers.split(",")]:
        best = {"bare": 0.0, "ours": 0.0, "h5": 0.0}
        for _ in range(args.rounds):
            best["bare"] = max(best["bare"], rate(BareDecode(blobs), wk, args.batch_size))
            best["ours"] = max(best["ours"], rate(Indexed(StoreDataset(cfg, "all"), idx), wk, args.batch_size))
            best["h5"] = max(best["h5"], rate(H5Baseline(files, samples, cameras, args.image_size, args.horizon, len(cameras)), wk, args.batch_size))
        print(f"{wk:>7} {best['bare']:>12.1f} {best['ours']:>10.1f} {best['h5']:>11.1f} "
              f"{best['ours'] / best['h5']:>10.2f} {best['ours'] / best['bare']:>12.2f}")


if __name__ == "__main__":
    main()
