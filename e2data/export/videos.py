"""The files of a LeRobot export (``export/lerobot.py``): the data parquet and, per camera, MP4 files of
episodes back to back, each rolled over at its size limit; and which cameras copy a video store's GOPs.

A camera's episodes are either encoded (``formats.video.VideoWriter``: decoded frames in, LeRobot's encoder
settings) or, for a video-coded store whose streams LeRobot reads as they are, copied packet for packet
(``GopWriter``: PyAV stream copy, nothing decoded or encoded). Facts this relies on:

* LeRobot v3 (lerobot 0.4.4, ``datasets/video_utils.py``) reads an MP4 frame by its presentation time: its
  torchcodec path takes the frame index ``round(timestamp * average_fps)`` of the stream, so the copied
  packets are given pts ``n`` and duration 1 in time base ``1/fps`` (frame ``n`` of the file at ``n / fps``
  seconds, as ``VideoWriter`` writes them), and the stream's average rate is the export's fps.
* The store's streams (``store/video.py``) are closed GOPs, one packet per step in presentation order, no
  B-frames (decode order = presentation order: dts = pts), a keyframe at every GOP start, coded at the
  stored size when it is even. The MP4 marks those keyframes as sync samples, so a reader seeks to them.
* FFmpeg's MP4 muxer takes the codec configuration (``av1C``; ``avcC``) from the stream's extradata: the
  sequence header (AV1) or SPS/PPS (H.264) that FFmpeg's raw demuxer (``-f obu``, ``-f h264``) finds in a
  keyframe packet. It stores AV1 samples without their temporal delimiter OBU and H.264 samples
  length-prefixed (ISO/IEC 14496-15; the AV1 ISOBMFF binding): the coded frames are the store's, the
  framing is MP4's. An episode whose configuration differs from its file's (another encoder setting)
  starts a new file.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from ..formats import lerobot_v3 as fmt
from ..formats.video import PIX_FMT, VideoWriter
from ..images import VIDEO_CODECS

RAW_FORMAT = {"av1": "obu", "h264": "h264"}  # FFmpeg's demuxer of a store GOP's bytes (store/video.py)


@dataclass(frozen=True)
class CameraPlan:
    """How one camera's frames are exported: ``copy`` (the store's GOPs, with its ``crf`` and ``gop``) or
    encoded, ``reason`` saying why not copied (None when copied or when the export holds images)."""

    copy: bool
    reason: str | None = None
    crf: int | None = None
    gop: int | None = None


def plan_cameras(eps, cameras: list[str], video: str, crf: int | None, reencode: bool, steps: dict) -> dict:
    """camera -> ``CameraPlan`` of an export to ``video`` ('av1', 'h264' or 'none'). A camera copies its GOPs
    when every exported episode (``steps``: episode index -> store steps per exported frame) holds it as a
    ``video`` stream at LeRobot's pixel format (``formats.video.PIX_FMT``), at an even size, keeping every
    step, with one crf and GOP length throughout (``crf``, the export's ``--crf``, None or theirs), and
    ``reencode`` is off. Reads only the segments' metadata."""
    out = {}
    for c in cameras:
        if video == "none":
            out[c] = CameraPlan(False)
            continue
        reason, settings = None, set()
        for ep in eps:
            if ep.index not in steps or c not in ep.cameras:
                continue  # skipped by the export
            cv = ep.cameras[c]
            meta = cv._seg.info.cameras[c]
            if reencode:
                reason = "--reencode"
            elif cv.encoding != video:
                reason = f"the store holds {cv.encoding} frames"
            elif VIDEO_CODECS[video].pix_fmt != PIX_FMT:
                reason = f"the store codes {VIDEO_CODECS[video].pix_fmt}, LeRobot reads {PIX_FMT}"
            elif cv.width % 2 or cv.height % 2:
                reason = f"{cv.width}x{cv.height} frames are coded padded to an even size"
            elif steps[ep.index] != 1:
                reason = f"--fps keeps every {steps[ep.index]}th step of episode {ep.index}"
            elif crf is not None and crf != meta.crf:
                reason = f"--crf {crf} (the store's is {meta.crf})"
            else:
                settings.add((meta.crf, meta.gop))
                if len(settings) > 1:
                    reason = "its segments differ in crf or GOP length"
            if reason is not None:
                break
        if reason is None and settings:
            (s_crf, s_gop) = settings.pop()
            out[c] = CameraPlan(True, None, s_crf, s_gop)
        else:
            out[c] = CameraPlan(False, reason)
    return out


def episode_packets(cv) -> tuple[list[bytes], np.ndarray]:
    """(the packets of every step, (T,) bool keyframe) of a video-coded store camera of one episode: one read
    of the episode's byte range, each packet checked against its crc32 (``store/frames.py``)."""
    packets, positions = cv.packets()
    return packets, positions == 0


def _template(codec: str, keyframe: bytes):
    """(an open raw-stream container, its video stream) of one keyframe packet: FFmpeg's codec parameters of
    the stream (size, pixel format, extradata), for ``add_stream_from_template``."""
    import av

    container = av.open(io.BytesIO(keyframe), format=RAW_FORMAT[codec])
    return container, container.streams.video[0]


class GopWriter:
    """One MP4 file, one video stream of a video-coded store's packets, copied: ``append(packets, keyframes)``
    adds an episode (whose first packet the file ``accepts``) and returns its first frame number."""

    def __init__(self, path: str | Path, codec: str, fps: int, keyframe: bytes):
        import av

        self.path, self.codec, self.fps, self.frames = Path(path), codec, int(fps), 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.configuration = self.configuration_of(keyframe)
        src, stream = _template(codec, keyframe)
        try:
            self._container = av.open(str(self.path), "w")
            self._stream = self._container.add_stream_from_template(stream, opaque=True)
        finally:
            src.close()
        self._stream.time_base = Fraction(1, self.fps)

    def configuration_of(self, keyframe: bytes) -> tuple:
        """What the MP4 records of a stream (coded size, pixel format, extradata) as a keyframe declares it."""
        src, stream = _template(self.codec, keyframe)
        try:
            ctx = stream.codec_context
            return ctx.width, ctx.height, ctx.pix_fmt, bytes(ctx.extradata or b"")
        finally:
            src.close()

    def accepts(self, keyframe: bytes) -> bool:
        """Whether an episode starting with ``keyframe`` has this file's codec configuration."""
        return self.configuration_of(keyframe) == self.configuration

    def append(self, packets: list[bytes], keyframes: np.ndarray) -> int:
        import av

        first, tb = self.frames, Fraction(1, self.fps)
        for data, key in zip(packets, keyframes):
            p = av.Packet(data)
            p.stream, p.time_base = self._stream, tb
            p.pts = p.dts = self.frames
            p.duration, p.is_keyframe = 1, bool(key)
            self._container.mux(p)
            self.frames += 1
        return first

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None

    def bytes_written(self) -> int:
        return self.path.stat().st_size if self.path.exists() else 0


class Files:
    """The current data parquet and per-camera MP4 files of an export, rolled over at their size limits
    (``opts.data_file_mb``, ``opts.video_file_mb``); a copying camera also where an episode's codec
    configuration is not its file's."""

    def __init__(self, root: Path, schema, cameras: dict[str, tuple[int, int]], opts, fps: int):
        self.root, self.schema, self.cameras, self.opts, self.fps = root, schema, cameras, opts, fps
        self.data_index, self.writer, self.data_path = -1, None, None
        self.video_index = {c: -1 for c in cameras}
        self.videos: dict[str, VideoWriter | GopWriter] = {}

    @staticmethod
    def _chunk_file(i: int) -> dict:
        return {"chunk_index": i // fmt.CHUNKS_SIZE, "file_index": i % fmt.CHUNKS_SIZE}

    def write_rows(self, table) -> dict:
        import pyarrow.parquet as pq

        if self.writer is None or self.data_path.stat().st_size > self.opts.data_file_mb * 1e6:
            if self.writer is not None:
                self.writer.close()
            self.data_index += 1
            self.data_path = self.root / fmt.DATA_PATH.format(**self._chunk_file(self.data_index))
            self.data_path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.data_path, self.schema)
        self.writer.write_table(table)
        return self._chunk_file(self.data_index)

    def _next_path(self, cam: str) -> Path:
        w = self.videos.pop(cam, None)
        if w is not None:
            w.close()
        self.video_index[cam] += 1
        return self.root / fmt.VIDEO_PATH.format(
            video_key=f"observation.images.{cam}", **self._chunk_file(self.video_index[cam])
        )

    def _full(self, cam: str) -> bool:
        w = self.videos.get(cam)
        return w is None or w.bytes_written() > self.opts.video_file_mb * 1e6

    def _span(self, cam: str, first: int, n: int) -> tuple[dict, float, float]:
        return self._chunk_file(self.video_index[cam]), first / self.fps, (first + n) / self.fps

    def append_video(self, cam: str, frames: np.ndarray) -> tuple[dict, float, float]:
        """Encode an episode's (T,H,W,3) RGB frames: (chunk/file, from and to timestamp in seconds)."""
        if self._full(cam):
            W, H = self.cameras[cam]
            path = self._next_path(cam)
            self.videos[cam] = VideoWriter(path, self.opts.video, self.fps, W, H, crf=self.opts.crf)
        return self._span(cam, self.videos[cam].append(frames), len(frames))

    def append_packets(self, cam: str, packets: list[bytes], keyframes: np.ndarray) -> tuple[dict, float, float]:
        """Copy an episode's packets (``episode_packets``): (chunk/file, from and to timestamp in seconds)."""
        if self._full(cam) or not self.videos[cam].accepts(packets[0]):  # another configuration: its own file
            self.videos[cam] = GopWriter(self._next_path(cam), self.opts.video, self.fps, packets[0])
        return self._span(cam, self.videos[cam].append(packets, keyframes), len(packets))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        for w in self.videos.values():
            w.close()
