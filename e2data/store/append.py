"""Appending rows to arrays that one writer owns: whole chunks, encoded here and written straight to the store.

A segment's arrays are written by exactly one writer (layout: every writer creates its own segments), so
the writer knows what every chunk holds without reading it back. :class:`ChunkAppender` keeps each array's
last, partly filled chunk in memory; appending rows fills it (and any chunks after it) and returns the
encoded chunks, which the writer stores with one ``store.set`` each, all of an episode's at once. zarr's
``Array.__setitem__`` would instead read the partly filled chunk back, decode, merge, compare it with the
fill value and re-encode it, once per array per episode: most of the writer's time (benchmarks/bench_droid.py).

The chunks are the ones zarr writes, byte for byte (``tests/test_store_append.py`` compares them): the
regular chunk grid at full chunk shape (the rows past the end hold the fill value), the ``bytes`` codec
(little endian, C order), then ``zstd`` (numcodecs' Zstd with the array's level and checksum flag) and
``crc32c`` (google-crc32c, 4 bytes little endian) where the schema declares them. So zarr, the reader and
``validate`` read them as any other chunk. A chunk is written whole and replaced atomically by the store
(temporary file + rename locally, one PUT on object stores), so committed rows never change under a reader.
"""

from __future__ import annotations

import asyncio
import struct
import uuid
from dataclasses import dataclass
from pathlib import Path

import google_crc32c
import numpy as np
import zarr
from numcodecs.zstd import Zstd
from zarr.codecs import BytesCodec, Crc32cCodec, ZstdCodec
from zarr.core.buffer import default_buffer_prototype
from zarr.storage import LocalStore, StorePath


@dataclass
class Staged:
    """Encoded chunks of one append, stored before :meth:`ChunkAppender.advance` takes the new end."""

    appender: "ChunkAppender"
    chunks: list[tuple[StorePath, bytes | memoryview]]  # (where, encoded chunk)
    stop: int
    tail: tuple[int, np.ndarray]  # (index, content) of the last chunk written


class ChunkAppender:
    """Rows appended to ``array`` at its end: the array must be chunked along its first dim only and
    written by nobody else. ``end`` is the row the next append starts at (0 for a new array)."""

    def __init__(self, array: zarr.Array):
        md = array.metadata
        if tuple(array.chunks[1:]) != tuple(array.shape[1:]):
            raise ValueError(f"array {array.path}: chunked along more than its first dim {array.chunks}")
        self.array, self.rows = array, int(array.chunks[0])
        self.chunk_shape = tuple(array.chunks)
        self.dtype = np.dtype(array.dtype).newbyteorder("<")
        self.fill = np.full(self.chunk_shape, array.fill_value, dtype=self.dtype)
        self.end = 0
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
        self._where = lambda i: array.store_path / md.encode_chunk_key((i,) + (0,) * (len(self.chunk_shape) - 1))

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
        chunks, tail = [], self._tail
        if not len(data):
            return Staged(self, chunks, stop, tail)
        for i in range(at // C, (stop - 1) // C + 1):
            lo, hi = max(at, i * C), min(stop, (i + 1) * C)
            if hi - lo == C:
                chunk = data[lo - at:hi - at]  # a whole chunk of new rows
            else:
                chunk = tail[1] if tail[0] == i else self.fill.copy()  # the committed rows, then fill
                chunk[lo - i * C:hi - i * C] = data[lo - at:hi - at]
            chunks.append((self._where(i), self.encode(chunk)))
            tail = (i, chunk)
        return Staged(self, chunks, stop, tail)

    def advance(self, staged: Staged) -> None:
        """The staged chunks are stored: the next append starts after them."""
        self.end, self._tail = staged.stop, staged.tail


def store_chunks(chunks: list[tuple[StorePath, bytes | memoryview]], threads: int = 4) -> list:
    """Awaitables that store every ``(where, chunk)``. On an object store (fsspec), one ``store.set`` each,
    all concurrent. On a local store, ``threads`` worker threads each write their share of the files the way
    zarr's LocalStore does (a temporary file in the same folder, then an atomic rename over the chunk):
    LocalStore's own ``set`` makes one thread hop per chunk, which cost as much CPU as writing a small
    chunk (ManiSkill's depth makes 130 chunk files per episode)."""
    local = [(Path(where.store.root) / where.path, chunk) for where, chunk in chunks if isinstance(where.store, LocalStore)]
    buffer = default_buffer_prototype().buffer.from_bytes
    tasks = [where.set(buffer(chunk)) for where, chunk in chunks if not isinstance(where.store, LocalStore)]
    n = min(threads, len(local))
    return tasks + [asyncio.to_thread(_write_files, local[i::n]) for i in range(n)]


def _write_files(files: list[tuple[Path, bytes | memoryview]]) -> None:
    for path, data in files:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{uuid.uuid4().hex}.partial")
        try:
            with tmp.open("wb") as f:
                f.write(data)
            tmp.replace(path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def _with_crc32c(data) -> bytes:
    return bytes(data) + struct.pack("<I", google_crc32c.value(data))
