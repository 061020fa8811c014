"""The store index: every committed episode and camera of an opened store as typed records.

Built once per open from the segments' metadata (schema: ``segment.attributes`` and ``episode_record``),
read as raw ``zarr.json`` documents in one batch (no zarr group objects); a segment's records are one
columnar table (``store/records.py``), turned into entries column by column. :class:`StoreIndex` is THE place
that decides which committed episodes are visible and in which order; everything that lists episodes
(``Store``, ``info``, ``validate``, the training dataset, ``view``) goes through it. Record dicts stay
available as ``EpisodeEntry.record`` for source-specific extras only; ``metadata`` is decoded on first use.

Order and visibility (schema v2):

* **Commit order of sessions, input order within one.** A *session* is one invocation of a conversion
  (all its shards and Dask workers share it; a resumed run is a new one). Sessions are ordered by their
  first commit, and a session's episodes by their position in the input listing (``ordinal``), so a run
  converted by N workers has the order of one process, and an episode's index does not change when later
  sessions commit: a store that grows by runs one after another only appends. While sessions write at the
  same time, the episodes of the later-started ones move as the earlier ones commit more; once nothing
  writes, every index is final, until a delete renumbers the episodes after it (an index is a position).
  ``EpisodeEntry.id`` (the first 12 hex digits of the identity) never changes and is accepted wherever an
  index is (``find``, ``selection.parse_indices``).
* **One copy per identity.** A record's ``identity`` hashes its source, source id and the options that
  change its content; a copy that changes nothing (``curate`` without a transform, ``merge --copy``,
  ``compact``) keeps its original's (``store.writer.copy_identity``). Of several records with one identity
  only the first in the global order is visible; the others are :attr:`StoreIndex.duplicates` (``validate``
  reports them, ``e2data delete --duplicates`` removes them).
* :meth:`StoreIndex._visible` is the hook for layers that hide more (tombstones, named splits, stores
  referenced by a merge).

Damaged metadata (unreadable or non-group ``zarr.json``, records with missing keys or wrong types, rows
that overlap, cameras the segment does not declare) raises one :class:`~e2data.errors.E2DataError` line
naming the segment and the record.
"""

from __future__ import annotations

import dataclasses
import gc
import json
from dataclasses import dataclass, field
from itertools import chain, compress, groupby, repeat
from operator import attrgetter, gt, itemgetter, le, lt, sub

from ..errors import E2DataError
from ..selection import ID_LENGTH, is_episode_id  # the identity's first 12 hex digits: an episode's stable id
from . import records
from .layout import SEGMENTS, documents_of


@dataclass(frozen=True, slots=True)
class SegmentCamera:
    """A camera as a segment declares it: stored resolution (px) and encoding (``crf`` and ``gop``, frames per
    GOP, of a video encoding; None for JPEG/PNG)."""

    name: str
    width: int
    height: int
    encoding: str
    quality: int | None
    wrist: bool
    crf: int | None = None
    gop: int | None = None


@dataclass(slots=True)
class SegmentInfo:
    """One segment's metadata: its run, target spec, cameras and committed rows. Read-only by convention."""

    name: str
    run: dict
    targets: dict
    cameras: dict[str, SegmentCamera]
    rows: int
    table: records.Columns | None = field(default=None, repr=False)  # its records, as stored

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
    identity: str
    committed: float
    session: str
    digest: int
    bytes: int
    steps: int  # stop - start
    _metadata: dict | None = field(default=None, repr=False)

    @property
    def metadata(self) -> dict:
        """The record's source-specific extras (decoded from the stored JSON text on first use)."""
        if self._metadata is None:
            try:
                value = json.loads(self.segment.table.value(records.TEXT, self.position))
            except ValueError as exc:
                raise _fail(
                    self.segment.name, f"episode record {self.position}: metadata is not valid JSON ({exc})"
                ) from None
            if not isinstance(value, dict):
                raise _fail(self.segment.name, f"episode record {self.position}: metadata is not a JSON object")
            self._metadata = value
        return self._metadata

    @property
    def record(self) -> dict:
        """The stored record as a dict (the writer's record), for source-specific extras."""
        return {**records.row_fields(self.segment.table, self.position), records.TEXT: self.metadata}

    @property
    def id(self) -> str:
        """The stable id: never changes, whatever else is committed or deleted."""
        return self.identity[:ID_LENGTH]

    @property
    def where(self) -> str:
        """'segment S, record P' for messages."""
        return f"segment {self.segment.name}, record {self.position}"


@dataclass(frozen=True, slots=True)
class Duplicate:
    """A committed record hidden because an earlier record has its identity."""

    hidden: EpisodeEntry
    kept: EpisodeEntry

    @property
    def same_content(self) -> bool:
        return self.hidden.digest == self.kept.digest


