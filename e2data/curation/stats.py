"""Dataset statistics stored in the store, keyed to what they describe.

Fields (each per dimension: count, mean, std, min, max, q01, q10, q50, q90, q99; see ``sketch``):
``targets/step`` (H*10 dims: step k = 1..H by component ``targets.COMPONENTS`` of the chosen action
space, every camera's targets, masked steps and uncalibrated cameras excluded), ``targets/pooled`` (10 dims
over all valid steps),
``ee_translation`` (3, metres, T_base_ee), ``gripper`` (1, openness), ``gripper_cmd``, ``joints/<J>``
(J dims, radians) and ``image`` (3 RGB channels, 0..255, on a sample: ``image_frames`` evenly spaced
frames per episode and camera, every 4th pixel in each direction).

A stats entry is stored under ``stats/<id>`` (attribute ``stats``) where id hashes its *descriptor*: the
episode set (a hash of the selected episodes' uids), the calibration in force, the action space, horizon,
stride, cameras, split and --where. ``lookup`` recomputes the descriptor of the store as it is now and
returns only an exact match; an entry whose parameters match but whose episodes or calibration differ is
``stale`` and never returned.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json

import numpy as np

from .. import targets
from ..errors import E2DataError
from . import sketch

GROUP = "stats"
VERSION = 1
ACTION_SPACES = targets.ACTION_SPACES
PIXEL_STEP = 4
TARGET_DIMS = len(targets.COMPONENTS)  # the target layout's owner is ``targets``


def target_chunks(ep, camera: str, action_space: str, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(T,H,10) targets of ``camera`` in ``action_space`` for k = 1..horizon at the episode's stride, and the
    (T,H) mask: the stored targets when they are the ones asked for, else ``targets.chunk`` of the poses."""
    spec = targets.TargetSpec.from_attrs(ep.target_spec, horizon)
    cam = ep.cameras[camera]
    if action_space == "ours" and horizon <= int(ep.target_spec.get("horizon", 0)):
        return np.asarray(cam.targets[:, :horizon], dtype=np.float32), np.asarray(
            cam.targets_mask[:, :horizon], dtype=bool
        )
    gripper = targets.gripper_for_targets(ep.gripper, ep.gripper_cmd)
    y, mask = targets.chunk(np.asarray(cam.pose), np.asarray(ep.ee_pose, dtype=np.float64), gripper, spec, action_space)
    return y, targets.camera_mask(mask, cam.calibrated)  # an uncalibrated camera's targets are masked


def _image_sample(cam, frames: int) -> np.ndarray:
    T = len(cam)
    if frames <= 0 or T == 0:
        return np.zeros((0, 3))
    steps = np.unique(np.linspace(0, T - 1, min(frames, T)).round().astype(int))
    return np.concatenate([cam.frame(int(t))[::PIXEL_STEP, ::PIXEL_STEP].reshape(-1, 3) for t in steps]).astype(
        np.float64
    )


def accumulate(
    episodes,
    action_space: str,
    horizon: int,
    cameras=None,
    image_frames: int = 2,
    k: int = sketch.SKETCH_K,
    progress=None,
) -> sketch.Accumulator:
    """The partial statistics of ``episodes`` (EpisodeViews): one shard's work, mergeable with others'."""
    if action_space not in ACTION_SPACES:
        raise E2DataError(f"--action-space {action_space!r}: expected one of {', '.join(ACTION_SPACES)}")
    acc = sketch.Accumulator(k)
    for ep in episodes:
        cams = [c for c in (cameras or list(ep.cameras)) if c in ep.cameras]
        for c in cams:
            y, mask = target_chunks(ep, c, action_space, horizon)
            y = np.where(mask[..., None], y, np.nan)
            acc.update("targets/step", y.reshape(len(y), horizon * TARGET_DIMS))
            acc.update("targets/pooled", y.reshape(-1, TARGET_DIMS))
            if image_frames:
                acc.update("image", _image_sample(ep.cameras[c], image_frames))
        acc.update("ee_translation", np.asarray(ep.ee_pose)[:, :3, 3])
        acc.update("gripper", np.asarray(ep.gripper)[:, None])
        if ep.gripper_cmd is not None:
            acc.update("gripper_cmd", np.asarray(ep.gripper_cmd)[:, None])
        if ep.joints is not None:
            acc.update(f"joints/{ep.joints.shape[1]}", np.asarray(ep.joints))
        if progress:
            progress(1)
    return acc


def _shard(store_path: str, indices: list[int], kw: dict) -> dict:
    from ..store.reader import open_store

    s = open_store(store_path)
    return accumulate([s.episode(i) for i in indices], **kw).to_state()


