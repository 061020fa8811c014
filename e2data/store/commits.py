"""A writer's commits: the records it staged, published in order, each once the bytes it names are durable.

The writer adds an episode's record to its segment's list in memory (nothing is visible yet) and stages the
segment here (:meth:`Commits.stage`). :meth:`Commits.publish` commits every staged record: the files written
since the last commit are flushed (``durable.Pending``: a durable writer's), then the ``zarr.json`` of every
segment that gained a record is replaced (``durable.commit`` on a local disk; an atomic replace or one PUT
for a writer that does not flush).

With ``wait=False`` a durable commit runs on a thread of its own, so its flushes wait for the disk while the
caller makes the next episode; :meth:`Commits.settle` waits for it (the writer settles before it adds the
next record, so one commit at most is in flight and records are published in order). :meth:`Commits.wait`
settles and publishes whatever is staged. A process killed meanwhile loses only the episode not committed
yet: its rows are past the committed end, invisible, and a rerun writes it.

A failed commit (a full disk, an I/O error) is raised as one line by ``settle``; the segments it covered are
marked ``abandoned`` (their rows past the last published record are invisible), so the writer goes on in
new segments.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from ..errors import E2DataError
from .durable import Pending


def io_errors(path, what: str, fn: Callable[[], Any]):
    """Run ``fn``; a failing file system (full disk, read-only store, lost permission) becomes one line."""
    try:
        return fn()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise E2DataError(
            f"store {path}: cannot {what}: {reason} (errno {exc.errno}); committed episodes are "
            "intact, rerun the command to resume"
        ) from None


class _Commit:
    """One commit: the new documents of some segments, published after ``pending``'s flush."""

    def __init__(self, documents: list[tuple[Any, bytes]], pending: Pending | None, keys: list[str]):
        self.documents, self.pending, self.keys = documents, pending, keys
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None

    def run(self) -> None:
        try:
            for i, (segment, body) in enumerate(self.documents):
                segment.publish(body, self.pending if i == 0 else None)  # the flush once, before the first
        except BaseException as exc:  # raised in the writer's thread, by result()
            self.error = exc

    def start(self) -> None:
        self.thread = threading.Thread(target=self.run, name="e2data-commit")
        self.thread.start()

    def result(self) -> None:
        if self.thread is not None:
            self.thread.join()
        if self.error is not None:
            raise self.error


class Commits:
    """The commits of one writer of the store at ``path``. ``pending`` (a durable writer's, None for one that
    does not flush) is where the writer records the files it writes; each commit takes it and leaves a new one.
    A segment is any object with a ``table`` (``records.RecordTable``), ``body()`` (its ``zarr.json`` with
    every record of the table), ``publish(body, pending)`` and an ``abandoned`` flag."""

    def __init__(self, path, pending: Pending | None):
        self.path, self.pending = path, pending
        self._staged: dict[Any, list[str]] = {}  # segment -> record keys staged in it since the last commit
        self._inflight: _Commit | None = None

    def stage(self, segment, key: str) -> None:
        """``segment`` gained the record of episode ``key`` (in its table): the next commit publishes it."""
        self._staged.setdefault(segment, []).append(key)

    def publish(self, wait: bool = True) -> None:
        """Commit every staged record: with ``wait`` (or for a writer that does not flush) here, returning once
        they are committed; else on a thread of its own, once the commit in flight is settled."""
        if wait or self.pending is None:
            self.wait()
            return
        self.settle()
        if self._staged:
            self._inflight = self._take()
            self._inflight.start()

    def wait(self) -> None:
        """Return once every staged record is committed; the error of a failed commit is raised here."""
        self.settle()
        if self._staged:
            self._inflight = self._take()
            self._inflight.run()
            self.settle()

    def _take(self) -> _Commit:
        documents = [(segment, segment.body()) for segment in self._staged]
        keys = [key for keys in self._staged.values() for key in keys]
        self._staged = {}
        pending = self.pending
        if pending is not None:
            self.pending = Pending()
        return _Commit(documents, pending, keys)

    def settle(self) -> None:
        """Return once the commit in flight (if any) is done; its failure is raised here, as one line for a
        failing file system."""
        commit, self._inflight = self._inflight, None
        if commit is None:
            return
        try:
            io_errors(self.path, f"write episode {', '.join(commit.keys)}", commit.result)
        except BaseException:
            for segment, _ in commit.documents:
                segment.abandoned = True
                self._staged.pop(segment, None)  # staged after it: never published
            if commit.pending is not None:  # what it did not flush (a new store's documents) is flushed later
                commit.pending.discard()
                self.pending.files |= commit.pending.files
                self.pending.dirs |= commit.pending.dirs
            raise