def _fail(segment: str, what: str) -> E2DataError:
    return E2DataError(f"damaged store: segment {segment}: {what}")


def _segment_info(name: str, attrs: dict) -> SegmentInfo:
    cams = attrs.get("cameras", {})
    if not isinstance(cams, dict):
        raise _fail(name, f"attribute 'cameras' must be an object, got {type(cams).__name__}")
    cameras = {}
    for c, m in cams.items():
        try:
            cameras[c] = SegmentCamera(
                c,
                int(m["width"]),
                int(m["height"]),
                str(m["encoding"]),
                None if m.get("quality") is None else int(m["quality"]),
                bool(m.get("wrist", False)),
                None if m.get("crf") is None else int(m["crf"]),
                None if m.get("gop") is None else int(m["gop"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise _fail(name, f"camera {c!r}: needs width, height and encoding ({type(exc).__name__}: {exc})") from None
    targets = attrs.get("targets", {})
    run = attrs.get("run", {})
    if not isinstance(targets, dict) or not isinstance(run, dict):
        raise _fail(name, "attributes 'targets' and 'run' must be objects")
    return SegmentInfo(name, run, targets, cameras, 0)


def _cameras(seg: SegmentInfo, value) -> dict[str, EpisodeCamera]:
    """A record's 'cameras' value as EpisodeCameras; ValueError for a camera the segment does not declare."""
    cameras = {}
    for c, m in value.items():
        declared = seg.cameras.get(c)
        if declared is None:
            raise ValueError(f"camera {c!r} is not declared by the segment ({', '.join(seg.cameras) or 'none'})")
        m = m if isinstance(m, dict) else {}
        cameras[c] = EpisodeCamera(
            c, bool(m.get("calibrated", True)), bool(m.get("wrist", declared.wrist)), m.get("calibration") or {}
        )
    return cameras


def _coded(seg: SegmentInfo, cols: records.Columns, field: str, convert=None):
    """Column ``field`` of a checked table, each distinct value converted once (``convert`` raises ValueError
    naming what is wrong): a list of n values, or one value repeated."""
    values, codes = cols.coded[field]
    converted = []
    for code, value in enumerate(values):
        try:
            converted.append(convert(value) if convert is not None else value)
        except ValueError as exc:
            raise _fail(
                seg.name, f"episode record {codes.index(code) if codes and code in codes else 0}: {exc}"
            ) from None
    return repeat(converted[0], cols.count) if codes is None else list(map(converted.__getitem__, codes))


def _language(value) -> tuple[str, ...]:
    if not all(isinstance(s, str) for s in value):
        raise ValueError("'language' must be a list of strings")
    return tuple(value)


def _check_rows(name: str, starts: list[int], stops: list[int]) -> None:
    """Every record's rows ``0 <= start <= stop``, and no two non-empty records overlap: checked with
    builtins that loop in C (numpy, ~0.15 s to import, is not needed to open a store); the record is looked
    for only when a check fails."""
    if starts and (min(starts) < 0 or any(map(gt, starts, stops))):
        i = next(i for i, (a, b) in enumerate(zip(starts, stops)) if not 0 <= a <= b)
        raise _fail(name, f"episode record {i}: rows start={starts[i]}, stop={stops[i]}: expected 0 <= start <= stop")
    if all(map(le, stops[:-1], starts[1:])):  # the usual case: records in row order, none overlapping the next
        return
    rows = sorted(compress(zip(starts, stops, range(len(starts))), map(lt, starts, stops)))  # non-empty, by start
    if any(map(lt, map(itemgetter(0), rows[1:]), map(itemgetter(1), rows))):
        (_, _, prev), (_, _, e) = next((p, q) for p, q in zip(rows, rows[1:]) if q[0] < p[1])
        raise _fail(
            name,
            f"episode record {e} rows {starts[e]}..{stops[e]} overlap record {prev} rows {starts[prev]}..{stops[prev]}",
        )


def parse_segment(name: str, meta) -> tuple[SegmentInfo, list[EpisodeEntry]]:
    """A segment's info and entries from its parsed ``zarr.json`` (records: ``store/records.py``); raises one
    line on damage."""
    if not isinstance(meta, dict) or meta.get("node_type") != "group":
        raise _fail(name, "zarr.json is not a zarr group's metadata")
    attrs = meta.get("attributes", {})
    if not isinstance(attrs, dict):
        raise _fail(name, "attributes are not a JSON object")
    seg = _segment_info(name, attrs)
    try:
        seg.table = cols = records.read(attrs["episodes"] if "episodes" in attrs else records.encode([]))
    except ValueError as exc:
        raise _fail(name, str(exc)) from None
    plain = cols.plain
    starts, stops = plain["start"], plain["stop"]
    _check_rows(name, starts, stops)
    entries = list(
        map(
            EpisodeEntry,
            repeat(-1, cols.count),
            repeat(seg),
            range(cols.count),
            _coded(seg, cols, "run"),
            plain["ordinal"],
            plain["key"],
            _coded(seg, cols, "source"),
            plain["source_id"],
            starts,
            stops,
            _coded(seg, cols, "cameras", lambda value: _cameras(seg, value)),
            _coded(seg, cols, "language", _language),
            _coded(seg, cols, "task"),
            _coded(seg, cols, "robot"),
            _coded(seg, cols, "success"),
            plain["identity"],
            plain["committed"],
            _coded(seg, cols, "session"),
            plain["digest"],
            plain["bytes"],
            map(sub, stops, starts),
        )
    )
    seg.rows = max(stops, default=0)
    return seg, entries


# ---------------------------------------------------------------------- raw metadata
def _parse(raw: bytes | None, what: str):
    try:
        return None if raw is None else json.loads(raw)
    except ValueError as exc:
        raise E2DataError(f"damaged store: {what} is not valid JSON ({exc})") from None


def _segment_metadata(docs) -> tuple[dict[str, object], dict]:
    """(segment name -> parsed zarr.json or None where the directory has none, the tombstones group's
    attributes): the groups' documents, one listing of ``segments`` and the segments' documents, each a
    batch (``layout.LocalDocuments`` / ``remote.RemoteRoot``)."""
    from .tombstones import GROUP as TOMBSTONES

    segments, dead = (
        _parse(raw, f"the '{key}' group: {key}/zarr.json")
        for key, raw in zip((SEGMENTS, TOMBSTONES), docs.get([f"{SEGMENTS}/zarr.json", f"{TOMBSTONES}/zarr.json"]))
    )
    if segments is None:
        raise E2DataError("damaged store: the 'segments' group is missing (no segments/zarr.json)")
    if not isinstance(segments, dict) or segments.get("node_type") != "group":
        raise E2DataError("damaged store: 'segments' is not a zarr group")
    dead = (dead.get("attributes") if isinstance(dead, dict) else None) or {}
    names = sorted(
        n for n in docs.list_dir(SEGMENTS) if n != "zarr.json" and not n.endswith(".partial")
    )  # zarr's atomic-write temporaries
    out = {}
    for name, raw in zip(names, docs.get([f"{SEGMENTS}/{n}/zarr.json" for n in names])):
        # None: a removal by compact that was interrupted, or damage: StoreIndex.read decides
        out[name] = None if raw is None else _parse(raw, f"segment {name}: zarr.json")
    return out, dead


class StoreIndex:
    """The visible committed episodes of a store, in their global order, and the store's segments.

    ``len(index)``, ``index[i]`` and iteration give :class:`EpisodeEntry` records; ``segments`` maps a
    segment name to its :class:`SegmentInfo`; ``cameras`` maps each camera name to its first declaration;
    ``duplicates`` lists the hidden copies.
    """

    def __init__(
        self,
        segments: dict[str, SegmentInfo],
        entries: list[EpisodeEntry],
        hidden_segments: frozenset = frozenset(),
        deleted: frozenset = frozenset(),
    ):
        self.segments = segments
        self.hidden_segments, self._deleted_ids = hidden_segments, deleted
        self.deleted: tuple[EpisodeEntry, ...] = ()  # tombstoned episodes (e2data delete --undo lists them)
        self.duplicates: list[Duplicate] = []
        # the global order: sessions by their first commit, then (ordinal, segment, position) within one;
        # sorted with keys built in C (attrgetter) and sessions as runs, not a Python key per entry
        by_session = sorted(entries, key=attrgetter("session", "ordinal", "segment.name", "position"))
        runs = [list(run) for _, run in groupby(by_session, key=attrgetter("session"))]
        runs.sort(key=lambda run: (min(map(attrgetter("committed"), run)), run[0].session))
        visible = self._visible(list(chain.from_iterable(runs)))
        for i, e in enumerate(visible):
            e.index = i
        self.episodes: tuple[EpisodeEntry, ...] = tuple(visible)
        self._by_id: dict[str, EpisodeEntry] | None = None

    @classmethod
    def read(cls, root, references=()) -> StoreIndex:
        """Read the index of a store from its metadata documents (``layout.LocalDocuments``,
        ``remote.RemoteRoot``, or those below an opened zarr root group): one batch of reads.

        ``references``: [(StoreIndex of a referenced store, {segment: keys})] for merged stores.

        Python's cyclic garbage collector is paused meanwhile, and what was built is then moved out of its
        view (``gc.freeze``): parsing builds millions of small objects (JSON values, entries), none of them
        garbage, and the collector would otherwise walk them all again every few thousand allocations, here
        and in every later read. The index holds no reference cycles, so it is still freed by reference
        counting when the store is dropped."""
        paused = gc.isenabled()
        gc.disable()
        try:
            index = cls._read(root, references)
            if paused and len(index.episodes) > 10_000:
                gc.freeze()
            return index
        finally:
            if paused:
                gc.enable()

    @classmethod
    def _read(cls, root, references=()) -> StoreIndex:
        from . import compact, tombstones  # curation: rewrites hide what they replace; deleted episodes

        segments, entries, attrs = {}, [], {}
        metadata, dead_attrs = _segment_metadata(documents_of(root))
        missing = [name for name, meta in metadata.items() if meta is None]
        dead = tombstones.from_attributes(dead_attrs)
        if missing:  # tolerated only where compact was removing the segment (replaced, or all of it deleted)
            attrs_all = {n: m.get("attributes") or {} for n, m in metadata.items() if isinstance(m, dict)}
            removing = compact.superseded(attrs_all) | {tombstones.split_id(t)[0] for t in dead}
            for name in missing:
                if name not in removing:
                    raise _fail(name, "zarr.json is missing (the segment's data is not referenced by any index)")
        for name, meta in metadata.items():
            if meta is None:
                continue
            seg, es = parse_segment(name, meta)
            segments[name] = seg
            entries += es
            attrs[name] = meta["attributes"] if isinstance(meta.get("attributes"), dict) else {}
        for source_index, wanted in references:  # merged stores: other stores' segments (store/merge.py)
            for e in source_index:
                if e.key in wanted.get(e.segment.name, ()):
                    segments.setdefault(e.segment.name, e.segment)
                    entries.append(dataclasses.replace(e))
        return cls(segments, entries, frozenset(compact.superseded(attrs)), frozenset(dead))

    def _visible(self, ordered: list[EpisodeEntry]) -> list[EpisodeEntry]:
        """Which committed episodes the store shows, given all of them in the global order: not in a segment
        that a compaction replaced, not tombstoned (``e2data delete``; the tombstoned ones are kept in
        ``deleted``), and of the rest the first record of each identity (later ones go to ``duplicates``;
        ``e2data delete --duplicates`` tombstones them)."""
        from .tombstones import tombstone_id

        live = [e for e in ordered if e.segment.name not in self.hidden_segments] if self.hidden_segments else ordered
        if self._deleted_ids:
            self.deleted = tuple(e for e in live if tombstone_id(e.segment.name, e.key) in self._deleted_ids)
            live = [e for e in live if tombstone_id(e.segment.name, e.key) not in self._deleted_ids]
        identities = list(map(attrgetter("identity"), live))
        if len(set(identities)) == len(live):  # no copies (one pass in C)
            return live
        first: dict[str, EpisodeEntry] = {}
        out = []
        for e in live:
            kept = first.setdefault(e.identity, e)
            if kept is e:
                out.append(e)
            else:
                self.duplicates.append(Duplicate(e, kept))
        return out

    # ------------------------------------------------------------------ queries
    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, i: int) -> EpisodeEntry:
        return self.episodes[i]

    def __iter__(self):
        return iter(self.episodes)

    def find(self, ref: int | str) -> EpisodeEntry:
        """The episode with index ``ref`` (an int or its decimal text: its position, which renumbers after a
        delete; negative counts from the end) or with the stable id ``ref`` (12 hex digits). A ref the store
        does not hold is one error line naming it."""
        n = len(self.episodes)
        text = str(ref).strip().lower()
        if is_episode_id(text):
            if self._by_id is None:
                self._by_id = {e.id: e for e in self.episodes}
            e = self._by_id.get(text)
            if e is None:
                if any(d.id == text for d in self.deleted):
                    raise E2DataError(f"episode {text} is deleted (e2data delete --undo --episodes {text} restores it)")
                raise E2DataError(f"no episode with id {text!r} in the store ({n} episodes)")
            return e
        try:
            i = int(text)
        except ValueError:
            raise E2DataError(
                f"episode {ref!r}: expected an index (0..{n - 1}) or a {ID_LENGTH}-digit episode id"
            ) from None
        if not -n <= i < n:
            raise E2DataError(f"episode {i} does not exist: the store has {n} episodes (0..{n - 1})")
        return self.episodes[i]

    @property
    def steps(self) -> int:
        return sum(map(attrgetter("steps"), self.episodes))

    @property
    def bytes(self) -> int:
        """Bytes the visible episodes hold (encoded frames + array rows), from the records alone."""
        return sum(map(attrgetter("bytes"), self.episodes))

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

    def identities(self) -> set[str]:
        return {e.identity for e in self.episodes}
