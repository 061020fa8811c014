"""Which episodes, cameras and samples a training dataset reads: its episode index, built column by column.

``build_index(stores, config, split)`` decides, for every visible episode of every store (``StoreIndex``
order), whether the dataset keeps it and with which cameras, under these rules (the same for every store):

* kept when it passes ``config.where`` (``curation.select``), ``success_only``, the store's named split
  (``config.split``: episodes outside the split's ``where`` are dropped) and has at least two steps;
* its cameras: ``config.cameras`` (in that order) that the episode has, else the episode's own in stored
  order; unless ``include_uncalibrated``, only those calibrated under the calibration in force
  (``Store.camera_calibrated``); at most ``max_cameras``. An episode left with none is dropped, and the
  skipped cameras (per name: episodes), episodes and samples are counted in ``uncalibrated``;
* then the split: the store's named split (train = its part ``config.split``, val = its val part) or a
  hash split by episode identity (``curation.splits.split_value`` of ``<source>:<source_id>`` below
  ``val_fraction`` is val; at least one val and one train episode where there are two).

With ``--mask-robot`` every kept camera must have robot masks (``require_masks``).

Cost: no Python pass per episode and camera. The decisions are taken once per group of episodes that share
a segment and a camera record (calibration overlays per episode only where a version covers that segment's
camera), the filters are boolean arrays, the hashes one C-level pass, and the kept episodes are columns
(``EpisodeIndex``), not objects (``benchmarks/bench_index.py`` times it at 100,000 episodes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import attrgetter

import numpy as np

from ..curation.select import select_episodes
from ..curation.splits import split_values
from ..errors import E2DataError


@dataclass(frozen=True, slots=True)
class Episode:
    """One kept episode: its store (position in ``config.stores``), index in that store, steps and cameras."""

    store: int
    episode: int
    steps: int
    cameras: list[str]


@dataclass
class EpisodeIndex:
    """The kept episodes as columns (store order, then each store's episode order) with their sample
    ``offsets`` (len + 1: episode k's samples are offsets[k] .. offsets[k+1]-1, one per step but the last),
    each store's sample range, the stored size (width, height) of every camera used, and what was skipped as
    uncalibrated (``{"cameras": {name: episodes}, "episodes": n, "samples": n}``, before the split)."""

    store: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    episode: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    camera_code: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # into camera_lists
    camera_lists: list[tuple[str, ...]] = field(default_factory=list)
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=np.int64))
    store_ranges: list[tuple[int, int]] = field(default_factory=list)
    camera_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    uncalibrated: dict = field(default_factory=lambda: {"cameras": {}, "episodes": 0, "samples": 0})

    def __len__(self) -> int:
        return len(self.episode)

    def __getitem__(self, k: int) -> Episode:
        return Episode(
            int(self.store[k]), int(self.episode[k]), int(self.steps[k]), list(self.camera_lists[self.camera_code[k]])
        )

    def __iter__(self):
        return map(self.__getitem__, range(len(self)))

    def pairs(self) -> list[tuple[int, int]]:
        """(store, episode) of every kept episode."""
        return list(zip(self.store.tolist(), self.episode.tolist()))


def build_index(stores, config, split: str) -> EpisodeIndex:
    """The index of ``split`` ('train', 'val' or 'all') of the opened ``stores`` under ``config``
    (``dataset.DataConfig``), following the rules of the module docstring."""
    index = EpisodeIndex()
    lists: dict[tuple[str, ...], int] = {}
    columns = []
    for d, store in enumerate(stores):
        entries = store.index.episodes
        parts = _named_split(store, config)
        positions, codes, steps = _kept(store, entries, config, parts, lists, index.uncalibrated)
        if positions.size:
            declared, by_code = store.index.cameras, list(lists)
            for name in {n for code in np.unique(codes).tolist() for n in by_code[code]}:
                index.camera_sizes.setdefault(name, (declared[name].width, declared[name].height))
        keep = _split(entries, positions, config, parts, split)
        columns.append((np.full(int(keep.sum()), d, dtype=np.int64), positions[keep], steps[keep], codes[keep]))
    if columns:
        index.store, index.episode, index.steps, index.camera_code = (np.concatenate(c) for c in zip(*columns))
    index.camera_lists = list(lists)
    index.offsets = np.concatenate([[0], np.cumsum(index.steps - 1)]).astype(np.int64)
    bounds = np.cumsum([0] + [len(c[0]) for c in columns])
    index.store_ranges = [(int(index.offsets[a]), int(index.offsets[b])) for a, b in zip(bounds[:-1], bounds[1:])]
    return index


def _named_split(store, config) -> dict[str, str] | None:
    """uid (run/key) -> part of ``store``'s default named split when ``config.split`` asks for one."""
    if config.split is None:
        return None
    from ..curation.splits import assignment

    parts = assignment(store)
    if parts is None:
        raise E2DataError(f"--split {config.split}: the store {store.path} has no split yet (run e2data split first)")
    return parts


def _take(entries, positions: np.ndarray):
    """The entries at ``positions`` (ascending, distinct): ``entries`` itself when that is all of them."""
    return entries if len(positions) == len(entries) else list(map(entries.__getitem__, positions.tolist()))


def _uids(entries) -> list[str]:
    return list(map("/".join, map(attrgetter("run", "key"), entries)))


def _kept(store, entries, config, parts, lists: dict, skipped: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions in ``entries`` of the kept episodes, ascending; their codes in ``lists``, the camera lists
    seen so far, extended here; their steps); adds what was skipped as uncalibrated to ``skipped``."""
    n = len(entries)
    steps = np.fromiter(map(attrgetter("steps"), entries), np.int64, n)
    keep = steps >= 2
    if config.where:
        chosen = np.zeros(n, dtype=bool)
        chosen[np.asarray(select_episodes(store, where=config.where), dtype=np.intp)] = True
        keep &= chosen
    if config.success_only:
        keep &= np.fromiter(map(bool, map(attrgetter("success"), entries)), bool, n)
    if parts is not None:  # outside the named split's --where: dropped
        inside = np.fromiter(map(parts.__contains__, _uids(entries)), bool, n)
        keep &= inside
    positions = np.flatnonzero(keep)
    codes = np.full(positions.size, -1, dtype=np.int64)
    if not positions.size:
        return positions, codes, steps[positions]
    # episodes of one segment that share a camera record (one object per distinct value: index.parse_segment)
    chosen = _take(entries, positions)
    segment_id = np.fromiter(map(id, map(attrgetter("segment"), chosen)), np.int64, positions.size)
    record_id = np.fromiter(map(id, map(attrgetter("cameras"), chosen)), np.int64, positions.size)
    segment_code = np.unique(segment_id, return_inverse=True)[1].reshape(-1)
    record_code = np.unique(record_id, return_inverse=True)[1].reshape(-1)
    group = segment_code * (int(record_code.max()) + 1) + record_code
    order = np.argsort(group, kind="stable")
    first_skip: dict[str, tuple[int, int]] = {}
    counts: dict[str, int] = {}
    for members in np.split(order, np.flatnonzero(np.diff(group[order])) + 1):
        rep = entries[int(positions[members[0]])]
        available = rep.cameras
        names = [c for c in (config.cameras or available) if c in available]
        if not names:
            continue
        calibrated = _calibrated(store, rep.segment.name, names, available, entries, positions[members], config)
        weights = np.left_shift(1, np.arange(len(names), dtype=np.int64))
        patterns, which = np.unique(calibrated @ weights, return_inverse=True)
        for p, pattern in enumerate(patterns.tolist()):
            cams = tuple(c for j, c in enumerate(names) if pattern >> j & 1)[: config.max_cameras]
            rows = members[which.reshape(-1) == p]
            if cams:
                codes[rows] = lists.setdefault(cams, len(lists))
            else:
                skipped["episodes"] += len(rows)
                skipped["samples"] += int((steps[positions[rows]] - 1).sum())
        for j, c in enumerate(names):
            missing = np.flatnonzero(~calibrated[:, j])
            if missing.size:
                counts[c] = counts.get(c, 0) + int(missing.size)
                first_skip[c] = min(first_skip.get(c, (n, 0)), (int(positions[members[missing[0]]]), j))
    for c in sorted(first_skip, key=first_skip.__getitem__):  # names in the order the episodes meet them
        skipped["cameras"][c] = skipped["cameras"].get(c, 0) + counts[c]
    kept = codes >= 0
    return positions[kept], codes[kept], steps[positions[kept]]


def _calibrated(store, segment: str, names: list[str], available: dict, entries, positions, config) -> np.ndarray:
    """(episodes, cameras) bool: camera ``names[j]`` of ``entries[positions[i]]`` (all of one segment and one
    camera record ``available``) is calibrated under the calibration in force (all True with
    ``include_uncalibrated``)."""
    out = np.ones((len(positions), len(names)), dtype=bool)
    if config.include_uncalibrated:
        return out
    overlay = store.calibration_overlay_of(segment)
    chosen = None
    for j, c in enumerate(names):
        out[:, j] = available[c].calibrated
        if overlay is None or available[c].calibrated:
            continue
        if chosen is None:
            chosen = _take(entries, positions)
        covered = overlay.covers(
            segment,
            c,
            list(map(attrgetter("key"), chosen)),
            np.fromiter(map(attrgetter("stop"), chosen), np.int64, len(chosen)),
        )
        if covered is not None:
            out[:, j] = covered
    return out


def _split(entries, positions, config, parts, split: str) -> np.ndarray:
    """Which of the kept episodes ``positions`` belong to ``split`` (bool per position)."""
    if split == "all" or not positions.size:
        return np.ones(positions.size, dtype=bool)
    if parts is not None:  # the store's named split: train on its part config.split, validate on 'val'
        part = np.array(list(map(parts.__getitem__, _uids(_take(entries, positions)))))
        return part == config.split if split == "train" else (part == "val") & (config.split != "val")
    chosen = _take(entries, positions)  # a hash split by episode identity
    values = split_values(config.seed, list(map(":".join, map(attrgetter("source", "source_id"), chosen))))
    is_val = values < config.val_fraction
    if config.val_fraction > 0 and len(values) >= 2 and not is_val.any():
        is_val[int(np.argmin(values))] = True
    if is_val.all():
        is_val[int(np.argmax(values))] = False
    return ~is_val if split == "train" else is_val


def no_mask(mode: str, index: int, entry, camera: str) -> str:
    """The one line for a training camera without masks under ``--mask-robot``."""
    return (
        f"--mask-robot {mode}: episode {index} ({entry.source}:{entry.source_id}) has no robot_mask for camera "
        f"{camera!r}; convert its source with --robot-mask, or leave the camera out with --cameras"
    )


def require_masks(stores, index: EpisodeIndex, mode: str) -> None:
    """One line (``no_mask``) naming the first kept episode and camera of ``index`` without a ``robot_mask``
    array. From the arrays' metadata alone (``Store.holds_arrays``), one check per segment and camera list: a
    segment's episodes all have an optional array or none has it (the writer's segment signature)."""
    for d, store in enumerate(stores):
        rows = np.flatnonzero(index.store == d)
        first: dict[tuple[str, int], int] = {}
        for e, code in zip(index.episode[rows].tolist(), index.camera_code[rows].tolist()):
            first.setdefault((store.index[e].segment.name, code), e)
        wanted = [(segment, e, c) for (segment, code), e in first.items() for c in index.camera_lists[code]]
        held = store.holds_arrays([(segment, f"cameras/{c}/robot_mask") for segment, _, c in wanted])
        for (_, e, c), ok in zip(wanted, held):
            if not ok:
                raise E2DataError(f"{store.path}: " + no_mask(mode, e, store.index[e], c))
