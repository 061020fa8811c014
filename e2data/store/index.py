"""The store index: every committed episode and camera of an opened store as typed records.

Built once per open from the segments' attributes (schema: ``segment.attributes`` and ``episode_record``).
:class:`StoreIndex` is THE place that decides which committed episodes are visible and in which order;
everything that lists episodes (``Store``, ``info``, ``validate``, the training dataset, ``view``) goes
through it. Raw record dicts stay available as ``EpisodeEntry.record`` for source-specific extras only.

Visibility is decided in :meth:`StoreIndex._visible`, the hook for layers that hide episodes (tombstones,
named splits, referenced stores). Damaged metadata (a record with missing keys or wrong types, rows out of
order, cameras the segment does not declare) raises one :class:`~e2data.errors.E2DataError` line naming the
segment and the record.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import zarr

from ..errors import E2DataError
from ..schemas import CURRENT, load
from .layout import SEGMENTS


@dataclass(frozen=True, slots=True)
class SegmentCamera:
    """A camera as a segment declares it: stored resolution (px) and encoding."""

    name: str
    width: int
    height: int
    encoding: str
    quality: int | None
    wrist: bool


@dataclass(slots=True)
class SegmentInfo:
    """One segment's metadata: its run, target spec, cameras and committed rows."""

    name: str
    run: dict
    targets: dict
    cameras: dict[str, SegmentCamera]
    rows: int

    @property
    def horizon(self) -> int:
        return int(self.targets.get("horizon", 0))


@dataclass(frozen=True, slots=True)
class EpisodeCamera:
    """A camera of one episode: whether (and how) the converter calibrated it."""

    name: str
    calibrated: bool
    wrist: bool
    calibration: dict


@dataclass(slots=True)
class EpisodeEntry:
    """One committed episode. ``index`` is its position in the store; rows ``[start, stop)`` of ``segment``.
    Read-only by convention (the index sets ``index`` once)."""

    index: int
    segment: SegmentInfo
    position: int  # position of the record in the segment's 'episodes' list
    run: str
    ordinal: int
    key: str
    source: str
    source_id: str
    start: int
    stop: int
    cameras: dict[str, EpisodeCamera]
    language: tuple[str, ...]
    task: str
    robot: str
    success: bool | None
    metadata: dict = field(repr=False)
    record: dict = field(repr=False)

    @property
    def steps(self) -> int:
        return self.stop - self.start


def _fail(segment: str, what: str) -> E2DataError:
    return E2DataError(f"damaged store: segment {segment}: {what}")


def _segment_info(name: str, attrs: dict) -> SegmentInfo:
    if not isinstance(attrs, dict):
        raise _fail(name, "attributes are not a JSON object")
    cams = attrs.get("cameras", {})
    if not isinstance(cams, dict):
        raise _fail(name, f"attribute 'cameras' must be an object, got {type(cams).__name__}")
    cameras = {}
    for c, m in cams.items():
        try:
            cameras[c] = SegmentCamera(c, int(m["width"]), int(m["height"]), str(m["encoding"]),
                                       None if m.get("quality") is None else int(m["quality"]), bool(m.get("wrist", False)))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise _fail(name, f"camera {c!r}: needs width, height and encoding ({type(exc).__name__}: {exc})") from None
    targets = attrs.get("targets", {})
    run = attrs.get("run", {})
    if not isinstance(targets, dict) or not isinstance(run, dict):
        raise _fail(name, "attributes 'targets' and 'run' must be objects")
    return SegmentInfo(name, run, targets, cameras, 0)


_REQUIRED = tuple(load(CURRENT)["episode_record"]["required"])


def _entry(seg: SegmentInfo, position: int, r) -> EpisodeEntry:
    where = f"episode record {position}"
    if not isinstance(r, dict):
        raise _fail(seg.name, f"{where} is not an object")
    missing = [k for k in _REQUIRED if k not in r]
    if missing:
        raise _fail(seg.name, f"{where}: missing {', '.join(missing)}")
    start, stop = r["start"], r["stop"]
    if not (type(start) is int and type(stop) is int and 0 <= start <= stop):
        raise _fail(seg.name, f"{where}: start/stop must be integers with 0 <= start <= stop, got {start!r}, {stop!r}")
    cams = r["cameras"]
    if not isinstance(cams, dict):
        raise _fail(seg.name, f"{where}: 'cameras' must be an object")
    cameras = {}
    for c, m in cams.items():
        declared = seg.cameras.get(c)
        if declared is None:
            raise _fail(seg.name, f"{where}: camera {c!r} is not declared by the segment ({', '.join(seg.cameras) or 'none'})")
        m = m if isinstance(m, dict) else {}
        cameras[c] = EpisodeCamera(c, bool(m.get("calibrated", True)), bool(m.get("wrist", declared.wrist)),
                                   m.get("calibration") or {})
    lang = r["language"]
    if not isinstance(lang, list) or not all(isinstance(s, str) for s in lang):
        raise _fail(seg.name, f"{where}: 'language' must be a list of strings")
    return EpisodeEntry(-1, seg, position, str(r["run"]), int(r["ordinal"]), str(r["key"]), str(r["source"]),
                        str(r["source_id"]), start, stop, cameras, tuple(lang), str(r["task"]), str(r["robot"]),
                        None if r["success"] is None else bool(r["success"]), r.get("metadata") or {}, r)


