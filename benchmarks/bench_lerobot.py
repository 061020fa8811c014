"""`e2data export lerobot`: export throughput and size on disk against the store, and LeRobot's own
`LeRobotDataset` reading the export against e2data's loader (`StoreDataset`) reading the source store: the
same samples, in the same run.

Without ``--store`` it converts ``--episodes`` real Meta-world episodes (MuJoCo renders, cameras corner,
corner2, gripperPOV at ``--size`` px, JPEG q95). Per ``--videos`` mode (av1, h264: an MP4 per camera; none: the
store's own JPEG bytes as image features):

* export: steps/s (wall), steps per CPU-second of this process (all its threads), MB on disk, and the
  ratios export / store (every file under the store's folder) and export / the store's JPEG bytes;
* loading: samples/s of ``LeRobotDataset[i]`` on the export (run by the lerobot venv's python,
  ``.venv-lerobot`` or ``$E2DATA_LEROBOT_PYTHON``, in a subprocess; skipped without one) and of
  ``StoreDataset[i]`` on the store, for the same (episode, step) samples in the same random order, one
  process, one torch thread, best of ``--rounds``, and the ratio e2data / LeRobot. One sample is every
  camera's full-size frame plus the state, pose and geometry features. The probe checks that LeRobot's first
  sample has the store's end-effector pose (within float32).

    python benchmarks/bench_lerobot.py [--store s.zarr] [--samples 200] [--videos av1,h264,none] [--write-docs]
    python benchmarks/bench_lerobot.py --episodes 1 --steps 10 --size 32 --samples 10 --videos none   # smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)

REPO = Path(__file__).resolve().parents[1]

# Runs inside the lerobot venv (it cannot import e2data): argv = dataset dir, out.json, indices, rounds.
LEROBOT_PROBE = r"""
import json, sys, time
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
torch.set_num_threads(1)
root, out, which, rounds = sys.argv[1], sys.argv[2], [int(x) for x in sys.argv[3].split(",")], int(sys.argv[4])
t0 = time.perf_counter()
ds = LeRobotDataset("e2data/bench", root=root, video_backend="torchcodec")
opened = time.perf_counter() - t0
best = 0.0
for _ in range(rounds):
    t0 = time.perf_counter()
    for i in which:
        s = ds[i]
    best = max(best, len(which) / (time.perf_counter() - t0))
first = ds[which[0]]
json.dump({"samples_per_s": best, "open_s": opened, "len": len(ds),
           "ee_pose": first["observation.ee_pose"].tolist(), "keys": sorted(first)}, open(out, "w"))
