"""Tombstones: deleting episodes without touching their data, in one atomic commit, undoable until compaction.

Layout (top-level group ``tombstones``, attribute ``tombstones``)::

    {"episodes": {"<segment>/<record key>": {"at": ISO time, "by": "<what selected it>"}}, "log": [...]}

An episode is named by its segment and record key, which is exact (two copies of an episode in different
segments are told apart) and stays true until ``compact`` rewrites the segment without the dead rows (and
drops their tombstones). The whole set is rewritten by one metadata replace (an atomic rename on local
disks, flushed to the disk with its directory: ``store/durable.py``; one PUT on object stores): readers
opening the store see every episode of a delete hidden, or none.
Concurrent deletes are last-writer-wins; run one delete at a time.
"""

from __future__ import annotations

import datetime as _dt
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import zarr

GROUP = "tombstones"
ATTR = "tombstones"
LOG_LIMIT = 200


def tombstone_id(segment: str, key: str) -> str:
    return f"{segment}/{key}"


def split_id(tid: str) -> tuple[str, str]:
    segment, _, key = tid.partition("/")
    return segment, key


def read(root: zarr.Group) -> dict[str, dict]:
    """{tombstone id: info} of an opened root group (empty when nothing was deleted)."""
    try:
        group = root[GROUP]
    except KeyError:
        return {}
    return from_attributes(group.attrs.asdict())


def from_attributes(attributes: dict) -> dict[str, dict]:
    """{tombstone id: info} from the attributes of the ``tombstones`` group."""
    return dict(attributes.get(ATTR, {}).get("episodes", {}))


def _write(root: zarr.Group, episodes: dict, log_entry: dict) -> None:
    from .durable import local_dir, sync_tree
    from .layout import write_attributes

    new = GROUP not in root
    group = root.require_group(GROUP)
    if new and local_dir(group) is not None:  # the new group's folder and document, before the commit
        sync_tree(local_dir(group))
    old = dict(group.attrs.get(ATTR, {}))
    log = (list(old.get("log", [])) + [log_entry])[-LOG_LIMIT:]
    body = {"episodes": dict(sorted(episodes.items())), "log": log}
    write_attributes(group, {**group.attrs.asdict(), ATTR: body})  # the commit (a durable replace)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def add(path: str, ids: list[str], by: str = "") -> int:
    """Tombstone ``ids`` (segment/key); returns how many were not deleted before."""
    from .layout import open_root

    root = open_root(path, mode="r+")
    current = read(root)
    at = _now()
    new = [i for i in ids if i not in current]
    current.update({i: {"at": at, "by": by} for i in new})
    _write(root, current, {"at": at, "action": "delete", "episodes": len(new), "by": by})
    return len(new)


def remove(path: str, ids: list[str] | None = None, by: str = "") -> int:
    """Restore ``ids`` (None: every deleted episode); returns how many were restored."""
    from .layout import open_root

    root = open_root(path, mode="r+")
    current = read(root)
    gone = list(current) if ids is None else [i for i in ids if i in current]
    for i in gone:
        current.pop(i)
    _write(root, current, {"at": _now(), "action": "undo", "episodes": len(gone), "by": by})
    return len(gone)


def drop_segments(root: zarr.Group, segments: set[str]) -> None:
    """Forget the tombstones of rewritten segments (their dead rows no longer exist)."""
    current = read(root)
    kept = {i: v for i, v in current.items() if split_id(i)[0] not in segments}
    if len(kept) != len(current):
        _write(root, kept, {"at": _now(), "action": "compact", "episodes": len(current) - len(kept), "by": "compact"})
