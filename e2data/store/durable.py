"""Durable commits on a local store: the bytes a record names reach the disk before the record does.

A record (a segment's ``zarr.json`` naming new rows, a compacted segment, the calibration version in force,
the tombstones) is published by replacing one document. On a local file system a rename is atomic but not
durable by itself: after a power loss or a kernel crash, file data and directory entries reach the disk in
the order the file system chose, so a record could name rows whose bytes never got there (frames that read
back as zeros, chunks missing). The order kept here is the one SQLite and LMDB keep:

1. every file written since the last commit is flushed (``os.fdatasync``, once per file per commit, however
   many frames or rows it took; a chunk that replaces one holding committed rows is flushed under its
   temporary name and only then renamed over it, so the committed rows are never at risk);
2. every directory that gained or changed an entry (a new file or folder, a rename) is flushed (``os.fsync``);
3. the record, written to a temporary file (flushed with the files of step 1), is renamed over its
   document, and the document's directory is flushed.

When step 3 returns the commit survives a power loss, and a record that is on the disk names only bytes that
are on the disk. The flushes of steps 1 and 2 run a few at a time on threads (the file system joins
concurrent flushes into fewer journal commits). Cost per commit: one flush per file written and per
directory changed (an episode's chunk files and new folders, not its frames), plus two for the record.
With profiling on (``e2data.profiling``) each commit records a ``durable-commit`` event: the wall seconds it
waited for the disk, the files and the folders it flushed.

Object stores acknowledge a PUT once it is durable: nothing is done there (:func:`local_dir` is None). A
store named by a ``file://`` URL is written through fsspec, which flushes nothing: durability needs a path.
"""

from __future__ import annotations

import os
import time
import uuid
from concurrent.futures import ThreadPoolExecutor

from .. import profiling

_THREADS = 8  # flushes in flight at once (they wait for the disk, not the CPU)
_pool: tuple[int, ThreadPoolExecutor] | None = None  # (pid, pool): a forked child makes its own


class Pending:
    """What one writer changed on a local store since its last commit, flushed in order by :meth:`flush`.

    ``files`` were written in place or created at their final path; ``renames`` map a path to the temporary
    file holding its new content (renamed over it at the flush, after the temporary file is flushed);
    ``dirs`` gained or changed an entry."""

    def __init__(self):
        self.files: set[str] = set()
        self.renames: dict[str, str] = {}
        self.dirs: set[str] = set()

    def wrote(self, path: str, new: bool = False) -> None:
        """``path`` was written; ``new``: it may have been created (its directory gained an entry)."""
        self.files.add(path)
        if new:
            self.dirs.add(os.path.dirname(path))

    def rename(self, tmp: str, path: str) -> None:
        """``tmp`` holds ``path``'s new content: flushed, then renamed over ``path`` at the flush (a later
        content for the same path in the same commit replaces it)."""
        old = self.renames.get(path)
        self.renames[path] = tmp
        if old is not None:
            _unlink(old)
        self.dirs.add(os.path.dirname(path))

    def folders(self, folder: str) -> None:
        """``folder`` and its missing parents are about to be created: their parents gain entries."""
        while not os.path.isdir(folder):
            parent = os.path.dirname(folder)
            self.dirs.add(parent)
            if parent == folder:
                break
            folder = parent

    def tree(self, top: str) -> None:
        """Every file and folder below ``top`` (a folder just created and filled) and ``top``'s own entry."""
        for folder, _, names in os.walk(top):
            self.dirs.add(folder)
            self.files.update(os.path.join(folder, n) for n in names)
        self.dirs.add(os.path.dirname(top))

    def flush(self, also: tuple[str, ...] = ()) -> None:
        """Steps 1 and 2: every pending file flushed (temporary files included, and the files ``also``), the
        renames done, every changed directory flushed. A failure leaves the flushes pending (the next flush
        does them again)."""
        _each(_datasync, sorted(self.files | set(self.renames.values()) | set(also)))
        renames, self.renames = self.renames, {}
        try:
            for path, tmp in renames.items():
                os.replace(tmp, path)
        except BaseException:
            for left in renames.values():  # those not renamed yet (the others are gone already)
                _unlink(left)
            raise
        _each(_dirsync, sorted(self.dirs))
        self.files.clear()
        self.dirs.clear()

    def discard(self) -> None:
        """Forget the renames not done (an append that failed): their temporary files are removed."""
        for tmp in self.renames.values():
            _unlink(tmp)
        self.renames.clear()


def commit(path: str, data: bytes, pending: Pending | None = None) -> None:
    """Publish ``data`` as the document ``path`` durably: ``pending``'s files and directories first (steps 1
    and 2), then the document (step 3)."""
    t0 = time.perf_counter()
    files = folders = 1  # the document and its folder
    tmp = f"{path}.{uuid.uuid4().hex}.partial"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            view = memoryview(data)
            while len(view):
                view = view[os.write(fd, view) :]
            if pending is None:
                _fdatasync(fd)
        finally:
            os.close(fd)
        if pending is not None:  # the document's bytes are flushed with the others, its rename comes after
            files += len(pending.files | set(pending.renames.values()))
            folders += len(pending.dirs)
            pending.flush(also=(tmp,))
        os.replace(tmp, path)
    except BaseException:
        _unlink(tmp)
        raise
    _dirsync(os.path.dirname(path))
    profiling.event("durable-commit", seconds=time.perf_counter() - t0, files=files, folders=folders)


def sync_tree(top: str) -> None:
    """Flush every file and folder below ``top`` and ``top``'s entry in its parent: a folder that was written
    through zarr (which flushes nothing) before a record names it."""
    pending = Pending()
    pending.tree(top)
    pending.flush()


def local_dir(group) -> str | None:
    """The directory of a zarr group on a local store (opened by path), None on any other store."""
    from zarr.storage import LocalStore

    store = getattr(group, "store", None)
    if not isinstance(store, LocalStore):
        return None
    return os.path.join(str(store.root), group.path) if group.path else str(store.root)


def _fdatasync(fd: int) -> None:
    (os.fdatasync if hasattr(os, "fdatasync") else os.fsync)(fd)


def _datasync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        _fdatasync(fd)
    finally:
        os.close(fd)


def _dirsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _each(fn, paths: list[str]) -> None:
    """``fn`` on every path, up to ``_THREADS`` at once; returns when all are done (the first error is raised)."""
    global _pool
    if len(paths) < 2:
        for path in paths:
            fn(path)
        return
    if _pool is None or _pool[0] != os.getpid():
        _pool = (os.getpid(), ThreadPoolExecutor(_THREADS, thread_name_prefix="e2data-flush"))
    for _ in _pool[1].map(fn, paths):
        pass


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
