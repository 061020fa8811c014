"""The frame paths of a store: a frame's stored bytes by offset, a video GOP's packets as one range, and the
frames of a batch.

The per-call overhead of zarr (not I/O) dominates single-frame reads, so encoded frames of uncompressed local
byte arrays are read with one ``os.pread`` at the offset that the zarr metadata implies (``ByteArray``), and
on object stores with one ranged GET (``store/remote.py``); compressed arrays go through zarr itself. Every
frame (or video packet) is checked against the length and crc32 that ``frame_index`` records. A video-coded
camera (``store/video.py``) reads the packets of a frame's GOP, from its keyframe up to the frame, in one
range.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import E2DataError
from .remote import RangedBytes, read_ranges

if TYPE_CHECKING:
    import numpy as np
    import zarr

    from .reader import CameraView, Store


class ByteArray:
    """Random byte-range reads from a 1-D uint8 zarr array."""

    def __init__(self, arr: zarr.Array, root: Path | None):
        from zarr.codecs import BytesCodec

        self.arr = arr
        self.chunk = int(arr.chunks[0])
        codecs = arr.metadata.codecs
        plain = len(codecs) == 1 and isinstance(codecs[0], BytesCodec)
        self.dir = (root / arr.path) if (root is not None and plain) else None
        self._fds: dict[int, int] = {}

    def _chunk_path(self, i: int) -> Path:
        return self.dir / self.arr.metadata.encode_chunk_key((i,))

    def read(self, offset: int, length: int) -> bytes:
        if self.dir is None:
            return self.arr[offset : offset + length].tobytes()
        out, pos, end = [], offset, offset + length
        while pos < end:
            ci, within = divmod(pos, self.chunk)
            n = min(end - pos, self.chunk - within)
            fd = self._fds.get(ci)
            if fd is None:
                try:
                    fd = os.open(self._chunk_path(ci), os.O_RDONLY)
                except FileNotFoundError:  # a chunk of fill values is not written
                    return self.arr[offset : offset + length].tobytes()
                if len(self._fds) > 64:
                    os.close(self._fds.pop(next(iter(self._fds))))
                self._fds[ci] = fd
            out.append(os.pread(fd, n, within))
            pos += n
        return b"".join(out)

    def __del__(self):
        for fd in self._fds.values():
            try:
                os.close(fd)
            except OSError:
                pass


class SegmentFrames:
    """The frame paths of a reader segment (``reader._Segment`` mixes them in): its ``frame_index`` and
    ``gop_position`` (read whole, once), byte readers per camera, single-frame and GOP requests and their
    checks. Uses the segment's ``store``, ``info``, ``array``, ``rows`` and ``_damaged``."""

    def _init_frames(self) -> None:
        self._frame_index: dict[str, np.ndarray] = {}
        self._gop_position: dict[str, np.ndarray] = {}
        self._bytes: dict[str, ByteArray] = {}
        self._sizes: dict[str, int] = {}  # camera -> bytes in its 'frames' array (its metadata at opening)

    def frame_index(self, cam: str) -> np.ndarray:
        fi = self._frame_index.get(cam)
        if fi is None:
            import numpy as np

            path = f"cameras/{cam}/frame_index"
            fi = self._frame_index[cam] = (
                self.rows(path, 0, self.info.rows, -1) if self.info.rows else np.zeros((0, 3), np.int64)
            )
        return fi

    def gop_position(self, cam: str) -> np.ndarray:
        """(rows,) int16 position of each row in its GOP (a video-coded camera's ``gop_position``)."""
        pos = self._gop_position.get(cam)
        if pos is None:
            import numpy as np

            path = f"cameras/{cam}/gop_position"
            if self.array(path) is None:
                raise self._damaged(f"camera {cam}: video frames without the array {path}")
            pos = self._gop_position[cam] = (
                self.rows(path, 0, self.info.rows, -1) if self.info.rows else np.zeros(0, np.int16)
            )
        return pos

    def _byte_reader(self, cam: str) -> tuple:
        """(byte reader, size in bytes) of camera ``cam``'s 'frames' (object stores: ranged GETs), both made once
        per segment (the size is the array's as its metadata was read)."""
        b = self._bytes.get(cam)
        if b is None:
            arr = self.array(f"cameras/{cam}/frames")
            if arr is None:
                raise self._damaged(f"camera {cam}: no array cameras/{cam}/frames")
            ranged = self.store.remote.byte_array(arr) if self.store.remote is not None else None  # store/remote.py
            self._sizes[cam] = int(arr.shape[0])
            b = self._bytes[cam] = ranged or ByteArray(arr, self.store.local_root)
        return b, self._sizes[cam]

    def _check_inside(self, cam: str, row: int, off: int, n: int, size: int, episode: int) -> None:
        if off < 0 or n <= 0 or off + n > size:
            raise self._damaged(
                f"episode {episode}: camera {cam}: frame_index row {row} = offset {off}, length {n} "
                f"is outside the {size} bytes of 'frames'"
            )

    def frame_request(self, cam: str, row: int, episode: int = -1) -> tuple:
        """(byte reader, offset, length) of the frame at ``row``, checked to lie inside 'frames'; object stores
        read with ranged GETs."""
        b, size = self._byte_reader(cam)
        off, n, _ = self.frame_index(cam)[row].tolist()
        self._check_inside(cam, row, off, n, size, episode)
        return b, off, n

    def gop_first(self, cam: str, row: int, start: int, episode: int = -1) -> int:
        """The first row of the GOP of ``row`` (a video-coded camera), checked not to precede ``start``, the
        first row of the row's episode."""
        first = row - int(self.gop_position(cam)[row])
        if not start <= first <= row:
            raise self._damaged(
                f"episode {episode}: camera {cam}: gop_position row {row} = {row - first} reaches outside the "
                "episode's steps"
            )
        return first

    def gop_rows(self, cam: str, first: int, last: int, episode: int = -1) -> tuple[tuple, list]:
        """(``gop_request``, the frame_index rows ``[offset, length, crc32]`` of rows ``first..last`` as lists,
        for ``gop_packets``): one slice of frame_index for both."""
        rows = self.frame_index(cam)[first : last + 1].tolist()
        if not rows or len(rows) != last - first + 1:
            raise IndexError(f"camera {cam}: rows {first}..{last} are not rows of the segment")
        b, size = self._byte_reader(cam)
        (off, n, _), (end_off, end_n, _) = rows[0], rows[-1]
        self._check_inside(cam, first, off, n, size, episode)
        self._check_inside(cam, last, end_off, end_n, size, episode)
        if end_off + end_n <= off:
            raise self._damaged(f"episode {episode}: camera {cam}: frame_index rows {first}..{last} are not in order")
        return (b, off, end_off + end_n - off), rows

    def gop_request(self, cam: str, first: int, last: int, episode: int = -1) -> tuple:
        """(byte reader, offset, length) of the packets of rows ``first..last`` (a GOP's start up to a frame of
        it): one range, checked like ``frame_request``."""
        return self.gop_rows(cam, first, last, episode)[0]

    def gop_packets(
        self, cam: str, first: int, last: int, data: bytes, episode: int = -1, rows: list | None = None
    ) -> list[bytes]:
        """The packets of rows ``first..last`` in ``data`` (read with ``gop_request``), each checked against the
        length and crc32 that frame_index records (``rows``: those rows from ``gop_rows``, else read here)."""
        if rows is None:
            rows = self.frame_index(cam)[first : last + 1].tolist()
        base, packets = rows[0][0], []
        for row, (off, n, crc) in enumerate(rows, first):
            packet = data[off - base : off - base + n]
            if len(packet) != n or zlib.crc32(packet) != crc:
                raise self._crc_failed(cam, row, episode)
            packets.append(packet)
        return packets

    def check_frame(self, cam: str, row: int, data: bytes, episode: int = -1) -> bytes:
        """``data`` if it has the length and crc32 that frame_index records for ``row``; else one error line."""
        _, n, crc = self.frame_index(cam)[row].tolist()
        if len(data) != n or zlib.crc32(data) != crc:
            raise self._crc_failed(cam, row, episode)
        return data

    def _crc_failed(self, cam: str, row: int, episode: int) -> E2DataError:
        return self._damaged(
            f"episode {episode}: camera {cam}: frame at row {row} fails its crc32 check "
            "(the bytes were changed or truncated)"
        )

    def read(self, cam: str, request: tuple, episode: int = -1) -> bytes:
        """The bytes of a ``frame_request``/``gop_request``; a failing read is one error line."""
        b, off, n = request
        try:
            return b.read(off, n)
        except E2DataError:
            raise
        except Exception as exc:
            raise self._damaged(
                f"episode {episode}: camera {cam}: frames bytes {off}..{off + n}: {type(exc).__name__}: {exc}"
            ) from None

    def frame_bytes(self, cam: str, row: int, episode: int = -1) -> bytes:
        """The stored bytes of the frame at ``row``, checked against the length and crc32 in frame_index."""
        return self.check_frame(cam, row, self.read(cam, self.frame_request(cam, row, episode), episode), episode)


