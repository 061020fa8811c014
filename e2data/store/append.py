"""Appending rows to arrays that one writer owns: whole chunks, encoded here and written straight to the store.

A segment's arrays are written by exactly one writer (layout: every writer creates its own segments), so
the writer knows what every chunk holds without reading it back. :class:`ChunkAppender` keeps each array's
last, partly filled chunk in memory; appending rows fills it (and any chunks after it) and returns the
encoded chunks, which the writer stores all of an episode's at once (:func:`store_writes`). zarr's
``Array.__setitem__`` would instead read the partly filled chunk back, decode, merge, compare it with the
fill value and re-encode it, once per array per episode; here nothing is read back and each chunk is encoded
once per append.

The chunks are the ones zarr writes, byte for byte (``tests/test_store_append.py`` compares them): the
regular chunk grid at full chunk shape (the rows past the end hold the fill value), the ``bytes`` codec
(little endian, C order), then ``zstd`` (numcodecs' Zstd with the array's level and checksum flag) and
``crc32c`` (google-crc32c, 4 bytes little endian) where the schema declares them. So zarr, the reader and
``validate`` read them as any other chunk. A chunk that holds rows appended before is written whole and
replaced atomically (temporary file + rename locally, one PUT on object stores), so committed rows never
change under a reader; a chunk past every row appended before (a *fresh* chunk: no reader ever reads it
before the commit that refers to its rows) is written at its key directly, without the temporary file and
the rename (an array chunked one frame per chunk, such as depth, writes only fresh chunks). A camera's
frame bytes (no codec, no checksum) are written in place on a local store, past the committed bytes
(:class:`ByteAppender`). A durable writer passes a ``durable.Pending`` that records every local file written,
for the commit to flush before it publishes the record (``store/durable.py``).
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
import uuid
from dataclasses import dataclass

import google_crc32c
import numpy as np
import zarr
from numcodecs.zstd import Zstd
from zarr.codecs import BytesCodec, Crc32cCodec, ZstdCodec
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync
from zarr.storage import LocalStore, StorePath

from .. import profiling
from .durable import Pending


@dataclass
class Put:
    """A whole chunk (or document) that replaces the stored one atomically: ``where`` is a local file's path
    (a str) or a key of an object store. A ``fresh`` chunk holds no row appended before (nothing reads it
    yet): a local one is written at its path directly."""

    where: StorePath | str
    data: bytes | memoryview
    fresh: bool = False


@dataclass
class Patch:
    """Bytes written in place into a local chunk file of an uncompressed array, all of them past its committed
    bytes, which stay as they are; a new file is extended to the chunk's ``size`` (zeros: the fill value)."""

    path: str
    offset: int
    buffers: list[memoryview]
    size: int
    nbytes: int = 0  # of the buffers


@dataclass
class Staged:
    """The writes of one append, stored before the appender's ``advance`` takes the new end."""

    appender: ChunkAppender | ByteAppender
    writes: list[Put | Patch]
    stop: int
    tail: tuple[int, np.ndarray | None]  # (index, content) of the last chunk written (ChunkAppender)
    capacity: int  # the array's rows once the writes are stored (more when they include its grown metadata)