def _read_segment(name: str, group: zarr.Group) -> tuple[SegmentInfo, list[EpisodeEntry]]:
    attrs = group.attrs.asdict()
    seg = _segment_info(name, attrs)
    records = attrs.get("episodes", [])
    if not isinstance(records, list):
        raise _fail(name, f"attribute 'episodes' must be a list, got {type(records).__name__}")
    entries = [_entry(seg, i, r) for i, r in enumerate(records)]
    seg.rows = max((e.stop for e in entries), default=0)
    return seg, entries


class StoreIndex:
    """The visible committed episodes of a store, in their global order, and the store's segments.

    ``len(index)``, ``index[i]`` and iteration give :class:`EpisodeEntry` records; ``segments`` maps a
    segment name to its :class:`SegmentInfo`; ``cameras`` maps each camera name to its first declaration.
    """

    def __init__(self, segments: dict[str, SegmentInfo], entries: list[EpisodeEntry],
                 hidden_segments: frozenset = frozenset(), deleted: frozenset = frozenset()):
        self.segments = segments
        self.hidden_segments, self._deleted_ids = hidden_segments, deleted
        self.deleted: tuple[EpisodeEntry, ...] = ()  # tombstoned episodes (e2data delete --undo lists them)
        visible = sorted(self._visible(entries), key=lambda e: (e.run, e.ordinal, e.segment.name, e.key))
        for i, e in enumerate(visible):
            e.index = i
        self.episodes: tuple[EpisodeEntry, ...] = tuple(visible)

    @classmethod
    def read(cls, root: zarr.Group, references=()) -> "StoreIndex":
        """Read the index of an opened store root (one pass over the segments' attributes).

        ``references``: [(StoreIndex of a referenced store, {segment: keys})] for merged stores."""
        try:
            group = root[SEGMENTS]
        except KeyError:
            raise E2DataError("damaged store: the 'segments' group is missing") from None
        if not isinstance(group, zarr.Group):
            raise E2DataError("damaged store: 'segments' is not a zarr group")
        segments, entries, attrs = {}, [], {}
        for name, g in sorted(group.groups(), key=lambda x: x[0]):
            seg, es = _read_segment(name, g)
            segments[name] = seg
            entries += es
            attrs[name] = g.attrs.asdict()
        for source_index, wanted in references:  # merged stores: other stores' segments (store/merge.py)
            for e in source_index:
                if e.key in wanted.get(e.segment.name, ()):
                    segments.setdefault(e.segment.name, e.segment)
                    entries.append(dataclasses.replace(e))
        from . import compact, tombstones  # curation: rewrites hide what they replace; deleted episodes

        return cls(segments, entries, frozenset(compact.superseded(attrs)), frozenset(tombstones.read(root)))

    def _visible(self, entries: list[EpisodeEntry]) -> list[EpisodeEntry]:
        """Which committed episodes the store shows: not in a segment that a compaction replaced, not
        tombstoned (``e2data delete``; the tombstoned ones are kept in ``deleted``)."""
        from .tombstones import tombstone_id

        live = [e for e in entries if e.segment.name not in self.hidden_segments]
        if not self._deleted_ids:
            return live
        self.deleted = tuple(e for e in live if tombstone_id(e.segment.name, e.key) in self._deleted_ids)
        return [e for e in live if tombstone_id(e.segment.name, e.key) not in self._deleted_ids]

    # ------------------------------------------------------------------ queries
    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, i: int) -> EpisodeEntry:
        return self.episodes[i]

    def __iter__(self):
        return iter(self.episodes)

    @property
    def steps(self) -> int:
        return sum(e.steps for e in self.episodes)

    @property
    def cameras(self) -> dict[str, SegmentCamera]:
        """Every camera name of the store -> its declaration in the first segment that has it."""
        out: dict[str, SegmentCamera] = {}
        for seg in self.segments.values():
            for name, cam in seg.cameras.items():
                out.setdefault(name, cam)
        return out

    def camera_names(self) -> list[str]:
        """Camera names of the visible episodes, in order of first appearance."""
        names: dict[str, None] = {}
        for e in self.episodes:
            names.update(dict.fromkeys(e.cameras))
        return list(names)

    def committed_keys(self, run_key: str) -> set[str]:
        return {e.key for e in self.episodes if e.run == run_key}
