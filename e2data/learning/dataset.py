"""A torch ``Dataset`` over one or more stores: one sample = the cameras of one step and its target chunk.

Frames and units (every sample, numpy arrays that the default collate turns into tensors):

=============== ================ ======================================================================
key             shape / dtype    meaning
=============== ================ ======================================================================
images          (N,3,S,S) uint8  RGB of up to N cameras, aspect kept, resized to fit S and centre-padded
image_mask      (N,S,S) bool     True on real pixels (False on padding and on padded cameras)
camera_mask     (N,) bool        True for real cameras; padded ones copy K and pose of the last real one
K               (N,3,3) f32      intrinsics of the resized, padded images (px, pixel-centre convention)
T_ref_cam       (N,4,4) f32      camera i -> reference camera (camera 0), metres, OpenCV axes
T_ref_ee        (4,4) f32        end-effector pose in the reference camera frame
gripper         () f32           measured openness mapped to [-1 closed, 1 open]
target          (H,10) f32       [t(3), rot6d(6), gripper] of the chosen action space, ref camera
target_mask     (H,) bool        False where the future step ran past the episode end (clamped)
language        str              the instruction (random among an episode's prompts in training)
T_base_ref      (4,4) f64        reference camera -> base (for decoding; the model never sees it)
ee_pose         (4,4) f64        T_base_ee at the step (for decoding; the model never sees it)
store/episode/t int              where the sample came from; ``ref_camera`` str: its camera name
=============== ================ ======================================================================

Only relative quantities (camera-to-camera poses, EE in the reference camera) reach the model, so
everything it sees is unchanged when the base frame moves (``observation.build_observation``, shared with
closed-loop evaluation). Targets come from ``e2data.targets``: for ``action_space='ours'`` up to the
stored horizon they are the stored cache of the reference camera; the baselines ``ee``/``be``/``ce``
(and ``full``) and longer horizons are ``targets.chunk`` of the stored poses.

An ``(index, sample_seed)`` pair (what ``sampling.MixtureSampler`` yields) gives a training sample: the
sample seed drives camera shuffling (the reference camera is random per sample) and prompt choice. An
integer index gives the deterministic evaluation sample (cameras in configured order, reference = the first).
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from dataclasses import asdict, dataclass, field

import numpy as np
from torch.utils.data import Dataset

from .. import images as imgs
from .. import targets
from ..errors import E2DataError
from .observation import build_observation


# --------------------------------------------------------------------------- configuration
@dataclass
class DataConfig:
    """What to load. ``stores`` paths with mixture ``weights`` (default equal per store, not per step);
    ``cameras`` names in order (then ``max_cameras`` = their number; None = each episode's cameras in
    stored order, at most ``max_cameras``);
    images fit into ``image_size`` px squares; ``horizon`` future steps (stride = the store's)."""

    stores: list[str]
    weights: list[float] | None = None
    cameras: list[str] | None = None
    max_cameras: int = 3
    image_size: int = 96
    horizon: int = 16
    action_space: str = "ours"
    val_fraction: float = 0.1
    seed: int = 0
    shuffle_cameras: bool = True
    success_only: bool = False
    cache_episodes: int = 128

    def __post_init__(self):
        self.stores = [str(s) for s in self.stores]
        if not self.stores:
            raise E2DataError("no store given: pass --store PATH")
        if self.weights is not None:
            self.weights = [float(w) for w in self.weights]
            if len(self.weights) != len(self.stores) or any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
                raise E2DataError(f"--weights {self.weights}: expected {len(self.stores)} non-negative numbers (one per store) with a positive sum")
        if self.action_space not in targets.ACTION_SPACES:
            raise E2DataError(f"--action-space {self.action_space!r}: expected one of {', '.join(targets.ACTION_SPACES)}")
        if self.cameras is not None and not self.cameras:
            self.cameras = None
        if self.cameras is not None:  # named cameras: exactly that many slots
            self.max_cameras = len(self.cameras)
        if not 0.0 <= self.val_fraction < 1.0:
            raise E2DataError(f"--val-fraction {self.val_fraction}: expected 0 <= f < 1")
        if self.horizon < 1 or self.image_size < 16 or self.max_cameras < 1:
            raise E2DataError("--horizon must be >= 1, --image-size >= 16 and at least one camera")

    def to_dict(self) -> dict:
        return asdict(self)


def _split_value(seed: int, source: str, source_id: str) -> float:
    """A uniform number in [0,1) that depends only on the seed and the episode's identity (stable when a
    store grows or is merged with others)."""
    h = hashlib.sha1(f"{seed}:{source}:{source_id}".encode()).digest()
    return int.from_bytes(h[:8], "little") / 2.0**64


@dataclass
class _Episode:
    store: int
    episode: int
    steps: int
    cameras: list[str]
    source_id: str


@dataclass
class _Index:
    episodes: list[_Episode] = field(default_factory=list)
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=np.int64))  # sample offsets, len+1


