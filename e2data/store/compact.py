"""Compaction: rewrite the segments that hold dead rows (tombstoned episodes) or uncommitted tails of
killed writers, publish each rewrite atomically, then remove the old files.

A rewritten segment ``S'`` is written next to ``S`` (arrays first, invisible: no committed records), then
committed by one metadata write of its records plus ``compaction = {"replaces": [S]}``. From that moment
readers hide ``S`` (see ``superseded``); the tombstones of ``S`` are dropped, then ``S`` is removed
(its ``zarr.json`` first). A kill -9 at any point leaves either ``S`` visible (before the commit), or
``S'`` visible and ``S`` hidden (after): the live episodes are the same at every instant, and the next
``compact`` finishes the removal. Episodes keep their run, ordinal and key, so their global order and
index are unchanged. On a local store every file of ``S'`` is flushed to the disk before the commit, and the
commit itself is a durable replace (``store/durable.py``): after a power loss ``S'`` is whole or ``S`` is in force.

Segments are only touched when they are idle: nothing in them was written for ``min_age`` seconds
(a writer still appending keeps its segment). Segments that a calibration version refers to are kept
(their rows are the overlay's rows) and reported.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from . import tombstones
from .durable import local_dir, sync_tree
from .layout import SEGMENTS, open_root, write_attributes
from .records import count as record_count
from .records import decode as decode_records
from .records import encode as encode_records

if TYPE_CHECKING:
    import zarr

ATTR = "compaction"
DEFAULT_MIN_AGE = 600.0


def replaces(attrs: dict) -> list[str]:
    return list((attrs.get(ATTR) or {}).get("replaces", []))


def superseded(segment_attrs: dict[str, dict]) -> set[str]:
    """Names of segments hidden by compaction: those a committed rewrite replaces, and rewrites that a
    concurrent compaction made twice (of two rewrites of the same segments, the first by name is kept)."""
    hidden: set[str] = set()
    seen: dict[tuple, str] = {}
    for name in sorted(segment_attrs):
        a = segment_attrs[name]
        if not record_count(a.get("episodes")):
            continue
        rep = tuple(sorted(replaces(a)))
        if not rep:
            continue
        if rep in seen:
            hidden.add(name)
        else:
            seen[rep] = name
            hidden.update(rep)
    return hidden


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


@dataclass
class CompactionReport:
    rewritten: list[tuple[str, str]] = field(default_factory=list)  # (old, new); new is '?' in a dry run
    removed: list[str] = field(default_factory=list)  # segments (or leftovers) removed
    kept_calibrated: list[str] = field(default_factory=list)
    skipped_active: list[str] = field(default_factory=list)
    dead_episodes: int = 0
    bytes_before: int = 0
    bytes_after: int = 0
    dry_run: bool = False
    min_age: float = DEFAULT_MIN_AGE

    def summary(self) -> str:
        """One line: what was done (a dry run: what would be; the space it frees is known only after a real
        run), and why segments that need a rewrite were left alone (younger than ``min_age``: how to force it)."""
        if not (self.rewritten or self.removed or self.dead_episodes):
            parts = ["nothing to rewrite" if self.skipped_active or self.kept_calibrated else "nothing to compact"]
        elif self.dry_run:
            parts = [
                f"would rewrite {_count(len(self.rewritten), 'segment')} "
                f"({_count(self.dead_episodes, 'deleted episode')} dropped; the space is known after the run)"
            ] * bool(self.rewritten)
            parts += [f"would remove {_count(len(self.removed), 'leftover segment')}"] * bool(self.removed)
        else:
            parts = [
                f"{_count(len(self.rewritten), 'segment')} rewritten",
                f"{_count(self.dead_episodes, 'deleted episode')} dropped",
                f"{_count(len(self.removed), 'old segment')} removed",
            ]
            if self.bytes_before:
                parts.append(f"{(self.bytes_before - self.bytes_after) / 2**20:.1f} MiB reclaimed")
        left = "would be left alone" if self.dry_run else "left alone"
        if self.skipped_active:
            parts.append(
                f"{_count(len(self.skipped_active), 'segment')} with deleted episodes or unfinished writes {left}: "
                f"written in the last {self.min_age:g} s (--min-age, in case a writer is still appending); run "
                "again later, or pass --min-age 0 when no writer is running"
            )
        if self.kept_calibrated:
            parts.append(f"{len(self.kept_calibrated)} {left}: a calibration version refers to their rows")
        return "; ".join(parts)


class _Files:
    """The store's files through fsspec, so compaction runs the same on a local directory and on an object
    store (``s3://...``): sizes, modification times, listings and removals under ``<store>/segments``."""

    def __init__(self, path: str):
        from .remote import filesystem, is_url

        if is_url(path):
            self.fs, root = filesystem(str(path))
        else:
            import fsspec

            self.fs, root = fsspec.filesystem("file"), str(Path(path).resolve())
        self.segments = f"{root.rstrip('/')}/{SEGMENTS}"
        self.fs.invalidate_cache()

    def _files(self, d: str) -> list[dict]:
        try:
            return [i for i in self.fs.find(d, detail=True).values() if i.get("type") == "file"]
        except FileNotFoundError:
            return []

    def size(self, name: str | None = None) -> int:
        return sum(int(i.get("size") or 0) for i in self._files(self._dir(name)))

    def newest_write(self, name: str) -> float:
        """Seconds since the epoch of the newest file of segment ``name`` (0 when it has none)."""
        times = []
        for i in self._files(self._dir(name)):
            t = i.get("mtime", i.get("LastModified", i.get("last_modified")))
            times.append(t.timestamp() if hasattr(t, "timestamp") else float(t or 0.0))
        return max(times, default=0.0)

    def unfinished(self) -> list[str]:
        """Segment folders without a zarr.json: a removal (or a creation) that was interrupted."""
        try:
            entries = self.fs.ls(self.segments, detail=True)
        except FileNotFoundError:
            return []
        names = [e["name"].rstrip("/").rsplit("/", 1)[-1] for e in entries if e.get("type") == "directory"]
        return sorted(n for n in names if not self.fs.exists(f"{self._dir(n)}/zarr.json"))

    def remove(self, name: str) -> None:
        """Remove segment ``name``'s zarr.json first (a partial removal is never a segment), then its files."""
        d = self._dir(name)
        try:
            self.fs.rm_file(f"{d}/zarr.json")
        except FileNotFoundError:
            pass
        try:
            self.fs.rm(d, recursive=True)
        except FileNotFoundError:
            pass
        self.fs.invalidate_cache()

    def _dir(self, name: str | None) -> str:
        return self.segments if name is None else f"{self.segments}/{name}"


def _arrays(group: zarr.Group) -> dict[str, zarr.Array]:
    import zarr

    return {path: node for path, node in group.members(max_depth=None) if isinstance(node, zarr.Array)}


def _committed_bytes(group: zarr.Group, records: list[dict], camera: str) -> int:
    if not records:
        return 0
    rows = max(r["stop"] for r in records)
    if rows == 0:
        return 0
    off, n = group[f"cameras/{camera}/frame_index"][rows - 1][:2]  # [offset, length, crc32]
    return int(off + n)


def has_tail(group: zarr.Group, records: list[dict]) -> bool:
    """True when a writer stored rows (or frame bytes) past the last commit: chunks beyond the committed
    extent exist, or the chunk holding the end has non-fill values past it (the geometric growth of the
    arrays writes nothing by itself; an uncommitted episode's poses and K are never all zero)."""
    import numpy as np  # not at import: opening a store uses this module's ``superseded`` only

    rows = max((r["stop"] for r in records), default=0)
    for path, a in _arrays(group).items():
        extent = _committed_bytes(group, records, path.split("/")[1]) if path.endswith("/frames") else rows
        per_row_chunks = int(np.prod([-(-s // c) for s, c in zip(a.shape[1:], a.chunks[1:])])) if a.ndim > 1 else 1
        expected = -(-extent // a.chunks[0]) * per_row_chunks
        if a.nchunks_initialized > expected:
            return True
        upper = min(a.shape[0], -(-extent // a.chunks[0]) * a.chunks[0])
        if upper > extent:
            tail = a[extent:upper]
            written = (
                ~np.isnan(tail)
                if np.issubdtype(tail.dtype, np.floating) and np.isnan(a.fill_value)
                else tail != a.fill_value
            )
            if np.any(written):
                return True
    return False


def _calibrated_segments(root: zarr.Group) -> set[str]:
    from .calibrations import GROUP, IN_FORCE

    if GROUP not in root:
        return set()
    return {s for _, g in root[GROUP].groups() for s in g.attrs.get(IN_FORCE, {}).get("segments", {})}


def _copy_array_like(dst: zarr.Group, path: str, a: zarr.Array, rows: int) -> zarr.Array:
    out = dst.create_array(
        path,
        shape=(rows,) + a.shape[1:],
        chunks=a.chunks,
        dtype=a.dtype,
        compressors=a.compressors,
        filters=a.filters,
        serializer=a.serializer,
        fill_value=a.fill_value,
        chunk_key_encoding=a.metadata.chunk_key_encoding,
    )  # depth: '.' keys, one file per frame
    attrs = a.attrs.asdict()
    if attrs:
        out.update_attributes(attrs)
    return out


def rewrite(root: zarr.Group, name: str, live: list[dict], progress=None) -> str:
    """Write the live episodes ``live`` (records of segment ``name``) into a new segment and commit it as the
    replacement of ``name``; returns the new segment's name."""
    src = root[f"{SEGMENTS}/{name}"]
    attrs = src.attrs.asdict()
    run_key = attrs.get("run", {}).get("key") or name.split("-s")[0]
    new_name = f"{run_key}-c{uuid.uuid4().hex[:8]}"
    dst = root[SEGMENTS].create_group(new_name)  # no records yet: invisible
    live = sorted(live, key=lambda r: r["start"])
    new_rows, row0 = [], 0
    for r in live:
        n = r["stop"] - r["start"]
        new_rows.append((r["start"], r["stop"], row0))
        row0 += n
    arrays = _arrays(src)
    for path, a in sorted(arrays.items()):
        if path.endswith("/frames") or path.endswith("/frame_index"):
            continue
        out = _copy_array_like(dst, path, a, row0)
        for a0, b0, r0 in new_rows:
            if b0 > a0:
                out[r0 : r0 + b0 - a0] = a[a0:b0]
    for path in sorted(p for p in arrays if p.endswith("/frame_index")):
        base = path[: -len("/frame_index")]
        fi_src, fr_src = arrays[path], arrays[f"{base}/frames"]
        fi = fi_src[: max((b for _, b, _ in new_rows), default=0)]
        total = int(sum(fi[a0:b0, 1].sum() for a0, b0, _ in new_rows))
        fi_out = _copy_array_like(dst, path, fi_src, row0)
        fr_out = _copy_array_like(dst, f"{base}/frames", fr_src, total)
        pos = 0
        for a0, b0, r0 in new_rows:
            if b0 == a0:
                continue
            first, last = int(fi[a0, 0]), int(fi[b0 - 1, 0] + fi[b0 - 1, 1])
            fr_out[pos : pos + last - first] = fr_src[first:last]
            block = fi[a0:b0].copy()
            block[:, 0] += pos - first
            fi_out[r0 : r0 + b0 - a0] = block
            pos += last - first
    if progress:
        progress("written", new_name)
    records = []
    for r, (a0, b0, r0) in zip(live, new_rows):
        records.append({**r, "start": int(r0), "stop": int(r0 + b0 - a0)})
    meta = {k: v for k, v in attrs.items() if k not in ("episodes", ATTR)}
    meta[ATTR] = {"replaces": [name], "at": time.time()}
    meta["episodes"] = encode_records(records)
    folder = local_dir(dst)
    if folder is not None:  # zarr wrote the arrays without flushing them: they are on the disk before the record
        sync_tree(folder)
    write_attributes(dst, meta)  # the commit (durable): the rewrite is visible and `name` hidden from now on
    if progress:
        progress("published", new_name)
    return new_name


def remove_segment(files: _Files, name: str, progress=None) -> None:
    """Remove a segment's files, its zarr.json first (so a partial removal is never a segment)."""
    if progress:
        progress("removing", name)
    files.remove(name)


def compact(path: str, min_age: float = DEFAULT_MIN_AGE, dry_run: bool = False, progress=None) -> CompactionReport:
    """Compact the store at ``path`` (a local directory or an object-store URL). ``progress(stage, segment)``
    is called at each stage: 'written', 'published', 'tombstones', 'removing', 'removed'."""
    root = open_root(path, mode="r+")
    files = _Files(path)
    report = CompactionReport(dry_run=dry_run, min_age=min_age)
    report.bytes_before = files.size()
    segments = dict(root[SEGMENTS].groups())
    attrs = {n: g.attrs.asdict() for n, g in segments.items()}
    hidden = superseded(attrs)
    dead = tombstones.read(root)
    calibrated = _calibrated_segments(root)
    now = time.time()
    # leftovers: superseded segments and directories without zarr.json (a removal that was interrupted)
    leftovers = sorted(hidden & set(segments)) + files.unfinished()  # (a removed segment stays named in `replaces`)
    for name in dict.fromkeys(leftovers):
        if not dry_run:
            remove_segment(files, name, progress)
        report.removed.append(name)
    rewritten, emptied = set(), set()
    for name in sorted(set(segments) - hidden):
        records = decode_records(attrs[name].get("episodes"))
        dead_here = [r for r in records if tombstones.tombstone_id(name, r["key"]) in dead]
        if not records:  # a writer killed before its first commit, or a rewrite never published
            candidate = True
        else:
            candidate = bool(dead_here) or has_tail(segments[name], records)
        if not candidate:
            continue
        if now - files.newest_write(name) < min_age:
            report.skipped_active.append(name)
            continue
        if name in calibrated:
            report.kept_calibrated.append(name)
            continue
        report.dead_episodes += len(dead_here)
        if dry_run:
            report.rewritten.append((name, "?"))
            continue
        live = [r for r in records if r not in dead_here]
        if live:
            report.rewritten.append((name, rewrite(root, name, live, progress)))
            rewritten.add(name)
        else:  # nothing live: no replacement; its files go before its tombstones, so nothing reappears
            remove_segment(files, name, progress)
            report.removed.append(name)
            emptied.add(name)
    if not dry_run:
        missing = {tombstones.split_id(t)[0] for t in dead} - (set(segments) - hidden - rewritten - emptied)
        tombstones.drop_segments(root, missing)
        if progress:
            progress("tombstones", "")
        for name in sorted(rewritten):
            remove_segment(files, name, progress)
            report.removed.append(name)
            if progress:
                progress("removed", name)
    report.bytes_after = files.size()
    return report
