"""MP4 video through PyAV: a writer that appends episodes to one stream, and a decoder of time ranges.

Frames are RGB ``(H, W, 3)`` uint8, row 0 = top. Frame ``i`` of a stream has presentation time ``i / fps``
seconds (time base ``1/fps``), so an episode appended at frame ``n`` starts at ``n / fps`` — the
``from_timestamp`` of LeRobot's episode table. The encoders and their settings:

* ``av1``: ``libsvtav1``, ``yuv420p``, CRF 30, preset 12, keyframe every 2 frames (``g=2``): LeRobot v3's
  own defaults (its ``encode_video_frames``), small GOP so that a random frame decodes after at most one
  other frame.
* ``h264``: ``libx264``, ``yuv420p``, CRF 18, preset veryfast, ``g=2``, no B-frames (decode order =
  presentation order).

The encoders and the pixel format are the store's (``images.VIDEO_CODECS``); the options above are LeRobot's,
for its MP4 files. The colour conversion RGB <-> YUV 4:2:0 is FFmpeg's (swscale, BT.601), both ways.

Encoders log: FFmpeg's own messages stay off (PyAV's default, ``av.logging``); SVT-AV1 prints its banner and
settings (~25 lines per stream) on stderr itself, so unless ``SVT_LOG`` is set it logs errors only
(``SVT_LOG=1``, read when an encoder opens; ``e2data --verbose`` sets 3, its info level).
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from ..errors import E2DataError
from ..images import VIDEO_CODECS

CODECS = {
    "av1": (VIDEO_CODECS["av1"].encoder, {"crf": "30", "preset": "12", "g": "2"}),
    "h264": (VIDEO_CODECS["h264"].encoder, {"crf": "18", "preset": "veryfast", "g": "2", "bf": "0"}),
}
CODEC_NAMES = {c.encoder: name for name, c in VIDEO_CODECS.items()}  # encoder -> the name LeRobot records (video.codec)
PIX_FMT = VIDEO_CODECS["av1"].pix_fmt


class VideoWriter:
    """One MP4 file, one video stream; ``append(frames)`` adds an episode and returns its first frame number."""

    def __init__(self, path: str | Path, codec: str, fps: int, width: int, height: int, crf: int | None = None):
        import av

        if codec not in CODECS:
            raise E2DataError(f"--video {codec!r}: expected one of {', '.join(CODECS)} or none")
        if width % 2 or height % 2:
            raise E2DataError(
                f"{Path(path).parent.name}: {width}x{height} frames: {codec} video (yuv420p) needs an even width "
                "and height (use --video none for image features)"
            )
        encoder, options = CODECS[codec]
        options = dict(options)
        if crf is not None:
            options["crf"] = str(int(crf))
        self.path, self.codec, self.fps, self.options = Path(path), codec, int(fps), options
        self.path.parent.mkdir(parents=True, exist_ok=True)
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only (see the module docstring)
        self._container = av.open(str(self.path), "w")
        self._stream = self._container.add_stream(encoder, rate=self.fps, options=options)
        self._stream.width, self._stream.height, self._stream.pix_fmt = int(width), int(height), PIX_FMT
        self.size = (int(width), int(height))
        self.frames = 0

    def append(self, frames: np.ndarray) -> int:
        """Encode ``(T, H, W, 3)`` uint8 RGB frames; returns the stream frame number of the first one."""
        import av

        first = self.frames
        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts, frame.time_base = self.frames, Fraction(1, self.fps)
            self._container.mux(self._stream.encode(frame))
            self.frames += 1
        return first

    def close(self) -> None:
        if self._container is not None:
            self._container.mux(self._stream.encode(None))
            self._container.close()
            self._container = None

    def bytes_written(self) -> int:
        return self.path.stat().st_size if self.path.exists() else 0


def probe(path: str | Path) -> dict:
    """Codec, size, pixel format and frame rate of the first video stream."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {
            "codec": s.codec_context.name,
            "width": s.codec_context.width,
            "height": s.codec_context.height,
            "pix_fmt": s.codec_context.pix_fmt,
            "fps": float(s.average_rate) if s.average_rate else None,
        }


def decode_range(path: str | Path, start_s: float, timestamps: np.ndarray, tolerance_s: float) -> np.ndarray:
    """The frames shown at ``start_s + timestamps`` (seconds) of ``path``: ``(N, H, W, 3)`` uint8 RGB.

    Seeks to the keyframe before ``start_s`` and decodes forward once; each requested time takes the frame
    whose presentation time is nearest, which must be within ``tolerance_s``. Raises ValueError naming the
    first time without a frame."""
    import av

    want = start_s + np.asarray(timestamps, dtype=np.float64)
    out: list[np.ndarray | None] = [None] * len(want)
    if len(want) == 0:
        return np.zeros((0, 0, 0, 3), np.uint8)
    end = float(want.max()) + tolerance_s
    j = 0
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        stream.thread_type = "AUTO"
        tb = stream.time_base
        c.seek(max(int(float(want.min()) / tb) - 1, 0), stream=stream, backward=True, any_frame=False)
        best: list[float] = [np.inf] * len(want)
        order = np.argsort(want, kind="stable")
        for frame in c.decode(stream):
            if frame.pts is None:
                continue
            t = float(frame.pts * tb)
            if t > end:
                break
            hit = None
            while j < len(order) and want[order[j]] < t - tolerance_s:
                j += 1
            k = j
            while k < len(order) and want[order[k]] <= t + tolerance_s:
                i = order[k]
                if abs(want[i] - t) < best[i]:
                    if hit is None:
                        hit = frame.to_ndarray(format="rgb24")
                    best[i], out[i] = abs(want[i] - t), hit
                k += 1
    missing = [i for i, f in enumerate(out) if f is None]
    if missing:
        raise ValueError(
            f"a frame at {want[missing[0]]:.4f} s within {tolerance_s:g} s ({len(missing)} of {len(want)} missing)"
        )
    return np.stack(out)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB of two uint8 images or stacks (inf when identical)."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)
