"""Loader throughput: e2data's StoreDataset against (a) bare JPEG decoding of the same frames and (b) the
storage of the paper's code (one HDF5 file per episode, JPEG rows in a vlen uint8 dataset, the file opened
and the whole pose/gripper arrays read for every sample, targets computed at load time).

All produce the same samples (same episodes, steps, cameras; the same resize to the model input), measured
in the same run, rounds interleaved, with 0, 1 and 2 DataLoader workers, at the stored size and at a smaller
model input:

* bare decode (the baseline and the bound): ``cv2.imdecode`` of the sample's frames, already in memory;
* e2data: the loader as ``e2data train`` uses it (``make_loader``); full-size decode: the same with
  ``reduced_decode=False``;
* HDF5 per episode: the paper's layout (``--no-h5`` skips it).

Each loader runs two passes through the same persistent workers: the first pays the start-up (fork, opening
the store, each worker loading the episodes it meets), the second is the steady state of a training run. As
the wall clock of a shared machine mostly measures the other processes, each size also prints what does not
depend on the load: the main process's CPU per batch and the workers' CPU per sample in the steady state,
the shared-memory segments and bytes per batch, and CPU time per sample in one process (episodes cached, and
a new dataset's first pass). The last line per size simulates a store much larger than the episode cache (a
cache of one episode, batches of one) with independent draws and with ``--steps-per-episode 4``.

With ``--mask-robot arm|robot`` each size also prints the CPU per sample of the masked loader (``train
--mask-robot``: the frame decoded at its reduced scale, filled with the pooled mask, then resized;
``observation.mask_fit``) against the unmasked one, the masked loader under the ``stored`` rule (the fill at the
stored size, full-size decode) and the full-size decode, as batches in one process, their batches taken in turn
(the ratio per round, its median and range over the rounds; the goal: masked <= 1.10x at 64 px); the store needs
robot masks (a generated one is converted with the Meta-world source's ``robot_mask`` option).

The table has one row per size with what the goals are stated in: 2 workers / 1 in the steady state (goal
>= 1.8x; the bare decode's in the same run beside it), CPU per sample against the bound (goal >= 0.7x), and
the main-process CPU per batch with 2 workers.

    python benchmarks/bench_loader.py [--write-docs]        # generates a small Meta-world store
    python benchmarks/bench_loader.py --store store.zarr --image-sizes stored,96,64 --samples 2000
    python benchmarks/bench_loader.py --episodes 1 --size 64 --samples 64 --rounds 1 --no-h5   # smoke run
    python benchmarks/bench_loader.py --store masked.zarr --mask-robot arm --workers 0 --no-h5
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

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.utils.data import DataLoader, Dataset  # noqa: E402

from e2data import action_spaces, geometry  # noqa: E402
from e2data import images as imgs  # noqa: E402
from e2data.learning.dataset import DataConfig, StoreDataset  # noqa: E402
from e2data.learning.observation import build_observation  # noqa: E402
from e2data.learning.sampling import make_loader  # noqa: E402
from e2data.store.reader import open_store  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)


def make_store(path: Path, episodes: int, size: int, robot_mask: bool = False) -> None:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    conv = make_converter(
        "metaworld",
        tasks=["button-press-topdown-v3"],
        episodes=episodes,
        cameras=["corner", "corner2", "gripperPOV"],
        size=size,
        max_steps=80,
        steps_after_success=8,
        **({"robot_mask": True} if robot_mask else {}),
    )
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
        y = action_spaces.encode(poses[0], ee[t], ee[fi])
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


def _process_cpu(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` so far (Linux /proc; NaN elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def rate(loader, workers: int) -> dict:
    """Two passes of ``loader`` (persistent workers): the first with worker start-up (fork, opening the store,
    each worker loading the episodes it meets), the second the steady state of a training run (``make_loader``
    keeps its workers). Returns samples/s of both (wall clock) and, for the second: the main process's CPU
    per batch (``time.process_time``: receiving and unpacking batches), the workers' CPU per sample
    (``/proc/PID/stat``), the storages (shared-memory segments) per batch and the bytes per sample."""
    out = {}
    for name in ("first", "steady"):
        it = iter(loader)
        pids = [w.pid for w in getattr(it, "_workers", [])] if workers else []
        cpu0 = [_process_cpu(p) for p in pids]
        t0, m0 = time.perf_counter(), time.process_time()
        n = batches = 0
        for b in it:
            n, batches = n + len(b["images"]), batches + 1
        out[name] = n / (time.perf_counter() - t0)
        tensors = [v for v in b.values() if isinstance(v, torch.Tensor)]
        out.update(
            main_cpu=(time.process_time() - m0) / batches,
            worker_cpu=sum(_process_cpu(p) - c for p, c in zip(pids, cpu0)) / n if pids else float("nan"),
            storages=len({v.untyped_storage().data_ptr() for v in tensors}),
            bytes=sum(
                v.untyped_storage().nbytes() for v in {v.untyped_storage().data_ptr(): v for v in tensors}.values()
            )
            / len(b["images"]),
        )
        del it
    del loader  # its workers exit
    return out


def cpu_per_sample(dataset, indices) -> tuple[float, float]:
    """CPU seconds per sample in this process (``time.process_time``: what other processes on a shared
    machine take does not count, unlike the wall clock): a first pass over ``indices`` (a fresh dataset
    loads each episode it meets) and a second (episodes cached: the steady state)."""
    out = []
    for _ in range(2):
        t0 = time.process_time()
        for i in indices:
            dataset[i]
        out.append((time.process_time() - t0) / len(indices))
    return out[0], out[1]


def cpu_per_sample_batched(loader) -> float:
    """CPU seconds per sample of a 0-worker DataLoader in this process, second pass (episodes cached): the
    batch path (``__getitems__``, collate) as training runs it, without the transfer between processes."""
    for _ in range(2):
        t0, n = time.process_time(), 0
        for b in loader:
            n += len(b["images"])
    return (time.process_time() - t0) / n


def cpu_per_sample_lockstep(loaders: dict) -> dict:
    """CPU seconds per sample of 0-worker DataLoaders over the same samples, second pass (episodes cached), their
    batches taken in turn (the order alternating per batch): on a shared machine the load changes less between
    two batches than between two passes, so their ratio is steadier than that of ``cpu_per_sample_batched``."""
    for _ in range(2):
        spent, n = dict.fromkeys(loaders, 0.0), 0
        iters = {k: iter(loader) for k, loader in loaders.items()}
        for i in range(len(next(iter(loaders.values())))):
            for k in list(iters) if i % 2 == 0 else list(iters)[::-1]:
                t0 = time.process_time()
                batch = next(iters[k])
                spent[k] += time.process_time() - t0
            n += len(batch["images"])
    return {k: v / n for k, v in spent.items()}


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_loader_"))
    try:
        run(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # the generated store and the HDF5 files


def run(tmp: Path) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", help="existing store (default: generate a Meta-world one in a temp dir)")
    ap.add_argument("--episodes", type=int, default=4, help="episodes to generate")
    ap.add_argument("--size", type=int, default=224, help="render size of the generated store")
    ap.add_argument("--cameras", default="", help="comma-separated cameras [default: the first two of the store]")
    ap.add_argument("--image-sizes", default="stored,64", help="model input sizes; 'stored' = the store's size")
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument(
        "--samples",
        type=int,
        default=1280,
        help="samples per pass (default 1280: 40 batches of 32, 20 per worker with 2 workers)",
    )
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--workers", default="0,1,2")
    ap.add_argument("--rounds", type=int, default=3, help="repeat (interleaved) and keep the best of each")
    ap.add_argument("--no-h5", action="store_true", help="skip the HDF5-per-episode baseline")
    ap.add_argument("--mask-robot", default="none", help="also time the masked loader: arm or robot")
    add_argument(ap)
    args = ap.parse_args()
    torch.set_num_threads(1)
    store = args.store or str(tmp / "store.zarr")
    if not args.store:
        make_store(Path(store), args.episodes, args.size, robot_mask=args.mask_robot != "none")
    s = open_store(store)
    first = s.episode(0)
    cameras = [c for c in args.cameras.split(",") if c] or list(first.cameras)[:2]
    w, h = first.cameras[cameras[0]].width, first.cameras[cameras[0]].height
    sizes = [max(w, h) if x == "stored" else int(x) for x in args.image_sizes.split(",")]
    workers = [int(x) for x in args.workers.split(",")]
    files = None if args.no_h5 else write_h5_baseline(store, tmp / "h5", cameras)
    print(
        f"store {store}: {len(s)} episodes, cameras {cameras} at {w}x{h}, {args.samples} samples, horizon "
        f"{args.horizon}, batch {args.batch_size}; samples/s, best of {args.rounds} interleaved rounds"
    )
    print(
        f"{'input':>6} {'workers':>7} {'bare decode':>11} {'e2data':>8} {'full-size decode':>16} {'h5/episode':>10} "
        f"{'e2data/bare':>11} {'full/bare':>9} {'e2data/h5':>9}"
    )
    summary, goal_rows = [], []
    for size in sizes:

        def config(reduced: bool) -> DataConfig:
            return DataConfig(
                stores=[store],
                cameras=cameras,
                max_cameras=len(cameras),
                image_size=size,
                horizon=args.horizon,
                val_fraction=0.0,
                reduced_decode=reduced,
            )

        ds = StoreDataset(config(True), "all")
        idx = [int(i) for i in np.random.default_rng(0).integers(0, len(ds), args.samples)]
        samples = [(e.episode, t) for e, t in (ds.locate(i) for i in idx)]
        blobs = [[s.episode(e).cameras[c].encoded(t) for c in cameras] for e, t in samples]
        full_ds = StoreDataset(config(False), "all")
        if files:  # the same samples: check one
            a, b = full_ds[idx[0]], H5Baseline(files, samples, cameras, size, args.horizon, len(cameras))[0]
            assert np.array_equal(a["images"], b["images"]) and np.allclose(a["target"], b["target"], atol=1e-5)

        def torch_loader(dataset, wk: int) -> DataLoader:
            kw = dict(persistent_workers=True, prefetch_factor=4) if wk else {}
            return DataLoader(dataset, batch_size=args.batch_size, shuffle=False, num_workers=wk, **kw)

        n_cpu = min(300, args.samples)
        # kind -> (dataset, the indices of the run's samples in it, a loader over those samples with N workers)
        makers = {
            "bare": (lambda: BareDecode(blobs), range(len(idx)), lambda wk: torch_loader(BareDecode(blobs), wk)),
            "ours": (
                lambda: StoreDataset(config(True), "all"),
                idx,
                lambda wk: make_loader(StoreDataset(config(True), "all"), args.batch_size, workers=wk, indices=idx),
            ),
            "full": (
                lambda: StoreDataset(config(False), "all"),
                idx,
                lambda wk: make_loader(StoreDataset(config(False), "all"), args.batch_size, workers=wk, indices=idx),
            ),
        }
        if files:

            def h5_dataset():
                return H5Baseline(files, samples, cameras, size, args.horizon, len(cameras))

            makers["h5"] = (h5_dataset, range(len(idx)), lambda wk: torch_loader(h5_dataset(), wk))
        best = {(k, wk): 0.0 for k in makers for wk in workers}
        steady, main_cpu, worker_cpu = dict(best), {key: 1e9 for key in best}, {key: float("inf") for key in best}
        transfer = {}
        cpu, cpu_cold = {k: 1e9 for k in makers}, {k: 1e9 for k in makers}
        cpu_batched = {"bare": 1e9, "ours": 1e9}
        masks = {"unmasked": [], "masked": [], "stored rule": [], "full": []}  # CPU per sample, per round
        for _ in range(args.rounds):
            for wk in workers:
                for k, (_, _, loader) in makers.items():
                    r = rate(loader(wk), wk)
                    key = (k, wk)
                    best[key], steady[key] = max(best[key], r["first"]), max(steady[key], r["steady"])
                    main_cpu[key], worker_cpu[key] = (
                        min(main_cpu[key], r["main_cpu"]),
                        min(worker_cpu[key], r["worker_cpu"]),
                    )
                    transfer[k] = (r["storages"], r["bytes"])
            for k, (dataset, indices, _) in makers.items():
                cold, warm = cpu_per_sample(dataset(), indices[:n_cpu])
                cpu[k], cpu_cold[k] = min(cpu[k], warm), min(cpu_cold[k], cold)
            cpu_batched["ours"] = min(
                cpu_batched["ours"],
                cpu_per_sample_batched(
                    make_loader(StoreDataset(config(True), "all"), args.batch_size, indices=idx[:n_cpu])
                ),
            )
            cpu_batched["bare"] = min(
                cpu_batched["bare"], cpu_per_sample_batched(torch_loader(BareDecode(blobs[:n_cpu]), 0))
            )
            if args.mask_robot != "none":  # the masked loaders beside an unmasked one, in the same round
                masked = dataclasses.replace(config(True), mask_robot=args.mask_robot)
                stored = dataclasses.replace(masked, mask_scale="stored")
                loaders = {
                    k: make_loader(StoreDataset(c, "all"), args.batch_size, indices=idx[:n_cpu])
                    for k, c in zip(masks, (config(True), masked, stored, config(False)))
                }
                for k, v in cpu_per_sample_lockstep(loaders).items():
                    masks[k].append(v)
        load = os.getloadavg()[0]
        for wk in workers:
            b = {k: best[(k, wk)] for k in makers}
            h5 = b.get("h5", float("nan"))
            print(
                f"{size:>6} {wk:>7} {b['bare']:>11.1f} {b['ours']:>8.1f} {b['full']:>16.1f} {h5:>10.1f} "
                f"{b['ours'] / b['bare']:>11.2f} {b['full'] / b['bare']:>9.2f} {b['ours'] / h5:>9.2f}"
            )
        for wk in workers:
            b = {k: steady[(k, wk)] for k in makers}
            print(
                f"{size:>6} {wk:>7} steady state (second pass, same workers): bare decode {b['bare']:.1f}, "
                f"e2data {b['ours']:.1f}, full-size decode {b['full']:.1f} ({b['ours'] / b['bare']:.2f}x bare); "
                f"main-process CPU per batch: bare {main_cpu[('bare', wk)] * 1e3:.2f} ms, e2data "
                f"{main_cpu[('ours', wk)] * 1e3:.2f} ms"
                + (
                    f"; worker CPU per sample: bare {worker_cpu[('bare', wk)] * 1e3:.2f} ms, e2data "
                    f"{worker_cpu[('ours', wk)] * 1e3:.2f} ms"
                    if wk
                    else ""
                )
            )
        print(
            f"{size:>6} per batch: e2data {transfer['ours'][0]} shared segment(s), "
            f"{transfer['ours'][1] / 1e3:.0f} kB per sample; bare decode {transfer['bare'][0]}, "
            f"{transfer['bare'][1] / 1e3:.0f} kB"
        )
        if 1 in workers and 2 in workers:
            ratio = {k: (best[(k, 2)] / best[(k, 1)], steady[(k, 2)] / steady[(k, 1)]) for k in ("ours", "bare")}
            print(
                f"{size:>6} 2 workers / 1 worker, first pass (start-up included): e2data {ratio['ours'][0]:.2f}x, bare "
                f"decode {ratio['bare'][0]:.2f}x; steady state: e2data {ratio['ours'][1]:.2f}x, bare decode "
                f"{ratio['bare'][1]:.2f}x (load average {load:.1f})"
            )
            goal_rows.append(
                [
                    f"{size} px",
                    f"{ratio['ours'][1]:.2f}x",
                    f"{ratio['bare'][1]:.2f}x",
                    f"{cpu['bare'] / cpu['ours']:.2f}x ({cpu_cold['bare'] / cpu_cold['ours']:.2f}x)",
                    f"{main_cpu[('ours', 2)] * 1e3:.2f} / {main_cpu[('bare', 2)] * 1e3:.2f} ms",
                ]
            )
            summary.append(
                f"{size:>4} px: 2 workers / 1, steady state: e2data {ratio['ours'][1]:.2f}x (goal 1.8x), "
                f"bare decode {ratio['bare'][1]:.2f}x; CPU per sample {cpu['bare'] / cpu['ours']:.2f}x the "
                f"bound, episodes cached (goal 0.7x; {cpu_cold['bare'] / cpu_cold['ours']:.2f}x on a new "
                f"dataset's first pass); main-process CPU per batch with 2 workers {main_cpu[('ours', 2)] * 1e3:.2f} "
                f"ms (bare {main_cpu[('bare', 2)] * 1e3:.2f} ms)"
            )
        print(
            f"{size:>6} CPU per sample in one process, episodes cached: bare decode {cpu['bare'] * 1e3:.2f} ms, e2data "
            f"{cpu['ours'] * 1e3:.2f} ms ({cpu['bare'] / cpu['ours']:.2f}x the bound), full-size decode "
            f"{cpu['full'] * 1e3:.2f} ms ({cpu['bare'] / cpu['full']:.2f}x); first pass of a new dataset (its "
            f"episode loads included): e2data {cpu_cold['ours'] * 1e3:.2f} ms "
            f"({cpu_cold['bare'] / cpu_cold['ours']:.2f}x); "
            f"as batches (0 workers, collate included): bare {cpu_batched['bare'] * 1e3:.2f} ms, e2data "
            f"{cpu_batched['ours'] * 1e3:.2f} ms ({cpu_batched['bare'] / cpu_batched['ours']:.2f}x)"
        )
        if args.mask_robot != "none":
            best_ms = {k: min(v) * 1e3 for k, v in masks.items()}
            ratio = {k: np.array(masks[k]) / np.array(masks["unmasked"]) for k in ("masked", "stored rule", "full")}
            print(
                f"{size:>6} --mask-robot {args.mask_robot}, CPU per sample as batches (0 workers, episodes cached), "
                f"best of {args.rounds} rounds: "
                + ", ".join(f"{k} {v:.3f} ms" for k, v in best_ms.items())
                + "; against the unmasked, batches in turn, per round: median [min, max] "
                + ", ".join(f"{k} {np.median(r):.3f}x [{r.min():.3f}, {r.max():.3f}]" for k, r in ratio.items())
                + f" (goal: masked <= 1.10x; load average {os.getloadavg()[0]:.1f})"
            )
        # a store much larger than the episode cache, simulated with a cache of one episode and batches of one
        # sample (a batch holds its episodes: each is loaded once per batch): the training stream
        # (MixtureSampler) with independent draws and with draws grouped by episode
        grouped = {}
        thrash = [(k, "none") for k in (1, 4)] + ([(4, args.mask_robot)] if args.mask_robot != "none" else [])
        for k, mode in thrash:  # masked: each episode load also reads and pools its cameras' masks
            c = dataclasses.replace(config(True), cache_episodes=1, steps_per_episode=k, mask_robot=mode)
            d = StoreDataset(c, "all")
            grouped[k, mode] = (
                cpu_per_sample_batched(make_loader(d, 1, seed=0, num_samples=n_cpu)),
                d.episode_loads / (2 * n_cpu),
            )
        print(
            f"{size:>6} episode cache of 1, batches of 1 (as on a store much larger than the cache), CPU per sample: "
            f"independent draws {grouped[1, 'none'][0] * 1e3:.2f} ms ({grouped[1, 'none'][1]:.2f} episode loads per "
            f"sample), --steps-per-episode 4 {grouped[4, 'none'][0] * 1e3:.2f} ms ({grouped[4, 'none'][1]:.2f})"
            + (
                f", --steps-per-episode 4 --mask-robot {args.mask_robot} {grouped[4, args.mask_robot][0] * 1e3:.2f} ms"
                if args.mask_robot != "none"
                else ""
            )
        )
    if summary:
        print(
            f"summary (load average {os.getloadavg()[0]:.1f}; on a shared machine read the CPU ratios, not the wall):"
        )
        print("\n".join(summary))
    if goal_rows:
        header = [
            "input",
            "2 workers / 1, steady state: e2data",
            "bare decode, same run",
            "CPU per sample vs the bound (episodes cached; first pass)",
            "main-process CPU per batch, 2 workers: e2data / bare",
        ]
        body = table(header, goal_rows) + (
            f"\n\n{len(s)} episodes, cameras {','.join(cameras)} at {w}x{h}, {args.samples} samples per pass, batch "
            f"{args.batch_size}, horizon {args.horizon}, best of {args.rounds} interleaved rounds. Goals: 2 workers "
            ">= 1.8x one worker, CPU per sample >= 0.7x the bound.\n"
        )
        title = "The training loader: 2 workers against 1, and CPU per sample against the bare decode"
        emit(args, "bench_loader", title, body)


if __name__ == "__main__":
    main()