class ChunkAppender:
    """Rows appended to ``array`` at its end: the array must be chunked along its first dim only and
    written by nobody else. ``end`` is the row the next append starts at (0 for a new array), ``capacity``
    the rows its stored metadata declares."""

    def __init__(self, array: zarr.Array):
        md = array.metadata
        if tuple(array.chunks[1:]) != tuple(array.shape[1:]):
            raise ValueError(f"array {array.path}: chunked along more than its first dim {array.chunks}")
        self.array, self.rows = array, int(array.chunks[0])
        self.chunk_shape = tuple(array.chunks)
        self.dtype = np.dtype(array.dtype).newbyteorder("<")
        self.fill = np.full(self.chunk_shape, array.fill_value, dtype=self.dtype)
        self.end = 0
        self.capacity = int(array.shape[0])
        self.growth = Growth(array)
        self._tail: tuple[int, np.ndarray | None] = (-1, None)  # (index, content) of the last chunk written
        self._steps = []
        for codec in md.codecs:
            if isinstance(codec, BytesCodec):
                if codec.endian is not None and codec.endian.value != "little" and self.dtype.itemsize > 1:
                    raise ValueError(f"array {array.path}: big-endian chunks are not supported")
            elif isinstance(codec, ZstdCodec):
                self._steps.append(Zstd(level=codec.level, checksum=codec.checksum).encode)
            elif isinstance(codec, Crc32cCodec):
                self._steps.append(_with_crc32c)
            else:
                raise ValueError(f"array {array.path}: codec {type(codec).__name__} is not supported")
        zeros = (0,) * (len(self.chunk_shape) - 1)
        if isinstance(array.store, LocalStore):  # chunk files by path (str: pathlib costs more than the write)
            base = os.path.join(str(array.store.root), array.path)
            self._where = lambda i: os.path.join(base, md.encode_chunk_key((i,) + zeros))
        else:
            self._where = lambda i: array.store_path / md.encode_chunk_key((i,) + zeros)

    def encode(self, chunk: np.ndarray) -> bytes | memoryview:
        """One full-shape chunk as zarr stores it (a view of ``chunk`` itself when the array has no codec
        but ``bytes``: the frames)."""
        raw = memoryview(np.ascontiguousarray(chunk, dtype=self.dtype)).cast("B")
        for step in self._steps:
            raw = step(raw)
        return raw

    def stage(self, at: int, data: np.ndarray) -> Staged:
        """The encoded chunks that hold rows ``[at, at + len(data))`` after the rows already appended.
        The appender moves on only at :meth:`advance`: after a failed write, the next append at the same row
        writes the same chunks again. (The rows past ``at`` of the last chunk are filled in place: they are
        past the committed end, which a failed write leaves where it was.)"""
        if at != self.end:
            raise ValueError(f"array {self.array.path}: append at row {at}, its end is {self.end}")
        stop, C = at + len(data), self.rows
        capacity, chunks = self.growth.writes(self.capacity, stop)
        tail = self._tail
        for i in range(at // C, (stop - 1) // C + 1):
            lo, hi = max(at, i * C), min(stop, (i + 1) * C)
            if hi - lo == C:
                chunk = data[lo - at : hi - at]  # a whole chunk of new rows
            else:
                chunk = tail[1] if tail[0] == i else self.fill.copy()  # the committed rows, then fill
                chunk[lo - i * C : hi - i * C] = data[lo - at : hi - at]
            chunks.append(Put(self._where(i), self.encode(chunk), fresh=i * C >= at))
            tail = (i, chunk)
        return Staged(self, chunks, stop, tail, capacity)

    def advance(self, staged: Staged) -> None:
        """The staged chunks are stored: the next append starts after them."""
        self.end, self._tail, self.capacity = staged.stop, staged.tail, staged.capacity


class ByteAppender:
    """Bytes appended to a 1-D uint8 array stored without codecs (a camera's ``frames``), given as a list of
    buffers (an episode's encoded images) or an array. On a local store the new bytes go straight into the
    chunk files, in place (:class:`Patch`: one ``pwritev`` per chunk file, no join, nothing kept in memory):
    the bytes before them, committed, are never rewritten, so a reader sees them unchanged and a killed writer
    leaves only bytes past the committed end. A file holds what zarr's chunk would (a new chunk file is
    extended to the full chunk with zeros, the fill value). Rewriting the partly filled 1 MiB chunk at every
    commit instead was a quarter of a DROID episode's chunk writes. On other stores: whole chunks
    (:class:`ChunkAppender`), one PUT each."""

    def __init__(self, array: zarr.Array):
        if array.ndim != 1 or np.dtype(array.dtype) != np.uint8 or array.metadata.codecs[1:]:
            raise ValueError(f"array {array.path}: not a 1-D uint8 array without codecs")
        self.array, self.rows, self.end = array, int(array.chunks[0]), 0
        self.capacity = int(array.shape[0])
        self.local = isinstance(array.store, LocalStore)
        self.chunks = None if self.local else ChunkAppender(array)
        self.growth = Growth(array)
        base = os.path.join(str(array.store.root), array.path) if self.local else ""
        self._where = lambda i: os.path.join(base, array.metadata.encode_chunk_key((i,)))

    def stage(self, at: int, data: list | np.ndarray) -> Staged:
        """The writes that put ``data`` (buffers, concatenated) at byte ``at``, the end of what was appended."""
        if self.chunks is not None:
            joined = data if isinstance(data, np.ndarray) else np.frombuffer(b"".join(data), dtype=np.uint8)
            staged = self.chunks.stage(at, joined)
            staged.appender = self
            return staged
        if at != self.end:
            raise ValueError(f"array {self.array.path}: append at byte {at}, its end is {self.end}")
        buffers = [data] if isinstance(data, np.ndarray) else data
        sizes = [len(b) if isinstance(b, bytes) else memoryview(b).nbytes for b in buffers]
        capacity, writes = self.growth.writes(self.capacity, at + sum(sizes))  # then the patches
        pos, C, room = at, self.rows, 0  # room: bytes left in the chunk of the last patch
        for buffer, n in zip(buffers, sizes):
            if n <= room:  # most frames: whole, into the chunk the last one went to
                writes[-1].buffers.append(buffer)
                writes[-1].nbytes += n
                pos, room = pos + n, room - n
                continue
            view = memoryview(buffer).cast("B")  # split at chunk boundaries
            while len(view):
                if not room:
                    i, within = divmod(pos, C)
                    writes.append(Patch(self._where(i), within, [], C))
                    room = C - within
                k = min(len(view), room)
                writes[-1].buffers.append(view[:k])
                writes[-1].nbytes += k
                view, pos, room = view[k:], pos + k, room - k
        return Staged(self, writes, pos, (-1, None), capacity)

    def advance(self, staged: Staged) -> None:
        if self.chunks is not None:
            self.chunks.advance(staged)
        self.end, self.capacity = staged.stop, staged.capacity


class Growth:
    """The metadata writes that give an array room for more rows. It grows geometrically: one metadata write
    per doubling, not per episode; rows past the committed end are invisible, so the spare capacity is
    harmless. The document is the one zarr's ``resize`` writes (zarr's own dict and JSON call, with the new
    shape), made without building new zarr metadata objects."""

    def __init__(self, array: zarr.Array):
        doc = array.metadata.to_dict()
        # zarr's indented JSON is Python's slow encoder: made once, with a number no document holds as the rows
        doc["shape"] = [_ROWS] + list(doc["shape"][1:])
        self.text = json.dumps(doc, allow_nan=True, indent=zarr.config.get("json_indent"))
        self.chunk = int(array.chunks[0])
        store = array.store
        self.where = (
            os.path.join(str(store.root), array.path, "zarr.json")
            if isinstance(store, LocalStore)
            else array.store_path / "zarr.json"
        )

    def writes(self, capacity: int, stop: int) -> tuple[int, list[Put]]:
        """(the capacity for ``stop`` rows, the write of the metadata that declares it: none when ``capacity``
        is enough)."""
        if capacity >= stop:
            return capacity, []
        capacity = max(stop, 2 * capacity, self.chunk)
        return capacity, [Put(self.where, self.text.replace(str(_ROWS), str(capacity), 1).encode())]


_ROWS = -7250319486  # the placeholder of the rows in a document's JSON text (Growth)


def store_writes(writes: list[Put | Patch], pending: Pending | None = None) -> None:
    """Store every write; returns once all are stored. On an object store (fsspec) one ``store.set`` per
    :class:`Put`, all concurrent through zarr's event loop (every one runs to its end; the first error is
    raised). A local store's files are written here, in the calling thread, the way zarr's LocalStore writes
    a chunk (a temporary file in the same folder, then an atomic rename over it), or patched in place: zarr's
    LocalStore would make one thread hop per file, and for page-cache writes the hops and the event loop
    are the larger cost.

    With ``pending`` (a durable writer's, ``store/durable.py``) every local file written is recorded there
    for the commit's flush, and a replaced file is left under its temporary name: the commit flushes it and
    only then renames it over the chunk (its committed rows never depend on unflushed bytes)."""
    remote = []
    for write in writes:
        if isinstance(write, Patch):
            _patch(write, pending)
        elif isinstance(write.where, str):
            (_create if write.fresh else _replace)(write.where, write.data, pending)
        else:
            remote.append(write)
    if remote:
        buffer = default_buffer_prototype().buffer.from_bytes

        async def put_all():
            done = await asyncio.gather(*(w.where.set(buffer(w.data)) for w in remote), return_exceptions=True)
            errors = [r for r in done if isinstance(r, BaseException)]
            if errors:
                raise errors[0]

        sync(put_all())


def _open(path: str, flags: int, pending: Pending | None = None) -> int:
    try:
        return os.open(path, flags, 0o666)
    except FileNotFoundError:  # the array's first chunk in a new folder
        folder = os.path.dirname(path)
        if pending is not None:
            pending.folders(folder)
        os.makedirs(folder, exist_ok=True)
        return os.open(path, flags, 0o666)


def _write(fd: int, buffers: list, offset: int, nbytes: int) -> None:
    """All of ``buffers`` (``nbytes`` in all) at ``offset``: one ``pwritev``, which takes at most IOV_MAX buffers
    and may write less than asked; then (rare) the rest joined, in as many writes as it takes."""
    done = os.pwritev(fd, buffers, offset) if len(buffers) <= _IOV_MAX else 0
    if done < nbytes:
        rest = memoryview(b"".join(buffers))[done:]
        while len(rest):
            n = os.pwrite(fd, rest, offset + done)
            rest, done = rest[n:], done + n


def _patch(patch: Patch, pending: Pending | None = None) -> None:
    fd = _open(patch.path, os.O_WRONLY | os.O_CREAT, pending)
    try:
        _write(fd, patch.buffers, patch.offset, patch.nbytes)
        if os.fstat(fd).st_size < patch.size:
            os.ftruncate(fd, patch.size)  # the rest of a new chunk: zeros (a hole), zarr's fill value
    finally:
        os.close(fd)
    if pending is not None:
        pending.wrote(patch.path, new=patch.offset == 0)  # a patch at a chunk's start begins a new chunk file


def _replace(path: str, data: bytes | memoryview, pending: Pending | None = None) -> None:
    tmp = f"{path}.{uuid.uuid4().hex}.partial"
    try:
        fd = _open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, pending)
        try:
            _write(fd, [data], 0, memoryview(data).nbytes)
        finally:
            os.close(fd)
        if pending is None:
            os.replace(tmp, path)
        else:
            pending.rename(tmp, path)  # renamed at the commit, once flushed
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _create(path: str, data: bytes | memoryview, pending: Pending | None = None) -> None:
    """A fresh chunk: written at its path (over what a failed or killed append may have left there)."""
    fd = _open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, pending)
    try:
        _write(fd, [data], 0, memoryview(data).nbytes)
    finally:
        os.close(fd)
    if pending is not None:
        pending.wrote(path, new=True)


_IOV_MAX = os.sysconf("SC_IOV_MAX") if hasattr(os, "sysconf") else 1024


def _with_crc32c(data) -> bytes:
    return b"".join((data, struct.pack("<I", google_crc32c.value(data))))  # one copy of the chunk, not two


def write_all(
    writes: list[tuple[ChunkAppender | ByteAppender, int, np.ndarray | list]],
    clock=None,
    pending: Pending | None = None,
) -> None:
    """Write each ``data`` at row (byte) ``at`` of its array, all arrays at once: the chunks are encoded here
    (nothing is read back) and stored together, with the metadata of the arrays that grow (``store_writes``).
    The appenders move on only once every write is stored. ``clock`` (the writer's ``profiling.clock()``) is
    charged the phases encode and files. ``pending`` (a durable writer's) records the files for the commit's
    flush (those of a failed write too: every replacement recorded is whole, and rows past the committed end are
    invisible)."""
    clock = clock or profiling.clock()
    staged = [appender.stage(at, data) for appender, at, data in writes]
    clock.lap("encode")
    store_writes([w for s in staged for w in s.writes], pending)
    clock.lap("files")
    for s in staged:
        s.appender.advance(s)