def read_frames(
    store: Store, frames: list[tuple[CameraView, int]], cache: bool = True, sizes: list | None = None
) -> list:
    """Many ``(camera, step)`` frames as a batch needs them: a JPEG/PNG frame as its stored bytes (decoded
    by the caller, at the size it wants), a video frame decoded, (H,W,3) uint8 RGB, or with ``sizes[i]`` =
    (w, h) (None: the stored size) scaled to (h, w, 3) in its colour conversion (``video.rgb``). Each GOP is
    read (its packets up to the last frame wanted, one range) and decoded once per call, whatever the order
    of ``frames``; with ``cache`` decoded GOPs are kept in and taken from ``video.CACHE``. On object stores
    every range is one batch of concurrent ranged GETs (``remote.read_ranges``), locally one pread each."""
    from . import video  # numpy, PyAV: only where video frames are read

    out: list = [None] * len(frames)
    images, gops = [], {}  # frames i of JPEG/PNG cameras; GOP key -> [camera, first row, last row, (i, position)s]
    for i, (cam, t) in enumerate(frames):
        if not cam.video:
            images.append(i)
            continue
        seg, row = cam._seg, cam._a + int(t)
        first = seg.gop_first(cam.name, row, cam._a, cam.episode.index)
        key = (seg.store.path, seg.name, cam.name, first)
        hit = video.CACHE.get(key, row - first) if cache else None
        if hit is not None:
            out[i] = video.rgb(hit, cam.width, cam.height, sizes[i] if sizes else None)
            continue
        g = gops.setdefault(key, [cam, first, row, []])
        g[2] = max(g[2], row)
        g[3].append((i, row - first))
    requests = [frames[i][0].frame_request(frames[i][1]) for i in images]
    rows = []  # per GOP: its frame_index rows
    for cam, a, b, _ in gops.values():
        request, r = cam._seg.gop_rows(cam.name, a, b, cam.episode.index)
        requests.append(request)
        rows.append(r)
    if store.remote is not None and requests and all(isinstance(r[0], RangedBytes) for r in requests):
        data = read_ranges(requests)
    else:
        owners = [frames[i][0] for i in images] + [g[0] for g in gops.values()]
        data = [cam._seg.read(cam.name, r, cam.episode.index) for cam, r in zip(owners, requests)]
    for i, d in zip(images, data):
        out[i] = frames[i][0].check(frames[i][1], d)
    for (key, (cam, a, b, wanted)), d, r in zip(gops.items(), data[len(images) :], rows):
        packets = cam._seg.gop_packets(cam.name, a, b, d, cam.episode.index, r)
        try:
            decoded = video.decode(cam.encoding, packets)
        except Exception as exc:  # bytes that pass their crc32 but do not decode: written wrong
            raise cam._seg._damaged(
                f"episode {cam.episode.index}: camera {cam.name}: rows {a}..{b} do not decode as "
                f"{cam.encoding} ({type(exc).__name__}: {exc})"
            ) from None
        if cache:
            video.CACHE.put(key, decoded)
        for i, position in wanted:
            out[i] = video.rgb(decoded[position], cam.width, cam.height, sizes[i] if sizes else None)
    return out