# --------------------------------------------------------------------------- dataset
class StoreDataset(Dataset):
    """Map-style dataset (``torch.utils.data.Dataset`` protocol) over the ``split`` ('train', 'val' or
    'all') of the stores in ``config``. Samples are the steps t of an episode with at least one future
    step (t < T-1). Workers open each store once (lazily, per process)."""

    def __init__(self, config: DataConfig, split: str = "train"):
        if split not in ("train", "val", "all"):
            raise ValueError("split must be 'train', 'val' or 'all'")
        self.config, self.split = config, split
        self._pid = None
        self._stores = None
        self._cache: OrderedDict = OrderedDict()
        self._prefetched: dict[tuple, bytes] = {}
        self.open_count = 0
        stores = self._open()
        self.index, self.store_ranges, self.camera_sizes = self._build_index(stores)
        if len(self) == 0:
            raise E2DataError(f"no {split} samples in {', '.join(config.stores)} (episodes need >= 2 steps and the cameras {config.cameras})")

    # ------------------------------------------------------------------ stores (opened once per process)
    def _open(self):
        from ..store.reader import open_store

        if self._stores is None or self._pid != os.getpid():
            if self._pid != os.getpid():  # a forked worker: never reuse the parent's handles (object-store
                self.open_count = 0       # clients hold event loops and connections that do not survive a fork)
            self._stores = [open_store(p) for p in self.config.stores]
            self._pid = os.getpid()
            self._cache = OrderedDict()
            self.open_count += 1
        return self._stores

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_stores"], state["_pid"], state["_cache"], state["open_count"] = None, None, OrderedDict(), 0
        return state

    def _episode_view(self, d: int, e: int):
        stores = self._open()  # first: a forked worker drops the parent's cached views
        key = (d, e)
        ep = self._cache.get(key)
        if ep is None:
            ep = stores[d].episode(e)
            self._cache[key] = ep
            if len(self._cache) > self.config.cache_episodes:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return ep

    def _build_index(self, stores):
        c = self.config
        per_store: list[list[_Episode]] = []
        camera_sizes: dict[str, tuple[int, int]] = {}
        for d, s in enumerate(stores):
            eps, split_vals = [], []
            for entry in s.index:
                if c.success_only and not entry.success:
                    continue
                avail = list(entry.cameras)
                cams = [n for n in (c.cameras or avail) if n in avail][: c.max_cameras]
                if entry.steps < 2 or not cams:
                    continue
                eps.append(_Episode(d, entry.index, entry.steps, cams, entry.source_id))
                split_vals.append(_split_value(c.seed, entry.source, entry.source_id))
            if eps:
                declared = s.index.cameras
                for n in {n for ep in eps for n in ep.cameras}:
                    camera_sizes.setdefault(n, (declared[n].width, declared[n].height))
            is_val = [v < c.val_fraction for v in split_vals]
            if c.val_fraction > 0 and len(eps) >= 2 and not any(is_val):
                is_val[int(np.argmin(split_vals))] = True
            if is_val and all(is_val):
                is_val[int(np.argmax(split_vals))] = False
            keep = {"train": lambda v: not v, "val": lambda v: v, "all": lambda v: True}[self.split]
            per_store.append([ep for ep, v in zip(eps, is_val) if keep(v)])
        index = _Index()
        ranges = []
        for eps in per_store:
            start = len(index.episodes)
            index.episodes.extend(eps)
            ranges.append((start, len(index.episodes)))
        sizes = np.array([ep.steps - 1 for ep in index.episodes], dtype=np.int64)
        index.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        store_ranges = [(int(index.offsets[a]), int(index.offsets[b])) for a, b in ranges]
        return index, store_ranges, camera_sizes

    # ------------------------------------------------------------------ protocol
    def __len__(self) -> int:
        return int(self.index.offsets[-1])

    def locate(self, i: int) -> tuple[_Episode, int]:
        """Global sample index -> (episode entry, step t)."""
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = int(np.searchsorted(self.index.offsets, i, side="right") - 1)
        return self.index.episodes[k], int(i - self.index.offsets[k])

    def episodes(self) -> list[tuple[int, int]]:
        """(store, episode) pairs in this split."""
        return [(e.store, e.episode) for e in self.index.episodes]

    def _plan(self, item) -> tuple:
        """(entry, t, cams, rng, index) of a sample index or an (index, sample_seed) pair."""
        if isinstance(item, (tuple, list)):
            i, sample_seed = int(item[0]), int(item[1])
            rng = np.random.default_rng([self.config.seed, sample_seed])
        else:
            i, rng = int(item), None
        entry, t = self.locate(i)
        cams = list(entry.cameras)
        if rng is not None and self.config.shuffle_cameras:
            cams = [cams[j] for j in rng.permutation(len(cams))]
        return entry, t, cams, rng, i

    def __getitem__(self, item) -> dict:
        entry, t, cams, rng, i = self._plan(item)
        return self.sample(entry, t, cams, rng, index=i)

    def __getitems__(self, items: list) -> list[dict]:
        """A batch (torch's batched fetch): the frames of all its samples are read first, together, one
        ``Store.encoded_frames`` call per store (one round of concurrent ranged GETs on object stores)."""
        wanted: dict[int, list] = {}
        for item in items:
            entry, t, cams, _, _ = self._plan(item)
            views = self._episode_view(entry.store, entry.episode).cameras
            wanted.setdefault(entry.store, []).extend(((entry.store, entry.episode, c, t), views[c]) for c in cams)
        for d, frames in wanted.items():
            got = self._open()[d].encoded_frames([(view, key[3]) for key, view in frames])
            self._prefetched.update((key, data) for (key, _), data in zip(frames, got))
        try:
            return [self[item] for item in items]
        finally:
            self._prefetched.clear()

    def sample(self, entry: _Episode, t: int, cams: list[str], rng=None, index: int = -1) -> dict:
        """Build the sample of step ``t`` with cameras ``cams`` (reference = cams[0])."""
        ep = self._episode_view(entry.store, entry.episode)
        views = ep.cameras
        keys = [(entry.store, entry.episode, c, t) for c in cams]
        if all(k in self._prefetched for k in keys):  # read by __getitems__ with the rest of the batch
            encoded = [self._prefetched[k] for k in keys]
        else:
            encoded = self._open()[entry.store].encoded_frames([(views[c], t) for c in cams])
        frames = [imgs.decode(b) for b in encoded]
        obs = build_observation(frames, [views[c].K[t] for c in cams], [views[c].pose[t] for c in cams],
                                ep.ee_pose[t], float(ep.gripper[t]), self.config.image_size, self.config.max_cameras)
        target, mask = self.target(ep, t, cams[0])
        prompts = [p for p in ep.language if p] or [""]
        lang = prompts[int(rng.integers(len(prompts)))] if rng is not None else prompts[0]
        obs.update(target=target, target_mask=mask, language=lang, store=entry.store, episode=entry.episode, t=t,
                   index=index, ref_camera=cams[0])
        return obs

    def target(self, ep, t: int, ref: str) -> tuple[np.ndarray, np.ndarray]:
        """(H,10) float32 target of step t in camera ``ref`` and its (H,) mask."""
        horizon, space = self.config.horizon, self.config.action_space
        if space == "ours" and horizon <= targets.TargetSpec.from_attrs(ep.target_spec).horizon:  # the stored cache
            return (np.asarray(ep.cameras[ref].targets[t, :horizon], dtype=np.float32),
                    np.asarray(ep.targets_mask[t, :horizon], dtype=bool))
        spec = targets.TargetSpec.from_attrs(ep.target_spec, horizon=horizon)
        y, mask = targets.chunk(ep.cameras[ref].pose, ep.ee_pose, targets.gripper_for_targets(ep.gripper, ep.gripper_cmd),
                                spec, space, steps=[t])
        return y[0], mask[0]

    def target_only(self, i: int, sample_seed: int | None = None) -> np.ndarray:
        """The (H,10) target of a sample without decoding images (for normalisation statistics)."""
        entry, t = self.locate(i)
        cams = list(entry.cameras)
        if sample_seed is not None and self.config.shuffle_cameras:
            rng = np.random.default_rng([self.config.seed, sample_seed])
            cams = [cams[j] for j in rng.permutation(len(cams))]
        return self.target(self._episode_view(entry.store, entry.episode), t, cams[0])[0]
