"""``e2data export lerobot``: a store -> a LeRobot v3.0 dataset that lerobot's ``LeRobotDataset`` loads, with the
camera geometry LeRobot has no convention for carried in extra per-frame features.

Features written (frames and units stated in each feature's ``description`` in ``meta/info.json`` too):

* ``observation.images.<camera>``: video (one MP4 per camera and file, episodes back to back, codec and GOP
  in ``e2data.formats.video``) or, with ``--video none``, an ``image`` feature holding the store's own
  JPEG/PNG bytes unchanged. A video-coded store's GOPs are copied into the MP4s packet for packet where the
  export keeps every step in the store's codec (``export/videos.py``: ``plan_cameras`` says when; the feature's
  ``video.g``/``video.crf`` are then the store's, ``e2data.copied_gops`` true); otherwise its frames are
  decoded and encoded (MP4 at the export's codec and GOP, or PNG images with ``--video none``).
  ``ExportReport.cameras`` says which, per camera.
* ``observation.state`` float32 (10): end-effector position (m, base frame) + rot6d (first two rows of
  R_base_ee) + gripper openness (0 closed .. 1 open, measured).
* ``action`` float32 (10 x horizon): for k = 1..horizon, the chosen action space's encoding of the future
  end-effector pose at step t+k (``action_spaces.ACTION_SPACES``; 'be' = absolute pose in the base frame) and the
  gripper target in [-1, 1] (commanded if the store has it, else measured); past the end the last step
  repeats, as for the store's targets.
* ``observation.ee_pose`` float64 (16): T_base_ee, row-major 4x4, metres.
* ``observation.cameras.<camera>.intrinsics`` float64 (9): K row-major, pixels at the exported resolution.
* ``observation.cameras.<camera>.T_base_cam`` float64 (16): camera -> base, OpenCV axes, row-major 4x4.
* ``targets.<camera>`` float32 (H, 10) with ``--targets`` (the store's target layout, recomputed at the
  exported rate by ``e2data.targets``).
* the schema's optional arrays that declare a LeRobot feature, where every exported episode has them
  (``export/extras.py``): ``observation.gripper_cmd`` float32 (1), ``observation.ee_pose_cmd`` float64 (16),
  ``observation.joints`` float64 (J); a camera's as ``observation.cameras.<camera>.<name>``.

Timestamps are ``frame_index / fps``. ``--fps`` lower than the store's rate keeps every n-th step (n must be
a whole number). The episode table carries the store's identity of each episode (``e2data/id``, the stable
id, and ``e2data/identity``, the whole identity; ``e2data/store_episode``, its index at export time;
``e2data/source``, ``e2data/source_id``, ``e2data/task``, ``e2data/robot``, ``e2data/success``,
``e2data/language``): ``convert lerobot`` restores the source and source id from them and records the id as
the imported episode's ``metadata["parent"]``. The
dataset is written to ``<out>.partial`` and renamed when complete: a killed export leaves no dataset.

An ``--fps`` that does not divide the first episode's rate is refused before anything is written, with the
rates that do (``fps_choices``); an episode recorded at another rate than the first is reported and skipped.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import action_spaces
from .. import images as imgs
from ..errors import E2DataError
from ..formats import lerobot_v3 as fmt
from ..formats.video import CODECS
from .extras import extras
from .features import ACTION_LAYOUT, CAMERA_SPACES, declare_features, episode_arrays
from .stats import FeatureStats, ImageStats
from .videos import Files, episode_packets, plan_cameras

CONVENTIONS = {
    "poses": "4x4 T_base_x (x -> base), metres, row-major flattened; the base is the source's robot base / world frame",
    "cameras": "T_base_cam camera -> base, OpenCV axes (x right, y down, z forward), per frame",
    "intrinsics": "K 3x3 row-major, pixels at the exported image size, image row 0 = top",
    "gripper": "openness in [0, 1], 0 = closed, 1 = open; action/targets gripper in [-1, 1] = 2 * openness - 1",
    "rot6d": "first two rows of the rotation matrix",
    "timestamps": "frame_index / fps, seconds from the episode start",
}


@dataclass
class ExportOptions:
    video: str = "av1"  # av1 | h264 | none
    fps: int | None = None  # None: the store's rate
    action_space: str = "be"
    action_horizon: int = 1
    action_camera: str | None = None
    targets: bool = False
    cameras: list[str] | None = None
    crf: int | None = None
    reencode: bool = False  # decode and encode a video store's frames even where its GOPs could be copied
    data_file_mb: int = 100
    video_file_mb: int = 200
    image_stats_per_episode: int = 8
    overwrite: bool = False


@dataclass
class ExportReport:
    episodes: int = 0
    frames: int = 0
    skipped: list[tuple[int, str]] = field(default_factory=list)
    ids: list[str] = field(default_factory=list)  # the stable ids of the exported episodes, in export order
    seconds: float = 0.0
    bytes: int = 0
    fps: int = 0
    cameras: dict[str, str] = field(default_factory=dict)  # camera -> 'copied' (GOPs), 'encoded' or 'images'
    reasons: dict[str, str] = field(default_factory=dict)  # camera -> why its video frames were not copied

    def summary(self) -> str:
        rate = f", {self.frames / self.seconds:.1f} frames/s" if self.seconds > 0 else ""
        s = f"{self.episodes} episodes, {self.frames} frames at {self.fps} fps ({self.bytes / 1e6:.1f} MB{rate})"
        return s + (f"; {len(self.skipped)} skipped" if self.skipped else "")

    def video_summary(self) -> str:
        """Per camera, whether its frames were copied (the store's GOPs) or encoded, and why not copied."""
        return "; ".join(
            f"{c}: {how}" + (f" ({self.reasons[c]})" if c in self.reasons and how == "encoded" else "")
            for c, how in self.cameras.items()
        )


def _rate(ts: np.ndarray) -> float | None:
    d = np.diff(np.asarray(ts, dtype=np.float64))
    d = d[d > 0]
    return float(1.0 / np.median(d)) if len(d) else None


def _step(rate: float | None, fps: int) -> int:
    """Store steps per exported frame (a whole number >= 1), or raise ValueError."""
    if rate is None:
        return 1
    n = rate / fps
    if n < 0.95 or abs(n - round(n)) > 0.05:
        raise ValueError(f"a recording rate that is a whole multiple of --fps {fps} (the store runs at {rate:.3g} Hz)")
    return max(1, int(round(n)))


def fps_choices(rate: float) -> list[int]:
    """The whole export rates (fastest first) that keep every n-th step of an episode recorded at ``rate`` Hz:
    the divisors of the rounded rate that ``_step`` accepts."""

    def fits(fps: int) -> bool:
        try:
            _step(rate, fps)
        except ValueError:
            return False
        return True

    whole = max(1, round(rate))
    return [f for f in range(whole, 0, -1) if whole % f == 0 and fits(f)]


def check_fps(rate: float | None, fps: int) -> None:
    """One line (``E2DataError``) when ``--fps`` cannot be exported from a store recorded at ``rate`` Hz."""
    if rate is None:
        return
    try:
        _step(rate, fps)
    except ValueError:
        raise E2DataError(
            f"--fps {fps}: the store runs at {rate:.3g} Hz and an export keeps every n-th step; use a rate that "
            f"divides it: {', '.join(map(str, fps_choices(rate)))}"
        ) from None


def _check(ep, cams: dict, opts: ExportOptions, fps: int) -> tuple[str | None, int]:
    """(why episode ``ep`` is skipped or None, store steps per exported frame)."""
    for c, meta in cams.items():
        cv = ep.cameras.get(c)
        if cv is None:
            return f"camera {c}: missing (the export's cameras are {', '.join(cams)})", 1
        if (cv.width, cv.height) != meta["size"]:
            return f"camera {c}: {cv.width}x{cv.height} frames, expected {meta['size'][0]}x{meta['size'][1]}", 1
    if opts.action_space in CAMERA_SPACES and not ep.cameras[opts.action_camera].calibrated:
        return (
            f"camera {opts.action_camera}: uncalibrated, so an action relative to it would be relative to a "
            "placeholder pose (run e2data calibrate run --write, or export with --action-space ee)"
        ), 1
    try:
        return None, _step(_rate(ep.timestamps), fps)
    except ValueError as exc:
        return f"timestamps: {exc}", 1


def _export_images(cv, rows, sample_at, plan, opts: ExportOptions, files: Files, arrays, record, image_stats) -> None:
    """One camera of one episode: its image column (``--video none``) or its MP4 frames (the store's GOPs
    copied, or encoded) and the episode's video columns, and the frames sampled for the image stats."""
    c = cv.name
    if opts.video == "none":
        arrays[f"observation.images.{c}"] = (
            [imgs.encode(f, "png") for f in cv.frames(rows)] if cv.video else [cv.encoded(int(r)) for r in rows]
        )
        for t in sample_at:
            image_stats.add(imgs.decode(arrays[f"observation.images.{c}"][t]))
        return
    if plan.copy:  # every step (rows = 0..T-1); the stats sample each GOP's keyframe, one decode each
        packets, keyframes = episode_packets(cv)
        where, t_from, t_to = files.append_packets(c, packets, keyframes)
        starts = np.flatnonzero(keyframes)
        sampled = sorted({int(starts[np.searchsorted(starts, t, "right") - 1]) for t in sample_at})
        frames = dict(zip(sampled, cv.frames(sampled)))
    else:
        frames = cv.frames(rows)
        where, t_from, t_to = files.append_video(c, frames)
        sampled = sorted(sample_at)
    for t in sampled:
        image_stats.add(frames[t])
    key = f"videos/observation.images.{c}"
    record.update(
        {
            f"{key}/chunk_index": where["chunk_index"],
            f"{key}/file_index": where["file_index"],
            f"{key}/from_timestamp": t_from,
            f"{key}/to_timestamp": t_to,
        }
    )


def export_lerobot(
    store, out: str | Path, opts: ExportOptions, episodes: list[int] | None = None, progress=None, on_skip=None
) -> ExportReport:
    """Write the store's ``episodes`` (indices; all when None) as a LeRobot v3.0 dataset at ``out``.

    ``progress(advance, description, total=None)`` and ``on_skip(episode, reason)`` are optional callbacks.
    A store episode that cannot be exported (missing camera, other image size, other rate) is reported
    and skipped."""
    import pyarrow as pa

    t0 = time.perf_counter()
    report = ExportReport()
    out = Path(out)
    if out.exists() and not opts.overwrite:
        raise E2DataError(f"--out {out}: already exists (choose a new folder or pass --overwrite)")
    if opts.video not in (*CODECS, "none"):
        raise E2DataError(f"--video {opts.video!r}: expected one of {', '.join(CODECS)} or none")
    if opts.action_space not in action_spaces.ACTION_SPACES:
        raise E2DataError(
            f"--action-space {opts.action_space!r}: expected one of {', '.join(action_spaces.ACTION_SPACES)}"
        )
    idx = list(range(len(store))) if episodes is None else list(episodes)
    if not idx:
        raise E2DataError(f"--store {store.path}: no episodes selected")
    first = store.episode(idx[0])
    cam_names = opts.cameras or list(first.cameras)
    missing = [c for c in cam_names if c not in first.cameras]
    if missing:
        raise E2DataError(
            f"--cameras: episode {idx[0]} has no camera {missing[0]!r} (it has {', '.join(first.cameras)})"
        )
    if opts.action_space in CAMERA_SPACES:
        opts.action_camera = opts.action_camera or cam_names[0]
        if opts.action_camera not in cam_names:
            raise E2DataError(
                f"--action-camera {opts.action_camera!r}: expected one of the exported cameras {', '.join(cam_names)}"
            )
    cams = {
        c: {"size": (first.cameras[c].width, first.cameras[c].height), "wrist": bool(first.cameras[c].wrist)}
        for c in cam_names
    }
    store_rate = _rate(first.timestamps)
    if opts.fps is not None:
        check_fps(store_rate, opts.fps)  # once, before any work (an episode at another rate is skipped below)
    fps = report.fps = int(opts.fps or (round(store_rate) if store_rate else 10))
    horizon = int(first.target_spec.get("horizon", 32))
    eps = [store.episode(i) for i in idx]
    checked = {ep.index: _check(ep, cams, opts, fps) for ep in eps}  # (reason to skip, steps per frame)
    plans = plan_cameras(
        eps, cam_names, opts.video, opts.crf, opts.reencode, {i: st for i, (r, st) in checked.items() if r is None}
    )
    report.cameras = {
        c: "images" if opts.video == "none" else "copied" if p.copy else "encoded" for c, p in plans.items()
    }
    report.reasons = {c: p.reason for c, p in plans.items() if p.reason}
    optional = extras(eps, cam_names)  # the schema's optional arrays every episode records (export/extras.py)
    features = declare_features(cams, opts, optional, horizon, fps, plans)
    columns = [k for k, f in features.items() if f["dtype"] != "video"]
    schema = pa.schema([(k, fmt.arrow_type(features[k])) for k in columns])

    tmp = Path(f"{out}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    files = Files(tmp, schema, {c: m["size"] for c, m in cams.items()}, opts, fps)
    stats = {
        k: FeatureStats(tuple(features[k]["shape"])) for k in columns if features[k]["dtype"] not in ("image", "string")
    }
    image_stats = {c: ImageStats() for c in cam_names}
    tasks: dict[str, int] = {}
    ep_rows: list[dict] = []
    calibrated = {c: 0 for c in cam_names}
    if progress:
        progress(0, f"export lerobot: {len(idx)} episodes", total=len(idx))
    try:
        for ep in eps:
            reason, step = checked[ep.index]
            if reason is not None:
                report.skipped.append((ep.index, reason))
                if on_skip:
                    on_skip(ep.index, reason)
                if progress:
                    progress(1, f"export lerobot: episode {ep.index} skipped")
                continue
            rows = np.arange(0, len(ep), step)
            T, e_idx = len(rows), report.episodes
            text = (ep.language or [ep.task])[0] or ep.task
            task_index = tasks.setdefault(text, len(tasks))
            arrays = episode_arrays(ep, rows, cam_names, opts, optional, horizon)
            frame_index = np.arange(T)
            arrays.update(
                {
                    "timestamp": frame_index / fps,
                    "frame_index": frame_index,
                    "episode_index": np.full(T, e_idx),
                    "index": report.frames + frame_index,
                    "task_index": np.full(T, task_index),
                }
            )
            record = {
                "episode_index": e_idx,
                "tasks": [text],
                "length": T,
                "dataset_from_index": report.frames,
                "dataset_to_index": report.frames + T,
            }
            sample_at = set(np.linspace(0, T - 1, min(T, opts.image_stats_per_episode)).astype(int).tolist())
            for c in cam_names:
                calibrated[c] += bool(ep.cameras[c].calibrated)
                _export_images(ep.cameras[c], rows, sample_at, plans[c], opts, files, arrays, record, image_stats[c])
            for k, s in stats.items():
                if not (k.startswith("targets.") and np.isnan(arrays[k]).all()):  # an uncalibrated camera's
                    s.add(arrays[k])
            table = pa.table({k: fmt.column(arrays[k], features[k]) for k in columns}, schema=schema)
            where = files.write_rows(table)
            record.update(
                {
                    "data/chunk_index": where["chunk_index"],
                    "data/file_index": where["file_index"],
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "e2data/store_episode": int(ep.index),
                    "e2data/id": ep.id,
                    "e2data/identity": ep.entry.identity,
                    "e2data/source": ep.source,
                    "e2data/source_id": str(ep.source_id),
                    "e2data/task": ep.task,
                    "e2data/robot": ep.robot,
                    "e2data/success": ep.success,
                    "e2data/language": list(ep.language),
                }
            )
            ep_rows.append(record)
            report.ids.append(ep.id)
            report.episodes += 1
            report.frames += T
            if progress:
                progress(1, f"export lerobot: episode {ep.index}")
    finally:
        files.close()
    if not ep_rows:
        shutil.rmtree(tmp, ignore_errors=True)
        raise E2DataError(f"--store {store.path}: no episode could be exported ({report.skipped[0][1]})")
    _write_meta(
        tmp, ep_rows, tasks, features, fps, stats, image_stats, cams, calibrated, opts, first, store, report, horizon
    )
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    report.bytes = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    report.seconds = time.perf_counter() - t0
    return report


def _write_meta(
    root: Path, ep_rows, tasks, features, fps, stats, image_stats, cams, calibrated, opts, first, store, report, horizon
) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fmt.write_tasks(root, list(tasks))
    table = pa.Table.from_pylist(ep_rows)
    path = root / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)
    out_stats = {k: s.result() for k, s in stats.items() if s.count}  # targets of never-calibrated cameras: none
    for c, s in image_stats.items():
        out_stats[f"observation.images.{c}"] = s.result()
    (root / "meta" / "stats.json").write_text(json.dumps(out_stats, indent=2))
    from .._version import __version__

    info = {
        "codebase_version": fmt.CODEBASE_VERSION,
        "robot_type": first.robot or None,
        "total_episodes": report.episodes,
        "total_frames": report.frames,
        "total_tasks": len(tasks),
        "chunks_size": fmt.CHUNKS_SIZE,
        "data_files_size_in_mb": opts.data_file_mb,
        "video_files_size_in_mb": opts.video_file_mb,
        "fps": fps,
        "splits": {"train": f"0:{report.episodes}"},
        "data_path": fmt.DATA_PATH,
        "video_path": fmt.VIDEO_PATH if opts.video != "none" else None,
        "features": features,
        "e2data": {
            "version": __version__,
            "store": str(store.path),
            "conventions": CONVENTIONS,
            "cameras": {
                c: {
                    "width": m["size"][0],
                    "height": m["size"][1],
                    "wrist": m["wrist"],
                    "calibrated_episodes": calibrated[c],
                }
                for c, m in cams.items()
            },
            "action": {
                "space": opts.action_space,
                "horizon": opts.action_horizon,
                "camera": opts.action_camera,
                "layout": ACTION_LAYOUT,
            },
            "targets": {"horizon": horizon, "stride": 1, "layout": ACTION_LAYOUT} if opts.targets else None,
            "stats": "e2data stats: exact min/max/mean/std; quantiles from KLL sketches (k = 400, rank error 0.68 %)",
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
