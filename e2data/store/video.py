"""Video-coded frames in the store (``--image-format av1|h264``): one stream per episode-camera, cut into closed
GOPs of ``gop`` frames, one packet per step; frame t is found by its row, decoded from its GOP's keyframe.

Layout (schema v3; a segment camera whose ``encoding`` is a video codec, ``images.VIDEO_CODECS``):

* ``frames``: every step's packet, back to back in step order, so a GOP is one contiguous byte range. The
  bytes of a GOP are a raw elementary stream that FFmpeg reads as it is: AV1 temporal units in the
  low-overhead OBU format (``ffmpeg -f obu``), H.264 Annex B with its SPS/PPS before every keyframe
  (``ffmpeg -f h264``).
* ``frame_index`` row r: ``[offset, length, crc32]`` of step r's packet (the rows tile ``frames``, as JPEG
  frames do).
* ``gop_position`` row r: r's position in its GOP, 0 at its keyframe; the GOP of row r starts at row
  ``r - gop_position[r]``. Every episode starts a GOP; a GOP never spans two episodes.
* the segment's ``cameras`` attribute: ``encoding``, ``crf``, ``gop``, ``pix_fmt``, ``encoder``.

Reading step t (row r, GOP start g): one read of bytes ``[offset[g], offset[r] + length[r])`` (one ``pread``
or one ranged GET), each packet checked against its crc32, then packets g..r decoded with a fresh decoder
(the keyframe needs no earlier state): at most gop-1 decodes besides frame t's own. No timestamp is involved.
Frames with an odd width or height are coded with one replicated column/row (4:2:0 needs even sizes) that
decoding crops again.

Decoded frames stay YUV 4:2:0 (1.5 bytes per pixel) until a caller asks for one (``rgb``: BT.601 limited
range, as the encoder's conversion), so decoding the packets before frame t costs no colour conversion; a
caller that wants the frame smaller (the loader's model input) gets it scaled and converted in one swscale
call. ``DECODES`` counts the GOP decodes, the packets they decoded (the cost a batch paid) and the H.264
parameter sets parsed (a keyframe's, only where they differ from the decoder's).
``CACHE`` keeps decoded GOPs (the frames from the keyframe to the last one asked for, as YUV) per process,
least recently used first out, within ``E2DATA_GOP_CACHE_MB`` MiB (default 256): the loader's workers each
hold their own.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from fractions import Fraction

import cv2
import numpy as np

from ..errors import E2DataError
from ..images import VIDEO_CODECS

# the encoders' nominal frame rate (the time unit of their rate control); the steps keep their own timestamps
_RATE = Fraction(30)


def _quiet_svt() -> None:
    """SVT-AV1 prints its configuration on every encoder start unless SVT_LOG says otherwise (1: errors)."""
    os.environ.setdefault("SVT_LOG", "1")


def encode(rgb: np.ndarray, codec: str, crf: int, gop: int) -> tuple[list[bytes], np.ndarray]:
    """(T,H,W,3) uint8 RGB -> (T packets, (T,) int16 GOP positions) of one stream of closed GOPs of ``gop``
    frames (``images.VideoCodec.gop_options``). Checked: one packet per frame, in frame order, a keyframe at
    every position 0."""
    import av

    spec = VIDEO_CODECS[codec]
    T, H, W = rgb.shape[:3]
    if T == 0:
        return [], np.zeros(0, np.int16)
    padded = np.pad(rgb, ((0, 0), (0, H % 2), (0, W % 2), (0, 0)), mode="edge") if (H % 2 or W % 2) else rgb
    if spec.encoder == "libsvtav1":
        _quiet_svt()
    ctx = av.CodecContext.create(spec.encoder, "w")
    ctx.width, ctx.height, ctx.pix_fmt = padded.shape[2], padded.shape[1], spec.pix_fmt
    ctx.time_base, ctx.framerate = 1 / _RATE, _RATE
    ctx.thread_count = 1
    ctx.options = {**spec.options, "crf": str(int(crf)), **spec.gop_options(int(gop))}
    packets = []
    for i, frame in enumerate(padded):
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24").reformat(format=spec.pix_fmt)
        vf.pts = i
        packets += ctx.encode(vf)
    packets += ctx.encode(None)
    positions = (np.arange(T) % int(gop)).astype(np.int16)
    pts = [p.pts for p in packets]
    if pts != list(range(T)):
        raise E2DataError(f"{spec.encoder}: {len(packets)} packets for {T} frames, not one per frame in order")
    not_key = [i for i in range(0, T, int(gop)) if not packets[i].is_keyframe]
    if not_key:
        raise E2DataError(f"{spec.encoder}: frame {not_key[0]} starts a GOP but is not a keyframe")
    out = [bytes(p) for p in packets]
    if spec.encoder == "libx264":
        out = [_without_x264_info(p) for p in out]
    return out, positions


_X264_INFO = b"x264 - core"


def _without_x264_info(packet: bytes) -> bytes:
    """``packet`` without the SEI NAL unit (type 6, unregistered user data) in which x264 writes its version and
    options as text, about 600 bytes in a stream's first keyframe (a 64 px episode of 10 steps: a tenth of its
    bytes). The pixels do not depend on it: FFmpeg's decoder reads the x264 build from it only to work around
    old builds' bugs (before 151 in lossless 4:4:4, before 34 in B-frame direct prediction, before 44 in the
    frame rate), and a stream without it decodes as one of a current build (its source, ``h264_sei.c``,
    ``h264_mb.c``, ``h264_direct.c``)."""
    at = packet.find(_X264_INFO)
    if at < 0:
        return packet
    start = packet.rfind(b"\x00\x00\x01", 0, at)
    if start < 0 or packet[start + 3] & 0x1F != 6:
        return packet
    end = packet.find(b"\x00\x00\x01", at)
    if end < 0:
        return packet
    if start > 0 and packet[start - 1] == 0:
        start -= 1  # a 4-byte start code
    if packet[end - 1] == 0:
        end -= 1
    return packet[:start] + packet[end:]


_DECODERS = threading.local()  # this thread's decoder per codec


class DecodeCounts:
    """Running totals of ``decode`` over all threads of the process: ``gops`` calls (one GOP, from its
    keyframe), ``packets`` decoded, and ``parameter_sets``: the H.264 parameter sets (an SPS/PPS run at a
    keyframe) a decoder parsed, not counting those it skipped as the ones it already holds.
    ``snapshot()`` -> (gops, packets)."""

    def __init__(self):
        self.gops = self.packets = self.parameter_sets = 0
        self._lock = threading.Lock()

    def add(self, packets: int, parameter_sets: int = 0) -> None:
        with self._lock:
            self.gops += 1
            self.packets += int(packets)
            self.parameter_sets += int(parameter_sets)

    def snapshot(self) -> tuple[int, int]:
        with self._lock:
            return self.gops, self.packets


DECODES = DecodeCounts()


def parameter_sets(packet: bytes) -> int:
    """The length of the SPS/PPS NAL units (types 7, 8) that open an H.264 Annex B access unit, with their start
    codes: 0 when it does not open with one. The run ends at the start code of the first other NAL unit (an
    SEI or the keyframe's slice); a zero byte before a start code belongs to the NAL unit it starts."""
    if not packet.startswith((b"\x00\x00\x01", b"\x00\x00\x00\x01")):
        return 0
    pos = packet.index(b"\x01") + 1  # the first NAL unit's header
    while pos < len(packet) and packet[pos] & 0x1F in (7, 8):
        nxt = packet.find(b"\x00\x00\x01", pos)
        if nxt < 0:
            return len(packet)  # parameter sets only
        end = nxt - 1 if packet[nxt - 1] == 0 else nxt
        pos = nxt + 3
        if pos >= len(packet) or packet[pos] & 0x1F not in (7, 8):
            return end
    return 0


class _Decoder:
    """A thread's decoder of one codec and, for H.264, the parameter sets it last parsed (``parameter_sets``
    bytes of a keyframe): a keyframe that opens with the same bytes is fed without them. Its SPS and PPS are
    then those the decoder holds (x264 writes the same id, 0, every time), so it decodes the same pixels and
    skips zeroing and building the PPS's dequantisation tables (a fixed cost per keyframe: 3-6 % of its decode
    time at 64-224 px)."""

    def __init__(self, codec: str):
        import av

        self.ctx = av.CodecContext.create(VIDEO_CODECS[codec].decoder, "r")
        self.ctx.thread_count = 1  # one frame out per packet, at once (no frame threading delay)
        self.h264 = codec == "h264"
        self.headers = b""


def decode(codec: str, packets: Sequence[bytes]) -> list:
    """The frames (``av.VideoFrame``, YUV 4:2:0 at the coded size) of ``packets``, a GOP's packets from its
    keyframe on, one per packet. ValueError when the decoder gives another number of frames.

    The thread's decoder of ``codec`` is kept from GOP to GOP: a closed GOP's keyframe resets its state, and
    with one thread it hands out each frame at its packet (x264 writes no B-frames and a VUI without reorder
    delay), so nothing is decoded past the last packet and it holds nothing between calls; a decoder that had
    to be drained, or failed, is replaced. An H.264 keyframe's parameter sets are parsed only when they differ
    from the ones the decoder holds (``_Decoder``)."""
    import av

    dec = getattr(_DECODERS, codec, None)
    if dec is None:
        dec = _Decoder(codec)
        setattr(_DECODERS, codec, dec)
    frames, parsed = [], 0
    try:
        for data in packets:
            n = parameter_sets(data) if dec.h264 else 0
            if n:
                if data[:n] == dec.headers:
                    data = data[n:]
                else:
                    dec.headers, parsed = data[:n], parsed + 1
            frames += dec.ctx.decode(av.Packet(data))
        if len(frames) < len(packets):
            setattr(_DECODERS, codec, None)
            frames += dec.ctx.decode(None)
    except BaseException:
        setattr(_DECODERS, codec, None)
        raise
    if len(frames) != len(packets):
        raise ValueError(f"{len(packets)} packets decode to {len(frames)} frames")
    DECODES.add(len(packets), parsed)
    return frames


_STAGING = threading.local()  # this thread's I420 buffers by frame size


def _staging(w: int, h: int) -> tuple[np.ndarray, tuple]:
    """This thread's (h * 3/2, w) uint8 I420 buffer for frames of coded size w x h (even) and its Y, U and V
    views, (h, w), (h/2, w/2), (h/2, w/2): OpenCV's I420 layout, the planes back to back without padding. It
    is overwritten by the thread's next conversion of that size (the RGB image is a new array)."""
    buffers = getattr(_STAGING, "buffers", None)
    if buffers is None:
        buffers = _STAGING.buffers = {}
    got = buffers.get((w, h))
    if got is None:
        flat = np.empty(h * w * 3 // 2, np.uint8)
        y, c = h * w, (h // 2) * (w // 2)
        views = (flat[:y].reshape(h, w), flat[y : y + c].reshape(h // 2, w // 2), flat[y + c :].reshape(h // 2, w // 2))
        if len(buffers) >= 16:  # a few sizes per process in practice
            buffers.clear()
        got = buffers[w, h] = (flat.reshape(h * 3 // 2, w), views)
    return got


def rgb(frame, width: int, height: int, size: tuple[int, int] | None = None) -> np.ndarray:
    """(height, width, 3) uint8 RGB of a decoded frame, the padding of odd sizes cropped: BT.601 limited range
    (the inverse of the encoder's swscale conversion), chroma repeated over its 2x2 pixels (OpenCV's I420
    conversion); other pixel formats through swscale.

    ``size`` = (w, h) other than (width, height): the frame scaled to w x h, (h, w, 3). Shrunk, swscale
    scales the YUV planes (area averaging, the loader's ``fit_pixels`` filter) and converts them in one call,
    so the full-size RGB image is never made (224 -> 64 px: about a third of the cost of converting, then
    ``cv2.resize``); it differs from ``cv2.resize`` of the full-size ``rgb`` by the two libraries' rounding and
    chroma filters (a few grey levels, more at sharp colour edges). Grown, or with padding (an odd width or
    height), the frame is converted at full size, cropped, then resized with OpenCV (``fit_pixels`` exactly:
    area when shrinking, bilinear when growing)."""
    if size is not None and tuple(size) != (width, height):
        w, h = int(size[0]), int(size[1])
        if (frame.width, frame.height) == (width, height) and w <= width and h <= height:
            return frame.reformat(width=w, height=h, format="rgb24", interpolation="AREA").to_ndarray()
        full = rgb(frame, width, height)
        return cv2.resize(full, (w, h), interpolation=cv2.INTER_AREA if w < width else cv2.INTER_LINEAR)
    if frame.format.name != "yuv420p":
        out = frame.to_ndarray(format="rgb24")
    else:
        i420, planes = _staging(frame.width, frame.height)
        for plane, dst in zip(frame.planes, planes):  # each plane without its row padding
            dst[...] = np.ndarray(dst.shape, np.uint8, plane, 0, (plane.line_size, 1))
        out = cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)
    return out if out.shape[:2] == (height, width) else np.ascontiguousarray(out[:height, :width])


def decode_stream(codec: str, packets: Sequence[bytes], positions: np.ndarray, width: int, height: int) -> np.ndarray:
    """(T, height, width, 3) uint8 RGB of one episode-camera's packets (``episode.VideoPackets``): each GOP
    (from a position 0 to the next) decoded once, every frame converted by ``rgb``, so the pixels are the
    reader's (``CameraView.rgb``). ValueError when a GOP decodes to another number of frames."""
    starts = np.flatnonzero(np.asarray(positions) == 0).tolist() + [len(packets)]
    out = np.empty((len(packets), height, width, 3), np.uint8)
    for a, b in zip(starts[:-1], starts[1:]):
        for t, frame in enumerate(decode(codec, packets[a:b]), a):
            out[t] = rgb(frame, width, height)
    return out


_FRAME_BYTES: dict[tuple, int] = {}  # (width, height, pixel format) -> bytes of a decoded frame's planes


def _nbytes(frames: list) -> int:
    """Bytes of a GOP's decoded frames (one stream: every frame has the first one's size and format)."""
    if not frames:
        return 0
    f = frames[0]
    key = (f.width, f.height, f.format.name)
    size = _FRAME_BYTES.get(key)
    if size is None:
        size = _FRAME_BYTES[key] = sum(p.buffer_size for p in f.planes)
    return len(frames) * size


class GopCache:
    """Decoded GOPs by key (store, segment, camera, first row): each the decoded frames (``decode``) from the
    keyframe to the last position asked so far; least recently used out first, within ``limit`` bytes of
    frames. Thread-safe."""

    def __init__(self, limit: int, nbytes=_nbytes):
        self.limit, self.bytes, self._nbytes = int(limit), 0, nbytes
        self._gops: OrderedDict[tuple, list] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple, position: int):
        """The frame at ``position`` of GOP ``key``, None unless that far is decoded here."""
        with self._lock:
            frames = self._gops.get(key)
            if frames is None or len(frames) <= position:
                return None
            self._gops.move_to_end(key)
            return frames[position]

    def put(self, key: tuple, frames: list) -> None:
        size = self._nbytes(frames)
        if size > self.limit:
            return
        with self._lock:
            old = self._gops.pop(key, None)
            if old is not None:
                self.bytes -= self._nbytes(old)
                if len(old) > len(frames):
                    frames, size = old, self._nbytes(old)
            self._gops[key] = frames
            self.bytes += size
            while self.bytes > self.limit:
                _, dropped = self._gops.popitem(last=False)
                self.bytes -= self._nbytes(dropped)

    def clear(self) -> None:
        with self._lock:
            self._gops.clear()
            self.bytes = 0


def _cache_limit() -> int:
    value = os.environ.get("E2DATA_GOP_CACHE_MB", "256")
    try:
        return int(float(value) * 2**20)
    except ValueError:
        raise E2DataError(f"E2DATA_GOP_CACHE_MB={value!r}: expected a number of MiB") from None


CACHE = GopCache(_cache_limit())
