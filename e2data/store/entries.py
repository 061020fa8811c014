"""A segment's committed records as typed entries: :class:`SegmentInfo` (the segment's attributes and cameras),
:class:`EpisodeEntry` (one committed episode: rows, identity, digest, cameras) and :class:`Duplicate`, parsed from
the segment's metadata document (``parse_segment``; schema: ``segment.attributes`` and ``episode_record``), a
segment's records being one columnar table (``store/records.py``) turned into entries column by column.
``store/index.py`` orders them and decides which are visible.

Damaged metadata (unreadable or non-group ``zarr.json``, records with missing keys or wrong types, rows
that overlap, cameras the segment does not declare) raises one :class:`~e2data.errors.E2DataError` line
naming the segment and the record.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from itertools import compress, repeat
from operator import gt, itemgetter, le, lt, sub

from ..errors import E2DataError
from ..selection import ID_LENGTH
from . import records
from .layout import SEGMENTS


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
