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

The records themselves (typed entries, parsed and checked from a segment's metadata) are ``store/entries.py``.
"""

from __future__ import annotations

import dataclasses
import gc
from itertools import chain, groupby
from operator import attrgetter

from ..errors import E2DataError
from ..selection import ID_LENGTH, is_episode_id  # the identity's first 12 hex digits: an episode's stable id
from .entries import (
    Duplicate,
    EpisodeCamera,
    EpisodeEntry,
    SegmentCamera,
    SegmentInfo,
    _fail,
    _segment_metadata,
    parse_segment,
)
from .layout import documents_of

__all__ = ["Duplicate", "EpisodeCamera", "EpisodeEntry", "SegmentCamera", "SegmentInfo", "StoreIndex", "parse_segment"]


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
