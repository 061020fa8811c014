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
                                 (and everywhere for an uncalibrated camera: ``targets.camera_mask``)
language        str              the instruction (random among an episode's prompts in training)
T_base_ref      (4,4) f64        reference camera -> base (for decoding; the model never sees it)
ee_pose         (4,4) f64        T_base_ee at the step (for decoding; the model never sees it)
store/episode/t int              where the sample came from; ``ref_camera`` str: its camera name
=============== ================ ======================================================================

Only relative quantities (camera-to-camera poses, EE in the reference camera) reach the model, so
everything it sees is unchanged when the base frame moves (``observation``, shared with closed-loop
evaluation). Targets come from ``e2data.targets`` (one rule, ``StoreDataset.target``): for
``action_space='ours'`` up to the stored horizon they are the stored cache of the reference camera; the
baselines ``ee``/``be``/``ce`` (and ``full``) and longer horizons are ``targets.chunk`` of the stored poses.

Uncalibrated cameras (stored ``calibrated: false`` with a placeholder pose, under the calibration in force)
are skipped: an episode keeps its calibrated cameras, one with none left gives no samples, and
``StoreDataset.uncalibrated`` counts what was skipped. ``include_uncalibrated`` uses them as stored: with the
placeholder pose (the identity for every converter here) the "camera" frame is the base frame, so their
targets are the end-effector's motion expressed in the base frame, not camera-relative ones.

An ``(index, sample_seed)`` pair (what ``sampling.MixtureSampler`` yields) gives a training sample: the
sample seed drives camera shuffling (the reference camera is random per sample) and prompt choice. An
integer index gives the deterministic evaluation sample (cameras in configured order, reference = the first).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections import OrderedDict
from dataclasses import asdict, dataclass

import numpy as np
from torch.utils.data import Dataset

from .. import targets
from ..errors import E2DataError
from .episodes import Episode, build_index, no_mask, require_masks
from .observation import ROBOT_MASK_FILL, assemble, check_mask_mode, decode_fitted, image_fit, mask_fit, packed_fill


class NoSamples(E2DataError):
    """A split of the stores has no sample under the configuration (no episode in it, or none with two steps
    and a usable camera). ``train`` skips validation on this error alone."""


# --------------------------------------------------------------------------- configuration
@dataclass
class DataConfig:
    """What to load. ``stores`` paths with mixture ``weights`` (default equal per store, not per step);
    ``cameras`` names in order (then ``max_cameras`` = their number; None = each episode's cameras in
    stored order, at most ``max_cameras``);
    images fit into ``image_size`` px squares (JPEG frames decoded at a reduced DCT scale when that is at most
    half the stored size, video frames scaled in their colour conversion, unless ``reduced_decode`` is False:
    ``observation.decode_fitted``, ``store.video.rgb``); ``horizon``
    future steps (stride = the store's); ``steps_per_episode`` consecutive training draws share an episode
    (``sampling.MixtureSampler``; 1 = every draw independent); ``mask_robot`` 'arm' or 'robot' fills the
    robot's pixels of every camera with ``observation.ROBOT_MASK_FILL`` from its stored ``robot_mask``
    (``observation.ROBOT_MASK_MODES``; every training camera must have masks), ``mask_fill`` RGB, at the scale
    ``mask_scale`` says (``observation.MASK_SCALES``: 'decoded', the frame's reduced decode, or 'stored')."""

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
    steps_per_episode: int = 1
    reduced_decode: bool = True
    split: str | None = None  # a part (train/val/test) of each store's default named split (``e2data split``)
    where: str | None = None  # SQL over each store's episode table (``e2data episodes --where``)
    include_uncalibrated: bool = False  # use uncalibrated cameras with their placeholder poses (module docstring)
    mask_robot: str = "none"  # none | arm | robot (observation.ROBOT_MASK_MODES)
    mask_fill: tuple[int, int, int] = ROBOT_MASK_FILL  # RGB uint8 of the filled pixels
    mask_scale: str = "decoded"  # where the fill is applied (observation.mask_fit); checkpoints record it

    def __post_init__(self):
        self.stores = [str(s) for s in self.stores]
        if not self.stores:
            raise E2DataError("no store given: pass --store PATH")
        if self.weights is not None:
            self.weights = [float(w) for w in self.weights]
            if len(self.weights) != len(self.stores) or any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
                raise E2DataError(
                    f"--weights {self.weights}: expected {len(self.stores)} non-negative numbers (one per store) "
                    "with a positive sum"
                )
        if self.action_space not in targets.ACTION_SPACES:
            raise E2DataError(
                f"--action-space {self.action_space!r}: expected one of {', '.join(targets.ACTION_SPACES)}"
            )
        if self.cameras is not None and not self.cameras:
            self.cameras = None
        if self.cameras is not None:  # named cameras: exactly that many slots
            self.max_cameras = len(self.cameras)
        if self.split is not None and self.split not in ("train", "val", "test"):
            raise E2DataError(f"--split {self.split!r}: expected one of train, val, test")
        if not 0.0 <= self.val_fraction < 1.0:
            raise E2DataError(f"--val-fraction {self.val_fraction}: expected 0 <= f < 1")
        check_mask_mode(self.mask_robot, self.mask_scale)
        self.mask_fill = tuple(int(v) for v in self.mask_fill)
        if len(self.mask_fill) != 3 or not all(0 <= v <= 255 for v in self.mask_fill):
            raise E2DataError(f"mask_fill {self.mask_fill}: expected an RGB colour, three integers 0..255")
        if self.steps_per_episode < 1:
            raise E2DataError(f"--steps-per-episode {self.steps_per_episode}: expected an integer >= 1")
        if self.horizon < 1 or self.image_size < 16 or self.max_cameras < 1:
            raise E2DataError("--horizon must be >= 1, --image-size >= 16 and at least one camera")

    def to_dict(self) -> dict:
        return asdict(self)


class _SampleDraws:
    """The random choices of one training sample, from (seed, sample_seed) alone: a camera order and a prompt.

    Two 64-bit words of a BLAKE2b hash of the pair (no generator state per sample): the first picks one of
    the n! camera orders (factorial number system), the second the prompt."""

    def __init__(self, seed: int, sample_seed: int):
        digest = hashlib.blake2b(f"{seed}:{sample_seed}".encode(), digest_size=16).digest()
        self.words = (int.from_bytes(digest[:8], "little"), int.from_bytes(digest[8:], "little"))

    def order(self, n: int) -> list[int]:
        code, pool, out = self.words[0] % math.factorial(n), list(range(n)), []
        for k in range(n, 0, -1):
            j, code = divmod(code, math.factorial(k - 1))
            out.append(pool.pop(j))
        return out

    def choice(self, n: int) -> int:
        return self.words[1] % n


class _Loaded:
    """One episode as samples read it, kept in the dataset's LRU cache (per process): the view, its prompts,
    the stored target horizon and, per camera list, the cameras' K (C,T,3,3) and poses (C,T,4,4) stacked so
    that a sample gathers its cameras' geometry in one indexing operation, and their image fits.

    With ``config.mask_robot`` the cameras' fits are ``observation.mask_fit``'s (the fill at the decoded scale
    1/r) and each camera's robot mask is read whole when the episode is first sampled (its ``robot_mask``
    array, one read) and kept as the bits of the pixels to fill at that scale (``observation.packed_fill``:
    T*H*W/(8 r^2) bytes per camera, the cache's memory cost); a sample unpacks the bits of its step."""

    def __init__(self, view, config: DataConfig):
        self.view, self.config = view, config
        self.prompts = [p for p in view.language if p] or [""]
        self.stored_horizon = targets.TargetSpec.from_attrs(view.target_spec).horizon
        self.ee_pose, self.gripper = view.ee_pose, view.gripper
        self._stacks: dict[tuple[str, ...], tuple] = {}
        self._bits: dict[str, np.ndarray] = {}

    def cameras(self, names: tuple[str, ...]):
        """-> (camera views, image fits, K (C,T,3,3), poses (C,T,4,4), {name: slot}) for ``names``."""
        stack = self._stacks.get(names)
        if stack is None:
            views = [self.view.cameras[n] for n in names]
            cfg, size = self.config, self.config.image_size
            if cfg.mask_robot != "none":  # every camera (any encoding) decoded and filled at mask_fit's scale
                fits = [mask_fit(v.width, v.height, size, cfg.reduced_decode, cfg.mask_scale) for v in views]
            else:
                fits = [image_fit(v.width, v.height, size, cfg.reduced_decode and v.encoding == "jpeg") for v in views]
            stack = (
                views,
                fits,
                np.stack([v.K for v in views]).astype(np.float64),
                np.stack([v.pose for v in views]).astype(np.float64),
                {n: i for i, n in enumerate(names)},
            )
            self._stacks[names] = stack
        return stack

    def fill_pixels(self, name: str, t: int, fit) -> np.ndarray:
        """(H/r,W/r) bool: the pixels of camera ``name`` at step ``t`` that ``config.mask_robot`` fills, at the
        scale 1/r of its ``fit`` (``cameras``; r = ``fit.reduce``)."""
        bits = self._bits.get(name)
        if bits is None:
            cam = self.view.cameras[name]
            labels = cam.robot_mask
            if labels is None:  # StoreDataset checks every camera up front; a store changed since then
                raise E2DataError(no_mask(self.config.mask_robot, self.view.index, self.view, name))
            bits = self._bits[name] = packed_fill(labels, self.config.mask_robot, fit.reduce)
        return np.unpackbits(bits[t], axis=-1, count=fit.width // fit.reduce).view(bool)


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
        self.open_count = 0
        self.episode_loads = 0  # episodes loaded into this process's cache (misses), counted per process
        # which episodes and cameras (learning/episodes.py); ``uncalibrated``: {"cameras": {name: episodes},
        # "episodes": n, "samples": n}, the uncalibrated cameras skipped and the episodes (with their samples)
        # left with no calibrated camera, over every store, before the split
        self.index = build_index(self._open(), config, split)
        self.store_ranges, self.camera_sizes, self.uncalibrated = (
            self.index.store_ranges,
            self.index.camera_sizes,
            self.index.uncalibrated,
        )
        if len(self) == 0 and self.uncalibrated["episodes"]:
            cams = ", ".join(f"{n} ({k} episodes)" for n, k in self.uncalibrated["cameras"].items())
            raise NoSamples(
                f"no calibrated camera in {', '.join(config.stores)}: {cams} uncalibrated (targets masked); "
                "calibrate them first (e2data calibrate run --episodes A:B --wrist CAMERA and/or --fixed CAMERAS "
                "--write; docs/calibrate.md) or pass --include-uncalibrated to train on their placeholder poses"
            )
        if len(self) == 0:
            raise NoSamples(
                f"no {split} samples in {', '.join(config.stores)} "
                f"(episodes need >= 2 steps and the cameras {config.cameras})"
            )
        if config.mask_robot != "none":
            require_masks(self._open(), self.index, config.mask_robot)

    # ------------------------------------------------------------------ stores (opened once per process)
    @property
    def stores(self) -> list:
        """The opened ``Store`` of each of ``config.stores``, in order (``Episode.store`` indexes it): this
        process's handles, opened on first use and again in a forked worker."""
        return self._open()

    def _open(self):
        from ..store.reader import open_store

        if self._stores is None or self._pid != os.getpid():
            if self._pid != os.getpid():
                # a forked worker never reuses the parent's handles (object-store clients hold event loops
                # and connections that do not survive a fork); its counters start at 0
                self.open_count = self.episode_loads = 0
            self._stores = [open_store(p) for p in self.config.stores]
            self._pid = os.getpid()
            self._cache = OrderedDict()
            self.open_count += 1
        return self._stores

    def before_fork(self) -> None:
        """Import here what every worker's first read needs, once, instead of in each forked worker: opening
        a store reads its metadata without zarr, so without this a worker forked before any array was read
        imports zarr itself before its first sample. No store handle is shared: each worker still opens its
        own (``stores``)."""
        import zarr  # noqa: F401

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_stores"], state["_pid"], state["_cache"], state["open_count"] = None, None, OrderedDict(), 0
        state["episode_loads"] = 0
        return state

    def _loaded(self, d: int, e: int) -> _Loaded:
        stores = self._open()  # first: a forked worker drops the parent's cached episodes
        key = (d, e)
        loaded = self._cache.get(key)
        if loaded is None:
            loaded = _Loaded(stores[d].episode(e), self.config)
            self.episode_loads += 1
            self._cache[key] = loaded
            if len(self._cache) > self.config.cache_episodes:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return loaded

    def episode_view(self, d: int, e: int):
        """The ``EpisodeView`` of episode ``e`` of store ``d`` (this process's LRU episode cache)."""
        return self._loaded(d, e).view

    # ------------------------------------------------------------------ protocol
    def __len__(self) -> int:
        return int(self.index.offsets[-1])

    def locate(self, i: int) -> tuple[Episode, int]:
        """Global sample index -> (episode entry, step t)."""
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = int(np.searchsorted(self.index.offsets, i, side="right") - 1)
        return self.index[k], int(i - self.index.offsets[k])

    def episodes(self) -> list[tuple[int, int]]:
        """(store, episode) pairs in this split."""
        return self.index.pairs()

    def _plan(self, item) -> tuple:
        """(entry, t, cams, draws, index) of a sample index or an (index, sample_seed) pair."""
        if isinstance(item, (tuple, list)):
            i, draws = int(item[0]), _SampleDraws(self.config.seed, int(item[1]))
        else:
            i, draws = int(item), None
        entry, t = self.locate(i)
        cams = list(entry.cameras)
        if draws is not None and self.config.shuffle_cameras:
            cams = [cams[j] for j in draws.order(len(cams))]
        return entry, t, cams, draws, i

    def __getitem__(self, item) -> dict:
        entry, t, cams, draws, i = self._plan(item)
        return self.sample(entry, t, cams, draws, index=i)

    def __getitems__(self, items: list) -> list[dict]:
        """A batch (torch's batched fetch): the frames of all its samples are read first, together, one
        ``Store.read_frames`` call per store (one round of concurrent ranged GETs on object stores; a video
        GOP read and decoded once for all the batch's frames in it)."""
        plans = [self._plan(item) for item in items]
        # the batch's episodes, held for the batch: each loaded once, whatever the cache size
        batch_episodes: dict[tuple[int, int], _Loaded] = {}
        wanted: dict[int, list] = {}
        for k, (entry, t, cams, _, _) in enumerate(plans):
            key = (entry.store, entry.episode)
            if key not in batch_episodes:
                batch_episodes[key] = self._loaded(*key)
            views, fits, _, _, slot = batch_episodes[key].cameras(tuple(entry.cameras))
            wanted.setdefault(entry.store, []).extend((k, views[slot[c]], t, fits[slot[c]]) for c in cams)
        encoded: list[list] = [[] for _ in plans]
        for d, frames in wanted.items():
            read = self._open()[d].read_frames(
                [(v, t) for _, v, t, _ in frames], sizes=self._sizes(f[3] for f in frames)
            )
            for (k, _, _, _), data in zip(frames, read):
                encoded[k].append(data)
        return [
            self.sample(
                entry, t, cams, draws, index=i, encoded=frames, loaded=batch_episodes[entry.store, entry.episode]
            )
            for (entry, t, cams, draws, i), frames in zip(plans, encoded)
        ]

    def sample(
        self,
        entry: Episode,
        t: int,
        cams: list[str],
        draws: _SampleDraws | None = None,
        index: int = -1,
        encoded: list | None = None,
        loaded: _Loaded | None = None,
    ) -> dict:
        """Build the sample of step ``t`` with cameras ``cams`` (reference = cams[0]); ``encoded``: the
        cameras' frames as ``Store.read_frames`` gives them and ``loaded`` the episode when already read
        (``__getitems__``)."""
        loaded = loaded or self._loaded(entry.store, entry.episode)
        views, fits, K, pose, slot = loaded.cameras(tuple(entry.cameras))
        order = [slot[c] for c in cams]
        if encoded is None:
            encoded = self._open()[entry.store].read_frames(
                [(views[j], t) for j in order], sizes=self._sizes(fits[j] for j in order)
            )
        if self.config.mask_robot == "none":
            images = [decode_fitted(data, fits[j]) for data, j in zip(encoded, order)]
        else:
            images = [
                decode_fitted(data, fits[j], loaded.fill_pixels(views[j].name, t, fits[j]), self.config.mask_fill)
                for data, j in zip(encoded, order)
            ]
        obs = assemble(
            images,
            [fits[j] for j in order],
            K[order, t],
            pose[order, t],
            loaded.ee_pose[t],
            float(loaded.gripper[t]),
            self.config.max_cameras,
        )
        target, mask = self._target(loaded.view, views[order[0]], t, loaded.stored_horizon)
        prompts = loaded.prompts
        lang = prompts[draws.choice(len(prompts))] if draws is not None else prompts[0]
        obs.update(
            target=target,
            target_mask=mask,
            language=lang,
            store=entry.store,
            episode=entry.episode,
            t=t,
            index=index,
            ref_camera=cams[0],
        )
        return obs

    def _sizes(self, fits) -> list | None:
        """(w, h) per frame for ``Store.read_frames``: video frames scaled in their colour conversion to their
        fit (``video.rgb``), or with ``mask_robot`` to the fill's scale 1/r (then filled and fitted), unless
        ``reduced_decode`` is False (then full size, resized like JPEG frames)."""
        if not self.config.reduced_decode:
            return None
        if self.config.mask_robot != "none":
            return [(f.width // f.reduce, f.height // f.reduce) for f in fits]
        return [(f.new_width, f.new_height) for f in fits]

    def target(self, ep, t: int, ref: str) -> tuple[np.ndarray, np.ndarray]:
        """(H,10) float32 target of step t of the episode view ``ep`` in camera ``ref`` and its (H,) mask:
        what a sample with reference camera ``ref`` carries (``_target``)."""
        return self._target(ep, ep.cameras[ref], t, targets.TargetSpec.from_attrs(ep.target_spec).horizon)

    def _target(self, ep, cam, t: int, stored_horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """The one rule for a target: (H,10) float32 [t, rot6d, gripper] of step t in camera view ``cam`` of
        ``ep`` (stored horizon ``stored_horizon``) and its (H,) mask. ``action_space='ours'`` with H at most
        the stored horizon reads the stored cache (the first H steps of ``cam.targets``); any other space or
        a longer H is ``targets.chunk`` of the stored poses (the function that wrote the cache)."""
        horizon, space = self.config.horizon, self.config.action_space
        if space == "ours" and horizon <= stored_horizon:
            y, mask = np.asarray(cam.targets[t, :horizon], dtype=np.float32), ep.horizon_mask[t, :horizon]
            return y, self._camera_mask(cam, mask)
        spec = targets.TargetSpec.from_attrs(ep.target_spec, horizon=horizon)
        y, mask = targets.chunk(
            cam.pose, ep.ee_pose, targets.gripper_for_targets(ep.gripper, ep.gripper_cmd), spec, space, steps=[t]
        )
        return y[0], self._camera_mask(cam, mask[0])

    def _camera_mask(self, cam, horizon_mask) -> np.ndarray:
        """(H,) validity of the reference camera's targets (``targets.camera_mask``; with ``include_uncalibrated``
        an uncalibrated camera's placeholder targets count as valid)."""
        return targets.camera_mask(
            np.asarray(horizon_mask, dtype=bool), cam.calibrated or self.config.include_uncalibrated
        )

    def target_only(self, i: int, sample_seed: int | None = None) -> np.ndarray:
        """The (H,10) target of a sample without decoding images (for normalisation statistics)."""
        entry, t = self.locate(i)
        cams = list(entry.cameras)
        if sample_seed is not None and self.config.shuffle_cameras:
            cams = [cams[j] for j in _SampleDraws(self.config.seed, sample_seed).order(len(cams))]
        loaded = self._loaded(entry.store, entry.episode)
        return self._target(loaded.view, loaded.view.cameras[cams[0]], t, loaded.stored_horizon)[0]