def compute(
    store,
    indices: list[int],
    action_space: str,
    horizon: int,
    cameras=None,
    image_frames: int = 2,
    workers: int = 1,
    shards: int | None = None,
    progress=None,
) -> sketch.Accumulator:
    """Statistics of the episodes ``indices`` of ``store``: in this process, or in ``shards`` parts on
    ``workers`` Dask worker processes, merged."""
    kw = dict(action_space=action_space, horizon=horizon, cameras=cameras, image_frames=image_frames)
    if workers <= 1:
        return accumulate((store.episode(i) for i in indices), progress=progress, **kw)
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise E2DataError("--workers needs Dask distributed: pip install 'e2data[scale]'") from None
    n = shards or workers
    parts = [indices[i::n] for i in range(n)]
    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        total = sketch.Accumulator()
        for fut in as_completed([client.submit(_shard, store.path, p, kw, pure=False) for p in parts if p]):
            total.merge(sketch.Accumulator.from_state(fut.result()))
            if progress:
                progress(len(parts[0]))
    return total


# --------------------------------------------------------------------------- what the stats describe
def descriptor(
    store,
    indices: list[int],
    action_space: str,
    horizon: int,
    cameras=None,
    split=None,
    where=None,
    image_frames: int = 2,
) -> dict:
    from ..store.calibrations import in_force
    from .splits import definition

    entries = [store.index[i] for i in indices]
    uids = sorted(f"{e.run}/{e.key}" for e in entries)
    strides = sorted({int(e.segment.targets.get("stride", 1)) for e in entries})
    split_def = None
    if split:
        name, d = definition(store)
        split_def = {"name": name, "part": split, **{k: d.get(k) for k in ("val", "test", "by", "seed", "where")}}
    return {
        "version": VERSION,
        "episodes": hashlib.sha1("\n".join(uids).encode()).hexdigest(),
        "count": len(uids),
        "calibration": in_force(store.root) or "source",
        "action_space": action_space,
        "horizon": int(horizon),
        "stride": strides,
        "cameras": sorted(cameras) if cameras else None,
        "split": split_def,
        "where": where or None,
        "image_frames": int(image_frames),
    }


def _params(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in ("episodes", "count", "calibration")}


def entry_id(d: dict) -> str:
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def write(path: str, d: dict, acc: sketch.Accumulator) -> dict:
    """Store the statistics ``acc`` described by ``d``; stale entries of the same parameters are removed."""
    from ..store.layout import open_root

    root = open_root(path, mode="r+")
    group = root.require_group(GROUP)
    entry = {
        "id": entry_id(d),
        "descriptor": d,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "sketch": {"kind": "Apache DataSketches KLL (floats)", "k": acc.k, "rank_error": sketch.rank_error(acc.k)},
        "fields": {n: f.summary() for n, f in sorted(acc.fields.items())},
    }
    g = group.require_group(entry["id"])
    g.attrs["stats"] = entry  # the commit of this entry: one atomic metadata replace
    for name, old in list(group.groups()):
        a = old.attrs.get("stats", {})
        if name != entry["id"] and _params(a.get("descriptor", {})) == _params(d):
            del group[name]
    return entry


def stored(store) -> list[dict]:
    """Every stored entry, each with ``current`` (it describes the store as it is now) added."""
    if GROUP not in store.root:
        return []
    out = []
    for _, g in sorted(store.root[GROUP].groups(), key=lambda x: x[0]):
        e = g.attrs.get("stats")
        if e:
            out.append(dict(e))
    return out


def lookup(
    store,
    indices: list[int],
    action_space: str,
    horizon: int,
    cameras=None,
    split=None,
    where=None,
    image_frames: int | None = 2,
) -> tuple[dict | None, str]:
    """(entry, state) for the statistics of exactly this selection: state is 'current' (entry returned),
    'stale' (stored for other episodes or another calibration; None returned) or 'missing'.
    ``image_frames=None`` accepts any image sample (for users of the target statistics only)."""
    d = descriptor(store, indices, action_space, horizon, cameras, split, where, image_frames or 0)

    def same(e: dict, params_only: bool) -> bool:
        a, b = dict(e.get("descriptor", {})), dict(d)
        if image_frames is None:
            a.pop("image_frames", None), b.pop("image_frames", None)
        return _params(a) == _params(b) if params_only else a == b

    entries = stored(store)
    for e in entries:
        if same(e, params_only=False):
            return e, "current"
    if any(same(e, params_only=True) for e in entries):
        return None, "stale"
    return None, "missing"


def for_training(
    store_path: str,
    action_space: str,
    horizon: int,
    cameras=None,
    split: str | None = "train",
    where: str | None = None,
) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """Per-step mean and std ((H,10) float32) of the stored statistics that match a training run's data
    exactly, with the entry; None when the store has none for it (then the trainer computes its own).
    ``split`` is the part of the store's default split the run trains on (None: every episode)."""
    from ..store.reader import open_store
    from .select import select_episodes
    from .splits import definition

    s = open_store(store_path)
    if split and definition(s) is None:
        split = None
    indices = select_episodes(s, where=where, split=split)
    entry, _ = lookup(s, indices, action_space, horizon, cameras, split, where, image_frames=None)
    if entry is None:
        return None
    f = entry["fields"]["targets/step"]
    mean, std = (
        np.array([np.nan if v is None else v for v in f[key]], dtype=np.float32).reshape(horizon, TARGET_DIMS)
        for key in ("mean", "std")
    )
    return mean, std, entry