"""


def make_store(path: Path, episodes: int, size: int, steps: int) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    conv = make_converter(
        "metaworld",
        tasks=["button-press-topdown-v3"],
        episodes=episodes,
        cameras=["corner", "corner2", "gripperPOV"],
        size=size,
        max_steps=steps,
        steps_after_success=8,
    )
    report = run_conversion(conv, str(path))
    print(f"generated {path}: {report.summary()}", file=sys.stderr)


def disk_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def lerobot_python(arg: str | None) -> str | None:
    for candidate in (arg, os.environ.get("E2DATA_LEROBOT_PYTHON"), str(REPO / ".venv-lerobot/bin/python")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


def export(store, out: Path, video: str, episodes: list[int]) -> dict:
    from e2data.export.lerobot import ExportOptions, export_lerobot

    wall, cpu = time.perf_counter(), time.process_time()
    report = export_lerobot(store, out, ExportOptions(video=video), episodes=episodes)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    assert report.episodes == len(episodes) and not report.skipped, report.skipped
    return {
        "steps": report.frames,
        "steps_per_s": report.frames / wall,
        "steps_per_cpu_s": report.frames / cpu,
        "bytes": disk_bytes(out),
    }


def lerobot_rate(python: str, root: Path, indices: list[int], rounds: int, tmp: Path) -> dict:
    out = tmp / f"probe-{root.name}.json"
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "SVT_LOG": "1",
        "HF_DATASETS_CACHE": str(tmp / "hf-cache"),
        "OMP_NUM_THREADS": "1",
    }
    subprocess.run(
        [python, "-c", LEROBOT_PROBE, str(root), str(out), ",".join(map(str, indices)), str(rounds)],
        check=True,
        env=env,
        stdout=sys.stderr,
    )
    return json.loads(out.read_text())


def e2data_rate(dataset, indices: list[int], rounds: int) -> float:
    best = 0.0
    for _ in range(rounds):
        t0 = time.perf_counter()
        for i in indices:
            dataset[i]
        best = max(best, len(indices) / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", help="existing local store (default: generate a Meta-world one in a temp dir)")
    ap.add_argument("--episodes", type=int, default=3, help="episodes to generate")
    ap.add_argument("--size", type=int, default=128, help="render size of the generated store (even)")
    ap.add_argument("--steps", type=int, default=60, help="max steps per generated episode")
    ap.add_argument("--samples", type=int, default=200, help="random samples timed per loader")
    ap.add_argument("--rounds", type=int, default=2, help="repeat the loading loops and keep the best")
    ap.add_argument("--videos", default="av1,h264,none", help="export modes to measure")
    ap.add_argument(
        "--lerobot-python", help="python of a venv with lerobot (default: .venv-lerobot, $E2DATA_LEROBOT_PYTHON)"
    )
    add_argument(ap)
    args = ap.parse_args()

    import torch

    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.store.reader import open_store

    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_lerobot_"))
    store_path = Path(args.store) if args.store else tmp / "store.zarr"
    if not args.store:
        make_store(store_path, args.episodes, args.size, args.steps)
    print(f"temp dir {tmp} (pass --store {store_path} to rerun on the same store)", file=sys.stderr)
    store = open_store(str(store_path))
    first = store.episode(0)
    cameras = list(first.cameras)
    size = max(first.cameras[c].width for c in cameras)
    dataset = StoreDataset(
        DataConfig(
            stores=[str(store_path)], cameras=cameras, max_cameras=len(cameras), image_size=size, val_fraction=0.0
        ),
        "all",
    )
    episodes = [e for _, e in dataset.episodes()]
    offsets = dict(zip(episodes, np.cumsum([0] + [len(store.episode(e)) for e in episodes[:-1]])))
    rng = np.random.default_rng(0)
    ours = [int(i) for i in rng.integers(0, len(dataset), args.samples)]
    theirs = []
    for i in ours:
        entry, t = dataset.locate(i)
        theirs.append(int(offsets[entry.episode] + t))
    store_bytes = disk_bytes(store_path)
    jpeg_bytes = sum(
        len(view.encoded(t))
        for e in episodes
        for view in store.episode(e).cameras.values()
        for t in range(len(view.pose))
    )
    python = lerobot_python(args.lerobot_python)
    steps = sum(len(store.episode(e)) for e in episodes)
    print(
        f"store {store_path}: {len(episodes)} episodes, {steps} steps, cameras {cameras} at {size}px, "
        f"{store_bytes / 1e6:.2f} MB ({jpeg_bytes / 1e6:.2f} MB of it JPEG); {args.samples} samples, "
        f"best of {args.rounds}; "
        f"lerobot: {python or 'no venv (make venv-lerobot): loading not measured'}"
    )

    rows = []
    for video in args.videos.split(","):
        out = tmp / f"export-{video}"
        e = export(store, out, video, episodes)
        row = [
            video,
            f"{e['steps_per_s']:.0f}",
            f"{e['steps_per_cpu_s']:.0f}",
            f"{e['bytes'] / 1e6:.2f}",
            f"{e['bytes'] / store_bytes:.2f}",
            f"{e['bytes'] / jpeg_bytes:.2f}",
        ]
        if python:
            got = lerobot_rate(python, out, theirs, args.rounds, tmp)
            entry, t = dataset.locate(ours[0])
            want = store.episode(entry.episode).ee_pose[t].reshape(-1)
            assert got["len"] == steps and np.allclose(got["ee_pose"], want, atol=1e-6), "not the same samples"
            ours_rate = e2data_rate(dataset, ours, args.rounds)  # right after LeRobot's, on the same samples
            row += [f"{got['samples_per_s']:.0f}", f"{ours_rate:.0f}", f"{ours_rate / got['samples_per_s']:.1f}"]
            print(f"{video}: LeRobotDataset opened in {got['open_s']:.1f} s", file=sys.stderr)
        else:
            row += ["-", f"{e2data_rate(dataset, ours, args.rounds):.0f}", "-"]
        rows.append(row)
    header = ["`--video`", "export steps/s", "steps per CPU-s", "MB", "/ store", "/ store JPEG"]
    header += ["LeRobotDataset samples/s", "e2data StoreDataset samples/s", "e2data / LeRobot"]
    body = table(header, rows) + (
        f"\n\n{len(episodes)} Meta-world episodes, {steps} steps, cameras {','.join(cameras)} at {size}x{size} "
        f"({jpeg_bytes / 1e6:.2f} MB of JPEG frames, a {store_bytes / 1e6:.2f} MB store), {args.samples} random "
        f"samples, one process, one torch thread"
        + ("." if python else "; no lerobot venv (make venv-lerobot): LeRobot's loading not measured.")
        + "\n"
    )
    emit(args, "bench_lerobot", "`export lerobot`: size and speed, and LeRobot's loader against e2data's", body)


if __name__ == "__main__":
    main()
