"""Durable commits (store/durable.py): the bytes a record names are flushed before the record is published.

The real writer runs on a real file system; ``os.fdatasync``, ``os.fsync`` and ``os.replace`` are wrapped so that
each call is logged (with the inode it touched) and then done for real. A file is identified by its inode, which
a rename keeps: a chunk flushed under its temporary name is the file that ends up at the chunk's path.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from synthetic import synthetic_episode
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.errors import E2DataError
from e2data.store import RunInfo, StoreWriter, calibrations, compact, tombstones
from e2data.validate import validate_episode, validate_store

ROOT = Path(__file__).resolve().parents[1]


class FlushLog:
    """Every flush (``fdatasync`` of a file, ``fsync`` of a directory) and rename, in the order they ran."""

    def __init__(self, monkeypatch):
        self.events: list[tuple] = []  # ("fdatasync" | "fsync", inode) or ("replace", inode, destination)
        for name in ("fdatasync", "fsync"):
            monkeypatch.setattr(os, name, self._flush(name, getattr(os, name)))
        for name in ("replace", "rename"):
            monkeypatch.setattr(os, name, self._move(getattr(os, name)))

    def _flush(self, name, real):
        def call(fd):
            self.events.append((name, os.fstat(fd).st_ino))
            return real(fd)

        return call

    def _move(self, real):
        def call(src, dst, *args, **kwargs):
            out = real(src, dst, *args, **kwargs)
            self.events.append(("replace", os.stat(dst).st_ino, os.path.abspath(dst)))
            return out

        return call

    def flushes(self) -> list[tuple]:
        return [e for e in self.events if e[0] in ("fdatasync", "fsync")]

    def last_replace_of(self, path: Path) -> int:
        """The position of the last rename onto ``path``."""
        hits = [i for i, e in enumerate(self.events) if e[0] == "replace" and e[2] == str(path.resolve())]
        assert hits, f"no rename onto {path}"
        return hits[-1]

    def flushed(self, before: int | None = None, after: int | None = None, kind=None) -> set[int]:
        lo, hi = (after + 1 if after is not None else 0), (before if before is not None else len(self.events))
        return {e[1] for e in self.events[lo:hi] if e[0] in (kind or ("fdatasync", "fsync"))}


def snapshot(root: Path) -> tuple[dict[str, tuple[int, str]], dict[str, int]]:
    """({file: (inode, sha1 of its bytes)}, {folder: inode}) below ``root``, the root itself included."""
    files, folders = {}, {str(root): root.stat().st_ino}
    for folder, dirs, names in os.walk(root):
        for d in dirs:
            folders[os.path.join(folder, d)] = os.stat(os.path.join(folder, d)).st_ino
        for n in names:
            p = os.path.join(folder, n)
            files[p] = (os.stat(p).st_ino, hashlib.sha1(Path(p).read_bytes()).hexdigest())
    return files, folders


def assert_flushed_before(log: FlushLog, before, after, commit_doc: Path) -> tuple[int, int]:
    """Every file that changed between the snapshots ``before`` and ``after`` (new, rewritten in place or
    replaced) was flushed before the rename onto ``commit_doc``, and so was the folder of every new or replaced
    file and of every new folder; the commit's folder is flushed after it. Returns how many files changed and
    how many folders gained or changed an entry."""
    (files0, folders0), (files1, folders1) = before, after
    at = log.last_replace_of(commit_doc)
    flushed = log.flushed(before=at)
    changed = [p for p in files1 if files0.get(p) != files1[p]]
    assert changed and str(commit_doc) in changed
    for p in changed:
        assert files1[p][0] in flushed, f"{p} changed and was not flushed before the commit"
    entries = [p for p in changed if p not in files0 or files0[p][0] != files1[p][0]]  # new or renamed in
    entries += [d for d in folders1 if d not in folders0]
    for p in entries:
        if p == str(commit_doc):
            continue
        parent = os.path.dirname(p)
        inode = folders1[parent] if parent in folders1 else os.stat(parent).st_ino  # the new store's parent
        assert inode in log.flushed(before=at, kind=("fsync",)), f"{parent} (gained {p}) not flushed"
    assert folders1[str(commit_doc.parent)] in log.flushed(after=at, kind=("fsync",)), "commit's folder not flushed"
    assert not [p for p in files1 if p.endswith(".partial")]
    return len(changed), len({os.path.dirname(p) for p in entries})


def segment_doc(store: Path, writer: StoreWriter) -> Path:
    return store / writer._seg.group.path / "zarr.json"


def test_every_file_an_episode_writes_is_flushed_before_its_commit(tmp_path, monkeypatch):
    out = tmp_path / "s.zarr"
    log = FlushLog(monkeypatch)
    before = ({}, {})  # the first commit also makes the new store's own documents and folders durable
    w = StoreWriter(str(out), RunInfo(source="synthetic", input="test"))
    episodes = [
        synthetic_episode(T=12, seed=0),  # a new store and its first segment
        synthetic_episode(T=300, seed=1),  # the same segment: chunks replaced, frame bytes in place, arrays grown
        synthetic_episode(T=20, seed=2),
        synthetic_episode(T=15, seed=3, size=(48, 32)),  # other cameras: a new segment
    ]
    for i, ep in enumerate(episodes):
        if i:
            before = snapshot(out)
            log.events.clear()
        assert w.write(ep, key=ep.source_id, ordinal=i) is not None
        assert_flushed_before(log, before, snapshot(out), segment_doc(out, w))
    assert len(e2data.open_store(out).segments) == 2
    assert validate_store(e2data.open_store(out), decode_frames="all") == []


def test_flushes_per_commit_follow_the_files_written_not_the_frames(tmp_path, monkeypatch):
    out = tmp_path / "s.zarr"
    w = StoreWriter(str(out), RunInfo(source="synthetic", input="test"))
    w.write(synthetic_episode(T=5, seed=0, size=(16, 12)), key="ep0", ordinal=0)
    log = FlushLog(monkeypatch)
    for i, T in enumerate((5, 600), start=1):
        before = snapshot(out)
        log.events.clear()
        w.write(synthetic_episode(T=T, seed=i, size=(16, 12)), key=f"ep{i}", ordinal=i)
        files, folders = assert_flushed_before(log, before, snapshot(out), segment_doc(out, w))
        assert len([e for e in log.events if e[0] == "fdatasync"]) == files  # once per file, the record's included
        assert len([e for e in log.events if e[0] == "fsync"]) == folders  # once per folder that changed
        assert files + folders < 60  # 2 cameras x 600 frames: their chunk files, not their frames


def test_commits_on_a_thread_stay_in_order_and_their_errors_are_one_line(tmp_path, monkeypatch):
    """``write(wait=False)`` (the pipeline's): the next episode is written while the commit before it flushes;
    every file is still flushed before the record that names it, and a failed commit is one line at ``wait``."""
    import errno

    out = tmp_path / "s.zarr"
    w = StoreWriter(str(out), RunInfo(source="synthetic", input="test"))
    w.write(synthetic_episode(T=8, seed=0), key="ep0", ordinal=0)
    log = FlushLog(monkeypatch)
    before = snapshot(out)
    for i in (1, 2, 3):
        w.write(synthetic_episode(T=30 * i, seed=i), key=f"ep{i}", ordinal=i, wait=False)
    w.wait()
    assert_flushed_before(log, before, snapshot(out), segment_doc(out, w))
    assert len([e for e in log.events if e[0] == "replace" and e[2] == str(segment_doc(out, w))]) == 3
    assert [e.source_id for e in e2data.open_store(out)] == ["ep0", "ep1", "ep2", "ep3"]

    def failing(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "fdatasync", failing)
    w.write(synthetic_episode(T=10, seed=4), key="ep4", ordinal=4, wait=False)
    with pytest.raises(E2DataError, match=r"cannot write episode ep4: Input/output error \(errno 5\)"):
        w.wait()
    monkeypatch.undo()
    assert len(e2data.open_store(out)) == 4
    w.write(synthetic_episode(T=10, seed=5), key="ep5", ordinal=5)  # goes on, in a new segment
    s = e2data.open_store(out)
    assert [e.source_id for e in s] == ["ep0", "ep1", "ep2", "ep3", "ep5"] and len(s.segments) == 2
    assert validate_store(s, decode_frames="all") == []


def test_no_fsync_flushes_nothing(tmp_path, monkeypatch):
    """`--no-fsync` (here on `e2data curate`, which converts through the shared options) writes the same store
    without a single flush; without it the same command flushes."""
    src = tmp_path / "src.zarr"
    w = StoreWriter(str(src), RunInfo(source="synthetic", input="test"))
    for i in range(2):
        w.write(synthetic_episode(T=10, seed=i), key=f"ep{i}", ordinal=i)
    log = FlushLog(monkeypatch)
    runner = CliRunner()
    res = runner.invoke(app, ["curate", "--store", str(src), "--out", str(tmp_path / "a.zarr"), "--no-fsync"])
    assert res.exit_code == 0, res.output
    assert log.flushes() == [] and any(e[0] == "replace" for e in log.events)
    assert len(e2data.open_store(tmp_path / "a.zarr")) == 2
    res = runner.invoke(app, ["curate", "--store", str(src), "--out", str(tmp_path / "b.zarr")])
    assert res.exit_code == 0, res.output
    assert len(log.flushes()) > 0
    log.events.clear()
    w = StoreWriter(str(tmp_path / "c.zarr"), RunInfo(source="synthetic", input="test"), durable=False)
    w.write(synthetic_episode(T=10, seed=0), key="ep0", ordinal=0)
    assert log.flushes() == [] and len(e2data.open_store(tmp_path / "c.zarr")) == 1


def test_delete_compact_and_calibration_commit_durably(tmp_path, monkeypatch):
    out = tmp_path / "s.zarr"
    w = StoreWriter(str(out), RunInfo(source="synthetic", input="test"))
    for i in range(3):
        w.write(synthetic_episode(T=10, seed=i), key=f"ep{i}", ordinal=i)
    log = FlushLog(monkeypatch)
    entry = e2data.open_store(out).index[1]

    before = snapshot(out)
    tombstones.add(str(out), [tombstones.tombstone_id(entry.segment.name, entry.key)])  # a new group, then its commit
    assert_flushed_before(log, before, snapshot(out), out / "tombstones" / "zarr.json")

    before = snapshot(out)
    log.events.clear()
    report = compact.compact(str(out), min_age=0)
    ((old, new),) = report.rewritten
    after = snapshot(out)
    at = log.last_replace_of(out / "segments" / new / "zarr.json")
    for p, (inode, _) in after[0].items():  # every file of the rewritten segment, before it is published
        if f"/segments/{new}/" in p:
            assert inode in log.flushed(before=at), p
    assert after[1][str(out / "segments")] in log.flushed(before=at, kind=("fsync",))
    assert after[1][str(out / "segments" / new)] in log.flushed(after=at, kind=("fsync",))
    assert [e.source_id for e in e2data.open_store(out)] == ["ep0", "ep2"]

    s = e2data.open_store(out)
    ep = s.episode(0)
    cam = "front"
    result = {cam: {"poses": ep.cameras[cam].pose, "K": ep.cameras[cam].K, "record": {"method": "test"}}}
    before = snapshot(out)
    log.events.clear()
    name = calibrations.write_version(str(out), [(ep, result)], {"method": "test"})
    after = snapshot(out)
    at = log.last_replace_of(out / "zarr.json")
    for p, (inode, _) in after[0].items():
        if "/calibrations/" in p:
            assert inode in log.flushed(before=at), p
    assert_flushed_before(log, before, after, out / "zarr.json")
    assert calibrations.in_force(e2data.open_store(out).root) == name


KILL_AT_COMMIT = """
import os, signal, sys, time
sys.path.insert(0, sys.argv[2])
from synthetic import synthetic_episode
from e2data.store import RunInfo, StoreWriter
out, when, at, wait = os.path.abspath(sys.argv[1]), sys.argv[3], int(sys.argv[4]), sys.argv[5] == "wait"
segments, real, seen = os.path.join(out, "segments"), os.replace, []

def replace(src, dst, *args, **kwargs):  # the segment's document: created once, then one rename per commit
    last = os.path.dirname(os.path.dirname(os.path.abspath(dst))) == segments
    seen.append(last)
    if last and sum(seen) == at + 1 and when == "before":
        os.kill(os.getpid(), signal.SIGKILL)
    out = real(src, dst, *args, **kwargs)
    if last and sum(seen) == at + 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return out

os.replace = replace
w = StoreWriter(out, RunInfo(source="synthetic", input="test"))
for i in range(6):
    w.write(synthetic_episode(T=40 + 10 * i, seed=i), key=f"ep{i}", ordinal=i, wait=wait)
    time.sleep(0.1)
"""


@pytest.mark.parametrize("when, wait", [("before", "wait"), ("after", "wait"), ("after", "thread")])
def test_writer_killed_at_a_commit_leaves_only_whole_episodes(tmp_path, when, wait):
    """SIGKILL at the rename of the 4th commit (just before it, or just after it; the commit in the writer's
    thread or on its own, ``write(wait=False)``), while this process reads the store over and over: every read
    sees whole episodes only; then a rerun completes the store."""
    out = tmp_path / "s.zarr"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-c", KILL_AT_COMMIT, str(out), str(ROOT / "tests"), when, "4", wait]
    proc = subprocess.Popen(args, env=env)
    seen = 0
    while proc.poll() is None:
        try:
            s = e2data.open_store(out)
        except E2DataError:
            assert seen == 0  # only before the store exists
            time.sleep(0.05)
            continue
        assert len(s) >= seen
        seen = len(s)
        for ep in s:
            assert validate_episode(ep, decode_frames="all") == []
    assert proc.returncode == -signal.SIGKILL
    s = e2data.open_store(out)
    assert [e.source_id for e in s] == [f"ep{i}" for i in range(3 if when == "before" else 4)]
    assert validate_store(s, decode_frames="all") == []
    w = StoreWriter(str(out), RunInfo(source="synthetic", input="test"))
    for i in range(6):
        w.write(synthetic_episode(T=40 + 10 * i, seed=i), key=f"ep{i}", ordinal=i)
    s = e2data.open_store(out)
    assert [e.source_id for e in s] == [f"ep{i}" for i in range(6)]
    assert validate_store(s, decode_frames="all") == []
